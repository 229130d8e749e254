"""Mesh data in bulk (``foreach_get``/``foreach_set``), never one vertex at a time."""
from __future__ import annotations

import bpy
import numpy as np


def new_mesh(name: str, vertices: np.ndarray, faces=None):
    """A Mesh of (V, 3) m vertices and (F, 3) int faces (None: vertices only)."""
    mesh = bpy.data.meshes.new(name)
    vertices = np.ascontiguousarray(vertices, dtype=np.float32)
    if faces is None:
        mesh.vertices.add(len(vertices))
        mesh.vertices.foreach_set("co", vertices.ravel())
    else:
        mesh.from_pydata(vertices, [], np.asarray(faces, dtype=np.int32))
    mesh.update()
    return mesh


def coords(mesh) -> np.ndarray:
    """(V, 3) float64 local vertex coordinates of a Mesh."""
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def triangles(mesh) -> np.ndarray:
    """(F, 3) int32 vertex indices of a Mesh's triangulation (its loop triangles)."""
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3)


def _to_world(co: np.ndarray, matrix_world) -> np.ndarray:
    m = np.array(matrix_world, dtype=np.float64)
    return co @ m[:3, :3].T + m[:3, 3]


def world_vertices(obj) -> np.ndarray:
    """(V, 3) world positions of a mesh object's own vertices (no modifiers)."""
    return _to_world(coords(obj.data), obj.matrix_world)


def evaluated_vertices(obj, depsgraph) -> np.ndarray:
    """(V, 3) world positions of ``obj``'s vertices after its modifiers (float64)."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        return _to_world(coords(mesh), evaluated.matrix_world)
    finally:
        evaluated.to_mesh_clear()


def evaluated_arrays(obj, depsgraph) -> tuple[np.ndarray, np.ndarray]:
    """World vertices (V, 3) m and triangles (F, 3) int64 of a mesh object as evaluated
    (modifiers applied, the evaluated object's world matrix)."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        return (_to_world(coords(mesh), evaluated.matrix_world),
                triangles(mesh).astype(np.int64))
    finally:
        evaluated.to_mesh_clear()
