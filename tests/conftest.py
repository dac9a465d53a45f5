"""Tests run on the CPU backend in float64 (or $TAIGRAN_TEST_ARCH); the kernel cache is project-local."""

import os
from pathlib import Path

os.environ.setdefault("TAIGRAN_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".ticache"))

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

import taigran  # noqa: E402

# CI draws the same examples every run (a red CI must be reproducible); HYPOTHESIS_PROFILE=explore
# draws new ones each run, to look for inputs the fixed set misses.
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# TAIGRAN_TEST_ARCH=vulkan runs the suite's physics on Vulkan (tests/test_vulkan.py does, for a subset).


def _threads() -> int | None:
    """Taichi's CPU threads in this test process: $TAIGRAN_TEST_THREADS, else under xdist the cores shared out
    among the workers (each worker a thread on two cores: with a pool of every core in each worker, a parallel
    loop waits for threads the other worker's work holds, and small systems' steps are all waiting), else every
    core. Thread counts themselves are tested in child processes that set them (tests/test_large.py,
    tests/test_parallel_loops.py)."""
    if os.environ.get("TAIGRAN_TEST_THREADS"):
        return int(os.environ["TAIGRAN_TEST_THREADS"])
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    return max(1, taigran.backend.available_cores() // workers) if workers > 1 else None


taigran.backend.init(arch=os.environ.get("TAIGRAN_TEST_ARCH", "cpu"), precision="f64", threads=_threads())
if os.environ.get("TAIGRAN_TEST_ARCH", "cpu") != taigran.backend.actual_arch():
    # backend.init falls back to the CPU with a message: a suite asked for Vulkan must not pass on the CPU
    raise RuntimeError(f"TAIGRAN_TEST_ARCH={os.environ['TAIGRAN_TEST_ARCH']} but Taichi runs on "
                       f"{taigran.backend.actual_arch()}")  # fmt: skip


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one worker per core, at most four (each holds its own Taichi runtime and kernels)."""
    return max(1, min(4, os.cpu_count() or 1))


# Files whose tests build engines of the same shapes and layouts run on one worker, so that their kernels
# compile once: a State's kernels are compiled for its fields (engine.state.acquire_state), and a worker reuses
# the States of engines that are gone. Measured cold, each set in one process against its files one process
# each (2026-12-24, AMD EPYC, 2 cores): the grains layout's files 129 s CPU against 164 s, the small systems'
# layouts 157 s against 187 s (of which ~3 s a process is pytest's own start).
SHARED_KERNELS = {
    "small-layouts": ("test_small.py", "test_lanes.py", "test_pairs_kernel.py", "test_threads.py", "test_hertz.py",
                      "test_reference.py"),
    "grains-layout": ("test_large.py", "test_pooled_fields.py", "test_cells.py", "test_block.py"),
}  # fmt: skip
GROUP_OF = {file: group for group, files in SHARED_KERNELS.items() for file in files}

# The longest units (a file, or a set above) first (cold kernel cache, fresh clone, 2026-12-24, two workers, AMD
# EPYC): pyproject's ``--dist loadgroup`` keeps a unit on one worker, so a long one handed out last runs alone at
# the end while the other worker idles. pyproject's ``--no-loadscope-reorder`` makes xdist hand units out in this
# order (its default is by number of tests). Units not named keep their alphabetical order, after these; tests
# within a file keep theirs. The two Vulkan files go early: their children compile on lavapipe, the slowest part
# of the suite per kernel.
SLOWEST_FIRST = (
    "small-layouts",
    "grains-layout",
    "test_vulkan.py",
    "test_interrupts.py",
    "test_benchmarks.py",
    "test_friction.py",
    "test_physics_fixture.py",
    "test_reproduction.py",
    "test_vulkan_physics.py",
    "test_numerics.py",
    "test_docs.py",
    "test_determinism.py",
    "test_robust.py",
    "test_sweep.py",
    "test_pull_strength.py",
    "test_trajectory.py",
    "test_checkpoints.py",
    "test_strain.py",
    "test_pull.py",
    "test_cli.py",
)


def pytest_collection_modifyitems(config, items):
    """Each test in its unit (``xdist_group``: its set of SHARED_KERNELS, or its file), the units in
    SLOWEST_FIRST's order, each unit's files one after another (module fixtures set up once)."""
    rank = {name: k for k, name in enumerate(SLOWEST_FIRST)}
    first = {}
    for k, item in enumerate(items):
        unit = GROUP_OF.get(item.path.name, item.path.name)
        item.add_marker(pytest.mark.xdist_group(unit))
        first.setdefault(unit, k)
        first.setdefault(item.path.name, k)

    def order(item):
        unit = GROUP_OF.get(item.path.name, item.path.name)
        return rank.get(unit, len(rank)), first[unit], first[item.path.name]

    items.sort(key=order)
