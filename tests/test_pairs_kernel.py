"""The pairs-in-lanes step kernel (``Simulation(kernel="pairs")``) agrees bit for bit with the register loop,
both ways it uses its contact candidates (chunked, listed) and on both kinds of system (a lattice, clusters)."""

import numpy as np
import pytest
from small_systems import EVERY, cases
from small_systems import cage as _cage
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
from taigran.errors import InputError
from taigran.model import Model


# ---- the systems of tests/test_small.py
def _both(specs, **kw):
    return [Simulation(specs, kernel=k, **kw) for k in ("registers", "pairs")]


@pytest.fixture(params=["chunked", "listed"])
def way(request, monkeypatch):
    """Force the pairs kernel's way with its contacts, whatever the systems' order suggests."""
    monkeypatch.setattr(pairs_kernel, "fills_chunks", lambda x, d: request.param == "chunked")
    return request.param


def _same(sims):
    ref, fast = sims
    assert ref.kernel == "registers" and fast.kernel == "pairs"
    np.testing.assert_array_equal(ref.derivatives(), fast.derivatives())
    np.testing.assert_array_equal(ref.st.force.to_numpy(), fast.st.force.to_numpy())
    for name in ("steps", "status", "settle_step", "fail_step", "fail_grain", "fail_reason"):
        np.testing.assert_array_equal(getattr(ref.st, name).to_numpy(), getattr(fast.st, name).to_numpy(), name)


@pytest.mark.parametrize("scheme, model", cases(*EVERY))
def test_pairs_kernel_is_bit_identical_on_small_batches(scheme, model):
    # 15 grains, three systems with held coordinates, advanced in two launches (the candidate list is
    # rebuilt at each launch's start)
    specs = [_cluster(15, seed, model) for seed in range(3)]
    sims = _both(specs, dt=2e-3, scheme=scheme)
    for s in sims:
        s.advance(700)
        s.advance(800)
    _same(sims)
    assert sims[1].kernel_statics == (False,)  # random clusters: the listed way


@pytest.mark.parametrize("scheme, model", cases("paper-gear5", "cutoff-and-b-gear5"))
def test_the_chunked_way_is_bit_identical_on_clusters(scheme, model, monkeypatch):
    # The order does not suit it (a row's candidates spread over its chunks): slower, the same bits.
    monkeypatch.setattr(pairs_kernel, "fills_chunks", lambda x, d: True)
    sims = _both([_cluster(15, seed, model) for seed in range(3)], dt=2e-3, scheme=scheme)
    for s in sims:
        s.advance(700)
        s.advance(800)
    assert sims[1].kernel_statics == (True,)
    _same(sims)


@pytest.mark.parametrize("n", [8, 20])
@pytest.mark.parametrize("scheme, model", cases("paper-gear5", "contact-only-verlet"))
def test_pairs_kernel_is_bit_identical_at_other_sizes(n, scheme, model):
    # N = 8: rows shorter than a chunk of lanes; N = 20: the register layout's largest systems
    sims = _both([_cluster(n, 11 + n, model), _cluster(n, 12 + n, model)], dt=2e-3, scheme=scheme)
    for s in sims:
        s.advance(1200)
    _same(sims)


@pytest.mark.parametrize("n", [8, 20])
def test_the_chunked_way_at_other_sizes(n, monkeypatch):
    # N = 8: fewer partners than one aligned reaction chunk; N = 20: row buffers longer than the padding
    monkeypatch.setattr(pairs_kernel, "fills_chunks", lambda x, d: True)
    sims = _both([_cluster(n, 11 + n, Model()), _cluster(n, 12 + n, Model())], dt=2e-3)
    for s in sims:
        s.advance(1200)
    _same(sims)


@pytest.mark.parametrize("scheme", ["gear5", "verlet"])
def test_pairs_kernel_on_the_single_strip(scheme):
    sims = _both([_strip(-3e-4, [0, 3])], dt=1e-3, scheme=scheme)
    assert sims[1].kernel_statics == (True,)  # the paper's strip in lattice order: the chunked way
    for s in sims:
        s.advance(3000)
    _same(sims)
    assert np.all(sims[1].st.status.to_numpy() == 0)


def test_the_listed_way_on_the_strip(monkeypatch):
    monkeypatch.setattr(pairs_kernel, "fills_chunks", lambda x, d: False)
    sims = _both([_strip(-3e-4, [0, 3]), _strip(2e-4)], dt=1e-3)
    for s in sims:
        s.advance(3000)
    assert sims[1].kernel_statics == (False,)
    _same(sims)


def test_which_systems_fill_their_chunks():
    lattice = _strip(0.0)
    assert pairs_kernel.fills_chunks(lattice.positions, np.ones(lattice.n))
    # the same grains, the even ones first: a grain's neighbours now sit about half the strip away
    shuffled = lattice.positions[np.r_[0 : lattice.n : 2, 1 : lattice.n : 2]]
    assert not pairs_kernel.fills_chunks(shuffled, np.ones(lattice.n))
    apart = np.column_stack([np.arange(6) * 3.0, np.zeros(6)])  # no contacts at all: nothing to cost
    assert pairs_kernel.fills_chunks(apart, np.ones(6))


def test_grains_flying_through_many_contacts_keep_the_bits(way):
    # Fast grains in a loose cluster: contacts open and close all the time and every grain travels
    # many skins, so the candidate list is rebuilt inside the launch again and again.
    specs = [_cluster(12, seed, Model(), spread=3.0, speed=0.6) for seed in (5, 6)]
    sims = _both(specs, dt=2e-3, scheme="verlet", energy_guard=None, dt_check="off")
    start = sims[1].derivatives()[0].copy()
    for s in sims:
        s.advance(3000)
    _same(sims)
    moved = np.linalg.norm(sims[1].derivatives()[0] - start, axis=-1).max()
    assert moved > 20 * pairs_kernel.SKIN, moved


def test_settling_is_detected_at_the_same_step(way):
    sims = _both([_strip(-3e-4), _strip(-2e-4)], dt=1e-2)
    for s in sims:
        s.set_step_cap(40_000)
        for _ in range(4):
            s.advance(10_000, SettleCriteria(force_tol=1e-6, kinetic_tol=1e-12, check_every=50))
    assert np.all(sims[1].st.status.to_numpy() == SETTLED)
    _same(sims)


def test_divergence_is_caught_at_the_same_step_and_grain(way):
    # A runaway overlap, a non-finite position (no contact normal: the vector probe must fire) and a
    # system that runs on.
    specs = [_cage(0.0, 0.0, speed=8.0), _cage(0.97, 0.0), _cage(0.02, 0.01)]
    sims = _both(specs, dt=[0.1, 0.1, 1e-3], energy_guard=None, dt_check="off")
    for s in sims:
        s.advance(300, SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=1), raise_on_diverge=False)
    np.testing.assert_array_equal(sims[1].st.status.to_numpy(), [DIVERGED, DIVERGED, 0])
    np.testing.assert_array_equal(sims[1].st.fail_reason.to_numpy()[:2], [OVERLAP, NONFINITE])
    _same(sims)


def test_the_event_aware_step_is_refused():
    with pytest.raises(InputError, match="integrator.events"):
        Simulation([_strip(-3e-4)], dt=1e-3, scheme="verlet", events=True, kernel="pairs")
