"""The documentation pages written from the code, so that they cannot drift from it.

``scenes_page()`` reads the shipped scene files (``taigran.config.scene_files``) and the section
dataclasses with their validators (``taigran.config``, ``taigran.model``, each protocol's section in
``taigran.protocols``); ``cli_page()`` prints the argparse help of the three commands. The mkdocs hook
(``docs/hooks.py``) adds both to the site at build time; ``python docs/gen_pages.py DIR`` writes them to
DIR to read them without mkdocs.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import os
import sys
import textwrap
import tokenize
import typing

GENERATED = {"scenes.md": "scenes_page", "cli.md": "cli_page"}
VALIDATOR_HELPERS = {"choice", "at_least", "at_most", "positive"}  # taigran.validators


# ------------------------------------------------------------------ source reading
def _comments(source: str) -> dict[int, str]:
    """Line number (1-based, in ``source``) -> the comment on that line, without its '#'."""
    out = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            text = tok.string.lstrip("#").strip()
            if not text.startswith("fmt:") and not text.startswith("noqa"):
                out[tok.start[0]] = text
    return out


def _class_source(cls) -> tuple[str, ast.ClassDef]:
    source = textwrap.dedent(inspect.getsource(cls))
    return source, ast.parse(source).body[0]


def field_notes(cls) -> dict[str, str]:
    """Each field's note: the comment lines just above it and the comment at the end of its line."""
    notes: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        source, node = _class_source(klass)
        comments = _comments(source)
        for stmt in node.body:
            if not isinstance(stmt, ast.AnnAssign) or not isinstance(stmt.target, ast.Name):
                continue
            above, line = [], stmt.lineno - 1
            while line in comments and not source.splitlines()[line - 1].strip().startswith(("@", "def")):
                if not source.splitlines()[line - 1].lstrip().startswith("#"):
                    break
                above.insert(0, comments[line])
                line -= 1
            trailing = comments.get(stmt.end_lineno, "")
            text = " ".join([*above, trailing]).strip()
            if text or stmt.target.id not in notes:
                notes[stmt.target.id] = text
    return notes


def _literal(node: ast.AST, namespace: dict) -> object:
    """The value of a constant expression or an f-string over module constants; None if it needs locals."""
    try:
        return eval(compile(ast.Expression(node), "<validator>", "eval"), dict(namespace))  # noqa: S307
    except Exception:  # noqa: BLE001 - a message built from the values at hand: not shown
        return None


def validator_rules(functions, namespace: dict) -> dict[str, list[str]]:
    """Field name -> what its validators accept, read from their source: the ``choice`` / ``at_least``
    / ``at_most`` / ``positive`` calls (also inside a loop over field names) and every
    ``InputError("section.field", value, "what is valid")`` whose message needs no local value."""
    rules: dict[str, list[str]] = {}

    def add(name: str, text: str) -> None:
        if text not in rules.setdefault(name, []):
            rules[name].append(text)

    for fn in functions:
        tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
        loops: dict[str, list[str]] = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.For) and isinstance(node.target, ast.Name):
                names = _literal(node.iter, namespace)
                if isinstance(names, tuple) and all(isinstance(n, str) for n in names):
                    loops[node.target.id] = list(names)
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Name):
                continue
            fname = node.func.id
            if fname in VALIDATOR_HELPERS and len(node.args) >= 3:
                arg = node.args[1]
                names = [arg.value] if isinstance(arg, ast.Constant) else loops.get(getattr(arg, "id", ""), [])
                bound = _literal(node.args[2], namespace) if fname != "positive" else None
                for name in names:
                    if fname == "choice" and isinstance(bound, tuple):
                        add(name, "one of " + ", ".join(f"`{o!r}`" for o in bound))
                    elif fname == "at_least" and bound is not None:
                        add(name, f">= {bound:,}" if isinstance(bound, int) else f">= {bound}")
                    elif fname == "at_most" and bound is not None:
                        add(name, f"<= {bound:,}" if isinstance(bound, int) else f"<= {bound}")
                    elif fname == "positive":
                        add(name, "> 0")
            elif fname == "InputError" and len(node.args) >= 3 and isinstance(node.args[0], ast.Constant):
                where = str(node.args[0].value)
                valid = _literal(node.args[2], namespace)
                if "." in where and isinstance(valid, str):
                    add(where.split(".", 1)[1], valid)
    return rules


# ------------------------------------------------------------------ the scenes page
def _type_name(tp) -> str:
    from taigran import config

    return config._type_name(tp)


def _default(f: dataclasses.Field) -> object:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _toml(value: object) -> str:
    from taigran import config

    if value is None:
        return "unset"
    if isinstance(value, tuple):
        value = list(value)
    return config._toml_value(value)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def section_table(cls, validators, namespace: dict, skip: tuple[str, ...] = ()) -> str:
    """A markdown table of a section's fields: type, default, what is valid, the source's note."""
    hints = typing.get_type_hints(cls)
    notes = field_notes(cls)
    rules = validator_rules(validators, namespace)
    rows = ["| field | type | default | valid | note |", "|---|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        valid = "; ".join(rules.get(f.name, []))
        rows.append(
            f"| `{f.name}` | {_cell(_type_name(hints[f.name]))} | `{_cell(_toml(_default(f)))}` "
            f"| {_cell(valid)} | {_cell(notes.get(f.name, ''))} |"
        )
    return "\n".join(rows)


def _own_doc(cls) -> str:
    """The class's own docstring; not the signature @dataclass writes for a class without one."""
    doc = cls.__dict__.get("__doc__") or ""
    return "" if doc.startswith(f"{cls.__name__}(") else inspect.cleandoc(doc)


def _validators(cls) -> list:
    """The section's own checks (``validate``, ``validate_scene`` along its bases)."""
    out = []
    for klass in cls.__mro__:
        for name in ("validate", "validate_scene"):
            fn = klass.__dict__.get(name)
            if fn is not None:
                out.append(fn)
    return out


def scenes_page() -> str:
    import taigran
    from taigran import config, model
    from taigran.protocols import PROTOCOLS

    files = config.scene_files()
    L = [
        "# Scenes",
        "",
        "<!-- Generated by docs/gen_pages.py from scenes/*.toml, taigran/config.py and taigran/protocols/:"
        " edit those, not this page. -->",
        "",
        "A scene file is one TOML file that describes a whole run: `[scene]`, `[backend]`, `[model]`, "
        "`[integrator]`, `[assembly]`, `[protocol]` and `[output]`. Only `[protocol]` with its `kind` is "
        "required; every other field has the default listed under [Sections](#sections). Run one with "
        "`python -m taigran.scene NAME` (a shipped scene below, or a path to a `.toml` file) and override any "
        "field by its dotted name: `--set section.field=value`, the value read as TOML "
        "([Command line](cli.md)).",
        "",
        "## Shipped scenes",
        "",
        "| scene | protocol | batch | what it does |",
        "|---|---|---|---|",
    ]
    scenes = {}
    for name, path in files.items():
        scene = taigran.load_scene(name)
        scenes[name] = (scene, path)
        shape = scene.protocol.batch_shape(scene)
        batch = f"{shape[0]:,} x {shape[1]:,} grains" if shape else ""
        L.append(
            f"| [`{name}`](#scene-{name}) | `{scene.protocol.kind}` | {batch} | {_cell(scene.scene.description)} |"
        )
    L += ["", "*batch*: systems x grains per system, as the run builds it (`ProtocolSection.batch_shape`).", ""]
    for name, (scene, path) in scenes.items():
        text = path.read_text()
        L += [
            f"### {name} {{ #scene-{name} }}",
            "",
            scene.scene.description,
            "",
            "```bash",
            f"python -m taigran.scene {name}",
            "```",
            "",
            f"Protocol `{scene.protocol.kind}` ([its section](#protocol-{scene.protocol.kind})); the file, "
            f"`scenes/{name}.toml`:",
            "",
            f'??? note "scenes/{name}.toml"',
            "",
            "    ```toml",
            *[f"    {line}".rstrip() for line in text.splitlines()],
            "    ```",
            "",
        ]
    L += [
        "## Sections",
        "",
        "Every field with its type, its default (unset: no value), what the loader accepts and the note "
        "beside it in the source. A value outside what is valid stops the run before any work with one line "
        "naming the file, the field, the value and what is valid (exit status 2). Checks that involve other "
        "sections (step counts over `integrator.dt`, bitstrings against the lattice) are in the protocols' "
        "`validate_scene`.",
        "",
    ]
    cfg_ns = vars(config)
    for section, cls in config.SECTIONS.items():
        if cls is model.Model:
            validators = [
                model.validate_model,
                model._validate_tangential,
                model._validate_rolling,
                model._check_slider,
                model._check_number,
            ]
            ns = vars(model)
        else:
            validators, ns = _validators(cls), cfg_ns
        doc = _own_doc(cls)
        L += [f"### [{section}] {{ #section-{section} }}", ""]
        if doc:
            L += [doc, ""]
        L += [section_table(cls, validators, ns), ""]
    L += [
        "### [protocol] { #section-protocol }",
        "",
        "`kind` picks the protocol (`taigran.protocols.PROTOCOLS`); each declares its own fields.",
        "",
    ]
    for kind, spec in PROTOCOLS.items():
        cls = spec.section
        ns = vars(sys.modules[cls.__module__])
        doc = _own_doc(cls)
        users = ", ".join(f"`{n}`" for n, (s, _) in scenes.items() if s.protocol.kind == kind) or "none"
        L += [f'#### kind = "{kind}" {{ #protocol-{kind} }}', ""]
        if doc:
            L += [doc, ""]
        L += [f"`{cls.__module__}.{cls.__name__}`; shipped scenes: {users}.", ""]
        L += [section_table(cls, _validators(cls), ns, skip=("kind",)), ""]
    return "\n".join(L) + "\n"


# ------------------------------------------------------------------ the command-line page
def _help(parser) -> str:
    return parser.format_help().rstrip()


def _options_table(parser) -> str:
    rows = ["| option | meaning |", "|---|---|"]
    for action in parser._actions:
        if not action.option_strings or action.help == "==SUPPRESS==":
            continue
        flags = ", ".join(action.option_strings)
        if action.metavar or action.nargs != 0:
            flags += f" {action.metavar or action.dest.upper()}"
        choices = f" (one of {', '.join(map(str, action.choices))})" if action.choices else ""
        try:
            text = (action.help or "") % vars(action)  # argparse's own %(default)s and the like
        except (KeyError, TypeError, ValueError):
            text = action.help or ""
        rows.append(f"| `{flags}` | {_cell(text)}{choices} |")
    return "\n".join(rows)


def cli_page() -> str:
    from taigran import report, scene
    from taigran.sweep import cli

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal: the same page on every machine
    try:
        run, sweep, rep = scene.build_parser(), cli.build_parser(), report.build_parser()
        parts = [
            "# Command line",
            "",
            "<!-- Generated by docs/gen_pages.py from the argparse parsers (taigran.scene.build_parser,"
            " taigran.sweep.cli.build_parser, taigran.report.build_parser): edit those, not this page. -->",
            "",
            "Three commands; each stops on bad input with one line and exit status 2, before any work. "
            "`taigran` (installed with the package) is `python -m taigran.scene`.",
            "",
            "## python -m taigran.scene",
            "",
            "Runs one scene ([Scenes](scenes.md)). Exit status: 0 done, 2 bad input, 3 the simulation "
            "diverged, 130 interrupted (`--resume DIR` continues it).",
            "",
            _options_table(run),
            "",
            "```text",
            "$ python -m taigran.scene --help",
            _help(run),
            "```",
            "",
            "## python -m taigran.sweep",
            "",
            "Runs a scene over grids of values ([Sweeps and clusters](sweeps.md)).",
            "",
            _options_table(sweep),
            "",
            "```text",
            "$ python -m taigran.sweep --help",
            _help(sweep),
            "```",
            "",
            "## python -m taigran.report",
            "",
            "Runs the reproduction scenes and writes [the reproduction report](REPRODUCTION.md).",
            "",
            _options_table(rep),
            "",
            "```text",
            "$ python -m taigran.report --help",
            _help(rep),
            "```",
            "",
        ]
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(parts)


def pages() -> dict[str, str]:
    """Every generated page: its path under docs/ -> its text."""
    return {path: globals()[fn]() for path, fn in GENERATED.items()}


if __name__ == "__main__":
    from pathlib import Path

    out = Path(sys.argv[1] if len(sys.argv) > 1 else "site-generated")
    out.mkdir(parents=True, exist_ok=True)
    for path, text in pages().items():
        (out / path).write_text(text)
        print(out / path)
