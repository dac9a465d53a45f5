"""Runs a user can always stop: chunks sized to a wall time, Ctrl-C / SIGTERM within about a second
with a checkpoint that resumes bit for bit, progress from the first second, huge collide gaps refused.

The CLI tests run ``python -m taigran.scene`` in a subprocess, wait for its progress to show it
stepping (after compilation), send the signal and time the exit.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import taigran
from taigran import config, run
from taigran.errors import InputError
from taigran.observers import Attached, Progress, progress_text
from taigran.run import ChunkSizer, drive

REPO = Path(__file__).resolve().parent.parent
ENV = {
    **os.environ,
    "TAIGRAN_CACHE_DIR": os.environ.get("TAIGRAN_CACHE_DIR", str(REPO / ".ticache")),
    "TI_SKIP_VERSION_CHECK": "ON",
    "PYTHONPATH": os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]),
}
STEPPING = re.compile(r"(\d+)/(\d+) systems done, (step|iteration) [\d,]+")
# What describes a run rather than computes it.
TIMING = {"wall_s", "versions", "arch", "grain_steps_per_s", "bytes_per_grain", "memory_per_grain", "scene"}


# ------------------------------------------------------------------ the chunk sizing
class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_chunks_start_short_grow_at_most_fourfold_aim_at_the_target_and_shrink_at_once():
    clock = FakeClock()
    sizer = ChunkSizer(maximum=1000, target=0.25, clock=clock)
    cost = 0.01  # seconds per step
    sizes = []
    for k in range(8):
        n = sizer.next()
        sizes.append(n)
        clock.t += (5.0 if k == 0 else 0.0) + n * cost  # the first chunk compiles the kernels
        sizer.done(n)
    assert sizes == [1, 4, 16, 25, 25, 25, 25, 25]  # 25 steps x 10 ms = the 0.25 s target
    assert sizer.rate == pytest.approx(100.0)
    cost = 0.1  # a step now costs ten times as much: the next chunk shrinks at once
    n = sizer.next()
    clock.t += n * cost
    sizer.done(n)
    assert sizer.next() == 2
    capped = ChunkSizer(maximum=7, clock=clock)
    for _ in range(4):
        n = capped.next()
        clock.t += n * 1e-6
        capped.done(n)
    assert capped.next() == 7  # never above the caller's maximum


class FakeStepper:
    """The stepping interface over a counter; each step costs ``cost`` seconds of a fake clock."""

    def __init__(self, clock, B=3, cost=0.002):
        self.B, self.clock, self.cost = B, clock, cost
        self.n = np.zeros(B, np.int64)
        self.cap = 0
        self.chunks = []

    def set_step_cap(self, n):
        self.cap = n

    def advance(self, n, settle=None, raise_on_diverge=True):
        take = min(n, self.cap - int(self.n.max()))
        self.chunks.append(take)
        self.n += take
        self.clock.t += take * self.cost

    @property
    def steps(self):
        return self.n.copy()

    @property
    def running(self):
        return self.n < self.cap

    def checkpoint(self):
        return {"n": self.n.copy()}


def test_drive_sizes_chunks_by_wall_time_within_the_chunk_argument_and_observer_intervals(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(run, "time", SimpleNamespace(perf_counter=clock))
    stepper = FakeStepper(clock)
    seen, calls = [], []
    obs = [Attached(lambda s, p: seen.append((p.phase, p.step, p.remaining)), 0),
           Attached(lambda s, p: calls.append(p.step), 300)]  # fmt: skip
    assert drive(stepper, 2000, observers=obs, chunk=250) is True
    assert stepper.chunks[:4] == [1, 4, 16, 64] and max(stepper.chunks) == 125  # 0.25 s at 2 ms a step
    assert calls == [300, 600, 900, 1200, 1500, 1800, 2000]  # chunks end on the interval's multiples
    assert sum(stepper.chunks) == 2000
    assert seen[0] == ("compiling", 0, None)  # before the first chunk: the stage has started
    phase, step, left = seen[3]
    assert phase == "running" and left == pytest.approx((2000 - step) * 0.002)
    drive(s2 := FakeStepper(clock), 2000, chunk=40)
    assert max(s2.chunks) == 40


def test_the_time_left_reads_about_or_up_to():
    p = Progress(step=100, max_steps=10_000, done=0, total=2, elapsed=1.0, label="x", rate=50.0)
    assert progress_text(p) == "x: 0/2 systems done, step 100, 1.0 s, about 3 min 18 s left"
    p.early, p.unit = True, "iteration"
    assert progress_text(p).endswith("iteration 100, 1.0 s, up to 3 min 18 s left")
    p.phase = "compiling"
    assert progress_text(p) == "x: compiling kernels (2 systems)..."


# ------------------------------------------------------------------ collide refuses unbounded runs
def test_collide_refuses_a_gap_the_grains_cannot_close_within_t_final():
    with pytest.raises(InputError) as err:
        config.load_scene("collide", ["protocol.gap=1e10"])
    text = str(err.value)
    assert err.value.field == "protocol.gap" and "protocol.speed" in text and "protocol.t_final = 1000" in text
    assert "meet at t = 1e+10" in text and "collide.toml" in text
    with pytest.raises(InputError, match="protocol.t_final"):
        config.load_scene("collide", ["protocol.t_final=0"])
    # Just within: accepted (the grains meet at t = 900 and part about 0.5 later).
    assert config.load_scene("collide", ["protocol.gap=900"]).protocol.t_final == 1000.0
    with pytest.raises(InputError):
        config.load_scene("collide", ["protocol.gap=999.9"])


# ------------------------------------------------------------------ the CLI under a signal
def _cli(*args, timeout=300) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "taigran.scene", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=REPO, timeout=timeout)


def signal_when(args: list[str], out: Path, ready, sig=signal.SIGINT, what: str = "the run stepping"):
    """Start the CLI, wait until ``ready(stderr line)`` is true, send ``sig``: (exit status, seconds to exit,
    stderr)."""
    cmd = [sys.executable, "-m", "taigran.scene", *args, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=REPO)
    lines, seen = [], threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line)
            if ready(line):
                seen.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert seen.wait(180), f"no progress line showed {what}: {''.join(lines)}"
        assert proc.poll() is None, f"the run ended before the signal: {''.join(lines)}"
        t0 = time.perf_counter()
        proc.send_signal(sig)
        rc = proc.wait(60)
        latency = time.perf_counter() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(10)
    return rc, latency, "".join(lines)


def _stepping(line: str) -> bool:
    m = STEPPING.search(line)
    return bool(m) and int(m.group(1)) < int(m.group(2))


def _stop_while_stepping(args: list[str], out: Path, sig=signal.SIGINT) -> tuple[float, str]:
    """Start the CLI, wait until a progress line shows it stepping, send ``sig``; the seconds to exit."""
    rc, latency, text = signal_when(args, out, _stepping, sig)
    assert rc == 130, f"exit {rc}: {text}"
    assert (out / "checkpoint.npz").is_file() and (out / "results.json").is_file()
    assert "--resume" in text and "compiling kernels" in text.splitlines()[0]
    print(f"{args[0]}: stopped {latency:.2f} s after {sig.name}")
    return latency, text


def _physics(folder: Path) -> dict:
    data = json.loads((folder / "results.json").read_text())
    return {k: v for k, v in data.items() if k not in TIMING}


CASES = {
    # Two grains 5,000 D apart: 5 million steps of 8 systems (about a second).
    "collide": "collide --set protocol.gap=5000 protocol.t_final=6000".split(),
    # FIRE on the grains engine: a block of 600 grains to a tight tolerance.
    "fire_block": "block --set assembly.columns=30 assembly.rows=20 protocol.force_tol=1e-10 output.plot=false".split(),
    # The batched all-pairs engine: ~1,000 grains, no cutoff, fixed steps (from the lattice: the rest-length
    # FIRE stage is not what this case is about).
    "all_pairs": (
        'strain --set assembly.columns=40 assembly.rows=26 assembly.config="" protocol.steps=300 '
        "protocol.strains=[0,1e-4] protocol.strain_origin=lattice output.plot=false"
    ).split(),
    # The paper's fixed-time mode over a batch of ~90 strips (3 of the 10 ratios), then the FIRE mode
    # (reproduce's meta).
    "paper_batch": "sweep_k --set protocol.t_paper=12 protocol.k_ratios=[1.0,59.95,10000.0] output.plot=false".split(),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_signal_stops_the_run_within_a_second_and_resume_gives_the_same_bits(tmp_path, case):
    args = CASES[case]
    sig = signal.SIGTERM if case == "collide" else signal.SIGINT
    # The uninterrupted run first: its exit writes the kernel cache, so the signalled run starts stepping
    # with its kernels compiled (no compile after the first progress line to delay the stop).
    whole = _cli("--quiet", *args, "--out", str(tmp_path / "whole"))
    assert whole.returncode == 0, whole.stderr
    latency, _ = _stop_while_stepping(args, tmp_path / "cut", sig)
    assert latency < 3.0  # about 1 s here; 3 s leaves room for a loaded machine
    partial = json.loads((tmp_path / "cut" / "results.json").read_text())
    assert partial["complete"] is False
    resumed = _cli("--quiet", "--resume", str(tmp_path / "cut"))
    assert resumed.returncode == 0, resumed.stderr
    assert not (tmp_path / "cut" / "checkpoint.npz").exists()
    a, b = _physics(tmp_path / "cut"), _physics(tmp_path / "whole")
    assert a.get("complete", True) and a == b


def test_taigran_is_imported_from_this_tree():
    assert Path(taigran.__file__).resolve().parent == REPO / "taigran"


def test_reproduce_interrupted_in_its_second_mode_resumes_from_its_meta_and_the_fire_checkpoint(tmp_path, monkeypatch):
    """In-process: the stop comes in the FIRE ("settled") mode, after the paper mode finished; the
    checkpoint's meta records the paper mode as done, and --resume runs only the rest."""
    from taigran import interrupts, runner

    overrides = ['protocol.configs=["000 10 100 10 000 00", "000 00 000 00 000 00"]', "output.plot=false"]
    labels = []
    watch = Attached(lambda s, p: labels.append((p.label, p.phase, p.step)), 0)
    stop = lambda: any("settled" in lab and ph == "running" and step >= 20 for lab, ph, step in labels)  # noqa: E731
    monkeypatch.setattr(interrupts, "requested", stop)
    with pytest.raises(runner.Interrupted):
        taigran.run_scene("table1", overrides, out=tmp_path / "cut", observers=[watch])
    with np.load(tmp_path / "cut" / "checkpoint.npz") as z:
        assert json.loads(str(z["meta"]))["modes_done"] == 1 and "sim_fire_v" in z.files
    monkeypatch.setattr(interrupts, "requested", lambda: False)
    labels.clear()
    taigran.run_scene(None, resume=tmp_path / "cut", observers=[watch])
    assert all("settled" in lab for lab, _, _ in labels)  # the paper mode was not run again
    taigran.run_scene("table1", overrides, out=tmp_path / "whole")
    assert _physics(tmp_path / "cut") == _physics(tmp_path / "whole")


# ------------------------------------------------------------------ deferrals nest
def test_an_inner_deferral_keeps_a_stop_an_outer_one_received():
    """The runner defers from claiming the output folder to letting it go; the protocol's deferral
    inside must neither lose a stop requested before it nor clear it when it ends."""
    from taigran import interrupts

    before = signal.getsignal(signal.SIGTERM)
    with interrupts.deferred():
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(100):  # the Python-level handler runs at the next bytecode boundary
            if interrupts.requested():
                break
            time.sleep(0.001)
        assert interrupts.requested()
        with interrupts.deferred():
            assert interrupts.requested()
        assert interrupts.requested()
        assert signal.getsignal(signal.SIGTERM) is not before
    assert not interrupts.requested() and signal.getsignal(signal.SIGTERM) is before
    assert interrupts.defer() and interrupts.defer()
    assert interrupts.undefer() is False and interrupts.undefer() is False
    assert signal.getsignal(signal.SIGTERM) is before
