"""``fz fit`` and the Blender read-back against hostile or broken input: every case either stops
with a clear error naming the file or key, or fails only its own frame while the other frames are
fitted. The fits run on the tiny hand-made PROX folder of ``prox_fixtures`` with a few L-BFGS
iterations (their numbers mean nothing; files, reasons, exit codes and equality do)."""
import json
import os
import pickle

import cv2
import numpy as np
import pytest

from core.cli import main
from core.data import NotAResultsFile, ProxDataset, is_done, read_fit, read_fit_mesh, read_fit_params
from core.data.writer import fit_paths
from core.errors import InputFileError, ParameterError
from tests import prox_fixtures as F

FAST = ["--set", "optim.max_iter=2", "--set", "optim.max_outer=1", "--set", "init.max_iter=3",
        "--set", "init.yaw_sweep_deg=90.0", "--set", "init.always_flip=false", "--set", "scene.sdf_dim=16",
        "--set", "warm_start.max_outer=1", "--no-progress"]
REC = F.REC_GOOD
HOSTILE = "N3OpenArea_00157_03"   # one recording of hostile frames between good ones
DIGITS = "N3OpenArea_00157_04"    # frames named with digits only


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The fixture dataset plus the hostile recording and the digit-named one."""
    root = F.build_dataset(tmp_path_factory.mktemp("hostile"))
    files = F.encode_frame_files()
    c = F.mask_center()
    names = [F.frame_name(i) for i in range(1, 7)]
    for n in names:
        F.write_frame(root, HOSTILE, n, files, [F.person(c, 0.9)])
    kp = root / "keypoints" / HOSTILE
    # 2: keypoint JSON nested 400 kB deep; 3: an integer of 5001 digits in it
    (kp / f"{names[1]}_keypoints.json").write_text('{"people": ' + "[" * 200_000 + "]" * 200_000 + "}")
    (kp / f"{names[2]}_keypoints.json").write_text('{"people": [{"pose_keypoints_2d": [' + "7" * 5001 + "]}]}")
    # 4: a 30000 x 30000 body mask PNG (under 1 MB on disk, 900 MB decoded)
    (root / "recordings" / HOSTILE / "BodyIndexColor" / f"{names[3]}.png").write_bytes(_huge_png(30000, 30000))
    # 5: a mask that covers the whole image (all body)
    ok, buf = cv2.imencode(".png", np.zeros((F.COLOR_H, F.COLOR_W), np.uint8))
    (root / "recordings" / HOSTILE / "BodyIndexColor" / f"{names[4]}.png").write_bytes(buf.tobytes())
    for n in ("00001", "00002", "00003"):
        F.write_frame(root, DIGITS, n, files, [F.person(c, 0.9)])
    return root


def _huge_png(w: int, h: int) -> bytes:
    """A valid all-zero grayscale PNG of w x h, compressed row by row (never held decoded)."""
    import struct
    import zlib

    def chunk(tag, body):
        return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF)

    comp = zlib.compressobj(9)
    row = b"\x00" * (w + 1)
    data = b"".join(comp.compress(row) for _ in range(h)) + comp.flush()
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", data) + chunk(b"IEND", b""))


@pytest.fixture
def data(base, tmp_path):
    """A private copy a test may break."""
    return F.copy_dataset(base, tmp_path / "data")


def _fit(data, out, *extra, rec=REC, method="smplify-d"):
    return main(["fit", "--data", str(data), "--recording", rec, "--method", method, "--out", str(out), *FAST, *extra])


def _record(out, rec, frame) -> dict:
    return json.loads(fit_paths(out, rec, frame)["metrics"].read_text())


class _Payload:
    """Unpickling this calls os.system, which would create ``marker``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _plant(pkl, marker) -> None:
    pkl.write_bytes(pickle.dumps({"model_params": {"transl": _Payload(marker)}, "body_model": "anny"}))


# -- one bad frame fails alone ---------------------------------------------------------------
@pytest.mark.slow
def test_hostile_frames_fail_alone_and_the_others_are_fitted(base, tmp_path, monkeypatch, capsys):
    import core.data.prox as prox

    decoded = []
    real_decode = cv2.imdecode
    monkeypatch.setattr(prox.cv2, "imdecode", lambda buf, flags: decoded.append(buf.size) or real_decode(buf, flags))
    out = tmp_path / "out"
    names = ProxDataset(base).frames(HOSTILE)
    assert _fit(base, out, rec=HOSTILE) == 3   # some failed, the others fitted
    err = capsys.readouterr().err
    assert "Traceback" not in err
    good, deep, digits, huge, full, last = names
    for n in (good, full, last):
        assert is_done(out, HOSTILE, n), n
    reasons = {n: _record(out, HOSTILE, n) for n in (deep, digits, huge)}
    assert "nested 200001 levels deep" in reasons[deep]["reason"] and f"{deep}_keypoints.json" in reasons[deep]["reason"]
    assert "5001 digits" in reasons[digits]["reason"] and f"{digits}_keypoints.json" in reasons[digits]["reason"]
    assert "body mask is 30000x30000, expected 1920x1080" in reasons[huge]["reason"]
    for n, rec in reasons.items():
        assert rec["status"] == "failed" and "load_error" in rec["flags"] and not is_done(out, HOSTILE, n)
        assert not fit_paths(out, HOSTILE, n)["pkl"].exists()
    assert max(decoded) < 2_000_000   # the huge PNG's bytes never reached the decoder
    assert "full_mask" in _record(out, HOSTILE, full)["flags"]
    assert "flagged full_mask" in err


@pytest.mark.slow
def test_an_unexpected_error_fails_its_frame_with_the_traceback_in_the_log(data, tmp_path, monkeypatch, capsys, caplog):
    import core.fit.fitting as fitting

    names = ProxDataset(data).frames(REC)
    real = fitting.fit_frame_in_sequence

    def fit_frame(frame, *a, **k):
        if frame.name == names[1]:
            raise ZeroDivisionError("planted bug")
        return real(frame, *a, **k)

    monkeypatch.setattr(fitting, "fit_frame_in_sequence", fit_frame)
    out = tmp_path / "out"
    caplog.set_level("INFO", logger="core.fit.batch")
    assert _fit(data, out, "--frames", "#0:3") == 3
    assert "Traceback" not in capsys.readouterr().err
    rec = _record(out, REC, names[1])
    assert rec["status"] == "failed" and rec["reason"] == "fit failed: ZeroDivisionError: planted bug"
    assert "ZeroDivisionError" in rec["traceback"] and "Traceback" in caplog.text
    assert is_done(out, REC, names[0]) and is_done(out, REC, names[2])


# -- results folders never run code ---------------------------------------------------------
@pytest.mark.slow
def test_a_planted_pickle_does_not_run_through_resume(data, tmp_path, capsys):
    out = tmp_path / "out"
    names = ProxDataset(data).frames(REC)
    assert _fit(data, out, "--frames", "#0:2") == 0
    pkl = fit_paths(out, REC, names[0])["pkl"]
    marker = tmp_path / "pwned"
    _plant(pkl, marker)
    planted = pkl.read_bytes()
    capsys.readouterr()
    assert _fit(data, out, "--frames", "#0:3", "--resume") == 3
    err = capsys.readouterr().err
    assert not marker.exists()
    assert f"{pkl}: not a results file (it refers to posix.system)" in err
    assert pkl.read_bytes() == planted                        # reported, not overwritten
    assert is_done(out, REC, names[2])                        # the batch went on
    assert "1 fitted, 1 failed, 1 skipped" in err


def _extension_module(name: str):
    """A module of the extension, imported the way Blender does: the repository root as a package
    (so its relative imports of ``..core`` resolve), without bpy."""
    import importlib
    import importlib.util
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    pkg = "fz_ext_under_test"
    if pkg not in sys.modules:
        spec = importlib.util.spec_from_file_location(pkg, root / "__init__.py", submodule_search_locations=[str(root)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[pkg] = module
        spec.loader.exec_module(module)
    return importlib.import_module(f"{pkg}.{name}")


@pytest.mark.slow
def test_a_planted_pickle_does_not_run_through_the_blender_read_back(data, tmp_path):
    _read_back = _extension_module("fz_blender_addon.tasks")._read_back

    out = tmp_path / "out"
    names = ProxDataset(data).frames(REC)
    assert _fit(data, out, "--frames", "#0") == 0
    params, metrics, seconds, flags = _read_back(out, REC, names[0])
    np.testing.assert_array_equal(params["transl"], read_fit(fit_paths(out, REC, names[0])["pkl"])["model_params"]["transl"])
    marker = tmp_path / "pwned"
    for payload in (lambda p: _plant(p, marker),
                    lambda p: p.write_bytes(pickle.dumps({"model_params": {"x": eval}}))):
        payload(fit_paths(out, REC, names[0])["pkl"])
        with pytest.raises(Exception, match="not a results file") as e:   # the extension's own copy of core
            _read_back(out, REC, names[0])
        assert type(e.value).__name__ == "NotAResultsFile"
    assert not marker.exists()


def test_results_of_prox_and_of_both_numpy_pickle_forms_are_read(tmp_path):
    arrays = {"transl": np.arange(3, dtype=np.float32).reshape(1, 3), "betas": np.zeros((1, 10), np.float32)}
    doc = {**arrays, "body_model": "smplx", "model_params": dict(arrays), "camera_rotation": np.eye(3)[None]}
    for proto in (2, 5):  # PROX writes protocol 2 (numpy's _reconstruct), write_fit protocol 5 (_frombuffer)
        p = tmp_path / f"{proto}.pkl"
        p.write_bytes(pickle.dumps(doc, protocol=proto))
        got = read_fit(p)
        np.testing.assert_array_equal(got["transl"], arrays["transl"])
        assert got["body_model"] == "smplx" and read_fit_params(p)["betas"].shape == (1, 10)
    obj = tmp_path / "obj.pkl"
    obj.write_bytes(pickle.dumps({"model_params": {"x": np.array([{"a": 1}], dtype=object)}}))
    with pytest.raises(NotAResultsFile, match="array of object"):
        read_fit(obj)


# -- --overwrite, is_done, leftovers, resume -------------------------------------------------
@pytest.mark.slow
def test_a_failed_refit_leaves_a_failed_frame_not_a_stale_result(data, tmp_path, monkeypatch):
    import core.fit.fitting as fitting

    out = tmp_path / "out"
    names = ProxDataset(data).frames(REC)
    assert _fit(data, out, "--frames", "#0:2") == 0
    monkeypatch.setattr(fitting, "fit_frame_in_sequence", lambda *a, **k: 1 / 0)
    assert _fit(data, out, "--frames", "#0:2", "--overwrite") == 1   # nothing fitted
    for n in names[:2]:
        assert _record(out, REC, n)["status"] == "failed"
        assert not fit_paths(out, REC, n)["pkl"].exists() and not fit_paths(out, REC, n)["mesh"].exists()
        assert not is_done(out, REC, n)
    monkeypatch.undo()
    assert _fit(data, out, "--frames", "#0:2", "--resume") == 0      # resume retries them
    assert all(is_done(out, REC, n) for n in names[:2])


@pytest.mark.slow
def test_is_done_needs_the_three_files_of_a_successful_fit(data, tmp_path):
    out = tmp_path / "out"
    name = ProxDataset(data).frames(REC)[0]
    assert _fit(data, out, "--frames", "#0") == 0
    paths = fit_paths(out, REC, name)
    assert is_done(out, REC, name)
    ok = paths["metrics"].read_text()
    paths["metrics"].write_text(ok.replace('"status": "ok"', '"status": "failed"'))
    assert not is_done(out, REC, name)
    paths["metrics"].write_text("[" * 100 + "]" * 100)
    assert not is_done(out, REC, name)
    paths["metrics"].write_text(ok)
    paths["mesh"].unlink()
    assert not is_done(out, REC, name)


@pytest.mark.slow
def test_a_leftover_failed_json_is_refitted_by_a_run_without_flags(data, tmp_path, capsys):
    out = tmp_path / "out"
    names = ProxDataset(data).frames(REC)
    assert _fit(data, out, "--frames", "#0") == 0
    p = fit_paths(out, REC, names[1])["metrics"]
    p.write_text(json.dumps({"status": "failed", "reason": "an earlier run", "flags": []}))
    assert _fit(data, out, "--frames", "#1") == 0                       # not done: refitted, no abort
    assert is_done(out, REC, names[1]) and _record(out, REC, names[1])["status"] == "ok"
    capsys.readouterr()
    assert _fit(data, out, "--frames", "#0:3") == 1                     # done frames: refused up front
    assert "already fitted" in capsys.readouterr().err
    assert not fit_paths(out, REC, names[2])["metrics"].exists()        # before anything was fitted


def _meshes(out, rec, names):
    return [read_fit_mesh(fit_paths(out, rec, n)["mesh"])[0] for n in names]


@pytest.mark.slow
@pytest.mark.parametrize("method", ["ours", "smplify-d"])
def test_resume_equals_a_clean_run(data, tmp_path, method):
    """Frames #0:1, then --resume over #0:3: the same meshes, bit for bit, as one clean run."""
    names = ProxDataset(data).frames(REC)[:3]
    extra = ["--set", "freezone.dim=24"] if method == "ours" else []
    clean, resumed = tmp_path / "clean", tmp_path / "resumed"
    assert _fit(data, clean, "--frames", "#0:3", *extra, method=method) == 0
    assert _fit(data, resumed, "--frames", "#0:1", *extra, method=method) == 0
    assert _fit(data, resumed, "--frames", "#0:3", "--resume", *extra, method=method) == 0
    assert [_record(resumed, REC, n)["warm_started"] for n in names] == [False, True, True]
    for a, b in zip(_meshes(clean, REC, names), _meshes(resumed, REC, names)):
        np.testing.assert_array_equal(a, b)


# -- calibration, scene, SDF -------------------------------------------------------------------
def _edit_json(path, edit):
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


@pytest.mark.slow
@pytest.mark.parametrize("file,key,value,message", [
    ("Color.json", "camera_mtx", np.zeros((3, 3)).tolist(), "focal lengths"),
    ("IR.json", "camera_mtx", np.zeros((3, 3)).tolist(), "focal lengths"),
    ("Color.json", "view_mtx", np.zeros((3, 4)).tolist(), "not a rotation"),
    ("IR.json", "view_mtx", (2 * np.hstack([np.eye(3), np.zeros((3, 1))])).tolist(), "not a rotation"),
    ("Color.json", "R", np.diag([1.0, 1.0, -1.0]).tolist(), "not a rotation"),
    ("IR.json", "camera_mtx", [[365.0, 0.0, 257.0], [0.0, 366.0, 209.0], [0.0, 0.0, float("nan")]], "non-finite"),
])
def test_broken_calibration_is_refused_naming_the_file(data, file, key, value, message):
    path = data / "calibration" / file
    _edit_json(path, lambda d: d.__setitem__(key, value))
    with pytest.raises(InputFileError, match=message) as e:
        ProxDataset(data).calibration()
    assert e.value.path == str(path)


@pytest.mark.slow
def test_broken_scene_files_are_refused_naming_the_file(data, tmp_path, capsys):
    ds = ProxDataset(data)
    c2w = data / "cam2world" / f"{F.SCENE}.json"
    singular = F.CAM2WORLD.copy()
    singular[:3, 2] = 0.0
    c2w.write_text(json.dumps(singular.tolist()))
    with pytest.raises(InputFileError, match="cam2world's 3x3 part is not a rotation") as e:
        ds.cam2world(F.SCENE)
    assert e.value.path == str(c2w)
    assert _fit(data, tmp_path / "out", "--frames", "#0") == 1            # a user error, before any fit
    assert f"{c2w}: cam2world's 3x3 part is not a rotation" in capsys.readouterr().err
    sdf = data / "sdf" / f"{F.SCENE}_sdf.npy"
    values = np.load(sdf)
    values[5] = np.nan
    np.save(sdf, values)
    with pytest.raises(InputFileError, match="1 of the SDF's 64 values are not finite") as e:
        ProxDataset(data).load_sdf(F.SCENE)
    assert e.value.path == str(sdf)
    import trimesh

    ply = data / "scenes" / f"{F.SCENE_NO_SDF}.ply"
    box = trimesh.creation.box(extents=(2.0, 3.0, 1.0))
    box.vertices[0] = [np.nan, 0.0, 0.0]
    box.export(ply)
    with pytest.raises(InputFileError, match="non-finite coordinates") as e:
        ProxDataset(data).load_scene(F.SCENE_NO_SDF)
    assert e.value.path == str(ply)


# -- frame selection ---------------------------------------------------------------------------
@pytest.mark.slow
def test_a_value_that_names_a_frame_is_a_name_and_indices_need_a_hash(base, tmp_path):
    ds = ProxDataset(base)
    assert ds.frames(DIGITS) == ["00001", "00002", "00003"]
    assert ds.select(DIGITS, "00001") == ["00001"]
    assert ds.select(DIGITS, "#1") == ["00002"] and ds.select(DIGITS, "#0:2") == ["00001", "00002"]
    assert ds.select(DIGITS, "00003,#0") == ["00003", "00001"]
    with pytest.raises(ParameterError, match="write '#1'"):
        ds.select(DIGITS, "1")                  # digit-named frames: a bare number is never an index
    with pytest.raises(ParameterError, match="write '#1'"):
        ds.select(REC, "00001")                 # leading zeros naming no frame: not an index either
    names = ds.frames(REC)
    assert ds.select(REC, "1") == [names[1]] and ds.select(REC, "0:2") == names[:2]   # PROX names: as before
    out = tmp_path / "out"
    assert _fit(base, out, "--frames", "00002", rec=DIGITS) == 0
    assert is_done(out, DIGITS, "00002") and not is_done(out, DIGITS, "00003")
    assert _fit(base, out, "--frames", "#0", rec=DIGITS) == 0
    assert is_done(out, DIGITS, "00001") and not is_done(out, DIGITS, "00003")


@pytest.mark.slow
def test_the_external_engines_frames_go_through_the_same_path(base, tmp_path):
    external = _extension_module("fz_blender_addon.external")
    ExternalRun, fit_command = external.ExternalRun, external.fit_command

    run = ExternalRun(python="python", data_root=str(base), recording=DIGITS, names=["00001"], method="ours",
                      out=tmp_path)
    cmd = fit_command(run)
    spec = cmd[cmd.index("--frames") + 1]
    assert ProxDataset(base).select(DIGITS, spec) == ["00001"]
    run.names = ["00003", "00001"]
    cmd = fit_command(run)
    assert ProxDataset(base).select(DIGITS, cmd[cmd.index("--frames") + 1]) == ["00003", "00001"]
    run.names = ["a,b"]
    with pytest.raises(Exception, match="comma"):
        fit_command(run)


# -- exit codes and small messages ---------------------------------------------------------------
@pytest.mark.slow
def test_exit_codes_and_messages(data, tmp_path, capsys):
    out = tmp_path / "out"
    assert _fit(data, out, "--frames", "#0") == 0
    assert _fit(data, tmp_path / "x", method=str(tmp_path / "nope.toml")) == 1
    assert f"no such config file {tmp_path / 'nope.toml'}" in capsys.readouterr().err
    bad = F.frame_name(2)   # REC_BAD: a good frame, then one without depth
    assert _fit(data, tmp_path / "y", "--frames", f"{F.frame_name(1)},{bad}", rec=F.REC_BAD) == 3
    assert _fit(data, tmp_path / "z", "--frames", bad, rec=F.REC_BAD) == 1     # nothing could be fitted
    assert "Depth" in _record(tmp_path / "z", F.REC_BAD, bad)["reason"]
