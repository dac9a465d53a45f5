"""The turning grains of a batch with a tangential law: each grain's angle (its scaled derivatives, as the
positions' in ``State.r``), torque and moment of inertia, each ordered pair's tangential displacement, and the
law's constants per system. Made only where a batch's law has a tangential term (``PairLaw.rotating``): the
paper's model carries none of it, in memory or in its kernels.

The displacements of pair (i, j) are kept by i as i sees them and by j as j sees them, signed lengths along each
grain's own tangent: the tangential one the same from both sides, the rolling one exactly minus each other
(``physics.pair.tangential_pair_force``): a gather that updates only its own grain's copies is then race-free
and every layout's sums stay in grain order. ``RotationState`` keeps them dense (N x N a system: the small
systems of the register layout and the fields loop, and the threads layout's), ``ContactSlots`` in a few slots a
grain (the grains layout).
"""

import numpy as np
import taichi as ti

from .. import backend
from ..errors import InputError
from ..integrators import SCHEMES
from .state import FieldSet, element_bytes, field_bytes, has_free, pooled
from .systems import ORDER

# The per-system records of the contacts' sliding (TurningFields.record_contact), checkpointed beside the state.
RECORDS = ("touched", "stuck")

# The constants per system of the tangential and rolling laws, in the order the kernels read them (``tc``).
CONSTANTS = ("k_t", "gamma_t", "mu", "k_roll", "gamma_roll", "mu_roll")
N_CONSTANTS = len(CONSTANTS)


def constants_of(model) -> list[float]:
    """A model's CONSTANTS, unset ones 0 (a law that is off reads none of them)."""
    return [getattr(model, name) or 0.0 for name in CONSTANTS]


@ti.data_oriented
class NoRotation:
    """The stand-in the kernels get where nothing turns: no fields, never read (``ti.static(law.rotating)``)."""


NO_ROTATION = NoRotation()


class TurningFields:
    """What both kinds of turning fields share: ``theta[n, b, i]``, the n-th scaled derivative dt^n / n!
    d^n theta / dt^n of grain i's angle (counter-clockwise, radians), the torque, the moment of inertia, the
    laws' constants ``tc`` (CONSTANTS), and the byte count, loading and checkpoint of the fields a subclass
    declares (``_declare``, then ``CHECKPOINTED`` among them)."""

    CHECKPOINTED: tuple[str, ...] = ()
    ROLLS = True  # whether the contacts keep a rolling displacement (a subclass without: the law has no rolling)

    def __init__(self, n_systems: int, n_grains: int):
        real = backend.real()
        self.B, self.N = n_systems, n_grains
        fs = FieldSet()
        fs.add("theta", real, (ORDER, n_systems, n_grains))
        fs.add("torque", real, (n_systems, n_grains))
        fs.add("inertia", real, (n_systems, n_grains))
        fs.add("turns", real, (n_systems, n_grains))  # 1 where the grain's angle may change, 0 where it is held
        fs.add("tc", real, n_systems, len(CONSTANTS))
        # Per system, set by the steps' evaluations: a contact was touching (``touched``), one stuck (its tangential
        # force below the Coulomb limit, ``stuck``): every contact slid throughout where touched and not stuck.
        fs.add("touched", ti.i32, n_systems)
        fs.add("stuck", ti.i32, n_systems)
        self._declare(fs, real)
        self._trees = fs.build(self)
        self._field_names = [name for name, *_ in fs.specs]

    def _declare(self, fs: FieldSet, real) -> None:
        """The subclass's own fields."""

    def nbytes(self) -> dict[str, int]:
        return {name: field_bytes(getattr(self, name)) for name in self._field_names}

    def load(self, inertia: np.ndarray, turns: np.ndarray, constants: np.ndarray, spin: np.ndarray, real) -> None:
        """Every grain at angle 0, no contact remembered; ``inertia`` and ``turns`` (B, N), ``constants`` (B,
        len(CONSTANTS)), ``spin`` (B, N): each grain's angular velocity times dt, theta_1."""
        theta = np.zeros((ORDER, self.B, self.N), real)
        theta[1] = spin
        self.theta.from_numpy(theta)
        self.torque.fill(0)
        self.inertia.from_numpy(np.ascontiguousarray(inertia, real))
        self.turns.from_numpy(np.ascontiguousarray(turns, real))
        self.tc.from_numpy(np.ascontiguousarray(constants, real))
        self.touched.fill(0)
        self.stuck.fill(0)
        self._forget_contacts()

    def _forget_contacts(self) -> None:
        """No contact remembered (the subclass's fields)."""

    @ti.func
    def record_contact(self, b, slides):
        """A step's evaluation of a touching contact of system b: ``touched``, and ``stuck`` unless it slides.
        Every writer stores the same 1, so the parallel layouts' gathers stay race-free in effect; each stores only
        while the flag is still 0, so the threads of a parallel step do not take the flag's cache line from each
        other at every contact."""
        if self.touched[b] == 0:
            self.touched[b] = 1
        if not slides and self.stuck[b] == 0:
            self.stuck[b] = 1

    def sliding(self) -> tuple[np.ndarray, np.ndarray]:
        """Per system: whether a contact touched during a step, and whether every one slid throughout."""
        touched, stuck = self.touched.to_numpy() != 0, self.stuck.to_numpy() != 0
        return touched, touched & ~stuck

    def checkpoint(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name).to_numpy() for name in (*self.CHECKPOINTED, *RECORDS)}

    def check_shapes(self, state: dict[str, np.ndarray]) -> None:
        """Refuse (InputError) a checkpoint whose turning fields have other shapes than these (another batch, or
        a taigran before 2026-12-25, whose contacts kept their displacements as 2-vectors: one axis more)."""
        for name in self.CHECKPOINTED:
            if name not in state:
                continue
            want, got = tuple(getattr(self, name).shape), np.shape(state[name])
            if got != want:
                vectors = got == (*want, 2)
                raise InputError(
                    "checkpoint", f"rotation_{name} of shape {got}",
                    f"shape {want}: a checkpoint of the same systems"
                    + (" by this version of taigran (whose contacts keep their displacements as signed lengths "
                       "along the tangent); rerun from the start" if vectors else ""),
                )  # fmt: skip

    def restore(self, state: dict[str, np.ndarray], real) -> None:
        """The fields from ``checkpoint()``'s arrays (``Engine.restore`` checks their names and shapes first)."""
        for name in self.CHECKPOINTED:
            dtype = np.int32 if getattr(self, name).dtype == ti.i32 else real
            getattr(self, name).from_numpy(np.ascontiguousarray(state[name], dtype))
        for name in RECORDS:  # (absent from a checkpoint written before they were kept: nothing recorded)
            getattr(self, name).from_numpy(np.asarray(state.get(name, np.zeros(self.B)), np.int32))


@ti.data_oriented
class RotationState(TurningFields):
    """The turning part of B systems of N grains in the register layout, the fields loop and the threads layout: each
    ordered pair's tangential and rolling displacements, dense (see the module docstring)."""

    CHECKPOINTED = ("theta", "xi_t", "xi_r")

    def _declare(self, fs: FieldSet, real) -> None:
        B, N = self.B, self.N
        fs.add("xi_t", real, (B, N, N))  # the tangential displacement of pair (i, j) as i sees it
        if self.ROLLS:
            fs.add("xi_r", real, (B, N, N))  # ... and its rolling displacement (with rolling resistance)

    def _forget_contacts(self) -> None:
        self.xi_t.fill(0)
        if self.ROLLS:
            self.xi_r.fill(0)

    @ti.func
    def rolled(self, b, i, j):
        """Pair (i, j)'s rolling displacement (zero where the law does not roll: no field holds it)."""
        xi_r = ti.cast(0.0, self.xi_t.dtype)
        if ti.static(self.ROLLS):
            xi_r = self.xi_r[b, i, j]
        return xi_r

    @ti.func
    def stored(self, b, i, j):
        """Pair (i, j)'s tangential and rolling displacements as i sees them."""
        return self.xi_t[b, i, j], self.rolled(b, i, j)

    @ti.func
    def keep_pair(self, b, i, j, xi_t, xi_r):
        """Touching pair (i, j)'s displacements after a step, as i sees them, into both rows (a loop that takes
        each pair once): j's tangential one is i's, its rolling one minus i's (signed lengths along each grain's
        own tangent)."""
        self.xi_t[b, i, j] = xi_t
        self.xi_t[b, j, i] = xi_t
        if ti.static(self.ROLLS):
            self.xi_r[b, i, j] = xi_r
            self.xi_r[b, j, i] = 0.0 - xi_r  # (not -xi_r: j's own evaluation of a zero gives +0, as 0 - 0 does)

    @ti.func
    def forget_pair(self, b, i, j):
        """Pair (i, j) apart keeps nothing: zero in both rows, as each grain's own gather writes."""
        self.xi_t[b, i, j] = 0.0
        self.xi_t[b, j, i] = 0.0
        if ti.static(self.ROLLS):
            self.xi_r[b, i, j] = 0.0
            self.xi_r[b, j, i] = 0.0


@ti.data_oriented
class RotationStateNoRolling(RotationState):
    """A RotationState for a law without rolling resistance: no rolling displacements (half the bytes a pair)."""

    CHECKPOINTED = ("theta", "xi_t")
    ROLLS = False


def acquire_rotation(n_systems: int, n_grains: int, owner, rolls: bool = True) -> RotationState:
    """A RotationState of this shape (without rolling displacements where ``rolls`` is False), reused from an
    engine that is gone where one is free (as the State is: new fields after a kernel has run make Taichi compile
    the kernels that take them again)."""
    return pooled(RotationState if rolls else RotationStateNoRolling, n_systems, n_grains, owner)


def dense_bytes(n_systems: int, n_grains: int, rolls: bool = True) -> int:
    """The bytes of a RotationState's displacements: a real for each ordered pair, two with rolling resistance."""
    return n_systems * n_grains * n_grains * (2 if rolls else 1) * element_bytes(backend.real())


def check_dense_memory(n_systems: int, n_grains: int, tangential: str, rolls: bool = True,
                       available: tuple[float, str] | None = None) -> None:  # fmt: skip
    """Refuse (InputError) a small-system batch with friction (the register layout, the fields loop, the threads
    layout: ``RotationState``) whose dense per-pair displacements (N^2 a system)
    need more than the memory available; the engine asks before it makes its State (the State's own ~1 kB a
    grain is the estimate's to count). ``available`` (bytes, where from) is for tests (default:
    estimate.available_memory). Nothing is refused where the memory cannot be read, nor where fields of this
    shape left by an engine that is gone will be reused (their memory is held already)."""
    from ..estimate import available_memory, format_bytes  # (estimate imports the engine package)

    if has_free(RotationState if rolls else RotationStateNoRolling, n_systems, n_grains):
        return
    available = available if available is not None else available_memory()
    need = dense_bytes(n_systems, n_grains, rolls)
    if available is None or need <= available[0]:
        return
    raise InputError(
        "model.tangential",
        tangential,
        f"a batch whose dense rows fit: the small-system layouts keep each ordered pair's tangential "
        f"{'and rolling displacements' if rolls else 'displacement'}, "
        f"{n_systems:,} x {n_grains:,}^2 pairs, ~{format_bytes(need)}, and {format_bytes(available[0])} is "
        f"available ({available[1]}); fewer grains, or the grains layout on the CPU (a binding cutoff, 8 contact "
        "slots a grain: taigran.GrainsEngine)",
    )


@ti.func
def correct_angle(scheme: ti.template(), rot: ti.template(), b, i, a: ti.template(), half_dt2, c0):
    """The scheme's correct on grain i's predicted angle derivatives ``a`` with its torque, I in place of m, and
    ``turns`` in place of the free axes (a held angle keeps its start: no spin, nothing corrected)."""
    return SCHEMES[scheme].correct(a[0], a[1], a[2], a[3], a[4], a[5], half_dt2 / rot.inertia[b, i], rot.torque[b, i],
                                   rot.turns[b, i], c0)  # fmt: skip


# Contacts a grain may keep at once in the grains layout (its slots): 6 for equal discs in a hexagonal packing.
MAX_CONTACTS = 8


@ti.data_oriented
class SlotBuffer:
    """One step's staged angular velocities (``spin``) and contact slots (``j``: the partner, -1 where empty;
    ``t``, ``r``: the tangential and rolling displacements as the slot's grain sees them), fields (B, N[, K]); and
    the rates the tangential law takes (``rate``: the scaled velocity, and ``spin`` itself: the step's middle where
    ``PairLaw.middle_rate``)."""

    def __init__(self, spin, j, t, r, rate):
        self.spin, self.j, self.t, self.r, self.rate = spin, j, t, r, rate
        self.rolls = r is not None  # (no rolling displacements where the law has no rolling: ``r`` None)


@ti.data_oriented
class ContactSlots(TurningFields):
    """The turning part of B systems of N grains in the grains layout: the staged angular velocity the forces read
    (``spin``, as ``px``/``pv`` stage the positions), and each grain's contacts in MAX_CONTACTS slots (the
    partner's index, -1 where empty, and the pair's tangential and rolling displacements as this grain sees
    them), kept by partner, not by the neighbour list: a list rebuild leaves them as they are.

    ``now`` holds them between steps. The half sweep (each pair once) writes the next step's into ``after`` (and
    back, step by step, as it does the staged positions): grain i evaluates each contact with a later grain j
    once, from its own slot, and pushes j's copy of the slots into j's next ones (``pushed[b, j]`` of them so far)
    and its tangential force and torque into ``acc_t``, ``acc_tq``, as the normal force into ``acc``. The
    gather rewrites each grain's own slots in place."""

    K = MAX_CONTACTS
    CHECKPOINTED = ("theta", "slot_j", "slot_t", "slot_r")

    def __init__(self, n_systems: int, n_grains: int):
        super().__init__(n_systems, n_grains)
        rolled = (self.slot_r, self.after_slot_r) if self.ROLLS else (None, None)
        self.now = SlotBuffer(self.spin, self.slot_j, self.slot_t, rolled[0], self.rate)
        self.after = SlotBuffer(self.after_spin, self.after_slot_j, self.after_slot_t, rolled[1], self.after_rate)

    def _declare(self, fs: FieldSet, real) -> None:
        B, N, K = self.B, self.N, MAX_CONTACTS
        for prefix in ("", "after_"):
            fs.add(prefix + "spin", real, (B, N))
            fs.add(prefix + "rate", real, (B, N), 2)  # the scaled velocity the tangential law takes (middle_rate)
            fs.add(prefix + "slot_t", real, (B, N, K))
            if self.ROLLS:
                fs.add(prefix + "slot_r", real, (B, N, K))
            fs.add(prefix + "slot_j", ti.i32, (B, N, K))
        fs.add("acc_t", real, (B, N), 2)  # the half sweep's pushes (zero between sweeps)
        fs.add("acc_tq", real, (B, N))
        fs.add("pushed", ti.i32, (B, N))
        fs.add("overflow", ti.i32, ())  # 1 + the highest grain index (b N + i) with more contacts than slots, else 0

    def _forget_contacts(self) -> None:
        for name in ("spin", "rate", "slot_t", "slot_r", "acc_t", "acc_tq", "pushed"):
            for field in (getattr(self, name, None), getattr(self, "after_" + name, None)):
                if field is not None:
                    field.fill(0)
        self.slot_j.fill(-1)
        self.after_slot_j.fill(-1)
        self.overflow[None] = 0

    def checkpoint(self) -> dict[str, np.ndarray]:
        """The TurningFields' checkpoint, an empty slot's displacements zero: what a slot held before it emptied
        is never read, and differs between the pair loops (which rewrite the slots in place or step by step)."""
        state = super().checkpoint()
        empty = state["slot_j"] < 0
        for name in ("slot_t", "slot_r")[: 2 if self.ROLLS else 1]:
            state[name] = np.where(empty, 0, state[name]).astype(state[name].dtype)
        return state

    def clear_pushes(self) -> None:
        """The half sweep's invariant (nothing pushed between sweeps), whoever held these fields before."""
        self.acc_t.fill(0)
        self.acc_tq.fill(0)
        self.pushed.fill(0)

    @ti.func
    def rolled(self, b, i, s):
        """Slot s of grain i's rolling displacement (zero where the law does not roll: no field holds it)."""
        xi_r = ti.cast(0.0, self.slot_t.dtype)
        if ti.static(self.ROLLS):
            xi_r = self.slot_r[b, i, s]
        return xi_r

    @ti.func
    def stored(self, b, i, j):
        """Pair (i, j)'s tangential and rolling displacements as i sees them (zero where not in i's slots)."""
        xi_t, xi_r = 0.0, 0.0
        for s in ti.static(range(MAX_CONTACTS)):
            if self.slot_j[b, i, s] == j:
                xi_t, xi_r = self.slot_t[b, i, s], self.rolled(b, i, s)
        return xi_t, xi_r


@ti.data_oriented
class ContactSlotsNoRolling(ContactSlots):
    """ContactSlots for a law without rolling resistance: no rolling displacements (128 bytes a grain fewer)."""

    CHECKPOINTED = ("theta", "slot_j", "slot_t")
    ROLLS = False


def acquire_slots(n_systems: int, n_grains: int, owner, rolls: bool = True) -> ContactSlots:
    return pooled(ContactSlots if rolls else ContactSlotsNoRolling, n_systems, n_grains, owner)
