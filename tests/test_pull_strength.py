"""Beyond one pull: the dynamic (set end speed) variant and its quasi-static limit, the strength map's
placements and Pareto front, and the held-coordinate motion the dynamic pull is built on."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest

import taigran
from taigran.config import load_scene
from taigran.engine import HOLD_X, LEFT_END, NOT_END, RIGHT_END, Simulation, SystemSpec
from taigran.errors import InputError
from taigran.estimate import stages_of
from taigran.lattice import Lattice
from taigran.model import Model
from taigran.paper import TABLE1_Y1
from taigran.protocols import PROTOCOLS
from taigran.protocols.pull import mark_pareto, pull_configs

STRIP = 'assembly.configs=["000 00 000 00 000 00"]'


def _strip_spec(model: Model) -> SystemSpec:
    lat = Lattice(6, 3, model.diameter)
    end = np.where(lat.left, LEFT_END, np.where(lat.right, RIGHT_END, NOT_END))
    hold = np.where(end != NOT_END, HOLD_X, 0)
    return SystemSpec(lat.positions.copy(), np.zeros(lat.n, np.int32), model, hold=hold, end=end)


@pytest.mark.parametrize("scheme", ["gear5", "verlet"])
def test_held_coordinates_move_by_exactly_the_set_speed(scheme):
    """The right end column's x advances by v dt a step (the corrector never touches it); the left
    end's x stays; the ends' y stay free (they move under the forces)."""
    spec = _strip_spec(Model())
    dt, v, n = 1e-2, 3e-3, 400
    sim = Simulation([spec], dt=dt, scheme=scheme, energy_guard=None)
    x0 = sim.positions()[0]
    velocity = np.zeros((1, spec.n, 2))
    right, left = spec.end == RIGHT_END, spec.end == LEFT_END
    velocity[0, right, 0] = v
    sim.move_held(velocity)
    sim.advance(n)
    x = sim.positions()[0]
    np.testing.assert_allclose(x[right, 0] - x0[right, 0], n * v * dt, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(x[left, 0], x0[left, 0])
    assert np.abs(x[~(left | right)] - x0[~(left | right)]).max() > 1e-6  # the interior follows


def test_move_held_refuses_an_engine_whose_energy_guard_is_on():
    sim = Simulation([_strip_spec(Model())], dt=1e-2)
    with pytest.raises(ValueError, match="energy_guard=None"):
        sim.move_held(np.zeros((1, 15, 2)))


def _dynamic(speeds, **proto):
    scene = load_scene("pull_rate", [STRIP])
    return dataclasses.replace(scene, protocol=dataclasses.replace(scene.protocol, speeds=speeds, **proto))


def test_the_quasi_static_pull_is_the_slow_rate_limit_of_the_dynamic_one():
    """The all-A strip: F_max at end speeds 1e-3, 1e-4, 1e-5 comes closer to the quasi-static F_max at
    each tenfold slowdown and within 0.3% at the slowest (measured 2026-12-16: +6.1%, +0.47%, +0.06%)."""
    qs = (
        PROTOCOLS["pull"]
        .run(
            dataclasses.replace(
                _dynamic([1e-4]),
                protocol=dataclasses.replace(load_scene("pull", [STRIP]).protocol, max_strain=3e-3, after_separation=2),
            )  # fmt: skip
        )
        .systems[0]
    )
    dyn = PROTOCOLS["pull"].run(_dynamic([1e-3, 1e-4, 1e-5])).systems
    assert [sy["speed"] for sy in dyn] == [1e-3, 1e-4, 1e-5]
    err = [abs(sy["F_max"] / qs["F_max"] - 1) for sy in dyn]
    assert err[0] > err[1] > err[2] and err[2] < 3e-3, err
    assert dyn[0]["F_max"] > qs["F_max"]  # the fast pull overshoots: inertia and the dashpots add to the binding
    for sy in dyn:
        assert sy["separation_strain"] is not None and sy["strain_rate"] == pytest.approx(sy["speed"] / sy["L_start"])
        assert sy["peak_resolved_to"] == 1e-4


def test_a_dynamic_pull_samples_every_increment_of_strain_and_stops_after_its_separation():
    res = PROTOCOLS["pull"].run(_dynamic([1e-4], max_strain=2e-3, after_separation=3))
    c, sy = res.curves[0], res.systems[0]
    assert res.method == "dynamic" and c["strain"][0] == pytest.approx(0, abs=1e-12)
    np.testing.assert_allclose(np.diff(c["strain"]), 1e-4, rtol=1e-3)  # whole steps: 1e-4 L / (v dt) rounded
    split = c["connected"].index(False)
    assert len(c["F"]) == split + 4  # the separation, then three samples more
    assert sy["separation_strain"] == c["strain"][split]


def test_fit_increment_sets_the_spacing_of_Y1s_points():
    scene = load_scene("pull", [STRIP, "protocol.fit_increment=2e-5", "protocol.max_strain=1e-3"])
    res = PROTOCOLS["pull"].run(scene)
    strain = res.curves[0]["strain"]
    np.testing.assert_allclose(strain[:4], [0, 2e-5, 4e-5, 6e-5], atol=1e-15)
    assert strain[4] == pytest.approx(6e-5 + 1e-4)  # then the full increment
    assert res.systems[0]["Y1_points"] == 4


def test_n_interstitial_adds_every_placement_once_after_the_configs():
    scene = load_scene("strength_map")
    configs = pull_configs(scene)
    assert configs[:6] == list(TABLE1_Y1)
    assert len(configs) == 124 and len({c.replace(" ", "") for c in configs}) == 124  # two of Table 1 have 3 I
    assert scene.protocol.batch_shape(scene) == (124, 15)
    rate = load_scene("pull_rate", ["protocol.n_interstitial=[1]"])
    assert rate.protocol.batch_shape(rate) == (11 * 3, 15)  # the all-A strip and 10 placements, x 3 speeds
    alone = load_scene("pull", ["assembly.configs=[]", "protocol.n_interstitial=[0, 10]"])
    assert pull_configs(alone) == ["000 00 000 00 000 00", "000 11 111 11 111 00"]


def test_the_pareto_front_is_the_upper_right_of_Y1_against_F_max():
    pts = [(1.0, 5.0), (2.0, 4.0), (2.0, 3.0), (0.5, 5.0), (3.0, 1.0), (1.5, 1.5), (None, 9.0)]
    systems = [{"config": str(k), "Y1": y, "F_max": f} for k, (y, f) in enumerate(pts)]
    mark_pareto(systems)
    assert [sy["pareto"] for sy in systems] == [True, True, False, False, True, False, None]
    systems = [{"config": "a", "Y1": 1.0, "F_max": 1.0, "speed": 1.0}, {"config": "a", "Y1": 2.0, "F_max": 2.0,
               "speed": 2.0}]  # fmt: skip
    mark_pareto(systems)
    assert all(sy["pareto"] for sy in systems)  # fronts are per end speed
    systems = [{"config": "a", "Y1": 1.0, "F_max": 1.0}, {"config": "b", "Y1": 1.00005, "F_max": 1.00005}]
    mark_pareto(systems, tol=1e-4)
    assert all(sy["pareto"] for sy in systems)  # within the tolerance: a tie
    mark_pareto(systems, tol=1e-5)
    assert [sy["pareto"] for sy in systems] == [False, True]


def test_a_small_strength_map_writes_its_plot_and_front(tmp_path):
    """The map's pipeline on the 10 one-interstitial placements (the full scene is 124 systems, ~21 s)."""
    scene = load_scene(
        "strength_map", ["assembly.configs=[]", "protocol.n_interstitial=[1]", "protocol.max_strain=2e-3"]
    )
    res = PROTOCOLS["pull"].run(scene)
    res.write(tmp_path, scene)
    assert (tmp_path / "strength_map.png").stat().st_size > 10_000 and (tmp_path / "pull.png").exists()
    front = [sy for sy in res.systems if sy["pareto"]]
    assert front and res.pareto_front == [sy["config"] for sy in front]
    tol = scene.protocol.front_tol
    for sy in front:  # nothing beats a front member clearly on both axes
        assert not any(o["Y1"] > sy["Y1"] * (1 + tol) and o["F_max"] > sy["F_max"] * (1 + tol) for o in res.systems)
    assert "front" in res.summary().splitlines()[0]
    by = {sy["config"]: sy for sy in res.systems}
    for cfg, sy in by.items():  # a placement and its up-down mirror image are the same strip
        cols = cfg.split()
        mirror = by[" ".join(c[::-1] for c in cols)]
        assert sy["F_max"] == pytest.approx(mirror["F_max"], rel=1e-6)
        assert sy["Y1"] == pytest.approx(mirror["Y1"], rel=1e-5)


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("protocol.speeds=[]", "protocol.speeds"),
        ("protocol.speeds=[1e-3, -1e-3]", "protocol.speeds"),
        ("protocol.speeds=[1e-3, 1e-3]", "protocol.speeds"),
        ('protocol.method="fast"', "protocol.method"),
        ("protocol.fit_increment=1e-3", "protocol.fit_increment"),
        ("protocol.n_interstitial=[11]", "protocol.n_interstitial[0]"),
    ],
)
def test_bad_pull_input_is_refused_by_name(override, field):
    with pytest.raises(InputError) as exc:
        load_scene("pull_rate", [override])
    assert exc.value.field == field


def test_the_estimate_counts_the_dynamic_pulls_md_steps():
    scene = load_scene("pull_rate")
    rest, stage = stages_of(scene)
    assert rest.label.startswith("rest state") and rest.systems == 1
    L0 = Lattice(6, 3, 1.0).L0
    assert stage.systems == 3 and stage.steps == int(np.ceil(3e-3 * L0 / (1e-5 * 1e-2)))


DYNAMIC_ARGS = [
    "pull_rate", "--set", "protocol.speeds=[1e-6]", "protocol.max_strain=0.002", "protocol.after_separation=100000",
    "output.plot=false",
]  # fmt: skip
STEP = re.compile(r"pull \(MD, end speeds [^)]*\): .*step (\d+)")


def test_a_dynamic_pull_interrupted_mid_run_resumes_to_the_uninterrupted_bits(tmp_path):
    from test_interrupts import _cli, _physics, signal_when

    def stepping(line: str) -> bool:  # the first chunk's line (plain lines come every 5 s after it)
        return bool(STEP.search(line)) and "0/1 systems done" in line

    # The uninterrupted run in this process (a child's start and compiles saved: the one-strip MD kernels
    # are compiled here already); its results.json is the CLI's. The signal and the resume need real CLIs.
    taigran.run_scene(DYNAMIC_ARGS[0], DYNAMIC_ARGS[2:], out=tmp_path / "whole")
    cut = tmp_path / "cut"
    rc, _, text = signal_when(DYNAMIC_ARGS, cut, stepping, what="the dynamic pull stepping")
    assert rc == 130, f"exit {rc}: {text}"
    partial = json.loads((cut / "results.json").read_text())
    assert partial["complete"] is False and 1 <= partial["systems"][0]["points"] < 19
    resumed = _cli("--quiet", "--resume", str(cut))
    assert resumed.returncode == 0, resumed.stderr
    a, b = _physics(cut), _physics(tmp_path / "whole")
    assert a["complete"] and len(a["curves"][0]["F"]) >= 19
    assert a == b
