"""Fitting the personalized rig to one depth view (paper sections 2.1 and 2.3).

Per frame, from an initial pose b0, repeat: (a) pose the model by LBS, (b) find
correspondences between its visible side and the data points (truncated CPD or
nearest neighbours), (c) update the pose to lower the energy; stop when E(b) stops
decreasing. Two solvers:

- ``articulated`` (default): Gauss-Newton on joint rotations and the root
  translation (bone lengths fixed), point-to-plane and point-to-point terms,
  Levenberg damping and a pose prior scaled by how little data a part has.
- ``paper``: free per-joint rigid transforms by weighted Procrustes, joint by joint
  (``procrustes.py``), as the paper; its joints need not stay connected.

E(b) (``correspond.fit_energy``) is guarded: a step that would raise it is halved,
then refused, so the energies of accepted iterates never increase.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from . import articulated as art
from . import correspond
from . import skeleton as sk
from .capture import Intrinsics
from .rig import Rig, vertex_normals


@dataclass(frozen=True)
class FitSettings:
    """Fitting settings; units metres unless said."""

    solver: str = "articulated"            # "articulated" or "paper"
    correspondences: str = "cpd"           # "cpd" or "nearest"
    max_iterations: int = 8
    tolerance: float = 5e-3                # stop when E drops by less than this fraction
    sigma_start: float = 0.025             # CPD sigma at the first iteration
    # ... annealed geometrically down to this. 8 mm: over the six calibration library
    # bodies (84 frames, whole pipeline) MPJPE 19.0 mm at 12 mm, 18.8 at 8, 19.0 at 6.
    sigma_end: float = 0.008
    sigma_decay: float = 0.7
    outlier_weight: float = 0.1            # CPD uniform component
    sample_spacing: float = 0.035          # model points for the solver: one per voxel
    data_spacing: float = 0.02             # data points: one per voxel
    # share of point-to-plane in the GN objective. Calibration library bodies: MPJPE
    # 19.4 mm at 0.5, 19.0 at 0.7, 18.7 at 0.85, 18.9 at 0.95; with sigma_end 8 mm, 18.5.
    point_to_plane: float = 0.85
    damping: float = 1e-3                  # Levenberg damping, relative to the diagonal
    prior_weight: float = 1e-4             # m^2 per rad^2 toward the start, for unseen parts
    truncation: float = 0.1                # E(b): data farther than this count as this
    energy_spacing: float = 0.015          # model points of E(b): one rest vertex per voxel
    # Limb restarts: refit a limb toward a cluster of data the fit left unexplained (a
    # tracker limb grossly off, a squat's folded leg). On the six calibration library
    # bodies (14 poses each, whole pipeline) they took MPJPE 19.4 -> 19.0 mm (walk_step
    # 25 -> 20 mm); on the held-out dev_teen 16+7 capture the squat 60 -> 24 mm.
    limb_restarts: bool = True
    # ... clusters of at least this many data points (data_spacing voxels): about a
    # forearm's visible side, 8 cm x 25 cm at 2 cm spacing. Every restart kept on the
    # calibration bodies had 58-168; 25 gave the same MPJPE at 1.76x the fit's CPU
    # time a frame (residue of the modelling gap triggers futile restarts), 50: 1.3x;
    # with RESTART_START_RATIO 1.24x (fit_frame CPU; 1.15x with cleaning and start).
    limb_unexplained: int = 50
    max_limb_restarts: int = 2             # ... the largest this many clusters
    restart_iterations: int = 4

    def __post_init__(self):
        if self.solver not in ("articulated", "paper"):
            raise ValueError(f"solver must be 'articulated' or 'paper', not {self.solver!r}")
        if self.correspondences not in ("cpd", "nearest"):
            raise ValueError(f"correspondences must be 'cpd' or 'nearest', not {self.correspondences!r}")


@dataclass(frozen=True)
class FrameFit:
    """One frame's fit. joints (18, 3) camera space, metres; energies m^2 per iteration
    (index 0 = the start); ``notes`` says what the user should know."""

    pose: sk.Pose
    joints: np.ndarray
    init_pose: sk.Pose
    init_joints: np.ndarray
    energies: tuple[float, ...]
    iterations: int
    converged: bool
    seconds: float
    notes: tuple[str, ...] = ()
    free_transforms: tuple[np.ndarray, np.ndarray] | None = None   # paper solver: R (18,3,3), T (18,3)

    @property
    def rmse_init(self) -> float:
        return float(np.sqrt(self.energies[0]))

    @property
    def rmse(self) -> float:
        return float(np.sqrt(self.energies[-1]))


class FitModel:
    """What the fit needs from a rig, precomputed once.

    The fit points: one rest vertex per ``energy_spacing`` voxel (the model side of
    E(b), visibility and free space); the solver's sample: a coarser subset of those
    (``sample_spacing``) with dense LBS weights. Indices in ``sample`` are into the
    fit points.
    """

    def __init__(self, rig: Rig, settings: FitSettings):
        self.rig = rig
        rest = np.asarray(rig.rest_vertices, dtype=np.float64)
        keep = voxel_sample(rest, settings.energy_spacing) if settings.energy_spacing > 0 \
            else np.arange(len(rest))
        self.point_index = keep                                         # into rig vertices
        self.rest_points = rest[keep]
        self.rest_normals = vertex_normals(rest, rig.faces)[keep]
        self.point_weights = rig.weights[keep].tocsr()
        self.sample = voxel_sample(self.rest_points, settings.sample_spacing)
        self.sample_weights = self.point_weights[self.sample].toarray()  # (M, 18)
        self.sample_rest = self.rest_points[self.sample]
        # dominant joint of each point, for how much data each part has
        self.sample_owner = np.argmax(self.sample_weights, axis=1)
        self.vertex_owner = np.asarray(self.point_weights.argmax(axis=1)).ravel()

    def pose(self, pose: sk.Pose) -> tuple[np.ndarray, np.ndarray]:
        """Posed fit points (P, 3) m and unit normals (P, 3)."""
        return self.transform(*sk.skinning_transforms(self.rig.rest_joints, pose))

    def transform(self, rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fit points (P, 3) m and unit normals (P, 3) under per-joint transforms
        R (18, 3, 3), T (18, 3)."""
        blend = self.point_weights @ np.concatenate((rot.reshape(-1, 9), trans), axis=1)
        r = blend[:, :9].reshape(-1, 3, 3)
        verts = np.einsum("vab,vb->va", r, self.rest_points) + blend[:, 9:]
        normals = np.einsum("vab,vb->va", r, self.rest_normals)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        return verts, normals


def voxel_sample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices (sorted) of one point per ``spacing`` m voxel: the one nearest the voxel
    centre. points (N, 3) m. One integer sort on (voxel, distance to its centre)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    scaled = points / spacing
    cells = np.floor(scaled).astype(np.int64)
    low = cells.min(axis=0)
    cells -= low
    dims = cells.max(axis=0) + 1
    key = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    centre_dist = ((scaled - cells - low - 0.5) ** 2).sum(axis=1)          # in [0, 0.75]
    order = np.argsort(key * 10 ** 7 + np.minimum((centre_dist * 1e6).astype(np.int64), 10 ** 7 - 1))
    sorted_key = key[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = sorted_key[1:] != sorted_key[:-1]
    return np.sort(order[first])


def pose_from_joints(rest_joints: np.ndarray, target_joints: np.ndarray,
                     iterations: int = 40, regularise: float = 1e-3) -> sk.Pose:
    """The rig pose whose joints best match target joints (18, 3) m (NaN = absent).

    Fits positions, not just bone directions, so errors do not add up along chains:
    Kabsch on the torso joints for the root, then damped Gauss-Newton on all joints.
    ``regularise`` (m^2 per rad^2) adds that times the squared local rotations (root
    excepted): what the joints do not determine (a bone's twist, the pelvis turned
    about the hip line with the thighs turned back) stays near rest instead of
    drifting; it costs 2-4 mm on exact targets (0 turns it off). Joints that move no
    joint (the leaves' own rotations) stay at rest.
    """
    rest = np.asarray(rest_joints, dtype=np.float64)
    valid = np.all(np.isfinite(target_joints), axis=1)
    if valid.sum() < 3:
        raise ValueError("need at least 3 finite target joints")
    torso = [sk.JOINT_INDEX[n] for n in ("ShoulderCenter", "Spine", "HipCenter", "ShoulderLeft",
                                          "ShoulderRight", "HipLeft", "HipRight", "Head")]
    use = [j for j in torso if valid[j]]
    if len(use) < 3:
        use = list(np.nonzero(valid)[0])
    rot, _ = _kabsch(rest[use], target_joints[use])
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
        dev = _rotation_deviation(p, identity, world) if regularise > 0 else np.zeros((sk.NUM_JOINTS, 3))
        return float((((joints - t) * w[:, None]) ** 2).sum() + (reg[:, None] * dev ** 2).sum()), \
            joints, dev

    current, joints, dev = cost(pose)
    reg_diag = np.concatenate((np.repeat(reg, 3), np.zeros(3)))
    damping = 1e-3
    for _ in range(iterations):      # Levenberg-Marquardt: a step must lower the cost
        jac = art.joint_jacobian(joints) * w[:, None, None]       # (18, 3, 57)
        r = (joints - t) * w[:, None]
        h = np.einsum("iap,iaq->pq", jac, jac) + np.diag(reg_diag)
        g = np.einsum("iap,ia->p", jac, r) + np.concatenate(((reg[:, None] * dev).ravel(), np.zeros(3)))
        delta = -_solve_pd(h + np.diag(damping * np.diag(h) + 1e-9), g)
        candidate = art.apply_update(pose, rest, delta)
        new, new_joints, new_dev = cost(candidate)
        if new < current:
            pose, joints, dev = candidate, new_joints, new_dev
            converged = current - new < 1e-6 * current + 1e-12   # sub-micrometre changes
            current = new
            damping = max(damping / 3, 1e-7)
            if converged:
                break
        else:
            damping *= 10
            if damping > 1e6:
                break
    return pose


def fit_frame(rig: Rig | FitModel, data_points: np.ndarray, init_pose: sk.Pose,
              intrinsics: Intrinsics, settings: FitSettings = FitSettings(),
              cancel: Callable[[], bool] | None = None, depth: np.ndarray | None = None,
              sigma_start: float | None = None) -> FrameFit:
    """Fit the rig to one view's body points (N, 3) m, camera space, from ``init_pose``.

    depth: the frame's raw depth (H, W) m, for the free-space term (model points where
    the camera saw through cost); None leaves that term out. sigma_start: CPD sigma
    (m) of the first iteration instead of the settings' (wider for a rough start).

    Returns the fit; when it ends no better than its start, the start is kept and a
    note says so.
    """
    t0 = time.perf_counter()
    model = rig if isinstance(rig, FitModel) else FitModel(rig, settings)
    data = np.asarray(data_points, dtype=np.float64)
    data = data[voxel_sample(data, settings.data_spacing)] if settings.data_spacing > 0 else data
    data_tree = cKDTree(data)
    rest_joints = model.rig.rest_joints

    def energy(pose):
        return _energy(model, sk.skinning_transforms(rest_joints, pose), data, intrinsics, settings,
                       data_tree, depth)

    if settings.solver == "paper":
        from .procrustes import fit_free_transforms
        paper = replace(settings, sigma_start=sigma_start) if sigma_start else settings
        return fit_free_transforms(model, data, init_pose, intrinsics, paper, t0, cancel)

    state = _State(init_pose, *energy(init_pose))
    energies = [state.energy]
    notes: list[str] = []
    state, iterations, converged = _iterate(model, state, init_pose, data, data_tree, energy,
                                            settings, sigma_start or settings.sigma_start,
                                            settings.max_iterations, energies, cancel)
    if settings.limb_restarts and not (cancel is not None and cancel()):
        state, limb_notes = _restart_limbs(model, state, init_pose, data, data_tree, energy,
                                           settings, energies)
        notes += limb_notes
    if cancel is not None and cancel():
        notes.append("cancelled")
    joints, _ = sk.forward_kinematics(rest_joints, state.pose)
    init_joints, _ = sk.forward_kinematics(rest_joints, init_pose)
    return FrameFit(pose=state.pose, joints=joints, init_pose=init_pose, init_joints=init_joints,
                    energies=tuple(energies), iterations=iterations, converged=converged,
                    seconds=time.perf_counter() - t0, notes=tuple(notes))


@dataclass(frozen=True)
class _State:
    """A pose with its E(b) and what E was computed from (posed vertices, normals,
    visibility): reused by the next step."""

    pose: sk.Pose
    energy: float
    verts: np.ndarray
    normals: np.ndarray
    visible: np.ndarray
    free_space: np.ndarray


def _iterate(model, state: _State, init_pose, data, data_tree, energy, settings: FitSettings,
             sigma: float, max_iterations: int, energies: list, cancel=None
             ) -> tuple[_State, int, bool]:
    """Gauss-Newton iterations with the E guard; appends each accepted E to ``energies``."""
    rest_joints = model.rig.rest_joints
    converged, iterations = False, 0
    for iterations in range(1, max_iterations + 1):
        if cancel is not None and cancel():
            break
        delta = _gauss_newton_step(model, state, init_pose, data, data_tree, sigma, settings)
        accepted = None
        for scale in (1.0, 0.5, 0.25):
            candidate = art.apply_update(state.pose, rest_joints, scale * delta)
            trial = _State(candidate, *energy(candidate))
            if trial.energy <= state.energy:
                accepted = trial
                break
        gain = (state.energy - accepted.energy) / max(state.energy, 1e-12) if accepted else 0.0
        if accepted is not None:
            state = accepted
        energies.append(state.energy)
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

#: Limbs that get restarts when they fit badly: (name, joints of the chain, root first).
LIMB_CHAINS = (
    ("left arm", ("ShoulderLeft", "ElbowLeft", "WristLeft")),
    ("right arm", ("ShoulderRight", "ElbowRight", "WristRight")),
    ("left leg", ("HipLeft", "KneeLeft", "AnkleLeft", "FootLeft")),
    ("right leg", ("HipRight", "KneeRight", "AnkleRight", "FootRight")),
)


def _restart_limbs(model, state: _State, init_pose, data, data_tree, energy,
                   settings: FitSettings, energies: list) -> tuple[_State, list[str]]:
    """Refit limbs toward data the fit left unexplained; keep what lowers E.

    Data points farther than 3 cm from the visible model are grouped into connected
    clusters (3 cm links); for each of the largest clusters (at least
    ``limb_unexplained`` points), every limb that can reach it is restarted with its
    end joint (wrist, ankle) moved by position fit to the cluster's far end; those
    starting within ``RESTART_START_RATIO`` of the current RMSE are fitted briefly, and
    kept only if E drops. E never increases.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rest_joints = model.rig.rest_joints
    notes = []
    d_data, _ = cKDTree(state.verts[state.visible]).query(data, distance_upper_bound=0.1)
    far = data[d_data > 0.03]
    if len(far) < settings.limb_unexplained:
        return state, notes
    pairs = cKDTree(far).query_pairs(0.03, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(far),) * 2)
    count, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels, minlength=count)
    for cluster in np.argsort(-sizes)[:settings.max_limb_restarts]:
        if sizes[cluster] < settings.limb_unexplained:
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
            start = pose_from_joints(rest_joints, target, iterations=30)
            starts.append((name, _State(start, *energy(start))))
        # only starts within RESTART_START_RATIO of the current RMSE are fitted further
        # (a few brief iterations cannot bring a worse one below the current fit)
        for name, start_state in sorted(starts, key=lambda item: item[1].energy):
            if start_state.energy > RESTART_START_RATIO ** 2 * state.energy:
                break
            trial, _, _ = _iterate(model, start_state, init_pose, data, data_tree, energy, settings,
                                   settings.sigma_end * 2.0, settings.restart_iterations, [])
            if trial.energy < best.energy:
                best, best_name = trial, name
        if best_name is not None:
            notes.append(f"{best_name} refitted toward {sizes[cluster]} unexplained points "
                         f"(E {1000 * np.sqrt(state.energy):.1f} -> {1000 * np.sqrt(best.energy):.1f} mm)")
            state = best
            energies.append(state.energy)
    return state, notes


def _energy(model: FitModel, transforms: tuple[np.ndarray, np.ndarray], data: np.ndarray,
            intrinsics: Intrinsics, settings: FitSettings, data_tree: cKDTree | None = None,
            depth: np.ndarray | None = None):
    """E(b) for per-joint transforms (R, T), with the posed vertices, normals,
    visibility and free-space violations (V,) bool it was computed from."""
    verts, normals = model.transform(*transforms)
    vis = correspond.visible_points(verts, normals, intrinsics)
    free = np.zeros(len(verts), dtype=bool)
    free[vis] = correspond.free_space_violations(verts[vis], depth, intrinsics)
    e = correspond.fit_energy(verts[vis], normals[vis], data, settings.truncation, data_tree,
                              free[vis])
    return e, verts, normals, vis, free


def _gauss_newton_step(model: FitModel, state: _State, init_pose: sk.Pose, data, data_tree,
                       sigma: float, settings: FitSettings) -> np.ndarray:
    """One damped Gauss-Newton step (57,) on the correspondence objective."""
    rest_joints = model.rig.rest_joints
    pose, verts, normals, vis = state.pose, state.verts, state.normals, state.visible
    rot, trans = sk.skinning_transforms(rest_joints, pose)
    joints, world = sk.forward_kinematics(rest_joints, pose)
    sample_vis = vis[model.sample]
    idx = model.sample[sample_vis]
    y = verts[idx]
    n = normals[idx]
    w_lbs = model.sample_weights[sample_vis]
    if len(y) < 10:
        return np.zeros(art.NUM_PARAMS)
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
        d_back, i_back = data_tree.query(y, distance_upper_bound=settings.truncation)
        matched = np.isfinite(d_back) & state.free_space[idx]
        back_w = matched / max(len(y), 1)
        nearest = data[np.where(matched, i_back, 0)]
        p = cpd_w + back_w
        targets = np.where(p[:, None] > 0, (cpd_w[:, None] * targets + back_w[:, None] * nearest)
                           / np.maximum(p[:, None], 1e-12), y)
    else:
        p = cpd_w
    total = 1.0
    per_joint = np.einsum("jab,mb->jma", rot, model.sample_rest[sample_vis]) + trans[:, None]
    levers = art.point_levers(w_lbs, per_joint, joints)
    a = settings.point_to_plane
    m = len(y)
    # Rows of the weighted least-squares system: one point-to-plane row and three
    # point-to-point rows per model point, then one BLAS product for J^T J.
    sw_plane = np.sqrt(a * p)
    sw_point = np.repeat(np.sqrt((1 - a) * p), 3)
    rows = np.concatenate((art.plane_jacobian(levers, n) * sw_plane[:, None],
                           art.point_jacobian(levers).reshape(3 * m, -1) * sw_point[:, None]))
    resid = np.concatenate((np.einsum("ij,ij->i", n, y - targets) * sw_plane,
                            (y - targets).ravel() * sw_point))
    h = rows.T @ rows
    g = rows.T @ resid
    # Pose prior toward the start, strong where a part has little data (weights in
    # the solver's sample owned by each joint), negligible where it is well seen.
    support = np.bincount(model.sample_owner[sample_vis], weights=p, minlength=sk.NUM_JOINTS)
    share = support / total
    prior = settings.prior_weight / (1.0 + share / 0.01)
    deviation = _rotation_deviation(pose, init_pose, world)          # (18, 3) rad
    prior_diag = np.concatenate((np.repeat(prior, 3), np.zeros(3)))
    h += np.diag(prior_diag)
    g += np.concatenate(((prior[:, None] * deviation).ravel(), np.zeros(3)))
    h += np.diag(settings.damping * np.diag(h) + 1e-9)
    return -_solve_pd(h, g)


def _solve_pd(h: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Solve h x = g for a symmetric positive definite (damped) h. Cholesky: several
    times faster than a general solve on this small system, above all on a busy CPU."""
    return cho_solve(cho_factor(h, check_finite=False), g, check_finite=False)


def _rotation_deviation(pose: sk.Pose, init_pose: sk.Pose, world: np.ndarray) -> np.ndarray:
    """Each joint's local rotation relative to the start, as a world-axis rotation
    vector (18, 3): what a step omega_k adds to first order."""
    parent_world = world[np.maximum(np.array(sk.PARENTS), 0)].copy()
    parent_world[sk.ROOT] = np.eye(3)
    rel = np.einsum("jab,jcb->jac", pose.rotations, init_pose.rotations)    # local * init^T
    rel_world = np.einsum("jab,jbc,jdc->jad", parent_world, rel, parent_world)
    return Rotation.from_matrix(rel_world).as_rotvec()


def _kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R and translation t minimising |R source + t - target|^2, (K, 3) each."""
    cs, ct = source.mean(0), target.mean(0)
    u, _, vt = np.linalg.svd((source - cs).T @ (target - ct))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, ct - r @ cs
