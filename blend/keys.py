"""Keys on the rig: the fitted poses as one keyframe per pose frame, and baking.

Keys are written in bulk through the version shims of ``actions``; pose frame k of
the capture is keyed on scene frame ``first_frame + k``. Blender data: main thread only.
"""
from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np

from . import actions, clouds, ids
from . import rig as _rig
from .ids import FIRST_FRAME, INDEX, ROLE

POSE_ACTION_ROLE = "pose_keys"
POSE_ACTION_NAME = "Depth Pose Poses"


def _rotation_path(bone: str) -> str:
    return f'pose.bones["{bone}"].rotation_quaternion'


def _location_path(bone: str) -> str:
    return f'pose.bones["{bone}"].location'


def write_pose_keys(armature, poses, first_frame: int = 1, scene=None, frames=None):
    """One keyframe per pose on the rig built by ``rig.build_rig``.

    poses: sequence of core ``Pose`` (pose k goes to frame ``first_frame + k``, or to
    ``frames[k]`` when the scene frames are given, increasing, e.g. with gaps where a
    frame could not be fitted).
    Every bone gets quaternion keys, the root bone location keys too (linear
    interpolation; quaternion signs kept continuous so in-betweens take the short
    way). The armature gets a new action (the previous one of ours is replaced) and
    ``scene``'s frame range is set to the keyed frames. Returns the action.
    """
    from ..core import armature as am
    from ..core.skeleton import JOINT_NAMES, ROOT

    poses = list(poses)
    if not poses:
        raise ValueError("no poses to keyframe")
    rotations = np.stack([np.asarray(p.rotations, np.float64) for p in poses])
    translations = np.stack([np.asarray(p.root_translation, np.float64) for p in poses])
    quats, locs = am.pose_to_basis(rotations, translations,
                                   _rig.rig_transform(armature)[:3, :3],
                                   _rig.bone_frames(armature))
    quats = am.continuous_quaternions(quats)           # (N, 18, 4)
    if frames is None:
        frames = first_frame + np.arange(len(poses), dtype=np.float64)
    else:
        frames = np.asarray(frames, dtype=np.float64)
        if frames.shape != (len(poses),) or np.any(np.diff(frames) <= 0):
            raise ValueError("frames must be increasing, one per pose")

    for pb in armature.pose.bones:
        pb.rotation_mode = 'QUATERNION'
    action = actions.new_action(armature, POSE_ACTION_NAME, POSE_ACTION_ROLE)
    for j, name in enumerate(JOINT_NAMES):
        for i in range(4):
            fc = actions.fcurve_ensure(armature, _rotation_path(name), i, name)
            actions.write_keys(fc, frames, quats[:, j, i])
        if j == ROOT:
            for i in range(3):
                fc = actions.fcurve_ensure(armature, _location_path(name), i, name)
                actions.write_keys(fc, frames, locs[:, i])
    if scene is not None:
        scene.frame_start = int(frames[0])
        scene.frame_end = int(frames[-1])
    return action


def read_pose_keys(armature) -> tuple[np.ndarray, list]:
    """(frames (N,), poses) from the keys :func:`write_pose_keys` wrote.

    Bones or channels without keys read as rest (identity, zero translation).
    """
    from ..core import armature as am
    from ..core.skeleton import JOINT_NAMES, NUM_JOINTS, ROOT, Pose

    curves = {(fc.data_path, fc.array_index): fc for fc in actions.action_fcurves(armature)}
    frames = None
    for fc in curves.values():
        f, _ = actions.read_keys(fc)
        frames = f if frames is None or len(f) > len(frames) else frames
    if frames is None:
        return np.empty(0), []
    quats = np.zeros((len(frames), NUM_JOINTS, 4))
    quats[..., 0] = 1.0
    locs = np.zeros((len(frames), 3))
    for j, name in enumerate(JOINT_NAMES):
        for i in range(4):
            fc = curves.get((_rotation_path(name), i))
            if fc is not None:
                quats[:, j, i] = [fc.evaluate(f) for f in frames] \
                    if len(fc.keyframe_points) != len(frames) else actions.read_keys(fc)[1]
    for i in range(3):
        fc = curves.get((_location_path(JOINT_NAMES[ROOT]), i))
        if fc is not None:
            locs[:, i] = [fc.evaluate(f) for f in frames] \
                if len(fc.keyframe_points) != len(frames) else actions.read_keys(fc)[1]
    rotations, translations = am.basis_to_pose(quats, locs,
                                               _rig.rig_transform(armature)[:3, :3],
                                               _rig.bone_frames(armature))
    return frames, [Pose(r, t) for r, t in zip(rotations, translations)]


# ---- fitted poses on the rig ------------------------------------------------------------

FIT_FRAMES = "depth_pose_fit_frames"     # on the armature: capture pose frames with a key
FIT_RMSE = "depth_pose_fit_rmse"         # ... and their RMSE in metres (same order)
RESULTS = "depth_pose_results"           # ... results folder the fit wrote (or "")


def pose_first_frame(scene, armature=None) -> int:
    """Scene frame of capture pose frame 0: the imported capture's, else the rig's,
    else the scene start."""
    root = clouds.find_capture_collection(scene)
    if root is not None and FIRST_FRAME in root:
        return int(root[FIRST_FRAME])
    if armature is not None and FIRST_FRAME in armature:
        return int(armature[FIRST_FRAME])
    return int(scene.frame_start)


@dataclass(frozen=True)
class FitState:
    """What the rig's fit holds: capture frame numbers keyed, their RMSE (m), where."""

    frames: tuple[int, ...]
    rmse: tuple[float, ...]
    first_frame: int
    results: str

    @property
    def mean_rmse(self) -> float:
        return float(np.mean(self.rmse)) if self.rmse else float("nan")


def fit_state(armature) -> FitState | None:
    if armature is None or FIT_FRAMES not in armature:
        return None
    return FitState(frames=tuple(int(f) for f in armature[FIT_FRAMES]),
                    rmse=tuple(float(r) for r in armature.get(FIT_RMSE, ())),
                    first_frame=int(armature.get(FIRST_FRAME, 1)),
                    results=str(armature.get(RESULTS, "")))


def key_fits(scene, armature, fitted: dict, first_frame: int, replace_all: bool,
             results: str = "") -> FitState:
    """Key the fitted poses on the armature: one keyframe per capture pose frame.

    fitted: {capture pose frame number: (core Pose, rmse m)}. replace_all: drop the keys
    of frames not in ``fitted`` (a fit of every frame); else merge with the keys of
    earlier fits (a fit of one frame). Frame k goes to scene frame ``first_frame + k``;
    the scene's frame range is set to the keyed frames.
    """
    state = fit_state(armature)
    merged: dict[int, tuple] = {}
    if not replace_all and state is not None and state.first_frame == first_frame:
        keyed_frames, poses = read_pose_keys(armature)
        rmse = dict(zip(state.frames, state.rmse))
        for f, pose in zip(keyed_frames, poses):
            k = int(round(f)) - first_frame
            if k in rmse:
                merged[k] = (pose, rmse[k])
    merged.update(fitted)
    order = sorted(merged)
    if not order:
        raise ValueError("no fitted frames to key")
    write_pose_keys(armature, [merged[k][0] for k in order], scene=scene,
                         frames=[first_frame + k for k in order])
    armature[FIT_FRAMES] = order
    armature[FIT_RMSE] = [float(merged[k][1]) for k in order]
    armature[FIRST_FRAME] = int(first_frame)
    if results or replace_all:
        armature[RESULTS] = str(results)
    return fit_state(armature)


# ---- baking the completed body -----------------------------------------------------------

COMPLETED_COLLECTION = "Depth Pose Completed"
COMPLETED_ROLE = "completed"
COMPLETED_BODY_ROLE = "completed_body"


def bake_completed(context, rig_objects: "_rig.RigObjects", scene_frames, first_frame: int,
                   progress=None) -> list:
    """New mesh objects holding the evaluated (posed) body at each scene frame.

    Each is a plain mesh (no modifiers, no rig) with the body's materials, at the
    world origin, named after its capture pose frame, in the "Depth Pose Completed"
    collection; earlier bakes are kept (an artist may have sculpted them). The scene
    returns to the frame it was on. progress(i) after each frame.
    """
    scene = context.scene
    body = rig_objects.body
    coll = ids.ensure_collection(scene, COMPLETED_COLLECTION, COMPLETED_ROLE)
    current = scene.frame_current
    made = []
    try:
        for i, frame in enumerate(scene_frames):
            scene.frame_set(int(frame))
            depsgraph = context.evaluated_depsgraph_get()
            evaluated = body.evaluated_get(depsgraph)
            k = int(frame) - first_frame
            mesh = bpy.data.meshes.new_from_object(evaluated, preserve_all_data_layers=False,
                                                   depsgraph=depsgraph)
            mesh.name = f"Completed {k:04d}"
            obj = bpy.data.objects.new(mesh.name, mesh)
            obj.matrix_world = body.matrix_world
            obj[ROLE] = COMPLETED_BODY_ROLE
            obj[INDEX] = k
            ids.store_transform(obj, _rig.rig_transform(rig_objects.armature))
            coll.objects.link(obj)
            made.append(obj)
            if progress is not None:
                progress(i + 1)
    finally:
        scene.frame_set(current)
    return made
