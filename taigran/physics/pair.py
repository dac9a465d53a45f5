"""The one pair law, on plain vectors: contact (spring-dashpot), binding (k_ij b_i b_j / r^2), energies.

Every loop layout (systems in parallel with fields or in registers, grains in parallel over a
neighbour list), FIRE and the observers' force network call :func:`pair_force`; a ``ti.func``
is inlined where it is called, so sharing it costs nothing and keeps every layout's bits equal.
A new force term goes here (and its parameter into :mod:`taigran.model`).

Arguments are per pair: ``rij = x_i - x_j``, ``dr1 = r1_i - r1_j`` (the scaled velocity
difference, (v_i - v_j) dt), ``reach = (D_i + D_j) / 2``, ``kbb = k_ij b_i b_j`` of the pair's
types, ``rc`` the binding cutoff distance (inf: every pair binds; the force is cut there and
the potential shifted by its value at rc, ``binding_energy(rc, kbb)``).
"""

import taichi as ti

# Parameters per system of the extension terms below (Model.pair_params): packed beside k_r and k_v.
N_PAIR_PARAMS = 4

# The contact state a pair is given: by its overlap (the rule), or forced out of / into contact
# whatever the overlap (the two sides of a contact switch, for the event-aware step).
BY_OVERLAP, FORCED_OUT, FORCED_IN = -1, 0, 1


@ti.func
def engaged_contact_force(rij, vij, dist, reach, k_r, k_v, dashpot: ti.template()):
    """The spring-dashpot force on i from j of a contact taken as engaged, whatever the overlap (Eqs. 1-2).

    ``vij = v_i - v_j``. The dashpot opposes the normal relative velocity (MODEL.md, open choice 7).
    """
    n = rij / dist
    mag = k_r * (reach - dist)
    if ti.static(dashpot):
        mag -= k_v * vij.dot(n)  # k_v dxi/dt with dxi/dt = -(v_i - v_j).n
    return mag * n


@ti.func
def contact_force(rij, vij, dist, reach, k_r, k_v, dashpot: ti.template()):
    """Linear spring-dashpot on i from j while the grains overlap, zero otherwise."""
    f = ti.zero(rij)
    if reach - dist > 0:
        f = engaged_contact_force(rij, vij, dist, reach, k_r, k_v, dashpot)
    return f


@ti.func
def contact_energy(dist, reach, k_r):
    xi = ti.max(reach - dist, 0.0)
    return 0.5 * k_r * xi * xi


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
def pair_force(rij, dist, dr1, reach, kbb, rc, k_r, k_v, inv_dt, contact, params, binding: ti.template(),
               dashpot: ti.template()):  # fmt: skip
    """Force on grain i from grain j: contact while they overlap (or as ``contact`` forces it), binding within rc.

    ``dist`` is ``rij.norm()``, taken once by the caller (which may need it to decide what to load).
    ``binding`` / ``dashpot`` (compile-time) drop the terms no system of a batch has. The force is
    exactly antisymmetric in floating point (rji = -rij gives -f), which lets a loop visit each
    pair once and apply the reaction without changing a bit.
    """
    f = ti.zero(rij)
    if contact == BY_OVERLAP:
        if dist < reach:
            f += contact_force(rij, dr1 * inv_dt, dist, reach, k_r, k_v, dashpot)
    elif contact == FORCED_IN:  # at the switch itself the overlap is ~0: the spring is ~0, the dashpot is not
        f += engaged_contact_force(rij, dr1 * inv_dt, dist, reach, k_r, k_v, dashpot)
    if ti.static(binding):
        if kbb != 0 and dist < rc:
            f += binding_force(rij, dist, kbb)
    for term in ti.static(EXTRA_TERMS):
        f += term[0](rij, dr1 * inv_dt, dist, reach, params)
    return f


@ti.func
def add_pair_energy(total, dist, reach, kbb, rc, k_r, params, binding: ti.template()):
    """``total`` plus one pair's potential energy: the contact spring, then the binding shifted to zero
    at rc (so that the cut force conserves it; unchanged without a cutoff). Added term by term, in
    that order, so that every layout's sum has the same bits."""
    total += contact_energy(dist, reach, k_r)
    if ti.static(binding):
        if kbb != 0 and dist < rc:
            total += binding_energy(dist, kbb) - binding_energy(rc, kbb)
    for term in ti.static(EXTRA_TERMS):
        total += term[1](dist, reach, params)
    return total


@ti.func
def relative_overlap(dist, reach):
    """Overlap relative to the contact distance (negative while apart): the runaway-overlap guard's measure."""
    return (reach - dist) / reach
