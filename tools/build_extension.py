"""Build the FZ Fit extension zip with Blender's own extension tool, then validate it.

    .venv/bin/python tools/build_extension.py [--output-dir dist] [--split-platforms]

Blender's command-line tool ``blender_ext.py`` ships inside the bpy wheel
(``<site-packages>/bpy/<version>/scripts/addons_core/bl_pkg/cli/blender_ext.py``) and runs under
plain Python; ``$FZ_BLENDER_EXT`` may point at another copy. Steps: ``validate`` the source folder
(the repository root, which holds ``blender_manifest.toml``), ``build`` into the output folder
(created if missing; the manifest's ``[build] paths_exclude_pattern`` keeps tests, the virtual
environment and caches out), ``validate`` every zip built, and check that no zip holds a
development-only path. Exits non-zero with the tool's message on any failure.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import time
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Path components that must never end up in the zip.
FORBIDDEN_PARTS = {"tests", ".venv", "__pycache__", ".git", ".pytest_cache", ".ci", "tools", "benchmarks"}
FORBIDDEN_SUFFIXES = (".pyc", ".pyo")
# Data of the licensed SMPL-X model (the user's SMPLX_*.npz/.pkl and anything derived from it,
# such as its cached volume pairs) may never ship: it lives in the user's cache (core/paths.py).
LICENSED_SUFFIXES = (".npz", ".npy", ".pkl", ".json")


def licensed_model_data(name: str) -> bool:
    """True for a zip member that looks like SMPL-X model data (an array or pickle with
    ``smplx`` in its file name, e.g. ``SMPLX_NEUTRAL.npz``, ``smplx_neutral_<hash>.npy``)."""
    base = name.rsplit("/", 1)[-1].lower()
    return "smplx" in base and base.endswith(LICENSED_SUFFIXES)


class BuildError(RuntimeError):
    pass


def find_blender_ext() -> Path:
    """Path of Blender's ``blender_ext.py`` (``$FZ_BLENDER_EXT`` or the one in the bpy wheel)."""
    env = os.environ.get("FZ_BLENDER_EXT")
    if env:
        path = Path(env)
        if not path.is_file():
            raise BuildError(f"{path}: FZ_BLENDER_EXT does not name a file")
        return path
    spec = importlib.util.find_spec("bpy")  # locates the package without importing Blender
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("the bpy module is not installed: cannot find Blender's blender_ext.py "
                         "(install the pinned requirements or set FZ_BLENDER_EXT)")
    found = []
    for location in spec.submodule_search_locations:
        found += sorted(Path(location).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise BuildError(f"no blender_ext.py under {list(spec.submodule_search_locations)}")
    return found[-1]


def _run_tool(tool: Path, *args: str) -> str:
    proc = subprocess.run([sys.executable, str(tool), *args], capture_output=True, text=True)
    output = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise BuildError(f"blender_ext {args[0]} failed (exit {proc.returncode}):\n{output}")
    return output


def validate(path, tool: Path | None = None) -> str:
    """Validate a source folder or a built zip with Blender's tool; returns its output."""
    return _run_tool(tool or find_blender_ext(), "validate", str(path))


def check_zip(path) -> list[str]:
    """The zip's file names; ``BuildError`` if one is a development-only path."""
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    bad = [n for n in names if FORBIDDEN_PARTS & {p for p in n.split("/") if p} or n.endswith(FORBIDDEN_SUFFIXES)]
    if bad:
        shown = ", ".join(bad[:8]) + (" ..." if len(bad) > 8 else "")
        raise BuildError(f"{path}: holds development-only paths ({shown}); "
                         "fix [build] paths_exclude_pattern in blender_manifest.toml")
    licensed = [n for n in names if licensed_model_data(n)]
    if licensed:
        raise BuildError(f"{path}: holds SMPL-X model data ({', '.join(licensed[:8])}), which is licensed to "
                         "the user and may not ship; it belongs in the user's cache")
    if "blender_manifest.toml" not in names or "__init__.py" not in names:
        raise BuildError(f"{path}: no blender_manifest.toml / __init__.py at the top of the zip")
    return names


def manifest(source=ROOT) -> dict:
    with open(Path(source) / "blender_manifest.toml", "rb") as f:
        return tomllib.load(f)


def build(source=ROOT, output_dir=None, split_platforms: bool = False) -> list[Path]:
    """Validate ``source``, build its zip(s) into ``output_dir`` (default ``<source>/dist``),
    validate and check them; returns the zip paths."""
    source = Path(source).resolve()
    output_dir = Path(output_dir) if output_dir is not None else source / "dist"
    output_dir = output_dir.resolve()
    tool = find_blender_ext()
    validate(source, tool)
    output_dir.mkdir(parents=True, exist_ok=True)  # the tool needs it to exist
    meta = manifest(source)
    stem = f"{meta['id']}-{meta['version']}"
    started = time.time()
    args = ["build", "--source-dir", str(source), "--output-dir", str(output_dir)]
    if split_platforms:
        args.append("--split-platforms")
    _run_tool(tool, *args)
    zips = sorted(p for p in output_dir.glob(f"{stem}*.zip") if p.stat().st_mtime >= started - 1.0)
    if not zips:
        raise BuildError(f"blender_ext build reported success but wrote no {stem}*.zip in {output_dir}")
    for z in zips:
        validate(z, tool)
        check_zip(z)
    return zips


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Build and validate the FZ Fit Blender extension zip.")
    parser.add_argument("--source-dir", default=str(ROOT), help="extension source folder (default: the repository)")
    parser.add_argument("--output-dir", default=None, help="where the zip goes (default: <source>/dist)")
    parser.add_argument("--split-platforms", action="store_true", help="one zip per platform in the manifest")
    args = parser.parse_args(argv)
    try:
        zips = build(args.source_dir, args.output_dir, args.split_platforms)
    except BuildError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    for z in zips:
        print(z)
    return 0


if __name__ == "__main__":
    sys.exit(main())
