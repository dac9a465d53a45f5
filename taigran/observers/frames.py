"""Observers that draw: PNG frames (``FrameWriter``) and a live ``ti.GUI`` window (``LiveWindow``).

Each has the ``observer(sim, progress)`` signature of :mod:`taigran.observers`,
reads one system of the batch and hands it to the pure drawing layer
(:mod:`taigran.render`). They work during FIRE as during MD: whether a system
moved since the last frame is read from the progress's per-system steps (FIRE
iterations then), not from the engine's step counter, which FIRE does not
advance. Nothing here runs unless a flag asks for it. Only the GIF uses Pillow
(already required by matplotlib). Also here: the command line's rendering
flags and the observers they ask for.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
from pathlib import Path

import numpy as np
import taichi as ti

from ..engine.systems import LEFT_END, RIGHT_END
from ..errors import InputError
from ..lattice import Lattice
from ..physics.pair import minimum_image
from ..render import (
    BACKGROUND,
    DEFAULT_SIZE,
    ColorScale,
    bond_lines,
    bounds_of,
    draw_frame,
    end_length,
    fit_view,
    grain_loads,
    info_line,
    magnified,
    offscreen_gui,
    render_png,
    union_bounds,
)
from . import Attached, Progress

DEFAULT_FRAME_EVERY = 1000
MAX_GIF_FRAMES = 500
GIF_FRAME_MS = 80
FRAME_NAME = "frame_{:05d}.png"
COLOR_BY = ("type", "displacement", "force", "omega")
COLOR_LABELS = {"displacement": "|u|", "force": "sum|f_ij|", "omega": "omega"}


def reference_positions(sim, system: int, first: np.ndarray) -> np.ndarray:
    """The positions displacements are measured from, for the whole film.

    The unstrained lattice where system K's SystemSpec is a (strained) hexagonal strip: the
    lattice of its rows, columns and diameter with the same left column and rows, so the imposed
    end displacement shows as well as the response. Otherwise the spec's initial positions;
    without specs (a bare engine), ``first``, the positions at the first frame drawn.
    """
    spec = sim.systems[system] if hasattr(sim, "systems") else None
    if spec is None:
        return np.array(first, dtype=float)
    initial = np.asarray(spec.positions, dtype=float)
    lattice = _unstrained_lattice(spec, initial)
    return initial.copy() if lattice is None else lattice


def _unstrained_lattice(spec, positions: np.ndarray) -> np.ndarray | None:
    """The touching lattice that ``positions`` are a stretch of, or None where they are not one."""
    if spec.end is None or getattr(spec, "model", None) is None:
        return None
    end = np.asarray(spec.end)
    height = int(np.count_nonzero(end == LEFT_END))
    n, columns, count = len(positions), 0, 0
    while height >= 2 and count < n:
        count += height - columns % 2
        columns += 1
    if height < 2 or columns < 2 or count != n:
        return None
    lat = Lattice(columns, height, float(spec.model.diameter))
    if not (np.array_equal(end == LEFT_END, lat.left) and np.array_equal(end == RIGHT_END, lat.right)):
        return None
    ref = lat.positions + (positions[lat.left] - lat.positions[lat.left]).mean(axis=0)
    tol = 0.43 * lat.diameter  # half a column spacing
    # A strip of the same rows and columns, stretched or not: each grain near its row and near its
    # column's mean x, the columns in order. A packing that is not one falls back to its own start.
    col_x = np.array([positions[lat.column == p, 0].mean() for p in range(columns)])
    if not (
        np.all(np.abs(ref[:, 1] - positions[:, 1]) < tol)
        and np.all(np.abs(positions[:, 0] - col_x[lat.column]) < tol)
        and np.all(np.diff(col_x) > 0)
    ):
        return None
    return ref


class _SystemFrames:
    """Reads one system of a running Simulation and turns it into a frame."""

    def __init__(
        self,
        size: tuple[int, int],
        system: int = 0,
        bonds: bool = False,
        magnify: float = 1.0,
        color_by: str = "type",
    ):
        self.size = (int(size[0]), int(size[1]))
        self.system = int(system)
        self.bonds = bool(bonds)
        self.magnify = parse_magnify(magnify)
        self.color_by = parse_color_by(color_by)
        self.reference: np.ndarray | None = None  # displacements are measured from here
        self.view = None  # the map of the last frame
        self._static = None
        self._bounds = None
        self._wall_start: dict[str, float] | None = None  # the walls' magnified positions are measured from here
        self._top = 0.0  # the colour range's top only grows, as the view does
        self._last_step = None

    def _moved(self, sim, progress: Progress | None = None) -> bool:
        """False when system K has taken no step (or FIRE iteration) since the last frame.

        The count comes from ``progress`` (per system, MD steps or FIRE iterations, with the
        run's label, so a new phase of a protocol counts as moved); without one, from the
        engine's own step counter.
        """
        K = self.system
        if not 0 <= K < sim.B:
            # A stage with fewer systems than the run's main batch (the strain scene's rest-length settle has one
            # per configuration) is not drawn: --system is checked against the main batch before the run.
            return False
        if progress is not None:
            key = (progress.label, progress.unit, progress.steps_of(K))
        else:
            key = ("", "step", int(sim.steps[K]))
        if key == self._last_step:
            return False
        self._last_step = key
        return True

    def _read(self, sim, progress: Progress | None = None) -> dict:
        K = self.system
        if self._static is None:
            g = sim.st.get_grains()
            self._static = {"types": g["gtype"][K], "ends": g["end"][K], "diameters": g["diam"][K].astype(float)}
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
            status=_status(d.status[K], progress, K),
            magnify=None if self.magnify == 1 else self.magnify,
        )
        if self.reference is None:
            self.reference = reference_positions(sim, K, pos)
        shown = magnified(pos, self.reference, self.magnify)
        self._bounds = union_bounds(self._bounds, bounds_of(shown, s["diameters"]))
        where = getattr(sim, "wall_positions", None)
        walls = {side: float(at[K]) for side, at in where().items()} if where else {}
        if walls:  # magnified about where they started, as the grains are; in the view
            self._wall_start = self._wall_start or dict(walls)
            walls = {k: self._wall_start[k] + self.magnify * (v - self._wall_start[k]) for k, v in walls.items()}
            for side, v in walls.items():
                x0, y0, x1, y1 = self._bounds
                line = (v, y0, v, y1) if side in ("left", "right") else (x0, v, x1, v)
                self._bounds = union_bounds(self._bounds, line)
        bonds = scale = pairs = None
        if self.bonds or self.color_by == "force":
            pairs = sim.pair_forces(K)
        if self.bonds:
            box = getattr(sim.systems[K], "box", None) if hasattr(sim, "systems") else None
            bonds = bond_lines(pos, s["diameters"], *pairs, box=box)
            if box is not None:  # a bond through the box's edge would be drawn across the frame: not drawn
                i, j, _ = bonds
                inside = np.all(np.isclose(pos[i] - pos[j], minimum_image(pos[i] - pos[j], box)), axis=1)
                bonds = tuple(a[inside] for a in bonds)
        turning = getattr(getattr(sim, "law", None), "rotating", False)
        if self.color_by != "type":
            if self.color_by == "displacement":
                values = np.linalg.norm(pos - self.reference, axis=1)
            elif self.color_by == "omega":  # zero where nothing turns; the scale symmetric about 0
                values = sim.angular_velocities()[K]
            else:
                values = grain_loads(len(pos), *pairs)
            self._top = max(self._top, float(np.nanmax(np.abs(values))) if len(values) else 0.0)
            lo = -self._top if self.color_by == "omega" else 0.0
            scale = ColorScale(values, lo, self._top, COLOR_LABELS[self.color_by])
        return {
            "positions": shown,
            "diameters": s["diameters"],
            "types": s["types"],
            "ends": s["ends"],
            "info": info,
            # The view only grows, so a film does not jitter and nothing ever leaves it.
            "view": fit_view(self._bounds, self.size),
            "bonds": bonds,
            "scale": scale,
            "angles": sim.angles()[K] if turning else None,  # each turning grain's radius line
            "walls": walls or None,
        }


def _status(status: str, progress: Progress | None, K: int) -> str:
    """The engine's status of system K; while FIRE minimises, its iteration instead."""
    if progress is not None and progress.unit != "step":
        return f"{progress.label or 'FIRE'}, {progress.unit} {progress.steps_of(K):,}"
    return status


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
        magnify: float = 1.0,
        color_by: str = "type",
    ):
        super().__init__(size, system, bonds, magnify, color_by)
        self.directory = Path(directory)
        self.gif = bool(gif)
        self.paths: list[Path] = []
        self.gif_path: Path | None = None
        self._gui = None

    def __call__(self, sim, progress=None) -> None:
        if not self._moved(sim, progress):
            return
        frame = self._read(sim, progress)
        if self._gui is None:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._gui = offscreen_gui(self.size)
        path = self.directory / FRAME_NAME.format(len(self.paths))
        self.view = render_png(path, gui=self._gui, size=self.size, **frame)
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
        magnify: float = 1.0,
        color_by: str = "type",
    ):
        super().__init__(size, system, bonds, magnify, color_by)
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
        if self._moved(sim, progress) or (self._frame is None and 0 <= self.system < sim.B):
            self._frame = self._read(sim, progress)
        if self._frame is not None:  # show() clears the canvas, so an unchanged frame is redrawn
            self.view = draw_frame(self.gui, **self._frame)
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
        raise _no_display(f"there is no usable display (Taichi cannot open a window on DISPLAY={display!r})") from None


def write_gif(paths, out: str | os.PathLike, frame_ms: int = GIF_FRAME_MS, max_frames: int = MAX_GIF_FRAMES) -> Path:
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
    """Add the rendering flags (--gui, --frames, --frame-every, --gif, --system, --size, --bonds,
    --magnify, --color-by)."""
    g = parser.add_argument_group("rendering (nothing is drawn unless --gui or --frames is given)")
    g.add_argument(
        "--gui",
        action="store_true",
        help="show a live window (needs a display); Esc or closing it stops the run, results so far are still written",
    )
    g.add_argument("--frames", metavar="DIR", help="write PNG frames DIR/frame_00000.png, ... (headless)")
    g.add_argument(
        "--frame-every",
        metavar="M",
        type=int,
        default=DEFAULT_FRAME_EVERY,
        help=f"steps between frames (default {DEFAULT_FRAME_EVERY})",
    )
    g.add_argument("--gif", action="store_true", help="also assemble DIR/movie.gif from the frames (needs --frames)")
    g.add_argument("--system", metavar="K", type=int, default=0, help="which system of the batch to draw (default 0)")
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
    g.add_argument(
        "--magnify",
        metavar="M",
        default=None,  # None: not given (1); given without --frames or --gui it is refused, not ignored
        help="draw each grain at its reference (unstrained lattice) position plus M times its displacement, "
        "so strains of 1e-4..1e-2 show; grains keep their true size (a number >= 1, default 1: to scale; "
        "with --frames or --gui)",
    )
    g.add_argument(
        "--color-by",
        metavar="WHAT",
        default=None,  # None: not given ("type")
        help="fill grains by 'type' (default), 'displacement' |u| from the reference, 'force': "
        "the load a grain carries, the sum of |f_ij| over its contact and binding pairs, or 'omega': the "
        "angular velocity (with friction; zero without); with a colour bar (with --frames or --gui)",
    )


def parse_magnify(value) -> float:
    """--magnify: a finite number >= 1 (1 draws to scale)."""
    valid = "a finite number >= 1 (the factor displacements are drawn at; 1 draws to scale)"
    if isinstance(value, bool):
        raise InputError("--magnify", value, valid)
    try:
        m = float(value)
    except (TypeError, ValueError):
        raise InputError("--magnify", value, valid) from None
    if not (math.isfinite(m) and m >= 1):
        raise InputError("--magnify", value, valid)
    return m


def parse_color_by(value) -> str:
    """--color-by: one of COLOR_BY."""
    if not isinstance(value, str) or value.strip().lower() not in COLOR_BY:
        raise InputError("--color-by", value, "one of " + ", ".join(COLOR_BY))
    return value.strip().lower()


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


def observers_from_args(args, systems: int | None = None) -> list[Attached]:
    """The observers the rendering flags ask for; an empty list when none do.

    Every flag is checked here, before any simulation: a bad value, or ``--gui``
    without a usable display, raises InputError (the CLI exits with status 2).
    ``systems``, the batch size where it is known before the run
    (``ProtocolSection.batch_shape``), bounds ``--system``; where it is not, the
    first frame checks it.
    """
    gui = bool(getattr(args, "gui", False))
    frames = getattr(args, "frames", None)
    gif = bool(getattr(args, "gif", False))
    if gif and not frames:
        raise InputError("--gif", True, "used together with --frames DIR (the GIF is made from the frames)")
    given = {flag: getattr(args, attr, None) for flag, attr in (("--magnify", "magnify"), ("--color-by", "color_by"))}
    # Checked whether or not anything is drawn, so a bad value never waits for a run to surface.
    magnify = parse_magnify(1.0 if given["--magnify"] is None else given["--magnify"])
    color_by = parse_color_by("type" if given["--color-by"] is None else given["--color-by"])
    if not gui and not frames:
        for flag, value in given.items():  # a drawing flag with nothing to draw: refused like --gif, not ignored
            if value is not None:
                raise InputError(flag, value, "used together with --frames DIR or --gui (it changes how they draw)")
        return []
    every = getattr(args, "frame_every", DEFAULT_FRAME_EVERY)
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise InputError("--frame-every", every, "a whole number of steps >= 1")
    system = getattr(args, "system", 0)
    if isinstance(system, bool) or not isinstance(system, (int, np.integer)) or system < 0:
        raise InputError("--system", system, "a system index >= 0 (0 is the first system of the batch)")
    if systems is not None and system >= systems:
        raise InputError("--system", system, f"a system index from 0 to {systems - 1} (this run has {systems})")
    size = parse_size(getattr(args, "size", DEFAULT_SIZE) or DEFAULT_SIZE)
    bonds = bool(getattr(args, "bonds", False))
    out: list[Attached] = []
    if frames:
        d = Path(frames)
        if d.exists() and not d.is_dir():
            raise InputError("--frames", str(frames), "a folder (this path is a file)")
        out.append(Attached(FrameWriter(d, size, system, bonds, gif, magnify, color_by), int(every)))
    if gui:
        # Opened now, so a missing display stops the run before it starts. After the
        # frame writer, so the frame of the moment a user stops is still written.
        window = LiveWindow(size, system, bonds, f"taigran - system {system}", magnify, color_by)
        out.append(Attached(window, int(every)))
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
    "add_render_arguments",
    "finish_observers",
    "observers_from_args",
    "open_window",
    "parse_color_by",
    "parse_magnify",
    "parse_size",
    "reference_positions",
    "write_gif",
]
