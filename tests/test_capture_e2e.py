"""End to end: a synthetic recording (``core.synth``) written out as a plain capture (colour,
depth, intrinsics only), imported with the built-in MediaPipe detector and the room built from
the capture, fitted with FZ-TSV (``fz fit``), and checked against the ground truth.

MediaPipe does see the synthetic renders as a person (a shaded body model in a room), so no
stand-in detector is used here. The imported world (floor z = 0 below the camera) differs from
the synthetic one by a rigid motion; the fitted joints are mapped through the colour camera,
which both share. Docs: docs/capture.md ("Accuracy on a synthetic recording")."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

JPE_BOUND_MM = 80.0  # measured 46 mm (the same frame from synthetic keypoints and the true scene: 21 mm)


@pytest.mark.slow
def test_synthetic_recording_imported_and_fitted(tmp_path, anny_model):
    from core.capture.choose_detector import load_detector
    from core.capture.importer import import_capture
    from core.capture.prox_export import export_plain
    from core.cli import main
    from core.data.prox import ProxDataset
    from core.metrics import jpe
    from core.synth.generate import PRESETS, generate

    cfg = dataclasses.replace(PRESETS["demo"], seed=3, scene_types=("chair",), recordings_per_type=1,
                              frames_per_recording=2, sdf_dim=32, previews=False)
    generate(tmp_path / "synth", cfg, model=anny_model, progress=False)
    synth = ProxDataset(tmp_path / "synth")
    rec = synth.recordings()[0]
    export_plain(tmp_path / "synth", rec, tmp_path / "plain")
    assert sorted(p.name for p in (tmp_path / "plain").iterdir()) == ["color", "depth", "intrinsics.json"]
    report = import_capture(tmp_path / "plain", tmp_path / "data", load_detector("mediapipe"))
    assert report.frames == ["frame_00001", "frame_00002"] and not report.failed
    data = ProxDataset(tmp_path / "data")
    true_c2w = synth.cam2world(synth.scene_name(rec))
    c2w = data.cam2world("Capture")
    assert c2w[2, 3] == pytest.approx(true_c2w[2, 3], abs=0.03)  # the camera's height above the floor (z = 0 in both)
    assert main(["fit", "--data", str(tmp_path / "data"), "--recording", report.recording, "--method", "fz-tsv",
                 "--frames", "#0", "--out", str(tmp_path / "fit"), "--no-progress"]) == 0
    m = json.loads((tmp_path / "fit" / report.recording / "metrics" / "frame_00001.json").read_text())
    M = true_c2w @ np.linalg.inv(c2w)  # imported world -> synthetic world, through the shared colour camera
    pred = np.asarray(m["body25_world"]) @ M[:3, :3].T + M[:3, 3]
    gt = synth.ground_truth(rec, synth.frames(rec)[0])["body25_world"]
    assert jpe(pred, gt) < JPE_BOUND_MM
