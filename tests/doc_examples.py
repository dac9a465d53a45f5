"""The marked examples of the README and the docs pages: find them, run them, compare, refresh.

A marked example is the comment ``<!-- example -->`` on the line before a fenced block:

- a ``console`` block of ``$ command`` lines, each followed by its output (stdout and stderr as a
  pipe gets them); a command may go on over lines ending in ``\\``;
- a ``python`` block, followed (after a blank line) by a ``text`` block with what it prints.

The commands run with bash in a fresh temporary folder (one per example, shared by its commands),
the Python with ``python -`` there. Before comparing, what varies by machine and moment is masked
(``mask``): times in seconds, run-folder dates, pids, and the progress lines a run prints at most
every 5 s; the checkout's path is shown relative to it. The outputs are never typed:
``python tests/doc_examples.py --update`` runs every example and writes its real output into the page;
without ``--update`` it only compares, as tests/test_docs.py does.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MARKER = "<!-- example -->"
GENERATED_PAGES = ("scenes.md", "cli.md")  # written by docs/gen_pages.py at build time, not files
TIMEOUT_S = 120


def pages() -> list[Path]:
    """The README and every hand-written docs page (not the generated reproduction report)."""
    docs = sorted(p for p in (ROOT / "docs").glob("*.md") if p.name != "REPRODUCTION.md")
    return [ROOT / "README.md", *docs]


@dataclass
class Example:
    path: Path
    line: int  # 1-based line of the opening fence
    kind: str  # "console" or "python"
    commands: list[str] = field(default_factory=list)  # console: the commands; python: one, the code
    expected: str = ""  # the output shown
    span: tuple[int, int] = (0, 0)  # 0-based [start, end) of the output lines in the page

    @property
    def id(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def _fence_end(lines: list[str], start: int) -> int:
    """Index of the closing fence of the block opened at ``start``."""
    fence = re.match(r"\s*(`{3,})", lines[start]).group(1)
    for k in range(start + 1, len(lines)):
        if lines[k].strip() == fence:
            return k
    raise ValueError(f"unclosed code block at line {start + 1}")


def _console(block: list[str]) -> tuple[list[str], str]:
    """The commands of a console block and its output, as one text with each command's '$' line."""
    commands, k = [], 0
    while k < len(block):
        if block[k].startswith("$ "):
            cmd = block[k][2:]
            while cmd.endswith("\\") and k + 1 < len(block):
                k += 1
                cmd = cmd[:-1] + "\n" + block[k]
            commands.append(cmd)
        k += 1
    return commands, "\n".join(block)


def find(path: Path) -> list[Example]:
    lines = path.read_text().splitlines()
    found, k = [], 0
    while k < len(lines):
        if lines[k].strip() != MARKER:
            k += 1
            continue
        start = k + 1
        lang = lines[start].strip().lstrip("`")
        end = _fence_end(lines, start)
        if lang == "console":
            commands, text = _console(lines[start + 1 : end])
            found.append(Example(path, start + 1, "console", commands, text, (start + 1, end)))
        elif lang == "python":
            code = "\n".join(lines[start + 1 : end])
            out_start = end + 1
            while out_start < len(lines) and not lines[out_start].strip():
                out_start += 1
            if out_start >= len(lines) or lines[out_start].strip() != "```text":
                raise ValueError(f"{path}:{start + 1}: a python example needs a ```text block of its output after it")
            out_end = _fence_end(lines, out_start)
            text = "\n".join(lines[out_start + 1 : out_end])
            found.append(Example(path, start + 1, "python", [code], text, (out_start + 1, out_end)))
            end = out_end
        else:
            raise ValueError(f"{path}:{start + 1}: {MARKER} before a {lang or 'plain'} block (console or python)")
        k = end + 1
    return found


def examples() -> list[Example]:
    return [e for p in pages() for e in find(p)]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(TI_SKIP_VERSION_CHECK="ON", PYTHONUNBUFFERED="1", COLUMNS="100", LC_ALL="C.UTF-8")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH", "")]))
    env.pop("TAIGRAN_RESCUE_DIR", None)
    return env


def _run_one(args: list[str], cwd: str, stdin: str | None = None) -> str:
    proc = subprocess.run(args, cwd=cwd, env=_env(), input=stdin, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=TIMEOUT_S)  # fmt: skip
    # The checkout's own path (in messages naming a shipped scene file) shown relative to it.
    out = proc.stdout.replace(f"{ROOT}/", "").rstrip("\n")
    if proc.returncode:
        out += f"\n[exit status {proc.returncode}]"
    return out


def run(example: Example) -> str:
    """The example's real output, in the form the page shows it."""
    with tempfile.TemporaryDirectory(prefix="taigran-doc-") as cwd:
        if example.kind == "python":
            return _run_one([sys.executable, "-"], cwd, stdin=example.commands[0] + "\n")
        parts = []
        for cmd in example.commands:
            parts.append("$ " + "\\\n".join(cmd.split("\n")))  # as the page shows it, over its lines
            out = _run_one(["bash", "-c", cmd.replace("\n", " ")], cwd)
            if out:
                parts.append(out)
        return "\n".join(parts)


def run_all(todo: list[Example], workers: int = 2) -> dict[str, str]:
    """Every example's output, two at a time (a run is mostly one core compiling or stepping); an
    example shown on two pages (the README's main job and the quick start's) runs once."""
    unique = {(e.kind, tuple(e.commands)): e for e in todo}
    with ThreadPoolExecutor(max_workers=workers) as pool:
        outputs = dict(zip(unique, pool.map(run, unique.values()), strict=True))
    return {e.id: outputs[(e.kind, tuple(e.commands))] for e in todo}


_PROGRESS = re.compile(r"^[^:]+: [\d,]+/[\d,]+ (systems|points|tasks)\b.*$")
_MASKS = [
    (re.compile(r"\b\d+(\.\d+)?(e[+-]?\d+)? ?(s|ms|us|min)\b"), "<time>"),  # wall times, rates' units
    (re.compile(r"\b(\d{8}-\d{6})\b"), "<date>"),  # run folders: runs/NAME-YYYYMMDD-HHMMSS
    (re.compile(r"\bpids? [\d, ]+"), "pids <pids>"),
    (re.compile(r"/tmp/taigran-doc-\w+"), "<tmp>"),
]


def mask(text: str) -> str:
    """The output with what varies by machine and moment replaced, and the periodic progress lines
    (their number depends on the machine's speed: one at most every 5 s) left out."""
    out = []
    for line in text.splitlines():
        line = line.rstrip()
        if _PROGRESS.match(line):
            continue
        for pattern, repl in _MASKS:
            line = pattern.sub(repl, line)
        out.append(line)
    return "\n".join(out).strip("\n")


def update(todo: list[Example], outputs: dict[str, str]) -> list[Path]:
    """Write each example's real output into its page (from the end, so the spans stay valid)."""
    changed = []
    for path in {e.path for e in todo}:
        lines = path.read_text().splitlines()
        for e in sorted((e for e in todo if e.path == path), key=lambda e: -e.span[0]):
            lines[e.span[0] : e.span[1]] = outputs[e.id].splitlines()
        text = "\n".join(lines) + "\n"
        if text != path.read_text():
            path.write_text(text)
            changed.append(path)
    return changed


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Run the docs' marked examples; --update writes their real outputs.")
    p.add_argument("--update", action="store_true", help="write each example's real output into its page")
    p.add_argument("--only", metavar="TEXT", help="only the examples whose id (page:line) contains TEXT")
    args = p.parse_args(argv)
    todo = [e for e in examples() if not args.only or args.only in e.id]
    outputs = run_all(todo)
    if args.update:
        for path in update(todo, outputs):
            print(f"updated {path.relative_to(ROOT)}")
        return 0
    bad = [e.id for e in todo if mask(outputs[e.id]) != mask(e.expected)]
    for e in todo:
        print(f"{'DRIFTED' if e.id in bad else 'ok':8} {e.id}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
