"""Tests run on the CPU backend in float64; Taichi's kernel cache goes to a project-local folder."""

import os
from pathlib import Path

os.environ.setdefault("TAIGRAN_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".ticache"))

import taigran  # noqa: E402

taigran.backend.init(arch="cpu", precision="f64")

_exit_status = [0]


def pytest_sessionfinish(session, exitstatus):
    _exit_status[0] = int(exitstatus)


def pytest_unconfigure(config):
    # Taichi's Program.finalize (its exit handler, or ti.reset) segfaulted after a full
    # session here (all tests passed, exit 139), in the offline-cache dump it does then;
    # reproduced in a fresh clone, not in smaller sessions. The summary is printed by now:
    # leave without that teardown and keep pytest's own exit status.
    import sys

    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(_exit_status[0])
