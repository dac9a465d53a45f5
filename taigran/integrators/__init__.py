"""The integrators, one registry: each scheme is a module with ``NAME``, ``ORDER`` (derivatives kept),
``STABLE_OMEGA_DT`` (its measured stability limit), ``EVENTS`` (whether the event-aware step exists
for it) and the pure ``ti.func``s ``predict`` and ``correct`` on the six scaled derivatives.

Config, the time-step advisor and every engine layout read this registry; a new scheme is a new
module here and one entry below.
"""

from . import gear5, verlet
from .startup import start_up

SCHEMES = {m.NAME: m for m in (gear5, verlet)}

__all__ = ["SCHEMES", "gear5", "start_up", "verlet"]
