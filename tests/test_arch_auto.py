"""backend.arch = "auto": CUDA where a working CUDA device is found, else the CPU, never a crash."""

import json
import subprocess
import sys

import pytest

from taigran import backend


@pytest.fixture
def fresh(monkeypatch):
    monkeypatch.setattr(backend, "_auto", None)
    return monkeypatch


def test_no_sign_of_a_device_is_the_cpu_without_a_probe(fresh):
    fresh.setattr(backend, "cuda_evidence", lambda: None)
    fresh.setattr(backend, "probe_cuda", lambda: pytest.fail("probed although no device was seen"))
    assert backend.resolve_auto() == "cpu"


def test_a_device_that_does_not_start_is_the_cpu_with_a_line_saying_why(fresh, capsys):
    fresh.setattr(backend, "cuda_evidence", lambda: "/dev/nvidia0")
    fresh.setattr(backend, "probe_cuda", lambda: (False, "the CUDA probe crashed (signal 11)"))
    assert backend.resolve_auto() == "cpu"
    err = capsys.readouterr().err
    assert "/dev/nvidia0 is present but the CUDA probe crashed (signal 11); running on the CPU" in err


def test_a_device_that_starts_is_chosen_and_the_probe_runs_once(fresh):
    calls = []
    fresh.setattr(backend, "cuda_evidence", lambda: "libcuda.so.1")
    fresh.setattr(backend, "probe_cuda", lambda: calls.append(1) or (True, ""))
    assert backend.resolve_auto() == "cuda" and backend.resolve_auto() == "cuda" and calls == [1]


def test_the_real_probe_on_a_machine_without_cuda_reports_false_and_this_process_lives():
    if backend.cuda_evidence() is not None:
        ok, _ = backend.probe_cuda()
        assert isinstance(ok, bool)  # a machine with a device: whatever it says, this process is alive
        return
    ok, why = backend.probe_cuda()
    assert ok is False and why


def test_the_cli_with_arch_auto_runs_and_records_what_ran(tmp_path):
    out = tmp_path / "run"
    args = ["collide", "--arch", "auto", "--quiet", "--out", str(out), "--set", "output.plot=false"]
    p = subprocess.run([sys.executable, "-m", "taigran.scene", *args], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    res = json.loads((out / "results.json").read_text())
    assert res["scene"]["backend"]["arch"] == "auto"
    assert res["arch"] in (("cpu",) if backend.cuda_evidence() is None else ("cpu", "cuda"))
