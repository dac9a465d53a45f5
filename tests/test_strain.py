"""The strain experiment: F(L), settling, conventions, Eq. 15, batching and outputs."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import taigran
from taigran.analysis import fit_modulus
from taigran.engine import CLAMP, FREE, SettleCriteria, Simulation, SystemSpec
from taigran.errors import InputError, SimulationDiverged
from taigran.model import A, Model

FAST = {"protocol.settle": "fire"}


def run(overrides):
    return taigran.run_scene("strain", overrides, write=False).result


# ---------------------------------------------------------------- analysis
def test_eq15_matches_least_squares_on_synthetic_data():
    rng = np.random.default_rng(0)
    L = np.linspace(4.3, 4.4, 7)
    F = 3.0 * (L - 4.33) + rng.normal(0, 0.01, L.size)
    fit = fit_modulus(L, F, L0=4.33, A0=2.5)
    dL_dF = np.polyfit(F, L, 1)[0]  # Eq. 14 regresses L on F
    assert fit.Y1 == pytest.approx(4.33 / 2.5 / dL_dF, rel=1e-12)
    slope, intercept = np.polyfit(L, F, 1)
    assert fit.slope == pytest.approx(slope, rel=1e-12)
    assert fit.intercept == pytest.approx(intercept, rel=1e-10)
    assert fit.r2 == pytest.approx(np.corrcoef(L, F)[0, 1] ** 2, rel=1e-12)


def test_eq15_on_an_exact_line_gives_the_modulus():
    L = np.array([4.0, 4.1, 4.2])
    fit = fit_modulus(L, 5.0 * (L - 4.0), L0=4.0, A0=2.0)
    assert fit.Y1 == pytest.approx(4.0 / 2.0 * 5.0) and fit.r2 == pytest.approx(1.0)


def test_fit_refuses_fewer_than_two_lengths():
    with pytest.raises(InputError, match="two distinct lengths"):
        fit_modulus([4.33, 4.33], [0.1, 0.2], 4.33, 2.5)


def test_constant_force_has_no_modulus():
    assert fit_modulus([4.0, 4.1], [0.2, 0.2], 4.0, 2.5).Y1 is None


# ---------------------------------------------------------------- physics
def test_sign_convention_tension_positive():
    # The lattice spacing is D; the binding pulls the rest length ~6e-4 shorter, so a
    # strip held at L0 is stretched (tension, F > 0) and one held at L0 (1 - 1e-3) is compressed.
    r = run({**FAST, "protocol.strain_origin": "lattice", "protocol.strains": [-1e-3, 0.0]})
    assert r.F[0] < 0 < r.F[1]
    assert r.F_left[1] > 0 > r.F_right[1]  # the strip pulls both end columns inwards


def test_md_settle_matches_a_converged_reference_and_ends_balance():
    strains = [-3e-4, 0.0]
    md = run({"protocol.strains": strains})
    ref = run({"protocol.strains": strains, "protocol.settle": "fire", "protocol.force_tol": 1e-12})
    assert all(md.settled) and all(ref.settled)
    F, Fref = np.array(md.F), np.array(ref.F)
    assert np.abs(F - Fref).max() / np.abs(Fref).max() < 1e-4
    np.testing.assert_allclose(md.F_left, -np.array(md.F_right), atol=1e-6)
    assert max(md.residual) < 1e-7


def test_fire_and_md_reach_the_same_state():
    cfg = {"assembly.config": "000 10 100 10 000 00", "protocol.strains": [-2e-4, -1e-4]}
    md = run(cfg)
    fire = run({**cfg, **FAST})
    np.testing.assert_allclose(fire.F, md.F, rtol=2e-5)
    assert max(fire.settle_steps) < min(md.settle_steps) / 100  # and far sooner


def test_settle_detection_on_a_damped_pair_with_a_known_answer():
    # One grain bound to a clamped one: it settles where the spring balances the binding,
    # k_r (D - r) = k1 / r^2, and the detector must report it settled there.
    model = Model(k1=1e-2)
    spec = SystemSpec(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([A, A]), model, hold=np.array([CLAMP, FREE]))
    sim = Simulation([spec], dt=1e-3)
    sim.set_step_cap(2_000_000)
    sim.advance(2_000_000, SettleCriteria(force_tol=1e-10, kinetic_tol=1e-20))
    d = sim.diagnostics()
    assert d.status == ["settled"]
    r = np.polynomial.polynomial.Polynomial([-1e-2, 0, 50.0, -50.0]).roots()  # k_r r^2 - k_r r^3 - k1 = 0
    r_eq = max(x.real for x in r if abs(x.imag) < 1e-12 and 0.9 < x.real < 1.0)
    assert sim.positions()[0, 1, 0] == pytest.approx(r_eq, abs=1e-11)
    assert d.settle_time[0] < 2000


def test_paper_mode_runs_exactly_50000_steps():
    r = run({"protocol.settle": "paper", "protocol.strains": [-1e-4, 0.0]})
    assert r.settle_steps == [50_000, 50_000]
    assert r.settle_mode == "paper"


def test_batch_equals_separate_runs():
    cfgs = ["000 00 000 00 000 00", "000 10 100 10 000 00"]
    base = {"protocol.strains": [-1e-4, 0.0], "protocol.settle": "paper", "protocol.t_paper": 5.0}
    both = run({**base, "assembly.configs": cfgs})
    alone = [run({**base, "assembly.config": c}) for c in cfgs]
    assert both.F == alone[0].F + alone[1].F
    assert [f["Y1"] for f in both.fits] == [a.Y1 for a in alone]


def test_move_end_start_and_clamped_ends_are_options():
    a = run({**FAST, "protocol.strains": [-2e-4, 0.0], "protocol.start": "move_end"})
    b = run({**FAST, "protocol.strains": [-2e-4, 0.0], "protocol.ends": "clamp"})
    assert all(a.settled) and all(b.settled)
    assert a.F[0] < a.F[1] and b.F[0] < b.F[1]


# ---------------------------------------------------------------- friction
FRICTION = {"model.tangential": "linear_history", "model.k_t": 20.0, "model.mu": 0.3}


def test_friction_with_mu_zero_settles_the_strip_to_the_frictionless_bits():
    """mu = 0 truncates the tangential spring to nothing: no tangential force, no torque, no angle moves. The
    frictional run (the register layout with its tangential terms, angles and torques compiled in; the torques in
    the settle check; the rest stage settled without the tangential law) then gives the paper model's numbers to
    the bit."""
    plain = run({"protocol.strains": [-1e-4, 0.0]})
    zero = run({**FRICTION, "model.mu": 0.0, "protocol.strains": [-1e-4, 0.0]})
    assert zero.layout == "registers/pairs" and all(zero.settled)
    assert zero.F == plain.F and zero.settle_steps == plain.settle_steps


def test_a_frictional_strip_settles_by_md_and_its_tangential_springs_stiffen_it():
    """With friction (k_t = 20, mu = 0.3) the strip settles by MD from each strained start, its grains neither
    pushed nor turned (the residual counts the torques), at the default energy check (systems.ROTATING_ENERGY_RISE:
    the stored springs' first-order update may gain energy; the frictionless 2.2e-13 stopped these at 1.2e-11). The
    tangential springs stored on the way add stiffness: Y1 45.74 against 43.48 (measured 2026-12-25). FIRE, which
    does not move the angles, is refused."""
    strains = [-1e-4, -5e-5, 0.0]
    res, plain = run({**FRICTION, "protocol.strains": strains}), run({"protocol.strains": strains})
    assert all(res.settled) and max(res.residual) < 1e-7
    assert res.fits[0]["Y1"] > 1.03 * plain.fits[0]["Y1"]
    with pytest.raises(InputError, match="FIRE does not move the angles"):
        taigran.load_scene("strain", [f"{k}={v}" for k, v in {**FRICTION, "protocol.settle": "fire"}.items()])


def test_the_end_columns_angles_can_be_held(monkeypatch):
    """``protocol.end_angles = "held"``: the end columns' grains do not turn (SystemSpec.hold_angle; the engine's
    tests hold it); refused without a tangential law, where nothing turns."""
    from taigran.protocols import settle

    turning = run({**FRICTION, "protocol.strains": [-1e-4, 0.0]})
    made = []
    monkeypatch.setattr(settle, "SystemSpec", lambda *a, **k: made.append(k.get("hold_angle")) or SystemSpec(*a, **k))
    held = run({**FRICTION, "protocol.strains": [-1e-4, 0.0], "protocol.end_angles": "held"})
    assert all(held.settled) and len(made) >= 2
    assert held.fits[0]["Y1"] > 1.02 * turning.fits[0]["Y1"]  # end columns that cannot roll stiffen the strip
    lattice = taigran.Lattice(6, 3)
    assert all(np.array_equal(h, lattice.left | lattice.right) for h in made)
    with pytest.raises(InputError, match=r'protocol\.end_angles.*"free" without a tangential law'):
        taigran.load_scene("strain", ["protocol.end_angles=held"])


def test_an_interrupted_frictional_settle_resumes_to_the_uninterrupted_bits(tmp_path, monkeypatch):
    """The checkpoint carries the turning: the angles' derivatives and each contact's stored displacements."""
    from taigran import interrupts, runner
    from taigran.observers import Attached

    overrides = {**FRICTION, "protocol.strains": [-1e-4, 0.0], "output.plot": False}
    seen = []
    watch = Attached(lambda s, p: seen.append((p.phase, p.step)), 0)
    monkeypatch.setattr(interrupts, "requested", lambda: any(ph == "running" and n >= 2000 for ph, n in seen))
    with pytest.raises(runner.Interrupted):
        taigran.run_scene("strain", overrides, out=tmp_path / "cut", observers=[watch])
    with np.load(tmp_path / "cut" / "checkpoint.npz") as z:
        assert any("rotation" in k for k in z.files)
    monkeypatch.setattr(interrupts, "requested", lambda: False)
    resumed = taigran.run_scene(None, resume=tmp_path / "cut").result
    whole = run(overrides)
    assert 2000 <= max(n for _, n in seen) < min(whole.settle_steps)
    assert resumed.F == whole.F and resumed.settle_steps == whole.settle_steps and all(whole.settled)


def test_unstable_time_step_stops_with_the_engine_error():
    with pytest.raises(SimulationDiverged) as err:
        run({"integrator.dt": 0.5, "integrator.dt_check": "off", "protocol.t_final": 200.0})
    msg = str(err.value)
    assert "contact time" in msg and "dt = 0.5" in msg


@pytest.mark.parametrize(
    "override, words",
    [
        ({"protocol.strains": []}, "non-empty"),
        ({"protocol.strains": [0.0, -2.0]}, "> -1"),
        ({"protocol.strains": [0.0, 0.0]}, "two distinct strains"),
        ({"assembly.config": "000 10 100"}, "15 bits"),
        ({"assembly.config": "100 10 100 10 000 00"}, "end column"),
        ({"assembly.configs": ["000 00 000 00 000 00", "000 2 0 000 00 000 00"]}, "assembly.configs[1]"),
    ],
)
def test_bad_strains_and_configs_give_clear_errors(override, words):
    with pytest.raises(InputError) as err:
        run({**FAST, **override})
    assert words in str(err.value)


# ---------------------------------------------------------------- outputs
def test_cli_writes_results_csv_and_plot(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "taigran.scene", "strain", "--out", str(out), "--quiet",
         "--set", "protocol.strains=[-2e-4,-1e-4,0]", "protocol.settle=fire"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    data = json.loads((out / "results.json").read_text())
    for key in ("L", "F", "F_left", "F_right", "settled", "settle_time", "residual", "Y1", "slope",
                "intercept", "r2", "config", "C", "scene", "versions", "arch", "wall_s"):  # fmt: skip
        assert key in data, key
    assert len(data["F"]) == 3 and data["config"] == "000 00 000 00 000 00" and data["C"] == 0.0
    assert data["scene"]["protocol"]["strains"] == [-2e-4, -1e-4, 0.0]
    assert data["arch"] == "cpu" and math.isfinite(data["Y1"])
    rows = (out / "f_of_l.csv").read_text().splitlines()
    assert rows[0].startswith("config,strain,L,F") and len(rows) == 4
    assert (out / "f_of_l.png").stat().st_size > 5000
    assert "Y1" in p.stdout


# ---------------------------------------------------------------- the paper mode's interval
PAPER = ["protocol.settle=paper", "output.plot=false", "protocol.strain_origin=lattice"]


def test_paper_mode_on_the_tension_branch_is_undetermined_not_a_huge_modulus():
    # Beyond the kink F never settles in t = 0..50: Eq. 15 on the final F is noise.
    r = run([*PAPER, "protocol.strains=[2e-4,4e-4,6e-4]"])
    f = r.fits[0]
    assert f["determined"] is False and f["Y1_interval"]["Y1"] is None
    lo, hi = f["Y1_interval"]["interval_95"]
    assert lo < 0 < hi
    assert f["Y1"] is not None  # Eq. 15 on the final F is still reported, as before
    assert f"undetermined [{lo:.4g}, {hi:.4g}]" in r.summary()
    assert any("Y1 undetermined in the paper mode" in n for n in r.notes)


def test_paper_mode_on_the_contact_branch_gives_an_interval_holding_the_final_f_modulus():
    r = run([*PAPER, "protocol.strains=[-4e-4,-3e-4,-2e-4]"])
    f = r.fits[0]
    assert f["determined"] is True
    iv, final = f["Y1_interval"], f["Y1_final_interval"]
    lo, hi = iv["interval_95"]
    assert lo <= f["Y1"] <= hi and 0 < lo
    assert final["Y1"] == f["Y1"]  # Eq. 15 on the final F is the Y1 key
    assert hi - lo < 0.01 * f["Y1"]
    assert iv["n_points"] == 3 and not any("undetermined" in n for n in r.notes)


@pytest.mark.parametrize("stop_at", [20, 45_000])  # before the sampled window (t = 40..50), inside it
def test_a_resumed_paper_run_gives_the_same_intervals(tmp_path, monkeypatch, stop_at):
    from taigran import interrupts, runner
    from taigran.observers import Attached

    overrides = [*PAPER, "protocol.strains=[2e-4,-3e-4,-2e-4]"]
    seen = []
    watch = Attached(lambda s, p: seen.append((p.phase, p.step)), 0)
    stop = lambda: any(ph == "running" and step >= stop_at for ph, step in seen)  # noqa: E731
    monkeypatch.setattr(interrupts, "requested", stop)
    with pytest.raises(runner.Interrupted):
        taigran.run_scene("strain", overrides, out=tmp_path / "cut", observers=[watch])
    cut_at = max(step for _, step in seen)
    assert stop_at <= cut_at < 50_000
    monkeypatch.setattr(interrupts, "requested", lambda: False)
    resumed = taigran.run_scene(None, resume=tmp_path / "cut").result
    whole = taigran.run_scene("strain", overrides, write=False).result
    for a, b in zip(resumed.fits, whole.fits, strict=True):
        assert a["Y1_interval"] == b["Y1_interval"] and a["Y1_final_interval"] == b["Y1_final_interval"]
    assert resumed.F == whole.F
    saved = json.loads((tmp_path / "cut" / "results.json").read_text())
    assert saved["fits"][0]["Y1_interval"]["interval_95"] == list(whole.fits[0]["Y1_interval"]["interval_95"])


def test_a_rest_origin_on_a_strip_too_large_to_measure_is_refused_before_work():
    with pytest.raises(InputError, match="at most 2000 grains to measure its rest length"):
        taigran.load_scene("strain", ["assembly.columns=200", "assembly.rows=20", 'assembly.config=""'])
    taigran.load_scene("strain", ["assembly.columns=200", "assembly.rows=20", 'assembly.config=""',
                                  "protocol.window=lattice"])  # fmt: skip
