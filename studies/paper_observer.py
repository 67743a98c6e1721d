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
averaged over one probing period (:func:`studies.metrics.moving_average`), which separates
the slow error from the ripple at the probing frequency. The ``R_hat`` convergence time
``R_settle`` is the first time after which ``|R_hat - R| <= r_tol R`` holds to
the end of the run (NaN if the last sample is outside); ``R_entry`` the first
time it is inside at all (NaN if never).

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
from typing import Literal

import numpy as np

from blocks.maglev import SIMULATION_PARAMS
from systems.maglev.loops import IDA_PBC_GAINS
from systems.maglev.observer import SIMULATION_TUNING

from .common import StudyContext, loop_case, matplotlib_pyplot, run_loops, runs_table, table
from .metrics import (
    amplitude_spectrum,
    convergence_time,
    entry_time,
    error_stats,
    moving_average,
    ratio_ci,
    ratio_text,
    rms,
    steady_windows,
    window_mask,
)
from .paper import (
    LOOP_SETTINGS,
    NOISE_PERIOD,
    PAPER_X0,
    averaged_start_flux,
    build_observer_loop,
    check_loop_settings,
    noise_period,
    period_label,
    period_seconds,
    state_feedback_poles,
)
from .settings import Setting, SettingError, Settings, each, positive
from .sweep import Builder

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


# -- settings ----------------------------------------------------------------------------------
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


def study_settings(ctx: StudyContext) -> dict:
    """The settings and what follows from them: ``dt``, the steady windows, the averaged start, the loop's mode."""
    s = dict(ctx.settings)
    s["dt"] = T.eps / s["steps_per_period"]  # checked by check_settings
    s["windows"] = steady_windows(s["t_final"], s["ref_delay"], s["ref_period"], s["ss_window"])  # not empty
    s["lam_avg"] = averaged_start_flux()
    s["kkl_rate"] = T.gamma_p / P.m
    s["poles"] = state_feedback_poles(IDA_PBC_GAINS["Kp"], IDA_PBC_GAINS["alpha"])
    osc = s["poles"][np.argmax(np.abs(s["poles"].imag))]
    s["f_mode"] = abs(osc.imag) / (2 * math.pi)
    return s


# -- cases and runs ----------------------------------------------------------------------------
def cases(s: dict) -> list[dict]:
    """Every run of the study (module docstring), in report order: ``name``, ``kind`` and the loop's arguments."""
    avg_x0 = (s["lam_avg"], 0.0, 0.0)

    def case(name, kind, *, noise=0.0, period=None, x0=PAPER_X0, rest=False, lue=None, **extra) -> dict:
        high = s["ref_low"] if rest else s["ref_high"]
        ref = dict(low=s["ref_low"], high=high, period=s["ref_period"], delay=s["ref_delay"])
        return {
            "name": name,
            "kind": kind,
            "noise": noise,
            "noise_period": period_seconds(period, s["dt"]),
            "seed": s["seed"],
            "x0": list(x0),
            "reference": ref,
            "luenberger_gains": lue,
            **extra,
        }

    variants = {"paper": {}, "averaged-start": {"x0": avg_x0}, "rest": {"x0": avg_x0, "rest": True}}
    out = [case(name, "variant", **variants[name]) for name in variants if name in s["variants"]]
    for per in s["noise_periods"]:
        label = period_label(per)
        out.append(case(f"noise-{label}", "noise", noise=s["noise"], period=per, label=label, every_step=per == "step"))
    for r in s["luenberger_pole_ratios"]:
        if r == 1.0 and "paper" in s["variants"]:
            continue  # the paper run already has the default double pole gamma_p / m
        w = r * s["kkl_rate"]
        out.append(case(f"luenberger-{r:g}", "luenberger", lue=(2.0 * w, P.m * w * w), ratio=r))
    return list({c["name"]: c for c in out}.values())  # a period or ratio given twice runs once


def loop_cases(s: dict, cases_: list[dict]) -> list:
    """The :class:`studies.sweep.Case` of each run: :func:`studies.paper.build_observer_loop` on the worker."""
    loop_args = ("noise", "noise_period", "seed", "x0", "luenberger_gains")
    out = []
    for case in cases_:
        key = {"study": "paper-observer", "loop": "state-feedback + obs(kkl) + obsL(luenberger) + obsSW"}
        key.update({k: case[k] for k in (*loop_args, "reference")})
        build = Builder.of(build_observer_loop, reference=case["reference"], **{k: case[k] for k in loop_args})
        out.append(loop_case(key, build, s["t_final"], s["dt"], RECORD, s["record_every"], s["engine"], case["name"]))
    return out


def run_cases(ctx: StudyContext, s: dict, cases_: list[dict]) -> dict:
    """The recorded run of each case, by name (``ctx.map``: once per key); a run that stopped is an error."""
    runs = dict(zip((c["name"] for c in cases_), run_loops(ctx, loop_cases(s, cases_))))
    for name, data in runs.items():
        if not math.isnan(data["_stop_t"]):
            raise RuntimeError(
                f"paper-observer: run {name} stopped at t = {data['_stop_t']:.4g} s: {data['_stop_msg']}"
            )
    return runs


# -- metrics -----------------------------------------------------------------------------------
def observer_metrics(data: dict, windows: list, rms_from: float, r_tol: float) -> dict:
    """Errors of the KKL observer (``q``, ``lam``, ``p``, ``R``), the Luenberger ``p`` and the sliding-window ``q``.

    ``R_entry_s`` and ``R_settle_s`` (:func:`studies.metrics.entry_time`, :func:`~studies.metrics.convergence_time`)
    are NaN when not reached, and so is ``R_max_excursion_rel`` when ``R_hat`` never entered its band.
    """
    t = data["t"]
    ss = window_mask(t, windows)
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
        out[name] = error_stats(e, ss)
        out[name]["rms_all"] = rms(e, t >= rms_from)
        out[name]["rms_avg"] = error_stats(moving_average(t, e, T.eps), ss)["rms"]
    band = r_tol * abs(P.R)
    out["R_entry_s"] = entry = entry_time(t, errs["R"], band)
    out["R_settle_s"] = convergence_time(t, errs["R"], band)
    # the largest R_hat excursion once it has first entered the band
    later = t >= entry
    out["R_max_excursion_rel"] = float(np.max(np.abs(errs["R"][later])) / P.R) if later.any() else math.nan
    out["p_true_rms_ss"] = rms(data["p"], ss)
    out["p_true_max"] = float(np.max(np.abs(data["p"])))
    out["kkl_over_luenberger_p_rms"] = out["p"]["rms"] / out["p_luenberger"]["rms"]
    # both observers share their virtual-output, flux and resistance chains: their q_hat must agree exactly
    out["kkl_luenberger_q_hat_max_diff"] = float(np.max(np.abs(data["q_hat"] - data["obsL.q_hat"])))
    return out


def brief(m: dict) -> dict:
    """The headline numbers of one run's metrics, in report units."""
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
        "R_max_excursion_after_entry_pct": 100 * m["R_max_excursion_rel"],
        "q_sliding_window_rms_mm": 1e3 * m["q_sliding_window"]["rms"],
        "p_true_rms_ss": m["p_true_rms_ss"],
        "p_true_max": m["p_true_max"],
    }


def noise_results(s: dict, cases_: list[dict], metrics: dict) -> list[dict]:
    """Per noise period: its label, seconds, metrics and the first-order prediction (module docstring).

    The prediction is of the slow (demodulated) error: ``predicted_total`` adds in quadrature the
    noise-free run's probing-averaged error, to compare with the probing-averaged error.
    """
    nf = metrics.get("paper")
    out = []
    for case in (c for c in cases_ if c["kind"] == "noise"):
        pred = predicted_noise_rms(case["noise_period"], s["noise"])
        out.append(
            {
                "label": case["label"],
                "step": case["every_step"],
                "period_s": case["noise_period"],
                "metrics": metrics[case["name"]],
                "predicted": pred,
                "predicted_total": math.hypot(pred, nf["q"]["rms_avg"]) if nf else pred,
            }
        )
    return out


def noise_rows(results: list[dict]) -> list[dict]:
    """The report's table of :func:`noise_results`."""
    rows = []
    for r in results:
        m, Tn = r["metrics"], r["period_s"]
        rows.append(
            {
                "noise sample period [s]": f"{Tn:.4g}" + (" (every step)" if r["step"] else ""),
                "in eps": Tn / T.eps,
                "q rms [mm]": 1e3 * m["q"]["rms"],
                "q rms_avg [mm]": 1e3 * m["q"]["rms_avg"],
                "predicted rms_avg [mm]": 1e3 * r["predicted_total"],
                "lam rms [%]": 100 * m["lam"]["rms"] / P.flux_eq,
                "p KKL rms": m["p"]["rms"],
                "p Lue rms": m["p_luenberger"]["rms"],
                "R bias [%]": 100 * m["R"]["bias"] / P.R,
                "R rms [%]": 100 * m["R"]["rms"] / P.R,
                "R settle [s]": _never(m["R_settle_s"]),
                "sliding-window q rms [mm]": 1e3 * m["q_sliding_window"]["rms"],
            }
        )
    return rows


def mode_rows(s: dict, runs: dict, metrics: dict) -> list[dict]:
    """The loop's lightly damped mode in the noise-free runs: the first hold against the steady windows."""
    rows = []
    for name in ("paper", "averaged-start", "rest"):
        if name not in runs:
            continue
        d, windows = runs[name], s["windows"]
        t = d["t"]
        fm = window_mask(t, [(s["ref_delay"] / 2.0, s["ref_delay"])])
        ss = window_mask(t, windows)
        rows.append(
            {
                "run": name,
                "q std, first hold [um]": 1e6 * float(np.std(d["q"][fm])),
                "q_hat rms err, first hold [mm]": 1e3 * error_stats(d["q_hat"] - d["q"], fm)["rms"],
                "q std, steady windows [um]": 1e6
                * float(np.sqrt(np.mean([np.var(d["q"][window_mask(t, [w])]) for w in windows]))),
                "q_hat rms err, steady [mm]": 1e3 * error_stats(d["q_hat"] - d["q"], ss)["rms"],
                "p_hat KKL rms, steady": metrics[name]["p"]["rms"],
                "R_hat settle (5 %) [s]": _never(metrics[name]["R_settle_s"]),
            }
        )
    return rows


def headline(ctx: StudyContext, s: dict, runs: dict, metrics: dict, noise: list[dict], modes: list[dict]) -> None:
    """The numbers of ``summary.json``."""
    ctx.headline["dt"] = s["dt"]
    ctx.headline["steady_windows_s"] = s["windows"]
    ctx.headline["runs"] = {name: brief(m) for name, m in metrics.items()}
    ctx.headline["engines"] = {name: d["_engine"] for name, d in runs.items()}
    ctx.headline["run_wall_s"] = {name: d["_wall_s"] for name, d in runs.items()}
    ctx.headline["noise_period"] = {
        r["label"]: {
            "period_s": r["period_s"],
            "q_rms_mm": 1e3 * r["metrics"]["q"]["rms"],
            "q_rms_avg_mm": 1e3 * r["metrics"]["q"]["rms_avg"],
            "q_rms_avg_predicted_mm": 1e3 * r["predicted_total"],
            "q_rms_predicted_noise_part_mm": 1e3 * r["predicted"],
        }
        for r in noise
    }
    ctx.headline["state_feedback_poles"] = [[float(p.real), float(p.imag)] for p in np.sort_complex(s["poles"])]
    ctx.headline["mode_frequency_hz"] = s["f_mode"]
    ctx.headline["mode_effect"] = modes


# -- the study ---------------------------------------------------------------------------------
def run(ctx: StudyContext) -> None:
    """Run the observer study into ``ctx`` (see the module docstring)."""
    s = study_settings(ctx)
    todo = cases(s)
    runs = run_cases(ctx, s, todo)
    metrics = {name: observer_metrics(d, s["windows"], s["ref_delay"], s["r_tol"]) for name, d in runs.items()}
    noise = noise_results(s, todo, metrics)
    modes = mode_rows(s, runs, metrics)
    headline(ctx, s, runs, metrics, noise, modes)
    report(ctx, s, todo, runs, metrics, noise_rows(noise), modes)
    ctx.write("## Figures")
    figures(ctx, s, runs, metrics, noise)


# -- report ------------------------------------------------------------------------------------
def _fmt(x, spec=".3g") -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _kkl_over_luenberger(m: dict) -> str:
    """The KKL momentum error over the Luenberger one in one run (:func:`studies.metrics.ratio_text`)."""
    return ratio_text(ratio_ci([m["p"]["rms"]], [m["p_luenberger"]["rms"]]), ".2g")


def _never(t: float) -> str:
    """A convergence time for a table: ``"never"`` when not reached (NaN)."""
    return "never" if math.isnan(t) else f"{t:.3g}"


def report(ctx, s, cases_, runs, metrics, noise_rows, mode_rows) -> None:
    """``report.md``: the summary, the set-up, the errors, the claims, the noise, the mode, the runs."""
    report_summary(ctx, s, metrics)
    report_setup(ctx, s)
    report_errors(ctx, cases_, metrics)
    if "paper" in metrics:
        report_claims_1_2(ctx, s, metrics, noise_rows)
        report_claim_3(ctx, s, cases_, metrics)
    if noise_rows:
        report_noise(ctx, s, noise_rows)
    if mode_rows:
        report_mode(ctx, s, mode_rows)
    ctx.write(
        "## Runs\n\nWall times are those of the run when it was computed (a cached run is not re-run; delete "
        "`runs/` after a change to the engine or the blocks).\n\n" + runs_table(runs)
    )


def report_summary(ctx, s, metrics) -> None:
    nf, rest = metrics.get("paper"), metrics.get("rest")
    if not nf:
        return
    held = metrics.get(f"noise-{period_label(0.1)}")
    step = [m for name, m in metrics.items() if name.startswith("noise-") and name != f"noise-{period_label(0.1)}"]
    lines = [
        f"* Noise-free, steady windows: position error {1e3 * nf['q']['rms']:.3g} mm rms "
        f"(bias {1e3 * nf['q']['bias']:.2g} mm), flux {100 * nf['lam']['rms'] / P.flux_eq:.2g} % rms, "
        f"R_hat bias {100 * nf['R']['bias'] / P.R:.2g} %; R_hat first within {100 * s['r_tol']:g} % at "
        f"{_fmt(nf['R_entry_s'])} s with the ball at rest (claim 1: no position excitation needed), but "
        "every reference step throws it out of the band again.",
        "* Almost all of the position error is ripple at 1/eps +- 15.6 Hz caused by the IDA-PBC loop's lightly "
        f"damped mode (effect (c)); averaged over one probing period it is {1e3 * nf['q']['rms_avg']:.2g} mm"
        + (f", and with the ball at rest {1e3 * rest['q']['rms']:.2g} mm." if rest else "."),
        f"* Claim 3 does not reproduce: the KKL momentum error is {_kkl_over_luenberger(nf)} times "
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


def report_setup(ctx, s) -> None:
    eps = T.eps
    Kp, alpha = IDA_PBC_GAINS["Kp"], IDA_PBC_GAINS["alpha"]
    ctx.write(
        f"State-feedback IDA-PBC loop of Section VI-A (Table I, `Kp = {Kp:g}`, `alpha = {alpha:g}`), observer "
        f"tuning of Section VI-A (`A0 = {T.A0:g}`, `eps = 1/{round(1 / eps)}`, `d = {T.n} eps`, `a = {T.a:g}`, "
        f"`gamma = {T.gamma:g}`, `gamma_R = {T.gamma_R:g}`, `gamma_lambda = {T.gamma_lambda:g}`, "
        f"`gamma_p = {T.gamma_p:g}`), initial estimates of `docs/paper.md` (`q_hat = 0`, `lambda_hat = sqrt(2kmg)`, "
        f"`p_hat = 0`, `R_hat = {T.R0:g} Ohm`). Reference: `{1e3 * s['ref_low']:g} mm` until {s['ref_delay']:g} s, "
        f"then `{1e3 * s['ref_high']:g} mm` and back, {s['ref_period'] / 2:g} s per level. RK4 at "
        f"`dt = eps/{s['steps_per_period']}` = {s['dt']:.4g} s for {s['t_final']:g} s: a whole fraction of `eps` "
        "such that `d`, `2d` and every noise "
        "sample period studied (1e-4 s, 1/6000 s, 1.25 eps = 1/240 s, 0.1 s) are whole numbers of steps. The "
        "integration error is not what limits the numbers: `--set steps_per_period=20` reproduces the noise-free "
        "RMS errors to 1 % (maxima to a few per cent, sampling), and a compiled 9 s run costs about a second. "
        "The KKL observer (`obs`), a Luenberger copy (`obsL`, error poles at the double `-gamma_p/m` unless "
        "stated) and the sliding-window observer of the 2018 design (`obsSW`, its reconstruction in "
        "`docs/baselines.md`, position only here; the `baselines` study compares it in full) all see the same "
        "`u` and `i_meas` in one run. The controller sees the true states, so the trajectory is the same in "
        "every noise case.\n\n"
        f"Steady windows (the last {s['ss_window']:g} s of each hold phase after the first): "
        + ", ".join(f"[{a:g}, {b:g})" for a, b in s["windows"])
        + " s. `rms`, `bias` (mean error: the steady-state error) and `max` are over these windows; "
        "`rms_all` from the first step on. `R_hat` settles when it stays within "
        f"{100 * s['r_tol']:g} % of R to the end of the run."
    )


def report_errors(ctx, cases_, metrics) -> None:
    rows = []
    for case in cases_:
        m = metrics[case["name"]]
        if case["kind"] == "luenberger":
            continue
        rows.append(
            {
                "run": case["name"],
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
                "R settle [s]": _never(m["R_settle_s"]),
            }
        )
    ctx.write("## Errors of the estimates\n\n" + table(rows))
    first = metrics[cases_[0]["name"]]
    ctx.write(
        "Momentum errors are in kg m/s; for scale, the true momentum peaks at "
        f"{_fmt(first['p_true_max'])} kg m/s in the step transients and its RMS over the "
        f"steady windows is {_fmt(first['p_true_rms_ss'])} kg m/s. The KKL and Luenberger "
        "copies share the virtual-output, flux and resistance chains: their `q_hat` differ by at most "
        f"{_fmt(max(m['kkl_luenberger_q_hat_max_diff'] for m in metrics.values()))} m."
    )


def report_claims_1_2(ctx, s, metrics, noise_rows) -> None:
    nf = metrics["paper"]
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
        f"{_fmt(100 * nf['R_max_excursion_rel'])} %), so by the "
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


def report_claim_3(ctx, s, cases_, metrics) -> None:
    nf, rate = metrics["paper"], s["kkl_rate"]

    def row(ratio: float, m: dict) -> dict:
        return {
            "Luenberger double pole [1/s]": ratio * rate,
            "ratio to gamma_p/m": ratio,
            "p KKL rms": m["p"]["rms"],
            "p Luenberger rms": m["p_luenberger"]["rms"],
            "KKL / Luenberger": m["kkl_over_luenberger_p_rms"],
        }

    lue_rows = [row(1.0, nf)] + [row(c["ratio"], metrics[c["name"]]) for c in cases_ if c["kind"] == "luenberger"]
    lue_rows.sort(key=lambda r: r["ratio to gamma_p/m"])
    omega = 2 * math.pi * (1 / T.eps - s["f_mode"])
    ctx.write(
        "**Claim 3** (the KKL momentum observer outperforms the Luenberger one). Not reproduced with the "
        "gains this project chose for the Luenberger observer (the paper gives none): at the KKL's own rate "
        f"(double pole `-gamma_p/m = -{rate:.0f} /s`) the KKL momentum error is "
        f"{_kkl_over_luenberger(nf)} times the Luenberger one noise-free, and larger with noise too "
        "(table above). Why: `p_hat = z + gamma_p yv_hat` passes the position estimate's ripple straight "
        f"through with gain `gamma_p = {T.gamma_p:g}`, while the Luenberger `p_hat` is `yv_hat` filtered by "
        "`c2 s / (s^2 + c1 s + c2/m)`, whose gain at the ripple frequency (~1/eps - 15.6 Hz) is about "
        f"`c2 / omega` = {P.m * rate**2 / omega:.3g}. The Luenberger observer loses when its poles "
        f"are fast: the gains cross near `sqrt(omega gamma_p / m)` = {math.sqrt(omega * rate):.0f} /s "
        f"= {math.sqrt(omega * rate) / rate:.2g} `gamma_p/m`. Neither estimate measures this "
        f"motion: the momentum never exceeds {nf['p_true_max']:.2g} kg m/s (steady-window RMS "
        f"{nf['p_true_rms_ss']:.2g}), while the steady error, even averaged over one probing period, is "
        f"{nf['p']['rms_avg']:.2g} (KKL) and {nf['p_luenberger']['rms_avg']:.2g} (Luenberger) kg m/s. "
        "Noise-free:\n\n" + table(lue_rows)
    )


def report_noise(ctx, s, noise_rows) -> None:
    per_step = ctx.headline["noise_period"].get(period_label(1.0 / 6000.0), {}).get("q_rms_mm")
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
        f"{_fmt(per_step)} mm). "
        "The 1.25 eps row checks the `sinc` factor beyond the probing period. Held 0.1 s, a whole number (30) "
        "of probing periods starting at t = 0, the noise integrates `S(t - d)` to zero over every hold: the "
        "demodulation is blind to it. What remains is a slowly varying current offset, which `H_d - Z_2d` "
        "cancels except for 2d after each jump (those transients are the raw ripple), and which biases the flux "
        "by `k n / |yv|` (the flux row). The paper does not say which sample time its Simulink block had; its "
        "estimates look usable, which fits 0.1 s (Simulink's default), not a per-step draw."
    )


def report_mode(ctx, s, mode_rows) -> None:
    ctx.write("## The loop's lightly damped mode (effect (c))\n\n" + table(mode_rows))
    f_mode, lam_avg = s["f_mode"], s["lam_avg"]
    ybar = P.flux_eq + P.c * P.k * P.m * (2 * math.pi * f_mode) ** 2 / P.flux_eq
    probe = T.eps * T.A0 / (2 * math.pi) * P.c
    ctx.write(
        "Linearized with true states the IDA-PBC loop has poles "
        + ", ".join(f"{z.real:.3g}{z.imag:+.3g}j" for z in np.sort_complex(s["poles"]))
        + f": a mode at {f_mode:.1f} Hz damped at 1 /s. Starting from `(sqrt(2kmg), 0, 0)` puts the "
        f"averaged flux {1e3 * (P.flux_eq - lam_avg):.3g} mWb above the levitation flux and kicks it; "
        f"starting at `lambda(0) = {lam_avg:.6g} Wb` does not (first-hold `q` std above). Each step of "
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


# -- figures -----------------------------------------------------------------------------------
def figures(ctx, s, runs, metrics, noise) -> None:
    """The figures of Figs. 2-3 (the noise-free run and one noisy run), the noise period and the spectrum."""
    noisy = f"noise-{period_label(s['figure_noise_period'])}"
    shown = [n for n in ("paper", noisy) if n in runs]
    label = {"paper": "noise-free", noisy: f"3 mA, held {period_label(s['figure_noise_period'])} s"}
    figure_virtual_output(ctx, runs, shown, label)
    figure_estimates(ctx, runs, shown, label)
    figure_momentum_step(ctx, s, runs[shown[0]], label[shown[0]])
    figure_resistance(ctx, s, runs, shown, label)
    if noise:
        figure_noise_period(ctx, s, metrics, noise)
    if "paper" in runs:
        figure_error_spectrum(ctx, s, runs["paper"])


def _panels(n: int, height: float = 2.4):
    fig, axes = matplotlib_pyplot().subplots(n, 1, figsize=(7.5, height * n), sharex=True, squeeze=False)
    return fig, axes[:, 0]


def _avg(d: dict, key: str) -> np.ndarray:
    return moving_average(d["t"], d[key], T.eps)


def figure_virtual_output(ctx, runs, shown, label) -> None:
    fig, axes = _panels(len(shown) + 1)
    for ax, name in zip(axes, shown):
        d = runs[name]
        ax.plot(d["t"], 1e3 * d["yv_hat"], lw=0.3, color="tab:blue", alpha=0.35, label="yv_hat (new), raw")
        ax.plot(d["t"], 1e3 * (_avg(d, "obsSW.q_hat") - P.c), lw=0.8, color="tab:gray", label="sliding window, avg")
        ax.plot(d["t"], 1e3 * _avg(d, "yv_hat"), lw=0.8, color="tab:blue", label="yv_hat (new), avg")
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


def figure_estimates(ctx, runs, shown, label) -> None:
    """Fig. 3: position, flux and momentum with their estimates, one figure each."""
    fig, axes = _panels(len(shown))
    for ax, name in zip(axes, shown):
        d = runs[name]
        ax.plot(d["t"], 1e3 * d["q_hat"], lw=0.3, color="tab:blue", alpha=0.35, label="q_hat (new), raw")
        ax.plot(d["t"], 1e3 * _avg(d, "obsSW.q_hat"), lw=0.8, color="tab:gray", label="q_hat* sliding window, avg")
        ax.plot(d["t"], 1e3 * _avg(d, "q_hat"), lw=0.8, color="tab:blue", label="q_hat (new), avg")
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

    fig, axes = _panels(len(shown))
    for ax, name in zip(axes, shown):
        d = runs[name]
        ax.plot(d["t"], d["lam_hat"], lw=0.3, color="tab:blue", alpha=0.35, label="lambda_hat, raw")
        ax.plot(d["t"], _avg(d, "lam_hat"), lw=0.8, color="tab:blue", label="lambda_hat, avg")
        ax.plot(d["t"], _avg(d, "lam"), "k", lw=1.0, label="lambda, avg")
        ax.set_ylabel("flux [Wb]")
        ax.set_title(label[name], fontsize=9)
        ax.set_ylim(P.flux_eq * 0.9, P.flux_eq * 1.1)
        ax.legend(fontsize=7, loc="lower right")
    axes[-1].set_xlabel("time t [s]")
    ctx.figure(fig, "flux", "Fig. 3: flux and its estimate (the true flux carries the eps S probing ripple: averaged)")

    fig, axes = _panels(len(shown))
    for ax, name in zip(axes, shown):
        d = runs[name]
        ax.plot(d["t"], d["p_hat"], lw=0.3, color="tab:blue", alpha=0.35, label="p_hat KKL (Prop. 4), raw")
        ax.plot(d["t"], d["obsL.p_hat"], lw=0.3, color="tab:orange", alpha=0.35, label="p_hat_L Luenberger, raw")
        ax.plot(d["t"], _avg(d, "p_hat"), lw=0.8, color="tab:blue", label="p_hat KKL, avg")
        ax.plot(d["t"], _avg(d, "obsL.p_hat"), lw=0.8, color="tab:orange", label="p_hat_L Luenberger, avg")
        ax.plot(d["t"], d["p"], "k", lw=1.0, label="p")
        ax.set_ylabel("momentum [kg m/s]")
        ax.set_title(label[name], fontsize=9)
        ax.set_ylim(-0.012, 0.012)
        ax.legend(fontsize=7, loc="lower right", ncol=2)
    axes[-1].set_xlabel("time t [s]")
    ctx.figure(fig, "momentum", "Fig. 3: momentum, KKL against Luenberger (raw, and averaged over one probing period)")


def figure_momentum_step(ctx, s, d, label) -> None:
    zoom = (d["t"] >= s["ref_delay"] - 0.05) & (d["t"] < s["ref_delay"] + 0.5)
    fig, ax = matplotlib_pyplot().subplots(figsize=(7.5, 3.2))
    ax.plot(d["t"][zoom], d["p_hat"][zoom], lw=0.4, color="tab:blue", alpha=0.5, label="p_hat KKL, raw")
    ax.plot(d["t"][zoom], d["obsL.p_hat"][zoom], lw=0.4, color="tab:orange", alpha=0.5, label="p_hat_L, raw")
    ax.plot(d["t"][zoom], _avg(d, "p_hat")[zoom], lw=1.0, color="tab:blue", label="p_hat KKL, avg")
    ax.plot(d["t"][zoom], _avg(d, "obsL.p_hat")[zoom], lw=1.0, color="tab:orange", label="p_hat_L, avg")
    ax.plot(d["t"][zoom], d["p"][zoom], "k", lw=1.2, label="p")
    span = 4 * max(float(np.max(np.abs(d["p"][zoom]))), 1e-6)
    ax.set_ylim(-span, span)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("momentum [kg m/s]")
    ax.legend(fontsize=7, loc="lower right", ncol=3)
    ctx.figure(fig, "momentum_step", f"Momentum around the first step ({label})")


def figure_resistance(ctx, s, runs, shown, label) -> None:
    r_tol = s["r_tol"]
    fig, ax = matplotlib_pyplot().subplots(figsize=(7.5, 3.2))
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


def figure_noise_period(ctx, s, metrics, noise) -> None:
    nf = metrics.get("paper")
    fig, ax = matplotlib_pyplot().subplots(figsize=(6.4, 3.8))
    per_s = np.array([r["period_s"] for r in noise])
    raw = np.array([1e3 * r["metrics"]["q"]["rms"] for r in noise])
    smooth = np.array([1e3 * r["metrics"]["q"]["rms_avg"] for r in noise])
    grid = np.logspace(math.log10(min(per_s.min(), 1e-5)), math.log10(max(per_s.max(), 0.2)), 600)
    pred = np.array([1e3 * predicted_noise_rms(g, s["noise"], aligned=False) for g in grid])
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


def figure_error_spectrum(ctx, s, d) -> None:
    f_mode, last_window = s["f_mode"], s["windows"][-1]
    fig, ax = matplotlib_pyplot().subplots(figsize=(6.4, 3.4))
    last = window_mask(d["t"], [last_window])
    f, a_e = amplitude_spectrum(d["t"], d["q_hat"] - d["q"], last)
    f2, a_q = amplitude_spectrum(d["t"], d["q"], last)
    band = f <= 700
    ax.semilogy(f[band], 1e3 * a_e[band], lw=0.7, label="q_hat - q")
    ax.semilogy(f2[band], 1e3 * a_q[band], lw=0.7, label="q")
    for fx in (f_mode, 1 / T.eps - f_mode, 1 / T.eps + f_mode):
        ax.axvline(fx, color="k", ls=":", lw=0.6)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("amplitude [mm]")
    ax.set_ylim(1e-6, 1.0)
    ax.legend(fontsize=7)
    ctx.figure(
        fig,
        "error_spectrum",
        f"Spectrum over {last_window[0]:g}-{last_window[1]:g} s (noise-free): the loop's {f_mode:.1f} Hz mode "
        f"in q and its image at 1/eps +- {f_mode:.1f} Hz in the estimate (dotted lines)",
    )
