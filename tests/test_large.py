"""The large-N engine against the small one, and on its own: trajectories, settling, divergence, FIRE.

With every pair inside the cutoff GrainsEngine does Simulation's arithmetic in the same
order, so the two engines step the same numbers (asserted to 1e-10 and, as designed, bit for
bit). A hexagonal block of ~10^3 grains, strained and settled, has F_left = -F_right.
"""

import hashlib
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from taigran.engine import (
    CAPPED,
    DIVERGED,
    HOLD_X,
    LARGE_N_THRESHOLD,
    LEFT_END,
    NOT_END,
    OVERLAP,
    RIGHT_END,
    RUNNING,
    Fire,
    GrainsEngine,
    LargeFire,
    SettleCriteria,
    Simulation,
    SystemSpec,
    use_large,
)
from taigran.engine.state import State
from taigran.errors import InputError, SimulationDiverged
from taigran.lattice import Lattice
from taigran.model import A, E, I, Model, contact_time
from taigran.physics.truncation import truncation_report, validate_cutoff
from taigran.protocols import strained_positions

ROOT = Path(__file__).resolve().parent.parent


def strip_like(lattice, types, strain, rng=None, model=None):
    ends = lattice.left | lattice.right
    x = strained_positions(lattice, strain, "affine")
    v = None
    if rng is not None:
        x = x + rng.normal(0, 2e-3, x.shape) * ~ends[:, None]
        v = rng.normal(0, 2e-2, x.shape)
    return SystemSpec(
        x, types, model or Model(), velocities=v, hold=np.where(ends, HOLD_X, 0),
        end=np.where(lattice.left, LEFT_END, np.where(lattice.right, RIGHT_END, NOT_END)),
    )  # fmt: skip


def block_types(lattice, c, rng):
    types = np.full(lattice.n, A, np.int32)
    types[lattice.left | lattice.right] = E
    types[rng.choice(lattice.interior, size=int(c * lattice.interior.size), replace=False)] = I
    return types


def shifted_binding(x, types, model, rc):
    """Sum over binding pairs within rc of k b b / rc: the reported potential's shift."""
    bb = np.asarray(model.b, dtype=float)
    kbb = (model.k_table() * np.outer(bb, bb))[types[:, None], types[None, :]]
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    iu = np.triu_indices(len(x), 1)
    keep = (kbb[iu] != 0) & (d[iu] < rc)
    return float((kbb[iu][keep] / rc).sum())


# ------------------------------------------------------- against the small engine
def _strips36(rng=None):
    rng = rng or np.random.default_rng(1)
    lat = Lattice(8, 5)  # 36 grains, 6 in each end column
    return [strip_like(lat, block_types(lat, 0.3, rng), s, rng) for s in (-3e-4, 1e-4)]


CUTOFFS = [50.0, math.inf]  # 50 D exceeds the system; inf keeps every pair by definition
# Two steps a launch (the default is 4): half the step kernel to compile, the same bits (the unroll test below).
UNROLL = 2


def _check_trajectories(specs, small, large):
    assert np.array_equal(small.derivatives(), large.derivatives())  # the same Gear start-up
    small.advance(1000)
    large.advance(1000)
    a, b = small.derivatives(), large.derivatives()
    scale = np.abs(a).max(axis=(1, 2, 3), keepdims=True)
    assert np.all(np.abs(a - b) <= 1e-10 * scale)
    assert np.array_equal(a, b), "same arithmetic in the same order: expected the same bits"
    ds, dl = small.diagnostics(), large.diagnostics()
    for name in ("kinetic", "residual", "f_left", "f_right", "max_overlap"):
        np.testing.assert_allclose(getattr(dl, name), getattr(ds, name), rtol=1e-12, atol=1e-15)
    x = large.positions()
    shift = [shifted_binding(x[k], specs[k].types, specs[k].model, CUTOFFS[k]) for k in range(2)]
    assert shift[0] > 0 and shift[1] == 0
    np.testing.assert_allclose(dl.potential, ds.potential + shift, rtol=1e-12)
    assert dl.status == ds.status == ["running", "running"]
    np.testing.assert_array_equal(dl.steps, [1000, 1000])


# First in the file: its engines are gone before the fixture below builds a small engine of the same shape,
# which then reuses their State (engine.state.acquire_state) and its kernels.
def test_verlet_trajectories_match_small_engine_with_every_pair_inside_the_cutoff():
    specs = _strips36()
    small = Simulation(specs, scheme="verlet")
    _check_trajectories(specs, small, GrainsEngine(specs, scheme="verlet", cutoff=CUTOFFS, unroll=UNROLL))


# ---------------------------------------------- rebuilds, skins, unroll, checkpoints
# Before the fixture below (which then holds this shape's fields): its engines, one after another, reuse the fields
# the test above left and its kernels but the step's (the second engine's step is then the fixture's).
def test_rebuild_schedule_does_not_change_the_trajectory():
    """Two gases of 36 grains moving ~1 D per 1000 steps: skins of 0.1 and 1.0 D rebuild at different times,
    unroll 1 and 2 launch differently, and the trajectory is the same bits (forces do not depend on the list)."""
    rng = np.random.default_rng(9)
    n = 36
    grid = np.stack(np.meshgrid(np.arange(6), np.arange(6)), axis=-1).reshape(-1, 2) * 3.0
    specs = [SystemSpec(grid + rng.uniform(-0.7, 0.7, (n, 2)),  # no initial overlaps
                        rng.choice([A, E, I], n).astype(np.int32), Model(k1=0.05),
                        velocities=rng.normal(0, 1.0, (n, 2))) for _ in range(2)]  # fmt: skip
    # the wider skin first: its longer list's arrays, pooled, then hold the other's
    out = []
    for skin, unroll in ((1.0, UNROLL), (0.1, 1)):
        sim = GrainsEngine(specs, cutoff=3.0, skin=skin, unroll=unroll)
        if skin == 0.1:  # stopped at 500 steps and checkpointed, on to 1500, then back to 500 and on again
            sim.advance(500)
            saved = sim.checkpoint()
            sim.advance(1000)
        else:
            sim.advance(1500)
        out.append((sim.rebuilds, sim.derivatives()))
        assert np.array_equal(sim.forces(), sim.forces_all_pairs())
        if skin == 0.1:
            sim.restore(saved)
            sim.advance(1000)
            assert np.array_equal(sim.derivatives(), out[1][1])
        del sim  # its fields go back to the pool: the next engine of this shape runs the kernels compiled for them
    (rb, b), (ra, a) = out
    assert ra > 2 * rb and rb >= 1, (ra, rb)
    assert np.array_equal(a, b)


def test_unequal_grains_are_listed_to_their_own_contact_distance_and_step_the_small_engines_bits():
    """Each grain's own diameter and mass (SystemSpec.diameters, .masses). A strip of diameters 0.95 to 1.05 D, and
    two grains of 1.5 D 1.4 apart in a system whose binding is cut at 1 D: the list reaches past the cutoff to their
    contact (k_r x 0.1 apart), and both systems step the bits of the small engine, which sums every pair."""
    rng = np.random.default_rng(3)
    strip, gas = _strips36(rng)[0], _strips36(rng)[1]
    strip.diameters = rng.uniform(0.95, 1.05, strip.n)
    strip.masses = strip.diameters**2
    gas.positions = np.stack(np.meshgrid(np.arange(6), np.arange(6)), axis=-1).reshape(-1, 2) * 3.0
    gas.positions[1] = gas.positions[0] + [1.4, 0.0]
    gas.velocities, gas.hold, gas.end = None, None, None
    gas.model, gas.diameters = Model(k1=0.0, k2=0.0), np.where(np.arange(gas.n) < 2, 1.5, 1.0)
    large = GrainsEngine([strip, gas], cutoff=[50.0, 1.0], unroll=UNROLL)
    f = large.forces()
    assert np.array_equal(f, large.forces_all_pairs())
    np.testing.assert_allclose(f[1, :2], [[-50.0 * 0.1, 0.0], [50.0 * 0.1, 0.0]], rtol=1e-12)
    large.advance(500)
    got = large.derivatives()
    del large
    small = Simulation([strip, gas])
    small.advance(500)
    assert np.array_equal(small.derivatives(), got)
    assert small.diagnostics().status == ["running", "running"]


@pytest.fixture(scope="module")
def engines():
    """The small engine and the large one (Gear-5, every pair inside the cutoff) on two 36-grain strips, and their
    start (``checkpoint``): the tests below each restore it, so one large engine (seconds of kernels) serves all."""
    rng = np.random.default_rng(1)
    lat = Lattice(8, 5)
    # at rest, on the compressed branch: they settle and FIRE finds their minima; dt = 5e-3 (1e-3 is the default) for
    # fewer steps to settle
    specs = [strip_like(lat, block_types(lat, 0.3, rng), s) for s in (-5e-4, -4e-4)]
    small, large = Simulation(specs, dt=5e-3), GrainsEngine(specs, dt=5e-3, cutoff=CUTOFFS, unroll=UNROLL)
    return specs, small, large, small.checkpoint(), large.checkpoint()


def _restored(engines):
    specs, small, large, c_small, c_large = engines
    small.restore(c_small)
    large.restore(c_large)
    return specs, small, large


def test_trajectories_match_small_engine_with_every_pair_inside_the_cutoff(engines):
    _check_trajectories(*_restored(engines))


def test_md_settling_stops_where_the_small_engine_stops(engines):
    specs, *sims = _restored(engines)
    crit = SettleCriteria(force_tol=1e-4, kinetic_tol=1e-8, check_every=100)
    out = []
    for sim in sims:
        sim.set_step_cap(200_000)
        while sim.running.any():
            sim.advance(20_000, crit)
        out.append(sim.diagnostics())
    small, large = out
    assert small.status == large.status == ["settled", "settled"]
    assert small.settle_time[0] != small.settle_time[1], small.settle_time
    np.testing.assert_array_equal(large.settle_time, small.settle_time)
    np.testing.assert_allclose(large.f_left, small.f_left, rtol=1e-9)


def test_fire_matches_small_engine_fire(engines):
    specs, small, large = _restored(engines)
    dt, tc = 1e-3, contact_time(Model())
    Fire(small, dt_start=10 * dt, dt_max=tc / 10).run(max_iter=50_000, force_tol=1e-11)
    fire = LargeFire(large, dt_start=10 * dt, dt_max=tc / 10)
    fire.run(max_iter=50_000, force_tol=1e-11)
    assert fire.converged.all() and np.all(fire.iterations < 50_000)
    ds, dl = small.diagnostics(), large.diagnostics()
    assert np.all(dl.residual < 1e-10)
    np.testing.assert_allclose(dl.f_left, ds.f_left, rtol=0, atol=1e-9)
    np.testing.assert_allclose(dl.f_right, ds.f_right, rtol=0, atol=1e-9)


# --------------------------------------------------------------- a block of 10^3
@pytest.fixture(scope="module")
def block():
    rng = np.random.default_rng(3)
    lat = Lattice(40, 26)  # 1020 grains
    types = block_types(lat, 0.2, rng)
    specs = [strip_like(lat, types, s) for s in (-3e-4, -1e-4)]
    sim = GrainsEngine(specs, cutoff=2.5)
    fire = LargeFire(sim, dt_start=1e-2, dt_max=contact_time(Model()) / 10)
    fire.run(max_iter=20_000, force_tol=1e-9)
    return lat, sim, fire


def test_strained_block_settles_with_balanced_end_forces(block):
    lat, sim, fire = block
    assert lat.n == 1020 and fire.converged.all()
    d = sim.diagnostics()
    assert np.all(d.residual < 1e-9)
    n_free = int((~(lat.left | lat.right)).sum())
    # Newton's third law with a symmetric cut: the forces on all grains sum to zero, so what the
    # end columns feel differs from equal-and-opposite only by the residual on the free grains
    imbalance = np.abs(d.f_left + d.f_right)
    assert np.all(imbalance <= n_free * d.residual + 1e-12)
    assert np.all(imbalance <= 1e-5 * np.abs(d.f_left))
    assert np.all(np.abs(d.f_left) > 1e-2)
    F = (d.f_left - d.f_right) / 2
    assert F[1] > F[0]  # the less compressed block pulls its ends harder: tension grows with L
    # MD from the minimum: the settle detection sees it settled at its first check
    sim.set_step_cap(10_000)
    sim.advance(1000, SettleCriteria())
    d2 = sim.diagnostics()
    assert d2.status == ["settled", "settled"]
    np.testing.assert_allclose(d2.settle_time, 100 * sim.dts)
    np.testing.assert_allclose(d2.f_left, d.f_left, rtol=1e-6)


def _field_bytes(field) -> int:
    import taichi as ti

    size = {ti.f64: 8, ti.i64: 8, ti.f32: 4, ti.i32: 4}[field.dtype]
    return int(np.prod(field.shape)) * getattr(field, "n", 1) * size


def test_block_memory_per_grain(block):
    lat, sim, fire = block
    per_grain = sim.bytes_per_grain
    assert 200 < per_grain < 600
    assert per_grain * 10**6 < 2**30  # a 10^6-grain block: under 1 GiB of fields
    assert sum(sim.nbytes().values()) == pytest.approx(per_grain * sim.B * sim.N)
    held = sim.nbytes()
    for name in ("r", "force", "gtype", "mass", "diam", "free", "end"):  # the figures are the fields' own sizes
        assert held[name] == _field_bytes(getattr(sim.st, name)), name
    for name in ("px", "pv", "acc", "qx", "qv"):
        assert held[name] == _field_bytes(getattr(sim, name)), name
    parts = sim.memory_per_grain()
    assert sum(parts.values()) == pytest.approx(per_grain)
    assert parts["state"] >= State.ORDER * 2 * 8  # the six derivatives at least
    assert parts["neighbour_list"] > 4 * sim.n_pairs / (sim.B * sim.N)  # an int32 an entry, with its slack
    assert 0 < parts["cell_list"] < parts["neighbour_list"]
    assert 5 * 2 * 8 <= parts["step"] < 5 * 2 * 8 + 1  # px, pv, acc, qx, qv; the blocks' partial sums
    assert 20 < sim.n_pairs / (sim.B * sim.N) < 40  # about pi (2.5 + 0.3)^2 x 2/sqrt(3) neighbours
    i, j = sim.pairs(1)
    ref = sim.nl.ref.to_numpy()[1]  # the positions the list was built at
    d = np.linalg.norm(ref[:, None] - ref[None], axis=-1)
    want_i, want_j = np.nonzero(np.triu(d < 2.8, k=1))
    assert np.array_equal(i, want_i) and np.array_equal(j, want_j)


def test_block_cell_forces_equal_all_pairs_with_the_cutoff(block):
    lat, sim, fire = block
    f = sim.forces()
    assert np.array_equal(f, sim.forces_all_pairs())
    # the cut matters at a surface: without it the end columns feel a different force
    assert np.abs(sim.forces_all_pairs(cutoff_scale=100.0) - f).max() > 1e-3


# ------------------------------------------------------ cutoff, divergence, caps
def test_divergence_in_a_batch_leaves_the_half_sweep_on_the_gathers_bits():
    """One system diverges (non-finite), one overlaps too far, two run on: the half sweep carries the
    stopped systems' staged state over and steps the others exactly as the gather does."""
    soft = Model(k_r=0.5, k_v=0.05)
    rng = np.random.default_rng(4)
    lat = Lattice(8, 5)
    base = strip_like(lat, block_types(lat, 0.3, rng), -2e-4, rng)
    specs = [
        base,
        SystemSpec(base.positions * 0.99, base.types, soft, velocities=base.velocities * 30),  # overlaps
        SystemSpec(base.positions, base.types, Model(), velocities=base.velocities * 1e3),  # runs away
        strip_like(lat, block_types(lat, 0.3, rng), 1e-4, rng),
    ]
    # the last one's right half spread out: fewer neighbours there, so its two ranges split by list entries
    # are not its two halves of grains
    x = specs[3].positions.copy()
    mid = np.median(x[:, 0])
    x[:, 0] += 1.5 * np.maximum(x[:, 0] - mid, 0.0)
    specs[3] = SystemSpec(x, specs[3].types, specs[3].model, velocities=specs[3].velocities)
    dts = [1e-3, 1e-3, 0.5, 1e-3]
    out = []
    for loop in ("gather", "half"):  # the half sweep with the choices of the test below
        sim = GrainsEngine(specs, dt=dts, cutoff=2.5, dt_check="off", pair_loop=loop, ranges=2, unroll=UNROLL)
        bounds, start = sim.nl.bounds.to_numpy()[3, :3], sim.nl.start.to_numpy()[3 * sim.N : 4 * sim.N + 1]
        assert bounds[0] == 0 and bounds[1] < sim.N // 2 and bounds[2] == sim.N  # the dense half is cut
        assert abs(2 * (start[bounds[1]] - start[0]) - (start[-1] - start[0])) <= 2 * np.diff(start).max()
        sim.advance(401, raise_on_diverge=False)  # 401: the last launch is one step (odd: the second buffer)
        out.append((sim.st.status.to_numpy(), sim.st.steps.to_numpy(), sim.derivatives()))
        del sim  # its fields go back to the pool for the next engine of this shape
    (s0, n0, r0), (s1, n1, r1) = out
    assert s0[0] == s0[3] == RUNNING and DIVERGED in s0[1:3]
    np.testing.assert_array_equal(s1, s0)
    np.testing.assert_array_equal(n1, n0)
    np.testing.assert_array_equal(r1[:, [0, 3]], r0[:, [0, 3]])


def _padded(x, types, model, velocities=None, n=36):
    """A few grains and, to make up 36 (the shape of the divergence test above: its fields and kernels), grains at
    rest 5 D apart, far from them: beyond every cutoff, so they add exact zeros and never move."""
    far = np.stack([40.0 + 5.0 * np.arange(n - len(x)), np.full(n - len(x), 40.0)], axis=-1)
    v = None if velocities is None else np.vstack([velocities, np.zeros_like(far)])
    return SystemSpec(np.vstack([x, far]), np.concatenate([types, np.full(len(far), A)]).astype(np.int32), model,
                      velocities=v)  # fmt: skip


def test_cutoff_cuts_binding_and_divergence_is_per_system():
    soft = Model(k_r=0.5, k_v=0.05)
    pair = np.array([[0.0, 0.0], [2.4, 0.0]])
    specs = [
        _padded(pair, [A, A], Model()),  # binds: 2.4 < 2.5
        _padded(pair, [A, A], Model()),  # cut: 2.4 > 2.0
        _padded(
            np.array([[-0.75, 0.0], [0.75, 0.0]]), [A, A], Model(k1=0.0), velocities=np.array([[1.0, 0.0], [-1.0, 0.0]])
        ),
        _padded(np.array([[0.0, 0.0], [0.4, 0.0]]), [A, A], soft),  # overlap 0.6
    ]
    sim = GrainsEngine(specs, dt=[1e-3, 1e-3, 0.5, 1e-3], cutoff=[2.5, 2.0, 2.5, 2.5], dt_check="off", unroll=UNROLL)
    f = sim.forces()
    np.testing.assert_allclose(f[0, :2], [[1e-2 / 2.4**2, 0.0], [-1e-2 / 2.4**2, 0.0]], rtol=1e-14)
    assert np.all(f[0, 2:] == 0) and np.all(f[1] == 0)
    with pytest.raises(SimulationDiverged) as err:
        sim.advance(300)
    assert err.value.system == 2 and err.value.dt == 0.5
    status = sim.st.status.to_numpy()
    assert status.tolist() == [RUNNING, RUNNING, DIVERGED, DIVERGED]
    assert sim.st.fail_reason[3] == OVERLAP and sim.st.fail_step[3] == 100
    sim.advance(200, raise_on_diverge=False)  # the healthy systems go on, the diverged ones stay put
    np.testing.assert_array_equal(sim.st.steps.to_numpy(), [500, 500, int(sim.st.fail_step[2]), 100])
    sim.set_step_cap(600)
    sim.advance(1000, raise_on_diverge=False)
    assert sim.st.status.to_numpy().tolist() == [CAPPED, CAPPED, DIVERGED, DIVERGED]
    assert not sim.running.any()
    x = sim.positions()
    np.testing.assert_array_equal(x[[0, 1, 3], 2:], np.stack([s.positions[2:] for s in specs])[[0, 1, 3]])


def test_cutoff_and_options_are_validated():
    assert validate_cutoff(1) == 1.0 and validate_cutoff(math.inf) == math.inf
    for bad in (0.99, 0.0, -1.0, math.nan, True, "2.5", None):
        with pytest.raises(InputError, match="model.cutoff"):
            validate_cutoff(bad)
    spec = SystemSpec(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([A, A]), Model())
    with pytest.raises(InputError, match="model.cutoff"):
        GrainsEngine([spec])  # the model has no cutoff and none is given
    with pytest.raises(InputError, match="one per system"):
        GrainsEngine([spec], cutoff=[2.5, 2.5])
    with pytest.raises(InputError, match="skin"):
        GrainsEngine([spec], cutoff=2.5, skin=-0.1)
    with pytest.raises(InputError, match="unroll"):
        GrainsEngine([spec], cutoff=2.5, unroll=0)
    assert use_large(LARGE_N_THRESHOLD, 2.5) and not use_large(LARGE_N_THRESHOLD - 1, 2.5)
    assert not use_large(10**6, None)


def test_truncation_report_states_the_cut_tail():
    rep = truncation_report(Model(), 2.5, size=100.0)
    assert rep["tail_force_at_cutoff"] == pytest.approx(1e-2 / 2.5**2)
    assert rep["contact_force_typical"] == pytest.approx(1e-2)  # k_r x (k1 / k_r)
    assert rep["tail_over_contact"] == pytest.approx(1 / 2.5**2)
    assert rep["energy_shift_per_pair"] == pytest.approx(1e-2 / 2.5)
    rho = 2 / math.sqrt(3)
    assert rep["surface_pull_cut"] == pytest.approx(2e-2 * rho * math.log(40.0))
    assert 0 < rep["surface_cut_fraction"] < 1
    # b = 2 for E grains: E-E pairs bind 4 k1
    assert truncation_report(Model(b=(1, 2, 1)), 5.0)["kbb_max"] == pytest.approx(4e-2)
    assert truncation_report(Model(), math.inf)["tail_force_at_cutoff"] == 0.0


def test_same_bits_on_one_and_two_threads(tmp_path):
    """MD and FIRE on the grains layout, one thread against two (whose loops really run on both: tests/
    test_parallel_loops.py), and MD with friction and rolling resistance: on two threads the half sweep's two index
    ranges leave boundary grains that evaluate their contacts from both sides, the same bits."""
    script = (
        "import sys, hashlib, numpy as np, taigran\n"
        "taigran.backend.init(threads=int(sys.argv[1]))\n"
        "from taigran.engine import GrainsEngine, LargeFire\n"
        "from taigran.engine import SystemSpec\n"
        "from taigran.lattice import Lattice\n"
        "from taigran.model import Model\n"
        "lat = Lattice(24, 16)\n"
        "rng = np.random.default_rng(2)\n"
        "x = lat.positions * 0.999 + rng.normal(0, 2e-3, (lat.n, 2))\n"
        "sim = GrainsEngine([SystemSpec(x, np.zeros(lat.n, np.int32), Model())], cutoff=2.5, unroll=2)\n"
        "sim.advance(300)\n"
        "d = sim.diagnostics()\n"
        "h = hashlib.sha256(sim.derivatives().tobytes() + d.potential.tobytes() + d.kinetic.tobytes())\n"
        "fire = LargeFire(sim, dt_start=1e-2, dt_max=0.3)\n"
        "fire.run(max_iter=400, force_tol=1e-14)\n"
        "h.update(sim.derivatives().tobytes() + fire.iterations.tobytes())\n"
        "m = Model(tangential='linear_history', k_t=20.0, mu=0.3, rolling='sds', k_roll=5.0, mu_roll=0.05)\n"
        "v = rng.normal(0, 0.3, (lat.n, 2))\n"
        "rough = GrainsEngine([SystemSpec(x, np.zeros(lat.n, np.int32), m, velocities=v)], cutoff=2.5, unroll=2)\n"
        "rough.advance(300)\n"
        "c = rough.checkpoint()\n"
        "assert np.abs(c['rotation_slot_t']).max() > 0 and rough.rebuilds >= 1\n"
        "for k in ('r', 'rotation_theta', 'rotation_slot_j', 'rotation_slot_t', 'rotation_slot_r'):\n"
        "    h.update(np.ascontiguousarray(c[k]).tobytes())\n"
        "print(h.hexdigest())\n"
        "taigran.backend.shutdown()\n"
    )
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", script, str(t)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for t in (1, 2)
    ]
    out = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=300)
        assert p.returncode == 0, stderr
        out.append(stdout.strip().splitlines()[-1])
    assert out[0] == out[1] and len(out[0]) == 64
    assert hashlib.sha256(b"").hexdigest() != out[0]
