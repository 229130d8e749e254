"""The paper's solver: free per-joint rigid transforms by weighted Procrustes.

Block coordinate descent over the 18 joints (paper equations 5-11, as corrected in
DESIGN.md after Le and Deng 2012): with all joints but j fixed,
``q_i = u_i - sum_{k != j} w_ik (R_k v_i + T_k)`` and

    min_{R, T} sum_i c_i |q_i - w_ij (R v_i + T)|^2

is solved in closed form (``c_i`` the correspondence weight of model point i):
``p* = sum c w^2 v / sum c w^2``, ``q* = sum c w q / sum c w^2``,
``S = sum c w (v - p*)(q - w q*)^T = U S V^T``, ``R = V diag(1, 1, det(V U^T)) U^T``,
``T = q* - R p*``. No step can raise the objective for fixed correspondences.
The transforms are free, so bones may stretch or drift apart.
"""
from __future__ import annotations

import time

import numpy as np

from . import correspond
from . import skeleton as sk
from .fitmodel import FrameFit, energy
from .ik import pose_from_joints


def weighted_procrustes(v: np.ndarray, q: np.ndarray, w: np.ndarray, c: np.ndarray,
                        min_points: float = 8.0) -> tuple[np.ndarray, np.ndarray] | None:
    """R (3, 3), T (3,) minimising sum c |q - w (R v + T)|^2; None if unconstrained.

    v, q: (K, 3) m; w: (K,) skinning weight of this joint; c: (K,) correspondence weight.
    A part seen by fewer than ``min_points`` effective points (Kish's effective sample
    size of the weights c w^2) keeps its transform: a rigid fit to a handful of points
    sends it anywhere.
    """
    cw2 = c * w * w
    total = cw2.sum()
    if total < 1e-9 or len(v) < 3 or total ** 2 / max((cw2 ** 2).sum(), 1e-30) < min_points:
        return None
    p_star = (cw2[:, None] * v).sum(0) / total
    q_star = ((c * w)[:, None] * q).sum(0) / total
    p_t = v - p_star
    q_t = q - w[:, None] * q_star
    s = (p_t * (c * w)[:, None]).T @ q_t
    u, _, vt = np.linalg.svd(s)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, q_star - r @ p_star


def procrustes_sweep(rest: np.ndarray, weights: np.ndarray, targets: np.ndarray, c: np.ndarray,
                     rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One pass over all joints, each updated with the others fixed.

    rest: (M, 3) rest positions; weights: (M, 18) dense LBS weights; targets (M, 3);
    c (M,) correspondence weights; rot (18, 3, 3), trans (18, 3). Returns new R, T.
    """
    rot, trans = rot.copy(), trans.copy()
    per_joint = np.einsum("jab,mb->jma", rot, rest) + trans[:, None]       # (18, M, 3)
    blended = np.einsum("mj,jma->ma", weights, per_joint)
    for j in range(sk.NUM_JOINTS):
        on = weights[:, j] > 1e-6
        if not on.any():
            continue
        w = weights[on, j]
        q = targets[on] - blended[on] + w[:, None] * per_joint[j, on]
        solved = weighted_procrustes(rest[on], q, w, c[on])
        if solved is None:
            continue
        rot[j], trans[j] = solved
        new = rest[on] @ rot[j].T + trans[j]
        blended[on] += w[:, None] * (new - per_joint[j, on])
        per_joint[j, on] = new
    return rot, trans


def free_joint_positions(rest_joints: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """Joints (18, 3) m under free per-joint transforms: the mean of where joint j's own
    transform and its parent's take its rest position (the root: its own)."""
    own = np.einsum("jab,jb->ja", rot, rest_joints) + trans
    parents = np.array(sk.PARENTS)
    parents[sk.ROOT] = sk.ROOT
    by_parent = np.einsum("jab,jb->ja", rot[parents], rest_joints) + trans[parents]
    return 0.5 * (own + by_parent)


def fit_free_transforms(model, data: np.ndarray, init_pose: sk.Pose, intrinsics, settings,
                        t0: float, cancel=None):
    """The paper solver's frame fit; returns a ``FrameFit`` (see fit.fit_frame).

    model: a fitmodel.FitModel; data: the frame's data sample (N, 3) m. E(b) here is
    the data term alone (no free-space term), so ``energies`` are also its data terms.
    A fitted joint is where its own transform and its parent's put it, averaged (the
    two should agree at the joint; the root has only its own); ``pose`` is the
    articulated pose nearest those joints (what an armature can hold).
    """
    rest_joints = model.rig.rest_joints
    rot, trans = sk.skinning_transforms(rest_joints, init_pose)
    start = energy(model, (rot, trans), data, intrinsics, settings)
    verts, vis = start.verts, start.visible
    energies = [start.total]
    sigma = settings.sigma_start
    converged, notes, iterations = False, [], 0
    for iterations in range(1, settings.max_iterations + 1):
        if cancel is not None and cancel():
            notes.append("cancelled")
            break
        sample_vis = vis[model.sample]
        idx = model.sample[sample_vis]
        if len(idx) < 10:
            break
        y = verts[idx]
        if settings.correspondences == "cpd":
            tg = correspond.cpd_targets(y, data, sigma, settings.outlier_weight)
        else:
            tg = correspond.nearest_targets(y, data, max(3 * sigma, 0.03))
        new_rot, new_trans = procrustes_sweep(model.sample_rest[sample_vis],
                                              model.sample_weights[sample_vis],
                                              tg.targets, tg.weights, rot, trans)
        trial = energy(model, (new_rot, new_trans), data, intrinsics, settings)
        accepted = trial.total <= energies[-1]
        if accepted:
            gain = (energies[-1] - trial.total) / max(energies[-1], 1e-12)
            rot, trans, verts, vis = new_rot, new_trans, trial.verts, trial.visible
        else:
            gain = 0.0
        energies.append(trial.total if accepted else energies[-1])
        if sigma <= settings.sigma_end * 1.0001 and gain < settings.tolerance:
            converged = True
            break
        sigma = max(sigma * settings.sigma_decay, settings.sigma_end)
    joints = free_joint_positions(rest_joints, rot, trans)
    init_joints, _ = sk.forward_kinematics(rest_joints, init_pose)
    stretch = np.abs(sk.bone_lengths(joints) - sk.bone_lengths(rest_joints)).max()
    if stretch > 0.01:
        notes.append(f"free transforms changed a bone length by {stretch * 1000:.0f} mm")
    return FrameFit(pose=pose_from_joints(rest_joints, joints), joints=joints, init_pose=init_pose,
                    init_joints=init_joints, energies=tuple(energies), iterations=iterations,
                    converged=converged, seconds=time.perf_counter() - t0, notes=tuple(notes),
                    free_transforms=(rot, trans), data_energies=tuple(energies))
