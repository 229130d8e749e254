"""Skeleton embedding: the 18 rig joints placed inside the complete body mesh.

Limb joints lie on the limb's axis, the trace of its cross-section centres ("joint
contours", paper 2.2: a plane across the limb cuts the surface in a closed loop, whose
area centroid is the axis). Where along the axis a joint lies, and where the trunk's
joints lie in its depth, is read from robust, topology-free landmarks (sole, crotch,
head top, the calf and thigh in the leg's side profile, the arm's finger tip, wrist
narrowing and armpit, the feet's outline, the trunk's back and front on the midline)
in normalised units, with coefficients fitted by least squares to the anatomical joint
centres of real bodies (the body library; see CALIBRATION). The tracker skeleton, when
there is one, only orients the body and labels its limbs (which side is left, which way
is forward), and stands in for an arm the mesh cannot follow: tracker positions are
biased (hips high and wide) and sometimes grossly wrong, so they never set a joint.
Its disagreement with the embedded joints is reported per joint.

Everything is computed in a body frame (x the subject's left, y up from the sole,
z forward, metres) found from the mesh, and mapped back to the mesh's frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import skeleton as sk
from .errors import DepthPoseError
from .geometry import Contour, cross_sections, face_bounds, line_hits

J = sk.JOINT_INDEX


# ----------------------------------------------------------------------------------
# Cross-sections and line hits (core/geometry.py) of one mesh


class _Mesh:
    """A mesh with its face bounds, for many cuts and line hits."""

    def __init__(self, v: np.ndarray, f: np.ndarray):
        self.v, self.f = v, f
        self.bounds = face_bounds(v, f)

    def cut(self, origin, normal) -> list[Contour]:
        return cross_sections(self.v, self.f, origin, normal, bounds=self.bounds)

    def hits(self, point, direction) -> np.ndarray:
        return line_hits(self.v, self.f, point, direction)


def _nearest_contour(contours: list[Contour], point: np.ndarray, max_dist: float) -> Contour | None:
    """The loop whose centroid is nearest ``point`` (3,) m, if within ``max_dist`` m."""
    if not contours:
        return None
    d = [np.linalg.norm(c.centroid - point) for c in contours]
    k = int(np.argmin(d))
    return contours[k] if d[k] <= max_dist else None


def _fit_line(points: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares line through points (N, 3): (centre (3,), unit direction (3,))."""
    w = np.ones(len(points)) if weights is None else np.asarray(weights, float)
    c = (points * w[:, None]).sum(0) / w.sum()
    q = (points - c) * np.sqrt(w)[:, None]
    return c, np.linalg.svd(q, full_matrices=False)[2][0]


def _line_at(centre: np.ndarray, direction: np.ndarray, axis: int, value: float) -> np.ndarray:
    """Point of the line (centre, direction) whose coordinate ``axis`` equals ``value``."""
    return centre + direction * (value - centre[axis]) / direction[axis]


@dataclass(frozen=True)
class _Trace:
    """Cross-sections along a limb: parameters t (N,) m from the extremity, centroids
    (N, 3), radii (N,), perimeters (N,), plane normals (N, 3)."""

    t: np.ndarray
    centroids: np.ndarray
    radii: np.ndarray
    perimeters: np.ndarray
    normals: np.ndarray


def _trace_limb(m: "_Mesh", tip: np.ndarray, toward: np.ndarray,
                step: float, max_area: float, max_jump: float, skip: float = 0.0) -> _Trace:
    """Walk from an extremity ``tip`` (3,) toward ``toward`` (3,), cutting the limb
    across its current direction every ``step`` m, until the loop merges with the trunk
    (area over ``max_area`` m^2) or jumps more than ``max_jump`` m from the last one.
    ``skip`` m: start that far from the tip (past a hand the cuts cannot read); the
    parameters t stay measured from the tip."""
    direction = (toward - tip) / np.linalg.norm(toward - tip)
    length = float(np.linalg.norm(toward - tip))
    ts, cs, rs, ps, ns = [], [], [], [], []
    centre = tip + (skip + step) * direction
    t = skip + step
    while t < length:
        c = _nearest_contour(m.cut(centre, direction), centre, max_jump)
        if c is None or c.area > max_area:
            break
        ts.append(t), cs.append(c.centroid), rs.append(c.radius), ps.append(c.perimeter)
        ns.append(direction.copy())
        if len(cs) >= 4:  # follow the limb: direction of the last few centroids
            d = cs[-1] - cs[-4]
            d /= np.linalg.norm(d)
            direction = 0.5 * direction + 0.5 * d
            direction /= np.linalg.norm(direction)
        centre = c.centroid + step * direction
        t += step
    return _Trace(np.array(ts), np.array(cs).reshape(-1, 3), np.array(rs), np.array(ps),
                  np.array(ns).reshape(-1, 3))


# ----------------------------------------------------------------------------------
# Body frame


def _unit(d, name: str) -> np.ndarray:
    d = np.asarray(d, dtype=np.float64).reshape(3)
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n < 1e-9:
        raise DepthPoseError(f"the {name} direction {d.tolist()} is not a direction; pass a "
                             "non-zero vector such as +z or -y")
    return d / n


@dataclass(frozen=True)
class BodyFrame:
    """Rigid map from the mesh's frame to the body frame: ``p_body = (p - origin) @ axes.T``.

    axes (3, 3): rows are the subject's left, up and forward as unit vectors in the
    mesh's frame; origin (3,) m: on the sole plane, below the trunk's centre.
    """

    axes: np.ndarray
    origin: np.ndarray

    def to_body(self, p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, float) - self.origin) @ self.axes.T

    def from_body(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(q, float) @ self.axes + self.origin


def _tracker_axes(tracker: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Robust up and left directions from a tracker skeleton (18, 3), or None."""
    if tracker is None:
        return None, None

    def votes(pairs):
        ds = [tracker[J[a]] - tracker[J[b]] for a, b in pairs
              if np.all(np.isfinite(tracker[J[a]])) and np.all(np.isfinite(tracker[J[b]]))]
        if not ds:
            return None
        ds = np.array([d / max(np.linalg.norm(d), 1e-9) for d in ds])
        return np.median(ds, axis=0)

    up = votes([("Head", "HipCenter"), ("ShoulderCenter", "HipCenter"), ("Head", "AnkleLeft"),
                ("Head", "AnkleRight"), ("ShoulderCenter", "KneeLeft"),
                ("ShoulderCenter", "KneeRight")])
    left = votes([(a + "Left", a + "Right") for a in ("Shoulder", "Elbow", "Wrist", "Hip",
                                                       "Knee", "Ankle")])
    return up, left


def body_frame(vertices: np.ndarray, faces: np.ndarray, tracker: np.ndarray | None = None,
               camera_up: np.ndarray = np.array([0.0, -1.0, 0.0]),
               up: np.ndarray | None = None,
               front: np.ndarray | None = None) -> tuple[BodyFrame, list[str]]:
    """The subject's body frame from the mesh (standing, arms away from the body).

    Up is the mesh's principal axis and left-right its second one (the shoulders and
    arms); the signs come from the tracker (median over several joint pairs, so one bad
    limb cannot flip them) or, without one, from ``camera_up`` (OpenCV: -y) and the feet,
    whose toes point forward. ``up`` / ``front`` (3,) unit vectors in the mesh's frame
    (the subject's head direction; the direction the subject faces), when given,
    replace the inference. vertices (V, 3) m. Returns the frame and notes.
    """
    v = np.asarray(vertices, dtype=np.float64)
    notes = []
    # principal axes of the surface (area-weighted, so uneven tessellation cannot tilt them)
    fc = np.asarray(faces, dtype=np.int64)
    tri = v[fc]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    mid = tri.mean(axis=1)
    centre = (mid * area[:, None]).sum(0) / area.sum()
    _, _, vt = np.linalg.svd((mid - centre) * np.sqrt(area)[:, None], full_matrices=False)
    t_up, t_left = _tracker_axes(tracker)
    given_up = up is not None
    if given_up:
        up = _unit(up, "up")
    else:
        up = vt[0]
        ref_up = t_up if t_up is not None else camera_up
        if up @ ref_up < 0:
            up = -up
    if front is not None:
        forward = _unit(front, "front")
        forward = forward - up * (forward @ up)
        if np.linalg.norm(forward) < 0.5:
            raise DepthPoseError("the given front direction is (nearly) parallel to up; "
                                 "pass the direction the subject faces, across up")
        forward /= np.linalg.norm(forward)
        lateral = np.cross(up, forward)
    else:
        # second principal axis across up (the first one, unless up was given along it)
        lateral = vt[1] if not given_up or abs(vt[0] @ up) > 0.7 else vt[0]
        lateral = lateral - up * (lateral @ up)
        lateral /= np.linalg.norm(lateral)
        forward = np.cross(lateral, up)                   # if lateral is the subject's left
        # the feet decide which way is forward: toes are ahead of the shins
        h = v @ up
        lo, height = h.min(), np.ptp(h)
        foot = v[h < lo + FACING_FOOT_BAND * height]
        shin = v[(h > lo + FACING_SHIN_BAND[0] * height) & (h < lo + FACING_SHIN_BAND[1] * height)]
        feet_say = np.sign((foot.mean(0) - shin.mean(0)) @ forward)
        if t_left is not None:
            tracker_says = np.sign(t_left @ lateral)
            if tracker_says != feet_say:
                notes.append("the tracker's left/right disagrees with the feet's direction; "
                             "trusting the feet (is the tracker skeleton mirrored?)")
        if feet_say < 0:
            lateral, forward = -lateral, -forward
    axes = np.stack((lateral, up, forward))
    frame = BodyFrame(axes, centre)
    q = frame.to_body(v)
    height = np.ptp(q[:, 1])
    # origin: sole plane, below the trunk's centre (centroid of the slice TRUNK_CUT_HEIGHT up)
    y0 = q[:, 1].min()
    trunk = [c for c in cross_sections(q, faces,
                                       np.array([0.0, y0 + TRUNK_CUT_HEIGHT * height, 0.0]),
                                       np.array([0.0, 1.0, 0.0]))]
    if not trunk:
        raise DepthPoseError(f"the body mesh has no closed cross-section at "
                             f"{TRUNK_CUT_HEIGHT:g} of its height (the trunk); is it a "
                             "closed (watertight) body?")
    c = max(trunk, key=lambda k: k.area).centroid
    origin = frame.from_body(np.array([c[0], y0, c[2]]))
    return BodyFrame(axes, origin), notes


# ----------------------------------------------------------------------------------
# Embedding
#
# Two steps. _measure() reads topology-free landmarks and profiles off the mesh in the
# body frame (horizontal cross-sections of legs and trunk, the midline's back and front,
# the crotch, the neck, the head's extent, the feet's outline, each arm's cross-section
# trace and where its axis leaves the shoulder). _place() puts every joint relative to
# those landmarks with a few normalised coefficients (a fraction of a segment, of the
# local depth or width, of a limb's radius). The coefficients were fitted by least
# squares over real anatomy (see CALIBRATION); fit_calibration() refits them.

#: Drillis-Contini (1966) proportions (fractions of body height) where the mesh gives
#: no cue: the ankle's height for the cuts that read the legs before any joint is
#: placed, and the hand's length when the wrist shows no narrowing.
ANKLE_HEIGHT = 0.039          # sole to ankle joint centre
HAND = 0.108                  # wrist to finger tip

#: Heights (fractions of H) of the cuts that read the feet: the foot's outline at the
#: height of the metatarsal heads (~2 cm for a 1.75 m adult), and the shank's axis band.
BALL_HEIGHT = 0.013
SHANK_BAND = (0.06, 0.13)

#: Crotch rays reach this far (fraction of H) in front of the legs' mid-depth. On the
#: eight library bodies the first hit there is within 2 mm of, or below, the one at
#: mid-depth; on a synthetic turntable reconstruction of dev_f_curvy (Poisson webbing
#: between the thighs) mid-depth was 32 mm low and 0.03 H in front 2 mm low.
CROTCH_FRONT = 0.03

#: Knee cue's stand-in when a leg shows no calf: its typical place in the library (the
#: median over the six calibration bodies of the S cue's fraction of ankle -> crotch).
KNEE_S_FALLBACK = 0.595

#: Reference stature (m) for the allometric terms (about the adult mean of Drillis-Contini).
REF_HEIGHT = 1.75

# ---- search bands of the measurements: where on the body each landmark is looked for,
# in fractions of the body's height H (or of a segment), named after what they must
# contain. Drillis-Contini heights for reference: ankle 0.039, knee 0.285, hip joint
# 0.530, chest 0.720, shoulder 0.818, chin 0.870 H; hand 0.108 H. The bands are wide
# enough for the library's bodies; none was fitted (the fitted numbers are CALIBRATION).

#: Which way the toes point (body_frame): the foot is the mesh below FACING_FOOT_BAND H
#: (under the ankle), the shin the slice FACING_SHIN_BAND H (above the ankle's bulge,
#: far below the knee); the toes lie ahead of the shin.
FACING_FOOT_BAND = 0.03
FACING_SHIN_BAND = (0.08, 0.12)
#: The cut through the trunk that centres the body frame: between the hip joint and the
#: chest, where the arms of the standard pose are away from the trunk.
TRUNK_CUT_HEIGHT = 0.6
#: Horizontal cuts read the legs and the trunk from just above the sole to just below
#: the head top (start, stop, step; 0.005 H is 9 mm for a 1.75 m body).
PROFILE_CUTS = (0.02, 0.995, 0.005)
#: The legs are read below LEG_TOP H (the crotch lies below the hip joint), from loops
#: larger than LEG_MIN_AREA m^2 (a disc of 8 mm radius: smaller ones are mesh folds),
#: and must be separate over at least LEG_MIN_CUTS cuts (0.1 H) each.
LEG_TOP = 0.5
LEG_MIN_AREA = 2e-4
LEG_MIN_CUTS = 20
#: The crotch is the first surface the vertical rays between the legs meet above
#: CROTCH_MIN_HEIGHT H (above the knees, so not the inner surface of a knee).
CROTCH_MIN_HEIGHT = 0.35
#: A trunk cut that no loop spans takes the loop nearest the midline within
#: TRUNK_SEARCH H; the midline's back and front are the loop's points within
#: MIDLINE_BAND H (1 cm) of x = 0.
TRUNK_SEARCH = 0.1
MIDLINE_BAND = 0.006
#: The neck is the thinnest trunk loop within NECK_BAND H (from below the shoulders to
#: above the chin).
NECK_BAND = (0.80, 0.93)
#: The head's depth is read from the vertices above the neck by HEAD_ABOVE_NECK of the
#: neck-to-top distance (above the jaw) and within HEAD_HALF_WIDTH H of the midline.
HEAD_ABOVE_NECK = 0.35
HEAD_HALF_WIDTH = 0.1
#: The knee cue (_knee_cue), in fractions of ankle -> crotch: the calf's furthest-back
#: point within KNEE_CALF_BAND, the thigh's furthest-forward point below KNEE_THIGH_TOP
#: (the buttock's fold lies above it).
KNEE_CALF_BAND = (0.2, 0.6)
KNEE_THIGH_TOP = 0.92
#: The foot's outline is the cut's loop nearest the ankle within FOOT_SEARCH H.
FOOT_SEARCH = 0.25
#: The arm trace (_arm_trace) walks from the finger tip toward a point ARM_TOWARD H
#: (sideways, up) in the body frame, about the shoulder, cutting every ARM_TRACE_STEP H;
#: it stops where a loop grows beyond ARM_MAX_AREA H^2 (0.046 m^2 at 1.75 m, a disc of
#: 12 cm radius: the trunk, never an arm) or jumps more than ARM_MAX_JUMP H (5 cm).
ARM_TOWARD = (0.10, 0.80)
ARM_TRACE_STEP = 0.004
ARM_MAX_AREA = 0.015
ARM_MAX_JUMP = 0.03
#: The upper arm's axis is fitted to the trace's last UPPER_ARM_BAND H (from, to before
#: its end; else its last UPPER_ARM_FALLBACK share) and the wrist is the narrowest loop
#: WRIST_BAND H from the finger tip (around the hand's 0.108 H).
UPPER_ARM_BAND = (0.10, 0.01)
UPPER_ARM_FALLBACK = 0.6
WRIST_BAND = (0.07, 0.14)
#: A tracker joint farther (m) than this from the embedded one is named in the notes:
#: beyond a Kinect v2 tracker's usual error (up to 10 cm at the ankles, Wang et al.
#: 2015, as CleanSettings.skeleton_trim), so worth a look.
TRACKER_FAR = 0.10
#: A tracker joint standing in for an arm is moved to the centre of the arm's
#: cross-section within ARM_SNAP H (an arm's radius, with the tracker's error).
ARM_SNAP = 0.06

#: The placement coefficients, fitted by least squares (scipy least_squares, plain
#: then soft-L1 with a 10 mm scale, all 18 joints x 3 axes in the body frame) over the
#: standard-pose meshes of the six calibration bodies of the body library
#: (dev_f_curvy, dev_f_petite, dev_f_tall_thin, dev_m_lanky, dev_m_short_heavy,
#: dev_m_tall_athletic; joint centres from anny's skeleton, /work/shared/bodies/README.md),
#: with dev_teen and dev_m_elder held out. Refit: bench/bench_embed.py --calibrate.
#: Fit of 2026-12-15. Held out (mm, mean/max): dev_teen 9.6/19.0, dev_m_elder 12.4/30.2;
#: leave-one-body-out over all eight (refit on seven): mean 9.3-14.2, max 18.2-38.4.
#: Names: *_Y heights, *_Z depths (0 at the back, 1 at the front of the local loop),
#: *_X widths (fraction of the half-width), *_T positions along the arm (fraction of the
#: arm's length from the finger tip to where its axis leaves the shoulder), SH_* in
#: upper-arm radii.
CALIBRATION = {
    "ANKLE_Y": 0.0447,     # ankle above the sole, fraction of H (D-C: 0.039)
    "ANKLE_FWD": -0.0040,  # ankle ahead of the shank axis, fraction of foot length
    "FOOT_Y": 0.0163,      # metatarsal heads above the sole, fraction of H
    "FOOT_ALONG": 0.7742,  # metatarsal heads from the heel, fraction of foot length
    "FOOT_MED": -0.0106,   # ... toward the midline of the foot's outline, fraction of width
    "HIP_Y": 0.1324,       # hip joints' height: this fraction of H ...
    "HIP_C": 0.8288,       # ... plus this fraction of the crotch's height
    "HIP_X": 0.6139,       # hip joints from the pelvis centre, fraction of its half-width
    "HIP_Z": 0.4430,       # hip joints in the pelvis loop's depth
    "KNEE_Y": 0.2350,      # knee above the ankle: this fraction of ankle -> crotch for a
                           # REF_HEIGHT body ...
    "KNEE_YH": -0.3090,    # ... changed by this per unit of H / REF_HEIGHT - 1 (allometry:
                           # in the library, short bodies have relatively short thighs) ...
    "KNEE_S": 0.5784,      # ... plus this fraction of ankle -> the leg's sagittal S cue
    "KNEE_DZ": 0.0671,     # knee ahead of the leg's centroid, leg radii
    "HC_Y": 0.2239,        # HipCenter's height: this fraction of H ...
    "HC_C": 0.6532,        # ... plus this fraction of the crotch's height
    "HC_Z": 0.4697,        # HipCenter in the pelvis loop's depth
    "SC_Y": 0.6358,        # ShoulderCenter's height: this fraction of H ...
    "SC_C": 0.4545,        # ... plus this fraction of the crotch's height
    "SC_Z": 0.3610,        # ShoulderCenter in the midline's depth there
    "SP_Y": 0.4725,        # Spine's height: this fraction of H ...
    "SP_C": 0.4141,        # ... plus this fraction of the crotch's height
    "SP_Z": 0.2294,        # Spine in the midline's depth there
    "HEAD_Y": 0.0687,      # Head below the head top, fraction of H
    "HEAD_Z": 0.5065,      # Head in the head's depth
    "WR_T": 0.5669,        # wrist from the finger tip: fraction of the arm's length
    "WR_TH": -0.1505,      # ... plus this fraction of H
    "EL_TN": 0.3177,       # elbow from the finger tip: this many times the narrowest
                           # loop's distance (the wrist's narrowing) ...
    "EL_TE": 0.5609,       # ... plus this fraction of the arm's trace (tip -> armpit)
    "SH_TE": 0.7829,       # shoulder from the finger tip: this fraction of the trace ...
    "SH_TH": 0.1104,       # ... plus this fraction of H, along the upper arm's axis
    "SH_UP": -0.1920,      # shoulder above the axis (across it, toward up), upper-arm radii
    "SH_FWD": 0.3982,      # shoulder ahead of the axis, upper-arm radii
}


@dataclass(frozen=True)
class EmbedResult:
    """joints (18, 3) m in the mesh's frame; frame: the body frame used; report: per
    joint which cue placed it; tracker_error_m (18,) distance of the tracker's joint to
    the embedded one (NaN without a tracker); notes: warnings for the user."""

    joints: np.ndarray
    frame: BodyFrame
    report: dict = field(default_factory=dict)
    tracker_error_m: np.ndarray | None = None
    notes: tuple[str, ...] = ()


def _horizontal(m, y):
    return m.cut(np.array([0.0, y, 0.0]), np.array([0.0, 1.0, 0.0]))


@dataclass
class _Measures:
    """What _measure reads off a body (body frame, metres).

    H height; crotch height; ys (N,) heights of the horizontal cuts; trunk (N, 7): per
    cut the loop around the midline: area, centroid x, z, x min, x max, z min, z max
    (NaN where none); mid (N, 2): back and front z of that loop on the midline (|x| <
    1 cm); legs {+1/-1: (K, 4) y, radius, centroid x, z} (left +1, right -1); neck_y;
    head_z (2,) back and front of the head above the chin; shank {s: (centre, dir)};
    foot {s: (heel (2,) xz, axis (2,), length, width)}; arm {s: dict or None};
    tracker_arm {s: joints} for an arm the mesh cannot follow; knee_s {s: height m} of
    the leg's sagittal S (see _knee_cue).
    """

    H: float
    crotch: float
    ys: np.ndarray
    trunk: np.ndarray
    mid: np.ndarray
    legs: dict
    neck_y: float
    head_z: np.ndarray
    shank: dict
    foot: dict
    arm: dict
    tracker_arm: dict
    knee_s: dict


def _loop_row(c: Contour | None, band: float) -> list[float]:
    if c is None:
        return [np.nan] * 9
    p = c.points
    # the loop's back and front where it crosses the midline, each from its own half of the
    # loop (behind / in front of the centroid): on a symmetric mesh a cut can leave one
    # half without a segment midpoint within the band, which must not make back = front
    behind = p[:, 2] < c.centroid[2]
    back = _midline_z(p[behind], band, np.min)
    front = _midline_z(p[~behind], band, np.max)
    return [c.area, c.centroid[0], c.centroid[2], p[:, 0].min(), p[:, 0].max(),
            p[:, 2].min(), p[:, 2].max(), back, front]


def _midline_z(points: np.ndarray, band: float, pick) -> float:
    """z (m) where one half of a loop (points (K, 3)) crosses x = 0: ``pick`` (min or max)
    of the points within ``band`` of the midline, else the mean of the two nearest it."""
    if not len(points):
        return np.nan
    near = points[np.abs(points[:, 0]) < band]
    if len(near):
        return float(pick(near[:, 2]))
    return float(points[np.argsort(np.abs(points[:, 0]))[:2], 2].mean())


def _measure(m: "_Mesh", H: float, notes: list, report: dict,
             tracker: np.ndarray | None) -> _Measures:
    """Landmarks and profiles of the body in the body frame (see _Measures)."""
    ys = np.arange(*PROFILE_CUTS) * H
    cuts = [_horizontal(m, y) for y in ys]
    # legs: below the crotch, the loop on each side nearest the midline
    prof = {+1: [], -1: []}
    for y, cs in zip(ys, cuts):
        if y > LEG_TOP * H:
            break
        cs = [c for c in cs if c.area > LEG_MIN_AREA]
        for s in (+1, -1):
            mine = [c for c in cs if s * c.centroid[0] > 0]
            if not mine:
                continue
            c = min(mine, key=lambda c: abs(c.centroid[0]))
            if c.points[:, 0].min() < 0 < c.points[:, 0].max():   # legs merged
                continue
            prof[s].append((y, c.radius, c.centroid[0], c.centroid[2]))
    prof = {s: np.array(p).reshape(-1, 4) for s, p in prof.items()}
    if min(len(prof[1]), len(prof[-1])) < LEG_MIN_CUTS:
        raise DepthPoseError("could not find two separate legs in the body mesh; the rig "
                             "needs the standard pose (standing, feet apart)")
    # crotch: the first surface above the knees on the midline between the legs, the
    # highest of vertical rays from the legs' mid-depth to CROTCH_FRONT H in front of it
    # (a reconstruction webs the narrow gap between the thighs at mid-depth; a little
    # in front the gap is open, and on a true body the crotch there is no higher)
    zmid = 0.5 * (np.median(prof[1][:, 3]) + np.median(prof[-1][:, 3]))
    firsts = []
    for dz in np.linspace(0.0, CROTCH_FRONT, 4) * H:
        hits = m.hits(np.array([0.0, 0.0, zmid + dz]), np.array([0.0, 1.0, 0.0]))
        hits = hits[hits > CROTCH_MIN_HEIGHT * H]
        if len(hits):
            firsts.append(float(hits[0]))
    sep_top = min(prof[1][:, 0].max(), prof[-1][:, 0].max())
    crotch = max(firsts) if firsts else sep_top
    if not firsts:
        notes.append("no surface found between the legs; crotch at the legs' merging")
    report["crotch_height_m"] = crotch
    # trunk: above the crotch, the loop spanning the midline (else the nearest to it)
    rows = []
    for y, cs in zip(ys, cuts):
        span = [c for c in cs if c.points[:, 0].min() < 0 < c.points[:, 0].max()]
        if span:
            c = min(span, key=lambda c: abs(c.centroid[0]) + abs(c.centroid[2] - zmid))
        else:
            c = _nearest_contour(cs, np.array([0.0, y, zmid]), TRUNK_SEARCH * H) \
                if y > crotch else None
        rows.append(_loop_row(c if y > crotch else None, MIDLINE_BAND * H))
    rows = np.array(rows)
    trunk, mid = rows[:, :7], rows[:, 7:9]
    # neck: the thinnest trunk loop between the shoulders and the head
    band = np.nonzero((ys > NECK_BAND[0] * H) & (ys < NECK_BAND[1] * H)
                      & np.isfinite(trunk[:, 0]))[0]
    if not len(band):
        raise DepthPoseError("could not find the neck in the body mesh; is the head whole?")
    neck_y = float(ys[band[np.argmin(trunk[band, 0])]])
    head = m.v[(m.v[:, 1] > neck_y + HEAD_ABOVE_NECK * (H - neck_y))
               & (np.abs(m.v[:, 0]) < HEAD_HALF_WIDTH * H)]
    head_z = np.array([head[:, 2].min(), head[:, 2].max()])
    shank, foot = {}, {}
    for s in (+1, -1):
        p = prof[s]
        sel = (p[:, 0] > SHANK_BAND[0] * H) & (p[:, 0] < SHANK_BAND[1] * H)
        cen = np.column_stack((p[:, 2], p[:, 0], p[:, 3]))
        shank[s] = _fit_line(cen[sel])
        foot[s] = _foot_outline(m, H, _line_at(*shank[s], 1, ANKLE_HEIGHT * H))
    arm, tracker_arm = {}, {}
    for s, side in ((+1, "Left"), (-1, "Right")):
        arm[s] = _arm_trace(m, H, s)
        if arm[s] is None:
            fallback = _arm_from_tracker(m, H, tracker, side)
            if fallback is None:
                raise DepthPoseError(
                    f"could not follow the {side.lower()} arm in the body mesh; the rig "
                    "needs the arms away from the body (A- or T-pose), or a tracker skeleton")
            tracker_arm[s] = fallback
            notes.append(f"the {side.lower()} arm could not be followed in the mesh; "
                         "its joints come from the tracker (check them)")
    knee_s = {}
    for s in (+1, -1):
        knee_s[s] = _knee_cue(prof[s], ANKLE_HEIGHT * H, crotch)
        if knee_s[s] is None:
            knee_s[s] = ANKLE_HEIGHT * H + KNEE_S_FALLBACK * (crotch - ANKLE_HEIGHT * H)
            notes.append("no calf in the leg's profile (a loose garment?); the knee "
                         "placed by ratio")
    return _Measures(H, crotch, ys, trunk, mid, prof, neck_y, head_z, shank, foot, arm,
                     tracker_arm, knee_s)


def _knee_cue(p: np.ndarray, ankle_y: float, crotch: float) -> float | None:
    """The leg's sagittal S: seen from the side, the leg's centroid is furthest back at
    the calf and furthest forward at the top of the thigh, and swings forward across the
    knee. Returns the height (m) where the centroid's depth crosses halfway between the
    two, or None without a calf. p (K, 4): y, radius, centroid x, z (sorted by y)."""
    y = p[:, 0]
    z = np.convolve(np.pad(p[:, 3], 2, mode="edge"), np.ones(5) / 5, mode="valid")
    u = (y - ankle_y) / (crotch - ankle_y)
    calf = np.nonzero((u > KNEE_CALF_BAND[0]) & (u < KNEE_CALF_BAND[1]))[0]
    if len(calf) < 5:
        return None
    k0 = calf[np.argmin(z[calf])]
    thigh = np.nonzero((y > y[k0]) & (u < KNEE_THIGH_TOP))[0]
    if len(thigh) < 5:
        return None
    k1 = thigh[np.argmax(z[thigh])]
    half = 0.5 * (z[k0] + z[k1])
    seg = np.arange(k0, k1 + 1)
    above = np.nonzero(z[seg] >= half)[0]
    if z[k1] - z[k0] < 0.002 or not len(above) or above[0] == 0:
        return None
    k = seg[above[0]]
    return float(np.interp(half, [z[k - 1], z[k]], [y[k - 1], y[k]]))


def _foot_outline(m, H, ankle):
    """The foot's outline at the metatarsal heads' height, in the floor plane: heel (2,)
    xz, unit axis toward the toes (2,), length and width (m)."""
    cs = _horizontal(m, BALL_HEIGHT * H)
    c = _nearest_contour(cs, np.array([ankle[0], BALL_HEIGHT * H, ankle[2]]), FOOT_SEARCH * H)
    if c is None:
        raise DepthPoseError("could not find the feet in the body mesh (open soles?)")
    pts = c.points[:, [0, 2]]
    mean = pts.mean(0)
    axis = np.linalg.svd(pts - mean, full_matrices=False)[2][0]
    if axis[1] < 0:
        axis = -axis                                          # toward the toes (+z)
    s = (pts - mean) @ axis
    w = (pts - mean) @ np.array([-axis[1], axis[0]])
    return mean + s.min() * axis, axis, float(np.ptp(s)), float(np.ptp(w))


#: The arm trace must reach this many steps (ARM_TRACE_STEP H each: 0.16 H, past the elbow) from
#: the finger tip to be used; it starts at the tip, else this far up the arm (fractions
#: of H: up to about half a hand's length, Drillis-Contini's hand is 0.108 H), since a
#: reconstruction can fuse the fingers into a blob whose cross-sections are open loops.
ARM_TRACE_MIN_STEPS = 40
ARM_TRACE_SKIPS = (0.0, 0.02, 0.04, 0.06)


def _arm_trace(m, H, s):
    """Cross-section trace of one arm from the finger tip, and where the upper arm's
    axis leaves the shoulder; None if the arm cannot be followed (touching the body)."""
    tip = m.v[np.argmax(s * m.v[:, 0])]
    toward = np.array([s * ARM_TOWARD[0] * H, ARM_TOWARD[1] * H, 0.0])
    step = ARM_TRACE_STEP * H
    for skip in ARM_TRACE_SKIPS:        # a reconstructed hand can be a blob the cuts lose
        tr = _trace_limb(m, tip, toward, step, ARM_MAX_AREA * H ** 2, ARM_MAX_JUMP * H,
                         skip=skip * H)
        if len(tr.t) and tr.t[-1] >= ARM_TRACE_MIN_STEPS * step:
            break
    else:
        return None
    end = tr.t[-1]
    upper = (tr.t > end - UPPER_ARM_BAND[0] * H) & (tr.t < end - UPPER_ARM_BAND[1] * H)
    if upper.sum() < 4:
        upper = tr.t > UPPER_ARM_FALLBACK * end
    c, d = _fit_line(tr.centroids[upper])
    if d @ (tr.centroids[-1] - tr.centroids[0]) < 0:
        d = -d
    tc = float(np.mean(tr.t[upper]))
    r = float(np.median(tr.radii[upper]))
    hits = m.hits(c, d)
    hits = hits[hits > 0]
    t_exit_line = float(hits[0]) if len(hits) else float(end - tc + 2 * r)
    band = np.nonzero((tr.t > WRIST_BAND[0] * H) & (tr.t < WRIST_BAND[1] * H))[0]  # narrowing
    narrow = float(tr.t[band[np.argmin(tr.radii[band])]]) if len(band) else HAND * H
    return {"t": tr.t, "cen": tr.centroids, "rad": tr.radii, "narrow": narrow,
            "end": float(end), "c": c, "d": d, "tc": tc,
            "r": r, "t_exit": tc + t_exit_line, "exit": c + t_exit_line * d,
            "exit_found": bool(len(hits))}


def _arm_point(a: dict, t: float) -> np.ndarray:
    """Point of the arm's axis at arc parameter t from the finger tip: the trace's
    centroids, continued by the upper arm's line past the trace's end."""
    if t <= a["t"][-1]:
        return np.array([np.interp(t, a["t"], a["cen"][:, i]) for i in range(3)])
    return a["c"] + (t - a["tc"]) * a["d"]


def _snap(m, point, direction, max_dist):
    """Centre of the cross-section across ``direction`` (3,) nearest ``point`` (3,), or
    the point itself when there is none within ``max_dist`` m."""
    c = _nearest_contour(m.cut(point, direction), point, max_dist)
    return point.copy() if c is None else c.centroid


def _arm_from_tracker(m, H, tracker, side):
    """Fallback when the mesh's arm cannot be followed: the tracker's shoulder, elbow
    and wrist (body frame), each moved to the centre of the arm's cross-section across
    the tracker's bone there. None if the tracker lacks them."""
    names = ["Shoulder" + side, "Elbow" + side, "Wrist" + side]
    if tracker is None or not np.isfinite(tracker[[J[n] for n in names]]).all():
        return None
    sh, el, wr = (tracker[J[n]] for n in names)
    d1, d2 = (el - sh) / np.linalg.norm(el - sh), (wr - el) / np.linalg.norm(wr - el)
    return {names[0]: _snap(m, sh, d1, ARM_SNAP * H),
            names[1]: _snap(m, el, d1 + d2, ARM_SNAP * H), names[2]: _snap(m, wr, d2, ARM_SNAP * H)}


def _at(ms: _Measures, col: np.ndarray, y: float) -> float:
    """A trunk profile column (N,) at height y (linear, NaN rows skipped)."""
    ok = np.isfinite(col)
    return float(np.interp(y, ms.ys[ok], col[ok]))


def _place_limbs(ms: _Measures, C: dict, report: dict) -> dict:
    """Hips, knees, ankles, feet, shoulders, elbows and wrists (body frame)."""
    H, out = ms.H, {}
    hip_y = C["HIP_Y"] * H + C["HIP_C"] * ms.crotch
    tr = ms.trunk
    px = _at(ms, tr[:, 1], hip_y)
    half = 0.5 * (_at(ms, tr[:, 4], hip_y) - _at(ms, tr[:, 3], hip_y))
    zb, zf = _at(ms, tr[:, 5], hip_y), _at(ms, tr[:, 6], hip_y)
    ankle_y = C["ANKLE_Y"] * H
    ratio = (C["KNEE_Y"] + C["KNEE_YH"] * (H / REF_HEIGHT - 1.0)) * (ms.crotch - ankle_y)
    for s, side in ((+1, "Left"), (-1, "Right")):
        out["Hip" + side] = np.array([px + s * C["HIP_X"] * half, hip_y,
                                      zb + C["HIP_Z"] * (zf - zb)])
        p = ms.legs[s]
        knee_y = ankle_y + ratio + C["KNEE_S"] * (ms.knee_s[s] - ankle_y)
        kx, kz, kr = (np.interp(knee_y, p[:, 0], p[:, i]) for i in (2, 3, 1))
        out["Knee" + side] = np.array([kx, knee_y, kz + C["KNEE_DZ"] * kr])
        heel, axis, length, width = ms.foot[s]
        a3 = np.array([axis[0], 0.0, axis[1]])
        out["Ankle" + side] = _line_at(*ms.shank[s], 1, ankle_y) + C["ANKLE_FWD"] * length * a3
        medial = np.array([-axis[1], axis[0]])
        if medial @ np.array([s, 0.0]) > 0:
            medial = -medial
        fp = heel + C["FOOT_ALONG"] * length * axis + C["FOOT_MED"] * width * medial
        out["Foot" + side] = np.array([fp[0], C["FOOT_Y"] * H, fp[1]])
        report["Hip" + side] = "above the crotch, in the pelvis loop's width and depth"
        report["Knee" + side] = "leg's cross-section centre, from the leg's S cue and " \
            "the crotch"
        report["Ankle" + side] = "shank axis at ankle height"
        report["Foot" + side] = "foot outline, a fraction of its length from the heel"
        a = ms.arm.get(s)
        if a is None:
            out.update(ms.tracker_arm[s])
            for n in ms.tracker_arm[s]:
                report[n] = "tracker joint moved to the arm's cross-section centre"
            continue
        out["Wrist" + side] = _arm_point(a, C["WR_T"] * a["t_exit"] + C["WR_TH"] * H)
        out["Elbow" + side] = _arm_point(a, C["EL_TN"] * a["narrow"] + C["EL_TE"] * a["end"])
        d = a["d"]
        across = np.array([0.0, 1.0, 0.0]) - d[1] * d
        across /= np.linalg.norm(across)
        out["Shoulder" + side] = (_arm_point(a, C["SH_TE"] * a["end"] + C["SH_TH"] * H)
                                  + a["r"] * (C["SH_UP"] * across
                                              + C["SH_FWD"] * np.array([0.0, 0.0, 1.0])))
        report["Wrist" + side] = report["Elbow" + side] = "arm's cross-section trace, a " \
            "fraction of the finger tip -> shoulder length"
        report["Shoulder" + side] = "upper-arm axis, a fraction of the arm's trace"
    return out


def _place_trunk(ms: _Measures, C: dict, j: dict, report: dict) -> dict:
    """Head, ShoulderCenter, Spine and HipCenter on the midline (body frame)."""
    H, tr, out = ms.H, ms.trunk, {}
    head_y = (1.0 - C["HEAD_Y"]) * H
    out["Head"] = np.array([0.0, head_y, ms.head_z[0] + C["HEAD_Z"] * np.ptp(ms.head_z)])
    report["Head"] = "a fraction of the head's height and depth"
    sc_y = C["SC_Y"] * H + C["SC_C"] * ms.crotch
    back, front = _at(ms, ms.mid[:, 0], sc_y), _at(ms, ms.mid[:, 1], sc_y)
    out["ShoulderCenter"] = np.array([0.0, sc_y, back + C["SC_Z"] * (front - back)])
    report["ShoulderCenter"] = "height from H and the crotch, in the trunk's depth"
    hc_y = C["HC_Y"] * H + C["HC_C"] * ms.crotch
    zb, zf = _at(ms, tr[:, 5], hc_y), _at(ms, tr[:, 6], hc_y)
    out["HipCenter"] = np.array([0.0, hc_y, zb + C["HC_Z"] * (zf - zb)])
    report["HipCenter"] = "height from H and the crotch, in the pelvis loop's depth"
    sp_y = C["SP_Y"] * H + C["SP_C"] * ms.crotch
    back, front = _at(ms, ms.mid[:, 0], sp_y), _at(ms, ms.mid[:, 1], sp_y)
    out["Spine"] = np.array([0.0, sp_y, back + C["SP_Z"] * (front - back)])
    report["Spine"] = "height from H and the crotch, in the trunk's depth"
    return out


def _symmetrise(j):
    """Mirror-average left/right pairs across the midline (x = 0) in height, depth and
    distance from the midline, so both sides get the same bones."""
    for name in list(j):
        if "Left" in name:
            other = name.replace("Left", "Right")
            a, b = j[name], j[other]
            m = 0.5 * (a + b * np.array([-1.0, 1.0, 1.0]))
            j[name], j[other] = m, m * np.array([-1.0, 1.0, 1.0])
    return j


def _place(ms: _Measures, C: dict, symmetric: bool, report: dict) -> np.ndarray:
    """All 18 joints (18, 3) in the body frame from the measures and coefficients C."""
    j = _place_limbs(ms, C, report)
    if symmetric:
        j = _symmetrise(j)
    j.update(_place_trunk(ms, C, j, report))
    return np.array([j[n] for n in sk.JOINT_NAMES])


def measure_body(vertices: np.ndarray, faces: np.ndarray,
                 tracker_joints: np.ndarray | None = None, up: np.ndarray | None = None,
                 front: np.ndarray | None = None):
    """Body frame, measures, notes and report of a mesh (what embed_skeleton reads
    before placing joints; fit_calibration works on these)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tracker = None if tracker_joints is None else np.asarray(tracker_joints, float)
    if tracker is not None and not np.isfinite(tracker).any():
        tracker = None
    frame, notes = body_frame(v, f, tracker, up=up, front=front)
    q = frame.to_body(v)
    m = _Mesh(q, f)
    H = float(q[:, 1].max())
    report: dict = {"height_m": H}
    tracker_body = None if tracker is None else frame.to_body(tracker)
    ms = _measure(m, H, notes, report, tracker_body)
    return frame, ms, notes, report, tracker


def embed_skeleton(vertices: np.ndarray, faces: np.ndarray,
                   tracker_joints: np.ndarray | None = None,
                   symmetric: bool = True, up: np.ndarray | None = None,
                   front: np.ndarray | None = None,
                   calibration: dict | None = None) -> EmbedResult:
    """Place the 18 rig joints inside a closed body mesh in the standard pose.

    vertices (V, 3) m and faces (F, 3) int (outward, watertight); tracker_joints (18, 3)
    m in the same frame (NaN for absent joints) or None: it only orients the body and
    labels its sides (and stands in for an arm the mesh cannot follow). ``symmetric``:
    mirror-average left/right pairs about the body's midline (the default: cues on a
    reconstructed mesh are noisier than a real subject's asymmetry). ``up`` / ``front``
    (3,): the subject's head direction and facing direction in the mesh's frame, when
    known (else inferred). ``calibration``: coefficients replacing CALIBRATION (refits).
    Returns joints (18, 3) m in the mesh's frame and a report.
    """
    frame, ms, notes, report, tracker = measure_body(vertices, faces, tracker_joints, up,
                                                     front)
    C = CALIBRATION if calibration is None else {**CALIBRATION, **calibration}
    joints = frame.from_body(_place(ms, C, symmetric, report))
    terr = None
    if tracker is not None:
        terr = np.linalg.norm(tracker - joints, axis=1)
        bad = [sk.JOINT_NAMES[k] for k in np.nonzero(terr > TRACKER_FAR)[0]]
        if bad:
            notes.append(f"tracker joints more than {100 * TRACKER_FAR:.0f} cm from the "
                         "body's: " + ", ".join(bad))
    return EmbedResult(joints=joints, frame=frame, report=report, tracker_error_m=terr,
                       notes=tuple(notes))


def fit_calibration(samples: list, start: dict | None = None, symmetric: bool = True,
                    names: list[str] | None = None) -> dict:
    """Least-squares fit of the placement coefficients.

    samples: (measures, true joints (18, 3) in the body frame) per body, as
    ``measure_body`` gives them (its frame maps the truth). Minimises the joints' errors
    (plain least squares from ``start``, then from there a soft-L1 loss with a 10 mm
    scale, so one body's failed cue cannot drag a coefficient).
    Returns a full coefficient dict.
    """
    from scipy.optimize import least_squares

    C0 = dict(CALIBRATION if start is None else start)
    keys = list(C0) if names is None else list(names)

    def resid(x):
        C = {**C0, **dict(zip(keys, x))}
        return np.concatenate([(_place(ms, C, symmetric, {}) - truth).ravel()
                               for ms, truth in samples])

    x0 = np.array([C0[k] for k in keys])
    x0 = least_squares(resid, x0, diff_step=1e-3).x        # plain least squares first,
    sol = least_squares(resid, x0, loss="soft_l1", f_scale=0.01, diff_step=1e-3)  # then robust
    return {**C0, **dict(zip(keys, map(float, sol.x)))}
