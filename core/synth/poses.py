"""Poses for synthetic captures: the standard pose (the A-pose rest) and 10 harder ones.

Poses are built in the body frame of :mod:`body` (+x subject's left, +y up,
+z forward) by aiming bones at directions, then jittered. Rotations are local,
relative to rest, in body axes; :func:`to_camera_axes` conjugates them into camera
axes as :class:`skeleton.Pose` expects.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .. import skeleton as sk

J = sk.JOINT_INDEX
#: The varied poses, in the order frames cycle through them.
POSE_NAMES = ("arm_raise", "forward_reach", "boxing_guard", "arms_crossed", "squat",
              "step", "twist_lean", "kick", "wave", "hands_on_hips")
#: Bone direction of each joint: toward this child (None: no bone to aim).
_AIM_CHILD = {"ShoulderLeft": "ElbowLeft", "ElbowLeft": "WristLeft",
              "ShoulderRight": "ElbowRight", "ElbowRight": "WristRight",
              "HipLeft": "KneeLeft", "KneeLeft": "AnkleLeft", "AnkleLeft": "FootLeft",
              "HipRight": "KneeRight", "KneeRight": "AnkleRight", "AnkleRight": "FootRight"}


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _axis_angle(axis, deg):
    return Rotation.from_rotvec(_unit(axis) * np.radians(deg)).as_matrix()


def _min_rotation(a, b):
    """Smallest rotation (3, 3) taking unit direction a to unit direction b."""
    a, b = _unit(a), _unit(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        return _axis_angle(perp, 180.0)
    return _axis_angle(axis, np.degrees(np.arctan2(s, c)))


class PoseBuilder:
    """Local rotations (18, 3, 3), body axes, built joint by joint, parents first."""

    def __init__(self, rest_joints):
        self.rest = np.asarray(rest_joints, dtype=np.float64)
        self.local = np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1))

    def world(self, j):
        """World rotation of joint j (body axes) from the local rotations so far."""
        chain = []
        while j >= 0:
            chain.append(j)
            j = sk.PARENTS[j]
        R = np.eye(3)
        for k in reversed(chain):
            R = R @ self.local[k]
        return R

    def aim(self, name, direction, blend=1.0):
        """Turn joint ``name``'s bone (toward its child) to point along ``direction``
        (body axes, after the parents' rotations), by the smallest rotation."""
        j, c = J[name], J[_AIM_CHILD[name]]
        parent = self.world(sk.PARENTS[j])
        current = parent @ self.local[j] @ (self.rest[c] - self.rest[j])
        R = _min_rotation(current, direction)
        if blend != 1.0:
            R = Rotation.from_matrix(R).__pow__(blend).as_matrix()
        self.local[j] = parent.T @ R @ parent @ self.local[j]

    def rotate(self, name, axis, deg):
        """Rotate joint ``name`` (and everything below it) about ``axis`` (body axes)."""
        j = J[name]
        parent = self.world(sk.PARENTS[j])
        self.local[j] = parent.T @ _axis_angle(axis, deg) @ parent @ self.local[j]

    def upper_body(self, axis, deg):
        """Turn the chest, arms and head about the Spine joint's bone, keeping the
        pelvis and legs: the root turns by +deg and Spine by -deg."""
        self.rotate("ShoulderCenter", axis, deg)
        self.rotate("Spine", axis, -deg)

    def flat_foot(self, side):
        """Make the foot's world orientation the rest one (sole flat on the floor)."""
        j = J["Ankle" + side]
        self.local[j] = self.world(sk.PARENTS[j]).T

    def jitter(self, rng, deg):
        """Small random rotation (normal, ``deg`` degrees s.d. per axis) at every joint."""
        for j in range(1, sk.NUM_JOINTS):
            self.local[j] = Rotation.from_rotvec(np.radians(rng.normal(0, deg, 3))).as_matrix() \
                @ self.local[j]


def _lr(v, sgn):
    """Mirror a left-side direction to the right side (sgn -1)."""
    return np.array([sgn * v[0], v[1], v[2]])


def build_pose(name, rest_joints, rng, amount=1.0, jitter_deg=4.0):
    """Local rotations (18, 3, 3), body axes, of the named pose.

    ``amount`` in about [0.8, 1.1] scales each aim toward the pose; ``rng`` jitters.
    """
    b = PoseBuilder(rest_joints)
    a = amount
    x, up, fwd = np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    if name == "arm_raise":
        b.aim("ShoulderRight", (-0.35, 0.93, 0.12), a)
        b.aim("ElbowRight", (-0.22, 0.95, 0.18), a)
        b.aim("ShoulderLeft", (0.22, -0.97, 0.08), a)
        b.aim("ElbowLeft", (0.12, -0.9, 0.4), a)
        b.rotate("Head", x, -10 * a)
    elif name == "forward_reach":
        b.upper_body(x, 15 * a)
        for s, g in (("Left", 1), ("Right", -1)):
            b.aim("Shoulder" + s, _lr((0.12, -0.05, 1.0), g), a)
            b.aim("Elbow" + s, _lr((0.04, 0.02, 1.0), g), a)
    elif name == "boxing_guard":
        b.upper_body(x, 8 * a)
        for s, g, h in (("Left", 1, 0.0), ("Right", -1, -0.08)):
            b.aim("Shoulder" + s, _lr((0.25, -0.75 + h, 0.55), g), a)
            b.aim("Elbow" + s, _lr((-0.35, 0.75 + h, 0.5), g), a)
        b.aim("HipLeft", (0.08, -1.0, 0.22), a)
        b.aim("KneeLeft", (0.05, -1.0, -0.05), a)
        b.aim("HipRight", (-0.1, -1.0, -0.12), a)
        b.aim("KneeRight", (-0.05, -1.0, -0.3), a)
        b.flat_foot("Left"), b.flat_foot("Right")
    elif name == "arms_crossed":
        b.aim("ShoulderLeft", (0.3, -0.85, 0.45), a)
        b.aim("ElbowLeft", (-0.95, 0.12, 0.3), a)
        b.aim("ShoulderRight", (-0.3, -0.8, 0.5), a)
        b.aim("ElbowRight", (0.95, -0.15, 0.45), a)
        b.rotate("Head", x, 8 * a)
    elif name == "squat":
        b.upper_body(x, 30 * a)
        for s, g in (("Left", 1), ("Right", -1)):
            b.aim("Hip" + s, _lr((0.14, -0.45, 0.88), g), a)
            b.aim("Knee" + s, _lr((0.02, -0.93, -0.36), g), a)
            b.flat_foot(s)
            b.aim("Shoulder" + s, _lr((0.15, -0.35, 1.0), g), a)
            b.aim("Elbow" + s, _lr((0.05, -0.1, 1.0), g), a)
    elif name == "step":
        b.aim("HipLeft", (0.05, -0.93, 0.36), a)
        b.aim("KneeLeft", (0.03, -0.99, 0.1), a)
        b.flat_foot("Left")
        b.aim("HipRight", (-0.05, -0.95, -0.3), a)
        b.aim("KneeRight", (-0.03, -0.9, -0.43), a)
        b.aim("ShoulderRight", (-0.15, -0.9, 0.4), a)
        b.aim("ElbowRight", (-0.1, -0.6, 0.8), a)
        b.aim("ShoulderLeft", (0.15, -0.93, -0.3), a)
        b.aim("ElbowLeft", (0.1, -0.95, 0.2), a)
    elif name == "twist_lean":
        b.upper_body(up, 35 * a)
        b.upper_body(fwd, -15 * a)
        b.rotate("Head", up, -20 * a)
        b.aim("ShoulderLeft", (0.5, -0.85, 0.15), a)
        b.aim("ShoulderRight", (-0.3, -0.6, 0.75), a)
        b.aim("ElbowRight", (0.1, -0.2, 1.0), a)
    elif name == "kick":
        b.upper_body(x, -10 * a)
        b.aim("HipRight", (-0.05, -0.45, 0.9), a)
        b.aim("KneeRight", (-0.03, -0.6, 0.8), a)
        b.aim("KneeLeft", (0.0, -1.0, -0.12), a)
        b.flat_foot("Left")
        b.aim("ShoulderLeft", (0.75, -0.55, 0.1), a)
        b.aim("ShoulderRight", (-0.7, -0.5, -0.3), a)
    elif name == "wave":
        b.aim("ShoulderRight", (-0.97, 0.1, 0.2), a)
        b.aim("ElbowRight", (-0.15, 0.97, 0.15), a)
        b.rotate("WristRight", fwd, 25 * (1 if rng.random() < 0.5 else -1) * a)
        b.aim("ShoulderLeft", (0.2, -0.97, 0.05), a)
        b.rotate("Head", up, -15 * a)
    elif name == "hands_on_hips":
        for s, g in (("Left", 1), ("Right", -1)):
            b.aim("Shoulder" + s, _lr((0.55, -0.75, -0.3), g), a)
            b.aim("Elbow" + s, _lr((-0.45, -0.75, 0.4), g), a)
            b.rotate("Wrist" + s, _lr((0, 0, 1.0), g), -25 * a)
    else:
        raise ValueError(f"unknown pose {name!r}; one of {POSE_NAMES}")
    b.jitter(rng, jitter_deg)
    return b.local


def sway_rotations(rest_joints, n_frames, rng, deg=1.0):
    """Local rotations (N, 18, 3, 3), body axes: the slow sway of a person standing on
    a turntable (arms and head, about ``deg`` degrees; the torso and legs stay rigid,
    so the feet do not slide), smooth over the turn."""
    t = np.arange(n_frames) / max(n_frames, 1) * 2 * np.pi
    out = np.tile(np.eye(3), (n_frames, sk.NUM_JOINTS, 1, 1))
    if deg <= 0:
        return out
    names = ("Head", "ShoulderLeft", "ElbowLeft", "ShoulderRight", "ElbowRight",
             "WristLeft", "WristRight")
    for name in names:
        phase = rng.uniform(0, 2 * np.pi, (3, 2))
        amp = rng.normal(0, deg, (3, 2))
        rv = (amp[:, 0, None] * np.sin(t + phase[:, 0, None])
              + amp[:, 1, None] * np.sin(2 * t + phase[:, 1, None]))
        out[:, J[name]] = Rotation.from_rotvec(np.radians(rv.T)).as_matrix()
    return out


@dataclass(frozen=True)
class Sway:
    """How much a subject standing on a turntable moves over the turn: the peak
    rotation (degrees) of each shoulder and elbow (``arms_deg``), of the head
    (``head_deg``) and of the chest against the pelvis (``torso_deg``), and the peak
    sideways shift (m) of the pelvis with the feet planted (``shift_m``). Each is a
    smooth curve over the turn (one and two cycles per turn, random phases and axes)
    scaled so that its largest value is the amplitude. The issue 15 sway (what people
    standing on a turntable do): ``Sway(4.0, 5.0, 2.0, 0.01)``."""

    arms_deg: float = 0.0
    head_deg: float = 0.0
    torso_deg: float = 0.0
    shift_m: float = 0.0

    @property
    def rigid(self) -> bool:
        return not any((self.arms_deg, self.head_deg, self.torso_deg, self.shift_m))


#: The sway people really have on a turntable (issue 15).
ISSUE_15_SWAY = Sway(arms_deg=4.0, head_deg=5.0, torso_deg=2.0, shift_m=0.01)
_SWAY_ARMS = ("ShoulderLeft", "ElbowLeft", "ShoulderRight", "ElbowRight")


def _smooth_curves(t, rng, dims):
    """(N, dims) smooth periodic curves over the turn (t (N,) radians), one and two
    cycles per turn with random phases and weights, each scaled to a peak norm of 1."""
    phase = rng.uniform(0, 2 * np.pi, (dims, 2))
    amp = rng.normal(0, 1, (dims, 2))
    c = (amp[:, 0, None] * np.sin(t + phase[:, 0, None])
         + amp[:, 1, None] * np.sin(2 * t + phase[:, 1, None])).T
    peak = np.linalg.norm(c, axis=1).max() if len(c) else 0.0
    return c / peak if peak > 0 else c


def turntable_sway(rest_joints, n_frames, rng, sway: Sway):
    """Local rotations (N, 18, 3, 3) and root offsets (N, 3) m, body axes, of a subject
    swaying on a turntable as ``sway`` says, smooth over the turn.

    The chest turns about the Spine joint against the pelvis (the root, ShoulderCenter,
    by R and Spine by R^T; the offset keeps the Spine joint and everything below in
    place); the weight shift moves the body sideways (body x) by up to ``shift_m`` and
    tilts the legs at the hips so that the feet stay where they stand (the ankles
    turn back, the soles stay flat). rest_joints (18, 3) m, body axes.
    """
    rest = np.asarray(rest_joints, dtype=np.float64)
    t = np.arange(n_frames) / max(n_frames, 1) * 2 * np.pi
    rot = np.tile(np.eye(3), (n_frames, sk.NUM_JOINTS, 1, 1))
    offset = np.zeros((n_frames, 3))
    for name in ("Head",) + _SWAY_ARMS:
        deg = sway.head_deg if name == "Head" else sway.arms_deg
        rv = _smooth_curves(t, rng, 3) * deg
        if deg > 0:
            rot[:, J[name]] = Rotation.from_rotvec(np.radians(rv)).as_matrix()
    root, spine = J["ShoulderCenter"], J["Spine"]
    rv = _smooth_curves(t, rng, 3) * sway.torso_deg
    if sway.torso_deg > 0:
        R = Rotation.from_rotvec(np.radians(rv)).as_matrix()
        # the head and arms sway on top of the chest: their local rotations stay local
        rot[:, root] = R
        rot[:, spine] = np.transpose(R, (0, 2, 1))
        lever = rest[spine] - rest[root]
        offset += lever - np.einsum("nab,b->na", R, lever)
    s = _smooth_curves(t, rng, 1)[:, 0] * sway.shift_m
    if sway.shift_m > 0:
        offset[:, 0] += s
        for side in ("Left", "Right"):
            hip, ankle = J["Hip" + side], J["Ankle" + side]
            leg = rest[hip, 1] - rest[ankle, 1]                 # hip above ankle, m
            ang = -np.arcsin(np.clip(s / leg, -1, 1))           # feet back under the shift
            Rz = Rotation.from_rotvec(np.outer(ang, [0, 0, 1.0])).as_matrix()
            rot[:, hip] = Rz
            rot[:, ankle] = np.transpose(Rz, (0, 2, 1))
    return rot, offset


def to_camera_axes(local_body, body_to_camera):
    """Conjugate local rotations (..., 18, 3, 3) from body axes into camera axes."""
    A = np.asarray(body_to_camera, dtype=np.float64)
    return np.einsum("ab,...bc,dc->...ad", A, local_body, A)
