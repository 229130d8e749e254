"""Turntable reconstruction on a synthetic capture with Kinect v2-like noise and sway.

One 30-frame synthetic turn (core/synth.py) is written once per session; the bad-input
cases are cut from it (fewer frames, wrong intrinsics, frames of the empty room, the
head out of view), so no case renders twice.
"""
from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from depth_pose.cli import main
from depth_pose.core import geometry as G
from depth_pose.core import reconstruct as R
from depth_pose.core import synth
from depth_pose.core.capture import open_capture, write_depth_png, write_intrinsics
from depth_pose.core.errors import Cancelled, DepthPoseError
from depth_pose.core.results import read_mesh_ply

FRAMES = 30


@pytest.fixture(scope="session")
def turn(tmp_path_factory):
    root = tmp_path_factory.mktemp("recon")
    cap, truth = synth.write_synthetic_capture(root / "cap", seed=3, turntable_frames=FRAMES,
                                               pose_frames=0, clean_depth=False)
    return open_capture(cap, require_poses=False), synth.read_truth(truth)


@pytest.fixture(scope="session")
def body(turn):
    capture, _ = turn
    calls = []
    result = R.reconstruct_body(capture, progress=lambda f, m: calls.append((f, m)) and False)
    return result, calls


def derived(capture, out: Path, frames=None, intrinsics=None, edit=None) -> Path:
    """A copy of ``capture`` with some of its frames (renumbered), other intrinsics,
    or frames changed by ``edit(k, depth) -> depth``."""
    if out.exists():
        shutil.rmtree(out)
    intr = intrinsics or capture.intrinsics
    chosen = capture.turntable if frames is None else [capture.turntable[i] for i in frames]
    for k, f in enumerate(chosen):
        depth = capture.depth(f)
        if edit is not None:
            depth = edit(k, depth)
        write_depth_png(out / "turntable" / f"depth_{k:04d}.png", depth, intr)
    write_intrinsics(out / "intrinsics.json", intr)
    return out


def test_body_is_close_closed_and_reported(turn, body):
    capture, truth = turn
    result, _ = body
    rep = result.report
    d = G.chamfer_distance(result.vertices, result.faces, truth.rest_vertices, truth.faces,
                           n=40000)
    assert d["chamfer"] < 0.005, d                     # issue 4: at most 5 mm
    assert rep.watertight and rep.edge_manifold and rep.vertex_manifold
    assert rep.components == 1
    assert len(rep.frames_used) == FRAMES and not rep.frames_rejected
    assert rep.loop_closed and abs(rep.turn_deg - 360) < 10
    assert 9000 <= rep.vertices <= 10500 and rep.faces == len(result.faces)
    assert result.poses.shape == (FRAMES, 4, 4)
    v, f = result.vertices, result.faces                # outward: positive signed volume
    volume = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    true_v = truth.rest_vertices[truth.faces]
    true_volume = np.einsum("ij,ij->i", true_v[:, 0], np.cross(true_v[:, 1], true_v[:, 2])).sum() / 6
    assert abs(volume / true_volume - 1) < 0.08, (volume, true_volume)   # measured +5%
    # soles flat on the floor: the lowest vertices lie on it, none below
    h = result.vertices @ truth.floor_plane[:3] + truth.floor_plane[3]
    assert h.min() > -0.005 and np.percentile(h, 0.5) < 0.01
    # open3d's own test (with self-intersections): slow, so only here
    import open3d as o3d
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(result.vertices),
                                     o3d.utility.Vector3iVector(result.faces))
    assert mesh.is_watertight()
    js = rep.to_json()
    json.dumps(js, allow_nan=False)
    assert js["frames_registered"] == FRAMES and js["watertight"] is True


def test_drift_is_measured_and_reported(turn, body):
    """Issue 15: the drift over the turn is measured and reported; this turn's mild
    1-degree sway moves a wrist over the 12 mm a rigid fusion assumes, so the model
    is fused in the rest pose (and still passes the test above)."""
    from depth_pose.core.canonical import limb_drift
    _, truth = turn
    result, _ = body
    rp, rep = result.rest_pose, result.report
    assert rp is not None and rp.applied and rep.rest_pose_fusion
    assert set(rep.drift_mm) == {"head", "torso", "left arm", "right arm", "left leg", "right leg"}
    back = np.array([(j - T[:3, 3]) @ T[:3, :3]
                     for T, j in zip(truth.turntable_transforms, truth.turntable_joints)])
    true = limb_drift(back)
    # the fits follow most of the drift (measured: right arm 20 of a true 29 mm, left
    # 8 of 15, head and torso 2 of 2): within half the truth plus the still subject's 4 mm
    for limb in ("head", "torso", "left arm", "right arm"):
        assert abs(rep.drift_mm[limb] - true[limb]) < 0.5 * true[limb] + 4.0, (rep.drift_mm, true)
    assert not any("moved while turning" in w for w in rep.warnings)   # under 50 mm


def test_progress_and_cancel(turn, body):
    capture, _ = turn
    _, calls = body
    fractions = [f for f, _ in calls]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(b >= a for a, b in zip(fractions, fractions[1:]))
    assert all(isinstance(m, str) and m for _, m in calls)
    with pytest.raises(Cancelled):
        R.reconstruct_body(capture, progress=lambda f, m: f > 0.1)


def test_frames_without_person_or_out_of_turn_are_left_out(turn, tmp_path):
    capture, truth = turn
    room = _empty_room(truth, capture.intrinsics)

    def edit(k, depth):
        if k in (0, 4, 11, 19):
            return room                                       # the subject is not there
        if k == 15:                                           # a frame 96 degrees on
            return capture.depth(capture.turntable[k + 8])
        return depth
    cap = derived(capture, tmp_path / "empty", edit=edit)
    result = R.reconstruct_body(open_capture(cap, require_poses=False))
    rep = result.report
    why = dict(rep.frames_rejected)
    assert sorted(why) == [0, 4, 11, 15, 19]
    assert all("no person" in why[k] for k in (0, 4, 11, 19)), why
    assert "did not register" in why[15]
    assert len(rep.frames_used) == FRAMES - 5 and rep.watertight
    # still in the camera space of frame 0, found by running the turn back one step
    assert any("frame 0 is not usable" in w for w in rep.warnings)
    d = G.chamfer_distance(result.vertices, result.faces, truth.rest_vertices, truth.faces,
                           n=20000)
    assert d["chamfer"] < 0.005


def test_part_of_a_turn(turn, tmp_path):
    capture, _ = turn
    short = derived(capture, tmp_path / "short", frames=range(12))           # 144 degrees
    with pytest.raises(DepthPoseError, match="cover only"):
        R.reconstruct_body(open_capture(short, require_poses=False))
    most = derived(capture, tmp_path / "most", frames=range(22))             # 264 degrees
    result = R.reconstruct_body(open_capture(most, require_poses=False))
    assert result.report.watertight
    assert any("covers only" in w for w in result.report.warnings)
    assert not result.report.loop_closed


def test_too_few_frames(turn, tmp_path):
    capture, _ = turn
    few = derived(capture, tmp_path / "few", frames=range(0, FRAMES, 8))
    with pytest.raises(DepthPoseError, match="need at least"):
        R.reconstruct_body(open_capture(few, require_poses=False))


def test_wrong_intrinsics(turn, tmp_path):
    capture, _ = turn
    intr = capture.intrinsics
    # focal length 15% short: every step looks smaller, the turn adds up to ~342 degrees
    # and only a loop closure with a large correction finds the frames one turn apart
    wrong = derived(capture, tmp_path / "wrong", intrinsics=replace(intr, fx=intr.fx * 0.85,
                                                                    fy=intr.fy * 0.85))
    with pytest.raises(DepthPoseError, match="intrinsics.json") as err:
        R.reconstruct_body(open_capture(wrong, require_poses=False))
    assert "does not close" in str(err.value) and "fx" in str(err.value)
    # depth in the wrong unit: nothing within the depth range
    scaled = derived(capture, tmp_path / "scaled", frames=range(8))
    write_intrinsics(scaled / "intrinsics.json", replace(intr, depth_scale=intr.depth_scale / 10))
    with pytest.raises(DepthPoseError, match="depth_scale"):
        R.reconstruct_body(open_capture(scaled, require_poses=False))


def test_head_out_of_view(turn, tmp_path):
    capture, _ = turn
    intr = capture.intrinsics
    top = int(np.ceil(intr.cy - 0.36 * intr.fy))     # cuts the head at the top edge
    cropped = derived(capture, tmp_path / "crop", intrinsics=replace(
        intr, height=intr.height - top, cy=intr.cy - top), edit=lambda k, d: d[top:])
    result = R.reconstruct_body(open_capture(cropped, require_poses=False))
    assert any("image border" in w for w in result.report.warnings)
    assert result.report.watertight and result.report.components == 1


def test_command_line(turn, tmp_path, capsys):
    capture, _ = turn
    out = tmp_path / "out"
    args = ["reconstruct", str(capture.root), "--out", str(out), "--quiet",
            "--max-frames", "20", "--vertices", "4000"]
    assert main(args) == 0
    v, f = read_mesh_ply(out / "model.ply")
    info = json.loads((out / "reconstruction.json").read_text())
    assert info["watertight"] and info["frames_registered"] == 20
    assert len(v) == info["vertices"] and 3600 <= len(v) <= 4200
    assert "watertight" in capsys.readouterr().out
    assert main(args) == 1                              # no silent overwrite
    assert "--overwrite" in capsys.readouterr().err


def test_select_frames():
    assert R.select_frames(10, None) == list(range(10))
    assert R.select_frames(10, 20) == list(range(10))
    picked = R.select_frames(900, 90)
    assert len(picked) == 90 and picked[0] == 0 and set(np.diff(picked)) == {10}


def test_mesh_checks_and_chamfer():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    ok = G.mesh_checks(v, f)
    assert ok == dict(watertight=True, edge_manifold=True, vertex_manifold=True, components=1)
    assert not G.mesh_checks(v, f[:3])["watertight"]
    two = G.mesh_checks(np.concatenate([v, v + 3]), np.concatenate([f, f + 4]))
    assert two["components"] == 2
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    assert not G.mesh_checks(v, flipped)["watertight"]          # not consistently oriented
    assert G.chamfer_distance(v, f, v, f, n=5000)["chamfer"] < 1e-6
    # a unit cube moved 2 mm along x: its two faces across the move lie 2 mm from the
    # other cube's, the four along it on the other's planes (0, but for a 2 mm strip),
    # so each one-way mean is 2/6 mm = 0.333 mm
    cv = np.array([[x, y, z] for x in (0, 1.0) for y in (0, 1.0) for z in (0, 1.0)])
    cf = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                   [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    assert G.mesh_checks(cv, cf)["watertight"]
    moved = G.chamfer_distance(cv, cf, cv + [0.002, 0, 0], cf, n=20000)
    assert moved["chamfer"] == pytest.approx(0.002 / 3, rel=0.05), moved
    assert moved["a_to_b_p95"] == pytest.approx(0.002, rel=0.01)      # the two faces across
    # moved and moved back (a quarter turn about the cube's vertical axis maps it onto
    # itself): no distance left
    turn = np.array([[0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]])
    back = ((cv + [0.002, 0, 0]) - [0.502, 0.5, 0.5]) @ turn.T + [0.5, 0.5, 0.5]
    assert G.chamfer_distance(cv, cf, back, cf, n=5000)["chamfer"] < 1e-6


def _empty_room(truth, intrinsics) -> np.ndarray:
    """Depth (H, W) m of the synthetic room without the subject, with sensor-like noise."""
    import open3d as o3d
    v, f = synth.read_ply_mesh(truth.root / "scene.ply")
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(v.astype(np.float32))
    mesh.triangle.indices = o3d.core.Tensor(f.astype(np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    r = intrinsics.pixel_rays()
    d = np.concatenate([r, np.ones(r.shape[:2] + (1,))], axis=2).reshape(-1, 3)
    rays = np.concatenate([np.zeros_like(d), d], axis=1).astype(np.float32)
    z = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(r.shape[:2])
    z = np.where(np.isfinite(z) & (z < intrinsics.depth_max), z, 0)
    rng = np.random.default_rng(0)
    return np.where(z > 0, z + rng.normal(size=z.shape) * (0.0006 + 0.00025 * z * z), 0)


def test_repair_closes_a_pinched_surface():
    """Two closed spheres welded at one vertex (a pinch, as decimation can leave) come out
    as one closed, manifold surface. (The case that made the widening rounds necessary,
    a 4-edge hole whose only fill reused an existing edge, came from a reconstruction of
    a library body in the living room: bench/bench_library.py reports watertightness.)"""
    import open3d as o3d

    from depth_pose.core.geometry import mesh_checks, repair_closed

    s = o3d.geometry.TriangleMesh.create_sphere(radius=0.1, resolution=12)
    v1, f1 = np.asarray(s.vertices), np.asarray(s.triangles)
    top = int(np.argmax(v1[:, 2]))
    v2 = v1.copy()
    v2[:, 2] *= -1                                     # mirrored: its bottom is the pole
    v2 += v1[top] - v2[top]                            # the two poles coincide
    f2 = f1[:, ::-1] + len(v1)                         # mirroring flips the winding
    f2 = np.where(f2 == top + len(v1), top, f2)        # weld the poles: a pinch
    v = np.vstack([v1, v2])
    f = np.vstack([f1, f2])
    assert not mesh_checks(v, f)["watertight"]
    rv, rf = repair_closed(v, f)
    checks = mesh_checks(rv, rf)
    assert checks["watertight"] and checks["components"] == 1, checks
    # a large part of one sphere survives (the largest component is kept)
    assert len(rf) > 0.8 * len(f1)
