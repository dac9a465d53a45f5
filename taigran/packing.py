"""Packings of unequal grains, in NumPy: sizes from a list or a distribution, a deposition, and what a packing is
measured by (its packing fraction in a window, its coordination number).

- :func:`draw_diameters`: n diameters, seeded: one value (``mono``), drawn from a list (``list``), or from a
  ``uniform``, ``normal`` or ``lognormal`` distribution between bounds (the normal and log-normal redrawn where
  they fall outside, so the bounds truncate them);
- :func:`deposit`: the grains dropped one at a time, in the order drawn, at a random x between two side walls
  onto a floor, each falling straight down and then rolling down over the grains it lands on until it rests on
  two supports (grains, the floor or a side wall) with its centre between them: the geometric deposition of
  Visscher and Bolsterli (Nature 239, 504, 1972) in 2-D. The walls and the floor exist only here; every grain
  ends touching its supports exactly (to rounding) and overlapping no other;
- :func:`assign_types`: interstitials (I) among the grains by count or by concentration C = N_I / (N_A + N_I),
  the rest adhesive (A), as the paper's Eq. 13 counts them;
- :func:`packing_fraction`: the discs' area inside a rectangle (exact, per disc) over the rectangle's area;
  :func:`interior_window` the rectangle a deposit is measured in, away from its walls, floor and free surface;
- :func:`coordination`: contacts per grain (a pair touches where its distance is below its contact distance,
  ``physics.pair.touching``), of all grains and with the rattlers (fewer than three contacts, removed until none
  is left) left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .model import A, I
from .physics.pair import contact_distance, touching

DISTRIBUTIONS = ("mono", "list", "uniform", "normal", "lognormal")
MAX_REDRAWS = 1000  # rounds of redrawing a truncated distribution's outliers before it is called empty
RATTLER_CONTACTS = 3  # a grain held by fewer contacts than this (d + 1 in 2-D) carries no load: a rattler


def check_sizes(distribution: str, mean: float = 1.0, std: float = 0.0, lo: float = 0.0, hi: float = math.inf,
                sizes=(), field: str = "protocol", source: str | None = None) -> None:  # fmt: skip
    """Refuse (InputError) a size distribution with no positive sizes, or bounds it cannot have: what
    :func:`draw_diameters` needs of its arguments. ``field`` prefixes the fields' names in the message."""
    finite = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)  # noqa: E731
    if distribution not in DISTRIBUTIONS:
        raise InputError(f"{field}.distribution", distribution, f"one of {', '.join(DISTRIBUTIONS)}", source)
    if distribution == "list":
        if not (len(sizes) and all(finite(v) and v > 0 for v in sizes)):
            raise InputError(f"{field}.sizes", list(sizes), 'diameters > 0 to draw from (distribution = "list")',
                             source)  # fmt: skip
        return
    if distribution != "uniform" and not (finite(mean) and mean > 0):
        raise InputError(f"{field}.size_mean", mean, f"a diameter > 0 ({distribution} sizes)", source)
    if distribution == "mono":
        return
    if not (finite(lo) and finite(hi) and 0 < lo < hi):
        raise InputError(f"{field}.size_min / size_max", [lo, hi],
                         f"bounds 0 < size_min < size_max ({distribution} sizes)", source)  # fmt: skip
    if distribution != "uniform" and not (finite(std) and std > 0):
        raise InputError(f"{field}.size_std", std, f"a standard deviation > 0 ({distribution} sizes)", source)


def draw_diameters(n: int, rng: np.random.Generator, distribution: str, mean: float = 1.0, std: float = 0.0,
                   lo: float = 0.0, hi: float = math.inf, sizes=(), field: str = "protocol",
                   source: str | None = None) -> np.ndarray:  # fmt: skip
    """n diameters (module docstring); ``lo`` .. ``hi`` bound ``uniform`` (its range), ``normal`` and
    ``lognormal`` (``mean`` and ``std`` are the diameter's own, not its logarithm's)."""
    check_sizes(distribution, mean, std, lo, hi, sizes, field, source)
    if distribution == "mono":
        return np.full(n, float(mean))
    if distribution == "list":
        values = np.asarray(sizes, dtype=float)
        return values[rng.integers(0, values.size, n)]
    if distribution == "uniform":
        return rng.uniform(lo, hi, n)
    if distribution == "normal":
        draw = lambda k: rng.normal(mean, std, k)  # noqa: E731
    else:
        sigma2 = math.log1p((std / mean) ** 2)
        draw = lambda k: rng.lognormal(math.log(mean) - 0.5 * sigma2, math.sqrt(sigma2), k)  # noqa: E731
    out = draw(n)
    for _ in range(MAX_REDRAWS):
        bad = (out < lo) | (out > hi)
        if not bad.any():
            return out
        out[bad] = draw(int(bad.sum()))
    raise InputError(f"{field}.size_min / size_max", [lo, hi],
                     f"bounds that hold a fair part of the {distribution} distribution of mean {mean:g} and "
                     f"std {std:g} ({MAX_REDRAWS} rounds of redrawing left grains outside)", source)  # fmt: skip


def deposit(diameters: np.ndarray, width: float, rng: np.random.Generator) -> np.ndarray:
    """Centres (n, 2) of the grains deposited in the order given between walls at x = 0 and x = width onto a
    floor at y = 0 (module docstring)."""
    d = np.asarray(diameters, dtype=float)
    if not width >= d.max():
        raise InputError("protocol.width", width, f"at least the largest diameter, {d.max():g}")
    grid = _Grid(float(d.max()))
    out = np.zeros((d.size, 2))
    for k, dk in enumerate(d):
        r = 0.5 * dk
        x = rng.uniform(r, width - r) if width > dk else 0.5 * width
        out[k] = _settle_one(grid, out, d, r, x, width, rng)
        grid.add(k, out[k])
    return out


class _Grid:
    """The grains placed so far in square cells of the largest diameter, and each column's highest occupied row:
    a fall looks down its own columns from their top, a roll at the cells around its support."""

    def __init__(self, w: float):
        self.w = w
        self.cells: dict[tuple[int, int], list[int]] = {}
        self.top: dict[int, int] = {}

    def cell(self, p) -> tuple[int, int]:
        return int(p[0] // self.w), int(p[1] // self.w)

    def add(self, k: int, p) -> None:
        cx, cy = self.cell(p)
        self.cells.setdefault((cx, cy), []).append(k)
        self.top[cx] = max(self.top.get(cx, -1), cy)

    def around(self, p, reach: int) -> np.ndarray:
        cx, cy = self.cell(p)
        got = [k for i in range(cx - reach, cx + reach + 1) for j in range(cy - reach, cy + reach + 1)
               for k in self.cells.get((i, j), ())]  # fmt: skip
        return np.asarray(got, dtype=np.int64)

    def falling(self, x: float, y: float):
        """Rows of grains below height y in the three columns around x, from the highest down: (row, grains)."""
        cx = int(x // self.w)
        cols = range(cx - 1, cx + 2)
        start = max((self.top.get(c, -1) for c in cols), default=-1)
        if math.isfinite(y):
            start = min(start, int(y // self.w) + 1)
        for row in range(start, -1, -1):
            got = [k for c in cols for k in self.cells.get((c, row), ())]
            if got:
                yield row, np.asarray(got, dtype=np.int64)


def _land(grid: _Grid, x: np.ndarray, d: np.ndarray, r: float, pos: np.ndarray, skip: int):
    """The highest grain a grain of radius r falling straight down from ``pos`` lands on, and the height of its
    centre there (-1 and -inf where it reaches no grain)."""
    best_y, best = -math.inf, -1
    for row, cand in grid.falling(pos[0], pos[1]):
        if best >= 0 and best_y >= (row + 2) * grid.w:  # no grain of a lower row can hold it higher
            break
        cand = cand[cand != skip]
        reach = r + 0.5 * d[cand]
        dx = np.abs(x[cand, 0] - pos[0])
        y_land = np.where(dx < reach, x[cand, 1] + np.sqrt(np.maximum(reach**2 - dx**2, 0.0)), -math.inf)
        if math.isfinite(pos[1]):
            y_land = np.where(y_land <= pos[1] + 1e-12 * max(1.0, abs(pos[1])), y_land, -math.inf)
        if y_land.size and y_land.max() > best_y:
            m = int(np.argmax(y_land))
            best_y, best = float(y_land[m]), int(cand[m])
    return best, best_y


def _settle_one(grid: _Grid, x: np.ndarray, d: np.ndarray, r: float, x0: float, width: float, rng) -> np.ndarray:
    """Where one grain of radius r dropped at x0 comes to rest (fall, then roll over each support in turn)."""
    pos = np.array([x0, math.inf])
    skip = -1  # the grain just rolled off (falling from its side, it is touched but not landed on)
    for _ in range(10000):
        j, y = _land(grid, x, d, r, pos, skip)
        if j < 0 or y <= r:
            return np.array([pos[0], r])  # on the floor
        pos = np.array([pos[0], y])
        side = np.sign(pos[0] - x[j, 0]) or (1.0 if rng.random() < 0.5 else -1.0)
        # roll over j (and on, over the next support, while the centre is not between two)
        for _ in range(10000):
            kind, pos, k = _roll(grid, x, d, r, pos, j, side, width)
            if kind == "floor" or kind == "wall":
                return pos
            if kind == "off":  # past j's side: fall again, not onto j
                skip = j
                break
            # resting on j and k: stable when the centre lies between them; else it rolls on over k
            if (x[k, 0] - pos[0]) * side >= 0:
                return pos
            j = k
    raise RuntimeError("deposit: a grain found no rest in 10000 moves")  # pragma: no cover


def _roll(grid: _Grid, x: np.ndarray, d: np.ndarray, r: float, pos: np.ndarray, j: int, side: float,
          width: float):  # fmt: skip
    """Roll the grain at ``pos`` (touching j) over j towards ``side`` until it meets a grain, the floor or a wall,
    or leaves j at its side: ("grain", pos, k), ("floor", pos, -1), ("wall", pos, -1) or ("off", pos, -1)."""
    c = x[j]
    R = r + 0.5 * d[j]
    a0 = math.atan2(pos[0] - c[0], pos[1] - c[1])  # from the vertical, positive towards +x
    a_end = side * 0.5 * math.pi  # rolling runs from a0 to the side
    best, what, hit = a_end, "off", -1
    # the floor: c_y + R cos(a) = r, reached before j's side where j's centre lies below r
    if c[1] < r:
        a = side * math.acos(min(max((r - c[1]) / R, -1.0), 1.0))
        if (a - a0) * side >= -1e-15 and (best - a) * side > 0:
            best, what = a, "floor"
    # a wall: c_x + R sin(a) = r or width - r; a grain already at it (fallen along it) rests there
    wall = width - r if side > 0 else r
    if (pos[0] - wall) * side >= -1e-12 * max(1.0, width):
        return "wall", np.array([wall, pos[1]]), -1
    s = (wall - c[0]) / R
    if abs(s) <= 1.0:
        a = math.asin(s)
        if (a - a0) * side >= -1e-12 and (best - a) * side > 0:
            best, what = a, "wall"
    cand = grid.around(c, 2)
    cand = cand[cand != j]
    if cand.size:
        p = x[cand] - c
        q = np.hypot(p[:, 0], p[:, 1])
        rk = r + 0.5 * d[cand]
        # the grain's centre on j's circle (radius R) at distance rk from k: the circles' intersections
        cos_g = (R**2 + q**2 - rk**2) / (2 * R * q)
        ok = (np.abs(cos_g) <= 1.0) & (q > 0)
        phi = np.arctan2(p[:, 0], p[:, 1])  # k's direction from the vertical
        g = np.arccos(np.clip(cos_g, -1.0, 1.0))
        # the arc phi - g .. phi + g lies inside k's reach: rolling towards side, it enters at phi - side g (the
        # other end is where a grain it rolls away from, as from its last support, lets go)
        a = phi - side * g
        a = (a - a0 + math.pi) % (2 * math.pi) - math.pi + a0  # the branch nearest a0
        reach = ok & ((a - a0) * side >= -1e-12) & ((best - a) * side > 0)
        if reach.any():
            m = int(np.argmin(np.where(reach, (a - a0) * side, math.inf)))
            best, what, hit = float(a[m]), "grain", int(cand[m])
    new = c + R * np.array([math.sin(best), math.cos(best)])
    if what == "floor":
        new[1] = r
    elif what == "wall":
        new[0] = wall
    return what, new, hit


def strip_order(x: np.ndarray, width: float = 1.0) -> np.ndarray:
    """The permutation that numbers points by vertical strips of ``width``, left to right, each from the bottom up:
    the order the lattices are numbered in (their columns), in which the grains layout's neighbours lie near in
    memory and its index ranges cut few contacts (benchmarks/packing_order.py: a deposit of 1e5 grains steps 1.09x
    faster so than in the order it fell, a shuffled block 6x)."""
    return np.lexsort((x[:, 1], np.floor((x[:, 0] - x[:, 0].min()) / width)))


def assign_types(n: int, rng: np.random.Generator, concentration: float = 0.0, count: int | None = None) -> np.ndarray:
    """n grain types: ``count`` interstitials (or round(C n)), chosen by ``rng``, the rest adhesive."""
    types = np.full(n, A, dtype=np.int32)
    k = int(round(concentration * n)) if count is None else int(count)
    types[rng.choice(n, k, replace=False)] = I
    return types


def disc_area_below(cx, cy, R, a, b):
    """Area of each disc (centre cx, cy, radius R) with x <= a and y <= b, in closed form (arrays broadcast)."""
    u, v = np.asarray(a - cx, float), np.asarray(b - cy, float)
    R = np.asarray(R, float)

    def S(t):  # the integral of sqrt(R^2 - x^2) from 0 to t
        t = np.clip(t, -R, R)
        return 0.5 * (t * np.sqrt(np.maximum(R**2 - t**2, 0.0)) + R**2 * np.arcsin(np.clip(t / R, -1.0, 1.0)))

    top = np.minimum(np.maximum(u, -R), R)
    c = np.sqrt(np.maximum(R**2 - np.minimum(v**2, R**2), 0.0))  # where the chord's top meets y = b
    # |x| < c: the chord runs from -s(x) to b (b + s); |x| >= c: whole (2 s) where b >= 0, nothing where b < 0
    mid_hi = np.minimum(top, c)
    mid = np.where(top > -c, v * (mid_hi + c) + S(mid_hi) - S(-c), 0.0)
    left = np.where(v >= 0, 2.0 * (S(np.minimum(top, -c)) - S(-R)), 0.0)
    right = np.where((v >= 0) & (top > c), 2.0 * (S(top) - S(c)), 0.0)
    area = left + mid + right
    return np.where(v >= R, 2.0 * (S(top) - S(-R)), np.where(v <= -R, 0.0, area))


def packing_fraction(positions: np.ndarray, diameters: np.ndarray, window) -> float:
    """The fraction of the rectangle ``window`` = (x0, y0, x1, y1) the discs cover (they do not overlap)."""
    x0, y0, x1, y1 = window
    if not (x1 > x0 and y1 > y0):
        return math.nan
    cx, cy, R = positions[:, 0], positions[:, 1], 0.5 * np.asarray(diameters, float)
    inside = (disc_area_below(cx, cy, R, x1, y1) - disc_area_below(cx, cy, R, x0, y1)
              - disc_area_below(cx, cy, R, x1, y0) + disc_area_below(cx, cy, R, x0, y0))  # fmt: skip
    return float(inside.sum() / ((x1 - x0) * (y1 - y0)))


def interior_window(positions: np.ndarray, diameters: np.ndarray, margin: float = 2.0):
    """The rectangle a packing's bulk is measured in: ``margin`` largest diameters in from its sides and its
    bottom, and as far below the lowest point of its free surface (the top of its highest grain in each strip of
    one largest diameter's width)."""
    d_max = float(np.max(diameters))
    x, y, top = positions[:, 0], positions[:, 1], positions[:, 1] + 0.5 * np.asarray(diameters)
    lo, hi = x.min() - 0.5 * d_max, x.max() + 0.5 * d_max
    strips = np.minimum(((x - lo) // d_max).astype(int), max(int((hi - lo) // d_max) - 1, 0))
    surface = min(top[strips == s].max() for s in np.unique(strips))
    m = margin * d_max
    return (lo + m, y.min() - 0.5 * d_max + m, hi - m, surface - m)


@dataclass
class Coordination:
    """Contacts of a packing: ``Z`` = 2 contacts / grains over all grains; ``Z_mechanical`` the same over the grains
    left when the rattlers are removed (NaN where none is left), ``rattlers`` their number."""

    contacts: int
    Z: float
    Z_mechanical: float
    rattlers: int


def contact_pairs(positions: np.ndarray, diameters: np.ndarray) -> np.ndarray:
    """The pairs (i < j) in contact (distance below their contact distance), (P, 2)."""
    d = np.asarray(diameters, float)
    n = len(d)
    order = np.argsort(positions[:, 0], kind="stable")
    xs = positions[order, 0]
    d_max = d.max()
    out = []
    for a in range(n):  # sweep in x: partners within one largest diameter to the right
        i = order[a]
        b = np.searchsorted(xs, xs[a] + d_max, side="right")
        js = order[a + 1 : b]
        if js.size == 0:
            continue
        dist = np.hypot(positions[js, 0] - positions[i, 0], positions[js, 1] - positions[i, 1])
        hit = js[touching(dist, contact_distance(d[i], d[js]))]
        out.extend((min(i, j), max(i, j)) for j in hit)
    return np.array(sorted(out), dtype=np.int64).reshape(-1, 2)


def coordination(positions: np.ndarray, diameters: np.ndarray) -> Coordination:
    """Contacts per grain, of all grains and of the load-bearing ones (module docstring)."""
    pairs = contact_pairs(positions, diameters)
    n = len(diameters)
    keep = np.ones(n, bool)
    while True:
        live = keep[pairs[:, 0]] & keep[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
        count = np.bincount(pairs[live].ravel(), minlength=n) if len(pairs) else np.zeros(n, int)
        drop = keep & (count < RATTLER_CONTACTS)
        if not drop.any():
            break
        keep &= ~drop
    left = int(keep.sum())
    z_mech = 2.0 * int(live.sum()) / left if left else math.nan
    return Coordination(int(len(pairs)), 2.0 * len(pairs) / n, z_mech, n - left)
