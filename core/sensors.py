"""The depth camera: :class:`Intrinsics` (the pinhole model every stage uses) and its
presets, the one table of sensor intrinsics (name -> Intrinsics).

Each preset is the depth image of one sensor mode as a capture's ``intrinsics.json``
would hold it: size (px), focal lengths and principal point (px, OpenCV convention:
(0, 0) is the centre of the top-left pixel), ``depth_scale`` (metres per stored unit),
the sensor's working range (m) and frame rate. Keys match ``core.synth.scene.SENSORS``
for the sensors both know (kinect_v2, kinect_v1, azure_nfov).

A real unit differs from these nominal numbers (factory calibration: about 1-3 % in
focal length, a few pixels in the principal point); a source that carries its own
calibration (an Azure Kinect MKV, a RealSense bag, an organised cloud) is read with
that instead.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole depth camera. Pixels, metres per stored unit, metres, frames/s."""

    width: int = 512
    height: int = 424
    fx: float = 365.456
    fy: float = 365.456
    cx: float = 254.878
    cy: float = 205.395
    depth_scale: float = 0.001
    depth_min: float = 0.5
    depth_max: float = 4.5
    fps: float = 30.0

    def to_dict(self) -> dict:
        return asdict(self)

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 2) float64: ((u - cx) / fx, (v - cy) / fy) per pixel; times depth = (x, y)."""
        u = (np.arange(self.width) - self.cx) / self.fx
        v = (np.arange(self.height) - self.cy) / self.fy
        rays = np.empty((self.height, self.width, 2))
        rays[..., 0] = u[None, :]
        rays[..., 1] = v[:, None]
        return rays

    def back_project(self, depth_m: np.ndarray) -> np.ndarray:
        """Camera-space points of every valid pixel.

        depth_m: (H, W) metres, 0 = no reading. Returns (N, 3) float64 metres, row-major
        pixel order.
        """
        v, u = np.nonzero(depth_m > 0)
        z = depth_m[v, u].astype(np.float64)
        return np.column_stack(((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z))

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) camera-space metres -> (N, 2) pixel coordinates (u, v), float."""
        points = np.asarray(points, dtype=np.float64)
        z = points[:, 2]
        return np.column_stack((points[:, 0] * self.fx / z + self.cx,
                                points[:, 1] * self.fy / z + self.cy))


#: The capture contract's default sensor (CAPTURE_FORMAT.md): a Kinect v2 at 512x424.
KINECT_V2 = Intrinsics()

# Azure Kinect depth camera: one factory calibration (the pyk4a test recording's
# calibration.json; normalised cx 0.51297, cy 0.51692, fx 0.49278, fy 0.49290 of the
# 1024x1024 sensor), turned into each mode's pixels as the Sensor SDK does
# (transformation_get_mode_specific_camera_calibration: times the binned size, minus the
# mode's crop offset, minus 0.5 for pixel centres). Ranges: Microsoft's Azure Kinect DK
# hardware specification (operating range per depth mode). Lens distortion is not modelled.
_AK_CX, _AK_CY, _AK_FX, _AK_FY = 0.5129697919, 0.5169235468, 0.4927808940, 0.4929028451


def _azure(binned: int, crop: tuple[int, int], size: tuple[int, int], d_min: float,
           d_max: float, fps: float = 30.0) -> Intrinsics:
    return Intrinsics(width=size[0], height=size[1], fx=_AK_FX * binned, fy=_AK_FY * binned,
                      cx=_AK_CX * binned - crop[0] - 0.5, cy=_AK_CY * binned - crop[1] - 0.5,
                      depth_scale=0.001, depth_min=d_min, depth_max=d_max, fps=fps)


#: Azure Kinect modes (k4a depth modes; crops as the Sensor SDK's mode table).
AZURE_NFOV = _azure(1024, (192, 180), (640, 576), 0.5, 3.86)
AZURE_NFOV_BINNED = _azure(512, (96, 90), (320, 288), 0.5, 5.46)
AZURE_WFOV = _azure(1024, (0, 0), (1024, 1024), 0.25, 2.21, fps=15.0)  # 15 fps max in WFOV unbinned
AZURE_WFOV_BINNED = _azure(512, (0, 0), (512, 512), 0.25, 2.88)

#: Kinect v1 at 640x480: fx = fy = 525, cx 319.5, cy 239.5 (OpenNI / ROS openni_camera
#: nominal values; exact for the PCL five_people frame in tests/data). Range 0.5-5 m as
#: core.synth.scene.KINECT_V1 (beyond 5 m the noise passes 5 cm).
KINECT_V1 = Intrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5,
                       depth_scale=0.001, depth_min=0.5, depth_max=5.0, fps=30.0)

#: TUM RGB-D benchmark (Sturm et al. 2012, "File formats" and "Camera calibration" pages):
#: depth PNGs store 5000 per metre, registered to the colour camera, whose published
#: intrinsics per Freiburg sensor are these. Kinect v1 hardware: range as KINECT_V1.
_TUM = dict(width=640, height=480, depth_scale=1 / 5000, depth_min=0.5, depth_max=5.0, fps=30.0)
TUM_FR1 = Intrinsics(fx=517.3, fy=516.5, cx=318.6, cy=255.3, **_TUM)
TUM_FR2 = Intrinsics(fx=520.9, fy=521.0, cx=325.1, cy=249.7, **_TUM)
TUM_FR3 = Intrinsics(fx=535.4, fy=539.2, cx=320.1, cy=247.6, **_TUM)

#: Intel RealSense D435 at 640x480, 1 mm units: one unit's factory calibration (the
#: librealsense unit-test recording in tests/data/real, "Intel RealSense D435", depth
#: camera_info). D455: no unit's calibration at hand; both have an 87 degree depth field
#: of view (Intel's datasheet), so the D435 unit's focal length, principal point at the
#: centre. A .bag carries its own unit's numbers and is read with those. Ranges: Intel's
#: product pages (D435 ideal 0.3-3 m; D455 0.6-6 m).
REALSENSE_D435 = Intrinsics(width=640, height=480, fx=390.4315, fy=390.4315, cx=331.3879,
                            cy=242.1873, depth_scale=0.001, depth_min=0.3, depth_max=3.0,
                            fps=30.0)
REALSENSE_D455 = Intrinsics(width=640, height=480, fx=390.4315, fy=390.4315, cx=319.5,
                            cy=239.5, depth_scale=0.001, depth_min=0.6, depth_max=6.0, fps=30.0)

#: name -> intrinsics. Orbbec Femto Bolt / Femto Mega run the Azure Kinect's depth modes
#: (same sizes and ranges, Orbbec's specification); without one of their factory
#: calibrations the Azure numbers stand in for them.
SENSORS: dict[str, Intrinsics] = {
    "kinect_v2": KINECT_V2,          # the contract's defaults (CAPTURE_FORMAT.md)
    "kinect_v1": KINECT_V1,
    "azure_nfov": AZURE_NFOV,
    "azure_nfov_binned": AZURE_NFOV_BINNED,
    "azure_wfov": AZURE_WFOV,
    "azure_wfov_binned": AZURE_WFOV_BINNED,
    "femto_nfov": AZURE_NFOV,
    "femto_wfov": AZURE_WFOV,
    "realsense_d435": REALSENSE_D435,
    "realsense_d455": REALSENSE_D455,
    "tum_fr1": TUM_FR1,
    "tum_fr2": TUM_FR2,
    "tum_fr3": TUM_FR3,
}


def matching_sensors(width: int, height: int) -> list[str]:
    """Names of the presets whose depth image is width x height pixels."""
    return [name for name, intr in SENSORS.items() if (intr.width, intr.height) == (width, height)]


def sensor(name: str) -> Intrinsics:
    """The preset called ``name``; a DepthPoseError lists the names when it is unknown."""
    from .errors import DepthPoseError

    try:
        return SENSORS[name]
    except KeyError:
        raise DepthPoseError(f"unknown sensor {name!r}; use one of {', '.join(SENSORS)}") from None
