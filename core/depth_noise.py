"""Depth noise of a capture: sigma(z), the axial standard deviation at depth z.

Thresholds of the cleaning (plane bands, depth continuity) are multiples of sigma(z)
rather than absolute millimetres, so one setting serves a time-of-flight camera
(Kinect v2, Azure Kinect: a few mm at 3 m) and a structured-light one (Kinect v1:
several cm at 3 m, with visible disparity steps).

sigma(z) = a + b z^2 (metres). It is estimated from the capture's own frames
(:func:`estimate_noise`): for a plane, inverse depth 1/z is an affine function of the
pixel (u, v), so on a smooth surface the mean of 1/z over a symmetric window equals its
centre value; the residual, scaled back to depth (dz = -z^2 d(1/z)), is the noise.
Residuals are binned by depth, each bin's scale taken robustly (inter-quartile range;
a quantised sensor gives a discrete, not a Gaussian, residual) and a + b z^2 fitted
to the bins by non-negative least squares. Without enough smooth pixels a published
sensor model is used (:data:`KINECT_V1_NOISE`, :data:`KINECT_V2_NOISE`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.optimize import nnls

from .capture import Intrinsics


@dataclass(frozen=True)
class DepthNoise:
    """Axial depth noise sigma(z) = a + b z^2 (m, z in m). source: how it was found."""

    a: float
    b: float
    source: str = "model"

    def sigma(self, z):
        """Axial s.d. (m) at depth z (m), array or scalar."""
        return self.a + self.b * np.asarray(z, dtype=np.float64) ** 2

    def describe(self) -> str:
        return (f"depth noise {1000 * float(self.sigma(1.0)):.1f} mm at 1 m, "
                f"{1000 * float(self.sigma(3.0)):.1f} mm at 3 m ({self.source})")


#: Kinect v2 (time of flight): about 1.5 mm at 1 m and 3-4 mm at 3 m (Fankhauser et al.
#: 2015, "Kinect v2 for mobile robot navigation: evaluation and modeling", axial noise
#: at the image centre, rounded up for the image corners).
KINECT_V2_NOISE = DepthNoise(0.0010, 0.00045, "Kinect v2 model")

#: Kinect v1 (structured light): random error 1.425e-3 z^2 (Khoshelham and Elberink
#: 2012) plus the 1/8-pixel disparity step q = z^2 / (8 f b), f = 580 px, b = 7.5 cm,
#: i.e. q = 2.87e-3 z^2, whose uniform error adds q / sqrt(12) = 0.83e-3 z^2 in
#: quadrature: sigma = 1.65e-3 z^2 (1.5 cm at 3 m).
KINECT_V1_NOISE = DepthNoise(0.0005, 0.00165, "Kinect v1 model")

#: Half-width (pixels) of the window of the local-plane residual. Wide enough that the
#: spatially correlated noise of a structured-light sensor (9x9 correlation window)
#: shows, small enough that a body's curvature (15 cm radius at 3 m: 3 mm sagitta over
#: 11 pixels) does not.
_WINDOW = 5
#: A window is smooth when its depth spread is below this fraction of its depth (no
#: depth edge, no mixed pixel) - an 8% spread is 24 cm at 3 m, far above any noise.
_SMOOTH_SPREAD = 0.08
#: Depth bins (m) and the fewest residuals a bin needs to count.
_BIN = 0.25
_MIN_PER_BIN = 300


def default_noise(intrinsics: Intrinsics) -> DepthNoise:
    """The sensor model to fall back on: a 640x480 frame is taken for a structured-light
    camera (Kinect v1, Xtion), anything else for a time-of-flight one (a guess; noted)."""
    if (intrinsics.width, intrinsics.height) == (640, 480):
        return KINECT_V1_NOISE
    return KINECT_V2_NOISE


def estimate_noise(depths, intrinsics: Intrinsics, stride: int = 2) -> DepthNoise:
    """sigma(z) of a capture from its depth frames (a list of (H, W) m, 0 = no reading).

    Uses up to three frames, every ``stride``-th residual. Falls back to
    :func:`default_noise` when fewer than two depth bins hold enough smooth pixels.
    """
    zs, rs = [], []
    for depth in list(depths)[:3]:
        z = np.asarray(depth, dtype=np.float64)
        valid = np.isfinite(z) & (z > 0)
        if valid.sum() < 1000:
            continue
        inv = np.where(valid, 1.0 / np.where(valid, z, 1.0), 0.0)
        size = 2 * _WINDOW + 1
        count = ndimage.uniform_filter(valid.astype(np.float64), size, mode="constant")
        mean_inv = ndimage.uniform_filter(inv, size, mode="constant")
        zmax = ndimage.maximum_filter(np.where(valid, z, 0.0), size, mode="constant")
        zmin = ndimage.minimum_filter(np.where(valid, z, np.inf), size, mode="constant")
        full = count > 1.0 - 0.5 / size ** 2
        smooth = valid & full & ((zmax - zmin) < _SMOOTH_SPREAD * z)
        smooth[::, 1::stride] = False
        smooth[1::stride] = False
        zc = z[smooth]
        resid = (mean_inv[smooth] - inv[smooth]) * zc * zc      # dz = -z^2 d(1/z)
        zs.append(zc)
        rs.append(resid)
    if not zs:
        return default_noise(intrinsics)
    z = np.concatenate(zs)
    r = np.concatenate(rs)
    bins = np.floor(z / _BIN).astype(np.int64)
    order = np.argsort(bins, kind="stable")
    bins, z, r = bins[order], z[order], r[order]
    starts = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])
    ends = np.r_[starts[1:], len(bins)]
    centres, scales, weights = [], [], []
    window_n = (2 * _WINDOW + 1) ** 2
    for s, e in zip(starts, ends):          # one per 25 cm depth bin (about 20 bins)
        if e - s < _MIN_PER_BIN:
            continue
        q25, q75 = np.percentile(r[s:e], [25, 75])
        # IQR / 1.349 is the s.d. of a normal; the residual against a window mean has
        # variance sigma^2 (1 - 1/n)
        scales.append((q75 - q25) / 1.349 / np.sqrt(1.0 - 1.0 / window_n))
        centres.append(float(np.median(z[s:e])))
        weights.append(np.sqrt(e - s))
    if len(centres) < 2 or max(centres) - min(centres) < 0.4:
        return default_noise(intrinsics)
    c = np.asarray(centres)
    w = np.asarray(weights) / np.asarray(scales).clip(1e-4)     # relative error per bin
    A = np.stack([np.ones_like(c), c * c], axis=1) * w[:, None]
    (a, b), _ = nnls(A, np.asarray(scales) * w)
    # never below a 0.5 mm floor (the 1 mm quantisation of the PNGs alone is 0.3 mm)
    return DepthNoise(max(float(a), 0.0005), float(b), "estimated from the frames")
