"""Study ``linear``: the paper's loops through the python-control bridge (``docs/linearization.md``).

1. **State feedback, plain.** The IDA-PBC loop with true states linearized at
   its equilibrium: poles and damping ratios against the hand-derived
   characteristic polynomial ``s^3 + (Kp/alpha) s^2 + (lambda*/k)(alpha/m + Kp) s
   + (lambda*/k) Kp / m``.
2. **State feedback, averaged.** The whole loop with the observer running,
   first-harmonic averaged about its periodic orbit: its slow poles (each
   attributed to the state with the largest participation factor), and the
   averaged equilibrium's estimation biases (``q_hat - q``...).
3. **q_hat / q in frequency.** The averaged loop with the reference as input:
   ``q / q_ref`` and ``q_hat / q`` against simulations of the time-varying loop
   with a sinusoidal reference, demodulated at the tone (Hann-windowed lock-in),
   from 1 Hz to a third of the probing frequency (100 Hz; the delays' Pade order
   ``pade_order_freq = 12`` here, accurate to 26 Hz). Per tone the error of the
   averaged model in dB and degrees, and the verdict: it **holds** where both
   ratios are within ``holds_db = 1`` dB and ``holds_deg = 10`` degrees; the
   headline ``averaged_holds_up_to_hz`` is the highest tone up to which every
   tested tone holds.
4. **Certainty equivalence.** The sensorless loop (eq. 36 on the estimates),
   averaged: its rightmost poles for several Pade orders (only poles with
   ``|Im| 2d < order - 1`` are within the approximants' accurate band), and the
   loop gain at the controller's output, ``L = -u_C / u_C_in`` with the loop
   cut there: stability margins and the open loop's unstable poles, for the
   state-feedback and the certainty-equivalence loops.
5. **Stability map.** The certainty-equivalence loop linearized averaged (Pade
   order ``pade_order``) over a log-spaced grid of ``Kp x alpha`` at the paper's
   observer gains (parameter overrides ``ctrl.Kp``, ``ctrl.alpha``; each orbit
   found by continuation from the nearest one already found), and one at a time
   at the published gains: ``n`` (the observer rebuilt with ``d = n eps``),
   ``gamma`` (``obs.theta2.gamma``) and ``gamma_p`` (``obs.momentum.gamma_p``)
   over ``sweep_factors`` of the paper's values. Reported: the largest real part
   of the poles within the Pade band (the WZOH's conserved mode at 0 omitted),
   whether any point is stable, and a figure of the map.
6. **Prediction against simulation.** At ``n_sim_points`` points of the map
   (the published one, the least and the most unstable and points between) the
   nonlinear sensorless loop is simulated for ``t_sim_ce`` seconds; held = the
   ball neither reaches the magnet (``SimulationError``) nor falls below
   ``q = -5 mm``; agree = (predicted stable) == (held). The report closes with
   what this says about the paper's sensorless result.
"""

from __future__ import annotations

import math

import control
import numpy as np

from blocks import Constant, CurrentSensor, ProbingSignal, Sine, Sum
from blocks.maglev import IDAPBC, SIMULATION_PARAMS, LevitatedBall
from systems import Diagram, SimulationError, simulate
from systems.bridge import delay_margin, linearize, operating_point
from systems.floquet import NEUTRAL, floquet
from systems.maglev.loops import IDA_PBC_GAINS
from systems.maglev.observer import SIMULATION_TUNING, AdaptiveObserver, ObserverTuning

from .common import StudyContext, matplotlib_pyplot, table, warm_up
from .metrics import error_db_deg, lock_in
from .paper import checked_step, state_feedback_polynomial
from .settings import ENGINE, Setting, SettingError, Settings, each, non_negative, nonempty, positive, whole_steps
from .sweep import Case

P, T = SIMULATION_PARAMS, SIMULATION_TUNING


def check_settings(s: dict) -> None:
    """The step against the probing and the horizons, and a lock-in window of whole periods of every tone."""
    dt = checked_step(s)
    whole_steps(s["t_sim"], dt, "setting 't_sim'")
    whole_steps(s["t_sim_ce"], dt, "setting 't_sim_ce'")
    window, slowest = s["t_sim"] - s["t_skip"], min(s["freqs_hz"])
    if window < 1.0 / slowest:
        raise SettingError(
            f"settings 't_sim' = {s['t_sim']:g} s and 't_skip' = {s['t_skip']:g} s: the lock-in window of "
            f"{window:g} s must hold a whole period of the slowest tone ({slowest:g} Hz): t_sim >= "
            f"{s['t_skip'] + 1.0 / slowest:g} s"
        )


SETTINGS = Settings(
    Setting("t_lin", 1.0, "the time the loops are linearized at (after the estimator's start 2d) [s]", check=positive),
    Setting("pade_order", 5, "the Pade order of the delays (items 1, 2, 5)", check=positive),
    Setting(
        "pade_orders", [5, 8, 12], "the Pade orders of the certainty-equivalence poles (item 4)", check=each(positive)
    ),
    Setting(
        "freqs_hz",
        [1.0, 2.0, 4.0, 10.0, 20.0, 40.0, 70.0, 100.0],
        "the reference tones of item 3 [Hz]",
        check=(nonempty, each(positive)),
    ),
    Setting("pade_order_freq", 12, "the Pade order of the delays in item 3", check=positive),
    Setting(
        "holds_db",
        1.0,
        "item 3: the averaged model holds where both ratios are within this many dB of the simulation",
        check=positive,
    ),
    Setting("holds_deg", 10.0, "... and this many degrees", check=positive),
    Setting("amplitude", 1e-4, "the tones' amplitude [m]", check=positive),
    Setting("t_sim", 6.0, "simulated time of each tone [s]", check=positive),
    Setting("t_skip", 2.0, "the lock-in skips this start of each tone's run [s]", check=non_negative),
    Setting("steps_per_period", 20, "RK4 steps per probing period eps (dt = eps / steps_per_period)", check=positive),
    Setting(
        "floquet_settle",
        10.0,
        "item 2's Floquet multipliers: seconds simulated to the periodic orbit first (whole probing periods) [s]",
        check=positive,
    ),
    Setting("engine", "auto", "the simulation engine", type=ENGINE),
    Setting(
        "map_Kp",
        [2.007, 6.35, 20.07, 63.5, 200.7, 635.0, 2007.0],
        "the stability map's Kp",
        check=(nonempty, each(positive)),
    ),
    Setting(
        "map_alpha",
        [0.334, 1.06, 3.34, 10.6, 33.4, 106.0, 334.0],
        "the stability map's alpha",
        check=(nonempty, each(positive)),
    ),
    Setting("sweep_n", [1, 2, 5, 10], "the observer's n = d / eps swept at the published gains", check=each(positive)),
    Setting(
        "sweep_factors",
        [0.03, 0.1, 0.3, 1.0, 3.0, 10.0],
        "the factors gamma and gamma_p are swept over [-]",
        check=each(positive),
    ),
    Setting("n_sim_points", 8, "the points of the map simulated (item 6)", check=positive),
    Setting("t_sim_ce", 1.5, "simulated time of each of them [s]", check=positive),
    check=check_settings,
)


def reference_loop(
    mode: str = "state-feedback",
    cut: bool = False,
    q_ref: float = 0.0,
    *,
    tuning: ObserverTuning = T,
    Kp: float = IDA_PBC_GAINS["Kp"],
    alpha: float = IDA_PBC_GAINS["alpha"],
) -> Diagram:
    """The loop of ``paper_loop(mode)`` (noise-free) with the reference as the input ``q_ref``.

    With ``cut=True`` the controller's output ``u_C`` is an output and the
    voltage it would drive an input ``u_C_in`` (the reference is the constant
    ``q_ref``): the loop opened at the controller. ``tuning``, ``Kp`` and
    ``alpha``: the observer's tuning and the controller's gains (the paper's by default).
    """
    d = Diagram()
    d.add("ball", LevitatedBall(P))
    d.add("probe", ProbingSignal(tuning.A0, tuning.eps))
    d.add("sensor", CurrentSensor())
    d.add("R", Constant(P.R))
    d.add("u", Sum("++"))
    d.add("obs", AdaptiveObserver(P, tuning))
    d.add("ctrl", IDAPBC(P, Kp, alpha))
    d.connect("ball.i", "sensor.i")
    d.connect("probe.s", "u.u2")
    d.connect("u.y", "ball.u", "obs.u")
    d.connect("sensor.i_meas", "obs.i")
    if mode == "state-feedback":
        for name in ("lam", "q", "p"):
            d.connect(f"ball.{name}", f"ctrl.{name}")
        d.connect("ball.i", "ctrl.i")
        d.connect("R.y", "ctrl.R")
    elif mode == "sensorless":
        d.connect("obs.lam_hat", "ctrl.lam")
        d.connect("obs.q_hat", "ctrl.q")
        d.connect("obs.p_hat", "ctrl.p")
        d.connect("sensor.i_meas", "ctrl.i")
        d.connect("obs.R_hat", "ctrl.R")
    else:
        raise ValueError(f"reference_loop: mode must be 'state-feedback' or 'sensorless', got {mode!r}")
    if cut:
        d.add("ref", Constant(q_ref))
        d.connect("ref.y", "ctrl.q_ref")
        d.expose_input("u_C_in", "u.u1")
        d.expose_output("u_C", "ctrl.u")
    else:
        d.connect("ctrl.u", "u.u1")
        d.expose_input("q_ref", "ctrl.q_ref")
    for name in ("q", "lam", "p"):
        d.expose_output(name, f"ball.{name}")
    for name in ("q_hat", "yv_hat", "lam_hat", "p_hat", "R_hat"):
        d.expose_output(name, f"obs.{name}")
    return d


def damping(p: complex) -> float:
    """The damping ratio ``-Re p / |p|`` of a pole."""
    return float(-p.real / abs(p)) if p != 0 else 1.0


def participation(A: np.ndarray, names: list[str]) -> list[tuple[complex, str]]:
    """Each eigenvalue with the state of largest participation factor ``|v_ki w_ik|``."""
    lam, V = np.linalg.eig(A)
    W = np.linalg.inv(V)
    Pf = np.abs(V * W.T)
    return [(complex(lam[i]), names[int(np.argmax(Pf[:, i]))]) for i in range(lam.size)]


def verdict(*errors: tuple[float, float], tol_db: float = 1.0, tol_deg: float = 10.0) -> str:
    """``"holds"`` when every (dB, deg) error is within the tolerances, else ``"fails"``."""
    ok = all(abs(db) <= tol_db and abs(deg) <= tol_deg for db, deg in errors)
    return "holds" if ok else "fails"


def hand_polynomial() -> np.ndarray:
    """The published gains' state-feedback polynomial (:func:`studies.paper.state_feedback_polynomial`)."""
    return state_feedback_polynomial(IDA_PBC_GAINS["Kp"], IDA_PBC_GAINS["alpha"])


def fmt_pole(p: complex) -> str:
    """``"re"`` for a real pole, ``"re +- imj"`` for the upper one of a pair."""
    return f"{p.real:.4g}" + (f" +- {p.imag:.4g}j" if p.imag > 1e-9 else "")


def unstable_in_band(ev: np.ndarray, band: float) -> list[complex]:
    """The eigenvalues with ``0 <= Im < band`` and a positive real part, rightmost first."""
    return sorted((p for p in ev if abs(p.imag) < band and p.imag >= 0 and p.real > 1e-6), key=lambda p: -p.real)


def pole_rows(items) -> list[dict]:
    """Table rows of poles (one per conjugate pair), rightmost first."""
    rows = []
    for p, name in sorted(items, key=lambda pn: (-pn[0].real, abs(pn[0].imag))):
        if p.imag < -1e-9:
            continue
        rows.append(
            {"pole [1/s]": fmt_pole(p), "zeta": damping(p), "|p| / 2 pi [Hz]": abs(p) / (2 * math.pi), "state": name}
        )
    return rows


def cut_margins(cut: Diagram, point, t_lin: float, pade: int, band: float, harmonics: int = 1) -> dict:
    """Margins of the loop cut at the controller (input ``u_C_in``, output ``u_C``), averaged at ``point``.

    ``L = -G`` from the frequency response (a transfer polynomial of tens of
    states is numerically meaningless) over the slow band ``0.1 .. band``
    rad/s, below the first-harmonic images at ``+- j omega``. Gain margins
    below and above 1 (an open-loop unstable plant is lost with too low a gain
    too), the phase margin at the crossover of least phase margin, the delay
    margin that phase over its crossover, the least distance to -1. ``harmonics``: those the averaged
    model keeps (``point`` must come from a model with as many).
    """
    G = linearize(
        cut,
        t=t_lin,
        x=point.x,
        u=[point["ctrl.u"]],
        averaged=True,
        pade_order=pade,
        outputs=["u_C"],
        harmonics=harmonics,
    )
    L = -G
    resp = control.frd(L, np.logspace(-1, math.log10(band), 4000))
    gms, pms, _, _, wgcs, _ = control.stability_margins(resp, returnall=True)
    gms, pms, wgcs = np.atleast_1d(gms), np.atleast_1d(pms), np.atleast_1d(wgcs)
    down = [g for g in gms if g < 1.0]
    up = [g for g in gms if g > 1.0]
    j = int(np.argmin(np.abs(pms))) if pms.size else None
    pm, wgc = (float(pms[j]), float(wgcs[j])) if j is not None else (math.nan, math.nan)
    ol = np.linalg.eigvals(L.A)
    return {
        "gain margin down": max(down) if down else math.nan,
        "gain margin up": min(up) if up else math.inf,
        "phase margin [deg]": pm,
        "w_gc [rad/s]": wgc,
        "delay margin [ms]": 1e3 * delay_margin(pms, wgcs),
        "min abs(1 + L)": float(np.min(np.abs(1.0 + resp.frdata.ravel()))),
        "open-loop unstable slow poles": int(sum((p.real > 1e-6) and abs(p.imag) < band for p in ol)),
    }


def ce_growth(
    t_lin: float, pade: int, guess, tuning: ObserverTuning = T, params: dict | None = None
) -> tuple[float, np.ndarray]:
    """The certainty-equivalence loop's largest real part of its averaged poles [1/s], and its orbit.

    Over the poles within the Pade approximants' accurate band ``|Im| 2d < order - 1``, without the
    WZOH's conserved mode at 0 (``|p| < 1e-6``); ``params`` overrides block parameters (``"ctrl.Kp"``,
    ``"obs.theta2.gamma"``...). The orbit (the averaged state ``x``) is searched from ``guess``.
    """
    ce = reference_loop("sensorless", tuning=tuning)
    opc = operating_point(ce, t=t_lin, averaged=True, pade_order=pade, u=[0.0], guess=guess, params=params)
    lin = linearize(ce, t=t_lin, x=opc.x, u=[0.0], averaged=True, pade_order=pade, params=params)
    band = (pade - 1) / (2 * tuning.d)
    ev = np.linalg.eigvals(lin.A)
    return float(max(p.real for p in ev if abs(p.imag) < band and abs(p) > 1e-6)), np.asarray(opc.x)


def ce_simulation(Kp: float, alpha: float, tuning: ObserverTuning, t_end: float, dt: float, engine: str) -> dict:
    """The nonlinear sensorless loop from its initial state, reference 0: ``t``, ``q`` and ``magnet``
    (1.0 when the ball reached the magnet, which stops the run)."""
    top = Diagram()
    top.add("ref", Constant(0.0))
    top.add("loop", reference_loop("sensorless", tuning=tuning, Kp=Kp, alpha=alpha))
    top.connect("ref.y", "loop.q_ref")
    warm_up(top, engine)
    try:
        res, magnet = simulate(top, t_end, dt, record=["loop.q"], engine=engine), 0.0
    except SimulationError as e:
        res, magnet = e.result, 1.0
    return {"t": res.t, "q": res["loop.q"], "magnet": magnet}


def held(run: dict, q_min: float = -5e-3) -> bool:
    """The ball neither reached the magnet nor fell below ``q_min``."""
    return not bool(run["magnet"]) and bool(np.min(run["q"]) > q_min)


def outcome(run: dict, q_min: float = -5e-3) -> str:
    """``"held"``, ``"reached the magnet"``, ``"fell below -5 mm"`` or both (fell, then the magnet)."""
    if held(run, q_min):
        return "held"
    fell = bool(np.min(run["q"]) <= q_min)
    if run["magnet"]:
        return f"fell below {q_min * 1e3:g} mm, then reached the magnet" if fell else "reached the magnet"
    return f"fell below {q_min * 1e3:g} mm"


# -- the study: each item computes, then the report and figures say it ---------------------------
def study_settings(ctx: StudyContext) -> dict:
    """The settings and what follows from them: ``dt``, the probing frequency ``omega``, the published gains."""
    s = dict(ctx.settings)
    s["dt"] = T.eps / s["steps_per_period"]  # checked by check_settings
    s["omega"] = 2 * math.pi / T.eps
    s["Kp0"], s["alpha0"] = IDA_PBC_GAINS["Kp"], IDA_PBC_GAINS["alpha"]
    return s


def run(ctx: StudyContext) -> None:
    """Run the study into ``ctx`` (see the module docstring)."""
    s = study_settings(ctx)
    sf = reference_loop("state-feedback")
    plain = plain_analysis(s, sf)
    avg = averaged_analysis(s, sf)
    avg["floquet"] = floquet_analysis(ctx, s, avg)
    tones = ctx.map([tone_case(s, case) for case in tone_cases(s)])
    freq = frequency_analysis(s, sf, avg["op"], tones)
    ce = certainty_equivalence(s, sf, avg["op"])
    smap = stability_map(ctx, s, avg["op"])
    points = ce_point_cases(s, smap)
    runs = ctx.map([ce_point_case(s, case) for case in points])
    sims = [ce_point_row(case, r) for case, r in zip(points, runs)]
    headline(ctx, plain, avg, freq, ce, smap, sims)
    report_plain(ctx, plain)
    report_averaged(ctx, s, avg)
    report_frequency(ctx, s, freq)
    figure_frequency(ctx, s, freq)
    report_certainty_equivalence(ctx, ce)
    report_map_and_simulations(ctx, s, smap, sims)
    figure_map(ctx, s, smap, sims)


def plain_analysis(s: dict, sf: Diagram) -> dict:
    """Item 1: the plant block of the plain linearization against the hand polynomial."""
    import warnings

    from systems.bridge import TimePeriodicWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TimePeriodicWarning)
        plain = linearize(sf, t=s["t_lin"], x="initial", pade_order=s["pade_order"])  # the plant block at rest
    idx = [plain.state_labels.index(f"ball.{x}") for x in ("lambda", "q_minus_c", "p")]
    coeff = np.poly(plain.A[np.ix_(idx, idx)])
    hand = hand_polynomial()
    return {
        "coeff": coeff,
        "hand": hand,
        "poles": np.roots(hand),
        "rel_error": float(np.max(np.abs(coeff - hand) / np.abs(hand))),
    }


def averaged_analysis(s: dict, sf: Diagram) -> dict:
    """Item 2: the state-feedback loop with the observer, averaged: its orbit, slow poles and biases."""
    t_lin, pade, omega = s["t_lin"], s["pade_order"], s["omega"]
    op = operating_point(sf, t=t_lin, averaged=True, pade_order=pade, u=[0.0])
    avg = linearize(sf, t=t_lin, x=op.x, u=[0.0], averaged=True, pade_order=pade)
    slow_all = [(p, n) for p, n in participation(avg.A, avg.state_labels) if abs(p.imag) < omega / 2 and abs(p) > 1e-9]
    biases = {
        "q_hat - q [m]": op["obs.q_hat.y"] - op["ball.q"],
        "lam_hat - lam [Wb]": op["obs.flux.lam_hat"] - op["ball.lam"],
        "p_hat [kg m/s]": op["obs.momentum.p_hat"],
        "R_hat - R [Ohm]": op["obs.R.theta"] - P.R,
        "lam ripple |lam1| [Wb]": abs(op.ripple["ball.lam"]),
    }
    return {
        "op": op,
        "nstates": avg.nstates,
        "slow": [(p, n) for p, n in slow_all if "_pade" not in n],  # the Pade lines' own poles, listed apart
        "pade_poles": sorted({(round(p.real, 6), round(abs(p.imag), 6)) for p, n in slow_all if "_pade" in n}),
        "biases": biases,
    }


def floquet_analysis(ctx: StudyContext, s: dict, avg: dict) -> dict:
    """Item 2's exact reference: the Floquet exponents of the state-feedback loop's periodic orbit.

    The monodromy of the discretized loop over one probing period (``systems.floquet``), at the
    study's ``dt``; each slow averaged pole is matched with the nearest exponent.
    """

    def compute() -> dict:
        top = Diagram()
        top.add("ref", Constant(0.0))
        top.add("loop", reference_loop("state-feedback"))
        top.connect("ref.y", "loop.q_ref")
        f = floquet(top, T.eps, s["dt"], settle=s["floquet_settle"], n=40, engine=s["engine"])
        return {"exponents": f.exponents, "multipliers": f.multipliers, "closure": f.closure}

    key = {"study": "linear", "floquet": "state-feedback", "dt": s["dt"], "settle": s["floquet_settle"], "n": 40}
    r = ctx.cached(key, compute)
    moving = np.abs(np.abs(r["multipliers"]) - 1.0) >= NEUTRAL  # not the WZOH's conserved integral
    ex = r["exponents"][moving]
    reach = -min(ex.real)  # the 40 multipliers of largest modulus reach no faster
    rows = []
    for p, name in avg["slow"]:
        if p.imag < 0 or -p.real > reach:
            continue
        near = ex[np.argmin(np.abs(ex - p))]
        rows.append(
            {
                "averaged pole": fmt_pole(p),
                "Floquet exponent": fmt_pole(near),
                "difference": abs(near - p),
                "state": name,
            }
        )
    mu = np.abs(r["multipliers"][moving])
    return {
        "rows": rows,
        "largest_mu": float(mu.max()),
        "neutral": int(np.sum(~moving)),
        "reach": float(reach),
        "closure": float(r["closure"]),
        "stable": bool(mu.max() < 1),
    }


def tone_cases(s: dict) -> list[dict]:
    """Item 3's simulations: one per reference tone."""
    return [{"f": f, "amp": s["amplitude"], "t_sim": s["t_sim"], "dt": s["dt"]} for f in s["freqs_hz"]]


def tone_run(f: float, amp: float, t_sim: float, dt: float, engine: str) -> dict:
    """The state-feedback loop with the reference ``amp sin(2 pi f t)``: ``t``, ``q``, ``q_hat``."""
    top = Diagram()
    top.add("ref", Sine(amp, f))
    top.add("loop", reference_loop("state-feedback"))
    top.connect("ref.y", "loop.q_ref")
    warm_up(top, engine)
    res = simulate(top, t_sim, dt, record=["loop.q", "loop.q_hat"], engine=engine)
    return {"t": res.t, "q": res["loop.q"], "q_hat": res["loop.q_hat"]}


def tone_case(s: dict, case: dict) -> Case:
    """The :class:`studies.sweep.Case` of one tone (:func:`tone_run`)."""
    return Case({"study": "linear", **case, "pade": s["pade_order"]}, tone_run, {**case, "engine": s["engine"]})


def frequency_analysis(s: dict, sf: Diagram, op, tones: list[dict]) -> dict:
    """Item 3: ``q / q_ref`` and ``q_hat / q`` of the averaged model (Pade order ``pade_order_freq``) against
    the simulated tones (lock-in after ``t_skip``), and the verdict per tone."""
    t_lin, pade_freq, amp = s["t_lin"], s["pade_order_freq"], s["amplitude"]
    io_op = (
        op
        if pade_freq == s["pade_order"]
        else operating_point(sf, t=t_lin, averaged=True, pade_order=pade_freq, u=[0.0])
    )
    io = linearize(sf, t=t_lin, x=io_op.x, u=[0.0], averaged=True, pade_order=pade_freq, outputs=["q", "q_hat"])
    rows, sims = [], []
    for f, run_ in zip(s["freqs_hz"], tones):
        keep = run_["t"] >= s["t_skip"]
        t = run_["t"][keep]
        Q, Qh = lock_in(t, run_["q"][keep], f), lock_in(t, run_["q_hat"][keep], f)
        R_ = -1j * amp  # sin = Re(-j e^{j w t})
        G = io(2j * math.pi * f, squeeze=False)[:, 0]
        sim_q, sim_ratio = Q / R_, Qh / Q
        avg_q, avg_ratio = complex(G[0]), complex(G[1] / G[0])
        sims.append((f, sim_ratio))
        whole = t < t[0] + math.floor((t[-1] - t[0]) * f + 1e-9) / f  # whole periods of the tone
        sim_bias = float(np.mean(run_["q_hat"][keep][whole] - run_["q"][keep][whole]))
        err_q, err_r = error_db_deg(sim_q, avg_q), error_db_deg(sim_ratio, avg_ratio)
        rows.append(
            {
                "f [Hz]": f,
                "|q/q_ref| sim": abs(sim_q),
                "|q/q_ref| avg": abs(avg_q),
                "|q_hat/q| sim": abs(sim_ratio),
                "|q_hat/q| avg": abs(avg_ratio),
                "phase q_hat/q sim [rad]": float(np.angle(sim_ratio)),
                "phase avg [rad]": float(np.angle(avg_ratio)),
                "rel. error q_hat/q": abs(sim_ratio / avg_ratio - 1),
                "q/q_ref error [dB]": err_q[0],
                "q/q_ref error [deg]": err_q[1],
                "q_hat/q error [dB]": err_r[0],
                "q_hat/q error [deg]": err_r[1],
                "averaged model": verdict(err_q, err_r, tol_db=s["holds_db"], tol_deg=s["holds_deg"]),
                "mean q_hat - q sim [m]": sim_bias,
            }
        )
    upto = None
    for r in sorted(rows, key=lambda r: r["f [Hz]"]):  # the highest frequency up to which every tested tone holds
        if r["averaged model"] != "holds":
            break
        upto = r["f [Hz]"]
    return {
        "io": io,
        "rows": rows,
        "sims": sims,
        "held": [r["f [Hz]"] for r in rows if r["averaged model"] == "holds"],
        "failed": [r["f [Hz]"] for r in rows if r["averaged model"] != "holds"],
        "upto": upto,
        "f_pade": (pade_freq - 1) / (4 * math.pi * T.d),  # omega d < (order - 1) / 2
    }


def certainty_equivalence(s: dict, sf: Diagram, op) -> dict:
    """Item 4: the sensorless loop's averaged poles for each Pade order and with more harmonics, and the margins
    of the loop cut at the controller, state feedback and certainty equivalence."""
    t_lin, pade, omega = s["t_lin"], s["pade_order"], s["omega"]
    ce = reference_loop("sensorless")
    # the certainty-equivalence orbit, searched from the state-feedback one (from the initial state the
    # damped Newton stalls: its ripple feedback through (alpha/m + Kp) gamma_p is strong)
    op_ce = operating_point(ce, t=t_lin, averaged=True, pade_order=pade, u=[0.0], guess=op)
    rows, ev_pade = [], None
    for order in s["pade_orders"]:
        if order == pade:
            start = op_ce
        else:
            sf_o = operating_point(sf, t=t_lin, averaged=True, pade_order=order, u=[0.0])
            start = operating_point(ce, t=t_lin, averaged=True, pade_order=order, u=[0.0], guess=sf_o)
        ev = np.linalg.eigvals(linearize(ce, t=t_lin, x=start.x, u=[0.0], averaged=True, pade_order=order).A)
        band = (order - 1) / (2 * T.d)
        unstable = unstable_in_band(ev, band)
        if order == pade:
            ev_pade = ev
        rows.append(
            {
                "Pade order": order,
                "band |Im| < [rad/s]": band,
                "unstable poles in band": len(unstable),
                "unstable in band [1/s]": ", ".join(fmt_pole(p) for p in unstable),
                "max Re (all slow)": max(p.real for p in ev if abs(p.imag) < omega / 2),
            }
        )
    # is the instability the first-harmonic truncation's? the same loop keeping more harmonics
    band = (pade - 1) / (2 * T.d)
    harm_rows = []
    for h in (1, 2, 3):
        kw = {"t": t_lin, "averaged": True, "pade_order": pade, "u": [0.0], "harmonics": h}
        if h == 1 and ev_pade is not None:
            ev = ev_pade
        else:
            start = op_ce if h == 1 else operating_point(ce, guess=operating_point(sf, **kw), **kw)
            ev = np.linalg.eigvals(linearize(ce, x=start.x, **kw).A)
        unstable = unstable_in_band(ev, band)
        harm_rows.append(
            {
                "harmonics": h,
                "unstable poles in band": len(unstable),
                "largest two [1/s]": ", ".join(fmt_pole(p) for p in unstable[:2]),
            }
        )
    margins = [
        {"loop": mode, **cut_margins(reference_loop(mode, cut=True), point, t_lin, pade, omega / 2)}
        for mode, point in (("state-feedback", op), ("sensorless", op_ce))
    ]
    return {"op": op_ce, "rows": rows, "harmonics": harm_rows, "margins": margins}


def growth(ctx: StudyContext, s: dict, tuning: ObserverTuning, params: dict, guesses) -> tuple[float, np.ndarray]:
    """:func:`ce_growth` (cached) from the first of ``guesses`` (arrays, or callables giving one) that converges;
    NaN and an empty orbit when none does."""
    t_lin, pade = s["t_lin"], s["pade_order"]
    key = {"study": "linear", "ce_growth": params, "n": tuning.n, "pade": pade, "t_lin": t_lin}

    def compute():
        for g in guesses:
            try:
                g_re, x = ce_growth(t_lin, pade, g() if callable(g) else g, tuning, params)
                return {"max_re": g_re, "x": x}
            except (ValueError, RuntimeError, np.linalg.LinAlgError):  # no orbit found from there
                continue
        return {"max_re": math.nan, "x": np.zeros(0)}

    r = ctx.cached(key, compute)
    return float(r["max_re"]), r["x"]


def stability_map(ctx: StudyContext, s: dict, op) -> dict:
    """Item 5: the averaged certainty-equivalence loop's largest real part over the map of gains and the sweeps.

    The map by continuation: from the published gains outwards, each orbit searched from the nearest orbit
    already found (then from the state-feedback one ``op``).
    """
    map_Kp, map_alpha, Kp0, alpha0 = s["map_Kp"], s["map_alpha"], s["Kp0"], s["alpha0"]
    g0, x0 = growth(ctx, s, T, {"ctrl.Kp": Kp0, "ctrl.alpha": alpha0}, [op.x])
    grid = np.full((len(map_alpha), len(map_Kp)), math.nan)
    orbits = {(math.log(Kp0), math.log(alpha0)): x0} if x0.size else {}
    cells = sorted(
        ((i, j) for j in range(len(map_alpha)) for i in range(len(map_Kp))),
        key=lambda c: math.hypot(math.log(map_Kp[c[0]] / Kp0), math.log(map_alpha[c[1]] / alpha0)),
    )
    for i, j in cells:
        here = (math.log(map_Kp[i]), math.log(map_alpha[j]))
        near = sorted(orbits, key=lambda c: math.hypot(c[0] - here[0], c[1] - here[1]))[:1]
        params = {"ctrl.Kp": float(map_Kp[i]), "ctrl.alpha": float(map_alpha[j])}
        grid[j, i], x = growth(ctx, s, T, params, [orbits[c] for c in near] + [op.x])
        if x.size:
            orbits[here] = x
    sweeps = parameter_sweeps(ctx, s, op, x0)
    finite = np.isfinite(grid)
    jmin, imin = np.unravel_index(np.nanargmin(grid), grid.shape)
    jmax, imax = np.unravel_index(np.nanargmax(grid), grid.shape)
    return {
        "grid": grid,
        "finite": finite,
        "g0": g0,
        "sweeps": sweeps,
        "least": (jmin, imin),
        "most": (jmax, imax),
        "n_stable": int(np.sum(grid[finite] < 0)) + sum(r["stable"] == "yes" for r in sweeps),
        "fast": int(np.sum(grid[finite] > s["omega"] / 2)) + sum(r["max Re [1/s]"] > s["omega"] / 2 for r in sweeps),
    }


def parameter_sweeps(ctx: StudyContext, s: dict, op, x0: np.ndarray) -> list[dict]:
    """Item 5, one at a time at the published gains: ``n`` (the observer rebuilt), ``gamma`` and ``gamma_p``
    over ``sweep_factors`` (continuation away from the paper's value)."""
    sweeps = []
    for n in s["sweep_n"]:
        tn = T.with_(n=int(n))
        guess_n = lambda tn=tn: operating_point(  # noqa: E731
            reference_loop("state-feedback", tuning=tn),
            t=s["t_lin"],
            averaged=True,
            pade_order=s["pade_order"],
            u=[0.0],
        )
        sweeps.append({"parameter": "n", "value": int(n), "max Re [1/s]": growth(ctx, s, tn, {}, [guess_n])[0]})
    for name, addr, base in (("gamma", "obs.theta2.gamma", T.gamma), ("gamma_p", "obs.momentum.gamma_p", T.gamma_p)):
        factors = s["sweep_factors"]
        up, down = sorted(f for f in factors if f >= 1), sorted((f for f in factors if f < 1), reverse=True)
        for chain in (up, down):
            prev = x0
            for fac in chain:
                g_re, x = growth(ctx, s, T, {addr: base * fac}, [prev, op.x] if prev.size else [op.x])
                sweeps.append({"parameter": name, "value": base * fac, "max Re [1/s]": g_re})
                prev = x if x.size else prev
    sweeps.sort(key=lambda r: (r["parameter"], r["value"]))
    for r in sweeps:
        r["stable"] = "yes" if r["max Re [1/s]"] < 0 else ("no orbit" if math.isnan(r["max Re [1/s]"]) else "no")
    return sweeps


def ce_point_cases(s: dict, smap: dict) -> list[dict]:
    """Item 6's simulations: the published point, then ``n_sim_points`` points of the map from the least to the
    most unstable (without repeating one)."""
    grid, finite, n_sim = smap["grid"], smap["finite"], s["n_sim_points"]
    pts = sorted((grid[j, i], i, j) for j in range(grid.shape[0]) for i in range(grid.shape[1]) if finite[j, i])
    pick = sorted({round(k * (len(pts) - 1) / max(n_sim - 2, 1)) for k in range(max(n_sim - 1, 2))})
    sample = [(s["Kp0"], s["alpha0"], smap["g0"])]
    for k in pick:
        point = (float(s["map_Kp"][pts[k][1]]), float(s["map_alpha"][pts[k][2]]), float(pts[k][0]))
        if all(abs(math.log(point[0] / p[0])) + abs(math.log(point[1] / p[1])) > 1e-9 for p in sample):
            sample.append(point)
    return [{"Kp": kp, "alpha": al, "max_re": g, "t": s["t_sim_ce"], "dt": s["dt"]} for kp, al, g in sample]


def ce_point_run(Kp: float, alpha: float, t: float, dt: float, engine: str) -> dict:
    """:func:`ce_simulation` of the study's tuning at the gains ``Kp``, ``alpha``."""
    return ce_simulation(Kp, alpha, T, t, dt, engine)


def ce_point_case(s: dict, case: dict) -> Case:
    """The :class:`studies.sweep.Case` of one point of item 6 (:func:`ce_point_run`)."""
    kp, al = case["Kp"], case["alpha"]
    key = {"study": "linear", "ce_sim": [kp, al], "t": case["t"], "dt": case["dt"]}
    return Case(key, ce_point_run, {"Kp": kp, "alpha": al, "t": case["t"], "dt": case["dt"], "engine": s["engine"]})


def ce_point_row(case: dict, r: dict) -> dict:
    """One point of item 6: the prediction against the simulation ``r``, a table row."""
    kp, al, g = case["Kp"], case["alpha"], case["max_re"]
    return {
        "Kp": kp,
        "alpha": al,
        "max Re [1/s]": g,
        "predicted": "stable" if g < 0 else "unstable",
        "simulated": outcome(r),
        "t end [s]": float(r["t"][-1]),
        "min q [mm]": float(np.min(r["q"])) * 1e3,
        "max q [mm]": float(np.max(r["q"])) * 1e3,
        "agree": "yes" if (g < 0) == held(r) else "no",
    }


def headline(ctx: StudyContext, plain, avg, freq, ce, smap, sims) -> None:
    """The numbers of ``summary.json``, item by item."""
    h, s = ctx.headline, ctx.settings
    h["state_feedback_poles"] = [[p.real, p.imag] for p in plain["poles"]]
    h["state_feedback_damping"] = [damping(p) for p in plain["poles"]]
    h["char_poly_rel_error"] = plain["rel_error"]
    h["averaged_equilibrium"] = avg["biases"]
    h["averaged_sf_slow_poles"] = [[p.real, p.imag, n] for p, n in avg["slow"] if p.imag >= 0]
    h["floquet_state_feedback"] = {k: v for k, v in avg["floquet"].items()}
    h["q_hat_over_q"] = freq["rows"]
    h["averaged_holds_up_to_hz"] = freq["upto"]
    h["averaged_fails_at_hz"] = freq["failed"]
    h["lock_in"] = {
        "amplitude [m]": s["amplitude"],
        "window [s]": s["t_sim"] - s["t_skip"],
        "skipped [s]": s["t_skip"],
        "dt [s]": T.eps / s["steps_per_period"],
        "pade_order_freq": s["pade_order_freq"],
        "pade band [Hz]": freq["f_pade"],
    }
    op_ce = ce["op"]
    h["ce_equilibrium"] = {
        "q [m]": op_ce["ball.q"],
        "q_hat - q [m]": op_ce["obs.q_hat.y"] - op_ce["ball.q"],
        "R_hat [Ohm]": op_ce["obs.R.theta"],
    }
    h["certainty_equivalence"] = ce["rows"]
    h["certainty_equivalence_harmonics"] = ce["harmonics"]
    h["margins"] = ce["margins"]
    grid, (jmin, imin), (jmax, imax) = smap["grid"], smap["least"], smap["most"]
    h["stability_map"] = {
        "Kp": s["map_Kp"],
        "alpha": s["map_alpha"],
        "max_re": grid,
        "published_max_re": smap["g0"],
        "least_unstable": {"Kp": s["map_Kp"][imin], "alpha": s["map_alpha"][jmin], "max_re": float(grid[jmin, imin])},
        "most_unstable": {"Kp": s["map_Kp"][imax], "alpha": s["map_alpha"][jmax], "max_re": float(grid[jmax, imax])},
        "no_orbit_points": int(np.sum(~smap["finite"])),
    }
    h["stability_sweeps"] = smap["sweeps"]
    h["stable_points"] = smap["n_stable"]
    h["points_beyond_averaging"] = smap["fast"]
    h["prediction_vs_simulation"] = sims
    h["prediction_agreement"] = [sum(r["agree"] == "yes" for r in sims), len(sims)]


# -- report and figures ---------------------------------------------------------------------------
def report_plain(ctx: StudyContext, plain: dict) -> None:
    ctx.write(
        "## 1. State feedback (plain linearization)\n\n"
        f"Characteristic polynomial of the plant block: {np.array2string(plain['coeff'], precision=6)}; by hand "
        f"{np.array2string(plain['hand'], precision=6)} (largest relative difference {plain['rel_error']:.2g}).\n\n"
        + table(pole_rows([(complex(p), "plant") for p in plain["poles"]]))
    )


def report_averaged(ctx: StudyContext, s: dict, avg: dict) -> None:
    omega = s["omega"]
    ctx.write(
        "## 2. State feedback with the observer, averaged\n\n"
        f"{avg['nstates']} states (mean, Re and Im of the first harmonic of each state); the slow poles "
        f"(|Im| < omega/2 = {omega / 2:.0f} rad/s; the others are first-harmonic images near +-j omega), "
        "each with the state of largest participation:\n\n"
        + table(pole_rows(avg["slow"]))
        + "\nThe Pade lines' own poles (each in the mean and both envelope channels; the approximants of "
        f"exp(-s d) and exp(-2 s d)): {', '.join(f'{a:.4g} +- {b:.4g}j' if b else f'{a:.4g}' for a, b in avg['pade_poles'])}. "
        "The WZOH's moving integral leaves one pole at 0 (conserved, uncontrollable), omitted.\n"
        + "\nThe averaged equilibrium (the periodic orbit's mean):\n\n"
        + table([dict(avg["biases"])], ".4g")
        + report_floquet(avg["floquet"], s)
    )


def report_floquet(fl: dict, s: dict) -> str:
    verdict = "stable" if fl["stable"] else "**unstable**"
    return (
        "\n**The exact reference: Floquet exponents.** The monodromy of the discretized loop over one probing "
        f"period (every state, held output and delay-line sample; `systems.floquet`, dt = eps/{s['steps_per_period']}, "
        f"the orbit reached after {s['floquet_settle']:g} s, closed to {fl['closure']:.2g}); each averaged slow "
        "pole beside the nearest exponent `log(mu) / eps`:\n\n"
        + table(fl["rows"], ".4g")
        + f"\nThe 40 multipliers of largest modulus reach rates of {fl['reach']:.4g} 1/s; faster averaged poles are not "
        f"listed. By its Floquet multipliers the orbit is {verdict} (largest |mu| = {fl['largest_mu']:.6f} per period, "
        f"{fl['neutral']} neutral at 1: the WZOH's conserved integral and the like); this is the stability verdict, "
        "the averaged poles its approximation.\n"
    )


def report_frequency(ctx: StudyContext, s: dict, freq: dict) -> None:
    t_sim, t_skip, freqs, f_pade = s["t_sim"], s["t_skip"], s["freqs_hz"], freq["f_pade"]
    held_f, failed, upto = freq["held"], freq["failed"], freq["upto"]
    ctx.write(
        "## 3. q_hat / q in frequency\n\n"
        f"Reference `q_ref = {s['amplitude']:g} sin(2 pi f t)` m, simulated {t_sim:g} s at dt = "
        f"eps/{s['steps_per_period']} (engine `{s['engine']}`); lock-in (Hann window) over the last "
        f"{t_sim - t_skip:g} s, i.e. "
        f"{(t_sim - t_skip) * min(freqs):g} to {(t_sim - t_skip) * max(freqs):g} periods of the tone. The averaged model "
        f"uses Pade order {s['pade_order_freq']} for the delays (accurate band f < {f_pade:.3g} Hz). The errors are "
        "simulation / averaged model; the averaged model **holds** where both q/q_ref and q_hat/q are within "
        f"{s['holds_db']:g} dB and {s['holds_deg']:g} deg.\n\n"
        + table(freq["rows"])
        + f"\nThe averaged model holds at {', '.join(f'{f:g}' for f in held_f) or 'no tested frequency'} Hz"
        + (f" and fails at {', '.join(f'{f:g}' for f in failed)} Hz" if failed else "")
        + (f"; it holds for every tested tone up to {upto:g} Hz" if upto is not None else "")
        + f". Above {f_pade:.3g} Hz the comparison also carries the Pade approximants' error, which the band "
        "criterion no longer bounds; the measured errors include it.\n"
    )


def figure_frequency(ctx: StudyContext, s: dict, freq: dict) -> None:
    fgrid = np.logspace(-1, math.log10(1.3 * max(s["freqs_hz"])), 300)
    Gg = freq["io"](2j * math.pi * fgrid, squeeze=False)
    ratio, sims = Gg[1, 0] / Gg[0, 0], freq["sims"]
    fig, (a1, a2) = matplotlib_pyplot().subplots(2, 1, sharex=True, figsize=(6.5, 5))
    a1.semilogx(fgrid, np.abs(ratio), label=f"averaged model (Pade {s['pade_order_freq']})")
    a1.semilogx([x[0] for x in sims], [abs(x[1]) for x in sims], "o", label="simulation (lock-in)")
    a1.axvline(freq["f_pade"], color="0.6", ls=":", label="Pade band")
    a1.set_ylabel("|q_hat / q|")
    a1.legend()
    a2.semilogx(fgrid, np.degrees(np.angle(ratio)))
    a2.semilogx([x[0] for x in sims], [np.degrees(np.angle(x[1])) for x in sims], "o")
    a2.axvline(freq["f_pade"], color="0.6", ls=":")
    a2.set_ylabel("phase of q_hat / q [deg]")
    a2.set_xlabel("frequency [Hz]")
    ctx.figure(fig, "q_hat_over_q", "Averaged q_hat/q of the state-feedback loop against simulated lock-in")


def report_certainty_equivalence(ctx: StudyContext, ce: dict) -> None:
    ctx.write(
        "## 4. Certainty equivalence (sensorless loop), averaged\n\n"
        + table(ce["rows"])
        + "\nThe same loop keeping more harmonics (`harmonics=`"
        "): the fast unstable pair is not a truncation effect.\n\n"
        + table(ce["harmonics"])
        + "\nLoop gain at the controller output (loop cut between `ctrl.u` and the voltage sum):\n\n"
        + table(ce["margins"])
        + "\nWith open-loop unstable poles (the levitated ball itself), the margins alone do not decide "
        "stability (Nyquist: encirclements must equal the unstable open-loop poles); the closed-loop poles "
        "above do.\n"
    )


def report_map_and_simulations(ctx: StudyContext, s: dict, smap: dict, sims: list[dict]) -> None:
    grid, finite, g0, n_stable = smap["grid"], smap["finite"], smap["g0"], smap["n_stable"]
    (jmin, imin), (jmax, imax), map_Kp, map_alpha = smap["least"], smap["most"], s["map_Kp"], s["map_alpha"]
    n_points = int(np.sum(finite)) + len(smap["sweeps"])
    map_rows = [
        {"alpha \\ Kp": f"{al:g}", **{f"{kp:g}": float(grid[j, i]) for i, kp in enumerate(map_Kp)}}
        for j, al in enumerate(map_alpha)
    ]
    stable_text = (
        f"{n_stable} of the {n_points} linearized points are stable"
        if n_stable
        else f"no point of the map or of the sweeps is stable (all {n_points} have a pole with positive real part)"
    )
    n_agree = ctx.headline["prediction_agreement"][0]
    ctx.write(
        "## 5. Where the averaged certainty-equivalence loop is stable\n\n"
        f"The sensorless loop linearized averaged about its orbit (Pade order {s['pade_order']}, at t = "
        f"{s['t_lin']:g} s) for each "
        "pair of controller gains (the paper's observer), and one gain at a time at the published Kp, alpha "
        "(n rebuilds the observer with d = n eps; gamma is the virtual-output estimator's, gamma_p the KKL "
        "momentum observer's). Largest real part of the poles in the Pade band (the WZOH's conserved mode at 0 "
        f"omitted) [1/s]; the published point (Kp = {s['Kp0']:g}, alpha = {s['alpha0']:g}) has {g0:.4g}:\n\n"
        + table(map_rows)
        + "\n"
        + table(smap["sweeps"])
        + f"\nOf the map and the sweeps, {stable_text}. The least unstable map point is Kp = {map_Kp[imin]:g}, "
        f"alpha = {map_alpha[jmin]:g} ({grid[jmin, imin]:.4g} /s), the most unstable Kp = {map_Kp[imax]:g}, "
        f"alpha = {map_alpha[jmax]:g} ({grid[jmax, imax]:.4g} /s). {int(np.sum(~finite))} map points have no "
        "orbit found (NaN: the damped Newton did not converge, from the nearest orbit nor from the state-feedback "
        f"one). {smap['fast']} points grow faster than omega/2 = {s['omega'] / 2:.0f} /s: there the first-harmonic "
        "averaging, which assumes dynamics slow against the carrier, is outside its validity, and only the sign is "
        "meaningful (the simulations below confirm it where sampled).\n\n"
        "## 6. Linear prediction against simulation\n\n"
        f"The nonlinear sensorless loop (reference 0, the observer's initial estimates, no noise) simulated "
        f"{s['t_sim_ce']:g} s at dt = eps/{s['steps_per_period']} (engine `{s['engine']}`) at points of the map; "
        "held = the ball neither reaches the "
        "magnet nor falls below q = -5 mm; agree = (predicted stable) == (held).\n\n"
        + table(sims)
        + f"\nPrediction and simulation agree at {n_agree} of {len(sims)} points.\n\n"
        "**What this says about the paper's sensorless result.** "
        + (
            f"With the published gains the averaged certainty-equivalence loop is unstable (largest real part "
            f"{g0:.4g} /s), "
            if g0 > 0
            else f"With the published gains the averaged certainty-equivalence loop is stable ({g0:.4g} /s), "
        )
        + (
            "and no controller or observer gain tried makes it stable: the averaged analysis does not support "
            "the paper's claim that the certainty-equivalence sensorless controller regulates the ball "
            "(Section VI, claim 4). "
            if not n_stable
            else f"and {n_stable} of the gain sets tried are stable. "
        )
        + f"The simulations of the time-varying nonlinear loop agree with the prediction at {n_agree} of "
        f"{len(sims)} points"
        + (
            "; the published point is lost in simulation."
            if sims[0]["simulated"] != "held"
            else "; the published point is held in simulation."
        )
        + " This is a statement about this implementation of the paper's equations and gains (Table I), "
        "averaged to first order in eps; the paper's own figures are missing from its source.\n"
    )


def figure_map(ctx: StudyContext, s: dict, smap: dict, sims: list[dict]) -> None:
    grid, finite, omega, sweeps = smap["grid"], smap["finite"], s["omega"], smap["sweeps"]
    fig, (b1, b2) = matplotlib_pyplot().subplots(1, 2, figsize=(11, 4.2))
    Kc, Ac = np.asarray(s["map_Kp"], float), np.asarray(s["map_alpha"], float)
    # colours clipped at omega / 2: beyond it the first-harmonic averaging does not apply
    vmin = min(0.0, float(np.nanmin(grid))) if finite.any() else 0.0
    mesh = b1.pcolormesh(Kc, Ac, grid, shading="nearest", cmap="viridis", vmin=vmin, vmax=omega / 2)
    b1.set_facecolor("0.85")  # no orbit found
    cbar = fig.colorbar(mesh, ax=b1, extend="max")
    cbar.set_label("max Re [1/s]")
    b1.set_xscale("log")
    b1.set_yscale("log")
    b1.plot([s["Kp0"]], [s["alpha0"]], "r*", ms=12, label="published gains")
    for r in sims:
        b1.plot(r["Kp"], r["alpha"], "wo" if r["simulated"] == "held" else "wx", ms=7, mew=2)
    b1.set_xlabel("Kp [V/m]")
    b1.set_ylabel("alpha [Wb/m]")
    b1.set_title("certainty equivalence, averaged (x: lost in simulation)")
    b1.legend(loc="lower right", fontsize=8)
    for name, style in (("gamma", "o-"), ("gamma_p", "s-")):
        rs = [r for r in sweeps if r["parameter"] == name]
        base = T.gamma if name == "gamma" else T.gamma_p
        b2.semilogx([r["value"] / base for r in rs], [r["max Re [1/s]"] for r in rs], style, label=name)
    rs = [r for r in sweeps if r["parameter"] == "n"]
    b2.semilogx([r["value"] / T.n for r in rs], [r["max Re [1/s]"] for r in rs], "^-", label="n")
    b2.axhline(0.0, color="k", lw=0.8)
    b2.set_yscale("symlog", linthresh=10.0)
    b2.set_xlabel("parameter / paper's value")
    b2.set_ylabel("max Re of the averaged poles [1/s]")
    b2.set_title("one at a time, at the published Kp, alpha")
    b2.legend()
    fig.tight_layout()
    ctx.figure(fig, "ce_stability_map", "Largest real part of the averaged certainty-equivalence poles over the gains")
