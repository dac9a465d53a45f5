"""Small systems the layout and kernel tests share: random clusters, the paper's strip, a caged grain."""

import numpy as np

from taigran.engine import CLAMP, HOLD_X, LEFT_END, NOT_END, RIGHT_END, SystemSpec
from taigran.lattice import Lattice
from taigran.model import A, E, I, Model


def cluster(n, seed, model, spread=None, speed=0.05):
    """n grains at random, none closer than 0.92 D, random types, holds and velocities (std ``speed``)."""
    rng = np.random.default_rng(seed)
    spread = spread or 0.8 * np.sqrt(n)
    pts = []
    while len(pts) < n:
        p = rng.uniform(-spread, spread, 2)
        if all(np.linalg.norm(p - q) > 0.92 for q in pts):
            pts.append(p)
    types = rng.integers(0, 3, n).astype(np.int32)
    hold = rng.choice([0, 0, 0, HOLD_X, CLAMP], n).astype(np.int32)
    return SystemSpec(np.array(pts), types, model, velocities=rng.normal(0, speed, (n, 2)), hold=hold)


def strip(strain, config_types=None, model=None):
    """The paper's 15-grain strip at ``strain``, its ends held in x; interstitials at ``config_types``."""
    lat = Lattice(6, 3)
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


def cage(x, y, speed=0.0):
    """A free grain at (x, y) inside a ring of six clamped ones."""
    ring = [[0.97 * np.cos(a), 0.97 * np.sin(a)] for a in np.arange(6) * np.pi / 3]
    pts = np.array([[x, y], *ring])
    vel = np.zeros((7, 2))
    vel[0, 0] = speed
    hold = np.array([0] + [CLAMP] * 6, np.int32)
    return SystemSpec(pts, np.full(7, A, np.int32), Model(), velocities=vel, hold=hold)
