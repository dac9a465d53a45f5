"""What a run will cost before it starts: pairs x steps x a measured rate, and what would shorten it.

The rates are nanoseconds per pair-step (per grain-step for the cell list) of one thread,
measured on a 2.0 GHz AVX-512 core on 2026-12-16 with ``python benchmarks/estimate_rates.py``
(benchmarks/RESULTS.md); another machine runs faster or slower, so
the figure is an order of magnitude, not a promise. The progress line shows the measured
rate once the run is under way. Compilation is not included.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

from . import backend
from .config import Scene
from .engine.grains import LARGE_N_THRESHOLD, use_large
from .engine.registers import MAX_GRAINS as REGISTER_GRAINS

# ns per pair-step on one thread, by layout (measured, see the module docstring).
NS_PER_PAIR_REGISTERS = 5.7  # systems of up to 20 grains, the whole system in registers
NS_PER_PAIR_FIELDS = 6.5  # larger systems, all pairs, one system per thread
NS_PER_GRAIN_CELLS = 114.0  # the cell-list layout at cutoff 2.5 D (scales with cutoff^2)
US_PER_STEP_CELLS = 16.0  # its fixed cost per step (neighbour-list checks, launches)
# Above this many seconds of stepping the runner says so before it starts (and how to shorten it).
WARN_SECONDS = 60.0
# FIRE's iterations to the default tolerance grow with the strip's length: ~25 per column
# (measured: 6 columns ~140, 40 columns ~430; doubled for safety), never above the cap.
FIRE_ITERATIONS_PER_COLUMN = 25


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

    @property
    def layout(self) -> str:
        if use_large(self.grains, self.cutoff):
            return "cells"
        return "registers" if self.grains <= REGISTER_GRAINS else "fields"

    @property
    def pairs(self) -> float:
        """Pairs per system the force loop visits."""
        if self.layout == "cells":
            # Neighbours within the cutoff on a hexagonal lattice (sqrt(3)/2 D^2 per grain), each pair once.
            return self.grains * math.pi * self.cutoff**2 / math.sqrt(3)
        return self.grains * (self.grains - 1) / 2

    def seconds(self, threads: int, steps: int | None = None) -> float:
        steps = self.expected_steps if steps is None else steps
        if self.layout == "cells":  # grains in parallel
            per_step = US_PER_STEP_CELLS * 1e-6 + self.grains * NS_PER_GRAIN_CELLS * 1e-9 * (
                self.cutoff / 2.5
            ) ** 2 / max(1, threads)
            return self.systems * steps * per_step
        ns = NS_PER_PAIR_REGISTERS if self.layout == "registers" else NS_PER_PAIR_FIELDS
        rounds = math.ceil(self.systems / max(1, threads))  # systems in parallel, one per thread
        return rounds * steps * self.pairs * ns * 1e-9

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
            f" ({'cell list' if big.layout == 'cells' else 'all pairs'})"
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
    """The batches a scene's protocol will step, without building an engine."""
    kind = scene.protocol.kind
    proto = scene.protocol
    if kind == "collide":
        from .protocols.collide import run_time

        return [Stage("collide", proto.phases, 2, math.ceil(run_time(scene) / scene.integrator.dt), None)]
    if kind == "pull":
        from .protocols.pull import pull_variants

        return _rest_stage(scene, len(pull_variants(scene)), proto.origin == "rest") + _pull_stages(scene)
    if kind not in ("strain", "reproduce"):
        return []
    return _strain_stages(scene)


def _rest_stage(scene: Scene, variants: int, wanted: bool) -> list[Stage]:
    """The free-ended FIRE settle that measures each variant's rest state first (strain_origin or
    origin = "rest"): one system per variant, FIRE's expected iterations."""
    if not wanted or variants == 0:
        return []
    from .lattice import Lattice

    asm = scene.assembly
    n = Lattice(asm.columns, asm.rows, scene.model.diameter).n
    cap = math.ceil(getattr(scene.protocol, "t_final", 5000.0) / scene.integrator.dt)
    typical = min(cap, fire_iterations(scene))
    return [Stage("rest state (FIRE, free ends)", variants, n, cap, scene.model.cutoff, True, typical)]


def _pull_stages(scene: Scene) -> list[Stage]:
    proto = scene.protocol
    cutoff = scene.model.cutoff
    if proto.method == "dynamic":  # MD, one system per (configuration, speed)
        b, n = proto.batch_shape(scene)
        from .lattice import Lattice

        L0 = Lattice(scene.assembly.columns, scene.assembly.rows, scene.model.diameter).L0
        steps = math.ceil(proto.max_strain * L0 / (min(proto.speeds) * scene.integrator.dt))
        return [Stage("pull (MD at set end speeds)", b, n, steps, cutoff)]
    # one FIRE settle per increment, one system per configuration (protocols.pull)
    b, n = proto.batch_shape(scene)
    rounds = math.ceil(proto.max_strain / proto.increment) + 4 * math.ceil(math.log2(proto.increment / proto.peak_tol))
    rounds = min(rounds, proto.max_increments)
    per = min(math.ceil(proto.t_final / scene.integrator.dt), fire_iterations(scene))
    return [Stage("pull (FIRE per increment)", b, n, rounds * per, cutoff, True, rounds * per)]


def _strain_stages(scene: Scene) -> list[Stage]:
    kind, proto, cutoff = scene.protocol.kind, scene.protocol, scene.model.cutoff
    from .protocols.settle import default_variants, strain_systems

    if kind == "strain":
        _, specs = strain_systems(scene)
        modes = [proto.settle]
    else:
        from .protocols.reproduce import reproduction_variants

        _, specs = strain_systems(scene, reproduction_variants(scene), lambda k: f"protocol.configs[{k}]")
        modes = ["paper" if m == "paper" else proto.settle for m in proto.modes]
    n = specs[0].n
    variants = len(reproduction_variants(scene)) if kind == "reproduce" else len(default_variants(scene))
    stages = _rest_stage(scene, variants, getattr(proto, "strain_origin", "lattice") == "rest")
    for mode in modes:
        dt = proto.paper_dt if mode == "paper" else scene.integrator.dt
        if getattr(proto, "steps", 0) > 0:
            stages.append(Stage(f"{kind} (fixed steps)", len(specs), n, proto.steps, cutoff))
        elif mode == "paper":
            stages.append(Stage(f"{kind} (paper)", len(specs), n, math.ceil(proto.t_paper / dt), cutoff))
        elif mode == "md":
            stages.append(Stage(f"{kind} (MD settle)", len(specs), n, math.ceil(proto.t_final / dt), cutoff, True))
        else:
            cap = math.ceil(proto.t_final / dt)
            typical = min(cap, fire_iterations(scene))
            stages.append(Stage(f"{kind} (FIRE)", len(specs), n, cap, cutoff, True, typical))
    return stages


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
    if big.layout != "cells" and big.grains >= LARGE_N_THRESHOLD:
        cut = Stage(big.label, big.systems, big.grains, big.steps, 2.5, big.bounded, big.typical_steps)
        hints.append(
            f"a cutoff (--set model.cutoff=2.5) moves the {big.grains:,} grains to the cell list: "
            f"{format_seconds(cut.seconds(est.threads))} (it changes the physics: see results.json 'truncation')"
        )
    if big.bounded and big.typical_steps is None and big.grains > REGISTER_GRAINS:
        typical = fire_iterations(scene)
        fire = Stage(big.label, big.systems, big.grains, big.steps, big.cutoff, True, min(big.steps, typical))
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


def warn_if_long(scene: Scene, threshold: float = WARN_SECONDS, threads: int | None = None) -> Estimate | None:
    """Warn (:class:`LongRunWarning`) with :meth:`Estimate.line` when the estimate is above ``threshold``."""
    try:
        est = estimate(scene, threads)
    except Exception:  # noqa: BLE001 - an estimate must never stop a run; the run reports its own errors
        return None
    if est.stages and est.seconds > threshold:
        warnings.warn(LongRunWarning(est.line()), stacklevel=2)
    return est


__all__ = ["Estimate", "LongRunWarning", "Stage", "WARN_SECONDS", "estimate", "stages_of", "warn_if_long"]
