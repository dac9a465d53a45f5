"""Friction and rotation (``model.tangential = "linear_history"``) in the collide scene: the conservation laws
the frictional contact must keep, the rigid discs' sliding limit, the scheme's order in dt, the same bits across
chunks and checkpoints, and the refusals. LAMMPS's ``linear_history`` on the same inputs is in
benchmarks/lammps_peer.py (tests/test_benchmarks.py runs it where ``lmp`` is)."""

import dataclasses
import gc
import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import taigran
from taigran import Model, Simulation
from taigran.engine.systems import SettleCriteria
from taigran.errors import InputError
from taigran.protocols.collide import collision_specs, run_time

FRICTION = {"model.tangential": "linear_history", "model.k_t": 20.0, "model.mu": 0.3}


def _sets(angle: float, **over) -> dict:
    return {"protocol.angle": angle, "protocol.phases": 1, "integrator.scheme": "verlet", **FRICTION, **over}


def _scene(angle: float, **over):
    return taigran.load_scene("collide", [f"{k}={v}" for k, v in _sets(angle, **over).items()])


def _engine(scene) -> Simulation:
    i = scene.integrator
    return Simulation(collision_specs(scene), dt=i.dt, scheme=i.scheme)


def _angular_momentum(sim: Simulation) -> float:
    """About the origin: each grain's m x ^ v and its spin I omega."""
    x, v, w = sim.positions()[0], sim.velocities()[0], sim.angular_velocities()[0]
    m = sim.systems[0].model
    inertia = m.inertia_factor * m.mass * m.diameter**2
    return float(np.sum(m.mass * (x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0]) + inertia * w))


@pytest.mark.parametrize("scheme", ["verlet", "gear5"])
def test_a_frictional_collision_keeps_momentum_to_the_bit_and_angular_momentum_to_round_off(scheme):
    """The tangential force is exactly antisymmetric and both grains get the same torque, so the symmetric pair
    stays mirrored to the bit; the torques and the pair's moment cancel (the lever arms meet at the contact
    point), so the angular momentum about any point holds to round-off (measured 2026-12-24 about the origin:
    3e-17 with Verlet, 3e-14 with Gear-5)."""
    scene = _scene(30.0, **{"integrator.scheme": scheme})
    sim = _engine(scene)
    before = _angular_momentum(sim)
    sim.advance(math.ceil(run_time(scene) / scene.integrator.dt))
    v, w = sim.velocities()[0], sim.angular_velocities()[0]
    assert np.array_equal(v[0], -v[1]) and w[0] == w[1] and w[0] > 0.1  # it turned: the friction acted
    assert abs(_angular_momentum(sim) - before) < 1e-13


def test_friction_with_mu_zero_is_the_frictionless_contact():
    """mu = 0 truncates every tangential force to zero: the run is the frictionless one, to round-off (both run
    in the register layout's pairs kernel, but compiled apart, with and without the tangential terms: the same
    bits here on 2026-12-25, which LLVM's fast-math need not keep on every CPU)."""
    sets = {"protocol.angle": 30.0, "protocol.phases": 2}
    plain = taigran.run_scene("collide", sets, write=False).result
    slip = taigran.run_scene("collide", {**sets, **FRICTION, "model.mu": 0.0}, write=False).result
    assert slip.omega_after == [0.0, 0.0]
    assert np.abs(np.array(slip.v_after) - np.array(plain.v_after)).max() < 1e-13


def test_a_contact_sliding_throughout_gives_the_rigid_discs_coulomb_impulse():
    """At a grazing 80 degrees with mu = 0.1 the contact slides throughout (Chung & Ooi 2011, test 6's sliding
    branch): the tangential impulse is mu times the normal one. Read from the run: the tangential impulse from
    the spin (J_t = I omega / R), the whole impulse from grain 1's change of momentum, the normal one the rest.
    The lever arm is R less half the overlap and the line of centres turns while the grains touch, so a soft
    contact misses mu a little and a stiff one less (measured 2026-12-24: 7e-3 at k_r = 50, 4.3e-4 at 5e4)."""
    miss = []
    for k_r, dt in ((50.0, 1e-3), (5e4, 1e-4)):
        over = {"model.k_r": k_r, "model.k_t": 0.4 * k_r, "model.mu": 0.1, "model.k_v": 0.0, "integrator.dt": dt}
        r = taigran.run_scene("collide", {"protocol.angle": 80.0, "protocol.phases": 1, **FRICTION, **over},
                              write=False).result  # fmt: skip
        impulse = np.linalg.norm(np.array(r.v_after[1]) - [-0.5, 0.0])  # m = 1; grain 1 came in at -1/2 along x
        impulse_t = r.omega_after[0] / 8.0 / 0.5  # I omega / R, I = m d^2 / 8
        assert r.omega_after[0] == r.omega_after[1] > 0
        miss.append(abs(impulse_t / math.sqrt(impulse**2 - impulse_t**2) / 0.1 - 1.0))
    soft, stiff = miss
    assert soft < 2e-2 and stiff < 2e-3 and stiff < soft / 5


def test_the_collide_scene_says_whether_the_contact_slid_throughout():
    """Each step's evaluation records whether a contact touched and whether it stuck (below its Coulomb limit). On
    the stiff contact of Chung and Ooi's test 6 (k_r = 5e4, k_t = 2e4, undamped) the rigid discs' answer: they
    slide throughout above psi_in = tan(angle) / (mu (1 + e)) = 3, so at 80 degrees (9.5) every step is at the
    limit and at 20 degrees (0.61) the contact sticks. The soft contact's spring starts from nothing and sticks at
    its onset even at 80 degrees. Without friction nothing is recorded."""
    stiff = {"integrator.dt": 1e-4, "model.k_r": 5e4, "model.k_v": 0.0, "model.k_t": 2e4}
    slid = {angle: taigran.run_scene("collide", [f"{k}={v}" for k, v in {**_sets(angle), **stiff}.items()],
                                     write=False).result for angle in (20.0, 80.0)}  # fmt: skip
    assert slid[80.0].slid_throughout is True and slid[20.0].slid_throughout is False
    assert "the contact slid throughout" in slid[80.0].summary()
    soft = taigran.run_scene("collide", [f"{k}={v}" for k, v in _sets(80.0).items()], write=False).result
    assert soft.slid_throughout_each == [False] and "stuck for part of the time in 1 of 1" in soft.summary()
    plain = taigran.run_scene("collide", ["protocol.angle=80", "protocol.phases=1"], write=False).result
    assert plain.slid_throughout is None and plain.slid_throughout_each is None
    sim = Simulation(collision_specs(_scene(80.0)), dt=1e-3)
    sim.advance(1)
    with pytest.raises(InputError, match="record_sliding.*before the engine's first step"):
        sim.record_sliding()


def _contact_energy_error(dt: float, variant: str = "conserving", scheme: str = "verlet") -> float:
    """The largest |E - E_0| while two sticking, undamped grains touch: kinetic (translation and rotation) and
    stored (the normal and the tangential springs)."""
    over = {"model.k_v": 0.0, "model.mu": 1e3, "integrator.dt": dt, "model.friction_variant": variant,
            "integrator.scheme": scheme}  # fmt: skip
    sim = _engine(_scene(30.0, **over))
    e0 = sim.diagnostics().energy[0]
    worst, every = 0.0, round(0.01 / dt)
    for _ in range(25):  # to t = 0.25, inside the contact (it starts at t = 0.05 and lasts ~0.3)
        sim.advance(every)
        worst = max(worst, abs(sim.diagnostics().energy[0] - e0))
    del sim
    gc.collect()  # the next engine of this shape reuses the State (and its kernels)
    return worst


def test_a_sticking_undamped_contact_conserves_energy_to_verlets_order_and_lammps_lever_does_not():
    """No dashpot and mu large enough never to slide: nothing dissipates while the grains touch, so the total
    energy, the rotation and the tangential spring included, is conserved up to the scheme's error, and the
    default variant's is Verlet's second order: halving dt quarters it (measured 2026-12-24: 3.9999 twice, from
    dt = 1e-3 down to 2.5e-4). LAMMPS's variant takes the spin velocity at the radius but the torque at the
    contact point, so its energy drifts by O(overlap / d) whatever dt (2.9e-3 at all three steps: 540x more).
    (Across the break the energy is not conserved: the spring's energy when the contact opens goes with it.)"""
    coarse, fine = _contact_energy_error(1e-3), _contact_energy_error(5e-4)
    assert 1e-8 < fine < coarse < 1e-4
    assert 3.5 < coarse / fine < 4.5
    lammps_coarse, lammps_fine = _contact_energy_error(1e-3, "lammps"), _contact_energy_error(5e-4, "lammps")
    assert lammps_fine > 100 * coarse and lammps_coarse / lammps_fine == pytest.approx(1.0, abs=0.05)


def test_under_gear5_the_sticking_contact_conserves_energy_to_second_order_too():
    """Gear-5 evaluates at its predicted state, whose velocity is the step's end: the tangential law takes the
    contact points' velocity and the spins at the step's middle instead, from the predicted derivatives
    (``PairLaw.middle_rate``), so that the displacement grows by the midpoint rule as under Verlet. Measured
    2026-12-25: 3.6e-6, 9.1e-7, 2.3e-7 at dt = 1e-3, 5e-4, 2.5e-4 (ratios 4.0; 3.8e-6, 9.5e-7, 2.4e-7 with the
    middle's tangent exact); the end-point rule it replaced gave 3.3e-4, 1.7e-4, 8.3e-5 (first order)."""
    coarse, fine = _contact_energy_error(1e-3, scheme="gear5"), _contact_energy_error(5e-4, scheme="gear5")
    assert 1e-8 < fine < coarse < 1e-5
    assert 3.5 < coarse / fine < 4.5


def test_a_frictional_run_gives_the_same_bits_in_chunks_and_across_a_checkpoint():
    """The contact's tangential displacement is part of the state: a run in chunks, or resumed from a checkpoint
    in a new engine, takes the same steps to the bit."""
    scene = _scene(45.0)
    steps = math.ceil(run_time(scene) / scene.integrator.dt)
    sim = _engine(scene)
    sim.advance(steps)
    whole = sim.checkpoint()
    del sim
    gc.collect()
    sim = _engine(scene)
    for _ in range(4):
        sim.advance(steps // 4)
    sim.advance(steps - 4 * (steps // 4))
    assert all(np.array_equal(whole[k], v) for k, v in sim.checkpoint().items())
    del sim
    gc.collect()
    sim = _engine(scene)
    sim.advance(steps // 3)
    half = sim.checkpoint()
    assert np.any(half["rotation_xi_t"] != 0)  # mid-contact: the displacement is carried
    del sim
    gc.collect()
    sim = _engine(scene)
    sim.restore(half)
    sim.advance(steps - steps // 3)
    assert all(np.array_equal(whole[k], v) for k, v in sim.checkpoint().items())


def test_a_checkpoint_keeping_the_displacements_as_vectors_is_refused_in_one_line():
    """Before 2026-12-25 the contacts kept their displacements as 2-vectors (one axis more): such a checkpoint is
    refused with the shapes named, not read into fields of another shape."""
    scene = _scene(45.0)
    sim = _engine(scene)
    sim.advance(400)
    old = sim.checkpoint()
    old["rotation_xi_t"] = np.stack([old["rotation_xi_t"], np.zeros_like(old["rotation_xi_t"])], axis=-1)
    with pytest.raises(InputError, match=r"rotation_xi_t of shape \(1, 2, 2, 2\).*shape \(1, 2, 2\).*signed lengths"):
        sim.restore(old)


@pytest.mark.parametrize(
    ("sets", "field"),
    [
        ({"model.k_t": 20}, r"model\.k_t.*unset unless model\.tangential"),
        ({"model.inertia": "sphere"}, r"model\.inertia.*unset unless model\.tangential"),
        ({**FRICTION, "model.tangential": "coulomb"}, r"model\.tangential.*linear_history"),
        ({"model.tangential": "linear_history", "model.mu": 0.3}, r"model\.k_t.*set with model\.tangential"),
        ({**FRICTION, "model.mu": -0.1}, r"model\.mu"),
        ({**FRICTION, "model.k_t": 0}, r"model\.k_t"),
        ({**FRICTION, "model.inertia": "cube"}, r"model\.inertia.*disc"),
        ({**FRICTION, "model.friction_variant": "x"}, r"model\.friction_variant.*conserving.*lammps"),
        ({"model.friction_variant": "lammps"}, r"model\.friction_variant.*unset unless"),
        ({"model.rolling": "sds", "model.k_roll": 10, "model.mu_roll": 0.1}, r"model\.rolling.*tangential law"),
        ({**FRICTION, "model.k_roll": 10}, r"model\.k_roll.*unset unless model\.rolling"),
        ({**FRICTION, "model.rolling": "sds", "model.k_roll": 10}, r"model\.mu_roll.*set with model\.rolling"),
        ({**FRICTION, "model.rolling": "spring"}, r"model\.rolling.*sds"),
        ({**FRICTION, "integrator.scheme": "verlet", "integrator.events": True}, r"integrator\.events"),
    ],
)
def test_bad_friction_fields_are_refused_with_one_line(sets, field):
    with pytest.raises(InputError, match=field) as err:
        taigran.load_scene("collide", [f"{k}={v}" for k, v in sets.items()])
    assert "\n" not in str(err.value)


def test_friction_outside_the_protocols_that_run_it_is_refused_before_work():
    with pytest.raises(InputError, match=r'model\.tangential.*"none" for the pull protocol.*collide, strain'):
        taigran.load_scene("pull", [f"{k}={v}" for k, v in FRICTION.items()])
    with pytest.raises(InputError, match=r'"none" for the reproduce protocol'):  # the paper's tables: its model
        taigran.load_scene("table1", [f"{k}={v}" for k, v in FRICTION.items()])


def test_the_residual_counts_each_grains_torque_as_the_force_at_its_rim():
    """Settled means neither pushed nor turned: the residual (the settle check's and the diagnostics') is the larger
    of each grain's free force and its torque over its radius. Two clamped grains in contact, one spinning: no free
    force, but the tangential spring the spin stretches turns both."""
    from taigran.engine import CLAMP

    model = Model(tangential="linear_history", k_t=20.0, mu=0.3)
    spec = taigran.SystemSpec(np.array([[0.0, 0.0], [0.999, 0.0]]), np.zeros(2, int), model,
                              hold=np.full(2, CLAMP), angular_velocities=np.array([0.0, 3.0]))  # fmt: skip
    sim = Simulation([spec], dt=1e-3, scheme="verlet")
    sim.advance(20)
    residual = sim.diagnostics().residual[0]  # (which evaluates the torques at the state it reports)
    torque = sim.rot.torque.to_numpy()[0]
    assert np.abs(torque).min() > 1e-3 and np.array_equal(sim.positions()[0], spec.positions)
    assert residual == np.abs(torque).max() / 0.5
    # the step kernel's settle check (here the register layout's: checks.check_locals) counts the torque too
    assert sim.plan.layout == "registers"
    sim.advance(10, SettleCriteria(force_tol=0.5 * residual, kinetic_tol=10.0, check_every=5))
    assert sim.running[0] and sim.steps[0] == 30
    sim.advance(10, SettleCriteria(force_tol=10 * residual, kinetic_tol=10.0, check_every=5))
    assert not sim.running[0] and sim.diagnostics().status[0] == "settled" and sim.steps[0] == 35
    # Held angles (SystemSpec.hold_angle): the spin given is dropped, the torque turns nothing and, balanced by
    # what holds it, counts in no residual (the same kernels: which angles turn is data).
    del sim
    gc.collect()
    held = Simulation([dataclasses.replace(spec, hold_angle=np.array([True, False]))], dt=1e-3, scheme="verlet")
    held.advance(20)
    residual, torque, theta = held.diagnostics().residual[0], held.rot.torque.to_numpy()[0], held.rot.theta.to_numpy()
    assert np.abs(torque).min() > 1e-3 and residual == abs(torque[1]) / 0.5
    assert not theta[:, 0, 0].any() and theta[0, 0, 1] != 0  # grain 0 held, grain 1 turning
    with pytest.raises(InputError, match=r"SystemSpec\.angular_velocities.*0 where SystemSpec\.hold_angle holds"):
        Simulation([dataclasses.replace(spec, hold_angle=np.array([False, True]))], dt=1e-3)
    with pytest.raises(InputError, match="SystemSpec.hold_angle.*2 booleans"):
        Simulation([dataclasses.replace(spec, hold_angle=np.array([1, 0]))], dt=1e-3)
    with pytest.raises(InputError, match="SystemSpec.hold_angle.*without a tangential law"):
        Simulation([dataclasses.replace(spec, model=Model(), angular_velocities=None,
                                        hold_angle=np.array([True, False]))], dt=1e-3)  # fmt: skip


def test_layouts_without_rotation_refuse_a_tangential_law(monkeypatch):
    specs = collision_specs(_scene(30.0))
    monkeypatch.setattr(taigran.backend, "actual_arch", lambda: "vulkan")  # a GPU arch: the threads layout's
    for registers in (None, False):  # the register layout, the fields loop
        with pytest.raises(InputError, match=r"backend\.arch = 'vulkan'.*cpu with a tangential law.*threads layout"):
            Simulation(specs, dt=1e-3, registers=registers)
    monkeypatch.undo()
    with pytest.raises(InputError, match=r"integrator\.events.*has no rotation"):
        Simulation(specs, dt=1e-3, scheme="verlet", events=True)
    with pytest.raises(InputError, match=r"model\.tangential.*FIRE"):
        taigran.engine.Fire(Simulation(specs, dt=1e-3), dt_start=1e-3, dt_max=1e-2, force_tol=1e-6)


def _turning_state(sim) -> dict:
    """What a frictional run leaves: its checkpoint (positions' and angles' derivatives, the contacts'
    displacements, the checks' energies, settle steps, statuses, sliding records), its forces and torques."""
    return {**sim.checkpoint(), "force": sim.forces(), "torque": sim.rot.torque.to_numpy()}


def _assert_same_bytes(got: dict, want: dict, label: str) -> None:
    """Every array the same to the byte: the zeros' signs too (np.array_equal takes -0 for +0)."""
    for key, value in want.items():
        if isinstance(value, np.ndarray):
            assert np.ascontiguousarray(got[key]).tobytes() == np.ascontiguousarray(value).tobytes(), (label, key)


# The two 12-grain systems below, drifting apart, settle (residual, torques included, below this) at their checks at
# steps 2100 and 1750.
SETTLE_FORCE = 0.0245


def test_the_register_and_threads_layouts_turn_the_grains_to_the_fields_loops_bits():
    """The register layout (each contact once, the angles in local arrays: its registers, pairs and lanes kernels,
    the last with two padding lanes and, once the second system has settled, a stopped one) and the GPU's layout
    (engine.threads: every phase of a step a parallel loop over the grains, each grain writing only its own row of
    the pairs' displacements) turn the grains as the fields loop does: on the CPU they give its bits, with rolling
    resistance, the tangential dashpot and held angles, in chunks, the periodic checks' energies (``e_min``) and a
    settle and the record of the contacts' sliding included; a small frictional batch runs in the pairs kernel by
    default."""
    from taigran.engine.threads import ThreadsEngine

    lat = taigran.Lattice(4, 3)
    held = np.zeros(lat.n, bool)
    held[:2] = True
    model = Model(tangential="linear_history", k_t=20.0, mu=0.3, gamma_t=0.1, rolling="sds", k_roll=5.0,
                  mu_roll=0.05)  # fmt: skip
    specs = [taigran.SystemSpec(lat.positions * 0.99, np.zeros(lat.n, int), model, hold_angle=held,
                                velocities=np.random.default_rng(seed).normal(0.0, 0.3, (lat.n, 2)))
             for seed in (1, 2)]  # fmt: skip
    got = {}
    for make in (lambda: Simulation(specs, dt=1e-3, registers=False), lambda: Simulation(specs, dt=1e-3),
                 lambda: Simulation(specs, dt=1e-3, kernel="registers"),
                 lambda: Simulation(specs, dt=1e-3, kernel="lanes"),
                 lambda: ThreadsEngine(specs, dt=1e-3, steps_per_launch=2)):  # fmt: skip
        sim = make()
        sim.record_sliding()
        sim.advance(700)
        sim.advance(800)
        got[sim.plan.label] = _turning_state(sim)
        sim.advance(700, SettleCriteria(force_tol=SETTLE_FORCE, kinetic_tol=1.0, check_every=50))
        got[sim.plan.label + " settled"] = _turning_state(sim)
        del sim
        gc.collect()
    assert set(got) >= {"batched", "registers/pairs", "registers/registers", "registers/lanes", "threads"}
    for label in got:
        _assert_same_bytes(got[label], got["batched settled" if "settled" in label else "batched"], label)
    assert np.abs(got["threads"]["rotation_xi_t"]).max() > 0 and not got["threads"]["rotation_theta"][:, :, :2].any()
    assert got["batched"]["rotation_touched"].all() and got["batched"]["rotation_stuck"].all()  # (recorded)
    settled = got["batched settled"]["settle_step"]
    assert 1500 < settled.min() and settled.max() < 2200 and settled[0] != settled[1]  # at checks of their own
    big = taigran.Lattice(20, 10)  # 195 grains: a frictional periodic check past lavapipe's loop budget
    with pytest.raises(InputError, match="at most 147 grains in the threads layout with a tangential law"):
        ThreadsEngine([taigran.SystemSpec(big.positions, np.zeros(big.n, int), model)], dt=1e-3)


def test_the_lanes_kernel_turns_eight_systems_a_thread_to_the_fields_loops_bits():
    """Nine frictional systems take the lanes kernel's full 8-lane form and a group with 7 padding lanes (Verlet):
    the fields loop's bytes, with a system capped early (a stopped lane), one whose contacts all slide throughout
    (mu = 0: its ``stuck`` record stays 0) and held angles; the pairs kernel's too."""
    lat = taigran.Lattice(5, 3)
    held = np.zeros(lat.n, bool)
    held[:2] = True
    rough = Model(tangential="linear_history", k_t=20.0, mu=0.05, gamma_t=0.1, rolling="sds", k_roll=5.0,
                  mu_roll=0.02)  # fmt: skip
    specs = [taigran.SystemSpec(lat.positions * 0.99, np.zeros(lat.n, int),
                                dataclasses.replace(rough, mu=0.0) if s == 4 else rough,
                                hold_angle=held if s % 3 == 0 else None,
                                velocities=np.random.default_rng(s).normal(0.0, 0.3, (lat.n, 2)))
             for s in range(9)]  # fmt: skip
    got = {}
    for kw in ({"registers": False}, {"kernel": "lanes"}, {"kernel": "pairs"}):
        sim = Simulation(specs, dt=1e-3, scheme="verlet", **kw)
        sim.record_sliding()
        sim.set_step_cap([300] + [10**9] * 8)
        sim.advance(700)
        sim.advance(500)
        got[sim.plan.label] = _turning_state(sim)
        del sim
        gc.collect()
    assert set(got) == {"batched", "registers/lanes", "registers/pairs"}
    for label, state in got.items():
        _assert_same_bytes(state, got["batched"], label)
    want = got["batched"]
    assert list(want["steps"]) == [300] + [1200] * 8 and want["rotation_touched"].all()
    assert list(want["rotation_stuck"]) == [1, 1, 1, 1, 0, 1, 1, 1, 1]  # system 4 slid throughout


def test_the_time_step_advisor_knows_the_tangential_spring_and_the_inertia():
    """A contact-point spring k_t on two turning discs oscillates as a normal spring of 3 k_t (sphere: 3.5 k_t):
    a stiff k_t sets the step."""
    disc = Model(k1=0.0, k2=0.0, tangential="linear_history", k_t=1000.0, mu=0.3)
    sphere = Model(k1=0.0, k2=0.0, tangential="linear_history", k_t=1000.0, mu=0.3, inertia="sphere")
    assert disc.time_scale()[0] == pytest.approx(3000.0) and sphere.time_scale()[0] == pytest.approx(3500.0)
    assert Model(k1=0.0, k2=0.0, tangential="linear_history", k_t=1.0, mu=0.3).time_scale()[0] == 50.0  # k_r's
    rolling = Model(k1=0.0, k2=0.0, tangential="linear_history", k_t=1.0, mu=0.3, rolling="sds", k_roll=1e4,
                    mu_roll=0.1)  # fmt: skip
    assert rolling.time_scale()[0] == pytest.approx(5000.0) and "rolling spring" in rolling.time_scale()[2]
    with pytest.raises(InputError, match="tangential spring k_t = 1000"):
        taigran.load_scene("collide", [*(f"{k}={v}" for k, v in FRICTION.items()), "model.k_t=1000",
                                       "integrator.dt=5e-3"])  # fmt: skip


def test_the_oblique_impact_benchmark_follows_the_rigid_discs_where_they_slide(tmp_path, monkeypatch):
    """benchmarks/oblique_impact.py --quick, in this process (its figure is docs/oblique_impact.png): Chung & Ooi's
    normalised tangential rebound and spin against the incidence. Where rigid discs slide throughout, the stiff
    contact follows their line (measured 2026-12-24: within 0.021 in psi_out, 0.0022 in the spin, over psi_in up
    to 8.5) and the soft one less closely; below it the compliant contact sticks and sends the contact points
    back (psi_out < 0, Maw et al. 1976), never faster than they came."""
    script = Path(__file__).resolve().parent.parent / "benchmarks" / "oblique_impact.py"
    monkeypatch.setattr(sys, "path", list(sys.path))  # the script puts benchmarks/ first on it
    spec = importlib.util.spec_from_file_location("oblique_impact", script)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--quick", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "oblique_impact.json").read_text())
    miss, spin = res["sliding_branch_miss"], res["sliding_branch_spin_miss"]
    assert miss["stiff"] < 0.05 and spin["stiff"] < 0.005 and miss["soft"] > miss["stiff"]
    stiff = res["rows"]["stiff"]
    assert sum(r["rigid_psi_out"] > 0.5 for r in stiff) >= 2  # the sliding branch was sampled
    for r in stiff:
        if r["psi_in"] < 1.0:
            assert -1.01 * r["psi_in"] < r["psi_out"] < 0
    assert (tmp_path / "oblique_impact.png").stat().st_size > 10_000


@pytest.mark.parametrize("fmt", ["vtu", "lammps", "xyz"])
def test_trajectories_carry_each_grains_angle_and_angular_velocity(fmt, tmp_path, capsys):
    """With friction every format gets the angle and the angular velocity (vtu point data ``angle`` and
    ``angular_velocity``, LAMMPS ``omegax omegay omegaz d_angle`` as OVITO names them, extended XYZ ``omega`` and
    ``angle``), at full precision: the last frame's are the run's own; without friction the files are as before."""
    from taigran import scene

    sets = ["protocol.angle=30", "protocol.phases=1", *(f"{k}={v}" for k, v in FRICTION.items())]
    d = tmp_path / "traj"
    argv = ["collide", "--set", *sets, "--out", str(tmp_path / "out"), "--quiet", "--traj", str(d),
            "--traj-format", fmt, "--traj-every", "200"]  # fmt: skip
    assert scene.main(argv) == 0, capsys.readouterr().err
    omega_after = json.loads((tmp_path / "out" / "results.json").read_text())["omega_after"]
    last = sorted(d.glob("grains_*"))[-1]
    if fmt == "vtu":
        import meshio

        data = meshio.read(last).point_data
        omega, angle = data["angular_velocity"][:, 2], data["angle"]
    elif fmt == "xyz":
        import ase.io

        atoms = ase.io.read(last)
        omega, angle = atoms.arrays["omega"][:, 2], atoms.arrays["angle"]
    else:
        lines = last.read_text().splitlines()
        names = lines[8].split()[2:]
        table = np.array([[float(x) for x in row.split()] for row in lines[9:]])
        assert names[names.index("omegax") : names.index("omegax") + 4] == ["omegax", "omegay", "omegaz", "d_angle"]
        omega, angle = table[:, names.index("omegaz")], table[:, names.index("d_angle")]
    assert omega.tolist() == omega_after and np.all(angle > 0)  # both turned counter-clockwise


def test_frames_draw_each_turning_grains_orientation_and_colour_it_by_omega(tmp_path, capsys):
    """A turning grain gets a radius line at its angle; ``--color-by omega`` fills it on a scale symmetric about
    zero (both grains of a symmetric oblique collision spin alike: the top colour)."""
    from PIL import Image

    from taigran import render, scene

    x = np.array([[0.0, 0.0], [2.0, 0.0]])
    view = render.fit_view(render.bounds_of(x, 1.0), (300, 160))
    for angles, name in (([math.pi / 2, 0.0], "up"), (None, "none")):
        render.render_png(tmp_path / f"{name}.png", x, 1.0, [0, 0], size=(300, 160), view=view, angles=angles)
    up, none = (np.asarray(Image.open(tmp_path / f"{n}.png").convert("RGB")) for n in ("up", "none"))
    col, row = render.world_to_pixel(np.array([[0.0, 0.3]]), view)[0]  # on grain 0's line, pointing up
    line, fill = tuple(up[int(row), int(col)]), tuple(none[int(row), int(col)])
    assert line == tuple(render.ORIENTATION.to_bytes(3, "big")) and line != fill
    col, row = render.world_to_pixel(np.array([[2.0, 0.3]]), view)[0]  # grain 1's line points along x: not here
    assert tuple(up[int(row), int(col)]) == fill

    sets = ["protocol.angle=30", "protocol.phases=1", *(f"{k}={v}" for k, v in FRICTION.items())]
    argv = ["collide", "--set", *sets, "--out", str(tmp_path / "out"), "--quiet", "--frames", str(tmp_path / "f"),
            "--frame-every", "150", "--color-by", "omega"]  # fmt: skip
    assert scene.main(argv) == 0, capsys.readouterr().err
    last = np.asarray(Image.open(sorted((tmp_path / "f").glob("frame_*.png"))[-1]).convert("RGB"))
    top = tuple(int(render.colormap([1.0], 0.0, 1.0)[0]).to_bytes(3, "big"))
    assert np.any(np.all(last == top, axis=-1))


def _spinning_pair(dt: float, **over) -> Simulation:
    """The collide scene's pair at 40 degrees, grain 1 spinning at 3 to start: a relative spin to resist."""
    scene = _scene(40.0, **{"integrator.dt": dt, "model.rolling": "sds", "model.k_roll": 10.0,
                            "model.mu_roll": 0.1, **over})  # fmt: skip
    (spec,) = collision_specs(scene)
    return Simulation([dataclasses.replace(spec, angular_velocities=np.array([0.0, 3.0]))], dt=dt, scheme="verlet")


def test_rolling_resistance_resists_relative_spin_and_keeps_energy_and_angular_momentum():
    """``model.rolling = "sds"`` (a spring-dashpot-slider on the rolling displacement, LAMMPS's ``rolling sds``;
    benchmarks/lammps_peer.py finds LAMMPS's spins after to 4e-15): the spin grain 1 brings is resisted (its
    partner spun up less against it: measured 2026-12-24 -0.58 with rolling against -0.70 without), the angular
    momentum holds to round-off (the rolling torques are equal and opposite), and with nothing to dissipate
    (sticking, undamped) the energy, the rolling spring's included, to Verlet's second order (3.9999)."""
    sim = _spinning_pair(1e-3)
    before = _angular_momentum(sim)
    sim.advance(math.ceil(run_time(_scene(40.0)) / 1e-3))
    rolled = sim.angular_velocities()[0]
    assert abs(_angular_momentum(sim) - before) < 1e-13
    del sim
    gc.collect()
    sim = Simulation([dataclasses.replace(collision_specs(_scene(40.0))[0], angular_velocities=np.array([0.0, 3.0]))],
                     dt=1e-3, scheme="verlet")  # fmt: skip
    sim.advance(math.ceil(run_time(_scene(40.0)) / 1e-3))
    free = sim.angular_velocities()[0]
    del sim
    gc.collect()
    assert free[0] < rolled[0] < 0 and rolled[1] < free[1]  # less spin handed across, and kept
    errors = []
    for dt in (1e-3, 5e-4):
        sim = _spinning_pair(dt, **{"model.k_v": 0.0, "model.mu": 1e3, "model.mu_roll": 1e3})
        e0, worst, every = sim.diagnostics().energy[0], 0.0, round(0.01 / dt)
        for _ in range(25):
            sim.advance(every)
            worst = max(worst, abs(sim.diagnostics().energy[0] - e0))
        errors.append(worst)
        del sim
        gc.collect()
    assert 1e-8 < errors[1] < errors[0] < 1e-4 and 3.5 < errors[0] / errors[1] < 4.5


def test_initial_spins_without_a_tangential_law_are_refused():
    spec = dataclasses.replace(collision_specs(taigran.load_scene("collide"))[0], angular_velocities=np.ones(2))
    with pytest.raises(InputError, match="angular_velocities.*tangential law"):
        Simulation([spec], dt=1e-3)


def _cluster(**friction):
    """36 grains of a squeezed lattice, random velocities, the binding cut at 2.5 D: contacts form and break."""
    lat = taigran.Lattice(8, 5)
    rng = np.random.default_rng(3)
    model = Model(cutoff=2.5, tangential="linear_history", k_t=20.0, mu=0.3, **friction)
    return taigran.SystemSpec(lat.positions * 0.995, np.zeros(lat.n, int), model,
                              velocities=rng.normal(0.0, 0.3, (lat.n, 2)))  # fmt: skip


HELD_ANGLES = slice(0, 5)  # the grains of the first cluster whose angles are held (SystemSpec.hold_angle)


def _pair_of_clusters():
    """The cluster, its first grains' angles held, beside its mirror (velocities reversed): the two-system batch the
    grains-layout tests share, so that their kernels compile once."""
    spec = _cluster(rolling="sds", k_roll=5.0, mu_roll=0.05)
    held = np.zeros(spec.n, bool)
    held[HELD_ANGLES] = True
    mirror = dataclasses.replace(spec, velocities=-np.asarray(spec.velocities))
    return dataclasses.replace(spec, hold_angle=held), mirror


def test_the_grains_layout_with_friction_gives_the_fields_loops_bits_across_rebuilds_and_checkpoints():
    """The grains layout keeps each grain's contacts in slots by partner (engine.rotation.ContactSlots), so its
    neighbour-list rebuilds leave them alone; its forces, torques and slots are the fields loop's sums in grain
    order (by the half sweep, each contact once where both grains are inner and from both sides on a range's
    boundary, or by the gather), so the runs are the same to the bit, with rolling resistance too. The cluster
    runs beside a system capped early: it takes the steps it takes alone, to the bit (the half sweep carries a
    stopped system's state, spins and slots over unchanged). A checkpoint taken mid-run and restored in a new
    engine continues to the same bits."""
    from taigran.engine import GrainsEngine

    spec, other = _pair_of_clusters()
    fields = Simulation([spec], dt=1e-3, scheme="verlet")
    fields.advance(2000)
    want = fields.checkpoint()
    assert fields.layout == "batched"
    del fields
    gc.collect()
    for pair_loop in ("half", "gather"):  # each pair once (two index ranges here), or from both sides
        grains = GrainsEngine([other, spec], dt=1e-3, scheme="verlet", pair_loop=pair_loop, ranges=2)
        grains.set_step_cap([300, 10**9])
        grains.advance(900)
        half = grains.checkpoint()
        grains.advance(1100)
        assert grains.rebuilds >= 4 and grains.pair_loop == pair_loop and list(grains.steps) == [300, 2000]
        got = grains.checkpoint()
        for key in ("r", "rotation_theta"):
            assert np.array_equal(got[key][:, 1], want[key][:, 0]), key
        held = got["rotation_theta"][:, 1]
        assert not held[:, HELD_ANGLES].any() and np.abs(held[1, HELD_ANGLES.stop :]).max() > 0
        del grains
        gc.collect()
    again = GrainsEngine([other, spec], dt=1e-3, scheme="verlet")  # its own index ranges: the bits do not care
    again.restore(half)
    again.advance(1100)
    assert all(np.array_equal(again.checkpoint()[k], v) for k, v in got.items())
    # the residual: each grain's force or its torque over its radius, whichever is larger (checks.add_torque)
    residual = again.diagnostics().residual[1]  # (which evaluates the forces and torques at the state it reports)
    force, torque = np.linalg.norm(again.forces()[1], axis=1), np.abs(again.rot.torque.to_numpy()[1])
    assert residual == max(force.max(), (torque / 0.5).max())


def test_the_half_sweep_takes_each_contact_once_to_the_fields_loops_bits_with_gear5_and_no_rolling():
    """The half sweep evaluates each contact once, from the lower grain's slot, and pushes the partner's force,
    torque and next slot (``tangential_pair_force`` gives j's torque as j's own evaluation would): the fields
    loop's bits with Gear-5's six angle derivatives and the tangential law alone, in one index range, where every
    grain is inner and every contact is pushed (the test above, in two ranges, has boundary grains too)."""
    from taigran.engine import GrainsEngine

    spec = _cluster()
    fields = Simulation([spec], dt=1e-3, scheme="gear5")
    fields.advance(600)
    want = fields.checkpoint()
    del fields
    gc.collect()
    grains = GrainsEngine([spec], dt=1e-3, scheme="gear5", pair_loop="half", ranges=1)
    grains.advance(600)
    got = grains.checkpoint()
    assert grains.nl.inner.to_numpy()[: spec.n].all()  # one range: every grain inner, each contact pushed
    assert "rotation.slot_r" not in grains.nbytes() and "rotation.after_slot_r" not in grains.nbytes()  # no rolling
    assert grains.rebuilds >= 1 and np.abs(got["rotation_theta"][1]).max() > 1e-4  # omega dt: the grains turn
    for key in ("r", "rotation_theta"):
        assert np.array_equal(got[key], want[key]), key


def test_the_force_network_holds_the_tangential_forces_too():
    """``pair_forces`` (the trajectories' network, the bond lines, ``--color-by force``) adds each contact's
    tangential force from its stored displacements: summed over each grain's pairs it is the engine's own force
    on the grain, in both layouts (to round-off: another order of the same terms)."""
    from taigran.engine import GrainsEngine

    specs = _pair_of_clusters()
    for make in (lambda: Simulation(specs, dt=1e-3, scheme="verlet"),
                 lambda: GrainsEngine(specs, dt=1e-3, scheme="verlet", ranges=2)):  # fmt: skip
        sim = make()
        sim.advance(300)
        for b in range(2):
            ij, f = sim.pair_forces(b)
            total = np.zeros((specs[b].n, 2))
            np.add.at(total, ij[:, 0], f)
            np.add.at(total, ij[:, 1], -f)
            assert np.abs(sim.angular_velocities()[b]).max() > 1e-2  # the contacts grip: a tangential part
            assert np.abs(total - sim.forces()[b]).max() < 1e-12 * np.abs(f).max()
        del sim
        gc.collect()


@pytest.mark.parametrize("pair_loop", ["half", "gather"])
def test_the_grains_layout_refuses_more_contacts_than_its_slots(pair_loop):
    """Nine grains pressed onto one, the rest of the cluster far off: a slot too few, in either pair loop. (The
    clusters' own model and batch: the engine runs the kernels the tests above compiled.)"""
    from taigran.engine import GrainsEngine

    spec, other = _pair_of_clusters()
    x = np.array(spec.positions) + 100.0
    x[0] = 0.0
    x[1:10] = [[0.85 * math.cos(2 * math.pi * k / 9), 0.85 * math.sin(2 * math.pi * k / 9)] for k in range(9)]
    crowded = dataclasses.replace(spec, positions=x, velocities=None)
    engine = GrainsEngine([crowded, other], dt=1e-3, scheme="verlet", ranges=2, energy_guard=None,
                          overlap_limit=0.9, pair_loop=pair_loop)  # fmt: skip
    with pytest.raises(InputError, match=r"at most 8 contacts a grain.*grain 0 of system 0"):
        engine.advance(1)


def test_a_frictional_run_that_blows_up_stops_with_exit_3_naming_the_tangential_spring(tmp_path, capsys):
    """A tangential spring far too stiff for dt, the advisor switched off: the run diverges (exit 3), and the
    message measures dt against the contact time the tangential spring sets, and says so."""
    from taigran import scene

    sets = ["protocol.angle=30", "protocol.phases=1", "model.tangential=linear_history", "model.k_t=1e6",
            "model.mu=1e6", "integrator.dt_check=off"]  # fmt: skip
    assert scene.main(["collide", "--set", *sets, "--out", str(tmp_path / "out"), "--quiet"]) == 3
    err = capsys.readouterr().err
    assert "diverged" in err and "omega from k = 3e+06 (the tangential spring k_t = 1e+06" in err


def test_a_fields_loop_batch_whose_pair_displacements_cannot_fit_is_refused_before_work(monkeypatch):
    """The fields loop keeps each ordered pair's tangential and rolling displacements (N^2 a system): a batch
    past the memory available is refused with one line and the figures, before its State is made; the fields of
    an engine that is gone, which the next engine of their shape reuses, are not counted twice."""
    from taigran import estimate
    from taigran.engine.rotation import check_dense_memory, dense_bytes

    assert dense_bytes(2, 100) == 2 * dense_bytes(2, 100, rolls=False) == 2 * 100 * 100 * 2 * 8  # two reals a pair
    with pytest.raises(InputError, match=r"dense rows fit.*2 x 100\^2 pairs, ~320 kB, and 100 kB is available"):
        check_dense_memory(2, 100, "linear_history", available=(1e5, "a test"))
    check_dense_memory(2, 100, "linear_history", available=(4e5, "a test"))  # it fits: nothing said
    specs = [_cluster()] * 3  # a batch shape no other test here makes

    def tiny():
        return 1e4, "a test"

    monkeypatch.setattr(estimate, "available_memory", tiny)
    with pytest.raises(InputError, match=r"model\.tangential = 'linear_history'.*3 x \d+\^2 pairs.*GrainsEngine"):
        Simulation(specs, dt=1e-3, scheme="verlet")
    monkeypatch.undo()
    sim = Simulation(specs, dt=1e-3, scheme="verlet")
    del sim
    gc.collect()
    monkeypatch.setattr(estimate, "available_memory", tiny)
    Simulation(specs, dt=1e-3, scheme="verlet")  # the gone engine's fields, reused: no new memory
