"""The per-platform extension zips (``make dist``, ``tools/build_dist.py``) and a stock-Blender install.

Fast checks: the wheel pins, the per-platform markers, the generated manifest, a platform whose
wheels cannot be had is skipped. The slow one (``-m slow`` deselects it, but it runs by
default): build the Linux x86-64 zip, install it with ``extensions.package_install_files`` into
a *fresh* virtual environment that has only the bpy module (and what bpy itself pulls, numpy
among it), with a fresh Blender user folder and home, fit a synthetic frame through Fit Body and
import a capture of a photograph through Import Capture with the bundled person detector
(``tests/extension_child.py --dist``). The fresh environment and the wheels are cached under
``build/`` (keyed by the pins), so a repeat run skips the downloads; a clean clone builds them
from the package registries (and ``/opt/wheels`` for the Linux CPU torch). The zip and the
unpacked install (about 2 GB) are removed after the test, also after a failure unless
``FZ_KEEP_TEST_OUTPUT=1``; with less free disk than the test needs it is skipped, saying so,
instead of filling the disk for every test after it.
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
TESTS = Path(__file__).resolve().parent
BUILD = ROOT / "build" / "dist-test"
sys.path.insert(0, str(TESTS))
import blender_harness as H  # noqa: E402
import extension_child as C  # noqa: E402

HAS_BPY = importlib.util.find_spec("bpy") is not None
CHILD_TIMEOUT_S = 900


def _dist_module():
    spec = importlib.util.spec_from_file_location("build_dist", ROOT / "tools" / "build_dist.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


D = _dist_module()


def _dev_pins() -> dict:
    """name -> version of requirements.txt and requirements-detector.txt."""
    pins = {}
    for req in ("requirements.txt", "requirements-detector.txt"):
        for line in (ROOT / req).read_text().splitlines():
            line = line.split("#", 1)[0].split(";", 1)[0].strip()
            if "==" in line:
                name, version = line.split("==", 1)
                pins[D.canonical_name(name)] = version.strip()
    return pins


# -- fast: the pins and the build script ----------------------------------------------------------
@pytest.mark.parametrize("platform", sorted(D.PLATFORMS))
def test_extension_pins_match_the_dev_pins(platform):
    dev = _dev_pins()
    pins = D.read_pins(D.REQUIREMENTS, platform)
    keys = {p.key for p in pins}
    for p in pins:
        if p.key in dev:
            assert p.version.split("+")[0] == dev[p.key], f"{p} differs from requirements.txt ({dev[p.key]})"
    # the engine's own dependencies are all shipped, Import Capture's detector among them (with the
    # matplotlib its package imports); Blender's numpy, the lazy warp and mediapipe's unused
    # declared dependencies (a second OpenCV among them) are not
    assert {"torch", "scipy", "opencv-python-headless", "trimesh", "embreex", "libigl", "anny", "roma",
            "pillow", "pyyaml", "safetensors", "mediapipe", "protobuf", "matplotlib", "lzfse", "openexr"} <= keys
    assert not keys & {"numpy", "warp-lang", "bpy", "requests", "opencv-contrib-python", "jax", "jaxlib",
                       "sentencepiece", "sounddevice"}



def test_markers_pick_the_cpu_torch_per_platform():
    torch = {p: next(x.version for x in D.read_pins(D.REQUIREMENTS, p) if x.key == "torch") for p in D.PLATFORMS}
    assert torch == {"linux-x64": "2.13.0+cpu", "windows-x64": "2.13.0", "macos-arm64": "2.13.0"}


def test_loose_or_duplicate_pins_are_errors_naming_the_line(tmp_path):
    bad = tmp_path / "req.txt"
    bad.write_text("# comment\nscipy>=1.0\n")
    with pytest.raises(D.DistError, match=r"req.txt:2: scipy must be pinned exactly"):
        D.read_pins(bad, "linux-x64")
    bad.write_text("tqdm==4.70.1\ntqdm==4.70.1 ; sys_platform == 'linux'\n")
    with pytest.raises(D.DistError, match=r"req.txt:2: tqdm is pinned twice"):
        D.read_pins(bad, "linux-x64")
    assert [str(p) for p in D.read_pins(bad, "windows-x64")] == ["tqdm==4.70.1"]


def test_pip_download_command_targets_the_platform(tmp_path):
    pins = D.read_pins(D.REQUIREMENTS, "linux-x64")
    cmd = D.pip_download_command(pins[:1], "linux-x64", tmp_path)
    text = " ".join(cmd)
    for part in ("download", "--only-binary=:all:", "--no-deps", "--python-version 3.11", "--implementation cp",
                 "--abi cp311", "--platform manylinux_2_28_x86_64", "--platform manylinux_2_17_x86_64",
                 "torch==2.13.0+cpu"):
        assert part in text


def test_generated_manifest_lists_wheels_and_platforms():
    import tomllib

    text = (ROOT / "blender_manifest.toml").read_text()
    out = tomllib.loads(D.manifest_with_wheels(text, ["a-1.0-py3-none-any.whl"], ["linux-x64", "windows-x64"]))
    src = tomllib.loads(text)
    assert out["wheels"] == ["./wheels/a-1.0-py3-none-any.whl"]
    assert out["platforms"] == ["linux-x64", "windows-x64"]
    assert out["blender_version_max"] == D.BLENDER_VERSION_MAX
    assert out["permissions"] == src["permissions"] and out["build"] == src["build"]
    assert "wheels" not in src and "platforms" not in src  # the committed manifest stays source-only


def test_a_platform_without_its_wheels_is_skipped_not_built(tmp_path, capsys):
    out = tmp_path / "dist"
    out.mkdir()
    stale = out / "fz_blender_addon-0.1.0-windows_x64.zip"
    stale.write_bytes(b"old")
    rc = D.main(["--platform", "windows-x64", "--cache-dir", str(tmp_path / "empty"), "--output-dir", str(out),
                 "--offline"])
    text = capsys.readouterr()
    assert rc == 1
    assert "windows-x64: SKIPPED: cannot get torch==2.13.0" in text.out
    assert "--offline" in text.out and "windows-x64: skipped" in text.err
    assert not stale.exists()  # never an old zip left beside the new ones
    assert list(out.iterdir()) == []


# -- slow: the Linux zip in a fresh Blender --------------------------------------------------------
def fresh_venv(root: Path = BUILD) -> Path:
    """The python of a virtual environment with bpy (and only what bpy pulls), made once per
    pin set under ``root`` (``venv-<key>``) and reused."""
    dev = _dev_pins()
    pins = [f"bpy=={dev['bpy']}", f"numpy=={dev['numpy']}"]
    key = hashlib.sha256(json.dumps([list(sys.version_info[:2]), pins]).encode()).hexdigest()[:12]
    venv = root / f"venv-{key}"
    python = venv / "bin" / "python"
    if (venv / ".fz-ready").is_file() and python.exists():
        return python
    shutil.rmtree(venv, ignore_errors=True)
    root.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    proc = subprocess.run([str(python), "-m", "pip", "install", "-q", *pins], capture_output=True, text=True,
                          timeout=1200)
    assert proc.returncode == 0, f"pip install {' '.join(pins)} into {venv} failed:\n{proc.stdout}\n{proc.stderr}"
    (venv / ".fz-ready").write_text(" ".join(pins) + "\n")
    return python


def build_linux_zip(out_dir: Path) -> tuple[Path, str]:
    """(zip path, the build's output) from ``tools/build_dist.py --platform linux-x64``."""
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "build_dist.py"), "--platform", "linux-x64",
                           "--output-dir", str(out_dir), "--strict"], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(r"^linux-x64: (\S+\.zip) \(([\d.]+) MB, (\d+) wheels\)$", proc.stdout, re.M)
    assert m, proc.stdout
    return Path(m.group(1)), proc.stdout


def child_env(work: Path) -> dict:
    """A clean environment for the child: no dev venv, no engine cache setting, a fresh
    Blender user folder and home inside ``work``."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTHON", "FZ_", "VIRTUAL_ENV", "BLENDER_", "XDG_", "ANNY_"))}
    env["HOME"] = str(work / "home")
    env["BLENDER_USER_RESOURCES"] = str(work / "blender_user")
    (work / "home").mkdir(parents=True, exist_ok=True)
    return env


def _photo_capture(work: Path) -> dict:
    """A plain capture of scikit-image's astronaut photograph (two frames, a flat wall for depth) and
    the keypoints this environment's detector finds in it through the same import: the answer the
    zip's detector inside Blender must give."""
    from capture_fixtures import write_photo_capture
    from skimage import data

    from core.capture.importer import import_capture
    from core.capture.mediapipe_pose import MediaPipePose

    src = write_photo_capture(work / "capture_src", data.astronaut(), frames=2)
    here = work / "capture_here"
    detector = MediaPipePose()
    try:
        import_capture(src, here, detector, scene_mode="none")
    finally:
        detector.close()
    expected = {p.name: json.loads(p.read_text()) for p in sorted((here / "keypoints").rglob("*_keypoints.json"))}
    return {"source": str(src), "out": str(work / "capture_data"), "expected": expected}


# Disk the slow test needs beyond what is cached (peak use measured: 3.7 GB from an empty ``build/``,
# 2.3 GB with the environment and the wheels cached):
# the zip and the unpacked install always, the fresh environment and the wheels when not cached.
ZIP_AND_INSTALL_GB, VENV_GB, WHEELS_GB = 2.5, 1.0, 0.5


def disk_needed_gb(build: Path = BUILD) -> float:
    """GB of free disk the slow test needs under ``build``, less what earlier runs cached there."""
    cached_venv = any(build.glob("venv-*/.fz-ready"))
    cached_wheels = any((ROOT / "build" / "wheels" / "linux-x64").glob("torch-*.whl"))
    return ZIP_AND_INSTALL_GB + (0 if cached_venv else VENV_GB) + (0 if cached_wheels else WHEELS_GB)


def keep_output() -> bool:
    """FZ_KEEP_TEST_OUTPUT=1 keeps the slow test's unpacked install after a failure, to look at."""
    return os.environ.get("FZ_KEEP_TEST_OUTPUT", "") == "1"


@pytest.fixture(scope="module")
def dist_run(tmp_path_factory, anny_model):
    if not HAS_BPY:
        pytest.skip("needs the bpy module (for Blender's extension tool and the fixture)")
    BUILD.mkdir(parents=True, exist_ok=True)
    need, free = disk_needed_gb(), shutil.disk_usage(BUILD).free / 1e9
    if free < need:  # a full disk would fail this test and every later test that writes a file
        pytest.skip(f"needs {need:.1f} GB of free disk under {BUILD}, {free:.1f} GB free")
    timings = {}
    t0 = time.monotonic()
    zip_dir = tmp_path_factory.mktemp("dist_zip")
    zip_path, build_out = build_linux_zip(zip_dir)
    timings["build_zip"] = time.monotonic() - t0
    t0 = time.monotonic()
    python = fresh_venv()
    timings["fresh_venv"] = time.monotonic() - t0
    work = BUILD / "run"
    shutil.rmtree(work, ignore_errors=True)  # a fresh Blender user folder and Anny cache every run
    work.mkdir(parents=True)
    fx = H.build_fit_fixture(work / "data", model=anny_model)
    capture = _photo_capture(work)
    settings = {"zip": str(zip_path), "data_root": fx["root"], "recording": fx["recording"],
                "overrides": H.FAST_OVERRIDES, "capture": capture}
    (work / "settings.json").write_text(json.dumps(settings))
    out = work / "facts.json"
    t0 = time.monotonic()
    proc = subprocess.run([str(python), "-I", str(TESTS / "extension_child.py"), "--dist", str(work / "settings.json"),
                           str(out)], cwd=str(work), env=child_env(work), capture_output=True, text=True,
                          timeout=CHILD_TIMEOUT_S)
    timings["child"] = time.monotonic() - t0
    facts = json.loads(out.read_text()) if out.is_file() else None
    result = {"returncode": proc.returncode, "stdout": proc.stdout[-8000:], "stderr": proc.stderr[-8000:],
              "facts": facts, "zip": zip_path, "build_out": build_out, "python": python, "work": work,
              "timings": timings, "fixture": fx, "capture": capture}
    yield result
    passed = facts and not facts["errors"] and proc.returncode == 0 and (facts.get("fit") or {}).get("result") == ["FINISHED"]
    if passed or not keep_output():  # 1.5 GB of unpacked wheels and a 0.4 GB zip
        shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(zip_dir, ignore_errors=True)


@pytest.mark.slow
@pytest.mark.blender
def test_linux_zip_installs_and_fits_in_a_fresh_blender(dist_run):
    r = dist_run
    f = r["facts"]
    assert r["returncode"] == 0 and f is not None, r["stderr"]
    assert f["errors"] == {}, "\n".join(f"--- {k}\n{v}" for k, v in f["errors"].items())
    # the child's environment had none of the engine's dependencies before the install
    assert not any(f["before"].values()), f["before"]
    assert f["install"] == {"result": ["FINISHED"], "error": None} and f["enabled"]
    fit = f["fit"]
    assert fit["result"] == ["FINISHED"], fit["error"]
    body = fit["body"]
    assert body["exists"] and body["in_scene"] and body["type"] == "MESH" and body["rig_type"] == "ARMATURE"
    assert body["vertices"] == 1229 and body["frames"] == [r["fixture"]["frames"][0]]


@pytest.mark.slow
@pytest.mark.blender
def test_import_capture_finds_the_person_with_the_bundled_detector(dist_run):
    """Import Capture in the fresh Blender runs MediaPipe from the zip's wheels and finds what the
    tested detector finds (tests/test_capture_detector.py ties that to hand-marked positions)."""
    f = dist_run["facts"]
    assert f is not None and f["errors"] == {}, dist_run["stderr"]
    cap = f["capture"]
    assert cap["result"] == ["FINISHED"], cap["error"]
    report = cap["report"]
    assert report["failed"] == {} and len(report["frames"]) == 2
    expected = dist_run["capture"]["expected"]
    assert sorted(cap["keypoints"]) == sorted(expected) and len(expected) == 2
    for name, doc in expected.items():
        want = np.asarray(doc["people"][0]["pose_keypoints_2d"]).reshape(25, 3)
        got = np.asarray(cap["keypoints"][name]["people"][0]["pose_keypoints_2d"]).reshape(25, 3)
        found = want[:, 2] > 0.5
        assert found[[0, 2, 5]].all()  # nose and shoulders, as on the photograph in the dev environment
        assert (got[:, 2] > 0.5).tolist() == found.tolist()
        assert np.abs(got[found, :2] - want[found, :2]).max() < 2.0, (name, got[found], want[found])


@pytest.mark.slow
@pytest.mark.blender
def test_engine_modules_come_from_the_extension_wheels(dist_run):
    f = dist_run["facts"]
    assert f is not None and f["errors"] == {}, dist_run["stderr"]
    user = Path(f["env"]["BLENDER_USER_RESOURCES"])
    site = user / "extensions" / ".local" / "lib" / "python3.11" / "site-packages"
    files = f["where"]["files"]
    for name in C.ENGINE_MODULES:
        assert files[name] and Path(files[name]).is_relative_to(site), f"{name}: {files[name]} (expected under {site})"
        assert str(ROOT / ".venv") not in files[name]
    assert Path(files["numpy"]).is_relative_to(dist_run["python"].parent.parent)  # Blender's (bpy's) numpy
    assert "/extensions/user_default/" in files["core"]  # the engine of the installed copy
    assert f["where"]["warp_importable"] is False and f["where"]["warp_loaded"] is False


@pytest.mark.slow
@pytest.mark.blender
def test_first_run_puts_anny_cache_in_the_extension_user_folder(dist_run):
    f = dist_run["facts"]
    assert f is not None and f["errors"] == {}, dist_run["stderr"]
    w = f["where"]
    assert Path(w["cache_dir"]).is_relative_to(Path(w["extension_user_dir"]))
    assert Path(w["cache_dir"]).is_relative_to(Path(f["env"]["BLENDER_USER_RESOURCES"]))
    # the shipped model data was installed (shown as it happens: printed in background mode) and
    # was enough: Anny built nothing (building needs warp, which the zip leaves out)
    assert "first run: installing Anny's model data into" in dist_run["stdout"]
    with zipfile.ZipFile(dist_run["zip"]) as zf:
        seed = [n for n in zf.namelist() if n.startswith("anny_seed/") and not n.endswith("/")]
    assert seed and w["anny_cache_files"] == len(seed), (seed, w)
    assert w["home_cache"] is False  # nothing in ~/.cache/fz_fit of the (fresh) home


@pytest.mark.slow
@pytest.mark.blender
def test_zip_size_and_wheels(dist_run):
    z = dist_run["zip"]
    with zipfile.ZipFile(z) as zf:
        wheels = sorted(n for n in zf.namelist() if n.endswith(".whl"))
        manifest = zf.read("blender_manifest.toml").decode()
    assert all(n.startswith("wheels/") for n in wheels)
    assert not [w for w in wheels if re.search(r"(win_amd64|macosx)", w)]  # this platform's only
    assert not [w for w in wheels if w.split("/")[-1].startswith(("numpy-", "warp_lang-"))]
    assert 'platforms = ["linux-x64"]' in manifest
    size_mb = z.stat().st_size / 1e6
    print(f"\n{z.name}: {size_mb:.1f} MB, {len(wheels)} wheels; timings {dist_run['timings']}, "
          f"child {dist_run['facts']['timings']}")
    assert 100 < size_mb < 600
