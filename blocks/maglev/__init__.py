"""The paper's blocks: the levitated ball, its observers' pieces and controllers, the Kalman baseline.

Everything here depends on :class:`BallParams`; the generic library (``blocks``) does not.
"""

from .controllers import BACKSTEPPING_GAINS, IDA_PBC_GAINS, IDAPBC, BacksteppingIntegral, IntegralStateFeedback
from .digital import DigitalSensorless
from .kalman import KALMAN_STATES, KalmanObserver
from .observers import (
    AlgebraicFlux,
    FluxObserver,
    KKLMomentumObserver,
    LuenbergerMomentumObserver,
    VirtualOutput,
    project_below,
)
from .plant import EXPERIMENT_PARAMS, SIMULATION_PARAMS, BallParams, LevitatedBall
from .sensorless import AdaptiveFlux, FluxErrorGain, FluxPosition, ripple_correction

__all__ = [
    "BallParams",
    "SIMULATION_PARAMS",
    "EXPERIMENT_PARAMS",
    "LevitatedBall",
    "VirtualOutput",
    "AlgebraicFlux",
    "FluxObserver",
    "KKLMomentumObserver",
    "LuenbergerMomentumObserver",
    "project_below",
    "IDAPBC",
    "BacksteppingIntegral",
    "IntegralStateFeedback",
    "IDA_PBC_GAINS",
    "BACKSTEPPING_GAINS",
    "FluxPosition",
    "FluxErrorGain",
    "AdaptiveFlux",
    "ripple_correction",
    "KalmanObserver",
    "DigitalSensorless",
    "KALMAN_STATES",
]
