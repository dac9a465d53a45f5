"""The cycle experiment: the strip strained quasi-statically up and down between two strains, for a number of
cycles, settled at every increment from the state the last one left (never from the lattice: a contact's
tangential history carries over).

Every configuration is one system of one engine, started as the pull starts it
(:func:`taigran.protocols.pull.start_systems`: its free-ended rest length, ``protocol.origin = "rest"``, or the
touching lattice). The path (``cycle_path``) goes from strain 0 to ``protocol.strain_min``, then per cycle up to
``protocol.strain_max`` and back down in ``protocol.increments`` equal steps each way. Each step moves the end
columns as the pull does (``protocol.move``: every x scaled about the left column, or the right column only; the
positions are set, so the jump stores no tangential displacement, the settle after it does), zeroes every
velocity, and settles: by damped MD to the force and kinetic tolerances (``protocol.settle = "md"``,
the one settle that moves the angles: needed with a tangential law) or by FIRE (``"fire"``, frictionless models).
F = (F_left - F_right) / 2 is measured at each settled point.

At a set rate (``protocol.rate`` > 0, with ``protocol.move = "end"``) only the start point (strain_min) is settled,
as above; from there MD runs throughout, the left end column held and the right one moved at a constant speed along
each leg of the same path (``rate`` of the start length per unit time, reversed at each turning point;
:meth:`taigran.engine.Engine.move_held`), and F and L are sampled at ``protocol.increments`` evenly spaced points a
branch (:func:`rate_schedule`: whole steps, so the rate run is at most ``rate``, and reported). The loop's area
then holds what the dashpots take at that rate too.

Per cycle (``summarise_cycles``): the loading and unloading moduli (Eq. 15 fitted on each branch, its turning
point included), the hysteresis, the loop integral of F dL over the cycle (the work the ends did on the strip:
what it dissipated), that loop over its bounding box (F range times L range), F at the cycle's end less F at its
start, and the residual strain: the strain from the loading branch's fitted line to the unloading branch's at the
cycle's starting force (strain control brings L back; the force is what does not come back, and the residual
strain is where the unloaded strip would rest at it).
"""

from __future__ import annotations

import math
import time
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import analysis, interrupts, io
from ..config import MAX_I32, ProtocolSection, Scene
from ..engine import Fire, SettleCriteria, SystemSpec
from ..errors import InputError
from ..lattice import Lattice
from ..observers import Attached
from ..run import announce, drive
from ..validators import at_least, choice, positive
from .base import ProtocolSpec
from .pull import (
    _Compiled,
    _contacts,
    _length,
    _stretch,
    check_named_configs,
    dash_or,
    end_columns,
    place,
    pull_variants,
    rest_settle,
    started_systems,
)
from .settle import fire_for, make_engine
from .strain import F32_FIRE_FORCE_TOL, F32_TOLS, StrainProtocol


@dataclass
class CycleProtocol(ProtocolSection):
    kind: str = "cycle"
    FRICTION: typing.ClassVar[bool] = True  # with friction it settles by MD, which turns the grains
    origin: str = "rest"  # rest: from each system's rest length | lattice: from the touching lattice L0
    strain_min: float = 0.0  # the cycles' lower strain, of the start length
    strain_max: float = 4e-4  # ... and their upper one
    cycles: int = 2
    increments: int = 8  # settled steps a branch (loading or unloading)
    settle: str = "md"  # md: damped MD (moves the angles) | fire: FIRE (frictionless models)
    move: str = "affine"  # affine: scale every x | end: move the right end column only
    ends: str = "hold_x"  # hold_x | clamp
    force_tol: float = 1e-7
    kinetic_tol: float = 1e-14  # md: the kinetic energy per grain below which (with force_tol) a system settled
    check_every: int = 100  # md: steps between settle checks
    t_final: float = 5000.0  # cap per settle: t_final / integrator.dt steps (iterations)
    chunk_steps: int = 20000
    rate: float = 0.0  # 0: quasi-static, settled at every point | > 0: MD, the right end at this strain rate

    def validate(self, src):
        if not (isinstance(self.rate, (int, float)) and math.isfinite(self.rate) and self.rate >= 0):
            raise InputError("protocol.rate", self.rate, "a strain rate >= 0 (0: quasi-static settles)", src)
        choice(self, "origin", ("rest", "lattice"), src)
        choice(self, "settle", ("md", "fire"), src)
        choice(self, "move", ("affine", "end"), src)
        choice(self, "ends", ("hold_x", "clamp"), src)
        for name in ("force_tol", "kinetic_tol", "t_final"):
            positive(self, name, src)
        for name in ("strain_min", "strain_max"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and -0.5 < value < 0.5):
                raise InputError(f"protocol.{name}", value, "a strain between -0.5 and 0.5", src)
        if not self.strain_min < self.strain_max:
            raise InputError("protocol.strain_max", self.strain_max,
                             f"above protocol.strain_min ({self.strain_min:g})", src)  # fmt: skip
        for name, least in (("cycles", 1), ("increments", 1), ("check_every", 1), ("chunk_steps", 1)):
            at_least(self, name, least, src)
            if getattr(self, name) > MAX_I32:
                raise InputError(f"protocol.{name}", getattr(self, name), f"at most {MAX_I32}", src)

    def batch_shape(self, scene: Scene) -> tuple[int, int]:
        """One system per configuration."""
        asm = scene.assembly
        return len(pull_variants(scene)), Lattice(asm.columns, asm.rows, scene.model.diameter).n

    def stages(self, scene: Scene) -> list:
        """The rest stage (origin = "rest"), then one settle per point of the path, capped at t_final."""
        from ..estimate import Stage, fire_iterations, rest_stage

        b, n = self.batch_shape(scene)
        stages = rest_stage(scene, b, self.origin == "rest")
        points = len(cycle_path(self))
        if self.rate > 0:
            steps = (points - 1) * rate_schedule(self, scene.integrator.dt)
            cap = math.ceil(self.t_final / scene.integrator.dt)
            typical = min(cap, fire_iterations(scene)) if self.settle == "fire" else None
            return [*stages, Stage("cycle (the start point settled)", b, n, cap, scene.model.cutoff, True, typical),
                    Stage("cycle (MD at a set rate)", b, n, steps, scene.model.cutoff, samples=points)]  # fmt: skip
        cap = math.ceil(self.t_final / scene.integrator.dt)
        typical = min(cap, fire_iterations(scene)) if self.settle == "fire" else None
        label = f"cycle ({self.settle.upper()} settle per increment)"
        return [*stages, Stage(label, b, n, points * cap, scene.model.cutoff, True,
                               None if typical is None else points * typical)]  # fmt: skip

    def validate_scene(self, scene: Scene) -> None:
        m = scene.model
        if self.rate > 0:
            if self.move != "end":
                raise InputError("protocol.move", self.move, '"end" with protocol.rate > 0 (MD moves the held right '
                                 "end column at the rate; the interior follows)", scene.source)  # fmt: skip
            if (len(cycle_path(self)) - 1) * rate_schedule(self, scene.integrator.dt) > MAX_I32:
                raise InputError("protocol.rate", self.rate, f"a rate whose cycles take at most {MAX_I32} steps of "
                                 "integrator.dt", scene.source)  # fmt: skip
            # the end moves by rate L dt a step, added to its x in the fields' precision: in float32 a step below a
            # thousandth of L's last place would round away (the end stands still) or move unevenly
            if scene.backend.precision == "f32" and self.rate * scene.integrator.dt < F32_RATE_STEP:
                raise InputError("protocol.rate", self.rate, f"a rate x integrator.dt of at least {F32_RATE_STEP:g} "
                                 "with backend.precision = f32 (float32 rounds a smaller step of the end away; "
                                 "f64 takes any rate)", scene.source)  # fmt: skip
        if self.settle == "fire" and m.rotates:
            raise InputError("protocol.settle", self.settle,
                             "md with a tangential law (model.tangential): FIRE does not move the grains' angles",
                             scene.source)  # fmt: skip
        if self.settle == "md" and not m.has_dashpot:
            valid = "fire without a dashpot (model.k_v = 0): undamped MD never settles"
            if m.rotates:
                valid = "model.k_v > 0 with a tangential law: undamped MD never settles, and FIRE does not turn grains"
            raise InputError("protocol.settle", self.settle, valid, scene.source)
        if scene.backend.precision == "f32":  # (the rest stage settles by FIRE too)
            if self.force_tol < F32_FIRE_FORCE_TOL:
                raise InputError("protocol.force_tol", self.force_tol,
                                 f">= {F32_FIRE_FORCE_TOL:g} with backend.precision = f32 (the settles stall above "
                                 "float32's round-off)", scene.source)  # fmt: skip
            if self.settle == "md" and self.kinetic_tol < F32_TOLS["kinetic_tol"]:
                raise InputError("protocol.kinetic_tol", self.kinetic_tol,
                                 f">= {F32_TOLS['kinetic_tol']:g} with backend.precision = f32 (float32's round-off "
                                 "keeps the grains moving below it)", scene.source)  # fmt: skip
        check_named_configs(scene)

    def as_strain(self) -> StrainProtocol:
        """The settle fields as the strain protocol has them (the rest stage reads those)."""
        return rest_settle(self)


def cycle_path(proto: CycleProtocol) -> list[tuple[float, int, str]]:
    """The strains the cycle settles at, in order, each with its cycle and branch: ("start", at strain_min: the
    first point, reached from the start state's strain 0), then per cycle ``increments`` loading points up to
    strain_max and as many unloading ones back to strain_min (the turning points exact)."""
    n = proto.increments
    path = [(float(proto.strain_min), 0, "start")]
    up = np.linspace(proto.strain_min, proto.strain_max, n + 1)  # (its ends exact: the turning points)
    for c in range(proto.cycles):
        path += [(float(s), c, "loading") for s in up[1:]]
        path += [(float(s), c, "unloading") for s in up[::-1][1:]]
    return path


# The least rate x dt (the end's step over L) a float32 run takes: a thousand float32 ulps of L (2^-23 = 1.2e-7)
F32_RATE_STEP = 1e3 * 2.0**-23


def rate_schedule(proto: CycleProtocol, dt: float) -> int:
    """At a set rate: the steps between two points of a branch (whole steps: a branch's strain over ``increments``
    samples at ``rate``, rounded up)."""
    leg = proto.strain_max - proto.strain_min
    return max(1, math.ceil(leg / (proto.rate * dt * proto.increments) - 1e-9))


def settler(scene: Scene, sim) -> Fire | None:
    """The minimiser that settles a point (``protocol.settle = "fire"``), or None: damped MD."""
    proto: CycleProtocol = scene.protocol  # type: ignore[assignment]
    return fire_for(sim, scene.integrator.dt, proto.force_tol) if proto.settle == "fire" else None


def settle_point(scene: Scene, sim, fire: Fire | None, observers, label: str):
    """Settle every system from where it is, by ``fire`` or by damped MD to the force and kinetic tolerances, each
    capped at t_final; (whether each settled, the diagnostics after). A resume settles the point again."""
    proto: CycleProtocol = scene.protocol  # type: ignore[assignment]
    dt = scene.integrator.dt
    cap = int(math.ceil(proto.t_final / dt))
    with interrupts.redone_on_resume():  # a resume settles the point again from the accepted state
        if fire is not None:
            fire.restart()
            drive(fire, cap, None, observers, proto.chunk_steps, label)
        else:
            criteria = SettleCriteria(proto.force_tol, proto.kinetic_tol, proto.check_every, None)
            sim.rearm()
            drive(
                sim, sim.steps + cap, criteria, observers, proto.chunk_steps, label, raise_on_diverge=False
            )  # fmt: skip (each system's own t_final from its own count)
    if fire is not None:
        fire.finish()
        return np.asarray(fire.converged, bool), sim.diagnostics()
    d = sim.diagnostics()
    return np.array([status == "settled" for status in d.status]), d


def curves_from(meta: dict) -> list[CycleCurve]:
    """The curves a checkpoint's meta holds (its JSON wrote a diverged system's NaN points as null)."""
    curves = [CycleCurve(**c) for c in meta["curves"]]
    for c in curves:
        c.F = [math.nan if f is None else f for f in c.F]
        c.L = [math.nan if v is None else v for v in c.L]
    return curves


@dataclass
class CycleCurve:
    """Every settled point of one system, in the path's order."""

    strain: list[float] = field(default_factory=list)
    L: list[float] = field(default_factory=list)
    F: list[float] = field(default_factory=list)
    contacts: list[int] = field(default_factory=list)
    converged: list[bool] = field(default_factory=list)
    cycle: list[int] = field(default_factory=list)
    branch: list[str] = field(default_factory=list)


def cycle_systems(
    scene: Scene,
    specs: list[SystemSpec],
    observers: list[Attached] | None = None,
    resume: dict | None = None,
) -> tuple[list[CycleCurve], list[float], int]:
    """Take every system of ``specs`` (held end columns, ``end`` marking them) along ``cycle_path`` from its
    given positions, as the module docstring says. Returns each system's curve, its start length L_start and
    the points settled.

    ``resume``: {"meta": the loop's state, "sim": the accepted positions ``cycle_x`` and, settling by MD, the
    engine's checkpoint after the last point (``cycle_sim_*``)} of an interrupted cycle of the same systems. On
    Ctrl-C it raises RunInterrupted with that state; the point in flight is settled again.
    """
    proto: CycleProtocol = scene.protocol  # type: ignore[assignment]
    if proto.rate > 0:
        return cycle_at_rate(scene, specs, observers, resume)
    B = len(specs)
    lefts, rights, diams = end_columns(specs)
    x_acc = np.array([np.asarray(s.positions, float) for s in specs])
    L_start = [_length(x_acc[b], lefts[b], rights[b]) for b in range(B)]
    path = cycle_path(proto)
    curves = [CycleCurve() for _ in range(B)]
    k = 0  # the next point of the path
    accepted: dict | None = None  # MD: the engine's checkpoint after the last point
    meta = (resume or {}).get("meta") or {}
    if meta.get("stage") == "cycle":
        x_acc = np.asarray(resume["sim"]["cycle_x"], float)
        curves = curves_from(meta)
        k, L_start = int(meta["k"]), [float(v) for v in meta["L_start"]]
        kept = {key.removeprefix("cycle_sim_"): v for key, v in resume["sim"].items() if key.startswith("cycle_sim_")}
        accepted = kept or None
    diverged = np.array([not np.isfinite(np.asarray(c.F, float)).all() for c in curves], bool)
    sim = make_engine(scene, specs, scene.integrator.dt, energy_guard=None)  # (each step puts in energy)
    if accepted is not None:
        sim.restore(accepted)
    fire = settler(scene, sim)

    def state() -> dict:
        meta = {"stage": "cycle", "k": k, "curves": [asdict(c) for c in curves], "L_start": list(L_start)}
        sim_state = {"cycle_x": x_acc.copy()}
        if accepted is not None:
            sim_state.update({f"cycle_sim_{key}": v for key, v in accepted.items()})
        return {"sim": sim_state, "meta": meta}

    if observers:
        announce(observers, f"cycle ({len(path)} settles, {B} systems)", B, "iteration" if fire else "step")
    first = True
    while k < len(path):
        s, cycle, branch = path[k]
        s_from = path[k - 1][0] if k > 0 else 0.0
        trial = np.array([
            _stretch(x_acc[b], lefts[b], rights[b], L_start[b] * (1 + s_from), L_start[b] * (1 + s), proto.move)
            for b in range(B)
        ])  # fmt: skip
        place(sim, trial)
        label = f"cycle (point {k + 1} of {len(path)}, {branch} {cycle + 1})"
        watching = observers if first else [_Compiled(a) for a in observers or []]
        try:
            ok, d = settle_point(scene, sim, fire, watching, label)
        except interrupts.RunInterrupted as exc:
            exc.state.update(state())
            raise
        first = False
        F = (d.f_left - d.f_right) / 2
        x_new = sim.positions()
        for b in range(B):  # a diverged system keeps its last settled state; its points after it are NaN
            diverged[b] |= d.status[b] == "diverged" or not bool(np.isfinite(x_new[b]).all())
            if diverged[b]:
                F[b] = np.nan
            else:
                x_acc[b] = x_new[b]
        for b, c in enumerate(curves):
            c.strain.append(s)
            c.L.append(math.nan if diverged[b] else _length(x_acc[b], lefts[b], rights[b]))
            c.F.append(float(F[b]))
            c.contacts.append(_contacts(x_acc[b], diams[b]))
            c.converged.append(bool(ok[b]))
            c.cycle.append(cycle)
            c.branch.append(branch)
        k += 1
        if fire is None:
            accepted = sim.checkpoint()
    return curves, L_start, k


def cycle_at_rate(
    scene: Scene,
    specs: list[SystemSpec],
    observers: list[Attached] | None = None,
    resume: dict | None = None,
) -> tuple[list[CycleCurve], list[float], int]:
    """``cycle_systems`` at a set rate (module docstring): the start point settled as the quasi-static path settles
    it, then one MD run, the right end column's speed set at each leg, a point sampled every ``rate_schedule`` steps
    of each system's own count. ``resume``: {"meta": the points so far, "sim": the engine's checkpoint where it
    stopped}; the run goes on to the next point's step (the schedule is fixed in steps from the start point's)."""
    proto: CycleProtocol = scene.protocol  # type: ignore[assignment]
    B, dt = len(specs), scene.integrator.dt
    lefts, rights, diams = end_columns(specs)
    path = cycle_path(proto)
    every = rate_schedule(proto, dt)
    L_start = [_length(np.asarray(sp.positions, float), lefts[b], rights[b]) for b, sp in enumerate(specs)]
    curves, k = [CycleCurve() for _ in range(B)], 0
    meta = (resume or {}).get("meta") or {}
    again = meta.get("stage") == "cycle_rate"
    sim = make_engine(scene, specs, dt, energy_guard=None)  # (the moving end does work)
    diverged = np.zeros(B, bool)

    def record(s: float, cyc: int, branch: str, ok: np.ndarray, d) -> None:
        F = (d.f_left - d.f_right) / 2
        x = sim.positions()
        for b, c in enumerate(curves):
            diverged[b] |= d.status[b] == "diverged" or not bool(np.isfinite(x[b]).all())
            c.strain.append(s)
            c.L.append(math.nan if diverged[b] else _length(x[b], lefts[b], rights[b]))
            c.F.append(math.nan if diverged[b] else float(F[b]))
            c.contacts.append(0 if diverged[b] else _contacts(x[b], diams[b]))
            c.converged.append(bool(ok[b]) and not diverged[b])
            c.cycle.append(cyc)
            c.branch.append(branch)

    def leg_speed(j: int) -> None:
        """Set the right end column moving along the leg that ends at point j (the integrator starts afresh)."""
        velocity = np.zeros((B, specs[0].n, 2))
        for b in range(B):
            velocity[b, rights[b], 0] = (path[j][0] - path[j - 1][0]) * L_start[b] / (every * dt)
        sim.move_held(velocity)

    base = np.zeros(B, np.int64)  # each system's step at the start point, from which the schedule counts
    if again:
        curves = curves_from(meta)
        k, L_start, base = int(meta["k"]), [float(v) for v in meta["L_start"]], np.asarray(meta["base"], np.int64)
        diverged[:] = [not np.isfinite(np.asarray(c.F, float)).all() for c in curves]
        if k > 0:
            sim.restore(resume["sim"])  # mid-leg: the end's speed is in the state
    if observers:
        announce(observers, f"cycle (MD at strain rate {proto.rate:g}, {B} systems)", B,
                 "iteration" if proto.settle == "fire" and k == 0 else "step")  # fmt: skip
    later = [_Compiled(a) for a in observers or []]  # the drives after the first: their kernels are compiled

    def state(exc_state: dict) -> None:
        exc_state["meta"] = {"stage": "cycle_rate", "k": k, "curves": [asdict(c) for c in curves],
                             "L_start": list(L_start), "base": base.tolist()}  # fmt: skip
        if k == 0:  # in the start point's settle, which a resume runs again: from the start positions
            exc_state["sim"] = {"cycle_x": np.array([np.asarray(sp.positions, float) for sp in specs])}

    if k == 0:  # the start point, settled (FIRE or MD) at strain_min as the quasi-static path's first point
        x = np.array([_stretch(np.asarray(sp.positions, float), lefts[b], rights[b], L_start[b],
                               L_start[b] * (1 + path[0][0]), "end") for b, sp in enumerate(specs)])  # fmt: skip
        place(sim, x)
        try:
            ok, d = settle_point(scene, sim, settler(scene, sim), observers, "cycle (the start point, settled)")
        except interrupts.RunInterrupted as exc:
            state(exc.state)
            raise
        base = np.asarray(sim.steps, np.int64).copy()
        record(*path[0], ok, d)
        k = 1
        leg_speed(1)
    while k < len(path):
        s, cyc, branch = path[k]
        sim.rearm()  # (each drive stops its systems capped at the point's step)
        try:
            drive(sim, base + (k * every), None, later, proto.chunk_steps, f"cycle (MD, {branch} {cyc + 1})",
                  raise_on_diverge=False)  # fmt: skip
        except interrupts.RunInterrupted as exc:
            state(exc.state)
            raise
        record(s, cyc, branch, np.ones(B, bool), sim.diagnostics())
        k += 1
        if k < len(path) and path[k][2] != branch:  # a turning point: the end reverses
            leg_speed(k)
    return curves, L_start, k


def summarise_cycles(curve: CycleCurve, increments: int, L0: float, A0: float) -> list[dict]:
    """Each complete cycle's numbers (module docstring); ``curve`` starts at the path's start point."""
    strain, L, F = (np.asarray(getattr(curve, name), float) for name in ("strain", "L", "F"))
    L_start = L[0] / (1 + strain[0])  # (the path's first point: L_start (1 + strain_min))
    n, out = increments, []
    for c in range(max(0, (len(F) - 1) // (2 * n))):
        i0 = c * 2 * n
        load, unload = slice(i0, i0 + n + 1), slice(i0 + n, i0 + 2 * n + 1)
        loop = slice(i0, i0 + 2 * n + 1)
        if not np.isfinite(F[loop]).all():  # a system that diverged: no numbers from its later cycles
            keys = ("Y_loading", "Y_unloading", "r2_loading", "r2_unloading", "hysteresis", "hysteresis_relative",
                    "F_start", "F_residual", "residual_strain")  # fmt: skip
            out.append({"cycle": c, **dict.fromkeys(keys), "all_converged": False})
            continue
        area = float(np.trapezoid(F[loop], L[loop]))
        box = float(np.ptp(F[loop]) * np.ptp(L[loop]))
        fits = {name: analysis.fit_modulus(L[part], F[part], L0, A0) for name, part in
                (("loading", load), ("unloading", unload))}  # fmt: skip
        out.append({
            "cycle": c,
            "Y_loading": fits["loading"].Y1,
            "Y_unloading": fits["unloading"].Y1,
            "r2_loading": fits["loading"].r2,
            "r2_unloading": fits["unloading"].r2,
            "hysteresis": area,
            "hysteresis_relative": area / box if box > 0 else None,
            "F_start": float(F[i0]),
            "F_residual": float(F[i0 + 2 * n] - F[i0]),
            "residual_strain": _between(fits["loading"], fits["unloading"], F[i0], L_start),
            "all_converged": bool(all(curve.converged[loop])),
        })  # fmt: skip
    return out


def _between(up: analysis.ModulusFit, down: analysis.ModulusFit, F0: float, L_start: float) -> float | None:
    """The strain from the loading line to the unloading one at force F0 (the fits' F = slope L + intercept), None
    where either is flat."""
    if up.slope == 0 or down.slope == 0:
        return None
    return float(((F0 - down.intercept) / down.slope - (F0 - up.intercept) / up.slope) / L_start)


@dataclass
class CycleResult:
    """Per configuration: its settled points (``curves``) and its cycles' numbers (``systems``)."""

    systems: list[dict]
    curves: list[dict]
    origin: str
    settle: str
    move: str
    strain_min: float
    strain_max: float
    cycles: int
    increments: int
    L0: float
    A0: float
    points: int = 0
    rate: float = 0.0  # the rate asked for (0: quasi-static settles) ...
    rate_run: float | None = None  # ... and the one run (whole steps a point: at most rate)
    wall_s: float = 0.0
    complete: bool = True
    notes: list[str] = field(default_factory=list)
    conventions: str = (
        "at a set rate the points are MD samples, not settles (converged: the system had not diverged); "
        "strain = L / L_start - 1, L the end columns' x distance, L_start each system's start length (its rest "
        "length, origin = rest, or L0); F = (F_left - F_right) / 2, the tension; Y_loading, Y_unloading = Eq. 15 "
        "fitted on each branch, its turning point included; hysteresis = the loop integral of F dL over the cycle "
        "(the trapezoid rule on the settled points: > 0 where the strip dissipated); hysteresis_relative = that "
        "over the loop's F range times its L range; F_residual = F at the cycle's end less F at its start; "
        "residual_strain = the strain from the loading branch's fitted line F(s) to the unloading branch's at F_start."
    )

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        num = dash_or
        lines = [f"{'config':<24}{'cycle':>6}{'Y_load':>10}{'Y_unload':>10}{'hysteresis':>12}{'relative':>10}"
                 f"{'F_residual':>12}{'res. strain':>12}"]  # fmt: skip
        for sy in self.systems:
            cfg = sy["config"] if len(sy["config"]) <= 23 else sy["config"][:20] + "..."
            for cy in sy["cycles"]:
                lines.append(
                    f"{cfg:<24}{cy['cycle'] + 1:>6}{num(cy['Y_loading'], '.5g'):>10}{num(cy['Y_unloading'], '.5g'):>10}"
                    f"{num(cy['hysteresis'], '.3e'):>12}{num(cy['hysteresis_relative'], '.2e'):>10}"
                    f"{num(cy['F_residual'], '.2e'):>12}{num(cy['residual_strain'], '.2e'):>12}"
                )
        how = (f"settled steps a branch ({self.settle})" if not self.rate else
               f"points a branch, MD at strain rate {self.rate_run:.4g}")  # fmt: skip
        lines.append(f"strain {self.strain_min:g} .. {self.strain_max:g} of each start length, {self.increments} "
                     f"{how}, {self.points} points")  # fmt: skip
        return "\n".join(lines + self.notes)

    def write(self, out_dir: Path, scene: Scene) -> None:
        """cycle.csv (every settled point), cycles.csv (each cycle's numbers) and, unless output.plot = false,
        cycle.png."""
        names = ("strain", "L", "F", "contacts", "converged", "cycle", "branch")
        cols: dict[str, list] = {"system": [], "config": [], **{name: [] for name in names}}
        for b, (sy, c) in enumerate(zip(self.systems, self.curves, strict=True)):
            for j in range(len(c["F"])):
                cols["system"].append(b)
                cols["config"].append(sy["config"])
                for name in names:
                    cols[name].append(c[name][j])
        io.write_csv(out_dir / "cycle.csv", cols)
        keys = ("cycle", "Y_loading", "Y_unloading", "hysteresis", "hysteresis_relative", "F_start", "F_residual",
                "residual_strain", "all_converged")  # fmt: skip
        per: dict[str, list] = {"system": [], "config": [], **{key: [] for key in keys}}
        for b, sy in enumerate(self.systems):
            for cy in sy["cycles"]:
                per["system"].append(b)
                per["config"].append(sy["config"])
                for key in keys:
                    per[key].append(cy[key])
        io.write_csv(out_dir / "cycles.csv", per)
        if scene.output.plot:
            plot_cycle(self, out_dir / "cycle.png")


def plot_cycle(result: CycleResult, path) -> None:
    """F against strain per configuration: loading solid, unloading dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    for b, (sy, c) in enumerate(zip(result.systems, result.curves, strict=True)):
        strain, F, branch = np.asarray(c["strain"]), np.asarray(c["F"]), c["branch"]
        color = f"C{b % 10}"
        label = f"{sy['config'][:24]}  C={sy['C']:.3f}"
        for j in range(1, len(F)):
            style = "-" if branch[j] == "loading" else "--"
            ax.plot(strain[j - 1 : j + 1], F[j - 1 : j + 1], style, color=color, lw=0.9, marker=".", ms=3,
                    label=label if j == 1 else None)  # fmt: skip
    ax.set_xlabel("strain L / L_start - 1")
    ax.set_ylabel("F (tension on the end columns)")
    ax.set_title("cycle: F against strain (solid: loading; dashed: unloading)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    from ..plots import save_figure

    save_figure(fig, path)


def _result(scene: Scene, lattice: Lattice, specs, curves, L_start, start: float, points: int) -> CycleResult:
    proto: CycleProtocol = scene.protocol  # type: ignore[assignment]
    A0 = analysis.A0_PER_D2 * scene.model.diameter**2
    systems, notes = [], []
    for spec, c, L_s in zip(specs, curves, L_start, strict=True):
        sy = {"config": spec.label["config"], "C": spec.label["C"], "L_start": L_s, "points": len(c.F)}
        sy["cycles"] = summarise_cycles(c, proto.increments, lattice.L0, A0)
        sy["all_converged"] = bool(all(c.converged))
        if "rest" in spec.label:
            sy["rest"] = spec.label["rest"]
        if not np.isfinite(np.asarray(c.F, float)).all():
            first = int(np.flatnonzero(~np.isfinite(np.asarray(c.F, float)))[0])
            notes.append(f"{sy['config']}: diverged at point {first + 1} (strain {c.strain[first]:.4g}): no numbers "
                         "from that cycle on")  # fmt: skip
        elif not sy["all_converged"]:
            late = [j + 1 for j, ok in enumerate(c.converged) if not ok]
            notes.append(f"{sy['config']}: {len(late)} settles did not meet the tolerances within t_final (points "
                         f"{', '.join(map(str, late[:8]))}{', ...' if len(late) > 8 else ''})")  # fmt: skip
        systems.append(sy)
    return CycleResult(
        systems=systems, curves=[asdict(c) for c in curves], origin=proto.origin, settle=proto.settle,
        move=proto.move, strain_min=proto.strain_min, strain_max=proto.strain_max, cycles=proto.cycles,
        increments=proto.increments, L0=lattice.L0, A0=A0, points=int(points), rate=proto.rate,
        rate_run=_rate_run(proto, scene.integrator.dt), wall_s=time.perf_counter() - start, notes=notes,
    )  # fmt: skip


def _rate_run(proto: CycleProtocol, dt: float) -> float | None:
    if proto.rate <= 0:
        return None
    return (proto.strain_max - proto.strain_min) / (proto.increments * rate_schedule(proto, dt) * dt)


def cycle(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> CycleResult:
    """Cycle every configuration from its start state (module docstring)."""
    start = time.perf_counter()
    resume = resume or {}
    lattice, specs, resumed, _ = started_systems(scene, observers, resume, ("cycle", "cycle_rate"))
    if resumed and "cycle_x" in resume["sim"]:  # the start positions come from the checkpoint (at a rate: the engine's)
        for spec, x in zip(specs, np.asarray(resume["sim"]["cycle_x"]), strict=True):
            spec.positions = x.copy()
    try:
        curves, L_start, points = cycle_systems(scene, specs, observers, resume if resumed else None)
    except interrupts.RunInterrupted as exc:
        exc.state["meta"]["rest_labels"] = [spec.label.get("rest") for spec in specs]
        m = exc.state["meta"]
        exc.state["result"] = _result(scene, lattice, specs, [CycleCurve(**c) for c in m["curves"]], m["L_start"],
                                      start, m["k"])  # fmt: skip
        exc.state["result"].complete = False
        raise
    return _result(scene, lattice, specs, curves, L_start, start, points)


PROTOCOL = ProtocolSpec("cycle", CycleProtocol, cycle)
