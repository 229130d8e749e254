"""The rig's rest pose as captured, as a T-pose or as an A-pose, animation unchanged.

A new rest is the captured rest posed by one rest offset ``P0`` (local rotations ``Q_j``,
world rotations ``W0_j``, no root translation): arms turned level (T) or 45 degrees
below level (A) in the subject's frontal plane, legs straight (knees unbent) in the
frontal plane at the captured stance width, every other joint as captured. A fitted
pose ``P`` (world rotations ``W_j``) becomes ``P'`` on the new rest
with world rotations ``W_j W0_j^T``, i.e. local rotations

    R'_j = W0_parent(j) R_j W0_j^T,     t' = t

so every joint lands where it did (``skeleton.forward_kinematics``): the animation is
unchanged. The rest mesh is the captured one driven into ``P0`` by the rig's LBS
weights (the weights stay). Camera axes and metres throughout, as ``core.skeleton``.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import armature as am
from . import skeleton as sk
from .errors import DepthPoseError
from .retarget import rotation_between

REST_POSES = ("captured", "t", "a")
#: Arm angle below level of the A-pose: 45 degrees, the A-pose of game and film
#: character rigs (Unreal's Manny/Quinn and MetaHuman rest arms are at about 45 degrees;
#: Mixamo's auto-rigger accepts T or A); a convention, not a fit to data.
A_POSE_ARM_DEG = 45.0

J = sk.JOINT_INDEX
_ARMS = (("ShoulderLeft", "ElbowLeft", "WristLeft", 1.0),
         ("ShoulderRight", "ElbowRight", "WristRight", -1.0))
_LEGS = (("HipLeft", "KneeLeft", "AnkleLeft", "FootLeft"),
         ("HipRight", "KneeRight", "AnkleRight", "FootRight"))


def rest_offset(rest_joints: np.ndarray, mode: str) -> sk.Pose:
    """The pose P0 that takes the captured rest skeleton (18, 3) m to rest ``mode``
    ("captured": identity, "t", "a"). DepthPoseError for another mode."""
    mode = str(mode).lower()
    if mode not in REST_POSES:
        raise DepthPoseError(f"rest pose {mode!r}: use one of {', '.join(REST_POSES)}")
    if mode == "captured":
        return sk.Pose.identity()
    rest = np.asarray(rest_joints, dtype=np.float64)
    left, up, forward = am.subject_axes(rest)
    drop = np.radians(0.0 if mode == "t" else A_POSE_ARM_DEG)
    world = np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1))
    for shoulder, elbow, wrist, side in _ARMS:
        target = np.cos(drop) * side * left - np.sin(drop) * up
        world[J[shoulder]] = rotation_between(rest[J[elbow]] - rest[J[shoulder]], target)
        world[J[elbow]] = rotation_between(rest[J[wrist]] - rest[J[elbow]], target)
        world[J[wrist]] = world[J[elbow]]               # the hand stays in line with the forearm
    for hip, knee, ankle, foot in _LEGS:
        # straight leg in the frontal plane, at the captured stance width: the hip-ankle
        # line without its forward-back part (forcing the legs vertical would close the
        # stance and push heavy thighs into each other)
        line = rest[J[ankle]] - rest[J[hip]]
        line = line - (line @ forward) * forward
        world[J[hip]] = rotation_between(rest[J[knee]] - rest[J[hip]], line)
        world[J[knee]] = rotation_between(rest[J[ankle]] - rest[J[knee]], line)
        world[J[ankle]] = world[J[knee]]                # the foot keeps its angle to the shin
        world[J[foot]] = world[J[knee]]
    parents = np.array(sk.PARENTS)
    parent_world = world[np.where(parents < 0, 0, parents)]
    parent_world[sk.ROOT] = np.eye(3)
    local = np.einsum("jba,jbc->jac", parent_world, world)           # W_parent^T W_j
    return sk.Pose(local, np.zeros(3))


def _world(pose: sk.Pose, rest: np.ndarray) -> np.ndarray:
    return sk.forward_kinematics(rest, pose)[1]


def convert_pose(pose: sk.Pose, offset: sk.Pose, captured_rest: np.ndarray) -> sk.Pose:
    """A pose of the captured rest as a pose of the new rest (module docstring)."""
    rest = np.asarray(captured_rest, dtype=np.float64)
    w0 = _world(offset, rest)
    parents = np.array(sk.PARENTS)
    w0_parent = w0[np.where(parents < 0, 0, parents)]
    w0_parent[sk.ROOT] = np.eye(3)
    local = np.einsum("jab,jbc,jdc->jad", w0_parent, np.asarray(pose.rotations, float), w0)
    return sk.Pose(local, np.asarray(pose.root_translation, float).copy())


def repose_rig(rig, mode: str):
    """(new Rig, offset P0): ``rig`` (core.rig.Rig) with its rest in ``mode``; the same
    rig and the identity for "captured". Notes, up and front are kept."""
    offset = rest_offset(rig.rest_joints, mode)
    if str(mode).lower() == "captured":
        return rig, offset
    joints, _ = sk.forward_kinematics(rig.rest_joints, offset)
    vertices = rig.posed_vertices(offset)
    note = f"rest pose: {'T' if mode.lower() == 't' else 'A'}-pose (posed from the captured rest)"
    return replace(rig, rest_vertices=vertices, rest_joints=joints,
                   notes=tuple(rig.notes) + (note,)), offset


def repose_report(report, mode: str):
    """A pipeline report (rig and each frame's fit) carried to rest ``mode``: the rig
    reposed, every fitted pose converted (joints unchanged)."""
    if report.rig is None or str(mode).lower() == "captured":
        return report
    rig, offset = repose_rig(report.rig, mode)
    rest = report.rig.rest_joints

    def converted(f):
        # a run's fits are core.results.FittedPose (pose only); a FrameFit has its start too
        if f is None:
            return None
        f = replace(f, pose=convert_pose(f.pose, offset, rest))
        if getattr(f, "init_pose", None) is not None:
            f = replace(f, init_pose=convert_pose(f.init_pose, offset, rest))
        return f

    return replace(report, rig=rig, fits=tuple(converted(f) for f in report.fits))
