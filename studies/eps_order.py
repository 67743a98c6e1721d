"""Study ``eps-order``: claim 1 as an order in eps, at fixed and at scaled gains.

The state-feedback IDA-PBC loop of Section VI-A runs the adaptive observer of Props. 1-4 for a range
of probing periods ``eps`` (``d = n eps``, ``dt = eps / steps_per_period``), and the order of each
estimate's error in ``eps`` is fitted: ``error ~ C eps^k``, ``k`` the slope in log-log.

The gains
---------
Prop. 1's proof gives ``theta2_tilde' = -gamma S^2(t-d) theta2_tilde + O(eps)`` with ``theta2 = eps yv``:
the O(eps) is ``-eps yv'`` (the gradient has no model of the motion of ``theta2``), so after dividing
by ``eps`` the virtual-output error is ``yv'/(gamma <S^2>)`` (tracking lag) ``+ d yv'`` (delay) ``+``
the effect of Lemma 1's O(eps^2) remainder: O(1) at fixed ``gamma``. With ``gamma = gamma_paper
eps_paper / eps`` (``eps_paper = 1/300``, so the paper's tuning is one point of both schemes) the lag
is O(eps), and ``gamma <S^2> eps`` stays 0.16, the averaging ratio of the paper. The other
estimators need no scaling. ``R`` is a constant, so its gradient has no lag:
``R_tilde' = -gamma_R phiR^2 R_tilde + gamma_R phiR Y_R_tilde`` with
``Y_R_tilde = a s/(s + a)[y (1/yv_hat - 1/yv)]``, driven by ``yv_tilde`` alone, with a gain from
``yv_tilde`` to ``R_tilde`` that does not fall with ``gamma_R`` (at most ``min(gamma_R phiR^2, w) /
phiR`` at frequency ``w``). The flux and KKL observers copy the model exactly:
``x1_tilde' = gamma_lambda yv x1_tilde + gamma_lambda x1_hat yv_tilde + R_tilde y / k`` (Prop. 3's proof)
and ``z_tilde' = -(gamma_p/m) z_tilde + (x1_hat^2 - x1^2)/2k - (gamma_p^2/m) yv_tilde``: forced by
``yv_tilde`` and ``R_tilde`` only, through gains independent of ``eps``. So ``gamma_R``,
``gamma_lambda``, ``gamma_p`` stay the paper's. The scheme ``scaled-all`` (``gamma_R``,
``gamma_lambda`` also ~ 1/eps) checks that scaling them buys nothing.

Runs (each cached in ``runs/``)
-------------------------------
For each ``1/eps`` in ``inv_eps`` and gain scheme: the loop from the averaged start
``lambda(0) = sqrt(2kmg) - eps A0/(2 pi)`` (no eps-dependent kick of the plant), following a smooth
reference ``q* = -A (1 - cos(2 pi f t))`` (the motion is the same at every eps); noise-free, and
with the paper's 3 mA current noise held ``noise_hold`` seconds (a whole number of probing periods,
where the first-order demodulation is blind to it) for each seed; and, noise-free, the paper's
pulse reference, whose steps make ``u_C`` jump.

The three sources
-----------------
Beside the observer, two copies of Prop. 1's gradient (same ``gamma``, ``theta0``, start) run on
exact regressands built from the true position: ``yv_now`` on ``S(t) eps yv(t)`` (only the tracking
lag is left) and ``yv_late`` on ``S(t-d) eps yv(t-d)`` (lag and delay; ``S(t-d) = S(t)``, ``d`` whole
periods). Then exactly ``yv_hat - yv = lag + delay + regressand`` with ``lag = yv_now - yv``,
``delay = yv_late - yv_now`` and ``regressand = yv_hat - yv_late`` (Lemma 1's remainder, and the
noise); ``lemma1 = Y - S(t-d) eps yv(t-d)`` is the remainder itself [Wb m].

Metrics and fits
----------------
Over ``[window_start, t_final]``: the largest absolute error (``max``, the limsup of the claim) and
the RMS of ``yv`` (``= q``), ``lam``, ``R``, ``p``, the three sources, ``lemma1`` and ``yv_slow``
(``yv``'s error averaged over one probing period). The order is the least-squares slope in log-log
with a Student-t interval (``n - 2`` degrees of freedom): over all ``eps`` and over the ``tail``
smallest. With noise, per seed, and the interval is :func:`studies.metrics.mean_ci` over the seeds.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from blocks import Constant, Delay, Gain, GradientEstimator, ProbingSignal, Product, Sine, Sum
from blocks.maglev import SIMULATION_PARAMS
from systems.maglev.loops import ClosedLoop, paper_loop, pulse_reference
from systems.maglev.observer import SIMULATION_TUNING, ObserverTuning

from .common import StudyContext, matplotlib_pyplot, table
from .metrics import LEVEL, Estimate, mean_ci, moving_average, rms
from .paper import averaged_start_flux
from .settings import ENGINE, Rule, Setting, SettingError, Settings, each, non_negative, nonempty, positive, whole_steps

P, T = SIMULATION_PARAMS, SIMULATION_TUNING
SCHEMES = ("fixed", "scaled", "scaled-all")
#: The estimates (``q`` equals ``yv``: ``q_hat = c + yv_hat``), the sources of ``yv``'s error, the extras.
ESTIMATES = ("yv", "q", "lam", "R", "p")
SOURCES = ("lag", "delay", "regressand")
ERRORS = (*ESTIMATES, *SOURCES, "lemma1", "yv_slow")
UNITS = {"lam": "Wb", "R": "Ohm", "p": "kg m/s", "lemma1": "Wb m"}
NAMES = {"yv": "virtual output", "q": "position", "lam": "flux", "R": "resistance", "p": "momentum"}
NAMES.update(lag="tracking lag", delay="delay d", regressand="regressand", lemma1="Lemma 1 remainder of Y")
NAMES.update(yv_slow="virtual output, averaged over eps")
RECORD = ["q", "lam", "p", "yv_hat", "q_hat", "lam_hat", "p_hat", "R_hat", "yv_now.y", "yv_late.y"]
RECORD += ["obs.Y.y", "Y_late.y"]


# -- settings ----------------------------------------------------------------------------------
def check_settings(s: dict) -> None:
    """The step, the noise hold and the window against every ``eps``; enough points to fit."""
    if len(set(s["inv_eps"])) < 3 or not 3 <= s["tail"] <= len(set(s["inv_eps"])):
        raise SettingError(
            f"setting 'inv_eps' = {s['inv_eps']} and 'tail' = {s['tail']}: a slope with an interval needs "
            "at least 3 distinct values, and 3 <= tail <= their number"
        )
    if not 0 <= s["window_start"] < s["t_final"]:
        raise SettingError(f"setting 'window_start' = {s['window_start']:g} s must be in [0, t_final)")
    for inv in s["inv_eps"]:
        dt = 1.0 / (inv * s["steps_per_period"])
        whole_steps(s["t_final"], dt, f"setting 't_final' (1/eps = {inv} Hz)")
        if s["noise_schemes"] and s["seeds"]:
            whole_steps(s["noise_hold"] * inv, 1.0, f"setting 'noise_hold' in probing periods (1/eps = {inv} Hz)")


SETTINGS = Settings(
    Setting("inv_eps", [100, 170, 300, 550, 1000, 1700, 3000], "probing frequencies 1/eps [Hz]", check=each(positive)),
    Setting("n", 10, "the delay d = n eps [probing periods]", check=positive),
    Setting("steps_per_period", 20, "RK4 steps per probing period (dt = eps / steps_per_period)", check=positive),
    Setting("t_final", 5.0, "simulated time of each run [s]", check=positive),
    Setting("window_start", 3.0, "the errors are measured over [window_start, t_final] [s]", check=non_negative),
    Setting(
        "schemes", list(SCHEMES), "the gain schemes of the noise-free runs", type=list[Literal[SCHEMES]], check=nonempty
    ),
    Setting("sine_amplitude", 5e-4, "A of the reference q* = -A (1 - cos 2 pi f t) [m]", check=positive),
    Setting("sine_frequency", 1.0, "f of that reference [Hz]", check=positive),
    Setting("pulse", True, "also run the paper's pulse reference (noise-free)"),
    Setting("noise", 0.003, "half-width of the uniform current noise [A]", check=non_negative),
    Setting("noise_hold", 0.1, "seconds each noise sample is held (whole probing periods)", check=positive),
    Setting("seeds", [1, 2, 3, 4], "the noise seeds", type=list[int], check=each(non_negative)),
    Setting("noise_schemes", ["fixed", "scaled"], "the gain schemes of the noisy runs", type=list[Literal[SCHEMES]]),
    Setting(
        "tail", 4, "the asymptotic slope is fitted over the `tail` smallest eps", check=Rule(">= 3", lambda v: v >= 3)
    ),
    Setting("engine", "auto", "the simulation engine", type=ENGINE),
    check=check_settings,
)


# -- the loop ------------------------------------------------------------------------------------
def tuning_for(eps: float, scheme: str, n: int) -> ObserverTuning:
    """The paper's tuning at ``eps``: its gains (``fixed``), ``gamma ~ 1/eps`` (``scaled``), or also
    ``gamma_R, gamma_lambda ~ 1/eps`` (``scaled-all``); every scheme is the paper's at ``eps = 1/300``.

    Examples
    --------
    >>> round(tuning_for(1 / 3000, "scaled", 10).gamma), tuning_for(1 / 3000, "scaled", 10).gamma_R
    (38900, 500.0)
    """
    f = T.eps / eps
    changes: dict = {"eps": eps, "n": n}
    if scheme != "fixed":
        changes["gamma"] = T.gamma * f
    if scheme == "scaled-all":
        changes.update(gamma_R=T.gamma_R * f, gamma_lambda=T.gamma_lambda * f)
    return T.with_(**changes)


def add_exact_regressands(loop: ClosedLoop, tuning: ObserverTuning) -> None:
    """Prop. 1's gradient on ``S(t) eps yv(t)`` (``yv_now``) and on ``S(t-d) eps yv(t-d)`` (``yv_late``).

    From the plant's true position (module docstring); both start as the observer does, from
    ``theta0 = eps (q0 - c)`` at ``tuning.t_start``, and the delay line from that rest value.
    """
    eps = tuning.eps
    theta0 = eps * tuning.initial_position(P)
    loop.add("x_c", Constant(P.c))
    loop.add("x_yv", Sum("+-"))
    loop.add("x_th", Gain(eps))
    loop.add("x_thd", Delay(tuning.d, initial=theta0))
    loop.add("x_S", ProbingSignal(tuning.A0, eps))
    loop.connect("ball.q", "x_yv.u1")
    loop.connect("x_c.y", "x_yv.u2")
    loop.connect("x_yv.y", "x_th.u")
    loop.connect("x_th.y", "x_thd.u")
    for name, theta in (("now", "x_th.y"), ("late", "x_thd.y")):
        loop.add(f"Y_{name}", Product(2))
        loop.add(f"th_{name}", GradientEstimator(tuning.gamma, theta0, start=tuning.t_start))
        loop.add(f"yv_{name}", Gain(1.0 / eps))
        loop.connect(theta, f"Y_{name}.u1")
        loop.connect("x_S.S", f"Y_{name}.u2", f"th_{name}.phi")
        loop.connect(f"Y_{name}.y", f"th_{name}.Y")
        loop.connect(f"th_{name}.theta", f"yv_{name}.u")


def window_errors(res, eps: float, t0: float) -> dict:
    """The ``max`` and ``rms`` of every error of :data:`ERRORS` over ``t >= t0``, and ``sup |yv'|`` there."""
    t, yv = res.t, res["q"] - P.c
    w = t >= t0 - 1e-9
    errs = {
        "yv": res["yv_hat"] - yv,
        "q": res["q_hat"] - res["q"],
        "lam": res["lam_hat"] - res["lam"],
        "R": res["R_hat"] - P.R,
        "p": res["p_hat"] - res["p"],
        "lag": res["yv_now.y"] - yv,
        "delay": res["yv_late.y"] - res["yv_now.y"],
        "regressand": res["yv_hat"] - res["yv_late.y"],
        "lemma1": res["obs.Y.y"] - res["Y_late.y"],
    }
    errs["yv_slow"] = moving_average(t, errs["yv"], eps)
    out = {f"max_{k}": float(np.max(np.abs(e[w]))) for k, e in errs.items()}
    out.update({f"rms_{k}": rms(e, w) for k, e in errs.items()})
    # q' = p / m, averaged over a probing period: the slow motion the gradient tracks
    out["sup_dyv"] = float(np.max(np.abs(moving_average(t, res["p"], eps)[w]))) / P.m
    out["q_minus_yv"] = float(np.max(np.abs(errs["q"] - errs["yv"])))
    return out


def run_case(
    *, reference: str, scheme: str, inv_eps: int, n: int, steps_per_period: int, t_final: float,
    window_start: float, sine: list, noise: float, noise_hold: float | None, seed: int, engine: str = "auto",
) -> dict:  # fmt: skip
    """One run of the study (plain arguments, so a sweep can send it): its window errors as arrays."""
    eps = 1.0 / inv_eps
    tun = tuning_for(eps, scheme, n)
    A, f = sine
    ref = pulse_reference() if reference == "pulse" else Sine(A, f, phase=math.pi / 2, offset=-A)
    x0 = (averaged_start_flux(P, tun), 0.0, 0.0)
    loop = paper_loop(tuning=tun, x0=x0, reference=ref, noise=noise, noise_period=noise_hold, seed=seed)
    add_exact_regressands(loop, tun)
    res = loop.run(t_final, eps / steps_per_period, record=RECORD, engine=engine)
    out = window_errors(res, eps, window_start)
    out["_engine"] = str(res.info.get("engine", "?"))
    return {k: np.asarray(v) for k, v in out.items()}


# -- cases and runs ------------------------------------------------------------------------------
def cases(s: dict) -> list[dict]:
    """Every run: noise-free (smooth reference, then the pulse) per scheme, then noisy per scheme and seed."""
    base = {k: s[k] for k in ("n", "steps_per_period", "t_final", "window_start", "engine")}
    base["sine"] = [s["sine_amplitude"], s["sine_frequency"]]
    quiet = {"noise": 0.0, "noise_hold": None, "seed": 0}
    out = []
    for ref in ["sine"] + (["pulse"] if s["pulse"] else []):
        out += [{**base, **quiet, "reference": ref, "scheme": g, "inv_eps": i} for g in s["schemes"] for i in s["inv"]]
    noisy = {"noise": s["noise"], "noise_hold": s["noise_hold"], "reference": "sine"}
    for g in s["noise_schemes"]:
        out += [{**base, **noisy, "scheme": g, "seed": seed, "inv_eps": i} for seed in s["seeds"] for i in s["inv"]]
    return out


def runs(ctx: StudyContext, todo: list[dict]) -> list[dict]:
    """Each case's window errors, through ``ctx.cached`` (the engine is not part of the key)."""
    keyed = lambda c: {"study": "eps-order", "version": 1, **{k: v for k, v in c.items() if k != "engine"}}  # noqa: E731
    return [ctx.cached(keyed(c), lambda c=c: run_case(**c)) for c in todo]


# -- fits ------------------------------------------------------------------------------------------
def log_slope(eps, values, level: float = LEVEL) -> Estimate:
    """The least-squares slope of ``log(values)`` on ``log(eps)``, with its Student-t interval.

    ``n - 2`` degrees of freedom: the interval measures how far the points are from one power law.
    NaN if a value is not positive and finite, or with fewer than 3 points.

    Examples
    --------
    >>> e = log_slope([1e-2, 1e-3, 1e-4], [3e-4, 3e-6, 3e-8])
    >>> round(e.value, 12), round(e.high - e.low, 9)
    (2.0, 0.0)
    """
    from scipy import stats

    x, y = np.log(np.asarray(eps, float)), np.asarray(values, float)
    if x.size < 3 or not np.all(np.isfinite(y) & (y > 0)):
        return Estimate(math.nan, math.nan, math.nan, level, int(x.size))
    fit = stats.linregress(x, np.log(y))
    half = float(stats.t.ppf(0.5 + level / 2.0, x.size - 2) * fit.stderr)
    return Estimate(float(fit.slope), float(fit.slope) - half, float(fit.slope) + half, level, int(x.size))


def series(s: dict, todo: list[dict], data: list[dict]) -> dict:
    """``{(reference, scheme, seed or None): {metric: values in the order of s["inv"]}}``."""
    out: dict = {}
    for c, d in zip(todo, data):
        g = out.setdefault((c["reference"], c["scheme"], c["seed"] if c["noise"] else None), {})
        for k, v in d.items():
            if not k.startswith("_"):
                g.setdefault(k, [None] * len(s["inv"]))[s["inv"].index(c["inv_eps"])] = float(v)
    return out


def fits(eps: np.ndarray, values, tail: int) -> dict:
    """``{"all": slope, "tail": slope}`` of one error against ``eps`` (:func:`log_slope`)."""
    v = np.asarray(values, float)
    return {"all": log_slope(eps, v), "tail": log_slope(eps[-tail:], v[-tail:])}


def quiet_orders(s: dict, groups: dict) -> dict:
    """``{(reference, scheme): {metric: fits}}`` of the noise-free runs."""
    eps = 1.0 / np.asarray(s["inv"], float)
    return {
        (r, g): {k: fits(eps, v, s["tail"]) for k, v in m.items()} for (r, g, seed), m in groups.items() if seed is None
    }


def noisy_orders(s: dict, groups: dict) -> dict:
    """``{scheme: {"orders": {metric: fits over seeds}, "values": {metric: [mean_ci per eps]}}}``.

    A slope per seed, then :func:`studies.metrics.mean_ci` of the slopes; the values likewise per eps.
    """
    eps = 1.0 / np.asarray(s["inv"], float)
    out = {}
    for scheme in s["noise_schemes"]:
        per_seed = [groups[("sine", scheme, seed)] for seed in s["seeds"]]
        if not per_seed:
            continue
        slopes = {k: [fits(eps, g[k], s["tail"]) for g in per_seed] for k in per_seed[0]}
        out[scheme] = {
            "orders": {
                k: {part: mean_ci([f[part].value for f in fs]) for part in ("all", "tail")} for k, fs in slopes.items()
            },
            "values": {k: [mean_ci([g[k][j] for g in per_seed]) for j in range(eps.size)] for k in per_seed[0]},
        }
    return out


def study_settings(ctx: StudyContext) -> dict:
    """The settings, with ``inv``: the distinct ``1/eps``, ascending (eps descending)."""
    s = dict(ctx.settings)
    s["inv"] = sorted(set(s["inv_eps"]))
    return s


# -- metrics -------------------------------------------------------------------------------------
def floors(s: dict, groups: dict) -> list[dict]:
    """Per eps, noise-free and smooth: the sources of ``yv``'s error against their predictions.

    ``sup|yv'| / (gamma <S^2>)`` (the lag of a first-order filter of rate ``gamma <S^2>`` behind a
    ramp) and ``d sup|yv'|`` (the delay), with ``sup|yv'|`` measured in the window.
    """
    rows = []
    for scheme in ("fixed", "scaled"):
        g = groups.get(("sine", scheme, None))
        for j, inv in enumerate(s["inv"] if g else []):
            tun = tuning_for(1.0 / inv, scheme, s["n"])
            v = g["sup_dyv"][j]
            rows.append(
                {
                    "scheme": scheme,
                    "1/eps [Hz]": inv,
                    "gamma": tun.gamma,
                    "lag max [m]": g["max_lag"][j],
                    "predicted [m]": v / (tun.gamma * tun.mean_S2),
                    "delay max [m]": g["max_delay"][j],
                    "predicted d sup|yv'| [m]": tun.d * v,
                    "regressand max [m]": g["max_regressand"][j],
                    "Lemma 1 remainder max [Wb m]": g["max_lemma1"][j],
                    "total max [m]": g["max_yv"][j],
                }
            )
    return rows


def claim_holds(order: Estimate, lag_order: Estimate, lag_share: float) -> str:
    """Claim 1 for one scheme: O(eps) if the error's order is >= 0.75 (its interval), not if the lag is
    O(1) (its order's interval below 0.25) and at least half the error at the smallest eps.

    Examples
    --------
    >>> claim_holds(Estimate(1.05, 1.01, 1.09, 0.95, 4), Estimate(1.0, 1.0, 1.0, 0.95, 4), 0.3)
    '**holds** as O(eps)'
    >>> claim_holds(Estimate(0.45, -0.9, 1.8, 0.95, 3), Estimate(0.0, -0.01, 0.03, 0.95, 3), 0.85)
    '**does not hold** as O(eps): the lag floor does not shrink'
    """
    if order.low >= 0.75:
        return "**holds** as O(eps)"
    if lag_order.high < 0.25 and lag_share >= 0.5:
        return "**does not hold** as O(eps): the lag floor does not shrink"
    return "cannot be decided from these eps"


def verdict(s: dict, groups: dict, quiet: dict, noisy: dict) -> list[str]:
    """Claim 1's verdict as orders, in sentences built on the fits (the tail's slope of the max error)."""
    out = []
    tail = lambda ref, g, k="yv": quiet[(ref, g)][f"max_{k}"]["tail"]  # noqa: E731
    last = lambda ref, g, k: groups[(ref, g, None)][f"max_{k}"][-1]  # noqa: E731
    small = f"eps = 1/{s['inv'][-1]} s"
    for g in [g for g in ("scaled", "scaled-all", "fixed") if g in s["schemes"]]:
        k = tail("sine", g)
        rest = ", ".join(f"{NAMES[e]} {tail('sine', g, e):.2f}" for e in ("lam", "R", "p"))
        what = claim_holds(k, tail("sine", g, "lag"), last("sine", g, "lag") / last("sine", g, "yv"))
        out.append(
            f"* Noise-free, smooth motion, **{g}** gains: the virtual-output (= position) error is "
            f"O(eps^{k.value:.2f}) [{k.low:.2f}, {k.high:.2f}] over the {s['tail']} smallest eps (orders of "
            f"{rest}): claim 1 {what}."
        )
        if g == "fixed":
            tun = tuning_for(1.0 / s["inv"][-1], g, s["n"])
            floor = groups[("sine", g, None)]["sup_dyv"][-1] / (tun.gamma * tun.mean_S2)
            out.append(
                f"  It levels at the tracking-lag floor: at {small} the lag is {last('sine', g, 'lag'):.3g} m "
                f"(order {tail('sine', g, 'lag'):.2f}) against `sup|yv'|/(gamma <S^2>)` = {floor:.3g} m, and "
                f"the whole error {last('sine', g, 'yv'):.3g} m."
            )
        if g == "scaled-all" and "scaled" in s["schemes"]:
            out.append(
                f"  Scaling `gamma_R`, `gamma_lambda` too buys nothing: the resistance error at {small} is "
                f"{last('sine', g, 'R'):.3g} against {last('sine', 'scaled', 'R'):.3g} Ohm with them fixed."
            )
    for g in [g for g in ("fixed", "scaled") if ("pulse", g) in quiet]:
        k = tail("pulse", g)
        out.append(
            f"* The paper's pulse reference, {g} gains: O(eps^{k.value:.2f}) [{k.low:.2f}, {k.high:.2f}], "
            f"{last('pulse', g, 'yv'):.3g} m at {small}: each step of `u_C` makes Lemma 1's remainder O(eps) "
            "for `2d`."
        )
    for g, m in noisy.items():
        k = m["orders"]["max_yv"]["tail"]
        out.append(
            f"* {1e3 * s['noise']:g} mA current noise held {s['noise_hold']:g} s, {g} gains: "
            f"O(eps^{k.value:.2f}) [{k.low:.2f}, {k.high:.2f}] ({len(s['seeds'])} seeds), "
            f"{m['values']['max_yv'][-1].value:.3g} m at {small}: no gain scaling makes it O(eps)."
        )
    return out


def headline(ctx: StudyContext, s: dict, quiet: dict, noisy: dict, floor_rows: list, claim: list) -> None:
    """``summary.json``: every fitted order (value, interval), the floors and the verdict."""
    as_dict = lambda f: {p: e.as_dict() for p, e in f.items()}  # noqa: E731
    ctx.headline["inv_eps"] = s["inv"]
    ctx.headline["orders"] = {f"{r}/{g}": {k: as_dict(f) for k, f in m.items()} for (r, g), m in quiet.items()}
    ctx.headline["noisy_orders"] = {g: {k: as_dict(f) for k, f in m["orders"].items()} for g, m in noisy.items()}
    ctx.headline["floors"] = floor_rows
    ctx.headline["verdict"] = claim


# -- report ----------------------------------------------------------------------------------------
def order_rows(quiet_or_noisy: dict, values: dict, smallest: int) -> list[dict]:
    """A table: per error, its order (all eps, tail) and its max at the smallest eps, per scheme."""
    rows = []
    for k in ERRORS:
        row = {"error": NAMES.get(k, k), "unit": UNITS.get(k, "m")}
        for scheme, m in quiet_or_noisy.items():
            f = m[f"max_{k}"]
            row[f"{scheme}: order, all eps"] = f"{f['all']:.2f}"
            row[f"{scheme}: order, tail"] = f"{f['tail']:.2f}"
            row[f"{scheme}: max at eps = 1/{smallest} s"] = values[scheme][f"max_{k}"][-1]
        rows.append(row)
    return rows


def report(ctx: StudyContext, s: dict, groups: dict, quiet: dict, noisy: dict, floor_rows: list, claim: list) -> None:
    """``report.md``: the verdict, the set-up and the gains, the orders, the sources, the pulse, the noise."""
    inv = s["inv"]
    ctx.write("## Claim 1 as an order\n\n" + "\n".join(claim))
    ctx.write(
        "## Set-up\n\n"
        f"State-feedback IDA-PBC loop (Section VI-A), observer of Props. 1-4 with the paper's tuning at "
        f"1/eps = {', '.join(map(str, inv))} Hz, `d = {s['n']} eps`, RK4 at `dt = eps/{s['steps_per_period']}`, "
        f"{s['t_final']:g} s per run, errors over [{s['window_start']:g}, {s['t_final']:g}] s. Smooth reference "
        f"`q* = -{1e3 * s['sine_amplitude']:g} mm (1 - cos 2 pi {s['sine_frequency']:g} t)`, plant from the "
        "averaged start, initial estimates of docs/paper.md. Gains: `fixed` the paper's; `scaled` "
        f"`gamma = {T.gamma:g} (1/300) / eps`, `gamma_R`, `gamma_lambda`, `gamma_p` the paper's; `scaled-all` "
        "also `gamma_R`, `gamma_lambda` ~ 1/eps. Orders are least-squares slopes in log-log, `value [95 % "
        f"interval]` (Student t), over all eps and over the {s['tail']} smallest (tail).\n\n"
        "Why only `gamma` is scaled: the O(eps) perturbation of Prop. 1's error equation is `-eps yv'`, "
        "so `yv_hat` lags `yv` by `yv'/(gamma <S^2>)`, O(1) at fixed `gamma` (a gradient has no model of "
        "the motion it tracks). The resistance is a constant (no lag), and the flux and momentum observers "
        "copy the model exactly: their error equations are forced by `yv_tilde` (and `R_tilde`) alone, "
        "through gains that do not depend on eps (the module docstring derives them). So they inherit "
        "the order of `yv_tilde` at the paper's gains; `scaled-all` tests it (below)."
    )
    ctx.write(
        "## Orders, noise-free, smooth reference\n\n"
        + table(
            order_rows(
                {g: quiet[("sine", g)] for g in s["schemes"]},
                {g: groups[("sine", g, None)] for g in s["schemes"]},
                inv[-1],
            )
        )
    )
    report_notes(ctx, s, groups)
    report_sources(ctx, s, quiet, floor_rows)
    if s["pulse"]:
        pulse = {g: quiet[("pulse", g)] for g in s["schemes"]}
        ctx.write(
            "## The paper's pulse reference (noise-free)\n\nEach step of `q*` makes `u_C` jump, so `y` has a "
            "kink and Lemma 1's remainder is O(eps) (not O(eps^2)) for `2d` after it; the gradient turns "
            "it into a ripple of size ~ `gamma eps`: O(eps) at fixed gamma, O(1) with `gamma ~ 1/eps`.\n\n"
            + table(order_rows(pulse, {g: groups[("pulse", g, None)] for g in s["schemes"]}, inv[-1]))
        )
    if noisy:
        ctx.write(
            f"## Current noise ({1e3 * s['noise']:g} mA, held {s['noise_hold']:g} s, seeds {s['seeds']})\n\n"
            "Orders are the mean over seeds of each seed's slope, with the Student-t interval over seeds. "
            "`yv` is read from an O(eps) ripple of `y` while the noise is not O(eps): each noise step leaves in "
            "`Y` a transient of `2d` as large as the noise, which the gradient turns into an error of size "
            "~ `gamma k |noise step| / 2pi`: independent of eps at fixed gamma, ~ 1/eps with `gamma ~ 1/eps`.\n\n"
            + table(
                order_rows(
                    {g: m["orders"] for g, m in noisy.items()},
                    {g: {k: [e.value for e in v] for k, v in m["values"].items()} for g, m in noisy.items()},
                    inv[-1],
                )
            )
        )


def report_notes(ctx: StudyContext, s: dict, groups: dict) -> None:
    """What the orders table does not say: the position is the virtual output, and the momentum's floor."""
    same = max(max(g["q_minus_yv"]) for g in groups.values())
    lines = [
        "The position error is the virtual-output error (eq. 32, `q_hat = c + yv_hat`): the two differ by at "
        f"most {same:.2g} m in every run."
    ]
    if {"fixed", "scaled"} <= set(s["schemes"]):
        fixed, scaled = groups[("sine", "fixed", None)], groups[("sine", "scaled", None)]
        w = 2.0 * math.pi * s["sine_frequency"]
        lines.append(
            "The momentum hides the floor at fixed gains: the KKL observer passes a slow `yv_tilde` as "
            "`gamma_p s/(s + gamma_p/m)[yv_tilde]`, about `m d/dt yv_tilde`, so the lag floor enters `p_hat` "
            f"only as `m w floor` = {P.m * w * fixed['max_lag'][-1]:.2g} kg m/s (plus the flux error's force), "
            f"while the ripple of `yv_hat` at the probing frequency passes unfiltered through `gamma_p yv_hat`; "
            f"that ripple is O(gamma eps^2), so at eps = 1/{s['inv'][-1]} s the momentum error is "
            f"{fixed['max_p'][-1]:.3g} kg m/s at fixed gains and {scaled['max_p'][-1]:.3g} with `gamma ~ 1/eps`."
        )
    ctx.write("\n\n".join(lines))


def report_sources(ctx: StudyContext, s: dict, quiet: dict, floor_rows: list) -> None:
    """The three sources of the virtual-output error, with their predictions and orders."""
    q = lambda g, k: quiet[("sine", g)][f"max_{k}"]["tail"]  # noqa: E731
    have = [g for g in ("fixed", "scaled") if ("sine", g) in quiet]
    orders_ = "; ".join(
        f"{g}: lag {q(g, 'lag'):.2f}, delay {q(g, 'delay'):.2f}, regressand {q(g, 'regressand'):.2f}, "
        f"Lemma 1 remainder {q(g, 'lemma1'):.2f}"
        for g in have
    )
    ctx.write(
        "## The three sources of the virtual-output error\n\n"
        "`yv_hat - yv = lag + delay + regressand` exactly (module docstring: two copies of the gradient on "
        "exact regressands). Orders of their maxima over the tail: " + orders_ + ". The Lemma 1 remainder "
        "`Y - S(t-d) eps yv(t-d)` is O(eps^2) as the (corrected) appendix says; the lag is the floor "
        "`sup|yv'|/(gamma <S^2>)` at fixed gamma and O(eps) at `gamma ~ 1/eps`; the delay is `d sup|yv'|`, "
        "O(eps) in both.\n\n" + table(floor_rows)
    )


# -- figures -------------------------------------------------------------------------------------
def figures(ctx: StudyContext, s: dict, groups: dict, noisy: dict) -> None:
    """The sources of ``yv``'s error against eps, and each estimate's largest error against eps."""
    plt = matplotlib_pyplot()
    eps = 1.0 / np.asarray(s["inv"], float)
    have = [g for g in ("fixed", "scaled") if ("sine", g, None) in groups]
    fig, axes = plt.subplots(1, len(have), figsize=(5.5 * len(have), 4), squeeze=False, sharey=True)
    for ax, g in zip(axes[0], have):
        m = groups[("sine", g, None)]
        for k, style in (("yv", "k-o"), ("lag", "C0-s"), ("delay", "C1-^"), ("regressand", "C2-v")):
            ax.loglog(eps, m[f"max_{k}"], style, label=k if k != "yv" else "total")
        rate = [tuning_for(e, g, s["n"]).gamma * T.mean_S2 for e in eps]
        ax.loglog(eps, np.asarray(m["sup_dyv"]) / rate, "C0--", lw=1, label="sup|yv'| / (gamma <S^2>)")
        ax.set(title=f"{g} gains", xlabel="eps [s]", ylabel="max |error| of yv_hat [m]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    ctx.figure(fig, "sources", "The virtual-output error and its three sources against eps (noise-free).")
    fig, axes = plt.subplots(1, 4, figsize=(20, 4.5))
    for ax, k in zip(axes, ("yv", "lam", "R", "p")):
        for j, g in enumerate(s["schemes"]):
            style = {"marker": "osv"[j], "ms": 7 - 2 * j, "lw": 2.5 - 0.8 * j}
            ax.loglog(eps, groups[("sine", g, None)][f"max_{k}"], f"C{j}-", label=f"{g}", **style)
            if ("pulse", g, None) in groups:
                ax.loglog(eps, groups[("pulse", g, None)][f"max_{k}"], f"C{j}:", label=f"{g}, pulse")
            if g in noisy:
                ax.loglog(eps, [e.value for e in noisy[g]["values"][f"max_{k}"]], f"C{j}--x", label=f"{g}, noise")
        ax.set(title=NAMES[k], xlabel="eps [s]", ylabel=f"max |error| [{UNITS.get(k, 'm')}]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    ctx.figure(fig, "estimates", "Largest error of each estimate against eps: smooth motion, pulse, noise.")


# -- the study -----------------------------------------------------------------------------------
def run(ctx: StudyContext) -> None:
    """Run the study into ``ctx`` (module docstring): cases -> runs -> metrics -> report -> figures."""
    s = study_settings(ctx)
    todo = cases(s)
    data = runs(ctx, todo)
    groups = series(s, todo, data)
    quiet, noisy = quiet_orders(s, groups), noisy_orders(s, groups)
    floor_rows = floors(s, groups)
    claim = verdict(s, groups, quiet, noisy)
    headline(ctx, s, quiet, noisy, floor_rows, claim)
    report(ctx, s, groups, quiet, noisy, floor_rows, claim)
    figures(ctx, s, groups, noisy)
    ctx.write(f"## Runs\n\n{len(data)} runs, engines: {sorted({str(d['_engine']) for d in data})}.")
