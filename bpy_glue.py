"""Conversions between core arrays and Blender data: the one place that writes bpy data.

Operators gather settings, call ``core``, and hand the arrays to a function here.
Everything this add-on creates carries the ID property ``depth_pose_role`` so it can
find and replace its own data and never touch the user's.

Axes: core works in OpenCV camera space (metres); the Blender world is given by the
one transform ``core.world.camera_to_world`` (without a floor: X right, Y away from
the camera, Z up). The rig stores the transform it was built with (see the rig section).
"""
from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np

from .core import world as _world

ROLE = "depth_pose_role"          # ID property: what this data is to the add-on
SEQUENCE = "depth_pose_sequence"  # on frame objects: "turntable" or "poses"
INDEX = "depth_pose_index"        # on frame objects: frame number in its sequence
SOURCE = "depth_pose_source"      # on the capture collection: folder it came from
FIRST_FRAME = "depth_pose_first_frame"  # on the capture collection: scene frame of pose 0

CAPTURE_COLLECTION = "Depth Pose Capture"
POINTS_GROUP = "Depth Pose Points"
POINT_RADIUS = 0.004  # metres; display only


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


# ---- finding and removing our own data -------------------------------------------------

@dataclass(frozen=True)
class CaptureState:
    """What the scene's imported capture holds (for panels and reports)."""

    source: str
    turntable: int
    poses: int
    first_frame: int


def find_capture_collection(scene):
    """The capture collection this add-on made in ``scene``, or None."""
    for coll in scene.collection.children_recursive:
        if coll.get(ROLE) == "capture":
            return coll
    return None


def capture_state(scene) -> CaptureState | None:
    root = find_capture_collection(scene)
    if root is None:
        return None
    counts = {"turntable": 0, "poses": 0}
    for obj in root.all_objects:
        if obj.get(ROLE) == "frame" and obj.get(SEQUENCE) in counts:
            counts[obj[SEQUENCE]] += 1
    return CaptureState(source=str(root.get(SOURCE, "")), turntable=counts["turntable"],
                        poses=counts["poses"], first_frame=int(root.get(FIRST_FRAME, 1)))


def remove_capture_collection(scene) -> bool:
    """Delete the previous import of ``scene`` (its collections, objects, meshes, actions).

    Anything of the user's that was put inside (objects, collections) is moved to the
    scene collection instead of being deleted or orphaned. Returns whether there was one.
    """
    root = find_capture_collection(scene)
    if root is None:
        return False
    ours = [root] + [c for c in root.children_recursive if c.get(ROLE)]
    ours_set = set(ours)
    top = scene.collection
    doomed = []
    for coll in ours:
        for child in coll.children:
            if child not in ours_set and child.name not in top.children:
                top.children.link(child)
        for obj in coll.objects:
            if obj.get(ROLE) == "frame":
                doomed.append(obj)
            elif all(c in ours_set for c in obj.users_collection):
                top.objects.link(obj)
    ids = set(doomed)
    for obj in doomed:
        if obj.data is not None and obj.data.users == 1:
            ids.add(obj.data)
        adt = obj.animation_data
        if adt is not None and adt.action is not None and adt.action.users == 1:
            ids.add(adt.action)
    bpy.data.batch_remove(list(ids))
    bpy.data.batch_remove(ours)
    return True


# ---- building ----------------------------------------------------------------------------

def points_node_group():
    """Shared Geometry Nodes group that draws a vertex-only mesh as points.

    Blender does not draw loose vertices in Object Mode; this makes the clouds visible
    (and renderable) without changing the mesh data that later stages read.
    """
    for group in bpy.data.node_groups:
        if group.get(ROLE) == "points_display" and group.bl_idname == 'GeometryNodeTree':
            return group
    group = bpy.data.node_groups.new(POINTS_GROUP, 'GeometryNodeTree')
    group[ROLE] = "points_display"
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
    mesh = bpy.data.meshes.new(name)
    points = np.ascontiguousarray(points, dtype=np.float32)
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", points.ravel())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    obj[ROLE] = "frame"
    if transform is not None:
        obj.matrix_world = _matrix(transform)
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


def _layer_collection(layer_coll, coll):
    if layer_coll.collection == coll:
        return layer_coll
    for child in layer_coll.children:
        found = _layer_collection(child, coll)
        if found is not None:
            return found
    return None


def _new_collection(name: str, role: str, parent):
    coll = bpy.data.collections.new(name)
    coll[ROLE] = role
    parent.children.link(coll)
    return coll


def _matrix(transform: np.ndarray):
    from mathutils import Matrix

    return Matrix(np.asarray(transform, dtype=np.float64).reshape(4, 4).tolist())


def build_capture_collection(scene, source: str, turntable: list, poses: list,
                             first_frame: int, camera_to_world: np.ndarray):
    """Replace the scene's previous import with one point-cloud object per frame.

    turntable, poses: lists of (frame index, (N, 3) camera-space points, m), placed in
    the world by ``camera_to_world`` (4, 4): the clouds keep camera coordinates and
    their object transform is the scene's one camera-to-world transform (see
    :func:`seat_capture_clouds`). Pose frame k is shown only on scene frame
    ``first_frame + k``; turntable frames go to a sub-collection that is hidden (eye
    off, render off). Returns the new collection.
    """
    remove_capture_collection(scene)
    root = _new_collection(CAPTURE_COLLECTION, "capture", scene.collection)
    root[SOURCE] = source
    root[FIRST_FRAME] = first_frame
    root[CAMERA_TO_WORLD] = np.asarray(camera_to_world, np.float64).ravel().tolist()
    group = points_node_group()
    for sequence, frames, title, label in (("turntable", turntable, "Turntable", "Turntable"),
                                           ("poses", poses, "Poses", "Pose")):
        coll = _new_collection(f"Depth Pose {title}", sequence, root)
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
                layer_coll = _layer_collection(view_layer.layer_collection, coll)
                if layer_coll is not None:
                    layer_coll.hide_viewport = True
    return root


def seat_capture_clouds(scene, camera_to_world: np.ndarray) -> None:
    """Place the imported clouds with ``camera_to_world`` (4, 4), the transform the scan
    and the rig are shown with, so a fitted body lies on its own depth points."""
    root = find_capture_collection(scene)
    if root is None:
        return
    root[CAMERA_TO_WORLD] = np.asarray(camera_to_world, np.float64).ravel().tolist()
    matrix = _matrix(camera_to_world)
    for obj in root.all_objects:
        if obj.get(ROLE) == "frame":
            obj.matrix_world = matrix


def capture_transform(scene) -> np.ndarray | None:
    """(4, 4) camera-to-world transform the scene shows its capture with: the rig's, else
    the scan's, else the imported clouds' (None when the scene has none of them)."""
    rig = find_rig(scene)
    if rig is not None and CAMERA_TO_WORLD in rig.armature:
        return rig_transform(rig.armature)
    scan = find_scan(scene)
    if scan is not None and CAMERA_TO_WORLD in scan:
        return rig_transform(scan)
    root = find_capture_collection(scene)
    if root is not None and CAMERA_TO_WORLD in root:
        return np.asarray(root[CAMERA_TO_WORLD], dtype=np.float64).reshape(4, 4)
    return None


# ---- the rig: armature, body mesh, vertex-group weights, poses -------------------------
#
# Conventions (bone rolls, the pose <-> basis formulas) are in core/armature.py. The
# armature object stays at the world origin unrotated, so armature space is world space;
# the camera-to-world transform the rig was built with is stored on the armature object
# (CAMERA_TO_WORLD) and every conversion uses that same transform.

RIG_COLLECTION = "Depth Pose Rig"
ARMATURE_NAME = "Depth Pose Armature"
BODY_NAME = "Depth Pose Body"
CAMERA_TO_WORLD = "depth_pose_camera_to_world"  # on the armature object: (4, 4) row-major


@dataclass(frozen=True)
class RigObjects:
    """The armature object and the skinned body mesh object it deforms."""

    armature: object
    body: object


def find_rig(scene) -> RigObjects | None:
    """The rig this add-on built in ``scene`` (armature + body), or None."""
    for obj in scene.objects:
        if obj.type == 'ARMATURE' and obj.get(ROLE) == "armature":
            body = next((c for c in obj.children if c.get(ROLE) == "body"), None)
            if body is not None:
                return RigObjects(obj, body)
    return None


def remove_rig_collection(scene) -> bool:
    """Delete this add-on's previous rig in ``scene`` (objects, armature, mesh, actions).

    The user's own objects put inside the collection move to the scene collection.
    Returns whether there was one.
    """
    root = next((c for c in scene.collection.children_recursive if c.get(ROLE) == "rig"), None)
    if root is None:
        return False
    ids = {root}
    for obj in root.objects:
        if obj.get(ROLE) in ("armature", "body"):
            ids.add(obj)
            if obj.data is not None and obj.data.users == 1:
                ids.add(obj.data)
            adt = obj.animation_data
            if adt is not None and adt.action is not None and adt.action.users == 1:
                ids.add(adt.action)
        elif all(c == root for c in obj.users_collection):
            scene.collection.objects.link(obj)
    for child in root.children:
        if child.name not in scene.collection.children:
            scene.collection.children.link(child)
    bpy.data.batch_remove(list(ids))
    return True


def _object_mode(context) -> None:
    obj = context.view_layer.objects.active
    if obj is not None and obj.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')


def build_rig(context, rig, camera_to_world: np.ndarray) -> RigObjects:
    """Build the armature and skinned body of a core Rig, replacing a previous one.

    rig: ``core.rig.Rig`` (camera space, metres); camera_to_world: (4, 4) from
    ``core.world.camera_to_world``. The armature has one bone per joint (name, head at
    the joint, tail at ``skeleton.bone_tails``, parent as the skeleton, rolls as in
    core/armature.py) and its rest pose is the rig's standard pose. The body mesh has
    one vertex group per bone holding ``rig.weights``, an Armature modifier, and the
    armature as parent. Must run on the main thread.
    """
    from .core import armature as am
    from .core import world
    from .core.skeleton import JOINT_NAMES, PARENTS

    scene = context.scene
    _object_mode(context)
    remove_rig_collection(scene)
    coll = _new_collection(RIG_COLLECTION, "rig", scene.collection)
    transform = np.asarray(camera_to_world, dtype=np.float64)
    heads, tails, frames = am.rig_bone_frames(world.apply(transform, rig.rest_joints))

    arm_data = bpy.data.armatures.new(ARMATURE_NAME)
    arm = bpy.data.objects.new(ARMATURE_NAME, arm_data)
    arm[ROLE] = "armature"
    arm[CAMERA_TO_WORLD] = transform.ravel().tolist()
    arm.show_in_front = True
    coll.objects.link(arm)
    for obj in context.view_layer.objects:
        if obj is not None:  # the view layer lists removed objects until it syncs
            obj.select_set(False)
    context.view_layer.objects.active = arm
    arm.select_set(True)
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        bones = []
        for j, name in enumerate(JOINT_NAMES):
            eb = arm_data.edit_bones.new(name)
            eb.head, eb.tail = heads[j], tails[j]
            eb.align_roll(frames[j][:, 2])  # local Z toward the subject's front (or up)
            eb.use_deform = True
            bones.append(eb)
        for j, eb in enumerate(bones):
            if PARENTS[j] >= 0:
                eb.parent = bones[PARENTS[j]]
                eb.use_connect = bool(np.allclose(tails[PARENTS[j]], heads[j], atol=1e-6))
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
    for pb in arm.pose.bones:
        pb.rotation_mode = 'QUATERNION'

    mesh = bpy.data.meshes.new(BODY_NAME)
    mesh.from_pydata(world.apply(transform, rig.rest_vertices).astype(np.float32), [],
                     np.asarray(rig.faces, dtype=np.int32))
    if hasattr(mesh, "shade_smooth"):
        mesh.shade_smooth()
    mesh.update()
    body = bpy.data.objects.new(BODY_NAME, mesh)
    body[ROLE] = "body"
    coll.objects.link(body)
    body.parent = arm  # object parent, identity inverse: both at the world origin
    write_weights(body, rig.weights)
    mod = body.modifiers.new("Armature", 'ARMATURE')
    mod.object = arm
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False
    mod.use_deform_preserve_volume = False  # plain LBS, as the fit uses
    seat_capture_clouds(scene, transform)
    return RigObjects(arm, body)


def write_weights(body, weights) -> None:
    """Replace the joints' vertex groups of ``body`` with ``weights`` (V, 18), CSR or dense.

    One ``VertexGroup.add`` call per distinct weight value of a group (all vertices
    of equal weight at once), not one per vertex.
    """
    import scipy.sparse as sp

    from .core.skeleton import JOINT_NAMES

    csc = sp.csc_matrix(weights, dtype=np.float64)
    n_vertices = len(body.data.vertices)
    if csc.shape != (n_vertices, len(JOINT_NAMES)):
        raise ValueError(f"weights {csc.shape} do not fit a mesh of {n_vertices} vertices")
    for name in JOINT_NAMES:
        old = body.vertex_groups.get(name)
        if old is not None:
            body.vertex_groups.remove(old)
    for j, name in enumerate(JOINT_NAMES):
        group = body.vertex_groups.new(name=name)
        rows = csc.indices[csc.indptr[j]:csc.indptr[j + 1]]
        values = csc.data[csc.indptr[j]:csc.indptr[j + 1]].astype(np.float32)
        keep = values > 0
        rows, values = rows[keep], values[keep]
        order = np.argsort(values, kind="stable")
        rows, values = rows[order], values[order]
        starts = np.flatnonzero(np.r_[True, values[1:] != values[:-1]])
        for run, start in enumerate(starts):
            end = starts[run + 1] if run + 1 < len(starts) else len(values)
            group.add(rows[start:end].tolist(), float(values[start]), 'REPLACE')


def read_weights(body, normalize: bool = True):
    """The joints' vertex-group weights of ``body`` as CSR (V, 18), as an artist left them.

    Groups not named after a joint are ignored. normalize: rows scaled to sum to 1
    (as Blender's Armature modifier does); vertices in no joint group stay all-zero.
    """
    import scipy.sparse as sp

    from .core.skeleton import JOINT_INDEX, NUM_JOINTS

    to_joint = {g.index: JOINT_INDEX[g.name] for g in body.vertex_groups if g.name in JOINT_INDEX}
    rows, cols, vals = [], [], []
    for v in body.data.vertices:
        for g in v.groups:
            j = to_joint.get(g.group)
            if j is not None and g.weight > 0:
                rows.append(v.index)
                cols.append(j)
                vals.append(g.weight)
    n = len(body.data.vertices)
    w = sp.csr_matrix((np.asarray(vals, np.float64), (rows, cols)), shape=(n, NUM_JOINTS))
    w.sum_duplicates()
    if normalize:
        total = np.asarray(w.sum(axis=1)).ravel()
        scale = np.divide(1.0, total, out=np.zeros(n), where=total > 0)
        w = sp.diags(scale) @ w
    return sp.csr_matrix(w)


def rig_transform(armature) -> np.ndarray:
    """(4, 4) camera-to-world transform the armature was built with."""
    return np.asarray(armature[CAMERA_TO_WORLD], dtype=np.float64).reshape(4, 4)


def bone_frames(armature) -> np.ndarray:
    """(18, 3, 3) rest rotations of the joints' bones in armature space (columns X, Y, Z),
    as Blender stores them (after an artist's edits to the rest pose).

    Blender's float32 bone matrices are orthonormal only to about 1e-5; they are
    projected onto the nearest rotation so pose conversions round-trip exactly.
    """
    from .core.skeleton import JOINT_NAMES

    bones = armature.data.bones
    m = np.stack([np.array(bones[name].matrix_local, dtype=np.float64)[:3, :3]
                  for name in JOINT_NAMES])
    u, _, vt = np.linalg.svd(m)
    return u @ vt


def rig_from_objects(rig_objects: RigObjects, fallback_weights=None):
    """A core Rig read back from Blender: camera space, rest joints from the bone heads,
    the body's rest vertices, faces and its painted (normalised) vertex-group weights.

    Vertices the artist left in no group get the row of ``fallback_weights`` (V, 18)
    when given, else the joint nearest to them.
    """
    import scipy.sparse as sp

    from .core import skinning, world
    from .core.rig import Rig
    from .core.skeleton import JOINT_NAMES

    arm, body = rig_objects.armature, rig_objects.body
    inverse = np.linalg.inv(rig_transform(arm))
    bones = arm.data.bones
    heads = np.array([bones[name].head_local for name in JOINT_NAMES], dtype=np.float64)
    from .blend.reshape import rest_shape_coords

    vertices = world.apply(inverse, rest_shape_coords(body))  # with the artist's shape keys
    faces = _mesh_triangles(body.data)
    joints = world.apply(inverse, heads)
    weights = read_weights(body).tolil()
    empty = np.flatnonzero(np.diff(weights.tocsr().indptr) == 0)
    if len(empty):
        if fallback_weights is not None:
            weights[empty] = sp.csr_matrix(fallback_weights)[empty]
        else:
            nearest = np.argmin(skinning.joint_distances(vertices[empty], joints), axis=1)
            weights[empty, nearest] = 1.0
    return Rig(rest_vertices=vertices, faces=faces, rest_joints=joints,
               weights=sp.csr_matrix(weights))


def _pose_bone_order(armature) -> np.ndarray:
    from .core.skeleton import JOINT_INDEX

    return np.array([JOINT_INDEX[pb.name] for pb in armature.pose.bones])


def set_pose(armature, pose) -> None:
    """Pose the armature's bones as the core ``pose`` (local rotations, camera axes)."""
    from .core import armature as am
    from .core.skeleton import ROOT

    quats, loc = am.pose_to_basis(pose.rotations, pose.root_translation,
                                  rig_transform(armature)[:3, :3], bone_frames(armature))
    order = _pose_bone_order(armature)
    locations = np.zeros((len(order), 3))
    locations[order == ROOT] = loc
    bones = armature.pose.bones
    bones.foreach_set("rotation_quaternion", quats[order].astype(np.float32).ravel())
    bones.foreach_set("location", locations.astype(np.float32).ravel())
    bones.foreach_set("scale", np.ones(3 * len(order), np.float32))
    armature.update_tag()


def get_pose(armature):
    """The core Pose of the armature's current pose-bone values."""
    from .core import armature as am
    from .core.skeleton import NUM_JOINTS, ROOT

    order = _pose_bone_order(armature)
    n = len(order)
    q = np.empty(4 * n, np.float32)
    loc = np.empty(3 * n, np.float32)
    armature.pose.bones.foreach_get("rotation_quaternion", q)
    armature.pose.bones.foreach_get("location", loc)
    quats = np.empty((NUM_JOINTS, 4))
    quats[order] = q.reshape(-1, 4)
    root_loc = loc.reshape(-1, 3)[order == ROOT][0].astype(np.float64)
    return am.pose_from_basis(quats, root_loc, rig_transform(armature)[:3, :3],
                              bone_frames(armature))


def evaluated_vertices(obj, depsgraph) -> np.ndarray:
    """(V, 3) world positions of ``obj``'s vertices after its modifiers (float64)."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        co = _mesh_coords(mesh)
    finally:
        evaluated.to_mesh_clear()
    m = np.array(evaluated.matrix_world, dtype=np.float64)
    return co @ m[:3, :3].T + m[:3, 3]


# ---- the reconstructed body (before rigging) -------------------------------------------
#
# The complete body of the turntable, as a plain mesh object in the world (Z up, floor
# z = 0), so an artist can inspect it and a saved file can go on to Build Rig. It holds
# the transform it was placed with (CAMERA_TO_WORLD) and the reconstruction's numbers.

SCAN_COLLECTION = "Depth Pose Reconstruction"
SCAN_NAME = "Depth Pose Scan"
FLOOR = "depth_pose_floor"              # (4,) floor plane n.x + d = 0, camera space
WATERTIGHT = "depth_pose_watertight"
FRAMES_USED = "depth_pose_frames_used"
TOKEN = "depth_pose_token"              # matches the session cache to the data it came from


def find_scan(scene):
    """The reconstructed body object of ``scene``, or None."""
    for obj in scene.objects:
        if obj.type == 'MESH' and obj.get(ROLE) == "reconstruction":
            return obj
    return None


def _remove_role_collection(scene, role: str) -> None:
    root = next((c for c in scene.collection.children_recursive if c.get(ROLE) == role), None)
    if root is None:
        return
    ids = {root}
    for obj in root.objects:
        if obj.get(ROLE):
            ids.add(obj)
            if obj.data is not None and obj.data.users == 1:
                ids.add(obj.data)
        elif all(c == root for c in obj.users_collection):
            scene.collection.objects.link(obj)
    bpy.data.batch_remove(list(ids))


def build_scan(context, vertices, faces, camera_to_world, floor=None, watertight=False,
               frames_used=(), source="", token="") -> object:
    """Replace the scene's reconstructed body with (V, 3) camera-space vertices, faces."""
    from .core import world

    scene = context.scene
    _object_mode(context)
    _remove_role_collection(scene, "reconstruction")
    coll = _new_collection(SCAN_COLLECTION, "reconstruction", scene.collection)
    transform = np.asarray(camera_to_world, dtype=np.float64)
    mesh = bpy.data.meshes.new(SCAN_NAME)
    mesh.from_pydata(world.apply(transform, vertices).astype(np.float32), [],
                     np.asarray(faces, dtype=np.int32))
    mesh.update()
    obj = bpy.data.objects.new(SCAN_NAME, mesh)
    obj[ROLE] = "reconstruction"
    obj[CAMERA_TO_WORLD] = transform.ravel().tolist()
    if floor is not None:
        obj[FLOOR] = [float(c) for c in floor]
    obj[WATERTIGHT] = bool(watertight)
    obj[FRAMES_USED] = len(frames_used)
    obj[SOURCE] = str(source)
    obj[TOKEN] = str(token)
    coll.objects.link(obj)
    seat_capture_clouds(scene, transform)
    return obj


def scan_arrays(obj) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) camera space m, faces (F, 3)) of a reconstructed body object,
    as the artist left it (triangulated)."""
    from .core import world

    inverse = np.linalg.inv(rig_transform(obj))
    return world.apply(inverse, _mesh_coords(obj.data)), _mesh_triangles(obj.data)


def _mesh_coords(mesh) -> np.ndarray:
    """(V, 3) float64 local vertex coordinates of a Mesh, read in bulk."""
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def _mesh_triangles(mesh) -> np.ndarray:
    """(F, 3) int32 vertex indices of a Mesh's triangulation (its loop triangles)."""
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3)


def scan_floor(obj):
    """(4,) floor plane stored on a reconstructed body object, or None."""
    value = obj.get(FLOOR)
    return None if value is None else np.asarray(list(value), dtype=np.float64)


# ---- fitted poses on the rig ------------------------------------------------------------

FIT_FRAMES = "depth_pose_fit_frames"     # on the armature: capture pose frames with a key
FIT_RMSE = "depth_pose_fit_rmse"         # ... and their RMSE in metres (same order)
RESULTS = "depth_pose_results"           # ... results folder the fit wrote (or "")


def pose_first_frame(scene, armature=None) -> int:
    """Scene frame of capture pose frame 0: the imported capture's, else the rig's,
    else the scene start."""
    root = find_capture_collection(scene)
    if root is not None and FIRST_FRAME in root:
        return int(root[FIRST_FRAME])
    if armature is not None and FIRST_FRAME in armature:
        return int(armature[FIRST_FRAME])
    return int(scene.frame_start)


@dataclass(frozen=True)
class FitState:
    """What the rig's fit holds: capture frame numbers keyed, their RMSE (m), where."""

    frames: tuple[int, ...]
    rmse: tuple[float, ...]
    first_frame: int
    results: str

    @property
    def mean_rmse(self) -> float:
        return float(np.mean(self.rmse)) if self.rmse else float("nan")


def fit_state(armature) -> FitState | None:
    if armature is None or FIT_FRAMES not in armature:
        return None
    return FitState(frames=tuple(int(f) for f in armature[FIT_FRAMES]),
                    rmse=tuple(float(r) for r in armature.get(FIT_RMSE, ())),
                    first_frame=int(armature.get(FIRST_FRAME, 1)),
                    results=str(armature.get(RESULTS, "")))


def key_fits(scene, armature, fitted: dict, first_frame: int, replace_all: bool,
             results: str = "") -> FitState:
    """Key the fitted poses on the armature: one keyframe per capture pose frame.

    fitted: {capture pose frame number: (core Pose, rmse m)}. replace_all: drop the keys
    of frames not in ``fitted`` (a fit of every frame); else merge with the keys of
    earlier fits (a fit of one frame). Frame k goes to scene frame ``first_frame + k``;
    the scene's frame range is set to the keyed frames.
    """
    from . import anim

    state = fit_state(armature)
    merged: dict[int, tuple] = {}
    if not replace_all and state is not None and state.first_frame == first_frame:
        keyed_frames, poses = anim.read_pose_keys(armature)
        rmse = dict(zip(state.frames, state.rmse))
        for f, pose in zip(keyed_frames, poses):
            k = int(round(f)) - first_frame
            if k in rmse:
                merged[k] = (pose, rmse[k])
    merged.update(fitted)
    order = sorted(merged)
    if not order:
        raise ValueError("no fitted frames to key")
    anim.write_pose_keys(armature, [merged[k][0] for k in order], scene=scene,
                         frames=[first_frame + k for k in order])
    armature[FIT_FRAMES] = order
    armature[FIT_RMSE] = [float(merged[k][1]) for k in order]
    armature[FIRST_FRAME] = int(first_frame)
    if results or replace_all:
        armature[RESULTS] = str(results)
    return fit_state(armature)


# ---- baking the completed body -----------------------------------------------------------

COMPLETED_COLLECTION = "Depth Pose Completed"


def _completed_collection(scene):
    for coll in scene.collection.children_recursive:
        if coll.get(ROLE) == "completed":
            return coll
    return _new_collection(COMPLETED_COLLECTION, "completed", scene.collection)


def bake_completed(context, rig_objects: RigObjects, scene_frames, first_frame: int,
                   progress=None) -> list:
    """New mesh objects holding the evaluated (posed) body at each scene frame.

    Each is a plain mesh (no modifiers, no rig) with the body's materials, at the
    world origin, named after its capture pose frame, in the "Depth Pose Completed"
    collection; earlier bakes are kept (an artist may have sculpted them). The scene
    returns to the frame it was on. progress(i) after each frame.
    """
    scene = context.scene
    body = rig_objects.body
    coll = _completed_collection(scene)
    current = scene.frame_current
    made = []
    try:
        for i, frame in enumerate(scene_frames):
            scene.frame_set(int(frame))
            depsgraph = context.evaluated_depsgraph_get()
            evaluated = body.evaluated_get(depsgraph)
            k = int(frame) - first_frame
            mesh = bpy.data.meshes.new_from_object(evaluated, preserve_all_data_layers=False,
                                                   depsgraph=depsgraph)
            mesh.name = f"Completed {k:04d}"
            obj = bpy.data.objects.new(mesh.name, mesh)
            obj.matrix_world = body.matrix_world
            obj[ROLE] = "completed_body"
            obj[INDEX] = k
            obj[CAMERA_TO_WORLD] = list(rig_objects.armature[CAMERA_TO_WORLD])
            coll.objects.link(obj)
            made.append(obj)
            if progress is not None:
                progress(i + 1)
    finally:
        scene.frame_set(current)
    return made


def mesh_world_arrays(obj, depsgraph) -> tuple[np.ndarray, np.ndarray]:
    """World vertices (V, 3) m and triangles (F, 3) of a mesh object as evaluated
    (modifiers applied), read in bulk."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        m = np.array(evaluated.matrix_world, dtype=np.float64)
        return _mesh_coords(mesh) @ m[:3, :3].T + m[:3, 3], _mesh_triangles(mesh).astype(np.int64)
    finally:
        evaluated.to_mesh_clear()


def mesh_world_vertices(obj) -> np.ndarray:
    """(V, 3) world positions of a mesh object's own vertices (no modifiers)."""
    m = np.array(obj.matrix_world, dtype=np.float64)
    return _mesh_coords(obj.data) @ m[:3, :3].T + m[:3, 3]


# ---- the headless fit's scene ----------------------------------------------------------------

def save_fit_scene(path, report, capture_dir="", out_dir="") -> str:
    """Write ``path`` (.blend): a new empty file with the rig of a ``run_pipeline`` report
    (armature, skinned body), one keyframe per fitted pose frame (pose frame k on scene
    frame 1 + k; failed frames skipped) and the frame range. Replaces the open file's
    data (headless use). Returns the path written.
    """
    from pathlib import Path

    from .core import stages

    path = Path(path)
    bpy.ops.wm.read_homefile(use_empty=True)
    context = bpy.context
    scene = context.scene
    objects = build_rig(context, report.rig, stages.floor_transform(report.floor_plane))
    fitted = {k: (fit.pose, fit.rmse) for k, fit in enumerate(report.fits) if fit is not None}
    if fitted:
        key_fits(scene, objects.armature, fitted, first_frame=1, replace_all=True,
                 results=str(Path(out_dir).resolve()) if out_dir else "")
        scene.frame_set(scene.frame_start)
    settings = getattr(scene, "depth_pose", None)
    if settings is not None:
        settings.capture_dir = str(Path(capture_dir).resolve()) if capture_dir else ""
        settings.output_dir = str(Path(out_dir).resolve()) if out_dir else ""
    path.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    return str(path)


def save_rig_scene(path, rig, transform: np.ndarray, source: str = "") -> str:
    """Write ``path`` (.blend): a new empty file with the rig (armature and weight-painted
    body) placed by ``transform`` (4, 4), e.g. ``core.world.rig_to_world``. Replaces the
    open file's data (headless use). Returns the path written."""
    from pathlib import Path

    path = Path(path)
    bpy.ops.wm.read_homefile(use_empty=True)
    objects = build_rig(bpy.context, rig, transform)
    if source:
        objects.armature[SOURCE] = str(source)
    path.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    return str(path)
