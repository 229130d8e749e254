"""FBX and BVH export settings for the applications animators send the motion to (no bpy).

Each preset is the keyword arguments of Blender's own exporters
(``bpy.ops.export_scene.fbx`` / ``bpy.ops.export_anim.bvh``) that make the file arrive
at the right size and the right way up. Blender's world is Z up, metres.

FBX:

* Unity (metres, Y up): "Apply Scale: FBX All" writes the data in metres with
  UnitScaleFactor 100 (100 cm per file unit), which Unity reads as 1 m per unit with
  every object at scale 1; forward -Z / up Y, and ``bake_space_transform`` bakes the
  axis change into the data so the objects carry no -90 degree X rotation in Unity.
* Unreal (centimetres, Z up): "Apply Scale: None" writes the data in centimetres
  (UnitScaleFactor 1), Unreal's own unit, objects at scale 1; forward -Z / up Y, which
  Unreal's "Convert Scene" turns to its Z up. Unreal makes the armature object itself
  a root bone unless it is named "Armature" (the export renames nothing).
* Mixamo (upload for rigging or animation): as Unity, metres, Y up, leaf bones off,
  textures embedded.
* Generic: Blender's defaults with leaf bones off (what the add-on wrote before).

All: ``add_leaf_bones`` off (no "_end" bones that other tools show as extra joints);
bones' primary axis Y, secondary X (Blender's own bone axes, so rotations need no
re-orientation and a re-import matches); animation baked every frame with start and end
keyed, no simplification (keys are the fit's frames).

BVH (always Y up in the file: the add-on turns a copy of the armature, Blender's
exporter writes armature space as is): Unity, Mixamo and Generic in metres; Unreal in
centimetres (``global_scale`` 100).

These settings are the documented meaning of each exporter option; they are checked
here by re-importing each file with Blender's own importers (tests/test_export.py), not
in the applications themselves.
"""
from __future__ import annotations

TARGETS = ("GENERIC", "UNITY", "UNREAL", "MIXAMO")

_FBX_COMMON = dict(
    object_types={'ARMATURE', 'MESH'}, add_leaf_bones=False,
    primary_bone_axis='Y', secondary_bone_axis='X',
    bake_anim=True, bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
    bake_anim_force_startend_keying=True, bake_anim_step=1.0,
    bake_anim_simplify_factor=0.0, use_armature_deform_only=False,
)

FBX_PRESETS = {
    "GENERIC": dict(_FBX_COMMON),
    "UNITY": dict(_FBX_COMMON, apply_unit_scale=True, apply_scale_options='FBX_SCALE_ALL',
                  global_scale=1.0, axis_forward='-Z', axis_up='Y',
                  bake_space_transform=True),
    "UNREAL": dict(_FBX_COMMON, apply_unit_scale=True, apply_scale_options='FBX_SCALE_NONE',
                   global_scale=1.0, axis_forward='-Z', axis_up='Y',
                   bake_space_transform=False),
    "MIXAMO": dict(_FBX_COMMON, apply_unit_scale=True, apply_scale_options='FBX_SCALE_ALL',
                   global_scale=1.0, axis_forward='-Z', axis_up='Y',
                   bake_space_transform=True, path_mode='COPY', embed_textures=True),
}

#: BVH: (file units per metre, Y up in the file).
BVH_PRESETS = {
    "GENERIC": (1.0, True),
    "UNITY": (1.0, True),
    "UNREAL": (100.0, True),
    "MIXAMO": (1.0, True),
}


def fbx_settings(target: str) -> dict:
    """Keyword arguments for ``export_scene.fbx`` (a copy) for ``target`` in TARGETS."""
    from .errors import DepthPoseError

    if target not in FBX_PRESETS:
        raise DepthPoseError(f"export target {target!r}: use one of {', '.join(TARGETS)}")
    return dict(FBX_PRESETS[target])


def bvh_settings(target: str) -> tuple[float, bool]:
    from .errors import DepthPoseError

    if target not in BVH_PRESETS:
        raise DepthPoseError(f"export target {target!r}: use one of {', '.join(TARGETS)}")
    return BVH_PRESETS[target]
