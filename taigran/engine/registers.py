"""Systems in parallel, each held in registers: the step loop for small systems (N <= MAX_GRAINS).

The fields loop (:mod:`taigran.engine.batched`) reads and writes every grain's six derivatives in
global fields on every step. For the paper's 15-grain strip that memory traffic, not the
arithmetic, is most of a step. Here a chunk loads one system into local vectors (x and y apart,
one vector per derivative), runs all its steps there, and stores it back once.

The integrator's ``predict`` / ``correct`` and the pair law are the shared ``ti.func``s, applied
to whole vectors of x (or y) coordinates; forces come from ``sums.pairs_once`` (each pair once,
the reaction by Newton's third law), bit-identical to the fields loop's gather
(tests/test_small.py).
"""

import taichi as ti

from ..integrators import SCHEMES, verlet
from ..integrators.gear5 import middle_rate
from ..model import N_TYPES
from ..physics.pair import BY_OVERLAP, contact_distance, touching
from ..physics.sums import dashpot_once, pairs_once, tangential_once, walls_once
from . import pairs
from .checks import after_step, check_locals, next_step, not_finite
from .rotation import N_CONSTANTS
from .state import free_axes
from .walls import place_walls

# Measured against the fields loop (Gear-5, one system, 2026-12-16): 3.7x faster at N = 8, 1.9x at
# 15, 1.25x at 20, 1.04x at 24 and 0.8x at 32, where the local vectors no longer stay in registers.
MAX_GRAINS = 20


@ti.func
def _first_switch(sx, sy, svx, svy, sax, say, rx0, ry0, diam, N: ti.template()):
    """The earliest pair whose contact state differs between the step's start and its end.

    Along the step the grains move as x(tau) = x + r1 tau + r2 tau^2 (tau = 0..1, Verlet's
    drift); bisection finds where the pair's distance crosses the contact distance.
    Returns (tau, i, j, state after), i = -1 when no contact switches.
    """
    theta = 2.0
    ie = -1
    je = -1
    after = 0
    for i in range(N):
        for j in range(i + 1, N):
            reach = contact_distance(diam[i], diam[j])
            was = touching(ti.Vector([sx[i] - sx[j], sy[i] - sy[j]]).norm(), reach)
            now = touching(ti.Vector([rx0[i] - rx0[j], ry0[i] - ry0[j]]).norm(), reach)
            if was != now:
                lo, hi = 0.0, 1.0
                for _ in range(60):
                    mid = 0.5 * (lo + hi)
                    px = (sx[i] + (svx[i] + sax[i] * mid) * mid) - (sx[j] + (svx[j] + sax[j] * mid) * mid)
                    py = (sy[i] + (svy[i] + say[i] * mid) * mid) - (sy[j] + (svy[j] + say[j] * mid) * mid)
                    if touching(ti.sqrt(px * px + py * py), reach) == was:
                        lo = mid
                    else:
                        hi = mid
                tau = 0.5 * (lo + hi)
                if tau < theta:
                    theta = tau
                    ie = i
                    je = j
                    after = ti.cast(now, ti.i32)
    return theta, ie, je, after


@ti.func
def _load(st: ti.template(), b, n: ti.template(), N: ti.template(), order: ti.template()):
    """Derivative n of system b's grains as two local vectors, x and y (zero beyond the scheme's order)."""
    x, y = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
    if ti.static(n < order):
        for i in range(N):
            x[i], y[i] = st.r[n, b, i].x, st.r[n, b, i].y
    return x, y


@ti.func
def _load_angle(rot: ti.template(), b, n: ti.template(), N: ti.template(), order: ti.template(),
                turning: ti.template()):  # fmt: skip
    """Derivative n of system b's angles as a local vector where the grains turn (a one-element stand-in else)."""
    a = ti.Vector.zero(float, N if turning else 1)
    if ti.static(turning and n < order):
        for i in range(N):
            a[i] = rot.theta[n, b, i]
    return a


@ti.func
def _step_start(rx0, ry0, rx1, ry1, rx2, ry2, events: ti.template()):
    """The step's start, which the event-aware step goes back to (a stand-in without events: nothing copied)."""
    if ti.static(events):
        return rx0, ry0, rx1, ry1, rx2, ry2
    else:
        return 0


@ti.kernel
def step(
    st: ti.template(),
    rot: ti.template(),
    led: ti.template(),
    active: ti.template(),
    n_active: ti.i32,
    stride: ti.i32,
    n_steps: ti.i64,
    settle: ti.i32,
    check_every: ti.i64,
    f_tol: float,
    ke_tol: float,
    guard: float,
    rise: float,
    overlap_limit: float,
    N: ti.template(),
    scheme: ti.template(),
    law: ti.template(),
    events: ti.template(),
    way: ti.template(),
):
    """The register layout's step, one system a thread. ``way`` "registers": each pair once, one at a time, and
    the event-aware Verlet step; "pairs": each row of pairs in vector lanes over its skin-checked contact
    candidates (engine/pairs.py). The same bits either way (tests/test_pairs_kernel.py). Where the law turns the
    grains (no event-aware step), their angles are local vectors too, ``rot`` (an ``engine.rotation.RotationState``)
    keeps the contacts' displacements and the tangential terms are summed each pair once, one at a time, in either
    way (``sums.tangential_once``); else ``rot`` is not read."""
    lanes = ti.static(way == "pairs")
    turning = ti.static(law.rotating)
    ti.static_assert(lanes or way == "registers", "way: 'registers' or 'pairs'")
    ti.static_assert(not (lanes and events), "kernel 'pairs' has no event-aware step: use kernel 'registers'")
    ti.static_assert(not (turning and events), "a tangential law: no event-aware step")
    order = ti.static(SCHEMES[scheme].ORDER)
    NP = ti.static(N + pairs.PAD if lanes else N)  # the pairs way's lanes read the types past the last grain
    for t in range(n_active * stride):
        if t % stride != 0:
            continue
        b = active[t // stride]
        dt = st.dt[b]
        inv_dt = 1.0 / dt
        half_dt2 = 0.5 * dt * dt
        k_r, k_v, rc, c0 = st.k_r[b], st.k_v[b], st.rc[b], st.c0[b]
        params = st.pair_params[b]
        box = st.box[b]  # the periods (read where the law has a periodic axis)
        status = st.status[b]
        steps = st.steps[b]
        cap = st.max_steps[b]

        # ---- load: one vector per derivative and coordinate (written out here: a ti.func handing back this many
        # vectors cost the pairs way 5 %, benchmarks/RESULTS.md section 14)
        rx0, ry0 = _load(st, b, 0, N, order)
        rx1, ry1 = _load(st, b, 1, N, order)
        rx2, ry2 = _load(st, b, 2, N, order)
        rx3, ry3 = _load(st, b, 3, N, order)
        rx4, ry4 = _load(st, b, 4, N, order)
        rx5, ry5 = _load(st, b, 5, N, order)
        fx, fy = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        mass, diam = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        freex, freey = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        gt = ti.Vector.zero(ti.i32, NP)
        for i in range(N):
            fx[i], fy[i] = st.force[b, i].x, st.force[b, i].y
            mass[i], diam[i] = st.mass[b, i], st.diam[b, i]
            movable = free_axes(st, b, i)
            freex[i], freey[i] = movable.x, movable.y
            gt[i] = st.gtype[b, i]
        kbb = ti.Matrix.zero(float, N_TYPES, N_TYPES)
        for p, q in ti.static(ti.ndrange(N_TYPES, N_TYPES)):
            kbb[p, q] = st.kbb[b, p, q]
        h2m = half_dt2 / mass
        # the turning grains' angles, inertia, torque and held angles (one-element stand-ins where nothing turns)
        a0, a1, a2 = _load_angle(rot, b, 0, N, order, turning), _load_angle(rot, b, 1, N, order, turning), \
            _load_angle(rot, b, 2, N, order, turning)  # fmt: skip
        a3, a4, a5 = _load_angle(rot, b, 3, N, order, turning), _load_angle(rot, b, 4, N, order, turning), \
            _load_angle(rot, b, 5, N, order, turning)  # fmt: skip
        NR = ti.static(N if turning else 1)
        inertia, tq, turns = ti.Vector.zero(float, NR), ti.Vector.zero(float, NR), ti.Vector.zero(float, NR)
        h2i = ti.Vector.zero(float, NR)  # dt^2 / (2 I), as h2m is for the positions
        tc = ti.Vector.zero(float, N_CONSTANTS if turning else 1)
        if ti.static(turning):
            for i in range(N):
                inertia[i], tq[i], turns[i] = rot.inertia[b, i], rot.torque[b, i], rot.turns[b, i]
            h2i = half_dt2 / inertia
            tc = rot.tc[b]
        # the pairs way's candidate lists and lanes (one-element stand-ins in the registers way)
        fr_x, fr_y, ca, dp, skin, thr = pairs.candidate_lists(diam, N, NP, lanes)
        xb, yb = rx0, ry0
        built = False

        k, go = ti.i64(0), True
        while go:
            status, k, go = next_step(status, steps, cap, k, n_steps)
            if not go:
                break
            # ---- predict
            start = _step_start(rx0, ry0, rx1, ry1, rx2, ry2, events)
            rx0, rx1, rx2, rx3, rx4, rx5 = SCHEMES[scheme].predict(rx0, rx1, rx2, rx3, rx4, rx5)
            ry0, ry1, ry2, ry3, ry4, ry5 = SCHEMES[scheme].predict(ry0, ry1, ry2, ry3, ry4, ry5)
            if ti.static(turning):
                a0, a1, a2, a3, a4, a5 = SCHEMES[scheme].predict(a0, a1, a2, a3, a4, a5)
            tail = 1.0  # the fraction of the step left after a contact switch
            place_walls(st, b, steps + 1, law)  # where the step's forces are taken
            # ---- forces
            if ti.static(lanes):
                # The candidates stay complete while every grain is within 0.45 skin of where the list was built
                # (a pair then moved closer by less than 0.9 skin): the summed squares bound each grain's, and a
                # NaN among them rebuilds too.
                d2 = ((rx0 - xb) ** 2 + (ry0 - yb) ** 2).sum()
                if not (built and d2 < thr):
                    built = True
                    xb, yb = rx0, ry0
                    pairs.row_chunks_of(rx0, ry0, diam, skin, ca, N)
                # positions and velocities padded with the dummy grains, for the lanes (written here: vectors handed
                # back by a ti.func every step cost the step loop)
                P = ti.static(range(pairs.PAD))
                px = ti.Vector([rx0[q] for q in ti.static(range(N))] + [pairs.FAR * (q + 1) for q in P])
                py = ti.Vector([ry0[q] for q in ti.static(range(N))] + [-pairs.FAR for q in P])
                plx = ti.Vector([rx1[q] for q in ti.static(range(N))] + [0.0 for q in P])
                ply = ti.Vector([ry1[q] for q in ti.static(range(N))] + [0.0 for q in P])
                fx, fy = pairs.lane_forces(px, py, plx, ply, gt, dp, kbb, rc, k_r, k_v, inv_dt, params, fr_x, fr_y, ca,
                                           N, NP, law)  # fmt: skip
            else:
                pvx, pvy = rx1, ry1  # the velocity (times dt) the dashpot sees
                if ti.static(events):
                    sx, sy, svx, svy, sax, say = start
                    # Event-aware Verlet: when a contact switches inside the step, go to the switch,
                    # finish that part with the force's limit from before it and start the rest with the
                    # limit from after it; and let the dashpot see the velocity at the force's own time,
                    # v(t + dt) ~ v(t + dt/2) + a(t) dt / 2, not the half-step one (an O(dt) lag).
                    pvx, pvy = rx1 + sax, ry1 + say
                    th, ie, je, after = _first_switch(sx, sy, svx, svy, sax, say, rx0, ry0, diam, N)
                    if ie >= 0:
                        ex, vmx = verlet.to_switch(sx, svx, sax, th)  # vm: v dt at the sub-step's midpoint
                        ey, vmy = verlet.to_switch(sy, svy, say, th)
                        flx, fly = pairs_once(ex, ey, vmx + sax * th, vmy + say * th, gt, diam, kbb, rc, k_r, k_v,
                                              inv_dt, params, ie, je, 1 - after, N, law, events, box)  # fmt: skip
                        vex = verlet.kick(vmx, h2m, flx, freex, th)
                        vey = verlet.kick(vmy, h2m, fly, freey, th)
                        frx, fry = pairs_once(ex, ey, vex, vey, gt, diam, kbb, rc, k_r, k_v, inv_dt, params, ie, je,
                                              after, N, law, events, box)  # fmt: skip
                        tail = 1.0 - th
                        rx0, rx1, arx = verlet.from_switch(ex, vex, h2m, frx, freex, tail)
                        ry0, ry1, ary = verlet.from_switch(ey, vey, h2m, fry, freey, tail)
                        pvx, pvy = rx1 + arx, ry1 + ary
                fx, fy = pairs_once(rx0, ry0, pvx, pvy, gt, diam, kbb, rc, k_r, k_v, inv_dt, params, -1, -1, BY_OVERLAP,
                                    N, law, events, box)  # fmt: skip
            # the walls' pushes after the pairs, as the fields loop's gather adds them (no walls with events)
            walls_once(st, b, rx0, ry0, rx1, ry1, diam, k_r, k_v, inv_dt, fx, fy, N, law)
            # the energy ledger's normal term, where it keeps one (no event-aware step: pvx is rx1 then)
            dashpot_once(rx0, ry0, rx1, ry1, diam, led, b, k_v, dt, inv_dt, N, law)
            if ti.static(turning):  # the tangential terms added as one sum, as the fields loop's gather adds them
                tx, ty = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
                tq = ti.Vector.zero(float, N)
                mx, my, am = rx1, ry1, a1  # the rates the tangential law takes: these, or the step's middle
                if ti.static(law.middle_rate):
                    mx, my = middle_rate(rx1, rx2, rx3, rx4, rx5), middle_rate(ry1, ry2, ry3, ry4, ry5)
                    am = middle_rate(a1, a2, a3, a4, a5)
                tangential_once(rx0, ry0, rx1, ry1, mx, my, am, diam, rot, led, b, tc, k_r, k_v, dt, inv_dt, tx, ty, tq,
                                N, 1, 0, law, box)  # fmt: skip
                fx, fy = fx + tx, fy + ty
            # ---- correct
            if ti.static(events):  # its kick scaled to the part of the step after a switch
                rx0, rx1, rx2, rx3, rx4, rx5 = verlet.correct_after_switch(rx0, rx1, rx2, rx3, rx4, rx5, h2m, fx, freex,
                                                                           tail)  # fmt: skip
                ry0, ry1, ry2, ry3, ry4, ry5 = verlet.correct_after_switch(ry0, ry1, ry2, ry3, ry4, ry5, h2m, fy, freey,
                                                                           tail)  # fmt: skip
            else:
                rx0, rx1, rx2, rx3, rx4, rx5 = SCHEMES[scheme].correct(rx0, rx1, rx2, rx3, rx4, rx5, h2m, fx, freex, c0)
                ry0, ry1, ry2, ry3, ry4, ry5 = SCHEMES[scheme].correct(ry0, ry1, ry2, ry3, ry4, ry5, h2m, fy, freey, c0)
                if ti.static(turning):  # (rotation.correct_angle's rule: I in place of m, turns as the free axes)
                    a0, a1, a2, a3, a4, a5 = SCHEMES[scheme].correct(a0, a1, a2, a3, a4, a5, h2i, tq, turns, c0)
            bad = -1
            if ti.static(lanes):
                # x * 0 is NaN exactly where x is not finite: one vector sum tells whether to look for the grain
                # (isnan, not probe != probe: Taichi's simplifier folds a comparison of a value with itself)
                if ti.math.isnan((rx0 * 0.0 + ry0 * 0.0).sum()):
                    for i in range(N):
                        if not_finite(ti.Vector([rx0[i], ry0[i]])):
                            bad = i
            else:
                for i in range(N):
                    if not_finite(ti.Vector([rx0[i], ry0[i]])):
                        bad = i
            steps, status, due = after_step(st, b, status, steps, bad, check_every, cap)
            if due:
                status = check_locals(st, b, status, steps, rx0, ry0, rx1, ry1, fx, fy, freex, freey, mass, diam, gt,
                                      kbb, rc, k_r, params, inv_dt, overlap_limit, settle, f_tol, ke_tol, guard, rise,
                                      N, law, rot, a1, inertia, tq, turns, tc, led)  # fmt: skip

        # ---- store
        for i in range(N):
            st.r[0, b, i] = ti.Vector([rx0[i], ry0[i]])
            st.r[1, b, i] = ti.Vector([rx1[i], ry1[i]])
            st.r[2, b, i] = ti.Vector([rx2[i], ry2[i]])
            if ti.static(order > 3):
                st.r[3, b, i] = ti.Vector([rx3[i], ry3[i]])
                st.r[4, b, i] = ti.Vector([rx4[i], ry4[i]])
                st.r[5, b, i] = ti.Vector([rx5[i], ry5[i]])
            st.force[b, i] = ti.Vector([fx[i], fy[i]])
            if ti.static(turning):
                rot.torque[b, i] = tq[i]
                rot.theta[0, b, i], rot.theta[1, b, i], rot.theta[2, b, i] = a0[i], a1[i], a2[i]
                if ti.static(order > 3):
                    rot.theta[3, b, i], rot.theta[4, b, i], rot.theta[5, b, i] = a3[i], a4[i], a5[i]
        st.status[b] = status
        st.steps[b] = steps


def advance(*args) -> None:
    """The ``registers`` kernel: :func:`step`'s arguments but ``way``."""
    step(*args, "registers")
