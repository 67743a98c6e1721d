"""Study ``experiment``: Section VI-C in simulation (Figs. 6-8), and the flux scheme on the rig's column.

1. The rig's loop (:func:`systems.maglev.rig.rig_loop`): the backstepping +
   integral law of Section VI-C on the measured position (and its filtered
   derivative), the adaptive observer with the paper's rig tuning (Table I,
   experiment column: A0 = 1.5 V, eps = 0.03 s, d = 10 eps, a = 10,
   gamma = 360, gamma_R = 50, gamma_lambda = 8e3, gamma_p = 20) and the
   sliding-window observer of the 2018 design (``q_hat^*``) alongside, with
   the rig's sensors (:data:`systems.maglev.rig.RIG_SENSORS`). Each estimate
   against the truth (Figs. 6-7), over ``seeds`` noise seeds.
2. Fig. 8: the same loop at the probing periods ``eps_list`` (``d = 10 eps``,
   the gains of the rig): the position estimate's accuracy (the error's slow
   part) and its jitter (the estimate's fast part), against the frequency.
3. The sensorless question (:mod:`studies.experiment_sensorless`): the flux
   scheme of docs/sensorless.md on the experiment column at 33 Hz probing,
   retuned by its rules (:func:`systems.maglev.rig.rig_sensorless_tuning`),
   and the Floquet multipliers of its orbit.

All runs: RK4 at ``dt = eps / steps_per_period``; the reference is a 0 / -1 mm
pulse of period ``ref_period``, from ``ref_delay``; errors over
``t >= eval_from`` (the resistance estimate converges at
``gamma_R phiR^2 ~ 0.1 1/s``: docs/paper.md).
"""

from __future__ import annotations

import math

import numpy as np

from blocks.maglev import EXPERIMENT_PARAMS
from systems.maglev.loops import pulse_reference
from systems.maglev.observer import EXPERIMENT_TUNING
from systems.maglev.rig import RIG_SENSORS, rig_loop

from .common import StudyContext, loop_case, matplotlib_pyplot, run_loops, table
from .metrics import defined_mean_ci, interval_cells, loss, moving_average, ratio_ci, ratio_text, rms
from .settings import ENGINE, Setting, SettingError, Settings, each, nonempty, positive, whole_steps
from .sweep import Builder

P, T = EXPERIMENT_PARAMS, EXPERIMENT_TUNING
S = RIG_SENSORS
RECORD = [
    "q",
    "q_ref",
    "q_meas",
    "q_hat",
    "sw.q_hat",
    "lam",
    "lam_hat",
    "p",
    "p_hat",
    "R_hat",
    "u",
    "u_C",
    "i",
    "i_meas",
]
RECORD_FREQ = ["q", "q_ref", "q_hat"]
#: How the reports state the intervals.
INTERVALS = "each mean with its 95 % Student-t interval over the seeds in brackets."
#: The averaging window of Fig. 8's split into accuracy and jitter [s]: whole periods of every eps.
SPLIT_WINDOW = 0.3


def check_settings(s: dict) -> None:
    """Every probing period resolved by whole steps; the ADC period and the horizons whole steps."""
    for eps in s["eps_list"]:
        dt = eps / s["steps_per_period"]
        try:
            T.with_(eps=eps).check_dt(dt)
        except ValueError as err:
            raise SettingError(f"setting 'eps_list' / 'steps_per_period': {err}") from None
        whole_steps(S.period, dt, f"the ADC period at eps = {eps:g} s")
        whole_steps(SPLIT_WINDOW, eps, f"Fig. 8's window {SPLIT_WINDOW:g} s against eps = {eps:g} s")
    if s["eval_from"] >= s["t_final"]:
        raise SettingError(f"setting 'eval_from' = {s['eval_from']!r} must be below t_final = {s['t_final']!r}")


SETTINGS = Settings(
    Setting("t_final", 30.0, "simulated time of the rig runs [s]", check=positive),
    Setting("eval_from", 15.0, "estimate errors over t >= eval_from [s]", check=positive),
    Setting("steps_per_period", 60, "RK4 steps per probing period", check=positive),
    Setting("seeds", 6, "noise seeds per case (0 .. seeds - 1)", check=positive),
    Setting("record_every", 4, "record every n-th step", check=positive),
    Setting("engine", "auto", "the simulation engine", type=ENGINE),
    Setting("ref_period", 10.0, "period of the 0 / -1 mm pulse reference [s]", check=positive),
    Setting("ref_delay", 5.0, "the reference leaves 0 at this time [s]", check=positive),
    Setting("eps_list", [0.03, 0.02, 0.01], "probing periods of Fig. 8 [s]", check=(nonempty, each(positive))),
    Setting("sensorless", True, "section 3: the flux scheme on the rig's column"),
    Setting("sl_t_final", 12.0, "simulated time of the sensorless runs [s]", check=positive),
    Setting("sl_seeds", 8, "noise seeds of each sensorless case", check=positive),
    Setting("floquet", True, "section 3: the Floquet multipliers of the sensorless orbits"),
    Setting(
        "averaged",
        False,
        "section 3: the averaged models (python-control bridge) of the scheme at 1.5 V (adds 3-5 min)",
    ),
    Setting("lost_below", -P.c, "a ball below this position is lost [m]"),
    check=check_settings,
)


def reference(s: dict):
    """The pulse reference of the study's settings."""
    return pulse_reference(period=s["ref_period"], delay=s["ref_delay"])


def build_rig(
    eps: float, seed: int, ref_period: float, ref_delay: float, sliding_window: bool = True, ideal: bool = False
):
    """The rig loop at probing period ``eps`` (the rig's other gains), seed ``seed`` (a worker's builder);
    ``ideal``: sensors without noise or quantization."""
    tuning = T.with_(eps=eps)
    ref = pulse_reference(period=ref_period, delay=ref_delay)
    sensors = S.quiet() if ideal else S
    return rig_loop(sensors=sensors, seed=seed, tuning=tuning, reference=ref, sliding_window=sliding_window)


def rig_cases(s: dict) -> tuple[list[dict], list]:
    """Sections 1 and 2: one run per (eps, seed); the rig's eps carries the sliding window and records all."""
    todo, cases = [], []
    for eps in dict.fromkeys([T.eps, *s["eps_list"]]):
        main = eps == T.eps
        rec = RECORD if main else RECORD_FREQ
        for seed, ideal in [(0, True)] + [(j, False) for j in range(s["seeds"])]:
            spec = {"eps": eps, "seed": seed, "ref_period": s["ref_period"], "ref_delay": s["ref_delay"]}
            spec["sliding_window"], spec["ideal"] = main, ideal
            key = {"study": "experiment", "rig": 1, **spec}
            dt = eps / s["steps_per_period"]
            todo.append(spec)
            label = f"rig, eps = {eps:g}, " + ("ideal sensors" if ideal else f"seed {seed}")
            cases.append(
                loop_case(
                    key, Builder.of(build_rig, **spec), s["t_final"], dt, rec, s["record_every"], s["engine"], label
                )
            )
    return todo, cases


# -- metrics ----------------------------------------------------------------------------------------
def rig_metrics(d: dict, s: dict) -> dict:
    """Each estimate against the truth over ``t >= eval_from`` (section 1)."""
    t_loss, how = loss(d, s["lost_below"])
    m = d["t"] >= s["eval_from"]
    out = {"held": t_loss is None, "how": how, "t_loss": t_loss}
    if t_loss is not None:
        return out
    e = d["q_hat"] - d["q"]
    out["q_err_mean"], out["q_err_rms"] = 1e3 * float(np.mean(e[m])), 1e3 * rms(e[m])
    out["q_err_max"] = 1e3 * float(np.max(np.abs(e[m])))
    out["sw_err_rms"] = 1e3 * rms((d["sw.q_hat"] - d["q"])[m])
    out["sw_err_mean"] = 1e3 * float(np.mean((d["sw.q_hat"] - d["q"])[m]))
    out["meas_err_rms"] = 1e3 * rms((d["q_meas"] - d["q"])[m])
    out["track_rms"] = 1e3 * rms((d["q"] - d["q_ref"])[m])
    out["lam_err_rms"] = 100 * rms((d["lam_hat"] - d["lam"])[m]) / P.flux_eq
    out["lam_hat_mean"] = float(np.mean(d["lam_hat"][m])) / P.flux_eq
    out["lam_mean"] = float(np.mean(d["lam"][m])) / P.flux_eq
    out["p_err_rms"] = rms((d["p_hat"] - d["p"])[m])
    out["p_rms"] = rms(d["p"][m])
    last = d["t"] >= d["t"][-1] - 1.0
    out["R_end"] = float(np.mean(d["R_hat"][last]))
    out["R_err"] = out["R_end"] - P.R
    out["i_rms_noise"] = 1e3 * rms((d["i_meas"] - d["i"])[m])
    return out


#: Section 1's table: column -> (metric, what).
RIG_COLUMNS = {
    "q_hat - q mean [mm]": "q_err_mean",
    "q_hat - q RMS [mm]": "q_err_rms",
    "q_hat - q max [mm]": "q_err_max",
    "q_hat* - q mean [mm] (sliding window)": "sw_err_mean",
    "q_hat* - q RMS [mm] (sliding window)": "sw_err_rms",
    "q_meas - q RMS [mm] (sensor)": "meas_err_rms",
    "q - q_ref RMS [mm]": "track_rms",
    "lam_hat - lam RMS [% lam*]": "lam_err_rms",
    "mean lam_hat / lam*": "lam_hat_mean",
    "mean lam / lam*": "lam_mean",
    "p_hat - p RMS [kg m/s]": "p_err_rms",
    "p RMS [kg m/s]": "p_rms",
    "R_hat, last 1 s [Ohm]": "R_end",
}


def ci_row(label: str, rows: list[dict], columns: dict, extra: dict | None = None) -> dict:
    """A table row: held count, then each column's mean over the runs that define it with its interval."""
    held = [r for r in rows if r["held"]]
    out = {"case": label, **(extra or {}), "held": f"{len(held)}/{len(rows)}"}
    cis = {}
    for col, key in columns.items():
        e = defined_mean_ci([r.get(key, math.nan) for r in rows])
        out[col], cis[col] = e.value, e.as_dict()
    out["ci"] = cis
    return out


def split(t: np.ndarray, est: np.ndarray, truth: np.ndarray, width: float = SPLIT_WINDOW) -> tuple[float, float]:
    """``(accuracy, jitter)``: the RMS of the error's moving average over ``width`` and the RMS of the
    estimate less its own moving average (whole probing periods: the ripple's mean is out of both)."""
    err_slow = moving_average(t, est - truth, width)
    jitter = est - moving_average(t, est, width)
    ok = np.isfinite(err_slow) & np.isfinite(jitter)
    return rms(err_slow[ok]), rms(jitter[ok])


def freq_metrics(d: dict, s: dict) -> dict:
    """Fig. 8: accuracy and jitter of ``q_hat`` [mm] over ``t >= eval_from``."""
    t_loss, _ = loss(d, s["lost_below"])
    if t_loss is not None:
        return {"held": False, "acc": math.nan, "jit": math.nan}
    m = d["t"] >= s["eval_from"]
    acc, jit = split(d["t"][m], d["q_hat"][m], d["q"][m])
    return {"held": True, "acc": 1e3 * acc, "jit": 1e3 * jit}


# -- the study --------------------------------------------------------------------------------------
def run(ctx: StudyContext) -> None:
    """Run the study into ``ctx`` (see the module docstring)."""
    s = dict(ctx.settings)
    todo, cases = rig_cases(s)
    runs = run_loops(ctx, cases)
    main = [d for spec, d in zip(todo, runs) if spec["eps"] == T.eps and not spec["ideal"]]
    ideal = {spec["eps"]: d for spec, d in zip(todo, runs) if spec["ideal"]}
    by_eps: dict[float, list[dict]] = {}
    for spec, d in zip(todo, runs):
        if not spec["ideal"]:
            by_eps.setdefault(spec["eps"], []).append(d)
    report_setup(ctx, s)
    report_rig(ctx, s, main, ideal[T.eps])
    figures_rig(ctx, s, main[0])
    report_frequency(ctx, s, by_eps, ideal)
    if s["sensorless"]:
        from .experiment_sensorless import sensorless_section

        sensorless_section(ctx, s)


def report_setup(ctx: StudyContext, s: dict) -> None:
    ctx.write(
        f"Plant: Table I, experiment column (m = {P.m:g} kg, R = {P.R:g} Ohm, c = {P.c:g} m, k = {P.k:g} H m); "
        f"levitation flux lam* = {P.flux_eq:.4g} Wb, equilibrium current {1e3 * P.current_eq(0.0):.4g} mA at q = 0. "
        f"Observer: the paper's rig tuning (A0 = {T.A0:g} V, eps = {T.eps:g} s, d = {T.d:g} s, a = {T.a:g}, "
        f"gamma = {T.gamma:g}, gamma_R = {T.gamma_R:g}, gamma_lambda = {T.gamma_lambda:g}, gamma_p = {T.gamma_p:g}; "
        f"R_hat(0) = {T.R0:g} Ohm). Controller: backstepping + integral, Ki = 1, gamma1 = 340, gamma2 = 3, on the "
        f"measured position and its filtered derivative (pole {S.a_v:g} 1/s). Reference: 0 / -1 mm pulse, period "
        f"{s['ref_period']:g} s from {s['ref_delay']:g} s. {s['t_final']:g} s runs, RK4 at eps / "
        f"{s['steps_per_period']}, seeds 0 .. {s['seeds'] - 1}; errors over t >= {s['eval_from']:g} s.\n\n"
        "Sensors (this project's choice; the paper gives no figure for the rig, docs/rig.md): current uniform "
        f"+-{1e3 * S.i_noise:g} mA, ADC quantum {1e3 * S.i_quantum:.3g} mA (12 bits over +-2.5 A); position uniform "
        f"+-{1e6 * S.q_noise:g} um, ADC quantum {1e6 * S.q_quantum:.3g} um (12 bits over 10 mm); noise drawn every "
        f"{1e3 * S.period:g} ms (a 1 kHz ADC).\n"
    )


def report_rig(ctx: StudyContext, s: dict, main: list[dict], ideal: dict) -> None:
    rows = [rig_metrics(d, s) for d in main]
    row = ci_row(f"rig loop, eps = {T.eps:g} s", rows, RIG_COLUMNS)
    quiet = rig_metrics(ideal, s)
    ctx.headline["rig"], ctx.headline["rig_ideal"] = row, quiet
    cells = interval_cells([row])[0]
    lines = [
        {"quantity": k, "rig's sensors": v, "ideal sensors": quiet.get(RIG_COLUMNS.get(k, ""), "-")}
        for k, v in cells.items()
        if k != "case"
    ]
    lines[0]["ideal sensors"] = "1/1" if quiet["held"] else "0/1"
    ok = [r for r in rows if r["held"]]
    ratio = ratio_ci([r["q_err_rms"] for r in ok], [r["sw_err_rms"] for r in ok])
    ctx.headline["new_over_sliding_window"] = ratio.as_dict()
    ctx.write(
        "## 1. The rig's loop with the observers alongside (Figs. 6-7)\n\n"
        f"Over {len(rows)} seeds with the rig's sensors, {INTERVALS} The ideal-sensor run (one: it is "
        "deterministic) separates what the noise does from what the observer does.\n\n"
        + table(lines)
        + "\nThe new observer's `q_hat - q` RMS over the sliding window's (`q_hat^*`), paired by seed (seeded "
        f"bootstrap, 95 %): {ratio_text(ratio)}.\n\n" + statements(row, quiet, ratio, s["t_final"])
    )


def statements(row: dict, quiet: dict, ratio, t_final: float) -> str:
    """The paper's statements about the experiment (Section VI-C), each with its verdict and numbers."""
    q_rms, q_bias, q0 = row["q_hat - q RMS [mm]"], row["q_hat - q mean [mm]"], quiet.get("q_err_rms", math.nan)
    lam = row["mean lam_hat / lam*"]
    p_ratio = row["p_hat - p RMS [kg m/s]"] / row["p RMS [kg m/s]"]
    R_end = row["R_hat, last 1 s [Ohm]"]
    noise_part = 1.0 - (q0 / q_rms) ** 2 if q_rms > 0 else math.nan
    lines = [
        "**The paper's statements about the experiment, in simulation:**\n",
        f"- *The position estimate follows the measured position* (Fig. 6): partly. `q_hat - q` RMS "
        f"{q_rms:.3g} mm (bias {q_bias:.3g} mm) against a -1 mm step, the position sensor's own error "
        f"{row['q_meas - q RMS [mm] (sensor)']:.2g} mm; with ideal sensors {q0:.3g} mm, so the current noise "
        f"makes {100 * noise_part:.0f} % of the mean square.",
        f"- *The flux estimate sits at its desired equilibrium* `sqrt(2kmg)`: the mean of `lam_hat / lam*` is "
        f"{lam:.4g} (the true flux {row['mean lam / lam*']:.4g}), but its RMS error is "
        f"{row['lam_hat - lam RMS [% lam*]']:.3g} % of lam* (ideal sensors "
        f"{quiet.get('lam_err_rms', math.nan):.3g} %): right on average, not instant by instant.",
        f"- *Accuracy and robustness under measurement noise, against the 2018 design*: the new observer's "
        f"position error is {ratio.value:.3g} times the sliding window's ({ratio.low:.3g} to {ratio.high:.3g}); "
        + ("better, as the paper says, by a small margin." if ratio.high < 1.0 else "not distinguishable."),
        f"- *Momentum and resistance* (Fig. 6 shows them; the rig could not measure them): `p_hat - p` RMS is "
        f"{p_ratio:.3g} times the RMS momentum itself, so `p_hat` carries no usable information here; `R_hat` "
        f"reaches {R_end:.4g} Ohm of {P.R:g} by {t_final:g} s from {T.R0:g} Ohm (gamma_R phiR^2 ~ 0.1 1/s).",
    ]
    return "\n".join(lines) + "\n"


def figures_rig(ctx: StudyContext, s: dict, d: dict) -> None:
    """Fig. 6 (estimates against the truth) and Fig. 7 (input and output), seed 0."""
    plt = matplotlib_pyplot()
    t = d["t"]
    fig, ax = plt.subplots(2, 2, figsize=(11, 6.5))
    a = ax[0, 0]
    a.plot(t, 1e3 * d["q_meas"], color="0.6", lw=0.5, label="q measured")
    a.plot(t, 1e3 * d["q_hat"], "C0", lw=0.7, label="q_hat")
    a.plot(t, 1e3 * d["sw.q_hat"], "C3", lw=0.5, alpha=0.7, label="q_hat* (sliding window)")
    a.plot(t, 1e3 * d["q"], "k", lw=0.8, label="q (true)")
    a.plot(t, 1e3 * d["q_ref"], "k:", lw=0.8, label="q_ref")
    a.set_ylim(-8.0, 6.0)
    a.set_ylabel("q [mm]")
    a.legend(fontsize=7)
    a = ax[0, 1]
    a.plot(t, d["lam_hat"], "C0", lw=0.6, label="lam_hat")
    a.plot(t, d["lam"], "k", lw=0.6, label="lam (true)")
    a.axhline(P.flux_eq, color="C2", ls="--", lw=0.8, label="lam* = sqrt(2kmg)")
    a.set_ylabel("flux [Wb]")
    a.legend(fontsize=7)
    a = ax[1, 0]
    a.plot(t, d["p_hat"], "C0", lw=0.5, label="p_hat")
    a.plot(t, d["p"], "k", lw=0.8, label="p (true)")
    a.set_ylabel("p [kg m/s]")
    a.set_xlabel("t [s]")
    a.legend(fontsize=7)
    a = ax[1, 1]
    a.plot(t, d["R_hat"], "C0", lw=0.8, label="R_hat")
    a.axhline(P.R, color="k", lw=0.8, label="R")
    a.set_ylabel("R [Ohm]")
    a.set_xlabel("t [s]")
    a.legend(fontsize=7)
    ctx.figure(fig, "estimates", "Fig. 6 in simulation: each estimate against the truth, seed 0.")
    fig, ax = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    ax[0].plot(t, d["u"], lw=0.4, label="u = u_C + s")
    ax[0].plot(t, d["u_C"], lw=0.8, label="u_C")
    ax[0].set_ylabel("u [V]")
    ax[0].legend(fontsize=7)
    ax[1].plot(t, 1e3 * d["i_meas"], color="0.6", lw=0.4, label="i measured")
    ax[1].plot(t, 1e3 * d["i"], "k", lw=0.6, label="i")
    ax[1].set_ylabel("i [mA]")
    ax[1].set_xlabel("t [s]")
    ax[1].legend(fontsize=7)
    ctx.figure(fig, "input_output", "Fig. 7 in simulation: input voltage and coil current, seed 0.")


def report_frequency(ctx: StudyContext, s: dict, by_eps: dict, ideal: dict) -> None:
    rows = []
    cols = {"accuracy: slow error RMS [mm]": "acc", "jitter: fast part RMS [mm]": "jit"}
    for eps in s["eps_list"]:
        ms = [freq_metrics(d, s) for d in by_eps[eps]]
        q = freq_metrics(ideal[eps], s)
        extra = {"eps [s]": eps, "d [s]": 10 * eps}
        r = ci_row(f"{1 / eps:.4g} Hz", ms, cols, extra)
        r["ideal sensors: accuracy [mm]"], r["ideal sensors: jitter [mm]"] = q["acc"], q["jit"]
        rows.append(r)
    ctx.headline["frequency"] = rows
    order = sorted(range(len(rows)), key=lambda j: -rows[j]["eps [s]"])  # rising frequency

    def rises(col: str, sign: float) -> bool:
        v = [rows[j][col] for j in order]
        return all(sign * (b - a) > 0 for a, b in zip(v, v[1:]))

    verdict = {
        "accuracy_improves": rises("accuracy: slow error RMS [mm]", -1.0),
        "jitter_grows": rises("jitter: fast part RMS [mm]", 1.0),
        "ideal_accuracy_improves": rises("ideal sensors: accuracy [mm]", -1.0),
        "ideal_jitter_grows": rises("ideal sensors: jitter [mm]", 1.0),
    }
    ctx.headline["claim5"] = verdict
    yes = {True: "yes", False: "no"}
    ctx.write(
        "## 2. Probing frequency (Fig. 8, claim 5)\n\n"
        f"The rig loop at each eps, d = 10 eps, the other gains the rig's. Accuracy: the RMS of the {SPLIT_WINDOW:g} s "
        "moving average of `q_hat - q`; jitter: the RMS of `q_hat` less its own moving average (whole probing "
        f"periods in the window). Means over {s['seeds']} seeds with the rig's sensors, {INTERVALS} The ideal "
        "columns: one noise-free run.\n\n" + table(interval_cells(rows)) + "\n"
        "*A higher probing frequency gives a more accurate but more jittery position estimate* (claim 5), as the "
        "frequency rises at the rig's gains: with the rig's sensors, more accurate at every step: "
        f"{yes[verdict['accuracy_improves']]}, more jittery: {yes[verdict['jitter_grows']]}; with ideal sensors, "
        f"more accurate: {yes[verdict['ideal_accuracy_improves']]}, more jittery: {yes[verdict['ideal_jitter_grows']]}.\n"
    )
    plt = matplotlib_pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for a, runs, what in (
        (ax[0], {e: by_eps[e][0] for e in s["eps_list"]}, "rig's sensors, seed 0"),
        (ax[1], ideal, "ideal sensors"),
    ):
        for eps in s["eps_list"]:
            d = runs[eps]
            a.plot(d["t"], 1e3 * d["q_hat"], lw=0.5, label=f"q_hat, {1 / eps:.3g} Hz")
            a.plot(d["t"], 1e3 * d["q"], "k", lw=0.6)
        a.set_ylabel("q [mm]")
        a.set_title(f"{what} (black: q of each run)", fontsize=9)
        a.legend(fontsize=7)
    ax[1].set_xlabel("t [s]")
    ctx.figure(fig, "frequency", "Fig. 8 in simulation: position estimates at each probing frequency.")
