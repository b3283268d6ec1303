"""Forward and forward+backward time per body model at batch 1 and 8 (medians of 20 runs), and
for a model with a shape tangent (Anny, ``BodyModel.shape_tangent``) also with it: what a fit's
evaluations cost where the shape is free.

    .venv/bin/python benchmarks/bench_body_models.py [--smplx PATH]

Prints a Markdown table. A benchmark, not a test: these machines are noisy.
"""
import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch  # noqa: E402

from core.body import load_body_model  # noqa: E402


def time_model(model, batch, reps=20, tangent=False):
    fwd, fb = [], []
    p = model.zero_params(batch, requires_grad=True)
    extra = {"tangent": model.shape_tangent(p["betas"][:1])} if tangent else {}
    for _ in range(3):
        model(**p, **extra).vertices.sum().backward()
    for _ in range(reps):
        t0 = time.perf_counter()
        out = model(**p, **extra)
        t1 = time.perf_counter()
        out.vertices.sum().backward()
        t2 = time.perf_counter()
        fwd.append(t1 - t0)
        fb.append(t2 - t0)
    return statistics.median(fwd) * 1e3, statistics.median(fb) * 1e3


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smplx", help="SMPL-X model file or folder (default: the tests' synthetic SMPL-X file, same sizes)")
    args = ap.parse_args()
    models = [load_body_model("anny")]
    if args.smplx:
        models.append(load_body_model("smplx", model_path=args.smplx))
    else:  # no licensed file: time the same code on the test suite's synthetic SMPL-X file
        import tempfile

        sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
        from smplx_synthetic import write_synthetic_smplx

        path = write_synthetic_smplx(Path(tempfile.mkdtemp()) / "SMPLX_NEUTRAL.npz")
        models.append(load_body_model("smplx", model_path=str(path)))
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    print("| model | vertices | batch | forward ms | forward+backward ms |")
    print("|---|---|---|---|---|")
    for m in models:
        has_tangent = m.shape_tangent(m.zero_params(1)["betas"]) is not None
        for b in (1, 8):
            f, fb = time_model(m, b)
            print(f"| {m.name} | {m.num_vertices} | {b} | {f:.2f} | {fb:.2f} |")
            if has_tangent:
                f, fb = time_model(m, b, tangent=True)
                print(f"| {m.name}, shape tangent | {m.num_vertices} | {b} | {f:.2f} | {fb:.2f} |")


if __name__ == "__main__":
    main()
