"""Rendering: headless PNG frames, the world-to-pixel map, the flags, and a live window under Xvfb."""

from __future__ import annotations

import argparse
import os
import select
import shutil
import subprocess

import numpy as np
import pytest
import taichi
from PIL import Image

import taigran
from taigran import protocols, render
from taigran.engine import LEFT_END, NOT_END, RIGHT_END
from taigran.errors import InputError
from taigran.lattice import Lattice
from taigran.model import A, E, I
from taigran.observers import frames as frame_obs


def _parse(argv):
    p = argparse.ArgumentParser()
    frame_obs.add_render_arguments(p)
    return p.parse_args(argv)


def _strip(columns=6, height=3):
    lat = Lattice(columns, height)
    ends = np.where(lat.left, LEFT_END, np.where(lat.right, RIGHT_END, NOT_END))
    types = np.where(lat.left | lat.right, E, A)
    types[lat.interior[::2]] = I
    return lat, types, ends


def _rgb(color: int) -> tuple[int, int, int]:
    return (color >> 16) & 255, (color >> 8) & 255, color & 255


def _read(path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


# ------------------------------------------------------------- pure layer
def test_png_has_the_stated_size_and_each_grain_its_colour_at_its_pixel(tmp_path):
    lat, types, ends = _strip()
    size = (320, 200)
    path = tmp_path / "f.png"
    view = render.render_png(path, lat.positions, np.ones(lat.n), types, ends, "t = 0", size)
    with Image.open(path) as im:
        assert im.size == size
    img = _read(path)
    px = render.world_to_pixel(lat.positions, view)
    for k, (col, row) in enumerate(px):
        got = tuple(int(v) for v in img[int(row), int(col)])
        assert got == _rgb(render.TYPE_COLORS[int(types[k])]), (k, types[k], col, row)
    # The mapping, not only the file: the background shows just outside the assembly.
    assert tuple(img[int(px[:, 1].mean()), 1]) == _rgb(render.BACKGROUND)


def test_two_states_give_different_images(tmp_path):
    lat, types, ends = _strip()
    d = np.ones(lat.n)
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    view = render.render_png(a, lat.positions, d, types, ends, "t = 0", (320, 200))
    moved = lat.positions.copy()
    moved[7] += (0.3, 0.2)
    render.render_png(b, moved, d, types, ends, "t = 0", (320, 200), view=view)
    ia, ib = _read(a), _read(b)
    assert ia.shape == ib.shape
    assert np.count_nonzero(np.any(ia != ib, axis=-1)) > 50


def test_info_text_is_drawn_headless(tmp_path):
    lat, types, ends = _strip()
    a, b = tmp_path / "text.png", tmp_path / "none.png"
    info = render.info_line(1.5, lat.L0, 1e-4, 2.5e-6, 3e-9, 0, 6, "settled")
    assert all(s in info for s in ("t = 1.5", "L = ", "strain = 0.0001", "F = 2.5000e-06", "residual = 3.00e-09"))
    render.render_png(a, lat.positions, 1.0, types, ends, info, (400, 240))
    render.render_png(b, lat.positions, 1.0, types, ends, "", (400, 240))
    band = render.layout((400, 240))["top"]
    inked_a = np.count_nonzero(np.any(_read(a)[:band] != _rgb(render.BACKGROUND), axis=-1))
    inked_b = np.count_nonzero(np.any(_read(b)[:band] != _rgb(render.BACKGROUND), axis=-1))
    assert inked_b == 0 and inked_a > 200


def _first_glyph_row(font_size: float) -> int:
    """The lowest row ti.GUI's text rasteriser writes for any ASCII glyph (stb_truetype's formula)."""
    from fontTools.ttLib import TTFont  # matplotlib's dependency

    font = TTFont(os.path.join(os.path.dirname(taichi.__file__), "assets", "Go-Regular.ttf"))
    hhea, glyf, cmap = font["hhea"], font["glyf"], font.getBestCmap()
    y_max = max(getattr(glyf[cmap[c]], "yMax", 0) for c in range(32, 127))
    scale = np.float32(font_size) / np.float32(hhea.ascent - hhea.descent)  # stbtt_ScaleForPixelHeight
    return int(np.float32(hhea.ascent) * scale) + int(np.floor(-np.float32(y_max) * scale))


def test_no_font_size_we_draw_makes_ti_gui_write_before_its_text_buffer():
    # Font sizes near 6 put a glyph's first row at -1: Taichi then writes before its heap buffer (CI abort).
    assert _first_glyph_row(6.0) < 0, "the check no longer sees the hazard it guards against"
    for size in np.linspace(render.MIN_FONT, 40, 400):
        assert _first_glyph_row(size) >= 0, size


class _RecordingGui:
    """Stands in for ti.GUI and records the font size of every text call."""

    def __init__(self, res):
        self.res, self.fonts, self.texts = res, [], []

    def text(self, content, pos, font_size, color):
        self.fonts.append(font_size)
        self.texts.append(content)

    def clear(self, *a, **k):
        pass

    circles = lines = line = clear


@pytest.mark.parametrize("size", [(48, 32), (120, 80), (240, 160), (333, 101), (800, 450), (1920, 400)])
@pytest.mark.parametrize("info_length", [0, 10, 90, 400])
def test_draw_frame_keeps_text_at_safe_font_sizes_and_ascii(size, info_length):
    lat, types, ends = _strip()
    info = ("residual = 1.2e-07 (settled) \u03b5 " * 20)[:info_length]
    bonds = (np.array([0]), np.array([1]), np.ones(1))
    # By type, and with a colour bar in the legend (--color-by).
    for scale in (None, render.ColorScale(np.linspace(0, 1e-3, lat.n), 0.0, 1e-3, "sum|f_ij|")):
        gui = _RecordingGui(size)
        render.draw_frame(gui, lat.positions, 1.0, types, ends, info, bonds=bonds, scale=scale)
        assert all(f >= render.MIN_FONT for f in gui.fonts), gui.fonts
        assert all(t.isascii() for t in gui.texts)
        if info_length:
            assert gui.texts and len(gui.texts[0]) <= max(info_length, 4)


@pytest.mark.parametrize(
    "columns, height, size",
    [(2, 2, (800, 450)), (2, 2, (64, 64)), (200, 3, (800, 450)), (40, 2, (300, 900)), (5, 80, (800, 300))],
)
def test_world_to_pixel_keeps_every_grain_inside_with_a_margin(columns, height, size):
    lat = Lattice(columns, height, diameter=1.0)
    view = render.fit_view(render.bounds_of(lat.positions, 1.0), size)
    lay = render.layout(size)
    m = lay["margin"]
    px = render.world_to_pixel(lat.positions, view)
    r = 0.5 * view.scale
    w, h = size
    assert np.all(px[:, 0] - r >= m - 1e-9) and np.all(px[:, 0] + r <= w - m + 1e-9)
    assert np.all(px[:, 1] - r >= lay["top"] + m - 1e-9) and np.all(px[:, 1] + r <= h - lay["bottom"] - m + 1e-9)
    # ... and uses the room: the assembly fills the box in one direction.
    used_w = px[:, 0].max() - px[:, 0].min() + 2 * r
    used_h = px[:, 1].max() - px[:, 1].min() + 2 * r
    assert used_w > w - 2 * m - 1 or used_h > h - lay["top"] - lay["bottom"] - 2 * m - 1
    # Isotropic: a grain one diameter to the right is one diameter of pixels away.
    one = render.world_to_pixel(np.array([[0.0, 0.0], [1.0, 1.0]]), view)
    assert np.isclose(one[1, 0] - one[0, 0], view.scale) and np.isclose(one[0, 1] - one[1, 1], view.scale)


def _bonds(positions):
    """Bond lines of an all-adhesive cluster from the engine's own pair law (no motion: no dashpot)."""
    x = np.asarray(positions, dtype=float)
    sim = taigran.Simulation([taigran.SystemSpec(x, np.full(len(x), A), taigran.Model())], dt=1e-3)
    return render.bond_lines(x, np.ones(len(x)), *sim.pair_forces(0))


def test_pair_force_sign_and_bond_colours(tmp_path):
    # Overlapping pair: contact wins (compression, f > 0). Pair slightly apart: binding (tension, f < 0).
    i, j, f = _bonds([[0.0, 0.0], [0.9, 0.0]])
    assert list(i) == [0] and list(j) == [1] and f[0] > 0
    assert np.isclose(f[0], 50.0 * 0.1 - 1e-2 / 0.9**2)  # k_r overlap - k1 / r^2, as the engine computes it
    _, _, f = _bonds([[0.0, 0.0], [1.05, 0.0]])
    assert f[0] < 0 and np.isclose(f[0], -1e-2 / 1.05**2)
    _, _, f = _bonds([[0.0, 0.0], [3.0, 0.0]])
    assert f.size == 0  # bound (every pair binds), but not a neighbour: not drawn
    pos = np.array([[0.0, 0.0], [0.9, 0.0], [0.0, 3.0], [1.05, 3.0]])
    bonds = _bonds(pos)
    path = tmp_path / "bonds.png"
    render.render_png(path, pos, np.ones(4), np.full(4, A), None, "", (300, 300), bonds=bonds)
    img = _read(path)
    for color in (render.TENSION, render.COMPRESSION):
        assert np.any(np.all(img == _rgb(color), axis=-1)), hex(color)


# ------------------------------------------------------------------ flags
def test_no_flags_no_observers():
    assert frame_obs.observers_from_args(_parse([])) == []
    assert frame_obs.observers_from_args(argparse.Namespace()) == []
    frame_obs.finish_observers([])


def test_gui_without_a_display_is_an_input_error_that_suggests_frames(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(InputError) as err:
        frame_obs.observers_from_args(_parse(["--gui"]))
    assert "no display" in str(err.value) and "--frames DIR" in str(err.value)


def test_gui_with_an_unusable_display_is_an_input_error(monkeypatch):
    monkeypatch.setenv("DISPLAY", ":4987")
    with pytest.raises(InputError) as err:
        frame_obs.observers_from_args(_parse(["--gui"]))
    assert "display" in str(err.value) and "--frames DIR" in str(err.value)


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--frames", "x", "--size", "800"], "--size"),
        (["--frames", "x", "--size", "10x10"], "--size"),
        (["--frames", "x", "--frame-every", "0"], "--frame-every"),
        (["--frames", "x", "--system", "-1"], "--system"),
        (["--gif"], "--gif"),
    ],
)
def test_bad_render_flags_are_input_errors(argv, field):
    with pytest.raises(InputError) as err:
        frame_obs.observers_from_args(_parse(argv))
    assert err.value.field == field


def test_cli_gui_without_display_exits_2_before_simulating(monkeypatch, capsys):
    from taigran import scene

    if "--gui" not in scene.build_parser().format_help():
        pytest.skip("taigran/scene.py does not add the render flags yet (add_render_arguments)")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(taigran, "run_scene", lambda *a, **k: pytest.fail("the simulation started"))
    assert scene.main(["strain", "--gui"]) == 2
    err = capsys.readouterr().err
    assert "no display" in err and "--frames" in err and "Traceback" not in err


# ------------------------------------------------------- on a real run
def _small_sim(strains=(0.0, 0.01)):
    taigran.backend.init(arch="cpu", precision="f64")
    scene = taigran.load_scene(
        "strain", ['assembly.config="000 10 100 10 000 00"', f"protocol.strains={list(strains)}"]
    )
    _, specs = protocols.strain_systems(scene)
    return taigran.Simulation(specs, dt=1e-3)


def test_frame_writer_on_a_real_run_writes_numbered_frames_and_a_gif(tmp_path):
    sim = _small_sim()
    out = tmp_path / "frames"
    args = _parse(
        [
            "--frames",
            str(out),
            "--frame-every",
            "100",
            "--size",
            "240x160",
            "--system",
            "1",
            "--bonds",
            "--gif",
        ]
    )
    obs = frame_obs.observers_from_args(args)
    assert len(obs) == 1 and obs[0].interval == 100
    protocols.drive(sim, 300, observers=obs, chunk=1000)
    frame_obs.finish_observers(obs)
    frame_obs.finish_observers(obs)  # twice is harmless
    frames = sorted(out.glob("frame_*.png"))
    assert [p.name for p in frames] == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    for p in frames:
        with Image.open(p) as im:
            assert im.size == (240, 160)
    # The strip is being stretched and shakes: consecutive frames differ.
    assert np.any(_read(frames[0]) != _read(frames[-1]))
    with Image.open(out / "movie.gif") as gif:
        assert gif.n_frames == 3 and gif.size == (240, 160)


def test_system_index_is_checked_against_the_batch(tmp_path):
    """--system is checked against the run's batch before any work; a stage with fewer systems (the strain
    scene's rest-length settle) is not drawn rather than failing the run."""
    with pytest.raises(InputError) as err:
        frame_obs.observers_from_args(_parse(["--frames", str(tmp_path), "--system", "2"]), systems=2)
    assert err.value.field == "--system" and "0 to 1" in str(err.value)
    sim = _small_sim()
    obs = frame_obs.observers_from_args(_parse(["--frames", str(tmp_path), "--system", "2"]))
    protocols.drive(sim, 100, observers=obs, chunk=100)
    assert not list(tmp_path.glob("frame_*.png"))


# ------------------------------------------------------------ live window
@pytest.fixture
def xvfb(monkeypatch):
    """A private X server; the test is skipped where Xvfb is missing or cannot start."""
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb is not installed (Debian: apt-get install -y xvfb)")
    r, w = os.pipe()
    try:
        proc = subprocess.Popen(
            [exe, "-displayfd", str(w), "-screen", "0", "640x480x24", "-nolisten", "tcp"],
            pass_fds=(w,),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    except OSError as exc:
        os.close(r)
        os.close(w)
        pytest.skip(f"Xvfb cannot start: {exc}")
    os.close(w)
    # Xvfb writes the display number, then "\n", in two writes, and dies if the pipe
    # is closed in between: read up to the newline before closing it.
    got = b""
    try:
        while not got.endswith(b"\n"):
            ready, _, _ = select.select([r], [], [], 10.0)
            chunk = os.read(r, 64) if ready else b""
            if not chunk:
                break
            got += chunk
    finally:
        os.close(r)
    number = got.decode().strip()
    if not number.isdigit() or proc.poll() is not None:
        proc.kill()
        proc.wait()
        pytest.skip("Xvfb could not start (no display number within 10 s)")
    monkeypatch.setenv("DISPLAY", f":{number}")
    yield f":{number}"
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def test_live_window_follows_a_run_and_closing_it_stops_the_run(xvfb):
    sim = _small_sim()
    obs = frame_obs.observers_from_args(_parse(["--gui", "--frame-every", "50", "--size", "320x200"]))
    window = obs[0].observer
    assert isinstance(window, frame_obs.LiveWindow) and window.gui is not None
    calls = []

    def close_after_three(sim, progress):
        calls.append(progress.step)
        if len(calls) == 3:
            window.gui.running = False  # what the window manager's close button does

    try:
        finished = protocols.drive(sim, 10_000, observers=obs + [taigran.Attached(close_after_three, 50)], chunk=50)
    finally:
        frame_obs.finish_observers(obs)
    assert finished is False  # the window asked the run to stop
    assert int(sim.st.steps.to_numpy().max()) == 200  # three frames, then the stop at the fourth call
    assert window.gui is None and window.stopped


# ------------------------------------------- magnified displacement, colour by value
def _frame(sim, tmp_path, name, *flags, system=1, size="400x200"):
    """One frame of ``sim`` through the flags, as the CLI builds it: (image, writer)."""
    obs = frame_obs.observers_from_args(
        _parse(["--frames", str(tmp_path / name), "--size", size, "--system", str(system), *flags])
    )
    writer = obs[0].observer
    writer(sim)
    frame_obs.finish_observers(obs)
    return _read(writer.paths[0]), writer


def test_magnify_1_and_color_by_type_give_the_same_pixels_as_no_flags(tmp_path):
    sim = _small_sim()
    plain, _ = _frame(sim, tmp_path, "plain", "--bonds")
    one, w = _frame(sim, tmp_path, "one", "--bonds", "--magnify", "1", "--color-by", "type")
    assert w.magnify == 1.0 and w.color_by == "type"
    assert np.array_equal(plain, one)


def test_the_reference_of_a_strained_strip_is_its_unstrained_lattice():
    sim = _small_sim()
    lat = Lattice(6, 3)  # the strip of "000 10 100 10 000 00"
    for k in (0, 1):
        ref = frame_obs.reference_positions(sim, k, sim.positions()[k])
        assert np.allclose(ref, lat.positions)
    # Not a strip (no end columns): the spec's own start.
    x = np.array([[0.0, 0.0], [0.9, 0.0], [4.0, 4.0]])
    free = taigran.Simulation([taigran.SystemSpec(x, np.full(3, A), taigran.Model())], dt=1e-3)
    assert np.array_equal(frame_obs.reference_positions(free, 0, x + 1), x)


def _ring_columns(img, size):
    """Mean pixel column of the end rings left and right of the frame's middle, inside the drawing box."""
    lay = render.layout(size)
    box = img[lay["top"] + lay["margin"] : size[1] - lay["bottom"] - lay["margin"]]
    rows, cols = np.nonzero(np.all(box == _rgb(render.END_RING), axis=-1))
    mid = size[0] / 2
    return cols[cols < mid].mean() + 0.5, cols[cols > mid].mean() + 0.5


def test_magnify_100_draws_the_end_column_100_times_its_displacement_away(tmp_path):
    sim = _small_sim()  # system 1: strain 0.01, the right end column held 0.01 L0 out
    size = (400, 200)
    runs = {}
    for m in (1, 100):
        img, w = _frame(sim, tmp_path, f"m{m}", "--magnify", str(m))
        left, right = (((c - w.view.x0) / w.view.scale) for c in _ring_columns(img, size))
        runs[m] = (left, right, w)
    ref, pos = runs[1][2].reference, sim.positions()[1]
    ends = sim.systems[1].end
    u = (pos[ends == RIGHT_END, 0] - ref[ends == RIGHT_END, 0]).mean()  # the left end stays put
    assert np.isclose(u, 0.01 * Lattice(6, 3).L0)
    span = {m: r - l for m, (l, r, _) in runs.items()}  # end to end, world units, read off the pixels
    assert np.isclose(span[1], Lattice(6, 3).L0 + u, rtol=0.02)
    assert np.isclose(span[100] - span[1], 99 * u, rtol=0.03), (span, u)
    # In pixels of the magnified frame's own scale: the end column is ~99 u x scale further out.
    w100 = runs[100][2]
    assert (span[100] - span[1]) * w100.view.scale > 0.97 * 99 * u * w100.view.scale
    # The view fits the magnified strip: it is still whole inside the frame.
    shown = render.magnified(pos, ref, 100.0)
    px = render.world_to_pixel(shown, w100.view)
    assert px[:, 0].min() > 0 and px[:, 0].max() < size[0]


def test_the_text_line_states_the_magnification(tmp_path):
    sim = _small_sim()
    frame = frame_obs._SystemFrames((400, 200), 1, magnify=100)._read(sim)
    assert frame["info"].startswith("x 100 displacement")
    assert "displacement" not in frame_obs._SystemFrames((400, 200), 1)._read(sim)["info"]
    assert "x 2.5 displacement" in render.info_line(0.0, magnify=2.5)


@pytest.mark.parametrize("value", ["0.5", "nan", "inf", "-3", "abc", "0"])
def test_bad_magnify_is_refused_with_exit_2_before_any_work(value, tmp_path, monkeypatch, capsys):
    from taigran import scene

    with pytest.raises(InputError) as err:
        frame_obs.observers_from_args(_parse(["--frames", str(tmp_path / "f"), "--magnify", value]))
    assert err.value.field == "--magnify"
    monkeypatch.setattr(taigran, "run_scene", lambda *a, **k: pytest.fail("the simulation started"))
    out = tmp_path / "frames"
    assert scene.main(["strain", "--frames", str(out), "--magnify", value]) == 2
    err = capsys.readouterr().err
    assert "--magnify" in err and ">= 1" in err and "Traceback" not in err
    assert not out.exists()


def test_bad_color_by_is_an_input_error():
    with pytest.raises(InputError) as err:
        frame_obs.observers_from_args(_parse(["--frames", "x", "--color-by", "speed"]))
    assert err.value.field == "--color-by" and "displacement" in str(err.value)


def _pixel(img, point, view):
    col, row = render.world_to_pixel(np.asarray(point, dtype=float), view)[0]
    return tuple(int(v) for v in img[int(row), int(col)])


def test_color_by_displacement_tells_a_displaced_grain_from_an_undisplaced_one(tmp_path):
    sim = _small_sim()
    img, w = _frame(sim, tmp_path, "disp", "--color-by", "displacement")
    pos, ends = sim.positions()[1], sim.systems[1].end
    left, right = np.flatnonzero(ends == LEFT_END)[0], np.flatnonzero(ends == RIGHT_END)[0]
    still, moved = _pixel(img, pos[left], w.view), _pixel(img, pos[right], w.view)
    assert still == _rgb(int(render.colormap([0.0], 0.0, 1.0)[0]))  # the left end has not moved: the low end
    assert moved == _rgb(int(render.colormap([1.0], 0.0, 1.0)[0]))  # the right end moved most: the top
    # The colour bar is drawn in the legend band, with its top colour.
    band = img[200 - render.layout((400, 200))["bottom"] :]
    assert np.any(np.all(band == moved, axis=-1))


def test_color_by_force_tells_a_loaded_grain_from_an_unloaded_one(tmp_path):
    # Grains 0 and 1 overlap (contact); grain 2 is beyond the binding cutoff: it carries nothing.
    x = np.array([[0.0, 0.0], [0.9, 0.0], [4.0, 0.0]])
    sim = taigran.Simulation([taigran.SystemSpec(x, np.full(3, A), taigran.Model(cutoff=2.0))], dt=1e-3)
    loads = render.grain_loads(3, *sim.pair_forces(0))
    assert loads[0] > 0 and loads[1] > 0 and loads[2] == 0
    img, w = _frame(sim, tmp_path, "force", "--color-by", "force", system=0, size="300x160")
    loaded, free = _pixel(img, x[0], w.view), _pixel(img, x[2], w.view)
    assert loaded != free
    assert free == _rgb(int(render.colormap([0.0], 0.0, 1.0)[0]))
    assert loaded == _rgb(int(render.colormap([1.0], 0.0, 1.0)[0]))


def test_colormap_runs_dark_to_yellow_and_marks_nan():
    c = render.colormap([0.0, 0.5, 1.0, 2.0, np.nan], 0.0, 1.0)
    assert c[0] == 0x440154 and c[2] == 0xFDE725 and c[3] == c[2] and c[4] == render.UNKNOWN_COLOR
    assert np.all(render.colormap([3.0, 4.0], 1.0, 1.0) == 0x440154)  # an empty range: all low
    x = np.random.default_rng(0).random((4, 2))
    assert render.magnified(x, x + 1, 1.0) is x  # M = 1: the positions themselves, bit for bit
    assert np.allclose(render.magnified(x, x - 0.01, 10.0), x - 0.01 + 0.1)
