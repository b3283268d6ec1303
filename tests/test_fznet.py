"""FZNet (core/freezone): network, training data, training, shipped weights, provider.

Data: one tiny synthetic recording generated here with seed 12345 (the shipped weights were
trained on the benchmark sets of seeds 0 and 2), so its frame is held out for the shipped weights.
"""
import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from core.errors import FZError, InputFileError
from core.freezone.dataset import DataConfig, FZNetData, build_cache
from core.freezone.inference import (
    DEFAULT_THRESHOLD,
    FZNetPredictor,
    default_weights_path,
    load_fznet,
    save_fznet,
    zone_field,
)
from core.freezone.network import Decoder, FZNet, FZNetConfig, fz_loss

TINY = dict(hidden=32, latent=32, blocks=3, dec_width=64, dec_layers=3, skip_at=1, scene_points=256, body_points=128)
TINY_DATA = dict(scene_cache=1024, scan_cache=1024, body_cache=1024, queries=512)


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory, anny_model):
    from core.synth.generate import PRESETS, generate

    out = tmp_path_factory.mktemp("fznet_set")
    cfg = dataclasses.replace(PRESETS["demo"], seed=12345, scene_types=("sofa",), recordings_per_type=1,
                              frames_per_recording=2, sdf_dim=64, previews=False, occluder_prob=0.0)
    generate(out, cfg, model=anny_model, progress=False)
    return out


@pytest.fixture(scope="module")
def tiny_data(tiny_set, tmp_path_factory):
    cfg = DataConfig(**TINY_DATA)
    path = build_cache(tiny_set, cfg, cache_folder=tmp_path_factory.mktemp("fznet_cache"), progress=False)
    return FZNetData(path, cfg)


@pytest.mark.parametrize("pe", [0, 3])
def test_decoder_factorisation_equals_concatenation(pe):
    torch.manual_seed(0)
    dec = Decoder(latent_dim=6, width=16, layers=4, skip_at=2, dropout=0.0, pe_freqs=pe).eval()
    lat, xyz = torch.randn(2, 6), torch.randn(2, 5, 3)
    inp = torch.cat([lat[:, None].expand(-1, 5, -1), dec.encode_xyz(xyz)], -1)
    assert inp.shape[-1] == 6 + 3 + 6 * pe
    x = torch.relu(dec.hidden[0](inp))
    x = torch.relu(dec.hidden[1](x))
    x = torch.relu(dec.hidden[2](torch.cat([x, inp], -1)))
    x = torch.relu(dec.hidden[3](x))
    ref = torch.tanh(dec.out(x))
    assert torch.allclose(dec(lat, xyz), ref, atol=1e-6)
    net = FZNet(FZNetConfig(**TINY))
    out = net(torch.randn(2, 256, 3), torch.randn(2, 128, 3), torch.randn(2, 40, 3))
    assert out.shape == (2, 40, 2) and out.abs().max() < 1


@pytest.mark.slow
def test_cache_targets_are_true_distances(tiny_data):
    d = tiny_data
    assert len(d) == 2 and d.scene_pts.shape[1:] == (1024, 3)
    i = 0
    # on the true body surface the body target is ~0; scene samples lie on the scene surface
    t_body = d.targets(i, d.body_surf[i][:200])[:, 0]
    assert np.abs(t_body).max() < 1e-4
    t_scene = d.targets(i, d.scene_pts[i][:200])[:, 1]
    assert np.median(np.abs(t_scene)) < 0.02
    # inside the body the signed distance is negative; the pelvis is inside
    assert d.targets(i, np.zeros((1, 3)))[0, 0] < -0.02
    rng = np.random.default_rng(0)
    s, b, q, t = d.draw(i, rng, 256, 128)
    assert s.shape == (256, 3) and b.shape == (128, 3) and q.shape == (512, 3) and t.shape == (512, 2)
    assert np.all(np.abs(q[-int(round(0.05 * 512)):]) <= 1.0)
    assert np.linalg.norm(s, axis=1).max() < 1.2      # the 1 m scene ball (+ jitter)


@pytest.mark.slow
def test_tiny_training_loss_falls(tiny_data):
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)   # tiny ops: threads only add synchronisation
    net = FZNet(FZNetConfig(**TINY, dropout=0.0))
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    fixed = tiny_data.batch([0, 1], np.random.default_rng(7), 256, 128, augment=False)

    def held():
        net.eval()
        with torch.no_grad():
            return float(fz_loss(net(*fixed[:3]), fixed[3], 0.1))

    before = held()
    rng = np.random.default_rng(1)
    for _ in range(40):
        net.train()
        s, b, q, t = tiny_data.batch([0, 1], rng, 256, 128)
        opt.zero_grad()
        fz_loss(net(s, b, q), t, 0.1).backward()
        opt.step()
    after = held()
    torch.set_num_threads(threads)
    assert after < 0.8 * before, (before, after)


@pytest.mark.slow
def test_train_command_checkpoint_and_resume(tiny_set, tmp_path):
    from core.freezone.train import TrainOptions, train_fznet

    opts = TrainOptions(data=[str(tiny_set)], out=str(tmp_path / "out"), epochs=1, seed=3, cache=str(tmp_path / "c"),
                        checkpoint=str(tmp_path / "ck.pt"), progress=False, card=False, net=TINY, datacfg=TINY_DATA,
                        batch_size=2, holdout=0.0, threads=1)
    s1 = train_fznet(opts)
    assert s1["epochs_done"] == 1 and (tmp_path / "out" / "fznet.pt").is_file() and (tmp_path / "ck.pt").is_file()
    with pytest.raises(FZError, match="--resume"):
        train_fznet(opts)
    s2 = train_fznet(dataclasses.replace(opts, epochs=2, resume=True))
    assert s2["epochs_done"] == 2 and [h["epoch"] for h in s2["history"]] == [1, 2]
    m = load_fznet(tmp_path / "out" / "fznet.pt")
    assert m.config.hidden == 32
    side = json.loads((tmp_path / "out" / "fznet.json").read_text())
    assert side["info"]["held_out_loss"] == pytest.approx(min(h["held_out_loss"] for h in s2["history"]))


def test_fz_train_help():
    from core.cli import build_parser

    p = build_parser()
    sub = p._subparsers._group_actions[0].choices["train"]
    text = sub.format_help()
    for opt in ("--data", "--out", "--epochs", "--resume", "--seed", "--device"):
        assert opt in text


# -- shipped weights ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def held_out_frame(tiny_set):
    from core.data.prox import ProxDataset
    from core.fit.scene_prep import prepare_scene

    ds = ProxDataset(tiny_set)
    rec = ds.recordings()[0]
    name = ds.frames(rec)[0]
    frame = ds.load_frame(rec, name, with_color=False)
    prep = prepare_scene(ds.load_scene(ds.scene_name(rec)), calibration=ds.calibration())
    return frame, prep, ds.ground_truth(rec, name)


@pytest.fixture(scope="module")
def shipped_zone(held_out_frame):
    from core.freezone.provider import FZNetFreeZone

    frame, prep, gt = held_out_frame
    prov = FZNetFreeZone()
    centre = gt["body25_world"][8].astype(np.float64)
    return prov, prov.compute(centre, frame, prep, None), centre


def test_shipped_weights_load():
    path = default_weights_path()
    m = load_fznet(path)
    side = json.loads(path.with_suffix(".json").read_text())
    assert m.config.to_dict() == side["config"]
    assert path.stat().st_size < 8e6


@pytest.mark.slow
def test_shipped_weights_free_zone_contains_the_body(held_out_frame, shipped_zone):
    """Coverage = share of the true body's vertices that have a free-zone point within
    DEFAULT_THRESHOLD (3.2 cm) -- the same threshold that defines the zone around the body.
    Tightness = free-zone points / true free-zone points (the true zone: grid nodes within the
    threshold of the true body or inside it, outside the scene, above the floor); recall = share
    of the true zone's nodes that are free."""
    from scipy.spatial import cKDTree

    from core.freezone.dataset import body_signed_distance

    frame, prep, gt = held_out_frame
    _, zone, centre = shipped_zone
    assert len(zone.points) > 100
    v = gt["vertices_world"].astype(np.float64)
    d = cKDTree(zone.points).query(v, k=1)[0]
    coverage = float(np.mean(d <= DEFAULT_THRESHOLD))
    assert coverage >= 0.75, coverage
    # not trivially everything: compare with the true zone on the same grid
    nodes = zone.field.points()
    near = np.all(np.abs(nodes - v.mean(0)) < 1.2, axis=1)
    sd = np.full(len(nodes), np.inf)
    from core.body import load_body_model

    sd[near] = body_signed_distance(nodes[near], v, load_body_model("anny").faces.numpy())
    true_zone = (sd < DEFAULT_THRESHOLD) & (prep.sdf_np(nodes) > 0.005) & (nodes[:, 2] > prep.floor_z + 0.1)
    free = zone.field.values.reshape(-1) == 0
    iou = (free & true_zone).sum() / max((free | true_zone).sum(), 1)
    print(f"coverage {coverage:.3f}, zone {len(zone.points)} / true {true_zone.sum()} nodes, IoU {iou:.3f}")
    # the shipped CPU-trained weights blur the body (held-out precision ~0.2, see the model card):
    # bound the blur loosely, and require the zone to overlap the true one substantially
    assert 0.5 * true_zone.sum() < len(zone.points) < 8.0 * true_zone.sum()
    assert (free & true_zone).sum() > 0.7 * true_zone.sum()
    assert iou > 0.1, iou


@pytest.mark.slow
def test_provider_returns_fit_freezone(held_out_frame, shipped_zone):
    from core.freezone.geometric import FreeZone
    from core.geometry.nearest import distance_field

    frame, prep, gt = held_out_frame
    prov, zone, centre = shipped_zone
    assert isinstance(zone, FreeZone)
    assert zone.points.dtype == np.float32 and zone.points.ndim == 2 and zone.points.shape[1] == 3
    f = zone.field
    assert f.dim == 64 and np.allclose(f.grid_min, centre - 1.0) and np.allclose(f.grid_max, centre + 1.0)
    ref = distance_field(zone.points, f.grid_min, f.grid_max, 64)
    assert np.abs(ref.values - f.values).max() < 1e-5
    x = torch.as_tensor(zone.points[:50], dtype=torch.float64).requires_grad_(True)
    assert float(zone.distance(x).detach().abs().max()) < 1e-6
    y = (x + torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64)).detach().requires_grad_(True)
    dist = zone.distance(y)
    dist.sum().backward()
    assert torch.isfinite(y.grad).all()
    assert zone.info["points"] == len(zone.points)
    # the encodings are reused for the same frame and centre
    again = prov.compute(centre, frame, prep, None)
    assert np.array_equal(again.points, zone.points)
    # an empty scan gives an empty zone (the FZ term switches off)
    empty = dataclasses.replace(frame, scan_world=np.zeros((0, 3), np.float32))
    z0 = prov.compute(centre, empty, prep, None)
    assert isinstance(z0, FreeZone) and len(z0.points) == 0 and z0.field is None
    assert float(z0.distance(torch.zeros(3, 3)).abs().sum()) == 0.0


def test_zone_field_matches_distance_field():
    from core.geometry.nearest import distance_field

    rng = np.random.default_rng(0)
    mask = rng.random((12, 12, 12)) < 0.03
    lo, hi = np.array([0.0, -1.0, 2.0]), np.array([1.0, 1.0, 3.5])
    f = zone_field(mask, lo, hi)
    pts = f.points()[mask.reshape(-1)]
    assert np.abs(distance_field(pts, lo, hi, 12).values - f.values).max() < 1e-5
    assert zone_field(np.zeros((4, 4, 4), bool), lo, hi) is None


# -- broken weights ----------------------------------------------------------------------------
def _copy_shipped(tmp_path):
    src = default_weights_path()
    dst = tmp_path / "fznet.pt"
    shutil.copy(src, dst)
    shutil.copy(src.with_suffix(".json"), tmp_path / "fznet.json")
    return dst


def test_broken_weights_raise_input_file_error(tmp_path):
    ok = _copy_shipped(tmp_path)
    load_fznet(ok)
    # truncated (the sidecar's sha256 catches it; without the sidecar torch.load fails)
    data = ok.read_bytes()
    (tmp_path / "trunc").mkdir()
    t = tmp_path / "trunc" / "fznet.pt"
    t.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputFileError, match="cannot read the FZNet weights") as e:
        load_fznet(t)
    assert str(t) in str(e.value)
    shutil.copy(tmp_path / "fznet.json", tmp_path / "trunc" / "fznet.json")
    with pytest.raises(InputFileError, match="sha256") as e:
        load_fznet(t)
    assert str(t) in str(e.value)
    # garbage
    g = tmp_path / "garbage.pt"
    g.write_bytes(b"not a torch file at all" * 10)
    with pytest.raises(InputFileError) as e:
        load_fznet(g)
    assert str(g) in str(e.value)
    # missing
    with pytest.raises(InputFileError, match="not found"):
        load_fznet(tmp_path / "nope.pt")
    # a torch file that is not FZNet weights
    o = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, o)
    with pytest.raises(InputFileError, match="not an FZNet weights file"):
        load_fznet(o)


def test_mismatched_weights_raise_input_file_error(tmp_path):
    ok = _copy_shipped(tmp_path)
    blob = torch.load(ok, weights_only=True)
    # wrong shapes: the config says one width, the tensors have another
    (tmp_path / "shape").mkdir()
    bad = dict(blob, config=dict(blob["config"], hidden=blob["config"]["hidden"] * 2))
    p = tmp_path / "shape" / "fznet.pt"
    torch.save(bad, p)
    with pytest.raises(InputFileError, match="wrong shapes") as e:
        load_fznet(p)
    assert str(p) in str(e.value)
    # a tensor missing
    (tmp_path / "missing").mkdir()
    sd = dict(blob["state_dict"])
    sd.pop(next(iter(sd)))
    p = tmp_path / "missing" / "fznet.pt"
    torch.save(dict(blob, state_dict=sd), p)
    with pytest.raises(InputFileError, match="missing"):
        load_fznet(p)
    # a bad config
    (tmp_path / "cfg").mkdir()
    p = tmp_path / "cfg" / "fznet.pt"
    torch.save(dict(blob, config=dict(blob["config"], colour="blue")), p)
    with pytest.raises(InputFileError, match="bad FZNet config"):
        load_fznet(p)
    # weights fine, but the sidecar JSON describes another config
    (tmp_path / "side").mkdir()
    other = FZNet(FZNetConfig(**TINY))
    p = save_fznet(other, tmp_path / "side" / "fznet.pt")
    side = json.loads(p.with_suffix(".json").read_text())
    side["config"]["dec_width"] = 999
    p.with_suffix(".json").write_text(json.dumps(side))
    with pytest.raises(InputFileError, match="config does not match") as e:
        load_fznet(p)
    assert "fznet.json" in str(e.value)
    # corrupt sidecar
    p.with_suffix(".json").write_text("{not json")
    with pytest.raises(InputFileError, match="sidecar"):
        load_fznet(p)
    # predictor built on a path propagates the error
    with pytest.raises(InputFileError):
        FZNetPredictor(p)
