"""Skinning weights and LBS (core/skinning.py, core/rig.py) against the synthetic truth.

The weight bar: our weights computed on the ~10k-vertex body for its true joints,
posed with the true joint rotations, against the true posed mesh (the generator's own
weights and joints), vertex by vertex. The joints are the generator's, not embedded:
the embedding targets real anatomy (tests/test_embed.py measures it on the body
library), whose joint centres the generator does not follow, so embedded joints here
would measure that convention gap rather than the weights.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.sparse as sp

from depth_pose.core import skeleton as sk
from depth_pose.core import skinning
from depth_pose.core.rig import Rig, compute_weights
from depth_pose.core.synth import synthetic_body
from depth_pose.core.synth.body import linear_blend_skin, make_body, skinning_weights
from depth_pose.core.synth.poses import build_pose, to_camera_axes

#: thin female and heavy male: the two ends of the generator's range
BUILDS = {"thin_female": (2, 1.60, 0.05, "female"), "heavy_male": (3, 1.92, 0.95, "male")}
POSES = ("arm_raise", "squat", "kick", "twist_lean", "boxing_guard")


def _decimate(vertices, faces, target=10000):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                  o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))
    m = m.simplify_quadric_decimation(2 * target)
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices).copy(), np.asarray(m.triangles).astype(np.int64)


@functools.lru_cache(maxsize=None)
def subject(name):
    """(true body in camera space, decimated vertices, faces, true weights (V, 18))."""
    seed, h, b, s = BUILDS[name]
    body = synthetic_body(seed, h, b, s)
    raw = make_body(body.params)                        # body frame: the generator's weights
    vb, f = _decimate(raw.vertices, raw.faces)
    w = skinning_weights(vb, raw.joints, raw.landmarks)
    v = vb @ body.body_to_camera.T + body.offset
    return body, v, f, w


@functools.lru_cache(maxsize=None)
def rig(name, kind):
    """Our weights (``kind``) on the body's true joints, as a Rig."""
    body, v, f, _ = subject(name)
    return Rig(rest_vertices=v, faces=f, rest_joints=body.joints,
               weights=compute_weights(v, f, body.joints, kind))


def _pose(body, name):
    rest_body = (body.joints - body.offset) @ body.body_to_camera   # back to body axes
    local = build_pose(name, rest_body, np.random.default_rng(0))
    return sk.Pose(to_camera_axes(local, body.body_to_camera), np.zeros(3))


def surface_distance(a, b, faces):
    """Mean symmetric distance (m) between two meshes with the same faces: each vertex
    to the other surface, point-to-plane at the nearest vertex (what a depth sensor sees
    of the difference; sliding along the surface does not count)."""
    from scipy.spatial import cKDTree

    from depth_pose.core.geometry import vertex_normals

    def one_way(p, q):
        _, k = cKDTree(q).query(p)
        n = vertex_normals(q, faces)[k]
        return np.abs(np.einsum("ij,ij->i", p - q[k], n))

    return 0.5 * (one_way(a, b).mean() + one_way(b, a).mean())


def pose_error(name, kind, pose_name):
    """Per-vertex distance (V,) m between our posed rig and the true posed mesh, and the
    mean surface distance (m)."""
    body, v, f, w = subject(name)
    pose = _pose(body, pose_name)
    truth = linear_blend_skin(v, w, body.joints, pose)
    ours = rig(name, kind).posed_vertices(pose)
    return np.linalg.norm(ours - truth, axis=1), surface_distance(ours, truth, f)


# Measured on the true joints (joint contour within 1 mm of bone heat): mean surface
# distance 0.9-2.4 mm (thin female) and 1.3-4.7 mm (heavy male, squat worst); mean vertex
# distance 2.5-7.3 and 4.1-13.3 mm, averaged over the poses 4.1 and 7.0 mm (heavy male).
# The difference is bone heat being smoother than the generator's inverse-distance^6
# weights, which also drag the torso's side up with a raised arm (no visibility test):
# the 15-30 cm maxima sit there. The tolerances keep ~30% margin over the worst pose:
# the rig's modelling error stays well under the ~1-1.5 cm RMSE the paper's fit
# reaches, so it is not what limits a fit.
# SURFACE_TOL bounds the mean surface distance per pose, VERTEX_TOL the mean
# vertex-to-vertex distance per pose, VERTEX_ALL_TOL its average over the poses.
SURFACE_TOL = 0.006
VERTEX_TOL = 0.017
VERTEX_ALL_TOL = 0.009


@pytest.mark.parametrize("kind", ["bone_heat", "joint_contour"])
@pytest.mark.parametrize("name", list(BUILDS))
def test_weight_bar(name, kind):
    means, surf = {}, {}
    for p in POSES:
        e, surf[p] = pose_error(name, kind, p)
        means[p] = e.mean()
        print(f"{name} {kind} {p}: surface {surf[p] * 1e3:.1f} mm; vertex mean "
              f"{e.mean() * 1e3:.1f} mm, p95 {np.percentile(e, 95) * 1e3:.1f} mm, "
              f"max {e.max() * 1e3:.0f} mm")
    assert max(surf.values()) <= SURFACE_TOL, surf
    assert max(means.values()) <= VERTEX_TOL, means
    assert np.mean(list(means.values())) <= VERTEX_ALL_TOL, means


@pytest.mark.parametrize("kind", ["bone_heat", "joint_contour"])
def test_weights_are_valid_and_smooth(kind):
    _, v, f, _ = subject("thin_female")
    w = rig("thin_female", kind).weights
    assert w.shape == (len(v), sk.NUM_JOINTS)
    assert np.allclose(np.asarray(w.sum(axis=1)).ravel(), 1.0, atol=1e-9)
    assert np.diff(w.indptr).max() <= 4
    assert w.data.min() >= 0.0
    # smooth across joints: weights of the two ends of an edge differ little
    edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1),
                      axis=0)
    length = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)

    def gradient(dense):  # weight change per metre along each edge (half the L1 change)
        return np.abs(dense[edges[:, 0]] - dense[edges[:, 1]]).sum(axis=1) / 2 / length

    ours, truth = gradient(w.toarray()), gradient(subject("thin_female")[3])
    print(f"{kind}: weight gradient p99 {np.percentile(ours, 99):.1f} /m, max "
          f"{ours.max():.1f} /m (generator's weights: {np.percentile(truth, 99):.1f}, "
          f"{truth.max():.1f})")
    # at least as smooth as the generator's own weights, and no seam: no edge changes
    # weight faster than a full hand-over within 4 cm
    assert np.percentile(ours, 99) <= np.percentile(truth, 99)
    assert ours.max() < 25.0


@pytest.mark.parametrize("kind", ["bone_heat", "joint_contour"])
def test_legs_and_arms_stay_apart(kind):
    """Below the thigh no vertex of one leg is moved by the other leg, and no trunk or
    hip vertex by a hand (visibility: in straight-line distance the other leg or the
    hand can be nearest). Near the crotch heat diffuses over the joining surface, as in
    Blender, so the upper inner thigh keeps a little of the other hip there."""
    for name in BUILDS:
        w = rig(name, kind).weights.toarray()
        owner = np.argmax(w, axis=1)
        for a, b in (("Left", "Right"), ("Right", "Left")):
            lower = np.isin(owner, [sk.JOINT_INDEX[n + a] for n in ("Knee", "Ankle", "Foot")])
            other = [sk.JOINT_INDEX[n + b] for n in ("Hip", "Knee", "Ankle", "Foot")]
            assert w[lower][:, other].max() == 0.0
            trunk = np.isin(owner, [sk.JOINT_INDEX[n] for n in ("Spine", "HipCenter", "Hip" + a)])
            assert w[trunk, sk.JOINT_INDEX["Wrist" + a]].max() == 0.0


def _dense_lbs(v, w, rot, trans):
    out = np.zeros_like(v)
    for j in range(sk.NUM_JOINTS):
        out += w[:, j:j + 1] * (v @ rot[j].T + trans[j])
    return out


def test_lbs_matches_dense_reference():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    v = rng.normal(0, 0.5, (2000, 3))
    dense = rng.random((2000, sk.NUM_JOINTS)) ** 4
    w = skinning.limit_influences(dense, 4, 0.0)
    rot = Rotation.random(sk.NUM_JOINTS, random_state=4).as_matrix()
    trans = rng.normal(0, 1, (sk.NUM_JOINTS, 3))
    out = skinning.lbs(v, w, rot, trans)
    assert np.abs(out - _dense_lbs(v, w.toarray(), rot, trans)).max() < 1e-9


def test_cotangent_laplacian_is_exact_on_linear_functions():
    """L is symmetric with constants in its null space, and a linear function has zero
    Laplacian at the interior vertices of a flat, irregular triangulation."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(0)
    p = np.vstack([rng.random((300, 2)), [[0, 0], [1, 0], [0, 1], [1, 1]]])
    tri = Delaunay(p).simplices
    v = np.column_stack([p, np.zeros(len(p))])
    lap, area = skinning.cotangent_laplacian(v, tri)
    assert abs(lap - lap.T).max() < 1e-12
    assert np.abs(lap @ np.ones(len(v))).max() < 1e-9
    interior = (p > 0.05).all(axis=1) & (p < 0.95).all(axis=1)
    hull = np.zeros(len(p), bool)
    hull[np.unique(Delaunay(p).convex_hull)] = True
    lin = 0.3 * p[:, 0] - 0.7 * p[:, 1]
    assert np.abs((lap @ lin)[interior & ~hull]).max() < 1e-9
    assert area.sum() == pytest.approx(1.0, rel=1e-9)
