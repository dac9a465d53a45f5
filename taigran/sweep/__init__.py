"""Sweeps: a scene over grids of values (and its own enumerations), point by point, on Dask or here.

``python -m taigran.sweep SCENE --grid key=[v1,v2] ...``; from Python ``build_points`` and
``run_sweep``. One job per module: ``points`` (the grid, ids), ``tasks`` (grouping, running one,
splitting a batch), ``backends`` (serial, Dask), ``table`` (sweep.csv, the summary per C),
``driver`` (the whole sweep), ``cli``.
"""

from .driver import SweepInterrupted, SweepOutcome, run_sweep
from .points import EXCLUDED, Point, SweepSpec, build_points, point_id, read_sweep_file
from .tasks import Task, make_tasks, run_task

__all__ = [
    "EXCLUDED",
    "Point",
    "SweepInterrupted",
    "SweepOutcome",
    "SweepSpec",
    "Task",
    "build_points",
    "make_tasks",
    "point_id",
    "read_sweep_file",
    "run_sweep",
    "run_task",
]
