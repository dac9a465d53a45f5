"""Experiments built on the engine: the head-on collision and the strain experiment.

Protocols know nothing of files or screens: they take a validated scene and
observers, and return plain results.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from . import analysis, interrupts, timestep
from .config import CollideProtocol, ReproduceProtocol, Scene, StrainProtocol
from .errors import InputError, SimulationDiverged
from .lattice import Lattice, concentration, enumerate_configs, format_config, parse_config
from .minimize import Fire
from .model import A, I, Model, collision_analytic, contact_time
from .observers import Attached, Progress
from .simulation import (
    CLAMP,
    HOLD_X,
    LEFT_END,
    NOT_END,
    RIGHT_END,
    SettleCriteria,
    Simulation,
    SystemSpec,
)


def drive(
    sim: Simulation,
    max_steps: int,
    settle: SettleCriteria | None = None,
    observers: list[Attached] | None = None,
    chunk: int = 20000,
    label: str = "",
    raise_on_diverge: bool = True,
) -> bool:
    """Advance every system until it stops or reaches ``max_steps``; call observers between chunks.

    Returns False when an observer asked to stop early.
    """
    observers = observers or []
    sim.set_step_cap(max_steps)
    # Observers with interval 0 (a progress bar) run after every chunk and do not shorten it.
    step_chunk = min([chunk] + [a.interval for a in observers if a.interval > 0])
    start = time.perf_counter()
    last_call = [-1] * len(observers)
    while True:
        sim.advance(step_chunk, settle, raise_on_diverge=raise_on_diverge)
        steps = sim.st.steps.to_numpy()
        running = sim.running
        p = Progress(
            step=int(steps.max()),
            max_steps=int(max_steps),
            done=int((~running).sum()),
            total=sim.B,
            elapsed=time.perf_counter() - start,
            label=label,
        )
        finished = not running.any()
        if interrupts.requested() and not finished:
            raise interrupts.RunInterrupted({"sim": sim.checkpoint()})
        for k, a in enumerate(observers):
            due = p.step // a.interval if a.interval > 0 else p.step
            if due != last_call[k] or finished:
                last_call[k] = due
                if a.observer(sim, p):
                    return False
        if finished:
            return True


# --------------------------------------------------------------- collision
@dataclass
class CollideResult:
    restitution: float
    restitution_analytic: float
    contact_time: float
    contact_time_analytic: float
    restitution_each: list[float]
    contact_time_each: list[float]
    scheme: str
    dt: float
    phases: int
    wall_s: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        return (
            f"restitution  e = {self.restitution:.7f}  (analytic {self.restitution_analytic:.7f}, "
            f"error {self.restitution - self.restitution_analytic:+.2e})\n"
            f"contact time   = {self.contact_time:.7f}  (analytic {self.contact_time_analytic:.7f}, "
            f"relative error {self.contact_time / self.contact_time_analytic - 1:+.2e})\n"
            f"{self.scheme}, dt = {self.dt:g}, averaged over {self.phases} contact-onset phases"
        )


def collide(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> CollideResult:
    """Two grains meet head-on; measure e and the contact time from the free flight before and after."""
    proto: CollideProtocol = scene.protocol  # type: ignore[assignment]
    model: Model = scene.model
    if model.k1 != 0:
        raise InputError(
            "model.k1",
            model.k1,
            "0 for the collide scene: restitution is defined for contact alone",
            scene.source,
        )
    dt = scene.integrator.dt
    exact = collision_analytic(model.k_r, model.k_v, model.mass, model.mass)
    if not math.isfinite(exact.contact_time):
        raise InputError("model.k_v", model.k_v, "below critical damping (2 sqrt(k_r m_eff))", scene.source)
    D, v = model.diameter, proto.speed
    gaps = proto.gap + np.arange(proto.phases) / proto.phases * v * dt
    specs = []
    for g in gaps:
        x = np.array([[-(D + g) / 2, 0.0], [(D + g) / 2, 0.0]])
        specs.append(SystemSpec(x, np.array([A, A]), model, velocities=np.array([[v / 2, 0.0], [-v / 2, 0.0]])))
    i = scene.integrator
    sim = Simulation(specs, dt=dt, scheme=i.scheme, dt_check=i.dt_check, events=i.events)
    t_end = gaps.max() / v + 1.5 * exact.contact_time + 0.05 * D / v
    steps = int(math.ceil(t_end / dt))
    start = time.perf_counter()
    drive(sim, steps, None, observers, chunk=steps, label="collide")
    x, vel = sim.positions(), sim.velocities()
    T = sim.diagnostics().time
    sep = x[:, 1, 0] - x[:, 0, 0] - D
    v_out = vel[:, 1, 0] - vel[:, 0, 0]
    if np.any(sep <= 0) or np.any(v_out <= 0):
        raise InputError("protocol", "collide", "a run long enough for the grains to separate", scene.source)
    e = v_out / v
    t_on = gaps / v
    t_off = T - sep / v_out
    tc = t_off - t_on
    return CollideResult(
        restitution=float(e.mean()),
        restitution_analytic=exact.restitution,
        contact_time=float(tc.mean()),
        contact_time_analytic=exact.contact_time,
        restitution_each=e.tolist(),
        contact_time_each=tc.tolist(),
        scheme=scene.integrator.scheme,
        dt=dt,
        phases=proto.phases,
        wall_s=time.perf_counter() - start,
    )


# ------------------------------------------------------------------ strain
def strained_positions(lattice: Lattice, strain: float, start: str) -> np.ndarray:
    """Lattice positions with the end columns L0 (1 + s) apart (MODEL.md open choice 3)."""
    x = lattice.positions.copy()
    x_left = x[lattice.left, 0][0]
    if start == "affine":
        x[:, 0] = x_left + (x[:, 0] - x_left) * (1.0 + strain)
    else:  # move_end: only the right end column moves
        x[lattice.right, 0] += strain * lattice.L0
    return x


@dataclass
class StrainResult:
    """Per system (one per configuration x strain) and one fit per configuration.

    Top-level ``Y1``, ``slope``, ``intercept``, ``r2``, ``config`` and ``C`` are those
    of the first configuration; ``fits`` has them all. F is the tension
    (F_left - F_right) / 2, positive when the strip pulls its end columns inwards.
    """

    strain: list[float]
    L: list[float]
    F: list[float]
    F_left: list[float]
    F_right: list[float]
    settled: list[bool]
    settle_time: list[float | None]
    settle_steps: list[int]
    residual: list[float]
    kinetic: list[float]
    system_config: list[str]
    status: list[str]
    fits: list[dict]
    settle_mode: str
    L0: float
    A0: float
    Y1: float | None = None
    slope: float = float("nan")
    intercept: float = float("nan")
    r2: float = float("nan")
    config: str = ""
    C: float = float("nan")
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    complete: bool = True  # False in the partial results of an interrupted run
    n_grains: int = 0
    steps: int = 0
    engine: str = ""
    grain_steps_per_s: float = 0.0
    bytes_per_grain: float | None = None
    truncation: dict | None = None  # what a binding cutoff leaves out (None: every pair binds)
    dt: float = 0.0  # the step the settle mode ran at
    omega_dt: float = 0.0  # dt against the contact's time scale (taigran.timestep)

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        if len(self.L) > 60:  # a large batch: the fits only
            return "\n".join(self._fit_lines() + self.notes)

        def num(v, spec):
            return format(v, spec) if v is not None and v == v else "-"

        lines = [
            f"{'config':<22}{'strain':>11}{'L':>12}{'F (tension)':>15}{'F_left':>13}{'F_right':>13}"
            f"{'settled':>9}{'residual':>11}"
        ]
        for k in range(len(self.L)):
            cfg = self.system_config[k]
            cfg = cfg if len(cfg) <= 21 else cfg[:18] + "..."
            lines.append(
                f"{cfg:<22}{self.strain[k]:>11.3g}{self.L[k]:>12.7f}{num(self.F[k], '.7e'):>15}"
                f"{num(self.F_left[k], '.5e'):>13}{num(self.F_right[k], '.5e'):>13}"
                f"{'yes' if self.settled[k] else 'NO':>9}{num(self.residual[k], '.2e'):>11}"
            )
        return "\n".join(lines + self._fit_lines() + self.notes)

    def _fit_lines(self) -> list[str]:
        lines = []
        if self.n_grains > 15 and self.steps > 0:
            lines.append(f"{self.n_grains} grains per system, {self.engine}, {self.steps:,} steps, "
                         f"{self.grain_steps_per_s:.3g} grain-steps/s")  # fmt: skip
        for f in self.fits:
            y1 = "undefined (F constant)" if f["Y1"] is None else f"{f['Y1']:.6g}"
            cfg = f["config"] if len(f["config"]) <= 40 else f"{f['config'][:37]}..."
            slope = "-" if f["slope"] is None else f"{f['slope']:.6g}"
            r2 = "-" if f["r2"] is None else f"{f['r2']:.6f}"
            lines.append(f"{cfg}  C = {f['C']:.3f}  Y1 = {y1}  dF/dL = {slope}  R^2 = {r2}  [{self.settle_mode}]")
        return lines


@dataclass(frozen=True)
class Variant:
    """One configuration (and model) of a strain batch; every strain is applied to it."""

    config: str
    model: Model
    label: dict = field(default_factory=dict)


def default_variants(scene: Scene) -> list[Variant]:
    asm = scene.assembly
    if asm.concentration is not None:
        return [Variant(random_config(scene), scene.model)]
    if not asm.configs and not asm.config:
        lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
        return [Variant(format_config(np.full(lattice.n, A), lattice), scene.model)]
    return [Variant(c, scene.model) for c in (asm.configs or [asm.config])]


def random_config(scene: Scene) -> str:
    """Interstitials at round(C x interior) interior grains chosen by the seeded generator."""
    asm = scene.assembly
    lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
    types = np.full(lattice.n, A, dtype=np.int32)
    rng = np.random.default_rng(asm.seed)
    n_i = int(round(asm.concentration * lattice.interior.size))
    types[rng.choice(lattice.interior, n_i, replace=False)] = I
    return format_config(types, lattice)


def make_engine(scene: Scene, specs: list[SystemSpec], dt: float | None = None):
    """The small engine (systems in parallel) or, with a cutoff and many grains, the large one."""
    from .large import LargeSimulation, use_large

    i = scene.integrator
    dt = i.dt if dt is None else dt
    if use_large(specs[0].n, scene.model.cutoff):
        if i.events:
            raise InputError("integrator.events", True, f"false for {specs[0].n} grains (small systems only)")
        return LargeSimulation(specs, dt=dt, scheme=i.scheme, dt_check=i.dt_check)
    return Simulation(specs, dt=dt, scheme=i.scheme, dt_check=i.dt_check, events=i.events)


def _omega_dt(scene: Scene, dt: float) -> float:
    return timestep.advise(dt, scene.model.k_r, scene.model.mass, scene.integrator.scheme).omega_dt


def mode_dt(scene: Scene, mode: str) -> float:
    """The step a settle mode runs at: the paper's (protocol.paper_dt) in paper mode, else integrator.dt."""
    return scene.protocol.paper_dt if mode == "paper" else scene.integrator.dt


def strain_systems(scene: Scene, variants: list[Variant] | None = None) -> tuple[Lattice, list[SystemSpec]]:
    """One system per variant x strain, variants outer, in the order given."""
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    asm = scene.assembly
    lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
    variants = variants if variants is not None else default_variants(scene)
    ends = lattice.left | lattice.right
    hold = np.where(ends, CLAMP if proto.ends == "clamp" else HOLD_X, 0)
    end = np.where(lattice.left, LEFT_END, np.where(lattice.right, RIGHT_END, NOT_END))
    specs = []
    for k, var in enumerate(variants):
        field_name = "assembly.config" if not asm.configs else f"assembly.configs[{k}]"
        if proto.kind == "reproduce":
            field_name = f"protocol.configs[{k}]"
        try:
            types = parse_config(var.config, lattice, field_name)
        except InputError as exc:
            raise InputError(exc.field, exc.value, exc.valid, scene.source) from None
        for s in proto.strains:
            specs.append(
                SystemSpec(
                    strained_positions(lattice, s, proto.start),
                    types,
                    var.model,
                    hold=hold,
                    end=end,
                    label={**var.label, "config": var.config, "strain": float(s), "variant": k},
                )
            )
    return lattice, specs


@dataclass
class Measured:
    """Per-system end forces and settle status after one settle mode."""

    F: np.ndarray
    F_left: np.ndarray
    F_right: np.ndarray
    settled: np.ndarray
    settle_time: list
    settle_steps: np.ndarray
    residual: np.ndarray
    kinetic: np.ndarray
    status: list[str]
    error: Exception | None = None  # the first divergence, raised once the results are written
    engine: str = "Simulation"
    steps: int = 0  # steps taken by the furthest system
    grain_steps_per_s: float = 0.0  # over the stepping alone, all systems together
    bytes_per_grain: float | None = None


def settle_and_measure(
    scene: Scene,
    specs: list[SystemSpec],
    mode: str,
    observers: list[Attached] | None = None,
    resume: dict | None = None,
) -> Measured:
    """Run one batch in one settle mode (md, fire or paper) and measure F on the end columns.

    On Ctrl-C / SIGTERM it raises RunInterrupted carrying the batch's checkpoint and
    the measurement of the systems already finished (the others as null).
    """
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    dt = mode_dt(scene, mode)
    sim = make_engine(scene, specs, dt)
    if resume is not None and mode != "fire":
        sim.restore(resume)
    try:
        t0 = time.perf_counter()
        m = _settle(scene, sim, specs, mode, observers)
        run_s = time.perf_counter() - t0
        steps = sim.st.steps.to_numpy()
        m.engine = type(sim).__name__
        m.steps = int(steps.max())
        m.grain_steps_per_s = float(steps.sum() * sim.N / run_s) if run_s > 0 else 0.0
        m.bytes_per_grain = getattr(sim, "bytes_per_grain", None)
        return m
    except interrupts.RunInterrupted as exc:
        exc.state["partial"] = _measure(sim, proto, mode, dt, None, interrupted=True)
        raise


def _settle(scene: Scene, sim: Simulation, specs, mode: str, observers) -> Measured:
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    dt = mode_dt(scene, mode)
    criteria = SettleCriteria(proto.force_tol, proto.kinetic_tol, proto.check_every)
    fire = None
    if proto.steps > 0:  # throughput: a fixed number of steps, no settle checks
        drive(sim, proto.steps, None, observers, proto.chunk_steps, "strain (fixed steps)", raise_on_diverge=False)
    elif mode == "paper":
        steps = int(round(proto.t_paper / dt))
        drive(sim, steps, None, observers, proto.chunk_steps, "strain (paper, fixed t)", raise_on_diverge=False)
    elif mode == "md":
        steps = int(math.ceil(proto.t_final / dt))
        drive(sim, steps, criteria, observers, proto.chunk_steps, "strain (settling)", raise_on_diverge=False)
    else:
        from .large import LargeFire, LargeSimulation

        t_c = min(contact_time(s.model) for s in specs)
        minimiser = LargeFire if isinstance(sim, LargeSimulation) else Fire
        fire = minimiser(sim, dt_start=min(dt * 10, t_c / 10), dt_max=t_c / 10)
        fire.run(
            max_iter=int(math.ceil(proto.t_final / dt)),
            force_tol=proto.force_tol,
            chunk=proto.chunk_steps,
            on_chunk=_stop_if_requested,
        )
    return _measure(sim, proto, mode, dt, fire)


def _stop_if_requested(_fire) -> None:
    if interrupts.requested():
        raise interrupts.RunInterrupted({})  # FIRE takes seconds: a resume simply runs it again


def _measure(sim: Simulation, proto, mode: str, dt: float, fire, interrupted: bool = False) -> Measured:
    d = sim.diagnostics()
    if mode == "fire":
        settled = fire.converged if fire is not None else np.zeros(sim.B, bool)
        settle_steps = fire.iterations if fire is not None else np.zeros(sim.B, np.int64)
        settle_time = [None] * sim.B
        d.status = ["settled" if ok else "capped" for ok in settled]
    else:
        if mode == "md":
            settled = np.array([s == "settled" for s in d.status])
        else:
            settled = (d.residual < proto.force_tol) & (d.kinetic < proto.kinetic_tol)
        settle_steps = np.where(settled, d.steps, -1) if mode == "md" else d.steps
        settle_time = [float(t) if ok else None for t, ok in zip(d.steps * dt, settled, strict=True)]
    error = None
    try:
        sim.raise_if_diverged()
    except SimulationDiverged as exc:
        error = exc
    if interrupted:
        d.status = ["interrupted" if st in ("running", "capped") or mode == "fire" else st for st in d.status]
        if mode != "md":  # paper and fire systems are only done when the whole batch is
            settled = np.zeros(sim.B, bool)
    bad = np.array([st in ("diverged", "interrupted") for st in d.status])
    # A diverged system's numbers mean nothing: they are written as null, never as NaN or garbage.
    nan_if_bad = lambda a: np.where(bad, np.nan, a)  # noqa: E731
    return Measured(
        F=nan_if_bad((d.f_left - d.f_right) / 2),
        F_left=nan_if_bad(d.f_left),
        F_right=nan_if_bad(d.f_right),
        settled=settled,
        settle_time=settle_time,
        settle_steps=np.asarray(settle_steps),
        residual=nan_if_bad(d.residual),
        kinetic=nan_if_bad(d.kinetic),
        status=d.status,
        error=error,
    )


def fit_variants(lattice: Lattice, specs: list[SystemSpec], F: np.ndarray, A0: float) -> list[dict]:
    """One Eq. 15 fit per variant over its strains; diverged systems (F = NaN) drop out."""
    variant = np.array([s.label["variant"] for s in specs])
    L = np.array([lattice.L0 * (1 + s.label["strain"]) for s in specs])
    fits = []
    for v in dict.fromkeys(variant.tolist()):
        idx = np.flatnonzero(variant == v)
        analysis.check_lengths(L[idx])
        head = {"config": specs[idx[0]].label["config"], "C": concentration(specs[idx[0]].types)}
        ok = idx[np.isfinite(F[idx])]
        if np.unique(L[ok]).size < 2:
            empty = dict.fromkeys(("Y1", "slope", "intercept", "r2"))
            fits.append({**head, **empty, "L0": lattice.L0, "A0": A0, "n_points": int(ok.size)})
            continue
        fits.append({**head, **analysis.fit_modulus(L[ok], F[ok], lattice.L0, A0).to_dict()})
    return fits


def _unsettled_note(m: Measured, proto: StrainProtocol, mode: str) -> list[str]:
    notes = []
    n_div = sum(st == "diverged" for st in m.status)
    if n_div:
        notes.append(f"{mode}: {n_div} of {len(m.status)} systems DIVERGED: {m.error}")
    n_bad = int((~m.settled).sum()) - n_div
    if not n_bad:
        return notes
    return notes + [
        f"{mode}: {n_bad} of {m.settled.size} systems did not meet the settle tolerances "
        f"(residual < {proto.force_tol:g}, kinetic < {proto.kinetic_tol:g}); their F is not static."
    ]


def strain(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> StrainResult:
    """Set L_k = L0 (1 + s_k), settle every system of the batch, measure F_k, fit Y1 per configuration."""
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    start = time.perf_counter()
    lattice, specs = strain_systems(scene)
    try:
        m = settle_and_measure(scene, specs, proto.settle, observers, resume=(resume or {}).get("sim"))
    except interrupts.RunInterrupted as exc:
        exc.state["result"] = _strain_result(scene, lattice, specs, exc.state["partial"], start)
        exc.state["result"].complete = False
        raise
    return _strain_result(scene, lattice, specs, m, start)


def _strain_result(scene: Scene, lattice: Lattice, specs, m: Measured, start: float) -> StrainResult:
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    A0 = analysis.A0_PER_D2 * scene.model.diameter**2
    fits = fit_variants(lattice, specs, m.F, A0)
    strains = [s.label["strain"] for s in specs]
    first = fits[0]
    result = StrainResult(
        strain=strains,
        L=[lattice.L0 * (1 + s) for s in strains],
        F=m.F.tolist(),
        F_left=m.F_left.tolist(),
        F_right=m.F_right.tolist(),
        settled=m.settled.tolist(),
        settle_time=m.settle_time,
        settle_steps=[int(s) for s in m.settle_steps],
        residual=m.residual.tolist(),
        kinetic=m.kinetic.tolist(),
        system_config=[s.label["config"] for s in specs],
        status=m.status,
        fits=fits,
        settle_mode=proto.settle,
        L0=lattice.L0,
        A0=A0,
        Y1=first["Y1"],
        slope=first["slope"],
        intercept=first["intercept"],
        r2=first["r2"],
        config=first["config"],
        C=first["C"],
        wall_s=time.perf_counter() - start,
        notes=_unsettled_note(m, proto, proto.settle),
        n_grains=lattice.n,
        steps=m.steps,
        engine=m.engine,
        grain_steps_per_s=m.grain_steps_per_s,
        bytes_per_grain=m.bytes_per_grain,
        truncation=_truncation(scene, lattice),
        dt=(dt := mode_dt(scene, proto.settle)),
        omega_dt=_omega_dt(scene, dt),
    )
    result.error = m.error
    return result


def _truncation(scene: Scene, lattice: Lattice) -> dict | None:
    if scene.model.cutoff is None:
        return None
    from .large import truncation_report

    return truncation_report(scene.model, scene.model.cutoff, size=lattice.L0)


# ------------------------------------------------------------- reproduction
def fill_series(lattice: Lattice) -> list[str]:
    """C = 0, 1/N, 2/N, ...: interstitials fill the interior grains in grain order (the paper's Fig. 6)."""
    out = []
    types = np.full(lattice.n, A, dtype=np.int32)
    out.append(format_config(types, lattice))
    for g in lattice.interior:
        types[g] = I
        out.append(format_config(types, lattice))
    return out


def reproduction_variants(scene: Scene) -> list[Variant]:
    proto: ReproduceProtocol = scene.protocol  # type: ignore[assignment]
    asm = scene.assembly
    lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
    configs = list(proto.configs)
    if proto.series == "fill":
        configs += fill_series(lattice)
    for n in proto.n_interstitial:
        configs += enumerate_configs(lattice, n)
    configs = list(dict.fromkeys(configs))
    ratios = proto.k_ratios or [None]
    out = []
    for r in ratios:
        model = scene.model if r is None else dataclasses.replace(scene.model, k2=scene.model.k1 / r)
        ratio = r if r is not None else (model.k1 / model.k2 if model.k2 > 0 else math.inf)
        out += [Variant(c, model, {"k_ratio": ratio}) for c in configs]
    return out


@dataclass
class ReproduceResult:
    """One row per configuration (x k1/k2 ratio), with Y1 settled and in the paper's fixed-time mode."""

    rows: list[dict]
    figure: str
    strains: list[float]
    settle_mode: str
    L0: float
    A0: float
    convention: str = (
        "F is the tension (F_left - F_right) / 2 on the end columns; Y1 by Eq. 15 with L0 the lattice "
        "length and A0 = 2.5 D^2"
    )
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    complete: bool = True

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        has_ratio = len({r["k_ratio"] for r in self.rows}) > 1
        head = f"{'k1/k2':>8}  " if has_ratio else ""
        lines = [f"{head}{'config':<22}{'C':>7}{'Y1 settled':>13}{'Y1 paper':>13}{'settled':>9}{'residual':>11}"]
        shown = self.rows if len(self.rows) <= 40 else self.rows[:20] + self.rows[-5:]
        for r in shown:
            ratio = f"{r['k_ratio']:>8.3g}  " if has_ratio else ""
            y1 = "-" if r.get("Y1") is None else f"{r['Y1']:.5g}"
            y1p = "-" if r.get("Y1_paper") is None else f"{r['Y1_paper']:.5g}"
            ok = {True: "yes", False: "NO", None: "-"}[r.get("settled")]
            res = "-" if r.get("residual") is None else f"{r['residual']:.1e}"
            lines.append(f"{ratio}{r['config']:<22}{r['C']:>7.3f}{y1:>13}{y1p:>13}{ok:>9}{res:>11}")
        if len(shown) < len(self.rows):
            lines.insert(21, f"... {len(self.rows) - len(shown)} more rows in results.json ...")
        lines.append(self.convention)
        lines += self.notes
        return "\n".join(lines)


def reproduce(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> ReproduceResult:
    """Every configuration x ratio x strain as one batch per mode: the paper's fixed t = 50 and settled."""
    proto: ReproduceProtocol = scene.protocol  # type: ignore[assignment]
    start = time.perf_counter()
    variants = reproduction_variants(scene)
    lattice, specs = strain_systems(scene, variants)
    A0 = analysis.A0_PER_D2 * scene.model.diameter**2
    rows = [{"config": v.config, "C": concentration(parse_config(v.config, lattice)), **v.label} for v in variants]
    notes = []
    error = None
    done = 0
    if resume:  # modes finished before the interruption are not run again
        done = resume["meta"]["modes_done"]
        rows, notes = resume["meta"]["rows"], resume["meta"]["notes"]
    for index, mode in enumerate(proto.modes):
        if index < done:
            continue
        settle = "paper" if mode == "paper" else proto.settle
        try:
            m = settle_and_measure(scene, specs, settle, observers, resume=resume.get("sim") if resume else None)
        except interrupts.RunInterrupted as exc:
            exc.state["meta"] = {"modes_done": index, "rows": rows, "notes": notes}
            exc.state["result"] = ReproduceResult(
                rows, proto.figure, list(proto.strains), proto.settle, lattice.L0, A0, complete=False
            )
            raise
        resume = None
        fits = fit_variants(lattice, specs, m.F, A0)
        variant = np.array([s.label["variant"] for s in specs])
        suffix = "_paper" if mode == "paper" else ""
        for k, (row, fit) in enumerate(zip(rows, fits, strict=True)):
            sel = variant == k
            row["Y1" + suffix] = fit["Y1"]
            row["slope" + suffix] = fit["slope"]
            row["r2" + suffix] = fit["r2"]
            row["settled" + suffix] = bool(m.settled[sel].all())
            row["residual" + suffix] = float(np.max(m.residual[sel]))
            row["F" + suffix] = m.F[sel].tolist()
        notes += _unsettled_note(m, proto, settle)
        error = error or m.error
    result = ReproduceResult(
        rows=rows,
        figure=proto.figure,
        strains=list(proto.strains),
        settle_mode=proto.settle,
        L0=lattice.L0,
        A0=A0,
        wall_s=time.perf_counter() - start,
        notes=notes,
    )
    result.error = error
    return result


PROTOCOL_RUNNERS = {"collide": collide, "strain": strain, "reproduce": reproduce}
