"""Packings of unequal grains: the sizes drawn, the deposition, the measures (against lattices whose answers are
known), and the pack protocol from its scene."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import taigran
from taigran import packing
from taigran.errors import InputError
from taigran.lattice import Lattice
from taigran.model import A, I

ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------ sizes
def test_sizes_follow_their_distribution_within_their_bounds_and_their_seed():
    rng = lambda: np.random.default_rng(7)  # noqa: E731
    assert np.all(packing.draw_diameters(50, rng(), "mono", 1.3) == 1.3)
    listed = packing.draw_diameters(2000, rng(), "list", sizes=[1.0, 1.4])
    assert set(listed.tolist()) == {1.0, 1.4} and 0.45 < np.mean(listed == 1.0) < 0.55
    u = packing.draw_diameters(20000, rng(), "uniform", lo=0.8, hi=1.2)
    assert u.min() >= 0.8 and u.max() <= 1.2 and abs(u.mean() - 1.0) < 0.005 and abs(u.std() - 0.4 / 12**0.5) < 0.005
    for dist in ("normal", "lognormal"):
        wide = packing.draw_diameters(20000, rng(), dist, 1.0, 0.1, 0.01, 100.0)  # bounds far out: the distribution
        assert abs(wide.mean() - 1.0) < 0.004 and abs(wide.std() - 0.1) < 0.004, dist
        cut = packing.draw_diameters(20000, rng(), dist, 1.0, 0.1, 0.95, 1.05)
        assert cut.min() >= 0.95 and cut.max() <= 1.05, dist
    assert np.array_equal(packing.draw_diameters(99, rng(), "normal", 1, 0.2, 0.5, 1.5),
                          packing.draw_diameters(99, rng(), "normal", 1, 0.2, 0.5, 1.5))  # fmt: skip
    with pytest.raises(InputError, match=r"size_min / size_max = \[5, 6\] is not valid: bounds that hold a fair part"):
        packing.draw_diameters(10, rng(), "normal", 1.0, 0.01, 5, 6)
    bad = [(("uniform",), "size_min / size_max"), (("list",), "sizes"), (("lognormal", 0.0, 0.1, 0.5, 2), "size_mean"),
           (("normal", 1.0, 0.0, 0.5, 2), "size_std")]  # fmt: skip
    for args, field in bad:
        with pytest.raises(InputError, match=f"protocol.{field} = "):
            packing.draw_diameters(10, rng(), *args)


# --------------------------------------------------------------- measures
def test_the_disc_area_in_a_corner_is_exact():
    R = 0.7
    full = packing.disc_area_below(0.0, 0.0, R, 10.0, 10.0)
    assert full == pytest.approx(math.pi * R * R, rel=1e-14)
    assert packing.disc_area_below(0.0, 0.0, R, 0.0, 10.0) == pytest.approx(math.pi * R * R / 2, rel=1e-14)
    assert packing.disc_area_below(0.0, 0.0, R, 0.0, 0.0) == pytest.approx(math.pi * R * R / 4, rel=1e-14)
    assert packing.disc_area_below(0.0, 0.0, R, -R, 10.0) == 0.0 and packing.disc_area_below(0, 0, R, 5, -R) == 0.0
    # random rectangles against a fine grid of the disc
    rng = np.random.default_rng(2)
    g = np.linspace(-R, R, 2001)
    gx, gy = np.meshgrid(g, g)
    inside = gx**2 + gy**2 <= R * R
    cell = (g[1] - g[0]) ** 2
    for _ in range(20):
        x0, x1 = np.sort(rng.uniform(-1, 1, 2))
        y0, y1 = np.sort(rng.uniform(-1, 1, 2))
        window = (x0, y0, x1, y1)
        got = packing.packing_fraction(np.zeros((1, 2)), np.array([2 * R]), window) * (x1 - x0) * (y1 - y0)
        grid = np.count_nonzero(inside & (gx >= x0) & (gx <= x1) & (gy >= y0) & (gy <= y1)) * cell
        assert got == pytest.approx(grid, abs=3e-3)


def test_packing_fraction_of_square_and_hexagonal_lattices():
    sq = np.stack(np.meshgrid(np.arange(12.0), np.arange(12.0)), axis=-1).reshape(-1, 2)
    d = np.ones(len(sq))
    assert packing.packing_fraction(sq, d, (2.0, 3.0, 9.0, 8.0)) == pytest.approx(math.pi / 4, rel=1e-13)
    lat = Lattice(30, 20)
    x = lat.positions
    dx, dy = math.sqrt(3) / 2, 1.0  # the lattice's cell: two grains in dx x 2 dy... its rows 1 D apart in y
    window = (x[:, 0].min() + 4 * dx, x[:, 1].min() + 4 * dy, x[:, 0].min() + 24 * dx, x[:, 1].min() + 14 * dy)
    assert packing.packing_fraction(x, np.ones(lat.n), window) == pytest.approx(math.pi / (2 * math.sqrt(3)), rel=1e-12)


def test_coordination_counts_contacts_and_leaves_out_rattlers():
    ring = np.array([[0.0, 0.0]] + [[math.cos(a), math.sin(a)] for a in np.arange(6) * math.pi / 3])
    c = packing.coordination(ring, np.full(7, 1.0 + 1e-9))
    assert (c.contacts, c.Z, c.Z_mechanical, c.rattlers) == (12, 24 / 7, 24 / 7, 0)
    with_far = np.vstack([ring, [[10.0, 0.0]], [2 * ring[4]]])  # one grain alone, one touching the ring once
    c = packing.coordination(with_far, np.full(9, 1.0 + 1e-9))
    assert (c.contacts, c.rattlers, c.Z_mechanical) == (13, 2, 24 / 7)
    triangle = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, math.sqrt(3) / 2]])
    c = packing.coordination(triangle, np.full(3, 1.0 + 1e-9))
    assert c.contacts == 3 and c.rattlers == 3 and math.isnan(c.Z_mechanical)


# -------------------------------------------------------------- deposition
def _supports(x, d, k, width):
    """Grain k's supports among the grains before it (touching to rounding) and the walls, and whether it rests."""
    r = d[k] / 2
    if abs(x[k, 1] - r) < 1e-9:
        return True
    dist = np.hypot(*(x[:k] - x[k]).T)
    below = np.flatnonzero(np.abs(dist - (d[:k] + d[k]) / 2) < 1e-9)
    xs = list(x[below, 0])
    if abs(x[k, 0] - r) < 1e-9:
        xs.append(-math.inf)
    if abs(x[k, 0] - (width - r)) < 1e-9:
        xs.append(math.inf)
    return any(a <= x[k, 0] <= b for a in xs for b in xs if a < b)


@pytest.mark.parametrize("dist, width", [("mono", 12.0), ("uniform", 12.0), ("lognormal", 12.0),
                                         ("mono", 2.0), ("list", 1.5)])  # fmt: skip
def test_a_deposit_overlaps_nowhere_and_every_grain_rests_on_two_supports_or_the_floor(dist, width):
    """Also where the walls are exactly two grains apart (1 + 1, 1 + 0.5), so that a grain rolling off a support
    falls along a wall."""
    rng = np.random.default_rng(11)
    d = packing.draw_diameters(300, rng, dist, 1.0, 0.2, 0.6, 1.4, sizes=[1.0, 0.5])
    x = packing.deposit(d, width, rng)
    gap = np.hypot(*(x[:, None] - x[None]).transpose(2, 0, 1)) - (d[:, None] + d[None]) / 2
    np.fill_diagonal(gap, np.inf)
    assert gap.min() > -1e-12
    assert np.all(x[:, 0] - d / 2 > -1e-12) and np.all(x[:, 0] + d / 2 < width + 1e-12)
    assert np.all(x[:, 1] - d / 2 > -1e-12)
    assert all(_supports(x, d, k, width) for k in range(len(d)))
    again = np.random.default_rng(11)
    packing.draw_diameters(300, again, dist, 1.0, 0.2, 0.6, 1.4, sizes=[1.0, 0.5])
    assert np.array_equal(packing.deposit(d, width, again), x)  # the seed's packing, to the bit
    if width > 10:
        phi = packing.packing_fraction(x, d, packing.interior_window(x, d))
        assert 0.75 < phi < math.pi / (2 * math.sqrt(3))


def test_strips_number_a_shuffled_lattice_column_by_column_bottom_up():
    lat = Lattice(12, 7)
    shuffle = np.random.default_rng(0).permutation(lat.n)
    x = lat.positions[shuffle]
    order = packing.strip_order(x, 0.8)  # a little narrower than the columns' spacing: one column a strip
    column, y = lat.column[shuffle][order], x[order, 1]
    assert np.all(np.diff(column) >= 0) and np.all(np.diff(y)[np.diff(column) == 0] > 0)


def test_types_by_count_or_concentration():
    rng = np.random.default_rng(0)
    t = packing.assign_types(100, rng, concentration=0.23)
    assert np.count_nonzero(t == I) == 23 and np.count_nonzero(t == A) == 77
    assert np.count_nonzero(packing.assign_types(100, rng, count=5) == I) == 5


# ------------------------------------------------------------------ the protocol
SMALL = {"protocol.grains": 60, "protocol.width": 8.0, "protocol.seeds": [0, 1], "model.cutoff": 2.5}


def test_the_pack_scene_deposits_settles_and_measures(tmp_path):
    rec = taigran.run_scene("pack", SMALL, out=tmp_path / "p")
    r = rec.result
    assert [s["seed"] for s in r.systems] == [0, 1]
    for sy in r.systems:
        dep, now = sy["deposited"], sy["settled"]
        assert 0.7 < dep["packing_fraction"] < 0.91 and 0.7 < now["packing_fraction"] < 0.91
        assert now["converged"] and now["residual"] < 1e-7
        assert sy["interstitials"] == 12 and 0.8 <= sy["diameter"]["min"] < sy["diameter"]["max"] <= 1.2
        assert now["Z"] >= 3.0 and dep["Z"] >= 3.0  # each deposited grain rests on two
    # the settled positions in packing.csv, and the grains' own sizes and masses (a grain of D has model.mass)
    rows = (tmp_path / "p" / "packing.csv").read_text().splitlines()
    assert rows[0] == "seed,grain,x,y,diameter,mass,type" and len(rows) == 1 + 120
    seed, _, x, y, d, m, _ = rows[1].split(",")
    assert float(m) == pytest.approx(float(d) ** 2, rel=1e-12)
    assert [float(x), float(y)] == r.positions[0][0]
    data = json.loads((tmp_path / "p" / "results.json").read_text())
    assert data["systems"][1]["settled"]["Z"] == r.systems[1]["settled"]["Z"] and data["complete"]
    assert (tmp_path / "p" / "packing.png").stat().st_size > 10000


def test_a_packings_trajectory_carries_each_grains_own_diameter(tmp_path):
    """ParaView's files (--traj) draw each grain at its own size: the vtu's diameters are packing.csv's."""
    meshio = pytest.importorskip("meshio")
    args = [sys.executable, "-m", "taigran.scene", "pack", "--quiet", "--out", str(tmp_path / "o"), "--traj",
            str(tmp_path / "t"), "--set", "protocol.grains=60", "protocol.width=8.0", "protocol.seeds=[0]"]  # fmt: skip
    p = subprocess.run(args, capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    rows = [line.split(",") for line in (tmp_path / "o" / "packing.csv").read_text().splitlines()[1:]]
    last = sorted((tmp_path / "t").glob("grains_*.vtu"))[-1]
    got = np.ravel(meshio.read(last).point_data["diameter"])
    assert np.array_equal(got, [float(r[4]) for r in rows]) and np.ptp(got) > 0.2


@pytest.mark.parametrize(
    "sets, field",
    [
        (["protocol.distribution=list", "protocol.sizes=[1.0, -0.5]"], "protocol.sizes"),
        (["protocol.size_min=0", "protocol.size_max=1"], "protocol.size_min / size_max"),
        (["protocol.distribution=lognormal", "protocol.size_std=0"], "protocol.size_std"),
        (["protocol.width=1.1"], "protocol.width"),
        (["protocol.size_min=0.05", "integrator.dt=0.02"], "integrator.dt"),
        (["protocol.seeds=[1, 1]"], "protocol.seeds"),
        (["model.normal=hertz"], "model.normal"),
        (["model.normal=hertz", "protocol.distribution=mono", "protocol.size_mean=1.5"], "model.normal"),
        (["protocol.interstitials=5"], "protocol.interstitials"),
        (["protocol.distribution=normal", "protocol.size_min=5", "protocol.size_max=6"], "protocol.size_min"),
    ],
)
def test_bad_packings_are_refused_in_one_line_before_work(sets, field, tmp_path):
    out = tmp_path / "o"
    args = [sys.executable, "-m", "taigran.scene", "pack", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    p = subprocess.run(args, capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and field in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()
