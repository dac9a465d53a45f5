"""Periodic checkpoints and scene.toml: a run killed without warning resumes to the same bits, a
checkpoint never changes a number, a write cut short leaves the previous checkpoint whole, and every
run folder's scene.toml reruns it.

Bit for bit means every number of results.json but the ones that describe the run (``TIMING``).
"""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from test_interrupts import ENV, REPO, TIMING, FakeClock, FakeStepper

import taigran
from taigran import config, interrupts, io, runner
from taigran.errors import InputError
from taigran.observers import Attached
from taigran.run import drive

DESCRIBES = TIMING | {"checkpoints_written"}
# Two grains 2,000 D apart: 2 million steps of 8 systems, under a second of stepping (4 checkpoints at 500,000).
LONG_COLLIDE = ["protocol.gap=2000", "protocol.t_final=2500"]
CASES = {
    # MD, the whole run one drive. Each case gets 2 to 4 checkpoints: each costs a save and an engine
    # built again, and a second one is all that resuming from a resumed run needs.
    "collide": ("collide", ["protocol.gap=20", "output.checkpoint_every=6000"]),
    # MD with settle checks every check_every steps of each system's own count (from the lattice: the rest
    # stage is strain_rest_fire's)
    "strain_md": (
        "strain",
        ["protocol.strains=[-2e-4,0.0]", "protocol.strain_origin=lattice", "output.checkpoint_every=9000"],
    ),
    # the rest stage (redone on resume: no checkpoint inside it), then FIRE resumed mid-run
    "strain_rest_fire": (
        "strain",
        [
            "protocol.strains=[-2e-4,0.0]",
            "protocol.strain_origin=rest",
            "protocol.settle=fire",
            "output.checkpoint_every=90",
        ],
    ),
    # the rest stage, then FIRE rounds: a checkpoint only between rounds, a resume skips the rest stage
    "pull": (
        "pull",
        ['assembly.configs=["000 10 100 10 000 00"]', "protocol.max_strain=0.004", "output.checkpoint_every=2000"],
    ),
    # the dynamic pull: MD with the end at a set speed, resumed mid-run with its sampler's curves
    "pull_dynamic": (
        "pull_rate",
        ["protocol.speeds=[1e-4, 3e-5]", "protocol.max_strain=2e-3", "output.checkpoint_every=5000"],
    ),  # fmt: skip
    # the rest stage, then MD settles with friction: a checkpoint only between settles, the engine's state (the
    # contacts' displacements) carried in it
    "cycle": ("cycle", ["protocol.cycles=1", "protocol.increments=2", "output.checkpoint_every=20000"]),
    # the rest stage, the start point settled, then MD with the end at a set rate, resumed mid-leg
    "cycle_rate": (
        "cycle",
        [
            "protocol.cycles=1",
            "protocol.increments=4",
            "protocol.rate=2e-5",
            "protocol.move=end",
            "output.checkpoint_every=3000",
        ],
    ),  # fmt: skip
    # the rest stage, then the hold in MD with friction, resumed mid-run with its sampled F series
    "relax": ("relax", ["protocol.t_hold=40", "output.checkpoint_every=2500"]),
    # packings of unequal grains made again on resume (seeded), then FIRE resumed mid-run
    "pack": (
        "pack",
        [
            "protocol.grains=60",
            "protocol.width=8.0",
            "protocol.seeds=[0, 1]",
            "model.cutoff=2.5",
            "output.checkpoint_every=2000",
        ],
    ),  # fmt: skip
    # the servo wall's MD, resumed mid-run: the walls' anchors (the servo's last velocities) in the engine's state
    "confined": (
        "confined",
        ["protocol.pressures=[3e-3, 1e-2]", "protocol.strains=[-7e-4, -6e-4]", "output.checkpoint_every=4000"],
    ),  # fmt: skip
}


def _physics(folder: Path) -> dict:
    data = json.loads((folder / "results.json").read_text())
    return {k: v for k, v in data.items() if k not in DESCRIBES}


def _run(name: str, sets: list[str], out: Path) -> runner.RunRecord:
    return taigran.run_scene(name, [*sets, "output.plot=false"], out=out)


# ------------------------------------------------------------------ the same bits with checkpoints
@pytest.mark.parametrize("case", list(CASES))
def test_periodic_checkpoints_change_no_number(tmp_path, case):
    name, sets = CASES[case]
    on = _run(name, sets, tmp_path / "on")
    off = _run(name, [*sets, "output.checkpoint_every=off"], tmp_path / "off")
    assert on.checkpoints_written >= 2 and off.checkpoints_written == 0
    assert json.loads((tmp_path / "on" / "results.json").read_text())["checkpoints_written"] == on.checkpoints_written
    assert _physics(tmp_path / "on") == _physics(tmp_path / "off")
    assert not (tmp_path / "on" / runner.CHECKPOINT).exists()  # removed once the run completed
    assert "scene.toml" in {e["path"] for e in json.loads((tmp_path / "on" / runner.MANIFEST).read_text())["files"]}


def test_observers_see_every_step_they_would_without_checkpoints(tmp_path):
    """A checkpoint falls after the chunk's observers, and the resume calls none at that step again:
    a frame writer sees the same steps, none lost, none twice."""
    seen = {"on": [], "off": []}
    for key, every in (("on", "output.checkpoint_every=4500"), ("off", "output.checkpoint_every=off")):
        watch = Attached(lambda sim, p, key=key: seen[key].append(p.step), 500)
        record = taigran.run_scene("collide", ["protocol.gap=20", every], out=tmp_path / key, observers=[watch])
        if key == "on":
            written = record.checkpoints_written
    assert len(seen["on"]) > 10 and seen["on"] == seen["off"]
    assert written >= 2  # a checkpoint on an observer's step (4,500 = 9 x 500)


def test_a_checkpoint_falls_only_outside_a_stage_a_resume_redoes_or_at_its_start():
    """Step-counted, on its step; inside ``redone_on_resume`` only before the first chunk, never after
    (a resume would redo it: an interval shorter than the stage would loop); never before any progress."""
    clock = lambda: 0.0  # noqa: E731
    plan = interrupts.Schedule(steps=10, clock=clock)
    with interrupts.schedule(plan):
        stepper = FakeStepper(FakeClock(), B=1)
        with pytest.raises(interrupts.CheckpointDue) as due:
            drive(stepper, 100, chunk=7)
        assert due.value.state["sim"]["n"].tolist() == [10] and sum(stepper.chunks) == 10
        assert not interrupts.checkpoint_due(at_start=True)  # outside a stage: only after a chunk
        with interrupts.redone_on_resume():
            assert interrupts.checkpoint_due(at_start=True)
            with pytest.raises(interrupts.CheckpointDue):
                drive(FakeStepper(stepper.clock, B=1), 100, chunk=7)
            plan.restart()
            plan.count(1)
            inside = FakeStepper(stepper.clock, B=1)
            drive(inside, 100, chunk=7)  # falls due at step 9 of it: it runs to its end all the same
            assert sum(inside.chunks) == 100 and plan.due()
        plan.restart()
        assert not plan.due()  # nothing stepped since the last checkpoint: not yet, whatever the interval


# ------------------------------------------------------------------ killed without warning
def test_a_run_killed_by_sigkill_resumes_from_its_last_checkpoint_to_the_same_bits(tmp_path):
    # The uninterrupted run first, in a child: its exit writes the kernel cache, which the killed run and
    # the resumed one (each a process of its own) then load instead of compiling again.
    whole = subprocess.run([sys.executable, "-m", "taigran.scene", "collide", "--quiet", "--set", *LONG_COLLIDE,
                            "output.checkpoint_every=off", "output.plot=false", "--out", str(tmp_path / "whole")],
                           capture_output=True, text=True, env=ENV, cwd=REPO, timeout=300)  # fmt: skip
    assert whole.returncode == 0, whole.stderr
    out = tmp_path / "killed"
    sets = [*LONG_COLLIDE, "output.checkpoint_every=500000", "output.plot=false"]
    cmd = [sys.executable, "-m", "taigran.scene", "collide", "--quiet", "--set", *sets, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV, cwd=REPO)
    try:
        deadline = time.monotonic() + 120
        while not (out / runner.CHECKPOINT).exists():
            assert proc.poll() is None, f"the run ended before a checkpoint: {proc.stderr.read().decode()}"
            assert time.monotonic() < deadline, "no checkpoint within 120 s"
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not (out / "results.json").exists()  # a periodic checkpoint writes the checkpoint and scene.toml only
    scene, state = runner.load_checkpoint(out)
    assert state["checkpoints_written"] >= 1 and (out / "scene.toml").is_file()
    resumed = subprocess.run([sys.executable, "-m", "taigran.scene", "--quiet", "--resume", str(out)],
                             capture_output=True, text=True, env=ENV, cwd=REPO, timeout=300)  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    assert not (out / runner.CHECKPOINT).exists()
    assert json.loads((out / "results.json").read_text())["checkpoints_written"] > state["checkpoints_written"]
    assert _physics(out) == _physics(tmp_path / "whole")


_CUT_SHORT = """
import sys, time
from pathlib import Path
import numpy as np
from taigran import runner
out = Path(sys.argv[1])
runner.save_checkpoint(out, {"sim": {"r": np.arange(6.0)}, "meta": {"round": 1}})
def slow_savez(fh, **arrays):  # half a file, then the process hangs until it is killed
    fh.write(b"PK" + b"x" * 1000)
    fh.flush()
    time.sleep(120)
np.savez = slow_savez
runner.save_checkpoint(out, {"sim": {"r": np.arange(6.0) + 1}, "meta": {"round": 2}})
"""


def test_a_checkpoint_write_cut_short_by_sigkill_leaves_the_previous_one_whole(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", _CUT_SHORT, str(tmp_path)], env=ENV, cwd=REPO)
    try:
        deadline = time.monotonic() + 60
        first_done = lambda: (tmp_path / runner.CHECKPOINT).exists()  # noqa: E731 - the first one's temp file is gone
        while not (first_done() and any(p.name.endswith(".tmp") and p.stat().st_size > 0 for p in tmp_path.iterdir())):
            assert proc.poll() is None and time.monotonic() < deadline, "the second write never started"
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with np.load(tmp_path / runner.CHECKPOINT) as z:  # the first checkpoint, intact
        assert z["sim_r"].tolist() == list(np.arange(6.0)) and json.loads(str(z["meta"])) == {"round": 1}
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # the cut write: only a temp file
    assert runner._listing(tmp_path).keys() == {runner.CHECKPOINT}  # which no manifest or --force ever lists


def test_a_periodic_checkpoint_that_cannot_be_written_is_warned_of_and_the_run_goes_on(tmp_path, monkeypatch, capsys):
    def full_disk(out_dir, state, scene=None):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(runner, "save_checkpoint", full_disk)
    record = _run(*CASES["collide"], tmp_path / "o")
    assert record.checkpoints_written == 0 and "could not write a periodic checkpoint" in capsys.readouterr().err
    _run("collide", ["protocol.gap=20", "output.checkpoint_every=off"], tmp_path / "off")
    assert _physics(tmp_path / "o") == _physics(tmp_path / "off")


# ------------------------------------------------------------------ output.checkpoint_every
@pytest.mark.parametrize("value", ["0", "-5", "1.5", "true", '"0s"', '"-1min"', '"60"', '"5sec"', '"soon"', '"infs"'])
def test_a_bad_checkpoint_interval_is_refused_naming_the_field(value):
    with pytest.raises(InputError) as err:
        config.load_scene("collide", [f"output.checkpoint_every={value}"])
    assert err.value.field == "output.checkpoint_every"


def test_a_checkpoint_interval_is_steps_or_wall_time_or_off():
    read = config.checkpoint_interval
    assert read(5000) == (5000, None) and read("90s") == (None, 90.0) and read("10min") == (None, 600.0)
    assert read("1.5h") == (None, 5400.0) and read("off") == (None, None)
    assert config.load_scene("collide").output.checkpoint_every == "10min"  # the default


def test_the_cli_refuses_a_bad_interval_with_exit_2_before_any_work(tmp_path):
    p = subprocess.run([sys.executable, "-m", "taigran.scene", "collide", "--set", "output.checkpoint_every=5sec",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, env=ENV, cwd=REPO)  # fmt: skip
    assert p.returncode == 2 and "output.checkpoint_every" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ scene.toml
@pytest.mark.parametrize("name", config.scene_names())
def test_scene_toml_round_trips_every_shipped_scene(name):
    data = config.load_scene(name).to_dict()
    back = tomllib.loads(config.scene_toml(data, "a header\nof two lines"))
    assert config.scene_from_dict(back).to_dict() == data


def test_scene_toml_round_trips_overrides_and_every_float_exactly():
    floats = [0.1, 1 / 3, 5e-324, 1.7976931348623157e308, -0.0, 1e16, 2.5e-17, math.inf, -math.inf, math.nan]
    sets = [
        "model={k_r=60.123456789012345, k_v=0.25}",
        "protocol.strains=[0,1e-17,0.30000000000000004]",
        'scene.description="quote \\" tab \\t é \\u007f"',
        "protocol.tolerances_raised_from={force_tol=1e-9}",
    ]
    data = config.load_scene("strain", sets).to_dict()
    assert config.scene_from_dict(tomllib.loads(config.scene_toml(data))).to_dict() == data
    back = tomllib.loads(config.scene_toml({"t": {"x": floats, "n": {"deep key": {"y": 2**62}}}}))["t"]
    bits = lambda v: struct.pack("<d", v)  # noqa: E731
    assert [bits(v) for v in back["x"][:-1]] == [bits(v) for v in floats[:-1]] and math.isnan(back["x"][-1])
    assert back["n"] == {"deep key": {"y": 2**62}}


def test_every_run_folder_has_its_scene_toml_and_rerunning_it_gives_the_same_bits(tmp_path):
    sets = ["protocol.gap=0.5", "protocol.phases=3", "model={k_v=0.25}", f"output.dir={tmp_path / 'first'}"]
    first = taigran.run_scene("collide", sets)
    toml_path = first.out_dir / "scene.toml"
    listed = {e["path"]: e for e in json.loads((first.out_dir / runner.MANIFEST).read_text())["files"]}
    assert listed["scene.toml"]["sha256"] == io.sha256_file(toml_path)
    again = config.load_scene(str(toml_path))
    assert again.output.dir == ""  # a rerun gets a new folder, never the first run's
    original = first.scene.to_dict()
    original["output"]["dir"] = ""
    assert again.to_dict() == original
    taigran.run_scene(str(toml_path), out=tmp_path / "rerun")
    assert _physics(tmp_path / "rerun") == _physics(first.out_dir)
