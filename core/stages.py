"""The pipeline one stage at a time, for the Blender operators (one call per stage).

``run_pipeline`` (pipeline.py) runs everything at once for the command line; the
operators run the same steps separately so an artist can look at (and edit) the body
and the rig before fitting: :func:`reconstruct`, :func:`make_rig`, :func:`fit_poses`.
Each takes plain arrays and settings, returns a frozen dataclass, reports progress as
``progress(fraction, message) -> bool`` (True = cancel, raising a ``Cancelled``), and
runs in a worker thread (core/jobs.py) or synchronously alike. No bpy.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from .capture import open_capture
from .errors import DepthPoseError

Progress = Callable[[float, str], bool]


def _no_progress(fraction: float, message: str) -> bool:
    return False


# ---- 1. the complete body ------------------------------------------------------------

def reconstruct(capture_dir: Path, settings=None, progress: Progress | None = None):
    """The complete body of a capture's turntable: ``core.reconstruct.BodyReconstruction``
    (vertices (V, 3) m in the camera space of turntable frame 0, faces, report, floor)."""
    from .reconstruct import ReconstructSettings, reconstruct_body

    capture = open_capture(capture_dir, require_poses=False)
    return reconstruct_body(capture, settings or ReconstructSettings(), progress=progress)


def floor_transform(floor) -> np.ndarray:
    """(4, 4) camera-to-world transform for a floor plane (4,) (n . x + d = 0) or None."""
    from . import world

    if floor is None:
        return world.camera_to_world()
    floor = np.asarray(floor, dtype=np.float64)
    return world.camera_to_world((floor[:3], float(floor[3])))


def capture_floor(capture) -> np.ndarray | None:
    """The floor plane (4,) camera space of a capture's static camera, from its pose
    frames (else its first turntable frames), or None when no floor is seen."""
    from dataclasses import replace as dc_replace

    from .pipeline import pose_background

    floor = pose_background(capture).floor_plane if capture.poses else None
    if floor is None and capture.turntable:
        floor = pose_background(dc_replace(capture, poses=capture.turntable)).floor_plane
    return floor


# ---- 2. the rig ------------------------------------------------------------------------

@dataclass(frozen=True)
class RigBuild:
    """A rig made from the complete body. ``tracker``: the turntable's first tracker
    skeleton placed the joints' starting positions (else the body's shape alone)."""

    rig: object
    tracker: bool
    messages: tuple[str, ...]
    seconds: float


def standard_pose_tracker(capture_dir: Path) -> tuple[np.ndarray | None, str | None]:
    """The turntable's first tracker skeleton (18, 3) m (NaN = absent) or None, and a note."""
    try:
        capture = open_capture(capture_dir, require_poses=False)
    except DepthPoseError as exc:
        return None, f"{exc}; joints placed from the body's shape alone"
    if not capture.turntable or capture.turntable[0].skeleton is None:
        return None, "no turntable/skeleton_0000.json: joints placed from the body's shape alone"
    try:
        return capture.skeleton(capture.turntable[0]).joints, None
    except DepthPoseError as exc:
        return None, f"{exc}; joints placed from the body's shape alone"


def make_rig(vertices: np.ndarray, faces: np.ndarray, capture_dir: Path | None = None,
             weights: str = "bone_heat", max_influences: int = 4,
             progress: Progress | None = None) -> RigBuild:
    """Embed the 18 joints in the body (V, 3) m / faces (F, 3) and weight it.

    capture_dir: where the turntable's tracker skeleton is read from (None: none).
    """
    from .pipeline import Cancelled
    from .rig import build_rig

    progress = progress or _no_progress
    t0 = time.perf_counter()
    tracker, note = (None, None) if capture_dir is None else standard_pose_tracker(capture_dir)
    if progress(0.05, "embedding the skeleton and computing weights"):
        raise Cancelled("cancelled before the rig was built")
    rig = build_rig(vertices, faces, tracker, weights=weights, max_influences=max_influences)
    progress(1.0, "rig built")
    return RigBuild(rig=rig, tracker=tracker is not None, messages=(note,) if note else (),
                    seconds=time.perf_counter() - t0)


def make_rig_from_mesh(vertices: np.ndarray, faces: np.ndarray, up: np.ndarray,
                       front: np.ndarray, weights: str = "bone_heat", max_influences: int = 4,
                       progress: Progress | None = None) -> tuple[RigBuild, np.ndarray]:
    """A rig from any body mesh (V, 3) m / faces (F, 3) in its own frame, where the
    subject's head points along ``up`` and the subject faces ``front`` (3,): welded,
    decimated and rigged as ``rig MESH`` does (core.rigfolder), then turned to face the
    camera as the fit expects. Returns the build (its rig in that camera frame) and the
    (4, 4) transform from the mesh's frame to the rig's."""
    from .pipeline import Cancelled
    from .rigfolder import BodyMesh, canonical_rig, rig_from_mesh

    progress = progress or _no_progress
    t0 = time.perf_counter()
    if progress(0.05, "embedding the skeleton in the mesh and computing weights"):
        raise Cancelled("cancelled before the rig was built")
    body = BodyMesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), 1.0)
    rig = rig_from_mesh(body, up, front, weights, max_influences)
    turned, to_rig = canonical_rig(rig, rig.up, rig.front)
    progress(1.0, "rig built")
    return RigBuild(rig=turned, tracker=False, messages=rig.notes,
                    seconds=time.perf_counter() - t0), to_rig


# ---- 3. the poses ----------------------------------------------------------------------

@dataclass(frozen=True)
class FitRun:
    """Fits of some pose frames. ``frames``: capture frame numbers fitted (in order);
    ``fits``: one ``FrameFit`` or None (failed) per entry of ``frames``; mean_rmse m
    over the fitted ones (NaN if none); floor_plane (4,) camera space or None;
    out_dir: the results folder written (or None)."""

    frames: tuple[int, ...]
    fits: tuple
    floor_plane: np.ndarray | None
    out_dir: Path | None
    seconds: float

    @property
    def fitted(self) -> int:
        return sum(f is not None for f in self.fits)

    @property
    def failed(self) -> int:
        return len(self.fits) - self.fitted

    @property
    def mean_rmse(self) -> float:
        values = [f.rmse for f in self.fits if f is not None]
        return float(np.mean(values)) if values else float("nan")


def fit_poses(capture_dir: Path, rig, settings=None, frames: list[int] | None = None,
              out_dir: Path | None = None, overwrite: bool = False,
              progress: Progress | None = None) -> FitRun:
    """Fit the rig to the capture's pose frames (all, or the frame numbers ``frames``).

    out_dir: results folder (CAPTURE_FORMAT.md) to write: results.json, model.ply and
    completed/. Fitting all frames starts it afresh (``overwrite`` as ResultsFolder);
    fitting some frames keeps the other frames' entries of an existing results.json.
    """
    from .pipeline import PipelineSettings, fit_sequence, pose_background, write_model
    from .results import ResultsFolder

    t0 = time.perf_counter()
    settings = settings or PipelineSettings()
    capture = open_capture(capture_dir)
    if frames is None:
        chosen = capture.poses
    else:
        by_index = {f.index: f for f in capture.poses}
        missing = [k for k in frames if k not in by_index]
        if missing:
            raise DepthPoseError(f"{capture.root / 'poses'}: no pose frame {missing[0]} (the "
                                 f"capture has frames 0-{len(capture.poses) - 1})")
        chosen = tuple(by_index[k] for k in frames)
    results = None
    if out_dir is not None:
        results = (ResultsFolder(out_dir, overwrite=overwrite) if frames is None
                   else ResultsFolder.reopen(out_dir))
        write_model(results, rig, source=str(Path(capture_dir).resolve()))
    background = pose_background(capture)
    fits = fit_sequence(replace(capture, poses=chosen), rig, background, settings, results,
                        progress=progress)
    return FitRun(frames=tuple(f.index for f in chosen), fits=tuple(fits),
                  floor_plane=background.floor_plane, out_dir=None if out_dir is None
                  else Path(out_dir), seconds=time.perf_counter() - t0)
