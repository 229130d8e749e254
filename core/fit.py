"""Fitting the personalized rig to one depth view (paper sections 2.1 and 2.3).

Per frame, from an initial pose b0, repeat: (a) pose the model by LBS, (b) find
correspondences between its visible side and the data points (truncated CPD or
nearest neighbours), (c) update the pose to lower the energy; stop when E(b) stops
decreasing. Two solvers:

- ``articulated`` (default, here): Gauss-Newton on joint rotations and the root
  translation (bone lengths fixed), point-to-plane and point-to-point terms,
  Levenberg damping and a pose prior scaled by how little data a part has.
- ``paper``: free per-joint rigid transforms by weighted Procrustes, joint by joint
  (``procrustes.py``), as the paper; its joints need not stay connected.

The model, E(b) and the meaning of rmse_m live in ``fitmodel.py``, the inverse
kinematics in ``ik.py`` (both re-exported here). E(b) is guarded: a step that would
raise it is halved, then refused, so the energies of accepted iterates never increase.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from . import articulated as art
from . import correspond
from . import skeleton as sk
from .capture import Intrinsics
from .fitmodel import (Energy, FitModel, FitSettings, FrameFit,  # noqa: F401 (re-exported)
                       pose_energy, voxel_sample)
from .ik import START_TOLERANCE, pose_from_joints  # noqa: F401 (re-exported)
from .procrustes import fit_free_transforms
from .rig import Rig


def fit_frame(rig: Rig | FitModel, data_points: np.ndarray, init_pose: sk.Pose,
              intrinsics: Intrinsics, settings: FitSettings = FitSettings(),
              cancel: Callable[[], bool] | None = None, depth: np.ndarray | None = None,
              sigma_start: float | None = None, data_tree: cKDTree | None = None,
              start_energy: Energy | None = None, unexplained_before: int = 0) -> FrameFit:
    """Fit the rig to one view's body points (N, 3) m, camera space, from ``init_pose``.

    depth: the frame's raw depth (H, W) m, for the free-space term (model points where
    the camera saw through cost); None leaves that term out. sigma_start: CPD sigma
    (m) of the first iteration instead of the settings' (wider for a rough start).
    data_tree, start_energy: a cKDTree of the data sample fit_frame takes (voxel_sample
    of data_points at data_spacing) and the E(b) of init_pose with this depth, when the
    caller has them (core.track): saves building and evaluating them again.
    unexplained_before: ``FrameFit.unexplained`` of the previous frame when it is the
    start: limbs are restarted only toward clusters of unexplained data larger than
    that by ``limb_unexplained`` (new data the start does not explain; what the
    previous fit left unexplained, its restarts could not explain either).

    Returns the fit; when it ends no better than its start, the start is kept and a
    note says so.
    """
    t0 = time.perf_counter()
    model = rig if isinstance(rig, FitModel) else FitModel(rig, settings)
    data = np.asarray(data_points, dtype=np.float64)
    data = data[voxel_sample(data, settings.data_spacing)] if settings.data_spacing > 0 else data
    if settings.solver == "paper":
        paper = replace(settings, sigma_start=sigma_start) if sigma_start else settings
        return fit_free_transforms(model, data, init_pose, intrinsics, paper, t0, cancel)

    data_tree = cKDTree(data) if data_tree is None else data_tree

    def evaluate(pose):
        return pose_energy(model, pose, data, intrinsics, settings, data_tree, depth)

    state = _State(init_pose, evaluate(init_pose) if start_energy is None else start_energy)
    trace = _Trace([state.energy], [state.e.data])
    notes: list[str] = []
    state, iterations, converged = _iterate(model, state, init_pose, data, data_tree, evaluate,
                                            settings, sigma_start or settings.sigma_start,
                                            settings.max_iterations, trace, cancel)
    unexplained = 0
    if settings.limb_restarts and not (cancel is not None and cancel()):
        state, limb_notes, unexplained = _restart_limbs(model, state, init_pose, data, data_tree,
                                                        evaluate, settings, trace,
                                                        unexplained_before)
        notes += limb_notes
    if cancel is not None and cancel():
        notes.append("cancelled")
    rest_joints = model.rig.rest_joints
    joints, _ = sk.forward_kinematics(rest_joints, state.pose)
    init_joints, _ = sk.forward_kinematics(rest_joints, init_pose)
    return FrameFit(pose=state.pose, joints=joints, init_pose=init_pose, init_joints=init_joints,
                    energies=tuple(trace.total), iterations=iterations, converged=converged,
                    seconds=time.perf_counter() - t0, notes=tuple(notes),
                    data_energies=tuple(trace.data), unexplained=unexplained)


@dataclass(frozen=True)
class _State:
    """A pose with its E(b) and what E was computed from (posed fit points, normals,
    visibility, free space): reused by the next step."""

    pose: sk.Pose
    e: Energy

    @property
    def energy(self) -> float:
        return self.e.total


@dataclass
class _Trace:
    """E(b) and D(b) (m^2) of each accepted iterate, in order."""

    total: list
    data: list

    def add(self, state: _State) -> None:
        self.total.append(state.e.total)
        self.data.append(state.e.data)


#: Fractions of a Gauss-Newton step tried, in turn, until one does not raise E(b). On
#: three calibration library bodies moving (40 frames each) dropping the quarter step, or
#: stopping a frame at the first refused step, saved no measurable time and cost 0.05-0.3
#: mm MPJPE (about 1 step in 6 is refused at full length, near convergence).
STEP_SCALES = (1.0, 0.5, 0.25)


def _iterate(model, state: _State, init_pose, data, data_tree, evaluate, settings: FitSettings,
             sigma: float, max_iterations: int, trace: _Trace | None, cancel=None
             ) -> tuple[_State, int, bool]:
    """Gauss-Newton iterations with the E guard; adds each iterate's E to ``trace``."""
    rest_joints = model.rig.rest_joints
    converged, iterations = False, 0
    for iterations in range(1, max_iterations + 1):
        if cancel is not None and cancel():
            break
        delta, world = _gauss_newton_step(model, state, init_pose, data, data_tree, sigma, settings)
        accepted = None
        for scale in STEP_SCALES:
            candidate = art.apply_update(state.pose, rest_joints, scale * delta, world)
            trial = _State(candidate, evaluate(candidate))
            if trial.energy <= state.energy:
                accepted = trial
                break
        gain = (state.energy - accepted.energy) / max(state.energy, 1e-12) if accepted else 0.0
        if accepted is not None:
            state = accepted
        if trace is not None:
            trace.add(state)
        if sigma <= settings.sigma_end * 1.0001 and gain < settings.tolerance:
            converged = True
            break
        sigma = max(sigma * settings.sigma_decay, settings.sigma_end)
    return state, iterations, converged


#: A limb restart is fitted further only if its start's RMSE is at most this times the
#: current fit's. On the six calibration library bodies (84 frames) the restart_iterations
#: refit lowered a start's RMSE by at most 41% (end/start >= 0.59), so a start above
#: 1/0.59 = 1.7x cannot win; every restart kept there started at 0.6-1.2x, every
#: futile one at 2.3x or more. 2.0 keeps a margin; it saves most of the restarts' time.
RESTART_START_RATIO = 2.0

#: Data farther than this (m) from the visible model are unexplained, and clusters of
#: them link at this distance: 3 cm, about three times the fitted RMSE of a good frame
#: (6-12 mm) and above the data spacing (2 cm), so a cluster is one piece of surface.
RESTART_FAR = 0.03

#: Limbs that get restarts when they fit badly: (name, joints of the chain, root first).
LIMB_CHAINS = (
    ("left arm", ("ShoulderLeft", "ElbowLeft", "WristLeft")),
    ("right arm", ("ShoulderRight", "ElbowRight", "WristRight")),
    ("left leg", ("HipLeft", "KneeLeft", "AnkleLeft", "FootLeft")),
    ("right leg", ("HipRight", "KneeRight", "AnkleRight", "FootRight")),
)


def _restart_limbs(model, state: _State, init_pose, data, data_tree, evaluate,
                   settings: FitSettings, trace: _Trace, unexplained_before: int = 0
                   ) -> tuple[_State, list[str], int]:
    """Refit limbs toward data the fit left unexplained; keep what lowers E. Returns the
    state, notes, and the size of the largest unexplained cluster (0 if a restart was
    kept).

    Data points farther than RESTART_FAR from the visible model are grouped into
    connected clusters (RESTART_FAR links); for each of the largest clusters (at least
    ``limb_unexplained`` + ``unexplained_before`` points), every limb that can reach it
    is restarted with its end joint (wrist, ankle) moved by position fit to the
    cluster's far end; those starting within ``RESTART_START_RATIO`` of the current RMSE
    are fitted briefly, and kept only if E drops. E never increases.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rest_joints = model.rig.rest_joints
    notes = []
    far = data[state.e.data_distance > RESTART_FAR]        # distances E(b) found (inf: > 0.1 m)
    least = settings.limb_unexplained + unexplained_before
    if len(far) < least:
        return state, notes, len(far)
    pairs = cKDTree(far).query_pairs(RESTART_FAR, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(far),) * 2)
    count, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels, minlength=count)
    largest = int(sizes.max())
    for cluster in np.argsort(-sizes)[:settings.max_limb_restarts]:
        if sizes[cluster] < least:
            break
        points = far[labels == cluster]
        joints, _ = sk.forward_kinematics(rest_joints, state.pose)
        best, best_name = state, None
        starts = []
        for name, chain in LIMB_CHAINS:
            ids = [sk.JOINT_INDEX[n] for n in chain]
            root = joints[ids[0]]
            reach = np.linalg.norm(np.diff(joints[ids[:3]], axis=0), axis=1).sum()
            dist = np.linalg.norm(points - root, axis=1)
            if dist.min() > reach:
                continue
            target = joints.copy()
            target[ids[1:]] = np.nan
            reachable = dist <= reach
            target[ids[2]] = points[reachable][np.argmax(dist[reachable])]
            start = pose_from_joints(rest_joints, target, iterations=30, tolerance=START_TOLERANCE)
            starts.append((name, _State(start, evaluate(start))))
        # only starts within RESTART_START_RATIO of the current RMSE are fitted further
        # (a few brief iterations cannot bring a worse one below the current fit)
        for name, start_state in sorted(starts, key=lambda item: item[1].energy):
            if start_state.energy > RESTART_START_RATIO ** 2 * state.energy:
                break
            trial, _, _ = _iterate(model, start_state, init_pose, data, data_tree, evaluate,
                                   settings, settings.sigma_end * 2.0,
                                   settings.restart_iterations, None)
            if trial.energy < best.energy:
                best, best_name = trial, name
        if best_name is not None:
            notes.append(f"{best_name} refitted toward {sizes[cluster]} unexplained points "
                         f"(E {1000 * np.sqrt(state.energy):.1f} -> {1000 * np.sqrt(best.energy):.1f} mm)")
            state = best
            trace.add(state)
            largest = 0
    return state, notes, largest


def _gauss_newton_step(model: FitModel, state: _State, init_pose: sk.Pose, data, data_tree,
                       sigma: float, settings: FitSettings) -> np.ndarray:
    """One damped Gauss-Newton step (57,) on the correspondence objective, and the
    state's world rotations (18, 3, 3)."""
    rest_joints = model.rig.rest_joints
    pose, verts, normals, vis = state.pose, state.e.verts, state.e.normals, state.e.visible
    rot, trans = sk.skinning_transforms(rest_joints, pose)
    joints, world = sk.forward_kinematics(rest_joints, pose)
    sample_vis = vis[model.sample]
    idx = model.sample[sample_vis]
    y = verts[idx]
    n = normals[idx]
    w_lbs = model.sample_weights[sample_vis]
    if len(y) < 10:
        return np.zeros(art.NUM_PARAMS), world
    if settings.correspondences == "cpd":
        tg = correspond.cpd_targets(y, data, sigma, settings.outlier_weight)
    else:
        tg = correspond.nearest_targets(y, data, max(3 * sigma, 0.03), data_tree)
    # Data-to-model (the CPD posteriors) and free-space (visible model points where the
    # camera saw through, pulled to their nearest datum, as E(b) has it) terms, merged
    # per model point into one target with one weight.
    cpd_w = tg.weights / max(tg.weights.sum(), 1e-9)
    targets = tg.targets
    if settings.correspondences == "cpd":
        # only the few points where the camera saw through need their nearest datum
        free = np.nonzero(state.e.free_space[idx])[0]
        matched = np.zeros(len(y), dtype=bool)
        nearest = np.zeros_like(y)
        if len(free):
            d_back, i_back = data_tree.query(y[free], distance_upper_bound=settings.truncation)
            hit = np.isfinite(d_back)
            matched[free[hit]] = True
            nearest[free[hit]] = data[i_back[hit]]
        back_w = matched / max(len(y), 1)
        p = cpd_w + back_w
        targets = np.where(p[:, None] > 0, (cpd_w[:, None] * targets + back_w[:, None] * nearest)
                           / np.maximum(p[:, None], 1e-12), y)
    else:
        p = cpd_w
    total = 1.0
    # each point moved rigidly by each joint (18, M, 3): one batched matmul
    per_joint = np.matmul(model.sample_rest[sample_vis], rot.transpose(0, 2, 1)) + trans[:, None]
    levers = art.point_levers(w_lbs, per_joint, joints)
    a = settings.point_to_plane
    # the weighted least-squares system of one point-to-plane and one point-to-point
    # term per model point
    r = y - targets
    h, g = art.normal_equations(levers, n, np.einsum("ij,ij->i", n, r), r, a * p, (1 - a) * p)
    # Pose prior toward the start, strong where a part has little data (weights in
    # the solver's sample owned by each joint), negligible where it is well seen.
    support = np.bincount(model.sample_owner[sample_vis], weights=p, minlength=sk.NUM_JOINTS)
    share = support / total
    prior = settings.prior_weight / (1.0 + share / 0.01)
    deviation = art.rotation_deviation(pose, init_pose, world)          # (18, 3) rad
    prior_diag = np.concatenate((np.repeat(prior, 3), np.zeros(3)))
    h += np.diag(prior_diag)
    g += np.concatenate(((prior[:, None] * deviation).ravel(), np.zeros(3)))
    h += np.diag(settings.damping * np.diag(h) + 1e-9)
    return -art.solve_pd(h, g), world
