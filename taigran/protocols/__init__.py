"""Experiments built on the engine, one module per protocol.

Each protocol module owns its scene section (a :class:`taigran.config.ProtocolSection`
subclass with its fields and checks), its run, and its result's files
(``result.write(out_dir, scene)``). ``PROTOCOLS`` maps ``protocol.kind`` to its
:class:`ProtocolSpec` (the dict lives in :mod:`taigran.registry`, which the scene loader reads); the
loader, the runner, the estimate and the sweep look kinds up there and nowhere else, and ask the
protocol's section what they need (its batch shape, stages, sweep points), so a new protocol is one
module and one ``register`` call.

Protocols know nothing of rendering: they take a validated scene and observers,
drive the engine through :func:`taigran.run.drive` and return plain results.
"""

from __future__ import annotations

from ..registry import PROTOCOLS, register
from ..run import drive
from . import collide, confined, cycle, pack, pull, relax, reproduce, strain
from .base import ProtocolSpec
from .collide import CollideProtocol, CollideResult
from .confined import ConfinedProtocol, ConfinedResult
from .cycle import CycleProtocol, CycleResult
from .pack import PackProtocol, PackResult
from .pull import PullProtocol, PullResult, pull_systems
from .relax import RelaxProtocol, RelaxResult
from .reproduce import ReproduceProtocol, ReproduceResult, fill_series, reproduction_variants
from .settle import (
    Measured,
    Variant,
    default_variants,
    fit_variants,
    make_engine,
    mode_dt,
    random_config,
    settle_and_measure,
    strain_systems,
    strained_positions,
)
from .strain import StrainProtocol, StrainResult

for _module in (collide, strain, reproduce, pull, cycle, relax, pack, confined):
    register(_module.PROTOCOL)

__all__ = [
    "PROTOCOLS",
    "CollideProtocol",
    "CollideResult",
    "ConfinedProtocol",
    "ConfinedResult",
    "CycleProtocol",
    "CycleResult",
    "Measured",
    "PackProtocol",
    "PackResult",
    "ProtocolSpec",
    "PullProtocol",
    "PullResult",
    "RelaxProtocol",
    "RelaxResult",
    "ReproduceProtocol",
    "ReproduceResult",
    "StrainProtocol",
    "StrainResult",
    "Variant",
    "collide",
    "confined",
    "default_variants",
    "drive",
    "fill_series",
    "fit_variants",
    "make_engine",
    "mode_dt",
    "pack",
    "pull",
    "pull_systems",
    "random_config",
    "register",
    "reproduce",
    "reproduction_variants",
    "settle_and_measure",
    "strain",
    "strain_systems",
    "strained_positions",
]
