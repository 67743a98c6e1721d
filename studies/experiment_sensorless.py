"""The ``experiment`` study's section 3: the flux scheme of docs/sensorless.md on the rig's column at 33 Hz.

The tuning follows the scheme's rules (:func:`systems.maglev.rig.rig_sensorless_tuning`):
``i_star`` the plant's equilibrium current, ``R_hat(0)`` 21 % low, ``db`` and the probing's force from
``eps``, the gains placed on the model's averaged plant; *transplanted* keeps the rates of
``eps = 0.01``, *time-scaled* divides every rate set against the probing by 3
(:func:`systems.maglev.rig.rig_poles`). The amplitude is the rig's 1.5 V, or the one whose flux ripple
is the design's fraction of the levitation flux (:func:`systems.maglev.rig.ripple_amplitude`).

Runs: the 0 / -1 mm pulse of period 4 s from 1 s (the ``sensorless`` study's), the rig's current
sensor (noise, quantum, 1 kHz) over ``sl_seeds`` seeds, and once noise-free. The Floquet multipliers
(:mod:`systems.floquet`) of each variant's orbit (reference 0, noise-free) are taken after a state-
feedback warm-up of ``FLOQUET_SETTLE`` (the controller switches to the estimates at the start of the
monodromy): with the final gains, and with the gains frozen at their ``t = 0`` values (``L0``, ``rho0``),
the gains the loop starts with.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from blocks import Constant
from blocks.maglev import EXPERIMENT_PARAMS, SIMULATION_PARAMS
from systems import SimulationError
from systems.floquet import floquet
from systems.maglev.loops import pulse_reference
from systems.maglev.rig import RIG_SENSORS, rig_poles, rig_sensorless_tuning, ripple_amplitude
from systems.maglev.sensorless_loop import integral_gains, sensorless_loop

from .common import StudyContext, loop_case, matplotlib_pyplot, run_loops, table
from .kalman_loop import held_interval
from .metrics import defined_mean_ci, interval_cells, loss, rms
from .sweep import Builder, Case

P, S = EXPERIMENT_PARAMS, RIG_SENSORS
EPS = 0.03
RECORD = ["q", "q_ref", "q_hat", "R_hat", "u_C"]
#: Seconds of state feedback before a Floquet monodromy (whole probing periods; the schedule long over).
FLOQUET_SETTLE = 6.0
#: Multipliers within this of the unit circle are conserved combinations (the WZOH's integral, the
#: integrator's direction along the orbit family, the noise counter): 1e-5 per period is a time constant
#: of 50 min at eps = 0.03 s, below what the central differences resolve here.
NEUTRAL_HERE = 1e-5
A0_RIPPLE = ripple_amplitude(P, EPS)
#: The current noise of the simulation column in proportion to its equilibrium current (3 mA of 80 mA),
#: against the rig's 3 mA of 45 mA: the factor on the rig's noise.
NOISE_RATIO = P.current_eq(0.0) / SIMULATION_PARAMS.current_eq(0.0)
#: The Floquet grid of the time-scaled design: amplitudes [V], and the flux gain frozen at these
#: fractions of L0 (None: the schedule's end, L1).
FLOQUET_A0 = (1.5, 2.5, 3.5, round(A0_RIPPLE, 3))
FLOQUET_GAINS = (None, 0.25, 0.5, 1.0)
#: The state-feedback warm-ups [s]: the switch to the estimates at 2 s (midway between the reference's
#: steps at 1 and 3 s; the schedule is then at L = 2.0, below 0.5 L0, the largest start gain of the
#: Floquet grid whose orbit is stable at 1.5 V), with a step at 3 s (L = 1.19) and midway again at
#: 4 s (L = 0.77): how late the switch must come.
WARMUPS = (2.0, 3.0, 4.0)
#: Section 3's designs: label -> (rig_sensorless_tuning's A0 and scaled, the loop's mode and warm-up).
VARIANTS = {
    "transplanted, A0 = 1.5 V": {"A0": 1.5, "scaled": False},
    "time-scaled, A0 = 1.5 V": {"A0": 1.5, "scaled": True},
    f"time-scaled, A0 = {A0_RIPPLE:.3g} V (ripple rule)": {"A0": A0_RIPPLE, "scaled": True},
    **{
        f"time-scaled, A0 = {A0:.3g} V, {w:g} s warm-up": {"A0": A0, "scaled": True, "warmup": w}
        for A0 in (1.5, A0_RIPPLE)
        for w in WARMUPS
    },
    f"time-scaled, A0 = 1.5 V, {WARMUPS[-1]:g} s warm-up, current noise x {NOISE_RATIO:.3g}": {
        "A0": 1.5,
        "scaled": True,
        "warmup": WARMUPS[-1],
        "noise_factor": NOISE_RATIO,
    },
    "time-scaled, A0 = 1.5 V, L0 halved": {"A0": 1.5, "scaled": True, "L0_factor": 0.5},
    f"time-scaled, A0 = {A0_RIPPLE:.3g} V, L0 halved": {"A0": A0_RIPPLE, "scaled": True, "L0_factor": 0.5},
    "state feedback, time-scaled gains, A0 = 1.5 V": {"A0": 1.5, "scaled": True, "mode": "state-feedback"},
}
#: The variants whose orbits the Floquet multipliers check.
FLOQUET_VARIANTS = (
    "transplanted, A0 = 1.5 V",
    "time-scaled, A0 = 1.5 V",
    f"time-scaled, A0 = {A0_RIPPLE:.3g} V (ripple rule)",
)


def build(
    A0: float,
    scaled: bool,
    seed: int = 0,
    noisy: bool = True,
    mode: str = "sensorless",
    warmup: float | None = None,
    constant_ref: bool = False,
    frozen: float | None = None,
    noise_factor: float = 1.0,
    L0_factor: float = 1.0,
):
    """The flux-scheme loop of a variant on the rig's plant (a worker's builder).

    ``frozen``: the flux gain held at ``frozen L0`` throughout (``rho = L^2 / (4 i*^2)`` with it);
    ``noise_factor`` scales the rig's current noise; ``L0_factor`` the schedule's initial flux gain.
    """
    tuning = rig_sensorless_tuning(P, A0=A0, eps=EPS, scaled=scaled)
    tuning = tuning.with_(L0=tuning.L0 * L0_factor)
    if frozen is not None:
        tuning = tuning.with_(schedule=False, L1=frozen * tuning.L0)
    sensor = S if noisy else S.quiet()
    sensor = replace(sensor, i_noise=sensor.i_noise * noise_factor)
    return sensorless_loop(
        mode,
        params=P,
        tuning=tuning,
        poles=rig_poles(EPS, scaled=scaled),
        noise=sensor.i_noise,
        quantum=sensor.i_quantum,
        noise_period=sensor.period,
        seed=seed,
        reference=Constant(0.0) if constant_ref else pulse_reference(),
        warmup=warmup,
    )


def floquet_run(A0: float, scaled: bool, frozen: float | None, dt: float) -> dict:
    """Floquet multipliers of a variant's noise-free orbit after the state-feedback warm-up, or where it diverged."""
    loop = build(A0, scaled, noisy=False, warmup=FLOQUET_SETTLE, constant_ref=True, frozen=frozen)
    try:
        f = floquet(loop, EPS, dt, settle=FLOQUET_SETTLE, n=8)
    except SimulationError as err:
        return {"failed": np.array(f"{str(err).split(';')[0]}"), "t_fail": np.array(float(err.t))}
    return {
        "multipliers": f.multipliers,
        "exponents": f.exponents,
        "dominant": np.array(f.dominant),
        "closure": np.array(f.closure),
    }


def averaged_run(A0: float, frozen: float | None, t_lin: float = 20.0, pade: int = 5, harmonics: int = 2) -> dict:
    """The time-scaled design's averaged model about its orbit (``systems.bridge``, two harmonics): the slowest
    poles of the band below half the probing frequency, the states that share the rightmost one most, and
    the margins of the loop cut at the controller's output (:func:`studies.linear.cut_margins`)."""
    import warnings

    from systems.bridge import linearize, operating_point

    from .linear import cut_margins

    def loop(mode: str, cut: bool = False):
        T1 = rig_sensorless_tuning(P, A0=A0, eps=EPS, scaled=True)
        if frozen is not None:
            T1 = T1.with_(schedule=False, L1=frozen * T1.L0)
        return sensorless_loop(mode, params=P, tuning=T1, poles=rig_poles(EPS), reference=Constant(0.0), cut=cut)

    kw = {"t": t_lin, "averaged": True, "pade_order": pade, "harmonics": harmonics}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the time-periodic and Pade notices, stated in the report
        guess = operating_point(loop("state-feedback"), **kw)
        op = operating_point(loop("sensorless"), guess=guess, **kw)
        lin = linearize(loop("sensorless"), x=op.x, **kw)
        band = math.pi / EPS
        lam, V = np.linalg.eig(lin.A)
        keep = (np.abs(lam.imag) < band) & (np.abs(lam) > 1e-6) & (lam.imag >= 0)
        idx = np.nonzero(keep)[0][np.argsort(-lam.real[keep])][:3]
        share = np.abs(V[:, idx[0]] * np.linalg.inv(V)[idx[0], :])
        share = share / share.sum()
        top = np.argsort(-share)[:4]
        margins = cut_margins(loop("sensorless", cut=True), op, t_lin, pade, band, harmonics)
    return {
        "poles": lam[idx],
        "who": np.array([f"{lin.state_labels[k]} ({100 * share[k]:.0f} %)" for k in top]),
        **{k: np.array(v) for k, v in margins.items()},
    }


def averaged_cases() -> tuple[list[dict], list[Case]]:
    """The averaged model of the time-scaled design at 1.5 V with the final and with the start gains."""
    todo = [{"A0": 1.5, "frozen": None}, {"A0": 1.5, "frozen": 1.0}]
    out = [
        Case({"study": "experiment", "averaged": 1, **a}, averaged_run, a, label=f"averaged, L {a['frozen']}")
        for a in todo
    ]
    return todo, out


def averaged_rows(todo: list[dict], runs: list[dict]) -> list[dict]:
    rows = []
    for a, r in zip(todo, runs):
        poles = np.asarray(r["poles"])
        rows.append(
            {
                "A0 [V]": a["A0"],
                "flux gain": "L1, final" if a["frozen"] is None else f"{a['frozen']:g} L0",
                "slowest poles [1/s]": ", ".join(
                    f"{z.real:.4g}" + (f" +- {z.imag:.4g}j" if z.imag > 1e-9 else "") for z in poles
                ),
                "rightmost shared by": ", ".join(str(w) for w in np.asarray(r["who"])),
                "gain margin down": float(r["gain margin down"]),
                "gain margin up": float(r["gain margin up"]),
                "phase margin [deg]": float(r["phase margin [deg]"]),
                "delay margin [ms]": float(r["delay margin [ms]"]),
            }
        )
    return rows


def cases(s: dict) -> tuple[list[dict], list]:
    """Every loop run of the section: each variant noise-free once and over the seeds with the rig's sensor."""
    todo, out = [], []
    dt = EPS / s["steps_per_period"]
    for label, v in VARIANTS.items():
        for noisy, seeds in ((False, [0]), (True, range(s["sl_seeds"]))):
            for seed in seeds:
                spec = {**v, "seed": seed, "noisy": noisy}
                key = {"study": "experiment", "sensorless": 1, **spec}
                todo.append({"label": label, **spec})
                name = f"{label}, {'seed ' + str(seed) if noisy else 'noise-free'}"
                out.append(loop_case(key, Builder.of(build, **spec), s["sl_t_final"], dt, RECORD, 4, s["engine"], name))
    return todo, out


def floquet_cases(s: dict) -> tuple[list[dict], list[Case]]:
    """The transplanted design at 1.5 V and the time-scaled one on the grid FLOQUET_A0 x FLOQUET_GAINS."""
    dt = EPS / s["steps_per_period"]
    grid = [(1.5, False, g) for g in (None, 1.0)] + [(a, True, g) for a in FLOQUET_A0 for g in FLOQUET_GAINS]
    todo, out = [], []
    for A0, scaled, frozen in grid:
        args = {"A0": A0, "scaled": scaled, "frozen": frozen, "dt": dt}
        todo.append(args)
        name = f"Floquet, {'time-scaled' if scaled else 'transplanted'}, A0 = {A0:g} V, L {frozen}"
        out.append(Case({"study": "experiment", "floquet": 2, **args}, floquet_run, args, label=name))
    return todo, out


def metrics(d: dict, lost_below: float) -> dict:
    t_loss, how = loss(d, lost_below)
    out = {"held": t_loss is None, "t_loss": t_loss, "how": how}
    if t_loss is None:
        m = d["t"] >= d["t"][-1] / 2
        out["track"] = 1e3 * rms((d["q"] - d["q_ref"])[m])
        out["q_err"] = 1e3 * rms((d["q_hat"] - d["q"])[m])
        out["R_end"] = float(d["R_hat"][-1])
        out["uC"] = rms(d["u_C"][m])
    return out


def row(label: str, runs: list[dict], noisy: bool) -> dict:
    lost = [r for r in runs if not r["held"]]
    times = sorted(r["t_loss"] for r in lost)
    when = f"{times[0]:.3g}" + (f"-{times[-1]:.3g}" if len(times) > 1 else "") if lost else ""
    out = {"design": label, "current sensor": "rig's" if noisy else "ideal"}
    out["held"] = f"{len(runs) - len(lost)}/{len(runs)}" + (f" (lost at {when} s)" if lost else "")
    rate = held_interval(len(runs) - len(lost), len(runs))
    out["held rate, 95 % (exact)"] = f"{rate.low:.2f}-{rate.high:.2f}"
    out["first loss: how"] = lost[0]["how"].split(" of block")[0].split(";")[0][:60] if lost else "-"
    cols = {
        "q - q_ref RMS, 2nd half [mm]": "track",
        "q_hat - q RMS [mm]": "q_err",
        "R_hat end [Ohm]": "R_end",
        "u_C RMS [V]": "uC",
    }
    cis = {}
    for col, key in cols.items():
        e = defined_mean_ci([r.get(key, math.nan) for r in runs])
        out[col], cis[col] = e.value, e.as_dict()
    out["ci"] = cis
    return out


def floquet_row(args: dict, r: dict) -> dict:
    """A table row of a Floquet case: the largest multiplier but the conserved ones, or where the settle diverged."""
    T1 = rig_sensorless_tuning(P, A0=args["A0"], eps=EPS, scaled=args["scaled"])
    frozen = args["frozen"]
    L = T1.L1 if frozen is None else frozen * T1.L0
    out = {
        "design": "time-scaled" if args["scaled"] else "transplanted",
        "A0 [V]": args["A0"],
        "flux gain L [1/s]": f"{L:.3g} (" + ("L1, final" if frozen is None else f"{frozen:g} L0") + ")",
        "largest |mu|": math.nan,
        "its exponent [1/s]": "-",
        "dominant coordinate": "-",
        "orbit closure": math.nan,
        "verdict": "",
    }
    if "failed" in r:
        out["verdict"] = f"diverged in the state-feedback settle at {float(r['t_fail']):.3g} s ({r['failed']})"
        return out
    mu = np.asarray(r["multipliers"])
    moving = np.abs(np.abs(mu) - 1.0) >= NEUTRAL_HERE
    j = int(np.argmax(np.where(moving, np.abs(mu), -1.0)))
    ex = complex(np.asarray(r["exponents"])[j])
    out["largest |mu|"] = float(np.abs(mu[j]))
    out["its exponent [1/s]"] = f"{ex.real:.4g}" + (f" +- {abs(ex.imag):.4g}j" if abs(ex.imag) > 1e-9 else "")
    out["dominant coordinate"] = str(np.asarray(r["dominant"])[j])
    out["orbit closure"] = float(r["closure"])
    out["verdict"] = "stable" if abs(mu[j]) < 1.0 else "**unstable**"
    return out


def sensorless_section(ctx: StudyContext, s: dict) -> None:
    """Section 3 of the report and ``ctx.headline["sensorless"]``."""
    todo, lc = cases(s)
    runs = run_loops(ctx, lc)
    groups: dict[tuple[str, bool], list] = {}
    for spec, d in zip(todo, runs):
        groups.setdefault((spec["label"], spec["noisy"]), []).append((d, metrics(d, s["lost_below"])))
    rows = [row(label, [m for _, m in g], noisy) for (label, noisy), g in groups.items()]
    ctx.headline["sensorless"] = rows
    T1 = rig_sensorless_tuning(P, A0=1.5, eps=EPS, scaled=True)
    g = integral_gains(P, rig_poles(EPS))
    ctx.write(
        "## 3. The flux scheme on the rig's column at 33 Hz\n\n"
        f"Rules (docs/sensorless.md, `rig_sensorless_tuning`): i* = {1e3 * T1.i_star:.4g} mA, R_hat(0) = "
        f"{T1.R0:.4g} Ohm (21 % low), db = g eps^2 / (2 pi^2) = {T1.db(P.g):.3g}, d = eps; time-scaled: gamma <S^2> "
        f"= {T1.rate:.4g} 1/s, gamma_p = {T1.gamma_p:.3g}, p_f pole {T1.a_pf:.4g} 1/s, controller poles "
        + ", ".join(f"{p:.4g}" for p in rig_poles(EPS))
        + " (gains "
        + ", ".join(f"{k} = {v:.5g}" for k, v in g.items())
        + "); transplanted: the eps = 0.01 rates (100, 30, 1000, poles -60, -60, -60, -40). The ripple rule's "
        f"A0 = {A0_RIPPLE:.3g} V. Reference 0 / -1 mm, period 4 s from 1 s, {s['sl_t_final']:g} s runs; the rig's "
        f"current sensor over seeds 0 .. {s['sl_seeds'] - 1}, and once ideal. Means over the runs that held; "
        + "intervals 95 % Student-t; the held rate's exact (Clopper-Pearson) interval.\n\n"
        + table(interval_cells(rows))
    )
    if s["floquet"]:
        ftodo, fc = floquet_cases(s)
        frows = [floquet_row(args, r) for args, r in zip(ftodo, ctx.map(fc))]
        ctx.headline["floquet"] = frows
        ctx.write(
            "**Floquet multipliers of the orbits** (noise-free, reference 0; the monodromy of the discretized "
            f"loop over one period after {FLOQUET_SETTLE:g} s of state feedback, the controller on the estimates "
            f"from then on; multipliers within {NEUTRAL_HERE:g} of the unit circle are conserved combinations and "
            "left out; the largest of the rest):\n\n" + table(frows)
        )
    if s["averaged"]:
        atodo, ac = averaged_cases()
        arows = averaged_rows(atodo, ctx.map(ac))
        ctx.headline["averaged"] = arows
        ctx.write(
            "**The averaged model** (the bridge, two harmonics, Pade order 5, about the orbit at t = 20 s, "
            "reference 0) of the time-scaled design at 1.5 V: its slowest poles below half the probing "
            "frequency, the states with the largest participation in the rightmost (shares of its participation "
            "factors), and the margins with the loop cut at the controller's output (meaningful only where the "
            "closed loop is stable):\n\n" + table(arows)
        )
    figure(ctx, groups)


def figure(ctx: StudyContext, groups: dict) -> None:
    plt = matplotlib_pyplot()
    fig, ax = plt.subplots(figsize=(10, 4))
    for (label, noisy), g in groups.items():
        if noisy:
            d = g[0][0]
            ax.plot(d["t"], 1e3 * d["q"], lw=0.7, label=label)
    ax.plot(d["t"], 1e3 * d["q_ref"], "k:", lw=0.8, label="q_ref")
    ax.set_ylim(-4.0, 8.5)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("q [mm]")
    ax.legend(fontsize=6)
    ctx.figure(fig, "sensorless", "The flux scheme on the rig's plant at 33 Hz, the rig's current sensor, seed 0.")
