"""Fit every capture folder under a root: ``batch ROOT --out OUT [--jobs N]``.

A capture folder is a folder holding ``intrinsics.json`` or ``poses/`` (as
``core.capture.open_capture`` reads it); the search does not go into a capture folder
nor into ``OUT``. Capture ``ROOT/a/b`` is fitted into ``OUT/a/b/`` by
``core.pipeline.run_pipeline(..., resume=True)``, so running the batch again skips the
finished captures and continues the half-done ones.

The rig of each capture (first rule that applies):

1. ``CAPTURE/rig/`` holding ``rig.json`` (a rig folder, or an earlier fit's results
   folder copied there): the capture's own rig;
2. ``--rig DIR``: one rig for every capture without its own;
3. none: the body is reconstructed and rigged from the capture's ``turntable/``.

A capture that fails (a DepthPoseError: no turntable and no rig, a bad intrinsics.json,
...) gets a row saying why and the others go on. ``OUT/batch.csv`` holds the summary
table; it is rewritten (atomically) whenever a capture finishes.

Processes: ``jobs`` > 1 runs captures in a ``ProcessPoolExecutor`` with the *spawn*
context (no forked bpy/open3d state); ``jobs`` = 1 runs them in this process, which is
what happens inside Blender (``sys.executable`` is Blender there, not a Python).
Ctrl-C (SIGINT) asks every running capture to stop at its next frame; what was fitted
is kept (results.json and fit_state.json are whole after every frame) and the next run
resumes it.
"""
from __future__ import annotations

import csv
import io
import os
import signal
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from .errors import DepthPoseError

BATCH_CSV = "batch.csv"
CAPTURE_RIG_DIR = "rig"             # CAPTURE/rig/rig.json: the capture's own rig (rule 1)
CSV_COLUMNS = ("capture", "status", "frames", "fitted", "failed", "rmse_mm", "seconds", "why")

#: status of a row
DONE, SKIPPED, FAILED, STOPPED = "fitted", "skipped (done before)", "failed", "stopped"


@dataclass(frozen=True)
class CaptureJob:
    """One capture to fit: its folder, its results folder, the rig to use (or None)."""

    name: str                 # ROOT-relative, forward slashes ("." for ROOT itself)
    capture: Path
    out: Path
    rig: Path | None


@dataclass(frozen=True)
class BatchRow:
    """One row of the summary: counts of pose frames, mean RMSE (mm, None when no frame
    was fitted), seconds spent in this run, and why it (or some frames) failed."""

    capture: str
    status: str
    frames: int = 0
    fitted: int = 0
    failed: int = 0
    rmse_mm: float | None = None
    seconds: float = 0.0
    why: str = ""

    @property
    def ok(self) -> bool:
        return self.status in (DONE, SKIPPED) and self.failed == 0


def is_capture_folder(folder: Path) -> bool:
    return (folder / "intrinsics.json").is_file() or (folder / "poses").is_dir()


def find_captures(root: Path, out: Path | None = None) -> list[Path]:
    """Every capture folder under root (root itself included), sorted by path. Neither
    a capture's own sub-folders nor ``out`` (when it lies under root) are searched."""
    root = Path(root)
    if not root.is_dir():
        raise DepthPoseError(f"{root}: folder not found; pass the folder that holds the "
                             "capture folders")
    skip = Path(out).resolve() if out is not None else None
    found = []
    for dirpath, dirnames, _ in os.walk(root, followlinks=False):
        here = Path(dirpath)
        if skip is not None and here.resolve() == skip:
            dirnames[:] = []
            continue
        if is_capture_folder(here):
            found.append(here)
            dirnames[:] = []            # turntable/, poses/, rig/ are the capture's own
            continue
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
    return sorted(found, key=lambda p: p.relative_to(root).as_posix())


def plan(root: Path, out: Path, rig: Path | None = None) -> list[CaptureJob]:
    """The captures under root, each with its results folder and rig (module doc)."""
    root, out = Path(root), Path(out)
    jobs = []
    for capture in find_captures(root, out):
        rel = capture.relative_to(root)
        own = capture / CAPTURE_RIG_DIR
        use = own if (own / "rig.json").is_file() else rig
        jobs.append(CaptureJob(name=rel.as_posix(), capture=capture, out=out / rel, rig=use))
    return jobs


def _count_frames(capture: Path) -> int:
    from .capture import _DEPTH_RE

    poses = capture / "poses"
    return sum(1 for p in poses.iterdir() if _DEPTH_RE.match(p.name)) if poses.is_dir() else 0


def _row_from_results(job: CaptureJob, status: str, seconds: float, why: str = "") -> BatchRow:
    """A row from what OUT/results.json holds (the finished or stopped run)."""
    import math

    from .results import read_results

    frames = _count_frames(job.capture)
    try:
        entries = read_results(job.out).frames
    except DepthPoseError:
        entries = ()
    fitted = [f for f in entries if f.error is None and f.rmse_m is not None]
    errors = [f for f in entries if f.error is not None]
    rmse = [f.rmse_m for f in fitted if math.isfinite(f.rmse_m)]
    if errors and not why:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        why = f"frame {errors[0].frame}: {errors[0].error}{more}"
    return BatchRow(capture=job.name, status=status, frames=frames, fitted=len(fitted),
                    failed=frames - len(fitted), seconds=round(seconds, 2), why=why,
                    rmse_mm=round(1000 * sum(rmse) / len(rmse), 2) if rmse else None)


def is_finished(job: CaptureJob) -> bool:
    """OUT has a run with an entry for every pose frame of the capture (and its state
    file): nothing is left to fit."""
    from .results import FIT_STATE_JSON, RESULTS_JSON, read_results

    if not ((job.out / RESULTS_JSON).is_file() and (job.out / FIT_STATE_JSON).is_file()):
        return False
    try:
        done = {f.frame for f in read_results(job.out).frames}
    except DepthPoseError:
        return False
    return done >= set(range(_count_frames(job.capture))) and _count_frames(job.capture) > 0


# ---- one capture (in a worker process or in this one) -------------------------------------

_stop_requested = False


def _request_stop(signum, frame) -> None:
    global _stop_requested
    _stop_requested = True


def _worker_init() -> None:
    """Worker processes: SIGINT (the terminal's Ctrl-C reaches the whole process group)
    only asks the capture to stop at its next frame."""
    signal.signal(signal.SIGINT, _request_stop)


def run_job(job: CaptureJob, settings, overwrite: bool = False) -> BatchRow:
    """Fit one capture; never raises for a problem of the capture (its row says why)."""
    from .errors import Cancelled
    from .pipeline import run_pipeline
    from .results import RESULTS_JSON, read_results

    t0 = time.perf_counter()
    if not overwrite and is_finished(job):
        return _row_from_results(job, SKIPPED, 0.0)

    def progress(fraction: float, message: str) -> bool:
        return _stop_requested

    try:
        try:
            run_pipeline(job.capture, job.out, settings, overwrite=overwrite, progress=progress,
                         rig_dir=job.rig, resume=not overwrite)
        except DepthPoseError as exc:
            # a run that stopped before its first frame cannot be resumed: start it afresh
            if overwrite or isinstance(exc, Cancelled) or "cannot resume" not in str(exc) \
                    or not (job.out / RESULTS_JSON).is_file() or read_results(job.out).frames:
                raise
            run_pipeline(job.capture, job.out, settings, overwrite=True, progress=progress,
                         rig_dir=job.rig, resume=False)
    except Cancelled as exc:
        return _row_from_results(job, STOPPED, time.perf_counter() - t0,
                                 why=f"{exc}; run the batch again to continue")
    except DepthPoseError as exc:
        return BatchRow(capture=job.name, status=FAILED, frames=_count_frames(job.capture),
                        failed=_count_frames(job.capture),
                        seconds=round(time.perf_counter() - t0, 2), why=str(exc))
    except Exception as exc:  # a bug must not stop the other captures; its row tells
        return BatchRow(capture=job.name, status=FAILED, frames=_count_frames(job.capture),
                        failed=_count_frames(job.capture),
                        seconds=round(time.perf_counter() - t0, 2),
                        why=f"internal error {type(exc).__name__}: {exc} (please report it)")
    return _row_from_results(job, DONE, time.perf_counter() - t0)


# ---- the whole batch ----------------------------------------------------------------------

@dataclass(frozen=True)
class BatchReport:
    rows: tuple[BatchRow, ...]
    stopped: bool
    seconds: float
    csv: Path
    jobs: int
    notes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.stopped and all(r.ok for r in self.rows)


def in_blender() -> bool:
    """True inside the Blender program (not the bpy module, whose binary_path is ""):
    there ``sys.executable`` is Blender (before 2.91) or its bundled Python, neither of
    which can import the extension (``bl_ext.*`` exists only in Blender's process)."""
    bpy = sys.modules.get("bpy")         # core never imports bpy: only look at it
    try:
        return bpy is not None and bool(getattr(bpy.app, "binary_path", ""))
    except Exception:
        return False


def run_batch(root: Path, out: Path, settings, jobs: int = 1, rig: Path | None = None,
              overwrite: bool = False,
              on_row: Callable[[BatchRow, int, int], None] | None = None) -> BatchReport:
    """Fit every capture under root into out (module doc). ``on_row(row, k, n)`` is
    called as each capture finishes. Ctrl-C stops cleanly: the report says ``stopped``."""
    global _stop_requested
    t0 = time.perf_counter()
    out = Path(out)
    if rig is not None and not (Path(rig) / "rig.json").is_file():
        raise DepthPoseError(f"{rig}: not a rig folder (no rig.json); pass a folder from "
                             "'rig MESH --out DIR' or an earlier fit's results folder")
    todo = plan(root, out, rig)
    if not todo:
        raise DepthPoseError(f"{root}: no capture folder found (a folder with intrinsics.json "
                             "or poses/)")
    notes = []
    if jobs > 1 and in_blender():
        notes.append(f"inside Blender the captures run one after another in this process "
                     f"(--jobs {jobs} needs a Python to start workers with: run "
                     "'python -m depth_pose batch' for that)")
        jobs = 1
    if jobs > 1 and not _importable_by_workers():
        notes.append("worker processes would not import this copy of depth_pose (it was "
                     "loaded from a path outside sys.path): the captures run one after another")
        jobs = 1
    jobs = max(1, min(jobs, len(todo)))
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, BatchRow] = {}
    order = [j.name for j in todo]
    stopped = False

    def finished(row: BatchRow) -> None:
        rows[row.capture] = row
        write_csv(out / BATCH_CSV, [rows[n] for n in order if n in rows])
        if on_row is not None:
            on_row(row, len(rows), len(todo))

    _stop_requested = False
    previous = signal.getsignal(signal.SIGINT) if _main_thread() else None
    if previous is not None:
        signal.signal(signal.SIGINT, _request_stop)
    try:
        if jobs == 1:
            for job in todo:
                if _stop_requested:
                    break
                finished(run_job(job, settings, overwrite))
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                                     initializer=_worker_init) as pool:
                pending = {pool.submit(run_job, job, settings, overwrite): job for job in todo}
                while pending:
                    done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                    for fut in done:
                        job = pending.pop(fut)
                        try:
                            finished(fut.result())
                        except Exception as exc:   # a worker that died (killed, out of memory)
                            if not fut.cancelled():
                                finished(BatchRow(capture=job.name, status=FAILED,
                                                  frames=_count_frames(job.capture),
                                                  failed=_count_frames(job.capture),
                                                  why=f"worker process failed: "
                                                      f"{type(exc).__name__}: {exc}"))
                    if _stop_requested:
                        for fut in list(pending):
                            if fut.cancel():
                                pending.pop(fut)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    stopped = _stop_requested
    _stop_requested = False
    for job in todo:                       # never started: say so in the table
        if job.name not in rows:
            rows[job.name] = BatchRow(capture=job.name, status=STOPPED,
                                      frames=_count_frames(job.capture),
                                      why="not started; run the batch again to continue")
    final = tuple(rows[n] for n in order)
    write_csv(out / BATCH_CSV, final)
    return BatchReport(rows=final, stopped=stopped, seconds=time.perf_counter() - t0,
                       csv=out / BATCH_CSV, jobs=jobs, notes=tuple(notes))


def _importable_by_workers() -> bool:
    """A spawned worker imports this package by name from sys.path: is it this copy?"""
    import importlib.util

    top = __name__.split(".")[0]
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return False
    here = Path(__file__).resolve().parents[1]
    if spec is None or spec.origin is None or Path(spec.origin).resolve().parent != here:
        return False
    # find_spec answers from sys.modules when the package is loaded: look on sys.path too
    return any((Path(p or ".") / top / "__init__.py").resolve().parent == here
               for p in sys.path if (Path(p or ".") / top / "__init__.py").is_file())


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def write_csv(path: Path, rows) -> None:
    """OUT/batch.csv (CSV_COLUMNS), through a temporary file and an atomic rename."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in rows:
        d = asdict(r)
        w.writerow(["" if d[c] is None else d[c] for c in CSV_COLUMNS])
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(buf.getvalue(), encoding="utf-8")
    os.replace(tmp, path)


def format_table(rows) -> str:
    """The summary as an aligned text table (one line per capture, 'why' last)."""
    head = ("capture", "status", "fitted", "failed", "RMSE mm", "seconds", "why")
    body = [(r.capture, r.status, f"{r.fitted}/{r.frames}", str(r.failed),
             "-" if r.rmse_mm is None else f"{r.rmse_mm:.1f}", f"{r.seconds:.1f}", r.why)
            for r in rows]
    widths = [max(len(x[i]) for x in [head] + body) for i in range(len(head) - 1)]
    lines = []
    for x in [head] + body:
        lines.append("  ".join(c.ljust(w) for c, w in zip(x[:-1], widths)) + "  " + x[-1])
    return "\n".join(line.rstrip() for line in lines)
