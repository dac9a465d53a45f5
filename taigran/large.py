"""Former home of the large-N engine; it lives in :mod:`taigran.engine.grains` now (names kept for callers)."""

from .engine.fire import LargeFire
from .engine.grains import DEFAULT_SKIN, LARGE_N_THRESHOLD, LargeSimulation, use_large
from .physics.truncation import truncation_report, validate_cutoff

__all__ = [
    "DEFAULT_SKIN",
    "LARGE_N_THRESHOLD",
    "LargeFire",
    "LargeSimulation",
    "truncation_report",
    "use_large",
    "validate_cutoff",
]
