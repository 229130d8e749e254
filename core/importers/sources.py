"""Readers of depth sources: each gives intrinsics and a stream of depth frames.

A reader returns a :class:`Source`: the intrinsics of its frames and an iterator of
``(label, frame)`` where ``frame`` is (H, W) uint16 in units of ``intrinsics.depth_scale``
(``raw``: copied losslessly) or (H, W) float metres, or a :class:`DepthPoseError` for a
frame that could not be read (the conversion reports it and goes on). Heavy readers
(PyAV for Matroska, open3d for bags and PCD) are imported only by the reader that needs them.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterator

import numpy as np

from .. import sensors
from ..capture import KINECT_V2, Intrinsics, read_intrinsics
from ..errors import DepthPoseError

CLOUD_EXT = (".ply", ".pcd")


@dataclass
class Source:
    """An opened source. ``skeletons``: label -> Kinect-format skeleton file, if any."""

    path: Path
    kind: str
    intrinsics: Intrinsics
    frames: Iterator
    raw: bool = True
    skeletons: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def _natural(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def detect(path: Path) -> str:
    """Kind of a source: mkv, bag, tum, clouds, pngs (a DepthPoseError if none)."""
    path = Path(path)
    if not path.exists():
        raise DepthPoseError(f"{path}: source not found")
    if path.is_file():
        ext = path.suffix.lower()
        if ext in (".mkv", ".mka", ".webm"):
            return "mkv"
        if ext == ".bag":
            return "bag"
        raise DepthPoseError(f"{path}: unknown source file type {ext!r}; import takes an Azure "
                             "Kinect/Femto .mkv, a RealSense .bag, or a folder (PNG frames, "
                             "TUM RGB-D, PLY/PCD clouds)")
    if (path / "depth.txt").is_file():
        return "tum"
    entries = [p for p in path.iterdir() if p.is_file()]
    if any(p.suffix.lower() in CLOUD_EXT for p in entries):
        return "clouds"
    if any(p.suffix.lower() == ".png" for p in entries):
        return "pngs"
    inner = [p for p in entries if p.suffix.lower() in (".mkv", ".bag")]
    if len(inner) == 1:
        return detect(inner[0])
    raise DepthPoseError(f"{path}: no depth frames found (PNG, PLY or PCD files, depth.txt "
                         "of a TUM sequence, or one .mkv/.bag); see docs/formats.md")


def open_source(path: Path, sensor: str | None = None, depth_scale: float | None = None,
                camera: Intrinsics | None = None) -> Source:
    """Open any source. ``camera``: intrinsics of another sequence of the same capture,
    the virtual camera of clouds that carry none (so turntable/ and poses/ agree)."""
    path = Path(path)
    kind = detect(path)
    if path.is_dir() and kind in ("mkv", "bag"):
        path = next(p for p in path.iterdir() if p.suffix.lower() in (".mkv", ".bag"))
    reader = {"mkv": read_mkv, "bag": read_bag, "tum": read_tum, "clouds": read_clouds,
              "pngs": read_pngs}[kind]
    preset = sensors.sensor(sensor) if sensor else None
    if kind == "clouds" and camera is not None and preset is None:
        preset = camera
    try:
        src = reader(path, preset)
    except DepthPoseError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged file trips the third-party parsers
        raise _damaged(path, exc) from None
    src.frames = _guarded(src.frames, path)
    if depth_scale is not None:
        if not src.raw:
            raise DepthPoseError(f"{path}: --depth-scale applies to stored 16-bit depth; "
                                 "point clouds are in metres already")
        if not depth_scale > 0:
            raise DepthPoseError(f"--depth-scale must be positive, got {depth_scale}")
        src.intrinsics = replace(src.intrinsics, depth_scale=float(depth_scale))
    return src


def _damaged(path: Path, exc: BaseException) -> DepthPoseError:
    return DepthPoseError(f"{path}: cannot be read, the file is damaged ({type(exc).__name__}: "
                          f"{exc}); re-export or re-record it")


def _guarded(frames: Iterator, path: Path) -> Iterator:
    """The frames of a source, where whatever a damaged file makes a third-party reader
    raise mid-stream ends the stream with one DepthPoseError item (the conversion reports
    it and keeps the frames read so far)."""
    while True:
        try:
            item = next(frames)
        except StopIteration:
            return
        except DepthPoseError as exc:
            yield f"{path.name}", exc
            return
        except Exception as exc:  # noqa: BLE001 - see _damaged
            yield f"{path.name}", _damaged(path, exc)
            return
        yield item


# ---- PNG folders -----------------------------------------------------------------------

def _png_intrinsics(folder: Path, size, preset: Intrinsics | None, label: str) -> Intrinsics:
    """intrinsics.json of the folder, else the --sensor preset, else one matching the size."""
    for cand in (folder / "intrinsics.json", folder.parent / "intrinsics.json"):
        if cand.is_file():
            return read_intrinsics(cand)
    if preset is not None:
        if (preset.width, preset.height) != tuple(size):
            raise DepthPoseError(f"{folder}: frames are {size[0]}x{size[1]} but the sensor "
                                 f"preset is {preset.width}x{preset.height}; pick another "
                                 f"--sensor ({', '.join(sensors.matching_sensors(*size)) or 'none matches: write intrinsics.json'})")
        return preset
    if tuple(size) == (KINECT_V2.width, KINECT_V2.height):
        return KINECT_V2
    names = sensors.matching_sensors(*size)
    hint = (f"presets of that size: {', '.join(names)}; pass --sensor {names[0]} (or another)"
            if names else "no preset has that size: add intrinsics.json (docs/formats.md)")
    raise DepthPoseError(f"{folder}: {label} {size[0]}x{size[1]} and no intrinsics.json; {hint}")


def _png_size(path: Path):
    from PIL import Image

    from ..capture import _check_png_magic
    _check_png_magic(path)
    try:
        with Image.open(path) as img:
            return img.size
    except Exception as exc:  # noqa: BLE001 (any Pillow failure is a bad file)
        raise DepthPoseError(f"{path}: cannot read the PNG ({exc})") from None


def _read_png_raw(path: Path, intr: Intrinsics):
    from ..capture import _read_png_uint16
    try:
        return _read_png_uint16(path, intr)
    except DepthPoseError as exc:
        return exc


def _png_list(folder: Path) -> list[Path]:
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() == ".png"
                    and not p.name.startswith(".")), key=_natural)
    depth = [p for p in files if p.name.lower().startswith("depth")]
    return depth or files


def read_pngs(folder: Path, preset: Intrinsics | None) -> Source:
    files = _png_list(folder)
    size = None
    for f in files:  # the first readable header gives the size
        try:
            size = _png_size(f)
            break
        except DepthPoseError:
            continue
    if size is None:
        raise DepthPoseError(f"{folder}: none of the {len(files)} PNG files is readable")
    intr = _png_intrinsics(folder, size, preset, "frames are")
    skel = {}
    for f in files:
        m = re.match(r"^depth_(\d+)\.png$", f.name)
        if m and (folder / f"skeleton_{m.group(1)}.json").is_file():
            skel[f.name] = folder / f"skeleton_{m.group(1)}.json"
    return Source(folder, "pngs", intr, ((f.name, _read_png_raw(f, intr)) for f in files),
                  skeletons=skel)


# ---- TUM RGB-D -------------------------------------------------------------------------

def _inside(folder: Path, name: str, where: str) -> Path:
    """folder / name, refused unless it lies inside folder (after resolving "..", an
    absolute path or a symlink): a listing never makes us read files elsewhere."""
    path = folder / name
    root = folder.resolve()
    try:
        path.resolve().relative_to(root)
    except ValueError:
        raise DepthPoseError(f"{where}: '{name}' points outside {folder}; a listing may name "
                             "only files inside the dataset folder (fix the path, or copy "
                             "the frame into the folder)") from None
    return path


def read_tum(folder: Path, preset: Intrinsics | None) -> Source:
    """TUM RGB-D layout: depth.txt lists 'timestamp filename' (comments with #)."""
    listing = folder / "depth.txt"
    files = []
    for n, line in enumerate(listing.read_text(encoding="utf-8", errors="replace").splitlines()):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 2:
            raise DepthPoseError(f"{listing}: line {n + 1} is not 'timestamp filename'")
        files.append(_inside(folder, parts[1], f"{listing}: line {n + 1}"))
    if not files:
        raise DepthPoseError(f"{listing}: lists no depth frames")
    notes = []
    if preset is None:
        m = re.search(r"freiburg([123])", str(folder.resolve()))
        if m:
            preset = sensors.SENSORS[f"tum_fr{m.group(1)}"]
            notes.append(f"TUM intrinsics of Freiburg {m.group(1)} (from the folder name)")
        else:
            preset = replace(sensors.KINECT_V1, depth_scale=1 / 5000)
            notes.append("no 'freiburg1/2/3' in the folder name: TUM's default intrinsics "
                         "(fx fy 525, cx 319.5, cy 239.5); pass --sensor tum_fr1/2/3 for its own")
    else:  # a preset's camera, TUM's storage: 5000 per metre
        preset = replace(preset, depth_scale=1 / 5000)
    intr = preset
    if (folder / "intrinsics.json").is_file():
        intr = read_intrinsics(folder / "intrinsics.json")
    return Source(folder, "tum", intr, ((f.name, _read_png_raw(f, intr)) for f in files),
                  notes=notes)


# ---- point clouds ----------------------------------------------------------------------

def _read_ply(path: Path):
    """(N, 3) float64 and (width, height) if organised (PCL's obj_info num_cols/num_rows)."""
    from plyfile import PlyData

    try:
        ply = PlyData.read(str(path))
        v = ply["vertex"]
        pts = np.column_stack([np.asarray(v[c], dtype=np.float64) for c in ("x", "y", "z")])
    except Exception as exc:  # noqa: BLE001 (plyfile raises many kinds on a bad file)
        raise DepthPoseError(f"{path}: cannot read the PLY ({exc}); re-export it") from None
    info = " ".join(ply.obj_info)
    cols = re.search(r"num_cols\s+(\d+)", info)
    rows = re.search(r"num_rows\s+(\d+)", info)
    grid = (int(cols.group(1)), int(rows.group(1))) if cols and rows else None
    return pts, grid


def _read_pcd(path: Path):
    """(N, 3) float64 (NaN kept, file order) and (width, height) when height > 1."""
    try:
        with open(path, "rb") as f:
            header = {}
            while True:
                line = f.readline()
                if not line:
                    raise ValueError("no DATA line")
                text = line.decode("ascii", "replace").strip()
                if not text or text.startswith("#"):
                    continue
                key, _, value = text.partition(" ")
                header[key.upper()] = value.split()
                if key.upper() == "DATA":
                    break
        width, height = int(header["WIDTH"][0]), int(header["HEIGHT"][0])
    except (OSError, ValueError, KeyError, IndexError) as exc:
        raise DepthPoseError(f"{path}: not a readable PCD ({exc})") from None
    import open3d as o3d

    pc = o3d.t.io.read_point_cloud(str(path), remove_nan_points=False,
                                   remove_infinite_points=False)
    if "positions" not in pc.point:
        raise DepthPoseError(f"{path}: open3d cannot read this PCD (corrupt or truncated)")
    pts = pc.point.positions.numpy().astype(np.float64)
    grid = (width, height) if height > 1 and len(pts) == width * height else None
    return pts, grid


def _grid_intrinsics(pts: np.ndarray, grid, path: Path) -> Intrinsics:
    """An organised cloud's own pinhole: least squares u = fx x/z + cx, v = fy y/z + cy."""
    w, h = grid
    ok = np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)
    if ok.sum() < 10:
        raise DepthPoseError(f"{path}: organised cloud with fewer than 10 valid points")
    idx = np.nonzero(ok)[0]
    u, v = (idx % w).astype(np.float64), (idx // w).astype(np.float64)
    a = pts[idx, 0] / pts[idx, 2]
    b = pts[idx, 1] / pts[idx, 2]
    (fx, cx), res_u = np.linalg.lstsq(np.column_stack((a, np.ones_like(a))), u, rcond=None)[:2]
    (fy, cy), res_v = np.linalg.lstsq(np.column_stack((b, np.ones_like(b))), v, rcond=None)[:2]
    rms = np.sqrt((np.sum(res_u) + np.sum(res_v)) / (2 * len(idx))) if len(res_u) else 0.0
    if not (fx > 0 and fy > 0) or rms > 0.5:
        raise DepthPoseError(f"{path}: organised cloud is not one pinhole image (grid fit "
                             f"residual {rms:.2f} px); save it unorganised (height 1) or add "
                             "intrinsics.json")
    return Intrinsics(width=w, height=h, fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy))


def project_points(pts: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, int]:
    """Unorganised (N, 3) metres -> (H, W) float depth (nearest point per pixel), outside count."""
    ok = np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)
    p = pts[ok]
    u = np.rint(p[:, 0] * intr.fx / p[:, 2] + intr.cx).astype(np.int64)
    v = np.rint(p[:, 1] * intr.fy / p[:, 2] + intr.cy).astype(np.int64)
    inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    depth = np.full(intr.height * intr.width, np.inf)
    np.minimum.at(depth, v[inside] * intr.width + u[inside], p[inside, 2])
    depth[~np.isfinite(depth)] = 0.0
    return depth.reshape(intr.height, intr.width), int((~inside).sum())


#: A cloud back-projected from a depth image has its x/z (y/z) on a grid of step 1/fx
#: (1/fy): accepted as one when the distinct values sit within this share of a step of
#: the grid (float32 coordinates put them within ~1e-4 of a step; a scanner's or a fused
#: cloud's are spread uniformly, 0.29 of a step rms).
GRID_RESIDUAL_STEPS = 0.02
#: Presets are taken for the recovered grid when their focal lengths agree this closely
#: and their principal points' fractional pixel too (px).
PRESET_FOCAL_RTOL = 0.002
PRESET_CENTRE_PX = 0.05


def _axis_grid(t: np.ndarray):
    """(focal px, fractional part of the principal point) of ratios t = (u - c) / f, or None."""
    q = np.unique(np.round(t * 1e6)) / 1e6    # float32 noise (~1e-7) merges per column
    if len(q) < 20:
        return None
    d = np.diff(q)
    med = float(np.median(d[d > 5e-6])) if (d > 5e-6).any() else 0.0
    near = d[(d > 0.7 * med) & (d < 1.3 * med)]   # neighbouring columns (not gaps, splits)
    if not len(near):
        return None
    step, t0 = float(near.mean()), float(q[0])
    for _ in range(2):                            # refine over the whole span
        k = np.round((q - t0) / step)
        A = np.column_stack((k, np.ones_like(k)))
        (step, t0), *_ = np.linalg.lstsq(A, q, rcond=None)
    if not step > 0 or np.sqrt(np.mean((q - A @ (step, t0)) ** 2)) > GRID_RESIDUAL_STEPS * step:
        return None
    f = 1.0 / step
    return f, float((-t0 * f) % 1.0)


def cloud_intrinsics(pts: np.ndarray, more=()) -> tuple[Intrinsics | None, str]:
    """The depth camera an unorganised cloud was back-projected from, if it was one.

    Recovers fx, fy and the principal point's sub-pixel part from the grid of x/z, y/z of
    ``pts``; takes a sensor preset that agrees (its size and principal point), else the
    frame covering ``pts`` and the clouds of ``more`` (an iterable of (N, 3) arrays, the
    other frames). (None, why) for a cloud that is no depth image (a scan, a fusion).
    """
    ok = np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)
    p = pts[ok]
    if len(p) < 100:
        return None, "fewer than 100 points"
    gx, gy = _axis_grid(p[:, 0] / p[:, 2]), _axis_grid(p[:, 1] / p[:, 2])
    if gx is None or gy is None:
        return None, "its points lie on no pixel grid (not back-projected from one depth image)"
    (fx, fx_frac), (fy, fy_frac) = gx, gy
    for name, intr in sensors.SENSORS.items():
        if abs(intr.fx / fx - 1) < PRESET_FOCAL_RTOL and abs(intr.fy / fy - 1) < PRESET_FOCAL_RTOL \
                and _frac_close(intr.cx, fx_frac) and _frac_close(intr.cy, fy_frac):
            return intr, f"the {name} preset, whose focal length {fx:.2f} px the grid has"
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for q in (p, *more):
        q = q[np.isfinite(q).all(axis=1) & (q[:, 2] > 0)]
        if len(q):
            uv = np.column_stack((q[:, 0] / q[:, 2] * fx + fx_frac, q[:, 1] / q[:, 2] * fy + fy_frac))
            lo, hi = np.minimum(lo, uv.min(axis=0)), np.maximum(hi, uv.max(axis=0))
    # centred on the principal point, as a real camera's image (the clouds may cover only
    # part of it, e.g. a cleaned person)
    frac = np.array([fx_frac, fy_frac])
    half = np.maximum(frac - lo, hi - frac)
    lo, hi = frac - half, frac + half
    u0, v0 = np.floor(lo + 0.5)
    w, h = (np.rint(hi - (u0, v0)) + 1).astype(int)
    return Intrinsics(width=int(w), height=int(h), fx=fx, fy=fy, cx=fx_frac - u0, cy=fy_frac - v0), \
        "the frame centred on the principal point covering every cloud's points"


def _frac_close(c: float, frac: float) -> bool:
    d = abs((c % 1.0) - frac)
    return min(d, 1 - d) < PRESET_CENTRE_PX


def read_clouds(folder: Path, preset: Intrinsics | None) -> Source:
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in CLOUD_EXT),
                   key=_natural)
    json_intr = folder / "intrinsics.json" if (folder / "intrinsics.json").is_file() else \
        folder.parent / "intrinsics.json" if (folder.parent / "intrinsics.json").is_file() else None
    virtual = read_intrinsics(json_intr) if json_intr else preset
    notes: list[str] = []
    first = None
    for f in files:  # organisation of the first readable cloud fixes the frame size
        try:
            first = (_read_pcd if f.suffix.lower() == ".pcd" else _read_ply)(f)
            break
        except DepthPoseError:
            continue
    if first is None:
        raise DepthPoseError(f"{folder}: none of the {len(files)} clouds is readable")
    if first[1] is not None and virtual is None:
        intr = _grid_intrinsics(first[0], first[1], files[0])
        notes.append(f"organised clouds: intrinsics from the grid ({intr.width}x{intr.height}, "
                     f"fx {intr.fx:.2f}, fy {intr.fy:.2f}, cx {intr.cx:.2f}, cy {intr.cy:.2f})")
    elif virtual is not None:
        intr = virtual
    else:
        def others():  # the other clouds, read once more for the frame's extent (no preset matched)
            for f in files[1:]:
                try:
                    yield (_read_pcd if f.suffix.lower() == ".pcd" else _read_ply)(f)[0]
                except DepthPoseError:
                    continue
        intr, why = cloud_intrinsics(first[0], others())
        if intr is None:
            intr = KINECT_V2
            notes.append(f"unorganised clouds without intrinsics.json or --sensor ({why}): "
                         "projected through the Kinect v2 default camera")
        else:
            notes.append(f"unorganised clouds: the camera they were back-projected from, "
                         f"{intr.width}x{intr.height}, fx {intr.fx:.3f}, fy {intr.fy:.3f}, "
                         f"cx {intr.cx:.3f}, cy {intr.cy:.3f} ({why})")
    intr = replace(intr, depth_scale=0.001)

    def frames():
        for f in files:
            try:
                pts, grid = (_read_pcd if f.suffix.lower() == ".pcd" else _read_ply)(f)
                if grid is not None and virtual is None:
                    if grid != (intr.width, intr.height):
                        raise DepthPoseError(f"{f}: organised {grid[0]}x{grid[1]}, but the first "
                                             f"cloud was {intr.width}x{intr.height}")
                    z = pts[:, 2].reshape(grid[1], grid[0])
                    depth = np.where(np.isfinite(z) & (z > 0), z, 0.0)
                else:
                    depth, outside = project_points(pts, intr)
                    if outside:
                        notes.append(f"{f.name}: {outside} points outside the virtual camera's view")
                if not (depth > 0).any():
                    raise DepthPoseError(f"{f}: no point in front of the camera (z > 0)")
                yield f.name, depth
            except DepthPoseError as exc:
                yield f.name, exc
    skel = {}
    for f in files:
        m = re.match(r"^frame_(\d+)\.(ply|pcd)$", f.name.lower())
        if m and (folder / f"skeleton_{m.group(1)}.json").is_file():
            skel[f.name] = folder / f"skeleton_{m.group(1)}.json"
    return Source(folder, "clouds", intr, frames(), raw=False, skeletons=skel, notes=notes)


# ---- Azure Kinect / Orbbec Femto Matroska ----------------------------------------------

#: k4a depth mode tag -> (binned sensor size, crop offset, output size): the Sensor SDK's
#: mode table (transformation_get_mode_specific_depth_camera_calibration).
K4A_MODES = {"NFOV_2X2BINNED": (512, (96, 90), (320, 288)),
             "NFOV_UNBINNED": (1024, (192, 180), (640, 576)),
             "WFOV_2X2BINNED": (512, (0, 0), (512, 512)),
             "WFOV_UNBINNED": (1024, (0, 0), (1024, 1024)),
             "PASSIVE_IR": (1024, (0, 0), (1024, 1024))}


def k4a_depth_intrinsics(calibration: dict, mode: str, path: Path) -> Intrinsics:
    """The depth camera's pinhole for ``mode`` from a k4a calibration.json (distortion dropped)."""
    try:
        cams = calibration["CalibrationInformation"]["Cameras"]
        cam = next(c for c in cams if c.get("Purpose") == "CALIBRATION_CameraPurposeDepth")
        cx, cy, fx, fy = (float(x) for x in cam["Intrinsics"]["ModelParameters"][:4])
    except (KeyError, TypeError, ValueError, StopIteration):
        raise DepthPoseError(f"{path}: calibration.json has no depth camera intrinsics") from None
    binned, crop, size = K4A_MODES[mode]
    base = sensors.AZURE_NFOV if "NFOV" in mode else sensors.AZURE_WFOV
    rng = {"NFOV_2X2BINNED": sensors.AZURE_NFOV_BINNED, "NFOV_UNBINNED": sensors.AZURE_NFOV,
           "WFOV_2X2BINNED": sensors.AZURE_WFOV_BINNED}.get(mode, base)
    return Intrinsics(width=size[0], height=size[1], fx=fx * binned, fy=fy * binned,
                      cx=cx * binned - crop[0] - 0.5, cy=cy * binned - crop[1] - 0.5,
                      depth_scale=0.001, depth_min=rng.depth_min, depth_max=rng.depth_max,
                      fps=rng.fps)


def read_mkv(path: Path, preset: Intrinsics | None) -> Source:
    """Azure Kinect / Femto recording: the DEPTH track (16-bit mm) and calibration.json."""
    try:
        import av
    except ImportError:
        raise DepthPoseError("reading .mkv needs the Python package 'av' (PyAV); install it "
                             "with 'pip install av' or use a Depth Pose build that bundles it") from None
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError) as exc:
        raise DepthPoseError(f"{path}: cannot open as Matroska ({exc}); the file is corrupt "
                             "or not a recording") from None
    video = [s for s in container.streams.video]
    depth = [s for s in video if s.metadata.get("title", "").upper() == "DEPTH"
             or "K4A_DEPTH_MODE" in s.metadata]
    if not depth:
        depth = [s for s in video if s.codec_context.format is not None
                 and s.codec_context.format.name.startswith("gray16")]
    if not depth:
        container.close()
        raise DepthPoseError(f"{path}: no depth track (an Azure Kinect recording has a track "
                             "titled DEPTH); was it recorded with depth off?")
    stream = depth[0]
    # k4arecorder's depth track is FourCC b16g: 16-bit big-endian millimetres, whatever
    # pixel format FFmpeg guesses from the bitmap header; other tracks say it in the format
    fmt = stream.codec_context.format.name if stream.codec_context.format else ""
    k4a = stream.metadata.get("title", "").upper() == "DEPTH" or "K4A_DEPTH_MODE" in stream.metadata
    dtype = "<u2" if fmt == "gray16le" and not k4a else ">u2"
    w, h = stream.codec_context.width, stream.codec_context.height
    mode = stream.metadata.get("K4A_DEPTH_MODE")
    calib = None
    for att in container.streams.attachments:
        if att.name.lower().endswith("calibration.json"):
            try:
                calib = json.loads(bytes(att.data).decode("utf-8"))
            except (UnicodeDecodeError, ValueError):
                raise DepthPoseError(f"{path}: the calibration.json attachment is not JSON") from None
    notes = []
    if mode is None:
        mode = next((m for m, (_, _, s) in K4A_MODES.items() if s == (w, h)), None)
    if calib is not None and mode in K4A_MODES and K4A_MODES[mode][2] == (w, h):
        intr = k4a_depth_intrinsics(calib, mode, path)
        notes.append(f"intrinsics from the recording's calibration.json ({mode})")
    elif preset is not None and (preset.width, preset.height) == (w, h):
        intr = preset
    else:
        names = sensors.matching_sensors(w, h)
        if not names:
            container.close()
            raise DepthPoseError(f"{path}: depth {w}x{h} without calibration and no preset of "
                                 "that size; add intrinsics with --sensor or intrinsics.json")
        intr = sensors.SENSORS[names[0]]
        notes.append(f"no calibration attachment: intrinsics of the {names[0]} preset")
    rate = stream.average_rate or stream.guessed_rate
    if rate:
        intr = replace(intr, fps=float(rate))

    duration_s = container.duration / 1e6 if container.duration else None
    period_s = 1.0 / float(rate) if rate else 0.0

    def frames():
        n = 0
        last_s = None
        try:
            for packet in container.demux(stream):
                if packet.size == 0:
                    continue
                label = f"depth frame {n} (pts {packet.pts})"
                n += 1
                if packet.pts is not None and packet.time_base is not None:
                    last_s = float(packet.pts * packet.time_base)
                data = bytes(packet)
                if len(data) != w * h * 2:
                    yield label, DepthPoseError(f"{path}: {label}: {len(data)} bytes, expected "
                                                f"{w * h * 2} ({w}x{h} 16-bit); frame skipped")
                    continue
                yield label, np.frombuffer(data, dtype=dtype).reshape(h, w).astype(np.uint16)
        except av.error.FFmpegError as exc:
            yield f"depth frame {n}", DepthPoseError(f"{path}: stopped reading at depth frame "
                                                     f"{n} ({exc}); the file is truncated")
        finally:
            container.close()
        # a recording cut short (copy interrupted): its header's duration outlasts the frames
        # (a whole one lasts one frame period past its last frame's start; 1.5 allows jitter)
        if duration_s and period_s and last_s is not None and last_s + 1.5 * period_s < duration_s:
            yield f"end of {path.name}", DepthPoseError(
                f"{path}: the depth frames end at {last_s:.2f} s but the recording says "
                f"{duration_s:.2f} s: the file is truncated; frames after {n} are missing")
    return Source(path, "mkv", intr, frames(), notes=notes)


# ---- RealSense bag ---------------------------------------------------------------------

#: librealsense's rosbag topics (its ros_topic naming: device, sensor, stream index).
_RS_DEPTH_IMAGE = re.compile(r"^/device_(\d+)/sensor_(\d+)/Depth_(\d+)/image/data$")


def read_bag(path: Path, preset: Intrinsics | None) -> Source:
    """RealSense Viewer recording (rosbag 1 in librealsense's topic layout).

    With the pure-Python ``rosbags`` package installed: the raw depth stream, every
    frame, the depth camera's own camera_info and Depth Units. Without it: open3d's
    RSBagReader (shipped with the add-on), which gives librealsense's depth aligned to the
    colour camera, with the colour intrinsics, one frame per colour frame.
    """
    try:
        import rosbags  # noqa: F401
    except ImportError:
        return _read_bag_open3d(path, preset)
    return _read_bag_rosbags(path, preset)


def _read_bag_rosbags(path: Path, preset: Intrinsics | None) -> Source:
    from rosbags.rosbag1 import Reader, ReaderError
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, OSError, ValueError) as exc:
        raise DepthPoseError(f"{path}: not a readable ROS bag ({exc}); a recording cut short "
                             "lacks its index ('rosbag reindex' can repair it), else re-record "
                             "it") from None
    image = [c for c in reader.connections if _RS_DEPTH_IMAGE.match(c.topic)]
    if not image:
        reader.close()
        raise DepthPoseError(f"{path}: no RealSense depth stream (topic /device_0/sensor_N/"
                             "Depth_0/image/data); was it recorded with depth on?")
    dev, sen, idx = _RS_DEPTH_IMAGE.match(image[0].topic).groups()
    prefix = f"/device_{dev}/sensor_{sen}"
    info = [c for c in reader.connections if c.topic == f"{prefix}/Depth_{idx}/info/camera_info"]
    units = [c for c in reader.connections if c.topic == f"{prefix}/option/Depth Units/value"]
    k = None
    for conn, _, raw in reader.messages(connections=info):
        msg = store.deserialize_ros1(raw, conn.msgtype)
        k = (int(msg.width), int(msg.height), np.asarray(msg.K, dtype=np.float64).reshape(3, 3))
        break
    scale = 0.001  # librealsense's default Depth Units (1 mm) where the bag has none
    for conn, _, raw in reader.messages(connections=units):
        scale = float(f"{store.deserialize_ros1(raw, conn.msgtype).data:.6g}")
        break
    stamps = [t for _, t, _ in reader.messages(connections=image)]
    fps = 30.0
    if len(stamps) > 1:
        fps = float(f"{1e9 / np.median(np.diff(stamps)):.3g}")
    notes = ["raw depth stream and its camera_info (rosbags)"]
    if k is None or not k[2][0, 0] > 0:
        if preset is None:
            reader.close()
            raise DepthPoseError(f"{path}: no camera_info for the depth stream; pass --sensor "
                                 "realsense_d435 (or another) for its intrinsics")
        intr = replace(preset, depth_scale=scale)
        notes = ["no camera_info: intrinsics of the --sensor preset"]
    else:
        w, h, K = k
        rng = preset or sensors.REALSENSE_D435
        intr = Intrinsics(width=w, height=h, fx=float(K[0, 0]), fy=float(K[1, 1]),
                          cx=float(K[0, 2]), cy=float(K[1, 2]), depth_scale=scale,
                          depth_min=rng.depth_min, depth_max=rng.depth_max, fps=fps)

    def frames():
        try:
            for n, (conn, t, raw) in enumerate(reader.messages(connections=image)):
                label = f"depth frame {n} (t {t / 1e9:.3f} s)"
                try:
                    msg = store.deserialize_ros1(raw, conn.msgtype)
                    if msg.encoding not in ("mono16", "16UC1", "z16"):
                        raise ValueError(f"encoding {msg.encoding}, not 16-bit depth")
                    dtype = ">u2" if msg.is_bigendian else "<u2"
                    rows = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.step)
                    d = rows[:, :2 * msg.width].copy().view(dtype).reshape(msg.height, msg.width)
                except (ValueError, TypeError, KeyError) as exc:
                    yield label, DepthPoseError(f"{path}: {label}: unreadable image ({exc}); "
                                                "frame skipped")
                    continue
                yield label, d.astype(np.uint16)
        finally:
            reader.close()
    return Source(path, "bag", intr, frames(), notes=notes)


def _read_bag_open3d(path: Path, preset: Intrinsics | None) -> Source:
    import open3d as o3d

    reader = o3d.t.io.RSBagReader()
    if not reader.open(str(path)):
        raise DepthPoseError(f"{path}: not a readable RealSense bag (librealsense could not "
                             "open it); re-record it or export it from the RealSense Viewer")
    meta = reader.metadata
    k = np.asarray(meta.intrinsics.intrinsic_matrix, dtype=np.float64)
    # stored units per metre; a float32 in the bag (999.99994 for 1 mm): 6 digits
    units = float(f"{float(meta.depth_scale):.6g}") or 1000.0
    intr = Intrinsics(width=int(meta.width), height=int(meta.height), fx=float(k[0, 0]),
                      fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]),
                      depth_scale=1.0 / units,
                      depth_min=(preset or sensors.REALSENSE_D435).depth_min,
                      depth_max=(preset or sensors.REALSENSE_D435).depth_max,
                      fps=float(meta.fps) or 30.0)

    def frames():
        n = 0
        try:
            while not reader.is_eof():
                im = reader.next_frame()
                d = np.asarray(im.depth)
                if d.size == 0:
                    continue
                d = d.reshape(d.shape[0], d.shape[1])
                yield f"depth frame {n}", d.astype(np.uint16)
                n += 1
        finally:
            reader.close()
    return Source(path, "bag", intr, frames(),
                  notes=["read by open3d's RSBagReader: depth aligned to the colour camera, "
                         "colour intrinsics (install 'rosbags' for the raw depth stream)"])
