"""Signal sources: blocks with outputs and no inputs.

``Step`` and ``Pulse`` are piecewise constant: they are sampled once per
integration step (discrete, no state, ``sample_period=None``) and held over the
step. Evaluated at every Runge-Kutta stage, a switch at ``t_k + dt`` would
already show at the last stage of the step before it, and integrating them
would cost an O(dt) error; held, a switch on the grid is integrated exactly.
"""

from __future__ import annotations

import math

import numpy as np

from .base import Block, Param, param_index
from .linalg import copy_into
from .timing import TOL as _TOL
from .timing import reached
from .validate import finite, finite_array, in_range, nonnegative, positive

__all__ = ["Constant", "Step", "Pulse", "Sine", "Clock", "Ramp"]

_CONSTANT = param_index("Constant", ("value", None))
_STEP = param_index("Step", "time", "before", "after")
_PULSE = param_index("Pulse", "low", "high", "period", "duty", "delay")
_SINE = param_index("Sine", "amplitude", "frequency", "phase", "offset")
_RAMP = param_index("Ramp", "slope", "start", "initial")


class Constant(Block):
    """A constant output ``y = value`` (a scalar or a vector).

    Examples
    --------
    >>> Constant(2.5).output_width
    1
    """

    param_index = _CONSTANT

    def __init__(self, value) -> None:
        v = np.atleast_1d(finite_array("Constant", "value", value)).ravel()
        if v.size == 0:
            raise ValueError("Constant: value must have at least one entry (its size is that of y), got none")
        super().__init__(outputs={"y": v.size}, params={"value": v})

    @staticmethod
    def output(t, x, u, p, y):
        copy_into(y, p, _CONSTANT.value)


class Step(Block):
    """``before`` until ``time``, then ``after``."""

    param_index = _STEP

    def __init__(self, time: float, before: float = 0.0, after: float = 1.0) -> None:
        params = {
            "time": Param(time, finite, unit="s"),
            "before": Param(before, finite),
            "after": Param(after, finite),
        }
        super().__init__(outputs={"y": 1}, params=params, state="discrete")

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = p[_STEP.after] if reached(t, p[_STEP.time]) else p[_STEP.before]


class Pulse(Block):
    """A pulse train: ``high`` for ``duty * period``, then ``low``, from ``delay`` on.

    Before ``delay`` the output is ``low``.
    """

    param_index = _PULSE

    def __init__(self, low: float, high: float, period: float, duty: float = 0.5, delay: float = 0.0) -> None:
        params = {
            "low": Param(low, finite),
            "high": Param(high, finite),
            "period": Param(period, positive, unit="s"),
            "duty": Param(duty, in_range(0.0, 1.0)),
            "delay": Param(delay, nonnegative, unit="s"),
        }
        super().__init__(outputs={"y": 1}, params=params, state="discrete")

    @staticmethod
    def output(t, x, u, p, y):
        low, high, period = p[_PULSE.low], p[_PULSE.high], p[_PULSE.period]
        duty, delay = p[_PULSE.duty], p[_PULSE.delay]
        tau = (t - delay) / period
        if tau < -_TOL:
            y[0] = low
            return
        phase = tau - math.floor(tau + _TOL)
        y[0] = high if phase < duty - _TOL else low


class Sine(Block):
    """``offset + amplitude sin(2 pi frequency t + phase)``, frequency in Hz."""

    param_index = _SINE

    def __init__(self, amplitude: float, frequency: float, phase: float = 0.0, offset: float = 0.0) -> None:
        params = {
            "amplitude": Param(amplitude, finite),
            "frequency": Param(frequency, nonnegative, unit="Hz"),
            "phase": Param(phase, finite, unit="rad"),
            "offset": Param(offset, finite),
        }
        super().__init__(outputs={"y": 1}, params=params)

    @staticmethod
    def output(t, x, u, p, y):
        phase = 2.0 * math.pi * p[_SINE.frequency] * t + p[_SINE.phase]
        y[0] = p[_SINE.offset] + p[_SINE.amplitude] * math.sin(phase)


class Clock(Block):
    """``y = t``, the simulation time [s], at every integration stage.

    Examples
    --------
    >>> float(Clock().evaluate(1.25)[0][0])
    1.25
    """

    def __init__(self) -> None:
        super().__init__(outputs={"y": 1})

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = t


class Ramp(Block):
    """``initial`` until ``start``, then ``initial + slope (t - start)``, at every integration stage.

    Continuous in time, so a ``start`` off the step grid costs Runge-Kutta
    integration only a kink, not a jump.

    Parameters
    ----------
    slope : float
        Per second.
    start : float
        When the ramp starts [s].
    initial : float
        The output before it.

    Examples
    --------
    >>> ramp = Ramp(2.0, start=1.0, initial=-1.0)
    >>> [float(ramp.evaluate(t)[0][0]) for t in (0.0, 1.0, 1.5)]
    [-1.0, -1.0, 0.0]
    """

    param_index = _RAMP

    def __init__(self, slope: float, start: float = 0.0, initial: float = 0.0) -> None:
        params = {
            "slope": Param(slope, finite),  # per second, in the unit of y
            "start": Param(start, finite, unit="s"),
            "initial": Param(initial, finite),
        }
        super().__init__(outputs={"y": 1}, params=params)

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = p[_RAMP.initial] + p[_RAMP.slope] * max(t - p[_RAMP.start], 0.0)
