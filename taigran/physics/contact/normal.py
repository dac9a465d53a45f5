"""Normal elastic laws: the force magnitude pushing a contact apart, and its stored energy, as functions of the
overlap ``xi = reach - dist`` (> 0 in contact) and the law's stiffness ``k`` (the State's ``k_r``)."""

from dataclasses import dataclass

import taichi as ti


@ti.func
def linear_force(xi, k):
    """The paper's linear spring (Eq. 1): k_r xi."""
    return k * xi


@ti.func
def linear_energy(xi, k):
    return 0.5 * k * xi * xi


@dataclass(frozen=True)
class NormalLaw:
    """A normal elastic law: ``force(xi, k)`` and ``energy(xi, k)``, exactly zero at xi = 0 (the contact's range
    is the contact distance)."""

    name: str
    force: object
    energy: object
    summary: str


NORMAL_LAWS = {
    "linear": NormalLaw("linear", linear_force, linear_energy, "the paper's linear spring, F = k_r xi (Eq. 1)"),
}
