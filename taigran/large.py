"""The large-N engine: the grains of a system in parallel, a binding cutoff and a cell-built Verlet list.

``Simulation`` runs each system's grains serially inside one thread and sums all pairs:
right for the paper's 15-grain strip and for batches of many small systems, quadratic in N.
``LargeSimulation`` has the same public interface for assemblies of 10^3 to 10^6 grains:

- the binding is cut at ``cutoff`` (in units of D, at least the contact distance, so
  contact is always inside it); the pairs within ``cutoff + skin`` come from a
  ``cells.NeighbourList``, rebuilt only when some grain has moved more than ``skin / 2``
  since the last build;
- every step phase is a loop over all grains of all running systems: one kernel launch
  runs up to ``unroll`` steps, each as two parallel loops (forces at the predicted state;
  predict + correct + the next predicted state and the list check), and stops early when
  the list must be rebuilt or a position became non-finite;
- forces are gathered: each grain sums its neighbours in ascending index order, exactly as
  ``forces.grain_force`` does over all grains, so a run is bit-reproducible and, with every
  pair inside the cutoff, steps the same numbers as ``Simulation``;
- reductions (kinetic energy, residual force, end-column forces, overlaps) are summed per
  block of grains serially and the blocks in a fixed order: deterministic too.

The truncation: the binding force is cut, not shifted: it jumps by k_ij b_i b_j / rc^2 at
rc = cutoff D. The potential energy reported in ``diagnostics()`` is the shifted one,
-k b b (1 / r - 1 / rc) for r < rc, which the cut force conserves (it equals Simulation's
potential plus k b b / rc per binding pair within rc; with cutoff = inf they are the same).
``truncation_report`` states what the cut leaves out.
"""

import math
from collections.abc import Sequence

import numpy as np
import taichi as ti

from . import backend, timestep
from .cells import NeighbourList
from .errors import InputError, SimulationDiverged
from .forces import binding_energy, binding_force, contact_energy, contact_force
from .integrators import SCHEMES, gear5
from .minimize import ALPHA0, F_ALPHA, F_DEC, F_INC, N_MIN, FireStepping
from .model import Model, contact_time
from .simulation import Diagnostics, SettleCriteria, SystemSpec, pack_systems
from .state import (
    CAPPED,
    DIVERGED,
    ENERGY,
    LEFT_END,
    NONFINITE,
    OVERLAP,
    RIGHT_END,
    RUNNING,
    SETTLED,
    STATUS_NAMES,
    State,
)

DEFAULT_SKIN = 0.3  # in units of D
DEFAULT_UNROLL = 4  # steps per kernel launch
BLOCK = 256  # grains per block of the deterministic reductions
# From this many grains per system on, LargeSimulation is the engine to use when a cutoff is set.
# Measured here (benchmarks/large_scaling.py, one system, 1 and 2 threads): the large engine is
# 1.2x the small one at 100 grains, 2.4-2.7x at 200, 8-9x at 400, 14-16x at 800; below ~100 the
# small engine's serial all-pairs loop wins (the 15-grain strip: ~2.5 us against ~50 us per step).
LARGE_N_THRESHOLD = 200

_REBUILD, _NONFINITE = 1, 2  # bits of the step kernel's flags
# Columns of the per-system integer table that moves between Python and the fields in one kernel.
_SYS_NAMES = ("status", "steps", "max_steps", "settle_step", "fail_step", "fail_grain", "fail_reason", "bad")
SYS = {name: k for k, name in enumerate(_SYS_NAMES)}


def use_large(n_grains: int, cutoff: float | None) -> bool:
    """Whether a scene with this many grains per system and this cutoff should run on LargeSimulation."""
    return cutoff is not None and n_grains >= LARGE_N_THRESHOLD


def validate_cutoff(cutoff, field: str = "model.cutoff") -> float:
    """A cutoff in units of D: a number >= 1 (the contact distance); math.inf keeps every pair."""
    ok = isinstance(cutoff, (int, float)) and not isinstance(cutoff, bool) and not math.isnan(cutoff)
    if not ok or cutoff < 1.0:
        raise InputError(
            field, cutoff, "a number >= 1 (units of D: at least the contact distance), or inf for every pair"
        )
    return float(cutoff)


@ti.func
def cut_pair_force(
    x: ti.template(), v: ti.template(), st: ti.template(), b, i, j, inv_dt, rc,
    binding: ti.template(), dashpot: ti.template(),
):  # fmt: skip
    """``forces.pair_force`` with the binding cut at ``rc``, at positions ``x`` and scaled velocities ``v``.

    The same arithmetic as ``pair_force`` wherever the pair is inside the cutoff.
    """
    rij = x[b, i] - x[b, j]
    dist = rij.norm()
    reach = 0.5 * (st.diam[b, i] + st.diam[b, j])
    f = ti.zero(rij)
    if dist < reach:
        vij = (v[b, i] - v[b, j]) * inv_dt
        f += contact_force(rij, vij, dist, reach, st.k_r[b], st.k_v[b], dashpot)
    if ti.static(binding):
        ti_ = st.gtype[b, i]
        tj = st.gtype[b, j]
        kbb = st.kbb[b, ti_, tj]
        if kbb != 0 and dist < rc:
            f += binding_force(rij, dist, kbb)
    return f


@ti.data_oriented
class LargeSimulation:
    """B systems of N grains (B = 1 is the usual case), the grains in parallel, the binding cut.

    ``cutoff`` (units of D, one per system or one for all) defaults to each model's
    ``cutoff`` attribute; ``skin`` (units of D) is the list's margin. The public interface
    is ``Simulation``'s: ``advance``, ``diagnostics``, ``positions``, ``velocities``,
    ``forces``, ``set_step_cap``, ``running``, ``st``, ``systems``, ``B``, ``N``, ``dts``.
    """

    def __init__(
        self,
        systems: Sequence[SystemSpec] | SystemSpec,
        dt: float | Sequence[float] = 1e-3,
        scheme: str = "gear5",
        cutoff: float | Sequence[float] | None = None,
        skin: float = DEFAULT_SKIN,
        overlap_limit: float = 0.5,
        energy_guard: float | None = 0.05,
        unroll: int = DEFAULT_UNROLL,
        dt_check: str = "refuse",
    ):
        backend.ensure()
        if isinstance(systems, SystemSpec):
            systems = [systems]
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
        ok = isinstance(skin, (int, float)) and not isinstance(skin, bool) and math.isfinite(skin)
        if not ok or skin < 0:
            raise InputError("skin", skin, "a finite number >= 0 (in units of D)")
        if not isinstance(unroll, int) or isinstance(unroll, bool) or not 1 <= unroll <= 64:
            raise InputError("unroll", unroll, "an integer from 1 to 64 (steps per kernel launch)")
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
        self.cutoffs = self._resolve_cutoffs(cutoff)
        self.diameters = np.array([s.model.diameter for s in systems], dtype=float)
        self.rc = self.cutoffs * self.diameters
        self.skin = float(skin)
        self.unroll = unroll
        self.nblk = -(-n // BLOCK)
        # On the CPU each block of grains is one task (a few blocks would otherwise land on one
        # thread); on a GPU block_dim is threads per block, and 1 would idle the device.
        self._block_dim = 1 if backend.actual_arch() == "cpu" else 64
        real = backend.real()
        B, N, nb = self.B, self.N, self.nblk
        self.st = State(B, N)
        self.px = ti.Vector.field(2, real, shape=(B, N))  # position where the next force is taken
        self.pv = ti.Vector.field(2, real, shape=(B, N))  # ... and its scaled velocity (r_1)
        self.rc_f = ti.field(real, shape=B)
        self._flags = ti.field(ti.i32, shape=())
        self._go = ti.field(ti.i32, shape=())
        self._done = ti.field(ti.i32, shape=())
        self._bad = ti.field(ti.i32, shape=B)
        self._p_real = ti.Vector.field(6, real, shape=(B, nb))  # per-block partial sums and maxima
        self.nl = NeighbourList(B, N, self.rc, self.skin * self.diameters)
        self.rebuilds = 0
        self._load()
        self._stage(False)
        self._set_ref()
        self.nl.build()
        self._initialize()
        self.energy_guard = energy_guard
        d = self.diagnostics()
        self._e0 = d.energy
        self._escale = np.maximum(np.abs(d.kinetic) + np.abs(d.potential), 1e-300)

    # ------------------------------------------------------------------ set-up
    def _resolve_cutoffs(self, cutoff) -> np.ndarray:
        if cutoff is None:
            values = [getattr(s.model, "cutoff", None) for s in self.systems]
            if any(c is None for c in values):
                raise InputError(
                    "model.cutoff", None,
                    "a binding cutoff in units of D (>= 1, or inf for every pair) for the large-N engine",
                )  # fmt: skip
            return np.array([validate_cutoff(c) for c in values])
        values = [cutoff] * self.B if np.ndim(cutoff) == 0 else list(cutoff)
        if len(values) != self.B:
            raise InputError("cutoff", cutoff, f"one cutoff or one per system ({self.B})")
        return np.array([validate_cutoff(c, "cutoff") for c in values])

    def _load(self) -> None:
        B = self.B
        pos, types, mass, diam, free, end, kbb = pack_systems(self.systems, self.dts)
        real = _np_real()
        greal = np.stack([mass, diam, free[..., 0], free[..., 1]], axis=-1)
        gint = np.stack([types, end], axis=-1).astype(np.int32)
        c0 = [gear5.corrector(s.model.has_dashpot)[0] for s in self.systems]
        sreal = np.array(
            [[s.model.k_r, s.model.k_v, self.dts[b], c0[b], self.rc[b]] for b, s in enumerate(self.systems)]
        )
        sint = np.zeros((B, len(SYS)), np.int64)
        sint[:, SYS["status"]] = RUNNING
        sint[:, SYS["max_steps"]] = np.iinfo(np.int64).max
        sint[:, SYS["settle_step"]] = -1
        sint[:, SYS["bad"]] = -1
        self._upload(pos.astype(real), greal.astype(real), gint, kbb.astype(real), sreal.astype(real))
        self._set_sys(sint)
        self._mass = mass
        self._free = free

    def _accel(self, r: np.ndarray, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Acceleration of every grain at positions x and velocities v (B, N, 2)."""
        real = _np_real()
        v1 = v * self.dts[:, None, None]
        self._put_xv(np.ascontiguousarray(x, dtype=real), np.ascontiguousarray(v1, dtype=real))
        self._ensure_list(predicted=False)
        self._forces(self.nl.nbr)
        return self.st.force.to_numpy().astype(float) / self._mass[..., None] * self._free

    def _initialize(self) -> None:
        """Set r_2 from the force and, for Gear, r_3..r_5 from its time derivatives.

        The same start-up as ``Simulation._initialize``: central differences over +-h, +-2h
        (h = dt) of the acceleration along a short RK4 probe of the trajectory.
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
        self._put_r(np.ascontiguousarray(r, dtype=_np_real()))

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

    # ----------------------------------------------------------------- transfers
    # One kernel per direction instead of a from_numpy / to_numpy per field: Taichi compiles
    # each of those separately, which was half the start-up time of an engine.
    @ti.kernel
    def _upload(
        self, r: ti.types.ndarray(), greal: ti.types.ndarray(), gint: ti.types.ndarray(),
        kbb: ti.types.ndarray(), sreal: ti.types.ndarray(),
    ):  # fmt: skip
        for n, b, i in ti.ndrange(State.ORDER, self.B, self.N):
            self.st.r[n, b, i] = ti.Vector([r[n, b, i, 0], r[n, b, i, 1]])
        for b, i in ti.ndrange(self.B, self.N):
            self.st.mass[b, i] = greal[b, i, 0]
            self.st.diam[b, i] = greal[b, i, 1]
            self.st.free[b, i] = ti.Vector([greal[b, i, 2], greal[b, i, 3]])
            self.st.gtype[b, i] = gint[b, i, 0]
            self.st.end[b, i] = gint[b, i, 1]
        for b, p, q in ti.ndrange(self.B, 3, 3):
            self.st.kbb[b, p, q] = kbb[b, p, q]
        for b in range(self.B):
            self.st.k_r[b] = sreal[b, 0]
            self.st.k_v[b] = sreal[b, 1]
            self.st.dt[b] = sreal[b, 2]
            self.st.c0[b] = sreal[b, 3]
            self.rc_f[b] = sreal[b, 4]

    @ti.kernel
    def _put_r(self, r: ti.types.ndarray()):
        for n, b, i in ti.ndrange(State.ORDER, self.B, self.N):
            self.st.r[n, b, i] = ti.Vector([r[n, b, i, 0], r[n, b, i, 1]])

    @ti.kernel
    def _put_xv(self, x: ti.types.ndarray(), v: ti.types.ndarray()):
        for b, i in ti.ndrange(self.B, self.N):
            self.st.r[0, b, i] = ti.Vector([x[b, i, 0], x[b, i, 1]])
            self.st.r[1, b, i] = ti.Vector([v[b, i, 0], v[b, i, 1]])

    @ti.kernel
    def _get_sys_k(self, out: ti.types.ndarray()):
        for b in range(self.B):
            out[b, 0] = self.st.status[b]
            out[b, 1] = self.st.steps[b]
            out[b, 2] = self.st.max_steps[b]
            out[b, 3] = self.st.settle_step[b]
            out[b, 4] = self.st.fail_step[b]
            out[b, 5] = self.st.fail_grain[b]
            out[b, 6] = self.st.fail_reason[b]
            out[b, 7] = self._bad[b]

    @ti.kernel
    def _put_sys_k(self, inp: ti.types.ndarray()):
        for b in range(self.B):
            self.st.status[b] = ti.cast(inp[b, 0], ti.i32)
            self.st.steps[b] = inp[b, 1]
            self.st.max_steps[b] = inp[b, 2]
            self.st.settle_step[b] = inp[b, 3]
            self.st.fail_step[b] = inp[b, 4]
            self.st.fail_grain[b] = ti.cast(inp[b, 5], ti.i32)
            self.st.fail_reason[b] = ti.cast(inp[b, 6], ti.i32)
            self._bad[b] = ti.cast(inp[b, 7], ti.i32)

    def _sys(self) -> np.ndarray:
        """Per-system counters and flags, shape (B, len(SYS)), int64, columns named by SYS."""
        out = np.zeros((self.B, len(SYS)), np.int64)
        self._get_sys_k(out)
        return out

    def _set_sys(self, values: np.ndarray) -> None:
        self._put_sys_k(np.ascontiguousarray(values, dtype=np.int64))

    # ----------------------------------------------------------- neighbour list
    def _ensure_list(self, predicted: bool) -> None:
        """Stage the positions the next force is taken at; rebuild the list if some grain left its skin."""
        if self._stage(predicted):
            self._set_ref()
            self.nl.build()
            self.rebuilds += 1

    @ti.func
    def _predicted(self, b, i):
        """Position and scaled velocity after the integrator's predict, with its exact arithmetic."""
        st = self.st
        x = st.r[0, b, i]
        v = st.r[1, b, i]
        if ti.static(self.scheme == "verlet"):
            x = st.r[0, b, i] + (st.r[1, b, i] + st.r[2, b, i])
            v = st.r[1, b, i] + st.r[2, b, i]
        else:
            r0, r1, r2, r3, r4, r5 = (
                st.r[0, b, i],
                st.r[1, b, i],
                st.r[2, b, i],
                st.r[3, b, i],
                st.r[4, b, i],
                st.r[5, b, i],
            )
            x = r0 + r1 + r2 + r3 + r4 + r5
            v = r1 + 2 * r2 + 3 * r3 + 4 * r4 + 5 * r5
        return x, v

    @ti.func
    def _predict_correct(self, b, i, half_dt2):
        """The integrator's ``predict`` then ``correct`` on grain i, with their exact arithmetic.

        ``gear5.correct`` and ``verlet`` update with ``+=``, which Taichi compiles to atomic adds
        (a compare-and-swap loop for floats): harmless in Simulation's serial loop over grains,
        about ten times the cost of the whole update in a parallel one. Here each grain writes
        only its own slots, so plain stores give the same numbers.
        """
        st = self.st
        if ti.static(self.scheme == "verlet"):
            st.r[0, b, i] = st.r[0, b, i] + (st.r[1, b, i] + st.r[2, b, i])
            st.r[1, b, i] = st.r[1, b, i] + st.r[2, b, i]
            a2 = half_dt2 / st.mass[b, i] * st.force[b, i] * st.free[b, i]
            st.r[2, b, i] = a2
            st.r[1, b, i] = st.r[1, b, i] + a2
        else:
            gear5.predict(st, b, i)
            delta = (half_dt2 / st.mass[b, i] * st.force[b, i] - st.r[2, b, i]) * st.free[b, i]
            st.r[0, b, i] = st.r[0, b, i] + st.c0[b] * delta
            for n in ti.static(range(1, gear5.ORDER)):
                st.r[n, b, i] = st.r[n, b, i] + gear5.C_VELOCITY[n] * delta

    @ti.kernel
    def _stage(self, predicted: ti.template()) -> ti.i32:
        self._flags[None] = 0
        for b, i in self.px:
            x = self.st.r[0, b, i]
            v = self.st.r[1, b, i]
            if ti.static(predicted):
                if self.st.status[b] == RUNNING:
                    x, v = self._predicted(b, i)
            self.px[b, i] = x
            self.pv[b, i] = v
            d = x - self.nl.ref[b, i]
            if d.dot(d) > self.nl.half_skin2[b]:
                ti.atomic_or(self._flags[None], _REBUILD)
        return self._flags[None]

    @ti.kernel
    def _set_ref(self):
        for b, i in self.px:
            self.nl.ref[b, i] = self.px[b, i]

    # ----------------------------------------------------------------- kernels
    @ti.func
    def _gather(self, nbr: ti.template(), b, i, inv_dt):
        """Force on grain i of system b at the staged state, summed over its list in ascending order."""
        g = b * self.N + i
        rc = self.rc_f[b]
        f = ti.zero(self.px[b, i])
        for k in range(self.nl.start[g], self.nl.start[g + 1]):
            j = nbr[k]
            f += cut_pair_force(
                self.px, self.pv, self.st, b, i, j, inv_dt, rc, ti.static(self.binding),
                ti.static(self.dashpot),
            )  # fmt: skip
        return f

    @ti.kernel
    def _forces(self, nbr: ti.template()):
        for b, i in self.px:
            self.st.force[b, i] = self._gather(nbr, b, i, 1.0 / self.st.dt[b])

    @ti.kernel
    def _run(self, nbr: ti.template(), n: ti.i32) -> ti.i32:
        """Up to ``n`` (<= unroll) steps of every running system; returns 4 * steps done + flags."""
        self._flags[None] = 0
        self._done[None] = 0
        for s in ti.static(range(self.unroll)):
            self._go[None] = 0
            if self._flags[None] == 0 and s < n:
                self._go[None] = 1
                self._done[None] += 1
            for g in range(self.B * self.N):
                b = g // self.N
                if self._go[None] != 0 and self.st.status[b] == RUNNING:
                    i = g - b * self.N
                    self.st.force[b, i] = self._gather(nbr, b, i, 1.0 / self.st.dt[b])
            for g in range(self.B * self.N):
                b = g // self.N
                if self._go[None] != 0 and self.st.status[b] == RUNNING:
                    i = g - b * self.N
                    dt = self.st.dt[b]
                    self._predict_correct(b, i, 0.5 * dt * dt)
                    p = self.st.r[0, b, i]
                    if ti.math.isnan(p).any() or ti.math.isinf(p).any():
                        ti.atomic_max(self._bad[b], i)
                        ti.atomic_or(self._flags[None], _NONFINITE)
                    else:
                        x, v = self._predicted(b, i)
                        self.px[b, i] = x
                        self.pv[b, i] = v
                        d = x - self.nl.ref[b, i]
                        if d.dot(d) > self.nl.half_skin2[b]:
                            ti.atomic_or(self._flags[None], _REBUILD)
        return self._done[None] * 4 + self._flags[None]

    @ti.kernel
    def _check(self, nbr: ti.template()):
        """Per block: worst overlap (and its grain), largest residual force, kinetic energy."""
        ti.loop_config(block_dim=self._block_dim)
        for t in range(self.B * self.nblk):
            b = t // self.nblk
            blk = t - b * self.nblk
            inv_dt = 1.0 / self.st.dt[b]
            worst = 0.0
            worst_i = -1
            res = 0.0
            ke = 0.0
            for i in range(blk * BLOCK, ti.min((blk + 1) * BLOCK, self.N)):
                res = ti.max(res, (self.st.force[b, i] * self.st.free[b, i]).norm())
                v = self.st.r[1, b, i] * inv_dt
                ke += 0.5 * self.st.mass[b, i] * v.dot(v)
                g = b * self.N + i
                for k in range(self.nl.start[g], self.nl.start[g + 1]):
                    j = nbr[k]
                    if j > i:
                        reach = 0.5 * (self.st.diam[b, i] + self.st.diam[b, j])
                        rel = (reach - (self.st.r[0, b, i] - self.st.r[0, b, j]).norm()) / reach
                        if rel > worst:
                            worst = rel
                            worst_i = i
            self._p_real[b, blk] = ti.Vector([worst, res, ke, ti.cast(worst_i, self.st.real), 0.0, 0.0])

    @ti.kernel
    def _diagnose(self, nbr: ti.template()):
        """Per block: kinetic and potential energy, residual, end-column forces, largest overlap."""
        ti.loop_config(block_dim=self._block_dim)
        for t in range(self.B * self.nblk):
            b = t // self.nblk
            blk = t - b * self.nblk
            inv_dt = 1.0 / self.st.dt[b]
            rc = self.rc_f[b]
            ke = 0.0
            pe = 0.0
            res = 0.0
            fl = 0.0
            fr = 0.0
            mo = 0.0
            for i in range(blk * BLOCK, ti.min((blk + 1) * BLOCK, self.N)):
                f = self._gather(nbr, b, i, inv_dt)
                self.st.force[b, i] = f
                v = self.st.r[1, b, i] * inv_dt
                ke += 0.5 * self.st.mass[b, i] * v.dot(v)
                res = ti.max(res, (f * self.st.free[b, i]).norm())
                if self.st.end[b, i] == LEFT_END:
                    fl += f.x
                elif self.st.end[b, i] == RIGHT_END:
                    fr += f.x
                ti_ = self.st.gtype[b, i]
                g = b * self.N + i
                for k in range(self.nl.start[g], self.nl.start[g + 1]):
                    j = nbr[k]
                    if j > i:
                        dist = (self.px[b, i] - self.px[b, j]).norm()
                        reach = 0.5 * (self.st.diam[b, i] + self.st.diam[b, j])
                        pe += contact_energy(dist, reach, self.st.k_r[b])
                        mo = ti.max(mo, reach - dist)
                        if ti.static(self.binding):
                            kbb = self.st.kbb[b, ti_, self.st.gtype[b, j]]
                            if kbb != 0 and dist < rc:
                                pe += binding_energy(dist, kbb) - binding_energy(rc, kbb)
            self._p_real[b, blk] = ti.Vector([ke, pe, res, fl, fr, mo])

    @ti.kernel
    def _all_pairs(self, rc_scale: ti.f64):
        for b, i in self.px:
            inv_dt = 1.0 / self.st.dt[b]
            rc = self.rc_f[b] * rc_scale
            f = ti.zero(self.px[b, i])
            for j in range(self.N):
                if j != i:
                    f += cut_pair_force(
                        self.px, self.pv, self.st, b, i, j, inv_dt, rc, ti.static(self.binding),
                        ti.static(self.dashpot),
                    )  # fmt: skip
            self.st.force[b, i] = f

    # ------------------------------------------------------------------ public
    def advance(
        self, n_steps: int, settle: SettleCriteria | None = None, raise_on_diverge: bool = True
    ) -> None:
        """Run up to ``n_steps`` more steps in every running system (launches of up to ``unroll`` steps)."""
        s = settle or SettleCriteria()
        check_every = max(1, int(s.check_every))
        sysv = self._sys()
        status = sysv[:, SYS["status"]].copy()
        if not (status == RUNNING).any() or n_steps <= 0:
            return
        steps = sysv[:, SYS["steps"]].copy()
        caps = sysv[:, SYS["max_steps"]]
        settle_step = sysv[:, SYS["settle_step"]].copy()
        fail = {"step": sysv[:, SYS["fail_step"]].copy(), "grain": sysv[:, SYS["fail_grain"]].copy(),
                "reason": sysv[:, SYS["fail_reason"]].copy()}  # fmt: skip
        self._ensure_list(predicted=True)
        left = int(n_steps)
        while left > 0:
            run = status == RUNNING
            hit = run & (steps >= caps)
            if hit.any():
                status[hit] = CAPPED
                self._write_sys(status, steps, settle_step, fail)
                run &= ~hit
            if not run.any():
                break
            now = int(steps[run].max())
            n = min(self.unroll, left, check_every - now % check_every, int((caps[run] - steps[run]).min()))
            out = int(self._run(self.nl.nbr, n))
            done, flags = out >> 2, out & 3
            steps[run] += done
            left -= done
            changed = False
            if flags & _NONFINITE:
                bad = self._sys()[:, SYS["bad"]]
                hit = run & (bad >= 0)
                status[hit] = DIVERGED
                fail["step"][hit] = steps[hit]
                fail["grain"][hit] = bad[hit]
                fail["reason"][hit] = NONFINITE
                run &= ~hit
                changed = True
            due = run & (steps % check_every == 0)
            if due.any():
                self._check(self.nl.nbr)
                p = self._p_real.to_numpy()
                for b in np.flatnonzero(due):
                    worst, worst_i = _first_max(p[b, :, 0], p[b, :, 3])
                    if worst > self.overlap_limit:
                        status[b] = DIVERGED
                        fail["step"][b] = steps[b]
                        fail["grain"][b] = worst_i
                        fail["reason"][b] = OVERLAP
                        changed = True
                    elif settle is not None:
                        res = float(p[b, :, 1].max())
                        ke = float(p[b, :, 2].sum())
                        if res < s.force_tol and ke < s.kinetic_tol:
                            status[b] = SETTLED
                            settle_step[b] = steps[b]
                            changed = True
            if changed:
                self._write_sys(status, steps, settle_step, fail)
            if flags & _REBUILD and (status == RUNNING).any():
                self._set_ref()
                self.nl.build()
                self.rebuilds += 1
        self._write_sys(status, steps, settle_step, fail)
        if self.energy_guard is not None:
            self._guard_energy()
        if raise_on_diverge:
            self.raise_if_diverged()

    def _write_sys(self, status, steps, settle_step, fail) -> None:
        sysv = self._sys()
        sysv[:, SYS["status"]] = status
        sysv[:, SYS["steps"]] = steps
        sysv[:, SYS["settle_step"]] = settle_step
        sysv[:, SYS["fail_step"]] = fail["step"]
        sysv[:, SYS["fail_grain"]] = fail["grain"]
        sysv[:, SYS["fail_reason"]] = fail["reason"]
        self._set_sys(sysv)

    def _guard_energy(self) -> None:
        d = self.diagnostics()
        sysv = self._sys()
        status = sysv[:, SYS["status"]]
        grew = (d.energy - self._e0 > self.energy_guard * self._escale) & (status != DIVERGED)
        if grew.any():
            sysv[grew, SYS["status"]] = DIVERGED
            sysv[grew, SYS["fail_step"]] = d.steps[grew]
            sysv[grew, SYS["fail_reason"]] = ENERGY
            sysv[grew, SYS["fail_grain"]] = self._fastest_grain()[grew]
            self._set_sys(sysv)
            self._growth = (d.energy - self._e0) / self._escale

    def _fastest_grain(self) -> np.ndarray:
        v = self.velocities()
        return np.argmax((v * v).sum(axis=-1), axis=1)

    def raise_if_diverged(self) -> None:
        sysv = self._sys()
        bad = np.flatnonzero(sysv[:, SYS["status"]] == DIVERGED)
        if bad.size:
            b = int(bad[0])
            reason = {
                NONFINITE: "a position became non-finite",
                OVERLAP: f"an overlap exceeded {self.overlap_limit:g} of the contact distance",
                ENERGY: "the total energy grew by "
                + (f"{self._growth[b]:.3g} of its scale" if hasattr(self, "_growth") else "too much")
                + " although nothing does work on the system",
            }[int(sysv[b, SYS["fail_reason"]])]
            raise SimulationDiverged(
                system=b,
                step=int(sysv[b, SYS["fail_step"]]),
                grain=int(sysv[b, SYS["fail_grain"]]),
                reason=reason,
                dt=float(self.dts[b]),
                contact_time=contact_time(self.systems[b].model),
            )

    def reset_motion(self) -> None:
        """Zero every velocity and higher derivative, then start the integrator afresh."""
        r = self.st.r.to_numpy()
        r[1:] = 0
        self._put_r(r)
        self._initialize()

    _CHECKPOINTED = (
        "r", "steps", "status", "settle_step", "fail_step", "fail_grain", "fail_reason", "max_steps",
    )  # fmt: skip

    def checkpoint(self) -> dict[str, np.ndarray]:
        """The evolving state of every system, enough to continue bit-identically."""
        return {name: getattr(self.st, name).to_numpy() for name in self._CHECKPOINTED}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Continue from ``checkpoint()`` output of an engine built from the same systems.

        The list is checked against the restored positions before the next force, and
        forces do not depend on when it was built, so the continuation is bit-identical.
        """
        for name in self._CHECKPOINTED:
            field_ = getattr(self.st, name)
            value = np.asarray(state[name])
            if value.shape != field_.shape and value.shape[: len(field_.shape)] != field_.shape:
                raise InputError("checkpoint", name, f"the shape of this batch ({field_.shape})")
            field_.from_numpy(value.astype(field_.to_numpy().dtype))

    def set_step_cap(self, max_steps: int | Sequence[int]) -> None:
        """Each system stops (status ``capped``) after this many steps in all."""
        caps = np.broadcast_to(np.asarray(max_steps, dtype=np.int64), (self.B,)).copy()
        sysv = self._sys()
        sysv[:, SYS["max_steps"]] = caps
        self._set_sys(sysv)

    @property
    def running(self) -> np.ndarray:
        return self._sys()[:, SYS["status"]] == RUNNING

    @property
    def steps(self) -> np.ndarray:
        """Steps taken by each system."""
        return self._sys()[:, SYS["steps"]]

    def diagnostics(self) -> Diagnostics:
        self._ensure_list(predicted=False)
        self._diagnose(self.nl.nbr)
        p = self._p_real.to_numpy().astype(float)
        sysv = self._sys()
        steps = sysv[:, SYS["steps"]]
        status = sysv[:, SYS["status"]]
        settle = sysv[:, SYS["settle_step"]]
        return Diagnostics(
            time=steps * self.dts,
            steps=steps,
            kinetic=p[..., 0].sum(axis=1),
            potential=p[..., 1].sum(axis=1),
            residual=p[..., 2].max(axis=1),
            f_left=p[..., 3].sum(axis=1),
            f_right=p[..., 4].sum(axis=1),
            max_overlap=p[..., 5].max(axis=1),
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
        """Force on every grain at the current state, shape (B, N, 2), from the neighbour list."""
        self._ensure_list(predicted=False)
        self._forces(self.nl.nbr)
        return self.st.force.to_numpy().astype(float)

    def forces_all_pairs(self, cutoff_scale: float = 1.0) -> np.ndarray:
        """The same forces summed over every pair (O(N^2); for checks), binding cut at cutoff_scale * rc."""
        self._stage(False)
        self._all_pairs(float(cutoff_scale))
        return self.st.force.to_numpy().astype(float)

    def pairs(self, system: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Index pairs (i < j) of one system's neighbour list: every pair within cutoff + skin at the
        last build (a superset of the interacting pairs; for drawing bonds without an O(N^2) search)."""
        self._ensure_list(predicted=False)
        start = self.nl.start.to_numpy()
        nbr = self.nl.nbr.to_numpy()[: start[-1]]
        g0 = system * self.N
        lo, hi = start[g0], start[g0 + self.N]
        i = np.repeat(np.arange(self.N), np.diff(start[g0 : g0 + self.N + 1]))
        j = nbr[lo:hi]
        keep = j > i
        return i[keep], j[keep].astype(np.int64)

    @property
    def n_pairs(self) -> int:
        """Entries in the current neighbour lists (each pair from both sides)."""
        return self.nl.n_pairs

    def nbytes(self) -> dict[str, int]:
        """Bytes held in Taichi fields, by field (the neighbour list's at its current capacity)."""
        real = 8 if backend.real() == ti.f64 else 4
        B, N = self.B, self.N
        grain = {
            "r": State.ORDER * B * N * 2 * real,
            "force": B * N * 2 * real,
            "gtype": B * N * 4,
            "mass": B * N * real,
            "diam": B * N * real,
            "free": B * N * 2 * real,
            "end": B * N * 4,
            "px": B * N * 2 * real,
            "pv": B * N * 2 * real,
            "partials": B * self.nblk * (6 * real + 4),
            "per_system": B * (9 * real + 5 * real + 4 * 8 + 5 * 4 + real + 4 + 6 * real),
        }
        return {**grain, **{f"cells.{k}": v for k, v in self.nl.nbytes().items()}}

    @property
    def bytes_per_grain(self) -> float:
        return sum(self.nbytes().values()) / (self.B * self.N)


@ti.data_oriented
class LargeFire(FireStepping):
    """FIRE energy minimisation (Bitzek et al. 2006) of a LargeSimulation's systems, in place.

    ``minimize.Fire``'s algorithm and constants (per system: the power test, velocity mixing,
    the adaptive step, at most ``max_move`` per grain per iteration, forces without the
    dashpot, held coordinates held), with the grains in parallel and every sum taken per block
    and the blocks in order, so the result is deterministic. The neighbour list is checked
    after every move and rebuilt when a grain left its skin.
    """

    def __init__(self, sim: LargeSimulation, dt_start: float, dt_max: float, max_move: float = 0.01,
                 unroll: int = 4, force_tol: float | None = None):  # fmt: skip
        self.sim = sim
        self.force_tol = force_tol
        st = sim.st
        B, nb = sim.B, sim.nblk
        self.unroll = int(unroll)
        self.v = ti.Vector.field(2, st.real, shape=(B, sim.N))
        self.fdt = ti.field(st.real, shape=B)
        self.alpha = ti.field(st.real, shape=B)
        self.n_pos = ti.field(ti.i32, shape=B)
        self.iters = ti.field(ti.i64, shape=B)
        self.done = ti.field(ti.i32, shape=B)
        self.mix = ti.Vector.field(3, st.real, shape=B)  # move (1), mixing alpha, |v|/|F| (-1: zero v)
        self.shrink = ti.field(st.real, shape=B)
        self.part = ti.Vector.field(4, st.real, shape=(B, nb))  # residual, power, |F|^2, |v|^2 per block
        self.dt_max = float(dt_max)
        self.max_move = float(max_move)
        self._init(float(dt_start))

    @ti.kernel
    def _init(self, dt_start: float):
        for b in range(self.sim.B):
            self.fdt[b] = dt_start
            self.alpha[b] = ALPHA0
            self.n_pos[b] = 0
            self.iters[b] = 0
            self.done[b] = 0

    @ti.kernel
    def _get_state(self, out: ti.types.ndarray()):
        for b in range(self.sim.B):
            out[b, 0] = self.iters[b]
            out[b, 1] = self.done[b]

    def _state(self) -> np.ndarray:
        out = np.zeros((self.sim.B, 2), np.int64)
        self._get_state(out)
        return out

    @ti.kernel
    def _iterate(self, nbr: ti.template(), n: ti.i32, f_tol: float) -> ti.i32:
        self.sim._flags[None] = 0
        for s in ti.static(range(self.unroll)):
            self.sim._go[None] = 0
            if self.sim._flags[None] == 0 and s < n:
                self.sim._go[None] = 1
            ti.loop_config(block_dim=self.sim._block_dim)
            for t in range(self.sim.B * self.sim.nblk):
                b = t // self.sim.nblk
                if self.sim._go[None] != 0 and self.done[b] == 0:
                    blk = t - b * self.sim.nblk
                    res = 0.0
                    power = 0.0
                    fnorm2 = 0.0
                    vnorm2 = 0.0
                    for i in range(blk * BLOCK, ti.min((blk + 1) * BLOCK, self.sim.N)):
                        f = self._force(nbr, b, i) * self.sim.st.free[b, i]
                        self.sim.st.force[b, i] = f
                        res = ti.max(res, f.norm())
                        power += f.dot(self.v[b, i])
                        fnorm2 += f.dot(f)
                        vnorm2 += self.v[b, i].dot(self.v[b, i])
                    self.part[b, blk] = ti.Vector([res, power, fnorm2, vnorm2])
            for b in range(self.sim.B):
                self.mix[b] = ti.Vector([0.0, 0.0, 0.0])
                if self.sim._go[None] != 0 and self.done[b] == 0:
                    res = 0.0
                    power = 0.0
                    fnorm2 = 0.0
                    vnorm2 = 0.0
                    for blk in range(self.sim.nblk):
                        p = self.part[b, blk]
                        res = ti.max(res, p[0])
                        power += p[1]
                        fnorm2 += p[2]
                        vnorm2 += p[3]
                    if res < f_tol:
                        self.done[b] = 1
                    else:
                        dt = self.fdt[b]
                        if power > 0:
                            a = self.alpha[b]
                            self.mix[b] = ti.Vector([1.0, a, ti.sqrt(vnorm2 / fnorm2)])
                            self.n_pos[b] += 1
                            if self.n_pos[b] > N_MIN:
                                self.fdt[b] = ti.min(dt * F_INC, self.dt_max)
                                self.alpha[b] = a * F_ALPHA
                        else:
                            self.mix[b] = ti.Vector([1.0, 0.0, -1.0])
                            self.n_pos[b] = 0
                            self.fdt[b] = dt * F_DEC
                            self.alpha[b] = ALPHA0
            ti.loop_config(block_dim=self.sim._block_dim)
            for t in range(self.sim.B * self.sim.nblk):
                b = t // self.sim.nblk
                if self.mix[b][0] != 0:
                    blk = t - b * self.sim.nblk
                    dt = self.fdt[b]
                    a = self.mix[b][1]
                    scale = self.mix[b][2]
                    biggest = 0.0
                    for i in range(blk * BLOCK, ti.min((blk + 1) * BLOCK, self.sim.N)):
                        v = self.v[b, i]
                        if scale < 0:
                            v = ti.zero(v)
                        else:
                            v = (1 - a) * v + a * scale * self.sim.st.force[b, i]
                        v = v + dt / self.sim.st.mass[b, i] * self.sim.st.force[b, i]
                        self.v[b, i] = v
                        biggest = ti.max(biggest, dt * v.norm())
                    self.part[b, blk][0] = biggest
            for b in range(self.sim.B):
                if self.mix[b][0] != 0:
                    biggest = 0.0
                    for blk in range(self.sim.nblk):
                        biggest = ti.max(biggest, self.part[b, blk][0])
                    shrink = 1.0
                    if biggest > self.max_move:
                        shrink = self.max_move / biggest
                    self.shrink[b] = shrink
                    self.iters[b] += 1
            for b, i in self.sim.px:
                if self.mix[b][0] != 0:
                    x = self.sim.st.r[0, b, i] + self.shrink[b] * self.fdt[b] * self.v[b, i]
                    self.sim.st.r[0, b, i] = x
                    self.sim.px[b, i] = x
                    d = x - self.sim.nl.ref[b, i]
                    if d.dot(d) > self.sim.nl.half_skin2[b]:
                        ti.atomic_or(self.sim._flags[None], _REBUILD)
        return self.sim._flags[None]

    @ti.func
    def _force(self, nbr: ti.template(), b, i):
        """Force on grain i at the positions px, without the dashpot (FIRE's velocities are fictitious)."""
        g = b * self.sim.N + i
        rc = self.sim.rc_f[b]
        f = ti.zero(self.sim.px[b, i])
        for k in range(self.sim.nl.start[g], self.sim.nl.start[g + 1]):
            j = nbr[k]
            f += cut_pair_force(
                self.sim.px, self.sim.pv, self.sim.st, b, i, j, 1.0, rc, ti.static(self.sim.binding), False
            )
        return f

    def _iterations(self, n_iter: int) -> None:
        sim = self.sim
        sim._ensure_list(predicted=False)
        left = n_iter
        while left > 0:
            n = min(self.unroll, left)
            flags = int(self._iterate(sim.nl.nbr, n, self.force_tol))
            left -= n
            if flags & _REBUILD:
                sim._set_ref()
                sim.nl.build()
                sim.rebuilds += 1
            if self._state()[:, 1].all():
                break

    @property
    def converged(self) -> np.ndarray:
        return self._state()[:, 1].astype(bool)

    @property
    def iterations(self) -> np.ndarray:
        return self._state()[:, 0]


def _first_max(values: np.ndarray, index: np.ndarray) -> tuple[float, int]:
    """Largest value over blocks (0 if none is positive) and the grain of the first block holding it."""
    worst, worst_i = 0.0, -1
    for v, i in zip(values.tolist(), index.tolist(), strict=True):
        if v > worst:
            worst, worst_i = v, int(i)
    return worst, worst_i


# ----------------------------------------------------------------- truncation
def truncation_report(model: Model, cutoff: float, size: float | None = None) -> dict:
    """What cutting the binding at ``cutoff`` (units of D) leaves out, against the contact forces.

    - ``tail_force_at_cutoff``: the largest pair's binding force k_ij b_i b_j / rc^2 where the
      cut drops it (the force jumps by this much at rc);
    - ``contact_force_typical``: k_r times a typical overlap, the overlap that balances one
      such bond at contact, k b b / (k_r D^2) (MODEL.md: at rest the binding compresses the
      contacts by about k1 / k_r); so the contact force is k b b / D^2;
    - ``tail_over_contact``: their ratio, (D / rc)^2;
    - ``energy_shift_per_pair``: k b b / rc, the constant by which the reported (shifted)
      pair potential differs from the uncut one;
    - with ``size`` (a length, e.g. the block's width): for a grain on the flat free surface of
      a hexagonal block (number density 2 / (sqrt(3) D^2)), the continuum estimates of the
      normal binding pull it gets from grains between D and rc (``surface_pull_kept``,
      2 k b b rho ln(rc / D)) and from those between rc and ``size`` that the cut leaves out
      (``surface_pull_cut``, 2 k b b rho ln(size / rc)). In the bulk the cut tail cancels by
      symmetry; at a surface it does not, and with 1/r^2 in 2-D it grows like ln(size).
    """
    rc_units = validate_cutoff(cutoff, "cutoff")
    D = model.diameter
    rc = rc_units * D
    bb = np.asarray(model.b, dtype=float)
    kbb = float((model.k_table() * np.outer(bb, bb)).max())
    tail = kbb / rc**2 if math.isfinite(rc) else 0.0
    overlap = kbb / (model.k_r * D**2)
    contact = model.k_r * overlap
    out = {
        "cutoff": rc_units,
        "rc": rc,
        "kbb_max": kbb,
        "tail_force_at_cutoff": tail,
        "typical_overlap": overlap,
        "contact_force_typical": contact,
        "tail_over_contact": tail / contact if contact > 0 else (0.0 if tail == 0 else math.inf),
        "energy_shift_per_pair": kbb / rc if math.isfinite(rc) else 0.0,
        "convention": "force cut (jumps by tail_force_at_cutoff at rc), potential shifted to be continuous",
    }
    if size is not None:
        rho = 2.0 / (math.sqrt(3.0) * D**2)
        kept = 2.0 * kbb * rho * math.log(min(rc, max(size, D)) / D)
        cut = 2.0 * kbb * rho * math.log(size / rc) if math.isfinite(rc) and size > rc else 0.0
        out.update(
            size=float(size),
            surface_pull_kept=kept,
            surface_pull_cut=cut,
            surface_cut_fraction=cut / (kept + cut) if kept + cut > 0 else 0.0,
        )
    return out


def _np_real():
    return np.float64 if backend.ensure().precision == "f64" else np.float32


__all__ = [
    "DEFAULT_SKIN",
    "LARGE_N_THRESHOLD",
    "LargeFire",
    "LargeSimulation",
    "cut_pair_force",
    "truncation_report",
    "use_large",
    "validate_cutoff",
]
