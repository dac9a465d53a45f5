"""The relaxation experiment: the strip held at a strain stepped from its start state, the force on its ends
recorded over time, and a time constant fitted to how the force approaches its final value, where one exists.

Every configuration is one system, started as the pull and the cycle start it
(:func:`taigran.protocols.pull.started_systems`: its free-ended rest state, ``protocol.origin = "rest"``, or the
touching lattice). At t = 0 the end columns are set ``protocol.strain`` of the start length apart (moved as the
pull moves them, ``protocol.move``) with every velocity zero, and held there while MD runs for
``protocol.t_hold`` (MD, not FIRE: the force's history in time is the result, and MD turns the grains with a
tangential law). F = (F_left - F_right) / 2 is sampled every ``protocol.sample_every`` steps.

The fit (:func:`relaxation`): F_end is the mean of the last END_FRACTION of the samples, F_end_spread their
standard deviation, F_end's noise three times that (or 1000 ulps of F). The deviation D(t) = F(t) - F_end
decays along its upper envelope: where D crosses zero more than twice above the noise (a ring-down), the
samples where |D| is at least its neighbours and no later |D| is larger (its peaks); otherwise (a creep)
every sample no later one exceeds. tau is the slow decay that is left once the faster modes have died out:
log |D| on the envelope from ``protocol.fit_floor`` of the largest |D| down FIT_DECADES decades (or to the
noise), before the final window, fitted linearly in t: tau = -1 / slope, with r^2 and the amplitude at
t = 0. F still drifting over the final window (a linear trend above three times its scatter and 5 % of the
fit's lowest |D|), fewer than three points, a slope >= 0, r^2 < R2_MIN, or a decay the fit says is not over
by the final window (the hold too short for it: F_end would not be its limit) is no time constant: tau is
null with the reason.
"""

from __future__ import annotations

import math
import time
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import interrupts, io
from ..config import MAX_I32, ProtocolSection, Scene
from ..errors import InputError
from ..lattice import Lattice
from ..observers import Attached
from ..observers.sampling import EndForceSampler
from ..run import announce, drive
from ..validators import at_least, choice, positive
from .base import ProtocolSpec
from .pull import (
    _length,
    _stretch,
    check_named_configs,
    dash_or,
    end_columns,
    pull_variants,
    rest_settle,
    started_systems,
)
from .settle import make_engine
from .strain import F32_FIRE_FORCE_TOL, StrainProtocol

END_FRACTION = 0.1  # the last part of the hold whose samples' mean is F_end
R2_MIN = 0.9  # the least r^2 of log |F - F_end| against t that is called a time constant
# The decades of |F - F_end| the fit spans below protocol.fit_floor of its largest: the slow mode that is left
# once the faster ones have died out, not whatever much smaller residue a long hold reaches at its noise floor.
FIT_DECADES = 4


@dataclass
class RelaxProtocol(ProtocolSection):
    kind: str = "relax"
    FRICTION: typing.ClassVar[bool] = True  # MD turns the grains
    origin: str = "rest"  # rest: from each system's rest state | lattice: from the touching lattice L0
    strain: float = 2e-4  # the step, of the start length, held from t = 0
    move: str = "affine"  # affine: scale every x | end: move the right end column only
    ends: str = "hold_x"  # hold_x | clamp
    t_hold: float = 200.0  # how long the strain is held (MD)
    sample_every: int = 25  # steps between samples of F (each one force evaluation and a chunk boundary)
    fit_floor: float = 1e-2  # the fit starts where |F - F_end| is below this fraction of its largest value
    force_tol: float = 1e-7  # the rest state's FIRE settle (origin = "rest")
    t_final: float = 5000.0  # ... and its cap
    chunk_steps: int = 20000

    def validate(self, src):
        choice(self, "origin", ("rest", "lattice"), src)
        choice(self, "move", ("affine", "end"), src)
        choice(self, "ends", ("hold_x", "clamp"), src)
        for name in ("t_hold", "force_tol", "t_final"):
            positive(self, name, src)
        s = self.strain
        if not (isinstance(s, (int, float)) and math.isfinite(s) and s != 0 and -0.5 < s < 0.5):
            raise InputError("protocol.strain", s, "a strain between -0.5 and 0.5, not 0 (the step to hold)", src)
        f = self.fit_floor
        if not (isinstance(f, (int, float)) and 0 < f < 1):
            raise InputError("protocol.fit_floor", f, "a fraction between 0 and 1 (of the largest |F - F_end|)", src)
        for name in ("sample_every", "chunk_steps"):
            at_least(self, name, 1, src)
            if getattr(self, name) > MAX_I32:
                raise InputError(f"protocol.{name}", getattr(self, name), f"at most {MAX_I32}", src)

    def steps(self, scene: Scene) -> int:
        return int(math.ceil(self.t_hold / scene.integrator.dt))

    def batch_shape(self, scene: Scene) -> tuple[int, int]:
        """One system per configuration."""
        asm = scene.assembly
        return len(pull_variants(scene)), Lattice(asm.columns, asm.rows, scene.model.diameter).n

    def stages(self, scene: Scene) -> list:
        """The rest stage (origin = "rest"), then the hold: t_hold / dt MD steps, a sample every sample_every."""
        from ..estimate import Stage, rest_stage

        b, n = self.batch_shape(scene)
        steps = self.steps(scene)
        return [*rest_stage(scene, b, self.origin == "rest"),
                Stage("relax (MD, strain held)", b, n, steps, scene.model.cutoff,
                      samples=steps // self.sample_every + 1)]  # fmt: skip

    def validate_scene(self, scene: Scene) -> None:
        steps = self.steps(scene)
        if steps > MAX_I32:
            raise InputError("protocol.t_hold", self.t_hold, f"at most {MAX_I32} steps of integrator.dt", scene.source)
        if steps < 10 * self.sample_every:
            valid = f"at most a tenth of the hold's {steps} steps (too few samples to fit)"
            raise InputError("protocol.sample_every", self.sample_every, valid, scene.source)
        if scene.backend.precision == "f32" and self.origin == "rest" and self.force_tol < F32_FIRE_FORCE_TOL:
            raise InputError("protocol.force_tol", self.force_tol,
                             f">= {F32_FIRE_FORCE_TOL:g} with backend.precision = f32 (the rest state's FIRE stalls "
                             "above float32's round-off)", scene.source)  # fmt: skip
        check_named_configs(scene)

    def as_strain(self) -> StrainProtocol:
        """The settle fields as the strain protocol has them (the rest stage reads those)."""
        return rest_settle(self)


def relaxation(t: np.ndarray, F: np.ndarray, fit_floor: float) -> dict:
    """F_end, its spread and the time constant of F(t)'s approach to it (the module docstring)."""
    t, F = np.asarray(t, float), np.asarray(F, float)
    out = {"F_end": None, "F_end_spread": None, "tau": None, "tau_amplitude": None, "tau_r2": None, "tau_points": 0,
           "oscillates": None, "why": None}  # fmt: skip
    if t.size < 10 or not np.all(np.isfinite(F)):
        out["why"] = "too few finite samples"
        return out
    tail = t >= t[-1] - END_FRACTION * (t[-1] - t[0])
    F_end = float(F[tail].mean())
    spread = float(F[tail].std())
    D = np.abs(F - F_end)
    # F_end's noise: its spread over the tail, and round-off of F itself
    roundoff = 1e3 * np.finfo(float).eps * max(abs(F_end), float(np.abs(F).max()))
    noise = max(3.0 * spread, roundoff)
    top = float(D.max())
    # Crossings of F_end count above the noise (below it they are the noise's own), where the tail's spread is
    # noise at all: a swing that never decays has the swing as its spread.
    gate = max(roundoff, min(3.0 * spread, 1e-3 * top))
    signs = np.sign(F - F_end)[~tail & (D > gate)]
    out.update(F_end=F_end, F_end_spread=spread, oscillates=bool(np.count_nonzero(np.diff(signs) != 0) > 2))
    # F_end is the limit only where F has stopped drifting: a trend over the tail larger than its scatter says
    # the hold ended before the decay did.
    trend = np.polyfit(t[tail], F[tail], 1)
    drift = abs(float(trend[0])) * float(np.ptp(t[tail]))
    scatter = float(np.std(F[tail] - np.polyval(trend, t[tail])))
    low = max(noise, fit_floor * top * 10.0**-FIT_DECADES)  # the fit's lowest |D|: a drift well below it is harmless
    if drift > 3.0 * scatter and drift > 0.05 * low:
        out["why"] = (f"F still drifts by {drift:.2g} over the last {END_FRACTION:.0%} of the hold: the hold is too "
                      "short for its decay (hold it longer)")  # fmt: skip
        return out
    if top <= noise:
        out["why"] = "F does not change during the hold" if spread == 0 else (
            f"no decay: F still swings by {spread:.2g} about F_end at the end of the hold")  # fmt: skip
        return out
    later_max = np.maximum.accumulate(D[::-1])[::-1]  # the largest |D| from each sample on
    envelope = D >= later_max
    if out["oscillates"]:  # a ring-down: its peaks (a monotone creep: every sample of its envelope)
        interior = np.zeros_like(envelope)
        interior[1:-1] = (D[1:-1] >= D[:-2]) & (D[1:-1] >= D[2:])
        envelope &= interior
    # The slow decay: from fit_floor of the largest deviation (the faster modes gone) over FIT_DECADES decades,
    # above F_end's noise and before the tail that defines F_end.
    high = fit_floor * top
    band = (D <= high) & (D > low) & ~tail
    points = envelope & band
    out["tau_points"] = int(points.sum())
    if noise >= high:
        out["why"] = f"no decay below {fit_floor:g} of the largest |F - F_end|: F still swings by {spread:.2g}"
        return out
    if points.sum() < 3:
        out["why"] = "fewer than three points of |F - F_end| between the fit's floor and F_end's noise"
        return out
    x, y = t[points], np.log(D[points])
    slope, intercept = (float(v) for v in np.polyfit(x, y, 1))
    r2 = float(np.corrcoef(x, y)[0, 1] ** 2) if np.ptp(y) > 0 else 0.0
    out["tau_r2"] = r2
    if slope >= 0:
        out["why"] = "|F - F_end| does not decay"
    elif r2 < R2_MIN:
        out["why"] = f"log |F - F_end| is not linear in t (r^2 = {r2:.2f} < {R2_MIN})"
    elif math.exp(intercept + slope * t[tail][0]) > max(noise, 1e-3 * high):
        tau = -1.0 / slope
        out["why"] = (f"the hold is too short for its decay (tau ~ {tau:.3g}: F has not reached its end by the "
                      f"last {END_FRACTION:.0%} of the hold; hold it longer)")  # fmt: skip
    else:
        out["tau"], out["tau_amplitude"] = -1.0 / slope, math.exp(intercept)
    return out


@dataclass
class RelaxResult:
    """Per configuration: F at the step and at the end, and the fitted time constant (``systems``); every sample
    (``series``: its times ``t`` and each system's F)."""

    systems: list[dict]
    t: list[float]
    F: list[list[float]]
    origin: str
    move: str
    strain: float
    t_hold: float
    L0: float
    wall_s: float = 0.0
    complete: bool = True
    notes: list[str] = field(default_factory=list)
    conventions: str = (
        "strain = L / L_start - 1 held from t = 0, L_start each system's start length (its rest length, origin = "
        "rest, or L0); F = (F_left - F_right) / 2, the tension, sampled in MD; F_step = F at t = 0, F_end = its "
        f"mean over the last {END_FRACTION:.0%} of the hold, relaxed = F_step - F_end; tau = the time constant of "
        "|F - F_end| along its upper envelope (null where it does not decay exponentially, with why)"
    )

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        num = dash_or
        lines = [f"{'config':<24}{'F_step':>12}{'F_end':>12}{'relaxed':>12}{'tau':>10}{'r2':>7}  note"]
        for sy in self.systems:
            cfg = sy["config"] if len(sy["config"]) <= 23 else sy["config"][:20] + "..."
            lines.append(f"{cfg:<24}{num(sy['F_step'], '.5g'):>12}{num(sy['F_end'], '.5g'):>12}"
                         f"{num(sy['relaxed'], '.3e'):>12}{num(sy['tau'], '.4g'):>10}{num(sy['tau_r2'], '.3f'):>7}"
                         f"  {sy['why'] or ''}")  # fmt: skip
        lines.append(f"strain {self.strain:g} of each start length held for t = {self.t_hold:g} ({self.move})")
        return "\n".join(lines + self.notes)

    def write(self, out_dir: Path, scene: Scene) -> None:
        """relax.csv (every sample of every system) and, unless output.plot = false, relax.png."""
        cols: dict[str, list] = {"system": [], "config": [], "t": [], "F": []}
        for b, sy in enumerate(self.systems):
            cols["system"] += [b] * len(self.t)
            cols["config"] += [sy["config"]] * len(self.t)
            cols["t"] += list(self.t)
            cols["F"] += list(self.F[b])
        io.write_csv(out_dir / "relax.csv", cols)
        if scene.output.plot:
            plot_relax(self, out_dir / "relax.png")


def plot_relax(result: RelaxResult, path) -> None:
    """F against t per configuration, and |F - F_end| on a log scale with the fitted exponential."""
    from ..plots import plt, save_figure

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
    t = np.asarray(result.t)
    for k, (sy, F) in enumerate(zip(result.systems, result.F, strict=True)):
        F = np.asarray(F, float)
        color = f"C{k % 10}"
        a.plot(t, F, color=color, lw=0.8, label=f"{sy['config'][:24]}  C={sy['C']:.3f}")
        if sy["F_end"] is not None:
            b.semilogy(t, np.abs(F - sy["F_end"]) + 1e-300, color=color, lw=0.6)
            if sy["tau"] is not None:
                b.semilogy(t, sy["tau_amplitude"] * np.exp(-t / sy["tau"]), "--", color=color, lw=1.0,
                           label=f"tau = {sy['tau']:.4g} (the fit)")  # fmt: skip
    a.set_xlabel("t")
    a.set_ylabel("F (tension on the end columns)")
    a.set_title(f"relax: strain {result.strain:g} held from t = 0")
    a.legend(fontsize=7)
    b.set_xlabel("t")
    b.set_ylabel("|F - F_end|")
    b.set_ylim(bottom=max(1e-16, b.get_ylim()[0]))
    if any(sy["tau"] is not None for sy in result.systems):
        b.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def relax(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> RelaxResult:
    """Step every configuration's strain from its start state and hold it (module docstring)."""
    proto: RelaxProtocol = scene.protocol  # type: ignore[assignment]
    start = time.perf_counter()
    resume = resume or {}
    lattice, specs, resumed, meta = started_systems(scene, observers, resume, ("relax",))
    lefts, rights, _ = end_columns(specs)
    if resumed:
        L_start = [float(v) for v in meta["L_start"]]
    else:
        L_start = [_length(np.asarray(sp.positions, float), lefts[b], rights[b]) for b, sp in enumerate(specs)]
        for b, sp in enumerate(specs):  # the step: set at t = 0, every velocity zero
            sp.positions = _stretch(np.asarray(sp.positions, float), lefts[b], rights[b], L_start[b],
                                    L_start[b] * (1 + proto.strain), proto.move)  # fmt: skip
    dt = scene.integrator.dt
    steps = proto.steps(scene)
    sim = make_engine(scene, specs, dt)
    sampler = EndForceSampler(steps, proto.sample_every, 1.0, start=0)
    if resumed:
        sim.restore(resume["sim"])
        sampler.restore(resume["sim"])
    else:
        sampler(sim)  # F at t = 0, the step itself
    if observers:
        announce(observers, f"relax (strain {proto.strain:g} held, {len(specs)} systems)", len(specs), "step")
    state_meta = {"stage": "relax", "L_start": L_start, "rest_labels": [sp.label.get("rest") for sp in specs]}
    try:
        drive(sim, steps, None, [*(observers or []), sampler.attached(int(sim.steps.max()))], proto.chunk_steps,
              "relax (MD, strain held)", raise_on_diverge=False)  # fmt: skip
    except interrupts.RunInterrupted as exc:
        if exc.state.get("sim") is not None:  # the driver stops before its observers: a sample may be due
            sampler(sim)
            exc.state["sim"].update(sampler.to_arrays())
        exc.state["meta"] = state_meta
        exc.state["result"] = _result(scene, lattice, specs, sampler, L_start, start, dt, interrupted=True)
        exc.state["result"].complete = False
        raise
    return _result(scene, lattice, specs, sampler, L_start, start, dt, diverged=sim.diagnostics().status)


def _result(scene: Scene, lattice: Lattice, specs, sampler: EndForceSampler, L_start, start: float, dt: float,
            diverged: list[str] | None = None, interrupted: bool = False) -> RelaxResult:  # fmt: skip
    """The result of the samples taken; ``interrupted``: a hold cut short, whose samples are kept unfitted."""
    proto: RelaxProtocol = scene.protocol  # type: ignore[assignment]
    n = max((len(sampler.steps(b)) for b in range(sampler.B)), default=0)
    steps = next((sampler.steps(b) for b in range(sampler.B) if len(sampler.steps(b)) == n), np.zeros(0, int))
    t = (steps * dt).tolist()
    systems, series, notes = [], [], []
    for b, spec in enumerate(specs):
        F = sampler.F(b)
        bad = diverged is not None and diverged[b] == "diverged"
        full = np.full(n, np.nan)
        full[: F.size] = F
        series.append(full.tolist())
        if bad or interrupted:  # (the fit's keys, all null)
            fit = {**relaxation(np.zeros(0), np.zeros(0), proto.fit_floor),
                   "why": "diverged" if bad else "the hold was interrupted: resume it to fit"}  # fmt: skip
        else:
            fit = relaxation(np.asarray(t), full, proto.fit_floor)
        F_step = float(F[0]) if F.size else None
        sy = {"config": spec.label["config"], "C": spec.label["C"], "L_start": L_start[b], "F_step": F_step, **fit}
        sy["relaxed"] = None if F_step is None or fit["F_end"] is None else F_step - fit["F_end"]
        sy["relaxed_relative"] = sy["relaxed"] / F_step if sy["relaxed"] is not None and F_step else None
        if "rest" in spec.label:
            sy["rest"] = spec.label["rest"]
        if bad:
            notes.append(f"{sy['config']}: DIVERGED during the hold: its numbers are null")
        systems.append(sy)
    return RelaxResult(systems=systems, t=t, F=series, origin=proto.origin, move=proto.move, strain=proto.strain,
                       t_hold=proto.t_hold, L0=lattice.L0, wall_s=time.perf_counter() - start, notes=notes)  # fmt: skip


PROTOCOL = ProtocolSpec("relax", RelaxProtocol, relax)
