"""Systems in parallel: the layout for the paper's strip and for batches of many small systems.

The parallel loop runs over systems; each system's steps, and its grains, are serial inside it.
A chunk of many steps is one kernel launch, and a system that has settled, hit its step cap or
diverged stops costing work. Systems of up to ``registers.MAX_GRAINS`` grains step with the whole
system in registers (:mod:`taigran.engine.registers`); larger ones read and write the fields
(the loop below). Both are bit-identical (tests/test_small.py).
"""

import importlib
from collections.abc import Sequence

import numpy as np
import taichi as ti

from .. import backend
from ..errors import InputError
from ..integrators import SCHEMES
from ..physics.contact.tangential import NO_ROLLING
from ..physics.sums import dashpot_row, gather_all, gather_turning
from . import registers as register_layout  # (``registers`` is also Simulation's argument)
from .base import Engine
from .checks import (
    add_grain_terms,
    add_pair_terms,
    add_turning_terms,
    add_wall_terms,
    after_step,
    check_fields,
    next_step,
    not_finite,
)
from .plan import register_kernel
from .rotation import acquire_rotation, check_dense_memory, correct_angle
from .state import free_axes, load_derivatives, load_scaled, store_derivatives, store_scaled
from .systems import RUNNING, SYS, SettleCriteria, SystemSpec
from .walls import place_walls


@ti.data_oriented
class BatchedEngine(Engine):
    """B systems of N grains, one integrator, one time step per system, the systems in parallel."""

    ROTATES = True  # the fields loop and the register layout's three kernels
    ROTATES_OFF_CPU = False  # these turn grains on the CPU only (the threads layout is the GPU's)
    WALLS = True  # the fields loop and the register layout's registers and pairs kernels
    PERIODIC = True  # the fields loop and the register loop

    def __init__(
        self,
        systems: Sequence[SystemSpec] | SystemSpec,
        dt: float | Sequence[float] = 1e-3,
        scheme: str = "gear5",
        overlap_limit: float = 0.5,
        energy_guard: float | None = 0.05,
        registers: bool | None = None,
        dt_check: str = "refuse",
        events: bool = False,
        kernel: str | None = None,
    ):
        super().__init__(systems, dt, scheme, overlap_limit, dt_check)
        # Small systems step with the whole system in registers, bit-identical to the fields loop
        # and ~2x faster for the 15-grain strip; ``registers=False`` forces the fields loop.
        limit = register_layout.MAX_GRAINS
        rotating = self.law.rotating
        self.registers = self.N <= limit if registers is None else bool(registers)
        if self.registers and self.N > limit:
            raise InputError("registers", registers, f"systems of at most {limit} grains")
        off_cpu = backend.actual_arch() != "cpu" and not self.ROTATES_OFF_CPU
        if rotating and off_cpu:
            raise InputError("backend.arch", backend.actual_arch(), "cpu with a tangential law (model.tangential): "
                             "friction and rotation run in the register layout and the fields loop on the CPU, the "
                             "threads layout on a GPU")  # fmt: skip
        # The event-aware contact step: Verlet split at each contact switch (registers layout only).
        self.events = bool(events)
        if self.events and rotating:
            raise InputError("integrator.events", events, "false with a tangential law (model.tangential): the "
                             "event-aware step has no rotation")  # fmt: skip
        if self.events and (not self.integrator.EVENTS or not self.registers):
            raise InputError(
                "integrator.events",
                events,
                f"false here: the event-aware step needs scheme = verlet and at most {limit} grains "
                "(a Gear-5 step across the switch would also need its higher derivatives restarted: not built)",
            )
        self.layout = "registers" if self.registers else "batched"
        # The step kernel of the register layout (all give the same bits): ``registers`` (one system
        # per thread), ``pairs`` (one system per thread, its pairs in vector lanes) or ``lanes``
        # (8 systems per thread in vector lanes); ``None`` picks the fastest (``plan.register_kernel``).
        if kernel is not None and not self.registers:
            raise InputError("kernel", kernel, f"left out for systems of more than {limit} grains")
        self._kernel_given = kernel
        walls = bool(self.law.walls)
        periodic = any(self.law.periodic)
        self.kernel = (kernel or register_kernel(self.B, self.events, walls=walls, periodic=periodic)) \
            if self.registers else ""  # fmt: skip
        if periodic and (self.kernel in ("lanes", "pairs") or self.events):
            why = f"kernel = '{self.kernel}'" if self.kernel in ("lanes", "pairs") else "integrator.events"
            raise InputError("SystemSpec.box", "periodic", f"no periodic axis with {why}: periodic boxes run in the "
                             "register loop and the fields loop")  # fmt: skip
        if walls and (self.kernel == "lanes" or self.events):
            why = "kernel = 'lanes'" if self.kernel == "lanes" else "integrator.events"
            raise InputError("SystemSpec.walls", "given", f"none with {why}: walls run in the registers and pairs "
                             "kernels and the fields loop")  # fmt: skip
        if self.kernel not in ("registers", "") and (self.events or backend.actual_arch() != "cpu"):
            why = "integrator.events" if self.events else f"backend.arch = {backend.actual_arch()}"
            raise InputError("kernel", kernel, f"'registers' with {why} (the {self.kernel} kernel is a CPU kernel)")
        self._kernel = _kernel_module(self.kernel or "registers")
        self._stride = _stride(self.B)
        if rotating:
            self._load_rotation(acquire_rotation(self.B, self.N, self, self.law.rolling != NO_ROLLING))
        self._start(energy_guard)

    def record_dissipation(self) -> None:
        """``Engine.record_dissipation``; a batch the lanes kernel would step takes the pairs kernel (the same bits:
        the lanes kernel books no ledger)."""
        if self._kernel_given == "lanes":
            raise InputError("kernel", "lanes", "'pairs' or 'registers' with record_dissipation (the lanes kernel "
                             "books no ledger)")  # fmt: skip
        super().record_dissipation()
        if self.kernel == "lanes":
            self.kernel, self._kernel = "pairs", _kernel_module("pairs")

    def _refuse_rotation(self, layout: str) -> None:
        super()._refuse_rotation(layout)
        if self.law.rotating:  # (Engine asks before it makes the State: no field made for a batch refused)
            check_dense_memory(self.B, self.N, self.law.tangential, self.law.rolling != NO_ROLLING)

    # The kernels are module functions of the State (below), not methods: an engine built on a
    # State another engine used (state.acquire_state) then runs the kernels compiled for it.
    def _compute_forces(self) -> None:
        _forces(self.st, self.rot, self.led, self.law)

    def _diagnose(self) -> np.ndarray:
        _diagnose(self.st, self.rot, self.led, self._stride, self.law)
        return self.st.get_part()

    # ------------------------------------------------------------------ stepping
    def _step(self, n_steps: int, settle: SettleCriteria | None) -> None:
        # On Vulkan a launch takes at most vulkan_launch_steps(N) steps (see there); elsewhere one launch.
        per_launch = vulkan_launch_steps(self.N) if backend.actual_arch() == "vulkan" else n_steps
        done = 0
        while done < n_steps:
            n = min(per_launch, n_steps - done)
            self._launch(n, settle)
            done += n
            if done < n_steps and not (self.st.get_sys()[:, SYS["status"]] == RUNNING).any():
                break  # every system stopped: no more launches

    def _launch(self, n_steps: int, settle: SettleCriteria | None) -> None:
        s = settle or SettleCriteria()
        running = np.flatnonzero(self.st.get_sys()[:, SYS["status"]] == RUNNING).astype(np.int32)
        # Indices of the systems still running: the parallel loop covers only these, so
        # threads stay evenly loaded as systems settle at different times.
        self.st.put_active(running)
        stride = getattr(self._kernel, "stride", _stride)(running.size)
        args = (running.size, stride, int(n_steps), int(settle is not None),
                self._check_every(s), s.force_tol, s.kinetic_tol, *self._energy_tols(s))  # fmt: skip
        if self.registers:
            # The register-layout kernels compile without Taichi's CFG pass: 3-4x faster, the same run
            # time and bits (backend.without_cfg_pass; engine.lanes turns it off for itself too).
            with backend.without_cfg_pass():
                self._kernel.advance(self.st, self.rot, self.led, self.st.active, *args, self.overlap_limit, self.N,
                                     self.scheme, self.law, self.events)  # fmt: skip
        else:
            _advance(self.st, self.rot, self.led, *args, self.overlap_limit, self.scheme, self.law)


# Mesa's software Vulkan driver (lavapipe) ends a shader's loops after 65,535 iterations in all,
# silently: measured 2026-12-16, one launch of the register loop stopped after 465 steps of the
# 15-grain strip (141 loop iterations a step) and 1,326 of 8 grains, its last step's force sum cut
# short, so a run drifted from the CPU's by 1e-5 in x. Launches of at most half that budget keep every
# loop whole: a launch every 114 steps of the strip (vulkan_launch_steps(15)), on a real GPU too.
LAVAPIPE_LOOP_BUDGET = 32768


def vulkan_launch_steps(n_grains: int) -> int:
    """Steps per Vulkan launch for systems of n_grains: the loop iterations of a step (pairs, grains and
    checks, at most ~N^2 + 4 N) within LAVAPIPE_LOOP_BUDGET."""
    return max(1, LAVAPIPE_LOOP_BUDGET // (n_grains * n_grains + 4 * n_grains))


# Step kernels of the register layout, by name: each module has ``advance`` with the signature of
# ``registers.advance`` and may have ``stride(n_active)`` (the parallel loop's spread, default ``_stride``).
KERNELS = ("registers", "lanes", "pairs")


def _kernel_module(name: str):
    if name not in KERNELS:
        raise InputError("kernel", name, f"one of {', '.join(KERNELS)}")
    return importlib.import_module(f"{__package__}.{name}")


@ti.kernel
def _forces(st: ti.template(), rot: ti.template(), led: ti.template(), law: ti.template()):
    for b, i in ti.ndrange(st.B, st.N):
        if ti.static(law.rotating):  # the stored tangential displacements read, not grown (no step taken)
            st.force[b, i], rot.torque[b, i] = gather_turning(st, rot, led, st.src, b, i, 1.0 / st.dt[b], st.rc[b],
                                                              law, False)  # fmt: skip
        else:
            st.force[b, i] = gather_all(st, st.src, b, i, 1.0 / st.dt[b], st.rc[b], law)


@ti.kernel
def _advance(st: ti.template(), rot: ti.template(), led: ti.template(), n_active: ti.i32, stride: ti.i32,
             n_steps: ti.i64, settle: ti.i32,
             check_every: ti.i64, f_tol: float, ke_tol: float, guard: float, rise: float, overlap_limit: float,
             scheme: ti.template(), law: ti.template()):  # fmt: skip
    """The fields loop: up to n_steps steps of every active system, each system serial in one thread."""
    order = ti.static(SCHEMES[scheme].ORDER)
    for t in range(n_active * stride):
        if t % stride != 0:
            continue
        b = st.active[t // stride]
        # Per-system counters live in registers during the chunk: writing them to
        # adjacent field slots every step would share cache lines between threads.
        dt = st.dt[b]
        inv_dt = 1.0 / dt
        half_dt2 = 0.5 * dt * dt
        c0, rc = st.c0[b], st.rc[b]
        status = st.status[b]
        steps = st.steps[b]
        cap = st.max_steps[b]
        k, go = ti.i64(0), True
        while go:
            status, k, go = next_step(status, steps, cap, k, n_steps)
            if not go:
                break
            place_walls(st, b, steps + 1, law)  # where the step's forces are taken
            for i in range(st.N):
                r0, r1, r2, r3, r4, r5 = load_derivatives(st, b, i, order)
                store_derivatives(st, b, i, order, SCHEMES[scheme].predict(r0, r1, r2, r3, r4, r5))
                if ti.static(law.rotating):
                    a0, a1, a2, a3, a4, a5 = load_scaled(rot.theta, b, i, order)
                    store_scaled(rot.theta, b, i, order, SCHEMES[scheme].predict(a0, a1, a2, a3, a4, a5))
            for i in range(st.N):
                if ti.static(law.rotating):
                    st.force[b, i], rot.torque[b, i] = gather_turning(st, rot, led, st.src, b, i, inv_dt, rc, law,
                                                                      True)  # fmt: skip
                else:
                    st.force[b, i] = gather_all(st, st.src, b, i, inv_dt, rc, law)
                dashpot_row(st, led, st.src, b, i, inv_dt, law)  # (the ledger's normal term, where it keeps one)
            bad = -1
            for i in range(st.N):
                r0, r1, r2, r3, r4, r5 = load_derivatives(st, b, i, order)
                h2m = half_dt2 / st.mass[b, i]
                r = SCHEMES[scheme].correct(r0, r1, r2, r3, r4, r5, h2m, st.force[b, i], free_axes(st, b, i), c0)
                store_derivatives(st, b, i, order, r)
                if not_finite(st.r[0, b, i]):
                    bad = i
                if ti.static(law.rotating):
                    a = correct_angle(scheme, rot, b, i, load_scaled(rot.theta, b, i, order), half_dt2, c0)
                    store_scaled(rot.theta, b, i, order, a)
            steps, status, due = after_step(st, b, status, steps, bad, check_every, cap)
            if due:
                status = check_fields(st, b, status, steps, overlap_limit, settle, f_tol, ke_tol, guard, rise, law,
                                      rot, led)  # fmt: skip
        st.status[b] = status
        st.steps[b] = steps


@ti.kernel
def _diagnose(st: ti.template(), rot: ti.template(), led: ti.template(), stride: ti.i32, law: ti.template()):
    for t in range(st.B * stride):
        if t % stride != 0:
            continue
        b = t // stride
        inv_dt = 1.0 / st.dt[b]
        rc = st.rc[b]
        ke, pe, res, fl, fr, mo = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for i in range(st.N):
            f = ti.zero(st.force[b, i])
            if ti.static(law.rotating):
                f, rot.torque[b, i] = gather_turning(st, rot, led, st.src, b, i, inv_dt, rc, law, False)
            else:
                f = gather_all(st, st.src, b, i, inv_dt, rc, law)
            st.force[b, i] = f
            ke, res, fl, fr = add_grain_terms(st, b, i, f, inv_dt, ke, res, fl, fr)
            if ti.static(law.rotating):
                ke, pe, res = add_turning_terms(st, rot, b, i, inv_dt, ke, pe, res, law)
            for j in range(i + 1, st.N):
                pe, mo = add_pair_terms(st, st.src, b, i, j, rc, pe, mo, law)
            pe, mo = add_wall_terms(st, b, i, st.r[0, b, i], pe, mo, law)
        st.part[b, 0] = ti.Vector([ke, pe, res, fl, fr, mo])


def _stride(n_systems: int) -> int:
    """A thread per system's share of the outer loop (``backend.spread``)."""
    return backend.spread(n_systems)


Simulation = BatchedEngine  # the public front door's name for the batched layout (taigran.Simulation)
