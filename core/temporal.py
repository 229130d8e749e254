"""Temporal filtering of a fitted sequence: jitter removed without lag.

Offline, so the filter can look both ways: a Gaussian over neighbouring frames
(zero phase, no lag), per joint on unit quaternions (signs made continuous, then
renormalised) and on the root translation, each frame weighted by how well it fitted
(1 / rmse^2) so a poor frame borrows from its neighbours more than it lends.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from . import skeleton as sk


def smooth_poses(poses: list[sk.Pose], sigma_frames: float,
                 rmse: np.ndarray | None = None) -> list[sk.Pose]:
    """Smoothed copies of consecutive poses; sigma_frames <= 0 returns them unchanged.

    poses: P poses of consecutive frames; rmse: (P,) m, the fits' RMSE (weights).
    """
    n = len(poses)
    if sigma_frames <= 0 or n < 2:
        return list(poses)
    quats = np.stack([Rotation.from_matrix(p.rotations).as_quat() for p in poses])   # (P, 18, 4)
    for k in range(1, n):                      # continuous signs along time, per joint
        flip = np.einsum("ja,ja->j", quats[k], quats[k - 1]) < 0
        quats[k, flip] *= -1
    trans = np.stack([p.root_translation for p in poses])                              # (P, 3)
    conf = np.ones(n) if rmse is None else 1.0 / np.maximum(np.asarray(rmse, float), 1e-3) ** 2
    radius = int(np.ceil(3 * sigma_frames))
    offsets = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 * (offsets / sigma_frames) ** 2)
    out = []
    for k in range(n):
        idx = k + offsets
        ok = (idx >= 0) & (idx < n)
        w = kernel[ok] * conf[idx[ok]]
        w /= w.sum()
        q = np.einsum("t,tja->ja", w, quats[idx[ok]])
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        out.append(sk.Pose(Rotation.from_quat(q).as_matrix(), w @ trans[idx[ok]]))
    return out


# ----------------------------------------------------------------------------------
# Clean motion: a smoothing spline on rotations, cut-off in Hz, robust to lost frames

#: Robust weights: a frame whose joint is further than this many robust deviations
#: (1.4826 MAD of the residuals over the run) from the spline gets no weight (Tukey's
#: biweight). Calibrated on the calibration videos (bench_motion.py: reach 101, twist
#: 102, march 101, true rig, 5 Hz): the textbook 4.685 took fast real motion (a
#: march's knee lift) for outliers, foot sliding 1.7 -> 2.4 mm/frame and MPJPE +0.1
#: mm against no robust weights; 8 and 12 gave 6.42 / 6.37 mm on march and the best
#: sliding; 12 still zeroes a limb 0.8 rad off (80 deviations of 0.01 rad noise).
_TUKEY_C = 12.0
#: A frame's weight (1 / rmse^2, over the run's median) is at least this: a run of
#: frames the fit explains poorly (a held-out march's knee lifts, RMSE 35-50 mm against
#: 8) still carries its motion; at 1 / rmse^2 alone (0.04) the spline drew a straight
#: line through a 12-frame knee lift (the lifted foot 73 mm off). 0.25 is a frame
#: fitted twice as badly as the median.
_MIN_CONFIDENCE = 0.25
#: Re-weighting rounds of the robust spline (the weights settle in 2-3).
_ROBUST_ROUNDS = 3


def spline_lambda(cutoff_hz: float, fps: float) -> float:
    """Penalty of the discrete smoothing spline (second differences) whose gain is 1/2
    at ``cutoff_hz``: the filter's gain is 1 / (1 + 16 lam sin^4(pi f / fps))."""
    x = np.sin(np.pi * min(cutoff_hz / fps, 0.5))
    return 1.0 / (16.0 * x ** 4)


def _spline(y: np.ndarray, w: np.ndarray, lam: float) -> np.ndarray:
    """Minimiser x (P, C) of sum_t w_t |x_t - y_t|^2 + lam sum_t |x_{t-1} - 2 x_t + x_{t+1}|^2
    for every column of y (P, C), w (P,) >= 0, one banded solve (Whittaker smoother)."""
    from scipy.linalg import solveh_banded

    n = len(y)
    if n < 3:
        return y.copy()
    # D^T D of the second-difference operator, by bands (no n x n matrix: long videos)
    d0 = np.full(n, 6.0)
    d0[[0, -1]], d0[[1, -2]] = 1.0, 5.0
    d1 = np.full(n - 1, -4.0)
    d1[[0, -1]] = -2.0
    if n == 3:
        d0, d1 = np.array([1.0, 4.0, 1.0]), np.array([-2.0, -2.0])
    bands = np.zeros((3, n))                           # upper form for solveh_banded
    bands[2] = lam * d0 + w
    bands[1, 1:] = lam * d1
    bands[0, 2:] = lam
    return solveh_banded(bands, w[:, None] * y)


def clean_motion(poses: list[sk.Pose], cutoff_hz: float, fps: float = 30.0,
                 rmse: np.ndarray | None = None, return_lost: bool = False):
    """Poses of consecutive frames with the jitter above ``cutoff_hz`` removed and the
    motion below it kept (gain 1/2 at the cut-off, 0.97 at 0.4 x the cut-off).

    A discrete smoothing spline (no lag, offline) per joint on unit quaternions (signs
    made continuous, then renormalised) and on the root translation, weighed by how well
    each frame fitted (1 / rmse^2, normalised to its median) and made robust: a frame
    whose joint sits far from the spline (a lost frame, a limb off) gets Tukey weights
    and is bridged from its neighbours instead of pulling them. cutoff_hz <= 0 or fewer
    than 3 poses: unchanged. poses: P poses; rmse: (P,) m; fps: frames per second.
    return_lost: also return (P,) bool, the frames with a joint the robust weights gave
    up on (further than _TUKEY_C deviations: bridged from the neighbours).
    """
    n = len(poses)
    if cutoff_hz <= 0 or n < 3:
        return (list(poses), np.zeros(n, bool)) if return_lost else list(poses)
    quats = np.stack([Rotation.from_matrix(p.rotations).as_quat() for p in poses])   # (P, 18, 4)
    for k in range(1, n):
        flip = np.einsum("ja,ja->j", quats[k], quats[k - 1]) < 0
        quats[k, flip] *= -1
    trans = np.stack([p.root_translation for p in poses])                              # (P, 3)
    conf = np.ones(n) if rmse is None else 1.0 / np.maximum(np.asarray(rmse, float), 1e-3) ** 2
    conf = np.maximum(conf / np.median(conf), _MIN_CONFIDENCE)
    lam = spline_lambda(cutoff_hz, fps)
    # channels: 18 joints x 4 quaternion components, then the translation (in metres,
    # scaled by 1 / 0.5 m so a 1 cm step weighs as a 1.1 deg turn of a 0.5 m limb)
    y = np.concatenate([quats.reshape(n, -1), trans / 0.5], axis=1)                    # (P, 75)
    groups = [slice(4 * j, 4 * j + 4) for j in range(sk.NUM_JOINTS)] + [slice(72, 75)]
    w = np.tile(conf[:, None], (1, len(groups)))                                       # (P, 19)
    x = np.empty_like(y)
    for _ in range(_ROBUST_ROUNDS + 1):
        for g, sl in enumerate(groups):
            x[:, sl] = _spline(y[:, sl], w[:, g], lam)
        r = np.stack([np.linalg.norm(y[:, sl] - x[:, sl], axis=1) for sl in groups], 1)
        scale = 1.4826 * np.median(r, axis=0) + 1e-6                                   # (19,)
        u = np.clip(r / (_TUKEY_C * scale), 0, 1)
        w = conf[:, None] * (1 - u ** 2) ** 2 + 1e-6
    q = x[:, :72].reshape(n, sk.NUM_JOINTS, 4)
    q /= np.linalg.norm(q, axis=2, keepdims=True)
    out = [sk.Pose(Rotation.from_quat(q[k]).as_matrix(), x[k, 72:] * 0.5) for k in range(n)]
    return (out, (u >= 1).any(axis=1)) if return_lost else out


# ----------------------------------------------------------------------------------
# Motion metrics against the truth (bench and tests)

#: A true foot is in contact when within this height of the floor (m) ...
CONTACT_HEIGHT = 0.02
#: ... and slower than this (m/frame): the lead's definition of a planted foot.
CONTACT_SPEED = 0.005
FEET = (sk.JOINT_INDEX["FootLeft"], sk.JOINT_INDEX["FootRight"])


def mpjpe(est: np.ndarray, true: np.ndarray) -> float:
    """Mean per-joint position error, mm, of joints (P, 18, 3) m (NaN frames skipped)."""
    d = np.linalg.norm(np.asarray(est, float) - np.asarray(true, float), axis=-1)
    return float(1000 * np.nanmean(d))


def acceleration(joints: np.ndarray) -> np.ndarray:
    """Second differences (P-2, 18, 3) m/frame^2 of joints (P, 18, 3) m."""
    j = np.asarray(joints, float)
    return j[2:] - 2 * j[1:-1] + j[:-2]


def acceleration_error(est: np.ndarray, true: np.ndarray) -> float:
    """Mean over joints and frames of |a_est - a_true|, mm/frame^2 (P >= 3 frames)."""
    d = np.linalg.norm(acceleration(est) - acceleration(true), axis=-1)
    return float(1000 * np.nanmean(d))


def contact_frames(true: np.ndarray, floor_plane: np.ndarray) -> np.ndarray:
    """(P-1, 2) bool: between frames k and k+1 the true foot (FootLeft, FootRight) is
    planted: within CONTACT_HEIGHT of its standing height at both frames and moving
    less than CONTACT_SPEED. The standing height is the foot joint's lowest height over
    the floor (n . x + d = 0, n up) in the sequence: the joint sits above the sole
    (2.2 cm in the generator's body), so "within 2 cm of the floor" is read as within
    2 cm of where the joint is when the foot is down."""
    f = np.asarray(true, float)[:, FEET]                           # (P, 2, 3)
    n, d = np.asarray(floor_plane[:3], float), float(floor_plane[3])
    h = f @ n + d
    low = (h - h.min(axis=0)) < CONTACT_HEIGHT
    speed = np.linalg.norm(np.diff(f, axis=0), axis=-1)
    return low[1:] & low[:-1] & (speed < CONTACT_SPEED)


def foot_sliding(est: np.ndarray, true: np.ndarray, floor_plane: np.ndarray) -> float:
    """Mean horizontal speed, mm/frame, of the estimated feet over the frames where the
    true foot is planted (contact_frames); NaN when it never is."""
    n = np.asarray(floor_plane[:3], float)
    v = np.diff(np.asarray(est, float)[:, FEET], axis=0)           # (P-1, 2, 3)
    horiz = np.linalg.norm(v - (v @ n)[..., None] * n, axis=-1)
    c = contact_frames(true, floor_plane)
    return float(1000 * np.nanmean(horiz[c])) if c.any() else float("nan")
