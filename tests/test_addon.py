"""The extension inside the bpy module: registration and the import_capture operator."""
from __future__ import annotations

import importlib
import sys

import numpy as np
import pytest

from depth_pose.core import capture as cap
from depth_pose.core.skeleton import CAMERA_TO_BLENDER

INTR = cap.Intrinsics(width=64, height=48, fx=60.0, fy=60.0, cx=31.5, cy=23.5,
                      depth_scale=0.001, depth_min=0.5, depth_max=4.5, fps=30.0)
N_TURNTABLE, N_POSES = 2, 3


def box_depth(shift: int) -> np.ndarray:
    """(H, W) metres: a wall at 3 m, a box at 2 m moved ``shift`` px right, a few holes."""
    depth = np.full((INTR.height, INTR.width), 3.0)
    depth[12:36, 16 + shift:36 + shift] = 2.0 + 0.01 * np.arange(24)[:, None]
    depth[0:5, 0:9] = 0.0                     # no reading: top-left corner
    depth[40, ::3] = 0.0                      # scattered holes
    return depth


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("capture")
    cap.write_intrinsics(root / "intrinsics.json", INTR)
    for seq, n in (("turntable", N_TURNTABLE), ("poses", N_POSES)):
        for i in range(n):
            cap.write_depth_png(root / seq / f"depth_{i:04d}.png", box_depth(4 * i), INTR)
    cap.write_skeleton(root / "poses" / "skeleton_0000.json", {"SpineShoulder": [0, -0.4, 2.0]})
    return root


def _frame_objects(blend, scene, sequence):
    root = blend.clouds.find_capture_collection(scene)
    objs = [o for o in root.all_objects if o.get(blend.ids.SEQUENCE) == sequence]
    return sorted(objs, key=lambda o: o[blend.ids.INDEX])


def _import(bpy, scene, folder, stride=4):
    scene.depth_pose.capture_dir = str(folder)
    scene.depth_pose.import_stride = stride
    return bpy.ops.depth_pose.import_capture()


def _operator_registered(bpy) -> bool:
    try:
        bpy.ops.depth_pose.import_capture.get_rna_type()
    except KeyError:
        return False
    return True


def test_register_unregister_round_trip(bpy, addon):
    import addon_utils

    name = addon.__name__
    for _ in range(2):
        addon_utils.disable(name, default_set=True)
        assert not hasattr(bpy.types.Scene, "depth_pose")
        assert not _operator_registered(bpy)
        assert not hasattr(bpy.types, "DEPTHPOSE_PT_capture")
        errors = []
        assert addon_utils.enable(name, default_set=True, handle_error=errors.append), errors
        assert not errors
        assert hasattr(bpy.types.Scene, "depth_pose")
        assert _operator_registered(bpy)
        prop = bpy.types.Scene.bl_rna.properties["depth_pose"]
        assert prop.fixed_type.identifier == "DEPTHPOSE_PG_settings"
        for cls in ("DEPTHPOSE_PT_main", "DEPTHPOSE_PT_capture"):
            assert hasattr(bpy.types, cls), cls
    assert name in bpy.context.preferences.addons
    assert bpy.types.DEPTHPOSE_PT_capture.bl_parent_id == "DEPTHPOSE_PT_main"
    assert bpy.types.DEPTHPOSE_PT_main.bl_category == "Depth Pose"
    prefs = importlib.import_module(name + ".prefs")
    assert prefs.get(bpy.context) is not None


def test_poll_fails_without_folder(bpy, scene):
    assert scene.depth_pose.capture_dir == ""
    assert not bpy.ops.depth_pose.import_capture.poll()
    with pytest.raises(RuntimeError, match="poll"):
        bpy.ops.depth_pose.import_capture()
    scene.depth_pose.capture_dir = "/somewhere"
    assert bpy.ops.depth_pose.import_capture.poll()


def test_import_capture_points(bpy, scene, addon, capture_dir):
    blend = importlib.import_module(addon.__name__ + ".blend")
    stride = 4
    assert _import(bpy, scene, capture_dir, stride) == {'FINISHED'}
    root = blend.clouds.find_capture_collection(scene)
    assert root is not None and root.name == "Depth Pose Capture"
    assert root.name in scene.collection.children
    state = blend.clouds.capture_state(scene)
    assert (state.turntable, state.poses) == (N_TURNTABLE, N_POSES)

    opened = cap.open_capture(capture_dir)
    for sequence, frames in (("turntable", opened.turntable), ("poses", opened.poses)):
        objs = _frame_objects(blend, scene, sequence)
        assert [o[blend.ids.INDEX] for o in objs] == [f.index for f in frames]
        for obj, frame in zip(objs, frames):
            depth = opened.depth(frame)
            on_grid = np.zeros_like(depth, dtype=bool)
            on_grid[::stride, ::stride] = True
            v, u = np.nonzero(on_grid & (depth > 0))
            assert len(obj.data.vertices) == len(v) > 0
            assert len(obj.data.edges) == len(obj.data.polygons) == 0
            z = depth[v, u].astype(np.float64)
            camera = np.column_stack(((u - INTR.cx) * z / INTR.fx, (v - INTR.cy) * z / INTR.fy, z))
            expected = camera @ CAMERA_TO_BLENDER.T
            co = np.empty(len(v) * 3, np.float32)
            obj.data.vertices.foreach_get("co", co)
            world = co.reshape(-1, 3) @ np.array(obj.matrix_world)[:3, :3].T \
                + np.array(obj.matrix_world)[:3, 3]
            np.testing.assert_allclose(world, expected, atol=1e-5)
            # the wall (z = 3 m in front of the camera) is 3 m away along Blender +Y
            assert np.isclose(world[:, 1].max(), 3.0, atol=1e-6)
            assert obj.modifiers[0].type == 'NODES'


def test_pose_frames_visible_only_on_their_frame(bpy, scene, addon, capture_dir):
    blend = importlib.import_module(addon.__name__ + ".blend")
    scene.frame_start = 5
    _import(bpy, scene, capture_dir)
    assert scene.frame_end == 5 + N_POSES - 1
    poses = _frame_objects(blend, scene, "poses")
    for f in range(3, 5 + N_POSES + 2):
        scene.frame_set(f)
        shown = [o[blend.ids.INDEX] for o in poses if not o.hide_viewport]
        rendered = [o[blend.ids.INDEX] for o in poses if not o.hide_render]
        assert shown == rendered == ([f - 5] if 0 <= f - 5 < N_POSES else []), f
    turntable_coll = next(c for c in blend.clouds.find_capture_collection(scene).children
                          if c.get(blend.ids.ROLE) == "turntable")
    assert turntable_coll.hide_render

    def layer(lc):
        if lc.collection == turntable_coll:
            return lc
        return next((r for r in map(layer, lc.children) if r is not None), None)
    assert layer(bpy.context.view_layer.layer_collection).hide_viewport


def test_reimport_replaces_only_its_own(bpy, scene, addon, capture_dir):
    blend = importlib.import_module(addon.__name__ + ".blend")
    user_obj = bpy.data.objects.new("User Empty", None)
    scene.collection.objects.link(user_obj)
    bystander = bpy.data.collections.new("Depth Pose Capture")  # same name, not ours
    scene.collection.children.link(bystander)
    _import(bpy, scene, capture_dir)
    root = blend.clouds.find_capture_collection(scene)
    stray = bpy.data.objects.new("User Put This Here", None)  # user's object inside ours
    root.objects.link(stray)
    n_objects, n_meshes = len(bpy.data.objects), len(bpy.data.meshes)

    assert _import(bpy, scene, capture_dir, stride=8) == {'FINISHED'}
    ours = [c for c in scene.collection.children_recursive if c.get(blend.ids.ROLE) == "capture"]
    assert len(ours) == 1
    assert len(bpy.data.objects) == n_objects and len(bpy.data.meshes) == n_meshes
    assert len(bpy.data.node_groups) == 1
    frames = [o for o in bpy.data.objects if o.get(blend.ids.ROLE) == "frame"]
    assert len(frames) == N_TURNTABLE + N_POSES
    assert all(o.animation_data is None or o.animation_data.action.users == 1 for o in frames)
    assert len(bpy.data.actions) == N_POSES
    assert user_obj.name in scene.collection.objects
    assert stray.name in scene.collection.objects  # rescued, not deleted
    assert bystander.name in scene.collection.children and not bystander.get(blend.ids.ROLE)


def test_missing_folder_reports_error(bpy, scene, tmp_path):
    missing = tmp_path / "no_such_capture"
    scene.depth_pose.capture_dir = str(missing)
    with pytest.raises(RuntimeError, match="no_such_capture") as info:
        bpy.ops.depth_pose.import_capture()
    assert str(missing) in str(info.value)
    assert "Traceback" not in str(info.value)
    assert not any(c.get("depth_pose_role") for c in bpy.data.collections)


def test_missing_dependency_is_reported(bpy, scene, capture_dir, monkeypatch):
    """Real Blender ships no Pillow (the bpy wheel needs only numpy, requests, zstandard,
    cython): until its wheel is bundled, the import must say so, not show a traceback."""
    monkeypatch.setitem(sys.modules, "PIL", None)
    scene.depth_pose.capture_dir = str(capture_dir)
    with pytest.raises(RuntimeError, match="'PIL' is missing"):
        bpy.ops.depth_pose.import_capture()


def test_empty_capture_folder_reports_error(bpy, scene, tmp_path):
    scene.depth_pose.capture_dir = str(tmp_path)
    with pytest.raises(RuntimeError, match="no depth frames"):
        bpy.ops.depth_pose.import_capture()


def test_clouds_display_as_points(bpy, scene, addon, capture_dir):
    """The display modifier turns the vertex-only mesh into points Blender can draw."""
    blend = importlib.import_module(addon.__name__ + ".blend")
    _import(bpy, scene, capture_dir)
    obj = _frame_objects(blend, scene, "poses")[0]
    scene.frame_set(scene.frame_start)
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    if not hasattr(evaluated, "evaluated_geometry"):  # new in 4.5 (absent in 4.2 and 4.4.0)
        nodes = [m.node_group.nodes for m in obj.modifiers if m.type == 'NODES']
        assert any(n.bl_idname == 'GeometryNodeMeshToPoints' for g in nodes for n in g)
        return
    geometry = evaluated.evaluated_geometry()  # keep it alive while reading its parts
    cloud = geometry.pointcloud
    assert cloud is not None and len(cloud.points) == len(obj.data.vertices)


class _Layout:
    """Stands in for UILayout (panels cannot draw without a UI region): checks names."""

    def __init__(self, bpy, calls):
        self.bpy, self.calls = bpy, calls

    def prop(self, data, name, **_kw):
        assert name in data.bl_rna.properties, name
        self.calls.append(("prop", name))

    def operator(self, idname, **_kw):
        module, name = idname.split(".")
        getattr(getattr(self.bpy.ops, module), name).get_rna_type()
        self.calls.append(("operator", idname))

    def label(self, text="", **_kw):
        self.calls.append(("label", text))

    def column(self, **_kw):
        return self

    row = box = column


@pytest.mark.parametrize("imported", [False, True])
def test_panels_draw(bpy, scene, addon, capture_dir, imported):
    if imported:
        _import(bpy, scene, capture_dir)
    calls = []
    for panel in (bpy.types.DEPTHPOSE_PT_main, bpy.types.DEPTHPOSE_PT_capture):
        panel.draw(type("Fake", (), {"layout": _Layout(bpy, calls)})(), bpy.context)
    assert ("operator", "depth_pose.import_capture") in calls
    assert ("prop", "capture_dir") in calls and ("prop", "output_dir") in calls
    labels = " | ".join(text for kind, text in calls if kind == "label")
    if imported:
        assert f"{N_TURNTABLE} turntable frames" in labels and f"{N_POSES} pose frames" in labels
        assert "another folder" not in labels
    else:
        assert "No capture imported" in labels


def test_import_capture_is_a_job_whose_cancel_is_recognised_by_type(bpy, addon, capture_dir):
    """Import Capture runs like the other stages (a JobOperator: a worker thread in the
    UI); Esc (progress -> True) raises the core's cancel type, which the operators
    report as a cancel, not an error."""
    jobs = importlib.import_module(addon.__name__ + ".operators.jobs")
    imp = importlib.import_module(addon.__name__ + ".operators.import_capture")
    errors = importlib.import_module(addon.__name__ + ".core.errors")
    assert issubclass(imp.DEPTHPOSE_OT_import_capture, jobs.JobOperator)
    seen = []

    def progress(fraction, message):
        seen.append(message)
        return len(seen) > 2                    # Esc after two frames
    with pytest.raises(errors.DepthPoseError) as info:
        imp.read_clouds(capture_dir, 4, progress=progress)
    assert isinstance(info.value, errors.Cancelled)
    assert "after 2 of 5 frames" in str(info.value)
    reports = []
    op = type("Op", (), {"bl_label": "Import Capture",
                         "report": lambda self, kind, msg: reports.append((set(kind), msg))})()
    assert jobs.report_failure(op, info.value)
    assert reports == [({'WARNING'}, f"Import Capture: {info.value}")]
    clouds = imp.read_clouds(capture_dir, 4)   # uncancelled: every frame, camera space
    assert [k for k, _ in clouds.turntable] == list(range(N_TURNTABLE))
    assert len(clouds.poses) == N_POSES and clouds.transform.shape == (4, 4)
