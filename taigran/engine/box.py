"""A batch's periodic box (SystemSpec.box): which axes are periodic, and each system's periods, checked.

Along a periodic axis every pair interacts through the nearest of its images (``physics.pair.separation``: the minimum
image), which holds only where the box is more than twice the longest range of the laws, so that no pair reaches two
images of a grain (and the image of a pair in range is found without a tie): the binding cutoff and the largest grains'
contact distance. Positions are never wrapped: a grain that leaves the box keeps its coordinate, and outputs show it
there (unwrapped, as OVITO reads)."""

import math
from collections.abc import Sequence

import numpy as np

from ..errors import InputError
from ..physics.pair import EXTRA_TERMS, pair_range

AXES = ("x", "y")
WALL_AXIS = {"left": 0, "right": 0, "bottom": 1, "top": 1}


def _periods(spec, b: int) -> tuple[float | None, float | None]:
    box = spec.box
    if box is None:
        return (None, None)
    if not isinstance(box, (tuple, list)) or len(box) != 2:
        raise InputError("SystemSpec.box", box, f"two periods, along x and y, each a length or None (system {b})")
    for a, p in enumerate(box):
        if p is None:
            continue
        if (
            isinstance(p, bool)
            or not isinstance(p, (int, float, np.integer, np.floating))
            or not (math.isfinite(p) and p > 0)
        ):
            raise InputError(f"SystemSpec.box[{a}]", p, f"a period: a finite length > 0, or None (system {b})")
    return (None if box[0] is None else float(box[0]), None if box[1] is None else float(box[1]))


def periodic_axes(systems: Sequence) -> tuple[bool, bool]:
    """Which axes are periodic: the same in every system of a batch (the loops compile one minimum image)."""
    axes = {tuple(p is not None for p in _periods(s, b)) for b, s in enumerate(systems)}
    if len(axes) > 1:
        raise InputError("SystemSpec.box", sorted(axes), "the same periodic axes in every system of a batch")
    return axes.pop()


def periods_of(systems: Sequence, rc: np.ndarray) -> np.ndarray:
    """Each system's periods (B, 2; inf along an open axis), each more than twice its laws' range (the binding cutoff
    ``rc``, where the model binds, and its largest grains' contact distance), and no wall across a periodic axis."""
    out = np.full((len(systems), 2), np.inf)
    for b, s in enumerate(systems):
        periods = _periods(s, b)
        if all(p is None for p in periods):
            continue
        if EXTRA_TERMS:
            raise InputError("SystemSpec.box", s.box, "no periodic axis with an extension pair term (pair.EXTRA_TERMS: "
                             "its range is not known, and the minimum image needs it)")  # fmt: skip
        for side in s.walls or {}:
            if periods[WALL_AXIS.get(side, 0)] is not None:
                axis = AXES[WALL_AXIS[side]]
                raise InputError(f"walls.{side}", s.walls[side], f"no wall across a periodic axis ({axis} is periodic "
                                 f"in system {b})")  # fmt: skip
        binds = s.model.has_binding
        if binds and not math.isfinite(rc[b]):
            raise InputError("model.cutoff", None, "a binding cutoff with a periodic box: every pair binds without "
                             f"one, and the sum over images has no end (system {b})")  # fmt: skip
        reach = float(pair_range(rc[b] if binds else 0.0, float(s.grain_diameters().max())))
        for a, p in enumerate(periods):
            if p is not None:
                if not p > 2 * reach:
                    why = f"a period more than {2 * reach:g}, twice the laws' range (the minimum image: no pair may "
                    raise InputError(f"SystemSpec.box[{a}]", p, why + f"reach two images; system {b})")
                out[b, a] = p
    return out
