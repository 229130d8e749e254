"""Tracker skeletons of other formats -> the capture's Kinect v2-named skeleton files.

Azure Kinect Body Tracking JSON (the offline processor's layout): 32 joints per body,
millimetres, depth-camera space (OpenCV axes), mapped to the Kinect v2 names our 18
joints are read from (``AZURE_TO_KINECT``; reasoning in docs/formats.md).
OpenPose BODY_25 JSON: 2D pixel keypoints with confidence, lifted to 3D with the depth
frame (``lift_keypoints``). Both return {Kinect v2 name: (3,) metres, OpenCV camera}.
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from ..capture import Intrinsics
from ..errors import DepthPoseError

#: Azure Kinect Body Tracking SDK joint order (k4abt_joint_id_t, 32 joints).
AZURE_JOINTS = (
    "PELVIS", "SPINE_NAVEL", "SPINE_CHEST", "NECK", "CLAVICLE_LEFT", "SHOULDER_LEFT",
    "ELBOW_LEFT", "WRIST_LEFT", "HAND_LEFT", "HANDTIP_LEFT", "THUMB_LEFT", "CLAVICLE_RIGHT",
    "SHOULDER_RIGHT", "ELBOW_RIGHT", "WRIST_RIGHT", "HAND_RIGHT", "HANDTIP_RIGHT",
    "THUMB_RIGHT", "HIP_LEFT", "KNEE_LEFT", "ANKLE_LEFT", "FOOT_LEFT", "HIP_RIGHT",
    "KNEE_RIGHT", "ANKLE_RIGHT", "FOOT_RIGHT", "HEAD", "NOSE", "EYE_LEFT", "EAR_LEFT",
    "EYE_RIGHT", "EAR_RIGHT")

#: Kinect v2 name <- mean of these Azure joints. SpineMid: Kinect's is at mid-trunk,
#: between Azure's SPINE_NAVEL (low) and SPINE_CHEST (high), so their midpoint.
#: SpineShoulder: Azure's NECK is the base of the neck between the clavicles, where
#: Kinect's SpineShoulder is. The rest are the same anatomical joints.
AZURE_TO_KINECT = {
    "SpineBase": ("PELVIS",), "SpineMid": ("SPINE_NAVEL", "SPINE_CHEST"),
    "SpineShoulder": ("NECK",), "Neck": ("NECK",), "Head": ("HEAD",),
    **{f"{k}{side}": (f"{a}_{side.upper()}",) for side in ("Left", "Right")
       for k, a in (("Shoulder", "SHOULDER"), ("Elbow", "ELBOW"), ("Wrist", "WRIST"),
                    ("Hand", "HAND"), ("HandTip", "HANDTIP"), ("Thumb", "THUMB"),
                    ("Hip", "HIP"), ("Knee", "KNEE"), ("Ankle", "ANKLE"), ("Foot", "FOOT"))},
}

#: OpenPose BODY_25 keypoint order.
BODY_25 = ("Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
           "MidHip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye",
           "REar", "LEar", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")
#: Kinect v2 name <- mean of these BODY_25 keypoints (OpenPose's Left/Right are the
#: subject's). Head: the ears' midpoint is nearest the head's centre (else eyes, nose).
#: FootLeft: the ball of the foot, between the big and small toes. SpineMid has no
#: OpenPose source and stays absent (the fit starts it from the rest pose).
OPENPOSE_TO_KINECT = {
    "SpineShoulder": (("Neck",),), "SpineBase": (("MidHip",),),
    "Head": (("LEar", "REar"), ("LEye", "REye"), ("Nose",)),
    **{f"{k}{side}": ((f"{side[0]}{o}",),) for side in ("Left", "Right")
       for k, o in (("Shoulder", "Shoulder"), ("Elbow", "Elbow"), ("Wrist", "Wrist"),
                    ("Hip", "Hip"), ("Knee", "Knee"), ("Ankle", "Ankle"))},
    "FootLeft": (("LBigToe", "LSmallToe"), ("LBigToe",)),
    "FootRight": (("RBigToe", "RSmallToe"), ("RBigToe",)),
}
#: Keypoints below this confidence are untracked: OpenPose's own default render
#: threshold (--render_threshold 0.05).
OPENPOSE_MIN_CONFIDENCE = 0.05
#: Depth window around a keypoint: half-size in pixels per 100 px of image width (3 px
#: at 640: about a 4 cm square at 2.5 m, smaller than a forearm's width).
LIFT_WINDOW_PER_100PX = 0.5
#: Within the window, readings more than this behind the nearest readings are background
#: seen past the limb's edge (a limb is at most ~0.15 m thick front to back, CAESAR
#: thigh depth); the median of the rest is the limb's surface.
LIFT_FOREGROUND_BAND_M = 0.15


def detect_kind(path: Path) -> str:
    """'kinect' (a folder of skeleton_XXXX.json), 'azure' or 'openpose'."""
    path = Path(path)
    if path.is_dir():
        if any(path.glob("skeleton_*.json")):
            return "kinect"
        if any(path.glob("*.json")):
            return "openpose"
        raise DepthPoseError(f"{path}: no skeleton files (skeleton_XXXX.json, or OpenPose "
                             "*_keypoints.json) in the folder")
    data = _load(path)
    if isinstance(data, dict) and "frames" in data and "joint_names" in data:
        return "azure"
    if isinstance(data, dict) and "people" in data:
        return "openpose"
    if isinstance(data, dict) and "joints" in data:
        return "kinect"
    raise DepthPoseError(f"{path}: not a skeleton format this importer knows (Kinect v2 "
                         "skeleton_XXXX.json folder, Azure Kinect Body Tracking JSON, OpenPose "
                         "BODY_25 JSON); see docs/formats.md")


def read_azure_body_tracking(path: Path) -> list[dict[str, np.ndarray] | None]:
    """Per frame (in file order) the subject's joints as Kinect v2 names, metres.

    The subject is the body id tracked in most frames; None for a frame without it.
    Joint names come from the file's ``joint_names``.
    """
    path = Path(path)
    data = _load(path)
    # the SDK's samples (BodyTrackingHelpers) spell the navel joint SPINE_NAVAL
    names = [str(n).upper().replace("SPINE_NAVAL", "SPINE_NAVEL") for n in data.get("joint_names", ())]
    missing = [n for n in AZURE_JOINTS[:27] if n not in names]
    if missing:
        raise DepthPoseError(f"{path}: joint_names lacks {', '.join(missing[:4])}; expected "
                             "the Azure Kinect Body Tracking joint names (PELVIS, ...)")
    index = {n: i for i, n in enumerate(names)}
    frames = data.get("frames")
    if not isinstance(frames, list):
        raise DepthPoseError(f"{path}: 'frames' is not a list of frames")
    # the subject: the body id tracked in most frames (a passer-by is seen in fewer)
    ids = [b.get("body_id") for f in frames for b in (f.get("bodies") or []) if isinstance(b, dict)]
    subject = max(set(ids), key=ids.count) if ids else None
    out = []
    for frame in frames:
        bodies = [b for b in (frame.get("bodies") or []) if isinstance(b, dict)]
        body = next((b for b in bodies if b.get("body_id") == subject), None)
        if body is None:
            out.append(None)
            continue
        try:
            pos = np.asarray(body["joint_positions"], dtype=np.float64) * 0.001
            if pos.shape != (len(names), 3):
                raise ValueError(pos.shape)
        except (KeyError, TypeError, ValueError):
            raise DepthPoseError(f"{path}: frame {frame.get('frame_id', len(out))}: "
                                 f"joint_positions is not {len(names)} x 3 numbers") from None
        joints = {}
        for kinect, sources in AZURE_TO_KINECT.items():
            p = pos[[index[s] for s in sources]].mean(axis=0)
            if np.all(np.isfinite(p)):
                joints[kinect] = p
        out.append(joints or None)
    return out


def read_openpose(path: Path) -> list[np.ndarray | None]:
    """OpenPose BODY_25 keypoints: per frame (25, 3) (u px, v px, confidence) or None.

    ``path``: one JSON file (one frame) or a folder of them in name order.
    """
    path = Path(path)
    files = sorted(path.glob("*.json"), key=_natural) if path.is_dir() else [path]
    out = []
    for f in files:
        data = _load(f)
        people = data.get("people") if isinstance(data, dict) else None
        if people is None:
            raise DepthPoseError(f"{f}: not an OpenPose keypoint file (no 'people')")
        if not people:
            out.append(None)
            continue
        try:  # the most confident person
            kps = [np.asarray(p["pose_keypoints_2d"], dtype=np.float64).reshape(-1, 3)
                   for p in people]
        except (KeyError, TypeError, ValueError):
            raise DepthPoseError(f"{f}: pose_keypoints_2d is not a list of x, y, c") from None
        best = max(kps, key=lambda k: float(np.nansum(k[:, 2])))
        if len(best) != len(BODY_25):
            raise DepthPoseError(f"{f}: {len(best)} keypoints, expected BODY_25's 25 "
                                 "(run OpenPose with --model_pose BODY_25)")
        out.append(best)
    return out


def lift_keypoints(keypoints: np.ndarray, depth_m: np.ndarray,
                   intrinsics: Intrinsics) -> dict[str, np.ndarray]:
    """BODY_25 (25, 3) pixel keypoints -> Kinect v2 names, 3D metres (visible surface).

    Each keypoint's depth is the median of the foreground readings in a small window
    around it (background past a limb's edge rejected); a keypoint without readings
    there is left out.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    h, w = depth_m.shape
    r = max(1, int(round(LIFT_WINDOW_PER_100PX * w / 100)))
    pts = np.full((len(kp), 3), np.nan)
    ok = (kp[:, 2] >= OPENPOSE_MIN_CONFIDENCE) & np.isfinite(kp[:, :2]).all(axis=1)
    pad = np.pad(depth_m, r, constant_values=0)
    off = np.arange(-r, r + 1)
    u = np.clip(np.rint(kp[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(kp[:, 1]).astype(int), 0, h - 1)
    win = pad[(v + r)[:, None, None] + off[None, :, None],
              (u + r)[:, None, None] + off[None, None, :]].reshape(len(kp), -1)
    win = np.where(win > 0, win, np.nan)
    near = np.nanmin(np.where(np.isnan(win), np.inf, win), axis=1)
    fg = np.where(win <= near[:, None] + LIFT_FOREGROUND_BAND_M, win, np.nan)
    with warnings.catch_warnings():  # all-NaN rows (no reading near the keypoint) give NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        z = np.nanmedian(fg, axis=1)
    ok &= np.isfinite(z)
    pts[ok] = np.column_stack(((kp[ok, 0] - intrinsics.cx) * z[ok] / intrinsics.fx,
                               (kp[ok, 1] - intrinsics.cy) * z[ok] / intrinsics.fy, z[ok]))
    index = {n: i for i, n in enumerate(BODY_25)}
    joints = {}
    for kinect, choices in OPENPOSE_TO_KINECT.items():
        for names in choices:
            p = pts[[index[n] for n in names]]
            if np.all(np.isfinite(p)):
                joints[kinect] = p.mean(axis=0)
                break
    return joints


def _load(path: Path):
    from ..capture import _read_json

    return _read_json(path)


def _natural(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


__all__ = ["AZURE_JOINTS", "AZURE_TO_KINECT", "BODY_25", "OPENPOSE_TO_KINECT", "detect_kind",
           "read_azure_body_tracking", "read_openpose", "lift_keypoints"]
