"""Tiny synthetic frames with known answers, for tests and benchmarks of the fitter (no files).

``render_frame`` poses a body, ray casts it together with a scene from a pinhole colour camera and
returns a ``core.data.Frame`` (scan = body pixels' first hits, keypoints = projected BODY_25) plus
the ground truth. ``simple_scene`` is a floor and, optionally, a table in front of the legs.

World frame: z up, metres. The default camera stands 2.6 m in front of the origin at 1.1 m
height looking along +y; the default body stands at the origin facing the camera.
"""
from __future__ import annotations

import numpy as np
import torch

from ..fit.camera import Camera

# colour camera -> world: camera x -> world x, camera y (down) -> world -z, camera z -> world +y
CAM_R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
FACING_CAMERA = (np.pi / 2, 0.0, 0.0)  # canonical (y up, z forward) -> world z up, facing -y


def default_camera(distance: float = 2.6, height: float = 1.1) -> Camera:
    """PROX intrinsics; camera at (0, -distance, height), looking along +y."""
    c2w = np.eye(4)
    c2w[:3, :3] = CAM_R
    c2w[:3, 3] = [0.0, -distance, height]
    return Camera.prox_default(c2w)


def box_mesh(centre, size):
    """(8, 3) vertices and (12, 3) outward faces of an axis-aligned box."""
    import trimesh

    m = trimesh.creation.box(extents=size)
    return np.asarray(m.vertices) + np.asarray(centre, float), np.asarray(m.faces)


def simple_scene(table: bool = True, name: str = "SynthRoom"):
    """A ``core.data.Scene``: a 6 x 6 m floor slab (top at z = 0) and, with ``table``, a
    1.2 x 0.5 x 0.8 m table top... as a solid block between the body and the camera (hiding the
    legs)."""
    from ..data.types import Scene

    parts = [box_mesh([0.0, 0.0, -0.05], [6.0, 6.0, 0.1])]
    if table:
        parts.append(box_mesh([0.0, -0.6, 0.4], [1.2, 0.4, 0.8]))
    vs, fs, n = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + n)
        n += len(v)
    cam = default_camera()
    return Scene(name=name, vertices=np.concatenate(vs).astype(np.float32), faces=np.concatenate(fs).astype(np.int64),
                 cam2world=cam.cam2world, sdf=None, path=None)


def standing_params(model, body_pose=None, betas=None, transl=None, orient=FACING_CAMERA) -> dict:
    """(1, n) torch params of a body standing with its feet on z = 0 at x = y = 0."""
    p = model.zero_params(1)
    p["global_orient"] = torch.tensor([orient], dtype=torch.float32)
    if body_pose is not None:
        p["body_pose"] = torch.as_tensor(body_pose, dtype=torch.float32).reshape(1, -1).clone()
    if betas is not None:
        p["betas"] = torch.as_tensor(betas, dtype=torch.float32).reshape(1, -1).clone()
    with torch.no_grad():
        v = model(**p).vertices[0]
    t = torch.tensor([[-float(v[:, 0].mean()), -float(v[:, 1].mean()), -float(v[:, 2].min())]])
    p["transl"] = t if transl is None else torch.as_tensor(transl, dtype=torch.float32).reshape(1, 3) + t
    return p


def render_frame(model, params: dict, scene, camera: Camera, stride: int = 4, kp_conf: float = 0.9,
                 kp_noise_px: float = 0.0, seed: int = 0, recording: str = "SynthRoom_00000_01",
                 name: str = "s001_frame_00001__00.00.00.029"):
    """(Frame, ground truth dict) of ``model(**params)`` in ``scene`` seen by ``camera``.

    The scan: first hits of rays through every ``stride``-th pixel that land on the body, colour
    camera and world frame. The mask: those pixels (blocks of stride^2). Keypoints: BODY_25
    projected, confidence ``kp_conf``, Gaussian pixel noise ``kp_noise_px``. No depth image
    (zeros), no colour. Ground truth: vertices_world, body25_world, joints_world, params.
    """
    from ..data.types import Frame
    from ..geometry.raycast import RayCaster

    with torch.no_grad():
        out = model(**params)
    bv = out.vertices[0].numpy().astype(np.float64)
    bf = model.faces.numpy()
    sv = np.asarray(scene.vertices, np.float64)
    sf = np.asarray(scene.faces)
    rc = RayCaster(np.concatenate([bv, sv]), np.concatenate([bf, sf + len(bv)]))
    uv, dirs_cam = camera.pixel_rays_cam(stride)
    h, w = uv.shape[:2]
    d_world = dirs_cam.reshape(-1, 3) @ camera.cam2world[:3, :3].T
    origin = camera.center_world
    dist, tri = rc.first_hit(np.broadcast_to(origin, d_world.shape), d_world)
    body = (tri >= 0) & (tri < len(bf)) & np.isfinite(dist)
    pts_world = origin + d_world[body] * dist[body, None]
    pts_cam = camera.to_cam_np(pts_world)
    mask_small = body.reshape(h, w)
    mask = np.kron(mask_small, np.ones((stride, stride), bool))[:camera.height, :camera.width]
    kp2d = camera.project(out.body25[0]).numpy()
    rng = np.random.default_rng(seed)
    kp2d = kp2d + rng.normal(0.0, kp_noise_px, kp2d.shape) if kp_noise_px else kp2d
    kp = np.concatenate([kp2d, np.full((25, 1), kp_conf)], 1).astype(np.float32)
    frame = Frame(recording=recording, name=name, index=0, color=None, depth_m=np.zeros((424, 512), np.float32),
                  mask=mask, keypoints=kp, hand_left=None, hand_right=None, face=None, gender=None,
                  scan_cam=pts_cam.astype(np.float32), scan_colors=np.ones((len(pts_cam), 3), np.float32),
                  scan_world=pts_world.astype(np.float32), flags=[], scene=scene.name, cam2world=camera.cam2world)
    gt = {"vertices_world": bv.astype(np.float32), "body25_world": out.body25[0].numpy(),
          "joints_world": out.joints[0].numpy(), **{k: v.numpy() for k, v in params.items()}}
    return frame, gt
