"""Synthetic captures with ground truth (``python -m depth_pose synth OUT --seed N``).

``write_synthetic_capture(OUT, seed)`` writes a capture folder ``OUT`` exactly as in
``CAPTURE_FORMAT.md`` and, beside it, ``OUT.truth/``:

```
OUT.truth/
  truth.json                subject, camera, floor plane, rest joints, per-frame
                            transforms / poses / joints, tracker error log
  rest_mesh.ply             true body, standard (A-) pose, camera space of turntable frame 0
  weights.npz               weights (V, 18) float32, rest_vertices, faces, rest_joints
  scene.ply                 the room's props (floor, walls, furniture, a second person),
                            camera space
  poses/mesh_XXXX.ply       true posed body, camera space of that frame
  poses/depth_clean_XXXX.png, turntable/depth_clean_XXXX.png   noise-free depth (mm)
  poses/label_XXXX.png, turntable/label_XXXX.png   8-bit labels (synth_scene.LABELS)
```

Everything is deterministic for a seed (files are byte-identical run to run). With
the defaults (generated body, ``room="default"``, ``sensor="kinect_v2"``, drawn camera)
every file but truth.json is byte-identical to the first version's; truth.json gains
the new label names and the keys ``room``, ``sensor`` and ``body``.

Options (see write_synthetic_capture):
- ``body``: a body-library .npz (synth_library): its standard pose turns (the mild
  sway through the generator's weights on its true joints; ``sway_deg=0`` turns it
  rigidly), its other poses cycle as the pose frames (yaw +-20 deg, feet on the floor),
  their true joints and meshes the library's. Such pose frames have no ``pose`` in
  truth.json (None in Truth.poses).
- ``room``: synth_rooms.ROOMS (corridor, living, clutter, two_people, random).
- ``sensor``: synth_scene.SENSORS (kinect_v2, kinect_v1, azure_nfov): intrinsics.json
  and the noise model.
- ``camera_height``, ``camera_tilt`` (pitch down, deg), ``camera_roll``: replace the
  drawn camera (0.85-1.15 m, 1-4 deg down, +-1.5 deg roll); the floor plane and ``up``
  in truth.json follow. A turntable the camera cannot wholly see is an error; a pose
  frame that cannot be wholly in view is placed with >= 80% of its vertices and all
  joints but elbows and wrists in view (``in_view_fraction`` in truth.json) off the
  first version's path (a tall subject's raised hands under Kinect v1's narrow view).
- heights 1.0-1.5 m get a child's trunk proportions (synth_body).

Tracker model (Kinect v2 skeletons computed from the true joints): a per-subject
bias (hips 3-7 cm too high and 1.5-4 cm too wide, SpineBase 2-5 cm high, shoulders
1-3 cm high, knees 1-3 cm forward, ankles 1-3 cm high, 0.5-2 cm elsewhere), per-frame
per-axis normal noise (0.8 cm torso, 1.0 shoulders/hips, 1.3 elbows/knees, 2.2-2.4
wrists/ankles, 2.6 hands/feet, 3 tips; x1.4 along the camera axis) and, in 30% of
frames, one limb turned about its shoulder/hip or elbow/knee so that its end is
10-25 cm off. Designed error, mean over the 18 joints of a frame (measured on 300
frames): 28-50 mm (mean 39) without a gross error, up to 70 mm with one, about
43 mm over all frames; torso joints 22-33 mm, wrists/ankles/feet 43-48 mm, hips
about 63 mm (the bias).
"""
from __future__ import annotations

import io
import json
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .. import skeleton as sk
from ..capture import KINECT_V2, Intrinsics, write_depth_png, write_intrinsics, write_skeleton
from ..errors import DepthPoseError
from ..results import read_mesh_ply, write_mesh_ply
from .body import BODY_TO_CAMERA, Body, BodyParams, linear_blend_skin, make_body
from .library import LibraryBody, load_library_body, segment_rotations
from .poses import POSE_NAMES, Sway, build_pose, sway_rotations, to_camera_axes, turntable_sway
from .rooms import ROOMS, build_room, make_stage
from .scene import LABELS, SENSORS, Camera, Renderer, box_distance, box_prop, chair_prop, \
    room_props

J = sk.JOINT_INDEX
TRUTH_FORMAT = "depth-pose-synth-truth"
TRUTH_VERSION = 1
_STREAM = {"body": 1, "scene": 2, "turntable": 3, "pose": 4, "tracker": 5, "noise": 6, "room": 7}
#: ``noise`` default of write_synthetic_capture: the sensor's own model (SENSORS).
SENSOR_NOISE = "sensor"


def _rng(seed, stream, index=0):
    return np.random.default_rng([int(seed), _STREAM[stream], int(index)])


def _axis_angle(axis, deg):
    axis = np.asarray(axis, float)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.radians(deg)).as_matrix()


# ----------------------------------------------------------------------------------
# Body placed in a camera

@dataclass(frozen=True)
class SynthBody:
    """A true body in camera space (OpenCV axes, metres), standard pose.

    vertices (V, 3), faces (F, 3) int32, joints (18, 3), weights (V, 18) float32,
    landmarks: Kinect-only points (Hand*, HandTip*, Thumb*) bound to the wrists.
    ``body_to_camera`` (3, 3) and ``offset`` (3,): x_cam = body_to_camera @ x_body + offset.
    """

    params: BodyParams
    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    landmarks: dict
    landmark_joint: dict
    camera: Camera
    body_to_camera: np.ndarray
    offset: np.ndarray

    def posed(self, pose: sk.Pose) -> np.ndarray:
        """(V, 3) vertices of this body in ``pose`` (LBS with the true weights), m."""
        return linear_blend_skin(self.vertices, self.weights, self.joints, pose)


def _params(seed, height, build, sex) -> BodyParams:
    p = BodyParams.sample(_rng(seed, "body"))
    if sex is not None:
        if sex not in ("male", "female"):
            raise DepthPoseError(f"sex must be 'male' or 'female', got {sex!r}")
        if height is None:   # keep the sampled height's z-score under the new sex
            mean_old = 1.64 if p.sex == "female" else 1.77
            mean_new = 1.64 if sex == "female" else 1.77
            p = BodyParams(round(float(np.clip(p.height - mean_old + mean_new, 1.5, 1.95)), 3),
                           p.build, sex, p.arm_angle_deg)
        else:
            p = BodyParams(p.height, p.build, sex, p.arm_angle_deg)
    if height is not None:
        if not 1.0 <= height <= 2.2:
            raise DepthPoseError(f"height {height} m is outside 1.0-2.2 m (below 1.5 m the "
                                 "body takes a child's trunk proportions, synth_body)")
        p = BodyParams(float(height), p.build, p.sex, p.arm_angle_deg)
    if build is not None:
        if not 0.0 <= build <= 1.0:
            raise DepthPoseError(f"build {build} is outside [0, 1] (0 thin, 1 heavy)")
        p = BodyParams(p.height, float(build), p.sex, p.arm_angle_deg)
    return p


def _place(body: Body, camera: Camera, x, z) -> SynthBody:
    """Stand the body on the floor at world (x, z), facing the camera."""
    A = camera.R_cw.T @ BODY_TO_CAMERA
    offset = camera.R_cw.T @ np.array([x, camera.height, z])
    tf = lambda P: np.asarray(P) @ A.T + offset  # noqa: E731
    return SynthBody(params=body.params, vertices=tf(body.vertices), faces=body.faces,
                     joints=tf(body.joints), weights=body.weights,
                     landmarks={k: tf(v) for k, v in body.landmarks.items()},
                     landmark_joint=dict(body.landmark_joint), camera=camera,
                     body_to_camera=A, offset=offset)


def synthetic_body(seed: int = 0, height: float | None = None, build: float | None = None,
                   sex: str | None = None, distance: float = 2.3,
                   camera: Camera | None = None) -> SynthBody:
    """The true body of ``seed`` (same as ``write_synthetic_capture`` makes), without
    rendering: standing ``distance`` m in front of a level camera 1 m high, facing it."""
    body = make_body(_params(seed, height, build, sex))
    return _place(body, camera or Camera(1.0, 0.0, 0.0), 0.0, distance)


# ----------------------------------------------------------------------------------
# Tracker

#: Kinect joint -> (our joint it hangs on, our joint whose rotation carries its bias).
def _kinect_anchor(name):
    if name == "Neck":
        return "ShoulderCenter", "ShoulderCenter"
    for part in ("HandTip", "Thumb", "Hand"):
        if name.startswith(part):
            wrist = "Wrist" + name[len(part):]
            return wrist, wrist
    ours = {v: k for k, v in sk.KINECT_SOURCE.items()}[name]
    parent = sk.PARENTS[J[ours]]
    return ours, sk.JOINT_NAMES[parent if parent >= 0 else J[ours]]


_NOISE_SD = {"SpineBase": 0.008, "SpineMid": 0.008, "Neck": 0.008, "Head": 0.008,
             "SpineShoulder": 0.008, "Shoulder": 0.010, "Hip": 0.010, "Elbow": 0.013,
             "Knee": 0.013, "Wrist": 0.024, "Ankle": 0.022, "Hand": 0.026, "Foot": 0.026,
             "HandTip": 0.03, "Thumb": 0.03}
_LIMBS = {"ArmLeft": (("ShoulderLeft", ["ElbowLeft", "WristLeft", "HandLeft", "HandTipLeft",
                                        "ThumbLeft"]),
                      ("ElbowLeft", ["WristLeft", "HandLeft", "HandTipLeft", "ThumbLeft"])),
          "LegLeft": (("HipLeft", ["KneeLeft", "AnkleLeft", "FootLeft"]),
                      ("KneeLeft", ["AnkleLeft", "FootLeft"]))}
_LIMBS.update({k.replace("Left", "Right"): tuple((p.replace("Left", "Right"),
                                                  [c.replace("Left", "Right") for c in cs])
                                                 for p, cs in v) for k, v in list(_LIMBS.items())})


def _noise_sd(name):
    for key in sorted(_NOISE_SD, key=len, reverse=True):
        if name.startswith(key):
            return _NOISE_SD[key]
    raise KeyError(name)


@dataclass(frozen=True)
class TrackerModel:
    """How wrong the synthetic Kinect skeletons are (see the module docstring)."""

    gross_probability: float = 0.3
    gross_offset: tuple = (0.10, 0.25)
    noise_scale: float = 1.0
    depth_noise_factor: float = 1.4
    tip_dropout: float = 0.1


def tracker_bias(seed: int, body_to_camera: np.ndarray) -> dict:
    """Per-subject tracker bias, name -> (3,) m, rest camera axes (Kinect's own habits)."""
    rng = _rng(seed, "tracker", 0)
    u = rng.uniform
    out = {}
    up, fwd = np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    hip_up, hip_out, hip_fwd = u(0.03, 0.07), u(0.015, 0.04), u(-0.01, 0.02)
    sh_up, sh_out = u(0.01, 0.03), u(0.0, 0.025)
    for name in sk.KINECT_V2_JOINTS:
        sgn = 1.0 if name.endswith("Left") else -1.0 if name.endswith("Right") else 0.0
        side = np.array([sgn, 0, 0])
        if name == "SpineBase":
            b = u(0.02, 0.05) * up + u(-0.01, 0.02) * fwd
        elif name.startswith("Hip"):
            b = (hip_up + u(-0.005, 0.005)) * up + (hip_out + u(-0.005, 0.005)) * side + hip_fwd * fwd
        elif name.startswith("Shoulder"):
            b = (sh_up + u(-0.004, 0.004)) * up + sh_out * side
        elif name.startswith("Knee"):
            b = u(0.01, 0.03) * fwd + rng.normal(0, 0.006, 3)
        elif name.startswith("Ankle"):
            b = u(0.01, 0.03) * up + u(0.0, 0.02) * fwd
        elif name in ("Head", "SpineShoulder", "SpineMid", "Neck"):
            b = u(0.0, 0.03) * up + u(-0.01, 0.02) * fwd
        else:
            d = rng.normal(0, 1, 3)
            b = d / np.linalg.norm(d) * u(0.005, 0.02)
        out[name] = body_to_camera @ b
    return out


def tracker_skeleton(joints, world_rotations, rest_joints, rest_landmarks, bias, rng,
                     model: TrackerModel = TrackerModel()):
    """A Kinect v2 skeleton from the true pose.

    joints (18, 3) posed, world_rotations (18, 3, 3), rest_joints (18, 3), all camera
    space m; rest_landmarks name -> (3,) rest camera space; bias from
    :func:`tracker_bias`. Returns (name -> (3,) OpenCV m, info dict).
    """
    out = {}
    for name in sk.KINECT_V2_JOINTS:
        anchor, frame = _kinect_anchor(name)
        a, f = J[anchor], J[frame]
        if name == "Neck":
            rest_p = rest_joints[a] + 0.45 * (rest_joints[J["Head"]] - rest_joints[a])
        elif name in rest_landmarks:
            rest_p = rest_landmarks[name]
        else:
            rest_p = rest_joints[a]
        true_p = joints[a] + world_rotations[a] @ (rest_p - rest_joints[a])
        noise = rng.normal(0, _noise_sd(name) * model.noise_scale, 3)
        noise[2] *= model.depth_noise_factor
        out[name] = true_p + world_rotations[f] @ bias[name] + noise
    info = {"gross": None}
    if rng.random() < model.gross_probability:
        limb = sorted(_LIMBS)[int(rng.integers(len(_LIMBS)))]
        pivot, moved = _LIMBS[limb][int(rng.integers(2))]
        end = moved[-1] if limb.startswith("Leg") else moved[-3]   # foot / hand tip
        lever = out[end] - out[pivot]
        axis = np.cross(lever, rng.normal(0, 1, 3))
        offset = float(rng.uniform(*model.gross_offset))
        angle = 2 * np.degrees(np.arcsin(min(offset / (2 * np.linalg.norm(lever)), 1.0)))
        R = _axis_angle(axis, angle)
        for name in moved:
            out[name] = out[pivot] + R @ (out[name] - out[pivot])
        info["gross"] = {"limb": limb, "pivot": pivot, "end": end, "end_offset_m": round(offset, 4)}
    for name in ("HandTipLeft", "HandTipRight", "ThumbLeft", "ThumbRight"):
        if rng.random() < model.tip_dropout:
            del out[name]
    ours = sk.joints_from_kinect(out)
    info["mean_error_m"] = round(float(np.linalg.norm(ours - joints, axis=1).mean()), 5)
    return out, info


# ----------------------------------------------------------------------------------
# Scene layout

def _in_view(points, intr: Intrinsics, margin=8.0):
    z = points[:, 2]
    if z.min() < intr.depth_min + 0.1 or z.max() > intr.depth_max - 0.3:
        return False
    uv = intr.project(points)
    return bool(uv[:, 0].min() >= margin and uv[:, 0].max() <= intr.width - 1 - margin
                and uv[:, 1].min() >= margin and uv[:, 1].max() <= intr.height - 1 - margin)


#: A pose frame that cannot be wholly in view (raised hands of a tall subject under a
#: narrow sensor's view, in front of a wall) is placed with this fraction of its
#: vertices in the image or more (the rest cropped, as a real capture would: the hands
#: are dense, 10% of the vertices);
#: truth.json says the fraction ("in_view_fraction"). The first version's path (default
#: room, Kinect v2, drawn camera) keeps the rule that every vertex is in view.
MIN_IN_VIEW = 0.8
#: ... and every joint but the elbows and wrists must be in view.
_CORE_JOINTS = [J[n] for n in sk.JOINT_NAMES if not n.startswith(("Elbow", "Wrist"))]


def _fraction_in_view(points, intr: Intrinsics, margin=8.0):
    """Fraction of points inside the image (``margin`` px) and the depth range."""
    z = points[:, 2]
    uv = intr.project(points)
    ok = (z > intr.depth_min + 0.1) & (z < intr.depth_max - 0.3) & (uv[:, 0] >= margin) & \
        (uv[:, 0] <= intr.width - 1 - margin) & (uv[:, 1] >= margin) & \
        (uv[:, 1] <= intr.height - 1 - margin)
    return float(ok.mean())


def _turn(camera: Camera, angle_deg):
    """Camera-space rotation about the vertical by angle_deg (a turn to the subject's left)."""
    return _axis_angle(camera.up(), angle_deg)


def _layout_scene(body: Body, rng, intr, camera_override=None):
    """Camera, turntable distance and props for one capture.

    camera_override: dict of Camera fields (height, pitch_deg, roll_deg) replacing the
    drawn ones (the draws still happen, so the rest of the layout keeps its numbers).
    """
    camera = Camera(height=float(rng.uniform(0.85, 1.15)), pitch_deg=float(rng.uniform(1.0, 4.0)),
                    roll_deg=float(rng.uniform(-1.5, 1.5)))
    legacy = not camera_override and intr == KINECT_V2
    if camera_override:
        camera = Camera(**{**camera.__dict__, **camera_override})
    px = float(rng.uniform(-0.15, 0.15))
    extra = float(rng.uniform(0.0, 0.25))
    d = 2.0
    d_max = 3.4 if legacy else intr.depth_max - 0.9      # the first version's limit for v2
    while True:
        placed = _place(body, camera, px, d)
        c = placed.offset
        ok = all(_in_view((placed.vertices - c) @ _turn(camera, a).T + c, intr, 10)
                 for a in (0, 45, 90, 135))
        if ok or d > d_max:
            break
        d += 0.05
    if not ok and not legacy:
        raise DepthPoseError(
            f"a camera {camera.height:.2f} m high, pitched {camera.pitch_deg:.1f} deg down and "
            f"rolled {camera.roll_deg:.1f} deg does not see the whole turning subject anywhere "
            f"from 2.0 to {d_max:.1f} m; raise a tilted camera (--camera-height), tilt it less "
            "(--camera-tilt) or use a sensor with a wider view")
    d = d + extra
    wall = float(max(rng.uniform(3.5, 4.2), d + 1.0))
    if intr.depth_max < 4.5:                               # a short-range sensor sees its wall
        wall = max(min(wall, intr.depth_max - 0.25), d + 0.6)
    props = room_props(camera, wall, float(rng.uniform(-8, 8)))
    side = 1.0 if rng.random() < 0.5 else -1.0
    lateral = lambda z, frac: frac * z * np.tan(np.radians(33.0))  # noqa: E731
    zb = d + float(rng.uniform(0.2, 0.6))
    size = rng.uniform([0.35, 0.3, 0.35], [0.55, 0.55, 0.5])
    xb = side * min(float(rng.uniform(1.15, 1.4)), lateral(zb, 0.85))
    props.append(box_prop(camera, (px + xb, zb), size, float(rng.uniform(-30, 30))))
    zc = d + float(rng.uniform(0.1, 0.6))
    xc = -side * min(float(rng.uniform(1.2, 1.45)), lateral(zc, 0.85))
    props.append(chair_prop(camera, (px + xc, zc), float(rng.uniform(-40, 40) + 180 * (rng.random() < 0.3))))
    return camera, px, d, props


def _clear_of_props(verts_cam, camera, props, clearance=0.08):
    pw = camera.to_world(verts_cam)
    return all(box_distance(pw[::7], p).min() > clearance for p in props if "bounds_centre" in p.info)


# ----------------------------------------------------------------------------------
# Writing

def read_ply_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 m and (F, 3) int32 of a triangle PLY (results.read_mesh_ply)."""
    V, F = read_mesh_ply(path)
    return V, F.astype(np.int32)


def _write_npz(path: Path, **arrays):
    """np.savez with fixed zip timestamps, so the file is byte-identical run to run."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())


def _write_label(path: Path, labels):
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(labels, np.uint8)).save(path, format="PNG", compress_level=3)


def _r(a, nd=6):
    return np.round(np.asarray(a, np.float64), nd).tolist()


def _pose_json(pose: sk.Pose):
    return {"rotvecs": _r(Rotation.from_matrix(pose.rotations).as_rotvec(), 9),
            "root_translation": _r(pose.root_translation, 7)}


def _clearance_scene(props):
    """An open3d scene of the props other than the floor, for distance queries."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for p in props:
        if p.name == "floor":
            continue
        m = o3d.t.geometry.TriangleMesh()
        m.vertex.positions = o3d.core.Tensor(np.asarray(p.vertices, np.float32))
        m.triangle.indices = o3d.core.Tensor(np.asarray(p.faces, np.int32))
        scene.add_triangles(m)
    return scene


def _clear_of_room(verts_cam, scene, clearance):
    """Every 7th vertex at least ``clearance`` m from every prop (exact distance)."""
    import open3d as o3d

    d = scene.compute_distance(o3d.core.Tensor(np.asarray(verts_cam[::7], np.float32)),
                               nthreads=1).numpy()
    return bool(d.min() > clearance)


#: Pose-frame clearance to props (m): 8 cm in the rooms (a person keeps off furniture);
#: 3 mm in ``clutter``, whose props are meant to touch the subject.
_POSE_CLEARANCE = {"clutter": 0.003}


def write_synthetic_capture(out, seed: int = 0, turntable_frames: int = 60, pose_frames: int = 10,
                            height: float | None = None, build: float | None = None,
                            sex: str | None = None, sway_deg: float = 1.0,
                            noise=SENSOR_NOISE,
                            tracker: TrackerModel = TrackerModel(), clean_depth: bool = True,
                            overwrite: bool = False, body=None, room: str = "default",
                            sensor: str = "kinect_v2", camera_height: float | None = None,
                            camera_tilt: float | None = None,
                            camera_roll: float | None = None,
                            motion: str | None = None,
                            sway: Sway | None = None) -> tuple[Path, Path]:
    """Write capture ``out`` (CAPTURE_FORMAT.md) and its truth ``out.truth`` beside it.

    Subject parameters left None are drawn from the seed. ``body``: a library body
    (path of a library .npz, or a synth_library.LibraryBody) instead of a generated one
    (then height, build and sex must be None): its standard pose turns on the turntable
    (with ``sway_deg`` of sway through the generator's weights on its true joints; 0 for
    a rigid turn) and its other poses, cycled, are the pose frames, their true joints
    the library's. ``room``: one of synth_rooms.ROOMS. ``sensor``: a key of
    synth_scene.SENSORS (intrinsics and noise). ``noise``: the sensor's model by
    default, a NoiseModel / StructuredLightNoise of your own, or None for noise-free
    depth. camera_height (m), camera_tilt (deg, pitch down; negative looks up),
    camera_roll (deg) replace the drawn camera. ``motion``: a synth_motion.MOTIONS name:
    the pose frames are that motion at 30 fps (a depth video; one place and yaw for
    all frames; a library body moves its standard pose through the generator's weights
    on its true joints, as its turntable sway does). ``sway``: a poses.Sway (peak degrees
    of the arms, head and torso, peak weight shift in m) replacing ``sway_deg``'s mild
    arm and head sway (e.g. poses.ISSUE_15_SWAY: the sway people have on a turntable).
    Returns (capture folder, truth folder).
    """
    out = Path(out)
    truth_dir = out.with_name(out.name + ".truth")
    if turntable_frames < 1 or pose_frames < 0:
        raise DepthPoseError("turntable_frames must be >= 1 and pose_frames >= 0")
    if room not in ROOMS:
        raise DepthPoseError(f"room {room!r} is not one of {', '.join(ROOMS)}")
    if sensor not in SENSORS:
        raise DepthPoseError(f"sensor {sensor!r} is not one of {', '.join(SENSORS)}")
    if camera_height is not None and not 0.2 <= camera_height <= 3.0:
        raise DepthPoseError(f"camera height {camera_height} m is outside 0.2-3.0 m")
    if camera_tilt is not None and not -30.0 <= camera_tilt <= 60.0:
        raise DepthPoseError(f"camera tilt {camera_tilt} deg is outside -30 (up) .. 60 (down)")
    if camera_roll is not None and not -30.0 <= camera_roll <= 30.0:
        raise DepthPoseError(f"camera roll {camera_roll} deg is outside -30 .. 30")
    lib = None
    if body is not None:
        if height is not None or build is not None or sex is not None:
            raise DepthPoseError("height, build and sex describe a generated body; a library "
                                 "body (--body) has its own: leave them out")
        lib = body if isinstance(body, LibraryBody) else load_library_body(body)
    for folder in (out, truth_dir):
        if folder.exists():
            if not overwrite:
                raise DepthPoseError(f"{folder}: already exists; choose another OUT or pass "
                                     "--overwrite")
            shutil.rmtree(folder)
    spec = SENSORS[sensor]
    intr = spec.intrinsics
    if isinstance(noise, str) and noise == SENSOR_NOISE:
        noise = spec.noise
    if lib is None:
        params = _params(seed, height, build, sex)
        sbody = make_body(params)
    else:
        sbody = lib.body
        params = sbody.params
    override = {k: float(v) for k, v in (("height", camera_height), ("pitch_deg", camera_tilt),
                                         ("roll_deg", camera_roll)) if v is not None}
    camera, px, dist, props = _layout_scene(sbody, _rng(seed, "scene"), intr, override)
    rest = _place(sbody, camera, px, dist)
    if room != "default":
        stage = make_stage(camera, rest.vertices, rest.offset, intr.depth_max - 0.3)
        props = build_room(room, stage, _rng(seed, "room"), seed, intr)
    A0 = rest.body_to_camera
    renderer = Renderer(intr)
    static = [(p.vertices, p.faces, p.label) for p in props]
    noise_rng = _rng(seed, "noise")
    wiggle_phase = float(noise_rng.uniform(0, 2 * np.pi))
    bias = tracker_bias(seed, A0)
    tracker_log = []

    def render(seq, k, verts):
        meshes = static + [(verts, rest.faces, LABELS["body"])]
        rng = _rng(seed, "noise", (1 if seq == "turntable" else 2) * 100000 + k)
        clean, labels = renderer.render(meshes)         # labels: what each pixel centre sees
        if noise is None:
            depth = np.where((clean < intr.depth_min) | (clean > intr.depth_max), 0.0, clean)
        else:
            depth, _ = renderer.render(meshes, rng, noise, wiggle_phase)
        write_depth_png(out / seq / f"depth_{k:04d}.png", depth, intr)
        _write_label(truth_dir / seq / f"label_{k:04d}.png", labels)
        if clean_depth:
            write_depth_png(truth_dir / seq / f"depth_clean_{k:04d}.png", clean, intr)

    def skeleton(seq, k, joints, world, convention):
        kin, info = tracker_skeleton(joints, world, rest.joints, rest.landmarks, bias,
                                     _rng(seed, "tracker", (1 if seq == "turntable" else 2)
                                          * 100000 + k), tracker)
        write_skeleton(out / seq / f"skeleton_{k:04d}.json", kin, convention)
        tracker_log.append({"sequence": seq, "frame": k, "convention": convention, **info})

    # turntable
    if sway is None:
        sway_rot = to_camera_axes(sway_rotations(sbody.joints, turntable_frames,
                                                 _rng(seed, "turntable"), sway_deg), A0)
        sway_shift = np.zeros((turntable_frames, 3))
    else:
        local, shift = turntable_sway(sbody.joints, turntable_frames, _rng(seed, "turntable"),
                                      sway)
        sway_rot, sway_shift = to_camera_axes(local, A0), shift @ A0.T
    root = J["ShoulderCenter"]
    axis_point = rest.offset.copy()                       # on the floor under the body centre
    tt = []
    for k in range(turntable_frames):
        angle = 360.0 * k / turntable_frames
        G = _turn(camera, angle)
        g = axis_point - G @ axis_point
        rot = sway_rot[k].copy()
        rot[root] = G @ rot[root]
        pose = sk.Pose(rot, G @ (rest.joints[root] + sway_shift[k]) + g - rest.joints[root])
        joints, world = sk.forward_kinematics(rest.joints, pose)
        render("turntable", k, rest.posed(pose))
        if k == 0:
            skeleton("turntable", 0, joints, world, "kinect")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = G, g
        tt.append({"frame": k, "angle_deg": round(angle, 6), "transform": _r(T, 9),
                   "joints": _r(joints, 7), "pose": _pose_json(pose)})
    # pose frames
    up = camera.up()
    floor = camera.floor_plane()
    pose_entries = []
    legacy = room == "default" and sensor == "kinect_v2" and not override
    room_scene = None if room == "default" else _clearance_scene(props)
    clearance = _POSE_CLEARANCE.get(room, 0.08)
    video = None
    if motion is not None:
        from .motion import make_motion
        video = make_motion(motion, sbody.joints, pose_frames, seed)
    for i in range(pose_frames):
        rng = _rng(seed, "pose", 0 if video is not None else i)   # a video: one place, yaw
        if video is not None:
            name = motion
            local = to_camera_axes(video.local[i], A0)
            yaw = float(rng.uniform(-40, 40))
            local[root] = _axis_angle(up, yaw) @ local[root]
            shift = _axis_angle(up, yaw) @ A0 @ video.offset[i]
            base = rest.posed(sk.Pose(local, shift))
            base_joints = sk.forward_kinematics(rest.joints, sk.Pose(local, shift))[0]
        elif lib is None:
            name = POSE_NAMES[i % len(POSE_NAMES)]
            amount = float(rng.uniform(0.85, 1.1))
            local = to_camera_axes(build_pose(name, sbody.joints, rng, amount), A0)
            yaw = float(rng.uniform(-40, 40))
            local[root] = _axis_angle(up, yaw) @ local[root]
            shift = np.zeros(3)
            base = rest.posed(sk.Pose(local, shift))
            base_joints = sk.forward_kinematics(rest.joints, sk.Pose(local, shift))[0]
        else:
            kp = i % len(lib.pose_names)
            name = lib.pose_names[kp]
            yaw = float(rng.uniform(-20, 20))             # the library's poses face -y: keep near
            M = _axis_angle(up, yaw) @ A0
            base = lib.pose_vertices[kp] @ M.T + rest.offset
            base_joints = lib.pose_joints[kp] @ M.T + rest.offset
        lift = -(base @ floor[:3] + floor[3]).min() + 0.0005    # lowest point on the floor
        target_x, target_z = px + float(rng.uniform(-0.3, 0.3)), dist + float(rng.uniform(-0.1, 0.35))
        z0 = target_z
        best = None                       # off the legacy path: (fraction in view, t, verts)
        if video is not None and i > 0:   # a video stays where its first frame stands
            t = video_place + lift * up
            verts = base + t
            best = (_fraction_in_view(verts, intr), t, verts)
        else:
            for attempt in range(40):
                cw = camera.to_world(rest.joints[root][None])[0]
                t_world = np.array([target_x - cw[0], 0.0, target_z - cw[2]])
                t = camera.to_camera(t_world[None])[0] + lift * up
                verts = base + t
                clear = _clear_of_props(verts, camera, props) if room_scene is None \
                    else _clear_of_room(verts, room_scene, clearance)
                if _in_view(verts, intr) and clear:
                    best = (1.0, t, verts)
                    break
                if not legacy and clear and _in_view(base_joints[_CORE_JOINTS] + t, intr):
                    frac = _fraction_in_view(verts, intr)
                    if best is None or frac > best[0]:
                        best = (frac, t, verts)
                if legacy:
                    target_x = px + 0.7 * (target_x - px)
                    target_z += 0.05
                else:              # nearer and farther in turn (walls behind), toward the axis
                    target_x = px + 0.85 * (target_x - px)
                    target_z = z0 + 0.05 * ((attempt + 2) // 2) * (1 if attempt % 2 == 0 else -1)
            else:
                if legacy or best is None or best[0] < MIN_IN_VIEW:
                    raise DepthPoseError(
                        f"seed {seed}: could not place pose frame {i} ({name}) in view and clear "
                        "of the props; a tilted camera may need more height (--camera-height) or "
                        "less tilt (--camera-tilt)")
                _, t, verts = best                # a real capture crops a raised hand too
        if video is not None and i == 0:
            video_place = t - lift * up
        in_view = best[0] if best is not None else 1.0
        if lib is None or video is not None:
            pose = sk.Pose(local, t + shift)
            joints, world = sk.forward_kinematics(rest.joints, pose)
        else:
            pose = None
            joints = base_joints + t
            world = segment_rotations(rest.vertices, verts, rest.weights)
        render("poses", i, verts)
        skeleton("poses", i, joints, world, "opencv" if i % 2 == 0 else "kinect")
        write_mesh_ply(truth_dir / "poses" / f"mesh_{i:04d}.ply", verts, rest.faces)
        if not legacy:
            entry_extra = {"in_view_fraction": round(float(in_view), 4)}
        entry = {"frame": i, "name": name, "yaw_deg": round(yaw, 4), "joints": _r(joints, 7),
                 "pose": None if pose is None else _pose_json(pose),
                 "mesh": f"poses/mesh_{i:04d}.ply"}
        if lib is not None:
            entry["library_pose"] = name
        if not legacy:
            entry.update(entry_extra)
        pose_entries.append(entry)
    write_intrinsics(out / "intrinsics.json", intr)
    # truth
    write_mesh_ply(truth_dir / "rest_mesh.ply", rest.vertices, rest.faces)
    sv, sf = [], []
    n = 0
    for p in props:
        sv.append(p.vertices), sf.append(p.faces + n)
        n += len(p.vertices)
    write_mesh_ply(truth_dir / "scene.ply", np.concatenate(sv), np.concatenate(sf))
    _write_npz(truth_dir / "weights.npz", weights=rest.weights, rest_vertices=rest.vertices,
               faces=rest.faces, rest_joints=rest.joints)
    truth = {
        "format": TRUTH_FORMAT, "version": TRUTH_VERSION, "seed": int(seed),
        "skeleton": sk.SKELETON_NAME, "joint_names": list(sk.JOINT_NAMES),
        "capture": out.name,
        "subject": {"height_m": params.height, "build": params.build, "sex": params.sex,
                    "arm_angle_deg": params.arm_angle_deg},
        "intrinsics": intr.to_dict(),
        "camera": {"height_m": round(camera.height, 6), "pitch_down_deg": round(camera.pitch_deg, 6),
                   "roll_deg": round(camera.roll_deg, 6), "camera_to_level": _r(camera.R_cw, 9)},
        "floor_plane": _r(floor, 9), "up": _r(up, 9),
        "noise": None if noise is None else {**noise.to_dict(), "wiggle_phase": wiggle_phase},
        "rest_joints": _r(rest.joints, 7),
        "rest_landmarks": {k: _r(v, 7) for k, v in sorted(rest.landmarks.items())},
        "body_to_camera": _r(A0, 9), "body_offset": _r(rest.offset, 7),
        "vertices": int(len(rest.vertices)), "faces": int(len(rest.faces)),
        "turntable": {"frames": turntable_frames, "axis_point": _r(axis_point, 7),
                      "axis": _r(up, 9), "sway_deg": sway_deg, "per_frame": tt,
                      **({} if sway is None else {"sway": sway.__dict__})},
        "poses": pose_entries,
        "objects": [{"name": p.name, "label": p.label, **p.info} for p in props],
        "labels": LABELS,
        "tracker": {"model": tracker.__dict__ | {"gross_offset": list(tracker.gross_offset)},
                    "bias": {k: _r(v, 6) for k, v in bias.items()}, "frames": tracker_log},
        "room": room, "sensor": sensor,
        "body": ({"source": "synth"} if lib is None else
                 {"source": "library", "name": lib.name, "file": lib.path.name,
                  "poses": list(lib.pose_names),
                  "weights": "generator inverse-distance weights on the library's true joints "
                             + ("(they carry the turntable sway and the motion: the pose frames "
                                "are the standard pose moved by them)" if video is not None else
                                "(they carry the turntable sway only; the pose frames are the "
                                "library's own meshes)")}),
    }
    text = json.dumps(truth, indent=1, allow_nan=False)
    (truth_dir / "truth.json").write_text(text + "\n", encoding="utf-8")
    return out, truth_dir


# ----------------------------------------------------------------------------------
# Reading the truth

@dataclass(frozen=True)
class Truth:
    """Ground truth of a synthetic capture; camera space (OpenCV), metres.

    rest_vertices (V, 3), faces (F, 3), weights (V, 18), rest_joints (18, 3): standard
    pose, camera space of turntable frame 0. turntable_transforms (N, 4, 4) map that
    space to turntable frame k (the turn; sway is in turntable_poses);
    turntable_joints (N, 18, 3); pose_joints (P, 18, 3), pose_names (P,), floor_plane
    (4,) n.x + d = 0 with n up; info: the whole truth.json.

    ``poses[i]`` is the sk.Pose of pose frame i, or None when the subject is a library
    body posing (its pose frames are the library's own meshes, not an LBS of ours; a
    library body's motion video is an LBS of its standard pose, and has poses): use
    :meth:`pose_mesh` for the true surface and ``pose_joints`` for the joints. The
    weights of a library body are the generator's on its true joints (they carry the
    turntable sway only). ``info["room"]``, ``info["sensor"]``, ``info["body"]`` say
    how the capture was made.
    """

    root: Path
    capture: Path
    params: BodyParams
    intrinsics: Intrinsics
    floor_plane: np.ndarray
    rest_vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    rest_joints: np.ndarray
    turntable_transforms: np.ndarray
    turntable_joints: np.ndarray
    turntable_poses: tuple
    pose_joints: np.ndarray
    pose_names: tuple
    poses: tuple
    info: dict

    def posed_vertices(self, pose: sk.Pose) -> np.ndarray:
        """(V, 3) m: the true body in ``pose`` (LBS with the true weights)."""
        return linear_blend_skin(self.rest_vertices, self.weights, self.rest_joints, pose)

    def pose_mesh(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """The stored true mesh of pose frame i: (V, 3) m, (F, 3)."""
        return read_ply_mesh(self.root / self.info["poses"][i]["mesh"])

    def label(self, sequence: str, i: int) -> np.ndarray:
        """(H, W) uint8 label image of a frame (values in info["labels"])."""
        from PIL import Image

        with Image.open(self.root / sequence / f"label_{i:04d}.png") as img:
            return np.asarray(img).copy()


def _pose_from_json(d) -> sk.Pose:
    return sk.Pose(Rotation.from_rotvec(np.asarray(d["rotvecs"], float)).as_matrix(),
                   np.asarray(d["root_translation"], float))


def read_truth(path) -> Truth:
    """Load ``OUT.truth`` (or pass the capture ``OUT``: its truth beside it is used)."""
    path = Path(path)
    if not (path / "truth.json").is_file() and (path.with_name(path.name + ".truth")
                                                / "truth.json").is_file():
        path = path.with_name(path.name + ".truth")
    f = path / "truth.json"
    if not f.is_file():
        raise DepthPoseError(f"{f}: not found; pass the OUT.truth folder written by "
                             "`python -m depth_pose synth OUT`")
    info = json.loads(f.read_text(encoding="utf-8"))
    if info.get("format") != TRUTH_FORMAT:
        raise DepthPoseError(f"{f}: not a synthetic-capture truth file")
    with np.load(path / "weights.npz", allow_pickle=False) as z:
        W, V, F, RJ = z["weights"], z["rest_vertices"], z["faces"], z["rest_joints"]
    s = info["subject"]
    tt = info["turntable"]["per_frame"]
    return Truth(
        root=path, capture=path.with_name(info["capture"]),
        params=BodyParams(s["height_m"], s["build"], s["sex"], s["arm_angle_deg"]),
        intrinsics=Intrinsics(**info["intrinsics"]),
        floor_plane=np.asarray(info["floor_plane"]), rest_vertices=V, faces=F, weights=W,
        rest_joints=RJ,
        turntable_transforms=np.asarray([e["transform"] for e in tt]).reshape(-1, 4, 4),
        turntable_joints=np.asarray([e["joints"] for e in tt]).reshape(-1, sk.NUM_JOINTS, 3),
        turntable_poses=tuple(_pose_from_json(e["pose"]) for e in tt),
        pose_joints=np.asarray([e["joints"] for e in info["poses"]]).reshape(-1, sk.NUM_JOINTS, 3),
        pose_names=tuple(e["name"] for e in info["poses"]),
        poses=tuple(None if e.get("pose") is None else _pose_from_json(e["pose"])
                    for e in info["poses"]),
        info=info)
