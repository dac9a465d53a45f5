"""Former home of the batched engine; it lives in :mod:`taigran.engine` now (names kept for callers)."""

from .engine.batched import Simulation
from .engine.systems import (
    CAPPED,
    CLAMP,
    DIVERGED,
    FREE,
    HOLD_X,
    LEFT_END,
    NOT_END,
    RIGHT_END,
    RUNNING,
    SETTLED,
    Diagnostics,
    PackedSystems,
    SettleCriteria,
    SystemSpec,
    pack_systems,
)

__all__ = [
    "CAPPED",
    "CLAMP",
    "DIVERGED",
    "FREE",
    "HOLD_X",
    "LEFT_END",
    "NOT_END",
    "RIGHT_END",
    "RUNNING",
    "SETTLED",
    "Diagnostics",
    "PackedSystems",
    "SettleCriteria",
    "Simulation",
    "SystemSpec",
    "pack_systems",
]
