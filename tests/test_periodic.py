"""Periodic boundaries (SystemSpec.box): the minimum image against a closed form, the same bits in every loop that
serves them, conservation, and the refusals."""

import math

import numpy as np
import pytest
from small_systems import apart, record

from taigran.engine import HOLD_X, LEFT_END, NOT_END, RIGHT_END, GrainsEngine, Simulation, SystemSpec, ThreadsEngine
from taigran.engine.select import make_engine
from taigran.errors import InputError
from taigran.model import A, Model

CONTACT = Model(k1=0.0, k2=0.0, k_v=0.0)
SQ3 = math.sqrt(3.0)


def periodic_lattice(columns: int, rows: int, strain: float = 0.0):
    """A hexagonal lattice of touching grains (D = 1) periodic in y: ``columns`` columns of ``rows`` grains, every
    other column offset by D / 2, column spacing sqrt(3) / 2 (times 1 + strain); the box's period in y is ``rows``."""
    x, end = [], []
    for c in range(columns):
        for r in range(rows):
            x.append([c * SQ3 / 2 * (1 + strain), r + 0.5 * (c % 2)])
            end.append(LEFT_END if c == 0 else RIGHT_END if c == columns - 1 else NOT_END)
    end = np.array(end, np.int32)
    hold = np.where(end != NOT_END, HOLD_X, 0).astype(np.int32)
    return np.array(x), end, hold


def test_a_periodic_lattice_pressed_along_x_gives_the_closed_form_end_force():
    """Periodic in y, no free surface: an affinely compressed hexagonal lattice of linear springs is in equilibrium
    and each end column bears, per period, its grains' two diagonal contacts: per grain 2 k_r (1 - l) c_x / l, with
    l = sqrt((sqrt(3)/2 (1 - e))^2 + 1/4) and c_x = sqrt(3)/2 (1 - e). The top grain's upper contact is with the
    bottom grain's image: without the minimum image the end force is short by one grain's share."""
    e, rows = 1e-3, 6
    x, end, hold = periodic_lattice(6, rows, -e)
    spec = SystemSpec(x, np.full(len(x), A), CONTACT, hold=hold, end=end, box=(None, float(rows)))
    sim = Simulation([spec], dt=1e-3, registers=False)
    d = sim.diagnostics()
    cx = SQ3 / 2 * (1 - e)
    length = math.hypot(cx, 0.5)
    per_grain = 2 * CONTACT.k_r * (1 - length) * cx / length
    assert d.f_left[0] == pytest.approx(-rows * per_grain, rel=1e-12)
    assert d.f_right[0] == pytest.approx(rows * per_grain, rel=1e-12)
    # the continuum: sigma_xx = C11 e, C11 = 3 sqrt(3) k_r / 4 for a hexagonal spring lattice, over the period (rows D)
    assert d.f_right[0] == pytest.approx(3 * SQ3 / 4 * CONTACT.k_r * e * rows, rel=1e-3)
    assert d.residual[0] < 1e-12  # every free grain balanced (to round-off: forces ~4e-2)
    snap = sim.snapshot(0, pairs=True)  # the force network: 2 contacts a grain with the next column, images too
    assert int(snap.pair_contact.sum()) == 5 * rows * 2
    # the same lattice without the box: the top and bottom rows miss a contact each
    open_sim = Simulation([SystemSpec(x, np.full(len(x), A), CONTACT, hold=hold, end=end)], dt=1e-3, registers=False)
    assert open_sim.diagnostics().residual[0] > 1e-3


def _box_cluster(seed: int, model: Model, n: int = 16):
    """n grains at random in a periodic box (both axes), none overlapping across the boundary either."""
    rng = np.random.default_rng(seed)
    L = 6.0
    pts = []
    while len(pts) < n:
        p = rng.uniform(0, L, 2)
        if all(np.linalg.norm((p - q) - L * np.round((p - q) / L)) > 0.95 for q in pts):
            pts.append(p)
    return SystemSpec(np.array(pts), rng.integers(0, 3, n).astype(np.int32), model,
                      velocities=rng.normal(0, 0.3, (n, 2)), box=(L, L))  # fmt: skip


CUT = Model(k1=1e-2, k2=1e-3, cutoff=2.5)


@pytest.mark.parametrize(
    "model", [CUT, Model(k1=1e-2, k2=1e-3, cutoff=2.5, tangential="linear_history", k_t=20.0, mu=0.3)],
    ids=["cutoff", "friction"],
)  # fmt: skip
def test_a_periodic_box_gives_the_same_bits_in_every_loop_that_serves_it(model):
    specs = [_box_cluster(seed, model) for seed in (1, 2, 3)]

    def run(sim):
        sim.advance(1500)
        rec = record(sim)
        rec["pairs"] = sim.pair_forces(0)  # the force network (with friction its stored tangential part)
        return rec

    recs = apart([lambda: Simulation(specs, registers=False), lambda: Simulation(specs, kernel="registers")], run)
    assert [r["layout"] for r in recs] == ["batched", "registers"]
    for key in ("derivatives", "force", "sys", "energy"):
        np.testing.assert_array_equal(recs[1][key], recs[0][key], err_msg=key)
    for a, b in zip(recs[1]["pairs"], recs[0]["pairs"], strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_periodic_box_keeps_its_momentum_and_energy_and_resumes_bit_for_bit():
    """No dashpot: total momentum to round-off (every pair's force exactly antisymmetric across the boundary too); the
    energy to the scheme's error, which falls as dt does (measured over t = 5: 6.3e-6 at dt = 1e-3, 1.4e-7 at 5e-4);
    a checkpoint taken mid-run resumes to the same bits."""
    model = Model(k1=1e-2, k2=1e-3, cutoff=2.5, k_v=0.0)
    misses = []
    for dt in (1e-3, 5e-4):
        spec = _box_cluster(4, model, n=16)
        sim = Simulation([spec], dt=dt)
        e0 = sim.diagnostics().energy[0]
        sim.advance(int(round(2.0 / dt)))
        saved = sim.checkpoint()
        sim.advance(int(round(3.0 / dt)))
        misses.append(abs(sim.diagnostics().energy[0] - e0) / abs(e0))
        np.testing.assert_allclose(sim.velocities()[0].sum(axis=0), spec.velocities.sum(axis=0), atol=1e-11)
    assert misses[0] < 2e-5 and misses[1] < misses[0] / 4
    after = record(sim)
    again = Simulation([spec], dt=5e-4)
    again.restore(saved)
    again.advance(6000)
    for key in ("derivatives", "force", "sys"):
        np.testing.assert_array_equal(record(again)[key], after[key], err_msg=key)


def _one(box, model=CONTACT, walls=None):
    return SystemSpec(np.array([[0.0, 0.0], [1.5, 0.0]]), np.array([A, A]), model, box=box, walls=walls)


@pytest.mark.parametrize(
    "box, model, walls, why",
    [
        ((None, 1.5), CONTACT, None, "more than"),  # smaller than twice the contact distance
        ((None, 5.0), Model(k1=1e-2, k2=1e-3, cutoff=2.5), None, "more than"),  # smaller than twice the cutoff
        ((None, 10.0), Model(k1=1e-2, k2=1e-3), None, "model.cutoff"),  # every pair binds: no finite range
        ((None, -3.0), CONTACT, None, "period"),
        ((None, float("inf")), CONTACT, None, "period"),
        ((None, 5.0), CONTACT, {"top": 2.0}, "periodic"),  # a wall across a periodic axis
        ((5.0,), CONTACT, None, "two"),
        (5.0, CONTACT, None, "two"),
    ],
)
def test_bad_boxes_are_refused_in_one_line(box, model, walls, why):
    with pytest.raises(InputError, match=why):
        Simulation([_one(box, model, walls)])
    with pytest.raises(InputError, match=why):
        make_engine([_one(box, model, walls)], dt=1e-3)  # (the plan reads the box first)


def test_periodic_boxes_are_refused_where_they_cannot_run():
    with pytest.raises(InputError, match="same"):
        Simulation([_one((None, 5.0)), _one((5.0, None))])
    with pytest.raises(InputError, match="periodic"):
        Simulation([_one((None, 5.0))], kernel="pairs")
    with pytest.raises(InputError, match="periodic"):
        GrainsEngine([_one((None, 6.0), Model(k1=1e-2, k2=1e-3, cutoff=2.5))], cutoff=2.5)
    sim = Simulation([_one((None, 5.0))])
    with pytest.raises(InputError, match="periodic"):
        sim.record_dissipation()
    assert make_engine([_one((None, 5.0)) for _ in range(40)], dt=1e-3).plan.label == "registers/registers"
    with pytest.raises(InputError, match="periodic"):
        ThreadsEngine([_one((None, 5.0))])
    with pytest.raises(InputError, match="walls"):
        ThreadsEngine([_one(None, walls={"top": 2.0})])
    saved = Simulation([_one((None, 5.0))]).checkpoint()
    for other in (_one((None, 6.0)), _one(None)):
        with pytest.raises(InputError, match="same periodic box"):
            Simulation([other]).restore(saved)


def test_the_force_network_takes_the_nearest_image():
    """Two grains touching only through the box's edge: the snapshot's pair is a contact, bond_lines keeps it as a
    compression, and a frame leaves out the bond it would draw across the frame."""
    from taigran.render import bond_lines

    spec = SystemSpec(np.array([[0.0, 0.2], [0.0, 4.25]]), np.array([A, A]), CONTACT, box=(None, 5.0))
    sim = Simulation([spec], dt=1e-3)
    snap = sim.snapshot(0, pairs=True)
    assert snap.pair_contact.tolist() == [True]
    i, j, f = bond_lines(snap.positions, snap.diameters, snap.pairs, snap.pair_force, box=spec.box)
    assert i.tolist() == [0] and f[0] == pytest.approx(CONTACT.k_r * 0.05, rel=1e-9)
    assert len(bond_lines(snap.positions, snap.diameters, snap.pairs, snap.pair_force)[0]) == 0  # without the box
