"""What the studies of the paper's loops share: the loop the observer is watched in, its start, the
state-feedback poles, and the settings of the ``paper-observer`` and ``paper-sensorless`` runs."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from blocks.maglev import SIMULATION_PARAMS
from systems.maglev.loops import (
    IDA_PBC_GAINS,
    REFERENCE_DELAY,
    REFERENCE_HIGH,
    REFERENCE_LOW,
    REFERENCE_PERIOD,
    ClosedLoop,
    paper_loop,
    pulse_reference,
)
from systems.maglev.observer import SIMULATION_TUNING, AdaptiveObserver, ObserverTuning
from systems.maglev.sliding_window import SLIDING_WINDOW_TUNING, SlidingWindowObserver

from .settings import ENGINE, Rule, Setting, SettingError, non_negative, positive, whole_steps

P = SIMULATION_PARAMS
T = SIMULATION_TUNING
#: The paper's initial plant state ``(sqrt(2kmg), 0, 0)``.
PAPER_X0 = (P.flux_eq, 0.0, 0.0)


def averaged_start_flux(params=P, tuning=T) -> float:
    """``sqrt(2 k m g) - eps A0 / (2 pi)``: the flux whose average starts at the levitation flux.

    ``x1 = x1_avg + eps S + O(eps^2)`` and ``S(0) = -A0 / (2 pi)``, so starting
    at ``sqrt(2 k m g)`` puts the averaged flux ``eps A0 / (2 pi)`` above it.

    Examples
    --------
    >>> round(SIMULATION_PARAMS.flux_eq - averaged_start_flux(), 7)
    0.0005305
    """
    return params.flux_eq - tuning.eps * tuning.A0 / (2.0 * math.pi)


def observer_loop(
    *,
    noise: float = 0.0,
    noise_period: float | None = None,
    seed: int = 0,
    x0=None,
    reference=None,
    luenberger_gains: tuple[float, float] | None = None,
) -> ClosedLoop:
    """The state-feedback loop with the KKL observer ``obs``, a Luenberger copy ``obsL`` and ``obsSW``.

    Parameters
    ----------
    noise : float
        Half-width of the uniform current noise [A].
    noise_period : float, optional
        Seconds a noise sample is held; every step when None.
    seed : int
    x0 : (lambda0, q0, p0), optional
        Initial plant state; the paper's by default.
    reference : Block, optional
        :func:`systems.maglev.loops.pulse_reference` by default.
    luenberger_gains : (c1, c2), optional
        Gains of ``obsL``; the KKL-matched default of ``ObserverTuning``.

    Returns
    -------
    ClosedLoop
    """
    loop = paper_loop("state-feedback", noise=noise, noise_period=noise_period, seed=seed, x0=x0, reference=reference)
    tl = loop.tuning.with_(momentum="luenberger")
    if luenberger_gains is not None:
        tl = tl.with_(c1=float(luenberger_gains[0]), c2=float(luenberger_gains[1]))
    loop.add_observer("obsL", AdaptiveObserver(P, tl))
    loop.add_observer("obsSW", SlidingWindowObserver(P, SLIDING_WINDOW_TUNING))
    return loop


def build_observer_loop(reference: dict, **loop_args) -> ClosedLoop:
    """:func:`observer_loop` with the reference :func:`systems.maglev.loops.pulse_reference` ``(**reference)``:
    the builder the paper studies send to their workers (:class:`studies.sweep.Builder`)."""
    return observer_loop(**loop_args, reference=pulse_reference(**reference))


def state_feedback_polynomial(Kp: float, alpha: float, params=P) -> np.ndarray:
    """Coefficients of the IDA-PBC loop's characteristic polynomial (:func:`state_feedback_poles`)."""
    kk = params.flux_eq / params.k
    m = params.m
    return np.array([1.0, Kp / alpha, kk * (alpha / m + Kp), kk * Kp / m])


def state_feedback_poles(Kp: float, alpha: float, params=P) -> np.ndarray:
    """Poles of the IDA-PBC loop with true states, linearized: ``s^3 + (Kp/alpha) s^2 + kk (alpha/m + Kp) s + kk Kp / m``.

    ``kk = lambda* / k``; with the resistive drop cancelled, ``lambda^2 / 2k``
    is the only nonlinearity (``tests/systems/test_loops.py`` checks the
    linearization against the loop).

    Examples
    --------
    >>> [complex(round(z.real, 2), round(z.imag, 2)) for z in np.sort_complex(state_feedback_poles(200.7, 33.4))]
    [(-3.99+0j), (-1.01-97.89j), (-1.01+97.89j)]
    """
    return np.roots(state_feedback_polynomial(Kp, alpha, params))


def loop_mode_hz(gains=IDA_PBC_GAINS, params=P) -> float:
    """Frequency [Hz] of the oscillatory pole pair of the state-feedback IDA-PBC loop, linearized.

    With ``u = R i - Kp ((lam - lam*) / alpha + q - q*) - (alpha / m + Kp) p + s`` the resistive drop
    cancels, so the linearization holds at any operating position (``tests/systems/test_loops.py``).

    Examples
    --------
    >>> round(loop_mode_hz(), 1)
    15.6
    """
    poles = state_feedback_poles(gains["Kp"], gains["alpha"], params)
    return float(np.max(np.abs(poles.imag)) / (2.0 * math.pi))


# -- the settings of the paper studies' runs -------------------------------------------------------
#: A noise sample period: ``"step"`` (one draw per integration step) or seconds.
NOISE_PERIOD = Literal["step"] | float
noise_period = Rule("'step' or > 0", lambda v: v == "step" or v > 0)


def period_label(period) -> str:
    """A noise sample period as run names write it: ``"step"`` or its seconds.

    Examples
    --------
    >>> period_label("step"), period_label(1 / 6000)
    ('step', '0.000166667')
    """
    return "step" if period == "step" else f"{float(period):.6g}"


def period_seconds(period, dt: float) -> float | None:
    """A noise sample period in seconds: ``dt`` for ``"step"``, None (every step) for None."""
    return dt if period == "step" else (None if period is None else float(period))


#: The settings of the state-feedback and the sensorless paper studies.
LOOP_SETTINGS = (
    Setting("t_final", 9.0, "simulated time of each run [s]", check=positive),
    Setting("steps_per_period", 100, "RK4 steps per probing period eps (dt = eps / steps_per_period)", check=positive),
    Setting("record_every", 5, "record every n-th step", check=positive),
    Setting("noise", 0.003, "half-width of the uniform current noise of the noisy runs [A]", check=non_negative),
    Setting("seed", 0, "the noise seed", check=non_negative),
    Setting("engine", "auto", "the simulation engine", type=ENGINE),
    Setting(
        "ss_window", 1.0, "length of each steady window: the end of each hold phase after the first [s]", check=positive
    ),
    Setting("ref_low", REFERENCE_LOW, "the reference's first and rest level [m]"),
    Setting("ref_high", REFERENCE_HIGH, "the reference's other level [m]"),
    Setting("ref_period", REFERENCE_PERIOD, "the reference's period (each level held half of it) [s]", check=positive),
    Setting("ref_delay", REFERENCE_DELAY, "time of the reference's first step [s]", check=non_negative),
)


def checked_step(s: dict, tuning: ObserverTuning = T) -> float:
    """``dt = eps / steps_per_period`` of the settings ``s``, checked against ``tuning``'s delays and windows.

    A step the observer cannot take is a ``SettingError`` naming ``steps_per_period``.
    """
    dt = tuning.eps / s["steps_per_period"]
    try:
        tuning.check_dt(dt)
    except ValueError as err:
        raise SettingError(f"setting 'steps_per_period' = {s['steps_per_period']}: {err}") from None
    return dt


def check_loop_settings(s: dict) -> float:
    """The checks of :data:`LOOP_SETTINGS` and ``noise_periods`` together; returns ``dt``."""
    dt = checked_step(s)
    whole_steps(s["t_final"], dt, "setting 't_final'")
    for per in s["noise_periods"]:
        if per != "step":
            whole_steps(per, dt, f"setting 'noise_periods' (steps_per_period {s['steps_per_period']})")
    return dt
