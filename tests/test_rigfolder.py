"""The rig folder (CAPTURE_FORMAT.md): ``rig MESH --out OUT`` from a body mesh in any
frame and units, read back exactly, and its bad inputs (core/rigfolder.py, cli.py).

The body is the synthetic generator's, coarse (conftest ``small_rig``): these tests
check the rig folder's plumbing (frames, units, weights round trip), not where the
joints go (tests/test_embed.py measures that on the library bodies).
"""
import json

import numpy as np
import pytest

from depth_pose import cli
from depth_pose.core import rigfolder
from depth_pose.core import skeleton as sk
from depth_pose.core.errors import DepthPoseError
from depth_pose.core.results import joints_from_json, write_mesh_ply

#: The body in a z-up frame facing -y (as the body library and Blender), in millimetres.
Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])    # camera -> z-up


@pytest.fixture(scope="session")
def body_files(small_rig, tmp_path_factory):
    """The same body written twice: camera space in metres, and z-up in millimetres."""
    root = tmp_path_factory.mktemp("meshes")
    cam = root / "body_cam.ply"
    zup = root / "body_zup_mm.ply"
    write_mesh_ply(cam, small_rig.rest_vertices, small_rig.faces)
    write_mesh_ply(zup, 1000.0 * small_rig.rest_vertices @ Z_UP.T, small_rig.faces)
    return cam, zup


@pytest.fixture(scope="session")
def rigs(body_files, tmp_path_factory):
    """rig folders made by the command line from both files."""
    root = tmp_path_factory.mktemp("rigs")
    cam, zup = body_files
    assert cli.main(["rig", str(cam), "--out", str(root / "cam"), "--no-scene"]) == 0
    # '--front -y' as two words: the hook and users write it so
    assert cli.main(["rig", str(zup), "--out", str(root / "zup"), "--up", "+z", "--front", "-y",
                     "--no-scene"]) == 0
    return root / "cam", root / "zup"


def _rest_joints(folder):
    return joints_from_json(json.loads((folder / "rig.json").read_text())["rest_joints"])


def test_rig_joints_do_not_depend_on_the_meshs_frame_or_units(rigs):
    cam_joints = _rest_joints(rigs[0])
    zup_joints = _rest_joints(rigs[1])
    assert np.isfinite(cam_joints).all()
    # z-up millimetres, read as metres and turned back to camera space: the same joints
    back = zup_joints @ Z_UP
    err_mm = 1000 * np.linalg.norm(back - cam_joints, axis=1)
    assert err_mm.max() < 1.0, err_mm.round(2)
    info = json.loads((rigs[1] / "rig.json").read_text())
    np.testing.assert_allclose(info["up"], [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(info["front"], [0, -1, 0], atol=1e-6)
    assert info["scale_to_m"] == pytest.approx(0.001)
    assert any("mm" in n for n in info["notes"])


def test_rig_folder_reads_back_exactly(rigs):
    folder = rigfolder.read_rig_folder(rigs[1])
    np.testing.assert_allclose(folder.rig.rest_joints, _rest_joints(rigs[1]), atol=1e-6)
    rows = np.asarray(folder.rig.weights.sum(axis=1)).ravel()
    np.testing.assert_allclose(rows, 1.0, atol=1e-6)
    assert folder.rig.weights.shape == (len(folder.rig.rest_vertices), sk.NUM_JOINTS)
    assert np.diff(folder.rig.weights.indptr).max() <= 4
    with np.load(rigs[1] / "weights.npz") as data:
        assert list(data["joint_names"]) == list(sk.JOINT_NAMES)


def test_canonical_rig_faces_the_camera(rigs):
    folder = rigfolder.read_rig_folder(rigs[1])
    turned, transform = rigfolder.canonical_rig(folder.rig, folder.up, folder.front)
    j = turned.rest_joints
    head_up = j[sk.JOINT_INDEX["Head"]] - j[sk.JOINT_INDEX["HipCenter"]]
    assert head_up[1] < -0.4                                    # head above the hips (-y)
    left = j[sk.JOINT_INDEX["ShoulderLeft"]] - j[sk.JOINT_INDEX["ShoulderRight"]]
    assert left[0] > 0.2                                        # subject's left on image right
    # rigid: bone lengths kept to the micrometre
    np.testing.assert_allclose(sk.bone_lengths(j), sk.bone_lengths(folder.rig.rest_joints),
                               atol=1e-6)
    assert np.allclose(transform[:3, :3] @ transform[:3, :3].T, np.eye(3))


def test_rig_bad_inputs_give_one_line(tmp_path, body_files, rigs, capsys):
    cases = [
        (["rig", str(tmp_path / "none.ply"), "--out", str(tmp_path / "a")], "not found"),
        (["rig", str(body_files[0]), "--out", str(tmp_path / "b"), "--up", "up"], "axis"),
        (["rig", str(body_files[0]), "--out", str(tmp_path / "c"), "--up", "-y", "--front", "+y"],
         "parallel"),
        (["rig", str(body_files[0]), "--out", str(rigs[0]), "--no-scene"], "--overwrite"),
    ]
    tiny = tmp_path / "tiny.ply"                                # 4 cm tall "body"
    v = np.random.default_rng(0).normal(size=(300, 3)) * 0.01
    write_mesh_ply(tiny, v, np.arange(900).reshape(300, 3) % 300)
    cases.append((["rig", str(tiny), "--out", str(tmp_path / "d")], "height"))
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"ply\nformat nonsense\n")
    cases.append((["rig", str(garbage), "--out", str(tmp_path / "e")], "garbage.ply"))
    for argv, words in cases:
        capsys.readouterr()
        assert cli.main(argv) == 1, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("depth_pose: error:") and words in err, (argv, err)
        assert "Traceback" not in err and len(err.splitlines()) == 1


def test_broken_rig_folders_are_named(tmp_path, rigs):
    import shutil

    with pytest.raises(DepthPoseError, match="rig folder not found"):
        rigfolder.read_rig_folder(tmp_path / "missing")
    no_model = tmp_path / "no_model"
    shutil.copytree(rigs[0], no_model)
    (no_model / "model.ply").unlink()
    with pytest.raises(DepthPoseError, match="model.ply"):
        rigfolder.read_rig_folder(no_model)
    bad_weights = tmp_path / "bad_weights"
    shutil.copytree(rigs[0], bad_weights)
    (bad_weights / "weights.npz").write_bytes(b"not a zip")
    with pytest.raises(DepthPoseError, match="weights.npz"):
        rigfolder.read_rig_folder(bad_weights)
    no_weights = tmp_path / "no_weights"                        # recomputed, with a note
    shutil.copytree(rigs[0], no_weights)
    (no_weights / "weights.npz").unlink()
    folder = rigfolder.read_rig_folder(no_weights)
    assert any("recomputed" in n for n in folder.notes)
    assert folder.rig.weights.shape[1] == sk.NUM_JOINTS
    nan_joint = tmp_path / "nan_joint"
    shutil.copytree(rigs[0], nan_joint)
    info = json.loads((nan_joint / "rig.json").read_text())
    info["rest_joints"]["KneeLeft"] = None
    (nan_joint / "rig.json").write_text(json.dumps(info))
    with pytest.raises(DepthPoseError, match="KneeLeft"):
        rigfolder.read_rig_folder(nan_joint)


def test_rig_scene_blend_has_the_armature_standing_on_the_floor(bpy, addon, rigs, body_files,
                                                                tmp_path):
    out = tmp_path / "with_scene"
    assert cli.main(["rig", str(body_files[1]), "--out", str(out), "--up", "+z",
                     "--front=-y"]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out / "scene.blend"))
    arms = [o for o in bpy.data.objects if o.type == 'ARMATURE']
    bodies = [o for o in bpy.data.objects if o.type == 'MESH']
    assert len(arms) == 1 and len(bodies) == 1
    assert len(arms[0].data.bones) == sk.NUM_JOINTS
    z = np.array([v.co.z for v in bodies[0].data.vertices])
    assert abs(z.min()) < 1e-4 and 1.4 < z.max() < 2.1           # feet on z = 0, head up
    head = arms[0].data.bones["Head"].head_local
    hip = arms[0].data.bones["HipCenter"].head_local
    assert head.z > hip.z + 0.4
    left = arms[0].data.bones["ShoulderLeft"].head_local.x
    right = arms[0].data.bones["ShoulderRight"].head_local.x
    assert left > right                          # facing -Y: the subject's left is +X
    assert len(bodies[0].vertex_groups) == sk.NUM_JOINTS
