"""The fast paths of the fitter give the same numbers as the slow ones they replace, and
``fz bench`` writes its report."""
import dataclasses
import json

import numpy as np
import pytest
import torch

from core.fit.correspondences import Correspondences, candidate_sq, exact_sq, knn
from core.geometry.nearest import distance_field, mask_distance_field
from core.threads import torch_threads


def test_candidates_equal_exact_nearest_at_the_refresh_and_after_a_small_move():
    rng = np.random.default_rng(0)
    y = torch.as_tensor(rng.uniform(-1, 1, (500, 3)), dtype=torch.float32)
    x = torch.as_tensor(rng.uniform(-1, 1, (300, 3)), dtype=torch.float32)
    cand = knn(y, x, 8)
    assert cand.shape == (300, 8)
    assert torch.allclose(candidate_sq(x, y, cand), exact_sq(x, y), atol=1e-7)
    # the moving side shifts a little: its 8 candidates still hold the true nearest
    y2 = y + 0.002 * torch.randn_like(y)
    assert torch.allclose(candidate_sq(x, y2, cand), exact_sq(x, y2), atol=1e-7)
    # k is clipped to the target count; gradients reach both sides
    xs = x[:5].clone().requires_grad_(True)
    ys = y[:3].clone().requires_grad_(True)
    d = candidate_sq(xs, ys, knn(ys, xs, 8))
    d.sum().backward()
    assert xs.grad.abs().sum() > 0 and ys.grad.abs().sum() > 0


def test_correspondences_modes():
    rng = np.random.default_rng(1)
    y = torch.as_tensor(rng.uniform(-1, 1, (200, 3)), dtype=torch.float32)
    x = torch.as_tensor(rng.uniform(-1, 1, (50, 3)), dtype=torch.float32)
    exact = Correspondences({"s2m": "exact"})
    exact.refresh("s2m", x, y)
    assert torch.allclose(exact.sq("s2m", x, y), exact_sq(x, y))
    cand = Correspondences({"s2m": "candidates", "m2s": "candidates"}, k=4)
    cand.refresh("s2m", x, y)
    assert torch.allclose(cand.sq("s2m", x, y), exact_sq(x, y), atol=1e-7)
    # a pairing never refreshed (or with other queries) falls back to the exact query
    assert torch.allclose(cand.sq("m2s", x[:10], y), exact_sq(x[:10], y))
    with pytest.raises(Exception, match="terms.nearest"):
        Correspondences({"s2m": "approximate"})


def test_mask_distance_field_is_the_distance_field_of_the_mask_nodes():
    from core.geometry.grid import grid_points

    rng = np.random.default_rng(2)
    lo, hi, D = np.array([-1.0, 0.0, 0.5]), np.array([1.0, 1.5, 2.0]), 24
    mask = rng.random((D, D, D)) > 0.97
    a = distance_field(grid_points(lo, hi, D)[mask.reshape(-1)], lo, hi, D)
    b = mask_distance_field(mask, lo, hi)
    assert np.abs(a.values - b.values).max() < 1e-5
    with pytest.raises(Exception):
        mask_distance_field(np.zeros((4, 4, 4), bool), lo, hi)


def test_torch_threads_restores_the_setting():
    old = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == old
    with torch_threads(None):
        assert torch.get_num_threads() == old


def test_anny_rest_cache_gives_the_same_body(anny_model):
    m = anny_model
    p = m.zero_params(1)
    torch.manual_seed(0)
    for k in p:
        p[k] = 0.2 * torch.randn_like(p[k])
    p["betas"].requires_grad_(True)
    live = m(**p).vertices  # shape with a gradient: never cached
    p["betas"] = p["betas"].detach()
    cached1 = m(**p).vertices
    cached2 = m(**p).vertices
    assert torch.allclose(live, cached1) and torch.allclose(cached1, cached2)
    with torch.no_grad():
        p["betas"] += 0.1  # changed in place: the cache must notice
    moved = m(**p).vertices
    p2 = {k: v.clone() for k, v in p.items()}
    m._rest_cache = None
    assert torch.allclose(moved, m(**p2).vertices) and not torch.allclose(moved, cached1)


def test_free_zone_provider_by_config():
    from core.errors import ParameterError
    from core.fit.config import load_config
    from core.freezone.from_config import make_provider
    from core.freezone.geometric import GeometricFreeZone
    from core.freezone.provider import FZNetFreeZone

    cfg = load_config("fz-tsv", ["freezone.dim=32"]).freezone
    geo = make_provider(cfg)
    assert isinstance(geo, GeometricFreeZone) and geo.dim == 32 and geo.reach == cfg.reach
    fzn = make_provider(load_config("fz-tsv-fznet", ["freezone.dim=32"]).freezone)  # geometric-only keys unused
    assert isinstance(fzn, FZNetFreeZone) and fzn.dim == 32 and fzn.floor_margin == cfg.floor_margin
    with pytest.raises(ParameterError, match="freezone.provider"):
        load_config("fz-tsv", ["freezone.provider=magic"])


FAST = ["optim.max_iter=3", "optim.max_outer=1", "init.max_iter=4", "init.always_flip=false",
        "init.yaw_sweep_deg=180.0", "stages.body.max_iter=3"]


@pytest.mark.slow
def test_fz_bench_writes_its_report(tmp_path, anny_model):
    from core.cli import main
    from core.synth.generate import PRESETS, generate

    data = tmp_path / "data"
    generate(data, dataclasses.replace(PRESETS["demo"], seed=3, scene_types=("chair",), recordings_per_type=1,
                                       frames_per_recording=2, sdf_dim=32, previews=False, single_frame_fraction=0.0),
             model=anny_model, progress=False)
    out = tmp_path / "bench"
    args = ["bench", "--data", str(data), "--frames", "2", "--methods", "prox-d,ours", "--fz-dims", "16",
            "--scan-points", "300", "--variant", "exact=terms.nearest=exact", "--out", str(out)]
    for s in FAST:
        args += ["--set", s]
    assert main(args) == 0
    md = (out / "bench.md").read_text()
    for heading in ("Per-frame time by method", "Seconds per stage, cold frames", "Seconds per term", "Free zone",
                    "How the time grows", "Scene preparation"):
        assert heading in md, heading
    info = json.loads((out / "bench.json").read_text())
    assert set(info["summary"]) == {"prox-d", "fz-tsv", "fz-tsv [exact]"}
    ours = info["summary"]["fz-tsv"]
    first = info["fits"]["fz-tsv"]["cold"][0]
    # the second frame is warm-started from the first unless that one diverged (as batches do)
    assert ours["cold"]["n"] + ours.get("warm", {}).get("n", 0) == 2
    assert ("diverged" in first["flags"]) == (ours["cold"]["n"] == 2)
    assert ours["cold"]["total"] > 0 and ours["peak_mb"] > 0 and "v2v" in ours["cold"]
    assert "fz-tsv / PROX-D (cold)" in info["ratios"]
    assert (out / "bench_scaling.png").stat().st_size > 1000
