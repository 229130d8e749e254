"""Checks of a capture's inputs against what is true of any person and any depth camera.

* :func:`depth_unit_problem`: a frame whose median reading, in the capture's declared
  unit (``depth_scale``), is nearer or farther than in any view of a person is in another
  unit (metres saved as integers, 0.1 mm, a wrong ``depth_scale``): say which.
* :func:`skeleton_convention`: a tracker skeleton declared ``"opencv"`` that is really
  Kinect SDK camera space (or the other way round) is turned upside down and mirrored
  through the optical axis (CAPTURE_FORMAT.md: ``(x, y, z)_opencv = (-x, -y, z)_kinect``):
  its head is below its feet (against the floor's up) and its joints float in front of
  what the camera saw. Read both ways and keep the one the depth and the floor agree with.
* :func:`unseen_joints`: which joints of a fitted body the frame says nothing about
  (projected outside the image, or no visible data on the body parts meeting there).
"""
from __future__ import annotations

import numpy as np

from . import skeleton as sk

#: Where the median reading of a frame with a person in view lies, in any room, with any
#: supported depth camera (m). Below: most of the image nearer than the 0.5 m minimum of
#: most depth cameras (Kinect v1/v2, Azure NFOV; core.sensors), i.e. the camera faces
#: something within arm's length, not a person in a room (a person fills under half a
#: Kinect v2 image from 1 m on). Above: Kinect v2 reports readings out to 8 m (beyond its
#: 4.5 m rated range), the farthest of the supported sensors (rated ranges end at 3-6 m).
#: The bounds hold for any scene these cameras see, not for one scene; a unit off by a
#: factor of 10 or more moves a real scene's median (1.5-5 m) outside them.
NEAREST_READING_M = 0.5
FARTHEST_READING_M = 8.0

#: Fewer readings than this and a frame's unit is not judged (a nearly empty frame is
#: reported by the fit as "no person in view"); 100 pixels is 0.05 % of a 512x424 image.
MIN_READINGS = 100

#: Units a 16-bit depth frame is written in (metres per stored value) and what to call
#: them, most common first: the contract's millimetres (Kinect, Azure, RealSense), 0.1 mm
#: (some SDK exports), TUM's 1/5000 m, centimetres, whole metres. A median reading often
#: fits two of them (a factor 2 apart): the message names each.
KNOWN_UNITS = ((1e-3, "millimetres"), (1e-4, "0.1 mm"), (2e-4, "1/5000 m (TUM)"),
               (1e-2, "centimetres"), (1.0, "whole metres (a float depth map saved as "
                                            "integers?)"))


def depth_unit_problem(raw: np.ndarray, depth_scale: float) -> str | None:
    """Why a frame's stored values (H, W) uint16 cannot be in units of ``depth_scale``
    (m per value), or None when they can (or there are too few readings to tell).

    The median reading (markers left out, or all) must lie within NEAREST_READING_M ..
    FARTHEST_READING_M.
    """
    medians = _median_readings(raw)
    if medians is None:
        return None
    for median_raw in medians:          # markers left out, then (if that fails) all readings
        median_m = median_raw * float(depth_scale)
        if NEAREST_READING_M <= median_m <= FARTHEST_READING_M:
            return None
    where = "nearer" if median_m < NEAREST_READING_M else "farther"
    units = likely_units(median_raw)
    hint = "the values look like " + " or ".join(f"{name} (depth_scale {scale:g})"
                                                  for scale, name in units) if units else \
        "no usual unit makes them a room's depth"
    return (f"its readings lie at a median of {median_m:.3g} m with depth_scale "
            f"{depth_scale:g}, {where} than in any view of a person ({NEAREST_READING_M:g}-"
            f"{FARTHEST_READING_M:g} m): the frame is in another unit; {hint}")


#: A stored value is a marker (a no-reading or background code such as 65000), not a
#: depth, when it alone holds more than this share of a frame's readings and stands
#: alone (its neighbours within +-MARKER_BAND hold under MARKER_NEIGHBOURS times its
#: count): real depth spreads over many values (noise, perspective); a Kinect v1's
#: quantised levels at 6 m hold ~10 % each but have neighbours 1.7 % apart (the rule of
#: the ``check`` command, cli._SENTINEL_*). Markers are left out of the unit's median.
MARKER_SHARE = 0.05
MARKER_BAND = 0.1
MARKER_NEIGHBOURS = 0.1


def _median_readings(raw: np.ndarray) -> tuple[float, ...] | None:
    """Median stored value of a frame's (H, W) uint16 readings with markers left out
    (when enough readings remain), then of all readings; None with fewer than
    MIN_READINGS readings."""
    counts = np.bincount(np.asarray(raw, dtype=np.uint16).ravel(), minlength=65536)
    counts[0] = 0
    total = int(counts.sum())
    if total < MIN_READINGS:
        return None
    everything = float(np.searchsorted(np.cumsum(counts), total / 2.0))
    cum = np.cumsum(counts)
    kept = counts.copy()
    for code in np.flatnonzero(counts > MARKER_SHARE * total):
        lo, hi = int(code * (1 - MARKER_BAND)), int(code * (1 + MARKER_BAND))
        near = cum[min(hi, 65535)] - cum[max(lo - 1, 0)] - counts[code]
        if near < MARKER_NEIGHBOURS * counts[code]:
            kept[code] = 0
    rest = int(kept.sum())
    if rest == total or rest < MIN_READINGS:
        return (everything,)
    return float(np.searchsorted(np.cumsum(kept), rest / 2.0)), everything


def likely_units(median_raw: float) -> list[tuple[float, str]]:
    """The usual units (metres per value, name) that put a median stored value within
    the readable range, most common first (KNOWN_UNITS' order: millimetres first)."""
    return [(scale, name) for scale, name in KNOWN_UNITS
            if NEAREST_READING_M <= median_raw * scale <= FARTHEST_READING_M]


def likely_unit(median_raw: float) -> tuple[float, str] | None:
    """The most common usual unit that makes a median stored value readable, or None."""
    units = likely_units(median_raw)
    return units[0] if units else None


# ---- skeleton convention ------------------------------------------------------------------

#: A joint more than this in front of the surface the camera saw at its pixel is in free
#: space (the camera saw through it). A tracker's joint is inside the body, behind the
#: surface; Kinect v2's joints are off the true centres by up to ~10 cm (Shotton et al.
#: 2013; the tracker model of core.synth: 2-6 cm), so 0.15 m leaves room for any tracker
#: and is still far less than a person's distance from the wall behind them.
FREE_SPACE_MARGIN_M = 0.15

#: Head below the feet: the skeleton's up (feet/hips to head/shoulders) points this far
#: below the floor's horizontal (cosine of 120 degrees from the floor's up). A person
#: lying down is at 90 degrees and passes; only an upside-down body fails.
UPSIDE_DOWN_COS = -0.5


def _free_space_fraction(joints: np.ndarray, depth: np.ndarray, intrinsics) -> tuple[float, int]:
    """Of the joints (18, 3) m that project into the image onto a reading, the fraction
    lying more than FREE_SPACE_MARGIN_M in front of it, and how many were judged."""
    ok = np.isfinite(joints).all(axis=1) & (np.nan_to_num(joints[:, 2]) > 0)
    if not ok.any():
        return 0.0, 0
    uv = np.rint(intrinsics.project(joints[ok])).astype(np.int64)
    h, w = depth.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    if not inside.any():
        return 0.0, 0
    d = depth[uv[inside, 1], uv[inside, 0]]
    z = joints[ok][inside, 2]
    seen = d > 0
    if not seen.any():
        return 0.0, 0
    return float(np.mean(z[seen] < d[seen] - FREE_SPACE_MARGIN_M)), int(seen.sum())


def _upright(joints: np.ndarray, floor_plane) -> float | None:
    """Cosine between the skeleton's up and the floor's up, or None (no floor or too few
    joints)."""
    from .skeleton import skeleton_up

    if floor_plane is None:
        return None
    up = skeleton_up(joints)
    if up is None:
        return None
    n = np.asarray(floor_plane[:3], dtype=np.float64)
    return float(up @ n / np.linalg.norm(n))


def _contradicted(joints, depth, intrinsics, floor_plane) -> list[str]:
    """Why the depth and the floor refuse a reading of the skeleton (empty: they do not)."""
    why = []
    c = _upright(joints, floor_plane)
    if c is not None and c < UPSIDE_DOWN_COS:
        why.append("its head is below its feet")
    frac, judged = _free_space_fraction(joints, depth, intrinsics)
    if judged >= 3 and frac > 0.5:
        why.append(f"{round(frac * judged)} of {judged} joints float in front of what the "
                   "camera saw")
    return why


def skeleton_convention(joints: np.ndarray, declared: str, depth: np.ndarray, intrinsics,
                        floor_plane=None, name: str = "the skeleton"
                        ) -> tuple[np.ndarray, str | None]:
    """Check a tracker skeleton (18, 3) m, read as ``declared`` ("opencv"/"kinect") into
    OpenCV camera space, against the frame's depth (H, W) m and floor (4,) (n up).

    Returns (joints to use, note or None). When the declared reading is contradicted
    (upside down against the floor, or most joints in free space) and the other
    convention's is not, the other one is used and the note says which to declare.
    """
    why = _contradicted(joints, depth, intrinsics, floor_plane)
    if not why:
        return joints, None
    other = "kinect" if declared == "opencv" else "opencv"
    flipped = np.asarray(joints, dtype=np.float64) * np.array([-1.0, -1.0, 1.0])
    if _contradicted(flipped, depth, intrinsics, floor_plane):
        return joints, None            # neither reading fits: the fit's own checks report it
    return flipped, (f"{name}: read as \"{declared}\" {' and '.join(why)}; its joints fit "
                     f"the depth as \"{other}\" coordinates and were read so: set "
                     f"\"convention\": \"{other}\" in the file")


# ---- unseen joints ------------------------------------------------------------------------

#: A fitted vertex is seen when the person's depth at its pixel lies within this many
#: times the frame's fit RMSE of it (3: nearly all of a fit's residuals), plus one
#: pixel's footprint at that depth (a vertex and its pixel's centre are up to half a
#: pixel apart on a slanted surface). The back of a body is a body's thickness away.
SEEN_RMSE_FACTOR = 3.0


def body_parts(weights) -> np.ndarray:
    """(V,) int: the joint whose bone moves each vertex most (its largest LBS weight);
    weights (V, 18) sparse or dense."""
    dense = weights.toarray() if hasattr(weights, "toarray") else np.asarray(weights)
    return np.argmax(dense, axis=1).astype(np.int64)     # (V, 18): a few MB at most


def seen_tolerance(rmse_m: float, depth_m: float, intrinsics) -> float:
    """How far (m) a seen vertex may lie from the person's depth at its pixel."""
    return SEEN_RMSE_FACTOR * float(rmse_m) + float(depth_m) / float(intrinsics.fx)


def unseen_joints(posed_vertices: np.ndarray, parts: np.ndarray, joints: np.ndarray,
                  cleaned_depth: np.ndarray, intrinsics, tolerance_m: float) -> list[str]:
    """Joints of a fitted body the frame says nothing about.

    posed_vertices (V, 3) m: the body in the fitted pose; parts (V,) its vertices' body
    parts (:func:`body_parts`); joints (18, 3) m; cleaned_depth (H, W) m, the person's
    depth (0 off the person). A vertex is seen
    when it projects into the image onto the person within ``tolerance_m`` of its depth.
    A joint is unseen when it projects outside the image (or behind the camera), or
    neither body part meeting at it (its own and its parent's bone) has a seen vertex.
    Returns joint names in skeleton order.
    """
    h, w = cleaned_depth.shape
    v = np.asarray(posed_vertices, dtype=np.float64)
    z = v[:, 2]
    front = z > 1e-6
    uv = np.full((len(v), 2), -1, np.int64)
    uv[front] = np.rint(intrinsics.project(v[front])).astype(np.int64)
    inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    seen = np.zeros(len(v), bool)
    d = cleaned_depth[uv[inside, 1], uv[inside, 0]]
    seen[inside] = (d > 0) & (np.abs(d - z[inside]) <= tolerance_m)
    part_seen = np.bincount(np.asarray(parts)[seen], minlength=sk.NUM_JOINTS) > 0
    j = np.asarray(joints, dtype=np.float64)
    jz = j[:, 2]
    out = []
    for k, name in enumerate(sk.JOINT_NAMES):
        p = j[k]
        if not np.isfinite(p).all() or jz[k] <= 1e-6:
            out.append(name)
            continue
        u, vv = intrinsics.project(p[None])[0]
        if not (-0.5 <= u < w - 0.5 and -0.5 <= vv < h - 0.5):
            out.append(name)
            continue
        parent = sk.PARENTS[k]
        if not (part_seen[k] or (parent >= 0 and part_seen[parent])):
            out.append(name)
    return out
