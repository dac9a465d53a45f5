"""Gear fifth-order predictor-corrector (Eqs. 8-12; Allen & Tildesley).

The state is the six scaled derivatives r_n = dt^n / n! d^n r / dt^n. Predict with the
upper-triangular Pascal matrix, evaluate the force at the predicted positions and velocities,
then correct every r_n by c_n times the mismatch of r_2 = dt^2 F / (2 m).

``predict`` and ``correct`` are pure: they take and return the six derivatives as values, so the
same two functions step a grain's 2-vectors (fields layouts) and a whole system's x or y
coordinates at once (the register layout).
"""

from math import comb

import numpy as np
import taichi as ti

NAME = "gear5"
ORDER = 6  # derivatives kept: r_0 .. r_5
STABLE_OMEGA_DT = 0.26  # measured limit of omega dt (benchmarks/stability.py, the 15-grain strip, 2026-12-14)
EVENTS = False  # no event-aware step: across a contact switch the higher derivatives would need a restart

# c_0 = 3/16 when the force depends on velocity (the dashpot), 3/20 when it does not.
C_VELOCITY = (3 / 16, 251 / 360, 1.0, 11 / 18, 1 / 6, 1 / 60)
C_POSITION = (3 / 20, 251 / 360, 1.0, 11 / 18, 1 / 6, 1 / 60)


def pascal_matrix(order: int = ORDER) -> np.ndarray:
    """Row n, column m: binomial(m, n) (Eq. 8)."""
    return np.array([[comb(m, n) for m in range(order)] for n in range(order)], dtype=float)


def corrector(velocity_dependent: bool) -> tuple[float, ...]:
    return C_VELOCITY if velocity_dependent else C_POSITION


@ti.func
def predict(r0, r1, r2, r3, r4, r5):
    """The Taylor predictor (Eq. 8)."""
    return (
        r0 + r1 + r2 + r3 + r4 + r5,
        r1 + 2 * r2 + 3 * r3 + 4 * r4 + 5 * r5,
        r2 + 3 * r3 + 6 * r4 + 10 * r5,
        r3 + 4 * r4 + 10 * r5,
        r4 + 5 * r5,
        r5,
    )


@ti.func
def correct(r0, r1, r2, r3, r4, r5, h2m, f, free, c0):
    """Correct by the mismatch of r_2 with h2m f, h2m = dt^2 / (2 m) (Eqs. 11-12); ``free`` is 0 on held
    coordinates. c_0 is per system: it depends on whether its force has a dashpot."""
    delta = (h2m * f - r2) * free
    return (
        r0 + c0 * delta,
        r1 + C_VELOCITY[1] * delta,
        r2 + C_VELOCITY[2] * delta,
        r3 + C_VELOCITY[3] * delta,
        r4 + C_VELOCITY[4] * delta,
        r5 + C_VELOCITY[5] * delta,
    )


@ti.func
def middle_rate(r1, r2, r3, r4, r5):
    """The scaled velocity dt dr/dt at the step's middle, from the predicted derivatives r_1..r_5 at its end (the
    Taylor series back half a step): what the tangential law's displacement grows by where the state is Gear's, so
    that it grows by the midpoint rule, as under Verlet's half-step velocity (``PairLaw.middle_rate``)."""
    return r1 - r2 + 0.75 * r3 - 0.5 * r4 + 0.3125 * r5
