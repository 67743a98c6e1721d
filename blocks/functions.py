"""Static maps: gains, sums, products, user functions, and maps that change with time."""

from __future__ import annotations

import copy
import math
import pickle
import sys
import types
from collections.abc import Callable

from numba.extending import register_jitable

from .base import Block, Param, param_index
from .timing import reached
from .validate import each_of, finite, nonnegative, positive, positive_int

__all__ = ["Gain", "Sum", "Product", "Function", "ScheduledGain", "TimeSwitch"]


_GAIN = param_index("Gain", "k")


class Gain(Block):
    """``y = k u`` elementwise on a port of ``size`` entries."""

    linear = True
    param_index = _GAIN

    def __init__(self, k: float, size: int = 1) -> None:
        size = positive_int("Gain", "size", size)
        super().__init__(inputs={"u": size}, outputs={"y": size}, params={"k": Param(k, finite)})

    @staticmethod
    def output(t, x, u, p, y):
        for j in range(y.size):
            y[j] = p[_GAIN.k] * u[j]


_SIGNS = each_of((-1.0, 1.0), "each -1 or +1")
_SUM = param_index("Sum", ("signs", None))


class Sum(Block):
    """``y = sum_j sign_j u_j``; ``signs`` is a string of ``+`` and ``-``, inputs ``u1, u2, ...``."""

    linear = True
    param_index = _SUM

    def __init__(self, signs: str = "++", size: int = 1) -> None:
        if not isinstance(signs, str) or not signs or any(c not in "+-" for c in signs):
            raise ValueError(f"Sum: signs must be a non-empty string of '+' and '-', got {signs!r} (e.g. '+-')")
        size = positive_int("Sum", "size", size)
        weights = [1.0 if c == "+" else -1.0 for c in signs]
        inputs = {f"u{j + 1}": size for j in range(len(signs))}
        super().__init__(inputs=inputs, outputs={"y": size}, params={"signs": Param(weights, _SIGNS)})

    @property
    def signs(self) -> str:
        """The signs as a string of ``+`` and ``-`` (from the parameter, so overrides show)."""
        return "".join("+" if w > 0 else "-" for w in self.p)

    @staticmethod
    def output(t, x, u, p, y):
        n = y.size
        n_in = p.size - _SUM.signs  # the signs are all of p: one per input
        for j in range(n):
            acc = 0.0
            for i in range(n_in):
                acc += p[_SUM.signs + i] * u[i * n + j]
            y[j] = acc


class Product(Block):
    """``y = u1 u2 ... un`` of scalar inputs."""

    def __init__(self, n: int = 2) -> None:
        n = positive_int("Product", "n", n)
        super().__init__(inputs=[f"u{j + 1}" for j in range(n)], outputs={"y": 1})

    @staticmethod
    def output(t, x, u, p, y):
        acc = 1.0
        for i in range(u.size):
            acc *= u[i]
        y[0] = acc


class Function(Block):
    """A static map given by a kernel ``fn(t, u, p, y)`` that writes ``y``.

    ``u`` is the concatenation of the inputs, ``p`` the parameters. Write
    ``fn`` with numpy features numba compiles, so compiled runs can use it.

    Parameters
    ----------
    fn : callable
    inputs : int or mapping name -> size
        An integer ``n`` means ``n`` scalar inputs ``u`` (n = 1) or ``u1..un``.
    outputs : int or mapping name -> size
        An integer ``n`` means ``n`` scalar outputs ``y`` (n = 1) or ``y1..yn``.
    params : mapping name -> Param or value, optional
        As for :class:`blocks.Block`: each overridable per run, checked as declared.
    feedthrough : bool
        False only for a map that ignores its inputs.
    param_index : namedtuple, optional
        The offsets ``fn`` reads ``params`` at (:func:`blocks.param_index`),
        checked against ``params``.

    Examples
    --------
    >>> from blocks import Param, param_index
    >>> from blocks.validate import positive
    >>> _SCALE = param_index("scale", "k")
    >>> def scale(t, u, p, y):
    ...     y[0] = p[_SCALE.k] * u[0]
    >>> f = Function(scale, params={"k": Param(2.0, positive, unit="V/A")}, param_index=_SCALE)
    >>> f.evaluate(0.0, u=[1.5])[0].tolist()
    [3.0]
    """

    def __init__(
        self, fn: Callable, inputs=1, outputs=1, params=None, feedthrough: bool = True, param_index=None
    ) -> None:
        if not callable(fn):
            raise TypeError(f"Function: fn must be callable fn(t, u, p, y), got {fn!r}")
        if isinstance(inputs, int):
            if inputs < 0:
                raise ValueError(f"Function: inputs must be a number of scalar inputs >= 0 or a mapping, got {inputs}")
            inputs = ["u"] if inputs == 1 else [f"u{j + 1}" for j in range(inputs)]
        if isinstance(outputs, int):
            if outputs < 1:
                raise ValueError(
                    f"Function: outputs must be a number of scalar outputs >= 1 or a mapping, got {outputs}"
                )
            outputs = ["y"] if outputs == 1 else [f"y{j + 1}" for j in range(outputs)]
        super().__init__(
            inputs=inputs, outputs=outputs, params=params, feedthrough=feedthrough, param_index=param_index
        )
        self.fn = fn
        self.output = _output_kernel(fn)

    # -- pickling: fn by reference (a module-level function), the kernel wrapper made anew -----------
    def __reduce__(self):
        """Pickle with ``fn`` by reference; a lambda or a closure refuses, naming the block.

        Another process (a worker of a study's sweep) gets a diagram by building it there: send a
        builder (a module-level function and its keyword arguments), not the diagram.
        """
        fn = self.fn
        if isinstance(fn, types.FunctionType) and not _by_reference(fn):
            name = getattr(fn, "__qualname__", repr(fn))
            raise pickle.PicklingError(
                f"Function[{name}] (fn {fn.__module__}.{name}) cannot be pickled: its fn is a lambda or a closure, "
                "which another process cannot import by name. Send a builder instead (a module-level function "
                "and its keyword arguments that builds the diagram where it runs, e.g. studies.sweep.Builder), "
                "or define fn at module level"
            )
        state = {k: v for k, v in self.__dict__.items() if k != "output"}
        return (_rebuilt_function, (type(self), state))

    def __copy__(self) -> Function:
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        return new

    def __deepcopy__(self, memo) -> Function:
        new = object.__new__(type(self))
        memo[id(self)] = new
        new.__dict__.update(copy.deepcopy(self.__dict__, memo))
        return new


def _by_reference(fn: types.FunctionType) -> bool:
    """Whether pickle can send ``fn`` by its module and qualified name (a module-level function)."""
    if "<" in fn.__qualname__:  # <lambda>, <locals>
        return False
    obj = sys.modules.get(fn.__module__)
    for part in fn.__qualname__.split("."):
        obj = getattr(obj, part, None)
    return obj is fn


def _output_kernel(fn: Callable) -> Callable:
    """The block's ``output`` kernel calling ``fn(t, u, p, y)``, which numba compiles inline."""
    jit_fn = register_jitable(fn)

    def output(t, x, u, p, y):
        jit_fn(t, u, p, y)

    output.__qualname__ = f"Function[{getattr(fn, '__qualname__', 'fn')}].output"
    return output


def _rebuilt_function(cls: type, state: dict) -> Function:
    """A :class:`Function` from its pickled state, its ``output`` kernel made anew from ``fn``."""
    new = object.__new__(cls)
    new.__dict__.update(state)
    new.output = _output_kernel(state["fn"])
    return new


_SCHEDULED = param_index("ScheduledGain", "initial", "final", "tau")


class ScheduledGain(Block):
    """A gain that moves exponentially from ``initial`` to ``final``: ``y = g(t) u``,
    ``g(t) = final + (initial - final) exp(-t / tau)``.

    A high gain first clears initial errors fast, a low one then keeps noise
    out (the flux and resistance gains of ``systems.maglev.sensorless``). Linearized
    at a time ``t``, it is the gain ``g(t)``; at ``t >> tau``, ``final``.

    Parameters
    ----------
    initial, final : float
        ``g(0)`` and ``g(inf)``.
    tau : float
        Time constant [s], > 0.
    size : int
        Width of ``u`` and ``y``.

    Examples
    --------
    >>> g = ScheduledGain(20.0, 1.0, tau=0.5)
    >>> y, _ = g.evaluate(0.0, u=[2.0])
    >>> y.tolist()
    [40.0]
    """

    param_index = _SCHEDULED

    def __init__(self, initial: float, final: float, tau: float, size: int = 1) -> None:
        who = "ScheduledGain"
        n = positive_int(who, "size", size)
        super().__init__(
            inputs={"u": n},
            outputs={"y": n},
            params={
                "initial": Param(initial, finite),
                "final": Param(final, finite),
                "tau": Param(tau, positive, unit="s"),
            },
        )

    @staticmethod
    def output(t, x, u, p, y):
        final = p[_SCHEDULED.final]
        g = final + (p[_SCHEDULED.initial] - final) * math.exp(-t / p[_SCHEDULED.tau])
        for i in range(u.size):
            y[i] = g * u[i]


_SWITCH = param_index("TimeSwitch", "time")


class TimeSwitch(Block):
    """``y = u1`` before ``time``, ``u2`` from then on (e.g. a state-feedback warm-up).

    The switch is on the stage time, like ``GradientEstimator(start=...)``:
    a one-time event, so its O(dt) error in one step does not accumulate.

    Parameters
    ----------
    time : float
        Switching time [s], >= 0.
    size : int
        Width of each input and of ``y``.

    Examples
    --------
    >>> [p.name for p in TimeSwitch(1.0).inputs]
    ['u1', 'u2']
    """

    param_index = _SWITCH

    def __init__(self, time: float, size: int = 1) -> None:
        n = positive_int("TimeSwitch", "size", size)
        super().__init__(
            inputs={"u1": n, "u2": n}, outputs={"y": n}, params={"time": Param(time, nonnegative, unit="s")}
        )

    @staticmethod
    def output(t, x, u, p, y):
        n = y.size
        off = n if reached(t, p[_SWITCH.time]) else 0
        for i in range(n):
            y[i] = u[off + i]
