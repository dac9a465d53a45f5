"""What the minimum image costs: the register loop on a hexagonal lattice open, periodic in y with a box whose
images interact, and periodic with a box so large that no image is in range (the open lattice's work plus the
minimum image itself), side by side in one run (issue 28's periodic boxes).

16 systems of a lattice of ``--columns`` columns of ``--rows`` grains (D = 1, every other column offset by D / 2,
``tests/test_periodic.periodic_lattice``'s), the paper's binding cut at 2.5 D, Gear-5 at dt = 1e-3, the register
loop (``kernel = "registers"``); ``advance(--steps)`` timed after 200 steps, best of ``--rounds`` interleaved rounds.

    python benchmarks/periodic_cost.py                  # 3 x 6 grains, 20,000 steps, 3 rounds

Writes ``results.json`` to ``benchmarks/out/periodic_cost/`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import _common  # noqa: E402


def lattice(columns: int, rows: int) -> np.ndarray:
    """The hexagonal lattice periodic in y with period ``rows`` (as tests/test_periodic.periodic_lattice)."""
    return np.array([[c * math.sqrt(3) / 2, r + 0.5 * (c % 2)] for c in range(columns) for r in range(rows)])


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--columns", type=int, default=3)
    ap.add_argument("--rows", type=int, default=6)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=HERE / "out" / "periodic_cost")
    args = ap.parse_args(argv)

    from taigran.engine import Simulation, SystemSpec
    from taigran.model import A, Model

    model = Model(k1=1e-2, k2=1e-3, cutoff=2.5)
    x = lattice(args.columns, args.rows)
    boxes = {"open": None, "periodic": (None, float(args.rows)), "far": (None, 50.0 * args.rows)}
    best: dict[str, float] = {}
    for _ in range(args.rounds):
        for name, box in boxes.items():
            specs = [SystemSpec(x, np.full(len(x), A), model, box=box) for _ in range(16)]
            sim = Simulation(specs, dt=1e-3, kernel="registers", energy_guard=None)
            sim.advance(200)
            t = time.perf_counter()
            sim.advance(args.steps)
            best[name] = min(best.get(name, math.inf), time.perf_counter() - t)
            del sim
    out = {"seconds": best, "ratio_periodic": best["periodic"] / best["open"], "ratio_far": best["far"] / best["open"],
           "grains": len(x), "systems": 16, "steps": args.steps, **_common.provenance()}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(out, indent=2))
    ratios = f"periodic {out['ratio_periodic']:.3f}x, far {out['ratio_far']:.3f}x"
    print({k: round(v, 3) for k, v in best.items()}, ratios)
    return out


if __name__ == "__main__":
    main()
