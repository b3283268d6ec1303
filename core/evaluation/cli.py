"""``fz eval --data DIR --results OUT_ROOT [--out DIR]``: the paper's tables over fitted results.

OUT_ROOT holds one sub-folder per method (each the ``--out`` of ``fz fit``). Writes to ``--out``
(default ``OUT_ROOT/eval``): ``report.md`` (all tables), ``overall.csv``, ``by_scene_type.csv``,
``by_visibility.csv``, ``ablations.csv``, ``timing.csv``, the failure statistics (median, 90th
percentile, share of frames over 250 mm JPE, failed and ``implausible`` frames) ``failures.csv``,
``failures_by_scene_type.csv``, ``failures_by_visibility.csv``, ``per_frame.csv``,
``by_visibility.png``, and ``worst_frames.md`` with ``worst_frames/*.png``: the ``--worst`` frames
of ``--worst-method`` with the highest JPE, each as the colour image with its keypoints and the
fitted body over the scan.
"""
from __future__ import annotations

import sys
from pathlib import Path


def register(parser) -> None:
    parser.add_argument("--data", required=True, help="the PROX-layout dataset the results were fitted on")
    parser.add_argument("--results", required=True, help="folder with one sub-folder of fz fit results per method")
    parser.add_argument("--out", default=None, help="where to write the tables and the plot (default RESULTS/eval)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--worst", type=int, default=12, metavar="N",
                        help="frames on the worst-frames page (highest JPE first; 0: no page; default 12)")
    parser.add_argument("--worst-method", default=None, metavar="METHOD",
                        help="the method whose worst frames are shown (default fz-tsv when present, else the first)")


TITLES = {"overall": "Overall", "by_scene_type": "By scene type", "by_visibility": "By visible part of the body",
          "ablations": "Ablations", "timing": "Running time", "failures": "Failures",
          "failures_by_scene_type": "Failures by scene type", "failures_by_visibility": "Failures by visible part of the body"}
FAILURES_NOTE = ("Means hide broken frames: the median, the 90th percentile (p90) and the share of fitted frames with "
                 "JPE over 250 mm show them. `failed`: frames without a fitted body; `implausible`: bodies flagged "
                 "outside the human range; `unsupported`: bodies flagged floating above or sunk into the scene; "
                 "`recovered`: warm-started frames whose fit went wrong and was "
                 "replaced by a fresh start's; `mirrored labels`: frames fitted to their keypoints with left and right "
                 "exchanged; the last share counts failed frames (with ground truth) as over 250 mm.")


def run(args) -> int:
    from ..data import ProxDataset
    from ..data.atomic import atomic_write_text
    from ..errors import InputFileError
    from .collect import collect, method_dirs
    from .plot import plot_by_visibility
    from .tables import build_tables, per_frame_csv
    from .worst_frames import write_worst_frames

    ds = ProxDataset(args.data)
    root = Path(args.results)
    if not root.is_dir():
        raise InputFileError(root, "results folder not found")
    if not method_dirs(root):
        raise InputFileError(root, "no fz fit results inside (expected one sub-folder per method)")
    rows = collect(ds, root, progress=not args.no_progress)
    if not rows:
        raise InputFileError(root, "no per-frame metrics found (<method>/<rec>/metrics/*.json)")
    out = Path(args.out) if args.out else root / "eval"
    out.mkdir(parents=True, exist_ok=True)
    tables = build_tables(rows)
    parts = [f"# FZ Fit evaluation\n\nData: `{ds.root}`; results: `{root}`; {len(rows)} frame result(s). "
             "Distances in mm (PM also as the reference's mean squared distance in 1e-3 m^2); NC / VNC in %; "
             "means over successfully fitted frames.\n"]
    page = None
    if args.worst > 0:
        page = write_worst_frames(ds, rows, root, out, method=args.worst_method, count=args.worst)
    for name, (md, csv_text, _) in tables.items():
        atomic_write_text(out / f"{name}.csv", csv_text)
    parts.append(f"## {TITLES['overall']}\n\n{tables['overall'][0]}\n")
    link = f" The worst frames, as pictures: [{page.name}]({page.name})." if page is not None else ""
    parts.append(f"## {TITLES['failures']}\n\n{FAILURES_NOTE}{link}\n\n{tables['failures'][0]}\n")
    for name in ("failures_by_scene_type", "failures_by_visibility"):
        parts.append(f"### {TITLES[name]}\n\n{tables[name][0]}\n")
    for name in ("by_scene_type", "by_visibility", "ablations", "timing"):
        parts.append(f"## {TITLES[name]}\n\n{tables[name][0]}\n")
    atomic_write_text(out / "per_frame.csv", per_frame_csv(rows))
    plot_by_visibility(tables["by_visibility"][2], rows, out / "by_visibility.png")
    report = "\n".join(parts)
    atomic_write_text(out / "report.md", report)
    print(report)
    print(f"fz eval: tables and plot written to {out}", file=sys.stderr)
    return 0
