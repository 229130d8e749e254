"""What the stages hand each other within one Blender session, per scene.

The reconstructed body and the core Rig are kept here (numpy arrays,
not Blender data) so the next stage need not read them back from the scene. What
matters also lives in the scene (the scan object, the rig objects, the keys, the
results folder path), so a saved file can go on: every reader falls back to the
scene when the cache is empty or belongs to other data (``token`` mismatch, e.g. the
scan was rebuilt or the file reloaded). Cleared on file load.
"""
from __future__ import annotations

import uuid
from dataclasses import dataclass

import bpy


@dataclass
class Session:
    body: object = None          # core.reconstruct.BodyReconstruction
    body_token: str = ""         # == the scan object's depth_pose_token
    rig: object = None           # core.rig.Rig as built (before any weight painting)
    rig_token: str = ""          # == the armature's depth_pose_token
    poses: object = None         # PoseData of the capture Fit Current Frame last read
    read_rig: object = None      # core.rig.Rig Fit Current Frame last read back ...
    read_rig_key: tuple = ()     # ... for this signature (rig_signature)
    fit_model: object = None     # core.fitmodel.FitModel of read_rig ...
    fit_model_key: tuple = ()    # ... for these FitSettings (energy / sample spacing)


@dataclass(frozen=True)
class PoseData:
    """An opened capture and its pose frames' background (floor, walls, noise), read once
    for Fit Current Frame; ``key`` tells when the folder changed (files added, rewritten)."""

    key: tuple
    capture: object              # core.capture.Capture
    background: object           # core.clean.Background of the pose frames


def _folder_key(folder) -> tuple:
    """(folder, mtimes of poses/ and intrinsics.json): changes when the capture does."""
    from pathlib import Path

    folder = Path(folder)
    stamps = []
    for path in (folder / "poses", folder / "intrinsics.json"):
        try:
            stamps.append(path.stat().st_mtime_ns)
        except OSError:
            stamps.append(None)
    return (str(folder), *stamps)


def pose_data(scene, folder) -> PoseData:
    """The capture at ``folder`` opened and its pose background, from this scene's cache
    when the folder is unchanged (else read, about 0.1-0.5 s, and kept)."""
    from ..core.capture import open_capture
    from ..core.pipeline import pose_background

    cache = get(scene)
    key = _folder_key(folder)
    if cache.poses is None or cache.poses.key != key:
        capture = open_capture(folder)
        cache.poses = PoseData(key=key, capture=capture, background=pose_background(capture))
    return cache.poses


_SESSIONS: dict[int, Session] = {}

#: (type, name) of a Mesh, Armature or shape-key datablock -> how many times the
#: depsgraph saw it change (weight painting, vertex-group edits, shape keys, edit mode;
#: not posing or keying the armature, which changes only the objects): a cheap signature
#: of the painted weights, which take ~50 ms to read back (Blender has no bulk read of
#: vertex-group weights).
_DATA_EDITS: dict[tuple[str, str], int] = {}
_WATCHED = (bpy.types.Mesh, bpy.types.Armature, bpy.types.Key)
#: Bumped on undo / redo: the data may be back at any earlier state.
_EPOCH = [0]


def rig_signature(context, objects) -> tuple:
    """A cheap signature of the rig as Fit Current Frame reads it back (the armature's
    token and transform, how often the depsgraph saw its body mesh, armature data or
    shape keys change, vertex / group counts, the undo epoch): equal signatures mean the
    same weights, vertices and bones. The edits are counted by a depsgraph handler, which
    Blender runs after each paint stroke or edit in the UI; a script that edits weights
    and calls the operator at once must let the depsgraph update first
    (``view_layer.update()``): inside an operator the handler does not run. While
    painting or editing the rig (those modes), the rig is read every time."""
    from .. import blend

    if context.mode in _EDIT_MODES:
        return (new_token(),)                      # never equal: read it back
    arm, body = objects.armature, objects.body
    mesh = body.data
    ids = [mesh, arm.data] + ([mesh.shape_keys] if mesh.shape_keys is not None else [])
    return (arm.get(blend.ids.TOKEN), arm.name_full, body.name_full, len(mesh.vertices),
            len(body.vertex_groups), _EPOCH[0], tuple(map(tuple, arm.matrix_world)),
            *((type(i).__name__, i.name_full, _DATA_EDITS.get((type(i).__name__, i.name_full), 0))
              for i in ids))


#: Modes in which the body's weights, shape or rest bones may be changing (posing in
#: pose mode changes none of what is read back).
_EDIT_MODES = ("PAINT_WEIGHT", "EDIT_MESH", "EDIT_ARMATURE", "SCULPT")


def _key(scene) -> int:
    return int(getattr(scene, "session_uid", 0)) or hash(scene.name_full)


def get(scene) -> Session:
    """This scene's session (created empty)."""
    return _SESSIONS.setdefault(_key(scene), Session())


def new_token() -> str:
    return uuid.uuid4().hex


def clear() -> None:
    _SESSIONS.clear()


@bpy.app.handlers.persistent
def _on_load(*_args):
    clear()
    _DATA_EDITS.clear()


@bpy.app.handlers.persistent
def _on_depsgraph(_scene, depsgraph):
    for update in depsgraph.updates:
        if isinstance(update.id, _WATCHED):
            key = (type(update.id).__name__, update.id.original.name_full)
            _DATA_EDITS[key] = _DATA_EDITS.get(key, 0) + 1


@bpy.app.handlers.persistent
def _on_undo(*_args):
    _EPOCH[0] += 1


_HANDLERS = (("load_post", _on_load), ("depsgraph_update_post", _on_depsgraph),
             ("undo_post", _on_undo), ("redo_post", _on_undo))


def register():
    for name, func in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if func not in handlers:
            handlers.append(func)


def unregister():
    for name, func in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if func in handlers:
            handlers.remove(func)
    clear()
