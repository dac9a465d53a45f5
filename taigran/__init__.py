"""taigran: 2-D granular molecular dynamics in Taichi.

The public API; the command line (``python -m taigran.scene``) uses nothing else.
"""

__version__ = "0.1.0"

from . import backend  # noqa: E402  (sets Taichi's environment before anything imports it)
from .analysis import ModulusFit, fit_modulus  # noqa: E402
from .config import Scene, load_scene, scene_names  # noqa: E402
from .engine import (  # noqa: E402
    BatchedEngine,
    Fire,
    GrainsEngine,
    LargeSimulation,
    SettleCriteria,
    Simulation,
    SystemSpec,
    ThreadsEngine,
    make_engine,
)
from .errors import InputError, SimulationDiverged, TaigranError  # noqa: E402
from .lattice import Lattice, concentration, enumerate_configs, format_config, parse_config  # noqa: E402
from .model import Model, collision_analytic  # noqa: E402
from .observers import Attached, Progress, ProgressBar  # noqa: E402
from .physics.timestep import TimeStepWarning, advise  # noqa: E402
from .physics.truncation import truncation_report  # noqa: E402
from .runner import RunRecord, run_scene, write_outputs  # noqa: E402

LargeFire = Fire  # one FIRE for every engine layout


__all__ = [
    "TimeStepWarning",
    "advise",
    "Attached",
    "Fire",
    "LargeFire",
    "GrainsEngine",
    "LargeSimulation",
    "BatchedEngine",
    "ThreadsEngine",
    "InputError",
    "Lattice",
    "Model",
    "ModulusFit",
    "Progress",
    "ProgressBar",
    "RunRecord",
    "Scene",
    "SettleCriteria",
    "SimulationDiverged",
    "Simulation",
    "SystemSpec",
    "TaigranError",
    "backend",
    "collision_analytic",
    "concentration",
    "enumerate_configs",
    "fit_modulus",
    "format_config",
    "load_scene",
    "make_engine",
    "parse_config",
    "run_scene",
    "scene_names",
    "truncation_report",
    "write_outputs",
]
