"""``fz fit``: fit bodies to the frames of a PROX-layout recording, results in PROX's layout.

    fz fit --data DIR --recording REC [--frames SPEC] --method M --out OUT
           [--resume | --overwrite] [--set key=value ...] [--body-model anny]

Writes ``OUT/<rec>/results/<frame>/000.pkl``, ``OUT/<rec>/meshes/<frame>/000.ply`` (world frame),
``OUT/<rec>/metrics/<frame>.json`` and ``OUT/run.json``. A frame that cannot be fitted gets only
its metrics JSON, with ``"status": "failed"``, its flags and the reason (so ``--resume`` retries
it, and so does a run without flags); the batch goes on. Consecutive frames warm-start from the
previous fit.

``--frames``: a frame's name is always a name; ``#N`` is the frame at index N of the sorted list
and ``#start:stop:step`` a slice of it; ``start:stop:step`` and a plain integer are indices too
when no frame has that name (a plain number is refused, not read as an index, in a recording
whose frames are named with digits); items may be separated by commas.

Exit status: 0 when every selected frame was fitted or skipped (already done); 3 when some
frames failed and the others were fitted or skipped (the failed ones are listed, each has its
metrics JSON with the reason); 1 on a user error (bad argument, dataset, scene or calibration:
the message names the file or key) or when no frame could be fitted at all.
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path

log = logging.getLogger(__name__)


def register(parser) -> None:
    from .config import METHODS

    parser.add_argument("--data", required=True, help="PROX-layout dataset folder")
    parser.add_argument("--recording", required=True, help="recording name (recordings/<REC>)")
    parser.add_argument("--frames", default=None,
                        help="frames (default: all): a frame name; #N (index N of the sorted list, #0 the first) or "
                             "#start:stop:step; start:stop:step or N also work when no frame is named so; "
                             "several separated by commas")
    parser.add_argument("--method", required=True, help=f"one of {', '.join(METHODS)} (or a config .toml path)")
    parser.add_argument("--out", required=True, help="output folder of this method")
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="skip frames that are already fitted")
    g.add_argument("--overwrite", action="store_true", help="refit and replace existing results")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. stages.3.weights.sv2m=200 (repeatable)")
    parser.add_argument("--body-model", default="anny", help="body model: anny (default) or smplx")
    parser.add_argument("--model-path", default=None, help="SMPL-X model file (for --body-model smplx)")
    parser.add_argument("--no-warm-start", action="store_true", help="fit every frame from scratch")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _versions() -> dict:
    import platform

    import numpy
    import scipy
    import torch

    out = {"python": platform.python_version(), "torch": torch.__version__, "numpy": numpy.__version__,
           "scipy": scipy.__version__}
    try:
        from importlib.metadata import version

        out["fz-fit-engine"] = version("fz-fit-engine")
    except Exception:  # not installed as a package
        out["fz-fit-engine"] = "unknown"
    return out


def _machine() -> dict:
    import os
    import platform

    import torch

    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads()}


def _write_run_json(out: Path, method: str, cfg: dict, model, args) -> None:
    import datetime
    import json

    from ..data import atomic_write_json
    from ..errors import FZError

    path = out / "run.json"
    recordings = []
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            old = {}
        if old.get("method") not in (None, method):
            raise FZError(f"{path}: this folder holds results of method '{old.get('method')}', not '{method}' (use another --out)")
        recordings = list(old.get("recordings", []))
    if args.recording not in recordings:
        recordings.append(args.recording)
    atomic_write_json(path, {
        "method": method, "config": cfg, "body_model": {"name": model.name, "topology": getattr(model, "topology", None),
                                                          "num_vertices": int(model.faces.max()) + 1},
        "data": str(Path(args.data).resolve()), "recordings": recordings, "overrides": list(args.set),
        "versions": _versions(), "machine": _machine(),
        "written": datetime.datetime.now().isoformat(timespec="seconds"),
    })


def run(args) -> int:
    import numpy as np

    from ..body import load_body_model
    from ..data import ProxDataset
    from ..errors import FZError
    from .batch import already_done, fit_recording
    from .config import load_config
    from .scene_prep import prepare_scene

    ds = ProxDataset(args.data)
    cfg = load_config(args.method, args.set)
    method = cfg.get("method", args.method)
    out = Path(args.out)
    names = ds.select(args.recording, args.frames)
    done = already_done(out, args.recording, names)
    if done and not (args.resume or args.overwrite):
        raise FZError(f"{out / args.recording}: {len(done)} of the {len(names)} selected frame(s) are already fitted "
                      f"(e.g. {done[0]}); use --resume to skip them or --overwrite to replace them")
    kwargs = {"model_path": args.model_path} if args.model_path else {}
    model = load_body_model(args.body_model, progress=lambda m: print(m, file=sys.stderr), **kwargs)
    scene = ds.load_scene(ds.scene_name(args.recording))
    prep = prepare_scene(scene, calibration=ds.calibration(), sdf_dim=int(cfg.get("scene", {}).get("sdf_dim", 128)))
    for w in prep.warnings:
        print(f"fz fit: warning: scene {scene.name}: {w} (fits are flagged)", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    _write_run_json(out, method, cfg, model, args)

    from tqdm import tqdm

    bar = tqdm(total=len(names), desc=f"fz fit {method}", unit="frame", disable=args.no_progress)
    counts = {"fitted": 0, "failed": 0, "skipped": 0}
    times = []
    for outcome in fit_recording(ds, args.recording, names, cfg, model, out=out, resume=args.resume,
                                 overwrite=args.overwrite, warm_start=not args.no_warm_start, prep=prep):
        counts[outcome.status] += 1
        if outcome.status == "failed" or outcome.message and outcome.status == "fitted":
            tqdm.write(f"fz fit: {args.recording}/{outcome.name}: {outcome.message}"
                       + (f"; flags: {', '.join(outcome.flags)}" if outcome.status == "failed" and outcome.flags else ""),
                       file=sys.stderr)
        if outcome.status == "fitted":
            times.append(outcome.result.timings.get("total", 0.0))
        bar.update(1)
    bar.close()
    mean_t = f", {np.mean(times):.1f} s/frame" if times else ""
    print(f"fz fit {method}: {counts['fitted']} fitted, {counts['failed']} failed, {counts['skipped']} skipped "
          f"(already done){mean_t}; results in {out}", file=sys.stderr)
    if not counts["failed"]:
        return 0
    return 3 if counts["fitted"] or counts["skipped"] else 1
