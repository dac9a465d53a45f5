"""sweep.csv (one row per point: its parameters and headline numbers) and the summary per C."""

from __future__ import annotations

import math
from pathlib import Path

from .. import io
from .points import Point

# Not headline numbers: timing and bookkeeping (they differ between a batch and a run alone, or
# between runs), long texts and lists (results.json has them).
SKIP = {"wall_s", "steps", "grain_steps_per_s", "bytes_per_grain", "memory_per_grain", "engine", "arch", "complete",
        "rounds", "conventions", "convention", "L0", "A0", "figure", "n_points"}  # fmt: skip
PER_CONFIG = ("rows", "fits", "systems")  # a protocol's per-configuration records (one per split point)


def headline(results: dict) -> dict:
    """The scalars of results.json, those of its one per-configuration record on top."""
    out = {k: v for k, v in results.items() if _scalar(k, v)}
    for name in PER_CONFIG:
        items = results.get(name)
        if isinstance(items, list) and len(items) == 1 and isinstance(items[0], dict):
            out.update({k: v for k, v in items[0].items() if _scalar(k, v)})
    return out


def _scalar(key: str, value) -> bool:
    if key in SKIP:
        return False
    if isinstance(value, str):
        return len(value) <= 80
    return value is None or isinstance(value, (bool, int, float))


def row(point: Point, status: str, results: dict) -> dict:
    """id, status, the point's parameters (as TOML would write lists), then its headline numbers."""
    params = {k: _cell(v) for k, v in point.params.items()}
    numbers = {k: v for k, v in headline(results).items() if k not in params}
    return {"id": point.id, "status": status, **params, **numbers}


def _cell(value):
    return io.canonical_json(value) if isinstance(value, (list, dict)) else value


def write_table(path: Path, points: list[Point], rows: dict[str, dict]) -> None:
    """sweep.csv with the points that have a row, in point order; written whole, atomically."""
    present = [rows[p.id] for p in points if p.id in rows]
    names: dict[str, None] = {}
    for r in present:
        names.update(dict.fromkeys(r))
    io.write_csv(path, {n: [r.get(n) for r in present] for n in names})


def summary_per_c(points: list[Point], rows: dict[str, dict]) -> list[dict]:
    """Y1 per concentration C (and per value of every other parameter): count, mean, spread, range.

    Y1_std is the sample standard deviation, None (an empty cell in summary.csv) for a group of one.
    """
    groups: dict[tuple, list[float]] = {}
    for p in points:
        r = rows.get(p.id, {})
        if r.get("C") is None or not isinstance(r.get("Y1"), (int, float)):
            continue
        others = tuple((k, _cell(v)) for k, v in p.params.items() if k not in ("config",))
        groups.setdefault((*others, ("C", r["C"])), []).append(float(r["Y1"]))
    out = []
    for key, ys in groups.items():
        mean = sum(ys) / len(ys)
        # a group of one has no spread: no std (an empty cell), not a std of 0
        std = math.sqrt(sum((y - mean) ** 2 for y in ys) / (len(ys) - 1)) if len(ys) > 1 else None
        out.append({**dict(key), "n": len(ys), "Y1_mean": mean, "Y1_std": std, "Y1_min": min(ys), "Y1_max": max(ys)})
    return sorted(out, key=lambda s: tuple(str(v) for v in s.values()))


def write_summary(path: Path, stats: list[dict]) -> None:
    names: dict[str, None] = {}
    for s in stats:
        names.update(dict.fromkeys(s))
    io.write_csv(path, {n: [s.get(n) for s in stats] for n in names})


def format_summary(stats: list[dict]) -> str:
    lines = []
    for s in stats:
        label = ", ".join(f"{k} = {v}" for k, v in s.items() if k not in ("n", "Y1_mean", "Y1_std", "Y1_min", "Y1_max"))
        if s["n"] == 1:
            lines.append(f"{label}: Y1 = {s['Y1_mean']:.6g} (1 point, no spread)")
            continue
        lines.append(f"{label}: Y1 = {s['Y1_mean']:.6g} +- {s['Y1_std']:.3g} (std, {s['n']:,} points), "
                     f"from {s['Y1_min']:.6g} to {s['Y1_max']:.6g}")  # fmt: skip
    return "\n".join(lines)
