"""Issue 11: what the viewport shows, after Import -> Reconstruct -> Rig -> Fit through
``bpy.ops``, on a capture whose camera is raised and tilted (1.3 m up, 15 deg down) and
whose subject is a held-out library body (dev_teen, never used to calibrate).

Everything is measured on the evaluated objects (depsgraph, ``evaluated_get``, world
matrices; the clouds as the points their Geometry Nodes modifier draws): on every pose
frame the fitted body lies on the shown depth points; the clouds, the scan and the rig
share one camera-to-world transform, with the floor at z = 0; the armature's joints are
where the subject's are. The first version of the add-on left the body 0.9 m above its
points (1% of its vertices within 2 cm).
"""
from __future__ import annotations

import contextlib
import importlib
import io
from pathlib import Path

import numpy as np
import pytest

from depth_pose.core import skeleton as sk
from depth_pose.core import world

POSE_FRAMES = 3
TURNTABLE_FRAMES = 16           # enough views for reconstruct_body (22.5 deg apart)
CAMERA_HEIGHT, CAMERA_TILT = 1.3, 15.0
BODY = Path(__file__).parent / "data" / "bodies" / "dev_teen.npz"
NEAR = 0.02                     # the "within 2 cm"
STRIDE = 2                      # every 2nd pixel shown: ~1 cm apart on the body at 2.5 m


@pytest.fixture(scope="module")
def tilted_capture(tmp_path_factory):
    """(capture folder, truth) of the tilted, raised camera (about 10 s to write)."""
    from depth_pose.core import synth

    root = tmp_path_factory.mktemp("tilted")
    cap, truth = synth.write_synthetic_capture(
        root / "cap", seed=11, body=BODY, turntable_frames=TURNTABLE_FRAMES,
        pose_frames=POSE_FRAMES, camera_height=CAMERA_HEIGHT, camera_tilt=CAMERA_TILT)
    return cap, synth.read_truth(truth)


def _cloud_points(obj, depsgraph) -> np.ndarray:
    """(N, 3) world positions a capture cloud shows: the evaluated geometry's points
    (what Geometry Nodes draws, 4.5+) or else its mesh vertices, under the evaluated
    object's world matrix."""
    evaluated = obj.evaluated_get(depsgraph)
    co = None
    if hasattr(evaluated, "evaluated_geometry"):
        geometry = evaluated.evaluated_geometry()
        cloud = geometry.pointcloud
        if cloud is not None and len(cloud.points):
            flat = np.empty(3 * len(cloud.points), np.float32)
            cloud.attributes["position"].data.foreach_get("vector", flat)
            co = flat.reshape(-1, 3).astype(np.float64)
    if co is None:
        co = np.array([v.co[:] for v in obj.data.vertices], dtype=np.float64)
    m = np.array(evaluated.matrix_world, dtype=np.float64)
    return co @ m[:3, :3].T + m[:3, 3]


@pytest.fixture(scope="module")
def viewport(bpy, addon, tilted_capture):
    """Run the four stages in a new empty file and measure each pose frame's scene."""
    from scipy.spatial import cKDTree

    blend = importlib.import_module(addon.__name__ + ".blend")
    cap, truth = tilted_capture
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    s = scene.depth_pose
    s.capture_dir, s.output_dir = str(cap), ""
    s.import_stride = STRIDE
    s.reconstruct_vertices = 6000
    with contextlib.redirect_stdout(io.StringIO()):
        assert bpy.ops.depth_pose.import_capture('INVOKE_DEFAULT') == {'FINISHED'}
        assert bpy.ops.depth_pose.reconstruct_body('INVOKE_DEFAULT') == {'FINISHED'}
        assert bpy.ops.depth_pose.build_rig('INVOKE_DEFAULT') == {'FINISHED'}
        assert bpy.ops.depth_pose.fit_poses('INVOKE_DEFAULT') == {'FINISHED'}
    rig = blend.rig.find_rig(scene)
    state = blend.keys.fit_state(rig.armature)
    clouds = blend.clouds.pose_objects(scene)
    frames = []
    for k in state.frames:
        scene.frame_set(state.first_frame + k)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        body = blend.mesh.evaluated_vertices(rig.body, depsgraph)
        points = _cloud_points(clouds[k], depsgraph)
        d, _ = cKDTree(points).query(body)
        arm_m = np.array(rig.armature.evaluated_get(depsgraph).matrix_world)
        heads = np.array([arm_m[:3, :3] @ np.array(rig.armature.pose.bones[n].head) + arm_m[:3, 3]
                          for n in sk.JOINT_NAMES])
        shown = sorted(i for i, o in clouds.items() if not o.hide_viewport)
        frames.append(dict(k=k, near=float(np.mean(d < NEAR)), body=body, points=points,
                           heads=heads, shown=shown))
    return dict(blend=blend, scene=scene, rig=rig, state=state, truth=truth, frames=frames,
                scan=blend.scan.find_scan(scene),
                root=blend.clouds.find_capture_collection(scene))


def test_fitted_body_lies_on_the_shown_points_on_every_frame(viewport):
    near = [f["near"] for f in viewport["frames"]]
    print(f"\n  body vertices within 2 cm of the shown points: {np.round(near, 3)}")
    assert [f["k"] for f in viewport["frames"]] == list(range(POSE_FRAMES))
    assert min(near) >= 0.20, near         # the bar (one view sees 33-52%)


def test_one_transform_for_clouds_scan_and_rig_floor_at_zero(viewport):
    blend, rig, scan, root = viewport["blend"], viewport["rig"], viewport["scan"], viewport["root"]
    transform = blend.rig.rig_transform(rig.armature)
    np.testing.assert_allclose(blend.ids.stored_transform(scan), transform, atol=1e-9)
    np.testing.assert_allclose(blend.ids.stored_transform(root), transform, atol=1e-9)
    for obj in root.all_objects:       # turntable and pose clouds, imported before the scan
        np.testing.assert_allclose(np.array(obj.matrix_basis), transform, atol=1e-6)
    # the camera is where the capture put it: 1.3 m over the floor, pitched 15 deg down
    eye = transform[:3, 3]
    forward = transform[:3, :3] @ np.array([0.0, 0.0, 1.0])     # the camera's optical axis
    pitch = np.degrees(np.arcsin(-forward[2]))
    print(f"\n  camera at z {eye[2]:.3f} m, pitched {pitch:.2f} deg down")
    assert abs(eye[2] - CAMERA_HEIGHT) < 0.03 and abs(pitch - CAMERA_TILT) < 1.0
    # the scan stands on the floor, and the rig's rest body is the scan
    scan_v = blend.mesh.world_vertices(scan)
    assert abs(scan_v[:, 2].min()) < 0.03, scan_v[:, 2].min()
    rest = blend.mesh.world_vertices(rig.body)
    assert rest.shape == scan_v.shape and np.abs(rest - scan_v).max() < 1e-4


def test_each_frame_shows_its_own_cloud_with_the_floor_at_zero(viewport):
    for f in viewport["frames"]:
        assert f["shown"] == [f["k"]]
        z = f["points"][:, 2]
        floor = np.abs(z) < NEAR
        print(f"\n  frame {f['k']}: {100 * floor.mean():.0f}% of points on z = 0 (+-2 cm), "
              f"1st percentile z {np.percentile(z, 1) * 1000:.0f} mm")
        assert floor.mean() > 0.1              # a tilted camera sees the floor, at z = 0
        assert np.percentile(z, 1) > -NEAR     # and nothing below it
        assert f["body"][:, 2].min() > -0.05   # the posed body does not sink into it


def test_armature_joints_are_the_subjects(viewport):
    """The posed bones' heads (evaluated, world) against the capture's true joints put
    in the world by the same transform."""
    transform = viewport["blend"].rig.rig_transform(viewport["rig"].armature)
    truth = viewport["truth"]
    errors = []
    for f in viewport["frames"]:
        true = world.apply(transform, truth.pose_joints[f["k"]])
        errors.append(1000 * np.linalg.norm(f["heads"] - true, axis=1).mean())
    print(f"\n  mean joint error per frame (mm): {np.round(errors, 1)}")
    # measured 15.6-24.2 mm (the fit's own error on this held-out body, 3 frames)
    assert max(errors) < 35, errors
