"""Errors that taigran raises on purpose: each one is meant to be read by a person."""

from __future__ import annotations

import math
import re

# An error is one line a person reads: a value or an explanation longer than these is shown with its
# middle cut out ("..." as one character, an ellipsis), so a 40,000-column bitstring cannot make it 350 KB.
# Generous enough for any path a message names (a word of its own), and every list of known names.
MAX_VALUE_CHARS = 240  # the value's repr
MAX_VALID_CHARS = 900  # what would be valid
MAX_WORD_CHARS = 240  # one word (no spaces) of what would be valid: an example bitstring, a path
ELLIPSIS = "\u2026"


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
        # The attributes keep the whole texts (callers re-raise with them); the message is shortened.
        shown = shorten(repr(value), MAX_VALUE_CHARS)
        why = shorten(_shorten_words(str(valid), MAX_WORD_CHARS), MAX_VALID_CHARS)
        super().__init__(f"{where}{field} = {shown} is not valid: {why}")


def shorten(text: str, limit: int) -> str:
    """``text`` itself, or its start and end with an ellipsis between: ``limit`` characters in all.

    The end is kept too (a quote that closes, a hint such as "did you mean ...?" that comes last).
    """
    if len(text) <= limit:
        return text
    tail = max(1, limit // 4)
    head = max(1, limit - tail - 1)
    return text[:head] + ELLIPSIS + text[-tail:]


def _shorten_words(text: str, limit: int) -> str:
    """Every run of non-space characters longer than ``limit`` shortened (:func:`shorten`)."""
    if len(text) <= limit:
        return text
    return re.sub(r"\S{" + str(limit + 1) + ",}", lambda m: shorten(m.group(0), limit), text)


class SimulationDiverged(TaigranError, RuntimeError):
    """The state of a system became non-finite, its overlaps ran away or its energy grew.

    ``step`` is where it was first seen: exact for a non-finite position (tested after every step),
    the first periodic check that saw it for the other rules (``check_every`` steps apart).
    ``k_r``, ``k_v`` and ``mass`` (the system's model) let the hint name the contact's time scale when
    the contact is overdamped and has no contact time (``contact_time`` = inf).
    """

    def __init__(
        self,
        system: int,
        step: int,
        grain: int,
        reason: str,
        dt: float,
        contact_time: float,
        check_every: int | None = None,
        k_r: float | None = None,
        k_v: float | None = None,
        mass: float | None = None,
        scale: str | None = None,
    ):
        self.system = system
        self.step = step
        self.grain = grain
        self.reason = reason
        self.dt = dt
        self.contact_time = contact_time
        self.check_every = check_every
        when = f"at step {step}" if not check_every else f"first seen at step {step}, checked every {check_every} steps"
        who = f", grain {grain}" if grain >= 0 else ""
        super().__init__(
            f"system {system} diverged ({when}{who}): {reason}; "
            f"{time_scale_hint(dt, contact_time, k_r, k_v, mass, scale)}"
        )


def time_scale_hint(dt: float, contact_time: float, k_r=None, k_v=None, mass=None, scale: str | None = None) -> str:
    """dt against the contact's time scale, and what to look at.

    Underdamped (the usual case): the contact time pi / omega. Overdamped (k_v at or above critical
    damping sqrt(2 k_r m) for two grains of mass m): no oscillation, so no pi / omega; the scale a
    step must resolve is the faster of the two relaxation times, 1 / (gamma + sqrt(gamma^2 - omega0^2))
    (about m_eff / k_v when strongly overdamped), with m_eff = m / 2, omega0^2 = k_r / m_eff and
    gamma = k_v / (2 m_eff). The advice switches at the same ratio in both: dt = 0.02 of pi / omega,
    omega dt = 0.063, and rate x dt = 0.063. ``scale``: what sets the time scale where it is not the normal
    spring k_r (``Model.time_scale``'s phrase: the tangential or the rolling spring, a Hertz contact's tangent).
    """
    coarse = "the time step is a large fraction of the contact's time scale; reduce integrator.dt"
    fine = (
        "dt is small against the contact's time scale, so look at the initial overlaps, velocities or binding strength"
    )
    if math.isfinite(contact_time) and contact_time > 0:
        ratio = dt / contact_time
        hint = coarse if ratio > 0.02 else fine
        of = "" if scale is None or scale.startswith("k_r") else f", omega from {scale}"
        return f"dt = {dt:g} is {ratio:.3g} of the contact time pi/omega = {contact_time:.6g}{of} ({hint})"
    if None in (k_r, k_v, mass) or not k_r > 0 or not mass > 0:
        return f"dt = {dt:g}; the contact has no finite contact time (overdamped) ({fine})"
    m_eff = mass / 2.0
    omega0 = math.sqrt(k_r / m_eff)
    gamma = k_v / (2.0 * m_eff)
    fast = 1.0 / (gamma + math.sqrt(max(gamma * gamma - omega0 * omega0, 0.0)))
    ratio = dt / fast
    hint = coarse if ratio > 0.02 * math.pi else fine
    return (
        f"the contact is overdamped (k_v = {k_v:g} >= critical damping sqrt(2 k_r m) = "
        f"{math.sqrt(2 * k_r * mass):.4g}), "
        f"so it has no contact time pi/omega; dt = {dt:g} is {ratio:.3g} of its fastest relaxation time "
        f"1/(gamma + sqrt(gamma^2 - omega0^2)) = {fast:.4g} (m_eff/k_v = {m_eff / k_v:.4g}) ({hint})"
    )
