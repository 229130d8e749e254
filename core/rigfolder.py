"""The rig folder of CAPTURE_FORMAT.md: a personal rig made once, reused by any capture.

```
OUT/
  rig.json      skeleton, rest_joints (18 joints, the mesh's own frame, m), up, front,
                vertices, weights file, source, notes
  model.ply     the body in its rest pose, same frame as rest_joints, metres
  weights.npz   skinning weights: ``joint`` (V, K) int16 joint indices (CAPTURE_FORMAT.md
                order, -1 = unused slot), ``weight`` (V, K) float32 (rows sum to 1),
                ``joint_names`` (18,)
  scene.blend   where bpy imports (written by the command line, not here)
```

``rig MESH --out OUT`` writes it from any body mesh (:func:`load_body_mesh`,
:func:`rig_from_mesh`); ``fit`` writes the same rig.json and weights.npz beside its
model.ply, so a results folder is a rig folder too. ``fit CAPTURE --rig DIR`` reads
either with :func:`read_rig_folder` and fits in :func:`canonical_rig`'s frame.
No bpy.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from . import skeleton as sk
from .capture import _read_json, _write_json_atomic
from .errors import DepthPoseError
from .results import (MODEL_PLY, RESULTS_JSON, RIG_JSON, WEIGHTS_NPZ, joints_from_json,
                      joints_to_json, read_mesh_ply, write_mesh_ply)
from .rig import Rig
from .world import FACING_FRONT, FACING_UP, facing_camera

RIG_FORMAT = "depth-pose-rig"
RIG_VERSION = 1

#: Axis names accepted by ``--up`` and ``--front``.
AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}

#: Camera space (OpenCV: x right, y down, z forward), subject facing the camera.
CAMERA_UP, CAMERA_FRONT = FACING_UP, FACING_FRONT

#: Heights (m) a standing person may have; a mesh outside is taken to be in other units.
PERSON_HEIGHT_M = (0.5, 2.5)
#: Units a body scan may come in, tried in this order when its height is implausible.
UNIT_SCALES = ((1.0, "m"), (0.01, "cm"), (0.001, "mm"), (0.0254, "in"))
#: Working resolution: meshes with more vertices are decimated for the rig (bone heat
#: weights solve one sparse system of this size; 20k vertices take about 2 s here).
MAX_RIG_VERTICES = 40000
TARGET_RIG_VERTICES = 20000
#: Where the canonical rig stands for fitting: this far in front of the camera (m).
CANONICAL_DISTANCE = 2.5


def parse_axis(name: str) -> np.ndarray:
    """'+x', '-y', 'z' ... -> unit vector (3,). Raises DepthPoseError for anything else."""
    text = str(name).strip().lower()
    sign = -1.0 if text.startswith("-") else 1.0
    key = text.lstrip("+-")
    if key not in AXES:
        raise DepthPoseError(f"axis {name!r} is not one of +x, -x, +y, -y, +z, -z")
    return sign * np.array(AXES[key])


def axis_name(vector: np.ndarray) -> str:
    """The nearest axis name of a unit vector (3,), e.g. '-y'."""
    v = np.asarray(vector, dtype=np.float64)
    k = int(np.argmax(np.abs(v)))
    return ("-" if v[k] < 0 else "+") + "xyz"[k]


# ---- the rig folder on disk ----------------------------------------------------------


def write_rig_files(out_dir: Path, rig: Rig, up: np.ndarray, front: np.ndarray,
                    source: str = "", extra: dict | None = None) -> Path:
    """Write OUT/rig.json and OUT/weights.npz for ``rig`` (model.ply is the caller's:
    the results folder writes its own). up, front (3,) unit vectors in the rig's frame."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    weights = rig.weights.tocsr()
    per_row = np.diff(weights.indptr)
    k = max(int(per_row.max(initial=1)), 1)
    joint = np.full((weights.shape[0], k), -1, np.int16)
    value = np.zeros((weights.shape[0], k), np.float32)
    rows = np.repeat(np.arange(weights.shape[0]), per_row)
    slot = np.arange(weights.nnz) - np.repeat(weights.indptr[:-1], per_row)
    joint[rows, slot] = weights.indices
    value[rows, slot] = weights.data
    tmp = out_dir / f".{WEIGHTS_NPZ}.tmp.npz"
    np.savez_compressed(tmp, joint=joint, weight=value, joint_names=np.array(sk.JOINT_NAMES))
    tmp.replace(out_dir / WEIGHTS_NPZ)
    info = {"skeleton": sk.SKELETON_NAME, "format": RIG_FORMAT, "version": RIG_VERSION,
            "rest_joints": joints_to_json(rig.rest_joints),
            "up": [round(float(c), 7) for c in up], "front": [round(float(c), 7) for c in front],
            "vertices": int(len(rig.rest_vertices)), "faces": int(len(rig.faces)),
            "model": MODEL_PLY, "weights": WEIGHTS_NPZ, "max_influences": k,
            "source": str(source), "notes": list(rig.notes),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    info.update(extra or {})
    path = out_dir / RIG_JSON
    _write_json_atomic(path, info)
    return path


def write_rig_folder(out_dir: Path, rig: Rig, up: np.ndarray, front: np.ndarray,
                     source: str = "", overwrite: bool = False, extra: dict | None = None) -> Path:
    """Write the whole rig folder (model.ply, rig.json, weights.npz). An existing rig is
    replaced only with ``overwrite``; other files in the folder are left alone."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise DepthPoseError(f"{out_dir}: exists and is not a folder; choose another --out")
    existing = [n for n in (RIG_JSON, MODEL_PLY, WEIGHTS_NPZ) if (out_dir / n).exists()]
    if existing and not overwrite:
        raise DepthPoseError(f"{out_dir}: already holds a rig ({', '.join(existing)}); pass "
                             "--overwrite to replace it, or choose another --out")
    write_mesh_ply(out_dir / MODEL_PLY, rig.rest_vertices, rig.faces)
    return write_rig_files(out_dir, rig, up, front, source, extra)


@dataclass(frozen=True)
class RigFolder:
    """A rig read from disk: the rig (its own frame), up and front (3,) unit vectors in
    that frame, the folder, and notes on how it was read (e.g. weights recomputed)."""

    rig: Rig
    up: np.ndarray
    front: np.ndarray
    root: Path
    notes: tuple[str, ...] = ()


def _read_weights(path: Path, vertices: int) -> sp.csr_matrix:
    try:
        with np.load(path, allow_pickle=False) as data:
            joint, weight = data["joint"].astype(np.int64), data["weight"].astype(np.float64)
            names = [str(n) for n in data["joint_names"]]
    except (OSError, KeyError, ValueError) as exc:
        raise DepthPoseError(f"{path}: cannot read the skinning weights ({exc}); rebuild the "
                             "rig with 'rig MESH --out DIR'") from None
    if names != list(sk.JOINT_NAMES) or joint.shape != weight.shape or len(joint) != vertices:
        raise DepthPoseError(f"{path}: weights do not match the rig ({len(joint)} rows for "
                             f"{vertices} vertices); rebuild the rig")
    used = joint >= 0
    if (joint[used] >= sk.NUM_JOINTS).any() or not np.isfinite(weight).all() \
            or (weight < 0).any():
        raise DepthPoseError(f"{path}: weights hold invalid entries; rebuild the rig")
    rows = np.repeat(np.arange(len(joint)), used.sum(axis=1))
    w = sp.csr_matrix((weight[used], (rows, joint[used])), shape=(vertices, sk.NUM_JOINTS))
    sums = np.asarray(w.sum(axis=1)).ravel()
    if (sums <= 0).any():
        raise DepthPoseError(f"{path}: {int((sums <= 0).sum())} vertices have no weight; "
                             "rebuild the rig")
    return sp.csr_matrix(sp.diags(1.0 / sums) @ w)


def _unit3(value, name: str, path: Path) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise DepthPoseError(f"{path}: '{name}' must be a 3-vector") from None
    if not np.isfinite(v).all() or np.linalg.norm(v) < 1e-9:
        raise DepthPoseError(f"{path}: '{name}' must be a non-zero 3-vector")
    return v / np.linalg.norm(v)


def read_rig_folder(root: Path, weights: str = "bone_heat") -> RigFolder:
    """Read a rig folder, or the results folder of an earlier ``fit``.

    A results folder from before rig.json existed (model.ply and results.json only) is
    read too: its weights are recomputed (``weights``: bone_heat or joint_contour) and
    up/front are taken as camera space's (-y, -z), with a note.
    """
    root = Path(root)
    if not root.is_dir():
        raise DepthPoseError(f"{root}: rig folder not found; pass a folder written by "
                             "'rig MESH --out DIR' or by an earlier 'fit'")
    model = root / MODEL_PLY
    if not model.is_file():
        raise DepthPoseError(f"{model}: not found; a rig folder holds {RIG_JSON}, {MODEL_PLY} "
                             f"and {WEIGHTS_NPZ}")
    notes: list[str] = []
    path = root / RIG_JSON
    if path.is_file():
        info = _read_json(path)
        if not isinstance(info, dict) or not isinstance(info.get("rest_joints"), dict):
            raise DepthPoseError(f"{path}: not a rig file (no 'rest_joints'); rebuild the rig")
        joints = joints_from_json(info["rest_joints"])
        up = _unit3(info.get("up", CAMERA_UP), "up", path)
        front = _unit3(info.get("front", CAMERA_FRONT), "front", path)
        rig_notes = tuple(str(n) for n in info.get("notes", ()))
    elif (root / RESULTS_JSON).is_file():
        from .results import read_results

        results = read_results(root)
        if results.rest_joints is None:
            raise DepthPoseError(f"{root / RESULTS_JSON}: holds no rest joints; it is not a "
                                 "fitted results folder")
        joints, up, front, rig_notes = results.rest_joints, CAMERA_UP, CAMERA_FRONT, ()
        notes.append(f"{root} has no {RIG_JSON} (an older results folder): weights "
                     "recomputed, the body taken as facing the camera")
    else:
        raise DepthPoseError(f"{path}: not found; pass a folder written by 'rig MESH --out "
                             "DIR' or by an earlier 'fit'")
    if not np.isfinite(joints).all():
        missing = [n for n, p in zip(sk.JOINT_NAMES, joints) if not np.isfinite(p).all()]
        raise DepthPoseError(f"{root}: the rig lacks joints {', '.join(missing)}; rebuild it")
    vertices, faces = read_mesh_ply(model)
    if len(faces) == 0:
        raise DepthPoseError(f"{model}: has no faces; the rig needs the body's surface")
    wpath = root / WEIGHTS_NPZ
    if wpath.is_file():
        w = _read_weights(wpath, len(vertices))
    else:
        from .rig import compute_weights

        if path.is_file():
            notes.append(f"{wpath.name} not found in {root}: weights recomputed ({weights})")
        w = compute_weights(vertices, faces, joints, weights)
    rig = Rig(rest_vertices=vertices, faces=faces, rest_joints=joints, weights=w,
              notes=rig_notes, up=up, front=front)
    return RigFolder(rig=rig, up=up, front=front, root=root, notes=tuple(notes))


def canonical_rig(rig: Rig, up: np.ndarray, front: np.ndarray,
                  distance: float = CANONICAL_DISTANCE) -> tuple[Rig, np.ndarray]:
    """The rig turned into camera space facing the camera (up -y, front -z), its body
    centre ``distance`` m ahead of the origin, as the fit's starts expect. Returns the
    turned rig and the (4, 4) transform from the rig's frame to it."""
    R = facing_camera(up, front)
    v = rig.rest_vertices @ R.T
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    t = np.array([0.0, 0.0, distance]) - centre
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = R, t
    turned = replace(rig, rest_vertices=v + t, rest_joints=rig.rest_joints @ R.T + t,
                     up=CAMERA_UP.copy(), front=CAMERA_FRONT.copy())
    return turned, transform


# ---- any body mesh -> a rig ------------------------------------------------------------


@dataclass(frozen=True)
class BodyMesh:
    """A body mesh ready for rigging: vertices (V, 3) m in the file's frame (scaled to
    metres), faces (F, 3) int64, the scale applied, and notes on what was done."""

    vertices: np.ndarray
    faces: np.ndarray
    scale: float
    notes: tuple[str, ...] = ()


def _read_any_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """PLY through plyfile; OBJ, STL, OFF, glTF and PLY with polygons through open3d."""
    if path.suffix.lower() == ".ply":
        try:
            return read_mesh_ply(path)
        except DepthPoseError as exc:
            if "triangles" not in str(exc):
                raise
    import open3d as o3d

    if path.suffix.lower() not in (".ply", ".obj", ".stl", ".off", ".gltf", ".glb"):
        raise DepthPoseError(f"{path}: unknown mesh format; give a PLY, OBJ, STL, OFF or glTF "
                             "file")
    mesh = o3d.io.read_triangle_mesh(str(path))
    if len(mesh.triangles) == 0:
        raise DepthPoseError(f"{path}: no triangles could be read; is it a triangle mesh "
                             "(not a point cloud)? Re-export it as PLY or OBJ")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, np.int64)


def load_body_mesh(path: Path, up: np.ndarray) -> BodyMesh:
    """Read a body scan for rigging and make it workable: metres (a height of 170 means
    cm), seams welded, the largest part kept, decimated to about TARGET_RIG_VERTICES.
    up (3,): the subject's head direction in the file's frame."""
    path = Path(path)
    if not path.is_file():
        raise DepthPoseError(f"{path}: mesh file not found")
    vertices, faces = _read_any_mesh(path)
    notes: list[str] = []
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        keep = finite[faces].all(axis=1)
        faces = faces[keep]
        notes.append(f"{int((~finite).sum())} vertices with NaN coordinates dropped")
    if len(faces) < 100:
        raise DepthPoseError(f"{path}: only {len(faces)} triangles; a body scan needs "
                             "thousands")
    used = np.unique(faces)
    height = float(np.ptp(vertices[used] @ (np.asarray(up, float) / np.linalg.norm(up))))
    for scale, unit in UNIT_SCALES:
        if PERSON_HEIGHT_M[0] <= height * scale <= PERSON_HEIGHT_M[1]:
            break
    else:
        raise DepthPoseError(f"{path}: the body is {height:g} units tall along --up, which is "
                             "no person's height in m, cm, mm or inches; check --up and the "
                             "file's units")
    if scale != 1.0:
        notes.append(f"the mesh is {height:g} units tall: read as {unit} and scaled to metres")
    vertices = vertices * scale
    import open3d as o3d

    from .geometry import largest_component

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                     o3d.utility.Vector3iVector(faces.astype(np.int32)))
    mesh.remove_duplicated_vertices()             # OBJ and scans split vertices at UV seams
    mesh.remove_degenerate_triangles()
    mesh.remove_duplicated_triangles()
    mesh.remove_unreferenced_vertices()
    kept = len(mesh.vertices)
    mesh = largest_component(mesh)
    if len(mesh.vertices) < 0.9 * kept:
        notes.append(f"kept the largest part of the mesh ({len(mesh.vertices)} of {kept} "
                     "vertices); loose parts (hair cards, props, the floor) were left out")
    if len(mesh.vertices) > MAX_RIG_VERTICES:
        n = len(mesh.vertices)
        mesh = mesh.simplify_quadric_decimation(2 * TARGET_RIG_VERTICES)
        mesh.remove_degenerate_triangles()
        mesh.remove_unreferenced_vertices()
        notes.append(f"decimated from {n} to {len(mesh.vertices)} vertices for the rig")
    v = np.asarray(mesh.vertices, dtype=np.float64).copy()
    f = np.asarray(mesh.triangles, dtype=np.int64).copy()
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    centre = v.mean(axis=0)
    if np.einsum("ij,ij->i", a - centre, np.cross(b - centre, c - centre)).sum() < 0:
        f = f[:, ::-1].copy()                     # inward-facing file: turn the faces out
        notes.append("the mesh's faces pointed inward; turned outward")
    return BodyMesh(vertices=v, faces=f, scale=scale, notes=tuple(notes))


def rig_from_mesh(body: BodyMesh, up: np.ndarray, front: np.ndarray, weights: str = "bone_heat",
                  max_influences: int = 4) -> Rig:
    """Embed the skeleton and weight a body mesh (BodyMesh) whose subject's head points
    along ``up`` and who faces ``front`` (3,) in the mesh's frame. The joints are placed
    with the mesh turned to face the camera (the embedding's own frame) and turned back.
    Where the mesh is not closed and its cross-sections cannot be read, the joints are
    placed on a closed (Poisson) copy and the weights still computed on the mesh itself.
    Returns the rig in the mesh's frame."""
    from .embed import embed_skeleton
    from .geometry import mesh_checks
    from .rig import compute_weights

    axes = {"up": CAMERA_UP, "front": CAMERA_FRONT}
    R = facing_camera(up, front)
    v = body.vertices @ R.T                       # facing the camera, head up (-y)
    notes = list(body.notes)
    try:
        embedded = embed_skeleton(v, body.faces, None, **axes)
    except DepthPoseError as first:
        if mesh_checks(body.vertices, body.faces)["watertight"]:
            raise
        try:
            embedded = embed_skeleton(*closed_copy(v, body.faces), None, **axes)
        except DepthPoseError:
            raise first from None
        notes.append(f"the mesh is not closed ({first}); joints placed on a closed copy")
    notes += list(embedded.notes)
    joints = embedded.joints @ R                  # back to the mesh's frame
    w = compute_weights(body.vertices, body.faces, joints, weights, max_influences)
    return Rig(rest_vertices=body.vertices, faces=body.faces, rest_joints=joints, weights=w,
               notes=tuple(notes), up=np.asarray(up, float) / np.linalg.norm(up),
               front=R.T @ CAMERA_FRONT)


def closed_copy(vertices: np.ndarray, faces: np.ndarray, depth: int = 8):
    """A closed surface near an open mesh (V, 3) m: screened Poisson on area samples with
    the faces' normals. Returns vertices (V', 3), faces (F', 3)."""
    import open3d as o3d

    from .geometry import largest_component, repair_closed

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                     o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))
    mesh.compute_triangle_normals()
    cloud = mesh.sample_points_uniformly(number_of_points=60000, use_triangle_normal=True)
    out, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=depth)
    out = largest_component(out)
    return repair_closed(np.asarray(out.vertices).copy(), np.asarray(out.triangles, np.int64))
