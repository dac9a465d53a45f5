"""Bit-identical results: the same strain batch run twice, and on 1 and on 2 CPU threads.

Taichi fixes its thread count at ``ti.init``, so every run is its own process
(``python -m taigran.scene strain --threads N``). The per-system numbers in
results.json are compared bit for bit (``float.hex``, so even -0.0 against 0.0
would count as a difference), not approximately.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ["000 00 000 00 000 00", "000 10 100 10 000 00", "000 10 011 10 000 00"]
STRAINS = [-5e-4, -4e-4, -3e-4, -2e-4, -1e-4, 0.0]  # the scene's defaults, pinned here
PER_SYSTEM = ["L", "F", "F_left", "F_right", "residual", "kinetic", "settled", "settle_steps", "settle_time"]
PER_FIT = ["config", "C", "Y1", "slope", "intercept", "r2"]

# Short runs of each settle mode, each a batch of 3 configurations x 6 strains. The paper and md modes
# strain from the lattice (no rest-length stage: fewer kernels to compile in each process); the FIRE
# mode keeps the default rest-length FIRE stage, so that stage is under the same bit contract.
MODES = {
    # the brief's case: the paper's fixed-time MD, here t = 0..5 (5000 Gear-5 steps)
    "paper": ["protocol.settle=paper", "protocol.t_paper=5", "protocol.strain_origin=lattice"],
    # MD settling with loose tolerances and a low cap: some systems settle (and stop), some do not
    "md": [
        "protocol.settle=md",
        "protocol.force_tol=1e-4",
        "protocol.kinetic_tol=1e-8",
        "protocol.t_final=30",
        "protocol.strain_origin=lattice",
    ],
    # FIRE: per-system adaptive steps, stopped at the force tolerance
    "fire": ["protocol.settle=fire", "protocol.t_final=20"],
}


def run_strain(out: Path, threads: int, sets: list[str]) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "taigran.scene", "strain", "--quiet", "--threads", str(threads),
           "--out", str(out), "--set", *sets, "output.plot=false",
           "assembly.configs=" + json.dumps(CONFIGS), "protocol.strains=" + json.dumps(STRAINS)]  # fmt: skip
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(p: subprocess.Popen, out: Path) -> dict:
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, f"exit {p.returncode}\n{stdout}\n{stderr}"
    return json.loads((out / "results.json").read_text())


def bits(x):
    """Exact representation: floats by their hex, lists element-wise, everything else as is."""
    if isinstance(x, float):
        return x.hex()
    if isinstance(x, list):
        return [bits(v) for v in x]
    return x


@pytest.mark.parametrize("mode", list(MODES))
def test_strain_batch_is_bit_identical_across_runs_and_thread_counts(tmp_path, mode):
    sets = MODES[mode]
    # One after another (concurrent processes contend for the kernel cache's lock). Every mode
    # compares 1 thread against 2; the paper mode also runs the 2-thread batch a second time.
    plan = [("two_a", 2), ("two_b", 2), ("one", 1)] if mode == "paper" else [("two_a", 2), ("one", 1)]
    runs = {name: finish(run_strain(tmp_path / name, t, sets), tmp_path / name) for name, t in plan}
    a, one = runs["two_a"], runs["one"]

    assert a["scene"]["backend"]["threads"] == 2 and one["scene"]["backend"]["threads"] == 1
    n = len(CONFIGS) * len(STRAINS)
    assert len(a["F"]) == n and len(a["fits"]) == len(CONFIGS)
    assert a["system_config"] == [c for c in CONFIGS for _ in STRAINS]
    assert all(isinstance(v, float) for v in a["F"] + a["F_left"] + a["F_right"] + a["residual"])
    assert len(set(a["F"])) == n, "the systems should differ from each other, or the test shows little"
    if mode == "md":
        assert 0 < sum(a["settled"]) < n, "want some settled and some capped systems"

    others = [(one, "1 thread against 2 threads")]
    if "two_b" in runs:
        others.append((runs["two_b"], "run twice on 2 threads"))
    for other, label in others:
        for key in PER_SYSTEM:
            assert bits(other[key]) == bits(a[key]), f"{key} differs: {label}"
        for fa, fo in zip(a["fits"], other["fits"], strict=True):
            assert bits([fo[k] for k in PER_FIT]) == bits([fa[k] for k in PER_FIT]), f"fit differs: {label}"
