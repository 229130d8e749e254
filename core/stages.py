"""The stage API the Blender operators call, one function per stage. They are defined
in core/pipeline.py, the one orchestration layer, whose ``run_pipeline`` runs the same
functions in a row; this module only names them for the operators (and for readers
who look for "the stages"). The floor transform is ``core.world.floor_transform``.
"""
from __future__ import annotations

from .pipeline import (PipelineReport, RigBuild, capture_floor, fit_poses, make_rig,
                       make_rig_from_mesh, reconstruct, standard_pose_tracker)
from .progress import Progress
from .world import floor_transform  # operators/ and bpy_glue call it here today

__all__ = ["PipelineReport", "RigBuild", "capture_floor", "fit_poses", "make_rig",
           "make_rig_from_mesh", "reconstruct", "standard_pose_tracker", "Progress",
           "floor_transform", "FitRun"]

#: What ``fit_poses`` returns (the one report type; the older name of the operators).
FitRun = PipelineReport

