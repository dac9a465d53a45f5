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


@dataclass(frozen=True)
class PairLaw:
    normal: str = "linear"
    damping: str = "constant"  # or NO_DAMPING
    binding: bool = True

    def without_damping(self) -> "PairLaw":
        """The same law without its dissipative term (FIRE: its velocities are fictitious)."""
        return replace(self, damping=NO_DAMPING)

    @property
    def damped(self) -> bool:
        return self.damping != NO_DAMPING


def law_for(models: Sequence) -> PairLaw:
    """The one law a batch of systems compiles: binding where any system binds, damping where any has a
    non-zero damping coefficient. The systems of a batch share their normal and damping laws."""
    normals = {m.normal for m in models}
    dampings = {m.damping for m in models}
    if len(normals) > 1 or len(dampings) > 1:
        raise InputError("model.normal / model.damping", f"{sorted(normals)} / {sorted(dampings)}",
                         "one normal law and one damping law for every system of a batch")  # fmt: skip
    damping = dampings.pop() if any(m.has_dashpot for m in models) else NO_DAMPING
    return PairLaw(normal=normals.pop(), damping=damping, binding=any(m.has_binding for m in models))


@ti.func
def normal_force(xi, k, law: ti.template()):
    return ti.static(NORMAL_LAWS[law.normal].force)(xi, k)


@ti.func
def normal_energy(xi, k, law: ti.template()):
    return ti.static(NORMAL_LAWS[law.normal].energy)(xi, k)


@ti.func
def damping_force(xi, xi_dot, c, law: ti.template()):
    return ti.static(DAMPING_LAWS[law.damping].force)(xi, xi_dot, c)
