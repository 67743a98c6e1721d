"""The probing signal injected into the voltage (eqs. 8 and 10)."""

from __future__ import annotations

import math

from .base import Block, Param, param_index
from .validate import nonnegative, positive

__all__ = ["ProbingSignal"]

_PROBING = param_index("ProbingSignal", "A0", "eps", "delay")


class ProbingSignal(Block):
    """``s = A0 sin(2 pi t / eps)`` and ``S = -(A0 / 2 pi) cos(2 pi t / eps)``, with ``(eps S)' = s``.

    Both are evaluated in closed form at the stage time, so no integration
    error enters the regressor. With ``delay = d`` the outputs are
    ``s(t - d)`` and ``S(t - d)``, continued periodically before ``t = d``
    (the observer of Prop. 1 uses ``S(t - d)``). Note ``S(t - d) = S(t)``
    whenever ``d`` is a whole number of periods, as in the paper's ``d = n eps``.

    Parameters
    ----------
    amplitude : float
        ``A0`` [V], >= 0.
    eps : float
        The probing period [s], > 0.
    delay : float
        ``d`` [s], >= 0.

    Examples
    --------
    >>> src = ProbingSignal(amplitude=1.0, eps=1 / 300)
    >>> [p.name for p in src.outputs]
    ['s', 'S']
    >>> src.period == 1 / 300
    True
    """

    time_periodic = True
    param_index = _PROBING

    def __init__(self, amplitude: float, eps: float, delay: float = 0.0) -> None:
        nonnegative("ProbingSignal", "amplitude", amplitude)  # the parameter A0's check, by the argument's name
        super().__init__(
            outputs={"s": 1, "S": 1},
            params={
                "A0": Param(amplitude, nonnegative, unit="V"),
                "eps": Param(eps, positive, unit="s"),
                "delay": Param(delay, nonnegative, unit="s"),
            },
        )

    @property
    def period(self) -> float:
        """The probing period ``eps`` [s]: the kernels are ``eps``-periodic in ``t``."""
        return self.param("eps")

    @staticmethod
    def output(t, x, u, p, y):
        A0 = p[_PROBING.A0]
        phase = 2.0 * math.pi * (t - p[_PROBING.delay]) / p[_PROBING.eps]
        y[0] = A0 * math.sin(phase)
        y[1] = -(A0 / (2.0 * math.pi)) * math.cos(phase)
