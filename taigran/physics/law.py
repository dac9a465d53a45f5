"""The pair law a kernel compiles: which normal law, which damping, whether binding is on; chosen once per batch.

A ``PairLaw`` is a frozen value passed to every kernel as a compile-time argument (``ti.template()``), so a
batch compiles exactly the terms it uses: no dashpot where every k_v is zero, no binding where every k is zero
(the paper's model compiles to the expressions it always did). The loops never look inside it; the ``ti.func``
below (and :mod:`taigran.physics.pair`) do.
"""

# (no ``from __future__ import annotations``: Taichi reads the ti.template() annotations as objects)
from collections.abc import Sequence
from dataclasses import dataclass, replace

import taichi as ti

from ..errors import InputError
from .contact.damping import DAMPING_LAWS, NO_DAMPING
from .contact.normal import NORMAL_LAWS
from .contact.tangential import DEFAULT_FRICTION_VARIANT, NO_ROLLING, NO_TANGENTIAL, TANGENTIAL_LAWS


@dataclass(frozen=True)
class PairLaw:
    normal: str = "linear"
    damping: str = "constant"  # or NO_DAMPING
    binding: bool = True
    tangential: str = NO_TANGENTIAL  # a tangential law (friction): the grains turn
    friction_variant: str = DEFAULT_FRICTION_VARIANT  # contact.tangential.spin_levers
    rolling: str = NO_ROLLING  # rolling resistance ("sds"), with a tangential law
    # Whether the steps record if the contacts slid (engine.Engine.record_sliding): compiled in only where asked,
    # as the per-contact stores cost the frictional step a few per cent (RESULTS 18)
    sliding_record: bool = False
    # Whether the tangential law's choices compile as selects (both sides computed, the taken one kept: the same
    # bits), so that a loop over SIMD lanes packs it (engine.lanes); elsewhere as branches, which a contact at a
    # time runs faster (friction_small.py, RESULTS 20)
    selects: bool = False
    # Whether the steps book the work the dashpots and the tangential law dissipate, per grain
    # (engine.Engine.record_dissipation, engine.ledger): compiled in only where asked, as sliding_record
    ledger: bool = False
    # Whether the tangential law's rate (the contact points' velocity and the spins) is taken at the step's middle
    # from Gear-5's predicted derivatives (integrators.gear5.middle_rate), not at its end: the engine sets it for
    # Gear-5 with the "conserving" variant, whose sticking contact then keeps its energy to second order in dt
    middle_rate: bool = False
    # The sides (physics.wall.SIDES' indices) at which the batch's systems have a flat wall: the loops compile
    # each one's contact (sums.add_walls), nothing where there is none
    walls: tuple = ()
    # Whether each axis (x, y) is periodic (SystemSpec.box): the loops compile the minimum image along it
    # (pair.separation), nothing where neither is
    periodic: tuple = (False, False)

    def without_damping(self) -> "PairLaw":
        """The same law without its dissipative term (FIRE: its velocities are fictitious)."""
        return replace(self, damping=NO_DAMPING)

    @property
    def damped(self) -> bool:
        return self.damping != NO_DAMPING

    @property
    def rotating(self) -> bool:
        """Whether the kernels carry the grains' angles, torques and each contact's tangential displacement."""
        return self.tangential != NO_TANGENTIAL


def law_for(models: Sequence) -> PairLaw:
    """The one law a batch of systems compiles: binding where any system binds, damping where any has a
    non-zero damping coefficient. The systems of a batch share their normal and damping laws."""
    normals = {m.normal for m in models}
    dampings = {m.damping for m in models}
    tangentials = {(m.tangential, m.friction_variant or DEFAULT_FRICTION_VARIANT, m.rolling) for m in models}
    if len(normals) > 1 or len(dampings) > 1 or len(tangentials) > 1:
        raise InputError("model.normal / model.damping / model.tangential",
                         f"{sorted(normals)} / {sorted(dampings)} / {sorted(tangentials)}",
                         "one normal, one damping and one tangential law (and variant) for every system of a "
                         "batch")  # fmt: skip
    tangential, variant, rolling = tangentials.pop()
    damping = dampings.pop() if any(m.has_dashpot for m in models) else NO_DAMPING
    return PairLaw(normal=normals.pop(), damping=damping, binding=any(m.has_binding for m in models),
                   tangential=tangential, friction_variant=variant, rolling=rolling)  # fmt: skip


@ti.func
def normal_force(xi, k, law: ti.template()):
    return ti.static(NORMAL_LAWS[law.normal].force)(xi, k)


@ti.func
def normal_energy(xi, k, law: ti.template()):
    return ti.static(NORMAL_LAWS[law.normal].energy)(xi, k)


@ti.func
def damping_force(xi, xi_dot, c, law: ti.template()):
    return ti.static(DAMPING_LAWS[law.damping].force)(xi, xi_dot, c)


@ti.func
def tangential_force(xi_t, vt, k_t, gamma_t, limit, dt, update: ti.template(), law: ti.template()):
    return ti.static(TANGENTIAL_LAWS[law.tangential].force)(xi_t, vt, k_t, gamma_t, limit, dt, update, law.selects)


@ti.func
def tangential_energy(xi_t, k_t, law: ti.template()):
    return ti.static(TANGENTIAL_LAWS[law.tangential].energy)(xi_t, k_t)
