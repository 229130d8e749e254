"""Benchmark of the turntable reconstruction (issue 4): seconds per frame and in total,
accuracy against the synthetic truth.

    .venv/bin/python bench/bench_reconstruct.py                   # 60 frames, 3 builds + 360
    .venv/bin/python bench/bench_reconstruct.py --frames 900 --builds average
    .venv/bin/python bench/bench_reconstruct.py --frames 360 --max-frames 0   # every frame

Synthetic captures (core/synth.py, Kinect v2-like noise, 1-degree sway) are written
once into --work and reused. Prints one line per run: frames used, seconds per stage,
wall and CPU seconds (the machine is shared: CPU time is the steadier figure), the
mean symmetric Chamfer distance to the true body (exact point-to-surface), and the
closedness checks. Numbers, not pass/fail.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

BUILDS = {"thin": 0.1, "average": 0.5, "heavy": 0.9}


def capture_for(work: Path, build: str, frames: int, seed: int) -> Path:
    from depth_pose.core import synth

    path = work / f"{build}_{frames}_s{seed}"
    if not (path.with_name(path.name + ".truth") / "truth.json").is_file():
        t0 = time.perf_counter()
        synth.write_synthetic_capture(path, seed=seed, turntable_frames=frames, pose_frames=0,
                                      build=BUILDS[build], clean_depth=False, overwrite=True)
        print(f"# wrote {path} in {time.perf_counter() - t0:.0f} s", flush=True)
    return path


def run(path: Path, settings, label: str) -> dict:
    from depth_pose.core import geometry as G
    from depth_pose.core import reconstruct as R
    from depth_pose.core import synth
    from depth_pose.core.capture import open_capture

    capture = open_capture(path, require_poses=False)
    t0, c0 = time.perf_counter(), time.process_time()
    body = R.reconstruct_body(capture, settings)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    truth = synth.read_truth(path)
    d = G.chamfer_distance(body.vertices, body.faces, truth.rest_vertices, truth.faces, n=50000)
    rep = body.report
    used = len(rep.frames_used)
    s = rep.seconds
    print(f"{label:<22} frames {used:>3}/{rep.frames_total:<4} "
          f"clean {s['clean']:5.2f} register {s['register']:5.2f} fuse {s['fuse']:5.2f} "
          f"mesh {s['mesh']:5.2f} | wall {wall:6.2f} s ({1000 * wall / rep.frames_total:5.1f} "
          f"ms/frame of the turn, {1000 * wall / used:5.1f} per frame used) cpu {cpu:6.2f} s | "
          f"chamfer {1000 * d['chamfer']:.2f} mm (p95 {1000 * d['a_to_b_p95']:.1f}/"
          f"{1000 * d['b_to_a_p95']:.1f}) | watertight {rep.watertight} components "
          f"{rep.components} V {rep.vertices} F {rep.faces} turn {rep.turn_deg:.1f} "
          f"loop drift {rep.loop_drift_deg if rep.loop_drift_deg is None else round(rep.loop_drift_deg, 2)}",
          flush=True)
    for w in rep.warnings:
        print(f"    warning: {w}")
    return {"wall": wall, "cpu": cpu, "chamfer": d["chamfer"]}


def main(argv=None) -> int:
    from depth_pose.core.reconstruct import ReconstructSettings

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[60, 360],
                    help="turntable lengths to run (default 60 360)")
    ap.add_argument("--builds", nargs="+", choices=sorted(BUILDS), default=None,
                    help="default: all three at 60 frames, average otherwise")
    ap.add_argument("--max-frames", type=int, default=None,
                    help="override ReconstructSettings.max_frames (0 = every frame)")
    ap.add_argument("--threads", type=int, default=None, help="open3d threads (default 1)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--work", type=Path, default=Path("/tmp/depth_pose_bench_reconstruct"))
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    settings = ReconstructSettings()
    if args.max_frames is not None:
        settings = replace(settings, max_frames=args.max_frames or None)
    if args.threads is not None:
        settings = replace(settings, threads=args.threads)
    import open3d  # noqa: F401  (import once, outside the timings)

    for frames in args.frames:
        builds = args.builds or (sorted(BUILDS) if frames <= 60 else ["average"])
        for build in builds:
            path = capture_for(args.work, build, frames, args.seed)
            run(path, settings, f"{build} {frames}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
