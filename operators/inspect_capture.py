"""Inspect Capture: a picture per frame of what cleaning kept and removed."""
from __future__ import annotations

import bpy

from . import _common, jobs
from .jobs import Call, JobOperator


class DEPTHPOSE_OT_inspect_capture(JobOperator, bpy.types.Operator):
    """Clean every frame as the fit does and draw it (person kept, floor and walls
    removed, what else was dropped, the tracker skeleton, front and top views) into
    CAPTURE/inspect/, with a contact sheet per sequence; failed frames are marked"""

    bl_idname = "depth_pose.inspect_capture"
    bl_label = "Inspect Capture"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        return jobs.poll_idle(cls) and _common.poll_capture(cls, context)

    def start(self, context):
        from ..core.inspect import inspect_capture

        return Call(inspect_capture, (_common.capture_folder(context),))

    def finish(self, context, rep):
        for seq, index, why in rep.failed[:10]:
            self.report({'WARNING'}, f"{seq} frame {index}: {why}")
        for sheet in rep.sheets:            # viewable in an Image Editor
            bpy.data.images.load(str(sheet), check_existing=True).reload()
        where = rep.sheets[0].parent if rep.sheets else "nowhere"
        self.report({'INFO'}, f"drew {len(rep.pictures)} frames ({len(rep.failed)} failed), "
                              f"{rep.seconds_per_frame:.2f} s per frame, in {where} (contact "
                              "sheets loaded as images)")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_inspect_capture,)
register, unregister = bpy.utils.register_classes_factory(classes)
