"""Headless scene files: a new .blend holding the rig (and the fit's keys).

For the command line (``blender -b -c depth_pose fit|rig``, the bpy module): each
function replaces the open file's data with an empty one, builds, and saves.
"""
from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from . import ids, keys
from . import rig as _rig


def save_fit_scene(path, report, capture_dir="", out_dir="") -> str:
    """Write ``path`` (.blend): a new empty file with the rig of a ``run_pipeline`` report
    (armature, skinned body), one keyframe per fitted pose frame (pose frame k on scene
    frame 1 + k; failed frames skipped) and the frame range. Replaces the open file's
    data (headless use). Returns the path written.
    """
    from ..core import world

    path = Path(path)
    bpy.ops.wm.read_homefile(use_empty=True)
    context = bpy.context
    scene = context.scene
    objects = _rig.build_rig(context, report.rig, world.floor_transform(report.floor_plane))
    fitted = {k: (fit.pose, fit.rmse) for k, fit in enumerate(report.fits) if fit is not None}
    if fitted:
        keys.key_fits(scene, objects.armature, fitted, first_frame=1, replace_all=True,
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
    path = Path(path)
    bpy.ops.wm.read_homefile(use_empty=True)
    objects = _rig.build_rig(bpy.context, rig, transform)
    if source:
        objects.armature[ids.SOURCE] = str(source)
    path.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    return str(path)
