"""Study ``replay``: a recording of ``t``, ``u``, ``i`` (and ``q``) through any of the observers, offline.

``python -m studies run replay --set file=PATH --set 'observers=["adaptive","ekf"]'`` reads a CSV
(a header ``t,u,i[,q]``, ``#`` comment lines) or an NPZ (arrays ``t``, ``u``, ``i``, optionally ``q``),
checks it (:func:`studies.recording_file.load_recording`, the checks in :data:`studies.recording_file.CHECKS`), replays the measured voltage and
current into each observer (a case of the sweep runner each) and reports the estimates, and the
position errors where ``q`` was recorded. Without ``file`` it replays the shipped recording
(:mod:`studies.recording`, :data:`studies.recording.SHIPPED`).

How the samples reach the observers (``docs/replay.md``)
---------------------------------------------------------
* The nominal sample period ``T`` is the median of the differences of ``t``, snapped to the nearest
  whole fraction ``eps / N`` of the probing period; each sample gets the nominal index
  ``n_j = round((t_j - t_0) / T)``; gaps in ``n`` are the dropped samples, and the clock's jitter is
  ``t_j - n_j T`` minus its mean.
* Continuous observers (``adaptive``, ``sliding``, ``sliding_R0``): the recorded ``u``, ``i`` are held
  (:class:`blocks.playback.Playback`, ``hold=True``; ``between = "interpolate"``: interpolated linearly,
  ``hold=False``) from their recorded times, on RK4 steps of
  ``dt = T / substeps``. A sample takes effect at the first step at or after its recorded time: late by
  less than ``dt`` (exactly on time where ``t_j`` is a step, as with a clean clock); the report gives
  the mean and largest lateness. Over a dropped sample the last one is held. Their estimates are read
  at the recorded times (linear interpolation between steps).
* Kalman filters (``ekf``, ``ukf``): fixed-period discrete filters, so they take sample ``j`` at their
  hit ``n_j`` (period ``T``): the filter's timing error is the clock's jitter, and at the hit of a
  dropped sample the held previous sample is used again (updated with twice). Its estimate at sample
  ``j`` is its posterior after hit ``n_j``.

The ablation (setting ``ablation``, the shipped recording only): the recording regenerated from the
same noise-free run with each artefact alone, with none and with all but the noise
(:data:`VARIANTS`), each replayed into the ``ablation_observers`` the same way: which artefact costs
what.
"""

from __future__ import annotations

import hashlib
import math
import time
from pathlib import Path
from typing import Literal

import numpy as np

from blocks.maglev import SIMULATION_PARAMS
from blocks.timing import TOL
from systems import SimulationError, simulate
from systems.maglev.observer import SIMULATION_TUNING

from .baselines import KALMAN_SETTINGS, estimator_makers, replay_diagram
from .common import StudyContext, matplotlib_pyplot, table
from .metrics import mean_ci, with_interval
from .recording import SEED, add_artefacts, simulate_truth
from .recording_file import (
    CHECKS,
    Recording,
    RecordingError,
    check_columns,
    load_recording,
    probing_component,
    resolve_file,
    sample_timing,
)
from .settings import ENGINE, Setting, SettingError, Settings, non_negative, nonempty, positive
from .sweep import Case

#: Bump to invalidate cached runs when the computation changes.
VERSION = 1
P, TU = SIMULATION_PARAMS, SIMULATION_TUNING
OBSERVERS = ("adaptive", "sliding", "sliding_R0", "ekf", "ukf")
KALMAN = ("ekf", "ukf")
LABELS = {
    "adaptive": "adaptive (paper)",
    "sliding": "sliding window, R = 2.52",
    "sliding_R0": "sliding window, R = R0",
    "ekf": "EKF",
    "ukf": "UKF",
}
QUANTITIES = ("q", "lam", "p", "R")


# -- settings ----------------------------------------------------------------
def _check(s: dict) -> None:
    try:
        load_recording(resolve_file(s["file"]))
    except RecordingError as err:
        raise SettingError(f"setting 'file' = {s['file']!r}: {err}") from None


SETTINGS = Settings(
    Setting("file", "shipped", "the recording (.csv or .npz with t, u, i[, q]); 'shipped': studies/data/recording.npz"),
    Setting(
        "observers",
        ["adaptive", "sliding", "ekf", "ukf"],
        "the observers replayed ('sliding' assumes the model's R = 2.52 Ohm, 'sliding_R0' assumes R0)",
        type=list[Literal[OBSERVERS]],
        check=nonempty,
    ),
    Setting("substeps", 4, "RK4 steps per nominal sample period for the continuous observers", check=positive),
    Setting(
        "between",
        "hold",
        "the continuous observers' u, i between samples: held (zero-order hold) or interpolated linearly",
        type=Literal["hold", "interpolate"],
    ),
    Setting("t_max", -1.0, "replay only the samples with t <= t_max; negative: all [s]"),
    Setting("rms_from", 0.5, "the error statistics over t >= rms_from [s]", check=non_negative),
    Setting("blocks", 5, "the mean error's interval: Student-t over this many consecutive blocks", check=positive),
    Setting("q0", 0.0, "every observer's initial position estimate [m]"),
    Setting("lam0", P.flux_eq, "every observer's initial flux estimate [Wb]"),
    Setting("p0", 0.0, "every observer's initial momentum estimate [kg m/s]"),
    Setting("R0", 1.0, "the initial resistance estimate [Ohm]", check=positive),
    *KALMAN_SETTINGS,
    Setting("engine", "compiled", "the continuous observers' engine (Kalman filters: interpreted)", type=ENGINE),
    Setting(
        "ablation",
        True,
        "with the shipped recording: also replay it regenerated with each artefact alone, none, all but the noise",
    ),
    Setting(
        "ablation_observers",
        ["adaptive", "sliding", "ekf"],
        "the observers of the ablation",
        type=list[Literal[OBSERVERS]],
        check=nonempty,
    ),
    check=_check,
)


# -- the replays ---------------------------------------------------------------
def file_digest(path: Path) -> str:
    """The SHA-256 of the file's bytes (the cached runs are keyed by it).

    Parameters
    ----------
    path : Path
        The file.

    Returns
    -------
    str
        The hex digest.
    """
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def truncated(rec: Recording, t_max: float) -> Recording:
    """``rec`` up to ``t_max`` (all of it for a negative ``t_max``), its timing recomputed.

    Parameters
    ----------
    rec : Recording
        The checked recording.
    t_max : float
        Last time kept [s].

    Returns
    -------
    Recording
        The shorter recording.
    """
    if t_max < 0 or t_max >= rec.t[-1]:
        return rec
    k = rec.t <= t_max
    t = rec.t[k]
    return Recording(
        rec.path, t, rec.u[k], rec.i[k], None if rec.q is None else rec.q[k], rec.meta, sample_timing(t, TU.eps)
    )


def lateness(t: np.ndarray, dt: float) -> np.ndarray:
    """How late each held sample takes effect on steps of ``dt``: the first step ``k dt >= t_j`` (``reached``).

    Parameters
    ----------
    t : ndarray
        Sample times [s].
    dt : float
        Engine step [s].

    Returns
    -------
    ndarray
        ``k_j dt - t_j`` [s], in ``[0, dt)`` (0 for a sample within the engine's time tolerance of a step).

    Examples
    --------
    >>> lateness(np.array([0.0, 0.25, 0.5]), 0.5).tolist()
    [0.0, 0.25, 0.0]
    """
    k = np.ceil((t - TOL * (1.0 + np.abs(t))) / dt)
    return np.maximum(k * dt - t, 0.0)


def _makers(s: dict, period: float) -> dict:
    return estimator_makers({**s, "kf_period": period})


def replay_observer(s: dict, name: str) -> dict:
    """One observer replayed on the recording of ``s["file"]`` (the compute of :func:`replay_case`).

    Parameters
    ----------
    s : dict
        The study's settings.
    name : str
        One of :data:`OBSERVERS`.

    Returns
    -------
    dict
        ``t`` (the recorded times), ``q``, ``lam``, ``p``, ``R``: the estimates at them; ``seconds``,
        ``engine``, ``note`` (a filter failure: NaN after it).
    """
    return replay_recording(s, truncated(load_recording(resolve_file(s["file"])), s["t_max"]), name)


def replay_recording(s: dict, rec: Recording, name: str) -> dict:
    """One observer replayed on the checked recording ``rec`` (module docstring: how the samples reach it).

    Parameters
    ----------
    s : dict
        The study's settings.
    rec : Recording
        The recording.
    name : str
        One of :data:`OBSERVERS`.

    Returns
    -------
    dict
        As :func:`replay_observer`.
    """
    tm = rec.timing
    T = tm["period"]
    rec_names = [f"est.{x}_hat" for x in QUANTITIES]
    note = ""
    t0 = time.perf_counter()
    if name in KALMAN:
        m = tm["index"] + int(round(tm["offset"] / T))  # the filter's hit of each sample
        d = replay_diagram(m * T, rec.u, rec.i, _makers(s, T)[name](), hold=True)
        steps, dt, engine = int(m[-1]) + 1, T, "interpreted"
    else:
        dt = T / s["substeps"]
        d = replay_diagram(rec.t, rec.u, rec.i, _makers(s, T)[name](), hold=s["between"] == "hold")
        steps, engine = int(math.ceil(rec.t[-1] / dt - TOL)) + 1, s["engine"]
    try:
        out = simulate(d, steps * dt, dt, engine=engine, record=rec_names)
    except SimulationError as err:  # a UKF whose covariance lost definiteness: keep what it did, say so
        out, note = err.result, str(err)
    seconds = time.perf_counter() - t0
    data = {"t": rec.t}
    for x, key in zip(QUANTITIES, rec_names):
        got = np.asarray(out[key], dtype=float)
        if name in KALMAN:  # the output held from hit k + 1 is the posterior after hit k
            full = np.full(steps + 1, np.nan)
            full[: got.size] = got
            data[x] = full[np.minimum(m + 1, steps)]
        else:
            te = np.asarray(out.t, dtype=float)
            data[x] = np.interp(rec.t, te, got, right=np.nan) if got.size else np.full(rec.t.size, np.nan)
    data.update(seconds=seconds, engine=str(out.info.get("engine", engine)), note=note)
    return data


def replay_case(s: dict, name: str) -> Case:
    """The :class:`studies.sweep.Case` of one observer, keyed by the settings it reads and the file's bytes.

    Parameters
    ----------
    s : dict
        The study's settings.
    name : str
        The observer.

    Returns
    -------
    Case
        Its compute is :func:`replay_observer`.
    """
    key = {k: v for k, v in s.items() if k not in ("observers", "rms_from", "blocks", "file", *_ABLATION_ONLY)}
    key.update(observer=name, file_sha256=file_digest(resolve_file(s["file"])), version=VERSION)
    args = {"s": {**s, "file": str(resolve_file(s["file"]))}, "name": name}
    return Case(key, replay_observer, args, label=f"replay {name}")


# -- the ablation: which artefact costs what ---------------------------------------
#: The shipped recording's generator (:func:`studies.recording.add_artefacts`, seed :data:`SEED`) with
#: artefacts switched off.
VARIANTS = {
    "clean": {"noise": 0.0, "drops": 0, "jitter": False, "quantized": False},
    "ADCs only": {"noise": 0.0, "drops": 0, "jitter": False},
    "jitter only": {"noise": 0.0, "drops": 0, "quantized": False},
    "dropped samples only": {"noise": 0.0, "jitter": False, "quantized": False},
    "all but the noise": {"noise": 0.0},
    "noise only": {"drops": 0, "jitter": False, "quantized": False},
}
#: The settings only the ablation reads (not in the main replays' keys).
_ABLATION_ONLY = ("ablation", "ablation_observers")
#: The shipped recording's noise-free run, once per process (:func:`shipped_truth`).
_TRUTH: dict = {}


def shipped_truth() -> dict:
    """:func:`studies.recording.simulate_truth` with the shipped recording's defaults, run once per process.

    Returns
    -------
    dict
        The loop's signals at every step.
    """
    if not _TRUTH:
        _TRUTH.update(simulate_truth())
    return _TRUTH


def ablation_observer(s: dict, variant: str, name: str) -> dict:
    """One observer on the shipped recording regenerated as :data:`VARIANTS` ``[variant]`` says.

    Parameters
    ----------
    s : dict
        The study's settings.
    variant : str
        A key of :data:`VARIANTS`.
    name : str
        The observer.

    Returns
    -------
    dict
        As :func:`replay_observer`.
    """
    cols = add_artefacts(shipped_truth(), SEED, **VARIANTS[variant])
    rec = truncated(check_columns(f"ablation {variant!r}", cols, cols["meta"]), s["t_max"])
    return {**replay_recording(s, rec, name), "q_true": rec.q}


def ablation_case(s: dict, variant: str, name: str) -> Case:
    """The :class:`studies.sweep.Case` of one observer on one variant (a group per variant; a worker simulates the
    truth once, :func:`shipped_truth`).

    Parameters
    ----------
    s : dict
        The study's settings.
    variant : str
        A key of :data:`VARIANTS`.
    name : str
        The observer.

    Returns
    -------
    Case
        Its compute is :func:`ablation_observer`.
    """
    skip = ("observers", "rms_from", "blocks", "file", *_ABLATION_ONLY)
    key = {k: v for k, v in s.items() if k not in skip}
    key.update(observer=name, variant=variant, artefacts=VARIANTS[variant], seed=SEED, version=VERSION)
    args = {"s": s, "variant": variant, "name": name}
    return Case(key, ablation_observer, args, label=f"ablation {variant}, {name}", group=f"ablation {variant}")


def run_ablation(ctx: StudyContext, s: dict) -> dict:
    """The position-error statistics of each ablation observer on each variant (``{}`` unless it applies).

    Parameters
    ----------
    ctx : StudyContext
        Its runner computes the cases.
    s : dict
        The settings.

    Returns
    -------
    dict
        variant -> observer -> :func:`error_stats`.
    """
    if not (s["ablation"] and s["file"] == "shipped"):
        return {}
    names = list(dict.fromkeys(s["ablation_observers"]))
    todo = [(v, n) for v in VARIANTS for n in names]
    got = ctx.map([ablation_case(s, v, n) for v, n in todo])
    out: dict = {}
    for (v, n), d in zip(todo, got):
        e = np.asarray(d["q"], dtype=float) - np.asarray(d["q_true"], dtype=float)
        out.setdefault(v, {})[n] = error_stats(np.asarray(d["t"], dtype=float), e, s["rms_from"], s["blocks"])
    return out


# -- metrics -------------------------------------------------------------------
def error_stats(t: np.ndarray, e: np.ndarray, t_from: float, blocks: int) -> dict:
    """RMS, mean (with a Student-t interval over ``blocks`` consecutive blocks), std and max of ``e`` for ``t >= t_from``.

    The errors of one replay are strongly correlated in time; the interval of the mean treats the
    means of ``blocks`` consecutive blocks as independent (batch means), which holds when the blocks
    are long against the error's correlation time (the observers' time constants, tens of ms).

    Parameters
    ----------
    t, e : ndarray
        Times and errors.
    t_from : float
        Start of the window [s].
    blocks : int
        Blocks of the batch means.

    Returns
    -------
    dict
        ``rms``, ``mean`` (an ``Estimate.as_dict()``), ``std``, ``max_abs``, ``n``.
    """
    k = (t >= t_from) & np.isfinite(e)
    v = e[k]
    if v.size < blocks:
        nan = math.nan
        return {"rms": nan, "mean": mean_ci([]).as_dict(), "std": nan, "max_abs": nan, "n": int(v.size)}
    means = [float(np.mean(b)) for b in np.array_split(v, blocks)]
    return {
        "rms": float(np.sqrt(np.mean(v**2))),
        "mean": mean_ci(means).as_dict(),
        "std": float(np.std(v)),
        "max_abs": float(np.max(np.abs(v))),
        "n": int(v.size),
    }


# -- the study -------------------------------------------------------------------
def run(ctx: StudyContext) -> None:
    """Run the study into ``ctx`` (see the module docstring).

    Parameters
    ----------
    ctx : StudyContext
        The study's folder and settings.
    """
    s = dict(ctx.settings)
    t_wall = time.perf_counter()
    path = resolve_file(s["file"])
    rec = truncated(load_recording(path), s["t_max"])
    names = list(dict.fromkeys(s["observers"]))
    data = dict(zip(names, ctx.map([replay_case(s, n) for n in names])))
    tm = rec.timing
    T = tm["period"]
    late = lateness(rec.t, T / s["substeps"])
    probe = probing_component(rec.t, rec.u)
    h = ctx.headline
    h["recording"] = {
        "file": str(path) if s["file"] != "shipped" else "shipped (studies/data/recording.npz)",
        "sha256": file_digest(path),
        "rows": int(rec.t.size),
        "duration_s": float(rec.t[-1] - rec.t[0]),
        "period_median_s": tm["period_median"],
        "period_s": T,
        "samples_per_probing_period": tm["per_probing_period"],
        "dropped_samples": tm["dropped"],
        "gaps": tm["gaps"],
        "jitter_std_s": tm["jitter_std"],
        "jitter_max_s": tm["jitter_max"],
        "current_lsb_A": smallest_step(rec.i),
        "voltage_lsb_V": smallest_step(rec.u),
        "probing_amplitude_V": probe["amplitude"],
        "probing_phase_rad": probe["phase"],
        "has_q": rec.q is not None,
    }
    h["timing"] = {
        "continuous_dt_s": T / s["substeps"],
        "continuous_lateness_mean_s": float(np.mean(late)),
        "continuous_lateness_max_s": float(np.max(late)),
        "hold_delay_s": T / 2,
        "kalman_period_s": T,
        "kalman_timing_error_max_s": tm["jitter_max"],
    }
    h["estimates"], h["errors"], h["seconds"], h["notes"] = {}, {}, {}, {}
    last = rec.t >= rec.t[-1] - min(0.2, 0.25 * (rec.t[-1] - rec.t[0]))
    for n, d in data.items():
        h["estimates"][n] = {x: float(np.nanmean(np.asarray(d[x])[last])) for x in QUANTITIES}
        h["seconds"][n] = float(d["seconds"])
        if str(d["note"]):
            h["notes"][n] = str(d["note"])
        if rec.q is not None:
            h["errors"][n] = error_stats(rec.t, np.asarray(d["q"], dtype=float) - rec.q, s["rms_from"], s["blocks"])
    h["ablation"] = run_ablation(ctx, s)
    report(ctx, s, rec, data, late)
    report_ablation(ctx, s)
    ctx.write(f"Study wall time: {time.perf_counter() - t_wall:.0f} s.")


def smallest_step(x: np.ndarray) -> float:
    """The smallest nonzero difference between distinct values of ``x``: the LSB of a quantized column.

    Parameters
    ----------
    x : ndarray
        The column.

    Returns
    -------
    float
        The step (for an unquantized column, a tiny one).

    Examples
    --------
    >>> smallest_step(np.array([0.5, 0.25, 0.75, 0.5]))
    0.25
    """
    v = np.unique(x)
    return float(np.min(np.diff(v))) if v.size > 1 else math.nan


# -- report ----------------------------------------------------------------------
def report(ctx: StudyContext, s: dict, rec: Recording, data: dict, late: np.ndarray) -> None:
    """``report.md``: the recording, how it was replayed, the estimates and errors, the figures.

    Parameters
    ----------
    ctx : StudyContext
        Where it is written.
    s : dict
        The settings.
    rec : Recording
        The recording replayed.
    data : dict
        Observer -> the arrays of :func:`replay_observer`.
    late : ndarray
        Each sample's lateness on the continuous observers' steps [s].
    """
    h = ctx.headline
    r = h["recording"]
    T = r["period_s"]
    rows = [
        ("file", f"`{r['file']}`"),
        ("rows, duration", f"{r['rows']}, {r['duration_s']:.4g} s"),
        ("nominal period", f"{T * 1e6:.2f} us (median difference {r['period_median_s'] * 1e6:.2f} us; "
         f"{r['samples_per_probing_period']} samples per probing period)"),
        ("dropped samples", f"{r['dropped_samples']} (gaps after rows {[g[0] for g in r['gaps']]})"),
        ("clock jitter", f"std {r['jitter_std_s'] * 1e6:.2f} us, max {r['jitter_max_s'] * 1e6:.2f} us "
         f"({r['jitter_max_s'] / T * 100:.0f} % of T)"),
        ("smallest step of i, u", f"{r['current_lsb_A']:.4g} A, {r['voltage_lsb_V']:.4g} V"),
        ("probing in u", f"{r['probing_amplitude_V']:.3g} V at phase {r['probing_phase_rad']:.3g} rad "
         "(the observers expect A0 = 1 V at phase 0)"),
        ("q recorded", "yes" if r["has_q"] else "no: estimates only"),
    ]  # fmt: skip
    ctx.write(
        "## The recording\n\n"
        + table([{"": a, "value": b} for a, b in rows])
        + "\nChecked before the replay: "
        + "; ".join(CHECKS)
        + "."
        + (f"\n\nFile's own description: `{rec.meta[:300]}`" if rec.meta else "")
    )
    report_replay(ctx, s, T)
    report_results(ctx, s, data)
    figures(ctx, s, rec, data)


def report_replay(ctx: StudyContext, s: dict, T: float) -> None:
    """The report's section on how the samples reached the observers, and the errors that makes.

    Parameters
    ----------
    ctx : StudyContext
        Where it is written (its headline holds the timing).
    s : dict
        The settings.
    T : float
        The nominal sample period [s].
    """
    h = ctx.headline
    r, tmg = h["recording"], h["timing"]
    w = 2 * math.pi / TU.eps
    ctx.write(
        "## How it was replayed\n\n"
        + (
            ""
            if s["between"] == "hold"
            else "- **Interpolated** (`between = interpolate`): the continuous observers see `u`, `i` interpolated "
            "linearly between the recorded samples at every RK4 stage, so the lateness and the hold's delay below do "
            "not apply; linear interpolation scales the probing ripple by about sinc^2(T / eps) = "
            f"{np.sinc(T / TU.eps) ** 2:.4f} instead.\n"
        )
        + f"- Continuous observers{'' if s['between'] == 'hold' else ' (were they held)'}: `u`, `i` held from each recorded time, RK4 at dt = T / {s['substeps']} = "
        f"{tmg['continuous_dt_s'] * 1e6:.2f} us ({s['engine']} engine). Each sample takes effect at the first step at "
        f"or after its time: late by {tmg['continuous_lateness_mean_s'] * 1e6:.2f} us on average, "
        f"{tmg['continuous_lateness_max_s'] * 1e6:.2f} us at most. The hold itself delays the signals by T/2 = "
        f"{T / 2 * 1e6:.1f} us on average: at the probing frequency a phase lag of "
        f"{w * (T / 2 + tmg['continuous_lateness_mean_s']):.3g} rad and an amplitude factor sinc = "
        f"{np.sinc(T / TU.eps):.4f}, which the demodulation turns into a relative error of "
        f"{(1 - math.cos(w * (T / 2 + tmg['continuous_lateness_mean_s'])) * np.sinc(T / TU.eps)) * 100:.2g} % of the "
        "virtual output (its in-phase part).\n"
        f"- Kalman filters: one hit per nominal period T (interpreted), sample j at hit n_j: the filter's timing "
        f"error is the jitter (at most {tmg['kalman_timing_error_max_s'] * 1e6:.2f} us); at the hit of a dropped "
        "sample it updates again with the previous one (held).\n"
        f"- Dropped samples: {r['dropped_samples']}, the last sample held over each gap.\n"
        f"- Initial estimates: lam0 = {s['lam0']:.5g} Wb, q0 = {s['q0']:g} m, p0 = {s['p0']:g} kg m/s, "
        f"R0 = {s['R0']:g} Ohm. Errors over t >= {s['rms_from']:g} s."
    )


def report_results(ctx: StudyContext, s: dict, data: dict) -> None:
    """The report's table of estimates and position errors, and any filter failure.

    Parameters
    ----------
    ctx : StudyContext
        Where it is written (its headline holds the numbers).
    s : dict
        The settings.
    data : dict
        Observer -> the arrays of :func:`replay_observer`.
    """
    h = ctx.headline
    r = h["recording"]
    out = []
    for n in data:
        e = h["errors"].get(n)
        est = h["estimates"][n]
        row = {"observer": LABELS[n]}
        if e:
            m = e["mean"]
            row.update(
                {
                    "q error RMS [mm]": f"{e['rms'] * 1e3:.3g}",
                    "mean [mm]": with_interval(m["value"] * 1e3, m["low"] * 1e3, m["high"] * 1e3, ".3g"),
                    "std [mm]": f"{e['std'] * 1e3:.3g}",
                    "max [mm]": f"{e['max_abs'] * 1e3:.3g}",
                }
            )
        row.update(
            {
                "R_hat at the end [Ohm]": f"{est['R']:.3g}",
                "lam_hat [Wb]": f"{est['lam']:.4g}",
                "wall [s]": f"{h['seconds'][n]:.2g}",
            }
        )
        out.append(row)
    ctx.write(
        "## Estimates and errors\n\n"
        f"Position error `q_hat - q` over t >= {s['rms_from']:g} s (the mean with its 95 % Student-t interval over "
        f"{s['blocks']} consecutive blocks); `R_hat`, `lam_hat`: means over the last "
        f"{min(0.2, 0.25 * r['duration_s']):.2g} s.\n\n" + table(out)
    )
    if h["notes"]:
        ctx.write("## Failures\n\n" + "\n".join(f"- {n}: {v}" for n, v in h["notes"].items()))


def report_ablation(ctx: StudyContext, s: dict) -> None:
    """The report's table of each artefact's share: the position-error RMS and mean per variant and observer.

    Parameters
    ----------
    ctx : StudyContext
        Where it is written (its headline holds the numbers).
    s : dict
        The settings.
    """
    abl = ctx.headline["ablation"]
    if not abl:
        if s["ablation"]:
            ctx.write("## Ablation\n\nNot run: it regenerates the shipped recording, and this is another file.")
        return
    full = ctx.headline["errors"]
    names = list(next(iter(abl.values())))
    rows = []
    for v, per in [*abl.items(), ("everything (the recording above)", {n: full[n] for n in names if n in full})]:
        row = {
            "recording": v,
            "generator's arguments": ", ".join(f"{k}={x}" for k, x in VARIANTS.get(v, {}).items()) or "-",
        }
        for n in names:
            e = per.get(n)
            row[f"{n} RMS [mm]"] = f"{e['rms'] * 1e3:.3g}" if e else "-"
            row[f"{n} mean [mm]"] = f"{e['mean']['value'] * 1e3:.3g}" if e else "-"
        rows.append(row)
    ctx.write(
        "## Ablation: which artefact costs what\n\n"
        f"The shipped recording regenerated (`studies.recording.add_artefacts`, seed {SEED}, the same noise-free "
        "run) with artefacts switched off, each replayed as above; position error over "
        f"t >= {s['rms_from']:g} s. The last row is the recording replayed above.\n\n" + table(rows)
    )


def figures(ctx: StudyContext, s: dict, rec: Recording, data: dict) -> None:
    """The recording around its first gap; the position estimates and errors; the resistance estimates.

    Parameters
    ----------
    ctx : StudyContext
        Where they are written.
    s : dict
        The settings.
    rec : Recording
        The recording.
    data : dict
        Observer -> its estimates.
    """
    plt = matplotlib_pyplot()
    T = rec.timing["period"]
    gaps = rec.timing["gaps"]
    j0 = gaps[0][0] if gaps else rec.t.size // 2
    k = slice(max(0, j0 - 40), min(rec.t.size, j0 + 40))
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.5, 4.5), sharex=True)
    a1.plot(rec.t[k] * 1e3, rec.i[k] * 1e3, ".-", lw=0.6, ms=3)
    a1.set_ylabel("i [mA]")
    a2.plot(rec.t[k] * 1e3, rec.u[k], ".-", lw=0.6, ms=3, color="C1")
    a2.set_ylabel("u [V]")
    a2.set_xlabel("t [ms]")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
        if gaps:
            ax.axvspan(rec.t[j0] * 1e3, rec.t[j0 + 1] * 1e3, color="0.85")
    fig.suptitle(f"the recording around {'its first gap (shaded)' if gaps else 'its middle'}; T = {T * 1e6:.1f} us")
    fig.tight_layout()
    ctx.figure(fig, "recording", "Recorded current and voltage around the first dropped sample (shaded)")

    fig, axes = plt.subplots(2 if rec.q is not None else 1, 1, figsize=(7.5, 5.5), sharex=True, squeeze=False)
    ax = axes[0, 0]
    colors = {n: f"C{j}" for j, n in enumerate(OBSERVERS)}
    # the noisy signal-injection estimates below, the Kalman filters and the truth on top
    z = {n: (3 if n in KALMAN else 2) for n in OBSERVERS}
    for n, d in data.items():
        ax.plot(rec.t, np.asarray(d["q"]) * 1e3, lw=0.6, color=colors[n], zorder=z[n], label=LABELS[n])
    if rec.q is not None:
        ax.plot(rec.t, rec.q * 1e3, "k--", lw=1.0, zorder=4, label="q (recorded)")
    ax.set_ylabel("position [mm]")
    ax.set_ylim(-1e3 * P.c, 1e3 * P.c)
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    if rec.q is not None:
        ax = axes[1, 0]
        win = max(1, round(0.05 / T))  # a 50 ms moving RMS, over samples (the clock is nominal to 20 %)
        for n, d in data.items():
            e2 = (np.asarray(d["q"]) - rec.q) ** 2
            mrms = np.sqrt(np.convolve(e2, np.ones(win) / win, mode="same"))
            ax.plot(rec.t, mrms * 1e3, lw=0.9, color=colors[n], zorder=z[n])
        ax.axvline(s["rms_from"], color="k", ls=":", lw=0.8)
        ax.set_ylabel("|q_hat - q|, 50 ms RMS [mm]")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    ctx.figure(
        fig,
        "position",
        "Position estimates on the recording and the moving RMS of their errors (dotted: start of the statistics)",
    )

    fig, ax = plt.subplots(figsize=(7.5, 3.0))
    for j, (n, d) in enumerate(data.items()):
        ax.plot(rec.t, np.asarray(d["R"]), lw=0.8, ls=("-", "--")[j % 2], label=LABELS[n])
    ax.axhline(P.R, color="k", ls=":", lw=0.8, label=f"R of the model, {P.R:g} Ohm")
    ax.set_ylabel("R_hat [Ohm]")
    ax.set_xlabel("t [s]")
    ax.set_ylim(0.0, 2.0 * P.R)
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    ctx.figure(fig, "resistance", "Resistance estimates on the recording")
