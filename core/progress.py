"""The one progress convention of every long core call (reconstruct, rig, fit, import,
inspect, report): ``progress(fraction, message) -> bool``.

``fraction`` runs over [0, 1] for the whole call, ``message`` says what is being done;
returning True asks the call to stop: it raises :class:`core.errors.Cancelled` at its
next step (``inspect`` and ``report`` stop drawing and return what they drew). The
Blender operators (a worker thread, core/jobs.py), the CLI (printed lines) and tests
pass such a callback; None means no reporting. No bpy.
"""
from __future__ import annotations

from typing import Callable

from .errors import Cancelled

#: The progress callback: (fraction in [0, 1], message) -> True to cancel.
Progress = Callable[[float, str], bool]


def no_progress(fraction: float, message: str) -> bool:
    """A callback that reports nowhere and never cancels."""
    return False


def sub_progress(progress: Progress | None, start: float, end: float) -> Progress:
    """A callback for a part of the work, mapped onto [start, end] of the whole
    (``fraction`` clipped to [0, 1] first); None reports nowhere."""
    def report(fraction: float, message: str) -> bool:
        if progress is None:
            return False
        return bool(progress(start + (end - start) * min(max(float(fraction), 0.0), 1.0),
                             message))
    return report


def step(progress: Progress | None, fraction: float, message: str, stopped: str) -> None:
    """Report ``fraction``/``message``; raise Cancelled(``stopped``) when asked to stop."""
    if progress is not None and progress(fraction, message):
        raise Cancelled(stopped)
