"""``fz models`` (show the body models) and ``fz warm`` (build their caches)."""
from __future__ import annotations

import json
from pathlib import Path


def register_models(p):
    p.add_argument("--out", default="out/models", help="folder for the rest meshes and the picture")
    p.add_argument("--smplx", metavar="PATH", help="an SMPL-X model file or folder (SMPLX_NEUTRAL.npz...) to show too")


def register_warm(p):
    pass


def run_warm(args):
    from . import load_body_model

    model = load_body_model("anny", progress=lambda m: print(f"fz warm: {m}", flush=True))
    print(f"fz warm: Anny ready ({model.num_vertices} vertices)")
    return 0


def describe(model) -> dict:
    """Summary of a body model at rest: counts, BODY_25 sanity, part sizes."""
    import torch

    from .base import BODY25_NAMES
    from .volume_points import internal_points

    with torch.no_grad():
        out = model()
        vp = internal_points(out.vertices, model.volume_pairs) if len(model.volume_pairs) else out.vertices[:, :0]
    k = out.body25[0]
    y = lambda n: float(k[BODY25_NAMES.index(n), 1])  # noqa: E731  canonical y = up
    return {
        "name": model.name,
        "vertices": int(out.vertices.shape[1]),
        "faces": int(model.faces.shape[0]),
        "body_joints": model.num_body_joints,
        "betas": model.num_betas,
        "volume_points": int(vp.shape[1]),
        "parts": {p: int(len(v)) for p, v in model.parts.items()},
        "height_m": float(out.vertices[0, :, 1].max() - out.vertices[0, :, 1].min()),
        "head_above_neck_above_midhip": y("nose") > y("neck") > y("mid_hip"),
    }


def run_models(args):
    import torch

    from . import load_body_model
    from .base import BODY25_NAMES

    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    models = [load_body_model("anny", progress=print)]
    if args.smplx:
        models.append(load_body_model("smplx", model_path=args.smplx))
    import trimesh

    pictures = []
    for model in models:
        info = describe(model)
        print(json.dumps(info, indent=2))
        v, f = model.rest_mesh()
        trimesh.Trimesh(v.numpy(), f.numpy(), process=False).export(out_dir / f"{model.name}_rest.ply")
        with torch.no_grad():
            pictures.append((model.name, v.numpy(), model().body25[0].numpy()))
    _picture(pictures, out_dir / "body_models.png", BODY25_NAMES)
    print(f"fz models: wrote {out_dir}/*_rest.ply and {out_dir / 'body_models.png'}")
    return 0


def _picture(items, path, names):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2 * len(items), figsize=(5 * len(items), 5), squeeze=False)
    for i, (name, v, k) in enumerate(items):
        for j, (ax_h, title) in enumerate([(0, "front"), (2, "side")]):
            ax = axes[0, 2 * i + j]
            ax.scatter(v[:, ax_h], v[:, 1], s=0.3, c="0.6")
            ax.scatter(k[:, ax_h], k[:, 1], s=12, c="tab:red")
            if j == 0:
                for n in ("nose", "neck", "mid_hip", "left_wrist", "right_wrist"):
                    kk = k[names.index(n)]
                    ax.annotate(n, (kk[0], kk[1]), fontsize=6)
            ax.set_aspect("equal")
            ax.set_title(f"{name} rest pose, {title}")
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
