"""Every CPU thread gets its share of a kernel's outer loop (``backend.spread``).

Taichi's CPU backend cuts a kernel's outer loop into one contiguous chunk a thread, each at least
``backend.CPU_MIN_CHUNK`` iterations long, so a loop over a few tasks (the grains layout's index ranges, its
blocks of grains; a batch of a few systems) runs on one thread unless it is spread. Until 2026-12-24 the
grains layout's loops were not: two threads stepped 1e5 grains no faster than one.
"""

import math
import subprocess
import sys

import numpy as np
import pytest

from taigran import backend
from taigran.engine import GrainsEngine, SystemSpec
from taigran.engine.cells import NeighbourList
from taigran.lattice import Lattice
from taigran.model import Model


def chunks(n_iterations: int, threads: int) -> list[range]:
    """The iterations each thread runs: Taichi's make_cpu_multithreaded_range_for pass (checked against the
    runtime by the test below)."""
    size = max(backend.CPU_MIN_CHUNK, -(-n_iterations // threads))
    return [range(t * size, min((t + 1) * size, n_iterations)) for t in range(threads)]


MEET = """
import sys, numpy as np, taichi as ti, taigran
from taigran import backend
backend.init(threads=2)
seen = ti.field(ti.i32, shape=4)

@ti.kernel
def meet(stride: ti.i32, spins: ti.i64):
    # two tasks that each raise a flag and wait (up to ``spins`` polls) for the other's: only tasks that run at
    # the same time both see the other's; one thread running both sees it in the second only
    for u in range(2 * stride):
        if u % stride != 0:
            continue
        t = u // stride
        ti.atomic_add(seen[t], 1)
        k = ti.i64(0)
        while k < spins and ti.atomic_add(seen[1 - t], 0) == 0:
            k += 1
        seen[2 + t] = ti.atomic_add(seen[1 - t], 0)

for stride in (backend.spread(2), 1):
    seen.fill(0)
    meet(stride, 100_000_000)  # ~2 s of polling at most: far above any thread's wake-up (~1 ms)
    print(int(np.all(seen.to_numpy()[2:] == 1)))
"""


@pytest.mark.skipif(backend.available_cores() < 2 or backend.actual_arch() != "cpu",
                    reason="one core (or not the CPU backend): nothing to spread over")  # fmt: skip
def test_a_spread_loop_runs_its_tasks_at_once_and_an_unspread_one_does_not(tmp_path):
    """In a child on two threads (the suite's own processes may run on one: tests/conftest.py); from a file,
    where Taichi reads a kernel's source."""
    script = tmp_path / "meet.py"
    script.write_text(MEET)
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    spread, unspread = out.stdout.split()[-2:]
    assert spread == "1"  # both tasks at once
    assert unspread == "0"  # the rule the spread answers: two iterations, one chunk, one thread


@pytest.mark.parametrize("threads", [1, 2, 3, 4, 8, 16, 64])
def test_spread_gives_each_thread_an_even_share_of_the_tasks(threads, monkeypatch):
    monkeypatch.setattr(backend, "cpu_threads", lambda: threads)
    for n_tasks in [1, 2, 3, 5, 7, 16, 40, 391, 512, 1000, 3907, 100_000]:
        s = backend.spread(n_tasks)
        shares = [sum(1 for u in c if u % s == 0) for c in chunks(n_tasks * s, threads)]
        assert sum(shares) == n_tasks
        working = [x for x in shares if x > 0]
        assert len(working) == min(threads, n_tasks), (n_tasks, shares)  # as many threads at work as can be
        assert max(working) <= math.ceil(n_tasks / threads) + 1, (n_tasks, shares)  # the busiest near the mean


@pytest.mark.skipif(backend.actual_arch() != "cpu", reason="the CPU backend's loops")
@pytest.mark.parametrize("threads", [2, 3])
def test_the_grains_layout_gives_every_thread_its_ranges_and_blocks(threads, monkeypatch):
    """The engine's loops as it would make them on ``threads`` threads (the kernels are not run)."""
    monkeypatch.setattr(backend, "cpu_threads", lambda: threads)
    monkeypatch.setattr(GrainsEngine, "_start", lambda self, energy_guard: None)
    monkeypatch.setattr(GrainsEngine, "_stage", lambda self, predicted: 0)
    monkeypatch.setattr(GrainsEngine, "_set_ref", lambda self: None)
    monkeypatch.setattr(NeighbourList, "build", lambda self: None)
    lat = Lattice(40, 26)  # 1,020 grains: 4 blocks of 256
    sim = GrainsEngine([SystemSpec(lat.positions, np.zeros(lat.n, np.int32), Model())], cutoff=2.5)
    assert sim.nl.ranges == threads
    for tasks, s in ((sim.B * sim.nl.ranges, sim.nl.spread), (sim.B * sim.nblk, sim._spread_blocks)):
        shares = [sum(1 for u in c if u % s == 0) for c in chunks(tasks * s, threads)]
        assert sum(x > 0 for x in shares) == min(tasks, threads), shares
