"""Writers for results: JSON with provenance, CSV, written atomically."""

from __future__ import annotations

import contextlib
import csv
import hashlib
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


def file_mode() -> int:
    """The mode ``open()`` gives a new file: 0o666 less the umask (0644 under the usual 022)."""
    try:  # Linux states the umask without changing it (os.umask would, for every thread)
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def probe_writable(folder: str | os.PathLike) -> None:
    """Write, flush and remove a small file the way the results will be written (an OSError if it cannot)."""
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".taigran-probe-", suffix=".tmp")
    try:
        os.write(fd, b"taigran probe\n")
        os.fsync(fd)
    finally:
        os.close(fd)
        os.unlink(tmp)


def make_writable_dir(folder: str | os.PathLike) -> None:
    """Make ``folder`` (and its parents) and probe it for writing; an OSError if either fails."""
    os.makedirs(folder, exist_ok=True)
    probe_writable(folder)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w"):
    """A file object for ``path`` that replaces it only when the block ends without an error.

    The file is written beside its target under a temporary name, flushed to disk and renamed,
    so a reader never sees half a file; it gets the mode ``open()`` would give (see ``file_mode``),
    not mkstemp's private 0600. An OSError that names no file (a write past ``ulimit -f``: "File too
    large", a full disk) is given ``path`` as its file name, so a message can say which file failed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, file_mode())
        else:  # Windows has no fchmod
            os.chmod(tmp, file_mode())
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:
            exc.filename = str(path)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write through a temporary file and rename, so a reader never sees half a file."""
    with atomic_open(path, "w") as fh:
        fh.write(text)


def flatten(table: dict, prefix: str = "") -> dict:
    """A nested table as dotted keys: {"model": {"k1": 1}} -> {"model.k1": 1}."""
    out = {}
    for k, v in table.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def canonical_json(data) -> str:
    """One text for equal data: sorted keys, no spaces, non-finite numbers as null (what hashes are of)."""
    return json.dumps(_clean(data), sort_keys=True, separators=(",", ":"), allow_nan=False)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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
