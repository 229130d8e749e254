"""Results folder writer: round trip, atomic writes, never overwriting by accident."""
import json

import numpy as np
import pytest

from depth_pose.core import results as res
from depth_pose.core import skeleton as sk
from depth_pose.core.errors import DepthPoseError


def _mesh(seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(50, 3)), rng.integers(0, 50, size=(80, 3))


def _frame(i, error=None):
    rng = np.random.default_rng(i)
    if error:
        return res.FrameResult(frame=i, depth=f"poses/depth_{i:04d}.png", error=error, seconds=0.01)
    return res.FrameResult(frame=i, depth=f"poses/depth_{i:04d}.png",
                           joints=rng.normal(size=(18, 3)), init_joints=rng.normal(size=(18, 3)),
                           rmse_init_m=0.031, rmse_m=0.012, iterations=6, converged=True,
                           seconds=0.21, notes=("kept",) if i == 2 else ())


def test_results_round_trip_in_the_contracts_layout(tmp_path):
    out = res.ResultsFolder(tmp_path / "out")
    v, f = _mesh()
    rest = np.random.default_rng(9).normal(size=(18, 3))
    out.set_model(v, f, rest)
    for i in (1, 0, 2):
        out.add_frame(_frame(i))
    out.add_frame(_frame(3, error="poses/depth_0003.png: no person in view"))
    out.write_completed(0, v, f)
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert data["skeleton"] == "ShoulderCenter-18" and data["model"]["vertices"] == 50
    assert list(data["model"]["rest_joints"]) == list(sk.JOINT_NAMES)
    assert [fr["frame"] for fr in data["frames"]] == [0, 1, 2, 3]
    assert set(data["frames"][0]) == {"frame", "depth", "joints", "init_joints", "rmse_init_m",
                                      "rmse_m", "iterations", "converged", "seconds"}
    assert data["frames"][3]["error"].startswith("poses/depth_0003.png")
    back = res.read_results(tmp_path / "out")
    assert np.abs(back.rest_joints - rest).max() <= 5e-7   # micrometre rounding
    for i in range(3):
        assert np.abs(back.frames[i].joints - _frame(i).joints).max() <= 5e-7
        assert back.frames[i].rmse_m == 0.012 and back.frames[i].iterations == 6
    assert back.frames[2].notes == ("kept",) and back.frames[3].joints is None
    vb, fb = res.read_mesh_ply(tmp_path / "out" / "completed" / "frame_0000.ply")
    assert np.abs(vb - v).max() < 1e-6 and np.array_equal(fb, f)
    assert not list((tmp_path / "out").glob(".*tmp*")), "no temporary files left behind"


def test_an_existing_results_folder_is_not_overwritten(tmp_path):
    out = res.ResultsFolder(tmp_path / "out")
    out.add_frame(_frame(0))
    (tmp_path / "out" / "my_notes.txt").write_text("keep me")
    with pytest.raises(DepthPoseError, match="--overwrite"):
        res.ResultsFolder(tmp_path / "out")
    assert len(res.read_results(tmp_path / "out").frames) == 1, "refusing left it intact"
    again = res.ResultsFolder(tmp_path / "out", overwrite=True)
    # nothing is removed until the new run writes (a run failing early loses nothing)
    assert len(res.read_results(tmp_path / "out").frames) == 1
    again.add_frame(_frame(5))
    assert [f.frame for f in res.read_results(tmp_path / "out").frames] == [5]
    assert (tmp_path / "out" / "my_notes.txt").read_text() == "keep me"


def test_out_that_is_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(DepthPoseError, match="not a folder"):
        res.ResultsFolder(tmp_path / "f")


def test_bad_mesh_and_results_files(tmp_path):
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(DepthPoseError, match="bad.ply"):
        res.read_mesh_ply(tmp_path / "bad.ply")
    with pytest.raises(DepthPoseError, match="not found"):
        res.read_mesh_ply(tmp_path / "none.ply")
    (tmp_path / "results.json").write_text('{"frames": [{"depth": 1}]}')
    with pytest.raises(DepthPoseError, match="not a Depth Pose results file"):
        res.read_results(tmp_path)


def test_entries_are_written_not_held(tmp_path):
    """results.json and fit_state.json rewritten per frame keep no entry in memory (each
    entry's place in the file only): appended, replaced out of order and dropped entries
    read back exactly, and a reopened folder continues the file."""
    out = res.ResultsFolder(tmp_path / "out")
    v, f = _mesh()
    out.set_model(v, f, np.zeros((18, 3)))
    state = res.FitState(tmp_path / "out", {"solver": "articulated"})
    state.write()
    rng = np.random.default_rng(3)
    poses = {}
    for i in range(12):
        out.add_frame(_frame(i))
        poses[i] = sk.Pose(np.tile(np.eye(3), (18, 1, 1)), rng.normal(size=3))
        state.add(i, poses[i])
        assert not out._entries.pending and not state._entries.pending
    assert out.results.frames == () and state.poses == {}
    out.add_frame(_frame(4, error="poses/depth_0004.png: replaced"))
    state.add(4, None)                                  # a frame that failed has no pose
    back = res.read_results(tmp_path / "out")
    assert [fr.frame for fr in back.frames] == list(range(12))
    assert back.frames[4].error.endswith("replaced") and back.frames[4].joints is None
    for i in (0, 5, 11):
        assert np.abs(back.frames[i].joints - _frame(i).joints).max() <= 5e-7
    read = res.FitState.read(tmp_path / "out")
    assert sorted(read.poses) == [i for i in range(12) if i != 4]
    assert np.allclose(read.poses[7].root_translation, poses[7].root_translation, atol=1e-12)
    again = res.ResultsFolder.reopen(tmp_path / "out")
    again.add_frame(_frame(12))
    assert [fr.frame for fr in again.frames()] == list(range(13))
    assert json.loads((tmp_path / "out" / "results.json").read_text())["model"]["vertices"] == 50
    assert not list((tmp_path / "out").glob(".*tmp*"))


def test_fit_track_is_compact():
    from depth_pose.core.fit import FrameFit

    track = res.FitTrack(2)
    pose = sk.Pose(np.tile(np.eye(3), (18, 1, 1)), np.array([0.1, 0.2, 2.0]))
    fit = FrameFit(pose=pose, joints=np.ones((18, 3)), init_pose=pose, init_joints=np.ones((18, 3)),
                   energies=(4e-4, 1e-4), iterations=3, converged=True, seconds=0.1)
    for k in range(900):
        track.append(None if k % 7 == 3 else fit)
    assert len(track) == 900 and track[3] is None and track[-1] is None and track[-2].rmse == pytest.approx(0.01)
    assert np.array_equal(track[5].pose.root_translation, pose.root_translation)
    assert track.nbytes() / 900 < 1800                 # bytes a frame
    assert len(track.fitted_rmse()) == sum(1 for f in track if f is not None)


def test_mesh_ply_fast_read_matches_plyfile_and_other_layouts_still_read(tmp_path):
    """Our own layout is read with numpy; the same numbers as plyfile's reading; a
    layout we do not write (ASCII, quads, truncated) goes through plyfile as before."""
    from plyfile import PlyData, PlyElement

    v, f = _mesh(3)
    res.write_mesh_ply(tmp_path / "m.ply", v, f)
    vr, fr = res.read_mesh_ply(tmp_path / "m.ply")
    ply = PlyData.read(str(tmp_path / "m.ply"))
    assert np.array_equal(vr, np.column_stack([ply["vertex"][c] for c in "xyz"]).astype(np.float64))
    assert np.array_equal(fr, np.stack(ply["face"]["vertex_indices"])) and fr.dtype == np.int64
    vert = np.array([tuple(p) for p in v.astype(np.float32)], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    face = np.array([(list(t),) for t in f], dtype=[("vertex_indices", "i4", (3,))])
    PlyData([PlyElement.describe(vert, "vertex"), PlyElement.describe(face, "face")],
            text=True).write(str(tmp_path / "a.ply"))
    va, fa = res.read_mesh_ply(tmp_path / "a.ply")
    assert np.allclose(va, vr, atol=1e-6) and np.array_equal(fa, fr)
    quads = np.array([([0, 1, 2, 3],)], dtype=[("vertex_indices", "i4", (4,))])
    PlyData([PlyElement.describe(vert, "vertex"), PlyElement.describe(quads, "face")]).write(
        str(tmp_path / "q.ply"))
    with pytest.raises(DepthPoseError, match="triangulate"):
        res.read_mesh_ply(tmp_path / "q.ply")
    (tmp_path / "t.ply").write_bytes((tmp_path / "m.ply").read_bytes()[:-5])
    with pytest.raises(DepthPoseError, match="t.ply"):
        res.read_mesh_ply(tmp_path / "t.ply")
