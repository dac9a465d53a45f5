"""The pairs-in-lanes step kernel (``Simulation(kernel="pairs")``) agrees bit for bit with the register loop on
both kinds of system (a lattice in its order, and clusters, whose contact candidates spread over whole rows).

The engines compared run one at a time (small_systems.apart) on batches of one shape, 3 systems of 20 grains (the
register layout's largest: row buffers longer than the padding), so they share one State and its kernels; the
size 8 has a test (and a shape) of its own."""

import numpy as np
import pytest
from small_systems import CASES, apart, cases, diverging_cages, record
from small_systems import cluster as _cluster
from small_systems import strip as _strip

from taigran.engine import (
    DIVERGED,
    NONFINITE,
    OVERLAP,
    SETTLED,
    SettleCriteria,
    Simulation,
)
from taigran.engine import pairs as pairs_kernel
from taigran.engine.systems import SYS
from taigran.errors import InputError
from taigran.model import Model

N = 20  # the batches here: 3 systems of 20 grains, the register layout's largest (and the size 8 of its own test)


def _both(specs, run, **kw):
    """The register loop's and the pairs kernel's record (small_systems.record) after ``run(engine)``, one at a time."""
    makers = [lambda k=k: Simulation(specs, kernel=k, **kw) for k in ("registers", "pairs")]
    return apart(makers, lambda s: (run(s), record(s))[1])


def _same(recs):
    ref, fast = recs
    assert ref["kernel"] == "registers" and fast["kernel"] == "pairs"
    np.testing.assert_array_equal(ref["derivatives"], fast["derivatives"])
    np.testing.assert_array_equal(ref["force"], fast["force"])
    np.testing.assert_array_equal(ref["sys"], fast["sys"])  # steps, status, settle and fail step, grain, reason


def _two_launches(s):
    s.advance(700)
    s.advance(800)


def _status(rec):
    return rec["sys"][:, SYS["status"]]


# Each compile-time branch of the step (scheme, binding, dashpot) on random clusters; Verlet with the paper's model
# below (grains flying through contacts), Gear-5 with it here and in settling and divergence.
@pytest.mark.parametrize(
    "scheme, model", cases("paper-gear5", "no-dashpot-gear5", "contact-only-verlet", "cutoff-and-b-gear5")
)
def test_pairs_kernel_is_bit_identical_on_small_batches(scheme, model):
    # three systems with held coordinates, advanced in two launches (the candidate chunks are counted again at
    # each launch's start)
    recs = _both([_cluster(N, seed, model) for seed in range(3)], _two_launches, dt=2e-3, scheme=scheme)
    _same(recs)


def test_unequal_grains_keep_the_bits():
    """Each grain's own diameter and mass (SystemSpec.diameters, .masses), in the paper's model."""
    scheme, model = CASES["paper-gear5"]
    recs = _both([_cluster(N, seed, model, unequal=True) for seed in range(3)], _two_launches, dt=2e-3, scheme=scheme)
    assert (_status(recs[1]) == 0).all()
    _same(recs)


def test_a_small_size(monkeypatch):
    # N = 8: rows shorter than a chunk of lanes, fewer partners than one aligned reaction chunk (the register
    # layout's largest systems, N = 20, are every other test's).
    n = 8
    specs = [_cluster(n, 11 + n, Model()), _cluster(n, 12 + n, Model())]
    makers = [lambda k=k: Simulation(specs, kernel=k, dt=2e-3) for k in ("registers", "pairs")]
    _same(apart(makers, lambda s: (s.advance(1200), record(s))[1]))


@pytest.mark.parametrize("scheme", ["gear5", "verlet"])
def test_pairs_kernel_on_strips(scheme):
    specs = [_strip(-3e-4, [0, 3], columns=8), _strip(2e-4, columns=8), _strip(-1e-4, columns=8)]
    recs = _both(specs, lambda s: s.advance(3000), dt=1e-3, scheme=scheme)
    _same(recs)
    assert np.all(_status(recs[1]) == 0)


def test_grains_flying_through_many_contacts_keep_the_bits():
    # Fast grains in a loose cluster: contacts open and close all the time and every grain travels
    # many skins, so the candidate list is rebuilt inside the launch again and again.
    specs = [_cluster(N, seed, Model(), spread=3.9, speed=0.6) for seed in (5, 6, 7)]
    start = np.stack([s.positions for s in specs])
    recs = _both(specs, lambda s: s.advance(3000), dt=2e-3, scheme="verlet", energy_guard=None, dt_check="off")
    _same(recs)
    moved = np.linalg.norm(recs[1]["derivatives"][0] - start, axis=-1).max()
    assert moved > 20 * pairs_kernel.SKIN, moved


def test_settling_is_detected_at_the_same_step():
    def run(s):
        s.set_step_cap(40_000)
        for _ in range(4):
            s.advance(10_000, SettleCriteria(force_tol=1e-6, kinetic_tol=1e-12, check_every=50))

    recs = _both([_strip(-3e-4, columns=8), _strip(-2e-4, columns=8), _strip(-2.5e-4, columns=8)], run, dt=1e-2)
    assert np.all(_status(recs[1]) == SETTLED)
    _same(recs)


def test_divergence_is_caught_at_the_same_step_and_grain():
    # A runaway overlap, a non-finite position (no contact normal: the vector probe must fire) and a
    # system that runs on.
    specs, dt = diverging_cages(n=N)
    crit = SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=1)
    recs = _both(specs, lambda s: s.advance(300, crit, raise_on_diverge=False), dt=dt,
                 energy_guard=None, dt_check="off")  # fmt: skip
    np.testing.assert_array_equal(_status(recs[1]), [DIVERGED, DIVERGED, 0])
    np.testing.assert_array_equal(recs[1]["sys"][:2, SYS["fail_reason"]], [OVERLAP, NONFINITE])
    _same(recs)


def test_the_event_aware_step_is_refused():
    with pytest.raises(InputError, match="integrator.events"):
        # the other tests' shape (3 systems of 20 grains): no transfer kernels of its own before the refusal
        Simulation([_strip(-3e-4, columns=8)] * 3, dt=1e-3, scheme="verlet", events=True, kernel="pairs")
