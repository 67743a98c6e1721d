"""Study ``baselines``: the adaptive observer against the sliding-window observer, an EKF and a UKF.

The issue's comparison: on the same simulated measurements and seeds, the
paper's new observer (Props. 1-4), the sliding-window observer of the 2018
design (reconstructed, ``docs/baselines.md``) and filterpy's EKF and UKF on the
state augmented with ``R``, noise-free and with the paper's +-3 mA current
noise. Metrics: RMS and steady-state errors of position, flux, momentum and
resistance, time to converge, and the cost per sample of each estimator.

How "the same measurements" is achieved
---------------------------------------
* The plant runs the state-feedback IDA-PBC of Section VI-A, so the plant's
  trajectory does not depend on any estimate, nor on the sensor noise (the
  controller sees the true current): every noise case shares one true
  trajectory, and the error of an estimator in a noisy run minus its error in
  the noise-free run is exactly the part the noise causes ("noise RMS").
* The continuous estimators (adaptive observer ``obs``, the sliding-window
  observer with the true ``R``, ``sw``, and with ``R`` at the common initial
  guess, ``swR0``) run side by side in the compiled loop, fed the same
  ``u.y`` and ``sensor.i_meas`` (``ClosedLoop.add_observer``).
* The Kalman filters are Python-only (interpreted): the loop's ``u`` and
  ``i_meas`` are recorded and replayed into each filter alone by held
  :class:`blocks.playback.Playback` sources at the filter's period. A
  discrete block only sees its inputs at its sample hits, and these are the
  recorded values, so the filter's run is the one it would have had in the
  loop (``tests/studies/test_baselines.py`` checks it bitwise).
* The Kalman estimate at ``t_j`` is its posterior at ``t_j`` (the block
  outputs it from ``t_{j+1}`` on, one sample late; ``kf_align="held"``
  compares that held output instead), held until the next hit.
* Cost: each estimator is replayed alone from recorded measurements and
  timed, minus a replay with no estimator, in this process, on the engine
  named in the table (the best of ``cost_repeats`` runs).

Metrics (all on the loop's grid, decimated by ``store_every``)
--------------------------------------------------------------
* ``rms``: RMS error over ``t >= rms_from`` (default: from the first step of
  the reference on), step transients included.
* ``noise_rms``: RMS of (noisy-run error - noise-free-run error), same window.
* ``ss_mean``, ``ss_std``: over the last ``ss_window`` seconds of each hold
  phase after the first; the mean of the window means and the RMS of the
  window standard deviations.
* ``t_conv``: in the first hold phase ``[0, ref_delay)`` (the plant at rest,
  the estimators started from their initial guesses), the first time after
  which the error, averaged over a trailing ``conv_window``, stays within
  ``bands[quantity]`` until the first step; NaN if it does not get there.
"""

from __future__ import annotations

import gc
import hashlib
import json
import math
import time
from typing import Literal

import numpy as np

from blocks.maglev import SIMULATION_PARAMS, KalmanObserver
from blocks.playback import Playback
from systems import Diagram, SimulationError, simulate
from systems.maglev.loops import REFERENCE_HIGH, ClosedLoop, paper_loop, pulse_reference
from systems.maglev.observer import SIMULATION_TUNING, AdaptiveObserver
from systems.maglev.sliding_window import SLIDING_WINDOW_TUNING, SlidingWindowObserver

from .common import StudyContext, matplotlib_pyplot, table
from .metrics import (
    Estimate,
    after,
    amplitudes,
    convergence_time,
    mean_ci,
    moving_rms,
    peak_frequency,
    ratio_ci,
    ratio_text,
    rms,
    seed_mean,
    steady_state,
    steady_windows,
    window_mask,
    with_interval,
)
from .paper import NOISE_PERIOD, averaged_start_flux, checked_step, loop_mode_hz, noise_period
from .settings import (
    ENGINE,
    Setting,
    SettingError,
    Settings,
    each,
    keys,
    length,
    non_negative,
    nonempty,
    positive,
    whole_steps,
)
from .sweep import Case

#: Bump to invalidate cached runs when the computation changes.
VERSION = 3

QUANTITIES = ("q", "lam", "p", "R")
UNITS = {"q": "m", "lam": "Wb", "p": "kg m/s", "R": "Ohm"}
NAMES = {"q": "position", "lam": "flux", "p": "momentum", "R": "resistance"}
ESTIMATORS = ("adaptive", "sliding", "sliding_R0", "ekf", "ukf")
LABELS = {
    "adaptive": "adaptive (new)",
    "sliding": "sliding window, R true",
    "sliding_R0": "sliding window, R = R0",
    "ekf": "EKF",
    "ukf": "UKF",
}
#: The loop's block name of each continuous estimator.
IN_LOOP = {"adaptive": "obs", "sliding": "sw", "sliding_R0": "swR0"}


# -- settings ----------------------------------------------------------------
def check_settings(s: dict) -> None:
    """The periods against the step, the figure's seed among the seeds."""
    dt = checked_step(s)
    whole_steps(s["horizon"], dt, "setting 'horizon'")
    whole_steps(s["kf_period"], dt, "setting 'kf_period'")
    for period in s["noise_periods"]:
        if period != "step":
            whole_steps(period, dt, f"setting 'noise_periods' (steps_per_period {s['steps_per_period']})")
    if s["noise_periods"] and s["figure_seed"] not in s["seeds"]:
        raise SettingError(
            f"setting 'figure_seed' = {s['figure_seed']}: the figures' seed must be one of seeds {s['seeds']}"
        )
    for engine in s["cost_engines"]:
        whole_steps(s[f"cost_horizon_{engine}"], dt, f"setting 'cost_horizon_{engine}'")


#: The Kalman filters' tuning, shared by the studies that run them (``replay``, ``robustness``).
KALMAN_SETTINGS = (
    Setting(
        "kf_Q_diag",
        [1e-6**2, 1e-8**2, 1e-7**2, 1e-4**2],
        "the Kalman filters' process-noise variances of (lambda, q, p, R) per sample",
        check=(length(4), each(non_negative)),
    ),
    Setting("kf_R_meas", 3e-6, "the Kalman filters' measurement-noise variance [A^2]", check=positive),
    Setting(
        "kf_P0_std",
        [0.01, 1e-3, 1e-3, 1.5],
        "the Kalman filters' initial standard deviations of (lambda, q, p, R)",
        check=(length(4), each(positive)),
    ),
)

SETTINGS = Settings(
    Setting("steps_per_period", 30, "RK4 steps per probing period eps (dt = eps / steps_per_period)", check=positive),
    Setting("horizon", 9.0, "simulated time of each run [s]", check=positive),
    Setting(
        "ref_delay", 1.0, "the reference's first step; the first hold phase, for t_conv, ends there [s]", check=positive
    ),
    Setting("ref_period", 4.0, "the reference's period (each level held half of it) [s]", check=positive),
    Setting("ref_high", REFERENCE_HIGH, "the reference's other level [m] (the first is 0)"),
    Setting(
        "plant_start",
        "averaged",
        "the plant's initial flux: its averaged equilibrium or the paper's",
        type=Literal["averaged", "paper"],
    ),
    Setting("noise", 0.003, "half-width of the uniform current noise of the noisy runs [A]", check=non_negative),
    Setting(
        "noise_periods",
        ["step", SIMULATION_TUNING.eps / 10, 0.1],
        "the noisy measurement sets: seconds each noise sample is held, or 'step' (whole numbers of steps)",
        type=list[NOISE_PERIOD],
        check=each(noise_period),
    ),
    Setting("seeds", [0, 1, 2], "the noise seeds of each noisy set", check=(nonempty, each(non_negative))),
    Setting("estimators", list(ESTIMATORS), "the estimators compared", type=list[Literal[ESTIMATORS]], check=nonempty),
    Setting("q0", 0.0, "every estimator's initial position estimate [m]"),
    Setting("lam0", SIMULATION_PARAMS.flux_eq, "every estimator's initial flux estimate [Wb]"),
    Setting("p0", 0.0, "every estimator's initial momentum estimate [kg m/s]"),
    Setting(
        "R0",
        1.0,
        "the initial resistance estimate, and the sliding window's assumed R in sliding_R0 [Ohm]",
        check=positive,
    ),
    Setting(
        "kf_period",
        SIMULATION_TUNING.eps / 10,
        "the Kalman filters' sample period (a whole number of steps) [s]",
        check=positive,
    ),
    *KALMAN_SETTINGS,
    Setting(
        "kf_align",
        "posterior",
        "compare the Kalman posterior at each hit, or the block's held (one sample late) output",
        type=Literal["posterior", "held"],
    ),
    Setting("store_every", 3, "the errors are kept at every n-th step", check=positive),
    Setting("rms_from", -1.0, "RMS errors from this time on; negative: from ref_delay [s]"),
    Setting(
        "ss_window", 1.0, "length of each steady window: the end of each hold phase after the first [s]", check=positive
    ),
    Setting(
        "conv_window",
        0.05,
        "t_conv: the trailing mean of the error over this long stays in its band [s]",
        check=positive,
    ),
    Setting(
        "bands",
        {"q": 1e-4, "lam": 1e-3, "p": 1e-4, "R": 0.05 * SIMULATION_PARAMS.R},
        "t_conv: the convergence band of each quantity (q [m], lam [Wb], p [kg m/s], R [Ohm])",
        check=(keys(*QUANTITIES), each(positive)),
    ),
    Setting(
        "engine", "compiled", "the engine of the loop runs (the Kalman filters always run interpreted)", type=ENGINE
    ),
    Setting(
        "cost_engines",
        ["compiled", "interpreted"],
        "the engines the cost per sample is measured on",
        type=list[Literal["compiled", "interpreted"]],
    ),
    Setting("cost_horizon_compiled", 9.0, "the compiled cost replays' horizon [s]", check=positive),
    Setting("cost_horizon_interpreted", 0.4, "the interpreted cost replays' horizon [s]", check=positive),
    Setting("cost_repeats", 5, "each cost replay is the best of this many runs", check=positive),
    Setting("figure_seed", 0, "the seed of the noisy runs drawn in the figures", check=non_negative),
    check=check_settings,
)


def _settings(ctx: StudyContext) -> dict:
    s = dict(ctx.settings)
    if s["rms_from"] < 0:  # default: from the first step of the reference on
        s["rms_from"] = s["ref_delay"]
        ctx.used["rms_from"] = s["rms_from"]
    s["dt"] = SIMULATION_TUNING.eps / s["steps_per_period"]
    s["kf_ratio"] = whole_steps(s["kf_period"], s["dt"], "setting 'kf_period'")
    return s


def noise_cases(s: dict) -> list[dict]:
    """The measurement sets: noise-free once, then each noise period with each seed."""
    cases = [{"case": "none", "noise": 0.0, "period": None, "seed": 0}]
    for period in s["noise_periods"]:
        label = _case_label(period, s["dt"])
        T = None if period == "step" else float(period)
        if T is not None:
            whole_steps(T, s["dt"], "setting 'noise_periods'")
        for seed in s["seeds"]:
            cases.append({"case": label, "noise": s["noise"], "period": T, "seed": int(seed)})
    return cases


def _case_label(period, dt: float) -> str:
    if period == "step":
        return f"per step ({1 / dt:.0f} Hz)"
    return f"held {float(period):.4g} s ({1 / float(period):.4g} Hz)"


# -- the runs ----------------------------------------------------------------
def _initial_guesses(s: dict) -> tuple[float, float, float, float]:
    return s["lam0"], s["q0"], s["p0"], s["R0"]


def build_loop(s: dict, case: dict) -> ClosedLoop:
    """The state-feedback loop with the adaptive observer ``obs`` and the two sliding-window observers beside it.

    Parameters
    ----------
    s : dict
        The study settings (initial guesses ``q0``, ``lam0``, ``p0``, ``R0``, ``plant_start``, the reference).
    case : dict
        ``noise`` [A], ``seed``, ``period`` (noise sample period [s], None for every step).

    Returns
    -------
    ClosedLoop
        ``obs`` (adaptive), ``sw`` (sliding window, true R), ``swR0`` (sliding window, R = R0), all fed the
        loop's ``u.y`` and ``sensor.i_meas``.
    """
    P, T = SIMULATION_PARAMS, SIMULATION_TUNING
    makers = estimator_makers(s)
    if s["plant_start"] == "averaged":
        x0 = (averaged_start_flux(P, T), 0.0, 0.0)
    else:
        x0 = (P.flux_eq, 0.0, 0.0)
    ref = pulse_reference(low=0.0, high=s["ref_high"], period=s["ref_period"], delay=s["ref_delay"])
    loop = paper_loop(
        "state-feedback",
        params=P,
        tuning=_tunings(s)[0],
        noise=case["noise"],
        seed=case["seed"],
        noise_period=case["period"],
        reference=ref,
        x0=x0,
        estimator=makers["adaptive"](),
    )
    loop.add_observer("sw", makers["sliding"]())
    loop.add_observer("swR0", makers["sliding_R0"]())
    return loop


def _tunings(s: dict):
    """The adaptive and the sliding-window tunings with the study's initial guesses, and ``R0``."""
    lam0, q0, p0, R0 = _initial_guesses(s)
    tuning = SIMULATION_TUNING.with_(q0=q0, lam0=lam0, p0=p0, R0=R0)
    return tuning, SLIDING_WINDOW_TUNING.with_(q0=q0, lam0=lam0, p0=p0), R0


def estimator_makers(s: dict) -> dict:
    """Estimator name -> a function building it with the study's initial guesses (in the loop and in replays)."""
    P = SIMULATION_PARAMS
    tuning, sw, R0 = _tunings(s)
    return {
        "adaptive": lambda: AdaptiveObserver(P, tuning),
        "sliding": lambda: SlidingWindowObserver(P, sw),
        "sliding_R0": lambda: SlidingWindowObserver(P, sw.with_(R=R0)),
        "ekf": lambda: make_kalman(s, "ekf"),
        "ukf": lambda: make_kalman(s, "ukf"),
    }


def run_loop(s: dict, case: dict, horizon: float | None = None):
    """Run the loop of :func:`build_loop` over ``horizon`` (default ``s["horizon"]``): ``(result, seconds)``."""
    loop = build_loop(s, case)
    record = ["q", "lam", "p", "i", "R", "u", "i_meas", "q_ref"]
    record += [f"{b}.{x}_hat" for b in IN_LOOP.values() for x in QUANTITIES]
    t0 = time.perf_counter()
    res = loop.run(s["horizon"] if horizon is None else horizon, s["dt"], engine=s["engine"], record=record)
    return res, time.perf_counter() - t0


def make_kalman(s: dict, kind: str) -> KalmanObserver:
    """The ``"ekf"`` or ``"ukf"`` of the study: its period, ``Q``, ``R_meas``, ``P0`` and the common initial guesses."""
    return KalmanObserver(
        SIMULATION_PARAMS,
        kind,
        sample_period=s["kf_period"],
        Q=np.asarray(s["kf_Q_diag"], dtype=float),
        R_meas=s["kf_R_meas"],
        x0=_initial_guesses(s),
        P0=np.square(np.asarray(s["kf_P0_std"], dtype=float)),
    )


def replay_diagram(t, u, i, estimator=None, hold: bool = True) -> Diagram:
    """Recorded ``u`` and ``i`` as ``Playback`` sources ``u_rec``, ``i_rec``, feeding ``est`` if given."""
    d = Diagram()
    d.add("u_rec", Playback(t, u, hold=hold))
    d.add("i_rec", Playback(t, i, hold=hold))
    if estimator is not None:
        d.add("est", estimator)
        d.connect("u_rec.y", "est.u")
        d.connect("i_rec.y", "est.i")
    return d


def replay_kalman(s: dict, kind: str, res) -> tuple[dict, float, str]:
    """The filter replayed at its own period on the loop's recorded ``u``, ``i_meas``.

    Returns
    -------
    est : dict
        ``q``, ``lam``, ``p``, ``R``: the block's outputs at its hits ``t_j = j kf_period`` (the output held
        from ``t_j`` is the posterior at ``t_{j-1}``); NaN after a filter failure.
    seconds : float
        Wall time of the replay.
    note : str
        The failure message, or ``""``.
    """
    r = s["kf_ratio"]
    t, u, i = res.t[::r], res["u"][::r], res["i_meas"][::r]
    d = replay_diagram(t, u, i, make_kalman(s, kind))
    rec = [f"est.{x}_hat" for x in QUANTITIES]
    note = ""
    t0 = time.perf_counter()
    try:
        out = simulate(d, s["horizon"], s["kf_period"], engine="interpreted", record=rec)
    except SimulationError as err:  # a UKF whose covariance lost definiteness: keep what it did, say so
        out, note = err.result, str(err)
    seconds = time.perf_counter() - t0
    est = {}
    for x in QUANTITIES:
        v = np.full(t.size, np.nan)
        got = out[f"est.{x}_hat"]
        v[: got.size] = got
        est[x] = v
    return est, seconds, note


def _errors_on_grid(s: dict, res, est_fn) -> dict:
    """Errors (estimate - truth) at every ``store_every``-th loop sample, float32."""
    k = np.arange(0, res.t.size, s["store_every"])
    out = {"t": res.t[k]}
    for x in QUANTITIES:
        out[x] = (est_fn(x, k) - res[x][k]).astype(np.float32)
    return out


#: The loop run of the last measurement set of this process (:func:`measurement_run`): one set in memory.
_LAST_SET: dict = {}


def measurement_run(s: dict, case: dict):
    """:func:`run_loop` of one measurement set, run once per process for the estimators that share it."""
    tag = json.dumps([s, case], sort_keys=True, default=str)
    if tag not in _LAST_SET:
        _LAST_SET.clear()
        _LAST_SET[tag] = run_loop(s, case)
    return _LAST_SET[tag]


def estimator_errors(s: dict, case: dict, name: str) -> dict:
    """One estimator on one measurement set: its errors on the stored grid (the compute of :func:`estimator_case`)."""
    res, loop_seconds = measurement_run(s, case)
    if name in IN_LOOP:
        blk = IN_LOOP[name]
        data = _errors_on_grid(s, res, lambda x, k: res[f"{blk}.{x}_hat"][k])
        data.update(seconds=loop_seconds, engine=res.info["engine"], note="")
    else:
        est, seconds, note = replay_kalman(s, name, res)
        r = s["kf_ratio"]
        # The block's output held from hit j is the posterior at hit j - 1 (the engine's convention).
        # "posterior": compare the posterior at t_j with the truth at t_j, held until the next hit;
        # "held": compare what the block outputs at t, one sample late.
        shift = 1 if s["kf_align"] == "posterior" else 0
        last = est["q"].size - 1  # the posterior of the final hit is never output: its last sample stays late
        data = _errors_on_grid(s, res, lambda x, k: est[x][np.minimum(k // r + shift, last)])
        data.update(seconds=seconds, engine="interpreted", note=note)
    data["truth_digest"] = hashlib.sha256(res["q"].tobytes() + res["lam"].tobytes() + res["p"].tobytes()).hexdigest()
    if case["noise"] == 0.0:
        data["i_true"] = res["i"][:: s["store_every"]]
        data["q_true"] = res["q"][:: s["store_every"]]
        data["lam_true"] = res["lam"][:: s["store_every"]]
        data["q_ref"] = res["q_ref"][:: s["store_every"]]
    return data


def estimator_case(s: dict, case: dict, name: str) -> Case:
    """The :class:`studies.sweep.Case` of one estimator on one measurement set, keyed by every setting it reads."""
    key = {k: v for k, v in s.items() if not k.startswith("cost") and k not in ("figure_seed", "estimators")}
    key.update(case=case, estimator=name, version=VERSION)
    label, group = f"{name}, noise {case['case']}, seed {case['seed']}", f"{case['case']}, seed {case['seed']}"
    return Case(key, estimator_errors, {"s": s, "case": case, "name": name}, label=label, group=group)


def run_sets(ctx: StudyContext, s: dict, cases: list[dict]) -> list[dict]:
    """Every estimator of the study on every measurement set: per set ``{name: stored errors}`` (``ctx.map``).

    The estimators of one set are one group (:class:`studies.sweep.Case`): a worker runs the set's loop once
    for them.
    """
    names = s["estimators"]
    data = ctx.map([estimator_case(s, case, name) for case in cases for name in names])
    return [dict(zip(names, data[j * len(names) : (j + 1) * len(names)])) for j in range(len(cases))]


# -- metrics -----------------------------------------------------------------
def hold_windows(s: dict) -> list[tuple[float, float]]:
    """``[b - ss_window, b)`` for every end ``b`` of a hold phase after the first, ``b <= horizon``."""
    return steady_windows(s["horizon"], s["ref_delay"], s["ref_period"], s["ss_window"])


def metrics(s: dict, data: dict, clean: dict | None) -> dict:
    """The metrics of one estimator on one measurement set (``clean``: the same estimator noise-free).

    ``t_conv`` is NaN when not reached (:func:`studies.metrics.convergence_time`).
    """
    t = data["t"]
    rms_mask = after(t, s["rms_from"])
    out = {}
    for x in QUANTITIES:
        e = np.asarray(data[x], dtype=float)
        m = {"rms": rms(e, rms_mask)}
        m["noise_rms"] = 0.0 if clean is None else rms(e - np.asarray(clean[x], dtype=float), rms_mask)
        m["ss_mean"], m["ss_std"] = steady_state(t, e, hold_windows(s))
        m["t_conv"] = convergence_time(t, e, s["bands"][x], window=s["conv_window"], until=s["ref_delay"])
        out[x] = m
    return out


def mean_over_seeds(per_seed: list[dict]) -> dict:
    """Each metric's mean over the seeds (:func:`studies.metrics.seed_mean`: a ``t_conv`` not reached in one seed
    is not reached)."""
    return {x: {key: seed_mean([d[x][key] for d in per_seed]) for key in per_seed[0][x]} for x in QUANTITIES}


def intervals_over_seeds(per_seed: list[dict]) -> dict:
    """Each metric's 95 % Student-t interval over the seeds (:func:`studies.metrics.mean_ci`), as dicts;
    none (NaN) with one seed, and NaN where a seed's value is (a ``t_conv`` not reached)."""
    return {x: {key: mean_ci([d[x][key] for d in per_seed]).as_dict() for key in per_seed[0][x]} for x in QUANTITIES}


def noise_ratio(per: dict, lab: str, a: str, b: str, x: str) -> Estimate:
    """Estimator ``a``'s noise RMS of ``x`` over ``b``'s on the noisy set ``lab``: the ratio of the means over
    the seeds, with its paired bootstrap interval (:func:`studies.metrics.ratio_ci`, the same seeds)."""
    return ratio_ci([m[x]["noise_rms"] for m in per[(lab, a)]], [m[x]["noise_rms"] for m in per[(lab, b)]])


def collect(s: dict, cases: list[dict], sets: list[dict]) -> dict:
    """The metrics of every estimator on every measurement set, and what the report needs of the runs.

    ``per``: (case label, estimator) -> per-seed metrics; ``clean``: the noise-free data of each
    estimator; ``traces``: the data the figures draw; ``notes``: Kalman failures; ``seconds``: wall
    times per estimator; ``digests``: the true trajectories' digests (one when all cases share it).
    """
    out = {"per": {}, "clean": {}, "traces": {}, "notes": [], "seconds": {}, "digests": set()}
    for case, data in zip(cases, sets):
        for name in s["estimators"]:
            d = data[name]
            if case["noise"] == 0.0:
                out["clean"][name] = d
            m = metrics(s, d, None if case["noise"] == 0.0 else out["clean"][name])
            out["per"].setdefault((case["case"], name), []).append(m)
            if case["seed"] == s["figure_seed"] or case["noise"] == 0.0:
                out["traces"][(case["case"], name)] = d
            note = str(d["note"])
            if note:
                out["notes"].append(f"{name}, {case['case']}, seed {case['seed']}: {note}")
            out["seconds"].setdefault(name, []).append(float(d["seconds"]))
            out["digests"].add(str(d["truth_digest"]))
    return out


def claim_ratios(s: dict, summary: dict, per: dict, labels: list[str]) -> tuple[dict, dict]:
    """The paper's claim per noisy case: noise RMS of the sliding window over the adaptive observer's
    (position, flux, momentum), and the position ratio's range over the seeds; empty without both."""
    if not {"adaptive", "sliding"} <= set(s["estimators"]):
        return {}, {}
    claim = {
        lab: {
            x: summary[lab]["sliding"][x]["noise_rms"] / summary[lab]["adaptive"][x]["noise_rms"]
            for x in "q lam p".split()
        }
        for lab in labels[1:]
    }
    spread = {}
    for lab in labels[1:]:
        r = [a["q"]["noise_rms"] / b["q"]["noise_rms"] for a, b in zip(per[(lab, "sliding")], per[(lab, "adaptive")])]
        spread[lab] = [float(min(r)), float(max(r))]
    return claim, spread


def ratio_intervals(s: dict, per: dict, labels: list[str]) -> tuple[dict, dict]:
    """The intervals of the ratios of :func:`claim_ratios` and :func:`kalman_ratios` (:func:`noise_ratio`), as dicts."""
    est = s["estimators"]
    claim = {}
    if {"adaptive", "sliding"} <= set(est):
        claim = {lab: {x: noise_ratio(per, lab, "sliding", "adaptive", x).as_dict() for x in "q lam p".split()}
                 for lab in labels[1:]}  # fmt: skip
    kal = {
        kf: {lab: {x: noise_ratio(per, lab, "adaptive", kf, x).as_dict() for x in QUANTITIES} for lab in labels[1:]}
        for kf in ("ekf", "ukf")
        if kf in est and "adaptive" in est
    }
    return claim, kal


def kalman_ratios(s: dict, summary: dict, labels: list[str]) -> dict:
    """Per Kalman filter and noisy case: the adaptive observer's noise RMS over the filter's, per quantity."""
    kal = {}
    for kf in ("ekf", "ukf"):
        if kf in s["estimators"] and "adaptive" in s["estimators"]:
            kal[kf] = {
                lab: {
                    x: summary[lab]["adaptive"][x]["noise_rms"] / summary[lab][kf][x]["noise_rms"] for x in QUANTITIES
                }
                for lab in labels[1:]
            }
    return kal


def sliding_R_bias(s: dict, clean: dict) -> dict | None:
    """The sliding window's known R bias, measured against ``lam_hat - lambda = -(R_assumed - R) i lag``
    (noise-free, steady-state windows); None without both sliding windows."""
    if not {"sliding", "sliding_R0"} <= set(s["estimators"]):
        return None
    d0, d1 = clean["sliding"], clean["sliding_R0"]
    diff, i_w = [], []
    for w in hold_windows(s):
        m = window_mask(d0["t"], [w])
        if m.any():
            diff.append(np.mean(np.asarray(d1["lam"][m], float) - np.asarray(d0["lam"][m], float)))
            i_w.append(np.mean(d0["i_true"][m]))
    if not diff:
        return None
    lag = SLIDING_WINDOW_TUNING.lag
    return {
        "measured_Wb": [float(v) for v in diff],
        "predicted_Wb": [float(-(s["R0"] - SIMULATION_PARAMS.R) * i * lag) for i in i_w],
        "R_assumed": s["R0"],
        "R_true": SIMULATION_PARAMS.R,
        "lag_s": lag,
    }


def headline(ctx: StudyContext, s: dict, c: dict, summary: dict, labels: list[str], costs: list[dict]) -> None:
    """The numbers of ``summary.json``."""
    h = ctx.headline
    h["metrics"] = summary
    h["per_seed"] = {f"{lab} | {n}": v for (lab, n), v in c["per"].items()}
    # the plant's trajectory is the same in every noise case (state feedback on true states)
    h["truth_identical_across_noise_cases"] = len(c["digests"]) == 1
    h["cost"] = costs
    h["engines"] = {n: ("interpreted" if n in ("ekf", "ukf") else s["engine"]) for n in s["estimators"]}
    h["wall_seconds_per_run"] = {n: float(np.mean(v)) for n, v in c["seconds"].items()}
    h["kalman_failures"] = c["notes"]
    claim, spread = claim_ratios(s, summary, c["per"], labels)
    if claim:
        h["noise_rms_ratio_sliding_over_adaptive"] = claim
        h["claim_less_noise_sensitive_position"] = {lab: bool(v["q"] > 1.0) for lab, v in claim.items()}
        h["noise_rms_ratio_position_seed_range"] = spread
    h["noise_rms_ratio_adaptive_over_kalman"] = kalman_ratios(s, summary, labels)
    claim_ci, kal_ci = ratio_intervals(s, c["per"], labels)
    if claim:
        h["noise_rms_ratio_sliding_over_adaptive_ci"] = claim_ci
    h["noise_rms_ratio_adaptive_over_kalman_ci"] = kal_ci
    h["metrics_ci"] = {lab: {n: intervals_over_seeds(c["per"][(lab, n)]) for n in s["estimators"]} for lab in labels}
    bias = sliding_R_bias(s, c["clean"])
    if bias:
        h["sliding_R_bias"] = bias
    # why the noise-free signal-injection errors are large after each step: the loop's lightly damped mode
    h["loop_mode_hz"] = loop_mode_hz()
    if "lam_true" in c["clean"].get("adaptive", {}):
        d = c["clean"]["adaptive"]
        freqs = [h["loop_mode_hz"], 1.0 / SIMULATION_TUNING.eps]
        a_mode, a_probe = amplitudes(d["t"], d["lam_true"], freqs, s["ref_delay"], s["ref_delay"] + 0.5)
        h["flux_after_first_step_Wb"] = {"loop_mode": a_mode, "probing": a_probe}
    h["clean_position_error_peak_hz"] = {
        n: peak_frequency(c["clean"][n]["t"], c["clean"][n]["q"], s["rms_from"])
        for n in ("adaptive", "sliding")
        if n in s["estimators"]
    }


# -- cost --------------------------------------------------------------------
def _run_time(diagram: Diagram, t_final: float, dt: float, engine: str) -> float:
    # as timeit does: no garbage collection inside the timing, so one run does not pay for another's garbage
    gc.collect()
    gc.disable()
    try:
        t0 = time.perf_counter()
        simulate(diagram, t_final, dt, engine=engine, record=["u_rec.y"])
        return time.perf_counter() - t0
    finally:
        gc.enable()


def measure_costs(s: dict, res) -> list[dict]:
    """Seconds per sample of each estimator replayed alone, minus the bare replay, per engine.

    Each replay runs over the cost horizon and a quarter of it: the slope (time difference over sample
    difference) removes the per-call set-up (schedule, plan, result), which is not a cost per sample.
    The runs are interleaved over ``cost_repeats`` rounds and the fastest of each is kept, so that every
    diagram gets the same chances at a quiet machine.
    """
    makers = estimator_makers(s)
    rows = []
    for engine in s["cost_engines"]:
        horizon = s[f"cost_horizon_{engine}"]
        n = int(round(horizon / s["dt"]))
        jobs = {}  # name -> (diagram, dt, its bare replay's name); "bare@<rate>" are the bare replays
        for name in s["estimators"]:
            kalman = name in ("ekf", "ukf")
            if kalman and engine == "compiled":
                continue  # python_only: compiled, its cost is its Python update, the interpreted one's
            dt = s["kf_period"] if kalman else s["dt"]
            r = s["kf_ratio"] if kalman else 1
            # replayed at the estimator's own rate: continuous ones see u, i_meas linearly interpolated
            t, u, i = res.t[: n + 1 : r], res["u"][: n + 1 : r], res["i_meas"][: n + 1 : r]
            bare = f"bare@{r}"
            if bare not in jobs:
                jobs[bare] = (replay_diagram(t, u, i, None, kalman), dt, None)
            jobs[name] = (replay_diagram(t, u, i, makers[name](), kalman), dt, bare)
        if engine == "compiled":  # compile (or load) outside the timing
            for d, dt, _ in jobs.values():
                simulate(d, dt, dt, engine=engine, record=["u_rec.y"])
        best = {(j, h): math.inf for j in jobs for h in (0, 1)}
        for _ in range(s["cost_repeats"]):
            for j, (d, dt, _) in jobs.items():
                for h, frac in ((0, 0.25), (1, 1.0)):
                    best[(j, h)] = min(best[(j, h)], _run_time(d, frac * horizon, dt, engine))

        slope = {}
        for j, (_, dt, _) in jobs.items():
            extra = round(horizon / dt) - round(0.25 * horizon / dt)
            slope[j] = (best[(j, 1)] - best[(j, 0)]) / extra
        for name, (_, dt, bare) in jobs.items():
            if bare is None:
                continue
            per = slope[name] - slope[bare]
            rows.append(
                {
                    "estimator": name,
                    "engine": engine,
                    "rate_hz": 1.0 / dt,
                    "samples": int(round(horizon / dt)),
                    "replay_s": best[(name, 1)],
                    "bare_replay_s": best[(bare, 1)],
                    "us_per_sample": per * 1e6,
                    "ms_per_sim_s": per / dt * 1e3,
                }
            )
    ref = {r["engine"]: r["ms_per_sim_s"] for r in rows if r["estimator"] == "adaptive"}
    for row in rows:
        same = ref.get(row["engine"])
        row["ratio_same_engine"] = row["ms_per_sim_s"] / same if same else math.nan
        row["ratio_to_adaptive_compiled"] = row["ms_per_sim_s"] / ref["compiled"] if "compiled" in ref else math.nan
    return rows


# -- the study ---------------------------------------------------------------
def run(ctx: StudyContext) -> None:
    """Run the study into ``ctx`` (see the module docstring)."""
    s = _settings(ctx)
    t_wall = time.perf_counter()
    cases = noise_cases(s)
    c = collect(s, cases, run_sets(ctx, s, cases))
    labels = list(dict.fromkeys(case["case"] for case in cases))
    summary = {lab: {n: mean_over_seeds(c["per"][(lab, n)]) for n in s["estimators"]} for lab in labels}
    costs = []
    if s["cost_engines"]:
        # replays of the first noisy measurement set, recorded by a loop run (here) just long enough
        cost_case = cases[1] if len(cases) > 1 else cases[0]
        cost_horizon = max(s[f"cost_horizon_{e}"] for e in s["cost_engines"])
        costs = measure_costs(s, run_loop(s, cost_case, cost_horizon)[0])
    headline(ctx, s, c, summary, labels, costs)
    report(ctx, s, summary, labels, costs, c["notes"], time.perf_counter() - t_wall, c["traces"])


# -- report ------------------------------------------------------------------
def _fmt_t(v: float) -> str:
    return "not in phase 1" if not np.isfinite(v) else f"{v:.3f}"


def _t_interval(m: dict, e: dict) -> str:
    """A ``t_conv`` reached in every seed, with its interval (three decimals, as :func:`_fmt_t`)."""
    lo, hi = e["t_conv"]["low"], e["t_conv"]["high"]
    return _fmt_t(m["t_conv"]) + ("" if np.isnan(lo) else f" [{lo:.3f}, {hi:.3f}]")


def report(ctx, s, summary, labels, costs, notes, seconds, traces) -> None:
    """``report.md`` with the figures after the results table."""
    claim = ctx.headline.get("noise_rms_ratio_sliding_over_adaptive", {})
    kal = ctx.headline["noise_rms_ratio_adaptive_over_kalman"]
    report_setup(ctx, s)
    report_results(ctx, s, summary, labels, costs)
    figures(ctx, s, traces, labels)
    report_costs(ctx, s, costs)
    if claim:
        ci = ctx.headline["noise_rms_ratio_sliding_over_adaptive_ci"]
        lines = [
            f"- {lab}: noise RMS of the sliding window / adaptive = "
            + ", ".join(f"{_ratio(ci[lab][x])} ({NAMES[x]})" for x in ("q", "lam", "p"))
            for lab in claim
        ]
        ctx.write(
            "## The paper's claim: less noise sensitivity than the sliding window\n\n"
            + RATIOS
            + "\n\n"
            + "\n".join(lines)
        )
    if kal:
        ci = ctx.headline["noise_rms_ratio_adaptive_over_kalman_ci"]
        lines = [
            f"- {kf.upper()}, {lab}: noise RMS of the adaptive observer / {kf.upper()} = "
            + ", ".join(f"{_ratio(ci[kf][lab][x])} ({NAMES[x]})" for x in QUANTITIES)
            for kf, per in kal.items()
            for lab in per
        ]
        ctx.write("## The Kalman filters\n\n" + RATIOS + "\n\n" + "\n".join(lines))
    if "sliding_R_bias" in ctx.headline:
        b = ctx.headline["sliding_R_bias"]
        ctx.write(
            "## The sliding window's R bias\n\nWith R assumed at R0, the flux of `sliding_R0` minus that of "
            f"`sliding` (noise-free, steady-state windows): measured {[f'{v:.4g}' for v in b['measured_Wb']]} Wb, "
            f"predicted `-(R0 - R) i lag` = {[f'{v:.4g}' for v in b['predicted_Wb']]} Wb "
            f"(lag = w/2 + alpha + 1/gamma = {b['lag_s'] * 1e3:.1f} ms, docs/baselines.md)."
        )
    if notes:
        ctx.write("## Kalman failures\n\n" + "\n".join(f"- {n}" for n in notes))
    findings = [
        *claim_findings(s, summary, labels, claim, ctx.headline),
        *mode_findings(s, summary[labels[0]], ctx.headline),
        *kalman_findings(s, summary, labels, kal, ctx.headline["noise_rms_ratio_adaptive_over_kalman_ci"]),
        *cost_findings(costs),
    ]
    if findings:
        ctx.write("## Findings\n\n" + "\n\n".join(findings))
    ctx.write(f"Study wall time for the runs: {seconds:.0f} s.")


#: How the reports state the intervals of the ratios over seeds.
RATIOS = (
    "Each ratio is that of the means over the seeds, with its 95 % paired bootstrap interval over the seeds "
    "(`studies.metrics.ratio_ci`: the seeds resampled with their pairs, 10000 times) and the number of runs."
)


def _ratio(e: dict, spec: str = ".3g") -> str:
    return ratio_text(Estimate(**e), spec)


def report_setup(ctx, s) -> None:
    P = SIMULATION_PARAMS
    ctx.write(
        "The paper's adaptive observer against the reconstructed sliding-window observer of the 2018 design "
        "and filterpy's EKF and UKF on `(lambda, q - c, p, R)`, on the same measurements: state-feedback "
        f"IDA-PBC (Section VI-A), reference steps of {s['ref_high'] * 1e3:g} mm from t = {s['ref_delay']:g} s, "
        f"period {s['ref_period']:g} s, horizon {s['horizon']:g} s, RK4 at dt = eps/{s['steps_per_period']} = "
        f"{s['dt']:.4g} s. Plant start: {s['plant_start']} "
        + (
            "(`lambda(0) = sqrt(2kmg) - eps A0 / 2 pi`, the averaged equilibrium, so that the start does not "
            "excite the loop's 15.6 Hz mode)."
            if s["plant_start"] == "averaged"
            else "(the paper's `(sqrt(2kmg), 0, 0)`)."
        )
    )
    lam0, q0, p0, R0 = _initial_guesses(s)
    rows = [
        ("initial guesses, all estimators", f"lam0 = {lam0:.5g} Wb, q0 = {q0:g} m, "
         f"p0 = {p0:g} kg m/s, R0 = {R0:g} Ohm (true R = {P.R:g})"),
        ("sliding-window R", f"`sliding`: the true {P.R:g} Ohm (its best case); "
         f"`sliding_R0`: R0 = {R0:g} Ohm (it cannot estimate R)"),
        ("noise", f"uniform +-{s['noise'] * 1e3:g} mA on the current, sample periods "
         f"{s['noise_periods']} ('step' = every integration step), seeds {s['seeds']}"),
        ("Kalman period", f"{s['kf_period']:.4g} s ({1 / s['kf_period']:.0f} Hz), "
         "estimate held between hits (one sample late, the engine's convention)"),
        ("Kalman Q (diagonal, per sample)", str(s["kf_Q_diag"])),
        ("Kalman R_meas", f"{s['kf_R_meas']:g} A^2 (the variance of +-3 mA uniform), the same in every noise case"),
        ("Kalman P0 (standard deviations)", str(s["kf_P0_std"])),
        ("RMS window", f"t >= {s['rms_from']:g} s (step transients included)"),
        ("steady state", f"last {s['ss_window']:g} s of each hold phase after the first"),
        ("convergence", f"trailing {s['conv_window'] * 1e3:g} ms mean of the error within "
         f"{s['bands']} until the first step at {s['ref_delay']:g} s"),
        ("engines", f"loop with the continuous estimators: {s['engine']}; Kalman replays: interpreted (python_only)"),
    ]  # fmt: skip
    ctx.write("## Settings the papers leave open\n\n" + table([{"setting": k, "value": v} for k, v in rows]))


def report_results(ctx, s, summary, labels, costs) -> None:
    rows = []
    cost_map = {(r["estimator"], r["engine"]): r for r in costs}
    ci = ctx.headline["metrics_ci"]
    for x in QUANTITIES:
        for lab in labels:
            for name in s["estimators"]:
                m, e = summary[lab][name][x], ci[lab][name][x]
                c = cost_map.get((name, "compiled")) or cost_map.get((name, "interpreted"))

                def cell(key: str, m=m, e=e) -> str:
                    return with_interval(m[key], e[key]["low"], e[key]["high"], ".3g")

                t_conv = _fmt_t(m["t_conv"])
                rows.append(
                    {
                        "quantity": f"{NAMES[x]} [{UNITS[x]}]",
                        "noise": lab,
                        "estimator": LABELS[name],
                        "RMS": cell("rms"),
                        "noise RMS": cell("noise_rms"),
                        "ss mean": cell("ss_mean"),
                        "ss std": cell("ss_std"),
                        "t_conv [s]": t_conv if not np.isfinite(m["t_conv"]) else _t_interval(m, e),
                        "cost [ms per sim. s]": f"{c['ms_per_sim_s']:.3g} ({c['engine']})" if c else "-",
                    }
                )
    same_truth = ctx.headline["truth_identical_across_noise_cases"]
    ctx.write(
        f"## Results (mean over {len(s['seeds'])} seeds for the noisy cases)\n\n"
        "Each mean over seeds carries its 95 % Student-t confidence interval over the seeds in brackets "
        "(the noise-free case is one run, without one). "
        "`RMS`: over the RMS window; `noise RMS`: RMS of the noisy-run error minus the noise-free error of the "
        "same estimator (the plant trajectory is the same in every case"
        + (", checked bitwise" if same_truth else ", **but it was not: see below**")
        + "), i.e. the part the noise causes; `ss mean`/`ss std`: steady state; `t_conv`: time to converge in the "
        "first hold phase. Cost: measured on the replays below.\n\n" + table(rows, ".3g")
    )


def report_costs(ctx, s, costs) -> None:
    crow = [
        {
            "estimator": LABELS[r["estimator"]],
            "engine": r["engine"],
            "rate [Hz]": f"{r['rate_hz']:.0f}",
            "us per sample": r["us_per_sample"],
            "ms per simulated s": r["ms_per_sim_s"],
            "ratio to adaptive, same engine": r["ratio_same_engine"],
            "ratio to adaptive compiled": r["ratio_to_adaptive_compiled"],
        }
        for r in costs
    ]
    ctx.write(
        "## Cost per sample\n\nEach estimator replayed alone on recorded measurements (the per-step noisy set, "
        f"first seed) over {s.get('cost_horizon_compiled', 0):g} s (compiled) and "
        f"{s.get('cost_horizon_interpreted', 0):g} s (interpreted) and over a quarter of that, the time difference "
        "per sample (which removes the per-run set-up) minus the same for the bare replay; fastest of "
        f"{s['cost_repeats']} interleaved rounds, in this process. A sample is an RK4 step (4 stages) for the continuous "
        "observers (replayed at the loop's step, the measurements interpolated linearly) and one predict+update for "
        "the Kalman filters (replayed at their period, the samples held); `ms per simulated s` puts both on the "
        "same footing. The Kalman filters are `python_only`: interpreted only. The machine is shared: ratios in one "
        "run are more meaningful than absolute times.\n\n" + table(crow, ".3g") + _timing_noise(costs)
    )


def _timing_noise(costs: list[dict]) -> str:
    """The two sliding-window rows time the same diagram structure: their spread shows the timing noise."""
    out = []
    for engine in ("compiled", "interpreted"):
        pair = [r["us_per_sample"] for r in costs if r["engine"] == engine and r["estimator"].startswith("sliding")]
        if len(pair) == 2 and min(pair) > 0:
            out.append(f"{engine} {abs(pair[0] - pair[1]) / min(pair) * 100:.0f} %")
    if not out:
        return ""
    return (
        "\nThe two sliding-window rows are the same diagram (only a parameter differs): their difference ("
        + ", ".join(out)
        + ") is the timing noise of this run on the shared machine; cost differences within it mean nothing.\n"
    )


# -- findings: the conclusions, written from the numbers of this run -----------
def claim_findings(s, summary, labels, claim, head) -> list[str]:
    """The paper's claim against the sliding window, and what the noise period does to both."""
    if not claim:
        return []
    P = SIMULATION_PARAMS
    held = all(v[x] > 1.0 for v in claim.values() for x in ("q", "lam", "p"))
    lo = min(min(v.values()) for v in claim.values())
    hi = max(max(v.values()) for v in claim.values())
    seeds = head.get("noise_rms_ratio_position_seed_range", {})
    fails = [f"{NAMES[x]} with noise {lab} (ratio {v[x]:.2g})" for lab, v in claim.items() for x in v if v[x] <= 1.0]
    out = [
        "**The paper's claim (less noise sensitivity than the sliding-window filter) "
        + ("holds" if held else "does not hold in every case")
        + "**"
        + (f" (it fails for the {'; '.join(fails)})" if fails else "")
        + f" against this reconstruction: the noise-induced RMS error of the sliding window is {lo:.2g} to "
        f"{hi:.2g} times the adaptive observer's (position, flux, momentum; every noise case, each ratio with its "
        "interval above"
        + (", position ratio per seed " + ", ".join(f"{a:.2f}-{b:.2f}" for a, b in seeds.values()) if seeds else "")
        + "). It is a factor, not a qualitative difference: both observers filter the same demodulated "
        f"signal at similar time scales (window {SLIDING_WINDOW_TUNING.window * 1e3:.3g} ms; adaptation rate "
        f"`gamma <S^2>` = {SIMULATION_TUNING.gamma * SIMULATION_TUNING.mean_S2:.3g} /s)."
    ]
    # 10 % of |q - c| at rest
    worst = [lab for lab in labels[1:] if summary[lab]["adaptive"]["q"]["noise_rms"] > 0.1 * (P.c - 0.0)]
    if worst:
        w = worst[0]
        a = summary[w]["adaptive"]
        out.append(
            f"In absolute terms the paper's +-{s['noise'] * 1e3:g} mA is far too much noise for both when it is "
            f"white at the simulation rate ({', '.join(worst)}): with noise `{w}` the adaptive observer's "
            f"position noise RMS is {a['q']['noise_rms'] * 1e3:.2g} mm (|q - c| = {P.c * 1e3:g} mm at rest, "
            f"steps of {abs(s['ref_high']) * 1e3:g} mm), its flux {a['lam']['noise_rms']:.2g} Wb (of "
            f"{P.flux_eq:.3g}) and its resistance {a['R']['noise_rms']:.2g} Ohm (of {P.R:g}): not the "
            "O(eps) accuracy the paper reports. The noise period decides: white noise of period `T` has the "
            "density `noise^2 T / 3` at the probing frequency, where the demodulators look."
        )
    slow = [lab for lab in labels[1:] if lab.startswith("held 0.1 ")]
    if slow:
        a = summary[slow[0]]["adaptive"]
        out.append(
            f"Noise held for 0.1 s (the default sample time of Simulink's Uniform Random Number block, which "
            f"the paper names; whether it kept the default is not said) has spectral nulls at every multiple of "
            f"10 Hz, the probing frequency {1 / SIMULATION_TUNING.eps:.0f} Hz included: the adaptive observer's "
            f"position noise RMS drops to {a['q']['noise_rms'] * 1e3:.2g} mm and its resistance to "
            f"{a['R']['noise_rms']:.2g} Ohm. This is a hypothesis that would reconcile the paper's figures with "
            "its noise level, not a finding about its setup."
        )
    return out


def mode_findings(s, clean, head) -> list[str]:
    """Why the noise-free errors are large: the loop's lightly damped mode."""
    if "adaptive" not in clean:
        return []
    f0, peaks = head.get("loop_mode_hz"), head.get("clean_position_error_peak_hz", {})
    amp = head.get("flux_after_first_step_Wb")
    pk = ", ".join(f"{LABELS[n]} {v:.0f} Hz" for n, v in peaks.items())
    return [
        f"Even noise-free, the signal-injection position estimates have an RMS error of "
        f"{clean['adaptive']['q']['rms'] * 1e3:.2g} mm (adaptive)"
        + (f" and {clean['sliding']['q']['rms'] * 1e3:.2g} mm (sliding window)" if "sliding" in clean else "")
        + f" over the steps, against {s['ss_window']:g}-s steady-state biases of "
        f"{clean['adaptive']['q']['ss_mean'] * 1e6:.0f} um: every reference step excites the IDA-PBC loop's "
        f"lightly damped mode ({f0:.1f} Hz, decaying at 1 /s), whose flux swing"
        + (
            f" (amplitude {amp['loop_mode']:.2g} Wb over the first 0.5 s after the first step) is of the size "
            f"of the probing ripple ({amp['probing']:.2g} Wb)"
            if amp
            else " is of the size of the probing ripple"
        )
        + "; the demodulators turn it into a ripple at the probing frequency +- the mode "
        f"(spectral peak of the error: {pk}) that is still there at the end of each 2-s hold (steady-state std "
        f"{clean['adaptive']['q']['ss_std'] * 1e3:.2g} mm). The paper's gains, not the observers, set this."
    ]


def kalman_findings(s, summary, labels, kal, ci) -> list[str]:
    """The Kalman filters against the adaptive observer (``ci``: the ratios' intervals), and the times to converge."""
    if not kal:
        return []
    P, clean = SIMULATION_PARAMS, summary[labels[0]]
    kf = "ekf" if "ekf" in kal else next(iter(kal))
    per_case, per_ci = kal[kf], ci[kf]
    parts = [
        f"{lab}: {_ratio(per_ci[lab]['q'])} (position), {_ratio(per_ci[lab]['lam'])} (flux), "
        f"{_ratio(per_ci[lab]['R'])} (R)"
        for lab in per_case
        if not lab.startswith("held 0.1 ")
    ]
    text = (
        f"**The Kalman filters** (same model, same measurements) are in another class with white noise: the "
        f"adaptive observer's noise RMS is larger by {'; '.join(parts)}. They use the force balance and the "
        "whole model, which the signal-injection observers do not (docs/baselines.md: they converge with or "
        "without probing)."
    )
    if {"ekf", "ukf"} <= set(s["estimators"]):
        rel = max(
            abs(summary[lab]["ukf"][x]["rms"] - summary[lab]["ekf"][x]["rms"]) / summary[lab]["ekf"][x]["rms"]
            for lab in labels
            for x in QUANTITIES
        )
        text += (
            f" EKF and UKF RMS errors agree within {rel * 100:.2g} % in every case: the sigma points buy nothing here."
        )
    slow = [lab for lab in per_case if lab.startswith("held 0.1 ")]
    if slow:
        v = per_ci[slow[0]]
        sig = s["noise"] / math.sqrt(3.0)
        text += (
            f" With the noise held 0.1 s their advantage shrinks to {_ratio(v['q'], '.2g')} (position) and "
            f"{_ratio(v['lam'], '.2g')} "
            f"(flux): the filter models the noise as white, so a held offset of the current reads as a position "
            f"offset through the force balance, of the order of `(c - q) sigma_i / i` = "
            f"{P.c * sig / P.current_eq(0.0) * 1e3:.2g} mm RMS, while the demodulation at "
            f"{1 / SIMULATION_TUNING.eps:.0f} Hz is nearly blind to it."
        )
    conv = {n: clean[n]["R"]["t_conv"] for n in ("adaptive", "ekf", "ukf") if n in clean}
    return [
        text,
        "Time to converge (noise-free, R from "
        f"{s['R0']:g} to {P.R:g} Ohm, band {s['bands']['R']:.3g} Ohm): "
        + ", ".join(f"{LABELS[n]} {_fmt_t(v)} s" for n, v in conv.items())
        + ".",
    ]


def cost_findings(costs) -> list[str]:
    """The cost of the adaptive observer against the Kalman filters."""
    byname = {(r["estimator"], r["engine"]): r for r in costs}
    if not (("adaptive", "compiled") in byname and ("ekf", "interpreted") in byname):
        return []
    a, e = byname[("adaptive", "compiled")], byname[("ekf", "interpreted")]
    ai, u = byname.get(("adaptive", "interpreted")), byname.get(("ukf", "interpreted"))
    return [
        "Cost (timings, each the best of the rounds above: no interval): the adaptive observer compiled costs "
        f"{a['us_per_sample']:.2g} us per RK4 step; the EKF "
        f"{e['us_per_sample']:.3g} us per update (filterpy, interpreted only), i.e. "
        f"{e['ratio_to_adaptive_compiled']:.3g} times the compiled adaptive observer per simulated second at "
        f"{e['rate_hz']:.0f} Hz"
        + (f" and {e['ratio_same_engine']:.2g} times it when both run interpreted" if ai else "")
        + (f"; the UKF {u['us_per_sample'] / e['us_per_sample']:.2g} times the EKF." if u else ".")
    ]


# -- figures -----------------------------------------------------------------
def figures(ctx: StudyContext, s: dict, traces: dict, case_labels: list[str]) -> None:
    """Per quantity: the moving RMS of each estimator's error, one panel per noise case."""
    plt = matplotlib_pyplot()
    colors = {"adaptive": "C0", "sliding": "C1", "sliding_R0": "C2", "ekf": "C3", "ukf": "C4"}
    # the pairs that coincide (same position for both sliding windows, EKF ~ UKF) stay visible
    styles = {"adaptive": "-", "sliding": "-", "sliding_R0": "--", "ekf": "-", "ukf": "--"}
    win = 0.05
    for x in QUANTITIES:
        fig, axes = plt.subplots(len(case_labels), 1, figsize=(7.5, 2.0 + 1.9 * len(case_labels)), sharex=True)
        axes = np.atleast_1d(axes)
        for ax, label in zip(axes, case_labels):
            low = math.inf
            for name in s["estimators"]:
                d = traces.get((label, name))
                if d is None:
                    continue
                t = d["t"]
                step = max(1, int(round(win / (t[1] - t[0]))) // 10)
                y = moving_rms(t, d[x], win)[::step]
                ax.plot(t[::step], y, lw=0.9, ls=styles[name], color=colors[name], label=LABELS[name])
                settled = y[t[::step] >= 0.2 * s["ref_delay"]]
                if settled.size and np.any(settled > 0):
                    low = min(low, float(np.min(settled[settled > 0])))
            ax.axhline(s["bands"][x], color="k", ls=":", lw=0.8)
            ax.set_yscale("log")
            if np.isfinite(low):  # start-up values near 0 would stretch the log axis over decades of nothing
                ax.set_ylim(bottom=0.5 * low)
            ax.set_title(f"noise: {label}", fontsize=9)
            ax.set_ylabel(f"RMS error [{UNITS[x]}]")
            ax.grid(True, which="major", alpha=0.3)
        axes[0].legend(fontsize=7, ncol=3, loc="upper right")
        axes[-1].set_xlabel("time t [s]")
        fig.suptitle(
            f"{NAMES[x]}: moving RMS ({win * 1e3:.0f} ms) of the estimation error, seed {s['figure_seed']}; "
            f"dotted: convergence band",
            fontsize=9,
        )
        fig.tight_layout()
        zero = " (the sliding window's R error with the true R is 0 and not drawn)" if x == "R" else ""
        ctx.figure(
            fig, f"error_{x}", f"{NAMES[x].capitalize()} estimation error of each estimator, per noise case{zero}"
        )
