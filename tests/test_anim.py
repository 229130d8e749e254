"""Keyframes: one per pose frame on the rig, in bulk, read back equal; the scene
plays them back as the same poses; they survive save and reopen. And the headless
``blender -c depth_pose`` command registered by the add-on."""
from __future__ import annotations

import importlib

import numpy as np
import pytest

from depth_pose.core import skeleton as sk
from depth_pose.core import world

N_FRAMES = 7


@pytest.fixture(scope="module")
def poses(random_pose):
    rng = np.random.default_rng(5)
    return [random_pose(rng, 170.0) for _ in range(N_FRAMES)]  # large: sign flips happen


def _assert_poses_equal(got, expect, atol=1e-6):
    assert len(got) == len(expect)
    for g, e in zip(got, expect):
        np.testing.assert_allclose(g.rotations, e.rotations, atol=atol)
        np.testing.assert_allclose(g.root_translation, e.root_translation, atol=atol)


def test_write_pose_keys_reads_back_equal(bpy, built, blend, poses):
    scene = bpy.context.scene
    arm = built.armature
    action = blend.keys.write_pose_keys(arm, poses, first_frame=3, scene=scene)
    assert arm.animation_data.action == action and action.get("depth_pose_role") == "pose_keys"
    assert (scene.frame_start, scene.frame_end) == (3, 3 + N_FRAMES - 1)
    curves = list(blend.actions.action_fcurves(arm))
    assert len(curves) == 18 * 4 + 3
    for fc in curves:
        assert len(fc.keyframe_points) == N_FRAMES
        assert fc.keyframe_points[0].interpolation == 'LINEAR'
        assert fc.group is not None and fc.data_path.startswith(f'pose.bones["{fc.group.name}"]')
    root = sk.JOINT_NAMES[sk.ROOT]
    assert {fc.data_path for fc in curves if "location" in fc.data_path} == \
        {f'pose.bones["{root}"].location'}
    frames, back = blend.keys.read_pose_keys(arm)
    np.testing.assert_array_equal(frames, np.arange(3, 3 + N_FRAMES))
    _assert_poses_equal(back, poses)
    # consecutive quaternion keys never flip sign (in-betweens take the short way)
    q = np.stack([blend.actions.read_keys(fc)[1] for fc in curves if "rotation" in fc.data_path])
    q = q.reshape(18, 4, N_FRAMES)
    assert np.all(np.einsum("jif,jif->jf", q[..., 1:], q[..., :-1]) >= 0)


def test_playback_gives_the_poses_and_the_skinned_mesh(bpy, built, blend, poses,
                                                       small_rig, transform):
    scene = bpy.context.scene
    blend.keys.write_pose_keys(built.armature, poses, first_frame=1, scene=scene)
    for k in (0, 3, N_FRAMES - 1):
        scene.frame_set(1 + k)
        _assert_poses_equal([blend.rig.get_pose(built.armature)], [poses[k]], atol=2e-6)
        got = blend.mesh.evaluated_vertices(built.body, bpy.context.evaluated_depsgraph_get())
        expect = world.apply(transform, small_rig.posed_vertices(poses[k]))
        assert np.abs(got - expect).max() < 1e-4


def test_rewriting_replaces_our_action(bpy, built, blend, poses):
    arm = built.armature
    blend.keys.write_pose_keys(arm, poses)
    blend.keys.write_pose_keys(arm, poses[:2])
    assert len(bpy.data.actions) == 1
    frames, back = blend.keys.read_pose_keys(arm)
    assert len(frames) == 2
    _assert_poses_equal(back, poses[:2])
    with pytest.raises(ValueError):
        blend.keys.write_pose_keys(arm, [])


def test_rig_and_keys_survive_save_and_reopen(bpy, built, blend, poses, tmp_path):
    blend.keys.write_pose_keys(built.armature, poses, scene=bpy.context.scene)
    path = tmp_path / "rig.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    assert blend.rig.find_rig(bpy.context.scene) is None
    bpy.ops.wm.open_mainfile(filepath=str(path))
    rig = blend.rig.find_rig(bpy.context.scene)
    assert rig is not None
    _, back = blend.keys.read_pose_keys(rig.armature)
    _assert_poses_equal(back, poses)


def test_saved_file_says_which_blenders_open_it(bpy, built, tmp_path):
    """5.0 writes FileGlobal.minversion 4.5: Blender 4.2-4.4 refuse such files, with the
    5.0 header ("not a blend file") and with the legacy one the experimental preference
    writes ("saved by a newer version, open it with Blender 4.5 or later"), so that
    preference is no way to 4.2. 4.2 and 4.5 write files that 3.6+ opens."""
    from depth_pose.core import blendfile

    path = tmp_path / "v.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    versions = blendfile.read_versions(path)
    assert versions.written_by == tuple(bpy.app.version[:2])
    if bpy.app.version >= (5, 0, 0):
        assert versions.opens_from == (4, 5) and versions.large_header
        prefs = bpy.context.preferences
        if hasattr(prefs.experimental, "write_legacy_blend_file_format"):
            before = prefs.view.show_developer_ui, prefs.experimental.write_legacy_blend_file_format
            try:  # honoured only with developer extras on
                prefs.view.show_developer_ui = True
                prefs.experimental.write_legacy_blend_file_format = True
                bpy.ops.wm.save_as_mainfile(filepath=str(path))
            finally:
                prefs.view.show_developer_ui, prefs.experimental.write_legacy_blend_file_format = before
            legacy = blendfile.read_versions(path)
            assert not legacy.large_header and legacy.opens_from == (4, 5)
    else:
        assert versions.opens_from <= (4, 2) and not versions.large_header


def test_cli_command_registered_and_runs(bpy, addon, tmp_path, capsys):
    cli = importlib.import_module(addon.__name__ + ".cli")
    assert cli._handle is not None
    missing = tmp_path / "nothing_here"
    assert cli.execute(["check", str(missing)]) == 1          # one-line error, no traceback
    assert str(missing) in capsys.readouterr().err
    from depth_pose.core import capture as cap
    intr = cap.Intrinsics(width=16, height=12, fx=15.0, fy=15.0, cx=7.5, cy=5.5)
    cap.write_intrinsics(tmp_path / "c" / "intrinsics.json", intr)
    cap.write_depth_png(tmp_path / "c" / "poses" / "depth_0000.png",
                        np.full((12, 16), 2.0), intr)
    assert cli.execute(("check", str(tmp_path / "c"))) == 0
    assert "poses: 1 frames" in capsys.readouterr().out
    with pytest.raises(SystemExit) as info:                  # Blender makes this the exit code
        cli.execute(["--bogus"])
    assert info.value.code == cli.EXIT_STOPPED


def test_cli_command_unregisters_with_the_addon(bpy, addon):
    import addon_utils

    cli = importlib.import_module(addon.__name__ + ".cli")
    addon_utils.disable(addon.__name__, default_set=True)
    try:
        assert cli._handle is None
    finally:
        assert addon_utils.enable(addon.__name__, default_set=True)
    cli = importlib.import_module(addon.__name__ + ".cli")
    assert cli._handle is not None
