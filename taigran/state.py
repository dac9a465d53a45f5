"""Former home of the engine's fields and status codes; see :mod:`taigran.engine.state` and ``.systems``."""

from .engine.state import State
from .engine.systems import (
    CAPPED,
    CLAMP,
    DIVERGED,
    ENERGY,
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
)

__all__ = [
    "CAPPED",
    "CLAMP",
    "DIVERGED",
    "ENERGY",
    "FREE",
    "HOLD_X",
    "LEFT_END",
    "NONFINITE",
    "NOT_END",
    "OVERLAP",
    "RIGHT_END",
    "RUNNING",
    "SETTLED",
    "STATUS_NAMES",
    "State",
]
