"""Sweep points: a base scene, the Cartesian product of its grids, each point resolved and named.

A point is one scene run. Its id is a hash of its resolved scene (``point_id``), so a point is the
same point whatever the order of the grids or of their values, and a rerun finds its folder.
"""

from __future__ import annotations

import copy
import importlib.resources
import itertools
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .. import io
from ..config import Scene, apply_overrides, load_scene, parse_override, scene_from_dict, scene_names
from ..errors import InputError

# Fields of the resolved scene left out of a point's id: they do not change the physics. output.dir
# and output.plot say where and what is written; backend.threads changes the speed but not the bits
# (tests/test_determinism.py); scene.name and scene.description are labels.
EXCLUDED = ("output", "backend.threads", "scene.name", "scene.description")
ID_CHARS = 16  # of the sha256's 64 hex digits: 64 bits, far from a collision among millions of points

# What a split point sets so that its scene names exactly one configuration (and one k1/k2 ratio),
# per protocol kind: the fields that enumerate configurations are emptied.


@dataclass(frozen=True)
class Point:
    """One run of the sweep: its id, the values that make it (for sweep.csv) and its resolved scene."""

    id: str
    params: dict
    scene: dict = field(repr=False)


@dataclass
class SweepSpec:
    """What a sweep runs: a base scene (a name, a path, or a sweep file's own sections), its grids,
    the overrides every point shares, and whether the scene's own enumeration is split into points."""

    scene: str
    grid: dict[str, list] = field(default_factory=dict)
    set: dict[str, object] = field(default_factory=dict)
    split: bool = False
    batch: int = 0  # points per task; 0: chosen from the point and worker counts
    out: str | None = None
    base: dict | None = None  # a sweep file's inline scene (its sections other than [sweep])
    source: str = ""


# ------------------------------------------------------------------ reading the sweep's input
def parse_grid(text: str) -> tuple[str, list]:
    """``key=[v1,v2,...]`` (a TOML list); a single value is an axis of one point (as in a sweep file)."""
    try:
        key, value = parse_override(text)
    except InputError as exc:
        raise InputError("--grid", text, exc.valid.replace("integrator.dt=1e-4", "model.k_r=[40,50]")) from None
    return key, grid_values(f"--grid {key}", value)


def grid_values(field: str, value) -> list:
    """A grid's values: a list as it is, a single value as an axis of one point; [] is refused.

    The one rule of the command line's --grid and a sweep file's [sweep.grid] (``field`` names it).
    """
    values = value if isinstance(value, list) else [value]
    if not values:
        raise InputError(field, value, "a non-empty list of values, e.g. --grid model.k_r=[40,50,60]")
    return values


def add_grid(grid: dict[str, list], key: str, values: list, field: str, twice: str, source: str | None = None) -> None:
    """``grid[key] = values``; a key given twice is an InputError (which of its values were meant?)."""
    if key in grid:
        why = f"a key given once ({twice} gives {key} twice: {grid[key]} and {values})"
        raise InputError(field, values, why, source)
    grid[key] = values


def shipped_sweep(name: str):
    """The shipped sweep file ``name``.toml: in the checkout's sweeps/ folder, else the installed
    package data ``taigran.sweeps`` (a namespace package: joined, not turned into one folder)."""
    root = Path(__file__).resolve().parents[2]
    if (root / "pyproject.toml").is_file() and (root / "sweeps").is_dir():
        return root / "sweeps" / f"{name}.toml"
    try:
        return importlib.resources.files("taigran.sweeps").joinpath(f"{name}.toml")
    except ModuleNotFoundError:
        return root / "sweeps" / f"{name}.toml"


def find_sweep_file(name: str) -> str:
    """``name`` itself, or the shipped sweep file of that name (``placements_25``) when no such file
    or scene exists."""
    if Path(name).exists() or name in scene_names() or "/" in name or name.endswith(".toml"):
        return name
    shipped = shipped_sweep(name)
    return str(shipped) if shipped.is_file() else name


def is_sweep_file(name: str) -> bool:
    """A .toml file with a [sweep] table (a scene file has none)."""
    p = Path(name)
    if p.suffix != ".toml" or not p.is_file():
        return False
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    try:
        return isinstance(tomllib.loads(text).get("sweep"), dict)
    except tomllib.TOMLDecodeError:  # broken, yet a [sweep] table: read_sweep_file says where, as a sweep file
        return re.search(r"^\s*\[\s*sweep\s*[\].]", text, re.MULTILINE) is not None


SWEEP_KEYS = ("scene", "grid", "set", "split", "batch", "out")


def read_sweep_file(path: str) -> SweepSpec:
    """A sweep file: [sweep] with scene (optional), split, batch, out, and [sweep.grid], [sweep.set]
    as dotted keys; every other section is the base scene itself when ``scene`` is not given."""
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError("sweep file", str(p), f"valid TOML ({exc}{_line_of(text, exc)})") from None
    sweep = data.pop("sweep")
    for key in sweep:
        if key not in SWEEP_KEYS:
            raise InputError(f"sweep.{key}", sweep[key], f"one of the [sweep] keys {', '.join(SWEEP_KEYS)}", str(p))
    grid: dict[str, list] = {}
    for key, value in _dotted_items(sweep.get("grid", {})):
        add_grid(grid, key, grid_values(f"sweep.grid.{key}", value), f"sweep.grid.{key}", "[sweep.grid]", str(p))
    spec = SweepSpec(
        scene=str(sweep.get("scene", "")),
        grid=grid,
        set=io.flatten(sweep.get("set", {})),
        split=bool(sweep.get("split", False)),
        batch=int(sweep.get("batch", 0)),
        out=sweep.get("out"),
        source=str(p),
    )
    if spec.scene:
        near = p.parent / spec.scene  # a path is read relative to the sweep file
        if near.suffix == ".toml" and near.is_file():
            spec.scene = str(near)
        if data:
            raise InputError("sweep.scene", spec.scene, "unset when the file holds the scene's sections itself", str(p))
    else:
        spec.base, spec.scene = data, str(p)
    return spec


def _dotted_items(table: dict, prefix: str = "") -> list[tuple[str, object]]:
    """A nested table's (dotted key, value) pairs, a key met twice kept twice: TOML keeps ``"a.b"``
    (quoted) and ``a.b`` (dotted) apart, but both name the field a.b."""
    out = []
    for k, v in table.items():
        if isinstance(v, dict):
            out += _dotted_items(v, f"{prefix}{k}.")
        else:
            out.append((f"{prefix}{k}", v))
    return out


def _line_of(text: str, exc: tomllib.TOMLDecodeError) -> str:
    """``: <the line>`` where the TOML error is (a key given twice names it), else nothing."""
    line = getattr(exc, "lineno", None)  # Python >= 3.14; before, only the message says it
    if line is None:
        found = re.search(r"at line (\d+)", str(exc))
        line = int(found.group(1)) if found else None
    lines = text.splitlines()
    if line is None or not 1 <= line <= len(lines):
        return ""
    return f": {lines[line - 1].strip()[:120]!r}"


# ------------------------------------------------------------------ resolving points
def resolve(spec: SweepSpec, values: dict) -> Scene:
    """The base scene with the shared overrides and a point's grid values, validated.

    Points write no plots unless ``output.plot`` is set: thousands of PNGs cost more than the runs.
    """
    overrides = {"output.plot": False, **spec.set, **values}
    try:
        if spec.base is None:
            return load_scene(spec.scene, overrides)
        scene = scene_from_dict(apply_overrides(spec.base, overrides), spec.source)
    except InputError as exc:
        name = next((k for k in values if exc.field in (k, f"--set {k}")), None)
        if name is None:
            raise
        raise InputError(f"--grid {name}", exc.value, exc.valid, exc.source) from None
    if not scene.scene.name or scene.scene.name == "scene":
        scene.scene.name = Path(spec.source).stem
    return scene


def physics_dict(scene: dict) -> dict:
    """The scene dict without the EXCLUDED fields."""
    d = copy.deepcopy(scene)
    for dotted in EXCLUDED:
        *path, last = dotted.split(".")
        node = d
        for part in path:
            node = node.get(part, {})
        node.pop(last, None)
    return d


def point_id(scene: dict) -> str:
    """sha256 of the canonical JSON (sorted keys, floats by repr) of the scene's physics."""
    return io.sha256_text(io.canonical_json(physics_dict(scene)))[:ID_CHARS]


def make_point(scene: dict, params: dict) -> Point:
    return Point(point_id(scene), params, scene)


def build_points(spec: SweepSpec) -> list[Point]:
    """Every point of the sweep, validated, in grid order; a point met twice is kept once."""
    clash = sorted(set(spec.grid) & set(spec.set))
    if clash:
        raise InputError(f"--grid {clash[0]}", spec.grid[clash[0]], "a key not also given by --set")
    points: dict[str, Point] = {}
    keys = list(spec.grid)
    for combo in itertools.product(*(spec.grid[k] for k in keys)):
        values = dict(zip(keys, combo, strict=True))
        scene = resolve(spec, values)
        for p in split_points(scene, values) if spec.split else [make_point(scene.to_dict(), values)]:
            points.setdefault(p.id, p)
    return list(points.values())


# ------------------------------------------------------------------ the scenes' own enumerations
def split_points(scene: Scene, params: dict) -> list[Point]:
    """One point per configuration (x k1/k2 ratio) the scene enumerates (the protocol's
    ``sweep_points``); the scene itself where it enumerates nothing (collide, a random placement)."""
    parts = scene.protocol.sweep_points(scene)
    if not parts:
        return [make_point(scene.to_dict(), params)]
    out = [make_point(d, {**params, **extra}) for d, extra in parts]
    return out if _stable(out[0]) else [revalidated(p) for p in out]


def _stable(point: Point) -> bool:
    """Whether validating a split point's scene leaves it as built (so the results a run writes hash
    to the point's id). Split points are built without validation (0.7 ms each, 10 s for 15,504);
    one is checked, and if it changed they are all validated."""
    return point_id(scene_from_dict(point.scene, "sweep point").to_dict()) == point.id


def revalidated(point: Point) -> Point:
    return make_point(scene_from_dict(point.scene, "sweep point").to_dict(), point.params)
