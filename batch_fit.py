"""Headless batch fitting with the FZ Fit extension.

    blender -b --python-exit-code 1 -P batch_fit.py -- --data DIR --recording REC --method fz-tsv --out OUT \
        [--frames SPEC] [--figure] [--shard I/N] [--workers N | --scheduler tcp://HOST:PORT]
        [--resume | --overwrite] [--set key=value ...]
    python batch_fit.py -- (the same arguments)            # with the bpy module (pip install bpy)

Registers the extension from this folder (the repository root is the extension's source
folder) the way Blender installs extensions, imports the recording's scene, fits the selected
frames with the method (synchronously: background mode), and writes

* ``OUT/<rec>/results/<frame>/000.pkl``, ``meshes/<frame>/000.ply``, ``metrics/<frame>.json`` and
  ``OUT/run.json``: PROX's layout, as ``fz fit`` writes it (OUT is this method's folder);
* ``OUT/blender/<rec>.blend`` (``<rec>_shard<I>of<N>.blend`` with ``--shard``): the scene, the
  camera and the fitted body (armature animated over the fitted frames, metrics on the body);
* with ``--figure``, ``OUT/blender/<rec>_figure.png``: the figure of the first fitted frame.

``--frames``: ``0`` (the first), ``start:stop:step`` over the sorted frame list, or names
separated by commas (default: all). ``--shard I/N`` keeps every N-th selected frame starting at
the I-th (0 <= I < N), so N processes can share a recording by hand. ``--workers N`` (or
``--scheduler tcp://HOST:PORT``) fits the selected frames with the engine of ``fz fit-many``
(Dask's scheduler: the frames in ``--chunk``s, by default one per worker, each warm-started
by fitting the frame before it; a dead worker's task run again) and then builds the body from
the results; it needs ``dask`` and ``distributed`` in this Python (``pip install
dask==2026.8.0 distributed==2026.8.0``; the Blender zips do not bundle them). Without it the
frames are fitted here, one after another, and Dask is never imported. ``--resume`` skips frames whose
results exist (their fits are read back into the body); ``--overwrite`` refits them; with
neither, existing results are an error. Exit status: 0 when at least one frame is fitted (or
already done), 1 on any failure (a clear ``batch_fit.py: error: ...`` on stderr), 2 on bad
arguments.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent
EXTENSION_ID = "fz_blender_addon"
REPO = "fz_batch"
MODULE = f"bl_ext.{REPO}.{EXTENSION_ID}"
PROG = "batch_fit.py"


class BatchError(Exception):
    """A failure with a message for the user (exit status 1)."""


# -- arguments -------------------------------------------------------------------------------
def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``"I/N"`` -> (I, N) with 0 <= I < N; None for None."""
    if text is None:
        return None
    try:
        i, n = (int(p) for p in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard '{text}': expected I/N, e.g. 0/4") from None
    if n < 1 or not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"--shard '{text}': need N >= 1 and 0 <= I < N")
    return i, n


def shard_frames(names: list, shard: tuple[int, int] | None) -> list:
    """Every N-th frame of ``names`` starting at the I-th."""
    if shard is None:
        return list(names)
    i, n = shard
    return list(names)[i::n]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Fit bodies headless with the FZ Fit Blender extension: "
                                "PROX-layout results, a .blend and, optionally, a figure.")
    p.add_argument("--data", required=True, help="PROX-layout dataset folder")
    p.add_argument("--recording", required=True, help="recording name (recordings/<REC>)")
    p.add_argument("--frames", default=None, help="0, start:stop:step or names separated by commas (default: all)")
    p.add_argument("--method", default="fz-tsv", help="fz-tsv (alias ours), prox-d, smplify-d or an ablation (default: fz-tsv)")
    p.add_argument("--out", required=True, help="this method's output folder (as for `fz fit`)")
    p.add_argument("--figure", action="store_true", help="also render the figure of the first fitted frame")
    p.add_argument("--shard", type=parse_shard, default=None, metavar="I/N",
                   help="fit every N-th selected frame starting at the I-th")
    p.add_argument("--workers", type=int, default=0,
                   help="fit with the engine on a local Dask cluster of N worker processes, then build the body "
                        "from the results (needs dask and distributed in this Python; default 0: fit here)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="fit with the engine on this running Dask cluster (as --workers)")
    p.add_argument("--chunk", type=int, default=0,
                   help="with --workers / --scheduler: tasks of at most N frames (default: the frames shared "
                        "evenly among the workers; one task with --scheduler)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="skip frames that are already fitted")
    g.add_argument("--overwrite", action="store_true", help="refit and replace existing results")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. optim.max_outer=1 (repeatable)")
    p.add_argument("--quality", default="balanced", choices=("fast", "balanced", "best"),
                   help="the extension's quality preset (default: balanced)")
    p.add_argument("--body-model", default="anny", choices=("anny", "smplx"), help="body model (default: anny)")
    p.add_argument("--model-path", default="", help="SMPL-X model folder or file (for --body-model smplx)")
    p.add_argument("--no-warm-start", action="store_true", help="fit every frame from scratch")
    p.add_argument("--blend", default=None, help="where to save the .blend (default: OUT/blender/<rec>.blend)")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples per figure render (default: 16)")
    return p


# -- the extension ------------------------------------------------------------------------------
def _repo_folder(tmp: Path) -> Path:
    """A folder holding the extension folder under the name ``fz_blender_addon``."""
    if ROOT.name == EXTENSION_ID:
        return ROOT.parent
    repo = tmp / "repo"
    repo.mkdir(parents=True, exist_ok=True)
    link = repo / EXTENSION_ID
    if not link.exists():
        try:
            link.symlink_to(ROOT, target_is_directory=True)
        except OSError as e:
            raise BatchError(f"cannot link {link} -> {ROOT} ({e}); install the extension zip instead "
                             "(tools/build_extension.py) or run from a folder named fz_blender_addon") from e
    return repo


def enable_extension(tmp: Path):
    import addon_utils
    import bpy

    prefs = bpy.context.preferences
    for other in [m for m in prefs.addons.keys() if m.endswith("." + EXTENSION_ID) and m != MODULE]:
        addon_utils.disable(other, default_set=False)  # another copy would clash with this one
        print(f"{PROG}: note: disabled {other} for this run (using {ROOT})", file=sys.stderr)
    repo = prefs.extensions.repos.new(name=REPO, module=REPO, custom_directory=str(_repo_folder(tmp)), source="USER")
    mod = addon_utils.enable(MODULE, default_set=True, handle_error=_raise)
    if mod is None or MODULE not in prefs.addons:
        raise BatchError(f"cannot enable the extension {MODULE} from {ROOT}")
    return repo


def _raise(exc):
    raise BatchError(f"cannot enable the extension from {ROOT}: {type(exc).__name__}: {exc}") from exc


def disable_extension(repo) -> None:
    import addon_utils
    import bpy

    try:
        addon_utils.disable(MODULE, default_set=True)
    finally:
        if repo is not None:  # removing it re-disables its (disabled) add-on: quiet that note
            import contextlib
            import io

            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    bpy.context.preferences.extensions.repos.remove(repo)
            except (RuntimeError, ReferenceError, TypeError):
                pass


def _call(op, what: str, **kwargs):
    """Run an operator; its ERROR reports become a ``BatchError``."""
    try:
        return op(**kwargs)
    except RuntimeError as e:
        msg = str(e).strip()
        msg = msg[len("Error: "):] if msg.startswith("Error: ") else msg
        raise BatchError(f"{what}: {msg}") from None


# -- the run --------------------------------------------------------------------------------------
def run(args) -> int:
    import importlib

    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)  # no default cube, light and camera in the saved .blend
    scene = bpy.context.scene
    prox = importlib.import_module(f"{MODULE}.core.data.prox")
    errors = importlib.import_module(f"{MODULE}.core.errors")
    writer = importlib.import_module(f"{MODULE}.core.data.writer")
    rig_builder = importlib.import_module(f"{MODULE}.fz_blender_addon.rig_builder")
    args.method = importlib.import_module(f"{MODULE}.core.fit.config").canonical_method(args.method)  # "ours" too
    out = Path(args.out).resolve()
    try:
        ds = prox.ProxDataset(args.data)
        ds.recording_dir(args.recording)
        names = ds.select(args.recording, args.frames)
    except errors.FZError as e:
        raise BatchError(str(e)) from None
    names = shard_frames(names, args.shard)
    label = f"{args.method} {args.recording}" + (f" shard {args.shard[0]}/{args.shard[1]}" if args.shard else "")
    if not names:
        print(f"{PROG}: {label}: no frames in this shard, nothing to do", file=sys.stderr)
        return 0
    done = [n for n in names if writer.is_done(out, args.recording, n)]
    if done and not (args.resume or args.overwrite):
        raise BatchError(f"{out / args.recording}: {len(done)} of the {len(names)} selected frame(s) are already "
                         f"fitted (e.g. {done[0]}); use --resume to skip them or --overwrite to replace them")

    prefs = bpy.context.preferences.addons[MODULE].preferences
    prefs.body_model, prefs.quality = args.body_model, args.quality
    if args.model_path:
        prefs.smplx_model_dir = os.path.abspath(args.model_path)
    p = scene.fz_fit
    p.data_root, p.recording, p.frames = os.path.abspath(args.data), args.recording, names[0]
    try:
        p.method = args.method
    except TypeError:
        raise BatchError(f"unknown method '{args.method}' (the extension fits: "
                         + ", ".join(i.identifier for i in p.bl_rna.properties["method"].enum_items) + ")") from None
    p.overrides = "; ".join(args.set)
    p.results_root = ""

    t0 = time.monotonic()
    engine = None
    if args.workers > 0 or args.scheduler:
        engine = fit_with_engine(args, names, out)
        names = [n for n in names if writer.is_done(out, args.recording, n)]
        if not names:
            raise BatchError(f"fit {label}: none of the frames could be fitted")
    _call(bpy.ops.fz.import_scene, "import the scene")
    _call(bpy.ops.fz.fit_sequence, f"fit {label}", frames=",".join(names), output=str(out),
          resume=bool(args.resume) or engine is not None, overwrite=bool(args.overwrite) and engine is None,
          warm_start=not args.no_warm_start)
    body = next((o for o in reversed(rig_builder.bodies(scene, args.recording)) if o.get("fz_method") == args.method),
                None)
    if body is None:
        raise BatchError(f"fit {label}: no body was built")
    status = list(body.get("fz_status", []))
    fitted, skipped = status.count("fitted"), status.count("skipped")
    failed = len(names) - fitted - skipped
    if engine is not None:  # the body read the engine's results back: count what the engine did
        fitted, failed, skipped = engine["fitted"], engine["failed"], engine["skipped"]
    stem = args.recording + (f"_shard{args.shard[0]}of{args.shard[1]}" if args.shard else "")
    figure = None
    if args.figure:
        scene.frame_set(min(rig_builder.frame_numbers(body)))
        figure = out / "blender" / f"{stem}_figure.png"
        rig_builder.select_only(bpy.context, [body], active=body)
        _call(bpy.ops.fz.render_figure, "render the figure", filepath=str(figure), samples=int(args.samples))
    blend = Path(args.blend).resolve() if args.blend else out / "blender" / f"{stem}.blend"
    blend.parent.mkdir(parents=True, exist_ok=True)
    _call(bpy.ops.wm.save_as_mainfile, "save the .blend", filepath=str(blend), check_existing=False)
    secs = time.monotonic() - t0
    print(f"{PROG}: {label}: {fitted} fitted, {skipped} skipped (already done), {failed} failed in {secs:.0f} s; "
          f"results in {out}; blend {blend}" + (f"; figure {figure}" if figure else ""), file=sys.stderr)
    return 0


def fit_with_engine(args, names: list, out: Path) -> dict:
    """Fit ``names`` into ``out`` with the engine's Dask job (``core.fit.distributed``), on a local
    cluster of ``--workers`` processes or on ``--scheduler``; returns its counts.

    The engine is imported from this folder as the package ``core`` (not the extension's copy), so
    that worker processes can import the tasks and unpickle the config (the method with the
    extension's quality preset, then ``--set``). Dask is imported here only: without --workers / --scheduler this
    script needs none of it, as the Blender zips do not bundle it."""
    import importlib

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    try:
        from core.fit import distributed as D
    except ImportError as e:
        raise BatchError(f"cannot import the engine from {ROOT} ({e})") from None
    from core.errors import FZError
    from core.fit.config import load_config

    # the extension's quality preset, then --set; loaded by the engine's copy of the config code,
    # so that the workers can unpickle it
    tasks_mod = importlib.import_module(f"{MODULE}.fz_blender_addon.tasks")
    try:
        cfg = load_config(args.method, [*tasks_mod.QUALITY_OVERRIDES.get(args.quality, ()), *args.set])
    except FZError as e:  # a bad method or override
        raise BatchError(str(e)) from None
    kwargs = {"model_path": os.path.abspath(args.model_path)} if args.model_path else {}
    # the job writes into ROOT/<key>: here the key is the name of this method's folder OUT
    job = D.FitJob(data=os.path.abspath(args.data), root=str(out.parent), configs={out.name: cfg},
                   body_model=args.body_model, model_kwargs=kwargs, overwrite=bool(args.overwrite),
                   warm_start=not args.no_warm_start)
    # frames of one task stay sequential (warm starts): chunks, each warm-started by its overlap
    # frame, are what lets several workers share the recording
    chunk = args.chunk or (-(-len(names) // args.workers) if args.workers > 0 and not args.scheduler else 0)
    tasks = D.chunk_tasks(out.name, args.recording, names, chunk)
    try:
        client, close = D.open_client(workers=args.workers or None, scheduler=args.scheduler)
    except FZError as e:  # missing dask, an unreachable scheduler
        raise BatchError(str(e)) from None
    try:
        tally = D.run_job(job, tasks, client)
    finally:
        close()
        D.clean_job(job, [out.name])
    for line in [*tally.messages, *tally.task_errors]:
        print(f"{PROG}: {line}", file=sys.stderr)
    if tally.task_errors:
        raise BatchError(f"the engine's task failed: {tally.task_errors[0]}")
    return tally.counts()


def main(argv=None) -> int:
    argv = list(sys.argv if argv is None else argv)
    try:
        args = build_parser().parse_args(_own_args(argv))
    except SystemExit as e:  # argparse: --help (0) or bad arguments (2)
        return int(e.code or 0)
    tmp = Path(tempfile.mkdtemp(prefix="fz_batch_"))
    if "bpy" not in sys.modules:  # plain Python: a private Blender user folder, the engine's usual cache
        os.environ.setdefault("BLENDER_USER_RESOURCES", str(tmp / "blender_user"))
        os.environ.setdefault("FZ_CACHE_DIR", str(Path.home() / ".cache" / "fz_fit"))
    repo = None
    try:
        try:
            import bpy  # noqa: F401
        except ImportError:
            raise BatchError("the bpy module is not installed: run `blender -b -P batch_fit.py -- ...` "
                             "or install the pinned requirements (bpy)") from None
        repo = enable_extension(tmp)
        return run(args)
    except BatchError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # noqa: BLE001 - a batch must fail with a message and a non-zero status
        import traceback

        traceback.print_exc()
        print(f"{PROG}: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    finally:
        if repo is not None or MODULE in sys.modules:
            try:
                disable_extension(repo)
            except Exception as e:  # noqa: BLE001
                print(f"{PROG}: warning: could not disable the extension ({e})", file=sys.stderr)
        shutil.rmtree(tmp, ignore_errors=True)


def _own_args(argv: list[str]) -> list[str]:
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    if "bpy" in sys.modules:  # inside Blender without "--": Blender's own arguments, not ours
        return []
    return argv[1:]


if __name__ == "__main__":
    sys.exit(main())
