"""The rig in Blender: armature from a core Rig, vertex-group weights both ways, poses
both ways, and the Armature modifier deforming exactly as core LBS."""
from __future__ import annotations

import numpy as np

from depth_pose.core import armature as am
from depth_pose.core import skeleton as sk
from depth_pose.core import world


def test_armature_matches_core_rig(bpy, built, small_rig, transform, blend):
    arm, body = built.armature, built.body
    bones = arm.data.bones
    assert sorted(b.name for b in bones) == sorted(sk.JOINT_NAMES) and len(bones) == 18
    heads = world.apply(transform, small_rig.rest_joints)
    tails = sk.bone_tails(heads)
    for j, name in enumerate(sk.JOINT_NAMES):
        bone = bones[name]
        parent = sk.PARENTS[j]
        assert (bone.parent.name if bone.parent else None) == \
            (sk.JOINT_NAMES[parent] if parent >= 0 else None), name
        np.testing.assert_allclose(bone.head_local, heads[j], atol=1e-5)
        np.testing.assert_allclose(bone.tail_local, tails[j], atol=1e-5)
        assert abs(bone.length - np.linalg.norm(tails[j] - heads[j])) < 1e-5
        assert bone.use_deform
    # rolls: Blender's rest frames are the documented ones (Z toward the subject's front)
    _, _, frames = am.rig_bone_frames(heads)
    np.testing.assert_allclose(blend.rig.bone_frames(arm), frames, atol=1e-5)
    np.testing.assert_allclose(blend.rig.rig_transform(arm), transform)
    assert np.allclose(np.array(arm.matrix_world), np.eye(4))
    # the body: parent, modifier, one group per bone
    assert body.parent == arm and body.parent_type == 'OBJECT'
    mods = [m for m in body.modifiers if m.type == 'ARMATURE']
    assert len(mods) == 1 and mods[0].object == arm and mods[0].use_vertex_groups
    assert [g.name for g in body.vertex_groups] == list(sk.JOINT_NAMES)
    co = np.empty(len(body.data.vertices) * 3, np.float32)
    body.data.vertices.foreach_get("co", co)
    np.testing.assert_allclose(co.reshape(-1, 3), world.apply(transform, small_rig.rest_vertices),
                               atol=1e-5)
    assert blend.rig.find_rig(bpy.context.scene) == built


def test_vertex_groups_round_trip_weights(built, small_rig, blend):
    back = blend.rig.read_weights(built.body)
    assert back.shape == small_rig.weights.shape
    assert abs(back - small_rig.weights).max() < 1e-6


def test_read_back_rig(built, small_rig, blend):
    rig = blend.rig.rig_from_objects(built)
    np.testing.assert_allclose(rig.rest_vertices, small_rig.rest_vertices, atol=1e-5)
    np.testing.assert_allclose(rig.rest_joints, small_rig.rest_joints, atol=1e-5)
    np.testing.assert_array_equal(rig.faces, small_rig.faces)
    assert abs(rig.weights - small_rig.weights).max() < 1e-6


def test_posed_armature_deforms_like_core_lbs(bpy, built, small_rig, transform, blend, random_pose):
    rng = np.random.default_rng(11)
    arm, body = built.armature, built.body
    for _ in range(4):
        pose = random_pose(rng)
        blend.rig.set_pose(arm, pose)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        got = blend.mesh.evaluated_vertices(body, depsgraph)
        expect = world.apply(transform, small_rig.posed_vertices(pose))
        assert np.abs(got - expect).max() < 1e-4  # 0.1 mm
        back = blend.rig.get_pose(arm)
        np.testing.assert_allclose(back.rotations, pose.rotations, atol=1e-6)
        np.testing.assert_allclose(back.root_translation, pose.root_translation, atol=1e-6)
        # joints: posed bone heads are the core's forward kinematics
        joints, _ = sk.forward_kinematics(small_rig.rest_joints, pose)
        heads = np.array([arm.pose.bones[n].head for n in sk.JOINT_NAMES])
        np.testing.assert_allclose(heads, world.apply(transform, joints), atol=1e-5)


def test_repaint_changes_read_back_weights(built, small_rig, blend):
    body = built.body
    w = small_rig.weights.tocsr()
    v = int(np.argmax(w[:, sk.JOINT_INDEX["ElbowLeft"]].toarray().ravel()))
    before = blend.rig.read_weights(body)[v].toarray().ravel()
    # the artist paints some WristLeft weight onto an elbow vertex (REPLACE, like a brush)
    body.vertex_groups["WristLeft"].add([v], 1.0, 'REPLACE')
    after = blend.rig.read_weights(body)[v].toarray().ravel()
    assert not np.allclose(before, after)
    assert np.isclose(after.sum(), 1.0)
    raw = before.copy()
    raw[sk.JOINT_INDEX["WristLeft"]] = 1.0
    np.testing.assert_allclose(after, raw / raw.sum(), atol=1e-6)
    # other vertices are untouched; the fit's rig sees the new weights
    rows = np.arange(w.shape[0]) != v
    assert abs(blend.rig.read_weights(body)[rows] - w[rows]).max() < 1e-6
    rig = blend.rig.rig_from_objects(built)
    np.testing.assert_allclose(rig.weights[v].toarray().ravel(), after, atol=1e-9)
    # a vertex removed from every group falls back to its nearest joint
    for group in body.vertex_groups:
        group.remove([v])
    assert blend.rig.read_weights(body)[v].nnz == 0
    row = blend.rig.rig_from_objects(built).weights[v].toarray().ravel()
    assert row.sum() == 1.0 and row.max() == 1.0


def test_rebuild_replaces_only_its_own(bpy, built, blend, small_rig, transform):
    user = bpy.data.objects.new("User Empty", None)
    bpy.context.scene.collection.objects.link(user)
    n_objects = len(bpy.data.objects)
    again = blend.rig.build_rig(bpy.context, small_rig, transform)
    assert len(bpy.data.objects) == n_objects
    assert len(bpy.data.armatures) == 1 and len(bpy.data.meshes) == 1
    assert blend.rig.find_rig(bpy.context.scene) == again
    assert user.name in bpy.context.scene.objects
