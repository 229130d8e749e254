"""Cleaning on synthetic captures written by ``synth`` (capture folders with a
``.truth`` folder of label images beside them), e.g. rooms and sensors of the synth
generator that core/clean.py was never tuned on.

For each capture: the background is fitted as reconstruct does (5 turntable frames
spread over the turn, the frame-0 tracker skeleton's vertical) and as the pipeline
does (the first 3 pose frames); every turntable frame is cleaned without a tracker
(frame 0 with its skeleton), every pose frame with its tracker skeleton. Prints per
capture the share of frames where cleaning kept the person and nothing else (>= 90%
of the body pixels, <= 2% of kept pixels not body; "edge-tolerant": not counting kept
pixels within 2 pixels of the body's outline, which a structured-light sensor's
correlation window fattens), the frames that raised NoPersonError, and CPU ms per
frame.

    PYTHONPATH=<src> python bench/bench_clean_captures.py CAPTURE [CAPTURE ...]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image
from scipy import ndimage

from depth_pose.core import clean as C
from depth_pose.core.capture import open_capture


def _label(truth: Path, seq: str, i: int) -> np.ndarray:
    with Image.open(truth / seq / f"label_{i:04d}.png") as img:
        return np.asarray(img)


def run(root: Path):
    cap = open_capture(root)
    truth = root.with_name(root.name + ".truth")
    intr = cap.intrinsics
    rows = {}
    for seq, frames in (("turntable", cap.turntable), ("poses", cap.poses)):
        if not frames:
            continue
        sk = [cap.skeleton(f).joints if f.skeleton is not None else None for f in frames]
        first = sk[0] if seq == "turntable" else next((s for s in sk if s is not None), None)
        # older versions of core.clean (run for comparison) take no vertical
        up = {"up": C.skeleton_up(first)} if hasattr(C, "skeleton_up") else {}
        if seq == "turntable":
            spread = np.linspace(0, len(frames) - 1, min(5, len(frames))).astype(int)
            bg = C.fit_background([cap.depth(frames[i]) for i in spread], intr, **up)
        else:
            bg = C.fit_background([cap.depth(f) for f in frames[:3]], intr, **up)
        ok, ok_edge, raised, times, fails = 0, 0, 0, [], []
        for k, f in enumerate(frames):
            depth = cap.depth(f)
            body = _label(truth, seq, k) == 1
            skel = sk[k] if (seq == "poses" or k == 0) else None
            t0 = time.process_time()
            try:
                mask = C.clean_frame(depth, intr, bg, skeleton=skel, surface=False).mask
            except C.NoPersonError as exc:
                mask = np.zeros_like(body)
                raised += 1
                fails.append(f"{seq} {k}: {exc}"[:160])
            times.append(time.process_time() - t0)
            kept = (mask & body).sum() / max(body.sum(), 1)
            extra = (mask & ~body).sum() / max(mask.sum(), 1)
            band = ndimage.binary_dilation(body, iterations=2)
            extra_far = (mask & ~band).sum() / max(mask.sum(), 1)
            good = kept >= 0.9 and extra <= 0.02
            ok += good
            ok_edge += kept >= 0.9 and extra_far <= 0.02
            if not good and mask.any():
                fails.append(f"{seq} {k}: kept {kept:.2f}, not body {extra:.2f} "
                             f"({extra_far:.2f} beyond 2 px of the body)")
        rows[seq] = (ok, ok_edge, len(frames), raised, 1000 * float(np.median(times)), fails)
    return rows


def main():
    total = {}
    for arg in sys.argv[1:]:
        rows = run(Path(arg))
        for seq, (ok, ok_edge, n, raised, ms, fails) in rows.items():
            total.setdefault(seq, [0, 0, 0])
            total[seq][0] += ok
            total[seq][1] += ok_edge
            total[seq][2] += n
            print(f"{Path(arg).name:36s} {seq:9s} ok {ok}/{n} edge-tolerant {ok_edge}/{n}  "
                  f"raised {raised}  {ms:5.1f} ms/frame", flush=True)
            for line in fails[:3]:
                print("     ", line)
    for seq, (ok, ok_edge, n) in total.items():
        print(f"{seq}: kept the person only in {ok}/{n} frames ({100 * ok / max(n, 1):.0f}%), "
              f"edge-tolerant {ok_edge}/{n} ({100 * ok_edge / max(n, 1):.0f}%)")


if __name__ == "__main__":
    main()
