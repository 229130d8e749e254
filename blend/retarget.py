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

The operators and settings are ``operators/retarget.py``, the panel
``panels/retarget_panel.py``.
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
    from . import actions
    from ..core import armature as am

    actions.new_action(guide, GUIDE_NAME, "retarget_guide")
    frames = np.asarray(frames, dtype=np.float64)
    for k, pb in enumerate(guide.pose.bones):
        pb.rotation_mode = 'QUATERNION'
        rest = _m(pb.bone.matrix_local)
        r = _orthonormal(rest[:3, :3])
        basis = np.einsum("ba,fbc->fac", r, rotations[:, k])        # R_rest^T G(t)
        quats = am.continuous_quaternions(am.quaternions_from_matrices(basis))
        for i in range(4):
            path = f'pose.bones["{pb.name}"].rotation_quaternion'
            actions.write_keys(actions.fcurve_ensure(guide, path, i, pb.name), frames, quats[:, i])
        if k == root_index:
            loc = (root_positions - rest[:3, 3]) @ r                   # R_rest^T (p - head)
            for i in range(3):
                actions.write_keys(actions.fcurve_ensure(guide, f'pose.bones["{pb.name}"].location',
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


# ---- the source ----------------------------------------------------------

def source_armature(context):
    """Our fitted armature in the scene, or None."""
    from .rig import find_rig

    objects = find_rig(context.scene)
    return objects.armature if objects is not None else None
