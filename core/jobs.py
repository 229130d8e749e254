"""Long work in a worker thread, polled from Blender's main thread (BLENDER_NOTES.md 4).

A :class:`Job` runs ``fn(*args, progress=callback)`` in a daemon thread. The core's
progress convention is ``progress(fraction, message) -> bool`` (True = cancel); the
job's callback records the latest fraction and message, and returns True once
:meth:`Job.cancel` was called, so the core stops at its next step (raising
``core.errors.Cancelled``). The worker never touches bpy; the main thread calls :meth:`Job.poll`
from a modal timer and, when it returns True, reads ``result`` or ``error`` and
writes Blender data itself.

No bpy here: the same class runs under plain Python (tests, the CLI).
"""
from __future__ import annotations

import queue
import threading
from typing import Any, Callable

from .progress import Progress, no_progress


class Job:
    """One function call in a worker thread, with progress, cancel and its outcome.

    fn: called as ``fn(*args, progress=cb, **kwargs)``; its return value becomes
    ``result``; an exception it raises becomes ``error`` (with the traceback kept on
    it, ``error.__traceback__``), never an unhandled thread exception.
    """

    def __init__(self, fn: Callable[..., Any], *args, **kwargs):
        self._fn = fn
        self._args = args
        self._kwargs = kwargs
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None
        self.fraction = 0.0
        self.message = ""
        self.result: Any = None
        self.error: BaseException | None = None
        self.done = False

    # ---- worker side -------------------------------------------------------------
    def _progress(self, fraction: float, message: str) -> bool:
        self._events.put(("progress", float(fraction), str(message)))
        return self._cancel.is_set()

    def _run(self) -> None:
        try:
            outcome = ("result", self._fn(*self._args, progress=self._progress, **self._kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            outcome = ("error", exc)
        self._events.put(outcome)

    # ---- main-thread side ----------------------------------------------------------
    def start(self) -> "Job":
        if self._thread is not None:
            raise RuntimeError("job already started")
        self._thread = threading.Thread(target=self._run, name="depth_pose-job", daemon=True)
        self._thread.start()
        return self

    def cancel(self) -> None:
        """Ask the work to stop at its next progress call (it raises core.errors.Cancelled)."""
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def poll(self) -> bool:
        """Take what the worker reported since the last call; True once it has finished
        (then ``result`` or ``error`` is set)."""
        while True:
            try:
                event = self._events.get_nowait()
            except queue.Empty:
                return self.done
            kind = event[0]
            if kind == "progress":
                self.fraction, self.message = event[1], event[2]
            else:
                if kind == "result":
                    self.result = event[1]
                else:
                    self.error = event[1]
                self.done = True
                self.fraction = 1.0 if kind == "result" else self.fraction
                if self._thread is not None:
                    self._thread.join()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until finished (tests, scripts); returns ``poll()``."""
        if self._thread is not None:
            self._thread.join(timeout)
        return self.poll()


def run_sync(fn: Callable[..., Any], *args, progress: Progress | None = None,
             **kwargs) -> Any:
    """Call ``fn`` the same way a Job would, in this thread (background mode)."""
    return fn(*args, progress=progress or no_progress, **kwargs)
