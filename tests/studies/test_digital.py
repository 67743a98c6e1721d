"""The `digital` study: its margins against the bridge's own, and a tiny run of the whole study."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest

from blocks.maglev import SIMULATION_PARAMS as P
from studies import digital as D
from systems.bridge import loop_transfer, margins
from systems.maglev.digital_loop import digital_loop
from systems.maglev.sensorless import SENSORLESS_TUNING as T

SETTINGS = dict(D.SETTINGS.resolve({}, study="digital"))


@pytest.mark.parametrize("voltage", ["measured", "command"])
def test_grid_margins_of_the_short_buffer_model_are_the_bridges_margins_of_the_real_one(voltage):
    """With the probing off the Lemma-1 buffer drives nothing: the study's N = 1 model and grid reading
    give the margins ``systems.bridge.margins`` computes on the real 1 kHz loop (N = 10), to 1e-4."""
    real = digital_loop(1e-3, adc=False, probing=False, tuning=T.with_(R0=P.R), voltage=voltage)
    ref = margins(real, at="ctrl.u_C", t=SETTINGS["t_lin"], x="initial", band=3000.0)
    mine = D.sampled_margins("simulation", voltage, 1000.0, SETTINGS)
    for name in ("gain_down", "gain_up", "phase", "crossover"):
        assert getattr(ref, name) == pytest.approx(mine[name], rel=1e-4), name
    assert ref.delay == pytest.approx(mine["delay_crossovers"], rel=1e-4)
    assert ref.delay <= mine["delay_at_phase"] * (1 + 1e-6)  # the least over every crossover
    # the whole-sample delay margin, against python-control's own closed loop of L z^-n
    n = mine["delay_samples"]
    L = loop_transfer(real, at="ctrl.u_C", t=SETTINGS["t_lin"], x="initial")
    for k, stable in ((n, True), (n + 1, False)):
        lag = control.tf([1.0], [1.0] + [0.0] * k, 1e-3)
        poles = control.feedback(L * lag, 1).poles()
        live = poles[np.abs(poles - 1.0) > 1e-6]  # the neutral flux-error mode sits at z = 1
        assert (np.max(np.abs(live)) < 1.0) == stable, k
    assert mine["closed_loop_stable"] and ref.closed_loop_stable


def test_continuous_limit_of_the_margins_is_the_averaged_continuous_loops():
    """At 20 kHz the commanded-voltage margins approach the continuous loop's (docs/sensorless.md, with the
    probing averaged: upward gain 1.23, phase 13.9 deg, delay 2.99 ms) within the probing's effect."""
    m = D.sampled_margins("simulation", "command", 20000.0, SETTINGS)
    assert m["gain_up"] == pytest.approx(1.23, abs=0.03)
    assert m["phase"] == pytest.approx(13.9, abs=1.0)
    assert m["delay_at_phase"] == pytest.approx(2.99e-3, rel=0.1)


@pytest.mark.slow
def test_tiny_study_writes_its_report_and_holds_at_1_khz(tmp_path):
    from studies.registry import run_study

    out = run_study(
        "digital",
        tmp_path / "digital",
        {
            "rates": [1000.0],
            "seeds": 2,
            "t_final": 2.0,
            "columns": ["simulation"],
            "cost_samples": 1000,
        },
        jobs=1,
        progress=False,
    )
    summary = json.loads((out / "summary.json").read_text())
    head = summary["headline"]
    assert head["lowest_rate_held"]["simulation, command"] == 1000.0
    # the commanded-voltage loop cannot reach gain >= 2 (its upward margin is 1.12 at 1 kHz)
    assert math.isnan(float(head["lowest_rate_with_margins"]["simulation, command"]))  # NaN, written "nan"
    assert head["lowest_rate_with_margins"]["simulation, measured"] == 1000.0
    assert 0 < head["cost_ns_per_sample"]["1000.0"] < 1e5
    text = (out / "report.md").read_text()
    assert "Bracketing" in text and (out / "rates.png").exists()
