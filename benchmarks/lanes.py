"""The SIMD-lanes kernel against the register loop, side by side in one process: system-steps/s of
batches of the paper's 15-grain strip (``_common.strip_spec``, dt = 1e-3), both kernels built on the
same batch, timed in interleaved best-of rounds (the kernel that goes first alternates).

    python benchmarks/lanes.py                       # B = 1 .. 4096, Gear-5, both cores; ~2 min
    python benchmarks/lanes.py --sizes 8 256 --threads 1 --scheme verlet
    python benchmarks/lanes.py --lattice 8 3 --sizes 256      # a 20-grain strip (every grain adhesive)

Prints a table (steps/s of each kernel, lanes / registers) and writes ``lanes.json`` to
benchmarks/out/lanes/ (``--out``). Wrap it in ``flock /tmp/taigran-bench.lock`` on a shared machine.
"""

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _common  # noqa: E402

KERNELS = ("registers", "lanes")
SIZES = (1, 2, 4, 8, 16, 32, 64, 256, 1024, 4096)


def _calibrate(sim, target_s: float) -> int:
    """Steps per timed call so that the call takes ~target_s."""
    n = 16
    while True:
        t0 = time.perf_counter()
        sim.advance(n)
        wall = time.perf_counter() - t0
        if wall >= target_s / 4 or n >= 10**7:
            return max(4, int(n * target_s / max(wall, 1e-9)))
        n *= 4


def measure(B: int, scheme: str, rounds: int, target_s: float, lattice=None) -> dict:
    """Best system-steps/s of each kernel on a batch of B strips (the paper's, or an all-adhesive one on
    ``lattice`` (columns, rows))."""
    import taigran

    if lattice is None:
        spec = _common.strip_spec()
    else:
        spec = _common.strip_spec(config=None, lattice=taigran.Lattice(*lattice))
    specs = [spec] * B
    sims = {k: taigran.Simulation(specs, dt=1e-3, scheme=scheme, kernel=k) for k in KERNELS}
    t0 = time.perf_counter()
    for s in sims.values():
        s.advance(8)  # compile (or load) the kernels
    setup = time.perf_counter() - t0
    n = _calibrate(sims["registers"], target_s)
    best = {k: float("inf") for k in KERNELS}
    for r in range(rounds):
        for k in KERNELS if r % 2 == 0 else KERNELS[::-1]:
            t0 = time.perf_counter()
            sims[k].advance(n)
            best[k] = min(best[k], time.perf_counter() - t0)
    rate = {k: B * n / best[k] for k in KERNELS}
    return {"B": B, "grains": spec.n, "steps": n, "setup_s": setup, **{f"{k}_steps_per_s": rate[k] for k in KERNELS},
            "lanes_over_registers": rate["lanes"] / rate["registers"]}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=list(SIZES), help="batch sizes B")
    ap.add_argument("--scheme", default="gear5")
    ap.add_argument("--threads", type=int, default=None, help="CPU threads (default: every core)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--target", type=float, default=0.25, help="seconds per timed call")
    ap.add_argument(
        "--lattice",
        type=int,
        nargs=2,
        default=None,
        metavar=("COLUMNS", "ROWS"),
        help="an all-adhesive strip on this lattice instead of the paper's 15 grains",
    )
    ap.add_argument("--out", type=Path, default=HERE / "out" / "lanes")
    args = ap.parse_args(argv)

    import taigran

    taigran.backend.init(arch="cpu", threads=args.threads)
    threads = taigran.backend.cpu_threads()
    what = f"{args.lattice[0]}x{args.lattice[1]} lattice strip" if args.lattice else "the 15-grain strip"
    print(f"{what}, {args.scheme}, {threads} thread(s), best of {args.rounds} interleaved rounds of ~{args.target:g} s")
    print(f"{'B':>6} {'registers':>12} {'lanes':>12} {'lanes/reg':>9}   (system-steps/s)")
    rows = []
    for B in args.sizes:
        row = measure(B, args.scheme, args.rounds, args.target, args.lattice)
        rows.append(row)
        print(f"{B:6d} {row['registers_steps_per_s']:12.4g} {row['lanes_steps_per_s']:12.4g} "
              f"{row['lanes_over_registers']:9.3f}", flush=True)  # fmt: skip
    res = {"benchmark": "lanes", **_common.provenance(), "scheme": args.scheme, "threads": threads,
           "rounds": args.rounds, "target_s": args.target, "lanes": 8, "rows": rows}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    grains = f"_{rows[0]['grains']}g" if rows and args.lattice else ""
    path = args.out / f"lanes_{args.scheme}_{threads}t{grains}.json"
    path.write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
