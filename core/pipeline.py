"""End to end: capture folder -> complete body -> rig -> a fitted pose per frame.

``run_pipeline`` is what ``fit CAPTURE --out OUT`` (python -m and blender -c) and the
Blender operators call. It writes the results folder as it goes (results.json stays
whole after every frame), goes on with the next frame when one fails (its entry gets
``"error"``), reports progress through ``progress(fraction, message) -> bool`` and
stops cleanly when that returns True (cancel).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import skeleton as sk
from .capture import Capture, FrameFiles, open_capture
from .errors import DepthPoseError
from .fit import FitModel, FitSettings, FrameFit, fit_frame, voxel_sample
from .initial import choose_start
from .results import FitState, FitTrack, FrameResult, ResultsFolder

Progress = Callable[[float, str], bool]


class Cancelled(DepthPoseError):
    """The user cancelled the run; what was done so far is written."""


@dataclass(frozen=True)
class PipelineSettings:
    """Settings of every stage. ``fit`` holds the solver and correspondence choice."""

    fit: FitSettings = field(default_factory=FitSettings)
    weights: str = "bone_heat"          # or "joint_contour"
    max_influences: int = 4
    smooth: float = 0.0                 # motion cleaning cut-off (Hz, e.g. 5); 0 = off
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
    fits: object = ()                  # core.results.FitTrack: FittedPose or None per frame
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
                 rig_dir: Path | None = None, resume: bool = False) -> PipelineReport:
    """Reconstruct, rig and fit every pose frame of a capture; write OUT (CAPTURE_FORMAT.md).

    rig_dir: a rig folder (``rig MESH --out DIR``) or an earlier fit's results folder to
    fit with, instead of reconstructing and rigging the turntable (then not needed).
    resume: continue OUT, an interrupted run's results folder: its rig and the frames it
    fitted are kept, the rest are fitted as a run straight through would (a folder with
    no run in it is started afresh).
    """
    t0 = time.perf_counter()
    messages: list[str] = []
    if resume and _has_started_run(out_dir):
        return _resume(capture_dir, out_dir, settings, progress, messages, t0)
    capture = open_capture(capture_dir, require_turntable=rig_dir is None, check_headers="any")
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
        write_reconstruction_report(results.root, body, capture)
        tracker = _standard_pose_skeleton(capture, messages)
        if _stage(progress, 0.4, 0.5)(0.0, "building the rig"):
            raise Cancelled("cancelled before the rig was built")
        rig = build_rig(body.vertices, body.faces, tracker, weights=settings.weights,
                        max_influences=settings.max_influences)
        messages += list(getattr(rig, "notes", ()))
        fit_start = 0.5
    write_model(results, rig, source=str(Path(rig_dir).resolve()) if rig_dir is not None
                else str(Path(capture_dir).resolve()))
    state = FitState(results.root, run_settings(settings, capture_dir))
    state.write()

    background = pose_background(capture, messages)
    fits = fit_sequence(capture, rig, background, settings, results,
                        progress=_stage(progress, fit_start, 1.0), state=state)
    return _report(capture, rig, fits, background, messages, t0)


def _report(capture, rig, fits, background, messages, t0) -> "PipelineReport":
    rmses = fits.fitted_rmse()        # fits: a FitTrack (compact; indexing gives poses)
    rmse = float(np.mean(rmses)) if len(rmses) else float("nan")
    unseen = fits.unseen_counts()
    if unseen:
        most = sorted(unseen.items(), key=lambda kv: (-kv[1], sk.JOINT_INDEX[kv[0]]))
        messages.append(f"{fits.frames_with_unseen()} of {len(rmses)} fitted frames have "
                        "joints unseen (outside the image, or no data on their body parts; "
                        "they follow the rig, not the data): " + ", ".join(
                            f"{name} in {c}" for name, c in most) + "; each frame's "
                        "unseen_joints in results.json")
    return PipelineReport(frames=len(capture.poses), fitted=len(rmses),
                          failed=len(capture.poses) - len(rmses), mean_rmse=rmse,
                          seconds=time.perf_counter() - t0, messages=tuple(messages),
                          rig=rig, fits=fits, floor_plane=background.floor_plane)


def run_settings(settings: PipelineSettings, capture_dir: Path) -> dict:
    """What a run's results depend on, as JSON: ``--resume`` refuses other settings."""
    from dataclasses import asdict

    out = {"capture": str(Path(capture_dir).resolve()), "fit": asdict(settings.fit),
           "weights": settings.weights, "max_influences": settings.max_influences,
           "smooth": settings.smooth}
    return json.loads(json.dumps(out, default=str))


def _has_started_run(out_dir: Path) -> bool:
    from .results import FIT_STATE_JSON, RESULTS_JSON

    return (Path(out_dir) / RESULTS_JSON).is_file() or (Path(out_dir) / FIT_STATE_JSON).is_file()


def _resume(capture_dir, out_dir, settings, progress, messages, t0) -> "PipelineReport":
    """Continue an interrupted run in OUT (see run_pipeline)."""
    from .results import FIT_STATE_JSON, MODEL_PLY, RESULTS_JSON, RIG_JSON, WEIGHTS_NPZ
    from .rigfolder import read_rig_folder

    out_dir = Path(out_dir)
    missing = [n for n in (RESULTS_JSON, MODEL_PLY, RIG_JSON, WEIGHTS_NPZ, FIT_STATE_JSON)
               if not (out_dir / n).is_file()]
    if missing:
        raise DepthPoseError(f"{out_dir}: cannot resume: {', '.join(missing)} missing (the run "
                             "stopped before its first frame, or was made by an older "
                             "version); run again with --overwrite")
    state = FitState.read(out_dir)
    wanted = run_settings(settings, capture_dir)
    changed = sorted(k for k in set(wanted) | set(state.settings)
                     if wanted.get(k) != state.settings.get(k))
    if changed:
        raise DepthPoseError(f"{out_dir / FIT_STATE_JSON}: the run was made with other "
                             f"settings ({', '.join(changed)} differ); resume with the same "
                             "options, or start again with --overwrite")
    capture = open_capture(capture_dir, require_turntable=False, check_headers="any")
    rig = read_rig_folder(out_dir, weights=settings.weights).rig   # the run's own, as it is
    results = ResultsFolder.reopen(out_dir)
    done = {f.frame: f for f in results.frames()
            if f.error is None and f.joints is not None and f.frame in state.poses}
    messages.append(f"resumed {out_dir}: {len(done)} of {len(capture.poses)} frames were "
                    "fitted already")
    background = pose_background(capture, messages)
    fits = fit_sequence(capture, rig, background, settings, results,
                        progress=progress, state=state, done=done)
    return _report(capture, rig, fits, background, messages, t0)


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


def write_reconstruction_report(out_dir: Path, body, capture: Capture) -> Path:
    """OUT/reconstruction.json: frames used and left out, turn, watertightness, counts,
    seconds and the floor plane of a reconstruction (core.reconstruct.BodyReconstruction)."""
    from .capture import _write_json_atomic
    from .results import MODEL_PLY, RECONSTRUCTION_JSON

    info = {"model": MODEL_PLY, "capture": str(capture.root), **body.report.to_json()}
    if body.floor is not None:
        info["floor_plane"] = [round(float(c), 7) for c in body.floor]
    path = Path(out_dir) / RECONSTRUCTION_JSON
    _write_json_atomic(path, info)
    return path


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
                up = skeleton_up(_frame_tracker(capture, frame, depth)[0])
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
                 results: ResultsFolder | None = None, progress: Progress | None = None,
                 state: "FitState | None" = None, done: dict | None = None
                 ) -> list[FrameFit | None]:
    """Fit every pose frame in order, warm-starting from the previous fit.

    Each frame's entry is written as soon as it is done (its pose first into ``state``,
    OUT/fit_state.json, then its results.json entry); a frame that fails keeps an entry
    with ``error`` and the run goes on. ``done``: frame number -> FrameResult of frames
    an interrupted run fitted (``state`` holds their poses): they are kept as they are
    and warm-start the next frame as they did. With ``settings.smooth`` > 0 (a cut-off in
    Hz) the fitted motion is then cleaned (core.temporal.clean_motion, guarded by the
    data: _smooth_sequence) and the entries rewritten.
    Returns a FitTrack: one FittedPose (pose, joints, rmse) or None per frame, as compact
    arrays; nothing else is kept per frame (with --smooth: each frame's data sample).
    """
    from .clean import CleanSettings, NoPersonError, clean_frame, is_plausible_person

    from .checks import body_parts, seen_tolerance, unseen_joints

    model = FitModel(rig, settings.fit)
    parts = body_parts(rig.weights)
    fits = FitTrack(len(capture.poses))        # compact: nothing else is kept per frame
    frame_data: dict[int, np.ndarray] = {}     # data samples (K, 3), for re-scoring smoothed poses
    records: dict[int, FrameResult] = {}       # only with --smooth (it rewrites them)
    previous = None
    prior_centre = None
    n = len(capture.poses)
    started = time.perf_counter()
    for k, frame in enumerate(capture.poses):
        eta = "" if k == 0 else \
            f", ~{(time.perf_counter() - started) / k * (n - k):.0f} s left"
        if progress is not None and progress(k / max(n, 1), f"fitting frame {k + 1} of {n}{eta}"):
            raise Cancelled(f"cancelled after {k} of {n} frames")
        t0 = time.perf_counter()
        depth_rel = capture.relative(frame.depth)
        if done and frame.index in done and settings.smooth <= 0:
            previous = _stored_fit(done[frame.index], state.poses[frame.index])
            fits.append(previous)
            fits.set_unseen(-1, done[frame.index].unseen_joints)
            if results is not None and settings.write_completed and not \
                    (results.root / "completed" / f"frame_{frame.index:04d}.ply").is_file():
                results.write_completed(frame.index, completed_body(rig, previous), rig.faces)
            continue
        try:
            depth = capture.depth(frame)
            tracker_joints, tracker_note = _frame_tracker(capture, frame, depth,
                                                          background.floor_plane)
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
            if not (np.isfinite(result.joints).all() and np.isfinite(result.energies).all()):
                raise DepthPoseError(f"{depth_rel}: the fit diverged (non-finite joints or "
                                     "energy); the frame is left out")
        except DepthPoseError as exc:
            fits.append(None)
            if state is not None:
                state.add(frame.index, None)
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
        posed = completed_body(rig, result)
        unseen = unseen_joints(posed, parts, result.joints, cleaned.depth, capture.intrinsics,
                               seen_tolerance(result.rmse, float(np.median(posed[:, 2])),
                                              capture.intrinsics))
        if unseen:
            notes.append(f"{len(unseen)} of 18 joints unseen (outside the image, or no data "
                         f"on the body parts meeting there): {', '.join(unseen)}")
        seconds = time.perf_counter() - t0
        fits.append(result)
        fits.set_unseen(-1, unseen)
        previous = result
        prior_centre = cleaned.centroid
        if settings.smooth > 0:
            # what re-scoring needs: the fit's data sample (the depth is read again from
            # disk then), so a long sequence does not hold every frame's image and points
            frame_data[k] = cleaned.points[voxel_sample(cleaned.points, settings.fit.data_spacing)]
        record = FrameResult(
            frame=frame.index, depth=depth_rel, joints=result.joints,
            init_joints=result.init_joints, rmse_init_m=result.rmse_init, rmse_m=result.rmse,
            iterations=result.iterations, converged=result.converged, seconds=seconds,
            notes=tuple(notes), energies_m2=tuple(result.energies),
            unseen_joints=tuple(unseen))
        if settings.smooth > 0:
            records[k] = record
        if state is not None:
            state.add(frame.index, result.pose)
        if results is not None:
            results.add_frame(record)
            if settings.write_completed:
                results.write_completed(frame.index, posed, rig.faces)
    if settings.smooth > 0 and settings.fit.solver == "articulated":
        fits = _smooth_sequence(model, capture, fits, frame_data, records, settings, results)
    if progress is not None:
        progress(1.0, f"fitted {sum(f is not None for f in fits)} of {n} frames")
    return fits


#: A filtered frame may fit its depth data this much worse (relative RMSE) at most;
#: beyond it the pose steps back toward the frame's own fit (halfway, then a quarter,
#: then the fit itself): the filter removes jitter, never data. Frames the robust spline
#: found lost (a joint far from its neighbours' motion) are not held back. Measured on calibration
#: videos (bench/bench_motion.py reach seed 101, twist seed 102, true rig, 5 Hz): the
#: spline changes a frame's RMSE by -2.8% .. +5.7% (median +0.3-0.4%); 3% steps back
#: 3-4 frames in 60 and keeps 80% of the acceleration gain (1.7 -> 0.4 mm/frame^2).
SMOOTH_RMSE_SLACK = 0.03


def _smooth_sequence(model, capture, fits, frame_data, records, settings, results):
    """Clean the motion of each run of consecutive fitted frames (core.temporal.clean_motion,
    cut-off ``settings.smooth`` Hz at the capture's frame rate), guarded by the data
    (SMOOTH_RMSE_SLACK); re-score and rewrite the frames."""
    from dataclasses import replace as dc_replace

    from .fit import _energy
    from .temporal import clean_motion

    rest = model.rig.rest_joints
    fps = float(getattr(capture.intrinsics, "fps", 30.0) or 30.0)
    out = fits.copy()                  # the FitTrack to return (unseen joints kept)
    fits = list(fits)
    runs, run = [], []
    for k, f in enumerate(fits + [None]):
        if f is not None:
            run.append(k)
        elif run:
            runs.append(run)
            run = []
    for run in runs:
        smoothed, lost = clean_motion([fits[k].pose for k in run], settings.smooth, fps,
                                      np.array([fits[k].rmse for k in run]), return_lost=True)
        for k, pose, bridged in zip(run, smoothed, lost):
            data = frame_data[k]
            depth = capture.depth(capture.poses[k])

            def rmse_of(p):
                return float(np.sqrt(_energy(model, sk.skinning_transforms(rest, p), data,
                                             capture.intrinsics, settings.fit, None, depth)[0]))

            own = rmse_of(fits[k].pose)
            chosen, rmse, note = pose, rmse_of(pose), f"motion cleaned ({settings.smooth:g} Hz)"
            if bridged:                   # a lost frame (a limb off): its neighbours decide
                note += ", a joint far from its neighbours' motion bridged (a lost frame)"
            for t in (() if bridged else (0.5, 0.25, 0.0)):   # toward the fit while it loses data
                if rmse <= own * (1 + SMOOTH_RMSE_SLACK):
                    break
                chosen = _blend_pose(fits[k].pose, pose, t)
                rmse = rmse_of(chosen) if t > 0 else own
                note = f"motion cleaned ({settings.smooth:g} Hz), {t:g} of the filter's step " \
                       "kept (the data fitted worse)"
            joints, _ = sk.forward_kinematics(rest, chosen)
            # the fit's own energies stay as they were; the entry reports the cleaned
            # pose's RMSE
            out[k] = dc_replace(fits[k], pose=chosen, joints=joints)
            records[k] = dc_replace(records[k], joints=joints, rmse_m=rmse,
                                    notes=records[k].notes + (note,))
            if results is not None:
                results.add_frame(records[k])
                if settings.write_completed:
                    results.write_completed(records[k].frame, completed_body(model.rig, out[k]),
                                            model.rig.faces)
    return out


def _blend_pose(a: sk.Pose, b: sk.Pose, t: float) -> sk.Pose:
    """The pose a fraction t of the way from a to b (per joint slerp, linear translation)."""
    from scipy.spatial.transform import Rotation

    ra, rb = Rotation.from_matrix(a.rotations), Rotation.from_matrix(b.rotations)
    step = Rotation.from_rotvec((ra.inv() * rb).as_rotvec() * t)
    return sk.Pose((ra * step).as_matrix(),
                   (1 - t) * a.root_translation + t * b.root_translation)


def _stored_fit(entry: FrameResult, pose: sk.Pose) -> FrameFit:
    """A frame an interrupted run fitted, as a FrameFit (its energies are the two that
    results.json keeps: at the start and at the end)."""
    return FrameFit(pose=pose, joints=entry.joints, init_pose=pose, init_joints=entry.init_joints,
                    energies=(float(entry.rmse_init_m) ** 2, float(entry.rmse_m) ** 2),
                    iterations=int(entry.iterations or 0), converged=bool(entry.converged),
                    seconds=float(entry.seconds or 0.0), notes=entry.notes)


def completed_body(rig, result: FrameFit) -> np.ndarray:
    """The complete mesh (V, 3) m driven into a frame's fitted pose (paper 3.3)."""
    if result.free_transforms is not None:
        from .skinning import lbs
        return lbs(rig.rest_vertices, rig.weights, *result.free_transforms)
    return rig.posed_vertices(result.pose)


def _frame_tracker(capture: Capture, frame: FrameFiles, depth: np.ndarray | None = None,
                   floor_plane=None) -> tuple[np.ndarray | None, str | None]:
    """The frame's tracker joints (18, 3) m (NaN = absent) or None, and a note. With the
    frame's depth (H, W) m (and floor plane), a skeleton in the other camera convention
    than it declares is read in the right one, with a note (core.checks)."""
    if frame.skeleton is None:
        return None, None
    try:
        skel = capture.skeleton(frame)
    except DepthPoseError as exc:
        return None, f"tracker skeleton ignored: {exc}"
    missing = int((~skel.valid).sum())
    notes = [f"tracker skeleton lacks {missing} of 18 joints"] if missing else []
    joints = skel.joints
    if depth is not None:
        from .checks import skeleton_convention

        joints, flip = skeleton_convention(joints, skel.convention, depth, capture.intrinsics,
                                           floor_plane, name=capture.relative(frame.skeleton))
        notes += [flip] if flip else []
    return joints, "; ".join(notes) or None
