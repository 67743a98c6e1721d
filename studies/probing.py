"""Study ``probing``: claim 5, a higher probing frequency gives a more accurate but more jittery position.

The position error ``e = q_hat - q`` is split over one probing period ``eps`` (``e_avg`` its causal
one-period moving average, :func:`studies.metrics.moving_average`), in the hold windows of the pulse
reference (the last ``ss_window`` s of each level after the first):

* **bias**: the mean of ``e_avg`` over the windows [m] (the steady offset of the estimate);
* **slow error**: the RMS of ``e_avg`` over the windows (bias and the slow wander of the noise the
  demodulation lets through): the accuracy a controller slower than the probing sees;
* **jitter**: the RMS of ``e - e_avg`` over the windows (what moves within a probing period);
* **total**: the RMS of ``e`` (``total^2 ~ slow^2 + jitter^2``), the trade-off's single number.

Sweeps, on each column of Table I (``simulation``: the paper's plant and tuning, A0 = 1 V, eps = 1/300 s;
``experiment``: the rig's, A0 = 1.5 V, eps = 0.03 s):

* ``eps``: the probing period at the column's ``A0``;
* ``power``: the probing period at fixed probing power, ``A0 eps`` constant (docs/probing.md derives it:
  the current ripple ``eps A0 (c - q) / (2 pi k)``, hence the ohmic power of the probing, ``R <i~^2>``,
  and the signal the demodulator reads, ``eps S yv``, are then the same at every eps);
* ``A0``: the amplitude, at the column's ``eps``, as multiples ``A0_factors`` of its ``A0``.

Gain rules: ``fixed``, the column's published gains; ``scaled``, ``gamma <S^2> eps`` kept at the
column's value, ``gamma = gamma0 (eps0 / eps) (A00 / A0)^2`` (at fixed A0 the eps-order study's
``gamma ~ 1/eps``). The other gains stay the column's (the eps-order study explains why they need no
scaling).

Loops: the observer's accuracy in the state-feedback loop (``paper_loop``, IDA-PBC on the true
states; the rig: ``experiment_loop``, backstepping on the measured position), the observer watching,
from the averaged start. The tracking error in the sensorless loop that holds the ball
(``sensorless_loop``, docs/sensorless.md), at its own probing (simulation: 5 V, 1/100 s; rig's plant:
10 V, 1/100 s, ``i_star`` the rig's levitation current, ``R_hat(0) = 8 Ohm``; at the rig's 1.5 V, 30 Hz it
loses the ball), swept the same way. Its rule ``fixed`` keeps the flux-error rate ``gamma <S^2>``
(100 1/s), ``scaled`` keeps ``rate eps``. Each point runs noise-free and with the paper's 3 mA uniform
current noise sampled every ``noise_period`` (a 10 kHz sensor: the noise's density does not change with
eps) for each seed, the observer's eps sweeps also at ``low_noise``; intervals are
:func:`studies.metrics.mean_ci` over the seeds. The noise-free bias is set against :func:`ripple_bias`
(the ball's own probing ripple read as a virtual-output offset), the noisy error against the
demodulated-noise prediction ``(k / eps) sqrt(gamma sigma^2 T / 2)`` (docs/probing.md).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from blocks.maglev import BACKSTEPPING_GAINS, EXPERIMENT_PARAMS, IDA_PBC_GAINS, SIMULATION_PARAMS, ripple_correction
from systems import SimulationError
from systems.maglev.loops import REFERENCE_HIGH, REFERENCE_LOW, experiment_loop, paper_loop
from systems.maglev.observer import EXPERIMENT_TUNING, SIMULATION_TUNING, ObserverTuning
from systems.maglev.sensorless import SENSORLESS_TUNING, SensorlessTuning
from systems.maglev.sensorless_loop import sensorless_loop

from .common import StudyContext, matplotlib_pyplot, table, warm_up
from .eps_order import log_slope
from .kalman_loop import held_interval
from .metrics import Estimate, mean_ci, moving_average, rms, steady_windows, window_mask
from .paper import averaged_start_flux
from .settings import ENGINE, Setting, SettingError, Settings, each, non_negative, nonempty, positive, whole_steps
from .sweep import Case

#: Bump to invalidate the cached runs when what they compute changes.
VERSION = 1
COLUMNS = ("simulation", "experiment")
SWEEPS = ("eps", "power", "A0")
RULES = ("fixed", "scaled")
LOOPS = ("observer", "scheme")
PARAMS = {"simulation": SIMULATION_PARAMS, "experiment": EXPERIMENT_PARAMS}
OBSERVER = {"simulation": SIMULATION_TUNING, "experiment": EXPERIMENT_TUNING}
_RIG = EXPERIMENT_PARAMS
#: The sensorless scheme on each column's plant (module docstring).
SCHEME = {
    "simulation": SENSORLESS_TUNING,
    "experiment": SENSORLESS_TUNING.with_(A0=10.0, i_star=_RIG.flux_eq * _RIG.c / _RIG.k, R0=8.0),
}
#: (column, loop) -> the settings of its eps, its step and its simulated time.
SETUP = {
    ("simulation", "observer"): ("sim_eps", "sim_dt", "t_final"),
    ("experiment", "observer"): ("exp_eps", "exp_dt", "exp_t_final"),
    **{(c, "scheme"): ("scheme_eps", "scheme_dt", "t_final") for c in COLUMNS},
}
METRICS = ("bias", "slow", "jitter", "total", "track", "ball_ripple", "R_err")
NAMES = {"eps": "eps at fixed A0", "power": "eps at fixed power (A0 eps const)", "A0": "A0 at fixed eps"}
STEPS_MIN = 20
#: The noisy error's order is fitted over this many highest frequencies.
TAIL = 4
REFERENCE = (1.0, 4.0)  # the pulse reference's delay and period [s]


# -- settings ----------------------------------------------------------------------------------
def check_settings(s: dict) -> None:
    """Every eps against its step (>= 20 steps, ``d`` and the noise period whole steps) and the horizons."""
    for column in s["columns"]:
        for loop, tun in (("observer", OBSERVER[column]), ("scheme", SCHEME[column])):
            dt, t_final = step(s, column, loop), horizon(s, column, loop)
            whole_steps(t_final, dt, f"setting for {column}/{loop}: t_final")
            whole_steps(s["noise_period"], dt, f"setting 'noise_period' ({column}/{loop})")
            for eps in eps_list(s, column, loop):
                n = whole_steps(eps, dt, f"setting '{SETUP[column, loop][0]}' ({column}/{loop})")
                if n < STEPS_MIN:
                    raise SettingError(f"eps = {eps:g} s has {n} steps of {dt:g} s: at least {STEPS_MIN} needed")
                whole_steps(tun.n * eps, dt, f"the delay d = n eps ({column}/{loop}, eps = {eps:g})")
            if not steady_windows(t_final, *REFERENCE, s["ss_window"]):
                raise SettingError(f"{column}/{loop}: t_final = {t_final:g} s leaves no hold window after the first")


SETTINGS = Settings(
    Setting("columns", list(COLUMNS), "Table I's columns run", type=list[Literal[COLUMNS]], check=nonempty),
    Setting("sweeps", list(SWEEPS), "the sweeps (module docstring)", type=list[Literal[SWEEPS]], check=nonempty),
    Setting("rules", list(RULES), "the gain rules when eps or A0 change", type=list[Literal[RULES]], check=nonempty),
    Setting(
        "loops",
        list(LOOPS),
        "observer accuracy (state feedback) and/or the sensorless scheme's tracking",
        type=list[Literal[LOOPS]],
        check=nonempty,
    ),  # fmt: skip
    Setting(
        "sim_eps",
        [1 / 50, 1 / 100, 1 / 150, 1 / 300, 1 / 600, 1 / 1000, 1 / 1500],
        "simulation column: eps [s]",
        check=each(positive),
    ),  # fmt: skip
    Setting("exp_eps", [0.06, 0.04, 0.03, 0.02, 0.01, 0.005], "experiment column: eps [s]", check=each(positive)),
    Setting(
        "scheme_eps",
        [0.02, 0.01, 0.005, 0.004, 0.002],
        "the sensorless scheme, both columns: eps [s]",
        check=each(positive),
    ),  # fmt: skip
    Setting("A0_factors", [0.5, 1.0, 2.0, 4.0], "sweep A0: multiples of the column's A0", check=each(positive)),
    Setting("sim_dt", 1 / 30000, "RK4 step of the simulation column's observer runs [s]", check=positive),
    Setting("exp_dt", 1e-4, "RK4 step of the experiment column's observer runs [s]", check=positive),
    Setting("scheme_dt", 1e-4, "RK4 step of the sensorless scheme's runs [s]", check=positive),
    Setting("t_final", 5.0, "simulated time, simulation column and the scheme [s]", check=positive),
    Setting("exp_t_final", 7.0, "simulated time, experiment column's observer runs [s]", check=positive),
    Setting(
        "ss_window", 1.0, "length of each hold window: the end of each level after the first [s]", check=positive
    ),  # fmt: skip
    Setting("noise", 0.003, "half-width of the uniform current noise [A]", check=positive),
    Setting(
        "low_noise", 3e-4, "the observer's eps sweeps also at this noise half-width [A] (0: not)", check=non_negative
    ),  # fmt: skip
    Setting("noise_period", 1e-4, "seconds each noise sample is held (the sensor's period)", check=positive),
    Setting("seeds", [1, 2, 3], "the noise seeds", type=list[int], check=nonempty),
    Setting("quiet", True, "also run every point noise-free"),
    Setting("engine", "auto", "the simulation engine", type=ENGINE),
    check=check_settings,
)


def eps_list(s: dict, column: str, loop: str) -> list[float]:
    """The swept eps of ``column``'s ``loop``, with the nominal one, longest first."""
    nominal = base(column, loop).eps
    values = list(s[SETUP[column, loop][0]])
    if not any(math.isclose(e, nominal, rel_tol=1e-9) for e in values):
        values.append(nominal)
    return sorted(values, reverse=True)


def step(s: dict, column: str, loop: str) -> float:
    """The integration step of ``column``'s ``loop``."""
    return s[SETUP[column, loop][1]]


def horizon(s: dict, column: str, loop: str) -> float:
    """The simulated time of ``column``'s ``loop``."""
    return s[SETUP[column, loop][2]]


def base(column: str, loop: str) -> ObserverTuning | SensorlessTuning:
    """The nominal tuning of ``column``'s ``loop``."""
    return SCHEME[column] if loop == "scheme" else OBSERVER[column]


# -- the gain rules and one run ------------------------------------------------------------------
def tuning_at(column: str, loop: str, eps: float, A0: float, rule: str) -> ObserverTuning | SensorlessTuning:
    """The tuning at ``(eps, A0)`` under ``rule`` (module docstring).

    Examples
    --------
    >>> t = tuning_at("simulation", "observer", 1 / 600, 2.0, "scaled")
    >>> round(t.gamma * t.mean_S2 * t.eps, 6) == round(3890 * SIMULATION_TUNING.mean_S2 / 300, 6)
    True
    >>> round(tuning_at("simulation", "scheme", 0.005, 5.0, "scaled").rate)
    200
    """
    T0 = base(column, loop)
    changes: dict = {"eps": eps, "A0": A0}
    if rule == "scaled" and loop == "observer":
        changes["gamma"] = T0.gamma * (T0.eps / eps) * (T0.A0 / A0) ** 2
    if rule == "scaled" and loop == "scheme":
        changes["rate"] = T0.rate * T0.eps / eps
    return T0.with_(**changes)


def ripple_bias(column: str, eps: float, windows: list) -> float:
    """The noise-free bias at rest [m]: the ball's probing ripple read as ``yv - db (1 + K |x2| / lambda_a)``.

    ``db = g eps^2 / (2 pi^2)`` (docs/sensorless.md, section 1). The controller turns the ripple's momentum
    ``p~ = m x2~'`` into a flux ripple ``-K x2~`` in phase with ``S``: ``K = alpha + Kp m`` for the IDA-PBC,
    ``R |x2| gamma1 m / (k sqrt(2 m g / k))`` for the backstepping law; averaged over the hold ``windows``.

    Examples
    --------
    >>> round(ripple_bias("simulation", 0.01, [(2.0, 3.0)]) / -ripple_correction(9.81, 0.01), 2)
    3.93
    """
    P, delay, period = PARAMS[column], *REFERENCE
    out = []
    for _, b in windows:  # the level held at the window's end: -1 mm, then 0, ...
        x2 = P.c - (REFERENCE_HIGH if (b - 1e-9 - delay) % period < period / 2 else REFERENCE_LOW)
        if column == "simulation":
            K = IDA_PBC_GAINS["alpha"] + IDA_PBC_GAINS["Kp"] * P.m
        else:
            K = P.R * x2 * BACKSTEPPING_GAINS["gamma1"] * P.m / (P.k * math.sqrt(2 * P.m * P.g / P.k))
        out.append(1.0 + K * x2 / P.flux_eq)
    return -ripple_correction(P.g, eps) * float(np.mean(out))


def split_error(t: np.ndarray, e: np.ndarray, eps: float, mask: np.ndarray) -> dict[str, float]:
    """``bias``, ``slow``, ``jitter``, ``total`` of the error ``e`` over ``mask`` (module docstring).

    Examples
    --------
    >>> t = np.arange(0.0, 1.0, 1e-3)
    >>> m = split_error(t, 0.5 + np.sin(2 * np.pi * 50 * t), 0.02, t >= 0.1)
    >>> [round(m[k], 6) for k in ("bias", "slow", "jitter")]
    [0.5, 0.5, 0.707107]
    """
    ea = moving_average(t, e, eps)
    return {"bias": float(np.mean(ea[mask])), "slow": rms(ea, mask), "jitter": rms(e - ea, mask), "total": rms(e, mask)}


def build(column: str, loop: str, tun, noise: float, noise_period: float, seed: int):
    """The loop of one run: the observer watching state feedback, or the sensorless scheme."""
    P = PARAMS[column]
    kw = {"noise": noise, "noise_period": noise_period if noise else None, "seed": seed}
    if loop == "scheme":
        return sensorless_loop(params=P, tuning=tun, **kw)
    x0 = (averaged_start_flux(P, tun), 0.0, 0.0)
    if column == "experiment":
        return experiment_loop(tuning=tun, x0=x0, **kw)
    return paper_loop(tuning=tun, x0=x0, **kw)


def run_point(
    *, column: str, loop: str, eps: float, A0: float, rule: str, noise: float, noise_period: float, seed: int,
    t_final: float, dt: float, windows: list, engine: str = "auto",
) -> dict:  # fmt: skip
    """One run's metrics (:data:`METRICS`, ``held``, ``stop_t``), as arrays: what a sweep worker returns."""
    tun = tuning_at(column, loop, eps, A0, rule)
    sim = build(column, loop, tun, noise, noise_period, seed)
    warm_up(sim, engine)  # so that engine="auto" compiles, wherever the case runs
    out = {k: math.nan for k in METRICS} | {"held": 1.0, "stop_t": math.nan}
    try:
        res = sim.run(t_final, dt, record=["q", "q_hat", "q_ref", "R_hat"], engine=engine)
    except SimulationError as err:
        return {k: np.asarray(v) for k, v in (out | {"held": 0.0, "stop_t": float(err.t)}).items()}
    t, q = res.t, res["q"]
    mask = window_mask(t, windows)
    out.update(split_error(t, res["q_hat"] - q, eps, mask))
    out["track"] = rms(q - res["q_ref"], mask)
    out["ball_ripple"] = rms(q - moving_average(t, q, eps), mask)
    out["R_err"] = float(res["R_hat"][-1]) - PARAMS[column].R
    return {k: np.asarray(v) for k, v in out.items()}


# -- cases -------------------------------------------------------------------------------------------
def points(s: dict, column: str, loop: str) -> list[dict]:
    """``{"sweep", "eps", "A0"}`` of every point of ``column``'s ``loop``."""
    T0, out = base(column, loop), []
    for sweep in s["sweeps"]:
        if sweep == "A0":
            out += [{"sweep": sweep, "eps": T0.eps, "A0": f * T0.A0} for f in sorted(s["A0_factors"])]
        else:
            for e in eps_list(s, column, loop):
                out.append({"sweep": sweep, "eps": e, "A0": T0.A0 * (T0.eps / e if sweep == "power" else 1.0)})
    return out


def levels(s: dict, loop: str, sweep: str) -> dict[str, float]:
    """The noise levels of a sweep: ``quiet`` (if run), ``noisy`` and, for the observer's eps sweeps, ``low``."""
    out = {"quiet": 0.0} if s["quiet"] else {}
    out["noisy"] = s["noise"]
    if s["low_noise"] > 0 and loop == "observer" and sweep != "A0":
        out["low"] = s["low_noise"]
    return out


def cases(s: dict) -> list[dict]:
    """Every run's spec: column, loop, sweep, point, rule, noise level, noise and seed (noise-free: seed 0)."""
    out = []
    for column in s["columns"]:
        for loop in s["loops"]:
            for pt in points(s, column, loop):
                for rule in s["rules"]:
                    for level, noise in levels(s, loop, pt["sweep"]).items():
                        seeds = [0] if level == "quiet" else list(s["seeds"])
                        base = {"column": column, "loop": loop, "rule": rule, "level": level, "noise": noise, **pt}
                        out += [{**base, "seed": sd} for sd in seeds]
    return out


def to_case(s: dict, c: dict) -> Case:
    """The :class:`studies.sweep.Case` of spec ``c`` (the sweep label is not part of its key)."""
    column, loop = c["column"], c["loop"]
    t_final = horizon(s, column, loop)
    args = {
        "column": column, "loop": loop, "eps": float(c["eps"]), "A0": float(c["A0"]), "rule": c["rule"],
        "noise": float(c["noise"]), "noise_period": s["noise_period"], "seed": int(c["seed"]), "t_final": t_final, "dt": step(s, column, loop),
        "windows": [list(w) for w in steady_windows(t_final, *REFERENCE, s["ss_window"])],
    }  # fmt: skip
    label = f"{column}/{loop} eps={c['eps']:.4g} A0={c['A0']:.3g} {c['rule']} {c['level']} seed={c['seed']}"
    return Case({"study": "probing", "version": VERSION, **args}, run_point, {**args, "engine": s["engine"]}, label)


# -- aggregation ----------------------------------------------------------------------------------
def aggregate(s: dict, todo: list[dict], data: list[dict]) -> dict:
    """``{(column, loop, sweep, rule): [row per point]}``: each row the point, noise-free values and
    :func:`mean_ci` over the seeds (``held`` as an exact binomial interval)."""
    groups: dict = {}
    for c, d in zip(todo, data):
        g = groups.setdefault((c["column"], c["loop"], c["sweep"], c["rule"]), {})
        row = g.setdefault((c["eps"], c["A0"]), {"eps": c["eps"], "A0": c["A0"], "quiet": {}, "seeds": {}})
        values = {k: float(np.asarray(v)) for k, v in d.items()}
        if c["level"] == "quiet":
            row["quiet"] = values
        else:
            row["seeds"].setdefault(c["level"], []).append(values)
    out = {}
    for gk, rows in groups.items():
        out[gk] = []
        for row in rows.values():
            for level, seeds in row.pop("seeds").items():
                held = [v for v in seeds if v["held"]]
                row[level] = {k: mean_ci([v[k] for v in held]) for k in METRICS}
                row[f"held_{level}"] = held_interval(len(held), len(seeds))
            row["held"] = row.get("held_noisy")
            out[gk].append(row)
    return out


def trend(x: list[float], est: list[Estimate], more: str, less: str) -> str:
    """How a metric moves as ``x`` grows: the steps whose intervals are disjoint, in words.

    Examples
    --------
    >>> E = lambda v: Estimate(v, v - 0.1, v + 0.1, 0.95, 3)
    >>> trend([1, 2, 3], [E(1.0), E(2.0), E(2.05)], "up", "down")
    'up 1 -> 2 (x2), flat 2 -> 3'
    """
    parts = []
    for j in range(1, len(x)):
        a, b = est[j - 1], est[j]
        if not (math.isfinite(a.value) and math.isfinite(b.value)):
            parts.append(f"undefined {x[j - 1]:.4g} -> {x[j]:.4g}")
        elif b.low > a.high:
            parts.append(f"{more} {x[j - 1]:.4g} -> {x[j]:.4g} (x{b.value / a.value:.2g})")
        elif b.high < a.low:
            parts.append(f"{less} {x[j - 1]:.4g} -> {x[j]:.4g} (x{b.value / a.value:.2g})")
        else:
            parts.append(f"flat {x[j - 1]:.4g} -> {x[j]:.4g}")
    return ", ".join(parts)


def claim_verdict(rows: list[dict], level: str) -> dict:
    """Claim 5 on one eps sweep (rows longest eps first) at noise ``level``: from the lowest to the highest
    frequency, does the slow error fall (more accurate) and the jitter rise (more jittery)? A change counts
    when the intervals are disjoint. ``both``: the steps between neighbouring frequencies where both hold.

    Examples
    --------
    >>> r = [{"eps": e, "quiet": {"slow": s, "jitter": j}} for e, s, j in ((0.1, 2.0, 1.0), (0.01, 1.0, 3.0))]
    >>> v = claim_verdict(r, "quiet")
    >>> v["verdict"], v["both"]
    ('holds', [[10.0, 100.0]])
    """
    if level == "quiet":
        pick = lambda r, k: Estimate(*[r["quiet"].get(k, math.nan)] * 3, 1.0, 1)  # noqa: E731 (exact)
    else:
        pick = lambda r, k: r[level][k]  # noqa: E731
    better = lambda a, b: pick(b, "slow").high < pick(a, "slow").low  # noqa: E731
    shakier = lambda a, b: pick(b, "jitter").low > pick(a, "jitter").high  # noqa: E731
    lo, hi = rows[0], rows[-1]
    acc, jit = better(lo, hi), shakier(lo, hi)
    both = [[1 / a["eps"], 1 / b["eps"]] for a, b in zip(rows, rows[1:]) if better(a, b) and shakier(a, b)]
    verdict = "holds" if acc and jit else "holds in part" if acc or jit else "does not hold"
    return {
        "verdict": verdict, "more_accurate": acc, "more_jittery": jit, "both": both,
        "f_low": 1 / lo["eps"], "f_high": 1 / hi["eps"],
        "slow": [pick(lo, "slow").value, pick(hi, "slow").value],
        "jitter": [pick(lo, "jitter").value, pick(hi, "jitter").value],
    }  # fmt: skip


def best(rows: list[dict], metric: str, level: str = "noisy") -> dict | None:
    """The point of least mean ``metric`` at noise ``level`` among those where every seed held."""
    held = lambda r: r.get(f"held_{level}") is not None and r[f"held_{level}"].value == 1.0  # noqa: E731
    ok = [r for r in rows if held(r) and math.isfinite(r[level][metric].value)]
    if not ok:
        return None
    r = min(ok, key=lambda r: r[level][metric].value)
    return {"eps": r["eps"], "f": 1 / r["eps"], "A0": r["A0"], metric: r[level][metric].as_dict()}


# -- the study -----------------------------------------------------------------------------------------
def run(ctx: StudyContext) -> None:
    """Cases through the sweep runner, then the verdicts, the best trade-offs, tables and figures."""
    s = dict(ctx.settings)
    todo = cases(s)
    data = ctx.map([to_case(s, c) for c in todo])
    groups = aggregate(s, todo, data)
    verdicts = verdict_lines(s, groups)
    bests = best_points(s, groups)
    ctx.headline["verdicts"] = verdicts["data"]
    ctx.headline["best"] = bests
    ctx.headline["tables"] = {"/".join(k): [plain_row(r) for r in rows] for k, rows in groups.items()}
    report(ctx, s, groups, verdicts["lines"], bests)
    figures(ctx, s, groups)


def plain_row(r: dict) -> dict:
    """A row of :func:`aggregate` as plain data for summary.json."""
    out = {"eps": r["eps"], "A0": r["A0"], "quiet": r["quiet"]}
    for level in ("noisy", "low"):
        if level in r:
            out[level] = {k: e.as_dict() for k, e in r[level].items()}
            out[f"held_{level}"] = r[f"held_{level}"].as_dict()
    return out


def orders(rows: list[dict], level: str) -> dict:
    """Log-log slopes in eps (:func:`studies.eps_order.log_slope`): noise-free, of ``|bias|`` over the whole sweep;
    with noise, of ``total`` over the :data:`TAIL` highest frequencies (where the noise dominates)."""
    eps = np.array([r["eps"] for r in rows])
    if level == "quiet":
        return {"|bias|": log_slope(eps, [abs(r["quiet"].get("bias", math.nan)) for r in rows]).as_dict()}
    return {"total (tail)": log_slope(eps[-TAIL:], [r[level]["total"].value for r in rows][-TAIL:]).as_dict()}


def level_name(s: dict, level: str) -> str:
    """``noise-free``, or the noise level in mA."""
    return "noise-free" if level == "quiet" else f"{1e3 * s['noise' if level == 'noisy' else 'low_noise']:g} mA noise"


def verdict_lines(s: dict, groups: dict) -> dict:
    """Claim 5 per column, gain rule, eps sweep and noise level, as sentences and as data."""
    lines, out = [], {}
    for (column, loop, sweep, rule), rows in groups.items():
        if loop != "observer" or sweep == "A0" or len(rows) < 2:
            continue
        for level in [lv for lv in ("quiet", "noisy", "low") if lv in levels(s, loop, sweep)]:
            v = claim_verdict(rows, level)
            v["orders"] = orders(rows, level)
            out[f"{column}/{sweep}/{rule}/{level}"] = v
            both = ", ".join(f"{a:.4g} -> {b:.4g}" for a, b in v["both"]) or "none"
            lines.append(
                f"* {column}, {NAMES[sweep]}, {rule} gains, {level_name(s, level)}: **{v['verdict']}** from "
                f"{v['f_low']:.4g} to {v['f_high']:.4g} Hz: slow error {1e3 * v['slow'][0]:.3g} -> "
                f"{1e3 * v['slow'][1]:.3g} mm ({'more accurate' if v['more_accurate'] else 'not more accurate'}), "
                f"jitter {1e3 * v['jitter'][0]:.3g} -> {1e3 * v['jitter'][1]:.3g} mm "
                f"({'more jittery' if v['more_jittery'] else 'not more jittery'}); both between neighbours "
                f"[Hz]: {both}. Orders in eps: "
                + ", ".join(
                    f"{k} {e['value']:.2f} [{e['low']:.2f}, {e['high']:.2f}]" for k, e in v["orders"].items()
                )  # fmt: skip
            )
            if level != "quiet" and len(rows) > 2:
                f = [1 / r["eps"] for r in rows]
                for k in ("slow", "jitter"):
                    lines.append(f"  * {k}, step by step [Hz]: {trend(f, [r[level][k] for r in rows], 'up', 'down')}")
    return {"lines": lines, "data": out}


def best_points(s: dict, groups: dict) -> dict:
    """Per column and noise level: the observer point of least total error, the scheme's of least tracking RMS."""
    out: dict = {}
    for column in s["columns"]:
        for loop, metric, level in (("observer", "total", "noisy"), ("observer", "total", "low"),
                                    ("scheme", "track", "noisy")):  # fmt: skip
            cands = []
            for (c, lp, sweep, rule), rows in groups.items():
                if (c, lp) == (column, loop) and level in levels(s, loop, sweep):
                    b = best(rows, metric, level)
                    if b:
                        cands.append({**b, "sweep": sweep, "rule": rule, "level": level})
            if cands:
                out[f"{column}/{loop}/{level}"] = min(cands, key=lambda b: b[metric]["value"])
    return out


def gain_of(column: str, loop: str, row: dict, rule: str) -> float:
    """The demodulation gain of a row: ``gamma`` (observer) or the rate ``gamma <S^2>`` (scheme)."""
    t = tuning_at(column, loop, row["eps"], row["A0"], rule)
    return t.gamma if loop == "observer" else t.rate


def table_rows(column: str, loop: str, rule: str, rows: list[dict], windows: list) -> list[dict]:
    """A report table of one sweep: in mm, noise-free and noisy (mean [95 % interval] over the seeds); the
    noise-free bias against :func:`ripple_bias` over the hold ``windows``."""
    mm = lambda e: f"{1e3 * e.value:.3g} [{1e3 * e.low:.3g}, {1e3 * e.high:.3g}]"  # noqa: E731
    q = lambda r, k: f"{1e3 * r['quiet'][k]:.3g}" if r["quiet"] and math.isfinite(r["quiet"][k]) else "-"  # noqa: E731
    out = []
    for r in rows:
        row = {"1/eps [Hz]": f"{1 / r['eps']:.4g}", "A0 [V]": f"{r['A0']:.3g}"}
        row["gamma" if loop == "observer" else "rate [1/s]"] = f"{gain_of(column, loop, r, rule):.4g}"
        if loop == "observer":
            row |= {"bias, quiet [mm]": q(r, "bias"), "slow, quiet": q(r, "slow"), "jitter, quiet": q(r, "jitter")}
            pred = ripple_bias(column, r["eps"], windows)
            row["bias / predicted"] = f"{r['quiet']['bias'] / pred:.3g}" if r["quiet"] else "-"
            row |= {"bias, noisy": mm(r["noisy"]["bias"]), "slow, noisy": mm(r["noisy"]["slow"])}
            row |= {"jitter, noisy": mm(r["noisy"]["jitter"]), "total, noisy": mm(r["noisy"]["total"])}
            if "low" in r:
                row |= {"slow, low noise": mm(r["low"]["slow"]), "jitter, low noise": mm(r["low"]["jitter"])}
        else:
            held = f"{round(r['held'].value * r['held'].n)}/{r['held'].n}" if r["held"] else "-"
            row |= {
                "held (noisy)": held,
                "tracking, quiet [mm]": q(r, "track"),
                "tracking, noisy": mm(r["noisy"]["track"]),
            }
            row |= {"estimate slow, noisy": mm(r["noisy"]["slow"]), "estimate jitter, noisy": mm(r["noisy"]["jitter"])}
            row |= {"ball ripple, quiet": q(r, "ball_ripple")}
        out.append(row)
    return out


def summary_lines(s: dict, verdicts: dict, bests: dict) -> list[str]:
    """Per column: how many sweeps (x rule x noise level) the claim holds on, the noise-free bias order, the optimum."""
    out = []
    for column in s["columns"]:
        mine = {k: v for k, v in verdicts.items() if k.startswith(column + "/")}
        if not mine:
            continue
        counts = {w: sum(v["verdict"] == w for v in mine.values()) for w in ("holds", "holds in part", "does not hold")}
        quiet = [v for k, v in mine.items() if k.endswith("/quiet")]
        noisy = [v for k, v in mine.items() if not k.endswith("/quiet")]
        line = (
            f"* **{column}**: claim 5 holds over the whole sweep in {counts['holds']} of {len(mine)} cases (sweep x "
            f"gain rule x noise level), in part in {counts['holds in part']}, not in {counts['does not hold']}. "
            f"Noise-free the estimate is more accurate at higher frequency in {sum(v['more_accurate'] for v in quiet)} "
            f"of {len(quiet)} (bias order in eps "
            + ", ".join(f"{v['orders']['|bias|']['value']:.2f}" for v in quiet)
            + f"); with noise it is more jittery in {sum(v['more_jittery'] for v in noisy)} of {len(noisy)} and more "
            f"accurate in {sum(v['more_accurate'] for v in noisy)} of {len(noisy)}."
        )
        b = bests.get(f"{column}/observer/noisy")
        if b:
            line += (
                f" Least total error with {level_name(s, 'noisy')}: {1e3 * b['total']['value']:.3g} mm at "
                f"{b['f']:.4g} Hz, A0 = {b['A0']:.3g} V."
            )
        out.append(line)
    return out


def report(ctx: StudyContext, s: dict, groups: dict, lines: list[str], bests: dict) -> None:
    """``report.md``: the verdicts, the definitions, the best trade-offs, every sweep's table."""
    ctx.write("## Verdict on claim 5\n\n" + "\n".join(summary_lines(s, ctx.headline["verdicts"], bests)))
    ctx.write("## Claim 5, sweep by sweep\n\n" + "\n".join(lines))
    best_lines = []
    for k, b in bests.items():
        metric = "track" if "/scheme/" in k else "total"
        e = b[metric]
        best_lines.append(
            f"* {k} ({level_name(s, b['level'])}): 1/eps = {b['f']:.4g} Hz, A0 = {b['A0']:.3g} V "
            f"({NAMES[b['sweep']]}, {b['rule']} gains): "
            f"{'total position-estimate error' if metric == 'total' else 'tracking RMS'} "
            f"{1e3 * e['value']:.3g} mm [{1e3 * e['low']:.3g}, {1e3 * e['high']:.3g}]"
        )
    ctx.write("## Best trade-off (least mean over the seeds, every seed held)\n\n" + "\n".join(best_lines))
    ctx.write(
        "## Definitions and set-up\n\n"
        "`e = q_hat - q`; `e_avg` its causal moving average over one probing period; over the hold windows "
        f"(the last {s['ss_window']:g} s of each level after the first): bias = mean of `e_avg`, slow = RMS of "
        "`e_avg`, jitter = RMS of `e - e_avg`, total = RMS of `e`. Fixed power: `A0 eps` constant (the current "
        "ripple, the probing's ohmic power and the demodulated signal `eps S yv` are then the same at every eps; "
        "docs/probing.md). Gains `fixed`: the column's; `scaled`: `gamma <S^2> eps` constant (the scheme: "
        f"`rate eps` constant). Noise: uniform +-{1e3 * s['noise']:g} mA sampled every {s['noise_period']:g} s, "
        f"seeds {s['seeds']}; intervals: 95 % Student t over the seeds (held counts: exact binomial). Claim 5 "
        "compares the lowest and the highest frequency of each eps sweep; a change counts when the intervals "
        "are disjoint (noise-free values are exact)."
    )
    for (column, loop, sweep, rule), rows in groups.items():
        title = f"{column}, {'observer under state feedback' if loop == 'observer' else 'sensorless scheme'}"
        windows = steady_windows(horizon(s, column, loop), *REFERENCE, s["ss_window"])
        ctx.write(
            f"## {title}: {NAMES[sweep]}, {rule} gains\n\n" + table(table_rows(column, loop, rule, rows, windows))
        )


def figures(ctx: StudyContext, s: dict, groups: dict) -> None:
    """Per column: slow error and jitter against 1/eps at each noise level (observer), the scheme's tracking."""
    plt = matplotlib_pyplot()
    for column in s["columns"]:
        obs = {k: v for k, v in groups.items() if k[:2] == (column, "observer") and k[2] != "A0"}
        lvls = [lv for lv in ("quiet", "noisy", "low") if any(lv in levels(s, "observer", k[2]) for k in obs)]
        if obs:
            fig, ax = plt.subplots(2, len(lvls), figsize=(5 * len(lvls), 7.5), squeeze=False)
            for (_, _, sweep, rule), rows in obs.items():
                f = [1 / r["eps"] for r in rows]
                for j, level in enumerate(lvls):
                    for i, k in enumerate(("slow", "jitter")):
                        y = [r["quiet"].get(k, math.nan) if level == "quiet" else r[level][k].value for r in rows]
                        ax[i, j].loglog(f, 1e3 * np.asarray(y), "o-", label=f"{NAMES[sweep]}, {rule}")
            for j, level in enumerate(lvls):
                for i, k in enumerate(("slow error", "jitter")):
                    ax[i, j].set_xlabel("1/eps [Hz]"), ax[i, j].set_ylabel(f"{k} [mm]")
                    ax[i, j].set_title(f"{column}, {level_name(s, level)}", fontsize=9)
                    ax[i, j].grid(True, which="both", alpha=0.3)
            ax[0, 0].legend(fontsize=7)
            fig.tight_layout()
            ctx.figure(fig, f"observer_{column}", f"{column}: position-estimate slow error and jitter against 1/eps")
        sch = {k: v for k, v in groups.items() if k[:2] == (column, "scheme")}
        if sch:
            fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
            for (_, _, sweep, rule), rows in sch.items():
                x = [r["A0"] for r in rows] if sweep == "A0" else [1 / r["eps"] for r in rows]
                y = [1e3 * r["noisy"]["track"].value for r in rows]
                ax[1 if sweep == "A0" else 0].loglog(x, y, "o-", label=f"{NAMES[sweep]}, {rule}")
            for a, xl in zip(ax, ("1/eps [Hz]", "A0 [V]")):
                a.set_xlabel(xl), a.set_ylabel("tracking RMS in the holds [mm] (noisy)"), a.grid(True, which="both")
                a.legend(fontsize=7)
            fig.tight_layout()
            ctx.figure(fig, f"scheme_{column}", f"{column}: the sensorless scheme's tracking RMS")
