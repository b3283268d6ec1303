"""Exceptions the engine raises on bad input: always with the offending file or value named."""


class FZError(Exception):
    """Base class: an error a user can act on (its message says what and where)."""


class InputFileError(FZError):
    """A file is missing, unreadable or malformed. ``path`` names it."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ParameterError(FZError, ValueError):
    """A parameter has the wrong shape, type or value."""


class FitError(FZError):
    """A fit could not be completed (no keypoints, empty scan, divergence...)."""
