"""What friction costs small systems: the strain scene's strip (15 grains, its first strain's affine start, Gear-5
at the scene's dt) in batches of 1, 4 and 16, with and without ``tangential = "linear_history"`` (k_t = 20,
mu = 0.3), in every kernel that runs it, side by side in one run; and what the energy ledger
(``Engine.record_dissipation``) adds to the frictionless and the frictional step in the pairs kernel.

Competitors: the frictionless batch in its default kernel (``plan.register_kernel``: pairs below 4 systems a thread,
lanes from there on, with friction too), and the frictional batch in each of the register layout's kernels
(``lanes``, ``pairs``, ``registers``) and the fields loop (``registers=False``, where a frictional strip ran before
the register layout turned grains). Each round times every competitor once, interleaved; each one's cost is its
best round.

    python benchmarks/friction_small.py                 # batches of 1, 4 and 16, 5 rounds, the machine's threads
    python benchmarks/friction_small.py --threads 1 --batches 1

Writes benchmarks/out/friction_small/friction_small.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _common  # noqa: E402

OUT = HERE / "out" / "friction_small"
FRICTION = ["model.tangential=linear_history", "model.k_t=20", "model.mu=0.3"]
COMPETITORS = {  # name: (frictional, Simulation's keyword arguments, whether it books the energy ledger)
    "frictionless, default kernel": (False, {}, False),
    "frictionless, pairs": (False, {"kernel": "pairs"}, False),
    "frictionless + ledger, pairs": (False, {"kernel": "pairs"}, True),
    "friction, lanes": (True, {"kernel": "lanes"}, False),
    "friction, pairs": (True, {"kernel": "pairs"}, False),
    "friction + ledger, pairs": (True, {"kernel": "pairs"}, True),
    "friction, registers": (True, {"kernel": "registers"}, False),
    "friction, fields loop": (True, {"registers": False}, False),
}


def _engines(batch: int) -> dict:
    from taigran.config import load_scene
    from taigran.engine import Simulation
    from taigran.protocols.settle import strain_systems

    engines = {}
    for name, (frictional, kwargs, ledger) in COMPETITORS.items():
        scene = load_scene("strain", FRICTION if frictional else [])
        _, specs = strain_systems(scene)
        sim = Simulation([specs[0]] * batch, dt=scene.integrator.dt, **kwargs)
        if ledger:
            sim.record_dissipation()
        sim.set_step_cap(2**40)
        sim.advance(4)  # compile and start
        engines[name] = sim
    return engines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=40_000, help="system-steps a timed call (divided by the batch)")
    ap.add_argument("--threads", type=int, default=None, help="CPU threads (default: the machine's)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)

    import taigran

    taigran.backend.init(arch="cpu", precision="f64", threads=args.threads)
    rows = []
    for batch in args.batches:
        engines = _engines(batch)
        steps = max(1, args.steps // batch)
        best = dict.fromkeys(engines, float("inf"))
        for _ in range(args.rounds):
            for name, sim in engines.items():
                t = time.perf_counter()
                sim.advance(steps)
                best[name] = min(best[name], (time.perf_counter() - t) / steps)
        base = best["frictionless, default kernel"]
        for name, sim in engines.items():
            row = {
                "batch": batch,
                "competitor": name,
                "layout": sim.plan.label,
                "us_per_step": best[name] * 1e6,
                "over_frictionless": best[name] / base,
                "over_pairs": best[name] / best["friction, pairs"],
            }
            rows.append(row)
            print(f"B = {batch:3d}  {name:30s} {row['layout']:20s} {row['us_per_step']:9.3f} us a step  "
                  f"x{row['over_frictionless']:.2f} frictionless  x{row['over_pairs']:.2f} pairs")  # fmt: skip
        del engines
    args.out.mkdir(parents=True, exist_ok=True)
    out = {"provenance": _common.provenance(), "threads": taigran.backend.cpu_threads(), "rows": rows}
    (args.out / "friction_small.json").write_text(json.dumps(out, indent=1, default=str))
    print(f"wrote {args.out / 'friction_small.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
