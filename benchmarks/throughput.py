"""Throughput of taigran against the NumPy oracle and LAMMPS, and what each skip-optimisation saves.

Every rate is the best of several timings taken in this process, side by side (the machine is
shared, so absolute numbers drift; ratios measured in one run are what to compare):

1. batches of the 15-grain strip (paper's model, ends held in x), B = 1 ... 4096: system-steps/s
   and grain-steps/s for Gear-5 and Verlet, against the batched NumPy oracle
   (``benchmarks/reference_numpy.py``, Gear-5) at the same B;
2. LAMMPS (``lmp`` on the PATH; see ``lammps_peer.py``) on the same strip: steps/s from its log's
   Loop time, against taigran at B = 1 (one system: the same work) and batched;
3. larger lattices (B = 1 and 64);
4. where taigran's time goes: per ``advance`` call overhead against per-step kernel time (a fit of
   wall time against steps per call);
5. "skip what a scene does not need", each on and off: settle-stop per system, zero-k binding,
   zero-k pairs at run time, the dashpot, observers, the energy guard;
6. the process wall time of ``python -m taigran.scene strain --quiet``, cold and warm kernel cache.

    python benchmarks/throughput.py            # full run (several minutes), writes benchmarks/out/throughput/
    python benchmarks/throughput.py --quick    # seconds: B = 1, few steps (CI)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import lammps_peer  # noqa: E402
import reference_numpy  # noqa: E402
from _common import CONFIG, STRAIN, best_of, provenance, strip_spec  # noqa: E402

import taigran  # noqa: E402
from taigran.engine import (  # noqa: E402
    RUNNING,
    SettleCriteria,
    Simulation,
)
from taigran.engine.plan import DEVICE_ARCHES  # noqa: E402
from taigran.engine.threads import ThreadsEngine  # noqa: E402
from taigran.lattice import Lattice  # noqa: E402
from taigran.model import Model  # noqa: E402
from taigran.observers import Attached  # noqa: E402
from taigran.protocols import drive, strain_systems  # noqa: E402


# ------------------------------------------------------------------ timing helpers
def calibrated_steps(run, target_s: float, start: int, cap: int) -> int:
    """Steps per timed call so that one call takes about ``target_s``."""
    t0 = time.perf_counter()
    run(start)
    dt = max(time.perf_counter() - t0, 1e-6)
    return int(min(cap, max(start, start * target_s / dt)))


def make_sim(specs, scheme: str = "gear5", **kw) -> tuple[Simulation, float]:
    """The strip engine (and its build + first launch time): on a GPU arch (--arch) the layout
    make_engine picks there, the threads layout, unless ``kw`` asks for a particular loop."""
    t0 = time.perf_counter()
    if not kw and taigran.backend.actual_arch() in DEVICE_ARCHES:
        sim = ThreadsEngine(specs, dt=1e-3, scheme=scheme)
    else:
        sim = Simulation(specs, dt=1e-3, scheme=scheme, **kw)
    sim.advance(10)  # first launch: compile or load the kernel
    return sim, time.perf_counter() - t0


def interleaved(runners: dict, target_s: float, rounds: int) -> dict:
    """Best wall time per label, timing every label once per round (so drift hits all alike).

    ``runners[label] = (advance(n), systems, grains)``; returns label -> rate dict.
    """
    steps = {}
    for label, (run, B, _) in runners.items():
        steps[label] = calibrated_steps(run, target_s, max(1, 2000 // B), 10**8)
    best = dict.fromkeys(runners, float("inf"))
    best_cpu = dict.fromkeys(runners, float("inf"))
    for _ in range(rounds):
        for label, (run, _, _) in runners.items():
            c0, t0 = time.process_time(), time.perf_counter()
            run(steps[label])
            best[label] = min(best[label], time.perf_counter() - t0)
            best_cpu[label] = min(best_cpu[label], time.process_time() - c0)
    out = {}
    for label, (_, B, N) in runners.items():
        n, w, c = steps[label], best[label], max(best_cpu[label], 1e-9)
        out[label] = {
            "B": B,
            "N": N,
            "steps": n,
            "wall_s": w,
            "cpu_s": c,
            "system_steps_per_s": B * n / w,
            "grain_steps_per_s": B * n * N / w,
            # per second of CPU time summed over this process's threads: what a core delivers,
            # whatever share of the two cores the other users of the machine left us
            "system_steps_per_cpu_s": B * n / c,
        }
    return out


def sim_runner(sim: Simulation):
    return (sim.advance, sim.B, sim.N)


def numpy_runner(specs, scheme: str = "gear5"):
    ref = reference_numpy.from_specs(specs, dt=1e-3, scheme=scheme)
    ref.step(1)
    return (ref.step, ref.B, ref.N)


def strip_specs(B: int, config: str = CONFIG, model: Model | None = None, lattice: Lattice | None = None):
    """B copies of the strip; on another ``lattice``, every grain adhesive."""
    if lattice is None:
        return [strip_spec(config, STRAIN, model)] * B
    return [strip_spec(None, STRAIN, model, lattice=lattice)] * B


# ------------------------------------------------------------------ sections
def batches(Bs, target_s, rounds, log, keep: dict) -> list[dict]:
    rows = []
    for B in Bs:
        specs = strip_specs(B)
        g, g_setup = make_sim(specs, "gear5")
        v, v_setup = make_sim(specs, "verlet")
        keep[("gear5", B)], keep[("verlet", B)] = g, v
        runners = {"gear5": sim_runner(g), "verlet": sim_runner(v), "numpy_gear5": numpy_runner(specs)}
        r = interleaved(runners, target_s, rounds)
        row = {"B": B, **r, "setup_s": {"gear5": g_setup, "verlet": v_setup}}
        row["ratio_gear5_vs_numpy"] = r["gear5"]["system_steps_per_s"] / r["numpy_gear5"]["system_steps_per_s"]
        row["ratio_verlet_vs_numpy_gear5"] = r["verlet"]["system_steps_per_s"] / r["numpy_gear5"]["system_steps_per_s"]
        row["cpu_ratio_gear5_vs_numpy"] = (
            r["gear5"]["system_steps_per_cpu_s"] / r["numpy_gear5"]["system_steps_per_cpu_s"]
        )
        row["load"] = os.getloadavg()[0]
        log(
            f"B={B:5d}  gear5 {r['gear5']['system_steps_per_s']:10.4g}  verlet "
            f"{r['verlet']['system_steps_per_s']:10.4g}  numpy gear5 "
            f"{r['numpy_gear5']['system_steps_per_s']:9.4g} "
            f"system-steps/s; gear5/numpy {row['ratio_gear5_vs_numpy']:6.1f}x  (set-up {g_setup:.2f} s)"
        )
        rows.append(row)
    return rows


def lammps_section(quick: bool, keep: dict, target_s: float, rounds: int, log) -> dict | None:
    lmp = lammps_peer.find_lmp()
    if lmp is None:
        log("LAMMPS: no lmp on the PATH; skipped")
        return None
    out = {"version": lammps_peer.lammps_version(lmp), "binary": lmp}
    out["collision"] = lammps_peer.check_collision(phases=2 if quick else 8, lmp=lmp)
    out["strip_check"] = lammps_peer.check_strip(steps=2000 if quick else 20000, lmp=lmp)
    if not quick:
        out["settled_check"] = lammps_peer.check_settled(2500.0, lmp=lmp)
    steps = 20000 if quick else 300000
    # LAMMPS and taigran B = 1 alternately, so that load from others hits both alike
    # taigran B = 1 with the register-resident loop (the default for N <= 20) and with the general one
    sims = {k: keep[(k, 1)] for k in ("gear5", "verlet")}
    for k in ("gear5", "verlet"):
        sims[f"{k}_general"], _ = make_sim(keep[(k, 1)].systems, scheme=k, registers=False)
    lam_runs, tai, tai_cpu = [], {k: [] for k in sims}, {k: [] for k in sims}
    for _ in range(1 if quick else rounds + 2):
        lam_runs.append(lammps_peer.time_strip(steps=steps, repeats=1, lmp=lmp))
        r = interleaved({k: sim_runner(sim) for k, sim in sims.items()}, target_s, 1)
        for k in tai:
            tai[k].append(r[k]["system_steps_per_s"])
            tai_cpu[k].append(r[k]["system_steps_per_cpu_s"])
    best = max(lam_runs, key=lambda t: t["steps_per_s"])
    best["all_steps_per_s"] = [t["steps_per_s"] for t in lam_runs]
    best["best_steps_per_cpu_s"] = max(t["steps_per_cpu_s"] for t in lam_runs)
    out["timing"] = best
    out["taigran_B1"] = {k: max(v) for k, v in tai.items()}
    out["taigran_B1_all"] = tai
    out["taigran_B1_per_cpu_s"] = {k: max(v) for k, v in tai_cpu.items()}
    out["cpu_ratio_B1_gear5"] = out["taigran_B1_per_cpu_s"]["gear5"] / best["best_steps_per_cpu_s"]
    out["cpu_ratio_B1_verlet"] = out["taigran_B1_per_cpu_s"]["verlet"] / best["best_steps_per_cpu_s"]
    if not quick:
        out["parallel2"] = lammps_peer.time_strip_parallel(2, steps=steps, lmp=lmp)
    lam = best["steps_per_s"]
    out["ratio_B1_gear5"] = out["taigran_B1"]["gear5"] / lam
    out["ratio_B1_verlet"] = out["taigran_B1"]["verlet"] / lam
    out["ratio_B1_gear5_general"] = out["taigran_B1"]["gear5_general"] / lam
    out["ratio_B1_verlet_general"] = out["taigran_B1"]["verlet_general"] / lam
    c, s = out["collision"], out["strip_check"]
    log(
        f"LAMMPS {out['version']}: collision e {c['e_lammps_mean']:.10f} (taigran verlet "
        f"{c['e_taigran_verlet_mean']:.10f}, analytic {c['e_analytic']:.10f}, max per-phase diff "
        f"{c['max_abs_diff_lammps_taigran']:.1e}); strip after {s['steps']} steps max |dx| "
        f"{s['max_position_diff']:.1e}"
    )
    if "settled_check" in out:
        sc = out["settled_check"]
        log(
            f"LAMMPS settled F {sc['F_lammps']:.10g} vs taigran FIRE {sc['F_fire']:.10g} "
            f"(rel {sc['relative_diff']:.1e})"
        )
    log(
        f"LAMMPS {lam:.4g} steps/s; taigran B=1 gear5 {out['ratio_B1_gear5']:.2f}x, verlet "
        f"{out['ratio_B1_verlet']:.2f}x (general loop: gear5 {out['ratio_B1_gear5_general']:.2f}x, verlet "
        f"{out['ratio_B1_verlet_general']:.2f}x)"
    )
    return out


def lattices(target_s, rounds, log) -> list[dict]:
    rows = []
    for cols, h in ((6, 3), (12, 5), (24, 9)):
        lat = Lattice(cols, h)
        for B in (1, 64):
            specs = strip_specs(B, lattice=lat)
            sim, _ = make_sim(specs)
            r = interleaved({"taigran": sim_runner(sim), "numpy": numpy_runner(specs)}, target_s, rounds)
            row = {"lattice": f"{cols}x{h}", "N": lat.n, "B": B, **r["taigran"], "numpy": r["numpy"]}
            row["ratio_vs_numpy"] = row["system_steps_per_s"] / r["numpy"]["system_steps_per_s"]
            row["ns_per_pair_eval"] = 1e9 / (row["system_steps_per_s"] * lat.n * (lat.n - 1))
            rows.append(row)
            log(
                f"lattice {cols}x{h} N={lat.n:4d} B={B:3d}: gear5 {row['system_steps_per_s']:9.4g} "
                "system-steps/s "
                f"{row['grain_steps_per_s']:9.4g} grain-steps/s, numpy ratio {row['ratio_vs_numpy']:.1f}x, "
                f"{row['ns_per_pair_eval']:.2f} ns per ordered pair per step (B={B})"
            )
    return rows


def profile(quick: bool, keep: dict, rounds: int, log) -> list[dict]:
    """Wall time of one advance(n) call against n: intercept = per-call overhead, slope = per step."""
    ns = [1, 10, 100, 1000, 10000] if quick else [1, 10, 100, 1000, 10000, 100000]
    out = []
    for scheme in ("gear5", "verlet"):
        sim = keep[(scheme, 1)]
        for guard in (0.05, None):
            sim.energy_guard = guard
            walls = [best_of(lambda n=n, sim=sim: sim.advance(n), max(3, rounds)) for n in ns]
            slope, intercept = np.polyfit(ns, walls, 1, w=1 / np.asarray(walls))
            out.append(
                {
                    "scheme": scheme,
                    "energy_guard": guard,
                    "n": ns,
                    "wall_s": walls,
                    "per_call_overhead_s": float(intercept),
                    "per_step_s": float(slope),
                }
            )
            log(
                f"profile {scheme:6s} guard={guard!s:5s}: per advance() call {intercept * 1e6:8.1f} us, "
                f"per step {slope * 1e6:.3f} us ({1 / slope:.4g} steps/s inside the kernel)"
            )
        sim.energy_guard = 0.05
    sim = keep[("gear5", 1)]
    pieces = {
        "diagnostics() (energy guard, per call)": best_of(sim.diagnostics, 20),
        "status.to_numpy()": best_of(sim.st.status.to_numpy, 20),
        "advance(0)": best_of(lambda: sim.advance(0), 20),
    }
    for k, v in pieces.items():
        log(f"profile piece {k}: {v * 1e6:.1f} us")
    out.append({"pieces_s": pieces})
    return out


def skips(quick: bool, keep: dict, target_s, rounds, log) -> list[dict]:
    rows = []
    tiny = 1e-30
    many_i = "000 11 111 11 111 00"
    cases = [
        (
            "dashpot skipped (k_v=0 vs 1e-30)",
            Model(k_v=0.0),
            Model(k_v=tiny),
            CONFIG,
            "compile-time: no dashpot term when every k_v is 0 (same trajectory)",
        ),
        (
            "binding skipped (k1=k2=k_EE=0 vs 1e-30)",
            Model(k1=0.0, k2=0.0),
            Model(k1=tiny, k2=tiny),
            CONFIG,
            "compile-time: no binding code when every k is 0",
        ),
        (
            "zero-k pairs skipped at run time (k_II=0 vs 1e-30)",
            Model(k2=0.0),
            Model(k2=tiny),
            many_i,
            "run-time branch on k_ij b_i b_j != 0; 28 of 105 pairs are I-I",
        ),
    ]
    if quick:
        cases = cases[:1]
    for B in (1,) if quick else (1, 256):
        if quick:
            # the dashpot case's "off" engine has the kept Gear-5 engine's shape and compile-time choices:
            # it takes that engine's fields and kernels once it is gone (engine.state.acquire_state), and
            # stands in for it in the energy-guard toggle below; a full run keeps it, as before
            keep.pop(("gear5", B), None)
        for label, on_model, off_model, cfg, note in cases:
            on, _ = make_sim(strip_specs(B, cfg, on_model))
            off, _ = make_sim(strip_specs(B, cfg, off_model))
            r = interleaved({"on": sim_runner(on), "off": sim_runner(off)}, target_s, rounds)
            row = {
                "what": label,
                "B": B,
                "skip_on": r["on"]["system_steps_per_s"],
                "skip_off": r["off"]["system_steps_per_s"],
                "note": note,
            }
            row["speedup"] = row["skip_on"] / row["skip_off"]
            rows.append(row)
            log(
                f"skip {label:<52s} B={B:4d}: on {row['skip_on']:9.4g}  off {row['skip_off']:9.4g} "
                f"system-steps/s  -> x{row['speedup']:.2f}"
            )
        # the energy guard, toggled on one simulation
        if quick:
            sim = off
        else:
            sim = keep[("gear5", B)] if ("gear5", B) in keep else make_sim(strip_specs(B))[0]

        def guarded(n, sim=sim, guard=0.05):
            sim.energy_guard = guard
            sim.advance(n)

        def unguarded(n, sim=sim):
            guarded(n, sim, None)

        r = interleaved({"on": (unguarded, sim.B, sim.N), "off": (guarded, sim.B, sim.N)}, target_s, rounds)
        sim.energy_guard = 0.05
        row = {
            "what": "energy guard skipped (None vs 0.05)",
            "B": B,
            "skip_on": r["on"]["system_steps_per_s"],
            "skip_off": r["off"]["system_steps_per_s"],
            "note": f"one diagnostics() per advance() call; {r['on']['steps']} steps per call",
        }
        row["speedup"] = row["skip_on"] / row["skip_off"]
        rows.append(row)
        log(
            f"skip {row['what']:<52s} B={B:4d}: on {row['skip_on']:9.4g}  off {row['skip_off']:9.4g} "
            f"system-steps/s  -> x{row['speedup']:.2f}"
        )

    # observers: drive() over the strain scene's 6-system batch (fixed steps, no settling)
    scene = taigran.load_scene("strain")
    _, specs = strain_systems(scene)
    if quick:
        # one system of the batch: the shape and kernels of the B = 1 strip engines above, once they are gone
        specs = specs[:1]
        del on, off, sim, r, guarded, unguarded
    sim, _ = make_sim(specs)
    steps = 5000 if quick else 100000
    intervals = (None, 1000, 100) if quick else (None, 10000, 1000, 100, 10)
    obs_rows = {}
    for _ in range(1 if quick else rounds):
        for interval in intervals:
            observers = [] if interval is None else [Attached(lambda s, p: None, interval)]
            now = int(sim.st.steps.to_numpy().max())
            # drive() caps the batch at its max_steps (status "capped"); to reuse the compiled
            # simulation for the next variant, set it running again (there is no public resume).
            sim.st.status.fill(RUNNING)
            t0 = time.perf_counter()
            drive(sim, now + steps, None, observers)
            wall = time.perf_counter() - t0
            label = "none" if interval is None else f"no-op every {interval} steps"
            prev = obs_rows.get(label)
            if prev is None or wall < prev["wall_s"]:
                obs_rows[label] = {
                    "observers": label,
                    "B": sim.B,
                    "steps": steps,
                    "wall_s": wall,
                    "system_steps_per_s": sim.B * steps / wall,
                }
    for r in obs_rows.values():
        log(f"observers {r['observers']:<26s}: {r['system_steps_per_s']:9.4g} system-steps/s")
    rows.append({"what": "observers", "rows": list(obs_rows.values())})

    # settle-stop per system: the strain scene's batch, criteria against none, same cap
    t_cap = 5.0 if quick else 2500.0
    cap = int(round(t_cap / 1e-3))
    variants = [
        ("SettleCriteria() (the scene's tolerances)", SettleCriteria()),
        ("None: every system runs to the cap", None),
    ]
    if quick:
        variants = variants[:1]
        # the settle-stop engine then takes the observers' fields and the kernels compiled for them
        # (engine.state.acquire_state); a full run times each variant's own first compile, as before
        del sim
    else:
        variants.insert(1, ("SettleCriteria(0, 0): never met, check cost only", SettleCriteria(0.0, 0.0)))
    settle_rows = []
    for label, crit in variants:
        sim = Simulation(specs, dt=1e-3)
        t0 = time.perf_counter()
        drive(sim, cap, crit)
        wall = time.perf_counter() - t0
        d = sim.diagnostics()
        st = d.settle_time[np.isfinite(d.settle_time)]
        r = {
            "settle": label,
            "B": len(specs),
            "cap_steps": cap,
            "wall_s": wall,
            "system_steps": int(d.steps.sum()),
            "settled": int(sum(s == "settled" for s in d.status)),
            "settle_time_max": float(st.max()) if st.size else None,
        }
        settle_rows.append(r)
        log(
            f"settle-stop {label:<50s}: {wall:7.2f} s, {r['system_steps']:.3g} system-steps, "
            f"{r['settled']}/{len(specs)} settled"
        )
    rows.append({"what": "settle-stop", "t_cap": t_cap, "rows": settle_rows})
    rows.append(
        {
            "what": "cell list for small N",
            "note": "not measured here: Simulation (the small-N engine used above) has no cell list "
            "(all pairs, always), so there is nothing to switch off in it; the cell-built Verlet list "
            "lives in the separate large-N engine (taigran.engine.grains), and benchmarks/large_scaling.py times "
            "the crossover between the two",
        }
    )
    return rows


def scene_wall(log, arch: str = "cpu") -> dict:
    """Process wall time of ``python -m taigran.scene strain --quiet --arch ARCH``: empty cache, then warm."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="taigran-cache-") as cache, tempfile.TemporaryDirectory() as runs:
        env = dict(os.environ, TAIGRAN_CACHE_DIR=cache, TI_SKIP_VERSION_CHECK="ON")
        for k, label in enumerate(("cold", "warm", "warm", "warm")):
            t0 = time.perf_counter()
            p = subprocess.run(
                [sys.executable, "-m", "taigran.scene", "strain", "--quiet", "--arch", arch, "--out", f"{runs}/{k}"],
                cwd=ROOT,
                env=env,
                capture_output=True,
                text=True,
                timeout=900,
            )
            wall = time.perf_counter() - t0
            if p.returncode != 0:
                raise RuntimeError(p.stderr[-2000:])
            line = [ln for ln in p.stdout.splitlines() if ln.startswith("wall time")]
            out.setdefault(label, []).append({"process_wall_s": wall, "reported": line[0] if line else ""})
            log(f"scene strain {label}: process {wall:.2f} s; {line[0] if line else ''}")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import taigran; taigran.backend.ensure()"], cwd=ROOT, check=True)
    out["import_only_s"] = time.perf_counter() - t0
    log(f"python -c 'import taigran; taigran.backend.ensure()': {out['import_only_s']:.2f} s")
    return out


# ------------------------------------------------------------------ report
def markdown(res: dict) -> str:
    L = []
    L.append("### 15-grain strip, batches (best of interleaved repeats)\n")
    L.append(
        "Wall: system-steps per second of wall time. CPU: per second of CPU time summed over the "
        "process's threads (what the cores delivered, whatever share of them other users left).\n"
    )
    L.append(
        "| B | Gear-5 wall | Verlet wall | Gear-5 grain-steps/s | NumPy Gear-5 wall | Gear-5 / NumPy, wall "
        "| Gear-5 CPU | NumPy CPU | Gear-5 / NumPy, CPU | load |"
    )
    L.append("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in res["batches"]:
        g, v, n = r["gear5"], r["verlet"], r["numpy_gear5"]
        L.append(
            f"| {r['B']} | {g['system_steps_per_s']:.3g} | {v['system_steps_per_s']:.3g} | "
            f"{g['grain_steps_per_s']:.3g} | {n['system_steps_per_s']:.3g} | "
            f"**{r['ratio_gear5_vs_numpy']:.1f}x** | {g.get('system_steps_per_cpu_s', float('nan')):.3g} | "
            f"{n.get('system_steps_per_cpu_s', float('nan')):.3g} | "
            f"{r.get('cpu_ratio_gear5_vs_numpy', float('nan')):.1f}x | {r.get('load', float('nan')):.1f} |"
        )
    lam = res.get("lammps")
    if lam:
        t = lam["timing"]
        L.append(f"\n### LAMMPS {lam['version']} (serial), the same 15-grain strip, dt = 1e-3\n")
        L.append(
            f"- LAMMPS: **{t['steps_per_s']:.3g} steps/s** (best of {len(t['all_steps_per_s'])} runs of "
            f"{t['steps']} steps, alternating with taigran: "
            + ", ".join(f"{x:.3g}" for x in t["all_steps_per_s"])
            + "; Loop-time breakdown "
            + ", ".join(f"{k} {v / t['loop_time'] * 100:.0f}%" for k, v in t["breakdown"].items())
            + f"; neighbour-list builds {t['neighbor_builds']})"
        )
        tb = lam["taigran_B1"]
        L.append(
            f"- taigran, one system (B = 1; one core busy, like LAMMPS): Gear-5 {tb['gear5']:.3g} steps/s = "
            f"**{lam['ratio_B1_gear5']:.2f}x** LAMMPS, Verlet {tb['verlet']:.3g} steps/s = "
            f"**{lam['ratio_B1_verlet']:.2f}x** LAMMPS (taigran's runs: Gear-5 "
            + ", ".join(f"{x:.3g}" for x in lam["taigran_B1_all"]["gear5"])
            + "; Verlet "
            + ", ".join(f"{x:.3g}" for x in lam["taigran_B1_all"]["verlet"])
            + ")"
        )
        if "cpu_ratio_B1_gear5" in lam:
            tc = lam["taigran_B1_per_cpu_s"]
            L.append(
                f"- per CPU-second (LAMMPS: Loop time x its '% CPU use'): LAMMPS "
                f"{t['best_steps_per_cpu_s']:.3g}, taigran Gear-5 {tc['gear5']:.3g} "
                f"(**{lam['cpu_ratio_B1_gear5']:.2f}x**), Verlet {tc['verlet']:.3g} "
                f"(**{lam['cpu_ratio_B1_verlet']:.2f}x**)"
            )
        if "parallel2" in lam:
            p = lam["parallel2"]
            big = max(res["batches"], key=lambda r: r["gear5"]["system_steps_per_s"])
            L.append(
                f"- both cores: two LAMMPS processes at once (one strip each) {p['sum_steps_per_s']:.3g} "
                f"steps/s summed; taigran's best batch (B = {big['B']}) Gear-5 "
                f"{big['gear5']['system_steps_per_s']:.3g} system-steps/s = "
                f"{big['gear5']['system_steps_per_s'] / p['sum_steps_per_s']:.2f}x, Verlet "
                f"{big['verlet']['system_steps_per_s']:.3g} = "
                f"{big['verlet']['system_steps_per_s'] / p['sum_steps_per_s']:.2f}x"
            )
        c, s = lam["collision"], lam["strip_check"]
        L.append(
            f"- same physics, collision: e averaged over {c['phases']} onset phases, LAMMPS "
            f"{c['e_lammps_mean']:.10f}, taigran Verlet {c['e_taigran_verlet_mean']:.10f} (largest per-phase "
            f"difference {c['max_abs_diff_lammps_taigran']:.1e}), analytic {c['e_analytic']:.10f}"
        )
        L.append(
            f"- same physics, strip trajectory from the same strained start, {s['steps']} steps: largest "
            f"position difference {s['max_position_diff']:.1e} D, velocity {s['max_velocity_diff']:.1e} "
            "(the tabulated binding); F_left at the end LAMMPS "
            f"{s['F_left_end'][0]:.9g}, taigran {s['F_left_end'][1]:.9g} (LAMMPS's fix setforce reports the "
            "force of the step, evaluated with the half-step velocity; taigran's diagnostics re-evaluate it "
            "with the full-step velocity, which moves the dashpot part while the strip still moves)"
        )
        if "settled_check" in lam:
            sc = lam["settled_check"]
            L.append(
                f"- same physics, settled F: LAMMPS run to t = {sc['t_final']:g} (KE "
                f"{sc['kinetic_lammps']:.1e}) gives F = {sc['F_lammps']:.10g}; taigran's FIRE minimum "
                f"{sc['F_fire']:.10g}; relative difference {sc['relative_diff']:.1e}"
            )
    if res.get("lattices"):
        L.append("\n### Larger lattices (Gear-5, all pairs, best of interleaved repeats)\n")
        L.append("| lattice | N | B | system-steps/s | grain-steps/s | ns per ordered pair per step | vs NumPy |")
        L.append("|---|---:|---:|---:|---:|---:|---:|")
        for r in res["lattices"]:
            L.append(
                f"| {r['lattice']} | {r['N']} | {r['B']} | {r['system_steps_per_s']:.3g} | "
                f"{r['grain_steps_per_s']:.3g} | {r['ns_per_pair_eval']:.2f} | {r['ratio_vs_numpy']:.1f}x |"
            )
    if res.get("profile"):
        L.append("\n### Where the time goes (B = 1): wall of one advance(n) call = overhead + n x per-step\n")
        L.append("| scheme | energy guard | per advance() call | per step (in the kernel) | kernel steps/s |")
        L.append("|---|---|---:|---:|---:|")
        for r in res["profile"]:
            if "scheme" in r:
                L.append(
                    f"| {r['scheme']} | {r['energy_guard']} | {r['per_call_overhead_s'] * 1e6:.0f} us | "
                    f"{r['per_step_s'] * 1e6:.3f} us | {1 / r['per_step_s']:.3g} |"
                )
        for r in res["profile"]:
            if "pieces_s" in r:
                L.append(
                    "\nPieces, timed alone: " + "; ".join(f"{k} {v * 1e6:.0f} us" for k, v in r["pieces_s"].items())
                )
    if res.get("skips"):
        L.append("\n### Skip what a scene does not need (on = skipped, off = computed)\n")
        L.append("| what | B | on (system-steps/s) | off | on / off | how |")
        L.append("|---|---:|---:|---:|---:|---|")
        for r in res["skips"]:
            if "skip_on" in r:
                L.append(
                    f"| {r['what']} | {r['B']} | {r['skip_on']:.3g} | {r['skip_off']:.3g} | "
                    f"{r['speedup']:.2f}x | {r['note']} |"
                )
        for r in res["skips"]:
            if r.get("what") == "observers":
                L.append(
                    "\nObservers: drive() over the strain scene's 6-system batch, fixed steps, default chunk "
                    "20000 (an observer's interval shortens the chunk), default energy guard:\n"
                )
                L.append("| observers | system-steps/s |")
                L.append("|---|---:|")
                for o in r["rows"]:
                    L.append(f"| {o['observers']} | {o['system_steps_per_s']:.3g} |")
            if r.get("what") == "settle-stop":
                L.append(
                    f"\nSettle-stop per system: the strain scene's 6-system batch, Gear-5, cap t = {r['t_cap']:g}:\n"
                )
                L.append("| settle | wall | system-steps run | settled | last settle time |")
                L.append("|---|---:|---:|---:|---:|")
                for o in r["rows"]:
                    st = "-" if o["settle_time_max"] is None else f"{o['settle_time_max']:.4g}"
                    L.append(
                        f"| {o['settle']} | {o['wall_s']:.2f} s | {o['system_steps']:.3g} | "
                        f"{o['settled']}/{o['B']} | {st} |"
                    )
            if r.get("what") == "cell list for small N":
                L.append(f"\nCell list for small N: {r['note']}.")
    if res.get("scene"):
        s = res["scene"]
        L.append("\n### `python -m taigran.scene strain --quiet`, whole process\n")
        c = s["cold"][0]
        L.append(f"- cold (empty TAIGRAN_CACHE_DIR): **{c['process_wall_s']:.2f} s** ({c['reported']})")
        w = min(s["warm"], key=lambda r: r["process_wall_s"])
        L.append(f"- warm (best of {len(s['warm'])}): **{w['process_wall_s']:.2f} s** ({w['reported']})")
        L.append(f"- `python -c 'import taigran; taigran.backend.ensure()'` alone: {s['import_only_s']:.2f} s")
    return "\n".join(L) + "\n"


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    rows = res["batches"]
    Bs = [r["B"] for r in rows]
    ax.loglog(Bs, [r["gear5"]["system_steps_per_s"] for r in rows], "o-", label="taigran Gear-5")
    ax.loglog(Bs, [r["verlet"]["system_steps_per_s"] for r in rows], "s-", label="taigran Verlet")
    ax.loglog(Bs, [r["numpy_gear5"]["system_steps_per_s"] for r in rows], "^-", label="NumPy oracle Gear-5")
    if res.get("lammps"):
        lam = res["lammps"]["timing"]["steps_per_s"]
        ax.axhline(lam, color="k", ls="--", lw=1, label="LAMMPS, 1 system (1 core)")
        if "parallel2" in res["lammps"]:
            ax.axhline(
                res["lammps"]["parallel2"]["sum_steps_per_s"],
                color="0.5",
                ls="-.",
                lw=1,
                label="LAMMPS, 2 processes (2 cores)",
            )
        ax.axhline(6 * lam, color="r", ls=":", lw=1, label="6x LAMMPS (goal)")
    ax.set_xlabel("systems per batch B (15 grains each)")
    ax.set_ylabel("system-steps / s")
    ax.set_title("15-grain strip, dt = 1e-3, 2 shared cores", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


SECTIONS = ("batches", "lammps", "profile", "skips", "lattices", "scene")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="taigran throughput against NumPy and LAMMPS; skips on and off.")
    ap.add_argument("--quick", action="store_true", help="B = 1, short timings (seconds, for CI)")
    ap.add_argument("--out", default=str(HERE / "out" / "throughput"), help="output folder")
    ap.add_argument("--no-scene", action="store_true", help="skip the cold/warm scene process timing")
    ap.add_argument("--no-lammps", action="store_true", help="skip LAMMPS even when lmp is on the PATH")
    ap.add_argument("--png", default=None, help="also write the plot here (e.g. benchmarks/throughput.png)")
    ap.add_argument(
        "--only",
        default="",
        help="comma-separated sections to (re)run (" + ",".join(SECTIONS) + "); the others are kept "
        "from the previous throughput.json in --out",
    )
    ap.add_argument("--batch-sizes", default="", help="comma-separated B for the batches section")
    ap.add_argument("--arch", default="cpu", choices=taigran.backend.ARCHES,
                    help="Taichi arch of every taigran timing (default cpu; cuda on a GPU machine: small "
                    "systems then run the threads layout, as make_engine picks there)")  # fmt: skip
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    taigran.backend.init(arch=args.arch)

    def log(msg):
        print(msg, flush=True)

    quick = args.quick
    # quick: one batch size (each engine built compiles its kernels, seconds apiece)
    Bs = [1] if quick else [1, 4, 16, 64, 256, 1024, 4096]
    if args.batch_sizes:
        Bs = [int(b) for b in args.batch_sizes.split(",")]
    target, rounds = (0.03, 1) if quick else (0.5, 3)
    sections = set(args.only.split(",")) if args.only else set(SECTIONS)
    if args.no_lammps:
        sections.discard("lammps")
    if quick or args.no_scene:
        sections.discard("scene")
    if quick:
        sections.discard("lattices")
    previous = out / "throughput.json"
    res = json.loads(previous.read_text()) if args.only and previous.exists() else {}
    res.update(
        provenance=provenance(),
        quick=quick,
        date=time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        cores=os.cpu_count(),
        versions=taigran.backend.versions(),
        arch=taigran.backend.actual_arch(),  # what ran, after any fallback to the CPU
    )
    if args.only:
        res.setdefault("reruns", []).append({"sections": sorted(sections), "date": res["date"]})
    keep: dict = {}

    def kept(B):
        for scheme in ("gear5", "verlet"):
            if (scheme, B) not in keep:
                keep[(scheme, B)] = make_sim(strip_specs(B), scheme)[0]

    if "batches" in sections:
        rows = batches(Bs, target, rounds, log, keep)
        old = [r for r in res.get("batches", []) if r["B"] not in Bs] if args.only else []
        res["batches"] = sorted(old + rows, key=lambda r: r["B"])
    if "lammps" in sections:
        kept(1)
        res["lammps"] = lammps_section(quick, keep, target, rounds, log)
    if "profile" in sections:
        kept(1)
        res["profile"] = profile(quick, keep, rounds, log)
    if "skips" in sections:
        res["skips"] = skips(quick, keep, target, rounds, log)
    if "lattices" in sections:
        res["lattices"] = lattices(target, rounds, log)
    if "scene" in sections:
        res["scene"] = scene_wall(log, taigran.backend.actual_arch())
    res["provenance_end"] = provenance()
    (out / "throughput.json").write_text(json.dumps(res, indent=1, default=str))
    md = markdown(res)
    (out / "throughput.md").write_text(md)
    plot(res, out / "throughput.png")
    if args.png:
        plot(res, Path(args.png))
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
