"""Scene settings: one PropertyGroup behind ``Scene.depth_pose``.

The stage settings that have a user default are declared in prefs.py (``DEFAULTS``,
the same properties as on the add-on preferences, with the core's defaults); this
module only uses them, so prefs never imports props.
"""
import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty,
                       StringProperty)

from .prefs import CORE, DEFAULTS


class DEPTHPOSE_PG_settings(bpy.types.PropertyGroup):
    """Depth Pose settings of a scene (saved with the .blend)."""

    capture_dir: StringProperty(
        name="Capture Folder",
        description="Folder holding intrinsics.json, turntable/ and poses/",
        subtype='DIR_PATH',
    )
    output_dir: StringProperty(
        name="Output Folder",
        description="Folder the results (results.json, model.ply, completed/) are written to "
                    "(empty: the fit writes no files)",
        subtype='DIR_PATH',
    )
    import_stride: IntProperty(
        name="Point Stride",
        description="Import every Nth pixel in each image direction (1 = every pixel)",
        default=4, min=1, max=32,
    )
    reconstruct_max_frames: DEFAULTS["reconstruct_max_frames"]()
    reconstruct_vertices: DEFAULTS["reconstruct_vertices"]()
    voxel_mm: DEFAULTS["voxel_mm"]()
    weights: DEFAULTS["weights"]()
    max_influences: DEFAULTS["max_influences"]()
    solver: DEFAULTS["solver"]()
    correspondences: DEFAULTS["correspondences"]()
    max_iterations: DEFAULTS["max_iterations"]()
    smooth: FloatProperty(
        name="Smooth (Hz)", default=CORE["smooth"], min=0.0, soft_max=15.0, step=50,
        description="Clean the motion over the fitted frames: a robust smoothing spline whose "
                    "cut-off this is (5 Hz suits people; 0 = off). Fit Poses on all frames only")
    feet: BoolProperty(
        name="Feet on Floor", default=CORE["feet"],
        description="Keep a foot in contact with the floor planted (no sliding, floating or "
                    "penetration; two-bone leg IK). Fit Poses on all frames only")
    fit_scope: EnumProperty(name="Frames", default='ALL', items=(
        ('ALL', "All Frames", "Fit every pose frame of the capture"),
        ('CURRENT', "Current Frame", "Fit only the pose frame shown at the current scene frame"),
    ))
    replace_results: BoolProperty(
        name="Replace Results",
        description="Let Fit Poses replace results another run left in the output folder "
                    "(only results.json, model.ply, completed/ and scene.blend)",
        default=False,
    )
    bake_scope: EnumProperty(name="Frames", default='CURRENT', items=(
        ('CURRENT', "Current Frame", "Bake the body at the current frame"),
        ('ALL', "Every Fitted Frame", "Bake one mesh per fitted pose frame"),
    ))
    export_format: EnumProperty(name="Format", default='BVH', items=(
        ('BVH', "BVH", "Skeleton motion (Blender's BVH exporter)"),
        ('FBX', "FBX", "Armature, skinned body and animation (Blender's FBX exporter)"),
    ))
    bvh_y_up: BoolProperty(
        name="Y Up",
        description="Write the BVH Y up, -Z forward, as BVH files usually are (Blender's BVH "
                    "importer reads it upright with its default axes); off: Blender's Z up as is",
        default=True,
    )
    export_path: StringProperty(
        name="Export File",
        description="File to write (the extension follows the format)",
        subtype='FILE_PATH',
    )
    defaults_loaded: BoolProperty(options={'HIDDEN'}, default=False)


_classes = (DEPTHPOSE_PG_settings,)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)


def register():
    _register_classes()
    bpy.types.Scene.depth_pose = PointerProperty(type=DEPTHPOSE_PG_settings)


def unregister():
    del bpy.types.Scene.depth_pose
    _unregister_classes()
