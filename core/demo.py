"""``fz demo``: the main job on the embedded default data.

Today: the body models (sizes, BODY_25 sanity, a picture). Each capability that lands adds its
step here (synthetic recording -> fits by the three methods -> tables).
"""
from __future__ import annotations

from pathlib import Path


def register(p):
    p.add_argument("--out", default="out/demo", help="output folder")


def run(args):
    from types import SimpleNamespace

    from .body.show import run_models

    out = Path(args.out)
    print("== body models ==")
    run_models(SimpleNamespace(out=str(out / "models"), smplx=None))
    return 0
