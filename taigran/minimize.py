"""FIRE energy minimisation (Bitzek et al. 2006) on a Simulation's batch.

Reaches the static state that MD settling approaches, without the slow decay
of the sliding and rattling modes that the normal-only dashpot barely damps.
Same pair forces as MD, without the dashpot (velocities here are fictitious).
"""

import numpy as np
import taichi as ti

from .forces import system_forces
from .simulation import Simulation

# The usual FIRE constants (Bitzek et al.; ASE's defaults).
N_MIN = 5
F_INC = 1.1
F_DEC = 0.5
ALPHA0 = 0.1
F_ALPHA = 0.99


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
        return ~self.converged & (self.iterations < self._cap)

    def advance(self, n_steps: int, settle=None, raise_on_diverge: bool = True) -> None:
        """Up to ``n_steps`` more iterations of every system not yet converged (``settle`` is unused:
        FIRE stops at its own ``force_tol``)."""
        if self.force_tol is None:
            raise ValueError("FIRE needs force_tol (given to the constructor or to run())")
        left = min(int(n_steps), self._cap - int(self.iterations.max()))
        if left > 0 and self.running.any():
            self._iterations(left)

    def checkpoint(self) -> None:
        """FIRE keeps no resumable state: an interrupted minimisation is simply run again."""
        return None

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
    """Minimise every system of ``sim`` in place; held coordinates stay held."""

    def __init__(
        self, sim: Simulation, dt_start: float, dt_max: float, max_move: float = 0.01, force_tol: float | None = None
    ):
        self.sim = sim
        self.force_tol = force_tol
        st = sim.st
        self.v = ti.Vector.field(2, st.real, shape=(st.B, st.N))
        self.fdt = ti.field(st.real, shape=st.B)
        self.alpha = ti.field(st.real, shape=st.B)
        self.n_pos = ti.field(ti.i32, shape=st.B)
        self.iters = ti.field(ti.i64, shape=st.B)
        self.done = ti.field(ti.i32, shape=st.B)
        self.dt_max = float(dt_max)
        self.max_move = float(max_move)
        self.fdt.fill(dt_start)
        self.alpha.fill(ALPHA0)

    @ti.kernel
    def _iterate(self, stride: ti.i32, n_iter: ti.i64, f_tol: float):
        for t in range(self.sim.st.B * stride):
            if t % stride != 0:
                continue
            b = t // stride
            k = ti.i64(0)
            while k < n_iter and self.done[b] == 0:
                system_forces(self.sim.st, b, 1.0, ti.static(self.sim.binding), False)
                res = 0.0
                power = 0.0
                fnorm2 = 0.0
                vnorm2 = 0.0
                for i in range(self.sim.st.N):
                    f = self.sim.st.force[b, i] * self.sim.st.free[b, i]
                    self.sim.st.force[b, i] = f
                    res = ti.max(res, f.norm())
                    power += f.dot(self.v[b, i])
                    fnorm2 += f.dot(f)
                    vnorm2 += self.v[b, i].dot(self.v[b, i])
                if res < f_tol:
                    self.done[b] = 1
                else:
                    dt = self.fdt[b]
                    if power > 0:
                        a = self.alpha[b]
                        scale = ti.sqrt(vnorm2 / fnorm2)
                        for i in range(self.sim.st.N):
                            self.v[b, i] = (1 - a) * self.v[b, i] + a * scale * self.sim.st.force[b, i]
                        self.n_pos[b] += 1
                        if self.n_pos[b] > N_MIN:
                            self.fdt[b] = ti.min(dt * F_INC, self.dt_max)
                            self.alpha[b] = a * F_ALPHA
                    else:
                        for i in range(self.sim.st.N):
                            self.v[b, i] = ti.zero(self.v[b, i])
                        self.n_pos[b] = 0
                        self.fdt[b] = dt * F_DEC
                        self.alpha[b] = ALPHA0
                    dt = self.fdt[b]
                    biggest = 0.0
                    for i in range(self.sim.st.N):
                        self.v[b, i] += dt / self.sim.st.mass[b, i] * self.sim.st.force[b, i]
                        biggest = ti.max(biggest, dt * self.v[b, i].norm())
                    shrink = 1.0
                    if biggest > self.max_move:
                        shrink = self.max_move / biggest
                    for i in range(self.sim.st.N):
                        self.sim.st.r[0, b, i] += shrink * dt * self.v[b, i]
                    self.iters[b] += 1
                k += 1

    def _iterations(self, n: int) -> None:
        self._iterate(self.sim._stride, n, self.force_tol)

    @property
    def converged(self) -> np.ndarray:
        return self.done.to_numpy().astype(bool)

    @property
    def iterations(self) -> np.ndarray:
        return self.iters.to_numpy()
