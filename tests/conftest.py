"""Tests run on the CPU backend in float64; Taichi's kernel cache goes to a project-local folder."""

import os
from pathlib import Path

os.environ.setdefault("TAIGRAN_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".ticache"))

import taigran  # noqa: E402

taigran.backend.init(arch="cpu", precision="f64")


def pytest_sessionfinish(session, exitstatus):
    # Without this the pytest process can segfault after the last test (see backend.shutdown).
    taigran.backend.shutdown()
