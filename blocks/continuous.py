"""Continuous-time blocks: integrators and LTI systems."""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

from .base import Block, Param, param_index
from .linalg import SS_INDEX, copy_into, pack_ss, ss_output, ss_state, unpack_ss
from .validate import finite_array, positive

__all__ = [
    "Integrator",
    "LTI",
    "TransferFunction",
    "LowPass",
    "HighPass",
    "as_state_space",
    "tf_to_ss",
    "to_state_space",
    "rowwise_ss_output",
    "rowwise_ss_state",
]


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
        who = type(self).__name__
        A, B, C, D, dt = as_state_space(sys, who)
        if dt not in (None, 0):
            raise ValueError(f"{who}: sys must be continuous (dt = 0), got dt = {dt}; use DiscreteLTI")
        n, m, r = A.shape[0], B.shape[1], C.shape[0]
        if n == 0:
            raise ValueError(f"{who}: sys has no state; use Gain or Function for a static map")
        x0 = np.zeros(n) if x0 is None else x0
        if np.size(x0) != n:
            raise ValueError(f"{who}: x0 has {np.size(x0)} entries, the system has {n} states")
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


def tf_to_ss(who: str, num, den) -> tuple[np.ndarray, ...]:
    """``(A, B, C, D)`` of ``num / den`` (coefficients in descending powers), in controllable canonical form.

    The form of ``scipy.signal.tf2ss``: ``A``'s first row is ``-den[1:] / den[0]``.
    Errors name ``who``: an improper ratio (``num`` of higher degree), a
    ``den`` of degree 0 (a static gain) or without a nonzero coefficient.

    Examples
    --------
    >>> A, B, C, D = tf_to_ss("TF", [1.0, 2.0], [1.0, 3.0, 2.0])
    >>> A.tolist(), C.tolist(), float(D[0, 0])
    ([[-3.0, -2.0], [1.0, 0.0]], [[1.0, 2.0]], 0.0)
    """
    num, den = (
        np.trim_zeros(np.atleast_1d(finite_array(who, k, v)).ravel(), "f") for k, v in (("num", num), ("den", den))
    )
    if den.size < 2:
        raise ValueError(
            f"{who}: den must be a polynomial of degree >= 1 (leading zeros dropped), got {den.tolist()}; "
            "a static gain is a Gain"
        )
    if num.size > den.size:
        raise ValueError(
            f"{who}: num / den is improper (degree {num.size - 1} over {den.size - 1}); a state-space block needs "
            "degree num <= degree den (e.g. s / (tau s + 1) for a derivative)"
        )
    n = den.size - 1
    num = np.concatenate([np.zeros(n + 1 - num.size), num]) / den[0]
    den = den / den[0]
    A = np.zeros((n, n))
    A[0] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = (num[1:] - num[0] * den[1:]).reshape(1, n)
    return A, B, C, np.array([[num[0]]])


@register_jitable
def _rows_add(M, v, out):
    """``out += M v``, each row summed left to right: the compiled ``matvec_add``'s arithmetic, in both engines."""
    for i in range(M.shape[0]):
        acc = 0.0
        for j in range(M.shape[1]):
            acc += M[i, j] * v[j]
        out[i] += acc


@register_jitable
def rowwise_ss_output(t, x, u, p, y):
    """Kernel ``y = C x + D u`` in plain loops: bitwise the same interpreted and compiled (``ss_output`` uses BLAS)."""
    A, B, C, D = unpack_ss(p)
    for i in range(y.size):
        y[i] = 0.0
    _rows_add(C, x, y)
    _rows_add(D, u, y)


@register_jitable
def rowwise_ss_state(t, x, u, p, out):
    """Kernel ``out = A x + B u`` in plain loops, like :func:`rowwise_ss_output`; for small systems."""
    A, B, C, D = unpack_ss(p)
    for i in range(out.size):
        out[i] = 0.0
    _rows_add(A, x, out)
    _rows_add(B, u, out)


class TransferFunction(LTI):
    """A continuous single-input, single-output transfer function ``num(s) / den(s)``.

    An :class:`LTI` in controllable canonical form (:func:`tf_to_ss`), so its
    parameters are the state-space matrices; ``num`` and ``den`` are kept
    for reading. Direct feedthrough when the degrees are equal. Its kernels
    sum in plain loops (:func:`rowwise_ss_output`), so the interpreted and
    compiled engines agree bitwise (an :class:`LTI`'s use BLAS when interpreted).

    Parameters
    ----------
    num, den : array_like
        Coefficients in descending powers of ``s`` (``control.tf``'s and
        ``scipy.signal``'s order); ``degree num <= degree den``, ``den`` of
        degree >= 1.
    x0 : array_like, optional
        Initial state of the canonical form, zero by default.

    Examples
    --------
    >>> lag = TransferFunction([2.0], [0.5, 1.0])  # 2 / (0.5 s + 1)
    >>> lag.n_states, lag.has_feedthrough()
    (1, False)
    """

    def __init__(self, num, den, x0=None) -> None:
        A, B, C, D = tf_to_ss("TransferFunction", num, den)
        self.num = np.atleast_1d(np.asarray(num, dtype=float)).copy()
        self.den = np.atleast_1d(np.asarray(den, dtype=float)).copy()
        super().__init__((A, B, C, D), x0=x0)

    # a transfer function is small: plain loops cost little and keep both engines bitwise equal
    output = staticmethod(rowwise_ss_output)
    derivative = staticmethod(rowwise_ss_state)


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
