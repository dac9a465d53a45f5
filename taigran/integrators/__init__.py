"""Integrators behind one interface: ``predict(st, b, i)`` and ``correct(st, b, i, half_dt2)``.

Both run inside the engine's step loop; the force is evaluated between them.
"""

from . import gear5, verlet

SCHEMES = {"gear5": gear5, "verlet": verlet}

__all__ = ["SCHEMES", "gear5", "verlet"]
