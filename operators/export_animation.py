"""Export Animation: the fitted motion through Blender's own BVH and FBX exporters."""
from __future__ import annotations

from pathlib import Path

import bpy

from . import _common, jobs

_EXPORTERS = {'BVH': ("io_anim_bvh", ".bvh"), 'FBX': ("io_scene_fbx", ".fbx")}


def _ensure_exporter(module: str) -> None:
    """Blender's exporter add-on, enabled for this session if the user turned it off."""
    import addon_utils

    loaded, enabled = addon_utils.check(module)
    if not enabled:
        addon_utils.enable(module, default_set=False)


def _y_up_copy(context, arm):
    """A temporary copy of the armature turned from Blender's Z up to BVH's Y up.

    Blender's BVH exporter writes armature space as it is. Turning the whole rest pose
    rigidly leaves every bone's local pose (and the keys) unchanged, so the copy shares
    the action. The caller removes it (:func:`_remove_copy`).
    """
    from bpy_extras.io_utils import axis_conversion

    turn = axis_conversion(from_forward='Y', from_up='Z', to_forward='-Z', to_up='Y').to_4x4()
    copy = arm.copy()
    copy.data = arm.data.copy()
    copy.data.transform(turn)
    context.scene.collection.objects.link(copy)
    return copy


def _remove_copy(copy) -> None:
    data = copy.data
    bpy.data.objects.remove(copy)
    bpy.data.armatures.remove(data)


class DEPTHPOSE_OT_export_animation(bpy.types.Operator):
    """Write the armature's fitted animation (BVH), or the armature, skinned body and
    animation (FBX), over the scene's frame range"""

    bl_idname = "depth_pose.export_animation"
    bl_label = "Export Animation"
    bl_options = {'REGISTER'}

    target_app: bpy.props.EnumProperty(
        name="For",
        items=(('GENERIC', "Generic", "Blender's defaults, metres, no leaf bones"),
               ('UNITY', "Unity", "Metres, Y up, transforms applied"),
               ('UNREAL', "Unreal", "Centimetres, Unreal's axis conversion"),
               ('MIXAMO', "Mixamo", "Metres, Y up, textures embedded")),
        description="Scale and axes of the file for the application it goes to "
                    "(core/export_presets.py)",
        default='GENERIC')

    @classmethod
    def poll(cls, context):
        s = _common.settings(context)
        if not (jobs.poll_idle(cls) and _common.poll_keys(cls, context)):
            return False
        if s is None or not s.export_path.strip():
            cls.poll_message_set("Set the export file first")
            return False
        return True

    def execute(self, context):
        from .. import blend

        scene = context.scene
        s = scene.depth_pose
        module, ext = _EXPORTERS[s.export_format]
        path = Path(bpy.path.abspath(s.export_path.strip()))
        if path.suffix.lower() != ext:
            path = path.with_suffix(ext)
        if not path.parent.is_dir():
            self.report({'ERROR'}, f"{path.parent}: folder not found; choose an existing folder "
                                   "for the export file")
            return {'CANCELLED'}
        _ensure_exporter(module)
        objects = blend.rig.find_rig(scene)
        arm, body = objects.armature, objects.body
        if arm.mode != 'OBJECT' and context.view_layer.objects.active == arm:
            bpy.ops.object.mode_set(mode='OBJECT')
        from ..core import export_presets

        bvh_scale, bvh_y_up = export_presets.bvh_settings(self.target_app)
        if self.target_app == 'GENERIC':
            bvh_y_up = s.bvh_y_up
        if s.export_format == 'BVH' and bvh_y_up:
            arm = _y_up_copy(context, arm)
        chosen = [arm] if s.export_format == 'BVH' else [arm, body]
        selected = [o for o in context.view_layer.objects if o.select_get()]
        active = context.view_layer.objects.active
        for obj in selected:
            obj.select_set(False)
        for obj in chosen:
            obj.select_set(True)
        context.view_layer.objects.active = arm
        try:
            with context.temp_override(active_object=arm, object=arm, selected_objects=chosen,
                                       selected_editable_objects=chosen):
                if s.export_format == 'BVH':
                    result = bpy.ops.export_anim.bvh(
                        filepath=str(path), frame_start=scene.frame_start,
                        frame_end=scene.frame_end, rotate_mode='NATIVE',
                        root_transform_only=True, global_scale=bvh_scale)
                else:
                    result = bpy.ops.export_scene.fbx(
                        filepath=str(path), use_selection=True,
                        **export_presets.fbx_settings(self.target_app))
        finally:
            for obj in chosen:
                obj.select_set(False)
            for obj in selected:
                if obj.name in context.view_layer.objects:
                    obj.select_set(True)
            context.view_layer.objects.active = active
            if arm != objects.armature:
                _remove_copy(arm)
        if 'FINISHED' not in result or not path.is_file():
            self.report({'ERROR'}, f"{path}: Blender's {s.export_format} exporter wrote nothing")
            return {'CANCELLED'}
        frames = scene.frame_end - scene.frame_start + 1
        bones = len(objects.armature.data.bones)
        self.report({'INFO'}, f"exported {frames} frames of {bones} bones to "
                              f"{path} ({path.stat().st_size / 1024:.0f} kB)")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_export_animation,)
register, unregister = bpy.utils.register_classes_factory(classes)
