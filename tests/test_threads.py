"""The GPU layout for small systems (one thread per system and grain, engine.threads) gives the CPU
fields loop's bits, run here on the CPU arch; tests/test_vulkan.py runs it on lavapipe.

Every batch is 3 systems of 15 grains and the engines compared run one at a time (small_systems.apart), so they
share one State and the kernels compiled for it."""

import numpy as np
import pytest
from small_systems import apart, cases, diverging_cages, record
from small_systems import cluster as _cluster
from small_systems import strip as _strip

from taigran import backend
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
from taigran.engine.systems import SYS
from taigran.engine.threads import MAX_GRAINS as THREADS_MAX
from taigran.engine.threads import STEPS_PER_LAUNCH, ThreadsEngine
from taigran.errors import InputError
from taigran.model import Model

N = 15  # every batch here: 3 systems of 15 grains, one State for all the engines (small_systems.apart)


def _pair(specs, run, **kw):
    """The fields loop's and the threads layout's record (small_systems.record) after ``run(engine)``."""
    makers = [lambda: Simulation(specs, registers=False, **kw), lambda: ThreadsEngine(specs, **kw)]
    return apart(makers, lambda s: (run(s), record(s) | {"forces": s.forces()})[1])


def _same(fields, threads):
    assert fields["layout"] == "batched" and threads["layout"] == "threads"
    np.testing.assert_array_equal(fields["derivatives"], threads["derivatives"])
    np.testing.assert_array_equal(fields["forces"], threads["forces"])
    # steps, status, caps, settle and fail steps, grains, reasons; the energy checks' start, scale, lowest, failing
    np.testing.assert_array_equal(fields["sys"], threads["sys"])
    np.testing.assert_array_equal(fields["energy"], threads["energy"])


def _status(rec):
    return rec["sys"][:, SYS["status"]]


# One case per scheme (each a kernel of its own, unrolled STEPS_PER_LAUNCH times: seconds to compile), per-type b and a
# cutoff; the model's compile-time branches (no dashpot, no binding) share the pair law with the fields loop, whose
# bits the register loop matches in them (tests/test_small.py).
@pytest.mark.parametrize("scheme, model", cases("paper-gear5", "paper-verlet", "cutoff-and-b-gear5"))
def test_threads_layout_is_bit_identical_to_the_fields_loop(scheme, model):
    # Chunks that are no multiple of the steps per launch: the last launch of each runs part-empty.
    def run(s):
        for n in (701, 1, 798):
            s.advance(n)

    recs = _pair([_cluster(N, seed, model) for seed in range(3)], run, dt=2e-3, scheme=scheme)
    assert recs[1]["sys"][:, SYS["steps"]].tolist() == [1500] * 3
    _same(*recs)


def test_the_steps_per_launch_do_not_change_the_bits():
    # one step a launch against the default (STEPS_PER_LAUNCH), 401 steps: its last launch part-empty
    specs = [_cluster(N, seed, Model()) for seed in (4, 5, 6)]
    a, b = apart(
        [lambda k=k: ThreadsEngine(specs, dt=2e-3, steps_per_launch=k) for k in (1, STEPS_PER_LAUNCH)],
        lambda s: (s.advance(401), s.steps_per_launch, s.derivatives())[1:],
    )
    assert (a[0], b[0]) == (1, STEPS_PER_LAUNCH) and 401 % STEPS_PER_LAUNCH
    np.testing.assert_array_equal(a[1], b[1])
    with pytest.raises(InputError):
        ThreadsEngine(specs, steps_per_launch=0)


def test_settling_and_the_step_cap_come_at_the_fields_loops_steps():
    # Two strips settle at different steps; the third is capped at a step that is no multiple of the
    # check interval nor of the steps per launch (the check runs there too).
    specs = [_strip(-3e-4), _strip(-2e-4), _strip(-1e-4, [2])]

    def run(s):
        s.set_step_cap([40_000, 40_000, 5_003])
        for _ in range(4):
            s.advance(10_000, SettleCriteria(force_tol=1e-6, kinetic_tol=1e-12, check_every=50))

    recs = _pair(specs, run, dt=1e-2)
    np.testing.assert_array_equal(_status(recs[1]), [SETTLED, SETTLED, CAPPED])
    assert recs[1]["sys"][2, SYS["steps"]] == 5_003
    assert len(set(recs[1]["sys"][:2, SYS["settle_step"]])) == 2  # settled at different steps
    _same(*recs)


def test_divergence_is_caught_at_the_fields_loops_step_and_grain():
    # Overlap (a grain thrown at the ring), non-finite (a grain on top of a ring grain), one runs on.
    specs, dt = diverging_cages(n=N)
    crit = SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=1)
    recs = _pair(specs, lambda s: s.advance(300, crit, raise_on_diverge=False), dt=dt,
                 energy_guard=None, dt_check="off")  # fmt: skip
    np.testing.assert_array_equal(_status(recs[1]), [DIVERGED, DIVERGED, 0])
    np.testing.assert_array_equal(recs[1]["sys"][:2, SYS["fail_reason"]], [OVERLAP, NONFINITE])
    _same(*recs)


def test_a_restored_checkpoint_continues_bit_identically():
    specs = [_cluster(N, seed, Model()) for seed in (11, 12, 13)]
    saved = {}

    def first(a):
        a.advance(300)
        saved.update(a.checkpoint())
        a.advance(300)
        return a.derivatives()

    def restored(b):
        b.restore(saved)
        b.advance(300)
        return b.derivatives()

    end, again = apart([lambda: ThreadsEngine(specs, dt=2e-3)] * 2, lambda s: first(s) if not saved else restored(s))
    assert not np.array_equal(saved["r"], end)  # the continuation moved the grains
    np.testing.assert_array_equal(end, again)


def test_make_engine_gives_small_systems_the_threads_layout_on_a_gpu_arch_only(monkeypatch):
    specs = [_cluster(N, seed, Model()) for seed in range(3)]
    assert make_engine(specs, dt=1e-3).layout == "registers"  # the CPU: unchanged
    for arch in ("cuda", "vulkan"):
        monkeypatch.setattr(backend, "actual_arch", lambda a=arch: a)
        assert make_engine(specs, dt=1e-3).layout == "threads"
        # The event-aware step exists only in registers: it stays there.
        assert make_engine(specs, dt=1e-3, scheme="verlet", events=True).layout == "registers"


def test_systems_beyond_the_threads_layouts_size_keep_the_fields_loop(monkeypatch):
    big = [_cluster(THREADS_MAX + 1, 2, Model())]
    with pytest.raises(InputError):
        ThreadsEngine(big)
    monkeypatch.setattr(backend, "actual_arch", lambda: "cuda")
    # make_engine hands them to BatchedEngine, which runs systems of more than registers.MAX_GRAINS grains in the
    # fields loop (tests/test_small.py); not built here: a 1 x 256 shape's kernels of its own, seconds to compile
    built = []
    monkeypatch.setattr(select, "BatchedEngine", lambda specs, **kw: built.append((len(specs), specs[0].n)) or "fields")
    assert make_engine(big, dt=1e-3) == "fields"
    assert built == [(1, THREADS_MAX + 1)]
