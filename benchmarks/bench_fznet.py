"""Time FZNet inference: encode one frame and predict a 64^3 free-zone grid (the provider's path).

    .venv/bin/python benchmarks/bench_fznet.py [--weights PATH] [--repeats 7] [--threads 2] [--data DIR]

Prints the median seconds of: the scene + body encoding, the coarse-to-fine 64^3 grid, the
dense 64^3 grid (for comparison), the mask + distance field, and the whole
``FZNetFreeZone.compute``; plus the agreement of the coarse-to-fine and dense free zones.
Inputs: the first held-out frame of a PROX-layout set (``--data``) or, without one, a synthetic
frame generated on the fly (seed 4242). A benchmark, not a test: nothing is asserted.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _frame(data_dir):
    from core.data.prox import ProxDataset

    if data_dir is None:
        import dataclasses

        from core.synth.generate import PRESETS, generate

        data_dir = Path(tempfile.mkdtemp(prefix="bench_fznet_"))
        cfg = dataclasses.replace(PRESETS["demo"], seed=4242, scene_types=("sofa",), recordings_per_type=1,
                                  frames_per_recording=1, previews=False)
        generate(data_dir, cfg, progress=False)
    ds = ProxDataset(data_dir)
    rec = ds.recordings()[0]
    name = ds.frames(rec)[0]
    return ds, rec, name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=None)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--data", default=None, help="PROX-layout set (default: a generated synthetic frame)")
    a = ap.parse_args(argv)
    import numpy as np
    import torch

    torch.set_num_threads(a.threads)
    from core.fit.scene_prep import prepare_scene
    from core.freezone.inference import FZNetPredictor, zone_field
    from core.freezone.provider import FZNetFreeZone

    ds, rec, name = _frame(a.data)
    frame = ds.load_frame(rec, name, with_color=False)
    scene = ds.load_scene(ds.scene_name(rec))
    prep = prepare_scene(scene, calibration=ds.calibration())
    gt = ds.ground_truth(rec, name)
    centre = gt["body25_world"][8].astype(np.float64) if gt is not None else frame.scan_world.mean(0)
    pred = FZNetPredictor(a.weights)
    scene_local = pred.scene_input(prep.vertices, prep.faces, centre)
    body_local = pred.body_input(frame.scan_world, centre)

    def timeit(fn, n=a.repeats):
        fn()  # warm-up
        ts = []
        for _ in range(n):
            t0 = time.perf_counter()
            r = fn()
            ts.append(time.perf_counter() - t0)
        return statistics.median(ts), r

    t_enc, lat = timeit(lambda: pred.encode(scene_local, body_local))
    t_fine, gp = timeit(lambda: pred.predict_grid(lat, centre, 64, 2.0, refine=True))
    t_dense, gd = timeit(lambda: pred.predict_grid(lat, centre, 64, 2.0, refine=False), n=max(1, a.repeats // 2))
    m_fine = gp.free_mask(prep.floor_z)
    m_dense = gd.free_mask(prep.floor_z)
    t_mask, _ = timeit(lambda: zone_field(gp.free_mask(prep.floor_z), gp.grid_min, gp.grid_max))
    inter, union = int((m_fine & m_dense).sum()), int((m_fine | m_dense).sum())
    prov = FZNetFreeZone(weights=a.weights)

    def full():
        prov._cache.clear()
        return prov.compute(centre, frame, prep, None)

    t_full, fz = timeit(full)
    print(f"FZNet inference on {rec}/{name} ({torch.get_num_threads()} threads, {pred.config.dec_width}-wide decoder)")
    print(f"  encode (scene + body)           median {t_enc * 1e3:8.1f} ms")
    print(f"  64^3 grid, coarse-to-fine       median {t_fine * 1e3:8.1f} ms  ({int(gp.evaluated.sum())} of {64 ** 3} "
          "nodes evaluated)")
    print(f"  64^3 grid, dense                median {t_dense * 1e3:8.1f} ms")
    print(f"  mask + distance field (EDT)     median {t_mask * 1e3:8.1f} ms")
    print(f"  FZNetFreeZone.compute, total    median {t_full * 1e3:8.1f} ms  ({fz.info['points']} free points)")
    print(f"  coarse-to-fine vs dense zone: IoU {inter / max(union, 1):.4f} ({int(m_fine.sum())} vs {int(m_dense.sum())} "
          "nodes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
