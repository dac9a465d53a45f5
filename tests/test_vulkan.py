"""The GPU code path on Vulkan, run on Mesa's software driver (lavapipe; .ci/run installs it).

Each case runs the CLI or a script in a child process (switching Taichi's arch in this process would
invalidate every other test's fields) on ``--arch vulkan`` and on the CPU, and compares. Where the
Vulkan path does not give the CPU's bits, the test asserts the tolerance measured here (2026-12-16/17).

Why not every bit: lavapipe (Mesa's NIR) applies inexact algebraic rewrites that SPIR-V allows and the
CPU backend does not; measured 2026-12-17, ``sqrt(s) * sqrt(s)`` becomes ``s``, so the binding's
``kbb / (dist * dist * dist)`` (dist = sqrt(s)) is ``kbb / (s * dist)`` there, one ulp apart in ~40 % of
pairs. Division, sqrt and a * b + c alone give the CPU's bits (no FMA contraction), hence the contact-only
collision's identical numbers. Writing the law as ``kbb / (s * dist)`` would give both backends one
answer but change the CPU's bits, which tests/fixtures/physics.json holds fixed.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

LAVAPIPE = sorted(Path("/usr/share/vulkan/icd.d").glob("lvp_icd.*.json")) if Path("/usr/share/vulkan").is_dir() else []
# .ci/run sets this where it installed lavapipe: there a missing Vulkan device is a failure, not a skip.
REQUIRED = os.environ.get("TAIGRAN_REQUIRE_VULKAN") == "1"


def _no_device(why: str):
    (pytest.fail if REQUIRED else pytest.skip)(why)


def _run(tmp: Path, name: str, arch: str, *sets: str) -> dict:
    out = tmp / f"{name}-{arch}"
    args = [name, "--quiet", "--arch", arch, "--out", str(out), "--set", "output.plot=false", *sets]
    p = subprocess.run([sys.executable, "-m", "taigran.scene", *args], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    res = json.loads((out / "results.json").read_text())
    if arch == "vulkan" and res["arch"] != "vulkan":
        _no_device(f"no Vulkan device here ({p.stderr.strip()[:200]}); .ci/run installs mesa-vulkan-drivers")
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


pytestmark = pytest.mark.skipif(
    not LAVAPIPE and not REQUIRED, reason="no lavapipe (mesa-vulkan-drivers); .ci/run installs it"
)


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
    """The threads layout on Vulkan (engine.threads; make_engine picks it there, the register loop
    stays the CPU's): 3,000 MD steps (capped by t_final) end where the CPU's do, F to 1e-10. (The whole
    scene, settled after 9,000-30,900 steps: the same settle steps as the CPU, 2.7-3.2x faster on
    lavapipe than main's register loop, 9.1-13.1 s against 29.1-35.2 s warm, 2026-12-17:
    benchmarks/vulkan_layouts.py.)"""
    sets = ("protocol.strains=[-3e-4,-2e-4]", "protocol.t_final=30")
    gpu, cpu = _run(tmp_path, "strain", "vulkan", *sets), _run(tmp_path, "strain", "cpu", *sets)
    assert (gpu["engine"], cpu["engine"]) == ("ThreadSimulation", "Simulation")
    assert gpu["settle_steps"] == cpu["settle_steps"]
    np.testing.assert_allclose(gpu["F"], cpu["F"], rtol=1e-10, atol=0)


def test_the_collision_in_f32_on_vulkan_has_the_cpus_bits(tmp_path):
    """Contact law and Gear-5 in float32: every number equal on lavapipe and the CPU (measured 2026-12-17)."""
    sets = ("backend.precision=f32",)
    gpu, cpu = _run(tmp_path, "collide", "vulkan", *sets), _run(tmp_path, "collide", "cpu", *sets)
    a, b = _numbers(gpu), _numbers(cpu)
    assert a.keys() == b.keys() and len(a) > 10
    assert a == b


def test_the_strain_scene_in_f32_on_vulkan_settles_to_the_cpus_f_within_its_round_off(tmp_path):
    """float32 on the threads layout: the binding's last-bit difference (module docstring) grows with the
    steps as f32 round-off does, so the systems settle at other steps (7,900-18,400 against
    8,000-73,800) and F differs by at most 1.5e-4 of itself (measured 2026-12-17; asserted 5e-4), Y1 by
    3.8e-5 (asserted 2e-4): the size of f32's own settle error (the raised tolerances, 1e-5 / 1e-9)."""
    sets = ("backend.precision=f32", "protocol.window=lattice")  # the six lattice strains it was measured on
    gpu, cpu = _run(tmp_path, "strain", "vulkan", *sets), _run(tmp_path, "strain", "cpu", *sets)
    assert gpu["engine"] == "ThreadSimulation" and all(gpu["settled"]) and all(cpu["settled"])
    assert gpu["settle_tolerances"] == cpu["settle_tolerances"]
    np.testing.assert_allclose(gpu["F"], cpu["F"], rtol=5e-4, atol=0)
    assert gpu["fits"][0]["Y1"] == pytest.approx(cpu["fits"][0]["Y1"], rel=2e-4)


def _on_vulkan(code: str, arch: str = "vulkan", precision: str = "f64") -> str:
    """Run ``code`` (Python, with ``taigran`` and ``backend`` imported and Taichi started on ``arch``,
    Vulkan unless told) in a child process; its stdout, which the code starts with the arch that ran.
    Skips where Vulkan was asked for and there is no Vulkan device."""
    head = "import numpy as np, taigran\nfrom taigran import backend\n"
    head += f"backend.init(arch={arch!r}, precision={precision!r})\n"
    p = subprocess.run([sys.executable, "-c", head + code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    if not p.stdout.startswith(arch):
        _no_device(f"no Vulkan device here ({p.stderr.strip()[:200]})")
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


def test_one_small_system_on_vulkan_keeps_its_grain_types():
    """tests/test_physics.py::test_zero_k_pair_feels_no_binding under TAIGRAN_TEST_ARCH=vulkan: two
    interstitials (k_II = 0) must feel no binding. With one system, the per-system energies' kernel
    (set_energy) used to overwrite the second grain's type on lavapipe, which then read as adhesive
    (Taichi issue 8803; state.FieldSet gives each element size its own SNode tree)."""
    out = _on_vulkan(
        "from taigran.engine import Simulation, SystemSpec\n"
        "from taigran.model import Model, I\n"
        "x = np.array([[0.0, 0.0], [2.0, 0.0]])\n"
        "sim = Simulation([SystemSpec(x, np.array([I, I], np.int32), Model(k2=0.0))], dt=1e-3)\n"
        "print(backend.actual_arch(), sim.st.gtype.to_numpy().tolist(), float(np.abs(sim.forces()).max()))\n"
    )
    assert "[[2, 2]]" in out and out.split()[-1] == "0.0", out


# Fills each field of a State in turn and names every other field that changed: two fields sharing
# memory. (fill and to_numpy are Taichi's own kernels: no kernel is defined in the child's code.)
ALIAS_SCAN = """
from taigran.engine.state import State
for B, N in ((1, 2), (3, 2), (1, 3), (5, 4), (6, 15)):
    st = State(B, N)
    names = [k for k, v in vars(st).items() if hasattr(v, "snode")]
    for w in names:
        for n in names:
            getattr(st, n).fill(0)
        f = getattr(st, w)
        f.fill(1.2345678901234567 if "f" in str(f.dtype) else 123456789)
        for n in names:
            if n != w and np.any(getattr(st, n).to_numpy() != 0):
                print("alias", B, N, w, n)
print("scanned", len(names))
"""


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_no_two_fields_of_a_state_share_memory_on_vulkan(precision):
    """Measured before state.FieldSet (2026-12-17): for B = 1 and 3 ``status`` aliased ``c0`` (Gear's
    corrector constant: a 3/20 system's c0 lost its low word to every status write) and ``gtype``
    aliased ``e_fail``; for B = 1, N = 3 ``end`` aliased ``diam``; for B = 5 ``end`` aliased the pair
    parameters. Taichi's SPIR-V backends pack a tree's fields by size without padding and address an
    8-byte element at 4 mod 8 one slot low (Taichi issue 8803)."""
    out = _on_vulkan(f"print(backend.actual_arch())\n{ALIAS_SCAN}", precision=precision)
    assert "scanned 28" in out
    assert "alias" not in out, out


# The strain scene's six strips, 3,000 steps in each layout; their positions to a file.
LAYOUTS = """
import sys
from taigran.protocols import strain_systems
from taigran.engine import Simulation
from taigran.engine.threads import ThreadSimulation
_, specs = strain_systems(taigran.load_scene("strain"))
sims = [ThreadSimulation(specs, dt=1e-2), Simulation(specs, dt=1e-2, registers=False), Simulation(specs, dt=1e-2)]
for s in sims:
    s.advance(3000)
print(backend.actual_arch(), *[s.layout for s in sims])
np.save(sys.argv[1], np.stack([s.derivatives()[0] for s in sims]))
"""


@pytest.mark.parametrize("precision, tol", [("f64", 2e-12), ("f32", 2e-3)])
def test_the_threads_layout_on_vulkan_matches_vulkans_other_layouts_bit_for_bit(tmp_path, precision, tol):
    """On lavapipe the threads layout gives the fields loop's and the register loop's bits, as on the
    CPU (tests/test_threads.py); against the CPU's positions after 3,000 steps of the strain scene's
    six strips it differs by the binding's last bit grown by the dynamics (module docstring): measured
    2.6e-13 in f64 and 1.4e-4 in f32 (2026-12-17), asserted 2e-12 and 2e-3."""
    runs = {}
    for arch in ("vulkan", "cpu"):
        path = tmp_path / f"{arch}.npy"
        code = LAYOUTS.replace("sys.argv[1]", repr(str(path)))
        out = _on_vulkan(code, arch=arch, precision=precision)
        assert out.split()[1:4] == ["threads", "batched", "registers"], out
        runs[arch] = np.load(path)
    gpu, cpu = runs["vulkan"], runs["cpu"]
    for k in (1, 2):
        np.testing.assert_array_equal(gpu[0], gpu[k])
        np.testing.assert_array_equal(cpu[0], cpu[k])
    assert np.abs(gpu[0] - cpu[0]).max() < tol
