"""``import SOURCE --out CAPTURE``: other cameras' recordings -> the contract's capture folder.

Every stage reads one format (CAPTURE_FORMAT.md); this package converts the rest into
it: Azure Kinect / Orbbec Femto MKV, RealSense .bag, TUM RGB-D folders, per-frame PLY/PCD
clouds, PNG folders of any size (``core.sensors`` presets, ``--depth-scale``), and
tracker skeletons (Azure Kinect Body Tracking JSON, OpenPose BODY_25, Kinect v2 files).
A subpackage, not one module: each reader has its own optional dependency (PyAV,
open3d) imported only when that reader runs, so ``fit`` never loads them.
Formats and mappings: docs/formats.md.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..capture import (POSES, TURNTABLE, Intrinsics, _write_json_atomic, read_skeleton,
                       write_depth_png, write_intrinsics, write_skeleton)
from ..errors import DepthPoseError
from ..progress import Progress, step, sub_progress
from .sources import Source, detect, open_source

__all__ = ["ImportReport", "import_source", "detect"]


@dataclass
class ImportReport:
    """What an import wrote. ``skipped``: (source frame, why) left out, ``notes``: remarks."""

    out: Path
    intrinsics: Intrinsics
    frames: dict = field(default_factory=dict)        # sequence -> frames written
    skeletons: dict = field(default_factory=dict)     # sequence -> skeleton files written
    skipped: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    kinds: dict = field(default_factory=dict)         # sequence -> source kind


def _same_camera(a: Intrinsics, b: Intrinsics) -> bool:
    return (a.width, a.height) == (b.width, b.height) and np.allclose(
        [a.fx, a.fy, a.cx, a.cy], [b.fx, b.fy, b.cx, b.cy], rtol=1e-4, atol=1e-3)


def import_source(source: Path, out: Path, *, turntable: Path | None = None,
                  sensor: str | None = None, skeleton: Path | None = None,
                  depth_scale: float | None = None, overwrite: bool = False,
                  progress: Progress | None = None) -> ImportReport:
    """Convert ``source`` (and ``turntable``) into a capture folder ``out``.

    ``source`` becomes poses/; a folder holding turntable/ and poses/ gives both. A
    ``turntable`` source becomes turntable/. ``skeleton``: tracker skeletons of the
    poses/ frames (a file or folder). Bad frames are skipped and listed in the report;
    nothing is written over an existing ``out`` without ``overwrite``. progress: as
    core/progress.py (the fraction counts sequences: a source's length is not known
    before it is read); cancelling raises Cancelled and writes nothing.
    """
    source, out = Path(source), Path(out)
    plan: list[tuple[str, Path]] = []
    if source.is_dir() and ((source / TURNTABLE).is_dir() or (source / POSES).is_dir()):
        plan += [(name, source / name) for name in (TURNTABLE, POSES) if (source / name).is_dir()]
        if turntable is not None:
            raise DepthPoseError(f"{source}: already holds turntable/; drop --turntable")
    else:
        plan.append((POSES, source))
    if turntable is not None:
        plan.insert(0, (TURNTABLE, Path(turntable)))
    if out.exists():
        if not overwrite:
            raise DepthPoseError(f"{out}: already exists; pass --overwrite to replace it or "
                                 "choose another --out")
        if out.resolve() in [p.resolve() for _, p in plan] or any(
                out.resolve() in p.resolve().parents for _, p in plan):
            raise DepthPoseError(f"{out}: is (inside) the source; write to another folder")
        if not (out / "intrinsics.json").is_file() and any(out.iterdir()):
            raise DepthPoseError(f"{out}: not a capture folder (no intrinsics.json); "
                                 "--overwrite only replaces an earlier import")
    sources = []
    for name, path in plan:  # later cloud folders take the first one's camera
        camera = sources[0][1].intrinsics if sources else None
        sources.append((name, open_source(path, sensor, depth_scale, camera)))
    intr = sources[0][1].intrinsics
    for name, src in sources[1:]:
        if not _same_camera(src.intrinsics, intr):
            raise DepthPoseError(f"{src.path}: another camera than {sources[0][1].path} "
                                 f"({src.intrinsics.width}x{src.intrinsics.height}, fx "
                                 f"{src.intrinsics.fx:.1f} vs {intr.width}x{intr.height}, fx "
                                 f"{intr.fx:.1f}); a capture has one intrinsics.json")
    tmp = out.parent / f".{out.name}.importing{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    report = ImportReport(out=out, intrinsics=intr)
    try:
        tmp.mkdir(parents=True)
        for k, (name, src) in enumerate(sources):
            report.kinds[name] = src.kind
            skel = skeleton if name == POSES else None
            _write_sequence(tmp / name, src, intr, skel, report,
                            sub_progress(progress, k / len(sources), (k + 1) / len(sources)))
            report.notes += [f"{name}: {n}" for n in src.notes]
        if not any(report.frames.values()):
            raise DepthPoseError(f"{source}: no frame could be converted ("
                                 + "; ".join(r for _, r in report.skipped[:3]) + ")")
        write_intrinsics(tmp / "intrinsics.json", intr)
        _write_json_atomic(tmp / "import.json", {
            "sources": {n: str(p.resolve()) for n, p in plan},
            "kinds": report.kinds, "frames": report.frames, "skeletons": report.skeletons,
            "skipped": [list(s) for s in report.skipped], "notes": report.notes})
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return report


def _write_sequence(folder: Path, src: Source, intr: Intrinsics, skeleton: Path | None,
                    report: ImportReport, progress) -> None:
    """Write one source's frames as depth_XXXX.png (renumbered without gaps) + skeletons."""
    from . import skeletons as sk

    folder.mkdir(parents=True, exist_ok=True)
    kind = sk.detect_kind(skeleton) if skeleton is not None else None
    per_frame = None
    if kind == "azure":
        per_frame = sk.read_azure_body_tracking(skeleton)
    elif kind == "openpose":
        per_frame = sk.read_openpose(skeleton)
    elif kind == "kinect" and Path(skeleton).is_file():
        raise DepthPoseError(f"{skeleton}: one Kinect v2 skeleton file; pass the folder of "
                             "skeleton_XXXX.json files, one per frame")
    index = 0
    n_skel = 0
    for n, (label, frame) in enumerate(src.frames):
        if isinstance(frame, DepthPoseError):
            report.skipped.append((label, str(frame)))
            continue
        if frame.shape != (intr.height, intr.width):
            report.skipped.append((label, f"{label}: {frame.shape[1]}x{frame.shape[0]}, not "
                                          f"{intr.width}x{intr.height}; frame skipped"))
            continue
        path = folder / f"depth_{index:04d}.png"
        if src.raw:
            from PIL import Image
            Image.fromarray(np.ascontiguousarray(frame, dtype=np.uint16)).save(path, format="PNG")
            depth_m = frame.astype(np.float32) * np.float32(intr.depth_scale)
        else:
            write_depth_png(path, frame, intr)
            depth_m = frame
        joints = None
        skel_src = src.skeletons.get(label)
        if kind == "kinect":
            cand = Path(skeleton) / f"skeleton_{n:04d}.json"
            skel_src = cand if cand.is_file() else None
        if skel_src is not None:
            try:
                s = read_skeleton(skel_src)
                joints = s.kinect_joints
            except DepthPoseError as exc:
                report.notes.append(f"{exc} (frame kept without skeleton)")
        elif per_frame is not None:
            if n >= len(per_frame):
                if n == len(per_frame):
                    report.notes.append(f"{skeleton}: {len(per_frame)} skeleton frames for more "
                                        "depth frames; the rest have none")
            elif per_frame[n] is not None:
                joints = per_frame[n] if kind == "azure" else \
                    sk.lift_keypoints(per_frame[n], depth_m, intr)
        if joints:
            write_skeleton(folder / f"skeleton_{index:04d}.json", joints)
            n_skel += 1
        index += 1
        step(progress, 0.0, f"{folder.name}: frame {index} ({label})",
             f"import cancelled at {folder.name} frame {index}; nothing was written")
    report.frames[folder.name] = index
    report.skeletons[folder.name] = n_skel
