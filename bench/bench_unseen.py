"""Unseen joints (core.checks.unseen_joints) on library bodies, whole and cut by the image.

For each body: a synthetic capture (1 turntable frame, its 8 library poses, noisy
Kinect v2), fitted with the body's true rig (core/synth truth as a rig folder) three
ways: the whole image, its bottom 45 % cut off (legs out of view), its right 35 % cut
off (an arm and a side). Cutting the image is exact: the kept pixels are a camera with
the same focal length and principal point and a smaller image.

Printed per condition: joints the truth puts outside the image and how many of them the
fit called unseen (recall), joints called unseen that the truth puts inside (and which:
occluded body parts, or false calls), and the error of seen and unseen joints (mm).
Nothing here is calibrated: the rule has no constant fitted to data (SEEN_RMSE_FACTOR is
a residual multiple). ``--bodies`` defaults to two held-out test bodies and two library
bodies; ``--all``: the 8 library bodies. Run: PYTHONPATH=<src> python
bench/bench_unseen.py [--library DIR] [--all]
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1]


def crop_capture(src: Path, out: Path, rows: int | None, cols: int | None) -> Path:
    from PIL import Image

    (out / "poses").mkdir(parents=True)
    intr = json.loads((src / "intrinsics.json").read_text())
    intr["height"] = rows or intr["height"]
    intr["width"] = cols or intr["width"]
    (out / "intrinsics.json").write_text(json.dumps(intr))
    for p in sorted((src / "poses").glob("*")):
        if p.suffix == ".png":
            a = np.asarray(Image.open(p)).astype(np.uint16)[:intr["height"], :intr["width"]]
            Image.fromarray(np.ascontiguousarray(a)).save(out / "poses" / p.name)
        else:
            shutil.copy(p, out / "poses" / p.name)
    return out


def main() -> None:
    sys.path.insert(0, str(HERE / "tests"))
    from test_batch import make_rig_folder

    from depth_pose import cli
    from depth_pose.core import skeleton as sk
    from depth_pose.core import synth
    from depth_pose.core.capture import read_intrinsics

    ap = argparse.ArgumentParser()
    ap.add_argument("--library", type=Path, default=Path("/work/shared/bodies"))
    ap.add_argument("--all", action="store_true", help="every body of --library")
    ap.add_argument("--bodies", nargs="*", default=[
        str(HERE / "tests/data/bodies/dev_teen.npz"), str(HERE / "tests/data/bodies/dev_m_elder.npz"),
        "dev_f_petite", "dev_m_tall_athletic"])
    args = ap.parse_args()
    if args.all:
        args.bodies = sorted(p.stem for p in args.library.glob("*.npz"))
    base = Path(tempfile.mkdtemp(prefix="bench_unseen_"))
    rows = []
    for b in args.bodies:
        path = Path(b) if b.endswith(".npz") else args.library / f"{b}.npz"
        cap, truth_dir = synth.write_synthetic_capture(base / path.stem, seed=5, body=path,
                                                       turntable_frames=1, pose_frames=8)
        truth = synth.read_truth(truth_dir)
        rig = make_rig_folder(truth_dir, base / f"{path.stem}_rig")
        intr0 = read_intrinsics(cap / "intrinsics.json")
        for cond, r, c in (("whole", None, None), ("bottom 45% cut", int(intr0.height * 0.55), None),
                           ("right 35% cut", None, int(intr0.width * 0.65))):
            c_dir = cap if cond == "whole" else crop_capture(
                cap, base / f"{path.stem}_{cond.split()[0]}", r, c)
            out = base / f"{path.stem}_{cond.split()[0]}_out"
            cli.main(["fit", str(c_dir), "--out", str(out), "--rig", str(rig), "--no-scene",
                      "--quiet"])
            intr = read_intrinsics(c_dir / "intrinsics.json")
            for f in json.loads((out / "results.json").read_text())["frames"]:
                if "joints" not in f:
                    rows.append((path.stem, cond, f["frame"], None))
                    continue
                t = truth.pose_joints[f["frame"]]
                uv = intr.project(t)
                outside = ~((uv[:, 0] >= -0.5) & (uv[:, 0] < intr.width - 0.5) &
                            (uv[:, 1] >= -0.5) & (uv[:, 1] < intr.height - 0.5))
                called = np.array([n in f["unseen_joints"] for n in sk.JOINT_NAMES])
                j = np.array([f["joints"][n] for n in sk.JOINT_NAMES])
                err = np.linalg.norm(j - t, axis=1) * 1000
                rows.append((path.stem, cond, f["frame"], (outside, called, err)))
    groups = [("all bodies", lambda b: True)]
    if any(b in HELD_OUT for b, *_ in rows) and any(b not in HELD_OUT for b, *_ in rows):
        groups += [("held-out test bodies", lambda b: b in HELD_OUT),
                   ("library bodies", lambda b: b not in HELD_OUT)]
    for title, keep in groups:
        print(f"\n{title}: {', '.join(sorted({b for b, *_ in rows if keep(b)}))}")
        _table([r for r in rows if keep(r[0])])
    shutil.rmtree(base, ignore_errors=True)


#: the two library bodies copied into tests/data/bodies (held out of all calibration)
HELD_OUT = ("dev_teen", "dev_m_elder")


def _table(rows) -> None:
    from depth_pose.core import skeleton as sk

    print("| condition | frames (failed) | truly out of view | called unseen of those | "
          "called unseen, truly in view | seen joints' error mm (median / 95%) | "
          "unseen joints' error mm (median) |")
    print("|---|---|---|---|---|---|---|")
    for cond in ("whole", "bottom 45% cut", "right 35% cut"):
        rs = [r for r in rows if r[1] == cond]
        ok = [r[3] for r in rs if r[3] is not None]
        out_n = sum(int(o.sum()) for o, _, _ in ok)
        hit = sum(int((o & c).sum()) for o, c, _ in ok)
        extra = [(r[0], r[2], n) for r in rs if r[3] is not None
                 for n, o, c in zip(sk.JOINT_NAMES, r[3][0], r[3][1]) if c and not o]
        seen_err = np.concatenate([e[~c] for _, c, e in ok])
        unseen_err = np.concatenate([e[c] for _, c, e in ok])
        print(f"| {cond} | {len(rs)} ({len(rs) - len(ok)}) | {out_n} | {hit} | {len(extra)} | "
              f"{np.median(seen_err):.0f} / {np.percentile(seen_err, 95):.0f} | "
              f"{np.median(unseen_err) if len(unseen_err) else float('nan'):.0f} |")
        if extra:
            print("  in view but called unseen:", ", ".join(f"{b}#{k} {n}" for b, k, n in extra[:12]))


if __name__ == "__main__":
    main()
