"""Capture folder reader and writer: round trips and every bad input's message."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from depth_pose.cli import main as cli_main
from depth_pose.core import capture as cap
from depth_pose.core import skeleton as sk
from depth_pose.core.errors import DepthPoseError

INTR = cap.KINECT_V2


def _depth(seed):
    """A depth frame in metres: a wall at 3 m, a 'person' block at 2 m, some holes."""
    rng = np.random.default_rng(seed)
    d = np.full((INTR.height, INTR.width), 3.0)
    d[100:330, 200:300] = 2.0 + rng.uniform(0, 0.2, size=(230, 100))
    d[rng.random(d.shape) < 0.05] = 0.0
    return d


def _kinect_joints(seed):
    rng = np.random.default_rng(seed)
    return {name: np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.9, 0.9), rng.uniform(2, 2.6)])
            for name in sk.KINECT_V2_JOINTS}


def make_capture(root, turntable=3, poses=2, intrinsics=True):
    if intrinsics:
        cap.write_intrinsics(root / "intrinsics.json", INTR)
    for seq, n in (("turntable", turntable), ("poses", poses)):
        for i in range(n):
            cap.write_depth_png(root / seq / f"depth_{i:04d}.png", _depth(i), INTR)
            convention = "kinect" if i % 2 else "opencv"
            cap.write_skeleton(root / seq / f"skeleton_{i:04d}.json", _kinect_joints(i), convention)
    return root


@pytest.fixture
def capture_dir(tmp_path):
    return make_capture(tmp_path / "cap")


def test_round_trip_depth_skeletons_and_intrinsics(capture_dir):
    c = cap.open_capture(capture_dir)
    assert c.intrinsics == INTR and len(c.turntable) == 3 and len(c.poses) == 2
    for i, frame in enumerate(c.turntable):
        depth = c.depth(frame)
        assert depth.dtype == np.float32 and depth.shape == (424, 512)
        # stored in whole millimetres: the round trip is within half a millimetre
        assert np.abs(depth - _depth(i)).max() <= 0.0005 + 1e-6
        assert np.array_equal(depth > 0, _depth(i) > 0)
        skel = c.skeleton(frame)
        want = sk.joints_from_kinect(_kinect_joints(i))
        assert np.abs(skel.joints - want).max() < 1e-6, "both conventions read to OpenCV space"
        assert skel.valid.all() and not skel.dropped
    assert c.relative(c.poses[1].depth) == "poses/depth_0001.png"


def test_missing_intrinsics_means_kinect_v2_defaults(tmp_path):
    c = cap.open_capture(make_capture(tmp_path / "c", intrinsics=False))
    assert c.intrinsics == cap.KINECT_V2 and c.intrinsics_file is None


def test_back_projection_follows_the_contract():
    d = np.zeros((INTR.height, INTR.width), np.float32)
    d[10, 20] = 2.0
    p = INTR.back_project(d)
    assert np.allclose(p, [[(20 - INTR.cx) * 2 / INTR.fx, (10 - INTR.cy) * 2 / INTR.fy, 2.0]])
    assert np.allclose(INTR.project(p), [[20, 10]])
    rays = INTR.pixel_rays()
    assert np.allclose(rays[10, 20] * 2.0, p[0, :2])


def _error(fn, *args):
    with pytest.raises(DepthPoseError) as info:
        fn(*args)
    return str(info.value)


def test_missing_folders(tmp_path, capture_dir):
    msg = _error(cap.open_capture, tmp_path / "nope")
    assert "nope" in msg and "not found" in msg
    shutil.rmtree(capture_dir / "poses")
    msg = _error(cap.open_capture, capture_dir)
    assert "poses" in msg and "not found" in msg
    assert cap.open_capture(capture_dir, require_poses=False).poses == ()


def test_png_of_the_wrong_size_names_file_and_intrinsics(capture_dir):
    Image.fromarray(np.zeros((480, 640), np.uint16)).save(capture_dir / "poses" / "depth_0001.png")
    msg = _error(cap.open_capture, capture_dir)
    assert "depth_0001.png" in msg and "640x480" in msg and "512x424" in msg and "intrinsics" in msg


def test_png_of_the_wrong_bit_depth(capture_dir):
    Image.fromarray(np.zeros((424, 512), np.uint8)).save(capture_dir / "turntable" / "depth_0002.png")
    msg = _error(cap.open_capture, capture_dir)
    assert "depth_0002.png" in msg and "16-bit" in msg
    Image.fromarray(np.zeros((424, 512, 3), np.uint8)).save(capture_dir / "turntable" / "depth_0002.png")
    assert "RGB" in _error(cap.open_capture, capture_dir)


def test_truncated_png(capture_dir):
    path = capture_dir / "poses" / "depth_0000.png"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    c = cap.open_capture(capture_dir)  # the header is intact: caught when the frame is read
    msg = _error(c.depth, c.poses[0])
    assert "depth_0000.png" in msg and ("corrupt" in msg or "truncated" in msg)
    path.write_bytes(b"not a png at all")
    assert "depth_0000.png" in _error(cap.open_capture, capture_dir)


def test_gap_in_frame_numbers(capture_dir):
    (capture_dir / "turntable" / "depth_0001.png").unlink()
    (capture_dir / "turntable" / "skeleton_0001.json").unlink()
    msg = _error(cap.open_capture, capture_dir)
    assert "gap" in msg and "depth_0001.png" in msg


def test_frames_not_starting_at_zero(capture_dir):
    for name in ("depth_0000.png", "skeleton_0000.json"):
        (capture_dir / "poses" / name).unlink()
    assert "start at 0001" in _error(cap.open_capture, capture_dir)


def test_skeleton_without_depth(capture_dir):
    shutil.copy(capture_dir / "poses" / "skeleton_0000.json", capture_dir / "poses" / "skeleton_0007.json")
    msg = _error(cap.open_capture, capture_dir)
    assert "skeleton_0007.json" in msg and "depth_0007.png" in msg


def test_truncated_skeleton(capture_dir):
    path = capture_dir / "poses" / "skeleton_0001.json"
    path.write_text(path.read_text()[:100])
    c = cap.open_capture(capture_dir)
    msg = _error(c.skeleton, c.poses[1])
    assert "skeleton_0001.json" in msg and "JSON" in msg


def test_nan_filled_skeleton_is_an_error(capture_dir):
    path = capture_dir / "poses" / "skeleton_0000.json"
    path.write_text(json.dumps({"convention": "opencv", "units": "m",
                                "joints": {n: [float("nan")] * 3 for n in sk.KINECT_V2_JOINTS}}))
    msg = _error(cap.read_skeleton, path)
    assert "skeleton_0000.json" in msg and "NaN" in msg


def test_partly_nan_skeleton_drops_those_joints(capture_dir):
    path = capture_dir / "poses" / "skeleton_0000.json"
    data = json.loads(path.read_text())
    data["joints"]["WristLeft"] = [float("nan"), 0, 1]
    data["joints"]["KneeRight"] = None
    del data["joints"]["Head"]
    path.write_text(json.dumps(data))
    skel = cap.read_skeleton(path)
    assert skel.dropped == ("KneeRight", "WristLeft")
    missing = {sk.JOINT_NAMES[j] for j in np.nonzero(~skel.valid)[0]}
    assert missing == {"WristLeft", "KneeRight", "Head"}


def test_skeleton_with_unknown_convention_or_joint(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"convention": "unity", "joints": {"Head": [0, 0, 2]}}))
    assert "unity" in _error(cap.read_skeleton, path)
    path.write_text(json.dumps({"joints": {"Nose": [0, 0, 2]}}))
    assert "Nose" in _error(cap.read_skeleton, path)


def test_skeleton_in_millimetres(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"convention": "kinect", "units": "mm", "joints": {"Head": [100, 200, 2000]}}))
    assert np.allclose(cap.read_skeleton(path).joints[sk.JOINT_INDEX["Head"]], [-0.1, -0.2, 2.0])


@pytest.mark.parametrize("change, expect", [
    ({"fx": -1}, "'fx' must be a positive number"),
    ({"width": 640, "height": 480}, "640x480"),   # do not match the frames
    ({"cx": 900}, "principal point"),
    ({"depth_min": 5.0}, "depth_min"),
    ({"fy": "365"}, "'fy' must be a positive number"),
])
def test_bad_intrinsics(capture_dir, change, expect):
    data = json.loads((capture_dir / "intrinsics.json").read_text())
    data.update(change)
    (capture_dir / "intrinsics.json").write_text(json.dumps(data))
    msg = _error(cap.open_capture, capture_dir)
    assert expect in msg


def test_intrinsics_missing_keys_and_corrupt(capture_dir):
    path = capture_dir / "intrinsics.json"
    path.write_text(json.dumps({"width": 512}))
    msg = _error(cap.open_capture, capture_dir)
    assert "intrinsics.json" in msg and "fx" in msg
    path.write_text("{not json")
    assert "not valid JSON" in _error(cap.open_capture, capture_dir)


def test_check_command_exit_codes(capture_dir, tmp_path, capsys):
    assert cli_main(["check", str(capture_dir)]) == 0
    out = capsys.readouterr().out
    assert "turntable: 3 frames, 3 skeletons" in out and "poses: 2 frames" in out
    assert cli_main(["check", str(tmp_path / "missing")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing" in err and "Traceback" not in err
    # every bad frame is reported, one line each, and the rest are still read
    for name in ("depth_0000.png", "depth_0002.png"):
        path = capture_dir / "turntable" / name
        path.write_bytes(path.read_bytes()[:300])
    assert cli_main(["check", str(capture_dir)]) == 1
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 2 and "depth_0000.png" in captured.err and "depth_0002.png" in captured.err
    assert "turntable: 3 frames" in captured.out and "poses: 2 frames" in captured.out


# ---- check: every bad file, median depth, sentinels, files that are not PNG -------------

def test_check_lists_every_bad_file_and_sentinels(tmp_path, capsys):
    root = make_capture(tmp_path / "cap", turntable=4, poses=2)
    t = root / "turntable"
    (t / "depth_0001.png").write_bytes(b"8BPS\x00\x01" + b"\x00" * 200)      # a PSD named .png
    (t / "depth_0002.png").write_bytes((t / "depth_0003.png").read_bytes()[:300])  # truncated
    d = _depth(9)
    d[:, :200] = 65.0  # stored 65000: a background code beyond the 4.5 m range
    cap.write_depth_png(root / "poses" / "depth_0001.png", d, INTR)
    code = cli_main(["check", str(root)])
    out, err = capsys.readouterr()
    assert code == 1
    errors = err.strip().splitlines()
    assert any("depth_0001.png: not a PNG file (a Photoshop PSD file named .png)" in e for e in errors)
    assert any("depth_0002.png" in e and "cannot read the PNG" in e for e in errors)
    sentinel = [e for e in errors if "stored value 65000" in e]
    assert len(sentinel) == 1 and "poses/depth_0001.png" in sentinel[0] and "sentinel" in sentinel[0]
    assert len(errors) == 3, errors
    # median of the readable frames (wall 3 m, person 2-2.2 m) and the share inside range
    assert "turntable: 4 frames" in out and "median depth 3.00 m" in out
    assert "100% of readings inside 0.5-4.5 m" in out


def test_open_capture_names_a_file_that_is_not_png(tmp_path):
    root = make_capture(tmp_path / "cap")
    (root / "poses" / "depth_0001.png").write_bytes(b"\xff\xd8\xff\xe0JFIF" + b"\0" * 50)
    with pytest.raises(DepthPoseError, match=r"depth_0001\.png: not a PNG file \(a JPEG file"):
        cap.open_capture(root)


def test_check_on_a_real_kinect_v1_frame_without_intrinsics(tmp_path, capsys):
    """The PCL five_people frame (640x480): without intrinsics.json the error names the
    presets of its size, once for all frames; with --sensor kinect_v1 it passes: its far
    quantised levels (5.9-6.1 m, beyond the 5 m range, ~10 % of the pixels each) are
    depth, not sentinels."""
    src = Path(__file__).parent / "data" / "five_people" / "depth_mm.png"
    (tmp_path / "cap" / "poses").mkdir(parents=True)
    for i in range(3):
        shutil.copy(src, tmp_path / "cap" / "poses" / f"depth_{i:04d}.png")
    assert cli_main(["check", str(tmp_path / "cap")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "(and 2 more frames of that size)" in err[0]
    assert "sensor presets of that size: kinect_v1" in err[0]
    assert cli_main(["check", str(tmp_path / "cap"), "--sensor", "kinect_v1"]) == 0
    out = capsys.readouterr().out
    assert "median depth 2.57 m" in out and "82% of readings inside 0.5-5 m" in out
