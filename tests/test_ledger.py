"""The energy ledger (``Engine.record_dissipation``, engine.ledger): the work the dashpots and the tangential and
rolling laws' dashpots and sliders take from the grains' motion. Every layout books it to the bit; the balance
kinetic + potential + booked = the start's energy closes at the integrator's first order in dt; a conservative run
books nothing; checkpoints and chunks carry it; and what it refuses."""

import dataclasses
import math

import numpy as np
import pytest
from small_systems import apart
from small_systems import cluster as _cluster

import taigran
from taigran import Model, Simulation
from taigran.engine import GrainsEngine, ThreadsEngine
from taigran.errors import InputError
from taigran.protocols.collide import collision_specs, run_time

FRICTION = {"model.tangential": "linear_history", "model.k_t": 20.0, "model.mu": 0.3}
# Every dissipative term at once: both dashpots, the slider, rolling resistance, and binding (cut, so that the
# grains layout sees the same pairs).
LOSSY = dataclasses.replace(Model(), cutoff=2.5, tangential="linear_history", k_t=20.0, gamma_t=0.2, mu=0.3,
                            rolling="sds", k_roll=5.0, gamma_roll=0.05, mu_roll=0.1)  # fmt: skip


def _bytes(a) -> bytes:
    return np.ascontiguousarray(a).tobytes()


def _booked(sim) -> dict:
    w = sim.dissipated()
    return {"layout": sim.layout, "work": {k: _bytes(v) for k, v in w.items()}, "x": _bytes(sim.derivatives()),
            "values": {k: v.copy() for k, v in w.items()}}  # fmt: skip


def test_every_layout_books_the_same_work_to_the_bit():
    """Clusters of 9 grains thrown together fast enough that contacts form, slide and break: every small-system
    kernel, the fields loop, the threads layout and the grains layout's two pair loops book the same bits (each
    pair by its lower grain, in ascending partner order, whatever the loop: the slots' layout books a broken
    contact where the dense rows meet its zeros)."""
    specs = [_cluster(9, seed, LOSSY, spread=1.6, speed=0.6) for seed in range(3)]
    makers = [
        lambda: Simulation(specs, dt=1e-3, kernel="registers"),
        lambda: Simulation(specs, dt=1e-3, kernel="pairs"),
        lambda: Simulation(specs, dt=1e-3, registers=False),
        lambda: ThreadsEngine(specs, dt=1e-3),
        lambda: GrainsEngine(specs, dt=1e-3, pair_loop="half", ranges=2),
        lambda: GrainsEngine(specs, dt=1e-3, pair_loop="gather"),
    ]

    def run(sim):
        sim.record_dissipation()
        sim.advance(3000)
        return _booked(sim)

    recs = apart(makers, run)
    ref = recs[0]
    for name in ("normal_damping", "tangential"):  # the run books both, in every system
        assert np.all(ref["values"][name] > 1e-4), (name, ref["values"][name])
    for rec in recs[1:]:
        assert rec["x"] == ref["x"], rec["layout"]
        assert rec["work"] == ref["work"], rec["layout"]


def _collide(angle: float, over: dict, dt: float) -> tuple[float, float]:
    """The collide scene's two grains at ``angle``: the balance's miss (energy now + booked - energy at the
    start) after the collision, and the booked work."""
    sets = {"protocol.angle": angle, "protocol.phases": 1, "integrator.scheme": "verlet", **over}
    scene = taigran.load_scene("collide", [f"{k}={v}" for k, v in sets.items()])
    sim = Simulation(collision_specs(scene), dt=dt, scheme="verlet")
    sim.record_dissipation()
    e0 = sim.diagnostics().energy[0]
    sim.advance(math.ceil(run_time(scene) / dt))
    booked = sum(v[0] for v in sim.dissipated().values())
    return float(sim.diagnostics().energy[0] + booked - e0), float(booked)


@pytest.mark.parametrize(
    "angle, over",
    [
        (0.0, {}),  # the paper's dashpot, head-on
        (30.0, {**FRICTION, "model.k_v": 0.0}),  # friction sticks, slides at the ends; the broken spring's energy
        (80.0, {**FRICTION, "model.k_v": 0.0}),  # the contact slides throughout
        (30.0, {**FRICTION, "model.k_v": 0.0, "model.gamma_t": 0.3}),  # a tangential dashpot above the limit
    ],
)
def test_the_energy_balance_closes_at_first_order_in_dt(angle, over):
    """Halving dt halves the balance's miss (a contact switches on inside a step, and the ledger takes each step's
    power at one instant: first order). Measured 2026-12-25 at dt = 1e-3, 5e-4, 2.5e-4 (Verlet; the start's
    energy 0.25): head-on 4.0e-5, 1.7e-5, 8.7e-6; sticking -1.5e-5, -8.6e-6, -4.5e-6; sliding 7.7e-6, 3.8e-6,
    1.9e-6 of 2.0e-2 booked; the dashpot above the Coulomb limit (where the cut puts the spring on the dashpot's
    far side) -8.3e-6, -5.1e-6, -3.2e-6 of 1.0e-2 booked. Ledgers that forgot a broken contact's spring, or
    booked the slider's cut as the spring's lost energy, or only the cut spring's work, missed by 1.7e-4 (30
    degrees), 3.7e-3 (80) and 5.7e-4 (the dashpot) whatever dt, as this ledger was written."""
    misses = [_collide(angle, over, dt) for dt in (1e-3, 5e-4, 2.5e-4)]
    assert all(booked > 0 for _, booked in misses)
    m = [abs(miss) for miss, _ in misses]
    assert m[2] < 1.5e-5, m
    assert m[0] / m[1] > 1.4 and m[1] / m[2] > 1.4, m


def test_the_balance_closes_in_a_cluster_with_every_term():
    """Nine grains with binding, both dashpots, friction and rolling resistance, thrown together (contacts form,
    slide, roll and break; held grains do no work): the miss halves with dt too."""
    spec = _cluster(9, 0, LOSSY, spread=1.6, speed=0.6)
    misses = []
    for dt in (1e-3, 5e-4, 2.5e-4):
        sim = Simulation([spec], dt=dt, scheme="verlet")
        sim.record_dissipation()
        e0 = sim.diagnostics().energy[0]
        sim.advance(round(3.0 / dt))
        w = sim.dissipated()
        assert w["normal_damping"][0] > 1e-3 and w["tangential"][0] > 1e-3
        misses.append(abs(sim.diagnostics().energy[0] + w["normal_damping"][0] + w["tangential"][0] - e0))
    assert misses[0] / misses[1] > 1.4 and misses[1] / misses[2] > 1.4, misses


def test_a_run_that_dissipates_nothing_books_nothing():
    """No dashpot, no friction: the ledger compiles no term and stays zero to the bit; the paper's damped
    model books its dashpot and no tangential work."""
    spec = _cluster(9, 1, dataclasses.replace(Model(), k_v=0.0), spread=1.6, speed=0.6)
    sim = Simulation([spec], dt=1e-3)
    sim.record_dissipation()
    sim.advance(2000)
    assert all(np.all(v == 0) for v in sim.dissipated().values())
    damped = Simulation([_cluster(9, 1, Model(), spread=1.6, speed=0.6)], dt=1e-3)
    damped.record_dissipation()
    damped.advance(2000)
    w = damped.dissipated()
    assert w["normal_damping"][0] > 0 and w["tangential"][0] == 0


def test_chunks_and_checkpoints_carry_the_ledger_to_the_bit():
    """2000 steps at once; and 700 + 300, a checkpoint, a new engine restored from it and 1000 more."""
    specs = [_cluster(9, seed, LOSSY, spread=1.6, speed=0.6) for seed in range(2)]
    saved = {}

    def booking():
        sim = Simulation(specs, dt=1e-3)
        sim.record_dissipation()
        return sim

    def whole(sim):
        sim.advance(2000)
        return _booked(sim)

    def first(sim):
        sim.advance(700)
        sim.advance(300)
        saved["state"] = sim.checkpoint()
        assert np.any(saved["state"]["ledger_work"] != 0)

    def resumed(sim):
        sim.restore(saved["state"])
        sim.advance(1000)
        return _booked(sim)

    (a,) = apart([booking], whole)
    apart([booking], first)
    (b,) = apart([booking], resumed)
    assert a["work"] == b["work"] and a["x"] == b["x"]


def test_what_the_ledger_refuses():
    specs = [_cluster(9, seed, LOSSY, spread=1.6, speed=0.6) for seed in range(2)]
    sim = Simulation(specs, dt=1e-3)
    assert sim.dissipated() is None
    plain = sim.checkpoint()
    sim.advance(10)
    with pytest.raises(InputError, match="before the engine's first step"):
        sim.record_dissipation()
    sim.restore(plain)  # back at step 0, but its step kernels were compiled without the ledger
    with pytest.raises(InputError, match="before the engine's first step"):
        sim.record_dissipation()
    booking = Simulation(specs, dt=1e-3)
    booking.record_dissipation()
    with pytest.raises(InputError, match="booked its dissipated work"):
        booking.restore(plain)  # a checkpoint without the ledger
    with pytest.raises(InputError, match="event-aware"):
        Simulation([_cluster(9, 1, Model())], dt=1e-3, scheme="verlet", events=True).record_dissipation()
    with pytest.raises(InputError, match="books no ledger"):
        Simulation(specs, dt=1e-3, kernel="lanes").record_dissipation()
    batch = Simulation(specs * 8, dt=1e-3)  # a batch the lanes kernel would step takes the pairs kernel: same bits
    if batch.kernel == "lanes":  # (on two threads or fewer)
        batch.record_dissipation()
        assert batch.kernel == "pairs"


@pytest.mark.parametrize("engine", [Simulation, GrainsEngine])
def test_the_energy_guard_holds_the_balance_where_the_ledger_is_kept(engine):
    """Energy put into systems that have dissipated some: their energy stays below the start's, which the plain
    guard takes as healthy; with the ledger the guard sees the balance grow and stops the run (the small layouts'
    check in the kernel, the grains layout's on the host). The batch of the layouts test above, whose kernels it
    shares."""
    specs = [_cluster(9, seed, LOSSY, spread=1.6, speed=0.6) for seed in range(3)]

    def run(ledger: bool):
        sim = engine(specs, dt=1e-3)
        if ledger:
            sim.record_dissipation()
        sim.advance(1500)
        d = sim.diagnostics()
        e0, escale = sim.st.get_energy()[:, 0], sim.st.get_energy()[:, 1]
        lost = e0 - d.energy
        assert np.all(lost > 0.1 * escale)  # (each dissipated well above the guard's 0.05 of its scale)
        put = 0.05 * escale + 0.5 * lost  # above the guard's share, below what it lost
        r = sim.derivatives()
        r[1] *= np.sqrt((d.kinetic + put) / d.kinetic)[:, None, None]
        sim.set_derivatives(r)
        sim.advance(100, raise_on_diverge=False)
        return sim

    if engine is Simulation:  # (the grains layout's plain guard is the same rule: its second compile is spared)
        assert run(False).diagnostics().status == ["running"] * 3
    booking = run(True)
    assert booking.diagnostics().status == ["diverged"] * 3
    with pytest.raises(taigran.SimulationDiverged, match="the work dissipated so far grew"):
        booking.raise_if_diverged()


def test_collide_reports_its_energy_balance():
    """collide's results carry the energy before and after, the work booked by term and the miss; with the
    event-aware step, which books none, they say so (null) rather than a wrong balance."""
    sets = {"protocol.angle": 30.0, "protocol.phases": 2, "integrator.scheme": "verlet", **FRICTION}
    r = taigran.run_scene("collide", sets, write=False).result
    assert r.energy_before == pytest.approx(0.25, rel=1e-12)
    assert r.dissipated["normal_damping"] > 0.04 and r.dissipated["tangential"] > 1e-4
    assert r.energy_miss == pytest.approx(r.energy_after + sum(r.dissipated.values()) - r.energy_before, abs=1e-15)
    assert abs(r.energy_miss) < 1e-4
    assert "the balance misses by" in r.summary()
    plain = taigran.run_scene("collide", {"integrator.scheme": "verlet", "integrator.events": True}, write=False)
    assert plain.result.dissipated is None and plain.result.energy_miss is None


def test_collide_resumed_from_a_checkpoint_without_the_ledger_reports_no_balance():
    """An interrupted collide saved before collide booked the ledger resumes, and says it has no balance (null)
    rather than one counted from the resume."""
    from taigran.engine import make_engine
    from taigran.protocols.collide import collide

    scene = taigran.load_scene("collide", ["integrator.scheme=verlet", "protocol.phases=2"])
    old = make_engine(collision_specs(scene), scene.integrator.dt, scheme="verlet")
    old.advance(100)
    r = collide(scene, resume={"sim": old.checkpoint()})
    assert r.dissipated is None and r.energy_miss is None and r.restitution > 0.8
