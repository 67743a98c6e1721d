"""Study ``paper-sensorless``: Fig. 4 of the paper, the certainty-equivalence IDA-PBC on the observer.

The sensorless loop of Section VI-B: the IDA-PBC law (eq. 36) fed the
observer's ``(lambda_hat, q_hat, p_hat, R_hat)`` and the measured current,
with the published gains (``Kp = 200.7``, ``alpha = 33.4``) and observer
tuning, from the paper's initial state ``(sqrt(2kmg), 0, 0)``, noise-free and
with the +-3 mA current noise. The run stops when the ball reaches the magnet
(the plant's guard, ``q >= c``); a ball that falls is *lost* when ``q`` drops
below ``lost_below`` (the model has no floor). The partial run is kept and
plotted.

Then controlled variations, each stated as such and none of them the paper's
result: exact initial estimates, the averaged-equilibrium start, the
Luenberger momentum observer, a slower reference, scaled gains, and engaging
the certainty-equivalence law only after the observer has converged under
state feedback (``engage_at``), over a grid of gains. The state-feedback loop
with the same settings is the comparison.

The averaged linear model
-------------------------
To see why, the loop is linearized about the levitation equilibrium
(``yv* = -c``, ``lambda*``, ``p = 0``), with ``R_hat = R`` and the probing
averaged out. The virtual-output estimator follows ``yv`` delayed by ``d``
(Lemma 1) through the gradient's first-order lag of rate
``a_v = gamma <S^2>``: ``yv_hat' = a_v (yv(t - d) - yv_hat)`` (the delay by a
Pade approximant). The flux observer's error ``e = lambda_hat - lambda``
obeys ``e' = -gamma_lambda |yv*| e + gamma_lambda lambda* (yv_hat - yv)``; the
KKL state ``z' = -(gamma_p/m) z + (lambda*/k)(lambda~ + e) - (gamma_p^2/m) yv_hat~``
and ``p_hat = z + gamma_p yv_hat``; the controller cancels the resistive drop
and closes ``lambda~' = -Kp ((lambda~ + e)/alpha + yv_hat~) - (alpha/m + Kp) p_hat``
on ``q~' = p~/m``, ``p~' = (lambda*/k) lambda~``. With exact estimates this is
the state-feedback loop (poles -4, -1 +- 97.9j). What it leaves out: the
ripple of the estimates at the probing frequency, which the controller's
``(alpha/m + Kp) gamma_p`` feeds back into the probing band.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from blocks import WZOH, Constant, CurrentSensor, ProbingSignal, Sum
from blocks.maglev import IDAPBC, SIMULATION_PARAMS, LevitatedBall
from systems.maglev.loops import IDA_PBC_GAINS, ClosedLoop, paper_loop, pulse_reference, switched
from systems.maglev.observer import SIMULATION_TUNING, AdaptiveObserver, ObserverTuning

from .common import StudyContext, loop_case, matplotlib_pyplot, run_loops, runs_table, table
from .metrics import error_stats, loss, moving_average, rms, steady_windows, window_mask
from .paper import (
    LOOP_SETTINGS,
    NOISE_PERIOD,
    PAPER_X0,
    averaged_start_flux,
    build_observer_loop,
    check_loop_settings,
    period_label,
    period_seconds,
    state_feedback_poles,
)
from .paper import noise_period as noise_period_rule
from .settings import Setting, SettingError, Settings, each, positive
from .sweep import Builder

P = SIMULATION_PARAMS
T = SIMULATION_TUNING


def check_settings(s: dict) -> None:
    """The step and the noise periods (:func:`check_loop_settings`), and a switch inside the runs."""
    check_loop_settings(s)
    if not s["engage_at"] < s["t_final"]:
        raise SettingError(
            f"setting 'engage_at' = {s['engage_at']:g} s: the engaged runs switch to certainty equivalence then; it "
            f"must be before t_final = {s['t_final']:g} s"
        )


SETTINGS = Settings(
    *LOOP_SETTINGS,
    Setting(
        "noise_periods",
        ["step", 0.1],
        "the noisy runs: seconds each noise sample is held, or 'step' (whole numbers of steps)",
        type=list[NOISE_PERIOD],
        check=each(noise_period_rule),
    ),
    Setting("lost_below", -P.c, "a ball below this position is lost [m]"),
    Setting("before", 0.01, "the estimation errors are reported this long before a loss [s]", check=positive),
    Setting(
        "engage_at", 0.9, "the engaged runs: state feedback until then, certainty equivalence after [s]", check=positive
    ),
    Setting(
        "ripple_window", 0.02, "the controller's ripple is measured over this long after engaging [s]", check=positive
    ),
    Setting("gain_scales", [0.5, 0.1, 0.01], "runs with Kp and alpha both scaled by these [-]", check=each(positive)),
    Setting("grid_Kp", [0.2007, 2.007, 20.07, 200.7, 2007.0], "the engaged runs' grid of Kp", check=each(positive)),
    Setting("grid_alpha", [0.0334, 0.334, 3.34, 33.4, 334.0], "the engaged runs' grid of alpha", check=each(positive)),
    Setting("slow_reference_period", 8.0, "the reference period of the slow-reference run [s]", check=positive),
    Setting("linear_analysis", True, "the averaged linear model and the runs it designs"),
    Setting("pade_order", 8, "the Pade order of the delays in the linear model", check=positive),
    check=check_settings,
)

RECORD = ["q", "lam", "p", "q_ref", "u_C", "q_hat", "lam_hat", "p_hat", "R_hat"]
_SIGNALS = ("lam", "q", "p", "i", "R")


def engaged_loop(
    t_engage: float,
    *,
    tuning: ObserverTuning = T,
    gains=None,
    x0=None,
    noise: float = 0.0,
    noise_period: float | None = None,
    seed: int = 0,
    reference=None,
    average_estimates: bool = False,
) -> ClosedLoop:
    """The IDA-PBC loop fed the true states until ``t_engage``, the observer's estimates after.

    The wiring of :func:`systems.maglev.loops.paper_loop` (plant ``ball``, probing
    ``probe``, ``sensor``, observer ``obs``, reference ``ref``, controller
    ``ctrl``, ``u = u_C + s``) with a switch ``sw_<signal>``
    (:func:`systems.maglev.loops.switched`) in front of each of the controller's
    ``(lam, q, p, i, R)`` inputs; the same exposed outputs.
    Before ``t_engage`` it is the state-feedback loop, after it the sensorless
    one of eq. 36 with the observer already running.

    Parameters
    ----------
    t_engage : float
        When the controller switches to the estimates [s].
    tuning : ObserverTuning
    gains : mapping, optional
        ``Kp``, ``alpha``; the paper's by default.
    x0, noise, noise_period, seed, reference
        As in :func:`systems.maglev.loops.paper_loop`.
    average_estimates : bool
        Feed the controller ``lambda_hat``, ``q_hat``, ``p_hat`` averaged over
        one probing period (``WZOH(eps)`` blocks ``avg_lam``, ``avg_q``,
        ``avg_p``): it removes their ripple at the probing frequency, for an
        ``eps / 2`` lag.

    Returns
    -------
    ClosedLoop
    """
    g = dict(IDA_PBC_GAINS)
    g.update(gains or {})
    loop = ClosedLoop(P, tuning, "engaged")
    loop.add("ctrl", IDAPBC(P, g["Kp"], g["alpha"]))
    loop.add("ball", LevitatedBall(P, x0))
    loop.add("probe", ProbingSignal(tuning.A0, tuning.eps))
    loop.add("sensor", CurrentSensor(noise, seed, 0.0, noise_period))
    loop.add("obs", AdaptiveObserver(P, tuning))
    loop.add("ref", pulse_reference() if reference is None else reference)
    loop.add("R", Constant(P.R))
    loop.add("u", Sum("++"))
    loop.connect("ball.i", "sensor.i")
    loop.connect("sensor.i_meas", "obs.i")
    loop.connect("probe.s", "u.u2")
    loop.connect("u.y", "ball.u", "obs.u")
    loop.connect("ctrl.u", "u.u1")
    loop.connect("ref.y", "ctrl.q_ref")
    true = ("ball.lam", "ball.q", "ball.p", "ball.i", "R.y")
    for n, before, src in zip(_SIGNALS, true, ("obs.lam_hat", "obs.q_hat", "obs.p_hat", "sensor.i_meas", "obs.R_hat")):
        if average_estimates and n in ("lam", "q", "p"):
            loop.add(f"avg_{n}", WZOH(tuning.eps))
            loop.connect(src, f"avg_{n}.u")
            src = f"avg_{n}.y"
        loop.connect(switched(loop, n, before, src, t_engage), f"ctrl.{n}")
    for n in ("q", "lam", "p", "i"):
        loop.expose_output(n, f"ball.{n}")
    loop.expose_output("R", "R.y")
    loop.expose_output("i_meas", "sensor.i_meas")
    loop.expose_output("u", "u.y")
    loop.expose_output("u_C", "ctrl.u")
    loop.expose_output("q_ref", "ref.y")
    for n in ("q_hat", "yv_hat", "lam_hat", "p_hat", "R_hat"):
        loop.expose_output(n, f"obs.{n}")
    return loop


# -- the averaged linear model --------------------------------------------------------


def averaged_ce_matrix(
    Kp: float, alpha: float, tuning: ObserverTuning = T, params=P, pade_order: int = 8, delay: float | None = None
) -> np.ndarray:
    """The state matrix of the averaged, linearized certainty-equivalence loop (module docstring).

    States ``(lambda~, q~, p~, yv_hat~, e, z~, delay states)``; ``delay`` is
    ``tuning.d`` unless given (0: no delay).

    Examples
    --------
    >>> A = averaged_ce_matrix(200.7, 33.4)
    >>> bool(np.max(np.linalg.eigvals(A).real) > 0)  # the published gains: unstable
    True
    """
    import control

    m, k, lam = params.m, params.k, params.flux_eq
    yv = -params.c
    gl, gp = tuning.gamma_lambda, tuning.gamma_p
    av = tuning.gamma * tuning.mean_S2
    d = tuning.d if delay is None else float(delay)
    if d > 0:
        num, den = control.pade(d, pade_order)
        D = control.ss(control.tf(num, den))  # q -> q(t - d)
        Da, Db, Dc, Dd = D.A, np.asarray(D.B)[:, 0], np.asarray(D.C)[0], float(np.asarray(D.D)[0, 0])
    else:
        Da, Db, Dc, Dd = np.zeros((0, 0)), np.zeros(0), np.zeros(0), 1.0
    nd = Da.shape[0]
    L, Q, Pm, YH, E, Z = range(6)
    ds = slice(6, 6 + nd)
    A = np.zeros((6 + nd, 6 + nd))
    # lambda~' = u_C~ = -Kp ((lambda~ + e)/alpha + yv_hat~) - (alpha/m + Kp)(z~ + gamma_p yv_hat~)
    A[L, L] = A[L, E] = -Kp / alpha
    A[L, YH] = -Kp - (alpha / m + Kp) * gp
    A[L, Z] = -(alpha / m + Kp)
    A[Q, Pm] = 1.0 / m
    A[Pm, L] = lam / k
    A[ds, ds] = Da
    A[ds, Q] = Db
    # yv_hat~' = a_v (q~(t - d) - yv_hat~)
    A[YH, ds] = av * Dc
    A[YH, Q] = av * Dd
    A[YH, YH] = -av
    A[E, E] = -gl * abs(yv)
    A[E, YH] = gl * lam
    A[E, Q] = -gl * lam
    A[Z, Z] = -gp / m
    A[Z, L] = A[Z, E] = lam / k
    A[Z, YH] = -(gp**2) / m
    return A


def max_growth(Kp: float, alpha: float, tuning: ObserverTuning = T, pade_order: int = 8) -> tuple[float, complex]:
    """Largest real part of the averaged CE loop's eigenvalues [1/s], and that eigenvalue."""
    ev = np.linalg.eigvals(averaged_ce_matrix(Kp, alpha, tuning, pade_order=pade_order))
    j = int(np.argmax(ev.real))
    return float(ev[j].real), complex(ev[j])


def best_gains(tuning: ObserverTuning, Kps, alphas, pade_order: int = 8) -> tuple[float, float, float]:
    """``(growth, Kp, alpha)`` minimizing the averaged CE loop's largest real part over the grid."""
    best = (math.inf, math.nan, math.nan)
    for Kp in Kps:
        for al in alphas:
            g, _ = max_growth(float(Kp), float(al), tuning, pade_order)
            if g < best[0]:
                best = (g, float(Kp), float(al))
    return best


# -- metrics --------------------------------------------------------------------------
def sensorless_metrics(data: dict, lost_below: float, before: float, windows, t_from: float) -> dict:
    """Loss time and mode; estimate errors ``before`` s before it; regulation errors if the ball was kept."""
    t = data["t"]
    t_loss, how = loss(data, lost_below)
    out = {"t_loss": t_loss, "how": how, "t_end": float(t[-1])}
    if t_loss is not None:
        j = max(0, int(np.searchsorted(t, t_loss - before)) - 1)
        out["t_before"] = float(t[j])
        out["q_at"] = float(data["q"][j])
        for name, true in (("q", data["q"]), ("lam", data["lam"]), ("p", data["p"])):
            out[f"{name}_err_before"] = float(data[f"{name}_hat"][j] - true[j])
        out["R_hat_before"] = float(data["R_hat"][j])
        span = (t >= t_from) & (t <= t[j])
        out["q_err_rms_until"] = error_stats(data["q_hat"] - data["q"], span)["rms"] if span.any() else math.nan
    else:
        ss = window_mask(t, windows)
        out["track_rms"] = error_stats(data["q"] - data["q_ref"], ss)["rms"]
        out["track_max_first_second"] = float(np.max(np.abs((data["q"] - data["q_ref"])[t < 1.0])))
        out["q_err_rms"] = error_stats(data["q_hat"] - data["q"], ss)["rms"]
    return out


def ripple_rms(data: dict, t0: float, width: float) -> float | None:
    """RMS of ``u_C`` minus its average over one probing period, over ``[t0, t0 + width)``; None with <= 2 samples.

    The controller's ripple near the probing frequency, against the probing itself (rms ``A0 / sqrt 2``).
    """
    t = data["t"]
    win = (t >= t0) & (t < t0 + width)
    if np.count_nonzero(win) <= 2:
        return None
    return rms(data["u_C"] - moving_average(t, data["u_C"], T.eps), win)


def _fmt(x, spec=".3g") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _after(t_loss, t0) -> float | None:
    """The time from ``t0`` to a loss, None when the ball was kept."""
    return None if t_loss is None else t_loss - t0


# -- the study --------------------------------------------------------------------------
def study_settings(ctx: StudyContext) -> dict:
    """The settings and what follows from them: ``dt``, the steady windows, the averaged start."""
    s = dict(ctx.settings)
    s["dt"] = T.eps / s["steps_per_period"]  # checked by check_settings
    s["windows"] = steady_windows(s["t_final"], s["ref_delay"], s["ref_period"], s["ss_window"])
    s["lam_avg"] = averaged_start_flux()
    s["t_from"] = T.t_start
    return s


def linear_analysis(s: dict) -> dict | None:
    """The averaged linear model (module docstring): the published gains, the best over a grid, what destabilizes."""
    if not s["linear_analysis"]:
        return None
    pade, Kp0, alpha0 = s["pade_order"], IDA_PBC_GAINS["Kp"], IDA_PBC_GAINS["alpha"]
    out = {}
    out["g0"], out["ev0"] = max_growth(Kp0, alpha0, T, pade)
    lin_Kp, lin_alpha = np.logspace(-2, 4, 31), np.logspace(-4, 3, 31)
    out["rows"] = []
    for label, tn in (
        ("paper", T),
        ("gamma_lambda / 10", T.with_(gamma_lambda=T.gamma_lambda / 10)),
        ("n = 3 (d = 3 eps)", T.with_(n=3)),
        ("n = 1 (d = eps)", T.with_(n=1)),
    ):
        gp, evp = max_growth(Kp0, alpha0, tn, pade)
        gb, Kb, ab = best_gains(tn, lin_Kp, lin_alpha, pade)
        out["rows"].append(
            {
                "observer": label,
                "published gains: max Re [1/s]": gp,
                "at [rad/s]": abs(evp.imag),
                "best over grid: max Re [1/s]": gb,
                "best Kp": Kb,
                "best alpha": ab,
            }
        )
    # which part of the observer destabilizes the published loop: one change at a time
    fast_grad = T.with_(gamma=T.gamma * 1e4)
    out["ablation"] = []
    for label, tn, dl in (
        ("the paper's observer", T, None),
        ("yv_hat exact (gamma x1e4, no delay)", fast_grad, 0.0),
        ("yv_hat delayed by d only (gamma x1e4)", fast_grad, None),
        ("yv_hat lagged by the gradient only (no delay)", T, 0.0),
        ("lambda_hat = y / yv_hat (gamma_lambda x1e3)", T.with_(gamma_lambda=T.gamma_lambda * 1e3), None),
        ("lambda_hat open-loop (gamma_lambda / 100)", T.with_(gamma_lambda=T.gamma_lambda / 100), None),
    ):
        ev = np.linalg.eigvals(averaged_ce_matrix(Kp0, alpha0, tn, delay=dl))
        z = ev[int(np.argmax(ev.real))]
        out["ablation"].append({"model": label, "max Re [1/s]": float(z.real), "at [rad/s]": float(abs(z.imag))})
    out["best_at_small_Kp"] = {
        f"{k:g}": best_gains(T, [k], np.logspace(-4, 3, 71), pade)[0] for k in (1e-2, 1e-3, 1e-4)
    }
    # the model's state-feedback limit: exact, instantaneous estimates
    fast = T.with_(gamma=T.gamma * 1e4, gamma_lambda=T.gamma_lambda * 1e3)
    sf_lim = np.linalg.eigvals(averaged_ce_matrix(Kp0, alpha0, fast, delay=0.0))
    out["fast_observer_slowest"] = sorted(
        ([z.real, z.imag] for z in sf_lim if abs(z) < 500 and z.imag >= 0), key=lambda v: -v[0]
    )[:3]
    # the most stable design the linear model finds with the shortest delay studied, to simulate
    best = min(out["rows"][2:], key=lambda r: r["best over grid: max Re [1/s]"])
    out["design"] = {
        "n": 3 if best["observer"].startswith("n = 3") else 1,
        "gains": {"Kp": best["best Kp"], "alpha": best["best alpha"]},
    }
    return out


def grid_name(Kp: float, alpha: float) -> str:
    """The name of the engaged run of the gain grid at ``(Kp, alpha)``."""
    return f"grid Kp={Kp:g} alpha={alpha:g}"


def _reference(s: dict) -> dict:
    """The arguments of the runs' ``pulse_reference``."""
    return {"low": s["ref_low"], "high": s["ref_high"], "period": s["ref_period"], "delay": s["ref_delay"]}


def _case(s: dict, name: str, what: str, loop: str, *, gains=None, **changes) -> dict:
    """One case: the paper's settings for ``loop`` with ``changes``; ``gains`` update the published ones."""
    case = {"name": name, "what": what, "loop": loop, "tuning": {}, "x0": list(PAPER_X0), "reference": _reference(s)}
    case.update(noise=0.0, noise_period=None)
    if loop == "engaged":
        case.update(t_engage=s["engage_at"], average=False)
    case.update(changes)
    case["gains"] = dict(IDA_PBC_GAINS, **(gains or {}))
    return case


def paper_cases(s: dict) -> list[dict]:
    """The paper's runs, noise-free and noisy, and the state-feedback comparison."""
    out = [_case(s, "paper", "the paper: published gains, tuning, initial state; default initial estimates (R_hat = 1)",
                 "sensorless")]  # fmt: skip
    for per in s["noise_periods"]:
        name, what = f"paper-noise-{period_label(per)}", f"the paper with 3 mA noise, sample period {period_label(per)}"
        out.append(_case(s, name, what, "sensorless", noise=s["noise"], noise_period=period_seconds(per, s["dt"])))
    for per in [None, *s["noise_periods"][-1:]]:
        name = "state-feedback" if per is None else f"state-feedback-noise-{period_label(per)}"
        what = "comparison: state feedback (true states), same settings" + (
            "" if per is None else f", 3 mA noise held {period_label(per)}"
        )
        noise = {"noise": 0.0 if per is None else s["noise"], "noise_period": period_seconds(per, s["dt"])}
        out.append(_case(s, name, what, "state-feedback", **noise))
    return out


def variation_cases(s: dict) -> list[dict]:
    """The controlled variations of the sensorless loop: initial estimates, start, observer, reference, gains."""
    exact, ref = {"R0": P.R}, _reference(s)
    out = [
        _case(s, "V1 exact R0", "variation: R_hat(0) = R (all initial estimates exact but the averaged flux)",
              "sensorless", tuning=exact),
        _case(s, "V2 exact + averaged start", "variation: plant at its averaged equilibrium, every initial estimate "
              "exact", "sensorless", tuning={**exact, "lam0": s["lam_avg"]}, x0=[s["lam_avg"], 0.0, 0.0]),
        _case(s, "V3 Luenberger", "variation: Luenberger momentum observer", "sensorless",
              tuning={"momentum": "luenberger"}),
        _case(s, "V3b Luenberger + exact R0", "variation: Luenberger momentum observer, R_hat(0) = R", "sensorless",
              tuning={**exact, "momentum": "luenberger"}),
        _case(s, "V4 slow reference", f"variation: reference period {s['slow_reference_period']:g} s", "sensorless",
              reference={**ref, "period": s["slow_reference_period"]}),
    ]  # fmt: skip
    for sc in s["gain_scales"]:
        scaled = {"Kp": IDA_PBC_GAINS["Kp"] * sc, "alpha": IDA_PBC_GAINS["alpha"] * sc}
        out.append(_case(s, f"V5 gains x{sc:g}", f"variation: Kp and alpha both x{sc:g}", "sensorless", gains=scaled))
    return out


def engaged_cases(s: dict, lin: dict | None) -> list[dict]:
    """Certainty equivalence engaged after state feedback: V6, the gain grid, the linear model's design, averaged."""
    engage_at = s["engage_at"]
    what = f"variation: state feedback until {engage_at:g} s (observer converged), then certainty equivalence"
    out = [_case(s, "V6 engaged", what, "engaged")]
    for Kp in s["grid_Kp"]:
        for al in s["grid_alpha"]:
            out.append(_case(s, grid_name(Kp, al), "grid", "engaged", gains={"Kp": float(Kp), "alpha": float(al)}))
    if lin:
        n, g = lin["design"]["n"], lin["design"]["gains"]
        what = (
            f"variation: n = {n}, Kp = {g['Kp']:.4g}, alpha = {g['alpha']:.4g} (the averaged "
            f"model's most stable gains), engaged at {engage_at:g} s"
        )
        out.append(_case(s, "V7 linear-stable design", what, "engaged", tuning={"n": n}, gains=g))
        what = "variation: V7 with the estimates averaged over eps before the controller"
        name = "V8b linear-stable design, averaged estimates"
        out.append(_case(s, name, what, "engaged", tuning={"n": n}, gains=g, average=True))
    what = "variation: V6 with lambda_hat, q_hat, p_hat averaged over eps (WZOH) before the controller"
    out.append(_case(s, "V8 engaged, averaged estimates", what, "engaged", average=True))
    return out


def cases(s: dict, lin: dict | None) -> list[dict]:
    """Every run, in report order: the paper's, the state-feedback comparison, the variations, the engaged runs.

    Each case: ``name``, ``what`` (the report's words), ``loop`` (``"sensorless"``, ``"engaged"`` or
    ``"state-feedback"``) and the loop's arguments; ``tuning`` holds the changes to the paper's tuning,
    ``gains`` the controller's.
    """
    out = paper_cases(s) + variation_cases(s) + engaged_cases(s, lin)
    return list({c["name"]: c for c in out}.values())  # a value given twice runs once


def sensorless_paper_loop(tuning: dict, reference: dict, **loop_args) -> ClosedLoop:
    """``paper_loop("sensorless")`` with the paper's tuning changed by ``tuning`` (a case's builder)."""
    return paper_loop("sensorless", tuning=T.with_(**tuning), reference=pulse_reference(**reference), **loop_args)


def build_engaged_loop(t_engage: float, tuning: dict, reference: dict, **loop_args) -> ClosedLoop:
    """:func:`engaged_loop` with the paper's tuning changed by ``tuning`` (a case's builder)."""
    return engaged_loop(t_engage, tuning=T.with_(**tuning), reference=pulse_reference(**reference), **loop_args)


def loop_case_of(s: dict, case: dict):
    """The :class:`studies.sweep.Case` of one run: its key and the builder of its loop (on the worker)."""
    tuning = T.with_(**case["tuning"])
    common = {"seed": s["seed"], "reference": case["reference"]}
    noise = {"noise": case["noise"], "noise_period": case["noise_period"]}
    if case["loop"] == "state-feedback":  # the observer study's loop: the same compiled diagram
        key = {"loop": "state-feedback + obs(kkl) + obsL(luenberger) + obsSW", "x0": case["x0"], **noise, **common}
        build = Builder.of(build_observer_loop, reference=case["reference"], seed=s["seed"], x0=PAPER_X0, **noise)
    elif case["loop"] == "sensorless":
        key = {"loop": "sensorless", "tuning": _tuning_key(tuning), "gains": case["gains"], "x0": case["x0"]}
        key.update(**noise, **common)
        args = {"gains": case["gains"], "x0": tuple(case["x0"]), "seed": s["seed"], **noise}
        build = Builder.of(sensorless_paper_loop, tuning=case["tuning"], reference=case["reference"], **args)
    else:
        key = {"loop": "engaged", "t_engage": case["t_engage"], "average_estimates": case["average"]}
        key.update(tuning=_tuning_key(tuning), gains=case["gains"], x0=case["x0"], noise=0.0, **common)
        args = {"gains": case["gains"], "average_estimates": case["average"], "reference": case["reference"]}
        build = Builder.of(build_engaged_loop, t_engage=case["t_engage"], tuning=case["tuning"], **args)
    key = {"study": "paper-sensorless", **key}
    return loop_case(key, build, s["t_final"], s["dt"], RECORD, s["record_every"], s["engine"], case["name"])


def _tuning_key(tn: ObserverTuning) -> dict:
    return {f.name: getattr(tn, f.name) for f in dataclasses.fields(tn)}


def case_metrics(s: dict, runs: dict) -> dict:
    """:func:`sensorless_metrics` of every run, and the controller's ripple after engaging (:func:`ripple_rms`)."""
    metrics = {
        name: sensorless_metrics(d, s["lost_below"], s["before"], s["windows"], s["t_from"]) for name, d in runs.items()
    }
    for name in [n for n in runs if n.startswith(("V6", "V7", "V8"))] + ["state-feedback"]:
        ripple = ripple_rms(runs[name], s["engage_at"], s["ripple_window"])
        if ripple is not None:
            metrics[name]["u_C_ripple_rms"] = ripple
    return metrics


def run(ctx: StudyContext) -> None:
    """Run the sensorless study into ``ctx`` (see the module docstring)."""
    s = study_settings(ctx)
    lin = linear_analysis(s)
    todo = cases(s, lin)
    runs = dict(zip((c["name"] for c in todo), run_loops(ctx, [loop_case_of(s, c) for c in todo])))
    metrics = case_metrics(s, runs)
    headline(ctx, s, lin, todo, runs, metrics)
    report(ctx, s, lin, todo, runs, metrics)
    ctx.write("## Figures")
    figures(ctx, s, runs, metrics)


def headline(ctx: StudyContext, s: dict, lin: dict | None, cases_: list, runs: dict, metrics: dict) -> None:
    """The numbers of ``summary.json``."""
    if lin:
        ctx.headline["linear_paper_max_real"] = lin["g0"]
        ctx.headline["linear_paper_eigenvalue"] = [lin["ev0"].real, lin["ev0"].imag]
        ctx.headline["linear"] = lin["rows"]
        ctx.headline["linear_ablation"] = lin["ablation"]
        ctx.headline["linear_best_at_small_Kp"] = lin["best_at_small_Kp"]
        ctx.headline["linear_fast_observer_slowest"] = lin["fast_observer_slowest"]
    what = {c["name"]: c["what"] for c in cases_}
    ctx.headline["dt"] = s["dt"]
    ctx.headline["runs"] = {
        name: {**m, "what": what[name], "engine": runs[name]["_engine"], "wall_s": runs[name]["_wall_s"]}
        for name, m in metrics.items()
        if not name.startswith("grid")
    }
    ctx.headline["grid_time_after_engage_s"] = {
        name: _after(metrics[name]["t_loss"], s["engage_at"]) for name in metrics if name.startswith("grid")
    }
    kept = [name for name, m in metrics.items() if m["t_loss"] is None and not name.startswith("state-feedback")]
    ctx.headline["sensorless_runs_kept"] = kept
    ctx.headline["paper_t_loss_s"] = metrics["paper"]["t_loss"]
    ctx.headline["paper_how"] = metrics["paper"]["how"]


# -- report ---------------------------------------------------------------------------------
def report(ctx, s, lin, cases_, runs, metrics) -> None:
    """``report.md``: the summary, the set-up, the runs, the gain grid, the linear model, the probing band."""
    report_summary(ctx, s, lin, metrics)
    report_setup(ctx, s)
    report_runs(ctx, s, cases_, metrics)
    report_grid(ctx, s, metrics)
    if lin:
        report_linear(ctx, s, lin, metrics)
    if "u_C_ripple_rms" in metrics.get("V6 engaged", {}):
        report_probing_band(ctx, s, metrics)
    ctx.write(
        "What does work is the state-feedback loop (same settings, figure `state_feedback`) and the observer "
        "beside it (`paper-observer`). The paper's Fig. 4 (regulation after a first second of large error) is not "
        "reproduced by any run here."
    )
    grid = [runs[n] for n in runs if n.startswith("grid")]
    ctx.write(
        "## Engines\n\n"
        + runs_table(runs, skip=lambda name: name.startswith("grid"))
        + f"\nGrid runs: {len(grid)}, engines {sorted({d['_engine'] for d in grid})}, "
        f"{sum(d['_wall_s'] for d in grid):.3g} s in all."
    )


def report_summary(ctx, s, lin, metrics) -> None:
    pm, sf, eng = metrics["paper"], metrics.get("state-feedback", {}), metrics.get("V6 engaged", {})
    kept = ctx.headline["sensorless_runs_kept"]
    summary = [
        f"* With the published gains, tuning and initial state the sensorless loop does **not** regulate the ball: "
        f"it {pm['how']} at t = {_fmt(pm['t_loss'], '.4g')} s (noise-free)"
        + "".join(
            f"; at {_fmt(metrics[f'paper-noise-{period_label(p)}']['t_loss'], '.4g')} s with 3 mA "
            + ("drawn every step" if p == "step" else f"held {period_label(p)} s")
            for p in s["noise_periods"]
        )
        + ". This confirms the independent check: unstable with the published gains.",
        f"* The state-feedback loop with the same settings regulates (tracking error "
        f"{_fmt(1e3 * sf.get('track_rms', math.nan))} mm rms over the steady windows).",
        "* No controlled variation tried keeps the ball: exact initial estimates, the averaged start, the Luenberger "
        "observer, a slower reference, lower gains; engaging the law only after the observer has converged under "
        f"state feedback, it is lost {_fmt(_after(eng.get('t_loss'), s['engage_at']))} s "
        "later, and so for every gain pair of the grid."
        if not kept
        else f"* Variations that kept the ball: {', '.join(kept)} (see the table; none is the paper's setting).",
    ]
    if lin:
        g0, ev0 = lin["g0"], lin["ev0"]
        summary.append(
            "* Two mechanisms, both measured. The estimates' ripple at the probing frequency, fed back by the "
            "high gains, corrupts the demodulation within tens of ms (section 'The probing band'). And without "
            "that ripple the loop is unstable anyway: in the averaged linearized loop, with the published gains, the eigenvalue "
            f"{ev0.real:.3g} {ev0.imag:+.3g}j grows at {g0:.3g} /s (e-folding {1e3 / g0:.3g} ms); with the paper's "
            f"observer no (Kp, alpha) of a six-decade grid makes it stable (best max Re "
            f"{lin['rows'][0]['best over grid: max Re [1/s]']:+.3g} /s, tending to 0 only as Kp -> 0); the cause there "
            f"is the lag of yv_hat, Lemma 1's delay d plus the gradient's lag "
            f"({1e3 * (T.d + 1 / (T.gamma * T.mean_S2)):.3g} ms)."
        )
    ctx.write("## Summary\n\n" + "\n".join(summary))


def report_setup(ctx, s) -> None:
    ctx.write(
        f"RK4 at `dt = eps/{s['steps_per_period']}` = {s['dt']:.4g} s (as in `paper-observer`), up to "
        f"{s['t_final']:g} s; observer tuning and "
        "IDA-PBC gains of Section VI; initial estimates of `docs/paper.md` (`R_hat(0) = 1 Ohm`); reference as in "
        f"`paper-observer` ({1e3 * s['ref_low']:g} mm until {s['ref_delay']:g} s, then {1e3 * s['ref_high']:g} mm "
        f"and back every {s['ref_period'] / 2:g} s). The ball is *lost* when it reaches the magnet (the plant's "
        f"guard stops the run) or falls below {1e3 * s['lost_below']:g} mm. Errors 'before' are estimate minus "
        f"truth {1e3 * s['before']:g} ms before the loss; `q_hat rms until` is the RMS position error from the "
        f"start of the adaptation ({s['t_from']:.3g} s) to then."
    )


def report_runs(ctx, s, cases_, metrics) -> None:
    rows = []
    for case in (c for c in cases_ if not c["name"].startswith("grid")):
        m = metrics[case["name"]]
        rows.append(
            {
                "run": case["name"],
                "what": case["what"],
                "lost at [s]": _fmt(m["t_loss"], ".4g"),
                "how": m["how"],
                "q_hat - q before [mm]": _fmt(1e3 * m["q_err_before"]) if "q_err_before" in m else "-",
                "lam_hat - lam before [Wb]": _fmt(m.get("lam_err_before")),
                "p_hat - p before [kg m/s]": _fmt(m.get("p_err_before")),
                "R_hat before [Ohm]": _fmt(m.get("R_hat_before")),
                "q_hat rms until [mm]": _fmt(1e3 * m["q_err_rms_until"]) if "q_err_rms_until" in m else "-",
                "tracking rms [mm]": _fmt(1e3 * m["track_rms"]) if "track_rms" in m else "-",
                "u_C ripple after engaging [V rms]": _fmt(m.get("u_C_ripple_rms")),
            }
        )
    ctx.write("## Runs\n\n" + table(rows))
    eng, engage_at = metrics.get("V6 engaged", {}), s["engage_at"]
    gains = IDA_PBC_GAINS
    ctx.write(
        "How the published case fails (figure `paper_run`): until the adaptation starts at `2d` = "
        f"{1e3 * T.t_start:.3g} ms the position estimate is held, so the controller is blind to the motion; with "
        f"`R_hat(0) = {T.R0:g}` against R = {P.R:g} Ohm it under-compensates the resistive drop, the flux sags and "
        "the ball drops; when `q_hat` starts to move it lags `q` by about `d` plus the gradient's `1/(gamma <S^2>)` "
        f"= {1e3 * (T.d + 1 / (T.gamma * T.mean_S2)):.3g} ms, and `p_hat = z + gamma_p yv_hat` turns every jump "
        f"of `yv_hat` into a momentum error that `u_C` amplifies by `(alpha/m + Kp) gamma_p` = "
        f"{(gains['alpha'] / P.m + gains['Kp']) * T.gamma_p:.3g} V/m. Exact initial estimates (V1, "
        "V2) only delay the loss: the start transient is not the cause. V6 shows it best: engaged after "
        f"{engage_at:g} s of state feedback, with every estimate converged, the loop is lost "
        f"{_fmt(_after(eng.get('t_loss'), engage_at))} s later."
        + (
            " V4 (slower reference) is the paper run to the last digit: the ball is lost before the first step "
            f"of the reference at {s['ref_delay']:g} s, so the reference cannot matter."
            if (metrics["V4 slow reference"]["t_loss"] or math.inf) < s["ref_delay"]
            else ""
        )
    )


def report_grid(ctx, s, metrics) -> None:
    engage_at, rows = s["engage_at"], []
    for al in s["grid_alpha"]:
        row = {"alpha \\ Kp": f"{al:g}"}
        for Kp in s["grid_Kp"]:
            m = metrics[grid_name(Kp, al)]
            stable_sf = bool(np.all(state_feedback_poles(Kp, al).real < 0))
            if m["t_loss"] is None:
                cell = "kept"
            elif m["t_loss"] < engage_at:
                cell = f"lost at {m['t_loss']:.2f} s, before engaging" + ("" if stable_sf else " (SF unstable)")
            else:
                cell = f"+{m['t_loss'] - engage_at:.3f} s"
            row[f"{Kp:g}"] = cell
        rows.append(row)
    ctx.write(
        f"## Gains, engaged at {engage_at:g} s\n\nTime from engaging the certainty-equivalence law to the loss "
        "of the ball, for each pair of gains (state feedback before; 'before engaging': the state-feedback loop "
        "itself did not hold the ball with these gains, from the paper's initial state).\n\n" + table(rows)
    )


def report_linear(ctx, s, lin, metrics) -> None:
    v7 = _after(metrics["V7 linear-stable design"]["t_loss"], s["engage_at"])
    ctx.write(
        "## The averaged linear model\n\n"
        "The model of the module docstring, Pade order "
        f"{s['pade_order']} for the delay `d`, maximum real part of the eigenvalues with the published gains and the "
        "smallest over a grid of 31 x 31 gains (`Kp` 1e-2 to 1e4, `alpha` 1e-4 to 1e3, log-spaced):\n\n"
        + table(lin["rows"])
        + "\nWith instantaneous estimates (`gamma` x1e4, `gamma_lambda` x1e3, no delay) its slowest eigenvalues are "
        + ", ".join(f"{a:.3g} +- {b:.3g}j" for a, b in lin["fast_observer_slowest"])
        + ": the state-feedback poles, as they must be. With the paper's observer the best pair sits at the "
        "grid's smallest `Kp`, and the largest real part only tends to zero from above as `Kp -> 0` ("
        + ", ".join(f"{v:.2g} /s at Kp = {k}" for k, v in lin["best_at_small_Kp"].items())
        + "): no position feedback, no instability, and no regulation either. Which part of the observer is "
        "to blame, published gains, one change at a time:\n\n"
        + table(lin["ablation"])
        + "\nThe lag of `yv_hat` is the cause: the delay `d` of Lemma 1's regressor alone, or the gradient's lag "
        f"`1 / (gamma <S^2>)` = {1e3 / (T.gamma * T.mean_S2):.3g} ms alone, destabilizes the loop; the flux "
        "observer's gain hardly matters. At the loop's 97.9 rad/s mode the delay alone is "
        f"{97.9 * T.d:.3g} rad of phase. A shorter delay makes the averaged model stabilizable (rows n = 3, 1 "
        "above), but with large gains, and the model leaves out the ripple of the estimates at the probing "
        "frequency, which `u_C` feeds back with `(alpha/m + Kp) gamma_p`: the V7 run, the best of them "
        "simulated, is lost " + _fmt(v7) + " s after engaging."
    )


def report_probing_band(ctx, s, metrics) -> None:
    engage_at, eng = s["engage_at"], metrics["V6 engaged"]
    v8 = metrics.get("V8 engaged, averaged estimates", {})
    designs = ("V7 linear-stable design", "V8b linear-stable design, averaged estimates")
    ctx.write(
        "## The probing band\n\n"
        f"In the first {1e3 * s['ripple_window']:g} ms after engaging, `u_C` minus its average over one probing "
        f"period (its ripple near the probing frequency) is {eng['u_C_ripple_rms']:.3g} V rms in V6, against "
        f"{_fmt(metrics['state-feedback'].get('u_C_ripple_rms'))} V rms under state feedback at the same time "
        f"and {T.A0 / math.sqrt(2):.3g} V rms for the probing signal itself: the controller re-injects the "
        "estimates' ripple (0.2 mm in `q_hat`, `paper-observer`) times `(alpha/m + Kp) gamma_p`, which alters "
        "the very signal the observer demodulates. Averaging the estimates over one probing period before the "
        f"controller (V8) leaves {_fmt(v8.get('u_C_ripple_rms'))} V rms of ripple and the ball is still lost "
        f"{_fmt(_after(v8.get('t_loss'), engage_at))} s after engaging; "
        "slower, as the averaged model predicts for a loop without ripple (it is unstable there too, "
        "growth of the published gains in the table above)."
        + (
            " The V7 and V8b designs, stable in the averaged model, are lost "
            + " and ".join(_fmt(_after(metrics[n]["t_loss"], engage_at)) for n in designs)
            + " s after engaging, with "
            + " and ".join(_fmt(metrics[n].get("u_C_ripple_rms")) for n in designs)
            + " V rms of ripple in `u_C`: their gains multiply the estimates' ripple beyond anything the "
            "averaged model sees."
            if designs[1] in metrics
            else ""
        )
        + " This study finds no certainty-equivalence IDA-PBC that works with this observer."
    )


# -- figures --------------------------------------------------------------------------------
def figures(ctx, s, runs, metrics) -> None:
    """The paper's run against state feedback, the variations, the engaged run, the gain grid, state feedback."""
    figure_paper_run(ctx, runs["paper"], runs["state-feedback"], metrics["paper"])
    figure_variations(ctx, runs, metrics)
    if "V6 engaged" in runs:
        figure_engaged(ctx, s, runs["V6 engaged"])
    figure_grid(ctx, s, metrics)
    figure_state_feedback(ctx, runs["state-feedback"])


def figure_paper_run(ctx, d, sf, pm) -> None:
    w = sf["t"] <= d["t"][-1]
    fig, axes = matplotlib_pyplot().subplots(5, 1, figsize=(7.5, 11.0), sharex=True)
    axes[0].plot(d["t"], 1e3 * d["q_hat"], lw=0.7, label="q_hat (sensorless)")
    axes[0].plot(d["t"], 1e3 * d["q"], "k", lw=1.0, label="q (sensorless)")
    axes[0].plot(sf["t"][w], 1e3 * sf["q"][w], "g--", lw=1.0, label="q (state feedback)")
    axes[0].axhline(1e3 * P.c, color="r", lw=0.8, ls=":", label="magnet, q = c")
    axes[0].set_ylim(-6, 6)
    axes[0].set_ylabel("position [mm]")
    axes[1].plot(d["t"], d["lam_hat"], lw=0.7, label="lambda_hat")
    axes[1].plot(d["t"], d["lam"], "k", lw=1.0, label="lambda")
    axes[1].set_ylim(0.0, 0.2)
    axes[1].set_ylabel("flux [Wb]")
    axes[2].plot(d["t"], d["p_hat"], lw=0.7, label="p_hat (KKL)")
    axes[2].plot(d["t"], d["p"], "k", lw=1.0, label="p")
    axes[2].set_ylim(-0.05, 0.05)
    axes[2].set_ylabel("momentum [kg m/s]")
    axes[3].plot(d["t"], d["R_hat"], lw=0.7, label="R_hat")
    axes[3].axhline(P.R, color="k", lw=1.0, label="R")
    axes[3].set_ylim(-2, 8)
    axes[3].set_ylabel("resistance [Ohm]")
    axes[4].plot(d["t"], d["u_C"], lw=0.7, label="u_C (sensorless)")
    axes[4].plot(sf["t"][w], sf["u_C"][w], "g--", lw=0.8, label="u_C (state feedback)")
    axes[4].set_ylim(-10, 10)
    axes[4].set_ylabel("voltage [V]")
    axes[4].set_xlabel("time t [s]")
    for ax in axes:
        ax.axvline(T.t_start, color="gray", lw=0.6, ls=":")
        ax.legend(fontsize=7, loc="upper left")
    ctx.figure(
        fig,
        "paper_run",
        f"Fig. 4 with the published parameters: the partial sensorless run until the ball {pm['how']} at "
        f"t = {_fmt(pm['t_loss'], '.4g')} s, against state feedback (dotted line: adaptation starts at 2d)",
    )


def figure_variations(ctx, runs, metrics) -> None:
    sf = runs["state-feedback"]
    fig, ax = matplotlib_pyplot().subplots(figsize=(7.5, 4.0))
    for name in runs:
        if name.startswith(("V", "paper")) and not name.startswith("V6") and not name.startswith("V7"):
            r = runs[name]
            ax.plot(r["t"], 1e3 * r["q"], lw=0.8, label=name)
    ax.plot(sf["t"], 1e3 * sf["q"], "k--", lw=1.0, label="state feedback")
    ax.axhline(1e3 * P.c, color="r", lw=0.8, ls=":")
    ax.set_xlim(0, max(0.5, 1.2 * max((m["t_loss"] or 0.0) for n, m in metrics.items() if n.startswith(("V", "p")))))
    ax.set_ylim(-8, 6)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("position q [mm]")
    ax.legend(fontsize=6, ncol=2, loc="lower left")
    ctx.figure(fig, "variations", "Position of the ball in the sensorless runs and the controlled variations")


def figure_engaged(ctx, s, r) -> None:
    engage_at = s["engage_at"]
    fig, axes = matplotlib_pyplot().subplots(2, 1, figsize=(7.5, 5.0), sharex=True)
    axes[0].plot(r["t"], 1e3 * r["q_hat"], lw=0.6, label="q_hat")
    axes[0].plot(r["t"], 1e3 * r["q"], "k", lw=1.0, label="q")
    axes[0].axvline(engage_at, color="gray", ls=":", lw=0.8)
    axes[0].set_ylim(-6, 6)
    axes[0].set_ylabel("position [mm]")
    axes[0].legend(fontsize=7, loc="upper left")
    axes[1].plot(r["t"], r["u_C"], lw=0.6, label="u_C")
    axes[1].axvline(engage_at, color="gray", ls=":", lw=0.8)
    axes[1].set_ylim(-10, 10)
    axes[1].set_ylabel("voltage [V]")
    axes[1].set_xlabel("time t [s]")
    axes[1].set_xlim(max(0.0, engage_at - 0.1), r["t"][-1])
    ctx.figure(fig, "engaged", f"V6: certainty equivalence engaged at {engage_at:g} s (dotted line)")


def figure_grid(ctx, s, metrics) -> None:
    import matplotlib.colors

    engage_at, grid_Kp, grid_alpha = s["engage_at"], s["grid_Kp"], s["grid_alpha"]
    fig, ax = matplotlib_pyplot().subplots(figsize=(6.4, 4.2))
    img = np.full((len(grid_alpha), len(grid_Kp)), np.nan)
    for i, al in enumerate(grid_alpha):
        for j, Kp in enumerate(grid_Kp):
            m = metrics[grid_name(Kp, al)]
            img[i, j] = (s["t_final"] - engage_at) if m["t_loss"] is None else m["t_loss"] - engage_at
    im = ax.imshow(np.maximum(img, 1e-3), origin="lower", cmap="viridis", norm=matplotlib.colors.LogNorm())
    ax.set_xticks(range(len(grid_Kp)), [f"{k:g}" for k in grid_Kp])
    ax.set_yticks(range(len(grid_alpha)), [f"{a:g}" for a in grid_alpha])
    ax.set_xlabel("Kp [V/m]")
    ax.set_ylabel("alpha")
    fig.colorbar(im, ax=ax, label="time from engaging to the loss [s] (lost before engaging: 1 ms)")
    ctx.figure(fig, "grid", f"Gain grid, certainty equivalence engaged at {engage_at:g} s: how long the ball is kept")


def figure_state_feedback(ctx, sf) -> None:
    fig, axes = matplotlib_pyplot().subplots(2, 1, figsize=(7.5, 5.0), sharex=True)
    axes[0].plot(sf["t"], 1e3 * sf["q"], "k", lw=1.0, label="q")
    axes[0].plot(sf["t"], 1e3 * sf["q_ref"], "k:", lw=0.8, label="q_ref")
    axes[0].set_ylabel("position [mm]")
    axes[0].legend(fontsize=7)
    axes[1].plot(sf["t"], sf["u_C"], lw=0.6, label="u_C")
    axes[1].set_ylabel("voltage [V]")
    axes[1].set_xlabel("time t [s]")
    ctx.figure(fig, "state_feedback", "The state-feedback comparison: the same settings, true states")
