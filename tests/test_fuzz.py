"""Every reader of a user's file, fed random corruptions of valid files (bit flips,
truncation, wrong headers, huge dimensions, garbage): nothing may escape but the
project's own DepthPoseError, and nothing may hang (each read has a 20 s alarm).

The corruptions are drawn from a fixed seed, so a failure reproduces; FUZZ_CASES
per reader keeps the file under a minute.
"""
from __future__ import annotations

import json
import shutil
import signal
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from depth_pose.core import skeleton as sk
from depth_pose.core.capture import (KINECT_V2, read_depth_png, read_intrinsics, read_skeleton,
                                     write_depth_png, write_intrinsics, write_skeleton)
from depth_pose.core.errors import DepthPoseError
from depth_pose.core.results import FitState, read_mesh_ply, read_results, write_mesh_ply

DATA = Path(__file__).parent / "data"
FUZZ_CASES = 120
TIME_LIMIT_S = 20


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang("a reader ran past its time limit")


def _mutations(data: bytes, rng: np.random.Generator, kind: str) -> list[bytes]:
    """FUZZ_CASES corrupted copies of ``data``: flips, truncations, header damage, junk."""
    out = []
    n = len(data)
    for k in range(FUZZ_CASES):
        b = bytearray(data)
        choice = k % 6
        if choice == 0:                                    # a few bit flips anywhere
            for i in rng.integers(0, n, size=int(rng.integers(1, 9))):
                b[i] ^= 1 << int(rng.integers(0, 8))
        elif choice == 1:                                  # bit flips in the header
            for i in rng.integers(0, min(n, 200), size=int(rng.integers(1, 6))):
                b[i] ^= 1 << int(rng.integers(0, 8))
        elif choice == 2:                                  # truncated
            b = b[: int(rng.integers(0, n))]
        elif choice == 3:                                  # another format's header
            head = rng.choice([b"\x89PNG\r\n\x1a\n", b"8BPS", b"\xff\xd8\xff", b"PK\x03\x04",
                               b"ply\n", b"{", b"\x1aE\xdf\xa3", b"#ROSBAG V2.0\n"])
            b = bytearray(head) + b[len(head):]
        elif choice == 4:                                  # a run of junk bytes inside
            start = int(rng.integers(0, n))
            b[start:start + 64] = rng.integers(0, 256, size=min(64, n - start)).astype(np.uint8).tobytes()
        else:                                              # the format's own huge sizes
            b = bytearray(_huge(bytes(b), kind, rng))
        out.append(bytes(b))
    return out


def _huge(data: bytes, kind: str, rng) -> bytes:
    if kind == "png" and data[:8] == b"\x89PNG\r\n\x1a\n":
        w, h = (int(x) for x in rng.choice([2 ** 31 - 1, 100000, 65535, 0], size=2))
        ihdr = b"IHDR" + struct.pack(">II", w, h) + data[24:29]
        return data[:8] + struct.pack(">I", 13) + ihdr + struct.pack(">I", zlib.crc32(ihdr)) + data[33:]
    if kind == "ply":
        return data.replace(b"element vertex", b"element vertex 99999999999999 %", 1)
    if kind == "json":
        return b'{"joints": {"Head": [' + b"9" * 400 + b', 1, 2]}, "width": 1e308}'
    if kind == "pcd":
        return data.replace(b"POINTS", b"POINTS 999999999999 %", 1)
    return data[: len(data) // 3] * 3


def _check(read, path: Path) -> str:
    """Run read(path): 'ok', 'error' (DepthPoseError); anything else fails the test."""
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(TIME_LIMIT_S)
    try:
        read(path)
        return "ok"
    except DepthPoseError as exc:
        assert str(exc).strip(), "an empty error message"
        return "error"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _fuzz(read, valid: Path, kind: str, tmp_path: Path, seed: int):
    rng = np.random.default_rng(seed)
    assert _check(read, valid) == "ok", "the valid file must read"
    outcomes = []
    for k, data in enumerate(_mutations(valid.read_bytes(), rng, kind)):
        bad = tmp_path / f"case_{k:02d}{''.join(valid.suffixes)}"
        bad.write_bytes(data)
        try:
            outcomes.append(_check(read, bad))
        except _Hang:
            pytest.fail(f"{read.__name__} hung on case {k} of {valid.name}")
        except Exception as exc:                             # noqa: BLE001 - the point
            pytest.fail(f"{read.__name__} let {type(exc).__name__}: {exc} escape on case {k} "
                        f"of {valid.name} (seed {seed})")
    assert "error" in outcomes                          # the corruptions were noticed


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("valid")
    rng = np.random.default_rng(0)
    depth = np.where(rng.random((KINECT_V2.height, KINECT_V2.width)) < 0.9,
                     rng.uniform(0.8, 4.0, (KINECT_V2.height, KINECT_V2.width)), 0.0)
    write_depth_png(root / "depth_0000.png", depth.astype(np.float32), KINECT_V2)
    write_intrinsics(root / "intrinsics.json", KINECT_V2)
    joints = {name: np.array([0.1 * k, -0.5 + 0.05 * k, 2.5]) for k, name in
              enumerate(sk.KINECT_V2_JOINTS)}
    write_skeleton(root / "skeleton_0000.json", joints)
    v = rng.normal(size=(200, 3))
    write_mesh_ply(root / "mesh.ply", v, rng.integers(0, 200, size=(300, 3)))
    (root / "results.json").write_text(json.dumps({
        "skeleton": "ShoulderCenter-18", "model": {"vertices": 200},
        "frames": [{"frame": 0, "depth": "poses/depth_0000.png", "rmse_m": 0.01,
                    "joints": {n: [0.0, 0.0, 2.0] for n in sk.JOINT_NAMES}}]}))
    state = FitState(root, {"solver": "articulated"}, {0: sk.Pose.identity()})
    state.write()
    return root


def test_depth_png_reader(files, tmp_path):
    _fuzz(lambda p: read_depth_png(p, KINECT_V2), files / "depth_0000.png", "png", tmp_path, 1)


def test_intrinsics_reader(files, tmp_path):
    _fuzz(read_intrinsics, files / "intrinsics.json", "json", tmp_path, 2)


def test_skeleton_reader(files, tmp_path):
    _fuzz(read_skeleton, files / "skeleton_0000.json", "json", tmp_path, 3)


def test_mesh_reader(files, tmp_path):
    _fuzz(read_mesh_ply, files / "mesh.ply", "ply", tmp_path, 4)


def test_results_reader(files, tmp_path):
    def read(path):
        folder = path.parent / ("r_" + path.stem)
        folder.mkdir(exist_ok=True)
        shutil.copy(path, folder / "results.json")
        read_results(folder)
    _fuzz(read, files / "results.json", "json", tmp_path, 5)


def test_fit_state_reader(files, tmp_path):
    def read(path):
        folder = path.parent / ("s_" + path.stem)
        folder.mkdir(exist_ok=True)
        shutil.copy(path, folder / "fit_state.json")
        FitState.read(folder)
    _fuzz(read, files / "fit_state.json", "json", tmp_path, 6)


def _consume_source(path):
    """Open a recording through the importer and read every frame."""
    from depth_pose.core.importers.sources import open_source

    src = open_source(path)
    for _label, frame in src.frames:
        if isinstance(frame, DepthPoseError):
            continue


def test_azure_kinect_mkv_reader(tmp_path):
    pytest.importorskip("av")
    _fuzz(_consume_source, DATA / "real" / "azure_kinect_mkv" / "recording.mkv", "mkv",
          tmp_path, 7)


def test_realsense_bag_reader(tmp_path):
    _fuzz(_consume_source, DATA / "real" / "realsense_bag" / "single_depth_color_640x480.bag",
          "bag", tmp_path, 8)
