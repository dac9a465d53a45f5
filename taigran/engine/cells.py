"""Cell-list neighbour search for large assemblies: a Verlet list with a skin, built through cells.

For a batch of B systems of N grains (B = 1 is the usual large-assembly case), each
build does, in Taichi:

1. the bounding box of each system's reference positions (atomic min / max: exact, so
   order-independent);
2. a grid over that box with cells at least ``radius + skin`` wide (a 1e-6 margin covers
   rounding at cell borders; a system gets at most N + 16 cells, so a dilute or far-flung
   system gets wider cells, never a wrong list);
3. a counting sort of the grains by cell: atomic count per cell, a serial prefix sum,
   atomic scatter;
4. for every grain, the grains in the 3 x 3 cells around its own whose distance is below
   ``radius + skin``: a count pass, a serial prefix sum (CSR offsets), a fill pass, and
   each grain's list sorted by grain index.

5. for the half sweep (``taigran.engine.grains``): where each grain's list passes its own index
   (``mid``), and whether all its neighbours lie in its own range of grain indices (``inner``):
   the grains of a system are cut into ``ranges`` contiguous index ranges of about equal numbers of list
   entries (a sweep's cost; not of grains, which differ in neighbours where the density does), one serial
   sweep each.

Step 4's sort makes the list unique: it does not depend on the grid, on the order the
atomics ran in, or on when the list was built. A force gathered over it in list order is
the all-pairs sum over ascending j with the pairs beyond the cut left out, so it is
bit-reproducible and equals an all-pairs sum with the same cutoff to the last bit.

The list stays valid while no grain has moved more than ``skin / 2`` from its reference
position: any pair closer than ``radius`` then was closer than ``radius + skin`` at the
build. The engine checks that every step and rebuilds when it fails.

Memory: per grain the reference position (2 reals), cell index, sorted slot, neighbour
count, CSR offset, half-list offset and range flag (6 int32), the neighbour entries themselves (int32, about
pi (radius + skin)^2 times the number density, with 10 % slack at the first build and 30 % when a later
build outgrows it), and two int32 per cell.
"""

import math

import numpy as np
import taichi as ti

from .. import backend
from ..errors import InputError
from .state import pooled

MARGIN = 1e-6  # cells are (1 + MARGIN) (radius + skin) wide at least: rounding never loses a pair
# The neighbour array is allocated this much larger than the first build needs, and GROWTH times what a later
# build needs when it outgrows the array (a new array: the kernels that read it compile again, seconds). A settle
# or a small strain changes the entries by a few per cent; a list that must grow once is in a run that compacts.
SLACK = 1.1
GROWTH = 1.3
EXTRA_CELLS = 16  # cells per system: at most N + EXTRA_CELLS
MAX_RANGES = 1024  # index ranges per system of the half sweep (one a thread)


class ListFields:
    """A NeighbourList's fields for B systems of N grains; the neighbour array grows as lists need."""

    FIELDS = ("ref", "list_r2", "half_skin2", "lo", "hi", "bad", "origin", "inv_w", "shape", "listed", "cell_of",
              "cell_count", "cell_start", "cell_sorted", "count", "start", "mid", "inner", "bounds")  # fmt: skip

    def __init__(self, n_systems: int, n_grains: int):
        real = backend.real()
        B, N = n_systems, n_grains
        n_cells = B * (N + EXTRA_CELLS)
        self.ref = ti.Vector.field(2, real, shape=(B, N))  # positions the list was built at
        self.list_r2 = ti.field(real, shape=B)  # (radius + skin)^2
        self.half_skin2 = ti.field(real, shape=B)  # (skin / 2)^2: a grain may move this far (squared)
        self.lo = ti.Vector.field(2, real, shape=B)  # bounding box of the reference positions
        self.hi = ti.Vector.field(2, real, shape=B)
        self.bad = ti.field(ti.i32, shape=B)  # grains with a non-finite reference position
        self.origin = ti.Vector.field(2, real, shape=B)  # grid: lower corner, cells per length, shape
        self.inv_w = ti.Vector.field(2, real, shape=B)
        self.shape = ti.Vector.field(2, ti.i32, shape=B)
        self.listed = ti.field(ti.i32, shape=B)  # 0: no neighbours at all (non-finite positions)
        self.cell_of = ti.field(ti.i32, shape=B * N)  # global cell index of each grain
        self.cell_count = ti.field(ti.i32, shape=n_cells)
        self.cell_start = ti.field(ti.i32, shape=n_cells + 1)
        self.cell_sorted = ti.field(ti.i32, shape=B * N)  # global grain ids, grouped by cell
        self.count = ti.field(ti.i32, shape=B * N)  # neighbours of each grain
        self.start = ti.field(ti.i32, shape=B * N + 1)  # CSR offsets into nbr
        self.mid = ti.field(ti.i32, shape=B * N)  # first entry of each grain's list above its own index
        self.inner = ti.field(ti.i32, shape=B * N)  # 1: every neighbour is in the grain's own range
        self.bounds = ti.field(ti.i32, shape=(B, MAX_RANGES + 1))  # range r of system b: bounds[b, r] .. [b, r + 1]
        self.nbr = None  # ti.field(ti.i32) of self.length entries, reallocated when it must grow
        self.length = 0
        self._tree = None

    def hold(self, capacity: int) -> None:
        """Make ``nbr`` at least ``capacity`` long (a new array, for which the kernels compile again, only when
        it must grow)."""
        if capacity <= self.length:
            return
        if self._tree is not None:
            self._tree.destroy()
        fb = ti.FieldsBuilder()
        nbr = ti.field(ti.i32)
        fb.dense(ti.i, capacity).place(nbr)
        self._tree = fb.finalize()
        self.nbr, self.length = nbr, capacity


@ti.data_oriented
class NeighbourList:
    """Per-system neighbour lists of ``n_grains`` grains within ``radius + skin``.

    ``radius`` and ``skin`` are absolute lengths, one per system or one for all.
    Fill ``ref`` (shape (B, N), the positions to build at), then call ``build()``.
    Afterwards grain ``i`` of system ``b`` has the neighbours ``nbr[k]`` (grain indices
    within the system, ascending) for ``k`` in ``start[b * N + i] .. start[b * N + i + 1] - 1``.
    """

    def __init__(self, n_systems: int, n_grains: int, radius, skin, ranges: int = 1):
        backend.ensure()
        real = backend.real()
        self.real = real
        self.B, self.N = int(n_systems), int(n_grains)
        if self.B < 1 or self.N < 1:
            raise InputError("NeighbourList", (n_systems, n_grains), "at least one system of one grain")
        B, N = self.B, self.N
        radius = np.broadcast_to(np.asarray(radius, dtype=float), (B,)).copy()
        skin = np.broadcast_to(np.asarray(skin, dtype=float), (B,)).copy()
        if np.any(~(radius > 0)):
            raise InputError("cutoff", radius.tolist(), "a radius > 0 (infinite means every pair)")
        if np.any(~np.isfinite(skin)) or np.any(skin < 0):
            raise InputError("skin", skin.tolist(), "a finite skin >= 0")
        self.radius = radius
        self.skin = skin
        self.ranges = max(1, min(int(ranges), N, MAX_RANGES))  # index ranges per system for the half sweep
        # the stride of every loop over the ranges (backend.spread: a thread a range; the grains layout's too)
        self.spread = backend.spread(B * self.ranges) if backend.actual_arch() == "cpu" else 1
        self.list_radius = radius + skin
        self.cell_width = self.list_radius * (1.0 + MARGIN)
        self.ncap = N + EXTRA_CELLS

        # Fields pooled by shape (engine.state.pooled): a list of a shape made before runs the kernels
        # compiled for it.
        self._fields = pooled(ListFields, B, N, self)
        for name in ListFields.FIELDS:
            setattr(self, name, getattr(self._fields, name))
        # Entries this list needs (as a list made fresh would allocate them: what nbytes reports); the
        # pooled array may be longer, left by an earlier list of this shape.
        self.capacity = 0
        self.builds = 0
        self.grids: list[dict] = []
        self._split_evenly()  # until the first build counts the pairs

    # ------------------------------------------------------------------ build
    def build(self) -> None:
        """Build every system's list at the positions in ``ref``."""
        box = np.zeros((self.B, 5), _np_real())
        self._bounds(box)
        lo, hi, bad = box[:, 0:2].astype(float), box[:, 2:4].astype(float), box[:, 4]
        real = np.zeros((self.B, 6))
        ints = np.ones((self.B, 3), np.int32)
        real[:, 4] = self.list_radius**2
        real[:, 5] = (0.5 * self.skin) ** 2
        grids = []
        for b in range(self.B):
            if bad[b] or not (np.all(np.isfinite(lo[b])) and np.all(np.isfinite(hi[b]))):
                ints[b, 2] = 0  # a diverged system: no neighbours rather than a garbage grid
                grids.append({"listed": False})
                continue
            ext = np.maximum(hi[b] - lo[b], 0.0)
            n = grid_shape(ext, self.cell_width[b], self.ncap)
            real[b, 0:2] = lo[b]
            real[b, 2:4] = np.where(ext > 0, n / np.where(ext > 0, ext, 1.0), 0.0)
            ints[b, 0:2] = n
            grids.append({"listed": True, "origin": lo[b].tolist(), "extent": ext.tolist(),
                          "shape": n.tolist(), "cell": (ext / n).tolist()})  # fmt: skip
        self._put_grid(real.astype(_np_real()), ints)
        self._sort_by_cell()
        total = int(self._count_neighbours())
        if self.capacity == 0 or total > self.capacity:
            self._allocate(max(int(total * (SLACK if self.capacity == 0 else GROWTH)) + 64, 1024))
        self._fill(self.nbr)
        self._mark(self.nbr)
        self.builds += 1
        self.grids = grids

    def _allocate(self, capacity: int) -> None:
        if capacity >= 2**31 - 1:
            raise InputError("cutoff", self.radius.tolist(), "a cutoff whose neighbour list fits int32")
        self.capacity = capacity
        self._fields.hold(capacity)

    @property
    def nbr(self):
        """The neighbour entries (a ``ti.field(ti.i32)`` of at least ``capacity``; None before a build)."""
        return self._fields.nbr

    @ti.kernel
    def _bounds(self, out: ti.types.ndarray()):
        for b in range(self.B):
            self.lo[b] = ti.Vector([ti.math.inf, ti.math.inf], self.real)
            self.hi[b] = ti.Vector([-ti.math.inf, -ti.math.inf], self.real)
            self.bad[b] = 0
        # one task a range, each range's box and count of bad grains summed serially and then merged: atomics on
        # the same four numbers from every grain made the threads contend (5x slower on two threads than on one)
        S = ti.static(self.spread)
        for u in range(self.B * self.ranges * S):
            if u % S != 0:
                continue
            b, lo, hi = self.task_range(u // S)
            box_lo = ti.Vector([ti.math.inf, ti.math.inf], self.real)
            box_hi = ti.Vector([-ti.math.inf, -ti.math.inf], self.real)
            n_bad = 0
            for i in range(lo, hi):
                p = self.ref[b, i]
                if ti.math.isnan(p).any() or ti.math.isinf(p).any():
                    n_bad += 1
                else:
                    box_lo = ti.min(box_lo, p)
                    box_hi = ti.max(box_hi, p)
            ti.atomic_add(self.bad[b], n_bad)
            for d in ti.static(range(2)):
                ti.atomic_min(self.lo[b][d], box_lo[d])
                ti.atomic_max(self.hi[b][d], box_hi[d])
        for b in range(self.B):
            out[b, 0] = self.lo[b][0]
            out[b, 1] = self.lo[b][1]
            out[b, 2] = self.hi[b][0]
            out[b, 3] = self.hi[b][1]
            out[b, 4] = self.bad[b]

    @ti.kernel
    def _put_grid(self, real: ti.types.ndarray(), ints: ti.types.ndarray()):
        for b in range(self.B):
            self.origin[b] = ti.Vector([real[b, 0], real[b, 1]])
            self.inv_w[b] = ti.Vector([real[b, 2], real[b, 3]])
            self.list_r2[b] = real[b, 4]
            self.half_skin2[b] = real[b, 5]
            self.shape[b] = ti.Vector([ints[b, 0], ints[b, 1]])
            self.listed[b] = ints[b, 2]

    @ti.func
    def cell_xy(self, b, p):
        """Cell coordinates of position p in system b, clamped to the grid."""
        u = (p - self.origin[b]) * self.inv_w[b]
        c = ti.Vector([0, 0])
        for d in ti.static(range(2)):
            c[d] = ti.min(ti.max(ti.cast(ti.floor(u[d]), ti.i32), 0), self.shape[b][d] - 1)
        return c

    @ti.kernel
    def _sort_by_cell(self):
        for c in self.cell_count:
            self.cell_count[c] = 0
        for b, i in self.ref:
            c = self.cell_xy(b, self.ref[b, i])
            cell = b * self.ncap + c[1] * self.shape[b][0] + c[0]
            self.cell_of[b * self.N + i] = cell
            ti.atomic_add(self.cell_count[cell], 1)
        ti.loop_config(serialize=True)
        for c in range(self.B * self.ncap):
            if c == 0:
                self.cell_start[0] = 0
            self.cell_start[c + 1] = self.cell_start[c] + self.cell_count[c]
            self.cell_count[c] = 0  # becomes the scatter cursor
        for g in range(self.B * self.N):
            cell = self.cell_of[g]
            slot = self.cell_start[cell] + ti.atomic_add(self.cell_count[cell], 1)
            self.cell_sorted[slot] = g  # order within a cell is arbitrary: the lists are sorted later

    @ti.func
    def _scan(self, b, i, nbr: ti.template(), write: ti.template(), at):
        """Visit the grains within the list radius of grain i; count them, or also write them from ``at``."""
        n = 0
        if self.listed[b] != 0:
            p = self.ref[b, i]
            c = self.cell_xy(b, p)
            r2 = self.list_r2[b]
            for dx in range(-1, 2):
                cx = c[0] + dx
                if 0 <= cx < self.shape[b][0]:
                    for dy in range(-1, 2):
                        cy = c[1] + dy
                        if 0 <= cy < self.shape[b][1]:
                            cell = b * self.ncap + cy * self.shape[b][0] + cx
                            for q in range(self.cell_start[cell], self.cell_start[cell + 1]):
                                j = self.cell_sorted[q] - b * self.N
                                if j != i:
                                    d = self.ref[b, j] - p
                                    if d.dot(d) < r2:
                                        if ti.static(write):
                                            nbr[at + n] = j
                                        n += 1
        return n

    @ti.kernel
    def _count_neighbours(self) -> ti.i64:
        for b, i in self.ref:
            self.count[b * self.N + i] = self._scan(b, i, self.count, False, 0)
        total = ti.i64(0)
        ti.loop_config(serialize=True)
        for g in range(self.B * self.N):
            if g == 0:
                self.start[0] = 0
            total += self.count[g]
            # an overflowing total is caught from the i64 return before anything is written
            self.start[g + 1] = ti.cast(ti.min(total, 2**31 - 1), ti.i32)
        return total

    @ti.kernel
    def _fill(self, nbr: ti.template()):
        for b, i in self.ref:
            g = b * self.N + i
            s = self.start[g]
            e = s + self._scan(b, i, nbr, True, s)
            # insertion sort by grain index: the list is then unique, whatever order the cells gave
            for a in range(s + 1, e):
                key = nbr[a]
                p = a - 1
                while p >= s:
                    if nbr[p] <= key:
                        break
                    nbr[p + 1] = nbr[p]
                    p -= 1
                nbr[p + 1] = key

    @ti.func
    def range_of(self, b, r):
        """Grain indices lo .. hi - 1 of range r (of ``ranges``) of system b: contiguous ranges holding about as
        many list entries each (a range's sweep costs about its entries), set at each build."""
        return self.bounds[b, r], self.bounds[b, r + 1]

    @ti.func
    def task_range(self, t):
        """Task t of a loop over every system's ranges (B x ``ranges`` tasks): its system and grains lo .. hi - 1."""
        b = t // self.ranges
        lo, hi = self.range_of(b, t - b * self.ranges)
        return b, lo, hi

    @ti.kernel
    def _split_evenly(self):
        for b in range(self.B):
            for r in range(self.ranges + 1):
                self.bounds[b, r] = r * self.N // self.ranges

    @ti.func
    def _split_by_entries(self):
        """Range bounds where each system's running count of list entries crosses r / ranges of its total
        (serial: B x ranges bisections of ``start``)."""
        for b in range(self.B):
            g0 = b * self.N
            total = ti.cast(self.start[g0 + self.N] - self.start[g0], ti.i64)
            self.bounds[b, 0] = 0
            for r in range(1, self.ranges):
                want = total * r // self.ranges  # the first grain whose entries start at or past this
                lo, hi = self.bounds[b, r - 1], self.N
                while lo < hi:
                    mid = (lo + hi) // 2
                    if ti.cast(self.start[g0 + mid] - self.start[g0], ti.i64) < want:
                        lo = mid + 1
                    else:
                        hi = mid
                self.bounds[b, r] = lo
            self.bounds[b, self.ranges] = self.N

    @ti.kernel
    def _mark(self, nbr: ti.template()):
        self._split_by_entries()
        S = ti.static(self.spread)
        for u in range(self.B * self.ranges * S):
            if u % S != 0:
                continue
            b, lo, hi = self.task_range(u // S)
            for i in range(lo, hi):
                g = b * self.N + i
                m, inside = self.start[g], 1
                for k in range(self.start[g], self.start[g + 1]):
                    j = nbr[k]
                    if j < i:
                        m = k + 1  # the list is ascending: m ends just past the last j < i
                    if j < lo or j >= hi:
                        inside = 0
                self.mid[g] = m
                self.inner[g] = inside

    # ----------------------------------------------------------------- access
    def lists(self) -> list[list[np.ndarray]]:
        """Every grain's neighbours as numpy arrays: ``lists()[b][i]`` (for tests and inspection)."""
        start = self.start.to_numpy()
        nbr = self.nbr.to_numpy()[: start[-1]]
        out = []
        for b in range(self.B):
            g0 = b * self.N
            out.append([nbr[start[g0 + i] : start[g0 + i + 1]] for i in range(self.N)])
        return out

    @property
    def n_pairs(self) -> int:
        """Entries in the lists (each pair counted from both sides)."""
        return int(self.start[self.B * self.N])

    def nbytes(self) -> dict[str, int]:
        """Bytes held by this list's fields, by field."""
        real = 8 if self.real == ti.f64 else 4
        B, N, nc = self.B, self.N, self.B * self.ncap
        return {
            "ref": B * N * 2 * real,
            "cell_of": B * N * 4,
            "cell_sorted": B * N * 4,
            "count": B * N * 4,
            "start": (B * N + 1) * 4,
            "mid": B * N * 4,
            "inner": B * N * 4,
            "bounds": B * (MAX_RANGES + 1) * 4,
            "cell_count": nc * 4,
            "cell_start": (nc + 1) * 4,
            "nbr": self.capacity * 4,
            "per_system": B * (2 * 2 * real + 4 * real + 2 * 4 + 3 * 4 + 2 * real),
        }


def grid_shape(extent: np.ndarray, width: float, max_cells: int) -> np.ndarray:
    """Cells along x and y: as many as fit with each at least ``width`` wide, at most ``max_cells`` in all."""
    if not math.isfinite(width):
        return np.ones(2, np.int32)
    n = np.maximum(1, np.floor(extent / width)).astype(np.int64)
    while n[0] * n[1] > max_cells:  # wider cells for a dilute or far-flung system
        k = int(np.argmax(n))
        n[k] = max(1, min(n[k] - 1, int(n[k] * math.sqrt(max_cells / (n[0] * n[1])))))
    return n.astype(np.int32)


def _np_real():
    return np.float64 if backend.ensure().precision == "f64" else np.float32
