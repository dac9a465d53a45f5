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


# The event-aware step (integrator.events; the register layout runs it): a contact that switches on or off
# inside the step splits it at the switch, the part th before it and the part tail = 1 - th after it.
@ti.func
def to_switch(r0, r1, r2, th):
    """From the step's start (x, v dt, a dt^2 / 2) to the switch, the part th of the step on: the position
    there and the velocity (times dt) half-kicked to it."""
    v = r1 + r2 * th
    return r0 + v * th, v


@ti.func
def kick(v, h2m, f, free, part):
    """v dt kicked by the force f over the part ``part`` of the step (zero on held coordinates)."""
    return v + h2m * f * free * part


@ti.func
def from_switch(x, v, h2m, f, free, tail):
    """From the switch to the step's end, the part ``tail``, with the force after the switch: the position and
    velocity (times dt) predicted there, and the kick a that gave the velocity."""
    a = h2m * f * free * tail
    return x + (v + a) * tail, v + a, a


@ti.func
def correct_after_switch(r0, r1, r2, r3, r4, r5, h2m, f, free, tail):
    """Verlet's correct after a switch inside the step: the second half-kick scaled to the part ``tail`` of the
    step that follows it."""
    a2 = h2m * f * free
    return r0, r1 + a2 * tail, a2, r3, r4, r5
