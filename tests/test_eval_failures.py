"""``fz eval``'s failure statistics (median, p90, share over 250 mm) and its worst-frames page."""
import csv
import dataclasses
import io
import json
import re

import numpy as np
import pytest

from core.cli import main
from core.evaluation.failures import failure_row, robust_stats
from core.evaluation.tables import build_tables
from core.evaluation.worst_frames import FIG_WIDTH_PX


def test_robust_stats_known_answers():
    s = robust_stats([10.0, 20.0, 30.0, 300.0, 400.0])
    assert s["n"] == 5 and s["over_n"] == 2
    assert s["median"] == pytest.approx(30.0)
    assert s["over"] == pytest.approx(40.0)
    assert s["mean"] == pytest.approx(152.0)
    assert s["p90"] == pytest.approx(360.0)  # 300 + 0.6 * (400 - 300): linear between order statistics
    # missing values are left out, a value equal to the threshold is not over it
    s = robust_stats([None, float("nan"), "", 250.0, 251.0])
    assert s["n"] == 2 and s["over"] == pytest.approx(50.0) and s["median"] == pytest.approx(250.5)
    assert np.isnan(robust_stats([])["median"]) and robust_stats([])["n"] == 0


def _row(method, jpe, status="ok", flags="", **kw):
    return {"method": method, "recording": "R_00001_01", "frame": f"f{jpe}", "status": status, "flags": flags,
            "jpe": jpe, "v2v": None if jpe is None else 2 * jpe, "has_gt": True, **kw}


def test_failure_row_counts_failed_and_implausible():
    rows = [_row("a", j) for j in (10.0, 20.0)] + [_row("a", 30.0, flags="unsupported")]
    rows += [_row("a", 300.0, flags="recovered;keypoints_mirrored"), _row("a", 400.0, flags="implausible")]
    rows.append(_row("a", None, status="failed", flags="failed"))
    rows.append(_row("a", None, status="failed", flags="failed;implausible", has_gt=False))
    f = failure_row(rows)
    assert (f["frames"], f["fitted"], f["failed"], f["implausible"], f["scored"]) == (7, 5, 2, 2, 5)
    assert f["recovered"] == 1 and f["mirrored"] == 1 and f["unsupported"] == 1
    assert f["jpe_median"] == pytest.approx(30.0) and f["jpe_over"] == pytest.approx(40.0)
    assert f["v2v_median"] == pytest.approx(60.0) and f["v2v_p90"] == pytest.approx(720.0)
    # 2 over 250 mm + 1 failed frame with ground truth, of 5 scored + 1
    assert f["broken"] == pytest.approx(50.0)


def test_failure_tables_by_group():
    rows = []
    for i, j in enumerate((10.0, 20.0, 30.0, 300.0, 400.0)):
        rows.append(_row("fz-tsv", j, scene_type="sofa" if i < 3 else "bed", visibility_bin="75-100" if i < 3 else "0-25"))
        rows.append(_row("prox-d", j / 10, scene_type="sofa" if i < 3 else "bed", visibility_bin="75-100" if i < 3 else "0-25"))
    t = build_tables(rows)
    overall = {r["method"]: r for r in csv.DictReader(io.StringIO(t["failures"][1]))}
    assert list(overall) == ["prox-d", "fz-tsv"]
    assert float(overall["fz-tsv"]["jpe_median"]) == pytest.approx(30.0)
    assert float(overall["fz-tsv"]["jpe_over"]) == pytest.approx(40.0)
    assert float(overall["prox-d"]["jpe_over"]) == 0.0 and overall["prox-d"]["failed"] == "0"
    by_type = {(r["method"], r["scene_type"]): r for r in csv.DictReader(io.StringIO(t["failures_by_scene_type"][1]))}
    assert float(by_type[("fz-tsv", "bed")]["jpe_over"]) == pytest.approx(100.0)
    assert float(by_type[("fz-tsv", "sofa")]["jpe_median"]) == pytest.approx(20.0)
    vis = [(r["method"], r["visibility_bin"]) for r in csv.DictReader(io.StringIO(t["failures_by_visibility"][1]))]
    assert vis == [("prox-d", "0-25"), ("prox-d", "75-100"), ("fz-tsv", "0-25"), ("fz-tsv", "75-100")]
    assert "| fz-tsv | 5 | 0 | 0 | 0 | 0 | 0 | 152.00 | 30.00 | 360.00 | 40.00 | 40.00 |" in t["failures"][0]


# -- the worst-frames page on a tiny synthetic set ----------------------------------------------
SHIFTS = {"fz-tsv": (0.05, 0.40, 0.15, None), "prox-d": (0.10, 0.10, 0.10, 0.10)}  # metres; None = failed


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory, anny_model):
    from core.synth.generate import PRESETS, generate

    out = tmp_path_factory.mktemp("synth_worst")
    cfg = dataclasses.replace(PRESETS["demo"], seed=21, scene_types=("sofa",), recordings_per_type=1,
                              frames_per_recording=4, sdf_dim=16, depth_noise=0.0, mask_noise=0.0, keypoint_noise=0.0,
                              occluder_prob=0.0, previews=False)
    generate(out, cfg, model=anny_model, progress=False)
    return out


@pytest.fixture(scope="module")
def fake_results(tiny_set, tmp_path_factory, anny_model):
    """Results whose bodies are the ground truth shifted along world x: JPE = V2V = the shift."""
    from core.data import ProxDataset, write_fit

    ds = ProxDataset(tiny_set)
    rec = ds.recordings()[0]
    faces = anny_model.faces.numpy()
    root = tmp_path_factory.mktemp("results")
    for method, shifts in SHIFTS.items():
        out = root / method
        out.mkdir()
        (out / "run.json").write_text(json.dumps({"method": method}))
        for frame, shift in zip(ds.frames(rec), shifts):
            if shift is None:
                (out / rec / "metrics").mkdir(parents=True, exist_ok=True)
                (out / rec / "metrics" / f"{frame}.json").write_text(
                    json.dumps({"method": method, "status": "failed", "flags": ["failed"]}))
                continue
            gt = ds.ground_truth(rec, frame)
            d = np.float32([shift, 0.0, 0.0])
            write_fit(out, rec, frame, {"transl": np.zeros(3)}, gt["vertices_world"] + d, faces,
                      {"method": method, "status": "ok", "flags": ["implausible"] if shift > 0.3 else [],
                       "metrics": {"pm": 5.0}, "timings": {"total": 1.0},
                       "body25_world": (gt["body25_world"] + d).tolist()}, "anny")
    return ds, rec, root


@pytest.mark.slow
def test_worst_frames_page_lists_frames_by_descending_jpe(fake_results):
    from PIL import Image

    ds, rec, root = fake_results
    assert main(["eval", "--data", str(ds.root), "--results", str(root), "--no-progress", "--worst", "2"]) == 0
    ev = root / "eval"
    page = (ev / "worst_frames.md").read_text()
    assert page.startswith("# Worst frames: fz-tsv")  # the default method, although prox-d comes first
    frames = ds.frames(rec)
    listed = re.findall(r"^\| (\d+) \| (\S+) \| (\S+) \| ([\d.]+) \|", page, re.M)
    assert [(int(r), f, float(j)) for r, _, f, j in listed] == [(1, frames[1], 400.0), (2, frames[2], 150.0)]
    assert "## Failed frames" in page and frames[3] in page.split("## Failed frames")[1]
    images = re.findall(r"!\[[^]]*\]\((worst_frames/[^)]+\.png)\)", page)
    assert images == [f"worst_frames/01_{rec}_{frames[1]}.png", f"worst_frames/02_{rec}_{frames[2]}.png"]
    for name in images:
        path = ev / name
        assert 20_000 < path.stat().st_size < 400_000
        im = np.asarray(Image.open(path).convert("RGB")).astype(int)
        assert im.shape[1] == FIG_WIDTH_PX and 300 < im.shape[0] < 900
        assert im.std() > 20  # a picture, not a blank page
        red = (im[..., 0] > 200) & (im[..., 1] < 60) & (im[..., 2] < 60)
        lime = (im[..., 1] > 200) & (im[..., 0] < 80) & (im[..., 2] < 80)
        assert red.sum() > 200 and lime.sum() > 200, "the fitted body (red) and the ground truth (lime) are drawn"
    report = (ev / "report.md").read_text()
    assert report.index("## Failures") < report.index("## By scene type")
    assert "[worst_frames.md](worst_frames.md)" in report
    fails = {r["method"]: r for r in csv.DictReader(open(ev / "failures.csv"))}
    assert float(fails["fz-tsv"]["jpe_median"]) == pytest.approx(150.0, abs=1e-3)
    assert float(fails["fz-tsv"]["jpe_over"]) == pytest.approx(100 / 3, abs=1e-3)
    assert float(fails["fz-tsv"]["broken"]) == pytest.approx(50.0, abs=1e-3)  # 400 mm + the failed frame, of 4
    assert (fails["fz-tsv"]["failed"], fails["fz-tsv"]["implausible"]) == ("1", "1")


@pytest.mark.slow
def test_worst_frames_rerun_leaves_no_stale_image(fake_results, tmp_path):
    from core.evaluation.collect import collect
    from core.evaluation.worst_frames import write_worst_frames

    ds, rec, root = fake_results
    img = tmp_path / "worst_frames"
    img.mkdir()
    (img / "07_old_frame.png").write_bytes(b"an image of an earlier run")
    (img / "mine.png").write_bytes(b"not the page's")
    page = write_worst_frames(ds, collect(ds, root), root, tmp_path, method="prox-d", count=1)
    assert page.read_text().startswith("# Worst frames: prox-d")
    # all four prox-d frames have JPE 100 mm: the tie goes to the first frame
    assert sorted(p.name for p in img.iterdir()) == [f"01_{rec}_{ds.frames(rec)[0]}.png", "mine.png"]


@pytest.mark.slow
def test_worst_frames_projects_like_the_keypoints(fake_results):
    """The camera the page draws with maps the true BODY_25 points onto the (noise-free) keypoints."""
    from core.evaluation.worst_frames import _frame_inputs, _projected

    ds, rec, _ = fake_results
    frame = ds.frames(rec)[0]
    inputs, notes = _frame_inputs(ds, rec, frame)
    assert notes == [] and inputs["color"] is not None and len(inputs["scan_cam"]) > 300
    uv, z = _projected(inputs["camera"], ds.ground_truth(rec, frame)["body25_world"])
    kp = inputs["keypoints"]
    ok = kp[:, 2] > 0
    assert len(uv) == 25 and ok.sum() >= 10
    np.testing.assert_allclose(kp[ok, :2], uv[ok], atol=0.05)


@pytest.mark.slow
def test_unknown_worst_method_is_an_error(fake_results):
    ds, _, root = fake_results
    assert main(["eval", "--data", str(ds.root), "--results", str(root), "--no-progress",
                 "--worst-method", "nope", "--out", str(root / "eval_nope")]) == 1
    assert not (root / "eval_nope" / "report.md").exists()
