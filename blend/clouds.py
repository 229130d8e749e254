"""The imported capture: one point-cloud object per depth frame.

The clouds hold camera coordinates (OpenCV camera space, metres); their object
transform is the scene's one camera-to-world transform, the same the scan and the rig
are placed with (:func:`seat_capture_clouds`, :func:`capture_transform`), so a fitted
body lies on its own depth points. Pose frame k is shown on scene frame
``first_frame + k`` only; turntable frames sit in a hidden sub-collection.
"""
from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np

from . import ids
from . import mesh as _mesh
from .ids import FIRST_FRAME, INDEX, ROLE, SEQUENCE, SOURCE

CAPTURE_ROLE = "capture"
FRAME_ROLE = "frame"              # on each cloud object
CAPTURE_COLLECTION = "Depth Pose Capture"
POINTS_GROUP = "Depth Pose Points"
POINTS_ROLE = "points_display"
POINT_RADIUS = 0.004  # metres; display only (a 4 mm dot is visible at 2-3 m, not a blob)


# ---- arrays ---------------------------------------------------------------------------

def subsample_depth(depth: np.ndarray, stride: int) -> np.ndarray:
    """Keep every ``stride``-th pixel in both directions (from pixel 0), zero the rest.

    depth: (H, W) metres, 0 = no reading. Returns a new (H, W) array, so pixel
    coordinates (and back-projection) are unchanged.
    """
    out = np.zeros_like(depth)
    out[::stride, ::stride] = depth[::stride, ::stride]
    return out


def frame_points_camera(capture, frame, stride: int) -> np.ndarray:
    """(N, 3) camera-space points (m) of one frame's valid pixels on the stride grid."""
    depth = subsample_depth(capture.depth(frame), stride)
    return capture.intrinsics.back_project(depth)


# ---- what the scene holds -------------------------------------------------------------

@dataclass(frozen=True)
class CaptureState:
    """What the scene's imported capture holds (for panels and reports)."""

    source: str
    turntable: int
    poses: int
    first_frame: int


def find_capture_collection(scene):
    """The capture collection this add-on made in ``scene``, or None."""
    return ids.find_collection(scene, CAPTURE_ROLE)


def capture_state(scene) -> CaptureState | None:
    root = find_capture_collection(scene)
    if root is None:
        return None
    counts = {"turntable": 0, "poses": 0}
    for obj in root.all_objects:
        if obj.get(ROLE) == FRAME_ROLE and obj.get(SEQUENCE) in counts:
            counts[obj[SEQUENCE]] += 1
    return CaptureState(source=str(root.get(SOURCE, "")), turntable=counts["turntable"],
                        poses=counts["poses"], first_frame=int(root.get(FIRST_FRAME, 1)))


def pose_objects(scene) -> dict:
    """{pose frame number: its cloud object} of the scene's imported capture."""
    root = find_capture_collection(scene)
    if root is None:
        return {}
    return {int(o[INDEX]): o for o in root.all_objects
            if o.get(ROLE) == FRAME_ROLE and o.get(SEQUENCE) == "poses"}


def remove_capture_collection(scene) -> bool:
    """Delete the previous import of ``scene``; the user's things inside are kept."""
    return ids.remove_collection(scene, CAPTURE_ROLE)


# ---- building ----------------------------------------------------------------------------

def points_node_group():
    """Shared Geometry Nodes group that draws a vertex-only mesh as points.

    Blender does not draw loose vertices in Object Mode; this makes the clouds visible
    (and renderable) without changing the mesh data that later stages read.
    """
    group = ids.find_datablock(bpy.data.node_groups, POINTS_ROLE, 'GeometryNodeTree')
    if group is not None:
        return group
    group = bpy.data.node_groups.new(POINTS_GROUP, 'GeometryNodeTree')
    group[ROLE] = POINTS_ROLE
    group.interface.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    group.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    radius = group.interface.new_socket("Radius", in_out='INPUT', socket_type='NodeSocketFloat')
    radius.default_value = POINT_RADIUS
    radius.min_value = 0.0
    if hasattr(group, "is_modifier"):
        group.is_modifier = True
    nodes, links = group.nodes, group.links
    node_in = nodes.new('NodeGroupInput')
    node_out = nodes.new('NodeGroupOutput')
    to_points = nodes.new('GeometryNodeMeshToPoints')
    node_in.location, to_points.location, node_out.location = (-300, 0), (0, 0), (300, 0)
    links.new(node_in.outputs["Geometry"], to_points.inputs["Mesh"])
    links.new(node_in.outputs["Radius"], to_points.inputs["Radius"])
    links.new(to_points.outputs["Points"], node_out.inputs["Geometry"])
    return group


def point_cloud_object(name: str, points: np.ndarray, collection, group=None,
                       transform: np.ndarray | None = None):
    """A vertex-only mesh object holding ``points`` (N, 3) m, placed by ``transform``
    (4, 4; camera to world for a capture's clouds, identity by default)."""
    obj = bpy.data.objects.new(name, _mesh.new_mesh(name, points))
    obj[ROLE] = FRAME_ROLE
    if transform is not None:
        obj.matrix_world = ids.matrix(transform)
    if group is not None:
        obj.modifiers.new(POINTS_GROUP, 'NODES').node_group = group
    collection.objects.link(obj)
    return obj


def show_only_on_frame(obj, frame: int) -> None:
    """Keyframe viewport and render visibility: shown on ``frame`` only (constant keys)."""
    for path in ("hide_viewport", "hide_render"):
        for f, hidden in ((frame - 1, True), (frame, False), (frame + 1, True)):
            setattr(obj, path, hidden)
            obj.keyframe_insert(path, frame=f)


def build_capture_collection(scene, source: str, turntable: list, poses: list,
                             first_frame: int, camera_to_world: np.ndarray):
    """Replace the scene's previous import with one point-cloud object per frame.

    turntable, poses: lists of (frame index, (N, 3) camera-space points, m), placed in
    the world by ``camera_to_world`` (4, 4). Pose frame k is shown only on scene frame
    ``first_frame + k``; turntable frames go to a sub-collection that is hidden (eye
    off, render off). Returns the new collection.
    """
    remove_capture_collection(scene)
    root = ids.new_collection(CAPTURE_COLLECTION, CAPTURE_ROLE, scene.collection)
    root[SOURCE] = source
    root[FIRST_FRAME] = first_frame
    ids.store_transform(root, camera_to_world)
    group = points_node_group()
    for sequence, frames, title, label in (("turntable", turntable, "Turntable", "Turntable"),
                                           ("poses", poses, "Poses", "Pose")):
        coll = ids.new_collection(f"Depth Pose {title}", sequence, root)
        for index, points in frames:
            obj = point_cloud_object(f"{label} {index:04d}", points, coll, group,
                                     camera_to_world)
            obj[SEQUENCE] = sequence
            obj[INDEX] = index
            if sequence == "poses":
                show_only_on_frame(obj, first_frame + index)
        if sequence == "turntable":
            coll.hide_render = True
            for view_layer in scene.view_layers:
                layer_coll = ids.layer_collection(view_layer.layer_collection, coll)
                if layer_coll is not None:
                    layer_coll.hide_viewport = True
    return root


# ---- one transform for clouds, scan and rig ---------------------------------------------

def seat_capture_clouds(scene, camera_to_world: np.ndarray) -> None:
    """Place the imported clouds with ``camera_to_world`` (4, 4), the transform the scan
    and the rig are shown with, so a fitted body lies on its own depth points."""
    root = find_capture_collection(scene)
    if root is None:
        return
    ids.store_transform(root, camera_to_world)
    m = ids.matrix(camera_to_world)
    for obj in root.all_objects:
        if obj.get(ROLE) == FRAME_ROLE:
            obj.matrix_world = m


def capture_transform(scene) -> np.ndarray | None:
    """(4, 4) camera-to-world transform the scene shows its capture with: the rig's, else
    the scan's, else the imported clouds' (None when the scene has none of them)."""
    for placed in (ids.find_object(scene, "armature", 'ARMATURE'),
                   ids.find_object(scene, "reconstruction", 'MESH'),
                   find_capture_collection(scene)):
        transform = ids.stored_transform(placed)
        if transform is not None:
            return transform
    return None
