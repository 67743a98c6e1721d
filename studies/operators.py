"""Study ``operators``: the engine's delay and filter operators on a probed signal.

The input is a slow signal plus a probing sine, ``r = slow + A0 sin(2 pi t / eps)``.
Each operator runs twice, on ``r`` and on ``slow`` alone; by linearity their
difference is the operator's response to the probing sine, so its residual
amplitude can be compared with the analytic one:

* ``WZOH(w)``: ``|sin(pi w / eps) / (pi w / eps)|``, zero when ``w`` is a whole
  number of probing periods (the mechanism of Lemma 1);
* ``LowPass(a)``: ``a / sqrt(a^2 + w^2)``; ``HighPass(a)``: ``a w / sqrt(a^2 + w^2)``;
* ``Delay(d)``: amplitude 1 and an exact shift.

It also checks that the WZOH of the slow sine is that sine delayed by ``w/2`` up
to the ``O(w^2)`` factor ``sinc(Omega w / 2)``, the claim in the proof of Lemma 1.
"""

from __future__ import annotations

import math

import numpy as np

from blocks import WZOH, Delay, HighPass, LowPass, Sine, Sum
from systems import Diagram, simulate

from .common import StudyContext, matplotlib_pyplot, table
from .metrics import sine_amplitude
from .settings import Setting, SettingError, Settings, each, nonempty, positive, whole_steps


def check_settings(s: dict) -> None:
    """What the settings must satisfy together: the windows whole numbers of steps, a notch, time to measure."""
    N, ratios = s["steps_per_period"], s["w_over_eps"]

    def fractional(n: int) -> list[float]:
        return [r for r in ratios if abs(r * n - round(r * n)) > 1e-6 * max(1.0, r * n)]

    if fractional(N):
        fits = next((m for m in range(N, 100 * N + 1) if not fractional(m)), None)
        raise SettingError(
            f"settings 'w_over_eps' and 'steps_per_period' = {N}: the WZOH windows {fractional(N)} eps are not whole "
            "numbers of steps (each w_over_eps x steps_per_period must be whole)"
            + (f"; e.g. steps_per_period = {fits}" if fits else "")
        )
    whole_steps(s["t_final"], s["eps"] / N, "setting 't_final'")
    if not any(float(r).is_integer() for r in s["w_over_eps"]):
        raise SettingError(
            f"setting 'w_over_eps' = {s['w_over_eps']}: holds no whole number of probing periods (the notches the "
            "study measures); add one, e.g. 1"
        )
    settled = max(s["w_over_eps"] + [s["n"]]) * s["eps"] + 10.0 / s["a"]
    if s["t_final"] < settled + s["eps"]:
        raise SettingError(
            f"setting 't_final' = {s['t_final']:g} s: the windows fill and the filters settle by {settled:.4g} s, and "
            f"the residuals are measured over whole probing periods after that: t_final must be >= "
            f"{settled + s['eps']:.4g} s"
        )


SETTINGS = Settings(
    Setting("eps", 1.0 / 300.0, "the probing period [s]", check=positive),
    Setting("A0", 1.0, "the probing amplitude [-]", check=positive),
    Setting("n", 10, "the Delay's length d = n eps, in probing periods", check=positive),
    Setting("a", 500.0, "the LowPass and HighPass corner [rad/s]", check=positive),
    Setting(
        "steps_per_period", 60, "integration steps per probing period (dt = eps / steps_per_period)", check=positive
    ),
    Setting("t_final", 1.0, "simulated time [s]", check=positive),
    Setting("slow_amplitude", 0.3, "the slow sine's amplitude [-] (about an offset of 0.5)"),
    Setting("slow_frequency", 0.5, "the slow sine's frequency [Hz]", check=positive),
    Setting(
        "w_over_eps",
        [0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 2.0 * 10],
        "the WZOH windows, in probing periods (whole ones are the notches)",
        check=(nonempty, each(positive)),
    ),
    check=check_settings,
)


def build(eps: float, A0: float, slow_amp: float, slow_freq: float, ws: list[float], d: float, a: float) -> Diagram:
    """The probed signal ``r``, and each operator twice: on ``r`` (``name``) and on the slow part (``name_slow``).

    ``ws``: the WZOH windows (blocks ``wzoh0``, ``wzoh1``, ...) [s]; ``d``: the delay [s]; ``a``: the
    filters' corner [rad/s].
    """
    dg = Diagram()
    dg.add("slow", Sine(slow_amp, slow_freq, offset=0.5))
    dg.add("probe", Sine(A0, 1.0 / eps))
    dg.add("r", Sum("++"))
    dg.connect("slow.y", "r.u1")
    dg.connect("probe.y", "r.u2")
    ops = {"delay": lambda: Delay(d), "lowpass": lambda: LowPass(a), "highpass": lambda: HighPass(a)}
    for j, w in enumerate(ws):
        ops[f"wzoh{j}"] = lambda w=w: WZOH(w)
    for name, make in ops.items():
        dg.add(name, make())
        dg.add(name + "_slow", make())
        dg.connect("r.y", f"{name}.u")
        dg.connect("slow.y", f"{name}_slow.u")
    return dg


def study_settings(ctx: StudyContext) -> dict:
    """The settings and what follows from them: ``dt``, the delay ``d``, the windows ``ws`` [s]."""
    s = dict(ctx.settings)
    s["dt"] = s["eps"] / s["steps_per_period"]
    s["d"] = s["n"] * s["eps"]
    s["ws"] = [r * s["eps"] for r in s["w_over_eps"]]
    return s


def run(ctx: StudyContext) -> None:
    """Run the study into ``ctx`` (see the module docstring)."""
    s = study_settings(ctx)
    res = run_operators(ctx, s)
    rows = wzoh_rows(s, res)
    filt = filter_rows(s, res)
    headline(ctx, s, res, rows, filt)
    figures(ctx, s, res, rows)
    report(ctx, s, rows, filt)


def run_operators(ctx: StudyContext, s: dict) -> dict:
    """The one run: every signal of :func:`build`'s diagram and ``t`` (cached)."""

    def compute() -> dict:
        dg = build(s["eps"], s["A0"], s["slow_amplitude"], s["slow_frequency"], s["ws"], s["d"], s["a"])
        res = simulate(dg, s["t_final"], s["dt"])
        return {"t": res.t, **{name: res[name] for name in res.signals}}

    key = {"study": "operators", **{k: v for k, v in s.items() if k in SETTINGS}}
    return ctx.cached(key, compute)


def _tail(s: dict, res: dict) -> slice:
    """The samples measured: whole probing periods after every window has filled and the filters settled.

    The amplitude of a sinusoidal residual is sqrt(2) x its RMS over them (not the sampled peak, which
    misses the crest by up to 1 - cos(pi / steps_per_period)).
    """
    t, N = res["t"], s["steps_per_period"]
    whole_periods = (np.count_nonzero(_settled(s, t)) // N) * N
    return slice(t.size - whole_periods, t.size)


def _settled(s: dict, t: np.ndarray) -> np.ndarray:
    return t >= max(s["ws"] + [s["d"]]) + 10.0 / s["a"]


def wzoh_rows(s: dict, res: dict) -> list[dict]:
    """Per window: the residual probing amplitude against |sinc|, and the slow sine against its delayed copy."""
    t, tail, A0 = res["t"], _tail(s, res), s["A0"]
    settle = _settled(s, t)
    Omega, slow_amp = 2 * math.pi * s["slow_frequency"], s["slow_amplitude"]
    rows = []
    for j, (r, w) in enumerate(zip(s["w_over_eps"], s["ws"])):
        resid = res[f"wzoh{j}.y"] - res[f"wzoh{j}_slow.y"]
        x = math.pi * r
        ideal = slow_amp * np.sin(Omega * (t - w / 2)) * math.sin(Omega * w / 2) / (Omega * w / 2) + 0.5
        rows.append(
            {
                "w / eps": r,
                "residual probing (measured)": sine_amplitude(resid[tail]) / A0,
                "abs sinc (theory)": abs(math.sin(x) / x),
                "max err Z_w[slow] vs theory": np.max(np.abs(res[f"wzoh{j}_slow.y"][settle] - ideal[settle])),
                "1 - sinc(Omega w/2) (O(w^2) bias)": 1 - math.sin(Omega * w / 2) / (Omega * w / 2),
            }
        )
    return rows


def filter_rows(s: dict, res: dict) -> list[dict]:
    """The LowPass, HighPass and Delay gains on the probing against theory."""
    tail, a, omega = _tail(s, res), s["a"], 2 * math.pi / s["eps"]
    out = []
    for name, theory in (
        ("lowpass", a / math.hypot(a, omega)),
        ("highpass", a * omega / math.hypot(a, omega)),
        ("delay", 1.0),
    ):
        resid = res[f"{name}.y"] - res[f"{name}_slow.y"]
        out.append(
            {"operator": name, "probing gain (measured)": sine_amplitude(resid[tail]) / s["A0"], "theory": theory}
        )
    return out


def headline(ctx: StudyContext, s: dict, res: dict, rows: list[dict], filt: list[dict]) -> None:
    t, d = res["t"], s["d"]
    whole = [row for row in rows if float(row["w / eps"]).is_integer()]
    ctx.headline["max_residual_whole_periods"] = max(r["residual probing (measured)"] for r in whole)
    ctx.headline["max_residual_deviation_from_sinc"] = max(
        abs(r["residual probing (measured)"] - r["abs sinc (theory)"]) for r in rows
    )
    ctx.headline["max_wzoh_slow_error"] = max(r["max err Z_w[slow] vs theory"] for r in rows)
    shift = np.max(np.abs(res["delay.y"][t >= d] - np.interp(t[t >= d] - d, t, res["r.y"])))
    ctx.headline["delay_shift_error"] = shift
    ctx.headline["filter_gains"] = {r["operator"]: r["probing gain (measured)"] for r in filt}


def figures(ctx: StudyContext, s: dict, res: dict, rows: list[dict]) -> None:
    """The WZOH's notch against the window, and the operators' traces over five probing periods."""
    plt, t, eps, ratios, n = matplotlib_pyplot(), res["t"], s["eps"], s["w_over_eps"], s["n"]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    grid = np.linspace(0.3, 4.2, 400)
    floor = 1e-16  # log axis: zeros of the theory and rounding-level residuals are drawn at this floor
    ax.plot(
        grid, np.maximum(np.abs(np.sin(np.pi * grid) / (np.pi * grid)), floor), label="|sin(pi w/eps) / (pi w/eps)|"
    )
    shown = [r for r in rows if r["w / eps"] <= grid[-1]]
    ax.plot(
        [r["w / eps"] for r in shown],
        [max(r["residual probing (measured)"], floor) for r in shown],
        "o",
        label="simulated",
    )
    ax.set_xlabel("window w / eps [probing periods]")
    ax.set_ylabel("residual probing amplitude / A0 [-]")
    ax.set_yscale("log")
    ax.set_ylim(floor / 2, 2.0)
    ax.grid(True, alpha=0.3)
    ax.legend()
    ctx.figure(fig, "wzoh_notch", "WZOH: residual probing amplitude against the window length")

    fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True)
    win = (t > 0.2) & (t < 0.2 + 5 * eps)
    j2 = ratios.index(2.0 * n) if 2.0 * n in ratios else len(ratios) - 1
    axes[0].plot(t[win], res["r.y"][win], label="r = slow + probing")
    axes[0].plot(t[win], res["delay.y"][win], label=f"Delay d = {n} eps")
    axes[0].set_ylabel("signal [-]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(t[win], res[f"wzoh{j2}.y"][win], label=f"WZOH w = {ratios[j2]:g} eps")
    axes[1].plot(t[win], res["lowpass.y"][win], label=f"LowPass a = {s['a']:g}")
    axes[1].plot(t[win], res["slow.y"][win], "--", label="slow")
    axes[1].set_xlabel("time t [s]")
    axes[1].set_ylabel("signal [-]")
    axes[1].legend(loc="upper right", fontsize=8)
    ctx.figure(fig, "traces", "Operators on the probed signal (five probing periods)")


def report(ctx: StudyContext, s: dict, rows: list[dict], filt: list[dict]) -> None:
    h = ctx.headline
    ctx.write(
        f"Input `r = 0.5 + {s['slow_amplitude']:g} sin(2 pi {s['slow_frequency']:g} t) + {s['A0']:g} sin(2 pi t / eps)`, "
        f"eps = {s['eps']:.6g} s, simulated {s['t_final']:g} s with RK4 at dt = eps/{s['steps_per_period']} = "
        f"{s['dt']:.4g} s. Each operator also ran on the "
        "slow part alone; the difference is its response to the probing sine (the operators are linear)."
    )
    ctx.write("## Weighted zero-order hold\n\n" + table(rows))
    ctx.write(
        f"Over a whole number of probing periods the WZOH leaves a probing residual of at most "
        f"{h['max_residual_whole_periods']:.2e} (relative to A0): the window integral of a full "
        "period of a sine vanishes, which is what lets `Y = H_d[y] - Z_2d[y]` of Lemma 1 isolate the probing "
        "term of `y`. Elsewhere the residual follows |sinc| to "
        f"{h['max_residual_deviation_from_sinc']:.1e}. On the slow signal the WZOH is the sine delayed "
        "by w/2 and scaled by sinc(Omega w / 2) (the O(w^2) term of the proof), to "
        f"{h['max_wzoh_slow_error']:.1e}."
    )
    ctx.write("## Filters and delay\n\n" + table(filt))
    ctx.write(
        f"The delay reproduces its input shifted by d = {s['d']:.6g} s to {h['delay_shift_error']:.1e} (a whole "
        "number of steps: exact to the linear interpolation used for the comparison)."
    )
