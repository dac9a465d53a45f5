"""The reproduction's verdict: every reading of the paper in a declared space, scored against Table 1.

A *reading* is one answer to each question the paper leaves open (docs/MODEL.md): where the strains are
measured from and which of them are fitted (the window), how the strip is brought to its F (settled, or the
paper's t = 0..50 with F at t = 50 or averaged over t = 40..50), which force on the ends goes into Eq. 15,
Eq. 12's factor, and whether E-E pairs bind. The choices that change a simulation are the points of one
sweep (sweeps/readings.toml, run by :func:`run_space`); the others are read from those runs. Each reading
gives six Y1 values, one per row of Table 1, scored by :func:`score` against the paper's; a perturbed start
(1e-9 D) and the other Eq. 12 factor say whether a reading's ranking is more than noise.

The look-elsewhere test (:func:`look_elsewhere`): for each of the 720 orderings of Table 1's six values,
the best rank correlation any reading of the space reaches with that ordering; the fraction of orderings
matched at least as well as the paper's own is the p-value of "the model reproduces the paper's ranking".
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import analysis, io
from .errors import InputError
from .lattice import Lattice, concentration, parse_config
from .paper import TABLE1_Y1
from .sweep import backends
from .sweep.driver import run_sweep
from .sweep.points import SweepSpec, read_sweep_file, shipped_sweep
from .sweep.tasks import check_worker_cache

SWEEP = "readings"  # the shipped sweep file (sweeps/readings.toml) of the simulations
CONFIGS = tuple(TABLE1_Y1)
PAPER = np.array([TABLE1_Y1[c] for c in CONFIGS])
WINDOW_SIZES = (2, 3, 4)  # a window: this many consecutive strains of the sweep's list
FORCES = ("tension", "right end", "left end", "both summed", "binding only")
SAMPLES = ("settled", "t = 50", "mean t = 40..50")
EQ12 = {1.0: "dt^2/(2m)", 0.5: "dt^2/m"}  # model.mass -> Eq. 12's factor (dt^2/m is dt^2/(2m) at half the mass)
SIGNIFICANT = 2  # the rounding under which values tie (Spearman on rounded values): 1-10 % of a value by its decade


@dataclass(frozen=True)
class Reading:
    """One reading of the paper: the simulation it reads (origin, k_EE, eq12) and how (sample, force, window)."""

    origin: str  # "lattice" | "rest"
    k_EE: str  # "k1" | "0"
    eq12: str  # "dt^2/(2m)" | "dt^2/m" (the settled state does not depend on it: settled readings use the first)
    sample: str  # one of SAMPLES
    force: str  # one of FORCES
    start: int  # the window's first strain (an index into the sweep's strains)
    size: int  # how many consecutive strains it fits

    def window(self, strains: list[float]) -> tuple[float, float]:
        return strains[self.start], strains[self.start + self.size - 1]

    def name(self, strains: list[float]) -> str:
        lo, hi = self.window(strains)
        eq12 = "" if self.sample == "settled" else f", Eq. 12 {self.eq12}"
        return (f"{self.origin} e = {lo:g}..{hi:g} ({self.size} points), {self.sample}, F = {self.force}, "
                f"k_EE = {self.k_EE}{eq12}")  # fmt: skip


def reading_space(n_strains: int) -> list[Reading]:
    """Every reading the space declares over a sweep of ``n_strains`` strains. Eq. 12's factor only changes
    a run in time (settled readings take dt^2/(2m)); no time average of the binding alone was sampled."""
    out = []
    for origin, k_ee, sample, force in itertools.product(("lattice", "rest"), ("k1", "0"), SAMPLES, FORCES):
        if sample == "mean t = 40..50" and force == "binding only":
            continue
        factors = [EQ12[1.0]] if sample == "settled" else list(EQ12.values())
        for eq12, size in itertools.product(factors, WINDOW_SIZES):
            out += [Reading(origin, k_ee, eq12, sample, force, s, size) for s in range(n_strains - size + 1)]
    return out


# ------------------------------------------------------------------ the runs
@dataclass
class Runs:
    """The sweep's results by simulation: (origin, k_EE, eq12, perturbed) -> {config: row of results.json}."""

    strains: list[float]
    L0: float
    A0: float
    rows: dict[tuple, dict[str, dict]] = field(default_factory=dict)
    wall_s: float = 0.0  # the simulations' own time, summed over the points
    cache: dict = field(default_factory=dict, repr=False)  # window_y1 by (key, config, sample, force, size)
    perturbation: float | None = None  # the perturbed start's protocol.perturb, in diameters (None: no such run)


def sim_key(scene: dict) -> tuple:
    """A run's resolved scene (results.json's) as the key of its simulation: (origin, k_EE, eq12, perturbed)."""
    model, proto = scene["model"], scene["protocol"]
    k_ee = model.get("k_EE")
    return (
        proto["strain_origin"],
        "k1" if k_ee is None or math.isclose(k_ee, model["k1"]) else "0" if k_ee == 0 else f"{k_ee:g}",
        EQ12.get(float(model["mass"]), f"mass {model['mass']:g}"),
        float(proto.get("perturb", 0.0)) > 0,
    )


def load_runs(root: Path) -> Runs:
    """Every point of the sweep in ``root`` (sweep.json and each point's results.json)."""
    definition = json.loads((root / "sweep.json").read_text())
    runs = None
    for point in definition["points"]:
        data = json.loads((root / point["id"] / "results.json").read_text())
        if runs is None:
            runs = Runs(list(data["strains"]), float(data["L0"]), float(data["A0"]))
        if list(data["strains"]) != runs.strains:
            raise InputError("sweep", str(root), "points that share one list of strains")
        runs.rows[sim_key(data["scene"])] = {r["config"]: r for r in data["rows"]}
        if float(data["scene"]["protocol"].get("perturb", 0.0)) > 0:
            runs.perturbation = float(data["scene"]["protocol"]["perturb"])
        runs.wall_s += float(data.get("wall_s") or 0.0)
    if runs is None:
        raise InputError("sweep", str(root), "a sweep with points")
    return runs


def forces(row: dict, sample: str, force: str) -> np.ndarray | None:
    """One row's F at each strain under a reading's sample and force; None where the runs hold none."""
    suffix = "" if sample == "settled" else "_paper"
    if sample == "mean t = 40..50":
        left, right = row.get("F_left_mean_paper"), row.get("F_right_mean_paper")
    else:
        left, right = row.get("F_left" + suffix), row.get("F_right" + suffix)
    if force == "binding only":
        b = row.get("F_binding" + suffix) if sample != "mean t = 40..50" else None
        return None if b is None else np.asarray(b, float)
    if left is None or right is None:
        return None
    left, right = np.asarray(left, float), np.asarray(right, float)
    return {
        "tension": (left - right) / 2,
        "right end": right,
        "left end": left,
        "both summed": left - right,  # each end's inward pull added: twice the tension
    }[force]


def window_y1(row: dict | None, sample: str, force: str, size: int, L0: float, A0: float) -> np.ndarray | None:
    """One row's Y1 (Eq. 15) on every window of ``size`` consecutive strains, under a sample and force: NaN
    where a system of the window did not settle in a settled reading, a force is not finite, or there is no
    slope; None where the run holds no such force."""
    F = None if row is None else forces(row, sample, force)
    if F is None:
        return None
    L = np.asarray(row["L"], float)
    view = np.lib.stride_tricks.sliding_window_view
    Lw, Fw = view(L, size), view(F, size)
    y1 = analysis.eq15(Lw, Fw, L0, A0)
    bad = ~(np.isfinite(Lw).all(axis=1) & np.isfinite(Fw).all(axis=1))
    if sample == "settled":
        bad |= ~view(np.asarray(row.get("settled_each", [False] * L.size), bool), size).all(axis=1)
    y1[bad] = np.nan
    return y1


def y1_values(runs: Runs, reading: Reading, perturbed: bool = False, eq12: str | None = None) -> np.ndarray:
    """The reading's Y1 for Table 1's six rows (NaN where undefined). ``perturbed``/``eq12``: the same
    reading of the perturbed start's runs, or of the runs with the other Eq. 12 factor."""
    key = (reading.origin, reading.k_EE, eq12 or reading.eq12, perturbed)
    rows = runs.rows.get(key) or {}
    out = np.full(len(CONFIGS), np.nan)
    for k, config in enumerate(CONFIGS):
        at = (key, config, reading.sample, reading.force, reading.size)
        if at not in runs.cache:
            runs.cache[at] = window_y1(rows.get(config), reading.sample, reading.force, reading.size, runs.L0, runs.A0)
        y1 = runs.cache[at]
        if y1 is not None:
            out[k] = y1[reading.start]
    return out


# ------------------------------------------------------------------ scores
def average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1 along the last axis, ties given their average rank: below + (equal - 1) / 2."""
    x = np.asarray(x, float)
    below = (x[..., None, :] < x[..., :, None]).sum(axis=-1)
    equal = (x[..., None, :] == x[..., :, None]).sum(axis=-1)
    return below + (equal - 1) / 2.0


def rank_correlation(values: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Spearman's rho of each row of ``values`` (R, n), or of one (n,), with each row of ``target`` (T, n) or
    one target (n,): the Pearson correlation of their average ranks; NaN where a row is constant or not
    finite. The shape: values' leading axes, then target's."""
    single = np.ndim(values) == 1
    values = np.atleast_2d(np.asarray(values, float))
    one = np.ndim(target) == 1
    target = np.atleast_2d(np.asarray(target, float))
    rv = average_ranks(values)
    rv -= rv.mean(axis=1, keepdims=True)
    rt = average_ranks(target)
    rt -= rt.mean(axis=1, keepdims=True)
    nv, nt = np.linalg.norm(rv, axis=1), np.linalg.norm(rt, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = (rv @ rt.T) / np.outer(nv, nt)
    rho[~np.all(np.isfinite(values), axis=1)] = np.nan
    rho[nv == 0] = np.nan
    rho = rho[:, 0] if one else rho
    return rho[0] if single else rho


def round_significant(x: np.ndarray, digits: int = SIGNIFICANT) -> np.ndarray:
    """``x`` rounded to ``digits`` significant figures (zeros and non-finite values kept)."""
    x = np.asarray(x, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where((x != 0) & np.isfinite(x), 10.0 ** (digits - 1 - np.floor(np.log10(np.abs(x)))), 1.0)
    return np.round(x * scale) / scale


def score(values: np.ndarray, C: np.ndarray) -> dict:
    """How close six Y1 values lie to Table 1: rms log10(ours / paper) (only where all six are positive),
    rank correlation with the paper (also on values rounded to SIGNIFICANT figures), and whether the
    largest falls at an intermediate C."""
    defined = bool(np.all(np.isfinite(values)))
    positive = defined and bool(np.all(values > 0))
    rms = float(np.sqrt(np.mean(np.log10(values / PAPER) ** 2))) if positive else None
    rho = float(rank_correlation(values, PAPER)) if defined else None
    rho_rounded = float(rank_correlation(round_significant(values), PAPER)) if defined else None
    top = C[int(np.argmax(values))] if defined else None
    return {
        "rms_log10": rms,
        "rho": None if rho is None or math.isnan(rho) else rho,
        "rho_rounded": None if rho_rounded is None or math.isnan(rho_rounded) else rho_rounded,
        "max_intermediate": None if top is None else bool(C.min() < top < C.max()),
    }


def same_order(a: np.ndarray, b: np.ndarray, rounded: bool = False) -> bool | None:
    """Whether two readings rank the six rows alike (ties alike too); None where either is undefined."""
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return None
    if rounded:
        a, b = round_significant(a), round_significant(b)
    return bool(np.array_equal(average_ranks(a), average_ranks(b)))


def look_elsewhere(values: np.ndarray, target: np.ndarray = PAPER, rounded: bool = False) -> dict:
    """The permutation test of a space of readings (``values``: (R, 6), one row per reading).

    For each of the 720 orderings of ``target``'s values, the best rank correlation any reading reaches with
    that ordering; ``p``: the fraction of orderings whose best is at least the target's own (the target's
    counts: p >= 1/720). A space that matches any ordering as well as the paper's gives p = 1; one that holds
    the paper's exact ordering and nothing near any other gives 1/720. Readings with an undefined value are
    left out; ``rounded``: on values rounded to SIGNIFICANT figures."""
    target = np.asarray(target, float)
    values = np.asarray(values, float)
    values = values[np.all(np.isfinite(values), axis=1)]
    if rounded:
        values = round_significant(values)
    orderings = np.array([target[list(p)] for p in itertools.permutations(range(target.size))])
    if values.shape[0] == 0:
        return {"readings": 0, "p": None, "best": None, "best_by_ordering": None}
    rho = rank_correlation(values, orderings)  # (R, 720)
    best = np.nanmax(np.where(np.isnan(rho), -np.inf, rho), axis=0)
    own = best[0]  # permutations() starts with the identity: the paper's own ordering
    p = float(np.mean(best >= own - 1e-12))
    return {"readings": int(values.shape[0]), "p": p, "best": float(own), "best_by_ordering": best.tolist()}


# ------------------------------------------------------------------ the table and the verdict
def other_eq12(reading: Reading) -> str:
    return next(v for v in EQ12.values() if v != reading.eq12)


def evaluate(runs: Runs, C: np.ndarray) -> tuple[list[Reading], np.ndarray, list[dict]]:
    """Every reading of the space over ``runs``: (readings, their Y1 values (R, 6), one table row each, as
    :func:`table_row` makes it from the reading's values and those of its twins)."""
    readings = reading_space(len(runs.strains))
    values = np.array([y1_values(runs, r) for r in readings])
    table = [
        table_row(
            reading,
            runs.strains,
            v,
            y1_values(runs, reading, perturbed=True),
            y1_values(runs, reading, eq12=other_eq12(reading)),
            C,
        )  # fmt: skip
        for reading, v in zip(readings, values, strict=True)
    ]
    return readings, values, table


def table_row(reading: Reading, strains: list[float], v: np.ndarray, perturbed: np.ndarray, other: np.ndarray,
              C: np.ndarray) -> dict:  # fmt: skip
    """One reading's row: its choices, its six Y1 ``v``, :func:`score`, and what the perturbed start's values and
    the other Eq. 12 factor's do to it: their rank correlation with the paper, whether the ranking is kept (as
    computed and to SIGNIFICANT figures), and the largest change of a value (|log10| of the ratio)."""
    lo, hi = reading.window(strains)
    row = {**asdict(reading), "e_first": lo, "e_last": hi, "name": reading.name(strains)}
    row.update({f"Y1_{k}": float(x) for k, x in enumerate(v)})
    row.update(score(v, C))
    for twin, w in (("perturbed", perturbed), ("eq12_other", other)):
        rho = rank_correlation(w, PAPER) if np.all(np.isfinite(w)) else math.nan
        row[f"rho_{twin}"] = None if math.isnan(rho) else float(rho)
        row[f"order_kept_{twin}"] = same_order(v, w)
        row[f"order_kept_rounded_{twin}"] = same_order(v, w, rounded=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            change = np.abs(np.log10(np.abs(w / v)))
        row[f"change_log10_{twin}"] = float(np.max(change)) if np.all(np.isfinite(change)) else None
    return row


def robust(row: dict) -> bool:
    """A reading whose ranking, to SIGNIFICANT figures, survives the perturbed start (not noise)."""
    return row["order_kept_rounded_perturbed"] is True


def verdict(readings: list[Reading], values: np.ndarray, table: list[dict]) -> dict:
    """The verdict's numbers. Table 1's values are all positive, so a reading compares with it only where its
    six are positive too (a negative modulus is no reading of a positive one, and the right end's force, the
    tension's negative when settled, would otherwise enter every ordering twice, mirrored): the best readings
    and the headline look-elsewhere test are over those. Best in magnitude: the least rms log10; in ranking:
    the largest rho to two significant figures (ties broken by rho, then rms), also among the robust
    readings, and by rho as computed. The look-elsewhere p-values: over the positive readings (as computed,
    to 2 s.f., the robust ones), and over every defined reading, negative values included."""
    defined = [k for k, r in enumerate(table) if r["rho"] is not None]
    positive = [k for k in defined if table[k]["rms_log10"] is not None]
    kept = {k for k in positive if robust(table[k])}

    def rms(k: int) -> float:
        return table[k]["rms_log10"]

    def rounded_first(k: int) -> tuple:
        r = table[k]
        return (-(r["rho_rounded"] if r["rho_rounded"] is not None else -math.inf), -r["rho"], rms(k))

    by_rms = sorted(positive, key=rms)
    by_rounded = sorted(positive, key=rounded_first)
    by_rho = sorted(positive, key=lambda k: (-table[k]["rho"], rms(k)))
    empty = np.empty((0, PAPER.size))
    pick = lambda ks: values[ks] if ks else empty  # noqa: E731
    tests = {
        "positive": look_elsewhere(pick(positive)),
        "positive_rounded": look_elsewhere(pick(positive), rounded=True),
        "positive_robust": look_elsewhere(pick(sorted(kept))),
        "defined": look_elsewhere(pick(defined)),
    }
    for t in tests.values():
        t.pop("best_by_ordering", None)
    near = [k for k in positive if rms(k) < math.log10(3.0)]
    return {
        "readings": len(table),
        "defined": len(defined),
        "all_positive": len(positive),
        "robust": len(kept),
        "max_intermediate": sum(1 for k in positive if table[k]["max_intermediate"]),
        "rho_one": sum(1 for k in positive if table[k]["rho"] >= 1 - 1e-12),
        "rho_one_rounded": sum(1 for k in positive if (table[k]["rho_rounded"] or 0.0) >= 1 - 1e-12),
        # within a typical factor of 3 of Table 1 (rms log10 < log10 3); of those, how many rank it with rho >= 0.8
        "within_3": len(near),
        "within_3_ranked": sum(1 for k in near if table[k]["rho"] >= 0.8),
        "best_magnitude": by_rms[0] if by_rms else None,
        "best_ranking": by_rounded[0] if by_rounded else None,
        "best_ranking_robust": next((k for k in by_rounded if k in kept), None),
        "best_ranking_raw": by_rho[0] if by_rho else None,
        "look_elsewhere": tests,
    }


# ------------------------------------------------------------------ Figs. 6 and 7 on the best readings
# k1/k2 for Figs. 6 and 7: log-spaced over four decades, 10, 100 and 1000 (Fig. 6's three) among them.
RATIOS = [1.0, 3.162, 10.0, 31.62, 100.0, 316.2, 1000.0, 3162.0, 10000.0]
FIG6_RATIOS = (10.0, 100.0, 1000.0)


def figures_spec(reading: Reading, strains: list[float]) -> SweepSpec:
    """The runs that judge Figs. 6 and 7 under one reading: the fill series (C = 0, 1/15, ...) at each k1/k2 of
    RATIOS, both readings of the ratio, at the reading's own window, origin, k_EE, Eq. 12 factor and mode."""
    mass = next(m for m, name in EQ12.items() if name == reading.eq12)
    window = strains[reading.start : reading.start + reading.size]
    overrides = {
        "protocol.strains": window,
        "protocol.strain_origin": reading.origin,
        "model.mass": mass,
        "protocol.modes": ["settled" if reading.sample == "settled" else "paper"],
        "protocol.binding_force": reading.force == "binding only",
        "protocol.k_ratios": RATIOS,
        "output.plot": False,
    }
    if reading.k_EE == "0":  # otherwise k_EE follows k1 as the ratio moves it (the model's default)
        overrides["model.k_EE"] = 0.0
    return SweepSpec(scene="sweep_k", grid={"protocol.ratio_reading": ["k2", "k1"]}, set=overrides)


def figure_claims(root: Path, reading: Reading) -> dict:
    """Figs. 6 and 7 under one reading, from the runs of :func:`figures_spec` in ``root``: per ratio reading,
    <Y1> over the fill series at each k1/k2 and its rank correlation with k1/k2 (Fig. 7: it rises), and at
    k1/k2 = 10, 100, 1000 whether the largest Y1 falls at an intermediate C (Fig. 6)."""
    definition = json.loads((root / "sweep.json").read_text())
    out = {}
    for point in definition["points"]:
        data = json.loads((root / point["id"] / "results.json").read_text())
        L0, A0 = float(data["L0"]), float(data["A0"])
        whole = dataclasses.replace(reading, start=0)
        by_ratio: dict[float, list[tuple[float, float]]] = {}
        for row in data["rows"]:
            y1 = window_y1(row, whole.sample, whole.force, whole.size, L0, A0)
            by_ratio.setdefault(float(row["k_ratio"]), []).append((row["C"], math.nan if y1 is None else y1[0]))
        ratios = sorted(by_ratio)
        means = [float(np.nanmean([y for _, y in by_ratio[r]])) if any(np.isfinite(y) for _, y in by_ratio[r])
                 else math.nan for r in ratios]  # fmt: skip
        rho = rank_correlation(np.array(means), np.array(ratios)) if np.all(np.isfinite(means)) else math.nan
        fig6 = {}
        for r in FIG6_RATIOS:
            pairs = [(c, y) for c, y in by_ratio.get(r, []) if np.isfinite(y)]
            if len(pairs) == len(by_ratio.get(r, [])) and pairs:
                cs = [c for c, _ in pairs]
                top = max(pairs, key=lambda cy: cy[1])[0]
                fig6[f"{r:g}"] = bool(min(cs) < top < max(cs))
            else:
                fig6[f"{r:g}"] = None
        out[point["params"]["protocol.ratio_reading"]] = {
            "C": sorted({c for c, _ in by_ratio[ratios[0]]}),
            "ratios": ratios,
            "mean_Y1": means,
            "rho": None if math.isnan(rho) else float(rho),
            "fig6_max_intermediate": fig6,
        }
    return out


# ------------------------------------------------------------------ the whole verdict
ROLES = {
    "best_magnitude": "closest in magnitude (least rms log10)",
    "best_ranking": "closest in ranking (largest rho to 2 s.f.)",
    "best_ranking_robust": "closest in ranking among the robust readings",
    "best_ranking_raw": "largest rho as computed",
}


def concentrations() -> np.ndarray:
    lattice = Lattice()
    return np.array([concentration(parse_config(c, lattice)) for c in CONFIGS])


def run_space(root: Path, workers: int, quiet: bool = False, spec: SweepSpec | None = None,
              figures: bool = True) -> dict:  # fmt: skip
    """Run the space (the sweep, then Figs. 6 and 7 under the best readings) into ``root`` and return the
    verdict's numbers (also written to ``root``/verdict.json, the table to ``root``/readings.csv). Points
    already complete in ``root`` are not run again: an interrupted run goes on where it stopped. With
    ``workers`` > 0 every sweep runs on one LocalCluster of that many processes; 0: in this process.
    ``spec``: another sweep of the simulations than sweeps/readings.toml (a smaller one, in tests);
    ``figures``: False leaves out Figs. 6 and 7."""
    spec = spec or read_sweep_file(str(shipped_sweep(SWEEP)))
    with contextlib.ExitStack() as stack:
        scheduler = None
        if workers > 0:
            check_worker_cache()
            client = stack.enter_context(backends.dask_client(workers, None, None, 10.0))
            scheduler = client.scheduler.address
        try:
            return _run_space(root, spec, figures, lambda sp, folder: run_sweep(sp, folder, 0, scheduler, quiet=quiet))
        except KeyboardInterrupt:
            if scheduler is not None:  # our own workers: what Dask logs as they stop mid-task is noise
                backends.quiet_dask(client)
            raise


def _run_space(root: Path, spec: SweepSpec, figures: bool, sweep) -> dict:
    t0 = time.perf_counter()
    outcomes = [sweep(spec, root / "runs")]
    if outcomes[0].failed:  # (a diverged system's numbers are null: its readings are undefined, not refused)
        raise InputError("readings", str(root / "runs"), "a sweep whose every point finished (a task failed: rerun)")
    runs = load_runs(root / "runs")
    t1 = time.perf_counter()
    readings, values, table = evaluate(runs, concentrations())
    result = verdict(readings, values, table)
    t2 = time.perf_counter()
    result["figures"] = {}
    done = {}
    for role in ROLES if figures else ():
        k = result[role]
        if k is None:
            continue
        reading = readings[k]
        if reading not in done:
            folder = root / f"figures-{len(done)}"
            outcomes.append(sweep(figures_spec(reading, runs.strains), folder))
            if outcomes[-1].failed:
                raise InputError("readings", str(folder), "Figs. 6 and 7's runs all finished (a task failed: rerun)")
            done[reading] = figure_claims(folder, reading)
        result["figures"][role] = done[reading]
    result.update(
        strains=runs.strains,
        perturbation=runs.perturbation,
        diverged_points=sum(len(o.diverged) for o in outcomes),
        simulations=len(runs.rows),
        points_run=sum(o.ran for o in outcomes),
        points_reused=sum(o.skipped for o in outcomes),
        sim_wall_s=runs.wall_s,
        analysis_s=t2 - t1,
        wall_s=time.perf_counter() - t0,
        rows={role: table[result[role]] for role in ROLES if result[role] is not None},
    )
    io.write_csv(root / "readings.csv", {key: [r[key] for r in table] for key in table[0]})
    io.atomic_write_text(root / "verdict.json", json.dumps(io._clean(result), indent=1) + "\n")
    result["_values"], result["_table"] = values, table
    return result


# ------------------------------------------------------------------ REPRODUCTION.md's verdict
BEGIN, END = "<!-- readings: begin (python -m taigran.report --readings) -->", "<!-- readings: end -->"
FIGURE = "readings_look_elsewhere.png"


def _f(v, spec: str = ".3g") -> str:
    return "-" if v is None else format(v, spec)


def _yes(v) -> str:
    return {True: "yes", False: "no", None: "-"}[v]


def plot_verdict(values: np.ndarray, table: list[dict], path: Path) -> None:
    """Left: every reading whose six values are positive, rms log10 against rho. Right: the best rho the positive
    readings reach for each of the 720 orderings of Table 1's values, the paper's own marked."""
    from .plots import plt, save_figure

    positive = [k for k, r in enumerate(table) if r["rms_log10"] is not None]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
    a.scatter([table[k]["rho"] for k in positive], [table[k]["rms_log10"] for k in positive], s=6, alpha=0.5)
    a.set_xlabel("rank correlation with Table 1")
    a.set_ylabel("rms log10(ours / paper)")
    a.set_title(f"{len(positive):,} readings with six positive Y1")
    if positive:
        test = look_elsewhere(values[positive])
        b.hist(test["best_by_ordering"], bins=30)
        b.axvline(test["best"], color="k", ls="--", label=f"the paper's ordering (p = {test['p']:.3g})")
        b.legend(loc="upper left", fontsize=8)
    b.set_xlabel("best rank correlation over the positive readings")
    b.set_ylabel("orderings of Table 1's values")
    fig.tight_layout()
    save_figure(fig, path)


def verdict_markdown(result: dict, figure: str, command: str, when: str) -> str:
    """The verdict section of REPRODUCTION.md: every statement computed from ``result`` (run_space's)."""
    rows = result["rows"]
    le = result["look_elsewhere"]
    n = result["readings"]
    strains = result["strains"]
    perturbation = "-" if result.get("perturbation") is None else f"{result['perturbation']:.0e} D".replace("e-0", "e-")
    lines = [
        BEGIN,
        "## The verdict: every reading in a declared space, with a look-elsewhere test",
        "",
        f"Generated by `{command}` on {when}: {result['simulations']} simulations (sweeps/readings.toml) and "
        f"the runs of Figs. 6 and 7, {result['points_run']} sweep points run now and {result['points_reused']} "
        f"complete already, in {result['wall_s']:.0f} s, of which the {n:,} readings' analysis took "
        f"{result['analysis_s']:.1f} s. Every reading's numbers are in readings.csv beside the runs"
        + (
            f"; {result['diverged_points']} points had a diverged system (their readings undefined)."
            if result.get("diverged_points")
            else "."
        ),
        "",
        "**The space.** A reading is one answer to each open question: the strains' origin (the lattice L0 or "
        f"each strip's rest length L*); the window, any {', '.join(map(str, WINDOW_SIZES[:-1]))} or "
        f"{WINDOW_SIZES[-1]} consecutive strains of the {len(strains)} from {strains[0]:g} to {strains[-1]:g} "
        "that sweeps/readings.toml lists; the mode (settled by FIRE; the paper's t = 0..50 with F at t = 50, or "
        "averaged over t = 40..50); the force in Eq. 15 (the tension (F_left - F_right)/2, the right end, the "
        "left end, both ends summed, the tension of the binding alone); Eq. 12's factor (dt^2/(2m), or dt^2/m "
        "as printed, in the timed modes); E-E binding (k_EE = k1 or 0). "
        f"That is {n:,} readings, {result['defined']:,} with all six values defined and "
        f"{result['all_positive']:,} with all six positive. Table 1's values are all positive: only those "
        "readings compare with it (a negative modulus is no reading of a positive one; and settled, the right "
        "end's force is the tension's negative, which would enter every ordering mirrored).",
        "",
        f"**Robustness.** Each reading is also read off the runs from a start perturbed by {perturbation} and the "
        "runs with the other Eq. 12 factor. A reading is *robust* when its ranking of the six rows, to two "
        f"significant figures, survives the perturbed start: {result['robust']:,} of the "
        f"{result['all_positive']:,} positive readings. Rounding to two significant figures ties values that "
        "differ by less than 1-10 % (by where they fall in their decade).",
        "",
        "| reading | | six Y1 (Table 1's order) | rms log10 (factor) | rho | rho (2 s.f.) | max at "
        "intermediate C | ranking kept, perturbed start (2 s.f.) | rho, other Eq. 12 factor |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| the paper | | {', '.join(f'{v:.2g}' for v in PAPER)} | | +1 | +1 | yes | | |",
    ]
    for role, what in ROLES.items():
        r = rows.get(role)
        if r is None:
            continue
        y = ", ".join(f"{r[f'Y1_{k}']:.3g}" for k in range(len(CONFIGS)))
        rms = "-" if r["rms_log10"] is None else f"{r['rms_log10']:.2f} ({10 ** r['rms_log10']:.3g})"
        lines.append(
            f"| {what} | {r['name']} | {y} | {rms} | {_f(r['rho'], '+.2f')} | {_f(r['rho_rounded'], '+.2f')} | "
            f"{_yes(r['max_intermediate'])} | {_yes(r['order_kept_perturbed'])} "
            f"({_yes(r['order_kept_rounded_perturbed'])}) | {_f(r['rho_eq12_other'], '+.2f')} |"
        )
    lines += [
        "",
        f"Of the {result['all_positive']:,} positive readings, {result['max_intermediate']:,} put the largest Y1 at "
        f"an intermediate C, as the paper does; {result['rho_one']:,} rank the six rows exactly as it does "
        f"({result['rho_one_rounded']:,} to two significant figures).",
        "",
        "**The look-elsewhere test.** For each of the 720 orderings of Table 1's six values, the best rank "
        "correlation any reading reaches with it; p is the fraction of orderings matched at least as well as "
        "the paper's own (1/720 = 0.0014 where only the paper's is).",
        "",
        "| readings | count | best rho with the paper's ordering | p |",
        "|---|---|---|---|",
    ]
    for key, what in (("positive", "six positive values"), ("positive_rounded", "six positive, to 2 s.f."),
                      ("positive_robust", "six positive, robust"),
                      ("defined", "every defined reading, negative values included")):  # fmt: skip
        t = le[key]
        lines.append(f"| {what} | {t['readings']:,} | {_f(t['best'], '+.2f')} | {_f(t['p'], '.3g')} |")
    lines += ["", f"![readings and the look-elsewhere test]({figure})", ""]
    figs = result["figures"]
    series = next((f for fs in figs.values() for f in fs.values()), None)
    if series is not None:
        cs = series["C"]
        lines += [
            f"**Figs. 6 and 7 under the best readings.** The fill series (C = {min(cs):.3g} to {max(cs):.3g}, "
            f"{len(cs)} configurations) at k1/k2 from {min(series['ratios']):g} to {max(series['ratios']):g} (both "
            "readings of the ratio), run at each reading's own window, origin, mode and factor. Fig. 7 claims "
            "<Y1> (over the configurations whose Y1 is defined) rises with k1/k2: rho > 0 below; Fig. 6, a "
            "maximum at an intermediate C at k1/k2 = " + ", ".join(f"{r:g}" for r in FIG6_RATIOS) + " (where every "
            "Y1 of the series is defined).",
            "",
            "| reading | ratio reading | rho of <Y1> with k1/k2 | max at intermediate C ("
            + ", ".join(f"{r:g}" for r in FIG6_RATIOS)
            + ") |",
            "|---|---|---|---|",
        ]
        for role, what in ROLES.items():
            for ratio_reading, f in (figs.get(role) or {}).items():
                fig6 = ", ".join(_yes(v) for v in f["fig6_max_intermediate"].values())
                lines.append(f"| {what} | {ratio_reading} | {_f(f['rho'], '+.2f')} | {fig6} |")
        lines.append("")
    lines += ["### What the numbers say", ""] + [f"- {t}" for t in verdict_sentences(result)]
    lines += ["", END]
    return "\n".join(lines) + "\n"


def verdict_sentences(result: dict) -> list[str]:
    """The verdict in words, each sentence chosen by the numbers it states."""
    rows, out = result["rows"], []
    test = result["look_elsewhere"]["positive"]
    p = test["p"]
    mag = rows.get("best_magnitude")
    if mag is not None:
        robust_word = "survives" if mag["order_kept_rounded_perturbed"] else "does not survive"
        out.append(
            f"In magnitude, the closest reading ({mag['name']}) lies within a typical factor of "
            f"{10 ** mag['rms_log10']:.2g} of Table 1, with rank correlation {mag['rho']:+.2f} "
            f"({mag['rho_rounded']:+.2f} to two significant figures); its ranking {robust_word} the perturbed start."
        )
    else:
        out.append("No reading gives six positive values: none can be compared with Table 1.")
    rank = rows.get("best_ranking")
    if rank is not None and p is not None:
        chance = ("no better than" if p >= 0.5 else "better than most, but not clearly better than"
                  if p >= 0.05 else "better than")  # fmt: skip
        out.append(
            f"In ranking, the best reading reaches rho = {rank['rho_rounded']:+.2f} to two significant figures "
            f"({rank['name']}). The positive readings match {p:.1%} of the 720 orderings of the six values at "
            f"least as well as the paper's own (p = {p:.3g}): the paper's ranking is matched {chance} a random "
            "reordering of its values."
        )
    distinct = {rows[role]["name"]: fs for role, fs in result["figures"].items()}
    fig = [f["rho"] for fs in distinct.values() for f in fs.values()]
    rising = [rho for rho in fig if rho is not None and rho > 0]
    if fig:
        out.append(
            f"Fig. 7's claim, <Y1> rising with k1/k2, holds in {len(rising)} of the {len(fig)} pairs of a "
            f"distinct best reading ({len(distinct)}) and a reading of the ratio (2) above."
        )
    if p is not None and p >= 0.05:
        out.append(
            f"What remains open is which window, force and mode the paper used: {result['within_3']:,} readings "
            f"lie within a typical factor of 3 of Table 1, {result['within_3_ranked']:,} of them with rho >= 0.8. "
            f"But a space that matches {p:.1%} of all orderings of the six values at least as well as the "
            "paper's own gives a ranking found by searching it no weight: it is no evidence that the model "
            "reproduces the paper."
        )
    elif p is not None:
        out.append(
            f"The paper's ranking is matched better than {1 - p:.1%} of the orderings of its values (p = {p:.3g}): "
            "unlikely by chance in this space; what remains open is which of the best readings the paper used."
        )
    return out


def splice(existing: str | None, block: str) -> str:
    """``existing`` (REPRODUCTION.md) with its verdict section replaced by ``block`` (appended if it has none;
    ``block`` alone under a title if there is no file)."""
    if existing is None:
        return "# Reproducing Viridi, Widayani and Khotimah\n\n" + block
    if BEGIN in existing and END in existing:
        head, rest = existing.split(BEGIN, 1)
        return head + block + rest.split(END, 1)[1].lstrip("\n")
    return existing.rstrip("\n") + "\n\n" + block


def section_of(text: str) -> str | None:
    """The verdict section of a REPRODUCTION.md (None where it has none): the plain report keeps it."""
    if BEGIN not in text or END not in text:
        return None
    return BEGIN + text.split(BEGIN, 1)[1].split(END, 1)[0] + END + "\n"


__all__ = [
    "CONFIGS",
    "FORCES",
    "PAPER",
    "Reading",
    "Runs",
    "SAMPLES",
    "average_ranks",
    "evaluate",
    "load_runs",
    "look_elsewhere",
    "rank_correlation",
    "reading_space",
    "round_significant",
    "same_order",
    "score",
    "table_row",
    "verdict",
    "y1_values",
]
