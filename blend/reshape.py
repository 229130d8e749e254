"""Artists reshaping the body: the rest shape as sculpted, and the body per frame as files.

The skinned body is deformed by its Armature modifier, which runs after the mesh's own
data and its shape keys: sculpting the rest mesh (Edit or Sculpt mode) or adding a
shape key changes every fitted frame at once, and Bake Completed Body (which copies the
evaluated mesh) picks the change up when run again. :func:`rest_shape_coords` is the rest
body as the artist left it (shape keys mixed in, no armature), which the fit reads back
(``blend.rig.rig_from_objects``). :func:`export_body_sequence` writes the posed body of
each fitted frame as PLY or OBJ (``core/bodyseq.py``); the operator is
``operators/export_body_sequence.py``.
"""
from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np


def _co(points, n) -> np.ndarray:
    co = np.empty(3 * n, np.float32)
    points.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def rest_shape_coords(body) -> np.ndarray:
    """(V, 3) local coordinates of the body mesh in the rest pose with its shape keys
    mixed in at their current values (relative keys: basis + sum value * (key -
    its reference); muted keys and keys below the slider minimum skipped; a key's
    vertex group is honoured)."""
    mesh = body.data
    n = len(mesh.vertices)
    keys = mesh.shape_keys
    if keys is None or not keys.use_relative or len(keys.key_blocks) < 2:
        return _co(mesh.vertices, n) if keys is None else _co(keys.reference_key.data, n)
    blocks = keys.key_blocks
    cache = {}

    def co(block):
        if block.name not in cache:
            cache[block.name] = _co(block.data, n)
        return cache[block.name]

    out = co(keys.reference_key).copy()
    for block in blocks:
        if block == keys.reference_key or block.mute or block.value == 0.0:
            continue
        delta = co(block) - co(block.relative_key)
        weight = np.full(n, block.value)
        if block.vertex_group:
            group = body.vertex_groups.get(block.vertex_group)
            if group is not None:
                w = np.zeros(n)
                for v in mesh.vertices:       # only for keys limited to a group
                    for g in v.groups:
                        if g.group == group.index:
                            w[v.index] = g.weight
                weight *= w
        out += weight[:, None] * delta
    return out


def _triangles(mesh) -> np.ndarray:
    mesh.calc_loop_triangles()
    tris = np.empty(3 * len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3)


def export_body_sequence(context, rig_objects, pose_frames, first_frame: int, folder,
                         fmt: str = "PLY", stem: str = "body", progress=None) -> list[Path]:
    """Write the posed body (as evaluated: reshaping, shape keys and the armature) of each
    capture pose frame k (scene frame first_frame + k) to folder/stem_kkkk.ply|obj, Blender
    world coordinates in metres. Returns the paths. The scene returns to its frame."""
    from ..core import bodyseq
    from ..core.errors import DepthPoseError

    folder = Path(folder)
    if not folder.is_dir():
        raise DepthPoseError(f"{folder}: folder not found; choose an existing folder for the "
                             "body sequence")
    scene = context.scene
    current = scene.frame_current
    body = rig_objects.body
    paths = []
    try:
        for i, k in enumerate(pose_frames):
            scene.frame_set(int(first_frame + k))
            depsgraph = context.evaluated_depsgraph_get()
            evaluated = body.evaluated_get(depsgraph)
            mesh = evaluated.to_mesh()
            try:
                m = np.array(evaluated.matrix_world, dtype=np.float64)
                v = _co(mesh.vertices, len(mesh.vertices)) @ m[:3, :3].T + m[:3, 3]
                faces = _triangles(mesh)
            finally:
                evaluated.to_mesh_clear()
            paths.append(bodyseq.write_frame(folder, stem, k, fmt, v, faces))
            if progress is not None:
                progress(i + 1)
    finally:
        scene.frame_set(current)
    return paths
