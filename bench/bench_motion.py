"""Clean motion on depth videos: tracker, plain fit, old Gaussian --smooth, new filter.

Each case is a synthetic depth video (core.synth.motion; 16-frame turntable + N pose
frames at 30 fps, generated body and room of the seed). The sequence is fitted once
(fit_sequence, warm starts, smooth off); the filters then run on the fitted poses, as
pipeline._smooth_sequence does, so every column is the same fit. Metrics against the
TRUE joints (core.temporal): MPJPE (mm), acceleration error (mm/frame^2), foot sliding
(mm/frame over the frames the true foot is planted), and seconds per frame of the fit.

``--rig true``: the true rest mesh, joints and bone-heat weights (bench_fit.true_rig),
isolating the motion question from the rig's joint centres. ``--rig pipeline``: the
whole pipeline (reconstruct the turntable, build_rig) as ``fit`` does.

Held out (reported): march, wave, squat at seeds 201, 202. Calibration (the filter's
constants): reach and twist at seeds 101, 102, and march/wave/squat at seed 101 (see
``--calibrate``). Fitted poses are cached in --cache so filters can be re-run cheaply.

Measured (commit after 71ca6b8, shared 2-core machine), mean over the 6 held-out videos,
MPJPE mm / acceleration error mm/frame^2 / foot sliding mm/frame:
  --rig true:      tracker 42.4/77.7/74.0, plain 8.79/7.23/7.29, old --smooth 5 (frames)
                   20.5/1.87/1.51, new --smooth 5 (Hz) 7.85/1.36/2.85
  --rig pipeline:  plain 27.7/7.15/6.35, old 34.6/1.90/1.92, new 27.0/1.69/3.43
(march:201 true rig: MPJPE 5.96 -> 6.14 with the new filter, the one case it rose.)

Usage: PYTHONPATH=<src> .venv/bin/python bench/bench_motion.py [--rig true|pipeline]
       [--cases march:201,wave:201] [--frames 60] [--calibrate] [--cache DIR]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fit import _Collector, pipeline_rig, true_rig  # noqa: E402

from depth_pose.core import skeleton as sk  # noqa: E402
from depth_pose.core import synth, temporal  # noqa: E402
from depth_pose.core.capture import open_capture  # noqa: E402
from depth_pose.core.fit import FitSettings  # noqa: E402
from depth_pose.core.pipeline import PipelineSettings, fit_sequence, pose_background  # noqa: E402

HELD_OUT = [(m, s) for m in ("march", "wave", "squat") for s in (201, 202)]
CALIBRATION = [(m, s) for m in ("reach", "twist") for s in (101, 102)] + \
    [(m, 101) for m in ("march", "wave", "squat")]


def ensure_capture(cache: Path, motion: str, seed: int, frames: int) -> Path:
    out = cache / f"{motion}_s{seed}_f{frames}"
    if not (out.with_name(out.name + ".truth") / "truth.json").is_file():
        t = time.perf_counter()
        synth.write_synthetic_capture(out, seed=seed, turntable_frames=16, pose_frames=frames,
                                      motion=motion, overwrite=True)
        print(f"  wrote {out} in {time.perf_counter() - t:.0f} s", flush=True)
    return out


def fitted_case(cache: Path, motion: str, seed: int, frames: int, rig_mode: str,
                smooth: float = 5.0) -> dict:
    """Fit the video once (cached) with ``smooth`` Hz as ``fit --smooth`` does: the plain
    fit's poses, rest joints, rmse, the pipeline's cleaned joints (guarded by the data),
    tracker, truth, seconds per frame of the fit (the cleaning's own time apart)."""
    out = ensure_capture(cache, motion, seed, frames)
    store = cache / f"{out.name}_{rig_mode}_smooth{smooth:g}.npz"
    if store.is_file():
        return dict(np.load(store, allow_pickle=False))
    capture = open_capture(out)
    truth = synth.read_truth(out.with_name(out.name + ".truth"))
    rig = true_rig(truth) if rig_mode == "true" else pipeline_rig(capture)
    background = pose_background(capture)
    collector = _Collector()

    class PlainPoses:                      # stands in for FitState: the fit's own poses
        poses = {}

        def add(self, index, pose):
            self.poses[index] = pose

    state = PlainPoses()
    t0 = time.perf_counter()
    fits = fit_sequence(capture, rig, background,
                        PipelineSettings(fit=FitSettings(), smooth=smooth, write_completed=False),
                        collector, state=state)
    fits = [state.poses.get(fr.index) for fr in capture.poses]          # plain poses
    total = time.perf_counter() - t0
    n = len(fits)
    plain, cleaned = collector.frames[:n], collector.frames[n:]
    seconds = sum(e.seconds or 0.0 for e in plain) / n
    nan = np.full((sk.NUM_JOINTS, 3), np.nan)
    fits_pose = [e for e in plain]
    cleaned_joints = np.stack([e.joints if e.joints is not None else nan for e in cleaned]) \
        if cleaned else np.full((n, 18, 3), np.nan)
    rot = np.stack([f.rotations if f is not None else np.full((18, 3, 3), np.nan) for f in fits])
    trans = np.stack([f.root_translation if f is not None else np.full(3, np.nan) for f in fits])
    tracker = np.stack([capture.skeleton(fr).joints if fr.skeleton is not None else nan
                        for fr in capture.poses])
    data = dict(rotations=rot, translations=trans, rest_joints=rig.rest_joints,
                rmse=np.array([e.rmse_m if e.rmse_m is not None else np.nan for e in plain]),
                joints=np.stack([e.joints if e.joints is not None else nan for e in fits_pose]),
                cleaned=cleaned_joints, clean_seconds=(total - seconds * n) / n,
                stepped_back=float(np.mean(["kept" in e.notes[-1] for e in cleaned]))
                if cleaned else np.nan,
                tracker=tracker, truth=truth.pose_joints,
                floor=np.asarray(truth.info["floor_plane"], float), seconds=seconds,
                fps=capture.intrinsics.fps)
    np.savez(store, **data)
    return data


def filtered_joints(case: dict, method: str, strength: float) -> np.ndarray:
    """Joints (P, 18, 3) of the case's fitted poses after a filter ("old", "new")."""
    poses = [sk.Pose(r, t) for r, t in zip(case["rotations"], case["translations"])]
    if method == "old":
        out = temporal.smooth_poses(poses, strength, case["rmse"])
    else:
        out = temporal.clean_motion(poses, strength, float(case["fps"]), case["rmse"])
    return np.stack([sk.forward_kinematics(case["rest_joints"], p)[0] for p in out])


def metrics(est, case) -> tuple[float, float, float]:
    t = case["truth"]
    return (temporal.mpjpe(est, t), temporal.acceleration_error(est, t),
            temporal.foot_sliding(est, t, case["floor"]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", choices=("true", "pipeline"), default="true")
    ap.add_argument("--cases", default=None, help="motion:seed,... (default: the held-out set)")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--smooth", type=float, default=5.0, help="the new filter's --smooth")
    ap.add_argument("--old", type=float, default=5.0, help="the old filter's --smooth (frames)")
    ap.add_argument("--calibrate", action="store_true",
                    help="sweep the new filter's strength on the calibration cases")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/depth_pose_bench_motion"))
    args = ap.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    cases = CALIBRATION if args.calibrate else HELD_OUT
    if args.cases:
        cases = [(c.split(":")[0], int(c.split(":")[1])) for c in args.cases.split(",")]
    data = {c: fitted_case(args.cache, *c, args.frames, args.rig, args.smooth) for c in cases}
    if args.calibrate:
        print("strength  MPJPE  acc.err  sliding   (mean over the calibration cases)")
        for s in (2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 0.0):
            rows = [metrics(filtered_joints(d, "new", s) if s > 0 else d["joints"], d)
                    for d in data.values()]
            print(f"{s:8.1f}" + "".join(f"{v:8.2f}" for v in np.nanmean(rows, axis=0)))
        return
    print(f"rig: {args.rig}; {args.frames} frames at 30 fps; new --smooth {args.smooth:g}, "
          f"old --smooth {args.old:g} (frames)")
    print(f"{'case':12}{'':12}{'MPJPE':>8}{'acc.err':>9}{'slide':>9}   (mm, mm/frame^2, mm/frame)")
    print("new = fit_sequence's guarded cleaning (the pipeline's output); new_offline = "
          "clean_motion alone on the plain poses (no data guard)")
    rows_all = {k: [] for k in ("tracker", "plain", "old", "new", "new_offline")}
    for (motion, seed), d in data.items():
        true_acc = 1000 * np.linalg.norm(temporal.acceleration(d["truth"]), axis=-1).mean()
        cols = {"tracker": d["tracker"], "plain": d["joints"],
                "old": filtered_joints(d, "old", args.old),
                "new": d["cleaned"], "new_offline": filtered_joints(d, "new", args.smooth)}
        for k, est in cols.items():
            m = metrics(est, d)
            rows_all[k].append(m)
            extra = f"  true acc {true_acc:5.2f}, fit {float(d['seconds']):.2f} s/frame" \
                if k == "plain" else f"  +{float(d['clean_seconds']):.3f} s/frame, " \
                f"{100 * float(d['stepped_back']):.0f}% frames stepped back" if k == "new" else ""
            print(f"{motion + ':' + str(seed):12}{k:12}" + "".join(f"{v:8.2f} " for v in m) + extra)
    print("mean over cases")
    for k, rows in rows_all.items():
        print(f"{'':12}{k:12}" + "".join(f"{v:8.2f} " for v in np.nanmean(rows, axis=0)))


if __name__ == "__main__":
    main()
