"""The baselines study (issue 5) on a short horizon, and the loop API it rests on.

The study itself runs once (module fixture) with short settings: dt = eps/20, 1.3 s, one noisy case
(per-step noise, seed 0), the interpreted engine (no cold compile in the test), tiny cost replays.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from blocks import Constant, Gain
from blocks.maglev import SIMULATION_PARAMS as P
from studies import run_study
from studies.baselines import (
    ESTIMATORS,
    QUANTITIES,
    build_loop,
    hold_windows,
    make_kalman,
    metrics,
    replay_kalman,
)
from systems.maglev.loops import paper_loop
from systems.maglev.observer import SIMULATION_TUNING as T
from systems.maglev.sliding_window import SLIDING_WINDOW_TUNING, SlidingWindowObserver

SHORT = {
    "steps_per_period": 20,
    "horizon": 1.3,
    "ref_delay": 0.5,
    "ref_period": 0.8,
    "ss_window": 0.2,
    "seeds": [0],
    "noise_periods": ["step"],
    "engine": "interpreted",
    "cost_engines": ["interpreted"],
    "cost_horizon_interpreted": 0.02,
    "cost_repeats": 1,
}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = run_study("baselines", tmp_path_factory.mktemp("baselines"), dict(SHORT))
    return out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_every_headline_number_exists(study):
    out, summary = study
    met = summary["headline"]["metrics"]
    assert list(met) == ["none", "per step (6000 Hz)"]
    for case in met.values():
        assert set(case) == set(ESTIMATORS)
        for est in case.values():
            for x in QUANTITIES:
                assert set(est[x]) == {"rms", "noise_rms", "ss_mean", "ss_std", "t_conv"}
                assert math.isfinite(est[x]["rms"]) and math.isfinite(est[x]["ss_std"])
    for name in ("q", "lam", "p", "R"):
        assert (out / f"error_{name}.png").exists()
    report = (out / "report.md").read_text()
    assert report.startswith("# Study `baselines`") and "## Cost per sample" in report
    # every choice the papers leave open is a recorded setting
    for key in ("q0", "lam0", "p0", "R0", "kf_period", "kf_Q_diag", "kf_R_meas", "kf_P0_std", "noise_periods"):
        assert key in summary["settings"]


@pytest.mark.slow
def test_noise_free_errors_are_smaller_than_noisy_ones(study):
    met = study[1]["headline"]["metrics"]
    clean, noisy = met["none"], met["per step (6000 Hz)"]
    assert study[1]["headline"]["truth_identical_across_noise_cases"] is True
    for name in ESTIMATORS:
        for x in QUANTITIES:
            c, n = clean[name][x], noisy[name][x]
            if x == "R" and name.startswith("sliding"):
                assert n["rms"] == c["rms"] and n["noise_rms"] == 0.0  # an assumed constant: noise cannot touch it
                continue
            assert n["noise_rms"] > 0.0
            # noise_rms is the RMS of e_noisy - e_clean on the same samples (same true trajectory), so the
            # triangle inequality bounds the change of RMS by it; 1e-6 relative covers the float32 storage
            assert abs(n["rms"] - c["rms"]) <= n["noise_rms"] * (1 + 1e-6) + 1e-6 * c["rms"]
            if (name, x) == ("ekf", "lam") or (name, x) == ("ukf", "lam"):
                # over this short run the Kalman flux error is mostly its start-up (R still converging):
                # the noise adds 5 % (measured 1.05 x); only its sign is pinned, by noise_rms > 0 above
                continue
            # measured: noisy / clean >= 1.4 for every other pair (adaptive p 1.40, EKF R 1.57, adaptive q 2.84)
            assert n["rms"] > 1.2 * c["rms"], (name, x)


@pytest.mark.slow
def test_the_sliding_window_position_does_not_depend_on_R(study):
    met = study[1]["headline"]["metrics"]
    for case in met.values():
        assert case["sliding"]["q"] == case["sliding_R0"]["q"]  # bitwise: yv_hat never sees R


@pytest.mark.slow
def test_the_sliding_window_flux_bias_has_the_predicted_sign_and_size(study):
    b = study[1]["headline"]["sliding_R_bias"]
    assert b["R_assumed"] < b["R_true"]
    assert len(b["measured_Wb"]) == 2
    for measured, predicted in zip(b["measured_Wb"], b["predicted_Wb"]):
        # R assumed low: theta = lambda - xi drifts up, the estimate follows it late by the lag, so the flux
        # estimate is biased up by (R - R0) i lag = 1.52 Ohm x 0.08 A x 38.3 ms (docs/baselines.md). The formula
        # is the steady state of a constant drift; measured within 0.6 % here (0.02 % over the 9-s default run,
        # whose windows start later after each step), 5 % leaves margin for the ringing.
        assert predicted > 0 and measured > 0
        assert measured == pytest.approx(predicted, rel=0.05)


@pytest.mark.slow
def test_the_comparison_headlines_obey_their_measured_bounds(study):
    head = study[1]["headline"]
    ratio = head["noise_rms_ratio_sliding_over_adaptive"]["per step (6000 Hz)"]
    # The paper's claim at per-step noise: measured 1.48 (position), 1.49 (flux), 1.78 (momentum).
    # Above 1 means the claim holds in this case; the study reports it, the test pins the sign.
    assert ratio["q"] > 1.0 and ratio["lam"] > 1.0 and ratio["p"] > 1.0
    assert head["claim_less_noise_sensitive_position"]["per step (6000 Hz)"] is True
    # The EKF uses the force balance and the whole model: its noise RMS is 143 times smaller in position
    # and over 800 times in flux and momentum (measured); 10 is a bound far from either.
    for kf in ("ekf", "ukf"):
        r = head["noise_rms_ratio_adaptive_over_kalman"][kf]["per step (6000 Hz)"]
        assert r["q"] > 10.0 and r["lam"] > 10.0 and r["p"] > 10.0


@pytest.mark.slow
def test_costs_are_measured_for_every_estimator_on_the_engines_asked(study):
    costs = study[1]["headline"]["cost"]
    assert {(c["estimator"], c["engine"]) for c in costs} == {(e, "interpreted") for e in ESTIMATORS}
    for c in costs:
        assert math.isfinite(c["us_per_sample"]) and c["samples"] > 0
        assert c["rate_hz"] == pytest.approx(
            6000.0 if c["estimator"] in ("adaptive", "sliding", "sliding_R0") else 3000.0
        )
    adaptive = next(c for c in costs if c["estimator"] == "adaptive")
    assert adaptive["ratio_same_engine"] == 1.0


def test_kalman_replay_sees_exactly_the_measurements_it_sees_in_the_loop():
    s = {
        "dt": T.eps / 20,
        "kf_period": T.eps / 10,
        "kf_ratio": 2,
        "kf_Q_diag": [1e-12, 1e-16, 1e-14, 1e-8],
        "kf_R_meas": 3e-6,
        "kf_P0_std": [0.01, 1e-3, 1e-3, 1.5],
        "q0": 0.0,
        "lam0": P.flux_eq,
        "p0": 0.0,
        "R0": 1.0,
        "horizon": 0.05,
    }
    loop = paper_loop("state-feedback", noise=0.003, seed=3)
    loop.add_observer("kf", make_kalman(s, "ekf"))
    res = loop.run(
        s["horizon"], s["dt"], engine="interpreted", record=["u", "i_meas"] + [f"kf.{x}_hat" for x in QUANTITIES]
    )
    est, _, note = replay_kalman(s, "ekf", res)
    assert note == ""
    for x in QUANTITIES:
        # bitwise: the filter is a discrete block and only sees u, i_meas at its hits, which are the recorded samples
        np.testing.assert_array_equal(est[x], res[f"kf.{x}_hat"][:: s["kf_ratio"]])


def test_study_loop_runs_three_observers_on_the_same_measurements():
    s = {"q0": 0.0, "lam0": P.flux_eq, "p0": 0.0, "R0": 1.0, "plant_start": "averaged", "ref_high": -1e-3}
    s.update(ref_period=4.0, ref_delay=1.0)
    loop = build_loop(s, {"noise": 0.003, "seed": 0, "period": None})
    wiring = {dst: src for src, dst in loop.connections}
    for blk in ("obs", "sw", "swR0"):
        assert wiring[f"{blk}.u"] == "u.y" and wiring[f"{blk}.i"] == "sensor.i_meas"
    assert loop.observers == ["obs", "sw", "swR0"]
    assert wiring["ctrl.lam"] == "ball.lam"  # state feedback: no estimate reaches the plant


def test_paper_loop_takes_another_estimator_and_checks_dt_for_it():
    sw = SlidingWindowObserver(P)
    loop = paper_loop(estimator=sw)
    wiring = {dst: src for src, dst in loop.connections}
    assert loop.blocks["obs"] is sw
    assert wiring["obs.u"] == "u.y" and wiring["obs.i"] == "sensor.i_meas"
    # the loop checks dt against its estimator, not the built-in observer: eps / 25 is fine for the sliding
    # window (its window d = 5 eps is 125 steps), eps / 20.25 refused by the sliding window's own check
    # (d = 101.25 steps), where the built-in observer's names its d = 10 eps (202.5 steps)
    loop.check_dt(T.eps / 25)
    with pytest.raises(ValueError, match=r"ObserverTuning: d = .* is 202.5 steps .* whole number of steps"):
        paper_loop().check_dt(T.eps / 20.25)
    with pytest.raises(ValueError, match=r"SlidingWindowTuning: d = .* is 101.25 steps .* whole number of steps"):
        loop.check_dt(T.eps / 20.25)
    with pytest.raises(ValueError, match="dt = .* gives 10 steps per probing period .* at least 20; use dt = "):
        loop.check_dt(T.eps / 10)
    res = loop.run(0.05, T.eps / 20, engine="interpreted", record=["q_hat", "R_hat"])
    assert np.all(res["R_hat"] == P.R)  # the sliding window assumes the true R


def test_add_observer_checks_the_estimator_ports():
    loop = paper_loop()
    with pytest.raises(ValueError, match=r"Gain lacks the observer.s ports \(input i, output yv_hat, output q_hat"):
        loop.add_observer("obs2", Gain(2.0))
    with pytest.raises(TypeError, match="estimator must be a Block or Diagram"):
        paper_loop(estimator=3.0)
    with pytest.raises(ValueError, match="observer= selects the built-in observer's momentum"):
        paper_loop(estimator=SlidingWindowObserver(P), observer="luenberger")
    with pytest.raises(ValueError, match="lacks the observer's ports"):
        paper_loop(estimator=Constant(1.0))
    sw = loop.add_observer("obs2", SlidingWindowObserver(P, SLIDING_WINDOW_TUNING.with_(R=1.0)))
    assert loop.observers == ["obs", "obs2"] and sw.tuning.R == 1.0


def test_hold_windows_and_the_convergence_time_of_the_metrics():
    # t_conv: the study's call of studies.metrics.convergence_time (its cases: tests/studies/test_metrics.py)
    s = {"ref_delay": 1.0, "rms_from": 1.0, "conv_window": 0.01, "bands": dict.fromkeys(QUANTITIES, 0.1)}
    s.update(ref_period=4.0, horizon=9.0, ss_window=1.0)
    assert hold_windows(s) == [(2.0, 3.0), (4.0, 5.0), (6.0, 7.0), (8.0, 9.0)]
    t = np.arange(0.0, 9.0, 1e-3)
    e = np.where(t < 0.3, 1.0, 0.0)
    e[1500] = 50.0  # after the first step at 1 s: not in the first hold phase, where t_conv is measured
    m = metrics(s, dict(t=t, **dict.fromkeys(QUANTITIES, e)), None)
    # the 10 ms trailing mean drops to <= 0.1 once 9 of its 10 samples are past 0.3 s
    assert m["q"]["t_conv"] == pytest.approx(0.309, abs=1.5e-3)
    never = metrics(s, dict(t=t, **dict.fromkeys(QUANTITIES, np.ones_like(t))), None)
    assert math.isnan(never["R"]["t_conv"])  # not reached: NaN
