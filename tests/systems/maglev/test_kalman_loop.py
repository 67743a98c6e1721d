"""The Kalman loop (integral state feedback on an EKF's or UKF's held estimates), the heating coil and the
observability Gramian along closed-loop trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from blocks import Constant
from blocks.maglev import SIMULATION_PARAMS, BallParams, LevitatedBall
from systems import Diagram, DiagramError, simulate
from systems.maglev.kalman_loop import (
    KALMAN_PERIOD,
    coil_heating,
    heating_resistance,
    kalman_estimator,
    kalman_loop,
    observability_gramian,
)
from systems.maglev.sensorless import SENSORLESS_TUNING
from systems.maglev.sensorless_loop import integral_gains, sensorless_loop

P = SIMULATION_PARAMS
DT = 1e-4
EVERY = round(KALMAN_PERIOD / DT)  # records on the filter's samples
RECORD = ["q", "lam", "p", "R", "u", "q_hat", "lam_hat", "p_hat", "R_hat", "obs.std"]


def _run(probing: bool, t_final: float, kind: str = "ekf"):
    loop = kalman_loop(kind, probing=probing, noise=0.003, seed=3, noise_period=1e-4)
    return loop.run(t_final, DT, record=RECORD, record_every=EVERY, engine="interpreted")


def _late_errors(res, name: str, true: str, window) -> np.ndarray:
    """``name - true`` over ``window``, the estimate compared with the state one filter sample earlier
    (the block holds the posterior at ``t_{k-1}`` from ``t_k`` on)."""
    est, ref, t = res[name][1:], res[true][:-1], res.t[1:]
    m = (t >= window[0]) & (t < window[1])
    return est[m] - ref[m]


def test_the_loop_is_the_schemes_controller_on_the_filters_held_estimates():
    for kind in ("ekf", "ukf"):
        for probing in (True, False):
            loop = kalman_loop(kind, probing=probing)
            kf = loop.blocks["obs"].blocks["kf"]
            assert kf.filter_kind == kind and kf.sample_period == KALMAN_PERIOD
            assert loop.blocks["probe"].param("A0") == (SENSORLESS_TUNING.A0 if probing else 0.0)
            # the filter starts at the scheme's guesses: R_hat(0) = 2 Ohm, not the plant's 2.52
            np.testing.assert_allclose(kf.x0[:4], [P.flux_eq, -P.c, 0.0, SENSORLESS_TUNING.R0])
    ctrl = loop.blocks["ctrl"]
    assert {g: ctrl.param(g) for g in ("k1", "k2", "k3", "ki")} == pytest.approx(integral_gains(P))
    feeds = {dst: src for src, dst in loop.connections}
    assert feeds["ctrl.lam"] == "obs.lam_a" and feeds["ctrl.p"] == "obs.p_f" and feeds["ctrl.R"] == "obs.R_hat"
    assert feeds["obs.u"] == "u.y" and feeds["obs.i"] == "sensor.i_meas"
    est = kalman_estimator(P)
    assert est.exposed_outputs["lam_a"] == "kf.lam_hat" and est.exposed_outputs["p_f"] == "kf.p_hat"


def test_the_ekf_loop_holds_the_ball_and_its_estimates_converge_without_probing():
    res = _run(False, 0.4)
    assert np.max(np.abs(res["q"])) < 1e-3  # reference 0; measured peak 0.56 mm at 0.15 s
    # R_hat from 2 Ohm (21 % off): measured 2.521 at 0.4 s; 1 % fails a filter that stalls
    assert abs(res["R_hat"][-1] - P.R) < 0.01 * P.R
    window = (0.3, 0.4)
    # the paper's noise through the filter: measured 0.027 mm, 1.2e-4 Wb, 1.0e-4 kg m/s RMS
    assert np.sqrt(np.mean(_late_errors(res, "q_hat", "q", window) ** 2)) < 6e-5
    assert np.sqrt(np.mean(_late_errors(res, "lam_hat", "lam", window) ** 2)) < 5e-4
    assert np.sqrt(np.mean(_late_errors(res, "p_hat", "p", window) ** 2)) < 3e-4
    # and the filter's claimed standard deviation of q is of the size of its error (24 um claimed)
    assert 1.5e-5 < res["obs.std"][-1, 1] < 4e-5


@pytest.fixture(scope="module")
def with_and_without():
    return {probing: _run(probing, 0.5) for probing in (True, False)}


@pytest.mark.slow
def test_probing_changes_neither_the_covariance_nor_the_gramian_in_the_loop(with_and_without):
    kf = kalman_estimator(P).blocks["kf"]
    eig, std = {}, {}
    for probing, res in with_and_without.items():
        assert np.max(np.abs(res["q"])) < 1e-3
        m = (res.t >= 0.4) & (res.t < 0.5)  # the ball at rest, the estimates converged (a hold phase)
        X = np.stack([res["lam"][m], res["q"][m] - P.c, res["p"][m], res["R"][m]], axis=1)
        eig[probing] = np.linalg.eigvalsh(observability_gramian(kf, X, res["u"][m]))
        std[probing] = res["obs.std"][m].mean(axis=0)
    # Without probing the linearized model is observable along the loop's trajectory: the smallest
    # scaled eigenvalue (mostly the momentum) is about 6 over 0.1 s at 1 kHz, the largest 1e7, and
    # the probing (a 100 Hz, 5 V ripple) moves them by 0.5 % or less (measured).
    assert eig[False][0] > 1.0 and eig[False][-1] / eig[False][0] < 1e8
    np.testing.assert_allclose(eig[True], eig[False], rtol=0.05)
    # the filters' claimed standard deviations over the hold: equal to 0.3 % (measured)
    np.testing.assert_allclose(std[True], std[False], rtol=0.02)


def test_the_plant_takes_its_resistance_from_an_input_when_asked():
    def run(ball, R=None):
        d = Diagram()
        d.add("ball", ball)
        d.add("u", Constant(P.R * P.current_eq(0.0) + 0.05))
        d.connect("u.y", "ball.u")
        if R is not None:
            d.add("R", R)
            d.connect("R.y", "ball.R")
        return simulate(d, 0.05, 1e-4, engine="interpreted", record=["ball.lam", "ball.q"])

    same = run(LevitatedBall(P)), run(LevitatedBall(P, R_input=True), Constant(P.R))
    for name in ("ball.lam", "ball.q"):
        np.testing.assert_array_equal(same[0][name], same[1][name])
    other = run(LevitatedBall(P, R_input=True), Constant(2 * P.R))
    assert not np.allclose(other["ball.lam"], same[0]["ball.lam"])  # the input, not the parameter, counts


def test_coil_heating_moves_the_plants_resistance_and_state_feedback_reads_it():
    rise, tau = 0.3, 0.5
    x0 = (P.flux_eq, -1e-3, 0.0)
    loop = coil_heating(sensorless_loop("state-feedback", x0=x0), rise, tau)
    np.testing.assert_allclose(loop.blocks["ball"].x0, [P.flux_eq, -1e-3 - P.c, 0.0])  # the start is kept
    res = loop.run(0.2, DT, record=["R", "ctrl.R", "q"], engine="interpreted")
    expected = P.R * (1 + rise * (1 - np.exp(-res.t / tau)))
    np.testing.assert_allclose(res["R"], expected, rtol=1e-14)
    np.testing.assert_array_equal(res["ctrl.R"], res["R"])
    assert np.max(np.abs(res["q"])) < 1.5e-3 and abs(res["q"][-1]) < 1e-4  # from -1 mm to the reference 0, held
    assert math.isclose(float(res["R"][-1]), P.R * (1 + rise * (1 - math.exp(-0.4))), rel_tol=1e-12)


@pytest.mark.parametrize(
    "make, error, match",
    [
        (lambda: kalman_loop("kf"), ValueError, r"kalman_loop: kind must be one of \('ekf', 'ukf'\), got 'kf'"),
        (lambda: kalman_loop(probing="yes"), TypeError, r"kalman_loop: probing must be True or False, got 'yes'"),
        (lambda: kalman_loop(params={"m": 1.0}), TypeError, r"kalman_loop: params must be a BallParams"),
        (lambda: kalman_loop(tuning="fast"), TypeError, r"kalman_loop: tuning must be a SensorlessTuning"),
        (
            lambda: kalman_loop(filter_options={"q0": 1.0}),
            ValueError,
            r"kalman_estimator: unknown filter options \['q0'\]; valid: \['Q', 'R_meas'",
        ),
        (lambda: kalman_loop(sample_period=-1e-3), ValueError, r"KalmanObserver: parameter sample_period must be > 0"),
        (lambda: kalman_loop(noise=-1.0), ValueError, r"sensorless_loop: parameter noise must be >= 0"),
        (lambda: coil_heating(Diagram(), 0.3, 2.0), TypeError, r"coil_heating: loop must be a ClosedLoop"),
        (
            lambda: coil_heating(kalman_loop(), -0.3, 2.0),
            ValueError,
            r"heating_resistance: parameter rise must be >= 0",
        ),
        (lambda: coil_heating(kalman_loop(), 0.3, 0.0), ValueError, r"heating_resistance: parameter tau must be > 0"),
        (
            lambda: coil_heating(coil_heating(kalman_loop(), 0.3, 2.0), 0.3, 2.0),
            ValueError,
            r"coil_heating: the plant of this loop already takes its resistance from an input",
        ),
        (lambda: heating_resistance(0.0, 0.3, 2.0), ValueError, r"heating_resistance: parameter R must be > 0"),
        (
            lambda: observability_gramian(kalman_estimator(P).blocks["kf"], np.zeros((5, 3)), np.zeros(5)),
            ValueError,
            r"observability_gramian: X must be \(n, 4\) samples .*got X \(5, 3\), u \(5,\)",
        ),
        (lambda: LevitatedBall(P, R_input=1), TypeError, r"LevitatedBall: R_input must be True or False, got 1"),
    ],
)
def test_bad_input_is_named(make, error, match):
    with pytest.raises(error, match=match):
        make()


def test_a_filter_period_off_the_step_grid_is_named_at_the_run():
    with pytest.raises(
        DiagramError, match=r"block 'obs.kf' \(KalmanObserver\): sample_period = 0.00015 s is 1.5 steps"
    ):
        kalman_loop(sample_period=1.5e-4).run(0.01, DT, engine="interpreted")


def test_a_model_error_reaches_the_filter_and_the_controller_not_the_plant():
    M = BallParams(m=P.m, g=P.g, R=P.R, c=P.c, k=1.1 * P.k)
    loop = kalman_loop(model=M)
    assert loop.blocks["obs"].blocks["kf"].param("k") == pytest.approx(M.k)
    assert loop.blocks["ctrl"].param("lam_star") == pytest.approx(M.flux_eq)
    assert loop.blocks["ball"].param("k") == pytest.approx(P.k)
