"""Issue 15: a subject who moves while turning. The synthetic sway (core/synth/poses.py
turntable_sway) and fusion in the rest pose (core/canonical.py).

Two small turntables of the held-out body dev_teen are written and reconstructed once
per session: 30 frames with the issue-15 sway (the rest-pose pass forced on, which
gives the rigid model it starts from and the rest-pose model in one run) and 24 still
frames (the default settings).
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from depth_pose.core import canonical as C
from depth_pose.core import geometry as G
from depth_pose.core import reconstruct as R
from depth_pose.core import skeleton as sk
from depth_pose.core import synth
from depth_pose.core.capture import open_capture
from depth_pose.core.synth.body import BodyParams, make_body
from depth_pose.core.synth.poses import ISSUE_15_SWAY, Sway, turntable_sway

J = sk.JOINT_INDEX


@pytest.fixture(scope="session")
def rest_body():
    return make_body(BodyParams(1.75, 0.5, "male", 12.0), voxel=0.012, target_vertices=4000)


def test_sway_amplitudes_are_the_peaks_and_the_feet_stay(rest_body):
    rest = rest_body.joints
    n = 60
    sway = Sway(arms_deg=4.0, head_deg=5.0, torso_deg=2.0, shift_m=0.01)
    rot, off = turntable_sway(rest, n, np.random.default_rng(1), sway)
    assert rot.shape == (n, 18, 3, 3) and off.shape == (n, 3)
    angle = np.degrees(np.linalg.norm(Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec(),
                                      axis=1)).reshape(n, 18)
    for name, amp in (("Head", 5.0), ("ShoulderLeft", 4.0), ("ElbowRight", 4.0),
                      ("ShoulderCenter", 2.0)):
        assert abs(angle[:, J[name]].max() - amp) < 1e-6, name       # the peak is the option
        assert angle[:, J[name]].min() < 0.5 * amp                     # and it varies
    assert np.abs(np.diff(angle[:, J["Head"]])).max() < 1.5            # smooth: deg per 6 deg of turn
    joints = np.array([sk.forward_kinematics(rest, sk.Pose(r, o))[0] for r, o in zip(rot, off)])
    shift = joints[:, J["HipCenter"]] - rest[J["HipCenter"]]
    assert abs(np.abs(shift[:, 0]).max() - 0.01) < 1e-4               # 1 cm sideways, peak
    assert np.abs(shift[:, 1:]).max() < 1e-4                           # the chest turns above it
    feet = [J["AnkleLeft"], J["AnkleRight"], J["FootLeft"], J["FootRight"]]
    # feet planted: the legs tilt under the shift; what is left comes from the hip-ankle
    # line's own sideways lean in the rest pose
    assert np.linalg.norm(joints[:, feet] - rest[feet], axis=2).max() < 0.0015
    # no sway: identity and no offset; the mild legacy sway is not this function's
    rot0, off0 = turntable_sway(rest, 5, np.random.default_rng(1), Sway())
    assert np.allclose(rot0, np.eye(3)) and not off0.any() and Sway().rigid


def test_limb_drift_measures_a_known_motion():
    rng = np.random.default_rng(0)
    base = rng.normal(0, 0.3, (18, 3))
    K = 40
    P = np.repeat(base[None], K, axis=0)
    t = np.arange(K) / K * 2 * np.pi
    P[:, J["WristLeft"], 0] += 0.03 * np.sin(t)                         # 30 mm peak
    # a rigid motion of the whole skeleton is not drift
    Rz = Rotation.from_rotvec(np.outer(t, [0, 0.2, 0])).as_matrix()
    P = np.einsum("kab,kjb->kja", Rz, P) + np.array([0.1, 0, 0])
    d = C.limb_drift(P)
    assert 25 <= d["left arm"] <= 33, d                                 # ~30 less what Kabsch absorbs
    assert max(d[k] for k in d if k != "left arm") < 4, d   # what the alignment spreads


def test_warp_to_rest_undoes_a_known_pose(rest_body):
    """Points sampled on the body in a swayed pose, warped back with the true rig, lie
    on the rest body; not warped, they lie off it (what rigid fusion would fuse)."""
    import scipy.sparse as sp

    from depth_pose.core.geometry import vertex_normals
    from depth_pose.core.rig import Rig

    b = rest_body
    rig = Rig(b.vertices, b.faces, b.joints, sp.csr_matrix(b.weights.astype(np.float64)))
    # no weight shift: the warp leaves the legs where they stand (canonical.STILL_LEGS)
    rot, off = turntable_sway(b.joints, 8, np.random.default_rng(3),
                              replace(ISSUE_15_SWAY, arms_deg=8.0, shift_m=0.0))
    rest = sk.Pose(np.tile(np.eye(3), (18, 1, 1)), np.zeros(3))
    k = int(np.argmax(np.abs(rot[:, J["ShoulderLeft"]] - np.eye(3)).sum(axis=(1, 2))))
    pose = sk.Pose(rot[k], off[k])
    posed = rig.posed_vertices(pose)
    # points between the vertices (face centres), as a depth frame's are
    f = b.faces
    pts = posed[f].mean(axis=1)
    fn = np.cross(posed[f[:, 1]] - posed[f[:, 0]], posed[f[:, 2]] - posed[f[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    view = C.TurntableView(pts, fn, np.eye(4))
    x, n, d = C.warp_to_rest(rig, view, pose, rest)
    err = G.point_mesh_distance(x, b.vertices, b.faces)
    raw = G.point_mesh_distance(pts, b.vertices, b.faces)
    arm = np.argmax(b.weights[f[:, 0]], axis=1) == J["ElbowLeft"]
    assert np.median(raw[arm]) > 0.01                     # the forearm moved over a cm
    assert np.median(err) < 1e-4                           # and comes back onto the body,
    assert np.percentile(err, 99) < ERR99_M                # but where limbs meet
    rest_n = np.cross(b.vertices[f[:, 1]] - b.vertices[f[:, 0]], b.vertices[f[:, 2]] - b.vertices[f[:, 0]])
    rest_n /= np.linalg.norm(rest_n, axis=1, keepdims=True)
    assert np.percentile(np.einsum("ij,ij->i", n, rest_n), 1) > 0.9   # measured 0.96


#: A point takes the blend of its nearest posed vertex: where two parts meet (an arm
#: at the side) that can be the other part's. Measured 2.6 mm at the 99th percentile
#: on this coarse body (4000 vertices, face centres up to 5 cm from a vertex).
ERR99_M = 0.004


#: The test turntable: the held-out body dev_teen (tests/data/bodies), 30 frames, the
#: issue-15 sway; reconstructed with the rest-pose pass forced on.
def test_mean_stance_finds_where_the_subject_stood_on_average():
    """A known turn (an axis off the camera's, tilted 2 degrees) and a known sway of the
    whole body (tilt and shift, two and three cycles a turn, as a person's): the
    registrations hold the sway against frame 0; mean_stance must carry frame 0's
    stance to the mean one. (A turn of the body about the vertical is the turn's own
    angle, and a one-cycle sway is left out: in part it looks the same
    as the axis standing elsewhere, which nothing in the registrations tells apart.)"""
    K = 90
    th = np.arange(K) / K * 2 * np.pi
    n = Rotation.from_rotvec([np.radians(2.0), 0, 0]).apply([0, -1.0, 0])
    axis_at = np.array([0.12, 0.0, 2.4])
    Q = np.tile(np.eye(4), (K, 1, 1))
    Q[:, :3, :3] = Rotation.from_rotvec(th[:, None] * n).as_matrix()
    Q[:, :3, 3] = axis_at - Q[:, :3, :3] @ axis_at
    rng = np.random.default_rng(3)
    centre = np.array([0.12, -0.3, 2.4])
    ph = rng.uniform(0, 2 * np.pi, (6, 2))
    curves = np.sin(2 * th[:, None] + ph[:, 0]) + 0.5 * np.sin(3 * th[:, None] + ph[:, 1])
    S = np.tile(np.eye(4), (K, 1, 1))                  # the stance of frame i (about centre)
    # tilts only: a turn of the whole body about the vertical is the turn's own angle
    e1 = np.cross(n, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    tilt = np.radians(1.5) * (curves[:, :1] * e1 + curves[:, 1:2] * np.cross(n, e1))
    S[:, :3, :3] = Rotation.from_rotvec(tilt).as_matrix()
    S[:, :3, 3] = 0.008 * curves[:, 3:] + np.array([0.004, 0.0, -0.003]) \
        + centre - S[:, :3, :3] @ centre
    D = S[0] @ np.linalg.inv(S)                         # what registration to frame 0 holds
    P = D @ Q
    body = centre + rng.uniform(-1, 1, (2000, 3)) * [0.2, 0.9, 0.15]   # a body's box
    M = C.mean_stance(P, centre, up=-n)
    # the true mean stance against frame 0's (chordal mean rotation, mean image of the centre)
    Sm = S @ np.linalg.inv(S[0])
    U, _, Vt = np.linalg.svd(Sm[:, :3, :3].mean(axis=0))
    Rm = U @ Vt
    cm = (Sm[:, :3, :3] @ centre + Sm[:, :3, 3]).mean(axis=0)
    want = (body - centre) @ Rm.T + cm
    got = body @ M[:3, :3].T + M[:3, 3]
    frame0_off = 1000 * np.linalg.norm(want - body, axis=1).mean()
    err = 1000 * np.linalg.norm(got - want, axis=1).mean()
    assert frame0_off > 8, frame0_off                    # measured 21 mm: frame 0 stood off
    assert err < 1.0, (err, frame0_off)                  # measured 0.02 mm (no noise)


FRAMES = 30
TEEN = Path(__file__).parent / "data" / "bodies" / "dev_teen.npz"


@pytest.fixture(scope="session")
def sway_turn(tmp_path_factory):
    root = tmp_path_factory.mktemp("sway")
    cap, truth = synth.write_synthetic_capture(
        root / "cap", seed=11, turntable_frames=FRAMES, pose_frames=0, clean_depth=False,
        sway=ISSUE_15_SWAY, body=TEEN)
    settings = R.ReconstructSettings(canonical=replace(C.CanonicalSettings(), mode="on"))
    body = R.reconstruct_body(open_capture(cap, require_poses=False), settings)
    return cap, synth.read_truth(truth), body


def test_rest_pose_fusion_is_closed_and_no_worse_than_rigid(sway_turn):
    _, truth, body = sway_turn
    rp = body.rest_pose
    assert rp.applied and body.report.rest_pose_fusion and not rp.rejected
    rv, rf = rp.rigid
    d_rigid = G.chamfer_distance(rv, rf, truth.rest_vertices, truth.faces, n=30000)["chamfer"]
    d_rest = G.chamfer_distance(body.vertices, body.faces, truth.rest_vertices, truth.faces,
                                n=30000)["chamfer"]
    # measured on this fixture: rigid 3.19, rest-pose 3.13 mm (3.18 without the mean
    # stance; 30 frames: bench_sway's 90-frame turns gain 0.4-2.4 mm); harmless
    # within the 0.4-0.5 mm its fits' noise costs a still subject (bench_sway)
    assert d_rest < d_rigid + 0.0005, (d_rigid, d_rest)
    assert body.report.watertight and body.report.components == 1
    info = body.report.to_json()
    assert set(info["drift_mm"]) == set(C.LIMBS) and info["rest_pose_fusion"] is True
    assert "rest_pose" in info["seconds"]


def test_drift_in_the_report_follows_the_truth(sway_turn):
    """The arms' drift is measured (the fits follow part of it: on this fixture 24 and
    28 mm of a true 43 and 41), far above a still subject's (4 mm, bench_sway)."""
    _, truth, body = sway_turn
    back = np.array([(j - T[:3, 3]) @ T[:3, :3]
                     for T, j in zip(truth.turntable_transforms, truth.turntable_joints)])
    true = C.limb_drift(back)
    got = body.report.drift_mm
    for limb in ("left arm", "right arm"):
        assert 0.4 * true[limb] < got[limb] < 1.2 * true[limb] + 5, (limb, got, true)
        assert got[limb] > C.SKIP_DRIFT_MM


@pytest.fixture(scope="session")
def still_turn(tmp_path_factory):
    root = tmp_path_factory.mktemp("still")
    cap, truth = synth.write_synthetic_capture(
        root / "cap", seed=11, turntable_frames=STILL_FRAMES, pose_frames=0, clean_depth=False,
        sway_deg=0.0, body=TEEN)
    return R.reconstruct_body(open_capture(cap, require_poses=False))


STILL_FRAMES = 24


def test_a_still_subject_keeps_the_rigid_model(still_turn):
    """The default (auto) measures a still subject's drift under the gate and keeps the
    rigid model as it was (bench_sway: arms 3-4 mm on all eight bodies)."""
    body = still_turn
    rp = body.rest_pose
    assert not rp.applied and not body.report.rest_pose_fusion
    assert body.vertices is rp.rigid[0]
    assert max(body.report.drift_mm[k] for k in C.SKIP_LIMBS) < C.SKIP_DRIFT_MM
    assert not any("moved while turning" in w for w in body.report.warnings)


def test_synth_cli_sway_options(tmp_path):
    from depth_pose import cli

    out = tmp_path / "cli"
    rc = cli.main(["synth", str(out), "--seed", "3", "--turntable-frames", "2", "--pose-frames",
                   "0", "--no-noise", "--real-sway", "--sway-arms", "6"])
    assert rc == 0
    info = json.loads((tmp_path / "cli.truth" / "truth.json").read_text())
    assert info["turntable"]["sway"] == {"arms_deg": 6.0, "head_deg": 5.0, "torso_deg": 2.0,
                                         "shift_m": 0.01}
    with pytest.raises(SystemExit):
        cli.main(["synth", str(tmp_path / "x"), "--no-sway", "--sway-head", "3"])
