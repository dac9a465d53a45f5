"""Output folders (issue 18): refused before any work when unwritable, locked while a run writes them,
cleaned by --force from the previous run's manifest, checked on --resume, readable by others, and
never losing the results when the last write fails."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import taigran
from taigran import interrupts, io, protocols, runner, scene
from taigran.config import ProtocolSection, load_scene, scene_from_dict
from taigran.errors import InputError

REPO = Path(__file__).resolve().parent.parent
COLLIDE = ("collide", "--quiet", "--set", "protocol.phases=1")


def _cli(*args, timeout=300):
    env = dict(os.environ, TAIGRAN_CACHE_DIR=str(REPO / ".ticache"), TI_SKIP_VERSION_CHECK="ON")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "taigran.scene", *args], capture_output=True, text=True, env=env, timeout=timeout
    )


# ------------------------------------------------------------------ a protocol that costs nothing
@dataclass
class FakeSection(ProtocolSection):
    kind: str = "fake"
    files: str = ""  # the names of the files its result writes beside results.json, comma-separated
    fail: str = ""  # "input": an InputError from inside the run; "interrupt": interrupted with a checkpoint


@dataclass
class FakeResult:
    files: list

    def to_dict(self):
        return asdict(self)

    def summary(self):
        return "fake"

    def write(self, out_dir, sc):
        for name in self.files:
            io.write_csv(out_dir / name, {"x": [1.0, 2.0]})


def _run_fake(sc, observers=None, resume=None):
    if sc.protocol.fail == "input":
        raise InputError("protocol.fail", "input", "found late, inside the run")
    if sc.protocol.fail == "interrupt" and resume is None:  # resumed, it finishes
        raise interrupts.RunInterrupted({"sim": {"r": np.arange(6.0)}, "meta": {"done": 1}})
    return FakeResult([f for f in sc.protocol.files.split(",") if f])


@pytest.fixture
def fake(monkeypatch, tmp_path):
    monkeypatch.setitem(protocols.PROTOCOLS, "fake", protocols.ProtocolSpec("fake", FakeSection, _run_fake))
    monkeypatch.setenv("TAIGRAN_RESCUE_DIR", str(tmp_path / "rescued"))

    def make(files=(), fail=""):
        return scene_from_dict(
            {"scene": {"name": "f"}, "protocol": {"kind": "fake", "files": ",".join(files), "fail": fail}}
        )

    return make


def _manifest(folder):
    return sorted(e["path"] for e in json.loads((folder / runner.MANIFEST).read_text())["files"])


# ------------------------------------------------------------------ preflight
@pytest.mark.parametrize("out", ["/proc/x", "/proc/self", "/proc/1", "/proc/x/y"])
def test_an_unwritable_out_is_refused_before_the_backend_or_the_protocol(out, monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError("the run started")

    monkeypatch.setattr(runner, "init_backend", no_work)
    section = protocols.PROTOCOLS["collide"].section
    monkeypatch.setitem(protocols.PROTOCOLS, "collide", protocols.ProtocolSpec("collide", section, no_work))
    with pytest.raises(InputError) as err:
        runner.run_scene(load_scene("collide"), out=out)
    assert err.value.field == "--out" and err.value.value == out
    assert "No such file or directory" in str(err.value)  # the OS's reason


def test_the_cli_refuses_an_unwritable_out_with_exit_2_at_once():
    t0 = time.perf_counter()
    p = _cli(*COLLIDE, "--out", "/proc/self")
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("taigran: error: --out = '/proc/self'") and "internal error" not in p.stderr
    assert "Traceback" not in p.stderr and time.perf_counter() - t0 < 60  # no compile, no run


def test_a_folder_made_for_a_run_that_failed_on_input_is_removed(tmp_path, fake):
    with pytest.raises(InputError, match="found late"):
        runner.run_scene(fake(fail="input"), out=tmp_path / "new" / "deeper")
    assert list(tmp_path.iterdir()) == []  # both folders it made; tmp_path (not its own) is kept
    keep = tmp_path / "mine"
    keep.mkdir()
    with pytest.raises(InputError):
        runner.run_scene(fake(fail="input"), out=keep)
    assert keep.is_dir() and list(keep.iterdir()) == []  # existed before: left alone


def test_a_late_input_error_in_a_real_protocol_leaves_no_folder(tmp_path):
    with pytest.raises(InputError, match="model.k1"):  # collide checks k1 inside its run
        taigran.run_scene("collide", {"model.k1": 1.0, "protocol.phases": 1}, out=tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_a_default_folder_is_not_left_behind_either(tmp_path, fake, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError):
        runner.run_scene(fake(fail="input"))
    assert not (tmp_path / "runs").exists()
    record = runner.run_scene(fake())
    assert record.out_dir.parent == Path("runs") and (record.out_dir / "results.json").is_file()


# ------------------------------------------------------------------ the lock
def test_a_second_run_into_a_locked_folder_is_refused_with_the_holders_pid(tmp_path):
    out = tmp_path / "shared"
    held = runner.OutputFolder.acquire(out, "--out", load_scene("collide"))
    try:
        p = _cli(*COLLIDE, "--out", str(out))
        assert p.returncode == 2, p.stderr
        assert f"another taigran run (pid {os.getpid()}) holds it" in p.stderr and str(out) in p.stderr
        with pytest.raises(InputError, match="another taigran run"):
            runner.OutputFolder.acquire(out, "--out", load_scene("collide"), force=True)
        assert not (out / "results.json").exists()
    finally:
        held.release()
    assert not out.exists()  # it made the folder and wrote nothing: released, it is gone
    p = _cli(*COLLIDE, "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert sorted(os.listdir(out)) == [runner.MANIFEST, "results.json", "scene.toml"]  # no lock file left
    for name in os.listdir(out):  # readable by others: what open() gives under umask 022
        assert (out / name).stat().st_mode & 0o777 == 0o644


def test_a_lock_file_left_by_a_killed_run_does_not_block(tmp_path, fake):
    out = tmp_path / "o"
    out.mkdir()
    (out / runner.LOCK).write_text("999999\n")  # its process is gone: the OS dropped its flock
    assert runner.run_scene(fake(), out=out).out_dir == out
    assert not (out / runner.LOCK).exists()


def test_the_lock_is_held_through_resume(tmp_path, fake):
    out = tmp_path / "r"
    with pytest.raises(runner.Interrupted):
        runner.run_scene(fake(fail="interrupt"), out=out)
    held = runner.OutputFolder.acquire(out, "--resume", existing=True)
    try:
        with pytest.raises(InputError, match="another taigran run"):
            runner.run_scene(None, resume=out)
    finally:
        held.release()


# ------------------------------------------------------------------ manifest and --force
def test_force_removes_the_previous_runs_files_and_nothing_else(tmp_path, fake):
    out = tmp_path / "o"
    runner.run_scene(fake(files=["stale.csv", "both.csv"]), out=out)
    assert _manifest(out) == ["both.csv", "results.json", "scene.toml", "stale.csv"]
    entry = json.loads((out / runner.MANIFEST).read_text())["files"][0]
    assert entry["sha256"] == io.sha256_file(out / entry["path"]) and entry["bytes"] > 0
    (out / "notes.txt").write_text("mine\n")
    (out / "sub").mkdir()
    (out / "sub" / "data.csv").write_text("mine too\n")
    with pytest.raises(InputError, match="--force"):
        runner.run_scene(fake(files=["both.csv"]), out=out)
    runner.run_scene(fake(files=["both.csv"]), out=out, force=True)
    assert not (out / "stale.csv").exists()
    assert (out / "notes.txt").read_text() == "mine\n" and (out / "sub" / "data.csv").exists()
    assert _manifest(out) == ["both.csv", "results.json", "scene.toml"]


def test_a_manifest_never_sends_force_outside_the_folder(tmp_path, fake):
    out, outside = tmp_path / "o", tmp_path / "outside.txt"
    outside.write_text("keep\n")
    runner.run_scene(fake(), out=out)
    data = json.loads((out / runner.MANIFEST).read_text())
    data["files"] += [{"path": "../outside.txt"}, {"path": str(outside)}]
    (out / runner.MANIFEST).write_text(json.dumps(data))
    runner.run_scene(fake(), out=out, force=True)
    assert outside.read_text() == "keep\n"


def test_force_on_a_folder_from_before_manifests_replaces_results_and_names_the_rest(tmp_path, fake):
    out = tmp_path / "old"
    out.mkdir()
    (out / "results.json").write_text("{}\n")
    (out / "f_of_l.csv").write_text("old\n")
    with pytest.warns(UserWarning, match=r"no \.taigran-manifest\.json.*f_of_l\.csv"):
        runner.run_scene(fake(), out=out, force=True)
    assert (out / "f_of_l.csv").read_text() == "old\n"  # not known to be ours: kept, and named
    assert json.loads((out / "results.json").read_text())["scene"]["scene"]["name"] == "f"
    assert _manifest(out) == ["results.json", "scene.toml"]


# ------------------------------------------------------------------ file modes
@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_outputs_get_the_mode_open_would_give(tmp_path, fake, umask, mode):
    old = os.umask(umask)
    try:
        with pytest.raises(runner.Interrupted):  # results.json, checkpoint.npz and the manifest
            runner.run_scene(fake(fail="interrupt"), out=tmp_path / "i")
        runner.run_scene(fake(files=["a.csv"]), out=tmp_path / "c")  # io.write_csv
    finally:
        os.umask(old)
    names = ["i/results.json", "i/checkpoint.npz", f"i/{runner.MANIFEST}", "c/a.csv", "c/results.json"]
    assert {n: (tmp_path / n).stat().st_mode & 0o777 for n in names} == dict.fromkeys(names, mode)


# ------------------------------------------------------------------ the fallback folder
def test_a_failing_final_write_puts_the_results_in_the_fallback_folder(tmp_path, fake, monkeypatch, capsys):
    out = tmp_path / "o"
    real = FakeResult.write

    def full_disk(self, out_dir, sc):
        if out_dir == out:
            raise OSError(errno.ENOSPC, "No space left on device", str(out_dir / "a.csv"))
        real(self, out_dir, sc)

    monkeypatch.setattr(FakeResult, "write", full_disk)
    with pytest.raises(runner.OutputError) as err:
        runner.run_scene(fake(files=["a.csv"]), out=out)
    rescued = err.value.rescued
    assert rescued.parent == tmp_path / "rescued" and rescued.name.startswith("f-")
    assert sorted(os.listdir(rescued)) == [runner.MANIFEST, "a.csv", "results.json", "scene.toml"]
    assert isinstance(err.value, InputError)  # exit 2 from the CLI, not "internal error"
    assert str(rescued) in str(err.value) and "No space left on device" in str(err.value)
    assert str(rescued) in capsys.readouterr().err
    assert err.value.record.out_dir == rescued
    assert _manifest(out) == ["results.json", "scene.toml"]  # what did get written there is listed, for --force


def test_the_cli_names_the_fallback_folder_and_exits_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("TAIGRAN_RESCUE_DIR", str(tmp_path / "rescued"))
    out = tmp_path / "o"
    real, broken = io.write_json, {out}

    def fail(path, data):
        if broken & set(Path(path).parents):
            raise OSError(errno.EIO, "Input/output error", str(path))
        real(path, data)

    monkeypatch.setattr(io, "write_json", fail)
    assert scene.main([*COLLIDE, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    (rescued,) = (tmp_path / "rescued").iterdir()
    assert f"the results of this run are in {rescued}/" in err and "internal error" not in err
    assert json.loads((rescued / "results.json").read_text())["phases"] == 1

    broken |= {rescued.parent, tmp_path / "o2"}  # and when the fallback cannot be written either: said, still exit 2
    monkeypatch.setattr(runner, "rescue_dirs", lambda: [rescued.parent])
    assert scene.main([*COLLIDE, "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err
    assert "fallback folders failed too" in err and "internal error" not in err


def test_an_interrupt_whose_checkpoint_cannot_be_written_resumes_from_the_fallback(tmp_path, fake, monkeypatch):
    out = tmp_path / "o"
    real = runner.save_checkpoint

    def fail_there(out_dir, state, sc=None):
        if out_dir == out:
            raise OSError(errno.EROFS, "Read-only file system", str(out_dir))
        real(out_dir, state, sc)

    monkeypatch.setattr(runner, "save_checkpoint", fail_there)
    with pytest.raises(runner.Interrupted) as exc:
        runner.run_scene(fake(fail="interrupt"), out=out)
    rescued = exc.value.out_dir
    assert rescued.parent == tmp_path / "rescued" and (rescued / "checkpoint.npz").is_file()
    sc, ckpt = runner.load_checkpoint(rescued)
    assert sc.protocol.fail == "interrupt" and ckpt["meta"] == {"done": 1}
    assert np.array_equal(ckpt["sim"]["r"], np.arange(6.0))


# ------------------------------------------------------------------ checkpoints on --resume
@pytest.fixture
def interrupted(tmp_path, fake):
    out = tmp_path / "ck"
    with pytest.raises(runner.Interrupted):
        runner.run_scene(fake(fail="interrupt"), out=out)
    return out


def test_a_checkpoint_carries_its_scene_and_the_scene_hash(interrupted):
    with np.load(interrupted / "checkpoint.npz") as z:
        stored = str(z["scene"])
        assert str(z["scene_sha256"]) == io.sha256_text(stored)
    sc, ckpt = runner.load_checkpoint(interrupted)
    assert json.loads(stored) == json.loads(io.canonical_json(sc.to_dict()))
    assert runner.scene_hash(sc) == json.loads((interrupted / runner.MANIFEST).read_text())["scene_sha256"]
    assert _manifest(interrupted) == ["checkpoint.npz", "results.json", "scene.toml"]


def test_a_truncated_checkpoint_is_refused_naming_it(interrupted):
    ck = interrupted / "checkpoint.npz"
    (interrupted / runner.MANIFEST).unlink()  # no hash to compare with: the zip itself must tell
    ck.write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
    with pytest.raises(InputError) as err:
        runner.run_scene(None, resume=interrupted)
    assert err.value.value == str(ck) and "truncated or damaged" in str(err.value)


@pytest.mark.parametrize("manifest", [True, False])
def test_a_bit_flipped_checkpoint_is_refused_naming_it(interrupted, manifest):
    ck = interrupted / "checkpoint.npz"
    if not manifest:
        (interrupted / runner.MANIFEST).unlink()
    data = bytearray(ck.read_bytes())
    at = data.index(np.arange(6.0).tobytes())  # inside the stored array (the zip's CRC covers it)
    data[at + 9] ^= 0x10
    ck.write_bytes(bytes(data))
    with pytest.raises(InputError) as err:
        runner.load_checkpoint(interrupted)
    assert err.value.value == str(ck)
    assert ("sha256 differs" if manifest else "damaged") in str(err.value)


def test_a_truncated_results_json_is_refused_naming_it(interrupted):
    res = interrupted / "results.json"
    res.write_text(res.read_text()[:40])
    with pytest.raises(InputError) as err:
        runner.run_scene(None, resume=interrupted)
    assert err.value.value == str(res) and "damaged" in str(err.value)


def test_a_scene_edited_in_results_json_is_refused_with_the_keys_that_differ(interrupted):
    res = interrupted / "results.json"
    data = json.loads(res.read_text())
    data["scene"]["model"]["k_r"] = 2 * data["scene"]["model"]["k_r"]
    data["scene"]["integrator"]["dt"] = data["scene"]["integrator"]["dt"] / 2
    res.write_text(json.dumps(data))
    with pytest.raises(InputError) as err:
        runner.run_scene(None, resume=interrupted)
    assert "they differ at integrator.dt, model.k_r" in str(err.value)
    assert (interrupted / "checkpoint.npz").exists()  # refused: nothing touched


def test_a_real_interrupted_strain_run_resumes_through_the_checks(tmp_path, monkeypatch):
    overrides = ["protocol.settle=paper", "protocol.t_paper=40", "protocol.chunk_steps=200",
                 "protocol.strains=[0,1e-4]", 'assembly.configs=["000 10 100 10 000 00"]']  # fmt: skip
    out = tmp_path / "s"
    monkeypatch.setattr(interrupts, "requested", lambda: True)
    with pytest.raises(runner.Interrupted):
        taigran.run_scene("strain", overrides, out=out)
    assert "checkpoint.npz" in _manifest(out)
    monkeypatch.undo()
    record = taigran.run_scene(None, resume=out)
    assert record.out_dir == out and not (out / "checkpoint.npz").exists()
    assert _manifest(out) == ["f_of_l.csv", "f_of_l.png", "results.json", "scene.toml"]
    assert json.loads((out / "results.json").read_text())["complete"] is True


# ------------------------------------------------------------------ a stop while the folder is held
# A run in a subprocess, through the CLI: the collide protocol replaced by one that costs nothing, and
# either the backend start or the result's write() slowed down, printing READY just before it waits.
SLOW = r"""
import sys, time
from taigran import interrupts, io, protocols, runner, scene

out, phase = sys.argv[1], sys.argv[2]


def wait_here(where):
    if phase == where:
        print("READY", flush=True)
        time.sleep(1.5)


class Slow:
    def to_dict(self):
        return {"x": 1}

    def summary(self):
        return "slow"

    def write(self, out_dir, sc):
        io.write_csv(out_dir / "a.csv", {"x": [1.0]})
        wait_here("write")
        io.write_csv(out_dir / "b.csv", {"x": [2.0]})


def run(sc, observers=None, resume=None):
    if interrupts.requested():  # what the driver does before its first chunk
        raise interrupts.RunInterrupted({"meta": {"done": 0}})
    return Slow()


def init(sc):
    wait_here("start")
    return "cpu"


runner.init_backend = init
spec = protocols.PROTOCOLS["collide"]
protocols.PROTOCOLS["collide"] = protocols.ProtocolSpec("collide", spec.section, run)
sys.exit(scene.main(["collide", "--quiet", "--set", "protocol.phases=1", "--out", out]))
"""


def _signal_when_ready(out: Path, phase: str, sig) -> tuple[int, str]:
    env = dict(os.environ, TAIGRAN_CACHE_DIR=str(REPO / ".ticache"), TI_SKIP_VERSION_CHECK="ON")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    cmd = [sys.executable, "-c", SLOW, str(out), phase]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        ready = proc.stdout.readline()
        assert ready.strip() == "READY", ready + proc.stderr.read()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_during_the_final_write_lets_it_finish_then_exits_130_saying_the_results_are_whole(tmp_path, sig):
    out = tmp_path / "o"
    rc, err = _signal_when_ready(out, "write", sig)
    assert rc == 130, err  # the stop is honoured once the results are whole, and says so
    assert f"a stop was requested as the run finished; its results were written whole to {out}/" in err
    assert "checkpoint" not in err and "--resume" not in err
    # no lock file left
    assert sorted(os.listdir(out)) == sorted([runner.MANIFEST, "a.csv", "b.csv", "results.json", "scene.toml"])
    assert _manifest(out) == ["a.csv", "b.csv", "results.json", "scene.toml"]
    assert json.loads((out / "results.json").read_text())["x"] == 1


def test_a_sigterm_during_the_backend_start_leaves_a_resumable_folder_not_a_lock_file(tmp_path):
    out = tmp_path / "o"
    rc, err = _signal_when_ready(out, "start", signal.SIGTERM)
    assert rc == 130, err
    assert f"--resume {out}" in err
    assert sorted(os.listdir(out)) == sorted([runner.MANIFEST, "checkpoint.npz", "results.json", "scene.toml"])


def test_a_second_ctrl_c_while_an_interrupted_run_saves_keeps_the_checkpoint(tmp_path, fake, monkeypatch):
    class SecondCtrlC(Exception):
        pass

    def outer(signum, frame):  # what Ctrl-C would do outside the deferral, seen as itself
        raise SecondCtrlC

    out, order = tmp_path / "o", []
    real_save, real_json = runner.save_checkpoint, io.write_json

    def save(out_dir, state, sc=None):
        os.kill(os.getpid(), signal.SIGINT)  # the second Ctrl-C, as the state starts to be saved
        time.sleep(0.01)
        real_save(out_dir, state, sc)
        order.append("checkpoint")

    def write_json(path, data):
        if Path(path).name == "results.json":
            order.append("results")
        real_json(path, data)

    monkeypatch.setattr(runner, "save_checkpoint", save)
    monkeypatch.setattr(io, "write_json", write_json)
    old = signal.signal(signal.SIGINT, outer)
    try:
        with pytest.raises(runner.Interrupted) as exc:
            runner.run_scene(fake(fail="interrupt"), out=out)
        assert signal.getsignal(signal.SIGINT) is outer  # given back after the run
    finally:
        signal.signal(signal.SIGINT, old)
    assert exc.value.out_dir == out
    assert order == ["checkpoint", "results"]  # the checkpoint first: it holds the scene as well
    assert _manifest(out) == ["checkpoint.npz", "results.json", "scene.toml"]
    assert runner.load_checkpoint(out)[1]["meta"] == {"done": 1}


def test_a_folder_holding_only_a_checkpoint_resumes_with_its_scene(interrupted):
    (interrupted / "results.json").unlink()  # a run killed between the checkpoint and the results
    record = runner.run_scene(None, resume=interrupted)
    assert record.scene.protocol.fail == "interrupt" and record.out_dir == interrupted
    assert _manifest(interrupted) == ["results.json", "scene.toml"]


# ------------------------------------------------------------------ what a refusal says is there
def _refusal(out, fake) -> str:
    with pytest.raises(InputError) as err:
        runner.run_scene(fake(), out=out)
    text = str(err.value)
    assert f"already holds {runner.RESULTS}" not in text, text
    return text


def test_a_folder_an_interrupted_run_wrote_is_refused_pointing_at_resume(interrupted, fake):
    text = _refusal(interrupted, fake)
    assert f"checkpoint.npz (continue that run with --resume {interrupted}; --force discards it)" in text
    (interrupted / "results.json").unlink()
    (interrupted / runner.MANIFEST).unlink()
    assert f"--resume {interrupted}" in _refusal(interrupted, fake)  # the checkpoint alone too


def test_a_folder_with_partial_results_and_no_checkpoint_says_so(interrupted, fake):
    (interrupted / "checkpoint.npz").unlink()
    assert "the partial results.json of an interrupted run, with no checkpoint" in _refusal(interrupted, fake)


def test_a_folder_holding_only_a_manifest_says_so(tmp_path, fake):
    out = tmp_path / "o"
    runner.run_scene(fake(files=["a.csv"]), out=out)
    (out / "results.json").unlink()
    assert "holds files an earlier run wrote (a.csv, scene.toml, listed in" in _refusal(out, fake)
    (out / "a.csv").unlink()
    (out / "scene.toml").unlink()
    assert f"holds {runner.MANIFEST} of an earlier run whose files are gone" in _refusal(out, fake)
    runner.run_scene(fake(), out=out, force=True)
    assert _manifest(out) == ["results.json", "scene.toml"]


def test_a_write_that_wrote_nothing_leaves_no_empty_manifest(tmp_path, fake, monkeypatch):
    out, real = tmp_path / "o", io.write_json

    def fail(path, data):
        if Path(path) == out / "results.json":
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, data)

    monkeypatch.setattr(io, "write_json", fail)
    with pytest.raises(runner.OutputError) as err:
        runner.run_scene(fake(), out=out)
    assert (err.value.rescued / "results.json").is_file()
    assert not out.exists()  # made by the run, left empty: removed, no manifest of nothing in it


def test_force_on_a_folder_a_killed_run_left_without_a_manifest_does_not_guess_who_wrote_it(tmp_path, fake):
    out = tmp_path / "k"
    out.mkdir()
    (out / "checkpoint.npz").write_bytes(b"not read")
    (out / "extra.csv").write_text("?\n")
    with pytest.warns(UserWarning) as seen:
        runner.run_scene(fake(), out=out, force=True)
    (text,) = [str(w.message) for w in seen if "extra.csv" in str(w.message)]
    assert "files not listed in any manifest" in text and "older taigran" not in text
    assert not (out / "checkpoint.npz").exists() and (out / "extra.csv").exists()


# ------------------------------------------------------------------ manifests name plain files only
def test_force_removes_only_plain_files_directly_in_the_folder(tmp_path, fake):
    out, outside = tmp_path / "o", tmp_path / "outside.csv"
    outside.write_text("keep\n")
    runner.run_scene(fake(), out=out)
    (out / "sub").mkdir()
    (out / "sub" / "data.csv").write_text("mine\n")
    (out / "link.csv").symlink_to(outside)
    (out / "back\\slash.csv").write_text("mine\n")
    data = json.loads((out / runner.MANIFEST).read_text())
    data["files"] += [{"path": p} for p in ("sub/data.csv", "sub/../sub/data.csv", "link.csv", "back\\slash.csv")]
    (out / runner.MANIFEST).write_text(json.dumps(data))
    runner.run_scene(fake(), out=out, force=True)
    assert (out / "sub" / "data.csv").exists() and (out / "back\\slash.csv").exists()
    assert (out / "link.csv").is_symlink() and outside.read_text() == "keep\n"


# ------------------------------------------------------------------ without the POSIX-only calls
def test_runs_work_without_the_posix_only_os_calls(tmp_path, fake, monkeypatch):
    """Windows has no O_CLOEXEC, pread, pwrite or fchmod (and no fcntl, so no lock)."""
    for name in ("O_CLOEXEC", "pread", "pwrite", "fchmod"):
        monkeypatch.delattr(os, name, raising=False)
    out = tmp_path / "o"
    held = runner.OutputFolder.acquire(out, "--out", fake())
    try:
        assert (out / runner.LOCK).read_text() == f"{os.getpid()}\n"
        with pytest.raises(InputError, match=f"pid {os.getpid()}"):
            runner.OutputFolder.acquire(out, "--out", fake(), force=True)
    finally:
        held.release()
    monkeypatch.setattr(runner, "fcntl", None)
    record = runner.run_scene(fake(files=["a.csv"]), out=out)
    assert sorted(os.listdir(record.out_dir)) == [runner.MANIFEST, "a.csv", "results.json", "scene.toml"]
    assert (out / "a.csv").stat().st_mode & 0o777 == io.file_mode()


# ------------------------------------------------------------------ the fallback folders
def test_the_fallback_folders_come_in_order_and_the_one_used_is_named(tmp_path, fake, monkeypatch, capsys):
    monkeypatch.delenv("TAIGRAN_RESCUE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    first, second = runner.rescue_dirs()
    assert first == tmp_path / "cache" / "taigran" / "rescued" and second.name == "taigran-rescued"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert runner.rescue_dirs()[0] == tmp_path / "home" / ".cache" / "taigran" / "rescued"
    monkeypatch.setenv("TAIGRAN_RESCUE_DIR", str(tmp_path / "mine"))
    assert runner.rescue_dirs()[0] == tmp_path / "mine"

    out, real = tmp_path / "o", io.write_json
    (tmp_path / "file").write_text("")  # a fallback that cannot be made: the next one is used

    def fail(path, data):
        if Path(path).parent == out:
            raise OSError(errno.EIO, "Input/output error", str(path))
        real(path, data)

    monkeypatch.setattr(io, "write_json", fail)
    monkeypatch.setattr(runner, "rescue_dirs", lambda: [tmp_path / "file" / "x", tmp_path / "second"])
    with pytest.raises(runner.OutputError) as err:
        runner.run_scene(fake(), out=out)
    (used,) = (tmp_path / "second").iterdir()
    assert err.value.rescued == used and f"{used}/" in str(err.value)
    assert f"the results of this run are in {used}/" in capsys.readouterr().err


# ------------------------------------------------------------------ wall time across a resume
def test_a_resumed_run_records_the_whole_runs_wall_time(tmp_path, fake, monkeypatch):
    ticks = iter([0.0, 5.0, 100.0, 102.0])  # 5 s before the stop, 2 s after the resume
    monkeypatch.setattr(runner, "time", SimpleNamespace(perf_counter=lambda: next(ticks), strftime=time.strftime))
    out = tmp_path / "w"
    with pytest.raises(runner.Interrupted):
        runner.run_scene(fake(fail="interrupt"), out=out)
    with np.load(out / "checkpoint.npz") as z:
        assert float(z["wall_s_before"]) == 5.0
    record = runner.run_scene(None, resume=out)
    assert (record.wall_s, record.wall_s_before) == (7.0, 5.0)
    assert json.loads((out / "results.json").read_text())["wall_s"] == 7.0


def test_a_stop_during_the_final_write_raises_with_the_finished_record_in_process(tmp_path, fake, monkeypatch):
    out, real = tmp_path / "o", FakeResult.write

    def write(self, out_dir, sc):
        real(self, out_dir, sc)
        interrupts._handler(signal.SIGINT, None)  # Ctrl-C, as the deferral's handler sees it

    monkeypatch.setattr(FakeResult, "write", write)
    with pytest.raises(runner.StoppedAfterWriting) as exc:
        runner.run_scene(fake(files=["a.csv"]), out=out)
    assert exc.value.record.out_dir == out and isinstance(exc.value, KeyboardInterrupt)
    assert _manifest(out) == ["a.csv", "results.json", "scene.toml"] and not (out / runner.LOCK).exists()
    assert not interrupts.requested()  # cleared with the deferral
