"""Property-based fuzzing of scene files and ``--set`` overrides: every bad input is refused cleanly.

Each generated input is invalid by construction (exactly one fault on top of a valid scene),
and every one must end with exit status 2 and a one-paragraph ``taigran: error: ...`` message
on stderr that names the field, with no traceback, nothing on stdout and no output folder.

The CLI runs in-process (``taigran.scene.main``). A module-wide guard makes any input that
gets past validation fail the test at once instead of starting a simulation: constructing a
``Simulation``, re-initialising Taichi with other settings or writing outputs raises
``ReachedTheEngine``, which the CLI does not catch.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import datetime
import io
import itertools
import json
import math
import re
import subprocess
import sys
import tomllib
import types
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import taigran
import taigran.runner
import taigran.scene
from taigran import config, protocols
from taigran.engine import Simulation
from taigran.errors import InputError
from taigran.lattice import Lattice, format_config
from taigran.model import A, I

FUZZ = settings(
    max_examples=200,
    deadline=None,
    database=None,  # nothing written into the checkout
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)


# ------------------------------------------------------------------ the guard
class ReachedTheEngine(BaseException):
    """A fuzz input passed validation: the test built a valid scene by mistake (or a check is missing)."""


@pytest.fixture(scope="module", autouse=True)
def guard(tmp_path_factory):
    """Refuse to simulate, to re-initialise Taichi or to write results; run in a scratch folder."""
    work = tmp_path_factory.mktemp("fuzz")
    real_init = taigran.runner.init_backend
    default_backend = config.BackendSection()

    def init_backend(scene):
        b = scene.backend
        if (b.arch, b.precision, b.threads) != (
            default_backend.arch,
            default_backend.precision,
            default_backend.threads,
        ):
            raise ReachedTheEngine(f"valid input would re-initialise Taichi with {b}: {_last_args[0]}")
        return real_init(scene)  # the settings conftest already chose: a no-op

    def no_simulation(self, *args, **kwargs):
        raise ReachedTheEngine(f"a fuzz input reached the simulation, it passed validation: {_last_args[0]}")

    def no_outputs(*args, **kwargs):
        raise ReachedTheEngine(f"a fuzz input reached write_outputs, it passed validation: {_last_args[0]}")

    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(work)  # a stray default output folder (runs/...) would land here
        mp.setattr(taigran.runner, "init_backend", init_backend)
        mp.setattr(Simulation, "__init__", no_simulation)
        mp.setattr(taigran.runner, "write_outputs", no_outputs)
        yield work
    assert not (work / "runs").exists(), "some input wrote a default output folder"


_counter = itertools.count()
_last_args: list[list[str]] = [[]]


def _fresh(work: Path, stem: str, suffix: str = "") -> Path:
    return work / f"{stem}-{next(_counter)}{suffix}"


def run_cli(args: list[str]) -> tuple[int, str, str]:
    """``taigran.scene.main(args)`` in-process: (exit status, stdout, stderr)."""
    _last_args[0] = args
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = taigran.scene.main(args)
        except SystemExit as exc:  # argparse's own usage errors
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def assert_rejected(
    work: Path,
    name: str,
    sets: list[str],
    field: str,
    also: tuple[str, ...] = (),
    flags: tuple[str, ...] = (),
) -> str:
    """Run NAME [flags] [--set ...]; exit 2, one paragraph naming ``field``, no traceback, nothing written."""
    out_dir = _fresh(work, "out")
    args = [name, "--quiet", "--out", str(out_dir), *flags]
    if sets:
        args += ["--set", *sets]
    code, stdout, stderr = run_cli(args)
    shown = f"args={args!r}\nstderr={stderr!r}\nstdout={stdout!r}"
    assert code == 2, shown
    assert "Traceback" not in stderr, shown
    text = stderr.strip()
    assert text.startswith("taigran: error: "), shown
    assert "\n\n" not in text and len(text.splitlines()) == 1, "not a one-paragraph message\n" + shown
    assert field in text, f"the message does not name {field!r}\n" + shown
    for words in also:
        assert words in text, f"the message lacks {words!r}\n" + shown
    assert stdout == "", shown
    assert not out_dir.exists(), "the output folder was created\n" + shown
    return text


# ----------------------------------------------------------- TOML rendering
BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


class Raw(str):
    """A TOML value written verbatim (a literal the test wants in the file as is)."""


def tkey(k: str) -> str:
    return k if BARE_KEY.fullmatch(k) else json.dumps(k)


def tval(v) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(tval(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{tkey(k)} = {tval(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(data: dict) -> str:
    """Top-level values first, then one [table] per dict (only one level of tables is used)."""
    lines = [f"{tkey(k)} = {tval(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for name, table in data.items():
        if isinstance(table, dict):
            lines += ["", f"[{tkey(name)}]"]
            lines += [f"{tkey(k)} = {tval(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def parses(literal: str) -> bool:
    try:
        tomllib.loads(f"v = {literal}")
    except tomllib.TOMLDecodeError:
        return False
    return True


BASE = {n: tomllib.loads(config.scene_files()[n].read_text(encoding="utf-8")) for n in ("strain", "collide")}
PROTOCOL_CLASS = {"strain": protocols.StrainProtocol, "collide": protocols.CollideProtocol}


def fields_of(scene: str, section: str) -> list[str]:
    cls = PROTOCOL_CLASS[scene] if section == "protocol" else config.SECTIONS[section]
    return [f.name for f in dataclasses.fields(cls)]


def hints_of(scene: str, section: str) -> dict:
    cls = PROTOCOL_CLASS[scene] if section == "protocol" else config.SECTIONS[section]
    return typing.get_type_hints(cls)


SECTION_NAMES = list(config.SECTIONS) + ["protocol"]


def deliver(draw, work: Path, scene: str, path: tuple[str, ...], literal: str) -> tuple[str, list[str]]:
    """Put one faulty value at ``path`` of a valid scene, by ``--set`` or in a scene file.

    Returns (NAME, --set items).
    """
    assert parses(literal), literal
    if draw(st.booleans()):
        return scene, [f"{'.'.join(path)}={literal}"]
    data = copy.deepcopy(BASE[scene])
    node = data
    for part in path[:-1]:
        node = node.setdefault(part, {})
    node[path[-1]] = Raw(literal)
    f = _fresh(work, "scene", ".toml")
    f.write_text(to_toml(data), encoding="utf-8")
    assert tomllib.loads(f.read_text(encoding="utf-8")) is not None
    return str(f), []


# ------------------------------------------------------------- value strategies
IDENT = st.from_regex(r"[a-z][a-z0-9_]{0,8}", fullmatch=True)
TEXT = st.text(st.characters(max_codepoint=0xFFFF, exclude_categories=("Cs", "Cc")), max_size=12)
STRING = TEXT.map(json.dumps) | st.sampled_from(["1", "1e-3", "0.5", "-2", "nan", "inf", "true", ""]).map(json.dumps)
BOOL = st.sampled_from(["true", "false"])
INT = st.integers(-(10**6), 10**6).map(str)
FINITE = st.floats(allow_nan=False, allow_infinity=False).map(tval)
NON_INTEGER = st.builds(lambda k, f: tval(k + f), st.integers(-(10**6), 10**6), st.floats(0.01, 0.99)) | (
    st.sampled_from(["nan", "inf", "-inf", "1e-300", "-1e-300", "0.5", "1.5", "4503599627370495.5"])
)
DATE = st.dates(min_value=datetime.date(1000, 1, 1)).map(str)
SCALAR = STRING | BOOL | INT | FINITE | DATE


def array(elems, min_size=0):
    return st.lists(elems, min_size=min_size, max_size=4).map(lambda xs: "[" + ", ".join(xs) + "]")


TABLE = st.dictionaries(IDENT, SCALAR, max_size=3).map(
    lambda d: "{" + ", ".join(f"{k} = {v}" for k, v in d.items()) + "}"
)
ANY_ARRAY = array(SCALAR)


def with_one_bad(good, bad):
    """An array of ``good`` literals with one ``bad`` literal somewhere in it."""

    @st.composite
    def build(draw):
        xs = draw(st.lists(good, max_size=4))
        xs.insert(draw(st.integers(0, len(xs))), draw(bad))
        return "[" + ", ".join(xs) + "]"

    return build()


def category(tp) -> str | None:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return category(args[0]) if len(args) == 1 else None
    if origin in (list, tuple):
        inner = category(typing.get_args(tp)[0])
        return {"float": "floats", "str": "strs", "int": "ints"}.get(inner)
    return {float: "float", int: "int", str: "str", bool: "bool"}.get(tp)


NUMBER = INT | FINITE
GOOD_INT = st.integers(1, 9).map(str)
WRONG_TYPE = {
    "float": STRING | BOOL | ANY_ARRAY | TABLE | DATE,
    "int": STRING | BOOL | ANY_ARRAY | TABLE | DATE | NON_INTEGER,
    "str": INT | FINITE | BOOL | ANY_ARRAY | TABLE | DATE,
    "bool": INT | FINITE | STRING | ANY_ARRAY | TABLE | DATE,
    "floats": NUMBER | STRING | BOOL | TABLE | DATE | with_one_bad(NUMBER, STRING | BOOL | TABLE | ANY_ARRAY),
    "strs": NUMBER | STRING | BOOL | TABLE | with_one_bad(STRING, NUMBER | BOOL | TABLE | ANY_ARRAY),
    "ints": INT | STRING | BOOL | TABLE | with_one_bad(GOOD_INT, STRING | BOOL | NON_INTEGER),
}
# Bare words after '=' (not TOML) are read as strings: wrong for every non-string field.
BARE_WORD = IDENT.filter(lambda w: w not in ("true", "false", "inf", "nan"))

TYPED_FIELDS = [
    (scene, section, name, category(tp))
    for scene in ("strain", "collide")
    for section in SECTION_NAMES
    for name, tp in hints_of(scene, section).items()
    if name != "kind" and category(tp) is not None
]

# Out of range, by rule: > 0, >= 0, integer >= low.
NOT_FINITE = st.sampled_from(["nan", "+nan", "-nan", "inf", "+inf", "-inf", "1e309", "-1e400"])
NOT_POSITIVE = (
    st.sampled_from(["0", "0.0", "-0.0", "+0", "-1e-300", "-5e-324", "-1e308"])
    | st.floats(max_value=0.0, allow_nan=False, allow_infinity=False).map(tval)
    | st.integers(max_value=0).map(str)
    | NOT_FINITE
)
NEGATIVE = (
    st.floats(max_value=-1e-300, allow_nan=False, allow_infinity=False).filter(lambda x: x < 0).map(tval)
    | st.integers(max_value=-1).map(str)
    | NOT_FINITE
)


def int_below(low: int):
    return (
        st.integers(max_value=low - 1).map(str)
        | st.floats(max_value=low - 1, allow_nan=False, allow_infinity=False).map(tval)
        | NON_INTEGER
    )


RANGE_RULES = {
    ("strain", "integrator", "dt"): NOT_POSITIVE,
    ("strain", "model", "k1"): NEGATIVE,
    ("strain", "model", "k2"): NEGATIVE,
    ("strain", "model", "k_v"): NEGATIVE,
    ("strain", "model", "k_EE"): NEGATIVE,
    ("strain", "model", "k_r"): NOT_POSITIVE,
    ("strain", "model", "mass"): NOT_POSITIVE,
    ("strain", "model", "diameter"): NOT_POSITIVE,
    ("strain", "protocol", "t_final"): NOT_POSITIVE,
    ("strain", "protocol", "t_paper"): NOT_POSITIVE,
    ("strain", "protocol", "force_tol"): NOT_POSITIVE,
    ("strain", "protocol", "kinetic_tol"): NOT_POSITIVE,
    ("strain", "protocol", "check_every"): int_below(1),
    ("strain", "protocol", "chunk_steps"): int_below(1),
    ("strain", "assembly", "columns"): int_below(2),
    ("strain", "assembly", "rows"): int_below(2),
    ("strain", "backend", "threads"): int_below(0),
    ("collide", "integrator", "dt"): NOT_POSITIVE,
    ("collide", "model", "k_r"): NOT_POSITIVE,
    ("collide", "model", "mass"): NOT_POSITIVE,
    ("collide", "protocol", "speed"): NOT_POSITIVE,
    ("collide", "protocol", "gap"): NOT_POSITIVE,
    ("collide", "protocol", "phases"): int_below(1),
}
VALID_STRAIN = st.floats(-0.99, 10.0).map(tval)
BAD_STRAIN = st.floats(max_value=-1.0, allow_nan=False, allow_infinity=False).map(tval) | NOT_FINITE
GOOD_B = st.integers(1, 5).map(str)


@st.composite
def three_with_one_bad(draw, bad):
    """[b_A, b_E, b_I] with one bad entry."""
    xs = [draw(GOOD_B) for _ in range(2)]
    xs.insert(draw(st.integers(0, 2)), draw(bad))
    return "[" + ", ".join(xs) + "]"


BAD_B = (
    st.just("[]")
    | st.lists(GOOD_B, min_size=1, max_size=6).filter(lambda b: len(b) != 3).map(lambda b: "[" + ",".join(b) + "]")
    | three_with_one_bad(st.integers(max_value=0).map(str))
    | three_with_one_bad(NON_INTEGER | BOOL | STRING | TABLE | ANY_ARRAY)
)
CHOICES = {
    ("strain", "integrator", "scheme"): ("gear5", "verlet"),
    ("strain", "backend", "arch"): ("cpu", "cuda", "vulkan"),
    ("strain", "backend", "precision"): ("f64", "f32"),
    ("strain", "protocol", "settle"): ("md", "fire", "paper"),
    ("strain", "protocol", "ends"): ("hold_x", "clamp"),
    ("strain", "protocol", "start"): ("affine", "move_end"),
    ("strain", "protocol", "kind"): tuple(protocols.PROTOCOLS),
    ("collide", "protocol", "kind"): tuple(protocols.PROTOCOLS),
}

NAME_CHARS = "abcdefghijklmnopqrstuvwxyz0123456789_"


@st.composite
def near_miss(draw, name: str, taken):
    """One edit of ``name`` (substitute, insert, delete, swap, change case) that is not a known name."""
    op = draw(st.sampled_from(["sub", "ins", "del", "swap", "case"]))
    i = draw(st.integers(0, len(name) - 1))
    ch = draw(st.sampled_from(NAME_CHARS))
    if op == "sub":
        out = name[:i] + ch + name[i + 1 :]
    elif op == "ins":
        out = name[:i] + ch + name[i:]
    elif op == "del":
        out = name[:i] + name[i + 1 :]
    elif op == "swap" and len(name) > 1:
        j = min(i, len(name) - 2)
        out = name[:j] + name[j + 1] + name[j] + name[j + 2 :]
    else:
        out = name[:i] + name[i].swapcase() + name[i + 1 :]
    assume(out and out not in taken)
    return out


# ====================================================================== tests
@FUZZ
@given(data=st.data())
def test_unknown_sections_and_fields_are_refused(guard, data):
    draw = data.draw
    scene = draw(st.sampled_from(["strain", "collide"]))
    if draw(st.booleans()):  # an unknown section
        original = draw(st.sampled_from(SECTION_NAMES))
        if draw(st.integers(0, 3)) == 0:
            name = draw(IDENT.filter(lambda w: w not in SECTION_NAMES))
            single_edit = False
        else:
            name = draw(near_miss(original, SECTION_NAMES))
            single_edit = True
        if draw(st.booleans()):
            path = (name, draw(st.sampled_from(fields_of(scene, original))))
        else:
            path = (name,)
        field, known = name, SECTION_NAMES
    else:  # an unknown field of a known section
        section = draw(st.sampled_from(SECTION_NAMES))
        known = fields_of(scene, section)
        original = draw(st.sampled_from(known))
        if draw(st.integers(0, 3)) == 0:
            name = draw(IDENT.filter(lambda w: w not in known))
            single_edit = False
        else:
            name = draw(near_miss(original, known))
            single_edit = True
        path, field = (section, name), f"{section}.{name}"
    literal = draw(SCALAR | ANY_ARRAY | TABLE)
    text = assert_rejected(guard, *deliver(draw, guard, scene, path, literal), field)
    if single_edit and len(original) >= 4:
        assert "did you mean" in text, text


@FUZZ
@given(data=st.data())
def test_wrong_types_are_refused(guard, data):
    draw = data.draw
    scene, section, name, cat = draw(st.sampled_from(TYPED_FIELDS))
    literal = draw(WRONG_TYPE[cat])
    name_arg, sets = deliver(draw, guard, scene, (section, name), literal)
    if sets and cat != "str" and draw(st.integers(0, 4)) == 0:
        sets = [f"{section}.{name}={draw(BARE_WORD)}"]  # a bare word is a string
    assert_rejected(guard, name_arg, sets, f"{section}.{name}")


@FUZZ
@given(data=st.data())
def test_out_of_range_numbers_are_refused(guard, data):
    draw = data.draw
    (scene, section, name), values = draw(st.sampled_from(sorted(RANGE_RULES.items(), key=lambda kv: kv[0])))
    literal = draw(values)
    if name == "threads" and re.fullmatch(r"-[0-9]+", literal) and draw(st.booleans()):
        assert_rejected(guard, scene, [], "backend.threads", flags=("--threads", literal))
        return
    assert_rejected(guard, *deliver(draw, guard, scene, (section, name), literal), f"{section}.{name}")


@FUZZ
@given(data=st.data())
def test_bad_strains_b_and_choices_are_refused(guard, data):
    draw = data.draw
    what = draw(st.sampled_from(["strains", "b", "choice"]))
    if what == "strains":
        scene, path = "strain", ("protocol", "strains")
        literal = draw(st.just("[]") | with_one_bad(VALID_STRAIN, BAD_STRAIN))
    elif what == "b":
        scene, path = draw(st.sampled_from(["strain", "collide"])), ("model", "b")
        literal = draw(BAD_B)
    else:
        (scene, *path), options = draw(st.sampled_from(sorted(CHOICES.items())))
        option = draw(st.sampled_from(options))
        word = draw(near_miss(option, options) | TEXT.filter(lambda w: w not in options))
        literal = json.dumps(word)
    assert_rejected(guard, *deliver(draw, guard, scene, tuple(path), literal), ".".join(path))


# Each corruption breaks the TOML grammar of a valid scene file.
BAD_NUMBERS = ["1e", "0x", "1__0", ".5", "5.", "01", "1.2.3", "--1", "+-1", "1e1.5", "0b2", "1_", "_1", "1e+"]


@st.composite
def malformed_toml(draw):
    scene = draw(st.sampled_from(["strain", "collide"]))
    lines = to_toml(BASE[scene]).splitlines()
    headers = [i for i, line in enumerate(lines) if line.startswith("[")]
    pairs = [i for i, line in enumerate(lines) if " = " in line]
    strings = [i for i in pairs if lines[i].rstrip().endswith('"')]
    numbers = [i for i in pairs if re.fullmatch(r"[-+0-9.e]+", lines[i].split(" = ", 1)[1])]
    how = draw(
        st.sampled_from(
            ["header", "no_value", "dup_key", "dup_table", "open_string", "escape", "no_equals",
             "open_array", "number", "garbage", "inline", "header_and_key", "control"]
        )
    )  # fmt: skip
    where = draw(st.integers(0, len(lines)))
    if how == "header":
        i = draw(st.sampled_from(headers))
        lines[i] = lines[i][:-1] + draw(st.sampled_from(["", " ", "[", "x", "."]))
    elif how == "no_value":
        i = draw(st.sampled_from(pairs))
        lines[i] = lines[i].split("=", 1)[0] + "=" + draw(st.sampled_from(["", " ", "  # nothing"]))
    elif how == "dup_key":
        i = draw(st.sampled_from([p for p in pairs if p > headers[0]]))
        lines.insert(i + 1, lines[i].split(" = ", 1)[0] + " = " + draw(SCALAR))
    elif how == "dup_table":
        i = draw(st.sampled_from(headers))
        lines += ["", lines[i], "x_dup = 1"]
    elif how == "open_string":
        i = draw(st.sampled_from(strings))
        lines[i] = lines[i].rstrip()[:-1]
    elif how == "escape":
        i = draw(st.sampled_from(strings))
        lines[i] = lines[i][:-1] + "\\" + draw(st.sampled_from("qxz0 %!")) + '"'
    elif how == "no_equals":
        lines.insert(max(where, headers[0] + 1), draw(IDENT))
    elif how == "open_array":
        lines.insert(max(where, headers[0] + 1), "x_list = [" + ", ".join(draw(st.lists(INT, max_size=3))))
    elif how == "number":
        i = draw(st.sampled_from(numbers))
        lines[i] = lines[i].split(" = ", 1)[0] + " = " + draw(st.sampled_from(BAD_NUMBERS))
    elif how == "garbage":
        lines.insert(where, draw(st.text(st.sampled_from("[]{}=\"',.\\ab1"), min_size=1, max_size=8)))
    elif how == "inline":
        bad = draw(st.sampled_from(["{a = 1,}", "{a = 1\n}", "{a = 1 b = 2}", "{a}", "{= 1}"]))
        lines.insert(max(where, headers[0] + 1), f"x_table = {bad}")
    elif how == "header_and_key":
        i = draw(st.sampled_from(headers))
        lines[i] = lines[i] + " x = 1"
    else:
        i = draw(st.sampled_from(strings))
        lines[i] = lines[i][:-1] + draw(st.sampled_from(["\x00", "\x01", "\x1b", "\x7f", "\x08"])) + '"'
    text = "\n".join(lines) + "\n"
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return text
    assume(False)


@FUZZ
@given(text=malformed_toml())
def test_malformed_toml_files_are_refused(guard, text):
    f = _fresh(guard, "broken", ".toml")
    f.write_text(text, encoding="utf-8")
    assert_rejected(guard, str(f), [], "scene file", also=(str(f), "valid TOML"))


# ---------------------------------------------------------------- bitstrings
NOT_A_BIT = st.sampled_from(list("2389aoOxXIl-_.,|/#*+") + ["\uff10", "\u00b9", "\u0661", "\u2160"])
SEPARATOR = st.sampled_from([" ", "  ", "\t"])


@st.composite
def bad_bitstring(draw):
    """(columns, rows, bitstring) where the bitstring is invalid for that lattice, and how."""
    columns, rows = draw(st.integers(2, 7)), draw(st.integers(2, 4))
    lat = Lattice(columns, rows)
    sizes, n = lat.column_sizes, lat.n
    ends = set((lat.left | lat.right).nonzero()[0].tolist())
    bits = [("0" if g in ends else draw(st.sampled_from("01"))) for g in range(n)]

    def group(chars, sizes_):
        sep = draw(SEPARATOR)
        out, k = [], 0
        for s in sizes_:
            out.append("".join(chars[k : k + s]))
            k += s
        return sep.join(out)

    def any_grouping(chars):
        if len(chars) < 2 or draw(st.booleans()):
            return "".join(chars)
        cuts = sorted(draw(st.sets(st.integers(1, len(chars) - 1), min_size=1, max_size=len(chars) - 1)))
        edges = [0, *cuts, len(chars)]
        return group(chars, [b - a for a, b in itertools.pairwise(edges)])

    how = draw(st.sampled_from(["length", "chars", "end", "grouping"]))
    if how == "length":
        # From one bit: an empty assembly.config is the documented "every grain adhesive".
        m = draw(st.integers(1, n + 6).filter(lambda m: m != n))
        text = any_grouping([draw(st.sampled_from("01")) for _ in range(m)])
    elif how == "chars":
        bits[draw(st.integers(0, n - 1))] = draw(NOT_A_BIT)
        text = group(bits, sizes) if draw(st.booleans()) else "".join(bits)
    elif how == "end":
        bits[draw(st.sampled_from(sorted(ends)))] = "1"
        text = group(bits, sizes) if draw(st.booleans()) else "".join(bits)
    else:
        cuts = sorted(draw(st.sets(st.integers(1, n - 1), min_size=1, max_size=n - 1)))
        edges = [0, *cuts, n]
        grouping = [b - a for a, b in itertools.pairwise(edges)]
        assume(tuple(grouping) != sizes)
        text = group(bits, grouping)
    return columns, rows, text


def valid_bitstring(columns: int, rows: int):
    lat = Lattice(columns, rows)
    ends = lat.left | lat.right
    return st.lists(st.sampled_from("01"), min_size=lat.n, max_size=lat.n).map(
        lambda bs: format_config([I if (b == "1" and not ends[g]) else A for g, b in enumerate(bs)], lat)
    )


@FUZZ
@given(case=bad_bitstring(), data=st.data())
def test_bad_bitstrings_are_refused(guard, case, data):
    draw = data.draw
    columns, rows, text = case
    data_ = copy.deepcopy(BASE["strain"])
    data_["assembly"].update(columns=columns, rows=rows)
    if draw(st.booleans()):
        data_["assembly"]["config"] = text
        field = "assembly.config"
    else:
        good = draw(st.lists(valid_bitstring(columns, rows), max_size=2))
        data_["assembly"]["configs"] = [*good, text, *draw(st.lists(st.just("junk"), max_size=1))]
        field = f"assembly.configs[{len(good)}]"
    key = "config" if field == "assembly.config" else "configs"
    if draw(st.booleans()):
        value = tval(data_["assembly"][key])
        sets = [f"assembly.columns={columns}", f"assembly.rows={rows}", f"assembly.{key}={value}"]
        assert_rejected(guard, "strain", sets, field, also=(repr(text),))
    else:
        f = _fresh(guard, "bits", ".toml")
        f.write_text(to_toml(data_), encoding="utf-8")
        assert_rejected(guard, str(f), [], field, also=(repr(text), str(f)))


# --------------------------------------------------------------- malformed --set
VALUE_PATHS = [
    (section, key)
    for section, table in BASE["strain"].items()
    for key, value in table.items()
    if not isinstance(value, dict)
]
VALID_SETS = ["integrator.dt=1e-4", "protocol.settle=fire", "model.k_r=60", "protocol.strains=[0,1e-4]"]


@st.composite
def malformed_set(draw):
    """(--set items, the field the message must name, extra words it must hold)."""
    how = draw(st.sampled_from(["no_equals", "empty_key", "empty_part", "subkey", "section_value"]))
    literal = draw(SCALAR)
    if how == "no_equals":
        text = draw(st.text(st.characters(max_codepoint=0xFFFF, exclude_categories=("Cs",)), max_size=20))
        text = text.replace("=", "")
        assume(not text.startswith("-"))  # argparse would take it for an option
        bad, field, also = text, "--set", ()
    elif how == "empty_key":
        bad, field, also = f"{draw(st.sampled_from(['', ' ', '  ', chr(9)]))}={literal}", "--set", ()
    elif how == "empty_part":
        parts = draw(st.lists(IDENT, min_size=1, max_size=3))
        parts.insert(draw(st.integers(0, len(parts))), draw(st.sampled_from(["", " ", "\t"])))
        bad, field, also = f"{'.'.join(parts)}={literal}", "--set", ()
    elif how == "subkey":
        section, key = draw(st.sampled_from(VALUE_PATHS))
        subs = draw(st.lists(IDENT, min_size=1, max_size=3))
        bad = f"{section}.{key}.{'.'.join(subs)}={literal}"
        field, also = f"--set {section}.{key}.{'.'.join(subs)}", (f"'{key}' is a value",)
    else:
        section = draw(st.sampled_from(SECTION_NAMES))
        bad, field, also = f"{section}={draw(SCALAR | ANY_ARRAY)}", section, ()
    before = draw(st.lists(st.sampled_from(VALID_SETS), max_size=2, unique=True))
    return [*before, bad], field, also


@FUZZ
@given(case=malformed_set())
def test_malformed_set_items_are_refused(guard, case):
    sets, field, also = case
    assert_rejected(guard, "strain", sets, field, also=also)


# ------------------------------------------------------ explicit regressions
@pytest.mark.parametrize(
    "sets, field, words",
    [
        (["integrator.dtt=1e-4"], "integrator.dtt", "did you mean 'dt'"),
        (["modle.k_r=1"], "modle", "did you mean 'model'"),
        (["protocol.settel=fire"], "protocol.settel", "did you mean 'settle'"),
        (["integrator.dt=0"], "integrator.dt", "> 0"),
        (["integrator.dt=nan"], "integrator.dt", "finite"),
        (["integrator.dt=fast"], "integrator.dt", "a number"),
        (["model.mass=-1"], "model.mass", "> 0"),
        (["model.k1=-inf"], "model.k1", "finite"),
        (["model.b=[1,0,1]"], "model.b", "positive integers"),
        (["model.b=[1,1]"], "model.b", "one per grain type [b_A, b_E, b_I]"),
        (["assembly.columns=2.5"], "assembly.columns", "an integer"),
        (["protocol.strains=[]"], "protocol.strains", "non-empty"),
        (["protocol.strains=[-1]"], "protocol.strains", "> -1"),
        (["protocol.strains=[0,inf]"], "protocol.strains", "finite"),
        (["protocol.settle=MD"], "protocol.settle", "'md', 'fire', 'paper'"),
        (["protocol.kind=strian"], "protocol.kind", "strain"),
        (['assembly.config="000 10 100 10 000 01"'], "assembly.config", "end column"),
        (['assembly.config="000 10 100 10 000"'], "assembly.config", "15 bits"),
        (['assembly.config="000 10 120 10 000 00"'], "assembly.config", "only the characters"),
        (['assembly.config="00010 100 10 000 00"'], "assembly.config", "groups that are the columns"),
        (['assembly.configs=["000 00 000 00 000 00", "0"]'], "assembly.configs[1]", "15 bits"),
        (["integrator.dt"], "--set", "key=value"),
        (["=1"], "--set", "dotted field name"),
        (["model..k_r=1"], "--set", "dotted field name"),
        (["integrator.dt.x=1"], "--set integrator.dt.x", "'dt' is a value, not a section"),
        (["model=1"], "model", "a table"),
        (["protocol=[1]"], "protocol", "a table"),
    ],
)
def test_regressions(guard, sets, field, words):
    text = assert_rejected(guard, "strain", sets, field, also=(words,))
    if field.startswith(("integrator", "model", "protocol.", "assembly")):
        assert "strain.toml" in text


@pytest.mark.parametrize(
    "sets, field, words",
    [
        (["model.k1=0.01"], "model.k1", "0 for the collide scene"),  # refused by the protocol, before running
        (["model.k_v=100"], "model.k_v", "critical damping"),
        (["protocol.strains=[0, 1e-4]"], "protocol.strains", "not a field"),
        (["protocol.phases=0"], "protocol.phases", ">= 1"),
    ],
)
def test_collide_regressions(guard, sets, field, words):
    text = assert_rejected(guard, "collide", sets, field, also=(words,))
    assert "collide.toml" in text


def test_scene_name_and_path_errors(guard):
    assert_rejected(guard, "strian", [], "scene", also=("did you mean 'strain'",))
    assert_rejected(guard, str(guard / "missing.toml"), [], "scene", also=("an existing .toml file",))
    (guard / "folder.toml").mkdir()
    assert_rejected(guard, str(guard / "folder.toml"), [], "scene")
    f = guard / "unclosed.toml"
    f.write_text("[model\nk_r = 1\n")
    assert_rejected(guard, str(f), [], "scene file", also=("valid TOML", str(f)))


def test_set_without_any_item_is_an_argparse_error(guard):
    out_dir = _fresh(guard, "out")
    code, stdout, stderr = run_cli(["strain", "--out", str(out_dir), "--set"])
    assert code == 2 and "--set" in stderr and "Traceback" not in stderr
    assert not out_dir.exists()


# Known bugs, found by this fuzzing (see the report on issue 8). strict: when one is fixed its
# test passes, the run fails, and the xfail marker should be removed.
def bug(reason):
    return pytest.mark.xfail(strict=True, reason=reason)


@pytest.mark.parametrize("value", ["[1]", "{a = 1}"])
def test_bug_unhashable_protocol_kind(guard, value):
    assert_rejected(guard, "strain", [f"protocol.kind={value}"], "protocol.kind")


def test_bug_scene_file_not_utf8(guard):
    f = guard / "latin1.toml"
    f.write_bytes(b'[scene]\nname = "caf\xe9"\n')
    assert_rejected(guard, str(f), [], "scene file", also=(str(f),))


@pytest.mark.parametrize(
    "scene, item, field",
    [
        ("strain", "assembly.rows=1000000000000", "assembly.rows"),  # MemoryError in parse_config
        ("strain", "assembly.columns=1000000000000", "assembly.columns"),  # hangs building the lattice
        ("collide", "protocol.phases=100000000000000000000", "protocol.phases"),  # ValueError, np.arange
        ("strain", "protocol.t_final=1e308", "protocol.t_final"),  # OverflowError, ceil(inf)
        ("strain", "protocol.t_paper=1e308", "protocol.t_paper"),  # OverflowError with settle=paper
        ("strain", "integrator.dt=1e-300", "integrator.dt"),  # step count > int64: OverflowError
        ("strain", "protocol.chunk_steps=100000000000000000000", "protocol.chunk_steps"),  # Taichi TypeError
        ("strain", "protocol.check_every=100000000000000000000", "protocol.check_every"),  # Taichi TypeError
        ("strain", "backend.threads=100000000000000000000", "backend.threads"),  # Taichi TypeError at init
    ],
)
def test_bug_huge_values_pass_validation(scene, item, field):
    with pytest.raises(InputError) as err:
        config.load_scene(scene, [item])
    assert field in str(err.value)


# Taichi's ti.init (conftest has run it) sets flush-to-zero / denormals-are-zero on the calling
# thread, so in this process float("5e-324") == 0.0; no fuzz value above needs a subnormal to stay non-zero.
@bug("after backend.init a subnormal TOML number reads as 0.0 (FTZ/DAZ left on): threads = 5e-324 passes")
def test_bug_subnormal_reads_as_zero_after_taichi_init():
    with pytest.raises(InputError, match="backend.threads"):
        config.load_scene("strain", ["backend.threads=5e-324"])


@pytest.mark.parametrize("strains", ["[0]", "[1e-4, 1e-4]"])
def test_bug_one_distinct_strain_is_refused_after_the_run(guard, strains):
    # The guard turns "refused after simulating" into a failure; the fix is a check in validation.
    assert_rejected(guard, "strain", [f"protocol.strains={strains}"], "protocol.strains", also=("two distinct",))


def test_bug_bitstring_not_checked_by_load_scene():
    with pytest.raises(InputError, match="assembly.config"):
        config.load_scene("strain", ['assembly.config="000 10 100 10 000 01"'])


def test_bug_unwritable_out_dir(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    p = subprocess.run(
        [sys.executable, "-m", "taigran.scene", "strain", "--quiet", "--out", str(blocker / "out"),
         "--set", "protocol.settle=paper", "protocol.t_paper=0.01", "protocol.strains=[0, 1e-4]",
         "output.plot=false"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 2 and "Traceback" not in p.stderr and "--out" in p.stderr, p.stderr
