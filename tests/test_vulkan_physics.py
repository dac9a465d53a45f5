"""The CPU suite's physics checks, run again on Vulkan in a child pytest (lavapipe; see tests/test_vulkan.py).

A file of its own: ``--dist loadgroup`` keeps a file on one worker (tests/conftest.py), and this one test (a
minute cold) would otherwise run after test_vulkan.py's other cases on the same worker, at the end of the suite.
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

# The list of what the GPU path must keep, one case of each, the CPU suite's own tests run on
# Vulkan (tests/conftest.py: TAIGRAN_TEST_ARCH): the NumPy oracle on its smallest system with binding,
# contact and dashpot (the dense 12-grain cluster, every type pair), momentum conservation and Newton's
# third law, the analytic collision, the cell list against all pairs (jammed, and grains on cell borders,
# with a skin). Each system size costs a compile of the register loop on lavapipe (~20 s for 15 grains)
# and runs its steps there one thread a system: the three files whole took 14 min under load
# (2026-12-23). The rest stay CPU-only: the verlet twins; the oracle's strips, batch and collision
# (tests/test_vulkan.py holds the held-end strips' layouts and the collision to the CPU's numbers on
# Vulkan); energy drift (an integrator property, not the backend's); the half sweep (a CPU pair loop:
# GrainsEngine gathers on Vulkan).
VULKAN_SUITE = (
    "tests/test_reference.py::test_dense_cluster[gear5]",
    "tests/test_physics.py::test_newtons_third_law_net_force_zero",
    "tests/test_physics.py::test_momentum_is_conserved",
    "tests/test_physics.py::test_collision_matches_analytic_restitution_and_contact_time[gear5]",
    "tests/test_cells.py::test_cell_forces_equal_all_pairs[skin0.3-jammed]",
    "tests/test_cells.py::test_cell_forces_with_grains_on_cell_borders[skin0.3]",
)


def test_the_physics_checks_pass_on_vulkan():
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, TAIGRAN_TEST_ARCH="vulkan")
    cmd = [sys.executable, "-m", "pytest", "-q", "-n0", "-p", "no:cacheprovider", *VULKAN_SUITE]
    p = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=1200)
    tail = p.stdout[-3000:] + p.stderr[-2000:]
    assert p.returncode == 0, tail
    # every case named ran (a renamed test is pytest's "not found", exit 4) and none was skipped
    assert f"{len(VULKAN_SUITE)} passed" in p.stdout and " skipped" not in p.stdout, tail
