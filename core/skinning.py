"""Linear blend skinning and skinning weights (bone heat, as Blender's automatic weights).

Weights are a scipy CSR matrix (V, 18), rows summing to 1, at most a few non-zeros
per row. LBS blends the joints' rigid transforms per vertex:
``x' = sum_j w_ij (R_j x + T_j)``, one sparse product and one batched 3x3 apply.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from . import skeleton as sk
from .geometry import point_segment_distances


def lbs(rest_vertices: np.ndarray, weights: sp.csr_matrix, rotations: np.ndarray,
        translations: np.ndarray) -> np.ndarray:
    """Skin rest vertices (V, 3) m with per-joint R (18, 3, 3), T (18, 3) -> (V, 3) m."""
    blend = np.concatenate((rotations.reshape(-1, 9), translations), axis=1)  # (18, 12)
    per_vertex = weights @ blend                                              # (V, 12)
    out = np.einsum("vab,vb->va", per_vertex[:, :9].reshape(-1, 3, 3), rest_vertices)
    out += per_vertex[:, 9:]
    return out


def pose_vertices(rest_vertices: np.ndarray, weights: sp.csr_matrix, rest_joints: np.ndarray,
                  pose: sk.Pose) -> np.ndarray:
    """The rest mesh (V, 3) m driven into ``pose`` by LBS -> (V, 3) m."""
    rotations, translations = sk.skinning_transforms(rest_joints, pose)
    return lbs(rest_vertices, weights, rotations, translations)


def limit_influences(weights: np.ndarray | sp.spmatrix, max_influences: int = 4,
                     min_weight: float = 1e-3) -> sp.csr_matrix:
    """Keep each vertex's largest ``max_influences`` weights (dropping those under
    ``min_weight``) and renormalise rows to 1. (V, 18) -> CSR (V, 18)."""
    dense = weights.toarray() if sp.issparse(weights) else np.asarray(weights, dtype=np.float64)
    dense = np.clip(dense, 0.0, None)
    if max_influences < dense.shape[1]:   # exactly the largest k (ties cannot add more)
        drop = np.argpartition(dense, -max_influences, axis=1)[:, :-max_influences]
        np.put_along_axis(dense, drop, 0.0, axis=1)
    dense[dense < min_weight] = 0.0
    rows = dense.sum(axis=1, keepdims=True)
    empty = rows[:, 0] <= 0
    if empty.any():  # a vertex with nothing left keeps its single strongest weight
        best = np.argmax(np.asarray(weights.toarray() if sp.issparse(weights) else weights)[empty], axis=1)
        dense[np.nonzero(empty)[0], best] = 1.0
        rows = dense.sum(axis=1, keepdims=True)
    return sp.csr_matrix(dense / rows)


def cotangent_laplacian(vertices: np.ndarray, faces: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Cotangent stiffness matrix L (V, V), positive semi-definite, and the lumped
    (barycentric) vertex areas (V,) m^2 of a triangle mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = len(v)
    corners = v[f]                                   # (F, 3, 3)
    rows, cols, vals = [], [], []
    for k in range(3):                               # the angle at corner k faces edge (a, b)
        a, b = f[:, (k + 1) % 3], f[:, (k + 2) % 3]
        e1 = corners[:, (k + 1) % 3] - corners[:, k]
        e2 = corners[:, (k + 2) % 3] - corners[:, k]
        cross = np.linalg.norm(np.cross(e1, e2), axis=1)
        cot = np.einsum("ij,ij->i", e1, e2) / np.maximum(cross, 1e-12)
        half = 0.5 * np.clip(cot, -1e3, 1e3)
        rows += [a, b]
        cols += [b, a]
        vals += [-half, -half]
    rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    off = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    lap = off - sp.diags(np.asarray(off.sum(axis=1)).ravel())
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    lumped = np.bincount(f.ravel(), weights=np.repeat(area / 3.0, 3), minlength=n)
    return lap.tocsr(), lumped


def _segment_table(joints: np.ndarray):
    """owners (S,), starts (S, 3), ends (S, 3) of the joints' weight segments."""
    return sk.weight_segments(joints)


def segment_distances(vertices: np.ndarray, joints: np.ndarray,
                      visible: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each vertex to each weight segment, inf where not visible.

    vertices (V, 3) m, joints (18, 3) m, visible (V, S) bool or None. Returns
    distances (V, S) m and owners (S,) (the joint each segment belongs to).
    """
    owners, starts, ends = _segment_table(joints)
    dist = point_segment_distances(np.asarray(vertices, float), starts, ends)
    if visible is not None:
        hidden = ~visible
        none_left = hidden.all(axis=1)
        hidden[none_left] = False                 # a vertex that sees nothing keeps all
        dist = np.where(hidden, np.inf, dist)
    return dist, owners


def joint_distances(vertices: np.ndarray, joints: np.ndarray,
                    visible: np.ndarray | None = None) -> np.ndarray:
    """Distance of each vertex (V, 3) to each joint's body segments -> (V, 18) m
    (inf for a joint none of whose segments the vertex sees, given ``visible`` (V, S))."""
    seg, owners = segment_distances(vertices, joints, visible)
    out = np.full((len(seg), sk.NUM_JOINTS), np.inf)
    for j in range(sk.NUM_JOINTS):
        out[:, j] = seg[:, owners == j].min(axis=1)
    return out


def segment_visibility(vertices: np.ndarray, faces: np.ndarray, joints: np.ndarray,
                       normals: np.ndarray | None = None, inset: float = 0.002) -> np.ndarray:
    """Whether each vertex sees the nearest point of each weight segment through the
    inside of the body (Baran and Popovic's visibility test), e.g. an armpit vertex
    does not see the hand's bone, nor an inner-thigh vertex the other leg's.

    vertices (V, 3) m, faces (F, 3), joints (18, 3) m; the ray starts ``inset`` m
    inside the surface (along -normal). Uses open3d's ray casting. Returns (V, S) bool.
    """
    import open3d as o3d
    from .geometry import vertex_normals

    v = np.asarray(vertices, dtype=np.float64)
    n = vertex_normals(v, faces) if normals is None else normals
    owners, starts, ends = _segment_table(joints)
    d = ends - starts
    length2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    origin = v - inset * n                                             # (V, 3)
    t = np.clip(np.einsum("vsk,sk->vs", origin[:, None, :] - starts[None], d) / length2, 0, 1)
    target = starts[None] + t[..., None] * d[None]                     # (V, S, 3)
    ray = target - origin[:, None, :]
    dist = np.linalg.norm(ray, axis=-1)
    rays = np.concatenate((np.broadcast_to(origin[:, None, :], ray.shape),
                           ray / np.maximum(dist, 1e-12)[..., None]), axis=-1)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)),
                        o3d.core.Tensor(np.asarray(faces, dtype=np.uint32)))
    hit = scene.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6).astype(np.float32)))
    t_hit = hit["t_hit"].numpy().reshape(dist.shape)
    return t_hit >= dist - 1e-4


def bone_heat_weights(vertices: np.ndarray, faces: np.ndarray, joints: np.ndarray,
                      max_influences: int = 4, heat: float = 1.0,
                      visible: np.ndarray | None | str = "auto") -> sp.csr_matrix:
    """Bone-heat skinning weights (Baran and Popovic 2007, Blender's automatic weights).

    Solves ``(L + A H) w_j = A H p_j`` per joint, with L the cotangent stiffness, A the
    lumped vertex areas, H_i = heat / d_i^2 for vertex i's nearest visible segment at
    distance d_i, and p_ij = 1 where that segment is joint j's (shared equally between
    segments within 1% of the nearest, as Blender does). ``visible``: (V, S) bool from
    :func:`segment_visibility`, "auto" to compute it, or None to skip the test.
    vertices (V, 3) m, faces (F, 3), joints (18, 3) m. Returns CSR (V, 18), rows sum to 1,
    at most ``max_influences`` non-zeros per row.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if isinstance(visible, str):
        visible = segment_visibility(vertices, faces, joints)
    dist = joint_distances(vertices, joints, visible)
    nearest = np.argmin(dist, axis=1)
    d_near = np.maximum(dist[np.arange(len(vertices)), nearest], 1e-3)
    close = dist <= d_near[:, None] * 1.01
    lap, area = cotangent_laplacian(vertices, faces)
    h = heat / d_near ** 2
    system = (lap + sp.diags(area * h)).tocsc()
    rhs = (area * h)[:, None] * close / close.sum(axis=1, keepdims=True)
    solved = splu(system).solve(rhs)
    return limit_influences(np.clip(solved, 0.0, 1.0), max_influences)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def joint_contour_weights(vertices: np.ndarray, faces: np.ndarray, joints: np.ndarray,
                          max_influences: int = 4, band: float = 1.0,
                          visible: np.ndarray | None | str = "auto",
                          smooth: float = 0.02) -> sp.csr_matrix:
    """The paper's joint-contour weights (paper 2.2, after its reference [14]).

    Each vertex belongs to its nearest visible bone segment. At each joint the body is
    cut by the joint's contour plane (through the joint, normal along the bisector of
    the bones meeting there); a vertex within ``band`` contour radii of that plane
    blends smoothly (smoothstep of its signed distance) between the bone before and the
    bone after the joint, and is rigid to its bone farther away. Where the nearest bone
    jumps between bones that share no joint (belly to thigh, armpit to upper arm) this
    leaves seams, so the weights are then diffused over ``smooth`` m of surface (one
    implicit step, ``(A + smooth^2 L) w = A w0``; 0 to skip). vertices (V, 3) m,
    faces (F, 3), joints (18, 3) m. Returns CSR (V, 18), rows sum to 1.
    """
    from .geometry import cross_sections

    v = np.asarray(vertices, dtype=np.float64)
    joints = np.asarray(joints, dtype=np.float64)
    if isinstance(visible, str):
        visible = segment_visibility(v, faces, joints)
    seg, owners = segment_distances(v, joints, visible)
    _, starts, ends = _segment_table(joints)
    nearest = np.argmin(seg, axis=1)                       # (V,) segment index
    own = owners[nearest]
    n_v = len(v)
    w = np.zeros((n_v, sk.NUM_JOINTS))
    # contour plane and radius at every non-root joint: between its parent's bone
    # (parent -> j) and its own main bone (j -> first child or tail)
    tails = sk.bone_tails(joints)
    normal = np.zeros((sk.NUM_JOINTS, 3))
    radius = np.full(sk.NUM_JOINTS, np.inf)
    for j in range(1, sk.NUM_JOINTS):
        p = sk.PARENTS[j]
        a = joints[j] - joints[p]
        b = tails[j] - joints[j]
        nrm = a / np.linalg.norm(a) + b / max(np.linalg.norm(b), 1e-9)
        normal[j] = nrm / np.linalg.norm(nrm)
        loops = cross_sections(v, faces, joints[j], normal[j])
        if loops:
            k = int(np.argmin([np.linalg.norm(c.centroid - joints[j]) for c in loops]))
            radius[j] = max(loops[k].radius, 0.01)
        else:
            radius[j] = 0.03
    h = np.ones(n_v)                                       # share of the owner vs its parent
    parent_of = np.array(sk.PARENTS)
    has_parent = parent_of[own] >= 0
    # blend at the owner's own joint (the head of its bone) with the parent's bone
    s_head = np.einsum("vk,vk->v", v - joints[own], normal[own])
    h = np.where(has_parent, _smoothstep(0.5 + s_head / (2 * band * radius[own])), 1.0)
    # blend at the joint at the segment's far end with that joint's bone (child)
    end_joint = np.full(len(starts), -1)
    for s_idx in range(len(starts)):
        match = np.nonzero(np.linalg.norm(joints - ends[s_idx], axis=1) < 1e-9)[0]
        match = [c for c in match if sk.PARENTS[c] == owners[s_idx]]
        if match:
            end_joint[s_idx] = match[0]
    child = end_joint[nearest]
    has_child = child >= 0
    cj = np.where(has_child, child, 0)
    s_tail = np.einsum("vk,vk->v", v - joints[cj], normal[cj])
    t = np.where(has_child, _smoothstep(0.5 + s_tail / (2 * band * radius[cj])), 0.0)
    rows = np.arange(n_v)
    np.add.at(w, (rows, own), h * (1 - t))
    np.add.at(w, (rows[has_parent], parent_of[own][has_parent]), (1 - h)[has_parent])
    np.add.at(w, (rows[has_child], cj[has_child]), (h * t)[has_child])
    if smooth > 0:
        lap, area = cotangent_laplacian(v, faces)
        w = splu((sp.diags(area) + smooth ** 2 * lap).tocsc()).solve(area[:, None] * w)
    return limit_influences(np.clip(w, 0.0, 1.0), max_influences)
