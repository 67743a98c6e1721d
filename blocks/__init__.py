"""The block library: the protocol and primitive blocks, organised by kind."""

from .base import Block, DelayedInput, Param, Port, Relation
from .continuous import LTI, HighPass, Integrator, LowPass
from .controllers import IDAPBC, BacksteppingIntegral, IntegralStateFeedback
from .delays import WZOH, Delay
from .discrete import DiscreteLTI, ZeroOrderHold
from .estimators import GradientEstimator
from .functions import Function, Gain, Product, ScheduledGain, Sum, TimeSwitch
from .kalman import KALMAN_STATES, KalmanObserver
from .noise import GaussianNoise, UniformNoise
from .observers import (
    AlgebraicFlux,
    FluxObserver,
    KKLMomentumObserver,
    LuenbergerMomentumObserver,
    VirtualOutput,
    project_below,
)
from .plant import EXPERIMENT_PARAMS, SIMULATION_PARAMS, BallParams, LevitatedBall
from .playback import Playback
from .probing import ProbingSignal
from .sensorless import AdaptiveFlux, FluxErrorGain, FluxPosition, ripple_correction
from .sensors import CurrentSensor
from .sources import Constant, Pulse, Sine, Step

__all__ = [
    "KalmanObserver",
    "KALMAN_STATES",
    "Playback",
    "Block",
    "DelayedInput",
    "Param",
    "Port",
    "Relation",
    "Constant",
    "Step",
    "Pulse",
    "Sine",
    "Gain",
    "Sum",
    "Product",
    "Function",
    "Integrator",
    "LTI",
    "LowPass",
    "HighPass",
    "DiscreteLTI",
    "ZeroOrderHold",
    "Delay",
    "WZOH",
    "UniformNoise",
    "GaussianNoise",
    "BallParams",
    "SIMULATION_PARAMS",
    "EXPERIMENT_PARAMS",
    "LevitatedBall",
    "ProbingSignal",
    "CurrentSensor",
    "GradientEstimator",
    "project_below",
    "VirtualOutput",
    "AlgebraicFlux",
    "FluxObserver",
    "KKLMomentumObserver",
    "LuenbergerMomentumObserver",
    "IDAPBC",
    "BacksteppingIntegral",
    "IntegralStateFeedback",
    "ScheduledGain",
    "TimeSwitch",
    "FluxPosition",
    "FluxErrorGain",
    "AdaptiveFlux",
    "ripple_correction",
]
