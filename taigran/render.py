"""Frames from state: a live ``ti.GUI`` window or an offscreen PNG sequence.

Two layers:

* a pure drawing layer (``bounds_of``, ``fit_view``, ``world_to_pixel``,
  ``pair_forces``, ``info_line``, ``draw_frame``, ``render_png``) that takes plain
  arrays and needs no simulation;
* observers (``FrameWriter``, ``LiveWindow``) with the ``observer(sim, progress)``
  signature of :mod:`taigran.observers`, which read one system of the batch and
  hand it to the drawing layer.

The renderer reads state and writes pixels, nothing else. Nothing here runs
unless a flag asks for it. PNGs are written with ``ti.GUI(show_gui=False)``,
which needs neither a display nor extra packages; only the GIF uses Pillow
(already required by matplotlib).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import taichi as ti

from .errors import InputError
from .model import A, E, I
from .observers import Attached
from .state import LEFT_END, NOT_END, RIGHT_END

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

DEFAULT_SIZE = (800, 450)
DEFAULT_FRAME_EVERY = 1000
MAX_GIF_FRAMES = 500
GIF_FRAME_MS = 80
FRAME_NAME = "frame_{:05d}.png"
CHAR_WIDTH = 0.45  # width of a character of ti.GUI's font, in units of the font size (measured: 0.38-0.44)
# ti.GUI (Taichi 1.7) rasterises text into a heap buffer starting at row int(ascent*s) - ceil(yMax*s); for
# Go-Regular (ascent 1935, yMax 1604 of 2367 units) that row is -1 near s = 6 and s = 4.5-4.9, and the glyph
# is written before the buffer: heap corruption, later an abort. From s >= 7.16 the row is >= 0 for every
# ASCII glyph (tests/test_render.py checks this against the font file). Hence no text below MIN_FONT.
MIN_FONT = 7.5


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
def pair_forces(
    positions: np.ndarray,
    diameters: np.ndarray,
    types: np.ndarray,
    k_r: float,
    kbb: np.ndarray | None = None,
    cutoff: float = 1.2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Neighbour pairs (i < j, centre distance < cutoff x contact distance) and the static pair force.

    ``f > 0`` is compression (the pair pushes apart: contact overlap wins),
    ``f < 0`` tension (binding pulls the pair together). The force is the
    contact spring ``k_r max(reach - r, 0)`` minus the binding ``kbb[ti, tj] / r^2``;
    the dashpot is left out, so the line shows the elastic load. ``kbb`` is the
    3x3 table ``k_ij b_i b_j`` (``None``: no binding). O(N^2) in NumPy, once per frame.
    """
    p = np.asarray(positions, dtype=float)
    d = np.asarray(diameters, dtype=float)
    t = np.asarray(types, dtype=int)
    i, j = np.triu_indices(len(p), k=1)
    dist = np.linalg.norm(p[i] - p[j], axis=1)
    reach = 0.5 * (d[i] + d[j])
    near = dist < cutoff * reach
    i, j, dist, reach = i[near], j[near], dist[near], reach[near]
    f = k_r * np.maximum(reach - dist, 0.0)
    if kbb is not None:
        table = np.asarray(kbb, dtype=float)
        ok = (t[i] >= 0) & (t[i] < table.shape[0]) & (t[j] >= 0) & (t[j] < table.shape[1])
        k = np.zeros_like(dist)
        k[ok] = table[t[i][ok], t[j][ok]]
        f = f - k / np.maximum(dist, 1e-300) ** 2
    return i, j, f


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
) -> str:
    """The frame's text line; quantities that are None are left out."""
    parts = [f"t = {t:.6g}"]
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
) -> View:
    """Draw one system on a ``ti.GUI`` canvas (not shown yet) and return the map used.

    Grains are discs to scale, filled by type; end-column grains get a dark ring
    and their columns a thin vertical line. ``bonds = (i, j, f)`` draws a line per
    pair, red for tension (f < 0), dark blue for compression, width growing with
    |f| relative to the largest. ``view`` defaults to one fitted to these grains.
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

    colors = np.array([TYPE_COLORS.get(int(t), UNKNOWN_COLOR) for t in types], dtype=np.uint32)
    marked = ends != NOT_END
    if n:
        ring = np.where(marked & (r >= 3.0), np.maximum(1.0, 0.1 * r), 0.0)
        if ring.any():
            sel = ring > 0
            gui.circles(uv[sel], radius=r[sel], color=END_RING)
        gui.circles(uv, radius=r - ring, color=colors)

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
        _legend(gui, (w, h), lay, bonds is not None)
    return view


def draw_text(gui, text: str, pos: tuple[float, float], font: float, color: int) -> None:
    """``gui.text`` kept inside what ti.GUI's rasteriser handles: ASCII only, font >= MIN_FONT."""
    if font < MIN_FONT:
        raise ValueError(f"font size {font} is below {MIN_FONT}: ti.GUI would write outside its text buffer")
    # ti.GUI passes each byte as a (signed) code point: keep to ASCII.
    ascii_text = text.encode("ascii", "replace").decode("ascii")
    gui.text(ascii_text, pos, font_size=float(font), color=color)


def _legend(gui, size, lay, bonds: bool) -> None:
    w, h = size
    font, m = lay["font"], lay["margin"]
    entries = [(TYPE_COLORS[t], TYPE_LABELS[t], "disc") for t in (A, E, I)]
    if bonds:
        entries += [(TENSION, "tension", "line"), (COMPRESSION, "compression", "line")]
    # Width of the legend in units of the font size; shrink to fit, or leave it out on a tiny frame.
    units = sum((1.1 if kind == "disc" else 2.0) + CHAR_WIDTH * len(label) + 1 for _, label, kind in entries)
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
        else:
            gui.line((x / w, 1 - row / h), ((x + 1.6 * font) / w, 1 - row / h), radius=2, color=color)
            x += 1.6 * font + 0.4 * font
        draw_text(gui, label, (x / w, 1 - (row - 0.62 * font) / h), font, TEXT)
        x += CHAR_WIDTH * font * len(label) + font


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
) -> View:
    """Draw one frame and write it as a PNG of ``size`` = (width, height) pixels, headless."""
    own = gui is None
    gui = gui or offscreen_gui(size)
    try:
        used = draw_frame(gui, positions, diameters, types, ends, info, view=view, bonds=bonds)
        gui.show(str(path))
    finally:
        if own:
            gui.close()
    return used


# ----------------------------------------------------------------- observers
class _SystemFrames:
    """Reads one system of a running Simulation and turns it into a frame."""

    def __init__(self, size: tuple[int, int], system: int = 0, bonds: bool = False):
        self.size = (int(size[0]), int(size[1]))
        self.system = int(system)
        self.bonds = bool(bonds)
        self._static = None
        self._bounds = None
        self._last_step = None

    def _moved(self, sim) -> bool:
        """False when system K has taken no step since the last frame (nothing new to draw)."""
        K = self.system
        if not 0 <= K < sim.B:
            raise InputError("--system", K, f"a system index from 0 to {sim.B - 1} (this run has {sim.B})")
        steps = int(sim.st.steps.to_numpy()[K])
        if steps == self._last_step:
            return False
        self._last_step = steps
        return True

    def _read(self, sim) -> dict:
        K = self.system
        if self._static is None:
            st = sim.st
            self._static = {
                "types": st.gtype.to_numpy()[K],
                "ends": st.end.to_numpy()[K],
                "diameters": st.diam.to_numpy()[K].astype(float),
                "k_r": float(st.k_r.to_numpy()[K]),
                "kbb": st.kbb.to_numpy()[K].astype(float),
            }
        s = self._static
        pos = sim.positions()[K]
        d = sim.diagnostics()
        label = sim.systems[K].label if hasattr(sim, "systems") else {}
        has_ends = (s["ends"] == LEFT_END).any() and (s["ends"] == RIGHT_END).any()
        info = info_line(
            t=float(d.time[K]),
            L=end_length(pos, s["ends"]),
            strain=label.get("strain"),
            F=float(d.f_left[K] - d.f_right[K]) / 2 if has_ends else None,
            residual=float(d.residual[K]),
            system=K,
            n_systems=sim.B,
            status=d.status[K],
        )
        self._bounds = union_bounds(self._bounds, bounds_of(pos, s["diameters"]))
        bonds = None
        if self.bonds:
            bonds = pair_forces(pos, s["diameters"], s["types"], s["k_r"], s["kbb"])
        return {
            "positions": pos,
            "diameters": s["diameters"],
            "types": s["types"],
            "ends": s["ends"],
            "info": info,
            # The view only grows, so a film does not jitter and nothing ever leaves it.
            "view": fit_view(self._bounds, self.size),
            "bonds": bonds,
        }


class FrameWriter(_SystemFrames):
    """Writes ``DIR/frame_00000.png, frame_00001.png, ...``, one per call; optionally a GIF at the end.

    A call where system K has taken no step since the last frame writes nothing.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        size: tuple[int, int] = DEFAULT_SIZE,
        system: int = 0,
        bonds: bool = False,
        gif: bool = False,
    ):
        super().__init__(size, system, bonds)
        self.directory = Path(directory)
        self.gif = bool(gif)
        self.paths: list[Path] = []
        self.gif_path: Path | None = None
        self._gui = None

    def __call__(self, sim, progress=None) -> None:
        if not self._moved(sim):
            return
        frame = self._read(sim)
        if self._gui is None:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._gui = offscreen_gui(self.size)
        path = self.directory / FRAME_NAME.format(len(self.paths))
        render_png(path, gui=self._gui, size=self.size, **frame)
        self.paths.append(path)

    def finish(self) -> Path | None:
        """Release the canvas; with ``gif``, assemble ``DIR/movie.gif`` from this run's frames."""
        if self._gui is not None:
            self._gui.close()
            self._gui = None
        if self.gif and self.paths and self.gif_path is None:
            self.gif_path = write_gif(self.paths, self.directory / "movie.gif")
        return self.gif_path

    close = finish


class LiveWindow(_SystemFrames):
    """A ``ti.GUI`` window that follows the run; returns True (stop) on Esc or when the window is closed.

    The window opens in the constructor, so a missing display is reported before
    any simulation runs.
    """

    def __init__(
        self,
        size: tuple[int, int] = DEFAULT_SIZE,
        system: int = 0,
        bonds: bool = False,
        title: str = "taigran",
    ):
        super().__init__(size, system, bonds)
        self.gui = open_window(self.size, title)
        self.stopped = False
        self._frame = None

    def _user_stop(self) -> bool:
        if self.gui is None:
            return True
        for e in self.gui.get_events(ti.GUI.PRESS):
            if e.key in (ti.GUI.ESCAPE, ti.GUI.EXIT):
                return True
        return not self.gui.running

    def __call__(self, sim, progress=None) -> bool:
        if self.stopped or self._user_stop():
            self.stopped = True
            return True
        if self._moved(sim) or self._frame is None:
            self._frame = self._read(sim)
        draw_frame(self.gui, **self._frame)  # show() clears the canvas, so an unchanged frame is redrawn
        self.gui.show()
        if self._user_stop():
            self.stopped = True
        return self.stopped

    def finish(self) -> None:
        if self.gui is not None:
            self.gui.close()
            self.gui = None

    close = finish


def _display_problem() -> str | None:
    """Why no window can open here, or None when it is worth trying."""
    if sys.platform.startswith(("win", "darwin")):
        return None
    if not os.environ.get("DISPLAY"):
        return "there is no display (DISPLAY is not set)"
    return None


@contextlib.contextmanager
def _quiet_stderr():
    """Silence Taichi's own log line on a failed window (file descriptor 2) while we report it ourselves."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _no_display(reason: str) -> InputError:
    return InputError(
        "--gui",
        True,
        f"a live window needs a display and {reason}; write PNG frames headless with --frames DIR",
    )


def open_window(size: tuple[int, int], title: str = "taigran"):
    """Open a live ``ti.GUI`` window or raise InputError saying there is no display."""
    problem = _display_problem()
    if problem:
        raise _no_display(problem)
    try:
        with _quiet_stderr():
            return ti.GUI(title, res=(int(size[0]), int(size[1])), background_color=BACKGROUND, show_gui=True)
    except Exception:  # noqa: BLE001 - Taichi raises RuntimeError; any failure means the same here
        display = os.environ.get("DISPLAY", "")
        raise _no_display(
            f"there is no usable display (Taichi cannot open a window on DISPLAY={display!r})"
        ) from None


def write_gif(
    paths, out: str | os.PathLike, frame_ms: int = GIF_FRAME_MS, max_frames: int = MAX_GIF_FRAMES
) -> Path:
    """An animated GIF of PNG frames (evenly thinned to at most ``max_frames``), with Pillow."""
    from PIL import Image  # matplotlib's dependency; imported only when a GIF is asked for

    paths = list(paths)
    if len(paths) > max_frames:
        keep = np.unique(np.linspace(0, len(paths) - 1, max_frames).round().astype(int))
        paths = [paths[k] for k in keep]
    frames = []
    for p in paths:
        with Image.open(p) as im:
            frames.append(im.convert("RGB").quantize(colors=64))
    out = Path(out)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=frame_ms, loop=0, optimize=False)
    return out


# ------------------------------------------------------------------ the CLI
def add_render_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the rendering flags (--gui, --frames, --frame-every, --gif, --system, --size, --bonds)."""
    g = parser.add_argument_group("rendering (nothing is drawn unless --gui or --frames is given)")
    g.add_argument(
        "--gui",
        action="store_true",
        help="show a live window (needs a display); Esc or closing it stops the run, "
        "results so far are still written",
    )
    g.add_argument("--frames", metavar="DIR", help="write PNG frames DIR/frame_00000.png, ... (headless)")
    g.add_argument(
        "--frame-every",
        metavar="M",
        type=int,
        default=DEFAULT_FRAME_EVERY,
        help=f"steps between frames (default {DEFAULT_FRAME_EVERY})",
    )
    g.add_argument(
        "--gif", action="store_true", help="also assemble DIR/movie.gif from the frames (needs --frames)"
    )
    g.add_argument(
        "--system", metavar="K", type=int, default=0, help="which system of the batch to draw (default 0)"
    )
    g.add_argument(
        "--size",
        metavar="WxH",
        default=f"{DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]}",
        help=f"frame size in pixels (default {DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]})",
    )
    g.add_argument(
        "--bonds",
        action="store_true",
        help="draw neighbour pairs coloured by the pair force (red tension, blue compression)",
    )


def parse_size(value) -> tuple[int, int]:
    """'800x450' (or a (w, h) pair) to (800, 450); each side from 64 to 8192 pixels."""
    valid = "WIDTHxHEIGHT in pixels, each from 64 to 8192, e.g. 800x450"
    if isinstance(value, str):
        m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", value)
        if not m:
            raise InputError("--size", value, valid)
        w, h = int(m.group(1)), int(m.group(2))
    else:
        try:
            w, h = (int(v) for v in value)
        except (TypeError, ValueError):
            raise InputError("--size", value, valid) from None
    if not (64 <= w <= 8192 and 64 <= h <= 8192):
        raise InputError("--size", value, valid)
    return w, h


def observers_from_args(args) -> list[Attached]:
    """The observers the rendering flags ask for; an empty list when none do.

    Every flag is checked here, before any simulation: a bad value, or ``--gui``
    without a usable display, raises InputError (the CLI exits with status 2).
    """
    gui = bool(getattr(args, "gui", False))
    frames = getattr(args, "frames", None)
    gif = bool(getattr(args, "gif", False))
    if gif and not frames:
        raise InputError("--gif", True, "used together with --frames DIR (the GIF is made from the frames)")
    if not gui and not frames:
        return []
    every = getattr(args, "frame_every", DEFAULT_FRAME_EVERY)
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise InputError("--frame-every", every, "a whole number of steps >= 1")
    system = getattr(args, "system", 0)
    if isinstance(system, bool) or not isinstance(system, (int, np.integer)) or system < 0:
        raise InputError("--system", system, "a system index >= 0 (0 is the first system of the batch)")
    size = parse_size(getattr(args, "size", DEFAULT_SIZE) or DEFAULT_SIZE)
    bonds = bool(getattr(args, "bonds", False))
    out: list[Attached] = []
    if frames:
        d = Path(frames)
        if d.exists() and not d.is_dir():
            raise InputError("--frames", str(frames), "a folder (this path is a file)")
        out.append(Attached(FrameWriter(d, size, system, bonds, gif), int(every)))
    if gui:
        # Opened now, so a missing display stops the run before it starts. After the
        # frame writer, so the frame of the moment a user stops is still written.
        out.append(Attached(LiveWindow(size, system, bonds, title=f"taigran - system {system}"), int(every)))
    return out


def finish_observers(observers) -> None:
    """Close windows and canvases; write DIR/movie.gif where --gif asked. Safe to call more than once."""
    for a in observers or []:
        obj = getattr(a, "observer", a)
        fin = getattr(obj, "finish", None)
        if callable(fin):
            fin()


__all__ = [
    "FrameWriter",
    "LiveWindow",
    "View",
    "add_render_arguments",
    "bounds_of",
    "draw_frame",
    "end_length",
    "finish_observers",
    "fit_view",
    "info_line",
    "observers_from_args",
    "open_window",
    "pair_forces",
    "parse_size",
    "render_png",
    "world_to_pixel",
    "write_gif",
]
