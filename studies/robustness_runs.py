"""The runs of study ``robustness``: one point of a robustness axis, one seed, one estimator group.

A run is described by a *spec*, plain data: the plant's resistance ``R`` [Ohm], the initial (or, for
the sliding-window observer, assumed) resistance as a fraction ``R0`` of it, the models' factors
``k`` and ``m``, the probing's factors ``A0`` and ``eps`` (of each design's own tuning), the current
noise ``noise`` [A] held ``noise_period`` [s] (None: every step), its ``seed``, and ``heating``
(``[rise, tau]``: the coil's resistance rising by ``rise`` with time constant ``tau``, or None).

Three computations, each a :class:`studies.sweep.Case`'s compute:

* :func:`observers_run`: the paper's state-feedback loop (Section VI-A: the plant does not depend on
  any estimate) with the adaptive observer ``obs`` and the sliding-window observer ``sw`` watching,
  compiled;
* :func:`kalman_run`: the same loop over the Kalman horizon, its measured ``u`` and ``i_meas``
  replayed into filterpy's EKF or UKF at its sample period (interpreted; the posterior at each hit
  compared with the truth there, as in study ``baselines``);
* :func:`sensorless_run`: the flux-based sensorless loop (``sensorless_loop``) closing the loop on
  its own estimates.

Each returns its metrics as scalars and a few decimated traces for the figures.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from blocks.maglev import SIMULATION_PARAMS, BallParams, KalmanObserver
from systems import SimulationError, simulate
from systems.maglev.kalman_loop import coil_heating
from systems.maglev.loops import ClosedLoop, paper_loop, pulse_reference
from systems.maglev.observer import SIMULATION_TUNING, AdaptiveObserver
from systems.maglev.sensorless import SENSORLESS_TUNING
from systems.maglev.sensorless_loop import sensorless_loop
from systems.maglev.sliding_window import SLIDING_WINDOW_TUNING, SlidingWindowObserver

from .baselines import replay_diagram
from .common import warm_up
from .metrics import error_stats, loss, rms, window_mask

__all__ = [
    "NOMINAL",
    "OBSERVERS",
    "plant_and_model",
    "observer_loop",
    "observers_run",
    "kalman_filter",
    "kalman_run",
    "scheme_loop",
    "sensorless_run",
]

#: The nominal point: every axis at its reference value.
NOMINAL = {"R0": 1.0, "k": 1.0, "m": 1.0, "A0": 1.0, "eps": 1.0, "noise": 0.003, "noise_period": None, "heating": None}
#: The continuous observers of the state-feedback loop: label -> block name.
OBSERVERS = {"adaptive": "obs", "sliding": "sw"}
#: Points of the decimated traces kept per run.
TRACE_POINTS = 300


def plant_and_model(spec: dict) -> tuple[BallParams, BallParams]:
    """The plant (Table I with the spec's ``R``) and the estimators' and controllers' model (``k``, ``m`` scaled)."""
    P = replace(SIMULATION_PARAMS, R=spec["R"])
    return P, replace(P, k=P.k * spec["k"], m=P.m * spec["m"])


def observer_loop(spec: dict, ref: list[float]) -> ClosedLoop:
    """The paper's IDA-PBC on the true states, the adaptive observer ``obs`` and the sliding window ``sw``
    watching, both built on the model; ``ref`` = ``[delay, period]`` of the 0 / -1 mm pulse reference."""
    P, M = plant_and_model(spec)
    T = SIMULATION_TUNING.with_(
        A0=SIMULATION_TUNING.A0 * spec["A0"], eps=SIMULATION_TUNING.eps * spec["eps"], R0=spec["R0"] * P.R
    )
    sw = SLIDING_WINDOW_TUNING.with_(A0=T.A0, eps=T.eps, R=spec["R0"] * P.R)
    loop = paper_loop(
        "state-feedback",
        params=P,
        tuning=T,
        noise=spec["noise"],
        seed=spec["seed"],
        noise_period=spec["noise_period"],
        reference=pulse_reference(delay=ref[0], period=ref[1]),
        estimator=AdaptiveObserver(M, T),
    )
    loop.add_observer("sw", SlidingWindowObserver(M, sw))
    if spec["heating"] is not None:
        coil_heating(loop, *spec["heating"])
    return loop


def _trace(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    k = max(1, t.size // TRACE_POINTS)
    return np.asarray(x[::k], dtype=np.float32)


def _estimate_metrics(prefix: str, t, err_q, err_lam, R_hat, R, window: list[float]) -> dict:
    """RMS of the position and flux errors over ``window``, ``R_hat - R`` averaged over its last fifth."""
    m = window_mask(t, [tuple(window)])
    last = window_mask(t, [(window[1] - 0.2 * (window[1] - window[0]), window[1] + 1e-12)])
    ok = bool(m.any() and np.all(np.isfinite(err_q[m])))
    out = {
        f"{prefix}.ok": ok,
        f"{prefix}.q_rms": 1e3 * error_stats(err_q, m)["rms"] if ok else math.nan,
        f"{prefix}.lam_rms": 1e3 * error_stats(err_lam, m)["rms"] if ok else math.nan,
        f"{prefix}.R_err": float(np.mean(R_hat[last] - R[last])) if ok else math.nan,
    }
    return {k: np.asarray(v) for k, v in out.items()}


def _run_loop(loop: ClosedLoop, t_final: float, dt: float, record: list[str], engine: str):
    """``(result, message)``: the run, or what it recorded before a ``SimulationError`` and why it stopped."""
    warm_up(loop, engine)
    try:
        return loop.run(t_final, dt, record=record, engine=engine), ""
    except SimulationError as err:
        if err.result is None or len(err.result) == 0:
            raise
        return err.result, str(err)


def observers_run(spec: dict, run: dict) -> dict:
    """The adaptive and the sliding-window observers on one measurement set (``run``: ``horizon``,
    ``window``, ``ref``, ``steps_per_period``, ``engine``)."""
    dt = SIMULATION_TUNING.eps * spec["eps"] / run["steps_per_period"]
    loop = observer_loop(spec, run["ref"])
    record = ["q", "lam", "R"] + [f"{b}.{x}" for b in OBSERVERS.values() for x in ("q_hat", "lam_hat", "R_hat")]
    res, msg = _run_loop(loop, run["horizon"], dt, record, run["engine"])
    t = res.t
    out = {"t": _trace(t, t), "R": _trace(t, res["R"]), "_stop_msg": np.asarray(msg)}
    for name, b in OBSERVERS.items():
        eq, el = res[f"{b}.q_hat"] - res["q"], res[f"{b}.lam_hat"] - res["lam"]
        out.update(_estimate_metrics(name, t, eq, el, res[f"{b}.R_hat"], res["R"], run["window"]))
        if msg:
            out[f"{name}.ok"] = np.asarray(False)
        out[f"{name}.q_err"] = _trace(t, eq)
        out[f"{name}.R_hat"] = _trace(t, res[f"{b}.R_hat"])
    return out


def kalman_filter(spec: dict, kind: str, filt: dict) -> KalmanObserver:
    """filterpy's ``kind`` filter on the model, started at ``(lam*, 0, 0, R0)``; ``filt``: ``period`` (in
    probing periods), ``Q_diag``, ``R_meas``, ``P0_std``."""
    P, M = plant_and_model(spec)
    return KalmanObserver(
        M,
        kind,
        sample_period=SIMULATION_TUNING.eps * spec["eps"] * filt["period"],
        Q=np.asarray(filt["Q_diag"], dtype=float),
        R_meas=filt["R_meas"],
        x0=(M.flux_eq, 0.0, 0.0, spec["R0"] * P.R),
        P0=np.square(np.asarray(filt["P0_std"], dtype=float)),
    )


def kalman_run(spec: dict, kind: str, run: dict, filt: dict) -> dict:
    """The EKF or UKF replayed on the measurements of :func:`observers_run`'s loop over ``run["kf_horizon"]``.

    The filter's output held from hit ``j`` is its posterior at hit ``j - 1`` (the engine's convention):
    the posterior at ``t_j`` is compared with the truth at ``t_j``. A filter failure (a UKF covariance
    that lost definiteness) keeps what it did; the run is then not ``ok``.
    """
    dt = SIMULATION_TUNING.eps * spec["eps"] / run["steps_per_period"]
    r = round(filt["period"] * run["steps_per_period"])
    loop = observer_loop(spec, run["ref"])
    res, msg = _run_loop(loop, run["kf_horizon"], dt, ["q", "lam", "R", "u", "i_meas"], run["engine"])
    t, kf = res.t[::r], kalman_filter(spec, kind, filt)
    d = replay_diagram(t, res["u"][::r], res["i_meas"][::r], kf)
    rec = [f"est.{x}_hat" for x in ("q", "lam", "R")]
    try:
        out = simulate(d, float(t[-1]), kf.sample_period, engine="interpreted", record=rec)
        note = ""
    except SimulationError as err:
        out, note = err.result, str(err)
    # the posterior at t_j is the output held from t_{j+1}: the last hit's posterior is never output
    est = {x: np.asarray(out[f"est.{x}_hat"])[1:] for x in ("q", "lam", "R")}
    n = est["q"].size
    t, truth = t[:n], {x: res[x][::r][:n] for x in ("q", "lam", "R")}
    eq, el = est["q"] - truth["q"], est["lam"] - truth["lam"]
    data = _estimate_metrics(kind, t, eq, el, est["R"], truth["R"], run["kf_window"])
    if msg or note:
        data[f"{kind}.ok"] = np.asarray(False)
    data.update({"t": _trace(t, t), f"{kind}.q_err": _trace(t, eq), f"{kind}.R_hat": _trace(t, est["R"])})
    data["R"] = _trace(t, truth["R"])
    data["_stop_msg"] = np.asarray(msg or note)
    return data


def scheme_loop(spec: dict) -> ClosedLoop:
    """The flux-based sensorless loop on the model, its probing scaled by the spec's ``A0``, ``eps``."""
    P, M = plant_and_model(spec)
    T = SENSORLESS_TUNING
    T = T.with_(A0=T.A0 * spec["A0"], eps=T.eps * spec["eps"], R0=spec["R0"] * P.R)
    loop = sensorless_loop(
        "sensorless",
        params=P,
        tuning=T,
        model=M,
        noise=spec["noise"],
        seed=spec["seed"],
        noise_period=spec["noise_period"],
        reference=pulse_reference(),
    )
    if spec["heating"] is not None:
        coil_heating(loop, *spec["heating"])
    return loop


def sensorless_run(spec: dict, run: dict) -> dict:
    """The flux-based sensorless loop (``run``: ``t_final``, ``dt``, ``windows``, ``lost_below``,
    ``engine``): held or lost, tracking and estimate errors in the hold windows [mm], ``R_hat - R``."""
    record = ["q", "q_ref", "q_hat", "R", "R_hat", "u_C"]
    res, msg = _run_loop(scheme_loop(spec), run["t_final"], run["dt"], record, run["engine"])
    t = res.t
    data = {name: np.asarray(res[name]) for name in record}
    stop = float(t[-1]) if msg else math.nan
    t_loss, how = loss({"t": t, "q": data["q"], "_stop_t": stop, "_stop_msg": msg}, run["lost_below"])
    held = t_loss is None and t[-1] >= run["t_final"] - 1e-9
    hold = window_mask(t, [tuple(w) for w in run["windows"]])
    e = data["q"] - data["q_ref"]
    last = t >= t[-1] - 0.5
    out = {
        "scheme.held": held,
        "scheme.t_loss": math.nan if t_loss is None else t_loss,
        "scheme.track_rms": 1e3 * error_stats(e, hold)["rms"] if held else math.nan,
        "scheme.q_rms": 1e3 * error_stats(data["q_hat"] - data["q"], hold)["rms"] if held else math.nan,
        "scheme.R_err": float(np.mean(data["R_hat"][last] - data["R"][last])) if held else math.nan,
        "scheme.uC_rms": rms(data["u_C"]),
    }
    out = {k: np.asarray(v) for k, v in out.items()}
    out.update(
        t=_trace(t, t),
        R=_trace(t, data["R"]),
        **{"scheme.track_err": _trace(t, e), "scheme.R_hat": _trace(t, data["R_hat"])},
        _stop_msg=np.asarray(msg or how),
    )
    return out
