"""FIRE energy minimisation (Bitzek et al. 2006) of an engine's systems, in place: one algorithm,
two reduction layouts.

Reaches the static state that MD settling approaches, without the slow decay of the sliding and
rattling modes that the normal-only dashpot barely damps. Same pair law as MD, without the
dashpot (the velocities here are fictitious); held coordinates stay held; at most ``max_move``
per grain per iteration. On a batched engine each system iterates serially in one thread (many
iterations per launch); on the grains engine every grain is in parallel, each sum is taken per
block of grains and the blocks in order (deterministic), and the neighbour list is checked
after every move. Both apply the same rule (``_decide``, ``_velocity``, ``_shrink``), so the
two layouts give the same bits where they see the same pairs.

For the driver a minimiser is stepped like an MD engine (``FireStepping``): an iteration counts
as a step. ``checkpoint()`` holds each system's FIRE state (fictitious velocities, dt, alpha, the
count of positive-power iterations, iterations, converged flags) with the engine's own, and
``restore`` continues from it bit-identically.
"""

import numpy as np
import taichi as ti

from .. import backend
from ..errors import InputError
from ..physics.sums import gather_all
from .grains import BLOCK
from .state import free_axes, pooled

# The usual FIRE constants (Bitzek et al.; ASE's defaults).
N_MIN = 5
F_INC = 1.1
F_DEC = 0.5
ALPHA0 = 0.1
F_ALPHA = 0.99


@ti.func
def _decide(power, vnorm2, fnorm2, dt, alpha, n_pos, dt_max):
    """FIRE's rule after the power test: (a, scale, dt, alpha, n_pos); scale < 0 means zero the velocities."""
    a = 0.0
    scale = -1.0
    if power > 0:
        a = alpha
        scale = ti.sqrt(vnorm2 / fnorm2)
        n_pos += 1
        if n_pos > N_MIN:
            dt = ti.min(dt * F_INC, dt_max)
            alpha = alpha * F_ALPHA
    else:
        n_pos = 0
        dt = dt * F_DEC
        alpha = ALPHA0
    return a, scale, dt, alpha, n_pos


@ti.func
def _fold(res, power, fnorm2, vnorm2, f, v):
    """Fold one grain's force and velocity into the residual, the power F.v, |F|^2 and |v|^2."""
    return ti.max(res, f.norm()), power + f.dot(v), fnorm2 + f.dot(f), vnorm2 + v.dot(v)


@ti.func
def _velocity(v, f, a, scale, dt, m):
    """Mix the velocity towards the force (or zero it), then the Euler kick."""
    if scale < 0:
        v = ti.zero(v)
    else:
        v = (1 - a) * v + a * scale * f
    return v + dt / m * f


@ti.func
def _shrink(biggest, max_move):
    shrink = 1.0
    if biggest > max_move:
        shrink = max_move / biggest
    return shrink


@ti.data_oriented
class FireFields:
    """The evolving FIRE state of a batch: fictitious velocities, dt, alpha, the count of positive-power
    iterations, iterations, converged flags. Pooled by shape (``acquire_fire_fields``) as the engine's
    State is: the serial kernels below take both as compile-time arguments, so a Fire built on reused
    fields and a reused State runs kernels already compiled (a Fire used to compile its own, ~0.25 s)."""

    def __init__(self, n_systems: int, n_grains: int):
        real = backend.real()
        B, N = n_systems, n_grains
        self.B, self.N, self.real = B, N, real
        # 8-byte fields first (see engine.state.State: Taichi's Vulkan field layout)
        self.v = ti.Vector.field(2, real, shape=(B, N))
        self.fdt = ti.field(real, shape=B)
        self.alpha = ti.field(real, shape=B)
        self.iters = ti.field(ti.i64, shape=B)
        self.n_pos = ti.field(ti.i32, shape=B)
        self.done = ti.field(ti.i32, shape=B)


class BlockFireFields:
    """What one iteration of the grains layout's FIRE hands from one loop to the next (written before read)."""

    def __init__(self, n_systems: int, n_grains: int):
        real = backend.real()
        B, nb = n_systems, -(-n_grains // BLOCK)
        self.mix = ti.Vector.field(3, real, shape=B)  # move (1), mixing alpha, |v|/|F| (-1: zero v)
        self.shrink = ti.field(real, shape=B)
        self.part = ti.Vector.field(4, real, shape=(B, nb))  # residual, power, |F|^2, |v|^2 per block


def acquire_fire_fields(n_systems: int, n_grains: int, owner: object) -> FireFields:
    """FireFields of this shape for ``owner`` (a Fire), reused from one that is gone when one is free."""
    return pooled(FireFields, n_systems, n_grains, owner)


@ti.kernel
def _fire_init(fs: ti.template(), dt_start: float):
    for b, i in ti.ndrange(fs.B, fs.N):  # pooled fields hold the last minimisation's velocities
        fs.v[b, i] = ti.zero(fs.v[b, i])
    for b in range(fs.B):
        fs.fdt[b] = dt_start
        fs.alpha[b] = ALPHA0
        fs.n_pos[b] = 0
        fs.iters[b] = 0
        fs.done[b] = 0


# The FIRE state's transfers: one kernel each way (a to_numpy / from_numpy per field would compile one kernel
# per field and shape); the velocities behind a runtime row count, 0 where only the counters are read.
@ti.kernel
def _fire_get(fs: ti.template(), v_rows: ti.i32, v: ti.types.ndarray(), reals: ti.types.ndarray(),
              ints: ti.types.ndarray()):  # fmt: skip
    for b, i in ti.ndrange(v_rows, fs.N):
        for d in ti.static(range(2)):
            v[b, i, d] = fs.v[b, i][d]
    for b in range(fs.B):
        reals[b, 0] = fs.fdt[b]
        reals[b, 1] = fs.alpha[b]
        ints[b, 0] = fs.iters[b]
        ints[b, 1] = fs.done[b]
        ints[b, 2] = fs.n_pos[b]


@ti.kernel
def _fire_put(fs: ti.template(), v: ti.types.ndarray(), reals: ti.types.ndarray(), ints: ti.types.ndarray()):
    for b, i in ti.ndrange(fs.B, fs.N):
        fs.v[b, i] = ti.Vector([v[b, i, 0], v[b, i, 1]])
    for b in range(fs.B):
        fs.fdt[b] = reals[b, 0]
        fs.alpha[b] = reals[b, 1]
        fs.iters[b] = ints[b, 0]
        fs.done[b] = ti.cast(ints[b, 1], ti.i32)
        fs.n_pos[b] = ti.cast(ints[b, 2], ti.i32)


def _fire_read(fs: FireFields, velocities: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(v (B, N, 2) or a stand-in, [fdt, alpha] (B, 2), [iters, done, n_pos] (B, 3) int64)."""
    real = np.float64 if fs.real == ti.f64 else np.float32
    v = np.zeros((fs.B, fs.N, 2) if velocities else (1, 1, 1), real)
    reals, ints = np.zeros((fs.B, 2), real), np.zeros((fs.B, 3), np.int64)
    _fire_get(fs, fs.B if velocities else 0, v, reals, ints)
    return v, reals, ints


@ti.func
def _rule(fs: ti.template(), b, res, power, fnorm2, vnorm2, f_tol, dt_max):
    """System b's iteration after its sums: converged, or the mixing (a, scale) with dt, alpha updated."""
    go = 0
    a, scale = 0.0, 0.0
    if res < f_tol:
        fs.done[b] = 1
    else:
        go = 1
        a, scale, fs.fdt[b], fs.alpha[b], fs.n_pos[b] = _decide(
            power, vnorm2, fnorm2, fs.fdt[b], fs.alpha[b], fs.n_pos[b], dt_max
        )
    return go, a, scale


@ti.kernel
def _fire_serial(fs: ti.template(), st: ti.template(), stride: ti.i32, n_iter: ti.i64, f_tol: float, dt_max: float,
                 max_move: float, law: ti.template()):  # fmt: skip
    """Systems in parallel, serial sums: up to n_iter iterations of every system not yet converged."""
    for t in range(st.B * stride):
        if t % stride != 0:
            continue
        b = t // stride
        k = ti.i64(0)
        while k < n_iter and fs.done[b] == 0:
            res, power, fnorm2, vnorm2 = 0.0, 0.0, 0.0, 0.0
            for i in range(st.N):
                f = gather_all(st, st.src, b, i, 1.0, st.rc[b], law) * free_axes(st, b, i)
                st.force[b, i] = f
                res, power, fnorm2, vnorm2 = _fold(res, power, fnorm2, vnorm2, f, fs.v[b, i])
            go, a, scale = _rule(fs, b, res, power, fnorm2, vnorm2, f_tol, dt_max)
            if go:
                dt = fs.fdt[b]
                biggest = 0.0
                for i in range(st.N):
                    v = _velocity(fs.v[b, i], st.force[b, i], a, scale, dt, st.mass[b, i])
                    fs.v[b, i] = v
                    biggest = ti.max(biggest, dt * v.norm())
                shrink = _shrink(biggest, max_move)
                for i in range(st.N):
                    st.r[0, b, i] = st.r[0, b, i] + shrink * dt * fs.v[b, i]
                fs.iters[b] += 1
            k += 1


class FireStepping:
    """A FIRE minimiser seen as the driver sees an MD engine: ``set_step_cap``, ``advance``,
    ``running``, ``steps``, ``checkpoint``; an iteration counts as a step. ``finish()`` zeroes the
    fictitious velocities and restarts the engine's integrator at the minimised positions."""

    _cap = 2**62
    force_tol: float | None = None

    def set_step_cap(self, max_steps: int) -> None:
        self._cap = int(max_steps)

    @property
    def B(self) -> int:
        return self.sim.B

    @property
    def steps(self) -> np.ndarray:
        return self.iterations

    @property
    def running(self) -> np.ndarray:
        state = self._state()
        return (state[:, 1] == 0) & (state[:, 0] < self._cap)

    def advance(self, n_steps: int, settle=None, raise_on_diverge: bool = True) -> None:
        """Up to ``n_steps`` more iterations of every system not yet converged (``settle`` is unused:
        FIRE stops at its own ``force_tol``)."""
        if self.force_tol is None:
            raise ValueError("FIRE needs force_tol (given to the constructor or to run())")
        state = self._state()
        left = min(int(n_steps), self._cap - int(state[:, 0].max()))
        if left > 0 and ((state[:, 1] == 0) & (state[:, 0] < self._cap)).any():
            self._iterations(left)

    def checkpoint(self) -> dict[str, np.ndarray]:
        """The engine's checkpoint and, under ``fire_`` names, the minimiser's per-system state."""
        raise NotImplementedError

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Continue from ``checkpoint()`` output of a minimiser built on the same systems."""
        raise NotImplementedError

    def finish(self) -> None:
        self.sim.reset_motion()

    def run(self, max_iter: int, force_tol: float, chunk: int = 20000, on_chunk=None) -> None:
        """Iterate until every system's residual force is below ``force_tol`` or ``max_iter``."""
        self.force_tol = float(force_tol)
        self.set_step_cap(max_iter)
        while self.running.any():
            self.advance(chunk)
            if on_chunk is not None:
                on_chunk(self)
        self.finish()


@ti.data_oriented
class Fire(FireStepping):
    """Minimise every system of ``sim`` (any engine) in place; held coordinates stay held."""

    def __init__(self, sim, dt_start: float, dt_max: float, max_move: float = 0.01, force_tol: float | None = None,
                 unroll: int = 4):  # fmt: skip
        self.sim = sim
        if sim.law.rotating:
            raise InputError(
                "model.tangential",
                sim.law.tangential,
                '"none" for FIRE: it does not move the angles yet (a frictional system settles by MD)',
            )
        self.law = sim.law.without_damping()  # the pair law without its dashpot: the velocities are fictitious
        self.force_tol = force_tol
        self.blocks = getattr(sim, "layout", "") == "grains"
        self.unroll = int(unroll)
        B = sim.B
        self.fs = acquire_fire_fields(B, sim.N, self)
        self.v, self.fdt, self.alpha = self.fs.v, self.fs.fdt, self.fs.alpha
        self.n_pos, self.iters, self.done = self.fs.n_pos, self.fs.iters, self.fs.done
        if self.blocks:
            bf = pooled(BlockFireFields, B, sim.N, self)
            self.mix, self.shrink, self.part = bf.mix, bf.shrink, bf.part
        self.dt_max = float(dt_max)
        self.max_move = float(max_move)
        self.dt_start = float(dt_start)
        self._init(self.dt_start)

    def _init(self, dt_start: float) -> None:
        _fire_init(self.fs, float(dt_start))

    def restart(self) -> None:
        """A fresh minimisation from where the grains are (the next round or point of a protocol): no velocity,
        the start step and mixing again."""
        self.v.fill(0)
        self._init(self.dt_start)

    # The evolving FIRE state (everything else, mix, shrink, part, is rebuilt within an iteration): checkpoint
    # names, and where each is in _fire_read's arrays.
    _FIRE_FIELDS = {"v": ("v", None), "fdt": ("reals", 0), "alpha": ("reals", 1), "n_pos": ("ints", 2),
                    "iters": ("ints", 0), "done": ("ints", 1)}  # fmt: skip
    _FIRE_INT32 = ("n_pos", "done")

    def checkpoint(self) -> dict[str, np.ndarray]:
        v, reals, ints = _fire_read(self.fs, velocities=True)
        parts = {"v": v, "reals": reals, "ints": ints}
        out = {}
        for k, (part, col) in self._FIRE_FIELDS.items():
            value = parts[part] if col is None else parts[part][:, col].copy()
            out[f"fire_{k}"] = value.astype(np.int32) if k in self._FIRE_INT32 else value
        return {**self.sim.checkpoint(), **out}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        missing = [f"fire_{k}" for k in self._FIRE_FIELDS if f"fire_{k}" not in state]
        if missing:
            raise InputError("checkpoint", ", ".join(missing), "a checkpoint written during a FIRE settle")
        v, reals, ints = _fire_read(self.fs, velocities=True)
        parts = {"v": v, "reals": reals, "ints": ints}
        for k, (part, col) in self._FIRE_FIELDS.items():
            value = np.asarray(state[f"fire_{k}"])
            want = parts[part].shape if col is None else (self.sim.B,)
            if value.shape != want:
                raise InputError("checkpoint", f"fire_{k}", f"the shape of this batch ({want})")
            if col is None:
                parts[part][...] = value.astype(parts[part].dtype)
            else:
                kind = np.int32 if k in self._FIRE_INT32 else parts[part].dtype
                parts[part][:, col] = value.astype(kind)
        _fire_put(self.fs, v, reals, ints)
        self.sim.restore(state)

    def _state(self) -> np.ndarray:
        """Per system: iterations, converged (int64, (B, 2))."""
        return _fire_read(self.fs, velocities=False)[2][:, :2].copy()

    @property
    def converged(self) -> np.ndarray:
        return self._state()[:, 1].astype(bool)

    @property
    def iterations(self) -> np.ndarray:
        return self._state()[:, 0]

    def _iterations(self, n: int) -> None:
        if not self.blocks:
            sim = self.sim
            _fire_serial(self.fs, sim.st, sim._stride, n, self.force_tol, self.dt_max, self.max_move, self.law)
            return
        sim = self.sim
        sim._ensure_list(predicted=False)
        left = n
        while left > 0:
            k = min(self.unroll, left)
            flags = int(self._iterate_blocks(sim.nl.nbr, k, self.force_tol))
            left -= k
            if flags & 1:
                sim.rebuild_list()
            if self._state()[:, 1].all():
                break

    # -------------------------------------------------- grains in parallel, block sums
    @ti.kernel
    def _iterate_blocks(self, nbr: ti.template(), n: ti.i32, f_tol: float) -> ti.i32:
        sim = self.sim
        st = self.sim.st
        S = ti.static(sim._spread_blocks)  # every CPU thread its share of the blocks (backend.spread)
        sim._flags[None] = 0
        for s in ti.static(range(self.unroll)):
            sim._go[None] = 0
            if sim._flags[None] == 0 and s < n:
                sim._go[None] = 1
            ti.loop_config(block_dim=sim._block_dim)
            for u in range(sim.B * sim.nblk * S):
                if u % S != 0:
                    continue
                t = u // S
                b = t // sim.nblk
                if sim._go[None] != 0 and self.done[b] == 0:
                    blk = t - b * sim.nblk
                    res, power, fnorm2, vnorm2 = 0.0, 0.0, 0.0, 0.0
                    for i in range(blk * BLOCK, ti.min((blk + 1) * BLOCK, sim.N)):
                        f = sim.gather(nbr, b, i, 1.0, self.law) * free_axes(st, b, i)
                        st.force[b, i] = f
                        res, power, fnorm2, vnorm2 = _fold(res, power, fnorm2, vnorm2, f, self.v[b, i])
                    self.part[b, blk] = ti.Vector([res, power, fnorm2, vnorm2])
            for b in range(sim.B):
                self.mix[b] = ti.Vector([0.0, 0.0, 0.0])
                if sim._go[None] != 0 and self.done[b] == 0:
                    res, power, fnorm2, vnorm2 = 0.0, 0.0, 0.0, 0.0
                    for blk in range(sim.nblk):
                        p = self.part[b, blk]
                        res = ti.max(res, p[0])
                        power += p[1]
                        fnorm2 += p[2]
                        vnorm2 += p[3]
                    go, a, scale = _rule(self.fs, b, res, power, fnorm2, vnorm2, f_tol, self.dt_max)
                    if go:
                        self.mix[b] = ti.Vector([1.0, a, scale])
            ti.loop_config(block_dim=sim._block_dim)
            for u in range(sim.B * sim.nblk * S):
                if u % S != 0:
                    continue
                t = u // S
                b = t // sim.nblk
                if self.mix[b][0] != 0:
                    blk = t - b * sim.nblk
                    biggest = 0.0
                    for i in range(blk * BLOCK, ti.min((blk + 1) * BLOCK, sim.N)):
                        v = _velocity(self.v[b, i], st.force[b, i], self.mix[b][1], self.mix[b][2], self.fdt[b],
                                      st.mass[b, i])  # fmt: skip
                        self.v[b, i] = v
                        biggest = ti.max(biggest, self.fdt[b] * v.norm())
                    self.part[b, blk][0] = biggest
            for b in range(sim.B):
                if self.mix[b][0] != 0:
                    biggest = 0.0
                    for blk in range(sim.nblk):
                        biggest = ti.max(biggest, self.part[b, blk][0])
                    self.shrink[b] = _shrink(biggest, self.max_move)
                    self.iters[b] += 1
            for b, i in sim.px:
                if self.mix[b][0] != 0:
                    x = st.r[0, b, i] + self.shrink[b] * self.fdt[b] * self.v[b, i]
                    st.r[0, b, i] = x
                    sim.px[b, i] = x
                    sim.flag_if_left_skin(b, i, x)
        return sim._flags[None]


LargeFire = Fire  # the grains layout's FIRE is the same class (kept for existing callers)
