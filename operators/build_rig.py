"""Build Rig: the armature and the weight-painted body from the reconstructed scan."""
from __future__ import annotations

import bpy

from . import _common, jobs
from .jobs import Call, JobOperator


def _selected_body(context):
    """The active object if it is a mesh of the user's (not one of the add-on's), else None."""
    from .. import blend

    obj = context.active_object
    if obj is None or obj.type != 'MESH' or obj.get(blend.ids.ROLE):
        return None
    return obj


class DEPTHPOSE_OT_build_rig(JobOperator, bpy.types.Operator):
    """Embed the 18-joint skeleton in the scan (or in the selected body mesh) and weight
    the body: an armature and a skinned mesh (replaces the previous rig)"""

    bl_idname = "depth_pose.build_rig"
    bl_label = "Build Rig"
    bl_options = {'REGISTER', 'UNDO'}

    selected_mesh: bpy.props.BoolProperty(
        name="From Selected Mesh",
        description="Rig the active mesh object (a body scan standing upright along +Z, "
                    "facing -Y, as in Blender's front view) instead of the reconstructed "
                    "body; the mesh itself is left as it is",
        default=False)
    rest_pose: bpy.props.EnumProperty(
        name="Rest Pose",
        items=(('CAPTURED', "As Captured", "The rest pose the subject stood in"),
               ('T', "T-Pose", "Arms level, legs straight"),
               ('A', "A-Pose", "Arms 45 degrees below level, legs straight")),
        description="Rest pose of the armature (the body is posed into it by its weights; "
                    "fitted poses are relative to it)",
        default='CAPTURED')

    @classmethod
    def poll(cls, context):
        from .. import blend

        if not jobs.poll_idle(cls):
            return False
        if blend.scan.find_scan(context.scene) is None and _selected_body(context) is None:
            cls.poll_message_set("Reconstruct the body first (Body panel), or select a body "
                                 "mesh")
            return False
        return True

    def start(self, context):
        from .. import blend, prefs
        from ..core import pipeline
        from ..core.errors import DepthPoseError
        from . import session

        prefs.ensure_defaults(context)
        s = context.scene.depth_pose
        scan = blend.scan.find_scan(context.scene)
        self._from_mesh = None
        if self.selected_mesh or scan is None:
            obj = _selected_body(context)
            if obj is None:
                raise DepthPoseError("Build Rig from Selected Mesh: select a body mesh object "
                                     "(not one the add-on made) first")
            vertices, faces = blend.mesh.evaluated_arrays(obj, context.evaluated_depsgraph_get())
            self._from_mesh = obj.name
            self._label = f"{obj.name}, {s.weights.replace('_', ' ')}, up to " \
                          f"{s.max_influences} bones per vertex"
            return Call(pipeline.make_rig_from_mesh, (vertices, faces, (0.0, 0.0, 1.0),
                                                    (0.0, -1.0, 0.0)),
                        dict(weights=s.weights, max_influences=s.max_influences))
        cache = session.get(context.scene)
        body = cache.body
        if body is not None and cache.body_token == scan.get(blend.ids.TOKEN) \
                and len(body.vertices) == len(scan.data.vertices):
            vertices, faces = body.vertices, body.faces          # exact, as reconstructed
        else:
            vertices, faces = blend.scan.scan_arrays(scan)       # saved file, or edited scan
        self._transform = blend.ids.stored_transform(scan)
        self._scan = scan.name
        capture = _common.capture_folder(context) or _common.folder(scan.get(blend.ids.SOURCE, ""))
        if capture is not None and not capture.is_dir():
            capture = None
        self._label = f"{s.weights.replace('_', ' ')}, up to {s.max_influences} bones per vertex"
        return Call(pipeline.make_rig, (vertices, faces),
                    dict(capture_dir=capture, weights=s.weights, max_influences=s.max_influences))

    def finish(self, context, built):
        import numpy as np

        from .. import blend
        from . import session

        if self._from_mesh is not None:               # (build, mesh frame -> rig frame)
            built, to_rig = built
            self._transform = np.linalg.inv(to_rig)   # the rig's frame -> the world
            self._scan = self._from_mesh
        if self.rest_pose != 'CAPTURED':
            from dataclasses import replace

            from ..core import restpose
            built = replace(built, rig=restpose.repose_rig(built.rig, self.rest_pose.lower())[0])
        objects = blend.rig.build_rig(context, built.rig, self._transform)
        token = session.new_token()
        objects.armature[blend.ids.TOKEN] = token
        cache = session.get(context.scene)
        cache.rig, cache.rig_token = built.rig, token
        scan = bpy.data.objects.get(self._scan)
        if scan is not None:
            scan.hide_set(True)
        for message in built.messages:
            self.report({'WARNING'}, message)
        self.report({'INFO'}, f"rig: 18 bones, {len(built.rig.rest_vertices)} body vertices "
                              f"weighted ({self._label}), {built.seconds:.1f} s")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_build_rig,)
register, unregister = bpy.utils.register_classes_factory(classes)
