#!/usr/bin/env python3
"""A capture re-delivered three ways, imported and fitted: does it fit as well as the original?

    PYTHONPATH=<src> .venv/bin/python bench/bench_import.py [CAPTURE ...] [--bodies a.npz ...]

For each capture (given, or synthetic ones made from library bodies: ``--bodies``, default
the two held-out test bodies) it writes

1. ``clouds``: every frame as an unorganised PLY cloud (camera space, metres), skeleton files
   beside them, no intrinsics.json: the contract's point-cloud capture; ``import``, ``fit``;
2. ``640x480``: the frames placed in a 640x480 image with matching intrinsics (same rays,
   padded; frames larger than 640x480 are cropped), with intrinsics.json; ``fit``;
3. ``rig``: poses/ only (from 2), ``fit --rig`` with the original's results folder;

and prints per-frame MPJPE against the truth (synthetic captures: CAPTURE.truth) or, for a
capture without truth, against the original fit's joints, with the depth read-back error.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _mpjpe(results: Path, ref) -> np.ndarray:
    frames = json.loads((results / "results.json").read_text())["frames"]
    out = []
    for f in frames:
        if "error" in f:
            out.append(np.nan)
            continue
        j = np.array(list(f["joints"].values()))
        out.append(1000 * np.linalg.norm(j - ref[f["frame"]], axis=1).mean())
    return np.array(out)


def deliver(capd: Path, base: Path) -> dict:
    from PIL import Image
    from plyfile import PlyData, PlyElement

    from depth_pose.core import capture as cap

    c = cap.open_capture(capd, require_turntable=False)
    intr = c.intrinsics
    clouds = base / "clouds"
    for seq, frames in (("turntable", c.turntable), ("poses", c.poses)):
        if not frames:
            continue
        (clouds / seq).mkdir(parents=True)
        for f in frames:
            p = intr.back_project(c.depth(f))
            v = np.empty(len(p), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
            v["x"], v["y"], v["z"] = p.T
            PlyData([PlyElement.describe(v, "vertex")]).write(str(clouds / seq / f"frame_{f.index:04d}.ply"))
            if f.skeleton:
                shutil.copy(f.skeleton, clouds / seq / f"skeleton_{f.index:04d}.json")
    ox, oy = (640 - intr.width) // 2, (480 - intr.height) // 2
    wide = cap.Intrinsics(width=640, height=480, fx=intr.fx, fy=intr.fy, cx=intr.cx + ox,
                          cy=intr.cy + oy, depth_scale=intr.depth_scale, depth_min=intr.depth_min,
                          depth_max=intr.depth_max, fps=intr.fps)
    w640 = base / "640x480"
    cap.write_intrinsics(w640 / "intrinsics.json", wide)
    for seq, frames in (("turntable", c.turntable), ("poses", c.poses)):
        for f in frames:
            raw = np.asarray(Image.open(f.depth), dtype=np.uint16)
            big = np.zeros((480, 640), dtype=np.uint16)
            sy0, sx0 = max(0, -oy), max(0, -ox)
            dy0, dx0 = max(0, oy), max(0, ox)
            hh, ww = min(480 - dy0, raw.shape[0] - sy0), min(640 - dx0, raw.shape[1] - sx0)
            big[dy0:dy0 + hh, dx0:dx0 + ww] = raw[sy0:sy0 + hh, sx0:sx0 + ww]
            (w640 / seq).mkdir(parents=True, exist_ok=True)
            Image.fromarray(big).save(w640 / seq / f"depth_{f.index:04d}.png")
            if f.skeleton:
                shutil.copy(f.skeleton, w640 / seq / f"skeleton_{f.index:04d}.json")
    rig = base / "rig"
    shutil.copytree(w640 / "poses", rig / "poses")
    shutil.copy(w640 / "intrinsics.json", rig)
    return {"clouds": clouds, "640x480": w640, "rig": rig, "original": c}


def run(capd: Path, truth_dir: Path | None, work: Path) -> list[tuple]:
    from depth_pose.cli import main
    from depth_pose.core import capture as cap
    from depth_pose.core.importers import import_source

    rows = []
    t0 = time.perf_counter()
    assert main(["fit", str(capd), "--out", str(work / "fit0"), "--no-scene", "--quiet"]) == 0
    if truth_dir is not None:
        from depth_pose.core import synth
        ref = synth.read_truth(truth_dir).pose_joints
    else:
        frames = json.loads((work / "fit0" / "results.json").read_text())["frames"]
        ref = {f["frame"]: np.array(list(f["joints"].values())) for f in frames if "joints" in f}
    rows.append(("original", _mpjpe(work / "fit0", ref), 0.0, time.perf_counter() - t0))
    d = deliver(capd, work / "src")
    t0 = time.perf_counter()
    import_source(d["clouds"], work / "cap_clouds")
    back = cap.open_capture(work / "cap_clouds", require_turntable=False)
    err = max(float(np.abs(back.depth(b) - d["original"].depth(a)).max())
              for a, b in zip(d["original"].turntable + d["original"].poses, back.turntable + back.poses))
    assert main(["fit", str(work / "cap_clouds"), "--out", str(work / "fit_clouds"), "--no-scene", "--quiet"]) == 0
    rows.append(("PLY clouds -> import", _mpjpe(work / "fit_clouds", ref), err, time.perf_counter() - t0))
    t0 = time.perf_counter()
    assert main(["fit", str(d["640x480"]), "--out", str(work / "fit_640"), "--no-scene", "--quiet"]) == 0
    rows.append(("640x480 + intrinsics", _mpjpe(work / "fit_640", ref), 0.0, time.perf_counter() - t0))
    t0 = time.perf_counter()
    assert main(["fit", str(d["rig"]), "--out", str(work / "fit_rig"), "--no-scene", "--quiet",
                 "--rig", str(work / "fit0")]) == 0
    rows.append(("no turntable, --rig", _mpjpe(work / "fit_rig", ref), 0.0, time.perf_counter() - t0))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("captures", nargs="*", type=Path)
    ap.add_argument("--bodies", nargs="*", type=Path,
                    default=[ROOT / "tests" / "data" / "bodies" / "dev_teen.npz",
                             ROOT / "tests" / "data" / "bodies" / "dev_m_elder.npz"])
    ap.add_argument("--turntable-frames", type=int, default=24)
    ap.add_argument("--pose-frames", type=int, default=6)
    args = ap.parse_args()
    from depth_pose.core import synth

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        jobs = [(c, Path(str(c) + ".truth") if Path(str(c) + ".truth").is_dir() else None)
                for c in args.captures]
        if not args.captures:
            for k, body in enumerate(args.bodies):
                capd, truth = synth.write_synthetic_capture(
                    tmp / f"synth_{body.stem}" / "cap", seed=11 + k, body=body,
                    turntable_frames=args.turntable_frames, pose_frames=args.pose_frames)
                jobs.append((capd, truth))
        print("| capture | delivery | MPJPE mean (mm) | worst frame | failed | depth read-back max (mm) | s |")
        print("|---|---|---|---|---|---|---|")
        for capd, truth in jobs:
            for name, m, err, sec in run(capd, truth, tmp / f"work_{capd.parent.name}_{capd.name}"):
                print(f"| {capd.parent.name}/{capd.name} | {name} | {np.nanmean(m):.1f} | "
                      f"{np.nanmax(m):.1f} | {int(np.isnan(m).sum())} | {1000 * err:.2f} | {sec:.1f} |",
                      flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
