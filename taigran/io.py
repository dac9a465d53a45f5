"""Writers for results: JSON with provenance, CSV, written atomically."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import tempfile
from importlib import metadata
from pathlib import Path

# The distributions whose versions every result records (the installed metadata, not the modules:
# reading them imports nothing, so this module stays at the bottom of the package's imports).
VERSIONED = ("taigran", "taichi", "numpy")


def versions() -> dict:
    """Installed versions of taigran, taichi and numpy (``importlib.metadata``), and Python's.

    A distribution that is not installed (taigran run from a source tree on ``PYTHONPATH``
    without ``pip install``) is recorded as None rather than guessed.
    """
    out: dict = {}
    for dist in VERSIONED:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    out["python"] = sys.version.split()[0]
    return out


def _clean(obj):
    """JSON has no NaN or infinity: write them as null rather than invalid JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return _clean(obj.item())
    return obj


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write through a temporary file and rename, so a reader never sees half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path, data: dict) -> None:
    atomic_write_text(path, json.dumps(_clean(data), indent=2, allow_nan=False) + "\n")


def write_csv(path, columns: dict[str, list]) -> None:
    """Columns of equal length; None and non-finite numbers become empty cells."""
    names = list(columns)
    n = len(next(iter(columns.values()))) if columns else 0
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for k in range(n):
        row = []
        for name in names:
            v = _clean(columns[name][k])
            row.append("" if v is None else repr(v) if isinstance(v, float) else v)
        w.writerow(row)
    atomic_write_text(path, buf.getvalue())
