"""Study ``kalman-loop``: sensorless control on the EKF's and the UKF's estimates, with and without probing,
beside state feedback, the paper's design and the flux-based scheme (docs/baselines.md, docs/sensorless.md).

Designs, all on the paper's plant (Table I) with the 0 / -1 mm pulse reference (period 4 s):

* state feedback: :class:`blocks.maglev.IntegralStateFeedback` on the true ``(lambda, q, p, R)``;
* the paper's design: certainty-equivalence IDA-PBC on the adaptive observer, its own tuning
  (``A0 = 1 V``, ``eps = 1/300 s``) at ``dt = eps / paper_steps_per_period``;
* the flux-based scheme (``sensorless_loop``, ``A0 = 5 V``, ``eps = 1/100 s``);
* the Kalman loops (``kalman_loop``): the scheme's controller on the held estimates of filterpy's
  EKF or UKF sampled every ``kf_period``, with the scheme's probing or without any; and the EKF
  sampled every ``fast_kf_period`` without probing ("EKF fast"). The UKF and the fast EKF run on some
  scenarios only (``ukf_scenarios``, ``fast_scenarios``), at the middle resistance.

Scenarios, one change each: nominal at every resistance; at the middle one ``k`` and ``m`` off by
``model_error`` in the estimators' and the controllers' model; the coil heating (``R`` rising by
``heating[0]`` with time constant ``heating[1]``, :func:`systems.maglev.kalman_loop.coil_heating`:
state feedback reads the true ``R(t)``); the current noise held over ``coloured_period``; an actuator
delaying the whole voltage, the probing too, by each of ``delays`` (the estimators fed the delayed,
applied voltage); the ball at rest at ``support`` at lift-off (flux ``sqrt(2kmg)``: the plant has no
contact model), the estimators at their levitation defaults or told the support position.

Metrics per run: held or lost (the magnet reached, or below ``lost_below``); tracking RMS over the run
and in the hold windows (the last ``ss_window`` s of each level after the first), the position-estimate
error in the holds, ``R_hat`` against the true ``R`` at the end, the control effort ``u_C`` (probing
excluded). Over seeds: held counts with exact (Clopper-Pearson) binomial intervals, means with Student-t
intervals (:func:`studies.metrics.mean_ci`) over the held runs. Also: the observability Gramian of the
EKF's model along its closed-loop trajectories with and without probing, the filters' claimed standard
deviations over the holds, and the cost per sample of each estimator (measured here, on this machine).

The Kalman blocks are Python-only: compiled runs call them in Python at their sample hits, bitwise as
the interpreted engine. Every run is cached (``ctx.cached``).
"""

from __future__ import annotations

import contextlib
import gc
import math
import time
from dataclasses import replace
from typing import Literal

import numpy as np

from blocks import Delay
from blocks.maglev import IDA_PBC_GAINS, IDAPBC, SIMULATION_PARAMS
from systems import SimulationError, compiler, simulate
from systems.maglev.kalman_loop import coil_heating, kalman_estimator, kalman_loop, observability_gramian
from systems.maglev.loops import ClosedLoop, pulse_reference
from systems.maglev.observer import SIMULATION_TUNING, AdaptiveObserver
from systems.maglev.sensorless import SENSORLESS_TUNING, SensorlessObserver
from systems.maglev.sensorless_loop import sensorless_loop

from .common import StudyContext, matplotlib_pyplot, table
from .metrics import LEVEL, Estimate, error_stats, loss, mean_ci, ratio_ci, rms, steady_windows, window_mask
from .settings import ENGINE, Setting, SettingError, Settings, each, length, nonempty, positive, whole_steps

#: Bump to invalidate the cached runs when what they compute changes.
VERSION = 1
P = SIMULATION_PARAMS
T = SENSORLESS_TUNING
SCENARIOS = ("nominal", "k", "m", "heating", "coloured", "delay", "support", "support_told")
RECORD = ["q", "q_ref", "q_hat", "lam", "p", "R", "R_hat", "u", "u_C", "i_meas"]
#: Design label -> what its run spec sets.
DESIGNS = {
    "state feedback": {"design": "state-feedback"},
    "paper's design": {"design": "paper"},
    "flux scheme": {"design": "scheme"},
    **{
        f"{kind.upper()}, {'probing' if probing else 'no probing'}": {
            "design": "kalman",
            "kind": kind,
            "probing": probing,
        }
        for kind in ("ekf", "ukf")
        for probing in (True, False)
    },
    "EKF fast, no probing": {"design": "kalman", "kind": "ekf", "probing": False, "fast": True},
}
#: The designs run on some scenarios only, at the middle R: design -> the setting that lists them.
RESTRICTED = {
    "UKF, probing": "ukf_scenarios",
    "UKF, no probing": "ukf_scenarios",
    "EKF fast, no probing": "fast_scenarios",
}


def check_settings(s: dict) -> None:
    """The steps against the probing, the filter's period, the delays, the noise and the horizon."""
    dt, dt_paper = s["dt"], SIMULATION_TUNING.eps / s["paper_steps_per_period"]
    for name, tuning, step in (("dt", T, dt), ("paper_steps_per_period", SIMULATION_TUNING, dt_paper)):
        try:
            tuning.check_dt(step)
        except ValueError as err:
            raise SettingError(f"setting {name!r} = {s[name]!r}: {err}") from None
    whole_steps(s["kf_period"], dt, "setting 'kf_period'")
    whole_steps(s["fast_kf_period"], dt, "setting 'fast_kf_period'")
    for tau in s["delays"]:
        whole_steps(tau, dt, "setting 'delays'")
        whole_steps(tau, dt_paper, "setting 'delays' (with paper_steps_per_period)")
    whole_steps(s["t_final"], dt, "setting 't_final'")
    whole_steps(s["t_final"], dt_paper, "setting 't_final' (with paper_steps_per_period)")
    if not s["lost_below"] < s["support"] < P.c:
        raise SettingError(
            f"setting 'support' = {s['support']!r} m: must lie between lost_below = {s['lost_below']!r} m "
            f"and the magnet c = {P.c!r} m"
        )


SETTINGS = Settings(
    Setting("t_final", 5.0, "simulated time of each run [s]", check=positive),
    Setting("dt", 1e-4, "RK4 step of the scheme, state feedback and the Kalman loops [s]", check=positive),
    Setting("noise", 0.003, "half-width of the uniform current noise [A]", check=positive),
    Setting("noise_period", 1e-4, "seconds each noise sample is held (rounded to whole steps)", check=positive),
    Setting("seeds", 3, "noise seeds per case (0 .. seeds - 1)", check=positive),
    Setting(
        "resistances",
        [1.8, 2.52, 3.6],
        "the plant's resistances of the nominal scenario [Ohm]",
        check=(nonempty, each(positive)),
    ),
    Setting("scenarios", list(SCENARIOS), "the scenarios run", type=list[Literal[SCENARIOS]], check=nonempty),
    Setting(
        "ukf_scenarios",
        ["nominal"],
        "the scenarios the UKF loops run on, at the middle R only",
        type=list[Literal[SCENARIOS]],
    ),
    Setting("kf_period", 1e-3, "the Kalman filters' sample period [s]", check=positive),
    Setting("fast_kf_period", 5e-4, "the sample period of the design 'EKF fast' [s]", check=positive),
    Setting(
        "fast_scenarios",
        ["nominal", "delay", "support", "support_told"],
        "the scenarios the design 'EKF fast' runs on, at the middle R only",
        type=list[Literal[SCENARIOS]],
    ),
    Setting("kf_R_meas", 3e-6, "the filters' current-noise variance [A^2] (the uniform 3 mA noise's)", check=positive),
    Setting(
        "model_error", 0.1, "the relative error of k (scenario k) and of m (scenario m) in the models", check=positive
    ),
    Setting(
        "heating",
        [0.3, 2.0],
        "coil heating: the relative rise of R and its time constant [s]",
        check=(length(2), each(positive)),
    ),
    Setting("coloured_period", 0.1, "scenario coloured: seconds each noise sample is held", check=positive),
    Setting("delays", [1e-3, 2e-3], "scenario delay: the actuator delays [s]", check=(nonempty, each(positive))),
    Setting("support", -3e-3, "scenarios support: where the ball rests at t = 0 [m]"),
    Setting("lost_below", -P.c, "a ball below this position is lost [m]"),
    Setting("ss_window", 1.0, "length of each hold window: the end of each level after the first [s]", check=positive),
    Setting("paper_steps_per_period", 300, "RK4 steps per probing period of the paper's design", check=positive),
    Setting(
        "engine", "auto", "the engine of every loop (a Kalman filter runs in Python at its hits in either)", type=ENGINE
    ),
    Setting(
        "gramian_window", 0.1, "the observability Gramian's window from each hold window's start [s]", check=positive
    ),
    Setting("cost_repeats", 3, "each cost measurement is the best of this many", check=positive),
    check=check_settings,
)


# -- cases and runs ----------------------------------------------------------------------------------
def study_settings(ctx: StudyContext) -> dict:
    """The settings and what follows from them: the seeds, the hold windows, the paper's step, the middle R."""
    s = dict(ctx.settings)
    s["seed_list"] = list(range(s["seeds"]))
    s["windows"] = steady_windows(s["t_final"], 1.0, 4.0, s["ss_window"])
    s["dt_paper"] = SIMULATION_TUNING.eps / s["paper_steps_per_period"]
    s["every"] = whole_steps(s["kf_period"], s["dt"], "setting 'kf_period'")  # records on the filter's grid
    s["mid"] = 2.52 if 2.52 in s["resistances"] else s["resistances"][0]
    return s


def scenario_changes(s: dict) -> dict[str, dict]:
    """Label -> ``(scenario name, what its runs' specs set)`` of the scenarios run (module docstring)."""
    e, (rise, tau) = s["model_error"], s["heating"]
    q0 = s["support"]
    named = {
        "nominal": {"nominal": {}},
        "k": {f"k {100 * e:+g} % in the models": {"model": {"k": 1 + e}}},
        "m": {f"m {100 * e:+g} % in the models": {"model": {"m": 1 + e}}},
        "heating": {f"coil heating: R +{100 * rise:g} %, tau {tau:g} s": {"heating": [rise, tau]}},
        "coloured": {f"noise held {s['coloured_period']:g} s": {"noise_period": s["coloured_period"]}},
        "delay": {f"actuator delay {1e3 * d:g} ms": {"delay": d} for d in s["delays"]},
        "support": {f"start at rest at {1e3 * q0:g} mm, estimators at levitation": {"support": q0}},
        "support_told": {f"start at rest at {1e3 * q0:g} mm, estimators told": {"support": q0, "told": True}},
    }
    return {label: (name, change) for name in s["scenarios"] for label, change in named[name].items()}


def cases(s: dict) -> list[dict]:
    """Every run: its ``scenario`` and ``design`` labels and ``spec`` (:func:`build`'s, complete)."""
    out = []
    for label, (name, change) in scenario_changes(s).items():
        for design, base in DESIGNS.items():
            restricted = design in RESTRICTED
            if restricted and name not in s[RESTRICTED[design]]:
                continue
            rs = s["resistances"] if name == "nominal" and not restricted else [s["mid"]]
            for R in rs:
                for seed in s["seed_list"]:
                    step = s["dt_paper"] if base["design"] == "paper" else s["dt"]
                    held = change.get("noise_period", s["noise_period"])
                    spec = {**base, **change, "R": R, "seed": seed, "noise": s["noise"]}
                    spec["noise_period"] = max(1, round(held / step)) * step  # whole steps of the run
                    if base["design"] == "kalman":
                        kf_period = s["fast_kf_period"] if base.get("fast") else s["kf_period"]
                        spec.update(kf_period=kf_period, R_meas=s["kf_R_meas"])
                    out.append({"scenario": label, "design": design, "spec": spec})
    return out


def paper_design(Pr, M, spec: dict, actuator, x0, tuning) -> ClosedLoop:
    """The paper's CE IDA-PBC on its adaptive observer, both on the model ``M``, with an ``actuator``
    (``systems.maglev.loops.paper_loop`` has neither a model nor an actuator argument)."""
    loop = ClosedLoop(Pr, tuning, "sensorless")
    loop.add("ctrl", IDAPBC(M, **IDA_PBC_GAINS))
    loop.assemble(
        x0=x0,
        noise=spec["noise"],
        seed=spec["seed"],
        noise_period=spec["noise_period"],
        reference=pulse_reference(),
        estimator=AdaptiveObserver(M, tuning),
        actuator=actuator,
    )
    loop.connect("ctrl.u", "u.u1")
    loop.connect(loop.exposed_outputs["q_ref"], "ctrl.q_ref")
    feeds = {"lam": "obs.lam_hat", "q": "obs.q_hat", "p": "obs.p_hat", "i": "sensor.i_meas", "R": "obs.R_hat"}
    for port, src in feeds.items():
        loop.connect(src, f"ctrl.{port}")
    return loop


def build(spec: dict) -> ClosedLoop:
    """The loop a run ``spec`` describes (:func:`cases`)."""
    Pr = replace(P, R=spec["R"])
    factors = spec.get("model", {})
    M = replace(Pr, k=Pr.k * factors.get("k", 1.0), m=Pr.m * factors.get("m", 1.0))
    actuator = Delay(spec["delay"], initial=Pr.R * Pr.current_eq(0.0)) if "delay" in spec else None
    x0 = (Pr.flux_eq, spec["support"], 0.0) if "support" in spec else None
    told = {"q0": spec["support"]} if spec.get("told") else {}
    sensor = {"noise": spec["noise"], "seed": spec["seed"], "noise_period": spec["noise_period"]}
    common = {"params": Pr, "model": M, "reference": pulse_reference(), "actuator": actuator, "x0": x0, **sensor}
    if spec["design"] == "paper":
        loop = paper_design(Pr, M, spec, actuator, x0, SIMULATION_TUNING.with_(**told))
    elif spec["design"] == "kalman":
        loop = kalman_loop(
            spec["kind"],
            probing=spec["probing"],
            sample_period=spec["kf_period"],
            tuning=T.with_(**told),
            filter_options={"R_meas": spec["R_meas"]},
            **common,
        )
    else:
        mode = "sensorless" if spec["design"] == "scheme" else "state-feedback"
        loop = sensorless_loop(mode, tuning=T.with_(**told), **common)
    if "heating" in spec:
        coil_heating(loop, *spec["heating"])
    return loop


def simulate_run(spec: dict, t_final: float, dt: float, record: list[str], every: int, engine: str) -> dict:
    """One run's recorded arrays, ``t``, ``_wall_s`` and where it stopped (``_stop_t`` NaN: it did not)."""
    loop = build(spec)
    if engine != "interpreted":  # compile (or load) outside the timing
        with contextlib.suppress(compiler.NotCompilableError):
            compiler.compile_diagram(loop)
    t0 = time.perf_counter()
    try:
        res, stop_t, msg = loop.run(t_final, dt, record=record, record_every=every, engine=engine), math.nan, ""
    except SimulationError as err:
        if err.result is None or len(err.result) == 0:
            raise
        res, stop_t, msg = err.result, float(err.t), str(err)
    out = {"t": res.t, **{name: res[name] for name in record}}
    out.update(_wall_s=time.perf_counter() - t0, _stop_t=stop_t, _stop_msg=msg, _steps=len(res.t) * every)
    return {k: np.asarray(v) for k, v in out.items()}


def run_case(ctx: StudyContext, s: dict, case: dict) -> dict:
    """One run, cached (``ctx.cached``: once per spec and settings), with its :func:`metrics`."""
    spec = case["spec"]
    paper, kalman = spec["design"] == "paper", spec["design"] == "kalman"
    step = s["dt_paper"] if paper else s["dt"]
    every = round(s["every"] * s["dt"] / step)
    record = RECORD + (["obs.std"] if kalman else [])
    args = (s["t_final"], step, record, every, s["engine"])
    key = {"study": "kalman-loop", "version": VERSION, "spec": spec, "run": list(args)}
    data = ctx.cached(key, lambda: simulate_run(spec, *args))
    data = {k: (v.item() if v.ndim == 0 else v) for k, v in data.items()}
    data["_stop_msg"] = str(data["_stop_msg"])
    return {"data": data, "spec": spec, **metrics(data, s["windows"], s["lost_below"])}


# -- metrics -----------------------------------------------------------------------------------------
def metrics(data: dict, windows, lost_below: float) -> dict:
    """Held or lost, tracking and estimate errors [mm], ``R_hat`` and its error at the end [Ohm], ``u_C`` [V].

    The hold-window numbers are NaN for a lost run; ``R_err`` compares ``R_hat`` with the true ``R``
    (``data["R"]``, which a heating coil moves), both averaged over the last 0.5 s.
    """
    t = data["t"]
    t_loss, how = loss(data, lost_below)
    e = data["q"] - data["q_ref"]
    last = t >= t[-1] - 0.5
    out = {
        "held": t_loss is None,
        "how": how,
        "t_loss": math.nan if t_loss is None else t_loss,
        "track_rms": 1e3 * rms(e),
        "uC_rms": rms(data["u_C"]),
        "uC_peak": float(np.max(np.abs(data["u_C"]))),
        "R_end": float(np.mean(data["R_hat"][last])),
        "R_err": float(np.mean(data["R_hat"][last] - data["R"][last])),
        "track_rms_hold": math.nan,
        "q_err_rms_hold": math.nan,
    }
    if t_loss is None:
        hold = window_mask(t, windows)
        out["track_rms_hold"] = 1e3 * error_stats(e, hold)["rms"]
        out["q_err_rms_hold"] = 1e3 * error_stats(data["q_hat"] - data["q"], hold)["rms"]
    return out


def held_interval(k: int, n: int, level: float = LEVEL) -> Estimate:
    """The fraction ``k / n`` of runs held and its exact (Clopper-Pearson) binomial interval.

    Examples
    --------
    >>> e = held_interval(3, 3)
    >>> e.value, round(e.low, 3), e.high
    (1.0, 0.292, 1.0)
    """
    from scipy import stats

    a = 1.0 - level
    low = 0.0 if k == 0 else float(stats.beta.ppf(a / 2, k, n - k + 1))
    high = 1.0 if k == n else float(stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return Estimate(k / n, low, high, level, n)


SUMMARY = {  # column -> (metric, unit) of the tables, each a mean over the held runs
    "hold tracking RMS [mm]": "track_rms_hold",
    "q_hat error RMS in the holds [mm]": "q_err_rms_hold",
    "tracking RMS over the run [mm]": "track_rms",
    "R_hat - R at the end [Ohm] (state feedback: its watching flux observer's)": "R_err",
    "u_C RMS [V]": "uC_rms",
}


def summarize(runs: list[dict]) -> dict:
    """Over the seeds of one scenario, design (and R): held with its interval, and each :data:`SUMMARY` metric
    as :func:`studies.metrics.mean_ci` over the held runs (the track and effort over the run: over all)."""
    held = [r for r in runs if r["held"]]
    out = {"held": held_interval(len(held), len(runs)), "lost_at": [r["t_loss"] for r in runs if not r["held"]]}
    for metric in SUMMARY.values():
        out[metric] = mean_ci([r[metric] for r in held]) if held else Estimate(math.nan, math.nan, math.nan, LEVEL, 0)
    out["uC_peak"] = max(r["uC_peak"] for r in runs)
    return out


def group(results: list[dict], todo: list[dict]) -> dict:
    """``(scenario with its R, design) -> the runs over the seeds``."""
    by: dict = {}
    for case, r in zip(todo, results):
        scen = case["scenario"] + (f", R = {case['spec']['R']:g}" if case["scenario"] == "nominal" else "")
        by.setdefault((scen, case["design"]), []).append(r)
    return by


# -- observability and cost --------------------------------------------------------------------------
def gramians(s: dict, by: dict) -> list[dict]:
    """The scaled Gramian's eigenvalues along each EKF/UKF loop's nominal trajectory (seed 0, middle R),
    over ``gramian_window`` from the start of each hold window: the mean of their logs per design."""
    rows = []
    for (scen, design), runs in by.items():
        r = runs[0]
        nominal = scen == f"nominal, R = {s['mid']:g}" and r["spec"]["design"] == "kalman"
        if not (nominal and r["held"] and r["spec"]["kf_period"] == s["kf_period"]):  # records on its samples
            continue
        d, spec = r["data"], r["spec"]
        kf = kalman_estimator(P, spec["kind"], spec["kf_period"], R_meas=spec["R_meas"]).blocks["kf"]
        logs = []
        for a, _ in s["windows"]:
            m = window_mask(d["t"], [(a, a + s["gramian_window"])])
            X = np.stack([d["lam"][m], d["q"][m] - P.c, d["p"][m], d["R"][m]], axis=1)
            if m.sum() >= 2:
                logs.append(np.log10(np.linalg.eigvalsh(observability_gramian(kf, X, d["u"][m]))))
        if not logs:  # no hold window in the run
            continue
        w = 10.0 ** np.mean(logs, axis=0)
        rows.append({"design": design, **{f"eig {j + 1}": w[j] for j in range(4)}})
    return rows


def covariances(s: dict, by: dict) -> list[dict]:
    """The filters' claimed standard deviations over the hold windows (mean over seeds, with intervals), nominal R."""
    rows = []
    for (scen, design), runs in by.items():
        if scen != f"nominal, R = {s['mid']:g}" or runs[0]["spec"]["design"] != "kalman":
            continue
        masks = [(r, window_mask(r["data"]["t"], s["windows"])) for r in runs if r["held"]]
        per = [np.mean(r["data"]["obs.std"][m], axis=0) for r, m in masks if m.any()]
        if not per:  # no held run, or no hold window in the run
            continue
        row = {"design": design}
        for j, (name, scale) in enumerate(
            (("lambda [mWb]", 1e3), ("q [um]", 1e6), ("p [g m/s]", 1e3), ("R [mOhm]", 1e3))
        ):
            row[f"std {name}"] = mean_ci([scale * v[j] for v in per])
        rows.append(row)
    return rows


def _best_time(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        gc.collect()
        gc.disable()  # as timeit does: no run pays for another's garbage
        try:
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        finally:
            gc.enable()
    return best


def update_cost(kf, u: np.ndarray, i: np.ndarray, repeats: int) -> float:
    """Seconds per update of the Kalman block ``kf`` fed the samples ``u``, ``i``: the Python call the
    interpreted engine makes at each of its hits (best of ``repeats`` passes over all the samples)."""

    def updates():
        x, xn = kf.x0.copy(), np.empty(kf.x0.size)
        for j in range(u.size):
            kf.update(j * kf.sample_period, x, np.array([u[j], i[j]]), kf.p, xn)
            x, xn = xn, x

    return _best_time(updates, repeats) / u.size


def step_cost(estimator, t: np.ndarray, u: np.ndarray, i: np.ndarray, dt: float, repeats: int) -> float:
    """Seconds per compiled RK4 step of ``estimator`` replayed on ``u``, ``i`` (linearly interpolated), minus
    the bare replay's: the slope between a quarter of the horizon and all of it removes the set-up."""
    from .baselines import replay_diagram

    horizon = whole_steps(float(t[-1]), dt, "the cost replay") * dt
    slopes = []
    for est in (None, estimator):
        diagram = replay_diagram(t, u, i, est, hold=False)
        simulate(diagram, dt, dt, engine="compiled", record=["u_rec.y"])  # compile outside the timing
        short, full = (
            _best_time(lambda h=h, d=diagram: simulate(d, h, dt, engine="compiled", record=["u_rec.y"]), repeats)
            for h in (horizon / 4, horizon)
        )
        slopes.append((full - short) / (0.75 * horizon / dt))
    return slopes[1] - slopes[0]


def costs(s: dict, run: dict) -> list[dict]:
    """Wall time per sample of each filter's update and of the flux-based observer's compiled step, on the
    measurements of ``run`` (a nominal Kalman loop's, recorded at the filter's samples)."""
    d = run["data"]
    rows = []
    for kind in ("ekf", "ukf"):
        kf = kalman_estimator(P, kind, s["kf_period"], R_meas=s["kf_R_meas"]).blocks["kf"]
        per = update_cost(kf, d["u"], d["i_meas"], s["cost_repeats"])
        rows.append(
            {"estimator": f"{kind.upper()} update (filterpy, Python)", "rate [Hz]": 1 / s["kf_period"], "s": per}
        )
    per = step_cost(SensorlessObserver(P, T), d["t"], d["u"], d["i_meas"], s["dt"], s["cost_repeats"])
    rows.append({"estimator": "flux-based observer step (compiled, RK4)", "rate [Hz]": 1 / s["dt"], "s": per})
    for row in rows:
        sec = row.pop("s")
        row["us per sample"] = 1e6 * sec
        row["ms per simulated s"] = 1e3 * sec * row["rate [Hz]"]
    return rows


# -- the study ---------------------------------------------------------------------------------------
def run(ctx: StudyContext) -> None:
    """Run the study into ``ctx`` (see the module docstring)."""
    s = study_settings(ctx)
    todo = cases(s)
    results = [run_case(ctx, s, c) for c in todo]
    by = group(results, todo)
    summary = {key: summarize(runs) for key, runs in by.items()}
    scenarios = list(dict.fromkeys(scen for scen, _ in by))
    gram, cov = gramians(s, by), covariances(s, by)
    ekf_nominal = by.get((f"nominal, R = {s['mid']:g}", "EKF, no probing"))
    cost = costs(s, ekf_nominal[0]) if ekf_nominal else []
    steps = per_step(results)
    report_intro(ctx, s, todo)
    report_tables(ctx, scenarios, summary)
    report_verdict(ctx, s, by, summary, scenarios)
    report_observability(ctx, s, gram, cov)
    report_costs(ctx, cost, steps)
    ctx.headline.update(
        held={
            f"{scen} | {design}": f"{round(e['held'].value * e['held'].n)}/{e['held'].n}"
            for (scen, design), e in summary.items()
        },
        hold_tracking_mm={f"{scen} | {design}": e["track_rms_hold"].value for (scen, design), e in summary.items()},
        gramian=gram,
        covariance=[{k: (v.value if isinstance(v, Estimate) else v) for k, v in row.items()} for row in cov],
        cost=cost,
        loop_step_us=steps,
    )
    figures(ctx, s, by)


def per_step(results: list[dict]) -> dict:
    """Wall time per integration step of each design's runs [us], the median over its runs (compilation excluded)."""
    walls: dict = {}
    for r in results:
        d = r["data"]
        walls.setdefault(r["spec"]["design"] + ("" if "kind" not in r["spec"] else f" {r['spec']['kind']}"), []).append(
            d["_wall_s"] / max(1, d["_steps"])
        )
    return {name: 1e6 * float(np.median(v)) for name, v in walls.items()}


def _cell(e: Estimate, spec: str = ".3g") -> str:
    return "-" if e.n == 0 or math.isnan(e.value) else (format(e.value, spec) if math.isnan(e.low) else format(e, spec))


def _held_cell(e: dict) -> str:
    h = e["held"]
    text = f"{round(h.value * h.n)}/{h.n} [{h.low:.2f}, {h.high:.2f}]"
    if e["lost_at"]:
        text += f", lost at {min(e['lost_at']):.3g}-{max(e['lost_at']):.3g} s"
    return text


def report_intro(ctx: StudyContext, s: dict, todo: list[dict]) -> None:
    ctx.write(
        f"Plant: Table I (simulation). {s['t_final']:g} s runs at dt = {s['dt']:g} s (the paper's design at "
        f"eps/{s['paper_steps_per_period']}), the 0 / -1 mm pulse reference of period 4 s, current noise uniform "
        f"+-{1e3 * s['noise']:g} mA held {1e3 * s['noise_period']:g} ms, seeds {s['seed_list']}; {len(todo)} runs. "
        f"Hold windows {s['windows']} s. Lost: the magnet reached or the ball below {1e3 * s['lost_below']:g} mm.\n\n"
        f"Kalman loops: the flux scheme's controller (integral state feedback, poles -60, -60, -60, -40) on the "
        f"held estimates of filterpy's EKF or UKF sampled every {1e3 * s['kf_period']:g} ms (one sample late), "
        f"R_meas = {s['kf_R_meas']:g} A^2, started at the scheme's guesses (lam*, q = 0, p = 0, R = {T.R0:g} Ohm); "
        f"probing A0 = {T.A0:g} V at {1 / T.eps:g} Hz, or none. 'EKF fast': the EKF every "
        f"{1e3 * s['fast_kf_period']:g} ms, without probing. The UKF runs on {s['ukf_scenarios']}, the fast EKF on "
        f"{s['fast_scenarios']}, at R = {s['mid']:g} Ohm only (settings `ukf_scenarios`, `fast_scenarios`: "
        "interpreted runs cost).\n\n"
        "Intervals: held counts with the exact (Clopper-Pearson) 95 % binomial interval of the rate; means "
        "over the held seeds with the Student-t 95 % interval (`studies.metrics.mean_ci`). Blank (-): not run, "
        "or no run held.\n"
    )


def report_tables(ctx: StudyContext, scenarios: list[str], summary: dict) -> None:
    def grid(cell) -> str:
        rows = []
        for scen in scenarios:
            row = {"scenario": scen}
            for design in DESIGNS:
                e = summary.get((scen, design))
                row[design] = "-" if e is None else cell(e)
            rows.append(row)
        return table(rows)

    ctx.write("## 1. Held (runs held / runs, the rate's 95 % interval)\n\n" + grid(_held_cell))
    for j, (title, metric) in enumerate(SUMMARY.items(), start=2):
        ctx.write(
            f"## {j}. {title}, mean over the held seeds [95 % interval]\n\n" + grid(lambda e, m=metric: _cell(e[m]))
        )
    ctx.write(f"## {j + 1}. Peak u_C over the seeds [V]\n\n" + grid(lambda e: f"{e['uC_peak']:.3g}"))


def _paired_ratio(a: list[dict], b: list[dict], metric: str) -> Estimate:
    """``mean(a) / mean(b)`` of ``metric`` over the seeds both held (paired by seed), with its bootstrap interval."""
    pairs = [(x[metric], y[metric]) for x, y in zip(a, b) if x["held"] and y["held"]]
    if not pairs:
        return Estimate(math.nan, math.nan, math.nan, LEVEL, 0)
    return ratio_ci([p[0] for p in pairs], [p[1] for p in pairs])


def comparisons(by: dict, scenarios: list[str], kalman: str = "EKF, no probing") -> list[dict]:
    """Per scenario: who held every seed, the ``kalman`` loop's hold tracking over the scheme's, and what
    the probing does to the Kalman loop (its tracking and effort with probing over without)."""
    rows = []
    for scen in scenarios:
        full = {d: all(r["held"] for r in by[(scen, d)]) for d in DESIGNS if (scen, d) in by}
        kal, probed, scheme = by.get((scen, kalman)), by.get((scen, "EKF, probing")), by[(scen, "flux scheme")]
        fast = by.get((scen, "EKF fast, no probing"))
        rows.append(
            {
                "scenario": scen,
                "held every seed": ", ".join(d for d, ok in full.items() if ok) or "none",
                f"{kalman} / scheme, hold tracking": _paired_ratio(kal, scheme, "track_rms_hold") if kal else None,
                "EKF probing / no probing, hold tracking": _paired_ratio(probed, kal, "track_rms_hold")
                if kal and probed
                else None,
                "EKF probing / no probing, u_C RMS": _paired_ratio(probed, kal, "uC_rms") if kal and probed else None,
                "EKF fast / EKF, tracking over the run": _paired_ratio(fast, kal, "track_rms")
                if kal and fast
                else None,
            }
        )
    return rows


def report_verdict(ctx: StudyContext, s: dict, by: dict, summary: dict, scenarios: list[str]) -> None:
    rows = comparisons(by, scenarios)
    ctx.headline["comparisons"] = [
        {k: (v.as_dict() if isinstance(v, Estimate) else v) for k, v in r.items()} for r in rows
    ]

    def holds(design: str) -> list[str]:
        return [
            scen for scen in scenarios if (scen, design) in summary and summary[(scen, design)]["held"].value == 1.0
        ]

    kal, sch = holds("EKF, no probing"), holds("flux scheme")
    ratios = [r["EKF, no probing / scheme, hold tracking"] for r in rows]
    better = [r["scenario"] for r, e in zip(rows, ratios) if e is not None and e.high < 1.0]
    worse = [r["scenario"] for r, e in zip(rows, ratios) if e is not None and e.low > 1.0]
    n = len(scenarios)
    text = (
        "## Verdict (from the tables above)\n\n"
        f"- The EKF loop without probing held every seed in {len(kal)} of {n} scenarios, the flux scheme in "
        f"{len(sch)}, state feedback in {len(holds('state feedback'))}, the paper's design in {len(holds(chr(39).join(['paper', 's design'])))}.\n"
        f"- Held by the EKF loop, not by the scheme: {', '.join(sorted(set(kal) - set(sch))) or 'none'}; "
        f"by the scheme, not by the EKF loop: {', '.join(sorted(set(sch) - set(kal))) or 'none'}.\n"
        f"- Hold tracking of the EKF loop (no probing) over the scheme's, paired by seed, interval below 1 (EKF better): "
        f"{', '.join(better) or 'none'}; above 1 (scheme better): {', '.join(worse) or 'none'}.\n"
        "- The probing adds nothing the Kalman filter needs (section 8, the Gramian and the covariances); "
        "it only adds control effort (the ratio column below).\n"
    )
    cells = [
        {k: (_cell(v) if isinstance(v, Estimate) else ("-" if v is None else v)) for k, v in r.items()} for r in rows
    ]
    ctx.write(
        text
        + "\nRatios: paired by seed over the seeds both held, 95 % bootstrap intervals (`ratio_ci`).\n\n"
        + table(cells)
    )


def report_observability(ctx: StudyContext, s: dict, gram: list[dict], cov: list[dict]) -> None:
    ctx.write(
        "## 8. Observability without probing, in the loop\n\n"
        f"Eigenvalues of the scaled observability Gramian of the filter's model (`observability_gramian`: scales "
        f"lam*, c, 1e-3 kg m/s, R; weighted by 1 / R_meas) along each Kalman loop's own closed-loop trajectory "
        f"(nominal, R = {s['mid']:g} Ohm, seed 0) over {s['gramian_window']:g} s from the start of each hold window, "
        "geometric mean over the windows. An eigenvalue w pins that scaled direction to a standard deviation "
        "1 / sqrt(w) from the window's measurements alone.\n\n"
        + table(gram, ".3g")
        + "\nThe filters' own standard deviations (the square roots of their covariance's diagonal), mean over "
        "the hold windows, then over the held seeds [95 % interval]:\n\n"
        + table([{k: (_cell(v) if isinstance(v, Estimate) else v) for k, v in row.items()} for row in cov])
    )


def report_costs(ctx: StudyContext, cost: list[dict], steps: dict) -> None:
    ctx.write(
        "## 9. Cost per sample of each estimator\n\n"
        "Each filter's update timed alone (best of `cost_repeats`) on the measurements of the nominal EKF loop; "
        "the flux-based observer's compiled RK4 step timed in a replay of the same measurements, minus the bare "
        "replay (the slope between two horizons). Measured in this process, on this machine.\n\n"
        + table(cost, ".3g")
        + "\nWall time per integration step of the whole loop [us], median over each design's runs "
        "(the Kalman loops interpreted, the others on `engine`, compiled outside the timing; cached runs keep "
        "the time of the process that computed them):\n\n"
        + table([{"design": k, "us per step": v} for k, v in steps.items()], ".3g")
    )


def figures(ctx: StudyContext, s: dict, by: dict) -> None:
    """The positions under each design (nominal, and the start from the support), R_hat under coil heating."""
    plt = matplotlib_pyplot()
    panels = [
        (f"nominal, R = {s['mid']:g}", (0.0, s["t_final"])),
        (next((k for k, _ in by if k.startswith("start at rest") and "levitation" in k), None), (0.0, 1.0)),
    ]
    fig, ax = plt.subplots(len(panels), 1, figsize=(9, 7))
    for a, (scen, xlim) in zip(np.atleast_1d(ax), panels):
        for design in (
            "state feedback",
            "paper's design",
            "flux scheme",
            "EKF, probing",
            "EKF, no probing",
            "EKF fast, no probing",
        ):
            if (scen, design) in by:
                d = by[(scen, design)][0]["data"]
                a.plot(d["t"], 1e3 * d["q"], lw=0.8, label=design)
        a.set_xlim(*xlim)
        a.set_ylim(-5.5, 5.5)
        a.set_ylabel("q [mm]")
        a.set_title(str(scen), fontsize=9)
    np.atleast_1d(ax)[0].legend(fontsize=7, loc="upper right")
    np.atleast_1d(ax)[-1].set_xlabel("t [s]")
    ctx.figure(fig, "positions", "Ball position under each design, seed 0 (the magnet at +5 mm).")
    heat = next((k for k, _ in by if k.startswith("coil heating")), None)
    if heat is not None:
        fig, a = plt.subplots(figsize=(9, 3.5))
        for design in ("flux scheme", "EKF, probing", "EKF, no probing"):
            d = by[(heat, design)][0]["data"]
            a.plot(d["t"], d["R_hat"], lw=0.8, label=design)
        a.plot(d["t"], d["R"], "k:", lw=1.0, label="true R(t)")
        a.set_xlabel("t [s]")
        a.set_ylabel("R_hat [Ohm]")
        a.legend(fontsize=7)
        ctx.figure(fig, "heating", f"R_hat as the coil heats ({heat}), seed 0.")
