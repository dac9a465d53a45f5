"""Experiments built on the engine: the head-on collision and the strain experiment.

Protocols know nothing of files or screens: they take a validated scene and
observers, and return plain results.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from . import analysis
from .config import CollideProtocol, Scene, StrainProtocol
from .errors import InputError
from .lattice import Lattice, concentration, parse_config
from .minimize import Fire
from .model import A, Model, collision_analytic, contact_time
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
        sim.advance(step_chunk, settle)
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


def collide(scene: Scene, observers: list[Attached] | None = None) -> CollideResult:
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
        specs.append(
            SystemSpec(x, np.array([A, A]), model, velocities=np.array([[v / 2, 0.0], [-v / 2, 0.0]]))
        )
    sim = Simulation(specs, dt=dt, scheme=scene.integrator.scheme)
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

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        lines = [
            f"{'config':<22}{'strain':>11}{'L':>12}{'F (tension)':>15}{'F_left':>13}{'F_right':>13}"
            f"{'settled':>9}{'residual':>11}"
        ]
        for k in range(len(self.L)):
            lines.append(
                f"{self.system_config[k]:<22}{self.strain[k]:>11.3g}{self.L[k]:>12.7f}{self.F[k]:>15.7e}"
                f"{self.F_left[k]:>13.5e}{self.F_right[k]:>13.5e}{'yes' if self.settled[k] else 'NO':>9}"
                f"{self.residual[k]:>11.2e}"
            )
        for f in self.fits:
            y1 = "undefined (F constant)" if f["Y1"] is None else f"{f['Y1']:.6g}"
            lines.append(
                f"{f['config']}  C = {f['C']:.3f}  Y1 = {y1}  dF/dL = {f['slope']:.6g}  R^2 = {f['r2']:.6f}"
                f"  [{self.settle_mode}]"
            )
        lines += self.notes
        return "\n".join(lines)


def strain_systems(scene: Scene) -> tuple[Lattice, list[SystemSpec]]:
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    asm = scene.assembly
    lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
    configs = asm.configs or [asm.config]
    ends = lattice.left | lattice.right
    hold = np.where(ends, CLAMP if proto.ends == "clamp" else HOLD_X, 0)
    end = np.where(lattice.left, LEFT_END, np.where(lattice.right, RIGHT_END, NOT_END))
    specs = []
    for k, cfg in enumerate(configs):
        field_name = "assembly.config" if not asm.configs else f"assembly.configs[{k}]"
        try:
            types = parse_config(cfg, lattice, field_name)
        except InputError as exc:
            raise InputError(exc.field, exc.value, exc.valid, scene.source) from None
        for s in proto.strains:
            specs.append(
                SystemSpec(
                    strained_positions(lattice, s, proto.start),
                    types,
                    scene.model,
                    hold=hold,
                    end=end,
                    label={"config": cfg, "strain": float(s)},
                )
            )
    return lattice, specs


def strain(scene: Scene, observers: list[Attached] | None = None) -> StrainResult:
    """Set L_k = L0 (1 + s_k), settle every system of the batch, measure F_k, fit Y1 per configuration."""
    proto: StrainProtocol = scene.protocol  # type: ignore[assignment]
    lattice, specs = strain_systems(scene)
    dt = scene.integrator.dt
    start = time.perf_counter()
    sim = Simulation(specs, dt=dt, scheme=scene.integrator.scheme)
    criteria = SettleCriteria(proto.force_tol, proto.kinetic_tol, proto.check_every)
    notes = []
    if proto.settle == "paper":
        steps = int(round(proto.t_paper / dt))
        drive(sim, steps, None, observers, proto.chunk_steps, label="strain (paper, fixed t)")
    elif proto.settle == "md":
        steps = int(math.ceil(proto.t_final / dt))
        drive(sim, steps, criteria, observers, proto.chunk_steps, label="strain (settling)")
    else:
        t_c = contact_time(scene.model)
        fire = Fire(sim, dt_start=dt * 10, dt_max=t_c / 10)
        fire.run(
            max_iter=int(math.ceil(proto.t_final / dt)), force_tol=proto.force_tol, chunk=proto.chunk_steps
        )
    d = sim.diagnostics()
    if proto.settle == "fire":
        settled = fire.converged
        settle_steps = fire.iterations
        settle_time = [None] * sim.B
    else:
        if proto.settle == "md":
            settled = np.array([s == "settled" for s in d.status])
        else:
            settled = (d.residual < proto.force_tol) & (d.kinetic < proto.kinetic_tol)
        settle_steps = np.where(settled, d.steps, -1) if proto.settle == "md" else d.steps
        settle_time = [float(t) if ok else None for t, ok in zip(d.steps * dt, settled, strict=True)]
    if not settled.all():
        notes.append(
            f"{int((~settled).sum())} of {sim.B} systems did not meet the settle tolerances "
            f"(residual < {proto.force_tol:g}, kinetic < {proto.kinetic_tol:g}); their F is not static."
        )
    F = (d.f_left - d.f_right) / 2
    strains = [s.label["strain"] for s in specs]
    L = [lattice.L0 * (1 + s) for s in strains]
    cfgs = [s.label["config"] for s in specs]
    A0 = analysis.A0_PER_D2 * scene.model.diameter**2
    fits = []
    for cfg in dict.fromkeys(cfgs):
        idx = [k for k, c in enumerate(cfgs) if c == cfg]
        fit = analysis.fit_modulus(np.array(L)[idx], F[idx], lattice.L0, A0)
        types = specs[idx[0]].types
        fits.append({"config": cfg, "C": concentration(types), **fit.to_dict()})
    first = fits[0]
    return StrainResult(
        strain=strains,
        L=L,
        F=F.tolist(),
        F_left=d.f_left.tolist(),
        F_right=d.f_right.tolist(),
        settled=settled.tolist(),
        settle_time=settle_time,
        settle_steps=[int(s) for s in settle_steps],
        residual=d.residual.tolist(),
        kinetic=d.kinetic.tolist(),
        system_config=cfgs,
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
        notes=notes,
    )


PROTOCOL_RUNNERS = {"collide": collide, "strain": strain}
