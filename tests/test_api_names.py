"""The engine classes are named after their layouts; the older names stay the same classes."""

import taigran
from taigran.engine import select
from taigran.engine.threads import ThreadsEngine, ThreadSimulation


def test_each_layout_has_its_engine_class_and_the_old_names_still_work():
    assert taigran.Simulation is taigran.BatchedEngine and taigran.LargeSimulation is taigran.GrainsEngine
    assert ThreadSimulation is ThreadsEngine is taigran.ThreadsEngine
    assert taigran.GrainsEngine.layout == "grains"
    for name in ("BatchedEngine", "GrainsEngine", "ThreadsEngine", "Simulation", "LargeSimulation"):
        assert name in taigran.__all__
    # make_engine builds the classes by their layout names
    assert {"BatchedEngine", "GrainsEngine", "ThreadsEngine"} <= set(vars(select))
