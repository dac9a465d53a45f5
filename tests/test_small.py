"""The register-resident step loop for small systems agrees bit for bit with the general loop.

The engines compared run one at a time (small_systems.apart) on batches of one shape, 3 systems of 20 grains
(small.MAX_GRAINS, the register loop's largest), so they share one State and its kernels; only the smallest size
and the one past the limit need shapes of their own.
"""

import numpy as np
import pytest
from small_systems import apart, cases, record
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
from taigran.engine.systems import SYS
from taigran.errors import InputError
from taigran.model import Model

N = small.MAX_GRAINS  # every batch but the size limits': 3 systems of 20 grains


def _both(specs, run, **kw):
    """The general loop's and the register loop's record (small_systems.record) after ``run(engine)``."""
    return apart(
        [lambda r=r: Simulation(specs, registers=r, **kw) for r in (False, True)], lambda s: (run(s), record(s))[1]
    )


def _same(recs):
    general, fast = recs
    assert general["layout"] == "batched" and fast["layout"] == "registers"
    np.testing.assert_array_equal(general["derivatives"], fast["derivatives"])
    np.testing.assert_array_equal(general["sys"], fast["sys"])  # steps, status, settle and fail step, grain, reason


# Gear-5 with and without the dashpot, Verlet without binding (the step kernel's compile-time branches), per-type b
# and a cutoff; Verlet with the paper's model runs in the divergence test below.
@pytest.mark.parametrize(
    "scheme, model", cases("paper-gear5", "no-dashpot-gear5", "contact-only-verlet", "cutoff-and-b-gear5")
)
def test_register_loop_is_bit_identical_to_the_general_loop(scheme, model):
    specs = [_cluster(N, seed, model) for seed in range(3)]
    _same(_both(specs, lambda s: s.advance(1500), dt=2e-3, scheme=scheme))


def test_unequal_grains_take_the_same_bits_in_the_register_loop():
    """Each grain's own diameter and mass (SystemSpec.diameters, .masses) reach both loops alike."""
    specs = [_cluster(N, seed, Model(), unequal=True) for seed in range(3)]
    recs = _both(specs, lambda s: s.advance(1500), dt=2e-3)
    _same(recs)
    assert (recs[1]["sys"][:, SYS["status"]] == 0).all()  # running: none diverged on the larger grains' overlaps


def test_register_loop_at_the_size_limits():
    # the largest systems (small.MAX_GRAINS) are every other test's here; the smallest, two grains
    assert N == small.MAX_GRAINS
    _same(_both([_cluster(2, 7, Model())], lambda s: s.advance(400), dt=1e-3))


def test_settling_is_detected_at_the_same_step():
    specs = [_strip(-3e-4, columns=8), _strip(-2e-4, columns=8), _strip(-2.5e-4, columns=8)]

    def run(s):
        s.set_step_cap(40_000)
        for _ in range(4):
            s.advance(10_000, SettleCriteria(force_tol=1e-6, kinetic_tol=1e-12, check_every=50))

    recs = _both(specs, run, dt=1e-2)
    status = recs[1]["sys"][:, SYS["status"]]
    assert np.all(status == SETTLED), status
    _same(recs)


def test_divergence_is_caught_at_the_same_step_and_grain():
    # A grain thrown at the ring lands deep inside a neighbour in one step (overlap), one put on top
    # of a ring grain has no contact normal (non-finite); the third system runs on. Verlet, the paper's model.
    specs = [_cage(0.0, 0.0, speed=8.0, n=N), _cage(0.97, 0.0, n=N), _cage(0.02, 0.01, n=N)]
    crit = SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=1)
    recs = _both(
        specs, lambda s: s.advance(300, crit, raise_on_diverge=False), dt=[0.1, 0.1, 1e-3], scheme="verlet",
        energy_guard=None, dt_check="off",
    )  # fmt: skip
    np.testing.assert_array_equal(recs[1]["sys"][:, SYS["status"]], [DIVERGED, DIVERGED, 0])
    np.testing.assert_array_equal(recs[1]["sys"][:2, SYS["fail_reason"]], [OVERLAP, NONFINITE])
    _same(recs)


def test_larger_systems_use_the_general_loop_and_cannot_be_forced_into_registers(monkeypatch):
    spec = _cluster(small.MAX_GRAINS + 1, 3, Model())
    # the layout is chosen before the set-up's kernels run: skip them (a 1 x 21 shape's kernels, seconds to compile)
    monkeypatch.setattr(Simulation, "_start", lambda self, energy_guard: None)
    sim = Simulation([spec])
    assert not sim.registers and sim.layout == "batched" and sim.kernel == ""
    del sim
    with pytest.raises(InputError):
        Simulation([spec], registers=True)
