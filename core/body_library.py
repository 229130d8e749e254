"""Bodies of the body library (anny, CC0 assets) as the embedding's calibration and test
data: the standard-pose mesh and its true joint centres put in front of a camera, and a
proxy for the mesh a turntable reconstruction would give of it.

Used by bench/bench_embed.py (calibration) and tests/test_embed.py; nothing at run time.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import DepthPoseError

#: Camera distance (m) of the library body, as in the library's README recipe.
CAMERA_DISTANCE = 3.0


def load_body(path: str | Path, pose: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A library body ``NAME.npz`` in OpenCV camera space (x right, y down, z forward),
    facing the camera at CAMERA_DISTANCE m, floor at y = 0: vertices (V, 3) m, faces
    (F, 3) int64, true joints (18, 3) m of pose ``pose`` (0: the standard pose)."""
    path = Path(path)
    if not path.is_file():
        raise DepthPoseError(f"no body file {path}; pass a body library .npz")
    d = np.load(path, allow_pickle=False)

    def cam(a):
        a = np.asarray(a, dtype=np.float64)
        return np.stack([a[:, 0], -a[:, 2], a[:, 1] + CAMERA_DISTANCE], -1)

    return cam(d["vertices"][pose]), d["faces"].astype(np.int64), cam(d["joints"][pose])


def proxy_reconstruction(vertices: np.ndarray, faces: np.ndarray, points: int = 300000,
                         noise: float = 0.001, depth: int = 8, target_vertices: int = 10000,
                         seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """What core/reconstruct.py would make of this body, without rendering a turntable:
    ``points`` samples of the surface with their normals and ``noise`` m of Gaussian
    noise, none on the soles (a camera never sees them; the floor is y = 0, camera
    space, up -y), closed by reconstruct.close_surface (sole points on the floor,
    screened Poisson at ``depth``) and decimated by geometry.finish_mesh.
    vertices (V, 3) m, faces (F, 3). Returns vertices (V', 3), faces (F', 3)."""
    import open3d as o3d

    from . import reconstruct as rc
    from .geometry import finish_mesh

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(vertices, float)),
                                  o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))
    m.compute_triangle_normals()
    o3d.utility.random.seed(seed)
    pc = m.sample_points_uniformly(points, use_triangle_normal=True)
    p, n = np.asarray(pc.points), np.asarray(pc.normals)
    p = p + np.random.default_rng(seed).normal(0.0, noise, p.shape)
    floor = np.array([0.0, -1.0, 0.0, 0.0])
    seen = p @ floor[:3] + floor[3] > 0.002
    v, f = rc.close_surface(p[seen], n[seen], floor, rc.ReconstructSettings(poisson_depth=depth))
    v, f = finish_mesh(v, f, target_vertices)
    return v, f.astype(np.int64)
