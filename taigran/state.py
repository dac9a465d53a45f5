"""Taichi fields of a batch: B independent systems of N grains each."""

from __future__ import annotations

import taichi as ti

from . import backend

# Per-grain constraints.
FREE, HOLD_X, CLAMP = 0, 1, 2
# Which end column a grain belongs to.
NOT_END, LEFT_END, RIGHT_END = 0, 1, 2
# Per-system run status.
RUNNING, SETTLED, CAPPED, DIVERGED = 0, 1, 2, 3
STATUS_NAMES = ("running", "settled", "capped", "diverged")
# Why a system diverged.
NONFINITE, OVERLAP, ENERGY = 1, 2, 3


@ti.data_oriented
class State:
    """Everything a kernel needs about a batch, in fields of shape (B, N) or (B,).

    ``r[n, b, i]`` is the n-th scaled derivative dt^n / n! d^n r / dt^n of grain i
    of system b (Gear uses n = 0..5; Verlet n = 0..2).
    """

    ORDER = 6

    def __init__(self, n_systems: int, n_grains: int):
        real = backend.real()
        self.real = real
        self.B = n_systems
        self.N = n_grains
        B, N = n_systems, n_grains
        self.r = ti.Vector.field(2, real, shape=(self.ORDER, B, N))
        self.force = ti.Vector.field(2, real, shape=(B, N))
        self.gtype = ti.field(ti.i32, shape=(B, N))
        self.mass = ti.field(real, shape=(B, N))
        self.diam = ti.field(real, shape=(B, N))
        self.free = ti.Vector.field(2, real, shape=(B, N))  # 1 where a coordinate may move
        self.end = ti.field(ti.i32, shape=(B, N))
        self.kbb = ti.field(real, shape=(B, 3, 3))  # k_ij b_i b_j by type pair
        self.rc = ti.field(real, shape=B)  # binding cutoff distance (inf: every pair)
        self.k_r = ti.field(real, shape=B)
        self.k_v = ti.field(real, shape=B)
        self.dt = ti.field(real, shape=B)
        self.c0 = ti.field(real, shape=B)  # Gear's c_0: 3/16 with a dashpot, 3/20 without
        self.max_steps = ti.field(ti.i64, shape=B)
        self.steps = ti.field(ti.i64, shape=B)
        self.status = ti.field(ti.i32, shape=B)
        self.settle_step = ti.field(ti.i64, shape=B)
        self.fail_step = ti.field(ti.i64, shape=B)
        self.fail_grain = ti.field(ti.i32, shape=B)
        self.fail_reason = ti.field(ti.i32, shape=B)
        # Diagnostics, filled between chunks.
        self.kinetic = ti.field(real, shape=B)
        self.potential = ti.field(real, shape=B)
        self.residual = ti.field(real, shape=B)
        self.f_left = ti.field(real, shape=B)
        self.f_right = ti.field(real, shape=B)
        self.max_overlap = ti.field(real, shape=B)
