"""Tests run on the CPU backend in float64 (or $TAIGRAN_TEST_ARCH); the kernel cache is project-local."""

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

# TAIGRAN_TEST_ARCH=vulkan runs the suite's physics on Vulkan (tests/test_vulkan.py does, for a subset).
taigran.backend.init(arch=os.environ.get("TAIGRAN_TEST_ARCH", "cpu"), precision="f64")
if os.environ.get("TAIGRAN_TEST_ARCH", "cpu") != taigran.backend.actual_arch():
    # backend.init falls back to the CPU with a message: a suite asked for Vulkan must not pass on the CPU
    raise RuntimeError(f"TAIGRAN_TEST_ARCH={os.environ['TAIGRAN_TEST_ARCH']} but Taichi runs on "
                       f"{taigran.backend.actual_arch()}")  # fmt: skip


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one worker per core, at most four (each holds its own Taichi runtime and kernels)."""
    return max(1, min(4, os.cpu_count() or 1))


# The longest files first (cold kernel cache, fresh clone, 2026-12-23 21:20 UTC, two workers, AMD EPYC): ``--dist
# loadfile`` keeps a file on one worker, so a long file handed out last runs alone at the end while the other
# worker idles. pyproject's ``--no-loadscope-reorder`` makes xdist hand files out in this order (its default is by
# number of tests). Files not named keep their alphabetical order, after these; tests within a file keep theirs.
# The two Vulkan files go early: their children compile on lavapipe, the slowest part of the suite per kernel.
SLOWEST_FIRST = (
    "test_interrupts.py",
    "test_vulkan.py",
    "test_reproduction.py",
    "test_large.py",
    "test_benchmarks.py",
    "test_vulkan_physics.py",
    "test_physics_fixture.py",
    "test_pairs_kernel.py",
    "test_small.py",
    "test_lanes.py",
    "test_numerics.py",
    "test_robust.py",
    "test_pull_strength.py",
    "test_determinism.py",
    "test_pull.py",
    "test_block.py",
    "test_checkpoints.py",
    "test_sweep.py",
    "test_docs.py",
    "test_pooled_fields.py",
    "test_strain.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: k for k, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
