"""Frame cleaning on small hand-made depth frames with known geometry.

The scene (camera space, OpenCV axes, metres): a floor 1 m below the camera, a wall
4 m ahead, a box (a chair stand-in) on the floor, and a "person": a vertical cylinder
of radius 0.17 m with a sphere for a head, standing on the floor 2.5 m ahead.
Depth is ray-cast analytically per pixel, then noise, dropouts and mixed pixels are
added as a Kinect would.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from depth_pose.core import clean as C
from depth_pose.core.capture import KINECT_V2 as K
from depth_pose.core.errors import DepthPoseError

FLOOR_Y = 1.0
WALL_Z = 4.0
RADIUS = 0.17
PERSON = (0.0, 2.5)               # (x, z) of the cylinder axis
HEAD_Y, HEAD_R = FLOOR_Y - 1.53, 0.11
BOX = (np.array([0.6, FLOOR_Y - 0.5, 2.2]), np.array([1.0, FLOOR_Y, 2.6]))


def _quad_near(a, b, c):
    disc = b * b - 4 * a * c
    ok = disc >= 0
    z = (-b - np.sqrt(np.where(ok, disc, 0))) / (2 * a)
    return np.where(ok & (z > 0), z, np.inf)


def render(person=PERSON, box=BOX, person_on=True, legs_gap=False):
    """Noise-free depth (H, W) m and the person's true pixel mask."""
    r = K.pixel_rays()
    x, y = r[..., 0], r[..., 1]
    floor = np.where(y > 1e-6, FLOOR_Y / np.where(y > 1e-6, y, 1), np.inf)
    z = np.minimum(floor, WALL_Z)
    zp = np.full(x.shape, np.inf)
    if person_on:
        cx, cz = person
        parts = [(cx - 0.1, 0.08), (cx + 0.1, 0.08)] if legs_gap else [(cx, RADIUS)]
        for px, rad in parts:
            zc = _quad_near(x * x + 1, -2 * (x * px + cz), px * px + cz * cz - rad ** 2)
            zp = np.minimum(zp, np.where((y * zc > FLOOR_Y - 1.45) & (y * zc < FLOOR_Y), zc, np.inf))
        a = x * x + y * y + 1
        b = -2 * (x * cx + y * HEAD_Y + cz)
        zp = np.minimum(zp, _quad_near(a, b, cx * cx + HEAD_Y ** 2 + cz * cz - HEAD_R ** 2))
    if box is not None:
        lo, hi = box
        d = np.stack([x, y, np.ones_like(x)], -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = lo / d, hi / d
        tn = np.nanmax(np.minimum(t1, t2), -1)
        tf = np.nanmin(np.maximum(t1, t2), -1)
        z = np.minimum(z, np.where((tn <= tf) & (tn > 0), tn, np.inf))
    person_mask = zp < z
    z = np.minimum(z, zp)
    return np.where(np.isfinite(z), z, 0).astype(np.float32), person_mask


def kinect_like(depth, seed=0, sigma=(0.0006, 0.00025), dropout=0.005, mixed=0.5):
    """Axial noise a + b z^2 (Kinect v2: 2 mm at 2.5 m), dropouts, and mixed pixels
    at depth edges."""
    rng = np.random.default_rng(seed)
    d = depth + rng.normal(size=depth.shape) * (sigma[0] + sigma[1] * depth ** 2)
    left = np.roll(depth, 1, axis=1)
    edge = (np.abs(depth - left) > 0.1) & (rng.random(depth.shape) < mixed)
    a = rng.random(depth.shape)
    d = np.where(edge, a * depth + (1 - a) * left, d)
    d[rng.random(depth.shape) < dropout] = 0
    return np.where(depth > 0, d, 0).astype(np.float32)


@pytest.fixture(scope="module")
def scene():
    clean, truth = render()
    noisy = kinect_like(clean)
    background = C.fit_background([noisy], K)
    return clean, noisy, truth, background


def test_background_finds_floor_and_wall(scene):
    _, _, _, bg = scene
    assert bg.floor is not None
    floor = bg.floor_plane
    assert np.degrees(np.arccos(floor[:3] @ [0, -1, 0])) < 1.0
    assert abs(floor[3] - FLOOR_Y) < 0.01
    walls = [p for k, p in enumerate(bg.planes) if k != bg.floor]
    assert walls and min(abs(p[3] - WALL_Z) for p in walls) < 0.03
    # the person's flank or the box top is never taken for a wall
    assert all(p[3] > 3.5 for p in walls)
    # the noise found from the frame, at the person's depth (0.6 + 0.25 z^2 mm simulated)
    truth = 0.0006 + 0.00025 * PERSON[1] ** 2
    assert 0.7 * truth < bg.noise.sigma(PERSON[1]) < 1.4 * truth, bg.noise


def test_person_is_kept_and_the_box_is_not(scene):
    _, noisy, truth, bg = scene
    cf = C.clean_frame(noisy, K, bg)
    keep = cf.mask
    precision = (keep & truth).sum() / keep.sum()
    recall = (keep & truth).sum() / truth.sum()
    assert precision > 0.99, precision            # no box, wall, floor or flying pixels
    assert recall > 0.93, recall                  # minus the soles cut with the floor
    # points lie on the cylinder (radial error) or the head sphere
    p = cf.points
    radial = np.hypot(p[:, 0] - PERSON[0], p[:, 2] - PERSON[1]) - RADIUS
    head = np.linalg.norm(p - [PERSON[0], HEAD_Y, PERSON[1]], axis=1) - HEAD_R
    err = np.minimum(np.abs(radial), np.abs(head))
    assert np.median(err) < 0.005 and np.percentile(err, 99) < 0.03
    # nothing of the floor: the lowest points are above the cut
    assert p[:, 1].max() < FLOOR_Y - 0.01


def test_person_chosen_over_a_larger_nearer_object():
    big_box = (np.array([0.4, FLOOR_Y - 0.8, 1.6]), np.array([1.2, FLOOR_Y, 2.0]))
    clean, truth = render(box=big_box)
    noisy = kinect_like(clean, seed=1)
    bg = C.fit_background([noisy], K)
    cf = C.clean_frame(noisy, K, bg)
    assert (cf.mask & truth).sum() / cf.mask.sum() > 0.99


def test_no_person_raises(scene):
    _, _, _, bg = scene
    empty, _ = render(person_on=False, box=None)
    with pytest.raises(C.NoPersonError, match="no person"):
        C.clean_frame(kinect_like(empty), K, bg)
    assert issubclass(C.NoPersonError, DepthPoseError)
    with pytest.raises(C.NoPersonError):
        C.clean_frame(np.zeros((K.height, K.width), np.float32), K, bg)


def test_triangles_do_not_cross_depth_jumps(scene):
    _, noisy, _, bg = scene
    cf = C.clean_frame(noisy, K, bg)
    tri = cf.points[cf.triangles]                                  # (T, 3, 3)
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)
    assert len(cf.triangles) > 1.5 * len(cf.points)
    # pixel footprint at 2.5 m is 7 mm; a mixed-pixel bridge would be 10+ cm long
    assert edges.max() < 0.06
    # counter-clockwise seen from the camera: normals point back toward it
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (np.einsum("ij,ij->i", n, tri.mean(axis=1)) < 0).mean() > 0.99


def test_normals_face_the_camera_and_fit_the_cylinder(scene):
    _, noisy, _, bg = scene
    cf = C.clean_frame(noisy, K, bg)
    p, n = cf.points, cf.normals
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    assert (np.einsum("ij,ij->i", n, p) < 0).all()
    body = (p[:, 1] > HEAD_Y + 0.2) & (p[:, 1] < FLOOR_Y - 0.1)
    radial = p[body] - [PERSON[0], 0, PERSON[1]]
    radial[:, 1] = 0
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", n[body], radial)
    assert np.median(cos) > 0.97


def test_small_holes_filled_but_gaps_to_the_background_kept():
    clean, truth = render(legs_gap=True)
    noisy = kinect_like(clean, seed=2, dropout=0.0)
    v = int(K.cy + (FLOOR_Y - 0.8) / PERSON[1] * K.fy)          # 0.8 m above the floor
    row = np.flatnonzero(truth[v])
    u = int(np.median(row[row < K.cx])) - 2                     # middle of the left "leg"
    assert truth[v:v + 4, u:u + 4].all()
    noisy[v:v + 4, u:u + 4] = 0                                 # a 16-pixel hole: no reading
    bg = C.fit_background([noisy], K)
    cf = C.clean_frame(noisy, K, bg)
    assert cf.mask[v:v + 4, u:u + 4].all()                      # filled
    assert abs(cf.depth[v + 2, u + 2] - clean[v + 2, u + 2]) < 0.01
    # between the two legs the wall is seen: that gap must stay open
    leg_row = int(K.cy + (FLOOR_Y - 0.3) / PERSON[1] * K.fy)
    between = int(round(K.cx + PERSON[0] / PERSON[1] * K.fx))
    assert not cf.mask[leg_row, between - 1:between + 2].any()
    assert cf.mask[leg_row].sum() > 10


def test_curvature_adaptive_sample(scene):
    _, noisy, _, bg = scene
    cf = C.clean_frame(noisy, K, bg)
    n = len(cf.points)
    assert abs(len(cf.sample) - 0.05 * n) <= 1
    assert len(np.unique(cf.sample)) == len(cf.sample)
    # more of the curved head and rims, but flat parts still covered
    assert cf.curvature[cf.sample].mean() > 1.3 * cf.curvature.mean()
    p = cf.points[cf.sample]
    heights = np.histogram(p[:, 1], bins=8, range=(HEAD_Y, FLOOR_Y - 0.02))[0]
    assert (heights > 0).all()
    more = C.clean_frame(noisy, K, bg, replace(C.CleanSettings(), sample_fraction=0.2))
    assert abs(len(more.sample) - 0.2 * n) <= 1
    # reproducible for a seed
    again = C.clean_frame(noisy, K, bg)
    assert np.array_equal(again.sample, cf.sample)


def test_background_fitted_when_not_given(scene):
    _, noisy, truth, _ = scene
    cf = C.clean_frame(noisy, K)                                # fits the planes itself
    assert (cf.mask & truth).sum() / cf.mask.sum() > 0.99


def test_border_reported():
    clean, truth = render(person=(0.0, 1.2))                   # so near the head is cut off
    cf = C.clean_frame(kinect_like(clean), K, C.fit_background([kinect_like(clean)], K))
    assert cf.touches_border and cf.notes


def test_fast_enough(scene):
    _, noisy, _, bg = scene
    C.clean_frame(noisy, K, bg)
    t0 = time.process_time()
    for _ in range(5):
        C.clean_frame(noisy, K, bg)
    per_frame = (time.process_time() - t0) / 5
    assert per_frame < 0.15, per_frame                         # about 0.03 s on an idle core


def _split_body_frame():
    """A 'person' the depth splits at a self-occlusion (a squat: torso 0.3 m behind the
    thighs, adjacent in the image), a chair-like box beside it, floor and wall."""
    r = K.pixel_rays()
    x, y = r[..., 0], r[..., 1]
    z = np.minimum(np.where(y > 1e-6, FLOOR_Y / np.where(y > 1e-6, y, 1), np.inf), WALL_Z)

    def box(lo, hi):
        d = np.stack([x, y, np.ones_like(x)], -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = np.asarray(lo) / d, np.asarray(hi) / d
        tn, tf = np.nanmax(np.minimum(t1, t2), -1), np.nanmin(np.maximum(t1, t2), -1)
        return np.where((tn <= tf) & (tn > 0), tn, np.inf)

    upper = box([-0.2, FLOOR_Y - 1.5, 2.6], [0.2, FLOOR_Y - 0.75, 2.8])
    lower = box([-0.2, FLOOR_Y - 0.75, 2.3], [0.2, FLOOR_Y - 0.01, 2.5])
    chair = box([0.7, FLOOR_Y - 0.9, 2.4], [1.1, FLOOR_Y, 2.8])
    depth = np.minimum.reduce([z, upper, lower, chair])
    from depth_pose.core import skeleton as sk
    joints = np.full((18, 3), np.nan)
    for name, yy, zz in (("Head", FLOOR_Y - 1.4, 2.7), ("ShoulderCenter", FLOOR_Y - 1.3, 2.7),
                         ("Spine", FLOOR_Y - 1.05, 2.7), ("HipCenter", FLOOR_Y - 0.8, 2.65),
                         ("HipLeft", FLOOR_Y - 0.75, 2.45), ("KneeLeft", FLOOR_Y - 0.4, 2.4),
                         ("AnkleLeft", FLOOR_Y - 0.1, 2.4), ("HipRight", FLOOR_Y - 0.75, 2.45),
                         ("KneeRight", FLOOR_Y - 0.4, 2.4), ("AnkleRight", FLOOR_Y - 0.1, 2.4)):
        joints[sk.JOINT_INDEX[name]] = [0.0, yy, zz]
    masks = {"upper": upper < np.minimum(z, chair), "lower": lower < np.minimum.reduce([z, upper, chair]),
             "chair": chair < np.minimum.reduce([z, upper, lower])}
    return np.where(np.isfinite(depth), depth, 0).astype(np.float32), joints, masks


def test_tracker_skeleton_keeps_a_split_body_whole_and_the_chair_out():
    depth, joints, masks = _split_body_frame()
    background = C.fit_background([depth], K)
    alone = C.clean_frame(depth, K, background).mask
    whole = C.clean_frame(depth, K, background, skeleton=joints).mask
    body = masks["upper"] | masks["lower"]
    # without the skeleton one part is lost; with it at least 95% of both is kept
    assert (alone & body).sum() < 0.8 * body.sum()
    assert (whole & masks["upper"]).sum() > 0.95 * masks["upper"].sum()
    assert (whole & masks["lower"]).sum() > 0.95 * masks["lower"].sum()
    assert (whole & masks["chair"]).sum() == 0


# --- rooms, sensors and people: plausibility, noise, floor in any tilt -------------
#
# Scenes below are ray-cast (core.synth.scene.Renderer) with the two held-out library
# bodies of tests/data/bodies (never used to calibrate a constant), and a crude Kinect
# v1 noise (quantised disparity) for the structured-light cases. Tolerances are from
# what bench/bench_clean.py measures on the six calibration bodies.

from pathlib import Path

from scipy import ndimage

from depth_pose.core.capture import Intrinsics
from depth_pose.core.synth.scene import Camera, NoiseModel, Renderer, room_props

DATA = Path(__file__).parent / "data"
V1 = Intrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5,
                depth_min=0.5, depth_max=8.0)
BODY_LABEL, OTHER_LABEL, CURTAIN_LABEL = 1, 6, 7


def _body(name, pose, cam, x, dist, yaw=0.0):
    """A held-out library body standing at world (x, dist) before ``cam``: camera-space
    vertices (V, 3), faces, joints (18, 3)."""
    z = np.load(DATA / "bodies" / f"{name}.npz")
    v, j = z["vertices"][pose].astype(float), z["joints"][pose].astype(float)
    c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    v, j = v @ R.T, j @ R.T
    lift = -v[:, 2].min()

    def world(p):
        return np.stack([p[:, 0] + x, cam.height - (p[:, 2] + lift), p[:, 1] + dist], -1)
    return cam.to_camera(world(v)), z["faces"], cam.to_camera(world(j))


def _curtain(cam, x, z0, z1, waves=6, amp=0.06):
    t = np.linspace(0, 1, 60)
    xx, zz = x + amp * np.sin(2 * np.pi * waves * t), z0 + (z1 - z0) * t
    top = np.stack([xx, np.full_like(t, cam.height - 2.6), zz], -1)
    bot = np.stack([xx, np.full_like(t, cam.height), zz], -1)
    n = len(t)
    F = [[i, i + 1, n + i] for i in range(n - 1)] + \
        [[i + 1, n + i + 1, n + i] for i in range(n - 1)]
    return cam.to_camera(np.concatenate([top, bot])), np.array(F), CURTAIN_LABEL


def _v1_noise(depth, seed=0):
    """Crude Kinect v1: disparity 43.5 / z px with correlated noise of s.d. 0.062 px
    (the 1.425e-3 z^2 random error), quantised to 1/8 px."""
    rng = np.random.default_rng(seed)
    valid = depth > 0
    disp = np.where(valid, 43.5 / np.where(valid, depth, 1), 0)
    white = ndimage.gaussian_filter(rng.normal(size=depth.shape), 1.5)
    disp = np.round((disp + 0.062 * white / white.std()) * 8) / 8
    out = np.where(valid & (disp > 0), 43.5 / np.maximum(disp, 1e-6), 0)
    return np.where((out > 0.5) & (out < 8.0), out, 0).astype(np.float32)


def _score(mask, labels, label=BODY_LABEL):
    body = labels == label
    return (mask & body).sum() / body.sum(), (mask & ~body).sum() / max(mask.sum(), 1)


@pytest.fixture(scope="module")
def five_people():
    from PIL import Image

    d = np.asarray(Image.open(DATA / "five_people" / "depth_mm.png")).astype(np.float32) / 1000
    intr = Intrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5,
                      depth_min=0.5, depth_max=10.0)
    # rough hand-made labels of the three people seen head to feet: their image box,
    # gated to 0.35 m of their depth (so the floor in the box mostly drops out)
    boxes = {"second": (145, 245, 95, 470), "third": (278, 372, 100, 445),
             "fourth": (362, 472, 100, 455)}
    labels = {}
    for k, (u0, u1, v0, v1) in boxes.items():
        core = d[v0 + 60:v0 + 200, u0 + 20:u1 - 20]
        m = np.zeros(d.shape, bool)
        m[v0:v1, u0:u1] = True
        labels[k] = m & (np.abs(d - np.median(core[core > 0])) < 0.35)
    return d, intr, labels, C.fit_background([d], intr)


def test_five_people_each_found_and_one_kept(five_people):
    d, intr, labels, bg = five_people
    cands = [c for c in C.person_candidates(d, intr, bg) if c[1] >= 0.5]
    for name, lab in labels.items():             # each fully visible person is a candidate
        best = max((m & lab).sum() / (m | lab).sum() for m, *_ in cands)
        assert best > 0.7, (name, best)
    cf = C.clean_frame(d, intr, bg)
    iou = {k: (cf.mask & m).sum() / (cf.mask | m).sum() for k, m in labels.items()}
    kept = max(iou, key=iou.get)
    assert iou[kept] > 0.75, iou                  # one person, whole...
    assert (cf.mask & labels[kept]).sum() > 0.97 * cf.mask.sum()   # ...and nobody else
    assert sorted(iou.values())[1] < 0.05         # not a merge of two
    assert any("person-like objects in view" in n for n in cf.notes), cf.notes
    # measured on this real frame: 12 mm at 3 m (a Kinect v1's 1.4e-3 z^2 is 13 mm)
    assert 0.008 < bg.noise.sigma(3.0) < 0.02


@pytest.fixture(scope="module")
def curtain_scene():
    """Kinect v1-like frames: floor, back wall, a wavy curtain strip at the left image
    border, and the held-out teen turning (3 frames) 3 m away."""
    cam = Camera(1.0, 8.0, 0.0)
    ren = Renderer(V1)
    props = room_props(cam, 4.2, 0.0)
    frames = []
    for k, yaw in enumerate((0, 120, 240)):
        V, F, _ = _body("dev_teen", 0, cam, 0.2, 3.0, yaw)
        meshes = [(V, F, BODY_LABEL), _curtain(cam, -2.05, 2.2, 4.1)] + \
            [(p.vertices, p.faces, p.label) for p in props]
        clean, labels = ren.render(meshes)
        frames.append((_v1_noise(clean, k), labels))
    return cam, frames, C.fit_background([f[0] for f in frames], V1)


def test_curtain_strip_at_the_border_is_not_kept(curtain_scene):
    _, frames, bg = curtain_scene
    for depth, labels in frames:
        assert (labels == CURTAIN_LABEL)[:, 0].any()          # the strip is at the border
        cf = C.clean_frame(depth, V1, bg)
        kept, extra = _score(cf.mask, labels)
        assert (cf.mask & (labels == CURTAIN_LABEL)).sum() == 0
        assert kept > 0.9 and extra < 0.02, (kept, extra)


def test_kinect_v1_noise_thick_planes(curtain_scene):
    cam, frames, bg = curtain_scene
    # the noise model found from the frames: the simulated sensor's random error and
    # disparity step at 3 m (1.425e-3 z^2 and 2.87e-3 z^2 / sqrt(12): 15 mm)
    true3 = np.hypot(1.425e-3, 2.87e-3 / np.sqrt(12)) * 9
    assert 0.6 * true3 < bg.noise.sigma(3.0) < 1.5 * true3, bg.noise
    # floor and wall found though several cm thick; the floor is the camera's
    floor = bg.floor_plane
    assert np.degrees(np.arccos(floor[:3] @ cam.up())) < 2.0
    assert abs(floor[3] - cam.height) < 0.04
    depth, labels = frames[0]
    cf = C.clean_frame(depth, V1, bg)
    assert ((labels[cf.mask] == 2) | (labels[cf.mask] == 3)).mean() < 0.01  # no floor/wall


def test_wall_only_frame_raises_a_clear_message():
    """A wall 4.9 m wide at 3.1 to 3.7 m (angled), a floor, no person: with its planes
    removed nothing is left; with no plane removed the wall and floor are no person."""
    cam = Camera(1.0, 5.0, 0.0)
    wall = [p for p in room_props(cam, 3.4, 7.0) if p.name == "wall"][0]
    V = wall.vertices.copy()
    V[:, 0] = np.clip(V[:, 0], -2.45, 2.45)                  # 4.9 m wide
    floor = [p for p in room_props(cam, 3.4, 7.0) if p.name == "floor"][0]
    depth, _ = Renderer(K).render([(V, wall.faces, 3), (floor.vertices, floor.faces, 2)],
                                  np.random.default_rng(0), NoiseModel())
    depth = depth.astype(np.float32)
    with pytest.raises(C.NoPersonError, match="no person"):
        C.clean_frame(depth, K, C.fit_background([depth], K))
    with pytest.raises(C.NoPersonError, match=r"no person in view.*(wide|planar|tall)"):
        C.clean_frame(depth, K, C.Background(np.zeros((0, 4))))
    ok, why = C.is_plausible_person(K.back_project(depth), cam.floor_plane())
    assert not ok and "not a person" in why


def test_tilted_rolled_camera_floor_found():
    cam = Camera(2.0, 30.0, 12.0)                 # pitched 30 deg down, rolled 12 deg
    V, F, J = _body("dev_m_elder", 0, cam, 0.0, 2.6, 30.0)
    props = room_props(cam, 3.8, 20.0)
    depth, labels = Renderer(K).render([(V, F, BODY_LABEL)] + [(p.vertices, p.faces, p.label)
                                                             for p in props],
                                       np.random.default_rng(1), NoiseModel())
    depth = depth.astype(np.float32)
    bg = C.fit_background([depth], K)
    floor = bg.floor_plane
    assert floor is not None
    assert np.degrees(np.arccos(floor[:3] @ cam.up())) < 1.0
    assert abs(floor[3] - cam.height) < 0.02
    cf = C.clean_frame(depth, K, bg)
    kept, extra = _score(cf.mask, labels)
    assert kept > 0.9 and extra < 0.02, (kept, extra)
    ok, why = C.is_plausible_person(cf.points, floor, bg.noise)
    assert ok, why


def test_second_person_tracker_picks_the_subject():
    cam = Camera(1.0, 6.0, 0.0)
    Va, Fa, Ja = _body("dev_teen", 0, cam, -0.45, 2.8, 10.0)
    Vb, Fb, Jb = _body("dev_m_elder", 3, cam, 0.45, 3.0, -20.0)
    props = room_props(cam, 4.3, 0.0)
    meshes = [(Va, Fa, OTHER_LABEL), (Vb, Fb, BODY_LABEL)] + \
        [(p.vertices, p.faces, p.label) for p in props]
    depth, labels = Renderer(K).render(meshes, np.random.default_rng(2), NoiseModel())
    depth = depth.astype(np.float32)
    bg = C.fit_background([depth], K)
    cf = C.clean_frame(depth, K, bg, skeleton=Jb)        # the tracker follows the elder
    kept, extra = _score(cf.mask, labels)
    assert kept > 0.9 and extra < 0.02, (kept, extra)
    assert any("1 other people in view" in n for n in cf.notes), cf.notes
    alone = C.clean_frame(depth, K, bg)                  # no tracker: a note says so
    assert any("tracker skeleton would pick" in n for n in alone.notes), alone.notes
    assert max(_score(alone.mask, labels, lab)[0] for lab in (BODY_LABEL, OTHER_LABEL)) > 0.9


def test_box_touching_the_feet_left_out_with_a_tracker():
    """A 0.3 m box on the floor against the right foot (2 cm apart): one object in depth.
    The tracker's bones keep the body and drop most of the box; the part of the box
    within a bone's reach (foot half-width + 10 cm tracker error) stays. Measured: 72%
    of the box dropped, 96% of the body kept."""
    from depth_pose.core.synth.scene import box_prop

    cam = Camera(1.0, 6.0, 0.0)
    V, F, J = _body("dev_m_elder", 0, cam, 0.0, 2.7)
    box = box_prop(cam, (0.48, 2.62), (0.3, 0.35, 0.3), 20.0)
    props = room_props(cam, 4.0, 0.0)
    depth, labels = Renderer(K).render([(V, F, BODY_LABEL), (box.vertices, box.faces, 4)]
                                       + [(p.vertices, p.faces, p.label) for p in props],
                                       np.random.default_rng(3), NoiseModel())
    depth = depth.astype(np.float32)
    bg = C.fit_background([depth], K)
    alone = C.clean_frame(depth, K, bg)
    assert (alone.mask & (labels == 4)).sum() > 0.8 * (labels == 4).sum()   # merged
    cf = C.clean_frame(depth, K, bg, skeleton=J)
    kept, extra = _score(cf.mask, labels)
    assert kept > 0.93, kept
    assert (cf.mask & (labels == 4)).sum() < 0.4 * (labels == 4).sum()
    assert any("tracker's bones" in n for n in cf.notes), cf.notes


def test_plausibility_of_points():
    cam = Camera(1.0, 0.0, 0.0)
    V, F, J = _body("dev_teen", 0, cam, 0.0, 2.5)
    depth, _ = Renderer(K).render([(V, F, 1)])
    pts = K.back_project(depth)
    ok, why = C.is_plausible_person(pts, cam.floor_plane())
    assert ok, why
    wall = np.stack(np.meshgrid(np.linspace(-2, 2, 80), np.linspace(-1.5, 0.9, 50)), -1)
    wall = wall.reshape(-1, 2)
    wall = np.column_stack([wall, np.full(len(wall), 3.5)])
    ok, why = C.is_plausible_person(wall, cam.floor_plane())
    assert not ok and "wall" in why
