"""The rig in Blender: the armature, the skinned body mesh, its weights, bone poses.

Conventions (bone rolls, the pose <-> basis formulas) are in core/armature.py. The
armature object stays at the world origin unrotated, so armature space is world space;
the camera-to-world transform the rig was built with is stored on the armature object
(``ids.CAMERA_TO_WORLD``) and every conversion uses that same transform.
"""
from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np

from . import clouds, ids
from . import mesh as _mesh
from .ids import ROLE

RIG_ROLE = "rig"
ARMATURE_ROLE = "armature"
BODY_ROLE = "body"
RIG_COLLECTION = "Depth Pose Rig"
ARMATURE_NAME = "Depth Pose Armature"
BODY_NAME = "Depth Pose Body"


@dataclass(frozen=True)
class RigObjects:
    """The armature object and the skinned body mesh object it deforms."""

    armature: object
    body: object


def find_rig(scene) -> RigObjects | None:
    """The rig this add-on built in ``scene`` (armature + body), or None."""
    for obj in ids.find_objects(scene, ARMATURE_ROLE, 'ARMATURE'):
        body = next((c for c in obj.children if c.get(ROLE) == BODY_ROLE), None)
        if body is not None:
            return RigObjects(obj, body)
    return None


def remove_rig_collection(scene) -> bool:
    """Delete this add-on's previous rig in ``scene`` (objects, armature, mesh, actions);
    the user's objects put inside move to the scene collection."""
    return ids.remove_collection(scene, RIG_ROLE)


def build_rig(context, rig, camera_to_world: np.ndarray) -> RigObjects:
    """Build the armature and skinned body of a core Rig, replacing a previous one.

    rig: ``core.rig.Rig`` (camera space, metres); camera_to_world: (4, 4) from
    ``core.world.camera_to_world``. The armature has one bone per joint (name, head at
    the joint, tail at ``skeleton.bone_tails``, parent as the skeleton, rolls as in
    core/armature.py) and its rest pose is the rig's standard pose. The body mesh has
    one vertex group per bone holding ``rig.weights``, an Armature modifier, and the
    armature as parent. Must run on the main thread.
    """
    from ..core import armature as am
    from ..core import world
    from ..core.skeleton import JOINT_NAMES, PARENTS

    scene = context.scene
    ids.object_mode(context)
    remove_rig_collection(scene)
    coll = ids.new_collection(RIG_COLLECTION, RIG_ROLE, scene.collection)
    transform = np.asarray(camera_to_world, dtype=np.float64)
    heads, tails, frames = am.rig_bone_frames(world.apply(transform, rig.rest_joints))

    arm_data = bpy.data.armatures.new(ARMATURE_NAME)
    arm = bpy.data.objects.new(ARMATURE_NAME, arm_data)
    arm[ROLE] = ARMATURE_ROLE
    ids.store_transform(arm, transform)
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

    mesh = _mesh.new_mesh(BODY_NAME, world.apply(transform, rig.rest_vertices), rig.faces)
    if hasattr(mesh, "shade_smooth"):
        mesh.shade_smooth()
    body = bpy.data.objects.new(BODY_NAME, mesh)
    body[ROLE] = BODY_ROLE
    coll.objects.link(body)
    body.parent = arm  # object parent, identity inverse: both at the world origin
    write_weights(body, rig.weights)
    mod = body.modifiers.new("Armature", 'ARMATURE')
    mod.object = arm
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False
    mod.use_deform_preserve_volume = False  # plain LBS, as the fit uses
    clouds.seat_capture_clouds(scene, transform)
    return RigObjects(arm, body)


def write_weights(body, weights) -> None:
    """Replace the joints' vertex groups of ``body`` with ``weights`` (V, 18), CSR or dense.

    One ``VertexGroup.add`` call per distinct weight value of a group (all vertices
    of equal weight at once), not one per vertex.
    """
    import scipy.sparse as sp

    from ..core.skeleton import JOINT_NAMES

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

    from ..core.skeleton import JOINT_INDEX, NUM_JOINTS

    to_joint = np.full(len(body.vertex_groups), -1)
    for g in body.vertex_groups:
        if g.name in JOINT_INDEX:
            to_joint[g.index] = JOINT_INDEX[g.name]
    # Blender has no bulk read of vertex-group weights: one flat pass over the
    # (vertex, group, weight) triples, then numpy
    entries = np.array([(v.index, g.group, g.weight) for v in body.data.vertices
                        for g in v.groups], dtype=np.float64).reshape(-1, 3)
    joint = to_joint[entries[:, 1].astype(np.int64)] if len(entries) else np.empty(0, int)
    keep = (joint >= 0) & (entries[:, 2] > 0)
    rows, cols, vals = entries[keep, 0].astype(np.int64), joint[keep], entries[keep, 2]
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
    return ids.stored_transform(armature)


def bone_frames(armature) -> np.ndarray:
    """(18, 3, 3) rest rotations of the joints' bones in armature space (columns X, Y, Z),
    as Blender stores them (after an artist's edits to the rest pose).

    Blender's float32 bone matrices are orthonormal only to about 1e-5; they are
    projected onto the nearest rotation so pose conversions round-trip exactly.
    """
    from ..core.skeleton import JOINT_NAMES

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

    from ..core import skinning, world
    from ..core.rig import Rig
    from ..core.skeleton import JOINT_NAMES

    arm, body = rig_objects.armature, rig_objects.body
    inverse = np.linalg.inv(rig_transform(arm))
    bones = arm.data.bones
    heads = np.array([bones[name].head_local for name in JOINT_NAMES], dtype=np.float64)
    from .reshape import rest_shape_coords

    vertices = world.apply(inverse, rest_shape_coords(body))  # with the artist's shape keys
    faces = _mesh.triangles(body.data)
    joints = world.apply(inverse, heads)
    weights = read_weights(body)
    empty = np.flatnonzero(np.diff(weights.indptr) == 0)
    if len(empty):
        weights = weights.tolil()
        if fallback_weights is not None:
            weights[empty] = sp.csr_matrix(fallback_weights)[empty]
        else:
            nearest = np.argmin(skinning.joint_distances(vertices[empty], joints), axis=1)
            weights[empty, nearest] = 1.0
    return Rig(rest_vertices=vertices, faces=faces, rest_joints=joints,
               weights=sp.csr_matrix(weights))


def _pose_bone_order(armature) -> np.ndarray:
    from ..core.skeleton import JOINT_INDEX

    return np.array([JOINT_INDEX[pb.name] for pb in armature.pose.bones])


def set_pose(armature, pose) -> None:
    """Pose the armature's bones as the core ``pose`` (local rotations, camera axes)."""
    from ..core import armature as am
    from ..core.skeleton import ROOT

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
    from ..core import armature as am
    from ..core.skeleton import NUM_JOINTS, ROOT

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
