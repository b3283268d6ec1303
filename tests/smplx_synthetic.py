"""A synthetic stand-in for the licensed SMPL-X model file, for tests.

``synthetic_smplx_arrays`` builds every array of a real ``SMPLX_NEUTRAL.npz`` with the real
names, shapes and kinematic tree, filled with deterministic but plausible values:

* a stick-figure T-pose skeleton (metres; y up, +z forward, +x the body's left) whose bones are
  wrapped in tubes: 10475 vertices in 8-vertex rings, faces joining neighbouring rings plus end
  caps (padded by repeating faces up to 20908);
* the 21 keypoint vertices (nose, eyes, ears, toes, heels, finger tips) at the SMPL-X indices,
  placed where they are on a body;
* skinning weights from the distance to each joint's bones (4 joints per vertex, rows sum to 1),
  a ``J_regressor`` averaging the vertices nearest each joint (rows sum to 1);
* smooth random shape (300) and head-only expression (100) blend shapes, small random pose
  correctives, orthonormal hand PCA bases and a random mean hand pose;
* face landmark arrays and a pickled ``joint2num`` entry, as in the real files.

``write_synthetic_smplx(path)`` saves them with ``np.savez``. Nothing here comes from SMPL-X.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from core.body.smplx_joints import (
    KEYPOINT_VERTICES,
    NUM_FACES,
    NUM_JOINTS,
    NUM_VERTICES,
    SKELETON_NAMES,
    SMPLX_PARENTS,
)

RING = 8  # vertices per tube ring

# Rest joint positions of the left side and the midline (right side mirrors x).
_JOINTS_LEFT = {
    "pelvis": (0.0, -0.35, 0.01), "left_hip": (0.06, -0.44, 0.0), "spine1": (0.0, -0.24, -0.01),
    "left_knee": (0.10, -0.82, 0.01), "spine2": (0.0, -0.11, 0.01), "left_ankle": (0.09, -1.22, -0.03),
    "spine3": (0.0, -0.05, 0.03), "left_foot": (0.12, -1.28, 0.09), "neck": (0.0, 0.16, -0.01),
    "left_collar": (0.07, 0.07, 0.0), "head": (0.0, 0.25, 0.03), "left_shoulder": (0.17, 0.11, -0.02),
    "left_elbow": (0.43, 0.09, -0.03), "left_wrist": (0.69, 0.09, -0.02), "jaw": (0.0, 0.22, 0.05),
    "left_eye_smplhf": (0.03, 0.33, 0.08),
}
# Finger base offsets from the wrist and the direction each finger points (left hand).
_FINGER_BASES = {
    "index": ((0.09, 0.0, 0.025), (1.0, 0.0, 0.0)), "middle": ((0.095, 0.0, 0.0), (1.0, 0.0, 0.0)),
    "pinky": ((0.08, 0.0, -0.045), (1.0, 0.0, -0.1)), "ring": ((0.09, 0.0, -0.022), (1.0, 0.0, -0.05)),
    "thumb": ((0.025, -0.015, 0.03), (0.7, 0.0, 0.7)),
}
_PHALANX = 0.028  # metres per finger segment

# Keypoint vertex positions of the left side and the midline.
_KEYPOINTS_LEFT = {
    "nose": (0.0, 0.30, 0.12), "left_eye": (0.03, 0.33, 0.105), "left_ear": (0.075, 0.31, 0.0),
    "left_big_toe": (0.10, -1.30, 0.17), "left_small_toe": (0.155, -1.30, 0.14),
    "left_heel": (0.085, -1.30, -0.07),
}


def _mirror(name: str) -> str:
    return name.replace("left", "right", 1) if name.startswith("left") else name


def rest_joints() -> np.ndarray:
    """(55, 3) float64 rest joint positions, SMPL-X joint order, canonical frame, metres."""
    pos = {}
    for name, p in _JOINTS_LEFT.items():
        pos[name] = np.array(p)
        pos[_mirror(name)] = np.array(p) * (-1.0 if name.startswith("left") else 1.0, 1, 1)
    for side, sx in (("left", 1.0), ("right", -1.0)):
        wrist = pos[f"{side}_wrist"]
        for finger, (base, direction) in _FINGER_BASES.items():
            d = np.array(direction) / np.linalg.norm(direction) * (sx, 1, 1)
            start = wrist + np.array(base) * (sx, 1, 1)
            for k in range(3):
                pos[f"{side}_{finger}{k + 1}"] = start + k * _PHALANX * d
    return np.stack([pos[n] for n in SKELETON_NAMES])


def _segments(joints: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float, int]]:
    """Bones as (start, end, radius, driving joint): parent -> child for every joint, plus a
    short end bone past each leaf (head top, toes, finger tips, chin, eyes)."""
    radius = {"pelvis": 0.13, "spine1": 0.13, "spine2": 0.14, "spine3": 0.12, "neck": 0.05,
              "head": 0.09, "hip": 0.075, "knee": 0.05, "ankle": 0.04, "foot": 0.03,
              "collar": 0.05, "shoulder": 0.045, "elbow": 0.035, "wrist": 0.03, "jaw": 0.03,
              "eye": 0.012}
    segs = []
    for j in range(1, NUM_JOINTS):
        p = SMPLX_PARENTS[j]
        key = next((k for k in radius if k in SKELETON_NAMES[p]), None)
        r = radius.get(key, 0.008)                                   # fingers: thin
        if SKELETON_NAMES[p] == "head" and SKELETON_NAMES[j] != "jaw":
            continue                                                 # eyes get their own bones
        segs.append((joints[p], joints[j], r, p))
    children = {p for p in SMPLX_PARENTS if p >= 0}
    for j in range(NUM_JOINTS):
        if j in children and SKELETON_NAMES[j] != "head":
            continue
        name = SKELETON_NAMES[j]
        if name == "head":
            end, r = joints[j] + (0, 0.2, 0), 0.09
        elif "eye" in name:
            end, r = joints[j] + (0, 0, 0.015), 0.012
        elif name == "jaw":
            end, r = joints[j] + (0, -0.03, 0.05), 0.03
        elif "foot" in name:
            end, r = joints[j] + (0, -0.01, 0.07), 0.03
        else:                                                        # finger tips
            direction = joints[j] - joints[SMPLX_PARENTS[j]]
            end, r = joints[j] + 0.8 * direction, 0.007
        segs.append((joints[j], np.asarray(end, dtype=float), r, j))
    return segs


def _tube(a, b, r, rings: int, rng) -> np.ndarray:
    """(rings * RING, 3) points on a tube around segment a -> b, ring after ring."""
    d = b - a
    length = np.linalg.norm(d)
    d = d / length
    helper = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    w = np.cross(d, u)
    t = np.linspace(0.0, 1.0, rings)[:, None, None]
    phi = 2 * np.pi * (np.arange(RING) / RING + rng.uniform(0, 0.02, (rings, RING)))[..., None]
    rad = r * (1 - 0.15 * t)
    pts = a + t * length * d + rad * (np.cos(phi) * u + np.sin(phi) * w)
    return pts.reshape(-1, 3)


def _tube_faces(first: int, rings: int) -> np.ndarray:
    """Triangles joining consecutive rings of one tube plus both end caps (fans)."""
    idx = first + np.arange(rings * RING).reshape(rings, RING)
    nxt = np.roll(idx, -1, axis=1)
    quads_a = np.stack([idx[:-1], nxt[:-1], idx[1:]], -1).reshape(-1, 3)
    quads_b = np.stack([nxt[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 3)
    k = np.arange(1, RING - 1)
    cap0 = np.stack([np.full_like(k, idx[0, 0]), idx[0, k + 1], idx[0, k]], -1)
    cap1 = np.stack([np.full_like(k, idx[-1, 0]), idx[-1, k], idx[-1, k + 1]], -1)
    return np.concatenate([quads_a, quads_b, cap0, cap1])


def _keypoint_positions(joints: np.ndarray) -> dict[str, np.ndarray]:
    """Plausible positions of the 21 SMPL-X keypoint vertices on the synthetic body."""
    pos = {}
    for name, p in _KEYPOINTS_LEFT.items():
        pos[name] = np.array(p)
        pos[_mirror(name)] = np.array(p) * (-1.0 if name.startswith("left") else 1.0, 1, 1)
    for side in ("left", "right"):
        for finger in ("thumb", "index", "middle", "ring", "pinky"):
            j3 = SKELETON_NAMES.index(f"{side}_{finger}3")
            pos[f"{side}_{finger}"] = joints[j3] + 0.8 * (joints[j3] - joints[j3 - 1])
    return pos


def _mesh(joints: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray, list, list]:
    """(V, 3) vertices with the keypoint vertices at their SMPL-X indices, (F, 3) faces, the
    bones, and per joint the indices of the tube rings centred on it."""
    segs = _segments(joints)
    reserved = sorted(KEYPOINT_VERTICES.values())
    budget = NUM_VERTICES - len(reserved)
    share = np.array([np.linalg.norm(b - a) * (r + 0.02) for a, b, r, _ in segs])
    rings = np.maximum(2, np.floor(share / share.sum() * (budget // RING))).astype(int)
    rings[np.argmax(share)] += budget // RING - rings.sum()
    pts, faces, first = [], [], 0
    joint_rings = [[] for _ in range(NUM_JOINTS)]
    for (a, b, r, _), n in zip(segs, rings):
        pts.append(_tube(a, b, r, n, rng))
        faces.append(_tube_faces(first, n))
        for j in np.flatnonzero(np.linalg.norm(joints - a, axis=1) < 1e-9):
            joint_rings[j].append(first + np.arange(RING))
        for j in np.flatnonzero(np.linalg.norm(joints - b, axis=1) < 1e-9):
            joint_rings[j].append(first + (n - 1) * RING + np.arange(RING))
        first += n * RING
    grid = np.concatenate(pts)
    filler = grid[rng.choice(len(grid), budget - len(grid))] + rng.normal(0, 1e-3, (budget - len(grid), 3))
    grid = np.concatenate([grid, filler])
    # grid vertex i goes to the i-th index that is not a keypoint index
    slot = np.setdiff1d(np.arange(NUM_VERTICES), reserved)
    verts = np.zeros((NUM_VERTICES, 3))
    verts[slot] = grid
    for name, p in _keypoint_positions(joints).items():
        verts[KEYPOINT_VERTICES[name]] = p
    faces = slot[np.concatenate(faces)]
    faces = np.resize(faces, (NUM_FACES, 3))          # pad by repeating (or trim)
    joint_rings = [slot[np.concatenate(r)] for r in joint_rings]
    return verts, faces, segs, joint_rings


def _point_segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) distances from points x (N, 3) to the segment a -> b."""
    d = b - a
    t = np.clip(((x - a) @ d) / (d @ d), 0.0, 1.0)
    return np.linalg.norm(x - (a + t[:, None] * d), axis=1)


def _skinning_weights(verts: np.ndarray, segs: list, sigma: float = 0.03, top: int = 4) -> np.ndarray:
    """(V, 55) weights from the distance to each joint's bones; ``top`` joints per vertex."""
    dist = np.full((len(verts), NUM_JOINTS), np.inf)
    for a, b, _, j in segs:
        dist[:, j] = np.minimum(dist[:, j], _point_segment_distance(verts, a, b))
    rel = dist - dist.min(1, keepdims=True)
    w = np.exp(-(rel / sigma) ** 2)
    cutoff = -np.sort(-w, axis=1)[:, top - 1:top]
    w[w < cutoff] = 0.0
    return w / w.sum(1, keepdims=True)


def _joint_regressor(joint_rings: list, rng) -> np.ndarray:
    """(55, V): each joint a random positive average of the tube rings centred on it (so the
    regressed rest joints land near the designed ones); rows sum to 1."""
    reg = np.zeros((NUM_JOINTS, NUM_VERTICES))
    for j, ring in enumerate(joint_rings):
        reg[j, ring] = rng.uniform(0.8, 1.2, len(ring))
    return reg / reg.sum(1, keepdims=True)


def _shape_dirs(verts: np.ndarray, rng, n_shape: int, n_expr: int) -> np.ndarray:
    """(V, 3, n_shape + n_expr) smooth random blend shapes (affine fields; expression ones
    confined to the head), metres per unit coefficient."""
    n = n_shape + n_expr
    homog = np.concatenate([verts - verts.mean(0), np.ones((len(verts), 1))], 1)   # (V, 4)
    scale = np.concatenate([0.03 / (1 + np.arange(n_shape) / 10), np.full(n_expr, 0.004)])
    affine = rng.normal(size=(4, 3, n)) * scale
    dirs = (homog @ affine.reshape(4, -1)).reshape(len(verts), 3, n).astype(np.float32)
    head = 1 / (1 + np.exp(-(verts[:, 1] - 0.2) / 0.02))                            # soft mask
    dirs[:, :, n_shape:] *= head[:, None, None].astype(np.float32)
    dirs += 1e-4 * rng.standard_normal(dirs.shape, dtype=np.float32)
    return dirs


def synthetic_smplx_arrays(seed: int = 0, shape_components: int = 400) -> dict[str, np.ndarray]:
    """Every array of an SMPL-X ``.npz`` (real names and shapes), float32 where SMPL-X stores
    floats. ``shape_components`` 400 mimics SMPL-X 1.1 (300 shape + 100 expression), 20 the
    1.0 release (10 + 10)."""
    rng = np.random.default_rng(seed)
    joints = rest_joints()
    verts, faces, segs, joint_rings = _mesh(joints, rng)
    n_shape = 300 if shape_components >= 400 else 10
    kintree = np.stack([np.array(SMPLX_PARENTS), np.arange(NUM_JOINTS)]).astype(np.int64)
    kintree[0, 0] = 4294967295                      # how the real files store "no parent"
    head_faces = np.flatnonzero(verts[faces[:, 0], 1] > 0.25)
    bary = rng.uniform(0.1, 1.0, (51, 3))
    dyn_bary = rng.uniform(0.1, 1.0, (79, 17, 3))
    hands = {}
    for side in "lr":
        q, _ = np.linalg.qr(rng.normal(size=(45, 45)))
        hands[f"hands_components{side}"] = q.T.astype(np.float32)
        hands[f"hands_mean{side}"] = rng.normal(0, 0.15, 45).astype(np.float32)
        hands[f"hands_coeffs{side}"] = rng.normal(0, 0.5, (100, 45)).astype(np.float32)
    return {
        "v_template": verts.astype(np.float32),
        "f": faces.astype(np.uint32),
        "shapedirs": _shape_dirs(verts, rng, n_shape, shape_components - n_shape),
        "posedirs": 2e-4 * rng.standard_normal((NUM_VERTICES, 3, 486), dtype=np.float32),
        "J_regressor": _joint_regressor(joint_rings, rng).astype(np.float32),
        "weights": _skinning_weights(verts, segs).astype(np.float32),
        "kintree_table": kintree,
        **hands,
        "lmk_faces_idx": rng.choice(head_faces, 51).astype(np.uint32),
        "lmk_bary_coords": (bary / bary.sum(1, keepdims=True)).astype(np.float32),
        "dynamic_lmk_faces_idx": rng.choice(head_faces, (79, 17)).astype(np.uint32),
        "dynamic_lmk_bary_coords": (dyn_bary / dyn_bary.sum(-1, keepdims=True)).astype(np.float32),
        "joint2num": np.array({n: i for i, n in enumerate(SKELETON_NAMES)}, dtype=object),
    }


def write_synthetic_smplx(path, arrays: dict | None = None, seed: int = 0) -> Path:
    """Save a synthetic SMPL-X model (``arrays`` or ``synthetic_smplx_arrays(seed)``) to
    ``path`` (an ``.npz`` file name) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **(arrays if arrays is not None else synthetic_smplx_arrays(seed)))
    return path
