"""Feet on the floor and lost frames on depth videos of library bodies: plain fit,
``--smooth 5``, ``--smooth 5 --feet``, against the truth.

Each case is a synthetic depth video (core.synth, ``motion=`` on a library body: 16
turntable frames + 60 pose frames at 30 fps, room and camera of the seed). The
sequence is fitted once with ``--smooth 5`` (pipeline.fit_sequence: warm starts, the
guarded motion cleaning) and cached; ``--feet`` then runs on the cleaned poses with
the floor found by the pose frames' cleaning (pipeline.pose_background), exactly the
call fit_sequence makes (core.feet.plant_feet). Metrics against the TRUE joints
(core.temporal): MPJPE (mm), acceleration error (mm/frame^2), foot sliding (mm/frame
over the frames the true foot is planted), and the planted feet's floor error.

Held out (reported; never used to choose a constant): dev_teen and dev_m_elder
(tests/data/bodies) x march, wave, squat. Calibration (core.feet's constants): the six
other library bodies of /work/shared/bodies, one motion each (``--calibrate``).
``--rig true``: the true rest mesh and joints with bone-heat weights;
``--rig pipeline``: reconstruct the turntable and build the rig as ``fit`` does.

Measured (shared 2-core machine, final constants), mean over the 6 held-out videos,
MPJPE mm / acceleration error mm/frame^2 / foot sliding mm/frame:
  --rig true:      plain 15.86/13.58/9.60, --smooth 5 13.62/2.07/3.81,
                   --smooth 5 --feet 13.28/1.82/0.48 (contact precision 1.00, recall 0.95)
  --rig pipeline:  plain 22.34/14.00/10.12, --smooth 5 20.58/2.49/4.40,
                   --smooth 5 --feet 20.06/2.18/0.81 (precision 1.00, recall 0.93)
  calibration (6 videos): true rig --smooth 5 13.41/2.26/3.56 -> --feet 11.64/2.14/0.49,
  pipeline rig 23.65/1.94/3.22 -> 21.96/2.05/0.97 (contact precision 1.00 both)
  --lobo (true rig, 12 videos): precision 1.00, recall 0.93, --feet 12.73/1.98/0.54

Usage: PYTHONPATH=<src> .venv/bin/python bench/bench_feet.py [--rig true|pipeline]
       [--calibrate | --lobo] [--cases body:motion:seed,...] [--cache DIR] [--fit-only]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fit import _Collector, pipeline_rig, true_rig  # noqa: E402

from depth_pose.core import feet, synth, temporal  # noqa: E402
from depth_pose.core import skeleton as sk  # noqa: E402
from depth_pose.core.capture import open_capture  # noqa: E402
from depth_pose.core.fit import FitSettings  # noqa: E402
from depth_pose.core.pipeline import PipelineSettings, fit_sequence, pose_background  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TEST_BODIES = ROOT / "tests" / "data" / "bodies"
LIBRARY = Path("/work/shared/bodies")          # bench only: never needed at run time
HELD_OUT = [("dev_teen", m, 201) for m in ("march", "wave", "squat")] + \
    [("dev_m_elder", m, 202) for m in ("march", "wave", "squat")]
CALIBRATION = [("dev_f_curvy", "march", 101), ("dev_f_petite", "squat", 102),
               ("dev_f_tall_thin", "wave", 103), ("dev_m_lanky", "march", 104),
               ("dev_m_short_heavy", "squat", 105), ("dev_m_tall_athletic", "march", 106)]


def body_file(name: str) -> Path:
    held = TEST_BODIES / f"{name}.npz"
    return held if held.is_file() else LIBRARY / f"{name}.npz"


def ensure_capture(cache: Path, body: str, motion: str, seed: int, frames: int) -> Path:
    out = cache / f"{body}_{motion}_s{seed}_f{frames}"
    if not (out.with_name(out.name + ".truth") / "truth.json").is_file():
        t = time.perf_counter()
        synth.write_synthetic_capture(out, seed=seed, turntable_frames=16, pose_frames=frames,
                                      motion=motion, body=body_file(body), overwrite=True)
        print(f"  wrote {out.name} in {time.perf_counter() - t:.0f} s", flush=True)
    return out


def _stack_poses(poses):
    rot = np.stack([p.rotations if p is not None else np.full((18, 3, 3), np.nan) for p in poses])
    trans = np.stack([p.root_translation if p is not None else np.full(3, np.nan) for p in poses])
    return rot, trans


def fitted_case(cache: Path, body: str, motion: str, seed: int, frames: int, rig_mode: str,
                smooth: float = 5.0) -> dict:
    """Fit the video once (cached) as ``fit --smooth`` does; keep the plain and cleaned
    poses, the rig, the cleaning's floor, the tracker and the truth."""
    out = ensure_capture(cache, body, motion, seed, frames)
    store = cache / f"{out.name}_{rig_mode}_smooth{smooth:g}.npz"
    if store.is_file():
        return dict(np.load(store, allow_pickle=False))
    capture = open_capture(out)
    truth = synth.read_truth(out.with_name(out.name + ".truth"))
    rig = true_rig(truth) if rig_mode == "true" else pipeline_rig(capture)
    background = pose_background(capture)
    collector = _Collector()

    class PlainPoses:
        poses = {}

        def add(self, index, pose):
            self.poses[index] = pose

    state = PlainPoses()
    t0 = time.perf_counter()
    cleaned = fit_sequence(capture, rig, background,
                           PipelineSettings(fit=FitSettings(), smooth=smooth,
                                            write_completed=False), collector, state=state)
    total = time.perf_counter() - t0
    plain = [state.poses.get(fr.index) for fr in capture.poses]
    n = len(plain)
    entries = collector.frames[:n]
    seconds = sum(e.seconds or 0.0 for e in entries) / n
    rot, trans = _stack_poses(plain)
    crot, ctrans = _stack_poses([f.pose if f is not None else None for f in cleaned])
    nan = np.full((sk.NUM_JOINTS, 3), np.nan)
    tracker = np.stack([capture.skeleton(fr).joints if fr.skeleton is not None else nan
                        for fr in capture.poses])
    w = sp.csr_matrix(rig.weights)
    data = dict(rotations=rot, translations=trans, clean_rotations=crot,
                clean_translations=ctrans, rest_joints=rig.rest_joints,
                rest_vertices=rig.rest_vertices, w_data=w.data, w_indices=w.indices,
                w_indptr=w.indptr, w_shape=np.array(w.shape),
                rmse=np.array([e.rmse_m if e.rmse_m is not None else np.nan for e in entries]),
                floor_fit=np.asarray(background.floor_plane, float),
                tracker=tracker, truth=truth.pose_joints,
                floor=np.asarray(truth.info["floor_plane"], float), seconds=seconds,
                total_seconds=total, fps=capture.intrinsics.fps)
    np.savez(store, **data)
    print(f"  fitted {out.name} ({rig_mode} rig) in {total:.0f} s", flush=True)
    return data


def case_weights(d):
    return sp.csr_matrix((d["w_data"], d["w_indices"], d["w_indptr"]), shape=tuple(d["w_shape"]))


def joints_of(rest, rot, trans):
    return np.stack([sk.forward_kinematics(rest, sk.Pose(r, t))[0] for r, t in zip(rot, trans)])


def feet_joints(d, **kw):
    """The --feet pass (core.feet.plant_feet) on the case's cleaned poses."""
    poses = [sk.Pose(r, t) for r, t in zip(d["clean_rotations"], d["clean_translations"])]
    res = feet.plant_feet(poses, d["rest_joints"], d["rest_vertices"], case_weights(d),
                          d["floor_fit"], float(d["fps"]), **kw)
    return joints_of(d["rest_joints"], *_stack_poses(res.poses)), res


def metrics(est, d):
    t = d["truth"]
    return (temporal.mpjpe(est, t), temporal.acceleration_error(est, t),
            temporal.foot_sliding(est, t, d["floor"]))


def contact_scores(res, d):
    """Detected contact against the truth's (temporal.contact_frames): precision, recall."""
    true = temporal.contact_frames(d["truth"], d["floor"])             # (P-1, 2)
    det = res.contact[1:] & res.contact[:-1]
    tp = (det & true).sum()
    return tp / max(det.sum(), 1), tp / max(true.sum(), 1)


def planted_height_error(est, d, res):
    """Mean |est - true| foot-joint height (mm) over the frames detected in contact."""
    n, off = d["floor"][:3], d["floor"][3]
    idx = [sk.JOINT_INDEX["FootLeft"], sk.JOINT_INDEX["FootRight"]]
    he = est[:, idx] @ n + off
    ht = d["truth"][:, idx] @ n + off
    c = res.contact
    return float(1000 * np.abs(he - ht)[c].mean()) if c.any() else float("nan")


def contact_samples(d):
    """Per frame and foot of a case: the cleaned fit's lowest sole height (m) and speed
    (m/s) as core.feet measures them, and whether the true foot is planted."""
    _, res = feet_joints(d)
    sm = joints_of(d["rest_joints"], d["clean_rotations"], d["clean_translations"])
    tc = temporal.contact_frames(d["truth"], d["floor"])
    planted = np.zeros((len(sm), 2), bool)
    planted[1:] |= tc
    planted[:-1] |= tc
    fps = float(d["fps"])
    rows = []
    for leg, (_, _, ankle, foot) in enumerate(feet.LEGS):
        step = np.linalg.norm(np.diff(sm[:, [ankle, foot]], axis=0), axis=-1).max(axis=1) * fps
        speed = np.r_[step[0], np.fmax(step[:-1], step[1:]), step[-1]]
        rows.append((res.sole_height[:, leg], speed, planted[:, leg]))
    return [np.concatenate(x) for x in zip(*rows)]


def leave_one_body_out(data):
    """Choose CONTACT_SPEED and CONTACT_BAND on all bodies but one (the largest recall
    with precision >= 0.99 over a grid), measure the left-out body's contact and the
    --feet pass with them. Prints one row per body and the mean."""
    bodies = sorted({c[0] for c in data})
    samples = {c: contact_samples(d) for c, d in data.items()}
    speeds, bands = (0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5), (0.02, 0.03, 0.04, 0.05)
    print(f"{'left out':22}{'speed':>7}{'band':>6}{'prec':>7}{'recall':>7}"
          f"{'MPJPE':>8}{'acc.err':>8}{'slide':>7}   (smooth5+feet; smooth5 MPJPE/acc/slide)")
    rows = []
    saved = feet.CONTACT_SPEED, feet.CONTACT_BAND
    try:
        for b in bodies:
            train = [samples[c] for c in data if c[0] != b]
            h, v, t = (np.concatenate(x) for x in zip(*train))
            best = None
            for sp_ in speeds:
                for band in bands:
                    det = (h < band) & (v < sp_)
                    prec = (det & t).sum() / max(det.sum(), 1)
                    rec = (det & t).sum() / max(t.sum(), 1)
                    if prec >= 0.99 and (best is None or rec > best[0]):
                        best = (rec, sp_, band)
            feet.CONTACT_SPEED, feet.CONTACT_BAND = best[1], best[2]
            for c, d in data.items():
                if c[0] != b:
                    continue
                fj, res = feet_joints(d)
                p_, r_ = contact_scores(res, d)
                sm = joints_of(d["rest_joints"], d["clean_rotations"], d["clean_translations"])
                m, m0 = metrics(fj, d), metrics(sm, d)
                rows.append((p_, r_) + m + m0)
                print(f"{b + ':' + c[1]:22}{best[1]:7.2f}{best[2]:6.2f}{p_:7.2f}{r_:7.2f}"
                      + "".join(f"{x:8.2f}" for x in m) + "   " + "/".join(f"{x:.2f}" for x in m0))
    finally:
        feet.CONTACT_SPEED, feet.CONTACT_BAND = saved
    r = np.nanmean(rows, axis=0)
    print(f"{'mean':22}{'':13}{r[0]:7.2f}{r[1]:7.2f}" + "".join(f"{x:8.2f}" for x in r[2:5])
          + "   " + "/".join(f"{x:.2f}" for x in r[5:]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", choices=("true", "pipeline"), default="true")
    ap.add_argument("--cases", default=None, help="body:motion:seed,... (default: held out)")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--calibrate", action="store_true")
    ap.add_argument("--fit-only", action="store_true", help="fill the cache and stop")
    ap.add_argument("--lobo", action="store_true",
                    help="leave one body out over all eight bodies (true rig): the contact "
                         "thresholds chosen on seven, measured on the eighth")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/depth_pose_bench_feet"))
    args = ap.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    cases = CALIBRATION if args.calibrate else HELD_OUT
    if args.lobo:
        cases = CALIBRATION + HELD_OUT
    if args.cases:
        cases = [(c.split(":")[0], c.split(":")[1], int(c.split(":")[2]))
                 for c in args.cases.split(",")]
    data = {c: fitted_case(args.cache, *c, args.frames, args.rig) for c in cases}
    if args.fit_only:
        return
    if args.lobo:
        leave_one_body_out(data)
        return
    print(f"rig: {args.rig}; {args.frames} frames at 30 fps; "
          f"{'calibration' if args.calibrate else 'held-out'} cases")
    print(f"{'case':24}{'':16}{'MPJPE':>8}{'acc.err':>9}{'slide':>8}   "
          "(mm, mm/frame^2, mm/frame)")
    rows = {k: [] for k in ("tracker", "plain", "smooth5", "smooth5+feet")}
    extra = []
    for (body, motion, seed), d in data.items():
        rest = d["rest_joints"]
        fj, res = feet_joints(d)
        cols = {"tracker": d["tracker"], "plain": joints_of(rest, d["rotations"], d["translations"]),
                "smooth5": joints_of(rest, d["clean_rotations"], d["clean_translations"]),
                "smooth5+feet": fj}
        true_acc = 1000 * np.linalg.norm(temporal.acceleration(d["truth"]), axis=-1).mean()
        for k, est in cols.items():
            m = metrics(est, d)
            rows[k].append(m)
            note = ""
            if k == "plain":
                note = f"  true acc {true_acc:.2f}; fit {float(d['seconds']):.2f} s/frame"
            if k == "smooth5+feet":
                p, r = contact_scores(res, d)
                he = planted_height_error(est, d, res)
                bl = np.abs(sk.bone_lengths(est) - sk.bone_lengths(cols["smooth5"])).max()
                note = (f"  contact precision {p:.2f} recall {r:.2f}, spans {len(res.spans)}, "
                        f"planted height err {he:.1f} mm, max bone change {bl:.1e} m")
                extra.append((p, r, he))
            print(f"{body + ':' + motion + ':' + str(seed):24}{k:16}"
                  + "".join(f"{v:8.2f} " for v in m) + note)
    print("mean over cases")
    for k, r in rows.items():
        print(f"{'':24}{k:16}" + "".join(f"{v:8.2f} " for v in np.nanmean(r, axis=0)))
    e = np.nanmean(extra, axis=0)
    print(f"contact precision {e[0]:.2f}, recall {e[1]:.2f}, planted height err {e[2]:.1f} mm")


if __name__ == "__main__":
    main()
