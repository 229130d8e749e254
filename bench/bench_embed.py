"""Benchmark: skeleton embedding (core/embed.py) on the body library's real anatomy.

Per library body: the error (mm) of every joint, mean and max, on the true
standard-pose mesh and on a proxy-reconstructed mesh (core/body_library.py), with the
constants of core/embed.py's CALIBRATION (fitted on the six bodies other than dev_teen
and dev_m_elder, which are held out); then leave-one-body-out: the coefficients refit
on the other seven bodies' true meshes and tested on the eighth (true and proxy mesh).
Seconds per embedding.

Run:   PYTHONPATH=<src> .venv/bin/python bench/bench_embed.py [--bodies DIR] [--no-proxy]
Refit: ... bench/bench_embed.py --calibrate   (prints the coefficients to paste into
       CALIBRATION, fitted on the six calibration bodies' true meshes)
"""
from __future__ import annotations

import argparse
import glob
import os
import time

import numpy as np

HELD_OUT = ("dev_teen", "dev_m_elder")


def _errors(ms, truth, C):
    from depth_pose.core import embed as E
    return np.linalg.norm(E._place(ms, C, True, {}) - truth, axis=1) * 1e3


def _line(name, e, extra=""):
    from depth_pose.core import skeleton as sk
    k = int(np.argmax(e))
    return (f"{name:20s} mean {e.mean():5.1f} max {e.max():5.1f} {sk.JOINT_NAMES[k]:14s}"
            f"{extra}")


def main():
    from depth_pose.core import embed as E
    from depth_pose.core import skeleton as sk
    from depth_pose.core.body_library import load_body, proxy_reconstruction

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", default="/work/shared/bodies")
    ap.add_argument("--calibrate", action="store_true")
    ap.add_argument("--no-proxy", action="store_true")
    a = ap.parse_args()
    paths = sorted(glob.glob(os.path.join(a.bodies, "*.npz")))
    if not paths:
        raise SystemExit(f"no .npz bodies in {a.bodies}")
    true, proxy, secs = {}, {}, {}
    for p in paths:
        name = os.path.basename(p)[:-4]
        v, f, jt = load_body(p)
        t = time.perf_counter()
        E.embed_skeleton(v, f)
        secs[name] = time.perf_counter() - t
        frame, ms, notes, _, _ = E.measure_body(v, f)
        true[name] = (ms, frame.to_body(jt))
        if not a.no_proxy:
            t = time.perf_counter()
            pv, pf = proxy_reconstruction(v, f)
            tp = time.perf_counter() - t
            frame, ms, pnotes, _, _ = E.measure_body(pv, pf)
            proxy[name] = (ms, frame.to_body(jt))
            print(f"{name}: {len(v)} vertices, embed {secs[name]:.2f} s; proxy "
                  f"{len(pv)} vertices ({tp:.1f} s to make); notes {notes + pnotes}")
        else:
            print(f"{name}: {len(v)} vertices, embed {secs[name]:.2f} s; notes {notes}")
    cal = [n for n in true if n not in HELD_OUT]
    if a.calibrate:
        if len(cal) < 4:
            raise SystemExit(f"--calibrate needs at least 4 bodies besides {HELD_OUT}")
        C = E.fit_calibration([true[n] for n in cal])
        print(f"coefficients fitted on the true meshes of {', '.join(cal)} "
              f"({time.strftime('%Y-%m-%d')}):")
        for k, x in C.items():
            print(f'    "{k}": {x:.4f},')
    else:
        C = E.CALIBRATION
    source = (f"refit on {len(cal)} bodies" if a.calibrate else
              "CALIBRATION (fitted on the six library bodies other than " + ", ".join(HELD_OUT)
              + ")")
    short = " ".join(f"{n[:7]:>7s}" for n in sk.JOINT_NAMES)
    for label, data in (("true mesh", true), ("proxy-reconstructed mesh", proxy)):
        if not data:
            continue
        print(f"\n== {label}, constants: {source}; per joint (mm):")
        print(f"{'':20s} {'':36s}{short}")
        for group, names in (("calibration bodies", cal),
                             ("held out", [n for n in data if n not in cal])):
            print(f"-- {group}")
            for n in names:
                e = _errors(*data[n], C)
                print(_line(n, e, " " + " ".join(f"{x:7.0f}" for x in e)))
    print(f"\nseconds per embedding (true mesh): mean {np.mean(list(secs.values())):.2f}, "
          f"max {max(secs.values()):.2f}")
    if len(true) < 4:
        print("\n(leave-one-body-out needs at least 4 bodies; skipped)")
        return
    print("\n== leave-one-body-out: refit on the other bodies' true meshes, test on this one")
    for n in true:
        Cn = E.fit_calibration([true[m] for m in true if m != n], start=C)
        e = _errors(*true[n], Cn)
        extra = ""
        if n in proxy:
            ep = _errors(*proxy[n], Cn)
            extra = f"   proxy: mean {ep.mean():5.1f} max {ep.max():5.1f} " \
                    f"{sk.JOINT_NAMES[int(np.argmax(ep))]}"
        print(_line(n, e, extra))


if __name__ == "__main__":
    main()
