"""Pair laws as ``ti.func`` and the force sums built on them.

Systems run in parallel, but each system's grains are summed serially in a
fixed order, so results never depend on thread scheduling (bit-reproducible).
"""

import taichi as ti


@ti.func
def contact_force(rij, vij, dist, reach, k_r, k_v, dashpot: ti.template()):
    """Linear spring-dashpot on i from j while the grains overlap (Eqs. 1-2).

    ``rij = r_i - r_j``, ``vij = v_i - v_j``, ``reach = (D_i + D_j) / 2``. The
    dashpot term is dissipative: it opposes the normal relative velocity
    (MODEL.md, open choice 7).
    """
    f = ti.zero(rij)
    if reach - dist > 0:
        f = engaged_contact_force(rij, vij, dist, reach, k_r, k_v, dashpot)
    return f


@ti.func
def engaged_contact_force(rij, vij, dist, reach, k_r, k_v, dashpot: ti.template()):
    """The spring-dashpot force of a contact taken as engaged, whatever the overlap.

    ``contact_force`` without its overlap test: the event-aware step (taigran.small) needs
    the force's limit from inside the contact at the switch itself, where the overlap is ~0.
    """
    n = rij / dist
    mag = k_r * (reach - dist)
    if ti.static(dashpot):
        mag -= k_v * vij.dot(n)  # k_v dxi/dt with dxi/dt = -(v_i - v_j).n
    return mag * n


@ti.func
def contact_energy(dist, reach, k_r):
    xi = ti.max(reach - dist, 0.0)
    return 0.5 * k_r * xi * xi


@ti.func
def binding_force(rij, dist, kbb):
    """Selective binding on i from j, magnitude kbb / r^2, attracting i towards j (Eqs. 3, 7).

    ``kbb = k_ij b_i b_j``.
    """
    return -kbb / (dist * dist * dist) * rij


@ti.func
def binding_energy(dist, kbb):
    return -kbb / dist


@ti.func
def pair_force(st: ti.template(), b, i, j, inv_dt, binding: ti.template(), dashpot: ti.template()):
    """Force on grain i from grain j of system b at positions r[0] and velocities r[1] / dt."""
    rij = st.r[0, b, i] - st.r[0, b, j]
    dist = rij.norm()
    reach = 0.5 * (st.diam[b, i] + st.diam[b, j])
    f = ti.zero(rij)
    if dist < reach:
        vij = (st.r[1, b, i] - st.r[1, b, j]) * inv_dt
        f += contact_force(rij, vij, dist, reach, st.k_r[b], st.k_v[b], dashpot)
    if ti.static(binding):
        ti_ = st.gtype[b, i]
        tj = st.gtype[b, j]
        kbb = st.kbb[b, ti_, tj]
        if kbb != 0 and dist < st.rc[b]:
            f += binding_force(rij, dist, kbb)
    return f


@ti.func
def grain_force(st: ti.template(), b, i, inv_dt, binding: ti.template(), dashpot: ti.template()):
    """Total force on grain i of system b, gathered over all other grains in grain order."""
    f = ti.zero(st.r[0, b, i])
    for j in range(st.N):
        if j != i:
            f += pair_force(st, b, i, j, inv_dt, binding, dashpot)
    return f


@ti.func
def system_forces(st: ti.template(), b, inv_dt, binding: ti.template(), dashpot: ti.template()):
    """Fill st.force for every grain of system b.

    Gathering (each grain sums its own force) measured faster here than visiting
    each pair once and scattering the reaction: 3.7e5 against 2.5e5 steps/s for
    the 15-grain strip, because the inner loop then only reads memory.
    """
    for i in range(st.N):
        st.force[b, i] = grain_force(st, b, i, inv_dt, binding, dashpot)
