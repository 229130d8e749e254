"""The whole pipeline on the realistic library bodies, in varied rooms and sensors (prints tables).

For each body of the body library (``--bodies``, default ``../shared/bodies``) and each
room (``--rooms``) a synthetic capture is written once into ``--cache`` (a library-body
turntable and its other poses, ``synth --body``), and ``fit CAPTURE`` is run on it as a
user would (reconstruct, rig, fit every pose frame). Per capture it prints:

- cleaning: the share of frames (turntable and pose) where the cleaned mask kept the
  person and nothing else: at least ``KEPT_MIN`` of the true body's pixels in view and
  at most ``EXTRA_MAX`` of the kept pixels off the body (truth label images);
- reconstruction: watertight, frames used, mean Chamfer (mm) to the true body;
- rest joints of the rig built on the reconstruction, and of the embedding run on the
  true mesh (``rig`` given the true body): mean / max (mm) against the true centres;
- fit: MPJPE (mm) of the tracker's skeleton and of the fit against the true joints,
  and whether every frame ends better than its tracker;
- per joint: the rest-joint error on reconstructions, over all captures.

The bodies' constants were calibrated on six of the eight library bodies (dev_teen and
dev_m_elder held out, see tests/data/bodies); the rooms and sensors here are not those
any constant was tuned on: read the held-out rows apart.

Usage: .venv/bin/python bench/bench_library.py [--bodies DIR] [--only dev_teen,...]
       [--rooms default,living,corridor,clutter,two_people] [--sensor kinect_v2]
       [--turntable 36] [--poses 8] [--cache DIR]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from depth_pose.core import skeleton as sk
from depth_pose.core import synth
from depth_pose.core.capture import open_capture
from depth_pose.core.errors import DepthPoseError
from depth_pose.core.pipeline import PipelineSettings, run_pipeline
from depth_pose.core.geometry import chamfer_distance
from depth_pose.core.results import read_results

ROOT = Path(__file__).resolve().parents[1]
HELD_OUT = ("dev_teen", "dev_m_elder")
KEPT_MIN = 0.90       # share of the true body's visible pixels the mask must keep
EXTRA_MAX = 0.02      # share of the kept pixels that may be something else
BODY_LABEL = 1        # synth_scene.LABELS["body"]


def _mm(a, b) -> np.ndarray:
    """(18,) joint distances in mm between two (18, 3) arrays in metres."""
    return 1000 * np.linalg.norm(np.asarray(a) - np.asarray(b), axis=1)


def cleaning_score(capture, truth) -> tuple[int, int, list[str]]:
    """(frames whose mask is the person and nothing else, frames, notes on the failures),
    with the pipeline's own cleaning of turntable and pose frames (core.inspect)."""
    try:
        from depth_pose.core.inspect import clean_capture
    except ImportError:              # before core/inspect.py existed: no cleaning score
        return 0, 0, ["(no core.inspect: cleaning not scored)"]
    good, total, bad = 0, 0, []
    for item in clean_capture(capture):
        label = truth.label(item.sequence, item.index)
        body = label == BODY_LABEL
        total += 1
        if item.cleaned is None:
            bad.append(f"{item.sequence} {item.index}: {item.error}")
            continue
        mask = item.cleaned.mask
        kept = (mask & body).sum() / max(body.sum(), 1)
        extra = (mask & ~body).sum() / max(mask.sum(), 1)
        if kept >= KEPT_MIN and extra <= EXTRA_MAX:
            good += 1
        else:
            bad.append(f"{item.sequence} {item.index}: kept {kept:.0%} of the body, "
                       f"{extra:.0%} of the mask is not body")
    return good, total, bad


def tracker_joints(capture, frame) -> np.ndarray | None:
    skel = capture.skeleton(frame)
    return None if skel is None else skel.joints


def run_one(body_path: Path, room: str, args) -> dict:
    name = body_path.stem
    cap = Path(args.cache) / f"{name}_{room}_{args.sensor}" / "capture"
    if not (cap / "intrinsics.json").is_file():
        cap.parent.mkdir(parents=True, exist_ok=True)
        synth.write_synthetic_capture(cap, seed=args.seed, turntable_frames=args.turntable,
                                      pose_frames=args.poses, body=body_path, room=room,
                                      sensor=args.sensor, overwrite=True)
    truth = synth.read_truth(cap.with_name("capture.truth"))
    capture = open_capture(cap)
    row = {"body": name, "room": room, "held_out": name in HELD_OUT}
    t0 = time.perf_counter()
    good, total, bad = cleaning_score(capture, truth)
    row.update(clean_good=good, clean_total=total, clean_bad=bad,
               clean_s=time.perf_counter() - t0)
    # the embedding given the true mesh (rig MESH)
    from depth_pose.core.embed import embed_skeleton
    true_embed = embed_skeleton(truth.rest_vertices, truth.faces, None).joints
    row["true_mesh_joints"] = _mm(true_embed, truth.rest_joints)
    out = cap.with_name("results")
    t0 = time.perf_counter()
    try:
        report = run_pipeline(cap, out, PipelineSettings(), overwrite=True)
    except DepthPoseError as exc:
        row["error"] = str(exc)
        return row
    row["fit_s"] = time.perf_counter() - t0
    rig = report.rig
    row["rest_joints"] = _mm(rig.rest_joints, truth.rest_joints)
    ch = chamfer_distance(rig.rest_vertices, rig.faces, truth.rest_vertices, truth.faces,
                          n=30000)
    row["chamfer_mm"] = 1000 * ch["chamfer"]
    from depth_pose.core.geometry import mesh_checks
    row["watertight"] = mesh_checks(rig.rest_vertices, rig.faces)["watertight"]
    results = read_results(out)
    fit, trk, better, errors = [], [], [], []
    for f, frame in zip(results.frames, capture.poses):
        t = truth.pose_joints[f.frame]
        tj = tracker_joints(capture, frame)
        tracker = np.nanmean(_mm(tj, t)) if tj is not None else np.nan
        if f.joints is None:
            errors.append(f"{f.frame}: {f.error}")
            continue
        e = _mm(f.joints, t).mean()
        fit.append(e)
        trk.append(tracker)
        better.append(e < tracker)
    row.update(fit=np.array(fit), tracker=np.array(trk), better=np.array(better),
               fit_errors=errors, seconds=[f.seconds for f in results.frames if f.seconds])
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=Path, default=ROOT.parent / "shared" / "bodies")
    ap.add_argument("--only", default="", help="comma-separated body names")
    ap.add_argument("--rooms", default="living,corridor")
    ap.add_argument("--sensor", default="kinect_v2")
    ap.add_argument("--turntable", type=int, default=36)
    ap.add_argument("--poses", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cache", default="/tmp/depth_pose_bench_library")
    args = ap.parse_args()
    bodies = sorted(args.bodies.glob("*.npz"))
    if args.only:
        keep = set(args.only.split(","))
        bodies = [b for b in bodies if b.stem in keep]
    rows = []
    print(f"{'body':22s} {'room':11s} {'clean':>7s} {'chamf':>6s} {'wt':>3s} "
          f"{'rest(true mesh)':>16s} {'rest(recon)':>12s} {'tracker':>8s} {'fit':>6s} "
          f"{'better':>7s} {'s/frame':>7s}")
    for body in bodies:
        for room in args.rooms.split(","):
            r = run_one(body, room, args)
            rows.append(r)
            tag = "*" if r["held_out"] else " "
            tm = r["true_mesh_joints"]
            head = (f"{r['body'] + tag:22s} {room:11s} {r['clean_good']:3d}/{r['clean_total']:<3d} ")
            if "error" in r:
                print(head + f"FAILED: {r['error'][:110]}")
                continue
            rj = r["rest_joints"]
            print(head + f"{r['chamfer_mm']:6.2f} {'y' if r['watertight'] else 'n':>3s} "
                  f"{tm.mean():7.1f}/{tm.max():<6.1f} {rj.mean():5.1f}/{rj.max():<5.1f} "
                  f"{np.nanmean(r['tracker']):8.1f} {np.mean(r['fit']):6.1f} "
                  f"{int(r['better'].sum()):3d}/{len(r['better']):<3d} "
                  f"{np.median(r['seconds']):7.3f}")
            for note in r["clean_bad"][:3] + r["fit_errors"][:3]:
                print(f"    {note[:150]}")
    ok = [r for r in rows if "error" not in r]
    if not ok:
        return
    print("\nsummary (mean over captures; * = held-out body)")
    for label, sel in (("all", ok), ("calibration bodies", [r for r in ok if not r["held_out"]]),
                       ("held-out bodies", [r for r in ok if r["held_out"]])):
        if not sel:
            continue
        rest = np.concatenate([r["rest_joints"] for r in sel])
        true = np.concatenate([r["true_mesh_joints"] for r in sel])
        fit = np.concatenate([r["fit"] for r in sel])
        trk = np.concatenate([r["tracker"] for r in sel])
        clean = sum(r["clean_good"] for r in sel) / max(sum(r["clean_total"] for r in sel), 1)
        print(f"  {label:20s} cleaning {clean:.0%}, Chamfer {np.mean([r['chamfer_mm'] for r in sel]):.2f} mm, "
              f"rest joints {rest.mean():.1f} mm (max {rest.max():.1f}; true mesh {true.mean():.1f}/"
              f"{true.max():.1f}), MPJPE tracker {np.nanmean(trk):.1f} -> fit {fit.mean():.1f} mm, "
              f"better {np.mean(np.concatenate([r['better'] for r in sel])):.0%}")
    failed = [r for r in rows if "error" in r]
    print(f"  captures failed: {len(failed)} of {len(rows)}")
    per_joint = np.mean([r["rest_joints"] for r in ok], axis=0)
    print("\nrest-joint error on reconstructions, per joint (mm, mean over captures):")
    print("  " + "  ".join(f"{n} {e:.0f}" for n, e in zip(sk.JOINT_NAMES, per_joint)))


if __name__ == "__main__":
    main()
