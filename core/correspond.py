"""Correspondences between the posed model and one view's depth points.

Coherent Point Drift (Myronenko and Song 2010) with the model points as GMM centroids
and a uniform outlier component, truncated to each data point's nearest model points
within a few sigma (KD-tree), so an E-step costs about what nearest neighbours cost.
Only the model's side the camera sees takes part: back faces and points hidden behind
other parts (a coarse z-buffer of the posed model) are left out.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .capture import Intrinsics


def visible_points(points: np.ndarray, normals: np.ndarray, intrinsics: Intrinsics,
                   cell: int = 4, margin: float = 0.03, facing: float = 0.05) -> np.ndarray:
    """Which model points (M, 3) m with unit normals (M, 3) the camera at the origin sees.

    A point is visible when it faces the camera (n . view < -facing) and lies within
    ``margin`` m of the nearest model surface in its z-buffer cell (``cell`` pixels).
    Returns (M,) bool.
    """
    z = points[:, 2]
    view = points / np.maximum(np.linalg.norm(points, axis=1, keepdims=True), 1e-9)
    front = (np.einsum("ij,ij->i", normals, view) < -facing) & (z > 0.05)
    uv = intrinsics.project(np.where(z[:, None] > 0.05, points, [0, 0, 1]))
    w, h = -(-intrinsics.width // cell), -(-intrinsics.height // cell)
    cu = np.clip((uv[:, 0] // cell).astype(np.int64), 0, w - 1)
    cv = np.clip((uv[:, 1] // cell).astype(np.int64), 0, h - 1)
    cells = cv * w + cu
    zbuf = np.full(w * h, np.inf)
    np.minimum.at(zbuf, cells[front], z[front])
    return front & (z <= zbuf[cells] + margin)


@dataclass(frozen=True)
class Targets:
    """Per-model-point correspondence: a target (M, 3) m and a weight (M,) >= 0.

    Minimising sum_m weight_m |target_m - y_m|^2 over the model points y equals the
    CPD M-step objective up to a constant.
    """

    targets: np.ndarray
    weights: np.ndarray
    outlier_fraction: float


def cpd_targets(model: np.ndarray, data: np.ndarray, sigma: float, outlier_weight: float = 0.1,
                neighbours: int = 8, model_tree: cKDTree | None = None) -> Targets:
    """CPD E-step truncated to ``neighbours`` model points within 3 sigma of each datum.

    model: (M, 3) GMM centroids (posed visible model points), data: (N, 3), metres;
    sigma: GMM standard deviation, m; outlier_weight: w of the uniform component.
    """
    m, n = len(model), len(data)
    # sliding-midpoint splits: 40% faster to build than a balanced tree, as fast to query
    tree = model_tree if model_tree is not None else cKDTree(model, balanced_tree=False)
    k = min(neighbours, m)
    dist, idx = tree.query(data, k=k, distance_upper_bound=3.0 * sigma)
    if k == 1:
        dist, idx = dist[:, None], idx[:, None]
    valid = np.isfinite(dist)
    gauss = np.where(valid, np.exp(-0.5 * (np.where(valid, dist, 0.0) / sigma) ** 2), 0.0)
    c = (2.0 * np.pi * sigma ** 2) ** 1.5 * outlier_weight / (1.0 - outlier_weight) * m / max(n, 1)
    # the Gaussian normaliser cancels except against c, which absorbs (2 pi sigma^2)^(3/2)
    post = gauss / (gauss.sum(axis=1, keepdims=True) + c)        # (N, k) P(m | n)
    flat_idx = np.where(valid, idx, 0).ravel()
    flat_p = post.ravel()
    weight = np.bincount(flat_idx, weights=flat_p, minlength=m)
    acc = np.stack([np.bincount(flat_idx, weights=flat_p * np.repeat(data[:, a], k), minlength=m)
                    for a in range(3)], axis=1)
    targets = np.where(weight[:, None] > 1e-12, acc / np.maximum(weight[:, None], 1e-12), model)
    outliers = 1.0 - post.sum(axis=1)
    return Targets(targets, weight, float(outliers.mean()) if n else 1.0)


def nearest_targets(model: np.ndarray, data: np.ndarray, max_distance: float,
                    data_tree: cKDTree | None = None) -> Targets:
    """Plain nearest neighbours, both ways, for comparison with CPD.

    Each model point is pulled to its nearest datum and each datum pulls its nearest
    model point; pairs farther than ``max_distance`` m are dropped. (M, 3), (N, 3) m.
    """
    m = len(model)
    tree = data_tree if data_tree is not None else cKDTree(data)
    d_md, i_md = tree.query(model, distance_upper_bound=max_distance)
    ok = np.isfinite(d_md)
    weight = ok.astype(np.float64)
    acc = np.where(ok[:, None], data[np.where(ok, i_md, 0)], 0.0)
    d_dm, i_dm = cKDTree(model).query(data, distance_upper_bound=max_distance)
    ok2 = np.isfinite(d_dm)
    weight += np.bincount(i_dm[ok2], minlength=m)
    acc += np.stack([np.bincount(i_dm[ok2], weights=data[ok2, a], minlength=m) for a in range(3)], 1)
    targets = np.where(weight[:, None] > 0, acc / np.maximum(weight[:, None], 1), model)
    return Targets(targets, weight, float(1.0 - ok2.mean()) if len(data) else 1.0)


def free_space_violations(points: np.ndarray, depth: np.ndarray | None, intrinsics: Intrinsics,
                          margin: float = 0.04) -> np.ndarray:
    """Which model points (M, 3) m lie where the camera saw through: the raw depth
    (H, W) m at their pixel is farther than them by more than ``margin`` m (a wall, the
    floor, anything behind). Pixels without a reading say nothing. Returns (M,) bool."""
    if depth is None or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    uv = np.rint(intrinsics.project(points)).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < depth.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < depth.shape[0])
    observed = np.zeros(len(points))
    observed[inside] = depth[uv[inside, 1], uv[inside, 0]]
    return (observed > 0) & (observed > points[:, 2] + margin)


def data_energy(model: np.ndarray, model_normals: np.ndarray, data: np.ndarray,
                truncation: float = 0.1, model_tree: cKDTree | None = None,
                return_distances: bool = False):
    """The data term D(b) of E(b), m^2 (its square root is the reported rmse_m).

    The mean over the data points (N, 3) of the squared distance to the posed visible
    model (M, 3): point-to-plane to the nearest model point (unit normals (M, 3)),
    never less than a third of the point distance (against tangent slip), truncated at
    ``truncation`` m so stray points count as a constant. NaN without points.
    return_distances: also return each datum's distance (N,) m to its nearest model
    point (inf beyond ``truncation``).
    """
    if len(data) == 0 or len(model) == 0:
        nan = float("nan")
        return (nan, np.full(len(data), np.inf)) if return_distances else nan
    t2 = truncation ** 2
    tree = model_tree if model_tree is not None else cKDTree(model, balanced_tree=False)
    dist, idx = tree.query(data, distance_upper_bound=truncation)
    ok = np.isfinite(dist)
    d2 = np.full(len(data), t2)
    plane = np.einsum("ij,ij->i", data[ok] - model[idx[ok]], model_normals[idx[ok]])
    d2[ok] = np.maximum(plane ** 2, (dist[ok] / 3.0) ** 2)
    return (float(d2.mean()), dist) if return_distances else float(d2.mean())


def free_space_energy(model: np.ndarray, free_space: np.ndarray, data: np.ndarray,
                      truncation: float = 0.1, data_tree: cKDTree | None = None) -> float:
    """The free-space term of E(b), m^2: for the visible model points (M, 3) where the
    camera saw through (``free_space`` (M,) bool), their squared distance to the nearest
    data point (N, 3), truncated at ``truncation`` m, summed over them and divided by M
    (a limb put where the camera sees a wall costs). 0 when none."""
    if len(model) == 0 or not free_space.any() or len(data) == 0:
        return 0.0
    tree = data_tree if data_tree is not None else cKDTree(data)
    back, _ = tree.query(model[free_space], distance_upper_bound=truncation)
    return float((np.minimum(back, truncation) ** 2).sum() / len(model))
