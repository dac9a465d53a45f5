"""The cell-built neighbour list: the same pairs as a brute-force search, and forces equal to all pairs.

Forces are gathered over each grain's list in ascending grain order, so the cell-list force
must equal the all-pairs force with the same cutoff bit for bit, and an independent NumPy sum
to round-off, on jammed and dilute configurations, with grains on cell borders and corners,
in non-square boxes, for a skin of 0 (cells just wider than the cutoff) and a skin of 0.3 D.
"""

import math

import numpy as np
import pytest

from taigran.engine import GrainsEngine, SystemSpec
from taigran.engine.cells import GROWTH, MARGIN, SLACK, NeighbourList, grid_shape
from taigran.model import A, E, I, Model

N = 400
CUTOFF = 2.5
MODEL = Model(k1=1e-2, k2=3e-3, k_EE=5e-3, b=(1, 2, 3))  # every type pair with its own k b b


def numpy_forces(x, v, types, model, rc):
    """Independent all-pairs sum of the pair laws (MODEL.md) with the binding cut at rc."""
    bb = np.asarray(model.b, dtype=float)
    kbb = model.k_table() * np.outer(bb, bb)
    rij = x[:, None, :] - x[None, :, :]
    d = np.sqrt((rij**2).sum(-1))
    np.fill_diagonal(d, np.inf)
    n = rij / d[..., None]
    xi = model.diameter - d
    vn = ((v[:, None, :] - v[None, :, :]) * n).sum(-1)
    mag = np.where(xi > 0, model.k_r * xi - model.k_v * vn, 0.0)
    K = kbb[types[:, None], types[None, :]]
    bind = np.where((K != 0) & (d < rc), -K / d**3, 0.0)
    return (mag[..., None] * n).sum(1) + (bind[..., None] * rij).sum(1)


def random_box(rng, lx, ly, n=N):
    return rng.uniform(0, 1, (n, 2)) * [lx, ly]


def jammed(rng):
    # packing fraction 0.85 in a 3:1 box: random positions, so many deep overlaps
    area = N * math.pi / 4 / 0.85
    ly = math.sqrt(area / 3)
    return random_box(rng, 3 * ly, ly)


def dilute(rng):
    # packing fraction 0.02 in a 4:1 box: few contacts, most pairs beyond the cutoff
    area = N * math.pi / 4 / 0.02
    ly = math.sqrt(area / 4)
    return random_box(rng, 4 * ly, ly)


def on_borders(rng, cell_width):
    """Grains on cell borders and corners, and pairs straddling them at distances just inside and
    just outside the cutoff, in a box whose corners (two grains) fix the grid."""
    lx, ly = 31.0, 13.0
    nx, ny = grid_shape(np.array([lx, ly]), cell_width, N + 16)
    wx, wy = lx / nx, ly / ny
    assert nx >= 3 and ny >= 3
    pts = [(0.0, 0.0), (lx, ly)]
    pts += [(k * wx, m * wy) for k in range(1, nx) for m in range(1, ny)]  # cell corners
    for k in range(1, nx):  # vertical borders
        for d in (CUTOFF * (1 - 1e-9), CUTOFF * (1 + 1e-9), 0.5 * CUTOFF, cell_width * (1 - 1e-9)):
            y = rng.uniform(0.5, ly - 0.5)
            pts += [(k * wx - d / 2, y), (k * wx + d / 2, y)]
        y = rng.uniform(0.5, ly - 0.5)
        pts += [(k * wx, y), (k * wx - CUTOFF * (1 - 1e-9), y)]  # one on the border, one a cutoff away
    for m in range(1, ny):  # horizontal borders
        for d in (CUTOFF * (1 - 1e-9), CUTOFF * (1 + 1e-9)):
            x = rng.uniform(0.5, lx - 0.5)
            pts += [(x, m * wy - d / 2), (x, m * wy + d / 2)]
    for k in range(1, nx):  # diagonal pairs across cell corners
        for m in range(1, ny):
            e = CUTOFF * (1 - 1e-9) / (2 * math.sqrt(2))
            pts += [(k * wx - e, m * wy - e), (k * wx + e, m * wy + e)]
    pts = np.array(pts)[:N]
    return np.vstack([pts, random_box(rng, lx, ly, N - len(pts))])


CONFIGS = {"jammed": jammed, "dilute": dilute}


# The wider skin first: its longer list's arrays, pooled, then hold the other's (a list that outgrows them allocates
# new ones, and every kernel that takes them compiles again).
@pytest.fixture(scope="module", params=[0.3, 0.0], ids=["skin0.3", "skin0"])
def engine(request):
    rng = np.random.default_rng(7)
    types = rng.choice([A, E, I], size=N).astype(np.int32)
    spec = SystemSpec(jammed(rng), types, MODEL, velocities=rng.normal(0, 0.1, (N, 2)))
    sim = GrainsEngine([spec], scheme="verlet", cutoff=CUTOFF, skin=request.param, energy_guard=None)
    return sim, types


def set_state(sim, x, v):
    r = sim.derivatives()
    r[0, 0] = x
    r[1, 0] = v * sim.dts[0]
    sim.st.put_r(r)


def brute_pairs(x, radius):
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    return [np.flatnonzero(row < radius) for row in d]


def check_forces(sim, types, x, v):
    set_state(sim, x, v)
    f_cells = sim.forces()[0]
    f_all = sim.forces_all_pairs()[0]
    f_np = numpy_forces(x, v, types, MODEL, CUTOFF)
    assert np.array_equal(f_cells, f_all), np.abs(f_cells - f_all).max()
    scale = np.abs(f_np).max()
    np.testing.assert_allclose(f_cells, f_np, rtol=1e-12, atol=1e-12 * scale)
    # the list holds exactly the pairs within cutoff + skin of the positions it was built at
    lists = sim.nl.lists()[0]
    ref = sim.nl.ref.to_numpy()[0]
    expected = brute_pairs(ref, CUTOFF + sim.skin)
    assert all(np.array_equal(a, b) for a, b in zip(lists, expected, strict=True))
    return f_cells


@pytest.mark.parametrize("name", list(CONFIGS))
def test_cell_forces_equal_all_pairs(engine, name):
    sim, types = engine
    rng = np.random.default_rng(11)
    x = CONFIGS[name](rng)
    builds = sim.nl.builds
    check_forces(sim, types, x, rng.normal(0, 0.1, x.shape))
    assert sim.nl.builds == builds + 1  # moving every grain far rebuilds the list


def test_cell_forces_with_grains_on_cell_borders(engine):
    sim, types = engine
    rng = np.random.default_rng(12)
    x = on_borders(rng, sim.nl.cell_width[0])
    check_forces(sim, types, x, rng.normal(0, 0.1, x.shape))
    grid = sim.nl.grids[0]
    # the grid is the one the configuration was laid out on: grains really sit on its borders
    assert grid["origin"] == [0.0, 0.0] and grid["extent"] == [31.0, 13.0]
    assert min(grid["cell"]) >= (CUTOFF + sim.skin) * (1 + MARGIN) * (1 - 1e-15)


def test_forces_bit_identical_across_builds_and_skins(engine):
    sim, types = engine
    rng = np.random.default_rng(13)
    x, v = jammed(rng), rng.normal(0, 0.1, (N, 2))
    first = check_forces(sim, types, x, v)
    for _ in range(2):  # rebuilds scatter the cells in whatever order the atomics run
        sim._set_ref()
        sim.nl.build()
        assert np.array_equal(sim.forces()[0], first)
    # a list that is not rebuilt because grains moved less than skin / 2 gives the force at the new place
    if sim.skin > 0:
        builds = sim.nl.builds
        x2 = x + rng.uniform(-1, 1, x.shape) * 0.2 * sim.skin
        f2 = check_forces_no_list_check(sim, types, x2, v)
        assert sim.nl.builds == builds
        np.testing.assert_array_equal(f2, sim.forces_all_pairs()[0])


def check_forces_no_list_check(sim, types, x, v):
    set_state(sim, x, v)
    f = sim.forces()[0]
    scale = np.abs(f).max()
    np.testing.assert_allclose(f, numpy_forces(x, v, types, MODEL, CUTOFF), rtol=1e-12, atol=1e-12 * scale)
    return f


_FIRST = {}


def test_forces_do_not_depend_on_the_skin(engine):
    """Different skins give different grids and lists, and the same bits (compared on the second engine)."""
    sim, types = engine
    rng = np.random.default_rng(14)
    x, v = dilute(rng), rng.normal(0, 0.1, (N, 2))
    set_state(sim, x, v)
    f = sim.forces()[0]
    skin, first = _FIRST.setdefault("f", (sim.skin, f))
    if skin != sim.skin:
        assert np.array_equal(f, first)


# ------------------------------------------------------------ the list on its own
# One list of five systems (a list compiles its kernels once per instance): two random boxes of their own radius
# and skin, a system whose last grains are flung far apart, one with a non-finite position, and one in x order
# for the half sweep's marks (3 index ranges).
LIST_N, LIST_RANGES = 300, 3
LIST_RADIUS, LIST_SKIN = [2.5, 1.5, 2.5, 2.0, 2.5], [0.3, 0.0, 0.3, 0.2, 0.3]


@pytest.fixture(scope="module")
def batch_list():
    rng = np.random.default_rng(3)
    x = np.stack([random_box(rng, 20.0, 20.0, n=LIST_N), random_box(rng, 45.0, 6.0, n=LIST_N)])
    far = np.vstack([random_box(rng, 10.0, 10.0, n=LIST_N - 10), rng.uniform(-1e5, 1e5, (10, 2))])
    nan = random_box(rng, 10.0, 10.0, n=LIST_N)
    nan[7] = np.nan
    ordered = random_box(rng, 60.0, 5.0, n=LIST_N)
    ordered = ordered[np.argsort(ordered[:, 0])]  # in x order: most grains' neighbours are in their range
    x = np.concatenate([x, far[None], nan[None], ordered[None]])
    nl = NeighbourList(5, LIST_N, LIST_RADIUS, LIST_SKIN, ranges=LIST_RANGES)
    nl.ref.from_numpy(x)
    nl.build()
    return nl, x


def test_neighbour_list_matches_brute_force_in_a_batch(batch_list):
    nl, x = batch_list
    lists = nl.lists()
    for b in (0, 1, 4):
        for got, want in zip(lists[b], brute_pairs(x[b], LIST_RADIUS[b] + LIST_SKIN[b]), strict=True):
            assert np.array_equal(got, want)
    assert nl.n_pairs == sum(len(a) for sys in lists for a in sys)


def test_far_flung_system_gets_wider_cells_not_a_wrong_list(batch_list):
    nl, x = batch_list
    shape = nl.grids[2]["shape"]
    assert shape[0] * shape[1] <= LIST_N + 16
    for got, want in zip(nl.lists()[2], brute_pairs(x[2], 2.8), strict=True):
        assert np.array_equal(got, want)


def test_non_finite_system_has_no_neighbours_and_leaves_the_others_alone(batch_list):
    nl, x = batch_list
    lists = nl.lists()
    assert not nl.grids[3]["listed"] and all(len(a) == 0 for a in lists[3])
    assert all(nl.grids[b]["listed"] for b in (0, 1, 2, 4))
    for b in (0, 2):  # the systems before and after it: their lists are whole
        for got, want in zip(lists[b], brute_pairs(x[b], LIST_RADIUS[b] + LIST_SKIN[b]), strict=True):
            assert np.array_equal(got, want)


def test_grid_shape_cells_at_least_as_wide_as_asked():
    rng = np.random.default_rng(6)
    for _ in range(200):
        ext = rng.uniform(0, 100, 2) * rng.choice([0, 1, 1, 1], 2)
        w = rng.uniform(0.5, 10)
        cap = int(rng.integers(1, 500))
        n = grid_shape(ext, w, cap)
        assert n.min() >= 1 and n[0] * n[1] <= max(cap, 1)
        assert np.all((ext / n >= w) | (n == 1))
    assert grid_shape(np.array([5.0, 5.0]), math.inf, 10).tolist() == [1, 1]


def test_neighbour_list_rejects_bad_sizes():
    with pytest.raises(ValueError, match="radius > 0"):
        NeighbourList(1, 10, 0.0, 0.1)
    with pytest.raises(ValueError, match="skin >= 0"):
        NeighbourList(1, 10, 2.0, -0.1)


# ------------------------------------------------- each pair once: the half sweep
def test_neighbour_list_marks_half_offsets_and_inner_grains(batch_list):
    nl, x = batch_list
    n, ranges = LIST_N, LIST_RANGES
    start, mid, inner = nl.start.to_numpy(), nl.mid.to_numpy(), nl.inner.to_numpy()
    for b in (0, 4):  # random order, x order
        bounds = nl.bounds.to_numpy()[b, : ranges + 1]
        # contiguous ranges from 0 to n, each holding about 1 / ranges of the system's entries
        assert bounds[0] == 0 and bounds[-1] == n and np.all(np.diff(bounds) >= 0)
        entries = start[b * n + bounds] - start[b * n]
        per_grain = np.diff(start[b * n : (b + 1) * n + 1])
        assert np.all(np.abs(entries - entries[-1] * np.arange(ranges + 1) / ranges) <= per_grain.max())
        for i, nbrs in enumerate(brute_pairs(x[b], LIST_RADIUS[b] + LIST_SKIN[b])):
            g = b * n + i
            assert mid[g] - start[g] == np.count_nonzero(nbrs < i)
            r = np.searchsorted(bounds, i, side="right") - 1
            assert inner[g] == int(np.all((nbrs >= bounds[r]) & (nbrs < bounds[r + 1])))
    inner_share = inner.reshape(5, n).mean(axis=1)
    assert inner_share[0] < 0.2 and inner_share[4] > 0.6  # both paths are exercised


def test_the_list_holds_a_tenth_over_its_first_build_and_grows_by_growth_when_outgrown(batch_list):
    """The memory per grain counts the first build's entries and SLACK (10 %); a later build with more entries
    than that gets a new array GROWTH times its need, and the list it builds is still whole. (The last test of
    the module's list: it leaves the list built on squeezed systems.)"""
    nl, x = batch_list
    assert SLACK <= 1.1 < GROWTH
    first = nl.capacity
    assert first == max(int(nl.n_pairs * SLACK) + 64, 1024) and first < 1.2 * nl.n_pairs
    squeezed = x * 0.8  # 1 / 0.64 the entries per grain: past the first array
    nl.ref.from_numpy(squeezed)
    nl.build()
    assert nl.n_pairs > first and nl.capacity == int(nl.n_pairs * GROWTH) + 64
    lists = nl.lists()
    for b in (0, 1, 4):
        for got, want in zip(lists[b], brute_pairs(squeezed[b], LIST_RADIUS[b] + LIST_SKIN[b]), strict=True):
            assert np.array_equal(got, want)


def block_with_order(rng, shuffle: bool):
    from taigran.lattice import Lattice

    lat = Lattice(30, 14)
    x = lat.positions * 0.998 + rng.normal(0, 3e-3, (lat.n, 2))
    types = rng.choice([A, E, I], size=lat.n).astype(np.int32)
    order = rng.permutation(lat.n) if shuffle else np.arange(lat.n)
    return SystemSpec(x[order], types[order], MODEL, velocities=rng.normal(0, 0.05, (lat.n, 2))[order])


@pytest.mark.parametrize("scheme, ranges", [("gear5", 5), ("verlet", 2)])
def test_half_sweep_steps_the_gathers_bits_whatever_the_ranges_and_the_order(scheme, ranges):
    """Lattice order (mostly inner grains) and shuffled (mostly boundary grains), two systems, 5 and 2 ranges
    (one count a scheme: each engine compiles its own kernels), an odd unroll (one step a launch: the staged state
    ends in the second buffer), a rebuild on the way."""
    rng = np.random.default_rng(21)
    specs = [block_with_order(rng, False), block_with_order(rng, True)]
    kw = dict(scheme=scheme, cutoff=CUTOFF, skin=0.05, unroll=1, energy_guard=None)

    def run(sim):
        """What the two engines must agree on: the forces at the start, then after 301 steps."""
        f0 = sim.forces()
        sim.advance(301)
        d = sim.diagnostics()
        return dict(f0=f0, rebuilds=sim.rebuilds, r=sim.derivatives(), f=sim.forces(), px=sim.px.to_numpy(),
                    potential=d.potential, kinetic=d.kinetic)  # fmt: skip

    # One engine after the other: the second reuses the first's fields (and the kernels that do not depend on the
    # pair loop) from the pool.
    ref = GrainsEngine(specs, pair_loop="gather", **kw)
    want = run(ref)
    assert want["rebuilds"] >= 1
    np.testing.assert_array_equal(ref.forces(), ref.forces_all_pairs())
    del ref
    sim = GrainsEngine(specs, pair_loop="half", ranges=ranges, **kw)
    assert sim.pair_loop == "half" and sim.nl.ranges == ranges
    got = run(sim)
    for key, value in want.items():
        np.testing.assert_array_equal(got[key], value, err_msg=key)


def test_half_sweep_options_are_validated():
    spec = SystemSpec(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([A, A]), MODEL)
    with pytest.raises(ValueError, match="pair_loop"):
        GrainsEngine([spec], cutoff=CUTOFF, pair_loop="pairs")
    with pytest.raises(ValueError, match="ranges"):
        GrainsEngine([spec], cutoff=CUTOFF, ranges=0)
    # at most one range a grain: the list the engine builds with its ranges (the half sweep test above) clamps them
    assert NeighbourList(1, 2, CUTOFF, 0.3, ranges=7).ranges == 2
