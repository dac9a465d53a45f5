"""Initial configurations: the paper's hexagonal strip (Eqs. 17-20), generalised.

Grains are numbered column by column, top to bottom within a column, as in the
paper. Even columns hold ``height`` grains, odd columns ``height - 1``; the first
and last columns are the end (E) grains.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import InputError
from .model import A, E, I


def paper_positions(n: int = 15, diameter: float = 1.0, x0: float = 0.0, y0: float = 0.0) -> np.ndarray:
    """The paper's Eqs. 17-20, literally, for grains i = 0..n-1."""
    out = np.empty((n, 2))
    for i in range(n):
        p = ((i // 5) + i) // 3
        q = (1 - p % 2) * (1 - i % 5) + (p % 2) * (3.5 - i % 5)
        out[i] = (x0 + p * diameter * math.cos(math.pi / 6), y0 + 2 * q * diameter * math.sin(math.pi / 6))
    return out


@dataclass(frozen=True)
class Lattice:
    """A touching hexagonal packing of ``columns`` columns (heights h, h-1, h, ...)."""

    columns: int = 6
    height: int = 3
    diameter: float = 1.0
    x0: float = 0.0
    y0: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.columns, int) or isinstance(self.columns, bool) or self.columns < 2:
            raise InputError("assembly.columns", self.columns, "an integer >= 2")
        if not isinstance(self.height, int) or isinstance(self.height, bool) or self.height < 2:
            raise InputError("assembly.rows", self.height, "an integer >= 2 (odd columns hold one fewer)")

    @cached_property
    def column_sizes(self) -> tuple[int, ...]:
        return tuple(self.height - (p % 2) for p in range(self.columns))

    @property
    def n(self) -> int:
        return sum(self.column_sizes)

    @cached_property
    def column(self) -> np.ndarray:
        """Column index p of every grain."""
        return np.repeat(np.arange(self.columns), self.column_sizes)

    @cached_property
    def positions(self) -> np.ndarray:
        d = self.diameter
        pts = []
        for p, size in enumerate(self.column_sizes):
            top = (size - 1) / 2.0
            for k in range(size):
                pts.append((self.x0 + p * d * math.cos(math.pi / 6), self.y0 + (top - k) * d))
        return np.array(pts)

    @property
    def L0(self) -> float:
        """x-distance between the two end columns."""
        return (self.columns - 1) * self.diameter * math.cos(math.pi / 6)

    @property
    def left(self) -> np.ndarray:
        return self.column == 0

    @property
    def right(self) -> np.ndarray:
        return self.column == self.columns - 1

    @property
    def interior(self) -> np.ndarray:
        """Indices of the grains that may be interstitial."""
        return np.flatnonzero(~(self.left | self.right))


def _grouped(bits: str, sizes: tuple[int, ...]) -> str:
    out, k = [], 0
    for s in sizes:
        out.append(bits[k : k + s])
        k += s
    return " ".join(out)


def parse_config(text: str, lattice: Lattice, field: str = "assembly.config") -> np.ndarray:
    """Grain types from a bitstring (0 = adhesive, 1 = interstitial), spaces optional.

    End-column grains become E and must be written 0. Where spaces are given,
    the groups must be the columns.
    """
    if not isinstance(text, str):
        raise InputError(field, text, "a string of 0s and 1s, e.g. '000 10 100 10 000 00'")
    expected = _grouped("0" * lattice.n, lattice.column_sizes)
    bits = "".join(text.split())
    bad = sorted(set(bits) - {"0", "1"})
    if bad:
        raise InputError(field, text, f"only the characters 0, 1 and spaces (found {''.join(bad)!r})")
    if len(bits) != lattice.n:
        raise InputError(field, text, f"{lattice.n} bits for this lattice (got {len(bits)}), grouped like '{expected}'")
    groups = text.split()
    if len(groups) > 1 and tuple(len(g) for g in groups) != lattice.column_sizes:
        raise InputError(field, text, f"groups that are the columns, like '{_grouped(bits, lattice.column_sizes)}'")
    flags = np.frombuffer(bits.encode(), dtype=np.uint8) - ord("0")
    ends = lattice.left | lattice.right
    if np.any(flags[ends] == 1):
        raise InputError(field, text, "no interstitial (1) in an end column: the end grains are always E")
    types = np.where(flags == 1, I, A).astype(np.int32)
    types[ends] = E
    return types


def format_config(types: np.ndarray, lattice: Lattice) -> str:
    """The grouped bitstring of a type array (E and A print as 0, I as 1)."""
    bits = "".join("1" if t == I else "0" for t in np.asarray(types))
    return _grouped(bits, lattice.column_sizes)


def concentration(types: np.ndarray) -> float:
    """C = N_I / (N_A + N_I), end grains counted as A (Eq. 13)."""
    types = np.asarray(types)
    return float(np.count_nonzero(types == I)) / types.size


def enumerate_configs(lattice: Lattice, n_interstitial: int) -> list[str]:
    """Every placement of ``n_interstitial`` interstitials among the interior grains."""
    interior = lattice.interior
    if not 0 <= n_interstitial <= interior.size:
        raise InputError("n_interstitial", n_interstitial, f"an integer from 0 to {interior.size}")
    out = []
    for chosen in itertools.combinations(interior, n_interstitial):
        types = np.full(lattice.n, A, dtype=np.int32)
        types[list(chosen)] = I
        out.append(format_config(types, lattice))
    return out
