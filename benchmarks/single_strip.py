"""One 15-grain strip on one core: the register loop, the pairs-in-lanes kernel and LAMMPS, side by side.

Each round times every competitor once, in turn (LAMMPS, then taigran's kernels), so that load from
other users of the machine hits all of them alike; the best round of each is its rate. taigran runs
on one thread (``taigran.backend.init(threads=1)``), LAMMPS serial with ``OMP_NUM_THREADS=1``
(``lammps_peer.run_lammps``), the same strip (``_common.strip_spec``: the paper's configuration,
ends held in x, affine start at the strain of throughput.py), dt = 1e-3. Before the rounds each
kernel's first launch is timed on a fresh kernel cache (its cold compile); after them the two
kernels of a scheme, having taken the same steps, are checked bit for bit.

    python benchmarks/single_strip.py             # about a minute and a half
    python benchmarks/single_strip.py --quick     # seconds: Gear-5 only, 2 short rounds
    python benchmarks/single_strip.py --rounds 9 --target 0.5

Writes benchmarks/out/single_strip/single_strip.json (rates, ratios, cold compiles, provenance).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import lammps_peer  # noqa: E402
from _common import provenance, strip_spec  # noqa: E402

import taigran  # noqa: E402

OUT = HERE / "out" / "single_strip"
KERNELS = ("registers", "pairs")
SCHEMES = ("gear5", "verlet")
DT = 1e-3


def make(scheme: str, kernel: str):
    """A warmed-up engine on the strip and the seconds its first launch took (compile or cache load)."""
    from taigran.engine import Simulation

    sim = Simulation([strip_spec()], dt=DT, scheme=scheme, kernel=kernel)
    t0 = time.perf_counter()
    sim.advance(10)
    return sim, time.perf_counter() - t0


def calibrate(sim, target_s: float) -> int:
    """Steps per timed call so that one call takes about ``target_s``."""
    n = 20000
    t0 = time.perf_counter()
    sim.advance(n)
    return int(max(n, n * target_s / max(time.perf_counter() - t0, 1e-6)))


def lammps_round(workdir: Path, lmp: str) -> dict:
    r = lammps_peer.run_lammps(workdir, lmp)
    return {"steps_per_s": r.steps_per_s, "cpu_percent": r.cpu_percent}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="Gear-5 only, 2 rounds of ~0.05 s (a smoke run, not a measurement)")  # fmt: skip
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--target", type=float, default=0.4, help="seconds per timed call of each competitor")
    ap.add_argument("--lammps-steps", type=int, default=200000)
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    rounds, target, lam_steps = (2, 0.05, 20000) if args.quick else (args.rounds, args.target, args.lammps_steps)
    # quick: one scheme, so two cold compiles instead of four (each kernel pair's bit check still runs)
    schemes = SCHEMES[:1] if args.quick else SCHEMES
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    # A fresh kernel cache: the first launch of each kernel is its cold compile.
    cache = tempfile.TemporaryDirectory(prefix="taigran-single-strip-")
    taigran.backend.init(threads=1, cache_dir=cache.name)
    res: dict = {"provenance": provenance(), "dt": DT, "rounds": rounds, "target_s": target, "cold_compile_s": {}}
    sims, steps = {}, {}
    for scheme in schemes:
        for kernel in KERNELS:
            label = f"{scheme}/{kernel}"
            sims[label], res["cold_compile_s"][label] = make(scheme, kernel)
            print(f"{label}: first launch (cold compile) {res['cold_compile_s'][label]:.2f} s", flush=True)
        n = calibrate(sims[f"{scheme}/registers"], target)
        for kernel in KERNELS:  # the same steps for both kernels of a scheme: their states must agree
            steps[f"{scheme}/{kernel}"] = n
        sims[f"{scheme}/pairs"].advance(20000)

    lmp = None if args.no_lammps else lammps_peer.find_lmp()
    workdir = out / "lammps"
    if lmp:
        lammps_peer.write_inputs(workdir, strip_spec(), DT, lam_steps, dump=False)
        res["lammps_version"] = lammps_peer.lammps_version(lmp)
    else:
        print("LAMMPS: no lmp on the PATH (or --no-lammps); taigran only", flush=True)

    best = dict.fromkeys(sims, float("inf"))
    cpu_share = dict.fromkeys(sims, 0.0)
    lam: list[dict] = []
    for r in range(rounds):
        if lmp:
            lam.append(lammps_round(workdir, lmp))
        for label, sim in sims.items():
            c0, t0 = time.process_time(), time.perf_counter()
            sim.advance(steps[label])
            wall = time.perf_counter() - t0
            if wall < best[label]:
                best[label], cpu_share[label] = wall, (time.process_time() - c0) / wall
        line = ", ".join(f"{k} {steps[k] / best[k]:.3g}" for k in sims)
        print(f"round {r + 1}/{rounds}: {line}" + (f", LAMMPS {lam[-1]['steps_per_s']:.3g}" if lmp else ""), flush=True)

    for scheme in schemes:  # the same steps taken: the same bits
        a, b = (sims[f"{scheme}/{k}"].derivatives() for k in KERNELS)
        np.testing.assert_array_equal(a, b)
    res["bit_identical"] = True
    # the pairs kernel's way with its contact candidates (pairs.statics): chunked for the strip in lattice order
    res["steps_per_s"] = {k: steps[k] / best[k] for k in sims}
    res["cpu_per_wall_of_best"] = cpu_share
    res["pairs_over_registers"] = {s: res["steps_per_s"][f"{s}/pairs"] / res["steps_per_s"][f"{s}/registers"]
                                   for s in schemes}  # fmt: skip
    if lam:
        top = max(x["steps_per_s"] for x in lam)
        res["lammps"] = {"steps_per_s": top, "all_steps_per_s": [x["steps_per_s"] for x in lam],
                         "cpu_percent": [x["cpu_percent"] for x in lam], "steps": lam_steps}  # fmt: skip
        res["ratio_to_lammps"] = {k: v / top for k, v in res["steps_per_s"].items()}
    res["provenance_end"] = provenance(versions=False)
    (out / "single_strip.json").write_text(json.dumps(res, indent=1, default=str))

    print(f"\none strip, one core, dt = {DT} (best of {rounds} interleaved rounds):")
    for k, v in res["steps_per_s"].items():
        ratio = f"  {res['ratio_to_lammps'][k]:.2f}x LAMMPS" if lam else ""
        print(f"  {k:18s} {v:.4g} steps/s{ratio}  (cold compile {res['cold_compile_s'][k]:.1f} s)")
    if lam:
        print(f"  {'LAMMPS':18s} {res['lammps']['steps_per_s']:.4g} steps/s ({res['lammps_version']})")
    for s in schemes:
        print(f"  pairs / registers, {s}: {res['pairs_over_registers'][s]:.3f}")
    cache.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
