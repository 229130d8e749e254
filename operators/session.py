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


def register():
    if _on_load not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_on_load)


def unregister():
    if _on_load in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_on_load)
    clear()
