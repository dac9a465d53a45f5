"""Former home of FIRE; it lives in :mod:`taigran.engine.fire` now (names kept for callers)."""

from .engine.fire import ALPHA0, F_ALPHA, F_DEC, F_INC, N_MIN, Fire, FireStepping

__all__ = ["ALPHA0", "F_ALPHA", "F_DEC", "F_INC", "N_MIN", "Fire", "FireStepping"]
