"""``fz eval --data DIR --results OUT_ROOT [--out DIR]``: the paper's tables over fitted results.

OUT_ROOT holds one sub-folder per method (each the ``--out`` of ``fz fit``). Writes to ``--out``
(default ``OUT_ROOT/eval``): ``report.md`` (all tables), ``overall.csv``, ``by_scene_type.csv``,
``by_visibility.csv``, ``ablations.csv``, ``timing.csv``, ``per_frame.csv`` and
``by_visibility.png``.
"""
from __future__ import annotations

import sys
from pathlib import Path


def register(parser) -> None:
    parser.add_argument("--data", required=True, help="the PROX-layout dataset the results were fitted on")
    parser.add_argument("--results", required=True, help="folder with one sub-folder of fz fit results per method")
    parser.add_argument("--out", default=None, help="where to write the tables and the plot (default RESULTS/eval)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


TITLES = {"overall": "Overall", "by_scene_type": "By scene type", "by_visibility": "By visible part of the body",
          "ablations": "Ablations", "timing": "Running time"}


def run(args) -> int:
    from ..data import ProxDataset
    from ..data.atomic import atomic_write_text
    from ..errors import InputFileError
    from .collect import collect, method_dirs
    from .plot import plot_by_visibility
    from .tables import build_tables, per_frame_csv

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
    for name, (md, csv_text, _) in tables.items():
        parts.append(f"## {TITLES[name]}\n\n{md}\n")
        atomic_write_text(out / f"{name}.csv", csv_text)
    atomic_write_text(out / "per_frame.csv", per_frame_csv(rows))
    plot_by_visibility(tables["by_visibility"][2], rows, out / "by_visibility.png")
    report = "\n".join(parts)
    atomic_write_text(out / "report.md", report)
    print(report)
    print(f"fz eval: tables and plot written to {out}", file=sys.stderr)
    return 0
