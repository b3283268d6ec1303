"""``fz fit`` end to end on the tiny hand-made PROX folder of ``prox_fixtures`` (its keypoints are
random, so the fits mean nothing: this tests files, flags, resume / overwrite and bad frames)."""
import json

import pytest

from core.cli import main
from core.data import is_done, read_fit
from tests import prox_fixtures as F

FAST = ["--set", "optim.max_iter=2", "--set", "optim.max_outer=1", "--set", "init.max_iter=3",
        "--set", "init.yaw_sweep_deg=90.0", "--set", "init.always_flip=false", "--set", "scene.sdf_dim=16", "--no-progress"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return F.build_dataset(tmp_path_factory.mktemp("prox"))


def _fit(dataset, out, *extra, rec=F.REC_GOOD, method="smplify-d"):
    return main(["fit", "--data", str(dataset), "--recording", rec, "--method", method, "--out", str(out), *FAST, *extra])


@pytest.mark.slow
def test_fit_writes_prox_layout_flags_and_run_json(dataset, tmp_path, capsys):
    out = tmp_path / "smplify-d"
    assert _fit(dataset, out) == 0
    f1, f2, f3, f4 = F.GOOD_FRAMES
    for f in (f1, f2, f3, f4):
        assert is_done(out, F.REC_GOOD, f), f
    fit = read_fit(out / F.REC_GOOD / "results" / f1)
    assert fit["body_model"] == "anny" and fit["transl"].shape == (1, 3) and fit["body_pose"].shape == (1, 69)
    assert fit["model_params"]["body_pose"].shape == (1, 69)
    m1 = json.loads((out / F.REC_GOOD / "metrics" / f"{f1}.json").read_text())
    assert m1["status"] == "ok" and "init" in m1["timings"]["stages"] and len(m1["body25_world"]) == 25
    m3 = json.loads((out / F.REC_GOOD / "metrics" / f"{f3}.json").read_text())
    assert "no_keypoints" in m3["flags"] and "no_2d" in m3["flags"]
    m4 = json.loads((out / F.REC_GOOD / "metrics" / f"{f4}.json").read_text())
    assert "empty_mask" in m4["flags"] and "no_depth" in m4["flags"]
    run = json.loads((out / "run.json").read_text())
    assert run["method"] == "smplify-d" and run["config"]["optim"]["max_iter"] == 2
    assert run["body_model"]["name"] == "anny" and "torch" in run["versions"] and run["machine"]["cpu_count"]
    # refuses to overwrite, resumes, overwrites
    assert _fit(dataset, out) == 1
    assert "already fitted" in capsys.readouterr().err
    assert _fit(dataset, out, "--resume") == 0
    assert "4 skipped" in capsys.readouterr().err
    assert _fit(dataset, out, "--overwrite", "--frames", "0") == 0
    # another method into the same folder is refused
    assert _fit(dataset, out, "--resume", method="prox-d") == 1


@pytest.mark.slow
def test_bad_frames_are_reported_and_the_batch_goes_on(dataset, tmp_path, capsys):
    out = tmp_path / "ours"
    frames = ",".join(F.frame_name(i) for i in (1, 2, 8))  # good, missing depth, no keypoint file
    assert _fit(dataset, out, "--frames", frames, rec=F.REC_BAD, method="ours") == 3  # some frames failed
    err = capsys.readouterr().err
    assert "cannot load the frame" in err and " fitted, " in err
    good = F.frame_name(1)
    assert is_done(out, F.REC_BAD, good)
    bad = F.frame_name(2)
    m = json.loads((out / F.REC_BAD / "metrics" / f"{bad}.json").read_text())
    assert m["status"] == "failed" and "load_error" in m["flags"]
    assert not is_done(out, F.REC_BAD, bad)


def test_bad_arguments(dataset, tmp_path):
    assert _fit(dataset, tmp_path / "x", "--frames", "99") == 1
    assert _fit(dataset, tmp_path / "x", method="nope") == 1
    assert main(["fit", "--data", str(dataset), "--recording", F.REC_GOOD, "--method", "ours", "--out",
                 str(tmp_path / "y"), "--set", "stages.body.weights.bogus=1"]) == 1


def test_fit_recording_hands_each_fit_the_frame_that_comes_next(dataset, monkeypatch):
    """A fit is told the frame fitted after it (so its free zone can be built ahead) only when
    that frame loaded and will warm-start from it; the zone built ahead goes to that fit."""
    import numpy as np
    import torch

    import core.fit.fitting as fitting
    from core.data import ProxDataset
    from core.fit.batch import fit_recording
    from core.fit.config import load_config

    calls = []

    class _Result:
        status, flags, timings, stages, metrics = "ok", [], {}, [], {}

        def __init__(self, frame):
            self.params = {"transl": np.zeros((1, 3), np.float32)}

        def torch_params(self):
            return {"transl": torch.zeros(1, 3)}

    def fake_fit_frame(frame, prep, model, cfg, init=None, next_frame=None, zone=None):
        calls.append((frame, next_frame, zone, init is not None))
        return _Result(frame), ("zone for the frame after", frame.index)

    monkeypatch.setattr(fitting, "fit_frame_in_sequence", fake_fit_frame)
    ds = ProxDataset(dataset)
    names = [F.frame_name(i) for i in (1, 2, 3, 4)]   # good, missing depth, good (colour size), depth size
    out = list(fit_recording(ds, F.REC_BAD, names, load_config("smplify-d"), model=None, prep=object()))
    assert [o.status for o in out] == ["fitted", "failed", "fitted", "failed"]
    (f1, n1, z1, w1), (f3, n3, z3, w3) = calls
    assert n1 is None and z1 is None and not w1      # frame 2 cannot be loaded: nothing ahead
    assert n3 is None and not w3                     # neither can frame 4; frame 3 starts cold
    calls.clear()
    good = [F.frame_name(i) for i in (1, 3)]         # two frames that load, two indices apart
    list(fit_recording(ds, F.REC_BAD, good, load_config("smplify-d"), model=None, prep=object()))
    (f1, n1, z1, _), (f3, n3, z3, w3) = calls
    assert n1 is f3 and w3 and z3 == ("zone for the frame after", f1.index) and n3 is None
