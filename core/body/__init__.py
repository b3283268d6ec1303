"""Body models behind one interface (``base.BodyModel``): Anny (default) and SMPL-X (user files).

    load_body_model = core.body.load_body_model   # (core is "bl_ext.<repo>.fz_blender_addon.core" in Blender)
    model = load_body_model("anny")                    # no download, no licence
    model = load_body_model("smplx", model_path=...)   # the user's SMPLX_*.npz
"""
from __future__ import annotations

from ..errors import ParameterError
from .base import BODY25_NAMES, CONTACT_PARTS, PART_NAMES, BodyModel, BodyOutput

BODY_MODELS = ("anny", "smplx")
_cache: dict = {}


def load_body_model(name: str = "anny", progress=None, **kwargs) -> BodyModel:
    """Build (or reuse, per process) a body model by name. ``kwargs`` go to its constructor."""
    key = (name, tuple(sorted((k, str(v)) for k, v in kwargs.items())))
    if key in _cache:
        return _cache[key]
    model: BodyModel
    if name == "anny":
        from .anny_model import AnnyBody

        model = AnnyBody(progress=progress, **kwargs)
    elif name == "smplx":
        from .smplx_model import SMPLXBody

        model = SMPLXBody(progress=progress, **kwargs)
    else:
        raise ParameterError(f"unknown body model '{name}'; choose one of {', '.join(BODY_MODELS)}")
    model.eval()
    _cache[key] = model
    return model


__all__ = ["BODY25_NAMES", "BODY_MODELS", "CONTACT_PARTS", "PART_NAMES", "BodyModel", "BodyOutput", "load_body_model"]
