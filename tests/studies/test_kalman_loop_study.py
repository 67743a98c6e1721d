"""The ``kalman-loop`` study: its metrics and intervals on known signals, its cases, and a very short run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from blocks.maglev import SIMULATION_PARAMS
from studies import run_study
from studies.kalman_loop import (
    DESIGNS,
    SETTINGS,
    build,
    cases,
    held_interval,
    metrics,
    study_settings,
    summarize,
    update_cost,
)
from studies.settings import SettingError
from systems.maglev.kalman_loop import kalman_estimator

WINDOWS = [(2.0, 3.0)]


def _data(t, q, q_ref, q_hat=None, R_hat=None, R=None, u_C=None):
    n = t.size
    return {
        "t": t,
        "q": q,
        "q_ref": q_ref,
        "q_hat": q if q_hat is None else q_hat,
        "R_hat": np.full(n, 2.5) if R_hat is None else R_hat,
        "R": np.full(n, 2.52) if R is None else R,
        "u_C": np.zeros(n) if u_C is None else u_C,
        "_stop_t": math.nan,
        "_stop_msg": "",
    }


def test_metrics_of_a_known_error():
    t = np.linspace(0.0, 4.0, 4001)
    ref = np.zeros_like(t)
    err = 1e-4 * np.sin(2 * np.pi * 5 * t)  # RMS 1e-4 / sqrt(2) m over whole periods
    R = 2.0 + 0.1 * t  # a heating coil: R_hat is compared with R at the end
    m = metrics(_data(t, ref + err, ref, q_hat=ref + 3 * err, R=R, u_C=3.0 * np.cos(2 * np.pi * t)), WINDOWS, -5e-3)
    assert m["held"] and m["how"] == "kept" and math.isnan(m["t_loss"])
    assert m["track_rms"] == pytest.approx(0.1 / math.sqrt(2), rel=1e-3)  # [mm]
    assert m["track_rms_hold"] == pytest.approx(0.1 / math.sqrt(2), rel=1e-2)
    assert m["q_err_rms_hold"] == pytest.approx(0.2 / math.sqrt(2), rel=1e-2)  # q_hat - q = 2 err
    assert m["uC_rms"] == pytest.approx(3.0 / math.sqrt(2), rel=1e-3)
    assert m["uC_peak"] == pytest.approx(3.0)
    assert m["R_end"] == pytest.approx(2.5)
    assert m["R_err"] == pytest.approx(2.5 - (2.0 + 0.1 * 3.75), abs=1e-3)  # the mean of R over the last 0.5 s


def test_a_lost_run_is_counted_lost_and_left_out_of_the_means():
    t = np.linspace(0.0, 4.0, 4001)
    lost = metrics(_data(t, -10e-3 * t, 0 * t), WINDOWS, -5e-3)  # below -5 mm at 0.5 s
    assert not lost["held"] and lost["t_loss"] == pytest.approx(0.501, abs=1e-3)
    assert math.isnan(lost["track_rms_hold"])
    kept = [metrics(_data(t, a * np.sin(t), 0 * t), WINDOWS, -5e-3) for a in (1e-4, 2e-4)]
    row = summarize([lost, *kept])
    assert (row["held"].value, row["held"].n) == (pytest.approx(2 / 3), 3) and row["lost_at"] == [lost["t_loss"]]
    assert row["track_rms_hold"].n == 2
    assert row["track_rms_hold"].value == pytest.approx(np.mean([k["track_rms_hold"] for k in kept]))


def test_held_rates_get_exact_binomial_intervals():
    # Clopper-Pearson at 95 %: k = n gives [0.025^(1/n), 1], k = 0 gives [0, 1 - 0.025^(1/n)]
    for n in (1, 3, 5):
        e = held_interval(n, n)
        assert (e.value, e.high) == (1.0, 1.0) and e.low == pytest.approx(0.025 ** (1 / n))
        e = held_interval(0, n)
        assert (e.value, e.low) == (0.0, 0.0) and e.high == pytest.approx(1 - 0.025 ** (1 / n))
    e = held_interval(1, 2)  # symmetric: [0.0126, 0.987]
    assert e.low == pytest.approx(0.012579, rel=1e-4) and e.high == pytest.approx(1 - 0.012579, rel=1e-4)


def _settings(**values):
    class Ctx:
        settings = SETTINGS.resolve(values)

    return study_settings(Ctx())


def test_cases_cover_every_design_and_scenario_and_each_builds():
    s = _settings(seeds=2)
    todo = cases(s)
    assert {c["design"] for c in todo} == set(DESIGNS)
    per = {}
    for c in todo:
        per.setdefault(c["design"], []).append(c)
    # nominal at 3 resistances + 8 scenarios (two delays) at the middle one, 2 seeds; the UKF: nominal, middle R
    assert len(per["EKF, no probing"]) == (3 + 8) * 2 and len(per["UKF, probing"]) == 2
    assert all(c["spec"]["R"] == 2.52 for c in per["UKF, no probing"] + per["EKF fast, no probing"])
    # the fast EKF: nominal, the two delays and the two starts from the support
    assert len(per["EKF fast, no probing"]) == 5 * 2
    assert {c["spec"]["kf_period"] for c in per["EKF fast, no probing"]} == {5e-4}
    paper = next(c["spec"] for c in todo if c["spec"]["design"] == "paper")
    assert paper["noise_period"] == pytest.approx(1e-4)  # 9 steps of the paper's dt = eps / 300
    seen = set()
    for c in todo:  # every kind of loop builds (each scenario, each design)
        if (c["scenario"], c["design"]) not in seen:
            seen.add((c["scenario"], c["design"]))
            build(c["spec"])
    heated = build(next(c["spec"] for c in todo if "heating" in c["spec"]))
    assert [p.name for p in heated.blocks["ball"].inputs] == ["u", "R"]


@pytest.mark.parametrize(
    "values, match",
    [
        ({"kf_period": 1.5e-4}, r"setting 'kf_period': 0.00015 s is 1.5 steps of dt = 0.0001 s"),
        ({"support": -6e-3}, r"setting 'support' = -0.006 m: must lie between lost_below = -0.005 m"),
        ({"scenarios": ["nominal", "delays"]}, r"setting 'scenarios' .*'delays' is not .*did you mean 'delay'"),
        ({"delays": [1.5e-4]}, r"setting 'delays': 0.00015 s is 1.5 steps"),
        ({"heating": [0.3]}, r"setting 'heating' = \[0.3\]: must be 2 values"),
    ],
)
def test_bad_settings_are_named(values, match):
    with pytest.raises(SettingError, match=match):
        SETTINGS.resolve(values, study="kalman-loop")


def test_update_cost_times_the_filters_own_update():
    kf = kalman_estimator(SIMULATION_PARAMS).blocks["kf"]
    u = np.full(20, SIMULATION_PARAMS.R * SIMULATION_PARAMS.current_eq(0.0))
    per = update_cost(kf, u, np.full(20, SIMULATION_PARAMS.current_eq(0.0)), repeats=1)
    assert 0.0 < per < 1.0  # seconds per update: a number, not a timing test


@pytest.mark.slow
def test_a_very_short_study_writes_every_section(tmp_path):
    settings = {
        "t_final": 0.3,
        "seeds": 1,
        "resistances": [2.52],
        "scenarios": ["nominal", "support"],
        "engine": "interpreted",
        "paper_steps_per_period": 40,
        "cost_repeats": 1,
    }
    run_study("kalman-loop", tmp_path, settings)
    report = (tmp_path / "report.md").read_text()
    for section in ("## 1. Held", "## 2. hold tracking", "## Verdict", "## 8. Observability", "## 9. Cost"):
        assert section in report
    summary = json.loads((tmp_path / "summary.json").read_text())
    held = summary["headline"]["held"]
    assert held["nominal, R = 2.52 | EKF, no probing"] == "1/1"
    assert held["nominal, R = 2.52 | paper's design"] == "0/1"  # lost at 0.1 s, as in the sensorless study
    assert {row["estimator"].split()[0] for row in summary["headline"]["cost"]} == {"EKF", "UKF", "flux-based"}
    assert (tmp_path / "positions.png").exists()
