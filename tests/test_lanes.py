"""The SIMD-lanes kernel (8 systems a thread) gives every system the register loop's bits and counters.

Two batch shapes, both of 15-grain systems: 13 systems (with 2 threads: LANES = 8 lanes a thread, a full group and
one of 5 with 3 padding lanes) and 6 (NARROW = 4 lanes: a full group and one with 2 padding lanes). The engines
compared run one at a time (small_systems.apart), so each shape's engines share one State and its kernels. The
extension term in the lanes runs in tests/test_extension.py's child (each lane with its own parameters).
"""

import numpy as np
import pytest
from small_systems import CASES, apart, cases, record
from small_systems import cage as _cage
from small_systems import cluster as _cluster
from small_systems import strip as _strip

from taigran import backend
from taigran.engine import (
    CAPPED,
    DIVERGED,
    NONFINITE,
    OVERLAP,
    RUNNING,
    SETTLED,
    SettleCriteria,
    Simulation,
    lanes,
)
from taigran.engine.plan import register_kernel
from taigran.engine.systems import SYS
from taigran.errors import InputError

WIDE, NARROW_B = 13, 6  # the two batch sizes (see the module docstring)


def _strips(n, model=None):
    """n different strips: strains on both branches and configurations of the interior."""
    rng = np.random.default_rng(n)
    return [_strip(rng.uniform(-4e-4, 2e-4), rng.random(10) < 0.3, model) for _ in range(n)]


def _pair(specs, run, **kw):
    """The register loop's and the lanes kernel's record (small_systems.record) after ``run(engine)``."""
    makers = [lambda k=k: Simulation(specs, kernel=k, **kw) for k in ("registers", "lanes")]
    return apart(makers, lambda s: (run(s), record(s))[1])


def _same_bits(a, b):
    """Equal values, and equal bits (signed zeros too) wherever they are numbers: a NaN's sign and payload
    are left open by IEEE 754 and by LLVM, which commutes the operands of an add."""
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    num = ~np.isnan(a)
    np.testing.assert_array_equal(a[num].view(np.int64), b[num].view(np.int64))


def _same(recs):
    scalar, lane = recs
    assert scalar["kernel"] == "registers" and lane["kernel"] == "lanes"
    _same_bits(scalar["derivatives"], lane["derivatives"])
    _same_bits(scalar["force"], lane["force"])
    # steps, status, caps, settle and fail steps, grains, reasons; the energy checks' start, scale, lowest, failing
    np.testing.assert_array_equal(scalar["sys"], lane["sys"])
    _same_bits(scalar["energy"], lane["energy"])


def _status(rec):
    return rec["sys"][:, SYS["status"]]


# Each scheme with binding and the dashpot, in the wide groups (LANES); without the dashpot (Gear-5) and without
# binding (Verlet) in the narrow ones below: every compile-time branch of the step in some lane width (each branch
# and width is a kernel of its own, seconds to compile). Per-type b and a cutoff.
@pytest.mark.parametrize("scheme, model", cases("paper-gear5", "cutoff-and-b-verlet"))
def test_lanes_are_bit_identical_to_the_register_loop(scheme, model):
    # held grains, a dt per system, two launches (the second starts from the stored state)
    assert lanes.lanes_for(WIDE, backend.cpu_threads()) == lanes.LANES or backend.cpu_threads() > 2
    specs = [_cluster(15, seed, model) for seed in range(WIDE)]

    def run(s):
        s.advance(700)
        s.advance(800)

    _same(_pair(specs, run, dt=[2e-3 * (1 - 0.03 * b) for b in range(WIDE)], scheme=scheme))


def test_unequal_grains_take_the_register_loops_bits_in_lanes():
    """Each grain's own diameter and mass (SystemSpec.diameters, .masses), in the wide groups of the paper's model."""
    scheme, model = CASES["paper-gear5"]
    specs = [_cluster(15, seed, model, unequal=True) for seed in range(WIDE)]
    recs = _pair(specs, lambda s: s.advance(700), dt=2e-3, scheme=scheme)
    assert (_status(recs[1]) == RUNNING).all()
    _same(recs)


@pytest.mark.parametrize("scheme, model", cases("no-dashpot-gear5", "contact-only-verlet"))
def test_narrow_groups_are_bit_identical(scheme, model):
    assert lanes.lanes_for(NARROW_B, 2) == lanes.NARROW
    recs = _pair(_strips(NARROW_B, model), lambda s: s.advance(600),
                 dt=[1e-3 * (1 + 0.1 * b) for b in range(NARROW_B)], scheme=scheme)  # fmt: skip
    assert (_status(recs[1]) == RUNNING).all()
    _same(recs)


def test_systems_settle_at_their_own_steps_and_stay_put():
    # strips at two step sizes and on both branches settle hundreds of steps apart; a lane whose
    # system settled keeps its state while the rest of its group runs on
    specs = [_strip(e) for e in np.linspace(-3.5e-4, -1.5e-4, WIDE)]
    dt = [1e-2 if b % 2 else 8e-3 for b in range(WIDE)]

    def run(s):
        s.set_step_cap(60_000)
        for _ in range(6):
            s.advance(10_000, SettleCriteria(force_tol=1e-6, kinetic_tol=1e-12, check_every=50))

    recs = _pair(specs, run, dt=dt)
    settle_step = recs[1]["sys"][:, SYS["settle_step"]]
    assert (_status(recs[1]) == SETTLED).all(), _status(recs[1])
    assert len(np.unique(settle_step)) > 3, settle_step
    _same(recs)


def test_step_caps_stop_each_system_at_its_own_step():
    caps = [100 + 37 * b for b in range(WIDE)]

    def run(s):
        s.set_step_cap(caps)
        s.advance(300, SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=40))

    recs = _pair(_strips(WIDE), run, dt=1e-3)
    np.testing.assert_array_equal(_status(recs[1]), [CAPPED] * 6 + [RUNNING] * (WIDE - 6))
    _same(recs)


def test_divergence_is_caught_at_the_same_step_and_grain_and_spares_the_other_lanes():
    # a grain thrown at the ring lands deep inside a neighbour (overlap), one put on top of a ring
    # grain has no contact normal (non-finite); the other systems of the group run on
    specs = ([_cage(0.0, 0.0, speed=8.0, n=15), _cage(0.97, 0.0, n=15), _cage(0.02, 0.01, n=15)] * 5)[:WIDE]
    dt = ([0.1, 0.1, 1e-3] * 5)[:WIDE]
    crit = SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=1)
    recs = _pair(specs, lambda s: s.advance(300, crit, raise_on_diverge=False), dt=dt, energy_guard=None,
                 dt_check="off")  # fmt: skip
    np.testing.assert_array_equal(_status(recs[1]), ([DIVERGED, DIVERGED, RUNNING] * 5)[:WIDE])
    np.testing.assert_array_equal(recs[1]["sys"][:2, SYS["fail_reason"]], [OVERLAP, NONFINITE])
    _same(recs)


def test_the_event_step_is_refused(monkeypatch):
    with pytest.raises(InputError, match="lanes kernel is a CPU kernel"):
        Simulation(_strips(WIDE), dt=1e-3, scheme="verlet", events=True, kernel="lanes")  # the wide shape
    # left to choose, a batch with the event step gets the register loop, which has it (the kernel is chosen
    # before the set-up's kernels run: skipped, they would compile for the event step's choices)
    monkeypatch.setattr(Simulation, "_start", lambda self, energy_guard: None)
    assert Simulation(_strips(WIDE), dt=1e-3, scheme="verlet", events=True).kernel == "registers"


def test_small_batches_take_narrow_groups():
    assert (lanes.LANES, lanes.NARROW) == (8, 4)
    # a batch that would leave a thread idle, or mostly padding, runs 4 lanes a thread
    assert [lanes.lanes_for(b, 2) for b in (1, 4, 5, 8, 9, 256)] == [4, 4, 4, 4, 8, 8]
    assert [lanes.lanes_for(b, 1) for b in (1, 4, 5, 8)] == [4, 4, 8, 8]
    assert lanes.spread(8, 4) >= lanes.spread(64, 8) >= lanes.spread(4096, 8) >= 1


def test_a_batch_gets_the_kernel_measured_fastest_for_its_size(monkeypatch):
    """lanes from lanes.NARROW systems a thread, pairs below, the register loop with the event step;
    results name the layout and kernel that ran."""
    # the layout and kernel are chosen before the set-up's kernels run: skipped (the pairs and fields set-up
    # would compile for the narrow shape)
    monkeypatch.setattr(Simulation, "_start", lambda self, energy_guard: None)
    t = backend.cpu_threads()
    assert register_kernel(1) == "pairs" and register_kernel(lanes.NARROW * t - 1) == "pairs"
    assert register_kernel(lanes.NARROW * t) == "lanes" and register_kernel(4096) == "lanes"
    assert register_kernel(4096, events=True) == "registers"
    # the batches of the tests above (a batch of 6 is below lanes.NARROW systems a thread with 2 threads or more)
    few, many = (NARROW_B, WIDE) if t == 2 else (1, lanes.NARROW * t)
    one, many = apart(
        [lambda: Simulation(_strips(few), dt=1e-3), lambda: Simulation(_strips(many), dt=1e-3)], lambda s: s.plan.label
    )
    assert (one, many) == ("registers/pairs", "registers/lanes")
    (fields,) = apart([lambda: Simulation(_strips(few), dt=1e-3, registers=False)], lambda s: (s.plan.label, s.kernel))
    assert fields == ("batched", "")
    with pytest.raises(InputError, match="kernel"):
        Simulation(_strips(1), dt=1e-3, registers=False, kernel="lanes")
