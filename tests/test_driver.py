"""The driver (taigran.run.drive) with FIRE as with MD, plain progress lines off a terminal, frames of a
FIRE settle, and the runner writing each protocol's files through its result, with no branch on the kind."""

from __future__ import annotations

import io
import json
from dataclasses import asdict, dataclass

import numpy as np
import pytest
from PIL import Image

import taigran
from taigran import interrupts, protocols, scene
from taigran.config import ProtocolSection, scene_from_dict
from taigran.engine import Fire
from taigran.errors import InputError
from taigran.model import contact_time
from taigran.observers import Attached, Progress, ProgressBar, ProgressLines
from taigran.observers.frames import FrameWriter, finish_observers, observers_from_args
from taigran.run import drive

STRIP = ['assembly.config="000 10 100 10 000 00"', "protocol.strains=[-4e-4,0.0]", "protocol.settle=fire"]


def _fire(force_tol=1e-7):
    sc = taigran.load_scene("strain", STRIP)
    _, specs = protocols.strain_systems(sc)
    sim = taigran.Simulation(specs, dt=sc.integrator.dt)
    t_c = contact_time(sc.model)
    return sim, Fire(sim, dt_start=t_c / 100, dt_max=t_c / 10, force_tol=force_tol)


# ------------------------------------------------------------------ FIRE under the driver
def test_drive_runs_fire_to_convergence_with_progress_and_observers_see_the_engine():
    sim, fire = _fire()
    seen = []
    out = io.StringIO()
    bar = ProgressBar(stream=out)  # a StringIO is no terminal: plain lines

    def record(engine, p):
        seen.append((engine, p.step, p.unit, p.label, p.steps.copy()))

    finished = drive(fire, 100_000, observers=[Attached(record, 20), Attached(bar, 0)], label="test (FIRE)")
    fire.finish()
    assert finished is True and fire.converged.all()
    assert all(engine is sim for engine, *_ in seen)  # the MD engine, not the minimiser
    assert {unit for _, _, unit, _, _ in seen} == {"iteration"} and {lab for *_, lab, _ in seen} == {"test (FIRE)"}
    assert seen[-1][1] == int(fire.iterations.max()) and np.array_equal(seen[-1][4], fire.iterations)
    assert [s for _, s, *_ in seen[:3]] == [20, 40, 60]  # the observer's interval bounds the chunk
    text = out.getvalue()
    lines = text.splitlines()
    # A short run: the stage starting (before its first chunk), its stepping under way, the end.
    assert "\r" not in text and len(lines) == 3
    assert lines[0] == "test (FIRE): compiling kernels (2 systems)..."
    assert lines[1].startswith("test (FIRE): 0/2 systems done, iteration 1, ")  # the short first chunk
    assert lines[2].startswith("test (FIRE): 2/2 systems done, iteration ")
    # After finish() the engine steps on from the minimised positions.
    assert int(sim.steps.max()) == 0
    drive(sim, 10, chunk=10)
    assert int(sim.steps.max()) == 10


def test_fire_through_the_driver_matches_fire_run_bit_for_bit():
    sim_a, fire_a = _fire()
    fire_a.run(max_iter=100_000, force_tol=1e-7, chunk=20000)
    sim_b, fire_b = _fire()
    drive(fire_b, 100_000, observers=[Attached(lambda s, p: None, 7)])  # chunks of 7 iterations
    fire_b.finish()
    assert np.array_equal(fire_a.iterations, fire_b.iterations)
    assert np.array_equal(sim_a.positions(), sim_b.positions())


def test_an_observer_stops_a_fire_run():
    _, fire = _fire()
    calls = []

    def stop_second(engine, p):
        calls.append(p.step)
        return len(calls) == 2

    assert drive(fire, 100_000, observers=[Attached(stop_second, 25)]) is False
    assert calls == [25, 50] and int(fire.iterations.max()) == 50 and fire.running.any()


def test_an_interrupted_fire_leaves_a_checkpoint_that_continues_bit_for_bit(monkeypatch):
    sim_a, fire_a = _fire()
    drive(fire_a, 100_000)
    fire_a.finish()
    sim_b, fire_b = _fire()
    calls = []
    monkeypatch.setattr(interrupts, "requested", lambda: len(calls) > 0)
    with pytest.raises(interrupts.RunInterrupted) as exc:  # the stop comes after the chunk in flight
        drive(fire_b, 100_000, observers=[Attached(lambda s, p: calls.append(p.step), 30)])
    assert calls == [30] and int(fire_b.iterations.max()) == 60
    state = exc.value.state["sim"]
    assert {"r", "steps", "fire_v", "fire_fdt", "fire_alpha", "fire_n_pos", "fire_iters", "fire_done"} <= set(state)
    monkeypatch.setattr(interrupts, "requested", lambda: False)
    sim_c, fire_c = _fire()
    fire_c.restore(state)
    assert np.array_equal(fire_c.iterations, fire_b.iterations)
    drive(fire_c, 100_000)
    fire_c.finish()
    assert np.array_equal(fire_a.iterations, fire_c.iterations)
    assert np.array_equal(sim_a.positions(), sim_c.positions())
    assert np.array_equal(sim_a.derivatives(), sim_c.derivatives())


def test_a_signal_during_set_up_stops_before_the_first_chunk(monkeypatch):
    sim, fire = _fire()
    monkeypatch.setattr(interrupts, "requested", lambda: True)
    with pytest.raises(interrupts.RunInterrupted) as exc:
        drive(fire, 100_000)
    assert int(fire.iterations.max()) == 0 and exc.value.state["sim"]["fire_iters"].tolist() == [0, 0]


# ------------------------------------------------------------------ progress off a terminal
class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _progress(step, done=0, total=4, elapsed=0.0):
    return Progress(step=step, max_steps=1000, done=done, total=total, elapsed=elapsed, label="run")


def test_plain_progress_is_a_first_line_then_one_every_five_seconds_and_a_final_one():
    out, clock = io.StringIO(), _Clock()
    bar = ProgressBar(stream=out, clock=clock)
    assert bar.plain  # not a terminal
    for k in range(1, 13):  # a call every second for 12 s
        clock.t = float(k)
        bar(None, _progress(10 * k, elapsed=float(k)))
    clock.t = 12.5
    bar(None, _progress(125, done=4, elapsed=12.5))
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert [line.split("step ")[1].split(",")[0] for line in lines] == ["10", "60", "110", "125"]
    assert lines[-1] == "run: 4/4 systems done, step 125, 12.5 s"


def test_plain_progress_starts_afresh_with_each_run():
    out, clock = io.StringIO(), _Clock()
    bar = ProgressLines(stream=out, clock=clock)
    for t, step, done in ((100.0, 10, 0), (101.0, 20, 0), (102.0, 30, 4), (103.0, 5, 0), (104.0, 6, 0)):
        clock.t = t
        if step == 5:  # the runner says when a run ends (a stage's end within a run, such as a pull round, is not)
            bar.run_ended()
        bar(None, _progress(step, done=done, elapsed=t - 100.0))
    # The first run: its first call and its end; the second run (same process): its first call.
    assert [line.split("step ")[1].split(",")[0] for line in out.getvalue().splitlines()] == ["10", "30", "5"]


def test_a_terminal_gets_the_bar():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    bar = ProgressBar(stream=out)
    assert not bar.plain
    bar(None, _progress(500, done=4, elapsed=1.0))
    assert out.getvalue().startswith("\rrun [") and out.getvalue().endswith("\n")


def test_the_cli_under_a_pipe_prints_plain_progress_lines(tmp_path, capsys):
    assert scene.main(["strain", "--out", str(tmp_path / "out"), "--set", "protocol.settle=fire"]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err and "strain (FIRE): 4/4 systems done, iteration " in err


# ------------------------------------------------------------------ frames of a FIRE settle
def test_table1_with_frames_writes_pngs_of_the_fire_settle(tmp_path):
    frames = tmp_path / "frames"
    argv = ["table1", "--frames", str(frames), "--frame-every", "50", "--size", "240x160"]
    args = scene.build_parser().parse_args(argv)
    obs = observers_from_args(args)
    labels = []
    watch = Attached(lambda engine, p: labels.append(p.label), 0)
    overrides = ['protocol.modes=["settled"]', 'protocol.configs=["000 10 100 10 000 00"]']
    try:
        record = taigran.run_scene("table1", overrides, out=tmp_path / "out", observers=obs + [watch])
    finally:
        finish_observers(obs)
    assert set(labels) == {"table1 settled mode, FIRE (1 of 1, 1 variants)"}  # the stage, in words
    written = sorted(frames.glob("frame_*.png"))
    assert len(written) >= 3  # a FIRE settle of a few hundred iterations, a frame every 50
    imgs = [np.asarray(Image.open(p).convert("RGB")) for p in written]
    assert imgs[0].shape == (160, 240, 3) and np.any(imgs[0] != imgs[-1])  # the grains moved
    assert record.result.rows[0]["settled"] is True


def test_a_frame_writer_skips_calls_where_its_system_did_not_move(tmp_path):
    sim, fire = _fire()
    writer = FrameWriter(tmp_path, size=(160, 100), system=0)
    drive(fire, 100_000, observers=[Attached(writer, 10)])
    writer.finish()
    fire.finish()
    # One frame per call while system 0 still iterated; none after it converged.
    assert len(writer.paths) == -(-int(fire.iterations[0]) // 10)


# ------------------------------------------------------------------ the runner and the registry
@dataclass
class FakeSection(ProtocolSection):
    kind: str = "fake"
    words: str = "hello"

    def validate(self, src):
        if not self.words:
            raise InputError("protocol.words", self.words, "a non-empty string", src)


@dataclass
class FakeResult:
    words: str
    wall_s: float = 0.0

    def to_dict(self):
        return asdict(self)

    def summary(self):
        return self.words

    def write(self, out_dir, scene):
        (out_dir / "fake.txt").write_text(f"{self.words} from {scene.scene.name}\n")


def _run_fake(sc, observers=None, resume=None):
    return FakeResult(sc.protocol.words * 2)


def test_the_runner_writes_what_a_registered_protocol_writes(tmp_path, monkeypatch):
    monkeypatch.setitem(protocols.PROTOCOLS, "fake", protocols.ProtocolSpec("fake", FakeSection, _run_fake))
    sc = scene_from_dict({"scene": {"name": "f"}, "protocol": {"kind": "fake", "words": "hi"}})
    record = taigran.run_scene(sc, out=tmp_path)
    assert (tmp_path / "fake.txt").read_text() == "hihi from f\n"
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["words"] == "hihi" and data["scene"]["protocol"] == {"kind": "fake", "words": "hi"}
    assert record.result.summary() == "hihi"
    with pytest.raises(InputError) as err:
        scene_from_dict({"protocol": {"kind": "fake", "word": "x"}})
    assert err.value.field == "protocol.word" and "words" in str(err.value)
    with pytest.raises(InputError) as err:
        scene_from_dict({"protocol": {"kind": "fake", "words": ""}})
    assert err.value.field == "protocol.words"


def test_every_registered_protocol_has_its_section_run_and_writer():
    assert set(protocols.PROTOCOLS) == {"collide", "strain", "reproduce", "pull", "cycle", "relax", "pack", "confined"}
    for kind, spec in protocols.PROTOCOLS.items():
        assert spec.kind == kind and spec.section().kind == kind and callable(spec.run)
    results = (protocols.CollideResult, protocols.StrainResult, protocols.ReproduceResult, protocols.PullResult,
               protocols.CycleResult, protocols.RelaxResult, protocols.PackResult)  # fmt: skip
    for cls in results:
        assert callable(cls.write)
    with pytest.raises(InputError) as err:
        scene_from_dict({"protocol": {"kind": "nope"}})
    assert "collide, strain, reproduce, pull, cycle, relax" in str(err.value)


def test_plain_observers_always_get_an_engine_and_the_bar_hears_of_each_stage(tmp_path):
    """Only an observer with announce() is told of a stage before its engine exists."""
    seen, stages = [], io.StringIO()

    def plain(sim, p):
        seen.append((sim is not None, p.phase))

    bar = ProgressLines(stages)
    taigran.run_scene("collide", {"protocol.phases": 2}, observers=[Attached(plain, 0), Attached(bar, 0)],
                      write=False)  # fmt: skip
    assert seen and all(has_engine for has_engine, _ in seen)
    assert seen[0][1] == "compiling"  # the call before the first chunk, with the engine built
    assert stages.getvalue().startswith("collide: compiling kernels (2 systems)...")
