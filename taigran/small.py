"""The step loop for small systems (N <= MAX_GRAINS), with the whole system in registers.

The general loop in :mod:`taigran.simulation` reads and writes every grain's six
derivatives in global fields on every step. For the paper's 15-grain strip that
memory traffic, not the arithmetic, is most of a step. Here a chunk loads one
system into local vectors (x and y apart, one vector per derivative), runs all
its steps there, and stores it back once.

The pair laws are the same ``ti.func``s (:mod:`taigran.forces`). Each pair is
visited once, i < j, and its reaction applied by Newton's third law, where the
general loop gathers every pair twice. That is still bit-identical: the pair
force is exactly antisymmetric in floating point (r_j - r_i = -(r_i - r_j)), and
grain j receives its terms in the gather's order, k = 0..j-1 (as reactions) then
k = j+1..N-1. ``tests/test_small.py`` checks the identity.
"""

import taichi as ti

from .forces import binding_force, contact_force, engaged_contact_force
from .integrators.gear5 import C_VELOCITY
from .state import CAPPED, DIVERGED, NONFINITE, OVERLAP, RUNNING, SETTLED

# Measured against the general loop (Gear-5, one system, 2026-12-16): 3.7x faster at N = 8, 1.9x at
# 15, 1.25x at 20, 1.04x at 24 and 0.8x at 32, where the local vectors no longer stay in registers.
MAX_GRAINS = 20


@ti.func
def _pair(rx0, ry0, rx1, ry1, i, j, reach, kbb, rc, k_r, k_v, inv_dt, forced, binding: ti.template(),
          dashpot: ti.template()):  # fmt: skip
    """Force on grain i from grain j: ``forces.pair_force`` on local vectors.

    ``forced`` -1: in contact when the discs overlap; 0 / 1: out of / in contact whatever the
    overlap (the two sides of a contact switch, for the event-aware step).
    """
    rij = ti.Vector([rx0[i] - rx0[j], ry0[i] - ry0[j]])
    dist = rij.norm()
    f = ti.zero(rij)
    if forced < 0:
        if dist < reach:
            vij = ti.Vector([rx1[i] - rx1[j], ry1[i] - ry1[j]]) * inv_dt
            f += contact_force(rij, vij, dist, reach, k_r, k_v, dashpot)
    elif forced == 1:  # at the switch itself the overlap is ~0: the spring is ~0, the dashpot is not
        vij = ti.Vector([rx1[i] - rx1[j], ry1[i] - ry1[j]]) * inv_dt
        f += engaged_contact_force(rij, vij, dist, reach, k_r, k_v, dashpot)
    if ti.static(binding):
        if kbb != 0 and dist < rc:
            f += binding_force(rij, dist, kbb)
    return f


@ti.func
def _forces(rx0, ry0, rx1, ry1, gt, diam, kbb, rc, k_r, k_v, inv_dt, ie, je, forced, N: ti.template(),
            binding: ti.template(), dashpot: ti.template(), events: ti.template()):  # fmt: skip
    """Every grain's force: each pair once, the reaction by Newton's third law.

    Half the work of a gather and the same sums in the same order (see the module
    docstring). Pair (ie, je) takes contact state ``forced`` (-1: by overlap).
    """
    fx = ti.Vector.zero(float, N)
    fy = ti.Vector.zero(float, N)
    for i in range(N):
        ti_ = gt[i]
        di = diam[i]
        for j in range(i + 1, N):
            reach = 0.5 * (di + diam[j])
            pf = -1
            if ti.static(events):
                if i == ie and j == je:
                    pf = forced
            f = _pair(rx0, ry0, rx1, ry1, i, j, reach, kbb[ti_, gt[j]], rc, k_r, k_v, inv_dt, pf, binding, dashpot)
            fx[i] += f.x
            fy[i] += f.y
            fx[j] -= f.x
            fy[j] -= f.y
    return fx, fy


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
            reach = 0.5 * (diam[i] + diam[j])
            was = ti.Vector([sx[i] - sx[j], sy[i] - sy[j]]).norm() < reach
            now = ti.Vector([rx0[i] - rx0[j], ry0[i] - ry0[j]]).norm() < reach
            if was != now:
                lo, hi = 0.0, 1.0
                for _ in range(60):
                    mid = 0.5 * (lo + hi)
                    px = (sx[i] + (svx[i] + sax[i] * mid) * mid) - (sx[j] + (svx[j] + sax[j] * mid) * mid)
                    py = (sy[i] + (svy[i] + say[i] * mid) * mid) - (sy[j] + (svy[j] + say[j] * mid) * mid)
                    if (ti.sqrt(px * px + py * py) < reach) == was:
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


@ti.kernel
def advance_small(
    st: ti.template(),
    active: ti.template(),
    n_active: ti.i32,
    stride: ti.i32,
    n_steps: ti.i64,
    settle: ti.i32,
    check_every: ti.i64,
    f_tol: float,
    ke_tol: float,
    overlap_limit: float,
    N: ti.template(),
    gear: ti.template(),
    binding: ti.template(),
    dashpot: ti.template(),
    events: ti.template(),
):
    for t in range(n_active * stride):
        if t % stride != 0:
            continue
        b = active[t // stride]
        dt = st.dt[b]
        inv_dt = 1.0 / dt
        half_dt2 = 0.5 * dt * dt
        k_r, k_v, rc, c0 = st.k_r[b], st.k_v[b], st.rc[b], st.c0[b]
        status = st.status[b]
        steps = st.steps[b]
        cap = st.max_steps[b]

        # ---- load: one vector per derivative and coordinate
        rx0, ry0 = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        rx1, ry1 = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        rx2, ry2 = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        rx3, ry3 = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        rx4, ry4 = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        rx5, ry5 = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        fx, fy = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        mass, diam = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        freex, freey = ti.Vector.zero(float, N), ti.Vector.zero(float, N)
        gt = ti.Vector.zero(ti.i32, N)
        for i in range(N):
            rx0[i], ry0[i] = st.r[0, b, i].x, st.r[0, b, i].y
            rx1[i], ry1[i] = st.r[1, b, i].x, st.r[1, b, i].y
            rx2[i], ry2[i] = st.r[2, b, i].x, st.r[2, b, i].y
            if ti.static(gear):
                rx3[i], ry3[i] = st.r[3, b, i].x, st.r[3, b, i].y
                rx4[i], ry4[i] = st.r[4, b, i].x, st.r[4, b, i].y
                rx5[i], ry5[i] = st.r[5, b, i].x, st.r[5, b, i].y
            fx[i], fy[i] = st.force[b, i].x, st.force[b, i].y
            mass[i], diam[i] = st.mass[b, i], st.diam[b, i]
            freex[i], freey[i] = st.free[b, i].x, st.free[b, i].y
            gt[i] = st.gtype[b, i]
        kbb = ti.Matrix.zero(float, 3, 3)
        for p, q in ti.static(ti.ndrange(3, 3)):
            kbb[p, q] = st.kbb[b, p, q]

        k = ti.i64(0)
        while k < n_steps and status == RUNNING:
            if steps >= cap:
                status = CAPPED
                break
            # ---- predict
            sx, sy, svx, svy, sax, say = rx0, ry0, rx1, ry1, rx2, ry2  # the step's start (events only)
            if ti.static(gear):
                rx0 = rx0 + rx1 + rx2 + rx3 + rx4 + rx5
                ry0 = ry0 + ry1 + ry2 + ry3 + ry4 + ry5
                rx1 = rx1 + 2 * rx2 + 3 * rx3 + 4 * rx4 + 5 * rx5
                ry1 = ry1 + 2 * ry2 + 3 * ry3 + 4 * ry4 + 5 * ry5
                rx2 = rx2 + 3 * rx3 + 6 * rx4 + 10 * rx5
                ry2 = ry2 + 3 * ry3 + 6 * ry4 + 10 * ry5
                rx3 = rx3 + 4 * rx4 + 10 * rx5
                ry3 = ry3 + 4 * ry4 + 10 * ry5
                rx4 = rx4 + 5 * rx5
                ry4 = ry4 + 5 * ry5
            else:
                rx0 += rx1 + rx2
                ry0 += ry1 + ry2
                rx1 += rx2
                ry1 += ry2
            tail = 1.0  # the fraction of the step left after a contact switch
            pvx, pvy = rx1, ry1  # the velocity (times dt) the dashpot sees
            if ti.static(events):
                # Event-aware Verlet: when a contact switches inside the step, go to the switch,
                # finish that part with the force's limit from before it and start the rest with the
                # limit from after it; and let the dashpot see the velocity at the force's own time,
                # v(t + dt) ~ v(t + dt/2) + a(t) dt / 2, not the half-step one (an O(dt) lag).
                pvx, pvy = rx1 + sax, ry1 + say
                th, ie, je, after = _first_switch(sx, sy, svx, svy, sax, say, rx0, ry0, diam, N)
                if ie >= 0:
                    ex = sx + (svx + sax * th) * th
                    ey = sy + (svy + say * th) * th
                    vmx = svx + sax * th  # v dt at the sub-step's midpoint
                    vmy = svy + say * th
                    flx, fly = _forces(ex, ey, vmx + sax * th, vmy + say * th, gt, diam, kbb, rc, k_r, k_v, inv_dt,
                                       ie, je, 1 - after, N, binding, dashpot, events)  # fmt: skip
                    vex = vmx + half_dt2 / mass * flx * freex * th
                    vey = vmy + half_dt2 / mass * fly * freey * th
                    frx, fry = _forces(ex, ey, vex, vey, gt, diam, kbb, rc, k_r, k_v, inv_dt, ie, je, after,
                                       N, binding, dashpot, events)  # fmt: skip
                    tail = 1.0 - th
                    arx = half_dt2 / mass * frx * freex * tail
                    ary = half_dt2 / mass * fry * freey * tail
                    rx0 = ex + (vex + arx) * tail
                    ry0 = ey + (vey + ary) * tail
                    rx1 = vex + arx
                    ry1 = vey + ary
                    pvx, pvy = rx1 + arx, ry1 + ary
            # ---- forces
            fx, fy = _forces(rx0, ry0, pvx, pvy, gt, diam, kbb, rc, k_r, k_v, inv_dt, -1, -1, -1, N, binding, dashpot,
                             events)  # fmt: skip
            # ---- correct
            if ti.static(gear):
                dx = (half_dt2 / mass * fx - rx2) * freex
                dy = (half_dt2 / mass * fy - ry2) * freey
                rx0 += c0 * dx
                ry0 += c0 * dy
                rx1 += C_VELOCITY[1] * dx
                ry1 += C_VELOCITY[1] * dy
                rx2 += C_VELOCITY[2] * dx
                ry2 += C_VELOCITY[2] * dy
                rx3 += C_VELOCITY[3] * dx
                ry3 += C_VELOCITY[3] * dy
                rx4 += C_VELOCITY[4] * dx
                ry4 += C_VELOCITY[4] * dy
                rx5 += C_VELOCITY[5] * dx
                ry5 += C_VELOCITY[5] * dy
            else:
                ax = half_dt2 / mass * fx * freex
                ay = half_dt2 / mass * fy * freey
                rx2 = ax
                ry2 = ay
                if ti.static(events):
                    rx1 += ax * tail
                    ry1 += ay * tail
                else:
                    rx1 += ax
                    ry1 += ay
            bad = -1
            for i in range(N):
                if ti.math.isnan(rx0[i]) or ti.math.isnan(ry0[i]) or ti.math.isinf(rx0[i]) or ti.math.isinf(ry0[i]):
                    bad = i
            steps += 1
            k += 1
            if bad >= 0:
                status = DIVERGED
                st.fail_step[b] = steps
                st.fail_grain[b] = bad
                st.fail_reason[b] = NONFINITE
            elif steps % check_every == 0:
                worst = 0.0
                worst_i = -1
                for i in range(N):
                    for j in range(i + 1, N):
                        reach = 0.5 * (diam[i] + diam[j])
                        rel = (reach - ti.Vector([rx0[i] - rx0[j], ry0[i] - ry0[j]]).norm()) / reach
                        if rel > worst:
                            worst = rel
                            worst_i = i
                if worst > overlap_limit:
                    status = DIVERGED
                    st.fail_step[b] = steps
                    st.fail_grain[b] = worst_i
                    st.fail_reason[b] = OVERLAP
                elif settle != 0:
                    res = 0.0
                    ke = 0.0
                    for i in range(N):
                        res = ti.max(res, ti.Vector([fx[i] * freex[i], fy[i] * freey[i]]).norm())
                        v = ti.Vector([rx1[i], ry1[i]]) * inv_dt
                        ke += 0.5 * mass[i] * v.dot(v)
                    if res < f_tol and ke < ke_tol:
                        status = SETTLED
                        st.settle_step[b] = steps

        # ---- store
        for i in range(N):
            st.r[0, b, i] = ti.Vector([rx0[i], ry0[i]])
            st.r[1, b, i] = ti.Vector([rx1[i], ry1[i]])
            st.r[2, b, i] = ti.Vector([rx2[i], ry2[i]])
            if ti.static(gear):
                st.r[3, b, i] = ti.Vector([rx3[i], ry3[i]])
                st.r[4, b, i] = ti.Vector([rx4[i], ry4[i]])
                st.r[5, b, i] = ti.Vector([rx5[i], ry5[i]])
            st.force[b, i] = ti.Vector([fx[i], fy[i]])
        st.status[b] = status
        st.steps[b] = steps
