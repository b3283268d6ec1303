"""``fz fit``: fit bodies to the frames of a PROX-layout recording, results in PROX's layout.

    fz fit --data DIR --recording REC [--frames SPEC] --method M --out OUT
           [--resume | --overwrite] [--set key=value ...] [--body-model anny]

Writes ``OUT/<rec>/results/<frame>/000.pkl``, ``OUT/<rec>/meshes/<frame>/000.ply`` (world frame),
``OUT/<rec>/metrics/<frame>.json`` and ``OUT/run.json``. A frame that cannot be fitted gets only
its metrics JSON, with ``"status": "failed"``, its flags and the reason (so ``--resume`` retries
it); the batch goes on. Consecutive frames warm-start from the previous fit.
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
                        help="frames: 0 (the first), start:stop:step over the sorted list, or names separated by commas (default: all)")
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


def frame_record(result, method: str, recording: str, frame: str, warm: bool) -> dict:
    """The per-frame metrics JSON of a fit result."""
    return {"method": method, "recording": recording, "frame": frame, "status": result.status,
            "flags": result.flags, "metrics": result.metrics, "timings": result.timings, "warm_started": warm,
            "body25_world": result.body25.tolist(), "stages": result.stages}


def _write_failed(out: Path, recording: str, frame: str, method: str, reason: str, flags) -> None:
    from ..data import atomic_write_json
    from ..data.writer import fit_paths

    atomic_write_json(fit_paths(out, recording, frame)["metrics"],
                      {"method": method, "recording": recording, "frame": frame, "status": "failed",
                       "flags": list(flags), "reason": reason})


def run(args) -> int:
    import numpy as np
    import torch

    from ..body import load_body_model
    from ..data import ProxDataset, is_done, read_fit, write_fit
    from ..errors import FitError, FZError
    from .config import load_config
    from .fitting import fit_frame
    from .scene_prep import prepare_scene

    ds = ProxDataset(args.data)
    cfg = load_config(args.method, args.set)
    method = cfg.get("method", args.method)
    out = Path(args.out)
    names = ds.select(args.recording, args.frames)
    done = [n for n in names if is_done(out, args.recording, n)]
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

    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None
    bar = tqdm(total=len(names), desc=f"fz fit {method}", unit="frame", disable=args.no_progress or tqdm is None) if tqdm else None
    ok = failed = skipped = 0
    prev_params, prev_index = None, None
    max_gap = int(cfg.get("warm_start", {}).get("max_gap", 10))
    times = []
    for name in names:
        try:
            if args.resume and is_done(out, args.recording, name):
                skipped += 1
                try:
                    fit = read_fit(out / args.recording / "results" / name)
                    prev_params = {k: torch.as_tensor(np.asarray(v, np.float32)).reshape(1, -1)
                                   for k, v in fit.get("model_params", {}).items()}
                    prev_index = ds.frames(args.recording).index(name)
                except FZError:
                    prev_params = None
                continue
            try:
                frame = ds.load_frame(args.recording, name, with_color=False)
            except (FZError, OSError) as exc:
                print(f"fz fit: {args.recording}/{name}: skipped, cannot load the frame: {exc}", file=sys.stderr)
                _write_failed(out, args.recording, name, method, f"cannot load the frame: {exc}", ["load_error"])
                failed += 1
                prev_params = None
                continue
            warm = (not args.no_warm_start and prev_params is not None and prev_index is not None
                    and 0 < frame.index - prev_index <= max_gap)
            result = fit_frame(frame, prep, model, cfg, init=prev_params if warm else None)
            if result.status != "ok":
                reason = "nothing to fit (no keypoints and no depth points)" if "failed" in result.flags else "fit failed"
                print(f"fz fit: {args.recording}/{name}: {reason}; flags: {', '.join(result.flags)}", file=sys.stderr)
                _write_failed(out, args.recording, name, method, reason, result.flags)
                failed += 1
                prev_params = None
                continue
            try:
                write_fit(out, args.recording, name, result.params, result.vertices, model.faces.numpy(),
                          frame_record(result, method, args.recording, name, warm), model.name,
                          overwrite=args.overwrite or args.resume)
            except FitError as exc:
                print(f"fz fit: {args.recording}/{name}: not written: {exc}", file=sys.stderr)
                _write_failed(out, args.recording, name, method, str(exc), result.flags + ["non_finite"])
                failed += 1
                prev_params = None
                continue
            bad = [f for f in result.flags if f in ("diverged", "outside_scene", "no_2d", "no_depth", "no_keypoints", "empty_scan")]
            if bad:
                print(f"fz fit: {args.recording}/{name}: flagged {', '.join(bad)}", file=sys.stderr)
            ok += 1
            times.append(result.timings.get("total", 0.0))
            prev_params = None if "diverged" in result.flags else result.torch_params()
            prev_index = frame.index
        finally:
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    mean_t = f", {np.mean(times):.1f} s/frame" if times else ""
    print(f"fz fit {method}: {ok} fitted, {failed} failed, {skipped} skipped (already done){mean_t}; results in {out}",
          file=sys.stderr)
    return 1 if failed and not ok and not skipped else 0
