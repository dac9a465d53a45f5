"""Measure the one-thread rates that ``taigran.estimate`` multiplies pairs x steps by.

    python benchmarks/estimate_rates.py

Prints ns per pair-step of the register and fields layouts (all pairs), the cell list's
fixed cost per step and ns per grain-step at cutoff 2.5 D, and what friction multiplies the register
layout's and the fields loop's step by, with the constants the module uses today beside them. One thread, so the figures
do not depend on the core count.
"""

from __future__ import annotations

import json
import time

import numpy as np


def _time_steps(overrides: list[str], steps: int) -> tuple[int, float]:
    from taigran.config import load_scene
    from taigran.protocols.settle import make_engine, strain_systems

    scene = load_scene("strain", overrides)
    _, specs = strain_systems(scene)
    sim = make_engine(scene, specs[:1])
    sim.set_step_cap(2**40)
    sim.advance(4)  # compile and start
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        sim.advance(steps)
        best = min(best, (time.perf_counter() - t) / steps)
    return sim.N, best


FRICTION = ["model.tangential=linear_history", "model.k_t=20", "model.mu=0.3"]


def _friction_factor(overrides: list[str], steps: int, registers: bool) -> tuple[int, float]:
    """The frictional step's cost over the frictionless one, both in the register layout (its default kernel for
    one system) or both in the fields loop, timed side by side, interleaved, best of five each."""
    from taigran.config import load_scene
    from taigran.engine import Simulation
    from taigran.protocols.settle import strain_systems

    sims = []
    for extra in ([], FRICTION):
        scene = load_scene("strain", overrides + extra)
        _, specs = strain_systems(scene)
        sim = Simulation(specs[:1], dt=scene.integrator.dt, registers=registers)
        sim.set_step_cap(2**40)
        sim.advance(4)
        sims.append(sim)
    best = [np.inf, np.inf]
    for _ in range(5):
        for k, sim in enumerate(sims):
            t = time.perf_counter()
            sim.advance(steps)
            best[k] = min(best[k], (time.perf_counter() - t) / steps)
    return sims[0].N, best[1] / best[0]


def main() -> None:
    from _common import provenance

    import taigran
    from taigran import estimate

    taigran.backend.init(arch="cpu", precision="f64", threads=1)
    rows = {}
    n, s = _time_steps([], 100_000)
    rows["registers ns/pair-step (15 grains)"] = (s / (n * (n - 1) / 2) * 1e9, estimate.NS_PER_PAIR_REGISTERS)
    n, s = _time_steps(["assembly.columns=20", "assembly.rows=10", 'assembly.config=""'], 2_000)
    rows[f"fields ns/pair-step ({n} grains)"] = (s / (n * (n - 1) / 2) * 1e9, estimate.NS_PER_PAIR_FIELDS)
    cells = []
    for cols in (40, 100):
        over = [
            f"assembly.columns={cols}",
            f"assembly.rows={cols}",
            'assembly.config=""',
            "model.cutoff=2.5",
            "protocol.window=lattice",
        ]  # (a rest-length strip is at most 2,000 grains)
        cells.append(_time_steps(over, 400))
    (n1, s1), (n2, s2) = cells
    per_grain = (s2 - s1) / (n2 - n1)
    rows["cells ns/grain-step (cutoff 2.5)"] = (per_grain * 1e9, estimate.NS_PER_GRAIN_CELLS)
    rows["cells us/step fixed"] = ((s1 - per_grain * n1) * 1e6, estimate.US_PER_STEP_CELLS)
    for over, steps, registers in (
        ([], 20_000, True),
        ([], 20_000, False),
        (["assembly.columns=20", "assembly.rows=10", 'assembly.config=""'], 1_000, False),
    ):
        n, factor = _friction_factor(over, steps, registers)
        layout = "registers" if registers else "batched"
        rows[f"friction x, {layout} ({n} grains)"] = (factor, estimate.FRICTION_COST[layout])
    # (the cell list's: benchmarks/friction_cost.py, friction_over_frictionless; FRICTION_COST["grains"])
    print(json.dumps(provenance(), indent=1, default=str))
    print(f"{'rate':40s} {'measured':>10s} {'in taigran.estimate':>20s}")
    for k, (measured, used) in rows.items():
        print(f"{k:40s} {measured:10.3g} {used:20.3g}")


if __name__ == "__main__":
    main()
