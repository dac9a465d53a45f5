"""Velocity Verlet, for comparison with Gear-5.

Stored in the same scaled form (r_0 = x, r_1 = v dt, r_2 = a dt^2 / 2) so that
diagnostics read both schemes alike. The force is evaluated at the new
positions with the half-step velocity, as LAMMPS does.
"""

import taichi as ti

NAME = "verlet"
ORDER = 3


@ti.func
def predict(st: ti.template(), b, i):
    # x += v dt + a dt^2 / 2 ; v dt -> v(t + dt/2) dt
    st.r[0, b, i] += st.r[1, b, i] + st.r[2, b, i]
    st.r[1, b, i] += st.r[2, b, i]


@ti.func
def correct(st: ti.template(), b, i, half_dt2):
    a2 = half_dt2 / st.mass[b, i] * st.force[b, i] * st.free[b, i]
    st.r[2, b, i] = a2
    st.r[1, b, i] += a2
