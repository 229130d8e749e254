"""The Action API across Blender versions: shims only, nothing of the rig.

Action API shims (BLENDER_NOTES.md section 2.4):

* 4.2-4.3: ``Action.fcurves`` (``fcurves.new(path, index=, action_group=)``).
* 4.4-4.5: slotted actions; F-Curves live in the channelbag of the slot the ID uses,
  ``Action.fcurve_ensure_for_datablock(id, path, index=)``, groups via the channelbag.
* 5.0+: ``Action.fcurves`` is gone; ``fcurve_ensure_for_datablock`` takes ``group_name``.

Keys are written in bulk (``keyframe_points.add`` + ``foreach_set``), never one
``keyframe_insert`` per key. Blender data: main thread only.
"""
from __future__ import annotations

import bpy
import numpy as np

from .ids import ROLE

HAS_SLOTTED_ACTIONS = bpy.app.version >= (4, 4, 0)
HAS_FCURVE_GROUP_NAME = bpy.app.version >= (5, 0, 0)

_INTERPOLATION = {'CONSTANT': 0, 'LINEAR': 1, 'BEZIER': 2}  # enum values for foreach_set


def channelbag(id_owner):
    """The channelbag of the slot ``id_owner`` uses (4.4+), or None."""
    adt = id_owner.animation_data
    if adt is None or adt.action is None or not HAS_SLOTTED_ACTIONS:
        return None
    from bpy_extras.anim_utils import action_get_channelbag_for_slot

    return action_get_channelbag_for_slot(adt.action, adt.action_slot)


def action_fcurves(id_owner):
    """The F-Curves animating ``id_owner`` through its action (empty if none)."""
    adt = id_owner.animation_data
    if adt is None or adt.action is None:
        return ()
    if HAS_SLOTTED_ACTIONS:
        bag = channelbag(id_owner)
        return bag.fcurves if bag is not None else ()
    return adt.action.fcurves


def fcurve_ensure(id_owner, data_path: str, index: int = 0, group_name: str = ""):
    """The F-Curve of ``data_path[index]`` in ``id_owner``'s action, created if missing.

    The ID must already use an action (see :func:`new_action`).
    """
    action = id_owner.animation_data.action
    if HAS_FCURVE_GROUP_NAME:
        return action.fcurve_ensure_for_datablock(id_owner, data_path, index=index,
                                                  group_name=group_name)
    if HAS_SLOTTED_ACTIONS:  # 4.4 / 4.5: no group_name argument yet
        fc = action.fcurve_ensure_for_datablock(id_owner, data_path, index=index)
        if group_name:
            bag = channelbag(id_owner)
            group = bag.groups.get(group_name) or bag.groups.new(group_name)
            fc.group = group
        return fc
    fc = action.fcurves.find(data_path, index=index)
    return fc or action.fcurves.new(data_path, index=index, action_group=group_name)


def new_action(id_owner, name: str, role: str):
    """Give ``id_owner`` a new, empty action tagged with ``role``; the action it had is
    deleted when it was ours (same role) and nothing else uses it."""
    adt = id_owner.animation_data or id_owner.animation_data_create()
    old = adt.action
    action = bpy.data.actions.new(name)
    action[ROLE] = role
    adt.action = action
    if old is not None and old.get(ROLE) == role and old.users == 0:
        bpy.data.actions.remove(old)
    return action


def write_keys(fc, frames: np.ndarray, values: np.ndarray, interpolation: str = 'LINEAR') -> None:
    """Replace the keys of F-Curve ``fc`` with (frames[i], values[i]), in one go."""
    frames = np.asarray(frames, dtype=np.float64)
    co = np.empty(2 * len(frames), np.float32)
    co[0::2], co[1::2] = frames, np.asarray(values, dtype=np.float64)
    points = fc.keyframe_points
    points.clear()
    points.add(len(frames))
    points.foreach_set("co", co)
    points.foreach_set("interpolation", np.full(len(frames), _INTERPOLATION[interpolation]))
    fc.update()


def read_keys(fc) -> tuple[np.ndarray, np.ndarray]:
    """(frames (K,), values (K,)) of an F-Curve's keys, float64."""
    co = np.empty(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co[0::2].astype(np.float64), co[1::2].astype(np.float64)
