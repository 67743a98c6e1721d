"""Nonlinear blocks: saturation, dead zone, quantizer, switch, relay with hysteresis, rate limiter.

Each declares where it is not smooth (``Block.nonsmooth``). The python-control
bridge linearizes such a block with its own slopes between those points (1 or 0
for a saturation, 0 for a quantizer or a relay) and, at one of them, refuses
with the block's declaration in the message. Saturation, dead zone, quantizer
and switch are static maps evaluated at every integration stage; the relay and
the rate limiter have a memory, a discrete state updated at each sample hit
(every integration step for the relay by default) and held in between.
"""

from __future__ import annotations

import math
import operator

import numpy as np
from numba.extending import register_jitable

from .base import Block, Param, Relation, param_index
from .functions import Function
from .validate import each_of, finite, finite_array, positive, positive_int

__all__ = ["Saturation", "DeadZone", "Quantizer", "Switch", "Relay", "RateLimiter"]


def _bounds(lower: float, upper: float) -> tuple[dict, list[Relation]]:
    """The parameters ``lower <= upper`` of a block with two bounds."""
    params = {"lower": Param(lower, finite), "upper": Param(upper, finite)}
    return params, [Relation(("lower", "upper"), operator.le, "lower <= upper")]


_SATURATION = param_index("Saturation", "lower", "upper")


class Saturation(Block):
    """``y = min(max(u, lower), upper)`` entry by entry: an actuator's limits.

    Direct feedthrough. Its slope is 1 between the limits and 0 outside them.

    Parameters
    ----------
    lower, upper : float
        The limits, ``lower <= upper``.
    size : int
        Width of ``u`` and ``y``.

    Examples
    --------
    >>> y, _ = Saturation(0.0, 1.0, size=3).evaluate(0.0, u=[-0.5, 0.25, 2.0])
    >>> y.tolist()
    [0.0, 0.25, 1.0]
    """

    param_index = _SATURATION
    nonsmooth = "has kinks where an entry of u reaches lower or upper (y = min(max(u, lower), upper))"

    def __init__(self, lower: float, upper: float, size: int = 1) -> None:
        n = positive_int("Saturation", "size", size)
        params, relations = _bounds(lower, upper)
        super().__init__(inputs={"u": n}, outputs={"y": n}, params=params, relations=relations, feedthrough=True)

    @staticmethod
    def output(t, x, u, p, y):
        lo, hi = p[_SATURATION.lower], p[_SATURATION.upper]
        for i in range(y.size):
            y[i] = min(max(u[i], lo), hi)


_DEADZONE = param_index("DeadZone", "lower", "upper")


class DeadZone(Block):
    """Zero on ``[lower, upper]``, ``u - upper`` above it, ``u - lower`` below it, entry by entry.

    Direct feedthrough. Its slope is 0 inside the zone and 1 outside it.

    Parameters
    ----------
    lower, upper : float
        The ends of the zone, ``lower <= upper``.
    size : int
        Width of ``u`` and ``y``.

    Examples
    --------
    >>> y, _ = DeadZone(-0.5, 0.5, size=3).evaluate(0.0, u=[-2.0, 0.25, 1.5])
    >>> y.tolist()
    [-1.5, 0.0, 1.0]
    """

    param_index = _DEADZONE
    nonsmooth = "has kinks where an entry of u reaches lower or upper (the ends of the dead zone)"

    def __init__(self, lower: float, upper: float, size: int = 1) -> None:
        n = positive_int("DeadZone", "size", size)
        params, relations = _bounds(lower, upper)
        super().__init__(inputs={"u": n}, outputs={"y": n}, params=params, relations=relations, feedthrough=True)

    @staticmethod
    def output(t, x, u, p, y):
        lo, hi = p[_DEADZONE.lower], p[_DEADZONE.upper]
        for i in range(y.size):
            v = u[i]
            y[i] = v - hi if v > hi else (v - lo if v < lo else 0.0)


_QUANTIZER = param_index("Quantizer", "step", "offset")


class Quantizer(Block):
    """``y = offset + step round((u - offset) / step)`` entry by entry (halves round up): an ADC's levels.

    The output levels are ``offset + k step``; combine with a
    :class:`Saturation` for the converter's range. Direct feedthrough; its
    slope is 0 between the jumps, so the bridge linearizes it as a zero gain.

    Parameters
    ----------
    step : float
        The quantum (one least significant bit), > 0.
    offset : float
        The level that ``k = 0`` stands for.
    size : int
        Width of ``u`` and ``y``.

    Examples
    --------
    >>> y, _ = Quantizer(0.5, offset=0.1, size=3).evaluate(0.0, u=[0.0, 0.36, -0.9])
    >>> [round(float(v), 12) for v in y]
    [0.1, 0.6, -0.9]
    """

    param_index = _QUANTIZER
    nonsmooth = "jumps by step where (u - offset) / step crosses a whole number plus one half (between levels)"

    def __init__(self, step: float, offset: float = 0.0, size: int = 1) -> None:
        n = positive_int("Quantizer", "size", size)
        params = {"step": Param(step, positive), "offset": Param(offset, finite)}
        super().__init__(inputs={"u": n}, outputs={"y": n}, params=params, feedthrough=True)

    @staticmethod
    def output(t, x, u, p, y):
        q, c = p[_QUANTIZER.step], p[_QUANTIZER.offset]
        for i in range(y.size):
            y[i] = c + q * math.floor((u[i] - c) / q + 0.5)


_SWITCH = param_index("Switch", "threshold", "strict")
_STRICT = each_of((0.0, 1.0), "0 (control >= threshold passes u1) or 1 (control > threshold passes u1)")


class Switch(Block):
    """``y = u1`` while ``control >= threshold`` (``criterion=">"``: while ``control > threshold``), else ``u2``.

    Inputs ``u1``, ``u2`` (``size`` wide) and the scalar ``control``;
    direct feedthrough from all three. Evaluated at every integration stage:
    for a switch at a known time, :class:`blocks.TimeSwitch` switches on the
    step grid instead.

    Parameters
    ----------
    threshold : float
    criterion : {">=", ">"}
        How ``control`` is compared with ``threshold``; the parameter
        ``strict`` (0 or 1) holds it.
    size : int
        Width of ``u1``, ``u2`` and ``y``.

    Examples
    --------
    >>> sw = Switch(0.5)
    >>> [float(sw.evaluate(0.0, u=[1.0, 2.0, c])[0][0]) for c in (0.0, 0.5, 1.0)]
    [2.0, 1.0, 1.0]
    """

    param_index = _SWITCH
    nonsmooth = "jumps from u1 to u2 where control crosses threshold (wherever u1 and u2 differ)"

    def __init__(self, threshold: float = 0.0, criterion: str = ">=", size: int = 1) -> None:
        if criterion not in (">=", ">"):
            raise ValueError(f"Switch: criterion must be '>=' or '>', got {criterion!r}")
        n = positive_int("Switch", "size", size)
        params = {"threshold": Param(threshold, finite), "strict": Param(float(criterion == ">"), _STRICT)}
        super().__init__(inputs={"u1": n, "u2": n, "control": 1}, outputs={"y": n}, params=params, feedthrough=True)

    @staticmethod
    def output(t, x, u, p, y):
        n = y.size
        c, th = u[2 * n], p[_SWITCH.threshold]
        first = c > th if p[_SWITCH.strict] != 0.0 else c >= th
        off = 0 if first else n
        for i in range(n):
            y[i] = u[off + i]


_RELAY = param_index("Relay", "on", "off", "y_on", "y_off")


@register_jitable
def relay_is_on(state: float, u: float, on: float, off: float) -> bool:
    """Whether a relay in ``state`` (1 on, 0 off) is on at input ``u``: on from ``u >= on``, off from ``u <= off``."""
    return u >= on or (state >= 0.5 and u > off)


class Relay(Block):
    """An on/off switch with hysteresis: it turns on where ``u >= on`` and off where ``u <= off``, entry by entry.

    ``y = y_on`` while on, ``y_off`` while off; between ``off`` and ``on`` it
    keeps its state. The state (1 on, 0 off per entry) is discrete: the relay
    decides at each sample hit (every integration step by default, like
    :class:`blocks.Step`) from the input then and holds its output until the
    next, so it switches on the step grid and both engines agree exactly.
    Direct feedthrough.

    Parameters
    ----------
    on, off : float
        The switch-on and switch-off points, ``off <= on``.
    y_on, y_off : float
        The outputs while on and while off.
    initially_on : bool
    sample_period : float, optional
        Seconds between decisions; every integration step when None.
    size : int
        Width of ``u`` and ``y``.

    Notes
    -----
    The python-control bridge takes it memoryless: on where ``u >= on``, off
    where ``u <= off`` and in its initial state in between (a slope of 0;
    the initial state is where ``x=None`` linearizes). With a
    ``sample_period``, the sampled-data model uses its update itself.

    Examples
    --------
    >>> relay = Relay(on=1.0, off=-1.0)
    >>> [float(relay.evaluate(0.0, x=[s], u=[0.0])[0][0]) for s in (0.0, 1.0)]  # inside the band: its state
    [0.0, 1.0]
    """

    param_index = _RELAY
    nonsmooth = "jumps between y_off and y_on where u rises to on (while off) or falls to off (while on)"

    def __init__(
        self,
        on: float,
        off: float,
        y_on: float = 1.0,
        y_off: float = 0.0,
        initially_on: bool = False,
        sample_period: float | None = None,
        size: int = 1,
    ) -> None:
        n = positive_int("Relay", "size", size)
        params = {
            "on": Param(on, finite),
            "off": Param(off, finite),
            "y_on": Param(y_on, finite),
            "y_off": Param(y_off, finite),
        }
        super().__init__(
            inputs={"u": n},
            outputs={"y": n},
            params=params,
            relations=[Relation(("off", "on"), operator.le, "off <= on")],
            state="discrete",
            x0=np.full(n, 1.0 if initially_on else 0.0),
            sample_period=sample_period,
            feedthrough=True,
            state_names=["on"] if n == 1 else [f"on{i}" for i in range(n)],
        )

    @staticmethod
    def output(t, x, u, p, y):
        for i in range(y.size):
            y[i] = p[_RELAY.y_on] if relay_is_on(x[i], u[i], p[_RELAY.on], p[_RELAY.off]) else p[_RELAY.y_off]

    @staticmethod
    def update(t, x, u, p, xn):
        for i in range(xn.size):
            xn[i] = 1.0 if relay_is_on(x[i], u[i], p[_RELAY.on], p[_RELAY.off]) else 0.0

    def continuous_equivalent(self, p):
        """The memoryless relay in its initial state between the switching points (see Notes)."""
        n = self.output_width
        params = {name: p[self.param_slices[name]][0] for name in self.param_names}
        frozen = Function(
            _frozen_relay, {"u": n}, {"y": n}, params={**params, "state": self.x0.copy()}, param_index=_FROZEN
        )
        return frozen, frozen.p.copy()


_FROZEN = param_index("FrozenRelay", "on", "off", "y_on", "y_off", ("state", None))


def _frozen_relay(t, u, p, y):
    for i in range(y.size):
        on = relay_is_on(p[_FROZEN.state + i], u[i], p[_FROZEN.on], p[_FROZEN.off])
        y[i] = p[_FROZEN.y_on] if on else p[_FROZEN.y_off]


_RATE = param_index("RateLimiter", "rising", "falling", "sample_period")


class RateLimiter(Block):
    """``y[k] = y[k-1] + clip(u[k] - y[k-1], -falling T, rising T)``: a slew-rate limit, entry by entry.

    The output rises by at most ``rising`` and falls by at most ``falling``
    per second, in steps of the sample period ``T``; its state is the last
    output. Discrete, held between hits, direct feedthrough. Without a
    continuous equivalent: the bridge linearizes it in the sampled-data model
    (``sampled=None``), where it is the identity while the limit does not act.

    Parameters
    ----------
    rising, falling : float
        The largest rates up and down, per second, > 0; ``falling`` is
        ``rising`` by default.
    sample_period : float
        ``T`` [s].
    y0 : float or array_like
        The output before the first sample.
    size : int
        Width of ``u`` and ``y``.

    Examples
    --------
    >>> rl = RateLimiter(2.0, sample_period=0.1)  # at most 0.2 per sample
    >>> y, xn = rl.evaluate(0.0, x=[0.0], u=[1.0])
    >>> float(y[0]), float(xn[0])
    (0.2, 0.2)
    """

    param_index = _RATE
    nonsmooth = "has kinks where u - y[k-1] reaches rising T or -falling T (where the limit starts to act)"

    def __init__(
        self, rising: float, falling: float | None = None, *, sample_period: float, y0=0.0, size: int = 1
    ) -> None:
        n = positive_int("RateLimiter", "size", size)
        T = positive("RateLimiter", "sample_period", sample_period)
        y0 = np.atleast_1d(finite_array("RateLimiter", "y0", y0)).ravel()
        if y0.size not in (1, n):
            raise ValueError(f"RateLimiter: y0 takes 1 or size = {n} values, got {y0.size}")
        params = {
            "rising": Param(rising, positive, unit="1/s"),
            "falling": Param(rising if falling is None else falling, positive, unit="1/s"),
            "sample_period": Param(T, positive, unit="s", structural="the sample period, which the schedule holds"),
        }
        super().__init__(
            inputs={"u": n},
            outputs={"y": n},
            params=params,
            state="discrete",
            x0=np.broadcast_to(y0, (n,)),
            sample_period=T,
            feedthrough=True,
            state_names=["y_prev"] if n == 1 else [f"y_prev{i}" for i in range(n)],
        )

    @staticmethod
    def output(t, x, u, p, y):
        limited_step(x, u, p, y)

    @staticmethod
    def update(t, x, u, p, xn):
        limited_step(x, u, p, xn)


@register_jitable
def limited_step(x, u, p, out):
    """``out = x + clip(u - x, -falling T, rising T)``: a RateLimiter's output, which is also its next state."""
    T = p[_RATE.sample_period]
    up, down = p[_RATE.rising] * T, -p[_RATE.falling] * T
    for i in range(out.size):
        out[i] = x[i] + min(max(u[i] - x[i], down), up)
