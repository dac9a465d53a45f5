"""Tangential contact laws (friction) and the rotation they drive: the contact points' relative velocity, the
tangential force with its stored displacement, and the torque it exerts. "none" (the paper) compiles none of it:
the grains then do not turn.

``linear_history`` is LAMMPS's ``pair_style granular ... tangential linear_history k_t x_gamma mu`` (Debian's
``lmp``, its 2021 release; the Cundall-Strack spring with a Coulomb slider): the stored tangential displacement
grows by the contact points' relative tangential velocity times dt, gives F_t = -k_t xi_t - gamma_t v_t, and is
cut back to the length that gives mu |F_n| where |F_t| exceeds that (F_n the whole normal force, dashpot
included, as LAMMPS's Fncrit for hooke). LAMMPS turns the stored vector into the contact's tangent plane each
step keeping its length (Luding 2008, Eq. 17). In 2-D that plane is the line along t = z x n, so the
displacement is kept as its signed length along t: turned with the contact frame by construction, its length
kept exactly, which is LAMMPS's turn and rescale in exact arithmetic (but for the part out of the plane below
1e-10 of mu |F_n| / k_t, which LAMMPS keeps unturned), with no square root or division. The
torque's lever arm is each grain's radius less half the overlap; the contact points' velocity is taken with the
same lever at the step's middle by default, or as LAMMPS does (``spin_levers``).
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import taichi as ti

NO_TANGENTIAL = "none"


@ti.func
def tangent(n):
    """The contact's tangent t = z x n (n from j to i): the direction along which a 2-D contact's tangential
    displacement, force and velocities are signed lengths. j's tangent is minus i's."""
    return ti.Vector([-n.y, n.x])


@ti.func
def contact_point_velocity(vij, t, spin):
    """The tangential velocity of i's contact point relative to j's along ``t`` (``tangent``): ``vij = v_i -
    v_j``, ``spin = R_i omega_i + R_j omega_j`` (omega counter-clockwise). The same from j's side (vij and t
    both change sign): a contact's tangential quantities are symmetric in i, j as signed lengths along each
    grain's own tangent, and their vectors exactly antisymmetric."""
    # (in this order: lavapipe reassociated vij.dot(t) - spin into it, one ulp from the CPU in 25 % of contacts,
    # measured 2026-12-25; written so, both backends compute the same sum)
    return (vij.x * t.x - spin) + vij.y * t.y


@ti.func
def spin_levers(d_i, d_j, xi, variant: ti.template()):
    """Each grain's lever arm in the contact points' spin velocity, R_i omega_i + R_j omega_j with R each lever
    (``model.friction_variant``). "conserving": the contact point's distance from each centre, d / 2 - xi / 2,
    the torque's own lever arm, so that the torques' power is the tangential force's; and the velocity taken at
    the middle of the step (the caller: the tangent and overlap at x_i - x_j - (v_i - v_j) dt / 2, to second order
    in dt), where Verlet's
    half-step velocity belongs, so that the displacement grows by the midpoint rule. A sticking, undamped
    contact then conserves energy to Verlet's second order in dt. "lammps": the radius d / 2 and the step's end,
    as LAMMPS's 2021 ``pair granular`` (its torque still at d / 2 - xi / 2: the energy then drifts by O(xi / d)
    while a contact sticks, whatever dt)."""
    lever_i, lever_j = 0.5 * d_i, 0.5 * d_j
    if ti.static(variant == "conserving"):
        lever_i, lever_j = 0.5 * d_i - 0.5 * xi, 0.5 * d_j - 0.5 * xi
    else:
        ti.static_assert(variant == "lammps", "friction_variant: 'conserving' or 'lammps'")
    return lever_i, lever_j


@ti.func
def stored_slider(xi, rate, k, gamma, limit, dt, update: ti.template(), selects: ti.template()):
    """A spring-dashpot-slider on a stored displacement ``xi`` along the contact's tangent (a signed length, as
    ``rate``), as LAMMPS writes both its ``linear_history`` and its ``rolling sds``: grown by ``rate`` dt,
    F = -k xi - gamma rate, and cut back to the length giving ``limit`` where |F| exceeds it. Returns the force
    (along the tangent), the displacement after, and the energy the step dissipated: the dashpot's
    gamma rate^2 dt (the cut leaves the dashpot's term whole and shortens the spring) and, where the force is
    cut, the work it did against the rate less what the spring gained, -F rate dt - k (xi_after^2 -
    xi_before^2) / 2 (the dashpot's and the slider's together: at the limit the cut takes their sum).
    ``update`` (compile-time): the step's one evaluation, which grows the displacement; otherwise it is read as
    stored (LAMMPS's set-up evaluation: a force for a diagnostic or the integrator's start; its dissipation means
    nothing). ``selects`` (compile-time): each choice computes both sides and keeps the taken one, with the
    branch's bits, so that a loop over SIMD lanes packs it (``engine.lanes``); else branches, which one contact at
    a time runs faster. A displacement of zero whose dashpot alone passes the limit gives no force (as LAMMPS).
    The displacement after is never -0 where the one before is not (a cut one is 0 - ...): a loop that stores
    minus it for the pair's other grain (0 - xi) then stores the bytes that grain's own evaluation gives."""
    before = xi
    if ti.static(update):
        xi = xi + rate * dt
    f = -k * xi - gamma * rate
    slides = ti.abs(f) > limit
    cut = ti.select(f > 0.0, limit, -limit)  # the force at the limit: exact, no division
    if ti.static(selects):
        moved = xi != 0.0
        xi = ti.select(slides & moved, 0.0 - (cut + gamma * rate) / k, xi)
        f = ti.select(slides, ti.select(moved, cut, 0.0), f)
    elif slides:
        if xi != 0.0:
            xi = 0.0 - (cut + gamma * rate) / k
            f = cut
        else:
            f = 0.0
    # Dissipated: while the contact sticks, the dashpot's work (the spring keeps the rest, to the integrator's
    # order); where the force is cut, all the work it did against the rate that the spring did not gain.
    lost = ti.select(slides, -f * rate * dt - 0.5 * k * (xi * xi - before * before), gamma * rate * rate * dt)
    return f, xi, lost


# How close to its Coulomb limit a tangential force counts as at it, in machine epsilons of the reals: the slider
# sets a cut force to the limit exactly; a force within this margin below it, which the slider did not cut,
# counts as sliding too (the record's "slid throughout" does not hinge on the last ulps).
AT_LIMIT_EPS = 64


@ti.func
def at_limit(f, limit):
    """Whether the slider's force ``f`` (a signed length) is at its limit: the contact slides (with mu = 0 it
    always does)."""
    return ti.abs(f) >= limit * (1.0 - ti.static(AT_LIMIT_EPS * _epsilon()))


def _epsilon() -> float:
    """The machine epsilon of the reals the kernels compile with (taigran.backend's precision)."""
    return float(np.finfo(np.float32 if ti.lang.impl.get_runtime().default_fp == ti.f32 else np.float64).eps)


@ti.func
def rolling_velocity(r_eff, w_rel):
    """The relative rolling velocity R* (omega_i - omega_j) along the tangent (Wang et al. 2015, Eq. 31, as
    LAMMPS's z x n form): minus itself from j's side (the relative spin changes sign, the tangent too, so the
    vector is the same from both)."""
    return r_eff * w_rel


@ti.func
def rolling_torque(fr, r_eff):
    """The rolling resistance's torque on i, R* n x F_r with F_r = fr t (n x t = z): R* fr (j gets minus it)."""
    return r_eff * fr


@ti.func
def linear_history_energy(xi_t, k_t):
    """The energy stored in the tangential spring: k_t xi_t^2 / 2."""
    return 0.5 * k_t * xi_t * xi_t


@ti.func
def rolling_energy(xi_r, k_roll):
    """The energy stored in the rolling spring: k_roll xi_r^2 / 2."""
    return 0.5 * k_roll * xi_r * xi_r


@ti.func
def contact_torque(fs, radius, xi):
    """The torque (z, counter-clockwise) of the tangential force ``fs`` (a signed length along i's tangent, the
    force fs t) on a grain of ``radius`` whose contact point is ``radius - xi / 2`` from its centre along -n:
    (-n (radius - xi / 2)) x fs t = -(radius - xi / 2) fs. The same for either grain of the pair (both signed
    lengths the same from either side)."""
    return -(radius - 0.5 * xi) * fs


@dataclass(frozen=True)
class TangentialLaw:
    """A tangential law: ``force(xi_t, vt, k_t, gamma_t, limit, dt, update, selects)`` (the force, the
    displacement after, the energy the step dissipated: signed lengths along the contact's tangent) and
    ``energy(xi_t, k_t)``, the energy its stored displacement holds; the model fields it may take (``fields``;
    model.py checks them); its stiffness as the time step sees it (``stiffness(model)``, a spring of the normal
    law's form between the two grains' contact points)."""

    name: str
    force: object
    energy: object
    summary: str
    fields: tuple[str, ...] = ()
    stiffness: Callable[[object], float] = lambda model: 0.0


TANGENTIAL_LAWS = {
    "linear_history": TangentialLaw(
        "linear_history",
        stored_slider,  # with rate = the contact points' tangential velocity, limit = mu |F_n|
        linear_history_energy,
        "a tangential spring k_t and dashpot gamma_t with a Coulomb limit mu |F_n| (LAMMPS linear_history)",
        fields=("k_t", "gamma_t", "mu", "inertia", "friction_variant"),
        stiffness=lambda model: model.k_t,
    ),
}

NO_ROLLING = "none"


@dataclass(frozen=True)
class RollingLaw:
    """A rolling resistance law: ``force(xi_r, rate, k, gamma, limit, dt, update, selects)`` on the rolling
    displacement (as ``stored_slider``) and ``energy(xi_r, k)``."""

    name: str
    force: object
    energy: object
    summary: str


ROLLING_LAWS = {
    "sds": RollingLaw(
        "sds",
        stored_slider,
        rolling_energy,
        "a spring k_roll, dashpot gamma_roll and slider mu_roll |F_n| on the rolling displacement (LAMMPS rolling sds)",
    ),  # fmt: skip
}
ROLLING_FIELDS = ("k_roll", "gamma_roll", "mu_roll")


def turning_spring(k_t: float, inertia_factor: float) -> float:
    """The normal spring (on two grains' m / 2) that a contact-point spring k_t on two turning grains of mass m
    oscillates like: their tangential effective mass is 1 / (2 / m + 2 (d/2)^2 / I), so 3 k_t for discs
    (``inertia_factor`` f = I / (m d^2) = 1/8), 3.5 k_t for spheres."""
    return k_t * (1.0 + 1.0 / (4.0 * inertia_factor))


def rolling_spring(k_roll: float, inertia_factor: float) -> float:
    """The same for the rolling spring k_roll R*^2 on the two spins: omega^2 = k_roll / (8 f m), a normal spring of
    k_roll / (16 f) (k_roll / 2 for discs)."""
    return k_roll / (16.0 * inertia_factor)


@ti.func
def rotational_energy(inertia, w):
    """A turning grain's kinetic energy, I omega^2 / 2."""
    return 0.5 * inertia * w * w


# The moment of inertia per m d^2 of each shape ``model.inertia`` names: a disc (a 2-D grain), a sphere (LAMMPS's
# default for granular runs, also in 2-D).
INERTIA = {"disc": 1.0 / 8.0, "sphere": 1.0 / 10.0}
DEFAULT_INERTIA = "disc"
# How the contact's spin velocity and torque are taken (``spin_levers``): taigran's energy-conserving form, or LAMMPS's.
FRICTION_VARIANTS = {
    "conserving": "the spin velocity's and the torque's lever both at the contact point, the contact points' velocity "
    "at the step's middle: energy conserved to second order while a contact sticks",
    "lammps": "LAMMPS 2021 pair granular: the velocity at the step's end, its spin at the radius d / 2, the torque "
    "at d / 2 - xi / 2",
}
DEFAULT_FRICTION_VARIANT = "conserving"


def rigid_oblique_rebound(psi_in: float, inertia_factor: float) -> float:
    """Two equal rigid discs (or spheres) in an oblique impact with Coulomb friction (Chung & Ooi 2011, tests 6-7;
    Maw, Barber & Fawcett 1976): the contact points' relative tangential velocity after, from the one before,
    both over mu (1 + e_n) v_n (``psi_in``, ``psi_out``). A tangential impulse J changes that velocity by
    J (1 + 1 / kappa) / m_eff, kappa = I / (m R^2) (= 4 x ``Model.inertia_factor``: 1/2 a disc, 2/5 a sphere),
    and mu J_n = mu (1 + e_n) v_n m_eff at most: the contact slides throughout where psi_in > 1 + 1 / kappa and
    leaves with psi_in - (1 + 1 / kappa); below that it ends rolling, psi_out = 0, where the rigid theory stops
    (a compliant contact's tangential spring turns the velocity back, psi_out < 0: Maw et al.)."""
    limit = 1.0 + 1.0 / (4.0 * inertia_factor)
    return psi_in - limit if psi_in > limit else 0.0


def rigid_oblique_spin(psi_in: float, inertia_factor: float) -> float:
    """Each disc's angular velocity after, times R over mu (1 + e_n) v_n, in the same impact: the tangential
    impulse over mu J_n (1 sliding, psi_in / (1 + 1 / kappa) rolling) times m_eff R^2 / I = 1 / (2 kappa)."""
    kappa = 4.0 * inertia_factor
    return min(1.0, psi_in / (1.0 + 1.0 / kappa)) / (2.0 * kappa)
