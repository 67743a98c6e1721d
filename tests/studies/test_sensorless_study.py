"""The ``sensorless`` study: its metrics on signals with known answers, and a short run of the whole study.

The short run (0.3 s, one seed, one resistance, the interpreted engine so CI compiles nothing) checks
that every section and table is written; the numbers of the full study are in its report.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from studies import run_study
from studies.sensorless import ABLATIONS, build, metrics, summarize

WINDOWS = [(2.0, 3.0)]


def _data(t, q, q_ref, q_hat=None, R_hat=None, u_C=None):
    n = t.size
    return {
        "t": t,
        "q": q,
        "q_ref": q_ref,
        "q_hat": q if q_hat is None else q_hat,
        "R_hat": np.full(n, 2.5) if R_hat is None else R_hat,
        "u_C": np.zeros(n) if u_C is None else u_C,
        "_stop_t": math.nan,
        "_stop_msg": "",
    }


def test_metrics_of_a_known_error():
    t = np.linspace(0.0, 4.0, 4001)
    ref = np.zeros_like(t)
    err = 1e-4 * np.sin(2 * np.pi * 5 * t)  # RMS 1e-4 / sqrt(2) m over whole periods
    u = 3.0 * np.cos(2 * np.pi * t)
    m = metrics(_data(t, ref + err, ref, q_hat=ref + 2 * err, u_C=u), WINDOWS, -5e-3, R=2.52)
    assert m["held"] and m["how"] == "kept"
    assert m["track_rms"] == pytest.approx(0.1 / math.sqrt(2), rel=1e-3)  # [mm]
    assert m["track_rms_hold"] == pytest.approx(0.1 / math.sqrt(2), rel=1e-2)
    assert m["track_max"] == pytest.approx(0.1, rel=1e-3)
    assert m["q_err_rms_hold"] == pytest.approx(0.1 / math.sqrt(2), rel=1e-2)  # q_hat - q = err
    assert m["uC_rms"] == pytest.approx(3.0 / math.sqrt(2), rel=1e-3)
    assert m["uC_peak"] == pytest.approx(3.0)
    assert m["R_err"] == pytest.approx(0.02)


def test_a_lost_ball_is_reported_lost_with_when():
    t = np.linspace(0.0, 1.0, 1001)
    q = -10e-3 * t  # falls through -5 mm at t = 0.5 s
    m = metrics(_data(t, q, np.zeros_like(t)), WINDOWS, -5e-3, R=2.52)
    assert not m["held"] and m["t_loss"] == pytest.approx(0.501, abs=1e-3)
    assert math.isnan(m["q_err_rms_hold"])
    row = summarize("x", [m, metrics(_data(t, 0 * t, 0 * t), WINDOWS, -5e-3, R=2.52)])
    assert row["held"].startswith("1/2 (lost at 0.501 s")


def test_every_ablation_builds():
    for change in ABLATIONS.values():
        build({"design": "scheme", "R": 2.52, "seed": 0, "noise": 0.003, "noise_period": 1e-4, **change})


@pytest.fixture(scope="module")
def short_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("sensorless")
    settings = {
        "t_final": 0.3,
        "seeds": 1,
        "resistances": [2.52],
        "engine": "interpreted",
        "record_every": 10,
        "paper_steps_per_period": 40,
        "linear_analysis": False,
    }
    run_study("sensorless", out, settings)
    return out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_short_study_writes_every_section(short_study):
    out, summary = short_study
    report = (out / "report.md").read_text()
    for section in ("## 1.", "## 2.", "## 4."):
        assert section in report
    for name in ("compare", "estimate", "initial_flux"):
        assert (out / f"{name}.png").exists()
    head = summary["headline"]
    assert [r["case"] for r in head["ablations"]] == list(ABLATIONS)
    assert round(head["gains"]["ki"]) == 45349
    # the scheme holds the ball over the short run; the paper's design does not reach 0.3 s
    main = {r["case"]: r for r in head["main"]}
    assert main["scheme (sensorless)"]["held"] == "1/1"
    assert main["paper's design (CE IDA-PBC on the adaptive observer)"]["held"].startswith("0/1")


def test_margin_verdict_reads_the_bracketing_runs():
    from studies.sensorless_linear import margin_verdict

    def rows(voltage, below, above):
        return [{"observer fed": voltage, "simulation": s} for s in (below, above, "lost at 0.1 s")]

    ok = margin_verdict(rows("applied", "held (8 s)", "lost at 1 s"))
    assert "confirms" in ok and "applied" in ok
    assert "does not bracket" in margin_verdict(rows("commanded", "held (8 s)", "held (8 s)"))
    assert "does not bracket" in margin_verdict(rows("commanded", "lost at 2 s", "lost at 1 s"))
