"""Which engine layout runs a batch."""

from __future__ import annotations

from collections.abc import Sequence

from .. import backend
from ..errors import InputError
from .base import Engine
from .batched import Simulation
from .grains import LargeSimulation, use_large
from .systems import SystemSpec
from .threads import MAX_GRAINS as THREADS_MAX_GRAINS
from .threads import ThreadSimulation

# Arches whose threads are many and individually slow (a GPU; Vulkan also on lavapipe): small systems
# there run a thread per (system, grain) (engine.threads), not a thread per system.
DEVICE_ARCHES = ("cuda", "vulkan")


def make_engine(
    specs: Sequence[SystemSpec],
    dt: float | Sequence[float],
    scheme: str = "gear5",
    dt_check: str = "refuse",
    events: bool = False,
    cutoff: float | None = None,
    energy_guard: float | None = 0.05,
) -> Engine:
    """Systems in parallel (registers up to 20 grains, fields above) or, with a cutoff and many
    grains, grains in parallel over the cell list. On a GPU (``DEVICE_ARCHES``) systems of up to
    ``threads.MAX_GRAINS`` grains run with their grains in parallel too (``ThreadSimulation``; the
    event-aware step stays in registers).
    ``energy_guard=None`` turns the total-energy guard off, for runs where something does work on the
    systems (an end moved at a set speed)."""
    if use_large(specs[0].n, cutoff):
        if events:
            raise InputError("integrator.events", True, f"false for {specs[0].n} grains (small systems only)")
        return LargeSimulation(specs, dt=dt, scheme=scheme, dt_check=dt_check, energy_guard=energy_guard)
    if backend.actual_arch() in DEVICE_ARCHES and not events and specs[0].n <= THREADS_MAX_GRAINS:
        return ThreadSimulation(specs, dt=dt, scheme=scheme, dt_check=dt_check, energy_guard=energy_guard)
    return Simulation(specs, dt=dt, scheme=scheme, dt_check=dt_check, events=events, energy_guard=energy_guard)
