"""The machine's float64 limits, and how close each engine layout comes to them.

1. **Peak**, on one thread, each in a fresh process (``ti.init`` happens once per process):
   independent chains of ``a = a * m + c`` coded per element (LLVM may pack them into vector
   registers itself) and as 8-lane ``ti.Vector``s, compiled as the engine compiles its kernels
   (``fast_math=False``: no contraction of a multiply and an add into an FMA) and with
   ``fast_math=True`` (FMA); and the throughput of ``sqrt`` and of a divide, which share the
   divider and do not pack (measured: no lane gain).
2. **Operations per step**, counted from the code (``COUNTS`` below: the pair law
   ``physics/pair.py``, the maps ``physics/sums.py``, the step kernels, the integrators). Contacts,
   bindings and the pairs inside the half sweep's skip distance are counted from the state (the
   strips: averaged over 8 states ~100 steps apart after the timing; the block: its neighbour list
   and state after the timing); lane slots and padding as the kernel runs them.
3. **Each benchmark**, its kernel named (``Simulation``'s own choice follows the batch size): the
   15-grain strip alone on the register loop (``kernel="registers"``), on the vector-lane pair
   rows (``"pairs"``) and on the fields loop; a batch of 256 strips on every core on the register
   loop and on systems in lanes (``"lanes"``); a 10,000-grain block on the grains layout (cell
   list, rc 2.5), by the half sweep (``pair_loop="half"``) and by the gather: its measured rate,
   its GFLOP/s and divider rate, and the fraction of the bound
   ``t_min = max(flops / peak_flops, sqrts / sqrt_rate + divides / divide_rate)`` per core that it
   reaches (the adds and multiplies run on other ports than the divider, so at best they overlap).

    python benchmarks/roofline.py            # about two minutes; writes benchmarks/out/roofline/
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
    """Float64 operations of one item of a step (``flops``: adds, subtracts, multiplies)."""

    flops: int
    sqrts: int
    divides: int


# Counted from the code (2026-12-17), every add, subtract and multiply the source writes: also
# ``ti.zero(v)`` (it is ``v * 0``) and ``norm()``'s ``+ 0.0`` (neither may be folded in IEEE
# arithmetic, and fast_math is off), not a negation or a comparison. "Binds" means kbb != 0 and
# dist < rc, "contact" dist < reach, both measured from the state as each code path tests them.
COUNTS = {
    # registers (sums.pairs_once + pair.pair_force), each pair once: rij and dr1 (4), reach (2), |rij|
    # (2 multiplies, 2 adds, sqrt), f = zero (2), f into grain i and its reaction onto j (4)
    "registers_pair": PairCost(16, 1, 0),
    # a pair that binds (pair.binding_force): r^3 (2), / (1 divide), * rij (2), f += (2)
    "bind": PairCost(6, 0, 1),
    # registers contact (pair.contact_force): reach - dist (1), zero (2), dr1 * inv_dt (2), n = rij / dist
    # (2 divides), k_r (reach - dist) (2), k_v v.n (3 + 1), mag -= (1), mag * n (2), f += (2)
    "registers_contact": PairCost(16, 0, 2),
    # fields loop (sums.gather_all -> typed_pair_force), every pair twice: rij (2), reach (2), |rij| (4 +
    # sqrt), dr1 = zero (2), f = zero (2), the gather's f += (2); the binding as above
    "gather_visit": PairCost(14, 1, 0),
    # a gather's contact: dr1 loaded only then (2 subtracts), then as the registers' contact
    "gather_contact": PairCost(18, 0, 2),
    # lanes (lanes.py), per lane and pair: rij (2), sqrt(x x + y y + 0.0) (4 + sqrt), the touch test's reach
    # (2), f = r * 0 (2), into acc and the reaction into nf (4). A group of lanes computes a pair's contact
    # (or binding) in every lane when one lane needs it: for a batch of equal strips, exactly each strip's
    "lanes_pair": PairCost(14, 1, 0),
    # lanes contact in every lane: reach (2), n (2 divides), k_r (reach - dist) (2), vij (2 + 2), k_v v.n
    # (3 + 1 + 1), f + mag * n (4); the binding (lanes: sb = -kb / r^3, f + sb r) costs as "bind"
    "lanes_contact": PairCost(17, 0, 2),
    # pairs (pairs.py), per lane slot (128 for the strip: rows padded to 4 lanes with dummy grains): rij
    # (2), |rij| (4 + sqrt), z = rij * 0 (2), the binding computed in every slot (4 + 1 divide), z + bf (2)
    "pairs_slot": PairCost(14, 1, 1),
    # per grain and step, the list's skin check (2 subtracts, 2 multiplies, 1 add, 1 into the sum) and the
    # finiteness probe (x * 0 + y * 0, 1 into the sum)
    "pairs_grain": PairCost(10, 0, 0),
    # pairs, per lane of a row's leading chunks (all a strip in lattice order needs), whether it
    # touches or not: reach (2), dr1 (2), dr1 * inv_dt (2), n (2 divides), k_r (reach - dist) (2), k_v v.n
    # (5), mag * n (2), z + contact (2); the binding and z + bf as in "pairs_slot"
    "pairs_chunk_contact": PairCost(17, 0, 2),
    # pairs' sums: grain i's own terms (2 adds a real pair), the reactions in aligned lanes (2
    # subtracts a lane, counted as the kernel runs them)
    "pairs_own": PairCost(2, 0, 0),
    "pairs_reaction_lane": PairCost(2, 0, 0),
    # grains, half sweep (grains.py): each listed pair once from an inner grain, every listed pair from a
    # boundary grain (one with a neighbour in another range); each visit's skip test rij (2), rij.rij (3)
    "half_visit": PairCost(5, 0, 0),
    # a visit within max(rc, D) (skip2): reach (2), |rij| (4 + sqrt), dr1 = zero (2), f = zero (2), f += t
    # (2), acc[j] -= t (2; counted for every such visit); contact and binding as a gather's
    "half_near": PairCost(14, 1, 0),
}
# per grain and step, Gear-5 (integrators/gear5.py): predict 25 flops per coordinate, correct 15
# (h2m f - r2, times free, six multiply-adds): 80 per grain; Verlet: 3 + 3 per coordinate, 12.
GRAIN_FLOPS = {"gear5": 80, "verlet": 12}


@dataclass
class StepCost:
    flops: float
    sqrts: float
    divides: float

    @property
    def divider(self) -> float:
        return self.sqrts + self.divides


def cost_of(grains: int, items: dict[str, float], scheme: str = "gear5") -> StepCost:
    """One step of one system: ``items`` maps a ``COUNTS`` name to how many times a step does it."""
    c = StepCost(GRAIN_FLOPS[scheme] * grains, 0.0, 0.0)
    for name, n in items.items():
        k = COUNTS[name]
        c.flops += n * k.flops
        c.sqrts += n * k.sqrts
        c.divides += n * k.divides
    return c


def pair_census(sim, pairs: np.ndarray, system: int = 0, skin: float = 0.0) -> dict[str, int]:
    """Of ``pairs`` (i < j) of one system at its current state: how many are within max(rc, D)
    (``near``, the half sweep's skip2), bind, touch, touch and bind, and lie within reach + skin."""
    x = sim.positions()[system]
    diam = sim.st.diam.to_numpy()[system]
    gt = sim.st.gtype.to_numpy()[system]
    kbb = sim.st.kbb.to_numpy()[system]
    rc = float(sim.st.rc.to_numpy()[system])
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.linalg.norm(x[i] - x[j], axis=1)
    reach = 0.5 * (diam[i] + diam[j])
    binds = (kbb[gt[i], gt[j]] != 0) & (d < rc)
    touch = d < reach
    near = d * d < max(rc, float(diam.max())) ** 2 * (1 + 1e-5)
    return {"pairs": len(pairs), "near": int(near.sum()), "binds": int(binds.sum()), "contacts": int(touch.sum()),
            "contacts_bind": int((touch & binds).sum()), "candidates": int((d < reach + skin).sum())}  # fmt: skip


def mean_census(sim, pairs: np.ndarray, skin: float, samples: int = 8, gap: int = 97) -> dict[str, float]:
    """``pair_census`` averaged over ``samples`` states ``gap`` steps apart (the strip oscillates: its
    contacts come and go)."""
    seen = []
    for _ in range(samples):
        sim.advance(gap)
        seen.append(pair_census(sim, pairs, skin=skin))
    return {k: float(np.mean([c[k] for c in seen])) for k in seen[0]}


def lane_slots(n: int, lanes: int, pad: int) -> int:
    """pairs.py's lane slots a step: row i runs (N - 1 - i + PAD) // LANES * LANES of them."""
    return sum((n - 1 - i + pad) // lanes * lanes for i in range(n))


def chunk_lanes(sim, system: int = 0) -> int:
    """The chunked way's contact lanes a step at the present state: each row's leading chunks (pairs.row_chunks)."""
    from taigran.engine import pairs as pk

    chunks, _ = pk.row_chunks(sim.positions()[system], sim.st.diam.to_numpy()[system])
    return int(chunks.sum()) * pk.LANES


def reaction_lanes(n: int, lanes: int) -> int:
    """The chunked way's aligned reaction lanes a step: row i from (i + 1) rounded down to 2 LANES up to N rounded
    up to 2 LANES."""
    width = -(-n // (2 * lanes)) * 2 * lanes
    return sum(width - (i + 1) // (2 * lanes) * 2 * lanes for i in range(n))


def half_sweep_visits(sim, system: int = 0) -> np.ndarray:
    """The (i, j) pairs the half sweep visits in one step: an inner grain its list above itself, a
    boundary grain its whole list (grains.GrainsEngine.sweep)."""
    nl = sim.nl
    N = sim.N
    start = nl.start.to_numpy()
    mid = nl.mid.to_numpy()
    inner = nl.inner.to_numpy()
    nbr = nl.nbr.to_numpy()
    g0 = system * N
    rows, cols = [], []
    for i in range(N):
        g = g0 + i
        lo = mid[g] if inner[g] else start[g]
        js = nbr[lo : start[g + 1]]
        rows.append(np.full(len(js), i))
        cols.append(js)
    return np.stack([np.concatenate(rows), np.concatenate(cols)], axis=1).astype(np.int64)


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


def small_cost(kernel: str, sim) -> tuple[StepCost, dict]:
    """A step of one of the small engine's systems on ``kernel`` ("" the fields loop), from system 0's state."""
    from taigran.engine import pairs as pk

    N = sim.N
    ij = np.stack(np.triu_indices(N, 1), axis=1)
    c = mean_census(sim, ij, skin=pk.SKIN * float(sim.st.diam.to_numpy()[0].min()))
    P, Pb, C = c["pairs"], c["binds"], c["contacts"]
    if kernel == "registers":
        items = {"registers_pair": P, "bind": Pb, "registers_contact": C}
    elif kernel == "lanes":
        items = {"lanes_pair": P, "bind": Pb, "lanes_contact": C}
    elif kernel == "pairs":  # contacts in each row's leading chunks
        items = {"pairs_slot": lane_slots(N, pk.LANES, pk.PAD), "pairs_chunk_contact": chunk_lanes(sim),
                 "pairs_own": P, "pairs_reaction_lane": reaction_lanes(N, pk.LANES), "pairs_grain": N}  # fmt: skip
    else:  # the fields loop: every pair from both sides
        items = {"gather_visit": 2 * P, "bind": 2 * Pb, "gather_contact": 2 * C}
    return cost_of(N, items), items


def block_cost(sim) -> tuple[StepCost, dict]:
    """A step of the large engine's system 0 on its pair loop, from its neighbour list and state."""
    sim._ensure_list(predicted=False)
    if sim.pair_loop == "gather":
        half = sim._candidate_pairs(0)  # each listed pair once (i < j); the gather visits it from both sides
        c = pair_census(sim, half)
        items = {"gather_visit": 2 * c["pairs"], "bind": 2 * c["binds"], "gather_contact": 2 * c["contacts"]}
    else:
        c = pair_census(sim, half_sweep_visits(sim))
        items = {"half_visit": c["pairs"], "half_near": c["near"], "bind": c["binds"], "gather_contact": c["contacts"]}
    return cost_of(sim.N, items), items


def benchmarks(quick: bool, threads: int, log) -> list[dict]:
    import taigran
    from taigran.engine import GrainsEngine, Simulation

    target, rounds = (0.05, 2) if quick else (0.5, 5)
    rows = []
    strip = strip_spec(strain=STRAIN)
    lat = taigran.Lattice()
    # every kernel named: Simulation's own choice (plan.register_kernel) follows the batch size
    cases = [("strip, registers", "registers", [strip], {"kernel": "registers"}),
             ("strip, pairs (chunked)", "pairs", [strip], {"kernel": "pairs"}),
             ("strip, fields loop", "", [strip], {"registers": False}),
             ("256 strips, registers", "registers", [strip] * 256, {"kernel": "registers"}),
             ("256 strips, lanes", "lanes", [strip] * 256, {"kernel": "lanes"})]  # fmt: skip
    for label, kernel, specs, kw in cases:
        sim = Simulation(specs, dt=1e-3, **kw)
        assert sim.kernel == kernel, (sim.kernel, kernel)
        sim.advance(10)
        rate = timed_rate(sim, target, rounds)
        cost, items = small_cost(kernel, sim)
        layout = kernel or "fields"
        rows.append(row(label, layout, len(specs), lat.n, rate, cost, threads if len(specs) > 1 else 1, items))
        log(f"{label}: {rate * len(specs):.3g} system-steps/s")
    n_block = 2000 if quick else 10_000
    blat = block_lattice(n_block)
    block = block_spec(blat)
    for loop in ("half", "gather"):
        sim = GrainsEngine([block], dt=1e-3, cutoff=2.5, pair_loop=loop)
        sim.advance(5)
        rate = timed_rate(sim, target, rounds)
        cost, items = block_cost(sim)
        label = f"{blat.n:,}-grain block, grains {loop} (rc 2.5)"
        rows.append(row(label, f"grains/{loop}", 1, blat.n, rate, cost, threads, items))
        log(f"{label}: {rate:.3g} steps/s")
    return rows


def row(label: str, layout: str, B: int, N: int, rate: float, cost: StepCost, cores: int,
        items: dict[str, float]) -> dict:  # fmt: skip
    return {"label": label, "layout": layout, "B": B, "N": N, "cores": cores, "system_steps_per_s": rate * B,
            "flops_per_step": cost.flops, "sqrts_per_step": cost.sqrts, "divides_per_step": cost.divides,
            "divider_per_step": cost.divider, "gflops": rate * B * cost.flops / 1e9,
            "divider_gops": rate * B * cost.divider / 1e9, "items_per_step": items}  # fmt: skip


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
    lines += [
        "",
        "Per step and system, what the counts above multiply (`COUNTS` in the script; 80 flops a grain for "
        "Gear-5 besides):",
        "",
        "| benchmark | items per step |",
        "|---|---|",
    ]
    for r in res["rows"]:
        its = ", ".join(f"{k} {v:,.0f}" if v == int(v) else f"{k} {v:,.1f}" for k, v in r["items_per_step"].items())
        lines.append(f"| {r['label']} | {its} |")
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
    res = {"provenance": provenance(), "peak": peak, "flops_peak": flops_peak, "divider_peak": divider_peak,
           "rows": rows, "counts": {k: asdict(v) for k, v in COUNTS.items()}, "grain_flops": GRAIN_FLOPS}  # fmt: skip
    (out / "roofline.json").write_text(json.dumps(res, indent=1))
    text = markdown(res)
    (out / "roofline.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
