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

from .forces import binding_force, contact_force
from .integrators.gear5 import C_VELOCITY
from .state import CAPPED, DIVERGED, NONFINITE, OVERLAP, RUNNING, SETTLED

# Measured against the general loop (Gear-5, one system, 2026-12-16): 3.7x faster at N = 8, 1.9x at
# 15, 1.25x at 20, 1.04x at 24 and 0.8x at 32, where the local vectors no longer stay in registers.
MAX_GRAINS = 20


@ti.func
def _pair(rx0, ry0, rx1, ry1, i, j, reach, kbb, rc, k_r, k_v, inv_dt, binding: ti.template(), dashpot: ti.template()):
    """Force on grain i from grain j: ``forces.pair_force`` on local vectors."""
    rij = ti.Vector([rx0[i] - rx0[j], ry0[i] - ry0[j]])
    dist = rij.norm()
    f = ti.zero(rij)
    if dist < reach:
        vij = ti.Vector([rx1[i] - rx1[j], ry1[i] - ry1[j]]) * inv_dt
        f += contact_force(rij, vij, dist, reach, k_r, k_v, dashpot)
    if ti.static(binding):
        if kbb != 0 and dist < rc:
            f += binding_force(rij, dist, kbb)
    return f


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
            # ---- forces, gathered in grain order
            # Each pair once, the reaction by Newton's third law: half the work of a gather, and the
            # same sums in the same order (see the module docstring).
            fx.fill(0.0)
            fy.fill(0.0)
            for i in range(N):
                ti_ = gt[i]
                di = diam[i]
                for j in range(i + 1, N):
                    reach = 0.5 * (di + diam[j])
                    f = _pair(rx0, ry0, rx1, ry1, i, j, reach, kbb[ti_, gt[j]], rc, k_r, k_v, inv_dt, binding, dashpot)
                    fx[i] += f.x
                    fy[i] += f.y
                    fx[j] -= f.x
                    fy[j] -= f.y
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
