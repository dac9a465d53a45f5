"""The block scene: the generalised lattice, random interstitials, the large engine with a cutoff."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

import taigran
from taigran.lattice import Lattice
from taigran.model import I

BLOCK = {"assembly.columns": 16, "assembly.rows": 14, "protocol.strains": [-3e-4, -1e-4]}


def test_block_scene_runs_on_the_large_engine_and_states_the_truncation(tmp_path):
    rec = taigran.run_scene("block", BLOCK, out=tmp_path)
    r = rec.result
    assert r.engine == "GrainsEngine" and r.n_grains == Lattice(16, 14).n >= 200
    assert all(r.settled) and r.Y1 is not None and r.Y1 > 0
    np.testing.assert_allclose(r.F_left, -np.array(r.F_right), atol=1e-5)
    data = json.loads((tmp_path / "results.json").read_text())
    for key in ("n_grains", "steps", "wall_s", "grain_steps_per_s", "truncation"):
        assert key in data
    assert data["truncation"]["tail_over_contact"] > 0


def test_random_placement_is_seeded_and_has_the_asked_concentration():
    def types(seed):
        s = taigran.load_scene("block", {"assembly.seed": seed})
        from taigran.protocols import random_config

        return taigran.parse_config(random_config(s), Lattice(s.assembly.columns, s.assembly.rows))

    a, b, c = types(0), types(0), types(1)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    lat = Lattice(40, 26)
    assert np.count_nonzero(a == I) == round(0.2 * lat.interior.size)


def test_fixed_steps_mode_reports_throughput():
    # the block and strains of the scene test above: an engine of the same shape, whose fields (and the
    # kernels compiled for them) are reused from that test's
    over = {**BLOCK, "protocol.steps": 200, "protocol.settle": "md"}
    r = taigran.run_scene("block", over, write=False).result
    assert r.steps == 200 and r.grain_steps_per_s > 0 and not any(r.settled)


def test_large_scaling_benchmark_runs_quick(tmp_path, monkeypatch, capsys):
    """benchmarks/large_scaling.py --quick, in this process (a child would start Taichi and compile afresh)."""
    script = Path(__file__).resolve().parent.parent / "benchmarks" / "large_scaling.py"
    monkeypatch.setattr(sys, "path", list(sys.path))  # the script puts benchmarks/ first on it
    spec = importlib.util.spec_from_file_location("large_scaling", script)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    # the script releases Taichi at its end; here the rest of the session still needs it
    monkeypatch.setattr(taigran.backend, "shutdown", lambda: None)
    arch = taigran.backend.active().arch  # the session's backend: the script's init is then a no-op
    assert bench.main(["--quick", "--arch", arch, "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "results.json").read_text())
    assert [r["n_grains"] for r in res["large"]] == [bench.block_lattice(n).n for n in (1000, 4000)]
    assert all(r["grain_steps_per_s"] > 0 and r["status"] == "running" for r in res["large"])
    assert res["exponent"] is not None and res["truncation_measured"] is not None
    assert (tmp_path / "results.md").read_text() in capsys.readouterr().out


def test_the_friction_cost_benchmark_runs_quick(tmp_path, monkeypatch):
    """benchmarks/friction_cost.py --quick in this process: a 1e3-grain block with and without friction in the
    grains layout, both stepped and timed (the figures themselves are in benchmarks/RESULTS.md, section 16). Here,
    beside large_scaling's quick run: its frictionless block is the same engine, whose kernels it reuses."""
    script = Path(__file__).resolve().parent.parent / "benchmarks" / "friction_cost.py"
    monkeypatch.setattr(sys, "path", list(sys.path))
    spec = importlib.util.spec_from_file_location("friction_cost", script)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--quick", "--out", str(tmp_path)]) == 0
    (row,) = json.loads((tmp_path / "friction_cost.json").read_text())["rows"]
    assert row["n_grains"] > 900 and all(t > 0 for t in row["s_per_step"].values())
    assert row["bytes_per_grain"]["friction"] > row["bytes_per_grain"]["frictionless"]
