"""The paper studies: short runs of ``paper-observer`` and ``paper-sensorless``, and their building blocks.

The short runs use ``dt = eps/20`` and horizons of 2 s or less (the studies' defaults: eps/100 and 9 s);
their bounds are set against the analysis in each study's docstring, not against a plot.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from studies import paper_observer, paper_sensorless, run_study
from studies.paper import state_feedback_poles
from systems import SimulationError
from systems.maglev.loops import paper_loop, pulse_reference
from systems.maglev.observer import SIMULATION_TUNING

T = SIMULATION_TUNING
DT = T.eps / 20


@pytest.fixture(scope="module")
def observer_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper_observer")
    settings = {
        # reference: rest until 1 s, then -1 mm for 0.5 s and back; steady windows [1.25, 1.5) and [1.75, 2.0)
        "t_final": 2.0,
        "ref_period": 1.0,
        "ss_window": 0.25,
        "steps_per_period": 20,
        "record_every": 1,
        "variants": ["paper"],
        "noise_periods": [1.0 / 6000.0, 0.1],
        "luenberger_pole_ratios": [],
    }
    run_study("paper-observer", out, settings)
    return out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_observer_study_records_its_settings_and_figures(observer_study):
    out, summary = observer_study
    assert summary["settings"]["steps_per_period"] == 20 and summary["settings"]["noise"] == 0.003
    assert summary["headline"]["steady_windows_s"] == [[1.25, 1.5], [1.75, 2.0]]
    for name in ("virtual_output", "position", "flux", "momentum", "resistance", "noise_period", "error_spectrum"):
        assert (out / f"{name}.png").exists(), name
    assert "## Summary" in (out / "report.md").read_text()


@pytest.mark.slow
def test_observer_study_resistance_converges_with_the_ball_at_rest(observer_study):
    run = observer_study[1]["headline"]["runs"]["paper"]
    # claim 1, no excitation: R_hat (from 1 Ohm) enters the 5 % band during the first hold (before the step
    # at 1 s), while the controller holds the ball still; measured 0.68 s
    assert isinstance(run["R_entry_s"], float) and run["R_entry_s"] < 1.0  # not reached: NaN, "nan" in the JSON
    # the mean over the steady windows is the steady-state error; measured 0.2 %, excursions of 5 % around it
    assert abs(run["R_bias_pct"]) < 2.0


@pytest.mark.slow
def test_observer_study_position_error_is_mostly_ripple(observer_study):
    run = observer_study[1]["headline"]["runs"]["paper"]
    # 0.25-0.5 s after a step the 15.6 Hz mode (damped at 1 /s) has decayed to ~70 %: measured 0.55 mm raw,
    # 0.07 mm averaged over one probing period (the ripple at 1/eps +- 15.6 Hz removed); both bounds 2x that
    assert run["q_rms_mm"] < 1.1
    assert run["q_rms_avg_mm"] < 0.15
    assert run["q_rms_avg_mm"] < 0.3 * run["q_rms_mm"]


@pytest.mark.slow
def test_observer_study_kkl_momentum_is_worse_than_luenberger(observer_study):
    head = observer_study[1]["headline"]
    run = head["runs"]["paper"]
    # claim 3 does not reproduce: the KKL passes gamma_p = 30 times the yv_hat ripple, the Luenberger
    # (double pole gamma_p / m) about c2 / omega = 6 of it (1/eps - 15.6 Hz): ratio ~5, measured 5.3
    assert 3.0 < run["kkl_over_luenberger_p_rms"] < 8.0


@pytest.mark.slow
def test_observer_study_noise_sample_period_matters(observer_study):
    head = observer_study[1]["headline"]
    per_step, held = head["noise_period"]["0.000166667"], head["noise_period"]["0.1"]
    # first-order prediction (module docstring) of the slow error for a draw every 1/6000 s: 1.89 mm; the
    # estimate is an RMS over 0.5 s of an error with correlation time 1 / (gamma <S^2>) = 20 ms, ~25
    # independent samples, so ~14 % relative scatter: 35 % is 2.5 sigma (measured ratio 0.996)
    assert per_step["q_rms_avg_mm"] == pytest.approx(per_step["q_rms_avg_predicted_mm"], rel=0.35)
    # held 0.1 s (30 probing periods) the demodulation is blind to the noise: predicted 0, the rest enters
    # through the slow paths; measured 0.08 mm averaged against 1.9 mm per step
    assert held["q_rms_predicted_noise_part_mm"] == 0.0
    assert held["q_rms_avg_mm"] < 0.1 * per_step["q_rms_avg_mm"]


def test_predicted_noise_grows_as_the_square_root_of_the_period():
    a = paper_observer.predicted_noise_rms(1e-5, 0.003)
    b = paper_observer.predicted_noise_rms(4e-5, 0.003)
    # sqrt(4) = 2 up to the sinc factor (1 - (pi T / eps)^2 / 6 ~ 1 - 2e-4 at these periods)
    assert b / a == pytest.approx(2.0, rel=1e-3)
    assert paper_observer.predicted_noise_rms(T.eps / 2, 0.003) == 0.0  # aligned half-period holds
    assert paper_observer.predicted_noise_rms(T.eps / 2, 0.003, aligned=False) > 0.0


def test_averaged_model_reduces_to_state_feedback_and_flags_the_published_gains():
    # instantaneous, exact estimates: the eigenvalues must include the state-feedback poles
    fast = T.with_(gamma=T.gamma * 1e4, gamma_lambda=T.gamma_lambda * 1e3)
    ev = np.linalg.eigvals(paper_sensorless.averaged_ce_matrix(200.7, 33.4, fast, delay=0.0))
    for pole in state_feedback_poles(200.7, 33.4):
        # the fast observer poles (>= 1e5 /s) perturb the slow ones by ~ their ratio, < 1e-2 here
        assert np.min(np.abs(ev - pole)) < 1e-2
    growth, eig = paper_sensorless.max_growth(200.7, 33.4, T)
    # with the paper's observer: unstable, growth 18.2 /s at 24.3 rad/s (Pade order 8; order 6 differs
    # by < 1 %, so the bound is loose on purpose)
    assert growth > 10.0 and 10.0 < abs(eig.imag) < 50.0


def _run(loop, t_final=0.1):
    try:
        return loop.run(t_final, DT, record=["q", "q_hat", "u_C"])
    except SimulationError as err:  # these short runs stay inside the domain
        raise AssertionError(str(err)) from err


def test_engaged_loop_is_state_feedback_before_and_sensorless_after():
    ref = pulse_reference()
    before = _run(paper_sensorless.engaged_loop(10.0, reference=ref))
    sf = _run(paper_loop("state-feedback", reference=pulse_reference()))
    after = _run(paper_sensorless.engaged_loop(0.0, reference=pulse_reference()))
    sl = _run(paper_loop("sensorless", reference=pulse_reference()))
    # 0.1 s: the published sensorless loop is lost at 0.1085 s. The same computations through a switch
    # that only copies its inputs: equal to rounding
    np.testing.assert_allclose(before["q"], sf["q"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(after["q"], sl["q"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(after["u_C"], sl["u_C"], rtol=0, atol=1e-9)
    assert np.max(np.abs(before["q"] - after["q"])) > 1e-4  # and the two modes do differ


@pytest.fixture(scope="module")
def sensorless_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper_sensorless")
    settings = {
        "t_final": 0.6,
        "steps_per_period": 20,
        "record_every": 1,
        "noise_periods": [0.1],
        "gain_scales": [],
        "grid_Kp": [200.7],
        "grid_alpha": [33.4],
        "engage_at": 0.3,
        "linear_analysis": False,
    }
    run_study("paper-sensorless", out, settings)
    return out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_sensorless_study_published_case_hits_the_magnet(sensorless_study):
    out, summary = sensorless_study
    head = summary["headline"]
    # measured 0.1085 s (docs/paper.md: 0.11 s); 0.3 s leaves room for a different dt, not for regulation
    assert head["paper_how"] == "reached the magnet" and head["paper_t_loss_s"] < 0.3
    runs = head["runs"]
    assert runs["paper-noise-0.1"]["t_loss"] < 0.3
    assert (out / "paper_run.png").exists()


@pytest.mark.slow
def test_sensorless_study_variations_fail_and_state_feedback_holds(sensorless_study):
    head = sensorless_study[1]["headline"]
    runs = head["runs"]
    assert runs["state-feedback"]["t_loss"] is None and runs["state-feedback"]["how"] == "kept"
    assert head["sensorless_runs_kept"] == []
    # exact initial estimates only delay the loss (measured 0.143 s against 0.1085 s)
    assert runs["V1 exact R0"]["t_loss"] > runs["paper"]["t_loss"]
    # engaged at 0.3 s, after the observer has converged under state feedback: lost, within 0.3 s of it
    # (measured 0.05 s at 0.9 s; the averaged model's growth of 18 /s makes 0.3 s several e-foldings)
    t6 = runs["V6 engaged"]["t_loss"]
    assert t6 is not None and 0.3 < t6 < 0.6
    assert not math.isnan(runs["V6 engaged"]["u_C_ripple_rms"])
