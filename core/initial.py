"""The initial pose b0 of a frame's fit.

Candidates: the frame's tracker skeleton (fitted by position), the previous frame's
fit, and, with neither, an automatic start from the points alone (torso position, a
few facings). The candidate with the lowest E(b) wins; its source is reported.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from . import skeleton as sk
from .capture import Intrinsics
from .errors import DepthPoseError

@dataclass(frozen=True)
class Start:
    """A chosen start: pose, where it came from, its E(b) (m^2), notes for the user, and
    the CPD sigma (m) to begin the fit with (None: the settings' own); a rough start
    needs a wider one to find its way."""

    pose: sk.Pose
    source: str
    energy: float
    notes: tuple[str, ...] = ()
    sigma_start: float | None = None
    evaluation: object = None           # its fitmodel.Energy, to start the fit with


def choose_start(model, points: np.ndarray, intrinsics: Intrinsics,
                 tracker_joints: np.ndarray | None, previous: sk.Pose | None,
                 settings, depth: np.ndarray | None = None, data_tree=None) -> Start:
    """The best start for one frame. points (N, 3) m: the frame's body points.

    depth: the frame's raw depth (H, W) m: the candidates' E(b) then has the fit's
    free-space term (and ``evaluation`` can start the fit). data_tree: a cKDTree of the
    points' data sample (as sampled here; core.track passes both).
    """
    from .fitmodel import pose_energy, voxel_sample
    from .ik import pose_from_joints

    if len(points) < 50:
        raise DepthPoseError(f"only {len(points)} body points in view: too few to fit")
    data = points[voxel_sample(points, max(settings.data_spacing, 0.02))]
    rest = model.rig.rest_joints

    def energy(pose):
        return pose_energy(model, pose, data, intrinsics, settings, data_tree, depth)

    candidates: list[Start] = []
    if tracker_joints is not None and np.isfinite(tracker_joints).all(axis=1).sum() >= 5:
        candidates.append(_tracker_start(rest, tracker_joints, energy, pose_from_joints))
    if previous is not None:
        e = energy(previous)
        candidates.append(Start(previous, "previous frame", e.total, evaluation=e))
    if not candidates:
        candidates.append(_automatic_start(rest, model.rest_points, data, energy))
    best = min(candidates, key=lambda c: c.energy)
    return best


def _tracker_start(rest, tracker_joints, energy, pose_from_joints) -> Start:
    """The tracker's skeleton fitted by position (its gross limb errors are caught
    after the fit, by the limb restarts of fit.fit_frame)."""
    from .ik import START_TOLERANCE

    pose = pose_from_joints(rest, np.array(tracker_joints, dtype=np.float64),
                            tolerance=START_TOLERANCE)
    e = energy(pose)
    return Start(pose, "tracker skeleton", e.total, evaluation=e)


def _automatic_start(rest, rest_points, data, energy) -> Start:
    """No usable tracker or previous fit: place the rest body on the points, try facings.

    rest_points (P, 3): the rest body's surface points; their median goes 8 cm behind
    the data's median along the view ray (the camera sees the body's front).
    """
    centre = np.median(data, axis=0)
    view = centre / np.linalg.norm(centre)
    rest_centre = np.median(rest_points, axis=0)
    target = centre + 0.08 * view
    best = None
    for yaw in (0, 45, -45, 90, -90, 135, -135, 180):
        rot = np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1))
        rot[sk.ROOT] = Rotation.from_rotvec(np.radians(yaw) * np.array([0.0, 1.0, 0.0])).as_matrix()
        root = rest[sk.ROOT]
        # rotate about the body centre, then move the centre onto the target
        translation = target - rest_centre + (rot[sk.ROOT] @ (root - rest_centre) - (root - rest_centre))
        pose = sk.Pose(rot, translation)
        e = energy(pose)
        if best is None or e.total < best.energy:
            best = Start(pose, f"automatic (facing {yaw} deg)", e.total, sigma_start=0.06,
                         evaluation=e)
    return best
