"""The block library: the protocol and the generic blocks, organised by kind.

The paper's blocks (the levitated ball, its observers and controllers) are in
:mod:`blocks.maglev`.
"""

from .base import Block, DelayedInput, Param, Port, Relation, param_index
from .continuous import LTI, HighPass, Integrator, LowPass
from .delays import WZOH, Delay
from .discrete import DiscreteLTI, ZeroOrderHold
from .estimators import GradientEstimator
from .functions import Function, Gain, Product, ScheduledGain, Sum, TimeSwitch
from .noise import GaussianNoise, UniformNoise
from .playback import Playback
from .probing import ProbingSignal
from .sensors import CurrentSensor
from .sources import Constant, Pulse, Sine, Step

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
    "ProbingSignal",
    "Gain",
    "Sum",
    "Product",
    "Function",
    "ScheduledGain",
    "TimeSwitch",
    "Integrator",
    "LTI",
    "LowPass",
    "HighPass",
    "DiscreteLTI",
    "ZeroOrderHold",
    "Delay",
    "WZOH",
    "GradientEstimator",
    "UniformNoise",
    "GaussianNoise",
    "CurrentSensor",
    "Playback",
]


def __getattr__(name: str):
    # the paper's blocks were exported from here before blocks.maglev held them
    from . import maglev

    if name in maglev.__all__:
        import warnings

        warnings.warn(
            f"blocks.{name} moved to blocks.maglev.{name}; import it from there (the old name goes in the next release)",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(maglev, name)
    raise AttributeError(f"module 'blocks' has no attribute {name!r}")
