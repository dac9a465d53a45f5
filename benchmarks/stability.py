"""Stress test: a map of dt x k_r (k_v = 0 and the paper's 0.5) for Gear-5 and Verlet.

Every case runs to the same time T = 50 (the paper's run length) and is classified from the raw engine
(``energy_guard=None``):

* **diverged**: the engine stopped the system (a position became non-finite, or an overlap exceeded
  half the contact distance);
* **silently wrong**: every number stayed finite, but the total energy grew by more than
  ``--growth`` (default 5 %) of the system's dynamic energy E_dyn = initial kinetic energy + initial
  contact energy (nothing does work on these systems, so the energy can only stay (k_v = 0) or fall);
* **stable**: neither.

Then the same cases run again with the engine's default energy guard (0.05 of |KE| + |PE|) to report
what the guard catches. The axis is omega dt with omega = sqrt(2 k_r / m), the pair's contact frequency
(m_eff = m / 2); the theoretical bound of each scheme (the largest omega h at which its amplification
matrix for the damped linear oscillator has spectral radius <= 1) is overlaid.

Problems (each a batch of every case, with one dt and one k_r per system):

* ``pair``: two A grains held in permanent contact by a binding k1 = k_r / 50 (equilibrium overlap
  about 2 % of D at every k_r), oscillating with half that amplitude: the pair's own frequency;
* ``strip``: the paper's 15-grain strip (config 000 10 100 10 000 00, strain -3e-4, ends held in x,
  random velocities of 0.01 added), whose fastest mode omega_max is faster than the pair's.

    python benchmarks/stability.py            # full map, writes benchmarks/out/stability/
    python benchmarks/stability.py --quick    # a few cases (CI)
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
sys.path.insert(0, str(HERE))

from _common import CONFIG, held_ends, provenance, strip_spec, write_rows_csv  # noqa: E402

import taigran  # noqa: E402
from taigran.engine import ENERGY, HOLD_X, NONFINITE, OVERLAP, Simulation, SystemSpec  # noqa: E402  # noqa: E402
from taigran.errors import SimulationDiverged  # noqa: E402
from taigran.integrators import gear5 as gear5_mod  # noqa: E402
from taigran.lattice import Lattice  # noqa: E402
from taigran.model import A, Model  # noqa: E402

REASONS = {NONFINITE: "non-finite", OVERLAP: "overlap", ENERGY: "energy"}
SCHEMES = ("gear5", "verlet")


# ------------------------------------------------------------------ theory
def amplification(scheme: str, wh: float, zeta: float) -> np.ndarray:
    """The one-step matrix of a scheme on x'' = -w^2 x - 2 zeta w x' (scaled state, h = 1).

    Built by applying the scheme's step, exactly as taigran writes it, to unit vectors.
    """
    w = wh  # with h = 1, omega h = w
    c = 2 * zeta * w

    def accel(x, v):
        return -w * w * x - c * v

    if scheme == "verlet":  # r0 = x, r1 = v h, r2 = a h^2 / 2

        def step(r):
            r0, r1, r2 = r
            r0 = r0 + r1 + r2
            r1 = r1 + r2  # half-step velocity x h
            a2 = 0.5 * accel(r0, r1)
            return np.array([r0, r1 + a2, a2])

        n = 3
    else:
        P = gear5_mod.pascal_matrix()
        cc = np.array(gear5_mod.corrector(zeta > 0))

        def step(r):
            rp = P @ r
            delta = 0.5 * accel(rp[0], rp[1]) - rp[2]
            return rp + cc * delta

        n = 6
    return np.column_stack([step(e) for e in np.eye(n)])


def spectral_radius(scheme: str, wh: float, zeta: float) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(amplification(scheme, wh, zeta)))))


def pair_zeta(k_r: float, k_v: float, mass: float = 1.0) -> float:
    """Damping ratio of the contact: k_v / (2 sqrt(k_r m_eff)), m_eff = m / 2."""
    return k_v / (2.0 * math.sqrt(k_r * mass / 2.0))


def hard_bound(scheme: str, zeta: float, tol: float) -> float:
    """Smallest omega h at which the spectral radius exceeds 1 + tol (growth per step)."""
    grid = np.geomspace(1e-3, 4.0, 3000)
    prev = grid[0]
    for wh in grid:
        if spectral_radius(scheme, wh, zeta) > 1 + tol:
            lo, hi = prev, wh
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if spectral_radius(scheme, mid, zeta) > 1 + tol else (mid, hi)
            return lo
        prev = wh
    return float("inf")


_WH = np.geomspace(0.01, 4.0, 600)


def predicted_boundary(scheme: str, k_r: float, k_v: float, T: float, growth_tol: float, scale: float = 1.0) -> float:
    """omega_pair dt at which the linear theory predicts energy growth rho^(2 n) - 1 > growth_tol by time T.

    ``scale`` = omega_mode / omega_pair for a mode faster than the pair's (the strip's fastest).
    """
    omega = math.sqrt(2 * k_r)
    zeta = pair_zeta(k_r, k_v)
    for wh in _WH:
        n = T * omega / wh
        rho = spectral_radius(scheme, min(scale * wh, 50.0), zeta)
        if rho > 1 and 2 * n * math.log(rho) > math.log1p(growth_tol):
            return float(wh)
    return float("inf")


def strip_omega_max(spec: SystemSpec, k_r: float) -> float:
    """Fastest mode of the strip's contact network (touching pairs as springs k_r), free coordinates."""
    x = np.asarray(spec.positions)
    n = len(x)
    K = np.zeros((2 * n, 2 * n))
    for i in range(n):
        for j in range(i + 1, n):
            d = x[i] - x[j]
            r = np.linalg.norm(d)
            if r < spec.model.diameter * (1 + 1e-6):
                u = d / r
                k = k_r * np.outer(u, u)
                for a, b, s in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
                    K[2 * a : 2 * a + 2, 2 * b : 2 * b + 2] += s * k
    free = np.ones(2 * n, bool)
    hold = np.zeros(n, int) if spec.hold is None else np.asarray(spec.hold)
    free[2 * np.flatnonzero(hold == HOLD_X)] = False
    Kf = K[np.ix_(free, free)] / spec.model.mass
    return float(math.sqrt(np.linalg.eigvalsh(Kf).max()))


# ------------------------------------------------------------------ cases
def pair_case(k_r: float, k_v: float) -> SystemSpec:
    k1 = k_r / 50.0
    model = Model(k1=k1, k2=0.0, k_v=k_v, k_r=k_r)
    # equilibrium overlap: k_r d = k1 / (1 - d)^2
    d = k1 / k_r
    for _ in range(50):
        d = k1 / (k_r * (1 - d) ** 2)
    omega = math.sqrt(2 * k_r / model.mass)
    v = 0.5 * d * omega  # relative speed for an amplitude of half the equilibrium overlap
    x = np.array([[-(1 - d) / 2, 0.0], [(1 - d) / 2, 0.0]])
    return SystemSpec(x, np.array([A, A]), model, velocities=np.array([[-v / 2, 0.0], [v / 2, 0.0]]))


def strip_case(k_r: float, k_v: float, seed: int = 7) -> SystemSpec:
    lat = Lattice()
    hold, _ = held_ends(lat)
    rng = np.random.default_rng(seed)
    v = rng.normal(0.0, 0.01, (lat.n, 2))
    v[hold == HOLD_X, 0] = 0.0
    return strip_spec(CONFIG, -3e-4, Model(k_r=k_r, k_v=k_v), lattice=lat, velocities=v)


def dynamic_energy(spec: SystemSpec) -> float:
    """Initial kinetic energy + initial contact energy (the binding's -k/r offset excluded)."""
    m = spec.model
    v = np.zeros_like(spec.positions) if spec.velocities is None else np.asarray(spec.velocities)
    ke = 0.5 * m.mass * float((v * v).sum())
    x = np.asarray(spec.positions)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    xi = np.triu(np.maximum(m.diameter - d, 0.0), 1)
    return ke + 0.5 * m.k_r * float((xi * xi).sum())


def run_map(problem: str, scheme: str, k_rs, k_vs, whs, T: float, guard, growth_tol: float, log) -> list[dict]:
    make = pair_case if problem == "pair" else strip_case
    cases, specs, dts = [], [], []
    for k_r in k_rs:
        omega = math.sqrt(2 * k_r / 1.0)
        for k_v in k_vs:
            for wh in whs:
                spec = make(k_r, k_v)
                cases.append(
                    {
                        "problem": problem,
                        "scheme": scheme,
                        "k_r": k_r,
                        "k_v": k_v,
                        "omega_dt": wh,
                        "dt": wh / omega,
                        "steps": int(math.ceil(T / (wh / omega))),
                    }
                )
                specs.append(spec)
                dts.append(wh / omega)
    t0 = time.perf_counter()
    sim = Simulation(specs, dt=dts, scheme=scheme, energy_guard=guard, dt_check="off")  # the map probes past it
    d0 = sim.diagnostics()
    e0 = d0.energy
    e_dyn = np.array([dynamic_energy(s) for s in specs])
    caps = np.array([c["steps"] for c in cases])
    sim.set_step_cap(caps)
    chunk = max(10, int(caps.max() // 2000))
    samples, steps_at = [], []
    while sim.running.any():
        sim.advance(chunk, raise_on_diverge=False)
        d = sim.diagnostics()
        samples.append(d.energy.copy())
        steps_at.append(d.steps.copy())
    wall = time.perf_counter() - t0
    E = np.array(samples)  # (chunks, B)
    S = np.array(steps_at)
    d = sim.diagnostics()
    reason = sim.st.fail_reason.to_numpy()
    fail_step = sim.st.fail_step.to_numpy()
    x = sim.positions()
    message = None
    try:
        sim.raise_if_diverged()
    except SimulationDiverged as exc:
        message = str(exc)
    for k, c in enumerate(cases):
        status = d.status[k]
        # this system's samples: up to the chunk in which it stopped (later chunks repeat its state)
        n_k = int(np.searchsorted(S[:, k], S[-1, k]) + 1)
        e_k = E[:n_k, k]
        ok = np.isfinite(e_k)
        rel = (e_k[ok] - e0[k]) / e_dyn[k]
        q = max(1, n_k // 4)
        growth = float(rel.max()) if rel.size else float("nan")
        secular = float(np.mean(rel[-q:]) - np.mean(rel[:q])) if rel.size >= 8 else float("nan")
        finite = bool(np.isfinite(x[k]).all()) and bool(np.isfinite(d.energy[k]))
        c.update(
            status=status,
            finite=finite,
            growth=growth,
            secular_growth=secular,
            samples=n_k,
            reason=REASONS.get(int(reason[k]), "") if status == "diverged" else "",
            fail_step=int(fail_step[k]) if status == "diverged" else None,
            energy_growth_final=float((d.energy[k] - e0[k]) / e_dyn[k]) if finite else float("nan"),
        )
        if status == "diverged":
            c["class"] = "diverged"
        elif not finite:
            c["class"] = "non-finite, not flagged"  # must never happen
        elif growth > growth_tol:
            c["class"] = "silently wrong"
            # growing: the energy's late mean is above its early mean; bounded: a large but steady error
            c["kind"] = "growing" if not (secular <= 0.5 * growth_tol) else "bounded"
        else:
            c["class"] = "stable"
    log(
        f"{problem:5s} {scheme:6s} guard={guard!s:5s}: {len(cases)} cases, {wall:.1f} s; "
        + ", ".join(
            f"{cl} {sum(c['class'] == cl for c in cases)}"
            for cl in ("stable", "silently wrong", "diverged", "non-finite, not flagged")
        )
    )
    if message:
        cases[0]["_message"] = message
    return cases


def limits(cases: list[dict]) -> dict:
    """The largest omega dt up to which every case is stable, and the first that is not.

    Over all k_r and k_v together ("all"), and for each (k_r, k_v).
    """

    def lim(cs):
        whs = sorted({c["omega_dt"] for c in cs})
        last_ok = first_bad = first_div = None
        for wh in whs:
            at = [c for c in cs if c["omega_dt"] == wh]
            if first_bad is None:
                if all(c["class"] == "stable" for c in at):
                    last_ok = wh
                else:
                    first_bad = wh
            if first_div is None and any(c["class"] == "diverged" for c in at):
                first_div = wh
        return {"last_stable": last_ok, "first_unstable": first_bad, "first_diverged": first_div}

    out = {"all": lim(cases)}
    for k_r in sorted({c["k_r"] for c in cases}):
        for k_v in sorted({c["k_v"] for c in cases}):
            out[f"{k_r:g}/{k_v:g}"] = lim([c for c in cases if c["k_r"] == k_r and c["k_v"] == k_v])
    return out


# ------------------------------------------------------------------ report
def label(c: dict) -> str:
    return f"silently wrong, {c['kind']}" if c["class"] == "silently wrong" else c["class"]


def plot(all_cases: list[dict], T: float, growth_tol: float, omega_ratio: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    problems = [p for p in ("pair", "strip") if any(c["problem"] == p for c in all_cases)]
    k_vs = sorted({c["k_v"] for c in all_cases})
    k_rs = sorted({c["k_r"] for c in all_cases})
    kr_line = np.geomspace(min(k_rs) / 1.5, max(k_rs) * 1.5, 25)
    fig, axes = plt.subplots(len(problems), 2, figsize=(11, 3.6 * len(problems) + 1.2), dpi=80, squeeze=False)
    marks = {
        "stable": ("o", "tab:green"),
        "silently wrong, growing": ("^", "tab:orange"),
        "silently wrong, bounded": ("v", "tab:olive"),
        "diverged": ("x", "tab:red"),
        "non-finite, not flagged": ("*", "k"),
    }
    for row, problem in enumerate(problems):
        for col, scheme in enumerate(SCHEMES):
            ax = axes[row][col]
            cs = [c for c in all_cases if c["problem"] == problem and c["scheme"] == scheme and c["guard"] is None]
            for kv_i, k_v in enumerate(k_vs):
                for cl, (mk, colr) in marks.items():
                    sel = [c for c in cs if label(c) == cl and c["k_v"] == k_v]
                    if not sel:
                        continue
                    y = [c["k_r"] * (1.15 if kv_i else 1 / 1.15) for c in sel]
                    kw = {"marker": mk, "s": 16, "label": f"{cl}, k_v={k_v:g}"}
                    if mk in ("o", "^", "v") and kv_i == 0:
                        kw.update(facecolors="none", edgecolors=colr)
                    else:
                        kw.update(color=colr)
                    ax.scatter([c["omega_dt"] for c in sel], y, **kw)
            scales = [(1.0, "k", "pair mode")]
            if problem == "strip":
                scales.append((omega_ratio, "tab:purple", f"fastest mode ({omega_ratio:.2f} omega)"))
            for scale, colr, what in scales:
                for k_v, ls in zip(k_vs, ("-", "--"), strict=False):
                    xs = [predicted_boundary(scheme, k, k_v, T, growth_tol, scale) for k in kr_line]
                    ax.plot(xs, kr_line, ls=ls, color=colr, lw=1, label=f"theory, {what}, k_v={k_v:g}")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlim(0.04, 5)
            ax.set_xlabel("omega dt,  omega = sqrt(2 k_r / m)  (the pair's contact frequency)")
            ax.set_ylabel("k_r  (k_v = 0 just below, 0.5 just above)")
            ax.set_title(
                f"{problem}, {scheme}: raw engine, T = {T:g}; theory: energy growth > {growth_tol:g} by T",
                fontsize=8,
            )
            ax.grid(True, which="both", alpha=0.2)
    seen = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    fig.legend(list(seen.values()), list(seen.keys()), loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.1 if len(problems) > 1 else 0.18, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Stability map: dt x k_r x k_v for Gear-5 and Verlet.")
    ap.add_argument("--quick", action="store_true", help="a few cases, short runs (seconds, for CI)")
    ap.add_argument("--out", default=str(HERE / "out" / "stability"))
    ap.add_argument("--png", default=None, help="also write the map here (e.g. benchmarks/stability.png)")
    ap.add_argument(
        "--growth",
        type=float,
        default=0.05,
        help="energy growth (fraction of the dynamic energy) that counts as silently wrong",
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    taigran.backend.ensure()

    def log(msg):
        print(msg, flush=True)

    if args.quick:
        k_rs, whs, T, problems = [50.0], [0.1, 0.6, 1.5, 2.5], 5.0, ("pair",)
    else:
        k_rs = [12.5, 50.0, 200.0, 800.0, 3200.0]
        whs = [float(f"{w:.3g}") for w in np.geomspace(0.05, 4.0, 25)]
        T, problems = 50.0, ("pair", "strip")
    k_vs = [0.0, 0.5]
    theory = {}
    for scheme in SCHEMES:
        theory[scheme] = {
            "rho_minus_1_undamped": {
                f"{w:g}": spectral_radius(scheme, w, 0.0) - 1
                for w in (0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 1.9, 2.1)
            },
            "hard_bound_undamped_1e-6": hard_bound(scheme, 0.0, 1e-6),
            "hard_bound_undamped_1e-3": hard_bound(scheme, 0.0, 1e-3),
            "hard_bound_paper_zeta_1e-9": hard_bound(scheme, pair_zeta(50.0, 0.5), 1e-9),
            "predicted": {
                f"{k_r:g}/{k_v:g}": predicted_boundary(scheme, k_r, k_v, T, args.growth) for k_r in k_rs for k_v in k_vs
            },
        }
        log(
            f"theory {scheme}: rho - 1 > 1e-6 per step above omega h = "
            f"{theory[scheme]['hard_bound_undamped_1e-6']:.4f} (undamped), > 1e-3 above "
            f"{theory[scheme]['hard_bound_undamped_1e-3']:.4f}; with the paper's damping rho <= 1 up to "
            f"{theory[scheme]['hard_bound_paper_zeta_1e-9']:.4f}"
        )
    omega_ratio = strip_omega_max(strip_case(50.0, 0.0), 50.0) / math.sqrt(2 * 50.0)
    log(f"strip: omega_max / omega_pair = {omega_ratio:.4f} (contact network of touching pairs)")
    all_cases, messages, lims = [], {}, {}
    for problem in problems:
        for scheme in SCHEMES:
            for guard in (None, 0.05):
                if args.quick and scheme == "gear5" and guard is not None:
                    continue  # quick: the guard run once (Verlet) is enough to exercise it
                cases = run_map(problem, scheme, k_rs, k_vs, whs, T, guard, args.growth, log)
                if "_message" in cases[0]:
                    messages[f"{problem}:{scheme}:guard={guard}"] = cases[0].pop("_message")
                for c in cases:
                    c["guard"] = guard
                all_cases += cases
                if guard is None:
                    lims[f"{problem}:{scheme}"] = limits(cases)
    caught = {}
    for problem in problems:
        for scheme in SCHEMES:
            sel = [c for c in all_cases if c["problem"] == problem and c["scheme"] == scheme]
            raw = {(c["k_r"], c["k_v"], c["omega_dt"]): c for c in sel if c["guard"] is None}
            grd = {(c["k_r"], c["k_v"], c["omega_dt"]): c for c in sel if c["guard"] is not None}
            sw = [k for k, c in raw.items() if c["class"] == "silently wrong"]
            caught[f"{problem}:{scheme}"] = {
                "stable_raw": sum(c["class"] == "stable" for c in raw.values()),
                "silently_wrong_raw": len(sw),
                "silently_wrong_growing": sum(raw[k].get("kind") == "growing" for k in sw),
                "diverged_raw": sum(c["class"] == "diverged" for c in raw.values()),
                "caught_by_guard": sum(grd.get(k, {}).get("status") == "diverged" for k in sw),
                "stable_raw_flagged_by_guard": sum(
                    grd.get(k, {}).get("status") == "diverged" for k, c in raw.items() if c["class"] == "stable"
                ),
                "guard_reasons": {
                    r: sum(c["reason"] == r for c in grd.values() if c["status"] == "diverged")
                    for r in REASONS.values()
                },
                "raw_reasons": {
                    r: sum(c["reason"] == r for c in raw.values() if c["status"] == "diverged")
                    for r in REASONS.values()
                },
            }
    not_flagged = [c for c in all_cases if c["class"] == "non-finite, not flagged"]
    result = {
        "provenance": provenance(),
        "theory": theory,
        "omega_ratio_strip": omega_ratio,
        "limits": lims,
        "guard": caught,
        "messages": messages,
        "non_finite_unflagged": len(not_flagged),
        "growth_tol": args.growth,
        "T": T,
        "k_rs": k_rs,
        "k_vs": k_vs,
        "omega_dts": whs,
        "cases": all_cases,
    }
    (out / "stability.json").write_text(json.dumps(result, indent=1, default=str))
    cols = [
        "problem",
        "scheme",
        "guard",
        "k_r",
        "k_v",
        "omega_dt",
        "dt",
        "steps",
        "class",
        "kind",
        "status",
        "reason",
        "fail_step",
        "growth",
        "secular_growth",
        "energy_growth_final",
        "samples",
    ]
    write_rows_csv(out / "stability.csv", cols, all_cases)
    md = markdown(result)
    (out / "stability.md").write_text(md)
    plot(all_cases, T, args.growth, omega_ratio, out / "stability.png")
    if args.png:
        plot(all_cases, T, args.growth, omega_ratio, Path(args.png))
    print(md)
    return 1 if not_flagged else 0


def markdown(res: dict) -> str:
    L = [
        "Linear theory (the scheme's step on the damped oscillator, as taigran writes it):\n",
        "| scheme | rho - 1 per step, undamped, at omega h = "
        + ", ".join(res["theory"]["gear5"]["rho_minus_1_undamped"])
        + " | rho - 1 > 1e-6 above | > 1e-3 above | "
        "paper's damping (zeta 0.05): rho <= 1 up to |",
        "|---|---|---:|---:|---:|",
    ]
    for s, t in res["theory"].items():
        vals = ", ".join(f"{v:.1e}" for v in t["rho_minus_1_undamped"].values())
        L.append(
            f"| {s} | {vals} | {t['hard_bound_undamped_1e-6']:.3f} | {t['hard_bound_undamped_1e-3']:.3f} | "
            f"{t['hard_bound_paper_zeta_1e-9']:.3f} |"
        )
    L.append(
        f"\nStrip: omega_max / omega_pair = {res['omega_ratio_strip']:.3f} (the fastest mode of its network "
        "of touching contacts).\n"
    )
    L.append(
        f"Measured (raw engine, T = {res['T']:g}): the largest omega dt up to which every case is stable, "
        "the "
        "first omega dt with a case that is not, the first with a diverged case; and the linear theory's "
        f"prediction of where the energy grows by {res['growth_tol']:g} by T (pair mode):\n"
    )
    L.append("| problem | scheme | k_r / k_v | last stable | first not stable | first diverged | theory |")
    L.append("|---|---|---|---:|---:|---:|---:|")
    for key, lim in res["limits"].items():
        p, s = key.split(":")
        for sub, v in lim.items():
            th = "" if sub == "all" else f"{res['theory'][s]['predicted'].get(sub, float('nan')):.3g}"
            L.append(
                f"| {p} | {s} | {sub} | {v['last_stable']} | {v['first_unstable']} | {v['first_diverged']} | {th} |"
            )
    L.append(
        f"\nClasses (raw engine, energy_guard=None; silently wrong = energy grew by more than "
        f"{res['growth_tol']:g} of the dynamic energy while every number stayed finite), and the same cases "
        "with the engine's default energy guard (0.05 of |KE| + |PE|):\n"
    )
    L.append(
        "| problem | scheme | stable | silently wrong (of which growing) | diverged (engine: reasons) | "
        "silently wrong caught by the guard | stable but flagged by the guard | guard run: reasons |"
    )
    L.append("|---|---|---:|---:|---|---:|---:|---|")
    for key, g in res["guard"].items():
        p, s = key.split(":")
        rr = ", ".join(f"{k} {v}" for k, v in g["raw_reasons"].items() if v)
        gr = ", ".join(f"{k} {v}" for k, v in g["guard_reasons"].items() if v)
        L.append(
            f"| {p} | {s} | {g['stable_raw']} | {g['silently_wrong_raw']} ({g['silently_wrong_growing']}) | "
            f"{g['diverged_raw']} ({rr}) | "
            f"{g['caught_by_guard']} of {g['silently_wrong_raw']} | {g['stable_raw_flagged_by_guard']} | "
            f"{gr} |"
        )
    L.append(f"\nNon-finite results the engine did not flag: {res['non_finite_unflagged']}.")
    for k, m in res["messages"].items():
        L.append(f"\nFirst engine message ({k}): `{m}`")
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    sys.exit(main())
