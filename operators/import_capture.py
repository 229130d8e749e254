"""Import a capture folder as point clouds, one object per frame; or any recording
(Azure Kinect/Femto .mkv, RealSense .bag, TUM, PLY/PCD or PNG folder), converted first
into a capture folder by the same converter as ``python -m depth_pose import``."""
from pathlib import Path

import bpy

from . import _common

def _sensor_items():
    from ..core.sensors import SENSORS

    return [("AUTO", "Auto", "the source's own calibration, or the preset of its size")] + \
        [(name, name, f"{i.width}x{i.height}, fx {i.fx:.1f}") for name, i in SENSORS.items()]


#: Sensor choices of the file browser (a module-level list: Blender keeps no copy of
#: enum strings).
_SENSOR_ITEMS = _sensor_items()


def convert_source(source: Path, out: Path | None = None, sensor: str | None = None,
                   overwrite: bool = False):
    """Convert a recording into a capture folder (default: ``<source>_capture`` beside it).

    Returns (capture folder, ImportReport). A per-frame file (PLY, PCD, PNG, depth.txt)
    stands for its folder.
    """
    from ..core.importers import import_source

    source = Path(source)
    if source.is_file() and source.suffix.lower() in (".ply", ".pcd", ".png", ".txt"):
        source = source.parent
    if out is None:
        out = source.parent / f"{source.stem if source.is_file() else source.name}_capture"
    report = import_source(source, out, sensor=sensor, overwrite=overwrite)
    return out, report


def _is_capture(folder: Path) -> bool:
    return (folder / "turntable").is_dir() and any((folder / "turntable").glob("depth_*.png")) \
        or (folder / "poses").is_dir() and any((folder / "poses").glob("depth_*.png"))


class DEPTHPOSE_OT_import_capture(bpy.types.Operator):
    """Load the capture folder's depth frames as point clouds (pose frames on the timeline)"""

    bl_idname = "depth_pose.import_capture"
    bl_label = "Import Capture"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        settings = _common.settings(context)
        if settings is None or not settings.capture_dir.strip():
            cls.poll_message_set("Set the capture folder first")
            return False
        return True

    def execute(self, context):
        from .. import bpy_glue
        from ..core.capture import open_capture
        from ..core.errors import DepthPoseError

        scene = context.scene
        settings = scene.depth_pose
        folder = Path(bpy.path.abspath(settings.capture_dir))
        wm = context.window_manager
        try:
            if folder.is_file() or folder.is_dir() and not _is_capture(folder):
                folder, conv = convert_source(folder, overwrite=True)  # our own output only
                settings.capture_dir = str(folder)
                self.report({'INFO'}, f"converted the recording into the capture {folder} "
                                      f"({sum(conv.frames.values())} frames)")
            capture = open_capture(folder, require_turntable=False, require_poses=False)
            frames = [("turntable", f) for f in capture.turntable] + \
                     [("poses", f) for f in capture.poses]
            if not frames:
                raise DepthPoseError(f"{folder}: no depth frames in turntable/ or poses/; "
                                     "pick the folder that holds them")
            clouds = {"turntable": [], "poses": []}
            wm.progress_begin(0, len(frames))
            try:
                for i, (sequence, frame) in enumerate(frames):
                    points = bpy_glue.frame_points_camera(capture, frame, settings.import_stride)
                    clouds[sequence].append((frame.index, points))
                    wm.progress_update(i + 1)
            finally:
                wm.progress_end()
            # one camera-to-world transform for clouds, scan and rig: the rig's or the
            # scan's where the scene has them, else the capture's own floor
            transform = bpy_glue.capture_transform(scene)
            if transform is None:
                from ..core import stages

                transform = stages.floor_transform(stages.capture_floor(capture))
        except DepthPoseError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        except ImportError as exc:
            if not exc.name or exc.name.split(".")[0] in __name__.split("."):
                raise  # our own module: a bug, keep the traceback
            self.report({'ERROR'}, f"Python package '{exc.name}' is missing from this Blender; "
                                   "install a Depth Pose build that bundles its wheels")
            return {'CANCELLED'}

        first = scene.frame_start
        bpy_glue.build_capture_collection(scene, str(folder), clouds["turntable"],
                                          clouds["poses"], first, transform)
        if clouds["poses"]:
            scene.frame_end = first + len(clouds["poses"]) - 1
            scene.frame_set(first)
        n_points = sum(len(p) for seq in clouds.values() for _, p in seq)
        self.report({'INFO'}, f"imported {len(clouds['turntable'])} turntable and "
                              f"{len(clouds['poses'])} pose frames ({n_points} points)")
        return {'FINISHED'}


class DEPTHPOSE_OT_import_recording(bpy.types.Operator):
    """Convert a recording (MKV, bag, TUM, PLY/PCD or PNG folder) into a capture folder and import it"""

    bl_idname = "depth_pose.import_recording"
    bl_label = "Import Recording"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: bpy.props.StringProperty(subtype='FILE_PATH', options={'SKIP_SAVE'})
    directory: bpy.props.StringProperty(subtype='DIR_PATH', options={'SKIP_SAVE'})
    filter_glob: bpy.props.StringProperty(default="*.mkv;*.bag;*.ply;*.pcd;*.png;*.txt",
                                          options={'HIDDEN'})
    out_dir: bpy.props.StringProperty(
        name="Capture Folder", subtype='DIR_PATH',
        description="where to write the capture (empty: <source>_capture beside the source)")
    sensor: bpy.props.EnumProperty(name="Sensor", items=_SENSOR_ITEMS,
                                   description="intrinsics preset for sources without their own")
    overwrite: bpy.props.BoolProperty(name="Overwrite",
                                      description="replace an earlier import in that folder")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        from ..core.errors import DepthPoseError

        settings = _common.settings(context)
        raw = self.filepath.strip() or self.directory.strip()
        if not raw:
            self.report({'ERROR'}, "Pick a recording file or folder")
            return {'CANCELLED'}
        source = Path(bpy.path.abspath(raw))
        if source.name == "" or not source.exists() and source.parent.is_dir():
            source = source.parent  # a folder picked in the browser (no file name)
        out = Path(bpy.path.abspath(self.out_dir)) if self.out_dir.strip() else None
        try:
            out, report = convert_source(source, out, None if self.sensor == 'AUTO' else self.sensor,
                                         self.overwrite)
        except DepthPoseError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        except ImportError as exc:
            self.report({'ERROR'}, f"Python package '{exc.name}' is missing from this Blender; "
                                   "install a Depth Pose build that bundles its wheels")
            return {'CANCELLED'}
        for _, why in report.skipped:
            self.report({'WARNING'}, f"skipped: {why}")
        self.report({'INFO'}, f"wrote capture {out}: " + ", ".join(
            f"{n} {name} frames" for name, n in report.frames.items()))
        settings.capture_dir = str(out)
        return bpy.ops.depth_pose.import_capture()


def _menu(self, context):
    self.layout.operator(DEPTHPOSE_OT_import_recording.bl_idname,
                         text="Depth Recording (.mkv, .bag, clouds, TUM)")


classes = (DEPTHPOSE_OT_import_capture, DEPTHPOSE_OT_import_recording)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.TOPBAR_MT_file_import.append(_menu)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(_menu)
    _unregister()
