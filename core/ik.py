"""Inverse kinematics: the articulated pose whose joints best match target joints.

Used for the fit's starts (a tracker skeleton fitted by position), its limb restarts,
and the paper solver's articulated pose nearest its free joints.
"""
from __future__ import annotations

import numpy as np

from . import articulated as art
from . import skeleton as sk

#: Tolerance of an inverse kinematics that makes a start for the fit (the tracker's
#: skeleton, a limb restart): stop when a step lowers the cost (about 18 joints x
#: (30 mm)^2 against a tracker's skeleton, whose bones are not the rig's) by less than
#: this fraction, 0.3 mm of joint motion, far below what the fit then moves (1e-6 takes
#: 1.5-3x the iterations for micrometres).
START_TOLERANCE = 1e-4

#: Torso joints that place the root (Kabsch) before the chains are fitted.
TORSO = ("ShoulderCenter", "Spine", "HipCenter", "ShoulderLeft", "ShoulderRight", "HipLeft",
         "HipRight", "Head")


def pose_from_joints(rest_joints: np.ndarray, target_joints: np.ndarray,
                     iterations: int = 40, regularise: float = 1e-3,
                     tolerance: float = 1e-6) -> sk.Pose:
    """The rig pose whose joints best match target joints (18, 3) m (NaN = absent).

    Fits positions, not just bone directions, so errors do not add up along chains:
    Kabsch on the torso joints for the root, then damped Gauss-Newton on all joints.
    ``regularise`` (m^2 per rad^2) adds that times the squared local rotations (root
    excepted): what the joints do not determine (a bone's twist, the pelvis turned
    about the hip line with the thighs turned back) stays near rest instead of
    drifting; it costs 2-4 mm on exact targets (0 turns it off). Joints that move no
    joint (the leaves' own rotations) stay at rest. tolerance: stop when a step lowers the cost by less than this fraction (1e-6:
    sub-micrometre changes).
    """
    rest = np.asarray(rest_joints, dtype=np.float64)
    valid = np.all(np.isfinite(target_joints), axis=1)
    if valid.sum() < 3:
        raise ValueError("need at least 3 finite target joints")
    use = [j for j in (sk.JOINT_INDEX[n] for n in TORSO) if valid[j]]
    if len(use) < 3:
        use = list(np.nonzero(valid)[0])
    rot, _ = kabsch(rest[use], target_joints[use])
    root = sk.ROOT
    rotations = np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1))
    rotations[root] = rot
    centre_rest, centre_target = rest[use].mean(0), target_joints[use].mean(0)
    translation = centre_target - rot @ centre_rest - (rest[root] - rot @ rest[root])
    pose = sk.Pose(rotations, translation)
    w = valid.astype(np.float64)
    t = np.where(valid[:, None], target_joints, 0.0)

    reg = np.full(sk.NUM_JOINTS, float(regularise))
    reg[root] = 0.0                                  # the root is placed by the torso
    identity = sk.Pose.identity()

    def cost(p):
        joints, world = sk.forward_kinematics(rest, p)
        dev = art.rotation_deviation(p, identity, world) if regularise > 0 \
            else np.zeros((sk.NUM_JOINTS, 3))
        return float((((joints - t) * w[:, None]) ** 2).sum() + (reg[:, None] * dev ** 2).sum()), \
            joints, dev, world

    current, joints, dev, world = cost(pose)
    reg_diag = np.concatenate((np.repeat(reg, 3), np.zeros(3)))
    damping = 1e-3
    for _ in range(iterations):      # Levenberg-Marquardt: a step must lower the cost
        jac = (art.joint_jacobian(joints) * w[:, None, None]).reshape(-1, art.NUM_PARAMS)  # (54, 57)
        r = ((joints - t) * w[:, None]).ravel()
        h = jac.T @ jac + np.diag(reg_diag)
        g = jac.T @ r + np.concatenate(((reg[:, None] * dev).ravel(), np.zeros(3)))
        delta = -art.solve_pd(h + np.diag(damping * np.diag(h) + 1e-9), g)
        candidate = art.apply_update(pose, rest, delta, world)
        new, new_joints, new_dev, new_world = cost(candidate)
        if new < current:
            pose, joints, dev, world = candidate, new_joints, new_dev, new_world
            converged = current - new < tolerance * current + 1e-12
            current = new
            damping = max(damping / 3, 1e-7)
            if converged:
                break
        else:
            damping *= 10
            if damping > 1e6:
                break
    return pose


def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R and translation t minimising |R source + t - target|^2, (K, 3) each."""
    cs, ct = source.mean(0), target.mean(0)
    u, _, vt = np.linalg.svd((source - cs).T @ (target - ct))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, ct - r @ cs
