"""Import a capture folder as point clouds, one object per frame; or any recording
(Azure Kinect/Femto .mkv, RealSense .bag, TUM, PLY/PCD or PNG folder), converted first
into a capture folder by the same converter as ``python -m depth_pose import``."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from . import _common, jobs
from .jobs import Call, JobOperator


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


@dataclass(frozen=True)
class Clouds:
    """What Import Capture read (no Blender data): the capture folder (converted from a
    recording when ``converted`` frames > 0), per sequence a list of (frame index,
    (N, 3) camera-space points m), and the camera-to-world transform (4, 4)."""

    folder: Path
    converted: int
    turntable: list
    poses: list
    transform: np.ndarray


def read_clouds(folder: Path, stride: int, transform=None, progress=None) -> Clouds:
    """Worker side of Import Capture: convert a recording if ``folder`` is one, read every
    frame's points on the ``stride`` grid, and (``transform`` None) place them by the
    capture's own floor. progress(fraction, message) -> True cancels."""
    from .. import blend
    from ..core import pipeline, world
    from ..core.capture import open_capture
    from ..core.errors import Cancelled, DepthPoseError

    converted = 0
    if folder.is_file() or folder.is_dir() and not _is_capture(folder):
        if progress is not None:
            progress(0.0, f"converting the recording {folder.name}")
        folder, conv = convert_source(folder, overwrite=True)  # our own output only
        converted = sum(conv.frames.values())
    capture = open_capture(folder, require_turntable=False, require_poses=False)
    frames = [("turntable", f) for f in capture.turntable] + [("poses", f) for f in capture.poses]
    if not frames:
        raise DepthPoseError(f"{folder}: no depth frames in turntable/ or poses/; "
                             "pick the folder that holds them")
    clouds = {"turntable": [], "poses": []}
    for i, (sequence, frame) in enumerate(frames):
        if progress is not None and progress(i / len(frames), f"reading frame {i + 1} of "
                                                              f"{len(frames)}"):
            raise Cancelled(f"import cancelled after {i} of {len(frames)} frames")
        clouds[sequence].append((frame.index,
                                 blend.clouds.frame_points_camera(capture, frame, stride)))
    if transform is None:   # the scene has no rig or scan yet: the capture's own floor
        transform = world.floor_transform(pipeline.capture_floor(capture))
    return Clouds(folder=folder, converted=converted, turntable=clouds["turntable"],
                  poses=clouds["poses"], transform=np.asarray(transform, np.float64))


class DEPTHPOSE_OT_import_capture(JobOperator, bpy.types.Operator):
    """Load the capture folder's depth frames as point clouds (pose frames on the timeline)"""

    bl_idname = "depth_pose.import_capture"
    bl_label = "Import Capture"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return jobs.poll_idle(cls) and _common.poll_capture(cls, context)

    def start(self, context):
        from .. import blend

        settings = context.scene.depth_pose
        folder = Path(bpy.path.abspath(settings.capture_dir))
        # one camera-to-world transform for clouds, scan and rig: the rig's or the
        # scan's where the scene has them, else (in the worker) the capture's floor
        return Call(read_clouds, (folder, settings.import_stride),
                    dict(transform=blend.clouds.capture_transform(context.scene)))

    def finish(self, context, clouds):
        from .. import blend

        scene = context.scene
        if clouds.converted:
            scene.depth_pose.capture_dir = str(clouds.folder)
            self.report({'INFO'}, f"converted the recording into the capture {clouds.folder} "
                                  f"({clouds.converted} frames)")
        first = scene.frame_start
        blend.clouds.build_capture_collection(scene, str(clouds.folder), clouds.turntable,
                                              clouds.poses, first, clouds.transform)
        if clouds.poses:
            scene.frame_end = first + len(clouds.poses) - 1
            scene.frame_set(first)
        n_points = sum(len(p) for seq in (clouds.turntable, clouds.poses) for _, p in seq)
        self.report({'INFO'}, f"imported {len(clouds.turntable)} turntable and "
                              f"{len(clouds.poses)} pose frames ({n_points} points)")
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
