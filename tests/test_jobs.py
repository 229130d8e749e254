"""core/jobs.py: the worker thread the operators poll (no bpy): result, progress,
cancel reaching the core's Cancelled, exceptions handed to the main thread."""
from __future__ import annotations

import threading
import time

import pytest

from depth_pose.core.errors import Cancelled, DepthPoseError
from depth_pose.core.jobs import Job, run_sync


def _count(n, step=0.0, progress=None):
    for i in range(n):
        if progress(i / n, f"step {i + 1} of {n}"):
            raise Cancelled(f"cancelled after {i} of {n} steps")
        time.sleep(step)
    progress(1.0, "done")
    return n * 10, threading.current_thread().name


def test_result_and_progress_arrive_on_the_polling_thread():
    job = Job(_count, 5, step=0.01).start()
    seen = set()
    while not job.poll():
        seen.add(job.message)
        time.sleep(0.005)
    assert job.error is None and job.fraction == 1.0
    value, thread = job.result
    assert value == 50 and thread == "depth_pose-job" != threading.current_thread().name
    assert job.message == "done" and len(seen) >= 2


def test_cancel_stops_the_work_at_its_next_step():
    job = Job(_count, 1000, step=0.005).start()
    while job.fraction < 0.002:
        job.poll()
        time.sleep(0.002)
    job.cancel()
    t0 = time.perf_counter()
    assert job.wait(5.0)
    assert time.perf_counter() - t0 < 1.0
    assert isinstance(job.error, Cancelled) and job.result is None and job.cancelled
    assert "cancelled after" in str(job.error) and job.fraction < 0.5


def test_exceptions_are_kept_with_their_traceback():
    def boom(progress):
        raise DepthPoseError("capture/intrinsics.json: bad fx")

    def bug(progress):
        return 1 / 0

    for fn, kind in ((boom, DepthPoseError), (bug, ZeroDivisionError)):
        job = Job(fn).start()
        assert job.wait(5.0)
        assert isinstance(job.error, kind) and job.error.__traceback__ is not None


def test_start_twice_and_run_sync():
    job = Job(_count, 1).start()
    with pytest.raises(RuntimeError):
        job.start()
    job.wait(5.0)
    assert run_sync(_count, 3)[0] == 30
    calls = []
    run_sync(_count, 2, progress=lambda f, m: calls.append(m) or False)
    assert calls == ["step 1 of 2", "step 2 of 2", "done"]


def test_progress_parts_and_step():
    """core/progress.py: a part of the work reports on its share of the whole (clipped),
    and ``step`` turns a True from the callback into Cancelled."""
    from depth_pose.core.progress import no_progress, step, sub_progress

    seen = []
    part = sub_progress(lambda f, m: seen.append((round(f, 6), m)) or False, 0.4, 0.5)
    assert part(0.0, "a") is False and part(0.5, "b") is False and part(2.0, "c") is False
    assert seen == [(0.4, "a"), (0.45, "b"), (0.5, "c")]
    assert sub_progress(None, 0.0, 1.0)(0.3, "nobody listens") is False
    assert no_progress(0.5, "x") is False
    step(None, 0.5, "no callback", "never raised")
    step(lambda f, m: False, 0.5, "go on", "never raised")
    with pytest.raises(Cancelled, match="stopped here"):
        step(sub_progress(lambda f, m: f > 0.44, 0.4, 0.5), 0.5, "half", "stopped here")
