"""The time-step advisor: is dt small enough for the stiffest contact of the model?

The scale is omega = sqrt(2 k_r / m), the undamped angular frequency of two grains
of mass m in contact (m_eff = m / 2); a contact lasts about pi / omega. The limits
below are the largest omega dt at which every case of ``benchmarks/stability.py``
stayed stable on the 15-grain strip (dt x k_r sweep, with and without the
dashpot, run to a fixed time; benchmarks/RESULTS.md, section 3). The strip's
grains touch up to six neighbours, so its limit sits well below the two-grain
one (Verlet: 0.37 against 0.93 for a pair, theory 2).

* above the scheme's limit the engine refuses the step (the run would blow up,
  or worse, drift without a NaN);
* above WARN_OMEGA_DT (a contact resolved by fewer than ~31 steps; at omega dt = 0.1
  a single collision's restitution error is already 6e-3, 0.7 % of e, for fixed
  Gear-5 and Verlet steps alike: benchmarks/RESULTS.md, problem (a)) it warns.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable
from dataclasses import dataclass

from ..errors import InputError
from ..integrators import SCHEMES

# Measured stability limits of omega dt (benchmarks/stability.py, the 15-grain strip, 2026-12-14),
# kept beside each scheme in the integrators' registry.
STABLE_OMEGA_DT = {name: scheme.STABLE_OMEGA_DT for name, scheme in SCHEMES.items()}
WARN_OMEGA_DT = 0.1
CHECKS = ("refuse", "warn", "off")


class TimeStepWarning(UserWarning):
    """dt resolves a contact with few steps: results are stable but coarse."""


def contact_omega(k_r: float, mass: float) -> float:
    """sqrt(2 k_r / m): the angular frequency of a two-grain contact of equal masses, undamped."""
    return math.sqrt(2.0 * k_r / mass) if k_r > 0 else 0.0


@dataclass(frozen=True)
class Advice:
    omega_dt: float
    level: str  # "ok", "warn" or "refuse"
    message: str
    safe_dt: float  # the largest dt at which no warning is given


def case(dt: float, model, mass: float | None = None) -> tuple[float, float, float, str]:
    """The case ``check`` judges for a step dt and a :class:`taigran.Model`: its contact's stiffness at the
    law's reference overlap (``Model.time_scale``; k_r for the paper's spring), its mass (``mass``, where the
    grains differ: the lightest, whose contact with another as light is the fastest), and k's name."""
    k, _, label = model.time_scale()
    return (float(dt), k, float(model.mass if mass is None else mass), label)


def advise(dt: float, k_r: float, mass: float, scheme: str, label: str | None = None) -> Advice:
    """How dt compares with the contact's time scale for this scheme; ``k_r`` the contact's stiffness,
    ``label`` the phrase naming it (``case``; default "k_r = ...")."""
    omega = contact_omega(k_r, mass)
    if omega == 0.0:
        return Advice(0.0, "ok", "no contact stiffness: nothing to resolve", math.inf)
    wdt = omega * dt
    limit = STABLE_OMEGA_DT[scheme]
    safe_dt = WARN_OMEGA_DT / omega
    steps = math.pi / wdt
    label = f"k_r = {k_r:g}" if label is None else label
    symbol = label.split(" = ")[0]  # the stiffness's own name: "k_r" for the paper's spring, "k" for others
    where = (
        f"dt = {dt:g} with {label}, m = {mass:g} gives omega dt = {wdt:.3g} "
        f"(omega = sqrt(2 {symbol} / m) = {omega:.4g}; a contact lasts ~{steps:.3g} steps)"
    )
    if wdt > limit:
        return Advice(
            wdt,
            "refuse",
            f"{where}, above {scheme}'s measured stability limit omega dt = {limit:g}; "
            f"use dt <= {limit / omega:.3g} (dt <= {safe_dt:.3g} to resolve contacts well)",
            safe_dt,
        )
    if wdt > WARN_OMEGA_DT:
        return Advice(
            wdt,
            "warn",
            f"{where}: stable, but contacts are coarsely resolved above omega dt = {WARN_OMEGA_DT:g}; "
            f"dt <= {safe_dt:.3g} is advised",
            safe_dt,
        )
    return Advice(wdt, "ok", where, safe_dt)


def check(cases: Iterable[tuple], scheme: str, mode: str = "refuse", field: str = "integrator.dt",
          source: str | None = None, warn: bool = True) -> list[Advice]:  # fmt: skip
    """Advise on every ``case`` (dt, k, mass, label); refuse (InputError) or warn (TimeStepWarning) by ``mode``.

    ``mode``: "refuse" stops above the stability limit and warns above the advised one;
    "warn" only warns, whatever the step; "off" says nothing (stress tests, the stability map).
    """
    if mode not in CHECKS:
        raise InputError("integrator.dt_check", mode, f"one of {', '.join(CHECKS)}", source)
    seen: dict[tuple, Advice] = {}
    for dt, k, mass, label in cases:
        key = (float(dt), float(k), float(mass), label)
        if key not in seen:
            seen[key] = advise(*key[:3], scheme, label)
    if mode == "off" or not seen:
        return list(seen.values())
    worst_key, worst = max(seen.items(), key=lambda item: item[1].omega_dt)
    worst_dt = worst_key[0]
    if worst.level == "refuse" and mode == "refuse":
        raise InputError(
            field,
            worst_dt,
            f'a step the scheme can take: {worst.message} (integrator.dt_check = "warn" runs it anyway)',
            source,
        )
    if warn and worst.level in ("refuse", "warn"):
        warnings.warn(worst.message, TimeStepWarning, stacklevel=3)
    return list(seen.values())
