"""Capture stage: folder, import button, what is loaded."""
import os

import bpy

from .main_panel import DepthPoseStagePanel, next_stage


class DEPTHPOSE_PT_capture(DepthPoseStagePanel, bpy.types.Panel):
    bl_label = "Capture"

    def draw(self, context):
        from .. import blend

        layout = self.layout
        settings = context.scene.depth_pose
        layout.prop(settings, "capture_dir", text="")
        layout.prop(settings, "import_stride")
        layout.operator("depth_pose.import_capture", icon='IMPORT')
        layout.operator("depth_pose.inspect_capture", icon='VIEWZOOM')
        state = blend.clouds.capture_state(context.scene)
        if state is None:
            layout.label(text="No capture imported")
            return
        col = layout.column(align=True)
        col.label(text=f"{state.turntable} turntable frames", icon='FILE_REFRESH')
        col.label(text=f"{state.poses} pose frames "
                       f"(scene frames {state.first_frame}-{state.first_frame + state.poses - 1})"
                  if state.poses else "0 pose frames", icon='ARMATURE_DATA')
        folder = os.path.normpath(bpy.path.abspath(settings.capture_dir))
        if state.source and folder != os.path.normpath(state.source):
            col.label(text="Imported from another folder", icon='ERROR')
        if state.turntable and blend.scan.find_scan(context.scene) is None:
            next_stage(layout, "depth_pose.reconstruct_body", "Reconstruct Body")


classes = (DEPTHPOSE_PT_capture,)
register, unregister = bpy.utils.register_classes_factory(classes)
