"""Where a pose frame's time goes, and how fast and how well sequences are fitted (prints tables).

Modes:

- ``split CAPTURE RIG``: the per-frame path (decode, clean, start, fit) of the first
  ``--frames`` pose frames of CAPTURE, fitted in order with the rig RIG (a rig or
  results folder) as ``fit_sequence`` does: milliseconds per stage and per call of
  the solver's parts (best of ``--repeat`` passes, CPU and wall), iterations and
  energy evaluations per frame. ``--points 5000,10000,20000`` repeats the fit part
  with the frame's body points thinned at random to that many, fed to the solver
  without voxel sampling (data_spacing 0), to see how it scales with the data.
- ``sequence CAPTURE RIG``: ``fit_sequence`` over every pose frame: median and
  worst seconds a frame (results.json's ``seconds``), frames per second, MPJPE
  against the truth (CAPTURE.truth), RMSE.
- ``library DIR``: each body folder DIR/NAME (``capture``, ``capture.truth`` and a
  ``results`` rig folder, e.g. bench_library.py's cache of the default room and
  Kinect v2) fitted frame by frame with its rig: per body tracker and fit MPJPE, RMSE,
  median seconds; then the calibration bodies and the held-out ones (dev_teen,
  dev_m_elder) apart. Each pose frame of these captures is a new pose (no sequence):
  every frame is a cold start from its tracker skeleton.

Usage: .venv/bin/python bench/bench_realtime.py split CAP RIG [--frames 10] [--points 5000,10000,20000]
       .venv/bin/python bench/bench_realtime.py sequence CAP RIG
       .venv/bin/python bench/bench_realtime.py library DIR [--only a,b]
Shared 2-core machine: wall times are noisy; CPU (process) times less so.
"""
from __future__ import annotations

import argparse
import functools
import importlib
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np

from depth_pose.core import synth
from depth_pose.core.capture import open_capture
from depth_pose.core.fit import FitSettings
from depth_pose.core.pipeline import PipelineSettings, fit_sequence, load_rig, pose_background

LIBRARY_HELD_OUT = ("dev_teen", "dev_m_elder")     # held out of every calibration

#: (label, module, attribute): the parts timed, each where callers look it up
#: (missing ones are skipped, so the bench runs on older and newer code).
PARTS = (
    ("decode depth PNG", "depth_pose.core.capture", "Capture.depth"),
    ("clean_frame", "depth_pose.core.track", "clean_frame"),
    ("clean_frame", "depth_pose.core.clean", "clean_frame"),             # before core.track
    ("choose_start", "depth_pose.core.track", "choose_start"),
    ("choose_start", "depth_pose.core.pipeline", "choose_start"),        # before core.track
    ("  pose_from_joints (IK)", "depth_pose.core.ik", "pose_from_joints"),
    ("  pose_from_joints (IK)", "depth_pose.core.fit", "pose_from_joints"),  # before the split
    ("fit_frame", "depth_pose.core.track", "fit_frame"),
    ("fit_frame", "depth_pose.core.pipeline", "fit_frame"),              # before core.track
    ("  E(b) evaluation", "depth_pose.core.fitmodel", "energy"),
    ("  E(b) evaluation", "depth_pose.core.fit", "_energy"),           # before the split
    ("    LBS of the fit points", "depth_pose.core.fitmodel", "FitModel.transform"),
    ("    visible_points", "depth_pose.core.correspond", "visible_points"),
    ("    data_energy", "depth_pose.core.correspond", "data_energy"),
    ("    data_energy", "depth_pose.core.correspond", "fit_energy"),    # before the split
    ("    free_space_energy", "depth_pose.core.correspond", "free_space_energy"),
    ("  GN step", "depth_pose.core.fit", "_gauss_newton_step"),
    ("    cpd_targets", "depth_pose.core.correspond", "cpd_targets"),
    ("    point_levers", "depth_pose.core.articulated", "point_levers"),
    ("  limb restarts", "depth_pose.core.fit", "_restart_limbs"),
)


class Timers:
    """Wraps the PARTS while active; per label: calls, wall and CPU seconds."""

    def __init__(self):
        self.calls = defaultdict(int)
        self.wall = defaultdict(float)
        self.cpu = defaultdict(float)
        self._undo = []

    def __enter__(self):
        for label, mod, attr in PARTS:
            try:
                owner = importlib.import_module(mod)
            except ImportError:
                continue
            *path, name = attr.split(".")
            for p in path:
                owner = getattr(owner, p, None)
            if owner is None or not hasattr(owner, name):
                continue
            original = getattr(owner, name)
            setattr(owner, name, self._wrap(label, original))
            self._undo.append((owner, name, original))
        return self

    def _wrap(self, label, func):
        @functools.wraps(func)
        def timed(*args, **kwargs):
            t, c = time.perf_counter(), time.process_time()
            try:
                return func(*args, **kwargs)
            finally:
                self.calls[label] += 1
                self.wall[label] += time.perf_counter() - t
                self.cpu[label] += time.process_time() - c
        return timed

    def __exit__(self, *exc):
        for owner, name, original in reversed(self._undo):
            setattr(owner, name, original)


class _Collector:
    """Stands in for ResultsFolder in fit_sequence: keeps each FrameResult in memory."""

    def __init__(self):
        self.frames = []

    def add_frame(self, result):
        self.frames.append(result)

    def write_completed(self, *args):
        pass


def mpjpe_mm(a, b) -> float:
    d = np.linalg.norm(np.asarray(a) - np.asarray(b), axis=1)
    return float(1000 * np.nanmean(d))


def run(capture, rig, background, fit: FitSettings):
    """fit_sequence over the pose frames; (fits, FrameResults, wall s)."""
    col = _Collector()
    t = time.perf_counter()
    fits = fit_sequence(capture, rig, background, PipelineSettings(fit=fit, write_completed=False), col)
    return fits, col.frames, time.perf_counter() - t


def split_main(args):
    capture = open_capture(args.capture)
    if args.frames:
        capture = _first_frames(capture, args.frames)
    rig = load_rig(args.rig)
    background = pose_background(capture)
    fit = FitSettings()
    run(capture, rig, background, fit)                      # warm caches and imports
    best = None
    for _ in range(args.repeat):
        with Timers() as timers:
            fits, entries, wall = run(capture, rig, background, fit)
        if best is None or sum(timers.cpu.values()) < sum(best[0].cpu.values()):
            best = (timers, fits, entries, wall)
    timers, fits, entries, wall = best
    n = len(entries)
    print(f"{args.capture}: {n} frames in order (a sequence: each frame starts from the tracker "
          f"or the previous fit), best of {args.repeat}; ms per frame (CPU / wall) and calls per frame")
    for label in dict.fromkeys(label for label, _, _ in PARTS):
        if timers.calls[label]:
            print(f"  {label:<30}{1000 * timers.cpu[label] / n:7.1f} /{1000 * timers.wall[label] / n:6.1f}"
                  f"  {timers.calls[label] / n:5.1f}")
    ok = [f for f in fits if f is not None]
    sec = np.array([e.seconds for e in entries if e.error is None])
    print(f"  results.json seconds: median {1000 * np.median(sec):.1f} ms, max {1000 * sec.max():.1f}; "
          f"iterations median {np.median([f.iterations for f in ok]):.0f}; energies kept per frame "
          f"median {np.median([len(f.energies) for f in ok]):.0f}")
    if args.points:
        _points_scaling(capture, rig, background, fit, [int(p) for p in args.points.split(",")])


def _first_frames(capture, n):
    from dataclasses import replace as dc_replace
    return dc_replace(capture, poses=tuple(capture.poses[:n]) if isinstance(capture.poses, tuple)
                      else list(capture.poses[:n]))


def _points_scaling(capture, rig, background, fit, counts):
    """The fit alone on the frames' body points thinned to each count (no voxel sample)."""
    from depth_pose.core.clean import CleanSettings, clean_frame
    from depth_pose.core.fit import FitModel, fit_frame
    from depth_pose.core.initial import choose_start
    from depth_pose.core.pipeline import frame_tracker

    model = FitModel(rig, fit)
    frames = []
    for frame in capture.poses:
        depth = capture.depth(frame)
        tracker, _ = frame_tracker(capture, frame)
        cleaned = clean_frame(depth, capture.intrinsics, background, CleanSettings(),
                              prior=np.nanmean(tracker, axis=0), skeleton=tracker, surface=False)
        frames.append((depth, tracker, cleaned.points))
    print(f"  fit_frame alone vs data points (body points thinned at random, data_spacing 0; "
          f"frames have {int(np.median([len(p) for _, _, p in frames]))} body points):")
    rng = np.random.default_rng(0)
    for count in counts:
        settings = replace(fit, data_spacing=0.0)
        with Timers() as timers:
            iters = []
            for depth, tracker, points in frames:
                pts = points[rng.choice(len(points), min(count, len(points)), replace=False)]
                start = choose_start(model, pts, capture.intrinsics, tracker, None, fit)
                result = fit_frame(model, pts, start.pose, capture.intrinsics, settings, depth=depth,
                                   sigma_start=start.sigma_start)
                iters.append(result.iterations)
        n = len(frames)
        parts = "  ".join(f"{label.strip()} {1000 * timers.cpu[label] / n:.1f}"
                          for label in ("fit_frame", "  E(b) evaluation", "  GN step", "    cpd_targets",
                                        "    data_energy") if timers.calls[label])
        print(f"    {min(count, max(len(p) for _, _, p in frames)):6d} points: {parts} ms CPU/frame; "
              f"{np.mean(iters):.1f} iterations")


def sequence_main(args):
    capture = open_capture(args.capture)
    truth = synth.read_truth(args.capture)
    rig = load_rig(args.rig)
    background = pose_background(capture)
    fits, entries, wall = run(capture, rig, background, FitSettings())
    rows = _score(capture, truth, fits, entries)
    _print_sequence(args.capture, rows, wall)


def _score(capture, truth, fits, entries):
    rows = []
    for frame, result, entry in zip(capture.poses, fits, entries):
        true = truth.pose_joints[frame.index]
        tracker = capture.skeleton(frame).joints if frame.skeleton is not None else None
        rows.append(dict(name=truth.pose_names[frame.index], seconds=entry.seconds,
                         tracker=mpjpe_mm(tracker, true) if tracker is not None else np.nan,
                         fit=np.nan if result is None else mpjpe_mm(result.joints, true),
                         rmse=np.nan if result is None else 1000 * result.rmse,
                         iterations=0 if result is None else result.iterations))
    return rows


def _print_sequence(label, rows, wall):
    sec = np.array([r["seconds"] for r in rows])
    fit = np.array([r["fit"] for r in rows])
    print(f"{label}: {len(rows)} frames, seconds a frame median {1000 * np.median(sec):.1f} ms "
          f"(max {1000 * sec.max():.1f}), {len(rows) / wall:.1f} frames/s over fit_sequence; MPJPE "
          f"tracker {np.nanmean([r['tracker'] for r in rows]):.1f} -> fit {np.nanmean(fit):.1f} mm "
          f"(median {np.nanmedian(fit):.1f}, max {np.nanmax(fit):.1f}); RMSE "
          f"{np.nanmean([r['rmse'] for r in rows]):.2f} mm; iterations median "
          f"{np.median([r['iterations'] for r in rows]):.0f}; failed {int(np.isnan(fit).sum())}")


def library_main(args):
    names = sorted(p.name for p in args.dir.iterdir() if (p / "capture").is_dir())
    if args.only:
        names = [n for n in names if n in args.only.split(",")]
    print(f"{'body':22}{'tracker':>8}{'fit':>7}{'max':>7}{'rmse':>7}{'better':>8}{'ms med':>8}{'it':>4}")
    rows = []
    for name in names:
        cap_dir = args.dir / name / "capture"
        capture, truth = open_capture(cap_dir), synth.read_truth(cap_dir)
        rig = load_rig(args.dir / name / "results")
        fits, entries, _ = run(capture, rig, pose_background(capture), FitSettings())
        body = _score(capture, truth, fits, entries)
        for r in body:
            r["body"] = name
        rows += body
        f = np.array([r["fit"] for r in body])
        t = np.array([r["tracker"] for r in body])
        tag = "*" if name in LIBRARY_HELD_OUT else ""
        print(f"{name + tag:22}{np.nanmean(t):8.1f}{np.nanmean(f):7.1f}{np.nanmax(f):7.1f}"
              f"{np.nanmean([r['rmse'] for r in body]):7.2f}{int(np.sum(f < t)):4d}/{len(f):<3d}"
              f"{1000 * np.median([r['seconds'] for r in body]):8.1f}"
              f"{np.median([r['iterations'] for r in body]):4.0f}")
        if args.frames:
            print("    " + " ".join(f"{r['name']} {r['fit']:.0f}" for r in body))
    for label, sel in (("calibration bodies", [r for r in rows if r["body"] not in LIBRARY_HELD_OUT]),
                       ("held-out bodies", [r for r in rows if r["body"] in LIBRARY_HELD_OUT])):
        if sel:
            f = np.array([r["fit"] for r in sel])
            print(f"{label:20} MPJPE {np.nanmean(f):.1f} mm (median {np.nanmedian(f):.1f}, max "
                  f"{np.nanmax(f):.1f}), RMSE {np.nanmean([r['rmse'] for r in sel]):.2f} mm, median "
                  f"{1000 * np.median([r['seconds'] for r in sel]):.1f} ms a frame, "
                  f"{int(np.isnan(f).sum())} failed of {len(f)}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="mode", required=True)
    s = sub.add_parser("split")
    s.add_argument("capture", type=Path)
    s.add_argument("rig", type=Path)
    s.add_argument("--frames", type=int, default=10)
    s.add_argument("--repeat", type=int, default=2)
    s.add_argument("--points", default="")
    q = sub.add_parser("sequence")
    q.add_argument("capture", type=Path)
    q.add_argument("rig", type=Path)
    lib = sub.add_parser("library")
    lib.add_argument("dir", type=Path)
    lib.add_argument("--only", default="")
    lib.add_argument("--frames", action="store_true", help="print MPJPE per pose")
    args = ap.parse_args()
    {"split": split_main, "sequence": sequence_main, "library": library_main}[args.mode](args)


if __name__ == "__main__":
    main()
