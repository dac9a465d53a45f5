"""``python -m taigran.report`` after a stop: finished runs reused, the interrupted one resumed, and
REPRODUCTION.md written where the options say (the tracked docs/ copy only when asked).

The report's six runs take minutes, so ``taigran.run_scene`` is replaced by ``Runs``, which steps
nothing but leaves each folder as the runner does: results.json from ``RunRecord.to_dict`` beside
the figure for a finished run; for an interrupted one the runner's own ``save_checkpoint`` and a
results.json marked incomplete, and its ``Interrupted``. A resume reads the checkpoint back with the
runner's ``load_checkpoint``, so a report that resumed the wrong scene would fail here.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import taigran
from taigran import io, report, runner
from taigran.protocols.reproduce import ReproduceResult

TINY = ["protocol.t_paper=0.2", "protocol.strains=[-4e-4,0]"]
KEYS = [key for key, _, _ in report.RUNS]


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Every test in its own folder: a report that wrote to its working folder's docs/ (as the old
    default did) must never reach the repository's tracked docs/REPRODUCTION.md."""
    monkeypatch.chdir(tmp_path)


class Runs:
    """taigran.run_scene in the report's place: records each call, writes what the runner writes."""

    def __init__(self, stop_at: str | None = None, diverge: str | None = None):
        self.calls: list[tuple] = []
        self.stop_at, self.diverge = stop_at, diverge

    def __call__(self, scene=None, overrides=None, out=None, observers=None, write=True, force=False, resume=None):
        if resume is not None:
            assert scene is None and not overrides  # run_scene refuses anything beside --resume
            folder = Path(resume)
            scene, checkpoint = runner.load_checkpoint(folder)
            self.calls.append(("resume", folder.name))
            before = checkpoint["wall_s_before"]
        else:
            if not isinstance(scene, taigran.Scene):
                scene = taigran.load_scene(scene, overrides)
            folder = Path(out)
            self.calls.append(("run", folder.name, force))
            before = 0.0
        folder.mkdir(parents=True, exist_ok=True)
        if folder.name == self.stop_at and resume is None:
            runner.save_checkpoint(folder, {"meta": {"stage": "rest"}, "wall_s_before": 1.25}, scene)
            io.write_json(folder / runner.RESULTS, {"complete": False, "scene": scene.to_dict()})
            raise runner.Interrupted(folder)
        rows = [{"config": c, "C": 0.0, "k_ratio": 1000.0, "Y1_contact": 40.0 + k}
                for k, c in enumerate(scene.protocol.configs[:3])]  # fmt: skip
        notes = ["settled: 1 of 3 systems DIVERGED: overlap"] if folder.name == self.diverge else []
        result = ReproduceResult(rows, scene.protocol.figure, [], "fire", 4.33, 2.5, notes=notes)
        record = taigran.RunRecord(scene, result, folder, before + 2.0, "cpu", {}, before)
        io.write_json(folder / runner.RESULTS, record.to_dict())
        (folder / f"{result.figure}.png").write_bytes(b"\x89PNG figure of " + folder.name.encode())
        (folder / runner.CHECKPOINT).unlink(missing_ok=True)  # a finished run drops its checkpoint
        return record


def _report(monkeypatch, runs: Runs, *argv: str) -> int:
    monkeypatch.setattr(report.taigran, "run_scene", runs)
    return report.main([*argv, "--set", *TINY])


def test_a_rerun_reuses_the_finished_runs_and_resumes_the_interrupted_one(tmp_path, monkeypatch, capsys):
    first = Runs(stop_at="sweep_k")
    assert _report(monkeypatch, first, "--runs", "r") == 130
    assert first.calls == [("run", k, True) for k in ("table1", "sweep_c", "sweep_c_k1", "sweep_k")]
    stopped = capsys.readouterr().err
    finished = {k: (tmp_path / "r" / k / runner.RESULTS).read_bytes() for k in ("table1", "sweep_c", "sweep_c_k1")}

    again = Runs()
    assert _report(monkeypatch, again, "--runs", "r") == 0
    # the three finished runs are not run again; sweep_k continues from its checkpoint, not from the start
    assert again.calls == [("resume", "sweep_k"), ("run", "sweep_k_k1", True), ("run", "degeneracy", True)]
    for k, data in finished.items():
        assert (tmp_path / "r" / k / runner.RESULTS).read_bytes() == data, k
    assert "finished runs: table1, sweep_c, sweep_c_k1;" in stopped and "rerun the same command" in stopped
    out, err = capsys.readouterr()
    assert "table1: reusing the finished run" in err and "sweep_k: resuming the interrupted run" in err
    assert "runs: 3 reused, 1 resumed, 2 run" in out
    # the report is built from every run, the reused ones included, with their figures copied
    text = (tmp_path / "r" / "REPRODUCTION.md").read_text()
    assert "table1 2.0 s" in text and "sweep_k 3.2 s" in text  # the resumed run's time counts its first part
    for k in KEYS:
        fig = "y1_mean_vs_ratio" if k.startswith("sweep_k") else "degeneracy" if k == "degeneracy" else "y1_vs_c"
        assert (tmp_path / "r" / "reproduction" / f"{k}_{fig}.png").read_bytes().endswith(k.encode())

    third = Runs()
    assert _report(monkeypatch, third, "--runs", "r") == 0
    assert third.calls == []  # everything finished: nothing is run


def test_a_finished_run_of_another_scene_is_run_again_and_rerun_runs_everything(tmp_path, monkeypatch, capsys):
    runs = str(tmp_path / "r")
    assert _report(monkeypatch, Runs(), "--runs", runs) == 0
    capsys.readouterr()
    changed = Runs()
    monkeypatch.setattr(report.taigran, "run_scene", changed)
    assert report.main(["--runs", runs, "--set", *TINY, "protocol.t_paper=0.3"]) == 0
    assert changed.calls == [("run", k, True) for k in KEYS]
    assert "table1: running again" in capsys.readouterr().err
    everything = Runs()
    assert _report(monkeypatch, everything, "--runs", runs, "--rerun") == 0
    assert everything.calls == [("run", k, True) for k in KEYS]


def test_a_run_of_another_scene_names_what_differs(tmp_path, monkeypatch, capsys):
    runs = str(tmp_path / "r")
    assert _report(monkeypatch, Runs(stop_at="table1"), "--runs", runs) == 130
    capsys.readouterr()
    other = Runs()
    monkeypatch.setattr(report.taigran, "run_scene", other)
    assert report.main(["--runs", runs, "--set", *TINY, "protocol.t_paper=0.3"]) == 0
    assert other.calls[0] == ("run", "table1", True)  # not resumed: its checkpoint is another scene's
    err = capsys.readouterr().err
    assert "table1: running again" in err and "differs at protocol.t_paper" in err


def test_a_diverged_finished_run_stops_the_report_with_exit_3_without_running_it_again(tmp_path, monkeypatch, capsys):
    runs = str(tmp_path / "r")
    assert _report(monkeypatch, Runs(diverge="sweep_c"), "--runs", runs) == 3
    assert "diverged in sweep_c" in capsys.readouterr().err
    again = Runs()
    assert _report(monkeypatch, again, "--runs", runs) == 3
    assert again.calls == []  # table1 reused, sweep_c's divergence read from its results
    assert not (tmp_path / "r" / "REPRODUCTION.md").exists()


def test_a_damaged_checkpoint_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    runs = tmp_path / "r"
    assert _report(monkeypatch, Runs(stop_at="table1"), "--runs", str(runs)) == 130
    (runs / "table1" / runner.CHECKPOINT).write_bytes(b"not a zip")
    capsys.readouterr()
    assert _report(monkeypatch, Runs(), "--runs", str(runs)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--rerun" in err and "checkpoint" in err


def test_the_tracked_docs_report_is_written_only_when_asked(tmp_path, monkeypatch, capsys):
    tracked = tmp_path / "docs" / "REPRODUCTION.md"
    tracked.parent.mkdir()
    tracked.write_text("the tracked report\n")
    assert _report(monkeypatch, Runs()) == 0  # no --out, no --runs
    assert tracked.read_text() == "the tracked report\n"
    assert not (tmp_path / "docs" / "reproduction").exists()
    written = Path("runs/reproduction/REPRODUCTION.md")
    assert written.read_text().startswith("# Reproducing")
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith(f"wrote {written} and 6 figures") and "replacing" not in last

    assert _report(monkeypatch, Runs(), "--out", "docs") == 0  # asked: the six runs are reused
    assert tracked.read_text().startswith("# Reproducing")
    assert "`python -m taigran.report --out docs --set" in tracked.read_text()  # the command that made it
    assert (tmp_path / "docs" / "reproduction" / "table1_y1_vs_c.png").exists()
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith(f"wrote {Path('docs/REPRODUCTION.md')} (replacing the earlier one)")


def test_help_says_where_the_report_writes_and_what_a_rerun_reuses(capsys):
    with pytest.raises(SystemExit) as stop:
        report.main(["--help"])
    assert stop.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "docs/REPRODUCTION.md is written only when asked: --out docs" in text
    assert "default: the --runs folder" in text and "--rerun" in text
    assert "is reused, not run again" in text and "continues from its checkpoint" in text
