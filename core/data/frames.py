"""Choosing frames of a recording and iterating over them in a batch."""
from __future__ import annotations

import re
from typing import Callable, Iterator

from ..errors import FZError, InputFileError, ParameterError

_INT = re.compile(r"[+-]?\d+")


def _slice_part(text: str, spec: str) -> int | None:
    text = text.strip()
    if text == "":
        return None
    if not _INT.fullmatch(text):
        raise ParameterError(f"frame selection '{spec}': '{text}' is not an integer (expected start:stop:step)")
    return int(text)


def _select_slice(names: list[str], spec: str) -> list[str]:
    parts = spec.split(":")
    if len(parts) > 3:
        raise ParameterError(f"frame selection '{spec}': expected start:stop:step (at most two ':')")
    start, stop, *rest = [_slice_part(p, spec) for p in parts]
    step = rest[0] if rest else None
    if step == 0:
        raise ParameterError(f"frame selection '{spec}': step must not be 0")
    return names[slice(start, stop, step)]


def _select_index(names: list[str], spec: str) -> list[str]:
    i = int(spec)
    if not -len(names) <= i < len(names):
        raise ParameterError(f"frame selection '{spec}': index out of range, the recording has {len(names)} frame(s)")
    return [names[i]]


def _select_names(names: list[str], spec: str) -> list[str]:
    wanted = list(dict.fromkeys(p.strip() for p in spec.split(",") if p.strip()))
    known = set(names)
    unknown = [w for w in wanted if w not in known]
    if unknown:
        shown = ", ".join(unknown[:5]) + (" ..." if len(unknown) > 5 else "")
        raise ParameterError(f"frame selection: unknown frame name(s) {shown}")
    return wanted


def select_frames(names: list[str], spec) -> list[str]:
    """Pick frames from the sorted list ``names``.

    spec: None (all frames); an integer ``N`` or ``"N"`` (the frame at index N of the sorted
    list, so ``0`` is the first frame); ``"start:stop:step"`` (Python slice semantics, every
    part optional, e.g. ``"0:100:30"``, ``"::2"``); or frame names separated by commas
    (kept in the given order, duplicates dropped).
    Raises ``ParameterError`` on a malformed spec, an unknown name or an empty selection.
    """
    names = list(names)
    if spec is None:
        selected = names
    elif isinstance(spec, int) and not isinstance(spec, bool):
        selected = _select_index(names, str(spec))
    else:
        text = str(spec).strip()
        if not text:
            raise ParameterError("frame selection is empty (expected 0, start:stop:step or frame names)")
        if _INT.fullmatch(text):
            selected = _select_index(names, text)
        elif ":" in text and "," not in text:
            selected = _select_slice(names, text)
        else:
            selected = _select_names(names, text)
    if not selected:
        raise ParameterError(f"frame selection '{spec}' selects no frame (the recording has {len(names)})")
    return selected


def iter_frames(dataset, recording: str, spec, on_error: Callable[[str, Exception], None] | None = None,
                with_color: bool = True) -> Iterator[tuple[str, object]]:
    """Yield ``(frame_name, Frame)`` for the frames ``spec`` selects (see ``select_frames``).

    A frame that cannot be loaded (``FZError`` or ``OSError``) is passed to
    ``on_error(frame_name, exception)`` and skipped, so a batch goes on and reports it;
    without ``on_error`` the exception propagates. A bad ``spec`` or recording raises
    before anything is yielded.
    """
    for name in dataset.select(recording, spec):
        try:
            frame = dataset.load_frame(recording, name, with_color=with_color)
        except (FZError, OSError) as exc:
            if on_error is None:
                raise
            if isinstance(exc, OSError) and not isinstance(exc, FZError):
                exc = InputFileError(getattr(exc, "filename", None) or name, str(exc))
            on_error(name, exc)
            continue
        yield name, frame
