"""A plain NumPy oracle of taigran's model and time step, batched over independent systems.

This is the reference that tests and benchmarks compare taigran against. It restates the model of
``docs/MODEL.md`` (normal spring-dashpot contact, selective ``1/r^2`` binding that attracts, held
coordinates; and the Hertz contact and viscoelastic dashpot of ``docs/contacts.md``) and both of
taigran's integrators (Gear fifth-order predictor-corrector on scaled derivatives, with taigran's
RK4 start-up, and velocity Verlet in the same storage) in the most direct vectorised form: every
pair of every system at once, as ``(B, N, N)`` arrays. It is written for clarity, not speed, and its
physics imports nothing from taigran, so that agreement between the two is evidence about both.
Only :func:`from_specs` touches taigran, to read its ``SystemSpec``.

Shapes: ``B`` systems of ``N`` grains; positions and velocities ``(B, N, 2)``; per-grain arrays
``(B, N)``; per-system parameters scalars or ``(B,)``.

Run as a script for a small timing of B copies of the paper's 15-grain strip::

    python benchmarks/reference_numpy.py --batch 16 --steps 1000
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np

# Grain types (index the k_ij table and b), constraints and end flags, as taigran codes them.
A, E, I = 0, 1, 2
FREE, HOLD_X, CLAMP = 0, 1, 2
NOT_END, LEFT_END, RIGHT_END = 0, 1, 2

SCHEMES = ("gear5", "verlet")
# Gear corrector: c_0 = 3/16 for velocity-dependent forces (dashpot), 3/20 otherwise.
GEAR_C_VELOCITY = (3 / 16, 251 / 360, 1.0, 11 / 18, 1 / 6, 1 / 60)
GEAR_C_POSITION = (3 / 20, 251 / 360, 1.0, 11 / 18, 1 / 6, 1 / 60)


def k_table(k1: float, k2: float, k_ee: float) -> np.ndarray:
    """Symmetric 3x3 binding table by type: k_AA = k_AE = k_AI = k_IE = k1, k_II = k2, k_EE = k_ee."""
    t = np.zeros((3, 3))
    for i, j in ((A, A), (A, E), (A, I), (I, E)):
        t[i, j] = t[j, i] = k1
    t[I, I] = k2
    t[E, E] = k_ee
    return t


def pascal_matrix(order: int = 6) -> np.ndarray:
    """Upper-triangular Pascal matrix: row n, column m holds binomial(m, n)."""
    return np.array([[math.comb(m, n) for m in range(order)] for n in range(order)], dtype=float)


def free_mask(hold: np.ndarray) -> np.ndarray:
    """(..., N) of FREE / HOLD_X / CLAMP codes -> (..., N, 2) of 1.0 where a coordinate may move."""
    hold = np.asarray(hold)
    free = np.ones(hold.shape + (2,))
    free[hold == HOLD_X, 0] = 0.0
    free[hold == CLAMP, :] = 0.0
    return free


@dataclass
class ReferenceDiagnostics:
    """Per-system numbers at the current state (arrays of length B), named as in taigran."""

    kinetic: np.ndarray
    potential: np.ndarray
    residual: np.ndarray
    f_left: np.ndarray
    f_right: np.ndarray
    max_overlap: np.ndarray

    @property
    def energy(self) -> np.ndarray:
        return self.kinetic + self.potential


def _per_system(value, B: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(B, float(arr))
    if arr.shape != (B,):
        raise ValueError(f"{name}: expected a scalar or shape ({B},), got {arr.shape}")
    return arr.copy()


def _per_grain(value, B: int, N: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    try:
        return np.broadcast_to(arr, (B, N)).copy()
    except ValueError:
        raise ValueError(f"{name}: expected something broadcastable to ({B}, {N}), got {arr.shape}") from None


class ReferenceBatch:
    """B independent systems of N grains, advanced by the same step as taigran.

    State: ``r`` of shape (order, B, N, 2), the scaled derivatives r_n = dt^n / n! d^n x / dt^n
    (order 6 for Gear, 3 for Verlet).
    """

    def __init__(
        self,
        positions,
        velocities,
        types,
        masses,
        diameters,
        free,
        ends,
        k1,
        k2,
        k_ee,
        b,
        k_r,
        k_v,
        dt,
        scheme: str = "gear5",
        normal: str = "linear",
        damping: str = "constant",
    ):
        """``k_r`` is the normal law's stiffness: F = k_r xi ("linear") or k_r xi^(3/2) ("hertz"); ``k_v`` the
        dashpot's: k_v dxi/dt ("constant") or k_v sqrt(xi) dxi/dt ("viscoelastic")."""
        if scheme not in SCHEMES:
            raise ValueError(f"scheme: one of {SCHEMES}, got {scheme!r}")
        x0 = np.array(positions, dtype=float)
        if x0.ndim != 3 or x0.shape[2] != 2:
            raise ValueError(f"positions: expected shape (B, N, 2), got {x0.shape}")
        B, N, _ = x0.shape
        self.B, self.N, self.scheme = B, N, scheme
        if normal not in ("linear", "hertz") or damping not in ("constant", "viscoelastic"):
            raise ValueError(f"normal / damping: linear or hertz / constant or viscoelastic, got {normal} / {damping}")
        self.hertz, self.viscoelastic = normal == "hertz", damping == "viscoelastic"
        v0 = np.zeros_like(x0) if velocities is None else np.broadcast_to(velocities, x0.shape).astype(float)
        self.types = np.broadcast_to(np.asarray(types, dtype=np.int64), (B, N)).copy()
        self.mass = _per_grain(masses, B, N, "masses")
        self.diam = _per_grain(diameters, B, N, "diameters")
        self.free = np.broadcast_to(np.asarray(free, dtype=float), (B, N, 2)).copy()
        self.ends = np.broadcast_to(np.asarray(ends, dtype=np.int64), (B, N)).copy()
        self.dt = _per_system(dt, B, "dt")
        if np.any(~np.isfinite(self.dt)) or np.any(self.dt <= 0):
            raise ValueError(f"dt: finite and > 0, got {dt!r}")
        k1, k2, k_ee = (_per_system(v, B, n) for v, n in ((k1, "k1"), (k2, "k2"), (k_ee, "k_ee")))
        self.k_r = _per_system(k_r, B, "k_r")
        self.k_v = _per_system(k_v, B, "k_v")
        bb = np.broadcast_to(np.asarray(b, dtype=float), (B, 3))

        # k_ij b_i b_j for every pair of every system, zero on the diagonal.
        table = np.stack([k_table(k1[s], k2[s], k_ee[s]) * np.outer(bb[s], bb[s]) for s in range(B)])
        rows = np.arange(B)[:, None, None]
        self.kbb = table[rows, self.types[:, :, None], self.types[:, None, :]]
        self.offdiag = ~np.eye(N, dtype=bool)[None]
        self.kbb = np.where(self.offdiag, self.kbb, 0.0)

        self.gear_c = np.array(GEAR_C_VELOCITY if np.any(self.k_v != 0) else GEAR_C_POSITION)
        self.pascal = pascal_matrix(6)
        self.steps = 0

        v0 = v0 * self.free
        order = 6 if scheme == "gear5" else 3
        self.r = np.zeros((order, B, N, 2))
        self.r[0] = x0
        self.r[1] = v0 * self._dt3
        self._start(x0, v0)

    # ------------------------------------------------------------------ physics
    @property
    def _dt3(self) -> np.ndarray:
        return self.dt[:, None, None]

    def _pairs(self, x: np.ndarray):
        """r_ij = x_i - x_j, |r_ij| (1 on the diagonal, which every pair term excludes) and reach."""
        rij = x[:, :, None, :] - x[:, None, :, :]
        dist = np.sqrt(np.sum(rij * rij, axis=-1))
        dist = np.where(self.offdiag, dist, 1.0)
        reach = 0.5 * (self.diam[:, :, None] + self.diam[:, None, :])
        return rij, dist, reach

    def force(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Total force (B, N, 2) on every grain at positions x and velocities v: contact + binding."""
        rij, dist, reach = self._pairs(x)
        n = rij / dist[..., None]
        vij = v[:, :, None, :] - v[:, None, :, :]
        touching = self.offdiag & (dist < reach)
        xi = reach - dist
        vn = np.sum(vij * n, axis=-1)
        root = np.sqrt(np.maximum(xi, 0.0))
        spring = xi * root if self.hertz else xi
        dashpot = root * vn if self.viscoelastic else vn
        contact = np.where(touching, self.k_r[:, None, None] * spring - self.k_v[:, None, None] * dashpot, 0.0)
        binding = np.where(self.kbb != 0.0, -self.kbb / dist**3, 0.0)
        pair = contact[..., None] * n + binding[..., None] * rij
        return pair.sum(axis=2)

    def accel(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Acceleration F / m with held coordinates zeroed."""
        return self.force(x, v) / self.mass[..., None] * self.free

    def _rk4(self, x, v, h):
        f = self.free
        k1x, k1v = v * f, self.accel(x, v)
        k2x, k2v = (v + 0.5 * h * k1v) * f, self.accel(x + 0.5 * h * k1x, v + 0.5 * h * k1v)
        k3x, k3v = (v + 0.5 * h * k2v) * f, self.accel(x + 0.5 * h * k2x, v + 0.5 * h * k2v)
        k4x, k4v = (v + h * k3v) * f, self.accel(x + h * k3x, v + h * k3v)
        return (
            x + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x),
            v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v),
        )

    def _start(self, x0, v0) -> None:
        """r_2 from the force; for Gear, r_3..r_5 from central differences of a(t) along an RK4 probe."""
        dt = self._dt3
        a0 = self.accel(x0, v0)
        self.r[2] = 0.5 * dt**2 * a0
        if self.scheme != "gear5":
            return
        sub = 8
        acc = {0: a0}
        for sign in (1, -1):
            x, v = x0.copy(), v0.copy()
            h = sign * dt / sub
            for k in range(1, 2 * sub + 1):
                x, v = self._rk4(x, v, h)
                if k % sub == 0:
                    acc[sign * (k // sub)] = self.accel(x, v)
        am2, am1, ap1, ap2 = acc[-2], acc[-1], acc[1], acc[2]
        a1 = (am2 - 8 * am1 + 8 * ap1 - ap2) / (12 * dt)
        a2 = (-am2 + 16 * am1 - 30 * a0 + 16 * ap1 - ap2) / (12 * dt**2)
        a3 = (-am2 + 2 * am1 - 2 * ap1 + ap2) / (2 * dt**3)
        self.r[3] = dt**3 / 6 * a1
        self.r[4] = dt**4 / 24 * a2
        self.r[5] = dt**5 / 120 * a3

    def _step_gear(self) -> None:
        dt = self._dt3
        # r^p = P r, each row summed in increasing m (r_n + binom(n+1, n) r_(n+1) + ...).
        rp = np.zeros_like(self.r)
        for n in range(6):
            for m in range(n, 6):
                rp[n] = rp[n] + self.pascal[n, m] * self.r[m]
        f = self.force(rp[0], rp[1] / dt)
        delta = (0.5 * dt**2 * f / self.mass[..., None] - rp[2]) * self.free
        self.r = rp + self.gear_c[:, None, None, None] * delta[None]

    def _step_verlet(self) -> None:
        dt = self._dt3
        r = self.r
        r[0] += r[1] + r[2]
        r[1] += r[2]
        r[2] = 0.5 * dt**2 * self.accel(r[0], r[1] / dt)
        r[1] += r[2]

    def step(self, n: int = 1) -> None:
        """Advance every system by n steps."""
        advance = self._step_gear if self.scheme == "gear5" else self._step_verlet
        for _ in range(int(n)):
            advance()
        self.steps += int(n)

    # ------------------------------------------------------------------ read-out
    @property
    def positions(self) -> np.ndarray:
        return self.r[0].copy()

    @property
    def velocities(self) -> np.ndarray:
        return self.r[1] / self._dt3

    @property
    def derivatives(self) -> np.ndarray:
        """All scaled derivatives, shape (order, B, N, 2)."""
        return self.r.copy()

    def forces(self) -> np.ndarray:
        """Force on every grain at the current state (B, N, 2)."""
        return self.force(self.positions, self.velocities)

    def diagnostics(self) -> ReferenceDiagnostics:
        x, v = self.positions, self.velocities
        f = self.force(x, v)
        kinetic = 0.5 * np.sum(self.mass[..., None] * v * v, axis=(1, 2))
        _, dist, reach = self._pairs(x)
        upper = np.triu(np.ones((self.N, self.N), dtype=bool), k=1)[None]
        xi = np.where(upper, reach - dist, -np.inf)
        xi0 = np.maximum(xi, 0.0)
        stored = 0.4 * xi0**2.5 if self.hertz else 0.5 * xi0**2
        contact = np.where(xi > 0, self.k_r[:, None, None] * stored, 0.0)
        binding = np.where(upper & (self.kbb != 0.0), -self.kbb / dist, 0.0)
        potential = np.sum(contact + binding, axis=(1, 2))
        residual = np.max(np.sqrt(np.sum((f * self.free) ** 2, axis=-1)), axis=1)
        f_left = np.sum(np.where(self.ends == LEFT_END, f[..., 0], 0.0), axis=1)
        f_right = np.sum(np.where(self.ends == RIGHT_END, f[..., 0], 0.0), axis=1)
        max_overlap = np.maximum(np.max(xi, axis=(1, 2)), 0.0)
        return ReferenceDiagnostics(kinetic, potential, residual, f_left, f_right, max_overlap)


# ---------------------------------------------------------------------- builders
def from_specs(specs, dt=1e-3, scheme: str = "gear5") -> ReferenceBatch:
    """A ReferenceBatch of the same systems as a list of ``taigran.engine.SystemSpec``.

    Reads the specs' fields only; ``dt`` is a scalar or one per system, as for taigran's Simulation.
    """
    specs = list(specs)
    if not specs:
        raise ValueError("specs: at least one system")
    N = specs[0].n
    if any(s.n != N for s in specs):
        raise ValueError("specs: systems of equal grain count")
    for s in specs:
        if getattr(s.model, "cutoff", None) is not None:
            raise ValueError("the reference binds every pair; a model with a binding cutoff is not covered")

    def grains(value, default, dtype):
        return np.full(N, default, dtype) if value is None else np.asarray(value, dtype)

    def stiffness(m) -> float:
        """k_r, or Hertz's (4/3) E* sqrt(R*) with E* = E / (2 (1 - nu^2)) and R* = D / 4 (equal grains)."""
        if getattr(m, "normal", "linear") == "hertz" and m.youngs_modulus is not None:
            return 4.0 / 3.0 * m.youngs_modulus / (2.0 * (1.0 - m.poisson_ratio**2)) * math.sqrt(m.diameter / 4.0)
        return m.k_r

    laws = {(getattr(s.model, "normal", "linear"), getattr(s.model, "damping", "constant")) for s in specs}
    if len(laws) != 1:
        raise ValueError(f"specs: one normal and one damping law for the batch, got {sorted(laws)}")
    (normal, damping) = laws.pop()

    return ReferenceBatch(
        positions=np.stack([np.asarray(s.positions, float) for s in specs]),
        velocities=np.stack(
            [np.zeros((N, 2)) if s.velocities is None else np.asarray(s.velocities, float) for s in specs]
        ),
        types=np.stack([np.asarray(s.types) for s in specs]),
        masses=np.stack([np.full(N, s.model.mass) for s in specs]),
        diameters=np.stack([np.full(N, s.model.diameter) for s in specs]),
        free=free_mask(np.stack([grains(s.hold, FREE, np.int64) for s in specs])),
        ends=np.stack([grains(s.end, NOT_END, np.int64) for s in specs]),
        k1=[s.model.k1 for s in specs],
        k2=[s.model.k2 for s in specs],
        k_ee=[s.model.k1 if s.model.k_EE is None else s.model.k_EE for s in specs],
        b=np.array([s.model.b for s in specs], dtype=float),
        k_r=[stiffness(s.model) for s in specs],
        k_v=[s.model.k_v for s in specs],
        dt=dt,
        scheme=scheme,
        normal=normal,
        damping=damping,
    )


def paper_strip(config: str = "000 10 100 10 000 00", strain: float = 1.001):
    """The paper's 15-grain strip (Eqs. 17-20), end columns held in x, x scaled by ``strain``.

    Returns positions (15, 2), types (15,), hold codes and end flags, independently of taigran.
    """
    n = 15
    pos = np.empty((n, 2))
    col = np.empty(n, dtype=np.int64)
    for i in range(n):
        p = ((i // 5) + i) // 3
        q = (1 - p % 2) * (1 - i % 5) + (p % 2) * (3.5 - i % 5)
        pos[i] = (p * math.cos(math.pi / 6), 2 * q * math.sin(math.pi / 6))
        col[i] = p
    pos[:, 0] *= strain
    bits = np.array([int(c) for c in config if c in "01"])
    if bits.size != n:
        raise ValueError(f"config: {n} bits, got {config!r}")
    left, right = col == 0, col == col.max()
    types = np.where(bits == 1, I, A)
    types[left | right] = E
    hold = np.where(left | right, HOLD_X, FREE)
    ends = np.where(left, LEFT_END, np.where(right, RIGHT_END, NOT_END))
    return pos, types, hold, ends


def strip_batch(batch: int, scheme: str = "gear5", dt: float = 1e-3) -> ReferenceBatch:
    """``batch`` copies of the strained paper strip with the paper's model parameters."""
    pos, types, hold, ends = paper_strip()
    return ReferenceBatch(
        positions=np.broadcast_to(pos, (batch,) + pos.shape),
        velocities=None,
        types=types,
        masses=1.0,
        diameters=1.0,
        free=free_mask(hold),
        ends=ends,
        k1=1e-2,
        k2=1e-5,
        k_ee=1e-2,
        b=(1, 1, 1),
        k_r=50.0,
        k_v=0.5,
        dt=dt,
        scheme=scheme,
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Time the NumPy reference on B copies of the 15-grain strip.")
    parser.add_argument("--batch", type=int, default=16, help="number of systems B (default 16)")
    parser.add_argument("--steps", type=int, default=1000, help="steps to time (default 1000)")
    parser.add_argument("--scheme", choices=SCHEMES, default="gear5")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    ref = strip_batch(args.batch, args.scheme)
    t1 = time.perf_counter()
    ref.step(args.steps)
    t2 = time.perf_counter()
    rate = args.steps / (t2 - t1)
    print(
        f"reference_numpy {args.scheme}: B={args.batch} N={ref.N} steps={args.steps} "
        f"start-up {t1 - t0:.3f} s, run {t2 - t1:.3f} s: "
        f"{rate:.4g} steps/s, {rate * args.batch:.4g} system-steps/s"
    )


if __name__ == "__main__":
    main()
