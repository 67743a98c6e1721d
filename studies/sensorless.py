"""Study ``sensorless``: the flux-based sensorless loop (docs/sensorless.md) against state feedback
and the paper's certainty-equivalence design, with robustness, the linear analysis and ablations.

All runs: the paper's simulation plant (Table I) with ``R`` in ``resistances``,
the 0 / -1 mm pulse reference of period 4 s (``systems.maglev.loops.pulse_reference``),
``t_final`` = 10 s at ``dt`` = 1e-4 s (100 steps per probing period of the
scheme, ``eps = 1/100``), the uniform 3 mA current noise drawn at a 10 kHz ADC
rate (``noise_period`` = 1e-4 s) with seeds ``0 .. seeds - 1``.

1. The scheme (``sensorless_loop()``), the same controller on the true states
   (``mode="state-feedback"``) and the paper's design (``paper_loop("sensorless")``
   with its published tuning, at ``dt = eps / 300`` of its own ``eps = 1/300``
   and the same noise rate): whether the ball is held, tracking error
   (RMS over the run and in the hold phases, maximum), the position-estimate
   error in the hold phases, ``R_hat`` at the end, control effort ``u_C``.
2. Robustness, each change alone, at ``R = 2.52``: ``A0 = 2 V``, doubled noise,
   ``lam_hat(0) = 0.8, 1.2 lam_star`` with and without a 1 s state-feedback
   warm-up, ``k`` off by +-10 % in the observer and the controller, the
   observer fed ``u_C`` (without the probing), and an actuator whose gain is
   0.9 with the observer fed the applied or the commanded voltage, and an actuator that
   delays the whole voltage (the probing too) by 1 or 2 ms.
3. The averaged closed loop through the python-control bridge: poles, and
   margins with the loop cut at the controller output.
4. Ablations, each removing one ingredient.

A run that loses the ball (it reaches the magnet, which stops the run, or
falls below ``lost_below``) is reported as lost, with when.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from blocks import Delay, Gain
from blocks.maglev import SIMULATION_PARAMS
from systems.maglev.loops import paper_loop, pulse_reference
from systems.maglev.observer import SIMULATION_TUNING
from systems.maglev.sensorless import SENSORLESS_TUNING
from systems.maglev.sensorless_loop import POLES, integral_gains, sensorless_loop

from .common import StudyContext, loop_case, matplotlib_pyplot, run_loops, table
from .metrics import (
    defined_max,
    defined_mean_ci,
    error_stats,
    interval_cells,
    loss,
    rms,
    steady_windows,
    window_mask,
)
from .settings import ENGINE, Setting, SettingError, Settings, each, non_negative, nonempty, positive, whole_steps
from .sweep import Builder

P = SIMULATION_PARAMS
T = SENSORLESS_TUNING
RECORD = ["q", "q_ref", "q_hat", "lam", "lam_hat", "p", "p_hat", "R_hat", "u_C"]
#: How the reports state the intervals of the means over seeds.
INTERVALS = (
    "each with its 95 % Student-t confidence interval over the runs that define it in brackets "
    "(none with fewer than two)."
)
#: The actuator delays of the robustness runs [s].
ACTUATOR_DELAYS = (1e-3, 2e-3)


def check_settings(s: dict) -> None:
    """The steps of the scheme's and of the paper's runs, against the probing, the delays and the horizon."""
    dt, dt_paper = s["dt"], SIMULATION_TUNING.eps / s["paper_steps_per_period"]
    for name, tuning, step in (("dt", T, dt), ("paper_steps_per_period", SIMULATION_TUNING, dt_paper)):
        try:
            tuning.check_dt(step)
        except ValueError as err:
            raise SettingError(f"setting {name!r} = {s[name]!r}: {err}") from None
    for tau in ACTUATOR_DELAYS:
        whole_steps(tau, dt, f"setting 'dt' = {dt:g} s: the robustness runs' actuator delay")
    whole_steps(s["t_final"], dt, "setting 't_final'")
    whole_steps(s["t_final"], dt_paper, "setting 't_final' (with paper_steps_per_period)")


SETTINGS = Settings(
    Setting("t_final", 10.0, "simulated time of each run [s]", check=positive),
    Setting("dt", 1e-4, "the scheme's RK4 step [s]", check=positive),
    Setting("noise", 0.003, "half-width of the uniform current noise [A]", check=non_negative),
    Setting("noise_period", 1e-4, "seconds each noise sample is held (rounded to whole steps)", check=positive),
    Setting("seeds", 5, "noise seeds per case (0 .. seeds - 1)", check=positive),
    Setting("resistances", [1.8, 2.52, 3.6], "the plant's resistances R [Ohm]", check=(nonempty, each(positive))),
    Setting("record_every", 20, "record every n-th step of the scheme", check=positive),
    Setting("engine", "auto", "the simulation engine", type=ENGINE),
    Setting("lost_below", -P.c, "a ball below this position is lost [m]"),
    Setting(
        "ss_window",
        1.0,
        "length of each hold window: the end of each reference level after the first [s]",
        check=positive,
    ),
    Setting("paper_steps_per_period", 300, "RK4 steps per probing period of the paper's design", check=positive),
    Setting("linear_analysis", True, "section 3: the averaged loops through the python-control bridge"),
    Setting("pade_order", 5, "the Pade order of the delays in the linear analysis", check=positive),
    Setting("t_lin", 20.0, "the time the loops are linearized at (the gain schedules have ended) [s]", check=positive),
    check=check_settings,
)
#: Each ablation: (label, what changes).
ABLATIONS = {
    "full design": {},
    "no integral action": {"loop": {"integral": False}},
    "no ripple correction db": {"tuning": {"ripple": False}},
    "no gain schedule (L = L1 throughout)": {"tuning": {"schedule": False}},
    "no gain schedule (L = L0 throughout)": {"tuning": {"schedule": False, "L1": T.L0}},
    "no p_f filter (p_hat to the controller)": {"loop": {"filter_p": False}},
    "position by demodulating y": {"tuning": {"position": "demod"}},
}


def build(spec: dict):
    """The loop a run ``spec`` describes (see :func:`run` for the keys)."""
    Pr = replace(P, R=spec["R"])
    ref = pulse_reference()
    if spec["design"] == "paper":
        return paper_loop(
            "sensorless",
            params=Pr,
            noise=spec["noise"],
            noise_period=spec["noise_period"],
            seed=spec["seed"],
            reference=ref,
        )
    model = replace(Pr, k=P.k * spec.get("k_factor", 1.0))
    tn = dict(spec.get("tuning", {}))
    if "lam0_factor" in spec:
        tn["lam0"] = spec["lam0_factor"] * model.flux_eq
    actuator = None
    if "actuator_gain" in spec:
        actuator = Gain(spec["actuator_gain"])
    elif "actuator_delay" in spec:
        actuator = Delay(spec["actuator_delay"], initial=Pr.R * Pr.current_eq(0.0))
    return sensorless_loop(
        "sensorless" if spec["design"] == "scheme" else "state-feedback",
        params=Pr,
        tuning=T.with_(**tn),
        model=model,
        noise=spec["noise"],
        noise_period=spec["noise_period"],
        seed=spec["seed"],
        reference=ref,
        actuator=actuator,
        **spec.get("loop", {}),
    )


def metrics(data: dict, windows, lost_below: float, R: float) -> dict:
    """Held or lost, tracking and estimate errors [mm], ``R_hat`` at the end (and its error against
    the plant's ``R``), control effort [V]."""
    t = data["t"]
    t_loss, how = loss(data, lost_below)
    e = data["q"] - data["q_ref"]
    hold = window_mask(t, windows)
    out = {
        "held": t_loss is None,
        "how": how,
        "t_loss": t_loss,
        "track_rms": 1e3 * rms(e),
        "track_max": 1e3 * float(np.max(np.abs(e))),
        "uC_rms": rms(data["u_C"]),
        "uC_peak": float(np.max(np.abs(data["u_C"]))),
        "R_end": float(np.mean(data["R_hat"][t >= t[-1] - 0.5])),
    }
    out["R_err"] = abs(out["R_end"] - R)
    if t_loss is None:
        out["track_rms_hold"] = 1e3 * error_stats(e, hold)["rms"]
        qe = error_stats(data["q_hat"] - data["q"], hold)
        out["q_err_rms_hold"], out["q_err_max_hold"] = 1e3 * qe["rms"], 1e3 * qe["max"]
    else:
        out["track_rms_hold"] = out["q_err_rms_hold"] = out["q_err_max_hold"] = math.nan
    return out


def summarize(label: str, rows: list[dict], extra: dict | None = None) -> dict:
    """One table row over the seeds: held count, means (worst in brackets where it matters), and under
    ``"ci"`` each mean's 95 % Student-t interval (:func:`studies.metrics.mean_ci`).

    A lost run has no hold-phase numbers (NaN): the means, their intervals and the maxima are over the
    runs that have them (:func:`studies.metrics.defined_mean`).
    """
    lost = [r for r in rows if not r["held"]]
    when = ", ".join(f"{r['t_loss']:.3g} s" for r in lost[:3]) + (" ..." if len(lost) > 3 else "")
    means = {
        "track RMS [mm]": "track_rms",
        "track RMS hold [mm]": "track_rms_hold",
        "q_hat err RMS hold [mm]": "q_err_rms_hold",
        "R_hat end [Ohm]": "R_end",
        "abs(R_hat - R) end [Ohm]": "R_err",
        "u_C RMS [V]": "uC_rms",
    }
    ci = {col: defined_mean_ci([r[key] for r in rows]) for col, key in means.items()}

    def worst(key: str) -> float:
        return defined_max([r[key] for r in rows])

    return {
        "case": label,
        **(extra or {}),
        "held": f"{len(rows) - len(lost)}/{len(rows)}" + (f" (lost at {when}: {lost[0]['how']})" if lost else ""),
        "track RMS [mm]": ci["track RMS [mm]"].value,
        "track RMS hold [mm]": ci["track RMS hold [mm]"].value,
        "track max [mm]": worst("track_max"),
        "q_hat err RMS hold [mm]": ci["q_hat err RMS hold [mm]"].value,
        "q_hat err max hold [mm]": worst("q_err_max_hold"),
        "R_hat end [Ohm]": ci["R_hat end [Ohm]"].value,
        "abs(R_hat - R) end [Ohm]": ci["abs(R_hat - R) end [Ohm]"].value,
        "u_C RMS [V]": ci["u_C RMS [V]"].value,
        "u_C peak [V]": worst("uC_peak"),
        "ci": {col: e.as_dict() for col, e in ci.items()},
    }


# -- cases and runs ----------------------------------------------------------------------------------
#: Section 1's designs: (label, what the spec sets).
DESIGNS = {
    "scheme (sensorless)": {"design": "scheme"},
    "state feedback, same gains": {"design": "state-feedback"},
    "paper's design (CE IDA-PBC on the adaptive observer)": {"design": "paper"},
}


def robust_changes(noise: float) -> dict[str, dict]:
    """Section 2's changes, each alone (module docstring), by label; ``noise``: the study's."""
    lam_cases = {
        f"lam_hat(0) = {f:g} lam_star" + (", 1 s warm-up" if w else ""): {
            "lam0_factor": f,
            **({"loop": {"warmup": 1.0}} if w else {}),
        }
        for f in (0.8, 1.2)
        for w in (False, True)
    }
    return {
        "nominal": {},
        "A0 = 2 V": {"tuning": {"A0": 2.0}},
        "noise doubled (6 mA)": {"noise": 2 * noise},
        **lam_cases,
        "k +10 % in observer and controller": {"k_factor": 1.1},
        "k -10 % in observer and controller": {"k_factor": 0.9},
        "observer fed u_C (no probing)": {"loop": {"voltage": "u_C"}},
        "actuator gain 0.9, observer fed applied": {"actuator_gain": 0.9},
        "actuator gain 0.9, observer fed commanded": {"actuator_gain": 0.9, "loop": {"voltage": "commanded"}},
        **{
            f"actuator delay {1e3 * tau:g} ms (probing delayed too), observer fed applied": {"actuator_delay": tau}
            for tau in ACTUATOR_DELAYS
        },
    }


def study_settings(ctx: StudyContext) -> dict:
    """The settings and what follows from them: the seeds, the hold windows, the paper's step, the middle R."""
    s = dict(ctx.settings)
    s["seed_list"] = list(range(s["seeds"]))
    s["windows"] = steady_windows(s["t_final"], 1.0, 4.0, s["ss_window"])
    s["dt_paper"] = SIMULATION_TUNING.eps / s["paper_steps_per_period"]
    s["every_paper"] = max(1, round(s["record_every"] * s["dt"] / s["dt_paper"]))
    s["mid"] = 2.52 if 2.52 in s["resistances"] else s["resistances"][0]
    return s


def cases(s: dict) -> list[dict]:
    """Every run: ``section`` (1, 2 or 4), ``label`` (its table row) and ``spec`` (:func:`build`'s, complete).

    Section 1 and the ablations at every resistance, the robustness at the middle one; every seed.
    """

    def sweep(section: int, label: str, base: dict, rs: list[float]) -> list[dict]:
        out = []
        for R in dict.fromkeys(rs):
            for seed in s["seed_list"]:
                spec = {**base, "R": R, "seed": seed}
                # the noise is held over whole steps: the paper's design draws it at the nearest multiple of its dt
                step = s["dt_paper"] if spec["design"] == "paper" else s["dt"]
                spec = {"noise": s["noise"], "noise_period": max(1, round(s["noise_period"] / step)) * step, **spec}
                out.append({"section": section, "label": label, "spec": spec})
        return out

    out = []
    for label, base in DESIGNS.items():
        out += sweep(1, label, base, s["resistances"])
    for label, change in robust_changes(s["noise"]).items():
        out += sweep(2, label, {"design": "scheme", **change}, [s["mid"]])
    for label, change in ABLATIONS.items():
        out += sweep(4, label, {"design": "scheme", **change}, s["resistances"])
    return out


def loop_cases(s: dict, todo: list[dict]) -> list:
    """The :class:`studies.sweep.Case` of each run: :func:`build` of its spec, on the worker."""
    out = []
    for case in todo:
        spec = case["spec"]
        paper = spec["design"] == "paper"
        step, every = (s["dt_paper"], s["every_paper"]) if paper else (s["dt"], s["record_every"])
        key = {"study": "sensorless", **spec}
        label = f"{case['label']}, R = {spec['R']:g}, seed {spec['seed']}"
        out.append(loop_case(key, Builder.of(build, spec=spec), s["t_final"], step, RECORD, every, s["engine"], label))
    return out


def run(ctx: StudyContext) -> None:
    """Run the study into ``ctx`` (see the module docstring)."""
    s = study_settings(ctx)
    todo = cases(s)
    runs = run_loops(ctx, loop_cases(s, todo))
    results = [{"data": d, **metrics(d, s["windows"], s["lost_below"], c["spec"]["R"])} for c, d in zip(todo, runs)]
    main, robust, ablations = {}, {}, {}  # label -> R -> the runs over the seeds (robust: label -> runs)
    for case, r in zip(todo, results):
        section = {1: main, 2: robust, 4: ablations}[case["section"]]
        section.setdefault(case["label"], {}).setdefault(case["spec"]["R"], []).append(r)
    robust = {label: by_r[s["mid"]] for label, by_r in robust.items()}
    report_intro(ctx, s)
    report_main(ctx, s, main)
    figures_main(ctx, s, main)
    report_robustness(ctx, s, robust)
    figure_initial_flux(ctx, robust)
    if s["linear_analysis"]:
        from .sensorless_linear import linear_analysis

        ctx.write(linear_analysis(ctx, t_lin=s["t_lin"], pade=s["pade_order"]))
    report_ablations(ctx, s, ablations)


# -- report and figures ------------------------------------------------------------------------------
def report_intro(ctx: StudyContext, s: dict) -> None:
    gains = integral_gains(P, POLES)
    ctx.headline["gains"] = gains
    ctx.write(
        "Plant: Table I (simulation), `R` in "
        + ", ".join(f"{R:g}" for R in s["resistances"])
        + f" Ohm. Reference: 0 / -1 mm pulse, period 4 s. {s['t_final']:g} s runs at dt = {s['dt']:g} s, current "
        f"noise uniform +-{1e3 * s['noise']:g} mA drawn every {1e3 * s['noise_period']:g} ms, seeds "
        f"{s['seed_list']}. Hold phases: the last {s['ss_window']:g} s of each reference level after the first. "
        f"A ball is lost when it reaches the magnet or falls below {1e3 * s['lost_below']:g} mm.\n\n"
        f"Scheme: A0 = {T.A0:g} V, eps = {T.eps:g} s, d = {T.d:g} s, gamma <S^2> = {T.rate:g} 1/s, L: {T.L0:g} -> "
        f"{T.L1:g} (tau {T.tau:g} s), rho = L^2 / (4 i*^2) with i* = {T.i_star:g} A, gamma_p = {T.gamma_p:g}, "
        f"p_f pole {T.a_pf:g} 1/s, R_hat(0) = {T.R0:g} Ohm, lam_hat(0) = lam_star.\n\n"
        "Gains placing the averaged state-feedback poles at "
        + ", ".join(f"{p:g}" for p in POLES)
        + " (Ackermann on the averaged plant, `integral_gains`): "
        + ", ".join(f"{k} = {v:.6g}" for k, v in gains.items())
        + ".\n"
    )


def report_main(ctx: StudyContext, s: dict, main: dict) -> None:
    rows = [summarize(label, runs, {"R [Ohm]": R}) for label, by_r in main.items() for R, runs in by_r.items()]
    ctx.headline["main"] = rows
    ctx.headline["scheme_held_every_run"] = all(r["held"] for r in sum(main["scheme (sensorless)"].values(), []))
    ctx.write(
        "## 1. The scheme, state feedback and the paper's design\n\n"
        f"Means over {s['seeds']} seeds (maxima for the `max` and `peak` columns), {INTERVALS} Tracking error "
        "`q - q_ref`; `u_C` is the controller's voltage (the probing excluded). The paper's design runs with its "
        f"own tuning (A0 = {SIMULATION_TUNING.A0:g} V, eps = 1/300 s) at dt = eps/{s['paper_steps_per_period']}.\n\n"
        + table(interval_cells(rows))
    )


def figures_main(ctx: StudyContext, s: dict, main: dict) -> None:
    """The three designs' positions, the scheme's ``R_hat`` for each R, and its position-estimate error."""
    plt, mid = matplotlib_pyplot(), s["mid"]
    fig, ax = plt.subplots(3, 1, figsize=(9, 9))
    for label, style in zip(DESIGNS, ("C0-", "C2--", "C3-")):
        d = main[label][mid][0]["data"]
        for a in ax[:2]:
            a.plot(d["t"], 1e3 * d["q"], style, lw=0.8, label=label)
    d0 = main["scheme (sensorless)"][mid][0]["data"]
    for a in ax[:2]:
        a.plot(d0["t"], 1e3 * d0["q_ref"], "k:", lw=0.8, label="q_ref")
        a.set_ylabel("q [mm]")
    ax[0].set_ylim(-2.5, 5.5)
    ax[0].legend(fontsize=7, loc="upper right")
    ax[1].set_xlim(0.0, 0.5)
    ax[1].set_ylim(-2.5, 5.5)
    ax[1].set_title("first 0.5 s", fontsize=9)
    for R in s["resistances"]:
        d = main["scheme (sensorless)"][R][0]["data"]
        ax[2].plot(d["t"], d["R_hat"], lw=0.8, label=f"R = {R:g} Ohm")
        ax[2].axhline(R, color="0.6", lw=0.5)
    ax[2].set_ylabel("R_hat [Ohm]")
    ax[2].set_xlabel("t [s]")
    ax[2].legend(fontsize=7)
    ctx.figure(
        fig,
        "compare",
        f"Position with the scheme, state feedback (same gains) and the paper's design, seed 0, R = {mid:g} Ohm "
        "(the paper's design reaches the magnet within the first 0.2 s); below, R_hat of the scheme for each R.",
    )

    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(d0["t"], 1e3 * (d0["q_hat"] - d0["q"]), lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("q_hat - q [mm]")
    ctx.figure(fig, "estimate", f"Position-estimate error of the scheme, seed 0, R = {mid:g} Ohm.")


def report_robustness(ctx: StudyContext, s: dict, robust: dict) -> None:
    rows = [summarize(label, runs) for label, runs in robust.items()]
    ctx.headline["robustness"] = rows
    ctx.write(
        f"## 2. Robustness (R = {s['mid']:g} Ohm, {s['seeds']} seeds, one change each)\n\nMeans {INTERVALS}\n\n"
        + table(interval_cells(rows))
    )


def figure_initial_flux(ctx: StudyContext, robust: dict) -> None:
    fig, ax = matplotlib_pyplot().subplots(figsize=(9, 4))
    for label in (label for label in robust if label.startswith("lam_hat(0)")):
        d = robust[label][0]["data"]
        ax.plot(d["t"], 1e3 * d["q"], lw=0.8, label=label)
    ax.plot(d["t"], 1e3 * d["q_ref"], "k:", lw=0.8, label="q_ref")
    ax.set_xlim(0.0, 4.0)
    ax.set_ylim(-3.0, 5.5)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("q [mm]")
    ax.legend(fontsize=7)
    ctx.figure(fig, "initial_flux", "Initial flux errors with and without the 1 s state-feedback warm-up, seed 0.")


def report_ablations(ctx: StudyContext, s: dict, ablations: dict) -> None:
    rows = [summarize(label, sum(by_r.values(), [])) for label, by_r in ablations.items()]
    ctx.headline["ablations"] = rows
    ctx.write(
        f"## 4. Ablations (each removes one ingredient; all R, {s['seeds']} seeds each)\n\n"
        "Without integral action the gains place the three poles at -60 (ki = 0). Without the schedule the "
        "flux and resistance gains are constant at their final (or initial) values. Demodulating `y` feeds "
        "Prop. 1's virtual-output estimate (gamma <S^2> = 100 1/s) to the controller and the momentum "
        f"observer instead of `x2f`; the flux error still comes from `x2f`. Means {INTERVALS}\n\n"
        + table(interval_cells(rows))
    )
