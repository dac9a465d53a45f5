"""Normal damping laws: the force magnitude opposing the normal approach, as a function of the overlap ``xi``,
the rate of overlap ``xi_dot = -(v_i - v_j) . n`` and the law's coefficient ``c`` (the State's ``k_v``).
"none" compiles no damping term at all."""

import math
from collections.abc import Callable
from dataclasses import dataclass

import taichi as ti


@ti.func
def constant_force(xi, xi_dot, c):
    """The paper's dashpot (Eq. 2): k_v dxi/dt, whatever the overlap (MODEL.md, open choice 7)."""
    return c * xi_dot


@ti.func
def viscoelastic_force(xi, xi_dot, c):
    """A Hertz-consistent dashpot, c sqrt(xi) dxi/dt: the damping grows with the contact radius sqrt(R* xi) as
    Hertz's stiffness does (LAMMPS ``damping viscoelastic``, eta_n0 a m_eff: c = eta_n0 m_eff sqrt(R*))."""
    return c * ti.sqrt(ti.max(xi, 0.0)) * xi_dot


@dataclass(frozen=True)
class DampingLaw:
    """A normal damping law, ``force(xi, xi_dot, c)`` (a dissipative force stores no energy), and for the host
    ``dashpot(c, xi)``: the linear dashpot coefficient it amounts to at overlap xi (default: ``c``), the time
    step's damping scale."""

    name: str
    force: object
    summary: str
    dashpot: Callable[[float, float], float] = lambda c, xi: c


DAMPING_LAWS = {
    "constant": DampingLaw("constant", constant_force, "the paper's dashpot, F = k_v dxi/dt (Eq. 2)"),
    "viscoelastic": DampingLaw(
        "viscoelastic",
        viscoelastic_force,
        "F = k_v sqrt(xi) dxi/dt, for Hertz contacts (LAMMPS viscoelastic)",
        dashpot=lambda c, xi: c * math.sqrt(xi),
    ),
}
NO_DAMPING = "none"
