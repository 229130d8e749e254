"""Benchmark of fusion in the rest pose (issue 15): a subject who moves while turning.

    .venv/bin/python bench/bench_sway.py --bodies dev_teen dev_m_elder --library tests/data/bodies
    .venv/bin/python bench/bench_sway.py --library /work/shared/bodies      # all eight

For each library body, two 90-frame turntables (Kinect v2 noise, seed per body): a
rigid turn and the issue-15 sway (core.synth.poses.ISSUE_15_SWAY: shoulders and elbows
+-4 deg, head +-5, torso +-2, 1 cm weight shift). Each is reconstructed with the
rest-pose pass forced on, which gives both models in one run: the rigid one it starts
from and the rest-pose one. Prints per capture the mean symmetric Chamfer distance of
both to the true body (exact point-to-surface, 50k samples), which the default
("auto") keeps, the pass's seconds, the measured drift per limb against the truth's
(same definition, canonical.limb_drift on the true joints), watertightness.
Captures are written once into --work and reused. Numbers, not pass/fail.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
import time
from dataclasses import replace
from pathlib import Path

CALIBRATION = ("dev_f_curvy", "dev_f_petite", "dev_f_tall_thin", "dev_m_lanky",
               "dev_m_short_heavy", "dev_m_tall_athletic")
HELD_OUT = ("dev_teen", "dev_m_elder")


def capture_for(work: Path, library: Path, body: str, kind: str, frames: int, seed: int) -> Path:
    from depth_pose.core import synth
    from depth_pose.core.synth.poses import ISSUE_15_SWAY

    path = work / f"{body}_{kind}_{frames}_s{seed}"
    if not (path.with_name(path.name + ".truth") / "truth.json").is_file():
        kw = {"sway_deg": 0.0} if kind == "rigid" else \
            {"sway": ISSUE_15_SWAY} if kind == "sway" else {}
        synth.write_synthetic_capture(path, seed=seed, turntable_frames=frames, pose_frames=0,
                                      body=library / f"{body}.npz", clean_depth=False,
                                      overwrite=True, **kw)
    return path


def aligned_chamfer(vertices, faces, truth) -> float:
    """Mean symmetric Chamfer (m) after the rigid motion that best fits the model onto
    the true body (point-to-plane ICP from where it is). A swaying subject's model sits
    where the subject stood in turntable frame 0, which the sway has moved (up to 2
    degrees of torso and 1 cm of shift): this is the error of the shape alone."""
    import open3d as o3d

    from depth_pose.core import geometry, reconstruct as R

    tm = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(truth.rest_vertices.astype(float)),
                                   o3d.utility.Vector3iVector(truth.faces))
    tgt = tm.sample_points_uniformly(60000)
    tgt.estimate_normals()
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(vertices))
    reg = o3d.pipelines.registration
    T = reg.registration_icp(src, tgt, 0.02, np.eye(4),
                             reg.TransformationEstimationPointToPlane()).transformation
    v = vertices @ T[:3, :3].T + T[:3, 3]
    return geometry.chamfer_distance(v, faces, truth.rest_vertices, truth.faces, n=50000)["chamfer"]


def run(path: Path, label: str) -> dict:
    import numpy as np

    from depth_pose.core import canonical as C
    from depth_pose.core import geometry, reconstruct as R
    from depth_pose.core import synth
    from depth_pose.core.capture import open_capture

    settings = R.ReconstructSettings(canonical=replace(C.CanonicalSettings(), mode="on"))
    capture = open_capture(path, require_poses=False)
    t0 = time.perf_counter()
    body = R.reconstruct_body(capture, settings)
    wall = time.perf_counter() - t0
    truth = synth.read_truth(path)
    rp = body.rest_pose
    rv, rf = rp.rigid
    d_rigid = geometry.chamfer_distance(rv, rf, truth.rest_vertices, truth.faces, n=50000)["chamfer"]
    d_rest = geometry.chamfer_distance(body.vertices, body.faces, truth.rest_vertices, truth.faces,
                                n=50000)["chamfer"]
    a_rigid = aligned_chamfer(rv, rf, truth)
    a_rest = aligned_chamfer(body.vertices, body.faces, truth)
    np.savez(path.with_name(path.name + "_models.npz"), rigid_v=rv, rigid_f=rf,
             rest_v=body.vertices, rest_f=body.faces)
    upper = max(rp.drift_mm[k] for k in C.SKIP_LIMBS)
    auto = "rest" if upper >= C.SKIP_DRIFT_MM else "rigid"
    back = np.array([(j - T[:3, 3]) @ T[:3, :3]
                     for T, j in zip(truth.turntable_transforms, truth.turntable_joints)])
    true_drift = C.limb_drift(back)
    s = body.report.seconds
    print(f"{label:<28} rigid {1000 * d_rigid:5.2f} rest-pose {1000 * d_rest:5.2f} mm (aligned "
          f"{1000 * a_rigid:5.2f} / {1000 * a_rest:5.2f}) | auto keeps "
          f"{auto:<5} ({1000 * (d_rest if auto == 'rest' else d_rigid):5.2f}) | rest-pose pass "
          f"{s['rest_pose']:5.1f} s of {wall:5.1f} | watertight {body.report.watertight} | "
          f"left out {len(rp.rejected)}", flush=True)
    print("    drift mm (measured / true): " + ", ".join(
        f"{k} {rp.drift_mm[k]:.0f}/{true_drift[k]:.0f}" for k in C.LIMBS), flush=True)
    return {"rigid": d_rigid, "rest": d_rest, "auto": auto}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--library", type=Path, required=True, help="folder of the body .npz files")
    ap.add_argument("--bodies", nargs="+", default=list(CALIBRATION + HELD_OUT))
    ap.add_argument("--kinds", nargs="+", default=["rigid", "sway"],
                    choices=["rigid", "sway", "mild"], help="mild: the default 1-degree sway")
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--work", type=Path, default=Path("/tmp/depth_pose_bench_sway"))
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    import open3d  # noqa: F401  (import once, outside the timings)

    for k, body in enumerate(args.bodies):
        seed = 100 + (CALIBRATION + HELD_OUT).index(body) if body in CALIBRATION + HELD_OUT else 100 + k
        for kind in args.kinds:
            path = capture_for(args.work, args.library, body, kind, args.frames, seed)
            run(path, f"{body} {kind}{' (held out)' if body in HELD_OUT else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
