"""Reshaping the rest body (a shape key, or the mesh edited) carries into every fitted
frame, into re-baked completed bodies, into the rig the fit reads back, and into the
per-frame PLY/OBJ sequence (blend/reshape.py, core/bodyseq.py)."""
from __future__ import annotations

import importlib

import numpy as np
import pytest

from depth_pose.core import bodyseq, world
from depth_pose.core import skeleton as sk
from depth_pose.core.results import read_mesh_ply

#: Skinned displacement against Blender's evaluation: float32 vertices ~2.6 m from the
#: origin round to ~0.2 um; measured worst 0.5 um. The moved vertex travels 30 mm.
SAME_M = 1e-5
N_FRAMES = 3


@pytest.fixture
def keyed(bpy, built, blend, random_pose):
    rng = np.random.default_rng(11)
    poses = [random_pose(rng, 40.0) for _ in range(N_FRAMES)]
    blend.keys.key_fits(bpy.context.scene, built.armature, {k: (p, 0.01) for k, p in enumerate(poses)},
                  first_frame=1, replace_all=True)
    return built, poses


def _pick_vertex(small_rig):
    """A vertex on the left forearm, weighted over more than one joint."""
    w = small_rig.weights.toarray()
    elbow = small_rig.rest_joints[sk.JOINT_INDEX["ElbowLeft"]]
    d = np.linalg.norm(small_rig.rest_vertices - elbow, axis=1)
    candidates = np.flatnonzero((d < 0.08) & ((w > 0.05).sum(axis=1) >= 2))
    return int(candidates[0])


def _expected_shift(small_rig, transform, pose, i, delta_world):
    """World shift of vertex i in ``pose`` when its rest moves by delta_world: LBS is
    linear in the rest position, so sum_j w_ij (C R_j C^T) delta."""
    rot, _ = sk.skinning_transforms(small_rig.rest_joints, pose)
    c = transform[:3, :3]
    w = small_rig.weights.toarray()[i]
    blended = np.einsum("j,jab->ab", w, rot)
    return c @ blended @ c.T @ delta_world


def _evaluated(bpy, body, frame):
    scene = bpy.context.scene
    scene.frame_set(frame)
    dg = bpy.context.evaluated_depsgraph_get()
    ev = body.evaluated_get(dg)
    mesh = ev.to_mesh()
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    m = np.array(body.matrix_world)
    return co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]


@pytest.mark.parametrize("how", ["shape_key", "mesh_edit"])
def test_moved_rest_vertex_moves_by_the_skinned_amount(bpy, keyed, blend, small_rig, transform,
                                                       how, addon):
    built, poses = keyed
    body = built.body
    i = _pick_vertex(small_rig)
    before = [_evaluated(bpy, body, 1 + k) for k in range(N_FRAMES)]
    delta = np.array([0.0, -0.03, 0.01])                     # world = body local here
    if how == "shape_key":
        body.shape_key_add(name="Basis")
        key = body.shape_key_add(name="Sculpt")
        key.data[i].co = np.array(key.data[i].co) + delta
        key.value = 1.0
    else:
        v = body.data.vertices[i]
        v.co = np.array(v.co) + delta
        body.data.update()
    worst = 0.0
    for k, pose in enumerate(poses):
        after = _evaluated(bpy, body, 1 + k)
        shift = after - before[k]
        expect = _expected_shift(small_rig, transform, pose, i, delta)
        worst = max(worst, float(np.linalg.norm(shift[i] - expect)))
        others = np.delete(np.linalg.norm(shift, axis=1), i)
        assert others.max() < 1e-5                            # nothing else moved
    print(f"\n{how}: worst skinned shift error {worst * 1e6:.2f} um over {N_FRAMES} frames")
    assert worst < SAME_M
    # the fit reads the reshaped rest body back (camera space)
    rig = blend.rig.rig_from_objects(built)
    moved = world.apply(np.linalg.inv(transform), world.apply(transform,
                                                              small_rig.rest_vertices[i]) + delta)
    np.testing.assert_allclose(rig.rest_vertices[i], moved, atol=1e-5)


def test_rebake_and_sequence_pick_up_the_reshape(bpy, keyed, blend, small_rig, transform,
                                                 addon, tmp_path):
    built, poses = keyed
    reshape = importlib.import_module(addon.__name__ + ".blend.reshape")
    body = built.body
    i = _pick_vertex(small_rig)
    first = blend.keys.bake_completed(bpy.context, built, [2], 1)[0]
    old = np.array(first.data.vertices[i].co)
    body.shape_key_add(name="Basis")
    key = body.shape_key_add(name="Sculpt")
    delta = np.array([0.02, 0.0, 0.0])
    key.data[i].co = np.array(key.data[i].co) + delta
    key.value = 1.0
    again = blend.keys.bake_completed(bpy.context, built, [2], 1)[0]
    new = np.array(again.data.vertices[i].co)
    expect = _expected_shift(small_rig, transform, poses[1], i, delta)
    np.testing.assert_allclose(new - old, expect, atol=SAME_M)
    # the sequence: one file per fitted frame, the reshaped posed body in each
    assert bpy.ops.depth_pose.export_body_sequence(directory=str(tmp_path),
                                                   file_format='OBJ') == {'FINISHED'}
    paths = reshape.export_body_sequence(bpy.context, built, range(N_FRAMES), 1, tmp_path, "PLY")
    assert [p.name for p in paths] == [f"body_{k:04d}.ply" for k in range(N_FRAMES)]
    for k in range(N_FRAMES):
        evaluated = _evaluated(bpy, body, 1 + k)
        v_ply, f_ply = read_mesh_ply(paths[k])
        v_obj, f_obj = bodyseq.read_mesh_obj(tmp_path / f"body_{k:04d}.obj")
        np.testing.assert_allclose(v_ply, evaluated, atol=1e-6)
        np.testing.assert_allclose(v_obj, evaluated, atol=2e-6)
        assert len(f_ply) == len(small_rig.faces) and (f_obj == f_ply).all()
