"""Bodies of the body library (``/work/shared/bodies/*.npz`` format) as synthetic subjects.

A library file holds ``faces`` (F, 3) int32, ``vertices`` (P, V, 3) m, ``joints``
(P, 18, 3) m in CAPTURE_FORMAT.md order, ``joint_names``, ``pose_names`` (pose 0
``standard``, the turntable A-pose); its frame is z up, floor z = 0, the subject faces
-y, +x is the subject's left. :func:`load_library_body` turns it into the generator's
body frame (body: +x left, +y up, +z forward, feet on y = 0, centred on the
HipCenter's vertical) as a :class:`synth_body.Body` of pose 0 plus the other poses.

What the library does not have, and how we make it:
- skinning weights: the generator's own inverse-distance weights
  (:func:`synth_body.skinning_weights`) on the library's true joints. They only carry
  the turntable's mild sway (about 1 degree at the arms and head), so the turntable
  mesh is the library's standard pose with an 18-bone LBS of at most that; the pose
  frames are the library's own meshes (anny's 163-bone skinning), untouched.
- the tracker's landmarks (HandTip, Hand, Thumb): from the hand's vertices (those
  beyond the wrist along the forearm, within 25 cm): HandTip the mean of the 1% farthest
  along the forearm, Hand 42% of the way from the wrist to it (as synth_body places
  it), Thumb the hand vertex farthest forward within 4-12 cm of the wrist (the A-pose
  palms face the thighs, thumbs forward).
- per-bone rotations of a pose frame (for the tracker model's biases and landmarks):
  the rotation best mapping the rest vertices of each bone's segment (largest weight)
  onto the posed ones (Kabsch), which the shared topology makes exact correspondences.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import skeleton as sk
from ..errors import DepthPoseError
from .body import Body, BodyParams, skinning_weights

J = sk.JOINT_INDEX
_KEYS = ("faces", "vertices", "joints", "joint_names", "pose_names")
#: Hand region: vertices beyond the wrist along the forearm and within this of it (m);
#: an adult hand is 17-21 cm long (anthropometric tables), so 25 cm holds it all.
HAND_RADIUS = 0.25
#: Thumb tip search shell around the wrist (m): the thumb tip of an adult lies
#: 8-11 cm from the wrist joint centre.
THUMB_SHELL = (0.04, 0.12)


@dataclass(frozen=True)
class LibraryBody:
    """A library body in the generator's body frame (m).

    body: pose 0 as a synth_body.Body (weights and landmarks made as the module says);
    pose_vertices (P-1, V, 3), pose_joints (P-1, 18, 3), pose_names (P-1,): the other
    poses, each lifted so its lowest vertex is on the floor; name: the file stem.
    """

    name: str
    path: Path
    body: Body
    pose_vertices: np.ndarray
    pose_joints: np.ndarray
    pose_names: tuple


def _to_body_frame(X):
    """Library (x, y, z) -> body frame (x, z, -y), any shape (..., 3)."""
    X = np.asarray(X, np.float64)
    return np.stack([X[..., 0], X[..., 2], -X[..., 1]], -1)


def _hand_landmarks(V, joints):
    """HandTip/Hand/Thumb Left/Right (3,) from the rest vertices V (V, 3), body frame."""
    out = {}
    fwd = np.array([0.0, 0.0, 1.0])
    for side in ("Left", "Right"):
        wr, el = joints[J["Wrist" + side]], joints[J["Elbow" + side]]
        along = (wr - el) / np.linalg.norm(wr - el)
        rel = V - wr
        dist = np.linalg.norm(rel, axis=1)
        s = rel @ along
        hand = (s > 0) & (dist < HAND_RADIUS)
        if hand.sum() < 20:
            raise DepthPoseError("library body: no hand vertices beyond a wrist; is the "
                                 "standard pose (pose 0) an A-pose with the hands free?")
        sh = s[hand]
        tip = V[hand][sh >= np.quantile(sh, 0.99)].mean(0)
        out["HandTip" + side] = tip
        out["Hand" + side] = wr + 0.42 * (tip - wr)
        shell = hand & (dist > THUMB_SHELL[0]) & (dist < THUMB_SHELL[1])
        out["Thumb" + side] = V[shell][np.argmax(rel[shell] @ fwd)]
    return out


def load_library_body(path) -> LibraryBody:
    """Read a library ``.npz`` (module docstring). Errors name the file and the fix."""
    path = Path(path)
    if not path.is_file():
        raise DepthPoseError(f"{path}: not found; pass a body file of the library format "
                             "(faces, vertices, joints, joint_names, pose_names)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _KEYS if k not in z.files]
            if missing:
                raise DepthPoseError(f"{path}: missing {', '.join(missing)}; a library body "
                                     f"holds {', '.join(_KEYS)}")
            F = np.asarray(z["faces"], np.int32)
            V = np.asarray(z["vertices"], np.float64)
            Jt = np.asarray(z["joints"], np.float64)
            names = [str(n) for n in z["joint_names"]]
            poses = [str(n) for n in z["pose_names"]]
    except (OSError, ValueError) as e:
        raise DepthPoseError(f"{path}: not a readable .npz ({e})") from e
    P = V.shape[0] if V.ndim == 3 else 0
    if V.ndim != 3 or V.shape[2] != 3 or Jt.shape != (P, sk.NUM_JOINTS, 3) or len(poses) != P \
            or F.ndim != 2 or F.shape[1] != 3 or F.min() < 0 or F.max() >= V.shape[1]:
        raise DepthPoseError(f"{path}: expected vertices (P, V, 3), joints (P, 18, 3), "
                             f"P pose names and faces (F, 3) indexing V; got vertices "
                             f"{V.shape}, joints {Jt.shape}, {len(poses)} names, faces {F.shape}")
    if names != list(sk.JOINT_NAMES):
        raise DepthPoseError(f"{path}: joint_names must be {list(sk.JOINT_NAMES)} in that order")
    if poses[0] != "standard" or P < 2:
        raise DepthPoseError(f"{path}: pose 0 must be 'standard' and at least one other pose "
                             f"must follow; got {poses}")
    Vb, Jb = _to_body_frame(V), _to_body_frame(Jt)
    lift = Vb[:, :, 1].min(axis=1)                       # each pose's lowest point -> floor
    centre = np.array([Jb[0, J["HipCenter"], 0], 0.0, Jb[0, J["HipCenter"], 2]])
    Vb = Vb - centre - lift[:, None, None] * np.array([0, 1.0, 0])
    Jb = Jb - centre - lift[:, None, None] * np.array([0, 1.0, 0])
    V0, J0 = Vb[0], Jb[0]
    landmarks = _hand_landmarks(V0, J0)
    weights = skinning_weights(V0, J0, landmarks)
    bind = {n: J["Wrist" + n[len(p):]] for n in landmarks for p in ("HandTip", "Hand", "Thumb")
            if n.startswith(p) and n[len(p):] in ("Left", "Right")}
    height = float(V0[:, 1].max())
    params = BodyParams(height=round(height, 4), build=None, sex=None, arm_angle_deg=None)
    body = Body(params=params, vertices=V0, faces=F, joints=J0, weights=weights,
                landmarks=landmarks, landmark_joint=bind)
    return LibraryBody(name=path.stem, path=path, body=body, pose_vertices=Vb[1:],
                       pose_joints=Jb[1:], pose_names=tuple(poses[1:]))


def segment_rotations(rest_vertices, posed_vertices, weights, min_weight=0.5):
    """(18, 3, 3) world rotation of each bone's segment, rest -> posed (Kabsch).

    rest_vertices, posed_vertices (V, 3) with the same topology, weights (V, 18): the
    vertices whose largest weight is the joint's (and over ``min_weight``) form its
    segment. A joint with fewer than 10 such vertices takes its parent's rotation.
    """
    W = np.asarray(weights)
    owner = np.argmax(W, axis=1)
    strong = W[np.arange(len(W)), owner] >= min_weight
    out = np.tile(np.eye(3), (sk.NUM_JOINTS, 1, 1))
    have = np.zeros(sk.NUM_JOINTS, bool)
    for j in range(sk.NUM_JOINTS):
        sel = strong & (owner == j)
        if sel.sum() < 10:
            continue
        a = rest_vertices[sel] - rest_vertices[sel].mean(0)
        b = posed_vertices[sel] - posed_vertices[sel].mean(0)
        u, _, vt = np.linalg.svd(a.T @ b)
        d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
        out[j] = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
        have[j] = True
    for j in range(sk.NUM_JOINTS):                      # parents come first in JOINT_NAMES
        if not have[j] and sk.PARENTS[j] >= 0:
            out[j] = out[sk.PARENTS[j]]
    return out
