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
    if damping in ("constant", "none") or c == 0.0:
        return linear_collision(k, c if damping == "constant" else 0.0, 2.0 * m_eff, 2.0 * m_eff)
    return None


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
}
