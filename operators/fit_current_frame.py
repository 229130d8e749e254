"""Fit Current Frame: the rig fitted to the one pose frame the scene shows, keyed, at once.

For an animator stepping through the timeline (issue 17): synchronous (no job), no
files written, and nothing read twice that can be kept: the opened capture and its
pose background stay in the session (operators/session.py) until the folder changes;
the rig read back from the scene and its FitModel stay there until the rig's signature
changes (session.rig_signature: its token, or an edit of its mesh, weights, shape keys
or bones). The frame is fitted by ``core.track.fit_depth_frame`` warm-started from a
neighbouring keyed frame's pose when there is one (cleaned in its box, 3 iterations),
as Fit Poses fits a sequence.
"""
from __future__ import annotations

import time

import bpy

from . import _common, jobs


def fit_one_frame(capture, background, model, k: int, settings, previous=None):
    """The core fit of pose frame ``k`` alone: a ``FrameFit``.

    capture: ``core.capture.Capture``; background: its pose frames' background; model:
    ``core.fitmodel.FitModel`` of the rig (camera space); settings: ``core.fit.FitSettings``;
    previous: a ``FrameFit`` of a neighbouring frame to start from, or None (the frame
    is cleaned whole and started from its tracker skeleton or the rest body). Raises
    DepthPoseError (no such frame, no person, a diverged fit).
    """
    from ..core.errors import DepthPoseError
    from ..core.pipeline import frame_tracker
    from ..core.track import fit_depth_frame

    by_index = {f.index: f for f in capture.poses}
    if k not in by_index:
        raise DepthPoseError(f"{capture.root / 'poses'}: no pose frame {k} (the capture has "
                             f"frames 0-{len(capture.poses) - 1}); go to a pose frame")
    frame = by_index[k]
    depth = capture.depth(frame)
    tracker, _ = frame_tracker(capture, frame, depth, background.floor_plane)
    return fit_depth_frame(model, depth, capture.intrinsics, background, tracker, previous,
                           settings, name=capture.relative(frame.depth)).fit


def cached_model(context, objects, cache, settings):
    """The rig read back from the scene and its FitModel, from the session while the
    rig's signature (session.rig_signature) and the fit's spacings are unchanged."""
    from .. import blend
    from ..core.fitmodel import FitModel
    from . import session

    arm = objects.armature
    fallback = cache.rig.weights if cache.rig is not None \
        and cache.rig_token == arm.get(blend.ids.TOKEN) else None
    key = session.rig_signature(context, objects) + (id(fallback),)
    if cache.read_rig is None or cache.read_rig_key != key:
        cache.read_rig = blend.rig.rig_from_objects(objects, fallback_weights=fallback)
        cache.read_rig_key, cache.fit_model = key, None       # painted weights
    model_key = (settings.energy_spacing, settings.sample_spacing)
    if cache.fit_model is None or cache.fit_model_key != model_key:
        cache.fit_model, cache.fit_model_key = FitModel(cache.read_rig, settings), model_key
    return cache.fit_model


def neighbour_fit(model, armature, first: int, k: int):
    """A ``FrameFit`` holding the keyed pose of pose frame k - 1, else k + 1 (the
    frames the rig's fit keyed), to warm-start frame k from; None when neither is keyed."""
    from .. import blend
    from ..core.fitmodel import FrameFit
    from ..core.skeleton import forward_kinematics

    state = blend.keys.fit_state(armature)
    if state is None or state.first_frame != first:
        return None
    keyed = set(state.frames)
    near = [n for n in (k - 1, k + 1) if n in keyed]
    if not near:
        return None
    frames, poses = blend.keys.read_pose_keys(armature)
    by_frame = {int(round(f)) - first: p for f, p in zip(frames, poses)}
    for n in near:
        if n in by_frame:
            pose = by_frame[n]
            joints, _ = forward_kinematics(model.rig.rest_joints, pose)
            return FrameFit(pose=pose, joints=joints, init_pose=pose, init_joints=joints,
                            energies=(0.0,), iterations=0, converged=True, seconds=0.0)
    return None


class DEPTHPOSE_OT_fit_current_frame(bpy.types.Operator):
    """Fit the rig to the pose frame shown at the current scene frame and key it (writes
    no files; Fit Poses fits every frame into the results folder)"""

    bl_idname = "depth_pose.fit_current_frame"
    bl_label = "Fit Current Frame"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return (jobs.poll_idle(cls) and _common.poll_capture(cls, context)
                and _common.poll_rig(cls, context))

    def execute(self, context):
        try:
            return self._fit(context)
        except Exception as exc:
            if jobs.report_failure(self, exc):
                return {'CANCELLED'}
            raise

    def _fit(self, context):
        from .. import blend, prefs
        from ..core.errors import DepthPoseError
        from . import session

        t0 = time.perf_counter()
        prefs.ensure_defaults(context)
        scene = context.scene
        s = scene.depth_pose
        objects = blend.rig.find_rig(scene)
        arm = objects.armature
        first = blend.keys.pose_first_frame(scene, arm)
        k = _common.current_pose_frame(scene, first)
        data = session.pose_data(scene, _common.capture_folder(context))
        cache = session.get(scene)
        settings = _common.fit_settings(s)
        model = cached_model(context, objects, cache, settings)
        previous = neighbour_fit(model, arm, first, k)
        t_read = time.perf_counter()
        try:
            fit = fit_one_frame(data.capture, data.background, model, k, settings, previous)
        except DepthPoseError as exc:
            raise DepthPoseError(f"pose frame {k} could not be fitted: {exc}") from None
        t_fit = time.perf_counter()
        state = blend.keys.key_fits(scene, arm, {k: (fit.pose, fit.rmse)}, first,
                                    replace_all=False)
        scene.frame_set(first + k)
        t_end = time.perf_counter()
        self.seconds = {"read": t_read - t0, "fit": t_fit - t_read, "key": t_end - t_fit,
                        "total": t_end - t0}
        self.report({'INFO'}, f"fitted pose frame {k}: RMSE {_common.mm(fit.rmse)}, "
                              f"{1000 * self.seconds['total']:.0f} ms (fit "
                              f"{1000 * self.seconds['fit']:.0f} ms, scene "
                              f"{1000 * (self.seconds['total'] - self.seconds['fit']):.0f} ms); "
                              f"{len(state.frames)} frames keyed")
        return {'FINISHED'}


classes = (DEPTHPOSE_OT_fit_current_frame,)
register, unregister = bpy.utils.register_classes_factory(classes)
