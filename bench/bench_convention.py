"""The skeleton convention check (core.checks.skeleton_convention) on varied scenes.

For each library body, room, sensor and camera (a synthetic capture, 1 turntable frame and
8 pose frames with the synthetic tracker's skeletons, both conventions occurring): every
pose skeleton read as declared must be kept (a flip would be a false alarm), and the same
numbers labelled with the other convention must be flipped back (found). The floor is
the pose background's (the first skeleton's vertical, itself checked against the depth),
as ``fit`` does; "no floor" repeats the check without it (the free-space cue alone).
Nothing here was calibrated: the check's two constants come from a tracker's error and a
body's geometry (core/checks.py).

    PYTHONPATH=<src> python bench/bench_convention.py [--library DIR]
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np


def main() -> None:
    from depth_pose.core import checks, synth
    from depth_pose.core.capture import open_capture
    from depth_pose.core.errors import DepthPoseError
    from depth_pose.core.pipeline import pose_background

    ap = argparse.ArgumentParser()
    ap.add_argument("--library", type=Path, default=Path("/work/shared/bodies"))
    args = ap.parse_args()
    bodies = sorted(args.library.glob("*.npz"))
    scenes = [("default", "kinect_v2", None, None), ("living", "kinect_v1", 10.0, None),
              ("clutter", "azure_nfov", None, 15.0), ("corridor", "kinect_v2", -5.0, -10.0)]
    base = Path(tempfile.mkdtemp(prefix="bench_convention_"))
    print("| scene (room, sensor, tilt, roll) | frames | floor found | kept as declared | "
          "mislabelled flipped back | without the floor: kept / flipped back |")
    print("|---|---|---|---|---|---|")
    try:
        for room, sensor, tilt, roll in scenes:
            n = kept = found = floors = kept_nf = found_nf = made = 0
            for k, body in enumerate(bodies):
                try:
                    cap, _ = synth.write_synthetic_capture(
                        base / f"{room}_{body.stem}", seed=20 + k, body=body, turntable_frames=1,
                        pose_frames=8, room=room, sensor=sensor, camera_tilt=tilt,
                        camera_roll=roll)
                except DepthPoseError as exc:       # the generator cannot frame this body
                    print(f"  skipped {body.stem}: {exc}")
                    continue
                made += 1
                capture = open_capture(cap)
                floor = pose_background(capture).floor_plane
                floors += floor is not None
                for frame in capture.poses:
                    skel = capture.skeleton(frame)
                    if skel is None:
                        continue
                    depth = capture.depth(frame)
                    other = "kinect" if skel.convention == "opencv" else "opencv"
                    wrong = skel.joints * np.array([-1.0, -1.0, 1.0])
                    for fl, tally in ((floor, "f"), (None, "n")):
                        a, note_a = checks.skeleton_convention(skel.joints, skel.convention,
                                                               depth, capture.intrinsics, fl)
                        b, note_b = checks.skeleton_convention(wrong, other, depth,
                                                               capture.intrinsics, fl)
                        if tally == "f":
                            kept += note_a is None
                            found += note_b is not None
                        else:
                            kept_nf += note_a is None
                            found_nf += note_b is not None
                    n += 1
                shutil.rmtree(cap, ignore_errors=True)
            print(f"| {room}, {sensor}, {tilt}, {roll} | {n} | {floors} of {made} | "
                  f"{kept} of {n} | {found} of {n} | {kept_nf} / {found_nf} |", flush=True)
    finally:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
