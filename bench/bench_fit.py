"""How well and how fast the fit tracks synthetic subjects with known truth (prints tables).

For each subject (thin/heavy, male/female; 10 pose frames each), each solver
(articulated, paper) and each correspondence mode (cpd, nearest), the pose frames
are run through ``pipeline.fit_sequence`` (clean, start selection, fit) and scored
against the truth:

- MPJPE (mm, mean over the 18 joints of a frame) of the tracker skeleton, of the
  start (``init_joints``) and of the fit; mean / median / max over frames;
- ``better``: share of frames whose fit is closer to the truth than their start;
- rmse_m / rmse_init_m (median), seconds per frame (median / worst, wall and CPU),
  iterations (median / max).

``--rig true``: the true rest mesh decimated to ~10k vertices, the true joints and
bone-heat weights (isolates the fit). ``--rig pipeline``: reconstruct_body + build_rig
from the capture, as ``fit`` does. Captures are written once into ``--cache`` and
reused. ``--profile`` adds a cProfile summary of where a frame's time goes.

Usage: .venv/bin/python bench/bench_fit.py [--rig true|pipeline] [--subjects thin_male,...]
       [--solvers articulated,paper] [--correspondences cpd,nearest] [--profile]
The machine is shared: wall times are noisy, CPU (process) times less so.
"""
from __future__ import annotations

import argparse
import cProfile
import pstats
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from depth_pose.core import skeleton as sk
from depth_pose.core import synth
from depth_pose.core.capture import open_capture
from depth_pose.core.fit import FitSettings
from depth_pose.core.pipeline import PipelineSettings, fit_sequence

SUBJECTS = {
    "thin_male": dict(seed=11, build=0.1, sex="male"),
    "heavy_male": dict(seed=12, build=0.9, sex="male"),
    "thin_female": dict(seed=13, build=0.15, sex="female"),
    "heavy_female": dict(seed=14, build=0.85, sex="female"),
}

# where a frame's time goes: (label, function name as pstats knows it, file suffix)
PROFILE_PARTS = (
    ("clean_frame", "clean_frame", "clean.py"),
    ("choose_start (all candidates)", "choose_start", "initial.py"),
    ("  pose_from_joints (tracker IK)", "pose_from_joints", "fit.py"),
    ("fit_frame", "fit_frame", "fit.py"),
    ("fit_free_transforms (paper)", "fit_free_transforms", "procrustes.py"),
    ("  GN step (articulated)", "_gauss_newton_step", "fit.py"),
    ("  energy E(b) (+ posing)", "_energy", "fit.py"),
    ("    visible_points", "visible_points", "correspond.py"),
    ("    fit_energy", "fit_energy", "correspond.py"),
    ("  cpd_targets", "cpd_targets", "correspond.py"),
    ("  nearest_targets", "nearest_targets", "correspond.py"),
    ("  FitModel.transform (LBS)", "transform", "fit.py"),
    ("  procrustes_sweep", "procrustes_sweep", "procrustes.py"),
)


class _Collector:
    """Stands in for ResultsFolder in fit_sequence: keeps each FrameResult in memory."""

    def __init__(self):
        self.frames = []

    def add_frame(self, result):
        self.frames.append(result)

    def write_completed(self, *args):
        pass


def ensure_capture(cache: Path, name: str, turntable: int, poses: int) -> Path:
    """The cached capture folder of a subject, written on first use."""
    out = cache / f"{name}_tt{turntable}_p{poses}"
    if not (out.with_name(out.name + ".truth") / "truth.json").is_file() or not out.is_dir():
        t = time.perf_counter()
        synth.write_synthetic_capture(out, turntable_frames=turntable, pose_frames=poses,
                                      overwrite=True, **SUBJECTS[name])
        print(f"  wrote {out} in {time.perf_counter() - t:.1f} s")
    return out


def true_rig(truth, target_vertices: int = 10000):
    """The true rest mesh decimated to ~target_vertices, true joints, bone-heat weights."""
    from depth_pose.core import skinning
    from depth_pose.core.reconstruct import finish_mesh
    from depth_pose.core.rig import Rig

    v, f = finish_mesh(truth.rest_vertices, truth.faces, target_vertices)
    j = np.asarray(truth.rest_joints, np.float64)
    vis = skinning.segment_visibility(v, f, j)
    w = skinning.bone_heat_weights(v, f, j, 4, visible=vis)
    return Rig(rest_vertices=v, faces=f, rest_joints=j, weights=w)


def pipeline_rig(capture):
    """reconstruct_body + build_rig from the capture, as ``fit`` does."""
    from depth_pose.core.reconstruct import reconstruct_body
    from depth_pose.core.rig import build_rig

    body = reconstruct_body(capture)
    first = capture.turntable[0]
    tracker = capture.skeleton(first).joints if first.skeleton is not None else None
    return build_rig(body.vertices, body.faces, tracker)


def mpjpe_mm(a, b) -> float:
    """Mean per-joint position error (mm) over the joints finite in both (18, 3) m."""
    d = np.linalg.norm(np.asarray(a) - np.asarray(b), axis=1)
    return float(1000 * np.nanmean(d))


def run_mode(capture, truth, rig, background, fit: FitSettings):
    """fit_sequence over the pose frames; per-frame rows of numbers (dicts)."""
    collector = _Collector()
    marks = []

    def progress(fraction, message):
        marks.append((time.perf_counter(), time.process_time()))
        return False

    fits = fit_sequence(capture, rig, background, PipelineSettings(fit=fit, write_completed=False),
                        collector, progress)
    rows = []
    for k, (frame, entry, result) in enumerate(zip(capture.poses, collector.frames, fits)):
        true = truth.pose_joints[frame.index]
        tracker = capture.skeleton(frame).joints if frame.skeleton is not None else None
        cpu = marks[k + 1][1] - marks[k][1]
        row = {"name": truth.pose_names[frame.index], "cpu": cpu, "seconds": entry.seconds,
               "tracker": mpjpe_mm(tracker, true) if tracker is not None else np.nan,
               "error": entry.error}
        if result is not None:
            per_joint = 1000 * np.linalg.norm(result.joints - true, axis=1)
            worst = int(np.argmax(per_joint))
            row.update(start=mpjpe_mm(result.init_joints, true), fit=mpjpe_mm(result.joints, true),
                       worst=f"{sk.JOINT_NAMES[worst]} {per_joint[worst]:.0f}", per_joint=per_joint,
                       rmse=result.rmse, rmse_init=result.rmse_init,
                       iterations=result.iterations, fit_seconds=result.seconds,
                       notes=entry.notes)
        rows.append(row)
    return rows


def summarise(rows) -> dict:
    ok = [r for r in rows if r.get("fit") is not None]
    col = lambda k: np.array([r[k] for r in ok], float)  # noqa: E731
    s = {"frames": len(rows), "failed": len(rows) - len(ok)}
    for k in ("tracker", "start", "fit"):
        v = col(k)
        s[k] = (np.nanmean(v), np.nanmedian(v), np.nanmax(v))
    s["better"] = float(np.mean(col("fit") < col("start")))
    s["ratio"] = float(np.median(col("rmse") / col("rmse_init")))
    s["seconds"] = (np.median(col("seconds")), col("seconds").max())
    s["cpu"] = (np.median(col("cpu")), col("cpu").max())
    s["iterations"] = (np.median(col("iterations")), col("iterations").max())
    return s


def print_frames(rows):
    print(f"    {'frame':<16}{'tracker':>8}{'start':>8}{'fit':>8}{'rmse0':>7}{'rmse':>7}"
          f"{'it':>4}{'s':>6}{'cpu':>6}  {'worst joint mm':<20}notes")
    for r in rows:
        if r.get("fit") is None:
            print(f"    {r['name']:<16}{r['tracker']:8.1f}  error: {r['error']}")
            continue
        notes = "; ".join(r["notes"])[:60]
        print(f"    {r['name']:<16}{r['tracker']:8.1f}{r['start']:8.1f}{r['fit']:8.1f}"
              f"{1000 * r['rmse_init']:7.1f}{1000 * r['rmse']:7.1f}{r['iterations']:4d}"
              f"{r['seconds']:6.2f}{r['cpu']:6.2f}  {r['worst']:<20}{notes}")


HEADER = (f"{'subject':<13}{'solver':<12}{'corr':<8}"
          f"{'tracker mean/med/max':>22}{'start mean/med/max':>21}{'fit mean/med/max':>21}"
          f"{'better':>7}{'rmse/r0':>8}{'s med/max':>11}{'cpu med/max':>12}{'it':>6}")


def print_row(subject, solver, corr, s):
    f3 = lambda t: f"{t[0]:6.1f}{t[1]:6.1f}{t[2]:7.1f}"  # noqa: E731
    print(f"{subject:<13}{solver:<12}{corr:<8}{f3(s['tracker']):>22}{f3(s['start']):>21}"
          f"{f3(s['fit']):>21}{s['better']:7.0%}{s['ratio']:8.2f}"
          f"{s['seconds'][0]:5.2f}/{s['seconds'][1]:<5.2f}{s['cpu'][0]:6.2f}/{s['cpu'][1]:<5.2f}"
          f"{s['iterations'][0]:3.0f}/{s['iterations'][1]:<2.0f}"
          + (f"  ({s['failed']} failed)" if s["failed"] else ""))


def profile_summary(capture, rig, background, fit: FitSettings, frames: int):
    """cProfile one fit_sequence; print cumulative seconds per part and per frame."""
    prof = cProfile.Profile()
    prof.enable()
    fit_sequence(capture, rig, background, PipelineSettings(fit=fit, write_completed=False),
                 _Collector())
    prof.disable()
    stats = pstats.Stats(prof).stats
    total = sum(v[2] for v in stats.values())          # tottime over all functions
    print(f"  profile {fit.solver}/{fit.correspondences}: {total:.2f} s CPU in {frames} frames "
          "(cumulative; nested parts are inside their parents; profiler overhead included)")
    for label, func, suffix in PROFILE_PARTS:
        hits = [(v[0], v[3]) for (file, _, name), v in stats.items()
                if name == func and file.endswith(suffix)]
        if hits:
            calls, cum = sum(h[0] for h in hits), sum(h[1] for h in hits)
            print(f"    {label:<34}{cum:7.2f} s {100 * cum / total:5.1f}%  "
                  f"{1000 * cum / frames:7.0f} ms/frame  {calls:5d} calls")


def _code_version() -> str:
    """HEAD commit and the core files changed in the working tree (others edit live)."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "log", "-1", "--format=%h %ad",
                               "--date=format:%H:%M"], capture_output=True, text=True).stdout
        dirty = subprocess.run(["git", "-C", str(root), "status", "--short", "--", "core"],
                               capture_output=True, text=True).stdout.split()
    except OSError:
        return "unknown (no git)"
    changed = [d for d in dirty if d.endswith(".py")]
    return head.strip() + (f", modified: {' '.join(changed)}" if changed else ", clean core/")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", choices=("true", "pipeline"), default="true")
    ap.add_argument("--subjects", default=",".join(SUBJECTS))
    ap.add_argument("--solvers", default="articulated,paper")
    ap.add_argument("--correspondences", default="cpd,nearest")
    ap.add_argument("--turntable", type=int, default=36, help="turntable frames per capture")
    ap.add_argument("--poses", type=int, default=10)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/depth_pose_bench"))
    ap.add_argument("--frames", action="store_true", help="print every frame")
    ap.add_argument("--profile", action="store_true", help="cProfile summary per subject/mode")
    args = ap.parse_args()
    from depth_pose.core.clean import fit_background

    args.cache.mkdir(parents=True, exist_ok=True)
    print(f"code: {_code_version()}")
    modes = [(s, c) for s in args.solvers.split(",") for c in args.correspondences.split(",")]
    summaries = []
    for name in args.subjects.split(","):
        path = ensure_capture(args.cache, name, args.turntable, args.poses)
        capture, truth = open_capture(path), synth.read_truth(path)
        t, c = time.perf_counter(), time.process_time()
        rig = true_rig(truth) if args.rig == "true" else pipeline_rig(capture)
        true_err = mpjpe_mm(rig.rest_joints, truth.rest_joints) if args.rig == "pipeline" else 0.0
        print(f"{name}: {truth.params}, rig '{args.rig}' {len(rig.rest_vertices)} vertices in "
              f"{time.perf_counter() - t:.1f} s ({time.process_time() - c:.1f} s CPU); "
              f"rest joints vs truth {true_err:.1f} mm")
        background = fit_background([capture.depth(f) for f in capture.poses[:3]],
                                    capture.intrinsics)
        for solver, corr in modes:
            fit = replace(FitSettings(), solver=solver, correspondences=corr)
            rows = run_mode(capture, truth, rig, background, fit)
            s = summarise(rows)
            summaries.append((name, solver, corr, s, rows))
            print_row(name, solver, corr, s)
            if args.frames:
                print_frames(rows)
            if args.profile:
                profile_summary(capture, rig, background, fit, len(capture.poses))
    print(f"\nrig = {args.rig}; MPJPE in mm against the true joints; better = fit closer to the "
          "truth than its start; rmse/r0 = median rmse_m / rmse_init_m; s = wall seconds per "
          "frame as results.json (clean + start + fit), cpu = process seconds per frame; "
          "it = iterations median/max. Shared 2-core machine: wall times are noisy.")
    print(HEADER)
    for name, solver, corr, s, _ in summaries:
        print_row(name, solver, corr, s)
    print("\nall subjects pooled:")
    for solver, corr in modes:
        rows = [r for n, so, co, _, rr in summaries if so == solver and co == corr for r in rr]
        print_row("ALL", solver, corr, summarise(rows))


if __name__ == "__main__":
    main()
