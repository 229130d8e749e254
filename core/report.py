"""See what the fit did (``python -m depth_pose evaluate OUT [--truth TRUTH]``; the
Evaluate operator): OUT/report/ with

- report.md and report.csv in the paper's layout: rows the start pose (the tracker's
  skeleton, or whatever start the fit took) and the fitted pose, columns Pose1..PoseN,
  values the RMSE (mm) of the data points to the model, and the mean; with a truth
  folder (``synth``) also MPJPE, PCK at 5 and 10 cm and per-joint errors; iterations
  and seconds per frame; the model's checks (watertight, components, vertices) and,
  where a reconstruction.json is present, the turn's coverage;
- plots: RMSE per pose (start against fitted), joint error per joint (with truth), E
  per iteration for every frame;
- an overlay per frame: the depth image with the start and fitted skeletons, and the
  data points against the completed body from the camera and from the side;
- a contact sheet of every frame and summary.png, one page that report.md opens with.

Failed frames are listed, marked in red and counted, never left out. Plots are drawn
with matplotlib when it is importable (the dev environment) and with Pillow otherwise
(inside Blender, where matplotlib is absent); the report says which. Everything else
is Pillow on numpy images (core.draw). bpy-free.
"""
from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import draw
from . import skeleton as sk
from .errors import DepthPoseError
from .geometry import vertex_normals
from .progress import Progress
from .results import COMPLETED_DIR, MODEL_PLY, RESULTS_JSON, RIG_JSON, read_mesh_ply, read_results

REPORT_DIR = "report"
#: PCK thresholds (m): 5 and 10 cm, as the issue and common pose benchmarks use.
PCK_THRESHOLDS = (0.05, 0.10)
#: Colour scale of a data point's distance to the completed body: 0 (green) to this (red),
#: 3 cm: about twice the fitted RMSE of a good frame, so red means "not explained".
DISTANCE_SCALE = 0.03
#: Colour of data points drawn without a fitted body (a failed frame).
NO_BODY_DATA = (110, 160, 255)
ENERGY_KEY = "energies_m2"          # per-frame field of results.json (per-iteration E)


@dataclass(frozen=True)
class FrameRow:
    """One pose frame's numbers. Lengths in mm; None where not available."""

    frame: int
    label: str
    depth: str
    error: str | None
    rmse_start_mm: float | None
    rmse_fit_mm: float | None
    iterations: int | None
    seconds: float | None
    start: str | None = None
    mpjpe_start_mm: float | None = None
    mpjpe_fit_mm: float | None = None
    pck_fit: tuple = ()                          # fraction within each PCK threshold
    pck_start: tuple = ()
    joint_fit_mm: np.ndarray | None = None        # (18,)
    joint_start_mm: np.ndarray | None = None
    energies: tuple = ()                          # m^2 per iteration, if results.json has them

    @property
    def failed(self) -> bool:
        return self.error is not None


@dataclass(frozen=True)
class Evaluation:
    """Everything the report shows. rows: one FrameRow per results.json frame (failed
    ones included). model: watertight / components / vertices / faces of model.ply (or
    None). reconstruction: reconstruction.json's content or None. truth, capture: the
    folders used (or None). notes: what the user should know about the report."""

    out_dir: Path
    rows: tuple[FrameRow, ...]
    model: dict | None
    reconstruction: dict | None
    truth: Path | None
    capture: Path | None
    notes: tuple[str, ...] = ()

    @property
    def fitted(self) -> list[FrameRow]:
        return [r for r in self.rows if not r.failed]

    @property
    def failed(self) -> list[FrameRow]:
        return [r for r in self.rows if r.failed]

    def mean(self, name: str) -> float | None:
        vals = [getattr(r, name) for r in self.fitted if getattr(r, name) is not None]
        return float(np.mean(vals)) if vals else None


def _mm(v) -> float | None:
    return None if v is None or not math.isfinite(v) else 1000.0 * float(v)


def find_capture(out_dir: Path, capture: Path | None = None) -> Path | None:
    """The capture a results folder was fitted on: ``capture`` if given, else rig.json's
    "source" when it is a capture folder (it is the rig folder after ``fit --rig``)."""
    if capture is not None:
        capture = Path(capture)
        if not (capture / "poses").is_dir():
            raise DepthPoseError(f"{capture}: not a capture folder (no poses/); pass the folder "
                                 "the results were fitted on with --capture")
        return capture
    rig = Path(out_dir) / RIG_JSON
    if rig.is_file():
        try:
            src = json.loads(rig.read_text(encoding="utf-8")).get("source")
        except (OSError, ValueError):
            src = None
        if src and (Path(src) / "poses").is_dir():
            return Path(src)
    return None


def evaluate_results(out_dir: Path, truth_dir: Path | None = None,
                     capture_dir: Path | None = None) -> Evaluation:
    """Read OUT (results.json, model.ply, reconstruction.json) and, with a truth folder
    (``core.synth.read_truth``), compare the joints with the truth. Returns the numbers."""
    out_dir = Path(out_dir)
    results = read_results(out_dir)
    raw = json.loads((out_dir / RESULTS_JSON).read_text(encoding="utf-8"))
    energies = {int(f["frame"]): tuple(float(e) for e in f.get(ENERGY_KEY, ()))
                for f in raw.get("frames", [])}
    notes: list[str] = []
    capture = find_capture(out_dir, capture_dir)
    truth = None
    if truth_dir is not None:
        from .synth import read_truth
        truth = read_truth(truth_dir)
    elif capture is not None and (capture.with_name(capture.name + ".truth") / "truth.json").is_file():
        from .synth import read_truth
        truth = read_truth(capture)
        notes.append(f"ground truth found beside the capture: {truth.root}")
    rows = []
    for f in results.frames:
        start = next((n[len("started from the "):] for n in f.notes
                      if n.startswith("started from the ")), None)
        kw = {}
        if truth is not None and f.error is None and f.joints is not None:
            if 0 <= f.frame < len(truth.pose_joints):
                t = truth.pose_joints[f.frame]
                e_fit = np.linalg.norm(f.joints - t, axis=1)
                kw.update(mpjpe_fit_mm=1000 * float(np.nanmean(e_fit)), joint_fit_mm=1000 * e_fit,
                          pck_fit=tuple(float(np.nanmean(e_fit < th)) for th in PCK_THRESHOLDS))
                if f.init_joints is not None:
                    e0 = np.linalg.norm(f.init_joints - t, axis=1)
                    kw.update(mpjpe_start_mm=1000 * float(np.nanmean(e0)), joint_start_mm=1000 * e0,
                              pck_start=tuple(float(np.nanmean(e0 < th)) for th in PCK_THRESHOLDS))
            else:
                notes.append(f"pose frame {f.frame} has no truth entry")
        rows.append(FrameRow(frame=f.frame, label=f"Pose{f.frame + 1}", depth=f.depth,
                             error=f.error, rmse_start_mm=_mm(f.rmse_init_m),
                             rmse_fit_mm=_mm(f.rmse_m), iterations=f.iterations,
                             seconds=f.seconds, start=start,
                             energies=energies.get(f.frame, ()), **kw))
    if rows and not any(r.energies for r in rows):
        notes.append(f"results.json holds no per-iteration energies (\"{ENERGY_KEY}\"): the "
                     "convergence plot shows the start and the final E of each frame only")
    model = None
    if (out_dir / MODEL_PLY).is_file():
        from .geometry import mesh_checks
        v, fc = read_mesh_ply(out_dir / MODEL_PLY)
        model = dict(mesh_checks(v, fc), vertices=len(v), faces=len(fc))
    else:
        notes.append(f"{out_dir / MODEL_PLY}: not found, the model's checks are left out")
    recon = None
    for cand in (out_dir / "reconstruction.json",
                 *(() if capture is None else (capture / "reconstruction.json",))):
        if cand.is_file():
            recon = json.loads(cand.read_text(encoding="utf-8"))
            break
    if recon is None:
        notes.append("no reconstruction.json beside the results: turn coverage not reported "
                     "(`reconstruct CAPTURE --out DIR` writes it)")
    if capture is None:
        notes.append("the capture was not found (rig.json names none; pass --capture): no "
                     "depth images and data points in the overlays")
    return Evaluation(out_dir=out_dir, rows=tuple(rows), model=model, reconstruction=recon,
                      truth=None if truth is None else truth.root, capture=capture,
                      notes=tuple(notes))


# ----------------------------------------------------------------------------------
# tables

def _fmt(v, nd=1) -> str:
    return "" if v is None else f"{v:.{nd}f}"


def table_rows(ev: Evaluation) -> list[tuple[str, list, float | None]]:
    """The paper's table: (row name, per-pose values (None = failed), mean over fitted)."""
    starts = {r.start for r in ev.rows if r.start}
    start = "Start" + (f" ({starts.pop()})" if len(starts) == 1 else "")
    out = [(f"{start}: RMSE mm", [r.rmse_start_mm for r in ev.rows], ev.mean("rmse_start_mm")),
           ("Fitted: RMSE mm", [r.rmse_fit_mm for r in ev.rows], ev.mean("rmse_fit_mm"))]
    if ev.truth is not None:
        out += [(f"{start}: MPJPE mm", [r.mpjpe_start_mm for r in ev.rows],
                 ev.mean("mpjpe_start_mm")),
                ("Fitted: MPJPE mm", [r.mpjpe_fit_mm for r in ev.rows], ev.mean("mpjpe_fit_mm"))]
        for k, th in enumerate(PCK_THRESHOLDS):
            vals = [100 * r.pck_fit[k] if r.pck_fit else None for r in ev.rows]
            ok = [v for v in vals if v is not None]
            out.append((f"Fitted: PCK@{100 * th:.0f}cm %", vals,
                        float(np.mean(ok)) if ok else None))
    out += [("Iterations", [None if r.failed else r.iterations for r in ev.rows],
             ev.mean("iterations")),
            ("Seconds per frame", [r.seconds for r in ev.rows],
             float(np.mean([r.seconds for r in ev.rows if r.seconds is not None]))
             if any(r.seconds is not None for r in ev.rows) else None)]
    return out


def write_csv(ev: Evaluation, path: Path) -> Path:
    """report.csv: the table (rows x Pose1..PoseN, Mean) at 0.001 precision, a "status"
    row (ok / failed), then the per-joint errors when there is truth."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["row"] + [r.label for r in ev.rows] + ["Mean"])
    w.writerow(["status"] + ["failed" if r.failed else "ok" for r in ev.rows] +
               [f"{len(ev.fitted)} of {len(ev.rows)} fitted"])
    for name, vals, mean in table_rows(ev):
        w.writerow([name] + [_fmt(v, 3) for v in vals] + [_fmt(mean, 3)])
    if ev.truth is not None and ev.fitted:
        w.writerow([])
        w.writerow(["joint", "start mean error mm", "fitted mean error mm"])
        js, jf = _joint_means(ev)
        for j, name in enumerate(sk.JOINT_NAMES):
            w.writerow([name, _fmt(js[j], 3), _fmt(jf[j], 3)])
    Path(path).write_text(buf.getvalue(), encoding="utf-8")
    return Path(path)


def _joint_means(ev: Evaluation) -> tuple[np.ndarray, np.ndarray]:
    """(18,) mean per-joint error (mm) of the start and the fit over the fitted frames."""
    fs = [r.joint_fit_mm for r in ev.fitted if r.joint_fit_mm is not None]
    ss = [r.joint_start_mm for r in ev.fitted if r.joint_start_mm is not None]
    nan = np.full(sk.NUM_JOINTS, np.nan)
    return (np.nanmean(ss, axis=0) if ss else nan, np.nanmean(fs, axis=0) if fs else nan)


def markdown(ev: Evaluation, pictures: dict, plot_engine: str) -> str:
    """report.md's text: summary picture first, the table, the failed frames, model
    checks, per-joint errors, the pictures, the notes."""
    L = [f"# Depth Pose report: {ev.out_dir.name}", ""]
    if "summary" in pictures:
        L += [f"![summary]({pictures['summary']})", ""]
    n, nf = len(ev.rows), len(ev.failed)
    L += [f"{n} pose frames, {n - nf} fitted, **{nf} failed**." if nf else
          f"{n} pose frames, all fitted.", ""]
    rows = table_rows(ev)
    L.append("| | " + " | ".join(r.label + (" (failed)" if r.failed else "") for r in ev.rows)
             + " | Mean |")
    L.append("|---" * (len(ev.rows) + 2) + "|")
    for name, vals, mean in rows:
        nd = 0 if name == "Iterations" else 2 if name.startswith("Seconds") else 1
        L.append(f"| {name} | " + " | ".join("failed" if r.failed and v is None else _fmt(v, nd)
                                            for r, v in zip(ev.rows, vals))
                 + f" | {_fmt(mean, max(nd, 1))} |")
    L += ["", "RMSE: root mean square distance of the frame's data points to the model "
          "(results.json `rmse_init_m`, `rmse_m`); means over the fitted frames."]
    if ev.truth is not None:
        L.append(f"MPJPE and PCK against the ground truth in `{ev.truth}`.")
    if ev.failed:
        L += ["", "## Failed frames", ""]
        L += [f"- **{r.label}** (`{r.depth}`): {r.error}" for r in ev.failed]
    L += ["", "## Model", ""]
    if ev.model is not None:
        m = ev.model
        L.append(f"- model.ply: {m['vertices']} vertices, {m['faces']} faces, "
                 f"{m['components']} component(s), "
                 f"{'watertight' if m['watertight'] else '**not watertight**'}")
    if ev.reconstruction is not None:
        r = ev.reconstruction
        L.append(f"- turntable: turn covered {r.get('turn_deg', '?')} degrees, "
                 f"{r.get('frames_registered', '?')} of {r.get('frames_total', '?')} frames "
                 f"registered, loop closed: {r.get('loop_closed', '?')}")
    if ev.truth is not None and ev.fitted:
        js, jf = _joint_means(ev)
        L += ["", "## Joint error (mm, mean over fitted frames)", "",
              "| Joint | Start | Fitted |", "|---|---|---|"]
        L += [f"| {name} | {_fmt(js[j])} | {_fmt(jf[j])} |" for j, name in enumerate(sk.JOINT_NAMES)]
    L += ["", "## Pictures", ""]
    for key, title in (("rmse", "RMSE per pose"), ("joints", "Joint error per joint"),
                       ("energy", "E per iteration"), ("sheet", "All frames")):
        if key in pictures:
            L += [f"### {title}", "", f"![{title}]({pictures[key]})", ""]
    if pictures.get("overlays"):
        L += ["### Per frame", ""]
        L += [f"- [{Path(p).stem}]({p})" for p in pictures["overlays"]]
        L.append("")
    L += ["## How this was made", "",
          f"Plots: {plot_engine}. Overlays, contact sheet and summary: Pillow drawing on numpy "
          "images (core/draw.py), the same inside Blender.", ""]
    if ev.notes:
        L += ["Notes:", ""] + [f"- {s}" for s in ev.notes] + [""]
    return "\n".join(L)


# ----------------------------------------------------------------------------------
# plots

def _matplotlib():
    try:
        import matplotlib
        matplotlib.use("Agg", force=True)
        import matplotlib.pyplot as plt
        return plt
    except Exception:                       # absent (Blender) or broken: Pillow plots
        return None


def _mpl_png(fig, plt, px_w: int, px_h: int) -> np.ndarray:
    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    buf.seek(0)
    im = Image.open(buf).convert("RGB")
    if im.size != (px_w, px_h):
        im = im.resize((px_w, px_h), Image.BILINEAR)
    return np.asarray(im).copy()


def plot_rmse(ev: Evaluation, plt=None, size=(720, 360)) -> np.ndarray:
    """RMSE per pose, start against fitted (mm); failed poses marked."""
    labels = [r.label for r in ev.rows]
    start = [np.nan if r.rmse_start_mm is None else r.rmse_start_mm for r in ev.rows]
    fit = [np.nan if r.rmse_fit_mm is None else r.rmse_fit_mm for r in ev.rows]
    title = "RMSE per pose (data points to model)"
    if plt is None:
        return draw.bar_chart(labels, {"start": start, "fitted": fit}, title, "mm", size)
    fig, ax = _mpl_bars(plt, labels, start, fit, title, size,
                        rotation=45 if len(labels) > 10 else 0, fontsize=8)
    for k, r in enumerate(ev.rows):
        if r.failed:
            ax.axvspan(k - 0.5, k + 0.5, color=np.array(draw.FAIL) / 255, alpha=0.15)
            ax.text(k, 0, "failed", rotation=90, ha="center", va="bottom", color="darkred")
    fig.tight_layout()
    return _mpl_png(fig, plt, *size)


def _mpl_bars(plt, labels, start, fit, title, size, rotation, fontsize):
    """A matplotlib figure of start against fitted bars (mm) per label: (fig, ax)."""
    fig, ax = plt.subplots(figsize=(size[0] / 100, size[1] / 100))
    x = np.arange(len(labels))
    ax.bar(x - 0.2, start, 0.4, label="start", color=np.array(draw.TRACKER) / 255)
    ax.bar(x + 0.2, fit, 0.4, label="fitted", color=np.array(draw.KEPT) / 255)
    ax.set_xticks(x, labels, rotation=rotation, fontsize=fontsize)
    ax.set_ylabel("mm")
    ax.set_title(title)
    ax.legend()
    return fig, ax


def plot_joints(ev: Evaluation, plt=None, size=(720, 360)) -> np.ndarray:
    """Mean error per joint (mm), start against fitted."""
    js, jf = _joint_means(ev)
    names = [n.replace("Left", "L").replace("Right", "R").replace("Shoulder", "Sh")
             .replace("Center", "C") for n in sk.JOINT_NAMES]
    title = "Joint error per joint (mean over fitted frames)"
    if plt is None:
        return draw.bar_chart(names, {"start": js, "fitted": jf}, title, "mm", size)
    fig, _ = _mpl_bars(plt, names, js, jf, title, size, rotation=60, fontsize=7)
    fig.tight_layout()
    return _mpl_png(fig, plt, *size)


def energy_curves(ev: Evaluation) -> tuple[list[np.ndarray], list[np.ndarray], bool]:
    """Per fitted frame: (x iterations, E m^2) and whether they are per-iteration (True)
    or only the start and final E at iterations 0 and N (False)."""
    xs, ys, full = [], [], any(r.energies for r in ev.fitted)
    for r in ev.fitted:
        if r.energies:
            ys.append(np.asarray(r.energies))
            xs.append(np.arange(len(r.energies)))
        elif r.rmse_start_mm is not None and r.rmse_fit_mm is not None:
            ys.append((np.array([r.rmse_start_mm, r.rmse_fit_mm]) / 1000) ** 2)
            xs.append(np.array([0, r.iterations or 1]))
    return xs, ys, full


def plot_energy(ev: Evaluation, plt=None, size=(720, 360)) -> np.ndarray:
    """E (m^2, log scale) per iteration for every fitted frame."""
    xs, ys, full = energy_curves(ev)
    title = "E per iteration, every frame" if full else \
        "E at start and end of every frame (no per-iteration energies in results.json)"
    if plt is None:
        return draw.line_chart(ys, [], title, "iteration", "E m^2", size, log=True, xs=xs)
    fig, ax = plt.subplots(figsize=(size[0] / 100, size[1] / 100))
    for x, y, r in zip(xs, ys, ev.fitted):
        ax.plot(x, y, marker="o", ms=3, lw=1, label=r.label if len(xs) <= 12 else None,
                ls="-" if full else "--")
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("E (m$^2$)")
    ax.set_title(title, fontsize=10)
    if len(xs) <= 12 and xs:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return _mpl_png(fig, plt, *size)


# ----------------------------------------------------------------------------------
# overlays

def _distance_colours(d: np.ndarray) -> np.ndarray:
    """(N,) m -> (N, 3) uint8, green at 0 through yellow to red at DISTANCE_SCALE."""
    t = np.clip(np.asarray(d) / DISTANCE_SCALE, 0, 1)
    r = np.clip(2 * t, 0, 1) * 255
    g = np.clip(2 - 2 * t, 0, 1) * 220
    return np.column_stack([r, g, np.full_like(r, 40)]).astype(np.uint8)


def body_views(vertices: np.ndarray | None, faces: np.ndarray | None, data: np.ndarray | None,
               intrinsics, up: np.ndarray, size: int = 300) -> np.ndarray:
    """(size, 2 size, 3): the completed body (shaded grey) and the data points coloured
    by their distance to it, from the camera (perspective, cropped) and from the side
    (orthographic, looking along the camera's x)."""
    from scipy.spatial import cKDTree

    out = draw.canvas(size, 2 * size)
    have_body = vertices is not None and len(vertices) > 0
    pts = [p for p in (vertices if have_body else None, data) if p is not None and len(p)]
    if not pts:
        return out
    allp = np.concatenate(pts)
    dcol = None
    if data is not None and len(data):
        if have_body:
            dcol = _distance_colours(cKDTree(vertices).query(data)[0])
        else:                                   # nothing to measure against: one colour
            dcol = np.tile(np.array(NO_BODY_DATA, np.uint8), (len(data), 1))
    up = np.asarray(up, float) / np.linalg.norm(up)
    side_axis = np.array([0.0, 0.0, 1.0]) - up[2] * up          # away from the camera
    side_axis /= np.linalg.norm(side_axis)
    centre = np.median(allp, axis=0)
    ext = np.percentile(allp @ up, [0.5, 99.5])
    span = max(float(ext[1] - ext[0]) * 1.15, 0.6)
    s = size / span
    mid = (ext[0] + ext[1]) / 2
    for view, panel in ((0, out[:, :size]), (1, out[:, size:])):
        if view == 0:                                    # camera: perspective, re-centred
            def proj(p):
                uv = intrinsics.project(p)
                c = intrinsics.project(centre[None])[0]
                zc = centre[2]
                k = s * zc / intrinsics.fx
                y0 = intrinsics.project((centre + (mid - centre @ up) * up)[None])[0, 1]
                return np.column_stack([(uv[:, 0] - c[0]) * k + size / 2,
                                        (uv[:, 1] - y0) * k + size / 2]), p[:, 2]
        else:                                            # side: depth to the right
            def proj(p):
                h = p @ up
                a = (p - centre) @ side_axis
                return np.column_stack([a * s + size / 2, size / 2 - (h - mid) * s]), \
                    (p - centre) @ np.cross(up, side_axis)
        if have_body:
            uv, z = proj(vertices)
            n = vertex_normals(vertices, faces) if faces is not None and len(faces) else \
                np.tile(up, (len(vertices), 1))
            light = -np.array([0.2, 0.3, 1.0]) if view == 0 else -np.cross(up, side_axis)
            draw.splat(panel, uv, draw.shade(n, (200, 200, 205), light), radius=1, depth=z)
        if dcol is not None:
            uv, _ = proj(data)
            draw.splat(panel, uv, dcol, radius=0)
    im = draw.to_pil(out)
    draw.text(im, (4, 2), "from the camera", size=12)
    draw.text(im, (size + 4, 2), "from the side (camera at left)", size=12)
    if dcol is not None:
        draw.text(im, (4, size - 16), f"data: green on the body, red {DISTANCE_SCALE * 100:.0f}"
                  " cm off" if have_body else "data points (blue): no fitted body", size=11)
    from PIL import ImageDraw
    ImageDraw.Draw(im).line([(size, 0), (size, size)], fill=(90, 90, 90))
    return draw.from_pil(im)


def _skeleton_up(joints: np.ndarray | None) -> np.ndarray:
    from .skeleton import skeleton_up
    u = skeleton_up(joints) if joints is not None else None
    return np.array([0.0, -1.0, 0.0]) if u is None else u


def overlay_picture(row: FrameRow, depth: np.ndarray | None, intrinsics, joints, init_joints,
                    truth_joints, vertices, faces, data, size: int = 300) -> np.ndarray:
    """One frame's overlay: header; the depth image (or a blank) with the start (red),
    fitted (white) and true (yellow) skeletons; the body views. Failed: red frame and
    the reason."""
    from .inspect import _project

    if depth is not None:
        left = draw.depth_gray(depth)
    else:
        left = draw.canvas(intrinsics.height, intrinsics.width, (40, 40, 40))
    im = draw.to_pil(left)
    for j, col in ((truth_joints, draw.TRUTH), (init_joints, draw.TRACKER), (joints, draw.FITTED)):
        if j is not None:
            draw.draw_skeleton(im, _project(j, intrinsics), col)
    left = draw.fit_into(draw.from_pil(im), size, int(round(size * left.shape[1] / left.shape[0])))
    up = _skeleton_up(joints if joints is not None else init_joints)
    right = body_views(vertices, faces, data, intrinsics, up, size)
    head = 36
    out = draw.canvas(size + head, left.shape[1] + right.shape[1])
    out[head:, : left.shape[1]] = left
    out[head:, left.shape[1]:] = right
    im = draw.to_pil(out)
    if row.failed:
        draw.text(im, (6, 3), f"{row.label} (frame {row.frame})  FAILED", colour=draw.FAIL, size=15)
        draw.text(im, (6, 20), (row.error or "")[:150], size=11)
        for k, line in enumerate(draw.wrap(row.error or "", 50)[:4]):
            draw.text(im, (10, head + size // 2 - 30 + 16 * k), line, colour=(255, 255, 255),
                      size=12, bg=draw.FAIL)
    else:
        s = f"{row.label} (frame {row.frame})  RMSE {row.rmse_start_mm:.1f} -> " \
            f"{row.rmse_fit_mm:.1f} mm, {row.iterations} it"
        if row.mpjpe_fit_mm is not None:
            s += f", MPJPE {row.mpjpe_start_mm:.0f} -> {row.mpjpe_fit_mm:.0f} mm"
        draw.text(im, (6, 3), s, size=15)
    x = 6
    for name, col in (("start", draw.TRACKER), ("fitted", draw.FITTED), ("truth", draw.TRUTH)):
        if name == "truth" and truth_joints is None:
            continue
        draw.text(im, (x, 21 if not row.failed else 3000), name, colour=(0, 0, 0), size=11, bg=col)
        x += 14 + 7 * len(name)
    out = draw.from_pil(im)
    if row.failed:
        draw.border(out, draw.FAIL, 4)
    return out


def summary_picture(ev: Evaluation, rmse_plot: np.ndarray, overlay: np.ndarray | None,
                    sheet: np.ndarray | None, plot_engine: str, width: int = 1200) -> np.ndarray:
    """One page: title and key numbers, failed frames, the RMSE plot, one overlay (the
    worst fitted frame) and the contact sheet."""
    lines = [f"{len(ev.rows)} pose frames, {len(ev.fitted)} fitted, {len(ev.failed)} failed"]
    f = ev.mean("rmse_fit_mm")
    s0 = ev.mean("rmse_start_mm")
    if f is not None:
        lines.append(f"RMSE start {s0:.1f} mm -> fitted {f:.1f} mm (mean)")
    if ev.truth is not None and ev.mean("mpjpe_fit_mm") is not None:
        pck = [100 * np.mean([r.pck_fit[k] for r in ev.fitted if r.pck_fit])
               for k in range(len(PCK_THRESHOLDS))]
        lines.append(f"MPJPE start {ev.mean('mpjpe_start_mm'):.1f} mm -> fitted "
                     f"{ev.mean('mpjpe_fit_mm'):.1f} mm; PCK@5cm {pck[0]:.0f}%, "
                     f"PCK@10cm {pck[1]:.0f}%")
    if ev.model is not None:
        m = ev.model
        lines.append(f"model: {m['vertices']} vertices, {m['components']} component(s), "
                     f"{'watertight' if m['watertight'] else 'NOT watertight'}")
    fails = [f"FAILED {r.label}: {r.error}" for r in ev.failed]
    head_h = 40 + 20 * len(lines) + 16 * min(len(fails), 6) + 10
    blocks = [rmse_plot]
    if overlay is not None:
        blocks.append(overlay)
    if sheet is not None:
        blocks.append(sheet)
    scaled = [draw.fit_into(b, int(round(b.shape[0] * min(1.0, width / b.shape[1]))), width)
              for b in blocks]
    page = draw.canvas(head_h + sum(b.shape[0] + 8 for b in scaled), width)
    y = head_h
    for b in scaled:
        page[y:y + b.shape[0]] = b
        y += b.shape[0] + 8
    im = draw.to_pil(page)
    draw.text(im, (10, 8), f"Depth Pose report: {ev.out_dir.name}", size=20)
    for k, line in enumerate(lines):
        draw.text(im, (10, 40 + 20 * k), line, size=15)
    for k, line in enumerate(fails[:6]):
        draw.text(im, (10, 40 + 20 * len(lines) + 16 * k), line[:160], colour=draw.FAIL, size=12)
    out = draw.from_pil(im)
    if ev.failed:
        draw.border(out, draw.FAIL, 3)
    return out


# ----------------------------------------------------------------------------------
# the whole report

@dataclass(frozen=True)
class ReportFiles:
    """What write_report wrote (paths), the evaluation and how plots were made."""

    root: Path
    markdown: Path
    csv: Path
    pictures: dict
    evaluation: Evaluation
    plot_engine: str
    notes: tuple[str, ...] = field(default_factory=tuple)


def write_report(out_dir: Path, truth_dir: Path | None = None, capture_dir: Path | None = None,
                 report_dir: Path | None = None, plots: str = "auto", overlays: bool = True,
                 progress: Progress | None = None) -> ReportFiles:
    """Evaluate OUT and write OUT/report/ (or report_dir): report.md, report.csv,
    rmse_per_pose.png, joint_error.png (with truth), energy.png, frames/pose_XXXX.png,
    contact_sheet.png, summary.png. plots: "auto" (matplotlib if importable, else
    Pillow), "pillow" or "matplotlib" (an error if absent)."""
    ev = evaluate_results(out_dir, truth_dir, capture_dir)
    root = Path(report_dir) if report_dir is not None else Path(out_dir) / REPORT_DIR
    root.mkdir(parents=True, exist_ok=True)
    plt = None
    if plots in ("auto", "matplotlib"):
        plt = _matplotlib()
        if plt is None and plots == "matplotlib":
            raise DepthPoseError("matplotlib is not installed: pip install matplotlib, or "
                                 "use --plots pillow")
    if plt is not None:
        import matplotlib
        engine = f"matplotlib {matplotlib.__version__}"
    else:
        engine = "Pillow drawing (core/draw.py)" + (
            ", matplotlib is not installed here" if plots == "auto" else "")
    pictures: dict = {}
    rmse = plot_rmse(ev, plt)
    pictures["rmse"] = draw.save_png(rmse, root / "rmse_per_pose.png").name
    if ev.truth is not None and ev.fitted:
        pictures["joints"] = draw.save_png(plot_joints(ev, plt), root / "joint_error.png").name
    pictures["energy"] = draw.save_png(plot_energy(ev, plt), root / "energy.png").name
    tiles, worst = [], None
    if overlays and ev.rows:
        tiles, worst = _overlays(ev, root, pictures, progress)
    sheet = None
    if tiles:
        sheet = draw.contact_sheet([t for t, _ in tiles], [r.label + (
            "" if r.failed else f" {r.rmse_fit_mm:.1f} mm") for _, r in tiles],
            [r.failed for _, r in tiles], columns=4, tile_w=300,
            title=f"{len(tiles)} frames, {len(ev.failed)} failed")
        pictures["sheet"] = draw.save_png(sheet, root / "contact_sheet.png", palette=True).name
    summary = summary_picture(ev, rmse, worst, sheet, engine)
    pictures["summary"] = draw.save_png(summary, root / "summary.png", palette=True).name
    md = root / "report.md"
    md.write_text(markdown(ev, pictures, engine), encoding="utf-8")
    c = write_csv(ev, root / "report.csv")
    return ReportFiles(root, md, c, pictures, ev, engine, ev.notes)


def _overlays(ev: Evaluation, root: Path, pictures: dict, progress) -> tuple[list, np.ndarray]:
    """Write frames/pose_XXXX.png for every results frame; return (tile, row) pairs for
    the contact sheet and the overlay of the worst fitted frame (or the first)."""
    from .capture import KINECT_V2, open_capture
    from .inspect import clean_capture

    results = read_results(ev.out_dir)
    by_frame = {f.frame: f for f in results.frames}
    cleaned = {}
    intr = KINECT_V2
    if ev.capture is not None:
        capture = open_capture(ev.capture, require_turntable=False)
        intr = capture.intrinsics
        for fr in clean_capture(capture, ("poses",), results):
            cleaned[fr.index] = fr
    truth = None
    if ev.truth is not None:
        from .synth import read_truth
        truth = read_truth(ev.truth)
    faces = None
    if (ev.out_dir / MODEL_PLY).is_file():
        faces = read_mesh_ply(ev.out_dir / MODEL_PLY)[1]
    tiles, paths = [], []
    worst, worst_rmse = None, -1.0
    for k, row in enumerate(ev.rows):
        if progress is not None and progress(k / len(ev.rows), f"overlay of {row.label}"):
            break
        f = by_frame[row.frame]
        fr = cleaned.get(row.frame)
        depth = fr.depth if fr is not None else None
        data = fr.cleaned.points if fr is not None and fr.cleaned is not None else None
        verts = None
        ply = ev.out_dir / COMPLETED_DIR / f"frame_{row.frame:04d}.ply"
        if ply.is_file() and not row.failed:
            verts, fcs = read_mesh_ply(ply)
            faces = fcs
        tj = truth.pose_joints[row.frame] if truth is not None and \
            0 <= row.frame < len(truth.pose_joints) else None
        pic = overlay_picture(row, depth, intr, f.joints, f.init_joints, tj, verts,
                              faces if verts is not None else None, data)
        p = draw.save_png(pic, root / "frames" / f"pose_{row.frame:04d}.png")
        paths.append(f"frames/{p.name}")
        tiles.append((pic, row))
        if not row.failed and row.rmse_fit_mm is not None and row.rmse_fit_mm > worst_rmse:
            worst, worst_rmse = pic, row.rmse_fit_mm
    pictures["overlays"] = paths
    if worst is None and tiles:
        worst = tiles[0][0]
    return tiles, worst
