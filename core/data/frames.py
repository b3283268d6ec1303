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


_CANONICAL_INT = re.compile(r"-?(0|[1-9]\d*)")  # "0", "12", "-1"; not "00001" or "+1"
_DIGITS = re.compile(r"\d+")


def _select_part(names: list[str], known: set, part: str, spec: str) -> list[str]:
    """One item of a selection: a frame name; ``#N`` / ``#start:stop:step`` (indices into the
    sorted list); a plain integer or ``start:stop:step`` (indices, when no frame has that name)."""
    if part in known:
        return [part]
    if part.startswith("#"):
        body = part[1:].strip()
        if ":" in body:
            return _select_slice(names, body)
        if not _INT.fullmatch(body):
            raise ParameterError(f"frame selection '{spec}': '{part}' is not an index (#N or #start:stop:step)")
        return _select_index(names, body)
    if _CANONICAL_INT.fullmatch(part) and not any(_DIGITS.fullmatch(n) for n in names):
        return _select_index(names, part)
    if _INT.fullmatch(part):
        raise ParameterError(f"frame selection '{spec}': no frame is named '{part}' "
                             f"(for the frame at index {int(part)} of the sorted list write '#{int(part)}')")
    if ":" in part and all(p.strip() == "" or _INT.fullmatch(p.strip()) for p in part.split(":")):
        return _select_slice(names, part)
    raise ParameterError(f"frame selection: unknown frame name {part}")


def select_frames(names: list[str], spec) -> list[str]:
    """Pick frames from the sorted list ``names``.

    spec: None (all frames); a Python ``int`` (the frame at that index of the sorted list); or a
    string, read in this order:

    * a frame name, when a frame has exactly that name (``"00001"`` is the frame named 00001,
      never the frame at index 1);
    * ``"#N"``: the frame at index N of the sorted list (``#0`` is the first, ``#-1`` the last);
      ``"#start:stop:step"``: a Python slice of it (every part optional, ``#::2``);
    * ``"start:stop:step"`` when no frame is named so: the same as ``#start:stop:step``;
    * ``"N"``, a plain integer without leading zeros (``0``, ``12``, ``-1``), is the same as
      ``#N`` only in a recording where no frame is named with digits alone; there, and for a
      number with leading zeros (``00001``), a number that names no frame is refused (use ``#N``)
      rather than silently read as an index;
    * items separated by commas, each of the above (kept in the given order, duplicates dropped),
      e.g. ``"s001_frame_00001__00.00.00.029,#5"``.

    Raises ``ParameterError`` on a malformed spec, an unknown name or an empty selection.
    """
    names = list(names)
    known = set(names)
    if spec is None:
        selected = names
    elif isinstance(spec, int) and not isinstance(spec, bool):
        selected = _select_index(names, str(spec))
    else:
        text = str(spec).strip()
        if not text:
            raise ParameterError("frame selection is empty (expected a frame name, #N, #start:stop:step or names)")
        if text in known:
            selected = [text]
        else:
            parts = [p.strip() for p in text.split(",") if p.strip()]
            picked: list[str] = []
            for part in parts:
                picked += _select_part(names, known, part, text)
            selected = list(dict.fromkeys(picked))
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
