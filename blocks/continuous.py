"""Continuous-time blocks: integrators and LTI systems."""

from __future__ import annotations

import numpy as np

from .base import Block, Param, param_index
from .linalg import SS_INDEX, copy_into, pack_ss, ss_output, ss_state
from .validate import finite_array, positive

__all__ = ["Integrator", "LTI", "LowPass", "HighPass", "as_state_space", "to_state_space"]


class Integrator(Block):
    """``x' = u``, ``y = x``; the size follows ``x0``."""

    linear = True

    def __init__(self, x0=0.0) -> None:
        x0 = np.atleast_1d(finite_array("Integrator", "x0", x0)).ravel()
        n = x0.size
        if n == 0:
            raise ValueError("Integrator: x0 must have at least one entry (its size is that of u and y), got none")
        super().__init__(inputs={"u": n}, outputs={"y": n}, state="continuous", x0=x0, feedthrough=False)

    @staticmethod
    def output(t, x, u, p, y):
        copy_into(y, x)

    @staticmethod
    def derivative(t, x, u, p, dx):
        copy_into(dx, u)


def as_state_space(sys, who: str = "LTI"):
    """``(A, B, C, D, dt)`` from a python-control system or an ``(A, B, C, D)`` tuple."""
    if isinstance(sys, (tuple, list)) and len(sys) == 4:
        A, B, C, D = (np.atleast_2d(finite_array(who, name, M)) for name, M in zip("ABCD", sys))
        dt = None
    else:
        ss = to_state_space(sys, who)
        A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (ss.A, ss.B, ss.C, ss.D))
        dt = ss.dt
    n = A.shape[0] if A.size else 0
    if A.size == 0:
        A = np.zeros((0, 0))
        B = np.zeros((0, D.shape[1]))
        C = np.zeros((D.shape[0], 0))
    if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n or D.shape != (C.shape[0], B.shape[1]):
        raise ValueError(
            f"{who}: inconsistent shapes A{A.shape} B{B.shape} C{C.shape} D{D.shape}; "
            "need A (n, n), B (n, m), C (r, n), D (r, m)"
        )
    for name, M in zip("ABCD", (A, B, C, D)):
        finite_array(who, name, M)
    return A, B, C, D, dt


def to_state_space(sys, who: str):
    """``control.ss(sys)`` of a python-control system, with errors that name ``who`` and what is valid."""
    import control

    if not isinstance(sys, (control.StateSpace, control.TransferFunction)):
        raise TypeError(
            f"{who}: expected a control.StateSpace, control.TransferFunction or (A, B, C, D), got {type(sys).__name__}"
        )
    try:
        return control.ss(sys)
    except ValueError as err:
        # python-control's reason (an improper transfer function: "non-proper"), and what would be valid
        raise ValueError(
            f"{who}: sys has no state-space realization ({err}); a state-space block needs a proper "
            "transfer function, numerator degree <= denominator degree (e.g. s / (tau s + 1) for a derivative)"
        ) from None


class LTI(Block):
    """A continuous linear system ``x' = A x + B u``, ``y = C x + D u``.

    Parameters
    ----------
    sys : control.StateSpace, control.TransferFunction or (A, B, C, D)
        Continuous time (``dt`` 0 or None).
    x0 : array_like, optional
        Initial state, zero by default.

    Examples
    --------
    >>> import control
    >>> f = LTI(control.tf([10], [1, 10]))
    >>> f.n_states
    1
    """

    linear = True
    param_index = SS_INDEX

    def __init__(self, sys, x0=None) -> None:
        A, B, C, D, dt = as_state_space(sys, "LTI")
        if dt not in (None, 0):
            raise ValueError(f"LTI: sys must be continuous (dt = 0), got dt = {dt}; use DiscreteLTI")
        n, m, r = A.shape[0], B.shape[1], C.shape[0]
        if n == 0:
            raise ValueError("LTI: sys has no state; use Gain or Function for a static map")
        x0 = np.zeros(n) if x0 is None else x0
        if np.size(x0) != n:
            raise ValueError(f"LTI: x0 has {np.size(x0)} entries, the system has {n} states")
        super().__init__(
            inputs={"u": m},
            outputs={"y": r},
            params=pack_ss(A, B, C, D),
            state="continuous",
            x0=x0,
            feedthrough=bool(np.any(D != 0)),
        )

    output = staticmethod(ss_output)
    derivative = staticmethod(ss_state)


def _scalar_x0(who: str, x0) -> np.ndarray:
    arr = finite_array(who, "x0", x0)
    if arr.size != 1:
        raise ValueError(f"{who}: x0 takes 1 value (the filter's state), got {arr.size}")
    return arr


_LOWPASS = param_index("LowPass", "a")


class LowPass(Block):
    """The first-order filter ``a / (s + a)``: ``x' = a (u - x)``, ``y = x``."""

    linear = True
    param_index = _LOWPASS

    def __init__(self, a: float, x0: float = 0.0) -> None:
        super().__init__(
            inputs={"u": 1},
            outputs={"y": 1},
            params={"a": Param(a, positive, unit="1/s")},
            state="continuous",
            x0=_scalar_x0("LowPass", x0),
            feedthrough=False,
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]

    @staticmethod
    def derivative(t, x, u, p, dx):
        dx[0] = p[_LOWPASS.a] * (u[0] - x[0])


_HIGHPASS = param_index("HighPass", "a")


class HighPass(Block):
    """The filter ``a s / (s + a)``: ``x' = a (u - x)``, ``y = a (u - x)``."""

    linear = True
    param_index = _HIGHPASS

    def __init__(self, a: float, x0: float = 0.0) -> None:
        super().__init__(
            inputs={"u": 1},
            outputs={"y": 1},
            params={"a": Param(a, positive, unit="1/s")},
            state="continuous",
            x0=_scalar_x0("HighPass", x0),
            feedthrough=True,
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = p[_HIGHPASS.a] * (u[0] - x[0])

    @staticmethod
    def derivative(t, x, u, p, dx):
        dx[0] = p[_HIGHPASS.a] * (u[0] - x[0])
