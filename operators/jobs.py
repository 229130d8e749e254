"""The operators' shared machinery: a stage's work in a worker thread, or synchronously.

An operator mixing in :class:`JobOperator` defines

* ``start(context) -> Call``: on the main thread, read the settings and Blender data
  the work needs (copies, never bpy objects) and name one core function;
* ``finish(context, result) -> set``: on the main thread, write the result into
  Blender and report with numbers.

From the UI (``invoke``), the call runs in a ``core.jobs.Job`` thread while a modal
timer polls it: the progress bar moves, the status bar shows the message, Esc
cancels, Blender stays responsive. In background mode (``blender -b``, the bpy
module) and through ``execute`` (scripts, ``bpy.ops`` without INVOKE) it runs
synchronously, printing progress lines in background mode. One job at a time.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import bpy

_running: set = set()   # id() of the operators whose job is running (at most one)


@dataclass
class Call:
    """One core function to run, with its arguments (``progress=`` is added)."""

    fn: Callable[..., Any]
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)


_current: list = []     # [(label, core.jobs.Job)] of the running job, for the panels


def busy() -> bool:
    return bool(_running)


def current():
    """(operator label, fraction, message) of the running job, or None."""
    if not _current:
        return None
    label, job = _current[0]
    return label, job.fraction, job.message


def poll_idle(cls) -> bool:
    """For poll(): False (with the reason) while a Depth Pose job runs."""
    if _running:
        cls.poll_message_set("A Depth Pose job is running (Esc cancels it)")
        return False
    return True


def report_failure(op, exc: BaseException) -> bool:
    """Report an error a user can fix (or a cancel) on ``op``; False for a bug."""
    from ..core.errors import Cancelled, DepthPoseError

    if isinstance(exc, DepthPoseError):
        if isinstance(exc, Cancelled):
            op.report({'WARNING'}, f"{op.bl_label}: {exc}")
        else:
            op.report({'ERROR'}, str(exc))
        return True
    if isinstance(exc, ImportError) and exc.name and \
            exc.name.split(".")[0] not in __name__.split("."):
        op.report({'ERROR'}, f"Python package '{exc.name}' is missing from this Blender; "
                             "install a Depth Pose build that bundles its wheels")
        return True
    return False


def _log_progress(label: str):
    last = [None]

    def report(fraction: float, message: str) -> None:
        if message != last[0]:
            print(f"depth_pose: {label}: [{100 * fraction:3.0f}%] {message}", flush=True)
            last[0] = message
    return report


class JobOperator:
    """Mix-in for a stage operator (see the module docstring)."""

    def start(self, context) -> Call:  # pragma: no cover - every operator defines it
        raise NotImplementedError

    def finish(self, context, result) -> set:  # pragma: no cover
        raise NotImplementedError

    # ---- synchronous ---------------------------------------------------------------
    def execute(self, context):
        try:
            call = self.start(context)
        except Exception as exc:
            if report_failure(self, exc):
                return {'CANCELLED'}
            raise
        wm = context.window_manager
        log = _log_progress(self.bl_label) if bpy.app.background else None

        def progress(fraction: float, message: str) -> bool:
            wm.progress_update(int(100 * min(max(fraction, 0.0), 1.0)))
            if log is not None:
                log(fraction, message)
            return False

        wm.progress_begin(0, 100)
        try:
            result = call.fn(*call.args, progress=progress, **call.kwargs)
        except Exception as exc:
            if report_failure(self, exc):
                return {'CANCELLED'}
            raise
        finally:
            wm.progress_end()
        return self._finish(context, result)

    def _finish(self, context, result) -> set:
        try:
            return self.finish(context, result)
        except Exception as exc:
            if report_failure(self, exc):
                return {'CANCELLED'}
            raise

    # ---- in the UI: worker thread + modal timer -----------------------------------------
    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        from ..core.jobs import Job

        try:
            call = self.start(context)
        except Exception as exc:
            if report_failure(self, exc):
                return {'CANCELLED'}
            raise
        self._job = Job(call.fn, *call.args, **call.kwargs).start()
        _running.add(id(self))
        _current[:] = [(self.bl_label, self._job)]
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        self._status(context, "starting (Esc to cancel)")
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS' and not job.cancelled:
            job.cancel()
            self._status(context, "cancelling...")
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        done = job.poll()
        context.window_manager.progress_update(int(100 * job.fraction))
        if not done:
            self._status(context, f"{100 * job.fraction:.0f}% {job.message} (Esc to cancel)")
            return {'RUNNING_MODAL'}
        self._cleanup(context)
        if job.error is not None:
            if report_failure(self, job.error):
                return {'CANCELLED'}
            raise job.error
        return self._finish(context, job.result)

    def cancel(self, context):
        """Blender ends the modal (a file is loaded, the window closes): stop the work."""
        job = getattr(self, "_job", None)
        if job is not None:
            job.cancel()
            job.wait(5.0)
        self._cleanup(context)

    def _status(self, context, text: str | None) -> None:
        workspace = getattr(context, "workspace", None)
        if workspace is not None:
            workspace.status_text_set(None if text is None else f"{self.bl_label}: {text}")

    def _cleanup(self, context) -> None:
        _running.discard(id(self))
        _current.clear()
        wm = context.window_manager
        timer = getattr(self, "_timer", None)
        if timer is not None:
            wm.event_timer_remove(timer)
            self._timer = None
        wm.progress_end()
        self._status(context, None)
