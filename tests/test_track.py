"""The fast per-frame path (core.track) on a short depth video with known truth.

Video: the held-out library body dev_teen waving (synth --motion, 6 frames at 30 fps,
Kinect v2 noise, the default room). Model: the body's true rest mesh, joints and the
weights that posed it, so what is measured is the path itself (cleaning in the box,
start, warm-started solver), not the rig. No timing here: bench/bench_realtime.py.
"""
import numpy as np
import pytest
import scipy.sparse as sp

from depth_pose.core import synth, track
from depth_pose.core.capture import open_capture
from depth_pose.core.clean import CleanSettings, clean_frame
from depth_pose.core.fitmodel import FitModel, FitSettings
from depth_pose.core.pipeline import frame_tracker, pose_background
from depth_pose.core.rig import Rig

from conftest import LIBRARY_BODY

FRAMES = 6


@pytest.fixture(scope="session")
def video(tmp_path_factory):
    """(capture, truth, background, per-frame Tracked, FitModel) of the 6-frame wave,
    fitted in order."""
    root = tmp_path_factory.mktemp("track")
    cap_dir, truth_dir = synth.write_synthetic_capture(root / "cap", seed=7, body=LIBRARY_BODY,
                                                       turntable_frames=1, pose_frames=FRAMES,
                                                       motion="wave")
    truth, capture = synth.read_truth(truth_dir), open_capture(cap_dir)
    rig = Rig(truth.rest_vertices, truth.faces, truth.rest_joints,
              sp.csr_matrix(np.asarray(truth.weights, dtype=np.float64)))
    settings = FitSettings()
    model, background = FitModel(rig, settings), pose_background(capture)
    tracked, previous = [], None
    for frame in capture.poses:
        joints, _ = frame_tracker(capture, frame)
        t = track.fit_depth_frame(model, capture.depth(frame), capture.intrinsics, background,
                                  joints, previous, settings)
        tracked.append(t)
        previous = t.fit
    return capture, truth, background, tracked, model


def _mpjpe(a, b):
    return 1000 * np.linalg.norm(a - b, axis=1).mean()


def test_energy_never_increases_and_warm_frames_are_short(video):
    capture, truth, _, tracked, _ = video
    for t in tracked:
        e = np.array(t.fit.energies)
        assert np.all(np.diff(e) <= 0), f"E increased: {e}"
        assert t.fit.rmse <= 0.008              # measured 3.8-4.7 mm: the body's own model
    warm = [t for t in tracked[1:] if t.start.source == "previous frame"]
    assert len(warm) >= FRAMES - 2              # measured: every frame after the first
    assert all(t.fit.iterations <= FitSettings().warm_max_iterations for t in warm)


def test_accuracy_on_the_video(video):
    capture, truth, _, tracked, _ = video
    assert all(t.box is not None for t in tracked[1:])   # cleaned in the box, never again
    err = np.array([_mpjpe(t.fit.joints, truth.pose_joints[f.index])
                    for t, f in zip(tracked, capture.poses)])
    start = np.array([_mpjpe(t.fit.init_joints, truth.pose_joints[f.index])
                      for t, f in zip(tracked, capture.poses)])
    # measured: 4.4 mm from the tracker's 33 mm in frame 0, then 2.9-3.6 mm from warm
    # starts of 4.6-5.0 mm; bars: 8 mm any frame, 6 mm the mean
    assert err.max() < 8.0 and err.mean() < 6.0, err
    assert np.all(err <= start + 0.5), (err, start)     # a warm start is not made worse


def test_cleaning_in_the_box_finds_what_the_whole_image_does(video):
    capture, _, background, tracked, model = video
    frame = capture.poses[3]
    depth = capture.depth(frame)
    joints, _ = frame_tracker(capture, frame)
    body = track._silhouette(model, tracked[2].fit.pose, capture.intrinsics, depth.shape)
    roi = track._search_box(body, joints, capture.intrinsics)
    assert roi is not None and (roi[0].stop - roi[0].start) * (roi[1].stop - roi[1].start) \
        < 0.7 * depth.size                      # the box is smaller than the image
    kw = dict(prior=np.nanmean(joints, axis=0), skeleton=joints, surface=False)
    whole = clean_frame(depth, capture.intrinsics, background, CleanSettings(), **kw)
    boxed = clean_frame(depth, capture.intrinsics, background, CleanSettings(), roi=roi, **kw)
    assert not track._reaches_edge(boxed.mask, roi)
    assert np.array_equal(whole.mask, boxed.mask)
