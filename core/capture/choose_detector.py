"""The person detector a name picks (``fz capture import --detector``)."""
from __future__ import annotations

from ..errors import ParameterError
from .detector import PersonDetector


def load_detector(name: str) -> PersonDetector:
    """The built-in detector by name: ``"mediapipe"``. ``ParameterError`` naming what to
    install when its package is missing."""
    if name == "mediapipe":
        from .mediapipe_pose import MediaPipePose

        return MediaPipePose()
    raise ParameterError(f"unknown detector '{name}' (known: mediapipe)")
