"""Stage panels after Capture: Body, Rig, Fit, Output (bake and export).

Each shows its settings, the button running its stage, what the scene holds from it,
and the button to the next stage once it is done. Drawing only reads the scene.
"""
import bpy

from .main_panel import DepthPoseStagePanel, next_stage


def _mm(metres: float) -> str:
    return f"{1000 * metres:.1f} mm"


class DEPTHPOSE_PT_body(DepthPoseStagePanel, bpy.types.Panel):
    bl_label = "Body"

    def draw(self, context):
        from .. import blend

        layout = self.layout
        s = context.scene.depth_pose
        col = layout.column(align=True)
        col.prop(s, "reconstruct_max_frames")
        col.prop(s, "reconstruct_vertices")
        col.prop(s, "voxel_mm")
        layout.operator("depth_pose.reconstruct_body", icon='MESH_DATA')
        scan = blend.scan.find_scan(context.scene)
        if scan is None:
            layout.label(text="No body reconstructed")
            return
        col = layout.column(align=True)
        col.label(text=f"{len(scan.data.vertices)} vertices, {len(scan.data.polygons)} faces",
                  icon='MESH_DATA')
        watertight = bool(scan.get(blend.scan.WATERTIGHT, False))
        col.label(text="watertight" if watertight else "NOT watertight",
                  icon='CHECKMARK' if watertight else 'ERROR')
        col.label(text=f"{scan.get(blend.scan.FRAMES_USED, 0)} turntable frames fused")
        if blend.rig.find_rig(context.scene) is None:
            next_stage(layout, "depth_pose.build_rig", "Build Rig")


class DEPTHPOSE_PT_rig(DepthPoseStagePanel, bpy.types.Panel):
    bl_label = "Rig"

    def draw(self, context):
        from .. import blend

        layout = self.layout
        s = context.scene.depth_pose
        col = layout.column(align=True)
        col.prop(s, "weights")
        col.prop(s, "max_influences")
        row = layout.row(align=True)
        row.operator("depth_pose.build_rig", icon='ARMATURE_DATA')
        row.operator_menu_enum("depth_pose.build_rig", "rest_pose", text="Rest Pose")
        op = layout.operator("depth_pose.build_rig", text="Build Rig from Selected Mesh",
                             icon='OUTLINER_OB_MESH')
        op.selected_mesh = True
        rig = blend.rig.find_rig(context.scene)
        if rig is None:
            layout.label(text="No rig built")
            return
        col = layout.column(align=True)
        col.label(text=f"{len(rig.armature.data.bones)} bones: {rig.armature.name}",
                  icon='BONE_DATA')
        groups = sum(g.name in rig.armature.data.bones for g in rig.body.vertex_groups)
        col.label(text=f"{len(rig.body.data.vertices)} vertices, {groups} weight groups",
                  icon='GROUP_VERTEX')
        if blend.keys.fit_state(rig.armature) is None:
            next_stage(layout, "depth_pose.fit_poses", "Fit Poses")


class DEPTHPOSE_PT_fit(DepthPoseStagePanel, bpy.types.Panel):
    bl_label = "Fit"

    def draw(self, context):
        from .. import blend

        layout = self.layout
        scene = context.scene
        s = scene.depth_pose
        col = layout.column(align=True)
        col.prop(s, "solver")
        col.prop(s, "correspondences")
        col.prop(s, "max_iterations")
        col = layout.column(align=True)
        col.prop(s, "smooth")
        col.prop(s, "feet")
        row = layout.row()
        row.prop(s, "fit_scope", expand=True)
        layout.prop(s, "replace_results")
        layout.operator("depth_pose.fit_poses", icon='POSE_HLT')
        layout.operator("depth_pose.fit_current_frame", icon='KEYFRAME_HLT')
        layout.operator("depth_pose.evaluate", icon='GRAPH')
        rig = blend.rig.find_rig(scene)
        state = blend.keys.fit_state(rig.armature) if rig is not None else None
        if state is None:
            layout.label(text="No frames fitted")
            return
        capture = blend.clouds.capture_state(scene)
        total = f" of {capture.poses}" if capture is not None and capture.poses else ""
        col = layout.column(align=True)
        col.label(text=f"{len(state.frames)}{total} frames fitted, mean RMSE "
                       f"{_mm(state.mean_rmse)}", icon='CHECKMARK')
        k = scene.frame_current - state.first_frame
        if k in state.frames:
            col.label(text=f"pose frame {k}: RMSE {_mm(state.rmse[state.frames.index(k)])}")
        col.label(text=f"scene frames {state.first_frame + state.frames[0]}-"
                       f"{state.first_frame + state.frames[-1]}")
        if state.results:
            col.label(text=f"results: {state.results}", icon='FILE_FOLDER')
        next_stage(layout, "depth_pose.bake_completed", "Bake Completed Body")


class DEPTHPOSE_PT_output(DepthPoseStagePanel, bpy.types.Panel):
    bl_label = "Bake and Export"

    def draw(self, context):
        layout = self.layout
        s = context.scene.depth_pose
        row = layout.row()
        row.prop(s, "bake_scope", expand=True)
        layout.operator("depth_pose.bake_completed", icon='SCULPTMODE_HLT')
        from .. import blend

        baked = len(blend.ids.find_objects(context.scene, blend.keys.COMPLETED_BODY_ROLE))
        if baked:
            layout.label(text=f"{baked} completed bodies baked")
        col = layout.column(align=True)
        col.prop(s, "export_format")
        if s.export_format == 'BVH':
            col.prop(s, "bvh_y_up")
        col.prop(s, "export_path", text="")
        row = layout.row(align=True)
        row.operator("depth_pose.export_animation", icon='EXPORT')
        row.operator_menu_enum("depth_pose.export_animation", "target_app", text="For")
        layout.operator("depth_pose.export_body_sequence", icon='MESH_DATA')


classes = (DEPTHPOSE_PT_body, DEPTHPOSE_PT_rig, DEPTHPOSE_PT_fit, DEPTHPOSE_PT_output)
register, unregister = bpy.utils.register_classes_factory(classes)
