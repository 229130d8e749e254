"""Fit Current Frame's UI time: what the operator adds around the fit itself.

    PYTHONPATH=<src dir holding depth_pose> .venv/bin/python bench/bench_fit_current_frame.py [--poses 5]

A synthetic capture of the held-out library body dev_teen (16 turntable frames, a
camera 1.3 m up tilted 15 deg down) goes through Import -> Reconstruct -> Rig -> Fit
Poses by ``bpy.ops`` in the bpy module; then Fit Current Frame runs on every pose frame,
twice over (the first pass reads the capture once, the second finds it in the session),
and, for comparison, Fit Poses with the "Current Frame" scope (which opens the capture,
finds the background and writes the results folder each time). Prints milliseconds per
call: total, the fit (core), and the scene work around it.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=5)
    parser.add_argument("--iterations", type=int, default=0, help="0: the core's default")
    args = parser.parse_args()
    user = tempfile.mkdtemp(prefix="depth_pose_bench_user_")
    os.environ["BLENDER_USER_RESOURCES"] = user     # never the real ~/.config/blender
    import bpy

    import depth_pose
    from depth_pose.core import synth

    depth_pose.register()
    work = Path(tempfile.mkdtemp(prefix="depth_pose_bench_fcf_"))
    try:
        cap, _ = synth.write_synthetic_capture(
            work / "cap", seed=11, body=ROOT / "tests" / "data" / "bodies" / "dev_teen.npz",
            turntable_frames=16, pose_frames=args.poses, camera_height=1.3, camera_tilt=15.0)
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        s = scene.depth_pose
        s.capture_dir, s.output_dir, s.reconstruct_vertices = str(cap), str(work / "out"), 6000
        if args.iterations:
            s.max_iterations = args.iterations
        with contextlib.redirect_stdout(io.StringIO()):
            for op in ("import_capture", "reconstruct_body", "build_rig", "fit_poses"):
                assert getattr(bpy.ops.depth_pose, op)() == {'FINISHED'}, op
        print(f"capture: dev_teen, {args.poses} pose frames, rig "
              f"{len(bpy.data.objects['Depth Pose Body'].data.vertices)} vertices, "
              f"max_iterations {s.max_iterations}")
        print(f"{'call':34s} {'total ms':>9s} {'fit ms':>8s} {'scene ms':>9s}")
        rows = {}
        for rnd in ("first pass", "second pass"):
            for k in range(args.poses):
                scene.frame_set(scene.frame_start + k)
                log = io.StringIO()
                with contextlib.redirect_stdout(log):
                    assert bpy.ops.depth_pose.fit_current_frame() == {'FINISHED'}
                m = re.search(r"(\d+) ms \(fit (\d+) ms, scene (\d+) ms\)", log.getvalue())
                total, fit, around = map(float, m.groups())
                rows.setdefault(rnd, []).append((total, fit, around))
                print(f"Fit Current Frame {rnd:11s} k={k:<3d} {total:9.0f} {fit:8.0f} {around:9.0f}")
        s.fit_scope = 'CURRENT'
        for k in range(args.poses):
            scene.frame_set(scene.frame_start + k)
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):
                assert bpy.ops.depth_pose.fit_poses() == {'FINISHED'}
            total = 1000 * (time.perf_counter() - t0)
            rows.setdefault("fit_poses", []).append((total,))
            print(f"Fit Poses (Current Frame)   k={k:<3d} {total:9.0f}")
        import numpy as np

        for rnd in ("first pass", "second pass"):
            a = np.array(rows[rnd])
            print(f"mean Fit Current Frame {rnd}: total {a[:, 0].mean():.0f} ms, fit "
                  f"{a[:, 1].mean():.0f} ms, scene {a[:, 2].mean():.0f} ms "
                  f"(max {a[:, 2].max():.0f})")
        print(f"mean Fit Poses (Current Frame): {np.mean(rows['fit_poses']):.0f} ms")
    finally:
        depth_pose.unregister()
        shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(user, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
