"""The studies known to the command line, by name."""

from __future__ import annotations

import importlib
from pathlib import Path

from .common import StudyContext, parse_settings

# name -> (module, one-line description); modules are imported on demand so
# that `python -m studies list` stays fast.
STUDIES: dict[str, tuple[str, str]] = {
    "operators": ("studies.operators", "Delay, WZOH, LowPass, HighPass on a slow signal plus probing (Lemma 1)"),
    "paper-observer": (
        "studies.paper_observer",
        "Figs. 2-3: the adaptive observer under state feedback, KKL vs Luenberger",
    ),
    "paper-sensorless": ("studies.paper_sensorless", "Fig. 4: certainty-equivalence IDA-PBC on the observer"),
    "linear": (
        "studies.linear",
        "the loops through the python-control bridge: poles, averaged q_hat/q against simulation, CE poles and margins",
    ),
    "eps-order": ("studies.eps_order", "claim 1 as an order: observer errors against eps, fixed and scaled gains"),
    "bench": ("studies.bench", "engine speed: interpreted, compiled, hand-fused numba, python-control, batches"),
    "baselines": ("studies.baselines", "the new observer against the sliding-window observer, EKF and UKF"),
    "sensorless": (
        "studies.sensorless",
        "a flux-based sensorless loop that holds the ball, against state feedback and the paper's design",
    ),
    "digital": ("studies.digital", "the sensorless loop at 20 kHz .. 400 Hz: ADC, ZOH, a sample of delay, margins"),
    "kalman-loop": ("studies.kalman_loop", "sensorless loops on the EKF's, UKF's estimates, probing or not"),
    "robustness": (
        "studies.robustness",
        "what a rig does to each estimator and the sensorless loop: where each breaks",
    ),
    "experiment": ("studies.experiment", "Figs. 6-8: the rig's loop in simulation; the flux scheme at the rig's 33 Hz"),
    "replay": ("studies.replay", "a recording of t, u, i (and q) through any observer, offline, with its artefacts"),
    "probing": ("studies.probing", "claim 5: position bias and jitter, sensorless tracking, against eps and A0"),
}


def study_module(name: str):
    """The module of study ``name``; ``SystemExit`` naming the close names for an unknown one."""
    if name not in STUDIES:
        from systems.errors import suggest

        raise SystemExit(f"unknown study {name!r}{suggest(name, STUDIES)}")
    return importlib.import_module(STUDIES[name][0])


def describe_study(name: str) -> str:
    """What study ``name`` does and every setting it takes, with its default, type and meaning."""
    settings = study_module(name).SETTINGS
    return (
        f"{name}: {STUDIES[name][1]}\n\n"
        "settings (--set KEY=VALUE, VALUE read as JSON; default, then type and rules):\n" + settings.help()
    )


def run_study(
    name: str,
    out: str | Path | None = None,
    settings: dict | list | None = None,
    *,
    jobs: int | None = None,
    dask: str | None = None,
    fresh: bool = False,
    chunk: int | None = None,
    progress: bool = True,
) -> Path:
    """Run study ``name`` into ``out`` (default ``results/NAME``) and return the folder.

    ``settings`` (a dict, or ``["key=value", ...]``) are checked against the study's declared
    ``SETTINGS`` before anything runs: :class:`~studies.settings.SettingError` names an unknown or
    invalid one. The study's cases run on ``jobs`` local processes (by default one per core; 0 or 1:
    in this process) or on the dask cluster ``dask`` (an address, or ``"local"``), ``chunk`` cases
    per task; ``fresh`` recomputes the runs kept in ``out/runs`` (:mod:`studies.sweep`).
    """
    from .sweep import Runner

    module = study_module(name)
    values = module.SETTINGS.resolve(parse_settings(settings or {}), study=name)
    with Runner(jobs=jobs, dask=dask) as runner:
        ctx = StudyContext(
            name,
            Path(out) if out else Path("results") / name,
            values,
            runner=runner,
            fresh=fresh,
            chunk=chunk,
            progress=progress,
        )
        module.run(ctx)
        ctx.finish()
    return ctx.out
