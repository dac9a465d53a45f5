"""The GPU code path on Vulkan, run on Mesa's software driver (lavapipe; .ci/run installs it).

Each case runs the CLI in a child process (switching Taichi's arch in this process would invalidate
every other test's fields) on ``--arch vulkan`` and on the CPU, and compares. Where the Vulkan path
does not give the CPU's bits, the test asserts the tolerance measured here (2026-12-16).
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

LAVAPIPE = sorted(Path("/usr/share/vulkan/icd.d").glob("lvp_icd.*.json")) if Path("/usr/share/vulkan").is_dir() else []


def _run(tmp: Path, name: str, arch: str, *sets: str) -> dict:
    out = tmp / f"{name}-{arch}"
    args = [name, "--quiet", "--arch", arch, "--out", str(out), "--set", "output.plot=false", *sets]
    p = subprocess.run([sys.executable, "-m", "taigran.scene", *args], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    res = json.loads((out / "results.json").read_text())
    if arch == "vulkan" and res["arch"] != "vulkan":
        pytest.skip(f"no Vulkan device here ({p.stderr.strip()[:200]}); .ci/run installs mesa-vulkan-drivers")
    return res


def _numbers(d, path=""):
    """Every number of a result, by its path (the run's timing, versions and arch left out)."""
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            if k not in ("wall_s", "arch", "scene", "versions", "timing", "settle_time"):
                out.update(_numbers(v, f"{path}.{k}"))
        return out
    if isinstance(d, list):
        out = {}
        for i, v in enumerate(d):
            out.update(_numbers(v, f"{path}[{i}]"))
        return out
    return {path: d} if isinstance(d, (int, float)) and not isinstance(d, bool) else {}


pytestmark = pytest.mark.skipif(not LAVAPIPE, reason="no lavapipe (mesa-vulkan-drivers); .ci/run installs it")


def test_the_two_grain_collision_on_vulkan_has_the_cpus_bits(tmp_path):
    """Contact law and Gear-5 alone (no binding): every number equal, e = 0.8545131250683355 on both."""
    gpu, cpu = _run(tmp_path, "collide", "vulkan"), _run(tmp_path, "collide", "cpu")
    a, b = _numbers(gpu), _numbers(cpu)
    assert a.keys() == b.keys() and len(a) > 10
    assert a == b


def test_the_strain_scene_by_fire_on_vulkan_matches_the_cpu_to_round_off(tmp_path):
    """With the binding's divide and sqrt, Vulkan's float64 differs from the CPU's in the last bits:
    F within 1e-15 (relative; measured 1.4e-16), Y1 within 1e-14 (measured 2e-16)."""
    sets = ("protocol.settle=fire",)
    gpu, cpu = _run(tmp_path, "strain", "vulkan", *sets), _run(tmp_path, "strain", "cpu", *sets)
    np.testing.assert_allclose(gpu["F"], cpu["F"], rtol=1e-15, atol=0)
    assert gpu["fits"][0]["Y1"] == pytest.approx(cpu["fits"][0]["Y1"], rel=1e-14)
    assert gpu["settled"] == cpu["settled"]


def test_the_strain_scene_by_md_on_vulkan_settles_as_on_the_cpu(tmp_path):
    """The register loop on Vulkan, in launches that keep lavapipe's loops whole
    (engine.batched.vulkan_launch_steps): 3,000 MD steps (capped by t_final, ~20 launches) end where
    the CPU's do, F to 1e-10. (The whole scene, settled after 9,000-30,900 steps: the same settle
    steps and F to 6.8e-12, in 27 s on lavapipe, 2026-12-16.)"""
    sets = ("protocol.strains=[-3e-4,-2e-4]", "protocol.t_final=30")
    gpu, cpu = _run(tmp_path, "strain", "vulkan", *sets), _run(tmp_path, "strain", "cpu", *sets)
    assert gpu["settle_steps"] == cpu["settle_steps"]
    np.testing.assert_allclose(gpu["F"], cpu["F"], rtol=1e-10, atol=0)


def _on_vulkan(code: str) -> str:
    """Run ``code`` (Python, with ``taigran`` and ``backend`` imported and Taichi started on Vulkan)
    in a child process; its stdout, which the code starts with the arch that ran. Skips without a
    Vulkan device."""
    head = "import numpy as np, taigran\nfrom taigran import backend\nbackend.init(arch='vulkan')\n"
    p = subprocess.run([sys.executable, "-c", head + code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    if not p.stdout.startswith("vulkan"):
        pytest.skip("no Vulkan device here")
    return p.stdout


def test_a_long_vulkan_advance_takes_every_step_it_was_asked_for():
    """lavapipe ends a shader's loops after 65,535 iterations in all: one launch of 2,000 strip steps
    used to stop after 465 (the step counters said so) with its last force sum cut short."""
    out = _on_vulkan(
        "from taigran.protocols import strain_systems\n"
        "_, specs = strain_systems(taigran.load_scene('strain'))\n"
        "sim = taigran.Simulation(specs[:1], dt=1e-2)\n"
        "sim.advance(2000)\n"
        "print(backend.actual_arch(), int(sim.steps[0]))\n"
    )
    assert int(out.split()[1]) == 2000


ONE_SMALL_SYSTEM = (
    "known (2026-12-16): with one 2-grain system, a kernel writing the per-system energies (set_energy) "
    "overwrites the second grain's type on lavapipe: Taichi's Vulkan layout of small fields; issue 15"
)


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=ONE_SMALL_SYSTEM)
def test_one_small_system_on_vulkan_keeps_its_grain_types():
    """tests/test_physics.py::test_zero_k_pair_feels_no_binding under TAIGRAN_TEST_ARCH=vulkan: two
    interstitials (k_II = 0) must feel no binding; on lavapipe the second one reads as adhesive."""
    out = _on_vulkan(
        "from taigran.engine import Simulation, SystemSpec\n"
        "from taigran.model import Model, I\n"
        "x = np.array([[0.0, 0.0], [2.0, 0.0]])\n"
        "sim = Simulation([SystemSpec(x, np.array([I, I], np.int32), Model(k2=0.0))], dt=1e-3)\n"
        "print(backend.actual_arch(), sim.st.gtype.to_numpy().tolist(), float(np.abs(sim.forces()).max()))\n"
    )
    assert "[[2, 2]]" in out and out.split()[-1] == "0.0", out
