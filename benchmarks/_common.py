"""What the benchmark scripts share: provenance of a run and the systems they time.

* ``provenance()``: the engine's git commit and uncommitted changes under taigran/, date, load,
  machine, cores, the command line and the installed versions;
* ``strip_spec()``: the paper's 15-grain strip (or any lattice), binding on, end columns held in x,
  started affinely at L0 (1 + strain); ``block_lattice()`` / ``block_spec()``: the all-adhesive
  hexagonal blocks of the large-N engine.

The builders use only names that taigran has had since ``ca3617a`` and look the grain constants up
where a refactor may move them (``find_names``), so ``compare_revisions.py`` runs this same code
against two revisions of the package. Importing this module imports nothing of taigran: each
function imports what it needs when called. The NumPy oracle (``reference_numpy.py``) stays
independent of this module and of the package on purpose.
"""

from __future__ import annotations

import csv
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CONFIG = "000 10 100 10 000 00"  # the paper's example configuration (C = 0.2)
STRAIN = -3e-4  # on the contact branch of F(L): every contact carries load


# ------------------------------------------------------------------ provenance
def git(*args: str, cwd: str | os.PathLike = ROOT) -> str:
    """git's stdout, or "" where git is missing or fails (a run outside a checkout still records the rest)."""
    try:
        return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return ""


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    return f"{cpu_model()}, {os.cpu_count()} CPUs"


def provenance(versions: bool = True) -> dict:
    """The engine's git commit and any uncommitted changes under taigran/ at the time of the run, and
    the date, load, machine, cores, command line and (``versions``) the installed versions."""
    out = {
        "commit": git("rev-parse", "--short", "HEAD").strip(),
        "dirty": [ln[3:] for ln in git("status", "--porcelain", "taigran").splitlines()],
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "load": list(os.getloadavg()),
        "machine": machine(),
        "cores": os.cpu_count(),
        "command": [Path(sys.executable).name, *sys.argv],
    }
    if versions:
        from taigran.io import versions as installed

        out["versions"] = installed()
    return out


def best_of(fn, repeats: int) -> float:
    """Smallest wall time of ``repeats`` calls of ``fn`` (the machine is shared: the best is the cost)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def write_rows_csv(path: str | os.PathLike, cols: list[str], rows: list[dict]) -> None:
    """One row per dict, the columns ``cols`` (a missing key is an empty cell)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([r.get(c, "") for c in cols])


# ------------------------------------------------------------------ systems
def find_names(names: tuple[str, ...], modules: tuple[str, ...]) -> list:
    """``names`` from the first of ``modules`` that has them all: found where ``ca3617a`` keeps
    them and where a refactor may move them."""
    import importlib

    for mod in modules:
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        if all(hasattr(m, n) for n in names):
            return [getattr(m, n) for n in names]
    raise ImportError(f"none of {modules} has {names}")


_SPEC_MODULES = ("taigran", "taigran.engine.systems", "taigran.engine", "taigran.simulation", "taigran.state")


def held_ends(lat) -> tuple[np.ndarray, np.ndarray]:
    """``hold`` (end columns held in x) and ``end`` (which end column) per grain of the lattice."""
    HOLD_X, NOT_END, LEFT_END, RIGHT_END = find_names(("HOLD_X", "NOT_END", "LEFT_END", "RIGHT_END"), _SPEC_MODULES)
    hold = np.where(lat.left | lat.right, HOLD_X, 0)
    end = np.where(lat.left, LEFT_END, np.where(lat.right, RIGHT_END, NOT_END))
    return hold, end


def affine(lat, strain: float) -> np.ndarray:
    """Lattice positions with the end columns L0 (1 + strain) apart, the left column where it is (the
    strain protocol's ``affine`` start, the same arithmetic)."""
    x = lat.positions.copy()
    x_left = x[lat.left, 0][0]
    x[:, 0] = x_left + (x[:, 0] - x_left) * (1.0 + strain)
    return x


def strip_spec(config: str | None = CONFIG, strain: float = STRAIN, model=None, lattice=None, velocities=None):
    """The strip as a taigran SystemSpec: ``config`` on ``lattice`` (default the paper's 15 grains;
    None: every grain adhesive), ends held in x, affine start at L0 (1 + strain)."""
    import taigran

    lat = lattice if lattice is not None else taigran.Lattice()
    hold, end = held_ends(lat)
    types = taigran.parse_config(config if config is not None else "0" * lat.n, lat)
    return taigran.SystemSpec(
        affine(lat, strain),
        types,
        model or taigran.Model(),
        velocities=velocities,
        hold=hold,
        end=end,
        label={"config": config, "strain": strain},
    )


def block_lattice(n: int):
    """A roughly square hexagonal block of about n grains (columns of h and h - 1 grains)."""
    import taigran

    h = max(2, round(math.sqrt(n * math.cos(math.pi / 6))))
    columns = max(2, round(n / (h - 0.5)))
    return taigran.Lattice(columns, h)


def block_spec(lat, model=None, strain: float = -1e-4):
    """An all-adhesive block (end columns E), ends held in x, affine start at L0 (1 + strain)."""
    import taigran

    A, E = find_names(("A", "E"), ("taigran.model", "taigran"))
    hold, end = held_ends(lat)
    types = np.where(lat.left | lat.right, E, A).astype(np.int32)
    return taigran.SystemSpec(affine(lat, strain), types, model or taigran.Model(), hold=hold, end=end)
