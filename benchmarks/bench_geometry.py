"""Timings of the geometric building blocks (prints medians; not a test).

    .venv/bin/python benchmarks/bench_geometry.py [--repeats N] [--sdf-dim D]

Scene: a synthetic ~50k-face "room" (a subdivided box shell, two dense spheres and a cylinder),
world frame, metres.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np
import torch
import trimesh

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from core.fit.shadow_volume import truncated_shadow_volume, tsv_raycaster  # noqa: E402
from core.geometry.grid import trilinear  # noqa: E402
from core.geometry.nearest import NearestIndex, distance_field, nearest_distance  # noqa: E402
from core.geometry.raycast import RayCaster  # noqa: E402
from core.geometry.sdf import compute_scene_sdf  # noqa: E402


def scene_mesh() -> trimesh.Trimesh:
    room = trimesh.creation.box(extents=(4.0, 4.0, 2.5))
    room.apply_translation([0.0, 0.0, 1.25])
    room = room.subdivide_to_size(0.15)
    a = trimesh.creation.icosphere(subdivisions=5, radius=0.4)
    a.apply_translation([1.0, 0.5, 0.4])
    b = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    b.apply_translation([-1.0, -0.8, 0.8])
    c = trimesh.creation.cylinder(radius=0.3, height=0.8, sections=512)
    c.apply_translation([-0.5, 1.0, 0.4])
    c = c.subdivide()
    return trimesh.util.concatenate([room, a, b, c])


def timeit(fn, repeats: int) -> float:
    fn()   # warm-up (tree builds, allocations)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sdf-dim", type=int, default=128)
    ap.add_argument("--sdf-repeats", type=int, default=1)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    mesh = scene_mesh()
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    print(f"scene: {len(v)} vertices, {len(f)} faces; torch threads {torch.get_num_threads()}, "
          f"cpus {os.cpu_count()}")

    d = args.sdf_dim
    t = timeit(lambda: compute_scene_sdf(v, f, dim=d), args.sdf_repeats)
    print(f"scene SDF {d}^3 ({d ** 3} nodes, fast winding number sign): {t:8.3f} s")

    # scan: a 0.5 m patch at 1.5 m from a camera at the wall, with the scene behind
    cam = np.array([0.0, -1.9, 1.2])
    scan = np.c_[rng.uniform(-0.3, 0.3, 5000), rng.uniform(-0.2, -0.1, 5000),
                 rng.uniform(0.3, 1.6, 5000)]
    t_build = timeit(lambda: tsv_raycaster(v, f, np.r_[scan, cam[None]]), args.repeats)
    rc = tsv_raycaster(v, f, np.r_[scan, cam[None]])
    t = timeit(lambda: truncated_shadow_volume(scan, cam, None, None, n_points=1024,
                                               raycaster=rc), args.repeats)
    t_all = timeit(lambda: truncated_shadow_volume(scan, cam, v, f, n_points=1024), args.repeats)
    print(f"TSV 1024 rays: {1e3 * t:8.2f} ms with a prebuilt raycaster "
          f"({1e3 * t_build:.1f} ms to build it), {1e3 * t_all:.1f} ms from scratch")
    print(f"  RayCaster backend: {RayCaster(v, f).backend}")

    pts = rng.uniform(-1, 1, (20000, 3))
    t = timeit(lambda: distance_field(pts, [-1, -1, -1], [1, 1, 1], 64), args.repeats)
    print(f"distance field 64^3 from 20k points: {1e3 * t:8.2f} ms")

    grid = distance_field(pts, [-1, -1, -1], [1, 1, 1], 64)
    gv = grid.torch_values()
    q = torch.tensor(rng.uniform(-1, 1, (8192, 3)), dtype=torch.float32, requires_grad=True)

    def tri():
        q.grad = None
        trilinear(gv, grid.grid_min, grid.grid_max, q).sum().backward()

    print(f"trilinear 8192 points fwd+bwd: {1e3 * timeit(tri, args.repeats * 4):8.3f} ms")

    x = torch.tensor(rng.uniform(-1, 1, (1024, 3)), dtype=torch.float32, requires_grad=True)
    y = torch.tensor(rng.uniform(-1, 1, (8192, 3)), dtype=torch.float32, requires_grad=True)

    def nd():
        x.grad = y.grad = None
        nearest_distance(x, y).sum().backward()

    print(f"nearest_distance 1024 x 8192 fwd+bwd (tree rebuilt): "
          f"{1e3 * timeit(nd, args.repeats * 4):8.3f} ms")
    index = NearestIndex(y.detach())

    def nq():
        x.grad = None
        index.query(x)[0].sum().backward()

    print(f"NearestIndex.query 1024 into 8192 fwd+bwd (fixed tree): "
          f"{1e3 * timeit(nq, args.repeats * 4):8.3f} ms")

    def cd():
        x.grad = y.grad = None
        torch.cdist(x, y).min(1).values.sum().backward()

    print(f"  (dense torch.cdist 1024 x 8192 fwd+bwd, for comparison: "
          f"{1e3 * timeit(cd, args.repeats):.3f} ms)")


if __name__ == "__main__":
    main()
