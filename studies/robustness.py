"""Study ``robustness``: what a rig does to each estimator and to the sensorless loop, over seeds, with intervals.

Axes, one change at a time from a base point (docs/robustness.md):

* ``noise``: the current noise's half-width (uniform, drawn every step), ``noise_grid`` [A];
* ``hold``: the period each noise sample of ``hold_noise`` is held, ``hold_grid`` [s] (``"step"``: every step);
* ``R0``: the initial resistance estimate (the sliding-window observer's assumed ``R``) over the true ``R``;
* ``heating``: the coil's ``R`` rising by each fraction of ``heating_grid`` with time constant ``heating_tau``
  (:func:`systems.maglev.kalman_loop.coil_heating`, the plant's ``R`` input);
* ``k``, ``m``: the factor of the estimators' and controllers' model over the plant's;
* ``A0``, ``eps``: the probing's amplitude and period, as factors of each design's own tuning (the
  paper's 1 V, 1/300 s for the observers and the Kalman filters' plant; the scheme's 5 V, 1/100 s).

Estimators (under the paper's state feedback, which no estimate or noise moves): the adaptive
observer, the sliding-window observer (compiled, ``horizon``), filterpy's EKF and UKF (interpreted,
replayed on the loop's measurements over the shorter ``kf_horizon``, sampled every ``kf_period``
probing periods; the UKF on ``ukf_points`` only). Their metric: the position estimate's RMS error over
their window; broken above ``break_q`` or when a run fails. The sensorless loop (the flux-based
scheme, ``sensorless_loop``): held or lost, hold tracking RMS; broken when any seed is lost or the
tracking exceeds ``break_track``. Every point runs ``seeds`` seeds; means carry Student-t intervals,
rates Clopper-Pearson ones. Every case goes through the sweep runner (``ctx.map``).
"""

from __future__ import annotations

import math

import numpy as np

from blocks.maglev import SIMULATION_PARAMS
from systems.maglev.observer import SIMULATION_TUNING

from .baselines import KALMAN_SETTINGS
from .common import StudyContext, matplotlib_pyplot, table
from .kalman_loop import held_interval
from .metrics import LEVEL, Estimate, mean_ci, ratio_ci, steady_windows
from .paper import NOISE_PERIOD, checked_step, noise_period
from .robustness_runs import NOMINAL, kalman_run, observers_run, sensorless_run
from .settings import (
    ENGINE,
    Setting,
    SettingError,
    Settings,
    each,
    length,
    non_negative,
    nonempty,
    positive,
    whole_steps,
)
from .sweep import Case

#: Bump to invalidate the cached runs when what they compute changes.
VERSION = 2
P = SIMULATION_PARAMS
ESTIMATORS = ("adaptive", "sliding", "ekf", "ukf", "scheme")
LABELS = {
    "adaptive": "adaptive observer",
    "sliding": "sliding window",
    "ekf": "EKF",
    "ukf": "UKF",
    "scheme": "sensorless loop (flux scheme)",
}
#: One colour per estimator in every figure.
COLORS = {"adaptive": "C0", "sliding": "C1", "ekf": "C2", "ukf": "C3", "scheme": "C4"}
#: Axis -> (the setting of its grid, what its values are, the spec key it sets).
AXES = {
    "noise": ("noise_grid", "current noise half-width [A], drawn every step", "noise"),
    "hold": ("hold_grid", "noise hold period [s] (hold_noise)", "noise_period"),
    "R0": ("R0_grid", "R0 / R", "R0"),
    "heating": ("heating_grid", "coil heating: R rise (tau = heating_tau)", "heating"),
    "k": ("k_grid", "k of the model / k", "k"),
    "m": ("m_grid", "m of the model / m", "m"),
    "A0": ("A0_grid", "A0 / the design's A0", "A0"),
    "eps": ("eps_grid", "eps / the design's eps", "eps"),
}


def check_settings(s: dict) -> None:
    """The steps against the probing, the Kalman horizon against its period, the UKF's points."""
    dt = checked_step(s)
    whole_steps(s["kf_period"] * SIMULATION_TUNING.eps, dt, "setting 'kf_period' (probing periods)")
    for what in ("horizon", "kf_horizon"):
        window = s[what.replace("horizon", "window")]
        if not 0.0 <= window[0] < window[1] <= s[what]:
            raise SettingError(f"setting '{what}' = {s[what]!r}: its window {window} must lie inside it, start < end")
    for label in s["ukf_points"]:
        if label not in ("base", "all") and label.split("=")[0] not in AXES:
            raise SettingError(f"setting 'ukf_points': {label!r} is not 'all', 'base' nor 'AXIS=VALUE' of {list(AXES)}")
    if not s["t_final"] > 2.0:
        raise SettingError(f"setting 't_final' = {s['t_final']!r}: the sensorless loop needs a hold window after 2 s")


SETTINGS = Settings(
    Setting("seeds", 20, "noise seeds per point (0 .. seeds - 1)", check=positive),
    Setting("base_noise", 0.0002, "the base point's current noise, drawn every step [A]", check=positive),
    Setting(
        "noise_grid",
        [0.0, 0.0002, 0.001, 0.003, 0.01],
        "axis noise: half-widths [A]",
        check=(nonempty, each(non_negative)),
    ),
    Setting("hold_noise", 0.003, "axis hold: the noise's half-width [A]", check=positive),
    Setting(
        "hold_grid",
        ["step", 1e-3, 1e-2, 0.1],
        "axis hold: seconds each noise sample is held, or 'step' (rounded to whole steps)",
        type=list[NOISE_PERIOD],
        check=(nonempty, each(noise_period)),
    ),
    Setting("R0_grid", [0.5, 0.75, 1.0, 1.5, 2.0], "axis R0: R0 / R", check=(nonempty, each(positive))),
    Setting("heating_grid", [0.0, 0.3], "axis heating: the relative rise of R", check=(nonempty, each(non_negative))),
    Setting("heating_tau", 2.0, "axis heating: the thermal time constant [s]", check=positive),
    Setting("k_grid", [0.9, 0.95, 1.0, 1.05, 1.1], "axis k: the model's k / k", check=(nonempty, each(positive))),
    Setting("m_grid", [0.9, 0.95, 1.0, 1.05, 1.1], "axis m: the model's m / m", check=(nonempty, each(positive))),
    Setting("A0_grid", [0.25, 0.5, 1.0, 2.0], "axis A0: factors of each design's A0", check=(nonempty, each(positive))),
    Setting(
        "eps_grid", [0.5, 1.0, 2.0, 4.0], "axis eps: factors of each design's eps", check=(nonempty, each(positive))
    ),
    Setting("steps_per_period", 30, "RK4 steps per probing period of the observers' loop", check=positive),
    Setting("horizon", 3.0, "the observers' runs [s]", check=positive),
    Setting("window", [2.0, 3.0], "the observers' error window [s]: a hold at -1 mm", check=length(2)),
    Setting("ref", [1.0, 4.0], "the observers' loop: the pulse reference's first step and period [s]", check=length(2)),
    Setting("kf_horizon", 0.5, "the Kalman filters' runs [s] (heating: the observers' horizon)", check=positive),
    Setting(
        "kf_window", [0.25, 0.5], "the Kalman filters' error window [s]: a hold at 0 (heating: window)", check=length(2)
    ),
    Setting("kf_period", 0.2, "the Kalman filters' sample period, in probing periods", check=positive),
    *KALMAN_SETTINGS,
    Setting(
        "ukf_points",
        ["all"],
        "the points the UKF runs on: 'all', 'base' or 'AXIS=VALUE'",
        type=list[str],
    ),
    Setting("t_final", 5.0, "the sensorless loop's runs [s] (0 / -1 mm pulse, period 4 s)", check=positive),
    Setting("dt", 1e-4, "the sensorless loop's RK4 step [s]", check=positive),
    Setting("ss_window", 1.0, "the sensorless loop's hold windows: the end of each level after the first [s]"),
    Setting("break_q", 0.5, "an estimator breaks above this position RMS error [mm]", check=positive),
    Setting("break_lam", 5.0, "an estimator breaks above this flux RMS error [mWb] (5 % of lam*)", check=positive),
    Setting("break_track", 0.5, "the sensorless loop breaks above this hold tracking RMS [mm]", check=positive),
    Setting("engine", "compiled", "the engine of the compilable runs", type=ENGINE),
    check=check_settings,
)


# -- points and cases --------------------------------------------------------------------------------
def axis_value(axis: str, value, s: dict) -> dict:
    """What the point ``value`` of ``axis`` changes in the base spec."""
    if axis == "hold":
        return {"noise": s["hold_noise"], "noise_period": None if value == "step" else float(value)}
    if axis == "heating":
        return {"heating": None if value == 0 else [float(value), s["heating_tau"]]}
    return {AXES[axis][2]: float(value)}


def points(s: dict) -> dict[str, list[tuple]]:
    """Axis -> ``[(value, label, change)]``; ``label`` is ``"AXIS=VALUE"``."""
    return {
        axis: [(v, f"{axis}={v}", axis_value(axis, v, s)) for v in s[AXES[axis][0]]]
        for axis in AXES  # fmt: skip
    }


def base_spec(s: dict, change: dict, seed: int, eps_factor: float) -> dict:
    """A run's spec (:mod:`studies.robustness_runs`): the base point, ``change``, the seed, the noise held
    whole steps (the seed dropped when there is no noise: all seeds are then one run)."""
    spec = {**NOMINAL, "noise": s["base_noise"], "R": P.R, **change, "seed": seed}
    if spec["noise"] == 0.0:
        spec["seed"] = 0
    if spec["noise_period"] is not None:
        dt = SIMULATION_TUNING.eps * eps_factor / s["steps_per_period"]
        spec["noise_period"] = max(1, round(spec["noise_period"] / dt)) * dt
    return spec


def run_settings(s: dict) -> tuple[dict, dict, dict]:
    """The plain-data settings of the observer and Kalman runs, the filters', the sensorless loop's."""
    run = {k: s[k] for k in ("horizon", "window", "ref", "steps_per_period", "engine", "kf_horizon", "kf_window")}
    filt = {"period": s["kf_period"], "Q_diag": s["kf_Q_diag"], "R_meas": s["kf_R_meas"], "P0_std": s["kf_P0_std"]}
    srun = {
        "t_final": s["t_final"],
        "dt": s["dt"],
        "windows": [list(w) for w in steady_windows(s["t_final"], 1.0, 4.0, s["ss_window"])],
        "lost_below": -P.c,
        "engine": s["engine"],
    }
    return run, filt, srun


def cases(s: dict) -> list[tuple[str, str, str, Case]]:
    """``(axis, point label, estimator group, case)`` of every run; equal runs share one key."""
    run, filt, srun = run_settings(s)
    out = []
    for axis, pts in points(s).items():
        for _, label, change in pts:
            for seed in range(s["seeds"]):
                eps = change.get("eps", 1.0)
                spec = base_spec(s, change, seed, eps)
                sspec = dict(spec)
                if sspec["noise_period"] is not None:  # the sensorless loop's own step
                    sspec["noise_period"] = max(1, round(change["noise_period"] / s["dt"])) * s["dt"]
                kf_run = dict(run)
                if spec["heating"] is not None:  # the drift needs the whole run
                    kf_run.update(kf_horizon=run["horizon"], kf_window=run["window"])
                todo = [("observers", observers_run, {"spec": spec, "run": run})]
                kinds = ["ekf"] + (
                    ["ukf"]
                    if "all" in s["ukf_points"]
                    or label in s["ukf_points"]
                    or (label == base_label(s) and "base" in s["ukf_points"])
                    else []
                )
                todo += [
                    (kind, kalman_run, {"spec": spec, "kind": kind, "run": kf_run, "filt": filt}) for kind in kinds
                ]
                todo.append(("scheme", sensorless_run, {"spec": sspec, "run": srun}))
                for group, fn, args in todo:
                    key = {"study": "robustness", "version": VERSION, "group": group, **args}
                    case = Case(key, fn, args, label=f"{group} {label} seed {seed}")
                    out.append((axis, label, group, case))
    return out


def base_label(s: dict) -> str:
    """The label of the base point on the noise axis (where the UKF's ``"base"`` runs)."""
    return f"noise={s['base_noise']}"


# -- summaries ---------------------------------------------------------------------------------------
def limits(name: str, s: dict) -> dict[str, tuple[float, str]]:
    """The metrics that break ``name``: metric -> (threshold, what it is)."""
    if name == "scheme":
        return {"track": (s["break_track"], "tracking")}
    return {"q": (s["break_q"], "q error"), "lam": (s["break_lam"], "flux error")}


def summarize(runs: list[dict], name: str, s: dict) -> dict:
    """Over the seeds of one point: the fraction that worked (held) with its exact interval, the means over
    those, and ``over``: how many seeds failed or had a metric over its threshold (:func:`limits`)."""
    nan = Estimate(math.nan, math.nan, math.nan, LEVEL, 0)
    if name == "scheme":
        ok = [bool(r["scheme.held"]) for r in runs]
        metrics = {"track": "scheme.track_rms", "q": "scheme.q_rms", "R_err": "scheme.R_err"}
    else:
        ok = [bool(r[f"{name}.ok"]) for r in runs]
        metrics = {"q": f"{name}.q_rms", "lam": f"{name}.lam_rms", "R_err": f"{name}.R_err"}
    good = [r for r, o in zip(runs, ok) if o]
    out = {"ok": held_interval(sum(ok), len(ok))}
    for m, key in metrics.items():
        out[m] = mean_ci([float(r[key]) for r in good]) if good else nan
    over = [
        not o or any(not float(r[metrics[m]]) <= limit for m, (limit, _) in limits(name, s).items())
        for r, o in zip(runs, ok)
    ]
    out["over"] = sum(over)
    if name == "scheme":
        out["lost_at"] = [float(r["scheme.t_loss"]) for r, o in zip(runs, ok) if not o]
    return out


def why_broken(e: dict, name: str, s: dict) -> str:
    """What breaks at a point (empty: nothing): the seeds that failed (were lost), the metrics over their limits."""
    why = []
    if e["ok"].value < 1.0:
        h = e["ok"]
        lost = "lost" if name == "scheme" else "failed"
        why.append(f"{round((1 - h.value) * h.n)}/{h.n} {lost}")
    spans = []
    for metric, (limit, what) in limits(name, s).items():
        v = e[metric]
        if v.n and not v.value <= limit:
            why.append(f"{what} {_cell(v)}")
            spans.append(v.low <= limit)
    if why and e["over"] < e["ok"].n:
        why.append(f"{e['over']}/{e['ok'].n} seeds over")
    if spans and all(spans) and e["ok"].value == 1.0:
        why.append("its interval spans the threshold")
    return "; ".join(why)


def broken(e: dict, name: str, s: dict) -> bool:
    """Broken: a seed failed (lost), or a mean metric above its threshold (:func:`why_broken`)."""
    return bool(why_broken(e, name, s))


def axis_reference(axis: str, s: dict) -> float:
    """The value of ``axis`` the breaking points are counted from (the hold axis: from ``"step"``, 0 s)."""
    return {"noise": s["base_noise"], "hold": 0.0, "R0": 1.0, "heating": 0.0}.get(axis, 1.0)


def numeric(value) -> float:
    """A grid value as a number (``"step"``: 0 s)."""
    return 0.0 if value == "step" else float(value)


def breaking_points(s: dict, summary: dict) -> list[dict]:
    """Per axis and estimator: every grid value where it is broken, and the first on each side of the reference."""
    rows = []
    for axis, pts in points(s).items():
        ref = axis_reference(axis, s)
        for name in ESTIMATORS:
            got = [(numeric(v), lab) for v, lab, _ in pts if (lab, name) in summary]
            if not got:
                continue
            bad = {v for v, lab in got if broken(summary[(lab, name)], name, s)}
            row = {"axis": axis, "estimator": LABELS[name]}
            row["broken at"] = ", ".join(f"{v:g}" for v, _ in got if v in bad) or "none"
            for title, side in (("first break below", -1.0), ("first break above", 1.0)):
                vals = sorted((v for v, _ in got if (v - ref) * side > 0), key=lambda v, r=ref: abs(v - r))
                hit = next((v for v in vals if v in bad), None)
                if not vals:
                    row[title] = "-"
                elif hit is None:
                    row[title] = f"none to {vals[-1]:g}"
                else:
                    lab = next(lab for v, lab in got if v == hit)
                    row[title] = f"{hit:g}: {why_broken(summary[(lab, name)], name, s)}"
            rows.append(row)
    return rows


# -- predictions -----------------------------------------------------------------------------------
def _quad(*parts: float) -> float:
    return math.sqrt(sum(x * x for x in parts))


def predictions(s: dict, summary: dict) -> list[dict]:
    """The breaks the models predict, beside the measured means (docs/robustness.md derives each line).

    ``q_obs`` = -1 mm is where the observers' window holds the ball, ``q_kf`` = 0 the Kalman filters'
    window; the reference levels of the sensorless loop's holds are -1 mm and 0. "(+) base": combined in
    quadrature with the error the same estimator has at the base point (noise, lag floor).
    """
    lam, c, k = P.flux_eq, P.c, P.k
    q_obs, q_kf = -1e-3, 0.0
    T = SIMULATION_TUNING
    rows = []

    def add(axis, value, name, metric, predicted, formula):
        e = summary.get((f"{axis}={value}", name))
        if e is not None:
            rows.append(
                {"point": f"{axis}={value}", "estimator": LABELS[name], "metric": metric, "predicted": predicted,
                 "measured": _cell(e[metric]), "from": formula}
            )  # fmt: skip

    def base(name, metric):
        e = summary.get((base_label(s), name))
        return e[metric].value if e is not None else math.nan

    floor = summary.get(("noise=0.0", "adaptive"))
    dt = T.eps / s["steps_per_period"]
    for a in s["noise_grid"]:
        if a > 0 and floor is not None:
            noise = 1e3 * (k / T.eps) * math.sqrt(T.gamma * (a * a / 3) * dt / 2)
            add(
                "noise",
                a,
                "adaptive",
                "q",
                _quad(noise, floor["q"].value),
                "(k/eps) sqrt(gamma sigma^2 dt / 2) (+) noise-free",
            )
    for f in s["k_grid"]:
        if f != 1.0:
            add(
                "k",
                f,
                "adaptive",
                "q",
                _quad(1e3 * abs(f - 1) * (c - q_obs), base("adaptive", "q")),
                "abs(k_M/k - 1) (c - q) (+) base",
            )
    for axis in ("k", "m"):
        for f in s[f"{axis}_grid"]:
            if f == 1.0:
                continue
            fk, fm = (f, 1.0) if axis == "k" else (1.0, f)
            shrink = math.sqrt(fk / fm)  # c - q_M = sqrt(k_M m / (k m_M)) (c - q)
            add(axis, f, "ekf", "q", 1e3 * abs(1 - shrink) * (c - q_kf), "abs(1 - sqrt(k_M m / (k m_M))) (c - q)")
            add(axis, f, "ekf", "lam", 1e3 * abs(math.sqrt(fk * fm) - 1) * lam, "abs(sqrt(k_M m_M / (k m)) - 1) lam*")
            if axis == "k":
                offs = [(q_ref - c) * (1 / f - 1) for q_ref in (-1e-3, 0.0)]
                add(
                    axis,
                    f,
                    "scheme",
                    "track",
                    1e3 * _quad(*offs) / math.sqrt(2),
                    "(q_ref - c)(k/k_M - 1), RMS over the holds",
                )
    from systems.maglev.sensorless import SENSORLESS_TUNING as ST
    from systems.maglev.sliding_window import SLIDING_WINDOW_TUNING

    for f in s["eps_grid"]:  # the ball's own probing ripple, x2~ = -lam eps^3 S / (4 pi^2 k m), as tracking
        if f != 1.0:
            amp = lam * (ST.eps * f) ** 3 * ST.A0 / (8 * math.pi**3 * k * P.m)
            add("eps", f, "scheme", "track", _quad(1e3 * amp / math.sqrt(2), base("scheme", "track")),
                "lam* eps^3 A0 / (8 pi^3 k m) / sqrt(2) (+) base")  # fmt: skip

    i_obs = lam * (c - q_obs) / k
    for f in s["R0_grid"]:
        if f != 1.0:
            drift = 1e3 * abs(f - 1) * P.R * i_obs * SLIDING_WINDOW_TUNING.lag
            add("R0", f, "sliding", "lam", _quad(drift, base("sliding", "lam")), "abs(R0 - R) i lag (+) base")
    return rows


def claim2(s: dict, by: dict) -> list[dict]:
    """Claim 2 on the noise axes: the sliding window's errors over the adaptive observer's, paired by seed
    (:func:`studies.metrics.ratio_ci`), position and flux, at every point where both worked in every seed."""
    rows = []
    for axis in ("noise", "hold"):
        for _, label, _ in points(s)[axis]:
            a, b = by.get((label, "sliding")), by.get((label, "adaptive"))
            if not a or not b or not all(bool(r["sliding.ok"]) and bool(r["adaptive.ok"]) for r in a):
                continue
            row = {"point": label}
            for metric, key in (("q", "q_rms"), ("flux", "lam_rms")):
                row[f"sliding / adaptive, {metric}"] = ratio_ci(
                    [float(r[f"sliding.{key}"]) for r in a], [float(r[f"adaptive.{key}"]) for r in b]
                )
            rows.append(row)
    return rows


# -- the study ---------------------------------------------------------------------------------------
def run(ctx: StudyContext) -> None:
    """Run the study into ``ctx`` (see the module docstring)."""
    s = dict(ctx.settings)
    todo = cases(s)
    data = ctx.map([c for *_, c in todo])
    by: dict = {}
    for (_, label, group, _), d in zip(todo, data):
        names = ("adaptive", "sliding") if group == "observers" else (group,)
        for name in names:
            by.setdefault((label, name), []).append(d)
    summary = {key: summarize(runs, key[1], s) for key, runs in by.items()}
    rows = breaking_points(s, summary)
    report(ctx, s, summary, rows, len(todo))
    c2 = claim2(s, by)
    ctx.write(
        "## Claim 2: the sliding window's errors over the adaptive observer's\n\nPaired by seed, with 95 % "
        "bootstrap intervals (`ratio_ci`; the noise-free point's seeds are one run: a zero-width interval). Above 1: the "
        "adaptive observer is less sensitive.\n\n"
        + table([{k: (_cell(v) if isinstance(v, Estimate) else v) for k, v in r.items()} for r in c2])
    )
    ctx.headline.update(
        breaking_points=rows,
        claim2=[{k: (v.as_dict() if isinstance(v, Estimate) else v) for k, v in r.items()} for r in c2],
        base={
            name: _jsonable(summary[(base_label(s), name)]) for name in ESTIMATORS if (base_label(s), name) in summary
        },
        points={f"{lab} | {name}": _jsonable(e) for (lab, name), e in summary.items()},
    )
    figures(ctx, s, summary, by)


def _jsonable(e: dict) -> dict:
    return {k: (v.as_dict() if isinstance(v, Estimate) else v) for k, v in e.items()}


def _cell(e: Estimate, spec: str = ".3g") -> str:
    if e.n == 0 or math.isnan(e.value):
        return "-"
    return format(e.value, spec) if math.isnan(e.low) else format(e, spec)


def _ok_cell(e: dict) -> str:
    h = e["ok"]
    return f"{round(h.value * h.n)}/{h.n}"


def report(ctx: StudyContext, s: dict, summary: dict, rows: list[dict], n_runs: int) -> None:
    ctx.write(
        f"{s['seeds']} seeds per point, {n_runs} cases (runs with equal specs, e.g. the noise-free seeds, computed "
        f"once). Base point: current noise +-{1e3 * s['base_noise']:g} mA drawn every step, R0 = R, no heating, "
        "exact k and m, each design's own probing. Estimators under the paper's state feedback: the adaptive and "
        f"the sliding-window observers over {s['horizon']:g} s (error window {s['window']} s, RK4 at "
        f"eps/{s['steps_per_period']}); the EKF and UKF replayed on the same loop's measurements over "
        f"{s['kf_horizon']:g} s (window {s['kf_window']} s; the heating points over the observers' horizon and "
        f"window), sampled every {s['kf_period']:g} eps (interpreted filterpy: the cost of these runs); the UKF on "
        f"{s['ukf_points']} only. The sensorless loop: the flux scheme over {s['t_final']:g} s at dt = {s['dt']:g} s, "
        "hold windows after 2 s.\n\n"
        f"Broken: an estimator whose mean position RMS error exceeds {s['break_q']:g} mm, whose mean flux RMS error "
        f"exceeds {s['break_lam']:g} mWb, or whose run fails in any seed; the sensorless loop when any seed is lost or its mean hold tracking exceeds {s['break_track']:g} mm. "
        "Means over the seeds that worked, with Student-t 95 % intervals; worked/runs counts.\n"
    )
    ctx.write("## Breaking points\n\n" + table(rows))
    ctx.write(
        "## Predicted against measured\n\nThe models' predictions of the errors the breaks come from "
        "(docs/robustness.md derives them), beside the measured means [95 % interval]; q and tracking in mm, "
        "flux in mWb.\n\n" + table(predictions(s, summary), ".3g")
    )
    for axis, pts in points(s).items():
        lines = []
        for _, label, _ in pts:
            row = {"point": label.split("=")[1]}
            for name in ESTIMATORS:
                e = summary.get((label, name))
                if e is None:
                    row[LABELS[name]] = "-"
                elif name == "scheme":
                    row[LABELS[name]] = f"{_ok_cell(e)}; {_cell(e['track'])}; q {_cell(e['q'])}"
                else:
                    row[LABELS[name]] = f"{_ok_cell(e)}; q {_cell(e['q'])}; lam {_cell(e['lam'])}"
            lines.append(row)
        ctx.write(
            f"## Axis `{axis}`: {AXES[axis][1]}\n\nEstimators: runs that worked; position and flux RMS errors [mm, mWb]. "
            "Sensorless loop: held; hold tracking RMS [mm]; q_hat error RMS in the holds [mm].\n\n" + table(lines)
        )


def error_figure(
    ctx: StudyContext, s: dict, summary: dict, axes: list, which: str, limit: float, name_: str, what: str
) -> None:
    """One panel per axis: the mean of ``which`` (``"q"``: with the loop's tracking; ``"lam"``) with intervals."""
    plt = matplotlib_pyplot()
    fig, ax = plt.subplots(3, 3, figsize=(12, 10))
    for a, (axis, pts) in zip(ax.ravel(), axes):
        xs = list(range(len(pts)))
        for name in ESTIMATORS:
            metric = "track" if name == "scheme" and which == "q" else which
            if name == "scheme" and which != "q":
                continue
            vals = [summary.get((lab, name)) for _, lab, _ in pts]
            xv = [x for x, e in zip(xs, vals) if e is not None and not math.isnan(e[metric].value)]
            ev = [e[metric] for e in vals if e is not None and not math.isnan(e[metric].value)]
            if not ev:
                continue
            y = np.array([e.value for e in ev])
            lo = np.array([e.value - e.low if not math.isnan(e.low) else 0.0 for e in ev])
            hi = np.array([e.high - e.value if not math.isnan(e.high) else 0.0 for e in ev])
            a.errorbar(xv, y, yerr=[np.maximum(lo, 0), np.maximum(hi, 0)], marker="o", ms=3, capsize=2, lw=0.8,
                       label=LABELS[name], color=COLORS[name])  # fmt: skip
        a.axhline(limit, color="k", ls=":", lw=0.8)
        a.set_yscale("log")
        a.set_xticks(xs)
        a.set_xticklabels([lab.split("=")[1] for _, lab, _ in pts], fontsize=7)
        a.set_title(AXES[axis][1], fontsize=8)
    ax.ravel()[-1].axis("off")
    ax.ravel()[0].set_ylabel("RMS [mm]" if which == "q" else "RMS [mWb]")
    ax.ravel()[0].legend(fontsize=6)
    ctx.figure(
        fig,
        name_,
        f"{what} along each axis, mean over the seeds that worked with its 95 % interval; dotted: the breaking "
        "threshold.",
    )


def figures(ctx: StudyContext, s: dict, summary: dict, by: dict) -> None:
    """The position error of each estimator and the loop's hold tracking along each axis, with intervals."""
    plt = matplotlib_pyplot()
    axes = list(points(s).items())
    error_figure(ctx, s, summary, axes, "q", s["break_q"], "errors", "Position-estimate RMS error of each "
                 "estimator and hold tracking RMS of the sensorless loop [mm]")  # fmt: skip
    error_figure(ctx, s, summary, axes, "lam", s["break_lam"], "flux", "Flux-estimate RMS error [mWb]")
    fig, ax = plt.subplots(3, 3, figsize=(12, 10))
    for a, (axis, pts) in zip(ax.ravel(), axes):
        xs = np.arange(len(pts))
        for j, name in enumerate(ESTIMATORS):
            vals = [summary.get((lab, name)) for _, lab, _ in pts]
            xv = [x + 0.08 * (j - 2) for x, e in zip(xs, vals) if e is not None]
            ev = [e["ok"] for e in vals if e is not None]
            if ev:
                y = np.array([e.value for e in ev])
                a.errorbar(xv, y, yerr=[y - [e.low for e in ev], [e.high for e in ev] - y], marker="o", ms=3,
                           capsize=2, lw=0.8, label=LABELS[name], color=COLORS[name])  # fmt: skip
        a.set_ylim(-0.05, 1.05)
        a.set_xticks(xs)
        a.set_xticklabels([lab.split("=")[1] for _, lab, _ in pts], fontsize=7)
        a.set_title(AXES[axis][1], fontsize=8)
    ax.ravel()[-1].axis("off")
    ax.ravel()[0].set_ylabel("fraction of seeds held / worked")
    ax.ravel()[0].legend(fontsize=6)
    ctx.figure(
        fig, "held", "Fraction of the seeds where each estimator worked (the loop held), with its exact 95 % interval."
    )
    heat = [lab for _, lab, ch in points(s)["heating"] if ch["heating"] is not None]
    if heat:
        fig, a = plt.subplots(figsize=(9, 3.5))
        for name in ESTIMATORS:
            runs = by.get((heat[-1], name))
            if runs:
                d = runs[0]
                a.plot(d["t"], d[f"{name}.R_hat"], lw=0.8, label=LABELS[name], color=COLORS[name])
        d = by[(heat[-1], "adaptive")][0]
        a.plot(d["t"], d["R"], "k:", lw=1.0, label="true R(t)")
        a.set_xlabel("t [s]")
        a.set_ylabel("R_hat [Ohm]")
        a.set_ylim(0.5 * P.R, 2.0 * P.R)
        a.legend(fontsize=7)
        ctx.figure(fig, "heating", f"R_hat as the coil heats ({heat[-1]}, tau {s['heating_tau']:g} s), seed 0.")
