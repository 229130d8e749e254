"""Feet on the floor (``fit --feet``): contact found from the floor plane, the planted
foot held still on it by two-bone IK on the leg.

A foot is in contact while the lowest point of its sole (the rig's own foot
vertices, carried rigidly by the ankle) is within CONTACT_BAND of the floor plane
the cleaning found and its ankle and toe joints are nearly still (CONTACT_SPEED), or
while it has sunk CONTACT_SINK into the floor (the fit lost it). Through a contact
span the foot segment (ankle position and world rotation) is held at one place: the
span's median ankle and mean rotation (laid flat if tilted past LOST_FOOT_TILT_DEG),
with the sole's lowest point on the floor (no sliding, no floating). The leg reaches
it by analytic two-bone IK: the hip where the fit put it, thigh and shin lengths
exact, the knee in the plane it bends in in the fitted pose and within
MAX_KNEE_CHANGE_DEG of its fitted angle (no knee pop; the ankle then stops a mm short
along the leg). The plant blends in before a span and out after it over
BLEND_SECONDS. A sole that dips below the floor outside the spans is lifted onto it;
what the knee limit leaves of a planted sole below the floor lifts the body (at most
MAX_LIFT): no floor penetration. Bone lengths never change; only the legs' rotations
and, by that lift, the root move. Pure numpy, vectorised over frames (the loops run
over the two legs and the spans, never over frames or points).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from . import skeleton as sk

J = sk.JOINT_INDEX
#: (hip, knee, ankle, foot) joint indices of each leg, left then right.
LEGS = ((J["HipLeft"], J["KneeLeft"], J["AnkleLeft"], J["FootLeft"]),
        (J["HipRight"], J["KneeRight"], J["AnkleRight"], J["FootRight"]))
FOOT_NAMES = ("FootLeft", "FootRight")

#: A sole within this height of the floor (m) may be in contact: the sensor's noise on
#: a foot at 2-3 m (Kinect v2, ~1 cm a pixel, averaged over the foot: a few mm), the
#: rig's sole (a reconstruction loses the last 1-2 cm of it to the floor cut) and the
#: fit's ankle error (1-2 cm, more with a reconstructed rig). A swing foot marching
#: clears the floor by 10-30 cm and, at its lowest in walking, by 1-2 cm only while
#: moving fast (minimum toe clearance, Winter 1992): the speed test does the
#: separating. On the calibration videos planted soles sat at 0.9 mm (median) and 16 mm
#: (99th percentile, true rig); see CONTACT_SPEED for the choice.
CONTACT_BAND = 0.05
#: ... and moving slower than this (m/s) at both the ankle and the toe joint, on both
#: sides of the frame. A planted foot does not move, but the cleaned fit's foot joints
#: do: 0.075 m/s median, 0.31 m/s 90th percentile over the truly planted frames (true
#: rig), more with a reconstructed rig; a lifting or landing foot moved faster than
#: 0.62 m/s in 99% of the other frames. Chosen on the six calibration videos fitted
#: with both rigs (bench_feet.py, 12 videos, 1440 foot-frames) over speeds 0.3-0.8 m/s
#: and bands 3, 5, 8 cm: no false contact up to 0.6 m/s (0.7: 0.6% false), recall
#: 0.76 / 0.85 / 0.93 / 0.94 at 0.3 / 0.4 / 0.5 / 0.6 m/s (5 cm; 3 cm: 0.85 at 0.5);
#: 0.5 m/s keeps a step of margin below the first false contact. Leave-one-body-out
#: over all eight bodies (true rig, the same rule on seven) picked 0.5 m/s, 5 cm for
#: every body: precision 1.00, recall 0.93 on the one left out.
CONTACT_SPEED = 0.5
#: A sole this far (m) below the floor stands on it whatever its speed: no foot can
#: be there, so the fit has lost it (a calibration squat's fitted feet sank 2-6 cm
#: through the floor, fast); 1 cm is twice the planted soles' spread below the floor
#: on the calibration videos.
CONTACT_SINK = 0.01
#: A contact shorter than this (s) is noise, not a step (a stance lasts >= 0.3 s even
#: in running, Novacheck 1998); gaps shorter than it between two contacts of one
#: foot are closed (a one-frame speed spike in a stance).
MIN_CONTACT_SECONDS = 0.1
#: The plant blends in before a span and out after it over this time (s): heel
#: strike to foot flat and heel off to toe off each take ~0.1 s of a gait cycle.
BLEND_SECONDS = 0.1
#: The IK changes a planted knee's angle by at most this much (deg) from the fit's;
#: the ankle then stops short of its plant along the leg (for a standing leg: a mm up
#: or down, never sideways). Near full extension a mm of reach swings the knee far
#: (3 mm bends a straight 0.85 m leg 8 deg and moves the knee 35 mm: a "knee pop"), and
#: the hip's 1-2 mm jitter made planted knees jump 10-40 mm/frame^2. Swept on the six
#: calibration videos (true rig, --smooth 5): an extra flexion only of 1.5 deg gave MPJPE
#: 12.04 mm, acceleration error 2.45 mm/frame^2; +-1.5, +-0.5, 0 deg gave 11.82 / 2.10,
#: 11.76 / 2.03, 11.78 / 2.02, sliding 0.94 mm/frame for all.
MAX_KNEE_CHANGE_DEG = 0.5
#: A planted foot whose sole plane tilts more than this (deg) off the floor is a foot
#: the fit lost (a calibration squat's foot pointed 60 deg up, its toe joint 19 cm
#: off) and is laid flat. In stance the foot is flat (heel strike's 20-25 deg fall in
#: the blend, not the span); the rest sole plane is known to ~3 deg only (the rest
#: body's head over its feet, 2.8-3.7 deg off the true vertical on the calibration
#: bodies), too coarse to flatten every planted foot (that moved the ankles by 5-8 mm).
LOST_FOOT_TILT_DEG = 25.0
#: A planted sole the knee limit leaves below the floor lifts the body by this much
#: (m) at most; the limit leaves 1 mm on the noisy true march (tests/test_feet.py);
#: more is a leg the fit lost, and the body must not rise for it (lifting without a
#: cap took the calibration videos' MPJPE from 11.8 to 16.6 mm).
MAX_LIFT = 0.003
#: Vertices whose skinning weight on a leg's ankle and foot bones sums to at least
#: this are its sole candidates (the foot proper, not the shin).
FOOT_WEIGHT = 0.5


@dataclass(frozen=True)
class ContactSpan:
    """One foot planted from frame index ``first`` to ``last`` (inclusive, positions in
    the sequence): ``foot`` a joint name, ``ankle`` (3,) m where the ankle is held."""

    foot: str
    first: int
    last: int
    ankle: np.ndarray

    def to_json(self, frame_numbers=None) -> dict:
        f = (lambda k: int(k)) if frame_numbers is None else (lambda k: int(frame_numbers[k]))
        return {"foot": self.foot, "first_frame": f(self.first), "last_frame": f(self.last),
                "ankle": [round(float(c), 6) for c in self.ankle]}


@dataclass(frozen=True)
class FeetResult:
    """poses: the input poses with the legs planted (None kept); contact (P, 2) bool,
    per frame and foot (left, right); weight (P, 2) in [0, 1], how much of the plant
    each frame got; spans: the contact spans; sole_height (P, 2) m, the lowest sole
    point over the floor before planting (NaN for missing frames)."""

    poses: list
    contact: np.ndarray
    weight: np.ndarray
    spans: tuple
    sole_height: np.ndarray


def batch_fk(rest_joints: np.ndarray, rotations: np.ndarray, translations: np.ndarray):
    """forward_kinematics over P frames: rest (18, 3) m, rotations (P, 18, 3, 3) local,
    translations (P, 3) m -> joints (P, 18, 3) m, world rotations (P, 18, 3, 3)."""
    rest = np.asarray(rest_joints, float)
    world = np.empty_like(rotations)
    joints = np.empty(rotations.shape[:2] + (3,))
    world[:, sk.ROOT] = rotations[:, sk.ROOT]
    joints[:, sk.ROOT] = rest[sk.ROOT] + translations
    for j in range(1, sk.NUM_JOINTS):
        p = sk.PARENTS[j]
        world[:, j] = world[:, p] @ rotations[:, j]
        joints[:, j] = joints[:, p] + world[:, p] @ (rest[j] - rest[p])
    return joints, world


def sole_points(rest_joints: np.ndarray, rest_vertices: np.ndarray, weights) -> list:
    """Per leg, the foot's rest vertices relative to the rest ankle (S, 3) m: vertices
    whose weights on the ankle and foot bones sum to FOOT_WEIGHT or more (the ankle
    joint's own point alone when the rig has none)."""
    w = sp.csr_matrix(weights)
    out = []
    for _, _, ankle, foot in LEGS:
        share = np.asarray(w[:, ankle].todense()).ravel() + np.asarray(w[:, foot].todense()).ravel()
        pts = np.asarray(rest_vertices, float)[share >= FOOT_WEIGHT]
        out.append((pts if len(pts) else np.asarray(rest_joints, float)[[foot]])
                   - rest_joints[ankle])
    return out


def _lowest(sole_rel, rot, ankle, n, d):
    """Lowest height (P,) m over the floor (n . x + d) of a sole (S, 3) carried by
    ankle world rotations (P, 3, 3) and positions (P, 3)."""
    return (np.einsum("sa,pba,b->ps", sole_rel, rot, n).min(axis=1) + ankle @ n + d)


def _runs(mask: np.ndarray):
    """(first, last) index pairs of the True runs of a (P,) bool array."""
    m = np.concatenate([[False], mask, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(m))
    return list(zip(edges[::2], edges[1::2] - 1))


def detect_contact(height: np.ndarray, speed: np.ndarray, fps: float) -> np.ndarray:
    """Contact (P,) bool of one foot from its sole's lowest height (P,) m over the floor
    and its speed (P,) m/s (NaN = no fit): within CONTACT_BAND and slower than
    CONTACT_SPEED (or sunk more than CONTACT_SINK into the floor, at any speed), gaps
    and runs shorter than MIN_CONTACT_SECONDS closed and dropped."""
    ok = np.isfinite(height) & np.isfinite(speed)
    h = np.nan_to_num(height, nan=np.inf)
    c = ok & (h < CONTACT_BAND) & ((np.nan_to_num(speed, nan=np.inf) < CONTACT_SPEED)
                                    | (h < -CONTACT_SINK))
    short = max(int(round(MIN_CONTACT_SECONDS * fps)), 1)
    runs = _runs(c)
    for (a0, a1), (b0, _) in zip(runs[:-1], runs[1:]):
        if b0 - a1 - 1 < short and ok[a1 + 1:b0].all():
            c[a1 + 1:b0] = True
    for a, b in _runs(c):
        if b - a + 1 < short:
            c[a:b + 1] = False
    return c


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotations (N, 3, 3) taking directions a (N, 3) onto b (N, 3)."""
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=1)
    angle = np.arctan2(s, np.einsum("na,na->n", a, b))
    # antiparallel: any axis perpendicular to a
    alt = np.cross(a, np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    axis = np.where((s < 1e-12)[:, None], alt, axis)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return Rotation.from_rotvec(axis * angle[:, None]).as_matrix()


def two_bone_ik(hip, knee, ankle, target, pole_hint=None, min_reach=None, max_reach=None):
    """Analytic two-bone IK: knee positions (N, 3) m putting the ankle on ``target``.

    hip, knee, ankle, target: (N, 3) m; the thigh |knee - hip| and shin |ankle - knee|
    lengths are kept; the knee stays in the plane through hip and target that holds the
    current knee (its bend direction; ``pole_hint`` (N, 3), e.g. the foot's direction,
    where the leg is straight). A target out of reach is moved along the hip-target line
    to full extension (minus 0.1 mm) or to the folded limit, or into [``min_reach``,
    ``max_reach``] (N,) m from the hip where given. Returns (knee, reached target) (N, 3) each."""
    l1 = np.linalg.norm(knee - hip, axis=1)
    l2 = np.linalg.norm(ankle - knee, axis=1)
    d = target - hip
    dist = np.linalg.norm(d, axis=1)
    axis = d / np.maximum(dist, 1e-12)[:, None]
    low = np.abs(l1 - l2) + 1e-4 if min_reach is None else \
        np.maximum(np.abs(l1 - l2) + 1e-4, np.minimum(min_reach, l1 + l2 - 1e-4))
    high = l1 + l2 - 1e-4 if max_reach is None else np.minimum(max_reach, l1 + l2 - 1e-4)
    dist_c = np.clip(dist, low, np.maximum(high, low))
    reached = hip + axis * dist_c[:, None]
    bend = knee - hip
    pole = bend - np.einsum("na,na->n", bend, axis)[:, None] * axis
    if pole_hint is not None:
        alt = pole_hint - np.einsum("na,na->n", pole_hint, axis)[:, None] * axis
        weak = np.linalg.norm(pole, axis=1) < 1e-3 * l1
        pole = np.where(weak[:, None], alt, pole)
    pole /= np.maximum(np.linalg.norm(pole, axis=1), 1e-12)[:, None]
    cos_a = np.clip((l1 ** 2 + dist_c ** 2 - l2 ** 2) / (2 * l1 * dist_c), -1.0, 1.0)
    knee_new = hip + l1[:, None] * (cos_a[:, None] * axis + np.sqrt(1 - cos_a ** 2)[:, None] * pole)
    return knee_new, reached


def _blend_weights(contact: np.ndarray, blend: int):
    """Per frame: the plant's weight (P,) in [0, 1] and the span index it follows (P,)
    (-1: none): 1 in a span, a smoothstep down over ``blend`` frames either side."""
    n = len(contact)
    w = np.zeros(n)
    which = np.full(n, -1)
    for s, (a, b) in enumerate(_runs(contact)):
        k = np.arange(max(a - blend, 0), min(b + blend, n - 1) + 1)
        dist = np.maximum(np.maximum(a - k, k - b), 0)
        x = 1.0 - dist / (blend + 1)
        ws = x * x * (3 - 2 * x)
        better = ws > w[k]
        w[k[better]], which[k[better]] = ws[better], s
    return w, which


def plant_feet(poses: list, rest_joints: np.ndarray, rest_vertices: np.ndarray, weights,
               floor_plane: np.ndarray, fps: float = 30.0) -> FeetResult:
    """Detect each foot's contact with the floor and plant it (module docstring).

    poses: P sk.Pose of consecutive frames (None: a frame with no fit, never in a
    span); rest_joints (18, 3) m, rest_vertices (V, 3) m and weights (V, 18) of the rig;
    floor_plane (4,) n . x + d = 0 with n up, the same camera space as the poses; fps:
    the capture's frame rate. Returns a FeetResult.
    """
    rest = np.asarray(rest_joints, float)
    n_frames = len(poses)
    have = np.array([p is not None for p in poses], bool)
    contact = np.zeros((n_frames, 2), bool)
    weight_out = np.zeros((n_frames, 2))
    sole_h = np.full((n_frames, 2), np.nan)
    if floor_plane is None or not np.isfinite(np.asarray(floor_plane, float)).all() \
            or have.sum() < 2:
        return FeetResult(list(poses), contact, weight_out, (), sole_h)
    n = np.asarray(floor_plane[:3], float)
    n = n / np.linalg.norm(n)
    d = float(floor_plane[3]) / np.linalg.norm(np.asarray(floor_plane[:3], float))
    idx = np.flatnonzero(have)
    rot = np.stack([poses[k].rotations for k in idx]).astype(float)        # (Q, 18, 3, 3)
    trans = np.stack([poses[k].root_translation for k in idx]).astype(float)
    joints, world = batch_fk(rest, rot, trans)
    soles = sole_points(rest, rest_vertices, weights)
    # the rest body's up: from the middle of its feet to its head
    rest_up = rest[J["Head"]] - 0.5 * (rest[J["FootLeft"]] + rest[J["FootRight"]])
    rest_up /= np.linalg.norm(rest_up)
    blend = max(int(round(BLEND_SECONDS * fps)), 1)
    new_rot = rot.copy()
    spans = []
    targets = []                    # per leg: weight (Q,), ankle target (Q, 3), rotation
    for leg, (hip, knee, ankle, foot) in enumerate(LEGS):
        # contact: the sole's lowest point near the floor, ankle and foot nearly still
        h = _lowest(soles[leg], world[:, ankle], joints[:, ankle], n, d)      # (Q,)
        full_h = np.full(n_frames, np.nan)
        full_h[idx] = h
        pos = np.full((n_frames, 2, 3), np.nan)
        pos[idx] = joints[:, [ankle, foot]]
        step = np.linalg.norm(np.diff(pos, axis=0), axis=-1).max(axis=1) * fps   # (P-1,)
        speed = np.full(n_frames, np.nan)        # a stance is still on both sides of a frame
        speed[0], speed[-1] = step[0], step[-1]
        speed[1:-1] = np.fmax(step[:-1], step[1:])
        c = detect_contact(full_h, speed, fps)
        contact[:, leg] = c
        sole_h[:, leg] = full_h
        # the plant of each span: median ankle, mean foot rotation, sole on the floor
        w_full, which_full = _blend_weights(c, blend)
        w_full[~have] = 0.0
        q_of = {k: q for q, k in enumerate(idx)}
        span_pos, span_rot = [], []
        for a, b in _runs(c):
            qs = [q_of[k] for k in range(a, b + 1)]
            r_mean = Rotation.from_matrix(world[qs, ankle]).mean().as_matrix()
            # a planted foot stands flat: one tilted far off its rest sole plane (the rest
            # body stands on its soles) is a foot the fit lost; turn it onto the floor,
            # keeping its heading
            if np.degrees(np.arccos(np.clip((r_mean @ rest_up) @ n, -1, 1))) > LOST_FOOT_TILT_DEG:
                r_mean = _rotation_between((r_mean @ rest_up)[None], n[None])[0] @ r_mean
            p = np.median(joints[qs, ankle], axis=0)
            p = p - _lowest(soles[leg], r_mean[None], p[None], n, d)[0] * n   # sole on floor
            span_pos.append(p)
            span_rot.append(r_mean)
            spans.append(ContactSpan(FOOT_NAMES[leg], int(a), int(b), p))
        w = w_full[idx]
        which = which_full[idx]
        weight_out[idx, leg] = w
        tgt_pos = joints[:, ankle].copy()
        tgt_rot = world[:, ankle].copy()
        moved = w > 0
        if moved.any():
            sp_p = np.stack(span_pos)[which[moved]]
            sp_r = np.stack(span_rot)[which[moved]]
            wm = w[moved]
            tgt_pos[moved] = (1 - wm)[:, None] * tgt_pos[moved] + wm[:, None] * sp_p
            r0 = Rotation.from_matrix(tgt_rot[moved])
            delta = (r0.inv() * Rotation.from_matrix(sp_r)).as_rotvec()
            tgt_rot[moved] = (r0 * Rotation.from_rotvec(delta * wm[:, None])).as_matrix()
        targets.append((w, tgt_pos, tgt_rot))
    new_trans = trans
    for leg, (hip, knee, ankle, foot) in enumerate(LEGS):
        w, tgt_pos, tgt_rot = targets[leg]
        moved = w > 0
        # no penetration anywhere: lift a sole that dips below the floor onto it
        low = _lowest(soles[leg], tgt_rot, tgt_pos, n, d)
        dip = low < 0
        tgt_pos[dip] -= low[dip, None] * n
        change = moved | dip
        if not change.any():
            continue
        q = np.flatnonzero(change)
        H, K, A, F = (joints[q, j] for j in (hip, knee, ankle, foot))
        # a planted knee keeps its fitted angle to MAX_KNEE_CHANGE_DEG (no knee pop)
        l1, l2 = np.linalg.norm(K - H, axis=1), np.linalg.norm(A - K, axis=1)
        inner = np.arccos(np.clip(np.einsum("na,na->n", H - K, A - K) / (l1 * l2), -1, 1))
        change_rad = np.where(moved[q], np.radians(MAX_KNEE_CHANGE_DEG), np.pi)
        reach_at = lambda ang: np.sqrt(l1 ** 2 + l2 ** 2 - 2 * l1 * l2 * np.cos(ang))  # noqa: E731
        knee_new, reached = two_bone_ik(
            H, K, A, tgt_pos[q], pole_hint=F - A,
            min_reach=reach_at(np.clip(inner - change_rad, 0, np.pi)),
            max_reach=reach_at(np.clip(inner + change_rad, 0, np.pi)))
        W_hip, W_knee = world[q, hip], world[q, knee]
        d1 = _rotation_between(K - H, knee_new - H)                       # swing the thigh
        W_hip_new = d1 @ W_hip
        shin = np.einsum("nab,nb->na", d1, A - K)
        d2 = _rotation_between(shin, reached - knee_new)                  # then the shin
        W_knee_new = d2 @ d1 @ W_knee
        parent = world[q, sk.PARENTS[hip]]
        new_rot[q, hip] = np.swapaxes(parent, 1, 2) @ W_hip_new
        new_rot[q, knee] = np.swapaxes(W_hip_new, 1, 2) @ W_knee_new
        new_rot[q, ankle] = np.swapaxes(W_knee_new, 1, 2) @ tgt_rot[q]
    # what the knee limit left below the floor (a planted leg a mm too long for its
    # plant) is taken up by lifting the body that much: no sole under the floor
    if spans:
        j2, w2 = batch_fk(rest, new_rot, new_trans)
        low = np.min([np.where(targets[leg][0] > 0, _lowest(
            soles[leg], w2[:, LEGS[leg][2]], j2[:, LEGS[leg][2]], n, d), np.inf)
            for leg in range(2)], axis=0)
        new_trans = new_trans + np.clip(-low, 0.0, MAX_LIFT)[:, None] * n
    out = list(poses)
    for q, k in enumerate(idx):
        out[k] = sk.Pose(new_rot[q], new_trans[q])
    spans.sort(key=lambda s: (s.first, s.foot))
    return FeetResult(out, contact, weight_out, tuple(spans), sole_h)
