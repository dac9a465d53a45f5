"""The reproduction's verdict (taigran.readings): the space, its scores, the look-elsewhere test, and each
reading's values against a direct run of that reading's scene."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys

import numpy as np
import pytest

import taigran
from taigran import analysis, readings
from taigran.lattice import Lattice
from taigran.protocols.reproduce import reproduction_variants
from taigran.protocols.settle import binding_tension, strain_systems

CONFIGS = list(readings.CONFIGS)
# Five strains from the rest length: the contact branch and past the opening of the contacts.
STRAINS = [-1e-4, -5e-5, 0.0, 1e-3, 1.2e-3]


# ------------------------------------------------------------------ the look-elsewhere test
def test_a_space_holding_the_exact_ordering_and_nothing_else_gives_p_one_in_720():
    target = readings.PAPER
    t = readings.look_elsewhere(target[None, :] * 7.0)  # any monotone image of the paper's values
    assert t["best"] == pytest.approx(1.0)
    assert t["p"] == pytest.approx(1 / 720)


def test_a_space_holding_every_ordering_matches_each_as_well_as_the_papers():
    perms = np.array([readings.PAPER[list(p)] for p in itertools.permutations(range(6))])
    t = readings.look_elsewhere(perms)
    assert t["p"] == 1.0 and t["best"] == pytest.approx(1.0)
    assert min(t["best_by_ordering"]) == pytest.approx(1.0)


def test_the_reversed_ordering_alone_is_matched_worst_and_undefined_readings_are_left_out():
    reversed_ = -readings.PAPER[None, :]  # rho = -1 with the paper: every other ordering is matched better
    bad = np.full((1, 6), np.nan)
    t = readings.look_elsewhere(np.vstack([reversed_, bad]))
    assert t["readings"] == 1
    assert t["best"] == pytest.approx(-1.0)
    assert t["p"] == 1.0  # every ordering is matched at least as well as the paper's (-1)
    assert readings.look_elsewhere(bad)["p"] is None


def test_rank_correlation_gives_ties_their_average_rank_and_rounding_makes_ties():
    assert readings.average_ranks(np.array([3.0, 1.0, 2.0, 2.0])).tolist() == [3.0, 0.0, 1.5, 1.5]
    a = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert readings.rank_correlation(a, a) == pytest.approx(1.0)
    assert readings.rank_correlation(a, -a) == pytest.approx(-1.0)
    assert np.isnan(readings.rank_correlation(np.ones(6), a))
    # Spearman with ties: Pearson of average ranks (checked by hand: ranks 0, 0.5*(1+2) twice, 3, 4, 5)
    b = np.array([1.0, 2.0, 2.0, 4.0, 5.0, 6.0])
    rb = np.array([0.0, 1.5, 1.5, 3.0, 4.0, 5.0])
    assert readings.rank_correlation(b, a) == pytest.approx(np.corrcoef(rb, np.arange(6.0))[0, 1])
    assert readings.round_significant(np.array([0.11536, 0.11559, -0.0123449, 0.0])).tolist() == [
        0.12,
        0.12,
        -0.012,
        0.0,
    ]
    assert readings.same_order(np.array([0.11536, 0.11559]), np.array([0.11559, 0.11536])) is False
    assert readings.same_order(np.array([0.11536, 0.11559]), np.array([0.11559, 0.11536]), rounded=True) is True


def test_score_states_magnitude_only_where_all_six_are_positive():
    C = readings.concentrations()
    s = readings.score(readings.PAPER * 10.0, C)
    assert s["rms_log10"] == pytest.approx(1.0) and s["rho"] == pytest.approx(1.0)
    assert s["max_intermediate"] is True  # the paper's largest, 0.0122, is at C = 0.267
    flipped = readings.PAPER.copy()
    flipped[0] = -1.0
    assert readings.score(flipped, C)["rms_log10"] is None


def test_the_space_declares_over_a_thousand_readings_each_once():
    space = readings.reading_space(24)
    assert len(space) >= 1000 and len(set(space)) == len(space)
    assert not any(r.sample == "mean t = 40..50" and r.force == "binding only" for r in space)
    assert {r.eq12 for r in space if r.sample == "settled"} == {"dt^2/(2m)"}  # a settled state has no dt
    assert {r.size for r in space} == set(readings.WINDOW_SIZES)
    assert max(r.start + r.size for r in space) == 24


def test_eq15_along_an_axis_is_fit_modulus_to_the_bit():
    rng = np.random.default_rng(3)
    L, F = rng.random((50, 4)), rng.random((50, 4)) * 1e-2
    y = analysis.eq15(L, F, 4.33, 2.5)
    assert [analysis.fit_modulus(a, b, 4.33, 2.5).Y1 for a, b in zip(L, F, strict=True)] == y.tolist()
    assert np.isnan(analysis.eq15(np.arange(3.0), np.ones(3), 4.33, 2.5))


# ------------------------------------------------------------------ the runs behind the readings
def _scene(overrides: list[str]):
    return taigran.load_scene("table1", overrides)


def _small_space() -> object:
    """The shipped sweep of the readings cut to one simulation and its perturbed twin at five strains."""
    from taigran.sweep.points import read_sweep_file, shipped_sweep

    spec = read_sweep_file(str(shipped_sweep(readings.SWEEP)))
    spec.grid = {
        "protocol.strain_origin": ["rest"],
        "model.k_EE": [1e-2],
        "model.mass": [1.0],
        "protocol.perturb": [0.0, readings.PERTURBATION],
    }
    spec.set = {"protocol.strains": STRAINS}
    return spec


@pytest.fixture(scope="module")
def space(tmp_path_factory):
    """run_space on the small space, in this process: (root, its verdict, its runs)."""
    root = tmp_path_factory.mktemp("readings")
    result = readings.run_space(root, 0, quiet=True, spec=_small_space(), figures=False)
    return root, result, readings.load_runs(root / "runs")


@pytest.fixture()
def space_runs(space):
    return space[2], None


def test_a_second_run_of_the_space_runs_nothing_again_and_gives_the_same_verdict(space):
    root, first, _ = space
    assert first["points_run"] == 2 and first["points_reused"] == 0
    again = readings.run_space(root, 0, quiet=True, spec=_small_space(), figures=False)
    assert again["points_run"] == 0 and again["points_reused"] == 2
    timing = ("wall_s", "analysis_s", "points_run", "points_reused", "_values", "_table")
    strip = lambda r: json.loads(json.dumps({k: v for k, v in r.items() if k not in timing}, default=str))  # noqa: E731
    assert strip(again) == strip(first)
    saved = json.loads((root / "verdict.json").read_text())
    space = readings.reading_space(len(STRAINS))
    assert saved["readings"] == first["readings"] == len(space)
    # defined: only the readings of the one simulation run (rest origin, k_EE = k1, Eq. 12 as taigran's)
    ran = [r for r in space if (r.origin, r.k_EE, r.eq12) == ("rest", "k1", "dt^2/(2m)")]
    assert 0 < saved["defined"] <= len(ran)
    assert (root / "readings.csv").read_text().count("\n") == first["readings"] + 1


def test_each_reading_is_the_direct_run_of_its_scene(space_runs):
    """A reading's six values equal Eq. 15 in a run of that reading's own scene: its window as the strains,
    its origin, its mode (settled and the paper's t = 50), its force (the tension, the right end)."""
    runs, _ = space_runs
    checks = [
        (readings.Reading("rest", "k1", "dt^2/(2m)", "settled", "tension", 0, 3), "settled", "Y1"),
        (readings.Reading("rest", "k1", "dt^2/(2m)", "settled", "right end", 3, 2), "settled", "Y1_right"),
        (readings.Reading("rest", "k1", "dt^2/(2m)", "t = 50", "tension", 1, 2), "paper", "Y1_paper"),
    ]
    for reading, mode, key in checks:
        ours = readings.y1_values(runs, reading)
        window = STRAINS[reading.start : reading.start + reading.size]
        direct = taigran.run_scene(
            _scene([f"protocol.strains={window}", "protocol.strain_origin=rest", f"protocol.modes=['{mode}']"]),
            write=False,
        )
        theirs = np.array([next(r[key] for r in direct.result.rows if r["config"] == c) for c in CONFIGS])
        np.testing.assert_allclose(ours, theirs, rtol=1e-9, err_msg=reading.name(STRAINS))


def test_the_other_forces_are_read_from_the_same_systems(space_runs):
    runs, _ = space_runs
    base = dict(origin="rest", k_EE="k1", eq12="dt^2/(2m)", sample="t = 50", start=0, size=3)
    y = {f: readings.y1_values(runs, readings.Reading(force=f, **base)) for f in readings.FORCES}
    np.testing.assert_allclose(y["both summed"], 2 * y["tension"], rtol=1e-12)
    assert np.all(np.isfinite(y["binding only"]))
    assert not np.allclose(y["left end"], y["tension"])  # t = 50 is not settled: the ends differ
    mean = readings.y1_values(runs, readings.Reading(force="tension", **{**base, "sample": "mean t = 40..50"}))
    assert np.all(np.isfinite(mean)) and not np.array_equal(mean, y["tension"])


def test_the_perturbed_start_moves_every_free_grain_by_the_stated_amount_and_no_held_one():
    one = ["protocol.strains=[0.0,1e-3]", "protocol.configs=['000 00 000 00 000 00']"]
    scene, plain = _scene([*one, "protocol.perturb=1e-9"]), _scene(one)
    _, moved = strain_systems(scene, reproduction_variants(scene))
    _, still = strain_systems(plain, reproduction_variants(plain))
    d = np.linalg.norm(moved[0].positions - still[0].positions, axis=1)
    held = moved[0].hold != 0
    assert np.all(d[held] == 0) and np.all((d[~held] > 1e-11) & (d[~held] < 1e-8))
    again = strain_systems(scene, reproduction_variants(scene))[1][0].positions
    assert np.array_equal(again, moved[0].positions)  # seeded


@pytest.mark.parametrize("value", [-1e-9, 0.5, "big"])
def test_a_perturbation_out_of_range_is_one_line(value):
    with pytest.raises(taigran.InputError, match="protocol.perturb"):
        _scene([f"protocol.perturb={value!r}" if isinstance(value, str) else f"protocol.perturb={value}"])


def test_the_binding_alone_is_the_sum_of_k_over_r_squared_on_the_end_columns():
    """binding_tension (the engine's loop on shrunk grains) against an independent NumPy sum, on a compressed
    strip whose contacts push: the total tension differs from the binding's."""
    scene = _scene(["protocol.strains=[-2e-3,-1e-3]", "model.k_EE=0.0"])
    variants = reproduction_variants(scene)
    lattice, specs = strain_systems(scene, variants)
    pos = np.array([s.positions for s in specs])
    ours = binding_tension(scene, specs, pos)
    k1, k2 = 1e-2, 1e-5
    left, right = Lattice().left, Lattice().right
    for b, spec in enumerate(specs):
        x, t = spec.positions, spec.types
        f = np.zeros((len(x), 2))
        for i in range(len(x)):
            for j in range(len(x)):
                if i == j:
                    continue
                ends = (left[i] or right[i]) and (left[j] or right[j])
                k = 0.0 if ends else (k2 if t[i] == t[j] == taigran.model.I else k1)
                r = x[i] - x[j]
                f[i] -= k / np.linalg.norm(r) ** 3 * r
        expected = (f[left, 0].sum() - f[right, 0].sum()) / 2
        assert ours[b] == pytest.approx(expected, rel=1e-12)
    d = taigran.protocols.settle.make_engine(scene, specs).diagnostics()
    assert not np.allclose((d.f_left - d.f_right) / 2, ours)  # the contacts push too


# ------------------------------------------------------------------ the report's section
def test_the_verdict_section_replaces_itself_and_the_plain_report_keeps_it():
    block = f"{readings.BEGIN}\nverdict one\n{readings.END}\n"
    text = readings.splice("# Title\n\nbody\n", block)
    assert text.endswith(block) and "body" in text
    again = readings.splice(text, block.replace("one", "two"))
    assert "verdict two" in again and "verdict one" not in again and again.count(readings.BEGIN) == 1
    assert readings.section_of(again) == block.replace("one", "two")
    assert readings.section_of("# no section") is None


@pytest.mark.parametrize("args", [["--readings", "--set", "model.k1=1"], ["--workers", "2"],
                                  ["--readings", "--workers", "-1"]])  # fmt: skip
def test_the_reports_readings_options_refuse_what_they_cannot_do_in_one_line(args, tmp_path):
    p = subprocess.run([sys.executable, "-m", "taigran.report", "--runs", str(tmp_path), *args],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("taigran: error:"), p.stderr
