"""The energy ledger: the work each system's dissipative terms took from its grains' motion since its start.

Kept per grain, as a running sum of each step's terms (``COLUMNS``): the normal dashpot of each touching pair
(``physics.pair.dashpot_power`` times dt) and the tangential and rolling laws' dashpots and sliders (their own
account of a step, ``contact.tangential.stored_slider``'s ``lost``, which ``physics.pair.tangential_pair_force``
returns; and a broken contact's springs, ``physics.sums.book_broken``). Each pair is booked once, by its lower
grain i < j, in ascending j, from the state the step's one force evaluation sees; every layout books the same
terms in that order, so the ledger has the same bits in all of them, and summing over the grains (on the host, in
grain order) gives each system's.
Made only where asked (``Engine.record_dissipation``): the kernels of a run without it compile none of this.

The balance it closes: kinetic + potential energy + the ledger = the start's energy, up to the integrator's
error. The ledger takes each step's power at one instant, so that error is of first order in dt where a contact
switches on inside a step (docs/contacts.md, "The energy ledger", gives the measured misses).
"""

import numpy as np
import taichi as ti

from .. import backend
from .state import FieldSet, field_bytes

# The ledger's terms, in the order of its fields' components.
COLUMNS = ("normal_damping", "tangential")
NORMAL, TANGENTIAL = 0, 1


@ti.data_oriented
class Ledger:
    """``work[b, i]``: the dissipated work booked to grain i of system b, one component a term (COLUMNS)."""

    def __init__(self, n_systems: int, n_grains: int):
        self.B, self.N = n_systems, n_grains
        fs = FieldSet()
        fs.add("work", backend.real(), (n_systems, n_grains), len(COLUMNS))
        self._trees = fs.build(self)

    def clear(self) -> None:
        self.work.fill(0)

    def nbytes(self) -> dict[str, int]:
        return {"work": field_bytes(self.work)}

    @ti.func
    def book(self, b, i, term: ti.template(), energy):
        """Add one pair's ``energy`` to grain i's ``term`` (a plain load and store, not an atomic: each grain's
        entry is written by the one thread that evaluates the grain's pairs)."""
        self.work[b, i][term] = self.work[b, i][term] + energy

    @ti.func
    def total(self, b):
        """System b's dissipated work, every term and grain summed (the periodic check's energy balance)."""
        w = 0.0
        for i in range(self.N):
            for term in ti.static(range(len(COLUMNS))):
                w += self.work[b, i][term]
        return w

    def per_system(self) -> np.ndarray:
        """Each system's dissipated work by term, (B, len(COLUMNS)): the grains' entries summed in grain order."""
        # (cumsum adds in sequence, in grain order, where sum would add pairwise)
        return np.cumsum(self.work.to_numpy().astype(float), axis=1)[:, -1]

    def totals(self) -> np.ndarray:
        """Each system's dissipated work, every term and grain summed in ``total``'s order (B,)."""
        return np.cumsum(self.work.to_numpy().reshape(self.B, -1), axis=1)[:, -1]

    def checkpoint(self) -> dict[str, np.ndarray]:
        return {"work": self.work.to_numpy()}

    def restore(self, state: dict[str, np.ndarray], real) -> None:
        self.work.from_numpy(np.ascontiguousarray(state["work"], real))


@ti.data_oriented
class NoLedger:
    """The stand-in the kernels get where nothing is booked: no fields, never read (``ti.static(law.ledger)``)."""


NO_LEDGER = NoLedger()
