"""The Retarget panel: target armature, the editable bone map, the bake button."""
from __future__ import annotations

import bpy

from .main_panel import DepthPoseStagePanel


class DEPTHPOSE_UL_bone_pairs(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname):
        row = layout.row(align=True)
        row.prop(item, "source", text="")
        tgt = data.target
        if tgt is not None and tgt.type == 'ARMATURE':
            row.prop_search(item, "target", tgt.data, "bones", text="")
        else:
            row.prop(item, "target", text="")
        row.prop(item, "align", text="", icon='CON_ROTLIKE')


class DEPTHPOSE_PT_retarget(DepthPoseStagePanel, bpy.types.Panel):
    bl_label = "Retarget"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        s = context.scene.depth_pose_retarget
        layout.prop(s, "target")
        row = layout.row(align=True)
        row.operator("depth_pose.guess_bone_map", icon='BONE_DATA')
        row.operator("depth_pose.load_bone_map", text="", icon='FILEBROWSER')
        row.operator("depth_pose.save_bone_map", text="", icon='FILE_TICK')
        row = layout.row()
        row.template_list("DEPTHPOSE_UL_bone_pairs", "", s, "pairs", s, "active_pair", rows=6)
        col = row.column(align=True)
        col.operator("depth_pose.bone_pair_add", text="", icon='ADD')
        col.operator("depth_pose.bone_pair_remove", text="", icon='REMOVE')
        if s.target is not None:
            row = layout.row(align=True)
            row.prop_search(s, "root_target", s.target.data, "bones")
            row.prop(s, "root_source", text="")
        layout.operator("depth_pose.retarget", icon='ARMATURE_DATA')


classes = (DEPTHPOSE_UL_bone_pairs, DEPTHPOSE_PT_retarget)
register, unregister = bpy.utils.register_classes_factory(classes)
