"""Small helpers the stage operators share (paths, finding the stages' data)."""
from __future__ import annotations

from pathlib import Path

import bpy


def settings(context):
    return getattr(context.scene, "depth_pose", None)


def folder(path: str) -> Path | None:
    """An absolute folder from a (maybe //relative) path setting, or None if empty."""
    path = path.strip()
    return Path(bpy.path.abspath(path)).resolve() if path else None


def capture_folder(context) -> Path | None:
    s = settings(context)
    return folder(s.capture_dir) if s is not None else None


def poll_capture(cls, context) -> bool:
    s = settings(context)
    if s is None or not s.capture_dir.strip():
        cls.poll_message_set("Set the capture folder first (Capture panel)")
        return False
    return True


def poll_rig(cls, context) -> bool:
    from .. import blend

    if blend.rig.find_rig(context.scene) is None:
        cls.poll_message_set("Build the rig first (Rig panel)")
        return False
    return True


def poll_keys(cls, context) -> bool:
    from .. import blend

    rig = blend.rig.find_rig(context.scene)
    if rig is None:
        cls.poll_message_set("Build the rig first (Rig panel)")
        return False
    if blend.keys.fit_state(rig.armature) is None:
        cls.poll_message_set("Fit the poses first (Fit panel)")
        return False
    return True


def mm(metres: float) -> str:
    return f"{1000 * metres:.1f} mm"


def fit_settings(s):
    """core.fit.FitSettings from the Fit panel's settings ``s`` (scene.depth_pose)."""
    from ..core.fit import FitSettings

    return FitSettings(solver=s.solver, correspondences=s.correspondences,
                       max_iterations=s.max_iterations)


def current_pose_frame(scene, first: int) -> int:
    """The pose frame k shown at the scene's current frame (pose frame k is on scene
    frame first + k); DepthPoseError before pose frame 0."""
    from ..core.errors import DepthPoseError

    k = scene.frame_current - first
    if k < 0:
        raise DepthPoseError(f"scene frame {scene.frame_current} is before pose frame 0 "
                             f"(scene frame {first}); go to a pose frame")
    return k
