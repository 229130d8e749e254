"""Smooth synthetic motions at 30 fps for depth videos with ground truth.

A motion is a sequence of poses of the generator's body (synth_body, body axes: +x
the subject's left, +y up, +z forward), built frame by frame with
synth_poses.PoseBuilder from smooth functions of time, so the truth has the
acceleration a real body has (no jitter). Each motion draws its tempo, amplitudes and
phase from a seed. The root offset of every frame keeps the supporting foot where it
stands (a soft choice of the lower ankle), so the feet do not slide in the truth; the
capture writer (synth.write_synthetic_capture ``motion=``) then puts the lowest point
of the body on the floor, as for its still poses.

Motions: ``march`` (march in place, 0.8-1.1 strides/s, thigh up 35-50 deg, opposite
arm swing), ``wave`` (right hand raised, forearm waving 1.3-2.0 Hz, 20-35 deg, a mild
sway), ``squat`` (one squat per 1.7-2.5 s, depth 0.7-1.0 of synth_poses' squat).
Calibration motions, never reported as held out: ``reach`` (both arms reach forward
and back, 0.5-0.8 Hz), ``twist`` (upper-body turn +-20-35 deg, 0.4-0.7 Hz, with a
step of the arms).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import skeleton as sk
from .poses import PoseBuilder, _lr

J = sk.JOINT_INDEX
#: Frame rate of the motions (Kinect v2 and Azure Kinect stream depth at 30 fps).
FPS = 30.0
#: The motions reported as held out (tests, bench) and those the filter is calibrated on.
HELD_OUT_MOTIONS = ("march", "wave", "squat")
CALIBRATION_MOTIONS = ("reach", "twist")
MOTIONS = HELD_OUT_MOTIONS + CALIBRATION_MOTIONS


@dataclass(frozen=True)
class Motion:
    """Poses of one motion in body axes: ``local`` (N, 18, 3, 3) local rotations
    relative to rest, ``offset`` (N, 3) m root translation (body axes, before the
    capture writer places the body), ``name``, ``fps``."""

    name: str
    local: np.ndarray
    offset: np.ndarray
    fps: float = FPS


def _bump(phase):
    """sin^2 on the positive half-wave, 0 on the negative: a lift of 0..1 whose first
    derivative is continuous (a smooth take-off and landing)."""
    s = np.sin(phase)
    return np.where(s > 0, s * s, 0.0)


def _march(b: PoseBuilder, t, p):
    phase = 2 * np.pi * p["f"] * t + p["phi"]
    for s, g, ph in (("Left", 1, 0.0), ("Right", -1, np.pi)):
        h = np.radians(p["thigh"]) * _bump(phase + ph)
        k = 2.0 * h                                      # the shank swings back twice the thigh
        b.aim("Hip" + s, _lr((0.03, -np.cos(h), np.sin(h)), g))
        b.aim("Knee" + s, _lr((0.02, -np.cos(h - k), np.sin(h - k)), g))
        b.flat_foot(s)
        a = np.radians(p["arm"]) * np.sin(phase + ph + np.pi)     # opposite arm
        b.aim("Shoulder" + s, _lr((0.25, -np.cos(a), np.sin(a)), g))
        b.aim("Elbow" + s, _lr((0.15, -np.cos(a + 0.5), np.sin(a + 0.5)), g))
    b.rotate("Head", (0, 1.0, 0), 4 * np.sin(phase))


def _wave(b: PoseBuilder, t, p):
    w = np.radians(p["amp"]) * np.sin(2 * np.pi * p["f"] * t + p["phi"])
    b.upper_body((0, 0, 1.0), 3 * np.sin(2 * np.pi * 0.3 * t + p["phi"]))
    b.aim("ShoulderRight", (-0.97, 0.15, 0.2))
    b.aim("ElbowRight", (-np.sin(w) - 0.1, np.cos(w), 0.15))
    b.rotate("WristRight", (0, 0, 1.0), 15 * np.sin(2 * np.pi * p["f"] * t + p["phi"] + 0.6))
    b.aim("ShoulderLeft", (0.2, -0.97, 0.05))
    b.rotate("Head", (0, 1.0, 0), -12)


def _squat(b: PoseBuilder, t, p):
    d = p["depth"] * (0.5 - 0.5 * np.cos(2 * np.pi * p["f"] * t + p["phi"]))
    down, fwd = np.array([0, -1.0, 0]), np.array([0, 0, 1.0])
    b.upper_body((1.0, 0, 0), 30 * d)
    for s, g in (("Left", 1), ("Right", -1)):
        thigh = (1 - d) * down + d * np.array([0.14, -0.45, 0.88])
        thigh = thigh / np.linalg.norm(thigh)
        shank = (1 - d) * down + d * np.array([0.02, -0.93, -0.36])
        # the knees go out and the shank comes back in: the ankle keeps its sideways place
        # (a planted foot does not slide; the root offset keeps the mean of the two)
        l1 = np.linalg.norm(b.rest[J["Knee" + s]] - b.rest[J["Hip" + s]])
        l2 = np.linalg.norm(b.rest[J["Ankle" + s]] - b.rest[J["Knee" + s]])
        sx = -l1 * thigh[0] / l2
        shank = np.array([sx, *(shank[1:] * np.sqrt(1 - sx * sx) / np.linalg.norm(shank[1:]))])
        b.aim("Hip" + s, _lr(thigh, g))
        b.aim("Knee" + s, _lr(shank, g))
        b.flat_foot(s)
        arm = (1 - d) * np.array([0.3, -0.95, 0.0]) + d * np.array([0.15, -0.35, 1.0])
        b.aim("Shoulder" + s, _lr(arm, g))
        b.aim("Elbow" + s, _lr(arm + 0.1 * fwd, g))


def _reach(b: PoseBuilder, t, p):
    r = 0.5 - 0.5 * np.cos(2 * np.pi * p["f"] * t + p["phi"])
    for s, g in (("Left", 1), ("Right", -1)):
        arm = (1 - r) * np.array([0.3, -0.95, 0.05]) + r * np.array([0.12, -0.05, 1.0])
        b.aim("Shoulder" + s, _lr(arm, g))
        b.aim("Elbow" + s, _lr(arm + (1 - r) * np.array([0, 0.3, 0.5]), g))
    b.upper_body((1.0, 0, 0), 12 * r)


def _twist(b: PoseBuilder, t, p):
    a = p["amp"] * np.sin(2 * np.pi * p["f"] * t + p["phi"])
    b.upper_body((0, 1.0, 0), a)
    b.rotate("Head", (0, 1.0, 0), 0.5 * a)
    for s, g in (("Left", 1), ("Right", -1)):
        b.aim("Shoulder" + s, _lr((0.35, -0.9, 0.2 + 0.01 * g * a), g))
        b.aim("Elbow" + s, _lr((0.0, -0.3, 1.0), g))


def _params(name, rng):
    u = rng.uniform
    phi = u(0, 2 * np.pi)
    if name == "march":
        return {"f": u(0.8, 1.1), "thigh": u(35, 50), "arm": u(15, 30), "phi": phi}
    if name == "wave":
        return {"f": u(1.3, 2.0), "amp": u(20, 35), "phi": phi}
    if name == "squat":
        return {"f": 1 / u(1.7, 2.5), "depth": u(0.7, 1.0), "phi": phi}
    if name == "reach":
        return {"f": u(0.5, 0.8), "phi": phi}
    if name == "twist":
        return {"f": u(0.4, 0.7), "amp": u(20, 35), "phi": phi}
    raise ValueError(f"unknown motion {name!r}; one of {', '.join(MOTIONS)}")


_BUILD = {"march": _march, "wave": _wave, "squat": _squat, "reach": _reach, "twist": _twist}
#: Softness (m) of the choice of the supporting (lower) ankle: a few mm, so the
#: support passes from foot to foot within the frames where both are down.
_SUPPORT_SOFTNESS = 0.004


def make_motion(name: str, rest_joints, frames: int, seed: int = 0) -> Motion:
    """The named motion over ``frames`` frames at 30 fps for a body whose rest joints
    (18, 3) are in body axes (synth_body.Body.joints). Deterministic for a seed."""
    if name not in _BUILD:
        raise ValueError(f"unknown motion {name!r}; one of {', '.join(MOTIONS)}")
    rest = np.asarray(rest_joints, np.float64)
    rng = np.random.default_rng([int(seed), 77, MOTIONS.index(name)])
    p = _params(name, rng)
    local = np.empty((frames, sk.NUM_JOINTS, 3, 3))
    ankles = np.empty((frames, 2, 3))
    for k in range(frames):
        b = PoseBuilder(rest)
        _BUILD[name](b, k / FPS, p)
        local[k] = b.local
        joints, _ = sk.forward_kinematics(rest, sk.Pose(b.local, np.zeros(3)))
        ankles[k] = joints[[J["AnkleLeft"], J["AnkleRight"]]]
    # keep the supporting ankle's horizontal place: weights favour the lower ankle
    w = np.exp(-(ankles[:, :, 1] - ankles[:, :, 1].min(axis=1, keepdims=True)) / _SUPPORT_SOFTNESS)
    w /= w.sum(axis=1, keepdims=True)
    vel = np.diff(ankles, axis=0)                                    # (N-1, 2, 3)
    support_vel = np.einsum("ka,kax->kx", w[1:], vel)
    offset = np.zeros((frames, 3))
    offset[1:] = -np.cumsum(support_vel, axis=0)
    offset[:, 1] = 0.0                            # the writer sets the height (lowest point)
    return Motion(name, local, offset)
