"""Flat walls (physics.wall, SystemSpec.walls): known answers, the same bits in every loop that serves them,
chunks and checkpoints, and the refusals."""

import math

import numpy as np
import pytest
from small_systems import apart, cluster, record

from taigran.engine import CLAMP, GrainsEngine, Simulation, SystemSpec, ThreadsEngine
from taigran.engine.select import make_engine
from taigran.errors import InputError
from taigran.model import A, Model

CONTACT = Model(k1=0.0, k2=0.0)  # the paper's spring and dashpot, no binding


def _grain(y=0.0, vy=0.0, model=CONTACT, walls=None, hold=None):
    return SystemSpec(np.array([[0.0, y]]), np.array([A]), model, velocities=np.array([[0.0, vy]]),
                      hold=hold, walls=walls or {"bottom": -1.0})  # fmt: skip


def test_a_bounce_on_a_wall_has_the_closed_form_contact_time_and_restitution():
    """A grain dropped on a wall at speed 1: the wall is a grain of infinite mass, so the contact is the linear
    spring-dashpot with m_eff = m: contact time pi / omega, omega^2 = k_r / m - (k_v / 2m)^2, e = exp(-gamma t_c)."""
    dt = 2e-4
    sim = Simulation([_grain(y=-0.49, vy=-1.0, walls={"bottom": -1.0})], dt=dt, registers=False)
    gamma = CONTACT.k_v / 2.0
    omega = math.sqrt(CONTACT.k_r - gamma**2)
    t_c = math.pi / omega
    touch, left = None, None
    for step in range(1, 4000):
        sim.advance(1)
        y = sim.positions()[0, 0, 1]
        if touch is None and y < -0.5:
            touch = step
        if touch is not None and left is None and y > -0.5:
            left = step
            break
    v_after = sim.velocities()[0, 0, 1]
    assert abs((left - touch) * dt - t_c) <= 2 * dt
    assert v_after == pytest.approx(math.exp(-gamma * t_c), rel=2e-3)
    assert sim.wall_forces()["bottom"][0] == 0.0  # apart again


def test_a_wall_pushes_with_the_law_of_its_overlap_and_its_rate():
    """A clamped grain under a wall moved down onto it at speed v: the wall bears k_r xi + k_v v, xi = d / 2 - gap
    (the law itself, physics.pair.normal_magnitude); the grain's force is the wall's push, opposite."""
    v = 0.01
    spec = _grain(walls={"top": 0.52, "bottom": -0.6}, hold=np.array([CLAMP]))
    sim = Simulation([spec], dt=1e-3, energy_guard=None, registers=False)
    sim.move_walls({"top": -v})
    sim.advance(4000)
    top = sim.wall_positions()["top"][0]
    assert top == pytest.approx(0.52 - v * 4.0, abs=1e-12)
    xi = 0.5 - top
    want = CONTACT.k_r * xi + CONTACT.k_v * v
    assert sim.wall_forces()["top"][0] == pytest.approx(want, rel=1e-9)
    assert sim.wall_forces()["bottom"][0] == 0.0
    sim.diagnostics()  # (the forces at the state now)
    assert sim.forces()[0, 0, 1] == pytest.approx(-want, rel=1e-9)


def _boxed(n, seed, model, speed=0.3):
    """A cluster of n grains inside four walls, none touching them at the start."""
    spec = cluster(n, seed, model, speed=speed)
    x = spec.positions
    spec.walls = {"left": x[:, 0].min() - 0.55, "right": x[:, 0].max() + 0.55,
                  "bottom": x[:, 1].min() - 0.55, "top": x[:, 1].max() + 0.55}  # fmt: skip
    spec.hold = np.zeros(n, np.int32)
    return spec


FRICTION = Model(k1=1e-2, k2=1e-3, tangential="linear_history", k_t=20.0, mu=0.3)


@pytest.mark.parametrize("model", [Model(), FRICTION], ids=["paper", "friction"])
def test_walls_give_the_same_bits_in_every_loop_that_serves_them(model):
    """The fields loop, the register loop and the pairs kernel: a cluster in a box whose top wall moves in, the
    same derivatives, forces, counters and wall forces to the bit."""
    specs = [_boxed(12, seed, model) for seed in (1, 2, 3)]

    def run(sim):
        sim.move_walls({"top": -0.5, "left": 0.2})
        pressed = 0.0
        for _ in range(6):
            sim.advance(500)
            pressed = max(pressed, sim.wall_forces()["top"].max())
        rec = record(sim)
        rec["walls"], rec["at"], rec["pressed"] = sim.wall_forces(), sim.wall_positions(), pressed
        return rec

    recs = apart([lambda: Simulation(specs, registers=False, energy_guard=None),
                  lambda: Simulation(specs, kernel="registers", energy_guard=None),
                  lambda: Simulation(specs, kernel="pairs", energy_guard=None)], run)  # fmt: skip
    assert [r["kernel"] for r in recs] == ["", "registers", "pairs"]
    assert recs[0]["pressed"] > 0.1  # the top wall pressed on the grains
    for other in recs[1:]:
        for key in ("derivatives", "force", "sys", "energy"):
            np.testing.assert_array_equal(other[key], recs[0][key], err_msg=key)
        for side in ("top", "left", "right", "bottom"):
            np.testing.assert_array_equal(other["walls"][side], recs[0]["walls"][side])
            np.testing.assert_array_equal(other["at"][side], recs[0]["at"][side])


def test_a_moving_wall_does_not_depend_on_the_chunks_and_resumes_bit_for_bit():
    specs = [_boxed(12, seed, Model()) for seed in (1, 2, 3)]

    def whole(sim):
        sim.move_walls({"top": -0.5})
        sim.advance(1700)
        return record(sim)

    def chunked(sim):
        sim.move_walls({"top": -0.5})
        for n in (300, 1, 699):
            sim.advance(n)
        saved = sim.checkpoint()
        sim.move_walls({"top": 0.3})  # another path: the restore must put the walls' anchors back
        sim.advance(350)
        sim.restore(saved)  # back 350 steps: the rest again from the checkpoint
        sim.advance(700)
        return record(sim)

    make = lambda: Simulation(specs, energy_guard=None, kernel="registers")  # noqa: E731
    whole_rec, chunked_rec = apart([make], whole)[0], apart([make], chunked)[0]
    for key in ("derivatives", "force", "sys"):
        np.testing.assert_array_equal(chunked_rec[key], whole_rec[key], err_msg=key)


def test_walls_keep_the_energy_of_an_undamped_box():
    """No dashpot, fixed walls: the grains' energy (kinetic, pair springs and wall springs) stays as it started, to
    the scheme's error, through many wall contacts."""
    spec = _boxed(12, 4, Model(k_v=0.0, k1=0.0, k2=0.0), speed=0.5)
    sim = Simulation([spec], dt=1e-3, registers=False)
    e0 = sim.diagnostics().energy[0]
    sim.advance(20000)
    d = sim.diagnostics()
    assert abs(d.energy[0] - e0) < 1e-5 * e0
    assert d.status == ["running"]


@pytest.mark.parametrize(
    "walls, why",
    [
        ({"bottom": -0.4}, "reaches past it"),
        ({"side": 1.0}, "sides among"),
        ({"bottom": -0.6, "top": 0.2}, "apart"),
        ({"bottom": float("nan")}, "finite"),
    ],
)
def test_bad_walls_are_refused_in_one_line(walls, why):
    with pytest.raises(InputError, match=why):
        Simulation([_grain(walls=walls)])


def test_walls_are_refused_where_they_cannot_run():
    with pytest.raises(InputError, match="same sides"):
        Simulation([_grain(walls={"bottom": -1.0}), _grain(walls={"top": 1.0})])
    with pytest.raises(InputError, match="linear"):
        Simulation([_grain(model=Model(k1=0, k2=0, normal="hertz"))])
    with pytest.raises(InputError, match="lanes"):
        Simulation([_grain()], kernel="lanes")
    with pytest.raises(InputError, match="walls run in the"):
        ThreadsEngine([_grain()])
    sim = Simulation([_grain()])
    with pytest.raises(InputError, match="energy_guard=None"):
        sim.move_walls({"bottom": 0.1})
    with pytest.raises(InputError, match="a side with a wall"):
        sim.move_walls({"top": 0.0})


def test_the_plan_keeps_walls_off_the_lanes_kernel():
    """Many systems (which would take the lanes kernel) get the pairs kernel."""
    specs = [_grain() for _ in range(40)]
    assert make_engine(specs, dt=1e-3).plan.label == "registers/pairs"


@pytest.mark.parametrize("pair_loop", ["half", "gather"])
def test_the_grains_layout_takes_walls_with_the_fields_loops_bits(pair_loop):
    """The grains layout's half sweep and gather add the walls after a grain's pairs, as the fields loop does, and
    place them each step from the step count of its launches: a box whose top wall moves in, the same bits."""
    model = Model(k1=1e-2, k2=1e-3, cutoff=2.5)
    specs = [_boxed(24, seed, model) for seed in (6, 7)]

    def run(sim):
        sim.move_walls({"top": -0.4, "right": -0.1})
        pressed = 0.0
        for n in (700, 1, 599, 700):  # (chunks of any length: the launches count each system's steps)
            sim.advance(n)
            pressed = max(pressed, sim.wall_forces()["top"].max())
        rec = record(sim)
        rec["walls"], rec["pressed"] = sim.wall_forces(), pressed
        return rec

    fields, grains = apart([lambda: Simulation(specs, registers=False, energy_guard=None),
                            lambda: GrainsEngine(specs, energy_guard=None, pair_loop=pair_loop)], run)  # fmt: skip
    assert grains["layout"] == "grains" and fields["pressed"] > 0.1
    for key in ("derivatives", "force", "sys"):
        np.testing.assert_array_equal(grains[key], fields[key], err_msg=key)
    for side in ("top", "right"):
        np.testing.assert_array_equal(grains["walls"][side], fields["walls"][side])


def test_fire_settles_a_grain_between_walls_and_make_engine_gives_large_batches_the_grains_layout():
    """FIRE takes the walls' pushes with the pairs' (the same gather): a grain left pressed off-centre between two
    walls (the top one moved in by MD, then stopped) settles midway, each wall bearing k_r (d / 2 - gap / 2). 300
    grains with a cutoff and a wall get the grains layout, as without the wall."""
    from taigran.engine import Fire

    sim = Simulation([_grain(y=0.0, walls={"bottom": -0.5, "top": 0.5})], dt=1e-3, energy_guard=None, registers=False)
    sim.move_walls({"top": -0.02})
    sim.advance(2000)  # 0.04 in: the grain pushed down into the floor
    sim.move_walls({"top": 0.0})
    fire = Fire(sim, dt_start=0.01, dt_max=0.05, force_tol=1e-11)
    fire.run(200000, 1e-11)
    fire.finish()
    at = sim.wall_positions()
    assert at["top"][0] == pytest.approx(0.46, abs=1e-12)
    assert sim.positions()[0, 0, 1] == pytest.approx(-0.02, abs=1e-9)
    forces = sim.wall_forces()
    want = CONTACT.k_r * (0.5 - 0.96 / 2)
    assert forces["top"][0] == pytest.approx(want, rel=1e-8) and forces["bottom"][0] == pytest.approx(want, rel=1e-8)
    big = cluster(300, 1, Model(cutoff=2.5), speed=0.0)
    big.walls = {"bottom": float(big.positions[:, 1].min() - 0.6)}
    assert make_engine([big], dt=1e-3, cutoff=2.5).plan.layout == "grains"


@pytest.mark.parametrize(
    "walls, why",
    [({"bottom": "x"}, "real number"), ({"bottom": None}, "real number"), (["bottom"], "dict"),
     ({"bottom": -1.0, 3: 1.0}, "sides among"), ({"bottom": True}, "real number")],
)  # fmt: skip
def test_walls_of_the_wrong_kind_are_refused_in_one_line(walls, why):
    with pytest.raises(InputError, match=why):
        Simulation([_grain(walls=walls)])


def test_what_an_engine_with_walls_refuses():
    sim = Simulation([_grain()], energy_guard=None)
    for bad in ("fast", [1.0, 2.0]):
        with pytest.raises(InputError, match="velocity"):
            sim.move_walls({"bottom": bad})
    with pytest.raises(InputError, match="dict"):
        sim.move_walls(0.1)
    with pytest.raises(InputError, match="with walls"):
        sim.record_dissipation()  # the ledger books no wall's dashpot
    saved = sim.checkpoint()
    other = Simulation([_grain(walls={"top": 1.0})])
    with pytest.raises(InputError, match="same sides"):
        other.restore(saved)
    bare = Simulation([SystemSpec(np.array([[0.0, 0.0]]), np.array([A]), CONTACT)])
    with pytest.raises(InputError, match="same sides"):
        bare.restore(saved)


def test_frames_draw_each_wall_across_the_frame(tmp_path):
    """A wall is a line of its own colour across the whole frame at its position (a plane: beyond the grains too)."""
    from PIL import Image

    from taigran import render

    x = np.array([[0.0, 0.0], [2.0, 0.0]])
    view = render.fit_view((-0.5, -1.0, 2.5, 1.0), (300, 160))
    render.render_png(tmp_path / "w.png", x, 1.0, [0, 0], size=(300, 160), view=view,
                      walls={"bottom": -0.5, "left": -0.5})  # fmt: skip
    img = np.asarray(Image.open(tmp_path / "w.png").convert("RGB"))
    wall = tuple(render.WALL.to_bytes(3, "big"))
    col, row = render.world_to_pixel(np.array([[1.0, -0.5]]), view)[0]  # on the bottom wall, between the grains
    assert tuple(img[int(round(row)), int(col)]) == wall
    col, row = render.world_to_pixel(np.array([[-0.5, 0.8]]), view)[0]  # on the left wall, above the grains
    assert tuple(img[int(row), int(round(col))]) == wall
    col, row = render.world_to_pixel(np.array([[1.0, 0.5]]), view)[0]  # not on a wall
    assert tuple(img[int(row), int(col)]) != wall
