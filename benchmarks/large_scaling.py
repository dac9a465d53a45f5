"""Throughput and scaling of the large-N engine (taigran.engine.grains) on hexagonal blocks of 10^3 to 10^5 grains.

For each size: a block of the generalised hexagonal lattice (MODEL.md), the paper's model, end
columns held in x at a strain of -1e-4 (the strain experiment's set-up), binding cut at 2.5 D,
Gear-5 at dt = 1e-3; a fixed number of steps (no settling), timed as the best of several
repeats because the machine is shared. Reported: time per step, grain-steps/s, the exponent of
time per step against N (least squares on log-log; the goal is 1.0 +- 0.1), list rebuilds,
neighbours per grain, bytes per grain (sum of the Taichi field sizes / N), the set-up time
(kernel compilation and the Gear start-up), and what the cut leaves out
(``taigran.physics.truncation.truncation_report``, with a measured check on the smallest block).

With ``--lammps`` the same blocks run in LAMMPS (Debian's ``lmp``, serial: granular hooke + tabulated
binding, velocity Verlet) interleaved with taigran's Gear-5 and Verlet: each round times each of the
three once, the best of the rounds is each one's cost, and the ratios LAMMPS / taigran are per core
with ``--threads 1``.

The full run also times the small engine (``Simulation``, all pairs, one system) against the
large one on small blocks: the crossover behind ``taigran.engine.LARGE_N_THRESHOLD``.

    python benchmarks/large_scaling.py            # 10^3, 10^4, 10^5 grains (a few minutes)
    python benchmarks/large_scaling.py --quick    # CI: 10^3 and 4x10^3 grains, few steps (seconds)
    python benchmarks/large_scaling.py --sizes 100000 --threads 1 --lammps   # against LAMMPS, per core

Writes ``results.json`` and ``results.md`` to ``benchmarks/out/large_scaling/`` (or ``--out``).
"""

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import _common  # noqa: E402
from _common import best_of, block_lattice  # noqa: E402

import taigran  # noqa: E402
from taigran.engine import Simulation, SystemSpec  # noqa: E402
from taigran.lattice import Lattice  # noqa: E402
from taigran.model import A, E, Model  # noqa: E402

CUTOFF = 2.5
STRAIN = -1e-4
DT = 1e-3


def block_spec(lat: Lattice, model: Model) -> SystemSpec:
    return _common.block_spec(lat, model, STRAIN)


def steps_for(n: int, quick: bool) -> int:
    """Fixed steps per timed call: about 0.3-1 s each on this 2-core machine."""
    if quick:
        return 40
    return {1: 2000, 2: 2000, 3: 1000, 4: 200, 5: 40}.get(int(math.log10(max(n, 10))), 20)


def build_large(n: int, scheme: str = "gear5"):
    from taigran.engine import GrainsEngine

    lat = block_lattice(n)
    t0 = time.perf_counter()
    sim = GrainsEngine([block_spec(lat, Model())], dt=DT, scheme=scheme, cutoff=CUTOFF, energy_guard=None)
    sim.advance(8)  # compile the step kernel
    return sim, lat, time.perf_counter() - t0


def interleaved(runs: list, repeats: int) -> list[float]:
    """Best wall time of each run, timing every run once per round (load drift hits all sizes alike)."""
    best = [math.inf] * len(runs)
    for _ in range(repeats):
        for k, run in enumerate(runs):
            t0 = time.perf_counter()
            run()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best


def large_row(sim, lat, setup: float, steps: int, wall: float, rebuilds: int, scheme: str = "gear5") -> dict:
    return {
        "engine": "large",
        "scheme": scheme,
        "n_grains": lat.n,
        "lattice": [lat.columns, lat.height],
        "steps": steps,
        "wall_s": wall,
        "s_per_step": wall / steps,
        "grain_steps_per_s": lat.n * steps / wall,
        "rebuilds": rebuilds,
        "neighbours_per_grain": sim.n_pairs / lat.n,
        "bytes_per_grain": sim.bytes_per_grain,
        "bytes_by_field": sim.nbytes(),
        "setup_s": setup,
        "status": sim.diagnostics().status[0],
    }


def time_sizes(sizes, quick: bool, repeats: int, scheme: str = "gear5") -> tuple[list[dict], list]:
    built = [build_large(n, scheme) for n in sizes]
    steps = [steps_for(lat.n, quick) for _, lat, _ in built]
    before = [sim.rebuilds for sim, _, _ in built]
    runs = [lambda s=sim, n=k: s.advance(n) for (sim, _, _), k in zip(built, steps, strict=True)]
    walls = interleaved(runs, repeats)
    rows = [
        large_row(sim, lat, setup, k, w, sim.rebuilds - b, scheme)
        for (sim, lat, setup), k, w, b in zip(built, steps, walls, before, strict=True)
    ]
    return rows, built


# ------------------------------------------------------------------ LAMMPS
def lammps_block(lat: Lattice, steps: int, workdir: Path, lmp: str, skin: float = 0.3, launcher=(),
                 model: Model | None = None) -> dict:  # fmt: skip
    """The same block in LAMMPS (serial, or under ``launcher``: ``mpirun -np R ...``): granular hooke contact +
    tabulated k/r^2 binding cut at CUTOFF, velocity Verlet (compare with taigran's verlet), end columns held in
    x; steps/s from the Loop time, and the memory LAMMPS reports (MB: per rank avg x ranks). ``model``: another
    contact (a tangential law: LAMMPS's ``linear_history``, ``lammps_peer.granular_coeffs``)."""
    import subprocess

    spec = block_spec(lat, model or Model())
    m = spec.model
    x = spec.positions
    workdir.mkdir(parents=True, exist_ok=True)
    lo, hi = x.min(axis=0) - 20.0, x.max(axis=0) + 20.0
    with open(workdir / "system.data", "w") as f:
        f.write(f"taigran block, {lat.n} grains\n\n{lat.n} atoms\n3 atom types\n\n")
        f.write(f"{lo[0]:.6f} {hi[0]:.6f} xlo xhi\n{lo[1]:.6f} {hi[1]:.6f} ylo yhi\n-0.5 0.5 zlo zhi\n\n")
        f.write("Atoms # sphere\n\n")
        for i in range(lat.n):
            f.write(f"{i + 1} {spec.types[i] + 1} {m.diameter:.17g} 1.0 {x[i, 0]:.17g} {x[i, 1]:.17g} 0.0\n")
    kbb = m.k_table()
    pairs = [(a, b) for a in range(3) for b in range(a, 3) if kbb[a, b] != 0 and {a, b} <= {A, E}]
    with open(workdir / "binding.table", "w") as f:
        for a, b in pairs:
            r = np.linspace(0.3 * m.diameter, CUTOFF * m.diameter, 20000)
            f.write(f"K_{a + 1}_{b + 1}\nN {r.size} R {r[0]:.17g} {r[-1]:.17g}\n\n")
            for k, rr in enumerate(r):
                f.write(f"{k + 1} {rr:.17g} {-kbb[a, b] / rr:.17g} {-kbb[a, b] / rr**2:.17g}\n")
            f.write("\n")
    gran = f"hooke {m.k_r:.17g} {m.k_v:.17g} tangential linear_nohistory 0.0 0.0 damping velocity"
    if m.rotates:
        import lammps_peer

        gran = lammps_peer.granular_coeffs(m)
    lines = ["units lj", "atom_modify map array", "dimension 2", "atom_style sphere", "boundary f f p",
             "comm_modify vel yes", "read_data system.data", f"set group all mass {m.mass:.17g}",
             "pair_style hybrid/overlay granular table linear 100000",
             f"pair_coeff * * granular {gran}"]  # fmt: skip
    lines += [f"pair_coeff {a + 1} {b + 1} table binding.table K_{a + 1}_{b + 1} {CUTOFF * m.diameter:.17g}"
              for a, b in pairs]  # fmt: skip
    for name, mask in (("left", lat.left), ("right", lat.right)):
        ids = " ".join(str(i + 1) for i in np.flatnonzero(mask))
        lines += [f"group {name} id {ids}", f"fix hold_{name} {name} setforce 0.0 NULL NULL"]
    lines += [f"neighbor {skin * m.diameter:.6g} bin", "neigh_modify delay 0 every 1 check yes",
              "fix integrate all nve/sphere disc", "fix plane all enforce2d", f"timestep {DT:.17g}",
              "thermo_style custom step pe ke", f"thermo {steps}", f"run {steps}"]  # fmt: skip
    (workdir / "in.lammps").write_text("\n".join(lines) + "\n")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [*launcher, lmp, "-in", "in.lammps", "-log", "log.lammps", "-screen", "none", "-nocite"]
    subprocess.run(cmd, cwd=workdir, check=True, capture_output=True, env=env, timeout=1800)
    log = (workdir / "log.lammps").read_text()
    import re

    loop = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps", log)
    builds = re.search(r"Neighbor list builds = (\d+)", log)
    memory = re.search(r"Per MPI rank memory allocation \(min/avg/max\) = \S+ \| (\S+) \| \S+ Mbytes", log)
    wall, procs = float(loop.group(1)), int(loop.group(2))
    return {"n_grains": lat.n, "steps": steps, "loop_time_s": wall, "s_per_step": wall / steps,
            "grain_steps_per_s": lat.n * steps / wall, "ranks": procs,
            "memory_mb": float(memory.group(1)) * procs if memory else math.nan,
            "neighbor_builds": int(builds.group(1)) if builds else -1}  # fmt: skip


def side_by_side(gear, lat: Lattice, lmp: str, out: Path, quick: bool, repeats: int) -> dict:
    """taigran Gear-5, taigran Verlet and LAMMPS (Verlet) on one block, interleaved: each round times
    each once, the best of ``repeats`` rounds is each one's cost; ratios are LAMMPS time / taigran time
    (above 1: taigran is faster), per core when taigran runs on one thread."""
    verlet, _, _ = build_large(lat.n, "verlet")
    steps = steps_for(lat.n, quick)
    best = {"gear5": math.inf, "verlet": math.inf, "lammps": math.inf}
    lam = None
    for _ in range(repeats):
        for name, sim in (("gear5", gear), ("verlet", verlet)):
            t0 = time.perf_counter()
            sim.advance(steps)
            best[name] = min(best[name], (time.perf_counter() - t0) / steps)
        run = lammps_block(lat, steps, out / f"lammps_{lat.n}", lmp)
        if run["s_per_step"] < best["lammps"]:
            best["lammps"], lam = run["s_per_step"], run
    threads = taigran.backend.cpu_threads()
    row = dict(lam, repeats=repeats, taigran_threads=threads, taigran_gear5_s_per_step=best["gear5"],
               taigran_verlet_s_per_step=best["verlet"], ratio_taigran_gear5_vs_lammps=best["lammps"] / best["gear5"],
               ratio_taigran_verlet_vs_lammps=best["lammps"] / best["verlet"],
               pair_loop=getattr(gear, "pair_loop", "gather"))  # fmt: skip
    g, v = row["ratio_taigran_gear5_vs_lammps"], row["ratio_taigran_verlet_vs_lammps"]
    print(f"N = {lat.n:7d}: LAMMPS {best['lammps'] * 1e3:8.3f} ms/step (Verlet, 1 core); taigran on {threads} "
          f"thread(s): Gear-5 {best['gear5'] * 1e3:8.3f} ms ({g:.2f}x LAMMPS), "
          f"Verlet {best['verlet'] * 1e3:8.3f} ms ({v:.2f}x)", flush=True)  # fmt: skip
    return row


def time_small(n: int, repeats: int) -> dict:
    """The small engine (all pairs, one system) on the same block."""
    lat = block_lattice(n)
    sim = Simulation([block_spec(lat, Model())], dt=DT, energy_guard=None)
    sim.advance(5)
    steps = max(20, int(2e6 / lat.n**2))
    wall = best_of(lambda: sim.advance(steps), repeats)
    return {"engine": "small", "n_grains": lat.n, "steps": steps, "wall_s": wall, "s_per_step": wall / steps,
            "grain_steps_per_s": lat.n * steps / wall}  # fmt: skip


def exponent(rows: list[dict]) -> float:
    n = np.log([r["n_grains"] for r in rows])
    t = np.log([r["s_per_step"] for r in rows])
    return float(np.polyfit(n, t, 1)[0])


def measured_truncation(sim, lat: Lattice) -> dict:
    """On the block as built: force from the cut binding against every pair (O(N^2), small blocks)."""
    f_cut = sim.forces()[0]
    f_all = sim.forces_all_pairs(cutoff_scale=1e9)[0]
    diff = np.linalg.norm(f_all - f_cut, axis=1)
    interior = ~(lat.left | lat.right)
    model = sim.systems[0].model
    return {
        "n_grains": lat.n,
        "max_missing_force": float(diff.max()),
        "median_missing_force": float(np.median(diff)),
        "max_missing_force_interior": float(diff[interior].max()),
        "missing_over_k1": float(diff.max() / model.k1),
        "end_column_force_x_cut": [float(f_cut[lat.left, 0].sum()), float(f_cut[lat.right, 0].sum())],
        "end_column_force_x_all_pairs": [float(f_all[lat.left, 0].sum()), float(f_all[lat.right, 0].sum())],
    }


def markdown(res: dict) -> str:
    lines = [
        "### Large-N engine: hexagonal blocks, paper model, binding cut at "
        f"{res['cutoff']} D, Gear-5, dt = {DT:g}, end columns held (strain {STRAIN:g})",
        "",
        f"{res['machine']}; {res['threads']} threads; load average before/after "
        f"{res['load_before']} / {res['load_after']} (shared machine: best of {res['repeats']} repeats)",
        "",
        "| grains | steps | time per step | grain-steps/s | neighbours/grain | bytes/grain | rebuilds | set-up |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res["large"]:
        lines.append(
            f"| {r['n_grains']} | {r['steps']} | {r['s_per_step'] * 1e3:.3f} ms | "
            f"{r['grain_steps_per_s']:.3g} | {r['neighbours_per_grain']:.1f} | {r['bytes_per_grain']:.0f} | "
            f"{r['rebuilds']} | {r['setup_s']:.1f} s |"
        )
    if res["exponent"] is not None:
        e = res["exponent"]
        lines += ["", f"Scaling exponent of time per step against N: **{e:.3f}** (goal 1.0 +- 0.1)"]
    if len(res.get("pairwise_exponents") or []) > 1:
        pairs = ", ".join(f"{e:.3f}" for e in res["pairwise_exponents"])
        lines.append(f"; between consecutive sizes: {pairs}")
    if res.get("crossover"):
        lines += ["", "| grains | small engine (all pairs) per step | large engine per step | large / small "
                  "speed |", "|---:|---:|---:|---:|"]  # fmt: skip
        for s, g in res["crossover"]:
            lines.append(
                f"| {s['n_grains']} | {s['s_per_step'] * 1e6:.1f} us | {g['s_per_step'] * 1e6:.1f} us | "
                f"{s['s_per_step'] / g['s_per_step']:.2f}x |"
            )
    if res.get("lammps"):
        lines += ["", "Side by side, interleaved (best of each over the same rounds; ratio = LAMMPS time / taigran "
                  "time, above 1: taigran faster):", "",
                  "| grains | LAMMPS (Verlet, 1 core) | taigran Gear-5 | Gear-5 / LAMMPS speed "
                  "| taigran Verlet | Verlet / LAMMPS speed |", "|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
        for r in res["lammps"]:
            lines.append(f"| {r['n_grains']} | {r['s_per_step'] * 1e3:.3f} ms | "
                         f"{r['taigran_gear5_s_per_step'] * 1e3:.3f} ms | {r['ratio_taigran_gear5_vs_lammps']:.2f}x | "
                         f"{r['taigran_verlet_s_per_step'] * 1e3:.3f} ms | "
                         f"{r['ratio_taigran_verlet_vs_lammps']:.2f}x |")  # fmt: skip
    t = res["truncation"]
    lines += [
        "",
        f"Truncation at rc = {t['rc']:g} D: the cut drops a pair force of k b b / rc^2 = "
        f"{t['tail_force_at_cutoff']:.3g} (largest k b b = {t['kbb_max']:g}) against a typical contact force "
        f"k_r x (k b b / k_r) = {t['contact_force_typical']:.3g}: ratio {t['tail_over_contact']:.3g} = "
        "(D / rc)^2. "
        f"At a free surface of a block {t['size']:.0f} D wide the continuum estimate of the cut pull is "
        f"{t['surface_pull_cut']:.3g} against {t['surface_pull_kept']:.3g} kept "
        f"({100 * t['surface_cut_fraction']:.0f} % of the 1/r^2 pull is beyond rc; in the bulk it cancels).",
    ]
    m = res.get("truncation_measured")
    if m:
        lines.append(
            f"Measured on the {m['n_grains']}-grain block as built: the largest force the cut leaves out is "
            f"{m['max_missing_force']:.3g} ({m['missing_over_k1']:.2f} k1; median "
            f"{m['median_missing_force']:.3g}); x-force on the end columns "
            f"{m['end_column_force_x_cut'][0]:.4g} / {m['end_column_force_x_cut'][1]:.4g} cut, "
            f"{m['end_column_force_x_all_pairs'][0]:.4g} / {m['end_column_force_x_all_pairs'][1]:.4g} "
            "all pairs."
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="CI: small blocks, few steps")
    p.add_argument("--sizes", type=int, nargs="*", help="grain counts (default 1e3 1e4 1e5; quick: 1e3 4e3)")
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--arch", choices=taigran.backend.ARCHES, default="cpu", help="Taichi backend (default cpu)")
    p.add_argument(
        "--lammps",
        action="store_true",
        help="also time LAMMPS (lmp, serial) on the same blocks, interleaved with taigran Gear-5 and Verlet",
    )
    p.add_argument("--no-crossover", action="store_true", help="skip the small-against-large engine timings")
    p.add_argument("--out", type=Path, default=HERE / "out" / "large_scaling")
    args = p.parse_args(argv)
    taigran.backend.init(arch=args.arch, threads=args.threads)
    from taigran.engine import LARGE_N_THRESHOLD
    from taigran.physics.truncation import truncation_report

    sizes = args.sizes or ([1000, 4000] if args.quick else [1000, 10000, 100000])
    repeats = args.repeats or (2 if args.quick else 5)
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    t_start = time.perf_counter()
    rows, built = time_sizes(sizes, args.quick, repeats)
    truncation_measured = None
    for row, (sim, lat, _) in zip(rows, built, strict=True):
        print(f"N = {row['n_grains']:7d}: {row['s_per_step'] * 1e3:9.3f} ms/step  "
              f"{row['grain_steps_per_s']:.3g} grain-steps/s  {row['bytes_per_grain']:.0f} B/grain  "
              f"rebuilds {row['rebuilds']}  (set-up {row['setup_s']:.1f} s)", flush=True)  # fmt: skip
        if truncation_measured is None and lat.n <= 5000:
            truncation_measured = measured_truncation(sim, lat)
    lammps = None
    if args.lammps:
        import shutil

        lmp = shutil.which("lmp")
        if lmp is None:
            print("LAMMPS: no lmp on the PATH; skipped")
        else:
            lammps = [side_by_side(sim, lat, lmp, args.out, args.quick, repeats) for sim, lat, _ in built]
    del built
    crossover = []
    if not (args.quick or args.no_crossover):
        small = [time_small(n, repeats) for n in (100, 200, 400, 800)]
        big, built = time_sizes([s["n_grains"] for s in small], False, repeats)
        del built
        for s, g in zip(small, big, strict=True):
            crossover.append((s, g))
            print(f"N = {s['n_grains']:5d}: small {s['s_per_step'] * 1e6:8.1f} us/step, large "
                  f"{g['s_per_step'] * 1e6:8.1f} us/step", flush=True)  # fmt: skip
    biggest = block_lattice(max(sizes))
    width = biggest.L0
    res = {
        "benchmark": "large_scaling",
        "quick": args.quick,
        "cutoff": CUTOFF,
        "strain": STRAIN,
        "dt": DT,
        "scheme": "gear5",
        "large": rows,
        "exponent": exponent(rows) if len(rows) > 1 else None,
        "pairwise_exponents": [exponent(rows[k : k + 2]) for k in range(len(rows) - 1)],
        "crossover": crossover,
        "lammps": lammps,
        "large_n_threshold": LARGE_N_THRESHOLD,
        "truncation": truncation_report(Model(), CUTOFF, size=width),
        "truncation_measured": truncation_measured,
        "machine": _common.machine(),
        "provenance": _common.provenance(),
        "threads": taigran.backend.cpu_threads(),
        "repeats": repeats,
        "load_before": round(load_before, 2),
        "load_after": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        "versions": taigran.backend.versions(),
        "arch": taigran.backend.actual_arch(),
        "wall_s": time.perf_counter() - t_start,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    md = markdown(res)
    (args.out / "results.md").write_text(md)
    print(md)
    taigran.backend.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
