"""Reconstruct Body: the complete body mesh from the capture's turntable."""
from __future__ import annotations

import bpy

from . import _common, jobs
from .jobs import Call, JobOperator


class DEPTHPOSE_OT_reconstruct_body(JobOperator, bpy.types.Operator):
    """Fuse the 360-degree turntable frames into one closed body mesh (the scan)"""

    bl_idname = "depth_pose.reconstruct_body"
    bl_label = "Reconstruct Body"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return jobs.poll_idle(cls) and _common.poll_capture(cls, context)

    def start(self, context):
        from .. import prefs
        from ..core import pipeline
        from ..core.reconstruct import ReconstructSettings

        prefs.ensure_defaults(context)
        s = context.scene.depth_pose
        settings = ReconstructSettings(
            max_frames=s.reconstruct_max_frames or None,
            target_vertices=s.reconstruct_vertices or None,
            voxel_size=s.voxel_mm / 1000.0)
        self._source = str(_common.capture_folder(context))
        return Call(pipeline.reconstruct, (_common.capture_folder(context), settings))

    def finish(self, context, body):
        from .. import blend
        from ..core import world
        from . import session

        token = session.new_token()
        rep = body.report
        blend.scan.build_scan(context, body.vertices, body.faces,
                              world.floor_transform(body.floor), floor=body.floor,
                              watertight=rep.watertight, frames_used=rep.frames_used,
                              source=self._source, token=token)
        cache = session.get(context.scene)
        cache.body, cache.body_token = body, token
        for message in body.messages:
            self.report({'WARNING'}, message)
        self.report({'INFO'}, f"body: {rep.vertices} vertices, "
                              f"{'watertight' if rep.watertight else 'NOT watertight'}, "
                              f"{len(rep.frames_used)} of {rep.frames_total} turntable frames "
                              f"(turn {rep.turn_deg:.0f} deg), {rep.seconds['total']:.1f} s")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_reconstruct_body,)
register, unregister = bpy.utils.register_classes_factory(classes)
