"""The physics kept across refactors: four scenes (and the loops their defaults miss) against the numbers
stored in ``tests/fixtures/physics*.json``, under the reproducibility contract (docs/reproducibility.md):

- on the machine that stored a file (same CPU model, instruction-set flags and Taichi version): every
  number identical, bit for bit;
- on another CPU: discrete values (step counts, statuses, flags, words) identical, every observable
  within ``CROSS_MACHINE["observable"]`` relative, and the round-off left over by a settle (the residual
  force and kinetic energy at which a system counted as settled) within ``CROSS_MACHINE["leftover"]``.
  LLVM's code for the kernels rounds differently on another instruction set; measured between an
  AVX-512 Xeon and an AVX2 EPYC (2026-12-23): F, Y1 and fits up to 4.2e-12 relative, residual and
  kinetic up to 8.3e-7, every step count and every other scene's number identical.
"""

import functools
import importlib.util
import json
import math
from pathlib import Path

import pytest

from taigran import run

FIXTURES = Path(__file__).resolve().parent / "fixtures"
_spec = importlib.util.spec_from_file_location("make_physics_fixture", FIXTURES / "make_physics_fixture.py")
maker = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(maker)
STORED = {p.name: json.loads(p.read_text()) for p in sorted(FIXTURES.glob("physics*.json"))}
# Words that describe a run rather than compute it (the engine's class name, free-text notes).
DESCRIPTIVE = {"engine", "notes"}
# The relative tolerances across machines (see the module's docstring for what they were measured against).
CROSS_MACHINE = {"observable": 1e-9, "leftover": 1e-4}
LEFTOVERS = {"residual", "kinetic"}


def _close(a: float, b: float, rtol: float) -> bool:
    return a == b or (math.isfinite(a) and math.isfinite(b) and abs(a - b) <= rtol * max(abs(a), abs(b)))


def differences(stored, now, tolerance: dict | None, path: str = "", key: str = "") -> list[str]:
    """Every place where ``now`` differs from ``stored``: exactly (``tolerance`` None) or beyond it."""
    if isinstance(stored, dict):
        out = []
        for k, v in stored.items():
            if k in DESCRIPTIVE:
                continue
            if not isinstance(now, dict) or k not in now:
                out.append(f"{path}.{k}: missing")
            else:
                out += differences(v, now[k], tolerance, f"{path}.{k}", k)
        return out
    if isinstance(stored, list):
        if not isinstance(now, list) or len(now) != len(stored):
            return [f"{path}: {now!r} != {stored!r}"]
        return [d for k, (a, b) in enumerate(zip(stored, now, strict=True))
                for d in differences(a, b, tolerance, f"{path}[{k}]", key)]  # fmt: skip
    floats = isinstance(stored, float) and isinstance(now, float)
    if stored == now or (floats and tolerance and _close(stored, now, tolerance[
            "leftover" if key in LEFTOVERS else "observable"])):  # fmt: skip
        return []
    return [f"{path}: {now!r} != {stored!r}"]


def stored_on_this_machine() -> dict | None:
    """The fixture stored on this machine (its numbers are this machine's bits), or None."""
    here = maker.machine_signature()
    return next((f for f in STORED.values() if f.get("_stored_on", {}).get("signature") == here), None)


@functools.cache
def numbers_now(name: str) -> dict:
    return json.loads(json.dumps(maker._clean_numbers(name, maker.SCENES[name])))


def _cases():
    here = maker.machine_signature()
    for file, stored in STORED.items():
        same = stored.get("_stored_on", {}).get("signature") == here
        for name in maker.SCENES:
            yield pytest.param(file, name, same, id=f"{name}-{'exact' if same else 'cross-cpu'}-{file}")


@pytest.mark.parametrize(("file", "name", "same_machine"), list(_cases()))
def test_scene_numbers_unchanged(file, name, same_machine):
    diffs = differences(STORED[file][name], numbers_now(name), None if same_machine else CROSS_MACHINE)
    how = "bit for bit (stored on this machine)" if same_machine else f"within {CROSS_MACHINE} (another CPU)"
    assert not diffs, f"{len(diffs)} numbers differ from {file} {how}, first: " + "; ".join(diffs[:5])


def test_cross_machine_tolerance_catches_a_change():
    """The tolerated comparison still sees a change of physics: F off by 1e-6, or one step more."""
    stored = STORED["physics.json"]["strain"]
    moved = json.loads(json.dumps(stored))
    moved["F"][2] *= 1 + 1e-6
    moved["settle_steps"][0] += 1
    found = differences(stored, moved, CROSS_MACHINE)
    assert any(d.startswith(".F[2]") for d in found) and any(d.startswith(".settle_steps[0]") for d in found)
    moved = json.loads(json.dumps(stored))
    moved["F"][2] *= 1 + 4e-12  # the measured AVX-512 / AVX2 difference passes
    moved["residual"][1] *= 1 + 1e-6
    assert differences(stored, moved, CROSS_MACHINE) == []


# ------------------------------------------------------------------ chunking never changes the bits
class ShortChunks(run.ChunkSizer):
    """Chunks of 1 to 150 steps in a fixed cycle (within the caller's maximum), whatever the wall clock:
    the few-millisecond chunks a loaded machine would size, at the same cost on any machine (sized by
    the wall time, a loaded machine's chunks fall to a step a launch: minutes for the strain scene)."""

    CYCLE = (1, 7, 3, 13, 2, 29, 5, 64, 11, 150)

    def next(self) -> int:
        self.size = min(self.maximum, self.CYCLE[self.chunks % len(self.CYCLE)])
        return super().next()


def test_tiny_chunks_give_the_stored_bits(monkeypatch):
    """The fixture scenes were stored with one launch per 20,000 steps; chunks of one to a few hundred
    steps (ShortChunks) give every number again, bit for bit: settle checks, FIRE, the grains loop.
    Against this machine's stored fixture, or (a machine without one) the default chunks run here. In this
    file, after the fixture's test: the scenes' engines reuse the States its runs left, and their kernels."""
    names = ("strain", "block", "block_md", "collide_events")
    stored = stored_on_this_machine() or {name: numbers_now(name) for name in names}
    monkeypatch.setattr(run, "ChunkSizer", ShortChunks)
    sizes = []
    monkeypatch.setattr(ShortChunks, "done", lambda self, n, done=ShortChunks.done: sizes.append(n) or done(self, n))
    for name in names:
        sizes.clear()
        now = json.loads(json.dumps(maker._clean_numbers(name, maker.SCENES[name])))
        assert len(sizes) >= 10 and max(sizes) <= max(ShortChunks.CYCLE), f"{name}: chunks {sizes[:20]}"
        diffs = differences(stored[name], now, None)
        assert not diffs, f"{name}: {len(diffs)} numbers changed, first: " + "; ".join(diffs[:5])
