"""Synthetic captures with ground truth (core/synth*.py): the data every later test uses.

The session fixtures ``synth_capture`` (capture folder, truth folder) and ``synth_truth``
live in conftest.py, for every test file. ``lib_capture`` and ``room_truths`` (here) use
the held-out library body tests/data/bodies/dev_teen.npz.
"""
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import SYNTH_POSES as POSES
from conftest import SYNTH_SEED as SEED
from conftest import SYNTH_TURNTABLE as TURNTABLE
from PIL import Image
from scipy import ndimage

from depth_pose.core import capture as cp
from depth_pose.core import skeleton as sk
from depth_pose.core import synth
from depth_pose.core.synth import scene as synth_scene
from depth_pose.core.errors import DepthPoseError
from depth_pose.core.synth.scene import LABELS, SENSORS, NoiseModel, Renderer, box_distance


def _o3d_scene(V, F):
    import open3d as o3d

    m = o3d.t.geometry.TriangleMesh()
    m.vertex.positions = o3d.core.Tensor(np.asarray(V, np.float32))
    m.triangle.indices = o3d.core.Tensor(np.asarray(F, np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(m)
    return scene


def _cast_depth(V, F, intr):
    """Independent ray cast of one mesh: (H, W) z in m, inf where no hit."""
    import open3d as o3d

    rays = intr.pixel_rays()
    r = np.zeros(rays.shape[:2] + (6,), np.float32)
    r[..., 3:5], r[..., 5] = rays, 1.0
    return _o3d_scene(V, F).cast_rays(o3d.core.Tensor(r))["t_hit"].numpy()


def _frame_meshes(truth):
    """(sequence, index, posed vertices) for a few turntable frames and every pose frame."""
    out = []
    for k in (0, 9):
        out.append(("turntable", k, truth.posed_vertices(truth.turntable_poses[k])))
    for i in range(POSES):
        out.append(("poses", i, truth.pose_mesh(i)[0]))
    return out


def test_reader_reads_every_frame_and_skeleton(synth_capture):
    capture = cp.open_capture(synth_capture[0])
    assert len(capture.turntable) == TURNTABLE and len(capture.poses) == POSES
    assert capture.intrinsics == cp.KINECT_V2
    conventions = set()
    for frame in capture.turntable + capture.poses:
        depth = capture.depth(frame)
        assert depth.shape == (424, 512)
        valid = depth[depth > 0]
        assert 0.85 < valid.size / depth.size <= 1.0        # floor, wall, body, props seen
        assert valid.min() >= 0.5 and valid.max() <= 4.5
        if frame.skeleton is not None:
            skel = capture.skeleton(frame)
            assert skel.valid.all() and not skel.dropped
            conventions.add(json.loads(frame.skeleton.read_text())["convention"])
    assert capture.turntable[0].skeleton is not None
    assert all(f.skeleton is not None for f in capture.poses)
    assert conventions == {"opencv", "kinect"}


def test_clean_depth_matches_raycast_of_true_mesh(synth_truth):
    """Noise-free depth (truth/…/depth_clean) equals a fresh cast of the true posed mesh
    at every body pixel, to the 1 mm quantisation."""
    intr = synth_truth.intrinsics
    for seq, k, V in _frame_meshes(synth_truth):
        t = _cast_depth(V, synth_truth.faces, intr)
        body = np.isfinite(t) & (synth_truth.label(seq, k) == LABELS["body"])
        clean = np.asarray(Image.open(synth_truth.root / seq / f"depth_clean_{k:04d}.png"),
                           np.float64) * intr.depth_scale
        assert body.sum() > 5000
        assert np.abs(clean[body] - t[body]).max() <= 0.0005 + 1e-6


def test_noisy_depth_agrees_with_raycast_within_noise_model(synth_capture, synth_truth):
    """Noisy depth vs the fresh cast, inside the body (2 px from its outline and from
    depth jumps of itself, where mixed pixels belong): the
    noise model gives axial s.d. 1.6-2.4 mm at 1.8-2.7 m (x <= 2.2 at grazing angles),
    +-1 mm wiggle, 0.2 px jitter: robust s.d. 1.2-4 mm, bias < 1.5 mm, 99% within 15 mm."""
    capture = cp.open_capture(synth_capture[0])
    intr = capture.intrinsics
    for seq, k, V in _frame_meshes(synth_truth):
        t = _cast_depth(V, synth_truth.faces, intr)
        frames = capture.turntable if seq == "turntable" else capture.poses
        d = capture.depth(frames[k]).astype(np.float64)
        tf = np.where(np.isfinite(t), t, 9.0)      # away from outlines and self-occlusions
        interior = ndimage.binary_erosion(np.isfinite(t), iterations=2) & \
            (ndimage.maximum_filter(tf, 5) - ndimage.minimum_filter(tf, 5) < 0.03)
        r = (d - t)[interior & (d > 0)]
        med = np.median(r)
        sd = 1.4826 * np.median(np.abs(r - med))
        assert (d[interior] > 0).mean() > 0.97, (seq, k)
        assert abs(med) < 0.0015, (seq, k, med)
        assert 0.0012 < sd < 0.004, (seq, k, sd)
        assert (np.abs(r) > 0.015).mean() < 0.01, (seq, k)


def test_noise_has_mixed_pixels_and_dropouts(synth_capture, synth_truth):
    """Kinect-like artefacts exist: values between body and background at the body's
    outline (mixed pixels) and holes inside the image."""
    capture = cp.open_capture(synth_capture[0])
    intr = capture.intrinsics
    V, F = synth_truth.pose_mesh(0)
    t = _cast_depth(V, F, intr)
    body = np.isfinite(t)
    ring = ndimage.binary_dilation(body, iterations=1) & ~ndimage.binary_erosion(body, iterations=1)
    d = capture.depth(capture.poses[0]).astype(np.float64)
    clean = np.asarray(Image.open(synth_truth.root / "poses" / "depth_clean_0000.png"),
                       np.float64) * intr.depth_scale
    near = ndimage.minimum_filter(np.where(clean > 0, clean, 9), 3)
    far = ndimage.maximum_filter(clean, 3)
    between = ring & (d > near + 0.03) & (d < far - 0.03)
    assert between.sum() > 50                         # flying pixels on the outline
    holes = (d == 0) & (clean > 0)
    assert 0.002 < holes.mean() < 0.1


def test_true_joints_inside_body(synth_truth):
    """Every rest joint at least 5 mm inside the closed rest mesh; posed joints inside
    the posed meshes (LBS may thin a bent knee: 2 mm)."""
    import open3d as o3d

    sd = _o3d_scene(synth_truth.rest_vertices, synth_truth.faces).compute_signed_distance(
        o3d.core.Tensor(synth_truth.rest_joints.astype(np.float32))).numpy()
    assert sd.max() < -0.005, dict(zip(sk.JOINT_NAMES, np.round(sd * 1000, 1)))
    for i in range(POSES):
        V, F = synth_truth.pose_mesh(i)
        sd = _o3d_scene(V, F).compute_signed_distance(
            o3d.core.Tensor(synth_truth.pose_joints[i].astype(np.float32))).numpy()
        assert sd.max() < -0.002, (synth_truth.pose_names[i], np.round(sd * 1000, 1))


def test_body_is_closed_one_component(synth_truth):
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(synth_truth.rest_vertices),
                                     o3d.utility.Vector3iVector(synth_truth.faces))
    # closed: every edge has exactly two faces (open3d's is_watertight adds a slow
    # self-intersection test; the generator's own check of it passed on these bodies)
    assert mesh.is_edge_manifold(allow_boundary_edges=False) and mesh.is_vertex_manifold()
    assert len(mesh.cluster_connected_triangles()[1]) == 1
    V, F = len(synth_truth.rest_vertices), len(synth_truth.faces)
    assert V - F / 2 == 2                             # Euler characteristic 2: a sphere
    assert 15000 <= V <= 25000
    # the body stands on the floor: lowest point 0-2 mm above it
    n, d = synth_truth.floor_plane[:3], synth_truth.floor_plane[3]
    assert 0.0 <= (synth_truth.rest_vertices @ n + d).min() < 0.002
    top = (synth_truth.rest_vertices @ n + d).max()
    assert abs(top - synth_truth.params.height) < 0.01


def test_weights_and_posed_meshes_consistent(synth_truth):
    W = synth_truth.weights
    assert W.shape == (len(synth_truth.rest_vertices), sk.NUM_JOINTS)
    assert np.allclose(W.sum(1), 1, atol=1e-5) and (W >= 0).all()
    assert (np.count_nonzero(W, axis=1) <= 4).all()
    n, d = synth_truth.floor_plane[:3], synth_truth.floor_plane[3]
    for i in range(POSES):
        V, _ = synth_truth.pose_mesh(i)
        assert np.abs(synth_truth.posed_vertices(synth_truth.poses[i]) - V).max() < 1e-5
        assert 0.0 <= (V @ n + d).min() < 0.002       # feet on the floor
        uv = synth_truth.intrinsics.project(V)       # whole body in view
        assert uv.min() >= 0 and uv[:, 0].max() < 512 and uv[:, 1].max() < 424


def test_bone_lengths_of_posed_joints_equal_rest(synth_truth):
    rest = sk.bone_lengths(synth_truth.rest_joints)
    for joints in list(synth_truth.turntable_joints) + list(synth_truth.pose_joints):
        assert np.abs(sk.bone_lengths(joints) - rest).max() < 1e-5
    # FK of the stored poses reproduces the stored joints
    for pose, joints in zip(synth_truth.poses, synth_truth.pose_joints):
        assert np.abs(sk.forward_kinematics(synth_truth.rest_joints, pose)[0] - joints).max() < 1e-5
    # turntable: the rigid turn moves the torso joints (sway only moves arms and head)
    for T, joints in zip(synth_truth.turntable_transforms, synth_truth.turntable_joints):
        torso = [sk.JOINT_INDEX[n] for n in ("ShoulderCenter", "Spine", "HipCenter", "HipLeft")]
        moved = synth_truth.rest_joints[torso] @ T[:3, :3].T + T[:3, 3]
        assert np.abs(moved - joints[torso]).max() < 1e-5


def test_scene_has_floor_wall_box_chair(synth_truth):
    for seq, k in (("turntable", 0), ("poses", 0), ("poses", POSES - 1)):
        lab = synth_truth.label(seq, k)
        for name in ("body", "floor", "wall", "box", "chair"):
            assert (lab == LABELS[name]).sum() > 500, (seq, k, name)
    # floor pixels of the clean depth lie on the truth floor plane
    intr = synth_truth.intrinsics
    clean = np.asarray(Image.open(synth_truth.root / "turntable" / "depth_clean_0000.png"),
                       np.float64) * intr.depth_scale
    floor = np.where(synth_truth.label("turntable", 0) == LABELS["floor"], clean, 0)
    P = intr.back_project(floor)
    assert np.abs(P @ synth_truth.floor_plane[:3] + synth_truth.floor_plane[3]).max() < 0.003
    # the camera looks slightly down: the floor normal is not the camera's -y
    assert 0.5 < np.degrees(np.arccos(-synth_truth.floor_plane[1])) < 8


def test_same_seed_same_files_other_seed_other_body(synth_capture, synth_truth, tmp_path):
    """Same seed: byte-identical files. Turntable length only changes the turn angles,
    so pose frames 0-2 equal those of the session capture."""
    a = synth.write_synthetic_capture(tmp_path / "a", seed=SEED, turntable_frames=1, pose_frames=2)
    b = synth.write_synthetic_capture(tmp_path / "b", seed=SEED, turntable_frames=1, pose_frames=2)
    for x, y in zip(a, b):
        files = sorted(p.relative_to(x) for p in x.rglob("*") if p.is_file())
        assert files == sorted(p.relative_to(y) for p in y.rglob("*") if p.is_file())
        for f in files:
            if f.name == "truth.json":
                continue                      # names its own capture folder ("a" vs "b")
            assert (x / f).read_bytes() == (y / f).read_bytes(), f
    ta, tb = json.loads((a[1] / "truth.json").read_text()), json.loads((b[1] / "truth.json").read_text())
    ta["capture"] = tb["capture"]
    assert ta == tb
    for i in range(2):
        for name in (f"poses/depth_{i:04d}.png", f"poses/skeleton_{i:04d}.json"):
            assert (a[0] / name).read_bytes() == (synth_capture[0] / name).read_bytes()
    assert (a[1] / "rest_mesh.ply").read_bytes() == (synth_capture[1] / "rest_mesh.ply").read_bytes()
    other = synth.synthetic_body(seed=SEED + 1)
    assert other.params != synth_truth.params
    extent = lambda V: np.ptp(V, axis=0)  # noqa: E731
    assert np.abs(extent(other.vertices) - extent(synth_truth.rest_vertices)).max() > 0.01


def test_tracker_error_in_designed_range(synth_capture, synth_truth):
    """The designed error (core/synth.py docstring): per-frame mean over the 18 joints
    25-55 mm without a gross error, <= 80 mm with one; 33-52 mm over many frames;
    wrists/ankles/feet worse than the torso; hips biased upward; ~30% gross frames."""
    capture = cp.open_capture(synth_capture[0])
    frames = [(capture.turntable[0], synth_truth.turntable_joints[0])]
    frames += [(f, synth_truth.pose_joints[f.index]) for f in capture.poses]
    log = synth_truth.info["tracker"]["frames"]
    for (frame, truth), entry in zip(frames, log):
        err = np.linalg.norm(capture.skeleton(frame).joints - truth, axis=1).mean()
        assert abs(err - entry["mean_error_m"]) < 1e-4
        assert 0.025 < err < (0.08 if entry["gross"] else 0.055), (frame.depth, err)
    # the statistics, on 300 frames of the tracker model alone
    lm = {k: np.asarray(v) for k, v in synth_truth.info["rest_landmarks"].items()}
    A = np.asarray(synth_truth.info["body_to_camera"])
    errs, gross, per = [], [], []
    up = A @ np.array([0, 1.0, 0])                    # body up in rest camera space
    hip_up = []
    for n in range(300):
        bias = synth.tracker_bias(n // 100, A)
        pose = synth_truth.poses[n % POSES]
        joints, world = sk.forward_kinematics(synth_truth.rest_joints, pose)
        kin, info = synth.tracker_skeleton(joints, world, synth_truth.rest_joints, lm, bias,
                                           np.random.default_rng([99, n]))
        e = np.linalg.norm(sk.joints_from_kinect(kin) - joints, axis=1)
        errs.append(e.mean()), gross.append(info["gross"] is not None), per.append(e)
        hl = sk.JOINT_INDEX["HipLeft"]
        hip_up.append((world[sk.JOINT_INDEX["HipCenter"]] @ up) @ (kin["HipLeft"] - joints[hl]))
    errs, gross, per = np.array(errs), np.array(gross), np.array(per)
    assert 0.22 < gross.mean() < 0.38
    assert 0.033 < errs.mean() < 0.052
    assert 0.03 < errs[~gross].mean() < 0.048
    assert errs[gross].mean() > errs[~gross].mean() + 0.005
    clean = per[~gross].mean(0)
    J = sk.JOINT_INDEX
    torso = clean[[J["ShoulderCenter"], J["Spine"], J["Head"]]].mean()
    ends = clean[[J["WristLeft"], J["WristRight"], J["FootLeft"], J["FootRight"]]].mean()
    assert 0.015 < torso < 0.035 and ends > 1.3 * torso
    assert 0.02 < np.mean(hip_up) < 0.08                # Kinect's hips sit too high


def test_body_parameters_change_the_body():
    thin = synth.synthetic_body(seed=1, height=1.8, build=0.0, sex="male")
    heavy = synth.synthetic_body(seed=1, height=1.8, build=1.0, sex="male")
    female = synth.synthetic_body(seed=1, height=1.6, build=0.5, sex="female")

    def volume(b):
        V, F = b.vertices, b.faces
        return abs(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6)

    def stature(b):
        n = b.camera.up()
        h = b.vertices @ n + b.camera.height
        return h.max() - h.min()

    assert volume(heavy) > 1.45 * volume(thin)
    assert abs(stature(thin) - 1.8) < 0.01 and abs(stature(female) - 1.6) < 0.01
    # female proportions: hip joints wider relative to shoulder joints
    J = sk.JOINT_INDEX

    def hip_to_shoulder(b):
        j = b.joints
        return np.linalg.norm(j[J["HipLeft"]] - j[J["HipRight"]]) / \
            np.linalg.norm(j[J["ShoulderLeft"]] - j[J["ShoulderRight"]])

    assert hip_to_shoulder(female) > 1.1 * hip_to_shoulder(thin)
    assert 0.04 < volume(female) < 0.12 and 0.04 < volume(thin) < volume(heavy) < 0.16  # m^3


def test_noise_model_numbers():
    nm = NoiseModel()
    assert 0.0012 < nm.axial_sigma(np.array(2.0), np.array(1.0)) < 0.002
    assert 0.0025 < nm.axial_sigma(np.array(3.0), np.array(1.0)) < 0.0032


# ---- library bodies, rooms, cameras, sensors (issue 10, part 4) -------------------------

TEEN = Path(__file__).parent / "data" / "bodies" / "dev_teen.npz"
LIB_TURNTABLE, LIB_POSES = 12, 3


def _rigid_fit(a, b):
    """R, t minimising |R a + t - b| over rows (Kabsch), and the max residual (m)."""
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    R = vt.T @ np.diag([1, 1, d]) @ u.T
    t = cb - R @ ca
    return R, t, np.abs(a @ R.T + t - b).max()


@pytest.fixture(scope="session")
def lib_capture(tmp_path_factory):
    """dev_teen (held-out library body) in the default room, Kinect v2 noise."""
    root = tmp_path_factory.mktemp("synth_lib")
    cap, tr = synth.write_synthetic_capture(root / "teen", seed=3, turntable_frames=LIB_TURNTABLE,
                                            pose_frames=LIB_POSES, body=TEEN)
    return cap, synth.read_truth(tr)


@pytest.fixture(scope="session")
def room_truths(tmp_path_factory):
    """One noise-free turntable frame and one pose frame of dev_teen per room preset."""
    root = tmp_path_factory.mktemp("synth_rooms")
    out = {}
    for room in ("corridor", "living", "clutter", "two_people", "random"):
        cap, tr = synth.write_synthetic_capture(root / room, seed=11, turntable_frames=1,
                                                pose_frames=1, body=TEEN, room=room, noise=None)
        out[room] = (cap, synth.read_truth(tr))
    return out


def test_library_capture_reads_and_matches_its_mesh(lib_capture):
    """Reads with open_capture; the noise-free depth is a cast of the true mesh to 0.5 mm
    on body pixels; the noisy depth within the Kinect v2 model there (as for synth bodies)."""
    cap_dir, truth = lib_capture
    capture = cp.open_capture(cap_dir)
    assert len(capture.turntable) == LIB_TURNTABLE and len(capture.poses) == LIB_POSES
    assert capture.intrinsics == cp.KINECT_V2
    intr = truth.intrinsics
    frames = [("turntable", k, truth.posed_vertices(truth.turntable_poses[k])) for k in (0, 5)]
    frames += [("poses", i, truth.pose_mesh(i)[0]) for i in range(LIB_POSES)]
    for seq, k, V in frames:
        t = _cast_depth(V, truth.faces, intr)
        lab = truth.label(seq, k)
        body = np.isfinite(t) & (lab == LABELS["body"])
        assert body.sum() > 4000, (seq, k)
        assert ((lab == LABELS["body"]) & ~np.isfinite(t)).sum() == 0
        clean = np.asarray(Image.open(truth.root / seq / f"depth_clean_{k:04d}.png"),
                           np.float64) * intr.depth_scale
        assert np.abs(clean[body] - t[body]).max() <= 0.0005 + 1e-6
        d = capture.depth((capture.turntable if seq == "turntable" else capture.poses)[k])
        tf = np.where(np.isfinite(t), t, 9.0)
        interior = ndimage.binary_erosion(np.isfinite(t), iterations=2) & \
            (ndimage.maximum_filter(tf, 5) - ndimage.minimum_filter(tf, 5) < 0.03) & (d > 0)
        r = (d - t)[interior]
        assert abs(np.median(r)) < 0.0015 and 1.4826 * np.median(np.abs(r - np.median(r))) < 0.004


def test_library_truth_joints_are_the_librarys(lib_capture):
    """Rest joints and mesh are the library's standard pose, pose-frame joints and meshes
    its other poses, each moved rigidly (to 0.01 mm); poses are None; feet on the floor."""
    _, truth = lib_capture
    with np.load(TEEN) as z:
        LV, LJ = z["vertices"].astype(float), z["joints"].astype(float)
        names = list(z["pose_names"])
    R, t, err = _rigid_fit(LJ[0], truth.rest_joints)
    assert err < 1e-5
    assert np.abs(LV[0] @ R.T + t - truth.rest_vertices).max() < 1e-5
    assert truth.info["body"]["source"] == "library"
    assert truth.params.height == pytest.approx(1.641, abs=0.002)
    n, d = truth.floor_plane[:3], truth.floor_plane[3]
    for i in range(LIB_POSES):
        k = 1 + i % (len(names) - 1)
        assert truth.pose_names[i] == names[k] and truth.poses[i] is None
        R, t, err = _rigid_fit(LJ[k], truth.pose_joints[i])
        assert err < 1e-5
        V, _ = truth.pose_mesh(i)
        assert np.abs(LV[k] @ R.T + t - V).max() < 1e-5
        assert 0.0 <= (V @ n + d).min() < 0.002                   # lowest point on the floor
    # the tracker stays in its designed range on a body it was not built on
    capture = cp.open_capture(lib_capture[0])
    for f in capture.poses:
        e = np.linalg.norm(capture.skeleton(f).joints - truth.pose_joints[f.index], axis=1).mean()
        assert 0.02 < e < 0.09, e


def test_rooms_render_their_props_and_keep_the_subject_visible(room_truths):
    """Each preset's props are seen with their labels; the subject is at least 85% unoccluded
    (pixels where it is the nearest surface / pixels its own cast covers)."""
    want = {"corridor": ["wall", "floor"],
            "living": ["wall", "curtain", "shelf", "door", "door_frame"],
            "clutter": ["box", "bag", "chair"], "two_people": ["person", "box"], "random": ["wall"]}
    for room, (cap, truth) in room_truths.items():
        assert truth.info["room"] == room
        for seq, k, V in (("turntable", 0, truth.posed_vertices(truth.turntable_poses[0])),
                          ("poses", 0, truth.pose_mesh(0)[0])):
            lab = truth.label(seq, k)
            for name in want[room]:
                assert (lab == LABELS[name]).sum() > 300, (room, seq, name)
            own = np.isfinite(_cast_depth(V, truth.faces, truth.intrinsics))
            assert (lab[own] == LABELS["body"]).mean() > 0.85, (room, seq)
    walls = [o for o in room_truths["corridor"][1].info["objects"] if o["name"] == "wall"]
    assert len(walls) == 3 and 12 <= abs(walls[0]["yaw_deg"]) <= 30   # back wall turned
    assert all(4 <= abs(w["angle_deg"]) <= 15 for w in walls[1:])       # side walls off-axis
    lab = room_truths["living"][1].label("turntable", 0)
    assert (lab[:, [0, -1]] == LABELS["curtain"]).any()          # the curtain reaches a border


def test_clutter_touches_the_feet_and_the_chair_is_near(room_truths):
    """Box and bag 0.2-1 cm from the turning body's feet at the closest turn angle (never
    inside), the chair within 10 cm; distances to each prop's bounding box."""
    truth = room_truths["clutter"][1]
    cam = truth.info["camera"]
    R_cw = np.asarray(cam["camera_to_level"])
    up = np.asarray(truth.info["up"])
    axis = np.asarray(truth.info["turntable"]["axis_point"])
    V = truth.rest_vertices
    best = {}
    for a in np.arange(0, 360, 2.0):
        r = np.radians(a)
        K = np.array([[0, -up[2], up[1]], [up[2], 0, -up[0]], [-up[1], up[0], 0]])
        G = np.eye(3) + np.sin(r) * K + (1 - np.cos(r)) * K @ K
        W = ((V - axis) @ G.T + axis) @ R_cw.T
        for o in truth.info["objects"]:
            if o["name"] in ("box", "bag", "chair"):
                dist = box_distance(W, SimpleNamespace(info=o)).min()
                best[o["name"]] = min(best.get(o["name"], 9.0), dist)
    assert 0.0 < best["box"] < 0.012 and 0.0 < best["bag"] < 0.012, best
    assert 0.0 < best["chair"] < 0.10, best


def test_two_people_tracker_on_the_subject(room_truths):
    cap, truth = room_truths["two_people"]
    capture = cp.open_capture(cap)
    other = [o for o in truth.info["objects"] if o["name"] == "person"][0]
    R_cw = np.asarray(truth.info["camera"]["camera_to_level"])
    other_centre = np.asarray(other["bounds_centre"]) @ R_cw          # world -> camera
    for frames, joints in ((capture.turntable[:1], truth.turntable_joints),
                           (capture.poses, truth.pose_joints)):
        for f in frames:
            kin = capture.skeleton(f).joints
            assert np.linalg.norm(kin - joints[f.index], axis=1).mean() < 0.09
            assert np.linalg.norm(kin.mean(0) - other_centre) > 0.6
    assert 0.85 <= other["distance_m"] <= 1.5


@pytest.mark.parametrize("height, tilt, roll", [(1.9, 25.0, 4.0), (0.4, -8.0, 0.0)])
def test_tilted_and_low_camera_floor_plane(tmp_path, height, tilt, roll):
    """The truth floor plane is the rendered floor: a plane fitted to the floor-labelled
    pixels of the clean depth is within 0.5 deg and 5 mm of it."""
    cap, tr = synth.write_synthetic_capture(tmp_path / "c", seed=5, turntable_frames=1,
                                            pose_frames=1,
                                            body=TEEN, camera_height=height, camera_tilt=tilt,
                                            camera_roll=roll, noise=None)
    truth = synth.read_truth(tr)
    assert truth.info["camera"]["pitch_down_deg"] == tilt
    intr = truth.intrinsics
    clean = np.asarray(Image.open(tr / "poses" / "depth_clean_0000.png"),
                       np.float64) * intr.depth_scale
    lab = truth.label("poses", 0)
    P = intr.back_project(np.where(lab == LABELS["floor"], clean, 0))
    assert len(P) > 5000
    c = P.mean(0)
    n = np.linalg.svd(P - c, full_matrices=False)[2][2]
    n = n if n @ truth.floor_plane[:3] > 0 else -n
    assert np.degrees(np.arccos(np.clip(n @ truth.floor_plane[:3], -1, 1))) < 0.5
    assert abs(c @ truth.floor_plane[:3] + truth.floor_plane[3]) < 0.005
    assert abs(truth.floor_plane[3] - height) < 1e-9
    # the whole body is in view in the pose frame
    uv = intr.project(truth.pose_mesh(0)[0])
    assert uv.min() >= 0 and uv[:, 0].max() < intr.width and uv[:, 1].max() < intr.height


def _flat_wall(z, seed, sensor):
    s = SENSORS[sensor]
    V = np.array([[-9, -9, z], [9, -9, z], [9, 9, z], [-9, 9, z]], float)
    depth, _ = Renderer(s.intrinsics).render([(V, np.array([[0, 2, 1], [0, 3, 2]]), 3)],
                                              np.random.default_rng(seed), s.noise)
    H, W = depth.shape
    return depth[H // 2 - 40:H // 2 + 40, W // 2 - 40:W // 2 + 40], s


def test_kinect_v1_noise_on_a_flat_wall_at_3m():
    """Khoshelham & Elberink 2012: s.d. 1.4e-3..2.8e-3 z^2 (12.6-25 mm at 3 m); every value
    on a level of the 1/8 px disparity quantisation (steps z^2 / (f b) / 8, ~2.9 cm)."""
    patch, s = _flat_wall(3.0, 0, "kinect_v1")
    z = patch[patch > 0]
    assert z.size > 0.97 * patch.size
    assert 1.4e-3 * 9 < z.std() < 2.8e-3 * 9
    assert abs(z.std() - s.noise.axial_sigma(3.0, s.intrinsics.fx)) < 0.15 * z.std()
    levels = s.noise.depth_levels(s.intrinsics.fx, 2.5, 3.5)
    assert np.abs(z[:, None] - levels[None]).min(1).max() < 1e-6
    assert 0.026 < np.diff(levels)[np.searchsorted(levels, 3.0)] < 0.031
    assert 2 <= len(np.unique(np.round(z, 4))) <= 7                    # a 2-5 cm thick "plane"


def test_azure_noise_on_a_flat_wall_at_2m():
    """Tolgyessy et al. 2021: ~1-2 mm random error at 1-3 m."""
    patch, s = _flat_wall(2.0, 1, "azure_nfov")
    z = patch[patch > 0]
    assert 0.0005 < z.std() < 0.002 and abs(np.median(z) - 2.0) < 0.002


def test_kinect_v1_capture_has_its_intrinsics_quantisation_and_shadows(tmp_path):
    """A Kinect v1 capture writes v1's intrinsics.json; its depth PNG values sit on the
    disparity levels (to the 1 mm PNG rounding); the projector (+x of the camera) leaves
    no-reading shadows on the left of the body, not on its right."""
    cap, tr = synth.write_synthetic_capture(tmp_path / "v1", seed=2, turntable_frames=1,
                                            pose_frames=1, body=TEEN, sensor="kinect_v1")
    capture = cp.open_capture(cap)
    assert capture.intrinsics == synth_scene.KINECT_V1
    assert json.loads((cap / "intrinsics.json").read_text())["width"] == 640
    truth = synth.read_truth(tr)
    d = capture.depth(capture.turntable[0]).astype(np.float64)
    assert d.shape == (480, 640)
    nm = SENSORS["kinect_v1"].noise
    levels = nm.depth_levels(525.0, 0.5, 5.0)
    v = np.unique(d[d > 0])
    assert np.abs(v[:, None] - levels[None]).min(1).max() <= 0.0005 + 1e-6
    body = truth.label("turntable", 0) == LABELS["body"]
    left = ndimage.binary_dilation(body, np.ones((1, 7)), origin=(0, 3)) & ~body
    right = ndimage.binary_dilation(body, np.ones((1, 7)), origin=(0, -3)) & ~body
    assert (d[left] == 0).mean() > 2 * (d[right] == 0).mean() + 0.05


def test_new_options_deterministic_and_checked(tmp_path):
    kw = dict(seed=4, turntable_frames=1, pose_frames=1, body=TEEN, room="random",
              sensor="kinect_v1")
    a, _ = synth.write_synthetic_capture(tmp_path / "a", **kw)
    b, _ = synth.write_synthetic_capture(tmp_path / "b", **kw)
    for f in sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file()):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    with pytest.raises(DepthPoseError, match="room"):
        synth.write_synthetic_capture(tmp_path / "c", room="attic")
    with pytest.raises(DepthPoseError, match="library body"):
        synth.write_synthetic_capture(tmp_path / "c", body=TEEN, height=1.7)
    with pytest.raises(DepthPoseError, match="not found"):
        synth.write_synthetic_capture(tmp_path / "c", body=tmp_path / "none.npz")


def test_child_body_has_child_proportions():
    """1.05 m: closed, one piece, stature to 1 cm, joints 5 mm inside; hips lower
    (sitting-height ratio ~0.56 vs the adult 0.52: hip joint under 0.47 of stature, the
    generator's adults 0.507) and a larger head (top of head to neck base > 0.2 of stature,
    adults ~0.185)."""
    import open3d as o3d

    b = synth.synthetic_body(seed=1, height=1.05)
    n = b.camera.up()
    h = b.vertices @ n + b.camera.height
    jh = b.joints @ n + b.camera.height
    assert abs(h.max() - h.min() - 1.05) < 0.01
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(b.vertices),
                                     o3d.utility.Vector3iVector(b.faces))
    assert mesh.is_edge_manifold(allow_boundary_edges=False)
    assert len(mesh.cluster_connected_triangles()[1]) == 1
    sd = _o3d_scene(b.vertices, b.faces).compute_signed_distance(
        o3d.core.Tensor(b.joints.astype(np.float32))).numpy()
    assert sd.max() < -0.005
    J = sk.JOINT_INDEX
    assert jh[J["HipLeft"]] / 1.05 < 0.47
    assert (1.05 - jh[J["ShoulderCenter"]]) / 1.05 > 0.2


def test_cli_synth_with_the_new_options(tmp_path):
    from depth_pose import cli

    out = tmp_path / "cli"
    rc = cli.main(["synth", str(out), "--body", str(TEEN), "--room", "clutter", "--sensor",
                   "azure_nfov", "--low-camera", "--no-noise", "--no-sway",
                   "--turntable-frames", "1", "--pose-frames", "1", "--seed", "2"])
    assert rc == 0
    info = json.loads((tmp_path / "cli.truth" / "truth.json").read_text())
    assert info["camera"]["height_m"] == 0.4 and info["camera"]["pitch_down_deg"] == -8.0
    assert info["sensor"] == "azure_nfov" and info["room"] == "clutter" and info["noise"] is None
    assert info["turntable"]["sway_deg"] == 0.0 and info["body"]["name"] == "dev_teen"
    assert cp.open_capture(out).intrinsics == synth_scene.AZURE_NFOV


def test_kinect_v1_depth_steps_match_the_real_kinect_v1_frame():
    """The disparity quantisation (f b = 525 px * 7.5 cm, 1/8 px; from the sensor's
    published numbers, not fitted) gives the depth steps of the real Kinect v1 frame in
    tests/data/five_people to 10% at 2, 3 and 4 m (measured 13 / 28 / 49 mm there)."""
    d = np.asarray(Image.open(Path(__file__).parent / "data" / "five_people" / "depth_mm.png"),
                   np.float64)
    s = SENSORS["kinect_v1"]
    for z in (2.0, 3.0, 4.0):
        v = np.unique(d[(d >= z * 1000) & (d < z * 1000 + 200)])
        real = np.median(np.diff(v)) / 1000
        levels = s.noise.depth_levels(s.intrinsics.fx, z - 0.2, z + 0.2)
        model = np.diff(levels)[np.searchsorted(levels, z)]
        assert abs(real / model - 1) < 0.1, (z, real, model)
