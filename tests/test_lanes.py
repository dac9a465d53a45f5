"""The SIMD-lanes kernel (8 systems a thread) gives every system the register loop's bits and counters."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from small_systems import EVERY, cases
from small_systems import cage as _cage
from small_systems import cluster as _cluster
from small_systems import strip as _strip
from soft_term import child_env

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
from taigran.engine.batched import auto_kernel
from taigran.errors import InputError
from taigran.protocols.settle import layout_of

COUNTERS = ("steps", "status", "max_steps", "settle_step", "fail_step", "fail_grain", "fail_reason", "e_min", "e_fail")


def _strips(n):
    """n different strips: strains on both branches and configurations of the interior."""
    rng = np.random.default_rng(n)
    return [_strip(rng.uniform(-4e-4, 2e-4), rng.random(10) < 0.3) for _ in range(n)]


def _pair(specs, **kw):
    return [Simulation(specs, kernel=k, **kw) for k in ("registers", "lanes")]


def _same_bits(a, b):
    """Equal values, and equal bits (signed zeros too) wherever they are numbers: a NaN's sign and payload
    are left open by IEEE 754 and by LLVM, which commutes the operands of an add."""
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    num = ~np.isnan(a)
    np.testing.assert_array_equal(a[num].view(np.int64), b[num].view(np.int64))


def _same(sims):
    scalar, lane = sims
    assert scalar.kernel == "registers" and lane.kernel == "lanes"
    _same_bits(scalar.derivatives(), lane.derivatives())
    _same_bits(scalar.st.force.to_numpy(), lane.st.force.to_numpy())
    for name in COUNTERS:
        np.testing.assert_array_equal(getattr(scalar.st, name).to_numpy(), getattr(lane.st, name).to_numpy(), name)


def _advance(sims, *args, **kw):
    for s in sims:
        s.advance(*args, **kw)


@pytest.mark.parametrize("scheme, model", cases(*EVERY, "cutoff-and-b-verlet"))
def test_lanes_are_bit_identical_to_the_register_loop(scheme, model):
    # 13 systems: a full group of 8 and one of 5 with 3 padding lanes; held grains, a dt per system
    specs = [_cluster(14, seed, model) for seed in range(13)]
    sims = _pair(specs, dt=[2e-3 * (1 - 0.03 * b) for b in range(13)], scheme=scheme)
    _advance(sims, 700)
    _advance(sims, 800)  # a second launch starts from the stored state
    _same(sims)


@pytest.mark.parametrize("scheme", ["gear5", "verlet"])
@pytest.mark.parametrize("n", [1, 8, 256])
def test_batches_of_strips_are_bit_identical(scheme, n):
    sims = _pair(_strips(n), dt=1e-3, scheme=scheme)
    _advance(sims, 600)
    assert (sims[1].st.status.to_numpy() == RUNNING).all()
    _same(sims)


def test_systems_settle_at_their_own_steps_and_stay_put():
    # strips at two step sizes and on both branches settle hundreds of steps apart; a lane whose
    # system settled keeps its state while the rest of its group runs on
    specs = [_strip(e) for e in np.linspace(-3.5e-4, -1.5e-4, 11)]
    dt = [1e-2 if b % 2 else 8e-3 for b in range(11)]
    sims = _pair(specs, dt=dt)
    for s in sims:
        s.set_step_cap(60_000)
        for _ in range(6):
            s.advance(10_000, SettleCriteria(force_tol=1e-6, kinetic_tol=1e-12, check_every=50))
    status = sims[1].st.status.to_numpy()
    settle_step = sims[1].st.settle_step.to_numpy()
    assert (status == SETTLED).all(), status
    assert len(np.unique(settle_step)) > 3, settle_step
    _same(sims)


def test_step_caps_stop_each_system_at_its_own_step():
    specs = _strips(10)
    sims = _pair(specs, dt=1e-3)
    caps = [100 + 37 * b for b in range(10)]
    for s in sims:
        s.set_step_cap(caps)
        s.advance(300, SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=40))
    np.testing.assert_array_equal(sims[1].st.status.to_numpy(), [CAPPED] * 6 + [RUNNING] * 4)
    _same(sims)


def test_divergence_is_caught_at_the_same_step_and_grain_and_spares_the_other_lanes():
    # a grain thrown at the ring lands deep inside a neighbour (overlap), one put on top of a ring
    # grain has no contact normal (non-finite); the other systems of the group run on
    specs = [_cage(0.0, 0.0, speed=8.0), _cage(0.97, 0.0), _cage(0.02, 0.01)] * 3
    dt = [0.1, 0.1, 1e-3] * 3
    sims = _pair(specs, dt=dt, energy_guard=None, dt_check="off")
    _advance(sims, 300, SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=1), raise_on_diverge=False)
    np.testing.assert_array_equal(sims[1].st.status.to_numpy(), [DIVERGED, DIVERGED, RUNNING] * 3)
    np.testing.assert_array_equal(sims[1].st.fail_reason.to_numpy()[:2], [OVERLAP, NONFINITE])
    _same(sims)


def test_the_event_step_is_refused():
    with pytest.raises(InputError, match="lanes kernel is a CPU kernel"):
        Simulation(_strips(2), dt=1e-3, scheme="verlet", events=True, kernel="lanes")
    # left to choose, a batch with the event step gets the register loop, which has it
    assert Simulation(_strips(16), dt=1e-3, scheme="verlet", events=True).kernel == "registers"


def test_small_batches_take_narrow_groups():
    assert (lanes.LANES, lanes.NARROW) == (8, 4)
    # a batch that would leave a thread idle, or mostly padding, runs 4 lanes a thread
    assert [lanes.lanes_for(b, 2) for b in (1, 4, 5, 8, 9, 256)] == [4, 4, 4, 4, 8, 8]
    assert [lanes.lanes_for(b, 1) for b in (1, 4, 5, 8)] == [4, 4, 8, 8]
    assert lanes.spread(8, 4) >= lanes.spread(64, 8) >= lanes.spread(4096, 8) >= 1


@pytest.mark.parametrize("n", [3, 6])
def test_narrow_groups_are_bit_identical(n):
    assert lanes.lanes_for(n, 2) == lanes.NARROW
    sims = _pair(_strips(n), dt=[1e-3 * (1 + 0.1 * b) for b in range(n)], scheme="verlet")
    _advance(sims, 500)
    _same(sims)


EXTENSION = textwrap.dedent(
    """
    import sys
    import numpy as np
    import taigran
    from taigran.engine import SettleCriteria
    import soft_term
    from soft_term import SoftModel

    soft_term.install()

    taigran.backend.init(arch="cpu", precision="f64")
    rng = np.random.default_rng(5)
    x = np.array([[0.0, 0.0], [1.25, 0.0], [2.45, 0.1], [0.6, 1.3]])
    specs = [taigran.SystemSpec(x + rng.normal(0, 0.02, x.shape), np.zeros(4, np.int32),
                                SoftModel(k1=0.0, k2=0.0, k_v=0.0, cutoff=2.5, soft=1.0 + 0.5 * b)) for b in range(9)]
    sims = [taigran.Simulation(specs, dt=1e-2, kernel=k) for k in ("registers", "lanes")]
    for s in sims:
        s.advance(1500, SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=100, energy_rise=float("inf")))
    a, b = (s.derivatives() for s in sims)
    same = np.array_equal(a.view(np.int64), b.view(np.int64))
    same = same and all(np.array_equal(getattr(sims[0].st, n).to_numpy(), getattr(sims[1].st, n).to_numpy())
                        for n in ("steps", "status", "e_min"))
    moved = float(np.abs(a[0] - np.stack([sp.positions for sp in specs])).max())
    print("RESULT", int(same), moved)
    """
)


def test_an_extension_term_runs_in_the_lanes_too(tmp_path):
    # the documented extension (physics.pair.EXTRA_TERMS; tests/test_extension.py), in a child process
    # with its own kernel cache: each lane calls the term's own (branching) code
    env = child_env({**os.environ, "TAIGRAN_CACHE_DIR": str(tmp_path / "ticache")})
    script = tmp_path / "soft_term_lanes.py"
    script.write_text(EXTENSION)
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    _, same, moved = p.stdout.strip().splitlines()[-1].split()
    assert same == "1"
    assert float(moved) > 1e-3  # the soft term pushes the grains apart: the term is really there


def test_a_batch_gets_the_kernel_measured_fastest_for_its_size():
    """lanes from lanes.NARROW systems a thread, pairs below, the register loop with the event step;
    results name the layout and kernel that ran."""
    t = backend.cpu_threads()
    assert auto_kernel(1) == "pairs" and auto_kernel(lanes.NARROW * t - 1) == "pairs"
    assert auto_kernel(lanes.NARROW * t) == "lanes" and auto_kernel(4096) == "lanes"
    assert auto_kernel(4096, events=True) == "registers"
    one, many = Simulation(_strips(1), dt=1e-3), Simulation(_strips(lanes.NARROW * t), dt=1e-3)
    assert (layout_of(one), layout_of(many)) == ("registers/pairs", "registers/lanes")
    fields = Simulation(_strips(1), dt=1e-3, registers=False)
    assert layout_of(fields) == "batched" and fields.kernel == ""
    with pytest.raises(InputError, match="kernel"):
        Simulation(_strips(1), dt=1e-3, registers=False, kernel="lanes")
