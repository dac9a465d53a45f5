"""Sweeps (taigran.sweep): point ids, skipping, bad input, and Dask against the serial run.

The Dask tests share one 2-worker LocalCluster that this module starts (processes, one thread
each), so a worker can be killed by its pid while a sweep runs on it.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from taigran.sweep import SweepSpec, build_points, cli, read_sweep_file, run_sweep
from taigran.sweep.tasks import read_complete

CONFIGS = ["000 00 000 00 000 00", "000 10 100 10 000 00", "000 10 011 10 000 00", "000 11 000 00 000 00"]
# A tiny strain sweep: 4 configurations x 2 values of k1, FIRE, two strains (8 points).
STRAIN = {"protocol.settle": "fire", "protocol.strains": [-5e-4, -3e-4], "assembly.configs": CONFIGS}
# What differs between two runs of one point that are not its numbers: timing, the batch it ran in.
# "layout" too: the step kernel follows the thread count (a worker runs one), with the same bits
NOT_NUMBERS = ("wall_s", "steps", "grain_steps_per_s", "bytes_per_grain", "memory_per_grain", "engine", "layout",
               "sweep", "versions", "notes")  # fmt: skip


def strain_spec(batch: int) -> SweepSpec:
    return SweepSpec("strain", grid={"model.k1": [1e-2, 2e-2]}, set=dict(STRAIN), split=True, batch=batch)


def numbers(root: Path, ids) -> dict:
    """Each point's results.json without timing and provenance (backend.threads too: 1 on a worker)."""
    out = {}
    for i in ids:
        d = json.loads((root / i / "results.json").read_text())
        for key in NOT_NUMBERS:
            d.pop(key, None)
        d["scene"]["backend"].pop("threads")
        out[i] = d
    return out


def table_rows(root: Path) -> list[dict]:
    with open(root / "sweep.csv", newline="") as fh:
        return list(csv.DictReader(fh))


# ------------------------------------------------------------------ points and ids (no Taichi)
def test_point_ids_do_not_depend_on_grid_order_or_labels(tmp_path):
    a = build_points(SweepSpec("collide", grid={"model.k_r": [40, 50], "model.k_v": [0.2, 0.5]}))
    b = build_points(SweepSpec("collide", grid={"model.k_v": [0.5, 0.2], "model.k_r": [50.0, 40]}))
    assert len(a) == 4 and {p.id for p in a} == {p.id for p in b}
    labels = {"output.dir": "elsewhere", "backend.threads": 1, "scene.name": "x", "output.plot": True}
    c = build_points(SweepSpec("collide", grid={"model.k_r": [40, 50], "model.k_v": [0.2, 0.5]}, set=labels))
    assert {p.id for p in c} == {p.id for p in a}  # what does not change the physics is not in the id
    d = build_points(SweepSpec("collide", grid={"model.k_r": [40, 50], "model.k_v": [0.2, 0.5]}, set={"model.mass": 2}))
    assert not {p.id for p in d} & {p.id for p in a}
    f = tmp_path / "s.toml"
    f.write_text('[sweep]\nscene = "collide"\n[sweep.grid]\nmodel.k_v = [0.2, 0.5]\nmodel.k_r = [40, 50]\n')
    assert {p.id for p in build_points(read_sweep_file(str(f)))} == {p.id for p in a}


def test_split_points_are_the_configurations():
    split = build_points(SweepSpec("strain", set={"assembly.configs": CONFIGS[:2]}, split=True))
    one_by_one = build_points(SweepSpec("strain", grid={"assembly.config": CONFIGS[:2]}))
    assert [p.id for p in split] == [p.id for p in one_by_one]
    assert len(build_points(SweepSpec("strength_map", split=True))) == 124  # 6 named + 120 placements - 2 shared


# ------------------------------------------------------------------ bad input: exit 2 before any work
@pytest.mark.parametrize(
    "args, says",
    [
        (["--grid", "model.k_xx=[1,2]"], "--grid model.k_xx"),
        (["--grid", "model.k_r=[]"], "a non-empty list"),
        (["--grid", "model.k_r=[40,-1]"], "model.k_r"),
        (["--set", "protocol.nope=1", "--grid", "model.k_r=[40]"], "protocol.nope"),
        (["--grid", "model.k_r=[40]", "--scheduler", "tcp://127.0.0.1:9", "--timeout", "1"], "reachable Dask"),
        (["--grid", "model.k_r=[40]", "--scheduler-file", "/nonexistent/scheduler.json"], "scheduler file"),
    ],
)
def test_bad_input_exits_2_before_any_work(tmp_path, capsys, args, says):
    if "--scheduler" in args:
        pytest.importorskip("distributed")
    root = tmp_path / "sweep"
    assert cli.main(["collide", "--out", str(root), *args]) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1 and "Traceback" not in err
    assert not root.exists()


def test_bad_sweep_file_exits_2(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('[sweep]\nscene = "collide"\ngrids = {model.k_r = [40]}\n')  # a misspelt [sweep] key
    assert cli.main([str(f), "--workers", "0", "--out", str(tmp_path / "out")]) == 2
    assert "sweep.grids" in capsys.readouterr().err and not (tmp_path / "out").exists()
    f.write_text('[sweep]\nscene = "collide"\n[sweep.grid]\nmodel.k_r = []\n')
    assert cli.main([str(f), "--workers", "0", "--out", str(tmp_path / "out")]) == 2
    assert "non-empty list" in capsys.readouterr().err


def test_missing_dask_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed now fails
    root = tmp_path / "sweep"
    assert cli.main(["collide", "--grid", "model.k_r=[40,50]", "--workers", "2", "--out", str(root)]) == 2
    err = capsys.readouterr().err
    assert "pip install 'taigran[cluster]'" in err and "--workers 0" in err
    assert not root.exists()


# ------------------------------------------------------------------ serial runs, skipping, sweep.csv
@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The strain sweep in this process, each point alone (batch 1: run_scene into its folder)."""
    root = tmp_path_factory.mktemp("serial")
    outcome = run_sweep(strain_spec(batch=1), root, workers=0, quiet=True)
    return root, outcome


def test_serial_sweep_writes_every_point_and_sweep_csv(serial):
    root, outcome = serial
    assert outcome.points == outcome.ran == 8 and not outcome.failed
    rows = table_rows(root)
    assert len(rows) == 8 and len({r["id"] for r in rows}) == 8
    assert {r["config"] for r in rows} == set(CONFIGS) and all(r["status"] == "done" for r in rows)
    assert all(float(r["Y1"]) > 0 for r in rows)
    assert not list(root.glob(".sweep.csv.*"))  # written through a temporary file and renamed
    assert (root / "summary.csv").is_file() and len(outcome.summary) == 2 * 4  # k1 x C (4 configurations, 4 Cs)


def test_complete_points_are_skipped(serial, tmp_path):
    root, _ = serial
    again = run_sweep(strain_spec(batch=1), root, workers=0, quiet=True)
    assert again.ran == 0 and again.skipped == 8
    ids = sorted(p.name for p in root.iterdir() if p.is_dir())
    copy = tmp_path / "copy"
    copy.mkdir()
    for i in ids:  # a copy of the sweep, two of its points not complete
        (copy / i).mkdir()
        (copy / i / "results.json").write_text((root / i / "results.json").read_text())
    partial = json.loads((copy / ids[0] / "results.json").read_text())
    (copy / ids[0] / "results.json").write_text(json.dumps({**partial, "complete": False}))
    (copy / ids[1] / "results.json").unlink()
    rest = run_sweep(strain_spec(batch=1), copy, workers=0, quiet=True)
    assert rest.ran == 2 and rest.skipped == 6 and len(table_rows(copy)) == 8
    assert numbers(copy, ids[:2]) == numbers(root, ids[:2])


def test_a_diverged_point_is_complete_and_says_so(tmp_path):
    """A batch in which a system diverges is rerun point by point: each point's folder gets the run's
    results (null numbers), its row says "diverged", and the command exits 3 as a scene run does."""
    sets = {"assembly.configs": CONFIGS[:2], "protocol.settle": "md", "integrator.dt": 0.6,
            "integrator.dt_check": "off", "protocol.t_final": 100.0, "protocol.strains": [-5e-4, -3e-4]}  # fmt: skip
    outcome = run_sweep(SweepSpec("strain", set=sets, split=True, batch=2), tmp_path, workers=0, quiet=True)
    assert len(outcome.diverged) == 2 and not outcome.failed
    assert [r["status"] for r in table_rows(tmp_path)] == ["diverged", "diverged"]
    args = ["strain", "--split", "--workers", "0", "--quiet", "--out", str(tmp_path), "--set"]
    args += [f"{k}={json.dumps(v)}" for k, v in sets.items()]
    assert cli.main(args) == 3  # every point complete already: nothing runs, the status stays


# ------------------------------------------------------------------ Dask
@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


def test_two_workers_bit_identical_to_serial(serial, cluster, tmp_path):
    """On the cluster the configurations of one k1 share a batch (batch 4, split per configuration);
    serially each ran alone: every number agrees bit for bit (floats parsed from their repr)."""
    root, _ = serial
    outcome = run_sweep(strain_spec(batch=4), tmp_path, scheduler=cluster.scheduler_address, workers=0, quiet=True)
    assert outcome.ran == 8 and not outcome.failed
    ids = [r["id"] for r in table_rows(root)]
    merged = numbers(tmp_path, ids)
    assert merged == numbers(root, ids)
    batches = [json.loads((tmp_path / i / "results.json").read_text())["sweep"]["batch_configurations"] for i in ids]
    assert batches == [4] * 8


def test_a_killed_worker_costs_only_a_retry(cluster, tmp_path):
    """One worker is killed (SIGKILL, by pid) while it runs a task: Dask gives the task to the other
    worker, the retry skips what the killed try had finished, and every point ends complete once."""
    from distributed import Client

    spec = SweepSpec("collide", grid={"model.k_r": [40.0 + 2 * k for k in range(12)]}, set={"protocol.phases": 64},
                     batch=1)  # fmt: skip
    n = len(build_points(spec))
    result: dict = {}
    thread = threading.Thread(
        target=lambda: result.update(
            outcome=run_sweep(spec, tmp_path, scheduler=cluster.scheduler_address, workers=0, quiet=True)
        )  # fmt: skip
    )
    thread.start()
    seen_rows = []
    with Client(cluster.scheduler_address) as client:
        pids = client.run(os.getpid)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            done = sum(read_complete(p) is not None for p in tmp_path.iterdir() if p.is_dir())
            busy = [w for w, keys in client.processing().items() if keys and w in pids]
            if (tmp_path / "sweep.csv").exists():
                seen_rows.append(len(table_rows(tmp_path)))  # always readable whole: written atomically
            if done >= 1 and busy:
                break
            time.sleep(0.02)
        os.kill(pids[busy[0]], signal.SIGKILL)
    thread.join(timeout=120)
    assert not thread.is_alive()
    assert done < n  # the kill came mid-sweep
    outcome = result["outcome"]
    assert not outcome.failed and outcome.points == n
    rows = table_rows(tmp_path)
    assert len(rows) == n and len({r["id"] for r in rows}) == n and all(r["status"] == "done" for r in rows)
    folders = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert len(folders) == n and all(read_complete(p, p.name) is not None for p in folders)
    assert all(0 <= k <= n for k in seen_rows)
    rerun = run_sweep(spec, tmp_path, scheduler=cluster.scheduler_address, workers=0, quiet=True)
    assert rerun.ran == 0 and rerun.skipped == n


def test_an_interrupted_sweep_reruns_only_the_rest(tmp_path):
    """Ctrl-C (SIGINT) stops a serial sweep with exit 130; the same command again runs only the
    points that had not finished."""
    import subprocess

    root = tmp_path / "sweep"
    grid = "model.k_r=[" + ",".join(str(40 + k) for k in range(16)) + "]"
    cmd = [sys.executable, "-m", "taigran.sweep", "collide", "--grid", grid, "--workers", "0", "--batch", "1",
           "--quiet", "--out", str(root)]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if root.is_dir() and sum(read_complete(p) is not None for p in root.iterdir() if p.is_dir()) >= 2:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "rerun the same command" in err
    done = sum(read_complete(p, p.name) is not None for p in root.iterdir() if p.is_dir())
    assert 2 <= done < 16
    spec = SweepSpec("collide", grid={"model.k_r": [40 + k for k in range(16)]}, batch=1)
    rest = run_sweep(spec, root, workers=0, quiet=True)
    assert rest.skipped == done and rest.ran == 16 - done and len(table_rows(root)) == 16
