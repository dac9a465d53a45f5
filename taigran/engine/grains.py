"""Grains in parallel over a cell-built neighbour list: the layout for assemblies of 10^3 to 10^6 grains.

The batched layout runs each system's grains serially inside one thread and sums all pairs:
right for the paper's 15-grain strip and for batches of many small systems, quadratic in N.
``GrainsEngine`` has the same interface (:class:`taigran.engine.base.Engine`):

- the binding is cut at ``cutoff`` (in units of D, at least the contact distance, so contact is
  always inside it); the pairs within ``cutoff + skin`` come from a ``cells.NeighbourList``,
  rebuilt only when some grain has moved more than ``skin / 2`` since the last build;
- every step phase is a loop over all grains of all running systems: one kernel launch runs up to
  ``unroll`` steps, each as two parallel loops (forces at the predicted state; predict + correct
  + the next predicted state and the list check), and stops early when the list must be rebuilt
  or a position became non-finite;
- forces are gathered (``sums.gather_list``): each grain sums its neighbours in ascending index
  order, exactly as ``sums.gather_all`` does over all grains, so a run is bit-reproducible and,
  with every pair inside the cutoff, steps the same numbers as the batched layout;
- on the CPU the step takes each pair once (``pair_loop="half"``, the default there): a system's
  grains are cut into ``ranges`` contiguous index ranges of about equal numbers of list entries, each swept
  serially in ascending index;
  grain i adds its terms from j > i and pushes the reaction (the pair law is exactly
  antisymmetric) onto j, which thus receives its terms from i < j in ascending i before its own
  turn: the gather's sum, term for term. A grain with a neighbour in another range sums its whole
  list itself, as the gather does, and drops what inner grains pushed onto it; so the bits depend neither on the
  ranges nor on the threads, and the divider (a sqrt and a division or three per pair) works
  half as much. On a GPU a serial sweep would idle the device: the gather stays;
- reductions (kinetic energy, residual force, end-column forces, overlaps) are summed per block of
  grains serially and the blocks in a fixed order: deterministic too.

The truncation (``physics.truncation``): the binding force is cut, not shifted; the reported
potential energy is the shifted one, which the cut force conserves.
"""

import math
from collections.abc import Sequence

import numpy as np
import taichi as ti

from .. import backend
from ..errors import InputError
from ..integrators.gear5 import middle_rate
from ..physics import pair
from ..physics.contact.tangential import NO_ROLLING
from ..physics.pair import BY_OVERLAP, pair_force, tangential_pair_force, touching
from ..physics.sums import (
    StagedSource,
    add_walls,
    book_broken,
    book_dashpot,
    book_turning,
    dashpot_list,
    gather_list,
    scaled_rate,
    sum_start,
    tangential_list,
    typed_pair_force,
)
from ..physics.truncation import validate_cutoff
from .base import Engine
from .cells import NeighbourList
from .checks import (
    add_grain_terms,
    add_pair_check,
    add_pair_terms,
    add_quiet,
    add_slot_terms,
    add_wall_check,
    add_wall_terms,
    not_finite,
)
from .plan import grains_pair_loop
from .rotation import CONSTANTS, MAX_CONTACTS, NO_ROTATION, acquire_slots, correct_angle
from .state import field_bytes, free_axes, load_derivatives, load_scaled, pooled, store_derivatives, store_scaled
from .systems import (
    CAPPED,
    DIVERGED,
    ENERGY,
    ENERGY_RISE,
    NONFINITE,
    OVERLAP,
    RUNNING,
    SETTLED,
    SYS,
    SettleCriteria,
    SystemSpec,
)
from .walls import place_walls

DEFAULT_SKIN = 0.3  # in units of D
DEFAULT_UNROLL = 4  # steps per kernel launch
BLOCK = 256  # grains per block of the deterministic reductions
REBUILD, NONFINITE_FLAG = 1, 2  # bits of the step kernels' flags
PAIR_LOOPS = ("auto", "gather", "half")


class GrainFields:
    """The grains layout's own fields for B systems of N grains (besides the State and the list)."""

    FIELDS = ("px", "pv", "acc", "qx", "qv", "skip2", "_flags", "_go", "_done", "_p_real", "wstep")

    def __init__(self, n_systems: int, n_grains: int):
        real = backend.real()
        B, N, nb = n_systems, n_grains, -(-n_grains // BLOCK)
        self.px = ti.Vector.field(2, real, shape=(B, N))  # position where the next force is taken
        self.pv = ti.Vector.field(2, real, shape=(B, N))  # ... and its scaled velocity (r_1)
        # The half sweep: the reactions pushed onto each grain, and the predicted state of the next
        # step (the step kernel reads px / pv and writes qx / qv, then the other way round).
        self.acc = ti.Vector.field(2, real, shape=(B, N))
        self.qx = ti.Vector.field(2, real, shape=(B, N))
        self.qv = ti.Vector.field(2, real, shape=(B, N))
        # Squared distance from which a pair neither touches nor binds, with a margin far above rounding
        # (f32 included): beyond it the sweep skips the pair (inf: never).
        self.skip2 = ti.field(real, shape=B)
        self._flags = ti.field(ti.i32, shape=())
        self._go = ti.field(ti.i32, shape=())
        self._done = ti.field(ti.i32, shape=())
        self._p_real = ti.Vector.field(6, real, shape=(B, nb))  # per-block partial sums and maxima
        self.wstep = ti.field(ti.i64, shape=B)  # each system's step inside a launch: where its walls stand


# The part of memory_per_grain each of nbytes' fields belongs to (the rest: "state")
MEMORY_PART = {
    **dict.fromkeys(GrainFields.FIELDS, "step"),
    **dict.fromkeys(("cells.nbr", "cells.start", "cells.mid", "cells.inner", "cells.count", "cells.ref",
                     "cells.bounds"), "neighbour_list"),
    **dict.fromkeys(("cells.cell_of", "cells.cell_sorted", "cells.cell_count", "cells.cell_start",
                     "cells.per_system"), "cell_list"),
}  # fmt: skip


@ti.data_oriented
class GrainsEngine(Engine):
    """B systems of N grains (B = 1 is the usual case), the grains in parallel, the binding cut.

    ``cutoff`` (units of D, one per system or one for all) defaults to each model's ``cutoff``
    attribute; ``skin`` (units of D) is the list's margin. ``pair_loop``: "half" (each pair once,
    the CPU's default), "gather" (each pair from both sides, the GPU's), the same bits either way;
    ``ranges``: index ranges per system of the half sweep (default: one per CPU thread).
    """

    layout = "grains"
    ROTATES = True  # each grain keeps its own contacts' slots (engine.rotation.ContactSlots), either pair loop
    WALLS = True  # either pair loop: the walls' pushes after a grain's pairs, as the gather adds them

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
        pair_loop: str = "auto",
        ranges: int | None = None,
    ):
        systems = [systems] if isinstance(systems, SystemSpec) else list(systems)
        ok = isinstance(skin, (int, float)) and not isinstance(skin, bool) and math.isfinite(skin)
        if not ok or skin < 0:
            raise InputError("skin", skin, "a finite number >= 0 (in units of D)")
        if not isinstance(unroll, int) or isinstance(unroll, bool) or not 1 <= unroll <= 64:
            raise InputError("unroll", unroll, "an integer from 1 to 64 (steps per kernel launch)")
        if pair_loop not in PAIR_LOOPS:
            raise InputError("pair_loop", pair_loop, f"one of {PAIR_LOOPS}")
        if ranges is not None and (not isinstance(ranges, int) or isinstance(ranges, bool) or ranges < 1):
            raise InputError("ranges", ranges, "an integer >= 1 (index ranges per system of the half sweep)")
        self.cutoffs = _resolve_cutoffs(systems, cutoff)
        self.diameters = np.array([s.model.diameter for s in systems], dtype=float)
        super().__init__(systems, dt, scheme, overlap_limit, dt_check, rc=self.cutoffs * self.diameters)
        # Unequal grains: the largest pair's contact distance may lie beyond the binding cutoff; the list covers both
        reach = pair.pair_range(self.rc, np.array([s.grain_diameters().max() for s in systems]))
        self.skin = float(skin)
        self.unroll = unroll
        self.nblk = -(-self.N // BLOCK)
        # On a GPU block_dim is threads per block (the CPU backend chunks loops its own way: ``spread`` below).
        on_cpu = backend.actual_arch() == "cpu"
        self._block_dim = 1 if on_cpu else 64
        self.pair_loop = grains_pair_loop() if pair_loop == "auto" else pair_loop
        # One range per thread: each sweep is one task; more ranges only add boundary grains.
        n_ranges = ranges or (backend.cpu_threads() if on_cpu else 1)
        # Fields pooled by shape (state.pooled): an engine of a shape made before, in this process, runs
        # the kernels compiled for it, as the small engines do with their State.
        gf = pooled(GrainFields, self.B, self.N, self)
        for name in GrainFields.FIELDS:
            setattr(self, name, getattr(gf, name))
        self.staged = StagedSource(self.px, self.pv)
        self.staged_q = StagedSource(self.qx, self.qv)
        # The turning fields the kernels take (their stand-in where nothing turns): this step's, the next step's.
        self.turning, self.turning_after = NO_ROTATION, NO_ROTATION
        if self.law.rotating:
            self._load_rotation(acquire_slots(self.B, self.N, self, self.law.rolling != NO_ROLLING))
            self.turning, self.turning_after = self.rot.now, self.rot.after
            self.rot.clear_pushes()
        self.acc.fill(0)  # the half sweep's invariant (zero between sweeps), whoever held the fields before
        self.skip2.from_numpy((reach**2 * (1 + 1e-5)).astype(self.st.np_real()))
        self.nl = NeighbourList(self.B, self.N, reach, self.skin * self.diameters, ranges=n_ranges)
        # The stride that gives every CPU thread its share of the loops over blocks (backend.spread: a loop of
        # fewer than 512 iterations a thread runs on fewer threads); the loops over ranges take the list's.
        self._spread_blocks = backend.spread(self.B * self.nblk) if on_cpu else 1
        self.rebuilds = 0
        self._stage(False)
        self._set_ref()
        self.nl.build()
        self._start(energy_guard)

    # ----------------------------------------------------------- neighbour list
    def _ensure_list(self, predicted: bool) -> None:
        """Stage the positions the next force is taken at; rebuild the list if some grain left its skin."""
        if self._stage(predicted):
            self.rebuild_list()

    def rebuild_list(self) -> None:
        self._set_ref()
        self.nl.build()
        self.rebuilds += 1

    @ti.func
    def _predicted(self, b, i):
        """Position and scaled velocity after the integrator's predict, with its exact arithmetic."""
        p = self._predicted_all(b, i)
        return p[0], p[1]

    @ti.func
    def _predict_correct(self, b, i, half_dt2):
        """The integrator's ``predict`` then ``correct`` on grain i (each grain writes only its own slots);
        returns the new derivatives, so the next step's prediction needs no reload."""
        st = self.st
        r0, r1, r2, r3, r4, r5 = load_derivatives(st, b, i, self.integrator.ORDER)
        r0, r1, r2, r3, r4, r5 = self.integrator.predict(r0, r1, r2, r3, r4, r5)
        h2m = half_dt2 / st.mass[b, i]
        r = self.integrator.correct(r0, r1, r2, r3, r4, r5, h2m, st.force[b, i], free_axes(st, b, i), st.c0[b])
        store_derivatives(st, b, i, self.integrator.ORDER, r)
        return r

    @ti.func
    def flag_if_left_skin(self, b, i, x):
        d = x - self.nl.ref[b, i]
        if d.dot(d) > self.nl.half_skin2[b]:
            ti.atomic_or(self._flags[None], REBUILD)

    @ti.func
    def _predicted_all(self, b, i):
        """Every scaled derivative of grain i's position after the integrator's predict."""
        r0, r1, r2, r3, r4, r5 = load_derivatives(self.st, b, i, self.integrator.ORDER)
        return self.integrator.predict(r0, r1, r2, r3, r4, r5)

    @ti.func
    def _predicted_spin(self, b, i):
        """The angle's scaled derivatives after the integrator's predict."""
        a0, a1, a2, a3, a4, a5 = load_scaled(self.rot.theta, b, i, self.integrator.ORDER)
        return self.integrator.predict(a0, a1, a2, a3, a4, a5)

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
            if ti.static(self.law.rotating):
                w = self.rot.theta[1, b, i]
                if ti.static(self.law.middle_rate):  # the rates the tangential law takes, at the step's middle
                    self.rot.rate[b, i] = scaled_rate(self.st.r, b, i, self.law)
                    w = scaled_rate(self.rot.theta, b, i, self.law)
                if ti.static(predicted):
                    if self.st.status[b] == RUNNING:
                        a = self._predicted_spin(b, i)
                        w = a[1]
                        if ti.static(self.law.middle_rate):
                            r = self._predicted_all(b, i)
                            self.rot.rate[b, i] = middle_rate(r[1], r[2], r[3], r[4], r[5])
                            w = middle_rate(a[1], a[2], a[3], a[4], a[5])
                self.rot.spin[b, i] = w
            self.flag_if_left_skin(b, i, x)
        return self._flags[None]

    @ti.kernel
    def _set_ref(self):
        for b, i in self.px:
            self.nl.ref[b, i] = self.px[b, i]

    # ----------------------------------------------------------------- kernels
    @ti.func
    def gather(self, nbr: ti.template(), b, i, inv_dt, law: ti.template()):
        """Force on grain i of system b at the staged state, from its neighbour list."""
        return gather_list(self.st, self.staged, self.nl, nbr, b, i, inv_dt, self.st.rc[b], law)

    @ti.func
    def gather_into(self, nbr: ti.template(), b, i, inv_dt, update: ti.template()):
        """``gather`` into ``st.force`` (and, where grains turn, the torque into ``rot.torque``, the contacts'
        slots rewritten with ``update``: the step's evaluation); returns the force."""
        f = self.gather(nbr, b, i, inv_dt, self.law)
        if ti.static(update):  # the energy ledger's normal term, where it keeps one
            dashpot_list(self.st, self.led, self.staged, self.nl, nbr, b, i, inv_dt, self.law)
        if ti.static(self.law.rotating):
            ft, self.rot.torque[b, i] = tangential_list(self.st, self.rot, self.led, self.staged, self.nl, nbr, b, i,
                                                        inv_dt, self.law, update)  # fmt: skip
            f = f + ft
        self.st.force[b, i] = f
        return f

    @ti.func
    def add_tangential(self, nbr: ti.template(), src: ti.template()):
        """After the half sweep's forces (normal and binding, each pair once) outside a step: every grain's
        tangential terms and torque from its own contacts' slots as they are (a step's sweep takes them itself)."""
        for g in range(self.B * self.N):
            b = g // self.N
            i = g - b * self.N
            ft, self.rot.torque[b, i] = tangential_list(self.st, self.rot, self.led, src, self.nl, nbr, b, i,
                                                        1.0 / self.st.dt[b], self.law, False)  # fmt: skip
            self.st.force[b, i] = self.st.force[b, i] + ft

    @ti.func
    def sweep(self, nbr: ti.template(), b, r, src: ti.template(), step: ti.template(), dst_x: ti.template(),
              dst_v: ti.template(), now: ti.template(), after: ti.template()):  # fmt: skip
        """Forces on the grains of range r of system b at the state in ``src``, each pair once where both
        grains are inner (see the module docstring): the gather's sums, term for term. With ``step``,
        each grain's predict + correct follows as soon as its force is complete, and its next predicted
        state goes to ``dst_x`` / ``dst_v`` (``src`` is read by other ranges meanwhile); where grains turn, the
        contacts' tangential terms come in the same sweep, each contact once too, from the slots and spins in
        ``now``, the next ones going to ``after`` (``engine.rotation.ContactSlots``; without ``step`` the caller
        adds them).

        ``acc`` is zero between sweeps: a grain's pushes all land before its turn, and its turn reads
        and clears them (a boundary grain's, pushed by inner neighbours that do not look, are dropped). So are the
        turning pushes (``acc_t``, ``acc_tq``, ``pushed``), and the next slots they fill."""
        st, nl, N = self.st, self.nl, self.N
        lo, hi = nl.range_of(b, r)
        dt = st.dt[b]
        # the system's constants, loaded once (after a store to acc the compiler would reload them per pair)
        c = (1.0 / dt, self.skip2[b], st.rc[b], st.k_r[b], st.k_v[b], st.pair_params[b])
        turn = ti.static(step and self.law.rotating)
        K = ti.static(MAX_CONTACTS)
        tc = ti.Vector.zero(float, ti.static(len(CONSTANTS)))
        if ti.static(turn):
            tc = self.rot.tc[b]
        for i in range(lo, hi):
            g = b * N + i
            xi = src.x(b, i)
            gi = (src.r1(b, i), st.diam[b, i], st.gtype[b, i])
            f = sum_start(xi)
            # grain i's turning part: its spin, its tangential force, torque and next slots so far, and where the
            # search of its slots (ascending partners, as the list) resumes
            w_i, ft, tq, count, at, booked = 0.0, sum_start(xi), 0.0, 0, 0, i
            if ti.static(turn):
                w_i = now.spin[b, i] * c[0]
            if nl.inner[g] != 0:
                # every neighbour in this range: the reactions of every j < i came in ascending j
                f = self.acc[b, i]
                self.acc[b, i] = sum_start(xi)
                if ti.static(turn):
                    ft, tq, count = self.rot.acc_t[b, i], self.rot.acc_tq[b, i], self.rot.pushed[b, i]
                    self._clear_pushes(b, i)
                for k in range(nl.mid[g], nl.start[g + 1]):
                    j = nbr[k]
                    far, t, rij, dist, dr1, reach = self._pair(src, b, i, xi, j, c, gi)
                    if not far:
                        f += t
                        # a plain load and store: ``-=`` on a field compiles to an atomic (a CAS loop here)
                        self.acc[b, j] = self.acc[b, j] - t  # exactly j's term from i: the law is antisymmetric
                        if ti.static(step):  # the energy ledger's normal term (j > i here), where it keeps one
                            book_dashpot(self.led, b, i, rij, dist, dr1, reach, c[4], dt, c[0], self.law)
                        if ti.static(turn):
                            if touching(dist, reach):
                                ft, tq, count, at, booked = self._turn_pair(b, i, j, rij, dist, dr1, reach, gi[1], w_i,
                                                                            c, tc, ft, tq, count, at, booked, True,
                                                                            now, after)  # fmt: skip
            else:
                self.acc[b, i] = sum_start(xi)
                if ti.static(turn):
                    self._clear_pushes(b, i)
                for k in range(nl.start[g], nl.start[g + 1]):
                    j = nbr[k]
                    far, t, rij, dist, dr1, reach = self._pair(src, b, i, xi, j, c, gi)
                    if not far:
                        f += t
                        push = j > i and nl.inner[b * N + j] != 0  # an inner j is in this range
                        if push:
                            self.acc[b, j] = self.acc[b, j] - t
                        if ti.static(step and self.law.ledger):  # booked by the pair's lower grain
                            if j > i:
                                book_dashpot(self.led, b, i, rij, dist, dr1, reach, c[4], dt, c[0], self.law)
                        if ti.static(turn):
                            if touching(dist, reach):
                                ft, tq, count, at, booked = self._turn_pair(b, i, j, rij, dist, dr1, reach, gi[1], w_i,
                                                                            c, tc, ft, tq, count, at, booked, push,
                                                                            now, after)  # fmt: skip
            if ti.static(turn and self.law.ledger):  # the contacts after the last touching one that broke
                self._book_broken(b, i, now, booked, N, tc)
            f = add_walls(st, b, f, xi, gi[0], gi[1], c[3], c[4], c[0], self.law)  # (sums.gather_list's order)
            if ti.static(turn):
                f = f + ft  # as the gather adds them: the normal and binding sum, then the tangential one
                self.rot.torque[b, i] = tq
                for s in range(count, K):
                    after.j[b, i, s] = -1
                if count > K:  # more contacts than slots (after the writes: see sums.tangential_list)
                    ti.atomic_max(self.rot.overflow[None], g + 1)
            st.force[b, i] = f
            if ti.static(step):
                self._advance_grain(b, i, dt, src, dst_x, dst_v, after)

    @ti.func
    def _clear_pushes(self, b, i):
        """What the grains before i pushed is read (inner i) or dropped (boundary i): zero for the next sweep."""
        self.rot.acc_t[b, i] = sum_start(self.rot.acc_t[b, i])
        self.rot.acc_tq[b, i] = 0.0
        self.rot.pushed[b, i] = 0

    @ti.func
    def _turn_pair(self, b, i, j, rij, dist, dr1, reach, d_i, w_i, c: ti.template(), tc, ft, tq, count, at, booked,
                   push, now: ti.template(), after: ti.template()):  # fmt: skip
        """Touching contact (i, j)'s tangential terms from i's slot, added to i's ``ft``, ``tq`` and its next slot
        ``count``; with ``push``, j's copies of them pushed onto j, exactly what j's own evaluation gives
        (``tangential_pair_force``). ``at``: the slot the search resumes at (contacts come in ascending j);
        ``booked``: the energy ledger has booked i's contacts with partners up to this one."""
        rot = self.rot
        if ti.static(self.law.ledger):
            if j > i:
                self._book_broken(b, i, now, booked, j, tc)
                booked = j
        xi_t, xi_r = 0.0, 0.0
        while at < rot.K:  # the slots hold their partners ascending, the empty ones (-1) last
            if now.j[b, i, at] < 0 or now.j[b, i, at] >= j:
                break
            at += 1
        if at < rot.K:
            if now.j[b, i, at] == j:
                xi_t = now.t[b, i, at]
                if ti.static(self.law.rolling != NO_ROLLING):
                    xi_r = now.r[b, i, at]
        dv = dr1
        if ti.static(self.law.middle_rate):
            dv = now.rate[b, i] - now.rate[b, j]
        fs, tq_i, tq_j, xi_t, xi_r, slides, lost = tangential_pair_force(
            rij, dist, dr1, dv, reach, d_i, self.st.diam[b, j], w_i, now.spin[b, j] * c[0], xi_t, xi_r, c[3], c[4], tc,
            self.st.dt[b], c[0], self.law, True)  # fmt: skip
        if ti.static(self.law.sliding_record):
            rot.record_contact(b, slides)
        if ti.static(self.law.ledger):  # booked by the pair's lower grain
            if j > i:
                book_turning(self.led, b, i, lost, self.law)
        count = self._fill_slot(after, b, i, count, j, xi_t, xi_r)
        if push:
            rot.acc_t[b, j] = rot.acc_t[b, j] - fs
            rot.acc_tq[b, j] = rot.acc_tq[b, j] + tq_j
            # (0 - xi_r, not -xi_r: as RotationState.keep_pair)
            rot.pushed[b, j] = self._fill_slot(after, b, j, rot.pushed[b, j], i, xi_t, 0.0 - xi_r)
        return ft + fs, tq + tq_i, count, at, booked

    @ti.func
    def _book_broken(self, b, i, now: ti.template(), after, before, tc):
        """``sums.book_broken`` for each of grain i's contacts in ``now`` whose partner lies between ``after`` and
        ``before``: the last step's contacts no longer touching (the slots hold their partners ascending)."""
        for s in ti.static(range(MAX_CONTACTS)):
            partner = now.j[b, i, s]
            if partner > after and partner < before:
                xi_r = 0.0
                if ti.static(self.law.rolling != NO_ROLLING):
                    xi_r = now.r[b, i, s]
                book_broken(self.led, b, i, now.t[b, i, s], xi_r, tc, self.law)

    @ti.func
    def _fill_slot(self, after: ti.template(), b, i, count, j, xi_t, xi_r):
        """Grain i's next slot ``count`` holds contact j, where it has one (the grain's turn flags an overflow)."""
        if count < self.rot.K:
            after.j[b, i, count] = j
            after.t[b, i, count] = xi_t
            if ti.static(self.law.rolling != NO_ROLLING):
                after.r[b, i, count] = xi_r
        return count + 1

    @ti.func
    def _pair(self, src: ti.template(), b, i, xi, j, c: ti.template(), gi: ti.template()):
        """Whether the pair is beyond both the cut and contact, else the force on i from j (and the pair's
        rij, distance, scaled velocity difference where read, and contact distance): the arithmetic of
        ``sums.typed_pair_force`` with grain i's position, velocity, diameter and type (``gi``) loaded once
        per grain (after a store to acc the compiler would reload them per pair)."""
        st = self.st
        rij = pair.separation(xi, src.x(b, j), st.box[b], self.law)  # (the layout refuses periodic boxes yet)
        far = False
        t, dr1 = ti.zero(xi), ti.zero(xi)
        dist, reach = 0.0, 0.0
        if ti.static(len(pair.EXTRA_TERMS) == 0):
            # Beyond both the force is exactly zero, and adding it changes nothing (a sum from +0 is never
            # -0): the sqrt is skipped. The margin (skip2) is far above rounding; NaN fails the test: computed.
            far = rij.dot(rij) >= c[1]
        if not far:
            reach = pair.contact_distance(gi[1], st.diam[b, j])
            kbb = 0.0
            if ti.static(self.law.binding):
                kbb = st.kbb[b, gi[2], st.gtype[b, j]]
            dist = rij.norm()
            if pair.reads_velocity(dist, reach):
                dr1 = gi[0] - src.r1(b, j)
            t = pair_force(rij, dist, dr1, reach, kbb, c[2], c[3], c[4], c[0], BY_OVERLAP, c[5], self.law)
        return far, t, rij, dist, dr1, reach

    @ti.func
    def _advance_grain(self, b, i, dt, src: ti.template(), dst_x: ti.template(), dst_v: ti.template(),
                       dst_turn: ti.template()):  # fmt: skip
        """Predict + correct grain i, then stage its next predicted state (the old one where non-finite), its spin
        into ``dst_turn`` (a ``SlotBuffer``) where grains turn."""
        r = self._predict_correct(b, i, 0.5 * dt * dt)
        if not_finite(r[0]):
            ti.atomic_max(self.st.bad[b], i)
            ti.atomic_or(self._flags[None], NONFINITE_FLAG)
            dst_x[b, i] = src.x(b, i)
            dst_v[b, i] = src.r1(b, i)
        else:
            p = self.integrator.predict(r[0], r[1], r[2], r[3], r[4], r[5])
            dst_x[b, i] = p[0]
            dst_v[b, i] = p[1]
            if ti.static(self.law.middle_rate):
                dst_turn.rate[b, i] = middle_rate(p[1], p[2], p[3], p[4], p[5])
            self.flag_if_left_skin(b, i, p[0])
        if ti.static(self.law.rotating):
            c = correct_angle(self.scheme, self.rot, b, i, self._predicted_spin(b, i), 0.5 * dt * dt, self.st.c0[b])
            store_scaled(self.rot.theta, b, i, self.integrator.ORDER, c)
            a = self.integrator.predict(c[0], c[1], c[2], c[3], c[4], c[5])
            w = a[1]
            if ti.static(self.law.middle_rate):
                w = middle_rate(a[1], a[2], a[3], a[4], a[5])
            dst_turn.spin[b, i] = w

    @ti.kernel
    def _forces(self, nbr: ti.template()):
        if ti.static(self.pair_loop == "half"):
            R, S = self.nl.ranges, ti.static(self.nl.spread)
            for u in range(self.B * R * S):
                if u % S != 0:
                    continue
                t = u // S
                b = t // R
                self.sweep(nbr, b, t - b * R, self.staged, False, self.qx, self.qv, self.turning, self.turning)
            if ti.static(self.law.rotating):
                self.add_tangential(nbr, self.staged)
        else:
            for b, i in self.px:
                self.gather_into(nbr, b, i, 1.0 / self.st.dt[b], False)

    def _compute_forces(self) -> None:
        self._ensure_list(predicted=False)
        self._forces(self.nl.nbr)

    @ti.func
    def _step_half(self, nbr: ti.template(), src: ti.template(), dst_x: ti.template(), dst_v: ti.template(),
                   now: ti.template(), after: ti.template()):  # fmt: skip
        """One step of every running system by the half sweep, one range a task (a diverged or settled
        system's staged state, and its grains' spins and slots, are carried over to dst unchanged)."""
        R, S = self.nl.ranges, ti.static(self.nl.spread)
        for u in range(self.B * R * S):
            if u % S != 0:
                continue
            t = u // S
            b = t // R
            if self._go[None] != 0:
                if self.st.status[b] == RUNNING:
                    self.sweep(nbr, b, t - b * R, src, True, dst_x, dst_v, now, after)
                else:
                    lo, hi = self.nl.range_of(b, t - b * R)
                    for i in range(lo, hi):
                        dst_x[b, i] = src.x(b, i)
                        dst_v[b, i] = src.r1(b, i)
                        if ti.static(self.law.rotating):
                            _copy_turning(now, after, b, i)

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
            if ti.static(len(self.law.walls) > 0):  # each running system's walls where this step's forces are taken
                for b in range(self.B):
                    if self._go[None] != 0 and self.st.status[b] == RUNNING:
                        self.wstep[b] += 1
                        place_walls(self.st, b, self.wstep[b], self.law)
            if ti.static(self.pair_loop == "half"):
                # one loop a step: forces and the integrator, px -> qx on even steps, qx -> px on odd
                if ti.static(s % 2 == 0):
                    self._step_half(nbr, self.staged, self.qx, self.qv, self.turning, self.turning_after)
                else:
                    self._step_half(nbr, self.staged_q, self.px, self.pv, self.turning_after, self.turning)
            else:
                for g in range(self.B * self.N):
                    b = g // self.N
                    if self._go[None] != 0 and self.st.status[b] == RUNNING:
                        i = g - b * self.N
                        self.gather_into(nbr, b, i, 1.0 / self.st.dt[b], True)
                for g in range(self.B * self.N):
                    b = g // self.N
                    if self._go[None] != 0 and self.st.status[b] == RUNNING:
                        i = g - b * self.N
                        self._advance_grain(b, i, self.st.dt[b], self.staged, self.px, self.pv, self.turning)
        return self._done[None] * 4 + self._flags[None]

    @ti.kernel
    def _take_q(self):
        """After an odd number of half-sweep steps the staged state is in qx / qv (and the turning grains' spins and
        slots in ``rot.after``): move it to px / pv (``rot.now``) (a loop of
        its own, launched only then: inside ``_run`` it woke every thread at every launch)."""
        for b, i in self.px:
            self.px[b, i] = self.qx[b, i]
            self.pv[b, i] = self.qv[b, i]
            if ti.static(self.law.rotating):
                _copy_turning(self.rot.after, self.rot.now, b, i)

    @ti.kernel
    def _check(self, nbr: ti.template()):
        """Per block: worst overlap (and its grain), largest residual force, kinetic and potential energy."""
        ti.loop_config(block_dim=self._block_dim)
        S = ti.static(self._spread_blocks)
        for u in range(self.B * self.nblk * S):
            if u % S != 0:
                continue
            t = u // S
            b = t // self.nblk
            blk = t - b * self.nblk
            inv_dt = 1.0 / self.st.dt[b]
            rc, k_r, params = self.st.rc[b], self.st.k_r[b], self.st.pair_params[b]
            worst, worst_i = 0.0, -1
            res, ke, pe = 0.0, 0.0, 0.0
            for i in range(blk * BLOCK, ti.min((blk + 1) * BLOCK, self.N)):
                res, ke = add_quiet(res, ke, self.st.force[b, i], free_axes(self.st, b, i), self.st.r[1, b, i], inv_dt,
                                    self.st.mass[b, i])  # fmt: skip
                if ti.static(self.law.rotating):
                    ke, pe, res = add_slot_terms(self.st, self.rot, b, i, inv_dt, ke, pe, res, self.law)
                g = b * self.N + i
                for k in range(self.nl.start[g], self.nl.start[g + 1]):
                    j = nbr[k]
                    if j > i:
                        reach = pair.contact_distance(self.st.diam[b, i], self.st.diam[b, j])
                        kbb = 0.0
                        if ti.static(self.law.binding):
                            kbb = self.st.kbb[b, self.st.gtype[b, i], self.st.gtype[b, j]]
                        dist = pair.separation(self.st.r[0, b, i], self.st.r[0, b, j], self.st.box[b], self.law).norm()
                        pe, worst, worst_i = add_pair_check(pe, worst, worst_i, dist, reach, i, kbb, rc, k_r, params,
                                                            self.law)  # fmt: skip
                pe, worst, worst_i = add_wall_check(self.st, b, pe, worst, worst_i, self.st.r[0, b, i],
                                                    self.st.diam[b, i], i, self.law)  # fmt: skip
            self._p_real[b, blk] = ti.Vector([worst, res, ke, ti.cast(worst_i, self.st.real), pe, 0.0])

    @ti.kernel
    def _diagnose_k(self, nbr: ti.template()):
        """Per block: kinetic and potential energy, residual, end-column forces, largest overlap."""
        ti.loop_config(block_dim=self._block_dim)
        S = ti.static(self._spread_blocks)
        for u in range(self.B * self.nblk * S):
            if u % S != 0:
                continue
            t = u // S
            b = t // self.nblk
            blk = t - b * self.nblk
            inv_dt = 1.0 / self.st.dt[b]
            rc = self.st.rc[b]
            ke, pe, res, fl, fr, mo = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            for i in range(blk * BLOCK, ti.min((blk + 1) * BLOCK, self.N)):
                f = self.gather_into(nbr, b, i, inv_dt, False)
                ke, res, fl, fr = add_grain_terms(self.st, b, i, f, inv_dt, ke, res, fl, fr)
                if ti.static(self.law.rotating):
                    ke, pe, res = add_slot_terms(self.st, self.rot, b, i, inv_dt, ke, pe, res, self.law)
                g = b * self.N + i
                for k in range(self.nl.start[g], self.nl.start[g + 1]):
                    j = nbr[k]
                    if j > i:
                        pe, mo = add_pair_terms(self.st, self.staged, b, i, j, rc, pe, mo, self.law)
                pe, mo = add_wall_terms(self.st, b, i, self.staged.x(b, i), pe, mo, self.law)
            self._p_real[b, blk] = ti.Vector([ke, pe, res, fl, fr, mo])

    def _diagnose(self) -> np.ndarray:
        self._ensure_list(predicted=False)
        self._diagnose_k(self.nl.nbr)
        return self._p_real.to_numpy()

    @ti.kernel
    def _all_pairs(self, rc_scale: ti.f64):
        for b, i in self.px:
            inv_dt = 1.0 / self.st.dt[b]
            rc = self.st.rc[b] * rc_scale
            st = self.st
            k_r, k_v, params = st.k_r[b], st.k_v[b], st.pair_params[b]
            f = sum_start(self.px[b, i])
            for j in range(self.N):
                if j != i:
                    f += typed_pair_force(st, self.staged, b, i, j, inv_dt, rc, k_r, k_v, params,
                                          self.law)  # fmt: skip
            self.st.force[b, i] = f

    # ------------------------------------------------------------------ stepping
    def _step(self, n_steps: int, settle: SettleCriteria | None) -> None:
        """Launches of up to ``unroll`` steps; the checks every ``check_every`` steps and at the step cap
        between them (a launch ends at each)."""
        s = settle or SettleCriteria()
        check_every = self._check_every(s)
        guard, rise = self._energy_tols(s)
        sysv = self.st.get_sys()
        status = sysv[:, SYS["status"]].copy()
        steps = sysv[:, SYS["steps"]].copy()
        caps = sysv[:, SYS["max_steps"]]
        self._ensure_list(predicted=True)
        if self.law.walls:  # the launches count each system's steps from here (_run: place_walls)
            self.wstep.from_numpy(steps.astype(np.int64))
        left = n_steps
        while left > 0:
            run = status == RUNNING
            hit = run & (steps >= caps)
            if hit.any():
                status[hit] = CAPPED
                sysv[:, SYS["status"]] = status
                self.st.set_sys(sysv)
                run &= ~hit
            if not run.any():
                break
            now = int(steps[run].max())
            n = min(self.unroll, left, check_every - now % check_every, int((caps[run] - steps[run]).min()))
            # With friction the step and its checks compile 2.5x faster without Taichi's CFG pass, and run as
            # fast (backend.without_cfg_pass); without friction they run slower without it.
            with backend.without_cfg_pass(self.law.rotating):
                out = int(self._run(self.nl.nbr, n))
            done, flags = out >> 2, out & 3
            if self.pair_loop == "half" and done % 2 == 1:
                self._take_q()
            steps[run] += done
            left -= done
            changed = False
            if flags & NONFINITE_FLAG:
                bad = self.st.get_sys()[:, SYS["bad"]]
                hit = run & (bad >= 0)
                status[hit] = DIVERGED
                sysv[hit, SYS["fail_step"]] = steps[hit]
                sysv[hit, SYS["fail_grain"]] = bad[hit]
                sysv[hit, SYS["fail_reason"]] = NONFINITE
                run &= ~hit
                changed = True
            due = run & ((steps % check_every == 0) | (steps == caps))  # and at the cap: the last step
            if due.any():
                with backend.without_cfg_pass(self.law.rotating):
                    self._check(self.nl.nbr)
                p = self._p_real.to_numpy()
                # The energy checks of engine.checks.judge, in the same order, on the blocks' sums.
                real = self.st.np_real()
                energy = self.st.get_energy().astype(real)
                e_now = (p[:, :, 2].astype(float).sum(axis=1) + p[:, :, 4].astype(float).sum(axis=1)).astype(real)
                # the guard's balance: with the energy ledger, the work dissipated so far too (checks.judge)
                booked = self.led.totals().astype(real) if self.law.ledger else np.zeros_like(e_now)
                for b in np.flatnonzero(due):
                    worst, worst_i = _first_max(p[b, :, 0], p[b, :, 3])
                    e0, escale, e_min = energy[b, 0], energy[b, 1], energy[b, 2]
                    reason = 0
                    if worst > self.overlap_limit:
                        reason = OVERLAP
                    elif guard >= 0 and e_now[b] + booked[b] - e0 > real(guard) * escale:
                        reason, worst_i = ENERGY, -1
                    elif settle is not None and rise >= 0 and e_now[b] - e_min > real(rise) * escale:
                        reason, worst_i = ENERGY_RISE, -1
                    if reason:
                        status[b] = DIVERGED
                        sysv[b, SYS["fail_step"]] = steps[b]
                        sysv[b, SYS["fail_grain"]] = worst_i
                        sysv[b, SYS["fail_reason"]] = reason
                        energy[b, 3] = e_now[b] + (booked[b] if reason == ENERGY else 0)
                        changed = True
                    elif settle is not None:
                        if float(p[b, :, 1].max()) < s.force_tol and float(p[b, :, 2].sum()) < s.kinetic_tol:
                            status[b] = SETTLED
                            sysv[b, SYS["settle_step"]] = steps[b]
                            changed = True
                    energy[b, 2] = min(e_min, e_now[b])
                self.st.set_energy(energy)
            if changed:
                self._write_sys(sysv, status, steps)
            self._raise_if_overflowed()
            if flags & REBUILD and (status == RUNNING).any():
                self.rebuild_list()
        self._write_sys(sysv, status, steps)

    def _write_sys(self, sysv: np.ndarray, status: np.ndarray, steps: np.ndarray) -> None:
        sysv[:, SYS["status"]] = status
        sysv[:, SYS["steps"]] = steps
        sysv[:, SYS["bad"]] = self.st.get_sys()[:, SYS["bad"]]
        self.st.set_sys(sysv)

    def _raise_if_overflowed(self) -> None:
        if self.law.rotating and self.rot.overflow[None] > 0:
            g = int(self.rot.overflow[None]) - 1
            raise InputError("model.tangential", self.law.tangential,
                             f"at most {self.rot.K} contacts a grain in the grains layout: grain {g % self.N} of "
                             f"system {g // self.N} touched more at once")  # fmt: skip

    # ------------------------------------------------------------------ reading
    def forces_all_pairs(self, cutoff_scale: float = 1.0) -> np.ndarray:
        """The same forces summed over every pair (O(N^2); for checks), binding cut at cutoff_scale * rc."""
        if self.law.rotating:
            raise InputError(
                "model.tangential",
                self.law.tangential,
                '"none" for forces_all_pairs: it sums the '
                "normal and binding forces only (the tangential ones are in the contacts' slots)",
            )
        self._stage(False)
        self._all_pairs(float(cutoff_scale))
        return self.st.get_force().astype(float)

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

    def _candidate_pairs(self, system: int) -> np.ndarray:
        i, j = self.pairs(system)
        return np.stack([i, j], axis=1)

    @property
    def n_pairs(self) -> int:
        """Entries in the current neighbour lists (each pair from both sides)."""
        return self.nl.n_pairs

    def nbytes(self) -> dict[str, int]:
        """Bytes held in Taichi fields, by field: the State's, the layout's own and the neighbour list's (at its
        current capacity)."""
        own = {name: field_bytes(getattr(self, name)) for name in GrainFields.FIELDS}
        turning = {f"rotation.{k}": v for k, v in self.rot.nbytes().items()} if self.law.rotating else {}
        ledger = {f"ledger.{k}": v for k, v in self.led.nbytes().items()} if self.law.ledger else {}
        return {**self.st.nbytes(), **own, **{f"cells.{k}": v for k, v in self.nl.nbytes().items()}, **turning,
                **ledger}  # fmt: skip

    @property
    def bytes_per_grain(self) -> float:
        return sum(self.nbytes().values()) / (self.B * self.N)

    def memory_per_grain(self) -> dict[str, float]:
        """Bytes per grain of the batch by part: the State (every layout's), this layout's step buffers, the
        neighbour list (its entries at their capacity, its offsets, the build positions) and the cell list;
        they add up to :attr:`bytes_per_grain`."""
        parts = dict.fromkeys(("state", "step", "neighbour_list", "cell_list"), 0.0)
        for name, n in self.nbytes().items():
            parts[MEMORY_PART.get(name, "state")] += n / (self.B * self.N)
        return parts


@ti.func
def _copy_turning(src: ti.template(), dst: ti.template(), b, i):
    """Grain i's staged spin and contact slots from one ``SlotBuffer`` to the other."""
    dst.spin[b, i] = src.spin[b, i]
    dst.rate[b, i] = src.rate[b, i]
    for s in ti.static(range(MAX_CONTACTS)):
        dst.j[b, i, s] = src.j[b, i, s]
        dst.t[b, i, s] = src.t[b, i, s]
        if ti.static(src.rolls):
            dst.r[b, i, s] = src.r[b, i, s]


def _resolve_cutoffs(systems: list[SystemSpec], cutoff) -> np.ndarray:
    if not systems:
        raise InputError("systems", [], "at least one system")
    if cutoff is None:
        values = [getattr(s.model, "cutoff", None) for s in systems]
        if any(c is None for c in values):
            raise InputError(
                "model.cutoff", None,
                "a binding cutoff in units of D (>= 1, or inf for every pair) for the large-N engine",
            )  # fmt: skip
        return np.array([validate_cutoff(c) for c in values])
    values = [cutoff] * len(systems) if np.ndim(cutoff) == 0 else list(cutoff)
    if len(values) != len(systems):
        raise InputError("cutoff", cutoff, f"one cutoff or one per system ({len(systems)})")
    return np.array([validate_cutoff(c, "cutoff") for c in values])


def _first_max(values: np.ndarray, index: np.ndarray) -> tuple[float, int]:
    """Largest value over blocks (0 if none is positive) and the grain of the first block holding it."""
    worst, worst_i = 0.0, -1
    for v, i in zip(values.tolist(), index.tolist(), strict=True):
        if v > worst:
            worst, worst_i = v, int(i)
    return worst, worst_i


LargeSimulation = GrainsEngine  # the layout's older name, kept for existing callers
