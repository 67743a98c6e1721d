"""Operators on the past of a signal: the delay and the weighted zero-order hold.

Both rely on the engine's delayed inputs (``DelayedInput``): a ring buffer that
keeps the input at every integration stage, so the delayed value seen at stage
``s`` of step ``k`` is exactly the input at stage ``s`` of step ``k - N``. The
delayed system is then integrated like the method-of-steps system it is, and
Runge-Kutta methods keep their order through a delay (linear interpolation
between step values would cost RK4 two orders).
"""

from __future__ import annotations

from .base import Block, DelayedInput, Param, param_index
from .linalg import copy_into
from .validate import finite, positive, positive_int

_LENGTH = "a delay length (the delay buffers are sized from the block's construction)"
_DELAY = param_index("Delay", "d")
_WZOH = param_index("WZOH", "w")

__all__ = ["Delay", "WZOH"]


class Delay(Block):
    """The delay operator ``H_d[u](t) = u(t - d)``, ``initial`` for ``t < d``.

    ``d`` must be a whole number of integration steps.
    """

    linear = True
    param_index = _DELAY

    def __init__(self, d: float, initial: float = 0.0, size: int = 1) -> None:
        d = positive("Delay", "d", d)  # the delay line needs it before the parameters are declared
        size = positive_int("Delay", "size", size)
        super().__init__(
            inputs={"u": size},
            outputs={"y": size},
            params={"d": Param(d, positive, unit="s", structural=_LENGTH)},
            feedthrough=False,
            delays=[DelayedInput("u", d, finite("Delay", "initial", initial))],
        )

    @staticmethod
    def output(t, x, u, p, y):
        copy_into(y, u, y.size)


class WZOH(Block):
    """The weighted zero-order hold ``Z_w[u](t) = (chi(t) - chi(t - w)) / w``, ``chi' = u``.

    Realized as the moving integral ``m' = u(t) - u(t - w)``, ``y = m / w``, which
    stays bounded where ``chi`` grows without limit; with ``chi = 0`` before
    ``t = 0``, ``y = (1/w) int_0^t u`` while ``t < w``. ``w`` must be a whole
    number of integration steps.
    """

    linear = True
    param_index = _WZOH

    def __init__(self, w: float, size: int = 1) -> None:
        w = positive("WZOH", "w", w)  # the delay line needs it before the parameters are declared
        size = positive_int("WZOH", "size", size)
        super().__init__(
            inputs={"u": size},
            outputs={"y": size},
            params={"w": Param(w, positive, unit="s", structural=_LENGTH)},
            state="continuous",
            x0=[0.0] * size,
            feedthrough=False,
            delays=[DelayedInput("u", w, 0.0)],
        )

    @staticmethod
    def output(t, x, u, p, y):
        for j in range(y.size):
            y[j] = x[j] / p[_WZOH.w]

    @staticmethod
    def derivative(t, x, u, p, dx):
        n = dx.size
        for j in range(n):
            dx[j] = u[j] - u[n + j]
