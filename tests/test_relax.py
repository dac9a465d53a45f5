"""The relax protocol: a strain stepped and held, F over time, and the time constant of its approach."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest

import taigran
from taigran.config import load_scene, scene_from_dict
from taigran.protocols.relax import relaxation


def _scene(**changes):
    """The shipped relax scene with sections updated (``model={...}``, ``protocol={...}``, ...)."""
    d = copy.deepcopy(load_scene("relax").to_dict())
    for section, fields in changes.items():
        d[section].update(fields)
    d["output"]["plot"] = False
    return scene_from_dict(d)


FRICTIONLESS = {"tangential": "none", "k_t": None, "mu": None}


def test_one_grain_between_clamped_ends_rings_down_at_the_dashpots_rate():
    """The 3-column, 2-row strip: one free grain touching four clamped ones at 30 degrees from x. Moved off centre
    by the right column's step, it rings down at gamma = c / (2 m), c = sum k_v cos^2 30 = 3 k_v. By symmetry the
    tension's first-order terms cancel (a grain moved right pushes both ends right alike): F - F_end goes as the
    displacement squared, at 2 gamma, so tau = m / c = 2 / 3 (k_v = 0.5, m = 1)."""
    hold = {"strain": -1e-3, "move": "end", "ends": "clamp", "t_hold": 12.0, "sample_every": 5}
    scene = _scene(model=FRICTIONLESS, assembly={"columns": 3, "rows": 2, "config": "00 0 00"},
                   integrator={"dt": 1e-3}, protocol=hold)  # fmt: skip
    sy = taigran.run_scene(scene, write=False).result.systems[0]
    assert sy["tau"] == pytest.approx(2 / 3, rel=0.01)
    # F - F_end ~ u^2 swings about a positive mean: it need not cross F_end, the fit takes its envelope
    assert sy["tau_r2"] > 0.99
    assert abs(sy["relaxed"]) > 100 * sy["F_end_spread"]


def test_without_a_dashpot_nothing_relaxes_and_the_fit_says_why():
    scene = _scene(model={**FRICTIONLESS, "k_v": 0.0}, protocol={"t_hold": 60.0})
    sy = taigran.run_scene(scene, write=False).result.systems[0]
    assert sy["tau"] is None and sy["why"]
    assert sy["oscillates"] is True


def test_relaxation_fits_a_monotone_creep_and_refuses_a_flat_or_growing_one():
    t = np.linspace(0.0, 150.0, 1501)  # long enough for F_end (the last 10 %'s mean) to be the limit
    fit = relaxation(t, 1.0 + 0.3 * np.exp(-t / 4.0), 1e-2)
    assert fit["tau"] == pytest.approx(4.0, rel=1e-6) and fit["oscillates"] is False
    ring = relaxation(t, 1.0 + 0.3 * np.exp(-t / 4.0) * np.cos(7.0 * t), 1e-2)
    assert ring["tau"] == pytest.approx(4.0, rel=0.02) and ring["oscillates"] is True
    flat = relaxation(t, 1.0 + 0.3 * np.cos(7.0 * t), 1e-2)
    assert flat["tau"] is None and flat["why"].startswith("no decay")
    assert relaxation(t[:5], np.ones(5), 1e-2)["why"] == "too few finite samples"
    assert relaxation(t, np.ones_like(t), 1e-2)["why"] == "F does not change during the hold"
    # noise below the fit's band changes nothing, and its crossings are no oscillation
    noisy = relaxation(t, 1.0 + 0.3 * np.exp(-t / 4.0) + 1e-11 * np.random.default_rng(0).standard_normal(t.size), 1e-2)
    assert noisy["tau"] == pytest.approx(4.0, rel=1e-4) and noisy["oscillates"] is False


@pytest.mark.parametrize("tau", [20.0, 50.0])
def test_a_decay_the_hold_is_too_short_for_gets_no_time_constant(tau):
    """F_end (the last 10 %'s mean) is not the limit of a creep still under way: no confident wrong tau."""
    t = np.linspace(0.0, 200.0, 2001)
    fit = relaxation(t, 1.0 + 0.3 * np.exp(-t / tau), 1e-2)
    assert fit["tau"] is None and "too short" in fit["why"]


def test_the_time_constant_does_not_depend_on_the_hold_once_the_hold_spans_its_fit():
    taus = [taigran.run_scene(_scene(protocol={"t_hold": h}), write=False).result.systems[0]["tau"]
            for h in (200.0, 300.0)]  # fmt: skip
    assert taus[0] is not None and taus[0] == pytest.approx(taus[1], rel=1e-4)  # (F_end's window moves a little)


def test_the_frictional_strip_writes_its_series_and_its_time_constant(tmp_path):
    scene = _scene(protocol={"t_hold": 60.0})
    record = taigran.run_scene(scene, out=tmp_path)
    data = json.loads((tmp_path / "results.json").read_text())
    sy = data["systems"][0]
    assert sy["F_step"] > 0 and sy["F_end"] > 0 and sy["tau"] is not None and sy["tau"] > 0
    assert len(data["t"]) == len(data["F"][0]) == 60.0 / 5e-3 / 25 + 1
    assert data["t"][0] == 0.0 and data["F"][0][0] == sy["F_step"]
    lines = (tmp_path / "relax.csv").read_text().splitlines()
    assert lines[0].split(",") == ["system", "config", "t", "F"] and len(lines) == len(data["t"]) + 1
    assert record.result.systems[0]["tau"] == sy["tau"]


@pytest.mark.parametrize("override, field", [
    ("protocol.strain=0.0", "protocol.strain"),
    ("protocol.strain=0.7", "protocol.strain"),
    ("protocol.t_hold=-1", "protocol.t_hold"),
    ("protocol.sample_every=100000", "protocol.sample_every"),
    ("protocol.fit_floor=1.5", "protocol.fit_floor"),
    ("protocol.move=sideways", "protocol.move"),
    ("backend.precision=f32", "protocol.force_tol"),
])  # fmt: skip
def test_bad_input_is_one_line_and_exit_2(override, field, tmp_path):
    p = subprocess.run([sys.executable, "-m", "taigran.scene", "relax", "--set", override, "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and field in p.stderr
