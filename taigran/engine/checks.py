"""The step-status rules every loop layout applies, as ``ti.func``s: non-finite positions, runaway
overlap, the energy checks, settling; and the per-grain and per-pair terms of the diagnostics.

Every rule but the non-finite one (tested after each step) runs at the periodic check, every
``check_every`` steps counted from the system's start, and once more at the step a system reaches its
step cap (``Engine.set_step_cap``), so a run shorter than ``check_every`` and the steps after its last
multiple are checked too. Both are step numbers, so what a run reports (and the step it names) does
not depend on how its steps are split into ``advance(n)`` chunks."""

import taichi as ti

from ..physics.contact.tangential import rotational_energy
from ..physics.pair import add_pair_energy, add_turning_energy, contact_distance, overlap, relative_overlap, separation
from ..physics.wall import wall_energy, wall_overlap, wall_relative_overlap
from .state import free_axes
from .systems import (
    CAPPED,
    DIVERGED,
    ENERGY,
    ENERGY_RISE,
    LEFT_END,
    NONFINITE,
    OVERLAP,
    RIGHT_END,
    RUNNING,
    SETTLED,
)


@ti.func
def not_finite(p):
    return ti.math.isnan(p).any() or ti.math.isinf(p).any()


@ti.func
def worse(worst, worst_i, rel, i):
    """Keep the larger relative overlap and the first grain that has it."""
    if rel > worst:
        worst = rel
        worst_i = i
    return worst, worst_i


@ti.func
def add_quiet(res, ke, f, free, r1, inv_dt, m):
    """Fold one grain into the largest residual force and the kinetic energy (the settle measures)."""
    v = r1 * inv_dt
    return ti.max(res, (f * free).norm()), ke + 0.5 * m * v.dot(v)


@ti.func
def fail(st: ti.template(), b, steps, grain, reason):
    """Record why and where system b diverged; returns the new status."""
    st.fail_step[b] = steps
    st.fail_grain[b] = grain
    st.fail_reason[b] = reason
    return DIVERGED


@ti.func
def next_step(status, steps, cap, k, n_steps):
    """Before step k of a chunk of n_steps: (status, k + 1, go); ``capped`` once a running system has
    taken its cap of steps; ``go`` false when the chunk is done or the system stopped."""
    go = False
    if k < n_steps and status == RUNNING:
        if steps >= cap:
            status = CAPPED
        else:
            go = True
            k += 1
    return status, k, go


@ti.func
def after_step(st: ti.template(), b, status, steps, bad, check_every, cap):
    """A step is done: (steps + 1, the status, whether the check is due: every ``check_every`` steps and
    at the step cap, the system's last); diverged if grain ``bad`` (>= 0) became non-finite."""
    steps += 1
    due = False
    if bad >= 0:
        status = fail(st, b, steps, bad, NONFINITE)
    elif steps % check_every == 0 or steps == cap:
        due = True
    return steps, status, due


@ti.func
def add_pair_check(pe, worst, worst_i, dist, reach, i, kbb, rc, k_r, params, law: ti.template()):
    """Fold pair (i, j) at distance ``dist`` into the potential energy and the worst relative overlap."""
    worst, worst_i = worse(worst, worst_i, relative_overlap(dist, reach), i)
    return add_pair_energy(pe, dist, reach, kbb, rc, k_r, params, law), worst, worst_i


@ti.func
def add_wall_check(st: ti.template(), b, pe, worst, worst_i, x, d, i, law: ti.template()):
    """Fold grain i's contacts with system b's walls (centre ``x``, diameter ``d``) into the potential energy and
    the worst relative overlap, after its pairs (nothing compiled without walls)."""
    for w in ti.static(law.walls):
        pos = st.wall_at[b, w]
        worst, worst_i = worse(worst, worst_i, wall_relative_overlap(x, d, pos, w), i)
        pe += wall_energy(x, d, pos, st.k_r[b], w, law)
    return pe, worst, worst_i


@ti.func
def add_wall_terms(st: ti.template(), b, i, x, pe, mo, law: ti.template()):
    """Fold grain i's contacts with system b's walls into the diagnostics' potential energy and largest overlap."""
    for w in ti.static(law.walls):
        pos, d = st.wall_at[b, w], st.diam[b, i]
        pe += wall_energy(x, d, pos, st.k_r[b], w, law)
        mo = ti.max(mo, wall_overlap(x, d, pos, w))
    return pe, mo


@ti.func
def judge(st: ti.template(), b, status, steps, worst, worst_i, overlap_limit, settle, res, ke, pe, booked, f_tol,
          ke_tol, guard, rise):  # fmt: skip
    """The periodic check, in this order: diverged on a runaway overlap; on a total energy ke + pe above
    the start's by more than ``guard`` of its scale (nothing does work on a system; where the engine keeps an
    energy ledger, ke + pe + ``booked``, the work dissipated so far: the balance, which a dissipative system's
    energy alone would stay below while it went wrong); while settling, on
    an energy above the lowest seen at a check by more than ``rise`` of the scale (a settle only loses
    energy); else settled when force and motion are quiet. A negative ``guard`` or ``rise`` is off.
    Energy failures name no grain (-1; the engine names the fastest one)."""
    e = ke + pe
    if worst > overlap_limit:
        status = fail(st, b, steps, worst_i, OVERLAP)
    elif guard >= 0 and e + booked - st.e0[b] > guard * st.escale[b]:
        status = fail(st, b, steps, -1, ENERGY)
        st.e_fail[b] = e + booked
    elif settle != 0 and rise >= 0 and e - st.e_min[b] > rise * st.escale[b]:
        status = fail(st, b, steps, -1, ENERGY_RISE)
        st.e_fail[b] = e
    elif settle != 0:
        if res < f_tol and ke < ke_tol:
            status = SETTLED
            st.settle_step[b] = steps
    st.e_min[b] = ti.min(st.e_min[b], e)
    return status


@ti.func
def check_fields(st: ti.template(), b, status, steps, overlap_limit, settle, f_tol, ke_tol, guard, rise,
                 law: ti.template(), rot: ti.template(), led: ti.template()):  # fmt: skip
    """The periodic check of system b from the State's fields (the fields loop and the GPU threads layout):
    every pair's energy and overlap, every grain's residual and kinetic energy (with ``rot``, an
    ``engine.rotation.RotationState`` where the law turns the grains, their turning too), then ``judge`` (with
    the work ``led`` booked, where the law keeps a ledger)."""
    inv_dt, rc = 1.0 / st.dt[b], st.rc[b]
    worst, worst_i = 0.0, -1
    res, ke, pe = 0.0, 0.0, 0.0
    for i in range(st.N):
        for j in range(i + 1, st.N):
            reach = contact_distance(st.diam[b, i], st.diam[b, j])
            kbb = 0.0
            if ti.static(law.binding):
                kbb = st.kbb[b, st.gtype[b, i], st.gtype[b, j]]
            dist = separation(st.r[0, b, i], st.r[0, b, j], st.box[b], law).norm()
            pe, worst, worst_i = add_pair_check(pe, worst, worst_i, dist, reach, i, kbb, rc, st.k_r[b],
                                                st.pair_params[b], law)  # fmt: skip
        pe, worst, worst_i = add_wall_check(st, b, pe, worst, worst_i, st.r[0, b, i], st.diam[b, i], i, law)
        res, ke = add_quiet(res, ke, st.force[b, i], free_axes(st, b, i), st.r[1, b, i], inv_dt, st.mass[b, i])
        if ti.static(law.rotating):
            ke, pe, res = add_turning_terms(st, rot, b, i, inv_dt, ke, pe, res, law)
    return judge(st, b, status, steps, worst, worst_i, overlap_limit, settle, res, ke, pe, booked_by(led, b, law),
                 f_tol, ke_tol, guard, rise)  # fmt: skip


@ti.func
def booked_by(led: ti.template(), b, law: ti.template()):
    """System b's dissipated work booked so far (``engine.ledger``), 0 where the law keeps no ledger."""
    booked = 0.0
    if ti.static(law.ledger):
        booked = led.total(b)
    return booked


@ti.func
def check_locals(st: ti.template(), b, status, steps, rx0: ti.template(), ry0: ti.template(), rx1: ti.template(),
                 ry1: ti.template(), fx: ti.template(), fy: ti.template(), freex: ti.template(), freey: ti.template(),
                 mass: ti.template(), diam: ti.template(), gt: ti.template(), kbb: ti.template(), rc, k_r, params,
                 inv_dt, overlap_limit, settle, f_tol, ke_tol, guard, rise, N: ti.template(), law: ti.template(),
                 rot: ti.template(), a1: ti.template(), inertia: ti.template(), torque: ti.template(),
                 turns: ti.template(), tc, led: ti.template()):  # fmt: skip
    """The periodic check of system b held in local vectors, x and y apart (the register loop and the pairs
    kernel): the same sums in the same order as ``check_fields``, then ``judge``. The vectors are
    ``ti.template()``: taken by reference, as a copy of each would cost the step loop ~15 % (the pairs kernel
    on one strip, Verlet, measured side by side). Where the law turns the grains, ``a1`` (the angles' scaled
    velocities), ``inertia``, ``torque`` and ``turns`` are the grains' as local vectors, ``rot`` their
    ``RotationState`` (the contacts' displacements) and ``tc`` the laws' constants (unread otherwise); ``led``
    the energy ledger (read where the law keeps one)."""
    worst, worst_i = 0.0, -1
    res, ke, pe = 0.0, 0.0, 0.0
    for i in range(N):
        for j in range(i + 1, N):
            reach = contact_distance(diam[i], diam[j])
            kbb_ij = 0.0
            if ti.static(law.binding):
                kbb_ij = kbb[gt[i], gt[j]]
            dist = separation(ti.Vector([rx0[i], ry0[i]]), ti.Vector([rx0[j], ry0[j]]), st.box[b], law).norm()
            pe, worst, worst_i = add_pair_check(pe, worst, worst_i, dist, reach, i, kbb_ij, rc, k_r, params, law)
        pe, worst, worst_i = add_wall_check(st, b, pe, worst, worst_i, ti.Vector([rx0[i], ry0[i]]), diam[i], i, law)
        res, ke = add_quiet(res, ke, ti.Vector([fx[i], fy[i]]), ti.Vector([freex[i], freey[i]]),
                            ti.Vector([rx1[i], ry1[i]]), inv_dt, mass[i])  # fmt: skip
        if ti.static(law.rotating):
            ke, pe, res = fold_turning(rot, b, i, N, inertia[i], a1[i] * inv_dt, torque[i], turns[i], diam[i], tc, ke,
                                       pe, res, law)  # fmt: skip
    return judge(st, b, status, steps, worst, worst_i, overlap_limit, settle, res, ke, pe, booked_by(led, b, law),
                 f_tol, ke_tol, guard, rise)  # fmt: skip


@ti.func
def add_grain_terms(st: ti.template(), b, i, f, inv_dt, ke, res, fl, fr):
    """Fold grain i (force f) into the diagnostics: kinetic energy, residual, end-column x-forces."""
    v = st.r[1, b, i] * inv_dt
    ke += 0.5 * st.mass[b, i] * v.dot(v)
    res = ti.max(res, (f * free_axes(st, b, i)).norm())
    if st.end[b, i] == LEFT_END:
        fl += f.x
    elif st.end[b, i] == RIGHT_END:
        fr += f.x
    return ke, res, fl, fr


@ti.func
def add_torque(res, torque, diam):
    """Fold a grain's torque into the largest residual as the force at its rim that balances it, |tau| / (d / 2):
    a settled grain is neither pushed nor turned (the callers pass 0 for a held angle, as a held axis's force)."""
    return ti.max(res, ti.abs(torque) / (0.5 * diam))


@ti.func
def fold_turning(rot: ti.template(), b, i, N: ti.template(), inertia, spin, torque, turns, diam, tc, ke, pe, res,
                 law: ti.template()):  # fmt: skip
    """Fold grain i's turning into the energies and the residual: its rotational kinetic energy (``spin`` its
    angular velocity), the springs of its contacts with the grains after it in ``rot``'s dense rows (each pair
    once), its torque (``add_torque``; ``turns`` 0 for a held angle)."""
    ke += rotational_energy(inertia, spin)
    for j in range(i + 1, N):
        pe = add_turning_energy(pe, rot.xi_t[b, i, j], rot.rolled(b, i, j), tc, law)
    return ke, pe, add_torque(res, torque * turns, diam)


@ti.func
def add_turning_terms(st: ti.template(), rot: ti.template(), b, i, inv_dt, ke, pe, res, law: ti.template()):
    """``fold_turning`` for grain i from the fields (``engine.rotation.RotationState``)."""
    return fold_turning(rot, b, i, st.N, rot.inertia[b, i], rot.theta[1, b, i] * inv_dt, rot.torque[b, i],
                        rot.turns[b, i], st.diam[b, i], rot.tc[b], ke, pe, res, law)  # fmt: skip


@ti.func
def add_slot_terms(st: ti.template(), rot: ti.template(), b, i, inv_dt, ke, pe, res, law: ti.template()):
    """``add_turning_terms`` for the grains layout's contact slots (``engine.rotation.ContactSlots``): grain i's
    rotational kinetic energy, the springs of its contacts with grains after it (each pair once), its torque."""
    ke += rotational_energy(rot.inertia[b, i], rot.theta[1, b, i] * inv_dt)
    for s in ti.static(range(rot.K)):
        if rot.slot_j[b, i, s] > i:
            pe = add_turning_energy(pe, rot.slot_t[b, i, s], rot.rolled(b, i, s), rot.tc[b], law)
    return ke, pe, add_torque(res, rot.torque[b, i] * rot.turns[b, i], st.diam[b, i])


@ti.func
def add_pair_terms(st: ti.template(), src: ti.template(), b, i, j, rc, pe, mo, law: ti.template()):
    """Fold pair (i, j) into the potential energy and the largest overlap."""
    dist = separation(src.x(b, i), src.x(b, j), st.box[b], law).norm()
    reach = contact_distance(st.diam[b, i], st.diam[b, j])
    kbb = 0.0
    if ti.static(law.binding):
        kbb = st.kbb[b, st.gtype[b, i], st.gtype[b, j]]
    pe = add_pair_energy(pe, dist, reach, kbb, rc, st.k_r[b], st.pair_params[b], law)
    return pe, ti.max(mo, overlap(dist, reach))
