"""The protocols a scene may name: ``PROTOCOLS`` maps ``protocol.kind`` to its
:class:`taigran.protocols.ProtocolSpec`. :mod:`taigran.protocols` fills it when imported (``import taigran``
does); :mod:`taigran.config` reads it when a scene is loaded. Neither of the two imports the other for it.
"""

from __future__ import annotations

PROTOCOLS: dict = {}


def register(spec):
    """Make ``protocol.kind = spec.kind`` a scene's protocol (a later one of the same kind replaces it)."""
    PROTOCOLS[spec.kind] = spec
    return spec
