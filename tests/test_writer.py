"""Results writer (core/data/writer.py, atomic.py): PROX's result layout, refusals, atomicity."""
from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest

from core.data import (
    PROX_SHAPES,
    atomic_write_bytes,
    atomic_write_json,
    fit_paths,
    is_done,
    read_fit,
    read_fit_mesh,
    write_fit,
)
from core.data import atomic as atomic_mod
from core.errors import FitError, FZError, InputFileError, ParameterError

REC, FRAME = "N3OpenArea_00157_01", "s001_frame_00001__00.00.00.029"


def _mesh():
    """A small asymmetric mesh whose vertex order matters (one vertex unreferenced)."""
    rng = np.random.default_rng(0)
    verts = rng.normal(size=(7, 3)).astype(np.float32)
    faces = np.array([[0, 1, 2], [2, 1, 3], [3, 4, 5], [5, 4, 0]], dtype=np.int64)
    return verts, faces


def _anny_params():
    return {
        "global_orient": np.array([[0.1, -0.2, 0.3]], np.float32),
        "transl": np.array([0.5, 1.0, -2.0], np.float32),  # (3,) is accepted
        "body_pose": np.linspace(-1, 1, 3 * 30, dtype=np.float32)[None],
        "betas": np.arange(5, dtype=np.float32)[None] / 10,
    }


def _files(root):
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())


def test_round_trip(tmp_path):
    verts, faces = _mesh()
    params = _anny_params()
    metrics = {"status": "ok", "pm_mm": np.float32(4.5), "nc": 0.97, "undefined": float("nan"),
               "timings_s": {"stage1": 1.5}, "flags": ["no_keypoints"], "per_joint": np.arange(3)}
    paths = write_fit(tmp_path, REC, FRAME, params, verts, faces, metrics, "anny")
    assert paths == fit_paths(tmp_path, REC, FRAME)
    assert _files(tmp_path) == [f"{REC}/meshes/{FRAME}/000.ply", f"{REC}/metrics/{FRAME}.json",
                                f"{REC}/results/{FRAME}/000.pkl"]
    fit = read_fit(paths["pkl"])
    assert fit["body_model"] == "anny"
    for key, shape in PROX_SHAPES.items():
        assert key in fit and fit[key].dtype == np.float32
    np.testing.assert_array_equal(fit["camera_rotation"], np.eye(3)[None])
    np.testing.assert_array_equal(fit["camera_translation"], np.zeros((1, 3)))
    np.testing.assert_allclose(fit["transl"], [[0.5, 1.0, -2.0]])
    np.testing.assert_allclose(fit["global_orient"], params["global_orient"])
    assert fit["body_pose"].shape == (1, 90)  # the model's own pose, not padded to SMPL-X's 63
    for key in ("left_hand_pose", "right_hand_pose", "jaw_pose", "leye_pose", "reye_pose",
                "expression", "pose_embedding"):
        np.testing.assert_array_equal(fit[key], np.zeros(PROX_SHAPES[key]))
    assert sorted(fit["model_params"]) == sorted(params)
    np.testing.assert_array_equal(fit["model_params"]["betas"], params["betas"])
    assert read_fit(paths["pkl"].parent)["body_model"] == "anny"  # the frame folder works too
    v2, f2 = read_fit_mesh(paths["mesh"])
    np.testing.assert_array_equal(v2, verts)  # order kept, unreferenced vertex kept
    np.testing.assert_array_equal(f2, faces)
    m = json.loads(paths["metrics"].read_text())
    assert m["pm_mm"] == pytest.approx(4.5) and m["undefined"] is None
    assert m["timings_s"] == {"stage1": 1.5} and m["flags"] == ["no_keypoints"] and m["per_joint"] == [0, 1, 2]
    assert is_done(tmp_path, REC, FRAME)


def test_smplx_params_fill_prox_keys(tmp_path):
    verts, faces = _mesh()
    params = {k: np.full(s, 0.25, np.float32) for k, s in PROX_SHAPES.items() if not k.startswith("camera")}
    params["camera_translation"] = np.ones((1, 3), np.float32)  # the camera is always the identity
    write_fit(tmp_path, REC, FRAME, params, verts, faces, {}, "smplx")
    fit = read_fit(fit_paths(tmp_path, REC, FRAME)["pkl"])
    for key, shape in PROX_SHAPES.items():
        assert fit[key].shape == shape
        if not key.startswith("camera"):
            np.testing.assert_array_equal(fit[key], 0.25)
    np.testing.assert_array_equal(fit["camera_translation"], 0.0)


def test_refuses_to_overwrite(tmp_path):
    verts, faces = _mesh()
    write_fit(tmp_path, REC, FRAME, _anny_params(), verts, faces, {"status": "ok", "run": 1}, "anny")
    pkl = fit_paths(tmp_path, REC, FRAME)["pkl"]
    before = pkl.read_bytes()
    with pytest.raises(FZError) as e:
        write_fit(tmp_path, REC, FRAME, _anny_params(), verts * 2, faces, {"run": 2}, "anny")
    assert str(pkl) in str(e.value)
    assert pkl.read_bytes() == before
    write_fit(tmp_path, REC, FRAME, _anny_params(), verts * 2, faces, {"status": "ok", "run": 2}, "anny", overwrite=True)
    assert json.loads(fit_paths(tmp_path, REC, FRAME)["metrics"].read_text()) == {"status": "ok", "run": 2}
    np.testing.assert_allclose(read_fit_mesh(fit_paths(tmp_path, REC, FRAME)["mesh"])[0], verts * 2)
    # a lone metrics file (a failed frame, an interrupted run) is not a result: it is replaced
    other = "s001_frame_00002__00.00.00.062"
    fit_paths(tmp_path, REC, other)["metrics"].parent.mkdir(parents=True, exist_ok=True)
    fit_paths(tmp_path, REC, other)["metrics"].write_text('{"status": "failed"}')
    assert not is_done(tmp_path, REC, other)
    write_fit(tmp_path, REC, other, _anny_params(), verts, faces, {"status": "ok"}, "anny")
    assert is_done(tmp_path, REC, other)


@pytest.mark.parametrize("bad", ["param_nan", "param_inf", "vertex_nan"])
def test_refuses_non_finite(tmp_path, bad):
    verts, faces = _mesh()
    params = _anny_params()
    if bad == "param_nan":
        params["body_pose"][0, 5] = np.nan
    elif bad == "param_inf":
        params["betas"][0, 0] = np.inf
    else:
        verts[3, 1] = np.nan
    with pytest.raises(FitError):
        write_fit(tmp_path / "out", REC, FRAME, params, verts, faces, {}, "anny")
    assert not (tmp_path / "out").exists()  # nothing written, not even folders


def test_bad_arguments(tmp_path):
    verts, faces = _mesh()
    with pytest.raises(ParameterError):
        write_fit(tmp_path, REC, "../escape", _anny_params(), verts, faces, {}, "anny")
    with pytest.raises(ParameterError):
        write_fit(tmp_path, REC, FRAME, _anny_params(), verts, faces + 10, {}, "anny")
    with pytest.raises(ParameterError):
        write_fit(tmp_path, REC, FRAME, _anny_params(), verts[:, :2], faces, {}, "anny")
    with pytest.raises(ParameterError):
        write_fit(tmp_path, REC, FRAME, _anny_params(), verts, faces, {"x": object()}, "anny")
    assert _files(tmp_path) == []


def test_failed_write_leaves_no_partial_files(tmp_path, monkeypatch):
    verts, faces = _mesh()
    real_replace = os.replace

    def failing_replace(src, dst):
        if str(dst).endswith(".pkl"):
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(atomic_mod.os, "replace", failing_replace)
    with pytest.raises(FZError, match="cannot write") as e:
        write_fit(tmp_path, REC, FRAME, _anny_params(), verts, faces, {}, "anny")
    assert "000.pkl" in str(e.value)
    assert _files(tmp_path) == []  # no temp file, and the mesh/metrics of the failed call removed
    assert not is_done(tmp_path, REC, FRAME)


def test_failed_overwrite_is_not_done(tmp_path, monkeypatch):
    verts, faces = _mesh()
    write_fit(tmp_path, REC, FRAME, _anny_params(), verts, faces, {}, "anny")
    real_replace = os.replace

    def failing_replace(src, dst):
        if str(dst).endswith(".json"):
            raise OSError(5, "I/O error")
        return real_replace(src, dst)

    monkeypatch.setattr(atomic_mod.os, "replace", failing_replace)
    with pytest.raises(FZError):
        write_fit(tmp_path, REC, FRAME, _anny_params(), verts * 3, faces, {}, "anny", overwrite=True)
    assert not is_done(tmp_path, REC, FRAME)  # a resume redoes the frame
    assert not any(p.name.endswith(".tmp") for p in tmp_path.rglob("*"))


def test_atomic_write_keeps_old_content_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "sub" / "file.bin"
    atomic_write_bytes(target, b"old")

    def failing_fsync(fd):
        raise OSError(5, "I/O error")

    monkeypatch.setattr(atomic_mod.os, "fsync", failing_fsync)
    with pytest.raises(OSError):
        atomic_write_bytes(target, b"new content")
    monkeypatch.undo()
    assert target.read_bytes() == b"old"
    assert [p.name for p in target.parent.iterdir()] == ["file.bin"]
    with pytest.raises(ValueError):
        atomic_write_json(target, {"x": float("nan")})
    assert target.read_bytes() == b"old"
    atomic_write_json(tmp_path / "a.json", {"x": [1, 2]})
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": [1, 2]}


def test_read_fit_errors(tmp_path):
    with pytest.raises(InputFileError, match="not found"):
        read_fit(tmp_path / "000.pkl")
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(b"\x80\x04garbage")
    with pytest.raises(InputFileError) as e:
        read_fit(bad)
    assert e.value.path == str(bad)
    lst = tmp_path / "list.pkl"
    lst.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(InputFileError, match="dict"):
        read_fit(lst)


def test_is_done(tmp_path):
    verts, faces = _mesh()
    assert not is_done(tmp_path, REC, FRAME)
    write_fit(tmp_path, REC, FRAME, _anny_params(), verts, faces, {"status": "ok"}, "anny")
    assert is_done(tmp_path, REC, FRAME)
    fit_paths(tmp_path, REC, FRAME)["mesh"].unlink()
    assert not is_done(tmp_path, REC, FRAME)


def test_atomic_writes_are_readable_like_ordinary_files(tmp_path):
    """Results get 0666 less the umask (0644 with the usual 022), not a temp file's 0600."""
    import os
    import stat

    from core.data.atomic import atomic_write_text

    if os.name != "posix":
        pytest.skip("file modes are POSIX")
    old = os.umask(0o022)
    try:
        p = atomic_write_text(tmp_path / "a.json", "{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644
