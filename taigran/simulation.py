"""The engine: a batch of independent systems advanced in chunks of steps.

The parallel loop runs over systems; each system's steps, and its grains, are
serial inside it. A chunk of many steps is one kernel launch, and a system that
has settled, hit its step cap or diverged stops costing work.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import taichi as ti

from . import backend, small, timestep
from .errors import InputError, SimulationDiverged
from .forces import binding_energy, contact_energy, grain_force, system_forces
from .integrators import SCHEMES, gear5
from .model import Model, contact_time
from .state import (
    CAPPED,
    CLAMP,
    DIVERGED,
    ENERGY,
    FREE,
    HOLD_X,
    LEFT_END,
    NONFINITE,
    NOT_END,
    OVERLAP,
    RIGHT_END,
    RUNNING,
    SETTLED,
    STATUS_NAMES,
    State,
)


@dataclass
class SystemSpec:
    """One system of a batch: grains, their types and constraints, and the model."""

    positions: np.ndarray
    types: np.ndarray
    model: Model
    velocities: np.ndarray | None = None
    hold: np.ndarray | None = None  # FREE, HOLD_X or CLAMP per grain
    end: np.ndarray | None = None  # NOT_END, LEFT_END or RIGHT_END per grain
    label: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.positions)


class PackedSystems(NamedTuple):
    """A batch of SystemSpecs as arrays: what both engines load into their fields."""

    pos: np.ndarray  # (State.ORDER, B, N, 2): r_0 = positions, r_1 = velocities * dt (held coordinates 0)
    types: np.ndarray  # (B, N) int32
    mass: np.ndarray  # (B, N)
    diam: np.ndarray  # (B, N)
    free: np.ndarray  # (B, N, 2): 1 where a coordinate may move
    end: np.ndarray  # (B, N) int32: NOT_END, LEFT_END or RIGHT_END
    kbb: np.ndarray  # (B, 3, 3): k_ij b_i b_j by type pair


def pack_systems(systems: Sequence[SystemSpec], dts: np.ndarray) -> PackedSystems:
    """Arrays of a batch of systems of equal grain count, each with its own dt."""
    B, N = len(systems), systems[0].n
    pos = np.zeros((State.ORDER, B, N, 2))
    types = np.zeros((B, N), np.int32)
    mass = np.zeros((B, N))
    diam = np.zeros((B, N))
    free = np.ones((B, N, 2))
    end = np.zeros((B, N), np.int32)
    kbb = np.zeros((B, 3, 3))
    for b, s in enumerate(systems):
        m = s.model
        pos[0, b] = s.positions
        if s.velocities is not None:
            pos[1, b] = np.asarray(s.velocities) * dts[b]
        types[b] = s.types
        mass[b] = m.mass
        diam[b] = m.diameter
        hold = np.zeros(N, np.int32) if s.hold is None else np.asarray(s.hold)
        free[b, hold == HOLD_X, 0] = 0.0
        free[b, hold == CLAMP, :] = 0.0
        end[b] = NOT_END if s.end is None else s.end
        bb = np.asarray(m.b, dtype=float)
        kbb[b] = m.k_table() * np.outer(bb, bb)
    pos[1] *= free
    return PackedSystems(pos, types, mass, diam, free, end, kbb)


@dataclass(frozen=True)
class SettleCriteria:
    """A system has settled when both its largest residual force and its kinetic energy are below these."""

    force_tol: float = 1e-7
    kinetic_tol: float = 1e-14
    check_every: int = 100


@dataclass
class Diagnostics:
    """Per-system numbers at the current state (arrays of length B)."""

    time: np.ndarray
    steps: np.ndarray
    kinetic: np.ndarray
    potential: np.ndarray
    residual: np.ndarray
    f_left: np.ndarray
    f_right: np.ndarray
    max_overlap: np.ndarray
    status: list[str]
    settle_time: np.ndarray  # NaN where not settled

    @property
    def energy(self) -> np.ndarray:
        return self.kinetic + self.potential


@ti.data_oriented
class Simulation:
    """B systems of N grains, one integrator, one time step per system."""

    def __init__(
        self,
        systems: Sequence[SystemSpec],
        dt: float | Sequence[float] = 1e-3,
        scheme: str = "gear5",
        overlap_limit: float = 0.5,
        energy_guard: float | None = 0.05,
        registers: bool | None = None,
        dt_check: str = "refuse",
        events: bool = False,
    ):
        backend.ensure()
        if not systems:
            raise InputError("systems", [], "at least one system")
        if scheme not in SCHEMES:
            raise InputError("integrator.scheme", scheme, f"one of {', '.join(SCHEMES)}")
        n = systems[0].n
        if any(s.n != n for s in systems):
            raise InputError("systems", [s.n for s in systems], "systems of equal grain count in one batch")
        dts = np.broadcast_to(np.asarray(dt, dtype=float), (len(systems),)).copy()
        if not np.all(np.isfinite(dts)) or np.any(dts <= 0):
            raise InputError("integrator.dt", dt, "a finite time step > 0")
        # Refuses a step above the scheme's measured stability limit, warns above the advised one.
        self.dt_advice = timestep.check(
            ((d, sp.model.k_r, sp.model.mass) for d, sp in zip(dts, systems, strict=True)), scheme, dt_check
        )
        self.systems = list(systems)
        self.scheme = scheme
        self.integrator = SCHEMES[scheme]
        self.B, self.N = len(systems), n
        self.dts = dts
        self.overlap_limit = float(overlap_limit)
        self.binding = any(s.model.has_binding for s in systems)
        self.dashpot = any(s.model.has_dashpot for s in systems)
        self.st = State(self.B, self.N)
        # Small systems step with the whole system in registers (taigran.small), bit-identical to
        # the general loop and ~2x faster for the 15-grain strip; ``registers=False`` forces the general one.
        self.registers = self.N <= small.MAX_GRAINS if registers is None else bool(registers)
        if self.registers and self.N > small.MAX_GRAINS:
            raise InputError("registers", registers, f"systems of at most {small.MAX_GRAINS} grains")
        # The event-aware contact step (taigran.small): Verlet split at each contact switch.
        self.events = bool(events)
        if self.events and (scheme != "verlet" or not self.registers):
            raise InputError(
                "integrator.events",
                events,
                f"false here: the event-aware step needs scheme = verlet and at most {small.MAX_GRAINS} grains "
                "(a Gear-5 step across the switch would also need its higher derivatives restarted: not built)",
            )
        self._stride = _stride(self.B)
        # Indices of the systems still running: the parallel loop covers only these, so
        # threads stay evenly loaded as systems settle at different times.
        self._active = ti.field(ti.i32, shape=self.B)
        self._load()
        self._initialize()
        # Nothing does work on a system (held coordinates do not move), so its total
        # energy can only fall; growth beyond a fraction of its scale means the
        # integration is unstable, even while every number stays finite.
        self.energy_guard = energy_guard
        d = self.diagnostics()
        self._e0 = d.energy
        self._escale = np.maximum(np.abs(d.kinetic) + np.abs(d.potential), 1e-300)

    # ------------------------------------------------------------------ set-up
    def _load(self) -> None:
        B = self.B
        pos, types, mass, diam, free, end, kbb = pack_systems(self.systems, self.dts)
        st = self.st
        st.r.from_numpy(pos.astype(_np_real()))
        st.gtype.from_numpy(types)
        st.mass.from_numpy(mass.astype(_np_real()))
        st.diam.from_numpy(diam.astype(_np_real()))
        st.free.from_numpy(free.astype(_np_real()))
        st.end.from_numpy(end)
        st.kbb.from_numpy(kbb.astype(_np_real()))
        rc = [np.inf if s.model.cutoff is None else s.model.cutoff * s.model.diameter for s in self.systems]
        st.rc.from_numpy(np.array(rc, dtype=_np_real()))
        st.k_r.from_numpy(np.array([s.model.k_r for s in self.systems], dtype=_np_real()))
        st.k_v.from_numpy(np.array([s.model.k_v for s in self.systems], dtype=_np_real()))
        st.dt.from_numpy(self.dts.astype(_np_real()))
        c0 = [gear5.corrector(s.model.has_dashpot)[0] for s in self.systems]
        st.c0.from_numpy(np.array(c0, dtype=_np_real()))
        st.max_steps.from_numpy(np.full(B, np.iinfo(np.int64).max, np.int64))
        st.steps.fill(0)
        st.status.fill(RUNNING)
        st.settle_step.fill(-1)
        self._mass = mass
        self._free = free

    def _accel(self, r: np.ndarray, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Acceleration of every grain at positions x and velocities v (B, N, 2)."""
        r = r.copy()
        r[0] = x
        r[1] = v * self.dts[:, None, None]
        self.st.r.from_numpy(r.astype(_np_real()))
        self._forces()
        return self.st.force.to_numpy().astype(float) / self._mass[..., None] * self._free

    def _initialize(self) -> None:
        """Set r_2 from the force and, for Gear, r_3..r_5 from its time derivatives.

        Starting Gear with r_3 = r_4 = r_5 = 0 costs orders of magnitude of accuracy
        (MODEL.md), so the derivatives of the acceleration are taken by central
        differences over +-h, +-2h (h = dt) of a short RK4 probe of the trajectory.
        """
        r = self.st.r.to_numpy().astype(float)
        x0, v0 = r[0].copy(), r[1] / self.dts[:, None, None]
        a0 = self._accel(r, x0, v0)
        dt = self.dts[:, None, None]
        r[2] = 0.5 * dt**2 * a0
        if self.integrator.ORDER > 3:
            acc = {0: a0}
            for sign in (1, -1):
                x, v = x0.copy(), v0.copy()
                sub = 8
                h = sign * dt / sub
                for k in range(1, 2 * sub + 1):
                    x, v = self._rk4(r, x, v, h)
                    if k % sub == 0:
                        acc[sign * (k // sub)] = self._accel(r, x, v)
            am2, am1, ap1, ap2 = acc[-2], acc[-1], acc[1], acc[2]
            a1 = (am2 - 8 * am1 + 8 * ap1 - ap2) / (12 * dt)
            a2 = (-am2 + 16 * am1 - 30 * a0 + 16 * ap1 - ap2) / (12 * dt**2)
            a3 = (-am2 + 2 * am1 - 2 * ap1 + ap2) / (2 * dt**3)
            r[3] = dt**3 / 6 * a1
            r[4] = dt**4 / 24 * a2
            r[5] = dt**5 / 120 * a3
        r[0], r[1] = x0, v0 * dt
        self.st.r.from_numpy(r.astype(_np_real()))

    def _rk4(self, r, x, v, h):
        f = self._free
        k1x, k1v = v * f, self._accel(r, x, v)
        k2x, k2v = (v + 0.5 * h * k1v) * f, self._accel(r, x + 0.5 * h * k1x, v + 0.5 * h * k1v)
        k3x, k3v = (v + 0.5 * h * k2v) * f, self._accel(r, x + 0.5 * h * k2x, v + 0.5 * h * k2v)
        k4x, k4v = (v + h * k3v) * f, self._accel(r, x + h * k3x, v + h * k3v)
        return (
            x + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x),
            v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v),
        )

    # ----------------------------------------------------------------- kernels
    @ti.kernel
    def _forces(self):
        for b, i in ti.ndrange(self.B, self.N):
            self.st.force[b, i] = grain_force(
                self.st, b, i, 1.0 / self.st.dt[b], ti.static(self.binding), ti.static(self.dashpot)
            )

    @ti.kernel
    def _advance(
        self,
        n_active: ti.i32,
        stride: ti.i32,
        n_steps: ti.i64,
        settle: ti.i32,
        check_every: ti.i64,
        f_tol: float,
        ke_tol: float,
    ):
        for t in range(n_active * stride):
            if t % stride != 0:
                continue
            b = self._active[t // stride]
            # Per-system counters live in registers during the chunk: writing them to
            # adjacent field slots every step would share cache lines between threads.
            dt = self.st.dt[b]
            inv_dt = 1.0 / dt
            half_dt2 = 0.5 * dt * dt
            status = self.st.status[b]
            steps = self.st.steps[b]
            cap = self.st.max_steps[b]
            k = ti.i64(0)
            while k < n_steps and status == RUNNING:
                if steps >= cap:
                    status = CAPPED
                    break
                for i in range(self.N):
                    self.integrator.predict(self.st, b, i)
                system_forces(self.st, b, inv_dt, ti.static(self.binding), ti.static(self.dashpot))
                bad = -1
                for i in range(self.N):
                    self.integrator.correct(self.st, b, i, half_dt2)
                    p = self.st.r[0, b, i]
                    if ti.math.isnan(p).any() or ti.math.isinf(p).any():
                        bad = i
                steps += 1
                k += 1
                if bad >= 0:
                    status = DIVERGED
                    self.st.fail_step[b] = steps
                    self.st.fail_grain[b] = bad
                    self.st.fail_reason[b] = NONFINITE
                elif steps % check_every == 0:
                    worst, worst_i = self._worst_overlap(b)
                    if worst > self.overlap_limit:
                        status = DIVERGED
                        self.st.fail_step[b] = steps
                        self.st.fail_grain[b] = worst_i
                        self.st.fail_reason[b] = OVERLAP
                    elif settle != 0:
                        res = 0.0
                        ke = 0.0
                        for i in range(self.N):
                            res = ti.max(res, (self.st.force[b, i] * self.st.free[b, i]).norm())
                            v = self.st.r[1, b, i] * inv_dt
                            ke += 0.5 * self.st.mass[b, i] * v.dot(v)
                        if res < f_tol and ke < ke_tol:
                            status = SETTLED
                            self.st.settle_step[b] = steps
            self.st.status[b] = status
            self.st.steps[b] = steps

    @ti.func
    def _worst_overlap(self, b):
        """Largest overlap relative to the contact distance, and one grain of that pair."""
        worst = 0.0
        worst_i = -1
        for i in range(self.N):
            for j in range(i + 1, self.N):
                reach = 0.5 * (self.st.diam[b, i] + self.st.diam[b, j])
                rel = (reach - (self.st.r[0, b, i] - self.st.r[0, b, j]).norm()) / reach
                if rel > worst:
                    worst = rel
                    worst_i = i
        return worst, worst_i

    @ti.kernel
    def _diagnose(self, stride: ti.i32):
        for t in range(self.B * stride):
            if t % stride != 0:
                continue
            b = t // stride
            inv_dt = 1.0 / self.st.dt[b]
            ke = 0.0
            pe = 0.0
            res = 0.0
            fl = 0.0
            fr = 0.0
            mo = 0.0
            for i in range(self.N):
                f = grain_force(self.st, b, i, inv_dt, ti.static(self.binding), ti.static(self.dashpot))
                self.st.force[b, i] = f
                v = self.st.r[1, b, i] * inv_dt
                ke += 0.5 * self.st.mass[b, i] * v.dot(v)
                res = ti.max(res, (f * self.st.free[b, i]).norm())
                if self.st.end[b, i] == LEFT_END:
                    fl += f.x
                elif self.st.end[b, i] == RIGHT_END:
                    fr += f.x
                ti_ = self.st.gtype[b, i]
                for j in range(i + 1, self.N):
                    dist = (self.st.r[0, b, i] - self.st.r[0, b, j]).norm()
                    reach = 0.5 * (self.st.diam[b, i] + self.st.diam[b, j])
                    pe += contact_energy(dist, reach, self.st.k_r[b])
                    mo = ti.max(mo, reach - dist)
                    if ti.static(self.binding):
                        tj = self.st.gtype[b, j]
                        kbb = self.st.kbb[b, ti_, tj]
                        if kbb != 0 and dist < self.st.rc[b]:
                            # shifted so that the cut force conserves it; unchanged without a cutoff
                            pe += binding_energy(dist, kbb) - binding_energy(self.st.rc[b], kbb)
            self.st.kinetic[b] = ke
            self.st.potential[b] = pe
            self.st.residual[b] = res
            self.st.f_left[b] = fl
            self.st.f_right[b] = fr
            self.st.max_overlap[b] = mo

    # ------------------------------------------------------------------ public
    def reset_motion(self) -> None:
        """Zero every velocity and higher derivative, then start the integrator afresh."""
        r = self.st.r.to_numpy()
        r[1:] = 0
        self.st.r.from_numpy(r)
        self._initialize()

    _CHECKPOINTED = (
        "r",
        "steps",
        "status",
        "settle_step",
        "fail_step",
        "fail_grain",
        "fail_reason",
        "max_steps",
    )

    def checkpoint(self) -> dict[str, np.ndarray]:
        """The evolving state of every system, enough to continue bit-identically."""
        return {name: getattr(self.st, name).to_numpy() for name in self._CHECKPOINTED}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Continue from ``checkpoint()`` output of a Simulation built from the same systems."""
        for name in self._CHECKPOINTED:
            field_ = getattr(self.st, name)
            value = np.asarray(state[name])
            if value.shape != field_.shape and value.shape[: len(field_.shape)] != field_.shape:
                raise InputError("checkpoint", name, f"the shape of this batch ({field_.shape})")
            field_.from_numpy(value.astype(field_.to_numpy().dtype))

    def set_step_cap(self, max_steps: int | Sequence[int]) -> None:
        """Each system stops (status ``capped``) after this many steps in all."""
        caps = np.broadcast_to(np.asarray(max_steps, dtype=np.int64), (self.B,)).copy()
        self.st.max_steps.from_numpy(caps)

    def advance(self, n_steps: int, settle: SettleCriteria | None = None, raise_on_diverge: bool = True) -> None:
        """Run up to ``n_steps`` more steps in every running system, in one kernel launch."""
        s = settle or SettleCriteria()
        running = np.flatnonzero(self.st.status.to_numpy() == RUNNING).astype(np.int32)
        if running.size == 0:
            return
        self._active.from_numpy(np.pad(running, (0, self.B - running.size)))
        args = (
            running.size,
            _stride(running.size),
            int(n_steps),
            int(settle is not None),
            max(1, int(s.check_every)),
            s.force_tol,
            s.kinetic_tol,
        )
        if self.registers:
            small.advance_small(
                self.st,
                self._active,
                *args,
                self.overlap_limit,
                self.N,
                self.integrator is gear5,
                self.binding,
                self.dashpot,
                self.events,
            )
        else:
            self._advance(*args)
        if self.energy_guard is not None:
            self._guard_energy()
        if raise_on_diverge:
            self.raise_if_diverged()

    def _guard_energy(self) -> None:
        d = self.diagnostics()
        status = self.st.status.to_numpy()
        grew = (d.energy - self._e0 > self.energy_guard * self._escale) & (status != DIVERGED)
        if grew.any():
            status[grew] = DIVERGED
            self.st.status.from_numpy(status)
            for field_, values in (
                (self.st.fail_step, np.where(grew, d.steps, self.st.fail_step.to_numpy())),
                (self.st.fail_reason, np.where(grew, ENERGY, self.st.fail_reason.to_numpy())),
                (self.st.fail_grain, np.where(grew, self._fastest_grain(), self.st.fail_grain.to_numpy())),
            ):
                field_.from_numpy(values.astype(field_.to_numpy().dtype))
            self._growth = (d.energy - self._e0) / self._escale

    def _fastest_grain(self) -> np.ndarray:
        v = self.velocities()
        return np.argmax((v * v).sum(axis=-1), axis=1)

    def raise_if_diverged(self) -> None:
        status = self.st.status.to_numpy()
        bad = np.flatnonzero(status == DIVERGED)
        if bad.size:
            b = int(bad[0])
            reason = {
                NONFINITE: "a position became non-finite",
                OVERLAP: f"an overlap exceeded {self.overlap_limit:g} of the contact distance",
                ENERGY: "the total energy grew by "
                + (f"{self._growth[b]:.3g} of its scale" if hasattr(self, "_growth") else "too much")
                + " although nothing does work on the system",
            }[int(self.st.fail_reason[b])]
            raise SimulationDiverged(
                system=b,
                step=int(self.st.fail_step[b]),
                grain=int(self.st.fail_grain[b]),
                reason=reason,
                dt=float(self.dts[b]),
                contact_time=contact_time(self.systems[b].model),
            )

    @property
    def running(self) -> np.ndarray:
        return self.st.status.to_numpy() == RUNNING

    @property
    def steps(self) -> np.ndarray:
        """Steps taken by each system."""
        return self.st.steps.to_numpy()

    def diagnostics(self) -> Diagnostics:
        self._diagnose(self._stride)
        st = self.st
        steps = st.steps.to_numpy()
        status = st.status.to_numpy()
        settle = st.settle_step.to_numpy()
        return Diagnostics(
            time=steps * self.dts,
            steps=steps,
            kinetic=st.kinetic.to_numpy().astype(float),
            potential=st.potential.to_numpy().astype(float),
            residual=st.residual.to_numpy().astype(float),
            f_left=st.f_left.to_numpy().astype(float),
            f_right=st.f_right.to_numpy().astype(float),
            max_overlap=st.max_overlap.to_numpy().astype(float),
            status=[STATUS_NAMES[s] for s in status],
            settle_time=np.where(status == SETTLED, settle * self.dts, np.nan),
        )

    def positions(self) -> np.ndarray:
        return self.st.r.to_numpy()[0].astype(float)

    def velocities(self) -> np.ndarray:
        return self.st.r.to_numpy()[1].astype(float) / self.dts[:, None, None]

    def derivatives(self) -> np.ndarray:
        """All scaled derivatives, shape (6, B, N, 2)."""
        return self.st.r.to_numpy().astype(float)

    def forces(self) -> np.ndarray:
        """Force on every grain at the current state, shape (B, N, 2)."""
        self._forces()
        return self.st.force.to_numpy().astype(float)


def _stride(n_systems: int) -> int:
    """Taichi's CPU backend hands each thread a block of at least ~512 iterations of the
    outer loop, so a batch of fewer systems would run on one thread. Spreading the
    systems over a longer, mostly idle range gives every thread its share."""
    return max(1, -(-512 * backend.cpu_threads() // n_systems))


def _np_real():
    return np.float64 if backend.ensure().precision == "f64" else np.float32


__all__ = [
    "CAPPED",
    "CLAMP",
    "DIVERGED",
    "FREE",
    "HOLD_X",
    "LEFT_END",
    "NOT_END",
    "RIGHT_END",
    "RUNNING",
    "SETTLED",
    "Diagnostics",
    "SettleCriteria",
    "Simulation",
    "SystemSpec",
]
