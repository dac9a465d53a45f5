"""Rough edges of the scene command line and its input checks (issue 25): a Ctrl-C during start-up, a
bad kernel cache folder, checkpoints too frequent to pay off, a lattice the memory cannot hold, an
error line that stays short, scene.name as a folder name, a closed stdout, drawing flags with nothing
to draw.

Child processes only where a real process is the point (a signal, a pipe, the environment of a fresh
start); each is refused or stopped before Taichi compiles anything.
"""

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

from taigran import backend, estimate, interrupts, scene
from taigran.config import load_scene
from taigran.errors import InputError

ROOT = Path(__file__).resolve().parent.parent


def child_env(**extra) -> dict:
    env = {**os.environ, "TI_SKIP_VERSION_CHECK": "ON", "TAIGRAN_CACHE_DIR": str(ROOT / ".ticache"), **extra}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


# ------------------------------------------------------------------ 1. Ctrl-C during start-up
@pytest.mark.parametrize("delay", [0.0, 0.1, 0.25])
def test_a_ctrl_c_during_the_imports_exits_130_with_one_line(delay, tmp_path):
    """SIGINT while NumPy and Taichi are being imported: exit 130, "interrupted", no traceback.

    -X importtime reports each import as it finishes: the signal is sent ``delay`` s after the first
    NumPy module is in, so it lands inside the package's import however fast or loaded the machine is.
    """
    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-X", "importtime", "-m", "taigran.scene", "strain", "--quiet", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(),
        cwd=tmp_path,
    )
    seen = []
    try:
        for line in p.stderr:
            seen.append(line)
            if "numpy" in line:
                break
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        rest_out, rest_err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    err = "".join(seen) + rest_err
    shown = f"rc={p.returncode}\n{err[-3000:]}"
    assert p.returncode == 130, shown
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, shown
    assert "taigran: interrupted" in err, shown
    assert not out.exists(), shown  # stopped before it claimed its folder: nothing to resume


@pytest.mark.parametrize(
    ("orig_argv", "cli"),
    [
        (["python", "-m", "taigran.scene", "strain"], True),
        (["python", "-X", "importtime", "-u", "-m", "taigran.scene"], True),
        (["python", "-mtaigran.scene", "--list"], True),
        (["python", "/usr/local/bin/taigran", "--list"], True),
        (["python", "-m", "taigran.sweep", "x.toml"], False),
        (["python", "-m", "pytest", "tests"], False),
        (["python", "-c", "import taigran"], False),
        (["python", "script.py"], False),
        (["python"], False),
    ],
)
def test_only_the_scene_command_line_holds_signals_at_import(orig_argv, cli):
    assert interrupts.started_as_cli(orig_argv) is cli


def test_an_import_in_another_process_keeps_pythons_own_ctrl_c():
    """A library import (here: pytest's) installs nothing: Ctrl-C raises KeyboardInterrupt as usual."""
    assert signal.getsignal(signal.SIGINT) is not interrupts._early_handler
    assert interrupts.release_early() is False


# ------------------------------------------------------------------ 2. TAIGRAN_CACHE_DIR
def test_a_cache_dir_under_a_file_is_exit_2_naming_the_variable(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder\n")
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "taigran.scene", "strain", "--quiet", "--out", str(out)],
        capture_output=True,
        text=True,
        env=child_env(TAIGRAN_CACHE_DIR=str(blocker / "cache")),
        cwd=tmp_path,
        timeout=120,
    )
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "TAIGRAN_CACHE_DIR" in lines[0] and str(blocker / "cache") in lines[0], p.stderr
    assert "internal error" not in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()  # the folder it claimed is given back


def test_the_cache_folder_is_checked_before_taichi_is_touched(tmp_path, monkeypatch):
    blocker = tmp_path / "f"
    blocker.write_text("x")
    monkeypatch.setenv("TAIGRAN_CACHE_DIR", str(blocker / "sub"))
    with pytest.raises(InputError) as err:
        backend.prepare_cache_dir()
    assert err.value.field == "TAIGRAN_CACHE_DIR" and "Not a directory" in str(err.value)
    with pytest.raises(InputError) as err:
        backend.prepare_cache_dir(blocker)  # the API's cache_dir, named as such
    assert err.value.field == "cache_dir"
    monkeypatch.setenv("TAIGRAN_CACHE_DIR", str(tmp_path / "new" / "cache"))
    assert backend.prepare_cache_dir() == tmp_path / "new" / "cache" and (tmp_path / "new" / "cache").is_dir()


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into a read-only folder")
def test_an_unwritable_cache_dir_is_refused(tmp_path, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    monkeypatch.setenv("TAIGRAN_CACHE_DIR", str(ro))
    try:
        with pytest.raises(InputError) as err:
            backend.prepare_cache_dir()
    finally:
        ro.chmod(0o700)
    assert err.value.field == "TAIGRAN_CACHE_DIR"


# ------------------------------------------------------------------ 3. checkpoints too frequent
def _checkpoint_warnings(sets):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        estimate.warn_if_long(load_scene("strain", sets), threads=2)
    return [w for w in caught if issubclass(w.category, estimate.CheckpointCostWarning)]


def test_a_tiny_checkpoint_interval_is_warned_of_in_one_line_with_a_longer_one():
    (w,) = _checkpoint_warnings(["output.checkpoint_every=100"])
    text = str(w.message)
    assert "\n" not in text and "output.checkpoint_every = 100 steps" in text
    assert "each costs ~" in text and "every " in text and '"10min"' in text
    # The interval it proposes is long enough not to be warned of itself.
    at_least = int(text.split("checkpoint every ")[1].split(" steps")[0].replace(",", ""))
    assert at_least > 100
    assert _checkpoint_warnings([f"output.checkpoint_every={at_least}"]) == []
    (w,) = _checkpoint_warnings(['output.checkpoint_every="1s"'])
    assert 'output.checkpoint_every = "1s"' in str(w.message)


@pytest.mark.parametrize("interval", [None, '"10min"', '"off"', "1000000000"])
def test_the_default_and_long_intervals_are_not_warned_of(interval):
    assert _checkpoint_warnings([] if interval is None else [f"output.checkpoint_every={interval}"]) == []


def test_no_checkpoint_warning_for_a_run_that_writes_no_folder():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        estimate.warn_if_long(load_scene("strain", ["output.checkpoint_every=100"]), threads=2, checkpoints=False)
    assert not [w for w in caught if issubclass(w.category, estimate.CheckpointCostWarning)]


# ------------------------------------------------------------------ 4. memory, and short error lines
BIG = ["assembly.columns=40000", "assembly.rows=1000"]


def test_a_lattice_the_memory_cannot_hold_is_refused_with_the_estimate_and_the_limit():
    s = load_scene("block", BIG)
    systems, grains, needed = estimate.memory_needed(s)
    assert grains == 39_980_000 and systems == len(s.protocol.strains)
    assert needed == pytest.approx(estimate.BASE_BYTES + systems * grains * estimate.BYTES_PER_GRAIN)
    with pytest.raises(InputError) as err:
        estimate.check_memory(s, available=(8e9, "MemAvailable in /proc/meminfo"))
    text = str(err.value)
    assert "assembly.columns x assembly.rows" in text and "(40000, 1000)" in text
    assert estimate.format_bytes(needed) in text and "8 GB is available" in text and "MemAvailable" in text
    assert needed > 100e9
    fit = estimate.largest_batch(8e9)
    assert f"enough for ~{fit:,} grains" in text
    per, base = estimate.BYTES_PER_GRAIN, estimate.BASE_BYTES
    assert base + fit * per <= 8e9 < base + (fit + 1) * per
    estimate.check_memory(s, available=(needed * 1.01, "test"))  # what fits is not refused
    estimate.check_memory(load_scene("block"))  # the shipped scene fits this machine
    kind, where = estimate.available_memory()
    assert kind > 0 and where


def test_the_cli_refuses_it_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(estimate, "available_memory", lambda: (8e9, "MemAvailable in /proc/meminfo"))
    out = tmp_path / "run"
    t0 = time.perf_counter()
    assert scene.main(["block", "--quiet", "--out", str(out), "--set", *BIG]) == 2
    assert time.perf_counter() - t0 < 10  # the batch is counted, not built (a 40 MB bitstring per system)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "memory can hold" in err[0] and "GB" in err[0]
    assert not out.exists()


def test_an_error_line_stays_short(capsys):
    """columns = 100000 against the scene's 15-bit config: the bitstring in the message is cut."""
    with pytest.raises(InputError) as err:
        load_scene("strain", ["assembly.columns=100000"])
    text = str(err.value)
    assert len(text) < 1500 and "\u2026" in text and text.startswith(str(ROOT / "scenes" / "strain.toml"))
    assert len(err.value.valid) > 100_000  # the attribute keeps the whole text
    assert scene.main(["strain", "--set", "assembly.columns=100000"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and len(lines[0]) < 1500


def test_shortened_text_keeps_both_ends():
    from taigran.errors import shorten

    assert shorten("abc", 10) == "abc"
    cut = shorten("x" * 50 + "(did you mean 'strain'?)" + "y" * 1000 + " END", 100)
    assert len(cut) == 100 and cut.startswith("x" * 50) and cut.endswith(" END") and "\u2026" in cut
    e = InputError("f", "v" * 10_000, "w" * 10_000 + " then the hint")
    assert len(str(e)) < 1200 and str(e).endswith("then the hint")


# ------------------------------------------------------------------ 5. scene.name is a folder name
@pytest.mark.parametrize("name", ["../../x", "a/b c", "..", ".", "", "   ", "a\\\\b", "n" * 201])
def test_a_scene_name_that_is_not_a_folder_name_is_refused(name, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert scene.main(["strain", "--quiet", "--set", f'scene.name="{name}"']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scene.name" in err[0] and "--out" not in err[0], err
    assert list(tmp_path.iterdir()) == []  # no runs/ folder, nothing written anywhere near it


@pytest.mark.parametrize("name", ["my run", "strain-2", "caf\u00e9", "a.b"])
def test_a_folder_name_is_accepted(name):
    assert load_scene("strain", [f'scene.name="{name}"']).scene.name == name


# ------------------------------------------------------------------ 6. a closed stdout
@pytest.mark.parametrize("command", [["-m", "taigran.scene", "--list"], ["-c", "SCRIPT", "--list"]])
def test_list_into_a_closed_pipe_is_quiet(command):
    """The reader closes the pipe before anything is written (``taigran --list | head -3`` at its worst)."""
    if command[0] == "-c":  # the console script, as pip writes it, without depending on where pip put it
        command = ["-c", "import sys; sys.argv[0] = 'taigran'; from taigran.scene import _main_and_release; "
                   "sys.exit(_main_and_release())", "--list"]  # fmt: skip
    p = subprocess.Popen([sys.executable, *command], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=child_env())
    p.stdout.close()
    err = p.stderr.read().decode()
    rc = p.wait(timeout=120)
    p.stderr.close()
    assert rc in (0, scene.EXIT_BROKEN_PIPE), err
    assert "Traceback" not in err and "BrokenPipe" not in err and "Exception ignored" not in err, err


def test_list_into_a_pipe_read_one_line_then_closed():
    p = subprocess.Popen(
        [sys.executable, "-m", "taigran.scene", "--list"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        env=child_env(),
    )  # fmt: skip
    first = p.stdout.readline()
    p.stdout.close()
    err = p.stderr.read().decode()
    rc = p.wait(timeout=120)
    p.stderr.close()
    assert first.strip() and rc in (0, scene.EXIT_BROKEN_PIPE) and "Traceback" not in err, err


# ------------------------------------------------------------------ 7. drawing flags without anything to draw
@pytest.mark.parametrize(("flag", "value"), [("--magnify", "10"), ("--color-by", "force"), ("--magnify", "1")])
def test_a_drawing_flag_without_frames_or_gui_is_refused(flag, value, tmp_path, capsys):
    out = tmp_path / "run"
    assert scene.main(["strain", "--quiet", "--out", str(out), flag, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0] and "--frames" in err[0], err
    assert not out.exists()


def test_drawing_flags_with_frames_are_taken():
    from taigran.observers import frames

    p = scene.build_parser()
    args = p.parse_args(["strain", "--frames", "f", "--magnify", "10", "--color-by", "force"])
    (attached,) = frames.observers_from_args(args)
    assert attached.observer.magnify == 10.0 and attached.observer.color_by == "force"
    assert frames.observers_from_args(p.parse_args(["strain"])) == []


def test_help_still_runs_and_names_the_flags(capsys):
    with pytest.raises(SystemExit) as done:
        scene.main(["--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert "--magnify" in text and "--color-by" in text and "--list" in text


def test_frames_and_a_trajectory_of_a_system_past_the_rest_stage_draw_the_strain_stage(tmp_path, capsys):
    """The default strain scene settles one free-ended strip first (its rest length), then its four strains:
    --system 3 exists only in the second stage, which is what the frames and the trajectory hold."""
    out, frames, traj = tmp_path / "run", tmp_path / "frames", tmp_path / "traj"
    rc = scene.main(["strain", "--quiet", "--out", str(out), "--system", "3", "--frames", str(frames),
                     "--frame-every", "2000", "--traj", str(traj), "--traj-every", "2000", "--traj-format", "xyz",
                     "--set", "output.plot=false"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    pngs, xyz = sorted(frames.glob("frame_*.png")), sorted(traj.glob("*.xyz"))
    assert pngs and xyz
    # Every frame is system 3's strip, held at its length L[3] (end columns fixed in x): the box is L + D wide.
    import json

    L3 = json.loads((out / "results.json").read_text())["L"][3]
    widths = [float(f.read_text().splitlines()[1].split('Lattice="')[1].split()[0]) for f in xyz]
    assert all(abs(w - (L3 + 1.0)) < 1e-9 for w in widths), (L3, widths)
