"""The register-resident step loop for small systems agrees bit for bit with the general loop."""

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
from taigran.engine import registers as small
from taigran.errors import InputError
from taigran.model import Model


def _both(specs, **kw):
    return [Simulation(specs, registers=r, **kw) for r in (False, True)]


def _same(sims):
    general, fast = sims
    assert not general.registers and fast.registers
    np.testing.assert_array_equal(general.derivatives(), fast.derivatives())
    for name in ("steps", "status", "settle_step", "fail_step", "fail_grain", "fail_reason"):
        np.testing.assert_array_equal(getattr(general.st, name).to_numpy(), getattr(fast.st, name).to_numpy(), name)


@pytest.mark.parametrize("scheme, model", cases(*EVERY))
def test_register_loop_is_bit_identical_to_the_general_loop(scheme, model):
    specs = [_cluster(14, seed, model) for seed in range(3)]
    sims = _both(specs, dt=2e-3, scheme=scheme)
    for s in sims:
        s.advance(1500)
    _same(sims)


@pytest.mark.parametrize("n", [2, small.MAX_GRAINS])
def test_register_loop_at_the_size_limits(n):
    sims = _both([_cluster(n, 7, Model())], dt=1e-3)
    for s in sims:
        s.advance(400)
    _same(sims)


def test_settling_is_detected_at_the_same_step():
    specs = [_strip(-3e-4), _strip(-2e-4)]
    sims = _both(specs, dt=1e-2)
    for s in sims:
        s.set_step_cap(40_000)
        for _ in range(4):
            s.advance(10_000, SettleCriteria(force_tol=1e-6, kinetic_tol=1e-12, check_every=50))
    status = sims[1].st.status.to_numpy()
    assert np.all(status == SETTLED), status
    _same(sims)


def test_divergence_is_caught_at_the_same_step_and_grain():
    # A grain thrown at the ring lands deep inside a neighbour in one step (overlap), one put on top
    # of a ring grain has no contact normal (non-finite); the third system runs on.
    specs = [_cage(0.0, 0.0, speed=8.0), _cage(0.97, 0.0), _cage(0.02, 0.01)]
    sims = _both(specs, dt=[0.1, 0.1, 1e-3], energy_guard=None, dt_check="off")
    for s in sims:
        s.advance(300, SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=1), raise_on_diverge=False)
    np.testing.assert_array_equal(sims[1].st.status.to_numpy(), [DIVERGED, DIVERGED, 0])
    np.testing.assert_array_equal(sims[1].st.fail_reason.to_numpy()[:2], [OVERLAP, NONFINITE])
    _same(sims)


def test_larger_systems_use_the_general_loop_and_cannot_be_forced_into_registers():
    spec = _cluster(small.MAX_GRAINS + 1, 3, Model())
    assert not Simulation([spec]).registers
    with pytest.raises(InputError):
        Simulation([spec], registers=True)
