"""Our own data in a scene: the role every ID we make carries, finding it, removing it.

Everything this add-on creates carries the ID property ``ROLE`` (its role: "capture",
"frame", "reconstruction", "rig", "armature", "body", "completed", ...), so it can find
and replace its own data and never touch the user's. Also the other ID property names
and the stored camera-to-world transform (4, 4) every placed object keeps.
"""
from __future__ import annotations

import bpy
import numpy as np

ROLE = "depth_pose_role"          # ID property: what this data is to the add-on
SEQUENCE = "depth_pose_sequence"  # on frame objects: "turntable" or "poses"
INDEX = "depth_pose_index"        # on frame and baked objects: frame number in its sequence
SOURCE = "depth_pose_source"      # on the capture collection / scan: folder it came from
FIRST_FRAME = "depth_pose_first_frame"  # capture collection, armature: scene frame of pose 0
CAMERA_TO_WORLD = "depth_pose_camera_to_world"  # (4, 4) row-major, on placed data
TOKEN = "depth_pose_token"        # matches the session cache to the data it came from


def find_collection(scene, role: str):
    """The collection with ``role`` under ``scene``'s collection (first found), or None."""
    return next((c for c in scene.collection.children_recursive if c.get(ROLE) == role), None)


def find_objects(scene, role: str, type: str | None = None) -> list:
    """The objects of ``scene`` with ``role`` (and of object ``type`` when given)."""
    return [o for o in scene.objects if o.get(ROLE) == role and (type is None or o.type == type)]


def find_object(scene, role: str, type: str | None = None):
    """The first object of ``scene`` with ``role`` (and ``type``), or None."""
    found = find_objects(scene, role, type)
    return found[0] if found else None


def find_datablock(collection, role: str, bl_idname: str | None = None):
    """The first ID of a ``bpy.data`` collection (node groups, ...) with ``role``."""
    return next((d for d in collection if d.get(ROLE) == role
                 and (bl_idname is None or d.bl_idname == bl_idname)), None)


def new_collection(name: str, role: str, parent):
    """A new collection tagged ``role``, linked under ``parent`` (a Collection)."""
    coll = bpy.data.collections.new(name)
    coll[ROLE] = role
    parent.children.link(coll)
    return coll


def ensure_collection(scene, name: str, role: str):
    """The collection with ``role`` under ``scene``, made (under the scene) if missing."""
    return find_collection(scene, role) or new_collection(name, role, scene.collection)


def remove_collection(scene, role: str) -> bool:
    """Delete the collection with ``role`` and what of it is ours; keep the user's.

    Ours: the collection, its sub-collections with a role, the objects in them with a
    role, and those objects' data and actions when nothing else uses them. The user's
    objects and collections put inside move to the scene collection instead of being
    deleted or orphaned. Returns whether there was one.
    """
    root = find_collection(scene, role)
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
            if obj.get(ROLE):
                doomed.append(obj)
            elif all(c in ours_set for c in obj.users_collection) \
                    and obj.name not in top.objects:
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


def layer_collection(layer_coll, coll):
    """The LayerCollection of ``coll`` under ``layer_coll`` (a view layer's), or None."""
    if layer_coll.collection == coll:
        return layer_coll
    for child in layer_coll.children:
        found = layer_collection(child, coll)
        if found is not None:
            return found
    return None


def matrix(transform: np.ndarray):
    """A mathutils Matrix of a (4, 4) array."""
    from mathutils import Matrix

    return Matrix(np.asarray(transform, dtype=np.float64).reshape(4, 4).tolist())


def store_transform(id_data, transform: np.ndarray) -> None:
    """Keep the (4, 4) camera-to-world transform ``id_data`` was placed with."""
    id_data[CAMERA_TO_WORLD] = np.asarray(transform, np.float64).ravel().tolist()


def stored_transform(id_data) -> np.ndarray | None:
    """The (4, 4) camera-to-world transform stored on ``id_data``, or None."""
    if id_data is None or CAMERA_TO_WORLD not in id_data:
        return None
    # a copy: np.asarray would view the ID property's buffer, freed with the file
    return np.array(list(id_data[CAMERA_TO_WORLD]), dtype=np.float64).reshape(4, 4)


def object_mode(context) -> None:
    """Leave Edit/Pose mode (data changes need Object Mode)."""
    obj = context.view_layer.objects.active
    if obj is not None and obj.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
