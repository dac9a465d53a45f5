"""Normal elastic laws: the force magnitude pushing a contact apart, and its stored energy, as functions of the
overlap ``xi = reach - dist`` (> 0 in contact) and the law's stiffness ``k`` (the State's ``k_r``).

Beside its two ``ti.func`` a law declares, for the host: the stiffness ``k`` it takes from the scene's model
fields, its tangent stiffness dF/dxi (the time step's scale) and the overlap, in units of D, at which the time
step reads it, and the head-on collision where a closed form exists.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import taichi as ti


@dataclass(frozen=True)
class CollisionAnalytic:
    """A head-on collision of two grains, from a closed form: the undamped angular frequency ``omega0``, the
    damping rate ``gamma`` and damped frequency ``omega`` (the linear spring-dashpot; NaN for other laws), the
    contact time and the coefficient of restitution."""

    omega0: float
    gamma: float
    omega: float
    contact_time: float
    restitution: float


def linear_collision(k_r: float, k_v: float, m1: float, m2: float) -> CollisionAnalytic:
    """The linear spring-dashpot: e = exp(-gamma pi / omega), contact time pi / omega (MODEL.md)."""
    m_eff = m1 * m2 / (m1 + m2)
    omega0 = math.sqrt(k_r / m_eff)
    gamma = k_v / (2.0 * m_eff)
    if gamma >= omega0:
        return CollisionAnalytic(omega0, gamma, 0.0, math.inf, 0.0)
    omega = math.sqrt(omega0**2 - gamma**2)
    t_c = math.pi / omega
    return CollisionAnalytic(omega0, gamma, omega, t_c, math.exp(-gamma * t_c))


@ti.func
def linear_force(xi, k):
    """The paper's linear spring (Eq. 1): k_r xi."""
    return k * xi


@ti.func
def linear_energy(xi, k):
    return 0.5 * k * xi * xi


def _linear_head_on(k: float, damping: str, c: float, m_eff: float, speed: float) -> CollisionAnalytic | None:
    if damping == "constant" or c == 0.0:  # the closed form is the constant dashpot's (c = 0: none)
        return linear_collision(k, c, 2.0 * m_eff, 2.0 * m_eff)
    return None


@ti.func
def hertz_force(xi, k):
    """Hertz: k xi^(3/2), with k = (4/3) E* sqrt(R*) (``hertz_stiffness``); the root of the overlap clamped at
    0, so that a pair at the contact distance (xi ~ -1e-17) gives exactly 0, not NaN."""
    return k * xi * ti.sqrt(ti.max(xi, 0.0))


@ti.func
def hertz_energy(xi, k):
    return 0.4 * k * xi * xi * ti.sqrt(ti.max(xi, 0.0))


# The Hertz contact time over xi_max / v: 2 * integral_0^1 (1 - x^(5/2))^(-1/2) dx = (4/5) B(2/5, 1/2).
HERTZ_CONTACT_FACTOR = 0.8 * math.gamma(0.4) * math.sqrt(math.pi) / math.gamma(0.9)


def hertz_stiffness(model) -> float:
    """k = (4/3) E* sqrt(R*) for two equal grains of the model's diameter D: R* = D / 4 and
    E* = E / (2 (1 - nu^2)) (LAMMPS ``hertz/material``); ``k_r`` itself where ``youngs_modulus`` is unset."""
    if model.youngs_modulus is None:
        return model.k_r
    e_star = model.youngs_modulus / (2.0 * (1.0 - model.poisson_ratio**2))
    return 4.0 / 3.0 * e_star * math.sqrt(model.diameter / 4.0)


def _hertz_head_on(k: float, damping: str, c: float, m_eff: float, speed: float) -> CollisionAnalytic | None:
    """Undamped: e = 1, contact time 2.9433 xi_max / v with xi_max = (5 m_eff v^2 / (4 k))^(2/5)."""
    if c != 0.0:
        return None
    xi_max = (5.0 * m_eff * speed**2 / (4.0 * k)) ** 0.4
    return CollisionAnalytic(math.nan, 0.0, math.nan, HERTZ_CONTACT_FACTOR * xi_max / speed, 1.0)


@dataclass(frozen=True)
class NormalLaw:
    """A normal elastic law: ``force(xi, k)`` and ``energy(xi, k)``, exactly zero at xi = 0 (the contact's range
    is the contact distance), and what the host needs to know of it:

    - ``stiffness(model)``: the ``k`` the kernels get (default: ``model.k_r``);
    - ``tangent(xi, k)``: dF/dxi, the stiffness a time step must resolve (default: ``k``, a linear spring);
    - ``reference_overlap``: the overlap, in units of D, at which the time step reads ``tangent``;
    - ``overlap_at(force, k)``: the overlap at which the law pushes with ``force`` (default: force / k);
    - ``head_on(k, damping, c, m_eff, speed)``: the collision of two grains at that approach speed, or None
      where no closed form is known;
    - ``fields``: the model fields the law reads beside ``k_r`` (refused with any other law).
    """

    name: str
    force: object
    energy: object
    summary: str
    stiffness: Callable[[object], float] = lambda model: model.k_r
    tangent: Callable[[float, float], float] = lambda xi, k: k
    reference_overlap: float = 0.0
    overlap_at: Callable[[float, float], float] = lambda force, k: force / k
    head_on: Callable[..., CollisionAnalytic | None] = lambda k, damping, c, m_eff, speed: None
    fields: tuple[str, ...] = ()


NORMAL_LAWS = {
    "linear": NormalLaw(
        "linear", linear_force, linear_energy, "the paper's linear spring, F = k_r xi (Eq. 1)", head_on=_linear_head_on
    ),
    "hertz": NormalLaw(
        "hertz",
        hertz_force,
        hertz_energy,
        "Hertz, F = (4/3) E* sqrt(R*) xi^(3/2) from youngs_modulus and poisson_ratio, or F = k_r xi^(3/2)",
        stiffness=hertz_stiffness,
        tangent=lambda xi, k: 1.5 * k * math.sqrt(xi),
        reference_overlap=0.1,  # Hertz's small-strain theory holds to about a tenth of D: its stiffest
        overlap_at=lambda force, k: (force / k) ** (2.0 / 3.0),
        head_on=_hertz_head_on,
        fields=("youngs_modulus", "poisson_ratio"),
    ),
}
