"""Bake Completed Body: the posed body as plain meshes an artist can sculpt."""
from __future__ import annotations

import bpy

from . import _common, jobs


class DEPTHPOSE_OT_bake_completed(bpy.types.Operator):
    """Copy the posed body (the complete body driven into the fitted pose) at the current
    frame, or at every fitted frame, into new mesh objects without the rig"""

    bl_idname = "depth_pose.bake_completed"
    bl_label = "Bake Completed Body"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        s = _common.settings(context)
        if not jobs.poll_idle(cls):
            return False
        if s is not None and s.bake_scope == 'ALL':
            return _common.poll_keys(cls, context)
        return _common.poll_rig(cls, context)

    def execute(self, context):
        from .. import blend

        scene = context.scene
        objects = blend.rig.find_rig(scene)
        state = blend.keys.fit_state(objects.armature)
        first = blend.keys.pose_first_frame(scene, objects.armature)
        if scene.depth_pose.bake_scope == 'ALL':
            frames = [state.first_frame + k for k in state.frames]
        else:
            frames = [scene.frame_current]
        wm = context.window_manager
        wm.progress_begin(0, len(frames))
        try:
            made = blend.keys.bake_completed(context, objects, frames, first,
                                           progress=wm.progress_update)
        finally:
            wm.progress_end()
        if state is None or any(f - first not in state.frames for f in frames):
            self.report({'WARNING'}, "some baked frames have no fitted pose (the body is in the "
                                     "rest pose or in between keys there)")
        n = len(objects.body.data.vertices)
        self.report({'INFO'}, f"baked {len(made)} completed bod{'ies' if len(made) != 1 else 'y'}"
                              f" ({n} vertices each) into '{blend.keys.COMPLETED_COLLECTION}'")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_bake_completed,)
register, unregister = bpy.utils.register_classes_factory(classes)
