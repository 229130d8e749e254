"""Complete body from the 360-degree turntable (paper 1.2; DESIGN.md step 3).

    frames --clean--> person points --register--> poses --TSDF fuse--> surface
           --Poisson (+ soles on the floor)--> closed mesh --largest part, decimate-->

Registration: the camera is static and the subject turns, so each frame gets a rigid
pose ``P_i`` (4x4) taking its camera space to the camera space of turntable frame 0
(the model space). Frame-to-model point-to-plane ICP (open3d legacy pipeline; the
model is earlier frames spread over the last 25 degrees) starts from the previous
pose times the last one-frame motion (constant angular velocity); a frame that fits
badly or leaves the steady turn is rejected. Frames one turn apart add loop-closure
edges, and an open3d pose graph spreads the loop's drift; a loop that needs a large
correction means wrong intrinsics (an error). Fusion is the tensor ``VoxelBlockGrid``
TSDF (the legacy ScalableTSDFVolume yields no triangles in this open3d build). The
TSDF leaves the unseen top of the head and the soles open; screened Poisson on the
fused surface points, plus points on the floor under the feet, closes them (and
anything Poisson puts below the floor is pressed onto it); holes Poisson leaves at
its bounding box are triangulated.

Long turns are subsampled evenly (by index, i.e. by angle for a steady turn) to
``max_frames`` views: 90 views give the accuracy of all 900 frames of a 30 s turn
at a tenth of the time (bench/bench_reconstruct.py).

open3d is imported inside the functions that need it and runs on ``threads``
threads during the stage. Cancelling: ``progress`` returning True raises
:class:`Cancelled` (a DepthPoseError) at the next step; nothing is written.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .canonical import CanonicalResult, CanonicalSettings, TurntableView, fuse_in_rest_pose
from .capture import Capture, Intrinsics
from .clean import (Background, CleanFrame, CleanSettings, NoPersonError, clean_frame,
                    curvature_sample, fit_background)
from .errors import Cancelled, DepthPoseError
from .geometry import chamfer_distance, finish_mesh, largest_component, mesh_checks, repair_closed
from .progress import Progress
from .skeleton import skeleton_up

# ---- fixed constants of the registration, fusion and closing (the tunable ones are
# ReconstructSettings). Named here so each says why it has its value; none was re-fitted.

#: ICP: at most this many iterations per coarse-to-fine distance, stopping earlier once
#: the relative change of fitness and of inlier RMSE is below ICP_CONVERGENCE (open3d's
#: defaults are 30 and 1e-6; 20 is what the registration was written and benched with:
#: each frame starts from the steady turn's prediction, so few iterations are needed).
ICP_MAX_ITERATIONS = 20
ICP_CONVERGENCE = 1e-6
#: ICP source points of a frame: icp_fraction of its points, but never fewer than this
#: (a small or distant person: ICP's normal equations need a few hundred points).
ICP_MIN_SOURCE_POINTS = 200
#: Loop closure: candidate pairs lie one turn apart within a window of the larger of
#: loop_angle_deg and LOOP_WINDOW_STEPS frame steps (with few frames the nearest frame
#: one turn on is a whole step away), widened by what the chained turn falls short of
#: 360 degrees, at most LOOP_MAX_SHORTFALL_DEG (a wrong focal length shrinks every step,
#: so frames one real turn apart can look that much short of 360).
LOOP_WINDOW_STEPS = 1.25
LOOP_MAX_SHORTFALL_DEG = 40.0
#: Loop edges are picked at least this many frame steps apart (the edges then constrain
#: different parts of the turn instead of one pair of frames several times).
LOOP_EDGE_SPACING_STEPS = 2
#: When the first loop edge does not align, its ICP is retried from the loop turned by
#: these angles (degrees) about the turn's axis: the chained turn's drift is a rotation
#: about that axis, normally 1-2 degrees, and up to max_loop_drift_deg is accepted.
LOOP_RETRY_TURNS_DEG = (6, -6, 12, -12, 18, -18, 24, -24)
#: open3d pose-graph optimisation: prune edges whose line-process weight falls below
#: this (open3d's default, 0.25) and weight loop-closure edges by this much (open3d's
#: default is 1.0; the loop edges are the only link across the turn's seam).
POSE_GRAPH_EDGE_PRUNE = 0.25
POSE_GRAPH_LOOP_PREFERENCE = 2.0
#: TSDF VoxelBlockGrid: blocks of TSDF_BLOCK_RESOLUTION^3 voxels (open3d's usual 8), and
#: room for TSDF_BLOCK_COUNT blocks: at the default 5 mm voxel a block is 4 cm wide, so
#: a body's ~2 m^2 of surface with its truncation band (trunc_voxels each side) touches a
#: few thousand blocks (an estimate, not a count): 40000 leaves ample headroom.
TSDF_BLOCK_RESOLUTION = 8
TSDF_BLOCK_COUNT = 40000
#: Depths integrated reach this far (m) beyond the farthest person reading of a frame
#: (the crops hold only the person: nothing behind needs carving).
TSDF_DEPTH_MARGIN = 0.1
#: Screened Poisson: points thinned to POISSON_SAMPLE_VOXELS TSDF voxels first (the fused
#: points are about one per voxel; the octree at poisson_depth is coarser), and
#: POISSON_SCALE, the ratio of the reconstruction cube to the points' bounding box
#: (open3d's default, 1.1: a margin so the surface does not run into the cube).
POISSON_SAMPLE_VOXELS = 1.5
POISSON_SCALE = 1.1
#: The soles are sampled where the fused surface lies within the floor's plane distance
#: (CleanSettings.plane_distance) plus this much (m) of the floor: the lowest TSDF
#: surface of a foot stops about a voxel or two above the floor the cleaning removed.
SOLE_BAND_MARGIN = 0.02


@dataclass(frozen=True)
class ReconstructSettings:
    """Reconstruction parameters (metres, degrees).

    max_frames: frames used, evenly spaced over the capture (None: all). 90 views (4
      degrees apart) are as accurate as every frame of a 30 fps turn (bench/).
    icp_fraction: share of each frame's points used as ICP source (curvature-adaptive).
    icp_distances: coarse-to-fine correspondence distances of ICP.
    max_icp_rmse, min_icp_fitness: a frame registering worse is rejected (not fused).
    model_frames, model_angle_deg: the model a frame registers to is made of up to
      model_frames earlier frames spread over the last model_angle_deg of the turn.
    max_motion_change_deg: a frame whose registered pose is this far from the steady
      turn predicted by its neighbours is rejected (out of order, a jerk, a false fit).
    loop_angle_deg: frames a full turn apart and within this angle get a loop edge.
    warn_loop_drift_deg / max_loop_drift_deg: closing the loop corrects the chained
      registration by this much: above it, a warning / an error (a wrong focal length
      or a subject who stepped away makes the chained turn disagree with the loop).
    max_axis_tilt_deg: the turn's axis may lean this far from the floor normal.
    max_person_offset: a frame whose person lies farther (m) from where the subject
      stands in most frames shows something else (the subject stepped out of view).
    min_turn_deg: a turn spanning less is reported incomplete (warning);
      fail_turn_deg: below it the capture cannot give a complete body (error).
    voxel_size: TSDF voxel; trunc_voxels: truncation in voxels.
    poisson_depth: octree depth of the closing Poisson step.
    target_vertices: working resolution of the final mesh (None: no decimation).
    threads: open3d worker threads during the stage (None: open3d's default, all
      cores). One is faster on a shared machine: open3d's threads spin while they
      wait for a core; the setting is restored afterwards.
    """

    clean: CleanSettings = CleanSettings()
    max_frames: int | None = 90
    icp_fraction: float = 0.15
    icp_distances: tuple[float, ...] = (0.03, 0.01)
    max_icp_rmse: float = 0.008
    min_icp_fitness: float = 0.5
    model_frames: int = 4
    model_angle_deg: float = 25.0
    loop_angle_deg: float = 20.0
    max_loop_edges: int = 8
    max_motion_change_deg: float = 10.0
    max_axis_tilt_deg: float = 3.0
    max_loop_drift_deg: float = 10.0
    warn_loop_drift_deg: float = 3.0
    max_person_offset: float = 0.5
    min_turn_deg: float = 300.0
    fail_turn_deg: float = 150.0
    min_frames: int = 6
    voxel_size: float = 0.005
    trunc_voxels: float = 5.0
    poisson_depth: int = 7
    target_vertices: int | None = 10000
    background_frames: int = 5
    threads: int | None = 1
    canonical: CanonicalSettings = CanonicalSettings()


@dataclass(frozen=True)
class ReconstructionReport:
    """What the paper checks, and what happened to every frame.

    frames_used: capture frame numbers fused; frames_rejected: (frame, reason);
    turn_deg: angle the registered frames span (plus one step); loop_closed: a
    loop-closure edge was accepted; loop_drift_deg: correction it brought;
    icp_rmse_mm: median inlier RMSE of the frame registrations; axis_tilt_deg: angle
    between the turn's axis and the floor normal (None without a floor); seconds: per stage.
    drift_mm: how much the subject moved over the turn, limb -> mm (canonical.limb_drift;
    None when not measured); rest_pose_fusion: the model was fused in the subject's rest
    pose (canonical.fuse_in_rest_pose) rather than rigidly.
    """

    frames_total: int
    frames_used: tuple[int, ...]
    frames_rejected: tuple[tuple[int, str], ...]
    turn_deg: float
    loop_closed: bool
    loop_drift_deg: float | None
    icp_rmse_mm: float
    axis_tilt_deg: float | None
    watertight: bool
    edge_manifold: bool
    vertex_manifold: bool
    components: int
    vertices: int
    faces: int
    seconds: dict
    warnings: tuple[str, ...] = ()
    drift_mm: dict | None = None
    rest_pose_fusion: bool = False

    def to_json(self) -> dict:
        return {
            "frames_total": self.frames_total,
            "frames_registered": len(self.frames_used),
            "frames_used": list(self.frames_used),
            "frames_rejected": [{"frame": f, "reason": r} for f, r in self.frames_rejected],
            "turn_deg": round(self.turn_deg, 2),
            "loop_closed": self.loop_closed,
            "loop_drift_deg": None if self.loop_drift_deg is None else round(self.loop_drift_deg, 3),
            "icp_rmse_mm": round(self.icp_rmse_mm, 3),
            "axis_tilt_deg": None if self.axis_tilt_deg is None else round(self.axis_tilt_deg, 2),
            "watertight": self.watertight, "edge_manifold": self.edge_manifold,
            "vertex_manifold": self.vertex_manifold, "components": self.components,
            "vertices": self.vertices, "faces": self.faces,
            "seconds": {k: round(v, 3) for k, v in self.seconds.items()},
            "warnings": list(self.warnings),
            "drift_mm": None if self.drift_mm is None else dict(self.drift_mm),
            "rest_pose_fusion": self.rest_pose_fusion,
        }


@dataclass(frozen=True)
class BodyReconstruction:
    """The complete body, camera space of turntable frame 0.

    vertices (V, 3) float64 m; faces (F, 3) int32, outward; poses (K, 4, 4) frame
    camera -> model space for report.frames_used; floor (4,) plane n.x + d = 0 with
    n up, or None when no floor was seen. rest_pose: what fusion in the rest pose did
    (core.canonical; None when switched off).
    """

    vertices: np.ndarray
    faces: np.ndarray
    report: ReconstructionReport
    poses: np.ndarray
    floor: np.ndarray | None = None
    rest_pose: CanonicalResult | None = None

    @property
    def messages(self) -> tuple[str, ...]:
        """What the user should know: frames left out, then warnings."""
        return tuple(f"turntable frame {f} left out: {r}" for f, r in self.report.frames_rejected) \
            + self.report.warnings


# ----------------------------------------------------------------------------------
# the whole stage

def reconstruct_body(capture: Capture, settings: ReconstructSettings = ReconstructSettings(),
                     progress: Progress | None = None) -> BodyReconstruction:
    """Register, fuse and close the turntable frames of ``capture`` into one body mesh.

    progress(fraction in [0, 1], message) -> True to cancel (raises Cancelled). It is
    called often (every frame) with one message per stage.
    Raises DepthPoseError when the capture cannot give a sound body (too few usable
    frames, far less than a full turn); softer problems go to report.warnings.
    """
    import open3d as o3d
    before = o3d.utility.get_max_threads()
    if settings.threads is not None:
        o3d.utility.set_max_threads(int(settings.threads))
    try:
        return _reconstruct(capture, settings, progress)
    finally:
        o3d.utility.set_max_threads(before)


def _reconstruct(capture: Capture, settings: ReconstructSettings,
                 progress: Progress | None) -> BodyReconstruction:
    frames = capture.turntable
    if not frames:
        raise DepthPoseError(f"{capture.root / 'turntable'}: no turntable frames; the "
                             "reconstruction needs a 360-degree turn of the subject")
    tick = _Ticker(progress)
    seconds: dict[str, float] = {}
    warnings: list[str] = []
    rejected: list[tuple[int, str]] = []
    intr = capture.intrinsics

    chosen = select_frames(len(frames), settings.max_frames)
    # 1. clean
    t0 = time.perf_counter()
    tick(0.0, f"cleaning {len(chosen)} of {len(frames)} turntable frames")
    spread = [chosen[int(j)] for j in np.linspace(0, len(chosen) - 1,
                                                  min(settings.background_frames, len(chosen)))]
    depths, unreadable = {}, {}
    for i in spread:                     # an unreadable frame is left out, not fatal
        try:
            depths[i] = capture.depth(frames[i])
        except DepthPoseError as exc:
            unreadable[i] = str(exc)
    if not depths:
        raise DepthPoseError(f"{capture.root / 'turntable'}: none of the frames sampled to find "
                             f"the floor and walls can be read; the first: "
                             f"{next(iter(unreadable.values()))}")
    readings = np.concatenate([d[d > 0] for d in depths.values()])
    median_reading = float(np.median(readings)) if len(readings) else float("nan")
    # the standard-pose tracker skeleton (turntable frame 0), if any, tells the floor
    skeleton0 = None
    if frames[0].skeleton is not None:
        try:
            skeleton0 = capture.skeleton(frames[0]).joints
        except DepthPoseError:
            pass
    background = fit_background(list(depths.values()), intr, settings.clean,
                                up=skeleton_up(skeleton0))
    cleaned: dict[int, FrameView] = {}

    def view(cf: CleanFrame, i: int) -> FrameView:
        return FrameView.of(cf, settings.icp_fraction, settings.clean.sample_flat_weight, i)

    for k, i in enumerate(chosen):
        try:
            if i in unreadable:
                raise DepthPoseError(unreadable[i])
            depth = depths.pop(i) if i in depths else capture.depth(frames[i])
            cleaned[i] = view(clean_frame(depth, intr, background, settings.clean, seed=i,
                                          skeleton=skeleton0 if i == 0 else None), i)
        except NoPersonError as exc:
            rejected.append((frames[i].index, f"{frames[i].depth.name}: {exc}"))
        except DepthPoseError as exc:      # unreadable (8-bit, other size, truncated, ...)
            rejected.append((frames[i].index, str(exc)))
        tick(0.2 * (k + 1) / len(chosen), f"cleaning {len(chosen)} of {len(frames)} turntable frames")
    if cleaned:
        # the subject turns on the spot: a "person" far from where it stands in most
        # frames is an object (a chair in a frame the subject is out of). Clean such
        # frames again favouring that place; if still nothing is there, leave them out.
        median = np.median(np.array([cf.centroid for cf in cleaned.values()]), axis=0)
        for i in [i for i, cf in cleaned.items()
                  if np.linalg.norm(cf.centroid - median) > settings.max_person_offset]:
            again = None
            try:
                again = clean_frame(capture.depth(frames[i]), intr, background, settings.clean,
                                    prior=median, seed=i)
            except NoPersonError:
                pass
            if again is not None and np.linalg.norm(again.centroid - median) <= settings.max_person_offset:
                cleaned[i] = view(again, i)
                continue
            off = np.linalg.norm(cleaned.pop(i).centroid - median)
            rejected.append((frames[i].index, f"{frames[i].depth.name}: no person in view (the "
                             f"only object found is {off:.2f} m from where the subject stands "
                             "in the other frames)"))
    border = [frames[i].index for i, cf in cleaned.items() if cf.touches_border]
    seconds["clean"] = time.perf_counter() - t0
    if border:
        warnings.append(f"the subject reaches the image border in {len(border)} frames "
                        f"(first {border[0]}): parts of the body may be out of view and are "
                        "closed by guesswork; step back or re-aim the camera")
    if len(cleaned) < settings.min_frames:
        hint = ("Check the subject stands in view within the depth range "
                f"{intr.depth_min}-{intr.depth_max} m")
        if not intr.depth_min <= median_reading <= intr.depth_max:
            hint = (f"The readings lie at a median of {median_reading:.3g} m, outside the depth "
                    f"range {intr.depth_min}-{intr.depth_max} m: check depth_scale (metres per "
                    f"stored unit, {intr.depth_scale} now) in intrinsics.json")
        raise DepthPoseError(
            f"{capture.root / 'turntable'}: only {len(cleaned)} of {len(chosen)} frames show a "
            f"person ({len(rejected)} empty); need at least {settings.min_frames} to reconstruct. "
            + hint)

    # 2. register
    t0 = time.perf_counter()
    reg = register_turntable(cleaned, background, settings, tick)
    seconds["register"] = time.perf_counter() - t0
    for i, why in reg.rejected:
        rejected.append((frames[i].index, f"{frames[i].depth.name}: {why}"))
    rejected.sort()
    warnings.extend(reg.warnings)
    used = sorted(reg.poses)
    if used and used[0] != 0 and reg.step is not None:
        # turntable frame 0 holds no usable view: place the model in its camera space by
        # running the steady turn back from the first registered frame
        gap = max(1, int(round(used[0] / reg.spacing)))
        P0 = np.linalg.matrix_power(np.linalg.inv(reg.step), gap)
        back = np.linalg.inv(P0)
        reg.poses = {i: back @ P for i, P in reg.poses.items()}
        warnings.append(f"turntable frame 0 is not usable: the model is placed in its camera "
                        f"space by running the turn back {_angle_deg(P0):.1f} degrees from frame "
                        f"{frames[used[0]].index}")
    if len(used) < settings.min_frames:
        raise DepthPoseError(
            f"{capture.root / 'turntable'}: only {len(used)} frames registered; the others "
            "did not align with their neighbours. Check intrinsics.json (fx, fy, cx, cy) and "
            "that the subject turns slowly and steadily")
    turn = reg.turn_deg
    drift = reg.loop_drift_deg
    if drift is not None and drift > settings.max_loop_drift_deg:
        raise DepthPoseError(
            f"{capture.root}: the turn does not close: the frames registered one after another "
            f"add up to {turn:.0f} degrees, and closing the loop needs a {drift:.1f}-degree "
            "correction (normal: 1-2). The camera intrinsics are probably wrong: check fx, "
            f"fy, cx, cy in {capture.root / 'intrinsics.json'} (without the file, Kinect v2 "
            "defaults are assumed); or the subject stepped away during the turn")
    if drift is not None and drift > settings.warn_loop_drift_deg:
        warnings.append(f"closing the turn needed a {drift:.1f}-degree correction (normal: 1-2): "
                        "check fx, fy, cx, cy in intrinsics.json, and that the subject turns "
                        "on the spot")
    if turn < settings.fail_turn_deg:
        raise DepthPoseError(
            f"{capture.root / 'turntable'}: the registered frames cover only {turn:.0f} degrees "
            f"of the turn ({len(used)} frames); a complete body needs the subject to turn a "
            "full 360 degrees in front of the camera")
    if turn < settings.min_turn_deg:
        warnings.append(f"the turn covers only {turn:.0f} degrees: the unseen side of the body "
                        "is closed by guesswork; capture a full 360-degree turn")

    # 3. fuse
    t0 = time.perf_counter()
    tick(0.6, f"fusing {len(used)} frames")
    points, normals = fuse_tsdf([cleaned[i] for i in used], [reg.poses[i] for i in used],
                                intr, settings)
    seconds["fuse"] = time.perf_counter() - t0

    # 4. close, clean up, decimate
    t0 = time.perf_counter()
    tick(0.75, "closing the surface")
    floor = background.floor_plane
    vertices, faces = close_surface(points, normals, floor, settings)
    tick(0.9, "decimating")
    vertices, faces = finish_mesh(vertices, faces, settings.target_vertices)
    seconds["mesh"] = time.perf_counter() - t0

    # 5. a subject who moved while turning: fuse again in the rest pose (core/canonical)
    canon = None
    if settings.canonical.mode != "off":
        t0 = time.perf_counter()
        views = [TurntableView(cleaned[i].points, cleaned[i].normals, reg.poses[i]) for i in used]

        def surface(p, n):
            v, f = close_surface(p, n, floor, settings)
            return finish_mesh(v, f, settings.target_vertices)

        def distance(va, fa, vb, fb):
            return chamfer_distance(va, fa, vb, fb, n=20000)["chamfer"]

        try:
            canon = fuse_in_rest_pose(vertices, faces, views, intr, settings.canonical, turn,
                                      tracker=skeleton0 if used[0] == 0 else None,
                                      tick=lambda f, m: tick(0.92 + 0.07 * f, m),
                                      surface=surface, distance=distance,
                                      up=None if floor is None else floor[:3])
        except Cancelled:
            raise
        except DepthPoseError as exc:      # the rig cannot be embedded in this model
            warnings.append(f"the model could not be rigged to fuse it in the subject's rest "
                            f"pose ({exc}); it is fused rigidly")
        if canon is not None:
            vertices, faces = canon.vertices, canon.faces
            warnings.extend(_drift_warnings(canon, settings.canonical))
            out = {used[k] for k, _ in canon.rejected}
            for k, why in canon.rejected:
                rejected.append((frames[used[k]].index, f"{frames[used[k]].depth.name}: {why}"))
            rejected.sort()
            used = [i for i in used if i not in out]
        seconds["rest_pose"] = time.perf_counter() - t0
    checks = mesh_checks(vertices, faces)
    if not checks["watertight"]:
        warnings.append("the final mesh is not watertight (see edge_manifold / components)")
    seconds["total"] = sum(seconds.values())
    report = ReconstructionReport(
        frames_total=len(frames), frames_used=tuple(frames[i].index for i in used),
        frames_rejected=tuple(rejected), turn_deg=turn, loop_closed=reg.loop_closed,
        loop_drift_deg=reg.loop_drift_deg, icp_rmse_mm=reg.rmse_mm, axis_tilt_deg=reg.axis_tilt_deg,
        vertices=len(vertices), faces=len(faces), seconds=seconds, warnings=tuple(warnings),
        drift_mm=canon.drift_mm or None if canon is not None else None,
        rest_pose_fusion=bool(canon is not None and canon.applied), **checks)
    tick(1.0, "done")
    return BodyReconstruction(vertices=vertices, faces=faces, report=report,
                              poses=np.array([reg.poses[i] for i in used]), floor=floor,
                              rest_pose=canon)


#: What to ask of a subject who moved too much while turning.
ASK_SUBJECT = ("ask the subject to hold the arms still a hand's width from the body, to look "
               "at one point ahead, and to keep the weight on both feet while turning")


def _drift_warnings(canon: CanonicalResult, cs: CanonicalSettings) -> list[str]:
    """Warnings on how much the subject moved (limbs beyond what fusion corrects,
    frames left out)."""
    from .canonical import SKIP_LIMBS

    out = []
    # fused in the rest pose: beyond what that corrects; fused rigidly: beyond what a
    # still subject measures (the head and arms; the legs' one-view fit error is as
    # large as a weight shift)
    limit = cs.warn_drift_mm if canon.applied else cs.skip_drift_mm
    limbs = canon.drift_mm if canon.applied else {k: canon.drift_mm[k] for k in SKIP_LIMBS
                                                   if k in canon.drift_mm}
    beyond = {k: v for k, v in limbs.items() if v > limit}
    if beyond:
        what = ", ".join(f"{k} {v:.0f} mm" for k, v in sorted(beyond.items(), key=lambda kv: -kv[1]))
        how = (f"fusion in the rest pose corrects up to about {limit:.0f} mm" if canon.applied
               else f"the turn is fused rigidly, which assumes under {limit:.0f} mm; "
                    "--rest-pose on fuses it in the rest pose")
        out.append(f"the subject moved while turning ({what}; {how}): parts of the body may "
                   f"be doubled or thickened; {ASK_SUBJECT}")
    if canon.rejected:
        out.append(f"{len(canon.rejected)} turntable frames moved too much to be explained by "
                   f"a pose of the body and are left out; {ASK_SUBJECT}")
    out.extend(n for n in canon.notes if "cannot be explained" in n)
    return out


class _Ticker:
    def __init__(self, progress: Progress | None):
        self.progress = progress

    def __call__(self, fraction: float, message: str) -> None:
        if self.progress is not None and self.progress(float(min(max(fraction, 0.0), 1.0)), message):
            raise Cancelled(f"reconstruction cancelled ({message})")


def select_frames(n: int, max_frames: int | None) -> list[int]:
    """Frame positions to use: all, or max_frames evenly spaced (even in angle for a
    steady turn)."""
    if max_frames is None or n <= max_frames:
        return list(range(n))
    return sorted(set(np.floor(np.arange(max_frames) * n / max_frames).astype(int).tolist()))


# ----------------------------------------------------------------------------------
# registration

@dataclass(frozen=True)
class FrameView:
    """What the reconstruction keeps of one cleaned frame (compact, float32).

    src_points/src_normals (K, 3): curvature-weighted ICP sample; points/normals
    (N, 3): all person points (ICP target); depth (h, w) m: the cleaned depth crop at
    pixel offset ``origin`` (v0, u0) for TSDF fusion; centroid (3,); touches_border.
    """

    src_points: np.ndarray
    src_normals: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    depth: np.ndarray
    origin: tuple[int, int]
    centroid: np.ndarray
    touches_border: bool

    @staticmethod
    def of(cf: CleanFrame, fraction: float, flat_weight: float, seed: int) -> "FrameView":
        n = len(cf.points)
        k = min(n, max(ICP_MIN_SOURCE_POINTS, int(fraction * n)))
        sel = np.arange(n) if k >= n else curvature_sample(cf.curvature, k / n, flat_weight, seed)
        rows = np.flatnonzero(cf.mask.any(axis=1))
        cols = np.flatnonzero(cf.mask.any(axis=0))
        crop = cf.depth[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        f32 = np.float32
        return FrameView(cf.points[sel].astype(f32), cf.normals[sel].astype(f32),
                         cf.points.astype(f32), cf.normals.astype(f32), crop.copy(),
                         (int(rows[0]), int(cols[0])), cf.centroid, cf.touches_border)


@dataclass
class Registration:
    """poses: frame -> (4, 4) its camera -> model space (the first registered frame's);
    rejected: (frame, reason); step: (4, 4) motion over one frame spacing, P_next =
    P_prev @ step (None if no two neighbours registered); spacing: frames between
    neighbours."""

    poses: dict
    rejected: list
    turn_deg: float
    loop_closed: bool
    loop_drift_deg: float | None
    rmse_mm: float
    axis_tilt_deg: float | None = None
    warnings: list = field(default_factory=list)
    step: np.ndarray | None = None
    spacing: int = 1


def _cloud(points: np.ndarray, normals: np.ndarray | None = None):
    import open3d as o3d
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        np.ascontiguousarray(points, dtype=np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, dtype=np.float64))
    return pc


def _icp(source, target, init: np.ndarray, distances, max_iter: int = ICP_MAX_ITERATIONS):
    """Coarse-to-fine point-to-plane ICP (Tukey loss). Returns (T 4x4, fitness, rmse)."""
    import open3d as o3d
    reg = o3d.pipelines.registration
    T = init
    res = None
    for dist in distances:
        est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=dist))
        res = reg.registration_icp(source, target, dist, T, est,
                                   reg.ICPConvergenceCriteria(ICP_CONVERGENCE, ICP_CONVERGENCE,
                                                              max_iter))
        T = res.transformation
    return np.asarray(T), float(res.fitness), float(res.inlier_rmse)


def _turn_about(axis: np.ndarray, centre: np.ndarray, degrees: float) -> np.ndarray:
    """(4, 4) rotation by ``degrees`` about the line through ``centre`` along ``axis``."""
    from scipy.spatial.transform import Rotation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(degrees) * axis).as_matrix()
    T[:3, 3] = centre - T[:3, :3] @ centre
    return T


def _angle_deg(T: np.ndarray) -> float:
    c = (np.trace(T[:3, :3]) - 1) / 2
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _axis(T: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    v = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else np.zeros(3)


def register_turntable(cleaned: dict, background: Background, settings: ReconstructSettings,
                       tick: Callable[[float, str], None] = lambda f, m: None) -> Registration:
    """Poses of the cleaned frames (position -> FrameView) in the space of the first.

    Frame-to-model ICP with a constant-angular-velocity start; a frame that fails
    (fitness below min_icp_fitness or RMSE above max_icp_rmse, also from a plain
    previous-pose start) is rejected. Then loop-closure edges after a full turn and
    a pose-graph optimisation.
    """
    import open3d as o3d
    reg = o3d.pipelines.registration
    keys = sorted(cleaned)
    src = {i: _cloud(cleaned[i].src_points, cleaned[i].src_normals) for i in keys}
    tgt = {i: (cleaned[i].points, cleaned[i].normals) for i in keys}
    poses = {keys[0]: np.eye(4)}
    rel_rmse = []
    rejected = []
    order = [keys[0]]
    step = None                      # motion over one frame spacing (constant angular velocity)
    spacing = int(np.min(np.diff(keys))) if len(keys) > 1 else 1
    turned = {keys[0]: 0.0}          # degrees turned so far (unsigned)
    edges = []  # (source pos, target pos, T source->target, info)
    for n_done, i in enumerate(keys[1:], 1):
        prev = order[-1]
        gap = max(1, int(round((i - prev) / spacing)))
        predicted = poses[prev] if step is None else poses[prev] @ np.linalg.matrix_power(step, gap)
        # model: up to model_frames earlier frames spread over the last model_angle_deg of
        # the turn (long baselines: the drift per registration does not grow with the
        # frame rate)
        recent = [p for p in order if turned[prev] - turned[p] <= settings.model_angle_deg]
        if len(recent) > settings.model_frames:
            pick = np.unique(np.round(np.linspace(0, len(recent) - 1, settings.model_frames)))
            recent = [recent[int(k)] for k in pick]
        model = _model_cloud([tgt[p] for p in recent], poses, recent, settings)
        best = None
        for init in ([predicted, poses[prev]] if step is not None else [predicted]):
            T, fit, rmse = _icp(src[i], model, init, settings.icp_distances)
            if best is None or (fit, -rmse) > (best[1], -best[2]):
                best = (T, fit, rmse)
            if fit >= settings.min_icp_fitness and rmse <= settings.max_icp_rmse:
                break
        T, fit, rmse = best
        tick(0.2 + 0.3 * n_done / max(1, len(keys) - 1), f"registering {len(keys)} frames")
        if fit < settings.min_icp_fitness or rmse > settings.max_icp_rmse:
            rejected.append((i, f"did not register (ICP fitness {fit:.2f}, RMSE {rmse * 1000:.1f} mm)"))
            continue
        jump = _angle_deg(np.linalg.inv(predicted) @ T)
        if step is not None and jump > settings.max_motion_change_deg:
            rejected.append((i, f"did not register: it is {jump:.0f} degrees off the steady turn "
                                "of its neighbours (a frame out of order, or the subject jerked)"))
            continue
        rel = np.linalg.inv(poses[prev]) @ T
        if gap == 1:
            step = rel
        poses[i] = T
        rel_rmse.append(rmse)
        edges.append((prev, i, rel, None))
        order.append(i)
        turned[i] = turned[prev] + _angle_deg(rel)

    # turn angle: unwrapped sum of relative rotations about the mean axis
    axes = np.array([_axis(e[2]) for e in edges]) if edges else np.zeros((0, 3))
    mean_axis = axes.sum(axis=0)
    mean_axis = mean_axis / (np.linalg.norm(mean_axis) + 1e-12)
    theta = {order[0]: 0.0}
    for a, b, rel, _ in edges:
        theta[b] = theta[a] + _angle_deg(rel) * np.sign(_axis(rel) @ mean_axis or 1.0)
    step_deg = float(np.median([abs(theta[b] - theta[a]) for a, b, *_ in edges])) if edges else 0.0
    span = abs(theta[order[-1]] - theta[order[0]]) + step_deg

    # loop closure: frames about one turn apart
    warnings = []
    loops = []
    loop_drift = None
    # the window widens by what the chained turn falls short of 360 degrees (LOOP_*)
    window = max(settings.loop_angle_deg, LOOP_WINDOW_STEPS * step_deg) \
        + min(LOOP_MAX_SHORTFALL_DEG, max(0.0, 360.0 - span))
    if span >= settings.min_turn_deg:
        cands = []
        for i in order:
            for j in order:
                gap = abs(theta[i] - theta[j]) - 360.0
                if theta[i] > theta[j] and abs(gap) <= window and i != j:
                    cands.append((abs(gap), i, j))
        cands.sort()
        picked = []
        for _, i, j in cands:
            if len(picked) >= settings.max_loop_edges:
                break
            if any(abs(theta[i] - theta[p]) < LOOP_EDGE_SPACING_STEPS * step_deg
                   for p, _ in picked):
                continue
            picked.append((i, j))
        drifts = []
        corrections = [np.eye(4)]      # after a failure, also try turning the loop a bit
        for i, j in picked:
            # target: frame j and its neighbours in model space (a wider view than j alone)
            k = order.index(j)
            near = order[max(0, k - 1):k + 2]
            target = _model_cloud([tgt[p] for p in near], poses, near, settings)
            centre = poses[j][:3, :3] @ tgt[j][0].mean(axis=0) + poses[j][:3, 3]
            starts = corrections if loops else corrections + [
                _turn_about(mean_axis, centre, d) for d in LOOP_RETRY_TURNS_DEG]
            for C in starts:
                T, fit, rmse = _icp(src[i], target, C @ poses[i], settings.icp_distances)
                if fit >= settings.min_icp_fitness and rmse <= settings.max_icp_rmse:
                    loops.append((i, j, np.linalg.inv(poses[j]) @ T))
                    drifts.append(_angle_deg(np.linalg.inv(poses[i]) @ T))
                    corrections = [C]
                    break
        if loops:
            loop_drift = float(np.median(drifts))
        else:
            warnings.append(f"the turn did not close: the registered frames add up to {span:.0f} "
                            "degrees, but the frames one turn apart do not align, so the drift of "
                            "the turn stays uncorrected and the model may be distorted; check fx, "
                            "fy, cx, cy in intrinsics.json, and that the subject keeps still "
                            "while turning")
    # pose graph
    tick(0.5, "closing the loop" if loops else "registered")
    if loops:
        graph = reg.PoseGraph()
        index = {p: k for k, p in enumerate(order)}
        for p in order:
            graph.nodes.append(reg.PoseGraphNode(poses[p]))
        info_pts = {p: _cloud(*tgt[p]) for p in order}
        for a, b, rel, _ in edges:
            # edge transformation maps the target node's frame into the source node's
            info = reg.get_information_matrix_from_point_clouds(
                src[b], info_pts[a], settings.icp_distances[-1], rel)
            graph.edges.append(reg.PoseGraphEdge(index[b], index[a], rel, info, uncertain=False))
        for i, j, T in loops:
            info = reg.get_information_matrix_from_point_clouds(
                src[i], info_pts[j], settings.icp_distances[-1], T)
            graph.edges.append(reg.PoseGraphEdge(index[i], index[j], T, info, uncertain=True))
        opt = reg.GlobalOptimizationOption(max_correspondence_distance=settings.icp_distances[-1],
                                           edge_prune_threshold=POSE_GRAPH_EDGE_PRUNE,
                                           preference_loop_closure=POSE_GRAPH_LOOP_PREFERENCE,
                                           reference_node=0)
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                    reg.GlobalOptimizationConvergenceCriteria(), opt)
        for p in order:
            poses[p] = np.asarray(graph.nodes[index[p]].pose)
        ref = np.linalg.inv(poses[order[0]])
        poses = {p: ref @ P for p, P in poses.items()}
    # the subject turns about the vertical: the axis should stand on the floor
    tilt = None
    floor = background.floor_plane
    if floor is not None and np.linalg.norm(mean_axis) > 0.5:
        tilt = float(np.degrees(np.arccos(min(1.0, abs(float(mean_axis @ floor[:3]))))))
        if tilt > settings.max_axis_tilt_deg:
            warnings.append(f"the subject turns about an axis {tilt:.0f} degrees off the floor's "
                            "vertical: the turntable or the subject tilts, or intrinsics.json "
                            "(fx, fy, cx, cy) is wrong")
    rmse_mm = 1000 * float(np.median(rel_rmse)) if rel_rmse else float("nan")
    return Registration(poses=poses, rejected=rejected, turn_deg=float(span),
                        loop_closed=bool(loops), loop_drift_deg=loop_drift, rmse_mm=rmse_mm,
                        axis_tilt_deg=tilt, warnings=warnings, step=step, spacing=spacing)


def _model_cloud(recent, poses, order, settings):
    """Target cloud: the last frames in model space with normals, each thinned so the
    model holds about one frame's worth of points (a cheaper KD-tree per ICP)."""
    frames = order[-len(recent):]
    k = len(recent)
    pts = np.concatenate([(q[j::k] @ poses[p][:3, :3].T) + poses[p][:3, 3]
                          for j, (p, (q, _)) in enumerate(zip(frames, recent))])
    nrm = np.concatenate([n[j::k] @ poses[p][:3, :3].T
                          for j, (p, (_, n)) in enumerate(zip(frames, recent))])
    return _cloud(pts, nrm)


# ----------------------------------------------------------------------------------
# fusion and surface

def fuse_tsdf(frames: list[FrameView], poses: list[np.ndarray], intrinsics: Intrinsics,
              settings: ReconstructSettings):
    """Integrate the cleaned depth crop of each frame at its pose into a VoxelBlockGrid TSDF.

    Returns the fused surface (zero crossings) as points (N, 3) and outward normals
    (N, 3) from the TSDF gradient, model space.
    """
    import open3d as o3d
    import open3d.core as o3c
    dev = o3c.Device("CPU:0")
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"), attr_dtypes=(o3c.float32, o3c.float32),
        attr_channels=((1), (1)), voxel_size=settings.voxel_size,
        block_resolution=TSDF_BLOCK_RESOLUTION, block_count=TSDF_BLOCK_COUNT, device=dev)
    K = o3c.Tensor(np.array([[intrinsics.fx, 0, intrinsics.cx], [0, intrinsics.fy, intrinsics.cy],
                             [0, 0, 1]]), o3c.float64)
    depth_max = float(max(fv.depth.max() for fv in frames)) + TSDF_DEPTH_MARGIN
    full = np.zeros((intrinsics.height, intrinsics.width), np.float32)
    for fv, P in zip(frames, poses):
        full[:] = 0
        (v0, u0), (h, w) = fv.origin, fv.depth.shape
        full[v0:v0 + h, u0:u0 + w] = fv.depth
        img = o3d.t.geometry.Image(o3c.Tensor(full))
        ext = o3c.Tensor(np.linalg.inv(P), o3c.float64)
        blocks = vbg.compute_unique_block_coordinates(img, K, ext, 1.0, depth_max,
                                                      settings.trunc_voxels)
        vbg.integrate(blocks, img, K, ext, 1.0, depth_max, settings.trunc_voxels)
    cloud = vbg.extract_point_cloud()
    return (cloud.point.positions.numpy().astype(np.float64),
            cloud.point.normals.numpy().astype(np.float64))


def sole_points(points: np.ndarray, floor: np.ndarray, spacing: float = 0.005,
                band: float = 0.04, erode: int = 3):
    """Points on the floor under the feet, normals pointing down (out of the body).

    The feet's footprint is where the fused surface comes within ``band`` of the
    floor, rasterised at ``spacing``, filled, and shrunk by ``erode`` cells (a sole is
    rounded: it touches the floor inside the foot's outline). points (N, 3) m; floor (4,) with
    the normal up. Returns (M, 3) points, (M, 3) normals.
    """
    from scipy import ndimage
    n, d = floor[:3], floor[3]
    h = points @ n + d
    low = points[h < band]
    if len(low) < 10:
        return np.zeros((0, 3)), np.zeros((0, 3))
    e1 = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    uv = np.column_stack([low @ e1, low @ e2])
    lo = uv.min(axis=0) - 2 * spacing
    ij = np.floor((uv - lo) / spacing).astype(int)
    shape = ij.max(axis=0) + 3
    grid = np.zeros(shape, bool)
    grid[ij[:, 0], ij[:, 1]] = True
    grid = ndimage.binary_closing(grid, iterations=2)
    grid = ndimage.binary_fill_holes(grid)
    grid = ndimage.binary_erosion(grid, iterations=erode)
    ci, cj = np.nonzero(grid)
    u = lo[0] + (ci + 0.5) * spacing
    v = lo[1] + (cj + 0.5) * spacing
    base = -d * n
    pts = base + u[:, None] * e1 + v[:, None] * e2
    return pts, np.tile(-n, (len(pts), 1))


def close_surface(points: np.ndarray, normals: np.ndarray, floor: np.ndarray | None,
                  settings: ReconstructSettings):
    """Watertight surface through the fused points: screened Poisson with the soles
    added on the floor; vertices Poisson puts below the floor are pressed onto it.

    Returns vertices (V, 3), faces (F, 3) of the largest component.
    """
    import open3d as o3d
    pts, nrm = points, normals
    if floor is not None:
        sp, sn = sole_points(points, floor,
                             band=settings.clean.plane_distance + SOLE_BAND_MARGIN)
        pts = np.concatenate([pts, sp])
        nrm = np.concatenate([nrm, sn])
    pc = _cloud(pts, nrm)
    pc = pc.voxel_down_sample(settings.voxel_size * POISSON_SAMPLE_VOXELS)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            pc, depth=settings.poisson_depth, scale=POISSON_SCALE, linear_fit=False,
            n_threads=settings.threads or -1)
    mesh = largest_component(mesh)
    v = np.asarray(mesh.vertices).copy()
    if floor is not None:
        h = v @ floor[:3] + floor[3]
        below = h < 0
        v[below] -= h[below, None] * floor[:3]
    return repair_closed(v, np.asarray(mesh.triangles).astype(np.int32))
