"""The 18-joint ShoulderCenter skeleton: the one definition everything else uses.

Names, parents and Kinect v2 sources follow ``CAPTURE_FORMAT.md``. Camera space is
OpenCV (+x right, +y down, +z forward, metres). A pose is a rotation per joint,
expressed in camera axes relative to the rest pose, plus a root translation:

    R_world[j] = R_world[parent(j)] @ R_local[j]
    p[j]       = p[parent(j)] + R_world[parent(j)] @ (rest[j] - rest[parent(j)])
    p[root]    = rest[root] + root_translation

so joint ``j``'s rotation turns the body part from joint ``j`` toward its children
(the Blender bone named ``j``, head at joint ``j``), and bone lengths never change.
A point bound rigidly to joint ``j`` moves as ``R_world[j] @ (x - rest[j]) + p[j]``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SKELETON_NAME = "ShoulderCenter-18"

# (joint, parent, Kinect v2 source joint), parents before children.
_TABLE = (
    ("ShoulderCenter", None, "SpineShoulder"),
    ("Head", "ShoulderCenter", "Head"),
    ("Spine", "ShoulderCenter", "SpineMid"),
    ("HipCenter", "Spine", "SpineBase"),
    ("ShoulderLeft", "ShoulderCenter", "ShoulderLeft"),
    ("ElbowLeft", "ShoulderLeft", "ElbowLeft"),
    ("WristLeft", "ElbowLeft", "WristLeft"),
    ("ShoulderRight", "ShoulderCenter", "ShoulderRight"),
    ("ElbowRight", "ShoulderRight", "ElbowRight"),
    ("WristRight", "ElbowRight", "WristRight"),
    ("HipLeft", "HipCenter", "HipLeft"),
    ("KneeLeft", "HipLeft", "KneeLeft"),
    ("AnkleLeft", "KneeLeft", "AnkleLeft"),
    ("FootLeft", "AnkleLeft", "FootLeft"),
    ("HipRight", "HipCenter", "HipRight"),
    ("KneeRight", "HipRight", "KneeRight"),
    ("AnkleRight", "KneeRight", "AnkleRight"),
    ("FootRight", "AnkleRight", "FootRight"),
)

JOINT_NAMES: tuple[str, ...] = tuple(row[0] for row in _TABLE)
NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}
ROOT = 0
#: PARENTS[j] is the index of joint j's parent, -1 for the root.
PARENTS: tuple[int, ...] = tuple(-1 if p is None else JOINT_INDEX[p] for _, p, _ in _TABLE)
#: Kinect v2 joint that each of our joints is read from.
KINECT_SOURCE: dict[str, str] = {name: kinect for name, _, kinect in _TABLE}
CHILDREN: tuple[tuple[int, ...], ...] = tuple(
    tuple(c for c in range(NUM_JOINTS) if PARENTS[c] == j) for j in range(NUM_JOINTS))

#: All 25 Kinect v2 body joints, as named in skeleton files.
KINECT_V2_JOINTS: tuple[str, ...] = (
    "SpineBase", "SpineMid", "Neck", "Head", "SpineShoulder",
    "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft", "HandTipLeft", "ThumbLeft",
    "ShoulderRight", "ElbowRight", "WristRight", "HandRight", "HandTipRight", "ThumbRight",
    "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
    "HipRight", "KneeRight", "AnkleRight", "FootRight",
)

#: Left/right mirror: MIRROR[j] is the joint on the other side (itself on the midline).
MIRROR: tuple[int, ...] = tuple(
    JOINT_INDEX[n.replace("Left", "#").replace("Right", "Left").replace("#", "Right")]
    for n in JOINT_NAMES)

#: Where each bone's tail points. Blender bones need one tail per joint; a joint with a
#: single child points at it. Others (the root, HipCenter, the leaves) use a direction
#: from the table below and a length as a fraction of the reference bone's length.
#: (joint, child it points at) or (joint, (from, to) direction, reference bone (a, b), fraction)
_TAIL_CHILD = {"ShoulderCenter": "Head", "Spine": "HipCenter", "ShoulderLeft": "ElbowLeft",
               "ElbowLeft": "WristLeft", "ShoulderRight": "ElbowRight",
               "ElbowRight": "WristRight", "HipLeft": "KneeLeft", "KneeLeft": "AnkleLeft",
               "AnkleLeft": "FootLeft", "HipRight": "KneeRight", "KneeRight": "AnkleRight",
               "AnkleRight": "FootRight"}
_TAIL_EXTEND = {  # joint: (direction from, direction to, fraction of that segment's length)
    "Head": ("ShoulderCenter", "Head", 0.5),
    "HipCenter": ("Spine", "HipCenter", 0.5),
    "WristLeft": ("ElbowLeft", "WristLeft", 0.3),
    "WristRight": ("ElbowRight", "WristRight", 0.3),
    "FootLeft": ("AnkleLeft", "FootLeft", 0.4),
    "FootRight": ("AnkleRight", "FootRight", 0.4),
}


def bone_tails(joints: np.ndarray) -> np.ndarray:
    """Tail point of each joint's bone, for armatures and drawing.

    joints: (18, 3) joint positions, metres. Returns (18, 3), metres; every tail is
    at least 1 cm from its head.
    """
    joints = np.asarray(joints, dtype=np.float64)
    tails = np.empty_like(joints)
    for name, j in JOINT_INDEX.items():
        if name in _TAIL_CHILD:
            tails[j] = joints[JOINT_INDEX[_TAIL_CHILD[name]]]
        else:
            a, b, fraction = _TAIL_EXTEND[name]
            d = joints[JOINT_INDEX[b]] - joints[JOINT_INDEX[a]]
            tails[j] = joints[j] + fraction * d
        if np.linalg.norm(tails[j] - joints[j]) < 0.01:
            tails[j] = joints[j] + np.array([0.0, -0.01, 0.0])
    return tails


def weight_segments(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Line segments of the body each joint's rotation moves, for skinning weights.

    A joint owns the segments from itself to each child (the root owns the neck, the
    upper trunk and both clavicles; HipCenter the pelvis) and its bone tail (a leaf's
    hand, foot or head). joints: (18, 3) m. Returns owners (S,) int, starts (S, 3),
    ends (S, 3), metres.
    """
    joints = np.asarray(joints, dtype=np.float64)
    tails = bone_tails(joints)
    owners, starts, ends = [], [], []
    for j in range(NUM_JOINTS):
        targets = [joints[c] for c in CHILDREN[j]]
        if JOINT_NAMES[j] in _TAIL_EXTEND:
            targets.append(tails[j])
        for t in targets:
            owners.append(j)
            starts.append(joints[j])
            ends.append(t)
    return np.array(owners), np.array(starts), np.array(ends)


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """Distance of each joint to its parent. joints: (..., 18, 3) m -> (..., 18) m (root 0)."""
    joints = np.asarray(joints, dtype=np.float64)
    parents = np.array(PARENTS)
    parents[ROOT] = ROOT
    return np.linalg.norm(joints - joints[..., parents, :], axis=-1)


def kinect_to_opencv(points: np.ndarray) -> np.ndarray:
    """Kinect SDK camera space (+x sensor's left, +y up) to OpenCV camera space.

    points: (..., 3) metres. The map is its own inverse.
    """
    return np.asarray(points, dtype=np.float64) * np.array([-1.0, -1.0, 1.0])


opencv_to_kinect = kinect_to_opencv

#: Camera space (OpenCV) to Blender world axes: X right, Y away from the camera, Z up.
#: x_blender = CAMERA_TO_BLENDER @ x_camera. A rotation (det +1).
CAMERA_TO_BLENDER = np.array([[1.0, 0.0, 0.0],
                              [0.0, 0.0, 1.0],
                              [0.0, -1.0, 0.0]])


def joints_from_kinect(kinect_joints: dict[str, np.ndarray]) -> np.ndarray:
    """Our 18 joints from a dict of Kinect v2 joint name -> (3,) position.

    Returns (18, 3) float64 in the input's units and axes; joints whose Kinect source
    is absent or not finite are NaN.
    """
    out = np.full((NUM_JOINTS, 3), np.nan)
    for j, name in enumerate(JOINT_NAMES):
        p = kinect_joints.get(KINECT_SOURCE[name])
        if p is not None:
            p = np.asarray(p, dtype=np.float64).reshape(3)
            if np.all(np.isfinite(p)):
                out[j] = p
    return out


@dataclass(frozen=True)
class Pose:
    """A pose of the 18-joint rig.

    rotations: (18, 3, 3) local joint rotations, camera axes, relative to rest.
    root_translation: (3,) metres, displacement of the root joint from rest.
    """

    rotations: np.ndarray
    root_translation: np.ndarray

    @staticmethod
    def identity() -> "Pose":
        return Pose(np.tile(np.eye(3), (NUM_JOINTS, 1, 1)), np.zeros(3))


def forward_kinematics(rest_joints: np.ndarray, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Posed joint positions and world rotations.

    rest_joints: (18, 3) metres. Returns joints (18, 3) metres and world rotations
    (18, 3, 3) (camera axes, relative to rest).
    """
    rest = np.asarray(rest_joints, dtype=np.float64)
    local = np.asarray(pose.rotations, dtype=np.float64)
    if rest.shape != (NUM_JOINTS, 3) or local.shape != (NUM_JOINTS, 3, 3):
        raise ValueError(f"expected rest joints (18, 3) and rotations (18, 3, 3), "
                         f"got {rest.shape} and {local.shape}")
    world = np.empty_like(local)
    joints = np.empty_like(rest)
    world[ROOT] = local[ROOT]
    joints[ROOT] = rest[ROOT] + pose.root_translation
    for j in range(1, NUM_JOINTS):  # parents come first in the table
        p = PARENTS[j]
        world[j] = world[p] @ local[j]
        joints[j] = joints[p] + world[p] @ (rest[j] - rest[p])
    return joints, world


def skinning_transforms(rest_joints: np.ndarray, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint rigid transforms that take rest points to posed points.

    Returns R (18, 3, 3) and T (18, 3) with ``x_posed = R[j] @ x_rest + T[j]`` for a
    point bound rigidly to joint j (metres).
    """
    joints, world = forward_kinematics(rest_joints, pose)
    translations = joints - np.einsum("jab,jb->ja", world, np.asarray(rest_joints, float))
    return world, translations


def skeleton_up(skeleton) -> np.ndarray | None:
    """(3,) unit "up" of a standing tracker skeleton (18, 3) m (ankles or hips to head
    and shoulders), or None when too few joints are tracked."""
    J = JOINT_INDEX
    if skeleton is None:
        return None
    s = np.asarray(skeleton, dtype=np.float64)
    top = [s[J[n]] for n in ("Head", "ShoulderCenter") if np.isfinite(s[J[n]]).all()]
    low = [s[J[n]] for n in ("AnkleLeft", "AnkleRight") if np.isfinite(s[J[n]]).all()] or \
        [s[J[n]] for n in ("HipLeft", "HipRight", "HipCenter") if np.isfinite(s[J[n]]).all()]
    if not top or not low:
        return None
    v = np.mean(top, axis=0) - np.mean(low, axis=0)
    n = np.linalg.norm(v)
    return v / n if n > 0.2 else None
