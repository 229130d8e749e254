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

``--library DIR`` (the body library, e.g. /work/shared/bodies): instead of the synthetic
subjects, each library body (``--only``) is captured (``--turntable`` 16, ``--poses`` 14,
default room, Kinect v2, seed 1; cached in ``--cache``), reconstructed and rigged once by
the whole pipeline, and its pose frames fitted with the current FitSettings: per body the
rig's rest-joint error, tracker and fit MPJPE, frames better than the tracker, median
seconds a frame, per pose; then per joint and the calibration / held-out (dev_teen,
dev_m_elder) summaries. ``--rig true`` there: the reconstruction rigged with the library's
TRUE rest joints (bone-heat weights), which separates the fit's own error from the rig's.

Usage: .venv/bin/python bench/bench_fit.py [--rig true|pipeline] [--subjects thin_male,...]
       [--solvers articulated,paper] [--correspondences cpd,nearest] [--profile]
       .venv/bin/python bench/bench_fit.py --library /work/shared/bodies [--rig true]
       [--only dev_teen,...] [--frames]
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
    ("  pose_from_joints (tracker IK)", "pose_from_joints", "ik.py"),
    ("fit_frame", "fit_frame", "fit.py"),
    ("fit_free_transforms (paper)", "fit_free_transforms", "procrustes.py"),
    ("  GN step (articulated)", "_gauss_newton_step", "fit.py"),
    ("  energy E(b) (+ posing)", "energy", "fitmodel.py"),
    ("    visible_points", "visible_points", "correspond.py"),
    ("    data_energy", "data_energy", "correspond.py"),
    ("    free_space_energy", "free_space_energy", "correspond.py"),
    ("  cpd_targets", "cpd_targets", "correspond.py"),
    ("  nearest_targets", "nearest_targets", "correspond.py"),
    ("  FitModel.transform (LBS)", "transform", "fitmodel.py"),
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
    from depth_pose.core.geometry import finish_mesh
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
                       offset=result.joints - true,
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


LIBRARY_HELD_OUT = ("dev_teen", "dev_m_elder")     # held out of every calibration


def library_case(bodies: Path, name: str, cache: Path, turntable: int, poses: int,
                 true_joints: bool):
    """(capture, truth, rig) of a library body: the capture written and the whole
    pipeline run once (its results folder is the rig), cached; ``true_joints``: the same
    reconstruction rigged with the library's true rest joints instead."""
    from depth_pose.core.pipeline import PipelineSettings, run_pipeline
    from depth_pose.core.rig import Rig, compute_weights
    from depth_pose.core.rigfolder import read_rig_folder

    cap = cache / f"library_{name}_tt{turntable}_p{poses}" / "capture"
    if not (cap / "intrinsics.json").is_file():
        cap.parent.mkdir(parents=True, exist_ok=True)
        synth.write_synthetic_capture(cap, seed=1, turntable_frames=turntable, pose_frames=poses,
                                      body=bodies / f"{name}.npz", overwrite=True)
    out = cap.with_name("results")
    if not (out / "rig.json").is_file():
        run_pipeline(cap, out, PipelineSettings(write_completed=False), overwrite=True)
    capture, truth = open_capture(cap), synth.read_truth(cap)
    rig = read_rig_folder(out).rig            # as the pipeline built it (turntable frame 0)
    if true_joints:
        j = np.asarray(truth.rest_joints, np.float64)
        rig = Rig(rig.rest_vertices, rig.faces, j, compute_weights(rig.rest_vertices, rig.faces, j),
                  up=rig.up, front=rig.front)
    return capture, truth, rig


def library_main(args):
    """The --library mode (see the module docstring)."""
    from depth_pose.core.pipeline import pose_background

    names = [p.stem for p in sorted(args.library.glob("*.npz"))]
    if args.only:
        names = [n for n in names if n in args.only.split(",")]
    fit = FitSettings()
    print(f"code: {_code_version()}; rig: {'true rest joints' if args.rig == 'true' else 'pipeline'}; "
          f"{fit}")
    print(f"{'body':22}{'rest':>6}{'tracker':>8}{'fit':>6}{'max':>6}{'better':>8}{'s/frame':>8}")
    rows = []
    for name in names:
        capture, truth, rig = library_case(args.library, name, args.cache, args.turntable,
                                           args.poses, args.rig == "true")
        body_rows = run_mode(capture, truth, rig, pose_background(capture), fit)
        for r in body_rows:
            r["body"] = name
        rows += body_rows
        f = np.array([r.get("fit", np.nan) for r in body_rows])
        t = np.array([r["tracker"] for r in body_rows])
        tag = "*" if name in LIBRARY_HELD_OUT else ""
        print(f"{name + tag:22}{mpjpe_mm(rig.rest_joints, truth.rest_joints):6.1f}{np.nanmean(t):8.1f}"
              f"{np.nanmean(f):6.1f}{np.nanmax(f):6.1f}{int(np.sum(f < t)):4d}/{len(f):<3d}"
              f"{np.median([r['seconds'] for r in body_rows]):8.3f}")
        print("    " + " ".join(f"{r['name']} {r.get('fit', np.nan):.0f}" for r in body_rows))
        if args.frames:
            print_frames(body_rows)
    ok = [r for r in rows if "per_joint" in r]
    print("\nper joint (mm, mean over frames): " + " ".join(
        f"{n} {e:.0f}" for n, e in zip(sk.JOINT_NAMES, np.mean([r["per_joint"] for r in ok], axis=0))))
    offset = 1000 * np.mean([r["offset"] for r in ok], axis=(0, 1))
    print(f"mean signed offset fit - truth (mm, camera x, y down, z): {np.round(offset, 1)}")
    for label, sel in (("calibration bodies", [r for r in ok if r["body"] not in LIBRARY_HELD_OUT]),
                       ("held-out bodies", [r for r in ok if r["body"] in LIBRARY_HELD_OUT])):
        if sel:
            f = np.array([r["fit"] for r in sel])
            t = np.array([r["tracker"] for r in sel])
            print(f"{label:20} MPJPE tracker {t.mean():.1f} -> fit {f.mean():.1f} mm (median "
                  f"{np.median(f):.1f}, max {f.max():.1f}), better than the tracker "
                  f"{int(np.sum(f < t))}/{len(f)}, median {np.median([r['seconds'] for r in sel]):.3f} s a frame")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--library", type=Path, default=None,
                    help="the body library folder: fit its bodies instead (see above)")
    ap.add_argument("--only", default="", help="--library: comma-separated body names")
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

    if args.library is not None:
        if args.turntable == 36 and args.poses == 10:      # the synthetic subjects' defaults
            args.turntable, args.poses = 16, 14
        args.cache.mkdir(parents=True, exist_ok=True)
        library_main(args)
        return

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
