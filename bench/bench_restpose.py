"""T- and A-pose rests on the body library: what posing the captured body by its own
weights does to the mesh, against anny's artist-skinned t_pose of the same body.

For each library body (``/work/shared/bodies``, or ``--bodies DIR``): the standard pose
(pose 0, the turntable A-pose) is the captured rest, with its TRUE joints and the
project's bone-heat weights (core.rig.compute_weights). core.restpose turns it to T and
to A. Reported:

* joints: worst change of any fitted frame's joints (20 random poses) -- 0 by design;
* volume: enclosed volume of the reposed mesh / the captured one (LBS loses volume where
  the shoulders turn; the mesh has small open seams, so this is approximate);
* vs anny T: median and 95th-percentile distance (mm) of every vertex to the same vertex
  of anny's own t_pose, after putting ShoulderCenter on ShoulderCenter; "arms" are the
  vertices whose heaviest joint is an arm joint. Anny's t_pose arms are within 4 degrees
  of level and its legs as in its standard pose, ours exactly level and straight, so part
  of the arm distance is that choice, not skinning; "aimed" repeats the construction
  with each limb segment aimed at anny's own t_pose joints, leaving the skinning (our 18
  bone-heat bones against anny's 163 artist-weighted ones) and the twist of the minimal
  rotations.

Nothing here is calibrated (the T/A angles are conventions); every body is reported,
dev_teen and dev_m_elder (held out elsewhere) included.

Measured (8 library bodies, bone-heat weights on the true joints):
  joints of 20 random poses: 0.000 um change on every body, T and A;
  volume T/captured 1.017-1.025, A/captured 1.001-1.004;
  T vs anny's t_pose, median/95th mm, all vertices 18.9-31.4 / 46.6-135.1, arm vertices
  33.0-93.1 / 63.7-170.5; aimed at anny's joints: all 5.3-20.3 / 47.0-89.0, arms
  29.5-49.3 / 62.1-127.6 (dev_teen 16.0/54.7, arms 36.0/75.1; dev_m_elder 18.0/51.8,
  arms 33.0/67.1).

Usage: PYTHONPATH=<src> .venv/bin/python bench/bench_restpose.py [--bodies DIR]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from depth_pose.core import restpose
from depth_pose.core import skeleton as sk
from depth_pose.core.rig import Rig, compute_weights

ARM_JOINTS = [sk.JOINT_INDEX[n] for n in sk.JOINT_NAMES
              if n.startswith(("Shoulder", "Elbow", "Wrist")) and n != "ShoulderCenter"]


def volume(v: np.ndarray, f: np.ndarray) -> float:
    """Signed enclosed volume (m^3) of a triangle mesh (divergence theorem)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def aimed_offset(rest: np.ndarray, target: np.ndarray) -> sk.Pose:
    """A rest offset that turns each limb segment of ``rest`` (18, 3) onto the direction
    of the same segment in ``target`` (18, 3), minimal rotations, hands and feet rigid
    with the forearm and shin: core.restpose's construction aimed at anny's own T."""
    from depth_pose.core.retarget import rotation_between

    J = sk.JOINT_INDEX
    world = np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1))
    for side in ("Left", "Right"):
        for a, b in (("Shoulder", "Elbow"), ("Elbow", "Wrist"), ("Hip", "Knee"),
                     ("Knee", "Ankle")):
            ja, jb = J[a + side], J[b + side]
            world[ja] = rotation_between(rest[jb] - rest[ja], target[jb] - target[ja])
        world[J["Wrist" + side]] = world[J["Elbow" + side]]
        world[J["Ankle" + side]] = world[J["Foot" + side]] = world[J["Knee" + side]]
    parents = np.array(sk.PARENTS)
    pw = world[np.where(parents < 0, 0, parents)]
    pw[sk.ROOT] = np.eye(3)
    return sk.Pose(np.einsum("jba,jbc->jac", pw, world), np.zeros(3))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=Path, default=Path("/work/shared/bodies"))
    args = ap.parse_args(argv)
    files = sorted(args.bodies.glob("*.npz"))
    if not files:
        print(f"no bodies in {args.bodies}", file=sys.stderr)
        return 1
    rng = np.random.default_rng(0)
    print(f"{'body':22s} {'mode':4s} {'joints um':>9s} {'volume':>7s} "
          f"{'all med/95 mm':>14s} {'arms med/95 mm':>15s} {'s':>5s}")
    for path in files:
        d = np.load(path)
        names = list(d["pose_names"])
        faces = d["faces"].astype(np.int64)
        v0 = d["vertices"][0].astype(np.float64)
        j0 = d["joints"][0].astype(np.float64)
        t0 = time.perf_counter()
        w = compute_weights(v0, faces, j0)
        rig = Rig(v0, faces, j0, w)
        seconds = time.perf_counter() - t0
        dominant = np.asarray(w.argmax(axis=1)).ravel()
        arms = np.isin(dominant, ARM_JOINTS)
        true_t = d["vertices"][names.index("t_pose")].astype(np.float64)
        true_t_root = d["joints"][names.index("t_pose")][sk.ROOT].astype(np.float64)
        for mode in ("t", "a"):
            new, offset = restpose.repose_rig(rig, mode)
            worst = 0.0
            for _ in range(20):
                q = rng.normal(size=(sk.NUM_JOINTS, 4))
                q /= np.linalg.norm(q, axis=1, keepdims=True)
                from depth_pose.core.armature import matrices_from_quaternions
                pose = sk.Pose(matrices_from_quaternions(q), rng.normal(scale=0.1, size=3))
                a, _ = sk.forward_kinematics(j0, pose)
                b, _ = sk.forward_kinematics(new.rest_joints,
                                             restpose.convert_pose(pose, offset, j0))
                worst = max(worst, float(np.abs(a - b).max()))
            ratio = volume(new.rest_vertices, faces) / volume(v0, faces)
            line = f"{path.stem:22s} {mode:4s} {worst * 1e6:9.3f} {ratio:7.3f} "
            if mode == "t":
                dist = 1000 * np.linalg.norm((new.rest_vertices - new.rest_joints[sk.ROOT])
                                             - (true_t - true_t_root), axis=1)
                line += (f"{np.median(dist):6.1f}/{np.percentile(dist, 95):6.1f} "
                         f"{np.median(dist[arms]):7.1f}/{np.percentile(dist[arms], 95):6.1f}")
                # the same construction aimed at anny's T joints: what is left is skinning
                aim = aimed_offset(j0, d["joints"][names.index("t_pose")].astype(np.float64))
                posed = rig.posed_vertices(aim)
                root = sk.forward_kinematics(j0, aim)[0][sk.ROOT]
                dist = 1000 * np.linalg.norm((posed - root) - (true_t - true_t_root), axis=1)
                line += (f" | aimed {np.median(dist):5.1f}/{np.percentile(dist, 95):6.1f} "
                         f"arms {np.median(dist[arms]):5.1f}/{np.percentile(dist[arms], 95):6.1f}")
            else:
                line += f"{'-':>14s} {'-':>15s}"
            print(line + f" {seconds:5.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
