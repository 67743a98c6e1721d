"""The engine: diagrams, the schedule, the interpreted and compiled simulators, batches, the python-control bridge.

Generic: nothing here knows the levitated ball. The paper's observers and loops
are in :mod:`systems.maglev`.
"""

from .batch import run_seed, seed_params, simulate_batch
from .bridge import (
    ApproximationWarning,
    LinearizationError,
    OperatingPointWarning,
    TimePeriodicWarning,
    initial_state,
    linearize,
    loop_transfer,
    margins,
    operating_point,
    to_control,
)
from .compiler import CompiledDiagram, NotCompilableError, compile_diagram
from .diagram import Diagram
from .errors import DiagramError, SimulationError
from .floquet import Floquet, floquet
from .result import Result
from .schedule import Schedule
from .simulate import EngineFallbackWarning, simulate

__all__ = [
    "Diagram",
    "DiagramError",
    "Schedule",
    "simulate",
    "SimulationError",
    "EngineFallbackWarning",
    "Result",
    "simulate_batch",
    "run_seed",
    "seed_params",
    "compile_diagram",
    "CompiledDiagram",
    "NotCompilableError",
    "to_control",
    "linearize",
    "loop_transfer",
    "margins",
    "floquet",
    "Floquet",
    "ApproximationWarning",
    "operating_point",
    "initial_state",
    "LinearizationError",
    "OperatingPointWarning",
    "TimePeriodicWarning",
]


def __getattr__(name: str):
    # the paper's systems were exported from here before systems.maglev held them
    import importlib

    maglev = importlib.import_module(".maglev", __name__)
    if name in maglev.__all__:
        import warnings

        warnings.warn(
            f"systems.{name} moved to systems.maglev.{name}; import it from there (the old name goes in the next release)",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(maglev, name)
    raise AttributeError(f"module 'systems' has no attribute {name!r}")
