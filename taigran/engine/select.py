"""The engine a batch gets: the layout ``engine.plan`` names, built."""

from __future__ import annotations

from collections.abc import Sequence

from ..errors import InputError
from .base import Engine
from .batched import BatchedEngine
from .box import periodic_axes
from .grains import GrainsEngine
from .plan import plan
from .systems import SystemSpec
from .threads import ThreadsEngine


def make_engine(
    specs: Sequence[SystemSpec],
    dt: float | Sequence[float],
    scheme: str = "gear5",
    dt_check: str = "refuse",
    events: bool = False,
    cutoff: float | None = None,
    energy_guard: float | None = 0.05,
    record_sliding: bool = False,
    record_dissipation: bool = False,
) -> Engine:
    """Systems in parallel (registers up to 20 grains, fields above) or, with a cutoff and many
    grains, grains in parallel over the cell list. On a GPU (``plan.DEVICE_ARCHES``) systems of up to
    ``plan.THREADS_MAX_GRAINS`` grains run with their grains in parallel too (``ThreadsEngine``; the
    event-aware step stays in registers).
    ``energy_guard=None`` turns the total-energy guard off, for runs where something does work on the
    systems (an end moved at a set speed). ``record_sliding``: the engine records whether the contacts slid
    (``Engine.record_sliding``); ``record_dissipation``: it books the work its dissipative terms do
    (``Engine.record_dissipation``)."""
    walls = any(s.walls for s in specs)
    periodic = any(periodic_axes(specs))
    layout = plan(len(specs), specs[0].n, cutoff, events, walls=walls, periodic=periodic).layout  # the one rule
    if layout == "grains":
        if events:
            raise InputError("integrator.events", True, f"false for {specs[0].n} grains (small systems only)")
        engine = GrainsEngine(specs, dt=dt, scheme=scheme, dt_check=dt_check, energy_guard=energy_guard)
    elif layout == "threads":
        engine = ThreadsEngine(specs, dt=dt, scheme=scheme, dt_check=dt_check, energy_guard=energy_guard)
    else:
        engine = BatchedEngine(specs, dt=dt, scheme=scheme, dt_check=dt_check, events=events,
                               energy_guard=energy_guard)  # fmt: skip
    if record_sliding:
        engine.record_sliding()
    if record_dissipation:
        engine.record_dissipation()
    return engine
