"""The maps every loop uses to turn the pair law into forces: gather over all grains, gather over a
neighbour list, and each pair once with its reaction.

Gathers read positions through a *source* (a small data-oriented view with ``x(b, i)`` and
``r1(b, i)``), so one function serves the engine's state and the large engine's staged copy.
Each grain's terms are summed in ascending j, so every map gives the same bits as the others
where they see the same pairs (tests/test_small.py, tests/test_cells.py).
"""

import taichi as ti

from ..integrators.gear5 import middle_rate
from .contact.tangential import NO_ROLLING
from .pair import (
    BY_OVERLAP,
    add_turning_energy,
    contact_distance,
    dashpot_power,
    pair_force,
    reads_velocity,
    separation,
    tangential_pair_force,
    touching,
)
from .wall import wall_force

# The energy ledger's terms (engine.ledger.COLUMNS): its fields' components.
LEDGER_NORMAL, LEDGER_TANGENTIAL = 0, 1


@ti.data_oriented
class StateSource:
    """Positions r_0 and scaled velocities r_1 of a :class:`taigran.engine.state.State`."""

    def __init__(self, st):
        self.st = st

    @ti.func
    def x(self, b, i):
        return self.st.r[0, b, i]

    @ti.func
    def r1(self, b, i):
        return self.st.r[1, b, i]


@ti.data_oriented
class StagedSource:
    """Positions and scaled velocities staged in fields of shape (B, N) (the large engine's px, pv)."""

    def __init__(self, x, v):
        self.xf = x
        self.vf = v

    @ti.func
    def x(self, b, i):
        return self.xf[b, i]

    @ti.func
    def r1(self, b, i):
        return self.vf[b, i]


@ti.func
def sum_start(x):
    """The zero a grain's force sum starts from: +0 in each component, as the register layout's sums start, so that
    a grain without force has the same zero in every layout (x * 0, ``ti.zero``, carries x's signs), and NaN where x
    is not finite, so that a non-finite position shows in its force. (abs: Taichi folds x * 0 + 0.0 to x * 0.)"""
    return ti.abs(ti.zero(x))


@ti.func
def typed_pair_force(st: ti.template(), src: ti.template(), b, i, j, inv_dt, rc, k_r, k_v, params,
                     law: ti.template()):  # fmt: skip
    """The pair law for grains i, j of system b, with their diameters and types; the system's constants
    (k_r, k_v, the pair parameters) are loaded by the caller once per grain, not once per pair."""
    rij = separation(src.x(b, i), src.x(b, j), st.box[b], law)
    reach = contact_distance(st.diam[b, i], st.diam[b, j])
    kbb = 0.0
    if ti.static(law.binding):
        kbb = st.kbb[b, st.gtype[b, i], st.gtype[b, j]]
    # The velocities are read only where the law uses them: a gather over a neighbour list would
    # otherwise load a neighbour's velocity per pair.
    dist = rij.norm()
    dr1 = ti.zero(rij)
    if reads_velocity(dist, reach):
        dr1 = src.r1(b, i) - src.r1(b, j)
    return pair_force(rij, dist, dr1, reach, kbb, rc, k_r, k_v, inv_dt, BY_OVERLAP, params, law)


@ti.func
def gather_all(st: ti.template(), src: ti.template(), b, i, inv_dt, rc, law: ti.template()):  # fmt: skip
    """Force on grain i of system b from every other grain, in grain order."""
    k_r, k_v, params = st.k_r[b], st.k_v[b], st.pair_params[b]
    f = sum_start(src.x(b, i))
    for j in range(st.N):
        if j != i:
            f += typed_pair_force(st, src, b, i, j, inv_dt, rc, k_r, k_v, params, law)
    return add_walls(st, b, f, src.x(b, i), src.r1(b, i), st.diam[b, i], k_r, k_v, inv_dt, law)


@ti.func
def add_walls(st: ti.template(), b, f, x, r1, d, k_r, k_v, inv_dt, law: ti.template()):
    """``f`` (a grain's pair sum) plus the force of each of system b's walls on the grain (centre ``x``, scaled
    velocity ``r1``, diameter ``d``), the walls in side order after the pairs in every loop: the same bits in
    each. Nothing is compiled where the batch has no walls (``law.walls``)."""
    for w in ti.static(law.walls):
        f += wall_force(x, r1, d, st.wall_at[b, w], st.wall[b, w][1], k_r, k_v, inv_dt, w, law)
    return f


@ti.func
def walls_once(st: ti.template(), b, rx0: ti.template(), ry0: ti.template(), rx1: ti.template(),
               ry1: ti.template(), diam: ti.template(), k_r, k_v, inv_dt, fx: ti.template(), fy: ti.template(),
               N: ti.template(), law: ti.template()):  # fmt: skip
    """``add_walls`` for every grain of system b held in local vectors (x and y apart; the register loop), added
    into ``fx``, ``fy`` after ``pairs_once``'s sums."""
    if ti.static(len(law.walls) > 0):
        for i in range(N):
            f = add_walls(st, b, ti.Vector([fx[i], fy[i]]), ti.Vector([rx0[i], ry0[i]]),
                          ti.Vector([rx1[i], ry1[i]]), diam[i], k_r, k_v, inv_dt, law)  # fmt: skip
            fx[i], fy[i] = f.x, f.y


@ti.func
def book_dashpot(led: ti.template(), b, i, rij, dist, dr1, reach, k_v, dt, inv_dt, law: ti.template()):
    """Book pair (i, j)'s normal dashpot work of this step to grain i, where they touch (the energy ledger,
    ``engine.ledger``: the caller books each pair once, from its lower grain, in ascending j)."""
    if ti.static(law.ledger and law.damped):
        if touching(dist, reach):
            led.book(b, i, LEDGER_NORMAL, dt * dashpot_power(rij, dist, dr1, reach, k_v, inv_dt, law))


@ti.func
def book_turning(led: ti.template(), b, i, lost, law: ti.template()):
    """Book a touching contact's tangential and rolling dissipation of this step (``tangential_pair_force``'s
    ``lost``) to grain i, its lower grain."""
    if ti.static(law.ledger):
        led.book(b, i, LEDGER_TANGENTIAL, lost)


@ti.func
def book_broken(led: ti.template(), b, i, xi_t, xi_r, tc, law: ti.template()):
    """Book to grain i (the pair's lower grain) what a contact's springs held when it broke: its displacements
    are forgotten (as LAMMPS forgets them), so that energy leaves the system with them."""
    if ti.static(law.ledger):
        led.book(b, i, LEDGER_TANGENTIAL, add_turning_energy(0.0, xi_t, xi_r, tc, law))


# A squared distance below reach^2 times this may touch: only those pairs take a square root in the dashpot rows
# (far above the rounding of dist = sqrt(d^2); the pair's own touching test, on dist, decides).
NEAR_MARGIN = 1.0 + 1e-9


@ti.func
def _book_dashpot_near(led: ti.template(), b, i, rij, dr1, reach, k_v, dt, inv_dt, law: ti.template()):
    """``book_dashpot`` for a pair of the dashpot rows, which skip the square root of pairs far apart."""
    if rij.dot(rij) < reach * reach * NEAR_MARGIN:
        book_dashpot(led, b, i, rij, rij.norm(), dr1, reach, k_v, dt, inv_dt, law)


@ti.func
def dashpot_row(st: ti.template(), led: ti.template(), src: ti.template(), b, i, inv_dt, law: ti.template()):
    """Book the normal dashpot work of grain i's pairs with every grain after it (the dense layouts' gathers)."""
    if ti.static(law.ledger and law.damped):
        k_v, dt = st.k_v[b], st.dt[b]
        for j in range(i + 1, st.N):
            _book_dashpot_near(led, b, i, src.x(b, i) - src.x(b, j), src.r1(b, i) - src.r1(b, j),
                               contact_distance(st.diam[b, i], st.diam[b, j]), k_v, dt, inv_dt, law)  # fmt: skip


@ti.func
def dashpot_list(st: ti.template(), led: ti.template(), src: ti.template(), nl: ti.template(), nbr: ti.template(),
                 b, i, inv_dt, law: ti.template()):  # fmt: skip
    """``dashpot_row`` over grain i's neighbour list (ascending j: the same terms in the same order)."""
    if ti.static(law.ledger and law.damped):
        g = b * st.N + i
        k_v, dt = st.k_v[b], st.dt[b]
        for k in range(nl.start[g], nl.start[g + 1]):
            j = nbr[k]
            if j > i:
                _book_dashpot_near(led, b, i, src.x(b, i) - src.x(b, j), src.r1(b, i) - src.r1(b, j),
                                   contact_distance(st.diam[b, i], st.diam[b, j]), k_v, dt, inv_dt, law)  # fmt: skip


@ti.func
def dashpot_once(rx0: ti.template(), ry0: ti.template(), rx1: ti.template(), ry1: ti.template(), diam: ti.template(),
                 led: ti.template(), b, k_v, dt, inv_dt, N: ti.template(), law: ti.template()):  # fmt: skip
    """``dashpot_row`` of every grain of system b from local vectors (the register layout's velocities the
    dashpot saw: ``rx1``, ``ry1``)."""
    if ti.static(law.ledger and law.damped):
        for i in range(N):
            for j in range(i + 1, N):
                _book_dashpot_near(led, b, i, ti.Vector([rx0[i] - rx0[j], ry0[i] - ry0[j]]),
                                   ti.Vector([rx1[i] - rx1[j], ry1[i] - ry1[j]]), contact_distance(diam[i], diam[j]),
                                   k_v, dt, inv_dt, law)  # fmt: skip


@ti.func
def scaled_rate(r: ti.template(), b, i, law: ti.template()):
    """Grain i's scaled rate as the tangential law takes it, from a field of scaled derivatives ``r[n, b, i]`` (the
    State's positions ``st.r`` or the angles ``rot.theta``): r_1, or where ``law.middle_rate`` the step's middle
    (``integrators.gear5.middle_rate``)."""
    rate = r[1, b, i]
    if ti.static(law.middle_rate):
        rate = middle_rate(r[1, b, i], r[2, b, i], r[3, b, i], r[4, b, i], r[5, b, i])
    return rate


@ti.func
def gather_turning(st: ti.template(), rot: ti.template(), led: ti.template(), src: ti.template(), b, i, inv_dt, rc,
                   law: ti.template(), update: ti.template()):  # fmt: skip
    """Force and torque on grain i of system b with the tangential law (``engine.rotation``: the angles and each
    pair's tangential displacement): ``gather_all``'s force, then the tangential terms of i's contacts in grain
    order, added as one sum (as every layout adds them). ``update``: the step's one evaluation, which stores
    grain i's row of displacements (only i's: the gather stays race-free) and books the ledger's terms of i's
    pairs with later grains (``led``, where the law keeps one)."""
    f = gather_all(st, src, b, i, inv_dt, rc, law)
    k_r, k_v, tc, dt = st.k_r[b], st.k_v[b], rot.tc[b], st.dt[b]
    d_i = st.diam[b, i]
    w_i = scaled_rate(rot.theta, b, i, law) * inv_dt
    ft = sum_start(f)
    torque = 0.0
    for j in range(st.N):
        if j != i:
            rij = separation(src.x(b, i), src.x(b, j), st.box[b], law)
            d_j = st.diam[b, j]
            reach = contact_distance(d_i, d_j)
            dist = rij.norm()
            xi_t, xi_r = 0.0, 0.0  # a pair apart keeps nothing
            if touching(dist, reach):
                fs, tq, _, xi_t, xi_r, slides, lost = tangential_pair_force(
                    rij, dist, src.r1(b, i) - src.r1(b, j), scaled_rate(st.r, b, i, law) - scaled_rate(st.r, b, j, law),
                    reach, d_i, d_j, w_i, scaled_rate(rot.theta, b, j, law) * inv_dt, rot.xi_t[b, i, j],
                    rot.rolled(b, i, j), k_r, k_v, tc, dt, inv_dt, law, update)  # fmt: skip
                ft += fs
                torque += tq
                if ti.static(update and law.sliding_record):
                    rot.record_contact(b, slides)
                if ti.static(update and law.ledger):
                    if j > i:
                        book_turning(led, b, i, lost, law)
            elif ti.static(update and law.ledger):
                if j > i:  # (a pair apart since before keeps zeros: booking them adds nothing)
                    book_broken(led, b, i, rot.xi_t[b, i, j], rot.rolled(b, i, j), tc, law)
            if ti.static(update):
                rot.xi_t[b, i, j] = xi_t
                if ti.static(law.rolling != NO_ROLLING):
                    rot.xi_r[b, i, j] = xi_r
    return f + ft, torque


@ti.func
def stored_tangential_force(st: ti.template(), rot: ti.template(), b, i, j, inv_dt, law: ti.template()):
    """The tangential force on i from j at the State's positions and the grains' angular velocities, from the
    pair's displacements as stored (``rot.stored(b, i, j)``: the fields loop's dense rows or the grains layout's
    slots), not grown: the force network's tangential part (zero while apart)."""
    rij = separation(st.r[0, b, i], st.r[0, b, j], st.box[b], law)
    reach = contact_distance(st.diam[b, i], st.diam[b, j])
    dist = rij.norm()
    fs = ti.zero(rij)
    if touching(dist, reach):
        xi_t, xi_r = rot.stored(b, i, j)
        fs, _, _, _, _, _, _ = tangential_pair_force(
            rij, dist, st.r[1, b, i] - st.r[1, b, j], scaled_rate(st.r, b, i, law) - scaled_rate(st.r, b, j, law),
            reach, st.diam[b, i], st.diam[b, j], scaled_rate(rot.theta, b, i, law) * inv_dt,
            scaled_rate(rot.theta, b, j, law) * inv_dt, xi_t, xi_r, st.k_r[b], st.k_v[b], rot.tc[b], st.dt[b], inv_dt,
            law, False)  # fmt: skip
    return fs


@ti.func
def tangential_list(st: ti.template(), rot: ti.template(), led: ti.template(), src: ti.template(), nl: ti.template(),
                    nbr: ti.template(), b, i, inv_dt, law: ti.template(), update: ti.template()):  # fmt: skip
    """The tangential terms of grain i's contacts over its neighbour list (ascending j: the sum ``gather_turning``
    adds) and its torque, the contacts' displacements in grain i's slots (``engine.rotation.ContactSlots``, keyed
    by partner) and the angular velocities staged in ``rot.spin``. With ``update`` the slots are rewritten with
    this step's contacts in list order (and the ledger's tangential terms of i's contacts with later grains
    booked, ``led``); a grain with more contacts than slots sets ``rot.overflow``."""
    g = b * st.N + i
    k_r, k_v, tc, dt = st.k_r[b], st.k_v[b], rot.tc[b], st.dt[b]
    d_i = st.diam[b, i]
    w_i = rot.spin[b, i] * inv_dt
    old_j = ti.Vector([rot.slot_j[b, i, s] for s in ti.static(range(rot.K))])
    old_t = ti.Vector([rot.slot_t[b, i, s] for s in ti.static(range(rot.K))])
    old_r = ti.Vector.zero(float, rot.K)
    if ti.static(rot.ROLLS):
        old_r = ti.Vector([rot.slot_r[b, i, s] for s in ti.static(range(rot.K))])
    ft = sum_start(src.x(b, i))
    torque = 0.0
    count = 0
    booked = i  # the ledger: contacts with partners up to this one are booked
    for k in range(nl.start[g], nl.start[g + 1]):
        j = nbr[k]
        rij = separation(src.x(b, i), src.x(b, j), st.box[b], law)
        d_j = st.diam[b, j]
        reach = contact_distance(d_i, d_j)
        dist = rij.norm()
        if touching(dist, reach):
            if ti.static(update and law.ledger):
                if j > i:  # the contacts with partners before j that broke, in partner order (the slots')
                    _book_broken_slots(led, b, i, old_j, old_t, old_r, booked, j, tc, rot.K, law)
                    booked = j
            xi_t, xi_r = 0.0, 0.0
            for s in ti.static(range(rot.K)):
                if old_j[s] == j:
                    xi_t, xi_r = old_t[s], old_r[s]
            dr1 = src.r1(b, i) - src.r1(b, j)
            dv = dr1
            if ti.static(law.middle_rate):
                dv = rot.rate[b, i] - rot.rate[b, j]
            fs, tq, _, xi_t, xi_r, slides, lost = tangential_pair_force(rij, dist, dr1, dv, reach, d_i, d_j, w_i,
                                                                     rot.spin[b, j] * inv_dt, xi_t, xi_r, k_r, k_v, tc,
                                                                     dt, inv_dt, law, update)  # fmt: skip
            if ti.static(update and law.sliding_record):
                rot.record_contact(b, slides)
            if ti.static(update and law.ledger):
                if j > i:
                    book_turning(led, b, i, lost, law)
            if ti.static(update):
                if count < rot.K:
                    rot.slot_j[b, i, count] = j
                    rot.slot_t[b, i, count] = xi_t
                    if ti.static(rot.ROLLS):
                        rot.slot_r[b, i, count] = xi_r
                count += 1
            ft += fs
            torque += tq
    if ti.static(update and law.ledger):
        _book_broken_slots(led, b, i, old_j, old_t, old_r, booked, st.N, tc, rot.K, law)
    if ti.static(update):
        for s in range(count, rot.K):
            rot.slot_j[b, i, s] = -1
        # (after the loop: Taichi's SPIR-V code for lavapipe lost every slot write past the second where this
        # atomic sat in the write's else branch, 2026-12-25)
        if count > rot.K:
            ti.atomic_max(rot.overflow[None], g + 1)
    return ft, torque


@ti.func
def _book_broken_slots(led: ti.template(), b, i, old_j, old_t, old_r, after, before, tc, K: ti.template(),
                       law: ti.template()):  # fmt: skip
    """``book_broken`` for each contact of grain i's slots as they were (``old_j``, ``old_t``, ``old_r``, partners
    ascending) whose partner lies between ``after`` and ``before``: a contact of the last step no longer touching."""
    for s in ti.static(range(K)):
        if old_j[s] > after and old_j[s] < before:
            book_broken(led, b, i, old_t[s], old_r[s], tc, law)


@ti.func
def gather_list(st: ti.template(), src: ti.template(), nl: ti.template(), nbr: ti.template(), b, i, inv_dt, rc,
                law: ti.template()):  # fmt: skip
    """Force on grain i of system b from its neighbour list (ascending j: the same sum as gather_all)."""
    g = b * st.N + i
    k_r, k_v, params = st.k_r[b], st.k_v[b], st.pair_params[b]
    f = sum_start(src.x(b, i))
    for k in range(nl.start[g], nl.start[g + 1]):
        f += typed_pair_force(st, src, b, i, nbr[k], inv_dt, rc, k_r, k_v, params, law)
    return add_walls(st, b, f, src.x(b, i), src.r1(b, i), st.diam[b, i], k_r, k_v, inv_dt, law)


@ti.func
def tangential_once(rx0: ti.template(), ry0: ti.template(), rx1: ti.template(), ry1: ti.template(), mx: ti.template(),
                    my: ti.template(), a1: ti.template(), diam: ti.template(), rot: ti.template(), led: ti.template(),
                    b, tc, k_r, k_v, dt, inv_dt, tx: ti.template(),
                    ty: ti.template(), tq: ti.template(), N: ti.template(), L: ti.template(), lane,
                    law: ti.template(), box):  # fmt: skip
    """The tangential terms of every contact of system b from local arrays (x and y apart; ``mx``, ``my`` and ``a1``
    the scaled velocities and angular velocities the tangential law takes: ``rx1``, ``ry1`` and the angles' own, or
    the step's middle, ``scaled_rate``), indexed ``[grain * L + lane]``: L systems side by side, b in ``lane``
    (L = 1: one system).
    Each pair once, from i's copy of its displacements in ``rot``'s dense rows (``engine.rotation.RotationState``),
    j's force and torque pushed as ``tangential_pair_force`` gives j's own evaluation; both copies of the pair's
    displacements rewritten (j's tangential one i's, its rolling one minus i's; zero for a pair apart). Added
    into ``tx``, ``ty`` and ``tq`` (the torques), which the caller zeroes: each grain receives its terms in
    ascending partner order, the sum ``gather_turning`` adds, so the register layout has the fields loop's bits.
    Where the law keeps a ledger each contact's tangential term is booked to i (``led``)."""
    for i in range(N):
        qi = i * L + lane
        di = diam[qi]
        for j in range(i + 1, N):
            qj = j * L + lane
            rij = separation(ti.Vector([rx0[qi], ry0[qi]]), ti.Vector([rx0[qj], ry0[qj]]), box, law)
            reach = contact_distance(di, diam[qj])
            dist = rij.norm()
            if touching(dist, reach):
                dr1 = ti.Vector([rx1[qi] - rx1[qj], ry1[qi] - ry1[qj]])
                dv = ti.Vector([mx[qi] - mx[qj], my[qi] - my[qj]])
                fs, tq_i, tq_j, xi_t, xi_r, slides, lost = tangential_pair_force(rij, dist, dr1, dv, reach, di,
                                                                                 diam[qj], a1[qi] * inv_dt,
                                                                                 a1[qj] * inv_dt,
                                                                                 rot.xi_t[b, i, j], rot.rolled(b, i, j),
                                                                                 k_r, k_v, tc, dt, inv_dt, law,
                                                                                 True)  # fmt: skip
                if ti.static(law.sliding_record):
                    rot.record_contact(b, slides)
                book_turning(led, b, i, lost, law)
                tx[qi] += fs.x
                ty[qi] += fs.y
                tq[qi] += tq_i
                tx[qj] -= fs.x
                ty[qj] -= fs.y
                tq[qj] += tq_j
                rot.keep_pair(b, i, j, xi_t, xi_r)
            else:  # a pair apart keeps nothing (the zeros each grain's gather writes)
                book_broken(led, b, i, rot.xi_t[b, i, j], rot.rolled(b, i, j), tc, law)
                rot.forget_pair(b, i, j)


@ti.func
def pairs_once(rx0, ry0, rx1, ry1, gt, diam, kbb, rc, k_r, k_v, inv_dt, params, ie, je, contact, N: ti.template(),
               law: ti.template(), events: ti.template(), box):  # fmt: skip
    """Every grain's force from local vectors (x and y apart): each pair once, the reaction by Newton's third law.

    Half the work of a gather and the same sums in the same order: grain j receives its terms
    k = 0..j-1 as reactions, then k = j+1..N-1 (the pair force is exactly antisymmetric). With
    ``events``, pair (ie, je) takes the contact state ``contact``; every other pair goes by overlap. ``box``: the
    periods where the law has a periodic axis (``pair.separation``).
    """
    fx = ti.Vector.zero(float, N)
    fy = ti.Vector.zero(float, N)
    for i in range(N):
        ti_ = gt[i]
        di = diam[i]
        for j in range(i + 1, N):
            state = BY_OVERLAP
            if ti.static(events):
                if i == ie and j == je:
                    state = contact
            rij = separation(ti.Vector([rx0[i], ry0[i]]), ti.Vector([rx0[j], ry0[j]]), box, law)
            dr1 = ti.Vector([rx1[i] - rx1[j], ry1[i] - ry1[j]])
            reach = contact_distance(di, diam[j])
            kb = kbb[ti_, gt[j]]
            f = pair_force(rij, rij.norm(), dr1, reach, kb, rc, k_r, k_v, inv_dt, state, params, law)
            fx[i] += f.x
            fy[i] += f.y
            fx[j] -= f.x
            fy[j] -= f.y
    return fx, fy
