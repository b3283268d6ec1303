"""Rebuild the shipped body-model assets in ``assets/``.

    python -m core.body.build_assets [--topology notoes_collapse10pc]

Writes, for Anny on the chosen topology:
* ``anny_<topology>_keypoints.npz``: Anny's COCO keypoint regressor (defined on the full
  MakeHuman mesh) transferred to the topology: every full-mesh vertex's weight goes to the
  three vertices of the closest triangle of the decimated mesh, by barycentric coordinates;
* ``anny_<topology>_volume_pairs.npy``: the interpolation pairs of ``volume_points``.
Deterministic (seed 0).
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from .. import paths
from .anny_model import DEFAULT_TOPOLOGY, keypoint_asset_name, volume_pairs_asset_name
from .volume_points import compute_interpolation_pairs


def transfer_regressor(W_full: np.ndarray, v_full: np.ndarray, v_low: np.ndarray, f_low: np.ndarray) -> np.ndarray:
    """(K, V_full) regressor -> (K, V_low) by barycentric transfer onto the closest low-res triangle."""
    import igl
    import trimesh

    used = np.flatnonzero(np.abs(W_full).sum(0) > 0)
    _, tri, closest = igl.point_mesh_squared_distance(v_full[used], v_low, f_low.astype(np.int64))
    tri = np.asarray(tri, np.int64).ravel()
    bary = trimesh.triangles.points_to_barycentric(v_low[f_low[tri]], closest)
    W_low = np.zeros((W_full.shape[0], len(v_low)))
    for c in range(3):
        np.add.at(W_low.T, f_low[tri, c], (W_full[:, used] * bary[:, c]).T)
    return W_low / W_low.sum(1, keepdims=True)


def build_anny_assets(topology: str = DEFAULT_TOPOLOGY) -> None:
    import anny

    from .anny_model import AnnyBody, build_anny

    full = build_anny("default", progress=print)
    low = build_anny(topology, progress=print) if topology != "default" else full
    with torch.no_grad():
        eye = lambda m: torch.eye(4)[None, None].repeat(1, len(m.bone_labels), 1, 1)  # noqa: E731
        v_full = full(pose_parameters=eye(full))["vertices"][0].double().numpy()
        v_low = low(pose_parameters=eye(low))["vertices"][0].double().numpy()
    reg = anny.KeypointsRegressor.coco(full)
    W_full = reg.regression_weights.double().numpy()
    W = W_full if topology == "default" else transfer_regressor(W_full, v_full, v_low, low.faces.numpy())
    rows, cols = np.nonzero(W)
    out = paths.asset_path(keypoint_asset_name(topology))
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, labels=np.array(reg.labels), rows=rows.astype(np.int32), cols=cols.astype(np.int32),
                        weights=W[rows, cols].astype(np.float32))
    print(f"wrote {out} ({len(rows)} weights)")
    # volume pairs need the keypoint asset (AnnyBody loads it) only for construction
    body = AnnyBody(topology, _raw_model=low)
    verts, faces = body.rest_mesh()
    pairs = compute_interpolation_pairs(verts.numpy(), faces.numpy(), n_pairs=1024, seed=0)
    out = paths.asset_path(volume_pairs_asset_name(topology))
    np.save(out, pairs)
    print(f"wrote {out} ({len(pairs)} pairs)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--topology", default=DEFAULT_TOPOLOGY)
    args = ap.parse_args(argv)
    build_anny_assets(args.topology)


if __name__ == "__main__":
    main()
