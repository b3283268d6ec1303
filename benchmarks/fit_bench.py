"""``fz bench``: where the fitting time goes, measured on this machine.

    fz bench [--data DIR] [--recordings A,B] [--frames 3] [--methods smplify-d,prox-d,fz-tsv]
             [--body-model smplx [--model-path SMPLX_NEUTRAL.npz]]
             [--variant NAME[@METHODS]=KEY=VALUE;KEY=VALUE ...] [--variant-methods fz-tsv]
             [--fz-dims 32,48,64,96] [--scan-points 500,1000,2000,4000] [--out out/bench]

What it measures, all in one run on the same frames:

* **fits**: per method, the first frame of each recording from scratch ("cold") and the next
  ``--frames - 1`` frames warm-started from the previous fit ("warm"); seconds per stage and per
  term (forward passes; the rest of a stage is the backward pass and L-BFGS), evaluations per
  stage, the process's peak memory during the method's fits, and, when the data has ground
  truth, V2V and JPE. Methods run in turn on each frame, so machine noise hits them alike.
* **SMPL-X** (``--body-model smplx``): every method also with SMPL-X (10,475 vertices), next to
  Anny on the same frames, labelled ``METHOD (smplx)``; the model file is ``--model-path`` or,
  without one, the tests' synthetic SMPL-X file (``tests/smplx_synthetic.py``: SMPL-X's vertex,
  face and joint counts, a tube body instead of SMPL-X's surface), written into OUT.
* **variants** (``--variant``): the same methods with config overrides, e.g. the engine before
  an optimisation, for a before/after table of time and accuracy in the same run.
* **free zone**: the geometric zone and FZNet (shipped weights) on one frame, and the growth of
  the fit time with the free-zone grid (``--fz-dims``) and with the scan points used
  (``--scan-points``).
* **scene preparation**: per scene, with the shipped SDF and with the SDF computed.

Writes ``OUT/bench.md`` (tables), ``OUT/bench.json`` (every number) and ``OUT/bench_scaling.png``.
Without ``--data`` it makes the demo synthetic set (``fz synth --preset demo``) in ``OUT/data``.
Timings are medians over frames; the machine's load is printed with them (a 2-core machine
with another busy process easily doubles them).
"""
from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

HELP = "time every fitting stage and term (a source checkout's benchmark)"
DEFAULT_METHODS = "smplify-d,prox-d,fz-tsv"


def register(parser) -> None:
    parser.add_argument("--data", default=None, help="PROX-layout dataset (default: the demo set made in OUT/data)")
    parser.add_argument("--recordings", default=None, help="recordings, comma separated (default: up to 4, one per scene type)")
    parser.add_argument("--frames", type=int, default=3, help="frames per recording: the first cold, the rest warm-started")
    parser.add_argument("--methods", default=DEFAULT_METHODS, help="methods, comma separated")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME[@METHODS]=KEY=VALUE;...",
                        help="also run METHODS (default --variant-methods) with these overrides, reported as METHOD [NAME]")
    parser.add_argument("--variant-methods", default="fz-tsv", help="methods the variants apply to")
    parser.add_argument("--fz-dims", default="32,48,64,96", help="free-zone grid sizes for the scaling table ('' to skip)")
    parser.add_argument("--scan-points", default="500,1000,2000,4000",
                        help="scan points used by the depth terms, for the scaling table ('' to skip)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override for every method")
    parser.add_argument("--body-model", default="anny", choices=("anny", "smplx"),
                        help="smplx: fit every method with SMPL-X too, next to Anny (default: Anny only)")
    parser.add_argument("--model-path", default=None,
                        help="SMPL-X model file or folder (default: the tests' synthetic SMPL-X file, same sizes)")
    parser.add_argument("--out", default="out/bench", help="report folder")


# -- measuring helpers ---------------------------------------------------------------------------
def reset_peak_memory() -> bool:
    """Reset the process's peak-RSS counter (Linux ``clear_refs``); False where not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_memory_mb() -> float:
    """The process's peak resident memory since the last reset, MiB (VmHWM, else ru_maxrss)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / (1024.0 * 1024.0) if sys.platform == "darwin" else r / 1024.0


def load_average() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def median(xs) -> float:
    xs = [x for x in xs if x is not None]
    return float(statistics.median(xs)) if xs else float("nan")


def timed(fn, repeat: int = 3) -> tuple[float, object]:
    """(median seconds over ``repeat`` calls, last result)."""
    ts, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return median(ts), out


# -- the runs -----------------------------------------------------------------------------------
def _pick_recordings(ds, spec: str | None) -> list[str]:
    if spec:
        return [r.strip() for r in spec.split(",") if r.strip()]
    recs, seen = [], set()
    for r in ds.recordings():  # one per scene type (the synthetic names start with it)
        kind = ds.scene_name(r)
        kind = "".join(ch for ch in kind if not ch.isdigit())
        if kind not in seen:
            seen.add(kind)
            recs.append(r)
    return recs[:4]


def _accuracy(res, gt) -> dict:
    """V2V (only against ground truth of the same body model's mesh) and JPE (BODY_25), mm."""
    if gt is None:
        return {}
    from core.metrics import jpe, v2v

    out = {"jpe": jpe(res.body25, gt["body25_world"])}
    if len(res.vertices) == len(gt["vertices_world"]):
        out["v2v"] = v2v(res.vertices, gt["vertices_world"])
    return out


def smplx_model(path: str | None, out: Path, progress=print):
    """The SMPL-X model to time: ``path``, or the tests' synthetic file (written into ``out``)."""
    from core.body import load_body_model

    if path is None:
        sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
        from smplx_synthetic import write_synthetic_smplx

        path = str(write_synthetic_smplx(out / "smplx_synthetic" / "SMPLX_NEUTRAL.npz"))
        progress(f"fz bench: SMPL-X: the tests' synthetic model file {path} (SMPL-X's sizes, not its surface)")
    t0 = time.perf_counter()
    model = load_body_model("smplx", progress=progress, model_path=path)
    return model, path, time.perf_counter() - t0


def run_fits(ds, recordings, n_frames, runs, model, progress=print, models: dict | None = None) -> dict:
    """Fit every (label, config) of ``runs`` on the frames; methods in turn on each frame.
    ``models``: label -> body model for the runs that do not fit ``model``.

    Returns label -> {"cold": [records], "warm": [records], "peak_mb": float}; a record has
    total, stages, terms, evaluations and the accuracy (when there is ground truth)."""
    from core.fit.fitting import fit_frame_in_sequence
    from core.fit.scene_prep import prepare_scene

    out = {label: {"cold": [], "warm": [], "peak_mb": 0.0} for label, _ in runs}
    for rec in recordings:
        prep = prepare_scene(ds.load_scene(ds.scene_name(rec)), calibration=ds.calibration())
        names = ds.frames(rec)[:n_frames]
        frames = [(ds.load_frame(rec, n, with_color=False), ds.ground_truth(rec, n)) for n in names]
        prev = {label: None for label, _ in runs}
        zone = {label: None for label, _ in runs}
        for k, (frame, gt) in enumerate(frames):
            nxt = frames[k + 1][0] if k + 1 < len(frames) else None
            for label, cfg in runs:
                reset_peak_memory()
                # as ``fit_recording`` does: the next frame's first free zone is built ahead
                res, next_zone = fit_frame_in_sequence(frame, prep, (models or {}).get(label, model), cfg,
                                                       init=prev[label], next_frame=nxt,
                                                       zone=zone[label] if prev[label] is not None else None)
                # a zone still being built ahead must not run on into the next method's fit: wait for
                # it here and count the wait as this fit's (a sequence would wait at the next frame)
                wait = next_zone.wait() if next_zone is not None else 0.0
                out[label]["peak_mb"] = max(out[label]["peak_mb"], peak_memory_mb())
                prev[label] = res.torch_params() if res.status == "ok" and "diverged" not in res.flags else None
                zone[label] = next_zone
                t = res.timings
                stages = dict(t["stages"])
                stages.update({f"{st}_background": v for st, v in t.get("background", {}).items()})
                if wait > 0.0005:
                    stages["wait_for_next_zone"] = wait
                record = {"recording": rec, "frame": frame.name, "total": t["total"] + wait, "stages": stages,
                          "terms": dict(t["terms"]), "evaluations": dict(t["evaluations"]),
                          "status": res.status, "flags": list(res.flags), **_accuracy(res, gt)}
                out[label]["warm" if k and "warm_start" in t else "cold"].append(record)
                progress(f"  {label:24s} {rec}/{frame.name}: {t['total']:.1f} s"
                         + (f", V2V {record['v2v']:.0f} mm" if "v2v" in record else ""))
    return out


def summarise(records: list[dict]) -> dict:
    """Medians of a list of fit records: total, per stage, per term, evaluations, accuracy."""
    if not records:
        return {}
    keys = lambda field: sorted({k for r in records for k in r[field]})  # noqa: E731
    s = {"n": len(records), "total": median(r["total"] for r in records),
         "stages": {k: median(r["stages"].get(k, 0.0) for r in records) for k in keys("stages")},
         "terms": {k: median(r["terms"].get(k, 0.0) for r in records) for k in keys("terms")},
         "evaluations": {k: median(r["evaluations"].get(k, 0) for r in records) for k in keys("evaluations")}}
    for m in ("v2v", "jpe"):
        vals = [r[m] for r in records if m in r]
        if vals:
            s[m] = float(sum(vals) / len(vals))
    return s


def free_zone_timings(ds, rec, model, dims, progress=print) -> dict:
    """Seconds of the geometric free zone and of FZNet at each grid size, on ``rec``'s first frame."""
    import torch

    from core.fit.scene_prep import prepare_scene
    from core.freezone.geometric import GeometricFreeZone

    prep = prepare_scene(ds.load_scene(ds.scene_name(rec)), calibration=ds.calibration())
    name = ds.frames(rec)[0]
    frame = ds.load_frame(rec, name)
    gt = ds.ground_truth(rec, name)
    if gt is not None:
        verts = torch.as_tensor(gt["vertices_world"], dtype=torch.float32)
        centre = gt["joints_world"][0]
    else:
        verts = None
        centre = frame.scan_world.mean(0)
    out = {"geometric": {}, "fznet": {}, "fznet_error": None}
    try:
        from core.freezone.provider import FZNetFreeZone

        fzn = FZNetFreeZone(threads=2)
        fzn.compute(centre, frame, prep, verts)  # load the weights, warm up
    except Exception as exc:  # noqa: BLE001 - reported, the bench goes on
        fzn, out["fznet_error"] = None, f"{type(exc).__name__}: {exc}"
    for d in dims:
        t, _ = timed(lambda: GeometricFreeZone(dim=d).compute(centre, frame, prep, verts))
        out["geometric"][d] = t
        if fzn is not None:
            fzn.dim = d
            fzn._cache.clear()  # time the encoders too, as at a new frame
            t, _ = timed(lambda: (fzn._cache.clear(), fzn.compute(centre, frame, prep, verts))[1])
            out["fznet"][d] = t
        progress(f"  free zone {d}^3: geometric {out['geometric'][d]:.3f} s"
                 + (f", FZNet {out['fznet'][d]:.3f} s" if d in out["fznet"] else ""))
    return out


def scaling(ds, rec, model, base_cfg_fn, dims, scan_points, progress=print) -> dict:
    """Cold fit seconds of fz-tsv on ``rec``'s first frame vs the free-zone grid and the scan points."""
    from core.fit.fitting import fit_frame
    from core.fit.scene_prep import prepare_scene

    prep = prepare_scene(ds.load_scene(ds.scene_name(rec)), calibration=ds.calibration())
    frame = ds.load_frame(rec, ds.frames(rec)[0], with_color=False)
    out = {"fz_dim": {}, "scan_points": {}, "scan_available": int(len(frame.scan_world))}
    for d in dims:
        res = fit_frame(frame, prep, model, base_cfg_fn([f"freezone.dim={d}"]))
        fz = sum(v for part in ("stages", "background") for k, v in res.timings.get(part, {}).items()
                 if k.endswith("_freezone"))
        out["fz_dim"][d] = {"total": res.timings["total"], "freezone": fz}
        progress(f"  fz-tsv, free zone {d}^3: {res.timings['total']:.1f} s (zone {fz:.2f} s)")
    for n in scan_points:
        res = fit_frame(frame, prep, model, base_cfg_fn([f"terms.scan_points={n}"]))
        out["scan_points"][n] = {"total": res.timings["total"],
                                 "depth_terms": sum(res.timings["terms"].get(k, 0.0) for k in ("s2m", "m2s"))}
        progress(f"  fz-tsv, {n} scan points: {res.timings['total']:.1f} s")
    return out


def scene_prep_timings(ds, recordings) -> list[dict]:
    """Per scene: prepare with its SDF file, and with the SDF computed (128^3, no disk cache)."""
    import dataclasses
    import tempfile

    from core.fit.scene_prep import prepare_scene

    rows, seen = [], set()
    for rec in recordings:
        name = ds.scene_name(rec)
        if name in seen:
            continue
        seen.add(name)
        scene = ds.load_scene(name)
        t_file, _ = timed(lambda: prepare_scene(scene, calibration=ds.calibration(), use_cache=False), repeat=1)
        bare = dataclasses.replace(scene, sdf=None)
        with tempfile.TemporaryDirectory() as tmp:
            t_comp, _ = timed(lambda: prepare_scene(bare, calibration=ds.calibration(), sdf_dim=128, cache_dir=tmp,
                                                    use_cache=False), repeat=1)
        rows.append({"scene": name, "faces": int(len(scene.faces)), "with_sdf_file": t_file, "sdf_computed": t_comp})
    return rows


# -- the report ---------------------------------------------------------------------------------
def _fmt(x, nd=2) -> str:
    return "-" if x is None or x != x else f"{x:.{nd}f}"


def write_report(out: Path, info: dict) -> None:
    """bench.md + bench.json (+ bench_scaling.png) in ``out``."""
    from core.data import atomic_write_json, atomic_write_text

    atomic_write_json(out / "bench.json", info)
    L = [f"# fz bench — {info['written']}", "",
         f"Machine: {info['machine']['cpu_count']} cores, torch {info['machine']['torch']} "
         f"({info['machine']['fit_threads']} thread(s) per fit), load average at start {info['load_start']}, "
         f"at end {info['load_end']}. Data: `{info['data']}`, recordings {', '.join(info['recordings'])}, "
         f"{info['frames']} frame(s) each (the first cold, the rest warm-started). Medians over frames.", ""]
    bm = info.get("body_models", {})
    if "smplx" in bm:
        a, x = bm["anny"], bm["smplx"]
        L += [f"Body models: Anny {a['vertices']} vertices, {a['faces']} faces; SMPL-X (`METHOD (smplx)`) "
              f"{x['vertices']} vertices, {x['faces']} faces, {x['volume_pairs']} volume pairs, from `{x['file']}` "
              f"(loaded in {x['load_s']:.1f} s). V2V only where the ground truth has the fitted model's vertices.", ""]
    S = info["summary"]
    L += ["## Per-frame time by method", "",
          "| method | cold s/frame | warm s/frame | evaluations cold | evaluations warm | peak memory MiB | V2V mm | JPE mm |",
          "|---|---|---|---|---|---|---|---|"]
    for label, s in S.items():
        c, w = s.get("cold", {}), s.get("warm", {})
        acc = [c.get(m) if c.get(m) is not None else None for m in ("v2v", "jpe")]
        L.append(f"| {label} | {_fmt(c.get('total'))} | {_fmt(w.get('total'))} | "
                 f"{_fmt(sum(c.get('evaluations', {}).values()), 0) if c else '-'} | "
                 f"{_fmt(sum(w.get('evaluations', {}).values()), 0) if w else '-'} | {_fmt(s['peak_mb'], 0)} | "
                 f"{_fmt(acc[0], 1)} | {_fmt(acc[1], 1)} |")
    L.append("")
    if info.get("ratios"):
        L += ["Ratios in this run: " + "; ".join(f"{k} {v:.2f}" for k, v in info["ratios"].items()), ""]
    L += ["V2V / JPE are means over the cold frames (ground truth of the synthetic data).", ""]
    for phase in ("cold", "warm"):
        labels = [lb for lb in S if S[lb].get(phase)]
        if not labels:
            continue
        stages = sorted({k for lb in labels for k in S[lb][phase]["stages"]},
                        key=lambda k: min(list(S[lb][phase]["stages"]).index(k) if k in S[lb][phase]["stages"] else 99 for lb in labels))
        L += [f"## Seconds per stage, {phase} frames", "", "| stage | " + " | ".join(labels) + " |",
              "|---|" + "---|" * len(labels)]
        for st in stages:
            name = st
            if st.endswith("_freezone"):
                name = f"{st} (part of {st[:-len('_freezone')]})"
            elif st.endswith("_freezone_background"):
                name = f"{st[:-len('_background')]} (built ahead in the background, not part of any stage)"
            elif st == "wait_for_next_zone":
                name = "waiting for the next frame's zone (part of the frame)"
            L.append(f"| {name} | " + " | ".join(_fmt(S[lb][phase]["stages"].get(st)) for lb in labels) + " |")
        L += ["", f"Evaluations per stage ({phase}): " + "; ".join(
            f"{lb}: " + ", ".join(f"{k} {v:.0f}" for k, v in S[lb][phase]["evaluations"].items()) for lb in labels), ""]
        terms = sorted({k for lb in labels for k in S[lb][phase]["terms"]})
        L += [f"## Seconds per term (forward passes, summed over a frame), {phase} frames", "",
              "| term | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
        for t in terms:
            L.append(f"| {t} | " + " | ".join(_fmt(S[lb][phase]["terms"].get(t), 3) for lb in labels) + " |")
        L += ["", "`model` is the body model's forward pass; the rest of a stage's time is the backward "
                  "pass, L-BFGS and the visibility / correspondence refreshes.", ""]
    fz = info.get("freezone")
    if fz:
        L += ["## Free zone", "", "| grid | geometric s | FZNet s |", "|---|---|---|"]
        for d in fz["geometric"]:
            L.append(f"| {d}^3 | {_fmt(fz['geometric'][d], 3)} | {_fmt(fz['fznet'].get(d), 3)} |")
        if fz.get("fznet_error"):
            L.append(f"\nFZNet not timed: {fz['fznet_error']}")
        L.append("")
    sc = info.get("scaling")
    if sc:
        L += ["## How the time grows", "", f"Ours, one cold frame ({sc['recording']}).", "",
              "| free-zone grid | fit s | free zone s (all stages) |", "|---|---|---|"]
        for d, v in sc["fz_dim"].items():
            L.append(f"| {d}^3 | {_fmt(v['total'])} | {_fmt(v['freezone'])} |")
        L += ["", f"| scan points (of {sc['scan_available']}) | fit s | s2m + m2s s |", "|---|---|---|"]
        for n, v in sc["scan_points"].items():
            L.append(f"| {n} | {_fmt(v['total'])} | {_fmt(v['depth_terms'], 3)} |")
        L += ["", "![scaling](bench_scaling.png)", ""]
    if info.get("scene_prep"):
        L += ["## Scene preparation", "", "| scene | faces | with its SDF file s | SDF computed (128^3) s |", "|---|---|---|---|"]
        for r in info["scene_prep"]:
            L.append(f"| {r['scene']} | {r['faces']} | {_fmt(r['with_sdf_file'])} | {_fmt(r['sdf_computed'])} |")
        L.append("")
    atomic_write_text(out / "bench.md", "\n".join(L) + "\n")
    if sc:
        _plot_scaling(out / "bench_scaling.png", sc)


def _plot_scaling(path: Path, sc: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    d = sorted(sc["fz_dim"])
    ax[0].plot(d, [sc["fz_dim"][k]["total"] for k in d], "o-", label="fit")
    ax[0].plot(d, [sc["fz_dim"][k]["freezone"] for k in d], "s--", label="free zone")
    ax[0].set_xlabel("free-zone grid (nodes per axis)")
    ax[0].set_ylabel("seconds")
    ax[0].legend()
    n = sorted(sc["scan_points"])
    ax[1].plot(n, [sc["scan_points"][k]["total"] for k in n], "o-", label="fit")
    ax[1].plot(n, [sc["scan_points"][k]["depth_terms"] for k in n], "s--", label="s2m + m2s")
    ax[1].set_xlabel("scan points used")
    ax[1].legend()
    fig.suptitle("fz-tsv, one cold frame")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


# -- entry ------------------------------------------------------------------------------------------
def _parse_variants(specs, default_methods: str) -> list[tuple[str, list[str], list[str]]]:
    """``NAME[@M1,M2]=KEY=VALUE;KEY=VALUE`` -> (name, methods, overrides)."""
    from core.errors import ParameterError

    out = []
    for spec in specs:
        if "=" not in spec:
            raise ParameterError(f"--variant {spec!r}: expected NAME[@METHODS]=KEY=VALUE;KEY=VALUE")
        name, sets = spec.split("=", 1)
        name, _, methods = name.partition("@")
        methods = [m.strip() for m in (methods or default_methods).split(",") if m.strip()]
        out.append((name.strip(), methods, [s.strip() for s in sets.split(";") if s.strip()]))
    return out


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def run(args) -> int:
    import datetime

    import torch

    from core.body import load_body_model
    from core.data import ProxDataset
    from core.fit.config import load_config

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model = load_body_model("anny")
    data = args.data
    if data is None:
        data = out / "data"
        if not (data / "synth.json").is_file():
            import dataclasses

            from core.synth.generate import PRESETS, generate

            print(f"fz bench: making the demo synthetic set in {data}", file=sys.stderr)
            generate(data, dataclasses.replace(PRESETS["demo"], seed=11, frames_per_recording=max(args.frames, 1)),
                     model=model, progress=False, overwrite=True)
    ds = ProxDataset(data)
    recordings = _pick_recordings(ds, args.recordings)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    runs = []
    for m in methods:  # a method name or a config .toml path, labelled by the config's method
        cfg = load_config(m, args.set)
        runs.append((cfg.method, cfg))
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    models, body_models = {}, {"anny": {"vertices": int(model.num_vertices), "faces": int(len(model.faces))}}
    if args.body_model == "smplx":
        sx, sx_path, sx_load = smplx_model(args.model_path, out, progress=log)
        body_models["smplx"] = {"vertices": int(sx.num_vertices), "faces": int(len(sx.faces)), "file": sx_path,
                                "volume_pairs": int(len(sx.volume_pairs)), "load_s": sx_load}
        for label, cfg in list(runs):
            models[f"{label} (smplx)"] = sx
            runs.append((f"{label} (smplx)", cfg))
    for name, vmethods, sets in _parse_variants(args.variant, args.variant_methods):
        for m in vmethods:
            runs.append((f"{m} [{name}]", load_config(m, list(args.set) + sets)))
    info = {"written": datetime.datetime.now().isoformat(timespec="seconds"), "data": str(data),
            "recordings": recordings, "frames": args.frames, "load_start": load_average(),
            "machine": {"cpu_count": os.cpu_count(), "torch": torch.__version__,
                        "fit_threads": runs[0][1].optim.threads},
            "body_models": body_models, "configs": {label: cfg.to_dict() for label, cfg in runs}}
    log(f"fz bench: {len(runs)} configuration(s) x {len(recordings)} recording(s) x {args.frames} frame(s)")
    fits = run_fits(ds, recordings, args.frames, runs, model, progress=log, models=models)
    info["fits"] = fits
    info["summary"] = {label: {"cold": summarise(v["cold"]), "warm": summarise(v["warm"]), "peak_mb": v["peak_mb"]}
                       for label, v in fits.items()}
    S = info["summary"]
    ratios = {}
    if "fz-tsv" in S and "prox-d" in S:
        for phase in ("cold", "warm"):
            if S["fz-tsv"][phase] and S["prox-d"][phase]:
                ratios[f"fz-tsv / PROX-D ({phase})"] = S["fz-tsv"][phase]["total"] / S["prox-d"][phase]["total"]
    for label in models:
        base = label[:-len(" (smplx)")]
        for phase in ("cold", "warm"):
            if S.get(label, {}).get(phase) and S.get(base, {}).get(phase):
                ratios[f"{base}: SMPL-X / Anny ({phase})"] = S[label][phase]["total"] / S[base][phase]["total"]
    info["ratios"] = ratios
    info["load_end"] = load_average()
    write_report(out, info)  # the fits are the long part: on disk before the rest
    dims, scans = _ints(args.fz_dims), _ints(args.scan_points)
    if dims:
        log("fz bench: free zone")
        info["freezone"] = free_zone_timings(ds, recordings[0], model, dims, progress=log)
    if dims or scans:
        log("fz bench: scaling")
        sc = scaling(ds, recordings[0], model, lambda sets: load_config("fz-tsv", list(args.set) + sets), dims, scans,
                     progress=log)
        sc["recording"] = recordings[0]
        info["scaling"] = sc
    log("fz bench: scene preparation")
    info["scene_prep"] = scene_prep_timings(ds, recordings)
    info["load_end"] = load_average()
    write_report(out, info)
    print((out / "bench.md").read_text())
    print(f"fz bench: report in {out / 'bench.md'} and {out / 'bench.json'}", file=sys.stderr)
    return 0
