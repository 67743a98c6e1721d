"""The paper's systems: the adaptive observer, Prop. 5, the closed loops, the baselines, the sensorless scheme.

Built from :mod:`blocks.maglev` and the generic engine of :mod:`systems`; the
engine does not import this package.
"""

from .loops import ClosedLoop, experiment_loop, paper_loop, pulse_reference
from .observer import EXPERIMENT_TUNING, SIMULATION_TUNING, AdaptiveObserver, ObserverTuning
from .prop5 import MonolithicObserver, Prop5Observer
from .sensorless import SENSORLESS_TUNING, SensorlessObserver, SensorlessTuning
from .sensorless_loop import integral_gains, sensorless_loop
from .sliding_window import (
    SLIDING_WINDOW_TUNING,
    SlidingWindowObserver,
    SlidingWindowTuning,
    SlidingWindowVirtualOutput,
)

__all__ = [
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
