"""The CPU suite's physics checks, run again on Vulkan in a child pytest (lavapipe; see tests/test_vulkan.py).

A file of its own: ``--dist loadfile`` keeps a file on one worker, and this one test (2 min cold) would
otherwise run after test_vulkan.py's other cases on the same worker, at the end of the suite.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_vulkan import LAVAPIPE, REQUIRED

pytestmark = pytest.mark.skipif(
    not LAVAPIPE and not REQUIRED, reason="no lavapipe (mesa-vulkan-drivers); .ci/run installs it"
)

# The CPU suite's physics checks, run again on Vulkan (tests/conftest.py: TAIGRAN_TEST_ARCH): the NumPy
# oracle (test_reference), conservation, Newton's third law and the analytic collision (test_physics),
# the cell list against all pairs (test_cells): 2.1 min on lavapipe, serial, warm kernel cache (2026-12-17).
VULKAN_SUITE = ("tests/test_reference.py", "tests/test_physics.py", "tests/test_cells.py")


def test_the_physics_checks_pass_on_vulkan():
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, TAIGRAN_TEST_ARCH="vulkan")
    cmd = [sys.executable, "-m", "pytest", "-q", "-n0", "-p", "no:cacheprovider", *VULKAN_SUITE]
    p = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=1200)
    tail = p.stdout[-3000:] + p.stderr[-2000:]
    assert p.returncode == 0, tail
    assert " passed" in p.stdout and " skipped" not in p.stdout, tail
