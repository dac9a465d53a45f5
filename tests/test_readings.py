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
    """The shipped sweep of the readings cut to one origin and k_EE, both Eq. 12 factors and the perturbed twin,
    at five strains (4 points)."""
    from taigran.sweep.points import read_sweep_file, shipped_sweep

    spec = read_sweep_file(str(shipped_sweep(readings.SWEEP)))
    spec.grid = {
        "protocol.strain_origin": ["rest"],
        "model.k_EE": [1e-2],
        "model.mass": [1.0, 0.5],
        "protocol.perturb": spec.grid["protocol.perturb"],  # the shipped perturbation, and none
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
    assert first["points_run"] == 4 and first["points_reused"] == 0
    again = readings.run_space(root, 0, quiet=True, spec=_small_space(), figures=False)
    assert again["points_run"] == 0 and again["points_reused"] == 4
    timing = ("wall_s", "analysis_s", "points_run", "points_reused", "_values", "_table")
    strip = lambda r: json.loads(json.dumps({k: v for k, v in r.items() if k not in timing}, default=str))  # noqa: E731
    assert strip(again) == strip(first)
    saved = json.loads((root / "verdict.json").read_text())
    space = readings.reading_space(len(STRAINS))
    assert saved["readings"] == first["readings"] == len(space)
    # defined: exactly the readings of the simulations run (rest origin, k_EE = k1), every one of them (no
    # system of this small space fails to settle, and every force varies with L)
    ran = [r for r in space if (r.origin, r.k_EE) == ("rest", "k1")]
    assert saved["defined"] == len(ran)
    assert saved["perturbation"] == max(_small_space().grid["protocol.perturb"]) == 1e-9  # as the docs say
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


@pytest.mark.parametrize("stop", ["sweep", "between"])
def test_a_stopped_readings_run_exits_130_with_one_line_saying_to_rerun(stop, tmp_path, monkeypatch, capsys):
    """Ctrl-C in a sweep of the space (the sweep keeps its finished points: tests/test_sweep_edges.py) or
    between its sweeps: exit 130, one line, REPRODUCTION.md not touched."""
    from taigran import report
    from taigran.sweep.driver import SweepInterrupted

    def stopped(root, workers, **_):
        raise SweepInterrupted(root / "runs", 3, 16) if stop == "sweep" else KeyboardInterrupt

    monkeypatch.setattr(readings, "run_space", stopped)
    assert report.main(["--readings", "--runs", str(tmp_path), "--workers", "0"]) == 130
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "rerun the same command" in err
    assert ("3 of 16 points complete" in err) == (stop == "sweep")
    assert not (tmp_path / "REPRODUCTION.md").exists()


def test_the_other_eq12_factor_is_the_twin_and_a_settled_state_hardly_depends_on_it(space):
    _, _, runs = space
    C = readings.concentrations()
    timed = readings.Reading("rest", "k1", "dt^2/(2m)", "t = 50", "tension", 0, 3)
    other = readings.Reading("rest", "k1", "dt^2/m", "t = 50", "tension", 0, 3)
    v, w = readings.y1_values(runs, timed), readings.y1_values(runs, other)
    assert not np.allclose(v, w, rtol=1e-3)  # half the mass: another state at t = 50
    row = readings.table_row(timed, STRAINS, v, readings.y1_values(runs, timed, perturbed=True),
                             readings.y1_values(runs, timed, eq12=readings.other_eq12(timed)), C)  # fmt: skip
    assert row["rho_eq12_other"] == pytest.approx(float(readings.rank_correlation(w, readings.PAPER)))
    settled = readings.Reading("rest", "k1", "dt^2/(2m)", "settled", "tension", 0, 3)
    a, b = readings.y1_values(runs, settled), readings.y1_values(runs, settled, eq12="dt^2/m")
    # FIRE to a residual of 1e-7 from another mass: the same state to that tolerance, which on the soft gap
    # branch of the last row (L* 19 % short of the lattice) leaves Y1 some percent apart
    np.testing.assert_allclose(a[:5], b[:5], rtol=1e-4)
    assert not np.array_equal(a, b) and np.sign(a[5]) == np.sign(b[5])


def test_the_verdict_picks_its_best_readings_among_the_positive_ones_and_says_so():
    """A synthetic space: one reading near the paper in magnitude with its order scrambled, one far off in
    magnitude with the paper's order to 2 s.f., one with the best raw rho from sub-1 % differences, one with
    a negative value (left out of the headline), one flipped by the perturbation (not robust)."""
    C = readings.concentrations()
    paper = readings.PAPER
    near = paper[[1, 0, 2, 3, 5, 4]] * 1.5  # within 1.5x, two swaps
    ordered = paper * 100.0
    raw = 0.115 + 1e-4 * np.argsort(np.argsort(paper))  # the paper's order in the 4th figure only
    negative = -paper
    space = [readings.Reading("rest", "k1", "dt^2/(2m)", "settled", "tension", k, 2) for k in range(5)]
    flipped = ordered[::-1].copy()
    values = np.array([near, ordered, raw, negative, ordered * 1.01])
    twins = [near, ordered, raw, negative, flipped]  # the last one's ranking changes under the perturbation
    table = [readings.table_row(r, list(range(6)), v, w, v, C) for r, v, w in zip(space, values, twins, strict=True)]
    v = readings.verdict(space, values, table)
    assert v["all_positive"] == 4 and v["defined"] == 5 and v["robust"] == 3
    assert v["best_magnitude"] == 0
    assert v["best_ranking"] == 1  # rho = 1 to 2 s.f. (the 4th reading ties it but is larger in rms)
    # rho = 1 for three; the raw one is nearest in magnitude; rounded it is 0.12 six times: no ranking
    assert v["best_ranking_raw"] == 2 and table[2]["rho_rounded"] is None
    assert v["best_ranking_robust"] == 1
    assert v["look_elsewhere"]["positive"]["readings"] == 4
    assert v["look_elsewhere"]["defined"]["readings"] == 5
    # the paper's exact order, and the near one's (a permutation of the paper's values): 2 orderings of 720
    assert v["look_elsewhere"]["positive"]["p"] == pytest.approx(2 / 720)
    text = readings.verdict_markdown({**v, "rows": {role: table[v[role]] for role in readings.ROLES},
                                      "figures": {}, "strains": list(range(6)), "perturbation": 1e-9,
                                      "simulations": 1, "points_run": 1, "points_reused": 0, "wall_s": 1.0,
                                      "analysis_s": 0.1}, "f.png", "cmd", "today")  # fmt: skip
    assert "p = 0.00278" in text and "unlikely by chance" in text and "4 with all six positive" in text


def test_the_binding_alone_with_a_cutoff_leaves_out_the_pairs_beyond_it():
    scene = _scene(["protocol.strains=[-2e-3,-1e-3]", "model.cutoff=2.5", "model.k_EE=0.0"])
    variants = reproduction_variants(scene)
    _, specs = strain_systems(scene, variants)
    ours = binding_tension(scene, specs, np.array([s.positions for s in specs]))
    left, right = Lattice().left, Lattice().right
    for b, spec in enumerate(specs):
        x, t = spec.positions, spec.types
        f = np.zeros((len(x), 2))
        for i, j in itertools.permutations(range(len(x)), 2):
            r = x[i] - x[j]
            if (left[i] or right[i]) and (left[j] or right[j]) or np.linalg.norm(r) >= 2.5:
                continue
            f[i] -= (1e-5 if t[i] == t[j] == taigran.model.I else 1e-2) / np.linalg.norm(r) ** 3 * r
        assert ours[b] == pytest.approx((f[left, 0].sum() - f[right, 0].sum()) / 2, rel=1e-12)


def test_figs_6_and_7_under_a_reading_hold_its_table_1_value_at_the_papers_ratio(space, tmp_path):
    """The k1 reading of the ratio at k1/k2 = 1000 is the paper's own parameter set: there the fill series'
    C = 0 strip (Table 1's first row too) gives the reading's Table 1 value."""
    from taigran.sweep.driver import run_sweep

    _, _, runs = space
    reading = readings.Reading("rest", "k1", "dt^2/(2m)", "settled", "tension", 0, 3)
    spec = readings.figures_spec(reading, STRAINS)
    spec.set["protocol.k_ratios"] = [10.0, 100.0, 1000.0]  # Fig. 6's three, enough for Fig. 7's rank
    assert run_sweep(spec, tmp_path, 0, quiet=True).ran == 2
    claims = readings.figure_claims(tmp_path, reading)
    assert set(claims) == {"k1", "k2"} and claims["k1"]["ratios"] == [10.0, 100.0, 1000.0]
    assert claims["k1"]["C"][0] == 0.0 and len(claims["k1"]["C"]) == 11
    data = json.loads(next(tmp_path.glob("*/results.json")).read_text())
    k1_run = next(json.loads(f.read_text()) for f in tmp_path.glob("*/results.json")
                  if json.loads(f.read_text())["scene"]["protocol"]["ratio_reading"] == "k1")  # fmt: skip
    row = next(r for r in k1_run["rows"] if r["C"] == 0.0 and r["k_ratio"] == 1000.0)
    y1 = readings.window_y1(row, "settled", "tension", 3, data["L0"], data["A0"])[0]
    assert y1 == pytest.approx(readings.y1_values(runs, reading)[0], rel=1e-9)
    means = claims["k1"]["mean_Y1"]
    rho = claims["k1"]["rho"]
    assert rho == pytest.approx(float(readings.rank_correlation(np.array(means), np.array([10.0, 100.0, 1000.0]))))
    assert all(v in (True, False, None) for v in claims["k1"]["fig6_max_intermediate"].values())


def test_the_plain_report_keeps_the_verdicts_section(tmp_path):
    from taigran import report

    target = tmp_path / "REPRODUCTION.md"
    assert report.keeping_the_verdict("# new report\n", target) == "# new report\n"  # no file yet
    target.write_text(f"# old report\n\n{readings.BEGIN}\nthe verdict\n{readings.END}\n")
    kept = report.keeping_the_verdict("# new report\n", target)
    assert kept.startswith("# new report") and "the verdict" in kept and "old report" not in kept


def test_the_docs_state_the_spaces_size_as_it_is():
    from pathlib import Path

    n = f"{len(readings.reading_space(24)):,} readings"
    root = Path(__file__).resolve().parent.parent
    for page in ("docs/experiments.md", "docs/sweeps.md", "README.md"):
        assert n in (root / page).read_text(), page
    assert n in __import__("taigran.report", fromlist=["EPILOG"]).EPILOG
