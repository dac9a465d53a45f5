"""Taichi fields of a batch (B independent systems of N grains) and their bulk transfers.

One kernel per direction instead of a ``from_numpy`` / ``to_numpy`` per field: Taichi compiles
each of those separately, which was half the start-up time of an engine.
"""

import gc
import weakref

import numpy as np
import taichi as ti

from .. import backend
from ..errors import InputError
from ..model import N_TYPES
from ..physics.pair import N_PAIR_PARAMS
from ..physics.sums import StateSource
from ..physics.wall import SIDES
from .systems import ORDER, SYS

N_SIDES = len(SIDES)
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


def element_bytes(dtype) -> int:
    """Bytes of one element of a Taichi scalar type (f64, i64, f32, i32)."""
    return _ELEMENT_BYTES[dtype]


def field_bytes(field) -> int:
    """Bytes a Taichi field holds: its cells times its elements (a vector's n, a matrix's n x m) times their size."""
    return int(np.prod(field.shape)) * getattr(field, "n", 1) * getattr(field, "m", 1) * element_bytes(field.dtype)


@ti.func
def free_axes(st: ti.template(), b, i):
    """1 along each axis grain i of system b may move, 0 along a held one: the multiplier of its force. Kept in
    float32 (8 bytes a grain instead of two reals' 16): 0 and 1 are exact in either."""
    return ti.cast(st.free[b, i], float)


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
        fs.add("kbb", real, (B, N_TYPES, N_TYPES))  # k_ij b_i b_j by type pair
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
        # Flat walls (physics.wall), one a side: each one's anchor (position, displacement a step, anchor step) and
        # its position at the step whose forces were taken last (engine.walls.place_walls). Read only by kernels
        # compiled for a batch with walls (PairLaw.walls).
        fs.add("wall", real, (B, N_SIDES), 3)
        fs.add("wall_at", real, (B, N_SIDES))
        # a periodic box's periods and their inverses (SystemSpec.box; pair.separation); read along periodic axes only
        fs.add("box", real, B, 4)
        fs.add("gtype", ti.i32, (B, N))
        fs.add("end", ti.i32, (B, N))
        fs.add("free", ti.f32, (B, N), 2)  # 1 where a coordinate may move, 0 where held (free_axes)
        fs.add("status", ti.i32, B)
        fs.add("fail_grain", ti.i32, B)
        fs.add("fail_reason", ti.i32, B)
        fs.add("bad", ti.i32, B)  # a grain whose position became non-finite (grains layout)
        fs.add("active", ti.i32, B)  # the systems a batched chunk runs (indices, padded)
        self._trees = fs.build(self)
        self._field_names = [name for name, *_ in fs.specs]
        self.src = StateSource(self)  # positions and velocities as the sums read them
        self._z = None  # the transfers' stand-in arrays (_stand_ins)

    def nbytes(self) -> dict[str, int]:
        """Bytes held in each of the State's fields, by name."""
        return {name: field_bytes(getattr(self, name)) for name in self._field_names}

    def np_real(self):
        return np.float64 if self.real == ti.f64 else np.float32

    # ------------------------------------------------------------ transfers
    # Two kernels carry everything between NumPy and the fields, each part behind a runtime switch, so a
    # State's transfers compile twice in all instead of once per part and per field's ``to_numpy`` /
    # ``from_numpy`` (about 20 kernels: most of an engine's cold start). Each is one parallel loop over grains
    # and one over systems: Taichi compiles every top-level loop as a task of its own, at a cost of its own.
    # A part not asked for gets a one-element stand-in array.
    @ti.kernel
    def _put(self, grain_rows: ti.i32, r_lo: ti.i32, r_hi: ti.i32, r: ti.types.ndarray(), grains: ti.i32,
             greal: ti.types.ndarray(), gint: ti.types.ndarray(), kbb: ti.types.ndarray(), sreal: ti.types.ndarray(),
             sys: ti.i32, sysv: ti.types.ndarray(), energy: ti.i32, ev: ti.types.ndarray(), n_active: ti.i32,
             active: ti.types.ndarray()):  # fmt: skip
        for b, i in ti.ndrange(grain_rows, self.N):  # grain_rows 0: no per-grain part, no pass over the grains
            for n in range(r_lo, r_hi):
                self.r[n, b, i] = ti.Vector([r[n - r_lo, b, i, 0], r[n - r_lo, b, i, 1]])
            if grains != 0:
                self.mass[b, i] = greal[b, i, 0]
                self.diam[b, i] = greal[b, i, 1]
                self.free[b, i] = ti.cast(ti.Vector([greal[b, i, 2], greal[b, i, 3]]), ti.f32)
                self.gtype[b, i] = gint[b, i, 0]
                self.end[b, i] = gint[b, i, 1]
                self.force[b, i] = ti.zero(self.force[b, i])
        for b in range(self.B):
            if grains != 0:
                for p, q in ti.static(ti.ndrange(N_TYPES, N_TYPES)):
                    self.kbb[b, p, q] = kbb[b, p, q]
                self.k_r[b] = sreal[b, 0]
                self.k_v[b] = sreal[b, 1]
                self.dt[b] = sreal[b, 2]
                self.c0[b] = sreal[b, 3]
                self.rc[b] = sreal[b, 4]
                for k in ti.static(range(N_PAIR_PARAMS)):
                    self.pair_params[b][k] = sreal[b, 5 + k]
            if sys != 0:
                self.status[b] = ti.cast(sysv[b, 0], ti.i32)
                self.steps[b] = sysv[b, 1]
                self.max_steps[b] = sysv[b, 2]
                self.settle_step[b] = sysv[b, 3]
                self.fail_step[b] = sysv[b, 4]
                self.fail_grain[b] = ti.cast(sysv[b, 5], ti.i32)
                self.fail_reason[b] = ti.cast(sysv[b, 6], ti.i32)
                self.bad[b] = ti.cast(sysv[b, 7], ti.i32)
            if energy != 0:
                self.e0[b] = ev[b, 0]
                self.escale[b] = ev[b, 1]
                self.e_min[b] = ev[b, 2]
                self.e_fail[b] = ev[b, 3]
            if b < n_active:
                self.active[b] = active[b]

    @ti.kernel
    def _get(self, grain_rows: ti.i32, r_hi: ti.i32, r: ti.types.ndarray(), force: ti.i32, fout: ti.types.ndarray(),
             part: ti.i32, pout: ti.types.ndarray(), grains: ti.i32, greal: ti.types.ndarray(),
             gint: ti.types.ndarray(), sys: ti.i32, sysv: ti.types.ndarray(), energy: ti.i32,
             ev: ti.types.ndarray()):  # fmt: skip
        for b, i in ti.ndrange(grain_rows, self.N):
            for n in range(r_hi):
                for d in ti.static(range(2)):
                    r[n, b, i, d] = self.r[n, b, i][d]
            if force != 0:
                for d in ti.static(range(2)):
                    fout[b, i, d] = self.force[b, i][d]
            if grains != 0:
                greal[b, i, 0] = self.mass[b, i]
                greal[b, i, 1] = self.diam[b, i]
                gint[b, i, 0] = self.gtype[b, i]
                gint[b, i, 1] = self.end[b, i]
        for b in range(self.B):
            if part != 0:
                for k in ti.static(range(len(DIAG_COLUMNS))):
                    pout[b, 0, k] = self.part[b, 0][k]
            if sys != 0:
                sysv[b, 0] = self.status[b]
                sysv[b, 1] = self.steps[b]
                sysv[b, 2] = self.max_steps[b]
                sysv[b, 3] = self.settle_step[b]
                sysv[b, 4] = self.fail_step[b]
                sysv[b, 5] = self.fail_grain[b]
                sysv[b, 6] = self.fail_reason[b]
                sysv[b, 7] = self.bad[b]
            if energy != 0:
                ev[b, 0] = self.e0[b]
                ev[b, 1] = self.escale[b]
                ev[b, 2] = self.e_min[b]
                ev[b, 3] = self.e_fail[b]

    def _stand_ins(self) -> dict:
        """One-element arrays of each transfer argument's dimensions and type, for the parts not moved (made once:
        the counters are read at every chunk)."""
        if self._z is None:
            real = self.np_real()
            self._z = {"r": _one(4, real), "greal": _one(3, real), "gint": _one(3, np.int32), "kbb": _one(3, real),
                       "sreal": _one(2, real), "sys": _one(2, np.int64), "energy": _one(2, real),
                       "active": _one(1, np.int32), "force": _one(3, real), "part": _one(3, real)}  # fmt: skip
        return self._z

    def _put_parts(self, r=None, r_lo: int = 0, grains=None, sys=None, energy=None, active=None) -> None:
        z = self._stand_ins()
        greal, gint, kbb, sreal = grains if grains is not None else (z["greal"], z["gint"], z["kbb"], z["sreal"])
        r_arr = z["r"] if r is None else r
        per_grain = self.B if (r is not None or grains is not None) else 0
        self._put(per_grain, r_lo, r_lo + (0 if r is None else r.shape[0]), r_arr, 0 if grains is None else self.B,
                  greal, gint, kbb, sreal, 0 if sys is None else self.B, z["sys"] if sys is None else sys,
                  0 if energy is None else self.B, z["energy"] if energy is None else energy,
                  0 if active is None else active.shape[0], z["active"] if active is None else active)  # fmt: skip

    def upload(self, r: np.ndarray, greal: np.ndarray, gint: np.ndarray, kbb: np.ndarray, sreal: np.ndarray) -> None:
        """Derivatives; per grain mass, diameter, free x, free y; type, end; kbb; per system k_r, k_v, dt, c0,
        rc, then the N_PAIR_PARAMS pair parameters. Forces are zeroed."""
        real = self.np_real()
        arrays = [np.ascontiguousarray(a, dtype=real) for a in (greal, kbb, sreal)]
        grains = (arrays[0], np.ascontiguousarray(gint, dtype=np.int32), arrays[1], arrays[2])
        self._put_parts(r=np.ascontiguousarray(r, dtype=real), grains=grains)

    def put_r(self, r: np.ndarray) -> None:
        """Every scaled derivative, shape (ORDER, B, N, 2)."""
        self._put_parts(r=np.ascontiguousarray(r, dtype=self.np_real()))

    def put_xv(self, x: np.ndarray, v: np.ndarray) -> None:
        """Positions and scaled velocities (r_0, r_1), each (B, N, 2)."""
        self._put_parts(r=np.ascontiguousarray(np.stack([x, v]), dtype=self.np_real()))

    def put_active(self, running: np.ndarray) -> None:
        """The systems a batched chunk runs: their indices, padded to B (``active``)."""
        self._put_parts(active=np.ascontiguousarray(np.pad(running, (0, self.B - running.size)), dtype=np.int32))

    def _get_parts(self, r: bool = False, force: bool = False, part: bool = False, grains: bool = False,
                   sys: bool = False, energy: bool = False) -> dict:  # fmt: skip
        real, z, B, N = self.np_real(), self._stand_ins(), self.B, self.N
        out = {
            "r": np.zeros((self.ORDER, B, N, 2), real) if r else z["r"],
            "force": np.zeros((B, N, 2), real) if force else z["force"],
            "part": np.zeros((B, 1, len(DIAG_COLUMNS)), real) if part else z["part"],
            "greal": np.zeros((B, N, 2), real) if grains else z["greal"],
            "gint": np.zeros((B, N, 2), np.int32) if grains else z["gint"],
            "sys": np.zeros((B, len(SYS)), np.int64) if sys else z["sys"],
            "energy": np.zeros((B, 4), real) if energy else z["energy"],
        }
        self._get(B if (r or force or grains) else 0, self.ORDER if r else 0, out["r"], B if force else 0,
                  out["force"], B if part else 0, out["part"], B if grains else 0, out["greal"], out["gint"],
                  B if sys else 0, out["sys"], B if energy else 0, out["energy"])  # fmt: skip
        return out

    def get_r(self) -> np.ndarray:
        """Every scaled derivative, shape (ORDER, B, N, 2), in the fields' precision."""
        return self._get_parts(r=True)["r"]

    def get_force(self) -> np.ndarray:
        """The force on each grain, (B, N, 2), in the fields' precision."""
        return self._get_parts(force=True)["force"]

    def get_part(self) -> np.ndarray:
        """The per-system diagnostic sums, (B, 1, len(DIAG_COLUMNS)), in the fields' precision."""
        return self._get_parts(part=True)["part"]

    def get_grains(self) -> dict[str, np.ndarray]:
        """Per grain: mass and diameter (the fields' precision), type and end (int32), each (B, N)."""
        g = self._get_parts(grains=True)
        return {"mass": g["greal"][..., 0], "diam": g["greal"][..., 1], "gtype": g["gint"][..., 0],
                "end": g["gint"][..., 1]}  # fmt: skip

    def get_energy(self) -> np.ndarray:
        """Per system: the start's energy, its scale, the lowest energy at a check, the failing check's (B, 4)."""
        return self._get_parts(energy=True)["energy"].astype(np.float64)

    def set_energy(self, values: np.ndarray) -> None:
        self._put_parts(energy=np.ascontiguousarray(values, dtype=self.np_real()))

    def get_sys(self) -> np.ndarray:
        """Per-system counters and flags, shape (B, len(SYS)), int64, columns named by ``systems.SYS``."""
        return self._get_parts(sys=True)["sys"]

    def set_sys(self, values: np.ndarray) -> None:
        self._put_parts(sys=np.ascontiguousarray(values, dtype=np.int64))

    # The evolving state a checkpoint holds (engine.base): names and dtypes as the fields' own to_numpy gives them.
    CHECKPOINTED = ("r", "steps", "status", "settle_step", "fail_step", "fail_grain", "fail_reason", "max_steps",
                    "e_min", "e_fail")  # fmt: skip
    _SYS_INT32 = ("status", "fail_grain", "fail_reason")
    _ENERGY = {"e_min": 2, "e_fail": 3}

    def checkpoint(self) -> dict[str, np.ndarray]:
        got = self._get_parts(r=True, sys=True, energy=True)
        out = {"r": got["r"]}
        for name in self.CHECKPOINTED[1:]:
            if name in self._ENERGY:
                out[name] = got["energy"][:, self._ENERGY[name]].copy()
            else:
                out[name] = got["sys"][:, SYS[name]].astype(np.int32 if name in self._SYS_INT32 else np.int64)
        return out

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Put back what ``checkpoint`` took (a checkpoint from before the energy checks has no e_min, e_fail:
        those start afresh); the rest of the State stays."""
        shapes = {"r": (self.ORDER, self.B, self.N)}
        values = {}
        for name in self.CHECKPOINTED:
            if name not in state and name in self._ENERGY:
                continue
            value = np.asarray(state[name])
            want = shapes.get(name, (self.B,))
            if value.shape != want and value.shape[: len(want)] != want:
                raise InputError("checkpoint", name, f"the shape of this batch ({want})")
            values[name] = value
        now = self._get_parts(sys=True, energy=True)
        sysv, energy = now["sys"], now["energy"]
        for name, value in values.items():
            if name in self._ENERGY:
                energy[:, self._ENERGY[name]] = value.astype(self.np_real())
            elif name != "r":
                kind = np.int32 if name in self._SYS_INT32 else np.int64
                sysv[:, SYS[name]] = value.astype(kind)
        self._put_parts(r=np.ascontiguousarray(values["r"], dtype=self.np_real()), sys=sysv, energy=energy)

    # The walls' own transfers: compiled only where a batch has walls.
    @ti.kernel
    def _put_walls(self, anchor: ti.types.ndarray(), at: ti.types.ndarray()):
        for b, w in ti.ndrange(self.B, N_SIDES):
            self.wall[b, w] = ti.Vector([anchor[b, w, 0], anchor[b, w, 1], anchor[b, w, 2]])
            self.wall_at[b, w] = at[b, w]

    @ti.kernel
    def _get_walls(self, anchor: ti.types.ndarray(), at: ti.types.ndarray()):
        for b, w in ti.ndrange(self.B, N_SIDES):
            for k in ti.static(range(3)):
                anchor[b, w, k] = self.wall[b, w][k]
            at[b, w] = self.wall_at[b, w]

    @ti.kernel
    def _put_box(self, box: ti.types.ndarray()):
        for b in range(self.B):
            self.box[b] = ti.Vector([box[b, 0], box[b, 1], box[b, 2], box[b, 3]])

    def put_box(self, box: np.ndarray) -> None:
        """Each system's periods (B, 2; 0 along an open axis), with their inverses in the fields' precision:
        compiled only where a batch is periodic."""
        box = np.asarray(box, dtype=self.np_real())
        inverse = np.divide(1, box, out=np.zeros_like(box), where=box != 0)
        self._put_box(np.ascontiguousarray(np.concatenate([box, inverse], axis=1)))

    def put_walls(self, anchor: np.ndarray, at: np.ndarray) -> None:
        """Every wall's anchor (B, 4, 3: position, displacement a step, anchor step) and its position now (B, 4)."""
        real = self.np_real()
        self._put_walls(np.ascontiguousarray(anchor, dtype=real), np.ascontiguousarray(at, dtype=real))

    def get_walls(self) -> tuple[np.ndarray, np.ndarray]:
        """``put_walls``' arrays, in the fields' precision."""
        anchor, at = np.zeros((self.B, N_SIDES, 3), self.np_real()), np.zeros((self.B, N_SIDES), self.np_real())
        self._get_walls(anchor, at)
        return anchor, at


def _one(ndim: int, dtype) -> np.ndarray:
    return np.zeros((1,) * ndim, dtype)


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


def has_free(make, n_systems: int, n_grains: int) -> bool:
    """Whether :func:`pooled` has fields of this key left by an owner that is gone (collected already)."""
    return bool(_FREE.get((make, n_systems, n_grains, backend.real(), backend.epoch())))


@ti.func
def load_scaled(r: ti.template(), b, i, order: ti.template()):
    """Grain i's scaled derivatives r[0..5, b, i] of a field of them (the positions' ``State.r``, the angles'
    ``theta``): zero beyond the scheme's order, never loaded."""
    z = ti.zero(r[0, b, i])
    r3, r4, r5 = z, z, z
    if ti.static(order > 3):
        r3, r4, r5 = r[3, b, i], r[4, b, i], r[5, b, i]
    return r[0, b, i], r[1, b, i], r[2, b, i], r3, r4, r5


@ti.func
def store_scaled(r: ti.template(), b, i, order: ti.template(), values: ti.template()):
    for n in ti.static(range(order)):
        r[n, b, i] = values[n]


@ti.func
def load_derivatives(st: ti.template(), b, i, order: ti.template()):
    """Grain i's scaled position derivatives r_0..r_5 (``load_scaled`` of ``State.r``)."""
    return load_scaled(st.r, b, i, order)


@ti.func
def store_derivatives(st: ti.template(), b, i, order: ti.template(), r: ti.template()):
    store_scaled(st.r, b, i, order, r)
