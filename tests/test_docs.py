"""The README and the docs pages against the code: they cannot drift.

- every marked example (tests/doc_examples.py) runs and prints what its page shows, with times,
  dates and paths masked; ``python tests/doc_examples.py --update`` refreshes the pages from real runs;
- every other taigran command shown in a code block is accepted by its parser and its scene loads;
- the requirements line is pyproject's dependencies; the README's scene table is the scenes' own
  descriptions; behaviours the pages state name the test that proves them, and that test exists;
- the generated pages (docs/gen_pages.py) hold every scene, field and option.
"""

from __future__ import annotations

import ast
import re
import shlex
import sys
import tomllib
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import doc_examples  # noqa: E402 - after its folder is on the path

ROOT = doc_examples.ROOT
README = ROOT / "README.md"
EXAMPLES = doc_examples.examples()


def _text(name: str) -> str:
    return (ROOT / name).read_text()


def _flat(text: str) -> str:
    """Prose with its line breaks and runs of spaces folded, so a sentence may wrap anywhere."""
    return re.sub(r"\s+", " ", text)


# ------------------------------------------------------------------ the marked examples
@pytest.fixture(scope="module")
def outputs() -> dict[str, str]:
    return doc_examples.run_all(EXAMPLES)


@pytest.mark.parametrize("example", EXAMPLES, ids=[e.id for e in EXAMPLES])
def test_every_marked_example_prints_what_its_page_shows(example, outputs):
    shown, real = doc_examples.mask(example.expected), doc_examples.mask(outputs[example.id])
    assert real, f"{example.id}: the example printed nothing"
    assert shown == real, f"{example.id} drifted; refresh it with: python tests/doc_examples.py --update"


def test_the_mask_hides_what_varies_and_nothing_else():
    a = "strain (settling): 0/6 systems done, step 1, 2.8 s\nY1 = 41.4725\n"
    a += "wall time 7.48 s on cpu; results in runs/strain-20261223-151026/"
    b = "Y1 = 41.4725\nwall time 0.96 s on cpu; results in runs/strain-20270101-000000/"
    assert doc_examples.mask(a) == doc_examples.mask(b)
    assert doc_examples.mask(b) != doc_examples.mask(b.replace("41.4725", "41.4726"))


def _examples_running(page: Path, command: str) -> list[doc_examples.Example]:
    return [e for e in EXAMPLES if e.path == page and e.kind == "console" and command in e.commands]


def test_the_main_job_and_its_output_are_on_the_front_page_and_the_quick_start():
    """Drift (a): the strain sample output is the real run's (a marked example), on both pages."""
    for page in (README, ROOT / "docs" / "quickstart.md"):
        (example,) = _examples_running(page, "python -m taigran.scene strain")
        assert "Y1 = " in example.expected and "wall time" in example.expected


def test_the_frames_example_counts_the_frames_the_scene_makes():
    """Drift (b): --frames with a frame every M steps over t_final draws t_final / dt / M frames of the
    MD settle, the first at t = dt M (not t = 0); the page says so, and its total is the real run's."""
    import taigran

    page = ROOT / "docs" / "quickstart.md"
    (example,) = [e for e in EXAMPLES if e.path == page and any("--frames frames " in c for c in e.commands)]
    words = shlex.split(example.commands[0].split(">")[0])
    every = int(words[words.index("--frame-every") + 1])
    overrides = [w for w in words[words.index("--set") + 1 :] if "=" in w and not w.startswith("--")]
    scene = taigran.load_scene("strain", overrides)
    md_frames = round(scene.protocol.t_final / scene.integrator.dt) // every
    total = int(example.expected.splitlines()[-1])  # ls | wc -l, from the real run
    prose = _flat(page.read_text())
    assert f"{every} steps gives {md_frames} frames of it, at t = {every * scene.integrator.dt:g}, " in prose
    assert f"{scene.protocol.t_final:g}; the systems have not settled by then, so the last frame" in prose
    assert '"(running)"' in prose
    assert f": {total} frames in all" in prose if total != md_frames else f"{md_frames} frames" in prose


def test_the_requirements_listed_are_pyprojects_dependencies():
    """Drift (c): the requirements line names exactly pyproject's dependencies (pyevtk was missing)."""
    project = tomllib.loads(_text("pyproject.toml"))["project"]
    wanted = {re.split(r"[<>=!~\[ ]", d)[0].lower() for d in project["dependencies"]}
    python = project["requires-python"].split("#")[0].strip().replace(">=", ">= ")
    for page in (README, ROOT / "docs" / "quickstart.md"):
        (line,) = [ln for ln in page.read_text().splitlines() if ln.startswith("Requirements:")]
        listed = line.split(":", 1)[1].split("(")[0]
        names = {re.split(r"[ >=<]", w.strip())[0].lower() for w in listed.split(",") if w.strip()}
        assert names - {"python"} == wanted, f"{page.name}: {line}"
        assert f"Python {python}" in line


# Behaviours other code owns, stated in the docs: the sentence, and the test that proves it. The
# sentence must be on the page, and the test it names must exist (test_every_test_the_docs_name_exists).
CLAIMS = {
    "d: Ctrl-C or SIGTERM stops a sweep with workers: exit 130, the line, rerun to finish": (
        "docs/sweeps.md",
        "Ctrl-C or SIGTERM stops a sweep, with or without Dask workers: the workers are stopped, the finished "
        "points are kept, and the command exits 130 with the line `taigran: interrupted: N of M points complete "
        "in ROOT/; rerun the same command to finish`",
        "tests/test_sweep_edges.py::test_ctrl_c_stops_a_sweep_with_workers_and_a_rerun_finishes_it",
    ),
    "e: a rerun does not run a diverged point again, in every protocol": (
        "docs/sweeps.md",
        "A point whose simulation diverged is complete, in every protocol (also one that diverges before it has "
        "any result, as collide and pull can): its numbers are null, its row's status is `diverged`, the command "
        "exits 3, and a rerun does not run a diverged point again",
        "tests/test_sweep_edges.py::test_a_diverged_point_is_not_run_again",
    ),
    "f: in a pipe, one progress line at most every 5 s, however many stages": (
        "docs/robustness.md",
        "in a pipe or a log, plain lines, at most one every 5 s, besides each compiled stage's start, its first "
        "stepping line and its end, and the run's last line, however many stages a run has",
        "tests/test_run_edges.py::test_progress_in_a_pipe_holds_its_rate_through_hundreds_of_short_drives",
    ),
    "g: a plot that cannot be written is a warning, the run stands": (
        "docs/robustness.md",
        "A plot that cannot be written (a full disk, `ulimit -f`) is a warning naming the file: the run exits 0 "
        "and its data stands",
        "tests/test_run_edges.py::test_a_plot_past_the_file_size_limit_is_a_warning_and_the_run_stands",
    ),
    "h: an edited scene.toml is refused on --resume": (
        "docs/robustness.md",
        "and so is a scene edited in `results.json` or in `scene.toml`, with one line naming the file and the "
        "fields edited",
        "tests/test_run_edges.py::test_a_fresh_scene_toml_resumes_and_an_edited_one_is_refused_naming_it_and_the_fields",
    ),
}


@pytest.mark.parametrize("claim", CLAIMS, ids=[c.split(":")[0] for c in CLAIMS])
def test_stated_behaviours_name_the_tests_that_prove_them(claim):
    page, sentence, test = CLAIMS[claim]
    text = _flat(_text(page))
    assert sentence in text, f"{page} no longer says: {sentence}"
    at = text.index(sentence) + len(sentence)
    assert f"`{test}`" in text[at : at + 400], f"{page}: the sentence does not name {test}"
    assert _test_exists(test), f"{test} does not exist"


def _test_exists(ref: str) -> bool:
    path, _, name = ref.partition("::")
    file = ROOT / path
    if not file.is_file():
        return False
    tree = ast.parse(file.read_text())
    return any(isinstance(n, ast.FunctionDef) and n.name == name for n in ast.walk(tree))


def test_every_test_the_docs_name_exists():
    refs = {m for p in doc_examples.pages() for m in re.findall(r"tests/\w+\.py::\w+", p.read_text())}
    assert refs, "the docs name no test"
    assert [r for r in sorted(refs) if not _test_exists(r)] == []
    files = {m for p in doc_examples.pages() for m in re.findall(r"`(tests/\w+\.py)`", p.read_text())}
    assert [f for f in sorted(files) if not (ROOT / f).is_file()] == []


# ------------------------------------------------------------------ every command shown
def _shown_commands() -> list[tuple[str, str]]:
    """(page:line, command) for every taigran or benchmarks command in a code block of a page."""
    found = []
    for page in doc_examples.pages():
        lines, k, block = page.read_text().splitlines(), 0, None
        while k < len(lines):
            line = lines[k]
            if line.strip().startswith("```"):
                block = None if block is not None else line.strip().lstrip("`")
                k += 1
                continue
            if block in ("bash", "console", ""):
                start = k
                cmd = line[2:] if block == "console" and line.startswith("$ ") else line
                if block == "console" and not line.startswith("$ "):
                    k += 1
                    continue
                while cmd.rstrip().endswith("\\") and k + 1 < len(lines):
                    k += 1
                    cmd = cmd.rstrip()[:-1] + " " + lines[k].strip()
                if not re.search(r"(^|&& |; )(python -m taigran\.|taigran |python benchmarks/)", cmd.strip()):
                    k += 1
                    continue
                words = shlex.split(cmd, comments=True)
                for part in _segments(words):
                    if part[:3] == ["python", "-m", "taigran.scene"] or part[:1] == ["taigran"]:
                        found.append((f"{page.relative_to(ROOT)}:{start + 1}", part))
                    elif part[:3] in (["python", "-m", "taigran.sweep"], ["python", "-m", "taigran.report"]):
                        found.append((f"{page.relative_to(ROOT)}:{start + 1}", part))
                    elif part[:1] == ["python"] and len(part) > 1 and part[1].startswith("benchmarks/"):
                        found.append((f"{page.relative_to(ROOT)}:{start + 1}", part))
            k += 1
    return found


def _segments(words: list[str]) -> list[list[str]]:
    """The simple commands of a shell line (split at &&, ;, |; a redirection ends its command)."""
    parts, cur = [], []
    for w in words:
        if w in ("&&", ";", "|", "||"):
            parts.append(cur)
            cur = []
        elif w.startswith(">") or w.startswith("2>"):
            cur.append("\0")
        else:
            cur.append(w)
    parts.append(cur)
    return [[w for w in p[: p.index("\0")] if w] if "\0" in p else p for p in parts if p]


# The marked examples' commands run for real (a bad-input example among them): not here.
_RUN = {(str(e.path.relative_to(ROOT)), e.line + k) for e in EXAMPLES for k in range(len(e.expected.splitlines()) + 1)}
SHOWN = [(w, c) for w, c in _shown_commands() if (w.rsplit(":", 1)[0], int(w.rsplit(":", 1)[1])) not in _RUN]


@pytest.mark.parametrize("where, words", SHOWN, ids=[f"{w}:{' '.join(c[:4])}" for w, c in SHOWN])
def test_every_command_shown_is_accepted(where, words):
    """Each command's options parse and its scene (with every override) loads: no option or field
    named in the docs is gone or renamed. Nothing runs."""
    import taigran
    from taigran import scene as scene_cli
    from taigran.sweep import cli as sweep_cli
    from taigran.sweep import points

    args = words[3:] if words[0] == "python" else words[1:]
    if words[1:3] == ["-m", "taigran.report"]:
        from taigran import report

        report.build_parser().parse_args(args)  # an unknown option exits 2
        return
    if words[0] == "python" and words[1].startswith("benchmarks/"):
        script = ROOT / words[1]
        assert script.is_file(), f"{where}: {words[1]} does not exist"
        source = script.read_text()
        for flag in (w for w in words[2:] if w.startswith("--")):
            assert f'"{flag}"' in source, f"{where}: {words[1]} has no option {flag}"
        return
    if words[:3] == ["python", "-m", "taigran.sweep"]:
        ns = sweep_cli.build_parser().parse_args(args)
        sweep_cli._scene_after_set(ns)
        sweep_cli.check_options(ns)
        spec = sweep_cli.spec_from_args(ns)
        first = {k: v[0] for k, v in spec.grid.items()}
        points.resolve(spec, first)
        return
    ns = scene_cli.build_parser().parse_args(args)
    scene_cli._name_after_set(ns)
    if ns.list or ns.resume:
        return
    overrides = list(ns.overrides)
    for flag in ("arch", "precision", "threads"):
        if getattr(ns, flag) is not None:
            overrides.append(f"backend.{flag}={getattr(ns, flag)!r}".replace("'", '"'))
    scene = taigran.load_scene(ns.name, overrides)
    if (ns.frames or ns.gui or ns.traj) and ns.system:  # the run refuses a --system beyond its batch (exit 2)
        systems = scene.protocol.batch_shape(scene)[0]
        assert ns.system < systems, f"{where}: --system {ns.system}, but this run has {systems} systems"


def test_the_commands_shown_are_found():
    """The command scan above sees the pages' commands (a broken scan would pass vacuously)."""
    kinds = {tuple(w[:3]) if w[0] == "python" and w[1] == "-m" else (w[0],) for _, w in SHOWN}
    assert {("python", "-m", "taigran.scene"), ("python", "-m", "taigran.sweep")} <= kinds
    assert len(SHOWN) >= 20


# ------------------------------------------------------------------ the front page
def test_the_readme_is_a_front_page_whose_test_command_ci_runs():
    text = README.read_text()
    assert len(text.splitlines()) <= 150
    first = re.search(r"```bash\n(.*?)```", text, re.S).group(1).splitlines()
    assert first[0].split("#")[0].strip() == "pip install -e . && python -m taigran.scene strain"
    test_command = first[1].split("#")[0].strip()
    assert test_command == "pip install -e '.[test]' && python -m pytest -q"
    ci = _text(".ci/run").splitlines()
    assert test_command in ci, ".ci/run must run the README's test command, exactly"
    assert "mkdocs build --strict" in _text(".ci/run")


def test_the_readme_lists_every_scene_with_its_own_description():
    from taigran import config

    rows = re.findall(r"^\| \[`(\w+)`\]\(scenes/(\w+)\.toml\) \| (.*) \|$", README.read_text(), re.M)
    assert [(n, d) for n, f, d in rows] == list(config.scene_descriptions().items())
    assert all(n == f for n, f, _ in rows)


def test_the_readme_says_how_long_the_suite_takes():
    text = README.read_text()
    assert "<!-- suite time:" in text
    assert re.search(r"The tests take about \d+ minutes on 2 cores \(\d+:\d\d in a fresh clone, ", text)


# ------------------------------------------------------------------ the site
def _gen_pages():
    sys.path.insert(0, str(ROOT / "docs"))
    import gen_pages

    return gen_pages


def test_the_scenes_page_has_every_scene_every_section_and_every_field():
    import dataclasses

    from taigran import config
    from taigran.protocols import PROTOCOLS

    page = _gen_pages().scenes_page()
    for name in config.scene_names():
        assert f"{{ #scene-{name} }}" in page
        assert config.resolve_scene_path(name).read_text().splitlines()[-1].strip() in page
    for section, cls in config.SECTIONS.items():
        assert f"### [{section}]" in page
        for f in dataclasses.fields(cls):
            assert f"| `{f.name}` |" in page
    for kind, spec in PROTOCOLS.items():
        assert f'#### kind = "{kind}"' in page
        for f in dataclasses.fields(spec.section):
            assert f.name == "kind" or f"| `{f.name}` |" in page


def test_the_scenes_page_reads_the_valid_values_from_the_validators():
    page = _gen_pages().scenes_page()
    settle = "| `settle` | a string | `\"md\"` | one of `'md'`, `'fire'`, `'paper'`; \"md\" or \"paper\" with a"
    assert settle in page
    assert "| `arch` | a string | `\"cpu\"` | one of `'cpu'`, `'cuda'`, `'vulkan'`, `'auto'` |" in page


def test_the_cli_page_has_every_option_of_the_three_commands():
    from taigran import scene
    from taigran.sweep import cli

    page = _gen_pages().cli_page()
    for parser in (scene.build_parser(), cli.build_parser()):
        for action in parser._actions:
            for flag in action.option_strings:
                assert flag in page
    assert "$ python -m taigran.report --help" in page and "--runs" in page


def test_the_site_config_lists_every_page_and_the_docs_extra_installs_its_builders():
    nav = _text("mkdocs.yml")
    pages = {p.name for p in (ROOT / "docs").glob("*.md")} | set(_gen_pages().GENERATED)
    listed = set(re.findall(r"([\w.-]+\.md)\s*$", nav, re.M))
    assert listed == pages
    extra = tomllib.loads(_text("pyproject.toml"))["project"]["optional-dependencies"]["docs"]
    names = {re.split(r"[<>=!~ ]", d)[0] for d in extra}
    assert {"mkdocs", "mkdocs-material", "mkdocstrings[python]"} <= names


def test_the_readmes_links_resolve():
    """mkdocs checks the site's links; the README is outside it, so its links are checked here."""
    links = re.findall(r"\]\(([^)\s]+)\)", README.read_text())
    local = [link.split("#")[0] for link in links if not re.match(r"\w+://", link)]
    assert local and [link for link in local if not (ROOT / link).exists()] == []
