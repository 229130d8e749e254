"""The reconstructed body before rigging: a plain mesh object in the world.

Z up, floor z = 0, so an artist can inspect it and a saved file can go on to Build
Rig. It holds the transform it was placed with and the reconstruction's numbers.
"""
from __future__ import annotations

import bpy
import numpy as np

from . import clouds, ids
from . import mesh as _mesh
from .ids import ROLE, SOURCE, TOKEN

SCAN_ROLE = "reconstruction"
SCAN_COLLECTION = "Depth Pose Reconstruction"
SCAN_NAME = "Depth Pose Scan"
FLOOR = "depth_pose_floor"              # (4,) floor plane n.x + d = 0, camera space
WATERTIGHT = "depth_pose_watertight"
FRAMES_USED = "depth_pose_frames_used"


def find_scan(scene):
    """The reconstructed body object of ``scene``, or None."""
    return ids.find_object(scene, SCAN_ROLE, 'MESH')


def build_scan(context, vertices, faces, camera_to_world, floor=None, watertight=False,
               frames_used=(), source="", token="") -> object:
    """Replace the scene's reconstructed body with (V, 3) camera-space vertices (m) and
    (F, 3) faces, placed by ``camera_to_world`` (4, 4); the clouds are seated with it."""
    from ..core import world

    scene = context.scene
    ids.object_mode(context)
    ids.remove_collection(scene, SCAN_ROLE)
    coll = ids.new_collection(SCAN_COLLECTION, SCAN_ROLE, scene.collection)
    transform = np.asarray(camera_to_world, dtype=np.float64)
    obj = bpy.data.objects.new(SCAN_NAME, _mesh.new_mesh(SCAN_NAME,
                                                         world.apply(transform, vertices), faces))
    obj[ROLE] = SCAN_ROLE
    ids.store_transform(obj, transform)
    if floor is not None:
        obj[FLOOR] = [float(c) for c in floor]
    obj[WATERTIGHT] = bool(watertight)
    obj[FRAMES_USED] = len(frames_used)
    obj[SOURCE] = str(source)
    obj[TOKEN] = str(token)
    coll.objects.link(obj)
    clouds.seat_capture_clouds(scene, transform)
    return obj


def scan_arrays(obj) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) camera space m, faces (F, 3)) of a reconstructed body object,
    as the artist left it (triangulated)."""
    from ..core import world

    inverse = np.linalg.inv(ids.stored_transform(obj))
    return world.apply(inverse, _mesh.coords(obj.data)), _mesh.triangles(obj.data)
