"""The block library: the protocol and the generic blocks, organised by kind.

The paper's blocks (the levitated ball, its observers and controllers) are in
:mod:`blocks.maglev`.
"""

from .base import Block, DelayedInput, Param, Port, Relation, param_index
from .continuous import LTI, HighPass, Integrator, LowPass, TransferFunction
from .delays import WZOH, Delay
from .discrete import DiscreteLTI, DiscreteObserver, DiscreteTransferFunction, ZeroOrderHold
from .estimators import GradientEstimator
from .functions import Function, Gain, Product, ScheduledGain, Sum, TimeSwitch
from .lookup import Lookup1D
from .noise import GaussianNoise, UniformNoise
from .nonlinear import DeadZone, Quantizer, RateLimiter, Relay, Saturation, Switch
from .pid import PID, DiscretePID
from .playback import Playback
from .probing import ProbingSignal
from .routing import Demux, Mux, Selector
from .sensors import CurrentSensor
from .sources import Clock, Constant, Pulse, Ramp, Sine, Step

__all__ = [
    "Block",
    "DelayedInput",
    "Param",
    "Port",
    "Relation",
    "param_index",
    "Constant",
    "Step",
    "Pulse",
    "Sine",
    "Clock",
    "Ramp",
    "ProbingSignal",
    "Gain",
    "Sum",
    "Product",
    "Function",
    "ScheduledGain",
    "TimeSwitch",
    "Lookup1D",
    "Saturation",
    "DeadZone",
    "Quantizer",
    "Switch",
    "Relay",
    "RateLimiter",
    "Mux",
    "Demux",
    "Selector",
    "Integrator",
    "LTI",
    "TransferFunction",
    "LowPass",
    "HighPass",
    "DiscreteLTI",
    "DiscreteObserver",
    "DiscreteTransferFunction",
    "ZeroOrderHold",
    "PID",
    "DiscretePID",
    "Delay",
    "WZOH",
    "GradientEstimator",
    "UniformNoise",
    "GaussianNoise",
    "CurrentSensor",
    "Playback",
]


def __getattr__(name: str):
    # the paper's blocks were exported from here before blocks.maglev held them; import_module, not
    # `from . import maglev`, which looks the name up here first and would recurse
    import importlib

    maglev = importlib.import_module(".maglev", __name__)

    if name in maglev.__all__:
        import warnings

        warnings.warn(
            f"blocks.{name} moved to blocks.maglev.{name}; import it from there (the old name goes in the next release)",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(maglev, name)
    raise AttributeError(f"module 'blocks' has no attribute {name!r}")
