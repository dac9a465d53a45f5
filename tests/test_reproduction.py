"""Small versions of the reproduction scenes: configurations, C values and output shapes."""

import json
import math
import re

import numpy as np
import pytest

import taigran
from taigran.lattice import Lattice
from taigran.protocols import fill_series

QUICK = {"protocol.t_paper": 0.5, "protocol.strains": [-4e-4, 0.0]}
PAPER_SIX = taigran.load_scene("table1").protocol.configs
# The report's runs, small: every scene at t = 5 (the paper mode's F series long enough for its interval), one
# k1/k2 ratio (1000: the paper's model in both readings), and in every scene the same 16 configurations (--set
# applies to every scene): Table 1's six and the ten single-interstitial placements (degeneracy), no fill
# series. One batch shape for all six runs (16 x 7 strains, 16 for the rest stage) instead of three of each.
REPORT_SET = {
    "protocol.t_paper": 5.0,
    "protocol.k_ratios": [1000.0],
    "protocol.configs": PAPER_SIX,
    "protocol.series": "",
    "protocol.n_interstitial": [1],
}
# Table 1 in the lattice window at t = 0.5, with the same ten placements: 16 configurations x 3 strains, the
# batch shape of the report's contact window run alone (test_branches_...), so the two share their kernels.
TABLE1_SET = {"protocol.t_paper": 0.5, "protocol.n_interstitial": [1]}


@pytest.fixture(scope="module")
def table1(tmp_path_factory):
    """Table 1 (and the ten placements) in the lattice window at t = 0.5, written out: several tests read it."""
    out = tmp_path_factory.mktemp("table1")
    return taigran.run_scene("table1", TABLE1_SET, out=out), out


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """``python -m taigran.report`` at REPORT_SET, run once: (its exit code, the document folder, the runs folder)."""
    from taigran.report import main

    tmp = tmp_path_factory.mktemp("report")
    overrides = [f"{k}={json.dumps(v)}" for k, v in REPORT_SET.items()]
    code = main(["--out", str(tmp / "docs"), "--runs", str(tmp / "runs"), "--set", *overrides])
    return code, tmp / "docs", tmp / "runs"


def report_rows(report, key: str) -> list[dict]:
    return json.loads((report[2] / key / "results.json").read_text())["rows"]


def test_fill_series_is_the_papers_figure6_series():
    series = fill_series(Lattice())
    assert len(series) == 11
    assert series[0] == "000 00 000 00 000 00"
    assert series[1] == "000 10 000 00 000 00"
    assert series[2] == "000 11 000 00 000 00"
    assert series[-1] == "000 11 111 11 111 00"
    Cs = [taigran.concentration(taigran.parse_config(c, Lattice())) for c in series]
    np.testing.assert_allclose(Cs, np.arange(11) / 15)


def test_table1_rows_carry_both_modes(table1):
    rec, tmp_path = table1
    data = json.loads((tmp_path / "results.json").read_text())
    rows = data["rows"]
    # the listed configurations first, in their order, then the placements of n_interstitial
    assert rec.scene.protocol.configs == PAPER_SIX and len(rows) == 6 + 10
    assert [r["config"] for r in rows[:6]] == PAPER_SIX and len({r["config"] for r in rows}) == 16
    # C from the configuration: the paper's C = 0.2 label for 000 10 011 10 000 00 is 4/15
    assert [round(r["C"], 4) for r in rows] == [0.0, 0.2, 0.2667, 0.2, 0.4, 0.6] + [0.0667] * 10
    for r in rows:
        assert math.isfinite(r["Y1"]) and math.isfinite(r["Y1_paper"])
        assert r["settled"] is True and r["settled_paper"] is False  # t = 0.5 is far from settled
    assert (tmp_path / "y1_vs_c.png").stat().st_size > 5000
    assert (tmp_path / "rows.csv").read_text().count("\n") == 17


def test_sweep_c_has_one_series_per_ratio():
    r = taigran.run_scene("sweep_c", {**QUICK, "protocol.modes": ["settled"]}, write=False).result
    assert len(r.rows) == 3 * 11
    assert sorted({row["k_ratio"] for row in r.rows}) == [10.0, 100.0, 1000.0]
    # k2 = k1 / ratio changes only I-I pairs: with 0 or 1 interstitial Y1 cannot depend on it
    first = [row["Y1"] for row in r.rows if row["config"] == "000 10 000 00 000 00"]
    assert first[0] == first[1] == first[2]
    last = [row["Y1"] for row in r.rows if row["config"] == "000 11 111 11 111 00"]
    assert len(set(last)) == 3


def test_sweep_k_spans_four_decades():
    s = taigran.load_scene("sweep_k")
    ratios = s.protocol.k_ratios
    assert len(ratios) >= 10 and min(ratios) == 1.0 and max(ratios) == 1e4


def test_degeneracy_enumerates_every_placement(report):
    from taigran.protocols.reproduce import reproduction_variants

    scene = taigran.load_scene("degeneracy", {"protocol.n_interstitial": [1]})
    placements = [v.config for v in reproduction_variants(scene)]
    assert len(placements) == 10 and len(set(placements)) == 10
    # the report's degeneracy run (the degeneracy scene, n_interstitial = [1] and Table 1's six added): a row
    # for each placement, each at C = 1/15, after the six listed configurations
    rows = report_rows(report, "degeneracy")
    assert [r["config"] for r in rows] == PAPER_SIX + placements
    assert all(row["C"] == pytest.approx(1 / 15) for row in rows[6:])
    assert taigran.load_scene("degeneracy").protocol.n_interstitial == [3]  # 120 configurations at C = 0.2


def test_reproduce_needs_configurations():
    with pytest.raises(taigran.InputError, match="configurations"):
        taigran.load_scene("table1", {"protocol.configs": []})


def test_report_writes_the_document(report):
    code, docs, runs = report
    assert code == 0
    text = (docs / "REPRODUCTION.md").read_text()
    for words in ("Table 1", "Figure 6", "Figure 7", "Degeneracy", "k_EE = k1", "rank correlation",
                  "Y1 paper (published)", "rms log10(ours / paper)", "### Window contact", "### Window tension",
                  "| k1 | tension | right end |", "judged per window and reading"):  # fmt: skip
        assert words in text
    figures = re.findall(r"\]\((reproduction/[^)]+\.png)\)", text)
    assert len(figures) == 4 and "reproduction/table1_y1_vs_c.png" in figures
    assert all((docs / f).exists() for f in figures)
    # the numbers are the runs': each Table 1 row in each window's table, its C, L* and settled Y1
    rows = report_rows(report, "table1")
    assert len(rows) == 6 + 10  # the paper's six and the ten placements of one interstitial
    lines = text.splitlines()
    for w in ("contact", "tension"):
        table = lines[lines.index(f"### Window {w}") + 2 :][: len(rows) + 2]
        for r, line in zip(rows, table[2:], strict=True):
            assert line.startswith(f"| `{r['config']}` | {r['C']:.3f} | {r['L_star_relative']:.3g} | "), line
            assert f"| {r[f'Y1_{w}']:.4g}" in line
    assert "16 configurations at C = 0.000, 0.067, 0.200, 0.267, 0.400, 0.600." in text


def test_the_k1_reading_of_the_ratio_holds_k2_and_at_1000_is_the_papers_model_bit_for_bit(table1):
    paper = table1[0].result
    read_k1 = taigran.run_scene(
        "table1", {**TABLE1_SET, "protocol.k_ratios": [1000.0], "protocol.ratio_reading": "k1"}, write=False
    ).result
    assert read_k1.ratio_reading == "k1" and paper.ratio_reading == "k2"
    for a, b in zip(paper.rows, read_k1.rows, strict=True):
        assert (b["k1"], b["k2"]) == (a["k1"], a["k2"]) == (1e-2, 1e-5)
        for key in ("Y1", "Y1_paper", "F", "F_paper", "residual", "residual_paper"):
            assert a[key] == b[key], key  # the same model, so the same bits


def test_the_two_readings_of_the_ratio_set_different_models():
    scene = taigran.load_scene("sweep_k", {"protocol.k_ratios": [10.0], "protocol.ratio_reading": "k1"})
    from taigran.protocols.reproduce import reproduction_variants

    (k1,) = {v.model.k1 for v in reproduction_variants(scene)}
    (k2,) = {v.model.k2 for v in reproduction_variants(scene)}
    assert (k1, k2) == (10 * scene.model.k2, scene.model.k2)
    scene = taigran.load_scene("sweep_k", {"protocol.k_ratios": [10.0]})
    assert {(v.model.k1, v.model.k2) for v in reproduction_variants(scene)} == {(scene.model.k1, scene.model.k1 / 10)}
    with pytest.raises(taigran.InputError, match="ratio_reading"):
        taigran.load_scene("sweep_k", {"protocol.ratio_reading": "k3"})


def test_the_distance_to_table1_is_computed_from_the_rows():
    from taigran.paper import TABLE1_Y1
    from taigran.report import distance_to_paper

    same = [{"config": c, "Y": y} for c, y in TABLE1_Y1.items()]
    d = distance_to_paper(same, "Y")
    assert d["rms_log10"] == 0 and d["rank_correlation"] == pytest.approx(1) and d["rows"] == 6
    scaled = [{"config": c, "Y": 1000 * y} for c, y in TABLE1_Y1.items()]
    assert distance_to_paper(scaled, "Y")["rms_log10"] == pytest.approx(3)
    assert distance_to_paper(scaled, "Y")["median_ratio"] == pytest.approx(1000)
    flipped = [
        {"config": c, "Y": -y if k == 0 else (None if k == 1 else y)} for k, (c, y) in enumerate(TABLE1_Y1.items())
    ]
    d = distance_to_paper(flipped, "Y")
    assert (d["not_positive"], d["undefined"], d["rms_log10"]) == (1, 1, 0)


def test_rows_say_whether_the_window_crosses_a_kink_and_carry_the_right_end_reading(table1, report):
    lattice_window = table1[0].result
    row = lattice_window.rows[0]
    assert row["config"] == "000 00 000 00 000 00"
    assert row["crosses_kink"] and row["regime"].startswith("crosses a kink")  # the default window does
    assert any("crosses a kink" in n for n in lattice_window.notes)
    assert row["Y1_right"] == pytest.approx(-row["Y1"], rel=1e-3)  # settled: F_right = -F
    # the report's contact window, relative to the rest length: its first window, so the plain keys
    row = report_rows(report, "table1")[0]
    assert row["config"] == "000 00 000 00 000 00"
    assert row["regime"] == "contact" and not row["crosses_kink"]
    assert -7e-4 < row["L_star_relative"] < -5e-4  # the binding pulls the strip ~6e-4 short of the lattice
    assert row["Y1"] == pytest.approx(43.5, rel=0.01)  # the contact branch


def test_branches_fit_each_window_of_one_batch_as_a_run_of_that_window_alone(report):
    from taigran.report import WINDOWS

    both = report_rows(report, "table1")  # the report's table1: both windows, one batch
    assert len(both[0]["F"]) == 7  # one batch at the union of the windows
    base = {**REPORT_SET, "protocol.strain_origin": "rest"}
    for name, window in WINDOWS.items():
        alone = taigran.run_scene("table1", {**base, "protocol.strains": window}, write=False).result
        for a, b in zip(alone.rows, both, strict=True):
            for key in ("Y1", "Y1_paper", "Y1_right", "regime", "regime_paper"):
                assert b[f"{key}_{name}"] == a[key], (name, key)
    row = both[0]
    assert row["Y1"] == row["Y1_contact"] and row["regime_contact"] == "contact" and row["regime_tension"] == "gap"
    assert row["Y1_right_tension"] > 0  # beyond the kink the right end's force falls off with L
    for name in ("contact", "tension"):  # the paper mode's Y1 carries its 95% interval and a verdict
        lo, hi = row[f"Y1_interval_paper_{name}"]
        assert lo <= hi and isinstance(row[f"determined_paper_{name}"], bool)
        assert row[f"determined_paper_{name}"] == (not lo <= 0 <= hi)
    with pytest.raises(taigran.InputError, match="branches.gap"):
        taigran.load_scene("table1", {"protocol.branches": {"gap": [1e-3]}})


def test_the_report_reads_an_undetermined_paper_fit_as_undefined_and_judges_peaks_from_the_values():
    from taigran.report import _inner_peak, _reading, _y1_cell

    rows = [
        {"config": "a", "C": 0.0, "Y1_paper_contact": 1.0, "determined_paper_contact": True},
        {"config": "b", "C": 0.2, "Y1_paper_contact": -268.9, "determined_paper_contact": False,
         "Y1_interval_paper_contact": [-3.0, 2.0]},
        {"config": "c", "C": 0.4, "Y1_paper_contact": 2.0, "determined_paper_contact": True},
        {"config": "d", "C": 0.6, "Y1_paper_contact": 0.5, "determined_paper_contact": True},
    ]  # fmt: skip
    values = [r["value"] for r in _reading(rows, "Y1", "paper", "contact")]
    assert values == [1.0, None, 2.0, 0.5]  # the noise-made -268.9 is not a number to compare
    assert _y1_cell(rows[1], "Y1", "paper", "contact") == "undetermined [-3, 2]"
    assert _y1_cell(rows[1], "Y1_right", "paper", "contact") == "undetermined [-2, 3]"
    assert _inner_peak(_reading(rows, "Y1", "paper", "contact")) is True  # max 2.0 at C = 0.4
    rows[2]["Y1_paper_contact"] = 0.1
    assert _inner_peak(_reading(rows, "Y1", "paper", "contact")) is False  # max 1.0 at C = 0


def test_an_interrupted_report_says_what_finished_and_exits_130(tmp_path, monkeypatch, capsys):
    from taigran import report, runner

    def stop(*args, **kwargs):
        raise runner.Interrupted(tmp_path / "runs" / "table1")

    monkeypatch.setattr(report.taigran, "run_scene", stop)
    assert report.main(["--out", str(tmp_path / "docs"), "--runs", str(tmp_path / "runs")]) == 130
    err = capsys.readouterr().err
    assert "report interrupted; finished runs: none" in err and "--resume" in err
    assert not (tmp_path / "docs" / "REPRODUCTION.md").exists()
