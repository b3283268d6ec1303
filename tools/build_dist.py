"""Build the per-platform FZ Fit extension zips that carry the engine's dependencies as wheels.

    .venv/bin/python tools/build_dist.py [--platform linux-x64 ...] [--output-dir dist]
                                         [--cache-dir build/wheels] [--offline] [--strict]

For every target platform (default: linux-x64, windows-x64, macos-arm64):

1. read the pins of ``requirements-extension.txt`` for that platform (environment markers are
   evaluated for the target, not for this machine);
2. get each pinned wheel, unmodified, into ``<cache-dir>/<platform>/``: a wheel already there is
   reused, the others come from ``pip download --only-binary=:all: --no-deps --platform ...
   --python-version 3.11 --implementation cp --abi cp311`` (pip's own find-links, e.g.
   ``PIP_FIND_LINKS=/opt/wheels``, and indexes apply);
3. a platform any of whose wheels cannot be had is skipped, with the reason, instead of
   producing a zip that would fail inside Blender.

Anny's model data for the engine's topology is shipped too (``anny_seed/``, about 6 MB): the
file of Anny's cache that a warm load reads, taken from this environment's cache (built first
if needed) and checked to load on its own with warp blocked. Building it from scratch needs
warp (Anny's retopology), which the zips leave out; with it the first run in Blender copies it
into the extension's user folder instead of building the cache.

Then a staging copy of the extension source is made in ``build/dist-stage/`` with the wheels
in its ``wheels/`` folder, the seed in ``anny_seed/``, and a manifest that lists the wheels (``wheels = [...]``) and the platforms
built (``platforms = [...]``); the committed manifest is never changed. Blender's own tool
builds one zip per platform from it (``blender_ext.py build --split-platforms``, through
``tools/build_extension.py``, which also validates every zip), and the staging copy is removed.
Each zip's name, size and wheel count is printed. Exit status: 0 when every requested platform
was built (or, without ``--strict``, at least one), 1 otherwise.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REQUIREMENTS = ROOT / "requirements-extension.txt"
PYTHON_VERSION = "3.11"  # Blender 4.2 to 5.0 embed CPython 3.11
BLENDER_VERSION_MAX = "5.1.0"  # first Blender on another Python (3.13): the cp311 wheels do not load there

# Blender platform -> pip --platform tags, and the marker environment of that platform.
PLATFORMS: dict[str, dict] = {
    "linux-x64": {
        # Blender 4.5 needs glibc 2.28; wheels tagged for older glibc work there too.
        "pip_platforms": ["manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_26_x86_64",
                          "manylinux_2_24_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64",
                          "manylinux2010_x86_64", "manylinux1_x86_64"],
        "markers": {"sys_platform": "linux", "platform_system": "Linux", "os_name": "posix",
                    "platform_machine": "x86_64"},
    },
    "windows-x64": {
        "pip_platforms": ["win_amd64"],
        "markers": {"sys_platform": "win32", "platform_system": "Windows", "os_name": "nt",
                    "platform_machine": "AMD64"},
    },
    "macos-arm64": {
        # pip expands a macOS tag to every older macOS version; torch 2.13 needs macOS 14.
        "pip_platforms": ["macosx_14_0_arm64"],
        "markers": {"sys_platform": "darwin", "platform_system": "Darwin", "os_name": "posix",
                    "platform_machine": "arm64"},
    },
}
# Top-level folders left out of the staging copy (big, or never part of an extension), and
# names left out at any depth; the manifest's [build] paths_exclude_pattern filters the rest.
STAGE_IGNORE_TOP = {".git", ".venv", "build", "dist", "out", "data", ".pytest_cache", "tests", "benchmarks",
                    "tools", "docs", ".ci", "wheels", "anny_seed"}
STAGE_IGNORE_ANY = {"__pycache__"}


class DistError(RuntimeError):
    """A problem that stops the whole build (bad requirements file, failed Blender build)."""


@dataclass(frozen=True)
class Pin:
    """One ``name==version`` line of the requirements file."""

    name: str       # as written
    version: str
    line: int

    @property
    def key(self) -> str:
        return canonical_name(self.name)

    def __str__(self) -> str:
        return f"{self.name}=={self.version}"


@dataclass
class PlatformWheels:
    """The outcome of fetching one platform's wheels."""

    platform: str
    wheels: dict = field(default_factory=dict)    # pin key -> wheel Path
    missing: dict = field(default_factory=dict)   # str(pin) -> reason

    @property
    def complete(self) -> bool:
        return not self.missing


# -- requirements ------------------------------------------------------------------------------
def canonical_name(name: str) -> str:
    """PEP 503 normalised project name (``Opencv_Python.Headless`` -> ``opencv-python-headless``)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _marker_environment(platform: str) -> dict:
    env = {"python_version": PYTHON_VERSION, "python_full_version": PYTHON_VERSION + ".0",
           "implementation_name": "cpython", "platform_python_implementation": "CPython",
           "platform_release": "", "platform_version": "", "implementation_version": PYTHON_VERSION + ".0",
           "extra": ""}
    env.update(PLATFORMS[platform]["markers"])
    return env


def _requirement_class():
    try:
        from packaging.requirements import Requirement
    except ImportError:  # pragma: no cover - pip always vendors it
        from pip._vendor.packaging.requirements import Requirement
    return Requirement


def read_pins(path, platform: str) -> list[Pin]:
    """The pins of requirements file ``path`` that apply to ``platform`` (a key of ``PLATFORMS``).

    Every line must be an exact pin (``name==version``, optionally ``; marker``): a looser
    requirement cannot name one unmodified wheel. ``DistError`` names the file and line."""
    path = Path(path)
    if platform not in PLATFORMS:
        raise DistError(f"unknown platform {platform!r} (known: {', '.join(PLATFORMS)})")
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise DistError(f"{path}: cannot read the requirements ({e.strerror or e})") from e
    Requirement = _requirement_class()
    env = _marker_environment(platform)
    pins, seen = [], {}
    for number, raw in enumerate(lines, 1):
        text = re.sub(r"(^|\s)#.*$", "", raw).strip()
        if not text:
            continue
        try:
            req = Requirement(text)
        except Exception as e:  # packaging's InvalidRequirement
            raise DistError(f"{path}:{number}: not a requirement: {raw.strip()!r} ({e})") from e
        specs = list(req.specifier)
        if len(specs) != 1 or specs[0].operator != "==" or "*" in specs[0].version:
            raise DistError(f"{path}:{number}: {req.name} must be pinned exactly (name==version), found {text!r}")
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        pin = Pin(req.name, specs[0].version, number)
        if pin.key in seen:
            raise DistError(f"{path}:{number}: {req.name} is pinned twice for {platform} (also line {seen[pin.key]})")
        seen[pin.key] = number
        pins.append(pin)
    if not pins:
        raise DistError(f"{path}: no requirement applies to {platform}")
    return pins


# -- wheels ------------------------------------------------------------------------------------
def wheel_name_version(filename: str) -> tuple[str, str] | None:
    """(canonical name, version) of a wheel file name, or None when it is not one."""
    if not filename.endswith(".whl"):
        return None
    parts = filename[:-4].split("-")
    if not 5 <= len(parts) <= 6:
        return None
    return canonical_name(parts[0]), parts[1]


def find_cached(cache_dir: Path, pin: Pin) -> Path | None:
    """A wheel of exactly ``pin`` already in ``cache_dir``, or None."""
    if not cache_dir.is_dir():
        return None
    for path in sorted(cache_dir.glob("*.whl")):
        if wheel_name_version(path.name) == (pin.key, pin.version):
            return path
    return None


def pip_download_command(pins: list[Pin], platform: str, dest: Path) -> list[str]:
    """The ``pip download`` command line that fetches ``pins`` for ``platform`` into ``dest``."""
    cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
           "--only-binary=:all:", "--no-deps", "--python-version", PYTHON_VERSION,
           "--implementation", "cp", "--abi", "cp" + PYTHON_VERSION.replace(".", ""), "--dest", str(dest)]
    for tag in PLATFORMS[platform]["pip_platforms"]:
        cmd += ["--platform", tag]
    return cmd + [str(p) for p in pins]


def _pip_error(output: str) -> str:
    """The telling line of a failed pip run (its last ``ERROR:`` line, else its last line)."""
    lines = [ln.strip() for ln in output.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("ERROR:")]
    text = (errors or lines or ["pip failed without a message"])[-1]
    return text.removeprefix("ERROR: ")


def _run_pip(pins: list[Pin], platform: str, dest: Path) -> tuple[bool, str]:
    proc = subprocess.run(pip_download_command(pins, platform, dest), capture_output=True, text=True)
    return proc.returncode == 0, _pip_error(proc.stdout + proc.stderr)


def fetch_wheels(pins: list[Pin], platform: str, cache_root: Path, offline: bool = False,
                 log=print) -> PlatformWheels:
    """Every pinned wheel of ``platform`` in ``<cache_root>/<platform>/`` (reused or downloaded).

    Missing ones are fetched in one pip call; when that fails each is tried alone, so every
    wheel that cannot be had is named with pip's reason. Never raises for a missing wheel."""
    cache = Path(cache_root) / platform
    cache.mkdir(parents=True, exist_ok=True)
    result = PlatformWheels(platform)
    todo = []
    for pin in pins:
        found = find_cached(cache, pin)
        if found is not None:
            result.wheels[pin.key] = found
        else:
            todo.append(pin)
    if todo and offline:
        for pin in todo:
            result.missing[str(pin)] = f"not in {cache} (--offline)"
        return result
    if todo:
        log(f"{platform}: downloading {len(todo)} wheel(s): {', '.join(str(p) for p in todo)}")
        ok, _ = _run_pip(todo, platform, cache)
        if not ok:
            for pin in todo:
                if find_cached(cache, pin) is None:
                    ok_one, why = _run_pip([pin], platform, cache)
                    if not ok_one:
                        result.missing[str(pin)] = why
        for pin in todo:
            found = find_cached(cache, pin)
            if found is not None:
                result.wheels[pin.key] = found
            elif str(pin) not in result.missing:
                result.missing[str(pin)] = f"pip reported success but no {pin} wheel is in {cache}"
    return result


# -- Anny's model data ------------------------------------------------------------------------------
SEED_DIR = "anny_seed"  # in the zip; mirrors the layout under Anny's cache folder (v<N>/<file>)
SEED_SCRIPT = r"""
import json, logging, os, sys
messages = []
class Keep(logging.Handler):
    def emit(self, record):
        messages.append(record.getMessage())
log = logging.getLogger("anny")
log.setLevel(logging.INFO)
log.addHandler(Keep())
if os.environ.get("FZ_SEED_BLOCK_WARP"):
    sys.modules["warp"] = None  # as in Blender: no warp
from importlib.metadata import version
from core.body import load_body_model
from core.body.anny_model import anny_cache_dir
model = load_body_model("anny")
print("FZ_SEED " + json.dumps({"cache": str(anny_cache_dir()), "anny": version("anny"),
                               "vertices": int(model.num_vertices), "messages": messages}))
"""
_LOADED = "Loading cached model data from "
_MISSING = "No cached model data found at "


def _seed_child(env: dict) -> dict:
    """Load the engine's Anny model in a child (this interpreter, the repository's engine);
    returns its report: cache folder, anny version, Anny's cache log messages."""
    proc = subprocess.run([sys.executable, "-c", SEED_SCRIPT], cwd=str(ROOT), env=env, capture_output=True,
                          text=True, timeout=1800)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("FZ_SEED ")), None)
    if proc.returncode != 0 or line is None:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise DistError("cannot load the engine's Anny model to take its cache from (run `make setup` first): "
                        + " | ".join(tail))
    info = json.loads(line[len("FZ_SEED "):])
    info["loaded"] = [m[len(_LOADED):].removesuffix(", building model data...") for m in info["messages"]
                      if m.startswith(_LOADED)]
    info["missing"] = [m[len(_MISSING):].split(", building")[0] for m in info["messages"] if m.startswith(_MISSING)]
    return info


def anny_seed(dest: Path, anny_pin: Pin | None, log=print) -> list[str]:
    """Copy into ``dest`` (the staging ``anny_seed/`` folder) the files of Anny's cache that a
    warm load of the engine's model reads, as paths relative to Anny's cache folder; returns
    them. Checked: those files alone, with warp blocked, load the model without building
    anything. ``DistError`` when this environment's anny is not the pinned one."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    info = _seed_child(env)
    if anny_pin is not None and info["anny"] != anny_pin.version:
        raise DistError(f"this environment has anny {info['anny']}, the zips pin {anny_pin}: "
                        "its cache would not match (install the pinned requirements)")
    if info["missing"]:  # a cold cache: built just now; load again to see what a warm load reads
        log(f"Anny's cache was built in {info['cache']}")
        info = _seed_child(env)
    cache = Path(info["cache"])
    rel = sorted(str(Path(p).resolve().relative_to(cache.resolve())) for p in info["loaded"])
    if not rel:
        raise DistError(f"loading Anny's model read no file of its cache {cache}: nothing to ship")
    with tempfile.TemporaryDirectory(prefix="fz_seed_") as tmp:
        for r in rel:
            (Path(tmp) / "anny" / r).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(cache / r, Path(tmp) / "anny" / r)
        check = _seed_child({**env, "FZ_CACHE_DIR": tmp, "FZ_SEED_BLOCK_WARP": "1"})
    if check["missing"]:
        raise DistError(f"Anny's cache files {rel} do not load on their own (it built {check['missing']})")
    for r in rel:
        (dest / r).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(cache / r, dest / r)
    return rel


# -- staging -----------------------------------------------------------------------------------
def _link_or_copy(src: Path, dst: Path) -> None:
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def manifest_with_wheels(text: str, wheels: list[str], platforms: list[str]) -> str:
    """The manifest ``text`` with ``platforms``, ``wheels`` and ``blender_version_max`` set
    (top-level keys, so they go before the first table); any earlier values are replaced."""
    body = [ln for ln in text.splitlines()
            if not re.match(r"\s*(platforms|wheels|blender_version_max)\s*=", ln)]
    first_table = next((i for i, ln in enumerate(body) if ln.lstrip().startswith("[")), len(body))
    added = ["# Generated by tools/build_dist.py (not in the committed manifest).",
             f'blender_version_max = "{BLENDER_VERSION_MAX}"',
             "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]",
             "wheels = ["] + [f'  "./wheels/{w}",' for w in wheels] + ["]", ""]
    out = "\n".join(body[:first_table] + added + body[first_table:]) + "\n"
    tomllib.loads(out)  # a broken manifest is a bug here: fail loudly
    return out


def stage_source(source: Path, stage: Path, fetched: list[PlatformWheels], anny_pin: Pin | None = None,
                 seed: bool = True, log=print) -> Path:
    """A copy of the extension ``source`` in ``stage`` with every fetched wheel in ``wheels/``,
    Anny's model data in ``anny_seed/`` (``seed``) and a manifest listing the wheels; returns
    ``stage``. Pure wheels shared by several platforms are listed once; two different files of
    one name are a ``DistError``."""
    if stage.exists():
        shutil.rmtree(stage)
    top = str(Path(source).resolve())

    def ignore(folder, names):
        here = str(Path(folder).resolve())
        return [n for n in names if n in STAGE_IGNORE_ANY or (here == top and n in STAGE_IGNORE_TOP)]

    shutil.copytree(source, stage, ignore=ignore)
    (stage / "wheels").mkdir()
    names: dict[str, Path] = {}
    for pw in fetched:
        for path in pw.wheels.values():
            other = names.get(path.name)
            if other is not None and other.stat().st_size != path.stat().st_size:
                raise DistError(f"{path} and {other}: two different wheels of one name")
            names[path.name] = path
    for name, path in names.items():
        _link_or_copy(path, stage / "wheels" / name)
    if seed:
        files = anny_seed(stage / SEED_DIR, anny_pin, log=log)
        log(f"Anny's model data: {', '.join(files)} ({human_size(sum((stage / SEED_DIR / f).stat().st_size for f in files))})")
    manifest = stage / "blender_manifest.toml"
    manifest.write_text(manifest_with_wheels(manifest.read_text(), sorted(names), [pw.platform for pw in fetched]))
    return stage


# -- building ----------------------------------------------------------------------------------
def _build_extension_module():
    spec = importlib.util.spec_from_file_location("build_extension", Path(__file__).resolve().parent / "build_extension.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def zip_platform(path: Path) -> str:
    """``linux-x64`` from ``fz_blender_addon-0.1.0-linux_x64.zip``."""
    return path.stem.rsplit("-", 1)[-1].replace("_", "-")


def check_zip_wheels(path: Path, pins: list[Pin]) -> list[str]:
    """The wheel names in zip ``path``; ``DistError`` when a pin has no wheel in it."""
    with zipfile.ZipFile(path) as z:
        wheels = [n.rsplit("/", 1)[-1] for n in z.namelist() if n.startswith("wheels/") and n.endswith(".whl")]
    have = {wheel_name_version(w) for w in wheels}
    lost = [str(p) for p in pins if (p.key, p.version) not in have]
    if lost:
        raise DistError(f"{path}: no wheel for {', '.join(lost)}")
    return wheels


def human_size(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def build_dist(platforms=None, output_dir=None, cache_dir=None, requirements=REQUIREMENTS, source=ROOT,
               offline: bool = False, log=print) -> tuple[list[Path], dict]:
    """Fetch, stage and build; returns (zip paths, {skipped platform: {pin: reason}})."""
    platforms = list(platforms or PLATFORMS)
    output_dir = Path(output_dir or source / "dist").resolve()
    cache_dir = Path(cache_dir or source / "build" / "wheels").resolve()
    pins = {p: read_pins(requirements, p) for p in platforms}
    fetched, skipped = [], {}
    for platform in platforms:
        pw = fetch_wheels(pins[platform], platform, cache_dir, offline=offline, log=log)
        if pw.complete:
            fetched.append(pw)
        else:
            skipped[platform] = pw.missing
            for pin, why in pw.missing.items():
                log(f"{platform}: SKIPPED: cannot get {pin}: {why}")
    meta = tomllib.loads((Path(source) / "blender_manifest.toml").read_text())
    for platform in skipped:  # never leave an older zip of a skipped platform next to the new ones
        stale = output_dir / f"{meta['id']}-{meta['version']}-{platform.replace('-', '_')}.zip"
        if stale.exists():
            stale.unlink()
            log(f"{platform}: removed the stale {stale}")
    if not fetched:
        return [], skipped
    anny_pin = next((p for p in pins[fetched[0].platform] if p.key == "anny"), None)
    stage = stage_source(Path(source), Path(source) / "build" / "dist-stage" / meta["id"], fetched, anny_pin,
                         log=log)
    tool = _build_extension_module()
    try:
        zips = tool.build(stage, output_dir, split_platforms=True)
    except tool.BuildError as e:
        raise DistError(str(e)) from e
    finally:  # the staging copy is only the zip's input (a full copy where hard links fail)
        shutil.rmtree(stage, ignore_errors=True)
    for z in zips:
        check_zip_wheels(z, pins[zip_platform(z)])
    return zips, skipped


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Build the per-platform FZ Fit extension zips with their wheels.")
    parser.add_argument("--platform", action="append", choices=list(PLATFORMS),
                        help="a platform to build (repeatable; default: all)")
    parser.add_argument("--output-dir", default=str(ROOT / "dist"), help="where the zips go (default: dist)")
    parser.add_argument("--cache-dir", default=str(ROOT / "build" / "wheels"),
                        help="wheel cache, one folder per platform (default: build/wheels)")
    parser.add_argument("--requirements", default=str(REQUIREMENTS), help="the pinned wheels (default: %(default)s)")
    parser.add_argument("--offline", action="store_true", help="use only wheels already in the cache")
    parser.add_argument("--strict", action="store_true", help="exit 1 when any platform is skipped")
    args = parser.parse_args(argv)
    try:
        zips, skipped = build_dist(args.platform, args.output_dir, args.cache_dir, args.requirements,
                                   offline=args.offline)
    except DistError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    for z in zips:
        with zipfile.ZipFile(z) as zf:
            n = sum(1 for name in zf.namelist() if name.endswith(".whl"))
        print(f"{zip_platform(z)}: {z} ({human_size(z.stat().st_size)}, {n} wheels)")
    for platform in skipped:
        print(f"{platform}: skipped (see above)", file=sys.stderr)
    if not zips or (skipped and args.strict):
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
