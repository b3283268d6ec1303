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

log = logging.getLogger(__name__)


def register(parser) -> None:
    from .config import METHODS

    parser.add_argument("--data", required=True, help="PROX-layout dataset folder")
    parser.add_argument("--recording", required=True, help="recording name (recordings/<REC>)")
    parser.add_argument("--frames", default=None, help=FRAMES_HELP)
    parser.add_argument("--method", required=True,
                        help=f"one of {', '.join(METHODS)} ('ours' = fz-tsv), or a config .toml path")
    parser.add_argument("--out", required=True, help="output folder of this method")
    add_fit_options(parser)


FRAMES_HELP = ("frames (default: all): a frame name; #N (index N of the sorted list, #0 the first) or "
               "#start:stop:step; start:stop:step or N also work when no frame is named so; "
               "several separated by commas")


def add_fit_options(parser) -> None:
    """The options every fitting command shares (``fz fit``, ``fz fit-many``)."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="skip frames that are already fitted")
    g.add_argument("--overwrite", action="store_true", help="refit and replace existing results")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value (of every method), e.g. stages.scene.weights.fz=1e5 "
                             "(repeatable)")
    parser.add_argument("--body-model", default="anny", help="body model: anny (default) or smplx")
    parser.add_argument("--model-path", default=None, help="SMPL-X model file (for --body-model smplx)")
    parser.add_argument("--no-warm-start", action="store_true", help="fit every frame from scratch")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    import numpy as np
    from tqdm import tqdm

    from ..body import load_body_model
    from .api import FitRequest, fit_run, open_run

    run_ = open_run(FitRequest(data=args.data, recording=args.recording, method=args.method, frames=args.frames,
                               out=args.out, resume=args.resume, overwrite=args.overwrite, overrides=list(args.set),
                               warm_start=not args.no_warm_start))
    method = run_.method
    kwargs = {"model_path": args.model_path} if args.model_path else {}
    model = load_body_model(args.body_model, progress=lambda m: print(m, file=sys.stderr), **kwargs)
    bar = tqdm(total=len(run_.names), desc=f"fz fit {method}", unit="frame", disable=args.no_progress)
    counts = {"fitted": 0, "failed": 0, "skipped": 0}
    times = []
    for event in fit_run(run_, model):
        for w in event.warnings:
            print(f"fz fit: warning: scene of {args.recording}: {w} (fits are flagged)", file=sys.stderr)
        outcome = event.outcome
        if outcome is None:
            continue
        counts[outcome.status] += 1
        if outcome.status == "failed" or outcome.message and outcome.status == "fitted":
            tqdm.write(f"fz fit: {args.recording}/{outcome.name}: {outcome.message}"
                       + (f"; flags: {', '.join(outcome.flags)}" if outcome.status == "failed" and outcome.flags else ""),
                       file=sys.stderr)
        if outcome.status == "fitted" and outcome.result is not None:
            times.append(outcome.result.timings.get("total", 0.0))
        bar.update(1)
    bar.close()
    mean_t = f", {np.mean(times):.1f} s/frame" if times else ""
    print(f"fz fit {method}: {counts['fitted']} fitted, {counts['failed']} failed, {counts['skipped']} skipped "
          f"(already done){mean_t}; results in {args.out}", file=sys.stderr)
    if not counts["failed"]:
        return 0
    return 3 if counts["fitted"] or counts["skipped"] else 1
