"""The sweep's rough edges (issue 25): Ctrl-C with Dask workers, diverged points on a rerun, one rule for
--grid and [sweep.grid], a group of one in the summary, a bad $TAIGRAN_WORKER_CACHE."""

from __future__ import annotations

import csv
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from taigran.sweep import SweepSpec, build_points, cli, read_sweep_file, run_sweep, table
from taigran.sweep.tasks import read_complete

REPO = Path(__file__).resolve().parent.parent


def complete_folders(root: Path) -> int:
    return sum(read_complete(p, p.name) is not None for p in root.iterdir() if p.is_dir()) if root.is_dir() else 0


def alive(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie, dead but not reaped by its new parent, is not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


# ------------------------------------------------------------------ Ctrl-C with Dask workers
@pytest.mark.skipif(not Path("/proc").is_dir() or sys.platform == "win32", reason="POSIX signals and /proc")
def test_ctrl_c_stops_a_sweep_with_workers_and_a_rerun_finishes_it(tmp_path):
    """Ctrl-C at a terminal: SIGINT to the whole process group, pressed three times, while 2 Dask workers
    run. The sweep is started with SIGINT ignored, as a script's background job is (how it was found
    to be ignored): the sweep's process owns the signal all the same. It stops the workers, keeps the
    finished points, exits 130 with one line, and the same sweep again runs only the rest."""
    pytest.importorskip("distributed")
    n = 10  # few points: the cost is the cluster start and the first compile; the stop comes after one
    root = tmp_path / "sweep"
    ks = [40 + k for k in range(n)]
    grid = "model.k_r=[" + ",".join(map(str, ks)) + "]"
    cmd = [sys.executable, "-m", "taigran.sweep", "collide", "--grid", grid, "--set", "protocol.phases=2",
           "--workers", "2", "--batch", "1", "--out", str(root)]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    # trap '' INT: SIG_IGN, inherited through exec (a non-interactive shell's background job has it)
    shell = "trap '' INT; exec " + shlex.join(cmd)
    proc = subprocess.Popen(["sh", "-c", shell], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and complete_folders(root) < 1:
            time.sleep(0.02)
        assert proc.poll() is None, proc.communicate()[1]  # still running: the stop comes mid-sweep
        sent = time.monotonic()
        for _ in range(3):  # Ctrl-C, and again while it stops: the later ones must not cut the shutdown
            os.killpg(proc.pid, signal.SIGINT)
            time.sleep(0.2)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    took = time.monotonic() - sent
    assert proc.returncode == 130, err
    assert took < 30, took
    done = complete_folders(root)
    said = re.findall(r"interrupted: (\d+) of (\d+) points complete in .*; rerun the same command to finish", err)
    assert said == [(str(done), str(n))], err
    assert 1 <= done < n
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    pids = [int(p) for p in re.search(r"Dask workers \(pids ([\d, ]+)\)", err).group(1).split(", ")]
    assert len(pids) == 2
    time.sleep(0.5)
    assert not [p for p in pids if alive(p)]  # no worker left running
    with open(root / "sweep.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == done  # the table has the points that finished
    spec = SweepSpec("collide", grid={"model.k_r": ks}, set={"protocol.phases": 2}, batch=1)
    rest = run_sweep(spec, root, workers=0, quiet=True)
    assert rest.skipped == done and rest.ran == n - done and not rest.failed
    assert complete_folders(root) == n


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_sigterm_stops_a_sweep_with_the_same_line(tmp_path):
    """SIGTERM (a batch system's stop) as Ctrl-C: the same line, exit 130, nothing cut in half."""
    root = tmp_path / "sweep"
    grid = "model.k_r=[" + ",".join(str(40 + k) for k in range(16)) + "]"
    cmd = [sys.executable, "-m", "taigran.sweep", "collide", "--grid", grid, "--set", "protocol.phases=2",
           "--workers", "0", "--batch", "1", "--quiet", "--out", str(root)]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None and complete_folders(root) < 1:
            time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    done = complete_folders(root)
    assert 1 <= done < 16
    assert f"interrupted: {done} of 16 points complete" in err and "rerun the same command to finish" in err


# ------------------------------------------------------------------ a diverged point is a finished point
def test_a_diverged_point_is_not_run_again(tmp_path, capsys):
    """dt far past stability: collide diverges before it has any result. Its folder is still marked
    complete (status diverged), and the same command again reports it complete and runs nothing."""
    root = tmp_path / "sweep"
    args = ["collide", "--grid", "integrator.dt=[0.001,0.5]", "--set", "integrator.dt_check=off",
            "protocol.phases=2", "--workers", "0", "--quiet", "--out", str(root)]  # fmt: skip
    assert cli.main(args) == 3
    first = capsys.readouterr()
    assert "2 run now, 0 complete already, 1 diverged" in first.out, first
    with open(root / "sweep.csv", newline="") as fh:
        status = {r["integrator.dt"]: r["status"] for r in csv.DictReader(fh)}
    assert status == {"0.001": "done", "0.5": "diverged"}
    diverged = [
        p
        for p in root.iterdir()
        if p.is_dir()
        and read_complete(
            p,
            p.name,
        )
        is not None
    ]
    assert len(diverged) == 2
    (bad,) = [p for p in diverged if json.loads((p / "results.json").read_text()).get("status") == ["diverged"]]
    data = json.loads((bad / "results.json").read_text())
    assert data["complete"] is True and "diverged" in data["diverged"] and data["scene"]["integrator"]["dt"] == 0.5
    stamp = (bad / "results.json").stat().st_mtime_ns
    assert cli.main(args) == 3  # still a sweep with a diverged point
    again = capsys.readouterr()
    assert "0 run now, 2 complete already, 1 diverged" in again.out, again
    assert (bad / "results.json").stat().st_mtime_ns == stamp  # not run (nor written) again


# ------------------------------------------------------------------ --grid and [sweep.grid]: one rule
def spec_of(argv: list[str]) -> SweepSpec:
    return cli.spec_from_args(cli.build_parser().parse_args(argv))


def test_a_single_grid_value_is_an_axis_of_one_point_in_both_places(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[sweep]\nscene = "collide"\n[sweep.grid]\nmodel.k_r = 50\nmodel.k_v = [0.2, 0.5]\n')
    from_file = build_points(read_sweep_file(str(f)))
    from_cli = build_points(spec_of(["collide", "--grid", "model.k_r=50", "--grid", "model.k_v=[0.2,0.5]"]))
    listed = build_points(SweepSpec("collide", grid={"model.k_r": [50], "model.k_v": [0.2, 0.5]}))
    assert [p.id for p in from_file] == [p.id for p in from_cli] == [p.id for p in listed]
    assert len(listed) == 2 and all(p.params["model.k_r"] == 50 for p in from_file)


@pytest.mark.parametrize(
    "grid",
    [
        ["--grid", "model.k_r=[40,50]", "--grid", "model.k_r=[60]"],
        ["--grid", "model.k_r=[40,50]", "--grid", " model.k_r = 60"],
    ],
)
def test_a_grid_key_given_twice_on_the_command_line_exits_2(tmp_path, capsys, grid):
    root = tmp_path / "out"
    assert cli.main(["collide", "--workers", "0", "--out", str(root), *grid]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "--grid model.k_r" in err and "twice" in err
    assert not root.exists()


@pytest.mark.parametrize(
    "body, says",
    [
        # TOML keeps a quoted and a dotted key apart, but both name the field model.k_r
        ('[sweep.grid]\n"model.k_r" = [40]\nmodel.k_r = [50]\n', "sweep.grid.model.k_r = [50]"),
        ("[sweep.grid]\nmodel.k_r = [40]\nmodel.k_r = [50]\n", "'model.k_r = [50]'"),  # TOML refuses it: its line
        ("[sweep.grid]\nmodel.k_r = [40]\n[sweep.grid.model]\nk_r = [50]\n", "'[sweep.grid.model]'"),
    ],
)
def test_a_grid_key_given_twice_in_a_sweep_file_exits_2(tmp_path, capsys, body, says):
    f = tmp_path / "s.toml"
    f.write_text('[sweep]\nscene = "collide"\n' + body)
    root = tmp_path / "out"
    assert cli.main([str(f), "--workers", "0", "--out", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert says in err, err
    assert not root.exists()


def test_an_empty_grid_is_refused_in_both_places(tmp_path, capsys):
    assert cli.main(["collide", "--grid", "model.k_r=[]", "--workers", "0", "--out", str(tmp_path / "a")]) == 2
    assert "non-empty list" in capsys.readouterr().err
    f = tmp_path / "s.toml"
    f.write_text('[sweep]\nscene = "collide"\n[sweep.grid]\nmodel.k_r = []\n')
    assert cli.main([str(f), "--workers", "0", "--out", str(tmp_path / "b")]) == 2
    assert "non-empty list" in capsys.readouterr().err


# ------------------------------------------------------------------ summary: a group of one has no spread
def test_a_group_of_one_point_has_no_spread(tmp_path):
    points = build_points(SweepSpec("collide", grid={"model.k_r": [40, 50, 60]}))
    rows = {points[0].id: {"C": 0.2, "Y1": 1.5}, points[1].id: {"C": 0.4, "Y1": 2.0},
            points[2].id: {"C": 0.4, "Y1": 3.0}}  # fmt: skip
    for p in points:  # one group per C (k_r left out of the key so that two points share one)
        p.params.pop("model.k_r")
    stats = table.summary_per_c(points, rows)
    one, two = sorted(stats, key=lambda s: s["n"])
    assert one["n"] == 1 and one["Y1_std"] is None and one["Y1_mean"] == 1.5
    assert two["n"] == 2 and two["Y1_std"] == pytest.approx(0.5**0.5)
    text = table.format_summary(stats)
    (line_one,) = [line for line in text.splitlines() if "C = 0.2" in line]
    assert "+-" not in line_one and "std" not in line_one and "1 point" in line_one
    assert "+- 0.707 (std, 2 points)" in text
    table.write_summary(tmp_path / "summary.csv", stats)
    with open(tmp_path / "summary.csv", newline="") as fh:
        cells = {r["C"]: r["Y1_std"] for r in csv.DictReader(fh)}
    assert cells["0.2"] == "" and float(cells["0.4"]) == pytest.approx(0.5**0.5)


# ------------------------------------------------------------------ a bad $TAIGRAN_WORKER_CACHE
def _unwritable(tmp_path: Path) -> str:
    folder = tmp_path / "readonly"
    folder.mkdir()
    folder.chmod(0o500)
    return str(folder)


@pytest.mark.parametrize("where", ["under a file", "unwritable"])
def test_a_bad_worker_cache_exits_2_before_any_worker_starts(tmp_path, capsys, monkeypatch, where):
    from taigran.sweep import backends

    if where == "under a file":
        (tmp_path / "file").write_text("x")
        value = str(tmp_path / "file" / "cache")
    else:
        if hasattr(os, "geteuid") and os.geteuid() == 0:
            pytest.skip("root writes into a read-only folder")
        value = _unwritable(tmp_path)
    monkeypatch.setenv("TAIGRAN_WORKER_CACHE", value)
    started = []
    monkeypatch.setattr(backends, "dask_client", lambda *a, **k: started.append(a) or pytest.fail("a cluster started"))
    root = tmp_path / "out"
    assert cli.main(["collide", "--grid", "model.k_r=[40,50]", "--workers", "2", "--out", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "TAIGRAN_WORKER_CACHE" in err and value in err
    assert not started and not root.exists()


def test_sweep_help_says_what_it_does(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "one value: an axis of one point" in text and "each key once" in text
    assert "a diverged point too" in text
    assert "Ctrl-C" in text and "130" in text


# ------------------------------------------------------------------ a protocol's own answers
def test_a_new_protocol_tells_the_estimate_and_the_sweep_what_they_ask(monkeypatch):
    """The loader, the estimate and the sweep ask the protocol's section (batch_shape, stages, sweep_points,
    batch_config, with_configs) and hold no branch on its kind: a protocol registered here is split, grouped,
    merged and estimated by its own answers."""
    import copy
    from dataclasses import dataclass, field

    from taigran import estimate, protocols
    from taigran.config import ProtocolSection, scene_from_dict
    from taigran.sweep import points as sweep_points
    from taigran.sweep import tasks

    @dataclass
    class Pairs(ProtocolSection):
        kind: str = "pairs_of_configs"
        names: list[str] = field(default_factory=lambda: ["a", "b"])

        def batch_shape(self, scene):
            return len(self.names), 2

        def stages(self, scene):
            return [estimate.Stage("pairs", len(self.names), 2, 1000, None)]

        def sweep_points(self, scene):
            base = scene.to_dict()
            out = []
            for name in self.names:
                d = copy.deepcopy(base)
                d["protocol"]["names"] = [name]
                out.append((d, {"config": name}))
            return out

        @staticmethod
        def batch_config(scene):
            return scene["protocol"]["names"][0] if len(scene["protocol"]["names"]) == 1 else None

        @staticmethod
        def with_configs(scene, configs):
            scene["protocol"]["names"] = configs

    monkeypatch.setitem(
        protocols.PROTOCOLS, "pairs_of_configs", protocols.ProtocolSpec("pairs_of_configs", Pairs, None)
    )
    scene = scene_from_dict({"scene": {"name": "p"}, "protocol": {"kind": "pairs_of_configs"}})
    assert [(s.label, s.systems) for s in estimate.stages_of(scene)] == [("pairs", 2)]
    split = sweep_points.split_points(scene, {"model.k_r": 40.0})
    assert [p.params for p in split] == [{"model.k_r": 40.0, "config": "a"}, {"model.k_r": 40.0, "config": "b"}]
    assert [tasks.config_of(p.scene) for p in split] == ["a", "b"]
    assert len({tasks.shape_key(p.scene) for p in split}) == 1  # one batch for both
    merged = tasks.merged_scene(split[0], ["a", "b"], None)
    assert merged.protocol.names == ["a", "b"] and merged.protocol.batch_shape(merged) == (2, 2)


def test_a_merged_reproduce_batch_splits_into_each_configurations_rows():
    from taigran.protocols.reproduce import ReproduceResult
    from taigran.sweep import tasks

    a, b = "000 10 000 00 000 00", "000 01 000 00 000 00"
    rows = [{"config": c, "Y1": y} for c, y in ((a, 1.0), (b, 2.0), (a, 3.0))]
    notes = [f"{a}: its window crosses a kink", "FIRE stalled twice"]
    part = tasks.split_result(ReproduceResult(rows, "y1_vs_c", [], "fire", 4.33, 2.5, notes=notes), a, {a, b})
    assert [r["Y1"] for r in part.rows] == [1.0, 3.0]
    assert part.notes == [notes[0], "(of the batch of 2 configurations this point ran in) FIRE stalled twice"]
