"""Hertz contacts (``[model] normal = "hertz"``) with the viscoelastic dashpot: the law against its closed form
and an independent NumPy sum, the same bits in every loop layout, FIRE, and the strain experiment.

The engines compared run one at a time (small_systems.apart) on one batch shape, so they share one State and the
kernels compiled for it.
"""

import math

import numpy as np
import pytest
from small_systems import apart, record
from small_systems import cluster as _cluster

import taigran
from taigran.engine import Fire, GrainsEngine, SettleCriteria, Simulation
from taigran.engine.systems import SYS
from taigran.engine.threads import ThreadsEngine
from taigran.errors import InputError
from taigran.model import Model
from taigran.physics.contact.normal import HERTZ_CONTACT_FACTOR
from taigran.protocols.collide import collide

E_MOD, NU = 1e4, 0.3
K_HERTZ = 4.0 / 3.0 * E_MOD / (2.0 * (1.0 - NU**2)) * math.sqrt(0.25)  # (4/3) E* sqrt(R*), R* = D / 4
HERTZ = Model(k1=2e-2, k2=1e-3, b=(1, 2, 1), cutoff=2.5, normal="hertz", youngs_modulus=E_MOD, poisson_ratio=NU,
              damping="viscoelastic", k_v=3.0)  # fmt: skip
B, N = 8, 15  # the wide lane group: every engine below on one State
COUNTERS = [SYS["status"], SYS["steps"]]


def test_the_hertz_stiffness_follows_from_the_youngs_modulus():
    assert HERTZ.normal_stiffness == pytest.approx(K_HERTZ, rel=1e-15)
    assert Model(normal="hertz", k_r=123.0).normal_stiffness == 123.0  # no modulus: k_r is k itself
    # The Hertz contact time over xi_max / v is 2 * integral_0^1 (1 - x^(5/2))^(-1/2) dx (energy conservation:
    # dxi/dt = v sqrt(1 - (xi / xi_max)^(5/2))); by quadrature (x = 1 - t^2 takes the end's singularity away)
    # against the closed form the code uses, (4/5) B(2/5, 1/2).
    t, w = np.polynomial.legendre.leggauss(60)
    t, w = (t + 1) / 2, w / 2
    quadrature = 2 * np.sum(w * 2 * t / np.sqrt(1 - (1 - t * t) ** 2.5))
    assert HERTZ_CONTACT_FACTOR == pytest.approx(quadrature, rel=1e-12)


@pytest.mark.parametrize(
    "fields, valid",
    [
        ({"youngs_modulus": 1e4, "poisson_ratio": 0.3}, 'unset unless model.normal = "hertz"'),
        ({"normal": "hertz", "youngs_modulus": 1e4}, "set together with model.youngs_modulus"),
        ({"normal": "hertz", "youngs_modulus": 1e4, "poisson_ratio": 0.5001}, "above -1, at most 0.5"),
        ({"normal": "hertz", "youngs_modulus": 0.0, "poisson_ratio": 0.3}, "> 0"),
        ({"damping": "tsuji"}, "one of 'constant'"),
    ],
)
def test_bad_hertz_fields_are_refused_with_one_line(fields, valid):
    with pytest.raises(InputError, match=valid):
        Model(**fields)


def numpy_forces(x, v, types, model):
    """Independent sum: F = (k xi^(3/2) + c sqrt(xi) dxi/dt) n in contact, k_ij b_i b_j / r^2 within rc."""
    bb = np.asarray(model.b, float)
    kbb = (model.k_table() * np.outer(bb, bb))[types[:, None], types[None, :]]
    rij = x[:, None] - x[None]
    d = np.sqrt((rij**2).sum(-1))
    np.fill_diagonal(d, np.inf)
    n = rij / d[..., None]
    xi = np.clip(1.0 - d, 0.0, None)
    xi_dot = -((v[:, None] - v[None]) * n).sum(-1)
    contact = np.where(d < 1.0, K_HERTZ * xi**1.5 + model.k_v * np.sqrt(xi) * xi_dot, 0.0)
    binding = np.where(d < model.cutoff, -kbb / d**2, 0.0)
    return ((contact + binding)[..., None] * n).sum(1)


def _specs(model=HERTZ):
    return [_cluster(N, 40 + seed, model) for seed in range(B)]


def _maker(name, specs, **kw):
    def make():
        return {
            "batched": lambda: Simulation(specs, registers=False, **kw),
            "registers": lambda: Simulation(specs, kernel="registers", **kw),
            "lanes": lambda: Simulation(specs, kernel="lanes", **kw),
            "pairs": lambda: Simulation(specs, kernel="pairs", **kw),
            "threads": lambda: ThreadsEngine(specs, **kw),
            "grains": lambda: GrainsEngine(specs, unroll=2, **kw),
        }[name]()

    return make


LAYOUTS = ("batched", "registers", "lanes", "threads", "grains", "pairs")


def test_every_layout_gives_the_hertz_force_and_the_same_bits():
    specs = _specs()
    crit = SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=100, energy_rise=math.inf)

    def run(sim):
        f0, v0 = sim.forces(), sim.velocities()  # held coordinates start at rest
        e0 = sim.diagnostics().energy
        sim.advance(700, crit)
        sim.advance(800, crit)
        return record(sim) | {"f0": f0, "v0": v0, "e0": e0, "e1": sim.diagnostics().energy}

    recs = dict(zip(LAYOUTS, apart([_maker(n, specs, dt=1e-3) for n in LAYOUTS], run), strict=True))
    touching = 0
    for k, s in enumerate(specs):
        want = numpy_forces(s.positions, recs["batched"]["v0"][k], s.types, HERTZ)
        np.testing.assert_allclose(recs["batched"]["f0"][k], want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
        d = np.sqrt(((s.positions[:, None] - s.positions[None]) ** 2).sum(-1))
        touching += int(((d < 1.0) & (d > 0)).sum())
    assert touching > 0, "no pair in contact: the Hertz law would go untested"
    ref = recs["registers"]
    for name in LAYOUTS:
        r = recs[name]
        np.testing.assert_array_equal(r["derivatives"], ref["derivatives"], err_msg=name)
        np.testing.assert_array_equal(r["f0"], ref["f0"], err_msg=name)
        np.testing.assert_array_equal(r["sys"][:, COUNTERS], ref["sys"][:, COUNTERS], err_msg=name)
        # the viscoelastic dashpot takes energy out where grains touch; the others keep theirs to Gear-5's error
        assert np.all(r["e1"] <= r["e0"] + 1e-6 * np.abs(r["e0"]).max()) and (r["e0"] - r["e1"]).max() > 0.1, name
    assert recs["lanes"]["kernel"] == "lanes" and recs["pairs"]["kernel"] == "pairs"
    np.testing.assert_array_equal(recs["lanes"]["energy"], ref["energy"])  # the energy checks' own numbers


def numpy_potential(x, types, model):
    """Independent sum over pairs: (2/5) k xi^(5/2) in contact, -k_ij b_i b_j (1/r - 1/rc) within rc."""
    bb = np.asarray(model.b, float)
    kbb = (model.k_table() * np.outer(bb, bb))[types[:, None], types[None, :]]
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    iu = np.triu_indices(len(x), 1)
    d, kbb = d[iu], kbb[iu]
    xi = np.clip(1.0 - d, 0.0, None)
    return float((0.4 * K_HERTZ * xi**2.5).sum() + np.where(d < model.cutoff, -kbb / d + kbb / model.cutoff, 0).sum())


def test_undamped_hertz_reports_and_conserves_its_energy():
    from dataclasses import replace

    model = replace(HERTZ, k_v=0.0)
    specs = [_cluster(N, 40 + seed, model) for seed in range(B)]
    sim = Simulation(specs, dt=5e-4)
    e0 = sim.diagnostics()
    want = [numpy_potential(s.positions, s.types, model) for s in specs]
    np.testing.assert_allclose(e0.potential, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    sim.advance(4000)
    # Gear-5 loses orders at a Hertz contact's onset (F'' ~ xi^(-1/2)): the drift falls with dt, 8.8e-6 here
    # (2.9e-6 of the largest energy, 3.09); the paper's spring energy in place of Hertz's, 0.5 k xi^2 against
    # 0.4 k xi^(5/2), would be ~4x a contact's energy at xi = 0.08
    scale = np.abs(e0.energy).max()
    assert np.abs(sim.diagnostics().energy - e0.energy).max() < 1e-5 * scale


def test_fire_settles_a_hertz_cluster():
    fire = Fire(Simulation(_specs(), dt=1e-3), dt_start=1e-3, dt_max=5e-3, force_tol=1e-9)
    fire.run(max_iter=200000, force_tol=1e-9)
    assert fire.converged.all() and fire.sim.diagnostics().residual.max() < 1e-9


@pytest.mark.parametrize("speed", [0.1, 1.0, 3.0])
def test_the_undamped_collision_meets_hertzs_closed_form(speed):
    """Contact time 2.9433 xi_max / v, xi_max = (5 m_eff v^2 / (4 k))^(2/5), e = 1: Gear-5 at dt = 1e-3 (74 to 145
    steps a contact), the contact time to 1e-5 in every contact-onset phase, e to 1e-5 over the phases (a single
    phase's e is within 1.1e-5 at speed 1: the onset lands anywhere within a step)."""
    r = collide(taigran.load_scene("collide_hertz", [f"protocol.speed={speed}"]))
    xi_max = (5 * 0.5 * speed**2 / (4 * K_HERTZ)) ** 0.4
    assert r.contact_time_analytic == pytest.approx(HERTZ_CONTACT_FACTOR * xi_max / speed, rel=1e-14)
    assert r.restitution_analytic == 1.0
    assert np.abs(np.array(r.contact_time_each) / r.contact_time_analytic - 1).max() < 1e-5
    assert abs(r.contact_time / r.contact_time_analytic - 1) < 1e-5 and abs(r.restitution - 1.0) < 1e-5
    assert np.abs(np.array(r.restitution_each) - 1.0).max() < 3e-5


def test_the_viscoelastic_restitution_falls_with_speed():
    """Kuwabara-Kono: 1 - e grows as v^(1/5) (no closed form; benchmarks/lammps_peer.py checks the numbers)."""
    loss = []
    for speed in (0.1, 3.0):
        scene = taigran.load_scene("collide_hertz", [f"protocol.speed={speed}", "model.damping=viscoelastic",
                                                     "model.k_v=1.0"])  # fmt: skip
        r = collide(scene)
        assert r.restitution_analytic is None and r.contact_time_analytic is None
        loss.append(1.0 - r.restitution)
    assert 0 < loss[0] < loss[1]
    assert loss[1] / loss[0] == pytest.approx(30**0.2, rel=0.05)


def test_the_time_step_is_judged_at_the_hertz_contacts_stiffest():
    with pytest.raises(InputError, match=r"dF/dxi at an overlap of 0.1 D"):
        taigran.load_scene("strain_hertz", ["integrator.dt=1e-2"])


def test_the_strain_experiment_runs_with_hertz_contacts():
    md = taigran.run_scene("strain_hertz", write=False).result
    fire = taigran.run_scene("strain_hertz", {"protocol.settle": "fire"}, write=False).result
    assert all(md.settled) and all(fire.settled)
    np.testing.assert_allclose(fire.F, md.F, rtol=2e-5, atol=2e-5 * np.abs(md.F).max())
    # Hertz stiffens under compression: F(L) is no line, but close to one over strains of 1e-4
    assert md.Y1 > 0 and 0.999 < md.r2 < 1.0 and md.fits[0]["regime"] == "contact"
