"""The fitting core on a synthetic body with known truth (no rendering, no cleaning).

Data: the visible side of the true posed mesh (generator weights) with 3 mm noise.
Model: the same mesh with bone-heat weights (not the generator's). Start: the true
joints with 40 mm of noise, fitted by position.
"""
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from depth_pose.core import correspond, fit, procrustes, skinning
from depth_pose.core import skeleton as sk
from depth_pose.core.synth import body as sb
from depth_pose.core.capture import KINECT_V2
from depth_pose.core.errors import DepthPoseError
from depth_pose.core.geometry import vertex_normals
from depth_pose.core.rig import Rig


@pytest.fixture(scope="session")
def rigs():
    body = sb.make_body(sb.BodyParams(height=1.72, build=0.5, sex="female"), target_vertices=10000)
    offset = np.array([0.0, 0.9, 2.4])
    verts = body.vertices @ sb.BODY_TO_CAMERA.T + offset
    joints = body.joints @ sb.BODY_TO_CAMERA.T + offset
    truth = Rig(verts, body.faces, joints, sp.csr_matrix(body.weights.astype(np.float64)))
    model = Rig(verts, body.faces, joints, skinning.bone_heat_weights(verts, body.faces, joints))
    return truth, model


def _frames(truth, count, seed=1):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        rv = rng.normal(scale=0.35, size=(18, 3))
        rv[sk.ROOT] = rng.normal(scale=0.2, size=3)
        pose = sk.Pose(Rotation.from_rotvec(rv).as_matrix(), rng.normal(scale=0.05, size=3))
        posed = truth.posed_vertices(pose)
        vis = correspond.visible_points(posed, vertex_normals(posed, truth.faces), KINECT_V2)
        data = posed[vis] + rng.normal(scale=0.003, size=(int(vis.sum()), 3))
        true_joints, _ = sk.forward_kinematics(truth.rest_joints, pose)
        start = fit.pose_from_joints(truth.rest_joints, true_joints + rng.normal(scale=0.04, size=(18, 3)))
        yield data, true_joints, start


def _mpjpe(a, b):
    return 1000 * np.linalg.norm(a - b, axis=1).mean()


def test_pose_from_exact_joints_recovers_them(rigs):
    truth, _ = rigs
    rng = np.random.default_rng(5)
    pose = sk.Pose(Rotation.from_rotvec(rng.normal(scale=0.5, size=(18, 3))).as_matrix(), np.array([0.1, 0, 0.2]))
    joints, _ = sk.forward_kinematics(truth.rest_joints, pose)
    got, _ = sk.forward_kinematics(truth.rest_joints, fit.pose_from_joints(truth.rest_joints, joints, regularise=0.0))
    assert _mpjpe(got, joints) < 0.5          # sub-millimetre: the IK converges exactly
    got, _ = sk.forward_kinematics(truth.rest_joints, fit.pose_from_joints(truth.rest_joints, joints))
    assert _mpjpe(got, joints) < 5.0          # the default pull toward rest costs a few mm
    joints_missing = joints.copy()
    joints_missing[[sk.JOINT_INDEX["WristLeft"], sk.JOINT_INDEX["Head"]]] = np.nan
    got, _ = sk.forward_kinematics(truth.rest_joints, fit.pose_from_joints(truth.rest_joints, joints_missing,
                                                                          regularise=0.0))
    assert _mpjpe(np.delete(got, [6, 1], 0), np.delete(joints, [6, 1], 0)) < 1.0


@pytest.mark.parametrize("solver, correspondences", [("articulated", "cpd"), ("articulated", "nearest"),
                                                     ("paper", "cpd")])
def test_fit_lowers_energy_monotonically_and_improves_joints(rigs, solver, correspondences):
    truth, model = rigs
    settings = fit.FitSettings(solver=solver, correspondences=correspondences)
    fm = fit.FitModel(model, settings)
    start_err, end_err = [], []
    for data, true_joints, start in _frames(truth, 5):
        result = fit.fit_frame(fm, data, start, KINECT_V2, settings)
        e = np.array(result.energies)
        assert np.all(np.diff(e) <= 0), f"E increased: {e}"
        assert result.rmse < result.rmse_init
        start_err.append(_mpjpe(result.init_joints, true_joints))
        end_err.append(_mpjpe(result.joints, true_joints))
        if solver == "articulated":   # bone lengths fixed to floating-point precision
            assert np.abs(sk.bone_lengths(result.joints) - sk.bone_lengths(model.rest_joints)).max() < 1e-9
    start_err, end_err = np.array(start_err), np.array(end_err)
    if solver == "articulated":
        # measured: 47 mm -> about 16 mm mean; 25 mm leaves room for solver changes
        assert end_err.mean() < 25 and np.all(end_err < start_err)
    else:
        assert end_err.mean() < start_err.mean()   # the paper's free solver helps less


def test_weighted_procrustes_recovers_a_rigid_motion():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(200, 3))
    r = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    t = np.array([0.1, 0.2, -0.3])
    w = rng.uniform(0.2, 1.0, 200)
    q = w[:, None] * (v @ r.T + t)                    # other joints contribute nothing
    got_r, got_t = procrustes.weighted_procrustes(v, q, w, np.ones(200))
    assert np.allclose(got_r, r, atol=1e-9) and np.allclose(got_t, t, atol=1e-9)


def test_cpd_targets_match_a_dense_reference():
    rng = np.random.default_rng(2)
    model = rng.uniform(0, 0.3, size=(300, 3))
    data = model[rng.choice(300, 200)] + rng.normal(scale=0.005, size=(200, 3))
    sigma, w = 0.01, 0.1
    tg = correspond.cpd_targets(model, data, sigma, w, neighbours=300)
    d2 = ((data[:, None] - model[None]) ** 2).sum(-1)
    g = np.exp(-d2 / (2 * sigma ** 2)) * (d2 <= (3 * sigma) ** 2)
    c = (2 * np.pi * sigma ** 2) ** 1.5 * w / (1 - w) * 300 / 200
    post = g / (g.sum(1, keepdims=True) + c)
    weight = post.sum(0)
    assert np.allclose(tg.weights, weight, atol=1e-12)
    ok = weight > 1e-9
    assert np.allclose(tg.targets[ok], (post.T @ data)[ok] / weight[ok, None], atol=1e-9)


def test_limb_restarts_never_raise_energy(rigs):
    truth, model = rigs
    settings = fit.FitSettings(limb_restarts=True, limb_unexplained=10)
    fm = fit.FitModel(model, settings)
    for data, true_joints, start in _frames(truth, 2, seed=4):
        # a gross tracker error: the left forearm folded back by 120 degrees
        bad = sk.Pose(start.rotations.copy(), start.root_translation)
        bad.rotations[sk.JOINT_INDEX["ElbowLeft"]] = Rotation.from_rotvec([0, 0, 2.1]).as_matrix()
        result = fit.fit_frame(fm, data, bad, KINECT_V2, settings)
        assert np.all(np.diff(result.energies) <= 0)
        assert result.rmse < result.rmse_init


def test_starts_from_a_partial_tracker_and_from_nothing(rigs):
    from depth_pose.core.initial import choose_start

    truth, model = rigs
    settings = fit.FitSettings()
    fm = fit.FitModel(model, settings)
    data, true_joints, _ = next(_frames(truth, 1, seed=9))
    partial = true_joints.copy()
    partial[[sk.JOINT_INDEX[n] for n in ("WristLeft", "AnkleRight", "Head")]] = np.nan
    start = choose_start(fm, data, KINECT_V2, partial, None, settings)
    joints, _ = sk.forward_kinematics(model.rest_joints, start.pose)
    assert start.source == "tracker skeleton"
    keep = np.all(np.isfinite(partial), axis=1)
    assert _mpjpe(joints[keep], true_joints[keep]) < 5       # exact joints, fitted by position
    auto = choose_start(fm, data, KINECT_V2, None, None, settings)
    assert auto.source.startswith("automatic")
    result = fit.fit_frame(fm, data, auto.pose, KINECT_V2, settings, sigma_start=auto.sigma_start)
    # from the rest pose placed on the points: the torso lands within a few centimetres
    torso = [sk.JOINT_INDEX[n] for n in ("ShoulderCenter", "Spine", "HipCenter")]
    assert _mpjpe(result.joints[torso], true_joints[torso]) < 60
    with pytest.raises(DepthPoseError, match="too few"):
        choose_start(fm, data[:10], KINECT_V2, None, None, settings)


@pytest.fixture(scope="session")
def library_fit(library_capture, library_truth, tmp_path_factory):
    """The whole pipeline (reconstruct, rig, fit) on the held-out library body's capture:
    per pose frame the fit's and the tracker's MPJPE (mm) against the true joints."""
    from depth_pose.core.capture import open_capture
    from depth_pose.core.pipeline import PipelineSettings, run_pipeline

    capture = open_capture(library_capture[0])
    report = run_pipeline(library_capture[0], tmp_path_factory.mktemp("library_fit") / "out",
                          PipelineSettings(write_completed=False))
    rows = []
    for frame, result in zip(capture.poses, report.fits):
        true = library_truth.pose_joints[frame.index]
        tracker = capture.skeleton(frame).joints
        fitted = np.nan if result is None else _mpjpe(result.joints, true)
        rows.append((library_truth.pose_names[frame.index], fitted, _mpjpe(tracker, true)))
    return rows


def test_fit_on_a_held_out_library_body(library_fit):
    # dev_teen (held out of every calibration), 7 pose frames, anny's own skinning (not
    # the rig's 18-bone LBS), a biased noisy tracker with gross limb errors. Measured
    # (main of 15:40, its reconstruction): per frame 16, 19, 25 (squat), 17, 25, 18, 20 mm,
    # mean 19.9; with the reconstruction of 15:15 (rest joints 13.5 mm off) 19.2, and
    # before the limb restarts the squat ended in a wrong minimum at 60 mm (mean 24.6).
    # Bars: the mean within about 2 mm of that, no frame above 30 (the wrong minimum).
    fitted = np.array([r[1] for r in library_fit])
    assert np.isfinite(fitted).all(), library_fit
    assert fitted.mean() < 22.0, library_fit
    assert fitted.max() < 30.0, library_fit


def test_every_library_frame_beats_its_tracker(library_fit):
    # measured: tracker 32-69 mm per frame, fit 16-25 mm; each frame must end closer to
    # the truth than the tracker's skeleton it started from
    for name, fitted, tracker in library_fit:
        assert fitted < tracker, f"{name}: fit {fitted:.1f} mm, tracker {tracker:.1f} mm"
