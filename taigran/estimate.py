"""What a run will cost before it starts: pairs x steps x a measured rate, and what would shorten it.

The rates are nanoseconds per pair-step (per grain-step for the cell list) of one thread,
measured on a 2.0 GHz AVX-512 core on 2026-12-16 with ``python benchmarks/estimate_rates.py``
(benchmarks/RESULTS.md); another machine runs faster or slower, so
the figure is an order of magnitude, not a promise. The progress line shows the measured
rate once the run is under way. Compilation is not included.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from dataclasses import dataclass, field

from . import backend
from .config import Scene, checkpoint_interval
from .engine.plan import LARGE_N_THRESHOLD, plan
from .errors import InputError

# ns per pair-step on one thread, by layout (measured, see the module docstring).
NS_PER_PAIR_REGISTERS = 5.7  # systems of up to 20 grains, the whole system in registers
NS_PER_PAIR_FIELDS = 6.5  # larger systems, all pairs, one system per thread
NS_PER_GRAIN_CELLS = 114.0  # the cell-list layout at cutoff 2.5 D (scales with cutoff^2)
US_PER_STEP_CELLS = 16.0  # its fixed cost per step (neighbour-list checks, launches)
# What one sample of a batch's end forces costs beyond its force evaluation: a chunk boundary (the driver's reads
# of the systems' state, ~10 kernel launches) and the diagnostics' copy to NumPy. 4.1 ms, the relax scene (one
# 15-grain system, t = 200: 1,601 and 401 samples against 21, 8.46 and 3.84 s against 2.27; 2026-12-25 11:03 UTC,
# AMD EPYC).
US_PER_SAMPLE = 4000.0
# What a tangential law (friction) multiplies a step's cost by, by layout: a frictional step against a frictionless
# one side by side, after the displacements became signed lengths (benchmarks/RESULTS.md 22; AMD EPYC, 2026-12-25,
# commit 05b98d1): benchmarks/estimate_rates.py twice, the register layout 2.47 and 2.49x at 15 grains (one system
# in the pairs kernel), the fields loop 1.84 and 2.19x at 15 grains, 1.70 and 1.67x at 190; the grains layout 1.71x
# at 1e4 and 1.94x at 1e5 grains (benchmarks/friction_cost.py). About the largest of each.
FRICTION_COST = {"registers": 2.5, "batched": 2.2, "grains": 2.0}
# Above this many seconds of stepping the runner says so before it starts (and how to shorten it).
WARN_SECONDS = 60.0
# FIRE's iterations to the default tolerance grow with the strip's length: ~25 per column
# (measured: 6 columns ~140, 40 columns ~430; doubled for safety), never above the cap.
FIRE_ITERATIONS_PER_COLUMN = 25


# What one periodic checkpoint (output.checkpoint_every) costs, by the layout of the stage it falls in:
# the run stops at a chunk boundary, saves its state and builds its engine again from it (the in-process
# resume). Measured 2026-12-23 on the 2-core development machine (shared, so +- 30 %): a run with a
# checkpoint every 200 steps against the same run with "off", the difference over the checkpoints written:
# strain, 15 grains, protocol.steps = 4000: 0.25 s each (20); 285 grains (columns = 30, rows = 10):
# 0.86 s (20); block (1,040 grains, cell list), protocol.steps = 2000: 8.9 s (10).
CHECKPOINT_SECONDS = {"registers": 0.25, "batched": 0.85, "grains": 9.0}
# Checkpoints costing more than this share of the stepping between two of them are warned of.
CHECKPOINT_SHARE = 0.1
# Memory a run holds per grain of its batch (systems x grains) and before any grain (Python, Taichi,
# NumPy). Measured 2026-12-24 10:40 UTC: the peak RSS of block strain runs on the cell list (two strains,
# protocol.settle = "md", protocol.steps = 1): 350 MB for 2 x 100,101 grains, 1,256-1,271 MB for
# 2 x 499,800, so 1.13 kB a grain and ~125 MB before (2026-12-23 it was 0.90 kB, from 2 x 99,900 and
# 2 x 399,900 grains: too few at a million). Rounded up to leave a margin. The all-pairs layouts keep no
# neighbour list (not measured at that size: one all-pairs step of 10^5 grains takes minutes).
BYTES_PER_GRAIN = 1150
BASE_BYTES = 150e6


def fire_iterations(scene: Scene) -> int:
    """FIRE's expected iterations to the default tolerance for this scene's strip length."""
    return FIRE_ITERATIONS_PER_COLUMN * scene.assembly.columns


class LongRunWarning(UserWarning):
    """The estimated stepping time is above :data:`WARN_SECONDS`."""


@dataclass
class Stage:
    """One batch the protocol steps: ``systems`` x ``grains``, up to ``steps`` steps (or iterations)."""

    label: str
    systems: int
    grains: int
    steps: int
    cutoff: float | None
    bounded: bool = False  # True: settling may stop early; ``steps`` is the cap
    typical_steps: int | None = None  # FIRE: the expected iterations (below the cap)
    rotating: bool | None = None  # the grains turn (a tangential law); None: as the scene's model (``stages_of``)
    samples: int = 0  # observations of the whole batch between chunks (a sampled F series), each US_PER_SAMPLE more
    walls: bool = False  # the systems have flat walls (the plan keeps them off the grains layout)

    @property
    def layout(self) -> str:
        """The layout the engine plan gives this batch on the CPU (the arch these rates were measured on)."""
        return plan(self.systems, self.grains, self.cutoff, arch="cpu", threads=1, walls=self.walls).layout

    @property
    def pairs(self) -> float:
        """Pairs per system the force loop visits."""
        if self.layout == "grains":
            # Neighbours within the cutoff on a hexagonal lattice (sqrt(3)/2 D^2 per grain), each pair once.
            return self.grains * math.pi * self.cutoff**2 / math.sqrt(3)
        return self.grains * (self.grains - 1) / 2

    def seconds(self, threads: int, steps: int | None = None) -> float:
        stepping = self._stepping(threads, self.expected_steps if steps is None else steps)
        # a sample: a chunk boundary and a force evaluation of the batch (about one step) with its copy to NumPy
        return stepping + self.samples * (US_PER_SAMPLE * 1e-6 + self._stepping(threads, 1))

    def _stepping(self, threads: int, steps: int) -> float:
        friction = FRICTION_COST.get(self.layout, 1.0) if self.rotating else 1.0
        if self.layout == "grains":  # grains in parallel
            per_step = US_PER_STEP_CELLS * 1e-6 + self.grains * NS_PER_GRAIN_CELLS * 1e-9 * (
                self.cutoff / 2.5
            ) ** 2 / max(1, threads)
            return self.systems * steps * per_step * friction
        ns = NS_PER_PAIR_REGISTERS if self.layout == "registers" else NS_PER_PAIR_FIELDS
        rounds = math.ceil(self.systems / max(1, threads))  # systems in parallel, one per thread
        return rounds * steps * self.pairs * ns * 1e-9 * friction

    @property
    def expected_steps(self) -> int:
        return self.typical_steps if self.typical_steps is not None else self.steps


@dataclass
class Estimate:
    stages: list[Stage]
    threads: int
    hints: list[str] = field(default_factory=list)

    @property
    def seconds(self) -> float:
        return sum(s.seconds(self.threads) for s in self.stages)

    @property
    def pair_steps(self) -> float:
        return sum(s.systems * s.pairs * s.expected_steps for s in self.stages)

    def line(self) -> str:
        """One line: the estimate, what it is made of, and what would shorten it."""
        big = max(self.stages, key=lambda s: s.seconds(self.threads))
        up_to = "up to " if any(s.bounded and s.typical_steps is None for s in self.stages) else ""
        what = (
            f"{big.systems:,} system{'s' if big.systems != 1 else ''} x {big.grains:,} grains x "
            f"{up_to}{big.expected_steps:,} {'iterations' if big.typical_steps is not None else 'steps'}"
            f" ({'cell list' if big.layout == 'grains' else 'all pairs'})"
        )
        more = f" in {len(self.stages)} stages, the largest {what}" if len(self.stages) > 1 else f": {what}"
        text = f"this run is estimated at {up_to}{format_seconds(self.seconds)} of stepping on {self.threads} "
        text += f"thread{'s' if self.threads != 1 else ''}{more}"
        if self.hints:
            text += "; shorter: " + "; ".join(self.hints)
        return text


def format_seconds(s: float) -> str:
    if s < 1:
        return "< 1 s"
    if s < 90:
        return f"~{s:.0f} s"
    if s < 5400:
        return f"~{s / 60:.0f} min"
    if s < 2 * 86400:
        return f"~{s / 3600:.1f} h"
    return f"~{s / 86400:.0f} days"


def stages_of(scene: Scene) -> list[Stage]:
    """The batches a scene's protocol will step, without building an engine: the protocol's own count
    (``ProtocolSection.stages``), each turning as the scene's model does unless the protocol said otherwise."""
    return [s if s.rotating is not None else dataclasses.replace(s, rotating=scene.model.rotates)
            for s in scene.protocol.stages(scene)]  # fmt: skip


def rest_stage(scene: Scene, variants: int, wanted: bool) -> list[Stage]:
    """The free-ended FIRE settle that measures each variant's rest state first (strain_origin or
    origin = "rest"): one system per variant, FIRE's expected iterations."""
    if not wanted or variants == 0:
        return []
    from .lattice import Lattice

    asm = scene.assembly
    n = Lattice(asm.columns, asm.rows, scene.model.diameter).n
    cap = math.ceil(getattr(scene.protocol, "t_final", 5000.0) / scene.integrator.dt)
    typical = min(cap, fire_iterations(scene))
    # (the rest state is the frictionless model's: Model.frictionless)
    return [Stage("rest state (FIRE, free ends)", variants, n, cap, scene.model.cutoff, True, typical, rotating=False)]


def estimate(scene: Scene, threads: int | None = None) -> Estimate:
    """The expected stepping time of a scene, with hints to shorten it."""
    threads = threads or scene.backend.threads or backend.available_cores()
    stages = stages_of(scene)
    est = Estimate(stages, threads)
    if stages:
        est.hints = _hints(scene, est)
    return est


def _hints(scene: Scene, est: Estimate) -> list[str]:
    hints = []
    big = max(est.stages, key=lambda s: s.seconds(est.threads))
    if big.layout != "grains" and big.grains >= LARGE_N_THRESHOLD:
        cut = dataclasses.replace(big, cutoff=2.5)
        hints.append(
            f"a cutoff (--set model.cutoff=2.5) moves the {big.grains:,} grains to the cell list: "
            f"{format_seconds(cut.seconds(est.threads))} (it changes the physics: see results.json 'truncation')"
        )
    # (FIRE does not move the angles: a frictional settle runs by MD, protocols.strain)
    if big.bounded and big.typical_steps is None and big.layout != "registers" and not scene.model.rotates:
        typical = fire_iterations(scene)
        fire = dataclasses.replace(big, bounded=True, typical_steps=min(big.steps, typical))
        hints.append(
            f"protocol.settle=fire (typically ~{fire.typical_steps:,} iterations: "
            f"{format_seconds(fire.seconds(est.threads))})"
        )
    strains = getattr(scene.protocol, "strains", None)
    if strains and len(strains) > 2:
        hints.append(f"fewer strains (protocol.strains has {len(strains)}; each is a system)")
    if any(s.label.endswith("(paper)") for s in est.stages):
        hints.append("a shorter protocol.t_paper")
    return hints


def warn_if_long(scene: Scene, threshold: float = WARN_SECONDS, threads: int | None = None,
                 checkpoints: bool = True) -> Estimate | None:  # fmt: skip
    """Warn (:class:`LongRunWarning`) with :meth:`Estimate.line` when the estimate is above ``threshold``,
    and (:class:`CheckpointCostWarning`, with ``checkpoints``: the run writes a folder) when
    ``output.checkpoint_every`` is so short that the checkpoints would cost more than
    :data:`CHECKPOINT_SHARE` of the stepping between them."""
    try:
        est = estimate(scene, threads)
    except Exception:  # noqa: BLE001 - an estimate must never stop a run; the run reports its own errors
        return None
    if est.stages and est.seconds > threshold:
        warnings.warn(LongRunWarning(est.line()), stacklevel=2)
    text = checkpoint_cost_line(scene, est) if checkpoints and est.stages else None
    if text:
        warnings.warn(CheckpointCostWarning(text), stacklevel=2)
    return est


class CheckpointCostWarning(UserWarning):
    """``output.checkpoint_every`` is shorter than a checkpoint's own cost allows."""


def checkpoint_cost_line(scene: Scene, est: Estimate) -> str | None:
    """One line when the periodic checkpoints would cost more than :data:`CHECKPOINT_SHARE` of the
    stepping between two of them (in the stage with the most stepping), with the shortest interval
    that keeps them below it; None when they cost less, or none would fall."""
    steps, seconds = checkpoint_interval(scene.output.checkpoint_every, scene.source)
    if steps is None and seconds is None:
        return None
    big = max(est.stages, key=lambda s: s.seconds(est.threads))
    cost = CHECKPOINT_SECONDS[big.layout]
    per_step = big.seconds(est.threads, steps=1)
    if steps is not None:
        if steps >= sum(s.steps for s in est.stages) or per_step <= 0:
            return None  # the run ends before the first one
        between = steps * per_step
        given = f"{steps:,} steps"
        at_least = _round_up(cost / (CHECKPOINT_SHARE * per_step))
        instead = f'every {at_least:,} steps or more, or a wall interval such as the default "10min"'
    else:
        between, given = seconds, f'"{scene.output.checkpoint_every}"'
        instead = f'every {format_interval(cost / CHECKPOINT_SHARE)} or more (the default is "10min")'
    if cost <= CHECKPOINT_SHARE * between:
        return None
    times = cost / between
    shown = f"{times:,.0f}" if times >= 10 else f"{times:.2g}"
    return (
        f"output.checkpoint_every = {given} is shorter than a checkpoint's cost allows: each costs ~{cost:g} s "
        f"(the state saved, the engine built again), {shown} times the ~{_short_seconds(between)} of stepping "
        f"between two; checkpoint {instead}"
    )


def _round_up(x: float) -> int:
    """``x`` rounded up to two significant digits (a number to type)."""
    if x <= 1:
        return 1
    unit = 10 ** max(0, math.floor(math.log10(x)) - 1)
    return int(math.ceil(x / unit) * unit)


def _short_seconds(s: float) -> str:
    if s < 1e-3:
        return f"{s * 1e6:.3g} us"
    if s < 1:
        return f"{s * 1e3:.3g} ms"
    return format_seconds(s).lstrip("~")


def format_interval(s: float) -> str:
    """A wall interval as output.checkpoint_every reads it: "3s", "2min", "1h" (rounded up)."""
    if s <= 90:
        return f'"{math.ceil(s)}s"'
    if s <= 5400:
        return f'"{math.ceil(s / 60)}min"'
    return f'"{math.ceil(s / 3600)}h"'


# ------------------------------------------------------------------ memory
def available_memory() -> tuple[float, str] | None:
    """Bytes this process may still use, and where that figure comes from: the least of the memory
    available now (MemAvailable in /proc/meminfo, else the free physical pages) and what a cgroup v2
    or v1 limit leaves; None where none of them can be read."""
    found: list[tuple[float, str]] = []
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    found.append((float(line.split()[1]) * 1024, "MemAvailable in /proc/meminfo"))
                    break
    except (OSError, ValueError, IndexError):
        pass
    if not found:
        try:
            free = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
            if free > 0:
                found.append((float(free), "the free physical memory"))
        except (AttributeError, ValueError, OSError):
            pass
    for limit, usage in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                         ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                          "/sys/fs/cgroup/memory/memory.usage_in_bytes")):  # fmt: skip
        try:
            with open(limit) as fh:
                text = fh.read().strip()
            if text == "max" or int(text) >= 2**60:  # no limit
                continue
            with open(usage) as fh:
                found.append((float(int(text) - int(fh.read().strip())), f"the memory limit of this cgroup ({limit})"))
        except (OSError, ValueError):
            continue
    return min(found) if found else None


def memory_needed(scene: Scene) -> tuple[int, int, float] | None:
    """(systems, grains per system, bytes) of the scene's batch by :data:`BYTES_PER_GRAIN`, counted
    without building it; None where its size is not known before the run."""
    try:
        shape = scene.protocol.batch_shape(scene)
    except InputError:
        raise
    except Exception:  # noqa: BLE001 - a count that fails here is the run's to report
        return None
    if shape is None:
        return None
    systems, grains = shape
    return systems, grains, BASE_BYTES + systems * grains * BYTES_PER_GRAIN


def check_memory(scene: Scene, available: tuple[float, str] | None = None) -> None:
    """Refuse (InputError, exit 2), before any work, a batch this machine's memory cannot hold, with
    the estimate and the limit; ``available`` (bytes, where from) is for tests (default:
    :func:`available_memory`). Nothing is refused where the memory cannot be read."""
    need = memory_needed(scene)
    available = available if available is not None else available_memory()
    if need is None or available is None:
        return
    systems, grains, needed = need
    limit, where = available
    if needed <= limit:
        return
    asm = scene.assembly
    what = f"{systems:,} system{'s' if systems != 1 else ''} x {grains:,} grains"
    raise InputError(
        "assembly.columns x assembly.rows",
        (asm.columns, asm.rows),
        f"a lattice this machine's memory can hold: {what} need ~{format_bytes(needed)} (~{BYTES_PER_GRAIN} bytes "
        f"a grain), and {format_bytes(limit)} is available ({where}), enough for ~{largest_batch(limit):,} grains "
        "in all; fewer grains or fewer systems (each strain or configuration is one)",
        scene.source,
    )


def largest_batch(available: float) -> int:
    """The most grains (systems x grains per system) a run can hold in ``available`` bytes, by the same
    count as :func:`memory_needed`."""
    return max(0, int((available - BASE_BYTES) // BYTES_PER_GRAIN))


def format_bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 1e3:.3g} kB"


__all__ = [
    "BYTES_PER_GRAIN",
    "CHECKPOINT_SECONDS",
    "CheckpointCostWarning",
    "Estimate",
    "LongRunWarning",
    "Stage",
    "WARN_SECONDS",
    "available_memory",
    "check_memory",
    "checkpoint_cost_line",
    "estimate",
    "largest_batch",
    "memory_needed",
    "stages_of",
    "warn_if_long",
]
