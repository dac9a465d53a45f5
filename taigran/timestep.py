"""Former home of the time-step advisor; it lives in :mod:`taigran.physics.timestep` now."""

from .physics.timestep import CHECKS, STABLE_OMEGA_DT, WARN_OMEGA_DT, TimeStepWarning, advise, check, contact_omega

__all__ = ["CHECKS", "STABLE_OMEGA_DT", "WARN_OMEGA_DT", "TimeStepWarning", "advise", "check", "contact_omega"]
