"""The results folder of ``fit CAPTURE --out OUT`` (``CAPTURE_FORMAT.md``).

``results.json`` is rewritten atomically after every frame, so an interrupted run
leaves a complete file with the frames done so far. An existing results folder is
never written into without ``overwrite=True``, and then only the files this module
writes are replaced, when the new run writes its first file; anything else the user
keeps there is left alone.
Meshes are binary PLY, written with numpy, read through plyfile.
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import skeleton as sk
from .capture import _read_json, _write_json_atomic
from .errors import DepthPoseError

RESULTS_JSON = "results.json"
MODEL_PLY = "model.ply"
COMPLETED_DIR = "completed"
SCENE_BLEND = "scene.blend"
RIG_JSON = "rig.json"              # the rig folder's files (core/rigfolder.py): a results
WEIGHTS_NPZ = "weights.npz"        # folder is a rig folder too
FIT_STATE_JSON = "fit_state.json"  # what `fit --resume` needs beyond results.json
RECONSTRUCTION_JSON = "reconstruction.json"   # the turntable's reconstruction report
REPORT_DIR = "report"              # written by `evaluate OUT`
_OUTPUTS = (RESULTS_JSON, MODEL_PLY, COMPLETED_DIR, SCENE_BLEND, RIG_JSON, WEIGHTS_NPZ,
            FIT_STATE_JSON, RECONSTRUCTION_JSON, REPORT_DIR)
FIT_STATE_FORMAT = "depth-pose-fit-state"


@dataclass(frozen=True)
class FrameResult:
    """One pose frame's fit. Joints (18, 3) camera space of that frame, metres.

    A frame that could not be fitted has ``error`` set and may lack the rest.
    ``notes`` carries things the user should know (e.g. the fit was rejected and
    the start kept).
    """

    frame: int
    depth: str
    joints: np.ndarray | None = None
    init_joints: np.ndarray | None = None
    rmse_init_m: float | None = None
    rmse_m: float | None = None
    iterations: int | None = None
    converged: bool | None = None
    seconds: float | None = None
    error: str | None = None
    notes: tuple[str, ...] = ()
    energies_m2: tuple[float, ...] | None = None     # E(b) per iteration, [0] at the start
    unseen_joints: tuple[str, ...] | None = None     # joints out of view or without data

    def to_json(self) -> dict:
        out: dict = {"frame": int(self.frame), "depth": self.depth}
        if self.joints is not None:
            out["joints"] = joints_to_json(self.joints)
        if self.init_joints is not None:
            out["init_joints"] = joints_to_json(self.init_joints)
        for key in ("rmse_init_m", "rmse_m", "seconds"):
            value = getattr(self, key)
            if value is not None:
                out[key] = _finite_or_none(round(float(value), 7))
        if self.iterations is not None:
            out["iterations"] = int(self.iterations)
        if self.converged is not None:
            out["converged"] = bool(self.converged)
        if self.error is not None:
            out["error"] = self.error
        if self.notes:
            out["notes"] = list(self.notes)
        if self.energies_m2 is not None:
            out["energies_m2"] = [float(f"{e:.6g}") for e in self.energies_m2]
        if self.unseen_joints is not None:
            out["unseen_joints"] = list(self.unseen_joints)
        return out

    @staticmethod
    def from_json(data: dict) -> "FrameResult":
        return FrameResult(
            frame=int(data["frame"]), depth=data["depth"],
            joints=joints_from_json(data["joints"]) if "joints" in data else None,
            init_joints=joints_from_json(data["init_joints"]) if "init_joints" in data else None,
            rmse_init_m=_float_or_none(data.get("rmse_init_m")),
            rmse_m=_float_or_none(data.get("rmse_m")),
            iterations=data.get("iterations"), converged=data.get("converged"),
            seconds=_float_or_none(data.get("seconds")), error=data.get("error"),
            notes=tuple(data.get("notes", ())),
            energies_m2=tuple(float(e) for e in data["energies_m2"])
            if isinstance(data.get("energies_m2"), list) else None,
            unseen_joints=tuple(str(n) for n in data["unseen_joints"])
            if isinstance(data.get("unseen_joints"), list) else None)


@dataclass(frozen=True)
class Results:
    """Everything in results.json. rest_joints (18, 3) camera space of turntable frame 0."""

    model_vertices: int | None
    rest_joints: np.ndarray | None
    frames: tuple[FrameResult, ...] = field(default_factory=tuple)
    skeleton: str = sk.SKELETON_NAME
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        model: dict = {}
        if self.model_vertices is not None:
            model["vertices"] = int(self.model_vertices)
        if self.rest_joints is not None:
            model["rest_joints"] = joints_to_json(self.rest_joints)
        out = {"skeleton": self.skeleton, "model": model,
               "frames": [f.to_json() for f in self.frames]}
        out.update(self.extra)
        return out


def joints_to_json(joints: np.ndarray) -> dict:
    """(18, 3) metres -> {name: [x, y, z]} (micrometre precision; non-finite -> null)."""
    joints = np.asarray(joints, dtype=np.float64).reshape(sk.NUM_JOINTS, 3)
    return {name: ([round(float(c), 6) for c in p] if np.all(np.isfinite(p)) else None)
            for name, p in zip(sk.JOINT_NAMES, joints)}


def joints_from_json(data: dict) -> np.ndarray:
    """{name: [x, y, z]} -> (18, 3) metres, NaN for absent joints."""
    out = np.full((sk.NUM_JOINTS, 3), np.nan)
    for name, p in data.items():
        if name in sk.JOINT_INDEX and p is not None:
            out[sk.JOINT_INDEX[name]] = p
    return out


def read_results(out_dir: Path) -> Results:
    """Read ``OUT/results.json``."""
    path = Path(out_dir) / RESULTS_JSON
    data = _read_json(path)
    try:
        model = data.get("model", {})
        rest = model.get("rest_joints")
        known = {"skeleton", "model", "frames"}
        return Results(
            model_vertices=model.get("vertices"),
            rest_joints=joints_from_json(rest) if rest else None,
            frames=tuple(FrameResult.from_json(f) for f in data.get("frames", [])),
            skeleton=data.get("skeleton", sk.SKELETON_NAME),
            extra={k: v for k, v in data.items() if k not in known})
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise DepthPoseError(f"{path}: not a Depth Pose results file ({exc})") from None


@dataclass(frozen=True)
class FittedPose:
    """What a run keeps of one fitted frame: pose, joints (18, 3) m camera space of the
    frame, RMSE (m) at the fitted pose and at the start."""

    pose: sk.Pose
    joints: np.ndarray
    rmse: float
    rmse_init: float
    free_transforms = None             # as FrameFit (core.pipeline.completed_body)


class FitTrack:
    """The fitted motion of a sequence as compact arrays, one slot per pose frame (None:
    not fitted): local rotations (n, 18, 3, 3), root translations (n, 3), joints
    (n, 18, 3) m, RMSEs (n,) m, unseen joints (n,) bits. 1.7 kB a frame (a FrameFit with its start, energies
    and notes, kept per frame before, was ~16 kB). Indexing gives a FittedPose or None;
    ``append`` takes a FrameFit, a FittedPose or None."""

    def __init__(self, capacity: int = 16):
        n = max(int(capacity), 1)
        self._rot = np.empty((n, sk.NUM_JOINTS, 3, 3))
        self._root = np.empty((n, 3))
        self._joints = np.empty((n, sk.NUM_JOINTS, 3))
        self._rmse = np.empty((n, 2))
        self._ok = np.zeros(n, bool)
        self._unseen = np.zeros(n, np.uint32)      # bit j: joint j unseen
        self._n = 0

    def _grow(self) -> None:
        for name in ("_rot", "_root", "_joints", "_rmse", "_ok", "_unseen"):
            a = getattr(self, name)
            b = np.zeros((2 * len(a),) + a.shape[1:], a.dtype)
            b[:len(a)] = a
            setattr(self, name, b)

    def append(self, fit) -> None:
        if self._n == len(self._ok):
            self._grow()
        self._n += 1
        self[self._n - 1] = fit

    def __setitem__(self, k: int, fit) -> None:
        k = range(self._n)[k]
        self._ok[k] = fit is not None
        if fit is not None:
            self._rot[k] = fit.pose.rotations
            self._root[k] = fit.pose.root_translation
            self._joints[k] = fit.joints
            self._rmse[k] = (float(fit.rmse), float(fit.rmse_init))

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(self._n)[k]]
        k = range(self._n)[k]
        if not self._ok[k]:
            return None
        return FittedPose(sk.Pose(self._rot[k].copy(), self._root[k].copy()),
                          self._joints[k].copy(), float(self._rmse[k, 0]),
                          float(self._rmse[k, 1]))

    def __iter__(self):
        return (self[k] for k in range(self._n))

    def copy(self) -> "FitTrack":
        out = FitTrack.__new__(FitTrack)
        for name in ("_rot", "_root", "_joints", "_rmse", "_ok", "_unseen"):
            setattr(out, name, getattr(self, name)[:max(self._n, 1)].copy())
        out._n = self._n
        return out

    def set_unseen(self, k: int, names) -> None:
        """Record frame slot k's unseen joints (names of sk.JOINT_NAMES)."""
        bits = 0
        for name in names or ():
            bits |= 1 << sk.JOINT_INDEX[name]
        self._unseen[range(self._n)[k]] = bits

    def unseen_counts(self) -> dict[str, int]:
        """Joint name -> number of fitted frames where it was unseen (only those > 0)."""
        bits = self._unseen[:self._n][self._ok[:self._n]]
        counts = {name: int(((bits >> j) & 1).sum()) for j, name in enumerate(sk.JOINT_NAMES)}
        return {name: c for name, c in counts.items() if c}

    def frames_with_unseen(self) -> int:
        return int((self._unseen[:self._n][self._ok[:self._n]] != 0).sum())

    def fitted_rmse(self) -> np.ndarray:
        """(m,) RMSE (m) of the fitted frames, in order."""
        return self._rmse[:self._n][self._ok[:self._n], 0].copy()

    def nbytes(self) -> int:
        return sum(getattr(self, n)[:self._n].nbytes
                   for n in ("_rot", "_root", "_joints", "_rmse", "_ok", "_unseen"))


class ResultsFolder:
    """Writes one results folder. Create it before the run; call ``add_frame`` per frame."""

    def __init__(self, out_dir: Path, overwrite: bool = False):
        self.root = Path(out_dir)
        if self.root.exists() and not self.root.is_dir():
            raise DepthPoseError(f"{self.root}: exists and is not a folder; choose another --out")
        existing = [name for name in _OUTPUTS if (self.root / name).exists()]
        if existing and not overwrite:
            raise DepthPoseError(f"{self.root}: already holds results ({', '.join(existing)}); "
                                 "pass --overwrite to replace them, or choose another --out")
        # replaced only when the new run writes its first file, so a run that fails
        # before producing anything (a bad turntable, say) leaves the old results alone
        self._stale = existing
        self.root.mkdir(parents=True, exist_ok=True)
        self.results = Results(model_vertices=None, rest_joints=None)
        self._entries = _EntryFile(self.root / RESULTS_JSON, ',\n "frames": [\n  ', ",\n  ",
                                   "\n ]\n}\n")

    def _clear_stale(self) -> None:
        for name in getattr(self, "_stale", ()):
            target = self.root / name
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
        self._stale = []

    @classmethod
    def reopen(cls, out_dir: Path) -> "ResultsFolder":
        """Continue an existing results folder (keep its frames; ``add_frame`` replaces
        a frame's entry), or start one where there is none: re-fitting single frames."""
        root = Path(out_dir)
        if not (root / RESULTS_JSON).is_file():
            return cls(root)
        folder = cls.__new__(cls)
        folder.root = root
        folder._stale = []
        read = read_results(root)
        folder.results = replace(read, frames=())
        folder._entries = _EntryFile(root / RESULTS_JSON, ',\n "frames": [\n  ', ",\n  ",
                                     "\n ]\n}\n")
        for f in read.frames:          # rewritten in this version's layout at the next write
            folder._entries.put(f.frame, json.dumps(f.to_json(), allow_nan=False))
        return folder

    def set_model(self, vertices: np.ndarray, faces: np.ndarray, rest_joints: np.ndarray,
                  **extra) -> None:
        """Write model.ply and the model entry. vertices (V, 3) m, faces (F, 3) int."""
        self._clear_stale()
        write_mesh_ply(self.root / MODEL_PLY, vertices, faces)
        self.results = replace(self.results, model_vertices=len(vertices),
                               rest_joints=np.asarray(rest_joints, dtype=np.float64),
                               extra={**self.results.extra, **extra})
        self._flush()

    def set_extra(self, **extra) -> None:
        """Add or replace top-level keys of results.json (e.g. ``contact_spans``)."""
        self.results = replace(self.results, extra={**self.results.extra, **extra})
        self._flush()

    def add_frame(self, result: FrameResult) -> None:
        """Append (or replace, by frame number) one frame's entry and rewrite results.json.
        The entry is written, not kept (``frames()`` reads them back)."""
        self._clear_stale()
        self._entries.put(result.frame, json.dumps(result.to_json(), allow_nan=False))
        self._flush()

    def frames(self) -> tuple[FrameResult, ...]:
        """Every frame entry written so far, in frame order (read back from results.json)."""
        if self._entries.pending:
            self._flush()
        if not (self.root / RESULTS_JSON).is_file():
            return ()
        return read_results(self.root).frames

    def write_completed(self, frame: int, vertices: np.ndarray, faces: np.ndarray) -> Path:
        """Write completed/frame_XXXX.ply (the complete body in that frame's pose)."""
        self._clear_stale()
        path = self.root / COMPLETED_DIR / f"frame_{frame:04d}.ply"
        write_mesh_ply(path, vertices, faces)
        return path

    def _flush(self) -> None:
        """Rewrite results.json atomically (core.results._EntryFile: the entries already
        written are copied from the file, not held in memory)."""
        head = Results(self.results.model_vertices, self.results.rest_joints,
                       skeleton=self.results.skeleton, extra=self.results.extra).to_json()
        head.pop("frames")
        self._entries.write(json.dumps(head, indent=1, allow_nan=False)[:-2])


#: Bytes copied at a time from the previous file when an entry file is rewritten.
_COPY_BLOCK = 1 << 20


class _EntryFile:
    """A JSON file that is a small head and a list (or object) of entries, one per frame,
    rewritten atomically whenever an entry is added or replaced, without holding the
    entries in memory: each entry's place (offset, length) in the current file is kept,
    and a rewrite copies the unchanged runs of entries from the current file (block by
    block, through the page cache) around the new ones. Memory: two integers per entry;
    a rewrite costs one copy of the file, as writing the whole text did.

    Layout: ``head + opener + entry + sep + entry ... + closer`` (entries in key order).
    """

    def __init__(self, path: Path, opener: str, sep: str, closer: str):
        self.path = Path(path)
        self.opener, self.sep, self.closer = opener.encode(), sep.encode(), closer.encode()
        self.spans: dict[int, tuple[int, int]] = {}     # key -> (offset, length) on disk
        self.pending: dict[int, bytes] = {}             # key -> entry not yet on disk

    def put(self, key: int, text: str) -> None:
        self.pending[int(key)] = text.encode("utf-8")

    def drop(self, key: int) -> None:
        self.pending.pop(int(key), None)
        self.spans.pop(int(key), None)

    def keys(self) -> list[int]:
        return sorted(set(self.spans) | set(self.pending))

    def write(self, head: str) -> None:
        """Rewrite the file (head (str) + entries) through a temporary file, fsync and an
        atomic rename: never torn."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.tmp{os.getpid()}")
        order = self.keys()
        spans: dict[int, tuple[int, int]] = {}
        if self.spans and not self.path.is_file():
            raise DepthPoseError(f"{self.path}: removed by another program while this run "
                                 "writes it; run again (with --resume to keep what is left)")
        old = open(self.path, "rb") if self.spans else None
        try:
            with open(tmp, "wb") as out:
                start = head.encode("utf-8") + self.opener
                out.write(start)
                pos = len(start)
                i = 0
                while i < len(order):
                    if i:
                        out.write(self.sep)
                        pos += len(self.sep)
                    key = order[i]
                    if key in self.pending:
                        data = self.pending[key]
                        out.write(data)
                        spans[key] = (pos, len(data))
                        pos += len(data)
                        i += 1
                        continue
                    # a run of unchanged entries that lie one after another in the old file
                    first, length = self.spans[key]
                    end, j = first + length, i
                    while j + 1 < len(order) and order[j + 1] not in self.pending and \
                            self.spans[order[j + 1]][0] == end + len(self.sep):
                        j += 1
                        end = self.spans[order[j]][0] + self.spans[order[j]][1]
                    old.seek(first)
                    left = end - first
                    while left > 0:
                        block = old.read(min(left, _COPY_BLOCK))
                        if not block:
                            raise DepthPoseError(f"{self.path}: changed by another program "
                                                 "while this run writes it")
                        out.write(block)
                        left -= len(block)
                    for key2 in order[i:j + 1]:
                        o, n = self.spans[key2]
                        spans[key2] = (o - first + pos, n)
                    pos += end - first
                    i = j + 1
                out.write(self.closer)
                out.flush()
                os.fsync(out.fileno())
        finally:
            if old is not None:
                old.close()
        os.replace(tmp, self.path)
        self.spans = spans
        self.pending = {}


def _write_text_atomic(path: Path, text: str) -> None:
    """Write text through a temporary file, fsync and an atomic rename: never torn."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class FitState:
    """OUT/fit_state.json: the settings a fit ran with and each fitted frame's pose (the
    local rotations and root translation results.json does not hold), so ``fit
    --resume`` warm-starts exactly as a run straight through. Written atomically, and
    before the frame's results.json entry: a frame is done when both have it."""

    def __init__(self, root: Path, settings: dict, poses: dict | None = None):
        self.path = Path(root) / FIT_STATE_JSON
        self.settings = dict(settings)
        #: the poses this state was made or read with (a resumed run's); poses added
        #: later are written to the file, not kept (a long run's memory stays flat)
        self.poses: dict[int, sk.Pose] = dict(poses or {})
        self._entries = _EntryFile(self.path, ',\n "poses": {\n  ', ",\n  ", "\n }\n}\n")
        for k, p in self.poses.items():
            self._entries.put(k, _pose_entry(k, p))

    @classmethod
    def read(cls, root: Path) -> "FitState":
        path = Path(root) / FIT_STATE_JSON
        data = _read_json(path)
        try:
            if data.get("format") != FIT_STATE_FORMAT:
                raise ValueError("not a fit state file")
            poses = {int(k): sk.Pose(np.asarray(v["rotations"], float).reshape(sk.NUM_JOINTS, 3, 3),
                                     np.asarray(v["root_translation"], float).reshape(3))
                     for k, v in data.get("poses", {}).items()}
            if not all(np.isfinite(p.rotations).all() and np.isfinite(p.root_translation).all()
                       for p in poses.values()):
                raise ValueError("a pose holds non-finite numbers")
            return cls(root, data["settings"], poses)
        except (AttributeError, KeyError, TypeError, ValueError, OverflowError) as exc:
            raise DepthPoseError(f"{path}: cannot be read ({exc}); run again without "
                                 "--resume (with --overwrite)") from None

    def add(self, frame: int, pose: sk.Pose | None) -> None:
        """Record frame's pose (None: the frame has no pose, e.g. it failed) and write."""
        self.poses.pop(int(frame), None)
        if pose is None:
            self._entries.drop(frame)
        else:
            self._entries.put(frame, _pose_entry(frame, pose))
        self.write()

    def has(self, frame: int) -> bool:
        """Whether the file holds a pose of frame."""
        return int(frame) in self._entries.spans or int(frame) in self._entries.pending

    def write(self) -> None:
        """Rewrite the file atomically (the poses already written are copied, not held)."""
        head = json.dumps({"format": FIT_STATE_FORMAT, "version": 1, "settings": self.settings},
                          indent=1, allow_nan=False)[:-2]
        self._entries.write(head)


def _pose_entry(frame: int, p: sk.Pose) -> str:
    entry = {"rotations": np.round(np.asarray(p.rotations), 12).reshape(-1, 9).tolist(),
             "root_translation": np.round(np.asarray(p.root_translation), 12).tolist()}
    return f'"{int(frame)}": ' + json.dumps(entry, allow_nan=False)


def write_mesh_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY: float32 x y z (metres), uchar-counted int32 triangles; atomic.

    vertices (V, 3), faces (F, 3). Written with numpy in one block (plyfile writes
    list properties row by row: 70 ms against 0.6 ms for 10k vertices); plyfile,
    open3d and Blender read it. Byte-identical output for identical input.
    """
    vertices = np.ascontiguousarray(np.asarray(vertices).reshape(-1, 3), dtype="<f4")
    faces = np.asarray(faces).reshape(-1, 3)
    face = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, faces
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(vertices)}\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {len(face)}\n"
              "property list uchar int vertex_indices\nend_header\n")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vertices.tobytes())
        fh.write(face.tobytes())
    os.replace(tmp, path)


_OWN_PLY_HEADER = re.compile(
    rb"ply\nformat binary_little_endian 1\.0\nelement vertex (\d+)\nproperty float x\n"
    rb"property float y\nproperty float z\nelement face (\d+)\n"
    rb"property list uchar int vertex_indices\nend_header\n")


def _read_own_ply(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The layout :func:`write_mesh_ply` writes, read with numpy in one block (plyfile
    parses the face lists row by row: 0.3-0.5 s for 20k faces); None for any other
    layout, or a file that does not hold what its header says."""
    with open(path, "rb") as fh:
        data = fh.read()
    head = _OWN_PLY_HEADER.match(data)
    if head is None:
        return None
    nv, nf = int(head.group(1)), int(head.group(2))
    face_dtype = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    start = head.end()
    if len(data) != start + 12 * nv + face_dtype.itemsize * nf:
        return None
    vertices = np.frombuffer(data, "<f4", 3 * nv, start).reshape(nv, 3).astype(np.float64)
    face = np.frombuffer(data, face_dtype, nf, start + 12 * nv)
    if nf and not (face["n"] == 3).all():
        return None
    return vertices, face["i"].astype(np.int64)


def read_mesh_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh PLY -> vertices (V, 3) float64 m, faces (F, 3) int64."""
    from plyfile import PlyData

    path = Path(path)
    if not path.is_file():
        raise DepthPoseError(f"{path}: mesh file not found")
    own = _read_own_ply(path)
    if own is not None:
        vertices, faces = own
    else:
        vertices, faces = _read_ply_general(path, PlyData)
    if faces.ndim != 2 or (faces.size and faces.shape[1] != 3):
        raise DepthPoseError(f"{path}: faces are not triangles; triangulate the mesh")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise DepthPoseError(f"{path}: faces refer to vertices the file does not have; the "
                             "file is damaged: re-export it")
    return vertices, faces


def _read_ply_general(path: Path, PlyData) -> tuple[np.ndarray, np.ndarray]:
    """Any PLY plyfile reads -> vertices (V, 3) float64, faces (F, k) int64."""
    try:
        ply = PlyData.read(str(path))
        v = ply["vertex"]
        vertices = np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64)
        if "face" in ply:
            raw = ply["face"].data[ply["face"].data.dtype.names[0]]
            faces = np.asarray(np.stack(raw), dtype=np.int64) if len(raw) else np.zeros((0, 3), np.int64)
        else:
            faces = np.zeros((0, 3), np.int64)
    except Exception as exc:  # plyfile raises several types for a bad file
        raise DepthPoseError(f"{path}: cannot read the PLY mesh ({exc}); re-export it") from None
    return vertices, faces


def _finite_or_none(value: float):
    return value if math.isfinite(value) else None


def _float_or_none(value):
    return None if value is None else float(value)
