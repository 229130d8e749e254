"""FBX and BVH exports for Unity, Unreal and Mixamo (core/export_presets.py), each
re-imported through Blender's own importers: joints of every frame within 1 mm of the
armature's, root motion present, the file's units as the target expects."""
from __future__ import annotations

import re

import numpy as np
import pytest

from depth_pose.core import export_presets
from depth_pose.core import skeleton as sk

N_FRAMES = 5
#: The task's bar: joints after import equal before within 1 mm (at the target's scale,
#: read back in metres). Measured: FBX 0.00-0.01 mm, BVH 0.00-0.01 mm on this rig.
JOINT_BAR_M = 1e-3


@pytest.fixture
def keyed(bpy, built, blend, random_pose):
    """The small rig keyed with N_FRAMES random poses, each with root travel."""
    rng = np.random.default_rng(5)
    fitted = {k: (random_pose(rng, 40.0), 0.01) for k in range(N_FRAMES)}
    blend.keys.key_fits(bpy.context.scene, built.armature, fitted, first_frame=1, replace_all=True)
    return built


def _heads(arm, scene, frame):
    scene.frame_set(frame)
    m = np.array(arm.matrix_world)
    return np.array([m[:3, :3] @ np.array(arm.pose.bones[n].head) + m[:3, 3]
                     for n in sk.JOINT_NAMES])


def _compare(bpy, scene, ours, theirs):
    worst, travel = 0.0, 0.0
    root0 = _heads(theirs, scene, 1)[sk.ROOT]
    for f in range(1, N_FRAMES + 1):
        a, b = _heads(ours, scene, f), _heads(theirs, scene, f)
        worst = max(worst, float(np.linalg.norm(a - b, axis=1).max()))
        travel = max(travel, float(np.linalg.norm(b[sk.ROOT] - root0)))
    return worst, travel


def _export(bpy, scene, fmt, target, path):
    s = scene.depth_pose
    s.export_format = fmt
    s.export_path = str(path)
    assert bpy.ops.depth_pose.export_animation(target_app=target) == {'FINISHED'}
    return path


@pytest.mark.parametrize("target", ["UNITY", "UNREAL", "MIXAMO", "GENERIC"])
def test_fbx_round_trip(bpy, scene, keyed, tmp_path, target):
    path = _export(bpy, scene, 'FBX', target, tmp_path / f"{target}.fbx")
    before = set(bpy.data.objects)
    bpy.ops.import_scene.fbx(filepath=str(path), use_anim=True, anim_offset=0.0)  # frame f at f/fps
    new = [o for o in bpy.data.objects if o not in before]
    arm = next(o for o in new if o.type == 'ARMATURE')
    assert sorted(b.name for b in arm.data.bones) == sorted(sk.JOINT_NAMES)   # no leaf bones
    assert any(o.type == 'MESH' for o in new)
    worst, travel = _compare(bpy, scene, keyed.armature, arm)
    print(f"\nFBX {target}: worst joint {1000 * worst:.3f} mm, root travel {100 * travel:.1f} cm")
    assert worst < JOINT_BAR_M and travel > 0.05
    unit_cm, up_axis = _fbx_units_and_up(path)
    print(f"FBX {target}: UnitScaleFactor {unit_cm} cm per file unit, up axis {up_axis}")
    assert (unit_cm, up_axis) == EXPECTED_FBX[target]


#: What each target reads (core/export_presets.py): centimetres per file unit (FBX's
#: UnitScaleFactor) and the up axis (0 X, 1 Y, 2 Z; the front/coord axes follow).
EXPECTED_FBX = {"UNITY": (100.0, 1), "MIXAMO": (100.0, 1), "UNREAL": (1.0, 1),
                "GENERIC": (1.0, 1)}


def _fbx_units_and_up(path):
    """(UnitScaleFactor, UpAxis) of a binary FBX's GlobalSettings (Blender's own parser)."""
    from io_scene_fbx import parse_fbx

    root, _ = parse_fbx.parse(str(path))
    settings = next(e for e in root.elems if e.id == b"GlobalSettings")
    props = next(e for e in settings.elems if e.id == b"Properties70")
    values = {e.props[0]: e.props[-1] for e in props.elems}
    return float(values[b"UnitScaleFactor"]), int(values[b"UpAxis"])


def _bvh_offsets(path):
    text = path.read_text()
    return np.array([[float(v) for v in m.groups()] for m in
                     re.finditer(r"OFFSET\s+(\S+)\s+(\S+)\s+(\S+)", text)])


@pytest.mark.parametrize("target", ["UNITY", "UNREAL"])
def test_bvh_round_trip_and_units(bpy, scene, keyed, tmp_path, target):
    scale, _ = export_presets.bvh_settings(target)
    path = _export(bpy, scene, 'BVH', target, tmp_path / f"{target}.bvh")
    offsets = _bvh_offsets(path)
    rest = np.array([keyed.armature.data.bones[n].head_local for n in sk.JOINT_NAMES])
    # the trunk bone (ShoulderCenter -> Spine) is ~0.2-0.3 m: in the file's units
    trunk = np.linalg.norm(rest[sk.JOINT_INDEX["Spine"]] - rest[sk.ROOT])
    file_trunk = np.linalg.norm(offsets, axis=1)
    assert np.any(np.abs(file_trunk - scale * trunk) < 1e-3 * scale)
    before = set(bpy.data.objects)
    bpy.ops.import_anim.bvh(filepath=str(path), frame_start=1, use_fps_scale=False,
                            update_scene_fps=False, update_scene_duration=False,
                            global_scale=1.0 / scale)
    arm = next(o for o in bpy.data.objects if o not in before and o.type == 'ARMATURE')
    worst, travel = _compare(bpy, scene, keyed.armature, arm)
    print(f"\nBVH {target}: worst joint {1000 * worst:.3f} mm, root travel {100 * travel:.1f} cm")
    assert worst < JOINT_BAR_M and travel > 0.05
