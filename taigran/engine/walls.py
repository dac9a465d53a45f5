"""A batch's flat walls (physics.wall): their sides and start, checked; each step's positions; the forces on them.

A system's walls are ``SystemSpec.walls``, a side's name to its position. Every system of a batch has walls at
the same sides (the loops compile one set, ``PairLaw.walls``). A wall is anchored at (p0, u, s0): at step s it
stands at p0 + u (s - s0), so a moving wall's path does not depend on how a run is split into chunks;
``Engine.move_walls`` re-anchors it where it stands.
"""

# (no ``from __future__ import annotations``: Taichi reads the ti.template() annotations as objects)
import math
from collections.abc import Sequence

import numpy as np
import taichi as ti

from ..errors import InputError
from ..physics.pair import contact_distance
from ..physics.wall import AXIS, INWARD, SIDES, wall_force, wall_gap


def sides_of(systems: Sequence) -> tuple[int, ...]:
    """The wall sides (indices into ``SIDES``) of a batch, the same for every system; each system's walls checked
    (``check_walls``). ``()`` where no system has walls."""
    for b, s in enumerate(systems):
        _check_kinds(s.walls, b)
    named = [tuple(sorted(s.walls or {})) for s in systems]
    if len(set(named)) > 1:
        raise InputError("SystemSpec.walls", sorted(set(named)), "walls at the same sides in every system of a batch")
    for b, s in enumerate(systems):
        check_walls(s, b)
    return tuple(sorted(SIDES.index(side) for side in named[0]))


def _check_kinds(walls, b: int) -> None:
    """``SystemSpec.walls`` is None or a dict of known sides to real numbers: one line otherwise."""
    if walls is None:
        return
    if not isinstance(walls, dict):
        raise InputError("SystemSpec.walls", walls, f"a dict of a side's name to its position (system {b})")
    for side, pos in walls.items():
        if side not in SIDES:
            raise InputError("SystemSpec.walls", side, f"sides among {', '.join(SIDES)} (system {b})")
        if isinstance(pos, bool) or not isinstance(pos, (int, float, np.integer, np.floating)):
            raise InputError(f"walls.{side}", pos, f"a position: a real number (system {b})")


def check_walls(spec, b: int) -> None:
    """System b's walls: known sides, finite positions, each pair of opposite walls apart, and no grain's disc
    crossing a wall at the start (a wall inside a grain): one line each."""
    walls = spec.walls or {}
    for side, pos in walls.items():
        if side not in SIDES:
            raise InputError("SystemSpec.walls", side, f"sides among {', '.join(SIDES)} (system {b})")
        if not math.isfinite(float(pos)):
            raise InputError(f"walls.{side}", pos, f"a finite position (system {b})")
    d = spec.grain_diameters()
    for lo, hi in (("left", "right"), ("bottom", "top")):
        if lo in walls and hi in walls and not float(walls[lo]) + d.max() <= float(walls[hi]):
            why = f"walls at least the largest grain's diameter ({d.max():g}) apart (system {b})"
            raise InputError(f"walls.{lo} / walls.{hi}", f"{walls[lo]} / {walls[hi]}", why)
    x = np.asarray(spec.positions, float)
    for side, pos in walls.items():
        w = SIDES.index(side)
        gap = wall_gap(x[:, AXIS[w]], float(pos), INWARD[w])
        inside = np.flatnonzero(~(gap >= contact_distance(d, 0.0)))
        if inside.size:
            i = int(inside[0])
            raise InputError(f"walls.{side}", pos, f"a wall that no grain touches at the start: grain {i} (at "
                             f"{x[i, 0]:.6g}, {x[i, 1]:.6g}, diameter {d[i]:g}) reaches past it (system {b}); "
                             f"{len(inside)} grain(s) do")  # fmt: skip


def anchors(systems: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """The walls' anchors at the start (B, 4, 3: position, no displacement, step 0) and positions (B, 4); a side
    without a wall holds zeros (never read: no loop compiles it)."""
    anchor = np.zeros((len(systems), len(SIDES), 3))
    for b, s in enumerate(systems):
        for side, pos in (s.walls or {}).items():
            anchor[b, SIDES.index(side), 0] = float(pos)
    return anchor, anchor[:, :, 0].copy()


@ti.func
def place_walls(st: ti.template(), b, s, law: ti.template()):
    """Set system b's walls at their positions at step ``s`` (the step whose forces are taken next), each from its
    anchor: every loop that serves walls calls this before a step's forces."""
    for w in ti.static(law.walls):
        a = st.wall[b, w]
        st.wall_at[b, w] = a[0] + a[1] * (ti.cast(s, float) - a[2])


@ti.kernel
def wall_pushes(st: ti.template(), out: ti.types.ndarray(), damped: float, law: ti.template()):
    """Each wall's push on each grain along its inward normal, out[b, i, w] (zero where apart), at the state now:
    the law's own force (physics.wall.wall_force), its dashpot's share times ``damped`` (1 or 0: the elastic term
    alone); a wall bears the sum over its grains."""
    for b, i in ti.ndrange(st.B, st.N):
        for w in ti.static(law.walls):
            f = wall_force(st.r[0, b, i], st.r[1, b, i], st.diam[b, i], st.wall_at[b, w], st.wall[b, w][1],
                           st.k_r[b], st.k_v[b] * damped, 1.0 / st.dt[b], w, law)  # fmt: skip
            out[b, i, w] = INWARD[w] * f[AXIS[w]]


def summed(pushes: np.ndarray) -> np.ndarray:
    """The force each wall bears (B, 4) from ``wall_pushes``' (B, N, 4): each sum correctly rounded (math.fsum), so
    that it does not depend on the order or the machine's vector width."""
    B, _, W = pushes.shape
    return np.array([[math.fsum(pushes[b, :, w]) for w in range(W)] for b in range(B)])
