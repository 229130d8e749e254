"""The one orchestration layer: capture folder -> complete body -> rig -> a fitted pose
per frame.

Three stage functions, each usable alone, and :func:`run_pipeline` running them in a row:

    reconstruct(capture)               -> core.reconstruct.BodyReconstruction
    make_rig(vertices, faces, capture) -> RigBuild     (make_rig_from_mesh: any body mesh)
    fit_poses(capture, rig, settings)  -> PipelineReport

The Blender operators call the stages one at a time (an artist looks at, and may edit,
the body and the rig before fitting); ``fit CAPTURE --out OUT`` (python -m and
blender -c) and ``batch`` call :func:`run_pipeline`, which writes the results folder as
it goes (results.json stays whole after every frame), goes on with the next frame when
one fails (its entry gets ``"error"``) and can resume an interrupted run. Every stage
takes plain arrays and settings, reports progress as ``progress(fraction, message) ->
bool`` (core/progress.py; True stops it with core.errors.Cancelled) and runs in a
worker thread (core/jobs.py) or synchronously alike. No bpy.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import skeleton as sk
from .capture import Capture, FrameFiles, open_capture
from .errors import Cancelled, DepthPoseError
from .fit import FitModel, FitSettings, FrameFit, voxel_sample
from .progress import Progress, step, sub_progress
from .results import FitState, FitTrack, FrameResult, ResultsFolder

__all__ = ["Cancelled", "PipelineSettings", "PipelineReport", "RigBuild", "reconstruct",
           "capture_floor", "standard_pose_tracker", "make_rig", "make_rig_from_mesh",
           "fit_poses", "run_pipeline", "fit_sequence", "pose_background", "load_rig",
           "frame_tracker"]


@dataclass(frozen=True)
class PipelineSettings:
    """Settings of every stage. ``fit`` holds the solver and correspondence choice."""

    fit: FitSettings = field(default_factory=FitSettings)
    weights: str = "bone_heat"          # or "joint_contour"
    max_influences: int = 4
    smooth: float = 0.0                 # motion cleaning cut-off (Hz, e.g. 5); 0 = off
    feet: bool = False                  # plant feet on the floor (core.feet), after smoothing
    write_completed: bool = True


#: The parts of run_pipeline's progress bar (fractions of the whole): reconstruction,
#: then the rig, then the fit gets the rest; with a rig folder, reading it takes the
#: first LOAD_RIG_SHARE. They place the bar only (the split the pipeline always used,
#: not a measurement; the fit's own messages give the time left).
RECONSTRUCT_SHARE = 0.4
RIG_SHARE = 0.1
LOAD_RIG_SHARE = 0.05


@dataclass(frozen=True)
class PipelineReport:
    """What fitting pose frames did (``fit_poses``, ``run_pipeline``).

    frames: the capture's frame numbers fitted, in order; fits: a core.results.FitTrack,
    one FittedPose (pose, joints, rmse, rmse_init) or None (failed) per entry of
    ``frames``; floor_plane (4,) camera space (n . x + d = 0,
    n up) or None; out_dir: the results folder written (or None); seconds: the whole
    call; messages: for the user; rig: the rig fitted."""

    frames: tuple[int, ...]
    fits: object
    floor_plane: np.ndarray | None = None
    out_dir: Path | None = None
    seconds: float = 0.0
    messages: tuple[str, ...] = ()
    rig: object = None

    @property
    def fitted(self) -> int:
        return sum(f is not None for f in self.fits)

    @property
    def failed(self) -> int:
        return len(self.fits) - self.fitted

    @property
    def mean_rmse(self) -> float:
        """Mean RMSE (m) over the fitted frames (NaN if none)."""
        values = [f.rmse for f in self.fits if f is not None]
        return float(np.mean(values)) if values else float("nan")


@dataclass(frozen=True)
class RigBuild:
    """A rig made from a body (``make_rig``, ``make_rig_from_mesh``): the rig, what the
    user should know about how it was built, and the seconds it took."""

    rig: object
    messages: tuple[str, ...]
    seconds: float


def _opened(capture: Path | Capture, **kwargs) -> Capture:
    """A capture folder opened (open_capture with ``kwargs``), or the Capture given."""
    return capture if isinstance(capture, Capture) else open_capture(capture, **kwargs)


# ---- 1. the complete body ------------------------------------------------------------

def reconstruct(capture: Path | Capture, settings=None, progress: Progress | None = None):
    """The complete body of a capture's turntable (a folder or an opened Capture):
    ``core.reconstruct.BodyReconstruction`` (vertices (V, 3) m in the camera space of
    turntable frame 0, faces, report, floor). settings: ReconstructSettings or None."""
    from .reconstruct import ReconstructSettings, reconstruct_body

    capture = _opened(capture, require_poses=False)
    return reconstruct_body(capture, settings or ReconstructSettings(), progress=progress)


def capture_floor(capture: Capture) -> np.ndarray | None:
    """The floor plane (4,) camera space of a capture's static camera, from its pose
    frames (else its first turntable frames), or None when no floor is seen."""
    floor = pose_background(capture).floor_plane if capture.poses else None
    if floor is None and capture.turntable:
        floor = pose_background(replace(capture, poses=capture.turntable)).floor_plane
    return floor


# ---- 2. the rig ------------------------------------------------------------------------

def standard_pose_tracker(capture: Path | Capture) -> tuple[np.ndarray | None, str | None]:
    """The turntable's first tracker skeleton (18, 3) m (NaN = absent) or None, and a
    note for the user when there is none (the joints are then placed from the body's
    shape alone). capture: a folder or an opened Capture."""
    alone = "joints placed from the body's shape alone"
    try:
        capture = _opened(capture, require_poses=False)
    except DepthPoseError as exc:
        return None, f"{exc}; {alone}"
    if not capture.turntable or capture.turntable[0].skeleton is None:
        return None, f"no turntable/skeleton_0000.json: {alone}"
    try:
        return capture.skeleton(capture.turntable[0]).joints, None
    except DepthPoseError as exc:
        return None, f"{exc}; {alone}"


def make_rig(vertices: np.ndarray, faces: np.ndarray, capture_dir: Path | Capture | None = None,
             weights: str = "bone_heat", max_influences: int = 4,
             progress: Progress | None = None) -> RigBuild:
    """Embed the 18 joints in the body (V, 3) m / faces (F, 3) and weight it.

    capture_dir: the capture (folder or Capture) whose turntable tracker skeleton
    orients the embedding (None: the body's shape alone).
    """
    from .rig import build_rig

    t0 = time.perf_counter()
    tracker, note = (None, None) if capture_dir is None else standard_pose_tracker(capture_dir)
    step(progress, 0.05, "embedding the skeleton and computing weights",
         "cancelled before the rig was built")
    rig = build_rig(vertices, faces, tracker, weights=weights, max_influences=max_influences)
    step(progress, 1.0, "rig built", "cancelled after the rig was built")
    return RigBuild(rig=rig, messages=((note,) if note else ()) + tuple(rig.notes),
                    seconds=time.perf_counter() - t0)


def make_rig_from_mesh(vertices: np.ndarray, faces: np.ndarray, up: np.ndarray,
                       front: np.ndarray, weights: str = "bone_heat", max_influences: int = 4,
                       progress: Progress | None = None) -> tuple[RigBuild, np.ndarray]:
    """A rig from any body mesh (V, 3) m / faces (F, 3) in its own frame, where the
    subject's head points along ``up`` and the subject faces ``front`` (3,): welded,
    decimated and rigged as ``rig MESH`` does (core.rigfolder), then turned to face the
    camera as the fit expects. Returns the build (its rig in that camera frame) and the
    (4, 4) transform from the mesh's frame to the rig's."""
    from .rigfolder import BodyMesh, canonical_rig, rig_from_mesh

    t0 = time.perf_counter()
    step(progress, 0.05, "embedding the skeleton in the mesh and computing weights",
         "cancelled before the rig was built")
    body = BodyMesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), 1.0)
    rig = rig_from_mesh(body, up, front, weights, max_influences)
    turned, to_rig = canonical_rig(rig, rig.up, rig.front)
    step(progress, 1.0, "rig built", "cancelled after the rig was built")
    return RigBuild(rig=turned, messages=tuple(rig.notes),
                    seconds=time.perf_counter() - t0), to_rig


# ---- 3. the poses ----------------------------------------------------------------------

def fit_poses(capture_dir: Path | Capture, rig, settings: PipelineSettings | None = None,
              frames: list[int] | None = None, out_dir: Path | None = None,
              overwrite: bool = False, progress: Progress | None = None, *,
              results: ResultsFolder | None = None, state: FitState | None = None,
              done: dict | None = None) -> PipelineReport:
    """Fit the rig to the capture's pose frames (all, or the frame numbers ``frames``).

    out_dir: results folder (CAPTURE_FORMAT.md) to write: results.json, model.ply and
    completed/. Fitting all frames starts it afresh (``overwrite`` as ResultsFolder);
    fitting some frames keeps the other frames' entries of an existing results.json.
    results, state, done: an open results folder (its model written) to add the frames
    to instead of ``out_dir``, its fit_state.json and the frames fitted already (see
    :func:`fit_sequence`); what run_pipeline passes.
    """
    t0 = time.perf_counter()
    settings = settings or PipelineSettings()
    capture = _opened(capture_dir)
    if frames is None:
        chosen = capture.poses
    else:
        by_index = {f.index: f for f in capture.poses}
        missing = [k for k in frames if k not in by_index]
        if missing:
            raise DepthPoseError(f"{capture.root / 'poses'}: no pose frame {missing[0]} (the "
                                 f"capture has frames 0-{len(capture.poses) - 1})")
        chosen = tuple(by_index[k] for k in frames)
    if results is None and out_dir is not None:
        results = (ResultsFolder(out_dir, overwrite=overwrite) if frames is None
                   else ResultsFolder.reopen(out_dir))
        write_model(results, rig, source=str(Path(capture.root).resolve()))
    messages: list[str] = []
    background = pose_background(capture, messages)
    fits = fit_sequence(replace(capture, poses=chosen), rig, background, settings, results,
                        progress=progress, state=state, done=done)
    messages += _unseen_summary(fits)
    return PipelineReport(frames=tuple(f.index for f in chosen), fits=fits,
                          floor_plane=background.floor_plane,
                          out_dir=None if results is None else Path(results.root),
                          seconds=time.perf_counter() - t0, messages=tuple(messages), rig=rig)


def _unseen_summary(fits: FitTrack) -> list[str]:
    """The run's message on joints unseen in any fitted frame (none: [])."""
    unseen = fits.unseen_counts()
    if not unseen:
        return []
    most = sorted(unseen.items(), key=lambda kv: (-kv[1], sk.JOINT_INDEX[kv[0]]))
    return [f"{fits.frames_with_unseen()} of {len(fits.fitted_rmse())} fitted frames have "
            "joints unseen (outside the image, or no data on their body parts; they follow "
            "the rig, not the data): " + ", ".join(f"{name} in {c}" for name, c in most)
            + "; each frame's unseen_joints in results.json"]


# ---- all three in a row ------------------------------------------------------------------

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
        run = _resume(capture_dir, out_dir, settings, progress, messages)
    else:
        capture = open_capture(capture_dir, require_turntable=rig_dir is None,
                               check_headers="any")
        if rig_dir is not None:
            if Path(rig_dir).resolve() == Path(out_dir).resolve():
                raise DepthPoseError(f"{out_dir}: is the rig folder itself; choose another "
                                     "--out so the rig is kept as it is")
            rig = load_rig(rig_dir, settings, messages)
            results = ResultsFolder(out_dir, overwrite=overwrite)
            fit_start = LOAD_RIG_SHARE
        else:
            results = ResultsFolder(out_dir, overwrite=overwrite)   # refused before any work
            body = reconstruct(capture, progress=sub_progress(progress, 0.0, RECONSTRUCT_SHARE))
            messages += list(body.messages)
            write_reconstruction_report(results.root, body, capture)
            fit_start = RECONSTRUCT_SHARE + RIG_SHARE
            built = make_rig(body.vertices, body.faces, capture, weights=settings.weights,
                             max_influences=settings.max_influences,
                             progress=sub_progress(progress, RECONSTRUCT_SHARE, fit_start))
            rig = built.rig
            messages += list(built.messages)
        write_model(results, rig, source=str(Path(rig_dir if rig_dir is not None
                                                  else capture_dir).resolve()))
        state = FitState(results.root, run_settings(settings, capture_dir))
        state.write()
        run = fit_poses(capture, rig, settings, results=results, state=state,
                        progress=sub_progress(progress, fit_start, 1.0))
    return replace(run, seconds=time.perf_counter() - t0,
                   messages=tuple(messages) + run.messages)


def run_settings(settings: PipelineSettings, capture_dir: Path) -> dict:
    """What a run's results depend on, as JSON: ``--resume`` refuses other settings."""
    from dataclasses import asdict

    out = {"capture": str(Path(capture_dir).resolve()), "fit": asdict(settings.fit),
           "weights": settings.weights, "max_influences": settings.max_influences,
           "smooth": settings.smooth}
    if settings.feet:                   # absent when off: runs made before --feet resume
        out["feet"] = True
    return json.loads(json.dumps(out, default=str))


def _has_started_run(out_dir: Path) -> bool:
    from .results import FIT_STATE_JSON, RESULTS_JSON

    return (Path(out_dir) / RESULTS_JSON).is_file() or (Path(out_dir) / FIT_STATE_JSON).is_file()


def _resume(capture_dir, out_dir, settings, progress, messages) -> PipelineReport:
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
    return fit_poses(capture, rig, settings, results=results, state=state, done=done,
                     progress=progress)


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
    from .clean import NO_BACKGROUND, fit_background
    from .skeleton import skeleton_up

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
                up = skeleton_up(frame_tracker(capture, frame, depth)[0])
        if len(depths) == count:
            break
    if not depths:
        if messages is not None:
            messages.append("no readable pose frame to find the floor and walls in")
        return NO_BACKGROUND
    return fit_background(depths, capture.intrinsics, up=up)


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
    from .checks import body_parts, seen_tolerance, unseen_joints
    from .sequence import LostFrames, frames_per_second
    from .track import fit_depth_frame

    model = FitModel(rig, settings.fit)
    parts = body_parts(rig.weights)
    fits = FitTrack(len(capture.poses))        # compact: nothing else is kept per frame
    frame_data: dict[int, np.ndarray] = {}     # data samples (K, 3), for re-scoring smoothed poses
    # each frame's entry, only with --smooth or --feet (they rewrite entries at the end)
    keep_records = settings.smooth > 0 or settings.feet
    records: dict[int, FrameResult] = {}
    previous = None
    n = len(capture.poses)
    started = time.perf_counter()
    lost = LostFrames()
    for k, frame in enumerate(capture.poses):
        took = time.perf_counter() - started
        eta = "" if k == 0 else \
            f", {frames_per_second(k, took):.1f} frames/s, ~{took / k * (n - k):.0f} s left"
        if progress is not None and progress(k / max(n, 1), f"fitting frame {k + 1} of {n}{eta}"):
            raise Cancelled(f"cancelled after {k} of {n} frames")
        t0 = time.perf_counter()
        depth_rel = capture.relative(frame.depth)
        if done and frame.index in done and settings.smooth <= 0:
            previous = _stored_fit(done[frame.index], state.poses[frame.index])
            fits.append(previous)
            if keep_records:
                records[k] = done[frame.index]
            fits.set_unseen(-1, done[frame.index].unseen_joints)
            if results is not None and settings.write_completed and not \
                    (results.root / "completed" / f"frame_{frame.index:04d}.ply").is_file():
                results.write_completed(frame.index, completed_body(rig, previous), rig.faces)
            continue
        try:
            depth = capture.depth(frame)
            tracker_joints, tracker_note = frame_tracker(capture, frame, depth,
                                                          background.floor_plane)
            tracked = fit_depth_frame(model, depth, capture.intrinsics, background, tracker_joints,
                                      previous, settings.fit, name=depth_rel)
            cleaned, start, result = tracked.cleaned, tracked.start, tracked.fit
            recovered = None
            if start.source == "previous frame" and tracker_joints is not None \
                    and lost.is_lost(result.rmse):
                # a lost frame (a limb off, RMSE jumping): refit from the tracker skeleton
                retry = fit_depth_frame(model, depth, capture.intrinsics, background,
                                        tracker_joints, None, settings.fit, name=depth_rel)
                second = retry.fit
                better = second.rmse < result.rmse
                recovered = f"lost frame (RMSE {1000 * result.rmse:.1f} mm against " \
                    f"{1000 * lost.reference():.1f} mm before it): refitted from the " \
                    f"{retry.start.source}, " + (f"RMSE {1000 * second.rmse:.1f} mm kept"
                                                 if better else "the first fit was better and is kept")
                if better:
                    cleaned, start, result = retry.cleaned, retry.start, second
            lost.accept(result.rmse)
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
        if recovered:
            notes.append(recovered)
        if result.energies[-1] >= result.energies[0]:    # E(b), the objective it guards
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
        if keep_records:
            records[k] = record
        if state is not None:
            state.add(frame.index, result.pose)
        if results is not None:
            results.add_frame(record)
            if settings.write_completed:
                results.write_completed(frame.index, posed, rig.faces)
    if settings.smooth > 0 and settings.fit.solver == "articulated":
        fits = _smooth_sequence(model, capture, fits, frame_data, records, settings, results)
    if settings.feet:
        fits = _plant_feet(model.rig, capture, fits, records, background, settings, results)
    if progress is not None:
        took = time.perf_counter() - started
        progress(1.0, f"fitted {sum(f is not None for f in fits)} of {n} frames in "
                 f"{took:.0f} s ({frames_per_second(n, took):.1f} frames/s)")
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

    from .fitmodel import pose_energy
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
                # rmse_m: the data term (fitmodel), as the fit reports it
                return float(np.sqrt(pose_energy(model, p, data, capture.intrinsics,
                                                 settings.fit, None, depth).data))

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


_FEET_NOTE = "foot planted"


def _plant_feet(rig, capture, fits, records, background, settings, results):
    """``--feet``: plant the feet on the pose frames' floor (core.feet.plant_feet), note
    each frame's planted feet, rewrite the entries that changed and put the contact
    spans in results.json (``contact_spans``, frame numbers of the capture)."""
    from dataclasses import replace as dc_replace

    from .feet import plant_feet

    fps = float(getattr(capture.intrinsics, "fps", 30.0) or 30.0)
    res = plant_feet([f.pose if f is not None else None for f in fits], rig.rest_joints,
                     rig.rest_vertices, rig.weights, background.floor_plane, fps)
    out = fits.copy()                  # the FitTrack to return (unseen joints kept)
    fits = list(fits)
    for k, (f, pose) in enumerate(zip(fits, res.poses)):
        if f is None or k not in records:
            continue
        planted = [name for name, w in zip(("left", "right"), res.weight[k]) if w > 0]
        notes = tuple(x for x in records[k].notes if not x.startswith(_FEET_NOTE))
        if planted:
            notes += (f"{_FEET_NOTE}: " + ", ".join(
                f"{name} {'in contact' if c else f'blend {w:.2f}'}" for name, w, c in
                zip(("left", "right"), res.weight[k], res.contact[k]) if w > 0),)
        moved = not (np.array_equal(pose.rotations, f.pose.rotations)
                     and np.array_equal(pose.root_translation, f.pose.root_translation))
        if not moved and notes == records[k].notes:
            continue
        joints, _ = sk.forward_kinematics(rig.rest_joints, pose)
        out[k] = dc_replace(f, pose=pose, joints=joints)
        records[k] = dc_replace(records[k], joints=joints, notes=notes)
        if results is not None:
            results.add_frame(records[k])
            if settings.write_completed and moved:
                results.write_completed(records[k].frame, completed_body(rig, out[k]), rig.faces)
    if results is not None and hasattr(results, "set_extra"):
        numbers = [fr.index for fr in capture.poses]
        results.set_extra(contact_spans=[s.to_json(numbers) for s in res.spans])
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


def frame_tracker(capture: Capture, frame: FrameFiles, depth: np.ndarray | None = None,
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
