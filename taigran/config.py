"""Scenes as data: TOML files validated into dataclasses, with dotted overrides.

Every field is declared once here with its type, default and valid range; the
loader rejects unknown keys (suggesting the nearest name), wrong types and
out-of-range values with a message that names the file, the field, the value
and what would be valid.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import importlib.resources
import json
import math
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import ClassVar

from .errors import InputError
from .model import Model
from .registry import PROTOCOLS
from .validators import at_least, at_most, choice, positive

MAX_GRAINS = 50_000_000
MAX_I32 = 2**31 - 1
MAX_STEPS = 2**62


MAX_NAME_CHARS = 200  # a folder name (runs/NAME-DATE-TIME) must fit the file system's 255 bytes


@dataclass
class SceneInfo:
    SECTION: ClassVar[str] = "scene"
    name: str = "scene"
    description: str = ""

    def validate(self, src):
        # The name is the run's folder under runs/ (runs/NAME-DATE-TIME): one folder name, never a path,
        # so a run cannot write outside runs/ and a bad name is blamed on itself, not on --out.
        name = self.name
        valid = (f"a folder name: not empty, no '/' or '\\', not '.' or '..', at most {MAX_NAME_CHARS} bytes "
                 "(it names the run's folder under runs/)")  # fmt: skip
        if not name.strip() or name.strip() in (".", "..") or any(c in name for c in "/\\\0"):
            raise InputError("scene.name", name, valid, src)
        if len(name.encode("utf-8", "surrogatepass")) > MAX_NAME_CHARS:
            raise InputError("scene.name", name, valid, src)


@dataclass
class BackendSection:
    SECTION: ClassVar[str] = "backend"
    arch: str = "cpu"
    precision: str = "f64"
    threads: int = 0  # 0 = all cores

    def validate(self, src):
        choice(self, "arch", ("cpu", "cuda", "vulkan", "auto"), src)
        choice(self, "precision", ("f64", "f32"), src)
        at_least(self, "threads", 0, src)
        at_most(self, "threads", 1024, src)


@dataclass
class IntegratorSection:
    SECTION: ClassVar[str] = "integrator"
    scheme: str = "gear5"
    dt: float = 1e-3
    # "refuse": stop before the run when dt is above the scheme's measured stability limit (warn above
    # the advised step); "warn": only warn; "off": neither (stress tests). See taigran.physics.timestep.
    dt_check: str = "refuse"
    # true: split a Verlet step where a contact switches on or off (taigran.engine.registers); small systems only.
    events: bool = False

    def validate(self, src):
        choice(self, "scheme", ("gear5", "verlet"), src)
        positive(self, "dt", src)
        choice(self, "dt_check", ("refuse", "warn", "off"), src)
        if self.events and self.scheme != "verlet":
            raise InputError("integrator.events", self.events, 'false unless integrator.scheme = "verlet"', src)


@dataclass
class AssemblySection:
    SECTION: ClassVar[str] = "assembly"
    columns: int = 6
    rows: int = 3
    config: str = ""  # empty: every grain adhesive
    configs: list[str] = field(default_factory=list)  # several configurations in one batch
    concentration: float | None = None  # random interstitials at this C (replaces config)
    seed: int = 0  # of the random placement

    def validate(self, src):
        at_least(self, "seed", 0, src)  # NumPy's generator refuses a negative seed
        if self.concentration is not None and not 0 <= self.concentration <= 1:
            raise InputError("assembly.concentration", self.concentration, "a fraction from 0 to 1", src)
        at_least(self, "columns", 2, src)
        at_least(self, "rows", 2, src)
        if self.columns * self.rows > MAX_GRAINS:
            raise InputError(
                "assembly.columns x assembly.rows", (self.columns, self.rows), f"at most {MAX_GRAINS:,} grains", src
            )


@dataclass
class ProtocolSection:
    """The base of every ``[protocol]`` section; each protocol (``taigran.protocols``) declares its
    own fields, defaults and checks in a subclass, registered under its ``kind``, and answers what the
    loader, the estimate and the sweep ask of it (the methods below; each default says "nothing
    known"), so that none of them branches on the kind."""

    kind: str = ""
    # Whether the protocol runs a model with a tangential law (friction and rotation): it reads the grains'
    # turning where it reports, and its engines are ones that have rotation (engine.base.Engine.ROTATES).
    FRICTION: typing.ClassVar[bool] = False

    def validate(self, src) -> None:
        """Checks of this section's own fields."""

    def validate_scene(self, scene: Scene) -> None:
        """Checks that need other sections (step counts over dt, bitstrings against the lattice)."""

    def batch_shape(self, scene: Scene) -> tuple[int, int] | None:
        """(systems in the batch, grains per system) of this protocol's run, computed without running
        it, or None when unknown. The loader checks the engine options against it (``integrator.events``
        needs a small system) and the command line the system to draw (``--system``)."""
        return None

    def stages(self, scene: Scene) -> list:
        """The batches the run will step (``taigran.estimate.Stage``), counted without building an engine:
        what the estimate times. Empty when unknown."""
        return []

    def sweep_points(self, scene: Scene) -> list[tuple[dict, dict]] | None:
        """The scene cut into one scene (a ``Scene.to_dict()``) per configuration it enumerates, each with
        the parameters that name it (``{"config": ...}``): a sweep's points. None where it enumerates
        nothing (the scene is one point)."""
        return None

    @staticmethod
    def batch_config(scene: dict) -> str | None:
        """The one configuration a sweep point's scene (a dict) names, where points that differ only in it
        may run as one engine batch (``with_configs``); None: the point runs alone."""
        return None

    @staticmethod
    def with_configs(scene: dict, configs: list[str]) -> None:
        """Write ``configs`` into a point's scene (a dict) as one batch of them (see ``batch_config``)."""
        scene["assembly"].update(config="", configs=configs)


@dataclass
class OutputSection:
    SECTION: ClassVar[str] = "output"
    dir: str = ""  # empty: a new folder under runs/
    plot: bool = True
    # A periodic checkpoint, so a run killed without warning (SIGKILL, the OOM killer, a batch
    # scheduler's limit) loses at most this much: an integer N, every N steps (MD steps or FIRE
    # iterations of the furthest system, over every stage); a wall interval "90s", "10min", "2h";
    # or "off". 10 min by default: a run shorter than that never writes one, a longer one pays
    # well under 1% for it (README, Robustness).
    checkpoint_every: int | str = "10min"

    def validate(self, src):
        checkpoint_interval(self.checkpoint_every, src)


CHECKPOINT_UNITS = {"s": 1.0, "min": 60.0, "h": 3600.0}
_INTERVAL = re.compile(r"(\d+(?:\.\d*)?|\.\d+)(?:e[+-]?\d+)?\s*(s|min|h)", re.IGNORECASE)
_INTERVAL_VALID = 'an integer number of steps >= 1, a wall interval such as "90s", "10min" or "2h", or "off"'


def checkpoint_interval(value: int | str, src: str = "") -> tuple[int | None, float | None]:
    """``output.checkpoint_every`` as (steps, seconds), at most one of them set; (None, None) for "off".

    An InputError (exit 2, before any work) for anything else: zero or negative, a unit not in
    ``CHECKPOINT_UNITS``, a number that is not one.
    """
    field_name = "output.checkpoint_every"
    if isinstance(value, bool):
        raise InputError(field_name, value, _INTERVAL_VALID, src)
    if isinstance(value, int):
        if value < 1:
            raise InputError(field_name, value, _INTERVAL_VALID, src)
        return value, None
    text = str(value).strip()
    if text.lower() == "off":
        return None, None
    m = _INTERVAL.fullmatch(text)
    if m is None:
        raise InputError(field_name, value, _INTERVAL_VALID, src)
    number = float(text[: m.start(2)].strip())
    seconds = number * CHECKPOINT_UNITS[m.group(2).lower()]
    if not (math.isfinite(seconds) and seconds > 0):
        raise InputError(field_name, value, _INTERVAL_VALID, src)
    return None, seconds


@dataclass
class Scene:
    scene: SceneInfo
    backend: BackendSection
    model: Model
    integrator: IntegratorSection
    assembly: AssemblySection
    protocol: ProtocolSection
    output: OutputSection
    source: str = ""

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("source")
        return d


SECTIONS = {
    "scene": SceneInfo,
    "backend": BackendSection,
    "model": Model,
    "integrator": IntegratorSection,
    "assembly": AssemblySection,
    "output": OutputSection,
}


# ------------------------------------------------------------------ loading
def scene_dir() -> Traversable:
    """The folder of the shipped scenes.

    In a source checkout (run from the tree, or ``pip install -e .``) it is the repository's
    ``scenes/`` beside the package; installed from a wheel, the same files are the package data of
    ``taigran.scenes`` (pyproject.toml maps that package to ``scenes/``), read through
    importlib.resources. The checkout is looked at first so that a tree on PYTHONPATH reads its
    own scenes even where another checkout of taigran is installed.
    """
    root = Path(__file__).resolve().parent.parent
    if (root / "pyproject.toml").is_file() and (root / "scenes").is_dir():
        return root / "scenes"
    try:
        return importlib.resources.files("taigran.scenes")
    except ModuleNotFoundError:  # an install without its package data: where they should be, for the messages
        return Path(__file__).resolve().parent / "scenes"


def scene_files() -> dict[str, Traversable]:
    """name -> file of every shipped scene, sorted by name."""
    folder = scene_dir()
    try:
        entries = list(folder.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return {}
    found = {e.name[: -len(".toml")]: e for e in entries if e.name.endswith(".toml") and e.is_file()}
    return dict(sorted(found.items()))


def scene_names() -> list[str]:
    return list(scene_files())


def scene_descriptions() -> dict[str, str]:
    """name -> the ``[scene] description`` of every shipped scene (a note when a file cannot be read)."""
    out = {}
    for name, f in scene_files().items():
        try:
            info = tomllib.loads(f.read_text(encoding="utf-8")).get("scene", {})
            out[name] = str(info.get("description", "")) if isinstance(info, dict) else ""
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            out[name] = f"(unreadable: {exc})"
    return out


def resolve_scene_path(name: str) -> Traversable:
    """A scene name (a file in the scenes folder) or a path to a TOML file."""
    p = Path(name)
    names = scene_names()
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise InputError("scene", name, "an existing .toml file or a scene name: " + ", ".join(names))
        return p
    files = scene_files()
    if name in files:
        return files[name]
    if not names:
        raise InputError(
            "scene",
            name,
            f"a path to a .toml file: no scenes were found in {scene_dir()} (this installation of taigran "
            "lacks its package data taigran/scenes/*.toml; reinstall it)",
        )
    near = difflib.get_close_matches(name, names, n=1)
    hint = f" (did you mean '{near[0]}'?)" if near else ""
    raise InputError("scene", name, f"one of {', '.join(names)} or a path to a .toml file{hint}")


def parse_override(text: str) -> tuple[str, object]:
    """``a.b=value`` with a TOML value; a bare word is taken as a string."""
    if "=" not in text:
        raise InputError("--set", text, "key=value, e.g. integrator.dt=1e-4")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part.strip() for part in key.split(".")):
        raise InputError("--set", text, "a dotted field name before '=', e.g. integrator.dt=1e-4")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def apply_overrides(data: dict, overrides: dict[str, object] | list[str] | None) -> dict:
    """The scene's data with the overrides applied.

    A table merges into what it overrides: ``model={k_r=60}`` changes model.k_r and keeps every
    other key of the scene's [model] (nested tables merge the same way); any other value replaces.
    """
    data = copy.deepcopy(data)
    if not overrides:
        return data
    items = overrides.items() if isinstance(overrides, dict) else (parse_override(o) for o in overrides)
    for key, value in items:
        parts = key.split(".")
        node = data
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise InputError(f"--set {key}", value, f"'{part}' is a value, not a section")
            node = nxt
        _merge(node, parts[-1], copy.deepcopy(value))
    return data


def _merge(node: dict, key: str, value: object) -> None:
    old = node.get(key)
    if isinstance(value, dict) and isinstance(old, dict):
        for k, v in value.items():
            _merge(old, k, v)
    else:
        node[key] = value


def load_scene(name: str, overrides: dict[str, object] | list[str] | None = None) -> Scene:
    """Read, override and validate a scene."""
    path = resolve_scene_path(name)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError("scene file", str(path), f"valid TOML ({exc})", str(path)) from None
    except UnicodeDecodeError as exc:
        raise InputError("scene file", str(path), f"UTF-8 text ({exc.reason} at byte {exc.start})", str(path)) from None
    except OSError as exc:
        raise InputError("scene file", str(path), f"a readable file ({exc.strerror})", str(path)) from None
    empty = not data
    data = apply_overrides(data, overrides)
    if empty and "protocol" not in data:
        raise InputError(
            "scene file",
            str(path),
            f"a scene, with at least a [protocol] section and its kind (one of {', '.join(protocol_sections())}): "
            f"this file is empty (the shipped scenes, in {scene_dir()}, are examples)",
            str(path),
        )
    scene = scene_from_dict(data, str(path))
    if not scene.scene.name or scene.scene.name == "scene":
        scene.scene.name = Path(path.name).stem
    return scene


def scene_from_dict(data: dict, source: str = "<scene>") -> Scene:
    """Validate a scene's data. ``[protocol]`` with its ``kind`` is required: it says which experiment
    the file is (every other section has the paper's defaults), so an empty or mistyped file is
    refused instead of running a default experiment."""
    known = list(SECTIONS) + ["protocol"]
    for key in [k for k in data if k not in known]:  # in file order: the first one a reader meets
        value = data[key]
        owners = [n for n, cls in SECTIONS.items() if key in {f.name for f in dataclasses.fields(cls)}]
        if not isinstance(value, dict) and owners:  # a field at the top of the file, outside any [section]
            valid = (f"a field under its section's header: it is a field of [{owners[0]}] (fields belong in "
                     f"one of the sections {', '.join(known)})")  # fmt: skip
            raise InputError(key, value, valid, source)
        raise InputError(key, value, _unknown_msg(key, known, "a section"), source)
    kinds = protocol_sections()
    proto = data.get("protocol")
    if proto is None:
        present = ", ".join(f"[{k}]" for k in data) or "no sections"
        raise InputError(
            "protocol",
            "missing",
            f"a [protocol] section with kind = one of {', '.join(kinds)} (this scene has {present}); "
            "it names the experiment to run",
            source,
        )
    if not isinstance(proto, dict):
        raise InputError("protocol", proto, "a table", source)
    if "kind" not in proto:
        raise InputError("protocol.kind", "missing", f"one of {', '.join(kinds)}: the experiment to run", source)
    built = {}
    for name, cls in SECTIONS.items():
        built[name] = _build(cls, data.get(name, {}), name, source)
    kind = proto["kind"]
    if not isinstance(kind, str) or kind not in kinds:
        raise InputError("protocol.kind", kind, f"one of {', '.join(kinds)}", source)
    built["protocol"] = _build(kinds[kind], proto, "protocol", source)
    scene = Scene(**built, source=source)
    _validate_across_sections(scene)
    return scene


def protocol_sections() -> dict[str, type]:
    """kind -> section dataclass of every registered protocol (``taigran.registry``, which
    ``taigran.protocols`` fills as it is imported)."""
    return {kind: spec.section for kind, spec in PROTOCOLS.items()}


def _validate_across_sections(scene: Scene) -> None:
    """Checks that need two sections: the time step here, the protocol's own in its ``validate_scene``."""
    from .physics import timestep

    # Before any work; the engine checks again (API users) and is the one that warns.
    m = scene.model
    scheme, mode = scene.integrator.scheme, scene.integrator.dt_check
    timestep.check([timestep.case(scene.integrator.dt, m)], scheme, mode, source=scene.source, warn=False)
    if m.rotates and not scene.protocol.FRICTION:
        able = ", ".join(kind for kind, section in protocol_sections().items() if section.FRICTION)
        raise InputError("model.tangential", m.tangential,
                         f'"none" for the {scene.protocol.kind} protocol: friction and rotation run in the {able} '
                         "protocol so far", scene.source)  # fmt: skip
    if m.rotates and scene.integrator.events:
        raise InputError("integrator.events", True, "false with a tangential law (model.tangential): the "
                         "event-aware step has no rotation", scene.source)  # fmt: skip
    scene.protocol.validate_scene(scene)
    _check_events(scene)


def _check_events(scene: Scene) -> None:
    """``integrator.events`` runs only in the register layout (small systems, no cell list): refuse it
    here, before any work, where the scene's systems would run on another layout."""
    if not scene.integrator.events:
        return
    shape = scene.protocol.batch_shape(scene)
    if shape is None:
        return  # unknown size: the engine refuses it when it is built
    from .engine import registers
    from .engine.plan import plan

    n, cutoff = shape[1], scene.model.cutoff
    limit = registers.MAX_GRAINS
    layout = plan(shape[0], n, cutoff, events=True, arch="cpu").layout  # the engine's rule (engine.plan)
    if layout == "grains":
        why = (f"the scene's systems of {n:,} grains with model.cutoff = {cutoff:g} run on the grains layout "
               "(cell list), which has no event-aware step")  # fmt: skip
    elif layout != "registers":
        why = f"the scene's systems have {n:,} grains; the event-aware step holds a system in registers"
    else:
        return
    raise InputError("integrator.events", True, f"false here: {why} (systems of at most {limit} grains)", scene.source)


def _unknown_msg(key: str, names: list[str], what: str) -> str:
    near = difflib.get_close_matches(key, names, n=1)
    hint = f"; did you mean '{near[0]}'?" if near else ""
    return f"not {what} taigran knows (known: {', '.join(names)}){hint}"


def _build(cls, values, section: str, source: str):
    if not isinstance(values, dict):
        raise InputError(section, values, "a table of fields", source)
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise InputError(f"{section}.{key}", value, _unknown_msg(key, sorted(fields), "a field"), source)
        kwargs[key] = _coerce(value, hints[key], f"{section}.{key}", source)
    try:
        obj = cls(**kwargs)
    except InputError as exc:
        raise InputError(exc.field, exc.value, exc.valid, source) from None
    if hasattr(obj, "validate"):
        obj.validate(source)
    return obj


def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is list:
        return f"a list of {_type_name(typing.get_args(tp)[0])}"
    if origin is dict:
        return f"a table of {_type_name(typing.get_args(tp)[1])}"
    return {
        float: "a number",
        int: "an integer",
        str: "a string",
        bool: "true or false",
        type(None): "unset",
    }.get(tp, str(tp))


def _coerce(value, tp, name: str, source: str):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            if arg is type(None) and value is None:
                return None
        for arg in typing.get_args(tp):
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, name, source)
            except InputError:
                pass
        raise InputError(name, value, _type_name(tp), source)
    if origin is list:
        (inner,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise InputError(name, value, _type_name(tp), source)
        return [_coerce(v, inner, name, source) for v in value]
    if origin is dict:  # a table of named values (protocol.tolerances_raised_from)
        key_tp, value_tp = typing.get_args(tp)
        if not isinstance(value, dict):
            raise InputError(name, value, _type_name(tp), source)
        return {_coerce(k, key_tp, name, source): _coerce(v, value_tp, f"{name}.{k}", source) for k, v in value.items()}
    if origin is tuple:
        inner = typing.get_args(tp)[0]
        if not isinstance(value, (list, tuple)):
            raise InputError(name, value, f"a list of {_type_name(inner)}", source)
        return tuple(_coerce(v, inner, name, source) for v in value)
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise InputError(name, value, "a finite number", source)
            return float(value)
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is str:
        if isinstance(value, str):
            return value
    raise InputError(name, value, _type_name(tp), source)


def __getattr__(name: str):
    if name == "SCENE_DIR":  # the former constant: where the scenes are, now found when asked
        return scene_dir()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ------------------------------------------------------------------ writing a scene as TOML
# tomllib reads only. A scene holds few value types (str, int, float, bool, lists, tables), so a
# small writer of our own does, with no dependency; floats go out as repr(), the shortest text
# float() reads back to the same bits (inf and nan as TOML's own words).
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def scene_toml(data: dict, header: str = "") -> str:
    """A scene's dict (``Scene.to_dict()``) as TOML text that ``tomllib`` reads back equal.

    Each section a ``[table]``, a nested table inline; None (TOML has no null) is left out, so the
    loader gives that field its default, which is None wherever a scene holds None.
    ``header``: comment lines put first.
    """
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    for name, section in data.items():
        if not isinstance(section, dict):
            raise TypeError(f"scene section {name!r} is not a table: {section!r}")
        lines += ["", f"[{_toml_key(name)}]"] if lines else [f"[{_toml_key(name)}]"]
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in section.items() if v is not None]
    return "\n".join(lines) + "\n"


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key)


def _toml_string(text: str) -> str:
    # JSON's escapes are TOML's (\" \\ \b \f \n \r \t \uXXXX); DEL must be escaped in TOML too
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, (list, tuple)):
        if any(v is None for v in value):
            raise TypeError(f"a list with None cannot be written as TOML: {value!r}")
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        items = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items() if v is not None]
        return "{" + ", ".join(items) + "}"
    raise TypeError(f"{type(value).__name__} cannot be written as TOML: {value!r}")
