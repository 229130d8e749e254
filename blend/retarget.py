"""Retarget: the fitted motion baked onto the user's own armature (Rigify, Mixamo, ...).

How (the math is ``core/retarget.py``):

1. Our armature's bones are read on every frame (world matrices, after its keys).
2. Each mapped target bone's world rotation and the root's travel are computed in numpy.
3. A temporary guide armature holds them as keys, one unparented bone per target bone;
   the target's bones get world-space Copy Rotation (and Copy Location on the root)
   constraints toward it.
4. Blender's own baker (``bpy_extras.anim_utils.bake_action_iter``) keys the visual
   transform of the mapped bones, a chunk of frames at a time, into a new action on the
   target, whatever the target's parents and constraints do (Rigify's FK chains).
5. The constraints, the guide armature and its action are removed, whatever happened
   (``finally``): no constraint is left behind.

Old-module helpers used here: ``anim.new_action``, ``anim.fcurve_ensure``,
``anim.write_keys`` (imported in :func:`_key_guide` only).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import bpy
import numpy as np

CONSTRAINT_PREFIX = "DepthPose Retarget"
GUIDE_NAME = "Depth Pose Retarget Guide"
ACTION_SUFFIX = " Depth Pose Retarget"
#: Frames baked per call of Blender's baker: bounds the memory of its per-frame matrices
#: of every bone (Rigify rigs have ~700) and lets progress show on long takes.
CHUNK_FRAMES = 250
#: Rigify limb switches: the custom property on these pose bones, 1.0 = FK.
RIGIFY_IK_FK = "IK_FK"


@dataclass(frozen=True)
class RetargetResult:
    action: object
    frames: tuple[int, int]
    bones: int
    scale: float
    seconds: float
    notes: tuple[str, ...]


def _m(a) -> np.ndarray:
    return np.array(a, dtype=np.float64)


def _orthonormal(m: np.ndarray) -> np.ndarray:
    """Nearest rotations of (..., 3, 3) matrices (drops object scale and float noise)."""
    u, _, vt = np.linalg.svd(m)
    return u @ vt


def _pose_matrices(arm, names) -> np.ndarray:
    """(len(names), 4, 4) world matrices of the armature's posed bones, as evaluated."""
    bones = arm.pose.bones
    flat = np.empty(16 * len(bones), np.float32)
    bones.foreach_get("matrix", flat)
    m = flat.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)  # stored column-major
    index = {pb.name: i for i, pb in enumerate(bones)}
    return _m(arm.matrix_world) @ m[[index[n] for n in names]]


def source_joint_names():
    from ..core.skeleton import JOINT_NAMES
    return JOINT_NAMES


def read_source_motion(context, source, frames, progress=None):
    """Our armature's bone world matrices (F, 18, 4, 4) on each scene frame (list of int)."""
    names = source_joint_names()
    scene = context.scene
    out = np.empty((len(frames), len(names), 4, 4))
    for i, f in enumerate(frames):
        scene.frame_set(int(f))
        out[i] = _pose_matrices(source, names)
        if progress is not None and i % 25 == 0:
            progress(0.3 * i / len(frames))
    return out


def _switch_rigify_to_fk(target) -> list[str]:
    """Set Rigify's limb IK/FK switches to FK (the FK controls then drive the deform bones)."""
    switched = []
    for pb in target.pose.bones:
        if RIGIFY_IK_FK in pb.keys() and pb[RIGIFY_IK_FK] != 1.0:
            pb[RIGIFY_IK_FK] = 1.0
            switched.append(pb.name)
    return switched


def _build_guide(context, target, names) -> object:
    """An armature at the world origin with one unparented bone per name, each at the
    target bone's world rest matrix (same length)."""
    data = bpy.data.armatures.new(GUIDE_NAME)
    guide = bpy.data.objects.new(GUIDE_NAME, data)
    context.scene.collection.objects.link(guide)
    view_layer = context.view_layer
    active = view_layer.objects.active
    previous_mode = active.mode if active is not None else 'OBJECT'
    if active is not None and active.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    view_layer.objects.active = guide
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        world = _m(target.matrix_world)
        for k, name in enumerate(names):
            bone = target.data.bones[name]
            eb = data.edit_bones.new(f"g{k:03d}")
            head = world @ np.r_[np.array(bone.head_local), 1.0]
            tail = world @ np.r_[np.array(bone.tail_local), 1.0]
            eb.head, eb.tail = head[:3], tail[:3]
            m = world @ _m(bone.matrix_local)
            eb.align_roll(m[:3, 2])
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
        view_layer.objects.active = active
        if active is not None and previous_mode != 'OBJECT':
            try:
                bpy.ops.object.mode_set(mode=previous_mode)
            except RuntimeError:
                pass
    guide.hide_render = True
    return guide


def _key_guide(guide, frames, rotations, root_index, root_positions):
    """Keys on the guide: bone k's world rotation ``rotations[:, k]`` (F, K, 3, 3); bone
    ``root_index`` also at ``root_positions`` (F, 3)."""
    from .. import anim
    from ..core import armature as am

    anim.new_action(guide, GUIDE_NAME, "retarget_guide")
    frames = np.asarray(frames, dtype=np.float64)
    for k, pb in enumerate(guide.pose.bones):
        pb.rotation_mode = 'QUATERNION'
        rest = _m(pb.bone.matrix_local)
        r = _orthonormal(rest[:3, :3])
        basis = np.einsum("ba,fbc->fac", r, rotations[:, k])        # R_rest^T G(t)
        quats = am.continuous_quaternions(am.quaternions_from_matrices(basis))
        for i in range(4):
            path = f'pose.bones["{pb.name}"].rotation_quaternion'
            anim.write_keys(anim.fcurve_ensure(guide, path, i, pb.name), frames, quats[:, i])
        if k == root_index:
            loc = (root_positions - rest[:3, 3]) @ r                   # R_rest^T (p - head)
            for i in range(3):
                anim.write_keys(anim.fcurve_ensure(guide, f'pose.bones["{pb.name}"].location',
                                                   i, pb.name), frames, loc[:, i])


def _add_constraints(target, guide, names, root_index, rotate) -> list:
    made = []
    for k, name in enumerate(names):
        pb = target.pose.bones[name]
        if rotate[k]:
            c = pb.constraints.new('COPY_ROTATION')
            c.name = f"{CONSTRAINT_PREFIX} rotation"
            c.target, c.subtarget = guide, f"g{k:03d}"
            c.target_space = c.owner_space = 'WORLD'
            c.mix_mode = 'REPLACE'
            made.append((pb, c))
        if k == root_index:
            c = pb.constraints.new('COPY_LOCATION')
            c.name = f"{CONSTRAINT_PREFIX} location"
            c.target, c.subtarget = guide, f"g{k:03d}"
            c.target_space = c.owner_space = 'WORLD'
            made.append((pb, c))
    return made


def remove_retarget_constraints(target) -> int:
    """Remove every constraint this module added to ``target`` (after a crash too)."""
    n = 0
    for pb in target.pose.bones:
        for c in [c for c in pb.constraints if c.name.startswith(CONSTRAINT_PREFIX)]:
            pb.constraints.remove(c)
            n += 1
    return n


def _remove_guide(guide) -> None:
    data = guide.data
    action = guide.animation_data.action if guide.animation_data else None
    bpy.data.objects.remove(guide)
    if data is not None and data.users == 0:
        bpy.data.armatures.remove(data)
    if action is not None and action.users == 0:
        bpy.data.actions.remove(action)


def retarget(context, source, target, bone_map, frame_start: int, frame_end: int,
             chunk: int = CHUNK_FRAMES, progress=None, cancelled=None) -> RetargetResult:
    """Bake our armature's motion over scene frames frame_start..frame_end onto ``target``.

    source: the add-on's armature (18 bones named as core.skeleton); target: the user's
    armature object; bone_map: core.retarget.BoneMap. The target gets a new action
    ("<name> Depth Pose Retarget") with one key per frame on every mapped bone (and the
    root's location); its previous action stays in the file. progress(fraction) is
    called along the way; cancelled() -> True stops between chunks (DepthPoseError).
    Raises DepthPoseError for a map that does not fit the target.
    """
    from ..core import retarget as rt
    from ..core.errors import DepthPoseError

    t0 = time.perf_counter()
    rt.check_bone_map(bone_map, target.data.bones.keys())
    if frame_end < frame_start:
        raise DepthPoseError(f"frame range {frame_start}-{frame_end} is empty; set the scene's "
                             "frame range to the fitted frames")
    scene = context.scene
    current = scene.frame_current
    frames = list(range(int(frame_start), int(frame_end) + 1))
    names = source_joint_names()
    notes = []

    # targets: each mapped bone once (the first pair naming it wins), the root last if new
    order, seen = [], set()
    for p in bone_map.pairs:
        if p.target not in seen:
            order.append(p)
            seen.add(p.target)
    targets = [p.target for p in order]
    rotate = [True] * len(targets)
    root_index = None
    if bone_map.root_target is not None:
        if bone_map.root_target in seen:
            root_index = targets.index(bone_map.root_target)
        else:
            targets.append(bone_map.root_target)
            rotate.append(False)
            root_index = len(targets) - 1
    pairs_map = rt.BoneMap(tuple(order), bone_map.root_target, bone_map.root_source)

    own = sorted({n for n in targets for c in target.pose.bones[n].constraints
                  if not c.name.startswith(CONSTRAINT_PREFIX) and not c.mute})
    if own:
        notes.append(f"the target's own constraints on {', '.join(own)} still act on the "
                     "baked keys; mute them to see the motion as retargeted")
    switched = _switch_rigify_to_fk(target)
    if switched:
        notes.append(f"Rigify limbs switched to FK: {', '.join(switched)}")
    remove_retarget_constraints(target)

    try:
        scene.frame_set(frames[0])
        src_bones = source.data.bones
        src_world = _m(source.matrix_world)
        src_rest = src_world @ np.stack([_m(src_bones[n].matrix_local) for n in names])
        tgt_world = _m(target.matrix_world)
        tgt_rest = tgt_world @ np.stack([_m(target.data.bones[n].matrix_local) for n in targets])
        posed = read_source_motion(context, source, frames, progress)

        rot = rt.retarget_rotations(pairs_map, _orthonormal(src_rest[:, :3, :3]),
                                    _orthonormal(posed[:, :, :3, :3]),
                                    _orthonormal(tgt_rest[:len(order), :3, :3]))
        all_rot = np.empty((len(frames), len(targets), 3, 3))
        all_rot[:, :len(order)] = rot
        if len(targets) > len(order):                   # a root that only moves
            all_rot[:, len(order):] = _orthonormal(tgt_rest[len(order):, :3, :3])
        root_positions = np.zeros((len(frames), 3))
        scale = 1.0
        if root_index is not None:
            j = rt.sk.JOINT_INDEX[bone_map.root_source]
            obj_scale = float(np.cbrt(abs(np.linalg.det(tgt_world[:3, :3]))))
            lengths = {n: target.data.bones[n].length * obj_scale for n in targets}
            heads_src = src_rest[:, :3, 3]
            scale = rt.root_scale(pairs_map, heads_src, lengths)
            root_positions = rt.root_motion(heads_src[j], posed[:, j, :3, 3],
                                            tgt_rest[root_index, :3, 3], scale)
    finally:
        scene.frame_set(current)

    guide, constraints = None, []
    try:
        guide = _build_guide(context, target, targets)
        _key_guide(guide, frames, all_rot, root_index, root_positions)
        constraints = _add_constraints(target, guide, targets, root_index, rotate)
        action = _bake(context, target, set(targets), frames, chunk, progress, cancelled)
    finally:
        for pb, c in constraints:
            pb.constraints.remove(c)
        remove_retarget_constraints(target)         # any a failure left half made
        if guide is None:
            guide = bpy.data.objects.get(GUIDE_NAME)
        if guide is not None:
            _remove_guide(guide)
        scene.frame_set(current)
    if progress is not None:
        progress(1.0)
    return RetargetResult(action, (frames[0], frames[-1]), len(targets), scale,
                          time.perf_counter() - t0, tuple(notes))


def _bake(context, target, bone_names, frames, chunk, progress, cancelled):
    """Visual keys of ``bone_names`` on ``frames`` into a new action on ``target``."""
    from bpy_extras import anim_utils

    from ..core.errors import DepthPoseError

    adt = target.animation_data or target.animation_data_create()
    action = bpy.data.actions.new(target.name + ACTION_SUFFIX)
    adt.action = action
    selected = {pb.name: _selected(pb) for pb in target.pose.bones}
    for pb in target.pose.bones:
        _select(pb, pb.name in bone_names)
    options = anim_utils.BakeOptions(
        only_selected=True, do_pose=True, do_object=False, do_visual_keying=True,
        do_constraint_clear=False, do_parents_clear=False, do_clean=False,
        do_location=True, do_rotation=True, do_scale=False, do_bbone=False,
        do_custom_props=False)
    scene = context.scene
    try:
        for start in range(0, len(frames), chunk):
            if cancelled is not None and cancelled():
                raise DepthPoseError("retarget cancelled; the frames baked so far are kept in "
                                     f"action '{action.name}'")
            it = anim_utils.bake_action_iter(target, action=action, bake_options=options)
            it.send(None)
            for f in frames[start:start + chunk]:
                scene.frame_set(f)
                context.view_layer.update()
                it.send(f)
            action = it.send(None)
            if progress is not None:
                progress(0.3 + 0.7 * min(1.0, (start + chunk) / len(frames)))
    finally:
        for pb in target.pose.bones:
            _select(pb, selected.get(pb.name, False))
    return action


def _selected(pb) -> bool:
    """Bone selection: PoseBone.select from Blender 5.0 (what its baker reads), else
    Bone.select (4.2-4.5, what their baker reads)."""
    return pb.select if hasattr(pb, "select") else pb.bone.select


def _select(pb, value: bool) -> None:
    if hasattr(pb, "select"):
        pb.select = value
    else:
        pb.bone.select = value


# ---- settings, operators, panel ----------------------------------------------------------

def _source_armature(context):
    from .. import bpy_glue

    objects = bpy_glue.find_rig(context.scene)
    return objects.armature if objects is not None else None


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
        if _source_armature(context) is None:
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
            result = retarget(context, _source_armature(context), s.target,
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


def _panel_base():
    from ..panels.main_panel import DepthPoseStagePanel
    return DepthPoseStagePanel


class DEPTHPOSE_PT_retarget(_panel_base(), bpy.types.Panel):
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


classes = (DEPTHPOSE_PG_bone_pair, DEPTHPOSE_PG_retarget, DEPTHPOSE_OT_guess_bone_map,
           DEPTHPOSE_OT_save_bone_map, DEPTHPOSE_OT_load_bone_map, DEPTHPOSE_OT_bone_pair_add,
           DEPTHPOSE_OT_bone_pair_remove, DEPTHPOSE_OT_retarget, DEPTHPOSE_UL_bone_pairs,
           DEPTHPOSE_PT_retarget)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.Scene.depth_pose_retarget = bpy.props.PointerProperty(type=DEPTHPOSE_PG_retarget)


def unregister():
    del bpy.types.Scene.depth_pose_retarget
    _unregister()
