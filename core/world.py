"""Camera space to the Blender world: Z up, the floor as the XY plane.

One transform, used everywhere (armature, meshes, point clouds, exporters). Without
a floor, the world is camera space turned to Blender axes (``CAMERA_TO_BLENDER``:
X right, Y away from the camera, Z up). With a floor plane ``n . x + d = 0`` in
camera space (n the unit normal pointing up, toward the room), the world is turned
so n becomes +Z and moved so the floor is z = 0, right under the camera's origin;
forward from the camera stays as close to +Y as the floor allows.
"""
from __future__ import annotations

import numpy as np

from .skeleton import CAMERA_TO_BLENDER


def camera_to_world(floor: tuple[np.ndarray, float] | None = None) -> np.ndarray:
    """(4, 4) rigid transform taking camera-space points (OpenCV, m) to world (m).

    floor: (normal (3,), offset) of the floor plane n . x + d = 0 in camera space,
    normal pointing up (against gravity); None = no floor known.
    """
    m = np.eye(4)
    if floor is None:
        m[:3, :3] = CAMERA_TO_BLENDER
        return m
    n = np.asarray(floor[0], dtype=np.float64)
    scale = np.linalg.norm(n)
    n, d = n / scale, float(floor[1]) / scale
    forward = np.array([0.0, 0.0, 1.0]) - n[2] * n           # camera +z, flattened onto the floor
    if np.linalg.norm(forward) < 1e-6:                        # camera looking straight down
        forward = np.array([0.0, -1.0, 0.0]) - n[1] * n
    y_axis = forward / np.linalg.norm(forward)
    x_axis = np.cross(y_axis, n)
    rot = np.stack((x_axis, y_axis, n))                       # rows: world axes in camera space
    m[:3, :3] = rot
    # the camera origin sits at height d above the floor (n . 0 + d = height)
    m[:3, 3] = [0.0, 0.0, d]
    return m


def floor_transform(floor) -> np.ndarray:
    """(4, 4) camera-to-world transform (:func:`camera_to_world`) for a floor plane (4,)
    camera space (n . x + d = 0, n up, as ``Background.floor_plane`` and
    ``BodyReconstruction.floor`` give it) or None (no floor seen). The one placement of
    everything a capture shows: the scan, the rig, the fitted frames and the depth clouds."""
    if floor is None:
        return camera_to_world()
    floor = np.asarray(floor, dtype=np.float64)
    return camera_to_world((floor[:3], float(floor[3])))


def apply(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform to points (..., 3)."""
    return np.asarray(points) @ transform[:3, :3].T + transform[:3, 3]


#: Camera space (OpenCV) of a subject facing the camera: head up (-y), facing -z.
FACING_UP = np.array([0.0, -1.0, 0.0])
FACING_FRONT = np.array([0.0, 0.0, -1.0])


def facing_camera(up: np.ndarray, front: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking a subject's axes in some frame (``up``, ``front``, (3,);
    left = up x front) to camera space facing the camera (up -y, front -z, left +x).
    front is made orthogonal to up; parallel axes raise DepthPoseError."""
    from .errors import DepthPoseError

    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    front = np.asarray(front, dtype=np.float64)
    front = front - up * (front @ up)
    if np.linalg.norm(front) < 1e-6:
        raise DepthPoseError("--up and --front are parallel; give two different axes")
    front = front / np.linalg.norm(front)
    source = np.stack((np.cross(up, front), up, front), axis=1)        # columns: left, up, front
    target = np.stack((np.cross(FACING_UP, FACING_FRONT), FACING_UP, FACING_FRONT), axis=1)
    return target @ source.T


def rig_to_world(up: np.ndarray, front: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(4, 4) rigid transform placing a rig in the Blender world: the subject's ``up``
    (3,) becomes +Z, ``front`` (3,) (the way the subject faces) -Y, as a character in
    Blender's front view; the body's lowest point on z = 0, its centre over the origin.
    vertices (V, 3) m: the rig's body in its own frame."""
    rot = CAMERA_TO_BLENDER @ facing_camera(up, front)   # facing camera -> Blender axes
    p = np.asarray(vertices, dtype=np.float64) @ rot.T
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = [-0.5 * (p[:, 0].min() + p[:, 0].max()), -0.5 * (p[:, 1].min() + p[:, 1].max()),
                -p[:, 2].min()]
    return m
