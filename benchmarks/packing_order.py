"""Does the grains' order in memory matter? The grains layout on a deposited packing, in the order the grains were
dropped and sorted along a Morton (Z-order) curve, side by side in one run (issue 29's reordering).

A deposit (``taigran.packing``: uniform sizes 0.8-1.2 D, about as high as it is wide) numbers its grains in the
order they fell: along x at random, so that a grain's neighbours lie anywhere in memory. Today's lattices are
numbered column by column, already in spatial order. Both orders of the same packing are built as GrainsEngines
(the paper's model, binding cut at 2.5 D, Gear-5 at dt = 1e-3, nothing held) and ``advance(steps)`` is timed
alternately, best of ``--rounds``; each also numbered by vertical strips of about a grain's width, bottom up in each
(the lattices' column order). ``--assembly block`` takes the large-scaling block (a hexagonal lattice, its end columns
held) in its column order, shuffled at random (the worst case), and the shuffle sorted along the curve and by strips.

    python benchmarks/packing_order.py                                  # deposits of 1e4 and 1e5 grains
    python benchmarks/packing_order.py --assembly block --sizes 1000000 # the block, shuffled (seconds to build)

Writes ``results.json`` to ``benchmarks/out/packing_order/`` (or ``--out``).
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


def morton_order(x: np.ndarray, bits: int = 16) -> np.ndarray:
    """The permutation that sorts points (n, 2) along a Morton curve of 2^bits cells a side."""
    lo, span = x.min(axis=0), np.ptp(x, axis=0).max() or 1.0
    q = np.minimum(((x - lo) / span * (2**bits - 1)).astype(np.uint64), 2**bits - 1)
    code = np.zeros(len(x), np.uint64)
    for b in range(bits):
        for axis in (0, 1):
            code |= ((q[:, axis] >> np.uint64(b)) & np.uint64(1)) << np.uint64(2 * b + axis)
    return np.argsort(code, kind="stable")


def strip_order(x: np.ndarray, width: float = 1.0) -> np.ndarray:
    from taigran.packing import strip_order as by_strips

    return by_strips(x, width)


def deposit(n: int, seed: int = 0):
    from taigran import packing

    rng = np.random.default_rng(seed)
    d = packing.draw_diameters(n, rng, "uniform", lo=0.8, hi=1.2)
    x = packing.deposit(d, math.sqrt(n * 0.95), rng)
    return x, d


def engine(x, d, types, hold=None, end=None):
    from taigran.engine import GrainsEngine, SystemSpec
    from taigran.model import Model

    spec = SystemSpec(x, types, Model(), diameters=d, masses=d**2, hold=hold, end=end)
    return GrainsEngine([spec], dt=1e-3, cutoff=2.5)


def orders(assembly: str, n: int) -> tuple[dict, float]:
    """The engines to time, by the name of their order, and the seconds the assembly took to make."""
    t0 = time.perf_counter()
    if assembly == "deposit":
        x, d = deposit(n)
        types = np.zeros(n, np.int32)
        made = time.perf_counter() - t0
        return {name: engine(x[p], d[p], types) for name, p in (("deposited", np.arange(n)),
                ("morton", morton_order(x)), ("strips", strip_order(x)))}, made  # fmt: skip
    spec = _common.block_spec(_common.block_lattice(n))
    x, types, hold, end = spec.positions, spec.types, np.asarray(spec.hold), np.asarray(spec.end)
    d = np.ones(len(x))
    shuffle = np.random.default_rng(0).permutation(len(x))
    sort = shuffle[morton_order(x[shuffle])]
    made = time.perf_counter() - t0
    return {name: engine(x[p], d[p], types[p], hold[p], end[p])
            for name, p in (("columns", np.arange(len(x))), ("shuffled", shuffle), ("morton", sort),
                            ("strips", shuffle[strip_order(x[shuffle], np.sqrt(3) / 2)]))}, made  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--assembly", choices=("deposit", "block"), default="deposit")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=HERE / "out" / "packing_order")
    args = ap.parse_args(argv)
    import taigran

    taigran.backend.init(arch="cpu")
    rows = []
    for n in args.sizes:
        sims, made_s = orders(args.assembly, n)
        steps = max(10, min(1000, int(1.0 / (100e-9 * n))))
        best = dict.fromkeys(sims, math.inf)
        for sim in sims.values():
            sim.advance(steps)  # compiled, and its list in use
        for _ in range(args.rounds):
            for name, sim in sims.items():
                t = time.perf_counter()
                sim.advance(steps)
                best[name] = min(best[name], (time.perf_counter() - t) / steps)
        row = {"assembly": args.assembly, "grains": next(iter(sims.values())).N, "made_s": made_s, "steps": steps,
               "ms_per_step": {k: v * 1e3 for k, v in best.items()},
               "over_morton": {k: v / best["morton"] for k, v in best.items()},
               "rebuilds": {k: s.rebuilds for k, s in sims.items()}}  # fmt: skip
        rows.append(row)
        print(json.dumps(row), flush=True)
        del sims
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"provenance": _common.provenance(), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
