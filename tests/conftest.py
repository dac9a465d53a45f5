"""Tests run on the CPU backend in float64; Taichi's kernel cache goes to a project-local folder."""

import os
from pathlib import Path

os.environ.setdefault("TAIGRAN_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".ticache"))

from hypothesis import settings  # noqa: E402

import taigran  # noqa: E402

# CI draws the same examples every run (a red CI must be reproducible); HYPOTHESIS_PROFILE=explore
# draws new ones each run, to look for inputs the fixed set misses.
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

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
