"""The event-aware contact step (Verlet split at each contact switch) against the analytic collision."""

import numpy as np
import pytest

import taigran
from taigran.engine import Simulation, SystemSpec
from taigran.errors import InputError
from taigran.model import A, Model
from taigran.protocols.collide import collide


def _collide(dt, events, phases=16):
    scene = taigran.load_scene(
        "collide",
        ["integrator.scheme=verlet", f"integrator.dt={dt}", f"integrator.events={str(events).lower()}",
         f"protocol.phases={phases}"],
    )  # fmt: skip
    r = collide(scene)
    e_err = np.abs(np.array(r.restitution_each) - r.restitution_analytic)
    tc_err = np.abs(np.array(r.contact_time_each) / r.contact_time_analytic - 1)
    return e_err.max(), tc_err.max()


def test_every_onset_phase_meets_the_restitution_goal_at_dt_1e_3():
    e_fixed, tc_fixed = _collide(1e-3, False)
    e_event, tc_event = _collide(1e-3, True)
    assert e_fixed > 1e-4  # fixed steps: the dashpot's jump at the onset, O(dt), sign by phase
    assert e_event <= 1e-5 and tc_event <= 1e-5
    assert tc_fixed > 1e-4


def test_event_aware_step_is_second_order_in_e_and_contact_time():
    dts = np.array([2e-3, 1e-3, 5e-4])
    errs = np.array([_collide(dt, True, phases=4) for dt in dts])
    for k in range(2):
        order = np.polyfit(np.log(dts), np.log(errs[:, k]), 1)[0]
        assert 1.8 < order < 2.3, (k, order, errs[:, k])


def test_a_free_cluster_keeps_its_momentum_and_loses_energy():
    rng = np.random.default_rng(4)
    pts = []
    while len(pts) < 12:
        p = rng.uniform(-2.0, 2.0, 2)
        if all(np.linalg.norm(p - q) > 0.95 for q in pts):
            pts.append(p)
    v = rng.normal(0, 0.3, (12, 2))
    spec = SystemSpec(np.array(pts), np.full(12, A, np.int32), Model(k1=2e-2, k2=2e-2), velocities=v)
    sim = Simulation([spec], dt=1e-3, scheme="verlet", events=True)
    p0 = sim.velocities()[0].sum(axis=0)
    e0 = sim.diagnostics().energy[0]
    sim.advance(20_000)
    assert np.abs(sim.velocities()[0].sum(axis=0) - p0).max() < 1e-12
    assert sim.diagnostics().energy[0] < e0


def test_events_need_verlet_and_a_small_system():
    spec = SystemSpec(np.array([[-0.6, 0.0], [0.6, 0.0]]), np.array([A, A]), Model(k1=0.0, k2=0.0))
    with pytest.raises(InputError) as err:
        Simulation([spec], scheme="gear5", events=True)
    assert err.value.field == "integrator.events"
    with pytest.raises(InputError):
        taigran.load_scene("collide", ["integrator.events=true"])  # the scene's scheme is gear5
