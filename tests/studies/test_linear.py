"""The ``linear`` study on short settings: two tones, two-second runs, interpreted, Pade order 5 only for
the certainty-equivalence poles, a two-point map of (Kp, alpha), one step of gamma and gamma_p, no n sweep."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from blocks.maglev import SIMULATION_PARAMS as P
from studies.common import StudyContext
from studies.linear import (
    damping,
    error_db_deg,
    hand_polynomial,
    held,
    lock_in,
    outcome,
    participation,
    reference_loop,
    verdict,
)
from systems.maglev.observer import SIMULATION_TUNING as T

SHORT = {
    "freqs_hz": [1.0, 4.0],
    "t_sim": 2.0,
    "t_skip": 0.5,
    "engine": "interpreted",
    "pade_orders": [5],
    "map_Kp": [20.07, 200.7],
    "map_alpha": [33.4],
    "sweep_n": [],
    "sweep_factors": [0.1],
    "n_sim_points": 3,
    "t_sim_ce": 0.5,
}


def _row(h, f):
    return next(r for r in h["q_hat_over_q"] if r["f [Hz]"] == f)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    import studies.linear as linear

    out = tmp_path_factory.mktemp("linear")
    ctx = StudyContext("linear", out, linear.SETTINGS.resolve(SHORT, study="linear"))
    linear.run(ctx)
    ctx.finish()
    return out, json.loads((out / "summary.json").read_text())["headline"]


@pytest.mark.slow
def test_state_feedback_poles_and_damping(study):
    _, h = study
    # the plant block of the linearization against the hand polynomial: rounding only
    assert h["char_poly_rel_error"] < 1e-9
    poles = [complex(*p) for p in h["state_feedback_poles"]]
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(np.roots(hand_polynomial())), rtol=1e-12)
    # the lightly damped mode of docs/paper.md: zeta = 1.009 / 97.9
    assert min(h["state_feedback_damping"]) == pytest.approx(1.00933 / math.hypot(1.00933, 97.8859), rel=1e-4)


@pytest.mark.slow
def test_averaged_loop_has_the_estimators_rates(study):
    _, h = study
    slow = [complex(re, im) for re, im, _ in h["averaged_sf_slow_poles"]]
    # mean-channel poles that the averaging gives exactly: gamma <S^2> (Prop. 1) and gamma_p / m (Prop. 4)
    for rate in (T.gamma * T.mean_S2, T.gamma_p / P.m):
        assert min(abs(p + rate) for p in slow) < 1e-6 * rate
    eq = h["averaged_equilibrium"]
    # the R estimator's mean is R at the orbit (its regression is exact there)
    assert abs(eq["R_hat - R [Ohm]"]) < 1e-6 * P.R
    # the simulated mean error over whole tone periods shows the same bias (docs/paper.md: -0.02 mm):
    # measured 1.1 % apart over this 1.5 s window at 4 Hz (transient of the 1 /s mode), 1e-4 over 4 s
    row = _row(h, 4.0)
    assert row["mean q_hat - q sim [m]"] == pytest.approx(eq["q_hat - q [m]"], rel=0.05)


@pytest.mark.slow
def test_frequency_response_against_simulation(study):
    out, h = study
    row = _row(h, 4.0)
    # two-second run, lock-in over 1.5 s: the 15.6 Hz mode rings (decay 1 /s) and leaks through the Hann
    # window; measured 0.01 % on |q / q_ref| and 0.04 % on q_hat / q at 4 Hz
    assert row["|q/q_ref| sim"] == pytest.approx(row["|q/q_ref| avg"], rel=0.02)
    assert row["rel. error q_hat/q"] < 0.01
    assert (out / "q_hat_over_q.png").exists()
    assert "Certainty equivalence" in (out / "report.md").read_text()


@pytest.mark.slow
def test_averaged_model_holds_at_low_frequencies(study):
    _, h = study
    # at 1 Hz only 1.5 periods of the tone are in the window and the 1 /s mode's transient leaks: measured
    # -0.08 dB / 0.07 deg on q / q_ref and -0.19 dB / -7.2 deg on q_hat / q (over 4 s: a few 1e-4)
    one = _row(h, 1.0)
    assert abs(one["q/q_ref error [dB]"]) < 1.0 and abs(one["q/q_ref error [deg]"]) < 10.0
    assert abs(one["q_hat/q error [dB]"]) < 1.0 and abs(one["q_hat/q error [deg]"]) < 10.0
    assert one["averaged model"] == "holds"
    # at 4 Hz within 0.01 dB / 0.02 deg, so every tested tone holds
    assert h["averaged_holds_up_to_hz"] == 4.0 and h["averaged_fails_at_hz"] == []
    lock = h["lock_in"]
    assert lock["window [s]"] == 1.5 and lock["amplitude [m]"] == 1e-4 and lock["pade_order_freq"] == 12


@pytest.mark.slow
def test_verdict_column_follows_the_thresholds(study):
    _, h = study
    for r in h["q_hat_over_q"]:
        errs = [(r[f"{n} error [dB]"], r[f"{n} error [deg]"]) for n in ("q/q_ref", "q_hat/q")]
        ok = all(abs(db) <= 1.0 and abs(deg) <= 10.0 for db, deg in errs)
        assert r["averaged model"] == ("holds" if ok else "fails")
        # the error columns are those of the complex ratio sim / avg
        assert abs(r["rel. error q_hat/q"]) == pytest.approx(
            abs(10 ** (r["q_hat/q error [dB]"] / 20) * np.exp(1j * math.radians(r["q_hat/q error [deg]"])) - 1),
            rel=1e-9,
        )


@pytest.mark.slow
def test_stability_map_and_published_point(study):
    out, h = study
    m = h["stability_map"]
    grid = np.array(m["max_re"], dtype=float)
    assert grid.shape == (1, 2) and np.all(np.isfinite(grid))
    # the published point of the map is item 4's rightmost pole in the Pade band (+101.2 /s)
    ce = h["certainty_equivalence"][0]
    assert m["published_max_re"] == pytest.approx(float(ce["unstable in band [1/s]"].split(",")[0]), rel=1e-3)
    assert m["published_max_re"] == pytest.approx(grid[0, 1], rel=1e-9)
    assert m["published_max_re"] > 50.0
    # measured: Kp = 20.07 gives 76.7 /s, a tenth of gamma 33.1 /s, a tenth of gamma_p 46.0 /s: none stable
    assert m["least_unstable"]["Kp"] == 20.07 and 0 < m["least_unstable"]["max_re"] < m["published_max_re"]
    sweeps = {r["parameter"]: r for r in h["stability_sweeps"]}
    assert set(sweeps) == {"gamma", "gamma_p"}
    assert sweeps["gamma"]["value"] == pytest.approx(0.1 * T.gamma) and sweeps["gamma_p"]["value"] == pytest.approx(3.0)
    assert all(r["max Re [1/s]"] > 0 and r["stable"] == "no" for r in h["stability_sweeps"])
    assert h["stable_points"] == 0
    assert (out / "ce_stability_map.png").exists()


@pytest.mark.slow
def test_prediction_against_simulation(study):
    out, h = study
    rows = h["prediction_vs_simulation"]
    # the published point first, then the map's points without repeating it
    assert (rows[0]["Kp"], rows[0]["alpha"]) == (200.7, 33.4) and len(rows) == 2
    # predicted unstable and lost: the ball reaches the magnet at 0.108 s (docs/linearization.md: 0.11 s)
    assert rows[0]["predicted"] == "unstable" and rows[0]["simulated"] == "reached the magnet"
    assert 0.05 < rows[0]["t end [s]"] < 0.2
    for r in rows:
        assert r["agree"] == ("yes" if (r["predicted"] == "stable") == (r["simulated"] == "held") else "no")
    assert h["prediction_agreement"] == [2, 2]
    report = (out / "report.md").read_text()
    assert "What this says about the paper's sensorless result" in report
    assert "does not support the paper's claim" in report


@pytest.mark.slow
def test_certainty_equivalence_is_unstable_when_averaged(study):
    _, h = study
    ce = h["certainty_equivalence"][0]
    assert ce["unstable poles in band"] >= 1
    assert ce["max Re (all slow)"] > 0
    sf, sl = h["margins"]
    assert sf["loop"] == "state-feedback" and sf["open-loop unstable slow poles"] >= 1
    # not a first-harmonic artifact: with two and three harmonics the fast unstable pair stays
    # (about +100 and +70 1/s) within 10 % of the first-harmonic one
    rows = h["certainty_equivalence_harmonics"]
    assert [r["harmonics"] for r in rows] == [1, 2, 3]
    first = [float(v) for v in rows[0]["largest two [1/s]"].split(", ")]
    for r in rows:
        assert r["unstable poles in band"] >= 2
        fast = [float(v) for v in r["largest two [1/s]"].split(", ")]
        assert np.allclose(fast, first, rtol=0.1)


def test_helpers():
    assert damping(-1 + 1j) == pytest.approx(1 / math.sqrt(2), rel=1e-12)
    t = np.arange(0, 2, 1e-3)
    assert lock_in(t, 0.3 * np.cos(2 * math.pi * 5 * t + 0.4), 5.0) == pytest.approx(0.3 * np.exp(0.4j), abs=1e-6)
    A = np.diag([-1.0, -2.0])
    assert [n for _, n in participation(A, ["a", "b"])] == ["a", "b"]
    with pytest.raises(ValueError, match="mode must be"):
        reference_loop("open")
    db, deg = error_db_deg(1.1 * np.exp(0.1j), 1.0)
    assert db == pytest.approx(20 * math.log10(1.1)) and deg == pytest.approx(math.degrees(0.1))
    assert verdict((0.99, -9.9), (-1.0, 10.0)) == "holds"
    assert verdict((0.5, 2.0), (1.01, 0.0)) == "fails" and verdict((0.0, -10.5)) == "fails"
    assert verdict((2.0, 0.0), tol_db=3.0) == "holds"
    q = np.array([0.0, -1e-3, 2e-3])
    assert held({"q": q, "magnet": 0.0}) and not held({"q": q, "magnet": 1.0})
    assert not held({"q": np.array([0.0, -6e-3]), "magnet": 0.0})
    assert outcome({"q": q, "magnet": 0.0}) == "held" and outcome({"q": q, "magnet": 1.0}) == "reached the magnet"
    assert outcome({"q": np.array([-6e-3, 4e-3]), "magnet": 1.0}) == "fell below -5 mm, then reached the magnet"
