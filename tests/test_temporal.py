"""Temporal filters: the old Gaussian (smooth_poses, kept for comparison) and clean_motion
(``--smooth HZ``): jitter removed without lag, real motion below the cut-off kept, a lost
frame bridged; the motion metrics; a synthetic depth video fitted plain and cleaned."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from depth_pose.core import skeleton as sk
from depth_pose.core import temporal


def _sequence(n=40, noise=0.05, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    rv = np.zeros((n, 18, 3))
    rv[:, sk.JOINT_INDEX["ElbowLeft"], 2] = 0.8 * np.sin(t / 6)     # a waving forearm
    rv[:, sk.ROOT, 1] = 0.3 * t / n                                   # a slow turn
    truth = [sk.Pose(Rotation.from_rotvec(rv[k]).as_matrix(), np.array([0.01 * k, 0, 0])) for k in t]
    noisy = [sk.Pose(Rotation.from_rotvec(rv[k] + rng.normal(scale=noise, size=(18, 3))).as_matrix(),
                     truth[k].root_translation + rng.normal(scale=0.01, size=3)) for k in t]
    return truth, noisy, rv


def _angle_error(poses, truth):
    return np.mean([(Rotation.from_matrix(p.rotations).inv() * Rotation.from_matrix(q.rotations)).magnitude().mean()
                    for p, q in zip(poses, truth)])


def test_filter_halves_jitter_without_lag():
    truth, noisy, rv = _sequence()
    smoothed = temporal.smooth_poses(noisy, 1.5)
    # measured: 0.081 rad -> 0.036 rad mean joint-angle error
    assert _angle_error(smoothed, truth) < 0.6 * _angle_error(noisy, truth)
    elbow = [Rotation.from_matrix(p.rotations[sk.JOINT_INDEX["ElbowLeft"]]).as_rotvec()[2] for p in smoothed]
    lag = np.argmax(np.correlate(elbow, rv[:, sk.JOINT_INDEX["ElbowLeft"], 2], "full")) - (len(elbow) - 1)
    assert lag == 0
    trans_err = np.mean([np.linalg.norm(p.root_translation - q.root_translation) for p, q in zip(smoothed, truth)])
    assert trans_err < 0.008                      # 10 mm of noise per axis, filtered


def test_off_or_single_frame_changes_nothing():
    _, noisy, _ = _sequence(n=3)
    assert temporal.smooth_poses(noisy, 0) == noisy
    assert temporal.smooth_poses(noisy[:1], 2.0) == noisy[:1]


# ----------------------------------------------------------------------------------
# clean_motion: the smoothing spline that replaced the Gaussian (issue 16)

FPS = 30.0


def _wave_sequence(n=90, freq_hz=2.0, amp=0.6, noise=0.0, seed=0):
    """Poses of a forearm waving at freq_hz (rad amplitude amp) at 30 fps, a slow turn
    and a walk of the root, with per-frame noise (rad per axis, and 10 x noise in m)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    rv = np.zeros((n, 18, 3))
    rv[:, sk.JOINT_INDEX["ElbowLeft"], 2] = amp * np.sin(2 * np.pi * freq_hz * t)
    rv[:, sk.ROOT, 1] = 0.3 * t
    trans = np.stack([0.3 * t, 0 * t, 2 + 0 * t], 1)
    truth = [sk.Pose(Rotation.from_rotvec(rv[k]).as_matrix(), trans[k]) for k in range(n)]
    noisy = [sk.Pose(Rotation.from_rotvec(rv[k] + rng.normal(scale=noise, size=(18, 3))).as_matrix(),
                     trans[k] + rng.normal(scale=10 * noise * 0.01, size=3)) for k in range(n)]
    return truth, noisy


def test_spline_keeps_real_motion_below_its_cut_off():
    truth, _ = _wave_sequence(freq_hz=2.0, amp=0.6)
    out = temporal.clean_motion(truth, 5.0, FPS)
    # gain at 2 Hz with a 5 Hz cut-off: 1 / (1 + (sin(pi 2/30) / sin(pi 5/30))^4) = 0.971;
    # the Gaussian of the old --smooth 5 (sigma 5 frames) kept exp(-2 (pi 2 5/30)^2) = 0.11
    elbow = np.array([Rotation.from_matrix(p.rotations[sk.JOINT_INDEX["ElbowLeft"]]).as_rotvec()[2]
                      for p in out])
    assert 0.94 * 0.6 < np.abs(elbow[20:-20]).max() <= 0.6 + 1e-6      # measured 0.576
    old = temporal.smooth_poses(truth, 5.0)
    old_elbow = np.array([Rotation.from_matrix(p.rotations[sk.JOINT_INDEX["ElbowLeft"]]).as_rotvec()[2]
                          for p in old])
    assert np.abs(old_elbow[20:-20]).max() < 0.2 * 0.6                 # measured 0.067
    # a steady walk and turn (no acceleration) pass unchanged, ends included
    assert max(np.linalg.norm(p.root_translation - q.root_translation) for p, q in zip(out, truth)) < 1e-6


def test_spline_removes_jitter_without_lag():
    truth, noisy = _wave_sequence(freq_hz=1.0, noise=0.03, seed=1)
    out = temporal.clean_motion(noisy, 5.0, FPS)
    before, after = _angle_error(noisy, truth), _angle_error(out, truth)
    # measured: 0.048 -> 0.026 rad (the white noise above 5 Hz of the 15 Hz band removed)
    assert after < 0.6 * before
    elbow = [Rotation.from_matrix(p.rotations[sk.JOINT_INDEX["ElbowLeft"]]).as_rotvec()[2] for p in out]
    true_elbow = [Rotation.from_matrix(p.rotations[sk.JOINT_INDEX["ElbowLeft"]]).as_rotvec()[2] for p in truth]
    lag = np.argmax(np.correlate(elbow, true_elbow, "full")) - (len(elbow) - 1)
    assert lag == 0


def test_a_lost_frame_is_bridged_and_does_not_pull_its_neighbours():
    truth, noisy = _wave_sequence(freq_hz=1.0, noise=0.01, seed=2)
    k, j = 45, sk.JOINT_INDEX["KneeRight"]
    lost = list(noisy)
    rot = lost[k].rotations.copy()
    rot[j] = Rotation.from_rotvec([0.8, 0, 0]).as_matrix() @ rot[j]      # a limb 0.8 rad off
    lost[k] = sk.Pose(rot, lost[k].root_translation)
    out = temporal.clean_motion(lost, 5.0, FPS)

    def knee_err(seq, i):
        return (Rotation.from_matrix(seq[i].rotations[j]).inv()
                * Rotation.from_matrix(truth[i].rotations[j])).magnitude()

    # measured 0.009 rad at the lost frame, 0.005-0.013 around it (0.01 rad of noise)
    assert knee_err(out, k) < 0.03                      # bridged from its neighbours
    assert max(knee_err(out, i) for i in (k - 2, k - 1, k + 1, k + 2)) < 0.025


def test_motion_metrics_on_known_cases():
    n = 30
    t = np.arange(n)
    true = np.zeros((n, 18, 3))
    true[:, :, 0] = 0.002 * t[:, None]                         # the body drifts at 2 mm/frame
    true[:, list(temporal.FEET), 0] = 0.0                      # the feet planted
    floor = np.array([0.0, 1.0, 0.0, 0.0])                     # y up, feet at y = 0
    est = true + np.array([0.003, 0.0, 0.004])                 # 5 mm off everywhere
    assert temporal.mpjpe(est, true) == pytest.approx(5.0)
    assert temporal.acceleration_error(est, true) == pytest.approx(0.0, abs=1e-9)
    wobble = true.copy()
    wobble[1::2, :, 2] += 0.001                                # 1 mm every other frame
    assert temporal.acceleration_error(wobble, true) == pytest.approx(
        1000 * np.abs(np.diff(wobble[:, 0, 2], 2)).mean())
    slide = true.copy()
    slide[:, list(temporal.FEET), 0] = 0.003 * t[:, None]     # feet slide 3 mm/frame
    assert temporal.contact_frames(true, floor).all()
    assert temporal.foot_sliding(slide, true, floor) == pytest.approx(3.0)
    assert temporal.foot_sliding(true, true, floor) == pytest.approx(0.0)


# ----------------------------------------------------------------------------------
# A depth video (core.synth.motion) fitted with the true rig, plain and cleaned

VIDEO_FRAMES = 24


@pytest.fixture(scope="session")
def march_video(tmp_path_factory):
    """(truth, plain FrameResults, cleaned FrameResults, floor) of a 24-frame march in
    place (seed 7: neither a calibration nor a bench seed), fitted with the true rest
    mesh, joints and weights and ``smooth`` 5 Hz: fit_sequence writes each frame's
    entry as it is fitted, then again once the motion is cleaned."""
    import scipy.sparse as sp

    from depth_pose.core import synth
    from depth_pose.core.capture import open_capture
    from depth_pose.core.fit import FitSettings
    from depth_pose.core.pipeline import PipelineSettings, fit_sequence, pose_background
    from depth_pose.core.rig import Rig

    out = tmp_path_factory.mktemp("video") / "march"
    capture_dir, truth_dir = synth.write_synthetic_capture(
        out, seed=7, turntable_frames=2, pose_frames=VIDEO_FRAMES, motion="march")
    truth = synth.read_truth(truth_dir)
    w = np.load(truth_dir / "weights.npz")
    rig = Rig(w["rest_vertices"], w["faces"], w["rest_joints"], sp.csr_matrix(w["weights"]))
    capture = open_capture(capture_dir)

    class Entries:
        frames = []

        def add_frame(self, entry):
            self.frames.append(entry)

    entries = Entries()
    fit_sequence(capture, rig, pose_background(capture),
                 PipelineSettings(fit=FitSettings(), smooth=5.0, write_completed=False), entries)
    n = len(capture.poses)
    return truth, entries.frames[:n], entries.frames[n:], np.asarray(truth.info["floor_plane"])


def test_the_video_truth_is_smooth_with_planted_feet(march_video):
    truth, _, _, floor = march_video
    j = truth.pose_joints
    assert j.shape == (VIDEO_FRAMES, 18, 3)
    a = 1000 * np.linalg.norm(temporal.acceleration(j), axis=-1)
    # a march at 0.8-1.1 strides/s: mean true acceleration a few mm/frame^2, no jumps
    assert 0.5 < a.mean() < 8 and a.max() < 40        # measured 2.86, 22.2
    # measured: feet planted in 39% / 78% of the frames, the truth slides 0.51 mm/frame
    contact = temporal.contact_frames(j, floor)
    assert contact.any(axis=0).all()                   # each foot planted in some frames
    assert temporal.foot_sliding(j, j, floor) < 1.0    # the truth's feet hardly slide


def test_cleaning_lowers_acceleration_error_and_never_mpjpe(march_video):
    truth, plain, cleaned, floor = march_video
    t = truth.pose_joints
    p = np.stack([e.joints for e in plain])
    c = np.stack([e.joints for e in cleaned])
    # measured: MPJPE 2.89 -> 2.96 mm (the knee lift's peaks, partly stepped back by the
    # data guard), acceleration error 1.80 -> 0.67 mm/frame^2, sliding 1.88 -> 1.19 mm/frame
    assert temporal.mpjpe(c, t) <= temporal.mpjpe(p, t) + 0.2
    assert temporal.acceleration_error(c, t) < 0.5 * temporal.acceleration_error(p, t)
    assert temporal.foot_sliding(c, t, floor) <= temporal.foot_sliding(p, t, floor)
    rel = np.array([e.rmse_m for e in cleaned]) / np.array([e.rmse_m for e in plain]) - 1
    kept = np.array(["bridged" not in e.notes[-1] for e in cleaned])   # lost frames: bridged
    assert kept.sum() >= VIDEO_FRAMES - 3
    assert rel[kept].max() <= 0.03 + 1e-9             # pipeline.SMOOTH_RMSE_SLACK: data kept
    assert all("motion cleaned (5 Hz)" in e.notes[-1] for e in cleaned)
