"""Skeleton embedding (core/embed.py).

Accuracy is tested on real anatomy: the two body-library bodies held out of the
embedding's calibration (tests/data/bodies: dev_teen, dev_m_elder), standard-pose mesh
and a proxy-reconstructed mesh of one, against their true joint centres. Bar (issue 10):
mean <= 15 mm, max <= 40 mm.

The project's synthetic bodies (core/synth/body.py) place their joints by their own
convention, not at the anatomical centres the embedding is calibrated to (ShoulderCenter
0.020 H above the shoulder joints where the library's C7-level neck base is 0.050-0.061 H
above them; the knee at 0.54 of hip -> ankle from the hip where the library's knees lie
at 0.40-0.54; the shoulder joints at a fixed 0.795 H and a fixed width, not inside the
deltoid). On them the tests check robustness (tracker, noise, orientation, symmetry,
arms against the body) against a looser bar measured for that definition gap, and the
embedding's consistency under noise and rotation in millimetres.
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from depth_pose.core import skeleton as sk
from depth_pose.core.embed import embed_skeleton
from depth_pose.core.errors import DepthPoseError
from depth_pose.core.geometry import cross_sections, line_hits
from depth_pose.core.synth import TrackerModel, synthetic_body, tracker_bias, tracker_skeleton

#: (seed, height m, build, sex): thin/heavy, male/female.
BUILDS = [(1, 1.75, 0.5, "male"), (2, 1.60, 0.05, "female"), (3, 1.92, 0.95, "male"),
          (4, 1.65, 0.9, "female")]
#: Synthetic bodies (definition gap, see above): measured with the library calibration
#: mean 18-39 mm, max 46-75 mm over the four builds, with or without tracker or noise.
MEAN_BAR, MAX_BAR = 0.045, 0.090
#: Real anatomy (held-out library bodies), the issue's bar.
LIB_MEAN_BAR, LIB_MAX_BAR = 0.015, 0.040
DATA = Path(__file__).parent / "data" / "bodies"


def decimate(vertices, faces, target=10000, noise=0.0, smooth=0, seed=0):
    """The mesh decimated to ``target`` vertices, optionally with ``noise`` m of normal
    noise and ``smooth`` Taubin iterations (a TSDF-like model.ply)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                  o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))
    m = m.simplify_quadric_decimation(2 * target)
    m.remove_unreferenced_vertices()
    if noise:
        m.compute_vertex_normals()
        n = np.asarray(m.vertex_normals)
        rng = np.random.default_rng(seed)
        m.vertices = o3d.utility.Vector3dVector(np.asarray(m.vertices)
                                                + rng.normal(0, noise, (len(n), 1)) * n)
    if smooth:
        m = m.filter_smooth_taubin(smooth)
    return np.asarray(m.vertices).copy(), np.asarray(m.triangles).astype(np.int64)


@functools.lru_cache(maxsize=None)
def subject(k: int, noisy: bool = False):
    seed, h, b, s = BUILDS[k]
    body = synthetic_body(seed, h, b, s)
    v, f = decimate(body.vertices, body.faces, noise=0.002 if noisy else 0.0,
                    smooth=3 if noisy else 0, seed=seed)
    return body, v, f


@functools.lru_cache(maxsize=None)
def synth_tracker(k: int) -> np.ndarray:
    """The synthetic Kinect's rest-pose skeleton, always with one gross limb error."""
    seed = BUILDS[k][0]
    body = subject(k)[0]
    kin, _ = tracker_skeleton(body.joints, np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1)),
                              body.joints, body.landmarks,
                              tracker_bias(seed, body.body_to_camera),
                              np.random.default_rng(seed), TrackerModel(gross_probability=1.0))
    return sk.joints_from_kinect(kin)


def harsh_tracker(k: int) -> np.ndarray:
    """The brief's emulation: hips 4 cm high and 3 cm wide, 3 cm noise, one arm 15 cm off."""
    body = subject(k)[0]
    a = body.body_to_camera                       # columns: body left, up, forward in camera
    t = body.joints.copy()
    rng = np.random.default_rng(7)
    for side, sgn in (("Left", 1), ("Right", -1)):
        t[sk.JOINT_INDEX["Hip" + side]] += 0.04 * a[:, 1] + sgn * 0.03 * a[:, 0]
    t += rng.normal(0, 0.03, t.shape)
    for name in ("ElbowRight", "WristRight"):
        t[sk.JOINT_INDEX[name]] += 0.15 * a[:, 2]
    return t


def errors(result, body):
    return np.linalg.norm(result.joints - body.joints, axis=1)


@functools.lru_cache(maxsize=None)
def embedded(k: int, tracker: str, noisy: bool = False):
    body, v, f = subject(k, noisy)
    t = {"none": None, "synth": synth_tracker(k), "harsh": harsh_tracker(k)}[tracker]
    return embed_skeleton(v, f, t)


CASES = [(k, t, False) for k in range(len(BUILDS)) for t in ("synth", "none")] + \
        [(0, "harsh", False), (1, "synth", True), (2, "none", True)]


@pytest.mark.parametrize("k,tracker,noisy", CASES)
def test_embedding_bar(k, tracker, noisy):
    """Synthetic bodies, library calibration. Measured (mm, mean/max): 27.0/51.1,
    17.8/46.2, 38.5/75.3, 29.9/61.3 on the clean meshes, with or without tracker;
    18.0/46.8, 38.7/74.5 on the noisy ones (before the recalibration on real anatomy:
    3.8-7.2 / 8.6-12.2, the constants then fitted on these same bodies). Bar 45/90: a
    gross failure (a wrong cue, a flipped side) breaks it, the definition gap does not."""
    body = subject(k)[0]
    e = errors(embedded(k, tracker, noisy), body)
    worst = sk.JOINT_NAMES[int(np.argmax(e))]
    print(f"build {BUILDS[k]} tracker={tracker} noisy={noisy}: "
          f"mean {e.mean() * 1e3:.1f} mm, max {e.max() * 1e3:.1f} mm ({worst})")
    assert e.mean() <= MEAN_BAR
    assert e.max() <= MAX_BAR, worst


def test_tracker_errors_do_not_leak_and_are_reported():
    """The tracker (mean error ~40-60 mm, one limb 10-25 cm off) changes no joint by
    more than 1 mm, and its gross limb is named in the notes."""
    for k in (0, 1):
        with_t, without = embedded(k, "synth"), embedded(k, "none")
        assert np.abs(with_t.joints - without.joints).max() < 1e-3
        far = np.nonzero(with_t.tracker_error_m > 0.10)[0]
        assert len(far) and any("tracker joints more than 10 cm" in n for n in with_t.notes)


def _inside(v, f, p):
    """Parity of surface crossings along three rays from p: inside if odd (majority)."""
    votes = [np.count_nonzero(line_hits(v, f, p, d) > 0) % 2 for d in
             (np.array([1.0, 0.3, 0.1]), np.array([-0.2, 1.0, 0.3]), np.array([0.1, -0.3, 1.0]))]
    return sum(votes) >= 2


@pytest.mark.parametrize("k", [1, 2])
def test_joints_inside_body(k):
    body, v, f = subject(k)
    res = embedded(k, "synth")
    outside = [sk.JOINT_NAMES[j] for j, p in enumerate(res.joints) if not _inside(v, f, p)]
    assert not outside


def test_symmetric_body_gives_symmetric_joints():
    """Without the left/right averaging, each side's own cues already agree to a few mm
    on a symmetric body (mirror about the body's midline)."""
    body, v, f = subject(0)
    res = embed_skeleton(v, f, None, symmetric=False)
    q = res.frame.to_body(res.joints)
    mirrored = q[list(sk.MIRROR)] * np.array([-1.0, 1.0, 1.0])
    asym = np.linalg.norm(q - mirrored, axis=1)
    print(f"left/right asymmetry: mean {asym.mean() * 1e3:.1f} mm, max {asym.max() * 1e3:.1f} mm")
    assert asym.max() < 0.003
    assert np.abs(q[[0, 1, 2, 3], 0]).max() < 0.001         # midline joints on the midline
    sym = embedded(0, "none").frame.to_body(embedded(0, "none").joints)
    assert np.abs(sym - sym[list(sk.MIRROR)] * np.array([-1.0, 1.0, 1.0])).max() < 0.001


def test_turned_subject():
    """The subject turned 30 degrees on the turntable and the camera pitched 8 degrees:
    the body frame follows the mesh, the bar still holds."""
    from scipy.spatial.transform import Rotation

    body, v, f = subject(0)
    r = Rotation.from_euler("yx", [30.0, 8.0], degrees=True).as_matrix()
    c = body.joints[0]
    res = embed_skeleton((v - c) @ r.T + c, f, None)
    e = np.linalg.norm(res.joints - ((body.joints - c) @ r.T + c), axis=1)
    assert e.mean() <= MEAN_BAR and e.max() <= MAX_BAR
    upright = embedded(0, "none").joints
    assert np.abs(res.joints - ((upright - c) @ r.T + c)).max() < 0.002   # same joints


def test_cross_section_of_a_cylinder():
    """Area, perimeter and centroid of a closed cylinder's cut, to the tessellation."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_cylinder(radius=0.05, height=0.4, resolution=64,
                                                  split=8)
    v = np.asarray(m.vertices) + np.array([0.1, -0.2, 0.3])
    f = np.asarray(m.triangles)
    loops = cross_sections(v, f, np.array([0.1, -0.2, 0.33]), np.array([0.1, 0.0, 1.0]))
    assert len(loops) == 1
    c = loops[0]
    expected = np.pi * 0.05 ** 2 * np.sqrt(1.01)          # an ellipse, cut at a slant
    assert abs(c.area - expected) / expected < 0.01
    assert np.linalg.norm(c.centroid[:2] - [0.1, -0.2]) < 1e-4
    assert abs(line_hits(v, f, np.array([0.1, -0.2, 0.3]), np.array([1.0, 0, 0]))).max() \
        == pytest.approx(0.05, abs=1e-3)


def test_arms_against_the_body_fall_back_to_the_tracker():
    """Arms hanging 8 degrees from the body touch it: the mesh cannot be followed along
    them. Without a tracker that is an error naming the fix; with one, its arm joints
    moved to the arm's cross-section centres (and the hips from the crotch, since the
    hands touch them) keep the bar. Measured: mean 7.8 mm, max 16.5 mm."""
    from depth_pose.core.errors import DepthPoseError
    from depth_pose.core.synth.body import BODY_TO_CAMERA, BodyParams, make_body

    b = make_body(BodyParams(1.75, 0.6, "male", 8.0))
    v, f = decimate(b.vertices, b.faces)
    v, jt = v @ BODY_TO_CAMERA.T, b.joints @ BODY_TO_CAMERA.T
    with pytest.raises(DepthPoseError, match="arm"):
        embed_skeleton(v, f, None)
    marks = {k: p @ BODY_TO_CAMERA.T for k, p in b.landmarks.items()}
    kin, _ = tracker_skeleton(jt, np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1)), jt, marks,
                              tracker_bias(1, BODY_TO_CAMERA), np.random.default_rng(1),
                              TrackerModel(gross_probability=0.0))
    res = embed_skeleton(v, f, sk.joints_from_kinect(kin))
    e = np.linalg.norm(res.joints - jt, axis=1)
    assert any("from the tracker" in n for n in res.notes)
    assert e.mean() <= MEAN_BAR and e.max() <= MAX_BAR


# ----------------------------------------------------------------------------------
# Real anatomy: the two library bodies held out of the calibration


@functools.lru_cache(maxsize=None)
def library(name: str):
    from depth_pose.core.body_library import load_body
    return load_body(DATA / f"{name}.npz")


@functools.lru_cache(maxsize=None)
def library_proxy(name: str):
    from depth_pose.core.body_library import proxy_reconstruction
    v, f, _ = library(name)
    return proxy_reconstruction(v, f, points=200000)


def _report(label, e):
    worst = sk.JOINT_NAMES[int(np.argmax(e))]
    print(f"{label}: mean {e.mean() * 1e3:.1f} mm, max {e.max() * 1e3:.1f} mm ({worst})")
    return worst


@pytest.mark.parametrize("name", ["dev_teen", "dev_m_elder"])
def test_held_out_library_body(name):
    """Standard-pose mesh of a body the constants never saw. Measured (mm, mean/max):
    dev_teen 9.6/19.0 (knees), dev_m_elder 12.4/30.2 (hips)."""
    v, f, truth = library(name)
    e = np.linalg.norm(embed_skeleton(v, f).joints - truth, axis=1)
    worst = _report(name, e)
    assert e.mean() <= LIB_MEAN_BAR
    assert e.max() <= LIB_MAX_BAR, worst


def test_held_out_library_body_reconstructed():
    """A proxy of the turntable reconstruction of dev_teen (dense noisy samples, no
    soles, Poisson, decimated to 10k vertices; core/body_library.py): the same bar.
    Measured (mm, mean/max): 8.8/18.8 (the bench's 300k samples: 8.7/18.5)."""
    v, f = library_proxy("dev_teen")
    truth = library("dev_teen")[2]
    e = np.linalg.norm(embed_skeleton(v, f).joints - truth, axis=1)
    worst = _report("dev_teen proxy", e)
    assert e.mean() <= LIB_MEAN_BAR
    assert e.max() <= LIB_MAX_BAR, worst


def test_library_tracker_only_orients():
    """A biased, noisy tracker with one gross limb (as the synthetic Kinect's) moves no
    joint; a mirrored one (left and right swapped) is reported, and the feet decide."""
    v, f, truth = library("dev_m_elder")
    rng = np.random.default_rng(3)
    t = truth + np.array([0.0, -0.04, 0.0]) + rng.normal(0, 0.03, truth.shape)
    t[sk.JOINT_INDEX["WristLeft"]] += np.array([0.0, 0.0, -0.20])
    base = embed_skeleton(v, f).joints
    res = embed_skeleton(v, f, t)
    assert np.abs(res.joints - base).max() < 1e-3
    assert any("WristLeft" in n for n in res.notes)
    mirrored = embed_skeleton(v, f, t[list(sk.MIRROR)])
    assert np.abs(mirrored.joints - base).max() < 1e-3
    assert any("mirrored" in n for n in mirrored.notes)


def test_library_known_axes_any_orientation():
    """The body lying along +x of the mesh's frame, facing +z, with up/front given:
    the same joints as upright with its own axes given, and the bar (inference alone
    would take the camera's up, which is not the body's here); the inferred frame of
    the upright body is within 1 cm of the given one (measured 5.8 mm: the principal
    axis leans slightly); without axes, a 30 degree turn is followed exactly."""
    from scipy.spatial.transform import Rotation

    v, f, truth = library("dev_teen")
    base = embed_skeleton(v, f).joints
    # camera frame: up is -y, the subject faces the camera (-z)
    r = Rotation.align_vectors([[1.0, 0, 0], [0, 0, 1.0]], [[0, -1.0, 0], [0, 0, -1.0]])[0]
    R = r.as_matrix()
    res = embed_skeleton(v @ R.T, f, up=np.array([1.0, 0, 0]), front=np.array([0, 0, 1.0]))
    given = embed_skeleton(v, f, up=np.array([0, -1.0, 0]), front=np.array([0, 0, -1.0]))
    assert np.abs(res.joints - given.joints @ R.T).max() < 1e-3
    e = np.linalg.norm(res.joints - truth @ R.T, axis=1)
    assert e.mean() <= LIB_MEAN_BAR and e.max() <= LIB_MAX_BAR
    assert np.abs(given.joints - base).max() < 0.010    # the inferred frame: near the true
    turned = Rotation.from_euler("y", 30.0, degrees=True).as_matrix()
    c = truth[0]
    res = embed_skeleton((v - c) @ turned.T + c, f)
    assert np.abs(res.joints - ((base - c) @ turned.T + c)).max() < 0.002
    with pytest.raises(DepthPoseError, match="front"):
        embed_skeleton(v, f, up=np.array([0, -1.0, 0]), front=np.array([0, 1.0, 0]))


@pytest.mark.parametrize("name", ["dev_teen", "dev_m_elder"])
def test_held_out_library_body_with_exact_axes(name):
    """``rig MESH --up +z --front -y`` gives the embedding the mesh's exact axes; on a
    symmetric mesh a midline cut may then hold no segment midpoint on one half of the
    loop, which once set the trunk's back equal to its front (dev_m_short_heavy's Spine
    132 mm off). The held-out bodies with exact axes meet the same bar."""
    v, f, truth = library(name)
    res = embed_skeleton(v, f, up=np.array([0, -1.0, 0]), front=np.array([0, 0, -1.0]))
    e = np.linalg.norm(res.joints - truth, axis=1)
    worst = _report(f"{name} exact axes", e)
    assert e.mean() <= LIB_MEAN_BAR
    assert e.max() <= LIB_MAX_BAR, worst
