"""Gear fifth-order predictor-corrector (Eqs. 8-12; Allen & Tildesley).

The state is the six scaled derivatives r_n = dt^n / n! d^n r / dt^n. Predict
with the upper-triangular Pascal matrix, evaluate the force at the predicted
positions and velocities, then correct every r_n by c_n times the mismatch of
r_2 = dt^2 F / (2 m).
"""

from math import comb

import numpy as np
import taichi as ti

NAME = "gear5"
ORDER = 6  # derivatives kept: r_0 .. r_5

# c_0 = 3/16 when the force depends on velocity (the dashpot), 3/20 when it does not.
C_VELOCITY = (3 / 16, 251 / 360, 1.0, 11 / 18, 1 / 6, 1 / 60)
C_POSITION = (3 / 20, 251 / 360, 1.0, 11 / 18, 1 / 6, 1 / 60)


def pascal_matrix(order: int = ORDER) -> np.ndarray:
    """Row n, column m: binomial(m, n) (Eq. 8)."""
    return np.array([[comb(m, n) for m in range(order)] for n in range(order)], dtype=float)


def corrector(velocity_dependent: bool) -> tuple[float, ...]:
    return C_VELOCITY if velocity_dependent else C_POSITION


@ti.func
def predict(st: ti.template(), b, i):
    r0, r1, r2, r3, r4, r5 = (
        st.r[0, b, i],
        st.r[1, b, i],
        st.r[2, b, i],
        st.r[3, b, i],
        st.r[4, b, i],
        st.r[5, b, i],
    )
    st.r[0, b, i] = r0 + r1 + r2 + r3 + r4 + r5
    st.r[1, b, i] = r1 + 2 * r2 + 3 * r3 + 4 * r4 + 5 * r5
    st.r[2, b, i] = r2 + 3 * r3 + 6 * r4 + 10 * r5
    st.r[3, b, i] = r3 + 4 * r4 + 10 * r5
    st.r[4, b, i] = r4 + 5 * r5


@ti.func
def correct(st: ti.template(), b, i, half_dt2):
    delta = (half_dt2 / st.mass[b, i] * st.force[b, i] - st.r[2, b, i]) * st.free[b, i]
    st.r[0, b, i] += st.c0[b] * delta  # c_0 is per system: it depends on whether its force has a dashpot
    for n in ti.static(range(1, ORDER)):
        st.r[n, b, i] += C_VELOCITY[n] * delta
