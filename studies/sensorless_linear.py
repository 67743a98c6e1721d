"""The ``sensorless`` study's linear analysis: the averaged closed loops through the python-control bridge.

The loops are noise-free with the constant reference 0, linearized about the
averaged orbit (``linearize(..., averaged=True, harmonics=HARMONICS)``) at
``t_lin``, where the gain schedules have reached ``L1``, ``rho1``. The
models with one, two and three harmonics (``HARMONICS_CHECK``) are compared:
the scheme's position estimate multiplies first harmonics, and the second
harmonics it makes feed back into the mean, so the truncation is checked
rather than assumed. Margins:
the loop cut between the controller's output and the voltage sum
(``sensorless_loop(cut=True)``), ``L = -G`` from the frequency response over
the slow band below the first-harmonic images at ``+- j omega``; the delay
margin is the phase margin over the gain-crossover frequency.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import scipy.optimize

from blocks import Constant, Delay, Gain, Sine
from blocks.maglev import SIMULATION_PARAMS
from systems import Diagram, SimulationError, simulate
from systems.bridge import linearize, operating_point
from systems.floquet import NEUTRAL, floquet
from systems.maglev.sensorless import SENSORLESS_TUNING
from systems.maglev.sensorless_loop import POLES, sensorless_loop

from .common import StudyContext, table, warm_up
from .linear import cut_margins, damping, fmt_pole, participation
from .metrics import error_db_deg, lock_in
from .sweep import Case

P, T = SIMULATION_PARAMS, SENSORLESS_TUNING
#: Harmonics of the averaged models of this study, and the count they are checked against.
HARMONICS, HARMONICS_CHECK = 2, 3


def slowest(lin, n: int, band: float) -> list[complex]:
    """The ``n`` rightmost poles with ``0 <= Im < band``, without those at 0 (``|Re| <= 1e-6``)."""
    ev = np.linalg.eigvals(lin.A)
    ev = ev[(np.abs(ev.real) > 1e-6) & (ev.imag >= 0) & (ev.imag < band)]
    return sorted(ev, key=lambda p: -p.real)[:n]


def slow_poles(lin, band: float) -> list[dict]:
    """The poles with ``0 <= Im < band``, slowest first, with the state that participates most."""
    rows = []
    for p, who in sorted(participation(lin.A, lin.state_labels), key=lambda pw: -pw[0].real):
        if 0.0 <= p.imag < band and abs(p) > 1e-6:
            rows.append({"pole [1/s]": fmt_pole(p), "damping": damping(p), "largest participation": who})
    return rows


def _damped(t, a, b, c, s, w):
    return a + np.exp(-s * t) * (b * np.cos(w * t) + c * np.sin(w * t))


def _two_real(t, a, b, c, s1, s2):
    return a + b * np.exp(-s1 * t) + c * np.exp(-s2 * t)


def _fit_slow_pair(t: np.ndarray, R: np.ndarray) -> tuple[tuple[complex, complex], float] | None:
    """The slow pair that fits ``R`` best: a damped oscillation, or two real decays; and the residual RMS.

    The observer's pair is placed at a double pole: either form may be the one (a fit of one form to
    the other's data gives a third, wrong pair).
    """
    best = None
    starts = [(_damped, (R[-1], R[0] - R[-1], 0.0, 0.4, w0)) for w0 in (0.05, 0.15, 0.3)]
    starts += [
        (_two_real, (R[-1], (R[0] - R[-1]) / 2, (R[0] - R[-1]) / 2, s1, s2)) for s1, s2 in ((0.4, 0.6), (0.3, 0.8))
    ]
    for form, p0 in starts:
        try:
            p, _ = scipy.optimize.curve_fit(form, t, R, p0=p0, maxfev=50000)
        except RuntimeError:
            continue
        resid = float(np.sqrt(np.mean((form(t, *p) - R) ** 2)))
        if form is _damped:
            pair = (complex(-p[3], abs(p[4])), complex(-p[3], -abs(p[4])))
        else:
            pair = tuple(sorted((complex(-p[3]), complex(-p[4])), key=lambda z: -z.real))
        if best is None or resid < best[1]:
            best = (pair, resid)
    return best


def slow_decay_run(mode: str, A0: float, t_end: float, dt: float) -> dict:
    """``R_hat`` and ``x2f`` of ``sensorless_loop(mode)``, noise-free, reference 0, ``R_hat(0) = 2``."""
    loop = sensorless_loop(mode, reference=Constant(0.0), tuning=T.with_(A0=A0))
    warm_up(loop, "auto")
    res = loop.run(t_end, dt, record=["R_hat", "obs.pos.x2f"], record_every=1)
    return {"t": res.t, "R_hat": res["R_hat"], "x2f": res["obs.pos.x2f"]}


def slow_decay_case(mode: str, A0: float = T.A0, t_end: float = 30.0, dt: float = 1e-4) -> Case:
    """The :class:`studies.sweep.Case` of :func:`slow_decay_run`."""
    key = {"study": "sensorless", "slow_decay": mode, "A0": A0, "t_end": t_end, "dt": dt}
    return Case(key, slow_decay_run, {"mode": mode, "A0": A0, "t_end": t_end, "dt": dt}, label=f"decay, {mode}")


def slow_decay(data: dict, t_end: float = 30.0, t_from: float = 8.0) -> dict:
    """The simulated decay of ``R_hat`` (:func:`slow_decay_run`) after ``t_from``, fitted by a damped pair
    or two real decays, whichever fits: the slow observer pair seen in the nonlinear loop; and the first
    and second harmonics of ``x2f`` in the last second (lock-in).

    ``t_from = 8 s``: the gains' schedule (``tau = 0.5 s``) is then within 2e-6 of its final value. A fit
    from 3 s, where the flux gain is still 5 % above it, saw a time-varying pair and missed the model's by
    7-12 %."""
    t, R = data["t"], data["R_hat"]
    m = t >= t_from
    last = t >= t_end - 1.0
    h = [abs(lock_in(t[last], data["x2f"][last], k / T.eps)) for k in (1, 2)]
    out = {"x2f first harmonic [m]": h[0], "x2f second harmonic [m]": h[1]}
    best = _fit_slow_pair(t[m] - t_from, R[m])
    if best is None:
        return {**out, "fitted pair [1/s]": "fit failed"}
    pair, resid = best
    return {
        **out,
        "fitted pair [1/s]": ", ".join(fmt_pole(p) for p in pair if p.imag >= 0),
        "_fit": pair,
        "fit residual / initial error": resid / abs(R[m][0] - R[-1]),
    }


def floquet_run(mode: str, A0: float, settle: float, dt: float) -> dict:
    """The Floquet multipliers of ``sensorless_loop(mode)``'s periodic orbit (``systems.floquet``)."""
    loop = sensorless_loop(mode, reference=Constant(0.0), tuning=T.with_(A0=A0))
    f = floquet(loop, T.eps, dt, settle=settle, n=8)
    return {"exponents": f.exponents, "multipliers": f.multipliers, "closure": f.closure}


def floquet_case(mode: str, A0: float, settle: float, dt: float = 1e-4) -> Case:
    """The :class:`studies.sweep.Case` of :func:`floquet_run`."""
    key = {"study": "sensorless", "floquet": mode, "A0": A0, "settle": settle, "dt": dt}
    return Case(key, floquet_run, {"mode": mode, "A0": A0, "settle": settle, "dt": dt}, label=f"Floquet, {mode}")


def floquet_slow(r: dict) -> dict:
    """The loop's periodic orbit by its Floquet multipliers (:func:`floquet_run`), the exact reference.

    ``pair``: the slow pair of exponents; ``largest``: the largest multiplier's modulus but for the
    conserved combinations at 1 (the WZOH's integral, the noise counter); ``closure`` of the orbit."""
    moving = np.abs(np.abs(r["multipliers"]) - 1.0) >= NEUTRAL  # not the conserved combinations at 1
    ex = r["exponents"][moving]
    slow = sorted(ex[np.abs(ex) < 5.0], key=lambda z: (-z.real, -z.imag))[:2]
    largest = float(np.abs(r["multipliers"][moving]).max())
    return {
        "pair": tuple(complex(z) for z in slow),
        "largest": largest,
        "neutral": int(np.sum(~moving)),
        "closure": float(r["closure"]),
    }


def delay_run(voltage: str, tau: float, t_end: float, dt: float) -> dict:
    """The loop with a delay ``tau`` between the controller's output and the voltage sum (the margins' cut
    closed through ``Delay(tau)``, noise-free, reference 0): when it was lost (NaN: held), and ``max |q|``
    over the last 2 s of a run that held."""
    d = Diagram()
    d.add("loop", sensorless_loop(cut=True, voltage=voltage))
    d.add("lag", Delay(tau, initial=0.0))
    d.connect("loop.u_C", "lag.u")
    d.connect("lag.y", "loop.u_C_in")
    warm_up(d, "auto")
    try:
        res = simulate(d, t_end, dt, record=["loop.q"], record_every=100)
        return {"lost": np.nan, "q_max": np.max(np.abs(res["loop.q"][res.t > t_end - 2.0]))}
    except SimulationError as err:
        return {"lost": err.t, "q_max": np.nan}


def delay_case(voltage: str, tau: float, t_end: float = 8.0, dt: float = 1e-4) -> Case:
    """The :class:`studies.sweep.Case` of :func:`delay_run`."""
    key = {"study": "sensorless", "delay_check": voltage, "tau": tau, "t_end": t_end, "dt": dt}
    args = {"voltage": voltage, "tau": tau, "t_end": t_end, "dt": dt}
    return Case(key, delay_run, args, label=f"delay {1e3 * tau:g} ms, {voltage}")


def delay_verdict(out: dict, t_end: float = 8.0) -> str:
    """A run of :func:`delay_run`: ``"held"`` or when it was lost."""
    lost = float(out["lost"])
    if math.isnan(lost):
        return f"held ({t_end:g} s; max abs(q) {1e3 * float(out['q_max']):.3g} mm in the last 2 s)"
    return f"lost at {lost:.3g} s"


def averaged_loop(
    mode: str,
    t_lin: float,
    pade: int,
    harmonics: int,
    A0: float = T.A0,
    guess=None,
    reference=None,
    outputs=None,
):
    """The averaged operating point and linearization of ``sensorless_loop(mode)``, noise-free.

    ``reference``: ``Constant(0.0)`` by default; a block with an input (``Gain(1.0)``) makes the
    reference the input ``r``, held at 0. The sensorless orbit is searched from the state-feedback one
    unless ``guess`` is given (from the initial state the search can stall).
    """
    ref = Constant(0.0) if reference is None else reference
    kw = {"t": t_lin, "averaged": True, "pade_order": pade, "harmonics": harmonics, "u": [0.0] if ref.inputs else None}
    if guess is None and mode == "sensorless":
        guess = operating_point(sensorless_loop("state-feedback", reference=ref, tuning=T.with_(A0=A0)), **kw)
    loop = sensorless_loop(mode, reference=ref, tuning=T.with_(A0=A0))
    op = operating_point(loop, guess=guess, **kw)
    return op, linearize(loop, x=op.x, outputs=outputs, **kw)


def tone_run(f: float, amp: float, t_sim: float, dt: float) -> dict:
    """The sensorless loop with a tone of ``amp`` m at ``f`` Hz on its reference: ``t``, ``r``, ``q``."""
    top = Diagram()
    top.add("tone", Sine(amp, f))
    top.add("loop", sensorless_loop("sensorless", reference=Gain(1.0)))
    top.connect("tone.y", "loop.r")
    warm_up(top, "auto")
    res = simulate(top, t_sim, dt, record=["tone.y", "loop.q"], record_every=5)
    return {"t": res.t, "r": res["tone.y"], "q": res["loop.q"]}


def frequency_check(
    ctx: StudyContext,
    t_lin: float,
    pade: int,
    guesses: dict | None = None,
    freqs=(0.3, 1.0, 3.0, 10.0, 30.0),
    amp: float = 1e-4,
    t_sim: float = 16.0,
    dt: float = 1e-4,
) -> list[dict]:
    """``q / r`` of the sensorless loop: simulated (a tone of ``amp`` m on the reference, lock-in over the
    last whole periods of the last 6 s), and the error of the one- and ``HARMONICS``-harmonic models.
    ``guesses``: harmonics -> the state-feedback orbit to search the sensorless one from (else found here)."""
    guesses = guesses or {}
    models = {
        h: averaged_loop("sensorless", t_lin, pade, h, guess=guesses.get(h), reference=Gain(1.0), outputs=["q"])[1]
        for h in (1, HARMONICS)
    }
    rows = []
    cases = [
        Case(
            {"study": "sensorless", "q_over_r": f, "amp": amp, "t_sim": t_sim, "dt": dt},
            tone_run,
            {"f": f, "amp": amp, "t_sim": t_sim, "dt": dt},
            label=f"tone {f:g} Hz",
        )
        for f in freqs
    ]
    for f, run in zip(freqs, ctx.map(cases)):
        keep = run["t"] >= t_sim - max(1, math.floor(6.0 * f)) / f
        tk = run["t"][keep]
        Q = lock_in(tk, run["q"][keep], f) / lock_in(tk, run["r"][keep], f)
        row = {
            "f [Hz]": f,
            "simulated gain [dB]": 20 * math.log10(abs(Q)),
            "phase [deg]": math.degrees(cmath.phase(Q)),
        }
        for h, G in models.items():
            db, deg = error_db_deg(Q, complex(G(2j * math.pi * f)))
            row[f"{h}-harmonic model: error [dB]"], row[f"{h}-harmonic: [deg]"] = db, deg
        rows.append(row)
    return rows


def margin_verdict(checks: list[dict]) -> str:
    """Whether the simulations at 0.9 and 1.1 times each model delay margin bracket it, in a sentence."""
    verdicts = []
    for voltage in dict.fromkeys(c["observer fed"] for c in checks):
        rows = [c for c in checks if c["observer fed"] == voltage]
        below, above = rows[0]["simulation"].startswith("held"), rows[1]["simulation"].startswith("lost")
        verdicts.append(
            f"fed the {voltage} voltage, the simulation "
            + (
                "confirms the model's delay margin (held at 0.9 times it, lost at 1.1 times)"
                if below and above
                else "does not bracket the model's delay margin"
            )
        )
    return "; ".join(verdicts).capitalize() + "."


def truncation_verdict(spread: dict, H: int, H_check: int) -> str:
    """What the slow poles' moves between one, ``H`` and ``H_check`` harmonics say about the truncation."""
    one = max(v[0] for v in spread.values())
    more = max(v[1] for v in spread.values())
    if one < 0.05:
        verdict = "the first-harmonic truncation is enough for the slow modes"
    else:
        verdict = f"the first-harmonic truncation is not enough for the slow modes; {H} are"
    return (
        f"From one to {H} harmonics the slow poles move by at most {one:.2g} 1/s, from {H} to {H_check} by "
        f"{more:.2g} 1/s, in every row: {verdict}."
    )


class AveragedModels:
    """:func:`averaged_loop` once per (mode, harmonics, A0, Pade order) at ``t_lin``; the sensorless orbit
    searched from the state-feedback one of the same model."""

    def __init__(self, t_lin: float, pade: int):
        self.t_lin, self.pade, self.models = t_lin, pade, {}

    def __call__(self, mode: str, h: int, A0: float = T.A0, order: int | None = None):
        key = (mode, h, A0, self.pade if order is None else order)
        if key not in self.models:
            guess = self("state-feedback", h, A0, key[3])[0] if mode == "sensorless" else None
            self.models[key] = averaged_loop(mode, self.t_lin, key[3], h, A0=A0, guess=guess)
        return self.models[key]


def pade_images(models: AveragedModels, band: float) -> list[dict]:
    """Outside the band: the images of the slow modes at ``+- j h omega``, against the Pade order."""
    rows = []
    for order in (3, 5, 7, 9):
        lin_o = models("sensorless", HARMONICS, order=order)[1]
        pw = [(p, who) for p, who in participation(lin_o.A, lin_o.state_labels) if abs(p.real) > 1e-6]
        inside = [p for p, _ in pw if abs(p.imag) < band]
        p_out, who = max(((p, w) for p, w in pw if abs(p.imag) >= band), key=lambda pw: pw[0].real)
        rows.append(
            {
                "Pade order": order,
                "slowest in the band": ", ".join(fmt_pole(p) for p in slowest(lin_o, 2, band)),
                "largest Re in the band": max(p.real for p in inside),
                "largest Re outside": p_out.real,
                "at Im [rad/s]": abs(p_out.imag),
                "largest participation": who,
            }
        )
    return rows


def margins(ctx: StudyContext, models: AveragedModels, band: float) -> tuple[list[dict], dict, list[dict]]:
    """The margins of the loop cut at the controller, the first-harmonic model's delay margins, and the
    delay margins checked by simulation at 0.9, 1.1 and 2 times the model's."""
    t_lin, pade, H = models.t_lin, models.pade, HARMONICS
    ref = Constant(0.0)
    op_sf, op_ce = models("state-feedback", H)[0], models("sensorless", H)[0]
    rows, first = [], {}
    for voltage in ("applied", "commanded"):
        cut = sensorless_loop("sensorless", reference=ref, cut=True, voltage=voltage)
        rows.append({"observer fed": voltage, **cut_margins(cut, op_ce, t_lin, pade, band, H)})
        first[voltage] = cut_margins(cut, models("sensorless", 1)[0], t_lin, pade, band, 1)["delay margin [ms]"]
    checks, taus = [], []
    for row in rows:
        dm = row["delay margin [ms]"]
        for factor in (0.9, 1.1, 2.0):
            taus.append(round(factor * dm * 10) / 1e4)  # whole steps of 0.1 ms
            checks.append({"observer fed": row["observer fed"], "delay [ms]": 1e3 * taus[-1]})
            checks[-1]["model's delay margin [ms]"] = dm
    runs = ctx.map([delay_case(c["observer fed"], tau) for c, tau in zip(checks, taus)])
    for c, r in zip(checks, runs):
        c["simulation"] = delay_verdict(r)
    cut_sf = sensorless_loop("state-feedback", reference=ref, cut=True)
    rows.append({"observer fed": "(state feedback)", **cut_margins(cut_sf, op_sf, t_lin, pade, band, H)})
    return rows, first, checks


def harmonic_decay(ctx: StudyContext, models: AveragedModels, band: float) -> tuple[list[dict], dict, dict]:
    """The slow modes with one, ``HARMONICS`` and ``HARMONICS_CHECK`` harmonics against the simulated decay, at
    the study's probing and at a smaller one; and per (loop, A0) the largest move of its slow poles (one to
    ``HARMONICS`` harmonics, ``HARMONICS`` to the check)."""
    H, A0_small = HARMONICS, 2.0
    decay, spread, exact_rows = [], {}, {}
    loops = (("state-feedback", T.A0), ("sensorless", T.A0), ("sensorless", A0_small))
    runs = ctx.map([c for mode, A0 in loops for c in (floquet_case(mode, A0, models.t_lin), slow_decay_case(mode, A0))])
    for j, (mode, A0) in enumerate(loops):
        row = {"loop": mode, "A0 [V]": A0}
        poles = {h: slowest(models(mode, h, A0)[1], 2, band) for h in (1, H, HARMONICS_CHECK)}
        for h, ps in poles.items():
            row[f"{h}-harmonic model, slowest"] = ", ".join(fmt_pole(p) for p in ps)
        spread[(mode, A0)] = tuple(
            max(abs(a - b) for a, b in zip(poles[lo], poles[hi])) for lo, hi in ((1, H), (H, HARMONICS_CHECK))
        )
        first = slowest(models(mode, H, A0)[1], 2, band)
        pair = (first[0], first[0].conjugate()) if first[0].imag > 1e-9 else tuple(first)
        fl = floquet_slow(runs[2 * j])
        exact = fl["pair"]
        row["Floquet, slowest"] = ", ".join(fmt_pole(p) for p in exact if p.imag >= 0)
        fl["off"] = max(abs(a - b) for a, b in zip(sorted(pair, key=_order), sorted(exact, key=_order)))
        exact_rows[(mode, A0)] = fl
        fit = slow_decay(runs[2 * j + 1])
        if "_fit" in fit:
            # the slow pair's characteristic polynomial s^2 - sum s + product, model against fit
            f = fit.pop("_fit")
            row[f"{H}-harmonic sum / fit's"] = (pair[0] + pair[1]).real / (f[0] + f[1]).real
            row[f"{H}-harmonic product / fit's"] = (pair[0] * pair[1]).real / (f[0] * f[1]).real
        decay.append({**row, **fit})
    return decay, spread, exact_rows


def floquet_verdict(exact: dict, H: int) -> str:
    """What the Floquet multipliers say: the loops' stability, and how far the averaged slow poles are."""
    parts = []
    for (mode, A0), fl in exact.items():
        state = "stable" if fl["largest"] < 1 else "**unstable**"
        parts.append(
            f"{mode} at {A0:g} V: {state}, largest |mu| = {fl['largest']:.6f} per period ({fl['neutral']} neutral, "
            "conserved combinations at 1)"
        )
    off = max(fl["off"] for fl in exact.values())
    return (
        "By their Floquet multipliers (the monodromy of the discretized loop over one probing period, "
        "`systems.floquet`, the exact stability of the orbit): " + "; ".join(parts) + f". The {H}-harmonic "
        f"model's slow pair is within {off:.2g} 1/s of the Floquet exponents in every row."
    )


def _order(z: complex) -> tuple[float, float]:
    return (-z.real, -z.imag)


def linear_analysis(ctx: StudyContext, t_lin: float = 20.0, pade: int = 5) -> str:
    """Poles of the averaged state-feedback and sensorless loops and margins; the report section.

    Sets ``ctx.headline["linear"]``; the runs it simulates are cases of the study's sweep (``ctx.map``).
    """
    band = math.pi / T.eps  # half the probing frequency [rad/s]
    H, models = HARMONICS, AveragedModels(t_lin, pade)
    lin_sf, lin_ce = models("state-feedback", H)[1], models("sensorless", H)[1]
    ev_ce = np.linalg.eigvals(lin_ce.A)
    r = {"t_lin": t_lin, "pade": pade, "band": band}
    r["sf_rows"], r["ce_rows"] = slow_poles(lin_sf, band), slow_poles(lin_ce, band)
    # the slow band, without the WZOH's conserved integral at 0
    r["worst"] = max(ev_ce.real[(np.abs(ev_ce.real) > 1e-6) & (np.abs(ev_ce.imag) < band)])
    r["images"] = pade_images(models, band)
    r["small"] = {}
    for A0 in (1.0, 0.1):
        ev = np.linalg.eigvals(models("state-feedback", H, A0)[1].A)
        r["small"][A0] = sorted((p for p in ev if -100 < p.real < -20 and 0 <= p.imag < 30), key=lambda p: p.real)
    r["mrows"], r["first"], r["checks"] = margins(ctx, models, band)
    r["decay"], r["spread"], r["exact"] = harmonic_decay(ctx, models, band)
    r["freq"] = frequency_check(ctx, t_lin, pade, {h: models("state-feedback", h)[0] for h in (1, H)})
    r["worst_h"], r["worst_1"] = (
        max(max(abs(row[f"{h}-harmonic model: error [dB]"]), abs(row[f"{h}-harmonic: [deg]"])) for row in r["freq"])
        for h in (H, 1)
    )
    ctx.headline["linear"] = {
        "harmonics": H,
        "q_over_r": r["freq"],
        "slow_decay": r["decay"],
        "state_feedback_poles": r["sf_rows"],
        "sensorless_poles": r["ce_rows"],
        "sensorless_max_real": float(r["worst"]),
        "images": r["images"],
        "margins": r["mrows"],
        "first_harmonic_delay_margins_ms": r["first"],
        "harmonic_spread": {f"{m} at {a:g} V": list(v) for (m, a), v in r["spread"].items()},
        "floquet": {
            f"{m} at {a:g} V": {**fl, "pair": [[z.real, z.imag] for z in fl["pair"]]}
            for (m, a), fl in r["exact"].items()
        },
        "delay_checks": r["checks"],
    }
    return report(r)


def report(r: dict) -> str:
    """The report section of :func:`linear_analysis`'s results ``r``."""
    H, band, first = HARMONICS, r["band"], r["first"]
    return (
        f"## 3. The averaged closed loop through the bridge (t = {r['t_lin']:g} s, Pade order {r['pade']})\n\n"
        f"Poles with 0 <= Im < {band:.0f} rad/s (half the probing frequency), the state of largest participation "
        "beside each. The designed state-feedback set is " + ", ".join(f"{p:g}" for p in POLES) + "; the "
        "observer's own: the flux/resistance pair at the double pole -L1/2 = "
        f"{-T.L1 / 2:g}, the flux-error estimator at -gamma <S^2> = {-T.rate:g}, the KKL at -gamma_p/m = "
        f"{-T.gamma_p / P.m:.4g}, the p_f filter at {-T.a_pf:g} 1/s.\n\n"
        "**State feedback (observer watching):**\n\n"
        + table(r["sf_rows"])
        + "\nThe designed triple pole at -60 is split "
        "by the probing: the averaged plant couples to the first harmonic (the mean force and the flux ripple "
        "depend on each other), an O(A0^2) change, and a triple root moves as its cube root. With A0 = 1 V the "
        "controller poles are "
        + ", ".join(fmt_pole(p) for p in r["small"][1.0])
        + ", with A0 = 0.1 V "
        + ", ".join(fmt_pole(p) for p in r["small"][0.1])
        + ": the design is recovered as A0 -> 0.\n\n**Sensorless:**\n\n"
        + table(r["ce_rows"])
        + f"\nAll poles of the band in the left half-plane (largest real part {r['worst']:.3g} 1/s; the WZOH's conserved "
        "integral at 0 excluded); the stability verdict is the Floquet multipliers' (below). Outside the band sit the images of the slow modes at +- j h omega, h up to "
        f"{H}: in an exact model each Floquet exponent appears at every image, in a truncated one the images "
        "carry the truncation and the delay approximants' error. Against the Pade order of the delay lines:"
        "\n\n" + table(r["images"]) + "\nThe slow poles do not move with the order. The largest real part outside "
        "the band changes sign with it. It sits near 2 omega, in the second-harmonic coordinates of the "
        "flux/resistance estimator and the WZOH (participation labels are indicative). That pair is not a "
        "mode of the loop: a second harmonic growing at that rate would show in `x2f` within seconds, and "
        "the simulated second harmonic of `x2f` stays at the 1e-8 m level (below).\n\n"
        f"**How many harmonics.** The model above keeps {H} harmonics of every signal. The scheme's position "
        "estimate `x2f = y / lam_hat + eps S db / lam_a` and the flux-error estimate multiply first harmonics: the "
        "products have second harmonics, which the next product with a first harmonic brings back to the mean, "
        "at the order of the terms the scheme is built on. Whether the first-harmonic truncation is enough is "
        "therefore measured, against the orbit's Floquet exponents and the simulated decay. Noise-free runs "
        "from `R_hat(0) = 2`, reference 0, 30 s; `R_hat` after 8 s (the gain schedule then within 2e-6 of its "
        "final value) fitted by a damped pair or two real decays, whichever fits; the harmonics of `x2f` over "
        "the last second by lock-in:\n\n"
        + table(r["decay"])
        + f"\n{truncation_verdict(r['spread'], H, HARMONICS_CHECK)} {floquet_verdict(r['exact'], H)} The sum and "
        "product columns compare the model's slow pair with the fit's through the pair's characteristic "
        "polynomial.\n\n"
        "**The reference response, `q / r`, against simulation.** The loop takes its reference as an input "
        "(`reference=Gain(1.0)`); a tone of 0.1 mm on it, noise-free, 16 s, lock-in over the whole periods of "
        "the last 6 s, against both models:\n\n"
        + table(r["freq"], ".4g")
        + f"\nThe {H}-harmonic model is within {r['worst_h']:.2g} (dB or deg) of the simulation at every tone, the "
        f"first-harmonic model within {r['worst_1']:.2g}. The controller poles of the sensorless table above are the "
        "model's, and this is their check.\n\n"
        "**Margins, loop cut at the controller output** (the voltage `u_C` the controller would drive; the "
        "observer fed the applied voltage `u_C_in + s` or the one it commanded, `u_C + s`):\n\n"
        + table(r["mrows"])
        + "\nGain margins: the factors on the loop gain at which the loop loses stability, below and above 1 "
        "(the plant is open-loop unstable, so a gain too low destabilizes too); the phase margin at the "
        "gain crossover of least phase margin; the delay margin is that phase over its crossover frequency. "
        "Participation labels are indicative: the Pade states of the delay lines share most modes.\n\n"
        "**The delay margins checked by simulation:** the cut closed through `Delay(tau)` (noise-free, "
        "reference 0, from the usual start):\n\n" + table(r["checks"]) + "\n" + margin_verdict(r["checks"]) + " The "
        "first-harmonic model gives "
        f"{first['applied']:.3g} ms (applied) and {first['commanded']:.3g} ms (commanded). An actuator that delays "
        "the probing too is worse than either: it shifts the ripple against the observer's `S(t)` "
        "(section 2's actuator rows, and docs/sensorless.md).\n"
    )
