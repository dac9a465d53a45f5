"""What runs a batch: the layout, its step kernel and its pair loop, decided in one place.

``plan`` is the one rule. The engine factory (``select.make_engine``) builds what it says, the register
layout takes its kernel from it and the grains layout its pair loop, the scene loader checks the
event-aware step against it and the estimate times it; every engine reports its own as ``engine.plan``
(results.json's ``layout``).
"""

from __future__ import annotations

from dataclasses import dataclass

from .. import backend
from .lanes import NARROW
from .registers import MAX_GRAINS as REGISTER_GRAINS

# Arches whose threads are many and individually slow (a GPU; Vulkan also on lavapipe): small systems
# there run a thread per (system, grain) (engine.threads), not a thread per system.
DEVICE_ARCHES = ("cuda", "vulkan")
# The largest system the threads layout takes: its periodic check is serial in one thread, N (N + 1) / 2
# loop iterations, which must stay within lavapipe's loop budget (threads.py asserts it against
# batched.LAVAPIPE_LOOP_BUDGET).
THREADS_MAX_GRAINS = 255
# From this many grains per system on, the grains layout runs a batch whose binding has a cutoff. Measured
# here (benchmarks/large_scaling.py, one system, 1 and 2 threads): it is 1.2x the small engine at 100
# grains, 2.4-2.7x at 200, 8-9x at 400, 14-16x at 800; below ~100 the small engine's serial all-pairs loop
# wins (the 15-grain strip: ~2.5 us against ~50 us per step).
LARGE_N_THRESHOLD = 200


def use_large(n_grains: int, cutoff: float | None) -> bool:
    """Whether systems of this many grains with this cutoff run on the grains layout."""
    return cutoff is not None and n_grains >= LARGE_N_THRESHOLD


def grains_pair_loop(arch: str | None = None) -> str:
    """The grains layout's pair loop: on the CPU each pair once ("half"), on a GPU the gather (the half
    sweep's reactions would need atomics there)."""
    return "half" if (arch or backend.actual_arch()) == "cpu" else "gather"


@dataclass(frozen=True)
class Plan:
    """``layout``: "grains" (grains in parallel over a cell list), "threads" (a GPU thread per system and
    grain), "registers" (a system in one thread's registers) or "batched" (the fields loop); ``kernel``: the
    register layout's step kernel ("registers", "pairs", "lanes"; "" elsewhere); ``pair_loop``: the grains
    layout's ("half": each pair once; "gather"; "" elsewhere)."""

    layout: str
    kernel: str = ""
    pair_loop: str = ""

    @property
    def label(self) -> str:
        """How results.json names it: the layout, with the register layout's kernel."""
        return f"{self.layout}/{self.kernel}" if self.kernel else self.layout


def register_kernel(n_systems: int, events: bool = False, arch: str | None = None, threads: int | None = None,
                    walls: bool = False, periodic: bool = False) -> str:  # fmt: skip
    """The fastest register-layout kernel for a batch, as measured (2 cores, 2026-12-17,
    benchmarks/lanes.py and single_strip.py): lanes from ``lanes.NARROW`` systems a thread on (1.2x the
    register loop at B = 8 on two threads, 1.3x at B = 4 on one, 2.0-2.8x from B = 16), below that pairs
    (1.37x the register loop on one strip); on a GPU arch, or with the event-aware step, the register loop.
    The same with a tangential law (benchmarks/friction_small.py, 2026-12-25, the law in lanes as selects: lanes
    2.1x pairs at B = 16 on two threads, 1.6x at 8, about even at 4; pairs 1.0-1.26x the register loop).
    With ``walls`` (flat walls, physics.wall) pairs in place of lanes: the lanes kernel has no walls. A periodic box:
    the register loop (the pairs and lanes kernels have no minimum image)."""
    arch = arch or backend.actual_arch()
    if events or arch != "cpu" or periodic:
        return "registers"
    threads = threads or backend.cpu_threads()
    return "lanes" if n_systems >= NARROW * threads and not walls else "pairs"


def plan(n_systems: int, n_grains: int, cutoff: float | None = None, events: bool = False,
         arch: str | None = None, threads: int | None = None, walls: bool = False,
         periodic: bool = False) -> Plan:  # fmt: skip
    """The layout, kernel and pair loop for ``n_systems`` systems of ``n_grains`` grains with a binding
    ``cutoff`` (units of D; None: every pair) on ``arch`` (default: the running backend's):

    - a cutoff and at least ``LARGE_N_THRESHOLD`` grains: the grains layout (on the CPU each pair
      once, on a GPU the gather);
    - on a GPU, systems of at most ``THREADS_MAX_GRAINS`` grains without the event-aware step: threads;
    - at most ``registers.MAX_GRAINS`` grains: the register layout with ``register_kernel``'s kernel;
    - else the fields loop.

    With ``events`` (the event-aware step) a plan other than the register layout's cannot run it: the
    engine and the scene loader refuse it with that reason. With ``walls`` (flat walls) the register layout (no
    lanes kernel), the grains layout or the fields loop: the threads layout has no walls yet. With ``periodic`` (a
    periodic box) the register loop or the fields loop, whatever the grain count (no periodic cell list yet).
    """
    arch = arch or backend.actual_arch()
    bounded = walls or periodic
    if use_large(n_grains, cutoff) and not periodic:
        return Plan("grains", pair_loop=grains_pair_loop(arch))
    if arch in DEVICE_ARCHES and not events and not bounded and n_grains <= THREADS_MAX_GRAINS:
        return Plan("threads")
    if n_grains <= REGISTER_GRAINS:
        return Plan("registers", kernel=register_kernel(n_systems, events, arch, threads, walls, periodic))
    return Plan("batched")
