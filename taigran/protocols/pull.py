"""The pull experiment: a quasi-static tension test of the strip, from its rest length past the peak force.

Every configuration of the batch (``assembly.configs``, or ``config``, or the all-A strip) is one
system of one engine. Each system starts from its rest length (``protocol.origin = "rest"``: the
free-ended FIRE settle of :mod:`taigran.protocols.rest`, each end column then put at its mean x) or
from the touching lattice (``"lattice"``). Then, per increment, from the previous *settled* state
(never from an affine lattice: once contacts open the history matters):

- the length goes from L_start (1 + s) to L_start (1 + s + h): with ``protocol.move = "affine"`` (the
  default) every x is scaled about the left end column by the ratio of the new length to the old (the
  right end column moves by exactly the increment, the interior follows affinely, which starts FIRE
  close to the elastic answer); with ``"end"`` only the right end column moves;
- FIRE settles it to ``protocol.force_tol`` with the end columns held in x (``protocol.ends``);
- F = (F_left - F_right) / 2 is measured, the tension, and the contacts (pairs closer than D).

All systems advance together (one FIRE run per increment, each system at its own strain and
increment). Where F falls (before the first peak: any fall; after it: a fall by more than
``protocol.drop_tol`` of the F_max so far) and the increment is above ``protocol.peak_tol / 2``, the
step is rejected and the increment halved. Before the peak the system goes back to the accepted state
*before* the last one (a copy of its positions is kept: the peak lies anywhere between it and the
trial, the last point may already be past it); after the peak, to the last one (a drop lies between
it and the trial). So the peak strain is bracketed to 2 x peak_tol / 2 = ``peak_tol`` (and every sharp
drop to peak_tol / 2); after a resolved fall the increment returns to ``protocol.increment``.

Per system: Y1 by Eq. 15 on the first ``protocol.fit_points`` points (the initial slope), F_max and its
strain, the separation strain -- the first accepted strain where the contact graph (pairs of grains
closer than D, their contact distance) no longer connects the left end column to the right one: the
strip has come apart along a line of opened contacts -- and the work to the peak, the trapezoid area
under F(L) from the start to the peak.

What failure means depends on the binding's range. With every pair bound (``model.cutoff`` unset)
the 1/r^2 attraction across an opened gap never vanishes, so F never reaches zero: failure is the
separation (results.json ``failure``: "separated at strain s (contact graph split); F there x% of
F_max"). With a cutoff the attraction ends at the cutoff and F can fall to zero: failure is then
also the strain where F first falls below ``protocol.zero_tol`` of F_max ("F fell to zero at s").

A system stops at ``protocol.max_strain``, ``protocol.after_separation`` accepted increments after its
separation, or when its F has fallen to zero; the run stops after ``protocol.max_increments`` FIRE
rounds. Each round is driven by :func:`taigran.run.drive` (Ctrl-C stops it at a chunk boundary); an
interrupted pull writes its accepted states and resumes from them (the round in flight is redone).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import analysis, interrupts, io
from ..config import MAX_I32, ProtocolSection, Scene
from ..engine import CLAMP, HOLD_X, LEFT_END, NOT_END, RIGHT_END, SystemSpec
from ..errors import InputError
from ..lattice import Lattice, concentration, enumerate_configs, parse_config
from ..observers import Attached
from ..paper import TABLE1_Y1
from ..run import announce, drive
from ..validators import at_least, choice, positive
from .base import ProtocolSpec
from .settle import Variant, default_variants, fire_for, make_engine, one_config_points, settle_and_measure
from .strain import F32_FIRE_FORCE_TOL, StrainProtocol, check_configs


@dataclass
class PullProtocol(ProtocolSection):
    kind: str = "pull"
    origin: str = "rest"  # rest: from each system's rest length | lattice: from the touching lattice L0
    increment: float = 1e-4  # strain step, of the start length
    peak_tol: float = 1e-5  # the peak strain (and each sharp drop) resolved to this
    drop_tol: float = 0.05  # after the peak, a fall of F by more than this fraction of F_max is refined
    zero_tol: float = 1e-6  # F below this fraction of F_max (after the peak): it fell to zero
    max_strain: float = 0.05
    max_increments: int = 2000  # FIRE rounds in all (accepted and rejected)
    after_separation: int = 5  # accepted increments a system takes past its separation
    fit_points: int = 4  # points of the initial slope Y1 is fitted on
    move: str = "affine"  # affine: scale every x by the increment | end: move the right end column only
    ends: str = "hold_x"  # hold_x | clamp
    force_tol: float = 1e-7
    t_final: float = 5000.0  # cap per FIRE settle: t_final / integrator.dt iterations
    chunk_steps: int = 20000
    fit_increment: float | None = None  # the first fit_points - 1 increments (Y1's points); None: increment
    n_interstitial: list[int] = field(default_factory=list)  # add every placement of each count
    method: str = "quasistatic"  # quasistatic: FIRE per increment | dynamic: MD, the right end at a set speed
    speeds: list[float] = field(default_factory=lambda: [1e-4])  # dynamic: end speeds (D per time unit)
    # Y1 / F_max differences below this (relative) are ties on the Pareto front: force_tol = 1e-7 moves
    # them by <= 1e-5 against 1e-9 on the strength map (measured), folded strips aside.
    front_tol: float = 1e-4

    def validate(self, src):
        choice(self, "method", ("quasistatic", "dynamic"), src)
        choice(self, "origin", ("rest", "lattice"), src)
        choice(self, "move", ("affine", "end"), src)
        choice(self, "ends", ("hold_x", "clamp"), src)
        for name in ("increment", "peak_tol", "drop_tol", "zero_tol", "max_strain", "force_tol", "t_final"):
            positive(self, name, src)
        if not 0 <= self.front_tol < 1:
            raise InputError("protocol.front_tol", self.front_tol, "a fraction from 0 to below 1", src)
        if self.peak_tol > self.increment:
            raise InputError(
                "protocol.peak_tol", self.peak_tol, f"at most protocol.increment ({self.increment:g})", src
            )
        if self.fit_increment is not None and not 0 < self.fit_increment <= self.increment:
            raise InputError(
                "protocol.fit_increment", self.fit_increment, f"in (0, protocol.increment = {self.increment:g}]", src
            )
        if not self.speeds or not all(math.isfinite(v) and v > 0 for v in self.speeds):
            raise InputError("protocol.speeds", self.speeds, "a non-empty list of end speeds > 0", src)
        if len(set(self.speeds)) != len(self.speeds):
            raise InputError("protocol.speeds", self.speeds, "distinct speeds", src)
        for name, least in (("max_increments", 1), ("after_separation", 0), ("fit_points", 2), ("chunk_steps", 1)):
            at_least(self, name, least, src)
            if getattr(self, name) > MAX_I32:
                raise InputError(f"protocol.{name}", getattr(self, name), f"at most {MAX_I32}", src)

    def batch_shape(self, scene: Scene) -> tuple[int, int]:
        """One system per configuration (x speed, dynamic)."""
        asm = scene.assembly
        n = Lattice(asm.columns, asm.rows, scene.model.diameter).n
        per = len(self.speeds) if self.method == "dynamic" else 1
        return len(pull_configs(scene)) * per, n

    def stages(self, scene: Scene) -> list:
        """The rest stage (origin = "rest"), then MD at the set speeds or one FIRE settle per increment."""
        from ..estimate import Stage, fire_iterations, rest_stage

        stages = rest_stage(scene, len(pull_variants(scene)), self.origin == "rest")
        b, n = self.batch_shape(scene)
        dt, cutoff = scene.integrator.dt, scene.model.cutoff
        if self.method == "dynamic":  # MD, one system per (configuration, speed)
            L0 = Lattice(scene.assembly.columns, scene.assembly.rows, scene.model.diameter).L0
            steps = math.ceil(self.max_strain * L0 / (min(self.speeds) * dt))
            return [*stages, Stage("pull (MD at set end speeds)", b, n, steps, cutoff)]
        # one FIRE settle per increment, one system per configuration
        rounds = math.ceil(self.max_strain / self.increment) + 4 * math.ceil(math.log2(self.increment / self.peak_tol))
        rounds = min(rounds, self.max_increments)
        per = min(math.ceil(self.t_final / dt), fire_iterations(scene))
        return [*stages, Stage("pull (FIRE per increment)", b, n, rounds * per, cutoff, True, rounds * per)]

    def sweep_points(self, scene: Scene) -> list[tuple[dict, dict]] | None:
        """One point per configuration (n_interstitial's placements among them); a random placement is one."""
        if scene.assembly.concentration is not None:
            return None
        points = one_config_points(scene.to_dict(), [v.config for v in pull_variants(scene)])
        for d, _ in points:
            d["protocol"]["n_interstitial"] = []  # the placements are the points now
        return points

    def validate_scene(self, scene: Scene) -> None:
        if scene.backend.precision == "f32" and self.force_tol < F32_FIRE_FORCE_TOL:
            raise InputError(
                "protocol.force_tol",
                self.force_tol,
                f">= {F32_FIRE_FORCE_TOL:g} with backend.precision = f32 (FIRE stalls above float32's round-off)",
                scene.source,
            )
        asm = scene.assembly
        check_named_configs(scene)
        interior = Lattice(asm.columns, asm.rows, scene.model.diameter).interior.size
        for k, count in enumerate(self.n_interstitial):
            if not 0 <= count <= interior:
                raise InputError(f"protocol.n_interstitial[{k}]", count, f"from 0 to {interior} (interior grains)",
                                 scene.source)  # fmt: skip

    def as_strain(self) -> StrainProtocol:
        """The settle fields as the strain protocol has them (the rest stage and settle_and_measure read those)."""
        return rest_settle(self)


def check_named_configs(scene: Scene) -> None:
    """The assembly's named configurations (``configs`` or ``config``) against its lattice; a random placement
    (``concentration``) has none to check."""
    asm = scene.assembly
    if asm.concentration is None and (asm.configs or asm.config):
        named = [(f"assembly.configs[{k}]", c) for k, c in enumerate(asm.configs)] or [("assembly.config", asm.config)]
        check_configs(scene, named)


def rest_settle(proto) -> StrainProtocol:
    """A protocol's rest-stage settle fields (ends, force_tol, t_final, chunk_steps) as the strain protocol has
    them: what the rest stage and settle_and_measure read (the pull's, the cycle's, the relax's)."""
    return StrainProtocol(settle="fire", ends=proto.ends, force_tol=proto.force_tol, t_final=proto.t_final,
                          chunk_steps=proto.chunk_steps, strains=[0.0, 1.0])  # fmt: skip


@dataclass
class PullCurve:
    """Every accepted point of one system, in order of strain."""

    strain: list[float] = field(default_factory=list)
    L: list[float] = field(default_factory=list)
    F: list[float] = field(default_factory=list)
    contacts: list[int] = field(default_factory=list)
    connected: list[bool] = field(default_factory=list)
    converged: list[bool] = field(default_factory=list)


def contact_graph_connects(x: np.ndarray, diam: np.ndarray, left: np.ndarray, right: np.ndarray) -> bool:
    """Whether the pairs closer than their contact distance (d_i + d_j) / 2 join a left-end grain to a right-end one."""
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    touch = d < (diam[:, None] + diam[None, :]) / 2
    np.fill_diagonal(touch, False)
    seen = left.copy()
    frontier = left.copy()
    while frontier.any():
        new = touch[frontier].any(axis=0) & ~seen
        seen |= new
        frontier = new
    return bool((seen & right).any())


def _contacts(x: np.ndarray, diam: np.ndarray) -> int:
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    i, j = np.triu_indices(len(x), k=1)
    return int(np.count_nonzero(d[i, j] < (diam[i] + diam[j]) / 2))


def _stretch(x: np.ndarray, left: np.ndarray, right: np.ndarray, L_old: float, L_new: float, move: str) -> np.ndarray:
    """x with the end columns L_new apart instead of L_old (affine about the left column, or the right column only)."""
    x = x.copy()
    x_left = x[left, 0].mean()
    if move == "affine":
        x[:, 0] = x_left + (x[:, 0] - x_left) * (L_new / L_old)
    else:
        x[right, 0] += L_new - L_old
    return x


def end_columns(specs: list[SystemSpec]) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Each system's left and right end columns (masks, from ``SystemSpec.end``) and its grains' diameters."""
    lefts = [np.asarray(sp.end) == LEFT_END for sp in specs]
    rights = [np.asarray(sp.end) == RIGHT_END for sp in specs]
    return lefts, rights, [sp.grain_diameters() for sp in specs]


def _length(x: np.ndarray, left: np.ndarray, right: np.ndarray) -> float:
    return float(x[right, 0].mean() - x[left, 0].mean())


class _Compiled(Attached):
    """An observer of a later FIRE round: its kernels compiled in the first, so the driver's
    "compiling" report before a round's first chunk is not passed on."""

    def __init__(self, attached: Attached):
        inner = attached.observer

        def observer(sim, progress):
            return None if progress.phase == "compiling" else inner(sim, progress)

        super().__init__(observer, attached.interval)


def place(sim, x: np.ndarray) -> None:
    """Every system of ``sim`` at positions ``x`` (B, N, 2) and at rest, its neighbour list rebuilt where it has one
    and its integrator to start afresh: an increment's state before its settle (the pull's, the cycle's)."""
    r = sim.st.get_r()
    r[0] = x
    r[1:] = 0
    sim.st.put_r(r)
    if hasattr(sim, "rebuild_list"):
        sim.rebuild_list()
    sim.reset_motion()


def started_systems(scene: Scene, observers, resume: dict, stages: tuple[str, ...]):
    """``start_systems`` for a run or its resume: (lattice, specs, resumed, meta). ``resumed`` where the
    checkpoint's meta is at one of ``stages`` (past the rest stage): its rest labels (``meta["rest_labels"]``)
    go back on the specs and the rest stage is not run again where they are there. Ctrl-C in the rest stage
    raises RunInterrupted with the state a resume needs (the checkpoint resumed from, or the rest stage's)."""
    meta = resume.get("meta") or {}
    resumed = meta.get("stage") in stages
    rest = meta.get("rest_labels")  # each system's rest state, as measured: a resume need not settle it again
    try:
        with interrupts.redone_on_resume():
            lattice, specs = start_systems(scene, None if resumed else observers, settle=not resumed or rest is None)
    except interrupts.RunInterrupted as exc:  # the rest stage takes seconds: a resume runs it again
        exc.state["sim"] = resume["sim"] if resumed else None  # stopped while a resume re-ran it: keep the run
        exc.state["meta"] = meta if resumed else {"stage": "rest"}
        raise
    if resumed:
        for spec, label in zip(specs, rest or [None] * len(specs), strict=True):
            if label is not None:
                spec.label["rest"] = label
    return lattice, specs, resumed, meta


def dash_or(value, spec: str) -> str:
    """A summary table's cell: ``value`` formatted, or "-" where it is None."""
    return "-" if value is None else format(value, spec)


def pull_systems(
    scene: Scene,
    specs: list[SystemSpec],
    observers: list[Attached] | None = None,
    resume: dict | None = None,
) -> tuple[list[PullCurve], list[float], int]:
    """Pull every system of ``specs`` from its given positions (its start length L_start: the end
    columns' x distance there, ``end`` marking the columns, ``hold`` holding them) as the module
    docstring says, with scene.protocol a PullProtocol and the engine from scene.integrator and
    scene.model.cutoff. Returns each system's curve, its L_start and the FIRE rounds run.

    ``resume``: {"meta": the loop's state, "sim": {"pull_x": the accepted positions}} of an interrupted
    pull of the same systems. On Ctrl-C it raises RunInterrupted with that state.
    """
    proto: PullProtocol = scene.protocol  # type: ignore[assignment]
    B = len(specs)
    lefts, rights, diams = end_columns(specs)
    x_acc = np.array([np.asarray(s.positions, float) for s in specs])
    L_start = [_length(x_acc[b], lefts[b], rights[b]) for b in range(B)]
    x_prev: list[np.ndarray | None] = [None] * B  # the accepted state before the last one
    curves = [PullCurve() for _ in range(B)]
    s = np.zeros(B)  # accepted strain
    fit_h = proto.increment if proto.fit_increment is None else proto.fit_increment
    h = np.full(B, fit_h)  # Y1's points first, then protocol.increment
    active = np.ones(B, bool)
    peaked = np.zeros(B, bool)
    after = np.zeros(B, np.int64)  # accepted increments since the separation
    rounds = 0
    started = False  # the first round settles the start state itself (h = 0)
    meta = (resume or {}).get("meta") or {}
    if meta.get("stage") == "pull":
        x_acc = np.asarray(resume["sim"]["pull_x"], float)
        prev = resume["sim"].get("pull_x_prev")
        has = meta.get("has_prev") or [False] * B
        x_prev = [np.asarray(prev[b], float) if prev is not None and has[b] else None for b in range(B)]
        curves = [PullCurve(**c) for c in meta["curves"]]
        s, h = np.array(meta["s"], float), np.array(meta["h"], float)
        active, peaked = np.array(meta["active"], bool), np.array(meta["peaked"], bool)
        after, rounds, started = np.array(meta["after"], np.int64), int(meta["rounds"]), True
        L_start = [float(v) for v in meta["L_start"]]  # not the checkpoint's lengths: those are stretched
    dt = scene.integrator.dt
    sim = make_engine(scene, specs, dt)
    fire = fire_for(sim, dt, proto.force_tol)
    cap = int(math.ceil(proto.t_final / dt))

    def state() -> dict:
        meta = {"stage": "pull", "curves": [asdict(c) for c in curves], "s": s.tolist(), "h": h.tolist()}
        meta["L_start"] = list(L_start)
        meta.update(active=active.tolist(), peaked=peaked.tolist(), after=after.tolist(), rounds=rounds)
        meta["has_prev"] = [p is not None for p in x_prev]
        prev = np.array([x_acc[b] if p is None else p for b, p in enumerate(x_prev)])
        return {"sim": {"pull_x": x_acc.copy(), "pull_x_prev": prev}, "meta": meta}

    if observers:
        announce(observers, f"pull (FIRE per increment, {B} systems)", B, "iteration")
    while active.any() and rounds < proto.max_increments:
        trial = x_acc.copy()
        step = np.where(active & started, h, 0.0)
        for b in np.flatnonzero(step > 0):
            L_old = L_start[b] * (1 + s[b])
            trial[b] = _stretch(x_acc[b], lefts[b], rights[b], L_old, L_start[b] * (1 + s[b] + step[b]), proto.move)
        place(sim, trial)
        fire.restart()
        try:
            watching = observers if rounds == 0 else [_Compiled(a) for a in observers or []]
            with interrupts.redone_on_resume():  # a resume redoes the round from the accepted state
                drive(fire, cap, None, watching, proto.chunk_steps, f"pull (round {rounds + 1}, FIRE)")
        except interrupts.RunInterrupted as exc:
            exc.state.update(state())
            raise
        fire.finish()
        rounds += 1
        d = sim.diagnostics()
        F = (d.f_left - d.f_right) / 2
        x_new = sim.positions()
        ok = fire.converged
        for b in np.flatnonzero(active):
            s_new = s[b] + step[b]
            F_max = max(curves[b].F) if curves[b].F else -math.inf
            if curves[b].F and step[b] > 0 and h[b] > proto.peak_tol / 2 * (1 + 1e-9):
                F_last = curves[b].F[-1]
                falls = F[b] < F_last if not peaked[b] else F_last - F[b] > proto.drop_tol * F_max
                if falls and not peaked[b] and len(curves[b].F) > 1 and x_prev[b] is not None:
                    # The peak lies between the point before the last and this trial: go back to the point
                    # before the last (the last may be past the peak already) and step from there, halved.
                    c = curves[b]
                    for name in ("strain", "L", "F", "contacts", "connected", "converged"):
                        getattr(c, name).pop()
                    after[b] = c.connected.count(False)
                    x_acc[b], x_prev[b], s[b] = x_prev[b], None, c.strain[-1]
                    h[b] /= 2
                    continue
                if falls:  # back to the accepted state, a shorter step
                    h[b] /= 2
                    continue
            if curves[b].F and step[b] > 0 and F[b] < curves[b].F[-1]:
                peaked[b] = True  # a resolved fall: the next steps start from the full increment again
                h[b] = proto.increment
            x_prev[b] = x_acc[b].copy()
            x_acc[b] = x_new[b]
            s[b] = s_new
            c = curves[b]
            c.strain.append(float(s_new))
            c.L.append(_length(x_new[b], lefts[b], rights[b]))
            c.F.append(float(F[b]))
            c.contacts.append(_contacts(x_new[b], diams[b]))
            c.connected.append(contact_graph_connects(x_new[b], diams[b], lefts[b], rights[b]))
            c.converged.append(bool(ok[b]))
            if not c.connected[-1]:
                after[b] += 1
            if len(c.F) == proto.fit_points and h[b] == fit_h:
                h[b] = proto.increment  # Y1's points are in: on at the full increment
            F_max = max(F_max, float(F[b]))
            zero = peaked[b] and F_max > 0 and F[b] < proto.zero_tol * F_max
            if s_new >= proto.max_strain * (1 - 1e-12) or after[b] > proto.after_separation or zero:
                active[b] = False
            elif s_new + h[b] > proto.max_strain:
                h[b] = proto.max_strain - s_new
        started = True
    return curves, L_start, rounds


class _DynamicSampler:
    """Records one point of each system's curve every ``every[b]`` of its steps (a multiple of the
    observer's interval, so every sample falls on a chunk boundary); asks the driver to stop once
    every system is past max_strain or ``after_separation`` samples past its separation."""

    def __init__(self, every, L_start, lefts, rights, diams, curves, max_strain, after_separation, last=None):
        self.every, self.L_start, self.curves = every, L_start, curves
        self.lefts, self.rights, self.diams = lefts, rights, diams
        self.max_strain, self.after_separation = max_strain, after_separation
        self.last = np.full(len(curves), -1, np.int64) if last is None else np.asarray(last, np.int64)

    def done(self) -> bool:
        for c in self.curves:
            past = c.strain and c.strain[-1] >= self.max_strain * (1 - 1e-12)
            if not past and c.connected.count(False) <= self.after_separation:
                return False
        return True

    def record(self, sim, steps: np.ndarray) -> None:
        due = (steps % self.every == 0) & (steps > self.last)
        if not due.any():
            return
        d = sim.diagnostics()
        x = sim.positions()
        F = (d.f_left - d.f_right) / 2
        for b in np.flatnonzero(due):
            c, L = self.curves[b], _length(x[b], self.lefts[b], self.rights[b])
            c.strain.append(float(L / self.L_start[b] - 1))
            c.L.append(L)
            c.F.append(float(F[b]))
            c.contacts.append(_contacts(x[b], self.diams[b]))
            c.connected.append(contact_graph_connects(x[b], self.diams[b], self.lefts[b], self.rights[b]))
            c.converged.append(d.status[b] != "diverged")
            self.last[b] = steps[b]

    def __call__(self, sim, progress) -> bool:
        self.record(sim, np.asarray(progress.steps, np.int64))
        return self.done()


def pull_dynamic(
    scene: Scene,
    specs: list[SystemSpec],
    observers: list[Attached] | None = None,
    resume: dict | None = None,
) -> tuple[list[PullCurve], list[float], int, list[float]]:
    """MD with the left end column held and the right one moved at a constant x speed, one system
    per (configuration, speed) in ``specs`` x protocol.speeds (configuration-major), from the given
    positions at rest. A point is sampled every protocol.increment of strain (rounded to whole
    steps), up to protocol.max_strain. Returns the curves, L_start, the steps run and the speeds.
    The interior starts at rest while the end starts at full speed: the first points carry the
    wave that start sends down the strip (its transit time is ~L / sqrt(k_r / m))."""
    proto: PullProtocol = scene.protocol  # type: ignore[assignment]
    dt = scene.integrator.dt
    speeds = [v for _ in specs for v in proto.speeds]
    specs = [dataclasses.replace(sp) for sp in specs for _ in proto.speeds]
    lefts, rights, diams = end_columns(specs)
    meta = (resume or {}).get("meta") or {}
    again = meta.get("stage") == "dynamic"
    L_start = [
        _length(np.asarray(sp.positions, float), lf, rt) for sp, lf, rt in zip(specs, lefts, rights, strict=True)
    ]
    if again:  # the run's own start lengths (a resume that skips the rest settle builds from the lattice)
        L_start = [float(v) for v in meta["L_start"]]
    # Sample every protocol.increment of strain: each system's interval a multiple of the fastest's.
    steps_per = [proto.increment * L / (v * dt) for L, v in zip(L_start, speeds, strict=True)]
    base = max(1, int(round(min(steps_per))))
    every = np.array([base * max(1, int(round(n / base))) for n in steps_per], np.int64)
    cap = int(math.ceil(max(proto.max_strain * L / (v * dt) for L, v in zip(L_start, speeds, strict=True))))
    curves = [PullCurve(**c) for c in meta["curves"]] if again else [PullCurve() for _ in specs]
    sim = make_engine(scene, specs, dt, energy_guard=None)
    velocity = np.zeros((len(specs), specs[0].n, 2))
    for b, v in enumerate(speeds):
        velocity[b, rights[b], 0] = v
    sim.move_held(velocity)
    sampler = _DynamicSampler(every, L_start, lefts, rights, diams, curves, proto.max_strain, proto.after_separation,
                              meta.get("last") if meta.get("stage") == "dynamic" else None)  # fmt: skip
    if meta.get("stage") == "dynamic":
        sim.restore(resume["sim"])
    else:
        sampler.record(sim, sim.steps)  # the start state, step 0

    def state(exc_state: dict) -> None:
        exc_state["meta"] = {"stage": "dynamic", "curves": [asdict(c) for c in curves], "last": sampler.last.tolist(),
                             "L_start": list(L_start), "rounds": int(sim.steps.max())}  # fmt: skip

    if observers:
        announce(observers, f"pull (MD at {len(proto.speeds)} end speeds, {len(specs)} systems)", len(specs))
    if not sampler.done():
        try:
            drive(sim, cap, None, (observers or []) + [Attached(sampler, base)], proto.chunk_steps,
                  f"pull (MD, end speeds {', '.join(f'{v:g}' for v in proto.speeds)})")  # fmt: skip
        except interrupts.RunInterrupted as exc:
            state(exc.state)
            raise
    for c in curves:  # the faster systems ran past max_strain while the slowest got there
        keep = [j for j, e in enumerate(c.strain) if e <= proto.max_strain * (1 + 1e-9)]
        for name in ("strain", "L", "F", "contacts", "connected", "converged"):
            setattr(c, name, [getattr(c, name)[j] for j in keep])
    return curves, L_start, int(sim.steps.max()), speeds


def pull_variants(scene: Scene) -> list[Variant]:
    """The configurations pulled: assembly's (or the all-A strip when it names none and
    protocol.n_interstitial is empty), then every placement of each protocol.n_interstitial count
    that is not already among them, in enumeration order."""
    proto: PullProtocol = scene.protocol  # type: ignore[assignment]
    asm = scene.assembly
    named = asm.configs or asm.config or asm.concentration is not None
    counts = getattr(proto, "n_interstitial", [])  # (the pull's field; the cycle starts as the pull does)
    variants = default_variants(scene) if named or not counts else []
    seen = {"".join(v.config.split()) for v in variants}
    lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
    for count in counts:
        for config in enumerate_configs(lattice, count):
            if "".join(config.split()) not in seen:
                seen.add("".join(config.split()))
                variants.append(Variant(config, scene.model))
    return variants


def pull_configs(scene: Scene) -> list[str]:
    return [v.config for v in pull_variants(scene)]


def start_systems(scene: Scene, observers=None, settle: bool = True) -> tuple[Lattice, list[SystemSpec]]:
    """One held system per configuration at its start state: the lattice, or its free-ended rest state
    (``settle=False``: at the lattice, for a resume that has the rest states in its checkpoint)."""
    proto: PullProtocol = scene.protocol  # type: ignore[assignment]
    asm = scene.assembly
    lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
    variants = pull_variants(scene)
    ends = lattice.left | lattice.right
    hold = np.where(ends, CLAMP if proto.ends == "clamp" else HOLD_X, 0)
    end = np.where(lattice.left, LEFT_END, np.where(lattice.right, RIGHT_END, NOT_END))
    specs = []
    for k, var in enumerate(variants):
        types = parse_config(var.config, lattice, f"assembly.configs[{k}]")
        label = {"config": var.config, "variant": k, "C": concentration(types)}
        specs.append(SystemSpec(lattice.positions.copy(), types, var.model, hold=hold, end=end, label=label))
    if proto.origin == "rest" and settle:
        from .rest import free_end_systems

        as_strain = dataclasses.replace(scene, protocol=proto.as_strain())
        _, free = free_end_systems(as_strain, variants)
        m = settle_and_measure(as_strain, free, "fire", observers, label=f"rest state (FIRE, free ends, {len(free)})")
        for spec, x in zip(specs, m.positions, strict=True):
            x = x.copy()
            L_rest = x[lattice.right, 0].mean() - x[lattice.left, 0].mean()
            spread = [float(np.ptp(x[lattice.left, 0])), float(np.ptp(x[lattice.right, 0]))]
            spec.label["rest"] = {"L_rel": float(L_rest / lattice.L0 - 1), "end_x_spread": spread}
            x[lattice.left, 0] = x[lattice.left, 0].mean()  # a held column shares one x
            x[lattice.right, 0] = x[lattice.right, 0].mean()
            spec.positions = x
    return lattice, specs


def summarise(curve: PullCurve, L_start: float, L0: float, A0: float, fit_points: int, cutoff) -> dict:
    """One system's numbers: Y1 (initial), F_max and its strain, separation, work to the peak, failure."""
    F = np.array(curve.F)
    L = np.array(curve.L)
    strain = np.array(curve.strain)
    out: dict = {"L_start": L_start, "points": int(F.size)}
    if F.size == 0:
        return out
    n = min(fit_points, F.size)
    k = int(np.argmax(F))
    fit = analysis.fit_modulus(L[:n], F[:n], L0, A0) if n >= 2 and np.unique(L[:n]).size >= 2 else None
    out.update(
        Y1=None if fit is None else fit.Y1,
        Y1_points=n,
        F_max=float(F[k]),
        strain_at_F_max=float(strain[k]),
        L_at_F_max=float(L[k]),
        peak_resolved_to=float(strain[k + 1] - strain[k]) if k + 1 < F.size else None,
        work_to_peak=float(np.trapezoid(F[: k + 1], L[: k + 1])) if k > 0 else 0.0,
        all_converged=bool(all(curve.converged)),
    )
    opens = [j for j in range(1, F.size) if curve.contacts[j] < curve.contacts[j - 1]]
    out["first_opening_strain"] = float(strain[opens[0]]) if opens else None
    out["F_at_first_opening"] = float(F[opens[0]]) if opens else None
    out["openings_to_peak"] = sum(j <= k for j in opens)
    split = [j for j, c in enumerate(curve.connected) if not c]
    out["separation_strain"] = float(strain[split[0]]) if split else None
    zero = [j for j in range(k, F.size) if F[j] <= 0]
    out["zero_strain"] = float(strain[zero[0]]) if zero else None
    if split:
        j = split[0]
        text = f"separated at strain {strain[j]:.6g} (contact graph split); F there {100 * F[j] / F[k]:.3g}% of F_max"
    else:
        text = f"no separation up to strain {strain[-1]:.6g}; F there {100 * F[-1] / F[k]:.3g}% of F_max"
    if cutoff is None:
        text += "; every pair binds (no cutoff), so F never reaches zero"
    elif zero:
        text += f"; F fell to zero at {strain[zero[0]]:.6g} (binding cut at {cutoff:g} D)"
    else:
        text += f"; F did not reach zero (binding cut at {cutoff:g} D)"
    out["failure"] = text
    return out


@dataclass
class PullResult:
    """Per configuration: its F(L) curve (``curves``) and its numbers (``systems``)."""

    systems: list[dict]
    curves: list[dict]
    method: str
    pareto_front: list[str]
    origin: str
    move: str
    L0: float
    A0: float
    increment: float
    peak_tol: float
    cutoff: float | None
    rounds: int = 0
    wall_s: float = 0.0
    complete: bool = True
    notes: list[str] = field(default_factory=list)
    conventions: str = (
        "strain = L / L_start - 1, L the end columns' x distance, L_start each system's start length (its rest "
        "length, origin = rest, or L0); F = (F_left - F_right) / 2, the tension; Y1 = Eq. 15 on the first "
        "Y1_points points; work_to_peak = trapezoid area under F(L) from the start to the peak; separation: the "
        "first strain where the contacts (pairs closer than D) no longer join the left end column to the right."
    )

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        num = dash_or
        many = len(self.systems) > MAX_LISTED
        shown = [sy for sy in self.systems if sy.get("pareto") or sy["config"] in TABLE1_Y1] if many else self.systems
        speed = f"{'speed':>9}" if self.method == "dynamic" else ""
        head = f"{'config':<24}{speed}{'Y1':>10}{'F_max':>12}{'s(F_max)':>12}{'s(split)':>12}{'work':>12}{'points':>8}"
        lines = [head + ("  front" if len(self.systems) > 1 else "")]
        for sy in shown:
            cfg = sy["config"] if len(sy["config"]) <= 23 else sy["config"][:20] + "..."
            lines.append(
                f"{cfg:<24}{format(sy['speed'], '>9.3g') if speed else ''}{num(sy.get('Y1'), '.5g'):>10}"
                f"{num(sy.get('F_max'), '.6g'):>12}"
                f"{num(sy.get('strain_at_F_max'), '.4g'):>12}{num(sy.get('separation_strain'), '.4g'):>12}"
                f"{num(sy.get('work_to_peak'), '.4g'):>12}{sy['points']:>8}"
                + ("  *" if sy.get("pareto") and len(self.systems) > 1 else "")
            )
        if many:
            lines.append(
                f"({len(shown)} of {len(self.systems)} systems shown: the paper's Table 1 configurations and the "
                "Pareto front, *: no other is as stiff and as strong and clearly more of one; every system is in "
                "results.json and pull.csv)"
            )
            return "\n".join(lines + [n for n in self.notes if n.split(":")[0] in {sy["config"] for sy in shown}])
        lines += [f"{sy['config']}: {sy['failure']}" for sy in self.systems if "failure" in sy]
        return "\n".join(lines + self.notes)

    def write(self, out_dir: Path, scene: Scene) -> None:
        """pull.csv (every accepted point) and, unless output.plot = false, pull.png."""
        cols: dict[str, list] = {"system": [], "config": [], "strain": [], "L": [], "F": [], "contacts": [],
                                 "connected": [], "converged": []}  # fmt: skip
        if self.method == "dynamic":
            cols = {"system": [], "config": [], "speed": [], **{k: [] for k in list(cols)[2:]}}
        for b, (sy, c) in enumerate(zip(self.systems, self.curves, strict=True)):
            for j in range(len(c["F"])):
                cols["system"].append(b)
                cols["config"].append(sy["config"])
                if "speed" in cols:
                    cols["speed"].append(sy["speed"])
                for name in ("strain", "L", "F", "contacts", "connected", "converged"):
                    cols[name].append(c[name][j])
        io.write_csv(out_dir / "pull.csv", cols)
        if scene.output.plot:
            plot_pull(self, out_dir / "pull.png")
            if sum(sy.get("pareto") is not None for sy in self.systems) > 1:
                plot_strength_map(self, out_dir / "strength_map.png")


def plot_pull(result: PullResult, path) -> None:
    """F against strain per configuration, the peak (star) and the separation (dashed line) marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    many = len(result.systems) > MAX_LISTED
    for b, (sy, c) in enumerate(zip(result.systems, result.curves, strict=True)):
        if not c["F"]:
            continue
        color = f"C{b % 10}"
        label = f"{sy['config'][:24]}  C={sy['C']:.3f}" + (f"  v={sy['speed']:.3g}" if "speed" in sy else "")
        ax.plot(c["strain"], c["F"], ".-" if not many else "-", color=color, ms=3, lw=0.8 if not many else 0.4,
                label=None if many else label)  # fmt: skip
        ax.plot([sy["strain_at_F_max"]], [sy["F_max"]], "*", color=color, ms=10)
        if sy.get("separation_strain") is not None:
            ax.axvline(sy["separation_strain"], color=color, ls="--", lw=0.8)
    ax.set_xlabel("strain L / L_start - 1")
    ax.set_ylabel("F (tension on the end columns)")
    ax.set_title("pull: F against strain (star: peak; dashed: separation)")
    if not many:
        ax.legend(fontsize=7)
    fig.tight_layout()
    from ..plots import save_figure

    save_figure(fig, path)


def plot_strength_map(result: PullResult, path) -> None:
    """Y1 against F_max, one point per system, coloured by C; the Pareto front joined and ringed,
    the paper's Table 1 configurations labelled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [sy for sy in result.systems if sy.get("pareto") is not None]
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=120)
    groups = sorted({sy.get("speed") for sy in pts}, key=lambda v: -1 if v is None else v)
    for g, speed in enumerate(groups):
        mine = [sy for sy in pts if sy.get("speed") == speed]
        marker = "os^vD"[g % 5]
        sc = ax.scatter([sy["F_max"] for sy in mine], [sy["Y1"] for sy in mine], c=[sy["C"] for sy in mine],
                        cmap="viridis", s=18, marker=marker, vmin=0, vmax=max(sy["C"] for sy in pts) or 1,
                        label=None if speed is None else f"end speed {speed:g}")  # fmt: skip
        front = sorted((sy for sy in mine if sy["pareto"]), key=lambda sy: sy["F_max"])
        ax.plot([sy["F_max"] for sy in front], [sy["Y1"] for sy in front], "-", color="C3", lw=1, zorder=0)
        ax.scatter([sy["F_max"] for sy in front], [sy["Y1"] for sy in front], s=70, facecolors="none",
                   edgecolors="C3", lw=1.2, label="Pareto front" if g == 0 else None)  # fmt: skip
    table1 = list(TABLE1_Y1)
    marked = [sy for sy in pts if sy["config"] in TABLE1_Y1 and sy.get("speed") == groups[0]]
    if marked:  # the paper's configurations as T1..T6 (Table 1's row order), named in a corner box
        ax.scatter([sy["F_max"] for sy in marked], [sy["Y1"] for sy in marked], marker="x", color="k", s=30,
                   lw=1, label="the paper's Table 1 (T1..T6)")  # fmt: skip
        names = []
        for sy in marked:
            tag = f"T{table1.index(sy['config']) + 1}"
            ax.annotate(tag, (sy["F_max"], sy["Y1"]), fontsize=7, xytext=(-14, -11), textcoords="offset points")
            names.append(f"{tag} {sy['config']}")
        ax.text(0.02, 0.45, "\n".join(sorted(names)), transform=ax.transAxes, fontsize=6, family="monospace",
                va="top")  # fmt: skip
    fig.colorbar(sc, ax=ax, label="C (interstitial fraction)")
    ax.set_xlabel("F_max (peak tension)")
    ax.set_ylabel("Y1 (initial modulus, Eq. 15)")
    ax.set_title("stiff and strong: Y1 against F_max (ringed: the Pareto front)")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    from ..plots import save_figure

    save_figure(fig, path)


def pull(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> PullResult:
    """Pull every configuration from its start state past its peak force (module docstring)."""
    start = time.perf_counter()
    resume = resume or {}
    lattice, specs, _, meta = started_systems(scene, observers, resume, ("pull", "dynamic"))
    if meta.get("stage") == "pull":  # the start positions come from the checkpoint
        for spec, x in zip(specs, np.asarray(resume["sim"]["pull_x"]), strict=True):
            spec.positions = x.copy()
    dynamic = scene.protocol.method == "dynamic"
    per_config, speeds = specs, None
    if dynamic:  # one system per (configuration, speed), configuration-major as pull_dynamic builds them
        speeds = [v for _ in per_config for v in scene.protocol.speeds]
        specs = [sp for sp in per_config for _ in scene.protocol.speeds]
    try:
        if dynamic:
            again = resume if meta.get("stage") == "dynamic" else None
            curves, L_start, rounds, _ = pull_dynamic(scene, per_config, observers, again)
        else:
            curves, L_start, rounds = pull_systems(
                scene, specs, observers, resume if meta.get("stage") == "pull" else None
            )
    except interrupts.RunInterrupted as exc:
        exc.state["meta"]["rest_labels"] = [spec.label.get("rest") for spec in per_config]
        curves = [PullCurve(**c) for c in exc.state["meta"]["curves"]]
        L_start = exc.state["meta"]["L_start"]
        rounds = exc.state["meta"]["rounds"]
        exc.state["result"] = _result(scene, lattice, specs, curves, L_start, start, rounds, speeds)
        exc.state["result"].complete = False
        raise
    return _result(scene, lattice, specs, curves, L_start, start, rounds, speeds)


MAX_LISTED = 12  # above this many systems the summary and the curves' legend list only the notable ones

# A rest state this far from the lattice is not the lattice's strip: it folded or sheared as it settled.
FOLDED_L_REL = 0.01  # |L*/L0 - 1|; an intact strip's is ~6e-4
FOLDED_SPREAD = 0.05  # the x spread of an end column, in D (intact: ~1e-3), before pull puts it at its mean
LATE_PEAK = 2.0  # the peak strain over the first opening's: intact strips 1.0-1.3


def mark_pareto(systems: list[dict], tol: float = 0.0) -> None:
    """Set each system's ``pareto``: True where no other system is at least as stiff and as strong and
    clearly more of one (the upper-right front of Y1 against F_max; among the systems of one end speed,
    dynamic); None without both numbers. Differences within ``tol`` (relative) are ties: a system is
    dominated only by one that is no more than tol below it on either axis and more than tol above it
    on one, so the front does not hinge on digits the settles do not resolve."""

    def dominates(o: dict, me: dict) -> bool:
        (y, f), (oy, of) = (me["Y1"], me["F_max"]), (o["Y1"], o["F_max"])
        ey, ef = tol * abs(y), tol * abs(f)
        return oy >= y - ey and of >= f - ef and (oy > y + ey or of > f + ef)

    for sy in systems:
        if None in (sy.get("Y1"), sy.get("F_max")):
            sy["pareto"] = None
            continue
        sy["pareto"] = not any(
            o is not sy and o.get("speed") == sy.get("speed") and None not in (o.get("Y1"), o.get("F_max"))
            and dominates(o, sy)
            for o in systems
        )  # fmt: skip


def _flags(spec: SystemSpec, sy: dict) -> list[str]:
    """Set sy["rest_state"] (origin = rest) and sy["flags"]; the notes that explain the flags."""
    cfg, notes, flags = sy["config"], [], []
    rest = spec.label.get("rest")
    if rest is not None:
        L_rel, (left, right) = rest["L_rel"], rest["end_x_spread"]
        folded = abs(L_rel) > FOLDED_L_REL or max(left, right) > FOLDED_SPREAD
        sy["rest_state"] = (
            f"{'folded' if folded else 'intact'} (L*/L0 - 1 = {L_rel:.2g}; "
            f"end columns' x spread {left:.2g}, {right:.2g} D)"
        )
        if folded:
            flags.append("folded_rest_state")
            notes.append(
                f"{cfg}: its free-ended rest state is {sy['rest_state']}: the pull starts from a rearranged strip "
                "(its end columns put at their mean x), not the lattice's, so Y1 and the peak are of that strip"
            )
    if sy.get("points", 0) > 1 and sy["strain_at_F_max"] == 0.0:
        flags.append("peak_at_start")
        notes.append(f"{cfg}: F is largest at the start state (F = {sy['F_max']:.4g}): it starts past its peak")
    s_open, s_peak = sy.get("first_opening_strain"), sy.get("strain_at_F_max")
    if s_open is not None and s_peak is not None and s_peak > LATE_PEAK * s_open:
        flags.append("late_peak")
        notes.append(
            f"{cfg}: a late peak: contacts began to open at strain {s_open:.4g} (F there "
            f"{100 * sy['F_at_first_opening'] / sy['F_max']:.3g}% of F_max), the peak came at {s_peak:.4g} after "
            f"{sy['openings_to_peak']} openings: the strip rearranged (its end columns free in y) before it"
        )
    sy["flags"] = flags
    return notes


def _result(scene, lattice, specs, curves, L_start, start, rounds: int, speeds=None) -> PullResult:
    proto: PullProtocol = scene.protocol  # type: ignore[assignment]
    A0 = analysis.A0_PER_D2 * scene.model.diameter**2
    systems = []
    for b, (spec, c, L_s) in enumerate(zip(specs, curves, L_start, strict=True)):
        sy = {"config": spec.label["config"], "C": spec.label["C"]}
        if speeds is not None:
            sy.update(speed=speeds[b], strain_rate=speeds[b] / L_s)
        sy.update(summarise(c, L_s, lattice.L0, A0, proto.fit_points, scene.model.cutoff))
        if speeds is not None and "strain_at_F_max" in sy:
            sy["peak_resolved_to"] = proto.increment  # the sample spacing: no refinement in MD
        systems.append(sy)
    mark_pareto(systems, proto.front_tol)
    notes = [
        f"{sy['config']}: some FIRE settles did not meet force_tol"
        for sy in systems
        if not sy.get("all_converged", True)
    ]
    for spec, sy in zip(specs, systems, strict=True):
        notes += _flags(spec, sy)
    return PullResult(
        method=proto.method,
        pareto_front=[sy["config"] for sy in systems if sy.get("pareto")],
        systems=systems,
        curves=[asdict(c) for c in curves],
        origin=proto.origin,
        move=proto.move,
        L0=lattice.L0,
        A0=A0,
        increment=proto.increment,
        peak_tol=proto.peak_tol,
        cutoff=scene.model.cutoff,
        rounds=int(rounds),
        wall_s=time.perf_counter() - start,
        notes=notes,
    )


PROTOCOL = ProtocolSpec("pull", PullProtocol, pull)
