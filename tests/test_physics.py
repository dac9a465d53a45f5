"""Physics checked against physics: pair laws, conservation, analytic collisions, convergence order."""

import math

import numpy as np
import pytest
import taichi as ti

import taigran
from taigran.engine import HOLD_X, Simulation, SystemSpec
from taigran.errors import InputError
from taigran.integrators import gear5
from taigran.model import N_TYPES, A, E, I, Model, collision_analytic, k_table
from taigran.physics.law import PairLaw
from taigran.physics.pair import binding_force, contact_force

# ------------------------------------------------------------------ pair laws
PAPER_LAW = PairLaw()  # linear spring, constant dashpot, binding


@ti.kernel
def _contact(
    rij: ti.types.vector(2, ti.f64), vij: ti.types.vector(2, ti.f64), reach: ti.f64, k_r: ti.f64, k_v: ti.f64
) -> ti.types.vector(2, ti.f64):
    return contact_force(rij, vij, rij.norm(), reach, k_r, k_v, PAPER_LAW)


@ti.kernel
def _binding(rij: ti.types.vector(2, ti.f64), kbb: ti.f64) -> ti.types.vector(2, ti.f64):
    return binding_force(rij, rij.norm(), kbb)


def test_contact_spring_pushes_apart_by_hand_value():
    # grains 0.9 apart with reach 1: overlap 0.1, spring 50 * 0.1 = 5 along +x on i
    f = _contact(ti.Vector([0.9, 0.0]), ti.Vector([0.0, 0.0]), 1.0, 50.0, 0.5)
    assert f[0] == pytest.approx(5.0, rel=1e-14) and f[1] == 0.0


def test_dashpot_opposes_approach_and_separation():
    n = np.array([0.6, 0.8])
    r = 0.95 * n
    approach = _contact(ti.Vector(r), ti.Vector(-2.0 * n), 1.0, 50.0, 0.5)  # v_i - v_j against n
    separate = _contact(ti.Vector(r), ti.Vector(2.0 * n), 1.0, 50.0, 0.5)
    spring = 50.0 * 0.05
    np.testing.assert_allclose(approach.to_numpy(), (spring + 0.5 * 2.0) * n, rtol=1e-13)
    np.testing.assert_allclose(separate.to_numpy(), (spring - 0.5 * 2.0) * n, rtol=1e-13)


def test_no_contact_force_without_overlap():
    f = _contact(ti.Vector([1.2, 0.3]), ti.Vector([-5.0, 0.0]), 1.0, 50.0, 0.5)
    assert f.to_numpy().tolist() == [0.0, 0.0]


def test_binding_attracts_with_inverse_square():
    # i at +x from j at distance 2: force on i points to -x, magnitude kbb / 4
    f = _binding(ti.Vector([2.0, 0.0]), 0.01)
    np.testing.assert_allclose(f.to_numpy(), [-0.0025, 0.0], rtol=1e-14)
    g = _binding(ti.Vector([0.0, -3.0]), 0.09)
    np.testing.assert_allclose(g.to_numpy(), [0.0, 0.01], rtol=1e-14)


def test_k_table_is_symmetric_and_selective():
    t = k_table(1e-2, 1e-5, 7.0)
    assert np.array_equal(t, t.T)
    assert t[A, A] == t[A, E] == t[A, I] == t[I, E] == 1e-2
    assert t[I, I] == 1e-5 and t[E, E] == 7.0
    assert Model().k_table()[E, E] == 1e-2  # E like A by default
    assert Model(k_EE=0.0).k_table()[E, E] == 0.0


# The two-grain systems here are one shape (1 system of 2 grains) and, but for Verlet's orbit, one set of compile-time
# choices (Gear-5, binding on, no dashpot): the pair tests' grains never touch, so their models leave the dashpot out.
def _pair_sim(types, distance, model):
    x = np.array([[0.0, 0.0], [distance, 0.0]])
    return Simulation([SystemSpec(x, np.array(types), model)], dt=1e-3)


def test_zero_k_pair_feels_no_binding():
    model = Model(k1=1e-2, k2=0.0, k_v=0.0)
    assert np.all(_pair_sim([I, I], 2.0, model).forces() == 0.0)  # k_II = 0
    f = _pair_sim([A, I], 2.0, model).forces()[0]
    np.testing.assert_allclose(f, [[1e-2 / 4, 0.0], [-1e-2 / 4, 0.0]], rtol=1e-14)


def test_b_multiplies_binding():
    model = Model(k1=1e-2, b=(2, 1, 3), k_v=0.0)
    f = _pair_sim([A, I], 2.0, model).forces()[0]
    np.testing.assert_allclose(f[0], [6 * 1e-2 / 4, 0.0], rtol=1e-14)


# --------------------------------------------------------- many-grain systems
# 15 grains, the paper's strip's size: the clusters alone and the strip alone (the batching test) are one shape.
def _random_cluster(n=15, seed=1, k_v=0.5, k1=1e-2, spread=2.6):
    rng = np.random.default_rng(seed)
    pts = []
    while len(pts) < n:
        p = rng.uniform(-spread, spread, 2)
        if all(np.linalg.norm(p - q) > 0.92 for q in pts):
            pts.append(p)
    types = rng.integers(0, 3, n).astype(np.int32)
    vel = rng.normal(0, 0.05, (n, 2))
    return SystemSpec(np.array(pts), types, Model(k1=k1, k2=1e-3, k_v=k_v), velocities=vel)


def test_newtons_third_law_net_force_zero():
    f = Simulation([_random_cluster()], dt=1e-3).forces()[0]
    assert np.abs(f.sum(axis=0)).max() < 1e-15 * max(1.0, np.abs(f).max()) * len(f)
    assert np.abs(f).max() > 1e-3  # the configuration does have contacts


def test_momentum_is_conserved():
    # 12 grains, the size of tests/test_reference.py's dense cluster: on Vulkan (tests/test_vulkan_physics.py)
    # the register loop compiled for that cluster steps this one too (~7 s of lavapipe compile less)
    spec = _random_cluster(n=12)
    sim = Simulation([spec], dt=1e-3)
    p0 = (spec.model.mass * spec.velocities).sum(axis=0)
    sim.advance(5000)
    p1 = spec.model.mass * sim.velocities()[0].sum(axis=0)
    np.testing.assert_allclose(p1, p0, atol=1e-13)


@pytest.mark.parametrize("scheme, tol", [("gear5", 2e-6), ("verlet", 2e-5)])
def test_energy_is_conserved_without_dashpot(scheme, tol):
    # Relative drift of the total energy over 10^4 steps of a colliding, binding cluster.
    spec = _random_cluster(k_v=0.0, k1=0.05)
    sim = Simulation([spec], dt=1e-3, scheme=scheme)
    e0 = sim.diagnostics().energy[0]
    worst = 0.0
    for _ in range(10):
        sim.advance(1000)
        d = sim.diagnostics()
        worst = max(worst, abs(d.energy[0] - e0))
    scale = abs(d.kinetic[0]) + abs(d.potential[0])
    assert worst / scale < tol
    assert d.max_overlap[0] > 0 or d.kinetic[0] > 0


def test_dashpot_dissipates():
    sim = Simulation([_random_cluster(k_v=0.5, k1=0.05)], dt=1e-3)
    e0 = sim.diagnostics().energy[0]
    sim.advance(10000)
    assert sim.diagnostics().energy[0] < e0


def test_held_coordinates_do_not_move():
    spec = _random_cluster()
    spec.hold = np.zeros(len(spec.positions), np.int32)
    spec.hold[:3] = HOLD_X
    sim = Simulation([spec], dt=1e-3)
    sim.advance(3000)
    x = sim.positions()[0]
    assert np.array_equal(x[:3, 0], spec.positions[:3, 0])
    assert np.all(x[:3, 1] != spec.positions[:3, 1])


# ------------------------------------------------------------------ integrator
def test_pascal_matrix_and_gear_coefficients():
    P = gear5.pascal_matrix()
    assert P.shape == (6, 6)
    assert P[0].tolist() == [1, 1, 1, 1, 1, 1]
    assert P[1].tolist() == [0, 1, 2, 3, 4, 5]
    assert P[2].tolist() == [0, 0, 1, 3, 6, 10]
    assert P[5].tolist() == [0, 0, 0, 0, 0, 1]
    assert np.allclose(np.tril(P, -1), 0)
    assert gear5.corrector(True) == (3 / 16, 251 / 360, 1.0, 11 / 18, 1 / 6, 1 / 60)
    assert gear5.corrector(False)[0] == 3 / 20


def test_gear_predictor_is_the_pascal_matrix():
    rng = np.random.default_rng(3)
    # Two I grains 100 D apart with k_II = 0 (the orbits' model and shape): neither feels a force
    model = Model(k1=1.0, k2=0.0, k_v=0.0)
    spec = SystemSpec(np.array([[0.0, 0.0], [100.0, 0.0]]), np.array([I, I]), model)
    sim = Simulation([spec], dt=1e-3, energy_guard=None)  # the random state below has energy from nowhere
    r = rng.normal(size=(6, 1, 2, 2))
    r[0, 0, 1, 0] += 100.0  # the grains stay apart
    sim.set_derivatives(r)
    sim.advance(1)  # a grain that feels no force: the corrector moves r_n by -c_n r_2^p
    pred = np.einsum("nm,mbid->nbid", gear5.pascal_matrix(), r)
    c = np.array(gear5.corrector(False))  # the model has no dashpot
    expect = pred - c[:, None, None, None] * pred[2]
    np.testing.assert_allclose(sim.derivatives(), expect, rtol=1e-13, atol=1e-14)


def _orbit_error(scheme, dts, T=3.0):
    model = Model(k1=1.0, k2=0.0, k_v=0.0)
    x = np.array([[-0.75, 0.0], [0.75, 0.0]])
    v = np.array([[0.0, -0.55], [0.0, 0.55]])  # bound, eccentric, never touching (closest ~1.26 D)

    def final(dt):
        # The grains never touch: no contact for the time-step advisor to protect.
        sim = Simulation([SystemSpec(x, np.array([A, A]), model, velocities=v)], dt=dt, scheme=scheme, dt_check="off")
        sim.advance(int(round(T / dt)))
        return sim.positions()[0]

    ref = final(dts[-1] / 16)
    return np.array([np.abs(final(dt) - ref).max() for dt in dts])


def _order(dts, errs):
    return np.polyfit(np.log(dts), np.log(errs), 1)[0]


def test_gear5_convergence_order_on_smooth_orbit():
    dts = np.array([0.1, 0.05, 0.025])
    errs = _orbit_error("gear5", dts)
    assert errs[-1] > 1e-12  # above round-off, so the slope is the method's
    assert _order(dts, errs) >= 4.5


def test_verlet_convergence_order_is_two():
    dts = np.array([0.04, 0.02, 0.01])
    assert abs(_order(dts, _orbit_error("verlet", dts)) - 2.0) < 0.1


def test_gear_start_up_matters():
    # Consistent higher derivatives: the first step from the start-up is as accurate as later ones.
    model = Model(k1=1.0, k2=0.0, k_v=0.0)
    x = np.array([[-0.75, 0.0], [0.75, 0.0]])
    v = np.array([[0.0, -0.55], [0.0, 0.55]])
    sim = Simulation([SystemSpec(x, np.array([A, A]), model, velocities=v)], dt=0.05, dt_check="off")
    r = sim.derivatives()
    assert np.abs(r[3]).max() > 0 and np.abs(r[5]).max() > 0


# ------------------------------------------------------------------ collisions
@pytest.mark.parametrize("scheme", ["gear5", "verlet"])
def test_collision_matches_analytic_restitution_and_contact_time(scheme):
    rec = taigran.run_scene("collide", {"integrator.scheme": scheme, "protocol.phases": 16}, write=False)
    r = rec.result
    exact = collision_analytic(50.0, 0.5, 1.0, 1.0)
    assert exact.restitution == pytest.approx(0.854468, abs=1e-6)
    # the dashpot jumps at onset and release: fixed steps give an O(dt) error in e,
    # whose sign depends on the onset phase; averaged over phases it nearly cancels
    assert abs(r.restitution - exact.restitution) < 2e-4
    assert max(abs(e - exact.restitution) for e in r.restitution_each) < 1e-3
    rel_tc = abs(r.contact_time - exact.contact_time) / exact.contact_time
    if scheme == "gear5":
        assert rel_tc < 1e-6
    else:
        assert 1e-5 < rel_tc < 1e-3  # Verlet's contact time is visibly worse


def test_head_on_the_velocities_after_are_along_the_line_and_there_is_no_tangential_restitution():
    r = taigran.run_scene("collide", {"protocol.phases": 16}, write=False).result
    assert r.angle == 0.0 and r.restitution_tangential is None
    (v0x, v0y), (v1x, v1y) = r.v_after
    assert v0y == v1y == 0.0 and v0x == -v1x and v1x - v0x == pytest.approx(r.restitution, rel=1e-12)
    assert r.v_after_contact_frame == [[v0x, 0.0], [v1x, 0.0]]


def _oblique(angle: float, **over):
    sets = {"protocol.angle": angle, "protocol.phases": 16, "model.k_v": 0.0, **over}
    return taigran.run_scene("collide", sets, write=False).result


@pytest.mark.parametrize("angle", [5.0, 30.0, 80.0])
def test_an_oblique_collision_without_friction_keeps_momentum_and_energy_and_tends_to_the_hard_disc_limit(angle):
    """No friction, no dashpot: the pair force is central and elastic, so momentum stays zero (the law's exact
    antisymmetry: to the bit) and the relative speed stays 1 (to the scheme's error). The line of centres turns
    while the grains touch, by about the tangential speed times the contact time over D, so the first-touch
    frame's restitutions miss the rigid discs' e_n = 1, e_t = -1 by an amount that falls as 1 / sqrt(k_r): a
    contact 1000 times stiffer misses by ~32 times less (measured 21-36 here, 2026-12-24)."""
    miss = []
    for over in ({}, {"model.k_r": 5e4, "integrator.dt": 1e-4}):
        r = _oblique(angle, **over)
        v0, v1 = np.array(r.v_after)
        assert np.array_equal(v0, -v1)
        assert np.linalg.norm(v1 - v0) == pytest.approx(1.0, abs=1e-6)
        miss.append(abs(r.restitution - 1.0) + abs(r.restitution_tangential + 1.0))
    soft, stiff = miss
    assert soft > 0.2 and stiff < soft / 15


@pytest.mark.parametrize("angle", [-5, 90, 120])
def test_an_angle_outside_0_to_90_degrees_is_refused(angle):
    with pytest.raises(InputError, match="protocol.angle"):
        taigran.load_scene("collide", [f"protocol.angle={angle}"])


# -------------------------------------------------------------------- batching
def test_system_in_a_batch_gives_the_same_bits_as_alone():
    lat = taigran.Lattice()
    strip = SystemSpec(
        lat.positions * [1.0003, 1.0],
        taigran.parse_config("000 10 100 10 000 00", lat),
        Model(),
        hold=np.where(lat.left | lat.right, HOLD_X, 0),
    )
    others = [_random_cluster(n=15, seed=s) for s in (4, 5, 6)]
    alone = Simulation([strip], dt=1e-3)
    batch = Simulation([others[0], strip, others[1], others[2]], dt=[1e-3, 1e-3, 5e-4, 2e-3])
    alone.advance(2000)
    batch.advance(2000)
    assert np.array_equal(alone.derivatives()[:, 0], batch.derivatives()[:, 1])


def test_results_are_bit_identical_across_runs():
    # one engine after the other (a second one alive at once would compile every kernel again for its State)
    runs = []
    for _ in range(2):
        sim = Simulation([_random_cluster()], dt=1e-3)
        sim.advance(3000)
        runs.append(sim.derivatives())
        del sim
    assert np.array_equal(runs[0], runs[1])


def test_time_step_is_per_system():
    spec = _random_cluster()
    # four systems: the batching test's shape
    sim = Simulation([spec] * 4, dt=[1e-3, 2e-3, 5e-4, 1e-3])
    sim.advance(100)
    d = sim.diagnostics()
    assert d.time.tolist() == pytest.approx([0.1, 0.2, 0.05, 0.1])
    assert math.isclose(sim.dts[1], 2e-3)


def test_a_grain_type_past_the_k_table_is_refused_before_work():
    """A type code is an index into the k_ij table: one past it would read memory beyond it in a kernel."""
    x = np.array([[0.0, 0.0], [2.0, 0.0]])
    for bad in (N_TYPES, -1):
        why = r"types = \[0, -?\d\] is not valid: 2 grain types of system 0, each 0\.\.2 \(A, E, I\)"
        with pytest.raises(InputError, match=why):
            Simulation([SystemSpec(x, np.array([A, bad], np.int32), Model())], dt=1e-3)
    assert k_table(1.0, 2.0, 3.0).shape == (N_TYPES, N_TYPES)


def test_unequal_grains_collide_at_their_own_contact_distance_with_their_own_masses():
    """Grains of diameters 1 and 2, masses 1 and 4 (SystemSpec.diameters, .masses), 0.1 D apart at relative speed 1
    without a dashpot: they touch at (1 + 2) / 2 = 1.5, stay in contact pi sqrt(m_eff / k_r) with m_eff = 4/5, and
    part with the elastic velocities -0.6 and 0.4, so that at t = 1 the centres are 2.4 - t_c apart."""
    model = Model(k2=0.0, k_v=0.0)  # I-I: no binding; the two-grain shape and choices of the pair tests above
    spec = SystemSpec(np.array([[0.0, 0.0], [1.6, 0.0]]), np.array([I, I]), model,
                      velocities=np.array([[1.0, 0.0], [0.0, 0.0]]), diameters=np.array([1.0, 2.0]),
                      masses=np.array([1.0, 4.0]))  # fmt: skip
    sim = Simulation([spec], dt=1e-3)
    sim.advance(1000)
    x, v = sim.positions()[0], sim.velocities()[0]
    t_c = collision_analytic(model.k_r, 0.0, 1.0, 4.0).contact_time
    assert t_c == pytest.approx(math.pi * math.sqrt(0.8 / 50.0), rel=1e-12)
    # the contact's onset and release fall between steps: Gear-5's error there is second order in dt (4e-6 here,
    # 7e-7 at dt = 5e-4); equal masses would give t_c = 0.314, a contact at 1 D a gap of 1.4 - t_c
    assert x[1, 0] - x[0, 0] == pytest.approx(2.4 - t_c, abs=2e-5)
    np.testing.assert_allclose(v[:, 0], [-0.6, 0.4], atol=2e-5)
    assert v[0, 0] + 4.0 * v[1, 0] == pytest.approx(1.0, abs=1e-14)  # momentum with the grains' own masses


def test_a_bad_diameter_or_mass_is_refused_before_work():
    x = np.array([[0.0, 0.0], [2.0, 0.0]])
    for field, bad in (("diameters", [1.0, 0.0]), ("masses", [1.0, float("nan")]), ("diameters", [1.0])):
        with pytest.raises(InputError, match=rf"{field} = .* is not valid: 2 finite values > 0, one per grain"):
            Simulation([SystemSpec(x, np.array([A, A]), Model(), **{field: np.array(bad)})], dt=1e-3)
    light = SystemSpec(x, np.array([A, A]), Model(), masses=np.array([1.0, 1e-4]))  # omega dt = 1 for the light one
    with pytest.raises(InputError, match=r"integrator.dt = 0.001 is not valid: .* m = 0.0001 gives omega dt = 1"):
        Simulation([light], dt=1e-3)
    for d in ([1.0, 1.5], [1.5, 1.5]):  # Hertz's stiffness is set for two grains of model.diameter
        unequal = SystemSpec(x, np.array([A, A]), Model(normal="hertz"), diameters=np.array(d))
        with pytest.raises(InputError, match=r'model.normal = .?hertz.? is not valid: "linear" for grains of diam'):
            Simulation([unequal], dt=1e-3)
