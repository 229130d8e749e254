"""End to end: capture folder -> complete body -> rig -> a fitted pose per frame.

``run_pipeline`` is what ``fit CAPTURE --out OUT`` (python -m and blender -c) and the
Blender operators call. It writes the results folder as it goes (results.json stays
whole after every frame), goes on with the next frame when one fails (its entry gets
``"error"``), reports progress through ``progress(fraction, message) -> bool`` and
stops cleanly when that returns True (cancel).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import skeleton as sk
from .capture import Capture, FrameFiles, open_capture
from .errors import DepthPoseError
from .fit import FitModel, FitSettings, FrameFit, fit_frame
from .initial import choose_start
from .results import FrameResult, ResultsFolder

Progress = Callable[[float, str], bool]


class Cancelled(DepthPoseError):
    """The user cancelled the run; what was done so far is written."""


@dataclass(frozen=True)
class PipelineSettings:
    """Settings of every stage. ``fit`` holds the solver and correspondence choice."""

    fit: FitSettings = field(default_factory=FitSettings)
    weights: str = "bone_heat"          # or "joint_contour"
    max_influences: int = 4
    smooth: float = 0.0                 # temporal filter strength (frames); 0 = off
    write_completed: bool = True


@dataclass(frozen=True)
class PipelineReport:
    """What a run did: counts, mean RMSE (m), seconds, messages for the user, and what
    it made: the rig, one FrameFit (or None) per pose frame, the floor plane (4,) in
    camera space (n . x + d = 0, n up) or None."""

    frames: int
    fitted: int
    failed: int
    mean_rmse: float
    seconds: float
    messages: tuple[str, ...] = ()
    rig: object = None
    fits: tuple = ()
    floor_plane: np.ndarray | None = None


def _stage(progress: Progress | None, start: float, end: float):
    """A progress callback for a sub-stage mapped onto [start, end] of the whole."""
    def report(fraction: float, message: str) -> bool:
        if progress is None:
            return False
        return bool(progress(start + (end - start) * min(max(fraction, 0.0), 1.0), message))
    return report


def run_pipeline(capture_dir: Path, out_dir: Path, settings: PipelineSettings = PipelineSettings(),
                 overwrite: bool = False, progress: Progress | None = None,
                 rig_dir: Path | None = None) -> PipelineReport:
    """Reconstruct, rig and fit every pose frame of a capture; write OUT (CAPTURE_FORMAT.md).

    rig_dir: a rig folder (``rig MESH --out DIR``) or an earlier fit's results folder to
    fit with, instead of reconstructing and rigging the turntable (then not needed).
    """
    t0 = time.perf_counter()
    capture = open_capture(capture_dir, require_turntable=rig_dir is None)
    messages: list[str] = []
    if rig_dir is not None:
        if Path(rig_dir).resolve() == Path(out_dir).resolve():
            raise DepthPoseError(f"{out_dir}: is the rig folder itself; choose another --out "
                                 "so the rig is kept as it is")
        rig = load_rig(rig_dir, settings, messages)
        results = ResultsFolder(out_dir, overwrite=overwrite)
        fit_start = 0.05
    else:
        from .reconstruct import reconstruct_body
        from .rig import build_rig

        results = ResultsFolder(out_dir, overwrite=overwrite)
        body = reconstruct_body(capture, progress=_stage(progress, 0.0, 0.4))
        messages += list(getattr(body, "messages", ()))
        tracker = _standard_pose_skeleton(capture, messages)
        if _stage(progress, 0.4, 0.5)(0.0, "building the rig"):
            raise Cancelled("cancelled before the rig was built")
        rig = build_rig(body.vertices, body.faces, tracker, weights=settings.weights,
                        max_influences=settings.max_influences)
        messages += list(getattr(rig, "notes", ()))
        fit_start = 0.5
    write_model(results, rig, source=str(Path(rig_dir).resolve()) if rig_dir is not None
                else str(Path(capture_dir).resolve()))

    background = pose_background(capture, messages)
    fits = fit_sequence(capture, rig, background, settings, results,
                        progress=_stage(progress, fit_start, 1.0))
    fitted = [f for f in fits if f is not None]
    rmse = float(np.mean([f.rmse for f in fitted])) if fitted else float("nan")
    return PipelineReport(frames=len(capture.poses), fitted=len(fitted),
                          failed=len(capture.poses) - len(fitted), mean_rmse=rmse,
                          seconds=time.perf_counter() - t0, messages=tuple(messages),
                          rig=rig, fits=tuple(fits), floor_plane=background.floor_plane)


def load_rig(rig_dir: Path, settings: PipelineSettings = PipelineSettings(),
             messages: list[str] | None = None):
    """A saved rig (rig folder or results folder), turned to face the camera as the
    fit's starts expect (core.rigfolder.canonical_rig). Returns the Rig."""
    from .rigfolder import canonical_rig, read_rig_folder

    folder = read_rig_folder(rig_dir, weights=settings.weights)
    rig, _ = canonical_rig(folder.rig, folder.up, folder.front)
    if messages is not None:
        messages += list(folder.notes)
        messages.append(f"fitted with the rig in {folder.root} ({len(rig.rest_vertices)} "
                        "vertices); model.ply and rest_joints are written facing the camera")
    return rig


def write_model(results: ResultsFolder, rig, source: str = "") -> None:
    """The results folder's model: model.ply, results.json's model entry, and rig.json
    with weights.npz beside them, so the results folder can be reused as a rig."""
    from .rigfolder import CAMERA_FRONT, CAMERA_UP, write_rig_files

    results.set_model(rig.rest_vertices, rig.faces, rig.rest_joints)
    up = rig.up if rig.up is not None else CAMERA_UP
    front = rig.front if rig.front is not None else CAMERA_FRONT
    write_rig_files(results.root, rig, up, front, source=source)


def pose_background(capture: Capture, messages: list[str] | None = None, count: int = 3):
    """Floor and wall planes, depth noise and static background for the pose frames
    (static camera), from the first ``count`` pose frames that can be read (unreadable
    ones are skipped: their own entries report the problem later); the first tracker
    skeleton's vertical, if any, tells the floor."""
    from .clean import NO_BACKGROUND, fit_background, skeleton_up

    depths = []
    up = None                       # the tracker's vertical finds the floor in any tilt
    for frame in capture.poses:
        try:
            depth = capture.depth(frame)
        except DepthPoseError:
            continue
        if (depth > 0).any():
            depths.append(depth)
            if up is None:
                up = skeleton_up(_frame_tracker(capture, frame)[0])
        if len(depths) == count:
            break
    if not depths:
        if messages is not None:
            messages.append("no readable pose frame to find the floor and walls in")
        return NO_BACKGROUND
    return fit_background(depths, capture.intrinsics, up=up)


def _standard_pose_skeleton(capture: Capture, messages: list[str]) -> np.ndarray | None:
    """The turntable's first tracker skeleton (18, 3) m, or None (embed from geometry)."""
    first = capture.turntable[0]
    if first.skeleton is None:
        messages.append("no turntable/skeleton_0000.json: joints placed from the body's shape alone")
        return None
    try:
        skel = capture.skeleton(first)
    except DepthPoseError as exc:
        messages.append(f"{exc}; joints placed from the body's shape alone")
        return None
    return skel.joints


def fit_sequence(capture: Capture, rig, background, settings: PipelineSettings,
                 results: ResultsFolder | None = None, progress: Progress | None = None
                 ) -> list[FrameFit | None]:
    """Fit every pose frame in order, warm-starting from the previous fit.

    Each frame's entry is written as soon as it is done; a frame that fails keeps an
    entry with ``error`` and the run goes on. With ``settings.smooth`` > 0 the fitted
    poses are then filtered over time (core.temporal) and their entries rewritten.
    Returns one FrameFit (or None) per frame.
    """
    from .clean import CleanSettings, NoPersonError, clean_frame, is_plausible_person

    model = FitModel(rig, settings.fit)
    fits: list[FrameFit | None] = []
    frame_data: dict[int, tuple[np.ndarray, np.ndarray]] = {}     # for re-scoring smoothed poses
    records: dict[int, FrameResult] = {}
    previous = None
    prior_centre = None
    n = len(capture.poses)
    for k, frame in enumerate(capture.poses):
        if progress is not None and progress(k / max(n, 1), f"fitting frame {k + 1} of {n}"):
            raise Cancelled(f"cancelled after {k} of {n} frames")
        t0 = time.perf_counter()
        depth_rel = capture.relative(frame.depth)
        try:
            depth = capture.depth(frame)
            tracker_joints, tracker_note = _frame_tracker(capture, frame)
            # where the person is and how their body runs: the tracker's skeleton, or else
            # the previous fit's, keeps a body the depth splits (a squat) in one piece
            hint = tracker_joints if tracker_joints is not None and np.isfinite(tracker_joints).any() \
                else (previous.joints if previous is not None else None)
            if hint is not None:
                prior_centre = np.nanmean(hint, axis=0)
            cleaned = clean_frame(depth, capture.intrinsics, background, CleanSettings(),
                                  prior=prior_centre, skeleton=hint, surface=False)
            # never fit a wall: the data points themselves must be person-like
            person, why = is_plausible_person(cleaned.points, background.floor_plane,
                                              background.noise, cleaned.touches_border)
            if not person:
                raise NoPersonError(f"{depth_rel}: {why}")
            start = choose_start(model, cleaned.points, capture.intrinsics, tracker_joints,
                                 previous.pose if previous is not None else None, settings.fit)
            result = fit_frame(model, cleaned.points, start.pose, capture.intrinsics, settings.fit,
                               depth=depth, sigma_start=start.sigma_start)
        except DepthPoseError as exc:
            fits.append(None)
            if results is not None:
                results.add_frame(FrameResult(frame=frame.index, depth=depth_rel, error=str(exc),
                                              seconds=time.perf_counter() - t0))
            continue
        notes = list(cleaned.notes) + [f"started from the {start.source}"] + list(start.notes) \
            + list(result.notes)
        if tracker_note:
            notes.append(tracker_note)
        if result.rmse >= result.rmse_init:
            notes.append("the fit did not improve on its start: the start is kept")
        seconds = time.perf_counter() - t0
        fits.append(result)
        previous = result
        prior_centre = cleaned.centroid
        if settings.smooth > 0:
            frame_data[k] = (cleaned.points, depth)
        records[k] = FrameResult(
            frame=frame.index, depth=depth_rel, joints=result.joints,
            init_joints=result.init_joints, rmse_init_m=result.rmse_init, rmse_m=result.rmse,
            iterations=result.iterations, converged=result.converged, seconds=seconds,
            notes=tuple(notes))
        if results is not None:
            results.add_frame(records[k])
            if settings.write_completed:
                results.write_completed(frame.index, completed_body(rig, result), rig.faces)
    if settings.smooth > 0 and settings.fit.solver == "articulated":
        fits = _smooth_sequence(model, capture, fits, frame_data, records, settings, results)
    if progress is not None:
        progress(1.0, f"fitted {sum(f is not None for f in fits)} of {n} frames")
    return fits


def _smooth_sequence(model, capture, fits, frame_data, records, settings, results):
    """Filter each run of consecutive fitted frames over time; re-score and rewrite them."""
    from dataclasses import replace as dc_replace

    from .fit import _energy, voxel_sample
    from .temporal import smooth_poses

    rest = model.rig.rest_joints
    out = list(fits)
    runs, run = [], []
    for k, f in enumerate(fits + [None]):
        if f is not None:
            run.append(k)
        elif run:
            runs.append(run)
            run = []
    for run in runs:
        smoothed = smooth_poses([fits[k].pose for k in run], settings.smooth,
                                np.array([fits[k].rmse for k in run]))
        for k, pose in zip(run, smoothed):
            points, depth = frame_data[k]
            data = points[voxel_sample(points, settings.fit.data_spacing)]
            e = _energy(model, sk.skinning_transforms(rest, pose), data, capture.intrinsics,
                        settings.fit, None, depth)[0]
            joints, _ = sk.forward_kinematics(rest, pose)
            # the fit's own energies stay as they were (never increasing); the entry
            # reports the filtered pose's RMSE
            out[k] = dc_replace(fits[k], pose=pose, joints=joints)
            records[k] = dc_replace(records[k], joints=joints, rmse_m=float(np.sqrt(e)),
                                    notes=records[k].notes + (
                                        f"temporally filtered (sigma {settings.smooth:g} frames)",))
            if results is not None:
                results.add_frame(records[k])
                if settings.write_completed:
                    results.write_completed(records[k].frame, completed_body(model.rig, out[k]),
                                            model.rig.faces)
    return out


def completed_body(rig, result: FrameFit) -> np.ndarray:
    """The complete mesh (V, 3) m driven into a frame's fitted pose (paper 3.3)."""
    if result.free_transforms is not None:
        from .skinning import lbs
        return lbs(rig.rest_vertices, rig.weights, *result.free_transforms)
    return rig.posed_vertices(result.pose)


def _frame_tracker(capture: Capture, frame: FrameFiles) -> tuple[np.ndarray | None, str | None]:
    """The frame's tracker joints (18, 3) m (NaN = absent) or None, and a note."""
    if frame.skeleton is None:
        return None, None
    try:
        skel = capture.skeleton(frame)
    except DepthPoseError as exc:
        return None, f"tracker skeleton ignored: {exc}"
    missing = int((~skel.valid).sum())
    note = f"tracker skeleton lacks {missing} of 18 joints" if missing else None
    return skel.joints, note
