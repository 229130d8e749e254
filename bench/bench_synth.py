"""Time synthetic-capture generation (prints seconds) and check the Kinect v1 model's
depth steps against the real Kinect v1 frame in tests/data/five_people.

Usage: .venv/bin/python bench/bench_synth.py [--turntable 36] [--poses 8] [--seed 0]
       [--body tests/data/bodies/dev_teen.npz] [--all]   (--all: every room x sensor)
"""
import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from depth_pose.core import synth
from depth_pose.core.synth import body as synth_body
from depth_pose.core.synth.rooms import ROOMS
from depth_pose.core.synth.scene import SENSORS

ROOT = Path(__file__).resolve().parents[1]


def real_v1_steps():
    """Depth steps (mm) of the real Kinect v1 frame near 2, 3, 4 m vs the model's."""
    from PIL import Image

    d = np.asarray(Image.open(ROOT / "tests/data/five_people/depth_mm.png")).astype(float)
    nm, f = SENSORS["kinect_v1"].noise, SENSORS["kinect_v1"].intrinsics.fx
    print("Kinect v1 depth steps, real frame (tests/data/five_people) vs model z^2/(f b)/8:")
    for z in (2.0, 3.0, 4.0):
        v = np.unique(d[(d >= z * 1000) & (d < z * 1000 + 200)])
        real = np.median(np.diff(v)) if len(v) > 2 else float("nan")
        lv = nm.depth_levels(f, z - 0.2, z + 0.2)
        model = np.diff(lv)[np.searchsorted(lv, z)] * 1000
        print(f"  z {z:.0f} m: real {real:5.1f} mm   model {model:5.1f} mm")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--turntable", type=int, default=36)
    ap.add_argument("--poses", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--body", type=Path, default=ROOT / "tests/data/bodies/dev_teen.npz")
    ap.add_argument("--all", action="store_true", help="every room with every sensor")
    args = ap.parse_args()
    t = time.perf_counter()
    import open3d  # noqa: F401  (import time reported on its own)
    print(f"import open3d           {time.perf_counter() - t:6.2f} s")
    t = time.perf_counter()
    synth_body.make_body(synth_body.BodyParams())
    print(f"synth body (mesh + weights) {time.perf_counter() - t:6.2f} s")
    real_v1_steps()
    n = args.turntable + args.poses
    runs = [("synth", "default", "kinect_v2")]
    if args.all:
        runs += [("library", r, s) for s in SENSORS for r in ROOMS]
    else:
        runs += [("library", r, "kinect_v2") for r in ROOMS]
        runs += [("library", "default", s) for s in SENSORS if s != "kinect_v2"]
    print(f"\ncaptures of {args.turntable} turntable + {args.poses} pose frames, seed {args.seed}, "
          f"library body {args.body.name}")
    print(f"{'body':8s} {'room':11s} {'sensor':11s} {'seconds':>8s} {'s/frame':>8s}")
    with tempfile.TemporaryDirectory() as tmp:
        for k, (kind, room, sensor) in enumerate(runs):
            t = time.perf_counter()
            synth.write_synthetic_capture(Path(tmp) / f"cap{k}", seed=args.seed,
                                          turntable_frames=args.turntable, pose_frames=args.poses,
                                          body=args.body if kind == "library" else None,
                                          room=room, sensor=sensor)
            dt = time.perf_counter() - t
            print(f"{kind:8s} {room:11s} {sensor:11s} {dt:8.2f} {dt / n:8.3f}")


if __name__ == "__main__":
    main()
