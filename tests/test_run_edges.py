"""Rough edges of a scene run's outputs, resume and progress (issue 25): an optional file (a plot) that
cannot be written is a warning, not lost results; one fallback folder, none left empty; an edited
scene.toml or a deleted checkpoint refused on --resume, saying what is true; progress that goes on
through periodic checkpoints and holds its pipe rate through many short stages."""

from __future__ import annotations

import io as textio
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_interrupts import ENV, FakeClock, FakeStepper

import taigran
from taigran import interrupts, io, protocols, run, runner, scene
from taigran.config import ProtocolSection, scene_from_dict
from taigran.errors import InputError
from taigran.observers import Attached, ProgressLines
from taigran.run import announce, drive

SECONDS = re.compile(r", (\d+\.\d) s(?:,|$)")


# ------------------------------------------------------------------ a protocol that steps a counter
@dataclass
class CountSection(ProtocolSection):
    kind: str = "count"
    steps: int = 3000  # steps of the one stage
    stop: bool = False  # interrupted (with a checkpoint) unless resumed


@dataclass
class CountResult:
    steps: int

    def to_dict(self):
        return asdict(self)

    def summary(self):
        return f"{self.steps} steps"

    def write(self, out_dir, sc):
        io.write_csv(out_dir / "count.csv", {"steps": [self.steps]})


CLOCK = FakeClock()  # the fake time of the counting runs: every step costs 2 ms of it


def _run_count(sc, observers=None, resume=None):
    if sc.protocol.stop and resume is None:
        raise interrupts.RunInterrupted({"sim": {"n": np.zeros(2, np.int64)}, "meta": {"stage": 1}})
    stepper = FakeStepper(CLOCK, B=2)
    if resume is not None:
        stepper.n = np.asarray(resume["sim"]["n"], dtype=np.int64).copy()
    announce(observers, "count", stepper.B)
    drive(stepper, sc.protocol.steps, observers=observers, label="count")
    return CountResult(int(stepper.n.max()))


@pytest.fixture
def count(monkeypatch, tmp_path):
    """A scene of the counting protocol; the driver's time is the fake clock."""
    monkeypatch.setitem(protocols.PROTOCOLS, "count", protocols.ProtocolSpec("count", CountSection, _run_count))
    monkeypatch.setenv("TAIGRAN_RESCUE_DIR", str(tmp_path / "rescued"))
    monkeypatch.setattr(run, "time", SimpleNamespace(perf_counter=CLOCK))

    def make(output=None, **protocol):
        data = {"scene": {"name": "c"}, "protocol": {"kind": "count", **protocol}, "output": output or {}}
        return scene_from_dict(data)

    return make


@pytest.fixture
def interrupted(tmp_path, count):
    out = tmp_path / "ck"
    with pytest.raises(runner.Interrupted):
        runner.run_scene(count(stop=True), out=out)
    assert (out / runner.CHECKPOINT).is_file() and (out / runner.SCENE_TOML).is_file()
    return out


# ------------------------------------------------------------------ --resume says what is true
def test_a_fresh_scene_toml_resumes_and_an_edited_one_is_refused_naming_it_and_the_fields(interrupted, capsys):
    toml = interrupted / runner.SCENE_TOML
    text = toml.read_text()
    toml.write_text(text.replace("steps = 3000", "steps = 5000").replace('name = "c"', 'name = "d"'))
    assert scene.main(["--resume", str(interrupted)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert str(toml) in err and "edited at protocol.steps, scene.name" in err
    assert (interrupted / runner.CHECKPOINT).is_file() and toml.read_text() != text  # nothing reverted
    toml.write_text(text.replace("[protocol]", "# a comment is no edit\n[protocol]"))  # the same scene
    record = runner.run_scene(None, resume=interrupted)
    assert record.result.steps == 3000 and not (interrupted / runner.CHECKPOINT).exists()


def test_a_resume_whose_checkpoint_was_deleted_says_so_not_that_it_finished(interrupted, capsys):
    (interrupted / runner.CHECKPOINT).unlink()
    assert json.loads((interrupted / runner.RESULTS).read_text())["complete"] is False
    assert scene.main(["--resume", str(interrupted)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "finished" not in err
    assert "checkpoint.npz is missing, so it cannot be resumed" in err
    assert f"without --resume: python -m taigran.scene {interrupted / 'scene.toml'} --out NEW_DIR" in err
    done = interrupted.parent / "done"  # a run that did finish still says so
    runner.run_scene(scene_from_dict({"scene": {"name": "c"}, "protocol": {"kind": "count", "steps": 10}}), out=done)
    with pytest.raises(InputError, match=r"has no checkpoint \(it finished\)"):
        runner.run_scene(None, resume=done)


# ------------------------------------------------------------------ a file-size limit (ulimit -f) at the end
def _limited(tmp_path: Path, blocks: int, *args: str) -> subprocess.CompletedProcess:
    """``python -m taigran.scene ARGS`` under bash's ``ulimit -f BLOCKS`` (1024-byte blocks). Python ignores
    SIGXFSZ, so a write past the limit is an OSError (EFBIG, "File too large"), not a killed process. The
    kernel cache is a copy: Taichi's own writes past the limit would leave truncated files in the real one."""
    cache = tmp_path / "ticache"
    shared = Path(ENV["TAIGRAN_CACHE_DIR"])
    if shared.is_dir():
        shutil.copytree(shared, cache, ignore=shutil.ignore_patterns("*.tmp", "*.lock"))
    env = dict(ENV, TAIGRAN_CACHE_DIR=str(cache), TAIGRAN_RESCUE_DIR=str(tmp_path / "rescued"),
               TMPDIR=str(tmp_path / "tmp"))  # fmt: skip
    (tmp_path / "tmp").mkdir()
    cmd = ["bash", "-c", f'ulimit -f {blocks} && exec "$@"', "bash", sys.executable, "-m", "taigran.scene", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)


def test_a_plot_past_the_file_size_limit_is_a_warning_and_the_run_stands(tmp_path):
    out = tmp_path / "out"
    proc = _limited(tmp_path, 20, "strain", "--quiet", "--out", str(out), "--set", "protocol.strains=[-1e-4,0.0]",
                     "protocol.strain_origin=lattice")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert f"could not write the plot {out}/f_of_l.png (File too large)" in proc.stderr
    assert "fallback" not in proc.stderr and "could not be saved" not in proc.stderr
    results = json.loads((out / "results.json").read_text())
    assert results["complete"] is True and len(results["F"]) == 2
    assert len((out / "f_of_l.csv").read_text().splitlines()) == 3  # the header and both strains
    assert sorted(os.listdir(out)) == [runner.MANIFEST, "f_of_l.csv", "results.json", "scene.toml"]  # no partial png
    listed = {e["path"] for e in json.loads((out / runner.MANIFEST).read_text())["files"]}
    assert listed == {"f_of_l.csv", "results.json", "scene.toml"}
    assert not (tmp_path / "rescued").exists() and not (tmp_path / "tmp" / "taigran-rescued").exists()


def test_results_past_the_file_size_limit_get_one_fallback_and_leave_no_empty_folder(tmp_path):
    out = tmp_path / "out"
    proc = _limited(tmp_path, 1, "collide", "--quiet", "--out", str(out), "--set", "protocol.phases=1")
    assert proc.returncode == 2, proc.stderr
    (error,) = [line for line in proc.stderr.splitlines() if line.startswith("taigran: error:")]
    assert "File too large" in error and "the results could not be saved" in error
    assert f"{tmp_path / 'rescued'}: File too large" in error and "taigran-rescued" not in error  # one fallback
    assert "Traceback" not in proc.stderr
    # Nothing could be written anywhere: no folder is left, the run's own or a fallback's.
    assert not out.exists() and not (tmp_path / "rescued").exists()
    assert not (tmp_path / "tmp" / "taigran-rescued").exists()


# ------------------------------------------------------------------ progress through checkpoints and many stages
def _seconds(lines: list[str]) -> list[float]:
    return [float(m.group(1)) for m in map(SECONDS.search, lines) if m]


def test_progress_goes_on_through_periodic_checkpoints(tmp_path, count):
    out = textio.StringIO()
    bar = ProgressLines(out, clock=CLOCK)
    start = CLOCK.t
    sc = count(steps=3000, output={"checkpoint_every": 500})
    record = runner.run_scene(sc, out=tmp_path / "o", observers=[Attached(bar, 0)])
    assert record.checkpoints_written >= 4  # the run was resumed in-process that often
    lines = out.getvalue().splitlines()
    assert sum("compiling kernels" in line for line in lines) == 1, lines  # its kernels compiled once
    shown = _seconds(lines)
    assert shown == sorted(shown) and shown[-1] == pytest.approx(CLOCK.t - start, abs=0.01)  # never back to 0
    assert lines[-1].startswith("count: 2/2 systems done, step 3,000, ")
    assert len(lines) <= 2 + (CLOCK.t - start) / 5 + 1  # the stage's start, one every 5 s, its end


def test_progress_in_a_pipe_holds_its_rate_through_hundreds_of_short_drives(monkeypatch):
    """Pull's FIRE rounds: one short drive each, its own label, the kernels compiled in the first."""
    from taigran.protocols.pull import _Compiled

    monkeypatch.setattr(run, "time", SimpleNamespace(perf_counter=CLOCK))
    out = textio.StringIO()
    bar = ProgressLines(out, clock=CLOCK)
    observers = [Attached(bar, 0)]
    start = CLOCK.t
    with run.run_clock():
        announce(observers, "pull (FIRE per increment, 2 systems)", 2, "iteration")
        for k in range(400):
            watching = observers if k == 0 else [_Compiled(a) for a in observers]
            drive(FakeStepper(CLOCK, B=2, cost=0.002), 50, observers=watching, label=f"pull (round {k + 1}, FIRE)")
    bar.run_ended()
    took = CLOCK.t - start
    assert took > 30  # 400 rounds of 0.1 s
    lines = out.getvalue().splitlines()
    # The stage's start (compiling, twice: the announcement and the first round), its first stepping line, the
    # first round's end; then one line every 5 s; the last report, at the run's end.
    assert 4 + took / 5 - 1 <= len(lines) <= 4 + took / 5 + 1, lines
    shown = _seconds(lines)
    assert shown == sorted(shown) and shown[-1] == pytest.approx(took, abs=0.01)  # the run's time, not 0.0
    steady = shown[2:-1]  # after the first round's end, before the last report: the rate
    assert all(b - a >= 5 - 1e-9 for a, b in zip(steady, steady[1:], strict=False)), shown
    assert lines[-1].startswith("pull (round 400, FIRE): 2/2 systems done, step 50, ")


def test_a_terminal_bar_shows_a_stage_compiling_once_per_run_and_afresh_in_the_next():
    class Tty(textio.StringIO):
        def isatty(self):
            return True

    out = Tty()
    bar = taigran.ProgressBar(stream=out)
    observers = [Attached(bar, 0)]
    for _ in range(2):
        announce(observers, "count", 2)
        announce(observers, "count", 2)  # a resumed stage, or the driver's own call before its first chunk
        bar.run_ended()
    assert out.getvalue().count("compiling kernels") == 2 and out.getvalue().endswith("\n")


def test_the_api_refuses_a_batch_the_memory_cannot_hold_before_any_work(monkeypatch, tmp_path):
    """run_scene itself checks the memory (the CLI, sweeps' workers and --resume all go through it)."""
    from taigran import estimate

    monkeypatch.setattr(estimate, "available_memory", lambda: (1e6, "a test's limit"))
    with pytest.raises(taigran.InputError, match="a test's limit"):
        taigran.run_scene("strain", out=tmp_path / "run")
    assert not (tmp_path / "run").exists()
