"""One pose frame, fast: decoded depth image -> cleaned body points -> start -> fitted pose.

``fit_depth_frame`` is the per-frame path of a sequence (``pipeline.fit_sequence``) and
of a single frame (Blender's "Fit current frame"). What a frame passes on to the next
is its fit alone: the next frame's warm start, and where in the image to look (the
fitted body's silhouette), so a resumed run fits a frame as a run straight through.

What makes it fast, compared with cleaning and fitting each frame from scratch:
- cleaning only inside the box of the previous fit's silhouette and of this frame's
  tracker skeleton, widened by ``BOX_MARGIN`` (cleaned again on the whole image when
  the person found reaches the box's edge, or nothing is found in it);
- one data sample and one KD-tree of it per frame, shared by the start's candidates
  and the fit; the chosen start's E(b) is the fit's first;
- the tracker's skeleton fitted by inverse kinematics from the previous fit;
- a warm start (the previous frame's pose won) begins with a narrower CPD sigma
  (``FitSettings.warm_sigma_start``): fewer iterations to convergence.

Where the previous frame's fitted body lies, the capture's static background counts
as unknown (a person moving in place is not background: ``_silhouette``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from .capture import Intrinsics
from .clean import CleanFrame, CleanSettings, NoPersonError, clean_frame, is_plausible_person
from .errors import DepthPoseError
from .fit import fit_frame
from .fitmodel import FitModel, FitSettings, FrameFit, voxel_sample
from .initial import Start, choose_start

#: Widening (m, at the person's nearest depth) of the box the next frame is cleaned in.
#: The box already holds the previous fit's body and this frame's tracker joints;
#: the widening holds what lies beyond a joint: a hand beyond the wrist, 0.108 of the
#: height (Drillis-Contini), 0.2 m at 1.85 m, more than the top of the head above the
#: head joint. A person found touching the box's edge is cleaned again on the whole
#: image, so this sets only how often that happens, never what is found (teen_march,
#: 20 frames: 0.3 m 28 ms CPU a frame of cleaning, 0.15 m 22 ms, no frame cleaned twice).
BOX_MARGIN = 0.2


@dataclass(frozen=True)
class Tracked:
    """One frame's result: the cleaned person, the chosen start, the fit, the image box
    (rows, cols slices) the cleaning looked in (None: the whole image), and wall seconds
    from the depth image to the fit (cleaning, start, correspondences, solver)."""

    cleaned: CleanFrame
    start: Start
    fit: FrameFit
    box: tuple[slice, slice] | None
    seconds: float


def fit_depth_frame(model: FitModel, depth: np.ndarray, intrinsics: Intrinsics, background,
                    tracker_joints: np.ndarray | None = None, previous: FrameFit | None = None,
                    settings: FitSettings = FitSettings(), prior: np.ndarray | None = None,
                    clean_settings: CleanSettings = CleanSettings(), name: str = "") -> Tracked:
    """Fit one decoded depth frame (H, W) m.

    model: ``FitModel(rig, settings)``, built once per rig; background: the capture's
    ``clean.fit_background`` (``pipeline.pose_background``), once per capture;
    tracker_joints (18, 3) m camera space, NaN = absent, or None; previous: the last
    frame's fit (a sequence), or None (a single frame: the whole image is cleaned);
    prior (3,) m: where the person was last seen (default: the
    tracker's or the previous fit's joints' centre); name: the depth file, for messages.
    Raises clean.NoPersonError when no person-like points are found, DepthPoseError
    when the fit diverges.
    """
    t0 = time.perf_counter()
    # where the person is and how their body runs: the tracker's skeleton, or else the
    # previous fit's, keeps a body the depth splits (a squat) in one piece
    hint = tracker_joints if tracker_joints is not None and np.isfinite(tracker_joints).any() \
        else (previous.joints if previous is not None else None)
    if prior is None and hint is not None:
        prior = np.nanmean(hint, axis=0)
    roi = None
    if previous is not None:
        body = _silhouette(model, previous.pose, intrinsics, depth.shape)
        roi = _search_box(body, hint, intrinsics)
        if background.static is not None:       # where the person was is not background
            background = replace(background, static=np.where(body, 0.0, background.static)
                                 .astype(background.static.dtype))
    cleaned, used_roi = None, False
    if roi is not None:
        try:
            cleaned = clean_frame(depth, intrinsics, background, clean_settings, prior=prior,
                                  skeleton=hint, surface=False, roi=roi)
        except NoPersonError:
            cleaned = None
        if cleaned is not None and _reaches_edge(cleaned.mask, roi):
            cleaned = None                     # the person may go on beyond the box
        used_roi = cleaned is not None
    if cleaned is None:
        cleaned = clean_frame(depth, intrinsics, background, clean_settings, prior=prior,
                              skeleton=hint, surface=False)
    person, why = is_plausible_person(cleaned.points, background.floor_plane, background.noise,
                                      cleaned.touches_border)
    if not person:                 # never fit a wall: the data must be person-like
        raise NoPersonError(f"{name}: {why}" if name else why)
    points = cleaned.points
    data = points[voxel_sample(points, settings.data_spacing)] if settings.data_spacing > 0 \
        else points
    data_tree = cKDTree(data)
    # the tracker's skeleton stays a candidate in a sequence: on three calibration bodies
    # moving, leaving it out when within 5 cm of the previous fit cost 0.7 mm MPJPE (2.2
    # on a march) for no measurable time
    start = choose_start(model, data, intrinsics, tracker_joints,
                         previous.pose if previous is not None else None, settings,
                         depth=depth, data_tree=data_tree)
    sigma, fit_settings, unexplained = start.sigma_start, settings, 0
    if previous is not None and start.source == "previous frame":
        sigma, unexplained = settings.warm_sigma_start, previous.unexplained
        fit_settings = replace(settings, max_iterations=min(settings.max_iterations,
                                                            settings.warm_max_iterations))
    result = fit_frame(model, data, start.pose, intrinsics, fit_settings, depth=depth,
                       sigma_start=sigma, data_tree=data_tree, start_energy=start.evaluation,
                       unexplained_before=unexplained)
    if not (np.isfinite(result.joints).all() and np.isfinite(result.energies).all()):
        raise DepthPoseError(f"{name + ': ' if name else ''}the fit diverged (non-finite joints "
                             "or energy); the frame is left out")
    return Tracked(cleaned, start, result, roi if used_roi else None, time.perf_counter() - t0)


#: Cell (pixels) of the previous fit's silhouette (``_silhouette``): the cells its fit
#: points fall in, widened by one cell: 8-16 px, 5-10 cm at 2.5 m (Kinect v2), more than
#: the 15 mm spacing of the fit points and a frame's motion of a limb at 1.5-3 m/s.
SILHOUETTE_CELL = 8


def _silhouette(model: FitModel, pose, intrinsics: Intrinsics, shape) -> np.ndarray:
    """(H, W) bool: where a fitted body (its pose) lies in the image, coarsely.

    Within it the capture's static background counts as unknown: a person marching or
    waving in place stays where they were, so the first frames' static depth
    (clean.fit_background) holds their legs or torso, and the cleaning cut them off as
    static background touching the person (held-out dev_teen marching: 3.2k of 13k body
    points kept, a leg 0.3 m off for 9 frames, MPJPE 28.5 mm; 12.5 mm with this).
    """
    from scipy import ndimage

    from . import skeleton as sk

    verts, _ = model.transform(*sk.skinning_transforms(model.rig.rest_joints, pose))
    verts = verts[verts[:, 2] > intrinsics.depth_min]
    h, w = shape
    c = SILHOUETTE_CELL
    uv = intrinsics.project(verts)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    grid = np.zeros((-(-h // c), -(-w // c)), dtype=bool)
    grid[(uv[inside, 1] // c).astype(np.int64), (uv[inside, 0] // c).astype(np.int64)] = True
    grid = ndimage.binary_dilation(grid, structure=np.ones((3, 3), dtype=bool))
    return np.repeat(np.repeat(grid, c, axis=0), c, axis=1)[:h, :w]


def _search_box(body: np.ndarray, joints, intrinsics: Intrinsics) -> tuple[slice, slice] | None:
    """The box of a silhouette (H, W) bool joined with the pixels of joints (18, 3) m
    (this frame's tracker skeleton, else the previous fit's), widened by BOX_MARGIN at
    the nearest joint's depth less 0.3 m (a hand reaching toward the camera); None (the
    whole image) without joints in front of the camera or an empty silhouette."""
    if joints is None or not body.any():
        return None
    j = np.asarray(joints, dtype=np.float64)
    j = j[np.isfinite(j).all(axis=1) & (j[:, 2] > intrinsics.depth_min)]
    if len(j) == 0:
        return None
    h, w = body.shape
    rows, cols = np.flatnonzero(body.any(axis=1)), np.flatnonzero(body.any(axis=0))
    uv = intrinsics.project(j)
    v0, v1 = min(rows[0], int(uv[:, 1].min())), max(rows[-1] + 1, int(uv[:, 1].max()) + 1)
    u0, u1 = min(cols[0], int(uv[:, 0].min())), max(cols[-1] + 1, int(uv[:, 0].max()) + 1)
    z_near = max(float(j[:, 2].min()) - 0.3, intrinsics.depth_min)
    pad = int(np.ceil(BOX_MARGIN * max(intrinsics.fx, intrinsics.fy) / z_near))
    return (slice(max(v0 - pad, 0), min(v1 + pad, h)), slice(max(u0 - pad, 0), min(u1 + pad, w)))


def _reaches_edge(mask: np.ndarray, roi: tuple[slice, slice]) -> bool:
    """Whether the mask touches an edge of roi that is not the image's edge."""
    h, w = mask.shape
    rs, cs = roi
    edges = []
    if rs.start > 0:
        edges.append(mask[rs.start, cs])
    if rs.stop < h:
        edges.append(mask[rs.stop - 1, cs])
    if cs.start > 0:
        edges.append(mask[rs, cs.start])
    if cs.stop < w:
        edges.append(mask[rs, cs.stop - 1])
    return any(e.any() for e in edges)
