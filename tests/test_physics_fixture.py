"""The physics kept bit for bit across refactors: four scenes (and the loops their defaults miss)
against the numbers stored in ``tests/fixtures/physics.json`` before the one-engine redesign."""

import importlib.util
import json
from pathlib import Path

import pytest

FIXTURES = Path(__file__).resolve().parent / "fixtures"
_spec = importlib.util.spec_from_file_location("make_physics_fixture", FIXTURES / "make_physics_fixture.py")
maker = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(maker)
STORED = json.loads((FIXTURES / "physics.json").read_text())
# Words that describe a run rather than compute it (the engine's class name, free-text notes).
DESCRIPTIVE = {"engine", "notes"}


def _differences(stored, now, path=""):
    """Every place where ``now`` differs from ``stored`` (exact comparison, floats included)."""
    if isinstance(stored, dict):
        out = []
        for k, v in stored.items():
            if k in DESCRIPTIVE:
                continue
            if k not in now:
                out.append(f"{path}.{k}: missing")
            else:
                out += _differences(v, now[k], f"{path}.{k}")
        return out
    if isinstance(stored, list):
        if not isinstance(now, list) or len(now) != len(stored):
            return [f"{path}: {now!r} != {stored!r}"]
        return [d for k, (a, b) in enumerate(zip(stored, now, strict=True)) for d in _differences(a, b, f"{path}[{k}]")]
    return [] if stored == now else [f"{path}: {now!r} != {stored!r}"]


@pytest.mark.parametrize("name", list(maker.SCENES))
def test_scene_numbers_unchanged(name):
    now = json.loads(json.dumps(maker._clean_numbers(name, maker.SCENES[name])))
    diffs = _differences(STORED[name], now)
    assert not diffs, f"{len(diffs)} numbers changed, first: " + "; ".join(diffs[:5])
