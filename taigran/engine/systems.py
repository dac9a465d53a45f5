"""What a batch is made of, in plain NumPy: system specs, their packing into arrays, status codes, diagnostics."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..errors import InputError
from ..model import N_TYPES, TYPE_NAMES, Model

ORDER = 6  # scaled derivatives stored per grain (Gear-5 uses all, Verlet r_0..r_2)
# Per-grain constraints.
FREE, HOLD_X, CLAMP = 0, 1, 2
# Which end column a grain belongs to.
NOT_END, LEFT_END, RIGHT_END = 0, 1, 2
# Per-system run status.
RUNNING, SETTLED, CAPPED, DIVERGED = 0, 1, 2, 3
STATUS_NAMES = ("running", "settled", "capped", "diverged")
# Why a system diverged: a non-finite position, a runaway overlap, the total energy above its start
# (the energy guard), the energy above its lowest value while settling.
NONFINITE, OVERLAP, ENERGY, ENERGY_RISE = 1, 2, 3, 4
# Columns of the per-system integer table that moves between Python and the fields in one kernel.
SYS_COLUMNS = ("status", "steps", "max_steps", "settle_step", "fail_step", "fail_grain", "fail_reason", "bad")
SYS = {name: k for k, name in enumerate(SYS_COLUMNS)}


@dataclass
class SystemSpec:
    """One system of a batch: grains, their types and constraints, and the model."""

    positions: np.ndarray
    types: np.ndarray
    model: Model
    velocities: np.ndarray | None = None
    hold: np.ndarray | None = None  # FREE, HOLD_X or CLAMP per grain
    end: np.ndarray | None = None  # NOT_END, LEFT_END or RIGHT_END per grain
    label: dict = field(default_factory=dict)
    # Each grain's angular velocity at the start (counter-clockwise); only with a tangential law (the grains turn)
    angular_velocities: np.ndarray | None = None
    # True where a grain's angle is held (it does not turn, whatever its torque); only with a tangential law
    hold_angle: np.ndarray | None = None
    # Each grain's own diameter and mass (unequal grains: taigran.packing); None: the model's for every grain
    diameters: np.ndarray | None = None
    masses: np.ndarray | None = None
    # Flat walls, a side's name ("left", "right", "bottom", "top": physics.wall.SIDES) to its position; None: none
    walls: dict[str, float] | None = None
    # A periodic box: the period along x and along y, None where that axis is open; None: no periodic axis
    box: tuple[float | None, float | None] | None = None

    @property
    def n(self) -> int:
        return len(self.positions)

    def grain_diameters(self) -> np.ndarray:
        """Each grain's diameter (N,): ``diameters``, or the model's for all."""
        return _per_grain(self.diameters, self.model.diameter, self.n, "diameters")

    def grain_masses(self) -> np.ndarray:
        """Each grain's mass (N,): ``masses``, or the model's for all."""
        return _per_grain(self.masses, self.model.mass, self.n, "masses")


def _per_grain(values, default: float, n: int, name: str) -> np.ndarray:
    if values is None:
        return np.full(n, float(default))
    v = np.asarray(values, dtype=float)
    if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
        shown = v.tolist() if v.size < 20 else f"{v.size} values, from {np.nanmin(v):g} to {np.nanmax(v):g}"
        raise InputError(name, shown, f"{n} finite values > 0, one per grain")
    return v


class PackedSystems(NamedTuple):
    """A batch of SystemSpecs as arrays: what every engine loads into its fields."""

    pos: np.ndarray  # (ORDER, B, N, 2): r_0 = positions, r_1 = velocities * dt (held coordinates 0)
    types: np.ndarray  # (B, N) int32
    mass: np.ndarray  # (B, N)
    diam: np.ndarray  # (B, N)
    free: np.ndarray  # (B, N, 2): 1 where a coordinate may move
    end: np.ndarray  # (B, N) int32: NOT_END, LEFT_END or RIGHT_END
    kbb: np.ndarray  # (B, N_TYPES, N_TYPES): k_ij b_i b_j by type pair


def pack_systems(systems: Sequence[SystemSpec], dts: np.ndarray) -> PackedSystems:
    """Arrays of a batch of systems of equal grain count, each with its own dt."""
    B, N = len(systems), systems[0].n
    pos = np.zeros((ORDER, B, N, 2))
    types = np.zeros((B, N), np.int32)
    mass = np.zeros((B, N))
    diam = np.zeros((B, N))
    free = np.ones((B, N, 2))
    end = np.zeros((B, N), np.int32)
    kbb = np.zeros((B, N_TYPES, N_TYPES))
    for b, s in enumerate(systems):
        m = s.model
        pos[0, b] = s.positions
        if s.velocities is not None:
            pos[1, b] = np.asarray(s.velocities) * dts[b]
        t = np.asarray(s.types)
        if t.shape != (N,) or np.any((t < 0) | (t >= N_TYPES)):
            # a code past the k_ij table would index memory beyond it in a kernel: a silent wrong force
            names = ", ".join(TYPE_NAMES)
            shown = t.tolist() if t.size < 20 else f"{t.size} codes"
            raise InputError("types", shown, f"{N} grain types of system {b}, each 0..{N_TYPES - 1} ({names})")
        types[b] = t
        mass[b] = s.grain_masses()
        diam[b] = s.grain_diameters()
        hold = np.zeros(N, np.int32) if s.hold is None else np.asarray(s.hold)
        free[b, hold == HOLD_X, 0] = 0.0
        free[b, hold == CLAMP, :] = 0.0
        end[b] = NOT_END if s.end is None else s.end
        bb = np.asarray(m.b, dtype=float)
        kbb[b] = m.k_table() * np.outer(bb, bb)
    pos[1] *= free
    return PackedSystems(pos, types, mass, diam, free, end, kbb)


@dataclass(frozen=True)
class SettleCriteria:
    """A system has settled when both its largest residual force and its kinetic energy are below these.

    While settling, nothing does work on a system, so its total energy can only fall: at each check
    (every ``check_every`` steps) a system whose energy has risen above the lowest value seen at a
    check by more than ``energy_rise`` of its energy scale (|KE| + |PE| at the start) has diverged.
    A step beyond the integrator's stability limit shows this way even when the instability saturates
    into a bounded oscillation that no position, overlap or energy-growth check sees (Gear-5 on the
    strip at omega dt = 0.5). ``None`` is :func:`default_energy_rise` of the precision; ``inf`` turns
    the check off (a settle that starts with fast collisions, whose integration error can raise the
    energy for a few steps).
    """

    force_tol: float = 1e-7
    kinetic_tol: float = 1e-14
    check_every: int = 100
    energy_rise: float | None = None


# The settle check's tolerance where grains turn (a tangential law): the tangential spring's displacement is
# summed a step at a time (xi += v_t dt, first order), so the spring's energy is not exactly the work its force
# did and a healthy frictional settle may gain energy at the order k_t v_t^2 dt^2 a step. RESULTS.md section 18.
ROTATING_ENERGY_RISE = 1e-8


def default_energy_rise(eps: float, rotating: bool = False) -> float:
    """The settle check's tolerance: 1000 x the machine epsilon of the engine's reals; at least
    ``ROTATING_ENERGY_RISE`` where the grains turn.

    Measured on the strain scene (6 systems, t = 1500, checks every 100 steps): a healthy settle's
    energy rises above its lowest value only by round-off, 2e-15 of the scale in f64 at every dt up
    to omega dt = 0.3 and 1.1e-6 in f32; Gear-5 at omega dt = 0.5 (dt = 0.05) rises by 5.6e-3 to
    8.8e-3 (f64 and f32 alike). 1000 eps is 2.2e-13 (f64) and 1.2e-4 (f32).
    """
    return max(1000.0 * eps, ROTATING_ENERGY_RISE) if rotating else 1000.0 * eps


@dataclass
class Diagnostics:
    """Per-system numbers at the current state (arrays of length B)."""

    time: np.ndarray
    steps: np.ndarray
    kinetic: np.ndarray
    potential: np.ndarray
    residual: np.ndarray
    f_left: np.ndarray
    f_right: np.ndarray
    max_overlap: np.ndarray
    status: list[str]
    settle_time: np.ndarray  # NaN where not settled

    @property
    def energy(self) -> np.ndarray:
        return self.kinetic + self.potential


@dataclass
class Snapshot:
    """One system's state for observers (frames, trajectories, force networks), in plain arrays.

    ``pairs`` (P, 2) are the interacting pairs i < j (contact, or binding within the cutoff) and
    ``pair_force`` (P, 2) the force on i from j, from the engine's own pair law.
    """

    system: int
    step: int
    time: float
    positions: np.ndarray  # (N, 2)
    velocities: np.ndarray  # (N, 2)
    forces: np.ndarray  # (N, 2)
    diameters: np.ndarray  # (N,)
    types: np.ndarray  # (N,)
    end: np.ndarray  # (N,)
    pairs: np.ndarray | None = None
    pair_force: np.ndarray | None = None
    pair_contact: np.ndarray | None = None  # (P,) bool: the pair overlaps
