"""Study ``digital``: the flux-based sensorless loop with its observer and controller at a sample rate
(issue 17, item 2; docs/digital.md).

The observer and the controller run as one discrete block (:class:`blocks.maglev.digital.DigitalSensorless`,
:func:`systems.maglev.digital_loop.digital_loop`) every ``Ts``: the current read through a 12-bit ADC
over ``adc_range``, the command applied one sample later and held (a zero-order hold), the probing
generated at the same rate. Two columns: the paper's simulation plant (Table I) with the scheme's
tuning, and the rig's plant (Table I, second column) with the same tuning, the resistance gain scaled
to its equilibrium current and ``R_hat(0) = exp_R0 R``. Two voltage sources for the flux observer:
its own command (a current ADC only: what issue 17 asks) and a sample of the coil voltage (a second ADC).

Per rate, column and voltage:

* held or lost over ``seeds`` noise seeds (exact binomial intervals), tracking and hold errors
  (Student-t intervals over the held runs);
* the sampled-data margins at the controller's output ``ctrl.u_C`` (the probing passes the cut) from
  the bridge's exact discrete-time loop transfer (``systems.bridge.loop_transfer``), with the probing
  off (``A0 = 0``: the fast loop; the probing's O(A0^2) effect on it is not in the model) at the
  levitated rest, ``R_hat = R``, ``t = t_lin``; the margins are read on a dense grid of ``L(e^{jwTs})``
  (:func:`grid_margins`; the test checks them against ``systems.bridge.margins``);
* bracketing simulations: the full loop (probing, ADC, noise seed 0), started where the margins are
  computed (``R_hat(0) = R``, the gains at ``L1``, ``q_ref = 0``), with an extra gain or delay on ``u_C``
  switched in at ``perturb_at``, inside and outside each finite margin (gains ``g^(1 -+ bracket)``;
  delays ``n Ts`` and ``(n + 1) Ts``, the model's last stable and first unstable whole-sample delay), held
  or lost;
* the cost per sample of the compiled observer step (numba, this machine) and its operation count.
"""

from __future__ import annotations

import math
import time

import numpy as np

from blocks import Constant
from blocks.maglev import EXPERIMENT_PARAMS, SIMULATION_PARAMS
from systems.bridge import loop_transfer
from systems.maglev.digital_loop import ADC_BITS, ADC_RANGE, VOLTAGES, digital_loop
from systems.maglev.sensorless import SENSORLESS_TUNING

from .common import StudyContext, loop_case, matplotlib_pyplot, run_loops, table
from .kalman_loop import held_interval, metrics
from .metrics import LEVEL, Estimate, mean_ci, steady_windows
from .settings import ENGINE, Setting, SettingError, Settings, each, length, nonempty, positive
from .sweep import Builder

VERSION = 1
P, E, T = SIMULATION_PARAMS, EXPERIMENT_PARAMS, SENSORLESS_TUNING
COLUMNS = ("simulation", "experiment")
RECORD = ["q", "q_ref", "q_hat", "R", "R_hat", "u_C", "i_meas"]


def check_settings(s: dict) -> None:
    """Each rate's period divides ``d`` and leaves at least 2 samples per probing period; a usable ADC range."""
    for rate in s["rates"]:
        n = T.d * rate
        if abs(n - round(n)) > 1e-9 * n or round(T.eps * rate) < 3:
            raise SettingError(
                f"setting 'rates': {rate!r} Hz: 1 / rate must divide d = {T.d:g} s with 3 or more samples per "
                f"probing period (e.g. 20000, 10000, 5000, 2000, 1000, 500, 400)"
            )
    low, high = s["adc_range"]
    if not low < high:
        raise SettingError(f"setting 'adc_range' = {s['adc_range']!r}: must be [low, high] with low < high")


SETTINGS = Settings(
    Setting(
        "rates",
        [20000.0, 10000.0, 5000.0, 2000.0, 1000.0, 500.0, 400.0],
        "sample rates of the observer and controller [Hz]",
        check=(nonempty, each(positive)),
    ),
    Setting("columns", list(COLUMNS), "the plants: the paper's simulation column and its rig", check=nonempty),
    Setting("voltages", list(VOLTAGES), "what the flux observer integrates: its command, or a measured sample"),
    Setting("t_final", 5.0, "simulated time of each run [s] (0 / -1 mm pulse, period 4 s, from 1 s)", check=positive),
    Setting("dt", 1e-4, "the largest RK4 step [s]; runs use min(dt, Ts)", check=positive),
    Setting("seeds", 5, "noise seeds per case", check=positive),
    Setting("noise", 0.003, "half-width of the uniform analog current noise, simulation column [A]", check=positive),
    Setting("exp_noise", 0.001, "the same for the rig's column [A] (docs/digital.md: same position noise)"),
    Setting("exp_R0", 0.8, "the rig's R_hat(0) over its R (the simulation column: 2 / 2.52 = 0.79)", check=positive),
    Setting("noise_period", 1e-4, "seconds each analog noise sample is held", check=positive),
    Setting("adc_range", list(ADC_RANGE), "the current ADC's range [A]", check=length(2)),
    Setting("adc_bits", ADC_BITS, "the current ADC's resolution [bits]", check=positive),
    Setting(
        "bracket",
        0.2,
        "bracketing runs: gain margins g^(1 -+ bracket); delays: the model's last stable and first unstable sample",
        check=positive,
    ),
    Setting("perturb_at", 1.0, "bracketing runs: when the extra gain or delay is switched in [s]", check=positive),
    Setting("t_lin", 10.0, "where the loops are linearized [s] (the schedule at L1)", check=positive),
    Setting("ss_window", 1.0, "hold window: the end of each reference level after the first [s]", check=positive),
    Setting("lost_below", -P.c, "a ball below this position is lost [m]"),
    Setting("cost_samples", 200000, "samples of the compiled step's timing loop", check=positive),
    Setting("engine", "auto", "simulation engine", type=ENGINE),
    check=check_settings,
)


# -- the loops ----------------------------------------------------------------------------------------
def column(name: str, s: dict) -> tuple:
    """``(plant, tuning, noise)`` of a column: the rig's resistance gain scaled to its own equilibrium current."""
    if name == "simulation":
        return P, T, s["noise"]
    return E, T.with_(i_star=E.current_eq(0.0), R0=s["exp_R0"] * E.R), s["exp_noise"]


def build(spec: dict):
    """The loop of one run ``spec`` (plain data: column, rate, voltage, seed, gain, delay, settings)."""
    s = spec["settings"]
    plant, tuning, noise = column(spec["column"], s)
    noise = 0.0 if spec.get("quiet") else noise
    reference = None
    if spec.get("at_rest"):  # where the margins are computed: R known, the gains settled, q_ref = 0
        tuning, reference = tuning.with_(R0=plant.R, schedule=False), Constant(0.0)
    return digital_loop(
        1.0 / spec["rate"],
        params=plant,
        tuning=tuning,
        noise=noise,
        seed=spec["seed"],
        noise_period=s["noise_period"],
        adc_range=tuple(s["adc_range"]),
        adc_bits=s["adc_bits"],
        gain=spec.get("gain", 1.0),
        delay=spec.get("delay", 0.0),
        perturb_at=spec["perturb_at"],
        voltage=spec["voltage"],
        reference=reference,
    )


def step(rate: float, dt: float) -> float:
    """The run's RK4 step: ``dt``, or the sample period if shorter."""
    return min(dt, 1.0 / rate)


def linear_loop(name: str, voltage: str, rate: float, s: dict):
    """The loop the bridge linearizes: no probing, no ADC, no noise, at rest with ``R_hat = R``.

    With ``A0 = 0`` the regressor is zero and the Lemma-1 buffer drives nothing, so its length does not
    enter the model: it is built with ``d = Ts`` (a 3-sample buffer; the test checks the equality).
    """
    plant, tuning, _ = column(name, s)
    Ts = 1.0 / rate
    return digital_loop(
        Ts, params=plant, tuning=tuning.with_(R0=plant.R, eps=Ts, n=1), adc=False, probing=False, voltage=voltage
    )


def grid_margins(L, points: int = 20000) -> dict:
    """Gain margins down and up, the least phase margin, its crossover and the delay margin of a discrete ``L``.

    Read from ``L(e^{j w Ts})`` on a log grid from 0.1 rad/s to 0.999 of the Nyquist frequency, crossings
    linearly interpolated: ``gain_up`` the least ``1 / |L|`` > 1 where the phase crosses -180 deg,
    ``gain_down`` the largest < 1; ``phase`` the ``180 + arg L`` of least magnitude where ``|L| = 1``,
    at ``w_c``; ``delay_at_phase = phase / w_c`` (optimistic when another crossover closes first) and
    ``delay_crossovers``, the least of each crossover's phase margin over its frequency (what
    ``systems.bridge.margins`` reports). The closed loop ``1 / (1 + L)`` is judged from
    its eigenvalues (``A - B (1 + D)^-1 C``) but those within 1e-7 of ``z = 1`` (``neutral``: with the
    probing off, the flux error is not observed and stays where it is); ``delay_samples`` is the
    largest number ``n`` of whole samples of extra delay ``z^-n`` that keeps it stable (exact; -1 if
    it is unstable without), and ``delay = n Ts`` the delay margin this study reports.
    """
    Ts = L.dt
    w = np.logspace(-1, np.log10(0.999 * math.pi / Ts), points)
    A, B, C, D = prune(*(np.asarray(M, dtype=float) for M in (L.A, L.B, L.C, L.D)))
    z = np.exp(1j * w * Ts)
    lu = scipy_lu(A)
    H = np.array([(C @ lu(zi, B)).item() for zi in z]) + D.item()
    out = {"gain_down": math.nan, "gain_up": math.nan, "phase": math.nan, "crossover": math.nan, "delay": math.nan}
    im = H.imag
    for j in np.nonzero((np.sign(im[:-1]) != np.sign(im[1:])) & (H.real[:-1] < 0))[0]:
        f = im[j] / (im[j] - im[j + 1])
        g = 1.0 / abs(H[j].real + f * (H[j + 1].real - H[j].real))
        if g > 1.0:
            out["gain_up"] = g if math.isnan(out["gain_up"]) else min(out["gain_up"], g)
        else:
            out["gain_down"] = g if math.isnan(out["gain_down"]) else max(out["gain_down"], g)
    mag = np.abs(H) - 1.0
    taus = []
    for j in np.nonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))[0]:
        f = mag[j] / (mag[j] - mag[j + 1])
        wc = w[j] + f * (w[j + 1] - w[j])
        ph = math.degrees(np.angle(H[j] + f * (H[j + 1] - H[j])))
        pm = (ph % 360.0) - 180.0
        taus.append(math.radians(pm % 360.0) / wc)
        if math.isnan(out["phase"]) or abs(pm) < abs(out["phase"]):
            out["phase"], out["crossover"] = pm, wc
    out["delay_at_phase"] = math.radians(out["phase"]) / out["crossover"] if out["phase"] > 0 else math.nan
    out["delay_crossovers"] = min(taus) if taus else math.nan  # systems.bridge.delay_margin's reading
    out["closed_rho"], out["neutral"] = closed_radius(A, B, C, D, 0)
    out["closed_loop_stable"] = bool(out["closed_rho"] < 1.0)
    n = 0
    while n < 1000 and closed_radius(A, B, C, D, n + 1)[0] < 1.0:
        n += 1
    out["delay_samples"] = n if out["closed_loop_stable"] else -1
    out["delay"] = n * Ts if out["closed_loop_stable"] else math.nan
    return out


def closed_radius(A, B, C, D, n: int) -> tuple[float, int]:
    """The spectral radius of ``1 / (1 + L z^-n)`` but its neutral modes (within 1e-7 of ``z = 1``), and their count."""
    if n:  # n registers in front of L: w[k] = u[k - n]
        m = A.shape[0]
        Aa = np.zeros((m + n, m + n))
        Aa[:m, :m], Aa[:m, m + n - 1 : m + n] = A, B
        for j in range(1, n):
            Aa[m + j, m + j - 1] = 1.0
        Ba = np.zeros((m + n, 1))
        Ba[m, 0] = 1.0
        Ca = np.hstack([C, D @ np.eye(1, n, n - 1)])
        A, B, C, D = Aa, Ba, Ca, np.zeros_like(D)
    ev = np.linalg.eigvals(A - B @ np.linalg.solve(np.eye(D.shape[0]) + D, C))
    neutral = np.abs(ev - 1.0) < 1e-7
    return (float(np.max(np.abs(ev[~neutral]))) if (~neutral).any() else 0.0), int(neutral.sum())


def prune(A, B, C, D, tol: float = 1e-12):
    """``(A, B, C, D)`` without the states no input reaches or no output sees, which leaves the transfer exact.

    A state is dropped when its row of ``A`` (but its own entry) and of ``B`` vanish (it stays at its zero
    deviation), or its column of ``A`` (but its own entry) and of ``C`` (nothing reads it), to ``tol`` of
    the largest entry; repeated until none is. With the probing off these are the flux-error gradient
    and the Lemma-1 buffer (eigenvalues 1), which would make ``z I - A`` singular at ``z = 1``.
    """
    keep = list(range(A.shape[0]))
    scale = tol * max(1.0, np.abs(A).max(), np.abs(B).max(), np.abs(C).max())
    changed = True
    while changed:
        changed = False
        for j in list(keep):
            others = [i for i in keep if i != j]
            unreached = np.all(np.abs(A[j, others]) <= scale) and np.all(np.abs(B[j]) <= scale)
            unseen = np.all(np.abs(A[others, j]) <= scale) and np.all(np.abs(C[:, j]) <= scale)
            if unreached or unseen:
                keep.remove(j)
                changed = True
    ix = np.ix_(keep, keep)
    return A[ix], B[keep], C[:, keep], D


def scipy_lu(A: np.ndarray):
    """A solver of ``(z I - A) x = B`` for many ``z``: ``A`` reduced to Hessenberg form once."""
    import scipy.linalg

    H, Q = scipy.linalg.hessenberg(A, calc_q=True)
    n = A.shape[0]

    def solve(z, B):
        return Q @ scipy.linalg.solve(z * np.eye(n) - H, Q.conj().T @ B)

    return solve


def sampled_margins(name: str, voltage: str, rate: float, s: dict) -> dict:
    """The bridge's exact discrete-time loop transfer at ``ctrl.u_C`` and its :func:`grid_margins`."""
    L = loop_transfer(linear_loop(name, voltage, rate, s), at="ctrl.u_C", t=s["t_lin"], x="initial")
    return {**grid_margins(L), "states": int(L.nstates), "pruned": int(L.nstates) - prune_count(L)}


def prune_count(L) -> int:
    """The states :func:`prune` keeps."""
    return prune(*(np.asarray(M, dtype=float) for M in (L.A, L.B, L.C, L.D)))[0].shape[0]


# -- cases ---------------------------------------------------------------------------------------------
def spec_of(s: dict, name: str, voltage: str, rate: float, seed: int, **extra) -> dict:
    """A run's spec: its loop, seed, perturbation, the settings it depends on, its step ``dt``."""
    keep = ("noise", "exp_noise", "exp_R0", "noise_period", "adc_range", "adc_bits")
    return {
        "dt": step(rate, s["dt"]),
        "perturb_at": s["perturb_at"],
        "column": name,
        "voltage": voltage,
        "rate": rate,
        "seed": seed,
        "settings": {k: s[k] for k in keep},
        **extra,
    }


def brackets(m: dict, b: float, dt: float) -> list[tuple[str, str, dict]]:
    """``(margin, inside/outside, change)`` of the bracketing runs of one loop's margins ``m``."""
    out = []
    for margin, name in (("gain up", "gain_up"), ("gain down", "gain_down")):
        g = m[name]  # inside and outside on the log scale: g^(1 -+ b), between 1 and g and beyond it
        if math.isfinite(g):
            out += [(margin, "inside", {"gain": g ** (1 - b)}), (margin, "outside", {"gain": g ** (1 + b)})]
    if m["delay_samples"] >= 0:  # exact on the model: n samples stable, n + 1 not
        n = m["delay_samples"]
        if n > 0:
            out.append(("delay", "inside", {"delay": n * dt}))
        out.append(("delay", "outside", {"delay": (n + 1) * dt}))
    return out


def run_cases(ctx: StudyContext, s: dict, todo: list[dict]) -> list[dict]:
    cases = []
    for c in todo:
        dt = step(c["spec"]["rate"], s["dt"])
        every = max(1, round(1e-3 / dt))
        key = {"study": "digital", "version": VERSION, "spec": c["spec"]}
        label = f"{c['spec']['column']}, {c['spec']['voltage']}, {c['spec']['rate']:g} Hz, {c.get('what', 'seed')}"
        cases.append(
            loop_case(key, Builder.of(build, spec=c["spec"]), s["t_final"], dt, RECORD, every, s["engine"], label)
        )
    runs = run_loops(ctx, cases)
    return [{**c, **metrics(d, s["windows"], s["lost_below"]), "stop_msg": d["_stop_msg"]} for c, d in zip(todo, runs)]


# -- cost per sample -------------------------------------------------------------------------------
def step_cost(rate: float, samples: int) -> float:
    """Nanoseconds per call of the compiled update (and output) kernel of the block, in a numba loop."""
    import numba

    from systems.maglev.digital_loop import digital_controller

    b = digital_controller(1.0 / rate)
    upd, out = numba.njit(b.update), numba.njit(b.output)

    @numba.njit
    def loop(x, xn, u, p, y, Ts, n):
        t = 0.0
        for _ in range(n):
            out(t, x, u, p, y)
            upd(t, x, u, p, xn)
            x, xn = xn, x
            t += Ts
        return x[0]

    x, xn, y = b.x0.copy(), b.x0.copy(), np.zeros(7)
    u, p = np.array([P.current_eq(0.0), 0.0, 0.0]), b.p.copy()
    loop(x, xn, u, p, y, 1.0 / rate, 10)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        loop(x, xn, u, p, y, 1.0 / rate, samples)
        best = min(best, time.perf_counter() - t0)
    return 1e9 * best / samples


#: The update's arithmetic per sample (counted in blocks/maglev/digital.py), for a microcontroller's budget.
OPERATIONS = {
    "sin/cos": "4 (3 in the update, 1 in the output)",
    "exp": "3 (2 of constants)",
    "divisions": "about 14 (9 of constants)",
    "multiplications and additions": "about 60",
    "buffer accesses": "4",
}


# -- the study ---------------------------------------------------------------------------------------
def run(ctx: StudyContext) -> None:
    """Run the study into ``ctx`` (module docstring)."""
    s = dict(ctx.settings)
    s["windows"] = steady_windows(s["t_final"], 1.0, 4.0, s["ss_window"])
    loops = [(c, v, r) for c in s["columns"] for v in s["voltages"] for r in s["rates"]]
    marg = {key: sampled_margins(*key, s) for key in loops}
    todo = [
        {"loop": key, "what": f"seed {seed}", "spec": spec_of(s, *key, seed)}
        for key in loops
        for seed in range(s["seeds"])
    ]
    bracket_todo = []
    for key in loops:
        for margin, side, change in brackets(marg[key], s["bracket"], 1.0 / key[2]):
            for quiet in (False, True):
                bracket_todo.append(
                    {
                        "loop": key,
                        "what": f"{margin} {side}{', noise-free' if quiet else ''}",
                        "margin": margin,
                        "side": side,
                        "quiet": quiet,
                        "change": change,
                        "spec": spec_of(s, *key, 0, at_rest=True, quiet=quiet, **change),
                    }
                )
    done = run_cases(ctx, s, todo + bracket_todo)
    runs, bracket_runs = done[: len(todo)], done[len(todo) :]
    per = {key: [r for r in runs if r["loop"] == key] for key in loops}
    cost = {r: step_cost(r, s["cost_samples"]) for r in (max(s["rates"]), 1000.0)}
    report(ctx, s, loops, per, marg, bracket_runs, cost)
    figures(ctx, s, loops, per, marg)


def summary(rs: list[dict]) -> dict:
    held = [r for r in rs if r["held"]]
    nan = Estimate(math.nan, math.nan, math.nan, LEVEL, 0)
    out = {"held": held_interval(len(held), len(rs)), "lost_at": [r["t_loss"] for r in rs if not r["held"]]}
    for m in ("track_rms", "track_rms_hold", "q_err_rms_hold", "uC_rms"):
        out[m] = mean_ci([r[m] for r in held]) if held else nan
    return out


def meets(m: dict) -> bool:
    """Gain >= 2 both ways (up >= 2, down <= 0.5 or none), phase >= 30 deg, closed loop stable."""
    up_ok = math.isnan(m["gain_up"]) or m["gain_up"] >= 2.0
    down_ok = math.isnan(m["gain_down"]) or m["gain_down"] <= 0.5
    return bool(m["closed_loop_stable"] and up_ok and down_ok and m["phase"] >= 30.0)


def lowest(rates, ok) -> float:
    """The lowest rate from which every higher rate is ``ok`` (NaN if the highest is not)."""
    best = math.nan
    for r in sorted(rates, reverse=True):
        if not ok(r):
            break
        best = r
    return best


def report(ctx, s, loops, per, marg, bracket_runs, cost) -> None:
    ctx.write(
        f"Plants: Table I, columns {s['columns']}. Scheme of docs/sensorless.md at each rate (docs/digital.md). "
        f"Current ADC: {s['adc_bits']} bits over {s['adc_range']} A (LSB {1e3 * (s['adc_range'][1] - s['adc_range'][0]) / 2 ** s['adc_bits']:.3g} mA). "
        f"Analog current noise uniform +-{1e3 * s['noise']:g} mA (rig: +-{1e3 * s['exp_noise']:g} mA) held "
        f"{1e3 * s['noise_period']:g} ms. {s['t_final']:g} s runs, 0 / -1 mm pulse reference, {s['seeds']} seeds; "
        f"RK4 at min({s['dt']:g} s, Ts). Intervals: {100 * LEVEL:g} % (held: Clopper-Pearson; means: Student t "
        f"over the held runs). Margins at `ctrl.u_C` from the bridge's exact sampled-data loop transfer, probing off, "
        f"at rest, t = {s['t_lin']:g} s. The delay margin is exact in whole samples (the largest extra z^-n "
        "that keeps the closed loop stable); phase / w_c at the crossover of least phase margin is beside it: "
        "it misses crossovers that close first (`systems.bridge.margins` takes the least over all of them)."
    )
    ctx.headline["lowest_rate_held"], ctx.headline["lowest_rate_with_margins"] = {}, {}
    for name in s["columns"]:
        for v in s["voltages"]:
            keys = [k for k in loops if k[0] == name and k[1] == v]
            rows = []
            for key in keys:
                sm, m = summary(per[key]), marg[key]
                rows.append(
                    {
                        "rate [Hz]": key[2],
                        "held": f"{sm['held'].value * sm['held'].n:.0f}/{sm['held'].n} [{sm['held'].low:.2f}, {sm['held'].high:.2f}]",
                        "hold RMS [mm]": format(sm["track_rms_hold"], ".3g"),
                        "run RMS [mm]": format(sm["track_rms"], ".3g"),
                        "q_hat err (holds) [mm]": format(sm["q_err_rms_hold"], ".3g"),
                        "u_C RMS [V]": format(sm["uC_rms"], ".3g"),
                        "gain down": m["gain_down"],
                        "gain up": m["gain_up"],
                        "phase [deg]": m["phase"],
                        "w_c [rad/s]": m["crossover"],
                        "delay, whole samples [ms]": 1e3 * m["delay"],
                        "phase / w_c [ms]": 1e3 * m["delay_at_phase"],
                        "closed loop |z|max": m["closed_rho"],
                    }
                )
            ctx.write(f"### {name} column, flux observer fed the {v} voltage\n\n" + table(rows, ".3g"))
            held_all = {k[2]: all(r["held"] for r in per[k]) for k in keys}
            ok = {r: held_all[r] and meets(marg[(name, v, r)]) for r in held_all}
            h = lowest(held_all, held_all.__getitem__)
            hm = lowest(ok, ok.__getitem__)
            ctx.headline["lowest_rate_held"][f"{name}, {v}"] = h
            ctx.headline["lowest_rate_with_margins"][f"{name}, {v}"] = hm
            best = max(keys, key=lambda k: marg[k]["phase"] if held_all[k[2]] else -1e9)
            ctx.headline.setdefault("best_margins", {})[f"{name}, {v}"] = {"rate": best[2], **marg[best]}
    report_brackets(ctx, marg, bracket_runs, cost)


def report_brackets(ctx, marg, bracket_runs, cost) -> None:
    """The bracketing runs against the bridge's margins, the cost per sample and the headline table."""
    perturb_at = ctx.settings["perturb_at"]
    by: dict = {}
    for r in bracket_runs:
        by.setdefault((r["loop"], r["margin"], r["side"]), {})[r["quiet"]] = r

    def result(r: dict) -> str:
        if r["held"]:
            return "held"
        return f"lost at {r['t_loss']:.3g} s" + (" (before the change)" if r["t_loss"] < perturb_at else "")

    rows, agree, judged = [], {False: 0, True: 0}, {False: 0, True: 0}
    for (key, margin, side), pair in by.items():
        m = marg[key]
        r0 = pair[False]
        for quiet, r in pair.items():
            if r["held"] or r["t_loss"] >= perturb_at:
                judged[quiet] += 1
                agree[quiet] += r["held"] == (side == "inside")
        rows.append(
            {
                "column": key[0],
                "voltage": key[1],
                "rate [Hz]": key[2],
                "margin": margin,
                "bridge": 1e3 * m["delay"]
                if margin == "delay"
                else m["gain_up" if margin == "gain up" else "gain_down"],
                "run": side,
                "extra": 1e3 * r0["change"]["delay"] if margin == "delay" else r0["change"]["gain"],
                "with noise": result(r0),
                "noise-free": result(pair[True]),
            }
        )
    ctx.headline["brackets_agreeing"] = {
        "with noise": f"{agree[False]}/{judged[False]}",
        "noise-free": f"{agree[True]}/{judged[True]}",
    }
    ctx.write(
        "### Bracketing simulations (delays and delay margins in ms, gains as factors)\n\n"
        f"Started at rest with R known, the perturbation switched in at {perturb_at:g} s. Of the runs still "
        f"held when it is switched in, {agree[False]} of {judged[False]} with noise (seed 0) and {agree[True]} of "
        f"{judged[True]} noise-free agree with the bridge (held inside, lost outside).\n\n" + table(rows, ".3g")
    )
    ctx.headline["cost_ns_per_sample"] = cost
    ctx.write(
        "### Cost per sample of the compiled step\n\n"
        + "; ".join(f"{r:g} Hz configuration: {c:.0f} ns" for r, c in cost.items())
        + " per sample (numba, float64, this machine: output and update kernels, buffer of 2N + 1). "
        "Arithmetic per sample: " + ", ".join(f"{v} {k}" for k, v in OPERATIONS.items()) + "."
    )
    ctx.write(
        "### Headline\n\n"
        + table(
            [
                {
                    "column, voltage": k,
                    "lowest rate held (all seeds) [Hz]": v,
                    "lowest rate held with gain >= 2, phase >= 30 deg [Hz]": ctx.headline["lowest_rate_with_margins"][
                        k
                    ],
                }
                for k, v in ctx.headline["lowest_rate_held"].items()
            ]
        )
    )


def figures(ctx, s, loops, per, marg) -> None:
    plt = matplotlib_pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for name in s["columns"]:
        style = "-" if name == "simulation" else "--"
        for v in s["voltages"]:
            keys = [k for k in loops if k[0] == name and k[1] == v]
            rates = [k[2] for k in keys]
            lab = f"{name}, {v}"
            if v == s["voltages"][0]:  # the nominal runs are the same for both voltage sources
                hold = [summary(per[k])["track_rms_hold"] for k in keys]
                lo = [h.value - h.low if h.n > 1 else 0.0 for h in hold]
                hi = [h.high - h.value if h.n > 1 else 0.0 for h in hold]
                axes[0].errorbar(
                    rates, [h.value for h in hold], yerr=[lo, hi], marker="o", ls=style, capsize=3, label=name
                )
            axes[1].plot(rates, [marg[k]["phase"] for k in keys], marker="o", ls=style, label=lab)
            axes[2].plot(rates, [marg[k]["gain_up"] for k in keys], marker="o", ls=style, label=lab)
    labels = ("hold tracking RMS [mm] (held runs)", "phase margin [deg]", "upward gain margin")
    for ax, yl in zip(axes, labels):
        ax.set_xscale("log")
        ax.set_xlabel("sample rate [Hz]")
        ax.set_ylabel(yl)
        ax.grid(True, which="both", alpha=0.3)
    axes[2].set_yscale("log")
    axes[1].axhline(30.0, color="k", ls=":")
    axes[2].axhline(2.0, color="k", ls=":")
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    ctx.figure(
        fig,
        "rates",
        "Against the sample rate: the hold error over the held runs with 95 % intervals (the same for both "
        "voltage sources), and the bridge's phase and upward gain margins at the controller output "
        "(dotted: 30 deg, 2)",
    )
