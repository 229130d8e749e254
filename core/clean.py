"""Depth frame cleaning (paper 1.2): from a raw depth frame to the person's points.

Once per capture (:func:`fit_background`, static camera): the depth noise sigma(z)
from the frames themselves (core.depth_noise), the floor and wall planes (RANSAC with
bands of k sigma(z); a plane must be one large connected sheet that hides nothing;
the floor is the one within a cone of "up", the tracker's if there is one, that
nothing lies below), and the static background depth (what most frames agree on).

Per frame: depth-range cut; removal of the planes as a per-pixel signed distance
(walls only where they were seen); flying-pixel / outlier removal on the organized
grid; connected clusters with depth continuity (thresholds from sigma(z)), grouped
when they touch; every candidate scored by person plausibility
(:func:`person_plausibility`: height along the floor normal, width, relief beyond the
noise, standing on the floor, not a strip at the border, not a box) times the cues
the capture has (tracker skeleton, previous position, static background, size,
image centre); two people side by side split at the dip between their heads; the
best one kept, its far limbs joined (or, with a tracker, the groups along its bones)
and what is not body trimmed (static background on its outline; with a tracker,
pixels out of its bones' reach). Nothing person-like raises :class:`NoPersonError`
saying what was seen. Then filling of small holes of missing readings;
back-projection; normals; triangulation of the organized grid that rejects edges
across depth jumps (mixed pixels); curvature-adaptive sampling.

Everything per frame is vectorised numpy/scipy on the pixel grid (loops run over a
handful of candidates); open3d is used only by :func:`fit_background` (imported
there). Camera space is OpenCV, metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .capture import Intrinsics
from .depth_noise import DepthNoise, default_noise, estimate_noise
from .skeleton import skeleton_up
from .errors import DepthPoseError


class NoPersonError(DepthPoseError):
    """A frame in which nothing person-like is left after cleaning."""


@dataclass(frozen=True)
class CleanSettings:
    """Cleaning parameters, the one place for them. Distances in metres, angles in
    degrees; "sigma" is the capture's axial depth noise at the pixel's depth
    (core.depth_noise), so thresholds hold for a 2 mm and a 2 cm sensor alike.

    depth_min/depth_max: range cut (None: the capture's intrinsics).
    plane_k: a plane's inlier band is plane_k sigma(z) either side (3 sigma keeps 99.7%
      of a Gaussian surface's readings; a quantised Kinect v1 plane spans +-1.7 sigma),
      and never under plane_distance (1.5 cm: soles, socks and the mixed pixels where a
      foot meets the floor).
    max_planes: planes (floor, walls, doors, cabinet fronts) looked for; a plane must hold
      min_plane_fraction of the background points, span min_plane_extent (s.d. of its
      inliers along its 2nd axis, 0.25 m: a uniform strip 0.87 m wide, a door; a
      person's back is 0.1-0.15) and twice that along its 1st, and hide nothing: at
      most max_behind of the readings inside its image footprint may lie behind it (a
      plane through a row of people has the room behind it; a wall does not).
    floor_cone_deg: the floor's normal lies within this of "up" (the tracker's, else the
      image's): 60 degrees holds a camera pitched 45 degrees down and rolled 30.
    grazing_deg, jump_abs, jump_k: neighbouring pixels are continuous (same surface) when
      their depth step is below jump_abs + tan(grazing_deg) * pixel footprint
      (depth / focal) + jump_k sqrt(2) sigma (the noise of a difference of two readings).
    min_neighbours: a pixel with fewer continuous 8-neighbours is an outlier.
    min_person_area: smallest candidate, m^2 of visible surface (a child's head and
      shoulders seen at 4 m is about 0.06 m^2).
    attach_distance: clusters that touch in the image with a depth gap below this
      are one object (a head above a shoulder seen side-on, split by a depth jump).
    static_k: a pixel of a candidate is static background when the capture's static
      depth there is within static_k sigma of the frame's.
    Person plausibility (anthropometry: adult stature 1.45-2.05 m, 1st-99th percentile,
      a child or a squat from 0.5 m; biacromial breadth 0.32-0.46 m, a T-pose's arm span
      about the stature; see :func:`person_plausibility` for the terms):
      person_height (lo, hi): m along the floor normal the body spans; below/above
      these the height term falls linearly to 0 over person_height_ramp.
      person_width: P5-P95 horizontal extent (m) where the width term starts to fall,
      reaching 0 at person_width_max (the widest of 360 views of the six calibration
      bodies, 15 poses at 4 turns, is a lunge side-on at 1.20 m: bench_clean --calibrate).
      floor_gap: the lowest point may float this far above the floor (a foot raised).
      planar_relief: (lo, hi) m, a candidate whose relief (s.d. off its best plane, noise
      removed) is under lo is a slab; a person's is 3.0 cm or more over the same 360
      views (bench_clean --calibrate), a wall's is the noise's residual, under 5 mm.
      strip_aspect: a candidate at the left/right image border taller than this many
      times its width is a strip (a curtain, a door edge), not a person.
      box_fill: (lo, hi), a candidate filling more than lo of its bounding rectangle (seen
      along its widest horizontal axis) scores less, down to 0.3 from hi: a box, a
      cabinet; no view of the calibration bodies scores under 0.995 with it.
      min_score: a candidate scoring below this is not a person.
      max_candidates: only the largest this many objects (visible area) are scored.
    split_min_width: a candidate is split into two people side by side only when each
      half is wider than this (a shoulder breadth, 0.32 m for a small adult): a raised
      pair of hands also makes two peaks, but the halves of one body are narrower.
    limb_step, limb_reach: without a tracker, a cluster touching the person in the image
      joins it when the depth step at the contact is under limb_step (a far leg or arm
      seen side-on is 0.2-0.4 m behind the near one) and its centre lies within
      limb_reach of the person's vertical axis horizontally (a hand reaches at most about
      0.8 m from the body axis, half the arm span; an arm's centre half that), unless it
      is static background or planar.
    skeleton_trim: with a tracker skeleton, pixels beyond every bone's reach (the body's
      half-width about it, _BONE_RADIUS, plus this margin for the tracker's joint error,
      up to 10 cm at the ankles for a Kinect v2, Wang et al. 2015) are dropped (a chair
      or a box touching the legs).
    hole_max_pixels: holes of missing readings up to this size are filled.
    sample_fraction: share of points kept by curvature-adaptive sampling (paper: 5%).
    sample_flat_weight: sampling weight of a flat point relative to a point of mean
      curvature (0: curvature only; 1: uniform).
    smooth_radius: half-width in pixels of the box used for normals and curvature.
    """

    depth_min: float | None = None
    depth_max: float | None = None
    plane_distance: float = 0.015
    plane_k: float = 3.0
    max_planes: int = 6
    min_plane_fraction: float = 0.03
    min_plane_extent: float = 0.25
    max_behind: float = 0.1
    floor_cone_deg: float = 60.0
    grazing_deg: float = 80.0
    jump_abs: float = 0.01
    jump_k: float = 3.0
    min_neighbours: int = 3
    min_person_area: float = 0.05
    attach_distance: float = 0.15
    static_k: float = 3.0
    person_height: tuple = (0.5, 2.3)
    person_height_ramp: float = 0.3
    person_width: float = 1.2
    person_width_max: float = 2.0
    floor_gap: float = 0.25
    planar_relief: tuple = (0.005, 0.015)
    box_fill: tuple = (0.8, 0.92)
    limb_step: float = 0.5
    split_min_width: float = 0.3
    limb_reach: float = 0.45
    strip_aspect: float = 6.0
    min_score: float = 0.05
    max_candidates: int = 12
    skeleton_trim: float = 0.1
    hole_max_pixels: int = 64
    sample_fraction: float = 0.05
    sample_flat_weight: float = 0.3
    smooth_radius: int = 2
    seed: int = 0


@dataclass(frozen=True, eq=False)
class Background:
    """What stays of a static camera's scene, found once per capture.

    planes (P, 4): unit normal n and d, n.x + d = 0, signed distance n.x + d > 0 on the
    camera's side. floor: index into planes or None. regions: (P, H, W) bool or None,
    the pixels where each plane was seen (walls are removed only there, so a person
    standing where a wall's infinite plane would pass is not cut). noise: the capture's
    :class:`DepthNoise` (None: the sensor model of the intrinsics). static: (H, W)
    float32 m, the depth of pixels that stayed put over the capture's frames (0 where
    unknown or something moved), or None.
    """

    planes: np.ndarray
    floor: int | None = None
    regions: np.ndarray | None = None
    noise: DepthNoise | None = None
    static: np.ndarray | None = None

    @property
    def floor_plane(self) -> np.ndarray | None:
        """(4,) floor plane (normal pointing up, toward the camera side) or None."""
        return None if self.floor is None else self.planes[self.floor]


NO_BACKGROUND = Background(np.zeros((0, 4)))

# ---- fixed constants of the plane search (fit_background); the tunable ones are in
# CleanSettings. Named so each says why it has its value; none was re-fitted.

#: RANSAC (open3d segment_plane): hypotheses from RANSAC_SAMPLE points (the fewest that
#: fix a plane), at most RANSAC_ITERATIONS of them, stopping early once a plane has been
#: found with RANSAC_CONFIDENCE (open3d's default is 0.99999999).
#: With inliers a share w of the points left, n tries all miss the plane with
#: probability (1 - w^3)^n: 300 tries find a plane holding 29% or more of what is left
#: (the planes are taken largest first) with probability 99.9%.
RANSAC_SAMPLE = 3
RANSAC_ITERATIONS = 300
RANSAC_CONFIDENCE = 0.999
#: Planes are looked for while at least this many sampled points are left (and the
#: min_plane_fraction of them): fewer cannot hold a wall's sheet (a 3-pixel stride).
MIN_PLANE_POINTS = 100
#: A plane's inliers form connected pieces in the image; pieces of at least
#: PLANE_PIECE_SHARE of the largest piece, and PLANE_PIECE_PIXELS sampled pixels, are
#: the plane (a wall behind a person splits into a few big pieces; a plane through
#: several people's backs is many small ones).
PLANE_PIECE_SHARE = 0.2
PLANE_PIECE_PIXELS = 30
#: The largest piece must hold half the min_plane_fraction share of the points (and
#: PLANE_PIECE_PIXELS): a plane that is only scattered pieces is no wall.
PLANE_LARGEST_SHARE = 0.5
#: "Behind" a plane: more than this many inlier bands behind it (well beyond its noise).
BEHIND_BANDS = 3
#: The footprint whose hidden readings are counted: the plane's pixels closed over this
#: many sampled pixels (bridges the gaps a person or furniture leaves in a wall).
FOOTPRINT_CLOSING = 4
#: A plane's region (where it is removed): its pixels grown by this many sampled pixels
#: (its edges' mixed pixels are removed with it).
REGION_GROWTH = 2


@dataclass(frozen=True)
class CleanFrame:
    """The person in one depth frame.

    mask: (H, W) bool, pixels kept. depth: (H, W) float32 m, cleaned depth (0 off the
    mask, small holes filled). points (N, 3) float64 m, camera space, one per mask pixel
    in row-major order; pixels (N, 2) int32 (u, v); normals (N, 3) unit, toward the
    camera; curvature (N,) normal variation in [0, 1]; triangles (T, 3) int32 into
    points, facing the camera; sample (K,) int64 indices of the curvature-adaptive
    sample. touches_border: the person reaches the image border (may be cut off).
    score: the kept candidate's plausibility (:func:`person_plausibility`), in (0, 1].
    """

    mask: np.ndarray
    depth: np.ndarray
    points: np.ndarray
    pixels: np.ndarray
    normals: np.ndarray
    curvature: np.ndarray
    triangles: np.ndarray
    sample: np.ndarray
    touches_border: bool = False
    notes: tuple[str, ...] = field(default_factory=tuple)
    score: float = 1.0

    @property
    def sample_points(self) -> np.ndarray:
        return self.points[self.sample]

    @property
    def sample_normals(self) -> np.ndarray:
        return self.normals[self.sample]

    @property
    def centroid(self) -> np.ndarray:
        return self.points.mean(axis=0)


@lru_cache(maxsize=8)
def _rays(intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) float64 per-pixel ray (x/z, y/z, 1)."""
    r = intrinsics.pixel_rays()
    return np.concatenate([r, np.ones(r.shape[:2] + (1,))], axis=2)


def back_project_grid(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(H, W) m -> (H, W, 3) camera-space points (0 where depth is 0)."""
    return _rays(intrinsics) * depth[..., None]


def noise_of(background: Background | None, intrinsics: Intrinsics) -> DepthNoise:
    """The capture's depth noise: the background's estimate, else the sensor model."""
    if background is not None and background.noise is not None:
        return background.noise
    return default_noise(intrinsics)


def jump_threshold(depth: np.ndarray, intrinsics: Intrinsics, settings: CleanSettings,
                   noise: DepthNoise | None = None) -> np.ndarray:
    """Largest depth step (m) between continuous neighbouring pixels at this depth."""
    focal = min(intrinsics.fx, intrinsics.fy)
    noise = default_noise(intrinsics) if noise is None else noise
    return (settings.jump_abs + np.tan(np.radians(settings.grazing_deg)) * depth / focal
            + settings.jump_k * np.sqrt(2.0) * noise.sigma(depth))


def plane_band(depth, noise: DepthNoise, settings: CleanSettings):
    """Half-thickness (m) of a plane's inlier band at depth (m): plane_k sigma(z), at
    least plane_distance."""
    return np.maximum(settings.plane_distance, settings.plane_k * noise.sigma(depth))


def range_cut(depth: np.ndarray, intrinsics: Intrinsics, settings: CleanSettings) -> np.ndarray:
    """(H, W) bool: valid readings inside the depth range."""
    lo = intrinsics.depth_min if settings.depth_min is None else settings.depth_min
    hi = intrinsics.depth_max if settings.depth_max is None else settings.depth_max
    return np.isfinite(depth) & (depth >= lo) & (depth <= hi)


def fit_background(depths, intrinsics: Intrinsics, settings: CleanSettings = CleanSettings(),
                   stride: int = 3, up: np.ndarray | None = None,
                   noise: DepthNoise | None = None) -> Background:
    """Find a static camera's background once per capture: depth noise, planes, floor,
    static depth.

    depths: a few (H, W) frames in metres (the person moves between them, so their
    per-pixel maximum shows more background). up: (3,) a hint of the upward vertical in
    camera space (e.g. :func:`skeleton_up` of a tracker skeleton); None: image up.
    noise: the depth noise (None: estimated from the frames, :func:`estimate_noise`).

    Planes are found by open3d RANSAC, largest first, on every ``stride``-th pixel, with
    a band of plane_k sigma at the remaining points' median depth, refitted by least
    squares on the inliers of the per-point band, and kept only if large, extended and
    hiding nothing (see :class:`CleanSettings`), so a person's back, a chair seat or a
    row of people is never taken for a wall. The floor is the plane within
    floor_cone_deg of up that most points stand above.
    """
    import open3d as o3d

    depths = [np.asarray(d, dtype=np.float32) for d in depths]
    if noise is None:
        noise = estimate_noise(depths, intrinsics)
    stack = np.stack([np.where(range_cut(d, intrinsics, settings), d, 0) for d in depths])
    static = _static_depth(stack, noise, settings) if len(stack) >= 3 else None
    full = stack.max(axis=0)
    depth = full[::stride, ::stride]
    grid = _rays(intrinsics)[::stride, ::stride] * depth[..., None]
    on = depth > 0
    pts = grid[on]
    if len(pts) < 100:
        return Background(np.zeros((0, 4)), noise=noise, static=static)
    zpts = pts[:, 2]
    band_all = plane_band(zpts, noise, settings)
    total = len(pts)
    planes, inlier_masks = [], []
    free = np.ones(total, bool)
    o3d.utility.random.seed(settings.seed)
    for _ in range(2 * settings.max_planes):        # rejected planes use up tries too
        if len(planes) == settings.max_planes:
            break
        rest = np.flatnonzero(free)
        if len(rest) < max(MIN_PLANE_POINTS, settings.min_plane_fraction * total):
            break
        q = pts[rest]
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(q))
        dist = float(plane_band(np.median(q[:, 2]), noise, settings))
        (a, b, c, d), inl = cloud.segment_plane(dist, RANSAC_SAMPLE, RANSAC_ITERATIONS,
                                                RANSAC_CONFIDENCE)
        inl = np.asarray(inl)
        if len(inl) < settings.min_plane_fraction * total:
            break
        plane = _refit_plane(q[inl], np.array([a, b, c, d]), dist)
        signed = pts @ plane[:3] + plane[3]
        inside = (np.abs(signed) < band_all) & free
        free &= ~inside
        mask = np.zeros(on.shape, bool)
        mask[on] = inside
        # a wall or floor is one connected sheet in the image: keep the plane's large
        # connected pieces (a plane through several people's backs is many small ones)
        comp, ncomp = ndimage.label(mask, structure=np.ones((3, 3)))
        if ncomp == 0:
            continue
        sizes = np.bincount(comp.ravel())[1:]
        big = np.flatnonzero(sizes >= max(sizes.max() * PLANE_PIECE_SHARE, PLANE_PIECE_PIXELS)) + 1
        mask = np.isin(comp, big)
        qi = grid[comp == int(np.argmax(sizes)) + 1]
        if len(qi) < max(PLANE_PIECE_PIXELS,
                         PLANE_LARGEST_SHARE * settings.min_plane_fraction * total):
            continue
        qi = qi - qi.mean(axis=0)
        extent = np.sqrt(np.linalg.eigvalsh(qi.T @ qi / len(qi)))  # ascending
        if extent[1] < settings.min_plane_extent or extent[2] < 2 * settings.min_plane_extent:
            continue
        inside = mask[on]
        # an opaque background surface hides what is behind it: inside its (closed)
        # image footprint, hardly any reading lies behind the plane
        foot = ndimage.binary_closing(mask, iterations=FOOTPRINT_CLOSING) | mask
        behind_grid = np.zeros(on.shape, bool)
        behind_grid[on] = signed < -BEHIND_BANDS * band_all
        if (foot & behind_grid).sum() > settings.max_behind * inside.sum():
            continue
        planes.append(plane)
        inlier_masks.append(mask)
    if not planes:
        return Background(np.zeros((0, 4)), noise=noise, static=static)
    planes = np.array(planes)
    up = np.array([0.0, -1.0, 0.0]) if up is None else np.asarray(up, float) / np.linalg.norm(up)
    # the floor: within the cone of up, and the plane most points stand above
    cos_up = planes[:, :3] @ up
    cand = np.flatnonzero(cos_up > np.cos(np.radians(settings.floor_cone_deg)))
    floor = None
    if len(cand):
        above = [(np.sum((pts @ planes[k, :3] + planes[k, 3]) > -band_all), inlier_masks[k].sum())
                 for k in cand]
        floor = int(cand[max(range(len(cand)), key=lambda i: above[i])])
    h, w = full.shape
    regions = np.zeros((len(planes), h, w), bool)
    for k, m in enumerate(inlier_masks):
        big = ndimage.binary_dilation(m, iterations=REGION_GROWTH)
        big = np.repeat(np.repeat(big, stride, axis=0), stride, axis=1)[:h, :w]
        regions[k] = big
    return Background(planes=planes, floor=floor, regions=regions, noise=noise, static=static)


def _static_depth(stack: np.ndarray, noise: DepthNoise, settings: CleanSettings) -> np.ndarray:
    """(H, W) float32: the static background depth over the frames ``stack`` (F, H, W):
    the farthest reading of each pixel (the room stays behind a person who moves) where
    at least half the frames, and two, read it within static_k sigma; 0 elsewhere."""
    zmax = stack.max(axis=0)
    agree = ((stack > 0) & (zmax - stack < settings.static_k * noise.sigma(zmax))).sum(axis=0)
    ok = (zmax > 0) & (agree >= max(2, int(np.ceil(len(stack) / 2))))
    return np.where(ok, zmax, 0).astype(np.float32)


def _refit_plane(points: np.ndarray, plane: np.ndarray, distance: float) -> np.ndarray:
    """Least-squares plane on the inliers; normal oriented toward the camera (d > 0)."""
    q = points[np.abs(points @ plane[:3] + plane[3]) < distance]
    if len(q) < 3:
        q = points
    c = q.mean(axis=0)
    _, _, vt = np.linalg.svd(q - c, full_matrices=False)
    n = vt[2]
    d = -n @ c
    if d < 0:
        n, d = -n, -d
    return np.concatenate([n, [d]])


def remove_planes(depth: np.ndarray, valid: np.ndarray, intrinsics: Intrinsics,
                  background: Background, settings: CleanSettings) -> np.ndarray:
    """(H, W) bool: valid pixels off the background planes.

    Below the floor and within its band go everywhere; a wall's band goes only inside
    the region where the wall was seen (``background.regions``), so nobody standing in
    line with a wall's plane is cut.
    """
    keep = valid.copy()
    if len(background.planes) == 0 or not valid.any():
        return keep
    box = _bbox(valid, 0, *valid.shape)          # only where there are valid pixels
    d, k_box = depth[box], keep[box]
    band = plane_band(d, noise_of(background, intrinsics), settings).astype(np.float32)
    for k, n_d in enumerate(background.planes):
        signed = _ray_dot(intrinsics, tuple(n_d[:3]))[box] * d + n_d[3]
        if k == background.floor or background.regions is None:
            k_box &= signed > band
        else:
            region = background.regions[k][box]
            k_box &= ~(region & (np.abs(signed) < band)) & ~(region & (signed < 0))
    keep[box] = k_box
    return keep


@lru_cache(maxsize=16)
def _ray_dot(intrinsics: Intrinsics, normal: tuple) -> np.ndarray:
    """(H, W) float32: each pixel's ray (x/z, y/z, 1) dotted with a plane normal."""
    return (_rays(intrinsics) @ np.asarray(normal)).astype(np.float32)


def _continuity(depth: np.ndarray, mask: np.ndarray, thr: np.ndarray):
    """Continuous right and down neighbour pairs: (H, W-1), (H-1, W) bool."""
    right = mask[:, :-1] & mask[:, 1:] & (np.abs(depth[:, 1:] - depth[:, :-1]) < thr[:, :-1])
    down = mask[:-1] & mask[1:] & (np.abs(depth[1:] - depth[:-1]) < thr[:-1])
    return right, down


def remove_outliers(depth: np.ndarray, mask: np.ndarray, thr: np.ndarray,
                    min_neighbours: int) -> np.ndarray:
    """Drop flying and isolated pixels: fewer than min_neighbours continuous 8-neighbours."""
    h, w = depth.shape
    pad_d = np.pad(depth, 1)
    pad_m = np.pad(mask, 1)
    count = np.zeros((h, w), np.int16)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            if dv == 0 and du == 0:
                continue
            nd = pad_d[1 + dv:1 + dv + h, 1 + du:1 + du + w]
            nm = pad_m[1 + dv:1 + dv + h, 1 + du:1 + du + w]
            count += nm & (np.abs(nd - depth) < thr)
    return mask & (count >= min_neighbours)


def label_clusters(depth: np.ndarray, mask: np.ndarray, thr: np.ndarray):
    """Connected clusters of the grid with depth continuity (4-neighbours).

    Returns (labels (H, W) int32, -1 off the mask; number of clusters).
    """
    h, w = depth.shape
    idx = np.full((h, w), -1, np.int64)
    n = int(mask.sum())
    idx[mask] = np.arange(n)
    right, down = _continuity(depth, mask, thr)
    a = np.concatenate([idx[:, :-1][right], idx[:-1][down]])
    b = np.concatenate([idx[:, 1:][right], idx[1:][down]])
    graph = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n, n))
    count, lab = connected_components(graph, directed=False)
    labels = np.full((h, w), -1, np.int32)
    labels[mask] = lab
    return labels, count


def group_clusters(depth: np.ndarray, labels: np.ndarray, count: int, gap: float):
    """Merge clusters that touch in the image (within 2 pixels) where their depths
    differ by less than ``gap`` m: the parts of one body split by a depth jump (a head
    above a shoulder seen side-on, an arm before the torso at a grazing angle).

    Returns (labels (H, W) of the groups, -1 off the mask; number of groups).
    """
    a_all, b_all = [], []
    for dv, du in ((0, 1), (1, 0), (0, 2), (2, 0)):
        la = labels[: labels.shape[0] - dv, max(0, -du): labels.shape[1] - max(0, du)]
        lb = labels[dv:, max(0, du): labels.shape[1] - max(0, -du) or None]
        za = depth[: depth.shape[0] - dv, max(0, -du): depth.shape[1] - max(0, du)]
        zb = depth[dv:, max(0, du): depth.shape[1] - max(0, -du) or None]
        sel = (la >= 0) & (lb >= 0) & (la != lb) & (np.abs(za - zb) < gap)
        a_all.append(la[sel])
        b_all.append(lb[sel])
    a = np.concatenate(a_all)
    b = np.concatenate(b_all)
    if len(a) == 0:
        return labels, count
    graph = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(count, count))
    n, group = connected_components(graph, directed=False)
    out = np.where(labels >= 0, group[np.maximum(labels, 0)], -1).astype(np.int32)
    return out, int(n)


def _ramp(x, lo, hi):
    """0 at x <= lo, 1 at x >= hi, linear between."""
    return float(np.clip((x - lo) / max(hi - lo, 1e-9), 0.0, 1.0))


@dataclass(frozen=True)
class Plausibility:
    """How person-like a set of points is. Lengths in metres.

    height: extent along up (P1-P99); width: horizontal extent (P5-P95, widest
    direction); thickness: s.d. along the flattest axis; extent: s.d. along the 2nd;
    floor_gap: lowest point (P1) above the floor (None: no floor, or the feet are out of
    view); terms: name -> factor in [0, 1]; score: their product; reason: why the
    points are not a person ("" when they are).
    """

    height: float
    width: float
    thickness: float
    extent: float
    floor_gap: float | None
    terms: dict
    score: float
    reason: str

    @property
    def ok(self) -> bool:
        return self.reason == ""

    def describe(self) -> str:
        s = f"{self.height:.2f} m tall, {self.width:.2f} m wide"
        if self.floor_gap is not None:
            s += f", lowest point {self.floor_gap:.2f} m above the floor"
        return s


def person_plausibility(points: np.ndarray, floor_plane: np.ndarray | None = None,
                        up: np.ndarray | None = None, noise: DepthNoise | None = None,
                        settings: CleanSettings = CleanSettings(), cut_off: bool = False,
                        side_strip: bool = False) -> Plausibility:
    """Is a set of points (N, 3) m, camera space, a plausible person?

    floor_plane: (4,) n, d with n up (the capture's floor) or None; up: (3,) the upward
    vertical when there is no floor (default image up, -y). noise: the depth noise (the
    planarity test is relative to it; default Kinect v1, the noisier). cut_off: the
    points reach the image's top or bottom (a body partly out of view may look short,
    its feet may not show). side_strip: they reach the left or right border.

    Terms (each in [0, 1], multiplied): height (person_height with a linear ramp; a
    cut-off body may be as short as a head and shoulders, 0.25 m), width, planar (from
    the relief, the s.d. along the flattest axis with the depth noise taken out in
    quadrature: 0 up to planar_relief[0], 1 from planar_relief[1]), floor (1 within
    floor_gap of the floor, falling to 0.25 at 3 floor_gap: floating things are shelves
    and door lintels), strip (0.15 for a thin tall candidate at a side border), boxy
    (down to 0.3 for a silhouette filling its bounding rectangle: a box, a cabinet). A
    term at 0 is a hard rejection, and the reason names it.
    """
    from .depth_noise import KINECT_V1_NOISE

    s = settings
    noise = KINECT_V1_NOISE if noise is None else noise
    q = np.asarray(points)
    if len(q) > 1200:               # 1200 points: percentiles to about 3% of the extent
        q = q[:: len(q) // 1200]
    q = q.astype(np.float64)
    if len(q) < 10:
        return Plausibility(0, 0, 0, 0, None, {}, 0.0, "fewer than 10 points")
    if floor_plane is not None:
        up = np.asarray(floor_plane[:3], dtype=np.float64)
    up = np.array([0.0, -1.0, 0.0]) if up is None else np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    hgt = q @ up
    lo, hi = np.percentile(hgt, [1, 99])
    height = float(hi - lo)
    flat = q - np.outer(hgt, up)
    flat = flat - flat.mean(axis=0)
    ev, evec = np.linalg.eigh(flat.T @ flat / len(flat))
    along = flat @ evec[:, 2]
    w5, w95 = np.percentile(along, [5, 95])
    width = float(w95 - w5)
    c = q - q.mean(axis=0)
    ev3 = np.linalg.eigvalsh(c.T @ c / len(c))
    thickness, extent = float(np.sqrt(max(ev3[0], 0))), float(np.sqrt(max(ev3[1], 0)))
    sig = float(noise.sigma(np.median(q[:, 2])))
    relief = float(np.sqrt(max(thickness ** 2 - sig ** 2, 0.0)))   # thickness beyond noise
    gap = None
    if floor_plane is not None and not cut_off:
        gap = float(np.percentile(q @ floor_plane[:3] + floor_plane[3], 1))
    h_lo, h_hi = s.person_height
    h_min = 0.25 if cut_off else h_lo
    # silhouette fill of its bounding rectangle in the vertical plane (5 cm cells): a
    # box face fills it, a body (head, neck, the gaps at arms and legs) does not
    cell = 0.05
    ia = np.floor((along - w5) / cell).astype(np.int64)
    ih = np.floor((hgt - lo) / cell).astype(np.int64)
    na, nh = int(np.ceil(width / cell)), int(np.ceil(height / cell))
    inb = (ia >= 0) & (ia < na) & (ih >= 0) & (ih < nh)
    fill = len(np.unique(ia[inb] * max(nh, 1) + ih[inb])) / max(na * nh, 1) \
        if na * nh >= 12 and inb.sum() >= 4 * na * nh else 0.0
    terms = {
        "boxy": 1.0 - 0.7 * _ramp(fill, s.box_fill[0], s.box_fill[1]),
        "height": _ramp(height, h_min - s.person_height_ramp if not cut_off else 0.1, h_min)
        * (1.0 - _ramp(height, h_hi, h_hi + s.person_height_ramp)),
        "width": 1.0 - _ramp(width, s.person_width, s.person_width_max),
        "planar": _ramp(relief, s.planar_relief[0], s.planar_relief[1]) if extent > 0.1 else 1.0,
        "floor": 1.0 if gap is None else 1.0 - 0.75 * _ramp(gap, s.floor_gap, 3 * s.floor_gap),
        "strip": 0.15 if side_strip and height > s.strip_aspect * max(width, 1e-3) else 1.0,
    }
    score = float(np.prod(list(terms.values())))
    reason = ""
    if terms["planar"] == 0.0:
        reason = f"planar ({1000 * thickness:.0f} mm thick), {width:.1f} m wide, " \
                 f"{height:.1f} m tall: a wall, a door or a cabinet front?"
    elif terms["height"] == 0.0:
        reason = f"{height:.2f} m tall: " + ("taller than a person (a wall, a curtain, a "
                                             "shelf?)" if height > h_hi else
                                             "too short for a person (clutter, a box?)")
    elif terms["width"] == 0.0:
        reason = f"{width:.1f} m wide: wider than a person (a wall, furniture, people merged?)"
    return Plausibility(height, width, thickness, extent, gap, terms, score, reason)


def is_plausible_person(points: np.ndarray, floor_plane: np.ndarray | None = None,
                        noise: DepthNoise | None = None, cut_off: bool = False
                        ) -> tuple[bool, str]:
    """(ok, reason): whether points (N, 3) m are a plausible person (height, width,
    not planar; see :func:`person_plausibility`), e.g. a fitted frame's data points.
    floor_plane (4,) or None; noise: the capture's depth noise (None: the noisier
    Kinect v1 model, so the planarity test errs toward "person")."""
    p = person_plausibility(points, floor_plane, noise=noise, cut_off=cut_off)
    if p.ok and p.score >= CleanSettings().min_score:
        return True, ""
    return False, f"the points are not a person: {p.reason or p.describe()}"


def select_person(depth: np.ndarray, labels: np.ndarray, count: int, intrinsics: Intrinsics,
                  settings: CleanSettings, prior: np.ndarray | None = None,
                  up: np.ndarray | None = None, rays: np.ndarray | None = None,
                  skeleton: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool mask of the person; see :func:`choose_person` (this drops the notes)."""
    return choose_person(depth, labels, count, intrinsics, settings, prior, None, rays,
                         skeleton, up=up)[0]


def _split_people(q: np.ndarray, up: np.ndarray, floor_plane, bin_m: float = 0.05,
                  dip: float = 0.2, min_width: float = 0.6) -> np.ndarray | None:
    """Where to split a candidate that is two people side by side (touching in the
    image at one depth): (3,) the horizontal unit axis and the cut position on it
    (as a (4,) array: axis, offset), or None.

    The top profile (highest point per 5 cm bin along the widest horizontal axis) of
    two people has two heads with a dip of over ``dip`` m between them (head top to
    shoulder is 0.25-0.3 m); the cut is at the dip's lowest point. A split is only
    proposed for a candidate wider than ``min_width``; the caller checks that both
    halves are people standing on the floor (a raised arm's side is not).
    """
    hgt = q @ up
    flat = q - np.outer(hgt, up)
    c = flat.mean(axis=0)
    ev, evec = np.linalg.eigh((flat - c).T @ (flat - c) / len(flat))
    axis = evec[:, 2]
    x = (flat - c) @ axis
    lo, hi = np.percentile(x, [1, 99])
    if hi - lo < min_width:
        return None
    nb = int((hi - lo) / bin_m) + 1
    b = np.clip(((x - lo) / bin_m).astype(int), 0, nb - 1)
    top = np.full(nb, -np.inf)
    np.maximum.at(top, b, hgt)
    top = np.where(np.isfinite(top), top, np.nan)
    if np.isnan(top).all():
        return None
    top = ndimage.median_filter(np.nan_to_num(top, nan=np.nanmin(top)), 3)
    # for every bin: highest point to its left and to its right
    left = np.maximum.accumulate(top)
    right = np.maximum.accumulate(top[::-1])[::-1]
    depth_of_dip = np.minimum(left, right) - top
    k = int(np.argmax(depth_of_dip[2:-2])) + 2 if nb > 5 else 0
    if nb <= 5 or depth_of_dip[k] < dip:
        return None
    return np.append(axis, lo + (k + 0.5) * bin_m + c @ axis)


def _head_on_top(q: np.ndarray, up: np.ndarray, axis: np.ndarray, band: float = 0.2,
                 head_width: float = 0.13) -> bool:
    """Whether the top ``band`` m of points (N, 3) is head-wide along ``axis`` (3,): a
    head is 0.14-0.2 m wide (bitragion breadth), a raised hand or forearm under 0.11 m."""
    h = q @ up
    top = q[h > h.max() - band] @ axis
    if len(top) < 10:
        return False
    lo, hi = np.percentile(top, [5, 95])
    return bool(hi - lo >= head_width)


def choose_person(depth: np.ndarray, labels: np.ndarray, count: int, intrinsics: Intrinsics,
                  settings: CleanSettings, prior: np.ndarray | None = None,
                  floor_plane: np.ndarray | None = None, rays: np.ndarray | None = None,
                  skeleton: np.ndarray | None = None, noise: DepthNoise | None = None,
                  static: np.ndarray | None = None, box: tuple | None = None,
                  up: np.ndarray | None = None, grouped: bool = False,
                  collect: list | None = None):
    """The person among the grouped clusters (:func:`group_clusters`) of a frame.

    depth, labels: (h, w) of the image or a crop of it (``rays`` (h, w, 3) its pixel
    rays, ``box`` its (rows, cols) slices in the image); floor_plane (4,) or None.
    Each candidate (at least min_person_area m^2 of surface) is scored by
    :func:`person_plausibility` times the cues the capture has:
    - tracker ``skeleton`` (18, 3) m: 0.1 + 0.9 x the share of its joints within 0.2 m
      of the candidate (the tracked subject among several people);
    - ``prior`` (3,) m, where the person was (last frame): 1 / (1 + (d / 0.5 m)^2);
    - ``static`` (H, W) m, the capture's static depth: 1 - 0.7 x the share of pixels
      that are static background (a subject who barely moves keeps 0.3);
    - size: sqrt of the visible area up to 0.3 m^2 (a whole person before a part);
    - centre: 1 - 0.3 x the horizontal image offset of its centre from the principal
      point over half the width (of several people, the one in the middle).
    Returns (mask (h, w) bool, notes, score). Raises NoPersonError saying what was seen
    when no candidate is person-like. ``collect``: a list that receives every candidate
    as (mask (h, w) bool, score, Plausibility, cues dict).
    """
    if not grouped:
        labels, count = group_clusters(depth, labels, count, settings.attach_distance)
    on = labels >= 0
    lab = labels[on]
    z = depth[on].astype(np.float64)
    area = np.bincount(lab, weights=z * z / (intrinsics.fx * intrinsics.fy), minlength=count)
    cand = np.flatnonzero(area >= settings.min_person_area)
    if len(cand) == 0:
        raise NoPersonError(f"no person in view: the largest object left after removing the "
                            f"floor and walls covers {area.max(initial=0):.3f} m^2 "
                            f"(a person needs {settings.min_person_area} m^2)")
    cand = cand[np.argsort(-area[cand])][:settings.max_candidates]
    h_img, w_img = intrinsics.height, intrinsics.width
    v_off = 0 if box is None else box[0].start
    u_off = 0 if box is None else box[1].start
    flat = np.flatnonzero(on)                    # pixel of each on-pixel, row-major
    wc = labels.shape[1]
    rays_flat = (_rays(intrinsics) if rays is None else rays).reshape(-1, 3)

    class _Lazy:                                 # image rows / columns / points of the
        def __init__(self, f):                   # on-pixels asked for only
            self.f = f

        def __getitem__(self, i):
            return self.f(i)
    vv = _Lazy(lambda i: flat[i] // wc + v_off)
    uu = _Lazy(lambda i: flat[i] % wc + u_off)
    pts = _Lazy(lambda i: rays_flat[flat[i]] * z[i][:, None])
    joints = None
    if skeleton is not None:
        sk_ = np.asarray(skeleton, dtype=np.float64)
        joints = sk_[np.isfinite(sk_).all(axis=1)]
        if len(joints) < 3:
            joints = None
    if joints is not None and prior is None:
        prior = joints.mean(axis=0)
    fup = None if floor_plane is None else floor_plane[:3]
    up_ = fup if fup is not None else (np.array([0.0, -1.0, 0.0]) if up is None else up)
    results = []
    groups = [np.flatnonzero(lab == c) for c in cand]
    k = 0
    while k < len(groups):                            # a handful of candidates
        idx = groups[k]
        c = k
        k += 1
        step = max(len(idx) // 1200, 1)
        sub = idx[::step]
        q = pts[sub]
        vi, ui = vv[idx], uu[idx]
        cut = bool((vi.min() == 0) | (vi.max() == h_img - 1))
        side = bool((ui.min() == 0) | (ui.max() == w_img - 1))
        p = person_plausibility(q, floor_plane, up_, noise, settings, cut_off=cut,
                                side_strip=side)
        if p.ok and floor_plane is not None and p.width > 0.6 and not cut:
            cutp = _split_people(q, up_, floor_plane)
            if cutp is not None:
                along_cut = pts[idx] @ cutp[:3]
                sides = [along_cut < cutp[3], along_cut >= cutp[3]]
                if not all(_head_on_top(pts[idx[m]], up_, cutp[:3]) for m in sides):
                    cutp = None
            if cutp is not None:
                parts = [person_plausibility(pts[idx[m]], floor_plane, up_, noise, settings)
                         for m in sides]
                if all(pp.ok and pp.floor_gap is not None and pp.floor_gap < settings.floor_gap
                       and pp.height > 1.0 and pp.width > settings.split_min_width
                       for pp in parts):
                    for m in sides:              # two people: each half is a candidate
                        groups.append(idx[m])
                    continue
        garea = float(np.sum(z[idx] ** 2)) / (intrinsics.fx * intrinsics.fy)
        cues = {"size": min(1.0, garea / 0.3) ** 0.5}
        cues["centre"] = 1.0 - 0.3 * min(1.0, abs(ui.mean() - intrinsics.cx) / (w_img / 2))
        if joints is not None:
            # sqrt of the smallest squared distance: the same numbers (sqrt is monotonic)
            d = np.sqrt(((joints[:, None, :] - q[None, :, :]) ** 2).sum(-1).min(axis=1))
            cues["tracker"] = 0.1 + 0.9 * float(np.mean(d < 0.2))
        elif prior is not None:
            off = q.mean(axis=0) - prior
            off = off - (off @ up_) * up_                  # horizontal offset
            cues["prior"] = 1.0 / (1.0 + (np.linalg.norm(off) / 0.5) ** 2)
        if static is not None:
            st = static[vv[sub], uu[sub]]
            zz = q[:, 2]
            frac = float(np.mean((st > 0) & (np.abs(st - zz) < settings.static_k * (
                noise.sigma(zz) if noise is not None else 0.01))))
            cues["static"] = 1.0 - 0.7 * frac
        if not p.ok and p.terms.get("planar") == 0.0 and cues.get("tracker", 0) >= 0.5 \
                and p.terms["height"] > 0 and p.terms["width"] > 0:
            # the tracker's joints lie in it: flat, but a person's part (a box-like torso)
            p = replace(p, reason="", score=0.3 * p.score / max(p.terms["planar"], 1e-9)
                        if p.terms["planar"] > 0 else 0.3 * float(np.prod(
                            [v for k, v in p.terms.items() if k != "planar"])))
        score = p.score * float(np.prod(list(cues.values()))) if p.ok else 0.0
        results.append((score, c, p, cues, garea, idx))
    if collect is not None:
        for r in results:
            m = np.zeros(labels.shape, bool)
            m[vv[r[5]] - v_off, uu[r[5]] - u_off] = True
            collect.append((m, r[0], r[2], r[3]))
    best = max(results, key=lambda r: r[0])
    if best[0] < settings.min_score:
        big = max(results, key=lambda r: r[4])
        what = big[2].reason or big[2].describe()
        raise NoPersonError(f"no person in view: {len(results)} object(s) left after removing "
                            f"the floor and walls, none person-like; the largest is {what}")
    score, c, p, cues, _, idx = best
    notes = []
    others = [r for r in results if r[1] != c and r[2].ok and r[4] >= 0.1
              and r[2].height >= 0.9 and r[2].score * r[3].get("static", 1.0) >= 0.5]
    if others:
        if "tracker" in cues:
            notes.append(f"{len(others)} other people in view: kept the one the tracker "
                         "skeleton lies in")
        else:
            notes.append(f"{len(others) + 1} person-like objects in view: kept the most "
                         "plausible (tallest whole body standing on the floor, nearest the "
                         "image centre); a tracker skeleton would pick the subject")
    if "tracker" in cues and cues["tracker"] < 0.5:
        notes.append("the tracker skeleton lies mostly outside the kept person")
    if "static" in cues and cues["static"] < 0.65:
        notes.append("the kept person hardly moved over the capture (looks like background)")
    mask = np.zeros(labels.shape, bool)
    mask[vv[idx] - v_off, uu[idx] - u_off] = True
    return mask, notes, float(score)


def _join_along_skeleton(person: np.ndarray, labels: np.ndarray, count: int, rays: np.ndarray,
                         skeleton: np.ndarray, depth: np.ndarray,
                         along: float = 0.25, max_step: float = 0.7) -> np.ndarray:
    """Add to the person mask (H, W) the groups whose points lie mostly within ``along``
    m of the skeleton's bones and that touch the person in the image with a depth step
    under ``max_step`` m (a self-occlusion edge, not a chair standing apart). rays
    (H, W, 3): the pixels' rays (only the groups touching the person are back-projected)."""
    from .skeleton import PARENTS
    from .geometry import point_segment_distances

    joints = np.asarray(skeleton, dtype=np.float64)
    bones = [(j, p) for j, p in enumerate(PARENTS)
             if p >= 0 and np.isfinite(joints[j]).all() and np.isfinite(joints[p]).all()]
    if len(bones) < 4:
        return person
    starts = np.array([joints[p] for _, p in bones])
    ends = np.array([joints[j] for j, _ in bones])
    best = int(np.bincount(labels[person]).argmax()) if person.any() else -1
    changed = True
    while changed:                                 # grow: a group may touch one just added
        changed = False
        ring = ndimage.binary_dilation(person, iterations=6) & ~person
        near_depth = None                          # only when a group touches the ring
        for c in np.unique(labels[ring & (labels >= 0)]):
            if c == best or person[labels == c].any():
                continue
            if near_depth is None:
                near_depth = ndimage.grey_dilation(np.where(person, depth, 0), size=13)
            contact = ring & (labels == c)
            step = np.median(np.abs(depth[contact] - near_depth[contact]))
            if step > max_step:
                continue
            in_c = labels == c
            q = rays[in_c] * depth[in_c][:, None].astype(np.float64)
            if len(q) < 30:
                continue
            q = q[:: max(len(q) // 500, 1)]
            if np.median(point_segment_distances(q, starts, ends).min(axis=1)) > along:
                continue
            person = person | (labels == c)
            changed = True
    return person


def fill_small_holes(depth: np.ndarray, mask: np.ndarray, fillable: np.ndarray,
                     thr: np.ndarray, max_pixels: int):
    """Fill holes of the mask made only of ``fillable`` pixels (no reading, outliers).

    A hole is filled when it has at most max_pixels and its rim is continuous in
    depth (so the gap between an arm and the torso, where the wall was seen, stays
    open). Returns (depth, mask) with holes filled by normalized-convolution inpainting.
    """
    # holes: the 4-connected pieces of ~mask that do not reach the border (what
    # binary_fill_holes fills, in one labelling pass instead of dilating to convergence)
    lab, n = ndimage.label(~mask)
    edge = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
    inner = np.ones(n + 1, bool)
    inner[edge] = False
    inner[0] = False
    if not inner.any():
        return depth, mask
    renum = np.zeros(n + 1, np.int32)              # kept pieces numbered 1..n in order
    renum[inner] = np.arange(1, int(inner.sum()) + 1)
    lab = renum[lab]
    n = int(inner.sum())
    holes = lab > 0
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    bad = np.bincount(lab[holes & ~fillable], minlength=n + 1) > 0
    ok = (sizes <= max_pixels) & ~bad
    ok[0] = False
    if not ok.any():
        return depth, mask
    # rim depth spread per hole
    rim = ndimage.grey_dilation(lab, size=3) * mask
    rim_lab = rim[rim > 0]
    rim_z = depth[rim > 0]
    zmax = ndimage.maximum(rim_z, rim_lab, index=np.arange(n + 1))
    zmin = ndimage.minimum(rim_z, rim_lab, index=np.arange(n + 1))
    spread = np.nan_to_num(np.asarray(zmax) - np.asarray(zmin), nan=np.inf)
    ok &= spread < 4 * np.nanmean(thr[mask]) if mask.any() else False
    fill = ok[lab] & holes
    if not fill.any():
        return depth, mask
    depth = depth.copy()
    win = _bbox(fill, 1, *fill.shape)              # the holes and their rims: the fill
    known = mask[win].copy()                       # reads nothing further out
    vals = np.where(known, depth[win], 0).astype(np.float64)
    todo = fill[win].copy()
    for _ in range(max_pixels):
        s = ndimage.uniform_filter(vals, 3, mode="constant")
        c = ndimage.uniform_filter(known.astype(np.float64), 3, mode="constant")
        new = todo & (c > 0.05)  # at least one known neighbour (1/9); not rounding noise
        if not new.any():
            break
        vals[new] = s[new] / c[new]
        known |= new
        todo &= ~new
        if not todo.any():
            break
    filled = np.zeros_like(fill)
    filled[win] = fill[win] & known
    depth[win][filled[win]] = vals[filled[win]]
    return depth, mask | filled


def _box(a: np.ndarray, r: int) -> np.ndarray:
    return ndimage.uniform_filter(a, size=(2 * r + 1, 2 * r + 1) + (1,) * (a.ndim - 2),
                                  mode="constant")


def grid_normals_curvature(grid: np.ndarray, mask: np.ndarray, depth: np.ndarray,
                           thr: np.ndarray, radius: int):
    """Normals and curvature on the organized grid.

    grid (h, w, 3) points, mask (h, w). Normals: cross product of central
    differences over continuous neighbours of the 3x3-smoothed grid, toward the camera. Curvature: normal
    variation 1 - |mean of the unit normals| in a (2r+1)^2 box (0 on a plane, grows
    with curvature and at creases). Returns normals (N, 3), curvature (N,) in [0, 1]
    for the mask pixels, row-major.
    """
    h, w = mask.shape
    right, down = _continuity(depth, mask, thr)
    # smooth the positions first (masked 3x3 mean) so sensor noise does not dominate
    mf = mask.astype(np.float32)
    wsum = np.maximum(_box(mf, 1), 1e-6)
    g = _box(grid.astype(np.float32) * mf[..., None], 1) / wsum[..., None]
    # central differences over continuous neighbours (one-sided at breaks)
    du = np.zeros((h, w, 3), np.float32)
    dv = np.zeros((h, w, 3), np.float32)
    step_u = np.where(right[..., None], g[:, 1:] - g[:, :-1], 0)      # (h, w-1, 3)
    du[:, :-1] += step_u
    du[:, 1:] += step_u
    step_v = np.where(down[..., None], g[1:] - g[:-1], 0)             # (h-1, w, 3)
    dv[:-1] += step_v
    dv[1:] += step_v
    n = np.cross(dv[mask], du[mask]).astype(np.float64)
    p = grid[mask]
    norm = np.linalg.norm(n, axis=1)
    bad = norm < 1e-12
    n[bad] = -p[bad]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    flip = np.einsum("ij,ij->i", n, p) > 0
    n[flip] *= -1

    field = np.zeros((h, w, 3), np.float32)
    field[mask] = n
    mean = _box(field, radius)
    count = _box(mask.astype(np.float32), radius)[mask]
    length = np.linalg.norm(mean[mask], axis=1) / np.maximum(count, 1e-6)
    return n, np.clip(1.0 - length, 0.0, 1.0).astype(np.float64)


def grid_triangles(index: np.ndarray, depth: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """Triangulate the organized grid: two triangles per 2x2 quad whose edges are all
    continuous (depth step below thr, diagonal included). index (h, w) point index or -1.
    Returns (T, 3) int32, counter-clockwise seen from the camera."""
    i00, i01 = index[:-1, :-1], index[:-1, 1:]
    i10, i11 = index[1:, :-1], index[1:, 1:]
    z00, z01, z10, z11 = depth[:-1, :-1], depth[:-1, 1:], depth[1:, :-1], depth[1:, 1:]
    t = thr[:-1, :-1]

    def ok(za, zb, ia, ib):
        return (ia >= 0) & (ib >= 0) & (np.abs(za - zb) < t)

    e_r = ok(z00, z01, i00, i01)
    e_d = ok(z00, z10, i00, i10)
    e_diag = ok(z01, z10, i01, i10)
    e_r2 = ok(z10, z11, i10, i11)
    e_d2 = ok(z01, z11, i01, i11)
    a = e_r & e_d & e_diag
    b = e_diag & e_r2 & e_d2
    tri_a = np.stack([i00[a], i10[a], i01[a]], axis=1)
    tri_b = np.stack([i01[b], i10[b], i11[b]], axis=1)
    return np.concatenate([tri_a, tri_b]).astype(np.int32)


def curvature_sample(curvature: np.ndarray, fraction: float, flat_weight: float,
                     seed: int = 0) -> np.ndarray:
    """Indices of a weighted sample without replacement, about fraction * N of them.

    Weight flat_weight + (1 - flat_weight) * c / mean(c): high-curvature points are
    kept more often, flat regions stay covered. Efraimidis-Spirakis keys, vectorised.
    """
    n = len(curvature)
    k = int(round(np.clip(fraction, 0.0, 1.0) * n))
    if k >= n:
        return np.arange(n)
    if k <= 0:
        return np.zeros(0, np.int64)
    mean = curvature.mean()
    rel = curvature / mean if mean > 0 else np.ones(n)
    weight = flat_weight + (1.0 - flat_weight) * rel + 1e-9
    u = np.random.default_rng(seed).random(n)
    keys = np.log(np.maximum(u, 1e-300)) / weight
    return np.sort(np.argpartition(-keys, k - 1)[:k])


def person_candidates(depth: np.ndarray, intrinsics: Intrinsics,
                      background: Background | None = None,
                      settings: CleanSettings = CleanSettings(), prior: np.ndarray | None = None,
                      skeleton: np.ndarray | None = None) -> list:
    """Every candidate object of a frame (H, W) m with its plausibility, best first:
    a list of (mask (H, W) bool, score, :class:`Plausibility`, cues dict). Objects
    scoring at least 0.5 are person-like. For inspection and tests; clean_frame keeps
    the best one."""
    depth = np.asarray(depth, dtype=np.float32)
    h, w = depth.shape
    if background is None:
        background = fit_background([depth], intrinsics, settings, up=skeleton_up(skeleton))
    noise = noise_of(background, intrinsics)
    fg0 = remove_planes(depth, range_cut(depth, intrinsics, settings), intrinsics, background,
                        settings)
    if not fg0.any():
        return []
    box = _bbox(fg0, 1, h, w)
    da = depth[box]
    thr = jump_threshold(da, intrinsics, settings, noise).astype(np.float32)
    fg = remove_outliers(da, fg0[box], thr, settings.min_neighbours)
    labels, count = label_clusters(da, fg, thr)
    found: list = []
    try:
        choose_person(da, labels, count, intrinsics, settings, prior, background.floor_plane,
                      _rays(intrinsics)[box], skeleton, noise, background.static, box,
                      collect=found)
    except NoPersonError:
        pass
    out = []
    for m, score, p, cues in sorted(found, key=lambda r: -r[1]):
        full = np.zeros((h, w), bool)
        full[box] = m
        out.append((full, score, p, cues))
    return out


def clean_frame(depth: np.ndarray, intrinsics: Intrinsics, background: Background | None = None,
                settings: CleanSettings = CleanSettings(), prior: np.ndarray | None = None,
                seed: int | None = None, skeleton: np.ndarray | None = None,
                surface: bool = True, roi: tuple[slice, slice] | None = None) -> CleanFrame:
    """Clean one depth frame: (H, W) float32 metres -> the person's :class:`CleanFrame`.

    background: planes from :func:`fit_background` (fit once per capture and pass it:
    None fits them from this frame alone, 40-170 ms; NO_BACKGROUND removes no plane, so
    the person stays joined to the floor). prior: (3,)
    metres, where the person was last seen. skeleton: (18, 3) m, the frame's tracker
    joints (NaN = absent), to keep a body the depth splits in one piece. surface=False
    skips what only meshing and reconstruction need (normals, curvature, grid
    triangles, the curvature sample: left empty), for the per-frame fit. Raises
    NoPersonError when nothing person-like is left (the message says what the largest
    object looked like: "planar, 4.9 m wide: a wall?"). notes say when several people
    were seen, and which was kept. roi: (rows, cols) slices of the image to look in
    alone (e.g. around the previous frame's person, for speed: the work scales with its
    area); pixels outside count as having no reading, so a person cut by its edge
    should be cleaned again without it (core.track does).
    """
    depth = np.asarray(depth, dtype=np.float32)
    h, w = depth.shape
    if (h, w) != (intrinsics.height, intrinsics.width):
        raise DepthPoseError(f"depth frame is {w}x{h} but the intrinsics say "
                             f"{intrinsics.width}x{intrinsics.height}")
    if background is None:
        background = fit_background([depth], intrinsics, settings, up=skeleton_up(skeleton))
    noise = noise_of(background, intrinsics)
    if roi is None:
        in_range = range_cut(depth, intrinsics, settings)
    else:                                          # no pass over the image outside the roi
        in_range = np.zeros((h, w), bool)
        in_range[roi] = range_cut(depth[roi], intrinsics, settings)
    fg0 = remove_planes(depth, in_range, intrinsics, background, settings)
    if not fg0.any():
        raise NoPersonError("no person in view: nothing is left after removing the floor, "
                            "the walls and readings outside the depth range")
    # from here on, work on the foreground's bounding box
    box = _bbox(fg0, 1, h, w)
    rays = _rays(intrinsics)
    da = depth[box]
    thr = jump_threshold(da, intrinsics, settings, noise).astype(np.float32)
    fg = remove_outliers(da, fg0[box], thr, settings.min_neighbours)
    labels, count = label_clusters(da, fg, thr)
    grouped, gcount = group_clusters(da, labels, count, settings.attach_distance)
    floor = background.floor_plane
    up = skeleton_up(skeleton) if floor is None else None
    person, notes, score = choose_person(da, grouped, gcount, intrinsics, settings, prior, floor,
                                         rays[box], skeleton, noise, background.static, box,
                                         up=up, grouped=True)
    static_crop = None if background.static is None else background.static[box]
    if skeleton is not None:
        person = _join_along_skeleton(person, grouped, gcount, rays[box], skeleton, da)
        person, trimmed = _trim_to_skeleton(person, da, rays[box], skeleton,
                                            settings.skeleton_trim)
        if trimmed:
            notes.append(f"{trimmed} pixels beyond the reach of the tracker's bones left out "
                         "(furniture or clutter touching the person?)")
        if not person.any():
            raise NoPersonError("no person in view: nothing is left near the tracker skeleton")
    else:
        vert = floor[:3] if floor is not None else \
            (np.array([0.0, -1.0, 0.0]) if up is None else up)
        person, _ = _join_limbs(person, grouped, gcount, da, rays[box], vert, settings, noise,
                                static_crop)
    if static_crop is not None:
        win = _bbox(person, 10, *person.shape)
        sub, dropped = _drop_static(person[win], da[win], static_crop[win], noise, settings)
        person = person.copy()
        person[win] = sub
        if dropped:
            notes.append(f"{dropped} pixels of static background touching the person left "
                         "out (furniture or clutter?)")

    # then on the person's bounding box
    pbox = _bbox(person, max(settings.smooth_radius, 1) + 1, *person.shape)
    v0, u0 = box[0].start + pbox[0].start, box[1].start + pbox[1].start
    m = person[pbox]
    vs, us = np.nonzero(m)
    touches = bool(vs.min() + v0 == 0 or us.min() + u0 == 0 or vs.max() + v0 == h - 1
                   or us.max() + u0 == w - 1)
    d = np.where(m, da[pbox], 0).astype(np.float32)
    t = thr[pbox]
    # fillable: no reading at all, or a reading dropped as an outlier (never background)
    dp = da[pbox]
    fillable = ~(np.isfinite(dp) & (dp > 0)) | (fg0[box][pbox] & ~fg[pbox])
    d, m = fill_small_holes(d, m, fillable, t, settings.hole_max_pixels)
    d = np.where(m, d, 0).astype(np.float32)

    sub = (slice(v0, v0 + m.shape[0]), slice(u0, u0 + m.shape[1]))
    grid = rays[sub] * d[..., None]
    index = np.full(m.shape, -1, np.int64)
    npts = int(m.sum())
    index[m] = np.arange(npts)
    points = grid[m]
    vv, uu = np.nonzero(m)
    pixels = np.stack([uu + u0, vv + v0], axis=1).astype(np.int32)
    if surface:
        normals, curvature = grid_normals_curvature(grid, m, d, t, settings.smooth_radius)
        triangles = grid_triangles(index, d, t)
        sample = curvature_sample(curvature, settings.sample_fraction, settings.sample_flat_weight,
                                  settings.seed if seed is None else seed)
    else:
        normals, curvature = np.zeros((0, 3)), np.zeros(0)
        triangles, sample = np.zeros((0, 3), np.int32), np.zeros(0, np.int64)

    full_mask = np.zeros((h, w), bool)
    full_mask[sub] = m
    full_depth = np.zeros((h, w), np.float32)
    full_depth[sub] = d
    if touches:
        notes.append("the person reaches the image border: part of the body may be out of view")
    return CleanFrame(mask=full_mask, depth=full_depth, points=points, pixels=pixels,
                      normals=normals, curvature=curvature, triangles=triangles, sample=sample,
                      touches_border=touches, notes=tuple(notes), score=score)


def _join_limbs(person: np.ndarray, labels: np.ndarray, count: int, depth: np.ndarray,
                rays: np.ndarray, up: np.ndarray, settings: CleanSettings,
                noise: DepthNoise, static_crop: np.ndarray | None) -> tuple[np.ndarray, int]:
    """Without a tracker: add to the person (h, w) the groups (labels (h, w), -1 off)
    that touch it in the image across a depth step under limb_step and whose centre is
    within limb_reach of the person's vertical axis (a far leg or arm seen side-on),
    unless planar or static background. Returns (mask, groups added)."""
    added = 0
    pv, pu = np.nonzero(person)
    pv, pu = pv[::7], pu[::7]
    axis_c = (rays[pv, pu] * depth[pv, pu][:, None].astype(np.float64)).mean(axis=0)
    win = _bbox(person, 6, *person.shape)          # the contact ring lies in here
    pw, lw, dw = person[win], labels[win], depth[win]
    ring = ndimage.binary_dilation(pw, iterations=3) & ~pw & (lw >= 0)
    if not ring.any():
        return person, 0
    near_depth = ndimage.grey_dilation(np.where(pw, dw, 0), size=7)   # covers the ring
    sizes = np.bincount(labels[labels >= 0], minlength=count)
    touching = np.unique(lw[ring])
    touching = touching[sizes[touching] >= 30]         # not speckle
    for c in touching:                                 # a few touching groups
        if pw[lw == c].any():
            continue
        contact = ring & (lw == c)
        if np.median(np.abs(dw[contact] - near_depth[contact])) > settings.limb_step:
            continue
        m = labels == c
        q = rays[m] * depth[m][:, None].astype(np.float64)
        if len(q) > 1500:
            q = q[:: len(q) // 1500]
        off = q.mean(axis=0) - axis_c
        off = off - (off @ up) * up
        if np.linalg.norm(off) > settings.limb_reach:
            continue
        cc = q - q.mean(axis=0)
        ev = np.linalg.eigvalsh(cc.T @ cc / len(cc))
        sig = float(noise.sigma(np.median(q[:, 2])))
        if np.sqrt(ev[1]) > 0.1 and np.sqrt(max(ev[0] - sig ** 2, 0)) < settings.planar_relief[0]:
            continue
        if static_crop is not None:
            zz = depth[m]
            st = static_crop[m]
            if np.mean((st > 0) & (np.abs(st - zz) < settings.static_k * noise.sigma(zz))) > 0.5:
                continue
        person = person | m
        added += 1
    return person, added


def _drop_static(person: np.ndarray, depth: np.ndarray, static_crop: np.ndarray,
                 noise: DepthNoise, settings: CleanSettings) -> tuple[np.ndarray, int]:
    """Drop from the person (h, w) blobs of static-background pixels (within static_k
    sigma of the capture's static depth) of at least 50 pixels that lie on the
    person's outline (a box at the feet, a chair touching the body; a turning torso is
    nearly a cylinder about its axis, so its middle can look static, but inside the
    outline), and the thin rims they leave; not when most of the person is static (a
    subject who barely moved). Returns (mask, pixels dropped)."""
    zz = depth
    st = (static_crop > 0) & person & \
        (np.abs(static_crop - zz) < settings.static_k * noise.sigma(zz))
    n = int(st.sum())
    if n < 50 or n > 0.5 * person.sum():
        return person, 0
    st = ndimage.binary_opening(st, iterations=1)
    lab, k = ndimage.label(st)
    if k == 0:
        return person, 0
    outline = person & ~ndimage.binary_erosion(person, iterations=2)
    rim = st & ~ndimage.binary_erosion(st, iterations=2)
    sizes = np.bincount(lab.ravel(), minlength=k + 1)
    rim_n = np.bincount(lab[rim], minlength=k + 1)
    on_outline = np.bincount(lab[rim & outline], minlength=k + 1)
    big = (sizes >= 50) & (on_outline >= 0.25 * np.maximum(rim_n, 1))
    big[0] = False
    drop = big[lab]
    if not drop.any():
        return person, 0
    out = person & ~ndimage.binary_dilation(drop, iterations=1)
    near = ndimage.binary_dilation(drop, iterations=6)
    out = np.where(near, ndimage.binary_opening(out, iterations=2), out)
    # keep the largest connected piece
    lab2, k2 = ndimage.label(out)
    if k2 > 1:
        sz = np.bincount(lab2.ravel())
        sz[0] = 0
        out = lab2 == int(np.argmax(sz))
    return out, int(person.sum() - out.sum())


#: Half-width (m) of the body around each bone (named by its child joint): the largest
#: segment half-breadths of adult anthropometric tables (head with hair 0.12, chest
#: half-depth / half-breadth 0.15, hip and buttock about the femur 0.13, thigh 0.1,
#: calf 0.07, foot 0.05, upper arm 0.06, forearm 0.05) plus loose clothes (0.05).
#: skeleton_trim is added for the tracker's joint error.
_BONE_RADIUS = {"Head": 0.17, "Spine": 0.22, "HipCenter": 0.22, "ShoulderLeft": 0.12,
                "ShoulderRight": 0.12, "ElbowLeft": 0.11, "ElbowRight": 0.11,
                "WristLeft": 0.1, "WristRight": 0.1, "HipLeft": 0.18, "HipRight": 0.18,
                "KneeLeft": 0.15, "KneeRight": 0.15, "AnkleLeft": 0.12, "AnkleRight": 0.12,
                "FootLeft": 0.1, "FootRight": 0.1}
#: A hand's length beyond the wrist joint (0.19 m adult mean, fingers extended).
_HAND_LENGTH = 0.2
#: The ankle joint's height above the sole (0.07-0.09 m adult), rounded up.
_ANKLE_HEIGHT = 0.1


def _trim_to_skeleton(person: np.ndarray, depth: np.ndarray, rays: np.ndarray, skeleton,
                      trim: float) -> tuple[np.ndarray, int]:
    """Drop person pixels (h, w) outside every bone's reach (:data:`_BONE_RADIUS` +
    ``trim`` m) of a tracker skeleton (18, 3) with at least 8 tracked joints. Returns
    (mask, pixels dropped)."""
    from .skeleton import JOINT_INDEX, JOINT_NAMES, PARENTS
    from .geometry import point_segment_distances

    joints = np.asarray(skeleton, dtype=np.float64)
    ok = np.isfinite(joints).all(axis=1)
    bones = [(j, p) for j, p in enumerate(PARENTS) if p >= 0 and ok[j] and ok[p]]
    if ok.sum() < 8 or len(bones) < 6:
        return person, 0
    starts = np.array([joints[p] for _, p in bones])
    ends = np.array([joints[j] for j, _ in bones])
    radius = np.array([_BONE_RADIUS.get(JOINT_NAMES[j], 0.3) for j, _ in bones]) + trim
    # a hand reaches past the wrist joint: extend the forearm bones by a hand length;
    # an untracked foot: the shank by the ankle's height
    for k, (j, _) in enumerate(bones):
        name = JOINT_NAMES[j]
        extra = _HAND_LENGTH if name.startswith("Wrist") else \
            _ANKLE_HEIGHT if name.startswith("Ankle") and not ok[JOINT_INDEX["Foot" + name[5:]]] \
            else 0.0
        if extra:
            d = ends[k] - starts[k]
            ends[k] = ends[k] + extra * d / max(np.linalg.norm(d), 1e-6)
    # on every 3rd pixel both ways, each deciding for its 3x3 block (a 3-pixel block is
    # under 2 cm at 3 m, far below the trim distance)
    coarse = person[1::3, 1::3]
    vs, us = np.nonzero(coarse)
    vs, us = 3 * vs + 1, 3 * us + 1
    pts = rays[vs, us] * depth[vs, us][:, None].astype(np.float64)
    far = (point_segment_distances(pts, starts, ends) > radius).all(axis=1)
    if not far.any():
        return person, 0
    farc = np.zeros(coarse.shape, bool)
    farc[(vs[far] - 1) // 3, (us[far] - 1) // 3] = True
    block = np.repeat(np.repeat(farc, 3, axis=0), 3, axis=1)
    full = np.zeros(person.shape, bool)
    full[: block.shape[0], : block.shape[1]] = block[: person.shape[0], : person.shape[1]]
    out = person & ~full
    return out, int(person.sum() - out.sum())


def _bbox(mask: np.ndarray, pad: int, h: int, w: int) -> tuple[slice, slice]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return (slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, h)),
            slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, w)))
