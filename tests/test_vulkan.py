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

One child process runs every case, on Vulkan and on the CPU, in float64 and then float32 (the module
fixture ``runs``; backend.init resets Taichi between them), and the tests assert on what it wrote: a
cold run's cost is each process start and each distinct kernel compiled, so the cases share one child
and, where they run the strain scene, its six lattice strips (protocol.window = "lattice", the systems
the tolerances below were measured on).
"""

import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import pytest

LAVAPIPE = sorted(Path("/usr/share/vulkan/icd.d").glob("lvp_icd.*.json")) if Path("/usr/share/vulkan").is_dir() else []
# .ci/run sets this where it installed lavapipe: there a missing Vulkan device is a failure, not a skip.
REQUIRED = os.environ.get("TAIGRAN_REQUIRE_VULKAN") == "1"

pytestmark = pytest.mark.skipif(
    not LAVAPIPE and not REQUIRED, reason="no lavapipe (mesa-vulkan-drivers); .ci/run installs it"
)

# The strain scene's six strips at the touching lattice's strains: every strain case runs these.
LATTICE = "protocol.window=lattice"
# Each layout's advance: 9 launches of the register loop on Vulkan (batched.vulkan_launch_steps: 114 steps), one
# advance of more than the 465 steps a single launch used to stop after.
STEPS = 1000


def _no_device(why: str):
    (pytest.fail if REQUIRED else pytest.skip)(why)


# ------------------------------------------------------------------ the child's cases
def _scene(arch: str, precision: str, out: Path, name: str, *sets: str) -> dict:
    """A scene through run_scene (what the CLI calls), its results.json."""
    import taigran

    sets = (f"backend.arch={arch}", f"backend.precision={precision}", "output.plot=false", *sets)
    taigran.run_scene(name, list(sets), out=out)
    return json.loads((out / "results.json").read_text())


def _collide(arch, precision, out):
    return _scene(arch, precision, out, "collide")


def _hertz(arch, precision, out):
    """Hertz contacts with the viscoelastic dashpot (docs/contacts.md): the collision at speed 1, and the strain
    experiment's six lattice strips settled by FIRE."""
    collide = _scene(arch, precision, out / "collide", "collide_hertz", "model.damping=viscoelastic", "model.k_v=1.0")
    strain = _scene(arch, precision, out / "strain", "strain_hertz", LATTICE, "protocol.settle=fire")
    return {"collide": collide, "strain": strain}


# The collide scene's pair at 30 degrees with friction and rolling resistance (docs/contacts.md): the threads layout's
# turning on Vulkan, the fields loop's on the CPU.
FRICTION = ("protocol.angle=30", "model.tangential=linear_history", "model.k_t=20", "model.mu=0.3",
            "model.rolling=sds", "model.k_roll=5", "model.mu_roll=0.1")  # fmt: skip


def _friction(arch, precision, out):
    return _scene(arch, precision, out, "collide", *FRICTION)


def _grains_friction(arch, precision, out):
    """The grains layout with friction, rolling resistance and held angles (tests/test_friction.py's two clusters,
    one capped early): the gather, a GPU's pair loop, on both (tests/test_friction.py holds the CPU's gather to its
    half sweep and the fields loop), 600 steps across list rebuilds."""
    import test_friction

    from taigran.engine import GrainsEngine

    spec, other = test_friction._pair_of_clusters()
    engine = GrainsEngine([other, spec], dt=1e-3, scheme="verlet", pair_loop="gather")
    engine.set_step_cap([300, 10**9])
    engine.advance(600)
    ck = engine.checkpoint()
    return {"pair_loop": engine.pair_loop, "rebuilds": engine.rebuilds, "steps": engine.steps.tolist(),
            "x": ck["r"][0].tolist(), "theta": ck["rotation_theta"][0].tolist(),
            "omega_dt": ck["rotation_theta"][1].tolist(), "slot_j": ck["rotation_slot_j"].tolist()}  # fmt: skip


def _fire(arch, precision, out):
    return _scene(arch, precision, out, "strain", LATTICE, "protocol.settle=fire")


def _md(arch, precision, out):
    return _scene(arch, precision, out, "strain", LATTICE, "protocol.t_final=30")


def _strain(arch, precision, out):
    return _scene(arch, precision, out, "strain", LATTICE)


def _layouts(arch, precision, out):
    """The six strips, STEPS steps in each layout (on the CPU its default alone: tests/test_threads.py
    holds the CPU's layouts to each other; on Vulkan the register loop, which runs only the event-aware step
    there, in float64 alone); their derivatives to layouts.npy."""
    import taigran
    from taigran.engine import Simulation
    from taigran.engine.threads import ThreadsEngine
    from taigran.protocols import strain_systems

    _, specs = strain_systems(taigran.load_scene("strain", [LATTICE]))
    if arch == "cpu":
        sims = [Simulation(specs, dt=1e-2)]
    else:
        sims = [ThreadsEngine(specs, dt=1e-2), Simulation(specs, dt=1e-2, registers=False)]
        if precision == "f64":  # the register loop's compile is ~8 s on lavapipe a precision: float64's
            sims.append(Simulation(specs, dt=1e-2))
    for s in sims:
        s.advance(STEPS)
    out.mkdir(parents=True, exist_ok=True)
    np.save(out / "layouts.npy", np.stack([s.derivatives()[0] for s in sims]))
    return {"layouts": [s.layout for s in sims], "steps": [s.steps.tolist() for s in sims], "n": len(specs)}


def _grain_types(arch, precision, out):
    from taigran.engine import Simulation, SystemSpec
    from taigran.model import I, Model

    x = np.array([[0.0, 0.0], [2.0, 0.0]])
    sim = Simulation([SystemSpec(x, np.array([I, I], np.int32), Model(k2=0.0))], dt=1e-3)
    return {"gtype": sim.st.gtype.to_numpy().tolist(), "force": float(np.abs(sim.forces()).max())}


def _clobbered(fields: dict) -> list[str]:
    """The fields (name: a Taichi field) that do not read back the value each was filled with, the
    fields filled in order, then in reverse: a field whose memory a later fill wrote."""
    names, bad = list(fields), []
    for order in (names, names[::-1]):
        want = {}
        for k, n in enumerate(order):
            want[n] = 1.2345678901234567 * (k + 1) if "f" in str(fields[n].dtype) else 123456789 + k
            fields[n].fill(want[n])
        for n in order:
            got = fields[n].to_numpy()
            if np.any(got != got.dtype.type(want[n])) and n not in bad:
                bad.append(n)
    return bad


def _alias_scan(arch, precision, out):
    """Fills every field of a State with its own value, in order and then in reverse, and names each
    field that does not read back its value: two fields sharing memory (a write to one lands in the other,
    which one pass or the other wrote first). (fill and to_numpy are Taichi's own kernels: no kernel of
    taigran's is compiled; a field each launch, not each pair of fields: a launch costs ~20 ms on lavapipe.)"""
    from taigran.engine.state import State

    clobbered, names = [], []
    for B, N in ((1, 2), (3, 2), (1, 3), (5, 4)):  # the shapes of the aliasings measured (test below)
        st = State(B, N)
        fields = {k: v for k, v in vars(st).items() if hasattr(v, "snode")}
        names = list(fields)
        clobbered += [[B, N, n] for n in _clobbered(fields)]
    return {"clobbered": clobbered, "fields": len(names)}


# Case, and where it runs: (arch, precision) pairs.
F64, F32 = ("vulkan-f64", "cpu-f64"), ("vulkan-f32", "cpu-f32")
CASES = {
    "collide": (_collide, F64 + F32),
    "friction": (_friction, F64),
    "fire": (_fire, F64),
    "grains_friction": (_grains_friction, F64),
    "hertz": (_hertz, F64),
    "md": (_md, F64),
    "strain": (_strain, F32),
    "layouts": (_layouts, F64 + F32),
    "grain_types": (_grain_types, ("vulkan-f64",)),
    "alias_scan": (_alias_scan, ("vulkan-f64", "vulkan-f32")),
}


def _child(out: str) -> None:
    """In the child process: every case where it runs, each backend in turn; each case's result (or its
    traceback) and wall time to ``out``/runs.json, keyed by arch-precision."""
    from taigran import backend

    runs = {}
    for key in ("vulkan-f64", "cpu-f64", "vulkan-f32", "cpu-f32"):
        arch, precision = key.split("-")
        backend.init(arch=arch, precision=precision)
        got = runs[key] = {"arch": backend.actual_arch(), "wall_s": {}}
        for name, (case, where) in CASES.items():
            if key not in where or got["arch"] != arch:
                continue
            t0 = time.perf_counter()
            try:
                got[name] = case(arch, precision, Path(out) / f"{name}-{key}")
            except Exception:  # noqa: BLE001 - each test reports its own case's failure
                got[name] = {"error": traceback.format_exc()}
            got["wall_s"][name] = round(time.perf_counter() - t0, 2)
    (Path(out) / "runs.json").write_text(json.dumps(runs))


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("vulkan")
    here = str(Path(__file__).resolve().parent)
    code = f"import sys\nsys.path.insert(0, {here!r})\nimport test_vulkan\ntest_vulkan._child({str(out)!r})\n"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1200)
    assert p.returncode == 0, p.stderr[-4000:]
    got = json.loads((out / "runs.json").read_text())
    print({key: v["wall_s"] for key, v in got.items()})  # each case's cost, for -s
    return got, out


def _case(runs, key: str, name: str) -> dict:
    """One case's result on one backend: a failure with its traceback if it raised; Vulkan's a skip
    (a failure under TAIGRAN_REQUIRE_VULKAN) where the child found no Vulkan device."""
    got = runs[0][key]
    if got["arch"] != key.split("-")[0]:
        _no_device(f"no Vulkan device here (Taichi ran on {got['arch']}); .ci/run installs mesa-vulkan-drivers")
    res = got[name]
    if "error" in res:
        pytest.fail(f"{name} on {key}:\n{res['error']}")
    assert res.get("arch", got["arch"]) == got["arch"]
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


# ------------------------------------------------------------------ the tests
@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_the_two_grain_collision_on_vulkan_has_the_cpus_bits(runs, precision):
    """Contact law and Gear-5 alone (no binding), in float64 and float32: every number equal on
    lavapipe and the CPU, e = 0.8545131250683355 on both in f64 (measured 2026-12-17)."""
    gpu, cpu = _case(runs, f"vulkan-{precision}", "collide"), _case(runs, f"cpu-{precision}", "collide")
    a, b = _numbers(gpu), _numbers(cpu)
    assert a.keys() == b.keys() and len(a) > 10
    assert a == b


def test_friction_and_rolling_resistance_on_vulkan_have_the_cpus_bits(runs):
    """The frictional collision on lavapipe (the threads layout, which turns the grains as the fields loop does):
    every number of the oblique impact with friction and rolling resistance equal on lavapipe and the CPU, the
    spins after included (measured 2026-12-24: 41 numbers, omega after 0.7199655226761592 on both; 0.7229365231484015
    on the CPU since Gear-5's tangential law takes the step's middle, 2026-12-25), and the
    energy ledger's work by term (engine.ledger; collide books it)."""
    gpu, cpu = _case(runs, "vulkan-f64", "friction"), _case(runs, "cpu-f64", "friction")
    a, b = _numbers(gpu), _numbers(cpu)
    assert a.keys() == b.keys() and len(a) > 30 and any("omega_after" in k for k in a)
    assert a[".dissipated.tangential"] > 0 and a[".dissipated.normal_damping"] > 0
    assert a == b and gpu["omega_after"][0] != 0
    assert gpu["slid_throughout_each"] == cpu["slid_throughout_each"] == [False] * 8  # (booleans: not in _numbers)


def test_the_grains_layout_turns_the_grains_on_vulkan_as_on_the_cpu(runs):
    """The grains layout's frictional gather on lavapipe against the CPU's: every contact in the same slot,
    positions and angles within round-off (the binding's lavapipe rewrite leaves an ulp here and there in the
    acceleration terms: measured 2026-12-25, positions and spins equal after 20 steps, angles within 2e-16
    relative). Before, a slot-overflow check inside the slot write's else branch made lavapipe drop every slot
    past a grain's second: the energy guard stopped the run at step 100."""
    gpu, cpu = _case(runs, "vulkan-f64", "grains_friction"), _case(runs, "cpu-f64", "grains_friction")
    assert gpu["pair_loop"] == cpu["pair_loop"] == "gather"
    assert gpu["steps"] == cpu["steps"] == [300, 600] and gpu["rebuilds"] >= 1
    assert gpu["slot_j"] == cpu["slot_j"] and max(max(max(s) for s in g) for g in gpu["slot_j"]) > 0
    for key, tol in (("x", 1e-13), ("theta", 1e-12), ("omega_dt", 1e-15)):
        a, b = np.array(gpu[key]), np.array(cpu[key])
        assert np.abs(a - b).max() <= tol * max(np.abs(b).max(), 1.0), key


def test_the_strain_scene_by_fire_on_vulkan_matches_the_cpu_to_round_off(runs):
    """With the binding's divide and sqrt, Vulkan's float64 differs from the CPU's in the last bits:
    F within 1e-15 (relative; measured 1.4e-16), Y1 within 1e-14 (measured 2e-16)."""
    gpu, cpu = _case(runs, "vulkan-f64", "fire"), _case(runs, "cpu-f64", "fire")
    np.testing.assert_allclose(gpu["F"], cpu["F"], rtol=1e-15, atol=0)
    assert gpu["fits"][0]["Y1"] == pytest.approx(cpu["fits"][0]["Y1"], rel=1e-14)
    assert gpu["settled"] == cpu["settled"]


def test_hertz_contacts_on_vulkan_match_the_cpu(runs):
    """The Hertz law's sqrt and the viscoelastic dashpot: the contact-only collision with the CPU's bits, the
    strain experiment by FIRE (binding too) to round-off, as the paper's law is above."""
    gpu, cpu = _case(runs, "vulkan-f64", "hertz"), _case(runs, "cpu-f64", "hertz")
    a, b = _numbers(gpu["collide"]), _numbers(cpu["collide"])
    assert a.keys() == b.keys() and len(a) > 10
    assert a == b
    assert gpu["collide"]["restitution"] < 0.999  # the dashpot acted
    np.testing.assert_allclose(gpu["strain"]["F"], cpu["strain"]["F"], rtol=1e-14, atol=0)
    assert gpu["strain"]["fits"][0]["Y1"] == pytest.approx(cpu["strain"]["fits"][0]["Y1"], rel=1e-13)
    assert gpu["strain"]["settled"] == cpu["strain"]["settled"] and all(cpu["strain"]["settled"])


def test_the_strain_scene_by_md_on_vulkan_settles_as_on_the_cpu(runs):
    """The threads layout on Vulkan (engine.threads; make_engine picks it there, the register loop
    stays the CPU's): 3,000 MD steps (capped by t_final) end where the CPU's do, F to 1e-10. (The whole
    scene, settled after 9,000-30,900 steps: the same settle steps as the CPU, 2.7-3.2x faster on
    lavapipe than main's register loop, 9.1-13.1 s against 29.1-35.2 s warm, 2026-12-17:
    benchmarks/vulkan_layouts.py.)"""
    gpu, cpu = _case(runs, "vulkan-f64", "md"), _case(runs, "cpu-f64", "md")
    assert (gpu["engine"], cpu["engine"]) == ("ThreadsEngine", "BatchedEngine")
    assert gpu["settle_steps"] == cpu["settle_steps"]
    np.testing.assert_allclose(gpu["F"], cpu["F"], rtol=1e-10, atol=0)


def test_the_strain_scene_in_f32_on_vulkan_settles_to_the_cpus_f_within_its_round_off(runs):
    """float32 on the threads layout: the binding's last-bit difference (module docstring) grows with the
    steps as f32 round-off does, so the systems settle at other steps (7,900-18,400 against
    8,000-73,800) and F differs by at most 1.5e-4 of itself (measured 2026-12-17; asserted 5e-4), Y1 by
    3.8e-5 (asserted 2e-4): the size of f32's own settle error (the raised tolerances, 1e-5 / 1e-9)."""
    gpu, cpu = _case(runs, "vulkan-f32", "strain"), _case(runs, "cpu-f32", "strain")
    assert gpu["engine"] == "ThreadsEngine" and all(gpu["settled"]) and all(cpu["settled"])
    assert gpu["settle_tolerances"] == cpu["settle_tolerances"]
    np.testing.assert_allclose(gpu["F"], cpu["F"], rtol=5e-4, atol=0)
    assert gpu["fits"][0]["Y1"] == pytest.approx(cpu["fits"][0]["Y1"], rel=2e-4)


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_a_long_vulkan_advance_takes_every_step_it_was_asked_for(runs, precision):
    """lavapipe ends a shader's loops after 65,535 iterations in all: one launch of 2,000 strip steps
    used to stop after 465 (the step counters said so) with its last force sum cut short. Each layout's
    advance of STEPS steps (the layouts case) took them all, in every system."""
    res = _case(runs, f"vulkan-{precision}", "layouts")
    assert res["steps"] == [[STEPS] * res["n"]] * len(res["layouts"]) and len(res["layouts"]) >= 2


def test_one_small_system_on_vulkan_keeps_its_grain_types(runs):
    """tests/test_physics.py::test_zero_k_pair_feels_no_binding under TAIGRAN_TEST_ARCH=vulkan: two
    interstitials (k_II = 0) must feel no binding. With one system, the per-system energies' kernel
    (set_energy) used to overwrite the second grain's type on lavapipe, which then read as adhesive
    (Taichi issue 8803; state.FieldSet gives each element size its own SNode tree)."""
    res = _case(runs, "vulkan-f64", "grain_types")
    assert res["gtype"] == [[2, 2]] and res["force"] == 0.0, res


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_no_two_fields_of_a_state_share_memory_on_vulkan(runs, precision):
    """Measured before state.FieldSet (2026-12-17): for B = 1 and 3 ``status`` aliased ``c0`` (Gear's
    corrector constant: a 3/20 system's c0 lost its low word to every status write) and ``gtype``
    aliased ``e_fail``; for B = 1, N = 3 ``end`` aliased ``diam``; for B = 5 ``end`` aliased the pair
    parameters. Taichi's SPIR-V backends pack a tree's fields by size without padding and address an
    8-byte element at 4 mod 8 one slot low (Taichi issue 8803). Scanned at those shapes (B = 1 and 3 with
    N = 2, B = 1 with N = 3, B = 5 with N = 4)."""
    res = _case(runs, f"vulkan-{precision}", "alias_scan")
    assert res["fields"] == 31
    assert res["clobbered"] == []


@pytest.mark.parametrize("precision, tol", [("f64", 2e-12), ("f32", 2e-3)])
def test_the_threads_layout_on_vulkan_matches_vulkans_other_layouts_bit_for_bit(runs, precision, tol):
    """On lavapipe the threads layout gives the fields loop's bits and (float64) the register loop's, as on
    the CPU (tests/test_threads.py); against the CPU's positions after STEPS steps of the strain scene's
    six strips it differs by the binding's last bit grown by the dynamics (module docstring): measured
    after 3,000 steps 2.6e-13 in f64 and 1.4e-4 in f32 (2026-12-17), asserted 2e-12 and 2e-3 (the
    difference grows with the steps: 1,000 stay within it)."""
    res = _case(runs, f"vulkan-{precision}", "layouts")
    _case(runs, f"cpu-{precision}", "layouts")
    assert res["layouts"] == ["threads", "batched", "registers"][: 3 if precision == "f64" else 2] and res["n"] == 6
    gpu = np.load(runs[1] / f"layouts-vulkan-{precision}" / "layouts.npy")
    cpu = np.load(runs[1] / f"layouts-cpu-{precision}" / "layouts.npy")[0]
    for other in gpu[1:]:
        np.testing.assert_array_equal(gpu[0], other)
    assert np.abs(gpu[0] - cpu).max() < tol
