"""``import SOURCE --out CAPTURE``: every source format, read back against what was written.

Real files (tests/data/real: an Azure Kinect .mkv, a RealSense .bag) and files this test
writes in each format (MKV with PyAV, bag with rosbags in librealsense's topic layout,
TUM folder, PLY and PCD clouds, PNG folders of other sensors), the three skeleton
formats, and one clear line for each kind of bad file.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from depth_pose.cli import main as cli_main
from depth_pose.core import capture as cap
from depth_pose.core import sensors
from depth_pose.core import skeleton as sk
from depth_pose.core.errors import DepthPoseError
from depth_pose.core.importers import import_source
from depth_pose.core.importers import skeletons as isk

REAL = Path(__file__).parent / "data" / "real"
MKV = REAL / "azure_kinect_mkv" / "recording.mkv"
BAG = REAL / "realsense_bag" / "single_depth_color_640x480.bag"


def _frame_mm(seed: int, w: int, h: int) -> np.ndarray:
    """(h, w) uint16 millimetres: a wall at 3 m, a block at 2-2.2 m, 5 % holes."""
    rng = np.random.default_rng(seed)
    d = np.full((h, w), 3000, dtype=np.uint16)
    rows, cols = slice(h // 4, 3 * h // 4), slice(w // 3, w // 2)
    d[rows, cols] = rng.integers(2000, 2200, size=(rows.stop - rows.start, cols.stop - cols.start))
    d[rng.random(d.shape) < 0.05] = 0
    return d


def _read_png(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path)).astype(np.uint16)


def _run(capsys, *argv):
    code = cli_main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


# ---- real recordings -------------------------------------------------------------------

def test_real_azure_kinect_mkv(tmp_path):
    rep = import_source(MKV, tmp_path / "cap")
    intr = cap.read_intrinsics(tmp_path / "cap" / "intrinsics.json")
    # the recording's own calibration, NFOV unbinned as the Sensor SDK converts it
    calib = json.loads((REAL / "azure_kinect_mkv" / "calibration.json").read_text())
    depth_cam = calib["CalibrationInformation"]["Cameras"][0]["Intrinsics"]["ModelParameters"]
    assert (intr.width, intr.height) == (640, 576)
    assert intr.fx == pytest.approx(depth_cam[2] * 1024, abs=1e-3)
    assert intr.cx == pytest.approx(depth_cam[0] * 1024 - 192 - 0.5, abs=1e-3)
    assert intr.cy == pytest.approx(depth_cam[1] * 1024 - 180 - 0.5, abs=1e-3)
    assert rep.frames == {"poses": 1}
    d = _read_png(tmp_path / "cap" / "poses" / "depth_0000.png")
    assert d.max() == 3690  # SOURCE.txt: depth 0..3690 mm
    c = cap.open_capture(tmp_path / "cap", require_turntable=False)
    z = c.depth(c.poses[0])
    assert 1.0 < np.median(z[z > 0]) < 2.0  # a mug on a table in front of a wall


def test_real_realsense_bag(tmp_path):
    rep = import_source(BAG, tmp_path / "cap")
    intr = rep.intrinsics
    # the depth stream's own camera_info (the colour camera's is fx 613.2)
    assert (intr.width, intr.height) == (640, 480)
    assert intr.fx == pytest.approx(390.431, abs=1e-3) and intr.cx == pytest.approx(331.388, abs=1e-3)
    assert intr.depth_scale == pytest.approx(0.001)
    assert rep.frames == {"poses": 2}  # SOURCE.txt: 2 depth frames, 0..3182 mm
    maxima = [_read_png(tmp_path / "cap" / "poses" / f"depth_000{i}.png").max() for i in (0, 1)]
    assert max(maxima) == 3182


def test_real_bag_through_open3d_without_rosbags(tmp_path, monkeypatch):
    """The add-on's path (no rosbags): librealsense's depth aligned to the colour camera."""
    import sys
    monkeypatch.setitem(sys.modules, "rosbags", None)
    rep = import_source(BAG, tmp_path / "cap")
    assert rep.intrinsics.fx == pytest.approx(613.204, abs=1e-3)
    assert rep.frames["poses"] >= 1 and any("open3d" in n for n in rep.notes)


# ---- files written in each format ------------------------------------------------------

def _write_mkv(path: Path, frames, mode="NFOV_UNBINNED", calibration=True):
    import av

    h, w = frames[0].shape
    c = av.open(str(path), "w", format="matroska", options={"allow_raw_vfw": "1"})
    s = c.add_stream("rawvideo", rate=30)
    s.width, s.height, s.pix_fmt = w, h, "gray16be"
    s.metadata["title"] = "DEPTH"  # the k4arecorder track layout
    s.metadata["K4A_DEPTH_MODE"] = mode
    if calibration:
        c.add_attachment("calibration.json", "application/octet-stream",
                         (REAL / "azure_kinect_mkv" / "calibration.json").read_bytes())
    for f in frames:
        import av.video
        for p in s.encode(av.VideoFrame.from_ndarray(f, format="gray16be")):
            c.mux(p)
    for p in s.encode(None):
        c.mux(p)
    c.close()


def test_written_mkv_reads_back_exactly(tmp_path):
    frames = [_frame_mm(i, 640, 576) for i in range(3)]
    _write_mkv(tmp_path / "rec.mkv", frames)
    rep = import_source(tmp_path / "rec.mkv", tmp_path / "cap")
    assert rep.frames == {"poses": 3}
    for i, f in enumerate(frames):  # 16-bit millimetres, lossless
        assert np.array_equal(_read_png(tmp_path / "cap" / "poses" / f"depth_{i:04d}.png"), f)
    assert rep.intrinsics.cy == pytest.approx(sensors.AZURE_NFOV.cy, abs=1e-3)


def test_written_mkv_without_calibration_uses_the_preset_of_its_size(tmp_path):
    frames = [_frame_mm(0, 320, 288)]
    _write_mkv(tmp_path / "rec.mkv", frames, mode="NFOV_2X2BINNED", calibration=False)
    rep = import_source(tmp_path / "rec.mkv", tmp_path / "cap")
    assert rep.intrinsics == sensors.AZURE_NFOV_BINNED.__class__(
        **{**sensors.AZURE_NFOV_BINNED.to_dict(), "fps": rep.intrinsics.fps})


def _write_bag(path: Path, frames):
    """A RealSense-layout bag (rosbags): the real bag's device, stream and option topics,
    its colour frame repeated, and our depth frames."""
    from rosbags.rosbag1 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    with Reader(BAG) as r, Writer(path) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
                 for c in r.connections}
        depth = colour = None
        for c, t, raw in r.messages():
            if c.topic.endswith("Depth_0/image/data"):
                depth = depth or (c, t, raw)
            elif c.topic.endswith("Color_0/image/data"):
                colour = (c, t, raw)
            else:
                w.write(conns[c.id], t, raw)
        for k, f in enumerate(frames):
            t = depth[1] + k * 33_333_333
            for conn, raw, data in ((depth[0], depth[2], f.astype("<u2").tobytes()),
                                    (colour[0], colour[2], None)):
                msg = store.deserialize_ros1(raw, conn.msgtype)
                if data is not None:
                    msg.data = np.frombuffer(data, dtype=np.uint8)
                msg.header.seq = k
                msg.header.stamp.sec, msg.header.stamp.nanosec = t // 10 ** 9, t % 10 ** 9
                w.write(conns[conn.id], t, store.serialize_ros1(msg, conn.msgtype))


def test_written_bag_reads_back_exactly(tmp_path):
    frames = [_frame_mm(i, 640, 480) for i in range(3)]
    _write_bag(tmp_path / "rec.bag", frames)
    rep = import_source(tmp_path / "rec.bag", tmp_path / "cap")
    assert rep.frames == {"poses": 3}
    for i, f in enumerate(frames):
        assert np.array_equal(_read_png(tmp_path / "cap" / "poses" / f"depth_{i:04d}.png"), f)
    assert rep.intrinsics.fps == pytest.approx(30.0, abs=0.1)


def test_tum_folder(tmp_path):
    src = tmp_path / "rgbd_dataset_freiburg2_xyz"
    (src / "depth").mkdir(parents=True)
    lines = ["# depth maps", "# file: 'rgbd_dataset_freiburg2_xyz.bag'", "# timestamp filename"]
    frames = []
    for i in range(3):
        raw = (_frame_mm(i, 640, 480).astype(np.uint32) * 5).astype(np.uint16)  # 5000 per metre
        frames.append(raw)
        Image.fromarray(raw).save(src / "depth" / f"1311867170.{i:06d}.png")
        lines.append(f"1311867170.{i:06d} depth/1311867170.{i:06d}.png")
    (src / "depth.txt").write_text("\n".join(lines) + "\n")
    rep = import_source(src, tmp_path / "cap")
    assert rep.intrinsics == sensors.TUM_FR2
    c = cap.open_capture(tmp_path / "cap", require_turntable=False)
    for i, f in enumerate(frames):  # raw values kept, depth_scale 1/5000
        assert np.array_equal(_read_png(c.poses[i].depth), f)
        assert np.abs(c.depth(c.poses[i]) - f / 5000.0).max() < 1e-6


def _points(depth_mm: np.ndarray, intr) -> np.ndarray:
    d = depth_mm.astype(np.float64) / 1000
    return intr.back_project(d)


def test_unorganised_ply_clouds_with_intrinsics(tmp_path):
    from depth_pose.core.results import write_mesh_ply  # noqa: F401 (the project's PLY writer)
    from plyfile import PlyData, PlyElement

    intr = sensors.KINECT_V1
    src = tmp_path / "clouds"
    (src / "poses").mkdir(parents=True)
    cap.write_intrinsics(src / "intrinsics.json", intr)
    frames = [_frame_mm(i, 640, 480) for i in range(2)]
    frames[1][frames[1] == 3000] = 0  # the ASCII one: the block only (ASCII PLY is slow)
    for i, f in enumerate(frames):
        p = _points(f, intr)
        v = np.empty(len(p), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
        v["x"], v["y"], v["z"] = p.T
        PlyData([PlyElement.describe(v, "vertex")], text=(i == 1)).write(str(src / "poses" / f"frame_{i:04d}.ply"))
    rep = import_source(src, tmp_path / "cap")
    assert rep.frames == {"poses": 2}
    for i, f in enumerate(frames):  # float32 points re-projected: back on their pixels
        got = _read_png(tmp_path / "cap" / "poses" / f"depth_{i:04d}.png").astype(int)
        assert np.array_equal(got > 0, f > 0)
        assert np.abs(got - f.astype(int)).max() <= 1  # 1 mm: float32 and rounding


def _write_ply(path: Path, pts: np.ndarray, text=False):
    from plyfile import PlyData, PlyElement

    v = np.empty(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    v["x"], v["y"], v["z"] = pts.T
    PlyData([PlyElement.describe(v, "vertex")], text=text).write(str(path))


@pytest.mark.parametrize("intr", [sensors.KINECT_V1, sensors.AZURE_NFOV,
                                  cap.Intrinsics(width=500, height=300, fx=400.0, fy=401.5,
                                                 cx=251.3, cy=148.8)],
                         ids=["kinect_v1", "azure_nfov", "odd_camera"])
def test_unorganised_clouds_without_intrinsics_find_their_camera(tmp_path, intr):
    """Points back-projected from a depth image sit on its pixel grid: the camera is
    recovered (a preset where one agrees), and the frames read back to the millimetre."""
    src = tmp_path / "clouds"
    src.mkdir()
    frames = [_frame_mm(i, intr.width, intr.height) for i in range(2)]
    frames[0][:3] = 0
    frames[0][:, :5] = 0   # a frame not reaching the borders
    for i, f in enumerate(frames):
        _write_ply(src / f"frame_{i:04d}.ply", _points(f, intr))
    rep = import_source(src, tmp_path / "cap")
    got = rep.intrinsics
    assert got.fx == pytest.approx(intr.fx, abs=0.01) and got.fy == pytest.approx(intr.fy, abs=0.01)
    preset = [n for n, p in sensors.SENSORS.items() if p == intr]
    if preset:
        assert got == intr and preset[0] in " ".join(rep.notes)
    du, dv = int(round(got.cx - intr.cx)), int(round(got.cy - intr.cy))
    for i, f in enumerate(frames):
        img = _read_png(tmp_path / "cap" / "poses" / f"depth_{i:04d}.png").astype(int)
        # the same pixels, shifted by the frame's offset where it is not a preset's
        v, u = np.nonzero(f)
        ok = (u + du >= 0) & (u + du < got.width) & (v + dv >= 0) & (v + dv < got.height)
        assert ok.mean() > 0.99
        assert np.abs(img[v[ok] + dv, u[ok] + du] - f[v[ok], u[ok]]).max() <= 1
    assert (got.width, got.height) == (intr.width, intr.height) or not preset


def test_a_scanned_cloud_goes_through_the_default_camera(tmp_path):
    rng = np.random.default_rng(0)
    src = tmp_path / "scan"
    src.mkdir()
    pts = np.column_stack((rng.uniform(-0.4, 0.4, 50000), rng.uniform(-0.9, 0.9, 50000),
                           rng.uniform(2.3, 2.7, 50000)))
    _write_ply(src / "frame_0000.ply", pts)
    rep = import_source(src, tmp_path / "cap")
    assert rep.intrinsics == cap.KINECT_V2.__class__(**cap.KINECT_V2.to_dict())
    assert any("no pixel grid" in n for n in rep.notes)
    d = _read_png(tmp_path / "cap" / "poses" / "depth_0000.png")
    assert 2300 <= d[d > 0].min() and d.max() <= 2700


def _write_pcd(path: Path, pts: np.ndarray, width: int, height: int, binary: bool):
    header = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
              f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\n"
              f"DATA {'binary' if binary else 'ascii'}\n")
    with open(path, "wb") as f:
        f.write(header.encode())
        if binary:
            f.write(pts.astype("<f4").tobytes())
        else:
            np.savetxt(f, pts, fmt="%.7g")


def test_organised_pcd_gives_its_intrinsics(tmp_path):
    intr = sensors.KINECT_V1
    src = tmp_path / "clouds"
    src.mkdir()
    frames = [_frame_mm(i, 640, 480) for i in range(2)]
    for i, f in enumerate(frames):
        d = f.astype(np.float64) / 1000
        v, u = np.mgrid[0:480, 0:640]
        pts = np.stack(((u - intr.cx) * d / intr.fx, (v - intr.cy) * d / intr.fy, d), -1)
        pts[d == 0] = np.nan  # organised: NaN where there is no reading
        _write_pcd(src / f"frame_{i:04d}.pcd", pts.reshape(-1, 3), 640, 480, binary=(i == 0))
    rep = import_source(src, tmp_path / "cap")
    got = rep.intrinsics
    assert (got.width, got.height) == (640, 480)
    assert got.fx == pytest.approx(525.0, abs=0.01) and got.cx == pytest.approx(319.5, abs=0.01)
    for i, f in enumerate(frames):
        assert np.array_equal(_read_png(tmp_path / "cap" / "poses" / f"depth_{i:04d}.png"), f)


def test_png_folder_of_another_size_needs_a_preset(tmp_path, capsys):
    src = tmp_path / "kinect1"
    src.mkdir()
    for i in range(2):
        Image.fromarray(_frame_mm(i, 640, 480)).save(src / f"depth_{i:04d}.png")
    with pytest.raises(DepthPoseError, match=r"640x480 and no intrinsics.json; presets of that "
                                             r"size: kinect_v1, realsense_d435"):
        import_source(src, tmp_path / "cap")
    rep = import_source(src, tmp_path / "cap", sensor="kinect_v1")
    assert rep.intrinsics == sensors.KINECT_V1
    # a capture folder of 640x480 frames without intrinsics.json: not refused blindly
    capdir = tmp_path / "capture"
    shutil.copytree(src, capdir / "poses")
    with pytest.raises(DepthPoseError, match="sensor presets of that size: kinect_v1"):
        cap.open_capture(capdir, require_turntable=False)
    code, out, err = _run(capsys, "check", capdir, "--sensor", "kinect_v1")
    assert code == 0, err
    assert "median depth 3.00 m" in out and "sensor preset kinect_v1" in out


def test_depth_scale_option_and_ur_fall_units(tmp_path, capsys):
    """UR Fall-style PNGs store 65535/6000 per millimetre: check names the unit, and
    --depth-scale converts it."""
    src = tmp_path / "urfall"
    src.mkdir()
    mm = _frame_mm(0, 640, 480).astype(np.float64)
    raw = np.rint(mm * 65535 / 6000).astype(np.uint16)
    Image.fromarray(raw).save(src / "depth_0000.png")
    import_source(src, tmp_path / "wrong", sensor="kinect_v1")
    code, _, err = _run(capsys, "check", tmp_path / "wrong")
    assert code == 1
    line = [e for e in err.splitlines() if "median depth" in e]
    assert len(line) == 1 and "median depth 32.8 m: is depth_scale 0.001 right?" in line[0]
    assert "6000/65535" in line[0]
    import_source(src, tmp_path / "right", sensor="kinect_v1", depth_scale=6 / 65535)
    c = cap.open_capture(tmp_path / "right", require_turntable=False)
    z = c.depth(c.poses[0])
    assert np.abs(z - mm / 1000)[mm > 0].max() < 0.0001  # within the format's 0.09 mm step
    code, out, err = _run(capsys, "check", tmp_path / "right")
    assert code == 0, err


# ---- skeletons -------------------------------------------------------------------------

def _azure_body(rng):
    """32 Azure joints (mm) placed at plausible spots of a standing body at 2.5 m."""
    base = {"PELVIS": (0, 0), "SPINE_NAVEL": (0, -200), "SPINE_CHEST": (0, -380),
            "NECK": (0, -560), "HEAD": (0, -720), "NOSE": (0, -720), "EYE_LEFT": (30, -750),
            "EYE_RIGHT": (-30, -750), "EAR_LEFT": (70, -730), "EAR_RIGHT": (-70, -730)}
    for side, sx in (("LEFT", 1), ("RIGHT", -1)):
        for name, (x, y) in {"CLAVICLE": (40, -520), "SHOULDER": (180, -500),
                             "ELBOW": (220, -230), "WRIST": (240, 20), "HAND": (245, 80),
                             "HANDTIP": (250, 160), "THUMB": (210, 90), "HIP": (90, 0),
                             "KNEE": (100, 430), "ANKLE": (100, 850), "FOOT": (100, 880)}.items():
            base[f"{name}_{side}"] = (sx * x, y)
    pos = np.array([[x, y, 2500.0 + rng.normal(0, 5)] for x, y in
                    (base[n] for n in isk.AZURE_JOINTS)])
    return pos


def test_azure_body_tracking_json(tmp_path):
    rng = np.random.default_rng(0)
    frames = [_frame_mm(i, 640, 576) for i in range(3)]
    _write_mkv(tmp_path / "rec.mkv", frames)
    bodies = [_azure_body(rng) for _ in frames[:2]]
    names = [n.replace("SPINE_NAVEL", "SPINE_NAVAL") for n in isk.AZURE_JOINTS]  # the samples' spelling
    bt = {"k4abt_sdk_version": "1.1.2", "joint_names": names,
          "frames": [{"frame_id": 0, "num_bodies": 1, "timestamp_usec": 0,
                      "bodies": [{"body_id": 1, "joint_positions": bodies[0].tolist(),
                                  "joint_orientations": [[1, 0, 0, 0]] * 32}]},
                     {"frame_id": 1, "num_bodies": 1, "timestamp_usec": 33333,  # a passer-by only
                      "bodies": [{"body_id": 7, "joint_positions": (bodies[1] + 800).tolist()}]},
                     {"frame_id": 2, "num_bodies": 2, "timestamp_usec": 66666,
                      "bodies": [{"body_id": 7, "joint_positions": (bodies[1] + 800).tolist()},
                                 {"body_id": 1, "joint_positions": bodies[1].tolist()}]}]}
    (tmp_path / "bt.json").write_text(json.dumps(bt))
    rep = import_source(tmp_path / "rec.mkv", tmp_path / "cap", skeleton=tmp_path / "bt.json")
    assert rep.skeletons == {"poses": 2}
    assert not (tmp_path / "cap" / "poses" / "skeleton_0001.json").exists()  # not the passer-by
    s2 = cap.read_skeleton(tmp_path / "cap" / "poses" / "skeleton_0002.json")
    assert np.allclose(s2.kinect_joints["SpineBase"], bodies[1][0] / 1000)  # the subject, body 1
    s = cap.read_skeleton(tmp_path / "cap" / "poses" / "skeleton_0000.json")
    a = {n: bodies[0][i] / 1000 for i, n in enumerate(isk.AZURE_JOINTS)}
    j = {n: s.joints[sk.JOINT_INDEX[n]] for n in sk.JOINT_NAMES}
    assert np.allclose(j["ShoulderCenter"], a["NECK"], atol=1e-6)
    assert np.allclose(j["Spine"], (a["SPINE_NAVEL"] + a["SPINE_CHEST"]) / 2, atol=1e-6)
    assert np.allclose(j["HipCenter"], a["PELVIS"], atol=1e-6)
    assert np.allclose(j["KneeLeft"], a["KNEE_LEFT"], atol=1e-6)  # subject's left stays left
    assert s.valid.all()


def test_openpose_keypoints_lifted_with_depth(tmp_path):
    """A flat 'person' at 2.0 m before a wall at 3 m: keypoints on the person lift to 2.0 m
    at their pixel's ray; one at the person's edge is not pulled to the wall."""
    intr = sensors.KINECT_V1
    d = np.full((480, 640), 3000, dtype=np.uint16)
    d[100:460, 250:390] = 2000
    src = tmp_path / "pngs"
    src.mkdir()
    Image.fromarray(d).save(src / "depth_0000.png")
    kp = np.zeros((25, 3))
    rng = np.random.default_rng(1)
    kp[:, 0] = rng.uniform(260, 380, 25)
    kp[:, 1] = rng.uniform(110, 450, 25)
    kp[:, 2] = 0.8
    kp[isk.BODY_25.index("LWrist")] = (250.0, 300.0, 0.9)  # on the edge: half the window is wall
    kp[isk.BODY_25.index("RHeel")] = (0, 0, 0.0)           # untracked
    (tmp_path / "op").mkdir()
    (tmp_path / "op" / "frame_000000000000_keypoints.json").write_text(json.dumps(
        {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": kp.ravel().tolist()}]}))
    rep = import_source(src, tmp_path / "cap", sensor="kinect_v1", skeleton=tmp_path / "op")
    assert rep.skeletons == {"poses": 1}
    s = cap.read_skeleton(tmp_path / "cap" / "poses" / "skeleton_0000.json")
    js = s.kinect_joints
    assert set(js) == set(isk.OPENPOSE_TO_KINECT)  # everything but SpineMid (and Neck, hands)
    assert not s.valid[sk.JOINT_INDEX["Spine"]]
    neck = kp[isk.BODY_25.index("Neck")]
    want = np.array([(neck[0] - intr.cx) * 2 / intr.fx, (neck[1] - intr.cy) * 2 / intr.fy, 2.0])
    assert np.allclose(js["SpineShoulder"], want, atol=1e-6)
    assert js["WristLeft"][2] == pytest.approx(2.0, abs=1e-6)
    assert all(p[2] == pytest.approx(2.0, abs=1e-6) for p in js.values())


def test_kinect_skeleton_folder_is_copied_along(tmp_path):
    src = tmp_path / "pngs"
    src.mkdir()
    joints = {n: np.array([0.1 * i, -0.2, 2.0]) for i, n in enumerate(sk.KINECT_V2_JOINTS)}
    for i in range(2):
        Image.fromarray(_frame_mm(i, 512, 424)).save(src / f"depth_{i:04d}.png")
    cap.write_skeleton(src / "skeleton_0001.json", joints, convention="kinect")
    rep = import_source(src, tmp_path / "cap")
    assert rep.skeletons == {"poses": 1}
    s = cap.read_skeleton(tmp_path / "cap" / "poses" / "skeleton_0001.json")
    assert np.allclose(s.kinect_joints["Head"], joints["Head"])


def test_two_d_and_openpose_files_in_a_capture_say_what_to_do(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps({"joints": {"Head": [320, 100], "SpineBase": [320, 300]}}))
    with pytest.raises(DepthPoseError, match=r"a\.json: joints are 2D \[x, y\].*import SOURCE --skeleton"):
        cap.read_skeleton(tmp_path / "a.json")
    (tmp_path / "b.json").write_text(json.dumps({"version": 1.3, "people": []}))
    with pytest.raises(DepthPoseError, match=r"b\.json: an OpenPose keypoint file.*--skeleton"):
        cap.read_skeleton(tmp_path / "b.json")


# ---- bad input: one line naming the file -----------------------------------------------

def test_bad_files_each_get_one_line(tmp_path, capsys):
    (tmp_path / "bad.mkv").write_bytes(b"\x1aE\xdf\xa3 not really matroska" * 10)
    code, _, err = _run(capsys, "import", tmp_path / "bad.mkv", "--out", tmp_path / "o1")
    assert code == 1 and len(err.strip().splitlines()) == 1 and "bad.mkv" in err
    (tmp_path / "bad.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 100)
    code, _, err = _run(capsys, "import", tmp_path / "bad.bag", "--out", tmp_path / "o2")
    assert code == 1 and len(err.strip().splitlines()) == 1 and "bad.bag" in err
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


def test_bad_cloud_is_skipped_and_reported(tmp_path, capsys):
    intr = sensors.KINECT_V1
    src = tmp_path / "clouds"
    src.mkdir()
    cap.write_intrinsics(src / "intrinsics.json", intr)
    for i in range(3):
        pts = _points(_frame_mm(i, 640, 480), intr)
        _write_pcd(src / f"frame_{i:04d}.pcd", pts, len(pts), 1, binary=True)
    (src / "frame_0001.pcd").write_bytes(b"garbage, not a PCD")
    code, out, err = _run(capsys, "import", src, "--out", tmp_path / "cap", "--quiet")
    assert code == 0, err
    skipped = [l for l in out.splitlines() if l.startswith("depth_pose: skipped:")]
    assert len(skipped) == 1 and "frame_0001.pcd" in skipped[0]
    assert sorted(p.name for p in (tmp_path / "cap" / "poses").iterdir()) == \
        ["depth_0000.png", "depth_0001.png"]  # renumbered without a gap


def test_existing_out_is_not_overwritten(tmp_path, capsys):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("precious")
    code, _, err = _run(capsys, "import", MKV, "--out", tmp_path / "mine")
    assert code == 1 and "already exists; pass --overwrite" in err
    code, _, err = _run(capsys, "import", MKV, "--out", tmp_path / "mine", "--overwrite")
    assert code == 1 and "not a capture folder" in err
    assert (tmp_path / "mine" / "notes.txt").read_text() == "precious"
    assert _run(capsys, "import", MKV, "--out", tmp_path / "cap")[0] == 0
    assert _run(capsys, "import", MKV, "--out", tmp_path / "cap", "--overwrite")[0] == 0


# ---- a capture delivered three other ways fits as well as the original ------------------

def _fit_mpjpe(capture: Path, out: Path, truth, *extra) -> np.ndarray:
    """Per-frame MPJPE (mm) of ``fit CAPTURE`` against the synthetic truth."""
    code = cli_main(["fit", str(capture), "--out", str(out), "--no-scene", "--quiet", *map(str, extra)])
    assert code == 0
    frames = json.loads((out / "results.json").read_text())["frames"]
    assert all("error" not in f for f in frames), frames
    return np.array([1000 * np.linalg.norm(np.array(list(f["joints"].values()))
                                           - truth.pose_joints[f["frame"]], axis=1).mean()
                     for f in frames])


@pytest.fixture(scope="module")
def delivered(tmp_path_factory):
    """A small synthetic capture (16 turntable, 3 pose frames), its fit, and the capture
    re-delivered as per-frame PLY clouds and as 640x480 TUM-layout PNGs (poses only)."""
    from plyfile import PlyData, PlyElement

    from depth_pose.core import synth

    base = tmp_path_factory.mktemp("delivered")
    capd, truth_dir = synth.write_synthetic_capture(base / "cap", seed=7, turntable_frames=16,
                                                    pose_frames=3)
    truth = synth.read_truth(truth_dir)
    original = cap.open_capture(capd)
    intr = original.intrinsics
    clouds = base / "clouds"          # CAPTURE_FORMAT.md's point-cloud capture, no intrinsics
    for seq, frames in (("turntable", original.turntable), ("poses", original.poses)):
        (clouds / seq).mkdir(parents=True)
        for f in frames:
            p = intr.back_project(original.depth(f))
            v = np.empty(len(p), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
            v["x"], v["y"], v["z"] = p.T
            PlyData([PlyElement.describe(v, "vertex")]).write(str(clouds / seq / f"frame_{f.index:04d}.ply"))
            if f.skeleton:
                shutil.copy(f.skeleton, clouds / seq / f"skeleton_{f.index:04d}.json")
    # 640x480 with matching intrinsics: the same rays, the frame padded (64, 28) px
    wide = cap.Intrinsics(width=640, height=480, fx=intr.fx, fy=intr.fy, cx=intr.cx + 64,
                          cy=intr.cy + 28, depth_scale=1 / 5000)
    tum = base / "tum"
    (tum / "depth").mkdir(parents=True)
    cap.write_intrinsics(tum / "intrinsics.json", wide)
    lines = []
    for f in original.poses:
        raw = np.zeros((480, 640), dtype=np.uint16)
        raw[28:28 + 424, 64:64 + 512] = np.asarray(Image.open(f.depth), dtype=np.uint16) * 5
        Image.fromarray(raw).save(tum / "depth" / f"{f.index:06d}.png")
        lines.append(f"{f.index}.0 depth/{f.index:06d}.png")
    (tum / "depth.txt").write_text("\n".join(lines) + "\n")
    fit0 = _fit_mpjpe(capd, base / "fit0", truth)
    return {"base": base, "capture": capd, "truth": truth, "clouds": clouds, "tum": tum,
            "fit0": fit0, "original": original}


def test_ply_delivery_reads_back_and_fits_as_well(delivered, capsys):
    d = delivered
    out = d["base"] / "from_clouds"
    rep = import_source(d["clouds"], out)
    assert rep.frames == {"turntable": 16, "poses": 3} and rep.skeletons["poses"] == 3
    again = cap.open_capture(out)
    for a, b in zip(d["original"].turntable + d["original"].poses, again.turntable + again.poses):
        assert np.array_equal(_read_png(a.depth), _read_png(b.depth))  # every mm, every pixel
    mpjpe = _fit_mpjpe(out, d["base"] / "fit_clouds", d["truth"])
    with capsys.disabled():
        print(f"\n  MPJPE original {d['fit0'].round(1)} mm, from PLY clouds {mpjpe.round(1)} mm")
    assert np.abs(mpjpe.mean() - d["fit0"].mean()) <= 5.0


def test_640x480_tum_delivery_without_turntable_fits_with_the_rig(delivered, capsys):
    d = delivered
    out = d["base"] / "from_tum"
    # TUM folders carry no skeletons: the tracker's files come along with --skeleton
    rep = import_source(d["tum"], out, skeleton=d["capture"] / "poses")
    assert rep.frames == {"poses": 3} and rep.skeletons == {"poses": 3}
    assert rep.intrinsics.width == 640
    again = cap.open_capture(out, require_turntable=False)
    for a, b in zip(d["original"].poses, again.poses):
        za, zb = d["original"].depth(a), again.depth(b)
        assert np.abs(zb[28:452, 64:576] - za).max() < 1e-6 and not zb[:28].any()
    mpjpe = _fit_mpjpe(out, d["base"] / "fit_tum", d["truth"], "--rig", d["base"] / "fit0")
    with capsys.disabled():
        print(f"\n  MPJPE original {d['fit0'].round(1)} mm, 640x480 TUM with --rig {mpjpe.round(1)} mm")
    assert np.abs(mpjpe.mean() - d["fit0"].mean()) <= 5.0


# ---- inside Blender: the same converter from the file browser ---------------------------

def test_blender_import_recording_converts_and_imports(bpy, scene, addon, tmp_path):
    import importlib

    blend = importlib.import_module(addon.__name__ + ".blend")
    shutil.copy(MKV, tmp_path / "rec.mkv")
    scene.depth_pose.import_stride = 4
    assert bpy.ops.depth_pose.import_recording(filepath=str(tmp_path / "rec.mkv")) == {'FINISHED'}
    out = tmp_path / "rec_capture"
    assert (out / "intrinsics.json").is_file() and (out / "poses" / "depth_0000.png").is_file()
    assert Path(bpy.path.abspath(scene.depth_pose.capture_dir)) == out
    frames = [o for o in bpy.data.objects if o.get(blend.ids.ROLE) == "frame"]
    assert len(frames) == 1 and len(frames[0].data.vertices) > 1000
    # again: the capture exists, so the operator says so in one line instead of replacing it
    with pytest.raises(RuntimeError, match="rec_capture: already exists; pass --overwrite"):
        bpy.ops.depth_pose.import_recording(filepath=str(tmp_path / "rec.mkv"))


def test_blender_import_capture_on_a_cloud_folder(bpy, scene, addon, tmp_path):
    intr = sensors.KINECT_V1
    src = tmp_path / "clouds"
    (src / "poses").mkdir(parents=True)
    cap.write_intrinsics(src / "intrinsics.json", intr)
    for i in range(2):
        pts = _points(_frame_mm(i, 640, 480), intr)
        _write_pcd(src / "poses" / f"frame_{i:04d}.pcd", pts, len(pts), 1, binary=True)
    scene.depth_pose.capture_dir = str(src)
    scene.depth_pose.import_stride = 8
    assert bpy.ops.depth_pose.import_capture() == {'FINISHED'}
    assert (tmp_path / "clouds_capture" / "poses" / "depth_0001.png").is_file()


def test_turntable_and_poses_from_two_sources(tmp_path, capsys):
    _write_mkv(tmp_path / "turn.mkv", [_frame_mm(i, 640, 576) for i in range(4)])
    code, out, err = _run(capsys, "import", MKV, "--turntable", tmp_path / "turn.mkv",
                          "--out", tmp_path / "cap", "--quiet")
    assert code == 0, err
    assert "turntable/ 4 frames" in out and "poses/ 1 frames" in out
    c = cap.open_capture(tmp_path / "cap")
    assert len(c.turntable) == 4 and len(c.poses) == 1
    # another camera for the turntable: refused, naming both
    _write_mkv(tmp_path / "other.mkv", [_frame_mm(0, 320, 288)], mode="NFOV_2X2BINNED")
    code, _, err = _run(capsys, "import", MKV, "--turntable", tmp_path / "other.mkv",
                        "--out", tmp_path / "cap2")
    assert code == 1 and "another camera" in err and "other.mkv" in err
    assert not (tmp_path / "cap2").exists()


def test_truncated_recordings_say_so(tmp_path, capsys):
    _write_mkv(tmp_path / "a.mkv", [_frame_mm(i, 640, 576) for i in range(5)])
    data = (tmp_path / "a.mkv").read_bytes()
    (tmp_path / "cut.mkv").write_bytes(data[: int(len(data) * 0.6)])
    code, out, err = _run(capsys, "import", tmp_path / "cut.mkv", "--out", tmp_path / "cap", "--quiet")
    assert code == 0, err  # the frames before the cut are kept ...
    skipped = [l for l in out.splitlines() if l.startswith("depth_pose: skipped:")]
    assert len(skipped) == 1 and "cut.mkv" in skipped[0] and "truncated" in skipped[0]  # ... and it says so
    assert 1 <= len(list((tmp_path / "cap" / "poses").glob("depth_*.png"))) < 5
    (tmp_path / "cut.bag").write_bytes(BAG.read_bytes()[: 700_000])
    code, _, err = _run(capsys, "import", tmp_path / "cut.bag", "--out", tmp_path / "cap2")
    assert code == 1 and len(err.strip().splitlines()) == 1 and "rosbag reindex" in err


def test_import_reports_progress_and_cancels_writing_nothing(tmp_path):
    """The import takes the one progress callback (core/progress.py): a message per
    frame, and True stops it with Cancelled, leaving no capture folder behind."""
    from depth_pose.core.errors import Cancelled

    src = tmp_path / "kinect1"
    src.mkdir()
    for i in range(3):
        Image.fromarray(_frame_mm(i, 640, 480)).save(src / f"depth_{i:04d}.png")
    calls = []
    import_source(src, tmp_path / "cap", sensor="kinect_v1",
                  progress=lambda f, m: calls.append((f, m)) and False)
    assert [m for _, m in calls] == [f"poses: frame {k} (depth_{k - 1:04d}.png)"
                                     for k in (1, 2, 3)], calls
    assert all(0.0 <= f <= 1.0 for f, _ in calls)
    with pytest.raises(Cancelled, match="nothing was written"):
        import_source(src, tmp_path / "cancelled", sensor="kinect_v1",
                      progress=lambda f, m: "frame 2" in m)
    assert not (tmp_path / "cancelled").exists()
    assert not list(tmp_path.glob(".cancelled.importing*"))
