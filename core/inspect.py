"""See what cleaning did (``python -m depth_pose inspect CAPTURE``; Capture panel).

:func:`clean_capture` cleans every frame exactly as the pipeline does (same public
functions, same arguments; see its docstring for the lines it mirrors) and yields an
:class:`InspectedFrame` per frame. :func:`frame_picture` draws one frame: the depth
image with what cleaning kept (the person, green), the planes it removed (floor blue,
walls each its colour, labelled) and what else it dropped (orange), the tracker
skeleton (red), the candidates and their plausibility; beside it a front and a top
view of the frame's 3D points in the same colours. A frame whose person was not found
or is implausible is framed in red and says why. :func:`inspect_capture` writes one
picture per frame and a contact sheet of all of them; a used frame whose person is implausible is framed in orange.
Pillow only (works in Blender).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy import ndimage

from . import draw
from .capture import Capture, Intrinsics, open_capture
from .clean import (Background, CleanFrame, CleanSettings, NoPersonError, back_project_grid,
                    clean_frame, fit_background, is_plausible_person, noise_of, person_candidates,
                    plane_band, range_cut)
from .errors import DepthPoseError
from .progress import Progress
from .skeleton import skeleton_up


@dataclass(frozen=True, eq=False)
class InspectedFrame:
    """One frame as cleaning saw it.

    sequence: "turntable" or "poses"; index: the frame number; depth (H, W) float32 m
    (zeros when unreadable); cleaned: the kept person, or None when none was found;
    error: why the frame is not used (None: it is), as the pipeline reports it;
    background: the :class:`core.clean.Background` used; tracker: (18, 3) m (NaN =
    absent) or None; intrinsics; used: False for a turntable frame the reconstruction
    does not use (max_frames); notes: cleaning's notes.
    """

    sequence: str
    index: int
    depth: np.ndarray
    cleaned: CleanFrame | None
    error: str | None
    background: Background
    tracker: np.ndarray | None
    intrinsics: Intrinsics
    notes: tuple[str, ...] = ()

    @property
    def failed(self) -> bool:
        return self.error is not None

    @property
    def implausible(self) -> str | None:
        """Why a kept person is not person-like (core.clean.is_plausible_person), or
        None. Pose frames that fail it are errors (the fit skips them); turntable frames
        are used all the same, so they are only marked."""
        if self.cleaned is None:
            return None
        ok, why = is_plausible_person(self.cleaned.points, self.background.floor_plane,
                                      self.background.noise, self.cleaned.touches_border)
        return None if ok else why


def _tracker(capture: Capture, frame) -> np.ndarray | None:
    """The frame's tracker joints (18, 3) m or None (an unreadable file is ignored, as
    core.pipeline.frame_tracker does)."""
    if frame.skeleton is None:
        return None
    try:
        skel = capture.skeleton(frame)
    except DepthPoseError:
        return None
    return None if skel is None else skel.joints


def _depth(capture: Capture, frame) -> tuple[np.ndarray, str | None]:
    intr = capture.intrinsics
    try:
        return capture.depth(frame), None
    except DepthPoseError as exc:
        return np.zeros((intr.height, intr.width), np.float32), str(exc)


def clean_capture(capture, sequences=("turntable", "poses"), results=None,
                  all_turntable: bool = False) -> Iterator[InspectedFrame]:
    """Clean a capture's frames as the pipeline does; yield an InspectedFrame each.

    capture: a :class:`Capture` or its folder. results: a :class:`core.results.Results`
    of a fit of this capture (optional): without a tracker skeleton, the pipeline cleans
    a pose frame with the previous frame's fitted joints as hint; they come from here
    (without results, such frames get only the previous person's centre as prior).
    all_turntable: every turntable frame, not only the ``max_frames`` the
    reconstruction uses.

    Turntable (mirrors core/reconstruct.py ``_reconstruct``, step "1. clean"):
    ``select_frames(n, max_frames)``; background from ``background_frames`` spread
    frames with ``fit_background(..., settings.clean, up=skeleton_up(skeleton0))``;
    ``clean_frame(depth, intr, background, settings.clean, seed=i, skeleton=skeleton0
    if i == 0 else None)``; frames whose person lies more than max_person_offset from
    the median centre cleaned again with ``prior=median`` and rejected if still far.
    The turntable is cleaned with ``surface=False`` (the mask and points are the same;
    only normals, triangles and the ICP sample are skipped).

    Poses (mirrors core/pipeline.py ``pose_background`` and ``fit_sequence``): the
    background from the first 3 readable pose frames with the first tracker's up;
    per frame the hint (tracker, else the previous fit's joints), ``prior_centre`` the
    hint's mean, ``clean_frame(depth, intr, background, CleanSettings(),
    prior=prior_centre, skeleton=hint, surface=False)``, then ``is_plausible_person(
    cleaned.points, background.floor_plane, background.noise, cleaned.touches_border)``;
    after a fitted frame prior_centre is the person's centroid and the hint of the
    next frame without a tracker its fitted joints.
    """
    if not isinstance(capture, Capture):
        capture = open_capture(Path(capture), require_turntable=False, require_poses=False)
    for seq in sequences:
        if seq == "turntable":
            yield from _clean_turntable(capture, all_turntable)
        elif seq == "poses":
            yield from _clean_poses(capture, results)
        else:
            raise DepthPoseError(f"unknown sequence {seq!r}; use 'turntable' or 'poses'")


def _clean_turntable(capture: Capture, all_frames: bool) -> Iterator[InspectedFrame]:
    from .reconstruct import ReconstructSettings, select_frames

    settings = ReconstructSettings()
    frames = capture.turntable
    if not frames:
        return
    intr = capture.intrinsics
    chosen = select_frames(len(frames), settings.max_frames)
    spread = [chosen[int(j)] for j in np.linspace(0, len(chosen) - 1,
                                                  min(settings.background_frames, len(chosen)))]
    depths = {i: _depth(capture, frames[i]) for i in spread}
    skeleton0 = _tracker(capture, frames[0])
    background = fit_background([depths[i][0] for i in spread if depths[i][1] is None] or
                                [depths[spread[0]][0]], intr, settings.clean,
                                up=skeleton_up(skeleton0))
    out: dict[int, list] = {}
    for i in (range(len(frames)) if all_frames else chosen):
        depth, err = depths.pop(i) if i in depths else _depth(capture, frames[i])
        cf = None
        if err is None:
            try:
                cf = clean_frame(depth, intr, background, settings.clean, seed=i,
                                 skeleton=skeleton0 if i == 0 else None, surface=False)
            except NoPersonError as exc:
                err = f"{frames[i].depth.name}: {exc}"
        out[i] = [depth, cf, err]
    kept = {i: r[1] for i, r in out.items() if r[1] is not None}
    if kept:
        median = np.median(np.array([cf.centroid for cf in kept.values()]), axis=0)
        for i, cf in kept.items():
            if np.linalg.norm(cf.centroid - median) <= settings.max_person_offset:
                continue
            again = None
            try:
                again = clean_frame(out[i][0], intr, background, settings.clean, prior=median,
                                    seed=i, surface=False)
            except NoPersonError:
                pass
            if again is not None and np.linalg.norm(again.centroid - median) <= \
                    settings.max_person_offset:
                out[i][1] = again
                continue
            off = np.linalg.norm(cf.centroid - median)
            out[i][2] = (f"{frames[i].depth.name}: no person in view (the only object found "
                         f"is {off:.2f} m from where the subject stands in the other frames)")
    for i in sorted(out):
        depth, cf, err = out[i]
        notes = tuple(cf.notes) if cf is not None else ()
        if all_frames and i not in chosen:
            notes += ("not used by the reconstruction (max_frames)",)
        yield InspectedFrame("turntable", frames[i].index, depth, cf, err, background,
                             skeleton0 if i == 0 else _tracker(capture, frames[i]), intr, notes)


def _clean_poses(capture: Capture, results) -> Iterator[InspectedFrame]:
    from .pipeline import pose_background

    if not capture.poses:
        return
    background = pose_background(capture)
    intr = capture.intrinsics
    fitted = {}
    if results is not None:
        fitted = {f.frame: f.joints for f in results.frames if f.error is None
                  and f.joints is not None}
    previous = None                  # the previous fitted frame's joints
    prior_centre = None
    for frame in capture.poses:
        rel = capture.relative(frame.depth)
        depth, err = _depth(capture, frame)
        tracker = _tracker(capture, frame)
        cf = None
        if err is None:
            hint = tracker if tracker is not None and np.isfinite(tracker).any() else previous
            if hint is not None:
                prior_centre = np.nanmean(hint, axis=0)
            try:
                cf = clean_frame(depth, intr, background, CleanSettings(), prior=prior_centre,
                                 skeleton=hint, surface=False)
                ok, why = is_plausible_person(cf.points, background.floor_plane,
                                              background.noise, cf.touches_border)
                if not ok:
                    err = f"{rel}: {why}"
            except DepthPoseError as exc:
                err = str(exc)                     # as fit_sequence's entry says it
        # the fit moves its prior on only after a frame it fitted (with results we know
        # which; without, a cleaned frame is taken as fitted)
        if err is None and (results is None or frame.index in fitted):
            prior_centre = cf.centroid
            previous = fitted.get(frame.index, previous)
        yield InspectedFrame("poses", frame.index, depth, cf, err, background, tracker, intr,
                             tuple(cf.notes) if cf is not None else ())


# ----------------------------------------------------------------------------------
# pictures

def pixel_classes(frame: InspectedFrame, settings: CleanSettings = CleanSettings()):
    """What each pixel became: (planes (P, H, W) bool, the pixels each background plane
    removed; dropped (H, W) bool, foreground (in range, off the planes) cleaning did not
    keep; kept (H, W) bool). Computed as core.clean.remove_planes does, per plane."""
    depth, intr, bg = frame.depth, frame.intrinsics, frame.background
    valid = range_cut(depth, intr, settings)
    kept = frame.cleaned.mask if frame.cleaned is not None else np.zeros(depth.shape, bool)
    planes = np.zeros((len(bg.planes),) + depth.shape, bool)
    if len(bg.planes):
        band = plane_band(depth, noise_of(bg, intr), settings)
        pts = back_project_grid(depth, intr)
        for k, nd in enumerate(bg.planes):
            signed = pts @ nd[:3] + nd[3]
            if k == bg.floor or bg.regions is None:
                planes[k] = valid & (signed <= band)
            else:
                planes[k] = valid & bg.regions[k] & ((np.abs(signed) < band) | (signed < 0))
    fg = valid & ~planes.any(axis=0)
    return planes, fg & ~kept, kept


def plane_names(background: Background) -> list[str]:
    """"floor", "wall 1", "wall 2", ... in background.planes order."""
    names, w = [], 0
    for k in range(len(background.planes)):
        if k == background.floor:
            names.append("floor")
        else:
            w += 1
            names.append(f"wall {w}")
    return names


def _plane_colour(background: Background, k: int):
    if k == background.floor:
        return draw.FLOOR
    walls = [j for j in range(len(background.planes)) if j != background.floor]
    return draw.WALLS[walls.index(k) % len(draw.WALLS)]


def depth_panel(frame: InspectedFrame, candidates: list | None = None) -> np.ndarray:
    """(H, W, 3) uint8: the depth image with kept / planes / dropped tinted, the
    kept outline, the tracker skeleton, plane labels and candidate scores."""
    planes, dropped, kept = pixel_classes(frame)
    img = draw.depth_gray(frame.depth)
    for k in range(len(planes)):
        draw.tint(img, planes[k], _plane_colour(frame.background, k), 0.45)
    draw.tint(img, dropped, draw.DROPPED, 0.6)
    draw.tint(img, kept, draw.KEPT, 0.55)
    img[draw.outline(kept)] = draw.KEPT
    im = draw.to_pil(img)
    names = plane_names(frame.background)
    for k in range(len(planes)):
        coarse = planes[k][::4, ::4]
        if coarse.sum() < 20:
            continue
        # the label goes where the plane is widest: deepest inside its region
        inside = ndimage.distance_transform_edt(np.pad(coarse, 1))[1:-1, 1:-1]
        v, u = np.unravel_index(int(np.argmax(inside)), coarse.shape)
        v, u = 4 * int(v), 4 * int(u)
        draw.text(im, (max(u - 15, 0), v), names[k], size=12, bg=_plane_colour(frame.background, k))
    if candidates:
        for m, score, p, _ in candidates:
            if (m & kept).sum() > 0.5 * max(m.sum(), 1):
                continue                            # the kept one is drawn already
            vs, us = np.nonzero(m[::3, ::3])
            if len(vs) == 0:
                continue
            v, u = 3 * int(vs.min()), 3 * int(np.median(us))
            why = p.reason.split(":")[0] if p.reason else f"{p.height:.1f} m tall"
            draw.text(im, (max(u - 20, 0), max(v - 14, 0)), f"{score:.2f} {why}"[:40],
                      colour=(0, 0, 0), size=11, bg=draw.DROPPED)
    if frame.tracker is not None and np.isfinite(frame.tracker).any():
        uv = _project(frame.tracker, frame.intrinsics)
        draw.draw_skeleton(im, uv, draw.TRACKER)
    if frame.cleaned is not None:
        vs, us = np.nonzero(kept)
        if len(vs):
            draw.text(im, (int(us.min()), max(int(vs.min()) - 14, 0)),
                      f"person {frame.cleaned.score:.2f}", colour=(0, 0, 0), size=11,
                      bg=draw.KEPT)
    return draw.from_pil(im)


def _project(points: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """(N, 3) m -> (N, 2) pixels; NaN for points absent or behind the camera."""
    p = np.asarray(points, dtype=np.float64)
    out = np.full((len(p), 2), np.nan)
    ok = np.isfinite(p).all(axis=1) & (p[:, 2] > 1e-3)
    out[ok] = intr.project(p[ok])
    return out


def _frame_axes(background: Background, tracker=None) -> tuple[np.ndarray, np.ndarray]:
    """(up, right) unit vectors for the front/top views: the floor's normal (else the
    tracker's vertical, else image up) and camera x made perpendicular to it."""
    up = background.floor_plane[:3] if background.floor_plane is not None else None
    if up is None:
        up = skeleton_up(tracker) if tracker is not None else None
    up = np.array([0.0, -1.0, 0.0]) if up is None else np.asarray(up, float)
    up = up / np.linalg.norm(up)
    right = np.array([1.0, 0.0, 0.0]) - up[0] * up
    right /= np.linalg.norm(right)
    return up, right


def views_panel(frame: InspectedFrame, size: int, max_points: int = 40000) -> np.ndarray:
    """(size, 2 size, 3): front view (right, up) and top view (right, away) of the
    frame's points coloured as in the depth panel, to the same scale, 1 m grid."""
    planes, dropped, kept = pixel_classes(frame)
    pts = back_project_grid(frame.depth, frame.intrinsics)
    cls = np.full(frame.depth.shape, -1, np.int16)
    for k in range(len(planes)):
        cls[planes[k]] = k
    cls[dropped] = 100
    cls[kept] = 200
    on = cls >= 0
    p, c = pts[on], cls[on]
    if len(p) > max_points:                # every kept point, a sample of the rest
        rest = np.flatnonzero(c != 200)
        take = max(max_points - int((c == 200).sum()), 0)
        drop = np.random.default_rng(0).choice(rest, max(len(rest) - take, 0), replace=False)
        keep = np.ones(len(p), bool)
        keep[drop] = False
        p, c = p[keep], c[keep]
    colours = np.zeros((len(p), 3), np.uint8)
    for k in range(len(planes)):
        colours[c == k] = np.asarray(_plane_colour(frame.background, k)) // 2
    colours[c == 100] = draw.DROPPED
    colours[c == 200] = draw.KEPT
    up, right = _frame_axes(frame.background, frame.tracker)
    away = np.cross(right, up)
    away = away if away[2] > 0 else -away
    x, y, z = p @ right, p @ up, p @ away
    out = draw.canvas(size, 2 * size)
    if len(p) == 0:
        return out
    # scale: the person (else everything) fills about 60% of a panel
    focus = c == 200 if (c == 200).any() else np.ones(len(p), bool)
    cx, cy, cz = np.median(x[focus]), np.median(y[focus]), np.median(z[focus])
    span = max(2.2, 1.4 * float(np.ptp(y[focus])) if focus.sum() > 10 else 2.2)
    s = size / span
    front = np.column_stack([(x - cx) * s + size / 2, size / 2 - (y - cy) * s])
    top = np.column_stack([(x - cx) * s + size / 2, size / 2 - (z - cz) * s])
    # kept points drawn last (on top); the front view looks from the camera: near wins
    order = np.argsort(c, kind="stable")
    fv = out[:, :size]
    tv = out[:, size:]
    for v, uv in ((fv, front), (tv, top)):
        for g in np.arange(-5, 6):                     # 1 m grid
            gx = int(size / 2 + (g - (cx % 1.0)) * s)
            if 0 <= gx < size:
                v[:, gx] = (40, 40, 46)
        draw.splat(v, uv[order], colours[order], radius=0)
        person = c[order] == 200                       # no grid moire on the person
        draw.splat(v, uv[order][person], colours[order][person], radius=1)
    im = draw.to_pil(out)
    draw.text(im, (4, 2), "front", size=12)
    draw.text(im, (size + 4, 2), "top (camera below)", size=12)
    if frame.tracker is not None and np.isfinite(frame.tracker).any():
        t = frame.tracker
        tf = np.column_stack([(t @ right - cx) * s + size / 2, size / 2 - (t @ up - cy) * s])
        tt = np.column_stack([(t @ right - cx) * s + size * 1.5, size / 2 - (t @ away - cz) * s])
        draw.draw_skeleton(im, tf, draw.TRACKER, width=1)
        draw.draw_skeleton(im, tt, draw.TRACKER, width=1)
    from PIL import ImageDraw
    ImageDraw.Draw(im).line([(size, 0), (size, size)], fill=(90, 90, 90))
    return draw.from_pil(im)


def frame_picture(frame: InspectedFrame, candidates: bool | None = None) -> np.ndarray:
    """The whole picture of one frame: (H + 40, W + 2 H', 3) uint8. A header says the
    frame, the verdict and the first note; a failed frame is framed in red and its
    reason written across. candidates: also label every candidate object with its
    plausibility (None: only on failed frames)."""
    cands = None
    if candidates or (candidates is None and frame.failed and frame.depth.any()):
        try:
            cands = person_candidates(frame.depth, frame.intrinsics, frame.background,
                                      prior=None, skeleton=frame.tracker)
        except DepthPoseError:
            cands = None
    left = depth_panel(frame, cands)
    h, w = left.shape[:2]
    right = views_panel(frame, h)
    head = 40
    out = draw.canvas(h + head, w + right.shape[1])
    out[head:, :w] = left
    out[head:, w:] = right
    im = draw.to_pil(out)
    title = f"{frame.sequence} {frame.index:04d}"
    if frame.failed:
        draw.text(im, (6, 4), f"{title}  FAILED", colour=draw.FAIL, size=15)
        for k, line in enumerate(draw.wrap(frame.error, 110)[:1]):
            draw.text(im, (6, 22 + 14 * k), line, size=11)
        for k, line in enumerate(draw.wrap(frame.error, 60)[:4]):
            draw.text(im, (10, head + h // 2 - 30 + 16 * k), line, colour=(255, 255, 255),
                      size=13, bg=draw.FAIL)
    else:
        cf = frame.cleaned
        odd = frame.implausible
        draw.text(im, (6, 4), f"{title}  person kept: {int(cf.mask.sum())} px, score "
                  f"{cf.score:.2f}" + ("  IMPLAUSIBLE" if odd else ""),
                  colour=draw.DROPPED if odd else draw.TEXT, size=15)
        if odd or frame.notes:
            draw.text(im, (6, 22), (odd or frame.notes[0])[:120], size=11)
    # legend
    x = w + right.shape[1] - 330
    for name, col in (("kept", draw.KEPT), ("dropped", draw.DROPPED), ("floor", draw.FLOOR),
                      ("walls", draw.WALLS[0]), ("tracker", draw.TRACKER)):
        draw.text(im, (x, 4), name, colour=(0, 0, 0), size=11, bg=col)
        x += 12 + 7 * len(name)
    out = draw.from_pil(im)
    if frame.failed:
        draw.border(out, draw.FAIL, 4)
    elif frame.implausible:
        draw.border(out, draw.DROPPED, 4)
    return out


@dataclass(frozen=True)
class InspectReport:
    """What inspect_capture wrote: pictures (one per frame), the contact sheets, the
    failed frames as (sequence, index, reason), seconds per frame, and the used frames
    whose person is implausible (turntable frames: the reconstruction fuses them)."""

    pictures: tuple[Path, ...]
    sheets: tuple[Path, ...]
    failed: tuple[tuple[str, int, str], ...]
    seconds_per_frame: float
    implausible: tuple[tuple[str, int, str], ...] = ()


def inspect_capture(capture_dir: Path, out_dir: Path | None = None,
                    sequences=("turntable", "poses"), results_dir: Path | None = None,
                    progress: Progress | None = None) -> InspectReport:
    """Write OUT/<sequence>_XXXX.png per frame and OUT/contact_sheet_<sequence>.png
    (OUT: CAPTURE/inspect by default). results_dir: a fit of this capture (its fitted
    joints are the hint for pose frames without a tracker, as in the fit)."""
    capture = open_capture(Path(capture_dir), require_turntable=False, require_poses=False)
    if not capture.turntable and not capture.poses:
        raise DepthPoseError(f"{capture.root}: no depth frames in turntable/ or poses/; pass a "
                             "capture folder (CAPTURE_FORMAT.md)")
    out = Path(out_dir) if out_dir is not None else capture.root / "inspect"
    results = None
    if results_dir is not None:
        from .results import read_results
        results = read_results(results_dir)
    pictures, sheets, failed, implausible = [], [], [], []
    t0 = time.perf_counter()
    count = 0
    total = sum(len(getattr(capture, s)) for s in sequences)
    for seq in sequences:
        tiles, labels, bad = [], [], []
        for frame in clean_capture(capture, (seq,), results):
            if progress is not None and progress(count / max(total, 1),
                                                 f"inspecting {seq} frame {frame.index}"):
                break
            pic = frame_picture(frame)
            pictures.append(draw.save_png(pic, out / f"{seq}_{frame.index:04d}.png"))
            tiles.append(pic[40:, : frame.depth.shape[1]])
            odd = None if frame.failed else frame.implausible
            labels.append(f"{seq[:4]} {frame.index}" + (
                "" if frame.failed else f"  {frame.cleaned.score:.2f}") +
                ("  IMPLAUSIBLE" if odd else ""))
            bad.append(frame.failed)
            if odd:
                implausible.append((seq, frame.index, odd))
            if frame.failed:
                failed.append((seq, frame.index, frame.error))
            count += 1
        if tiles:
            nfail = sum(bad)
            sheet = draw.contact_sheet(tiles, labels, bad, title=f"{capture.root.name}: {seq}, "
                                       f"{len(tiles)} frames, {nfail} failed")
            sheets.append(draw.save_png(sheet, out / f"contact_sheet_{seq}.png", palette=True))
    return InspectReport(tuple(pictures), tuple(sheets), tuple(failed),
                         (time.perf_counter() - t0) / max(count, 1), tuple(implausible))
