"""Grains in parallel inside each system: the GPU layout for batches of small systems.

The CPU layouts run one system per thread (:mod:`taigran.engine.batched`), which on a GPU leaves a
batch of six 15-grain strips with six threads. Here every phase of a step is its own parallel loop
over (system, grain): predict every grain, gather every grain's force (``sums.gather_all``, ascending
j, the fields loop's sum), correct every grain, then the per-system bookkeeping over systems (step
count, status, the periodic checks of :mod:`taigran.engine.checks`, serial in each system as there).
Consecutive top-level loops of a Taichi kernel run as separate tasks in order, so each phase sees the
previous one complete: a grid-wide barrier on a GPU. A launch runs ``STEPS_PER_LAUNCH`` steps,
unrolled at compile time (few, so the kernel compiles quickly); the per-system status, step count and
the steps taken in this ``advance`` stay in fields between the phases and launches.

Each grain's arithmetic is the fields loop's, in the same order, and the checks run serially per
system as there: on the CPU this layout gives the fields loop's bits (tests/test_threads.py).

With a tangential law the grains turn as in the fields loop, phase by phase: the angles are predicted and
corrected beside the positions, and the gather (``sums.gather_turning``) writes only its grain's row of the
pairs' displacements, which keeps the phase race-free (tests/test_friction.py holds it to the fields loop's bits,
tests/test_vulkan.py runs it on lavapipe).
"""

import math
from collections.abc import Sequence

import numpy as np
import taichi as ti

from ..errors import InputError
from ..integrators import SCHEMES
from ..physics.sums import dashpot_row, gather_all, gather_turning
from .batched import LAVAPIPE_LOOP_BUDGET, BatchedEngine
from .checks import after_step, check_fields, next_step, not_finite
from .plan import THREADS_MAX_GRAINS
from .rotation import correct_angle
from .state import free_axes, load_derivatives, load_scaled, pooled, store_derivatives, store_scaled
from .systems import RUNNING, SYS, SettleCriteria, SystemSpec

# Steps per launch, unrolled: each is four parallel loops (tasks). Measured on lavapipe (2026-12-17,
# benchmarks/vulkan_layouts.py, the strain scene's 6 strips): 1, 2, 4, 8 steps a launch ran 3052,
# 3201, 3918, 3448 steps/s and compiled in 0.7, 1.7, 4.3, 13.6 s (a second run, the machine busier:
# 2483, 2498, 2825, 2762); with 64 or 256 strips all four within 15 % of each other. 4: the fastest
# for the scene's batch at a compile of seconds.
STEPS_PER_LAUNCH = 4
# The largest system this layout takes (plan.THREADS_MAX_GRAINS): its serial periodic check must fit
# lavapipe's loop budget.
MAX_GRAINS = THREADS_MAX_GRAINS
assert MAX_GRAINS * (MAX_GRAINS + 1) // 2 <= LAVAPIPE_LOOP_BUDGET
# With a tangential law the periodic check also sums every contact's spring energy (N^2 iterations in all), and
# the diagnostics, one thread a system, about 3 N^2 (the gather's two passes a grain, the pair and the spring
# energies): within lavapipe's whole 65,535 (batched.LAVAPIPE_LOOP_BUDGET is half of it), 147 grains.
MAX_TURNING_GRAINS = math.isqrt((2 * LAVAPIPE_LOOP_BUDGET - 1) // 3)
assert MAX_TURNING_GRAINS**2 <= LAVAPIPE_LOOP_BUDGET

# How many launches go by between looks at whether any system still runs (each look waits for the
# device); the launches in between cost little once every system has stopped.
LAUNCHES_PER_LOOK = 16


@ti.data_oriented
class ThreadFields:
    """Per-system step state the phases of a launch hand on to each other."""

    def __init__(self, n_systems: int, n_grains: int):
        self.k = ti.field(ti.i64, shape=n_systems)  # steps taken in this advance()
        self.B, self.N = n_systems, n_grains


@ti.data_oriented
class ThreadsEngine(BatchedEngine):
    """B systems of N grains, one thread per (system, grain) in each phase of a step."""

    ROTATES = True
    # (its step places no walls and takes no minimum image: make_engine keeps such batches off it)
    WALLS = False
    PERIODIC = False
    ROTATES_OFF_CPU = True  # its turning is the fields loop's, phase by phase (the module docstring)

    def __init__(
        self,
        systems: Sequence[SystemSpec] | SystemSpec,
        dt: float | Sequence[float] = 1e-3,
        scheme: str = "gear5",
        overlap_limit: float = 0.5,
        energy_guard: float | None = 0.05,
        dt_check: str = "refuse",
        steps_per_launch: int = STEPS_PER_LAUNCH,
    ):
        if int(steps_per_launch) < 1:
            raise InputError("steps_per_launch", steps_per_launch, "a whole number >= 1")
        specs = [systems] if isinstance(systems, SystemSpec) else systems
        n = specs[0].n
        if n > MAX_GRAINS:
            raise InputError("systems", n, f"systems of at most {MAX_GRAINS} grains in the threads layout")
        if n > MAX_TURNING_GRAINS and any(s.model.rotates for s in specs):
            raise InputError("systems", n, f"systems of at most {MAX_TURNING_GRAINS} grains in the threads layout with "
                             "a tangential law (model.tangential): its checks and diagnostics, serial in a system, "
                             "must fit lavapipe's loop budget")  # fmt: skip
        self.steps_per_launch = int(steps_per_launch)
        super().__init__(systems, dt, scheme, overlap_limit, energy_guard, registers=False, dt_check=dt_check)
        self.layout = "threads"
        self.tf = pooled(ThreadFields, self.B, self.N, self)

    def _step(self, n_steps: int, settle: SettleCriteria | None) -> None:
        s = settle or SettleCriteria()
        running = np.flatnonzero(self.st.get_sys()[:, SYS["status"]] == RUNNING).astype(np.int32)
        self.st.put_active(running)
        self.tf.k.fill(0)
        args = (running.size, int(n_steps), int(settle is not None), self._check_every(s), s.force_tol,
                s.kinetic_tol, *self._energy_tols(s), self.overlap_limit)  # fmt: skip
        per = self.steps_per_launch
        launches = -(-int(n_steps) // per)
        for n in range(launches):
            _advance(self.st, self.tf, self.rot, self.led, *args, per, self.scheme, self.law)
            if (n + 1) % LAUNCHES_PER_LOOK == 0 and n + 1 < launches and not self.running.any():
                break  # every system stopped: no more launches


@ti.kernel
def _advance(st: ti.template(), tf: ti.template(), rot: ti.template(), led: ti.template(), n_active: ti.i32,
             n_steps: ti.i64,
             settle: ti.i32, check_every: ti.i64, f_tol: float, ke_tol: float, guard: float, rise: float,
             overlap_limit: float, per_launch: ti.template(), scheme: ti.template(), law: ti.template()):  # fmt: skip
    """``per_launch`` steps of every active system that still runs and has steps left of n_steps."""
    order = ti.static(SCHEMES[scheme].ORDER)
    for _ in ti.static(range(per_launch)):
        # Whether a system takes this step is read from its status and counters, which only the
        # last phase writes: every phase of the step sees the same answer.
        # Loops over the batch's whole (fixed) shape, the running systems first (st.active), not over
        # ti.ndrange(n_active, N): a loop whose bounds are known only at run time is launched on
        # Vulkan as a grid of ~65,536 invocations that stride over it, measured 100x slower a step
        # on lavapipe (17 ms vs 0.17 ms for the strain scene's 6 x 15 grains, 2026-12-17).
        for t, i in ti.ndrange(st.B, st.N):
            b = st.active[t]
            if t < n_active and _goes(st, tf, b, n_steps):
                r0, r1, r2, r3, r4, r5 = load_derivatives(st, b, i, order)
                store_derivatives(st, b, i, order, SCHEMES[scheme].predict(r0, r1, r2, r3, r4, r5))
                if ti.static(law.rotating):
                    a0, a1, a2, a3, a4, a5 = load_scaled(rot.theta, b, i, order)
                    store_scaled(rot.theta, b, i, order, SCHEMES[scheme].predict(a0, a1, a2, a3, a4, a5))
        for t, i in ti.ndrange(st.B, st.N):
            b = st.active[t]
            if t < n_active and _goes(st, tf, b, n_steps):
                if ti.static(law.rotating):  # grain i's row of pair displacements only: the gather stays race-free
                    st.force[b, i], rot.torque[b, i] = gather_turning(st, rot, led, st.src, b, i, 1.0 / st.dt[b],
                                                                      st.rc[b], law, True)  # fmt: skip
                else:
                    st.force[b, i] = gather_all(st, st.src, b, i, 1.0 / st.dt[b], st.rc[b], law)
                dashpot_row(st, led, st.src, b, i, 1.0 / st.dt[b], law)  # (the ledger, where it keeps one)
        for t, i in ti.ndrange(st.B, st.N):
            b = st.active[t]
            if t < n_active and _goes(st, tf, b, n_steps):
                dt = st.dt[b]
                r0, r1, r2, r3, r4, r5 = load_derivatives(st, b, i, order)
                h2m = 0.5 * dt * dt / st.mass[b, i]
                r = SCHEMES[scheme].correct(r0, r1, r2, r3, r4, r5, h2m, st.force[b, i], free_axes(st, b, i), st.c0[b])
                store_derivatives(st, b, i, order, r)
                if not_finite(st.r[0, b, i]):
                    ti.atomic_max(st.bad[b], i)  # the last non-finite grain, as the serial loop names it
                if ti.static(law.rotating):
                    a = correct_angle(scheme, rot, b, i, load_scaled(rot.theta, b, i, order), 0.5 * dt * dt, st.c0[b])
                    store_scaled(rot.theta, b, i, order, a)
        for t in range(st.B):
            if t < n_active:
                _finish_step(st, tf, rot, led, st.active[t], n_steps, check_every, settle, f_tol, ke_tol, guard,
                             rise, overlap_limit, law)  # fmt: skip


@ti.func
def _goes(st: ti.template(), tf: ti.template(), b, n_steps):
    """Whether system b takes the step (engine.checks.next_step's answer, without its writes)."""
    return tf.k[b] < n_steps and st.status[b] == RUNNING and st.steps[b] < st.max_steps[b]


@ti.func
def _finish_step(st: ti.template(), tf: ti.template(), rot: ti.template(), led: ti.template(), b, n_steps,
                 check_every, settle, f_tol, ke_tol, guard, rise, overlap_limit, law: ti.template()):  # fmt: skip
    """The step's bookkeeping for system b, serially as the fields loop does it: ``capped`` once it has
    reached its cap; if it took the step, count it and run the periodic check when due."""
    steps, cap = st.steps[b], st.max_steps[b]
    status, k, go = next_step(st.status[b], steps, cap, tf.k[b], n_steps)
    tf.k[b] = k
    due = False
    if go:
        steps, status, due = after_step(st, b, status, steps, st.bad[b], check_every, cap)
        st.bad[b] = -1  # as the fields loop leaves it
    if due:
        status = check_fields(st, b, status, steps, overlap_limit, settle, f_tol, ke_tol, guard, rise, law,
                              rot, led)  # fmt: skip
    st.status[b] = status
    st.steps[b] = steps


ThreadSimulation = ThreadsEngine  # the layout's older name, kept for existing callers
