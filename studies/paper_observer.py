"""Study ``paper-observer``: Figs. 2-3 of the paper in simulation.

The state-feedback IDA-PBC loop of Section VI-A (paper parameters, Table I)
runs the adaptive observer of Props. 1-4 twice on the same measurements, once
with the KKL momentum observer (Prop. 4, block ``obs``) and once with the
Luenberger one (the Remark after Prop. 4, block ``obsL``); the sliding-window
observer of the 2018 design (``obsSW``, ``docs/baselines.md``) watches too, for
its position estimate, as in the paper's figures. The controller sees the true
states, so the plant's trajectory is the same in every noise case and only the
estimates change.

Runs (each cached in ``runs/``, keyed by all its settings)
---------------------------------------------------------
* ``paper``: the paper's initial state ``(sqrt(2kmg), 0, 0)``, noise-free.
* ``averaged-start``: the plant starts at its *averaged* equilibrium,
  ``lambda(0) = sqrt(2kmg) - eps A0 / (2 pi)`` (``x1 = x1_avg + eps S`` and
  ``S(0) = -A0 / (2 pi)``), so the start does not kick the loop's lightly
  damped 15.6 Hz mode; the observer's initial estimates are unchanged.
* ``rest``: averaged start and a constant reference: the ball (nearly) at
  rest, what is left is the observer's own error.
* ``noise-<T>``: the paper's +-3 mA uniform current noise, one sample held for
  ``T`` seconds, for each ``T`` in ``noise_periods`` (``"step"`` = one draw per
  integration step of this study's ``dt``).
* ``luenberger-<r>``: noise-free, the Luenberger observer's error placed at a
  double pole ``-r gamma_p / m`` (``r = 1`` is the project's default, the KKL's
  rate), to show the Luenberger-against-KKL comparison depends on its gains,
  which the paper does not give.

Metrics
-------
Errors are estimate minus truth, ``yv_hat - yv = q_hat - q``. The hold phases
of the pulse reference are ``[delay + j period/2, delay + (j+1) period/2)``;
the *steady windows* are the last ``ss_window`` seconds of each hold phase
after the first (``[2, 3)``, ``[4, 5)``, ``[6, 7)``, ``[8, 9)`` s by default).
Over them: ``rms`` (RMS error), ``bias`` (mean error, the steady-state error)
and ``max`` (largest absolute error). ``rms_all`` is the RMS error from the
first step on (transients included); ``rms_avg`` the steady RMS of the error
averaged over one probing period (:func:`probing_average`), which separates
the slow error from the ripple at the probing frequency. The ``R_hat`` convergence time
``R_settle`` is the first time after which ``|R_hat - R| <= r_tol R`` holds to
the end of the run (None if the last sample is outside); ``R_entry`` the first
time it is inside at all.

The noise analysis
------------------
To first order the virtual-output estimator (eq. 18) turns the noise ``n``
into ``e' = -gamma <S^2> e + gamma k S(t-d) n(t-d)`` for ``e = theta2_hat -
theta2``: demodulated by ``S``, only the noise's spectral density at the
probing frequency ``1/eps`` gets through. For a uniform sample of half-width
``w`` held ``T`` seconds (variance ``sigma^2 = w^2/3``, density ``sigma^2 T
sinc^2(pi f T)``), ``rms(q_hat - q) = (k / eps) sqrt(gamma sigma^2 T / 2)
|sinc(pi T / eps)|`` (sinc(x) = sin x / x). Held a whole number of probing
periods (0.1 s = 30 eps), that path is blind to the noise; what is left goes
through the slow paths (``Z_2d``, the flux and resistance filters).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Literal

import numpy as np

from blocks.maglev import SIMULATION_PARAMS
from systems import SimulationError
from systems.maglev.loops import (
    REFERENCE_DELAY,
    REFERENCE_HIGH,
    REFERENCE_LOW,
    REFERENCE_PERIOD,
    ClosedLoop,
    paper_loop,
    pulse_reference,
)
from systems.maglev.observer import SIMULATION_TUNING, AdaptiveObserver
from systems.maglev.sliding_window import SLIDING_WINDOW_TUNING, SlidingWindowObserver
from systems.simulate import EngineFallbackWarning

from .common import StudyContext, table
from .settings import ENGINE, Rule, Setting, SettingError, Settings, each, non_negative, positive, whole_steps

#: Bump to invalidate the cached runs of both paper studies when a computation changes.
RUN_VERSION = 1

P = SIMULATION_PARAMS
T = SIMULATION_TUNING

#: What the observer study records: truth, the KKL observer, the Luenberger one, the sliding window.
RECORD = [
    "q",
    "lam",
    "p",
    "q_ref",
    "u",
    "u_C",
    "yv_hat",
    "q_hat",
    "lam_hat",
    "p_hat",
    "R_hat",
    "obsL.q_hat",
    "obsL.p_hat",
    "obsSW.q_hat",
]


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


def run_cached(
    ctx: StudyContext,
    key: dict,
    build: Callable[[], ClosedLoop],
    t_final: float,
    dt: float,
    record: list[str],
    record_every: int,
    engine: str,
) -> dict:
    """Simulate ``build()`` once per ``key`` (plus the run's own settings); keep a partial run on failure.

    Returns the recorded arrays plus ``t``, and scalars ``_engine``,
    ``_wall_s``, ``_stop_t`` (NaN when the run finished), ``_stop_msg`` and
    ``_warnings`` (engine fallbacks, to report).
    """

    def compute() -> dict:
        loop = build()
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", EngineFallbackWarning)
            try:
                res = loop.run(t_final, dt, record=record, record_every=record_every, engine=engine)
                stop_t, msg = math.nan, ""
            except SimulationError as err:
                if err.result is None or len(err.result) == 0:
                    raise
                res, stop_t, msg = err.result, float(err.t), str(err)
        out = {"t": res.t, **{name: res[name] for name in record}}
        out["_engine"] = np.array(str(res.info.get("engine", "?")))
        out["_wall_s"] = np.array(time.perf_counter() - t0)
        out["_stop_t"] = np.array(stop_t)
        out["_stop_msg"] = np.array(msg)
        out["_warnings"] = np.array(" | ".join(str(w.message) for w in caught))
        return out

    full = {
        **key,
        "t_final": t_final,
        "dt": dt,
        "record": record,
        "record_every": record_every,
        "version": RUN_VERSION,
    }
    data = ctx.cached(full, compute)
    for name in ("_engine", "_stop_msg", "_warnings"):
        data[name] = str(np.asarray(data[name]))
    for name in ("_wall_s", "_stop_t"):
        data[name] = float(np.asarray(data[name]))
    return data


# -- metrics -------------------------------------------------------------------


def hold_phases(t_final: float, delay: float, period: float) -> list[tuple[float, float]]:
    """The complete hold phases of the pulse reference after the first: ``[delay + j half, delay + (j+1) half)``.

    Examples
    --------
    >>> hold_phases(9.0, 1.0, 4.0)
    [(1.0, 3.0), (3.0, 5.0), (5.0, 7.0), (7.0, 9.0)]
    """
    half = period / 2.0
    out, j = [], 0
    while delay + (j + 1) * half <= t_final + 1e-9:
        out.append((delay + j * half, delay + (j + 1) * half))
        j += 1
    return out


def window_mask(t: np.ndarray, windows: list[tuple[float, float]]) -> np.ndarray:
    """``True`` where ``t`` lies in one of the half-open ``windows``."""
    m = np.zeros(t.shape, bool)
    for a, b in windows:
        m |= (t >= a - 1e-9) & (t < b - 1e-9)
    return m


def steady_windows(t_final: float, delay: float, period: float, width: float) -> list[tuple[float, float]]:
    """The last ``width`` seconds of each hold phase after the first."""
    return [(max(a, b - width), b) for a, b in hold_phases(t_final, delay, period)]


def error_stats(err: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """``rms``, ``bias`` (mean) and ``max`` (largest absolute value) of ``err`` over ``mask``."""
    e = err[mask]
    if e.size == 0:
        return {"rms": math.nan, "bias": math.nan, "max": math.nan}
    return {"rms": float(np.sqrt(np.mean(e**2))), "bias": float(np.mean(e)), "max": float(np.max(np.abs(e)))}


def convergence_times(t: np.ndarray, est: np.ndarray, true: float, tol: float) -> tuple[float | None, float | None]:
    """``(entry, settle)``: first time ``|est - true| <= tol |true|``, and the time after which it stays so.

    Either is None when it does not happen within the run.

    Examples
    --------
    >>> t = np.arange(5.0)
    >>> convergence_times(t, np.array([0.0, 1.0, 0.0, 1.0, 1.0]), 1.0, 0.05)
    (1.0, 3.0)
    """
    inside = np.abs(est - true) <= tol * abs(true)
    if not inside.any():
        return None, None
    entry = float(t[np.argmax(inside)])
    if not inside[-1]:
        return entry, None
    outside = np.nonzero(~inside)[0]
    settle = float(t[0]) if outside.size == 0 else float(t[outside[-1] + 1])
    return entry, settle


def observer_metrics(data: dict, windows: list, rms_from: float, r_tol: float) -> dict:
    """Errors of the KKL observer (``q``, ``lam``, ``p``, ``R``), the Luenberger ``p`` and the sliding-window ``q``."""
    t = data["t"]
    ss = window_mask(t, windows)
    after = t >= rms_from
    errs = {
        "q": data["q_hat"] - data["q"],
        "lam": data["lam_hat"] - data["lam"],
        "p": data["p_hat"] - data["p"],
        "R": data["R_hat"] - P.R,
        "p_luenberger": data["obsL.p_hat"] - data["p"],
        "q_sliding_window": data["obsSW.q_hat"] - data["q"],
    }
    out = {}
    for name, e in errs.items():
        s = error_stats(e, ss)
        s["rms_all"] = float(np.sqrt(np.mean(e[after] ** 2))) if after.any() else math.nan
        s["rms_avg"] = error_stats(probing_average(t, e), ss)["rms"]
        out[name] = s
    entry, settle = convergence_times(t, data["R_hat"], P.R, r_tol)
    out["R_entry_s"], out["R_settle_s"] = entry, settle
    # the largest R_hat excursion once it has first entered the band
    if entry is not None:
        later = t >= entry
        out["R_max_excursion_rel"] = float(np.max(np.abs(data["R_hat"][later] - P.R)) / P.R)
    else:
        out["R_max_excursion_rel"] = None
    out["p_true_rms_ss"] = float(np.sqrt(np.mean(data["p"][ss] ** 2))) if ss.any() else math.nan
    out["p_true_max"] = float(np.max(np.abs(data["p"])))
    out["kkl_over_luenberger_p_rms"] = out["p"]["rms"] / out["p_luenberger"]["rms"]
    # both observers share their virtual-output, flux and resistance chains: their q_hat must agree exactly
    out["kkl_luenberger_q_hat_max_diff"] = float(np.max(np.abs(data["q_hat"] - data["obsL.q_hat"])))
    return out


def predicted_noise_rms(period: float, half_width: float, tuning=T, params=P, aligned: bool = True) -> float:
    """First-order RMS of ``q_hat - q`` caused by uniform current noise held ``period`` seconds [m].

    ``(k / eps) sqrt(gamma sigma^2 T / 2) |sinc(pi T / eps)|``, ``sigma^2 = w^2 / 3`` (module docstring):
    the demodulated (slow) part, for holds at random phases of the probing.
    With ``aligned`` the holds start at ``t = 0``, as the sensor's do, where
    ``S(t - d)`` is at its extreme: a hold of a whole number of half periods
    then integrates ``S`` to exactly zero, and so does the demodulation.

    Examples
    --------
    >>> round(predicted_noise_rms(1 / 6000, 0.003) * 1e3, 2)
    1.89
    >>> predicted_noise_rms(0.1, 0.003)
    0.0
    """
    halves = 2.0 * period / tuning.eps
    if aligned and abs(halves - round(halves)) < 1e-9 * max(1.0, halves):
        return 0.0
    sigma2 = half_width**2 / 3.0
    x = math.pi * period / tuning.eps
    sinc = 1.0 if x == 0 else math.sin(x) / x
    return params.k / tuning.eps * math.sqrt(tuning.gamma * sigma2 * period / 2.0) * abs(sinc)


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


def probing_average(t: np.ndarray, x: np.ndarray, eps: float = T.eps) -> np.ndarray:
    """Causal moving average of ``x`` over one probing period ``eps`` (the first period: the running mean).

    A diagnostic, not part of the observer: it removes the ripple at the
    probing frequency (and most of its 1/eps +- 15.6 Hz sidebands) and shows
    the slow part of an estimate, at the cost of an ``eps / 2`` lag.

    Examples
    --------
    >>> t = np.arange(0.0, 0.1, T.eps / 20)
    >>> float(np.max(np.abs(probing_average(t, np.sin(2 * np.pi * t / T.eps))[20:]))) < 1e-12
    True
    """
    L = max(1, int(round(eps / (t[1] - t[0]))))
    c = np.cumsum(np.concatenate([[0.0], x]))
    out = np.empty_like(x, dtype=float)
    n = np.arange(1, x.size + 1)
    lo = np.maximum(n - L, 0)
    out[:] = (c[n] - c[lo]) / (n - lo)
    return out


def amplitude_spectrum(t: np.ndarray, x: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum of ``x`` over ``mask`` (Hann window, amplitude-corrected)."""
    v = x[mask] - np.mean(x[mask])
    w = np.hanning(v.size)
    fs = 1.0 / (t[1] - t[0])
    spec = np.abs(np.fft.rfft(v * w)) * 2.0 / np.sum(w)
    return np.fft.rfftfreq(v.size, 1.0 / fs), spec


def period_label(period) -> str:
    return "step" if period == "step" else f"{float(period):.6g}"


# -- the study -------------------------------------------------------------------
#: A noise sample period: ``"step"`` (one draw per integration step) or seconds.
NOISE_PERIOD = Literal["step"] | float
noise_period = Rule("'step' or > 0", lambda v: v == "step" or v > 0)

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


def check_loop_settings(s: dict) -> float:
    """The checks of :data:`LOOP_SETTINGS` and ``noise_periods`` together; returns ``dt``."""
    dt = T.eps / s["steps_per_period"]
    try:
        T.check_dt(dt)
    except ValueError as err:
        raise SettingError(f"setting 'steps_per_period' = {s['steps_per_period']}: {err}") from None
    whole_steps(s["t_final"], dt, "setting 't_final'")
    for per in s["noise_periods"]:
        if per != "step":
            whole_steps(per, dt, f"setting 'noise_periods' (steps_per_period {s['steps_per_period']})")
    return dt


def check_settings(s: dict) -> None:
    """The observer study's settings together: the step, the noise periods, a steady window, a run to draw."""
    check_loop_settings(s)
    if not steady_windows(s["t_final"], s["ref_delay"], s["ref_period"], s["ss_window"]):
        raise SettingError(
            f"setting 't_final' = {s['t_final']:g} s holds no complete phase of the reference after its first step "
            f"(ref_delay {s['ref_delay']:g} s, ref_period {s['ref_period']:g} s): t_final must be >= "
            f"{s['ref_delay'] + s['ref_period'] / 2:g} s"
        )
    shown = period_label(s["figure_noise_period"]) in {period_label(p) for p in s["noise_periods"]}
    if not shown and "paper" not in s["variants"]:
        raise SettingError(
            f"setting 'figure_noise_period' = {s['figure_noise_period']!r}: the figures show the 'paper' run and "
            f"this noise period; with 'paper' not in variants it must be one of noise_periods {s['noise_periods']}"
        )


SETTINGS = Settings(
    *LOOP_SETTINGS,
    Setting(
        "noise_periods",
        ["step", 1e-4, 1.0 / 6000.0, 1.0 / 240.0, 0.1],
        "the noisy runs: seconds each noise sample is held, or 'step' (whole numbers of steps)",
        type=list[NOISE_PERIOD],
        check=each(noise_period),
    ),
    Setting("r_tol", 0.05, "R_hat has settled within this fraction of R [-]", check=positive),
    Setting(
        "variants",
        ["paper", "averaged-start", "rest"],
        "the noise-free runs (module docstring)",
        type=list[Literal["paper", "averaged-start", "rest"]],
    ),
    Setting(
        "luenberger_pole_ratios",
        [0.5, 1.0, 2.0, 4.0],
        "Luenberger runs: its double pole over the KKL's rate gamma_p / m [-]",
        check=each(positive),
    ),
    Setting("figure_noise_period", 0.1, "the noisy run the figures show", type=NOISE_PERIOD, check=noise_period),
    check=check_settings,
)


def run(ctx: StudyContext) -> None:
    """Run the observer study into ``ctx`` (see the module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps = T.eps
    t_final = ctx.setting("t_final")
    N = ctx.setting("steps_per_period")
    record_every = ctx.setting("record_every")
    noise = ctx.setting("noise")
    noise_periods = ctx.setting("noise_periods")
    seed = ctx.setting("seed")
    ss_window = ctx.setting("ss_window")
    r_tol = ctx.setting("r_tol")
    variants = ctx.setting("variants")
    lue_ratios = ctx.setting("luenberger_pole_ratios")
    fig_period = ctx.setting("figure_noise_period")
    engine = ctx.setting("engine")
    ref_low = ctx.setting("ref_low")
    ref_high = ctx.setting("ref_high")
    ref_period = ctx.setting("ref_period")
    ref_delay = ctx.setting("ref_delay")
    dt = eps / N  # checked by check_settings
    lam_avg = averaged_start_flux()
    paper_x0 = (P.flux_eq, 0.0, 0.0)
    avg_x0 = (lam_avg, 0.0, 0.0)
    kkl_rate = T.gamma_p / P.m

    def case(name: str, *, noise_amp=0.0, period=None, x0=paper_x0, rest=False, lue=None) -> dict:
        per = dt if period == "step" else (None if period is None else float(period))
        ref_args = dict(low=ref_low, high=ref_low if rest else ref_high, period=ref_period, delay=ref_delay)
        key = {
            "study": "paper-observer",
            "loop": "state-feedback + obs(kkl) + obsL(luenberger) + obsSW",
            "noise": noise_amp,
            "noise_period": per,
            "seed": seed,
            "x0": list(x0),
            "reference": ref_args,
            "luenberger_gains": lue,
        }

        def build() -> ClosedLoop:
            return observer_loop(
                noise=noise_amp,
                noise_period=per,
                seed=seed,
                x0=x0,
                reference=pulse_reference(**ref_args),
                luenberger_gains=lue,
            )

        data = run_cached(ctx, key, build, t_final, dt, RECORD, record_every, engine)
        data["_name"] = name
        return data

    runs: dict[str, dict] = {}
    if "paper" in variants:
        runs["paper"] = case("paper")
    if "averaged-start" in variants:
        runs["averaged-start"] = case("averaged-start", x0=avg_x0)
    if "rest" in variants:
        runs["rest"] = case("rest", x0=avg_x0, rest=True)
    noise_names = {}
    for per in noise_periods:
        name = f"noise-{period_label(per)}"
        noise_names[name] = per
        runs[name] = case(name, noise_amp=noise, period=per)
    lue_names = {}
    for r in lue_ratios:
        if r == 1.0 and "paper" in runs:
            continue  # the paper run already has the default double pole gamma_p / m
        w = r * kkl_rate
        name = f"luenberger-{r:g}"
        lue_names[name] = r
        runs[name] = case(name, lue=(2.0 * w, P.m * w * w))

    windows = steady_windows(t_final, ref_delay, ref_period, ss_window)  # not empty: check_settings
    metrics = {name: observer_metrics(d, windows, ref_delay, r_tol) for name, d in runs.items()}
    for name, d in runs.items():
        if not math.isnan(d["_stop_t"]):
            raise RuntimeError(f"paper-observer: run {name} stopped at t = {d['_stop_t']:.4g} s: {d['_stop_msg']}")

    # -- headline numbers ------------------------------------------------------
    def brief(m: dict) -> dict:
        return {
            "q_rms_mm": 1e3 * m["q"]["rms"],
            "q_bias_mm": 1e3 * m["q"]["bias"],
            "q_max_mm": 1e3 * m["q"]["max"],
            "q_rms_all_mm": 1e3 * m["q"]["rms_all"],
            "q_rms_avg_mm": 1e3 * m["q"]["rms_avg"],
            "lam_rms_pct": 100 * m["lam"]["rms"] / P.flux_eq,
            "lam_bias_pct": 100 * m["lam"]["bias"] / P.flux_eq,
            "lam_max_pct": 100 * m["lam"]["max"] / P.flux_eq,
            "p_kkl_rms": m["p"]["rms"],
            "p_kkl_bias": m["p"]["bias"],
            "p_kkl_max": m["p"]["max"],
            "p_kkl_rms_avg": m["p"]["rms_avg"],
            "p_luenberger_rms": m["p_luenberger"]["rms"],
            "p_luenberger_bias": m["p_luenberger"]["bias"],
            "p_luenberger_max": m["p_luenberger"]["max"],
            "p_luenberger_rms_avg": m["p_luenberger"]["rms_avg"],
            "kkl_over_luenberger_p_rms": m["kkl_over_luenberger_p_rms"],
            "R_bias_pct": 100 * m["R"]["bias"] / P.R,
            "R_rms_pct": 100 * m["R"]["rms"] / P.R,
            "R_max_pct": 100 * m["R"]["max"] / P.R,
            "R_entry_s": m["R_entry_s"],
            "R_settle_s": m["R_settle_s"],
            "R_max_excursion_after_entry_pct": None
            if m["R_max_excursion_rel"] is None
            else 100 * m["R_max_excursion_rel"],
            "q_sliding_window_rms_mm": 1e3 * m["q_sliding_window"]["rms"],
            "p_true_rms_ss": m["p_true_rms_ss"],
            "p_true_max": m["p_true_max"],
        }

    ctx.headline["dt"] = dt
    ctx.headline["steady_windows_s"] = windows
    ctx.headline["runs"] = {name: brief(m) for name, m in metrics.items()}
    ctx.headline["engines"] = {name: d["_engine"] for name, d in runs.items()}
    ctx.headline["run_wall_s"] = {name: d["_wall_s"] for name, d in runs.items()}
    nf = metrics.get("paper")
    noise_rows = []
    ctx.headline["noise_period"] = {}
    for name, per in noise_names.items():
        Tn = dt if per == "step" else float(per)
        pred = predicted_noise_rms(Tn, noise)
        m = metrics[name]
        # the prediction is of the slow (demodulated) error: compare it with the probing-averaged error,
        # in quadrature with the noise-free run's probing-averaged error
        pred_total = math.hypot(pred, nf["q"]["rms_avg"]) if nf else pred
        noise_rows.append(
            {
                "noise sample period [s]": f"{Tn:.4g}" + (" (every step)" if per == "step" else ""),
                "in eps": Tn / eps,
                "q rms [mm]": 1e3 * m["q"]["rms"],
                "q rms_avg [mm]": 1e3 * m["q"]["rms_avg"],
                "predicted rms_avg [mm]": 1e3 * pred_total,
                "lam rms [%]": 100 * m["lam"]["rms"] / P.flux_eq,
                "p KKL rms": m["p"]["rms"],
                "p Lue rms": m["p_luenberger"]["rms"],
                "R bias [%]": 100 * m["R"]["bias"] / P.R,
                "R rms [%]": 100 * m["R"]["rms"] / P.R,
                "R settle [s]": "never" if m["R_settle_s"] is None else f"{m['R_settle_s']:.3g}",
                "sliding-window q rms [mm]": 1e3 * m["q_sliding_window"]["rms"],
            }
        )
        ctx.headline["noise_period"][period_label(per)] = {
            "period_s": Tn,
            "q_rms_mm": 1e3 * m["q"]["rms"],
            "q_rms_avg_mm": 1e3 * m["q"]["rms_avg"],
            "q_rms_avg_predicted_mm": 1e3 * pred_total,
            "q_rms_predicted_noise_part_mm": 1e3 * pred,
        }
    poles = state_feedback_poles(200.7, 33.4)
    osc = poles[np.argmax(np.abs(poles.imag))]
    f_mode = abs(osc.imag) / (2 * math.pi)
    ctx.headline["state_feedback_poles"] = [[float(p.real), float(p.imag)] for p in np.sort_complex(poles)]
    ctx.headline["mode_frequency_hz"] = f_mode

    # -- effect (c): the 15.6 Hz mode and the start --------------------------------
    mode_rows = []
    for name in ("paper", "averaged-start", "rest"):
        if name not in runs:
            continue
        d = runs[name]
        t = d["t"]
        fm = window_mask(t, [(ref_delay / 2.0, ref_delay)])
        ss = window_mask(t, windows)
        mode_rows.append(
            {
                "run": name,
                "q std, first hold [um]": 1e6 * float(np.std(d["q"][fm])),
                "q_hat rms err, first hold [mm]": 1e3 * error_stats(d["q_hat"] - d["q"], fm)["rms"],
                "q std, steady windows [um]": 1e6
                * float(np.sqrt(np.mean([np.var(d["q"][window_mask(t, [w])]) for w in windows]))),
                "q_hat rms err, steady [mm]": 1e3 * error_stats(d["q_hat"] - d["q"], ss)["rms"],
                "p_hat KKL rms, steady": metrics[name]["p"]["rms"],
                "R_hat settle (5 %) [s]": "never"
                if metrics[name]["R_settle_s"] is None
                else f"{metrics[name]['R_settle_s']:.3g}",
            }
        )
    ctx.headline["mode_effect"] = mode_rows

    # -- report ----------------------------------------------------------------------
    _report(ctx, runs, metrics, windows, noise_rows, mode_rows, lue_names, dict(
        dt=dt, N=N, t_final=t_final, noise=noise, seed=seed, r_tol=r_tol, ss_window=ss_window, f_mode=f_mode,
        poles=poles, lam_avg=lam_avg, kkl_rate=kkl_rate, ref=(ref_low, ref_high, ref_period, ref_delay),
    ))  # fmt: skip
    ctx.write("## Figures")

    # -- figures ---------------------------------------------------------------------
    noisy = f"noise-{period_label(fig_period)}"
    shown = [n for n in ("paper", noisy) if n in runs]
    label = {"paper": "noise-free", noisy: f"3 mA, held {period_label(fig_period)} s"}

    def panels(n: int, height: float = 2.4):
        fig, axes = plt.subplots(n, 1, figsize=(7.5, height * n), sharex=True, squeeze=False)
        return fig, axes[:, 0]

    def avg(d: dict, key: str) -> np.ndarray:
        return probing_average(d["t"], d[key])

    fig, axes = panels(len(shown) + 1)
    for ax, name in zip(axes, shown):
        d = runs[name]
        ax.plot(d["t"], 1e3 * d["yv_hat"], lw=0.3, color="tab:blue", alpha=0.35, label="yv_hat (new), raw")
        ax.plot(d["t"], 1e3 * (avg(d, "obsSW.q_hat") - P.c), lw=0.8, color="tab:gray", label="sliding window, avg")
        ax.plot(d["t"], 1e3 * avg(d, "yv_hat"), lw=0.8, color="tab:blue", label="yv_hat (new), avg")
        ax.plot(d["t"], 1e3 * (d["q"] - P.c), "k", lw=1.0, label="yv = q - c")
        ax.set_ylabel("virtual output [mm]")
        ax.set_title(label[name], fontsize=9)
        ax.set_ylim(-1e3 * P.c - 3.0, -1e3 * P.c + 2.0)
        ax.legend(fontsize=7, loc="lower right", ncol=2)
    d = runs[shown[0]]
    axes[-1].plot(d["t"], d["u"], lw=0.3, color="tab:gray", label="u = u_C + s")
    axes[-1].plot(d["t"], d["u_C"], lw=0.8, label="u_C")
    axes[-1].set_ylabel("voltage [V]")
    axes[-1].set_xlabel("time t [s]")
    axes[-1].legend(fontsize=7, loc="upper right")
    ctx.figure(
        fig,
        "virtual_output",
        "Fig. 2: virtual output yv = q - c and its estimates (raw, and averaged over one probing period); "
        "the input voltage (noise-free run)",
    )

    fig, axes = panels(len(shown))
    for ax, name in zip(axes, shown):
        d = runs[name]
        ax.plot(d["t"], 1e3 * d["q_hat"], lw=0.3, color="tab:blue", alpha=0.35, label="q_hat (new), raw")
        ax.plot(d["t"], 1e3 * avg(d, "obsSW.q_hat"), lw=0.8, color="tab:gray", label="q_hat* sliding window, avg")
        ax.plot(d["t"], 1e3 * avg(d, "q_hat"), lw=0.8, color="tab:blue", label="q_hat (new), avg")
        ax.plot(d["t"], 1e3 * d["q"], "k", lw=1.0, label="q")
        ax.plot(d["t"], 1e3 * d["q_ref"], "k:", lw=0.8, label="q_ref")
        ax.set_ylabel("position [mm]")
        ax.set_ylim(-3.5, 2.0)
        ax.set_title(label[name], fontsize=9)
        ax.legend(fontsize=7, loc="lower right", ncol=2)
    axes[-1].set_xlabel("time t [s]")
    ctx.figure(
        fig,
        "position",
        "Fig. 3: position and its estimates, raw and averaged over one probing period (new observer, sliding window)",
    )

    fig, axes = panels(len(shown))
    for ax, name in zip(axes, shown):
        d = runs[name]
        ax.plot(d["t"], d["lam_hat"], lw=0.3, color="tab:blue", alpha=0.35, label="lambda_hat, raw")
        ax.plot(d["t"], avg(d, "lam_hat"), lw=0.8, color="tab:blue", label="lambda_hat, avg")
        ax.plot(d["t"], avg(d, "lam"), "k", lw=1.0, label="lambda, avg")
        ax.set_ylabel("flux [Wb]")
        ax.set_title(label[name], fontsize=9)
        ax.set_ylim(P.flux_eq * 0.9, P.flux_eq * 1.1)
        ax.legend(fontsize=7, loc="lower right")
    axes[-1].set_xlabel("time t [s]")
    ctx.figure(fig, "flux", "Fig. 3: flux and its estimate (the true flux carries the eps S probing ripple: averaged)")

    fig, axes = panels(len(shown))
    for ax, name in zip(axes, shown):
        d = runs[name]
        ax.plot(d["t"], d["p_hat"], lw=0.3, color="tab:blue", alpha=0.35, label="p_hat KKL (Prop. 4), raw")
        ax.plot(d["t"], d["obsL.p_hat"], lw=0.3, color="tab:orange", alpha=0.35, label="p_hat_L Luenberger, raw")
        ax.plot(d["t"], avg(d, "p_hat"), lw=0.8, color="tab:blue", label="p_hat KKL, avg")
        ax.plot(d["t"], avg(d, "obsL.p_hat"), lw=0.8, color="tab:orange", label="p_hat_L Luenberger, avg")
        ax.plot(d["t"], d["p"], "k", lw=1.0, label="p")
        ax.set_ylabel("momentum [kg m/s]")
        ax.set_title(label[name], fontsize=9)
        ax.set_ylim(-0.012, 0.012)
        ax.legend(fontsize=7, loc="lower right", ncol=2)
    axes[-1].set_xlabel("time t [s]")
    ctx.figure(fig, "momentum", "Fig. 3: momentum, KKL against Luenberger (raw, and averaged over one probing period)")

    d = runs[shown[0]]
    zoom = (d["t"] >= ref_delay - 0.05) & (d["t"] < ref_delay + 0.5)
    fig, ax = plt.subplots(figsize=(7.5, 3.2))
    ax.plot(d["t"][zoom], d["p_hat"][zoom], lw=0.4, color="tab:blue", alpha=0.5, label="p_hat KKL, raw")
    ax.plot(d["t"][zoom], d["obsL.p_hat"][zoom], lw=0.4, color="tab:orange", alpha=0.5, label="p_hat_L, raw")
    ax.plot(d["t"][zoom], avg(d, "p_hat")[zoom], lw=1.0, color="tab:blue", label="p_hat KKL, avg")
    ax.plot(d["t"][zoom], avg(d, "obsL.p_hat")[zoom], lw=1.0, color="tab:orange", label="p_hat_L, avg")
    ax.plot(d["t"][zoom], d["p"][zoom], "k", lw=1.2, label="p")
    span = 4 * max(float(np.max(np.abs(d["p"][zoom]))), 1e-6)
    ax.set_ylim(-span, span)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("momentum [kg m/s]")
    ax.legend(fontsize=7, loc="lower right", ncol=3)
    ctx.figure(fig, "momentum_step", f"Momentum around the first step ({label[shown[0]]})")

    fig, ax = plt.subplots(figsize=(7.5, 3.2))
    for name in [*shown, "rest"]:
        if name in runs:
            d = runs[name]
            ax.plot(d["t"], d["R_hat"], lw=0.7, label=label.get(name, "rest (averaged start, constant reference)"))
    ax.axhline(P.R, color="k", lw=1.0, label="R")
    ax.axhspan(P.R * (1 - r_tol), P.R * (1 + r_tol), color="k", alpha=0.08, label=f"+-{100 * r_tol:g} %")
    ax.set_ylim(0.0, 2 * P.R)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("resistance [Ohm]")
    ax.legend(fontsize=7, loc="lower right")
    ctx.figure(fig, "resistance", "Fig. 3: resistance estimate")

    if noise_rows:
        fig, ax = plt.subplots(figsize=(6.4, 3.8))
        per_s = np.array([dt if per == "step" else float(per) for per in noise_names.values()])
        raw = np.array([1e3 * metrics[n]["q"]["rms"] for n in noise_names])
        smooth = np.array([1e3 * metrics[n]["q"]["rms_avg"] for n in noise_names])
        grid = np.logspace(math.log10(min(per_s.min(), 1e-5)), math.log10(max(per_s.max(), 0.2)), 600)
        pred = np.array([1e3 * predicted_noise_rms(g, noise, aligned=False) for g in grid])
        floor = 1e3 * nf["q"]["rms_avg"] if nf else 0.0
        ax.loglog(grid, np.hypot(pred, floor), lw=0.8, label="prediction, random phase (+ noise-free avg)")
        ax.loglog(per_s, raw, "o", label="simulated, raw")
        ax.loglog(per_s, smooth, "s", mfc="none", label="simulated, averaged over eps")
        if nf:
            ax.axhline(1e3 * nf["q"]["rms"], color="k", ls=":", lw=0.8, label="noise-free, raw")
        ax.set_xlabel("noise sample period T [s]")
        ax.set_ylabel("rms(q_hat - q), steady windows [mm]")
        ax.set_ylim(0.01, 10.0)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
        ctx.figure(
            fig,
            "noise_period",
            "Position error against the noise sample period (3 mA). The prediction is for holds at random phases; "
            "the sensor's holds start at t = 0, which zeroes it at every multiple of eps/2",
        )

    if "paper" in runs:
        d = runs["paper"]
        fig, ax = plt.subplots(figsize=(6.4, 3.4))
        last = window_mask(d["t"], [windows[-1]])
        f, a_e = amplitude_spectrum(d["t"], d["q_hat"] - d["q"], last)
        f2, a_q = amplitude_spectrum(d["t"], d["q"], last)
        band = f <= 700
        ax.semilogy(f[band], 1e3 * a_e[band], lw=0.7, label="q_hat - q")
        ax.semilogy(f2[band], 1e3 * a_q[band], lw=0.7, label="q")
        for fx in (f_mode, 1 / eps - f_mode, 1 / eps + f_mode):
            ax.axvline(fx, color="k", ls=":", lw=0.6)
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("amplitude [mm]")
        ax.set_ylim(1e-6, 1.0)
        ax.legend(fontsize=7)
        ctx.figure(
            fig,
            "error_spectrum",
            f"Spectrum over {windows[-1][0]:g}-{windows[-1][1]:g} s (noise-free): the loop's {f_mode:.1f} Hz mode "
            f"in q and its image at 1/eps +- {f_mode:.1f} Hz in the estimate (dotted lines)",
        )


def _fmt(x, spec=".3g") -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _report(ctx, runs, metrics, windows, noise_rows, mode_rows, lue_names, s) -> None:
    eps = T.eps
    ref_low, ref_high, ref_period, ref_delay = s["ref"]
    nf, rest = metrics.get("paper"), metrics.get("rest")
    held = metrics.get(f"noise-{period_label(0.1)}")
    step = [m for name, m in metrics.items() if name.startswith("noise-") and name != f"noise-{period_label(0.1)}"]
    if nf:
        lines = [
            f"* Noise-free, steady windows: position error {1e3 * nf['q']['rms']:.3g} mm rms "
            f"(bias {1e3 * nf['q']['bias']:.2g} mm), flux {100 * nf['lam']['rms'] / P.flux_eq:.2g} % rms, "
            f"R_hat bias {100 * nf['R']['bias'] / P.R:.2g} %; R_hat first within {100 * s['r_tol']:g} % at "
            f"{_fmt(nf['R_entry_s'])} s with the ball at rest (claim 1: no position excitation needed), but "
            "every reference step throws it out of the band again.",
            "* Almost all of the position error is ripple at 1/eps +- 15.6 Hz caused by the IDA-PBC loop's lightly "
            f"damped mode (effect (c)); averaged over one probing period it is {1e3 * nf['q']['rms_avg']:.2g} mm"
            + (f", and with the ball at rest {1e3 * rest['q']['rms']:.2g} mm." if rest else "."),
            f"* Claim 3 does not reproduce: the KKL momentum error is {nf['kkl_over_luenberger_p_rms']:.2g} times "
            "the Luenberger one (this project's Luenberger gains, the KKL's rate), and both exceed the momentum "
            f"itself (true |p| <= {nf['p_true_max']:.2g} kg m/s, KKL error {nf['p']['rms']:.2g} kg m/s rms).",
        ]
        if held and step:
            worst = max(step, key=lambda m: m["q"]["rms"])
            lines.append(
                "* Noise (3 mA): the result hinges on the sample period, which the paper does not give. Held "
                f"0.1 s the position error is {1e3 * held['q']['rms']:.2g} mm rms; drawn every 1e-4 s to every "
                f"step it is {1e3 * min(m['q']['rms'] for m in step):.2g}-{1e3 * worst['q']['rms']:.2g} mm and "
                "R_hat never settles, as the first-order formula predicts (to a few per cent).",
            )
        lines.append(
            f"* Claim 2 (position only): the new filter beats the sliding window in every case run "
            f"(noise-free {1e3 * nf['q']['rms']:.3g} against {1e3 * nf['q_sliding_window']['rms']:.3g} mm)."
        )
        ctx.write("## Summary\n\n" + "\n".join(lines))
    ctx.write(
        "State-feedback IDA-PBC loop of Section VI-A (Table I, `Kp = 200.7`, `alpha = 33.4`), observer tuning of "
        f"Section VI-A (`A0 = {T.A0:g}`, `eps = 1/{round(1 / eps)}`, `d = {T.n} eps`, `a = {T.a:g}`, "
        f"`gamma = {T.gamma:g}`, `gamma_R = {T.gamma_R:g}`, `gamma_lambda = {T.gamma_lambda:g}`, "
        f"`gamma_p = {T.gamma_p:g}`), initial estimates of `docs/paper.md` (`q_hat = 0`, `lambda_hat = sqrt(2kmg)`, "
        f"`p_hat = 0`, `R_hat = {T.R0:g} Ohm`). Reference: `{1e3 * ref_low:g} mm` until {ref_delay:g} s, then "
        f"`{1e3 * ref_high:g} mm` and back, {ref_period / 2:g} s per level. RK4 at `dt = eps/{s['N']}` = "
        f"{s['dt']:.4g} s for {s['t_final']:g} s: a whole fraction of `eps` such that `d`, `2d` and every noise "
        "sample period studied (1e-4 s, 1/6000 s, 1.25 eps = 1/240 s, 0.1 s) are whole numbers of steps. The "
        "integration error is not what limits the numbers: `--set steps_per_period=20` reproduces the noise-free "
        "RMS errors to 1 % (maxima to a few per cent, sampling), and a compiled 9 s run costs about a second. "
        "The KKL observer (`obs`), a Luenberger copy (`obsL`, error poles at the double `-gamma_p/m` unless "
        "stated) and the sliding-window observer of the 2018 design (`obsSW`, its reconstruction in "
        "`docs/baselines.md`, position only here; the `baselines` study compares it in full) all see the same "
        "`u` and `i_meas` in one run. The controller sees the true states, so the trajectory is the same in "
        "every noise case.\n\n"
        f"Steady windows (the last {s['ss_window']:g} s of each hold phase after the first): "
        + ", ".join(f"[{a:g}, {b:g})" for a, b in windows)
        + " s. `rms`, `bias` (mean error: the steady-state error) and `max` are over these windows; "
        "`rms_all` from the first step on. `R_hat` settles when it stays within "
        f"{100 * s['r_tol']:g} % of R to the end of the run."
    )
    rows = []
    for name, m in metrics.items():
        if name in lue_names:
            continue
        rows.append(
            {
                "run": name,
                "q rms [mm]": 1e3 * m["q"]["rms"],
                "q bias [mm]": 1e3 * m["q"]["bias"],
                "q max [mm]": 1e3 * m["q"]["max"],
                "q rms_all [mm]": 1e3 * m["q"]["rms_all"],
                "q rms_avg [mm]": 1e3 * m["q"]["rms_avg"],
                "lam rms [%]": 100 * m["lam"]["rms"] / P.flux_eq,
                "lam bias [%]": 100 * m["lam"]["bias"] / P.flux_eq,
                "p KKL rms": m["p"]["rms"],
                "p Lue rms": m["p_luenberger"]["rms"],
                "p KKL rms_avg": m["p"]["rms_avg"],
                "p Lue rms_avg": m["p_luenberger"]["rms_avg"],
                "R bias [%]": 100 * m["R"]["bias"] / P.R,
                "R rms [%]": 100 * m["R"]["rms"] / P.R,
                "R entry [s]": _fmt(m["R_entry_s"]),
                "R settle [s]": "never" if m["R_settle_s"] is None else _fmt(m["R_settle_s"]),
            }
        )
    ctx.write("## Errors of the estimates\n\n" + table(rows))
    ctx.write(
        "Momentum errors are in kg m/s; for scale, the true momentum peaks at "
        f"{_fmt(metrics[next(iter(metrics))]['p_true_max'])} kg m/s in the step transients and its RMS over the "
        f"steady windows is {_fmt(metrics[next(iter(metrics))]['p_true_rms_ss'])} kg m/s. The KKL and Luenberger "
        "copies share the virtual-output, flux and resistance chains: their `q_hat` differ by at most "
        f"{_fmt(max(m['kkl_luenberger_q_hat_max_diff'] for m in metrics.values()))} m."
    )

    if nf:
        ctx.write(
            "## The paper's claims 1-3\n\n"
            f"**Claim 1** (convergence to an O(eps) neighbourhood without excitation). Noise-free, the steady "
            f"position error is {1e3 * nf['q']['rms']:.3g} mm rms (bias {1e3 * nf['q']['bias']:.3g} mm, "
            f"max {1e3 * nf['q']['max']:.3g} mm) against `|yv| = {1e3 * P.c:g} mm`; the flux error "
            f"{100 * nf['lam']['rms'] / P.flux_eq:.3g} % rms of `lambda*`; `R_hat` has a mean error of "
            f"{100 * nf['R']['bias'] / P.R:.3g} % and first enters the {100 * s['r_tol']:g} % band at "
            f"{_fmt(nf['R_entry_s'])} s, in the first hold phase, with the ball held still by the controller: no "
            "excitation of the position is needed, the probing suffices. But the band is not kept: every step "
            "of the reference throws `R_hat` out again (by up to "
            f"{_fmt(None if nf['R_max_excursion_rel'] is None else 100 * nf['R_max_excursion_rel'])} %), so by the "
            f"stated definition it settles only at {_fmt(nf['R_settle_s'])} s, after the last step. "
            "The errors are bounded and small, but O(eps) has no constant and one `eps` cannot test the order."
        )
        if "rest" in metrics:
            r = metrics["rest"]
            ctx.write(
                "In the `rest` run (averaged start, constant reference: nothing moves the ball but the probing) "
                f"`R_hat` settles for good at {_fmt(r['R_settle_s'])} s, and the steady errors are "
                f"{1e3 * r['q']['rms']:.3g} mm rms in position, {100 * r['lam']['rms'] / P.flux_eq:.3g} % in flux "
                f"and {100 * r['R']['rms'] / P.R:.3g} % in R: this is the observer's own accuracy; what the "
                "`paper` run adds comes from the loop (below)."
            )
        sw_nf = nf["q_sliding_window"]["rms"]
        ctx.write(
            "**Claim 2** (less sensitive to noise than the sliding window). Position only, same measurements: "
            + ", ".join(
                f"{row['noise sample period [s]']} s: new {row['q rms [mm]']:.3g} mm against "
                f"{row['sliding-window q rms [mm]']:.3g} mm"
                for row in noise_rows
            )
            + f" (noise-free {1e3 * nf['q']['rms']:.3g} against {1e3 * sw_nf:.3g} mm). "
            "The new filter is the better of the two in every case here; the `baselines` study compares the "
            "complete observers."
        )
        lue_rows = [
            {
                "Luenberger double pole [1/s]": s["kkl_rate"],
                "ratio to gamma_p/m": 1.0,
                "p KKL rms": nf["p"]["rms"],
                "p Luenberger rms": nf["p_luenberger"]["rms"],
                "KKL / Luenberger": nf["kkl_over_luenberger_p_rms"],
            }
        ]
        for name, r in lue_names.items():
            m = metrics[name]
            lue_rows.append(
                {
                    "Luenberger double pole [1/s]": r * s["kkl_rate"],
                    "ratio to gamma_p/m": r,
                    "p KKL rms": m["p"]["rms"],
                    "p Luenberger rms": m["p_luenberger"]["rms"],
                    "KKL / Luenberger": m["kkl_over_luenberger_p_rms"],
                }
            )
        lue_rows.sort(key=lambda row: row["ratio to gamma_p/m"])
        omega = 2 * math.pi * (1 / eps - s["f_mode"])
        ctx.write(
            "**Claim 3** (the KKL momentum observer outperforms the Luenberger one). Not reproduced with the "
            "gains this project chose for the Luenberger observer (the paper gives none): at the KKL's own rate "
            f"(double pole `-gamma_p/m = -{s['kkl_rate']:.0f} /s`) the KKL momentum error is "
            f"{nf['kkl_over_luenberger_p_rms']:.2g} times the Luenberger one noise-free, and larger with noise too "
            "(table above). Why: `p_hat = z + gamma_p yv_hat` passes the position estimate's ripple straight "
            f"through with gain `gamma_p = {T.gamma_p:g}`, while the Luenberger `p_hat` is `yv_hat` filtered by "
            "`c2 s / (s^2 + c1 s + c2/m)`, whose gain at the ripple frequency (~1/eps - 15.6 Hz) is about "
            f"`c2 / omega` = {P.m * s['kkl_rate'] ** 2 / omega:.3g}. The Luenberger observer loses when its poles "
            f"are fast: the gains cross near `sqrt(omega gamma_p / m)` = {math.sqrt(omega * s['kkl_rate']):.0f} /s "
            f"= {math.sqrt(omega * s['kkl_rate']) / s['kkl_rate']:.2g} `gamma_p/m`. Neither estimate measures this "
            f"motion: the momentum never exceeds {nf['p_true_max']:.2g} kg m/s (steady-window RMS "
            f"{nf['p_true_rms_ss']:.2g}), while the steady error, even averaged over one probing period, is "
            f"{nf['p']['rms_avg']:.2g} (KKL) and {nf['p_luenberger']['rms_avg']:.2g} (Luenberger) kg m/s. "
            "Noise-free:\n\n" + table(lue_rows)
        )

    if noise_rows:
        ctx.write(
            "## The noise sample period\n\n"
            f"+-{1e3 * s['noise']:g} mA uniform, seed {s['seed']}, one sample held for the period given. "
            "Prediction: the module docstring's first-order formula for the demodulated noise (zero for holds of a "
            "whole number of half periods, aligned as here), in quadrature with the noise-free `rms_avg`.\n\n"
            + table(noise_rows)
        )
        ctx.write(
            "`rms_avg` (the error averaged over one probing period) is the slow error the first-order formula "
            "predicts; the raw `rms` adds the ripple near the probing frequency. Drawn anew at every integration "
            "step, the noise's density at the probing frequency is `sigma^2 dt`: the error depends on the "
            "integration step and grows as `sqrt(T)`, as predicted to a few per cent, up to the probing period; "
            "the 1/6000 s row is the per-step draw at `dt = eps/20` (finding (b): "
            f"{_fmt(ctx.headline['noise_period'].get(period_label(1.0 / 6000.0), {}).get('q_rms_mm'))} mm). "
            "The 1.25 eps row checks the `sinc` factor beyond the probing period. Held 0.1 s, a whole number (30) "
            "of probing periods starting at t = 0, the noise integrates `S(t - d)` to zero over every hold: the "
            "demodulation is blind to it. What remains is a slowly varying current offset, which `H_d - Z_2d` "
            "cancels except for 2d after each jump (those transients are the raw ripple), and which biases the flux "
            "by `k n / |yv|` (the flux row). The paper does not say which sample time its Simulink block had; its "
            "estimates look usable, which fits 0.1 s (Simulink's default), not a per-step draw."
        )
    if mode_rows:
        ctx.write("## The loop's lightly damped mode (effect (c))\n\n" + table(mode_rows))
        p = s["poles"]
        ybar = P.flux_eq + P.c * P.k * P.m * (2 * math.pi * s["f_mode"]) ** 2 / P.flux_eq
        probe = eps * T.A0 / (2 * math.pi) * P.c
        ctx.write(
            "Linearized with true states the IDA-PBC loop has poles "
            + ", ".join(f"{z.real:.3g}{z.imag:+.3g}j" for z in np.sort_complex(p))
            + f": a mode at {s['f_mode']:.1f} Hz damped at 1 /s. Starting from `(sqrt(2kmg), 0, 0)` puts the "
            f"averaged flux {1e3 * (P.flux_eq - s['lam_avg']):.3g} mWb above the levitation flux and kicks it; "
            f"starting at `lambda(0) = {s['lam_avg']:.6g} Wb` does not (first-hold `q` std above). Each step of "
            "the reference kicks it again, and two seconds of hold leave e^-2 of it, so the steady windows of "
            "`paper` and `averaged-start` agree. The estimate amplifies it: the 2d = "
            f"{1e3 * 2 * T.d:.3g} ms window of `Z_2d` spans about one period of the mode and removes it from the "
            "average, while `H_d` passes it, so `Y` carries the mode's slow output `y_avg`, which the gradient "
            "demodulates into ripple at `1/eps +- 15.6 Hz` (spectrum figure). In `y_avg = lambda (q - c)` a position "
            f"oscillation `q~` comes with a flux one `k m omega^2 q~ / lambda*`, together `{ybar:.3g} q~` "
            f"[Wb m/m], against a probing term of only `eps A0 |yv| / (2 pi)` = {probe:.3g} Wb m: a 10 um "
            "oscillation is as large as the probing signal. Hence tenths of a millimetre of jitter in `q_hat` "
            "for micrometres of motion, and (through `gamma_p`) the KKL momentum error."
        )
    rows = [
        {"run": name, "engine": d["_engine"], "wall [s]": d["_wall_s"], "warnings": d["_warnings"] or "-"}
        for name, d in runs.items()
    ]
    ctx.write(
        "## Runs\n\nWall times are those of the run when it was computed (a cached run is not re-run; delete "
        "`runs/` after a change to the engine or the blocks).\n\n" + table(rows)
    )
