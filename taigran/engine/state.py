"""Taichi fields of a batch (B independent systems of N grains) and their bulk transfers.

One kernel per direction instead of a ``from_numpy`` / ``to_numpy`` per field: Taichi compiles
each of those separately, which was half the start-up time of an engine.
"""

import gc
import weakref

import numpy as np
import taichi as ti

from .. import backend
from ..physics.pair import N_PAIR_PARAMS
from ..physics.sums import StateSource
from .systems import ORDER, SYS

DIAG_COLUMNS = ("kinetic", "potential", "residual", "f_left", "f_right", "max_overlap")
# States of engines that are gone, by shape, for the next engine of that shape (see acquire_state).
_FREE: dict[tuple, list] = {}
_MADE: dict[tuple, int] = {}  # how many were made, by key


class FieldSet:
    """Fields declared together, then made at once (``build``).

    On the CPU each is ``ti.field(dtype, shape=...)`` in the order declared, as always. On the GPU
    arches each element size (4 or 8 bytes) gets its own SNode tree: Taichi's SPIR-V backends (Vulkan)
    pack a tree's fields by size with no alignment padding and address an 8-byte element at a byte
    offset of 4 mod 8 one slot too low, so it silently shares 4 bytes with its neighbour (Taichi
    issue 8803). Measured on lavapipe, 2026-12-17: with B = 1 (or any odd B) a State of one tree had
    ``status`` aliasing Gear's ``c0`` and ``gtype`` the energy check's ``e_fail``. In a tree of one
    element size every offset is a multiple of that size.
    """

    def __init__(self):
        self.specs: list[tuple[str, object, tuple, int | None]] = []

    def add(self, name: str, dtype, shape, n: int | None = None) -> None:
        """A field ``name`` of ``dtype`` and ``shape``; with ``n``, of n-vectors."""
        self.specs.append((name, dtype, (shape,) if isinstance(shape, int) else tuple(shape), n))

    @staticmethod
    def _make(dtype, n, shape=None):
        return ti.field(dtype, shape=shape) if n is None else ti.Vector.field(n, dtype, shape=shape)

    def build(self, obj) -> list:
        """Set each field as an attribute of ``obj``; the SNode trees made (none on the CPU)."""
        if backend.actual_arch() == "cpu":
            for name, dtype, shape, n in self.specs:
                setattr(obj, name, self._make(dtype, n, shape))
            return []
        trees = []
        for size in sorted({_ELEMENT_BYTES[dtype] for _, dtype, _, _ in self.specs}, reverse=True):
            fb = ti.FieldsBuilder()
            for name, dtype, shape, n in self.specs:
                if _ELEMENT_BYTES[dtype] == size:
                    f = self._make(dtype, n)
                    fb.dense(ti.axes(*range(len(shape))), shape).place(f)
                    setattr(obj, name, f)
            trees.append(fb.finalize())
        return trees


_ELEMENT_BYTES = {ti.f64: 8, ti.i64: 8, ti.f32: 4, ti.i32: 4}


@ti.data_oriented
class State:
    """Everything a kernel needs about a batch, in fields of shape (B, N) or (B,).

    ``r[n, b, i]`` is the n-th scaled derivative dt^n / n! d^n r / dt^n of grain i
    of system b (Gear uses n = 0..5; Verlet n = 0..2).
    """

    ORDER = ORDER

    def __init__(self, n_systems: int, n_grains: int):
        real = backend.real()
        self.real = real
        self.B = n_systems
        self.N = n_grains
        B, N = n_systems, n_grains
        # 8-byte fields first: the CPU backend's layout as it always was (FieldSet: the GPU's trees).
        fs = FieldSet()
        fs.add("max_steps", ti.i64, B)
        fs.add("steps", ti.i64, B)
        fs.add("settle_step", ti.i64, B)
        fs.add("fail_step", ti.i64, B)
        fs.add("r", real, (self.ORDER, B, N), 2)
        fs.add("force", real, (B, N), 2)
        fs.add("mass", real, (B, N))
        fs.add("diam", real, (B, N))
        fs.add("free", real, (B, N), 2)  # 1 where a coordinate may move
        fs.add("kbb", real, (B, 3, 3))  # k_ij b_i b_j by type pair
        fs.add("rc", real, B)  # binding cutoff distance (inf: every pair)
        fs.add("k_r", real, B)
        fs.add("k_v", real, B)
        fs.add("dt", real, B)
        fs.add("c0", real, B)  # Gear's c_0: 3/16 with a dashpot, 3/20 without
        fs.add("pair_params", real, B, N_PAIR_PARAMS)  # Model.pair_params()
        # The energy checks (engine.checks.judge): the total energy at the start and its scale
        # |KE| + |PE|, the lowest total energy seen at a check, the energy at the check that failed.
        fs.add("e0", real, B)
        fs.add("escale", real, B)
        fs.add("e_min", real, B)
        fs.add("e_fail", real, B)
        fs.add("part", real, (B, 1), len(DIAG_COLUMNS))  # per-system diagnostic sums
        fs.add("gtype", ti.i32, (B, N))
        fs.add("end", ti.i32, (B, N))
        fs.add("status", ti.i32, B)
        fs.add("fail_grain", ti.i32, B)
        fs.add("fail_reason", ti.i32, B)
        fs.add("bad", ti.i32, B)  # a grain whose position became non-finite (grains layout)
        fs.add("active", ti.i32, B)  # the systems a batched chunk runs (indices, padded)
        self._trees = fs.build(self)
        self.src = StateSource(self)  # positions and velocities as the sums read them

    def np_real(self):
        return np.float64 if self.real == ti.f64 else np.float32

    # ------------------------------------------------------------ transfers
    @ti.kernel
    def upload(self, r: ti.types.ndarray(), greal: ti.types.ndarray(), gint: ti.types.ndarray(),
               kbb: ti.types.ndarray(), sreal: ti.types.ndarray()):  # fmt: skip
        """Derivatives; per grain mass, diameter, free x, free y; type, end; kbb; per system k_r, k_v, dt, c0,
        rc, then the N_PAIR_PARAMS pair parameters."""
        for n, b, i in ti.ndrange(self.ORDER, self.B, self.N):
            self.r[n, b, i] = ti.Vector([r[n, b, i, 0], r[n, b, i, 1]])
        for b, i in ti.ndrange(self.B, self.N):
            self.mass[b, i] = greal[b, i, 0]
            self.diam[b, i] = greal[b, i, 1]
            self.free[b, i] = ti.Vector([greal[b, i, 2], greal[b, i, 3]])
            self.gtype[b, i] = gint[b, i, 0]
            self.end[b, i] = gint[b, i, 1]
            self.force[b, i] = ti.zero(self.force[b, i])
        for b, p, q in ti.ndrange(self.B, 3, 3):
            self.kbb[b, p, q] = kbb[b, p, q]
        for b in range(self.B):
            self.k_r[b] = sreal[b, 0]
            self.k_v[b] = sreal[b, 1]
            self.dt[b] = sreal[b, 2]
            self.c0[b] = sreal[b, 3]
            self.rc[b] = sreal[b, 4]
            for k in ti.static(range(N_PAIR_PARAMS)):
                self.pair_params[b][k] = sreal[b, 5 + k]

    @ti.kernel
    def put_r(self, r: ti.types.ndarray()):
        for n, b, i in ti.ndrange(self.ORDER, self.B, self.N):
            self.r[n, b, i] = ti.Vector([r[n, b, i, 0], r[n, b, i, 1]])

    @ti.kernel
    def put_xv(self, x: ti.types.ndarray(), v: ti.types.ndarray()):
        for b, i in ti.ndrange(self.B, self.N):
            self.r[0, b, i] = ti.Vector([x[b, i, 0], x[b, i, 1]])
            self.r[1, b, i] = ti.Vector([v[b, i, 0], v[b, i, 1]])

    @ti.kernel
    def _get_sys(self, out: ti.types.ndarray()):
        for b in range(self.B):
            out[b, 0] = self.status[b]
            out[b, 1] = self.steps[b]
            out[b, 2] = self.max_steps[b]
            out[b, 3] = self.settle_step[b]
            out[b, 4] = self.fail_step[b]
            out[b, 5] = self.fail_grain[b]
            out[b, 6] = self.fail_reason[b]
            out[b, 7] = self.bad[b]

    @ti.kernel
    def _put_sys(self, inp: ti.types.ndarray()):
        for b in range(self.B):
            self.status[b] = ti.cast(inp[b, 0], ti.i32)
            self.steps[b] = inp[b, 1]
            self.max_steps[b] = inp[b, 2]
            self.settle_step[b] = inp[b, 3]
            self.fail_step[b] = inp[b, 4]
            self.fail_grain[b] = ti.cast(inp[b, 5], ti.i32)
            self.fail_reason[b] = ti.cast(inp[b, 6], ti.i32)
            self.bad[b] = ti.cast(inp[b, 7], ti.i32)

    @ti.kernel
    def _get_energy(self, out: ti.types.ndarray()):
        for b in range(self.B):
            out[b, 0] = self.e0[b]
            out[b, 1] = self.escale[b]
            out[b, 2] = self.e_min[b]
            out[b, 3] = self.e_fail[b]

    @ti.kernel
    def _put_energy(self, inp: ti.types.ndarray()):
        for b in range(self.B):
            self.e0[b] = inp[b, 0]
            self.escale[b] = inp[b, 1]
            self.e_min[b] = inp[b, 2]
            self.e_fail[b] = inp[b, 3]

    def get_energy(self) -> np.ndarray:
        """Per system: the start's energy, its scale, the lowest energy at a check, the failing check's (B, 4)."""
        out = np.zeros((self.B, 4), self.np_real())
        self._get_energy(out)
        return out.astype(np.float64)

    def set_energy(self, values: np.ndarray) -> None:
        self._put_energy(np.ascontiguousarray(values, dtype=self.np_real()))

    def get_sys(self) -> np.ndarray:
        """Per-system counters and flags, shape (B, len(SYS)), int64, columns named by ``systems.SYS``."""
        out = np.zeros((self.B, len(SYS)), np.int64)
        self._get_sys(out)
        return out

    def set_sys(self, values: np.ndarray) -> None:
        self._put_sys(np.ascontiguousarray(values, dtype=np.int64))


def acquire_state(n_systems: int, n_grains: int, owner: object) -> State:
    """A State of this shape for ``owner`` (an engine), reused from an engine that is gone when one is free.

    Kernels take the State as a compile-time argument, so an engine built on a reused State runs
    the kernels already compiled for it instead of compiling its own: most of a test suite's or a
    sweep's start-up. Taichi does not free fields, so reuse also keeps memory from growing with
    every engine made. The State goes back when ``owner`` is garbage collected; the engine loads
    every field it reads before it reads it.
    """
    return pooled(State, n_systems, n_grains, owner)


def pooled(make, n_systems: int, n_grains: int, owner: object):
    """``make(n_systems, n_grains)`` (a class of fields), or one of them left by an owner that is gone;
    it goes back to the pool when ``owner`` is garbage collected. Keyed by the precision and the
    Taichi initialisation too: fields of an earlier one are invalid.

    Where one of this key was made and none is free, its owner may be gone but not yet collected (an
    engine in a reference cycle): one collection then, before making another (which would compile
    every kernel that takes it again)."""
    key = (make, n_systems, n_grains, backend.real(), backend.epoch())
    free = _FREE.setdefault(key, [])
    if not free and _MADE.get(key, 0):
        gc.collect()
    if free:
        obj = free.pop()
    else:
        obj = make(n_systems, n_grains)
        _MADE[key] = _MADE.get(key, 0) + 1
    weakref.finalize(owner, free.append, obj)
    return obj


@ti.func
def load_derivatives(st: ti.template(), b, i, order: ti.template()):
    """Grain i's scaled derivatives r_0..r_5 (zero beyond the scheme's order, never loaded)."""
    z = ti.zero(st.r[0, b, i])
    r3, r4, r5 = z, z, z
    if ti.static(order > 3):
        r3, r4, r5 = st.r[3, b, i], st.r[4, b, i], st.r[5, b, i]
    return st.r[0, b, i], st.r[1, b, i], st.r[2, b, i], r3, r4, r5


@ti.func
def store_derivatives(st: ti.template(), b, i, order: ti.template(), r: ti.template()):
    for n in ti.static(range(order)):
        st.r[n, b, i] = r[n]
