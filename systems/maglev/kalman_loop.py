"""Integral state feedback on a Kalman filter's estimates: the fourth sensorless design (docs/baselines.md).

The controller is the flux-based scheme's (:class:`blocks.maglev.IntegralStateFeedback`,
gains :func:`systems.maglev.sensorless_loop.integral_gains`); only the estimator
changes. :class:`blocks.maglev.KalmanObserver` (filterpy's EKF or UKF on
``(lambda, q - c, p, R)``) samples the applied voltage and the measured current
every ``sample_period`` and holds its estimates in between, one sample late;
the controller reads them as held, with the measured current ``i_meas`` for its
resistive term. The probing ``A0 sin(2 pi t / eps)`` of the scheme's tuning is
added to the voltage, or not (``probing=False``): the filter needs no
demodulation, so the probing is only more information in the current.

Signals as in :func:`systems.maglev.sensorless_loop.sensorless_loop` (``q``,
``lam``, ``p``, ``i``, ``R``, ``i_meas``, ``u``, ``u_C``, ``q_ref``,
``q_hat``, ``lam_hat``, ``p_hat``, ``R_hat``, ...); the filter's standard
deviations of ``(lambda, q, p, R)`` are ``"obs.std"``.

Also here: :func:`coil_heating` (the plant's resistance rising as the coil
heats, for any closed loop) and :func:`observability_gramian` (the filter's
linearized model along a trajectory).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from blocks import Block, Constant, ScheduledGain
from blocks.maglev import SIMULATION_PARAMS, BallParams, KalmanObserver, LevitatedBall
from blocks.maglev.plant import check_params
from blocks.validate import nonnegative, positive

from ..diagram import Diagram
from .loops import ClosedLoop
from .sensorless import SENSORLESS_TUNING, SensorlessTuning
from .sensorless_loop import sensorless_loop
from .tuning import check_tuning

__all__ = [
    "KALMAN_PERIOD",
    "KALMAN_KINDS",
    "KALMAN_P0",
    "kalman_estimator",
    "kalman_loop",
    "heating_resistance",
    "coil_heating",
    "observability_gramian",
]

#: The filter's default sample period [s]: 1 kHz, ten samples per probing period of the scheme's tuning.
KALMAN_PERIOD = 1e-3
#: filterpy's extended or unscented Kalman filter.
KALMAN_KINDS = ("ekf", "ukf")
#: The default initial covariance of ``(lambda, q - c, p, R)`` in the loop: the resistance prior
#: (1 Ohm std about the scheme's ``R0 = 2 Ohm``) spans the plants of the studies, 1.8 to 3.6 Ohm.
KALMAN_P0 = (0.01**2, 1e-3**2, 1e-3**2, 1.0**2)
#: KalmanObserver's keyword arguments a loop passes through.
_FILTER_OPTIONS = ("Q", "R_meas", "x0", "P0", "substeps", "sigma_points")


def kalman_estimator(
    model: BallParams,
    kind: str = "ekf",
    sample_period: float = KALMAN_PERIOD,
    *,
    tuning: SensorlessTuning = SENSORLESS_TUNING,
    **options,
) -> Diagram:
    """A :class:`KalmanObserver` (block ``kf``) with the ports the scheme's controller reads.

    Outputs those of the filter (``yv_hat``, ``q_hat``, ``lam_hat``, ``p_hat``,
    ``R_hat``, ``std``) and, under the flux-based observer's names, ``lam_a``
    (= ``lam_hat``: the filter's flux, ripple included, as state feedback reads
    the true flux) and ``p_f`` (= ``p_hat``). The filter starts from the
    scheme's initial guesses (``tuning``'s ``lam0``, ``q0``, ``p0``, ``R0``)
    with the covariance :data:`KALMAN_P0` unless ``options`` give ``x0``,
    ``P0``; the other options (``Q``, ``R_meas``, ``substeps``,
    ``sigma_points``) go to the filter as they are.

    Examples
    --------
    >>> est = kalman_estimator(SIMULATION_PARAMS)
    >>> [p.name for p in est.outputs][-2:], est.blocks["kf"].param("R_meas")
    (['lam_a', 'p_f'], 3e-06)
    """
    who = "kalman_estimator"
    M = check_params(who, model)
    T = check_tuning(who, tuning, SensorlessTuning)
    if kind not in KALMAN_KINDS:
        raise ValueError(f"{who}: kind must be one of {KALMAN_KINDS}, got {kind!r}")
    unknown = sorted(set(options) - set(_FILTER_OPTIONS))
    if unknown:
        raise ValueError(f"{who}: unknown filter options {unknown}; valid: {list(_FILTER_OPTIONS)}")
    options.setdefault("x0", (T.initial_flux(M), T.q0, T.p0, T.R0))
    options.setdefault("P0", KALMAN_P0)
    est = Diagram()
    est.add("kf", KalmanObserver(M, kind, sample_period, **options))
    est.expose_input("u", "kf.u")
    est.expose_input("i", "kf.i")
    for name in ("yv_hat", "q_hat", "lam_hat", "p_hat", "R_hat", "std"):
        est.expose_output(name, f"kf.{name}")
    est.expose_output("lam_a", "kf.lam_hat")
    est.expose_output("p_f", "kf.p_hat")
    return est


def kalman_loop(
    kind: str = "ekf",
    *,
    probing: bool = True,
    sample_period: float = KALMAN_PERIOD,
    params: BallParams = SIMULATION_PARAMS,
    tuning: SensorlessTuning = SENSORLESS_TUNING,
    model: BallParams | None = None,
    noise: float = 0.0,
    seed: int = 0,
    quantum: float = 0.0,
    noise_period: float | None = None,
    reference: Block | None = None,
    gains: Mapping[str, float] | None = None,
    poles: Sequence[float] | None = None,
    actuator: Block | Diagram | None = None,
    x0=None,
    filter_options: Mapping[str, object] | None = None,
) -> ClosedLoop:
    """Integral state feedback on an EKF's or a UKF's held estimates, with or without the probing.

    Parameters
    ----------
    kind : {"ekf", "ukf"}
    probing : bool
        Add the tuning's probing to the voltage (False: ``A0 = 0``, the filter unchanged).
    sample_period : float
        The filter's period [s], a whole number of integration steps.
    params : BallParams
        The plant.
    tuning : SensorlessTuning
        The probing (``A0``, ``eps``) and the filter's initial guesses.
    model : BallParams, optional
        What the filter and the controller assume (``params`` by default).
    noise, seed, quantum, noise_period
        The current sensor (:class:`blocks.CurrentSensor`).
    reference, gains, poles, actuator, x0
        As for :func:`systems.maglev.sensorless_loop.sensorless_loop`; the
        filter is fed the voltage at the plant's terminals (after the actuator).
    filter_options : mapping, optional
        :class:`blocks.maglev.KalmanObserver`'s ``Q``, ``R_meas``, ``x0``,
        ``P0``, ``substeps``, ``sigma_points`` (:func:`kalman_estimator`).

    Examples
    --------
    >>> loop = kalman_loop("ekf", probing=False, noise=0.003, seed=1, noise_period=1e-4)
    >>> loop.check_dt(1e-4)
    >>> loop.blocks["probe"].param("A0"), loop.blocks["obs"].blocks["kf"].sample_period
    (0.0, 0.001)
    """
    who = "kalman_loop"
    if not isinstance(probing, bool):
        raise TypeError(f"{who}: probing must be True or False, got {probing!r}")
    P = check_params(who, params)
    M = P if model is None else check_params(who, model)
    T = check_tuning(who, tuning, SensorlessTuning)
    if kind not in KALMAN_KINDS:
        raise ValueError(f"{who}: kind must be one of {KALMAN_KINDS}, got {kind!r}")
    est = kalman_estimator(M, kind, sample_period, tuning=T, **dict(filter_options or {}))
    loop = sensorless_loop(
        params=P,
        tuning=T,
        model=M,
        noise=noise,
        seed=seed,
        quantum=quantum,
        noise_period=noise_period,
        reference=reference,
        gains=gains,
        poles=poles,
        actuator=actuator,
        x0=x0,
        estimator=est,
    )
    if not probing:
        loop.blocks["probe"] = loop.blocks["probe"].with_params(A0=0.0)
    return loop


def heating_resistance(R: float, rise: float, tau: float) -> Diagram:
    """A source ``y = R (1 + rise (1 - exp(-t / tau)))`` [Ohm]: a coil warming up with time constant ``tau``.

    Examples
    --------
    >>> from systems import simulate
    >>> res = simulate(heating_resistance(2.0, 0.3, 1.0), 1.0, 0.5, engine="interpreted")
    >>> round(float(res["y"][-1]), 6)  # 2 (1 + 0.3 (1 - e^-1))
    2.379272
    """
    who = "heating_resistance"
    R, rise, tau = positive(who, "R", R), nonnegative(who, "rise", rise), positive(who, "tau", tau)
    d = Diagram()
    d.add("one", Constant(1.0))
    d.add("R", ScheduledGain(R, R * (1.0 + rise), tau))
    d.connect("one.y", "R.u")
    d.expose_output("y", "R.y")
    return d


def coil_heating(loop: ClosedLoop, rise: float, tau: float) -> ClosedLoop:
    """``loop`` with its plant's resistance rising by the fraction ``rise`` with time constant ``tau`` [s].

    The plant (``ball``) takes its resistance from the input ``R``
    (``LevitatedBall(R_input=True)``, same parameters and start), fed by the
    loop's block ``R``, now :func:`heating_resistance`. The loop's output ``R``
    and whatever read ``R.y`` (state feedback's controller) get the true
    ``R(t)``; the estimators see nothing of it but its effect. Changes and
    returns ``loop``.

    Examples
    --------
    >>> loop = coil_heating(kalman_loop(), 0.3, 2.0)
    >>> [p.name for p in loop.blocks["ball"].inputs]
    ['u', 'R']
    """
    who = "coil_heating"
    if not isinstance(loop, ClosedLoop):
        raise TypeError(f"{who}: loop must be a ClosedLoop (e.g. kalman_loop()), got {type(loop).__name__}")
    ball = loop.blocks["ball"]
    if len(ball.inputs) > 1:
        raise ValueError(f"{who}: the plant of this loop already takes its resistance from an input")
    P = BallParams(**{n: float(ball.param(n)) for n in ("m", "g", "R", "c", "k")})
    x0 = (ball.x0[0], ball.x0[1] + P.c, ball.x0[2])
    source = heating_resistance(P.R, rise, tau)  # checks rise and tau first
    loop.blocks["ball"] = LevitatedBall(P, x0, R_input=True)
    loop.blocks["R"] = source
    loop.connect("R.y", "ball.R")
    return loop


def observability_gramian(kf: KalmanObserver, X, u, scale=None) -> np.ndarray:
    """The observability Gramian of ``kf``'s linearized model along samples of a trajectory.

    ``W = sum_j (H_j Phi_j)' (H_j Phi_j) / R_meas`` over the samples ``j``,
    ``Phi_j`` the product of the process Jacobians from the first sample
    (:meth:`KalmanObserver.process_jacobian`, the voltage ``u`` at the
    samples), ``H_j`` the current's row ``(-x2 / k, -x1 / k, 0, 0)``. Scaled as
    ``D W D``, ``D = diag(scale)`` (typical sizes of the states), so that its
    eigenvalues compare directions: an eigenvalue ``w`` means that the
    measurements pin that scaled direction to a standard deviation of
    ``1 / sqrt(w)``.

    Parameters
    ----------
    kf : KalmanObserver
        Its model, sample period and ``R_meas``.
    X : array_like, shape (n, 4)
        The true ``(lambda, q - c, p, R)`` at ``n`` consecutive samples of ``kf``.
    u : array_like, shape (n,)
        The applied voltage at those samples.
    scale : array_like of 4, optional
        ``(sqrt(2 k m g), c, 1e-3, R)`` of the filter's model by default.

    Examples
    --------
    >>> kf = KalmanObserver(SIMULATION_PARAMS, "ekf", sample_period=1e-3)
    >>> P = SIMULATION_PARAMS
    >>> X = np.tile([P.flux_eq, -P.c, 0.0, P.R], (50, 1))
    >>> w = np.linalg.eigvalsh(observability_gramian(kf, X, np.full(50, P.R * P.current_eq(0.0))))
    >>> bool(w[0] > 0)  # observable at rest without probing
    True
    """
    who = "observability_gramian"
    X = np.asarray(X, dtype=float)
    u = np.asarray(u, dtype=float).ravel()
    if X.ndim != 2 or X.shape[1] != 4 or u.size != X.shape[0] or X.shape[0] < 2:
        raise ValueError(
            f"{who}: X must be (n, 4) samples of (lambda, q - c, p, R) and u their n voltages, n >= 2; "
            f"got X {X.shape}, u {u.shape}"
        )
    k, c = float(kf.param("k")), float(kf.param("c"))
    if scale is None:
        scale = (np.sqrt(2.0 * k * float(kf.param("m")) * float(kf.param("g"))), c, 1e-3, float(np.mean(X[:, 3])))
    D = np.diag(np.asarray(scale, dtype=float))
    Phi, W = np.eye(4), np.zeros((4, 4))
    for j in range(X.shape[0]):
        H = np.array([[-X[j, 1] / k, -X[j, 0] / k, 0.0, 0.0]]) @ Phi
        W += H.T @ H
        if j + 1 < X.shape[0]:
            Phi = kf.process_jacobian(X[j], u[j], u[j + 1]) @ Phi
    return D @ (W / float(kf.param("R_meas"))) @ D
