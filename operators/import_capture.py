"""Import a capture folder as point clouds, one object per frame."""
from pathlib import Path

import bpy

from . import _common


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


classes = (DEPTHPOSE_OT_import_capture,)
register, unregister = bpy.utils.register_classes_factory(classes)
