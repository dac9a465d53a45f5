"""Small systems the layout and kernel tests share: random clusters, the paper's strip, a caged grain; and the
schemes and models they run (``cases``); and ``apart``, which runs engines one after another on one pooled State.

Kernels take an engine's State as a compile-time argument (engine.state.acquire_state), so every live engine of a
shape compiles every kernel again, and so does every new shape (B, N): the kernels are most of these tests' time.
The tests therefore run the engines they compare one at a time (``apart``) and keep to few shapes.
"""

import gc

import numpy as np
import pytest

from taigran.engine import CLAMP, HOLD_X, LEFT_END, NOT_END, RIGHT_END, SystemSpec
from taigran.lattice import Lattice
from taigran.model import A, E, I, Model


def cluster(n, seed, model, spread=None, speed=0.05, unequal=False):
    """n grains at random, none closer than 0.92 D, random types, holds and velocities (std ``speed``); with
    ``unequal``, diameters from 0.9 to 1.1 D and masses as their squares (drawn last: the rest is the same)."""
    rng = np.random.default_rng(seed)
    spread = spread or 0.8 * np.sqrt(n)
    pts = []
    while len(pts) < n:
        p = rng.uniform(-spread, spread, 2)
        if all(np.linalg.norm(p - q) > 0.92 for q in pts):
            pts.append(p)
    types = rng.integers(0, 3, n).astype(np.int32)
    hold = rng.choice([0, 0, 0, HOLD_X, CLAMP], n).astype(np.int32)
    spec = SystemSpec(np.array(pts), types, model, velocities=rng.normal(0, speed, (n, 2)), hold=hold)
    if unequal:
        spec.diameters = rng.uniform(0.9, 1.1, n) * model.diameter
        spec.masses = (spec.diameters / model.diameter) ** 2 * model.mass
    return spec


def strip(strain, config_types=None, model=None, columns=6):
    """The paper's 15-grain strip at ``strain``, its ends held in x; interstitials at ``config_types``. With
    ``columns`` = 8, a longer strip of 20 grains (the register loop's largest systems)."""
    lat = Lattice(columns, 3)
    x = lat.positions.copy()
    x[:, 0] *= 1 + strain
    types = np.where(lat.left | lat.right, E, A).astype(np.int32)
    if config_types is not None:
        types[lat.interior[config_types]] = I
    return SystemSpec(
        x,
        types,
        model or Model(),
        hold=np.where(lat.left | lat.right, HOLD_X, 0).astype(np.int32),
        end=np.where(lat.left, LEFT_END, np.where(lat.right, RIGHT_END, NOT_END)).astype(np.int32),
    )


def cage(x, y, speed=0.0, n=7):
    """A free grain at (x, y) inside a ring of six clamped ones; with ``n`` > 7, clamped grains in a row 40 D
    away make up n grains (a batch of the other tests' shape: no new kernels)."""
    ring = [[0.97 * np.cos(a), 0.97 * np.sin(a)] for a in np.arange(6) * np.pi / 3]
    far = [[40.0 + 1.5 * k, 0.0] for k in range(n - 7)]
    pts = np.array([[x, y], *ring, *far])
    vel = np.zeros((n, 2))
    vel[0, 0] = speed
    hold = np.array([0] + [CLAMP] * (n - 1), np.int32)
    return SystemSpec(pts, np.full(n, A, np.int32), Model(), velocities=vel, hold=hold)


def diverging_cages(n=7) -> tuple[list[SystemSpec], list[float]]:
    """Three cages and their steps for the divergence tests: a runaway overlap (a grain thrown at the ring), a
    non-finite position (a grain on top of a ring grain: no contact normal) and one that runs on."""
    return [cage(0.0, 0.0, speed=8.0, n=n), cage(0.97, 0.0, n=n), cage(0.02, 0.01, n=n)], [0.1, 0.1, 1e-3]


def record(sim) -> dict:
    """What the bit-identity tests compare of an engine: its derivatives, last forces, per-system counters
    (``state.SYS_COLUMNS``: status, steps, caps, settle and fail steps, grains, reasons) and energy checks
    (start, scale, lowest, failing), read in bulk (one compiled kernel each, not one per field)."""
    return {
        "layout": sim.layout,
        "kernel": getattr(sim, "kernel", ""),
        "derivatives": sim.derivatives(),
        "force": sim.st.get_force(),
        "sys": sim.st.get_sys(),
        "energy": sim.st.get_energy(),
    }


def apart(makers, run=None) -> list:
    """``run(engine)`` (default: ``record``) for each engine ``makers`` build, one at a time: each engine is freed
    before the next is built, so engines of one shape share one pooled State and the kernels compiled for it."""
    out = []
    for make in makers:
        sim = make()
        out.append((run or record)(sim))
        # Scrub what the kernels write (forces, energy checks) before the State goes to the next engine: a kernel
        # that failed to write them would otherwise show the previous engine's values, and compare equal.
        sim.st.force.fill(np.nan)
        sim.st.set_energy(np.full((sim.B, 4), np.nan))
        del sim
        gc.collect()  # the engine's State goes back to the pool (weakref.finalize) before the next engine
    return out


_CUTOFF_AND_B = Model(k1=2e-2, k2=1e-3, k_EE=0.0, b=(1, 2, 1), cutoff=2.5)
# (scheme, model) by name: the paper's, no dashpot, contact only, a binding cutoff with per-type b
CASES = {
    "paper-gear5": ("gear5", Model()),
    "paper-verlet": ("verlet", Model()),
    "no-dashpot-gear5": ("gear5", Model(k_v=0.0)),
    "contact-only-verlet": ("verlet", Model(k1=0.0, k2=0.0)),
    "cutoff-and-b-gear5": ("gear5", _CUTOFF_AND_B),
    "cutoff-and-b-verlet": ("verlet", _CUTOFF_AND_B),
}

# the cases every step kernel's bit-identity test runs
EVERY = ("paper-gear5", "paper-verlet", "no-dashpot-gear5", "contact-only-verlet", "cutoff-and-b-gear5")


def cases(*names: str) -> list:
    """pytest parameters for ``"scheme, model"``: the named ``CASES``, their names as ids."""
    return [pytest.param(*CASES[n], id=n) for n in names]
