"""The machine's float64 limits, and how close each engine layout comes to them.

1. **Peak**, on one thread, each in a fresh process (``ti.init`` happens once per process):
   independent chains of ``a = a * m + c`` coded per element (LLVM may pack them into vector
   registers itself) and as 8-lane ``ti.Vector``s, compiled as the engine compiles its kernels
   (``fast_math=False``: no contraction of a multiply and an add into an FMA) and with
   ``fast_math=True`` (FMA); and the throughput of ``sqrt`` and of a divide, which share the
   divider and do not pack (measured: no lane gain).
2. **Operations per step**, counted from the code (``COUNTS`` below: the pair law
   ``physics/pair.py``, the maps ``physics/sums.py``, the integrators), with the state's own
   number of contacts and pairs.
3. **Each benchmark** (the 15-grain strip alone on the register loop, on the fields loop, a batch
   of 256 strips on every core, a 10,000-grain block on the cell list): its measured rate, its
   GFLOP/s and divider rate, and the fraction of the bound
   ``t_min = max(flops / peak_flops, sqrts / sqrt_rate + divides / divide_rate)`` per core that it
   reaches (the adds and multiplies run on other ports than the divider, so at best they overlap).

    python benchmarks/roofline.py            # about a minute; writes benchmarks/out/roofline/
    python benchmarks/roofline.py --quick    # seconds
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import STRAIN, block_lattice, block_spec, provenance, strip_spec  # noqa: E402

LANES = 8  # AVX-512: eight float64 lanes


# ------------------------------------------------------------------ 1. peak (run in a child process)
PEAK_CODE = r"""
import json, sys, time
import taichi as ti
ti.init(arch=ti.cpu, default_fp=ti.f64, cpu_max_num_threads=1, fast_math=sys.argv[1] == "fast",
        offline_cache=False, log_level=ti.WARN)
M, LANES, CH = int(sys.argv[2]), 8, 16
out = ti.field(ti.f64, shape=1)

@ti.kernel
def madd_elements(M: ti.i32, m: ti.f64, c: ti.f64):
    for _t in range(1):
        a = ti.Vector([1.0 + 0.01 * k for k in range(CH * LANES)])
        for _ in range(M):
            for k in ti.static(range(CH * LANES)):
                a[k] = a[k] * m + c
        out[0] = a.sum()

@ti.kernel
def madd_lanes(M: ti.i32, m: ti.f64, c: ti.f64):
    for _t in range(1):
        a = [ti.Vector([1.0 + 0.01 * k + 0.001 * l for l in range(LANES)]) for k in ti.static(range(CH))]
        for _ in range(M):
            for k in ti.static(range(CH)):
                a[k] = a[k] * m + c
        s = 0.0
        for k in ti.static(range(CH)):
            s += a[k].sum()
        out[0] = s

@ti.kernel
def sqrts(M: ti.i32):
    for _t in range(1):
        a = ti.Vector([1.0 + 0.01 * k for k in range(CH)])
        for _ in range(M):
            for k in ti.static(range(CH)):
                a[k] = ti.sqrt(a[k]) + 0.5
        out[0] = a.sum()

@ti.kernel
def divides(M: ti.i32):
    for _t in range(1):
        a = ti.Vector([1.0 + 0.01 * k for k in range(CH)])
        for _ in range(M):
            for k in ti.static(range(CH)):
                a[k] = 1.0 / a[k] + 0.5
        out[0] = a.sum()

def best(fn, *args, reps=9):
    fn(*args); ti.sync()
    b = float("inf")
    for _ in range(reps):
        t = time.perf_counter(); fn(*args); ti.sync(); b = min(b, time.perf_counter() - t)
    return b

res = {
    "madd_elements_gflops": 2 * CH * LANES * M / best(madd_elements, M, 0.999999, 1e-6) / 1e9,
    "madd_lanes_gflops": 2 * CH * LANES * M / best(madd_lanes, M, 0.999999, 1e-6) / 1e9,
    "sqrt_gops": CH * M / best(sqrts, M) / 1e9,
    "divide_gops": CH * M / best(divides, M) / 1e9,
}
print(json.dumps(res))
"""


def measure_peak(fast: bool, quick: bool) -> dict:
    env = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
    m = "200000" if quick else "2000000"
    with tempfile.TemporaryDirectory() as tmp:  # Taichi reads a kernel's source from its file
        script = Path(tmp) / "peak_kernels.py"
        script.write_text(PEAK_CODE)
        p = subprocess.run([sys.executable, str(script), "fast" if fast else "exact", m], capture_output=True,
                           text=True, env=env, timeout=600)  # fmt: skip
    if p.returncode != 0:
        raise RuntimeError(p.stderr)
    return json.loads(p.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------ 2. operations per step
@dataclass(frozen=True)
class PairCost:
    """Float64 operations of one visit of the pair law (``flops``: adds, subtracts, multiplies)."""

    flops: int
    sqrts: int
    divides: int


# Counted from the code (2026-12-16):
# - a pair visit, each pair once (sums.pairs_once): rij and dr1 (4 subtracts), reach (add, multiply),
#   |rij| (2 multiplies, 1 add, 1 sqrt), the binding -kbb / r^3 rij (2 multiplies for r^3, 1 divide,
#   2 multiplies, 2 adds into f), the reaction onto both grains (4 adds/subtracts): 19 flops, 1 sqrt,
#   1 divide;
# - a gather visit (sums.gather_all / gather_list; every pair twice): rij (2), reach (2), |rij| (3 +
#   sqrt), the binding (6 + divide) and f += (in the 6): 13 flops, 1 sqrt, 1 divide;
# - a pair in contact adds: dr1 * inv_dt (2), n = rij / dist (2 divides), k_r (reach - dist) (2), the
#   dashpot's v.n (3), k_v (1), the subtraction (1), mag * n (2), f += (2): 13 flops, 2 divides
#   (15 in a gather, which loads dr1 only in contact: 2 subtracts more);
# - per grain and step, Gear-5 (integrators/gear5.py): predict 25 flops per coordinate, correct 15
#   (h2m f - r2, times free, six multiply-adds): 80 per grain; Verlet: 3 + 3 per coordinate, 12.
PAIRS_ONCE = PairCost(19, 1, 1)
GATHER = PairCost(13, 1, 1)
CONTACT_ONCE = PairCost(13, 0, 2)
CONTACT_GATHER = PairCost(15, 0, 2)
GRAIN_FLOPS = {"gear5": 80, "verlet": 12}


@dataclass
class StepCost:
    flops: float
    sqrts: float
    divides: float

    @property
    def divider(self) -> float:
        return self.sqrts + self.divides


def step_cost(layout: str, grains: int, pairs: int, contacts: int, scheme: str = "gear5") -> StepCost:
    """One step of one system: ``pairs`` the pairs the force loop visits (each once), ``contacts``
    those in contact; a gather visits each twice."""
    visit, touch, times = (PAIRS_ONCE, CONTACT_ONCE, 1) if layout == "registers" else (GATHER, CONTACT_GATHER, 2)
    return StepCost(
        flops=GRAIN_FLOPS[scheme] * grains + times * (pairs * visit.flops + contacts * touch.flops),
        sqrts=times * pairs * visit.sqrts,
        divides=times * (pairs * visit.divides + contacts * touch.divides),
    )


def contacts_of(x: np.ndarray, diam: float, pairs: np.ndarray) -> int:
    d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    return int(np.count_nonzero(d < diam))


# ------------------------------------------------------------------ 3. benchmarks
def timed_rate(sim, target_s: float, rounds: int) -> float:
    """Best steps per second of ``sim.advance`` over ``rounds`` calls of about ``target_s`` each."""
    n = 100
    while True:
        t0 = time.perf_counter()
        sim.advance(n)
        dt = time.perf_counter() - t0
        if dt > target_s / 4 or n > 10**8:
            break
        n *= 4
    n = max(1, int(n * target_s / max(dt, 1e-9)))
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        sim.advance(n)
        best = min(best, time.perf_counter() - t0)
    return n / best


def benchmarks(quick: bool, threads: int, log) -> list[dict]:
    import taigran
    from taigran.engine import LargeSimulation, Simulation

    target, rounds = (0.05, 2) if quick else (0.5, 5)
    rows = []
    strip = strip_spec(strain=STRAIN)
    lat = taigran.Lattice()
    pairs = np.stack(np.triu_indices(lat.n, 1), axis=1)
    c = contacts_of(strip.positions, 1.0, pairs)
    cases = [("strip, register loop", "registers", [strip], {}), ("strip, fields loop", "fields", [strip],
             {"registers": False}), ("256 strips, register loop", "registers", [strip] * 256, {})]  # fmt: skip
    for label, layout, specs, kw in cases:
        sim = Simulation(specs, dt=1e-3, **kw)
        sim.advance(10)
        rate = timed_rate(sim, target, rounds)
        cost = step_cost(layout, lat.n, len(pairs), c)
        rows.append(row(label, layout, len(specs), lat.n, rate, cost, threads if len(specs) > 1 else 1))
        log(f"{label}: {rate * len(specs):.3g} system-steps/s")
    n_block = 2000 if quick else 10_000
    blat = block_lattice(n_block)
    block = block_spec(blat)
    sim = LargeSimulation([block], dt=1e-3, cutoff=2.5)
    sim.advance(5)
    rate = timed_rate(sim, target, rounds)
    cand = sim._candidate_pairs(0)
    c = contacts_of(block.positions, 1.0, cand)
    cost = step_cost("cells", blat.n, len(cand), c)
    rows.append(row(f"{blat.n:,}-grain block, cell list (rc 2.5)", "cells", 1, blat.n, rate, cost, threads))
    log(f"block: {rate:.3g} steps/s")
    return rows


def row(label: str, layout: str, B: int, N: int, rate: float, cost: StepCost, cores: int) -> dict:
    return {"label": label, "layout": layout, "B": B, "N": N, "cores": cores, "system_steps_per_s": rate * B,
            "flops_per_step": cost.flops, "sqrts_per_step": cost.sqrts, "divides_per_step": cost.divides,
            "divider_per_step": cost.divider, "gflops": rate * B * cost.flops / 1e9,
            "divider_gops": rate * B * cost.divider / 1e9}  # fmt: skip


def bound_fraction(r: dict, peak: dict) -> dict:
    """The rate's share of the per-core bound t_min = max(t_flops, t_divider): t_flops = flops / the
    multiply-add peak, t_divider = sqrts / the sqrt rate + divides / the divide rate (one unit)."""
    per_core = r["system_steps_per_s"] / r["cores"]
    t_flops = r["flops_per_step"] / (peak["flops"] * 1e9)
    t_div = r["sqrts_per_step"] / (peak["sqrt"] * 1e9) + r["divides_per_step"] / (peak["divide"] * 1e9)
    t_min = max(t_flops, t_div)
    return {
        "bound_steps_per_s_per_core": 1 / t_min,
        "fraction_of_bound": per_core * t_min,
        "limited_by": "divider" if t_div > t_flops else "adds/multiplies",
    }


def markdown(res: dict) -> str:
    exact, fast = res["peak"]["exact"], res["peak"]["fast"]
    lines = [
        f"Measured {res['provenance']['date']}, {res['provenance']['machine']}, load "
        f"{', '.join(f'{v:.1f}' for v in res['provenance']['load'])}, with `{' '.join(res['provenance']['command'])}`.",
        "",
        "| one thread, float64 | fast_math = False (as the engine) | fast_math = True |",
        "|---|---|---|",
        f"| multiply + add, per-element code | {exact['madd_elements_gflops']:.1f} GFLOP/s | "
        f"{fast['madd_elements_gflops']:.1f} GFLOP/s |",
        f"| multiply + add, 8-lane vectors | {exact['madd_lanes_gflops']:.1f} GFLOP/s | "
        f"{fast['madd_lanes_gflops']:.1f} GFLOP/s (FMA) |",
        f"| sqrt | {exact['sqrt_gops']:.2f} G/s | {fast['sqrt_gops']:.2f} G/s |",
        f"| divide | {exact['divide_gops']:.2f} G/s | {fast['divide_gops']:.2f} G/s |",
        "",
        f"The bound below uses, per core, {res['flops_peak']:.1f} GFLOP/s for the adds and multiplies (the "
        "better of the two codings as the engine compiles them) and the sqrt and divide rates of the first "
        "column, which share one unit: t_min = max(flops / peak, sqrts / sqrt rate + divides / divide rate).",
        "",
        "| benchmark | cores | system-steps/s | flops / step | sqrt+div / step | GFLOP/s | divider G/s | "
        "bound (steps/s/core) | of the bound | limited by |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        lines.append(
            f"| {r['label']} | {r['cores']} | {r['system_steps_per_s']:.3g} | {r['flops_per_step']:,.0f} | "
            f"{r['divider_per_step']:,.0f} | {r['gflops']:.2f} | {r['divider_gops']:.3f} | "
            f"{r['bound_steps_per_s_per_core']:.3g} | {100 * r['fraction_of_bound']:.0f} % | {r['limited_by']} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(HERE / "out" / "roofline"))
    args = ap.parse_args(argv)
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    log("peak (two child processes)...")
    peak = {"exact": measure_peak(False, args.quick), "fast": measure_peak(True, args.quick)}
    from taigran import backend

    backend.ensure()  # the engine's own settings: cpu, float64, fast_math off, every core it may use
    threads = backend.cpu_threads()
    rows = benchmarks(args.quick, threads, log)
    exact = peak["exact"]
    used = {"flops": max(exact["madd_elements_gflops"], exact["madd_lanes_gflops"]), "sqrt": exact["sqrt_gops"],
            "divide": exact["divide_gops"]}  # fmt: skip
    flops_peak, divider_peak = used["flops"], used["sqrt"]
    for r in rows:
        r.update(bound_fraction(r, used))
    counts = dict(pairs_once=PAIRS_ONCE, gather=GATHER, contact_once=CONTACT_ONCE, contact_gather=CONTACT_GATHER)
    res = {"provenance": provenance(), "peak": peak, "flops_peak": flops_peak, "divider_peak": divider_peak,
           "rows": rows, "counts": {k: asdict(v) for k, v in counts.items()}, "grain_flops": GRAIN_FLOPS}  # fmt: skip
    (out / "roofline.json").write_text(json.dumps(res, indent=1))
    text = markdown(res)
    (out / "roofline.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
