"""The one pair law, on plain vectors: contact (the normal law and its damping, composed in
:mod:`taigran.physics.law`), binding (k_ij b_i b_j / r^2), energies.

Every loop layout (systems in parallel with fields or in registers, grains in parallel over a
neighbour list), FIRE and the observers' force network call :func:`pair_force`; a ``ti.func``
is inlined where it is called, so sharing it costs nothing and keeps every layout's bits equal.
A new force term goes here (and its parameter into :mod:`taigran.model`).

Arguments are per pair: ``rij = x_i - x_j``, ``dr1 = r1_i - r1_j`` (the scaled velocity
difference, (v_i - v_j) dt), ``reach = (D_i + D_j) / 2``, ``kbb = k_ij b_i b_j`` of the pair's
types, ``rc`` the binding cutoff distance (inf: every pair binds; the force is cut there and
the potential shifted by its value at rc, ``binding_energy(rc, kbb)``).
"""

import numpy as np
import taichi as ti

from .contact.tangential import (
    NO_ROLLING,
    ROLLING_LAWS,
    at_limit,
    contact_point_velocity,
    contact_torque,
    rolling_torque,
    rolling_velocity,
    spin_levers,
    tangent,
)
from .law import damping_force, normal_energy, normal_force, tangential_energy, tangential_force

# Parameters per system of the extension terms below (Model.pair_params): packed beside k_r and k_v.
N_PAIR_PARAMS = 4

# The contact state a pair is given: by its overlap (the rule), or forced out of / into contact
# whatever the overlap (the two sides of a contact switch, for the event-aware step).
BY_OVERLAP, FORCED_OUT, FORCED_IN = -1, 0, 1


# The ranges of the laws, written once: every loop (and the NumPy outputs: the force network's contact or
# binding label, the renderer's near pairs) asks these instead of comparing distances itself. ``ti.pyfunc``:
# the same function inlined in a kernel and called on NumPy arrays in Python.
@ti.pyfunc
def contact_distance(d_i, d_j):
    """The centre distance at which two grains of diameters d_i and d_j touch (their ``reach``)."""
    return 0.5 * (d_i + d_j)


@ti.pyfunc
def touching(dist, reach):
    """Whether a pair is in contact: the contact force is exactly zero at and beyond ``reach``."""
    return dist < reach


@ti.pyfunc
def binds(kbb, dist, rc):
    """Whether a pair binds: its types bind (kbb != 0) and it is inside the cutoff rc."""
    return (kbb != 0) & (dist < rc)


@ti.func
def separation(x_i, x_j, box, law: ti.template()):
    """``x_i - x_j`` by the minimum image along each periodic axis of the batch (``law.periodic``) of a box of periods
    ``box`` (a 4-vector: the periods, then their inverses, the State's ``box``): the nearest of j's images. The
    inverses spare a division a pair (1.3x the open register loop's step, against 1.5x dividing; RESULTS 25).
    Exactly antisymmetric (``ti.round`` rounds half away from zero), so a loop that takes each pair once keeps its
    bits; and as the period is more than twice the laws' range (engine.box), a pair in range is never a tie between
    two images. Every loop takes a pair's separation here."""
    rij = x_i - x_j
    for a in ti.static(range(2)):
        if ti.static(law.periodic[a]):
            rij[a] -= box[a] * ti.round(rij[a] * box[2 + a])
    return rij


def minimum_image(rij: np.ndarray, box) -> np.ndarray:
    """``separation``'s rule on NumPy separations (..., 2) for the host's outputs (the force network's contact flags):
    ``box`` per axis, None where open."""
    rij = np.array(rij, dtype=float, copy=True)
    for a, period in enumerate(box or (None, None)):
        if period is not None:
            q = rij[..., a] * (1.0 / period)
            whole = np.trunc(q)  # rounded half away from zero, as ti.round
            whole += np.sign(q) * (np.abs(q - whole) >= 0.5)
            rij[..., a] -= period * whole
    return rij


def pair_range(rc, d_max):
    """The centre distance beyond which the contact and binding forces of grains of at most diameter ``d_max``
    are exactly zero (NumPy: per system): the larger of their contact distance and the binding cutoff rc."""
    return np.maximum(rc, contact_distance(d_max, d_max))


@ti.func
def reads_velocity(dist, reach):
    """Whether the pair force depends on the velocities: the dashpot acts in contact only; an extension term
    may read them at any distance. A loop loads a partner's velocity only where this holds."""
    out = True
    if ti.static(len(EXTRA_TERMS) == 0):
        out = touching(dist, reach)
    return out


@ti.func
def engaged_contact_force(rij, vij, dist, reach, k_r, k_v, law: ti.template()):
    """The contact force on i from j of a contact taken as engaged, whatever the overlap: the law's normal
    elastic term (stiffness k_r) and its damping (coefficient k_v) along n = rij / |rij| (Eqs. 1-2 for the
    paper's law). ``vij = v_i - v_j``; the overlap grows at dxi/dt = -(v_i - v_j).n (MODEL.md, open choice 7).
    """
    n, mag = normal_contact(rij, vij, dist, reach, k_r, k_v, law)
    return mag * n


@ti.func
def normal_contact(rij, vij, dist, reach, k_r, k_v, law: ti.template()):
    """The contact's normal n = rij / |rij| and the magnitude of its normal force on i along n (the elastic term
    and its damping; negative where the dashpot pulls): ``engaged_contact_force`` and the friction's limit."""
    n = rij / dist
    return n, normal_magnitude(overlap(dist, reach), -vij.dot(n), k_r, k_v, law)


@ti.func
def normal_magnitude(xi, xi_dot, k_r, k_v, law: ti.template()):
    """The normal force's magnitude at overlap ``xi`` growing at ``xi_dot``: the law's elastic term and its
    damping (negative where the dashpot pulls). A pair's contact (``normal_contact``) and a wall's
    (``physics.wall``) both take it."""
    mag = normal_force(xi, k_r, law)
    if ti.static(law.damped):
        mag += damping_force(xi, xi_dot, k_v, law)
    return mag


@ti.func
def contact_force(rij, vij, dist, reach, k_r, k_v, law: ti.template()):
    """The contact force on i from j while the grains overlap, zero otherwise."""
    f = ti.zero(rij)
    if touching(dist, reach):
        f = engaged_contact_force(rij, vij, dist, reach, k_r, k_v, law)
    return f


@ti.func
def contact_energy(dist, reach, k_r, law: ti.template()):
    """The energy stored in a contact by the law's normal elastic term (zero while apart)."""
    return normal_energy(ti.max(overlap(dist, reach), 0.0), k_r, law)


@ti.func
def binding_force(rij, dist, kbb):
    """Selective binding on i from j, magnitude kbb / r^2, attracting i towards j (Eqs. 3, 7)."""
    return -kbb / (dist * dist * dist) * rij


@ti.func
def binding_energy(dist, kbb):
    return -kbb / dist


# Extension terms: pairs (force, energy) of ti.funcs, each force(rij, vij, dist, reach, params) -> the
# force on i from j, energy(dist, reach, params) -> its pair potential; ``vij = v_i - v_j`` and
# ``params`` the system's ``Model.pair_params()`` (N_PAIR_PARAMS numbers). A force must be
# antisymmetric (the force on j from i is minus it): Newton's third law and the register layout's
# each-pair-once sum assume it. Empty in the paper's model, so nothing is compiled for it. A new
# term is written here and listed in this tuple, its parameters come from Model.pair_params:
# those two files are all it touches (docs/ARCHITECTURE.md; tests/test_extension.py does it).
EXTRA_TERMS: tuple = ()


@ti.func
def pair_force(rij, dist, dr1, reach, kbb, rc, k_r, k_v, inv_dt, contact, params, law: ti.template()):  # fmt: skip
    """Force on grain i from grain j: contact while they overlap (or as ``contact`` forces it), binding within rc.

    ``dist`` is ``rij.norm()``, taken once by the caller (which may need it to decide what to load).
    ``law`` (compile-time, :class:`taigran.physics.law.PairLaw`) names the normal and damping laws and
    drops the terms no system of a batch has (no dashpot where every k_v is 0, no binding where every k is
    0). The force is exactly antisymmetric in floating point (rji = -rij gives -f), which lets a loop
    visit each pair once and apply the reaction without changing a bit.
    """
    f = ti.zero(rij)
    if contact == BY_OVERLAP:
        if touching(dist, reach):
            f += contact_force(rij, dr1 * inv_dt, dist, reach, k_r, k_v, law)
    elif contact == FORCED_IN:  # at the switch itself the overlap is ~0: the spring is ~0, the dashpot is not
        f += engaged_contact_force(rij, dr1 * inv_dt, dist, reach, k_r, k_v, law)
    if ti.static(law.binding):
        if binds(kbb, dist, rc):
            f += binding_force(rij, dist, kbb)
    for term in ti.static(EXTRA_TERMS):
        f += term[0](rij, dr1 * inv_dt, dist, reach, params)
    return f


@ti.func
def tangential_pair_force(rij, dist, dr1, dv, reach, d_i, d_j, w_i, w_j, xi_t, xi_r, k_r, k_v, tc, dt, inv_dt,
                          law: ti.template(), update: ti.template()):  # fmt: skip
    """What the tangential law (``law.tangential``) and the rolling resistance (``law.rolling``) add to a contact
    that ``pair_force`` has pushed along its normal: the tangential force on i from j, the torques on i and on j
    (j's to the bit what j's own evaluation gives: a loop that takes each pair once pushes it), the pair's
    tangential and rolling displacements after this evaluation as i sees them, whether the contact slides (its
    tangential force at the Coulomb limit, ``contact.tangential.at_limit``), and the energy the step's evaluation
    dissipated in the tangential and rolling dashpots and sliders (the laws' own account: the energy ledger's
    tangential term, ``engine.ledger``; read only there). For touching pairs only (the caller
    asks ``touching``); a pair apart has none of them, and a contact that breaks forgets its displacements.

    ``dr1`` is the scaled velocity difference the normal force (and so the Coulomb limit) sees, ``dv`` the one the
    tangential and rolling rates take (``dr1`` itself, or where ``law.middle_rate`` the step's middle:
    ``integrators.gear5.middle_rate``, as ``w_i``, ``w_j`` then are).
    ``d_i``, ``d_j`` are the diameters, ``w_i``, ``w_j`` the angular velocities, ``xi_t``, ``xi_r`` the pair's
    stored displacements as i sees them (signed lengths along i's tangent, ``contact.tangential.tangent``), ``tc``
    the laws' constants (k_t, gamma_t, mu, k_roll, gamma_roll, mu_roll); the normal force, dashpot included, sets
    the Coulomb limits mu |F_n| and mu_roll |F_n| (LAMMPS's Fncrit for hooke). The contact points' velocity takes
    each grain's lever arm, and its place in the step, by ``law.friction_variant`` (``contact.tangential.spin_levers``).
    Exactly antisymmetric like ``pair_force``: j's tangent is minus i's, so j's tangential displacement (a signed
    length) is i's, its force vector minus i's, its torque the same with its own lever arm; j's rolling
    displacement is minus i's, its torque opposite. A gather that stores each grain's own copies keeps every
    pair's two consistent.
    ``update`` (compile-time): the step's evaluation, which grows the displacements.
    """
    vij = dr1 * inv_dt
    n, mag = normal_contact(rij, vij, dist, reach, k_r, k_v, law)
    xi = overlap(dist, reach)
    t = tangent(n)
    xi_v, turn = xi, 1.0  # where the contact points' velocity is taken (spin_levers): the step's end,
    if ti.static(law.friction_variant == "conserving"):  # or its middle, where Verlet's velocity belongs:
        # at x_i - x_j - dv / 2, whose length is dist - along / 2 to second order in dt; the velocity along its
        # tangent is (dv . t) dist / |rij - dv / 2| exactly (t itself turns at first order): no square root, one
        # division
        along = dv.dot(n)
        xi_v = xi + 0.5 * along
        turn = 1.0 + 0.5 * along / dist
    lever_i, lever_j = spin_levers(d_i, d_j, xi_v, law.friction_variant)
    vt = contact_point_velocity(dv * (inv_dt * turn), t, lever_i * w_i + lever_j * w_j)
    limit = tc[2] * ti.abs(mag)
    ft, after_t, lost = tangential_force(xi_t, vt, tc[0], tc[1], limit, dt, update, law)
    torque = contact_torque(ft, 0.5 * d_i, xi)
    torque_j = contact_torque(ft, 0.5 * d_j, xi)  # j's own evaluation: the same signed force, its own lever
    after_r = 0.0
    if ti.static(law.rolling != NO_ROLLING):
        r_eff = 0.25 * d_i * d_j / (0.5 * (d_i + d_j))
        fr, after_r, lost_r = ti.static(ROLLING_LAWS[law.rolling].force)(
            xi_r, rolling_velocity(r_eff, w_i - w_j), tc[3], tc[4], tc[5] * ti.abs(mag), dt, update, law.selects
        )
        lost += lost_r
        rolled = rolling_torque(fr, r_eff)
        torque += rolled
        torque_j -= rolled
    return ft * t, torque, torque_j, after_t, after_r, at_limit(ft, limit), lost


@ti.func
def dashpot_power(rij, dist, dr1, reach, k_v, inv_dt, law: ti.template()):
    """The power a touching pair's normal damping takes from the grains' motion, F_d dxi/dt (zero without
    damping): ``normal_contact``'s dashpot term times the rate of overlap, the energy ledger's normal term
    (``engine.ledger``). For touching pairs only, as ``tangential_pair_force``."""
    p = 0.0
    if ti.static(law.damped):
        xi_dot = -(dr1 * inv_dt).dot(rij / dist)
        p = damping_force(overlap(dist, reach), xi_dot, k_v, law) * xi_dot
    return p


@ti.func
def add_turning_energy(total, xi_t, xi_r, tc, law: ti.template()):
    """``total`` plus the energy the tangential law and the rolling spring store in one contact's displacements
    (``tc`` the laws' constants, as ``tangential_pair_force`` takes them)."""
    total += tangential_energy(xi_t, tc[0], law)
    if ti.static(law.rolling != NO_ROLLING):
        total += ti.static(ROLLING_LAWS[law.rolling].energy)(xi_r, tc[3])
    return total


@ti.func
def add_pair_energy(total, dist, reach, kbb, rc, k_r, params, law: ti.template()):
    """``total`` plus one pair's potential energy: the contact spring, then the binding shifted to zero
    at rc (so that the cut force conserves it; unchanged without a cutoff). Added term by term, in
    that order, so that every layout's sum has the same bits."""
    total += contact_energy(dist, reach, k_r, law)
    if ti.static(law.binding):
        if binds(kbb, dist, rc):
            total += binding_energy(dist, kbb) - binding_energy(rc, kbb)
    for term in ti.static(EXTRA_TERMS):
        total += term[1](dist, reach, params)
    return total


@ti.pyfunc
def overlap(dist, reach):
    """How far a pair's centres are inside its contact distance (negative while apart)."""
    return reach - dist


@ti.func
def relative_overlap(dist, reach):
    """Overlap relative to the contact distance (negative while apart): the runaway-overlap guard's measure."""
    return overlap(dist, reach) / reach
