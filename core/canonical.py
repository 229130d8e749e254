"""Fusion in the subject's own rest pose, for a subject who moves while turning (issue 15).

Nobody stands still through a 360-degree turn: the arms drift a few degrees, the head
turns, the weight shifts. Rigid fusion then doubles or thickens the arms. As BodyFusion
and DoubleFusion do, with the project's own machinery:

    rigid model --rig (embed + weights)--> fit each frame's pose (articulated solver)
        --> warp each frame's points into the rest pose (inverse skinning) --> fuse
        --> the same closed surface --> again, until the model stops changing

Per frame i the rigid registration P_i (camera i -> model space) stays; the fit adds
the articulated pose on top of it. A data point x (model space) is warped by the
blend of joint transforms at its nearest posed model vertex, inverted, M_i(x)^-1 x,
and then skinned into the mean pose of the turn (so the rest pose is where the
subject stood on average, as the rigid model is). The points with their normals
are fused by the reconstruction's own closing step (reconstruct.close_surface:
voxel averaging, screened Poisson, soles on the floor).

The pass first fits frames PROBE_EVERY_DEG apart and measures the joint drift over
the turn (limb_drift, reported per limb); then frames FIT_EVERY_DEG apart are fitted
and the poses between are interpolated. A frame the fitted body cannot explain (a
jerk, a step) is left out.

Registration aligns every frame to frame 0, whose stance the sway has moved; the
model is last carried to the subject's mean stance over the turn (mean_stance: a turn
about the floor's normal through a least-squares axis; what each registration holds
beyond it is the sway).

What it achieves (bench/bench_sway.py, 90-frame turns, issue-15 sway, library
bodies): the model gets closer to the true body on every turn measured (held out:
dev_teen 5.05 -> 2.69, dev_m_elder 3.74 -> 3.29 mm mean Chamfer, rigid -> rest pose
at the mean stance; before the placement 4.87 and 3.60), the arms and hands lose
their doubled, ragged surface; but the fits
follow only part of the sway (true drift 23-26 mm at the arms of dev_m_elder, 10-14
measured), and one-view fit noise adds blur (a still subject forced through the pass:
1.05 -> 1.31 mm after a rigid alignment), so the model stays short of a still
subject's. With the true poses (and the true rig) instead the same warp and surface
give 1.06 mm on dev_m_lanky (rigid fusion 3.48): the fits are the limit. No bpy.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import skeleton as sk
from .capture import Intrinsics
from .fit import FitModel, FitSettings, fit_frame

#: Limbs whose drift is reported, name -> joints (the largest of their drifts counts).
LIMBS = {
    "head": ("Head",),
    "torso": ("ShoulderCenter", "Spine", "HipCenter"),
    "left arm": ("ShoulderLeft", "ElbowLeft", "WristLeft"),
    "right arm": ("ShoulderRight", "ElbowRight", "WristRight"),
    "left leg": ("HipLeft", "KneeLeft", "AnkleLeft", "FootLeft"),
    "right leg": ("HipRight", "KneeRight", "AnkleRight", "FootRight"),
}

#: The fit of a turntable frame: the rigid registration has placed the model already
#: and the pose is near the rest, so no limb restarts (they look for limbs far off)
#: and a narrower start than a pose frame's (25 mm: a tracker start several cm off).
TURNTABLE_FIT = FitSettings(limb_restarts=False, sigma_start=0.015, max_iterations=6)


#: Largest drift (mm, limb_drift) of the head and arms below which the rigid model is
#: kept. Calibration body dev_m_lanky, 90 frames: a rigid turn measures at most 7.9 mm
#: (the one-view fit's own error), the issue-15 sway 16-17 mm at the arms; the
#: threshold sits between (bench/bench_sway.py prints it for all eight bodies). The
#: legs are left out: their one-view fit error (6-8 mm) matches what the sway moves.
SKIP_DRIFT_MM = 12.0
#: Limbs SKIP_DRIFT_MM looks at.
SKIP_LIMBS = ("head", "left arm", "right arm")
#: Largest drift (mm) the pass is trusted to correct: the fit of a frame starts from
#: the rest pose, and its correspondences reach a few centimetres (CPD from
#: TURNTABLE_FIT.sigma_start). An estimate, not a measured limit: the largest sway
#: tried (issue 15's, 17-31 mm true drift at the wrists) was corrected.
WARN_DRIFT_MM = 50.0
#: A frame with more than this share of its points farther than far_m from the fitted
#: body is left out. Calibration body dev_m_lanky: at most 1.5% of a frame's points
#: under the issue-15 sway (0.3% on a rigid turn); three times that.
MAX_UNEXPLAINED = 0.05


#: CanonicalSettings.mode values.
MODES = ("measure", "auto", "on", "off")


@dataclass(frozen=True)
class CanonicalSettings:
    """Settings of fusion in the rest pose (metres, millimetres where named _mm).

    mode: "auto" (default: fuse in the rest pose when the head or an arm drifted more
      than skip_drift_mm, else keep the rigid model), "measure" (fit the probe frames,
      report the drift, keep the rigid model), "on" (always), "off" (nothing: no fits,
      no drift). With the legs left as registered (STILL_LEGS) the rest-pose model was
      closer to the true body than the rigid one on every issue-15 sway turn of the
      library measured (bench_sway, mean Chamfer, e.g. held-out dev_teen 5.05 -> 2.69,
      dev_m_elder 3.74 -> 3.29 mm with the model at the mean stance), while a still subject measures 3-4 mm of arm drift
      and keeps its rigid model.
    skip_drift_mm: below this largest limb drift the rigid model is kept (the pass
      cannot gain, only cost). See SKIP_DRIFT_MM.
    iterations: at most this many rounds of rig, poses, warp and fuse; converged_mm:
      stop when the model moved less than this (mean symmetric Chamfer to the last).
      One by default: on the calibration body dev_m_lanky under the issue-15 sway a
      second and third round (a rig on the rest-pose model, fits from its rest) moved
      the model 1.1-1.3 mm each and took it 3.13 -> 3.86 mm from the true body.
    far_m, max_unexplained: a frame whose points lie farther than far_m from the
      fitted model in more than max_unexplained of them moved too much to be
      explained (left out). See MAX_UNEXPLAINED.
    warn_drift_mm: a limb that drifted more is reported as beyond what fusion can
      correct (the fit starts from the rest pose; see WARN_DRIFT_MM).
    fit: the articulated fit of each frame.
    """

    mode: str = "auto"
    skip_drift_mm: float = SKIP_DRIFT_MM
    iterations: int = 1
    converged_mm: float = 0.3
    far_m: float = 0.02
    max_unexplained: float = MAX_UNEXPLAINED
    warn_drift_mm: float = WARN_DRIFT_MM
    fit: FitSettings = TURNTABLE_FIT

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, not {self.mode!r}")


@dataclass(frozen=True)
class CanonicalResult:
    """What fusion in the rest pose did.

    applied: the model was replaced by the rest-pose fusion; vertices (V, 3) m, faces
    (F, 3) int32 (the rigid model's when not applied); drift_mm: limb -> drift over the
    turn (mm, see limb_drift); rejected: (position in the frames given, reason);
    model_change_mm: mean Chamfer between successive models per round; seconds.
    """

    applied: bool
    vertices: np.ndarray
    faces: np.ndarray
    drift_mm: dict
    rejected: tuple[tuple[int, str], ...]
    model_change_mm: tuple[float, ...]
    seconds: float
    notes: tuple[str, ...] = ()
    joints: np.ndarray | None = field(default=None, repr=False)   # (K, 18, 3) fitted frames
    rigid: tuple | None = field(default=None, repr=False)          # the rigid (V, F) given

    @property
    def largest_drift(self) -> tuple[str, float] | None:
        """(limb, mm) of the limb that moved most, or None when not measured."""
        if not self.drift_mm:
            return None
        limb = max(self.drift_mm, key=self.drift_mm.get)
        return limb, self.drift_mm[limb]


def limb_drift(joints: np.ndarray, percentile: float = 95.0) -> dict:
    """How far each limb moved over the turn (mm): joints (K, 18, 3) m of the K frames
    in one space (the model's). Each frame is first aligned to the median skeleton by
    the rigid motion that fits its 18 joints best (what the turn's registration
    removes); a joint's drift is the ``percentile`` of its distance to the median
    over the frames, a limb's the largest of its joints'. Returns limb -> mm."""
    P = np.asarray(joints, dtype=np.float64)
    ref = np.median(P, axis=0)
    aligned = _align_to(P, ref)
    ref = np.median(aligned, axis=0)
    dev = np.linalg.norm(aligned - ref, axis=2)                     # (K, 18)
    per_joint = np.percentile(dev, percentile, axis=0)
    return {limb: round(1000.0 * float(max(per_joint[sk.JOINT_INDEX[n]] for n in names)), 1)
            for limb, names in LIMBS.items()}


def _align_to(P: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(K, J, 3): each frame's points rigidly aligned (Kabsch) to ref (J, 3)."""
    cp = P.mean(axis=1, keepdims=True)
    cr = ref.mean(axis=0)
    H = np.einsum("kja,jb->kab", P - cp, ref - cr)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("kab,kbc->kac", U, Vt)))
    D = np.tile(np.eye(3), (len(P), 1, 1))
    D[:, 2, 2] = d
    R = np.einsum("kba,kbc,kdc->kad", Vt, D, U)                     # (Vt^T D U^T)
    return np.einsum("kab,kjb->kja", R, P - cp) + cr


@dataclass(frozen=True)
class TurntableView:
    """One registered turntable frame for the pass: person points (N, 3) and normals
    (N, 3), camera space m; pose (4, 4) camera -> model space (the rigid registration)."""

    points: np.ndarray
    normals: np.ndarray
    pose: np.ndarray


def _blend(weights, R: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(V, 3, 4) per-vertex blend of joint transforms R (18, 3, 3), T (18, 3)."""
    per = weights @ np.concatenate((R.reshape(-1, 9), T), axis=1)         # (V, 12)
    return np.concatenate((per[:, :9].reshape(-1, 3, 3), per[:, 9:, None]), axis=2)


def _model_pose(rig, fit_pose: sk.Pose, P: np.ndarray) -> sk.Pose:
    """The fitted pose (camera space) carried into model space by P (4, 4)."""
    rot = np.array(fit_pose.rotations, dtype=np.float64)
    root = sk.ROOT
    joints, _ = sk.forward_kinematics(rig.rest_joints, fit_pose)
    rot[root] = P[:3, :3] @ rot[root]
    pos = P[:3, :3] @ joints[root] + P[:3, 3]
    return sk.Pose(rot, pos - rig.rest_joints[root])


def _camera_pose(rig, model_pose: sk.Pose, P: np.ndarray) -> sk.Pose:
    """A model-space pose carried into the camera space of P (camera -> model)."""
    return _model_pose(rig, model_pose, np.linalg.inv(P))


REST_AFTER_FIRST = True


def _rest_pose() -> sk.Pose:
    return sk.Pose(np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1)), np.zeros(3))


def _mean_pose(poses: list[sk.Pose]) -> sk.Pose:
    """Chordal mean of the local rotations (projected on SO(3)) and the mean root
    translation of poses in one space."""
    M = np.mean([p.rotations for p in poses], axis=0)
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U[..., :, 2] *= d[:, None]
    return sk.Pose(U @ Vt, np.mean([p.root_translation for p in poses], axis=0))


#: Joints whose turn about their own bone is dropped from the fitted poses: a twist of
#: a limb moves no joint and barely any point of its round cross-section, so one view
#: leaves it to noise (on a rigid subject the fitted twists alone made the rest-pose
#: model 1.7 mm worse in mean Chamfer, calibration body dev_m_lanky).
NO_TWIST = ("ShoulderLeft", "ElbowLeft", "ShoulderRight", "ElbowRight")
#: Joints kept at their mean over the turn: hands and feet are a few points in one
#: view, and the feet stand on the turntable (legs move only with the weight shift,
#: which the pelvis's translation carries).
HELD = ("WristLeft", "WristRight", "HipLeft", "HipRight", "KneeLeft", "KneeRight",
        "AnkleLeft", "AnkleRight", "FootLeft", "FootRight")
#: Gaussian smoothing of the poses over the frames (s.d. in degrees of the turn): a
#: person's sway is slow (postural sway of quiet standing lies below about 0.5 Hz; a
#: 30-second turn is 12 degrees a second), the per-frame error of a one-view fit is
#: not. 8 degrees (0.7 s of a 30-s turn) keeps 85% of a sway with two cycles a turn.
SMOOTH_DEG = 8.0


#: Frames fitted: one per this many degrees of the turn; the poses of the frames between
#: are interpolated (the sway is slow, see SMOOTH_DEG). 12 degrees: 30 fits a turn,
#: a third of the 90 views the reconstruction uses.
FIT_EVERY_DEG = 12.0


#: Whether the subject moved is first judged on frames about this many degrees apart
#: (every third of the fitted frames: 11 fits a turn), so that a still subject costs a
#: third of the fits.
PROBE_EVERY_DEG = 30.0


def _fitted_subset(n: int, turn_deg: float) -> np.ndarray:
    """Indices (sorted) of the frames to fit among n in turn order, FIT_EVERY_DEG apart."""
    k = int(np.ceil(max(turn_deg, 1.0) / FIT_EVERY_DEG)) + 1
    return np.unique(np.round(np.linspace(0, n - 1, min(n, max(k, 2)))).astype(int))


def _interpolate(poses: list[sk.Pose], at: np.ndarray, n: int) -> list[sk.Pose]:
    """Poses of all n frames from those of frames ``at`` (sorted): local rotations
    linearly in rotation vectors, root translations linearly (small sway angles)."""
    from scipy.spatial.transform import Rotation

    if len(at) == n:
        return list(poses)
    rv = Rotation.from_matrix(np.array([p.rotations for p in poses]).reshape(-1, 3, 3)) \
        .as_rotvec().reshape(len(poses), -1)
    tr = np.array([p.root_translation for p in poses])
    x = np.arange(n)
    rv_all = np.stack([np.interp(x, at, rv[:, c]) for c in range(rv.shape[1])], axis=1)
    tr_all = np.stack([np.interp(x, at, tr[:, c]) for c in range(3)], axis=1)
    rot = Rotation.from_rotvec(rv_all.reshape(-1, 3)).as_matrix().reshape(n, sk.NUM_JOINTS, 3, 3)
    return [sk.Pose(r, t) for r, t in zip(rot, tr_all)]


def _regularise(rig, poses: list[sk.Pose], turn_deg: float) -> list[sk.Pose]:
    """Poses (model space) with NO_TWIST twists dropped, HELD joints at their mean,
    and everything smoothed over the frames by SMOOTH_DEG (the frames in turn order,
    ``turn_deg`` spanned)."""
    from scipy.ndimage import gaussian_filter1d
    from scipy.spatial.transform import Rotation

    rot = np.array([p.rotations for p in poses])                     # (K, 18, 3, 3)
    trans = np.array([p.root_translation for p in poses])
    for name in NO_TWIST:
        j = sk.JOINT_INDEX[name]
        b = rig.rest_joints[sk.CHILDREN[j][0]] - rig.rest_joints[j]
        b /= np.linalg.norm(b)
        q = Rotation.from_matrix(rot[:, j]).as_quat()                  # x, y, z, w
        tw = np.concatenate([(q[:, :3] @ b)[:, None] * b, q[:, 3:]], axis=1)
        tw /= np.linalg.norm(tw, axis=1, keepdims=True)
        rot[:, j] = (Rotation.from_quat(q) * Rotation.from_quat(tw).inv()).as_matrix()
    mean = _mean_pose(poses)
    for name in HELD:
        rot[:, sk.JOINT_INDEX[name]] = mean.rotations[sk.JOINT_INDEX[name]]
    sigma = SMOOTH_DEG * len(poses) / max(turn_deg, 1e-6)
    if sigma > 0.3 and len(poses) > 2:
        rv = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(len(poses), -1, 3)
        rv = gaussian_filter1d(rv, sigma, axis=0, mode="nearest")
        rot = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(rot.shape)
        trans = gaussian_filter1d(trans, sigma, axis=0, mode="nearest")
    return [sk.Pose(r, t) for r, t in zip(rot, trans)]


def fit_turntable(rig, views: list[TurntableView], intrinsics: Intrinsics,
                  settings: CanonicalSettings, start: list[sk.Pose] | None = None):
    """Fit each view's pose with the articulated solver, from ``start`` (model-space
    poses, one per view) or else from the rest pose (each frame on its own: a start
    from the previous frame's fit lets errors add up over the turn). Returns
    model-space poses, the fits, seconds."""
    t0 = time.perf_counter()
    model = FitModel(rig, settings.fit)
    rest = sk.Pose(np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1)), np.zeros(3))
    poses, fits = [], []
    for k, v in enumerate(views):
        init = start[k] if start is not None else rest
        f = fit_frame(model, v.points, _camera_pose(rig, init, v.pose), intrinsics, settings.fit)
        fits.append(f)
        poses.append(_model_pose(rig, f.pose, v.pose))
    return poses, fits, time.perf_counter() - t0


#: Leg joints (hips down) whose points warp_to_rest leaves where the rigid registration
#: put them when STILL_LEGS.
_LEG_JOINTS = [sk.JOINT_INDEX[n] for n in sk.JOINT_NAMES
               if n.startswith(("Hip", "Knee", "Ankle", "Foot")) and n != "HipCenter"]
#: The legs are not warped: the feet stand on the turntable, the legs move only with
#: the weight shift, and their one-view fits are as noisy as that (drift 3-7 mm on a
#: still subject, bench_sway). Calibration body dev_m_lanky, issue-15 sway: 3.51 ->
#: 3.44 mm mean Chamfer with the legs left as registered.
STILL_LEGS = True


def warp_to_rest(rig, view: TurntableView, pose: sk.Pose, target: sk.Pose):
    """The view's points and normals warped from ``pose`` into ``target`` (both model
    space): each point takes the blended transform of its nearest posed model vertex,
    inverted, then the target's blend at that vertex. Returns points (N, 3) m, unit
    normals (N, 3), distances (N,) m to the nearest posed vertex."""
    P = view.pose
    x = view.points.astype(np.float64) @ P[:3, :3].T + P[:3, 3]
    n = view.normals.astype(np.float64) @ P[:3, :3].T
    A = _blend(rig.weights, *sk.skinning_transforms(rig.rest_joints, pose))       # (V, 3, 4)
    B = _blend(rig.weights, *sk.skinning_transforms(rig.rest_joints, target))
    posed = np.einsum("vab,vb->va", A[:, :, :3], rig.rest_vertices) + A[:, :, 3]
    dist, near = cKDTree(posed).query(x)
    # per vertex: x_target = B_lin (A_lin^-1 (x - A_t)) + B_t
    L = np.einsum("vab,vbc->vac", B[:, :, :3], np.linalg.inv(A[:, :, :3]))        # (V, 3, 3)
    t = B[:, :, 3] - np.einsum("vab,vb->va", L, A[:, :, 3])
    if STILL_LEGS:
        # the feet stand on the turntable: the legs keep the rigid registration (their
        # share of the weights blends the warp into none)
        w = np.asarray(rig.weights[:, _LEG_JOINTS].sum(axis=1)).ravel()[:, None]
        L = (1 - w[:, :, None]) * L + w[:, :, None] * np.eye(3)
        t = (1 - w) * t
    Ln, tn = L[near], t[near]
    out = np.einsum("nab,nb->na", Ln, x) + tn
    nrm = np.einsum("nab,nb->na", Ln, n)     # the blends are near rotations: L ~ L^-T
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    return out, nrm, dist


#: Whether the rest-pose model is moved to where the subject stood on average
#: (mean_stance). The registration aligns every frame to turntable frame 0, so the
#: rigid model (and the warp, which keeps the registration) sits at frame 0's stance,
#: which the sway has moved. The six calibration bodies (issue-15 sway, 90 frames,
#: rest-pose model, mean Chamfer to the true body): dev_m_lanky 3.45 -> 3.09,
#: dev_f_curvy 5.21 -> 2.96, dev_m_short_heavy 3.03 -> 2.36, dev_f_petite 4.15 -> 3.08,
#: dev_f_tall_thin 3.16 -> 2.75, dev_m_tall_athletic 4.15 -> 2.74 mm; rigid turns
#: forced through the pass 1.38 -> 1.36, 1.30 -> 1.20, 1.47 -> 1.39, 1.73 -> 1.62 (the
#: first four). A steady-speed turn (one angle a frame) was tried as well: 2.28 on
#: dev_f_curvy, worse on dev_m_lanky and dev_m_short_heavy, and a person who turns on
#: their own feet does not turn steadily: each frame keeps its own angle.
PLACE_AT_MEAN_STANCE = True


def mean_stance(poses: np.ndarray, centre: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """The rigid motion (4, 4) that carries a model at frame 0's stance to the subject's
    mean stance over the turn.

    poses (K, 4, 4): camera -> model space registrations of one fixed camera (the
    model space is frame 0's camera space up to the rigid poses[0]); centre (3,) m,
    model space: a point of the body (the model's centroid) about which the motions
    are averaged; up (3,) or None, model space: the
    turn's axis direction (the floor's normal: a subject turns about the vertical, on
    a turntable or on their own feet), else estimated from the rotations (the
    direction they move least). A steady turn is a rotation about one fixed axis
    (direction up, through a point fitted by least squares) by each frame's own angle
    (the rotation's twist about that axis: a turn need not be steady in speed); what
    each registration holds beyond it, D_i = P_i Q_i^-1, is the subject's sway against
    frame 0 (tilt and shift; a turn of the whole body about the vertical cannot be told
    from the turn and stays at frame 0's). Returns the mean of the D_i^-1 (chordal mean
    rotation, mean image of centre)."""
    from scipy.spatial.transform import Rotation

    W = np.asarray(poses[0], dtype=np.float64)       # model space = frame 0's camera space by W
    Wi = np.linalg.inv(W)
    P = Wi @ np.asarray(poses, dtype=np.float64)     # frame 0's the identity
    # about the body's centre (the camera and the model space are frame 0's camera space
    # both): a tilt of the subject then moves no translation by the camera's lever arm
    Tc = np.eye(4)
    Tc[:3, 3] = Wi[:3, :3] @ np.asarray(centre, dtype=np.float64) + Wi[:3, 3]
    P = np.linalg.inv(Tc) @ P @ Tc
    R, t = P[:, :3, :3], P[:, :3, 3]
    E = R - np.eye(3)
    n = np.linalg.eigh(np.einsum("kba,kbc->ac", E, E))[1][:, 0]
    if up is not None and np.linalg.norm(up) > 0:
        u = Wi[:3, :3] @ np.asarray(up, dtype=np.float64)[:3]
        n = u / np.linalg.norm(u)
    q = Rotation.from_matrix(R).as_quat()                            # x, y, z, w
    theta = 2.0 * np.arctan2(q[:, :3] @ n, q[:, 3])                  # twist about n
    Rq = Rotation.from_rotvec(theta[:, None] * n).as_matrix()        # (K, 3, 3)
    # the axis point: t_i = o + Rq_i b over the frames, the axis through -b. o + b is a
    # shift all frames share against frame 0 (frame 0's own stance is one of many);
    # fitting t_i = (I - Rq_i) a instead forces it to nothing and half of it into the
    # axis (calibration bodies, issue-15 sway: 3.17 / 3.74 / 2.52 mm instead of
    # 3.09 / 2.96 / 2.36 on dev_m_lanky / dev_f_curvy / dev_m_short_heavy)
    A = np.concatenate([np.tile(np.eye(3), (len(P), 1)), Rq.reshape(-1, 3)], axis=1)
    a = -np.linalg.lstsq(A, t.reshape(-1), rcond=None)[0][3:]
    Q = np.tile(np.eye(4), (len(P), 1, 1))
    Q[:, :3, :3] = Rq
    Q[:, :3, 3] = a - Rq @ a
    Dinv = Q @ np.linalg.inv(P)                                      # (K, 4, 4) D_i^-1
    U, _, Vt = np.linalg.svd(Dinv[:, :3, :3].mean(axis=0))
    Rm = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = Rm, Dinv[:, :3, 3].mean(axis=0)   # the centre's mean image
    return W @ Tc @ out @ np.linalg.inv(Tc) @ Wi


def fuse_in_rest_pose(vertices: np.ndarray, faces: np.ndarray, views: list[TurntableView],
                      intrinsics: Intrinsics, settings: CanonicalSettings = CanonicalSettings(),
                      turn_deg: float = 360.0,
                      tracker: np.ndarray | None = None, tick=None, *, surface,
                      distance, up: np.ndarray | None = None) -> CanonicalResult:
    """Refine the rigid model (V, 3) m / faces (F, 3) of the registered ``views`` by
    fusing them in the subject's rest pose (module docstring).

    tracker: the standard pose's tracker joints (18, 3) m in model space or None (the
    rig's starting joints); tick(fraction, message) reports progress (may raise
    Cancelled); surface(points (N, 3), normals (N, 3)) -> closed (V, 3), (F, 3): the
    reconstruction's closing step; distance(Va, Fa, Vb, Fb) -> mean symmetric Chamfer
    (m); up (3,) or None: the floor's normal (mean_stance). Returns the model (the
    rigid one when not applied; the rest-pose one at the mean stance when
    PLACE_AT_MEAN_STANCE), drift per limb and
    frames left out. Raises DepthPoseError only where build_rig does (a model the
    embedding cannot read).
    """
    from .rig import build_rig

    t0 = time.perf_counter()
    tick = tick or (lambda f, m: None)
    V, F = np.asarray(vertices, np.float64), np.asarray(faces, np.int32)
    V0, F0 = V, F
    notes: list[str] = []
    if settings.mode == "off" or not views:
        return CanonicalResult(False, V, F, {}, (), (), time.perf_counter() - t0, rigid=(V, F))
    changes: list[float] = []
    rejected: tuple = ()
    drift: dict = {}
    joints = None
    applied = False
    for it in range(settings.iterations):
        tick(it / settings.iterations, f"rest-pose fusion, round {it + 1}: rig")
        rig = build_rig(V, F, tracker)
        tick((it + 0.2) / settings.iterations, f"rest-pose fusion, round {it + 1}: "
             f"fitting the pose of the frames")
        # each round from the rest pose: the last round's poses are relative to the last
        # rig, whose rest pose is not this one's
        at = _fitted_subset(len(views), turn_deg)
        probe = at[::max(1, int(round(PROBE_EVERY_DEG / FIT_EVERY_DEG)))] if it == 0 else at
        fitted = dict(zip(probe, fit_turntable(rig, [views[k] for k in probe], intrinsics,
                                               settings)[0]))
        if it == 0:
            joints = np.array([sk.forward_kinematics(rig.rest_joints, fitted[k])[0]
                               for k in probe])
            drift = limb_drift(joints)
            upper = max(drift[k] for k in SKIP_LIMBS)
            if settings.mode == "measure" or (settings.mode == "auto"
                                              and upper < settings.skip_drift_mm):
                if settings.mode == "auto":
                    notes.append(f"the subject kept still (head and arms drifted at most "
                                 f"{upper:.0f} mm): the rigid model is kept")
                return CanonicalResult(False, V, F, drift, (), (), time.perf_counter() - t0,
                                       tuple(notes), joints, (V, F))
        rest_of = [k for k in at if k not in fitted]
        fitted.update(zip(rest_of, fit_turntable(rig, [views[k] for k in rest_of], intrinsics,
                                                 settings)[0]))
        at = np.array(sorted(fitted))
        poses = [fitted[k] for k in at]
        joints = np.array([sk.forward_kinematics(rig.rest_joints, p)[0] for p in poses])
        if it == 0:
            drift = limb_drift(joints)
        poses = _interpolate(_regularise(rig, poses, turn_deg), at, len(views))
        # the rest pose: the mean pose of the turn. The rigid model already is that
        # blurred; each later round's model is in it, and a mean there would add the
        # fit's own bias again (the model then drifts round by round)
        target = _mean_pose(poses) if it == 0 or not REST_AFTER_FIRST else _rest_pose()
        pts, nrm, bad = [], [], []
        for k, (v, p) in enumerate(zip(views, poses)):
            x, n, d = warp_to_rest(rig, v, p, target)
            share = float(np.mean(d > settings.far_m))
            if share > settings.max_unexplained:
                bad.append((k, f"moved too much to be explained: {100 * share:.0f}% of its "
                               f"points lie over {1000 * settings.far_m:.0f} mm from the fitted "
                               "body (left out of the rest-pose fusion)"))
                continue
            pts.append(x), nrm.append(n)
        rejected = tuple(bad)
        if len(pts) < max(3, len(views) // 2):
            notes.append(f"{len(bad)} of {len(views)} frames cannot be explained by a pose of "
                         "the body: the " + ("last" if applied else "rigid") + " model is kept")
            if not applied:
                rejected = ()
            break
        tick((it + 0.8) / settings.iterations, f"rest-pose fusion, round {it + 1}: surface")
        v2, f2 = surface(np.concatenate(pts), np.concatenate(nrm))
        change = 1000 * distance(v2, f2, V, F)
        changes.append(round(change, 3))
        V, F, applied = v2, f2, True
        if change < settings.converged_mm:
            break
    if applied and PLACE_AT_MEAN_STANCE:
        M = mean_stance(np.array([v.pose for v in views]), V.mean(axis=0), up)
        V = V @ M[:3, :3].T + M[:3, 3]
    return CanonicalResult(applied, V, F, drift, rejected, tuple(changes),
                           time.perf_counter() - t0, tuple(notes), joints, (V0, F0))
