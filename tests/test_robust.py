"""Runs that blow up stop cleanly and write no NaN; results are never silently overwritten."""

import json
import subprocess
import sys

import pytest

import taigran


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "taigran.scene", *args], capture_output=True, text=True)


def _strict_json(path):
    def refuse(name):
        raise AssertionError(f"{name} in {path}")

    return json.loads(path.read_text(), parse_constant=refuse)


# Every strain run of this file is one batch shape: 2 configurations x 2 strains from the lattice (15 grains,
# no rest-length stage), so the in-process runs share their kernels and each child after the first starts
# from the kernel cache the one before wrote at its exit.
STRIPS = [
    "protocol.strains=[-2e-4,0]",
    "protocol.strain_origin=lattice",
    'assembly.configs=["000 00 000 00 000 00","000 10 100 10 000 00"]',
]


def test_unstable_time_step_exits_3_with_the_engine_message_and_writes_no_nan(tmp_path):
    out = tmp_path / "unstable"
    # dt_check = "warn": past the advisor (which refuses this step, tested below) to the engine's own catch.
    p = _cli("strain", "--quiet", "--out", str(out), "--set", "integrator.dt=0.5", "integrator.dt_check=warn",
             "protocol.t_final=200", *STRIPS)  # fmt: skip
    assert p.returncode == 3 and "taigran: warning: dt = 0.5" in p.stderr
    assert "diverged" in p.stderr and "contact time" in p.stderr and "Traceback" not in p.stderr
    data = _strict_json(out / "results.json")  # no NaN / Infinity tokens
    assert data["status"] == ["diverged"] * 4 and data["F"] == [None] * 4 and data["Y1"] is None
    csv = (out / "f_of_l.csv").read_text().lower()
    assert "nan" not in csv and "inf" not in csv


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished collide folder, run once for the tests that need one (each run is a child's start)."""
    out = tmp_path_factory.mktemp("robust") / "run"
    args = ("collide", "--quiet", "--out", str(out), "--set", "protocol.phases=1")
    assert _cli(*args).returncode == 0
    return out, args


def test_out_refuses_to_overwrite_results_unless_forced(finished):
    out, args = finished
    before = (out / "results.json").read_text()
    p = _cli(*args)
    assert p.returncode == 2 and "--force" in p.stderr and "Traceback" not in p.stderr
    assert (out / "results.json").read_text() == before
    assert _cli(*args, "--force").returncode == 0


def test_api_raises_after_writing_what_finished(tmp_path):
    try:
        taigran.run_scene(
            "strain",
            ["integrator.dt=0.5", "integrator.dt_check=off", "protocol.t_final=200.0", *STRIPS],
            out=tmp_path / "r",
        )
    except taigran.SimulationDiverged as exc:
        assert exc.system == 0 and exc.dt == 0.5
    else:
        raise AssertionError("no SimulationDiverged")
    assert (tmp_path / "r" / "results.json").exists()


def test_a_killed_sweep_resumes_to_the_same_results(tmp_path):
    import os
    import re
    import signal
    import time

    overrides = [
        "protocol.settle=paper",
        "protocol.t_paper=150",
        "protocol.chunk_steps=2000",
        *STRIPS,  # from the lattice: the rest-length stage is not what this is about
    ]
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "taigran.scene", "strain", "--out", str(out), "--set", *overrides],
        stderr=subprocess.PIPE,
    )
    seen, deadline = b"", time.time() + 120
    while not re.search(rb"step [1-9]", seen) and time.time() < deadline:
        seen += os.read(proc.stderr.fileno(), 4096)  # the progress bar: the run is under way
    proc.send_signal(signal.SIGTERM)
    rest = proc.communicate(timeout=120)[1]
    assert proc.returncode == 130, (seen + rest).decode()[-500:]
    assert b"--resume" in rest
    partial = _strict_json(out / "results.json")
    assert partial["complete"] is False and (out / "checkpoint.npz").exists()

    p = _cli("--resume", str(out), "--quiet")
    assert p.returncode == 0, p.stderr
    resumed = _strict_json(out / "results.json")
    assert resumed["complete"] is True and not (out / "checkpoint.npz").exists()

    whole = taigran.run_scene("strain", overrides, write=False).result
    assert resumed["F"] == whole.F and resumed["F_left"] == whole.F_left and resumed["residual"] == whole.residual


def test_resume_of_a_finished_folder_says_so(finished):
    p = _cli("--resume", str(finished[0]))
    assert p.returncode == 2 and "no checkpoint" in p.stderr
