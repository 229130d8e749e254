"""Armature conventions without Blender: bone frames, quaternions and the pose <-> basis
formulas, checked against a numpy emulation of Blender's pose-matrix chain."""
from __future__ import annotations

import numpy as np
import pytest

from depth_pose.core import armature as am
from depth_pose.core import skeleton as sk
from depth_pose.core import world


def random_rotations(rng, n, max_deg=60.0):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.radians(rng.uniform(-max_deg, max_deg, size=n))
    k = np.zeros((n, 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k -= k.transpose(0, 2, 1)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * k @ k


def random_pose(rng, max_deg=60.0):
    return sk.Pose(random_rotations(rng, sk.NUM_JOINTS, max_deg), rng.normal(scale=0.2, size=3))


def rest_joints_camera():
    """A standing subject facing the camera, 2.5 m away (OpenCV camera axes)."""
    from depth_pose.core.synth import body as synth_body

    body = synth_body._layout(synth_body.BodyParams())["joints"]
    return body @ synth_body.BODY_TO_CAMERA.T + np.array([0.1, 0.9, 2.5])


def _h(rot, trans):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, trans
    return m


def blender_deform_matrices(heads, frames, quats, root_loc):
    """Blender's chain: P_k = P_parent Rest_parent^-1 Rest_k Basis_k; deform = P_k Rest_k^-1."""
    rest = [_h(frames[k], heads[k]) for k in range(sk.NUM_JOINTS)]
    basis_rot = am.matrices_from_quaternions(quats)
    pose = [None] * sk.NUM_JOINTS
    for k in range(sk.NUM_JOINTS):
        basis = _h(basis_rot[k], root_loc if k == sk.ROOT else np.zeros(3))
        p = sk.PARENTS[k]
        pose[k] = rest[k] @ basis if p < 0 else pose[p] @ np.linalg.inv(rest[p]) @ rest[k] @ basis
    return np.stack([pose[k] @ np.linalg.inv(rest[k]) for k in range(sk.NUM_JOINTS)])


def test_quaternion_round_trip():
    rng = np.random.default_rng(1)
    rots = random_rotations(rng, 500, 179.0)
    rots[:4] = [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
    q = am.quaternions_from_matrices(rots)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(am.matrices_from_quaternions(q), rots, atol=1e-12)


def test_bone_frames_are_rotations_facing_the_subject_front():
    transform = world.camera_to_world()
    joints = world.apply(transform, rest_joints_camera())
    left, up, forward = am.subject_axes(joints)
    # the subject faces the camera: forward is toward it (world -Y), up is world +Z
    np.testing.assert_allclose(forward, [0, -1, 0], atol=0.05)
    np.testing.assert_allclose(up, [0, 0, 1], atol=0.05)
    np.testing.assert_allclose(left, [1, 0, 0], atol=0.05)  # facing us: their left is our right
    heads, tails, frames = am.rig_bone_frames(joints)
    np.testing.assert_allclose(np.einsum("kab,kac->kbc", frames, frames),
                               np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-12)
    along = (tails - heads) / np.linalg.norm(tails - heads, axis=1, keepdims=True)
    np.testing.assert_allclose(frames[:, :, 1], along, atol=1e-12)
    for name in ("KneeLeft", "ElbowRight", "Spine", "Head"):  # limbs and trunk: Z forward
        assert frames[sk.JOINT_INDEX[name]][:, 2] @ forward > 0.9, name
    for name in ("AnkleLeft", "FootRight"):                    # feet point forward: Z up
        assert frames[sk.JOINT_INDEX[name]][:, 2] @ up > 0.7, name
    # a positive rotation about a hanging leg's local X swings it forward
    hip = sk.JOINT_INDEX["HipLeft"]
    x_axis = frames[hip][:, 0]
    swung = np.cross(x_axis, along[hip])  # direction the bone's tip moves
    assert swung @ forward > 0.9


def test_pose_to_basis_reproduces_core_transforms_in_blender_chain():
    rng = np.random.default_rng(7)
    transform = world.camera_to_world((np.array([0.05, -0.98, 0.1]), 1.1))
    c, offset = transform[:3, :3], transform[:3, 3]
    rest = rest_joints_camera()
    heads, _, frames = am.rig_bone_frames(world.apply(transform, rest))
    for _ in range(5):
        pose = random_pose(rng)
        quats, loc = am.pose_to_basis(pose.rotations, pose.root_translation, c, frames)
        deform = blender_deform_matrices(heads, frames, quats, loc)
        rots, trans = sk.skinning_transforms(rest, pose)
        # core rigid map carried to the world: x_w -> C (R (C^T (x_w - o)) + T) + o
        expect_rot = np.einsum("ab,kbc,dc->kad", c, rots, c)
        expect_trans = trans @ c.T + offset - np.einsum("kab,b->ka", expect_rot, offset)
        np.testing.assert_allclose(deform[:, :3, :3], expect_rot, atol=1e-10)
        np.testing.assert_allclose(deform[:, :3, 3], expect_trans, atol=1e-10)
        back_rot, back_t = am.basis_to_pose(quats, loc, c, frames)
        np.testing.assert_allclose(back_rot, pose.rotations, atol=1e-10)
        np.testing.assert_allclose(back_t, pose.root_translation, atol=1e-12)


def test_batched_conversion_and_continuity():
    rng = np.random.default_rng(3)
    c = world.camera_to_world()[:3, :3]
    _, _, frames = am.rig_bone_frames(world.apply(world.camera_to_world(), rest_joints_camera()))
    poses = [random_pose(rng, 170.0) for _ in range(6)]
    rots = np.stack([p.rotations for p in poses])
    trans = np.stack([p.root_translation for p in poses])
    quats, locs = am.pose_to_basis(rots, trans, c, frames)
    assert quats.shape == (6, 18, 4) and locs.shape == (6, 3)
    for i, p in enumerate(poses):
        q1, l1 = am.pose_to_basis(p.rotations, p.root_translation, c, frames)
        np.testing.assert_allclose(quats[i], q1)
        np.testing.assert_allclose(locs[i], l1)
    smooth = am.continuous_quaternions(quats)
    assert np.all(np.sum(smooth[1:] * smooth[:-1], axis=-1) >= 0)
    np.testing.assert_allclose(am.matrices_from_quaternions(smooth),
                               am.matrices_from_quaternions(quats), atol=1e-12)
