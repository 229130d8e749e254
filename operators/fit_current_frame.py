"""Fit Current Frame: the rig fitted to the one pose frame the scene shows, keyed, at once.

For an animator stepping through the timeline (issue 17): synchronous (no job), no
files written, and nothing read twice that can be kept: the opened capture and its
pose background stay in the session (operators/session.py) until the folder changes.
The rig is read back from the scene each time (the artist may have painted weights).
"""
from __future__ import annotations

import time

import bpy

from . import _common, jobs


def fit_one_frame(capture, background, rig, k: int, settings):
    """The core fit of pose frame ``k`` alone: a ``FrameFit`` or None (the frame failed).

    capture: ``core.capture.Capture``; background: its pose frames' background; rig:
    ``core.rig.Rig`` in camera space; settings: ``core.pipeline.PipelineSettings``.
    """
    from dataclasses import replace

    from ..core.errors import DepthPoseError
    from ..core.pipeline import fit_sequence

    by_index = {f.index: f for f in capture.poses}
    if k not in by_index:
        raise DepthPoseError(f"{capture.root / 'poses'}: no pose frame {k} (the capture has "
                             f"frames 0-{len(capture.poses) - 1}); go to a pose frame")
    return fit_sequence(replace(capture, poses=(by_index[k],)), rig, background, settings)[0]


class DEPTHPOSE_OT_fit_current_frame(bpy.types.Operator):
    """Fit the rig to the pose frame shown at the current scene frame and key it (writes
    no files; Fit Poses fits every frame into the results folder)"""

    bl_idname = "depth_pose.fit_current_frame"
    bl_label = "Fit Current Frame"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return (jobs.poll_idle(cls) and _common.poll_capture(cls, context)
                and _common.poll_rig(cls, context))

    def execute(self, context):
        try:
            return self._fit(context)
        except Exception as exc:
            if jobs.report_failure(self, exc):
                return {'CANCELLED'}
            raise

    def _fit(self, context):
        from .. import blend, prefs
        from ..core.errors import DepthPoseError
        from ..core.fit import FitSettings
        from ..core.pipeline import PipelineSettings
        from . import session

        t0 = time.perf_counter()
        prefs.ensure_defaults(context)
        scene = context.scene
        s = scene.depth_pose
        objects = blend.rig.find_rig(scene)
        arm = objects.armature
        first = blend.keys.pose_first_frame(scene, arm)
        k = scene.frame_current - first
        if k < 0:
            raise DepthPoseError(f"scene frame {scene.frame_current} is before pose frame 0 "
                                 f"(scene frame {first}); go to a pose frame")
        data = session.pose_data(scene, _common.capture_folder(context))
        cache = session.get(scene)
        fallback = cache.rig.weights if cache.rig is not None \
            and cache.rig_token == arm.get(blend.ids.TOKEN) else None
        rig = blend.rig.rig_from_objects(objects, fallback_weights=fallback)  # painted weights
        settings = PipelineSettings(fit=FitSettings(
            solver=s.solver, correspondences=s.correspondences,
            max_iterations=s.max_iterations), write_completed=False)
        t_read = time.perf_counter()
        fit = fit_one_frame(data.capture, data.background, rig, k, settings)
        t_fit = time.perf_counter()
        if fit is None:
            raise DepthPoseError(f"pose frame {k} could not be fitted (no person found, or the "
                                 "fit diverged); Fit Poses with an output folder writes why "
                                 "into results.json")
        state = blend.keys.key_fits(scene, arm, {k: (fit.pose, fit.rmse)}, first,
                                    replace_all=False)
        scene.frame_set(first + k)
        t_end = time.perf_counter()
        self.seconds = {"read": t_read - t0, "fit": t_fit - t_read, "key": t_end - t_fit,
                        "total": t_end - t0}
        self.report({'INFO'}, f"fitted pose frame {k}: RMSE {_common.mm(fit.rmse)}, "
                              f"{1000 * self.seconds['total']:.0f} ms (fit "
                              f"{1000 * self.seconds['fit']:.0f} ms, scene "
                              f"{1000 * (self.seconds['total'] - self.seconds['fit']):.0f} ms); "
                              f"{len(state.frames)} frames keyed")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_fit_current_frame,)
register, unregister = bpy.utils.register_classes_factory(classes)
