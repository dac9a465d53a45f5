"""Flat walls: the contact law against a plane, written once for every loop that serves walls.

A wall is a boundary of the contact model, as LAMMPS's ``fix wall/gran`` makes it: a grain of diameter d
touches a wall when its centre is closer than d / 2 (``contact_distance(d, 0)``: a wall is a grain of
diameter 0 and infinite mass), and the overlap, its rate and the force follow the pair's normal law and
damping (``pair.normal_magnitude``) along the wall's inward normal. Walls are smooth: no tangential force
and no binding act on them.

The four walls are axis-aligned, one a side: ``left`` (x = p, pushing towards +x), ``right`` (x = p, towards
-x), ``bottom`` (y = p, towards +y) and ``top`` (y = p, towards -y). A wall's position at step s is
``p0 + u (s - s0)`` from its anchor (p0, u, s0), u its displacement a step (velocity times dt): a wall moved
at a set velocity moves by the same bits whatever the chunks of a run (``engine.walls``).
"""

import taichi as ti

from .law import normal_energy
from .pair import contact_distance, normal_magnitude, overlap, touching

SIDES = ("left", "right", "bottom", "top")
# Each side's axis (0: x, 1: y) and the sign of its inward normal along it.
AXIS = (0, 0, 1, 1)
INWARD = (1.0, -1.0, 1.0, -1.0)


@ti.pyfunc
def wall_gap(x_axis, pos, inward):
    """How far a grain's centre (its coordinate ``x_axis`` along the wall's axis) lies inside a wall at ``pos``
    whose inward normal has sign ``inward``: the centre's distance from the plane, negative past it."""
    return inward * (x_axis - pos)


@ti.func
def wall_force(x, r1, d, pos, u, k_r, k_v, inv_dt, w: ti.template(), law: ti.template()):
    """The force on a grain (centre ``x``, scaled velocity ``r1``, diameter ``d``) from wall ``w`` (a side's index in
    ``SIDES``, compile-time) at ``pos`` moving by ``u`` a step: the law's normal force along the inward normal while
    the grain touches it, exactly zero otherwise (the other component exactly +0)."""
    a, s = ti.static(AXIS[w], INWARD[w])
    f = ti.abs(ti.zero(x))
    gap = wall_gap(x[a], pos, s)
    reach = contact_distance(d, 0.0)
    if touching(gap, reach):
        xi_dot = -s * (r1[a] - u) * inv_dt  # the overlap grows as the grain and the wall approach
        f[a] = s * normal_magnitude(overlap(gap, reach), xi_dot, k_r, k_v, law)
    return f


@ti.func
def wall_energy(x, d, pos, k_r, w: ti.template(), law: ti.template()):
    """The energy the law's normal spring stores in a grain's contact with wall ``w`` (zero while apart)."""
    gap = wall_gap(x[ti.static(AXIS[w])], pos, ti.static(INWARD[w]))
    return normal_energy(ti.max(overlap(gap, contact_distance(d, 0.0)), 0.0), k_r, law)


@ti.func
def wall_overlap(x, d, pos, w: ti.template()):
    """How far a grain is inside its contact distance from wall ``w`` (negative while apart), as ``pair.overlap``."""
    return overlap(wall_gap(x[ti.static(AXIS[w])], pos, ti.static(INWARD[w])), contact_distance(d, 0.0))


@ti.func
def wall_relative_overlap(x, d, pos, w: ti.template()):
    """A grain's overlap with wall ``w`` relative to its contact distance (the runaway-overlap guard's measure, as
    ``pair.relative_overlap`` for a pair)."""
    return wall_overlap(x, d, pos, w) / contact_distance(d, 0.0)
