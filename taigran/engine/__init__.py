"""The engine: system specs, the base engine, its four loop layouts, FIRE and the choice between them.

- ``batched.Simulation``: systems in parallel, grains serial in each, over fields;
  with ``registers`` (automatic up to 20 grains) the whole system stays in registers, stepped by
  one of three kernels with the same bits (``registers``, ``pairs``, ``lanes``: ``plan.register_kernel``);
- ``grains.GrainsEngine``: the grains in parallel over a cell-built neighbour list;
- ``threads.ThreadsEngine``: on a GPU arch, one thread per (system, grain) in each step phase;
- ``fire.Fire``: FIRE minimisation of any of them, with serial or block reductions;
- ``select.make_engine``: the choice a scene's size, cutoff and arch imply.
"""

from .base import Engine
from .batched import BatchedEngine, Simulation
from .fire import Fire, FireStepping, LargeFire
from .grains import GrainsEngine, LargeSimulation
from .plan import LARGE_N_THRESHOLD, Plan, plan, use_large
from .select import make_engine
from .systems import (
    CAPPED,
    CLAMP,
    DIVERGED,
    ENERGY,
    ENERGY_RISE,
    FREE,
    HOLD_X,
    LEFT_END,
    NONFINITE,
    NOT_END,
    OVERLAP,
    RIGHT_END,
    RUNNING,
    SETTLED,
    STATUS_NAMES,
    Diagnostics,
    SettleCriteria,
    Snapshot,
    SystemSpec,
    pack_systems,
)
from .threads import ThreadsEngine

__all__ = [
    "CAPPED",
    "CLAMP",
    "DIVERGED",
    "ENERGY",
    "ENERGY_RISE",
    "FREE",
    "HOLD_X",
    "LARGE_N_THRESHOLD",
    "LEFT_END",
    "NONFINITE",
    "NOT_END",
    "OVERLAP",
    "RIGHT_END",
    "RUNNING",
    "SETTLED",
    "STATUS_NAMES",
    "Diagnostics",
    "Engine",
    "Fire",
    "FireStepping",
    "LargeFire",
    "GrainsEngine",
    "LargeSimulation",
    "BatchedEngine",
    "ThreadsEngine",
    "Plan",
    "plan",
    "SettleCriteria",
    "Simulation",
    "Snapshot",
    "SystemSpec",
    "make_engine",
    "pack_systems",
    "use_large",
]
