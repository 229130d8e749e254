"""Room, camera and Kinect v2-like depth rendering for synthetic captures.

World frame ("level" frame): OpenCV-like axes at the camera centre but levelled,
+x right, +y down (gravity), +z forward horizontally, metres; the floor is y = h.
Camera space is the contract's OpenCV camera space; ``x_world = R_cw @ x_cam``.

Noise model (per pixel, all independent unless said):
- axial: normal, sigma = (0.6 mm + 0.25 mm * z^2 [z in m]) / sqrt(max(cos i, 0.2)),
  i the incidence angle (1.6 mm at 2 m, 2.9 mm at 3 m, head-on);
- systematic "wiggling" of time-of-flight: +-1.0 mm * sin(2 pi z / 1.25 m + phase),
  fixed per capture;
- lateral: each pixel's ray jittered by 0.2 px (s.d.);
- mixed ("flying") pixels where a pixel straddles a depth jump of more than 4 cm:
  4 sub-rays per such pixel; 55% of them take a random convex mix of the sub-ray
  depths (values between foreground and background), 25% are dropped, 20% kept;
- dropouts: incidence beyond 76 deg, with probability rising to 1 at 88 deg;
  0.2% isolated random pixels; 0-3 small blobs (radius 2-5 px) a frame; no reading
  outside [depth_min, depth_max];
- quantisation to 1 mm (the PNG).

That is :class:`NoiseModel` (time of flight; ``AZURE_NFOV_NOISE`` is the same kind
with Azure Kinect numbers). :class:`StructuredLightNoise` is Kinect v1's (see its
docstring). ``SENSORS`` holds each sensor's intrinsics and noise: the one source of
truth for both.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .. import sensors as _presets
from ..capture import KINECT_V2, Intrinsics

#: Label values of the truth label images. "person" is a second person (not the subject).
LABELS = {"none": 0, "body": 1, "floor": 2, "wall": 3, "box": 4, "chair": 5, "curtain": 6,
          "shelf": 7, "door": 8, "door_frame": 9, "bag": 10, "person": 11}


@dataclass(frozen=True)
class NoiseModel:
    """Kinect v2-like depth noise; see the module docstring. Lengths in metres."""

    axial_base: float = 0.0006
    axial_quad: float = 0.00025       # per m^2
    wiggle_amplitude: float = 0.001
    wiggle_period: float = 1.25
    lateral_px: float = 0.2
    edge_jump: float = 0.04
    mixed_fraction: float = 0.55
    edge_drop_fraction: float = 0.25
    grazing_start_deg: float = 76.0
    grazing_end_deg: float = 88.0
    random_dropout: float = 0.002
    max_blobs: int = 3
    kind: ClassVar[str] = "tof"

    def axial_sigma(self, z, cos_incidence):
        """Axial s.d. (m) at depth z (m) and cos(incidence), arrays of one shape."""
        return (self.axial_base + self.axial_quad * z * z) / np.sqrt(
            np.maximum(cos_incidence, 0.2))

    def to_dict(self) -> dict:
        """The numbers (truth.json)."""
        return dict(self.__dict__)


#: Azure Kinect NFOV unbinned, time of flight like Kinect v2 with its own numbers.
#: Axial: 0.4 mm + 0.12 mm z^2 (0.9 mm at 2 m, 1.5 mm at 3 m) and a 1.5 mm systematic
#: wiggle: Tolgyessy et al. 2021 (Sensors 21(2), "Evaluation of the Azure Kinect and its
#: comparison to Kinect V1 and Kinect V2") report random error ~1-2 mm s.d. and
#: systematic error ~1-2 mm at 1-3 m; the wiggle period is unknown to us (Kinect v2's
#: kept). The SDK invalidates most mixed pixels at depth edges, so fewer mixed values
#: and more edge holes than Kinect v2 (0.3 / 0.45, our choice, not fitted to anything).
AZURE_NFOV_NOISE = NoiseModel(axial_base=0.0004, axial_quad=0.00012, wiggle_amplitude=0.0015,
                              lateral_px=0.15, mixed_fraction=0.3, edge_drop_fraction=0.45,
                              grazing_start_deg=75.0, random_dropout=0.001)


@dataclass(frozen=True)
class StructuredLightNoise:
    """Kinect v1 (PrimeSense structured light) depth noise. Lengths in metres.

    The sensor measures disparity d = f b / z (px) against its projector, ``baseline``
    b = 7.5 cm to the camera's +x. Per pixel:
    - disparity noise: normal, ``disparity_sigma_px`` independent per pixel plus a
      spatially correlated part (``correlated_sigma_px``, Gaussian-smoothed over
      ``correlation_px``: the matching window), then quantised to ``disparity_step_px``
      = 1/8 px; depth steps z^2 / (f b) / 8 (2.9 cm at 3 m). Total axial s.d.
      z^2 / (f b) * sqrt(0.05^2 + 0.05^2 + (1/8)^2 / 12) px = 2.0e-3 z^2 m (18 mm at
      3 m): the middle of the 1.4e-3 .. 2.8e-3 z^2 of Khoshelham & Elberink 2012
      (Sensors 12(2)), chosen there, not fitted;
    - shadows: no reading where the projector's ray to the surface is blocked (the
      band left of each foreground object), exact by a second ray cast;
    - edges: the matching window fattens the foreground; pixels at a depth jump over
      ``edge_jump`` take the nearest neighbour's depth (``edge_fatten_fraction``) or
      are dropped (``edge_drop_fraction``);
    - dropouts: incidence beyond ``grazing_start_deg`` (rising to 1 at
      ``grazing_end_deg``), isolated random pixels, 0-``max_blobs`` blobs; no ToF wiggle,
      no mixed values between fore- and background;
    - no reading outside [depth_min, depth_max], 1 mm PNG quantisation.
    """

    baseline: float = 0.075
    disparity_step_px: float = 0.125
    disparity_sigma_px: float = 0.05
    correlated_sigma_px: float = 0.05
    correlation_px: float = 3.0
    lateral_px: float = 0.2
    edge_jump: float = 0.04
    edge_fatten_fraction: float = 0.5
    edge_drop_fraction: float = 0.3
    grazing_start_deg: float = 76.0     # Kinect v2's numbers: we know no better for v1
    grazing_end_deg: float = 88.0
    random_dropout: float = 0.003
    max_blobs: int = 4
    kind: ClassVar[str] = "structured_light"

    def axial_sigma(self, z, focal_px):
        """Axial s.d. (m) at depth z (m) for a camera of focal length ``focal_px``."""
        px = np.sqrt(self.disparity_sigma_px ** 2 + self.correlated_sigma_px ** 2
                     + self.disparity_step_px ** 2 / 12.0)
        return np.asarray(z) ** 2 / (focal_px * self.baseline) * px

    def depth_levels(self, focal_px, z_min, z_max):
        """(N,) the depths (m) the quantised disparity can take in [z_min, z_max]."""
        fb = focal_px * self.baseline
        k = np.arange(np.ceil(fb / z_max / self.disparity_step_px),
                      np.floor(fb / z_min / self.disparity_step_px) + 1)
        return np.sort(fb / (k * self.disparity_step_px))

    def to_dict(self) -> dict:
        return {"kind": self.kind, **self.__dict__}


#: Intrinsics of the synthetic sensors: core.sensors, the one table of presets
#: (each number's source is given there).
KINECT_V1 = _presets.sensor("kinect_v1")
AZURE_NFOV = _presets.sensor("azure_nfov")


@dataclass(frozen=True)
class Sensor:
    """A depth camera model: intrinsics (contract's intrinsics.json) and its noise."""

    name: str
    intrinsics: Intrinsics
    noise: object


SENSORS = {"kinect_v2": Sensor("kinect_v2", KINECT_V2, NoiseModel()),
           "kinect_v1": Sensor("kinect_v1", KINECT_V1, StructuredLightNoise()),
           "azure_nfov": Sensor("azure_nfov", AZURE_NFOV, AZURE_NFOV_NOISE)}


@dataclass(frozen=True)
class Camera:
    """A static depth camera: height above the floor (m), pitch down and roll (deg)."""

    height: float
    pitch_deg: float
    roll_deg: float

    @property
    def R_cw(self) -> np.ndarray:
        """(3, 3) camera -> world rotation (columns: camera axes in the world)."""
        p, r = np.radians(self.pitch_deg), np.radians(self.roll_deg)
        pitch = np.array([[1, 0, 0], [0, np.cos(p), np.sin(p)], [0, -np.sin(p), np.cos(p)]])
        roll = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
        return pitch @ roll

    def floor_plane(self) -> np.ndarray:
        """(4,) floor plane in camera space: n . x + d = 0, n unit, pointing up."""
        n = self.R_cw.T @ np.array([0.0, -1.0, 0.0])
        return np.append(n, self.height)

    def up(self) -> np.ndarray:
        """(3,) the upward vertical in camera space."""
        return self.R_cw.T @ np.array([0.0, -1.0, 0.0])

    def to_camera(self, points_world):
        """(N, 3) world -> camera, metres."""
        return np.asarray(points_world) @ self.R_cw

    def to_world(self, points_cam):
        return np.asarray(points_cam) @ self.R_cw.T


@dataclass(frozen=True)
class Prop:
    """A static scene mesh in camera space: vertices (N, 3) m, faces (M, 3), label."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    label: int
    info: dict = field(default_factory=dict)


def _box_mesh(centre, half, yaw_deg):
    """Closed box (8 vertices, 12 outward triangles) in the world frame."""
    s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    c, sn = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    R = np.array([[c, 0, sn], [0, 1, 0], [-sn, 0, c]])
    V = (s * half) @ R.T + centre
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, F


def _merge(parts):
    V, F, n = [], [], 0
    for v, f in parts:
        V.append(v)
        F.append(f + n)
        n += len(v)
    return np.concatenate(V), np.concatenate(F)


def box_prop(cam, centre_xz, size, yaw_deg):
    """A box standing on the floor; centre_xz world (x, z), size (w, h, d) m."""
    half = np.asarray(size) / 2
    centre = np.array([centre_xz[0], cam.height - half[1], centre_xz[1]])
    V, F = _box_mesh(centre, half, yaw_deg)
    return Prop("box", cam.to_camera(V), F, LABELS["box"],
                dict(size=[float(v) for v in size], yaw_deg=float(yaw_deg),
                     bounds_centre=centre.tolist(), bounds_half=half.tolist()))


def chair_prop(cam, centre_xz, yaw_deg, seat=0.44, width=0.44, back=0.45):
    """A simple chair (4 legs, seat, backrest) standing on the floor."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    h = cam.height
    base = np.array([centre_xz[0], h, centre_xz[1]])
    parts = []
    leg = 0.02
    for lx in (-1, 1):
        for lz in (-1, 1):
            off = np.array([lx * (width / 2 - leg), -seat / 2, lz * (width / 2 - leg)])
            parts.append(_box_mesh(base + R @ off, (leg, seat / 2, leg), yaw_deg))
    parts.append(_box_mesh(base + np.array([0, -seat - 0.02, 0]), (width / 2, 0.02, width / 2),
                           yaw_deg))
    back_c = base + R @ np.array([0, -seat - 0.04 - back / 2, -width / 2 + 0.02])
    parts.append(_box_mesh(back_c, (width / 2, back / 2, 0.02), yaw_deg))
    V, F = _merge(parts)
    return Prop("chair", cam.to_camera(V), F, LABELS["chair"],
                dict(seat=seat, width=width, yaw_deg=float(yaw_deg),
                     bounds_centre=(base - np.array([0, (seat + 0.04 + back) / 2, 0])).tolist(),
                     bounds_half=[width / 2, (seat + 0.04 + back) / 2, width / 2]))


def room_props(cam, wall_distance, wall_yaw_deg):
    """Floor and back wall as large quads, camera space."""
    h = cam.height
    floor = np.array([[-6, h, -0.5], [6, h, -0.5], [6, h, wall_distance + 2],
                      [-6, h, wall_distance + 2]], float)
    c, s = np.cos(np.radians(wall_yaw_deg)), np.sin(np.radians(wall_yaw_deg))
    wall = np.array([[-6, h + 0.05, 0], [6, h + 0.05, 0], [6, h - 3.0, 0], [-6, h - 3.0, 0]], float)
    wall = wall @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]).T + np.array([0, 0, wall_distance])
    quad = np.array([[0, 2, 1], [0, 3, 2]])
    return [Prop("floor", cam.to_camera(floor), quad, LABELS["floor"]),
            Prop("wall", cam.to_camera(wall), quad, LABELS["wall"],
                 dict(distance=wall_distance, yaw_deg=wall_yaw_deg))]


def box_distance(points_world, prop: Prop):
    """Distance (m) of world points (N, 3) to a prop's bounding box (0 inside)."""
    c = np.asarray(prop.info["bounds_centre"])
    half = np.asarray(prop.info["bounds_half"])
    yaw = np.radians(prop.info["yaw_deg"])
    R = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    q = np.abs((np.asarray(points_world) - c) @ R) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1)


class Renderer:
    """Ray casts meshes (camera space) through the pixel grid of ``intrinsics``."""

    def __init__(self, intrinsics: Intrinsics):
        self.intr = intrinsics
        rays = intrinsics.pixel_rays()
        self.dirs = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], axis=2)

    def _scene(self, meshes):
        import open3d as o3d

        scene = o3d.t.geometry.RaycastingScene()
        ids = {}
        for V, F, label in meshes:
            m = o3d.t.geometry.TriangleMesh()
            m.vertex.positions = o3d.core.Tensor(np.asarray(V, np.float32))
            m.triangle.indices = o3d.core.Tensor(np.asarray(F, np.int32))
            ids[scene.add_triangles(m)] = label
        return scene, ids

    @staticmethod
    def _cast(scene, dirs):
        import open3d as o3d

        shape = dirs.shape[:-1]
        rays = np.zeros(shape + (6,), np.float32)
        rays[..., 3:] = dirs
        out = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)
        return (out["t_hit"].numpy(), out["geometry_ids"].numpy().astype(np.int64),
                out["primitive_normals"].numpy())

    def render(self, meshes, rng=None, noise=None, wiggle_phase=0.0):
        """Depth (H, W) float64 m (0 = no reading) and labels (H, W) uint8.

        meshes: list of (vertices (N, 3), faces (M, 3), label), camera space. Without
        ``noise`` the depth is the exact ray-cast z at pixel centres, no range cut.
        """
        scene, ids = self._scene(meshes)
        intr = self.intr
        dirs = self.dirs
        if noise is not None:
            jit = rng.normal(0.0, noise.lateral_px, dirs.shape[:2] + (2,))
            dirs = dirs.copy()
            dirs[..., 0] += jit[..., 0] / intr.fx
            dirs[..., 1] += jit[..., 1] / intr.fy
        t, gid, normals = self._cast(scene, dirs.astype(np.float32))
        hit = np.isfinite(t)
        lut = np.zeros(max(ids) + 2, np.uint8)
        for k, lab in ids.items():
            lut[k] = lab
        labels = np.where(hit, lut[np.where(hit, gid, 0)], 0).astype(np.uint8)
        depth = np.where(hit, t, 0.0).astype(np.float64)          # t is z: dirs have z = 1
        if noise is None:
            return depth, labels
        if noise.kind == "structured_light":
            return self._add_structured_light_noise(scene, depth, normals, dirs, rng, noise), labels
        return self._add_noise(scene, depth, normals, dirs, rng, noise, wiggle_phase), labels

    def _add_noise(self, scene, depth, normals, dirs, rng, nm: NoiseModel, wiggle_phase):
        intr = self.intr
        H, W = depth.shape
        valid = depth > 0
        unit = dirs / np.linalg.norm(dirs, axis=2, keepdims=True)
        cos_i = np.abs(np.einsum("hwc,hwc->hw", np.nan_to_num(normals), unit))
        z = depth
        out = z + rng.normal(0.0, 1.0, z.shape) * nm.axial_sigma(z, cos_i)
        out += nm.wiggle_amplitude * np.sin(2 * np.pi * z / nm.wiggle_period + wiggle_phase)
        # mixed pixels at depth jumps (no reading counts as far)
        far = np.where(valid, z, 10.0)
        pad = np.pad(far, 1, mode="edge")
        stack = np.stack([pad[1 + dy:H + 1 + dy, 1 + dx:W + 1 + dx]
                          for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
        edge = (stack.max(0) - stack.min(0)) > nm.edge_jump
        vs, us = np.nonzero(edge)
        drop = np.zeros((H, W), bool)
        if len(vs):
            offs = np.array([[-0.35, -0.35], [0.35, -0.35], [-0.35, 0.35], [0.35, 0.35]])
            sub = np.empty((len(vs), 4, 3), np.float32)
            sub[..., 0] = dirs[vs, us, 0][:, None] + offs[None, :, 0] / intr.fx
            sub[..., 1] = dirs[vs, us, 1][:, None] + offs[None, :, 1] / intr.fy
            sub[..., 2] = 1.0
            ts, _, _ = self._cast(scene, sub)
            ts = np.where(np.isfinite(ts), ts, np.nan)
            spread = np.nanmax(np.where(np.isnan(ts), -np.inf, ts), 1) - \
                np.nanmin(np.where(np.isnan(ts), np.inf, ts), 1)
            real = np.isfinite(spread) & (spread > nm.edge_jump) & ~np.all(np.isnan(ts), 1)
            u01 = rng.random(len(vs))
            w = rng.dirichlet(np.ones(4), len(vs))
            w = np.where(np.isnan(ts), 0.0, w)
            wsum = w.sum(1)
            mixed_val = np.where(wsum > 0, np.nansum(np.nan_to_num(ts) * w, 1) / np.maximum(wsum, 1e-9), 0)
            mix = real & (u01 < nm.mixed_fraction) & (wsum > 0)
            dropped = real & (u01 >= nm.mixed_fraction) & (u01 < nm.mixed_fraction + nm.edge_drop_fraction)
            out[vs[mix], us[mix]] = mixed_val[mix] + rng.normal(0, 0.002, int(mix.sum()))
            drop[vs[dropped], us[dropped]] = True
        # dropouts: grazing angle, random pixels, blobs
        inc = np.degrees(np.arccos(np.clip(cos_i, 0, 1)))
        p_graze = np.clip((inc - nm.grazing_start_deg) / (nm.grazing_end_deg - nm.grazing_start_deg),
                          0, 1) ** 2
        drop |= rng.random((H, W)) < p_graze
        drop |= rng.random((H, W)) < nm.random_dropout
        vv, uu = np.mgrid[0:H, 0:W]
        for _ in range(int(rng.integers(0, nm.max_blobs + 1))):
            cu, cv, r = rng.uniform(0, W), rng.uniform(0, H), rng.uniform(2, 5)
            drop |= (uu - cu) ** 2 + (vv - cv) ** 2 < r * r
        out[drop | ~valid] = 0.0
        out[(out < intr.depth_min) | (out > intr.depth_max)] = 0.0
        return out

    def _add_structured_light_noise(self, scene, depth, normals, dirs, rng,
                                    nm: StructuredLightNoise):
        """Kinect v1 noise on the ray-cast depth (H, W) m; see StructuredLightNoise."""
        from scipy import ndimage

        intr = self.intr
        H, W = depth.shape
        valid = depth > 0
        P = dirs * depth[..., None]                                     # (H, W, 3) m
        # shadows: the projector's ray to each surface point is blocked
        proj = np.array([nm.baseline, 0.0, 0.0])
        to_p = P[valid] - proj
        dist = np.linalg.norm(to_p, axis=1)
        rays = np.concatenate([np.broadcast_to(proj, to_p.shape), to_p / dist[:, None]], 1)
        import open3d as o3d

        t_proj = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)),
                                 nthreads=1)["t_hit"].numpy()
        shadow = np.zeros((H, W), bool)
        shadow[valid] = t_proj < dist - 0.01
        # disparity noise (independent + smooth) and 1/8 px quantisation
        fb = intr.fx * nm.baseline
        smooth = ndimage.gaussian_filter(rng.normal(0.0, 1.0, (H, W)), nm.correlation_px,
                                         mode="reflect")
        smooth *= 2.0 * np.sqrt(np.pi) * nm.correlation_px   # unit s.d. (white noise, 2-D)
        disp = fb / np.where(valid, depth, 1.0)
        disp += rng.normal(0.0, nm.disparity_sigma_px, (H, W)) + nm.correlated_sigma_px * smooth
        disp = np.maximum(np.round(disp / nm.disparity_step_px), 1.0) * nm.disparity_step_px
        out = np.where(valid, fb / disp, 0.0)
        # edges: the matching window fattens the foreground, or loses the pixel
        far = np.where(valid, depth, 10.0)
        near3 = ndimage.minimum_filter(far, 3, mode="nearest")
        edge = (ndimage.maximum_filter(far, 3, mode="nearest") - near3) > nm.edge_jump
        u01 = rng.random((H, W))
        fatten = edge & (u01 < nm.edge_fatten_fraction) & (near3 < 10.0)
        near_q = np.where(near3 < 10.0, fb / (np.round(fb / np.minimum(near3, 9.0)
                                                        / nm.disparity_step_px)
                                               * nm.disparity_step_px), 0.0)
        out = np.where(fatten, near_q, out)
        drop = edge & (u01 >= nm.edge_fatten_fraction) & \
            (u01 < nm.edge_fatten_fraction + nm.edge_drop_fraction)
        drop |= shadow & ~fatten
        unit = dirs / np.linalg.norm(dirs, axis=2, keepdims=True)
        cos_i = np.abs(np.einsum("hwc,hwc->hw", np.nan_to_num(normals), unit))
        inc = np.degrees(np.arccos(np.clip(cos_i, 0, 1)))
        span = nm.grazing_end_deg - nm.grazing_start_deg
        p_graze = np.clip((inc - nm.grazing_start_deg) / span, 0, 1) ** 2
        drop |= (rng.random((H, W)) < p_graze) & ~fatten
        drop |= rng.random((H, W)) < nm.random_dropout
        vv, uu = np.mgrid[0:H, 0:W]
        for _ in range(int(rng.integers(0, nm.max_blobs + 1))):
            cu, cv, r = rng.uniform(0, W), rng.uniform(0, H), rng.uniform(2, 6)
            drop |= (uu - cu) ** 2 + (vv - cv) ** 2 < r * r
        out[drop | ~(valid | fatten)] = 0.0
        out[(out < intr.depth_min) | (out > intr.depth_max)] = 0.0
        return out
