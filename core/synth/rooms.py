"""Room presets for synthetic captures (``synth --room NAME``).

Each preset is deterministic for its random generator and returns the static props
(scene.Prop, camera space) of one capture, given the camera and where the
subject turns. World frame as in scene: +x right, +y down, +z forward
(horizontal), camera at the origin, floor y = camera height.

Presets (the subject turns about a vertical axis at world (ax, az); ``r(h)`` is the
radius its body sweeps below height h over the turn):
- ``corridor``: floor, two side walls 0.9-1.6 m either side of the subject, each
  4-15 deg off the optical axis, and a back wall 2.5-4.5 m away turned 12-30 deg.
- ``living``: floor; a back wall (turned +-3-12 deg) holding a door recessed in it
  (panel 4-8 cm behind the wall face, 10-14 cm deep reveals, 7 cm casing 1.5 cm proud)
  0.95-1.15 m to one side of the subject and a curtain (wavy vertical surface, folds
  3-7 cm deep, period 0.12-0.25 m) from 1.75-2.0 m on that side to beyond the image
  border; shelves (an open cabinet with 2-4 boards) against the wall on the other side; a box.
- ``clutter``: floor, back wall; a box (15-30 cm high) and a bag (an ellipsoid) each
  0.2-1 cm from the subject's swept feet (touching them at some turn angle), and a
  chair whose near face is 3-8 cm from the subject's sweep.
- ``two_people``: floor, back wall, a box, and a second person (a synthetic body of
  another seed, coarse mesh, in a mild pose) 0.85-1.5 m from the subject's axis,
  beside or behind, clear of the sweep by 8 cm or more; label ``person``.
- ``random``: a back wall always; side walls, curtain, door, shelves, box, chair, bag,
  clutter at the feet and a second person each drawn with a probability.
Walls are 12 m wide and 2.6 m high, at 2.5-4.5 m (nearer if the sensor's range ends
sooner), so they fill the background.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import LABELS, Camera, Prop, _box_mesh, _merge, box_prop, chair_prop

ROOMS = ("default", "corridor", "living", "clutter", "two_people", "random")
#: Wall height (m): a typical ceiling (2.4-2.7 m).
WALL_HEIGHT = 2.6
#: Half-width of walls (m): beyond any field of view at 4.5 m (Kinect v2's 70 deg).
WALL_HALF = 6.0


@dataclass(frozen=True)
class Stage:
    """Where the subject is: camera, turn axis (world x, z), per-height sweep of its
    rest body (heights (N,) m above the floor, horizontal radius (N,) m), and the far
    limit for walls (m)."""

    camera: Camera
    axis_xz: tuple
    heights: np.ndarray
    radius: np.ndarray
    wall_max: float

    def r(self, h):
        """Radius (m) the body sweeps below height h (m)."""
        sel = self.heights <= h
        return float(self.radius[sel].max()) if sel.any() else 0.0


def make_stage(camera: Camera, body_vertices_cam, axis_cam, wall_max) -> Stage:
    """A :class:`Stage` from the rest body (V, 3) and a point of the turn axis (3,),
    camera space."""
    w = camera.to_world(body_vertices_cam)
    a = camera.to_world(np.asarray(axis_cam)[None])[0]
    h = camera.height - w[:, 1]
    rad = np.hypot(w[:, 0] - a[0], w[:, 2] - a[2])
    return Stage(camera, (float(a[0]), float(a[2])), h, rad, float(wall_max))


# ----------------------------------------------------------------------------------
# Geometry in a wall's own frame: u along the wall (+x when unturned), v up, w toward
# the camera (-z when unturned); x_world = origin + u e_u - v e_y ... see _WallFrame.

class _WallFrame:
    """A vertical wall through world point (x0, z0), its normal turned by yaw (deg)."""

    def __init__(self, cam: Camera, x0, z0, yaw_deg):
        c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
        self.cam = cam
        self.R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        self.o = np.array([x0, cam.height, z0])

    def world(self, uvw):
        """(N, 3) local (u right, v up from the floor, w toward the camera) -> world."""
        uvw = np.asarray(uvw, float)
        local = np.stack([uvw[:, 0], -uvw[:, 1], -uvw[:, 2]], 1)
        return local @ self.R.T + self.o

    def u_of(self, x_world, z_world):
        """Wall coordinate u of the foot of a world point (x, z)."""
        d = np.array([x_world, 0, z_world]) - self.o
        return float(d @ self.R[:, 0])

    def box(self, u, v, w, half, name, label, info=None):
        """A box centred at local (u, v, w) with local half sizes (hu, hv, hw)."""
        V, F = _box_mesh(np.zeros(3), np.asarray(half, float), 0.0)
        V = self.world(V * np.array([1, -1, -1]) + np.array([u, v, w]))
        return V, F


def _quad(a, b, c, d):
    return np.array([a, b, c, d], float), np.array([[0, 2, 1], [0, 3, 2]])


def _two_sided(V, F):
    """Faces both ways (thin sheets are seen from either side)."""
    return V, np.concatenate([F, F[:, ::-1]])


def _prop(cam, name, label, V, F, info=None):
    return Prop(name, cam.to_camera(V), np.asarray(F, np.int64), LABELS[label], info or {})


def floor_prop(cam: Camera, far=8.0):
    h = cam.height
    V, F = _quad([-WALL_HALF, h, -0.5], [WALL_HALF, h, -0.5], [WALL_HALF, h, far],
                 [-WALL_HALF, h, far])
    return _prop(cam, "floor", "floor", V, F)


def flat_wall(frame: _WallFrame, u0=-WALL_HALF, u1=WALL_HALF, name="wall", holes=()):
    """The wall face w = 0 from u0 to u1, floor to WALL_HEIGHT, minus rectangular
    ``holes`` ((ua, ub, vb, vt), ...) which must not overlap; two-sided."""
    parts = []
    edges = sorted([u0, u1] + [x for hole in holes for x in hole[:2]])
    for a, b in zip(edges[:-1], edges[1:]):
        if b - a < 1e-6:
            continue
        inside = [hole for hole in holes if hole[0] <= a and b <= hole[1]]
        spans = [(0.0, WALL_HEIGHT)]
        for hole in inside:
            spans = [(0.0, hole[2]), (hole[3], WALL_HEIGHT)]
        for v0, v1 in spans:
            if v1 - v0 > 1e-6:
                v0 = v0 - 0.05 if v0 == 0.0 else v0           # into the floor: no slit
                parts.append(_quad([a, v0, 0], [b, v0, 0], [b, v1, 0], [a, v1, 0]))
    V, F = _merge([(frame.world(v), f) for v, f in parts])
    return V, np.concatenate([F, F[:, ::-1]])


def curtain(frame: _WallFrame, u0, u1, rng):
    """A curtain hanging in front of the wall from u0 to u1: folds (w varies as a sum
    of two sines of u), from 1 cm above the floor to 2.45 m; two-sided grid mesh."""
    depth = float(rng.uniform(0.03, 0.07))
    period = float(rng.uniform(0.12, 0.25))
    ph = rng.uniform(0, 2 * np.pi, 2)
    gap = float(rng.uniform(0.06, 0.12))                 # rod distance from the wall
    nu = int(np.ceil(abs(u1 - u0) / 0.02)) + 1
    u = np.linspace(u0, u1, nu)
    v = np.linspace(0.01, 2.45, 40)
    w = gap + depth * 0.5 * (1 + 0.7 * np.sin(2 * np.pi * u / period + ph[0])
                             + 0.3 * np.sin(2 * np.pi * u / (2.7 * period) + ph[1]))
    U, Vv = np.meshgrid(u, v, indexing="ij")
    Wg = np.broadcast_to(w[:, None], U.shape)
    P = frame.world(np.stack([U.ravel(), Vv.ravel(), Wg.ravel()], 1))
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(len(v) - 1), indexing="ij")
    a = (i * len(v) + j).ravel()
    F = np.concatenate([np.stack([a, a + 1, a + len(v)], 1),
                        np.stack([a + 1, a + len(v) + 1, a + len(v)], 1)])
    V, F = _two_sided(P, F)
    return V, F, dict(fold_depth_m=round(depth, 4), fold_period_m=round(period, 4),
                      u=[round(float(u0), 4), round(float(u1), 4)])


def door(frame: _WallFrame, uc, rng):
    """Door of width 0.8-0.9 m and height 2.0-2.1 m centred at u = uc: (hole, meshes
    [(V, F, label)], info). The panel is recessed behind the wall face, the opening has
    reveals (wall label) and a casing proud of the wall (door_frame label)."""
    wd, ht = float(rng.uniform(0.8, 0.9)), float(rng.uniform(2.0, 2.1))
    reveal = float(rng.uniform(0.10, 0.14))
    recess = float(rng.uniform(0.04, 0.08))
    ua, ub = uc - wd / 2, uc + wd / 2
    meshes = []
    V, F = _quad([ua, 0, -recess], [ub, 0, -recess], [ub, ht, -recess], [ua, ht, -recess])
    meshes.append((frame.world(V), F, "door"))
    for uu in (ua, ub):                                   # side reveals
        V, F = _quad([uu, 0, 0], [uu, 0, -reveal], [uu, ht, -reveal], [uu, ht, 0])
        meshes.append((frame.world(V), np.concatenate([F, F[:, ::-1]]), "wall"))
    V, F = _quad([ua, ht, 0], [ub, ht, 0], [ub, ht, -reveal], [ua, ht, -reveal])
    meshes.append((frame.world(V), np.concatenate([F, F[:, ::-1]]), "wall"))
    cw, proud = 0.07, 0.015                               # casing width, depth (m)
    for u in (ua - cw / 2, ub + cw / 2):
        jamb = (cw / 2, ht / 2 + cw / 4, proud / 2)
        meshes.append((*frame.box(u, ht / 2 + cw / 4, proud / 2, jamb, "", ""), "door_frame"))
    meshes.append((*frame.box(uc, ht + cw / 2, proud / 2, (wd / 2 + cw, cw / 2, proud / 2), "", ""),
                   "door_frame"))
    info = dict(width_m=round(wd, 4), height_m=round(ht, 4), recess_m=round(recess, 4),
                u=round(uc, 4))
    return (ua, ub, -1.0, ht), meshes, info


def shelves(frame: _WallFrame, uc, rng):
    """An open cabinet against the wall centred at u = uc: sides, top, back, 2-4 boards."""
    wd, ht, dp = rng.uniform(0.7, 1.2), rng.uniform(0.9, 1.8), rng.uniform(0.3, 0.4)
    t = 0.02
    parts = [frame.box(uc - wd / 2 + t / 2, ht / 2, dp / 2, (t / 2, ht / 2, dp / 2), "", ""),
             frame.box(uc + wd / 2 - t / 2, ht / 2, dp / 2, (t / 2, ht / 2, dp / 2), "", ""),
             frame.box(uc, ht / 2, t / 2, (wd / 2, ht / 2, t / 2), "", ""),
             frame.box(uc, ht - t / 2, dp / 2, (wd / 2, t / 2, dp / 2), "", "")]
    n = int(rng.integers(2, 5))
    for k in range(n):
        v = 0.05 + (ht - 0.1) * k / n
        parts.append(frame.box(uc, v, dp / 2, (wd / 2 - t, t / 2, dp / 2), "", ""))
    V, F = _merge(parts)
    centre = frame.world(np.array([[uc, ht / 2, dp / 2]]))[0]
    yaw = float(np.degrees(np.arctan2(frame.R[0, 2], frame.R[0, 0])))
    return V, F, dict(width_m=round(float(wd), 4), height_m=round(float(ht), 4),
                      depth_m=round(float(dp), 4), boards=n, yaw_deg=yaw,
                      bounds_centre=centre.tolist(), bounds_half=[wd / 2, ht / 2, dp / 2])


def bag(cam: Camera, centre_xz, half, yaw_deg):
    """A soft bag: an ellipsoid with half axes (a, b, c) m resting on the floor."""
    n_lat, n_lon = 12, 20
    th = np.linspace(0, np.pi, n_lat + 1)
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    T, Pp = np.meshgrid(th, ph, indexing="ij")
    S = np.stack([np.sin(T) * np.cos(Pp), np.cos(T), np.sin(T) * np.sin(Pp)], -1).reshape(-1, 3)
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    centre = np.array([centre_xz[0], cam.height - half[1], centre_xz[1]])
    V = (S * np.asarray(half)) @ R.T + centre
    F = []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b = i * n_lon + j, i * n_lon + (j + 1) % n_lon
            F += [[a, b, a + n_lon], [b, b + n_lon, a + n_lon]]
    F = np.array(F)
    info = dict(half=[float(x) for x in half], yaw_deg=float(yaw_deg),
                bounds_centre=centre.tolist(), bounds_half=[float(x) for x in half])
    return _prop(cam, "bag", "bag", V, F, info)


def _dir(theta_deg):
    """Horizontal unit (x, z) at angle theta from +z (away from the camera) toward +x."""
    t = np.radians(theta_deg)
    return np.array([np.sin(t), np.cos(t)])


def touching_box(stage: Stage, theta, rng, gap):
    """A low box whose face toward the axis is ``gap`` m beyond the feet's sweep."""
    cam = stage.camera
    size = rng.uniform([0.25, 0.15, 0.25], [0.45, 0.30, 0.40])
    r = stage.r(size[1]) + gap + size[2] / 2
    c = np.asarray(stage.axis_xz) + r * _dir(theta)
    p = box_prop(cam, c, size, float(theta))
    return p, r - size[2] / 2


def touching_bag(stage: Stage, theta, rng, gap):
    half = rng.uniform([0.14, 0.10, 0.09], [0.22, 0.16, 0.13])
    r = stage.r(2 * half[1]) + gap + half[2]
    c = np.asarray(stage.axis_xz) + r * _dir(theta)
    return bag(stage.camera, c, half, float(theta))


def near_chair(stage: Stage, theta, gap):
    """A chair (scene.chair_prop) facing the axis, its near face ``gap`` m from the sweep."""
    width = 0.44
    r = stage.r(0.95) + gap + width / 2
    c = np.asarray(stage.axis_xz) + r * _dir(theta)
    # chair_prop's backrest is at local -z; yaw so the seat front faces the axis
    return chair_prop(stage.camera, c, float(theta) + 180.0)


def _back_wall(stage: Stage, rng, yaw_range, min_gap=0.5):
    """A wall frame behind the subject: distance 2.5-4.5 m along the axis line."""
    az = stage.axis_xz[1]
    lo = max(2.5, az + stage.r(3.0) + min_gap)      # the wall's far edge may pass the range
    hi = max(lo, min(4.5, stage.wall_max))
    dist = float(rng.uniform(lo, hi))
    yaw = float(rng.uniform(*yaw_range)) * (1 if rng.random() < 0.5 else -1)
    return _WallFrame(stage.camera, stage.axis_xz[0], dist, yaw), dist, yaw


def _side_wall(stage: Stage, side, rng):
    """A wall along the corridor on ``side`` (+1 right, -1 left), 0.9-1.6 m from the axis
    (and 0.3 m or more beyond the sweep, half the stature + 0.25 m or more), 4-15 deg
    off the optical axis."""
    ax, az = stage.axis_xz
    # clear of the sweep, and of arms spread in a pose frame (arm span ~ stature)
    lo = max(0.9, stage.r(3.0) + 0.3, 0.5 * float(stage.heights.max()) + 0.25)
    off = float(rng.uniform(lo, max(lo, 1.6)))
    ang = float(rng.uniform(4, 15)) * (1 if rng.random() < 0.5 else -1)
    # a wall frame whose u runs along the corridor: yaw so e_u is the corridor direction
    yaw = 90.0 * side + ang
    return _WallFrame(stage.camera, ax + side * off, az, yaw), off, ang


def second_person(stage: Stage, rng, seed):
    """Another synthetic person beside or behind the subject, clear of its sweep."""
    from . import body as sb
    from .poses import build_pose
    from .. import skeleton as sk

    cam = stage.camera
    params = sb.BodyParams.sample(np.random.default_rng([int(seed), 77]))
    body = sb.make_body(params, voxel=0.012, target_vertices=6000)
    local = build_pose("arm_raise" if rng.random() < 0.3 else "forward_reach", body.joints, rng,
                       float(rng.uniform(0.1, 0.4)))
    verts = sb.linear_blend_skin(body.vertices, body.weights, body.joints,
                                 sk.Pose(local, np.zeros(3)))
    A = cam.R_cw.T @ sb.BODY_TO_CAMERA                       # body -> camera, facing it
    reach = stage.r(3.0)
    for _ in range(50):
        dist = float(rng.uniform(0.85, 1.5))
        theta = float(rng.uniform(35, 100)) * (1 if rng.random() < 0.5 else -1)
        yaw = float(rng.uniform(-40, 40))
        c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
        Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        xz = np.asarray(stage.axis_xz) + dist * _dir(theta)
        V = verts @ Ry.T
        lift = V[:, 1].min()
        world = (V - [0, lift, 0]) @ (cam.R_cw @ A).T + np.array([xz[0], cam.height, xz[1]])
        rad = np.hypot(world[:, 0] - stage.axis_xz[0], world[:, 2] - stage.axis_xz[1])
        if rad.min() > reach + 0.08:
            break
    lo, hi = world.min(0), world.max(0)
    info = dict(height_m=params.height, build=params.build, sex=params.sex,
                distance_m=round(dist, 4), angle_deg=round(theta, 3), facing_yaw_deg=round(yaw, 3),
                bounds_centre=((lo + hi) / 2).tolist(), bounds_half=((hi - lo) / 2).tolist(),
                yaw_deg=0.0)                              # the bounds are world-aligned
    return _prop(cam, "person", "person", world, body.faces, info)


def build_room(name: str, stage: Stage, rng, seed: int, intr) -> list:
    """The props (floor first) of room ``name`` for this stage; see the module docstring."""
    cam = stage.camera
    props = [floor_prop(cam)]
    if name == "random":
        pick = lambda p: bool(rng.random() < p)  # noqa: E731
        flags = dict(side_left=pick(0.4), side_right=pick(0.4), curtain=pick(0.5),
                     door=pick(0.5), shelves=pick(0.5), box=pick(0.5), chair=pick(0.4),
                     clutter=pick(0.3), person=pick(0.3))
        yaw_range = (0.0, 30.0)
    else:
        flags = dict(corridor=dict(side_left=True, side_right=True),
                     living=dict(curtain=True, door=True, shelves=True, box=True),
                     clutter=dict(clutter=True, chair_near=True),
                     two_people=dict(person=True, box=True))[name]
        yaw_range = {"corridor": (12.0, 30.0), "living": (3.0, 12.0)}.get(name, (0.0, 8.0))
    back, dist, yaw = _back_wall(stage, rng, yaw_range)
    ub = back.u_of(*stage.axis_xz)                    # the subject's place along the wall
    side = 1.0 if rng.random() < 0.5 else -1.0
    holes, extra = [], []
    info = dict(distance=dist, yaw_deg=yaw)
    if flags.get("door"):
        uc = ub + side * float(rng.uniform(0.95, 1.15))
        hole, meshes, dinfo = door(back, uc, rng)
        holes.append(hole)
        for V, F, lab in meshes:
            extra.append(_prop(cam, "door" if lab == "door" else "door_frame" if lab == "door_frame"
                               else "door_reveal", lab, V, F, dinfo if lab == "door" else {}))
    if flags.get("curtain"):
        start = ub + side * float(rng.uniform(1.75, 2.0))
        V, F, cinfo = curtain(back, start, ub + side * (WALL_HALF - 0.5), rng)
        extra.append(_prop(cam, "curtain", "curtain", V, F, cinfo))
    if flags.get("shelves"):
        uc = ub - side * float(rng.uniform(1.0, 1.5))
        V, F, sinfo = shelves(back, uc, rng)
        extra.append(_prop(cam, "shelf", "shelf", V, F, sinfo))
    V, F = flat_wall(back, holes=holes)
    props.append(_prop(cam, "wall", "wall", V, F, info))
    for key, sgn in (("side_left", -1), ("side_right", 1)):
        if flags.get(key):
            fr, off, ang = _side_wall(stage, sgn, rng)
            V, F = flat_wall(fr)
            props.append(_prop(cam, "wall", "wall", V, F, dict(offset_m=round(off, 4),
                                                               angle_deg=round(ang, 3))))
    props += extra
    ax, az = stage.axis_xz
    if flags.get("box"):
        theta = -side * float(rng.uniform(55, 80))
        r = stage.r(0.6) + float(rng.uniform(0.4, 0.8))
        c = np.array([ax, az]) + r * _dir(theta)
        props.append(box_prop(cam, c, rng.uniform([0.35, 0.3, 0.35], [0.55, 0.55, 0.5]),
                              float(rng.uniform(-30, 30))))
    if flags.get("chair"):
        theta = side * float(rng.uniform(60, 100))
        r = stage.r(0.95) + float(rng.uniform(0.3, 0.7)) + 0.22
        props.append(chair_prop(cam, np.array([ax, az]) + r * _dir(theta),
                                float(rng.uniform(-40, 40))))
    if flags.get("clutter"):
        b, _ = touching_box(stage, side * float(rng.uniform(75, 105)), rng,
                            float(rng.uniform(0.002, 0.01)))
        props.append(b)
        props.append(touching_bag(stage, -side * float(rng.uniform(125, 155)), rng,
                                  float(rng.uniform(0.002, 0.01))))
    if flags.get("chair_near"):
        props.append(near_chair(stage, -side * float(rng.uniform(35, 60)),   # clear of the bag
                                float(rng.uniform(0.03, 0.08))))
    if flags.get("person"):
        props.append(second_person(stage, rng, seed))
    return props
