"""Velocity Verlet, for comparison with Gear-5.

Stored in the same scaled form (r_0 = x, r_1 = v dt, r_2 = a dt^2 / 2) so that diagnostics read
both schemes alike. The force is evaluated at the new positions with the half-step velocity, as
LAMMPS does. ``predict`` / ``correct`` have Gear-5's signature (r_3..r_5 pass through unused), so
every loop layout calls either scheme the same way.
"""

import taichi as ti

NAME = "verlet"
ORDER = 3
STABLE_OMEGA_DT = 0.37  # measured limit of omega dt (benchmarks/stability.py, the 15-grain strip, 2026-12-14)
EVENTS = True  # the register layout offers the event-aware step (taigran.engine.registers)


@ti.func
def predict(r0, r1, r2, r3, r4, r5):
    """x += v dt + a dt^2 / 2; v dt -> v(t + dt/2) dt."""
    return r0 + (r1 + r2), r1 + r2, r2, r3, r4, r5


@ti.func
def correct(r0, r1, r2, r3, r4, r5, h2m, f, free, c0):
    """The second half-kick with the new force, a dt^2 / 2 = h2m f (zero on held coordinates)."""
    a2 = h2m * f * free
    return r0, r1 + a2, a2, r3, r4, r5
