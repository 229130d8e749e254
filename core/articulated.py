"""Articulated pose updates and their Jacobians, for Gauss-Newton fitting.

A pose update is ``delta`` (57,) = 18 small rotations (rotation vectors, world/camera
axes, each about its joint's current posed position, turning that joint's subtree)
followed by the root translation (3,), metres. To first order a point ``x`` bound
with LBS weights ``w`` moves by

    dx = sum_k omega_k x (s_k - c_k p_k) + dt,   s_k = sum_{i in sub(k)} w_i x_i,  c_k = sum_{i in sub(k)} w_i

where ``x_i`` is the point moved rigidly by joint i. Bone lengths never change.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.spatial.transform import Rotation

from . import skeleton as sk

NUM_PARAMS = 3 * sk.NUM_JOINTS + 3

#: SUBTREE[k, i] = 1 when joint i is k or a descendant of k.
SUBTREE = np.zeros((sk.NUM_JOINTS, sk.NUM_JOINTS))
for _i in range(sk.NUM_JOINTS):
    _a = _i
    while _a >= 0:
        SUBTREE[_a, _i] = 1.0
        _a = sk.PARENTS[_a]
#: STRICT_ANCESTOR[i, k] = 1 when k is a proper ancestor of joint i.
STRICT_ANCESTOR = SUBTREE.T - np.eye(sk.NUM_JOINTS)


def apply_update(pose: sk.Pose, rest_joints: np.ndarray, delta: np.ndarray,
                 world: np.ndarray | None = None) -> sk.Pose:
    """The pose after a step ``delta`` (57,) (see module docstring). world: the pose's
    world rotations (18, 3, 3) if the caller has them (sk.forward_kinematics)."""
    if world is None:
        _, world = sk.forward_kinematics(rest_joints, pose)
    omega = delta[:-3].reshape(sk.NUM_JOINTS, 3)
    step = Rotation.from_rotvec(omega).as_matrix()             # (18, 3, 3) world-axis rotations
    parent_world = world[np.maximum(np.array(sk.PARENTS), 0)]
    parent_world[sk.ROOT] = np.eye(3)
    # local'_k = Rw_parent^T E_k Rw_parent local_k: the world step E_k about joint k
    conj = np.einsum("jba,jbc,jcd->jad", parent_world, step, parent_world)
    rotations = np.einsum("jab,jbc->jac", conj, pose.rotations)
    return sk.Pose(_orthonormalise(rotations), pose.root_translation + delta[-3:])


def joint_jacobian(joints: np.ndarray) -> np.ndarray:
    """d(posed joint positions)/d(delta): (18, 3, 57) for posed joints (18, 3) m."""
    jac = np.zeros((sk.NUM_JOINTS, 3, NUM_PARAMS))
    lever = joints[:, None, :] - joints[None, :, :]              # (i, k, 3): p_i - p_k
    lever *= STRICT_ANCESTOR[..., None]
    # d p_i = omega_k x lever_ik  ->  -[lever]_x omega_k
    jac[:, :, :-3] = -_skew(lever).transpose(0, 2, 1, 3).reshape(sk.NUM_JOINTS, 3, -1) * 1.0
    jac[:, :, -3:] = np.eye(3)
    return jac


def point_levers(weights: np.ndarray, per_joint_points: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Lever arms ``s_k - c_k p_k`` (M, 18, 3) m of M skinned points.

    weights: (M, 18) dense LBS weights; per_joint_points: (18, M, 3), each point moved
    rigidly by each joint; joints: (18, 3) posed joint positions.
    """
    wx = weights.T[:, :, None] * per_joint_points                 # (18, M, 3)
    s = np.einsum("ki,imc->mkc", SUBTREE, wx)                    # (M, 18, 3)
    c = weights @ SUBTREE.T                                      # (M, 18)
    return s - c[..., None] * joints[None]


def plane_jacobian(levers: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Rows d(n . x)/d(delta) (M, 57) for levers (M, 18, 3) and unit normals (M, 3)."""
    rot = np.cross(levers, normals[:, None, :])                  # omega . (lever x n)
    return np.concatenate((rot.reshape(len(normals), -1), normals), axis=1)


def point_jacobian(levers: np.ndarray) -> np.ndarray:
    """d x / d(delta) (M, 3, 57) for levers (M, 18, 3)."""
    m = len(levers)
    jac = np.empty((m, 3, NUM_PARAMS))
    jac[:, :, :-3] = -_skew(levers).transpose(0, 2, 1, 3).reshape(m, 3, -1)
    jac[:, :, -3:] = np.eye(3)
    return jac


def normal_equations(levers: np.ndarray, normals: np.ndarray, resid_plane: np.ndarray,
                     resid_point: np.ndarray, w_plane: np.ndarray, w_point: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """J^T W J (57, 57) and J^T W r (57,) of the Gauss-Newton objective

        sum_m w_plane_m (n_m . dx_m + r_plane_m)^2 + w_point_m |dx_m + r_point_m|^2

    for M points with levers (M, 18, 3) m, unit normals (M, 3), residuals (M,) and
    (M, 3) m, weights (M,) >= 0. The point-to-point part is formed from the levers'
    Gram matrix G = sum w l_k l_j^T (one (54, M) x (M, 54) product), since
    [l_k]x^T [l_j]x = (l_k . l_j) I - l_j l_k^T: no (3M, 57) Jacobian is built.
    """
    m = len(levers)
    nj = sk.NUM_JOINTS
    a = plane_jacobian(levers, normals)                                  # (M, 57)
    aw = a * w_plane[:, None]
    h = a.T @ aw
    g = aw.T @ resid_plane
    flat = levers.reshape(m, 3 * nj)
    gram = (flat.T @ (flat * w_point[:, None])).reshape(nj, 3, nj, 3)   # [k, a, j, b]
    trace = np.einsum("kaja->kj", gram)
    rot = trace[:, None, :, None] * np.eye(3)[None, :, None, :] - gram.transpose(0, 3, 2, 1)
    h[:-3, :-3] += rot.reshape(3 * nj, 3 * nj)
    lever_sum = np.einsum("m,mkc->kc", w_point, levers)                 # (18, 3)
    cross = _skew(lever_sum).reshape(3 * nj, 3)                          # sum w [l_k]x
    h[:-3, -3:] += cross
    h[-3:, :-3] += cross.T
    h[-3:, -3:] += w_point.sum() * np.eye(3)
    wr = resid_point * w_point[:, None]
    g[:-3] += np.cross(levers, wr[:, None, :]).sum(axis=0).ravel()        # sum w l_k x r
    g[-3:] += wr.sum(axis=0)
    return h, g


def rotation_deviation(pose: sk.Pose, reference: sk.Pose, world: np.ndarray) -> np.ndarray:
    """Each joint's local rotation relative to ``reference``, as a world-axis rotation
    vector (18, 3) rad: what a step omega_k adds to first order. world: (18, 3, 3) the
    pose's world rotations (sk.forward_kinematics)."""
    parent_world = world[np.maximum(np.array(sk.PARENTS), 0)].copy()
    parent_world[sk.ROOT] = np.eye(3)
    rel = np.einsum("jab,jcb->jac", pose.rotations, reference.rotations)    # local * ref^T
    rel_world = parent_world @ rel @ parent_world.transpose(0, 2, 1)
    return rotvec(rel_world)


def rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) rad of rotation matrices (..., 3, 3): the log map, in
    closed form (scipy's Rotation.from_matrix costs 0.5 ms for 18); within 1e-3 rad of a
    half turn, where the closed form loses precision, scipy's."""
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.stack((r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                     r[..., 1, 0] - r[..., 0, 1]), axis=-1)          # 2 sin(angle) * axis
    sin = np.sin(angle)
    # angle / (2 sin angle), -> 1/2 at 0 (series 1/2 + angle^2 / 12)
    scale = np.where(angle < 1e-4, 0.5 + angle ** 2 / 12.0, angle / (2.0 * np.maximum(sin, 1e-300)))
    out = axis * scale[..., None]
    near_pi = angle > np.pi - 1e-3
    if near_pi.any():
        out[near_pi] = Rotation.from_matrix(r[near_pi]).as_rotvec()
    return out


def solve_pd(h: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Solve h x = g for a symmetric positive definite (damped) h (57, 57). Cholesky:
    several times faster than a general solve on this small system, above all on a
    busy CPU."""
    return cho_solve(cho_factor(h, check_finite=False), g, check_finite=False)


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]_x for (..., 3) -> (..., 3, 3)."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _orthonormalise(r: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(r)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, -1] *= d[..., None]
    return u @ vt
