"""taigran's Simulation against the independent NumPy oracle, benchmarks/reference_numpy.py.

Both integrators, 1000 steps, on the paper's strained strip with binding, a head-on collision
through contact, a random dense cluster with dashpot, and a mixed batch. Tolerances are 1e-12 in
the units that make sense for each quantity:

* positions and velocities: absolute (unit grains, unit masses, speeds below 1);
* energies: relative to the system's energy scale |KE| + |PE| (a nearly settled strip has KE ~ 5e-5,
  whose rounding-level error is not small relative to itself but is against the energy budget);
* forces (f_left, f_right, residual): absolute 1e-12 k_r D, the force error that a position error of
  1e-12 D causes through the contact stiffness.
"""

import importlib.util
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import taigran.backend
from taigran.engine import CLAMP, FREE, HOLD_X, LEFT_END, NOT_END, RIGHT_END, Simulation, SystemSpec
from taigran.lattice import Lattice, parse_config
from taigran.model import A, E, I, Model

TOL = 1e-12
STEPS = 1000
CHECKS = 4  # compare at 250, 500, 750 and 1000 steps
SCHEMES = ("gear5", "verlet")


def _load_reference():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "reference_numpy.py"
    name = "reference_numpy"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look the module up while the class is built
    spec.loader.exec_module(module)
    return module


ref_np = _load_reference()


@pytest.fixture(scope="module", autouse=True)
def _backend():
    # CPU, f64. Re-initialising with other settings would reset Taichi under a conftest's set-up,
    # so only initialise when nothing has.
    cfg = taigran.backend.active() or taigran.backend.init()
    if cfg.precision != "f64":
        pytest.skip("agreement to 1e-12 needs the f64 backend")


# ---------------------------------------------------------------------- systems
def strip_spec(config="000 10 100 10 000 00", strain=1.001, model=None, hold=HOLD_X, lattice=None, velocities=None):
    lat = lattice or Lattice()
    ends = lat.left | lat.right
    return SystemSpec(
        positions=lat.positions * np.array([strain, 1.0]),
        types=parse_config(config, lat),
        model=model or Model(),
        velocities=velocities,
        hold=np.where(ends, hold, FREE),
        end=np.where(lat.left, LEFT_END, np.where(lat.right, RIGHT_END, NOT_END)),
    )


def collision_spec(k_v=0.5):
    # Gap 0.0537 closed at relative speed 0.9542: contact from t ~ 0.056 for pi/omega ~ 0.315, then apart.
    return SystemSpec(
        positions=np.array([[0.0, 0.0], [1.0537, 0.0]]),
        types=np.array([A, A]),
        model=Model(k1=0.0, k2=0.0, k_v=k_v),
        velocities=np.array([[0.4771, 0.0], [-0.4771, 0.0]]),
    )


def cluster_spec(seed=7, n=12):
    """A jittered triangular patch with overlaps of up to ~3 %, random types and velocities."""
    rng = np.random.default_rng(seed)
    rows, cols = 3, 4
    spacing = 0.985
    pts = [((c + 0.5 * (r % 2)) * spacing, r * spacing * np.sqrt(3) / 2) for r in range(rows) for c in range(cols)]
    pos = np.array(pts[:n]) + rng.uniform(-0.006, 0.006, (n, 2))
    return SystemSpec(
        positions=pos,
        types=rng.choice([A, E, I], size=n),
        model=Model(),
        velocities=rng.normal(0.0, 0.05, (n, 2)),
    )


def batch_specs():
    """Different models, configurations, constraints, strains and start velocities, all N = 15."""
    rng = np.random.default_rng(3)
    return [
        strip_spec(),
        strip_spec("000 11 111 11 000 00", 0.9995, Model(k2=1e-4, k_EE=0.0, b=(1, 2, 1))),
        strip_spec("000 01 010 10 000 00", 1.002, Model(k_r=80.0, k_v=0.0, mass=1.3), hold=CLAMP),
        strip_spec(
            "000 00 000 00 000 00",
            1.0,
            Model(diameter=1.1, k1=3e-2),
            lattice=Lattice(diameter=1.1),
            velocities=rng.normal(0.0, 0.02, (15, 2)),
        ),
    ]


# ---------------------------------------------------------------------- comparison
def compare(specs, scheme, dt=1e-3):
    """Run taigran and the oracle side by side; assert agreement; return the worst differences."""
    sim = Simulation(specs, dt, scheme)
    ref = ref_np.from_specs(specs, dt, scheme)
    k_r = np.array([s.model.k_r for s in specs])
    diam = np.array([s.model.diameter for s in specs])
    f_tol = TOL * k_r * diam
    worst = dict.fromkeys(("start", "x", "v", "kinetic", "potential", "f_end", "residual", "overlap"), 0.0)

    d_start = np.abs(sim.derivatives()[: ref.r.shape[0]] - ref.r).max()
    worst["start"] = d_start
    assert d_start <= TOL, f"start-up derivatives differ by {d_start:.3g}"

    for _ in range(CHECKS):
        sim.advance(STEPS // CHECKS)
        ref.step(STEPS // CHECKS)
        got, want = sim.diagnostics(), ref.diagnostics()
        assert got.status == ["running"] * len(specs)
        assert np.all(got.steps == ref.steps)

        dx = np.abs(sim.positions() - ref.positions).max()
        dv = np.abs(sim.velocities() - ref.velocities).max()
        assert dx <= TOL, f"positions differ by {dx:.3g} after {ref.steps} steps"
        assert dv <= TOL, f"velocities differ by {dv:.3g} after {ref.steps} steps"

        e_scale = np.abs(want.kinetic) + np.abs(want.potential)
        for name in ("kinetic", "potential"):
            rel = np.abs(getattr(got, name) - getattr(want, name)) / e_scale
            assert np.all(rel <= TOL), f"{name} differs by {rel.max():.3g} of |KE| + |PE| after {ref.steps} steps"
            worst[name] = max(worst[name], rel.max())
        for name, key in (("f_left", "f_end"), ("f_right", "f_end"), ("residual", "residual")):
            diff = np.abs(getattr(got, name) - getattr(want, name))
            assert np.all(diff <= f_tol), f"{name} differs by {diff.max():.3g} after {ref.steps} steps"
            worst[key] = max(worst[key], (diff / (k_r * diam)).max())
        d_ov = np.abs(got.max_overlap - want.max_overlap).max()
        assert d_ov <= TOL, f"max_overlap differs by {d_ov:.3g}"
        worst["x"] = max(worst["x"], dx)
        worst["v"] = max(worst["v"], dv)
        worst["overlap"] = max(worst["overlap"], d_ov)
    return sim, ref, worst


def report(label, worst):
    print(f"{label}: " + ", ".join(f"{k} {v:.2g}" for k, v in worst.items()))


# ---------------------------------------------------------------------- tests
@pytest.mark.parametrize("scheme", SCHEMES)
def test_strip_with_binding(scheme):
    sim, ref, worst = compare([strip_spec()], scheme)
    report(f"strip {scheme}", worst)
    d = ref.diagnostics()
    # Non-trivial: the ends feel the strain and the interior moves.
    assert abs(d.f_left[0]) > 1e-3 and abs(d.f_right[0]) > 1e-3
    assert d.kinetic[0] > 1e-6
    # Held coordinates never moved.
    spec = strip_spec()
    held = spec.hold == HOLD_X
    assert np.array_equal(sim.positions()[0, held, 0], spec.positions[held, 0])


@pytest.mark.parametrize(
    "scheme, k_v",
    # Without a dashpot Gear corrects with c_0 = 3/20; Verlet has no such switch.
    [("gear5", 0.5), ("verlet", 0.5), ("gear5", 0.0)],
    ids=["gear5-dashpot", "verlet-dashpot", "gear5-elastic"],
)
def test_head_on_collision(scheme, k_v):
    spec = collision_spec(k_v)
    _, ref, worst = compare([spec], scheme)
    report(f"collision {scheme} k_v={k_v}", worst)
    # The run passed through a whole contact: the oracle alone, watched every 10 steps.
    probe = ref_np.from_specs([spec], 1e-3, scheme)
    overlaps = []
    for _ in range(STEPS // 10):
        probe.step(10)
        overlaps.append(probe.diagnostics().max_overlap[0])
    assert max(overlaps) > 1e-3, "the grains never came into contact"
    assert overlaps[-1] == 0.0, "the grains are still in contact after 1000 steps"
    v = ref.velocities[0, :, 0]
    e = (v[1] - v[0]) / (2 * 0.4771)
    assert (0.8 < e < 0.9) if k_v else (0.99 < e < 1.01)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_dense_cluster(scheme):
    spec = cluster_spec()
    ref = ref_np.from_specs([spec], 1e-3, scheme)
    assert ref.diagnostics().max_overlap[0] > 0.01  # it starts compressed
    _, _, worst = compare([spec], scheme)
    report(f"cluster {scheme}", worst)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_mixed_batch(scheme):
    specs = batch_specs()
    _, _, worst = compare(specs, scheme, dt=np.array([1e-3, 7e-4, 1.3e-3, 1e-3]))
    report(f"batch {scheme}", worst)


HERTZ = Model(k1=0.0, k2=0.0, normal="hertz", youngs_modulus=1e4, poisson_ratio=0.3, damping="viscoelastic", k_v=1.0)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_hertz_collision_and_cluster(scheme):
    """Hertz contacts with the viscoelastic dashpot (docs/contacts.md): a collision through a whole contact (a
    stiffer contact than the paper's, so at dt = 2e-4; 1000 steps hold its 0.092) and a compressed cluster with
    binding."""
    spec = collision_spec()
    _, ref, worst = compare([SystemSpec(spec.positions, spec.types, HERTZ, velocities=spec.velocities)], scheme, 2e-4)
    report(f"hertz collision {scheme}", worst)
    v = ref.velocities[0, :, 0]
    assert 0.9 < (v[1] - v[0]) / (2 * 0.4771) < 0.999  # the grains met and parted, with some loss
    spec = cluster_spec()
    dense = SystemSpec(spec.positions, spec.types, replace(HERTZ, k1=1e-2, k2=1e-5), velocities=spec.velocities)
    assert ref_np.from_specs([dense], 2e-4, scheme).diagnostics().max_overlap[0] > 0.01  # it starts compressed
    _, _, worst = compare([dense], scheme, 2e-4)
    report(f"hertz cluster {scheme}", worst)


def test_oracle_k_table_and_mask():
    t = ref_np.k_table(1.0, 2.0, 3.0)
    assert np.array_equal(t, t.T)
    assert t[A, A] == t[A, E] == t[A, I] == t[I, E] == 1.0
    assert t[I, I] == 2.0 and t[E, E] == 3.0
    np.testing.assert_array_equal(Model(k1=1.0, k2=2.0, k_EE=3.0).k_table(), t)
    free = ref_np.free_mask(np.array([FREE, HOLD_X, CLAMP]))
    np.testing.assert_array_equal(free, [[1, 1], [0, 1], [0, 0]])
