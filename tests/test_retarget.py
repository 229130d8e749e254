"""Retargeting: bone-map guesses and presets (core), and the bake onto Rigify and
Mixamo-named armatures in the bpy wheel (bone directions and root motion against our
armature's, on every frame; no constraint left)."""
from __future__ import annotations

import importlib
import json

import numpy as np
import pytest

from depth_pose.core import retarget as rt
from depth_pose.core import skeleton as sk
from depth_pose.core.errors import DepthPoseError

MIXAMO = ["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "HeadTop_End",
          "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftHandIndex1",
          "RightShoulder", "RightArm", "RightForeArm", "RightHand",
          "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LeftToe_End",
          "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase"]
UNREAL = ["root", "pelvis", "spine_01", "spine_02", "spine_03", "neck_01", "head",
          "clavicle_l", "upperarm_l", "lowerarm_l", "hand_l", "upperarm_twist_01_l",
          "clavicle_r", "upperarm_r", "lowerarm_r", "hand_r", "thigh_l", "calf_l", "foot_l",
          "ball_l", "thigh_r", "calf_r", "foot_r", "ball_r", "ik_foot_root"]

#: Bars measured on the tests below (seeds 0-2, 6 frames each): aligned bones of the
#: Mixamo and metarig targets follow ours within 0.01 degrees (float32 bone matrices and
#: quaternion keys), the generated Rigify rig's ORG limb bones within 0.05 degrees.
#: A few degrees would still read as the same motion; 0.5 leaves room for other machines.
ALIGN_BAR_DEG = 0.5
ROOT_BAR_M = 1e-3


def _sides(m):
    return {p.target: (p.source, p.align) for p in m.pairs}


@pytest.mark.parametrize("prefix", ["mixamorig:", "mixamorig1:", "Character1_", ""])
def test_guess_mixamo_any_prefix(prefix):
    m = rt.guess_bone_map([prefix + n for n in MIXAMO])
    assert m.kind == "mixamo" and m.root_target == prefix + "Hips"
    pairs = _sides(m)
    assert pairs[prefix + "LeftArm"] == ("ShoulderLeft", True)
    assert pairs[prefix + "RightUpLeg"] == ("HipRight", True)
    assert pairs[prefix + "LeftShoulder"] == ("ShoulderCenter", False)   # clavicle: no align
    assert prefix + "LeftToe_End" not in pairs and prefix + "LeftHandIndex1" not in pairs
    assert m.unmapped == ()


def test_guess_rigify_kinds():
    meta = ["spine", "spine.001", "spine.002", "spine.003", "spine.004", "spine.005",
            "spine.006", "shoulder.L", "upper_arm.L", "forearm.L", "hand.L", "shoulder.R",
            "upper_arm.R", "forearm.R", "hand.R", "thigh.L", "shin.L", "foot.L", "toe.L",
            "thigh.R", "shin.R", "foot.R", "toe.R", "heel.02.L", "f_index.01.L"]
    m = rt.guess_bone_map(meta)
    assert m.kind == "rigify_metarig" and m.root_target == "spine" and m.unmapped == ()
    deform = rt.guess_bone_map(["DEF-" + n for n in meta] + ["root", "ORG-spine"])
    assert deform.kind == "rigify_deform" and _sides(deform)["DEF-shin.R"] == ("KneeRight", True)
    gen = rt.guess_bone_map(meta + ["root", "torso", "hips", "chest", "neck", "head",
                                    "upper_arm_fk.L", "forearm_fk.L", "hand_fk.L",
                                    "upper_arm_fk.R", "forearm_fk.R", "hand_fk.R",
                                    "thigh_fk.L", "shin_fk.L", "foot_fk.L", "toe_fk.L",
                                    "thigh_fk.R", "shin_fk.R", "foot_fk.R", "toe_fk.R",
                                    "upper_arm_ik.L", "MCH-foot_fk.L"])
    assert gen.kind == "rigify" and gen.root_target == "torso"
    assert _sides(gen)["forearm_fk.L"] == ("ElbowLeft", True)
    assert not any(t.startswith(("MCH-", "ORG-", "DEF-")) or "_ik" in t for t in gen.targets())


def test_guess_other_humanoids():
    m = rt.guess_bone_map(UNREAL)
    s = _sides(m)
    assert m.root_target == "pelvis" and s["pelvis"] == ("HipCenter", False)
    assert s["upperarm_l"] == ("ShoulderLeft", True) and s["lowerarm_r"] == ("ElbowRight", True)
    assert s["calf_l"] == ("KneeLeft", True) and s["ball_r"] == ("FootRight", True)
    assert s["spine_01"][0] == "Spine" and s["spine_03"][0] == "ShoulderCenter"
    assert "upperarm_twist_01_l" not in s and "ik_foot_root" not in s and "root" not in s
    other = rt.guess_bone_map(["Hip", "Waist", "Chest", "Neck", "Head", "L_UpperArm",
                               "L_Elbow", "L_Wrist", "R_UpperArm", "R_Elbow", "R_Wrist",
                               "Thigh.L", "Knee.L", "Ankle.L", "LeftToe", "Thigh.R", "Knee.R",
                               "Ankle.R", "RightToe", "LeftHip_helper"])
    s = _sides(other)
    assert s["L_Elbow"][0] == "ElbowLeft" and s["Knee.R"][0] == "KneeRight"
    assert s["LeftToe"][0] == "FootLeft" and s["Chest"][0] == "ShoulderCenter"
    assert other.unmapped == ()
    daz = ["hip", "pelvis", "abdomenLower", "abdomenUpper", "chestLower", "chestUpper",
           "neckLower", "neckUpper", "head", "lCollar", "lShldrBend", "lShldrTwist",
           "lForearmBend", "lForearmTwist", "lHand", "rCollar", "rShldrBend", "rForearmBend",
           "rHand", "lThighBend", "lThighTwist", "lShin", "lFoot", "lToe", "rThighBend",
           "rShin", "rFoot", "rToe", "lIndex1"]
    s = _sides(rt.guess_bone_map(daz))
    assert s["lShldrBend"] == ("ShoulderLeft", True) and s["rForearmBend"][0] == "ElbowRight"
    assert s["lCollar"] == ("ShoulderCenter", False) and s["rToe"][0] == "FootRight"
    assert s["hip"][0] == "HipCenter" and s["abdomenLower"][0] == "Spine"
    assert s["chestUpper"][0] == "ShoulderCenter" and "lShldrTwist" not in s
    cc = ["CC_Base_" + n for n in ("Hip", "Pelvis", "Waist", "Spine01", "Spine02", "Head",
                                   "L_Clavicle", "L_Upperarm", "L_Forearm", "L_Hand",
                                   "R_Clavicle", "R_Upperarm", "R_Forearm", "R_Hand",
                                   "L_Thigh", "L_Calf", "L_Foot", "L_ToeBase",
                                   "R_Thigh", "R_Calf", "R_Foot", "R_ToeBase")]
    m = rt.guess_bone_map(cc)
    s = _sides(m)
    assert m.root_target == "CC_Base_Hip" and s["CC_Base_R_Calf"][0] == "KneeRight"
    assert s["CC_Base_Waist"][0] == "Spine" and s["CC_Base_Spine02"][0] == "ShoulderCenter"
    own = rt.guess_bone_map(["Armature_" + j for j in sk.JOINT_NAMES])
    assert own.kind == "depth_pose" and own.root_target == "Armature_ShoulderCenter"
    assert own.root_source == "ShoulderCenter" and len(own.pairs) == sk.NUM_JOINTS
    with pytest.raises(DepthPoseError, match="no bones"):
        rt.guess_bone_map([])


def test_preset_round_trip_and_errors(tmp_path):
    m = rt.guess_bone_map(["mixamorig:" + n for n in MIXAMO])
    path = rt.save_bone_map(tmp_path / "mixamo.json", m)
    data = json.loads(path.read_text())
    assert data["format"] == "depth_pose.bone_map" and data["root"]["target"] == "mixamorig:Hips"
    back = rt.load_bone_map(path)
    assert back.pairs == m.pairs and back.root_target == m.root_target
    data["pairs"][0]["source"] = "Pelvis"
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(DepthPoseError, match="not one of the 18 joints"):
        rt.load_bone_map(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text("{}")
    with pytest.raises(DepthPoseError, match="not a Depth Pose bone map"):
        rt.load_bone_map(tmp_path / "other.json")
    with pytest.raises(DepthPoseError, match="lacks: mixamorig:Hips"):
        rt.check_bone_map(m, [t for t in m.targets() if t != "mixamorig:Hips"])


def test_aligned_pairs_point_along_the_source():
    """Core math: an aligned target bone's Y axis is the source bone's on every frame,
    whatever its rest direction (an A-pose arm against a T-pose one)."""
    rng = np.random.default_rng(3)

    def rotations(n):
        q = rng.normal(size=(n, 4))
        from depth_pose.core import armature as am
        return am.matrices_from_quaternions(q)

    src_rest = rotations(sk.NUM_JOINTS)
    posed = rotations(5 * sk.NUM_JOINTS).reshape(5, sk.NUM_JOINTS, 3, 3)
    m = rt.BoneMap((rt.BonePair("ShoulderLeft", "a", True), rt.BonePair("Spine", "b", False)))
    tgt_rest = rotations(2)
    out = rt.retarget_rotations(m, src_rest, posed, tgt_rest)
    j = sk.JOINT_INDEX["ShoulderLeft"]
    assert rt.angle_between_deg(out[:, 0, :, 1], posed[:, j, :, 1]).max() < 1e-6
    s = sk.JOINT_INDEX["Spine"]   # not aligned: the same turn from rest as the source
    np.testing.assert_allclose(out[:, 1] @ tgt_rest[1].T, posed[:, s] @ src_rest[s].T,
                               atol=1e-9)
    r = rt.rotation_between(np.array([[0, 0, 1.0], [1.0, 0, 0]]),
                            np.array([[0, 0, -1.0], [0, 1.0, 0]]))
    np.testing.assert_allclose(r[0] @ [0, 0, 1.0], [0, 0, -1.0], atol=1e-12)
    np.testing.assert_allclose(r[1] @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-12)


# ---- in Blender --------------------------------------------------------------------------

N_RANDOM = 6           # frames 1-6: random poses (every joint up to 40 degrees off rest)
N_MARCH = 30           # frames 7-36: one second of marching in place (core/synth/motion.py)
N_FRAMES = N_RANDOM + N_MARCH


@pytest.fixture
def retarget_mod(addon):
    return importlib.import_module(addon.__name__ + ".blend.retarget")


def _march_poses(small_rig):
    """The synthetic march (held-out motion, seed 4) on the small rig, camera axes, with
    the root's travel; feet kept at the rest's height."""
    from depth_pose.core.synth import body as sb
    from depth_pose.core.synth import motion as sm
    from depth_pose.core.synth.poses import to_camera_axes

    a = sb.BODY_TO_CAMERA
    offset = small_rig.rest_joints[sk.ROOT] - (small_rig.rest_joints @ a)[sk.ROOT] @ a.T
    rest_body = (small_rig.rest_joints - offset) @ a
    motion = sm.make_motion("march", rest_body, N_MARCH, seed=4)
    local = to_camera_axes(motion.local, a)
    poses = []
    for k in range(N_MARCH):
        pose = sk.Pose(local[k], a @ motion.offset[k])
        joints, _ = sk.forward_kinematics(small_rig.rest_joints, pose)
        lowest = max(joints[sk.JOINT_INDEX["AnkleLeft"], 1],
                     joints[sk.JOINT_INDEX["AnkleRight"], 1])
        rest_low = small_rig.rest_joints[sk.JOINT_INDEX["AnkleLeft"], 1]
        t = pose.root_translation + np.array([0.0, rest_low - lowest, 0.0])   # +y is down
        poses.append(sk.Pose(pose.rotations, t))
    return poses


@pytest.fixture
def source(bpy, built, blend, random_pose, small_rig):
    """Our armature keyed on frames 1..N_FRAMES: random poses, then a march."""
    rng = np.random.default_rng(0)
    poses = [random_pose(rng, 40.0) for _ in range(N_RANDOM)] + _march_poses(small_rig)
    fitted = {k: (p, 0.01) for k, p in enumerate(poses)}
    blend.keys.key_fits(bpy.context.scene, built.armature, fitted, first_frame=1, replace_all=True)
    return built.armature


def _armature(bpy, name, bones, location=(0, 0, 0), rotation=(0.0, 0.0, 0.0), scale=1.0):
    """An armature from (name, parent, head, tail) rows, placed in the world."""
    context = bpy.context
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    context.scene.collection.objects.link(obj)
    obj.location = location
    obj.rotation_euler = rotation
    obj.scale = (scale, scale, scale)
    context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    made = {}
    for bname, parent, head, tail in bones:
        eb = data.edit_bones.new(bname)
        eb.head, eb.tail = head, tail
        if parent:
            eb.parent = made[parent]
            eb.use_connect = bool(np.allclose(made[parent].tail, head))
        made[bname] = eb
    bpy.ops.object.mode_set(mode='OBJECT')
    context.view_layer.update()
    return obj


def _mixamo_t_pose(bpy, prefix="mixamorig:", fbx_import=False):
    """A Mixamo-named armature in a T-pose (arms level), 0.9 times a 1.75 m body,
    facing -Y, moved and turned in the world. fbx_import: as a Mixamo FBX arrives in
    Blender, bones in centimetres, Y up, under an object scaled 0.01 and turned 90
    degrees about X."""
    s = 0.9
    rows = []
    for side, x in (("Left", 1.0), ("Right", -1.0)):
        rows += [(f"{side}Shoulder", "Spine2", (0.02 * x, 0, 1.42), (0.17 * x, 0, 1.42)),
                 (f"{side}Arm", f"{side}Shoulder", (0.17 * x, 0, 1.42), (0.45 * x, 0, 1.42)),
                 (f"{side}ForeArm", f"{side}Arm", (0.45 * x, 0, 1.42), (0.70 * x, 0, 1.42)),
                 (f"{side}Hand", f"{side}ForeArm", (0.70 * x, 0, 1.42), (0.78 * x, 0, 1.42)),
                 (f"{side}UpLeg", "Hips", (0.09 * x, 0, 0.95), (0.10 * x, 0, 0.52)),
                 (f"{side}Leg", f"{side}UpLeg", (0.10 * x, 0, 0.52), (0.10 * x, 0.02, 0.09)),
                 (f"{side}Foot", f"{side}Leg", (0.10 * x, 0.02, 0.09), (0.10 * x, -0.11, 0.02)),
                 (f"{side}ToeBase", f"{side}Foot", (0.10 * x, -0.11, 0.02),
                  (0.10 * x, -0.18, 0.02))]
    rows = [("Hips", None, (0, 0, 0.97), (0, 0, 1.07)),
            ("Spine", "Hips", (0, 0, 1.07), (0, 0, 1.19)),
            ("Spine1", "Spine", (0, 0, 1.19), (0, 0, 1.30)),
            ("Spine2", "Spine1", (0, 0, 1.30), (0, 0, 1.44)),
            ("Neck", "Spine2", (0, 0, 1.44), (0, 0.01, 1.54)),
            ("Head", "Neck", (0, 0.01, 1.54), (0, 0.01, 1.72))] + rows
    if fbx_import:
        to_y_up = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])   # undone by +90 about X
        rows = [(prefix + n, prefix + p if p else None, 100 * s * to_y_up @ h,
                 100 * s * to_y_up @ t) for n, p, h, t in rows]
        return _armature(bpy, "Mixamo", rows, location=(1.5, 0.5, 0.0),
                         rotation=(np.pi / 2, 0.0, 0.4), scale=0.01)
    rows = [(prefix + n, prefix + p if p else None, np.multiply(h, s), np.multiply(t, s))
            for n, p, h, t in rows]
    return _armature(bpy, "Mixamo", rows, location=(1.5, 0.5, 0.0), rotation=(0.0, 0.0, 0.4))


def _world_rot(obj, pb):
    m = np.array(obj.matrix_world, dtype=np.float64) @ np.array(pb.matrix, dtype=np.float64)
    u, _, vt = np.linalg.svd(m[:3, :3])
    return u @ vt, m[:3, 3]


def _check_follow(bpy, source, target, bone_map, check_bones=None):
    """Worst angle (deg) of the aligned bones and root error (m) over all frames."""
    from depth_pose.core import retarget as core_rt

    scene = bpy.context.scene
    src_bones = {n: source.pose.bones[n] for n in sk.JOINT_NAMES}
    src_rest = {n: np.array(source.matrix_world) @ np.array(source.data.bones[n].matrix_local)
                for n in sk.JOINT_NAMES}
    pairs = check_bones if check_bones is not None else \
        [(p.source, p.target) for p in bone_map.pairs if p.align]
    worst, root_err = 0.0, 0.0
    scene.frame_set(1)
    root_rest = None
    if bone_map.root_target:
        root_rest = np.array(target.matrix_world) @ np.array(
            target.data.bones[bone_map.root_target].matrix_local)
        j = bone_map.root_source
        src_root_rest = src_rest[j][:3, 3]
        lengths = {n: target.data.bones[n].length * np.cbrt(np.linalg.det(
            np.array(target.matrix_world)[:3, :3])) for n in target.data.bones.keys()}
        scale = core_rt.root_scale(bone_map, np.array([src_rest[n][:3, 3]
                                                       for n in sk.JOINT_NAMES]), lengths)
    for f in range(1, N_FRAMES + 1):
        scene.frame_set(f)
        for s_name, t_name in pairs:
            rs, _ = _world_rot(source, src_bones[s_name])
            rt_, _ = _world_rot(target, target.pose.bones[t_name])
            worst = max(worst, float(core_rt.angle_between_deg(rs[:, 1], rt_[:, 1])))
        if root_rest is not None:
            _, ps = _world_rot(source, src_bones[bone_map.root_source])
            _, pt = _world_rot(target, target.pose.bones[bone_map.root_target])
            expect = root_rest[:3, 3] + scale * (ps - src_root_rest)
            root_err = max(root_err, float(np.linalg.norm(pt - expect)))
    return worst, root_err


def _no_constraints_left(bpy, target):
    assert not any(c.name.startswith("DepthPose") for pb in target.pose.bones
                   for c in pb.constraints)
    assert bpy.data.objects.get("Depth Pose Retarget Guide") is None


@pytest.mark.parametrize("fbx_import", [False, True], ids=["metres", "fbx_cm_scaled"])
def test_retarget_onto_mixamo_t_pose(bpy, source, retarget_mod, fbx_import):
    target = _mixamo_t_pose(bpy, fbx_import=fbx_import)
    bone_map = rt.guess_bone_map(target.data.bones.keys())
    before, _ = _check_follow(bpy, source, target, bone_map)
    assert before > 30.0                  # the check can fail: the motion is far from rest
    result = retarget_mod.retarget(bpy.context, source, target, bone_map, 1, N_FRAMES,
                                   chunk=16)   # 3 chunks
    assert result.frames == (1, N_FRAMES) and result.action.name.startswith("Mixamo")
    anim = importlib.import_module(retarget_mod.__name__.rsplit(".", 1)[0] + ".actions")
    curves = list(anim.action_fcurves(target))
    keyed = {fc.data_path.split('"')[1] for fc in curves}
    assert keyed == set(bone_map.targets())             # the mapped bones, nothing else
    assert all(len(fc.keyframe_points) == N_FRAMES for fc in curves)   # one key a frame
    _no_constraints_left(bpy, target)
    assert sum(len(pb.constraints) for pb in target.pose.bones) == 0
    worst, root_err = _check_follow(bpy, source, target, bone_map)
    print(f"\nmixamo T-pose ({'cm, scaled' if fbx_import else 'm'}): worst aligned bone "
          f"{worst:.4f} deg, root {1000 * root_err:.3f} mm")
    assert worst < ALIGN_BAR_DEG and root_err < ROOT_BAR_M
    # non-aligned bones (pelvis, trunk) turn from rest exactly as ours
    scene = bpy.context.scene
    scene.frame_set(3)
    for p in bone_map.pairs:
        if p.align:
            continue
        rs, _ = _world_rot(source, source.pose.bones[p.source])
        rs0 = np.array(source.data.bones[p.source].matrix_local)[:3, :3]
        rt_, _ = _world_rot(target, target.pose.bones[p.target])
        rt0 = (np.array(target.matrix_world) @ np.array(
            target.data.bones[p.target].matrix_local))[:3, :3]
        rt0 = np.linalg.svd(rt0)[0] @ np.linalg.svd(rt0)[2]
        d = (rs @ rs0.T) @ (rt_ @ rt0.T).T
        assert np.degrees(np.arccos(np.clip((np.trace(d) - 1) / 2, -1, 1))) < ALIGN_BAR_DEG


def test_retarget_onto_rigify_metarig(bpy, source, retarget_mod):
    import addon_utils

    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.active_object
    meta.location = (-1.0, 0.3, 0.0)
    bpy.context.view_layer.update()
    bone_map = rt.guess_bone_map(meta.data.bones.keys())
    assert bone_map.kind == "rigify_metarig" and bone_map.unmapped == ()
    retarget_mod.retarget(bpy.context, source, meta, bone_map, 1, N_FRAMES)
    _no_constraints_left(bpy, meta)
    worst, root_err = _check_follow(bpy, source, meta, bone_map)
    print(f"\nrigify metarig: worst aligned bone {worst:.4f} deg, root {1000 * root_err:.3f} mm")
    assert worst < ALIGN_BAR_DEG and root_err < ROOT_BAR_M


@pytest.fixture(scope="session")
def rigify_blend(bpy, addon, tmp_path_factory):
    """A .blend holding a Rigify rig generated from the human metarig, in an empty scene
    (generation takes 5-20 s, once; it is slower next to other objects)."""
    import addon_utils

    addon_utils.enable("rigify", default_set=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    rig = next(o for o in bpy.context.scene.objects
               if o.type == 'ARMATURE' and "torso" in o.data.bones)
    rig.name = "GeneratedRig"
    path = tmp_path_factory.mktemp("rigify") / "rig.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    bpy.ops.wm.read_homefile(use_empty=True)
    return path


def test_retarget_onto_generated_rigify_rig(bpy, rigify_blend, source, retarget_mod):
    """The generated rig is driven through its FK controls; its ORG limb bones (which the
    DEF bones follow) point along ours."""
    with bpy.data.libraries.load(str(rigify_blend)) as (src, dst):
        dst.objects = ["GeneratedRig"]
    rig = dst.objects[0]
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.update()
    constraints_before = sum(len(pb.constraints) for pb in rig.pose.bones)
    bone_map = rt.guess_bone_map(rig.data.bones.keys())
    assert bone_map.kind == "rigify" and bone_map.root_target == "torso"
    result = retarget_mod.retarget(bpy.context, source, rig, bone_map, 1, N_FRAMES)
    print(f"\nrigify generated rig: {N_FRAMES} frames baked in {result.seconds:.2f} s")
    assert any("switched to FK" in note for note in result.notes)
    assert all(rig.pose.bones[n]["IK_FK"] == 1.0 for n in ("upper_arm_parent.L", "thigh_parent.R"))
    assert sum(len(pb.constraints) for pb in rig.pose.bones) == constraints_before
    _no_constraints_left(bpy, rig)
    limbs = [(p.source, "ORG-" + p.target.replace("_fk", "")) for p in bone_map.pairs
             if p.align and "_fk" in p.target]
    limbs += [(p.source, "DEF-" + p.target.replace("_fk", "")) for p in bone_map.pairs
              if p.target.startswith(("hand_fk", "foot_fk", "toe_fk"))]
    worst, _ = _check_follow(bpy, source, rig, bone_map, check_bones=limbs)
    _, root_err = _check_follow(bpy, source, rig, bone_map, check_bones=[])
    print(f"rigify generated rig: worst ORG/DEF limb bone {worst:.4f} deg over {len(limbs)} "
          f"bones, torso root {1000 * root_err:.3f} mm")
    assert root_err < ROOT_BAR_M
    assert len(limbs) == 20 and worst < ALIGN_BAR_DEG


def test_operators_guess_save_load_retarget(bpy, source, tmp_path):
    """The panel's path: pick a target, guess, save and load the preset, retarget."""
    scene = bpy.context.scene
    target = _mixamo_t_pose(bpy, prefix="Char_")
    s = scene.depth_pose_retarget
    s.target = target
    assert bpy.ops.depth_pose.guess_bone_map() == {'FINISHED'}
    assert len(s.pairs) == 22 and s.root_target == "Char_Hips"
    s.pairs[0].align = True                      # an edit the preset must keep
    path = tmp_path / "char.json"
    assert bpy.ops.depth_pose.save_bone_map(filepath=str(path)) == {'FINISHED'}
    s.pairs.clear()
    assert bpy.ops.depth_pose.load_bone_map(filepath=str(path)) == {'FINISHED'}
    assert len(s.pairs) == 22 and s.pairs[0].align
    from test_operators import _Layout                   # the panel draws with a target set

    calls = []
    bpy.types.DEPTHPOSE_PT_retarget.draw(type("Fake", (), {"layout": _Layout(bpy, calls)})(),
                                         bpy.context)
    assert ("list", "pairs") in calls and ("prop", "root_target") in calls
    scene.frame_start, scene.frame_end = 1, N_FRAMES
    assert bpy.ops.depth_pose.retarget() == {'FINISHED'}
    _no_constraints_left(bpy, target)
    s.pairs[3].target = "NoSuchBone"
    with pytest.raises(RuntimeError, match="lacks: NoSuchBone"):
        bpy.ops.depth_pose.retarget()


def test_cancelled_retarget_leaves_no_constraint(bpy, source, retarget_mod):
    target = _mixamo_t_pose(bpy)
    bone_map = rt.guess_bone_map(target.data.bones.keys())
    calls = []

    def cancelled():
        calls.append(1)
        return len(calls) > 1                     # after the first chunk
    with pytest.raises(Exception, match="cancelled") as raised:   # the extension's own class
        retarget_mod.retarget(bpy.context, source, target, bone_map, 1, N_FRAMES, chunk=10,
                              cancelled=cancelled)
    assert type(raised.value).__name__ == "DepthPoseError"
    _no_constraints_left(bpy, target)
    assert sum(len(pb.constraints) for pb in target.pose.bones) == 0


def test_partial_map_without_root(bpy, source, retarget_mod):
    """Arms only, no root motion: the arms follow, every other bone stays at rest."""
    target = _mixamo_t_pose(bpy)
    full = rt.guess_bone_map(target.data.bones.keys())
    arms = rt.BoneMap(tuple(p for p in full.pairs if "Arm" in p.target), None)
    retarget_mod.retarget(bpy.context, source, target, arms, 1, N_FRAMES)
    worst, _ = _check_follow(bpy, source, target, arms)
    assert worst < ALIGN_BAR_DEG
    bpy.context.scene.frame_set(5)
    hips = target.pose.bones["mixamorig:Hips"]
    assert np.allclose(np.array(hips.matrix), np.array(hips.bone.matrix_local), atol=1e-6)
    _no_constraints_left(bpy, target)
