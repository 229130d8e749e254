"""Every stage operator through ``bpy.ops`` on a small synthetic capture (16 turntable,
3 pose frames), the saved file going on, the exporters, and ``fit`` writing scene.blend.

The stages run once (module fixture ``staged``: import, reconstruct, rig, fit, measured
as the viewport shows them, saved to a .blend); each test opens that file, so tests
stay independent and cheap. The capture is issue 11's: a camera raised and tilted (1.3 m
up, 15 deg down) and a held-out library body (dev_teen, never used to calibrate).
"""
from __future__ import annotations

import contextlib
import importlib
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest

from depth_pose.core import skeleton as sk
from depth_pose.core import world
from depth_pose.core.results import read_mesh_ply, read_results

POSE_FRAMES = 3
TURNTABLE_FRAMES = 16           # enough views for reconstruct_body (22.5 deg apart)
CAMERA_HEIGHT, CAMERA_TILT = 1.3, 15.0
BODY = Path(__file__).parent / "data" / "bodies" / "dev_teen.npz"
NEAR = 0.02                     # issue 11's "within 2 cm"
# Every 2nd pixel imported (~1.4 cm apart on the body at 2.5 m). At the default 4 (~2.7
# cm apart) the same scene measured 27-36% of the body within 2 cm, at 2: 39-48%.
STRIDE = 2


@pytest.fixture(scope="module")
def tilted_capture(tmp_path_factory):
    """(capture folder, truth) of the raised, tilted camera (about 10 s to write)."""
    from depth_pose.core import synth

    root = tmp_path_factory.mktemp("ops_synth")
    cap, truth = synth.write_synthetic_capture(
        root / "cap", seed=11, body=BODY, turntable_frames=TURNTABLE_FRAMES,
        pose_frames=POSE_FRAMES, camera_height=CAMERA_HEIGHT, camera_tilt=CAMERA_TILT)
    return cap, synth.read_truth(truth)


@pytest.fixture(scope="module")
def capture(tilted_capture):
    return tilted_capture[0]


def _infos(capsys):
    return [line for line in capsys.readouterr().out.splitlines() if line.startswith("Info:")]


@pytest.fixture(scope="module")
def staged(bpy, addon, capture, tmp_path_factory):
    """Run the stages through bpy.ops (the long ones with INVOKE_DEFAULT: in background
    mode they run synchronously); return (blend file, results folder, reports)."""
    blend = importlib.import_module(addon.__name__ + ".blend")
    base = tmp_path_factory.mktemp("ops")
    out = base / "results"
    bpy.ops.wm.read_homefile(use_empty=True)
    settings = bpy.context.scene.depth_pose
    settings.capture_dir = str(capture)
    settings.output_dir = str(out)
    settings.import_stride = STRIDE
    settings.reconstruct_vertices = 6000
    log = io.StringIO()
    with contextlib.redirect_stdout(log):
        assert bpy.ops.depth_pose.import_capture('INVOKE_DEFAULT') == {'FINISHED'}
        assert bpy.ops.depth_pose.reconstruct_body('INVOKE_DEFAULT') == {'FINISHED'}
        scan = blend.scan.find_scan(bpy.context.scene)
        scan_vertices = len(scan.data.vertices)
        assert bpy.ops.depth_pose.build_rig('INVOKE_DEFAULT') == {'FINISHED'}
        assert bpy.ops.depth_pose.fit_poses('INVOKE_DEFAULT') == {'FINISHED'}
    viewport = _measure_viewport(bpy, blend, bpy.context.scene)
    path = base / "staged.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return {"blend": path, "out": out, "scan_vertices": scan_vertices,
            "log": log.getvalue().splitlines(), "viewport": viewport}


def _cloud_points(obj, depsgraph) -> np.ndarray:
    """(N, 3) world positions a capture cloud shows: the evaluated geometry's points
    (what its Geometry Nodes modifier draws, 4.5+) or else its mesh vertices, under the
    evaluated object's world matrix."""
    evaluated = obj.evaluated_get(depsgraph)
    co = None
    if hasattr(evaluated, "evaluated_geometry"):
        geometry = evaluated.evaluated_geometry()   # keep it alive while reading its parts
        cloud = geometry.pointcloud
        if cloud is not None and len(cloud.points):
            flat = np.empty(3 * len(cloud.points), np.float32)
            cloud.attributes["position"].data.foreach_get("vector", flat)
            co = flat.reshape(-1, 3).astype(np.float64)
    if co is None:
        co = np.array([v.co[:] for v in obj.data.vertices], dtype=np.float64)
    m = np.array(evaluated.matrix_world, dtype=np.float64)
    return co @ m[:3, :3].T + m[:3, 3]


def _measure_viewport(bpy, blend, scene) -> dict:
    """What the live scene shows on each fitted pose frame, on the evaluated objects:
    the fraction of body vertices within NEAR of the shown points, the points, the
    body, the posed bones' heads (world), which pose clouds are visible; and the
    transforms the clouds, scan and rig were placed with."""
    from scipy.spatial import cKDTree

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
        m = np.array(rig.armature.evaluated_get(depsgraph).matrix_world)
        heads = np.array([m[:3, :3] @ np.array(rig.armature.pose.bones[n].head) + m[:3, 3]
                          for n in sk.JOINT_NAMES])
        frames.append(dict(k=k, near=float(np.mean(d < NEAR)), body=body, points=points,
                           heads=heads,
                           shown=sorted(i for i, o in clouds.items() if not o.hide_viewport)))
    root = blend.clouds.find_capture_collection(scene)
    scan = blend.scan.find_scan(scene)
    return dict(frames=frames, rig_transform=blend.rig.rig_transform(rig.armature),
                scan_transform=blend.ids.stored_transform(scan),
                clouds_transform=blend.ids.stored_transform(root),
                cloud_matrices=[np.array(o.matrix_basis) for o in root.all_objects],
                scan_vertices=blend.mesh.world_vertices(scan),
                rest_vertices=blend.mesh.world_vertices(rig.body))


@pytest.fixture
def opened(bpy, staged):
    bpy.ops.wm.open_mainfile(filepath=str(staged["blend"]))
    return bpy.context.scene


def _core_rig(blend, scene):
    return blend.rig.rig_from_objects(blend.rig.find_rig(scene))


# ---- poll ------------------------------------------------------------------------------------

@pytest.mark.parametrize("op, reason", [
    ("reconstruct_body", "capture folder"),
    ("build_rig", "Reconstruct the body first"),
    ("fit_poses", "capture folder"),
    ("bake_completed", "Build the rig first"),
    ("export_animation", "Build the rig first"),
])
def test_operators_say_why_they_are_disabled(bpy, scene, op, reason):
    operator = getattr(bpy.ops.depth_pose, op)
    assert not operator.poll()
    with pytest.raises(RuntimeError, match=reason):
        operator()


# ---- the stages --------------------------------------------------------------------------------

def test_reports_and_progress_carry_numbers(staged):
    log = staged["log"]
    infos = [line for line in log if line.startswith("Info:")]
    assert any(re.search(r"body: \d+ vertices, watertight, \d+ of 16 turntable frames", i)
               for i in infos), infos
    assert any(re.search(r"rig: 18 bones, \d+ body vertices weighted \(bone heat, up to 4", i)
               for i in infos), infos
    fit = next(i for i in infos if "fitted" in i)
    assert re.search(rf"fitted {POSE_FRAMES} frames, mean RMSE \d+\.\d mm", fit), fit
    # background mode: progress as lines a log can follow, per stage
    for label in ("Reconstruct Body", "Build Rig", "Fit Poses"):
        assert any(line.startswith(f"depth_pose: {label}: [") for line in log), label
    assert any("fitting frame 3 of 3" in line for line in log)


def test_reconstruct_and_rig_leave_their_data_in_the_scene(bpy, opened, blend, staged):
    scan = blend.scan.find_scan(opened)
    assert scan is not None and scan[blend.scan.WATERTIGHT] is True
    assert scan[blend.scan.FRAMES_USED] >= 12
    n = len(scan.data.vertices)
    assert n == staged["scan_vertices"] and 4000 < n < 8000
    rig = blend.rig.find_rig(opened)
    assert len(rig.armature.data.bones) == 18
    assert [g.name for g in rig.body.vertex_groups] == list(sk.JOINT_NAMES)
    assert len(rig.body.data.vertices) == len(scan.data.vertices)   # the rig's body is the scan
    weights = blend.rig.read_weights(rig.body)
    assert np.allclose(np.asarray(weights.sum(axis=1)).ravel(), 1.0, atol=1e-5)
    assert (np.diff(weights.indptr) <= 4).all() and (np.diff(weights.indptr) >= 1).all()
    # the rig's joints lie inside the scan's bounding box, feet on the floor (z = 0)
    heads = np.array([rig.armature.data.bones[n].head_local for n in sk.JOINT_NAMES])
    co = blend.mesh.world_vertices(scan)
    assert (heads >= co.min(0)).all() and (heads <= co.max(0)).all()
    assert abs(co[:, 2].min()) < 0.03 and 1.4 < co[:, 2].max() < 2.1


def test_keyframes_equal_the_poses_in_results_json(bpy, opened, blend, staged):
    rig = blend.rig.find_rig(opened)
    state = blend.keys.fit_state(rig.armature)
    results = read_results(staged["out"])
    assert [f.frame for f in results.frames] == list(range(POSE_FRAMES))
    assert all(f.error is None for f in results.frames)
    assert state.frames == tuple(range(POSE_FRAMES)) and state.results == str(staged["out"])
    frames, poses = blend.keys.read_pose_keys(rig.armature)
    assert list(frames) == [state.first_frame + k for k in range(POSE_FRAMES)]
    assert (opened.frame_start, opened.frame_end) == (frames[0], frames[-1])
    for fc in blend.actions.action_fcurves(rig.armature):
        assert len(fc.keyframe_points) == POSE_FRAMES                      # one key per frame
    core_rig = _core_rig(blend, opened)
    for result, pose in zip(results.frames, poses):
        joints, _ = sk.forward_kinematics(core_rig.rest_joints, pose)
        assert np.abs(joints - result.joints).max() < 2e-5                # results.json: 1 um
    # RMSE on the armature equals results.json, and is a sane fit (synthetic, 3 frames)
    np.testing.assert_allclose(state.rmse, [f.rmse_m for f in results.frames], atol=1e-6)
    assert state.mean_rmse < 0.03


def test_fit_current_frame_only_rekeys_that_frame(bpy, opened, blend, staged, capsys,
                                                  tmp_path):
    import shutil

    rig = blend.rig.find_rig(opened)
    _, before = blend.keys.read_pose_keys(rig.armature)
    out = tmp_path / "results"                    # a copy: other tests read the original
    shutil.copytree(staged["out"], out)
    results_before = read_results(out)
    settings = opened.depth_pose
    settings.output_dir = str(out)
    settings.fit_scope = 'CURRENT'
    settings.max_iterations = 3
    opened.frame_set(blend.keys.fit_state(rig.armature).first_frame + 1)
    capsys.readouterr()
    assert bpy.ops.depth_pose.fit_poses() == {'FINISHED'}
    info = _infos(capsys)[-1]
    assert "fitted 1 frame, mean RMSE" in info and "mm" in info and "3 keyed" in info
    frames, after = blend.keys.read_pose_keys(rig.armature)
    assert len(frames) == POSE_FRAMES
    for k in (0, 2):                                   # the other frames' keys are untouched
        np.testing.assert_allclose(after[k].rotations, before[k].rotations, atol=1e-6)
    results = read_results(out)
    assert [f.frame for f in results.frames] == list(range(POSE_FRAMES))
    assert results.frames[0].seconds == results_before.frames[0].seconds
    assert results.frames[1].seconds != results_before.frames[1].seconds


def test_baked_bodies_match_completed_ply(bpy, opened, blend, staged, capsys):
    rig = blend.rig.find_rig(opened)
    state = blend.keys.fit_state(rig.armature)
    opened.depth_pose.bake_scope = 'ALL'
    capsys.readouterr()
    assert bpy.ops.depth_pose.bake_completed() == {'FINISHED'}
    assert f"baked {POSE_FRAMES} completed bodies" in _infos(capsys)[-1]
    baked = sorted((o for o in opened.objects if o.get("depth_pose_role") == "completed_body"),
                   key=lambda o: o["depth_pose_index"])
    assert [o["depth_pose_index"] for o in baked] == list(state.frames)
    inverse = np.linalg.inv(blend.rig.rig_transform(rig.armature))
    for obj in baked:
        assert not obj.modifiers and obj.parent is None
        got = world.apply(inverse, blend.mesh.world_vertices(obj))
        k = obj["depth_pose_index"]
        ply_v, _ = read_mesh_ply(staged["out"] / "completed" / f"frame_{k:04d}.ply")
        assert got.shape == ply_v.shape
        assert np.abs(got - ply_v).max() < 5e-4                            # 0.5 mm
    # the current frame only: one more object, the scene stays on its frame
    opened.depth_pose.bake_scope = 'CURRENT'
    opened.frame_set(state.first_frame + 2)
    assert bpy.ops.depth_pose.bake_completed() == {'FINISHED'}
    assert opened.frame_current == state.first_frame + 2
    roles = [o.get("depth_pose_role") for o in opened.objects]
    assert roles.count("completed_body") == POSE_FRAMES + 1


def test_saved_file_reopens_with_rig_weights_animation_and_goes_on(bpy, opened, blend):
    rig = blend.rig.find_rig(opened)
    assert rig is not None and rig.body.modifiers["Armature"].object == rig.armature
    assert blend.rig.read_weights(rig.body).nnz > len(rig.body.data.vertices)
    frames, _ = blend.keys.read_pose_keys(rig.armature)
    assert len(frames) == POSE_FRAMES
    # the session cache is gone after loading: Build Rig reads the scan from the scene
    assert bpy.ops.depth_pose.build_rig() == {'FINISHED'}
    assert blend.keys.fit_state(blend.rig.find_rig(opened).armature) is None   # a new rig, no keys


# ---- export -------------------------------------------------------------------------------------

def _posed_heads(bpy, arm, scene, frame):
    scene.frame_set(frame)
    m = np.array(arm.matrix_world)
    heads = {pb.name: np.array(pb.head) for pb in arm.pose.bones}
    return {n: m[:3, :3] @ h + m[:3, 3] for n, h in heads.items()}


def test_bvh_export_reimports_with_18_bones_and_the_same_joints(bpy, opened, blend, tmp_path,
                                                                capsys):
    rig = blend.rig.find_rig(opened)
    settings = opened.depth_pose
    settings.export_format = 'BVH'
    settings.export_path = str(tmp_path / "motion")              # the extension is added
    capsys.readouterr()
    assert bpy.ops.depth_pose.export_animation() == {'FINISHED'}
    assert f"exported {POSE_FRAMES} frames of 18 bones" in _infos(capsys)[-1]
    path = tmp_path / "motion.bvh"
    assert path.is_file()
    assert [o for o in opened.objects if o.type == 'ARMATURE'] == [rig.armature]  # no copy left
    bvh_text = path.read_text()
    assert bvh_text.count("JOINT ") + bvh_text.count("ROOT ") == 18
    # Y up (default): Blender's importer with its default axes puts it back as it was
    _import_bvh_and_compare(bpy, opened, rig.armature, path, {})
    # Z up as Blender writes it: read back with Z up
    settings.bvh_y_up = False
    assert bpy.ops.depth_pose.export_animation() == {'FINISHED'}
    _import_bvh_and_compare(bpy, opened, rig.armature, path, {"axis_forward": 'Y',
                                                              "axis_up": 'Z'})


def _import_bvh_and_compare(bpy, scene, arm, path, axes):
    before = set(bpy.data.objects)
    bpy.ops.import_anim.bvh(filepath=str(path), frame_start=scene.frame_start,
                            use_fps_scale=False, update_scene_fps=False,
                            update_scene_duration=False, **axes)
    imported = next(o for o in bpy.data.objects if o not in before and o.type == 'ARMATURE')
    assert sorted(b.name for b in imported.data.bones) == sorted(sk.JOINT_NAMES)
    for frame in range(scene.frame_start, scene.frame_end + 1):
        ours = _posed_heads(bpy, arm, scene, frame)
        theirs = _posed_heads(bpy, imported, scene, frame)
        worst = max(np.linalg.norm(ours[n] - theirs[n]) for n in sk.JOINT_NAMES)
        assert worst < 1e-3, f"frame {frame}: joints differ by {1000 * worst:.2f} mm"
    bpy.data.objects.remove(imported)


def test_fbx_export_writes_armature_body_and_animation(bpy, opened, blend, tmp_path):
    settings = opened.depth_pose
    settings.export_format = 'FBX'
    settings.export_path = str(tmp_path / "rig.fbx")
    assert bpy.ops.depth_pose.export_animation() == {'FINISHED'}
    path = tmp_path / "rig.fbx"
    assert path.stat().st_size > 50_000
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=str(path))
    arms = [o for o in bpy.data.objects if o.type == 'ARMATURE']
    meshes = [o for o in bpy.data.objects if o.type == 'MESH']
    assert len(arms) == 1 and len(arms[0].data.bones) == 18 and len(meshes) == 1
    assert arms[0].animation_data is not None and arms[0].animation_data.action is not None


# ---- the headless fit ---------------------------------------------------------------------------

def test_cli_fit_writes_scene_blend_that_reopens(bpy, addon, capture, tmp_path, blend,
                                                capsys):
    cli = importlib.import_module(addon.__name__ + ".cli")
    out = tmp_path / "out"
    code = cli.execute(["fit", str(capture), "--out", str(out), "--max-iterations", "4"])
    lines = capsys.readouterr().out.splitlines()
    assert code == 0
    assert any(line.startswith("depth_pose: [") and "%]" in line for line in lines)  # progress
    assert any("scene.blend" in line and "keyed frames" in line for line in lines)
    written = f"written by Blender {bpy.app.version[0]}.{bpy.app.version[1]}, opens in Blender "
    assert any(written in line for line in lines)
    bpy.ops.wm.open_mainfile(filepath=str(out / "scene.blend"))
    scene = bpy.context.scene
    rig = blend.rig.find_rig(scene)
    assert rig is not None and len(rig.armature.data.bones) == 18
    assert len(blend.rig.read_weights(rig.body).nonzero()[0]) > 0
    frames, poses = blend.keys.read_pose_keys(rig.armature)
    data = json.loads((out / "results.json").read_text())
    fitted = [f for f in data["frames"] if "error" not in f]
    assert list(frames) == [1 + f["frame"] for f in fitted]
    assert (scene.frame_start, scene.frame_end) == (int(frames[0]), int(frames[-1]))
    core_rig = _core_rig(blend, scene)
    for entry, pose in zip(fitted, poses):
        joints, _ = sk.forward_kinematics(core_rig.rest_joints, pose)
        expect = np.array([entry["joints"][n] for n in sk.JOINT_NAMES])
        assert np.abs(joints - expect).max() < 2e-5
    assert scene.depth_pose.output_dir == str(out.resolve())


def test_cli_fit_exit_codes_for_bad_input(bpy, addon, tmp_path, capsys):
    cli = importlib.import_module(addon.__name__ + ".cli")
    assert cli.execute(["fit", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("depth_pose: error:") and "missing" in err[0]
    with pytest.raises(SystemExit) as exc:
        cli.execute(["fit", str(tmp_path)])                      # --out is required
    assert exc.value.code == cli.EXIT_STOPPED


# ---- panels -------------------------------------------------------------------------------------

class _OperatorProperties:
    """Stands in for the OperatorProperties a layout's operator() returns: only the
    operator's own properties may be set."""

    def __init__(self, rna):
        object.__setattr__(self, "_rna", rna)

    def __setattr__(self, name, value):
        assert name in self._rna.properties, name
        object.__setattr__(self, name, value)


class _Layout:
    """Stands in for UILayout (panels cannot draw without a UI region): checks names."""

    def __init__(self, bpy, calls):
        self.bpy, self.calls = bpy, calls

    def prop(self, data, name, **_kw):
        assert name in data.bl_rna.properties, name
        self.calls.append(("prop", name))

    def operator(self, idname, **kw):
        module, name = idname.split(".")
        rna = getattr(getattr(self.bpy.ops, module), name).get_rna_type()
        self.calls.append(("operator", kw.get("text", idname)))
        return _OperatorProperties(rna)

    def operator_menu_enum(self, idname, prop, **kw):
        module, name = idname.split(".")
        rna = getattr(getattr(self.bpy.ops, module), name).get_rna_type()
        assert prop in rna.properties, (idname, prop)
        self.calls.append(("operator", kw.get("text", idname)))

    def prop_search(self, data, name, search_data, search_name, **_kw):
        assert name in data.bl_rna.properties and search_name in search_data.bl_rna.properties
        self.calls.append(("prop", name))

    def template_list(self, list_type, list_id, data, name, active_data, active_name, **_kw):
        assert hasattr(self.bpy.types, list_type), list_type
        assert name in data.bl_rna.properties and active_name in active_data.bl_rna.properties
        self.calls.append(("list", name))

    def label(self, text="", **_kw):
        self.calls.append(("label", text))

    def column(self, **_kw):
        return self

    row = box = column


def _draw_all(bpy):
    calls = []
    names = ("main", "capture", "body", "rig", "fit", "output", "retarget")
    for name in names:
        panel = getattr(bpy.types, f"DEPTHPOSE_PT_{name}")
        assert panel.bl_category == "Depth Pose" and panel.bl_space_type == 'VIEW_3D'
        panel.draw(type("Fake", (), {"layout": _Layout(bpy, calls)})(), bpy.context)
    return calls


def test_panels_show_each_stage_state(bpy, scene, opened):
    calls = _draw_all(bpy)
    labels = " | ".join(text for kind, text in calls if kind == "label")
    buttons = [text for kind, text in calls if kind == "operator"]
    for idname in ("reconstruct_body", "build_rig", "fit_poses", "bake_completed",
                   "export_animation"):
        assert f"depth_pose.{idname}" in buttons
    assert f"{POSE_FRAMES} pose frames" in labels and "watertight" in labels
    assert "NOT watertight" not in labels and "18 bones" in labels and "18 weight groups" in labels
    assert f"{POSE_FRAMES} of {POSE_FRAMES} frames fitted, mean RMSE" in labels
    assert "Next: Bake Completed Body" in buttons and "Next: Build Rig" not in buttons


def test_panels_draw_on_an_empty_scene(bpy, scene):
    labels = [text for kind, text in _draw_all(bpy) if kind == "label"]
    for text in ("No capture imported", "No body reconstructed", "No rig built",
                 "No frames fitted"):
        assert text in labels


# ---- settings defaults ---------------------------------------------------------------------------

def test_settings_take_the_preferences_defaults(bpy, scene, addon):
    props = importlib.import_module(addon.__name__ + ".prefs")    # the defaults' code
    prefs = props.get(bpy.context)
    saved = {name: getattr(prefs, name) for name in props.DEFAULTS}
    try:
        prefs.solver, prefs.weights, prefs.max_iterations = 'paper', 'joint_contour', 30
        s = scene.depth_pose
        s.weights = 'bone_heat'        # still the factory default: takes the preference
        s.max_iterations = 7           # changed by the user: kept
        props.ensure_defaults(bpy.context)
        assert (s.solver, s.weights, s.max_iterations) == ('paper', 'joint_contour', 7)
        s.solver = 'articulated'
        props.ensure_defaults(bpy.context)      # once per scene
        assert s.solver == 'articulated'
        assert bpy.ops.depth_pose.reset_settings() == {'FINISHED'}
        assert (s.solver, s.max_iterations) == ('paper', 30)
    finally:
        for name, value in saved.items():
            setattr(prefs, name, value)


# ---- the UI path: worker thread + modal timer (driven by hand: no event loop here) -------------

class _WM:
    def __init__(self):
        self.progress, self.timers, self.handlers = [], 0, 0

    def progress_begin(self, a, b):
        self.progress.append(("begin", a, b))

    def progress_update(self, value):
        self.progress.append(("update", value))

    def progress_end(self):
        self.progress.append(("end",))

    def event_timer_add(self, step, window=None):
        self.timers += 1
        return object()

    def event_timer_remove(self, timer):
        self.timers -= 1

    def modal_handler_add(self, op):
        self.handlers += 1


class _Workspace:
    def __init__(self):
        self.status = []

    def status_text_set(self, text):
        self.status.append(text)


def _ui_context():
    return type("Ctx", (), {"window_manager": _WM(), "window": object(),
                            "workspace": _Workspace()})()


def _in_the_ui(monkeypatch, jobs):
    """Make the operators' jobs module believe Blender runs with a UI."""
    import types

    monkeypatch.setattr(jobs, "bpy", types.SimpleNamespace(
        app=types.SimpleNamespace(background=False)))


def _event(kind, value='NOTHING'):
    return type("Event", (), {"type": kind, "value": value})()


def _fake_operator(jobs, work, finished):
    import functools
    import threading

    # the extension's own core (bl_ext...), whose Cancelled the operators recognise
    pipeline = importlib.import_module(jobs.__name__.rsplit(".", 2)[0] + ".core.pipeline")
    work = functools.partial(work, cancelled=pipeline.Cancelled)

    class Fake(jobs.JobOperator):
        bl_label = "Fake Stage"

        def __init__(self):
            self.reports = []

        def report(self, kind, message):
            self.reports.append((set(kind), message))

        def start(self, context):
            return jobs.Call(work, (0.02,))

        def finish(self, context, result):
            finished.append((result, threading.current_thread() is threading.main_thread()))
            self.report({'INFO'}, f"done {result}")
            return {'FINISHED'}
    return Fake()


def _steps(step, progress, cancelled):
    import time

    for i in range(40):
        if progress(i / 40, f"step {i}"):
            raise cancelled(f"cancelled at step {i}")
        time.sleep(step)
    return 40


def _drive(op, context, esc_after=None, limit=400):
    import time

    for n in range(limit):
        if esc_after is not None and n == esc_after:
            assert op.modal(context, _event('ESC', 'PRESS')) == {'RUNNING_MODAL'}
        assert op.modal(context, _event('MOUSEMOVE')) == {'PASS_THROUGH'}
        result = op.modal(context, _event('TIMER'))
        if result != {'RUNNING_MODAL'}:
            return result
        time.sleep(0.01)
    raise AssertionError("the job never finished")


def test_modal_job_runs_in_a_thread_and_finishes_on_the_main_thread(bpy, addon, monkeypatch):
    jobs = importlib.import_module(addon.__name__ + ".operators.jobs")
    _in_the_ui(monkeypatch, jobs)
    finished = []
    op, context = _fake_operator(jobs, _steps, finished), _ui_context()
    assert op.invoke(context, _event('NONE')) == {'RUNNING_MODAL'}
    assert jobs.busy() and jobs.current()[0] == "Fake Stage"
    assert _drive(op, context) == {'FINISHED'}
    assert finished == [(40, True)] and op.reports[-1] == ({'INFO'}, "done 40")
    wm = context.window_manager
    updates = [p[1] for p in wm.progress if p[0] == "update"]
    assert len(updates) >= 3 and updates == sorted(updates) and wm.progress[-1] == ("end",)
    assert wm.timers == 0 and wm.handlers == 1 and not jobs.busy()
    assert context.workspace.status[-1] is None and any("Esc" in (t or "")
                                                        for t in context.workspace.status)


def test_esc_cancels_the_modal_job(bpy, addon, monkeypatch):
    jobs = importlib.import_module(addon.__name__ + ".operators.jobs")
    _in_the_ui(monkeypatch, jobs)
    finished = []
    op, context = _fake_operator(jobs, _steps, finished), _ui_context()
    assert op.invoke(context, _event('NONE')) == {'RUNNING_MODAL'}
    assert _drive(op, context, esc_after=3) == {'CANCELLED'}
    assert finished == [] and not jobs.busy() and context.window_manager.timers == 0
    kinds, message = op.reports[-1]
    assert kinds == {'WARNING'} and "cancelled at step" in message


def test_a_failing_modal_job_reports_its_error(bpy, addon, monkeypatch):
    jobs = importlib.import_module(addon.__name__ + ".operators.jobs")
    errors = importlib.import_module(addon.__name__ + ".core.errors")
    _in_the_ui(monkeypatch, jobs)

    def broken(step, progress, cancelled):
        raise errors.DepthPoseError("capture/intrinsics.json: fx must be positive")

    op, context = _fake_operator(jobs, broken, []), _ui_context()
    op.invoke(context, _event('NONE'))
    assert _drive(op, context) == {'CANCELLED'}
    assert op.reports == [({'ERROR'}, "capture/intrinsics.json: fx must be positive")]


def test_fit_without_bpy_says_scene_blend_was_skipped(addon, tmp_path, capsys, monkeypatch):
    import sys
    import types

    cli = importlib.import_module(addon.__name__ + ".cli")
    monkeypatch.setitem(sys.modules, "bpy", None)          # 'import bpy' fails, as in python3
    args = types.SimpleNamespace(out=tmp_path, capture=tmp_path)
    cli._write_scene_blend(args, types.SimpleNamespace(rig=None, fits=()))
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and "scene.blend skipped" in lines[0]
    assert not (tmp_path / "scene.blend").exists()


def test_build_rig_from_a_selected_mesh_then_fit(bpy, scene, blend, library_capture,
                                                 library_truth):
    """An artist's body mesh (here the capture's true body, a held-out library body,
    standing on z = 0 and facing -Y as in Blender's front view, with an object
    transform) is rigged by Build Rig from Selected Mesh, left untouched, and the
    capture's poses are fitted with it."""
    from conftest import LIBRARY_POSES

    capture, truth = library_capture[0], library_truth
    cam = truth.rest_vertices
    zup = np.stack([cam[:, 0], cam[:, 2] - cam[:, 2].mean(), -cam[:, 1]], axis=1)
    zup[:, 2] -= zup[:, 2].min()
    mesh = bpy.data.meshes.new("artist_body")
    mesh.from_pydata((zup * 0.5).astype(np.float32), [], truth.faces.astype(np.int32))
    obj = bpy.data.objects.new("artist_body", mesh)
    obj.scale = (2.0, 2.0, 2.0)                   # the object transform is part of the mesh
    obj.location = (1.0, 0.5, 0.0)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    before = np.array([v.co[:] for v in mesh.vertices])
    assert bpy.ops.depth_pose.build_rig(selected_mesh=True) == {'FINISHED'}
    assert np.array_equal(np.array([v.co[:] for v in mesh.vertices]), before)   # untouched
    rig = blend.rig.find_rig(scene)
    bones = rig.armature.data.bones
    assert len(bones) == sk.NUM_JOINTS
    head, hip = bones["Head"].head_local, bones["HipCenter"].head_local
    assert head.z > hip.z + 0.4                                   # upright in the world
    assert bones["ShoulderLeft"].head_local.x > bones["ShoulderRight"].head_local.x + 0.2
    # the rigged body lies where the artist's mesh is
    body = blend.mesh.world_vertices(rig.body)
    from scipy.spatial import cKDTree
    d, _ = cKDTree(body).query(blend.mesh.world_vertices(obj))
    assert d.max() < 0.01
    # and the capture's poses fit with it
    scene.depth_pose.capture_dir = str(capture)
    assert bpy.ops.depth_pose.fit_poses() == {'FINISHED'}
    state = blend.keys.fit_state(rig.armature)
    assert state.frames == tuple(range(LIBRARY_POSES))
    core_rig = _core_rig(blend, scene)
    frames, poses = blend.keys.read_pose_keys(rig.armature)
    err = [1000 * np.linalg.norm(sk.forward_kinematics(core_rig.rest_joints, p)[0]
                                 - truth.pose_joints[k], axis=1).mean()
           for k, p in enumerate(poses)]
    # measured 18.9 mm mean, 15.7-24.4 per frame (the fit's own error on real anatomy:
    # the rig is the true body, its joints embedded)
    assert np.mean(err) < 23 and max(err) < 35, np.round(err, 1)


def test_reimport_after_the_rig_takes_the_rigs_transform(bpy, opened, blend):
    """Clouds imported again once the rig exists (at the default stride 4) are placed by
    the rig's transform, and the fitted body still lies on them (measured 27-36% of the
    body within 2 cm on this capture: points 2.7 cm apart on the body)."""
    from scipy.spatial import cKDTree

    rig = blend.rig.find_rig(opened)
    transform = blend.rig.rig_transform(rig.armature)
    opened.depth_pose.import_stride = 4
    assert bpy.ops.depth_pose.import_capture() == {'FINISHED'}
    root = blend.clouds.find_capture_collection(opened)
    np.testing.assert_allclose(blend.ids.stored_transform(root), transform, atol=1e-9)
    state = blend.keys.fit_state(rig.armature)
    poses = blend.clouds.pose_objects(opened)
    near = []
    for k in state.frames:
        opened.frame_set(state.first_frame + k)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        np.testing.assert_allclose(np.array(poses[k].evaluated_get(depsgraph).matrix_world),
                                   transform, atol=1e-6)
        body = blend.mesh.evaluated_vertices(rig.body, depsgraph)
        d, _ = cKDTree(_cloud_points(poses[k], depsgraph)).query(body)
        near.append(np.mean(d < NEAR))
    print(f"\n  stride 4: body vertices within 2 cm of the shown points: {np.round(near, 3)}")
    assert min(near) >= 0.2, near


def test_every_panel_default_is_the_cores(bpy, scene, addon):
    """The panel (scene settings) and the preferences start from the core's own values,
    read from the core's settings, never a number repeated in the add-on."""
    import inspect

    from depth_pose.core.fit import FitSettings
    from depth_pose.core.reconstruct import ReconstructSettings
    from depth_pose.core.rig import build_rig

    rec, fit = ReconstructSettings(), FitSettings()
    rig = inspect.signature(build_rig).parameters
    core = {"reconstruct_max_frames": rec.max_frames or 0,          # 0 = all frames
            "reconstruct_vertices": rec.target_vertices or 0,       # 0 = no decimation
            "voxel_mm": 1000 * rec.voxel_size,
            "weights": rig["weights"].default, "max_influences": rig["max_influences"].default,
            "solver": fit.solver, "correspondences": fit.correspondences,
            "max_iterations": fit.max_iterations}
    prefs_mod = importlib.import_module(addon.__name__ + ".prefs")
    assert set(prefs_mod.DEFAULTS) == set(core)
    prefs = prefs_mod.get(bpy.context)
    for name, value in core.items():
        for owner in (scene.depth_pose, prefs):
            got = owner.bl_rna.properties[name].default
            assert got == pytest.approx(value), (type(owner).__name__, name, got, value)
    from depth_pose.core.pipeline import PipelineSettings

    run = PipelineSettings()                  # the fit's motion options, scene settings only
    for name, value in (("smooth", run.smooth), ("feet", run.feet)):
        assert scene.depth_pose.bl_rna.properties[name].default == pytest.approx(value)


def _info_ms(line: str) -> tuple[float, float]:
    """(total ms, scene ms) from Fit Current Frame's report."""
    m = re.search(r"(\d+) ms \(fit (\d+) ms, scene (\d+) ms\)", line)
    assert m, line
    return float(m.group(1)), float(m.group(3))


def test_fit_current_frame_keys_that_frame_only_and_adds_little(bpy, opened, blend, staged,
                                                                 capsys):
    """Fit Current Frame: synchronous, only the scene's current pose frame re-keyed, no
    files written; what it adds to the fit itself (reading the rig back, keying) stays
    small once the capture is cached in the session."""
    rig = blend.rig.find_rig(opened)
    _, before = blend.keys.read_pose_keys(rig.armature)
    results = staged["out"] / "results.json"
    stamp = results.stat().st_mtime_ns
    first = blend.keys.fit_state(rig.armature).first_frame
    opened.depth_pose.max_iterations = 3
    timings = []
    for k in (1, 2):                      # the first call reads the capture, the second not
        opened.frame_set(first + k)
        capsys.readouterr()
        assert bpy.ops.depth_pose.fit_current_frame() == {'FINISHED'}
        info = _infos(capsys)[-1]
        assert f"fitted pose frame {k}: RMSE" in info and f"{POSE_FRAMES} frames keyed" in info
        timings.append(_info_ms(info))
        assert opened.frame_current == first + k
    print(f"\n  Fit Current Frame (total ms, scene ms): cold {timings[0]}, warm {timings[1]}")
    frames, after = blend.keys.read_pose_keys(rig.armature)
    assert len(frames) == POSE_FRAMES
    np.testing.assert_allclose(after[0].rotations, before[0].rotations, atol=1e-6)
    assert results.stat().st_mtime_ns == stamp                  # no files written
    state = blend.keys.fit_state(rig.armature)
    assert state.mean_rmse < 0.03
    assert timings[1][1] < 400, timings     # scene work of a warm call, ms (see report)
    # a scene frame before pose frame 0 says so
    opened.frame_set(first - 1)
    with pytest.raises(RuntimeError, match="before pose frame 0"):
        bpy.ops.depth_pose.fit_current_frame()


def test_fit_current_frame_reads_the_rig_back_only_after_an_edit(bpy, opened, blend, staged,
                                                                 addon):
    """The rig read back from the scene and its FitModel stay in the session across
    calls (stepping through frames); a weight painted on the body reads it again."""
    session = importlib.import_module(addon.__name__ + ".operators.session")
    rig = blend.rig.find_rig(opened)
    first = blend.keys.fit_state(rig.armature).first_frame
    opened.depth_pose.max_iterations = 3
    cache = session.get(opened)
    seen = []
    for k in (1, 2, 0):
        opened.frame_set(first + k)
        assert bpy.ops.depth_pose.fit_current_frame() == {'FINISHED'}
        seen.append((cache.read_rig, cache.fit_model))
    assert seen[0][0] is not None
    assert all(r is seen[0][0] and m is seen[0][1] for r, m in seen)      # read once
    group = max(rig.body.data.vertices[0].groups, key=lambda g: g.weight)
    group.weight *= 0.5                                                    # "painting"
    bpy.context.view_layer.update()          # as Blender's main loop does after a stroke
    opened.frame_set(first + 1)
    assert bpy.ops.depth_pose.fit_current_frame() == {'FINISHED'}
    assert cache.read_rig is not seen[0][0] and cache.fit_model is not seen[0][1]
    painted = blend.rig.read_weights(rig.body)
    np.testing.assert_allclose(cache.read_rig.weights[:1].toarray(), painted[:1].toarray())
    assert bpy.ops.depth_pose.fit_current_frame() == {'FINISHED'}
    assert cache.fit_model is not seen[0][1]


# ---- issue 11: what the viewport shows after Import -> Reconstruct -> Rig -> Fit -------------
# Measured in ``staged`` on the live scene (a new empty file, every stage through bpy.ops,
# the clouds imported before the scan and the rig). The first version left the body 0.9 m
# above its points: 1% of its vertices within 2 cm (1.4-2.8% on this capture).

def test_fitted_body_lies_on_the_shown_points_on_every_frame(staged):
    frames = staged["viewport"]["frames"]
    near = [f["near"] for f in frames]
    print(f"\n  body vertices within 2 cm of the shown points: {np.round(near, 3)}")
    assert [f["k"] for f in frames] == list(range(POSE_FRAMES))
    assert min(near) >= 0.20, near         # the bar (one view sees 33-52%)


def test_one_transform_for_clouds_scan_and_rig_floor_at_zero(staged):
    v = staged["viewport"]
    transform = v["rig_transform"]
    np.testing.assert_allclose(v["scan_transform"], transform, atol=1e-9)
    np.testing.assert_allclose(v["clouds_transform"], transform, atol=1e-9)
    assert len(v["cloud_matrices"]) == TURNTABLE_FRAMES + POSE_FRAMES
    for m in v["cloud_matrices"]:      # hidden objects are not evaluated: their matrix_basis
        np.testing.assert_allclose(m, transform, atol=1e-6)
    # the camera is where the capture put it: 1.3 m over the floor, pitched 15 deg down
    forward = transform[:3, :3] @ np.array([0.0, 0.0, 1.0])     # the optical axis
    pitch = np.degrees(np.arcsin(-forward[2]))
    print(f"\n  camera at z {transform[2, 3]:.3f} m, pitched {pitch:.2f} deg down")
    assert abs(transform[2, 3] - CAMERA_HEIGHT) < 0.03 and abs(pitch - CAMERA_TILT) < 1.0
    # the scan stands on the floor, and the rig's rest body is the scan
    scan_v, rest = v["scan_vertices"], v["rest_vertices"]
    assert abs(scan_v[:, 2].min()) < 0.03, scan_v[:, 2].min()
    assert rest.shape == scan_v.shape and np.abs(rest - scan_v).max() < 1e-4


def test_each_frame_shows_its_own_cloud_with_the_floor_at_zero(staged):
    for f in staged["viewport"]["frames"]:
        assert f["shown"] == [f["k"]]
        z = f["points"][:, 2]
        floor = np.abs(z) < NEAR
        print(f"\n  frame {f['k']}: {100 * floor.mean():.0f}% of points on z = 0 (+-2 cm), "
              f"1st percentile z {np.percentile(z, 1) * 1000:.0f} mm")
        assert floor.mean() > 0.1              # a tilted camera sees the floor, at z = 0
        assert np.percentile(z, 1) > -NEAR     # and nothing below it
        assert f["body"][:, 2].min() > -0.05   # the posed body does not sink into it


def test_armature_joints_are_the_subjects(staged, tilted_capture):
    """The posed bones' heads (evaluated, world) against the capture's true joints put in
    the world by the same transform."""
    v, truth = staged["viewport"], tilted_capture[1]
    errors = [1000 * np.linalg.norm(f["heads"] - world.apply(v["rig_transform"],
                                                             truth.pose_joints[f["k"]]),
                                    axis=1).mean() for f in v["frames"]]
    print(f"\n  mean joint error per frame (mm): {np.round(errors, 1)}")
    # measured 15.6-24.2 mm (the fit's own error on this held-out body, 3 frames)
    assert max(errors) < 35, errors
