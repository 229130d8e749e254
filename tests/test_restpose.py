"""Rest pose as captured, T or A (core/restpose.py): the new rest has level (T) or
45-degree (A) arms and straight legs, and every fitted frame's joints stay where they
were, in core and in Blender; ``rig --rest-pose`` writes such a rig."""
from __future__ import annotations

import json

import numpy as np
import pytest

from depth_pose.core import armature as am
from depth_pose.core import restpose
from depth_pose.core import skeleton as sk
from depth_pose.core.errors import DepthPoseError
from depth_pose.core.retarget import angle_between_deg

J = sk.JOINT_INDEX
#: The bar the task sets: joints of every frame identical within 1e-5 m. Core measures
#: ~1e-15 m (float64); Blender's float32 bones ~1e-6 m on a 2.6 m-away rig.
SAME_M = 1e-5


def _elevation_deg(rest, a, b):
    left, up, _ = am.subject_axes(rest)
    d = rest[J[b]] - rest[J[a]]
    d /= np.linalg.norm(d)
    return np.degrees(np.arcsin(np.clip(d @ up, -1, 1))), abs(d @ np.cross(left, up))


@pytest.mark.parametrize("mode, arm_deg", [("t", 0.0), ("a", -45.0)])
def test_rest_pose_shape_and_animation_unchanged(small_rig, random_pose, mode, arm_deg):
    rig, offset = restpose.repose_rig(small_rig, mode)
    rest = rig.rest_joints
    for a, b in (("ShoulderLeft", "ElbowLeft"), ("ElbowLeft", "WristLeft"),
                 ("ShoulderRight", "ElbowRight"), ("ElbowRight", "WristRight")):
        elevation, forward = _elevation_deg(rest, a, b)
        assert abs(elevation - arm_deg) < 0.01 and forward < 1e-6, (a, elevation)
    left, up, forward = am.subject_axes(rest)
    cap = small_rig.rest_joints
    for hip, knee, ankle in (("HipLeft", "KneeLeft", "AnkleLeft"),
                             ("HipRight", "KneeRight", "AnkleRight")):
        thigh, shin = rest[J[knee]] - rest[J[hip]], rest[J[ankle]] - rest[J[knee]]
        assert angle_between_deg(thigh, shin) < 0.01                    # knee straight
        assert abs(thigh @ forward) < 1e-9 and (thigh @ up) < 0         # in the frontal plane
        # the captured stance width: the sideways angle of the hip-ankle line is kept
        line = cap[J[ankle]] - cap[J[hip]]
        side = np.degrees(np.arctan2(line @ left, -(line @ up)))
        assert abs(np.degrees(np.arctan2(thigh @ left, -(thigh @ up))) - side) < 0.01
    np.testing.assert_allclose(sk.bone_lengths(rest), sk.bone_lengths(small_rig.rest_joints),
                               atol=1e-12)
    # the body went with the skeleton: hand vertices are near the new wrists
    near = np.linalg.norm(small_rig.rest_vertices - small_rig.rest_joints[J["WristLeft"]],
                          axis=1) < 0.05
    moved = np.linalg.norm(rig.rest_vertices[near] - rest[J["WristLeft"]], axis=1)
    assert moved.max() < 0.08
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(20):
        pose = random_pose(rng)
        before, _ = sk.forward_kinematics(small_rig.rest_joints, pose)
        after, _ = sk.forward_kinematics(rest, restpose.convert_pose(pose, offset,
                                                                     small_rig.rest_joints))
        worst = max(worst, float(np.abs(after - before).max()))
    assert worst < SAME_M


def test_captured_is_identity_and_bad_mode(small_rig):
    rig, offset = restpose.repose_rig(small_rig, "captured")
    assert rig is small_rig and np.allclose(offset.rotations, np.eye(3))
    with pytest.raises(DepthPoseError, match="rest pose 'x'"):
        restpose.rest_offset(small_rig.rest_joints, "x")


def test_blender_t_pose_rig_keeps_the_fitted_joints(bpy, scene, blend, small_rig, transform,
                                                    random_pose):
    """The T-pose armature, keyed with the converted poses, puts every bone head where
    the captured rig's poses put the joints (world, after Blender's evaluation)."""
    from depth_pose.core import world

    rig, offset = restpose.repose_rig(small_rig, "t")
    objects = blend.rig.build_rig(bpy.context, rig, transform)
    rng = np.random.default_rng(2)
    poses = [random_pose(rng, 40.0) for _ in range(4)]
    fitted = {k: (restpose.convert_pose(p, offset, small_rig.rest_joints), 0.01)
              for k, p in enumerate(poses)}
    blend.keys.key_fits(scene, objects.armature, fitted, first_frame=1, replace_all=True)
    arm = objects.armature
    worst = 0.0
    for k, pose in enumerate(poses):
        scene.frame_set(1 + k)
        expect = world.apply(transform, sk.forward_kinematics(small_rig.rest_joints, pose)[0])
        heads = np.array([(arm.matrix_world @ arm.pose.bones[n].head) for n in sk.JOINT_NAMES])
        worst = max(worst, float(np.abs(heads - expect).max()))
    print(f"\nT-pose rig in Blender: worst joint {worst * 1e6:.2f} um from the captured rig's")
    assert worst < SAME_M
    # and the armature's rest is a T: the left upper arm bone points along the subject's left
    bones = arm.data.bones
    d = np.array(bones["ShoulderLeft"].tail_local) - np.array(bones["ShoulderLeft"].head_local)
    left = world.apply(transform, small_rig.rest_joints)
    left, _, _ = am.subject_axes(left)
    assert angle_between_deg(d, left) < 0.01


def test_rig_command_rest_pose(small_rig, tmp_path):
    from depth_pose import cli
    from depth_pose.core.results import joints_from_json, write_mesh_ply

    mesh = tmp_path / "body.ply"
    write_mesh_ply(mesh, small_rig.rest_vertices, small_rig.faces)
    assert cli.main(["rig", str(mesh), "--out", str(tmp_path / "a"), "--rest-pose", "a",
                     "--no-scene"]) == 0
    rest = joints_from_json(json.loads((tmp_path / "a" / "rig.json").read_text())["rest_joints"])
    elevation, _ = _elevation_deg(rest, "ShoulderLeft", "ElbowLeft")
    assert abs(elevation + 45.0) < 0.01
    with pytest.raises(SystemExit):
        cli.main(["rig", str(mesh), "--out", str(tmp_path / "b"), "--rest-pose", "x"])


def _fake_report(small_rig, random_pose):
    """A fit's report as run_pipeline returns it: a FitTrack of three fitted poses and a
    failed frame."""
    from depth_pose.core.pipeline import PipelineReport
    from depth_pose.core.results import FitTrack, FittedPose

    rng = np.random.default_rng(4)
    fits = FitTrack(4)
    for _ in range(3):
        pose = random_pose(rng)
        joints, _ = sk.forward_kinematics(small_rig.rest_joints, pose)
        fits.append(FittedPose(pose=pose, joints=joints, rmse=0.01, rmse_init=0.02))
    fits.append(None)
    return PipelineReport(frames=(0, 1, 2, 3), fits=fits, rig=small_rig)


def test_fit_report_reposed_keeps_every_frames_joints(small_rig, random_pose):
    """What ``fit --rest-pose a`` writes into scene.blend: the report's rig reposed and
    each fitted pose converted; the fitted joints (camera space) are unchanged."""
    report = _fake_report(small_rig, random_pose)
    out = restpose.repose_report(report, "a")
    assert out.fits[3] is None and out.rig is not small_rig
    for fit in out.fits[:3]:
        joints, _ = sk.forward_kinematics(out.rig.rest_joints, fit.pose)
        assert np.abs(joints - fit.joints).max() < SAME_M
    assert restpose.repose_report(report, "captured") is report


def test_build_rig_operator_rest_pose(bpy, scene, blend, small_rig):
    """Build Rig from Selected Mesh with Rest Pose T: level arms, straight legs."""
    cam = small_rig.rest_vertices
    zup = np.stack([cam[:, 0], cam[:, 2] - cam[:, 2].mean(), -cam[:, 1]], axis=1)
    zup[:, 2] -= zup[:, 2].min()
    mesh = bpy.data.meshes.new("artist_body")
    mesh.from_pydata(zup.astype(np.float32), [], small_rig.faces.astype(np.int32))
    obj = bpy.data.objects.new("artist_body", mesh)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    assert bpy.ops.depth_pose.build_rig(selected_mesh=True, rest_pose='T') == {'FINISHED'}
    bones = blend.rig.find_rig(scene).armature.data.bones
    heads = np.array([bones[n].head_local for n in sk.JOINT_NAMES])
    for a, b in (("ShoulderLeft", "ElbowLeft"), ("ElbowRight", "WristRight")):
        elevation, _ = _elevation_deg(heads, a, b)
        assert abs(elevation) < 0.01
    left, up, forward = am.subject_axes(heads)
    thigh = heads[J["KneeLeft"]] - heads[J["HipLeft"]]
    shin = heads[J["AnkleLeft"]] - heads[J["KneeLeft"]]
    assert angle_between_deg(thigh, shin) < 0.01 and abs(thigh @ forward) < 1e-4


def test_fit_scene_blend_in_a_pose(bpy, addon, blend, small_rig, random_pose, tmp_path):
    """cli's scene.blend writer with --rest-pose a: the saved armature's bone heads on
    every keyed frame are the fitted joints."""
    import importlib
    from argparse import Namespace

    cli = importlib.import_module(addon.__name__ + ".cli")
    report = _fake_report(small_rig, random_pose)
    out = tmp_path / "out"
    out.mkdir()
    args = Namespace(out=out, capture=tmp_path, rest_pose="a")
    cli._write_scene_blend(args, restpose.repose_report(report, args.rest_pose))
    bpy.ops.wm.open_mainfile(filepath=str(out / "scene.blend"))
    arm = blend.rig.find_rig(bpy.context.scene).armature
    transform = blend.rig.rig_transform(arm)
    from depth_pose.core import world
    worst = 0.0
    for k in range(3):
        bpy.context.scene.frame_set(1 + k)
        heads = np.array([arm.matrix_world @ arm.pose.bones[n].head for n in sk.JOINT_NAMES])
        fitted = world.apply(transform, report.fits[k].joints)
        worst = max(worst, float(np.abs(heads - fitted).max()))
    assert worst < SAME_M
    bones = arm.data.bones
    rest = world.apply(np.linalg.inv(transform),
                       np.array([bones[n].head_local for n in sk.JOINT_NAMES]))
    assert abs(_elevation_deg(rest, "ShoulderLeft", "ElbowLeft")[0] + 45.0) < 0.01
    bpy.ops.wm.read_homefile(use_empty=True)
