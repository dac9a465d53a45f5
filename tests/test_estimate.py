"""The cost estimate before a run: its arithmetic, its stages per protocol, and when it warns."""

import math
import warnings

import pytest

from taigran import estimate
from taigran.config import load_scene

BIG_ALL_PAIRS = ["assembly.columns=40", "assembly.rows=26", 'assembly.config=""', "protocol.window=lattice"]
FRICTION = ["model.tangential=linear_history", "model.k_t=20", "model.mu=0.3"]


def test_all_pairs_stage_counts_every_pair_and_every_step():
    scene = load_scene("strain", BIG_ALL_PAIRS)
    (stage,) = estimate.stages_of(scene)
    n = stage.grains
    assert stage.layout == "batched" and stage.pairs == n * (n - 1) / 2
    assert stage.systems == len(scene.protocol.strains)
    assert stage.steps == math.ceil(scene.protocol.t_final / scene.integrator.dt) and stage.bounded
    # Systems run one per thread: twice the threads halves the time only while systems remain.
    ns = estimate.NS_PER_PAIR_FIELDS
    assert stage.seconds(1) == pytest.approx(stage.systems * stage.steps * stage.pairs * ns * 1e-9)
    assert stage.seconds(stage.systems) == pytest.approx(stage.seconds(1) / stage.systems)
    assert stage.seconds(1000) == stage.seconds(stage.systems)


def test_the_40_by_26_all_pairs_strain_warns_with_what_would_shorten_it():
    scene = load_scene("strain", BIG_ALL_PAIRS)
    with pytest.warns(estimate.LongRunWarning) as record:
        est = estimate.warn_if_long(scene, threads=2)
    assert est.seconds > 3600  # hours of stepping, as a user found out the hard way
    text = str(record[0].message)
    assert "up to" in text and ("h of stepping" in text or "min of stepping" in text)
    assert "model.cutoff" in text and "settle=fire" in text and "fewer strains" in text
    # with friction FIRE is refused (it does not move the angles): the hints do not send a user there
    with pytest.warns(estimate.LongRunWarning) as record:
        estimate.warn_if_long(load_scene("strain", [*BIG_ALL_PAIRS, *FRICTION]), threads=2)
    assert "settle=fire" not in str(record[0].message) and "fewer strains" in str(record[0].message)


def test_friction_is_estimated_at_its_measured_cost_in_each_layout():
    """A frictional strip runs in the register layout (its pairs kernel) at FRICTION_COST times the layout's
    frictionless rate, a larger frictional system in the fields loop at its own factor; the rest state before it
    is settled frictionless, and the cell list costs more too."""
    plain, rough = (estimate.estimate(load_scene("strain", over), threads=1) for over in ([], FRICTION))
    (rest0, md0), (rest1, md1) = plain.stages, rough.stages
    assert rest1 == rest0 and not rest1.rotating and md1.rotating and not md0.rotating
    assert md0.layout == md1.layout == "registers"
    want = md1.systems * md1.steps * md1.pairs * estimate.NS_PER_PAIR_REGISTERS * estimate.FRICTION_COST["registers"]
    assert md1.seconds(1) == pytest.approx(want * 1e-9) and md1.seconds(1) > md0.seconds(1)
    wide = ["assembly.columns=20", "assembly.rows=10", 'assembly.config=""']  # 190 grains: the fields loop
    big = estimate.estimate(load_scene("strain", [*wide, *FRICTION]), threads=1).stages[-1]
    want = big.systems * big.steps * big.pairs * estimate.NS_PER_PAIR_FIELDS * estimate.FRICTION_COST["batched"]
    assert big.layout == "batched" and big.seconds(1) == pytest.approx(want * 1e-9)
    md = ["protocol.settle=md"]  # (FIRE does not move the angles)
    block0, block1 = (
        estimate.estimate(load_scene("block", over), threads=1).stages[-1] for over in (md, [*md, *FRICTION])
    )
    assert block1.layout == block0.layout == "grains"
    assert block1.seconds(1) == pytest.approx(block0.seconds(1) * estimate.FRICTION_COST["grains"])


@pytest.mark.parametrize("name", ["strain", "collide", "table1", "block"])
def test_shipped_scenes_do_not_warn(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error", estimate.LongRunWarning)
        est = estimate.warn_if_long(load_scene(name), threads=2)
    assert est is not None and est.stages and est.seconds < estimate.WARN_SECONDS


def test_reproduce_has_one_stage_per_mode_and_the_cell_list_is_chosen_like_the_engine():
    scene = load_scene("table1")
    stages = estimate.stages_of(scene)
    assert [s.label for s in stages] == ["reproduce (paper)", "reproduce (FIRE)"]
    assert stages[0].steps == round(scene.protocol.t_paper / scene.protocol.paper_dt)
    block = estimate.stages_of(load_scene("block"))[0]
    from taigran.engine.plan import use_large

    assert (block.layout == "grains") == use_large(block.grains, block.cutoff)
    # FIRE's typical iterations stay below its cap; the cell list visits ~pi rc^2 / sqrt(3) pairs per grain.
    assert block.typical_steps < block.steps
    assert block.pairs == pytest.approx(block.grains * math.pi * 2.5**2 / math.sqrt(3))


def test_collide_steps_cover_the_approach():
    scene = load_scene("collide", ["protocol.gap=10.0"])
    (stage,) = estimate.stages_of(scene)
    assert stage.steps * scene.integrator.dt >= 10.0 / scene.protocol.speed


def test_formatting():
    assert estimate.format_seconds(0.2) == "< 1 s"
    assert estimate.format_seconds(30) == "~30 s"
    assert estimate.format_seconds(600) == "~10 min"
    assert estimate.format_seconds(7200) == "~2.0 h"


def test_the_cli_says_so_before_any_work(tmp_path):
    """The warning comes before Taichi starts: the run is stopped as soon as it is seen."""
    import os
    import subprocess
    import sys
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "TI_SKIP_VERSION_CHECK": "ON", "TAIGRAN_CACHE_DIR": str(root / ".ticache")}
    cmd = [sys.executable, "-m", "taigran.scene", "strain", "--set", *BIG_ALL_PAIRS, "--out", str(tmp_path / "o")]
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env, cwd=root)
    try:
        line = proc.stderr.readline()
        seen = time.perf_counter() - start
    finally:
        proc.kill()
        proc.wait()
    assert line.startswith("taigran: warning: this run is estimated at up to"), line
    assert "model.cutoff=2.5" in line
    assert seen < 30  # before the run's first chunk (hours at this size) could have finished


def test_a_rest_origin_adds_the_free_ended_settle_before_the_batch():
    """strain_origin = rest (strain, reproduce) and origin = rest (pull) settle each variant first."""
    plain = estimate.stages_of(load_scene("strain", ['protocol.strain_origin="lattice"']))
    rest = estimate.stages_of(load_scene("strain"))  # the scene's default origin
    assert rest[1:] == plain and rest[0].label.startswith("rest state") and rest[0].systems == 1
    assert rest[0].typical_steps == estimate.fire_iterations(load_scene("strain"))
    pull = estimate.stages_of(load_scene("strength_map"))
    assert [s.label for s in pull] == ["rest state (FIRE, free ends)", "pull (FIRE per increment)"]
    assert pull[0].systems == pull[1].systems == 124
    lattice = estimate.stages_of(load_scene("pull", ['protocol.origin="lattice"']))
    assert [s.label for s in lattice] == ["pull (FIRE per increment)"]


def test_a_sampled_hold_is_priced_per_sample_too():
    """The relax hold samples F every sample_every steps: each sample a chunk boundary and a force evaluation,
    most of the run's time at the scene's 25 (measured 8.46 s against 2.27 s with 21 samples)."""
    import taigran

    fine, coarse = (taigran.load_scene("relax", [f"protocol.sample_every={e}"]) for e in (25, 2000))
    hold = [s for s in fine.protocol.stages(fine) if s.label.startswith("relax")][0]
    assert hold.samples == 40_000 // 25 + 1
    one = hold._stepping(1, 1)
    assert hold.seconds(1) == pytest.approx(
        hold._stepping(1, hold.steps) + hold.samples * (estimate.US_PER_SAMPLE * 1e-6 + one)
    )
    assert estimate.estimate(fine).seconds > 10 * estimate.estimate(coarse).seconds
