"""Synthetic PROX-layout data: round trip through the reader, determinism, manifest."""
import dataclasses
import hashlib

import numpy as np
import pytest

from core.data.prox import ProxDataset
from core.errors import FZError
from core.synth.generate import PRESETS, counts_table, generate


def _cfg(**kw):
    base = dict(scene_types=("chair", "bed"), recordings_per_type=1, frames_per_recording=2,
                sdf_dim=32, depth_noise=0.0, mask_noise=0.0, keypoint_noise=0.0, occluder_prob=0.0)
    base.update(kw)
    return dataclasses.replace(PRESETS["demo"], **base)


@pytest.fixture(scope="session")
def ideal_set(tmp_path_factory, anny_model):
    out = tmp_path_factory.mktemp("synth_ideal")
    rows = generate(out, _cfg(seed=3), model=anny_model, progress=False)
    return out, rows


@pytest.fixture(scope="session")
def noisy_set(tmp_path_factory, anny_model):
    out = tmp_path_factory.mktemp("synth_noisy")
    rows = generate(out, _cfg(seed=4, depth_noise=1.0, mask_noise=1.0, keypoint_noise=1.0), model=anny_model, progress=False)
    return out, rows


def _scan_distances(ds, rec, frame, faces):
    import igl

    f = ds.load_frame(rec, frame)
    gt = ds.ground_truth(rec, frame)
    d2, _, _ = igl.point_mesh_squared_distance(f.scan_world.astype(np.float64), gt["vertices_world"].astype(np.float64), faces)
    return f, gt, np.sqrt(d2)


@pytest.mark.slow
def test_round_trip_ideal(ideal_set, anny_model):
    out, rows = ideal_set
    ds = ProxDataset(out)
    faces = anny_model.faces.numpy()
    K = ds.calibration().color_intrinsics.K
    assert len(rows) >= 2 and ds.recordings()
    for r in rows:
        f, gt, d = _scan_distances(ds, r["recording"], r["frame"], faces)
        assert len(d) > 300, "the body must be seen"
        print(f"{r['recording']} {r['frame']}: {len(d)} scan points, median distance to the true body {np.median(d) * 1000:.2f} mm")
        assert np.median(d) < 0.01
        # keypoints project where the true BODY_25 points project (no detector noise)
        T = np.linalg.inv(f.cam2world)
        pc = gt["body25_world"] @ T[:3, :3].T + T[:3, 3]
        uv = pc[:, :2] / pc[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
        ok = f.keypoints[:, 2] > 0
        assert ok.sum() >= 10
        np.testing.assert_allclose(f.keypoints[ok, :2], uv[ok], atol=0.01)
        # the mask read back is the rendered body mask (mirroring undone by the reader)
        mask_true = np.unpackbits(gt["mask_true"])[:1080 * 1920].reshape(1080, 1920).astype(bool)
        assert (f.mask == mask_true).all()
        assert 0.0 <= float(gt["visible_ratio"]) <= 1.0
        assert str(gt["scene_type"]) == r["scene_type"]


@pytest.mark.slow
def test_round_trip_with_noise(noisy_set, anny_model):
    out, rows = noisy_set
    ds = ProxDataset(out)
    medians = [float(np.median(_scan_distances(ds, r["recording"], r["frame"], anny_model.faces.numpy())[2])) for r in rows]
    print("median scan-to-body distance with Kinect-like noise (mm):", [round(m * 1000, 1) for m in medians])
    assert max(medians) < 0.02


@pytest.mark.slow
def test_deterministic_by_seed(tmp_path, anny_model):
    cfg = _cfg(seed=11, scene_types=("sofa",), frames_per_recording=1, depth_noise=1.0, keypoint_noise=1.0, previews=False)

    def digest(folder):
        h = hashlib.sha1()
        for p in sorted(folder.rglob("*")):
            if p.is_file() and p.name != "synth.json":
                h.update(p.relative_to(folder).as_posix().encode())
                h.update(p.read_bytes())
        return h.hexdigest()

    generate(tmp_path / "a", cfg, model=anny_model, progress=False)
    generate(tmp_path / "b", cfg, model=anny_model, progress=False)
    assert digest(tmp_path / "a") == digest(tmp_path / "b")


@pytest.mark.slow
def test_manifest_and_layout(ideal_set):
    out, rows = ideal_set
    import csv

    with open(out / "manifest.csv") as f:
        manifest = list(csv.DictReader(f))
    assert [(m["recording"], m["frame"]) for m in manifest] == [(r["recording"], r["frame"]) for r in rows]
    ds = ProxDataset(out)
    for rec in ds.recordings():
        scene = ds.load_scene(ds.scene_name(rec))
        assert scene.sdf is not None and scene.sdf.dim == 32
        assert (out / "previews" / rec).is_dir()
    table = counts_table(rows)
    assert "chair" in table and "bed" in table


@pytest.mark.slow
def test_refuses_non_empty_output(ideal_set, anny_model):
    out, _ = ideal_set
    with pytest.raises(FZError, match="not empty"):
        generate(out, _cfg(), model=anny_model, progress=False)
