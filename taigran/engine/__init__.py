"""The engine: system specs, the base engine, its three loop layouts, FIRE and the choice between them.

- ``batched.Simulation``: systems in parallel, grains serial in each, over fields;
  with ``registers`` (automatic up to 20 grains) the whole system stays in registers;
- ``grains.LargeSimulation``: the grains in parallel over a cell-built neighbour list;
- ``fire.Fire``: FIRE minimisation of either, with serial or block reductions;
- ``select.make_engine``: the choice a scene's size and cutoff imply.
"""

from .base import Engine
from .batched import Simulation
from .fire import Fire, FireStepping, LargeFire
from .grains import LARGE_N_THRESHOLD, LargeSimulation, use_large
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
    "LargeSimulation",
    "SettleCriteria",
    "Simulation",
    "Snapshot",
    "SystemSpec",
    "make_engine",
    "pack_systems",
    "use_large",
]
