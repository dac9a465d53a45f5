"""What every engine layout shares: validation, the dt check, loading, start-up, the energy checks'
references, checkpoint/restore, the step cap, divergence reports, accessors and snapshots for observers.

A layout (``batched.Simulation``, ``grains.GrainsEngine``) adds its kernels: ``_compute_forces``
(forces at the current state into ``st.force``), ``_step`` (advance up to n steps), ``_diagnose``
(per-system partial sums) and ``_candidate_pairs`` (pairs that may interact, for snapshots).
"""

import dataclasses
from collections.abc import Sequence

import numpy as np
import taichi as ti

from .. import backend
from ..errors import InputError, SimulationDiverged
from ..integrators import SCHEMES, gear5, start_up
from ..model import contact_time
from ..physics import timestep
from ..physics.law import law_for
from ..physics.pair import contact_distance, minimum_image, touching
from ..physics.sums import stored_tangential_force, typed_pair_force
from ..physics.wall import SIDES
from .box import periodic_axes, periods_of
from .ledger import COLUMNS as LEDGER_COLUMNS
from .ledger import NO_LEDGER, Ledger
from .plan import Plan
from .rotation import NO_ROTATION, constants_of
from .state import DIAG_COLUMNS, acquire_state, pooled
from .systems import (
    CAPPED,
    DIVERGED,
    ENERGY,
    ENERGY_RISE,
    NONFINITE,
    OVERLAP,
    RUNNING,
    SETTLED,
    STATUS_NAMES,
    SYS,
    Diagnostics,
    SettleCriteria,
    Snapshot,
    SystemSpec,
    default_energy_rise,
    pack_systems,
)
from .walls import anchors as wall_anchors
from .walls import sides_of, summed, wall_pushes

# Columns of a layout's per-system partial sums (``_diagnose``, state.DIAG_COLUMNS) are summed
# over blocks, but for these two, maxed.
_MAXED = {"residual", "max_overlap"}


def _check_turning(s: SystemSpec, b: int) -> None:
    """System b's starting spins and held angles: only with a tangential law; ``hold_angle`` one boolean a grain;
    no spin given to a held angle (before any field is made)."""
    for name in ("angular_velocities", "hold_angle"):
        if getattr(s, name) is not None and not s.model.rotates:
            why = f"unset without a tangential law (model.tangential): system {b}'s grains do not turn"
            raise InputError(f"SystemSpec.{name}", "given", why)
    if s.hold_angle is None:
        return
    held = np.asarray(s.hold_angle)
    if held.shape != (s.n,) or held.dtype != bool:
        raise InputError("SystemSpec.hold_angle", f"shape {held.shape}, {held.dtype}",
                         f"{s.n} booleans (system {b}): True where the grain's angle is held")  # fmt: skip
    if s.angular_velocities is not None and np.any(np.broadcast_to(np.asarray(s.angular_velocities, float),
                                                                    (s.n,))[held] != 0):  # fmt: skip
        raise InputError("SystemSpec.angular_velocities", "a spin on a held angle",
                         f"0 where SystemSpec.hold_angle holds the angle (system {b})")  # fmt: skip


@ti.data_oriented
class Engine:
    """B systems of N grains, one integrator, one time step per system (see the module docstring)."""

    layout = ""
    # Whether the layout's loops take flat walls (physics.wall; SystemSpec.walls) and periodic boxes (SystemSpec.box)
    WALLS = False
    PERIODIC = False
    # Whether the layout's loops carry rotation and each contact's tangential displacement (a tangential law).
    ROTATES = False
    # Where grains turn, the layout's turning fields (engine.rotation: angles theta[n, b, i], torque, inertia,
    # checkpoint / restore of their evolving part); the stand-in elsewhere.
    rot = NO_ROTATION
    _stepped = False  # whether advance has run the step kernels (compiled with the law as it was then)
    # Where the dissipated work is booked (``record_dissipation``), the engine.ledger.Ledger; the stand-in elsewhere.
    led = NO_LEDGER

    @property
    def plan(self) -> Plan:
        """What this engine runs (``engine.plan.Plan``): its layout, the register layout's kernel and the
        grains layout's pair loop; results.json's ``layout`` is its label."""
        return Plan(self.layout, getattr(self, "kernel", ""), getattr(self, "pair_loop", ""))

    def __init__(
        self,
        systems: Sequence[SystemSpec] | SystemSpec,
        dt: float | Sequence[float],
        scheme: str,
        overlap_limit: float,
        dt_check: str,
        rc: np.ndarray | None = None,
    ):
        backend.ensure()
        if isinstance(systems, SystemSpec):
            systems = [systems]
        if not systems:
            raise InputError("systems", [], "at least one system")
        if scheme not in SCHEMES:
            raise InputError("integrator.scheme", scheme, f"one of {', '.join(SCHEMES)}")
        n = systems[0].n
        if any(s.n != n for s in systems):
            raise InputError("systems", [s.n for s in systems], "systems of equal grain count in one batch")
        dts = np.broadcast_to(np.asarray(dt, dtype=float), (len(systems),)).copy()
        if not np.all(np.isfinite(dts)) or np.any(dts <= 0):
            raise InputError("integrator.dt", dt, "a finite time step > 0")
        # Refuses a step above the scheme's measured stability limit, warns above the advised one.
        self.dt_advice = timestep.check(
            (timestep.case(d, sp.model, sp.grain_masses().min()) for d, sp in zip(dts, systems, strict=True)),
            scheme, dt_check,
        )  # fmt: skip
        for b, s in enumerate(systems):
            if s.model.normal != "linear" and np.any(s.grain_diameters() != s.model.diameter):
                # Hertz's k holds R* = D / 4 (hertz_stiffness)
                raise InputError("model.normal", s.model.normal, f'"linear" for grains of diameters other than '
                                 f"model.diameter (system {b}): this law's stiffness is set for two grains of "
                                 "model.diameter")  # fmt: skip
        self.systems = list(systems)
        self.scheme = scheme
        self.integrator = SCHEMES[scheme]
        self.B, self.N = len(systems), n
        self.dts = dts
        self.overlap_limit = float(overlap_limit)
        # The one pair law the batch compiles (its terms no system has left out): physics.law.
        self.law = law_for([s.model for s in systems])
        if self.law.rotating and scheme == "gear5" and self.law.friction_variant == "conserving":
            # the tangential displacement grows by the midpoint rule under Gear-5 too (PairLaw.middle_rate)
            self.law = dataclasses.replace(self.law, middle_rate=True)
        sides = sides_of(systems)
        if sides:
            self._refuse_walls()
            self.law = dataclasses.replace(self.law, walls=sides)
        periodic = periodic_axes(systems)
        if any(periodic):
            if not self.PERIODIC:
                raise InputError("SystemSpec.box", "periodic", f"no periodic axis in the {type(self).__name__} "
                                 "layout: periodic boxes run in the register loop and the fields loop "
                                 "(taigran.Simulation, which make_engine picks for a periodic batch)")  # fmt: skip
            self.law = dataclasses.replace(self.law, periodic=periodic)
        self._refuse_rotation(type(self).__name__)
        for b, s in enumerate(systems):
            _check_turning(s, b)
        if rc is None:
            rc = [np.inf if s.model.cutoff is None else s.model.cutoff * s.model.diameter for s in self.systems]
        self.rc = np.asarray(rc, dtype=float)
        self._periods = periods_of(self.systems, self.rc)  # (B, 2), inf along an open axis
        self.st = acquire_state(self.B, self.N, self)
        self._src = self.st.src
        self._load()

    def _refuse_walls(self) -> None:
        """Walls this layout or law cannot run: one line, before the State is made (a layout adds its own limits)."""
        if not self.WALLS:
            raise InputError("SystemSpec.walls", "given", f"none in the {type(self).__name__} layout: walls run in the "
                             "register layout, the fields loop and the grains layout (make_engine picks one for a "
                             "batch with walls)")  # fmt: skip
        if self.law.normal != "linear":  # Hertz's k holds two grains' R* = D / 4, a wall's contact has R* = D / 2
            raise InputError("model.normal", self.law.normal, '"linear" with walls (the Hertz stiffness is set for '
                             "two grains of model.diameter, not a grain and a wall)")  # fmt: skip

    def _refuse_rotation(self, layout: str) -> None:
        """A tangential law this layout cannot run (no rotation here; a layout adds its own limits): one line,
        before the State is made."""
        if self.law.rotating and not self.ROTATES:
            raise InputError("model.tangential", self.law.tangential,
                             f'"none" in the {layout} layout: friction and rotation run in the register layout and '
                             "the fields loop (taigran.Simulation), the threads and the grains layout "
                             "(GrainsEngine)")  # fmt: skip

    def _load_rotation(self, rot) -> None:
        """Take ``rot`` (the layout's turning fields, engine.rotation) and load it: each grain's moment of inertia
        (``Model.inertia_factor`` m d^2), whether its angle may change (``SystemSpec.hold_angle``), the laws'
        constants, the starting spins, no contact remembered."""
        self.rot = rot
        inertia = np.array([s.model.inertia_factor * s.grain_masses() * s.grain_diameters() ** 2
                            for s in self.systems])  # fmt: skip
        turns = np.array([np.ones(self.N) if s.hold_angle is None else np.where(s.hold_angle, 0.0, 1.0)
                          for s in self.systems])  # fmt: skip
        spin = np.array([np.zeros(self.N) if s.angular_velocities is None else
                         np.broadcast_to(np.asarray(s.angular_velocities, float), (self.N,))
                         for s in self.systems]) * self.dts[:, None]  # fmt: skip
        rot.load(inertia, turns, np.array([constants_of(s.model) for s in self.systems]), spin,
                 self.st.np_real())  # fmt: skip
        self._moving = self._moving or bool(np.any(spin != 0))

    def _load(self) -> None:
        pos, types, mass, diam, free, end, kbb = pack_systems(self.systems, self.dts)
        real = self.st.np_real()
        greal = np.stack([mass, diam, free[..., 0], free[..., 1]], axis=-1)
        gint = np.stack([types, end], axis=-1).astype(np.int32)
        # Gear's c_0 for a velocity-dependent force: a dashpot, or a tangential law (its displacement grows with
        # the contact points' velocity)
        c0 = [gear5.corrector(s.model.has_dashpot or s.model.rotates)[0] for s in self.systems]
        sreal = np.array(
            [
                [s.model.normal_stiffness, s.model.k_v, self.dts[b], c0[b], self.rc[b], *s.model.pair_params()]
                for b, s in enumerate(self.systems)
            ]
        )
        sint = np.zeros((self.B, len(SYS)), np.int64)
        sint[:, SYS["status"]] = RUNNING
        sint[:, SYS["max_steps"]] = np.iinfo(np.int64).max
        sint[:, SYS["settle_step"]] = -1
        sint[:, SYS["bad"]] = -1
        self.st.upload(pos.astype(real), greal.astype(real), gint, kbb.astype(real), sreal.astype(real))
        self.st.set_sys(sint)
        if self.law.walls:
            self.st.put_walls(*wall_anchors(self.systems))
        if any(self.law.periodic):
            self.st.put_box(np.where(np.isfinite(self._periods), self._periods, 0.0))
        self._mass = mass
        self._free = free
        self._moving = bool(np.any(pos[1] != 0))
        self._start_due = False  # reset_motion (or a build at rest) leaves the integrator's start to the next step

    def _start(self, energy_guard: float | None) -> None:
        """Start the integrator and take the energy the checks compare with; the layout's last step of set-up."""
        # At rest, the start waits for the first MD step as after reset_motion (a FIRE run first needs none);
        # a moving start at once: it rounds r_1 through v = r_1 / dt, and the energy below sees that r_1.
        if self._moving:
            self._initialize()
        else:
            self._start_due = True
        # Nothing does work on a system (held coordinates do not move), so its total energy can
        # only fall; growth beyond a fraction of its scale means the integration is unstable,
        # even while every number stays finite. The checks run in the step kernels, at the periodic
        # check (engine.checks.judge), so they see it at a step that does not depend on the chunks.
        if energy_guard is not None and not (np.isfinite(energy_guard) and energy_guard >= 0):
            raise InputError("energy_guard", energy_guard, "None (off) or a finite number >= 0")
        self.energy_guard = energy_guard
        self.check_every = SettleCriteria().check_every  # of the last advance(): the divergence reports name it
        self.energy_rise = default_energy_rise(float(np.finfo(self.st.np_real()).eps), self.law.rotating)  # ditto
        d = self.diagnostics()
        self._e0 = d.energy
        self._escale = np.maximum(np.abs(d.kinetic) + np.abs(d.potential), 1e-300)
        self.st.set_energy(np.stack([self._e0, self._escale, self._e0, np.zeros(self.B)], axis=1))

    def _check_every(self, settle: SettleCriteria) -> int:
        """The periodic check's interval for this chunk (remembered for the divergence report)."""
        self.check_every = max(1, int(settle.check_every))
        return self.check_every

    def _energy_tols(self, settle: SettleCriteria) -> tuple[float, float]:
        """The kernels' (guard, rise) tolerances, negative where off."""
        guard = -1.0 if self.energy_guard is None else float(self.energy_guard)
        rise = settle.energy_rise
        if rise is None:
            rise = default_energy_rise(float(np.finfo(self.st.np_real()).eps), self.law.rotating)
        self.energy_rise = float(rise)  # of the last advance(): the divergence report names it
        return guard, (float(rise) if np.isfinite(rise) and rise >= 0 else -1.0)

    def _accel(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Acceleration of every grain at positions x and velocities v (B, N, 2)."""
        real = self.st.np_real()
        v1 = v * self.dts[:, None, None]
        self.st.put_xv(np.ascontiguousarray(x, dtype=real), np.ascontiguousarray(v1, dtype=real))
        self._compute_forces()
        return self.st.get_force().astype(float) / self._mass[..., None] * self._free

    def _initialize(self, r: np.ndarray | None = None) -> None:
        """Start the integrator now, from r_0 and r_1 of ``r`` (default: the State's); where grains turn, their
        angles too: theta_2 from the torque now, theta_3..theta_5 zero (the angles' start is not probed as the
        positions' is)."""
        r = self.st.get_r().astype(float) if r is None else r
        r = start_up(r, self.dts, self._free, self._accel, self.integrator.ORDER)
        self.st.put_r(np.ascontiguousarray(r, dtype=self.st.np_real()))
        self._start_due = False
        if self.law.rotating:
            self._compute_forces()
            theta = self.rot.theta.to_numpy()
            theta[2] = 0.5 * self.dts[:, None] ** 2 * self.rot.torque.to_numpy() / self.rot.inertia.to_numpy()
            theta[2] *= self.rot.turns.to_numpy()
            theta[3:] = 0.0
            self.rot.theta.from_numpy(np.ascontiguousarray(theta, self.st.np_real()))

    def _start_if_due(self) -> None:
        """Start the integrator that ``reset_motion`` left to start: before an MD step or a read of r_2..r_5."""
        if self._start_due:
            self._initialize()

    # ---------------------------------------------------------------- layout hooks
    def _compute_forces(self) -> None:
        raise NotImplementedError

    def _step(self, n_steps: int, settle: SettleCriteria | None) -> None:
        raise NotImplementedError

    def _diagnose(self) -> np.ndarray:
        """Per-system partial sums, shape (B, blocks, len(DIAG_COLUMNS)); forces left in st.force."""
        raise NotImplementedError

    def _candidate_pairs(self, system: int) -> np.ndarray:
        """Index pairs (P, 2), i < j, that include every interacting pair of one system."""
        i, j = np.triu_indices(self.N, 1)
        return np.stack([i, j], axis=1)

    # ------------------------------------------------------------------ stepping
    def advance(self, n_steps: int, settle: SettleCriteria | None = None, raise_on_diverge: bool = True) -> None:
        """Run up to ``n_steps`` more steps in every running system."""
        if n_steps <= 0 or not self.running.any():
            return
        if settle is not None and settle.energy_rise is not None and not settle.energy_rise >= 0:
            raise InputError("SettleCriteria.energy_rise", settle.energy_rise, "None (the default), >= 0 or inf (off)")
        self._start_if_due()
        self._stepped = True  # the step kernels compile now, with the law as it is (record_sliding, ...)
        self._step(int(n_steps), settle)
        self._name_energy_grains()
        if raise_on_diverge:
            self.raise_if_diverged()

    def set_step_cap(self, max_steps: int | Sequence[int]) -> None:
        """Each system stops (status ``capped``) after this many steps in all; the checks run at that step
        too, whatever the interval (engine.checks)."""
        sysv = self.st.get_sys()
        sysv[:, SYS["max_steps"]] = np.broadcast_to(np.asarray(max_steps, dtype=np.int64), (self.B,))
        self.st.set_sys(sysv)

    def move_held(self, velocity: np.ndarray) -> None:
        """Give the held coordinates a constant velocity (B, N, 2; free coordinates ignored), then
        start the integrator afresh. The corrector never touches a held coordinate and its higher
        derivatives stay 0, so it moves by exactly r_1 = v dt every step: a prescribed end speed.
        Something then does work on the system: build the engine with ``energy_guard=None``."""
        if self.energy_guard is not None:
            raise ValueError("move_held needs an engine built with energy_guard=None (the pull does work)")
        r = self.st.get_r().astype(float)  # r_2..r_5 as they are: the start below sets them from r_0, r_1
        held = np.broadcast_to(self._free == 0, r[1].shape)
        v = np.broadcast_to(np.asarray(velocity, float), r[1].shape) * self.dts[:, None, None]
        r[1] = np.where(held, v, r[1])
        self._initialize(r.astype(self.st.np_real()).astype(float))  # r_1 in the fields' precision, as stored

    def reset_motion(self) -> None:
        """Zero every velocity and higher derivative; the integrator starts afresh at the next MD step.

        The start (Gear's r_2..r_5 from the forces along a short probe of the trajectory, about 130 force
        evaluations) waits until an MD step, ``derivatives()`` or ``checkpoint()`` needs it: a FIRE
        minimisation moves only r_0 and ends in another reset, so a protocol of FIRE runs alone (the
        pull's rounds) never pays for it. With every velocity zero the start changes only r_2..r_5, so
        starting late gives the bits starting at once gives.
        """
        r = self.st.get_r()
        r[1:] = 0
        self.st.put_r(r)
        if self.law.rotating:  # the angular rates too; the angles and the contacts' displacements stay
            theta = self.rot.theta.to_numpy()
            theta[1:] = 0.0
            self.rot.theta.from_numpy(theta)
        self._start_due = True
        # A new start for the settle check: its lowest energy is the energy now (the guard keeps E0).
        energy = self.st.get_energy()
        energy[:, 2] = self.diagnostics().energy
        self.st.set_energy(energy)

    def rearm(self, which: np.ndarray | None = None) -> None:
        """Every settled or capped system (of ``which``, a mask of the systems; default all) steps again: its status
        back to running, its settle step unset (a protocol that moves a settled system's held grains and settles it
        once more: the cycle's increments; a servo wall not yet at its force). A diverged system stays stopped."""
        sysv = self.st.get_sys()
        again = np.isin(sysv[:, SYS["status"]], (SETTLED, CAPPED))
        if which is not None:
            again &= np.asarray(which, bool)
        sysv[again, SYS["status"]] = RUNNING
        sysv[again, SYS["settle_step"]] = -1
        self.st.set_sys(sysv)

    # ------------------------------------------------------------------ walls
    def _sides(self) -> list[str]:
        return [SIDES[w] for w in self.law.walls]

    def wall_positions(self) -> dict[str, np.ndarray]:
        """Each wall's position now, by side (B,); {} without walls."""
        if not self.law.walls:
            return {}
        _, at = self.st.get_walls()
        return {SIDES[w]: at[:, w].astype(float) for w in self.law.walls}

    def wall_forces(self) -> dict[str, np.ndarray]:
        """The force each wall bears now along its outward normal, by side (B,): the sum of its pushes on the grains
        (the law's own, ``physics.wall``), positive where the grains press on it; {} without walls."""
        if not self.law.walls:
            return {}
        total = summed(self.wall_pushes())
        return {SIDES[w]: total[:, w] for w in self.law.walls}

    def wall_pushes(self, elastic: bool = False) -> np.ndarray:
        """Each wall's push on each grain now along its inward normal (B, N, 4: sides in ``physics.wall.SIDES``
        order; zero where a grain does not touch it, and at a side without a wall). ``elastic``: the law's elastic
        term alone, without its dashpot (which reads the grain's and the wall's velocities)."""
        pushes = np.zeros((self.B, self.N, len(SIDES)), self.st.np_real())
        if self.law.walls:
            wall_pushes(self.st, pushes, 0.0 if elastic else 1.0, self.law)
        return pushes.astype(float)

    def move_walls(self, velocity: dict[str, float | np.ndarray], which: np.ndarray | None = None) -> None:
        """Move walls at a set velocity from now on, by side (a number or one per system, along the axis: + is +x or
        +y), each re-anchored where it stands (in the systems of ``which``, a mask; default all); the other walls
        keep theirs. A moving wall does work on the systems: build the engine with ``energy_guard=None``. The
        integrator's start (after ``reset_motion``) probes the forces with the walls where they stand."""
        if not isinstance(velocity, dict):
            raise InputError("walls velocity", velocity, "a dict of a side's name to its velocity")
        unknown = sorted(str(k) for k in set(velocity) - set(self._sides()))
        if unknown:
            raise InputError("walls", unknown[0], f"a side with a wall: {', '.join(self._sides()) or 'none'}")
        which = np.ones(self.B, bool) if which is None else np.broadcast_to(np.asarray(which, bool), (self.B,))
        anchor, at = self.st.get_walls()
        anchor, at = anchor.astype(float), at.astype(float)
        steps = self.steps.astype(float)
        for side, v in velocity.items():
            w = SIDES.index(side)
            try:
                v = np.broadcast_to(np.asarray(v, float), (self.B,))
            except (TypeError, ValueError):
                raise InputError(f"walls.{side} velocity", v, f"a number or {self.B} numbers, one per system") from None
            if not np.all(np.isfinite(v)):
                raise InputError(f"walls.{side} velocity", v.tolist(), "finite")
            if np.any(v[which] != 0) and self.energy_guard is not None:
                raise InputError(f"walls.{side} velocity", v.tolist(), "0 in an engine with the energy guard on: "
                                 "build it with energy_guard=None (a moving wall does work)")  # fmt: skip
            anchor[which, w] = np.stack([at[:, w], v * self.dts, steps], axis=1)[which]
        self.st.put_walls(anchor, at)

    def stop(self, which: np.ndarray) -> None:
        """Stop the running systems of ``which`` (a mask) now: their status ``capped``, their cap their steps, so
        that a checkpoint taken now resumes them stopped (a protocol that gives up on a system)."""
        sysv = self.st.get_sys()
        stop = np.asarray(which, bool) & (sysv[:, SYS["status"]] == RUNNING)
        sysv[stop, SYS["status"]] = CAPPED
        sysv[stop, SYS["max_steps"]] = sysv[stop, SYS["steps"]]
        self.st.set_sys(sysv)

    # ------------------------------------------------------------------ guards
    def _name_energy_grains(self) -> None:
        """The energy checks name no grain in the kernels: name the fastest (a diverged system stays put)."""
        sysv = self.st.get_sys()
        unnamed = (sysv[:, SYS["status"]] == DIVERGED) & (sysv[:, SYS["fail_grain"]] < 0)
        if unnamed.any():
            sysv[unnamed, SYS["fail_grain"]] = self._fastest_grain()[unnamed]
            self.st.set_sys(sysv)

    def _fastest_grain(self) -> np.ndarray:
        v = self.velocities()
        return np.argmax((v * v).sum(axis=-1), axis=1)

    def raise_if_diverged(self) -> None:
        sysv = self.st.get_sys()
        bad = np.flatnonzero(sysv[:, SYS["status"]] == DIVERGED)
        if bad.size:
            b = int(bad[0])
            why = int(sysv[b, SYS["fail_reason"]])
            e0, escale, e_min, e_fail = self.st.get_energy()[b]
            if why == NONFINITE:
                reason = "a position became non-finite"
            elif why == OVERLAP:
                reason = f"an overlap exceeded {self.overlap_limit:g} of the contact distance"
            elif why == ENERGY:
                what = "the total energy and the work dissipated so far" if self.law.ledger else "the total energy"
                reason = (
                    f"{what} grew by {(e_fail - e0) / escale:.3g} of its scale |KE| + |PE| "
                    f"(energy guard {self.energy_guard:g}) although nothing does work on the system"
                )
            else:  # ENERGY_RISE
                assert why == ENERGY_RISE, why
                reason = (
                    f"while settling, the total energy rose by {(e_fail - e_min) / escale:.3g} of its scale "
                    f"|KE| + |PE| above its lowest value (allowed: {self.energy_rise:.3g}), although a settling "
                    "system only loses energy: the step is beyond the integrator's stability (numbers stay "
                    "finite, the system never settles). If the settle starts with fast collisions whose "
                    "integration error raises the energy for a while, set protocol.energy_rise = a larger "
                    'fraction to loosen this check, or "off" to drop it (SettleCriteria.energy_rise; inf is off)'
                )
            m = self.systems[b].model
            k, c, scale = m.time_scale()
            raise SimulationDiverged(
                system=b,
                step=int(sysv[b, SYS["fail_step"]]),
                grain=int(sysv[b, SYS["fail_grain"]]),
                reason=reason,
                dt=float(self.dts[b]),
                contact_time=contact_time(m),
                check_every=None if why == NONFINITE else self.check_every,
                k_r=k,
                k_v=c,
                mass=m.mass,
                scale=scale,
            )

    # ------------------------------------------------------------ checkpoints
    def checkpoint(self) -> dict[str, np.ndarray]:
        """The evolving state of every system, enough to continue bit-identically (where grains turn, their
        angles and their contacts' displacements too, as ``rotation_*``)."""
        self._start_if_due()
        out = self.st.checkpoint()
        if self.law.rotating:
            out.update({f"rotation_{k}": v for k, v in self.rot.checkpoint().items()})
        if self.law.ledger:
            out.update({f"ledger_{k}": v for k, v in self.led.checkpoint().items()})
        if self.law.walls:
            out["wall_anchor"], out["wall_at"] = self.st.get_walls()
            out["wall_sides"] = np.array(self.law.walls, np.int32)
        if any(self.law.periodic):
            out["box"] = self._periods.copy()
        return out

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Continue from ``checkpoint()`` output of an engine built from the same systems.

        Forces do not depend on when a neighbour list was built, so the continuation is bit-identical.
        """
        if self.law.rotating:  # (the turning fields checked before anything is written)
            kept = {k.removeprefix("rotation_"): v for k, v in state.items() if k.startswith("rotation_")}
            missing = [k for k in self.rot.CHECKPOINTED if k not in kept]
            if missing:
                why = "the small-system layouts and the grains layout keep their contacts apart"
                raise InputError(
                    "checkpoint",
                    f"rotation_{missing[0]}",
                    f"a checkpoint of a {self.layout} engine with the same tangential law ({why})",
                )
            self.rot.check_shapes(kept)
        kept_sides = tuple(int(w) for w in np.asarray(state.get("wall_sides", ()), dtype=np.int64).ravel())
        if kept_sides != tuple(self.law.walls) or (self.law.walls and not {"wall_anchor", "wall_at"} <= set(state)):
            shown = ", ".join(SIDES[w] for w in kept_sides if 0 <= w < len(SIDES)) or "none"
            raise InputError("checkpoint", f"walls at {shown}", "a checkpoint of an engine with walls at the same "
                             f"sides ({', '.join(self._sides()) or 'none'})")  # fmt: skip
        kept_box = np.asarray(state.get("box", np.full((self.B, 2), np.inf)), float)
        if kept_box.shape != (self.B, 2) or not np.array_equal(kept_box, self._periods):
            raise InputError("checkpoint", f"box {kept_box.tolist()}", "a checkpoint of an engine with the same "
                             f"periodic box ({self._periods.tolist()}; inf: an open axis)")  # fmt: skip
        self.st.restore(state)
        if self.law.walls:
            self.st.put_walls(state["wall_anchor"], state["wall_at"])
        if self.law.rotating:
            self.rot.restore(kept, self.st.np_real())
        if self.law.ledger:
            if "ledger_work" not in state:
                why = "a checkpoint of an engine that booked its dissipated work (record_dissipation)"
                raise InputError("checkpoint", "no ledger_work", why)
            self.led.restore({"work": state["ledger_work"]}, self.st.np_real())
        self._start_due = False  # the checkpoint's r_2..r_5 are the started integrator's

    # ------------------------------------------------------------------ reading
    @property
    def running(self) -> np.ndarray:
        return self.st.get_sys()[:, SYS["status"]] == RUNNING

    @property
    def steps(self) -> np.ndarray:
        """Steps taken by each system."""
        return self.st.get_sys()[:, SYS["steps"]]

    def diagnostics(self) -> Diagnostics:
        p = self._diagnose().astype(float)
        col = {
            name: (p[..., k].max(axis=1) if name in _MAXED else p[..., k].sum(axis=1))
            for k, name in enumerate(DIAG_COLUMNS)
        }
        sysv = self.st.get_sys()
        steps, status, settle = sysv[:, SYS["steps"]], sysv[:, SYS["status"]], sysv[:, SYS["settle_step"]]
        return Diagnostics(
            time=steps * self.dts,
            steps=steps,
            status=[STATUS_NAMES[s] for s in status],
            settle_time=np.where(status == SETTLED, settle * self.dts, np.nan),
            **col,
        )

    def positions(self) -> np.ndarray:
        return self.st.get_r()[0].astype(float)

    def velocities(self) -> np.ndarray:
        return self.st.get_r()[1].astype(float) / self.dts[:, None, None]

    def record_sliding(self) -> None:
        """Record whether the contacts slid (``sliding``): before the first step, whose kernels then compile with
        the record (a layout's step kernel, once compiled, keeps the law it was compiled with: a restore to step
        0 does not undo a step). Where nothing turns, nothing is recorded."""
        if self._stepped:
            raise InputError("record_sliding", "after a step", "called before the engine's first step")
        if self.law.rotating:
            self.law = dataclasses.replace(self.law, sliding_record=True)

    def sliding(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Per system, over its steps: whether a contact touched, and whether every contact slid throughout (its
        tangential force at the Coulomb limit at every step); None unless ``record_sliding`` was asked for and
        the grains turn."""
        return self.rot.sliding() if self.law.sliding_record else None

    def record_dissipation(self) -> None:
        """Book the work each system's dissipative terms take from its grains' motion (``dissipated``): before the
        first step, whose kernels then compile with the ledger (engine.ledger). Not with the event-aware step,
        whose sub-steps the ledger does not follow."""
        if self._stepped:
            raise InputError("record_dissipation", "after a step", "called before the engine's first step")
        if getattr(self, "events", False):
            raise InputError("record_dissipation", "with integrator.events",
                             "a run without the event-aware step (its sub-steps are not booked)")  # fmt: skip
        if any(self.law.periodic):
            raise InputError("record_dissipation", "with a periodic box", "a run without a periodic axis "
                             "(SystemSpec.box): the ledger's dashpot rows take no minimum image")  # fmt: skip
        if self.law.walls:
            raise InputError("record_dissipation", "with walls", "a run without walls (SystemSpec.walls): the ledger "
                             "books the pairs' dashpots, not a wall's dashpot nor a moving wall's work")  # fmt: skip
        if not self.law.ledger:
            self.led = pooled(Ledger, self.B, self.N, self)
            self.led.clear()
            self.law = dataclasses.replace(self.law, ledger=True)

    @property
    def initial_energy(self) -> np.ndarray:
        """Each system's total energy at its start (B,): the energy guard's reference and the energy balance's."""
        return self.st.get_energy()[:, 0].astype(float)

    def dissipated(self) -> dict[str, np.ndarray] | None:
        """Per system, the work its dissipative terms have taken from the grains' motion since the start, by term
        (``normal_damping``: the normal dashpots; ``tangential``: the tangential and rolling laws' dashpots and
        sliders), each (B,); None unless ``record_dissipation`` was asked for. Kinetic plus potential energy plus
        these is the start's energy, up to the integrator's error (docs/contacts.md, "The energy ledger")."""
        if not self.law.ledger:
            return None
        work = self.led.per_system()
        return {name: work[:, k] for k, name in enumerate(LEDGER_COLUMNS)}

    def angles(self) -> np.ndarray:
        """Each grain's angle, counter-clockwise from its start (B, N): zero where nothing turns."""
        if not self.law.rotating:
            return np.zeros((self.B, self.N))
        return self.rot.theta.to_numpy()[0].astype(float)

    def angular_velocities(self) -> np.ndarray:
        """Each grain's angular velocity, counter-clockwise (B, N): zero where nothing turns."""
        if not self.law.rotating:
            return np.zeros((self.B, self.N))
        return self.rot.theta.to_numpy()[1].astype(float) / self.dts[:, None]

    def derivatives(self) -> np.ndarray:
        """All scaled derivatives, shape (6, B, N, 2)."""
        self._start_if_due()
        return self.st.get_r().astype(float)

    def set_derivatives(self, r: np.ndarray) -> None:
        """Replace every scaled derivative (shape as ``derivatives()``); the integrator continues from them
        (a start still due is dropped)."""
        self.st.put_r(np.ascontiguousarray(r, dtype=self.st.np_real()))
        self._start_due = False

    def forces(self) -> np.ndarray:
        """Force on every grain at the current state, shape (B, N, 2)."""
        self._compute_forces()
        return self.st.get_force().astype(float)

    def pair_forces(self, system: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The interacting pairs (P, 2), i < j, of one system and the force on i from j (P, 2), by the
        engine's own pair law at the current state (pairs whose force is exactly zero are left out)."""
        if not 0 <= system < self.B:
            raise InputError("system", system, f"a system index from 0 to {self.B - 1}")
        ij = np.ascontiguousarray(self._candidate_pairs(system), dtype=np.int32).reshape(-1, 2)
        out = np.zeros((len(ij), 2), dtype=self.st.np_real())
        if len(ij):
            _pair_forces(self.st, self.rot, system, ij, out, self.law)
        keep = np.any(out != 0, axis=1)
        return ij[keep].astype(np.int64), out[keep].astype(float)

    def snapshot(self, system: int = 0, pairs: bool = False) -> Snapshot:
        """One system's state for an observer; with ``pairs`` also its force network."""
        forces = self.forces()[system]
        r = self.derivatives()[:, system]
        step = int(self.steps[system])
        spec = self.systems[system]
        snap = Snapshot(
            system=system,
            step=step,
            time=step * float(self.dts[system]),
            positions=r[0],
            velocities=r[1] / self.dts[system],
            forces=forces,
            diameters=spec.grain_diameters(),
            types=np.asarray(spec.types),
            end=np.zeros(self.N, np.int32) if spec.end is None else np.asarray(spec.end),
        )
        if pairs:
            ij, f = self.pair_forces(system)
            x = snap.positions
            rij = minimum_image(x[ij[:, 0]] - x[ij[:, 1]], spec.box)  # (periodic axes: the nearest image)
            dist = np.linalg.norm(rij, axis=1) if len(ij) else np.zeros(0)
            reach = contact_distance(snap.diameters[ij[:, 0]], snap.diameters[ij[:, 1]])
            snap.pairs, snap.pair_force, snap.pair_contact = ij, f, touching(dist, reach)
        return snap


@ti.kernel
def _pair_forces(st: ti.template(), rot: ti.template(), b: ti.i32, ij: ti.types.ndarray(), out: ti.types.ndarray(),
                 law: ti.template()):  # fmt: skip
    for p in range(ij.shape[0]):
        i, j = ij[p, 0], ij[p, 1]
        inv_dt = 1.0 / st.dt[b]
        f = typed_pair_force(st, st.src, b, i, j, inv_dt, st.rc[b], st.k_r[b], st.k_v[b], st.pair_params[b], law)
        if ti.static(law.rotating):  # a contact's tangential force too, from its stored displacements (not grown)
            f += stored_tangential_force(st, rot, b, i, j, inv_dt, law)
        out[p, 0] = f.x
        out[p, 1] = f.y
