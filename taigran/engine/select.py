"""Which engine layout runs a batch."""

from __future__ import annotations

from collections.abc import Sequence

from ..errors import InputError
from .base import Engine
from .batched import Simulation
from .grains import LargeSimulation, use_large
from .systems import SystemSpec


def make_engine(
    specs: Sequence[SystemSpec],
    dt: float | Sequence[float],
    scheme: str = "gear5",
    dt_check: str = "refuse",
    events: bool = False,
    cutoff: float | None = None,
) -> Engine:
    """Systems in parallel (registers up to 20 grains, fields above) or, with a cutoff and many
    grains, grains in parallel over the cell list."""
    if use_large(specs[0].n, cutoff):
        if events:
            raise InputError("integrator.events", True, f"false for {specs[0].n} grains (small systems only)")
        return LargeSimulation(specs, dt=dt, scheme=scheme, dt_check=dt_check)
    return Simulation(specs, dt=dt, scheme=scheme, dt_check=dt_check, events=events)
