"""Wall time of ``fit_frame`` per method, per stage and per term, cold and warm-started.

    .venv/bin/python benchmarks/bench_fit.py [--data DIR --recording REC] [--methods ours,prox-d]
                                             [--frames 2] [--set key=value ...]

Without ``--data`` it fits a synthetic frame (``core.fit.synthetic``: a body standing behind a
table). Prints Markdown tables. A benchmark, not a test: run it on a quiet machine (other
processes on a 2-core machine easily double the numbers).
"""
import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from core.body import load_body_model  # noqa: E402
from core.fit.config import load_config  # noqa: E402
from core.fit.fitting import fit_frame  # noqa: E402
from core.fit.scene_prep import prepare_scene  # noqa: E402
from core.metrics import v2v  # noqa: E402


def synthetic_frames(model, n):
    from core.fit import synthetic as S

    cam = S.default_camera()
    scene = S.simple_scene(table=True)
    prep = prepare_scene(scene, camera=cam, sdf_dim=64)
    frames = []
    for i in range(n):
        bp = torch.zeros(1, 3 * model.num_body_joints)
        j = model.body_joint_names.index("right_elbow")
        bp[0, 3 * j:3 * j + 3] = torch.tensor([-0.4 - 0.05 * i, 0.4, 0.0])
        p = S.standing_params(model, body_pose=bp)
        p["transl"][0, 0] += 0.01 * i
        frames.append(S.render_frame(model, p, scene, cam, name=f"s001_frame_{i + 1:05d}__00.00.00.000"))
    return prep, frames


def dataset_frames(model, data, rec, n):
    from core.data import ProxDataset

    ds = ProxDataset(data)
    scene = ds.load_scene(ds.scene_name(rec))
    prep = prepare_scene(scene, calibration=ds.calibration())
    out = []
    for name in ds.frames(rec)[:n]:
        out.append((ds.load_frame(rec, name, with_color=False), ds.ground_truth(rec, name)))
    return prep, out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data")
    ap.add_argument("--recording")
    ap.add_argument("--methods", default="smplify-d,prox-d,ours")
    ap.add_argument("--frames", type=int, default=2, help="frames in the sequence (the first cold, the rest warm)")
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    model = load_body_model("anny")
    prep, frames = (dataset_frames(model, args.data, args.recording, args.frames) if args.data
                    else synthetic_frames(model, args.frames))
    print(f"torch threads {torch.get_num_threads()}, {len(frames)} frame(s)\n")
    print("| method | cold s | warm s/frame | V2V cold (mm) | V2V warm (mm) | evaluations (cold) |")
    print("|---|---|---|---|---|---|")
    details = {}
    for method in args.methods.split(","):
        cfg = load_config(method, args.set)
        prev, cold, warm, e_cold, e_warm, evals = None, None, [], None, [], 0
        for k, (frame, gt) in enumerate(frames):
            t0 = time.perf_counter()
            res = fit_frame(frame, prep, model, cfg, init=prev)
            dt = time.perf_counter() - t0
            err = v2v(res.vertices, gt["vertices_world"]) if gt is not None else float("nan")
            if k == 0:
                cold, e_cold, evals = dt, err, sum(res.timings["evaluations"].values())
                details[method] = res.timings
            else:
                warm.append(dt)
                e_warm.append(err)
            prev = res.torch_params()
        w = f"{statistics.mean(warm):.1f}" if warm else "-"
        ew = f"{np.mean(e_warm):.1f}" if e_warm else "-"
        print(f"| {method} | {cold:.1f} | {w} | {e_cold:.1f} | {ew} | {evals} |")
    for method, t in details.items():
        print(f"\n{method} (cold frame): stages " + ", ".join(f"{k} {v:.2f}s" for k, v in t["stages"].items()))
        print("  term forward time " + ", ".join(f"{k} {v:.2f}s" for k, v in sorted(t["terms"].items(), key=lambda kv: -kv[1])))


if __name__ == "__main__":
    main()
