"""What a protocol is, as the runner sees it: a section, a run and a result that writes itself."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class ProtocolSpec:
    """One kind of experiment.

    ``section`` is the dataclass of the scene's ``[protocol]`` table (a
    :class:`taigran.config.ProtocolSection`: fields, defaults, ``validate``,
    ``validate_scene``). ``run(scene, observers=None, resume=None)`` returns a result
    with ``to_dict()``, ``summary()`` and ``write(out_dir, scene)``, the files beside
    ``results.json``; an interrupted run raises ``interrupts.RunInterrupted`` whose
    state may hold a partial ``result`` and the checkpoint (``sim``, ``meta``).
    """

    kind: str
    section: type
    run: Callable
