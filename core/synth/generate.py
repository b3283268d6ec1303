"""``fz synth``: a synthetic PROX-layout dataset with ground truth, deterministic by seed.

Layout written under OUT (the PROX layout, plus ground truth and previews):

    calibration/{Color,IR}.json         one Kinect v2-like rig for the whole set
    scenes/<scene>.ply                  world frame, z up, metres
    cam2world/<scene>.json              4x4 colour camera -> world
    sdf/<scene>_sdf.npy, sdf/<scene>.json
    recordings/<rec>/{Color/*.jpg, Depth/*.png, BodyIndexColor/*.png}   mirrored like PROX
    keypoints/<rec>/<frame>_keypoints.json                              OpenPose BODY_25
    ground_truth/<rec>/<frame>.npz      body parameters, vertices/joints/BODY_25 (world), visible_ratio, scene_type
    previews/<rec>/<frame>.jpg          colour + keypoints | depth | mask, for a look by eye
    manifest.csv                        recording, frame, scene_type, visible_ratio, visibility_bin
    synth.json                          the configuration used

A recording = one scene (one room, one camera) and a short sequence of frames with smooth
motion, or a single frame. Recording names follow PROX: ``<Scene>_<subject>_<seq>``.
"""
from __future__ import annotations

import csv
import io
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from ..data.atomic import atomic_write_bytes, atomic_write_json, atomic_write_text
from ..data.file_bytes import encode_jpg, encode_ply, encode_png
from ..errors import FZError
from ..geometry.grid import DenseGrid, grid_points
from ..geometry.raycast import RayCaster
from ..geometry.sdf import save_prox_sdf
from . import detections, kinect, poses, scenes

VIS_BINS = [(0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0000001)]
VIS_BIN_NAMES = ["0-25", "25-50", "50-75", "75-100"]


@dataclass
class SynthConfig:
    """Everything that shapes a synthetic set. Noise levels: 0 = ideal, 1 = Kinect/OpenPose-like."""

    preset: str = "demo"
    seed: int = 0
    recordings_per_type: int = 1
    scene_types: tuple = scenes.SCENE_TYPES
    frames_per_recording: int = 2
    single_frame_fraction: float = 0.0
    depth_noise: float = 1.0
    mask_noise: float = 1.0
    keypoint_noise: float = 1.0
    occluder_prob: float = 0.35
    sdf_dim: int = 128
    previews: bool = True
    extra: dict = field(default_factory=dict)


PRESETS = {
    # seconds: one short recording per scene type
    "demo": SynthConfig(preset="demo", recordings_per_type=1, frames_per_recording=2),
    # hundreds of frames, all four scene types, every visibility bin populated
    "benchmark": SynthConfig(preset="benchmark", recordings_per_type=20, frames_per_recording=4,
                             single_frame_fraction=0.3, occluder_prob=0.45),
}


def visibility_bin(ratio: float) -> str:
    for (lo, hi), name in zip(VIS_BINS, VIS_BIN_NAMES):
        if lo <= ratio < hi:
            return name
    return VIS_BIN_NAMES[-1]


def frame_name(i: int, fps: float = 30.0) -> str:
    """PROX-style frame name, e.g. ``s001_frame_00001__00.00.00.033``."""
    t = (i + 1) / fps
    m, s = divmod(t, 60.0)
    return f"s001_frame_{i + 1:05d}__00.{int(m):02d}.{int(s):02d}.{int(round((s % 1) * 1000)) % 1000:03d}"


def _choose_support(scene: scenes.SceneSpec, rng) -> scenes.Support:
    kinds = [s.kind for s in scene.supports]
    weights = np.array([{"sit": 0.75, "lie": 0.65, "stand": 0.25}[k] for k in kinds])
    return scene.supports[int(rng.choice(len(kinds), p=weights / weights.sum()))]


def _place_camera(scene: scenes.SceneSpec, target: np.ndarray, facing: np.ndarray, kind: str, rng):
    """(camera position (3,), view name) inside the room, clear of furniture, seeing the target."""
    views = [("front", 0.5, (-50, 50)), ("side", 0.35, (50, 110)), ("back", 0.15, (130, 180))]
    if kind == "lie":
        views = [("front", 0.3, (-40, 40)), ("side", 0.6, (40, 110)), ("back", 0.1, (110, 150))]
    base = np.arctan2(facing[1], facing[0])
    for _ in range(60):
        name, _, (lo, hi) = views[int(rng.choice(3, p=[v[1] for v in views]))]
        az = np.deg2rad(rng.uniform(lo, hi)) * (1 if rng.random() < 0.5 else -1)
        d = rng.uniform(1.8, 3.2)
        h = rng.uniform(1.5, 2.1) if kind == "lie" else rng.uniform(1.0, 1.9)
        cam = target + d * np.array([np.cos(base + az), np.sin(base + az), 0.0])
        cam[2] = h
        if np.any(cam[:2] < scene.room_min[:2] + 0.25) or np.any(cam[:2] > scene.room_max[:2] - 0.25):
            continue
        if scene.sdf(cam[None])[0] < 0.3:
            continue
        return cam, name
    raise FZError(f"scene {scene.name}: found no camera position inside the room")


def _motion(model, params: dict, rng, n: int) -> list[dict]:
    """n parameter sets of a smooth motion starting at ``params``: an arm reach, a lean, a head
    turn, a small shift of weight (smoothstep between the start and a perturbed key pose)."""
    if n == 1:
        return [params]
    key = {k: v.clone() for k, v in params.items()}
    J = model.body_joint_names
    bp = key["body_pose"].view(-1, 3)
    kind = str(rng.choice(["reach", "lean", "head", "shift"]))
    if kind == "reach":
        side = "left" if rng.random() < 0.5 else "right"
        bp[J.index(f"{side}_shoulder"), 0] -= rng.uniform(0.3, 0.7)
        bp[J.index(f"{side}_elbow")] *= rng.uniform(0.3, 0.8)
    elif kind == "lean":
        for j in ("spine2", "spine3", "spine4"):
            bp[J.index(j), 0] += rng.uniform(0.03, 0.08)
    elif kind == "head":
        bp[J.index("neck"), 1] += rng.uniform(-0.5, 0.5)
    else:
        key["transl"] = key["transl"] + torch.tensor(np.r_[rng.normal(0, 0.03, 2), 0.0][None], dtype=torch.float32)
    out = []
    for i in range(n):
        a = i / (n - 1)
        a = a * a * (3 - 2 * a)
        out.append({k: (1 - a) * params[k] + a * key[k] for k in params})
    return out


def _preview(color, kp, depth, mask) -> np.ndarray:
    """A 3-panel BGR preview (colour with keypoints | depth | mask), each 480x270."""
    c = cv2.cvtColor(color, cv2.COLOR_RGB2BGR).copy()
    for x, y, conf in kp:
        if conf > 0:
            col = (0, 255, 0) if conf > 0.5 else (0, 165, 255)
            cv2.circle(c, (int(x), int(y)), 10, col, -1)
    c = cv2.resize(c, (480, 270))
    dn = np.clip(depth / 5.0 * 255, 0, 255).astype(np.uint8)
    d = cv2.resize(cv2.applyColorMap(dn, cv2.COLORMAP_TURBO), (480, 270))
    d[cv2.resize((depth == 0).astype(np.uint8), (480, 270)) > 0] = 0
    m = cv2.resize((mask * 255).astype(np.uint8), (480, 270))
    return np.hstack([c, d, cv2.cvtColor(m, cv2.COLOR_GRAY2BGR)])


def _npz(**arrays) -> bytes:
    bio = io.BytesIO()
    np.savez_compressed(bio, **arrays)
    return bio.getvalue()


def generate(out, config: SynthConfig, model=None, progress=True, overwrite=False) -> list[dict]:
    """Write the dataset; returns the manifest rows. Refuses a non-empty OUT unless ``overwrite``."""
    from tqdm import tqdm

    from ..body import load_body_model

    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FZError(f"{out}: output folder is not empty (pass --overwrite to write into it)")
    out.mkdir(parents=True, exist_ok=True)
    model = model or load_body_model("anny")
    rng0 = np.random.default_rng(config.seed)
    rig = kinect.make_rig(rng0)
    color_json, ir_json = rig.calibration_json()
    atomic_write_json(out / "calibration" / "Color.json", color_json)
    atomic_write_json(out / "calibration" / "IR.json", ir_json)
    jobs = [(t, i) for t in config.scene_types for i in range(config.recordings_per_type)]
    rows: list[dict] = []
    caches: dict = {}
    t_start, n_frames = time.time(), 0
    bar = tqdm(jobs, desc="fz synth", unit="rec", disable=not progress)
    for rec_idx, (stype, i) in enumerate(bar):
        rng = np.random.default_rng([config.seed, rec_idx])
        single = rng.random() < config.single_frame_fraction
        n = 1 if single else config.frames_per_recording
        rec_rows = _recording(out, config, model, rig, stype, rec_idx, n, rng, caches)
        rows += rec_rows
        n_frames += len(rec_rows)
        bar.set_postfix(frames=n_frames)
    rows.sort(key=lambda r: (r["recording"], r["frame"]))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["recording", "frame", "scene_type", "visible_ratio", "visibility_bin"])
    w.writeheader()
    for r in rows:
        w.writerow({k: r[k] for k in w.fieldnames})
    atomic_write_text(out / "manifest.csv", buf.getvalue())
    elapsed = time.time() - t_start
    atomic_write_json(out / "synth.json", {"config": asdict(config), "frames": len(rows), "seconds": round(elapsed, 1),
                                           "body_model": model.name, "topology": getattr(model, "topology", None)})
    return rows


def _recording(out, config, model, rig, stype, rec_idx, n, rng, caches) -> list[dict]:
    """Generate one recording (scene + camera + frames); retries a few scene draws."""
    for attempt in range(8):
        name = f"Syn{stype.capitalize()}{rec_idx:03d}"
        spec = scenes.make_scene(name, stype, rng)
        support = _choose_support(spec, rng)
        placed = poses.place_body(model, spec, support, rng)
        if placed is None:
            continue
        params, verts, _ = placed
        pelvis = verts.mean(0)
        target = pelvis + np.array([0.0, 0.0, rng.uniform(-0.1, 0.15)])
        cam, view = _place_camera(spec, target, support.facing, support.kind, rng)
        if rng.random() < config.occluder_prob:
            spec = scenes.add_occluder(spec, cam, pelvis, rng)
            # the occluder must not cut the body nor swallow the camera
            if spec.sdf(verts).min() < -0.01 or spec.sdf(cam[None])[0] < 0.2:
                continue
        seq = _motion(model, params, rng, n)
        frames = []
        for p in seq:
            with torch.no_grad():
                o = model(**p)
            v = o.vertices[0].numpy().astype(np.float64)
            if spec.sdf(v).min() < -0.015:
                break  # the motion ran into the furniture: keep the frames so far
            frames.append((p, o))
        if not frames:
            continue
        return _write_recording(out, config, model, rig, spec, support, cam, view, target, frames, rec_idx, rng, caches)
    raise FZError(f"synthetic recording {rec_idx} ({stype}): no valid body placement after 8 scene draws")


def _sdf_bounds(spec: scenes.SceneSpec) -> tuple[np.ndarray, np.ndarray]:
    """The SDF grid covers the furniture (and occluders) with a 0.6 m margin, floor to 2.2 m,
    inside the room: where bodies are, at a finer spacing than a whole-room grid."""
    keep = ~np.isin(spec.labels, ["wall", "floor"])
    v = spec.vertices[np.unique(spec.faces[keep])]
    lo = np.maximum(v.min(0) - 0.6, spec.room_min - 0.05)
    hi = np.minimum(v.max(0) + 0.6, spec.room_max + 0.05)
    lo[2], hi[2] = -0.1, 2.2
    return lo, hi


def _write_recording(out, config, model, rig, spec, support, cam, view, target, frames, rec_idx, rng, caches):
    cam2world = kinect.look_at(cam, target)
    rec = f"{spec.name}_{rec_idx + 1:05d}_01"
    scene_v = spec.vertices.astype(np.float32)
    atomic_write_bytes(out / "scenes" / f"{spec.name}.ply", encode_ply(scene_v, spec.faces))
    atomic_write_json(out / "cam2world" / f"{spec.name}.json", cam2world.tolist())
    lo, hi = _sdf_bounds(spec)
    grid = DenseGrid(spec.sdf(grid_points(lo, hi, config.sdf_dim)).reshape((config.sdf_dim,) * 3), lo, hi)
    save_prox_sdf(grid, out / "sdf" / f"{spec.name}_sdf.npy", out / "sdf" / f"{spec.name}.json")
    scene_caster = RayCaster(spec.vertices, spec.faces)
    T_ir_world = np.linalg.inv(cam2world @ rig.ir_to_color())
    faces = model.faces.numpy()

    def in_depth_view(p):
        pc = p @ T_ir_world[:3, :3].T + T_ir_world[:3, 3]
        uv = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), rig.K_ir, rig.dist_ir)[0].reshape(-1, 2)
        return (pc[:, 2] > 0.3) & (uv[:, 0] >= 0) & (uv[:, 0] < 512) & (uv[:, 1] >= 0) & (uv[:, 1] < 424)

    rows = []
    rdir = out / "recordings" / rec
    # the detector's rarer failures draw from a stream of their own: the rest of the set stays
    # what it was before they were added
    det_rng = np.random.default_rng([config.seed, rec_idx, 1])
    for i, (p, o) in enumerate(frames):
        fname = frame_name(i)
        v = o.vertices[0].numpy().astype(np.float64)
        img = kinect.render_frame(spec.vertices, spec.faces, spec.labels, v, faces, rig, cam2world, rng,
                                  config.depth_noise, config.mask_noise, caches=caches)
        kp, occluded = detections.openpose_keypoints(o.body25[0].numpy().astype(np.float64), scene_caster, cam2world,
                                                    rig.K_color, rng, config.keypoint_noise, back_view=(view == "back"))
        layout, _ = detections.project(o.body25[0].numpy().astype(np.float64), cam2world, rig.K_color)
        people, errors = detections.detector_errors(kp, layout, img["mask"], det_rng, config.keypoint_noise,
                                                    back_view=(view == "back"))
        ratio = detections.visible_ratio(v, faces, spec.vertices, spec.faces, cam, in_depth_view)
        depth_raw = np.clip(np.round(img["depth_m"] * 8000.0), 0, 65535).astype(np.uint16)
        mask_png = np.where(img["mask"], 0, 255).astype(np.uint8)
        atomic_write_bytes(rdir / "Color" / f"{fname}.jpg", encode_jpg(cv2.flip(cv2.cvtColor(img["color"], cv2.COLOR_RGB2BGR), 1), 92))
        atomic_write_bytes(rdir / "Depth" / f"{fname}.png", encode_png(cv2.flip(depth_raw, 1)))
        atomic_write_bytes(rdir / "BodyIndexColor" / f"{fname}.png", encode_png(cv2.flip(mask_png, 1)))
        atomic_write_json(out / "keypoints" / rec / f"{fname}_keypoints.json", detections.openpose_json(people))
        gt = {k: p[k][0].numpy() for k in ("global_orient", "transl", "body_pose", "betas")}
        gt.update(vertices_world=v.astype(np.float32), joints_world=o.joints[0].numpy(),
                  body25_world=o.body25[0].numpy(), keypoints_occluded=occluded,
                  visible_ratio=np.float32(ratio), scene_type=np.array(spec.scene_type),
                  body_model=np.array(model.name), topology=np.array(getattr(model, "topology", "")),
                  support=np.array(support.kind), view=np.array(view), mask_true=np.packbits(img["mask_true"]),
                  limb_swap=np.array(errors["limb_swap"]), second_person=np.bool_(errors["second_person"]))
        atomic_write_bytes(out / "ground_truth" / rec / f"{fname}.npz", _npz(**gt))
        if config.previews:
            atomic_write_bytes(out / "previews" / rec / f"{fname}.png", encode_png(_preview(img["color"], kp, img["depth_m"], img["mask"])))
        rows.append({"recording": rec, "frame": fname, "scene_type": spec.scene_type,
                     "visible_ratio": round(ratio, 4), "visibility_bin": visibility_bin(ratio)})
    return rows


def counts_table(rows: list[dict]) -> str:
    """Markdown table of frame counts: scene type x visibility bin."""
    types = sorted({r["scene_type"] for r in rows})
    lines = ["| scene type | " + " | ".join(VIS_BIN_NAMES) + " | total |", "|---" * (len(VIS_BIN_NAMES) + 2) + "|"]
    for t in types + ["all"]:
        sel = [r for r in rows if t == "all" or r["scene_type"] == t]
        cells = [sum(r["visibility_bin"] == b for r in sel) for b in VIS_BIN_NAMES]
        lines.append(f"| {t} | " + " | ".join(map(str, cells)) + f" | {len(sel)} |")
    return "\n".join(lines)
