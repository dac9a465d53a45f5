"""The GPU layout for small systems (one thread per system and grain, engine.threads) gives the CPU
fields loop's bits, run here on the CPU arch; tests/test_vulkan.py runs it on lavapipe."""

import numpy as np
import pytest
from small_systems import cage as _cage
from small_systems import cases
from small_systems import cluster as _cluster
from small_systems import strip as _strip

from taigran.engine import (
    CAPPED,
    DIVERGED,
    NONFINITE,
    OVERLAP,
    SETTLED,
    SettleCriteria,
    Simulation,
    make_engine,
    select,
)
from taigran.engine.threads import MAX_GRAINS as THREADS_MAX
from taigran.engine.threads import ThreadSimulation
from taigran.errors import InputError
from taigran.model import Model

FIELDS = ("steps", "status", "settle_step", "fail_step", "fail_grain", "fail_reason", "max_steps", "e_min", "e_fail")


def _pair(specs, **kw):
    """The fields loop and the threads layout on the same systems."""
    per = kw.pop("steps_per_launch", None)
    extra = {} if per is None else {"steps_per_launch": per}
    return Simulation(specs, registers=False, **kw), ThreadSimulation(specs, **kw, **extra)


def _same(fields, threads):
    assert fields.layout == "batched" and threads.layout == "threads"
    np.testing.assert_array_equal(fields.derivatives(), threads.derivatives())
    np.testing.assert_array_equal(fields.forces(), threads.forces())
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(fields.st, name).to_numpy(), getattr(threads.st, name).to_numpy(), name)


@pytest.mark.parametrize(
    "scheme, model", cases("paper-gear5", "paper-verlet", "no-dashpot-gear5", "cutoff-and-b-gear5")
)
def test_threads_layout_is_bit_identical_to_the_fields_loop(scheme, model):
    # Chunks that are no multiple of the steps per launch: the last launch of each runs part-empty.
    sims = _pair([_cluster(14, seed, model) for seed in range(3)], dt=2e-3, scheme=scheme)
    for s in sims:
        for n in (701, 1, 798):
            s.advance(n)
    assert sims[1].steps.tolist() == [1500] * 3
    _same(*sims)


def test_the_steps_per_launch_do_not_change_the_bits():
    specs = [_cluster(9, seed, Model()) for seed in (4, 5)]
    a, b = (ThreadSimulation(specs, dt=2e-3, steps_per_launch=k) for k in (1, 3))
    for s in (a, b):
        s.advance(400)
    np.testing.assert_array_equal(a.derivatives(), b.derivatives())
    with pytest.raises(InputError):
        ThreadSimulation(specs, steps_per_launch=0)


def test_settling_and_the_step_cap_come_at_the_fields_loops_steps():
    # Two strips settle at different steps; the third is capped at a step that is no multiple of the
    # check interval nor of the steps per launch (the check runs there too).
    specs = [_strip(-3e-4), _strip(-2e-4), _strip(-1e-4, [2])]
    sims = _pair(specs, dt=1e-2)
    for s in sims:
        s.set_step_cap([40_000, 40_000, 5_003])
        for _ in range(4):
            s.advance(10_000, SettleCriteria(force_tol=1e-6, kinetic_tol=1e-12, check_every=50))
    status = sims[1].st.status.to_numpy()
    np.testing.assert_array_equal(status, [SETTLED, SETTLED, CAPPED])
    assert sims[1].steps[2] == 5_003
    assert len(set(sims[1].st.settle_step.to_numpy()[:2])) == 2  # settled at different steps
    _same(*sims)


def test_divergence_is_caught_at_the_fields_loops_step_and_grain():
    # Overlap (a grain thrown at the ring), non-finite (a grain on top of a ring grain), one runs on.
    specs = [_cage(0.0, 0.0, speed=8.0), _cage(0.97, 0.0), _cage(0.02, 0.01)]
    sims = _pair(specs, dt=[0.1, 0.1, 1e-3], energy_guard=None, dt_check="off")
    for s in sims:
        s.advance(300, SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=1), raise_on_diverge=False)
    np.testing.assert_array_equal(sims[1].st.status.to_numpy(), [DIVERGED, DIVERGED, 0])
    np.testing.assert_array_equal(sims[1].st.fail_reason.to_numpy()[:2], [OVERLAP, NONFINITE])
    _same(*sims)


def test_a_restored_checkpoint_continues_bit_identically():
    specs = [_cluster(6, 11, Model())]
    a = ThreadSimulation(specs, dt=2e-3)
    a.advance(300)
    saved = a.checkpoint()
    a.advance(300)
    b = ThreadSimulation(specs, dt=2e-3)
    b.restore(saved)
    b.advance(300)
    np.testing.assert_array_equal(a.derivatives(), b.derivatives())


def test_make_engine_gives_small_systems_the_threads_layout_on_a_gpu_arch_only(monkeypatch):
    specs = [_cluster(5, 1, Model())]
    assert make_engine(specs, dt=1e-3).layout == "registers"  # the CPU: unchanged
    for arch in ("cuda", "vulkan"):
        monkeypatch.setattr(select.backend, "actual_arch", lambda a=arch: a)
        assert make_engine(specs, dt=1e-3).layout == "threads"
        # The event-aware step exists only in registers: it stays there.
        assert make_engine(specs, dt=1e-3, scheme="verlet", events=True).layout == "registers"


def test_systems_beyond_the_threads_layouts_size_keep_the_fields_loop(monkeypatch):
    big = [_cluster(THREADS_MAX + 1, 2, Model())]
    with pytest.raises(InputError):
        ThreadSimulation(big)
    monkeypatch.setattr(select.backend, "actual_arch", lambda: "cuda")
    assert make_engine(big, dt=1e-3).layout == "batched"
