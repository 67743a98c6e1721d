"""Systems made of blocks: diagrams, the scheduler and the paper's assembled systems."""

from .batch import run_seed, seed_params, simulate_batch
from .bridge import LinearizationError, TimePeriodicWarning, initial_state, linearize, operating_point, to_control
from .compiler import CompiledDiagram, NotCompilableError
from .compiler import compile as compile  # systems.compile, as the issue names it; kept out of __all__
from .compiler import compile as compile_diagram
from .diagram import Diagram
from .errors import DiagramError, SimulationError
from .loops import ClosedLoop, experiment_loop, paper_loop, pulse_reference
from .observer import EXPERIMENT_TUNING, SIMULATION_TUNING, AdaptiveObserver, ObserverTuning
from .prop5 import MonolithicObserver, Prop5Observer
from .result import Result
from .schedule import Schedule
from .sensorless import SENSORLESS_TUNING, SensorlessObserver, SensorlessTuning
from .sensorless_loop import integral_gains, sensorless_loop
from .simulate import EngineFallbackWarning, simulate
from .sliding_window import (
    SLIDING_WINDOW_TUNING,
    SlidingWindowObserver,
    SlidingWindowTuning,
    SlidingWindowVirtualOutput,
)

__all__ = [
    "to_control",
    "linearize",
    "operating_point",
    "initial_state",
    "LinearizationError",
    "TimePeriodicWarning",
    "compile_diagram",
    "CompiledDiagram",
    "NotCompilableError",
    "EngineFallbackWarning",
    "simulate_batch",
    "run_seed",
    "seed_params",
    "Diagram",
    "DiagramError",
    "Result",
    "Schedule",
    "SimulationError",
    "simulate",
    "AdaptiveObserver",
    "ObserverTuning",
    "SIMULATION_TUNING",
    "EXPERIMENT_TUNING",
    "Prop5Observer",
    "MonolithicObserver",
    "ClosedLoop",
    "paper_loop",
    "experiment_loop",
    "pulse_reference",
    "SlidingWindowVirtualOutput",
    "SlidingWindowObserver",
    "SlidingWindowTuning",
    "SLIDING_WINDOW_TUNING",
    "SensorlessObserver",
    "SensorlessTuning",
    "SENSORLESS_TUNING",
    "sensorless_loop",
    "integral_gains",
]
