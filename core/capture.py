"""Reading and writing capture folders (``CAPTURE_FORMAT.md``).

A capture is ``intrinsics.json`` (optional; Kinect v2 defaults), ``turntable/`` and
``poses/`` with ``depth_XXXX.png`` (16-bit) and optional ``skeleton_XXXX.json``.
Every problem a user can cause raises :class:`DepthPoseError` naming the file and
the fix. PNG goes through Pillow, JSON through the standard library.
"""
from __future__ import annotations

import json
import math
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import skeleton as sk
from .errors import DepthPoseError
from .sensors import KINECT_V2, Intrinsics  # the camera model and the contract's default

TURNTABLE = "turntable"
POSES = "poses"
_DEPTH_RE = re.compile(r"^depth_(\d{4,})\.png$")
_SKELETON_RE = re.compile(r"^skeleton_(\d{4,})\.json$")



_INTRINSICS_REQUIRED = ("width", "height", "fx", "fy", "cx", "cy")


def read_intrinsics(path: Path) -> Intrinsics:
    """Read ``intrinsics.json``; missing optional keys take the Kinect v2 defaults."""
    data = _read_json(path)
    if not isinstance(data, dict):
        raise DepthPoseError(f"{path}: expected a JSON object with width, height, fx, fy, cx, cy")
    missing = [k for k in _INTRINSICS_REQUIRED if k not in data]
    if missing:
        raise DepthPoseError(f"{path}: missing {', '.join(missing)}; "
                             "add them (Kinect v2: width 512, height 424, fx fy 365.456, "
                             "cx 254.878, cy 205.395) or delete the file to use those defaults")
    values = {}
    for key, default in asdict(KINECT_V2).items():
        value = data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value) or value <= 0 and key not in ("cx", "cy"):
            raise DepthPoseError(f"{path}: '{key}' must be a positive number, got {value!r}")
        values[key] = type(default)(value)
    intr = Intrinsics(**values)
    if intr.depth_min >= intr.depth_max:
        raise DepthPoseError(f"{path}: depth_min {intr.depth_min} must be below depth_max {intr.depth_max}")
    if not (0 <= intr.cx <= intr.width and 0 <= intr.cy <= intr.height):
        raise DepthPoseError(f"{path}: principal point ({intr.cx}, {intr.cy}) lies outside the "
                             f"{intr.width}x{intr.height} image; check cx and cy")
    if not 0.2 < intr.fx / intr.fy < 5:
        raise DepthPoseError(f"{path}: fx {intr.fx} and fy {intr.fy} differ by more than any "
                             "real depth camera; check the focal lengths")
    return intr


def write_intrinsics(path: Path, intrinsics: Intrinsics) -> None:
    _write_json_atomic(Path(path), intrinsics.to_dict())


def read_depth_png(path: Path, intrinsics: Intrinsics) -> np.ndarray:
    """A depth frame in metres: (H, W) float32, 0 where there is no reading."""
    raw = _read_png_uint16(Path(path), intrinsics)
    _check_unit(Path(path), raw, intrinsics)
    depth = raw.astype(np.float32) * np.float32(intrinsics.depth_scale)
    return depth


def _check_unit(path: Path, raw: np.ndarray, intrinsics: Intrinsics) -> None:
    """A frame in another unit than the capture's depth_scale (core.checks) is an error."""
    from .checks import depth_unit_problem

    problem = depth_unit_problem(raw, intrinsics.depth_scale)
    if problem is not None:
        raise DepthPoseError(f"{path}: {problem}; re-export this frame in the capture's unit "
                             "(the other frames read as they should)")


#: Frames per sequence whose unit open_capture checks (first, middle, last): when every
#: readable one is in another unit than depth_scale, the capture (not each frame) is
#: refused; when only some frames are, each of those is its own error entry.
UNIT_SAMPLE_FRAMES = 3


def _check_sequence_unit(frames, intrinsics: Intrinsics, intr_path: Path) -> None:
    """Refuse a sequence whose sampled frames (first, middle, last) all hold another unit
    than depth_scale: one error for the capture, naming intrinsics.json and the fix."""
    from .checks import depth_unit_problem, likely_unit

    if not frames:
        return
    picks = sorted(set(np.linspace(0, len(frames) - 1, UNIT_SAMPLE_FRAMES).round().astype(int)))
    problems, medians = [], []
    for frame in (frames[i] for i in picks):
        try:
            raw = _read_png_uint16(frame.depth, intrinsics)
        except DepthPoseError:
            continue
        problem = depth_unit_problem(raw, intrinsics.depth_scale)
        if problem is None and (raw > 0).sum() >= 100:
            return                                     # a frame in the declared unit
        if problem is not None:
            problems.append((frame.depth, problem))
            medians.append(float(np.median(raw[raw > 0])))
    if not problems:
        return
    guess = likely_unit(float(np.median(medians)))
    tried = f"{problems[0][0].name}, the frame tried, disagrees" if len(problems) == 1 else \
        f"the frames tried ({', '.join(p.name for p, _ in problems)}) all disagree"
    source = f"{intr_path} says" if intr_path.exists() else \
        "without intrinsics.json the capture is taken for"
    fix = (f"set \"depth_scale\": {guess[0]:g} in {intr_path.name}" if guess else
           "check depth_scale in intrinsics.json") + ", or re-export the frames in units of " \
        f"{intrinsics.depth_scale:g} m"
    raise DepthPoseError(f"{problems[0][0].parent}: the depth frames are not in the capture's "
                         f"unit ({source} depth_scale {intrinsics.depth_scale:g} m per "
                         f"value; {tried}; {problems[0][0].name}: {problems[0][1]}); {fix}")


def write_depth_png(path: Path, depth_m: np.ndarray, intrinsics: Intrinsics) -> None:
    """Write (H, W) metres as a 16-bit PNG (0 stays 0 = no reading)."""
    from PIL import Image

    depth_m = np.asarray(depth_m, dtype=np.float64)
    if depth_m.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth shape {depth_m.shape} != {(intrinsics.height, intrinsics.width)}")
    stored = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m / intrinsics.depth_scale, 0)
    stored = np.clip(np.rint(stored), 0, 65535).astype(np.uint16)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(stored).save(path, format="PNG")


def _read_png_uint16(path: Path, intrinsics: Intrinsics) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise DepthPoseError(f"{path}: depth frame not found")
    _check_png_magic(path)
    try:
        with Image.open(path) as img:
            mode, size = img.mode, img.size
            if img.format != "PNG":
                raise DepthPoseError(f"{path}: not a PNG file ({img.format}); depth frames "
                                     "must be 16-bit single-channel PNG")
            if mode not in ("I;16", "I;16B", "I;16L", "I"):
                raise DepthPoseError(
                    f"{path}: {mode} PNG, but depth frames must be 16-bit single-channel "
                    "(one value per pixel, in units of depth_scale); re-export the depth as "
                    "16-bit grayscale")
            if size != (intrinsics.width, intrinsics.height):
                raise DepthPoseError(_size_message(path, size, intrinsics))
            img.load()
            array = np.asarray(img)
    except DepthPoseError:
        raise
    except Image.DecompressionBombError:
        raise DepthPoseError(f"{path}: the PNG header claims an image far larger than any "
                             "depth frame; the file is corrupt: re-export it") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, MemoryError,
            EOFError) as exc:
        raise DepthPoseError(f"{path}: cannot read the PNG ({exc}); the file is corrupt or "
                             "truncated: re-export it or remove the frame and renumber") from None
    if array.dtype != np.uint16:
        if array.dtype.kind in "iu" and array.size and (array.min() < 0 or array.max() > 65535):
            raise DepthPoseError(f"{path}: values outside 16 bits; expected 16-bit depth")
        array = array.astype(np.uint16)
    return array


@dataclass(frozen=True)
class Skeleton:
    """A tracker skeleton, converted to OpenCV camera space (metres).

    joints: (18, 3) float64, our joints, NaN where the tracker had no source joint.
    kinect_joints: every valid Kinect v2 joint of the file, name -> (3,).
    dropped: Kinect joint names present in the file but unusable (NaN, null, bad shape).
    """

    joints: np.ndarray
    kinect_joints: dict[str, np.ndarray] = field(default_factory=dict)
    dropped: tuple[str, ...] = ()
    convention: str = "opencv"          # as the file declared it

    @property
    def valid(self) -> np.ndarray:
        """(18,) bool: which of our joints the tracker gave."""
        return np.all(np.isfinite(self.joints), axis=1)


_UNIT_SCALE = {"m": 1.0, "mm": 0.001, "cm": 0.01}


def read_skeleton(path: Path) -> Skeleton:
    """Read a tracker skeleton file in either camera convention.

    Joints that are null, NaN, malformed or on/behind the camera plane (z <= 0 in
    OpenCV camera space) are dropped (listed in ``dropped``), as untracked; a file with
    no usable joint at all is an error.
    """
    path = Path(path)
    data = _read_json(path)
    if isinstance(data, dict) and ("people" in data or "frames" in data and "joint_names" in data):
        kind = "an OpenPose keypoint file" if "people" in data else "an Azure Kinect Body " \
            "Tracking file"
        raise DepthPoseError(f"{path}: {kind}, not a capture skeleton; convert it with "
                             "'python -m depth_pose import SOURCE --skeleton FILE --out CAPTURE'")
    if not isinstance(data, dict) or not isinstance(data.get("joints"), dict):
        raise DepthPoseError(f"{path}: expected {{\"convention\": ..., \"joints\": {{name: [x, y, z]}}}}")
    convention = data.get("convention", "opencv")
    if convention not in ("opencv", "kinect"):
        raise DepthPoseError(f"{path}: convention {convention!r} unknown; use \"opencv\" or \"kinect\"")
    units = data.get("units", "m")
    if units not in _UNIT_SCALE:
        raise DepthPoseError(f"{path}: units {units!r} unknown; use \"m\" (or \"mm\", \"cm\")")
    scale = _UNIT_SCALE[units]
    kinect: dict[str, np.ndarray] = {}
    dropped = []
    flat = [v for v in data["joints"].values() if isinstance(v, (list, tuple))]
    if flat and all(len(v) == 2 for v in flat):
        raise DepthPoseError(f"{path}: joints are 2D [x, y] (image pixels?), but a capture "
                             "skeleton holds 3D camera-space positions; lift 2D keypoints with "
                             "the depth through 'import SOURCE --skeleton FILE' (OpenPose) or "
                             "delete the file")
    for name, value in data["joints"].items():
        try:
            p = np.asarray(value, dtype=np.float64).reshape(3) * scale
        except (TypeError, ValueError, OverflowError):
            dropped.append(name)
            continue
        if not np.all(np.isfinite(p)):
            dropped.append(name)
            continue
        if convention == "kinect":
            p = sk.kinect_to_opencv(p)
        if p[2] <= 0:               # on or behind the camera's plane: no camera saw it there
            dropped.append(name)
            continue
        kinect[name] = p
    unknown = sorted(set(kinect) - set(sk.KINECT_V2_JOINTS))
    if unknown:
        raise DepthPoseError(f"{path}: unknown joint names {unknown}; use the Kinect v2 names "
                             "of docs/formats.md (SpineBase, SpineMid, ...), or convert Azure Kinect / "
                             "OpenPose skeletons with 'import SOURCE --skeleton FILE'")
    joints = sk.joints_from_kinect(kinect)
    if not np.isfinite(joints).any():
        what = "all its joints are NaN, null or behind the camera (z <= 0; is the " \
            "convention right?)" if dropped else "it lists no joints"
        raise DepthPoseError(f"{path}: no usable joint ({what}); delete the file to fit this "
                             "frame without a tracker start, or re-export the skeleton")
    return Skeleton(joints=joints, kinect_joints=kinect, dropped=tuple(sorted(dropped)),
                    convention=convention)


def write_skeleton(path: Path, kinect_joints: dict[str, np.ndarray],
                   convention: str = "opencv") -> None:
    """Write a skeleton file; ``kinect_joints`` are OpenCV camera space, metres."""
    if convention not in ("opencv", "kinect"):
        raise ValueError(convention)
    out = {}
    for name, p in kinect_joints.items():
        p = np.asarray(p, dtype=np.float64)
        if convention == "kinect":
            p = sk.opencv_to_kinect(p)
        out[name] = [round(float(c), 6) for c in p]
    _write_json_atomic(Path(path), {"convention": convention, "units": "m", "joints": out})


@dataclass(frozen=True)
class FrameFiles:
    """One frame of a sequence: its number and files (skeleton may be absent)."""

    index: int
    depth: Path
    skeleton: Path | None


@dataclass(frozen=True)
class Capture:
    """An opened capture folder. Frames are read on demand."""

    root: Path
    intrinsics: Intrinsics
    turntable: tuple[FrameFiles, ...]
    poses: tuple[FrameFiles, ...]
    intrinsics_file: Path | None

    def depth(self, frame: FrameFiles) -> np.ndarray:
        """(H, W) float32 metres, 0 = no reading."""
        return read_depth_png(frame.depth, self.intrinsics)

    def skeleton(self, frame: FrameFiles) -> Skeleton | None:
        return None if frame.skeleton is None else read_skeleton(frame.skeleton)

    def relative(self, path: Path) -> str:
        """Path relative to the capture root with forward slashes, as in results.json."""
        return Path(os.path.relpath(path, self.root)).as_posix()


def open_capture(root: Path, require_turntable: bool = True,
                 require_poses: bool = True, sensor: Intrinsics | None = None,
                 check_headers: bool | str = True) -> Capture:
    """Open and check a capture folder: layout, frame numbering, PNG headers vs intrinsics.

    Reads only the PNG headers here (fast); pixel data is read per frame later.
    ``sensor``: the intrinsics to assume where the folder has no intrinsics.json (a
    preset of ``core.sensors``; default the contract's Kinect v2). ``check_headers``
    False leaves every frame's check to its read (``check`` lists all bad files);
    ``"any"`` refuses the capture only when no frame of a sequence is readable as the
    intrinsics say (the others are left to their reads: a run gives each an error entry
    and goes on).
    """
    root = Path(root)
    if not root.is_dir():
        raise DepthPoseError(f"{root}: capture folder not found; pass the folder that holds "
                             "intrinsics.json, turntable/ and poses/")
    intr_path = root / "intrinsics.json"
    intrinsics = read_intrinsics(intr_path) if intr_path.exists() else (sensor or KINECT_V2)
    sequences = {}
    for name, required in ((TURNTABLE, require_turntable), (POSES, require_poses)):
        folder = root / name
        if not folder.is_dir():
            if required:
                raise DepthPoseError(f"{folder}: folder not found; a capture needs {name}/ with "
                                     "depth_0000.png, depth_0001.png, ...")
            sequences[name] = ()
            continue
        sequences[name] = _list_frames(folder, required)
    capture = Capture(root=root, intrinsics=intrinsics, turntable=sequences[TURNTABLE],
                      poses=sequences[POSES],
                      intrinsics_file=intr_path if intr_path.exists() else None)
    if check_headers == "any":
        for frames in (capture.turntable, capture.poses):
            first_error = None
            for frame in frames:
                try:
                    _check_png_header(frame.depth, intrinsics)
                    break
                except DepthPoseError as exc:
                    first_error = first_error or exc
            else:
                if first_error is not None:
                    raise DepthPoseError(f"no frame of {frames[0].depth.parent} can be read as "
                                         f"the intrinsics say; the first: {first_error}")
            _check_sequence_unit(frames, intrinsics, intr_path)
    elif check_headers:
        for frame in capture.turntable + capture.poses:
            _check_png_header(frame.depth, intrinsics)
    return capture


def _list_frames(folder: Path, required: bool) -> tuple[FrameFiles, ...]:
    depth, skel = {}, {}
    for entry in folder.iterdir():
        m = _DEPTH_RE.match(entry.name)
        if m:
            depth[int(m.group(1))] = entry
            continue
        m = _SKELETON_RE.match(entry.name)
        if m:
            skel[int(m.group(1))] = entry
    if not depth:
        if required:
            raise DepthPoseError(f"{folder}: no depth frames (expected depth_0000.png, "
                                 "depth_0001.png, ...)")
        return ()
    numbers = sorted(depth)
    expected = list(range(len(numbers)))
    if numbers != expected:
        missing = sorted(set(range(numbers[-1] + 1)) - set(numbers))
        if numbers[0] != 0:
            raise DepthPoseError(f"{folder}: frames start at {numbers[0]:04d}, not 0000; "
                                 "renumber the frames from depth_0000.png")
        raise DepthPoseError(f"{folder}: frame numbers have a gap, depth_{missing[0]:04d}.png "
                             f"is missing ({len(missing)} missing in all); renumber the frames "
                             "without gaps")
    orphans = sorted(set(skel) - set(depth))
    if orphans:
        raise DepthPoseError(f"{folder}: skeleton_{orphans[0]:04d}.json has no depth_"
                             f"{orphans[0]:04d}.png; remove it or add the depth frame")
    return tuple(FrameFiles(i, depth[i], skel.get(i)) for i in numbers)


_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: First bytes of files that users rename to .png (file signatures of each format).
_OTHER_MAGIC = ((b"8BPS", "a Photoshop PSD"), (b"\xff\xd8\xff", "a JPEG"),
                (b"II*\x00", "a TIFF"), (b"MM\x00*", "a TIFF"), (b"BM", "a BMP"),
                (b"GIF8", "a GIF"), (b"RIFF", "a RIFF (WebP?)"), (b"P5", "a PGM"))


def _check_png_magic(path: Path) -> None:
    """Refuse a file that is not PNG whatever its name, saying what it is."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as exc:
        raise DepthPoseError(f"{path}: cannot read ({exc})") from None
    if head == _PNG_MAGIC:
        return
    what = next((name for magic, name in _OTHER_MAGIC if head.startswith(magic)),
                "empty" if not head else "not a PNG")
    raise DepthPoseError(f"{path}: not a PNG file ({what} file named .png); depth frames must "
                         "be 16-bit single-channel PNG: re-export it as PNG")


def _size_message(path: Path, size, intrinsics: Intrinsics) -> str:
    """Frame size differs from the intrinsics: say which sensor presets match the frame."""
    from .sensors import matching_sensors

    has_file = (path.parent.parent / "intrinsics.json").exists()
    source = "intrinsics.json says" if has_file else "without intrinsics.json the capture " \
        "is taken for"
    presets = matching_sensors(*size)
    if has_file:
        hint = "fix width/height (and fx, fy, cx, cy) in intrinsics.json"
    elif presets:
        hint = (f"sensor presets of that size: {', '.join(presets)}; pick one with "
                f"'import {path.parent.parent} --sensor {presets[0]} --out NEW' (or "
                "'check --sensor NAME'), or write intrinsics.json")
    else:
        hint = "no sensor preset has that size: write intrinsics.json (see docs/formats.md)"
    return (f"{path}: frame is {size[0]}x{size[1]} but {source} "
            f"{intrinsics.width}x{intrinsics.height}; {hint}")


def _check_png_header(path: Path, intrinsics: Intrinsics) -> None:
    from PIL import Image, UnidentifiedImageError

    _check_png_magic(path)
    try:
        with Image.open(path) as img:
            size, mode = img.size, img.mode
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise DepthPoseError(f"{path}: cannot read the PNG ({exc}); the file is corrupt: "
                             "re-export it") from None
    if mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise DepthPoseError(f"{path}: {mode} PNG, but depth frames must be 16-bit "
                             "single-channel; re-export the depth as 16-bit grayscale")
    if size != (intrinsics.width, intrinsics.height):
        raise DepthPoseError(_size_message(path, size, intrinsics))


def _read_json(path: Path):
    path = Path(path)
    if not path.is_file():
        raise DepthPoseError(f"{path}: file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DepthPoseError(f"{path}: cannot read ({exc})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DepthPoseError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: "
                             f"{exc.msg}); the file is truncated or corrupt: re-export it") from None


def _write_json_atomic(path: Path, data) -> None:
    """Write JSON through a temporary file and an atomic rename: never a torn file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=1, allow_nan=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
