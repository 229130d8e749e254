"""Retarget operators and settings: the bone map (pairs editable in the panel, guessed
from bone names, saved and loaded as a JSON preset) and the bake onto the user's armature.
The work is in ``blend.retarget`` (scene) and ``core.retarget`` (maths, presets)."""
from __future__ import annotations

import bpy

from ..blend import retarget as blend_retarget


def _poll_target(obj):
    return obj.type == 'ARMATURE' and not obj.get("depth_pose_role")


def _joint_items():
    from ..core.skeleton import JOINT_NAMES
    return [(n, n, f"the fitted joint {n}") for n in JOINT_NAMES]


_JOINT_ITEMS = _joint_items()   # kept referenced: Blender does not copy enum item strings


class DEPTHPOSE_PG_bone_pair(bpy.types.PropertyGroup):
    source: bpy.props.EnumProperty(name="Joint", items=_JOINT_ITEMS,
                                   description="One of the 18 fitted joints")
    target: bpy.props.StringProperty(name="Bone", description="Bone of the target armature")
    align: bpy.props.BoolProperty(
        name="Align", default=True,
        description="Turn the target's rest direction onto the joint's first (absorbs an "
                    "A-pose against a T-pose); off for trunk, pelvis and clavicles")


class DEPTHPOSE_PG_retarget(bpy.types.PropertyGroup):
    target: bpy.props.PointerProperty(
        name="Target", type=bpy.types.Object, poll=lambda self, obj: _poll_target(obj),
        description="The armature of the character to animate")
    pairs: bpy.props.CollectionProperty(type=DEPTHPOSE_PG_bone_pair)
    active_pair: bpy.props.IntProperty(default=0)
    root_target: bpy.props.StringProperty(
        name="Root Bone", description="Target bone that takes the root motion (hips)")
    root_source: bpy.props.EnumProperty(name="Root Joint", items=_JOINT_ITEMS,
                                        default="HipCenter",
                                        description="Joint whose travel the root bone follows")
    preset_path: bpy.props.StringProperty(name="Preset", subtype='FILE_PATH',
                                          description="Bone map preset (.json)")


def bone_map_from_settings(settings):
    from ..core import retarget as rt

    pairs = tuple(rt.BonePair(p.source, p.target, p.align) for p in settings.pairs
                  if p.source and p.target)
    return rt.BoneMap(pairs, settings.root_target or None, settings.root_source or "HipCenter",
                      kind="panel")


def settings_from_bone_map(settings, bone_map) -> None:
    settings.pairs.clear()
    for p in bone_map.pairs:
        item = settings.pairs.add()
        item.source, item.target, item.align = p.source, p.target, p.align
    settings.root_target = bone_map.root_target or ""
    settings.root_source = bone_map.root_source


class _TargetOperator:
    @classmethod
    def poll(cls, context):
        s = getattr(context.scene, "depth_pose_retarget", None)
        if s is None or s.target is None:
            cls.poll_message_set("Pick the target armature first")
            return False
        return True


class DEPTHPOSE_OT_guess_bone_map(_TargetOperator, bpy.types.Operator):
    """Guess the bone map from the target armature's bone names (Rigify, Mixamo, others)"""

    bl_idname = "depth_pose.guess_bone_map"
    bl_label = "Guess Bone Map"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        from ..core import retarget as rt
        from ..core.errors import DepthPoseError

        s = context.scene.depth_pose_retarget
        try:
            bone_map = rt.guess_bone_map(s.target.data.bones.keys())
        except DepthPoseError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        settings_from_bone_map(s, bone_map)
        msg = f"{bone_map.name}: {len(bone_map.pairs)} bones mapped"
        if bone_map.unmapped:
            msg += f"; no bone follows {', '.join(bone_map.unmapped)}"
        self.report({'INFO'}, msg)
        return {'FINISHED'}


class DEPTHPOSE_OT_save_bone_map(bpy.types.Operator):
    """Save the bone map as a preset (.json)"""

    bl_idname = "depth_pose.save_bone_map"
    bl_label = "Save Bone Map"
    filepath: bpy.props.StringProperty(subtype='FILE_PATH')

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        from ..core import retarget as rt
        from ..core.errors import DepthPoseError

        s = context.scene.depth_pose_retarget
        path = bpy.path.abspath(self.filepath or s.preset_path)
        if not path.lower().endswith(".json"):
            path += ".json"
        try:
            rt.save_bone_map(path, bone_map_from_settings(s))
        except DepthPoseError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        s.preset_path = path
        self.report({'INFO'}, f"bone map saved to {path}")
        return {'FINISHED'}


class DEPTHPOSE_OT_load_bone_map(bpy.types.Operator):
    """Load a bone map preset (.json)"""

    bl_idname = "depth_pose.load_bone_map"
    bl_label = "Load Bone Map"
    bl_options = {'REGISTER', 'UNDO'}
    filepath: bpy.props.StringProperty(subtype='FILE_PATH')

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        from ..core import retarget as rt
        from ..core.errors import DepthPoseError

        s = context.scene.depth_pose_retarget
        path = bpy.path.abspath(self.filepath or s.preset_path)
        try:
            bone_map = rt.load_bone_map(path)
        except DepthPoseError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        settings_from_bone_map(s, bone_map)
        s.preset_path = path
        self.report({'INFO'}, f"{len(bone_map.pairs)} bone pairs loaded from {path}")
        return {'FINISHED'}


class DEPTHPOSE_OT_bone_pair_add(bpy.types.Operator):
    """Add a joint-bone pair to the bone map"""

    bl_idname = "depth_pose.bone_pair_add"
    bl_label = "Add Pair"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        s = context.scene.depth_pose_retarget
        s.pairs.add()
        s.active_pair = len(s.pairs) - 1
        return {'FINISHED'}


class DEPTHPOSE_OT_bone_pair_remove(bpy.types.Operator):
    """Remove the selected pair from the bone map"""

    bl_idname = "depth_pose.bone_pair_remove"
    bl_label = "Remove Pair"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        s = context.scene.depth_pose_retarget
        if 0 <= s.active_pair < len(s.pairs):
            s.pairs.remove(s.active_pair)
            s.active_pair = max(0, s.active_pair - 1)
        return {'FINISHED'}


class DEPTHPOSE_OT_retarget(_TargetOperator, bpy.types.Operator):
    """Bake the fitted motion onto the target armature over the scene's frame range
    (a new action; the target keeps no constraints)"""

    bl_idname = "depth_pose.retarget"
    bl_label = "Retarget"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        if blend_retarget.source_armature(context) is None:
            cls.poll_message_set("Build the rig and fit the poses first")
            return False
        return True

    def execute(self, context):
        from ..core.errors import DepthPoseError

        s = context.scene.depth_pose_retarget
        scene = context.scene
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            result = blend_retarget.retarget(context, blend_retarget.source_armature(context), s.target,
                              bone_map_from_settings(s), scene.frame_start, scene.frame_end,
                              progress=lambda f: wm.progress_update(int(100 * f)))
        except DepthPoseError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        finally:
            wm.progress_end()
        for note in result.notes:
            self.report({'INFO'}, note)
        n = result.frames[1] - result.frames[0] + 1
        self.report({'INFO'}, f"retargeted {n} frames onto {result.bones} bones of "
                              f"'{s.target.name}' (root travel x{result.scale:.2f}) into "
                              f"action '{result.action.name}', {result.seconds:.1f} s")
        return {'FINISHED'}


classes = (DEPTHPOSE_PG_bone_pair, DEPTHPOSE_PG_retarget, DEPTHPOSE_OT_guess_bone_map,
           DEPTHPOSE_OT_save_bone_map, DEPTHPOSE_OT_load_bone_map, DEPTHPOSE_OT_bone_pair_add,
           DEPTHPOSE_OT_bone_pair_remove, DEPTHPOSE_OT_retarget)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.Scene.depth_pose_retarget = bpy.props.PointerProperty(type=DEPTHPOSE_PG_retarget)


def unregister():
    del bpy.types.Scene.depth_pose_retarget
    _unregister()
