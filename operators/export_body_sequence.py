"""Export Body Sequence: the posed body of every fitted frame, with the artist's
reshaping, one PLY or OBJ file a frame (the work is in ``blend.reshape``)."""
from __future__ import annotations

from pathlib import Path

import bpy

from .. import blend
from . import _common


class DEPTHPOSE_OT_export_body_sequence(bpy.types.Operator):
    """Write the posed body of every fitted frame (with the artist's reshaping) as one
    PLY or OBJ file per frame"""

    bl_idname = "depth_pose.export_body_sequence"
    bl_label = "Export Body Sequence"
    bl_options = {'REGISTER'}

    directory: bpy.props.StringProperty(name="Folder", subtype='DIR_PATH')
    file_format: bpy.props.EnumProperty(
        name="Format", items=(('PLY', "PLY", "Binary PLY"), ('OBJ', "OBJ", "Text OBJ")),
        default='PLY')

    @classmethod
    def poll(cls, context):
        return _common.poll_keys(cls, context)

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        from ..core.errors import DepthPoseError

        objects = blend.rig.find_rig(context.scene)
        state = blend.keys.fit_state(objects.armature)
        wm = context.window_manager
        wm.progress_begin(0, len(state.frames))
        try:
            paths = blend.reshape.export_body_sequence(context, objects, state.frames, state.first_frame,
                                         bpy.path.abspath(self.directory), self.file_format,
                                         progress=wm.progress_update)
        except DepthPoseError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        finally:
            wm.progress_end()
        self.report({'INFO'}, f"wrote {len(paths)} {self.file_format} bodies to "
                              f"{Path(bpy.path.abspath(self.directory))}")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_export_body_sequence,)
register, unregister = bpy.utils.register_classes_factory(classes)
