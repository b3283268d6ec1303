"""``fz eval`` on hand-made results with known errors."""
import csv
import json

import numpy as np
import pytest

from core.cli import main
from core.data import write_fit

REC = "SynRoom_00001_01"
FRAMES = ["s001_frame_00001__00.00.00.033", "s001_frame_00002__00.00.00.067"]
V = np.random.default_rng(0).normal(0, 0.3, (50, 3)).astype(np.float32)
FACES = np.array([[0, 1, 2], [2, 3, 4]])
B25 = np.random.default_rng(1).normal(0, 0.3, (25, 3)).astype(np.float32)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    for d in ("recordings", "calibration", "keypoints", "cam2world"):
        (root / d).mkdir()
    (root / "recordings" / REC / "Depth").mkdir(parents=True)
    gt = root / "ground_truth" / REC
    gt.mkdir(parents=True)
    rows = ["recording,frame,scene_type,visible_ratio"]
    for i, f in enumerate(FRAMES):
        (root / "recordings" / REC / "Depth" / f"{f}.png").write_bytes(b"")
        np.savez(gt / f"{f}.npz", vertices_world=V, body25_world=B25, visible_ratio=np.float32(0.3 + 0.5 * i),
                 scene_type=np.str_("sofa"))
        rows.append(f"{REC},{f},sofa,{0.3 + 0.5 * i}")
    (root / "manifest.csv").write_text("\n".join(rows) + "\n")
    return root


def _write_method(results, method, offset_m, nc=1.0, time_s=5.0, fail_second=False):
    out = results / method
    out.mkdir(parents=True)
    (out / "run.json").write_text(json.dumps({"method": method}))
    for f in FRAMES:
        if fail_second and f == FRAMES[1]:
            p = out / REC / "metrics"
            (p / f"{f}.json").write_text(json.dumps({"method": method, "status": "failed", "flags": ["failed"]}))
            continue
        shift = np.float32([offset_m, 0.0, 0.0])
        write_fit(out, REC, f, {"transl": np.zeros(3)}, V + shift, FACES,
                  {"method": method, "status": "ok", "flags": [], "metrics": {"pm": 4.0, "pm_sq": 0.02, "nc": nc, "vnc": nc},
                   "timings": {"total": time_s}, "body25_world": (B25 + shift).tolist()}, "anny")


def test_eval_tables_have_the_known_errors(data, tmp_path):
    results = tmp_path / "results"
    _write_method(results, "smplify-d", 0.020, nc=0.9, time_s=4.0)
    _write_method(results, "ours", 0.010, nc=0.95, time_s=6.0, fail_second=True)
    _write_method(results, "ours-no-fz", 0.015)
    assert main(["eval", "--data", str(data), "--results", str(results), "--no-progress"]) == 0
    ev = results / "eval"
    for name in ("report.md", "overall.csv", "by_scene_type.csv", "by_visibility.csv", "ablations.csv",
                 "timing.csv", "per_frame.csv", "by_visibility.png"):
        assert (ev / name).is_file(), name
    overall = {r["method"]: r for r in csv.DictReader(open(ev / "overall.csv"))}
    assert list(overall) == ["smplify-d", "ours", "ours-no-fz"]
    assert float(overall["smplify-d"]["v2v"]) == pytest.approx(20.0, abs=1e-3)
    assert float(overall["smplify-d"]["jpe"]) == pytest.approx(20.0, abs=1e-3)
    assert float(overall["smplify-d"]["pa_v2v"]) == pytest.approx(0.0, abs=1e-3)  # a pure shift
    assert float(overall["ours"]["v2v"]) == pytest.approx(10.0, abs=1e-3)
    assert overall["ours"]["n"] == "1" and overall["ours"]["failed"] == "1"
    assert float(overall["smplify-d"]["nc"]) == pytest.approx(90.0)
    vis = list(csv.DictReader(open(ev / "by_visibility.csv")))
    assert {(r["method"], r["visibility_bin"]) for r in vis} >= {("smplify-d", "25-50"), ("smplify-d", "75-100")}
    abl = [r["method"] for r in csv.DictReader(open(ev / "ablations.csv"))]
    assert abl == ["ours", "ours-no-fz"]
    timing = {r["method"]: r for r in csv.DictReader(open(ev / "timing.csv"))}
    assert float(timing["ours"]["time_s"]) == pytest.approx(6.0)
    assert "| smplify-d | 2 | 0 |" in (ev / "report.md").read_text()
    fails = {r["method"]: r for r in csv.DictReader(open(ev / "failures.csv"))}
    assert float(fails["smplify-d"]["jpe_median"]) == pytest.approx(20.0, abs=1e-3)
    assert float(fails["smplify-d"]["jpe_over"]) == 0.0
    assert fails["ours"]["failed"] == "1" and float(fails["ours"]["broken"]) == 50.0  # 10 mm and a failed frame
    # the dataset has no camera files: the worst-frames page says so instead of stopping the evaluation
    page = (ev / "worst_frames.md").read_text()
    assert page.startswith("# Worst frames: ours") and "No image:" in page


def test_eval_errors_name_the_folder(data, tmp_path):
    assert main(["eval", "--data", str(data), "--results", str(tmp_path / "missing")]) == 1
    (tmp_path / "empty").mkdir()
    assert main(["eval", "--data", str(data), "--results", str(tmp_path / "empty")]) == 1


def test_paired_compare_known_differences(tmp_path):
    """benchmarks/paired_compare.py: A - B on the frames both fitted, NC in points."""
    import subprocess
    import sys
    from pathlib import Path

    p = tmp_path / "per_frame.csv"
    with open(p, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "recording", "frame", "jpe", "nc"])
        for i in range(20):
            w.writerow(["a", "r", f"f{i}", 100.0 + 3.0, 0.99])
            w.writerow(["b", "r", f"f{i}", 100.0, 0.98])
        w.writerow(["a", "r", "only_a", 999.0, 0.0])       # not fitted by b: left out
        w.writerow(["b", "r", "failed", "", ""])            # failed frame: left out
    script = Path(__file__).resolve().parent.parent / "benchmarks" / "paired_compare.py"
    out = subprocess.run([sys.executable, str(script), "a", "b", "--csv", str(p), "--metrics", "jpe,nc"],
                         capture_output=True, text=True, check=True).stdout
    assert "+3.00 (95 % CI +3.00 .. +3.00), median +3.00, n = 20" in out
    assert "+1.00 (95 % CI +1.00 .. +1.00), median +1.00, n = 20" in out


def test_the_demo_hands_fz_eval_every_option_it_has():
    """``fz demo`` builds the eval's arguments with the eval's own parser (a new option, such as
    ``--worst``, must not break the demo)."""
    from core.demo import _command_args
    from core.evaluation.cli import register

    args = _command_args(register, ["--data", "D", "--results", "R", "--no-progress"])
    assert args.data == "D" and args.results == "R" and args.worst == 12 and args.no_progress
