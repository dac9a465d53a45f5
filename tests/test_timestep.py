"""The time-step advisor: refuse above the measured stability limit, warn above the advised step."""

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

import taigran
from taigran.engine import Simulation, SystemSpec
from taigran.errors import InputError
from taigran.model import A, Model
from taigran.physics import timestep


def _pair(model=None):
    x = np.array([[-0.5, 0.0], [0.5, 0.0]])
    return SystemSpec(x, np.array([A, A]), model or Model(k1=0.0, k2=0.0))


@pytest.mark.parametrize("scheme", ["gear5", "verlet"])
def test_levels_follow_omega_dt(scheme):
    omega = math.sqrt(2 * 50.0 / 1.0)
    limit = timestep.STABLE_OMEGA_DT[scheme]
    assert timestep.advise(0.5 * timestep.WARN_OMEGA_DT / omega, 50.0, 1.0, scheme).level == "ok"
    assert timestep.advise(1.01 * timestep.WARN_OMEGA_DT / omega, 50.0, 1.0, scheme).level == "warn"
    assert timestep.advise(0.99 * limit / omega, 50.0, 1.0, scheme).level == "warn"
    refused = timestep.advise(1.01 * limit / omega, 50.0, 1.0, scheme)
    assert refused.level == "refuse" and f"{limit:g}" in refused.message and scheme in refused.message
    # Stiffer contacts or lighter grains lower the step the advisor accepts.
    assert timestep.advise(0.01, 5000.0, 1.0, scheme).level != "ok"
    assert timestep.advise(0.01, 50.0, 0.01, scheme).level != "ok"
    assert timestep.advise(1.0, 0.0, 1.0, scheme).level == "ok"  # no contact stiffness


def test_engine_refuses_above_the_limit_and_names_a_step_that_works():
    with pytest.raises(InputError) as err:
        Simulation([_pair()], dt=0.05)  # omega dt = 0.5
    msg = str(err.value)
    assert err.value.field == "integrator.dt" and "0.26" in msg and "dt <= 0.026" in msg
    with pytest.warns(taigran.TimeStepWarning):
        Simulation([_pair()], dt=0.025)  # just below: accepted, with a warning


def test_engine_warns_between_the_advised_step_and_the_limit():
    with pytest.warns(taigran.TimeStepWarning, match="coarsely resolved"):
        sim = Simulation([_pair()], dt=0.02)
    assert sim.dt_advice[0].level == "warn"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Simulation([_pair()], dt=1e-3)  # the paper's step: silent


def test_each_system_of_a_batch_is_checked_with_its_own_dt_and_model():
    stiff = _pair(Model(k1=0.0, k2=0.0, k_r=5000.0))
    with pytest.raises(InputError) as err:
        Simulation([_pair(), stiff], dt=[0.02, 0.005])  # the second: omega dt = 0.5
    assert "k_r = 5000" in str(err.value)


def test_dt_check_warn_and_off_let_a_stress_test_through():
    with pytest.warns(taigran.TimeStepWarning):
        Simulation([_pair()], dt=0.05, dt_check="warn")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Simulation([_pair()], dt=0.05, dt_check="off")
    with pytest.raises(InputError):
        Simulation([_pair()], dt=1e-3, dt_check="maybe")


def test_cli_refuses_before_any_work_and_writes_nothing(tmp_path):
    out = tmp_path / "r"
    p = subprocess.run(
        [sys.executable, "-m", "taigran.scene", "strain", "--quiet", "--out", str(out), "--set", "integrator.dt=0.05"],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2 and "integrator.dt = 0.05" in p.stderr and "stability limit" in p.stderr
    assert "Traceback" not in p.stderr and not out.exists()


def test_paper_mode_runs_at_the_papers_step_whatever_integrator_dt():
    scene = taigran.load_scene("strain", ["protocol.settle=paper", "protocol.t_paper=0.5"])
    assert scene.integrator.dt == 1e-2 and scene.protocol.paper_dt == 1e-3
    rec = taigran.run_scene(scene, write=False)
    assert rec.result.steps == 500  # t_paper / paper_dt
