"""The fit's model and its energy, shared by both solvers (fit.py, procrustes.py).

- ``FitSettings``: what a frame's fit does; ``FrameFit``: what it found.
- ``FitModel``: what the fit needs from a rig, precomputed once (fit points, their
  normals and LBS weights, the solver's coarser sample).
- ``energy``: E(b) of per-joint transforms, and the data term alone, from which
  ``rmse_m`` is reported (one meaning for every solver and for the start).
- ``voxel_sample``: one point per voxel.

E(b) = D(b) + F(b), m^2:

- D(b), the data term: the mean over the frame's data sample (the body points, one
  per ``data_spacing`` voxel) of the squared distance of each data point to the posed
  visible model (point-to-plane to its nearest visible fit point, never less than a
  third of the point distance, truncated at ``truncation``). ``rmse_m`` = sqrt(D).
- F(b), the free-space term (only with the frame's depth image): for the visible fit
  points the camera saw through, their squared distance to the nearest data point
  (truncated), summed and divided by the number of visible fit points.

The solvers guard E (never increasing); they report sqrt(D) at the start and at the
end, so RMSEs compare across solvers, starts and runs with or without depth.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from . import correspond
from . import skeleton as sk
from .capture import Intrinsics
from .geometry import vertex_normals
from .rig import Rig


@dataclass(frozen=True)
class FitSettings:
    """Fitting settings; units metres unless said."""

    solver: str = "articulated"            # "articulated" or "paper"
    correspondences: str = "cpd"           # "cpd" or "nearest"
    max_iterations: int = 8
    tolerance: float = 5e-3                # stop when E drops by less than this fraction
    sigma_start: float = 0.025             # CPD sigma at the first iteration
    # ... of a warm start, a sequence's frame starting from the previous frame's fit
    # (core.track), and its iterations at most: the pose is already within the
    # frame-to-frame motion. Calibration library bodies moving (synth --motion: petite
    # squat, lanky wave, tall-athletic march, 40 frames each), MPJPE mean of the three /
    # iterations a frame: 12 mm and 8 iterations 17.9 mm / 5.1, 8 mm and 8: 17.8 / 5.0,
    # 12 mm and 3: 18.2 / 3.4, 8 mm and 3: 18.4 / 3.2, 16 mm and 3: 18.5 / 3.3; 12 mm and 2
    # lost 1 mm on the squat. 3 iterations save a third of the fit's time for 0.4 mm.
    warm_sigma_start: float = 0.012
    warm_max_iterations: int = 3
    # ... annealed geometrically down to this. 8 mm: over the six calibration library
    # bodies (84 frames, whole pipeline) MPJPE 19.0 mm at 12 mm, 18.8 at 8, 19.0 at 6.
    sigma_end: float = 0.008
    sigma_decay: float = 0.7
    outlier_weight: float = 0.1            # CPD uniform component
    sample_spacing: float = 0.035          # model points for the solver: one per voxel
    data_spacing: float = 0.02             # data points: one per voxel
    # share of point-to-plane in the GN objective. Calibration library bodies: MPJPE
    # 19.4 mm at 0.5, 19.0 at 0.7, 18.7 at 0.85, 18.9 at 0.95; with sigma_end 8 mm, 18.5.
    point_to_plane: float = 0.85
    damping: float = 1e-3                  # Levenberg damping, relative to the diagonal
    prior_weight: float = 1e-4             # m^2 per rad^2 toward the start, for unseen parts
    truncation: float = 0.1                # E(b): data farther than this count as this
    energy_spacing: float = 0.015          # model points of E(b): one rest vertex per voxel
    # Limb restarts: refit a limb toward a cluster of data the fit left unexplained (a
    # tracker limb grossly off, a squat's folded leg). On the six calibration library
    # bodies (14 poses each, whole pipeline) they took MPJPE 19.4 -> 19.0 mm (walk_step
    # 25 -> 20 mm); on the held-out dev_teen 16+7 capture the squat 60 -> 24 mm.
    limb_restarts: bool = True
    # ... clusters of at least this many data points (data_spacing voxels): about a
    # forearm's visible side, 8 cm x 25 cm at 2 cm spacing. Every restart kept on the
    # calibration bodies had 58-168; 25 gave the same MPJPE at 1.76x the fit's CPU
    # time a frame (residue of the modelling gap triggers futile restarts), 50: 1.3x;
    # with RESTART_START_RATIO 1.24x (fit_frame CPU; 1.15x with cleaning and start).
    limb_unexplained: int = 50
    max_limb_restarts: int = 2             # ... the largest this many clusters
    restart_iterations: int = 4

    def __post_init__(self):
        if self.solver not in ("articulated", "paper"):
            raise ValueError(f"solver must be 'articulated' or 'paper', not {self.solver!r}")
        if self.correspondences not in ("cpd", "nearest"):
            raise ValueError(f"correspondences must be 'cpd' or 'nearest', not {self.correspondences!r}")


@dataclass(frozen=True)
class FrameFit:
    """One frame's fit. joints (18, 3) camera space, metres; energies: E(b) m^2 per
    accepted iterate (index 0 = the start), the objective the solver guards;
    data_energies: the data term D(b) m^2 at the same iterates (None: ``energies`` are
    data terms themselves, as for a fit read back from results.json); ``notes`` says
    what the user should know."""

    pose: sk.Pose
    joints: np.ndarray
    init_pose: sk.Pose
    init_joints: np.ndarray
    energies: tuple[float, ...]
    iterations: int
    converged: bool
    seconds: float
    notes: tuple[str, ...] = ()
    free_transforms: tuple[np.ndarray, np.ndarray] | None = None   # paper solver: R (18,3,3), T (18,3)
    data_energies: tuple[float, ...] | None = None
    # data points in the largest cluster the fit left unexplained (limb restarts), 0 if
    # not looked at or a restart was kept
    unexplained: int = 0

    @property
    def rmse_init(self) -> float:
        """RMSE (m) of the data sample to the model at the start: sqrt(D(b0))."""
        return float(np.sqrt((self.data_energies or self.energies)[0]))

    @property
    def rmse(self) -> float:
        """RMSE (m) of the data sample to the fitted model: sqrt(D(b))."""
        return float(np.sqrt((self.data_energies or self.energies)[-1]))


class FitModel:
    """What the fit needs from a rig, precomputed once.

    The fit points: one rest vertex per ``energy_spacing`` voxel (the model side of
    E(b), visibility and free space); the solver's sample: a coarser subset of those
    (``sample_spacing``) with dense LBS weights. Indices in ``sample`` are into the
    fit points.
    """

    def __init__(self, rig: Rig, settings: FitSettings):
        self.rig = rig
        rest = np.asarray(rig.rest_vertices, dtype=np.float64)
        keep = voxel_sample(rest, settings.energy_spacing) if settings.energy_spacing > 0 \
            else np.arange(len(rest))
        self.point_index = keep                                         # into rig vertices
        self.rest_points = rest[keep]
        self.rest_normals = vertex_normals(rest, rig.faces)[keep]
        self.point_weights = rig.weights[keep].tocsr()
        self.sample = voxel_sample(self.rest_points, settings.sample_spacing)
        self.sample_weights = self.point_weights[self.sample].toarray()  # (M, 18)
        self.sample_rest = self.rest_points[self.sample]
        # dominant joint of each point, for how much data each part has
        self.sample_owner = np.argmax(self.sample_weights, axis=1)
        self.vertex_owner = np.asarray(self.point_weights.argmax(axis=1)).ravel()

    def transform(self, rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fit points (P, 3) m and unit normals (P, 3) under per-joint transforms
        R (18, 3, 3), T (18, 3)."""
        blend = self.point_weights @ np.concatenate((rot.reshape(-1, 9), trans), axis=1)
        r = blend[:, :9].reshape(-1, 3, 3)
        verts = np.einsum("vab,vb->va", r, self.rest_points) + blend[:, 9:]
        normals = np.einsum("vab,vb->va", r, self.rest_normals)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        return verts, normals


@dataclass(frozen=True)
class Energy:
    """E(b) of one pose (``total`` = ``data`` + free-space term, m^2) and what it was
    computed from: posed fit points (P, 3) m, unit normals (P, 3), visible (P,) bool,
    free-space violations (P,) bool (visible points where the camera saw through), and
    each datum's distance (N,) m to the nearest visible fit point (inf beyond the
    truncation)."""

    total: float
    data: float
    verts: np.ndarray
    normals: np.ndarray
    visible: np.ndarray
    free_space: np.ndarray
    data_distance: np.ndarray


def energy(model: FitModel, transforms: tuple[np.ndarray, np.ndarray], data: np.ndarray,
           intrinsics: Intrinsics, settings: FitSettings, data_tree: cKDTree | None = None,
           depth: np.ndarray | None = None) -> Energy:
    """E(b) (module docstring) for per-joint transforms (R (18, 3, 3), T (18, 3)) and
    the frame's data sample (N, 3) m, camera space. depth: the frame's raw depth (H, W)
    m for the free-space term (None: no such term, total = data)."""
    verts, normals = model.transform(*transforms)
    vis = correspond.visible_points(verts, normals, intrinsics)
    free = np.zeros(len(verts), dtype=bool)
    free[vis] = correspond.free_space_violations(verts[vis], depth, intrinsics)
    d, dist = correspond.data_energy(verts[vis], normals[vis], data, settings.truncation,
                                     return_distances=True)
    f = correspond.free_space_energy(verts[vis], free[vis], data, settings.truncation, data_tree)
    return Energy(d + f, d, verts, normals, vis, free, dist)


def pose_energy(model: FitModel, pose: sk.Pose, data: np.ndarray, intrinsics: Intrinsics,
                settings: FitSettings, data_tree: cKDTree | None = None,
                depth: np.ndarray | None = None) -> Energy:
    """``energy`` of an articulated pose."""
    return energy(model, sk.skinning_transforms(model.rig.rest_joints, pose), data, intrinsics,
                  settings, data_tree, depth)


def voxel_sample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices (sorted) of one point per ``spacing`` m voxel: the one nearest the voxel
    centre. points (N, 3) m. One integer sort on (voxel, distance to its centre)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    scaled = points / spacing
    cells = np.floor(scaled).astype(np.int64)
    low = cells.min(axis=0)
    cells -= low
    dims = cells.max(axis=0) + 1
    key = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    centre_dist = ((scaled - cells - low - 0.5) ** 2).sum(axis=1)          # in [0, 0.75]
    order = np.argsort(key * 10 ** 7 + np.minimum((centre_dist * 1e6).astype(np.int64), 10 ** 7 - 1))
    sorted_key = key[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = sorted_key[1:] != sorted_key[:-1]
    return np.sort(order[first])
