"""The benchmark scripts run (``--quick``), so that they cannot rot; a few of their numbers are physics.

Each script runs in its own process (the accuracy script starts float64 and float32 workers of its own),
all started together, writes into a temporary folder (lammps_peer.py into benchmarks/out/, ignored by
git), and must exit 0. No timing is asserted: the machine is shared.
"""

import json
import math
import os
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"


LMP = any(shutil.which(n) for n in ("lmp", "lmp_serial", "lmp_stable", "lmp_mpi"))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Start every script at once (they are mostly single-threaded); each test waits for its own."""
    env = dict(os.environ)
    env.setdefault("TAIGRAN_CACHE_DIR", str(ROOT / ".ticache"))
    jobs = {
        "accuracy": ["accuracy.py"],
        "throughput": ["throughput.py", "--no-lammps"],
        "stability": ["stability.py"],
        # base = head = this working tree: the comparison's own machinery, and its noise floor
        "compare": ["compare_revisions.py", "--base", str(ROOT)],
        "single_strip": ["single_strip.py", "--no-lammps"],
        # its workers on 1 and on every core, and LAMMPS on as many MPI ranks where lmp is there
        "thread_scaling": ["thread_scaling.py"],
    }
    if LMP:
        jobs["lammps"] = ["lammps_peer.py"]
    started = {}
    for name, (script, *args) in jobs.items():
        out = tmp_path_factory.mktemp(name)
        extra = [] if name == "lammps" else ["--out", str(out)]
        proc = subprocess.Popen(
            [sys.executable, str(BENCH / script), "--quick", *args, *extra],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        started[name] = (proc, out)
    yield started
    for proc, _ in started.values():
        if proc.poll() is None:
            proc.kill()


def finished(runs, name: str, timeout: float = 600) -> tuple[str, Path]:
    proc, out = runs[name]
    stdout, stderr = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, f"{name} failed:\n{stdout[-3000:]}\n{stderr[-3000:]}"
    return stdout, out


def installed_versions() -> dict:
    return {d: metadata.version(d) for d in ("taigran", "taichi", "numpy")}


def test_versions_from_metadata(monkeypatch):
    """backend.versions() reads the installed metadata: it no longer needs the package's __version__."""
    import taigran

    monkeypatch.delattr(taigran, "__version__")
    v = taigran.backend.versions()
    assert {k: v[k] for k in ("taigran", "taichi", "numpy")} == installed_versions()
    assert v["python"] == sys.version.split()[0]


def test_accuracy_quick(runs):
    _, tmp_path = finished(runs, "accuracy")
    data = json.loads((tmp_path / "accuracy.json").read_text())
    rows = data["rows"]
    assert (tmp_path / "accuracy.csv").exists() and (tmp_path / "accuracy.png").exists()
    # Verlet is second order on the smooth orbit: halving dt divides the error by ~4
    o = data["info"]["orders"]["orbit:error:verlet:f64"]["local"][0]
    assert 1.7 < o < 2.3
    # f64 and f32 both ran
    assert {r["precision"] for r in rows} == {"f64", "f32"}
    # the event-aware step beats fixed Gear-5 steps on the collision's worst onset phase (--quick: at dt = 1e-2)
    worst = {(r["scheme"], r["dt"]): r["error_worst_phase"] for r in rows if r["problem"] == "collide"}
    for dt in {d for _, d in worst}:
        assert worst[("verlet-events", dt)] < 0.5 * worst[("gear5", dt)], dt
    # the strain problem has its tight FIRE reference
    assert data["info"]["strain_reference"]["residual_max"] < 1e-11


def test_throughput_quick(runs):
    _, tmp_path = finished(runs, "throughput")
    res = json.loads((tmp_path / "throughput.json").read_text())
    assert [r["B"] for r in res["batches"]] == [1]  # --quick: one batch size, both schemes and the oracle
    for r in res["batches"]:
        assert r["gear5"]["system_steps_per_s"] > 0 and r["numpy_gear5"]["system_steps_per_s"] > 0
    assert (tmp_path / "throughput.md").read_text().startswith("### 15-grain strip")
    # results record the installed versions, beside the provenance of the run
    assert res["versions"]["taigran"] == installed_versions()["taigran"]
    for prov in (res["provenance"], res["provenance_end"]):
        assert {k: prov["versions"][k] for k in ("taigran", "taichi", "numpy")} == installed_versions()
        assert prov["cores"] == os.cpu_count() and "throughput.py" in " ".join(prov["command"])


def test_stability_quick(runs):
    _, tmp_path = finished(runs, "stability")
    res = json.loads((tmp_path / "stability.json").read_text())
    assert res["non_finite_unflagged"] == 0
    # Verlet's linear bound is omega h = 2
    assert abs(res["theory"]["verlet"]["hard_bound_undamped_1e-6"] - 2.0) < 1e-3
    classes = {c["class"] for c in res["cases"]}
    assert "stable" in classes and classes <= {"stable", "silently wrong", "diverged"}
    assert {k: res["provenance"]["versions"][k] for k in ("taigran", "taichi", "numpy")} == installed_versions()


def test_single_strip_quick(runs):
    _, tmp_path = finished(runs, "single_strip")
    res = json.loads((tmp_path / "single_strip.json").read_text())
    # both kernels ran the same steps to the same bits (the script asserts it before writing); --quick runs
    # Gear-5 only (Verlet's registers/pairs bits: tests/test_pairs_kernel.py, every scheme and model case)
    assert res["bit_identical"] is True
    assert set(res["steps_per_s"]) == {"gear5/registers", "gear5/pairs"}
    assert all(v > 0 for v in res["steps_per_s"].values())
    assert all(v > 0 for v in res["cold_compile_s"].values())


def test_thread_scaling_quick(runs):
    _, tmp_path = finished(runs, "thread_scaling")
    res = json.loads((tmp_path / "results.json").read_text())
    cores = [str(c) for c in res["cores"]]
    assert cores[0] == "1" and len(cores) == (1 if os.cpu_count() == 1 else 2)
    (row,) = res["rows"]
    assert set(row["taigran_s_per_step"]) == set(cores) and all(v > 0 for v in row["taigran_s_per_step"].values())
    assert set(row["taigran_status"].values()) == {"running"}
    assert row["taigran_speedup"]["1"] == 1.0
    assert 200 < row["taigran_bytes_per_grain"] < 1000
    if LMP and shutil.which("mpirun"):
        assert all(v > 0 for v in row["lammps_s_per_step"].values())
        assert all(0 < v < math.inf for v in row["lammps_bytes_per_grain"].values())  # its memory line was read


def test_compare_revisions_quick(runs):
    out, tmp_path = finished(runs, "compare")
    res = json.loads((tmp_path / "compare_revisions.json").read_text())
    names = [r["workload"] for r in res["rows"]]
    # --quick: the strip's MD, a batch's and a block's FIRE (the other workloads are these builders again)
    assert names == ["strip gear5 registers", "fire batch256", "fire large 1k"]
    for r in res["rows"]:
        for key in ("base_s", "head_s", "ratio", "round_ratio_median"):
            assert math.isfinite(r[key]) and r[key] > 0, (r["workload"], key, r[key])
        assert r["n"] >= 1 and len(r["base_walls"]) == len(r["head_walls"]) == res["rounds"]
    # both sides ran this tree's package, and say which versions
    assert res["base"]["path"] == res["head"]["path"] == str(ROOT)
    assert {k: res["head"]["versions"][k] for k in ("taigran", "taichi", "numpy")} == installed_versions()
    md = (tmp_path / "compare_revisions.md").read_text()
    assert md.count("\n| ") == len(names) + 1 and "head / base" in md  # header row + one row a workload
    assert "head/base" in out


@pytest.mark.skipif(not LMP, reason="LAMMPS (lmp) is not on the PATH: apt-get install -y lammps")
def test_lammps_peer_quick(runs):
    out, _ = finished(runs, "lammps")
    assert "collision: e LAMMPS" in out
    # LAMMPS's Verlet and taigran's agree per phase to round-off
    diff = float(out.split("per phase")[1].split()[0])
    assert diff < 1e-12
    # at an angle, no friction: each system's lab-frame velocities after (one phase), to round-off
    oblique = float(out.split("max |v_after LAMMPS - taigran|")[1].split()[0])
    assert oblique < 1e-12
    # with friction (linear_history, mu = 0.3, 5-80 degrees): LAMMPS's own variant to round-off, the 1e-4
    # many times over; the energy-conserving lever within O(overlap / d) of it
    friction = out.split("frictional collision")[1].splitlines()[0]
    v_l, w_l = (float(x.rstrip(";,")) for x in friction.split("friction_variant lammps: max |v_after LAMMPS - taigran|")
                [1].replace("|omega_after|", "").split()[:2])  # fmt: skip
    v_c, w_c = (float(x.rstrip(",")) for x in friction.split("contact point): ")[1].split()[:2])
    assert v_l < 1e-12 and w_l < 1e-12 and 1e-4 < max(v_c, w_c) < 0.1
    rolling = out.split("rolling resistance")[1].splitlines()[0].split("max |v_after LAMMPS - taigran|")[1]
    v_r, w_r = (float(x.rstrip(",")) for x in rolling.replace("|omega_after|", "").split()[:2])
    assert v_r < 1e-12 and w_r < 1e-12
    # Hertz (hertz/material, viscoelastic): the same bits' worth per phase at one dt, Gear-5 at its own within 1e-4
    hertz = out.split("hertz collision: worst gear5 - LAMMPS")[1].splitlines()[0].split()
    assert float(hertz[0].rstrip(";")) < 1e-4 and float(hertz[-1]) < 1e-12
