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

import numpy as np

from blocks import Constant
from blocks.maglev import EXPERIMENT_PARAMS
from systems import SimulationError
from systems.floquet import floquet
from systems.maglev.loops import pulse_reference
from systems.maglev.rig import RIG_SENSORS, rig_poles, rig_sensorless_tuning, ripple_amplitude
from systems.maglev.sensorless_loop import integral_gains, sensorless_loop

from .common import StudyContext, loop_case, matplotlib_pyplot, run_loops, table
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
#: Section 3's designs: label -> (rig_sensorless_tuning's A0 and scaled, the loop's mode and warm-up).
VARIANTS = {
    "transplanted, A0 = 1.5 V": {"A0": 1.5, "scaled": False},
    "time-scaled, A0 = 1.5 V": {"A0": 1.5, "scaled": True},
    "time-scaled, A0 = 1.5 V, 3 s warm-up": {"A0": 1.5, "scaled": True, "warmup": 3.0},
    f"time-scaled, A0 = {A0_RIPPLE:.3g} V (ripple rule)": {"A0": A0_RIPPLE, "scaled": True},
    f"time-scaled, A0 = {A0_RIPPLE:.3g} V, 3 s warm-up": {"A0": A0_RIPPLE, "scaled": True, "warmup": 3.0},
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
    frozen: bool = False,
):
    """The flux-scheme loop of a variant on the rig's plant (a worker's builder).

    ``frozen``: the gains held at their ``t = 0`` values (``L0``, ``rho0``) throughout.
    """
    tuning = rig_sensorless_tuning(P, A0=A0, eps=EPS, scaled=scaled)
    if frozen:
        tuning = tuning.with_(schedule=False, L1=tuning.L0)
    sensor = S if noisy else S.quiet()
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


def floquet_run(A0: float, scaled: bool, frozen: bool, dt: float) -> dict:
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


def floquet_cases(s: dict) -> tuple[list[tuple[str, bool]], list[Case]]:
    dt = EPS / s["steps_per_period"]
    todo, out = [], []
    for label in FLOQUET_VARIANTS:
        v = VARIANTS[label]
        for frozen in (False, True):
            args = {"A0": v["A0"], "scaled": v["scaled"], "frozen": frozen, "dt": dt}
            todo.append((label, frozen))
            out.append(
                Case({"study": "experiment", "floquet": 1, **args}, floquet_run, args, label=f"Floquet, {label}")
            )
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
    when = ", ".join(f"{r['t_loss']:.3g}" for r in lost[:4]) + (" ..." if len(lost) > 4 else "")
    out = {"design": label, "current sensor": "rig's" if noisy else "ideal"}
    out["held"] = f"{len(runs) - len(lost)}/{len(runs)}" + (f" (lost at {when} s)" if lost else "")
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


def floquet_row(label: str, frozen: bool, r: dict) -> dict:
    gains = "t = 0 gains (L0, rho0) frozen" if frozen else "final gains (L1, rho1)"
    if "failed" in r:
        return {"design": label, "gains": gains, "largest |mu|": math.nan, "verdict": f"diverged: {r['failed']}"}
    mu = np.asarray(r["multipliers"])
    moving = np.abs(np.abs(mu) - 1.0) >= NEUTRAL_HERE
    j = int(np.argmax(np.where(moving, np.abs(mu), -1.0)))
    ex = np.asarray(r["exponents"])[j]
    return {
        "design": label,
        "gains": gains,
        "largest |mu|": float(np.abs(mu[j])),
        "its exponent [1/s]": f"{ex.real:.4g} {'+-' if abs(ex.imag) > 1e-9 else ''}"
        + (f"{abs(ex.imag):.4g}j" if abs(ex.imag) > 1e-9 else ""),
        "dominant coordinate": str(np.asarray(r["dominant"])[j]),
        "orbit closure": float(r["closure"]),
        "verdict": "stable" if abs(mu[j]) < 1.0 else "unstable",
    }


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
        + "intervals 95 % Student-t.\n\n"
        + table(interval_cells(rows))
    )
    if s["floquet"]:
        ftodo, fc = floquet_cases(s)
        frows = [floquet_row(label, frozen, r) for (label, frozen), r in zip(ftodo, ctx.map(fc))]
        ctx.headline["floquet"] = frows
        ctx.write(
            "**Floquet multipliers of the orbits** (noise-free, reference 0; the monodromy of the discretized "
            f"loop over one period after {FLOQUET_SETTLE:g} s of state feedback, the controller on the estimates "
            f"from then on; multipliers within {NEUTRAL_HERE:g} of the unit circle are conserved combinations and "
            "left out; the largest of the rest):\n\n" + table(frows)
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
