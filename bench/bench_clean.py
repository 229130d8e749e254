"""Bench of person segmentation (core/clean.py) in varied rooms and sensors.

Scenes are built here from core/synth_scene primitives and the body library
(/work/shared/bodies, bench only): each scene is a static camera, a room, and a body
in three poses at three turns (a short capture: the static background and the noise
model come from its own frames). Per scene type x body it prints the share of frames
where cleaning kept the person and nothing else (>= 90% of the true body pixels and
<= 2% of the kept pixels not body) and CPU ms per frame (process time: the machine is shared).

Scene types: room (floor, back wall, cabinet), angled (two walls at +-35 deg, a wavy
curtain strip at the image border, a door frame), clutter (a box touching the feet,
a shelf), two (a second person beside the subject; the tracker skeleton = the
subject's true joints), tilted (camera pitched 30 deg down and rolled 12 deg, walls
at 20 deg, held out: constants were not looked at on it). Sensors: v2 (Kinect v2
time of flight, core.synth.scene.NoiseModel, 512x424) and v1 (crude Kinect v1:
1/8-pixel quantised disparity with spatially correlated noise, 640x480; held out as a
sensor for the "tilted" room). dev_teen and dev_m_elder are held out of calibration.

    PYTHONPATH=<src> python bench/bench_clean.py [--bodies a,b] [--scenes room,two]
        [--sensors v2,v1] [--png DIR]
"""
from __future__ import annotations

import argparse
import time
import zlib
from pathlib import Path

import numpy as np
from scipy import ndimage

from depth_pose.core import clean as C
from depth_pose.core.capture import Intrinsics, KINECT_V2
from depth_pose.core.synth.scene import Camera, NoiseModel, Renderer, box_prop, room_props

BODIES = Path("/work/shared/bodies")
HELD_OUT = ("dev_teen", "dev_m_elder")
KINECT_V1 = Intrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5,
                       depth_min=0.5, depth_max=6.0)
BODY, OTHER = 1, 6


def body_mesh(name, pose, cam, x, dist, yaw_deg):
    """The library body (pose index) standing at world (x, dist), turned yaw, camera space."""
    z = np.load(BODIES / f"{name}.npz")
    v = z["vertices"][pose].astype(np.float64)
    j = z["joints"][pose].astype(np.float64)
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    v, j = v @ R.T, j @ R.T
    lift = -v[:, 2].min()                      # feet on the floor in every pose

    def world(p):
        return np.stack([p[:, 0] + x, cam.height - (p[:, 2] + lift), p[:, 1] + dist], -1)
    return cam.to_camera(world(v)), z["faces"], cam.to_camera(world(j))


def _quad(cam, corners_world):
    return cam.to_camera(np.asarray(corners_world, float)), np.array([[0, 2, 1], [0, 3, 2]])


def curtain(cam, x, z0, z1, waves=6, amp=0.06):
    """A wavy curtain hanging floor to 2.6 m along z at world x (a strip mesh)."""
    t = np.linspace(0, 1, 60)
    zz = z0 + (z1 - z0) * t
    xx = x + amp * np.sin(2 * np.pi * waves * t)
    top = np.stack([xx, np.full_like(t, cam.height - 2.6), zz], -1)
    bot = np.stack([xx, np.full_like(t, cam.height), zz], -1)
    V = np.concatenate([top, bot])
    n = len(t)
    F = [[i, i + 1, n + i] for i in range(n - 1)] + \
        [[i + 1, n + i + 1, n + i] for i in range(n - 1)]
    return cam.to_camera(V), np.array(F)


def door_frame(cam, x, z, width=0.9, height=2.05):
    parts = [box_prop(cam, (x - width / 2, z), (0.08, height, 0.12), 0),
             box_prop(cam, (x + width / 2, z), (0.08, height, 0.12), 0)]
    lintel = box_prop(cam, (x, z), (width + 0.08, 0.1, 0.12), 0)
    V = lintel.vertices + cam.R_cw.T @ np.array([0, -(height - 0.05), 0])  # lift it
    parts.append(type(lintel)("lintel", V, lintel.faces, 4, {}))
    return parts


def scene_meshes(kind, name, pose, yaw, cam_seed):
    """(camera, intrinsics-free meshes [(V, F, label)], subject joints (18, 3) cam)."""
    rng = np.random.default_rng(cam_seed)
    if kind == "tilted":
        cam = Camera(2.0, 30.0, 12.0)
        dist = 2.6
    else:
        cam = Camera(float(rng.uniform(0.8, 1.3)), float(rng.uniform(0, 12)),
                     float(rng.uniform(-3, 3)))
        dist = float(rng.uniform(2.4, 3.4))
    V, F, J = body_mesh(name, pose, cam, 0.0, dist, yaw)
    meshes = [(V, F, BODY)]
    props = []
    if kind in ("room", "two", "clutter"):
        props += room_props(cam, dist + 1.2, float(rng.uniform(-10, 10)))
        props.append(box_prop(cam, (1.3, dist + 0.6), (0.8, 1.0, 0.5), 15))        # cabinet
    if kind == "angled":
        for side in (-1, 1):
            c, s = np.cos(np.radians(35)), np.sin(np.radians(35))
            props += [p for p in room_props(cam, dist + 1.5, side * 35) if p.name == "wall"]
        props += [p for p in room_props(cam, dist + 1.5, 0) if p.name == "floor"]
        meshes.append(curtain(cam, -1.5 - 0.3 * dist / 3, 0.8, dist + 1.4) + (3,))
        props += door_frame(cam, 1.1, dist + 1.2)
    if kind == "clutter":
        props.append(box_prop(cam, (0.28, dist - 0.05), (0.3, 0.35, 0.3), 20))    # at the feet
        props.append(box_prop(cam, (-1.2, dist + 0.3), (0.9, 1.9, 0.35), 0))     # shelf
    if kind == "tilted":
        props += room_props(cam, dist + 1.0, 20.0)
        props += [p for p in room_props(cam, dist + 1.3, -40.0) if p.name == "wall"]
        props.append(box_prop(cam, (-1.0, dist + 0.2), (0.6, 0.8, 0.5), 30))
    meshes += [(p.vertices, p.faces, p.label) for p in props]
    if kind == "two":
        V2, F2, _ = body_mesh("dev_m_lanky" if name != "dev_m_lanky" else "dev_f_curvy",
                              (pose + 3) % 15, cam, 0.85, dist + 0.3, -yaw)
        meshes.append((V2, F2, OTHER))
    return cam, meshes, J


def kinect_v1_noise(depth, rng):
    """Crude Kinect v1: disparity f b / z with correlated noise (s.d. 0.062 px: the
    1.425e-3 z^2 random error of Khoshelham and Elberink), quantised to 1/8 px."""
    fb = 580.0 * 0.075
    valid = depth > 0
    disp = np.where(valid, fb / np.where(valid, depth, 1), 0)
    white = ndimage.gaussian_filter(rng.normal(size=depth.shape), 1.5)
    white /= white.std()
    disp = np.round((disp + 0.062 * white) * 8) / 8
    out = np.where(valid & (disp > 0), fb / np.maximum(disp, 1e-6), 0)
    out[rng.random(depth.shape) < 0.005] = 0
    return np.where((out > 0.5) & (out < 6.0), out, 0).astype(np.float32)


def run(kind, name, sensor, png=None, poses=(0, 1, 3), yaws=(0, 120, 240)):
    intr = KINECT_V2 if sensor == "v2" else KINECT_V1
    ren = Renderer(intr)
    seed = zlib.crc32(f"{kind}{name}".encode()) % 1000
    frames = []
    for k, (pose, yaw) in enumerate(zip(poses, yaws)):
        rng = np.random.default_rng(seed * 10 + k)
        cam, meshes, J = scene_meshes(kind, name, pose, yaw, seed)
        if sensor == "v2":
            depth, labels = ren.render(meshes, rng, NoiseModel())
        else:
            clean, labels = ren.render(meshes)
            depth = kinect_v1_noise(clean, rng)
        frames.append((depth.astype(np.float32), labels, J))
    t0 = time.perf_counter()
    bg = C.fit_background([f[0] for f in frames], intr)
    t_bg = time.perf_counter() - t0
    ok, times, msgs = 0, [], []
    for k, (depth, labels, J) in enumerate(frames):
        body = labels == BODY
        t0 = time.process_time()
        try:
            cf = C.clean_frame(depth, intr, bg, skeleton=J if kind == "two" else None,
                               surface=False)
            mask = cf.mask
            msgs.append("; ".join(cf.notes))
        except C.NoPersonError as exc:
            mask = np.zeros_like(body)
            msgs.append(str(exc))
        times.append(time.process_time() - t0)
        kept = (mask & body).sum() / max(body.sum(), 1)
        extra = (mask & ~body).sum() / max(mask.sum(), 1)
        good = kept >= 0.9 and extra <= 0.02
        ok += good
        if png is not None and (not good or k == 0):
            _png(Path(png) / f"{kind}_{sensor}_{name}_{k}.png", depth, mask, body)
        if not good:
            msgs[-1] = f"FAIL kept {kept:.2f} extra {extra:.2f} {msgs[-1]}"
    return ok / len(frames), 1000 * float(np.median(times)), 1000 * t_bg, bg, msgs


def _png(path, depth, mask, body):
    from PIL import Image
    path.parent.mkdir(parents=True, exist_ok=True)
    v = np.clip((depth - 0.5) / 5, 0, 1)
    g = np.where(depth > 0, 255 * (1 - v), 0).astype(np.uint8)
    rgb = np.stack([g, g, g], -1)
    rgb[mask & body] = [0, 200, 0]
    rgb[mask & ~body] = [255, 0, 0]
    rgb[~mask & body] = [0, 0, 255]
    Image.fromarray(rgb).save(path)


def calibrate(names):
    """The plausibility measures of true body pixels (noise-free, 2.8 m, camera 1 m
    high) for every pose at four turns: what person_width, planar_relief and box_fill
    must admit."""
    from depth_pose.core.depth_noise import KINECT_V2_NOISE
    ren = Renderer(KINECT_V2)
    cam = Camera(1.0, 5.0, 0.0)
    rows = []
    for name in names:
        for pose in range(15):
            for yaw in (0, 45, 90, 135):
                V, F, _ = body_mesh(name, pose, cam, 0.0, 2.8, yaw)
                depth, labels = ren.render([(V, F, BODY)])
                pts = KINECT_V2.back_project(np.where(labels == BODY, depth, 0))
                p = C.person_plausibility(pts, cam.floor_plane(), noise=KINECT_V2_NOISE)
                fill = p.terms["boxy"]
                rows.append((name, pose, yaw, p.height, p.width,
                             np.sqrt(max(p.thickness ** 2 - KINECT_V2_NOISE.sigma(2.8) ** 2, 0)),
                             p.score, p.reason))
    arr = np.array([r[3:7] for r in rows], float)
    for k, what in enumerate(("height", "width", "relief", "score")):
        i, j = int(np.argmin(arr[:, k])), int(np.argmax(arr[:, k]))
        print(f"{what:7s} min {arr[i, k]:.3f} ({rows[i][0]} pose {rows[i][1]} yaw {rows[i][2]})"
              f"  max {arr[j, k]:.3f} ({rows[j][0]} pose {rows[j][1]} yaw {rows[j][2]})"
              f"  P5 {np.percentile(arr[:, k], 5):.3f}")
    bad = [r for r in rows if r[7] or r[6] < 0.5]
    print(f"{len(rows)} views, {len(bad)} scoring under 0.5:")
    for r in bad[:20]:
        print("   ", r[0], "pose", r[1], "yaw", r[2], f"score {r[6]:.2f}", r[7])


def _noise(bg):
    """The background's noise model, if this version of core.clean has one (the bench
    also runs on older versions, for comparison)."""
    noise = getattr(bg, "noise", None)
    return noise.describe() if noise is not None else "no noise model"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--calibrate", action="store_true",
                    help="print the plausibility measures of the calibration bodies")
    ap.add_argument("--bodies", default=",".join(sorted(p.stem for p in BODIES.glob("*.npz"))))
    ap.add_argument("--scenes", default="room,angled,clutter,two,tilted")
    ap.add_argument("--sensors", default="v2,v1")
    ap.add_argument("--png", default=None)
    args = ap.parse_args()
    if args.calibrate:
        calibrate([n for n in args.bodies.split(",") if n not in HELD_OUT])
        return
    print(f"{'scene':8s} {'sensor':6s} {'body':20s} {'ok':>5s} {'ms/frame':>9s} {'bg ms':>7s}  "
          "noise / notes")
    table = {}
    for kind in args.scenes.split(","):
        for sensor in args.sensors.split(","):
            for name in args.bodies.split(","):
                frac, ms, ms_bg, bg, msgs = run(kind, name, sensor, args.png)
                table[(kind, sensor, name)] = frac
                tag = " (held out)" if name in HELD_OUT else ""
                print(f"{kind:8s} {sensor:6s} {name + tag:20s} {frac:5.2f} {ms:9.1f} {ms_bg:7.0f}  "
                      f"{_noise(bg)}; planes {len(bg.planes)} floor {bg.floor}", flush=True)
                for m in msgs:
                    if m.startswith("FAIL") or "person-like" in m or "other people" in m:
                        print("    ", m[:200])
    bodies = args.bodies.split(",")
    for group, names in (("calibration bodies", [n for n in bodies if n not in HELD_OUT]),
                         ("held-out bodies", [n for n in bodies if n in HELD_OUT])):
        vals = [v for (k, s, n), v in table.items() if n in names]
        if vals:
            print(f"{group}: kept-the-person-only in {100 * np.mean(vals):.0f}% of frames")


if __name__ == "__main__":
    main()
