"""Procedural rooms with furniture of the paper's four scene types, plus occluders.

World frame: z up, floor at z = 0, metres. A scene is a list of named boxes (and a few other
primitives), each closed, concatenated into one mesh; ``Scene.labels`` gives each face's object
so the colour render can shade objects differently.

Scene types: ``booth`` (bench + table), ``chair`` (chair + desk), ``sofa`` (sofa + coffee
table), ``bed``. Each describes the ``Support`` a body is placed on.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SCENE_TYPES = ("booth", "chair", "sofa", "bed")

# base colours (RGB 0..1) per object kind, for the shaded colour image
COLORS = {
    "floor": (0.55, 0.5, 0.45), "wall": (0.85, 0.84, 0.8), "seat": (0.35, 0.3, 0.55),
    "table": (0.6, 0.42, 0.25), "bed": (0.8, 0.8, 0.88), "occluder": (0.3, 0.55, 0.35),
    "plant": (0.2, 0.5, 0.2), "box": (0.7, 0.6, 0.4), "body": (0.86, 0.68, 0.58),
}


@dataclass
class Support:
    """Where the body goes. All world frame, metres.

    kind: 'sit' (on a seat, facing ``facing``), 'lie' (on a bed), 'stand'.
    centre: (3,) the seat/bed top centre (z = top height) or the standing spot (z = 0).
    facing: (3,) unit horizontal vector, the way a seated/standing person faces.
    extent: (2,) half-size of the support along ``facing`` and across it.
    back: distance from ``centre`` to the backrest front along -facing (inf if none).
    """

    kind: str
    centre: np.ndarray
    facing: np.ndarray
    extent: np.ndarray
    back: float = np.inf


@dataclass
class SceneSpec:
    """A generated room. vertices (V, 3) float64, faces (F, 3) int64, labels (F,) object kinds."""

    name: str
    scene_type: str
    vertices: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    supports: list
    room_min: np.ndarray
    room_max: np.ndarray
    meta: dict = field(default_factory=dict)
    primitives: list = field(default_factory=list)

    def sdf(self, points) -> np.ndarray:
        """(N,) signed distance of world points to the scene (negative inside), metres."""
        return union_sdf(self.primitives, points)


def box(centre, size, yaw: float = 0.0):
    """A closed box: (8, 3) vertices, (12, 3) outward triangles. centre (3,), size (3,) full sizes."""
    s = np.asarray(size, float) / 2.0
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * s
    c, sn = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
    v = corners @ R.T + np.asarray(centre, float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def cylinder(centre_bottom, radius, height, sections: int = 16):
    """A closed vertical cylinder (prism): vertices, outward triangles."""
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    v = m.vertices + np.asarray(centre_bottom, float) + np.array([0, 0, height / 2.0])
    return v, np.asarray(m.faces)


def sphere(centre, radius):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    return m.vertices + np.asarray(centre, float), np.asarray(m.faces)


def primitive_sdf(prim: tuple, p: np.ndarray) -> np.ndarray:
    """Exact signed distance (N,) of points p (N, 3) to one primitive (negative inside):
    ('box', centre, size, yaw), ('cylinder', centre_bottom, radius, height), ('sphere', centre, radius)."""
    kind = prim[0]
    if kind == "box":
        _, c, size, yaw = prim
        co, sn = np.cos(yaw), np.sin(yaw)
        d = p - np.asarray(c)
        q = np.stack([co * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + co * d[:, 1], d[:, 2]], 1)
        e = np.abs(q) - np.asarray(size) / 2.0
        return np.linalg.norm(np.maximum(e, 0.0), axis=1) + np.minimum(e.max(1), 0.0)
    if kind == "cylinder":
        _, c, r, h = prim
        d = p - np.asarray(c)
        e = np.stack([np.linalg.norm(d[:, :2], axis=1) - r, np.abs(d[:, 2] - h / 2.0) - h / 2.0], 1)
        return np.linalg.norm(np.maximum(e, 0.0), axis=1) + np.minimum(e.max(1), 0.0)
    _, c, r = prim
    return np.linalg.norm(p - np.asarray(c), axis=1) - r


def union_sdf(primitives: list, points, chunk: int = 1 << 16) -> np.ndarray:
    """(N,) float32 signed distance to the union of ``primitives`` (min over them: exact outside
    the union, a bound inside), world frame, metres. Boxes are evaluated all at once."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    boxes = [pr for pr in primitives if pr[0] == "box"]
    others = [pr for pr in primitives if pr[0] != "box"]
    if boxes:
        c = np.stack([b[1] for b in boxes])  # (K, 3)
        half = np.stack([b[2] for b in boxes]) / 2.0
        yaw = np.array([b[3] for b in boxes])
        co, sn = np.cos(yaw), np.sin(yaw)
    out = np.empty(len(p), np.float32)
    for i in range(0, len(p), chunk):
        q = p[i:i + chunk]
        best = np.full(len(q), np.inf)
        if boxes:
            d = q[:, None, :] - c[None]  # (n, K, 3)
            e = np.stack([co * d[..., 0] + sn * d[..., 1], -sn * d[..., 0] + co * d[..., 1], d[..., 2]], -1)
            e = np.abs(e) - half
            sd = np.linalg.norm(np.maximum(e, 0.0), axis=-1) + np.minimum(e.max(-1), 0.0)
            best = sd.min(1)
        for pr in others:
            best = np.minimum(best, primitive_sdf(pr, q))
        out[i:i + chunk] = best
    return out


class _Builder:
    def __init__(self):
        self.parts = []  # (vertices, faces, label)
        self.primitives = []  # analytic twins of the parts, for an exact and fast SDF

    def add(self, vf, label, prim=None):
        self.parts.append((np.asarray(vf[0], float), np.asarray(vf[1], np.int64), label))
        if prim is not None:
            self.primitives.append(prim)

    def add_box(self, centre, size, label, yaw: float = 0.0):
        self.add(box(centre, size, yaw), label, ("box", np.asarray(centre, float), np.asarray(size, float), float(yaw)))

    def local_box(self, origin, yaw, offset_local, size, label):
        """A box placed in a furniture's local frame (x along its facing, y across, z up)."""
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        centre = np.asarray(origin, float) + R @ np.asarray(offset_local, float)
        self.add_box(centre, size, label, yaw)

    def mesh(self):
        vs, fs, ls, n = [], [], [], 0
        for v, f, lab in self.parts:
            vs.append(v)
            fs.append(f + n)
            ls += [lab] * len(f)
            n += len(v)
        return np.concatenate(vs), np.concatenate(fs), np.array(ls)


def _stand_behind(seat_centre, facing, distance) -> Support:
    """A standing spot ``distance`` in front of the seat (beyond the table), facing the seat."""
    spot = np.asarray(seat_centre, float) + facing * distance
    spot[2] = 0.0
    return Support("stand", spot, -facing, np.array([0.1, 0.3]))


def _rot(yaw):
    return np.array([np.cos(yaw), np.sin(yaw), 0.0])


def _room(b: _Builder, rng, size):
    W, D = size
    H = 2.6
    b.add_box([W / 2, D / 2, -0.05], [W, D, 0.1], "floor")
    t = 0.1
    b.add_box([W / 2, -t / 2, H / 2], [W, t, H], "wall")
    b.add_box([W / 2, D + t / 2, H / 2], [W, t, H], "wall")
    b.add_box([-t / 2, D / 2, H / 2], [t, D, H], "wall")
    b.add_box([W + t / 2, D / 2, H / 2], [t, D, H], "wall")
    return H


def _seat(b, origin, yaw, width, depth, height, back_height, label="seat", arms=False, legs=False):
    """A seat whose top centre is at origin + (0, 0, height), facing +x local; backrest at -x."""
    th = 0.08
    if legs:
        b.local_box(origin, yaw, [0, 0, height - th / 2], [depth, width, th], label)
        for sx in (-1, 1):
            for sy in (-1, 1):
                b.local_box(origin, yaw, [sx * (depth / 2 - 0.03), sy * (width / 2 - 0.03), (height - th) / 2],
                            [0.04, 0.04, height - th], label)
    else:
        b.local_box(origin, yaw, [0, 0, height / 2], [depth, width, height], label)
    if back_height > 0:
        bottom = height if legs else 0.0  # a chair's back starts at the seat, a bench's at the floor
        b.local_box(origin, yaw, [-depth / 2 - 0.05, 0, (bottom + back_height) / 2], [0.1, width, back_height - bottom], label)
    if arms:
        for sy in (-1, 1):
            b.local_box(origin, yaw, [0, sy * (width / 2 + 0.1), height + 0.1], [depth, 0.2, 0.2 + height], label)


def _table(b, origin, yaw, length, depth, height, label="table", panel=False):
    """A table top centred at origin (floor level) in the furniture frame, with legs."""
    th = 0.04
    b.local_box(origin, yaw, [0, 0, height - th / 2], [depth, length, th], label)
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.local_box(origin, yaw, [sx * (depth / 2 - 0.05), sy * (length / 2 - 0.05), (height - th) / 2],
                        [0.05, 0.05, height - th], label)
    if panel:  # a modesty panel on the far side hides the legs from a camera in front
        b.local_box(origin, yaw, [depth / 2 - 0.03, 0, (height - th) / 2 + 0.1], [0.02, length - 0.1, height - th - 0.2], label)


def make_scene(name: str, scene_type: str, rng: np.random.Generator) -> SceneSpec:
    """A room of ``scene_type`` with its furniture and supports, dimensions drawn from ``rng``."""
    if scene_type not in SCENE_TYPES:
        raise ValueError(f"unknown scene type {scene_type!r}; choose from {SCENE_TYPES}")
    b = _Builder()
    W, D = rng.uniform(4.0, 6.0), rng.uniform(4.0, 6.0)
    _room(b, rng, (W, D))
    yaw = rng.uniform(-np.pi, np.pi)
    centre = np.array([W / 2 + rng.uniform(-0.4, 0.4), D / 2 + rng.uniform(-0.4, 0.4), 0.0])
    f = _rot(yaw)
    meta = {"yaw": float(yaw)}
    supports = []
    if scene_type == "booth":
        width, depth, h = rng.uniform(1.4, 2.0), rng.uniform(0.45, 0.55), rng.uniform(0.42, 0.5)
        _seat(b, centre, yaw, width, depth, h, back_height=rng.uniform(1.0, 1.2))
        tdepth, th = rng.uniform(0.6, 0.8), rng.uniform(0.72, 0.78)
        _table(b, centre + f * (depth / 2 + tdepth / 2 + rng.uniform(0.0, 0.08)), yaw, width, tdepth, th)
        supports.append(Support("sit", centre + [0, 0, h], f, np.array([depth / 2, width / 2]), back=depth / 2))
        supports.append(_stand_behind(centre, f, depth / 2 + tdepth + 0.3))
        meta.update(seat_height=h, table_height=th)
    elif scene_type == "chair":
        width, depth, h = rng.uniform(0.42, 0.5), rng.uniform(0.42, 0.5), rng.uniform(0.43, 0.5)
        _seat(b, centre, yaw, width, depth, h, back_height=rng.uniform(0.85, 1.0), legs=True)
        tdepth, th = rng.uniform(0.6, 0.75), rng.uniform(0.72, 0.76)
        _table(b, centre + f * (depth / 2 + tdepth / 2 - rng.uniform(0.0, 0.12)), yaw, rng.uniform(1.1, 1.5), tdepth, th,
               panel=bool(rng.random() < 0.5))
        supports.append(Support("sit", centre + [0, 0, h], f, np.array([depth / 2, width / 2]), back=depth / 2))
        supports.append(_stand_behind(centre, f, depth / 2 + tdepth + 0.25))
        meta.update(seat_height=h, table_height=th)
    elif scene_type == "sofa":
        width, depth, h = rng.uniform(1.6, 2.2), rng.uniform(0.55, 0.65), rng.uniform(0.4, 0.46)
        _seat(b, centre, yaw, width, depth, h, back_height=rng.uniform(0.8, 0.95), arms=True)
        tdepth, th = rng.uniform(0.5, 0.7), rng.uniform(0.38, 0.45)
        gap = rng.uniform(0.3, 0.45)
        _table(b, centre + f * (depth / 2 + tdepth / 2 + gap), yaw, rng.uniform(0.9, 1.3), tdepth, th)
        supports.append(Support("sit", centre + [0, 0, h], f, np.array([depth / 2, width / 2]), back=depth / 2))
        supports.append(_stand_behind(centre, f, depth / 2 + gap + tdepth + 0.3))
        meta.update(seat_height=h, table_height=th)
    else:  # bed: lying along the bed (local x = the bed's length), or sitting on its edge
        length, width, h = rng.uniform(1.95, 2.1), rng.uniform(1.3, 1.6), rng.uniform(0.5, 0.6)
        b.local_box(centre, yaw, [0, 0, h / 2], [length, width, h], "bed")
        b.local_box(centre, yaw, [-length / 2 - 0.04, 0, 0.5], [0.08, width, 1.0], "bed")
        side = np.array([-f[1], f[0], 0.0])
        supports.append(Support("lie", centre + [0, 0, h], f, np.array([length / 2, width / 2])))
        supports.append(Support("sit", centre + side * (width / 2 - 0.25) + [0, 0, h], side, np.array([0.25, length / 2 - 0.3])))
        meta.update(seat_height=h)
    v, fcs, labels = b.mesh()
    room_min = np.array([0.0, 0.0, 0.0])
    room_max = np.array([W, D, 2.6])
    return SceneSpec(name, scene_type, v, fcs, labels, supports, room_min, room_max, meta, list(b.primitives))


def add_occluder(scene: SceneSpec, between_a, between_b, rng, kind: str | None = None) -> SceneSpec:
    """A copy of ``scene`` with an occluder on the floor between points a (camera) and b (body).

    kind: 'box', 'plant', 'screen' (a partial wall) or None for a random one. The occluder is
    placed at a random fraction of the way, offset sideways, so it hides a random part of the body.
    """
    kind = kind or str(rng.choice(["box", "plant", "screen"]))
    a, bpt = np.asarray(between_a, float), np.asarray(between_b, float)
    t = rng.uniform(0.4, 0.7)
    p = a + t * (bpt - a)
    d = bpt - a
    d[2] = 0
    d /= np.linalg.norm(d) + 1e-9
    side = np.array([-d[1], d[0], 0.0])
    p = p + side * rng.uniform(-0.35, 0.35)
    p[2] = 0.0
    yaw = float(np.arctan2(d[1], d[0]))
    b = _Builder()
    if kind == "box":
        size = [rng.uniform(0.3, 0.6), rng.uniform(0.4, 0.8), rng.uniform(0.5, 1.1)]
        b.add_box(p + [0, 0, size[2] / 2], size, "box", yaw)
    elif kind == "plant":
        hp, rp = rng.uniform(0.3, 0.5), rng.uniform(0.15, 0.22)
        b.add(cylinder(p, rp, hp), "box", ("cylinder", p.copy(), rp, hp))
        cs, rs = p + [0, 0, hp + rng.uniform(0.3, 0.5)], rng.uniform(0.3, 0.45)
        b.add(sphere(cs, rs), "plant", ("sphere", cs, rs))
    else:
        size = [0.05, rng.uniform(0.6, 1.4), rng.uniform(1.0, 1.8)]
        b.add_box(p + [0, 0, size[2] / 2], size, "occluder", yaw)
    v, f, lab = scene.vertices, scene.faces, list(scene.labels)
    for pv, pf, label in b.parts:
        f = np.concatenate([f, pf + len(v)])
        v = np.concatenate([v, pv])
        lab += [label] * len(pf)
    meta = dict(scene.meta, occluder=kind)
    return SceneSpec(scene.name, scene.scene_type, v, f, np.array(lab), scene.supports, scene.room_min, scene.room_max,
                     meta, scene.primitives + b.primitives)
