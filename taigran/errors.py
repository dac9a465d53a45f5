"""Errors that taigran raises on purpose: each one is meant to be read by a person."""

from __future__ import annotations


class TaigranError(Exception):
    """Base class of every error taigran raises deliberately."""


class InputError(TaigranError, ValueError):
    """A scene, an override or an argument has a value taigran cannot use.

    The message names the field, the value and what would be valid.
    """

    def __init__(self, field: str, value: object, valid: str, source: str | None = None):
        self.field = field
        self.value = value
        self.valid = valid
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field} = {value!r} is not valid: {valid}")


class SimulationDiverged(TaigranError, RuntimeError):
    """The state of a system became non-finite or its overlaps ran away."""

    def __init__(
        self,
        system: int,
        step: int,
        grain: int,
        reason: str,
        dt: float,
        contact_time: float,
    ):
        self.system = system
        self.step = step
        self.grain = grain
        self.reason = reason
        self.dt = dt
        self.contact_time = contact_time
        ratio = dt / contact_time if contact_time > 0 else float("inf")
        hint = (
            "the time step is a large fraction of the contact time; reduce integrator.dt"
            if ratio > 0.02
            else "dt is small against the contact time, so look at the initial overlaps, velocities or binding strength"
        )
        super().__init__(
            f"system {system} diverged at step {step} (grain {grain}): {reason}; "
            f"dt = {dt:g} is {ratio:.3g} of the contact time pi/omega = {contact_time:.6g} "
            f"({hint})"
        )
