"""Fit Poses: the rig fitted to every pose frame (or the current one), keyed."""
from __future__ import annotations

import bpy

from . import _common, jobs
from .jobs import Call, JobOperator


class DEPTHPOSE_OT_fit_poses(JobOperator, bpy.types.Operator):
    """Fit the rig to the capture's pose frames: one keyframe per frame on the armature
    (quaternion rotations, the root's location); the scene's frame range follows"""

    bl_idname = "depth_pose.fit_poses"
    bl_label = "Fit Poses"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return (jobs.poll_idle(cls) and _common.poll_capture(cls, context)
                and _common.poll_rig(cls, context))

    def start(self, context):
        from .. import blend, prefs
        from ..core import pipeline
        from ..core.pipeline import PipelineSettings
        from . import session

        prefs.ensure_defaults(context)
        scene = context.scene
        s = scene.depth_pose
        objects = blend.rig.find_rig(scene)
        arm = objects.armature
        cache = session.get(scene)
        fallback = cache.rig.weights if cache.rig is not None \
            and cache.rig_token == arm.get(blend.ids.TOKEN) else None
        rig = blend.rig.rig_from_objects(objects, fallback_weights=fallback)  # painted weights
        first = blend.keys.pose_first_frame(scene, arm)
        frames = None
        if s.fit_scope == 'CURRENT':
            frames = [_common.current_pose_frame(scene, first)]
        out_dir = _common.folder(s.output_dir)
        state = blend.keys.fit_state(arm)
        ours = state is not None and out_dir is not None and state.results == str(out_dir)
        self._arm, self._first, self._all = arm.name, first, frames is None
        self._out = "" if out_dir is None else str(out_dir)
        run = PipelineSettings(fit=_common.fit_settings(s), smooth=s.smooth, feet=s.feet)
        return Call(pipeline.fit_poses, (_common.capture_folder(context), rig),
                    dict(settings=run, frames=frames, out_dir=out_dir,
                         overwrite=s.replace_results or ours))

    def finish(self, context, run):
        from .. import blend

        scene = context.scene
        arm = bpy.data.objects.get(self._arm)
        if arm is None:
            self.report({'ERROR'}, "the rig was deleted while fitting; build it again")
            return {'CANCELLED'}
        fitted = {k: (fit.pose, fit.rmse) for k, fit in zip(run.frames, run.fits)
                  if fit is not None}
        if not fitted:
            self.report({'ERROR'}, f"none of the {len(run.frames)} pose frames could be fitted"
                                   + (f"; see {run.out_dir}/results.json" if run.out_dir else ""))
            return {'CANCELLED'}
        state = blend.keys.key_fits(scene, arm, fitted, self._first, replace_all=self._all,
                                    results=self._out)
        if len(fitted) == 1 and not self._all:
            scene.frame_set(self._first + next(iter(fitted)))
        failed = f", {run.failed} failed" if run.failed else ""
        where = f"; results in {run.out_dir}" if run.out_dir else ""
        self.report({'INFO'}, f"fitted {run.fitted} frame{'s' * (run.fitted != 1)}, mean RMSE "
                              f"{_common.mm(run.mean_rmse)}{failed}, {run.seconds:.1f} s "
                              f"({len(state.frames)} keyed, mean RMSE "
                              f"{_common.mm(state.mean_rmse)}){where}")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_fit_poses,)
register, unregister = bpy.utils.register_classes_factory(classes)
