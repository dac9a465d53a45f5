"""Grains engines of one shape made one after another share their fields (``engine.state.pooled``), and so the
kernels compiled for them: what a run computes, and what it reports about its memory, does not depend on which
engine held the fields before."""

import gc

import numpy as np
from test_large import block_types, strip_like

from taigran.engine import Fire, GrainsEngine
from taigran.lattice import Lattice
from taigran.model import Model, contact_time

LAT = Lattice(8, 5)  # 36 grains, 6 in each end column


def _specs(strain, seed):
    rng = np.random.default_rng(seed)
    return [strip_like(LAT, block_types(LAT, 0.3, rng), s, rng) for s in (strain, strain + 2e-4)]


def _run(specs, cutoff=2.5):
    """MD steps (the half sweep, list rebuilds), then FIRE on the grains layout: every pooled field in use."""
    sim = GrainsEngine(specs, dt=2e-3, cutoff=cutoff, skin=0.02, unroll=2)
    sim.advance(400)
    Fire(sim, dt_start=1e-2, dt_max=contact_time(Model()) / 10).run(max_iter=300, force_tol=1e-12)
    d = sim.diagnostics()
    numbers = [sim.derivatives(), sim.forces(), d.kinetic, d.potential, d.residual, d.f_left, d.f_right]
    held = (sim.st, sim.px, sim.acc, sim.nl.ref, sim.nl.nbr)
    return numbers, sim.nbytes(), sim.rebuilds, held


def test_a_grains_engine_on_pooled_fields_computes_what_one_on_fresh_fields_computes():
    first, first_bytes, first_rebuilds, first_held = _run(_specs(-3e-4, 1))
    gc.collect()
    # A hotter batch of the same shape in between, with a longer cutoff: a longer neighbour array, other values in
    # every field.
    _, dense_bytes, _, dense_held = _run(_specs(-0.05, 2), cutoff=5.0)
    assert all(a is b for a, b in zip(dense_held[:4], first_held[:4], strict=True)), "the fields were not reused"
    assert dense_bytes["cells.nbr"] > first_bytes["cells.nbr"]
    gc.collect()
    again, again_bytes, again_rebuilds, again_held = _run(_specs(-3e-4, 1))
    assert again_held[0] is first_held[0] and again_held[1] is first_held[1]
    assert again_held[4] is dense_held[4], "the longer neighbour array stays with the pooled list"
    assert first_rebuilds > 0 and again_rebuilds == first_rebuilds
    for a, b in zip(first, again, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    # the memory a run reports is what a list made fresh allocates, not what the pool happens to hold
    assert again_bytes == first_bytes


def _instances(kernels) -> int:
    return sum(len(k._primal.compiled_kernels) for k in kernels)


def test_reading_and_restoring_an_engine_and_its_fire_compile_no_per_field_transfer_kernel():
    """Every transfer between NumPy and a State (load, checkpoint, restore, positions, forces, diagnostics) goes
    through State._put and State._get: a new shape compiles those two, not a to_numpy / from_numpy per field."""
    from taichi import _kernels

    from taigran.engine import Simulation
    from taigran.engine.state import State

    per_field = [_kernels.tensor_to_ext_arr, _kernels.matrix_to_ext_arr, _kernels.ext_arr_to_tensor,
                 _kernels.ext_arr_to_matrix]  # fmt: skip
    fields_before, state_before = _instances(per_field), _instances([State._put, State._get])
    lat = Lattice(4, 3)  # 11 grains, in batches of 3: a shape no other test makes
    rng = np.random.default_rng(5)
    specs = [strip_like(lat, block_types(lat, 0.3, rng), s, rng) for s in (-1e-4, 0.0, 1e-4)]
    sim = Simulation(specs, kernel="registers")
    start = sim.checkpoint()
    sim.advance(50)
    moved = (sim.positions(), sim.velocities(), sim.derivatives(), sim.forces(), sim.diagnostics().kinetic)
    sim.restore(start)
    sim.advance(50)
    again = (sim.positions(), sim.velocities(), sim.derivatives(), sim.forces(), sim.diagnostics().kinetic)
    for a, b in zip(moved, again, strict=True):
        assert np.array_equal(a, b)
    assert {k: v.dtype for k, v in start.items()} == {
        "r": np.float64, "steps": np.int64, "status": np.int32, "settle_step": np.int64, "fail_step": np.int64,
        "fail_grain": np.int32, "fail_reason": np.int32, "max_steps": np.int64, "e_min": np.float64,
        "e_fail": np.float64,
    }  # fmt: skip
    # FIRE's own state goes the same way: its checkpoint continues to the same bits
    fire = Fire(sim, dt_start=1e-2, dt_max=contact_time(Model()) / 10, force_tol=1e-30)
    fire.advance(30)
    saved = fire.checkpoint()
    fire.advance(30)
    after = (sim.positions(), fire.iterations)
    fire.restore(saved)
    fire.advance(30)
    assert np.array_equal(sim.positions(), after[0]) and np.array_equal(fire.iterations, after[1])
    assert {k: v.dtype for k, v in saved.items() if k.startswith("fire_")} == {
        "fire_v": np.float64, "fire_fdt": np.float64, "fire_alpha": np.float64, "fire_n_pos": np.int32,
        "fire_iters": np.int64, "fire_done": np.int32,
    }  # fmt: skip
    assert _instances(per_field) == fields_before, "a per-field transfer kernel compiled"
    assert _instances([State._put, State._get]) - state_before <= 2  # none where a pooled State of this shape ran
