"""The cycle protocol: its path, its loop numbers on a loop whose answers are known, a frictionless strip whose
loop closes, a frictional one whose loop does not (and closes again where the contacts cannot slide), its files
and its refusals. A resume's bits are tests/test_checkpoints.py's (the "cycle" case)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import taigran
from taigran.config import load_scene
from taigran.errors import InputError
from taigran.protocols.cycle import CycleCurve, cycle, cycle_path, summarise_cycles

SMALL = {"cycles": 2, "increments": 4}


def _scene(*sets: str, **proto):
    scene = load_scene("cycle", list(sets))
    return dataclasses.replace(scene, protocol=dataclasses.replace(scene.protocol, **{**SMALL, **proto}))


def _frictionless(scene, **model):
    m = dataclasses.replace(scene.model, tangential="none", k_t=None, mu=None, **model)
    return dataclasses.replace(scene, model=m)


def test_the_path_goes_to_strain_min_then_up_and_down_with_exact_turning_points():
    proto = dataclasses.replace(load_scene("cycle").protocol, strain_min=1e-4, strain_max=3e-4, cycles=2, increments=2)
    path = cycle_path(proto)
    strains = [p[0] for p in path]
    assert strains == pytest.approx([1e-4, 2e-4, 3e-4, 2e-4, 1e-4, 2e-4, 3e-4, 2e-4, 1e-4], rel=1e-12)
    assert strains[0] == strains[4] == strains[-1] == 1e-4 and strains[2] == strains[6] == 3e-4  # exact turns
    assert [p[1:] for p in path[:5]] == [(0, "start"), (0, "loading"), (0, "loading"), (0, "unloading"),
                                         (0, "unloading")]  # fmt: skip
    assert path[-1][1:] == (1, "unloading")


def test_a_parallelogram_loop_gives_its_area_its_moduli_and_its_residual_strain():
    """Loading along F = a s, unloading (after the turning point, on both branches) along F = a s - delta: by the
    trapezoid rule, exact on straight segments, the loop's area is delta L_start (s_max - h / 2) (the turn's
    segment cuts the corner), the loading modulus (L0 / A0) a / L_start, F comes back delta short, and the
    unloading line lies delta / a to the right of the loading one (its fit pulled a little by the turning point)."""
    a, delta, L_start, n, s_max = 40.0, 2e-4, 4.0, 50, 4e-4
    up = np.linspace(0.0, s_max, n + 1)
    strain = np.concatenate([up, up[::-1][1:]])
    F = np.concatenate([a * up, a * up[::-1][1:] - delta])
    curve = CycleCurve(strain=list(strain), L=list(L_start * (1 + strain)), F=list(F), converged=[True] * len(F))
    (c,) = summarise_cycles(curve, n, L0=5.0, A0=1.0)
    assert c["hysteresis"] == pytest.approx(delta * L_start * (s_max - s_max / n / 2), rel=1e-9)
    assert c["Y_loading"] == pytest.approx(5.0 * a / L_start, rel=1e-9)
    assert c["F_residual"] == pytest.approx(-delta, rel=1e-9)
    assert c["residual_strain"] == pytest.approx(delta / a, rel=0.05)
    assert c["hysteresis_relative"] == pytest.approx(c["hysteresis"] / ((a * s_max + delta) * L_start * s_max))
    assert c["all_converged"]


def test_a_cycle_with_a_point_lost_to_divergence_has_no_numbers_and_the_others_keep_theirs():
    n = 2
    strain = [0.0, 1e-4, 2e-4, 1e-4, 0.0, 1e-4, 2e-4, 1e-4, 0.0]
    F = [0.0, 1.0, 2.0, 0.9, -0.1, 1.0, float("nan"), float("nan"), float("nan")]
    curve = CycleCurve(strain=strain, L=[4 * (1 + s) for s in strain], F=F, converged=[True] * 6 + [False] * 3)
    first, second = summarise_cycles(curve, n, L0=5.0, A0=1.0)
    assert first["hysteresis"] > 0 and first["all_converged"]
    assert second["hysteresis"] is None and second["Y_loading"] is None and not second["all_converged"]


def test_a_resume_after_a_divergence_reads_its_null_points_back_as_nan():
    """A checkpoint's JSON writes a diverged system's NaN points as null: the resume reads them back as NaN, keeps
    the system diverged and reports its cycle as null with a note, instead of failing on the nulls."""
    from taigran.protocols.cycle import _result, cycle_systems
    from taigran.protocols.pull import start_systems

    scene = _scene(cycles=1, increments=1)
    lattice, specs = start_systems(scene, settle=False)
    path = cycle_path(scene.protocol)
    curve = {"strain": [p[0] for p in path], "L": [4.3, None, None], "F": [0.0, None, None], "contacts": [0, 0, 0],
             "converged": [True, False, False], "cycle": [0, 0, 0], "branch": [p[2] for p in path]}  # fmt: skip
    meta = {"stage": "cycle", "k": len(path), "curves": [curve], "L_start": [4.3]}
    resume = {"meta": meta, "sim": {"cycle_x": np.array([sp.positions for sp in specs])}}
    curves, L_start, k = cycle_systems(scene, specs, resume=resume)
    assert k == len(path) and np.isnan(curves[0].F[1]) and np.isnan(curves[0].L[2])
    res = _result(scene, lattice, specs, curves, L_start, 0.0, k)
    assert res.systems[0]["cycles"][0]["hysteresis"] is None
    assert res.notes == ["000 00 000 00 000 00: diverged at point 2 (strain 0.0004): no numbers from that cycle on"]


@pytest.fixture(scope="module")
def frictional():
    """The scene's frictional strip, two cycles of four steps, and the same with contacts that cannot slide."""
    slides = cycle(_scene())
    sticks = cycle(_scene("model.mu=1e6"))
    return slides, sticks


def test_a_frictionless_elastic_strip_traces_no_loop():
    """No friction, no dashpot, FIRE: every settled state is the unique minimum at its length, so unloading
    retraces loading: no loop area, the same modulus both ways, no residual strain."""
    scene = _frictionless(_scene(settle="fire"), k_v=0.0)
    res = cycle(scene)
    (sy,) = res.systems
    assert sy["all_converged"] and len(sy["cycles"]) == 2 and sy["points"] == 1 + 2 * 2 * 4
    for c in sy["cycles"]:
        assert abs(c["hysteresis_relative"]) < 1e-5
        assert c["Y_unloading"] == pytest.approx(c["Y_loading"], rel=1e-5)
        assert abs(c["residual_strain"]) < 1e-8


def test_a_frictional_strip_dissipates_in_its_first_cycle_and_less_in_its_second(frictional):
    """With friction (k_t = 20, mu = 0.3) the contacts slide under load and stick on the way back: the loop
    opens (measured 2026-12-25: 2.5e-3 of its bounding box at eight steps a branch) and shakes down in the
    second cycle. With mu so large that nothing slides the springs store what they take: the loop closes."""
    slides, sticks = frictional
    first, second = slides.systems[0]["cycles"]
    assert slides.systems[0]["all_converged"]
    assert first["hysteresis"] > 0 and first["hysteresis_relative"] > 1e-3
    assert 0 < second["hysteresis"] < first["hysteresis"]
    assert first["F_residual"] < 0  # the force does not come back: the stuck springs hold some of it
    for c in sticks.systems[0]["cycles"]:
        assert abs(c["hysteresis_relative"]) < first["hysteresis_relative"] / 100


def _at_rate(rate: float):
    """The frictionless strip with its dashpots (k_v = 0.5), cycled once at ``rate`` by its right end, 40 points a
    branch, its start point settled by MD."""
    scene = _frictionless(_scene(rate=rate, move="end", increments=40, cycles=1))
    return cycle(scene)


def test_at_a_set_rate_the_dashpots_open_a_loop_that_their_force_accounts_for():
    """At a rate slow beside the strip's ring-down (t = 10, docs: relax), its response is elastic plus a viscous force
    F_v proportional to the end's speed: the same moduli both ways (the quasi-static one, 43.494 with the end moved),
    a force that does not come back at the cycle's end by F_v (the end then moving back at that speed), a loop area of
    2 F_v times the length's range (loading and unloading each pay F_v over it, less the ring-downs after the
    reversals, in which F_v builds up: measured 0.996 of it at rate 1e-6, 0.951 at 2e-6, 0.924 at 4e-6), all
    doubling with the rate."""
    out = {}
    for rate, share in ((1e-6, 0.99), (2e-6, 0.94)):
        res = _at_rate(rate)
        (sy,) = res.systems
        (c,) = sy["cycles"]
        assert res.rate_run == pytest.approx(rate, rel=1e-9) and sy["points"] == 1 + 2 * 40
        assert c["Y_loading"] == pytest.approx(43.494, rel=2e-4) and c["Y_unloading"] == pytest.approx(43.494, rel=2e-4)
        span = np.ptp(res.curves[0]["L"])
        F_v = -c["F_residual"]
        assert F_v > 0 and share < c["hysteresis"] / (2 * F_v * span) < 1.0
        out[rate] = c
    assert out[2e-6]["hysteresis"] / out[1e-6]["hysteresis"] == pytest.approx(2.0, rel=0.07)
    assert out[2e-6]["F_residual"] / out[1e-6]["F_residual"] == pytest.approx(2.0, rel=0.03)


def test_the_cycle_scene_writes_its_points_its_cycles_and_its_plot(tmp_path):
    record = taigran.run_scene("cycle", ["protocol.cycles=1", "protocol.increments=2"], out=tmp_path)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["settle"] == "md" and data["points"] == 5 and data["complete"]
    (sy,) = data["systems"]
    assert {"Y_loading", "Y_unloading", "hysteresis", "hysteresis_relative", "residual_strain"} <= set(sy["cycles"][0])
    points = (tmp_path / "cycle.csv").read_text().splitlines()
    assert points[0].split(",")[:5] == ["system", "config", "strain", "L", "F"] and len(points) == 1 + 5
    assert len((tmp_path / "cycles.csv").read_text().splitlines()) == 2
    assert (tmp_path / "cycle.png").stat().st_size > 1000
    assert "hysteresis" in record.result.summary()


@pytest.mark.parametrize(
    ("sets", "field"),
    [
        (["protocol.settle=fire"], r"protocol\.settle = 'fire'.*md with a tangential law"),
        (["protocol.strain_max=0.0"], r"protocol\.strain_max.*above protocol\.strain_min"),
        (["protocol.strain_max=0.7"], r"protocol\.strain_max.*between -0\.5 and 0\.5"),
        (["protocol.cycles=0"], r"protocol\.cycles"),
        (["protocol.increments=0"], r"protocol\.increments"),
        (["protocol.settle=newton"], r"protocol\.settle"),
        (["model.k_v=0"], r"protocol\.settle = 'md'.*model\.k_v > 0 with a tangential law"),
        (["backend.precision=f32"], r"protocol\.force_tol.*3e-05 with backend\.precision = f32"),
        (["backend.precision=f32", "protocol.force_tol=3e-5"], r"protocol\.kinetic_tol.*1e-09"),
        (["protocol.rate=1e-6"], r"protocol\.move = 'affine'.*\"end\" with protocol\.rate > 0"),
        (["protocol.rate=-1"], r"protocol\.rate = -1.*a strain rate >= 0"),
        (["protocol.rate=1e-12", "protocol.move=end"], r"protocol\.rate = 1e-12 .*at most 2147483647 steps"),
        (["protocol.rate=true", "protocol.move=end"], r"protocol\.rate = True is not valid: a number"),
        (
            [
                "protocol.rate=1e-6",
                "protocol.move=end",
                "backend.precision=f32",
                "protocol.force_tol=3e-5",
                "protocol.kinetic_tol=1e-9",
            ],
            r"protocol\.rate = 1e-06 .*with backend\.precision = f32",
        ),
    ],
)
def test_bad_cycle_fields_are_refused_with_one_line(sets, field):
    with pytest.raises(InputError, match=field) as exc:
        load_scene("cycle", sets)
    assert "\n" not in str(exc.value)
