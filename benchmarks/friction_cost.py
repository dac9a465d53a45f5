"""What friction costs in the grains layout, and against LAMMPS: the block of large_scaling.py (an all-adhesive
hexagonal block, end columns held, binding cut at 2.5 D, affine start at a strain of -1e-4) with and without
``tangential = "linear_history"`` (k_t = 20, mu = 0.3), side by side in one run on one core.

taigran runs Gear-5 (the paper's integrator), one thread, its default pair loop (the half sweep) both ways; with
friction the same sweep takes each contact's tangential terms once (on one thread), from the lower grain's slot. LAMMPS
(Debian's ``lmp``, serial) runs velocity Verlet with ``pair granular hooke ... tangential linear_history 20 0
0.3`` and the same tabulated binding. Each round times every competitor once, interleaved; each one's cost is
its best round.

    python benchmarks/friction_cost.py                 # 1e4 and 1e5 grains, 3 rounds (~2 minutes)
    python benchmarks/friction_cost.py --quick         # seconds: 1e3 grains, one round, no LAMMPS
    python benchmarks/friction_cost.py --sizes 100000 --rounds 5

Writes benchmarks/out/friction_cost/friction_cost.json.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _common  # noqa: E402
from _common import block_lattice  # noqa: E402

import taigran  # noqa: E402
from taigran.model import Model  # noqa: E402

OUT = HERE / "out" / "friction_cost"
FRICTION = {"tangential": "linear_history", "k_t": 20.0, "mu": 0.3}


def steps_for(n: int) -> int:
    return max(20, min(2000, int(2e7 / n)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    sizes, rounds = ([1000], 1) if args.quick else (args.sizes, args.rounds)
    if taigran.backend.active() is None:  # one thread, unless a caller (the test) has started Taichi already
        taigran.backend.init(arch="cpu", threads=1)
    from large_scaling import CUTOFF, DT, block_spec, lammps_block

    from taigran.engine import GrainsEngine

    lmp = None
    if not (args.quick or args.no_lammps):
        import lammps_peer

        lmp = lammps_peer.find_lmp()
    rows = []
    for n in sizes:
        lat = block_lattice(n)
        steps = 20 if args.quick else steps_for(lat.n)
        engines = {}
        for name, model in (("frictionless", Model()), ("friction", Model(**FRICTION))):
            sim = GrainsEngine([block_spec(lat, model)], dt=DT, scheme="gear5", cutoff=CUTOFF, energy_guard=None)
            sim.advance(4)  # compile the step kernel
            engines[name] = sim
        best = dict.fromkeys([*engines, *(["lammps"] if lmp else [])], float("inf"))
        for _ in range(rounds):
            for name, sim in engines.items():
                t0 = time.perf_counter()
                sim.advance(steps)
                best[name] = min(best[name], (time.perf_counter() - t0) / steps)
            if lmp:
                run = lammps_block(lat, steps, args.out / f"lammps_{lat.n}", lmp, model=Model(**FRICTION))
                best["lammps"] = min(best["lammps"], run["s_per_step"])
        row = {"n_grains": lat.n, "steps": steps, "s_per_step": best,
               "pair_loop": {k: s.pair_loop for k, s in engines.items()},
               "bytes_per_grain": {k: s.bytes_per_grain for k, s in engines.items()},
               "friction_over_frictionless": best["friction"] / best["frictionless"],
               "lammps_over_friction": best["lammps"] / best["friction"] if lmp else None}  # fmt: skip
        rows.append(row)
        ms = {k: v * 1e3 for k, v in best.items()}
        line = (f"{lat.n:>8} grains: frictionless {ms['frictionless']:.3f} ms/step "
                f"({row['pair_loop']['frictionless']}), friction {ms['friction']:.3f} ms/step "
                f"({row['friction_over_frictionless']:.2f}x)")  # fmt: skip
        if lmp:
            line += f", LAMMPS linear_history {ms['lammps']:.3f} ms/step (taigran {row['lammps_over_friction']:.2f}x)"
        print(line)
        engines.clear()
        gc.collect()
    args.out.mkdir(parents=True, exist_ok=True)
    res = {"rows": rows, "rounds": rounds, "friction": FRICTION, "provenance": _common.provenance()}
    (args.out / "friction_cost.json").write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
