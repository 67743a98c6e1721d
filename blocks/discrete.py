"""Discrete-time blocks, updated at their sample hits and held between them.

At a hit ``t_k`` the output is computed from the state before the update,
``y[k] = C x[k] + D u(t_k)``, then the state advances (``scipy.signal.dlsim``).
"""

from __future__ import annotations

import numpy as np

from .base import Block
from .continuous import LTI, as_state_space, rowwise_ss_output, rowwise_ss_state, tf_to_ss, to_state_space
from .linalg import SS_INDEX, copy_into, pack_ss, ss_output, ss_state, unpack_ss
from .validate import finite_array, positive, positive_int

__all__ = ["DiscreteLTI", "DiscreteObserver", "DiscreteTransferFunction", "ZeroOrderHold"]


class DiscreteLTI(Block):
    """``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` every ``sample_period`` s.

    Parameters
    ----------
    sys : control.StateSpace, control.TransferFunction or (A, B, C, D)
        Discrete with ``sys.dt == sample_period``, or continuous, in which case
        it is discretized with a zero-order hold (``control.sample_system``).
    sample_period : float
    x0 : array_like, optional
    """

    param_index = SS_INDEX

    def __init__(self, sys, sample_period: float, x0=None) -> None:
        who = type(self).__name__
        T = positive(who, "sample_period", sample_period)
        import control

        if isinstance(sys, (control.StateSpace, control.TransferFunction)) and control.isctime(sys, strict=True):
            sys = control.sample_system(to_state_space(sys, who), T, method="zoh")
        A, B, C, D, dt = as_state_space(sys, who)
        if dt is not None and dt is not True and not np.isclose(dt, T, rtol=1e-9, atol=0.0):
            raise ValueError(f"{who}: sys.dt = {dt} differs from sample_period = {T}")
        n = A.shape[0]
        x0 = np.zeros(n) if x0 is None else x0
        if np.size(x0) != n:
            raise ValueError(f"{who}: x0 has {np.size(x0)} entries, the system has {n} states")
        super().__init__(
            inputs={"u": B.shape[1]},
            outputs={"y": C.shape[0]},
            params=pack_ss(A, B, C, D),
            state="discrete",
            x0=x0,
            sample_period=T,
            feedthrough=bool(np.any(D != 0)),
        )

    output = staticmethod(ss_output)
    update = staticmethod(ss_state)

    def continuous_equivalent(self, p):
        """The continuous system whose zero-order-hold sampling it is (:func:`zoh_to_continuous`)."""
        Ad, Bd, Cd, Dd = (M.copy() for M in unpack_ss(p))
        Ac, Bc = zoh_to_continuous(Ad, Bd, self.sample_period)
        lti = LTI((Ac, Bc, Cd, Dd), x0=self.x0)
        return lti, lti.p.copy()


class DiscreteTransferFunction(DiscreteLTI):
    """A discrete single-input, single-output transfer function ``num(z) / den(z)``, every ``sample_period`` s.

    A :class:`DiscreteLTI` in controllable canonical form
    (:func:`blocks.continuous.tf_to_ss`); ``num`` and ``den`` are kept for
    reading; its kernels sum in plain loops, bitwise the same in both engines.
    ``y[k]`` and ``u[k]`` obey ``den(z) y = num(z) u`` as
    ``scipy.signal.dlsim`` and ``control.tf(num, den, dt)`` have it.

    Parameters
    ----------
    num, den : array_like
        Coefficients in descending powers of ``z``; ``degree num <= degree
        den``, ``den`` of degree >= 1.
    sample_period : float
    x0 : array_like, optional

    Examples
    --------
    >>> avg = DiscreteTransferFunction([0.5, 0.5], [1.0, 0.0], sample_period=0.1)  # (u[k] + u[k-1]) / 2
    >>> y, xn = avg.evaluate(0.0, u=[2.0])
    >>> float(y[0]), avg.sample_period
    (1.0, 0.1)
    """

    def __init__(self, num, den, sample_period: float, x0=None) -> None:
        A, B, C, D = tf_to_ss("DiscreteTransferFunction", num, den)
        self.num = np.atleast_1d(np.asarray(num, dtype=float)).copy()
        self.den = np.atleast_1d(np.asarray(den, dtype=float)).copy()
        super().__init__((A, B, C, D), sample_period, x0=x0)

    # plain loops: both engines bitwise equal (TransferFunction's reason)
    output = staticmethod(rowwise_ss_output)
    update = staticmethod(rowwise_ss_state)


class DiscreteObserver(Block):
    """A Luenberger observer of the discrete system ``sys``, fed its input ``u`` and measurement ``y``.

    ``form="predictor"``: ``x_hat[k+1] = A x_hat[k] + B u[k] + L (y[k] - C x_hat[k] - D u[k])``, output
    ``x_hat[k]`` (the estimate before ``y[k]``); the error obeys ``e[k+1] = (A - L C) e[k]``.
    ``form="current"``: ``x_hat[k|k] = x_hat[k|k-1] + L (y[k] - C x_hat[k|k-1] - D u[k])``, output
    ``x_hat[k|k]``, then ``x_hat[k+1|k] = A x_hat[k|k] + B u[k]``; the error of the output obeys
    ``e[k+1] = (A - L C A) e[k]``. Both are one :class:`DiscreteLTI` in ``[u; y]`` (the same
    kernels), so the engine compiles them and the python-control bridge samples them exactly;
    its parameters ``A``, ``B``, ``C``, ``D`` in ``p`` are that system's, not the plant's.

    Parameters
    ----------
    sys : control.StateSpace or (A, B, C, D)
        The discrete plant model (``sys.dt == sample_period`` when it carries one).
    L : array_like, shape (n, r)
        The observer gain, e.g. ``control.place(A.T, C.T, poles).T`` (predictor form).
    sample_period : float
        Its period [s], > 0.
    form : {"predictor", "current"}
        Which estimate it outputs (see above).
    x0 : array_like, optional
        The initial estimate (``x_hat[0]``, or ``x_hat[0|-1]`` in the current form); zeros by default.

    Examples
    --------
    >>> obs = DiscreteObserver(([[1.0]], [[1.0]], [[1.0]], [[0.0]]), L=[[0.5]], sample_period=0.1)
    >>> y, xn = obs.evaluate(0.0, u=[0.0, 2.0])  # u = 0, y = 2, x_hat = 0
    >>> float(y[0]), float(xn[0])
    (0.0, 1.0)
    """

    param_index = SS_INDEX

    def __init__(self, sys, L, sample_period: float, form: str = "predictor", x0=None) -> None:
        who = type(self).__name__
        T = positive(who, "sample_period", sample_period)
        if form not in ("predictor", "current"):
            raise ValueError(f"{who}: form must be 'predictor' or 'current', got {form!r}")
        A, B, C, D, dt = as_state_space(sys, who)
        if dt is not None and dt is not True and (dt == 0 or not np.isclose(dt, T, rtol=1e-9, atol=0.0)):
            raise ValueError(f"{who}: sys.dt = {dt} must equal sample_period = {T} (a discrete model)")
        n, r = A.shape[0], C.shape[0]
        L = np.atleast_2d(finite_array(who, "L", L))
        if L.shape != (n, r):
            raise ValueError(
                f"{who}: L has shape {L.shape}; the system has {n} states and {r} outputs, so L is ({n}, {r})"
            )
        if form == "predictor":
            Ao, Bo, Co, Do = A - L @ C, np.hstack([B - L @ D, L]), np.eye(n), np.zeros((n, B.shape[1] + r))
        else:
            K = np.eye(n) - L @ C  # x_hat[k|k] = K x_hat[k|k-1] + [-L D, L] [u; y]
            Co, Do = K, np.hstack([-L @ D, L])
            Ao, Bo = A @ K, np.hstack([B, np.zeros((n, r))]) + A @ Do
        self.form = form
        x0 = np.zeros(n) if x0 is None else x0
        if np.size(x0) != n:
            raise ValueError(f"{who}: x0 has {np.size(x0)} entries, the system has {n} states")
        super().__init__(
            inputs={"u": B.shape[1], "y": r},
            outputs={"x_hat": n},
            params=pack_ss(Ao, Bo, Co, Do),
            state="discrete",
            x0=x0,
            sample_period=T,
            feedthrough=form == "current",
        )

    output = staticmethod(ss_output)
    update = staticmethod(ss_state)


def zoh_to_continuous(A, B, T: float):
    """The continuous ``(A_c, B_c)`` whose zero-order-hold discretization at ``T`` is ``(A, B)`` (matrix logarithm).

    Raises ``ValueError`` when ``A`` has an eigenvalue on the closed negative real axis (no real logarithm).
    """
    from scipy.linalg import logm

    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:], M[n:, n:] = A, B, np.eye(m)
    ev = np.linalg.eigvals(A)
    if np.any((np.abs(ev.imag) < 1e-12) & (ev.real <= 0.0)):
        raise ValueError("an eigenvalue on the closed negative real axis has no real logarithm")
    L = np.real(logm(M)) / T
    return L[:n, :n], L[:n, n:]


class ZeroOrderHold(Block):
    """Samples its input every ``sample_period`` s and holds it."""

    linear = True

    def __init__(self, sample_period: float, size: int = 1) -> None:
        size = positive_int("ZeroOrderHold", "size", size)
        super().__init__(
            inputs={"u": size},
            outputs={"y": size},
            state="discrete",
            sample_period=positive("ZeroOrderHold", "sample_period", sample_period),
            feedthrough=True,
        )

    @staticmethod
    def output(t, x, u, p, y):
        copy_into(y, u)
