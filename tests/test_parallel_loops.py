"""Every CPU thread gets its share of a kernel's outer loop (``backend.spread``).

Taichi's CPU backend cuts a kernel's outer loop into one contiguous chunk a thread, each at least
``backend.CPU_MIN_CHUNK`` iterations long, so a loop over a few tasks (the grains layout's index ranges, its
blocks of grains; a batch of a few systems) runs on one thread unless it is spread. Until 2026-12-24 the
grains layout's loops were not: two threads stepped 1e5 grains no faster than one.
"""

import math

import numpy as np
import pytest
import taichi as ti

from taigran import backend
from taigran.engine import GrainsEngine, SystemSpec
from taigran.lattice import Lattice
from taigran.model import Model

needs_two = pytest.mark.skipif(backend.cpu_threads() < 2 or backend.actual_arch() != "cpu",
                               reason="one CPU thread (or not the CPU backend): nothing to spread over")  # fmt: skip


def chunks(n_iterations: int, threads: int) -> list[range]:
    """The iterations each thread runs: Taichi's make_cpu_multithreaded_range_for pass (checked against the
    runtime by the test below)."""
    size = max(backend.CPU_MIN_CHUNK, -(-n_iterations // threads))
    return [range(t * size, min((t + 1) * size, n_iterations)) for t in range(threads)]


_seen = None


@ti.kernel
def _meet(seen: ti.template(), stride: ti.i32, spins: ti.i64):
    """Two tasks that each raise a flag and wait (up to ``spins`` polls) for the other's: only tasks that run
    at the same time both see the other's; one thread running both sees it in the second only."""
    for u in range(2 * stride):
        if u % stride != 0:
            continue
        t = u // stride
        ti.atomic_add(seen[t], 1)
        k = ti.i64(0)
        while k < spins and ti.atomic_add(seen[1 - t], 0) == 0:
            k += 1
        seen[2 + t] = ti.atomic_add(seen[1 - t], 0)


def _both_saw(stride: int) -> bool:
    global _seen
    if _seen is None:
        _seen = ti.field(ti.i32, shape=4)
    _seen.fill(0)
    _meet(_seen, stride, 100_000_000)  # ~2 s of polling at most: far above any thread's wake-up (~1 ms)
    return bool(np.all(_seen.to_numpy()[2:] == 1))


@needs_two
def test_a_spread_loop_runs_its_tasks_at_once_and_an_unspread_one_does_not():
    assert _both_saw(backend.spread(2))
    assert not _both_saw(1)  # the rule the spread answers: two iterations, one chunk, one thread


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


@needs_two
def test_the_grains_layout_gives_every_thread_its_ranges_and_blocks():
    lat = Lattice(40, 26)  # 1,020 grains: 4 blocks of 256
    sim = GrainsEngine([SystemSpec(lat.positions, np.zeros(lat.n, np.int32), Model())], cutoff=2.5)
    threads = backend.cpu_threads()
    for tasks, s in ((sim.B * sim.nl.ranges, sim._spread_ranges), (sim.B * sim.nblk, sim._spread_blocks)):
        shares = [sum(1 for u in c if u % s == 0) for c in chunks(tasks * s, threads)]
        assert sum(x > 0 for x in shares) == min(tasks, threads), shares
