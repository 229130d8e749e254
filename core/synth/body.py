"""A parametric human body with its own skeleton and skinning weights (synthetic truth).

The body is an implicit surface (a smooth union of tapered capsules and ellipsoids
around the bones, a superelliptic torso, head and neck, mitten hands, feet with heel
and toes), polygonized with marching cubes and decimated to about 20k vertices. It
is built directly in the standard A-pose, which is the rig's rest pose.

Body frame (used only inside this module): +x the subject's left, +y up, +z the
subject's forward, metres, feet on y = 0, centred on x = z = 0. :func:`BODY_TO_CAMERA`
turns it into OpenCV axes for a subject facing the camera (x right in the image,
y down, z away from the camera).

The weights are the generator's own (inverse distance to each joint's bone segments,
limited to the nearest bone and its skeleton neighbours, at most 4 influences):
deliberately not bone heat, so a rig stage using bone heat can be compared with them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import skeleton as sk

J = sk.JOINT_INDEX
#: Body frame -> OpenCV axes of a camera the subject faces: (x, y, z) -> (x, -y, -z).
BODY_TO_CAMERA = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class BodyParams:
    """Subject parameters: height (m, top of head), build in [0, 1] (thin .. heavy),
    sex "male" / "female", A-pose arm angle from the body (degrees)."""

    height: float = 1.75
    build: float = 0.5
    sex: str = "male"
    arm_angle_deg: float = 35.0

    @staticmethod
    def sample(rng: np.random.Generator) -> "BodyParams":
        sex = "female" if rng.random() < 0.5 else "male"
        mean = 1.64 if sex == "female" else 1.77
        height = float(np.clip(rng.normal(mean, 0.08), 1.50, 1.95))
        return BodyParams(height=round(height, 3), build=round(float(rng.beta(1.6, 1.6)), 3),
                          sex=sex, arm_angle_deg=round(float(rng.uniform(30.0, 40.0)), 1))


@dataclass(frozen=True)
class Body:
    """A rigged body in its rest (A-) pose, body frame (see module docstring).

    vertices: (V, 3) float64 m; faces: (F, 3) int32 (outward, counter-clockwise);
    joints: (18, 3) m; weights: (V, 18) float32, rows sum to 1, at most 4 non-zero;
    landmarks: extra points (m) the tracker model uses, name -> (3,), each bound to
    the joint named in ``landmark_joint``.
    """

    params: BodyParams
    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    landmarks: dict
    landmark_joint: dict


# ----------------------------------------------------------------------------------
# Skeleton and shape parameters

def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _rot(axis, deg):
    """Rotation matrix (3, 3) about ``axis`` by ``deg`` degrees (right hand)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(_unit(axis) * np.radians(deg)).as_matrix()


#: Children: below CHILD_FROM m the trunk's joint heights (fractions of stature) move
#: toward a child's. Sitting height / stature is about 0.52 in adults and 0.57 at
#: 1.0 m stature (age ~4; Fredriks et al. 2005, Dutch growth references), so the hips
#: drop by up to CHILD_HIP_DROP of stature at 1.0 m; the neck base drops by
#: CHILD_NECK_DROP so the (allometrically larger, ``s ** 0.35``) head keeps a short
#: neck (4 cm at 1.0 m). Linear in stature between 1.5 m and 1.0 m. Arm and leg segment
#: lengths keep the adult fractions (a child's arms are a few per cent shorter: not
#: modelled), and the trunk's widths keep their adult shapes.
CHILD_FROM = 1.5
CHILD_HIP_DROP = 0.05
CHILD_NECK_DROP = 0.045


def _child_heights(H):
    """A map of adult joint-height fractions to this stature's (identity from 1.5 m)."""
    c = float(np.clip((CHILD_FROM - H) / (CHILD_FROM - 1.0), 0.0, 1.0))
    if c == 0.0:
        return lambda f: f
    xs = [0.0, 0.039, 0.507, 0.815, 1.0]
    ys = [0.0, 0.039, 0.507 - CHILD_HIP_DROP * c, 0.815 - CHILD_NECK_DROP * c, 1.0]
    return lambda f: float(np.interp(f, xs, ys))


def _layout(p: BodyParams) -> dict:
    """Joint positions (body frame) and the shape numbers the primitives use."""
    H = p.height
    fem = p.sex == "female"
    b = float(np.clip(p.build, 0.0, 1.0))
    s = H / 1.75                                   # length scale
    rs = s ** 0.6                                  # radius scale (build scales on top)
    limb = (0.84 + 0.38 * b) * rs * (0.93 if fem else 1.0)
    trunk = (0.86 + 0.34 * b) * rs
    belly = (0.80 + 0.65 * b) * rs
    shoulder_w = (0.097 if fem else 0.105) * H
    hip_w = (0.054 if fem else 0.050) * H
    vm = _child_heights(H)

    jt = np.zeros((sk.NUM_JOINTS, 3))
    jt[J["ShoulderCenter"]] = (0.0, vm(0.815) * H, -0.012 * s)
    head_half = np.array([0.076, 0.113, 0.098]) * s ** 0.35 * (0.96 if fem else 1.0)
    jt[J["Head"]] = (0.0, H - head_half[1], 0.004 * s)
    jt[J["Spine"]] = (0.0, vm(0.665) * H, -0.030 * s)
    jt[J["HipCenter"]] = (0.0, vm(0.522) * H, -0.012 * s)
    alpha = np.radians(p.arm_angle_deg)
    for side, sgn in (("Left", 1.0), ("Right", -1.0)):
        sh = np.array([sgn * shoulder_w, vm(0.795) * H, -0.015 * s])
        d1 = _unit([sgn * np.sin(alpha), -np.cos(alpha), 0.06])
        el = sh + 0.186 * H * d1
        d2 = _unit(d1 + np.array([0.0, 0.0, 0.18]) - sgn * np.array([0.05, 0.0, 0.0]))
        wr = el + 0.146 * H * d2
        jt[J["Shoulder" + side]], jt[J["Elbow" + side]], jt[J["Wrist" + side]] = sh, el, wr
        hip = np.array([sgn * hip_w, vm(0.507) * H, 0.0])
        ankle = np.array([sgn * (hip_w + 0.035 * H), 0.039 * H, -0.005 * s])
        leg = ankle - hip
        knee = hip + 0.54 * leg + np.array([0.0, 0.0, 0.008 * s])
        toe_dir = _unit([sgn * np.sin(np.radians(8.0)), 0.0, np.cos(np.radians(8.0))])
        foot = ankle + 0.080 * H * toe_dir
        foot[1] = 0.013 * H
        jt[J["Hip" + side]], jt[J["Knee" + side]] = hip, knee
        jt[J["Ankle" + side]], jt[J["Foot" + side]] = ankle, foot
    return dict(H=H, s=s, fem=fem, build=b, limb=limb, trunk=trunk, belly=belly,
                head_half=head_half, joints=jt, shoulder_w=shoulder_w, hip_w=hip_w, vm=vm)


# ----------------------------------------------------------------------------------
# Signed distance primitives, evaluated on a block of the grid given as broadcastable
# coordinate arrays X (nx,1,1), Y (1,ny,1), Z (1,1,nz). All float32, metres.

def _round_cone(X, Y, Z, a, b, r1, r2):
    """Exact signed distance to a capsule tapering from radius r1 at a to r2 at b."""
    a = np.asarray(a, np.float32)
    ba = np.asarray(b, np.float32) - a
    l2 = float(ba @ ba)
    rr = r1 - r2
    a2 = l2 - rr * rr
    il2 = 1.0 / l2
    px, py, pz = X - a[0], Y - a[1], Z - a[2]
    y = px * ba[0] + py * ba[1] + pz * ba[2]
    z = y - l2
    x2 = (px * l2 - ba[0] * y) ** 2 + (py * l2 - ba[1] * y) ** 2 + (pz * l2 - ba[2] * y) ** 2
    y2 = y * y * l2
    z2 = z * z * l2
    k = np.sign(rr) * rr * rr * x2
    d_mid = (np.sqrt(x2 * a2 * il2) + y * rr) * il2 - r1
    d_b = np.sqrt(x2 + z2) * il2 - r2
    d_a = np.sqrt(x2 + y2) * il2 - r1
    out = np.where(np.sign(z) * a2 * z2 > k, d_b, d_mid)
    return np.where(np.sign(y) * a2 * y2 < k, d_a, out)


def _ellipsoid(X, Y, Z, centre, half, axes=None):
    """Approximate signed distance to an ellipsoid; ``axes`` (3, 3) rows = its axes."""
    c = np.asarray(centre, np.float32)
    px, py, pz = X - c[0], Y - c[1], Z - c[2]
    if axes is not None:
        A = np.asarray(axes, np.float32)
        px, py, pz = (A[i, 0] * px + A[i, 1] * py + A[i, 2] * pz for i in range(3))
    h = np.asarray(half, np.float32)
    k0 = np.sqrt((px / h[0]) ** 2 + (py / h[1]) ** 2 + (pz / h[2]) ** 2)
    k1 = np.sqrt((px / h[0] ** 2) ** 2 + (py / h[1] ** 2) ** 2 + (pz / h[2] ** 2) ** 2)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)


def _smin(a, b, k):
    """Polynomial smooth minimum with blend radius k (m)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _smax(a, b, k):
    return -_smin(-a, -b, k)


class _Field:
    """A signed-distance grid filled primitive by primitive, each only in its box."""

    FAR = np.float32(1.0)

    def __init__(self, lo, hi, voxel):
        self.voxel = voxel
        self.lo = np.floor(np.asarray(lo) / voxel) * voxel - 2 * voxel
        n = np.ceil((np.asarray(hi) - self.lo) / voxel).astype(int) + 3
        self.axes = [(self.lo[i] + voxel * np.arange(n[i])).astype(np.float32) for i in range(3)]
        self.d = np.full(tuple(n), self.FAR, np.float32)

    def add(self, lo, hi, fn, k):
        """Smooth-union ``fn(X, Y, Z)`` into the grid inside the box [lo, hi] (m)."""
        sl = []
        for i in range(3):
            a = int(np.searchsorted(self.axes[i], lo[i] - k - 2 * self.voxel))
            b = int(np.searchsorted(self.axes[i], hi[i] + k + 2 * self.voxel))
            sl.append(slice(max(a, 1), min(b, len(self.axes[i]) - 1)))
        X = self.axes[0][sl[0], None, None]
        Y = self.axes[1][None, sl[1], None]
        Z = self.axes[2][None, None, sl[2]]
        block = self.d[sl[0], sl[1], sl[2]]
        self.d[sl[0], sl[1], sl[2]] = _smin(block, fn(X, Y, Z).astype(np.float32), k)


def _cone(field, a, b, r1, r2, k):
    a, b = np.asarray(a, float), np.asarray(b, float)
    r = max(r1, r2)
    field.add(np.minimum(a, b) - r, np.maximum(a, b) + r,
              lambda X, Y, Z: _round_cone(X, Y, Z, a, b, r1, r2), k)


def _ell(field, c, half, k, axes=None):
    c = np.asarray(c, float)
    r = float(np.max(half))
    field.add(c - r, c + r, lambda X, Y, Z: _ellipsoid(X, Y, Z, c, half, axes), k)


def _torso(L):
    """Torso cross-section table: rows (height/H, half-width, half-depth, z-centre), m."""
    fem, s, t, bel = L["fem"], L["s"], L["trunk"], L["belly"]
    hip = 1.09 if fem else 1.0
    waist = 0.90 if fem else 1.0
    chest = 0.92 if fem else 1.0
    vm = L["vm"]
    rows = [
        (0.455, 0.150 * hip * t, 0.088 * t, -0.006),
        (0.500, 0.176 * hip * t, 0.104 * t, -0.016),
        (0.550, 0.166 * hip * t, 0.098 * bel, -0.004 + 0.012 * (bel - 1)),
        (0.615, 0.146 * waist * t, 0.094 * bel, 0.004 + 0.02 * (bel - 1)),
        (0.690, 0.158 * chest * t, 0.104 * t, 0.004),
        (0.755, 0.168 * chest * t, 0.110 * t, 0.006),
        (0.800, 0.166 * chest * t, 0.094 * t, -0.012),
        (0.832, 0.136 * chest * t, 0.072 * t, -0.018),
    ]
    return np.array([(vm(h), w, d, z * s) for h, w, d, z in rows])


def _torso_sdf(X, Y, Z, table, H, n=2.8):
    from scipy.interpolate import PchipInterpolator

    yy = np.clip(Y[0, :, 0] / H, table[0, 0], table[-1, 0])
    a, b, c = (PchipInterpolator(table[:, 0], table[:, i])(yy).astype(np.float32)[None, :, None]
               for i in (1, 2, 3))
    r = (np.abs(X / a) ** n + np.abs((Z - c) / b) ** n) ** (1.0 / n)
    d = (r - 1.0) * np.minimum(a, b)
    d = _smax(d, np.float32(table[0, 0] * H) - Y, 0.03)
    return _smax(d, Y - np.float32(table[-1, 0] * H), 0.03)


def _hand_frame(L, sgn, wrist, elbow):
    """Unit vectors of a mitten hand: along the fingers, across the palm, palm normal."""
    along = _unit(wrist - elbow)
    fwd = np.array([0.0, 0.0, 1.0])
    across = _unit(fwd - along * (fwd @ along))        # thumb side points forward
    normal = np.cross(along, across)
    return along, across, normal


def _build_field(L, voxel):
    """Fill the implicit body into a grid. Returns the field and the landmark points."""
    H, s, limb, t = L["H"], L["s"], L["limb"], L["trunk"]
    jt = L["joints"]
    lo = np.array([-0.75 * H * 0.5, -0.01, -0.2]) - 0.05
    hi = np.array([0.75 * H * 0.5, H + 0.02, 0.25]) + 0.05
    lo[0] = min(lo[0], jt[:, 0].min() - 0.2)
    hi[0] = max(hi[0], jt[:, 0].max() + 0.2)
    f = _Field(lo, hi, voxel)
    table = _torso(L)
    wmax = float(table[:, 1].max()) + 0.02
    f.add((-wmax, table[0, 0] * H - 0.03, -0.2), (wmax, table[-1, 0] * H + 0.03, 0.2),
          lambda X, Y, Z: _torso_sdf(X, Y, Z, table, H), 0.0)
    sc, head = jt[J["ShoulderCenter"]], jt[J["Head"]]
    hh = L["head_half"]
    neck_r = (0.047 if L["fem"] else 0.055) * limb
    _cone(f, sc + np.array([0, -0.02 * s, -0.004]), head + np.array([0, -0.075 * s, -0.012 * s]),
          neck_r * 1.08, neck_r, 0.025)
    _ell(f, head, hh, 0.02)
    _ell(f, head + np.array([0, -0.062, 0.032]) * s ** 0.35,
         np.array([0.052, 0.045, 0.058]) * s ** 0.35, 0.03)              # jaw and chin
    _ell(f, head + np.array([0, -0.012, 0.094]) * s ** 0.35,
         np.array([0.012, 0.024, 0.016]) * s ** 0.35, 0.012)             # nose
    landmarks, bind = {}, {}
    hip_z = -0.06 * s
    for side, sgn in (("Left", 1.0), ("Right", -1.0)):
        sh, el, wr = (jt[J[n + side]] for n in ("Shoulder", "Elbow", "Wrist"))
        # shoulder girdle, deltoid, upper arm, forearm
        _cone(f, sc + np.array([sgn * 0.03, -0.01, -0.02 * s]), sh + np.array([0, 0.01, 0]),
              0.052 * t, 0.046 * limb, 0.035)
        _ell(f, sh + np.array([sgn * 0.006, 0.0, 0.0]), np.array([0.052, 0.06, 0.056]) * limb, 0.03)
        _cone(f, sh, el, 0.047 * limb, 0.037 * limb, 0.04)
        mid = el + 0.3 * (wr - el)
        _cone(f, el, mid, 0.038 * limb, 0.041 * limb, 0.035)
        _cone(f, mid, wr, 0.041 * limb, 0.026 * limb, 0.02)
        along, across, normal = _hand_frame(L, sgn, wr, el)
        hand_len = 0.108 * H
        hand_w = (0.040 if L["fem"] else 0.044) * s ** 0.8
        _ell(f, wr + 0.47 * hand_len * along, (0.53 * hand_len, hand_w, 0.017 * limb / s ** 0.4 * s),
             0.02, axes=np.stack([along, across, normal]))
        th0 = wr + 0.18 * hand_len * along + 0.6 * hand_w * across
        th1 = th0 + 0.07 * s * _unit(along + 0.9 * across)
        _cone(f, th0, th1, 0.013 * limb, 0.010 * limb, 0.012)
        landmarks["Hand" + side] = wr + 0.42 * hand_len * along
        landmarks["HandTip" + side] = wr + 0.97 * hand_len * along
        landmarks["Thumb" + side] = th1
        for n in ("Hand", "HandTip", "Thumb"):
            bind[n + side] = J["Wrist" + side]
        # glutes, thigh, calf, foot
        hp, kn, an, ft = (jt[J[n + side]] for n in ("Hip", "Knee", "Ankle", "Foot"))
        _ell(f, (sgn * 0.068 * s * t, L["vm"](0.492) * H, hip_z * t), np.array([0.085, 0.095, 0.072]) * t, 0.04)
        _cone(f, hp + np.array([sgn * 0.004, 0.02, 0.0]), kn, 0.083 * limb, 0.053 * limb, 0.04)
        calf = kn + 0.32 * (an - kn) + np.array([0, 0, -0.012 * s])
        _cone(f, kn, calf, 0.050 * limb, 0.057 * limb, 0.05)
        _cone(f, calf, an, 0.057 * limb, 0.032 * limb, 0.03)
        toe_dir = _unit(ft - an - np.array([0, ft[1] - an[1], 0]))
        heel = an + np.array([0, -0.012 * s, 0]) - 0.045 * s * toe_dir
        heel[1] = 0.033 * s
        _cone(f, an, heel, 0.034 * s, 0.031 * s, 0.02)
        fore = ft - 0.02 * s * toe_dir
        side_dir = np.cross(np.array([0.0, 1.0, 0.0]), toe_dir)
        _ell(f, 0.5 * (heel + fore) + np.array([0, 0.003, 0]),
             (0.085 * s, 0.028 * s, 0.036 * s), 0.025,
             axes=np.stack([toe_dir, [0.0, 1.0, 0.0], side_dir]))
        _ell(f, fore + np.array([0, 0.003 * s, 0]), (0.062 * s, 0.024 * s, 0.046 * s ** 0.8), 0.02,
             axes=np.stack([toe_dir, [0.0, 1.0, 0.0], side_dir]))
    if L["fem"]:
        for sgn in (1.0, -1.0):
            _ell(f, (sgn * 0.082 * s, L["vm"](0.722) * L["H"], 0.064 * s * t),
                 np.array([0.068, 0.062, 0.055]) * (0.8 + 0.4 * L["build"]) * s ** 0.6, 0.04)
    if L["build"] > 0.4:                                                # belly
        g = (L["build"] - 0.4) / 0.6
        _ell(f, (0.0, L["vm"](0.605) * H, (0.02 + 0.03 * g) * s),
             np.array([0.13, 0.11, 0.07 + 0.04 * g]) * s, 0.05)
    # flat soles 1 mm above the floor
    ny = int(np.searchsorted(f.axes[1], 0.06 * H))
    Y = f.axes[1][None, :ny, None]
    f.d[:, :ny, :] = np.maximum(f.d[:, :ny, :], np.float32(0.001) - Y)
    return f, landmarks, bind


# ----------------------------------------------------------------------------------
# Mesh, weights

def _polygonize(field, target_vertices):
    """Marching cubes, then quadric decimation. Returns (V, 3) float64 and (F, 3) int32."""
    import open3d as o3d
    from skimage.measure import marching_cubes

    v = field.voxel
    verts, faces, _, _ = marching_cubes(field.d, level=0.0, spacing=(v, v, v),
                                        allow_degenerate=False)
    verts = verts.astype(np.float64) + field.lo
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts),
                                     o3d.utility.Vector3iVector(faces.astype(np.int32)))
    mesh.remove_duplicated_vertices()
    mesh.remove_degenerate_triangles()
    mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=2 * target_vertices)
    mesh.remove_degenerate_triangles()
    mesh.remove_unreferenced_vertices()
    # keep the largest connected component (there should be only one)
    clusters, counts, _ = mesh.cluster_connected_triangles()
    clusters = np.asarray(clusters)
    if len(counts) > 1:
        mesh.remove_triangles_by_mask(clusters != int(np.argmax(counts)))
        mesh.remove_unreferenced_vertices()
    V = np.asarray(mesh.vertices).copy()
    F = np.asarray(mesh.triangles).astype(np.int32).copy()
    # outward orientation: positive signed volume
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    if vol < 0:
        F = F[:, ::-1].copy()
    return V, F


def _segments(joints, landmarks):
    """Bone segments per joint for the weights: list of (joint index, a (3,), b (3,))."""
    jt = joints
    segs = []
    for j in range(sk.NUM_JOINTS):
        for c in sk.CHILDREN[j]:
            segs.append((j, jt[j], jt[c]))
    up = np.array([0.0, 1.0, 0.0])
    segs.append((J["Head"], jt[J["Head"]], jt[J["Head"]] + 0.09 * up))
    segs.append((J["HipCenter"], jt[J["HipCenter"]], jt[J["HipCenter"]] - 0.06 * up))
    for side in ("Left", "Right"):
        segs.append((J["Wrist" + side], jt[J["Wrist" + side]], landmarks["HandTip" + side]))
        an, ft = jt[J["Ankle" + side]], jt[J["Foot" + side]]
        segs.append((J["Foot" + side], ft, ft + 0.5 * (ft - an) * np.array([1, 0, 1])))
        segs.append((J["Ankle" + side], an, an - 0.35 * (ft - an) * np.array([1, 0, 1])))
    return segs


def _seg_dist(P, a, b):
    ab = b - a
    t = np.clip(((P - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * ab), axis=1)


def skinning_weights(vertices, joints, landmarks, power=6.0, max_influences=4):
    """The generator's weights: inverse distance^power to each joint's bone segments.

    Only the nearest bone and its skeleton neighbours (parent, children, siblings)
    may influence a vertex; at most ``max_influences`` per vertex, rows sum to 1.
    vertices (V, 3), joints (18, 3) m. Returns (V, 18) float32.
    """
    P = np.asarray(vertices, np.float64)
    dist = np.full((len(P), sk.NUM_JOINTS), np.inf)
    for j, a, b in _segments(joints, landmarks):
        dist[:, j] = np.minimum(dist[:, j], _seg_dist(P, a, b))
    adj = np.eye(sk.NUM_JOINTS, dtype=bool)
    for j, p in enumerate(sk.PARENTS):
        if p >= 0:
            adj[j, p] = adj[p, j] = True
            for c in sk.CHILDREN[p]:
                adj[j, c] = True
    nearest = np.argmin(dist, axis=1)
    w = np.where(adj[nearest], np.maximum(dist, 1e-4) ** -power, 0.0)
    if max_influences < sk.NUM_JOINTS:
        cut = np.partition(w, -max_influences, axis=1)[:, -max_influences][:, None]
        w = np.where(w >= cut, w, 0.0)
    w /= w.sum(axis=1, keepdims=True)
    w[w < 1e-3] = 0.0
    w /= w.sum(axis=1, keepdims=True)
    return w.astype(np.float32)


def make_body(params: BodyParams, voxel: float = 0.006, target_vertices: int = 20000) -> Body:
    """Build the rest-pose body of ``params`` (body frame, metres). Deterministic."""
    L = _layout(params)
    field, landmarks, bind = _build_field(L, voxel)
    V, F = _polygonize(field, target_vertices)
    W = skinning_weights(V, L["joints"], landmarks)
    return Body(params=params, vertices=V, faces=F, joints=L["joints"].copy(), weights=W,
                landmarks=landmarks, landmark_joint=bind)


def linear_blend_skin(vertices, weights, rest_joints, pose: sk.Pose):
    """LBS: posed (V, 3) m from rest vertices (V, 3), weights (V, 18), rest joints (18, 3)."""
    R, T = sk.skinning_transforms(rest_joints, pose)
    W = np.asarray(weights, np.float64)
    M = np.einsum("vj,jab->vab", W, R)                      # blended rotations (V, 3, 3)
    return np.einsum("vab,vb->va", M, np.asarray(vertices, np.float64)) + W @ T
