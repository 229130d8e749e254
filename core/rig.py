"""The personalized rig: complete body mesh, 18 rest joints inside it, LBS weights."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import skeleton as sk
from . import skinning


__all__ = ["Rig", "WEIGHT_KINDS", "build_rig", "compute_weights"]


@dataclass(frozen=True)
class Rig:
    """rest_vertices (V, 3) m and faces (F, 3) in the standard pose; rest_joints (18, 3) m;
    weights CSR (V, 18), rows summing to 1. Camera space of turntable frame 0 for a
    reconstructed body, else the mesh's own frame. notes: what the user should know about
    how the rig was built (e.g. a tracker limb that was far off, a joint placed by ratio).
    up, front: (3,) unit vectors in that frame, the subject's head direction and the
    direction the subject faces (None where not known)."""

    rest_vertices: np.ndarray
    faces: np.ndarray
    rest_joints: np.ndarray
    weights: sp.csr_matrix
    notes: tuple[str, ...] = ()
    up: np.ndarray | None = None
    front: np.ndarray | None = None

    def posed_vertices(self, pose: sk.Pose) -> np.ndarray:
        """(V, 3) m: the complete body driven into ``pose``."""
        return skinning.pose_vertices(self.rest_vertices, self.weights, self.rest_joints, pose)


WEIGHT_KINDS = ("bone_heat", "joint_contour")


def compute_weights(vertices: np.ndarray, faces: np.ndarray, joints: np.ndarray,
                    weights: str = "bone_heat", max_influences: int = 4) -> sp.csr_matrix:
    """Skinning weights CSR (V, 18) of a body (V, 3) m / faces (F, 3) for joints (18, 3) m:
    "bone_heat" (default, as Blender's automatic weights) or "joint_contour" (the paper's)."""
    from .errors import DepthPoseError

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if weights not in WEIGHT_KINDS:
        raise DepthPoseError(f"unknown skinning weights {weights!r}; "
                             "use 'bone_heat' or 'joint_contour'")
    visible = skinning.segment_visibility(v, f, joints)
    if weights == "bone_heat":
        return skinning.bone_heat_weights(v, f, joints, max_influences, visible=visible)
    return skinning.joint_contour_weights(v, f, joints, max_influences, visible=visible)


def build_rig(vertices: np.ndarray, faces: np.ndarray, tracker_joints: np.ndarray | None = None,
              weights: str = "bone_heat", max_influences: int = 4,
              up: np.ndarray | None = None, front: np.ndarray | None = None) -> Rig:
    """The subject's rig from the complete body in the standard pose.

    vertices (V, 3) m, faces (F, 3) int (closed, outward); tracker_joints (18, 3) m in
    the same frame (NaN for absent) or None. ``weights``: see :func:`compute_weights`.
    up, front (3,): the subject's head and facing directions in the mesh's frame where
    known (else found from the mesh). Raises DepthPoseError when the mesh is not a
    standing body the embedding can read.
    """
    from .embed import embed_skeleton

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    embedded = embed_skeleton(v, f, tracker_joints, up=up, front=front)
    joints = embedded.joints
    w = compute_weights(v, f, joints, weights, max_influences)
    frame_axes = embedded.frame.axes                  # rows: left, up, forward
    return Rig(rest_vertices=v, faces=f, rest_joints=joints, weights=w, notes=embedded.notes,
               up=frame_axes[1].copy(), front=frame_axes[2].copy())
