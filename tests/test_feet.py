"""Feet on the floor (core.feet, ``fit --feet``) and lost frames (core.sequence) on a
synthetic march with known truth: contact found, planted feet still, bone lengths
kept, no floor penetration; ``--feet`` through fit_sequence into results.json; a frame
whose start is corrupted recovers from the tracker instead of drifting."""
import dataclasses
import json

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from depth_pose.core import feet, temporal
from depth_pose.core import skeleton as sk

FRAMES = 36


@pytest.fixture(scope="session")
def march(tmp_path_factory):
    """(capture dir, truth, true rig) of a 36-frame march in place (seed 11: not a
    calibration or bench seed), 2 turntable frames."""
    from depth_pose.core import synth
    from depth_pose.core.rig import Rig

    out = tmp_path_factory.mktemp("feet") / "march"
    capture_dir, truth_dir = synth.write_synthetic_capture(
        out, seed=11, turntable_frames=2, pose_frames=FRAMES, motion="march")
    truth = synth.read_truth(truth_dir)
    w = np.load(truth_dir / "weights.npz")
    rig = Rig(w["rest_vertices"], w["faces"], w["rest_joints"], sp.csr_matrix(w["weights"]))
    return capture_dir, truth, rig


def _noisy(poses, seed=0, deg=0.1, mm=1.0):
    """The true poses with a cleaned fit's noise: the legs' rotations jittered (deg s.d.
    per axis at hips, knees, ankles), the root moved (mm s.d. per axis): the feet move
    2-3 mm/frame, as the --smooth 5 fits' do on the calibration videos."""
    rng = np.random.default_rng(seed)
    legs = [j for leg in feet.LEGS for j in leg[:3]]
    out = []
    for p in poses:
        rv = np.zeros((18, 3))
        rv[legs] = np.radians(rng.normal(0, deg, (len(legs), 3)))
        jitter = Rotation.from_rotvec(rv).as_matrix()
        out.append(sk.Pose(p.rotations @ jitter, p.root_translation + rng.normal(0, mm / 1000, 3)))
    return out


def _lowest_soles(poses, rig, floor):
    rest = rig.rest_joints
    rot = np.stack([p.rotations for p in poses])
    trans = np.stack([p.root_translation for p in poses])
    joints, world = feet.batch_fk(rest, rot, trans)
    soles = feet.sole_points(rest, rig.rest_vertices, rig.weights)
    n, d = floor[:3], floor[3]
    return np.stack([feet._lowest(soles[i], world[:, leg[2]], joints[:, leg[2]], n, d)
                     for i, leg in enumerate(feet.LEGS)], axis=1), joints


def test_two_bone_ik_reaches_keeps_lengths_and_bend_plane():
    rng = np.random.default_rng(3)
    n = 200
    hip = rng.normal(0, 0.1, (n, 3))
    thigh, shin = rng.uniform(0.35, 0.5, n), rng.uniform(0.35, 0.5, n)
    d1 = rng.normal(size=(n, 3))
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 = rng.normal(size=(n, 3))
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    knee = hip + thigh[:, None] * d1
    ankle = knee + shin[:, None] * d2
    # reachable targets: a point at 40-95% of full reach
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lo = np.abs(thigh - shin) + 0.02
    reach = lo + rng.uniform(0.05, 0.95, n) * (thigh + shin - lo - 0.01)
    target = hip + reach[:, None] * dirs
    k2, got = feet.two_bone_ik(hip, knee, ankle, target)
    assert np.abs(got - target).max() < 1e-9
    assert np.abs(np.linalg.norm(k2 - hip, axis=1) - thigh).max() < 1e-9
    assert np.abs(np.linalg.norm(got - k2, axis=1) - shin).max() < 1e-9
    # the new knee lies in the plane of hip, target and the old knee, on the old knee's side
    axis = (target - hip) / reach[:, None]
    normal = np.cross(axis, knee - hip)
    assert np.abs(np.einsum("na,na->n", normal, k2 - hip)).max() < 1e-9
    side = lambda k: k - hip - np.einsum("na,na->n", k - hip, axis)[:, None] * axis  # noqa: E731
    assert (np.einsum("na,na->n", side(k2), side(knee)) > 0).all()
    # out of reach: straight toward the target, short of it
    k3, got3 = feet.two_bone_ik(hip, knee, ankle, hip + 2 * (thigh + shin)[:, None] * dirs)
    assert np.allclose(np.linalg.norm(got3 - hip, axis=1), thigh + shin - 1e-4, atol=1e-9)


def test_contact_found_and_planted_on_noisy_true_motion(march):
    _, truth, rig = march
    floor = np.asarray(truth.info["floor_plane"], float)
    noisy = _noisy(truth.poses)
    res = feet.plant_feet(noisy, rig.rest_joints, rig.rest_vertices, rig.weights, floor, 30.0)
    t = truth.pose_joints
    noisy_j = np.stack([sk.forward_kinematics(rig.rest_joints, p)[0] for p in noisy])
    low, planted_j = _lowest_soles(res.poses, rig, floor)
    # contact against the truth's (feet within 2 cm of standing height, < 5 mm/frame):
    # measured precision 0.98, recall 1.00
    true_c = temporal.contact_frames(t, floor)
    det = res.contact[1:] & res.contact[:-1]
    assert (det & true_c).sum() >= 0.95 * det.sum()
    assert (det & true_c).sum() >= 0.6 * true_c.sum()
    assert len(res.spans) >= 2 and {s.foot for s in res.spans} == {"FootLeft", "FootRight"}
    # planted: measured sliding 3.5 (noisy) -> 0.03 mm/frame; a bar of 0.5 mm/frame
    slide_noisy = temporal.foot_sliding(noisy_j, t, floor)
    slide = temporal.foot_sliding(planted_j, t, floor)
    assert slide < 0.5 and slide < 0.2 * slide_noisy
    # bone lengths exactly kept; the root and the upper body untouched
    assert np.abs(sk.bone_lengths(planted_j) - sk.bone_lengths(noisy_j)).max() < 1e-6
    upper = [sk.JOINT_INDEX[n] for n in ("Head", "WristLeft", "WristRight", "ShoulderCenter")]
    assert np.abs(planted_j[:, upper] - noisy_j[:, upper]).max() < 0.003   # the lift: 1.0 mm
    # no floor penetration anywhere (the noisy input dipped 1.1 mm below the floor)
    assert low.min() > -1e-6
    # fully planted frames: the sole on the floor (no floating) to what the knee limit
    # leaves (feet.MAX_KNEE_CHANGE_DEG): measured 0.93 mm median, 6.7 mm at most (a
    # frame at a span's edge where the true foot is still landing)
    full = res.weight >= 1.0
    assert np.median(low[full]) < 1.5e-3
    assert np.max(low[full]) < 0.01


def test_no_floor_or_one_frame_changes_nothing(march):
    _, truth, rig = march
    res = feet.plant_feet(truth.poses[:5], rig.rest_joints, rig.rest_vertices, rig.weights,
                          None, 30.0)
    assert not res.contact.any() and res.spans == ()
    assert all(a is b for a, b in zip(res.poses, truth.poses[:5]))


@pytest.fixture(scope="session")
def fitted_feet(march, tmp_path_factory):
    """fit_sequence with ``smooth`` 5 Hz and ``feet`` on the march, the true rig, into
    a results folder; returns (results.json, fits, truth)."""
    from depth_pose.core.capture import open_capture
    from depth_pose.core.pipeline import PipelineSettings, fit_sequence, pose_background
    from depth_pose.core.results import ResultsFolder

    capture_dir, truth, rig = march
    capture = open_capture(capture_dir)
    out = ResultsFolder(tmp_path_factory.mktemp("feet_out") / "out")
    out.set_model(rig.rest_vertices, rig.faces, rig.rest_joints)
    fits = fit_sequence(capture, rig, pose_background(capture),
                        PipelineSettings(smooth=5.0, feet=True, write_completed=False), out)
    return json.loads((out.root / "results.json").read_text()), fits, truth


def test_feet_through_the_pipeline(fitted_feet):
    data, fits, truth = fitted_feet
    spans = data["contact_spans"]
    assert spans and all(s["foot"] in ("FootLeft", "FootRight") for s in spans)
    assert all(0 <= s["first_frame"] <= s["last_frame"] < FRAMES for s in spans)
    frames = data["frames"]
    assert len(frames) == FRAMES
    planted = [f for f in frames if any(n.startswith("foot planted") for n in f.get("notes", []))]
    assert len(planted) >= FRAMES // 3
    j = np.stack([[f["joints"][n] for n in sk.JOINT_NAMES] for f in frames])
    t = truth.pose_joints
    floor = np.asarray(truth.info["floor_plane"], float)
    # measured with the true rig: MPJPE 4.87 mm (smooth only: 4.23), sliding 0.03
    # mm/frame (smooth only: 2.66), 3 spans, every frame with a foot planted or blending
    assert temporal.mpjpe(j, t) < 6.0
    assert temporal.foot_sliding(j, t, floor) < 0.6
    rest = np.asarray(truth.rest_joints)
    assert np.abs(sk.bone_lengths(j) - sk.bone_lengths(rest)[None]).max() < 1e-5   # 6-digit JSON


def test_fit_and_batch_take_feet():
    import argparse

    from depth_pose import cli

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    cli._add_fit_parser(sub)
    args = parser.parse_args(["fit", "CAP", "--out", "OUT", "--smooth", "5", "--feet"])
    settings = cli.pipeline_settings(args)
    assert settings.feet and settings.smooth == 5.0


def _corrupting_start(track, monkeypatch, frame, up):
    """Make track.choose_start hand fit_sequence a wrong 'previous frame' start on
    the ``frame``-th call with a previous pose: the body turned 180 deg about the
    vertical ``up`` (a start the fit cannot turn back from: it ends facing away)."""
    from depth_pose.core.initial import Start

    real = track.choose_start
    calls = {"n": 0}

    def choose(model, points, intrinsics, tracker, previous, settings, **kw):
        start = real(model, points, intrinsics, tracker, previous, settings, **kw)
        if previous is None:
            return start
        calls["n"] += 1
        if calls["n"] != frame:
            return start
        rot = previous.rotations.copy()
        rot[sk.ROOT] = Rotation.from_rotvec(np.pi * up).as_matrix() @ rot[sk.ROOT]
        return Start(sk.Pose(rot, previous.root_translation), "previous frame", start.energy)

    monkeypatch.setattr(track, "choose_start", choose)


@pytest.mark.parametrize("recover", [True, False])
def test_a_lost_frame_recovers_from_the_tracker(march, monkeypatch, recover):
    from depth_pose.core import pipeline, sequence, track
    from depth_pose.core.capture import open_capture
    from depth_pose.core.fit import FitSettings

    capture_dir, truth, rig = march
    capture = open_capture(capture_dir)
    capture = dataclasses.replace(capture, poses=capture.poses[:8])
    _corrupting_start(track, monkeypatch, 5, np.asarray(truth.info["up"], float))
    if not recover:
        monkeypatch.setattr(sequence, "LOST_RMSE_RATIO", np.inf)

    class Entries:
        def __init__(self):
            self.frames = {}

        def add_frame(self, entry):
            self.frames[entry.frame] = entry

    entries = Entries()
    pipeline.fit_sequence(capture, rig, pipeline.pose_background(capture),
                          pipeline.PipelineSettings(fit=FitSettings(), write_completed=False),
                          entries)
    err = {k: 1000 * np.linalg.norm(e.joints - truth.pose_joints[k], axis=1).mean()
           for k, e in entries.frames.items()}
    notes = " ".join(entries.frames[5].notes)
    if recover:
        # measured: RMSE 42 mm against 7 mm before it; refitted: frame 5 at 8.6 mm
        # (neighbours 4-5 mm), the next frames as before
        assert "lost frame" in notes and "tracker" in notes
        assert err[5] < 15.0 and max(err[6], err[7]) < 10.0
    else:
        # the same start without the recovery: frame 5 ends facing away, 279 mm off
        assert "lost frame" not in notes
        assert err[5] > 100.0
