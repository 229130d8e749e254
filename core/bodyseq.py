"""A reshaped body per frame as a mesh sequence other tools read (no bpy).

Files are ``<stem>_<frame:04d>.ply`` or ``.obj`` in one folder, one per capture pose
frame (the number is the capture's pose frame, as ``results.json``), Blender world
coordinates (metres, Z up) unless the caller transforms them. PLY: binary, as
``core.results.write_mesh_ply``; OBJ: text ``v``/``f`` lines, 1-based, triangles.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import DepthPoseError
from .results import write_mesh_ply

FORMATS = ("PLY", "OBJ")


def frame_path(folder, stem: str, frame: int, fmt: str) -> Path:
    """Path of pose frame ``frame``'s mesh: folder/stem_0007.ply."""
    if fmt not in FORMATS:
        raise DepthPoseError(f"mesh sequence format {fmt!r}: use PLY or OBJ")
    return Path(folder) / f"{stem}_{int(frame):04d}.{fmt.lower()}"


def write_mesh_obj(path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Text OBJ of a triangle mesh: vertices (V, 3) m, faces (F, 3) 0-based; atomic."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3) + 1
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "w", encoding="ascii") as fh:
        fh.write("# Depth Pose body, metres\n")
        np.savetxt(fh, v, fmt="v %.6f %.6f %.6f")
        np.savetxt(fh, f, fmt="f %d %d %d")
    os.replace(tmp, path)


def read_mesh_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), faces (F, 3) 0-based) of a triangle OBJ written above."""
    v, f = [], []
    for line in Path(path).read_text(encoding="ascii").splitlines():
        if line.startswith("v "):
            v.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            f.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    return np.array(v), np.array(f, dtype=np.int64)


def write_frame(folder, stem: str, frame: int, fmt: str, vertices, faces) -> Path:
    path = frame_path(folder, stem, frame, fmt)
    if fmt == "PLY":
        write_mesh_ply(path, vertices, faces)
    else:
        write_mesh_obj(path, vertices, faces)
    return path
