"""The confined experiment (protocols/confined.py): its servo wall against known answers, the free strip as its
limit, the reasons a pressure cannot be held, and the refusals."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import taigran
from taigran.engine import Simulation, SystemSpec
from taigran.engine.systems import SettleCriteria
from taigran.model import A, Model
from taigran.observers import Attached
from taigran.protocols.confined import CRUSHED, Servo

CONTACT = Model(k1=0.0, k2=0.0)


def test_a_servo_wall_presses_a_grain_to_its_force_and_its_overlaps():
    """One grain between a fixed floor and a servo wall: the servo reaches F within its tolerance, the floor bears
    the same force (Newton), and each wall's overlap is F / k_r (the linear law), well inside the time the control
    law gives (the error closes by alpha an interval against one contact's spring: (1 - alpha)^n)."""
    F, dt, every, gain, tol = 0.05, 1e-2, 25, 0.5, 1e-6
    spec = SystemSpec(np.array([[0.0, 0.0]]), np.array([A]), CONTACT, walls={"bottom": -0.5, "top": 0.5})
    sim = Simulation([spec], dt=dt, energy_guard=None)
    servo = Servo(np.array([F]), gain, every, CONTACT.k_r, dt, tol, 0.5)
    settle = SettleCriteria(1e-9, 1e-16, every, energy_rise=math.inf)
    servo(sim)
    updates = 0
    while (sim.running.any() or not servo.at_target(sim).all()) and updates < 2000:
        sim.advance(every, settle, raise_on_diverge=False)
        servo(sim)
        updates += 1
    forces, at = sim.wall_forces(), sim.wall_positions()
    assert forces["top"][0] == pytest.approx(F, rel=tol)
    assert forces["bottom"][0] == pytest.approx(F, rel=1e-6)
    gap = at["top"][0] - at["bottom"][0]
    assert gap == pytest.approx(1.0 - 2 * F / CONTACT.k_r, rel=1e-8)
    # one contact in series with another: the wall sees k_r / 2, so the error falls by (1 - alpha / 2) an update
    assert updates < 3 * math.log(tol) / math.log(1 - gain / 2)


def _confined(sets):
    return taigran.run_scene("confined", [*sets, "output.plot=false"], write=False).result


def test_the_confined_strip_tends_to_the_free_strip_as_the_pressure_falls():
    """At a pressure a hundred times below the default's least, Y1 is the strain experiment's on the same lengths
    (the lattice's strains, MD) to 2e-4; every system settled with its wall at its force."""
    strains = "[-7.2e-4, -6.7e-4, -6.2e-4, -5.7e-4]"
    conf = _confined(["protocol.pressures=[1e-5]", f"protocol.strains={strains}"])
    assert all(sy["settled"] and sy["held"] for sy in conf.systems)
    assert all(abs(sy["F_wall"] - sy["F_target"]) <= 1e-3 * sy["F_target"] for sy in conf.systems)
    free = taigran.run_scene("strain", ["protocol.strain_origin=lattice", f"protocol.strains={strains}",
                                        "output.plot=false"], write=False).result  # fmt: skip
    y_free = free.fits[0]["Y1"]
    assert conf.moduli[0]["Y1"] == pytest.approx(y_free, rel=2e-4)


def test_a_pressure_the_grains_cannot_hold_stops_with_the_reason():
    """A pressure far past what the contacts carry: the system stops (diverged on the overlap guard, or the walls
    crushed through) with its reason in the results, long before the step cap."""
    conf = _confined(["protocol.pressures=[200.0]", "protocol.strains=[-7e-4, -6e-4]"])
    cap = int(math.ceil(3000.0 / 1e-2))
    for sy in conf.systems:
        assert not sy["held"]
        assert sy["stopped"] and ("overlap" in sy["stopped"] or sy["stopped"] == CRUSHED)
        assert sy["steps"] < cap // 10
    assert len(conf.notes) == 2


@pytest.mark.parametrize(
    "override, field",
    [
        ("protocol.pressures=[0.0, 1e-3]", "protocol.pressures"),
        ("protocol.pressures=[-1e-3]", "protocol.pressures"),
        ("protocol.strains=[-7e-4]", "protocol.strains"),
        ("protocol.servo_gain=1.5", "protocol.servo_gain"),
        ("model.normal=hertz", "model.normal"),
        ("integrator.events=true", "integrator.events"),
    ],
)
def test_bad_confined_input_gets_one_line_and_exit_2(tmp_path, override, field):
    p = subprocess.run([sys.executable, "-m", "taigran.scene", "confined", "--set", override, "--out", str(tmp_path)],
                       capture_output=True, text=True)  # fmt: skip
    assert p.returncode == 2, p.stderr
    lines = [line for line in p.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in p.stderr


def test_the_confined_scene_writes_its_results(tmp_path):
    record = taigran.run_scene("confined", ["protocol.pressures=[3e-3, 1e-2]", "protocol.strains=[-7e-4, -6e-4]"],
                               out=tmp_path)  # fmt: skip
    data = json.loads((tmp_path / "results.json").read_text())
    assert [m["pressure"] for m in data["moduli"]] == [3e-3, 1e-2]
    assert all(m["Y1"] is not None for m in data["moduli"])
    rows = (tmp_path / "confined.csv").read_text().splitlines()
    assert rows[0].split(",")[:3] == ["pressure", "strain", "L"] and len(rows) == 5
    assert (tmp_path / "confined.png").stat().st_size > 0
    assert record.result.servo["gain"] == 0.5


def test_a_stop_between_servo_updates_resumes_to_the_same_bits(tmp_path, monkeypatch):
    """Ctrl-C comes before a chunk's observers: the servo's update due at that step goes into the checkpoint, so the
    resumed run's walls and numbers are the uninterrupted run's to the bit."""
    from taigran import interrupts, runner

    sets = ["protocol.pressures=[3e-3]", "protocol.strains=[-7e-4, -6e-4]", "output.plot=false",
            "output.checkpoint_every=off"]  # fmt: skip
    taigran.run_scene("confined", sets, out=tmp_path / "whole")
    steps = []
    watch = Attached(lambda s, p: steps.append(p.step), 0)
    monkeypatch.setattr(interrupts, "requested", lambda: any(s >= 2000 for s in steps))
    with pytest.raises(runner.Interrupted):
        taigran.run_scene("confined", sets, out=tmp_path / "cut", observers=[watch])
    assert 2000 <= max(steps) < 10000  # stopped mid-run
    monkeypatch.setattr(interrupts, "requested", lambda: False)
    taigran.run_scene(None, resume=tmp_path / "cut")

    def physics(folder):
        data = json.loads((folder / "results.json").read_text())
        return {k: v for k, v in data.items() if k not in ("wall_s", "versions", "arch", "checkpoints_written")}

    assert physics(tmp_path / "cut") == physics(tmp_path / "whole")


def test_a_second_servo_update_at_the_same_step_changes_nothing_and_a_stop_survives_a_checkpoint():
    """An update taken twice at one step (a Ctrl-C's handler after the observers ran) leaves the first's anchors: the
    servo reads the walls' elastic pushes, not their dashpot's, which depends on the wall's own velocity. A system
    the servo gives up on stays stopped in a checkpoint (its status, not only its cap)."""
    spec = SystemSpec(np.array([[0.0, 0.0]]), np.array([A]), CONTACT, walls={"bottom": -0.5, "top": 0.5})
    sim = Simulation([spec, spec], dt=1e-2, energy_guard=None)
    servo = Servo(np.array([0.05, 0.05]), 0.5, 25, CONTACT.k_r, 1e-2, 1e-6, 0.5)
    servo(sim)
    for _ in range(4):
        sim.advance(25)
        servo(sim)
    assert sim.wall_forces()["top"].min() > 0  # in contact: the dashpot reads the wall's velocity
    once = sim.st.get_walls()
    servo(sim)
    for a, b in zip(sim.st.get_walls(), once, strict=True):
        np.testing.assert_array_equal(a, b)
    sim.stop(np.array([True, False]))
    saved = sim.checkpoint()
    again = Simulation([spec, spec], dt=1e-2, energy_guard=None)
    again.restore(saved)
    assert again.diagnostics().status == ["capped", "running"]
    again.set_step_cap(10**6)  # (what drive does on resume): the stopped system stays stopped
    again.advance(25)
    assert again.steps.tolist() == [100, 125]
