"""Reset Settings: the scene's stage settings back to the add-on preferences' defaults."""
from __future__ import annotations

import bpy


class DEPTHPOSE_OT_reset_settings(bpy.types.Operator):
    """Set this scene's reconstruction, rig and fit settings to the defaults in the
    add-on preferences"""

    bl_idname = "depth_pose.reset_settings"
    bl_label = "Reset Settings"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        from .. import prefs

        if prefs.get(context) is None:
            cls.poll_message_set("The add-on's preferences are not available")
            return False
        return getattr(context.scene, "depth_pose", None) is not None

    def execute(self, context):
        from .. import prefs

        settings = context.scene.depth_pose
        prefs.apply_defaults(settings, prefs.get(context))
        settings.defaults_loaded = True
        self.report({'INFO'}, f"{len(prefs.DEFAULTS)} settings set to the preferences' defaults")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_reset_settings,)
register, unregister = bpy.utils.register_classes_factory(classes)
