"""A test-only pair term, a soft repulsion U = k (R - r)^3 / 3 between grains closer than R = 1.5 D, plugged in
the documented way (``physics.pair.EXTRA_TERMS``, ``Model.pair_params``), and a test-only normal contact law
F = k_r xi^3 (``physics.contact.normal.NORMAL_LAWS``), by the child processes of
tests/test_extension.py and tests/test_lanes.py (a child of its own, so no kernel with the term leaks into
the other tests). Taichi reads a ``ti.func``'s source from its file: this module is that file."""

import os
from dataclasses import dataclass
from pathlib import Path

import taichi as ti

import taigran
from taigran.physics import pair
from taigran.physics.contact.normal import NORMAL_LAWS, NormalLaw

SOFT, RANGE = 3.0, 1.5


@ti.func
def soft_force(rij, vij, dist, reach, params):
    f = ti.zero(rij)
    if dist < params[1]:
        f = params[0] * (params[1] - dist) ** 2 / dist * rij
    return f


@ti.func
def soft_energy(dist, reach, params):
    e = 0.0
    if dist < params[1]:
        e = params[0] * (params[1] - dist) ** 3 / 3
    return e


@dataclass(frozen=True)
class SoftModel(taigran.Model):
    soft: float = SOFT

    def pair_params(self):
        return (self.soft, RANGE, 0.0, 0.0)


@ti.func
def cubic_force(xi, k):
    """A test-only normal law, F = k xi^3 (its force and stiffness zero at contact, so Gear-5 keeps its order
    through a contact's opening and closing), plugged in the documented way."""
    return k * xi * xi * xi


@ti.func
def cubic_energy(xi, k):
    return k * xi * xi * xi * xi / 4


CUBIC = "test_cubic"


def install() -> None:
    """Plug the term and the normal law in; before the first engine is built (a kernel reads the tuple and the
    table when it compiles)."""
    pair.EXTRA_TERMS = ((soft_force, soft_energy),)
    NORMAL_LAWS[CUBIC] = NormalLaw(CUBIC, cubic_force, cubic_energy, "a test's F = k_r xi^3")


def child_env(env: dict) -> dict:
    """``env`` with this folder on PYTHONPATH, so that a child script can import this module."""
    here = str(Path(__file__).resolve().parent)
    return {**env, "PYTHONPATH": os.pathsep.join(p for p in (here, env.get("PYTHONPATH")) if p)}
