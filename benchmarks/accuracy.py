"""Run time against error: Gear-5 and velocity Verlet, float64 and float32, dt from 1e-2 to 1e-5.

Problems:

(a) ``collide``: the two-grain head-on collision of the collide scene (k_r = 50, k_v = 0.5, no
    binding), e and the contact time averaged over 8 contact-onset phases, against the analytic
    e = exp(-gamma pi / omega) and pi / omega; the worst single phase is kept as well.
(b) ``orbit``: a smooth binding-only problem: two A grains, Model(k1=1, k2=0, k_v=0), at x = -+0.75
    with v = -+0.55 in y (a bound Kepler ellipse, pericentre 1.25 D: never in contact), to t = 10.
    Error: the largest position error at t = 10 against the exact Kepler solution; the Richardson-style
    estimate |x(dt) - x(dt/16)| is reported beside it where the dt/16 run is affordable.
(c) ``strain``: the strain scene (15-grain strip, six lengths, MD settling with the scene's tolerances)
    against FIRE converged to a residual of 1e-12 (float64): the largest error in F relative to the
    largest F, and the relative error in Y1.

Wall time is that of the integration (``Simulation.advance`` / ``drive``), measured per run; the set-up
(building the Simulation: kernel compilation or cache load, Gear start-up) is reported separately.
float32 needs its own Taichi initialisation, so each precision runs in a worker subprocess.

    python benchmarks/accuracy.py                   # full run, a few minutes; benchmarks/out/accuracy/
    python benchmarks/accuracy.py --quick           # a few short runs, seconds (CI): one simulation each
                                                    # of what the tests read (see DTS_QUICK)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from _common import provenance, write_rows_csv  # noqa: E402

DTS_FULL = [1e-2, 5e-3, 2e-3, 1e-3, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5]
DTS_QUICK = [1e-2, 5e-3]
# --quick builds one Simulation per run (each compiles its kernels, seconds apiece), so it runs only
# what exercises each problem's code: the collision at one dt (Gear-5 against the event-aware step),
# the orbit with Verlet at both quick dt in float64 (its measured order) and Gear-5 at one in float32,
# the strain problem in float64.
COLLIDE_DTS_QUICK = DTS_QUICK[:1]
# (b) is smooth and slow (omega ~ 0.9): Gear-5 reaches round-off near dt = 5e-3, so its order needs
# larger steps as well.
DTS_ORBIT_EXTRA = [1e-1, 5e-2, 2e-2]
# (c) settles for ~1000-2300 time units whatever dt is: its cost is 1/dt, so it stops at 5e-4.
DTS_STRAIN_FULL = [1e-2, 5e-3, 2e-3, 1e-3, 5e-4]
DTS_STRAIN_F32 = [1e-2, 5e-3, 2e-3]  # f32 never meets the 1e-7 residual: every run goes to the cap
SCHEMES = ("gear5", "verlet")
# (a) also runs the event-aware step: Verlet split at each contact switch (integrator.events).
COLLIDE_SCHEMES = (*SCHEMES, "verlet-events")
PROBLEMS = ("collide", "orbit", "strain")
PHASES = 64
# Long enough that the integration, not the ~0.5 ms per advance() call, is the run time being compared
# (a two-grain step costs ~30 ns); the orbit's dt grid stops at ORBIT_DT_MIN for the same reason.
ORBIT_T = 1000.0
ORBIT_DT_MIN = 1e-4
ORBIT_T_QUICK = 1.0
RICHARDSON_MAX_STEPS = 20_000_000


# ------------------------------------------------------------------ exact orbit
def kepler_orbit(t: float, x0: np.ndarray, v0: np.ndarray, mu: float) -> tuple[np.ndarray, np.ndarray]:
    """Relative position and velocity of a bound two-body orbit after time t (f and g functions)."""
    r0 = float(np.linalg.norm(x0))
    v2 = float(v0 @ v0)
    a = 1.0 / (2.0 / r0 - v2 / mu)
    sigma0 = float(x0 @ v0) / math.sqrt(mu)
    n = math.sqrt(mu / a**3)
    # Kepler's equation in the change dE of the eccentric anomaly:
    # n t = dE + (sigma0 / sqrt(a)) (1 - cos dE) - (1 - r0 / a) sin dE
    c1 = sigma0 / math.sqrt(a)
    c2 = 1.0 - r0 / a
    M = n * t
    dE = M
    for _ in range(100):
        f = dE + c1 * (1 - math.cos(dE)) - c2 * math.sin(dE) - M
        fp = 1 + c1 * math.sin(dE) - c2 * math.cos(dE)
        step = f / fp
        dE -= step
        if abs(step) < 1e-16:
            break
    r = a + (r0 - a) * math.cos(dE) + sigma0 * math.sqrt(a) * math.sin(dE)
    ff = 1 - a / r0 * (1 - math.cos(dE))
    gg = t + math.sqrt(a**3 / mu) * (math.sin(dE) - dE)
    fdot = -math.sqrt(mu * a) / (r * r0) * math.sin(dE)
    gdot = 1 - a / r * (1 - math.cos(dE))
    return ff * x0 + gg * v0, fdot * x0 + gdot * v0


def orbit_exact(t: float) -> np.ndarray:
    """Positions (2, 2) of the two grains of problem (b) at time t."""
    x = np.array([1.5, 0.0])  # grain 1 - grain 0
    v = np.array([0.0, 1.1])
    mu = 1.0 * (1 / 1.0 + 1 / 1.0)  # k1 b b (1/m0 + 1/m1)
    r, _ = kepler_orbit(t, x, v, mu)
    return np.array([-r / 2, r / 2])


# ------------------------------------------------------------------ worker
def worker(precision: str, quick: bool, out_path: Path, problems: tuple[str, ...] = PROBLEMS) -> None:
    import taigran

    taigran.backend.init(precision=precision)
    from taigran.engine import Fire, SettleCriteria, Simulation, SystemSpec
    from taigran.model import A, Model, collision_analytic, contact_time
    from taigran.protocols import drive, strain_systems

    dts = DTS_QUICK if quick else DTS_FULL
    rows: list[dict] = []
    extra: dict = {"precision": precision, f"provenance_{precision}": provenance()}

    def log(msg):
        print(f"[{precision}] {msg}", flush=True)

    # (a) collision: the collide scene's systems (protocols.collide), timed after the kernel is compiled
    scene = taigran.load_scene("collide", {"backend.precision": precision})
    pr, model = scene.protocol, scene.model
    # The scene averages 8 onset phases; 8 leave an aliasing residual of the first-order onset error
    # (~5e-5 at dt = 1e-3), so the table averages 64 (the scene's 8 are every 8th of them).
    phases = 2 if quick else PHASES
    exact = collision_analytic(model.k_r, model.k_v, model.mass, model.mass)
    # quick: Gear-5 and the event-aware step, in float64 only
    schemes = COLLIDE_SCHEMES if not quick else (("gear5", "verlet-events") if precision == "f64" else ())
    for scheme in schemes if "collide" in problems else ():
        for dt in COLLIDE_DTS_QUICK if quick else dts:
            D, v = model.diameter, pr.speed
            gaps = pr.gap + np.arange(phases) / phases * v * dt
            specs = [
                SystemSpec(
                    np.array([[-(D + g) / 2, 0.0], [(D + g) / 2, 0.0]]),
                    np.array([A, A]),
                    model,
                    velocities=np.array([[v / 2, 0.0], [-v / 2, 0.0]]),
                )
                for g in gaps
            ]
            steps = int(math.ceil((gaps.max() / v + 1.5 * exact.contact_time + 0.05 * D / v) / dt))
            t0 = time.perf_counter()
            events = scheme == "verlet-events"
            sim = Simulation(specs, dt=dt, scheme="verlet" if events else scheme, events=events)
            sim.advance(0)  # compile / load the step kernel before the clock starts
            setup = time.perf_counter() - t0
            t0 = time.perf_counter()
            sim.advance(steps)
            wall = time.perf_counter() - t0
            x, vel = sim.positions(), sim.velocities()
            sep = x[:, 1, 0] - x[:, 0, 0] - D
            v_out = vel[:, 1, 0] - vel[:, 0, 0]
            e_each = v_out / v
            tc_each = (steps * dt - sep / v_out) - gaps / v
            e, tc = float(e_each.mean()), float(tc_each.mean())
            scene8 = slice(None, None, max(1, phases // pr.phases))  # the scene's own 8 phases
            e8 = float(e_each[scene8].mean())
            rows.append(
                {
                    "problem": "collide",
                    "scheme": scheme,
                    "precision": precision,
                    "dt": dt,
                    "error": abs(e - exact.restitution),
                    "error_signed": e - exact.restitution,
                    "error_worst_phase": float(np.max(np.abs(e_each - exact.restitution))),
                    "error_rms_phase": float(np.sqrt(np.mean((e_each - exact.restitution) ** 2))),
                    "error_8_phases": abs(e8 - exact.restitution),
                    "error_contact_time": abs(tc / exact.contact_time - 1),
                    "error_contact_time_worst_phase": float(np.max(np.abs(tc_each / exact.contact_time - 1))),
                    "wall_s": wall,
                    "setup_s": setup,
                    "steps": steps,
                    "systems": phases,
                }
            )
            log(
                f"collide {scheme} dt={dt:g}: e err {rows[-1]['error']:.2e} (worst phase "
                f"{rows[-1]['error_worst_phase']:.2e}), t_c rel err {rows[-1]['error_contact_time']:.2e}, "
                f"{wall:.3g} s"
            )
            if dt == 1e-3 and not quick:
                # the same numbers as the collide scene itself
                rec = taigran.run_scene(
                    "collide",
                    {
                        "integrator.scheme": "verlet" if events else scheme,
                        "integrator.events": events,
                        "integrator.dt": dt,
                        "backend.precision": precision,
                    },
                    write=False,
                )
                extra.setdefault("collide_scene_check", {})[f"{scheme}:{precision}"] = {
                    "scene_e": rec.result.restitution,
                    "here_e_8_phases": e8,
                    "scene_tc": rec.result.contact_time,
                    "here_tc": tc,
                }

    # (b) binding-only orbit
    T = ORBIT_T_QUICK if quick else ORBIT_T
    extra["orbit_T"] = T
    model = Model(k1=1.0, k2=0.0, k_v=0.0)
    x0 = np.array([[-0.75, 0.0], [0.75, 0.0]])
    v0 = np.array([[0.0, -0.55], [0.0, 0.55]])
    spec = SystemSpec(x0, np.array([A, A]), model, velocities=v0)
    exact = orbit_exact(T)
    orbit_dts = dts if quick else DTS_ORBIT_EXTRA + [dt for dt in dts if dt >= ORBIT_DT_MIN]
    orbit_schemes = SCHEMES
    if quick:  # float64: Verlet at both dt (its order); float32: Gear-5 at one dt (the precision runs)
        orbit_schemes = ("verlet",) if precision == "f64" else ("gear5",)
        orbit_dts = orbit_dts if precision == "f64" else orbit_dts[:1]
    for scheme in orbit_schemes if "orbit" in problems else ():
        for dt in orbit_dts:
            steps = int(round(T / dt))
            t0 = time.perf_counter()
            # never in contact (no dt check); no energy guard: its per-call diagnostics are not integration
            sim = Simulation([spec], dt=dt, scheme=scheme, dt_check="off", energy_guard=None)
            sim.advance(0)
            setup = time.perf_counter() - t0
            t0 = time.perf_counter()
            sim.advance(steps)
            wall = time.perf_counter() - t0
            x = sim.positions()[0]
            if quick:  # the next dt's engine takes this one's fields and the kernels compiled for them
                del sim  # (engine.state.acquire_state); a full run keeps timing each engine's own set-up
            rows.append(
                {
                    "problem": "orbit",
                    "scheme": scheme,
                    "precision": precision,
                    "dt": dt,
                    "error": float(np.abs(x - exact).max()),
                    "positions": x.tolist(),
                    "wall_s": wall,
                    "setup_s": setup,
                    "steps": steps,
                    "systems": 1,
                }
            )
            log(f"orbit {scheme} dt={dt:g}: |x - exact| {rows[-1]['error']:.2e}, {wall:.3f} s")
    if precision == "f64" and not quick and "orbit" in problems:
        # dt/16 references for a Richardson-style estimate: one batch per scheme (not timed)
        ref_dts = [dt for dt in orbit_dts if T / (dt / 16) <= RICHARDSON_MAX_STEPS]
        for scheme in SCHEMES:
            fine = [dt / 16 for dt in ref_dts]
            sim = Simulation([spec] * len(fine), dt=fine, scheme=scheme, dt_check="off")
            sim.set_step_cap([int(round(T / f)) for f in fine])
            while sim.running.any():
                sim.advance(10**6)
            xs = sim.positions()
            extra.setdefault("orbit_richardson", {})[scheme] = {str(dt): xs[k].tolist() for k, dt in enumerate(ref_dts)}

    # (c) strain: settled F and Y1 against FIRE
    sdts = DTS_STRAIN_F32 if precision == "f32" else DTS_STRAIN_FULL
    sdts = [1e-2] if quick else sdts
    scene = taigran.load_scene("strain", {"backend.precision": precision})
    proto = scene.protocol
    lattice, specs = strain_systems(scene)
    L = np.array([lattice.L0 * (1 + s.label["strain"]) for s in specs])
    A0 = 2.5 * scene.model.diameter**2
    if precision == "f64" and "strain" in problems:
        sim = Simulation(specs, dt=1e-3)
        fire = Fire(sim, dt_start=1e-2, dt_max=contact_time(scene.model) / 10)
        t0 = time.perf_counter()
        fire.run(max_iter=10**6, force_tol=1e-12)
        d = sim.diagnostics()
        F = (d.f_left - d.f_right) / 2
        fit = taigran.fit_modulus(L, F, lattice.L0, A0)
        extra["strain_reference"] = {
            "F": F.tolist(),
            "L": L.tolist(),
            "Y1": fit.Y1,
            "residual_max": float(d.residual.max()),
            "converged": bool(fire.converged.all()),
            "iterations_max": int(fire.iterations.max()),
            "wall_s": time.perf_counter() - t0,
        }
        log(f"strain FIRE reference: Y1 {fit.Y1:.10g}, residual {d.residual.max():.1e}")
        if quick:  # the Gear-5 run below takes this engine's fields and kernels once it is gone
            del fire, sim  # (engine.state.acquire_state); a full run keeps timing each engine's own set-up
    t_cap = 20.0 if quick else (2000.0 if precision == "f32" else proto.t_final)
    crit = SettleCriteria(proto.force_tol, proto.kinetic_tol, proto.check_every)
    for scheme in SCHEMES if "strain" in problems else ():
        for dt in sdts:
            if quick and (scheme == "verlet" or precision == "f32"):
                continue
            t0 = time.perf_counter()
            sim = Simulation(specs, dt=dt, scheme=scheme)
            sim.advance(0)
            setup = time.perf_counter() - t0
            t0 = time.perf_counter()
            drive(sim, int(math.ceil(t_cap / dt)), crit, chunk=proto.chunk_steps)
            wall = time.perf_counter() - t0
            d = sim.diagnostics()
            F = (d.f_left - d.f_right) / 2
            fit = taigran.fit_modulus(L, F, lattice.L0, A0)
            rows.append(
                {
                    "problem": "strain",
                    "scheme": scheme,
                    "precision": precision,
                    "dt": dt,
                    "F": F.tolist(),
                    "Y1": fit.Y1,
                    "wall_s": wall,
                    "setup_s": setup,
                    "steps": int(d.steps.max()),
                    "system_steps": int(d.steps.sum()),
                    "systems": len(specs),
                    "settled": int(sum(s == "settled" for s in d.status)),
                    "t_cap": t_cap,
                    "residual_max": float(d.residual.max()),
                }
            )
            log(f"strain {scheme} dt={dt:g}: Y1 {fit.Y1}, {rows[-1]['settled']}/{len(specs)} settled, {wall:.2f} s")
    out_path.write_text(json.dumps({"rows": rows, "extra": extra}, indent=1))


# ------------------------------------------------------------------ analysis
def finish(results: list[dict], quick: bool) -> tuple[list[dict], dict]:
    """Errors for (b) Richardson and (c), steps/s, and the measured orders."""
    extra = {}
    for r in results:
        for k, v in r["extra"].items():
            if k == "precision":
                continue
            if isinstance(v, dict) and isinstance(extra.get(k), dict):
                extra[k] = {**extra[k], **v}
            else:
                extra[k] = v
    rows = [row for r in results for row in r["rows"]]
    ref = extra.get("strain_reference")
    rich = extra.get("orbit_richardson", {})
    for row in rows:
        if row["problem"] == "strain":
            F = np.array(row["F"])
            Fr = np.array(ref["F"])
            row["error"] = float(np.abs(F - Fr).max() / np.abs(Fr).max())
            row["error_Y1"] = abs(row["Y1"] / ref["Y1"] - 1) if row["Y1"] is not None else float("nan")
            row["system_steps_per_s"] = row["system_steps"] / row["wall_s"]
        if row["problem"] == "orbit":
            est = rich.get(row["scheme"], {}).get(str(row["dt"]))
            if est is not None:
                row["error_richardson"] = float(np.abs(np.array(row["positions"]) - np.array(est)).max())
        row["steps_per_s"] = row["steps"] / row["wall_s"] if row["wall_s"] > 0 else float("nan")
    orders = {}
    for problem, key in (
        ("collide", "error"),
        ("collide", "error_rms_phase"),
        ("collide", "error_worst_phase"),
        ("collide", "error_contact_time"),
        ("orbit", "error"),
        ("strain", "error"),
    ):
        for scheme in COLLIDE_SCHEMES if problem == "collide" else SCHEMES:
            for prec in ("f64", "f32"):
                pts = sorted(
                    [
                        (r["dt"], r[key])
                        for r in rows
                        if r["problem"] == problem
                        and r["scheme"] == scheme
                        and r["precision"] == prec
                        and key in r
                        and r[key] > 0
                    ],
                    reverse=True,
                )
                if len(pts) < 2:
                    continue
                orders[f"{problem}:{key}:{scheme}:{prec}"] = measured_order(pts)
    return rows, {"orders": orders, **extra}


def measured_order(pts: list[tuple[float, float]]) -> dict:
    """Least-squares slope of log(error) on log(dt) over the asymptotic range.

    The range starts at the largest dt and ends before the error stops falling (round-off floor):
    points are kept while each step down in dt lowers the error by at least a third of what the
    local order from the first pair predicts, and at most down to the smallest error seen x 3.
    """
    dts = np.array([p[0] for p in pts])
    errs = np.array([p[1] for p in pts])
    floor = errs.min()
    keep = [0]
    for k in range(1, len(pts)):
        if errs[k] < errs[keep[-1]] * (dts[k] / dts[keep[-1]]) ** 0.5 and errs[k] > 3 * floor:
            keep.append(k)
        else:
            break
    local = [float(np.log(errs[k + 1] / errs[k]) / np.log(dts[k + 1] / dts[k])) for k in range(len(pts) - 1)]
    if len(keep) >= 2:
        slope = float(np.polyfit(np.log(dts[keep]), np.log(errs[keep]), 1)[0])
    else:
        slope = float("nan")
    return {
        "order": slope,
        "fit_dt": [float(dts[keep[0]]), float(dts[keep[-1]])],
        "local": local,
        "floor": float(floor),
    }


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (wall, error) not beaten on both by another point, sorted by wall."""
    order = sorted(range(len(points)), key=lambda k: (points[k][0], points[k][1]))
    front, best = [], float("inf")
    for k in order:
        if points[k][1] < best:
            front.append(k)
            best = points[k][1]
    return front


def write_outputs(rows: list[dict], info: dict, out: Path, png: Path | None) -> str:
    out.mkdir(parents=True, exist_ok=True)
    cols = [
        "problem",
        "scheme",
        "precision",
        "dt",
        "error",
        "error_8_phases",
        "error_rms_phase",
        "error_worst_phase",
        "error_contact_time",
        "error_Y1",
        "error_richardson",
        "wall_s",
        "setup_s",
        "steps",
        "steps_per_s",
        "systems",
        "settled",
    ]
    write_rows_csv(out / "accuracy.csv", cols, rows)
    (out / "accuracy.json").write_text(json.dumps({"rows": rows, "info": info}, indent=1, default=str))
    front = {}
    for problem in ("collide", "orbit", "strain"):
        idx = [k for k, r in enumerate(rows) if r["problem"] == problem]
        pts = [(rows[k]["wall_s"], rows[k]["error"]) for k in idx]
        front[problem] = {idx[k] for k in pareto(pts)}
    md = []
    titles = {
        "collide": "(a) collision: |<e> - e_exact|, <e> over 64 onset phases (and over the scene's 8; the "
        "rms and worst single phase), and the contact time's relative error",
        "orbit": f"(b) binding-only orbit: max |x - x_Kepler| at t = {info.get('orbit_T', ORBIT_T):g}",
        "strain": "(c) settled strain F: max |F - F_FIRE| / max |F_FIRE| (and |Y1 / Y1_FIRE - 1|)",
    }
    for problem in ("collide", "orbit", "strain"):
        md.append(f"\n#### {titles[problem]}\n")
        if problem == "collide":
            md.append(
                "| scheme | prec | dt | error e (64) | 8 phases | rms phase | worst phase | t_c rel. error "
                "| wall (s) | steps/s | Pareto |"
            )
            md.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|:-:|")
        elif problem == "orbit":
            md.append("| scheme | prec | dt | error | Richardson estimate | wall (s) | steps/s | Pareto |")
            md.append("|---|---|---:|---:|---:|---:|---:|:-:|")
        else:
            md.append("| scheme | prec | dt | error F | error Y1 | settled | wall (s) | system-steps/s | Pareto |")
            md.append("|---|---|---:|---:|---:|---:|---:|---:|:-:|")
        for k, r in enumerate(rows):
            if r["problem"] != problem:
                continue
            star = "*" if k in front[problem] else ""
            head = f"| {r['scheme']} | {r['precision']} | {r['dt']:g} | {r['error']:.2e} |"
            if problem == "collide":
                md.append(
                    f"{head} {r.get('error_8_phases', float('nan')):.2e} | "
                    f"{r.get('error_rms_phase', float('nan')):.2e} | "
                    f"{r['error_worst_phase']:.2e} | {r['error_contact_time']:.2e} | "
                    f"{r['wall_s']:.3g} | {r['steps_per_s']:.3g} | {star} |"
                )
            elif problem == "orbit":
                rich = f"{r['error_richardson']:.2e}" if "error_richardson" in r else "-"
                md.append(f"{head} {rich} | {r['wall_s']:.3g} | {r['steps_per_s']:.3g} | {star} |")
            else:
                md.append(
                    f"{head} {r['error_Y1']:.2e} | {r['settled']}/{r['systems']} | {r['wall_s']:.3g} | "
                    f"{r['system_steps_per_s']:.3g} | {star} |"
                )
    md.append("\n#### Measured orders (least-squares slope of log error on log dt over the asymptotic range)\n")
    md.append(
        "| problem | quantity | scheme | precision | order | dt range of the fit | local orders (large to small dt) |"
    )
    md.append("|---|---|---|---|---:|---|---|")
    for key, o in info["orders"].items():
        problem, qty, scheme, prec = key.split(":")
        loc = ", ".join(f"{x:.2f}" for x in o["local"])
        md.append(
            f"| {problem} | {qty} | {scheme} | {prec} | {o['order']:.2f} | {o['fit_dt'][0]:g} .. "
            f"{o['fit_dt'][1]:g} | {loc} |"
        )
    text = "\n".join(md) + "\n"
    (out / "accuracy.md").write_text(text)
    plot(rows, front, out / "accuracy.png")
    if png:
        plot(rows, front, png)
    return text


def plot(rows: list[dict], front: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), dpi=80)
    style = {
        ("gear5", "f64"): ("o", "C0"),
        ("verlet", "f64"): ("s", "C1"),
        ("gear5", "f32"): ("o", "C2"),
        ("verlet", "f32"): ("s", "C3"),
        ("verlet-events", "f64"): ("^", "C4"),
        ("verlet-events", "f32"): ("^", "C5"),
    }
    titles = {
        "collide": "(a) collision: |e error| (phase-averaged)",
        "orbit": "(b) orbit: max |x - exact|",
        "strain": "(c) strain: max |F - F_ref| / max F",
    }
    for ax, problem in zip(axes, ("collide", "orbit", "strain"), strict=True):
        for (scheme, prec), (mk, col) in style.items():
            pts = [
                (r["wall_s"], r["error"], r["dt"])
                for r in rows
                if r["problem"] == problem and r["scheme"] == scheme and r["precision"] == prec
            ]
            if not pts:
                continue
            w, e, d = zip(*pts, strict=True)
            ax.loglog(w, e, mk + "-", color=col, ms=4, lw=0.8, label=f"{scheme} {prec}")
            for wi, ei, di in pts:
                if di in (1e-1, 1e-2, 1e-3, 1e-4, 1e-5):
                    ax.annotate(f"{di:g}", (wi, ei), fontsize=6, xytext=(2, 2), textcoords="offset points")
        fr = sorted((rows[k]["wall_s"], rows[k]["error"]) for k in front[problem])
        if fr:
            ax.step(*zip(*fr, strict=True), where="post", color="k", lw=1.5, alpha=0.5, label="Pareto front")
        ax.set_title(titles[problem], fontsize=9)
        ax.set_xlabel("wall time of the integration (s)")
        ax.grid(True, which="both", alpha=0.25)
    axes[0].set_ylabel("error")
    axes[0].legend(fontsize=7)
    fig.suptitle("error against run time; labels are dt", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Run time against error for Gear-5 and Verlet, f64 and f32.")
    ap.add_argument("--quick", action="store_true", help="a few short runs (seconds, for CI; see DTS_QUICK)")
    ap.add_argument("--out", default=str(HERE / "out" / "accuracy"))
    ap.add_argument("--png", default=None, help="also write the plot here (e.g. benchmarks/accuracy.png)")
    ap.add_argument("--precisions", default="f64,f32")
    ap.add_argument("--worker", choices=["f64", "f32"], help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", help=argparse.SUPPRESS)
    ap.add_argument(
        "--problems",
        default=",".join(PROBLEMS),
        help="which of collide,orbit,strain to run; the others are taken from the last run's worker files "
        "in --out (to redo one problem without the rest)",
    )
    args = ap.parse_args(argv)
    if args.worker:
        worker(args.worker, args.quick, Path(args.worker_out), tuple(args.problems.split(",")))
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    procs, paths, previous = [], [], []
    chosen = set(args.problems.split(","))
    for prec in args.precisions.split(","):
        path = out / f"worker_{prec}.json"
        previous.append(json.loads(path.read_text()) if path.exists() and chosen != set(PROBLEMS) else None)
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", prec, "--worker-out", str(path)]
        cmd += ["--problems", args.problems]
        if args.quick:
            cmd.append("--quick")
        proc = subprocess.Popen(cmd, cwd=ROOT, env=dict(os.environ))
        if not args.quick:  # full runs one at a time, so that their timings do not share the cores
            if proc.wait() != 0:
                raise SystemExit(f"accuracy worker {prec} failed")
        procs.append(proc)
        paths.append(path)
    for proc in procs:
        if proc.wait() != 0:
            raise SystemExit("an accuracy worker failed")
    results = []
    for path, prev in zip(paths, previous, strict=True):
        res = json.loads(path.read_text())
        if prev is not None:  # keep the earlier run's rows and references for the problems not rerun
            res["rows"] = [r for r in prev["rows"] if r["problem"] not in chosen] + res["rows"]
            for key, value in prev["extra"].items():
                res["extra"].setdefault(key, value)
            path.write_text(json.dumps(res, indent=1))
        results.append(res)
    rows, info = finish(results, args.quick)
    text = write_outputs(rows, info, out, Path(args.png) if args.png else None)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
