"""Mesh geometry shared by the stages: normals, distances, cross-sections and line hits,
checks (watertight, manifold), repair and decimation, surface sampling and Chamfer.

Pure geometry of triangle meshes (vertices (V, 3) m, faces (F, 3) int) and points: it
knows nothing of bodies, rigs or captures, so reconstruct, clean, embed, skinning, rig,
rigfolder and report all import it and it imports none of them (this removed the
rig <-> skinning circle and clean's imports of embed and skinning). numpy/scipy;
open3d only inside the functions that need it. No bpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


# ----------------------------------------------------------------------------------
# normals and distances

def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) of a triangle mesh (outward for a
    consistently oriented closed mesh)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normals = np.zeros_like(v)
    for k in range(3):
        np.add.at(normals, f[:, k], face_n)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def point_segment_distances(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Distance of each point (N, 3) to each segment (S, 3)-(S, 3) -> (N, S) m."""
    d = ends - starts                                               # (S, 3)
    length2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    t = np.clip(((points[:, None, :] - starts[None]) * d[None]).sum(-1) / length2, 0.0, 1.0)
    closest = starts[None] + t[..., None] * d[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


# ----------------------------------------------------------------------------------
# cross-sections and line hits

@dataclass(frozen=True)
class Contour:
    """One closed loop where a plane cuts the surface.

    centroid (3,) m: area centroid of the enclosed region; area m^2; perimeter m;
    points (K, 3) m: midpoints of the loop's segments (unordered).
    """

    centroid: np.ndarray
    area: float
    perimeter: float
    points: np.ndarray

    @property
    def radius(self) -> float:
        """Radius (m) of the disc with the same area."""
        return float(np.sqrt(max(self.area, 0.0) / np.pi))


def _plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def cross_sections(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray,
                   normal: np.ndarray, face_normals: np.ndarray | None = None,
                   bounds: tuple[np.ndarray, np.ndarray] | None = None) -> list[Contour]:
    """All closed loops of the plane through ``origin`` (3,) m with ``normal`` (3,)
    cutting a closed, outward-oriented mesh (vertices (V, 3) m, faces (F, 3)).

    Vectorised: each crossing triangle gives one oriented segment (direction
    ``face normal x plane normal``), loops are connected components over the crossed
    edges, and each loop's area and centroid come from Green's theorem summed over its
    segments, so no loop ordering is needed. Open loops (a mesh hole) are dropped.
    ``bounds``: :func:`face_bounds` of the mesh, to skip faces far from the plane.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    if bounds is not None:                                # faces whose sphere meets the plane
        near = np.abs((bounds[0] - origin) @ n) <= bounds[1]
        f = f[near]
        if face_normals is not None:
            face_normals = face_normals[near]
    d = (v - origin) @ n
    d[d == 0.0] = 1e-12                                   # no vertex exactly on the plane
    side = d[f] > 0                                       # (F, 3)
    hit = side.any(axis=1) & ~side.all(axis=1)
    if not hit.any():
        return []
    fh = f[hit]
    sh = side[hit]
    # for each crossing face, the lone vertex (the one whose side differs from the others)
    lone = np.where(sh.sum(axis=1) == 1, np.argmax(sh, axis=1), np.argmin(sh, axis=1))
    a = fh[np.arange(len(fh)), lone]
    b = fh[np.arange(len(fh)), (lone + 1) % 3]
    c = fh[np.arange(len(fh)), (lone + 2) % 3]

    def crossing(p, q):
        t = d[p] / (d[p] - d[q])
        return v[p] + t[:, None] * (v[q] - v[p])

    p1, p2 = crossing(a, b), crossing(a, c)               # on edges (a, b) and (a, c)
    if face_normals is None:
        fn = np.cross(v[fh[:, 1]] - v[fh[:, 0]], v[fh[:, 2]] - v[fh[:, 0]])
    else:
        fn = face_normals[hit]
    flip = np.einsum("ij,ij->i", np.cross(fn, n), p2 - p1) < 0
    start = np.where(flip[:, None], p2, p1)
    end = np.where(flip[:, None], p1, p2)
    # loops: connected components over crossed edges (undirected edge keys)
    nv = len(v)
    e1 = np.minimum(a, b) * nv + np.maximum(a, b)
    e2 = np.minimum(a, c) * nv + np.maximum(a, c)
    keys, inv = np.unique(np.concatenate((e1, e2)), return_inverse=True)
    m = len(fh)
    graph = sp.coo_matrix((np.ones(m), (inv[:m], inv[m:])), shape=(len(keys), len(keys)))
    ncomp, label = connected_components(graph, directed=False)
    seg_label = label[inv[:m]]
    degree = np.bincount(np.concatenate((inv[:m], inv[m:])), minlength=len(keys))
    open_comp = np.zeros(ncomp, bool)
    open_comp[label[degree != 2]] = True
    u, w = _plane_basis(n)
    su, sv = (start - origin) @ u, (start - origin) @ w
    eu, ev = (end - origin) @ u, (end - origin) @ w
    cross = su * ev - eu * sv                             # (m,)
    area = 0.5 * np.bincount(seg_label, cross, ncomp)
    cu = np.bincount(seg_label, (su + eu) * cross, ncomp)
    cv = np.bincount(seg_label, (sv + ev) * cross, ncomp)
    length = np.bincount(seg_label, np.linalg.norm(end - start, axis=1), ncomp)
    mid = 0.5 * (start + end)
    order = np.argsort(seg_label, kind="stable")
    bounds = np.searchsorted(seg_label[order], np.arange(ncomp + 1))
    out = []
    for k in range(ncomp):
        if open_comp[k] or abs(area[k]) < 1e-10:
            continue
        centroid = origin + (cu[k] * u + cv[k] * w) / (6.0 * area[k])
        out.append(Contour(centroid=centroid, area=float(abs(area[k])),
                           perimeter=float(length[k]),
                           points=mid[order[bounds[k]:bounds[k + 1]]]))
    return out


def face_bounds(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding sphere of each face: centres (F, 3) m and radii (F,) m."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    centre = tri.mean(axis=1)
    return centre, np.linalg.norm(tri - centre[:, None], axis=2).max(axis=1) + 1e-9


def line_hits(vertices: np.ndarray, faces: np.ndarray, point: np.ndarray,
              direction: np.ndarray) -> np.ndarray:
    """Parameters t (sorted, m) where the line ``point + t * direction`` (unit
    direction) crosses the surface. vertices (V, 3) m, faces (F, 3). Returns (K,)."""
    v = np.asarray(vertices, dtype=np.float64) - point
    dvec = np.asarray(direction, dtype=np.float64)
    dvec = dvec / np.linalg.norm(dvec)
    u, w = _plane_basis(dvec)
    q = np.stack((v @ u, v @ w), axis=1)[np.asarray(faces)]      # (F, 3, 2)
    t_along = (v @ dvec)[np.asarray(faces)]                      # (F, 3)
    # barycentric coordinates of the origin (0, 0) in each projected triangle
    x0, y0 = q[:, 0, 0], q[:, 0, 1]
    x1, y1 = q[:, 1, 0] - x0, q[:, 1, 1] - y0
    x2, y2 = q[:, 2, 0] - x0, q[:, 2, 1] - y0
    det = x1 * y2 - x2 * y1
    ok = np.abs(det) > 1e-18
    det = np.where(ok, det, 1.0)
    b1 = (-x0 * y2 + y0 * x2) / det
    b2 = (-y0 * x1 + x0 * y1) / det
    inside = ok & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1)
    t = (1 - b1 - b2) * t_along[:, 0] + b1 * t_along[:, 1] + b2 * t_along[:, 2]
    return np.sort(t[inside])


# ----------------------------------------------------------------------------------
# checks, repair and decimation

def largest_component(mesh):
    """The largest connected part of an open3d TriangleMesh (in place; returned)."""
    if len(mesh.triangles) == 0:
        return mesh
    labels, counts, _ = mesh.cluster_connected_triangles()
    labels = np.asarray(labels)
    keep = int(np.argmax(np.asarray(counts)))
    mesh.remove_triangles_by_mask(labels != keep)
    mesh.remove_unreferenced_vertices()
    return mesh


#: Rounds of hole filling in repair_closed: the first fills the holes as they are; each
#: later round first drops the faces around what is left open or pinched (two fans
#: meeting at one vertex, as decimation can leave; a small hole whose only fill reuses
#: an edge the mesh already has), so the fill triangulates a wider hole another way.
REPAIR_ROUNDS = 3


def repair_closed(vertices: np.ndarray, faces: np.ndarray):
    """Close what Poisson left open (where the surface ran into its bounding box, e.g.
    above a head cut off by the image border): triangulate boundary loops, drop
    non-manifold edges and pinched vertices, keep the largest component; up to
    REPAIR_ROUNDS rounds. A closed mesh passes unchanged."""
    v, f = vertices, faces
    for k in range(REPAIR_ROUNDS):
        if mesh_checks(v, f)["watertight"]:
            break
        v, f = _fill_round(v, f, widen=k > 0)
    return v, f


def _fill_round(vertices: np.ndarray, faces: np.ndarray, widen: bool = False):
    """One round of repair_closed: holes filled; with ``widen``, the faces touching a
    pinched vertex or an open edge are dropped first."""
    import open3d as o3d
    f = np.asarray(faces, dtype=np.int64)
    if widen:
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        edges, count = np.unique(e, axis=0, return_counts=True)
        bad = _fan_counts(f, len(vertices)) > 1
        bad[edges[count != 2].ravel()] = True
        f = f[~bad[f].any(axis=1)]
    t = o3d.t.geometry.TriangleMesh()
    t.vertex.positions = o3d.core.Tensor(np.asarray(vertices, dtype=np.float64))
    t.triangle.indices = o3d.core.Tensor(f)
    mesh = t.fill_holes().to_legacy()
    mesh.remove_duplicated_vertices()
    mesh.remove_degenerate_triangles()
    mesh.remove_duplicated_triangles()
    mesh.remove_non_manifold_edges()
    mesh.remove_unreferenced_vertices()
    mesh = largest_component(mesh)
    mesh.orient_triangles()                       # the filled loops come either way round
    v = np.asarray(mesh.vertices).copy()
    f = np.asarray(mesh.triangles).astype(np.int32)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:   # signed volume: outward normals
        f = f[:, ::-1].copy()
    return v, f


def finish_mesh(vertices: np.ndarray, faces: np.ndarray, target_vertices: int | None):
    """Decimate to about target_vertices (quadric), clean degenerate parts, keep the
    largest component. Returns vertices (V, 3) float64, faces (F, 3) int32."""
    import open3d as o3d
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                     o3d.utility.Vector3iVector(faces))
    mesh.remove_duplicated_vertices()
    mesh.remove_degenerate_triangles()
    if target_vertices is not None and len(mesh.vertices) > target_vertices:
        # closed genus-0 surface: F = 2 V - 4
        mesh = mesh.simplify_quadric_decimation(int(2 * target_vertices))
        mesh.remove_duplicated_vertices()
        mesh.remove_degenerate_triangles()
        mesh.remove_duplicated_triangles()
        mesh.remove_non_manifold_edges()
    mesh = largest_component(mesh)
    return repair_closed(np.asarray(mesh.vertices).copy(), np.asarray(mesh.triangles).astype(np.int32))


def mesh_checks(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Connectivity and closedness: components, edge/vertex manifold, watertight.

    Watertight here: one orientable surface without boundary (every edge in exactly two
    faces, used once in each direction), edge- and vertex-manifold. Self-intersection
    is not tested (open3d's test is quadratic).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    f = np.asarray(faces, dtype=np.int64)
    nv = len(vertices)
    if len(f) == 0:
        return dict(watertight=False, edge_manifold=False, vertex_manifold=False, components=0)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = e[:, 0] * nv + e[:, 1]
    und = np.minimum(e[:, 0], e[:, 1]) * nv + np.maximum(e[:, 0], e[:, 1])
    _, und_count = np.unique(und, return_counts=True)
    edge_manifold = bool(np.all(und_count <= 2))
    closed = bool(np.all(und_count == 2))
    oriented = len(np.unique(key)) == len(key)
    used = np.unique(f)
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(nv, nv))
    ncomp, lab = connected_components(g, directed=False)
    components = len(np.unique(lab[used]))
    # vertex manifold: the faces around each vertex form one fan (one cycle)
    vertex_manifold = _vertex_manifold(f, nv) if closed else False
    return dict(watertight=closed and oriented and edge_manifold and vertex_manifold,
                edge_manifold=edge_manifold, vertex_manifold=vertex_manifold,
                components=int(components))


def _vertex_manifold(f: np.ndarray, nv: int) -> bool:
    """Closed mesh: each vertex's link (opposite edges) is one cycle: #link components == 1."""
    used = np.unique(f)
    return bool(np.all(_fan_counts(f, nv)[used] == 1))


def _fan_counts(f: np.ndarray, nv: int) -> np.ndarray:
    """(nv,) the number of separate fans of faces around each vertex (the components of
    its link graph): 1 on a manifold, 2 or more at a pinch, 0 if unused."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    f = np.asarray(f, dtype=np.int64)
    # for each (vertex, face) the opposite edge (a, b); link graph nodes are (vertex, other)
    v = f.ravel()
    a = np.roll(f, -1, axis=1).ravel()
    b = np.roll(f, -2, axis=1).ravel()
    pairs = np.concatenate([v * nv + a, v * nv + b])
    uniq, inv = np.unique(pairs, return_inverse=True)
    m = len(v)
    g = coo_matrix((np.ones(m), (inv[:m], inv[m:])), shape=(len(uniq), len(uniq)))
    _, lab = connected_components(g, directed=False)
    owner = uniq // nv
    per_vertex = np.zeros(nv, np.int64)
    comps = np.unique(np.stack([owner, lab], 1), axis=0)
    np.add.at(per_vertex, comps[:, 0], 1)
    return per_vertex


# ----------------------------------------------------------------------------------
# surface sampling and distances between meshes

def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points uniformly distributed over the triangle surface (by area)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    rng = np.random.default_rng(seed)
    tri = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return (1 - s)[:, None] * a[tri] + (s * (1 - r2))[:, None] * b[tri] + (s * r2)[:, None] * c[tri]


def point_mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N,) exact distance (m) from each point (N, 3) to the triangle mesh (open3d)."""
    import open3d as o3d
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.asarray(vertices, dtype=np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.asarray(faces, dtype=np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    q = o3d.core.Tensor(np.asarray(points, dtype=np.float32))
    return scene.compute_distance(q).numpy().astype(np.float64)


def chamfer_distance(va, fa, vb, fb, n: int = 100000, seed: int = 0) -> dict:
    """Mean symmetric Chamfer distance between two meshes (metres): the mean of the
    two one-way means of point-to-surface distances from n area-uniform samples of
    each surface to the other surface (exact distances, so the figure does not
    depend on the sampling density). Also the one-way means and 95th percentiles."""
    dab = point_mesh_distance(sample_surface(va, fa, n, seed), vb, fb)
    dba = point_mesh_distance(sample_surface(vb, fb, n, seed + 1), va, fa)
    return {"chamfer": 0.5 * (dab.mean() + dba.mean()), "a_to_b": dab.mean(), "b_to_a": dba.mean(),
            "a_to_b_p95": float(np.percentile(dab, 95)), "b_to_a_p95": float(np.percentile(dba, 95))}
