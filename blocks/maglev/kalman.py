"""A Kalman baseline: filterpy's EKF or UKF on the levitated ball augmented with its resistance.

The filter state is ``x = (lambda, q - c, p, R)``; it measures the current
``i = -x1 x2 / k`` and takes the applied voltage (probing included) as a known
input. Its process model is the plant's own kernel
(:meth:`blocks.plant.LevitatedBall.derivative`, with ``R' = 0``) integrated
over one sample period by RK4, the voltage interpolated linearly between its
samples at the ends of the period; the EKF's Jacobian is the exact derivative
of that RK4 map, propagated analytically through its stages.

filterpy does the filtering (covariance propagation, gains, updates); this
module only gives it the model. The filter's mutable data (mean, covariance,
the previous voltage sample) live in the block's discrete state, so one
diagram runs many times; the filterpy object is a per-thread scratch object
re-seeded from that state at every sample hit.
"""

from __future__ import annotations

import functools
import threading

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from ..base import Block, Param, param_index
from ..validate import Check, finite, positive, positive_int, real_array
from .plant import BallParams, LevitatedBall, check_params

__all__ = ["KalmanObserver", "KALMAN_STATES"]

#: The filter's state, in order.
KALMAN_STATES = ("lambda", "q_minus_c", "p", "R")
_N = 4
# Layout of the block's discrete state: mean, covariance (row-major), previous
# voltage sample, number of updates done, status (0 ok, 1 a filterpy failure).
_MEAN = slice(0, _N)
_COV = slice(_N, _N + _N * _N)
_UPREV = _N + _N * _N
_COUNT = _UPREV + 1
_STATUS = _COUNT + 1
_KALMAN = param_index("KalmanObserver", "m", "g", "c", "k", ("Q", _N * _N), "R_meas")


def _spd(who: str, name: str, value, shape: tuple[int, int], what: str) -> np.ndarray:
    """``value`` as a symmetric positive-definite matrix of ``shape``; a vector is its diagonal."""
    arr = np.array(value, dtype=float)
    if arr.ndim == 1 and arr.size == shape[0]:
        arr = np.diag(arr)
    elif arr.ndim == 0 and shape == (1, 1):
        arr = arr.reshape(1, 1)
    if arr.shape != shape:
        raise ValueError(
            f"{who}: {name} must be a {shape[0]}x{shape[1]} matrix (or its {shape[0]} diagonal entries) "
            f"for {what}, got shape {np.shape(value)}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{who}: {name} must be finite, got {value!r}")
    if not np.allclose(arr, arr.T, rtol=1e-12, atol=0.0):
        raise ValueError(f"{who}: {name} must be symmetric, got {arr.tolist()}")
    eig = np.linalg.eigvalsh(arr)
    if eig[0] <= 0.0:
        raise ValueError(f"{who}: {name} must be positive definite ({what}); its smallest eigenvalue is {eig[0]:.6g}")
    return arr


def _spd_check(shape: tuple[int, int], what: str) -> Check:
    n = shape[0]
    return Check(
        f"a {n}x{n} symmetric positive-definite matrix (or its {n} diagonal entries): {what}",
        functools.partial(_spd, shape=shape, what=what),
    )


def _variance(who: str, name: str, value) -> float:
    return _spd(who, name, value, (1, 1), "the current's variance [A^2]")[0, 0]


_Q = _spd_check((4, 4), "process noise per sample of (lambda, q - c, p, R)")
_VARIANCE = Check("> 0 (the current's variance [A^2])", _variance)


class KalmanObserver(Block):
    """An EKF or UKF (filterpy) on ``(lambda, q - c, p, R)``, measuring the current.

    Inputs ``u`` (applied voltage [V], probing included) and ``i`` (measured
    current [A]); outputs ``lam_hat``, ``q_hat``, ``p_hat``, ``R_hat``,
    ``yv_hat`` (``q_hat - c``, as the signal-injection observers have it) and
    ``std``, the filter's standard deviations of ``(lambda, q, p, R)``.

    At each sample hit ``t_k`` the filter predicts from ``t_{k-1}`` to ``t_k``
    (the voltage interpolated linearly from ``u(t_{k-1})`` to ``u(t_k)``) and
    updates with ``i(t_k)``; the first hit only updates the prior ``(x0, P0)``.
    As for every discrete block of the engine, the outputs held from ``t_k`` on
    are those of the state before that hit's update: the posterior at
    ``t_{k-1}``, one sample late. So no output depends directly on an input and
    the block closes a sensorless loop without an algebraic loop.

    The block is ``python_only``: both engines call it back in Python at its
    sample hits (a compiled run stops there, bitwise as the interpreted one).

    Parameters
    ----------
    params : BallParams
        ``m``, ``g``, ``c`` and ``k`` of the model (``R`` is estimated).
    kind : {"ekf", "ukf"}
        filterpy's ``ExtendedKalmanFilter`` (analytic Jacobian) or
        ``UnscentedKalmanFilter`` (Merwe scaled sigma points).
    sample_period : float
        ``T`` [s], a whole number of integration steps.
    Q : array_like, optional
        Process-noise covariance per sample of ``(lambda, q - c, p, R)``,
        4x4 symmetric positive definite, or its 4 diagonal entries. Default
        ``diag(1e-6^2, 1e-8^2, 1e-7^2, 1e-4^2)``.
    R_meas : float, optional
        Variance of the current measurement [A^2], > 0. Default ``3e-6``,
        that of the paper's uniform noise on ``[-0.003, 0.003]`` A.
    x0 : (lambda0, q0, p0, R0), optional
        Initial mean in physical units (``q0`` the position, not ``q - c``).
        Default ``(sqrt(2 k m g), 0, 0, params.R)``.
    P0 : array_like, optional
        Initial covariance of ``(lambda, q - c, p, R)``, as ``Q``. Default
        ``diag(0.01^2, 0.001^2, 0.001^2, 0.5^2)``.
    substeps : int
        RK4 steps per sample period in the process model.
    sigma_points : (alpha, beta, kappa)
        Merwe's parameters (UKF only).

    Examples
    --------
    >>> from blocks.maglev.plant import SIMULATION_PARAMS
    >>> kf = KalmanObserver(SIMULATION_PARAMS, "ekf", sample_period=1 / 6000)
    >>> [p.name for p in kf.outputs]
    ['lam_hat', 'q_hat', 'p_hat', 'R_hat', 'yv_hat', 'std']
    """

    python_only = True
    param_index = _KALMAN

    def __init__(
        self,
        params: BallParams,
        kind: str = "ekf",
        sample_period: float | None = None,
        Q=None,
        R_meas: float | None = None,
        x0=None,
        P0=None,
        substeps: int = 1,
        sigma_points=(1.0, 2.0, 0.0),
    ) -> None:
        who = "KalmanObserver"
        P = check_params(who, params)
        if kind not in ("ekf", "ukf"):
            raise ValueError(f"{who}: kind must be 'ekf' or 'ukf', got {kind!r}")
        if sample_period is None:
            raise ValueError(f"{who}: sample_period [s] is required (a whole number of integration steps)")
        T = positive(who, "sample_period", sample_period)
        P0m = _spd(
            who,
            "P0",
            np.diag([0.01**2, 1e-3**2, 1e-3**2, 0.5**2]) if P0 is None else P0,
            (4, 4),
            "initial covariance of (lambda, q - c, p, R)",
        )
        x0 = (P.flux_eq, 0.0, 0.0, P.R) if x0 is None else x0
        x0 = real_array(who, "x0", x0).ravel()
        if x0.size != _N:
            raise ValueError(f"{who}: x0 = (lambda0, q0, p0, R0) takes 4 values, got {x0.size}")
        lam0, q0, p0, R0 = (finite(who, f"x0[{j}]", v) for j, v in enumerate(x0))
        self.substeps = positive_int(who, "substeps", substeps)
        sp = tuple(float(v) for v in np.ravel(real_array(who, "sigma_points", sigma_points)))
        if len(sp) != 3 or not all(np.isfinite(sp)) or sp[0] <= 0:
            raise ValueError(
                f"{who}: sigma_points = (alpha, beta, kappa) takes 3 finite values, alpha > 0; got {sigma_points!r}"
            )
        self.filter_kind = kind
        self.sigma_points = sp
        state = np.zeros(_STATUS + 1)
        state[_MEAN] = (lam0, q0 - P.c, p0, R0)
        state[_COV] = P0m.ravel()
        names = (
            list(KALMAN_STATES) + [f"P{i}{j}" for i in range(_N) for j in range(_N)] + ["u_prev", "n_updates", "status"]
        )
        super().__init__(
            inputs={"u": 1, "i": 1},
            outputs={"lam_hat": 1, "q_hat": 1, "p_hat": 1, "R_hat": 1, "yv_hat": 1, "std": _N},
            units={"u": "V", "i": "A", "lam_hat": "Wb", "q_hat": "m", "p_hat": "kg m/s", "R_hat": "Ohm", "yv_hat": "m"},
            params={
                **P.declared("m", "g", "c", "k"),
                "Q": Param(np.diag([1e-6**2, 1e-8**2, 1e-7**2, 1e-4**2]) if Q is None else Q, _Q),
                "R_meas": Param(3e-6 if R_meas is None else R_meas, _VARIANCE, unit="A^2"),
            },
            state="discrete",
            x0=state,
            sample_period=T,
            feedthrough=False,
            state_names=names,
            guard_messages={1: f"filterpy's {kind.upper()} failed (covariance no longer positive definite)"},
        )
        self.ball = P
        self._local = threading.local()

    # Copies and pickles get their own scratch filters (a threading.local does not pickle).
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_local"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    # -- the model -----------------------------------------------------------
    def process(self, x, u0: float, u1: float, p=None) -> np.ndarray:
        """The state one sample period after ``x``, the voltage going linearly from ``u0`` to ``u1``.

        RK4 on the plant's kernel with ``R' = 0``, ``substeps`` steps; ``p``
        is the block's parameter vector (its own by default).

        Examples
        --------
        >>> from blocks.maglev.plant import SIMULATION_PARAMS as P
        >>> kf = KalmanObserver(P, "ekf", sample_period=1e-3)
        >>> x = [P.flux_eq, -P.c, 0.0, P.R]       # at rest at q = 0 ...
        >>> u_eq = P.R * P.current_eq(0.0)       # ... held there by the voltage R i
        >>> bool(np.allclose(kf.process(x, u_eq, u_eq), x, rtol=0.0, atol=1e-15))
        True
        """
        return self._process(np.asarray(x, dtype=float).ravel(), u0, u1, self.p if p is None else p, False)[0]

    def process_jacobian(self, x, u0: float, u1: float, p=None) -> np.ndarray:
        """The exact Jacobian of :meth:`process` with respect to ``x`` (4x4), propagated through the RK4 stages."""
        return self._process(np.asarray(x, dtype=float).ravel(), u0, u1, self.p if p is None else p, True)[1]

    def _process(self, x, u0, u1, p, jac):
        """``(x(t + T), dx(t + T)/dx(t))`` (the Jacobian only when ``jac``, else None)."""
        m, k = p[_KALMAN.m], p[_KALMAN.k]
        ball = LevitatedBall.param_index
        pp = np.zeros(len(ball))  # the plant's parameters; its R is the state's, set at every stage
        pp[ball.m], pp[ball.g], pp[ball.c], pp[ball.k] = m, p[_KALMAN.g], p[_KALMAN.c], k
        T = self.sample_period
        h = T / self.substeps
        x = np.array(x, dtype=float)
        dx = np.zeros(3)
        uu = np.zeros(1)
        stages = np.zeros((4, _N))
        I = np.eye(_N)
        F = I.copy() if jac else None
        A = np.zeros((_N, _N))
        A[1, 2] = 1.0 / m

        def f(z, tau, out):
            pp[ball.R] = z[3]
            uu[0] = u0 + (u1 - u0) * (tau / T)
            LevitatedBall.derivative(0.0, z, uu, pp, dx)
            out[:3] = dx
            out[3] = 0.0

        def jacobian(z):
            # d f / d (x1, x2, x3, R) of x1' = (R/k) x1 x2 + u, x2' = x3/m, x3' = x1^2/(2k) - m g, R' = 0
            x1, x2, R = z[0], z[1], z[3]
            A[0, 0], A[0, 1], A[0, 3] = R * x2 / k, R * x1 / k, x1 * x2 / k
            A[2, 0] = x1 / k
            return A

        for j in range(self.substeps):
            tau = j * h
            z1 = x
            f(z1, tau, stages[0])
            z2 = x + 0.5 * h * stages[0]
            f(z2, tau + 0.5 * h, stages[1])
            z3 = x + 0.5 * h * stages[1]
            f(z3, tau + 0.5 * h, stages[2])
            z4 = x + h * stages[2]
            f(z4, tau + h, stages[3])
            if jac:
                # chain rule through the stages: K_s = A(z_s) dz_s/dx, z_s = x + h a_s K_{s-1}
                K1 = jacobian(z1).copy()
                K2 = jacobian(z2) @ (I + 0.5 * h * K1)
                K3 = jacobian(z3) @ (I + 0.5 * h * K2)
                K4 = jacobian(z4) @ (I + h * K3)
                F = (I + (h / 6.0) * (K1 + 2.0 * K2 + 2.0 * K3 + K4)) @ F
            x = x + (h / 6.0) * (stages[0] + 2.0 * stages[1] + 2.0 * stages[2] + stages[3])
        return x, F

    @staticmethod
    def _hx(x, k):
        x = np.ravel(x)
        return np.array([[-x[0] * x[1] / k]])

    @staticmethod
    def _H(x, k):
        x = np.ravel(x)
        return np.array([[-x[1] / k, -x[0] / k, 0.0, 0.0]])

    # -- filterpy --------------------------------------------------------------
    def _filter(self):
        f = getattr(self._local, "f", None)
        if f is None:
            if self.filter_kind == "ekf":
                f = ExtendedKalmanFilter(dim_x=_N, dim_z=1)
                # filterpy's predict_x applies F linearly; the nonlinear mean is set before predict()
                f.predict_x = lambda u=0: None
            else:
                pts = MerweScaledSigmaPoints(_N, *self.sigma_points)
                f = UnscentedKalmanFilter(
                    dim_x=_N,
                    dim_z=1,
                    dt=self.sample_period,
                    hx=lambda z, k: self._hx(z, k)[0],
                    fx=lambda z, dt, u0, u1, p: self._process(z, u0, u1, p, False)[0],
                    points=pts,
                )
            self._local.f = f
        return f

    def _step(self, x, u, p, xn):
        """One hit: predict over [t_{k-1}, t_k] unless it is the first, then update with i(t_k)."""
        f = self._filter()
        k = p[_KALMAN.k]
        mean = x[_MEAN].copy()
        cov = x[_COV].reshape(_N, _N).copy()
        f.Q = p[_KALMAN.Q : _KALMAN.Q + _N * _N].reshape(_N, _N).copy()
        f.R = np.array([[p[_KALMAN.R_meas]]])
        first = x[_COUNT] == 0
        z = np.array([u[1]])
        if self.filter_kind == "ekf":
            f.x = mean.reshape(_N, 1)
            f.P = cov
            if not first:
                xk, f.F = self._process(mean, x[_UPREV], u[0], p, True)
                f.x = xk.reshape(_N, 1)
                f.predict()
            f.update(z.reshape(1, 1), self._H, self._hx, args=(k,), hx_args=(k,))
        else:
            f.x = mean
            f.P = cov
            if first:
                f.sigmas_f = f.points_fn.sigma_points(f.x, f.P)
            else:
                f.predict(u0=x[_UPREV], u1=u[0], p=p)
            f.update(z, k=k)
        xn[_MEAN] = np.ravel(f.x)
        xn[_COV] = np.ravel(f.P)

    # The kernels are methods, not static: a python_only block may hold Python state (its scratch filter).
    def output(self, t, x, u, p, y):
        c = p[_KALMAN.c]
        y[0] = x[0]
        y[1] = x[1] + c
        y[2] = x[2]
        y[3] = x[3]
        y[4] = x[1]
        d = np.diag(x[_COV].reshape(_N, _N))
        y[5:9] = np.sqrt(np.maximum(d, 0.0))

    def update(self, t, x, u, p, xn):
        xn[:] = x
        if x[_STATUS]:
            return
        try:
            self._step(x, u, p, xn)
        except np.linalg.LinAlgError:
            xn[:] = x
            xn[_STATUS] = 1.0
            return
        xn[_UPREV] = u[0]
        xn[_COUNT] = x[_COUNT] + 1.0

    def guard(self, t, x, u, p):
        return x[_STATUS]
