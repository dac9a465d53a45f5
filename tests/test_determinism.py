"""Bit-identical results: the same strain batch run twice, and on 1 and on 2 CPU threads.

Taichi fixes its thread count at ``ti.init``, so every thread count is its own process: each
process runs the three settle modes one after another, each through the CLI's own entry
(``taigran.scene.main(["strain", "--threads", N, ...])``, as ``python -m taigran.scene`` calls it).
Three processes (2 threads, 2 threads again, 1 thread) serve the three modes' tests, and the later
two load the first one's kernels from the kernel cache. The per-system numbers in results.json are
compared bit for bit (``float.hex``, so even -0.0 against 0.0 would count as a difference), not
approximately.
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


def strain_argv(out: Path, threads: int, mode: str) -> list[str]:
    return ["strain", "--quiet", "--threads", str(threads), "--out", str(out / mode), "--set", *MODES[mode],
            "output.plot=false", "assembly.configs=" + json.dumps(CONFIGS),
            "protocol.strains=" + json.dumps(STRAINS)]  # fmt: skip


# One process, several CLI runs: each argv through taigran.scene.main, the exit codes printed last.
RUN_ALL = """
import json, sys
from taigran import backend, scene
try:
    codes = [scene.main(argv) for argv in json.loads(sys.argv[1])]
finally:
    backend.shutdown()
print(json.dumps(codes))
sys.exit(max(codes))
"""


def run_modes(out: Path, threads: int) -> dict:
    """Every mode's strain batch on ``threads`` threads in one process: {mode: results.json}."""
    argvs = [strain_argv(out, threads, mode) for mode in MODES]
    p = subprocess.run([sys.executable, "-c", RUN_ALL, json.dumps(argvs)], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)  # fmt: skip
    assert p.returncode == 0, f"exit {p.returncode}\n{p.stdout}\n{p.stderr}"
    assert json.loads(p.stdout.splitlines()[-1]) == [0] * len(MODES)
    return {mode: json.loads((out / mode / "results.json").read_text()) for mode in MODES}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    """{run: {mode: results.json}}: two runs on 2 threads and one on 1, one after another (concurrent
    processes contend for the kernel cache's lock)."""
    root = tmp_path_factory.mktemp("determinism")
    plan = [("two_a", 2), ("two_b", 2), ("one", 1)]
    return {name: run_modes(root / name, threads) for name, threads in plan}


def bits(x):
    """Exact representation: floats by their hex, lists element-wise, everything else as is."""
    if isinstance(x, float):
        return x.hex()
    if isinstance(x, list):
        return [bits(v) for v in x]
    return x


@pytest.mark.parametrize("mode", list(MODES))
def test_strain_batch_is_bit_identical_across_runs_and_thread_counts(runs, mode):
    # Every mode compares 1 thread against 2 and the 2-thread batch run a second time.
    a, one, two_b = runs["two_a"][mode], runs["one"][mode], runs["two_b"][mode]

    assert a["scene"]["backend"]["threads"] == 2 and one["scene"]["backend"]["threads"] == 1
    assert two_b["scene"]["backend"]["threads"] == 2
    assert a["scene"]["protocol"]["settle"] == mode
    n = len(CONFIGS) * len(STRAINS)
    assert len(a["F"]) == n and len(a["fits"]) == len(CONFIGS)
    assert a["system_config"] == [c for c in CONFIGS for _ in STRAINS]
    assert all(isinstance(v, float) for v in a["F"] + a["F_left"] + a["F_right"] + a["residual"])
    assert len(set(a["F"])) == n, "the systems should differ from each other, or the test shows little"
    if mode == "md":
        assert 0 < sum(a["settled"]) < n, "want some settled and some capped systems"

    for other, label in [(one, "1 thread against 2 threads"), (two_b, "run twice on 2 threads")]:
        for key in PER_SYSTEM:
            assert bits(other[key]) == bits(a[key]), f"{key} differs: {label}"
        for fa, fo in zip(a["fits"], other["fits"], strict=True):
            assert bits([fo[k] for k in PER_FIT]) == bits([fa[k] for k in PER_FIT]), f"fit differs: {label}"
