"""Pure drawing: plain arrays in, pixels out (a ``ti.GUI`` canvas or a PNG).

``bounds_of``, ``fit_view``, ``world_to_pixel``, ``bond_lines``, ``grain_loads``,
``magnified``, ``colormap``, ``info_line``, ``draw_frame``, ``render_png`` take arrays and need
no simulation. The
observers that read a running batch and hand one system to this layer (the
PNG frame writer, the live window) are in :mod:`taigran.observers.frames`.
PNGs are written with ``ti.GUI(show_gui=False)``, which needs neither a display
nor extra packages.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .engine.systems import LEFT_END, NOT_END, RIGHT_END
from .model import A, E, I
from .physics.pair import contact_distance, minimum_image, touching

# Colours (0xRRGGBB).
BACKGROUND = 0xFFFFFF
TEXT = 0x202020
TYPE_COLORS = {A: 0x5B8FC9, E: 0x9A9A9A, I: 0xEE8433}
TYPE_LABELS = {A: "A adhesive", E: "E end", I: "I interstitial"}
UNKNOWN_COLOR = 0xCC00CC
END_RING = 0x202020
END_LINE = 0xB8B8B8
TENSION = 0xD62728
COMPRESSION = 0x1F2A7A
ORIENTATION = 0x202020  # a turning grain's radius line
WALL = 0x404040  # a flat wall (physics.wall)

DEFAULT_SIZE = (800, 450)
CHAR_WIDTH = 0.45  # width of a character of ti.GUI's font, in units of the font size (measured: 0.38-0.44)
# ti.GUI (Taichi 1.7) rasterises text into a heap buffer starting at row int(ascent*s) - ceil(yMax*s); for
# Go-Regular (ascent 1935, yMax 1604 of 2367 units) that row is -1 near s = 6 and s = 4.5-4.9, and the glyph
# is written before the buffer: heap corruption, later an abort. From s >= 7.16 the row is >= 0 for every
# ASCII glyph (tests/test_render.py checks this against the font file). Hence no text below MIN_FONT.
MIN_FONT = 7.5

# A viridis-like colour map (dark blue, low -> yellow, high): matplotlib's viridis at nine stops,
# interpolated linearly in RGB; enough for a grain's fill, and no import of matplotlib per frame.
COLORMAP_STOPS = np.array(
    [
        (0x44, 0x01, 0x54),
        (0x48, 0x28, 0x78),
        (0x3E, 0x4A, 0x89),
        (0x31, 0x68, 0x8E),
        (0x26, 0x82, 0x8E),
        (0x1F, 0x9E, 0x89),
        (0x35, 0xB7, 0x79),
        (0x6D, 0xCD, 0x59),
        (0xFD, 0xE7, 0x25),
    ],
    dtype=float,
)
COLOR_BAR_STEPS = 24  # segments of the colour bar in the legend


# ------------------------------------------------------------ world -> pixel
@dataclass(frozen=True)
class View:
    """World-to-pixel map with one scale for x and y, so discs stay round.

    ``px = x0 + scale * x`` (columns from the left), ``py = y0 - scale * y``
    (rows from the top, as Pillow and NumPy index an image).
    """

    scale: float  # pixels per world length unit
    x0: float
    y0: float
    width: int
    height: int


def bounds_of(positions: np.ndarray, diameters: np.ndarray | float) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of the discs, edges included."""
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    r = 0.5 * np.broadcast_to(np.asarray(diameters, dtype=float), (len(p),))
    return (
        float(np.min(p[:, 0] - r)),
        float(np.min(p[:, 1] - r)),
        float(np.max(p[:, 0] + r)),
        float(np.max(p[:, 1] + r)),
    )


def union_bounds(a, b):
    if a is None:
        return b
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def layout(size: tuple[int, int]) -> dict:
    """Pixel sizes of the frame's parts: margin, font, the text band on top, the legend band below."""
    w, h = size
    font = float(np.clip(round(min(h / 26, w / 50)), 8, 18))
    band = int(round(font * 1.6))
    margin = int(max(4, round(0.03 * min(w, h))))
    return {"margin": margin, "font": font, "top": band, "bottom": band}


def fit_view(bounds: tuple[float, float, float, float], size: tuple[int, int]) -> View:
    """The largest isotropic map that puts ``bounds`` inside the drawing box, centred.

    The drawing box is the frame less a margin on every side, the info line on
    top and the legend below, so any lattice (tiny, huge, long and thin) stays
    whole in view.
    """
    w, h = int(size[0]), int(size[1])
    lay = layout((w, h))
    m = lay["margin"]
    box_x0, box_x1 = m, w - m
    box_y0, box_y1 = lay["top"] + m, h - lay["bottom"] - m  # rows from the top
    box_w, box_h = max(box_x1 - box_x0, 1), max(box_y1 - box_y0, 1)
    xmin, ymin, xmax, ymax = bounds
    ww, wh = max(xmax - xmin, 1e-12), max(ymax - ymin, 1e-12)
    scale = min(box_w / ww, box_h / wh)
    cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    bx, by = 0.5 * (box_x0 + box_x1), 0.5 * (box_y0 + box_y1)
    return View(scale=scale, x0=bx - scale * cx, y0=by + scale * cy, width=w, height=h)


def world_to_pixel(points: np.ndarray, view: View) -> np.ndarray:
    """World points (N, 2) to pixel coordinates (N, 2): column from the left, row from the top."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    return np.stack([view.x0 + view.scale * p[:, 0], view.y0 - view.scale * p[:, 1]], axis=1)


def _to_gui(px: np.ndarray, view: View) -> np.ndarray:
    """Pixel coordinates to ti.GUI's normalised ones (origin bottom left)."""
    return np.stack([px[:, 0] / view.width, 1.0 - px[:, 1] / view.height], axis=1)


# ------------------------------------------------------------------- physics
def bond_lines(
    positions: np.ndarray,
    diameters: np.ndarray,
    pairs: np.ndarray,
    pair_force: np.ndarray,
    near: float = 1.2,
    box: tuple | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bonds to draw: neighbour pairs (centre distance < ``near`` x contact distance) and the
    normal component of the force between them, ``f > 0`` compression (the pair pushes apart),
    ``f < 0`` tension (the binding pulls it together).

    ``pairs`` (P, 2) and ``pair_force`` (P, 2), the force on i from j, come from the engine's own
    pair law (``Engine.pair_forces`` / ``Engine.snapshot(pairs=True)``), so the lines show what the
    engine computes, dashpot included. ``box``: a periodic box's periods (SystemSpec.box), a pair's
    separation then its nearest image's, as the engine takes it.
    """
    p = np.asarray(positions, dtype=float)
    d = np.asarray(diameters, dtype=float)
    ij = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    fv = np.asarray(pair_force, dtype=float).reshape(-1, 2)
    i, j = ij[:, 0], ij[:, 1]
    rij = minimum_image(p[i] - p[j], box)
    dist = np.linalg.norm(rij, axis=1)
    keep = touching(dist, near * contact_distance(d[i], d[j]))
    i, j, rij, dist, fv = i[keep], j[keep], rij[keep], dist[keep], fv[keep]
    f = np.einsum("pk,pk->p", fv, rij) / np.maximum(dist, 1e-300)
    return i, j, f


def grain_loads(n: int, pairs: np.ndarray, pair_force: np.ndarray) -> np.ndarray:
    """The load each grain carries: the sum over its pairs of |f_ij|, contact and binding together.

    Not the net force |sum_j f_ij|, which is ~0 on every grain of a settled packing whatever it
    carries; the sum of magnitudes is what a loaded force chain has and an unloaded grain lacks.
    """
    ij = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    mag = np.linalg.norm(np.asarray(pair_force, dtype=float).reshape(-1, 2), axis=1)
    out = np.zeros(int(n))
    np.add.at(out, ij[:, 0], mag)
    np.add.at(out, ij[:, 1], mag)
    return out


def magnified(positions: np.ndarray, reference: np.ndarray, factor: float) -> np.ndarray:
    """Where a grain is drawn: ``reference + factor * (positions - reference)``, as an FEM viewer
    warps a mesh by its displacement. ``factor == 1`` returns ``positions`` themselves (bit for bit)."""
    p = np.asarray(positions, dtype=float)
    if factor == 1:
        return p
    ref = np.asarray(reference, dtype=float).reshape(p.shape)
    return ref + float(factor) * (p - ref)


def colormap(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Colours (0xRRGGBB, uint32) of ``values`` on the viridis-like map, ``lo`` dark, ``hi`` yellow.

    Values outside [lo, hi] take the end colours; NaN takes UNKNOWN_COLOR; with ``hi <= lo`` every
    value gets the low colour.
    """
    v = np.asarray(values, dtype=float).reshape(-1)
    span = hi - lo
    t = np.zeros_like(v) if not span > 0 else np.clip((v - lo) / span, 0.0, 1.0)
    t = np.nan_to_num(t, nan=0.0)
    x = t * (len(COLORMAP_STOPS) - 1)
    k = np.minimum(np.floor(x).astype(int), len(COLORMAP_STOPS) - 2)
    f = (x - k)[:, None]
    rgb = np.rint((1 - f) * COLORMAP_STOPS[k] + f * COLORMAP_STOPS[k + 1]).astype(np.uint32)
    out = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    return np.where(np.isnan(v), np.uint32(UNKNOWN_COLOR), out).astype(np.uint32)


@dataclass(frozen=True)
class ColorScale:
    """Grains filled by a value (displacement, load) instead of by type; the legend shows a colour bar."""

    values: np.ndarray  # (N,)
    lo: float
    hi: float
    label: str  # e.g. "|u|"


def end_length(positions: np.ndarray, ends: np.ndarray) -> float | None:
    """L: the x-distance between the mean left-end and mean right-end grain; None without end columns."""
    p = np.asarray(positions, dtype=float)
    e = np.asarray(ends)
    left, right = e == LEFT_END, e == RIGHT_END
    if not left.any() or not right.any():
        return None
    return float(p[right, 0].mean() - p[left, 0].mean())


def info_line(
    t: float,
    L: float | None = None,
    strain: float | None = None,
    F: float | None = None,
    residual: float | None = None,
    system: int | None = None,
    n_systems: int | None = None,
    status: str | None = None,
    magnify: float | None = None,
) -> str:
    """The frame's text line; quantities that are None are left out.

    ``magnify`` (the displacement magnification, when the grains are drawn warped) comes first,
    so a frame too narrow for the whole line still says it is not to scale.
    """
    parts = [] if magnify is None else [f"x {magnify:g} displacement"]
    parts.append(f"t = {t:.6g}")
    if L is not None:
        parts.append(f"L = {L:.7g}")
    if strain is not None:
        parts.append(f"strain = {strain:.4g}")
    if F is not None:
        parts.append(f"F = {F:.4e}")
    if residual is not None:
        parts.append(f"residual = {residual:.2e}")
    if system is not None:
        s = f"system {system}" + (f"/{n_systems}" if n_systems is not None else "")
        parts.append(s + (f" ({status})" if status else ""))
    return "   ".join(parts)


# ------------------------------------------------------------------- drawing
def draw_frame(
    gui,
    positions: np.ndarray,
    diameters: np.ndarray | float,
    types: np.ndarray,
    ends: np.ndarray | None = None,
    info: str = "",
    view: View | None = None,
    bonds: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    legend: bool = True,
    scale: ColorScale | None = None,
    angles: np.ndarray | None = None,
    walls: dict[str, float] | None = None,
) -> View:
    """Draw one system on a ``ti.GUI`` canvas (not shown yet) and return the map used.

    Grains are discs to scale, filled by type; end-column grains get a dark ring
    and their columns a thin vertical line. ``bonds = (i, j, f)`` draws a line per
    pair, red for tension (f < 0), dark blue for compression, width growing with
    |f| relative to the largest. ``view`` defaults to one fitted to these grains.
    ``scale`` fills the grains by a value on the colour map instead, and the legend
    shows its colour bar and range in place of the types. ``angles`` (radians, counter-clockwise;
    where the grains turn) draws each grain's orientation as a radius line. ``walls`` (a side's name to its
    position: physics.wall.SIDES) draws each flat wall as a thick line across the frame.
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    n = len(p)
    d = np.broadcast_to(np.asarray(diameters, dtype=float), (n,))
    types = np.asarray(types, dtype=int).reshape(n)
    ends = np.zeros(n, int) if ends is None else np.asarray(ends, dtype=int).reshape(n)
    w, h = gui.res
    if view is None:
        view = fit_view(bounds_of(p, d), (w, h))
    lay = layout((w, h))
    gui.clear(BACKGROUND)
    px = world_to_pixel(p, view)
    uv = _to_gui(px, view)
    r = np.maximum(0.5 * d * view.scale, 0.75)

    # End columns: a thin vertical line through each, behind the grains.
    for code in (LEFT_END, RIGHT_END):
        sel = ends == code
        if sel.any():
            x = p[sel, 0].mean()
            y0, y1 = (p[sel, 1] - 0.5 * d[sel]).min(), (p[sel, 1] + 0.5 * d[sel]).max()
            ends_px = world_to_pixel(np.array([[x, y0], [x, y1]]), view)
            stick_out = min(0.2 * float(r.mean()), 0.6 * lay["margin"])  # stays inside the margin
            ends_px[:, 1] += (stick_out, -stick_out)
            a, b = _to_gui(ends_px, view)
            gui.line(a, b, radius=max(1.0, 0.04 * float(r.mean())), color=END_LINE)

    for side, pos in (walls or {}).items():
        # across the whole frame: a wall is a plane, and the grains may move along it
        x_lo, x_hi = (0.0 - view.x0) / view.scale, (w - view.x0) / view.scale
        y_lo, y_hi = (view.y0 - h) / view.scale, view.y0 / view.scale
        ends_w = [[x_lo, pos], [x_hi, pos]] if side in ("bottom", "top") else [[pos, y_lo], [pos, y_hi]]
        a, b = _to_gui(world_to_pixel(np.array(ends_w, dtype=float), view), view)
        gui.line(a, b, radius=max(1.5, 0.08 * float(r.mean()) if n else 1.5), color=WALL)

    if scale is None:
        colors = np.array([TYPE_COLORS.get(int(t), UNKNOWN_COLOR) for t in types], dtype=np.uint32)
    else:
        colors = colormap(np.asarray(scale.values, dtype=float).reshape(n), scale.lo, scale.hi)
    marked = ends != NOT_END
    if n:
        ring = np.where(marked & (r >= 3.0), np.maximum(1.0, 0.1 * r), 0.0)
        if ring.any():
            sel = ring > 0
            gui.circles(uv[sel], radius=r[sel], color=END_RING)
        gui.circles(uv, radius=r - ring, color=colors)

    if angles is not None and n:
        a = np.asarray(angles, dtype=float).reshape(n)
        rim = p + 0.5 * d[:, None] * np.stack([np.cos(a), np.sin(a)], axis=1)
        gui.lines(uv, _to_gui(world_to_pixel(rim, view), view), radius=np.maximum(0.6, 0.04 * r), color=ORIENTATION)

    if bonds is not None and len(bonds[0]):
        i, j, f = (np.asarray(x) for x in bonds)
        fmax = float(np.max(np.abs(f))) or 1.0
        width = 0.6 + 2.4 * np.abs(f) / fmax
        width = np.minimum(width, np.maximum(0.6, 0.5 * r.min()))
        col = np.where(f < 0, TENSION, COMPRESSION).astype(np.uint32)
        gui.lines(uv[i], uv[j], radius=width, color=col)

    m = lay["margin"]
    if info:
        # ti.GUI wraps text at the frame's edge: shrink the font, then cut, so the line stays one line.
        font = min(lay["font"], (w - 2 * m) / (CHAR_WIDTH * len(info)))
        if font < MIN_FONT:
            font = MIN_FONT
            info = info[: max(1, int((w - 2 * m) / (CHAR_WIDTH * font)) - 3)] + "..."
        draw_text(gui, info, (m / w, 1.0 - 0.2 * lay["font"] / h), font, TEXT)
    if legend:
        _legend(gui, (w, h), lay, bonds is not None, scale)
    return view


def draw_text(gui, text: str, pos: tuple[float, float], font: float, color: int) -> None:
    """``gui.text`` kept inside what ti.GUI's rasteriser handles: ASCII only, font >= MIN_FONT."""
    if font < MIN_FONT:
        raise ValueError(f"font size {font} is below {MIN_FONT}: ti.GUI would write outside its text buffer")
    # ti.GUI passes each byte as a (signed) code point: keep to ASCII.
    ascii_text = text.encode("ascii", "replace").decode("ascii")
    gui.text(ascii_text, pos, font_size=float(font), color=color)


def _legend(gui, size, lay, bonds: bool, scale: ColorScale | None = None) -> None:
    w, h = size
    font, m = lay["font"], lay["margin"]
    if scale is None:
        entries = [(TYPE_COLORS.get(t, UNKNOWN_COLOR), label, "disc") for t, label in TYPE_LABELS.items()]
    else:  # label and low end, the bar, the high end
        entries = [(None, f"{scale.label} {scale.lo:.3g}", "bar"), (None, f"{scale.hi:.3g}", "text")]
    if bonds:
        entries += [(TENSION, "tension", "line"), (COMPRESSION, "compression", "line")]
    widths = {"disc": 1.1, "line": 2.0, "bar": 0.0, "text": 0.0}
    bar = 6.0  # the colour bar's length in units of the font size
    # Width of the legend in units of the font size; shrink to fit, or leave it out on a tiny frame.
    units = sum(widths[kind] + CHAR_WIDTH * len(label) + 1 for _, label, kind in entries)
    units += (bar + 0.6) if scale is not None else 0.0
    font = min(font, (w - 2 * m) / units)
    if font < MIN_FONT:
        return
    row = h - 0.5 * lay["bottom"] - 1  # centre row of the band, from the top
    x = float(m)
    rr = 0.35 * font
    for color, label, kind in entries:
        if kind == "disc":
            c = np.array([[(x + rr) / w, 1 - row / h]])
            if label.startswith("E"):
                gui.circles(c, radius=rr, color=END_RING)
                gui.circles(c, radius=max(rr - max(1.0, 0.1 * rr), 0.5), color=color)
            else:
                gui.circles(c, radius=rr, color=color)
            x += 2 * rr + 0.4 * font
        elif kind == "line":
            gui.line((x / w, 1 - row / h), ((x + 1.6 * font) / w, 1 - row / h), radius=2, color=color)
            x += 1.6 * font + 0.4 * font
        draw_text(gui, label, (x / w, 1 - (row - 0.62 * font) / h), font, TEXT)
        x += CHAR_WIDTH * font * len(label) + font
        if kind == "bar":
            cap = 0.3 * font  # the round ends of the bar's line stay clear of the text on both sides
            edges = x + cap + (bar * font - 2 * cap) * np.linspace(0.0, 1.0, COLOR_BAR_STEPS + 1)
            mid = np.linspace(0.0, 1.0, COLOR_BAR_STEPS)
            y = np.full(COLOR_BAR_STEPS, 1 - row / h)
            gui.lines(
                np.stack([edges[:-1] / w, y], axis=1),
                np.stack([edges[1:] / w, y], axis=1),
                radius=max(1.0, cap),
                color=colormap(mid, 0.0, 1.0),
            )
            x += (bar + 0.6) * font


def offscreen_gui(size: tuple[int, int], title: str = "taigran"):
    """A ``ti.GUI`` that draws into memory only (no display, no extra packages)."""
    return ti.GUI(title, res=(int(size[0]), int(size[1])), background_color=BACKGROUND, show_gui=False)


def render_png(
    path: str | os.PathLike,
    positions: np.ndarray,
    diameters: np.ndarray | float,
    types: np.ndarray,
    ends: np.ndarray | None = None,
    info: str = "",
    size: tuple[int, int] = DEFAULT_SIZE,
    view: View | None = None,
    bonds: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    gui=None,
    scale: ColorScale | None = None,
    angles: np.ndarray | None = None,
    walls: dict[str, float] | None = None,
) -> View:
    """Draw one frame and write it as a PNG of ``size`` = (width, height) pixels, headless."""
    own = gui is None
    gui = gui or offscreen_gui(size)
    try:
        used = draw_frame(gui, positions, diameters, types, ends, info, view=view, bonds=bonds, scale=scale,
                          angles=angles, walls=walls)  # fmt: skip
        gui.show(str(path))
    finally:
        if own:
            gui.close()
    return used


__all__ = [
    "ColorScale",
    "View",
    "bounds_of",
    "colormap",
    "grain_loads",
    "magnified",
    "draw_frame",
    "end_length",
    "fit_view",
    "info_line",
    "bond_lines",
    "render_png",
    "world_to_pixel",
]
