"""Numerics a user meets first: float32 settle tolerances, a step past the stability limit caught
instead of a silent wrong answer, divergences reported where they were first seen, and hints that
stay true for an overdamped contact."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import taigran
from taigran.config import load_scene, scene_from_dict
from taigran.engine import DIVERGED, Simulation, SystemSpec
from taigran.engine.systems import ENERGY, ENERGY_RISE, SYS
from taigran.errors import InputError, SimulationDiverged
from taigran.model import A, Model
from taigran.physics.timestep import TimeStepWarning
from taigran.protocols.strain import F32_TOLS, F64_TOLS

STRAINS = "protocol.strains=[-3e-4,-1e-4,0]"
# The in-process strain runs: two strains each, so they share one batch shape (2 systems x 15 grains) and
# with it the kernels compiled for it (each new shape compiles the whole set again).
TWO = [-5e-4, 0.0]
# From the lattice: the rest-length FIRE stage is not what these runs are about (fewer kernels to compile).
LATTICE = "protocol.strain_origin=lattice"


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "taigran.scene", *args], capture_output=True, text=True)


# ------------------------------------------------------------------ float32 settling
def test_f32_settles_to_the_raised_default_tolerances_and_says_so(tmp_path):
    out = tmp_path / "f32"
    p = _cli("strain", "--quiet", "--precision", "f32", "--out", str(out), "--set", STRAINS, LATTICE)
    assert p.returncode == 0, p.stderr
    data = json.loads((out / "results.json").read_text())
    tol = data["settle_tolerances"]
    assert (tol["force_tol"], tol["kinetic_tol"], tol["precision"]) == (1e-5, 1e-9, "f32")
    assert data["settled"] == [True] * 3 and data["status"] == ["settled"] * 3
    assert max(data["residual"]) < 1e-5 and max(data["kinetic"]) < 1e-9
    assert data["scene"]["protocol"]["force_tol"] == 1e-5  # the scene written is the one that ran
    assert any("raised" in n for n in data["notes"]) and "raised" in p.stdout


def test_reproduce_records_the_raised_f32_tolerances_too(tmp_path):
    out = tmp_path / "t1"
    p = _cli("table1", "--quiet", "--precision", "f32", "--out", str(out), "--set",
             'protocol.configs=["000 00 000 00 000 00"]', "protocol.t_paper=1")  # fmt: skip
    assert p.returncode == 0, p.stderr
    data = json.loads((out / "results.json").read_text())
    assert data["settle_tolerances"]["force_tol"] == 3e-5 and data["settle_tolerances"]["precision"] == "f32"
    assert any("raised" in n for n in data["notes"])
    assert data["rows"][0]["settled"]  # FIRE meets the raised tolerance


def test_f32_refuses_a_tolerance_it_cannot_meet_and_names_the_smallest_that_works():
    with pytest.raises(InputError) as err:
        load_scene("strain", {"backend.precision": "f32", "protocol.force_tol": 1e-6})
    msg = str(err.value)
    assert err.value.field == "protocol.force_tol" and "never met" in msg and f"{F32_TOLS['force_tol']:g}" in msg
    with pytest.raises(InputError, match="kinetic_tol"):
        load_scene("strain", {"backend.precision": "f32", "protocol.kinetic_tol": 1e-12})
    # f64 keeps its defaults; f32 keeps what it can meet
    assert load_scene("strain", {}).protocol.force_tol == 1e-7
    assert load_scene("strain", {"backend.precision": "f32", "protocol.force_tol": 2e-5}).protocol.force_tol == 2e-5
    assert load_scene("strain", {"backend.precision": "f32", "protocol.settle": "fire"}).protocol.force_tol == 3e-5


# ------------------------------------------------------------------ a step past the stability limit
def test_dt_past_the_limit_is_caught_while_settling_at_the_first_check():
    # omega dt = 0.5, twice Gear-5's limit: the instability saturates in a bounded oscillation (no NaN,
    # overlaps < 1 %, energy +0.3 %), which only the settle energy check sees.
    over = {
        "integrator.dt": 0.05,
        "integrator.dt_check": "off",
        "protocol.t_final": 50.0,
        "protocol.strains": TWO,
        "protocol.strain_origin": "lattice",
    }
    with pytest.raises(SimulationDiverged) as err:
        taigran.run_scene("strain", over, write=False)
    exc = err.value
    assert exc.system == 0 and exc.step == 100 and exc.check_every == 100
    assert "first seen at step 100, checked every 100 steps" in str(exc) and "energy rose" in str(exc)


def test_dt_past_the_limit_exits_3_with_nulls(tmp_path):
    # In f32, as the first child's strain run: this child finds most of its kernels in the cache that one
    # wrote (the same scene, fields made in the same order); the exit is the same in f64 (tests/test_robust.py).
    out = tmp_path / "dt05"
    p = _cli("strain", "--quiet", "--precision", "f32", "--out", str(out), "--set", "integrator.dt=0.05",
             "integrator.dt_check=off", "protocol.t_final=50", STRAINS, LATTICE)  # fmt: skip
    assert p.returncode == 3 and "diverged" in p.stderr and "Traceback" not in p.stderr
    data = json.loads((out / "results.json").read_text())
    assert data["status"] == ["diverged"] * 3 and data["F"] == [None] * 3 and data["Y1"] is None


def test_a_healthy_settle_never_trips_the_energy_checks():
    scene = load_scene("strain", {"protocol.strains": TWO, "integrator.dt": 0.025, "protocol.strain_origin": "lattice"})
    with pytest.warns(TimeStepWarning):  # omega dt = 0.25: coarse but below Gear-5's limit, 0.26
        rec = taigran.run_scene(scene, write=False)
    assert rec.result.status == ["settled"] * 2


# ------------------------------------------------------------------ the step a divergence names
def _unstable_pair():
    """Two grains bound in contact (k_v = 0) at omega dt = 0.7, above Gear-5's limit: the energy grows."""
    spec = SystemSpec(np.array([[0.0, 0.0], [0.97, 0.0]]), np.array([A, A]), Model(k1=1.0, k2=0.0, k_v=0.0))
    return spec, 0.07


def _first_check_above(guard, every=100, limit=5000):
    """The onset by hand: a raw engine stepped one check interval at a time, its energy read each time."""
    spec, dt = _unstable_pair()
    sim = Simulation([spec], dt=dt, dt_check="off", energy_guard=None)
    e0, scale = sim.diagnostics().energy[0], abs(sim.diagnostics().kinetic[0]) + abs(sim.diagnostics().potential[0])
    for n in range(every, limit + 1, every):
        sim.advance(every)
        if sim.diagnostics().energy[0] - e0 > guard * scale:
            return n
    raise AssertionError("no onset")


def test_the_energy_guard_names_the_check_that_first_saw_it_whatever_the_chunks():
    onset = _first_check_above(0.05)
    assert 100 < onset < 5000 and onset % 100 == 0
    spec, dt = _unstable_pair()
    # One engine (each build compiles its kernels), put back to its start before each way of chunking.
    sim = Simulation([spec], dt=dt, dt_check="off", energy_guard=0.05)
    start = sim.checkpoint()
    for chunks in ([5000], [37] * 140, [250] * 20, [999, 1, 4000]):
        sim.restore(start)
        with pytest.raises(SimulationDiverged) as err:
            for n in chunks:
                sim.advance(n)
        assert err.value.step == onset and int(sim.steps[0]) == onset, chunks  # the system stopped there
        assert sim.st.fail_reason.to_numpy()[0] == ENERGY
        assert f"first seen at step {onset}, checked every 100 steps" in str(err.value)


def test_the_settle_check_names_the_same_steps_in_one_chunk_or_many():
    scene = load_scene("strain", {"integrator.dt": 0.05, "integrator.dt_check": "off", "protocol.strains": TWO})
    from taigran.protocols.settle import make_engine, strain_systems

    _, specs = strain_systems(scene)
    crit = taigran.SettleCriteria(check_every=30)
    fails = []
    for chunks in ([3000], [7] * 430):
        sim = make_engine(scene, specs)
        for n in chunks:
            sim.advance(n, crit, raise_on_diverge=False)
        sysv = sim.st.get_sys()
        assert np.all(sysv[:, SYS["status"]] == DIVERGED) and np.all(sysv[:, SYS["fail_reason"]] == ENERGY_RISE)
        fails.append(sysv[:, SYS["fail_step"]].tolist())
        del sim  # its fields go back to the pool: the next engine runs the kernels compiled for them
    assert len(fails[0]) == 2 and fails[0] == fails[1] and all(s % 30 == 0 for s in fails[0])


# ------------------------------------------------------------------ hints
def test_an_overdamped_contact_gets_its_relaxation_time_not_pi_over_omega_inf():
    exc = SimulationDiverged(0, 5, 1, "an overlap exceeded 0.5", dt=0.01, contact_time=math.inf, k_r=50.0,
                             k_v=100.0, mass=1.0)  # fmt: skip
    msg = str(exc)
    assert "inf" not in msg and "overdamped" in msg and "no contact time" in msg
    # m_eff = 0.5, omega0 = 10, gamma = 100: the fast relaxation time 1 / (gamma + sqrt(gamma^2 - omega0^2))
    assert f"{1 / (100 + math.sqrt(100**2 - 10**2)):.4g}" in msg and "m_eff/k_v = 0.005" in msg
    assert "dt = 0.01 is 1.99 of" in msg and "reduce integrator.dt" in msg
    under = str(SimulationDiverged(0, 5, 1, "x", dt=1e-3, contact_time=0.314553, k_r=50.0, k_v=0.5, mass=1.0))
    assert "contact time pi/omega = 0.314553" in under and "overdamped" not in under


def test_an_engine_divergence_with_an_overdamped_model_says_so():
    # One grain thrown at a clamped one: deep inside it within a step. Two grains, as the clamped pair
    # below (the same shape and model choices, binding and dashpot on: the kernels compiled once for both).
    vel = np.array([[8.0, 0.0], [0.0, 0.0]])
    spec = SystemSpec(np.array([[0.0, 0.0], [0.97, 0.0]]), np.array([A, A]), Model(k_v=100.0), velocities=vel,
                      hold=np.array([0, 2], np.int32))  # fmt: skip
    sim = Simulation([spec], dt=0.1, dt_check="off", energy_guard=None)
    with pytest.raises(SimulationDiverged) as err:
        sim.advance(300, taigran.SettleCriteria(force_tol=0.0, kinetic_tol=0.0, check_every=1))
    assert sim.st.status.to_numpy()[0] == DIVERGED and err.value.step == 1  # the dashpot's k_v dt / m = 10
    assert "overdamped" in str(err.value) and "= inf" not in str(err.value)


# ------------------------------------------------------------------ the last steps are checked too
def _clamped_overlap(engine):
    """Two grains clamped 40 % inside each other (overlap limit 0.5 of the contact distance: 0.3)."""
    spec = SystemSpec(np.array([[0.0, 0.0], [0.6, 0.0]]), np.array([A, A]), Model(cutoff=2.0),
                      hold=np.array([2, 2], np.int32))  # fmt: skip
    return engine([spec], dt=1e-2, overlap_limit=0.3)


ENGINES = {
    "registers": lambda s, **kw: Simulation(s, registers=True, **kw),
    "fields": lambda s, **kw: Simulation(s, registers=False, **kw),
    "grains": lambda s, **kw: taigran.GrainsEngine(s, **kw),
}


@pytest.mark.parametrize("layout", list(ENGINES))
def test_a_run_that_stops_at_its_cap_is_checked_at_its_last_step(layout):
    # 50 steps never reach the check every 100; 250 leaves 50 steps after the last one: both end at a check.
    # One engine per layout (each build compiles its kernels), put back to its start before every run.
    sim = _clamped_overlap(ENGINES[layout])
    start = sim.checkpoint()
    for cap, chunks in [(50, [50]), (50, [7] * 10), (250, [1000]), (250, [120, 3, 500])]:
        # with the check at 100 out of the way (it sees the overlap first), the cap's is the one that names it
        for crit, first in ((None, cap if cap < 100 else 100), (taigran.SettleCriteria(check_every=1000), cap)):
            sim.restore(start)
            sim.set_step_cap(cap)
            for n in chunks:
                sim.advance(n, crit, raise_on_diverge=False)
            sysv = sim.st.get_sys()
            assert sysv[0, SYS["status"]] == DIVERGED and sysv[0, SYS["fail_step"]] == first, (cap, chunks, crit)
            assert sysv[0, SYS["steps"]] == first  # the system stopped there


def test_protocol_steps_below_check_every_are_checked_at_the_end():
    # omega dt = 1, four times Gear-5's limit: within 50 steps the energy grows past the guard (0.05 of
    # its scale) while every number stays finite; only the check at the last step sees it.
    over = {
        "protocol.steps": 50,
        "protocol.strains": TWO,
        "integrator.dt": 0.1,
        "integrator.dt_check": "off",
        "protocol.strain_origin": "lattice",
    }
    with pytest.raises(SimulationDiverged) as err:
        taigran.run_scene("strain", over, write=False)
    assert err.value.step == 50 and "energy grew" in str(err.value)


# ------------------------------------------------------------------ the settle energy check from a scene
def test_the_settle_energy_check_is_set_from_the_scene_named_in_its_message_and_recorded():
    over = {
        "integrator.dt": 0.05,
        "integrator.dt_check": "off",
        "protocol.t_final": 50.0,
        "protocol.strains": TWO,
        "protocol.strain_origin": "lattice",
    }
    with pytest.raises(SimulationDiverged) as err:  # the default: 1000 eps
        taigran.run_scene("strain", over, write=False)
    msg = str(err.value)
    del err  # its traceback holds the engine: its fields go back to the pool for the runs below (no recompile)
    assert "protocol.energy_rise" in msg and "allowed: 2.22e-13" in msg
    # Gear-5 at omega dt = 0.5 rises by 5.6e-3 to 8.8e-3 of the scale: a looser check, or none, lets it run on
    for rise in (0.05, "off"):
        rec = taigran.run_scene("strain", {**over, "protocol.energy_rise": rise}, write=False)
        assert rec.result.status == ["capped"] * 2
        assert rec.scene.to_dict()["protocol"]["energy_rise"] == rise  # results.json's scene
    assert load_scene("strain", {}).protocol.energy_rise is None
    for bad in (-1.0, "on", True):
        with pytest.raises(InputError, match="energy_rise"):
            load_scene("strain", {"protocol.energy_rise": bad})


# ------------------------------------------------------------------ the f32 raise survives results.json
def _through_results_json(scene):
    """The scene as a resumed run reads it: written into results.json, read back."""
    return scene_from_dict(json.loads(json.dumps(taigran.io._clean(scene.to_dict()), allow_nan=False)))


@pytest.mark.parametrize("settle", ["md", "fire"])
def test_the_f32_raise_and_its_note_survive_the_scene_round_trip(settle):
    scene = load_scene("strain", {"backend.precision": "f32", "protocol.settle": settle})
    tol = scene.protocol.settle_tolerances("f32")
    assert scene.protocol.tolerances_raised_from == F64_TOLS and "raised" in tol["note"]
    again = _through_results_json(scene).protocol
    assert again.settle_tolerances("f32") == tol and again.tolerances_raised_from == F64_TOLS
    # the floor the note names is the settle mode's own
    assert ("FIRE" in tol["note"]) == (settle == "fire") and ("3e-6 to 5e-5" in tol["note"]) == (settle == "md")


def test_the_f32_raise_is_undone_under_f64_and_dropped_once_changed():
    data = _through_results_json(load_scene("strain", {"backend.precision": "f32"})).to_dict()
    data["backend"]["precision"] = "f64"
    p = scene_from_dict(data).protocol  # f64 meets what was asked for
    assert (p.force_tol, p.kinetic_tol, p.tolerances_raised_from) == (1e-7, 1e-14, {})
    assert "note" not in p.settle_tolerances("f64")
    data["backend"]["precision"] = "f32"
    data["protocol"]["force_tol"] = 2e-5  # set since: no longer the raise's
    p = scene_from_dict(data).protocol
    assert p.tolerances_raised_from == {"kinetic_tol": 1e-14} and "force_tol" not in p.settle_tolerances("f32")["note"]
    with pytest.raises(InputError, match="tolerances_raised_from"):
        load_scene("strain", {"protocol.tolerances_raised_from": {"dt": 1e-3}})
