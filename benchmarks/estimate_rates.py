"""Measure the one-thread rates that ``taigran.estimate`` multiplies pairs x steps by.

    python benchmarks/estimate_rates.py

Prints ns per pair-step of the register and fields layouts (all pairs) and the cell list's
fixed cost per step and ns per grain-step at cutoff 2.5 D, with the constants the module
uses today beside them. One thread, so the figures do not depend on the core count.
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
        over = [f"assembly.columns={cols}", f"assembly.rows={cols}", 'assembly.config=""', "model.cutoff=2.5"]
        cells.append(_time_steps(over, 400))
    (n1, s1), (n2, s2) = cells
    per_grain = (s2 - s1) / (n2 - n1)
    rows["cells ns/grain-step (cutoff 2.5)"] = (per_grain * 1e9, estimate.NS_PER_GRAIN_CELLS)
    rows["cells us/step fixed"] = ((s1 - per_grain * n1) * 1e6, estimate.US_PER_STEP_CELLS)
    print(json.dumps(provenance(), indent=1, default=str))
    print(f"{'rate':40s} {'measured':>10s} {'in taigran.estimate':>20s}")
    for k, (measured, used) in rows.items():
        print(f"{k:40s} {measured:10.3g} {used:20.3g}")


if __name__ == "__main__":
    main()
