"""Small raster drawing on numpy RGB images (H, W, 3) uint8, written with Pillow.

Everything here works inside Blender (Pillow ships with the extension; no matplotlib):
images are numpy arrays, points are splatted with vectorised indexing, lines, boxes
and text go through ``PIL.ImageDraw`` (a few dozen per picture, never per point).
Used by core.inspect and core.report; bpy-free.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import skeleton as sk

# colours (RGB) shared by every picture, so one legend reads them all
KEPT = (60, 200, 90)           # the person cleaning kept
DROPPED = (235, 140, 40)       # foreground cleaning dropped (other objects, outliers)
FLOOR = (70, 110, 230)         # the floor plane
WALLS = ((170, 80, 200), (60, 190, 200), (200, 190, 60), (200, 90, 120), (120, 160, 90),
         (150, 120, 230))      # wall planes, one colour each
TRACKER = (255, 60, 60)        # the tracker skeleton / the start pose
FITTED = (255, 255, 255)       # the fitted skeleton
TRUTH = (255, 215, 0)          # ground-truth joints
FAIL = (220, 30, 30)           # marks of a failed frame
BG = (24, 24, 28)              # picture background
TEXT = (235, 235, 235)


def font(size: int = 12):
    """A TrueType font of ``size`` px (Pillow's bundled one), or the bitmap default."""
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:                                   # Pillow < 10.1
        return ImageFont.load_default()


def canvas(h: int, w: int, colour=BG) -> np.ndarray:
    """(h, w, 3) uint8 image filled with ``colour``."""
    img = np.empty((h, w, 3), np.uint8)
    img[:] = colour
    return img


def depth_gray(depth: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """(H, W) m -> (H, W, 3) uint8: near bright, far dark, no reading black."""
    d = np.asarray(depth, dtype=np.float32)
    on = np.isfinite(d) & (d > 0)
    if not on.any():
        return np.zeros(d.shape + (3,), np.uint8)
    lo = float(np.percentile(d[on], 1)) if lo is None else lo
    hi = float(np.percentile(d[on], 99)) if hi is None else hi
    g = np.clip((hi - d) / max(hi - lo, 1e-6), 0, 1) * 190 + 40
    g = np.where(on, g, 0).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


def tint(img: np.ndarray, mask: np.ndarray, colour, alpha: float = 0.55) -> None:
    """Blend ``colour`` into img (H, W, 3) where mask (H, W) is True, in place."""
    if not mask.any():
        return
    c = np.asarray(colour, np.float32)
    img[mask] = ((1 - alpha) * img[mask].astype(np.float32) + alpha * c).astype(np.uint8)


def outline(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the mask's boundary pixels (4-neighbour)."""
    m = np.asarray(mask, bool)
    inner = m.copy()
    inner[1:] &= m[:-1]
    inner[:-1] &= m[1:]
    inner[:, 1:] &= m[:, :-1]
    inner[:, :-1] &= m[:, 1:]
    return m & ~inner


def splat(img: np.ndarray, uv: np.ndarray, colours, radius: int = 0,
          depth: np.ndarray | None = None) -> None:
    """Draw points uv (N, 2) pixel (u, v) into img in place, (2 radius + 1)^2 squares.

    colours: (3,) or (N, 3). depth (N,): nearest wins where points overlap (z-buffer by
    sorting), else later points win."""
    h, w = img.shape[:2]
    uv = np.asarray(uv, dtype=np.float64)
    if len(uv) == 0:
        return
    col = np.broadcast_to(np.asarray(colours, np.uint8), (len(uv), 3))
    u = np.round(uv[:, 0]).astype(np.int64)
    v = np.round(uv[:, 1]).astype(np.int64)
    order = np.arange(len(u)) if depth is None else np.argsort(-np.asarray(depth))  # far first
    for dv in range(-radius, radius + 1):
        for du in range(-radius, radius + 1):
            uu, vv = u[order] + du, v[order] + dv
            ok = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
            img[vv[ok], uu[ok]] = col[order][ok]


def shade(normals: np.ndarray, base, light=(0.3, -0.5, -0.8)) -> np.ndarray:
    """(N, 3) unit normals -> (N, 3) uint8 Lambert-shaded ``base`` colour."""
    lv = np.asarray(light, np.float64)
    lv = lv / np.linalg.norm(lv)
    lam = np.abs(np.asarray(normals) @ lv)
    k = 0.35 + 0.65 * lam
    return np.clip(k[:, None] * np.asarray(base, np.float64), 0, 255).astype(np.uint8)


def to_pil(img: np.ndarray):
    from PIL import Image

    return Image.fromarray(np.ascontiguousarray(img, dtype=np.uint8), "RGB")


def from_pil(im) -> np.ndarray:
    return np.asarray(im.convert("RGB")).copy()


def draw_skeleton(im, uv: np.ndarray, colour, width: int = 2, joint_radius: int = 2) -> None:
    """Bones and joints of an 18-joint skeleton at pixel positions uv (18, 2) (NaN =
    absent) onto a PIL image (ImageDraw)."""
    from PIL import ImageDraw

    d = ImageDraw.Draw(im)
    ok = np.isfinite(uv).all(axis=1)
    for j, p in enumerate(sk.PARENTS):
        if p >= 0 and ok[j] and ok[p]:
            d.line([tuple(uv[p]), tuple(uv[j])], fill=tuple(colour), width=width)
    for j in np.flatnonzero(ok):
        x, y = uv[j]
        d.ellipse([x - joint_radius, y - joint_radius, x + joint_radius, y + joint_radius],
                  fill=tuple(colour))


def text(im, xy, s: str, colour=TEXT, size: int = 12, bg=None) -> None:
    """Text at xy on a PIL image, on a filled box of colour ``bg`` if given."""
    from PIL import ImageDraw

    d = ImageDraw.Draw(im)
    f = font(size)
    if bg is not None:
        box = d.textbbox(xy, s, font=f)
        d.rectangle([box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1], fill=tuple(bg))
    d.text(xy, s, fill=tuple(colour), font=f)


def wrap(s: str, width: int) -> list[str]:
    """Words of s in lines of at most ``width`` characters."""
    lines, line = [], ""
    for word in s.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}" if line else word
    return lines + ([line] if line else [])


def border(img: np.ndarray, colour, width: int = 4) -> None:
    """A frame of ``width`` px around img, in place."""
    img[:width], img[-width:], img[:, :width], img[:, -width:] = colour, colour, colour, colour


def fit_into(img: np.ndarray, h: int, w: int) -> np.ndarray:
    """img scaled (aspect kept) and centred into an (h, w) canvas."""
    from PIL import Image

    ih, iw = img.shape[:2]
    s = min(h / ih, w / iw)
    nh, nw = max(1, int(round(ih * s))), max(1, int(round(iw * s)))
    small = np.asarray(to_pil(img).resize((nw, nh), Image.BILINEAR))
    out = canvas(h, w)
    y0, x0 = (h - nh) // 2, (w - nw) // 2
    out[y0:y0 + nh, x0:x0 + nw] = small
    return out


def contact_sheet(tiles: list[np.ndarray], labels: list[str], failed: list[bool],
                  columns: int = 6, tile_w: int = 220, title: str = "") -> np.ndarray:
    """One picture of every frame: tiles scaled to tile_w wide, a label under each,
    failed ones framed in red with "FAILED"."""
    if not tiles:
        img = canvas(60, 400)
        im = to_pil(img)
        text(im, (10, 20), f"{title}: no frames")
        return from_pil(im)
    ih, iw = tiles[0].shape[:2]
    tile_h = int(round(tile_w * ih / iw))
    cols = min(columns, len(tiles))
    rows = int(np.ceil(len(tiles) / cols))
    lab_h, top = 18, 30 if title else 4
    sheet = canvas(top + rows * (tile_h + lab_h + 6), cols * (tile_w + 6) + 6)
    for k, (t, lab, bad) in enumerate(zip(tiles, labels, failed)):
        r, c = divmod(k, cols)
        y, x = top + r * (tile_h + lab_h + 6), 6 + c * (tile_w + 6)
        tile = fit_into(t, tile_h, tile_w)
        if bad:
            border(tile, FAIL, 4)
        sheet[y:y + tile_h, x:x + tile_w] = tile
    im = to_pil(sheet)
    if title:
        text(im, (8, 7), title, size=15)
    for k, (lab, bad) in enumerate(zip(labels, failed)):
        r, c = divmod(k, cols)
        y, x = top + r * (tile_h + lab_h + 6), 6 + c * (tile_w + 6)
        text(im, (x + 2, y + tile_h + 2), ("FAILED  " if bad else "") + lab,
             colour=FAIL if bad else TEXT, size=12)
    return from_pil(im)


def save_png(img: np.ndarray, path: Path, palette: bool = False) -> Path:
    """Write img (H, W, 3) uint8 as PNG, making the folder. palette: 256 colours
    (a third of the size, for contact sheets and the README; 0.1 s). zlib level 3:
    Pillow's optimize costs 0.9 s on a 1360x464 picture for 20% less."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    im = to_pil(img)
    if palette:
        im = im.quantize(256)
    im.save(path, compress_level=3)
    return path


def bar_chart(groups: list[str], series: dict, title: str, ylabel: str,
              size=(720, 360), missing_label: str = "failed") -> np.ndarray:
    """Grouped bar chart with Pillow: groups (G,) names on x, series name -> (G,) values
    (NaN = missing, labelled ``missing_label``); colours in series order."""
    palette = [TRACKER, KEPT, FLOOR, DROPPED, TRUTH]
    w, h = size
    img = canvas(h, w, (250, 250, 250))
    im = to_pil(img)
    from PIL import ImageDraw

    d = ImageDraw.Draw(im)
    left, right, top, bottom = 60, 12, 34, 52
    vals = np.array([np.asarray(v, float) for v in series.values()]).reshape(len(series), -1)
    vmax = float(np.nanmax(vals)) if np.isfinite(vals).any() else 1.0
    vmax = _nice(vmax * 1.1)
    ph, pw = h - top - bottom, w - left - right
    d.line([(left, top), (left, top + ph), (left + pw, top + ph)], fill=(40, 40, 40))
    for t in np.linspace(0, vmax, 5):
        y = top + ph - ph * t / vmax
        d.line([(left - 4, y), (left + pw, y)], fill=(220, 220, 220))
        d.text((4, y - 7), f"{t:.3g}", fill=(40, 40, 40), font=font(11))
    ng, ns = len(groups), len(series)
    gw = pw / max(ng, 1)
    bw = max(2.0, 0.8 * gw / max(ns, 1))
    for g in range(ng):
        x0 = left + g * gw + 0.1 * gw
        for s in range(ns):
            v = vals[s, g]
            x = x0 + s * bw
            if np.isfinite(v):
                y = top + ph - ph * v / vmax
                d.rectangle([x, y, x + bw - 1, top + ph], fill=palette[s % len(palette)])
            else:
                d.text((x, top + ph - 14), "x", fill=FAIL, font=font(11))
        lab = groups[g]
        d.text((left + g * gw + 2, top + ph + 4), lab if ng <= 16 else lab[-3:],
               fill=(40, 40, 40), font=font(10))
    d.text((left, 8), title, fill=(0, 0, 0), font=font(14))
    d.text((4, top - 16), ylabel, fill=(40, 40, 40), font=font(11))
    x = left + 10
    for s, name in enumerate(series):
        d.rectangle([x, h - 18, x + 10, h - 8], fill=palette[s % len(palette)])
        d.text((x + 14, h - 20), name, fill=(0, 0, 0), font=font(11))
        x += 24 + 7 * len(name)
    if np.isnan(vals).any():
        d.text((x + 10, h - 20), f"x = {missing_label}", fill=FAIL, font=font(11))
    return from_pil(im)


def line_chart(curves: list[np.ndarray], labels: list[str], title: str, xlabel: str,
               ylabel: str, size=(720, 360), log: bool = False,
               xs: list[np.ndarray] | None = None) -> np.ndarray:
    """Line chart with Pillow: one polyline per curve, y at x = xs[k] (default 0, 1,
    ...), a dot at each point."""
    from PIL import ImageDraw

    w, h = size
    im = to_pil(canvas(h, w, (250, 250, 250)))
    d = ImageDraw.Draw(im)
    left, right, top, bottom = 64, 12, 34, 40
    ph, pw = h - top - bottom, w - left - right
    ys = [np.asarray(c, float) for c in curves if len(c)]
    if not ys:
        d.text((left, h // 2), "no per-iteration energies in results.json", fill=FAIL,
               font=font(13))
        d.text((left, 8), title, fill=(0, 0, 0), font=font(14))
        return from_pil(im)
    f = (lambda y: np.log10(np.maximum(y, 1e-12))) if log else (lambda y: y)
    allv = np.concatenate([f(y) for y in ys])
    lo, hi = float(allv.min()), float(allv.max())
    if hi - lo < 1e-9:
        hi = lo + 1.0
    xs = [np.arange(len(y)) for y in ys] if xs is None else [np.asarray(x, float) for x in xs]
    xmax = int(max(x.max() for x in xs)) or 1
    d.line([(left, top), (left, top + ph), (left + pw, top + ph)], fill=(40, 40, 40))
    for t in np.linspace(lo, hi, 5):
        y = top + ph - ph * (t - lo) / (hi - lo)
        d.line([(left - 4, y), (left + pw, y)], fill=(220, 220, 220))
        d.text((2, y - 7), f"{10 ** t:.2g}" if log else f"{t:.3g}", fill=(40, 40, 40),
               font=font(11))
    for x in range(xmax + 1):
        d.text((left + pw * x / xmax - 3, top + ph + 4), str(x), fill=(40, 40, 40), font=font(10))
    rng = np.random.default_rng(0)
    for k, (x, y) in enumerate(zip(xs, ys)):
        col = tuple(int(c) for c in rng.integers(30, 200, 3))
        pts = [(left + pw * i / xmax, top + ph - ph * (f(v) - lo) / (hi - lo))
               for i, v in zip(x, y)]
        if len(pts) > 1:
            d.line(pts, fill=col, width=2)
        for p in pts:
            d.ellipse([p[0] - 2, p[1] - 2, p[0] + 2, p[1] + 2], fill=col)
    d.text((left, 8), title, fill=(0, 0, 0), font=font(14))
    d.text((left + pw // 2 - 30, h - 18), xlabel, fill=(40, 40, 40), font=font(11))
    d.text((4, top - 16), ylabel, fill=(40, 40, 40), font=font(11))
    return from_pil(im)


def _nice(v: float) -> float:
    """A round number at or above v (1, 2, 2.5, 5 x 10^k)."""
    if not np.isfinite(v) or v <= 0:
        return 1.0
    e = 10 ** np.floor(np.log10(v))
    for m in (1, 2, 2.5, 5, 10):
        if m * e >= v:
            return float(m * e)
    return float(10 * e)
