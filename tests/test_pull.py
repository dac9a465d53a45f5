"""The pull protocol against hand results: a 3-grain chain's peak, a pair's force law, the increment's effect."""

from __future__ import annotations

import dataclasses
import json
import re
import time
from types import SimpleNamespace

import numpy as np
import pytest
from small_systems import strip

import taigran
from taigran.config import load_scene
from taigran.engine import HOLD_X, LEFT_END, NOT_END, RIGHT_END, SystemSpec
from taigran.model import A, E, Model
from taigran.protocols import PROTOCOLS
from taigran.protocols.pull import contact_graph_connects, pull_systems, summarise
from taigran.protocols.settle import make_engine

D = 1.0
K_R = 50.0


def _scene(model: Model | None = None, **proto):
    scene = load_scene("pull", ['assembly.configs=["000 00 000 00 000 00"]'])
    scene = dataclasses.replace(scene, protocol=dataclasses.replace(scene.protocol, **proto))
    return scene if model is None else dataclasses.replace(scene, model=model)


def _row(x, types, model):
    n = len(x)
    pos = np.column_stack([np.asarray(x, float), np.zeros(n)])
    end = np.full(n, NOT_END)
    end[0], end[-1] = LEFT_END, RIGHT_END
    hold = np.where(end != NOT_END, HOLD_X, 0)
    return SystemSpec(pos, np.asarray(types, np.int32), model, hold=hold, end=end, label={"config": "row", "C": 0.0})


def test_pair_force_follows_the_pair_law():
    """Two held grains: the tension at each sampled separation is k b b / r^2 - k_r (D - r) inside contact."""
    model = Model(k_r=K_R)
    scene = _scene(model, increment=5e-3, peak_tol=1e-4, max_strain=0.05, after_separation=100)  # 3 points in, 8 past
    (curve,), (L_start,), _ = pull_systems(scene, [_row([0.0, 0.99], [A, A], model)])
    r = np.array(curve.L)
    assert L_start == pytest.approx(0.99)
    assert r.max() == pytest.approx(0.99 * 1.05) and (r > D).sum() >= 5 and (r < D).sum() >= 3
    law = model.k1 / r**2 - K_R * np.clip(D - r, 0, None)
    np.testing.assert_allclose(curve.F, law, rtol=1e-9, atol=1e-12)
    assert curve.connected == list(r < D)
    s = summarise(curve, L_start, 1.0, 1.0, 3, None)
    assert s["F_max"] == pytest.approx(model.k1 / D**2, rel=K_R * 1e-4 / model.k1)  # the peak at contact opening
    assert "never reaches zero" in s["failure"]


def test_pair_with_a_cutoff_falls_to_zero():
    model = Model(k_r=K_R, cutoff=1.2)
    scene = _scene(model, increment=0.02, peak_tol=1e-3, max_strain=0.4, after_separation=100)
    (curve,), (L_start,), _ = pull_systems(scene, [_row([0.0, 0.99], [A, A], model)])
    s = summarise(curve, L_start, 1.0, 1.0, 3, 1.2)
    assert curve.F[-1] == 0.0 and curve.L[-1] >= 1.2  # it stopped where F fell to zero, before max_strain
    assert s["zero_strain"] is not None and "F fell to zero" in s["failure"]


def test_chain_peak_is_its_weakest_pair_at_opening():
    """A A E with b_A = 2: k b b is 4 k1 for A-A, 2 k1 for A-E (weakest). At the peak the A-E pair is at r = D;
    the A-A pair carries the same nearest-neighbour tension, 2 k1 / D^2 = 4 k1 / r^2 - k_r (D - r), and the
    long-range pair (0, 2) adds 2 k1 / (D + r)^2 to the tension."""
    model = Model(k_r=K_R, b=(2, 1, 1))
    k1 = model.k1
    r = D
    for _ in range(50):  # Newton on 4 k1 / r^2 - k_r (D - r) - 2 k1 / D^2 = 0
        g = 4 * k1 / r**2 - K_R * (D - r) - 2 * k1 / D**2
        r -= g / (-8 * k1 / r**3 + K_R)
    hand = 2 * k1 / D**2 + 2 * k1 / (D + r) ** 2
    scene = _scene(model, increment=1e-3, peak_tol=1e-8, max_strain=0.02, after_separation=2)
    (curve,), (L_start,), _ = pull_systems(scene, [_row([0.0, 0.99, 1.98], [A, A, E], model)])
    s = summarise(curve, L_start, 1.0, 1.0, 3, None)
    # The peak point lies at most peak_tol (in strain) before the opening, on a branch of slope ~k_r / 2.
    assert s["F_max"] == pytest.approx(hand, abs=K_R * L_start * 1e-8)
    assert s["separation_strain"] is not None and s["separation_strain"] - s["strain_at_F_max"] <= 1e-8 * 1.01
    x = np.array([0.0, r, r + D])
    assert s["L_at_F_max"] == pytest.approx(x[-1], abs=1e-7 * L_start)  # the flat falling branch: within a few peak_tol


def test_contact_graph_split():
    x = np.array([[0.0, 0], [0.99, 0], [2.1, 0]])
    d = np.ones(3)
    left, right = np.array([1, 0, 0], bool), np.array([0, 0, 1], bool)
    assert not contact_graph_connects(x, d, left, right)
    x[2, 0] = 1.98
    assert contact_graph_connects(x, d, left, right)


def test_halving_the_increment_keeps_the_peak():
    """The 15-grain strip: increment and increment / 2 give F_max within what peak_tol allows."""
    out = []
    for inc in (1e-4, 5e-5):
        scene = _scene(increment=inc, max_strain=2e-3, after_separation=1)
        out.append(PROTOCOLS["pull"].run(scene).systems[0])
    a, b = out
    tol = 1e-5
    assert abs(a["strain_at_F_max"] - b["strain_at_F_max"]) <= tol
    slope = a["Y1"] * 1.0 / 4.33  # dF/dL ~ Y1 A0 / L0 (A0 = 1 per D^2 would do; a generous bound)
    assert abs(a["F_max"] - b["F_max"]) <= max(slope, 30.0) * a["L_start"] * tol
    assert a["separation_strain"] is not None and a["work_to_peak"] > 0


def test_pull_scene_writes_its_files(tmp_path):
    scene = _scene(max_strain=1e-3, after_separation=1, origin="lattice")
    res = PROTOCOLS["pull"].run(scene)
    res.write(tmp_path, scene)
    assert (tmp_path / "pull.csv").read_text().startswith("system,config,strain,L,F,contacts")
    assert (tmp_path / "pull.png").exists()
    d = res.to_dict()
    assert {"F_max", "strain_at_F_max", "separation_strain", "work_to_peak", "Y1", "failure"} <= set(d["systems"][0])
    assert "config" in res.summary()


# A strip that peaks and separates within ~15 rounds, then runs on: about 320 FIRE rounds of ~10 ms (a few
# seconds), so a signal 0.25 s after the first round lands some rounds in, well before the end, when loaded too.
RESUME_ARGS = [
    "pull", "--set", 'assembly.configs=["000 00 000 00 000 00"]', "protocol.after_separation=300", "output.plot=false",
]  # fmt: skip
FIRST_ROUND_DONE = re.compile(r"pull \(round 1, FIRE\): 1/1 systems done")


def test_pull_interrupted_mid_run_resumes_to_the_uninterrupted_bits(tmp_path):
    """SIGINT once the CLI is some rounds into the pull (the peak's refinement, with its kept state
    before the last): exit 130 with a checkpoint; --resume ends with every number of an uninterrupted
    run (per system: F_max, its strain, the separation, the work, the whole curve; the rounds too)."""
    from test_interrupts import _cli, _physics, signal_when

    def far(line: str) -> bool:
        # A pipe shows a round's progress only for the first round and every 5 s: the first round's end,
        # then some rounds more (about 100 a second here).
        if FIRST_ROUND_DONE.search(line):
            time.sleep(0.25)
            return True
        return False

    # The uninterrupted run in this process (a child's start and compiles saved: the strip's kernels are
    # compiled here already); its results.json is the CLI's. The signal and the resume need real CLIs.
    taigran.run_scene(RESUME_ARGS[0], RESUME_ARGS[2:], out=tmp_path / "whole")
    cut = tmp_path / "cut"
    rc, _, text = signal_when(RESUME_ARGS, cut, far, what="the pull's first round done")
    assert rc == 130, f"exit {rc}: {text}"
    assert (cut / "checkpoint.npz").is_file() and "--resume" in text
    partial = json.loads((cut / "results.json").read_text())
    assert partial["complete"] is False and 1 < partial["systems"][0]["points"]
    resumed = _cli("--quiet", "--resume", str(cut))
    assert resumed.returncode == 0, resumed.stderr
    assert not (cut / "checkpoint.npz").exists()
    a, b = _physics(cut), _physics(tmp_path / "whole")
    assert a["complete"] and b["systems"][0]["separation_strain"] is not None
    assert a["systems"] == b["systems"] and a["curves"] == b["curves"]
    assert a == b


def test_a_pull_of_fire_rounds_never_starts_the_integrator(monkeypatch):
    """Gear's start (~130 force evaluations) is for MD steps: a FIRE round moves only positions and ends in a
    reset, so the pull's rounds (and the rest state's FIRE before them) start nothing; an MD step after a
    reset starts it once, to the bits of a start made at once."""
    from taigran.engine.base import Engine

    starts = []
    start = Engine._initialize
    monkeypatch.setattr(Engine, "_initialize", lambda self: (starts.append(1), start(self))[1])
    scene = _scene(max_strain=1e-3, after_separation=1, origin="lattice")
    res = PROTOCOLS["pull"].run(scene)
    assert res.to_dict()["systems"][0]["points"] > 1 and starts == []
    monkeypatch.setattr(Engine, "_initialize", start)

    def stepped(start_at_once: bool) -> np.ndarray:
        sim = make_engine(scene, [strip(1e-3)], scene.integrator.dt)  # the pull's engine: no new kernels
        sim.reset_motion()
        if start_at_once:
            sim.derivatives()
        sim.advance(200)
        return sim.derivatives()

    np.testing.assert_array_equal(stepped(False), stepped(True))


def _sy(strain, F, contacts, rest=None):
    from taigran.protocols.pull import PullCurve, _flags

    n = len(F)
    c = PullCurve(strain, [4.33 * (1 + s) for s in strain], F, contacts, [True] * n, [True] * n)
    sy = {"config": "cfg", **summarise(c, 4.33, 4.33, 2.5, 2, None)}
    spec = SimpleNamespace(label={} if rest is None else {"rest": rest})
    return sy, _flags(spec, sy)


def test_flags_mark_a_folded_rest_state_a_late_peak_and_a_start_past_its_peak():
    """The default scene's suspects: 000 10 111 11 111 00 rests folded (L*/L0 - 1 = -0.19, end columns
    0.35 and 0.17 D spread in x); 000 10 101 11 100 00 opens a contact at 5e-4 and peaks at 0.017."""
    sy, notes = _sy([0, 1e-4, 2e-4], [0.0, 1.0, 2.0], [29, 29, 28], {"L_rel": -6e-4, "end_x_spread": [1e-3, 0]})
    assert sy["flags"] == [] and not notes and sy["rest_state"].startswith("intact")
    assert sy["first_opening_strain"] == 2e-4 and sy["openings_to_peak"] == 1
    sy, notes = _sy([0, 1e-4, 2e-4], [0.0, 1.0, 2.0], [29, 29, 29], {"L_rel": -0.19, "end_x_spread": [0.35, 0.17]})
    assert sy["flags"] == ["folded_rest_state"] and sy["rest_state"].startswith("folded (L*/L0 - 1 = -0.19")
    assert "rearranged strip" in notes[0] and sy["first_opening_strain"] is None
    sy, notes = _sy([0, 5e-4, 1e-2, 1.7e-2, 2e-2], [0.0, 5.0, 5.1, 5.4, 5.3], [28, 27, 26, 26, 25])
    assert sy["flags"] == ["late_peak"] and "rest_state" not in sy and sy["openings_to_peak"] == 2
    assert "contacts began to open at strain 0.0005" in notes[0]
    sy, notes = _sy([0, 1e-4], [3.0, 2.0], [25, 25])
    assert sy["flags"] == ["peak_at_start"] and "past its peak" in notes[0]
