"""The paper's blocks: probing, sensor, estimators, observers and controllers.

Lemma 1 and Props. 1, 3 and 4 are checked on signals where their error
equations are exact, so the measured rates are compared with analytic ones.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from scipy.linalg import expm

from blocks import (
    WZOH,
    Constant,
    CurrentSensor,
    Delay,
    Function,
    GradientEstimator,
    Integrator,
    ProbingSignal,
    Sine,
    Sum,
)
from blocks.maglev import (
    IDA_PBC_GAINS,
    IDAPBC,
    SIMULATION_PARAMS,
    AlgebraicFlux,
    BacksteppingIntegral,
    FluxObserver,
    KKLMomentumObserver,
    LevitatedBall,
    LuenbergerMomentumObserver,
    VirtualOutput,
    project_below,
)
from systems import Diagram, simulate

P = SIMULATION_PARAMS
EPS = 1 / 300
KP, ALPHA = IDA_PBC_GAINS["Kp"], IDA_PBC_GAINS["alpha"]


def _out(blk, t, u=(), x=None):
    return blk.evaluate(t, x, u)[0]


# -- probing signal ---------------------------------------------------------------------------


def test_probing_signal_closed_form_and_primitive():
    A0 = 1.5
    src = ProbingSignal(A0, EPS)
    t = np.linspace(0.0, 3 * EPS, 61)
    s, S = np.array([_out(src, tk) for tk in t]).T
    np.testing.assert_allclose(s, A0 * np.sin(2 * np.pi * t / EPS), atol=1e-15)
    # eps S is the primitive of s (eq. 10): central difference of eps S, error h^2 (2 pi/eps)^3 / 6 ~ 1e-6 A0.
    h = 1e-7
    dS = np.array([(_out(src, tk + h)[1] - _out(src, tk - h)[1]) / (2 * h) for tk in t])
    np.testing.assert_allclose(EPS * dS, s, atol=1e-5)
    # <S^2> over a period = A0^2 / (8 pi^2) (NOTES.md); the trapezoid rule is exact for trig polynomials.
    tt = np.linspace(0.0, EPS, 401)[:-1]
    S2 = np.mean([_out(src, tk)[1] ** 2 for tk in tt])
    assert S2 == pytest.approx(A0**2 / (8 * np.pi**2), rel=1e-12)
    assert ProbingSignal.time_periodic


def test_probing_signal_delay_shifts_both_outputs():
    d = 0.37 * EPS  # not a whole period, so the shift is visible
    a, b = ProbingSignal(1.0, EPS), ProbingSignal(1.0, EPS, delay=d)
    for t in (0.0, 0.1, 0.2345):
        np.testing.assert_allclose(_out(b, t), _out(a, t - d), atol=1e-15)
    # a whole number of periods leaves S unchanged: S(t - n eps) = S(t)
    c = ProbingSignal(1.0, EPS, delay=10 * EPS)
    np.testing.assert_allclose(_out(c, 0.1234), _out(a, 0.1234), atol=1e-12)


# -- current sensor ---------------------------------------------------------------------------


def _sensor_run(sensor, dt=1e-3, t_final=2.0, method="euler"):
    d = Diagram()
    d.add("i", Sine(amplitude=0.01, frequency=3.0, offset=0.08))
    d.add("s", sensor)
    d.connect("i.y", "s.i")
    res = simulate(d, t_final, dt, method=method)
    return res, res["s.i_meas"] - res["i.y"]


def test_current_sensor_uniform_noise_statistics():
    res, n = _sensor_run(CurrentSensor(noise=0.003, seed=3))
    assert np.all(np.abs(n) <= 0.003)
    # 2001 iid samples of U[-a, a]: mean 0 (std a / sqrt(3 N) = 3.9e-5), variance a^2 / 3
    # (relative std sqrt(0.8 / N) = 2 %); five standard deviations each.
    assert abs(n.mean()) < 5 * 0.003 / math.sqrt(3 * n.size)
    assert n.var() == pytest.approx(0.003**2 / 3, rel=0.1)
    assert np.unique(n).size == n.size  # one fresh draw per step
    # the same seed gives the same noise, another seed another
    _, n2 = _sensor_run(CurrentSensor(noise=0.003, seed=3))
    _, n3 = _sensor_run(CurrentSensor(noise=0.003, seed=4))
    assert np.array_equal(n, n2) and not np.allclose(n, n3)


def test_current_sensor_holds_noise_over_its_sample_period_and_passes_current_every_stage():
    res, n = _sensor_run(CurrentSensor(noise=0.003, seed=5, sample_period=0.01), dt=1e-3, t_final=0.2)
    # a fresh draw every 10 steps, held in between (to rounding of (i + n) - i)
    changes = np.flatnonzero(np.abs(np.diff(n)) > 1e-12) + 1
    assert np.all(np.diff(changes) == 10) and changes.size >= 18

    # the current passes at every rk4 stage: integrating i_meas equals integrating i exactly up to
    # rk4's error (~1e-13 here); a current held over each step would be off by ~dt |i'| / 2 (6e-3 relative)
    d = Diagram()
    d.add("i", Sine(amplitude=0.01, frequency=3.0, offset=0.08))
    d.add("s", CurrentSensor(noise=0.0))
    d.add("int", Integrator())
    d.connect("i.y", "s.i")
    d.connect("s.i_meas", "int.u")
    res = simulate(d, 0.2, 1e-3, method="rk4")
    exact = 0.08 * res.t + 0.01 / (6 * np.pi) * (1 - np.cos(6 * np.pi * res.t))
    np.testing.assert_allclose(res["int.y"], exact, rtol=1e-9, atol=1e-15)


def test_current_sensor_quantization():
    _, n = _sensor_run(CurrentSensor(noise=0.0, quantum=1e-3), t_final=0.5)
    res, _ = _sensor_run(CurrentSensor(noise=0.0, quantum=1e-3), t_final=0.5)
    q = res["s.i_meas"]
    np.testing.assert_allclose(q / 1e-3, np.round(q / 1e-3), atol=1e-9)
    assert np.max(np.abs(n)) <= 0.5e-3 + 1e-15  # rounding error at most half a quantum


def test_current_sensor_rejects_bad_values():
    with pytest.raises(ValueError, match="CurrentSensor: parameter noise must be >= 0, got -0.001"):
        CurrentSensor(noise=-0.001)
    with pytest.raises(ValueError, match="CurrentSensor: parameter quantum must be >= 0"):
        CurrentSensor(quantum=-1.0)
    with pytest.raises(ValueError, match=r"CurrentSensor: parameter seed must be an integer in \[0, 2\*\*53\)"):
        CurrentSensor(seed=1.5)


# -- gradient estimator, Lemma 1 and Prop. 1 ---------------------------------------------------


def test_gradient_estimator_with_constant_regressor_is_an_exact_exponential():
    # theta' = gamma phi (Y - phi theta), Y = phi theta*: theta - theta* = e0 exp(-gamma phi^2 t)
    gamma, phi, theta_star, theta0 = 50.0, 0.4, 2.0, -1.0
    d = Diagram()
    d.add("Y", Constant(phi * theta_star))
    d.add("phi", Constant(phi))
    d.add("est", GradientEstimator(gamma, theta0, start=0.1))
    d.connect("Y.y", "est.Y")
    d.connect("phi.y", "est.phi")
    res = simulate(d, 0.6, 1e-3, method="rk4")
    t, th = res.t, res["est.theta"]
    k0 = 100  # t = 0.1
    assert np.all(th[:k0] == theta0)  # adaptation held before `start`
    lam = gamma * phi**2
    # the step ending at `start` adapts in its last rk4 stage only (weight 1/6): at most lam dt / 6
    assert abs((th[k0] - theta_star) / (theta0 - theta_star) - 1) <= lam * 1e-3 / 6 + 1e-12
    e = (th[k0] - theta_star) * np.exp(-lam * (t[k0:] - t[k0]))
    # rk4 on a linear ODE with h lambda = 0.008: relative error ~ (h lambda)^4 / 120 per step, 1e-11 in all.
    np.testing.assert_allclose(th[k0:] - theta_star, e, rtol=1e-9, atol=1e-14)


def _regressand_diagram(eps: float, n: int, theta1, v, A0: float = 1.0) -> Diagram:
    """y = theta1(t) + S(t) eps v(t) from Sine blocks; Y = H_d[y] - Z_2d[y]."""
    d = Diagram()
    d.add("th1", Sine(**theta1))
    d.add("v", Sine(**v))
    d.add("probe", ProbingSignal(A0, eps))
    d.add("y", Function(_synthetic_y, inputs=3, params={"eps": eps}))
    d.add("delay", Delay(n * eps))
    d.add("wzoh", WZOH(2 * n * eps))
    d.add("Y", Sum("+-"))
    d.connect("th1.y", "y.u1")
    d.connect("v.y", "y.u2")
    d.connect("probe.S", "y.u3")
    d.connect("y.y", "delay.u", "wzoh.u")
    d.connect("delay.y", "Y.u1")
    d.connect("wzoh.y", "Y.u2")
    return d


def _synthetic_y(t, u, p, y):
    y[0] = u[0] + u[2] * p[0] * u[1]


def _sine(spec, t):
    return spec["offset"] + spec["amplitude"] * np.sin(2 * np.pi * spec["frequency"] * t + spec["phase"])


def test_lemma1_regressand_error_is_second_order_in_eps():
    # Slow theta1 and v, independent of eps, with the magnitudes of the simulation (y ~ -5e-4, yv ~ -5e-3).
    theta1 = {"amplitude": 1.5e-4, "frequency": 1.0, "phase": 0.3, "offset": -5e-4}
    v = {"amplitude": 1e-3, "frequency": 0.7, "phase": 1.1, "offset": -5e-3}
    n = 2
    errors = []
    epss = (1 / 100, 1 / 300, 1 / 1000)
    for eps in epss:
        d = n * eps
        res = simulate(_regressand_diagram(eps, n, theta1, v), 1.0, eps / 20, method="rk4")
        t = res.t
        S_d = -(1 / (2 * np.pi)) * np.cos(2 * np.pi * (t - d) / eps)
        ideal = S_d * eps * _sine(v, t - d)  # S(t - d) theta2(t - d)
        ok = t >= 2 * d - 1e-12  # Y is defined once both delay lines are full
        err = np.max(np.abs(res["Y.y"][ok] - ideal[ok]))
        errors.append(err)
        # the error is small against the signal it approximates (|ideal| ~ eps * 1e-3)
        assert err < 0.1 * np.max(np.abs(ideal))
    slope = np.polyfit(np.log(epss), np.log(errors), 1)[0]
    # Lemma 1: O(eps^2). The leading term is theta1'' (2d)^2 / 24, exactly quadratic, so the fit is 2
    # up to higher-order terms; the issue asks for 2 within 0.3.
    assert slope == pytest.approx(2.0, abs=0.3), (slope, errors)


@pytest.mark.parametrize("A0", [1.0, 2.0])
def test_prop1_virtual_output_estimate_converges_at_the_averaged_rate(A0):
    # Constant virtual output: Y = S(t - d) theta2 exactly once t >= 2d, so e = theta2_hat - theta2 obeys
    # e' = -gamma S^2(t - d) e, whose mean rate over whole periods is gamma <S^2> = gamma A0^2 / (8 pi^2).
    eps, n, gamma, yv = EPS, 10, 3.89e3, -5e-3
    d = _regressand_diagram(
        eps,
        n,
        {"amplitude": 0.0, "frequency": 0.0, "offset": -5e-4},
        {"amplitude": 0.0, "frequency": 0.0, "offset": yv},
        A0=A0,
    )
    start = 2 * n * eps
    d.add("phi", ProbingSignal(A0, eps, delay=n * eps))
    d.add("est", GradientEstimator(gamma, 0.0, start=start))
    d.connect("Y.y", "est.Y")
    d.connect("phi.S", "est.phi")
    dt = eps / 20
    res = simulate(d, start + 0.1, dt, method="rk4")
    e = res["est.theta"] - eps * yv
    k0 = round(start / dt)
    idx = np.arange(k0, e.size, 20)  # whole periods after the start
    rate = -np.polyfit(res.t[idx], np.log(np.abs(e[idx])), 1)[0]
    predicted = gamma * A0**2 / (8 * np.pi**2)
    # The issue asks for 10 %; over whole periods the rate is exact, up to rk4 error on the ripple.
    assert rate == pytest.approx(predicted, rel=0.01), (rate, predicted)
    yv_hat = project_below(res["est.theta"][-1] / eps, -5e-4)
    assert yv_hat == pytest.approx(yv, rel=0.02)  # e^{-4.9} of the initial 100 % error is left


# -- observers --------------------------------------------------------------------------------


def _virtual_output(t, u, p, y):
    y[0] = u[0] - p[0]  # yv = q - c


def _state_feedback(d: Diagram, q_ref: float = 0.0) -> None:
    """Plant under the state-feedback IDA-PBC with probing, blocks 'ball', 'ctrl', 'probe', 'u', 'yv'."""
    d.add("ball", LevitatedBall(P))
    d.add("ctrl", IDAPBC(P, KP, ALPHA))
    d.add("probe", ProbingSignal(1.0, EPS))
    d.add("ref", Constant(q_ref))
    d.add("R", Constant(P.R))
    d.add("u", Sum("++"))
    d.add("yv", Function(_virtual_output, params={"c": P.c}))
    for name in ("lam", "q", "p", "i"):
        d.connect(f"ball.{name}", f"ctrl.{name}")
    d.connect("ball.q", "yv.u")
    d.connect("R.y", "ctrl.R")
    d.connect("ref.y", "ctrl.q_ref")
    d.connect("ctrl.u", "u.u1")
    d.connect("probe.s", "u.u2")
    d.connect("u.y", "ball.u")


def test_prop3_flux_error_decays_at_gamma_lambda_times_virtual_output():
    gl = 8000.0
    d = Diagram()
    _state_feedback(d, q_ref=-1e-3)  # the ball moves, so yv(t) is not constant
    d.add("flux", FluxObserver(P, gl, lam0=0.0))
    d.connect("u.y", "flux.u")
    d.connect("ball.y", "flux.y")
    d.connect("yv.y", "flux.yv_hat")
    d.connect("R.y", "flux.R_hat")
    dt = EPS / 20
    res = simulate(d, 0.15, dt, method="rk4")
    e = res["flux.lam_hat"] - res["ball.lam"]
    yv = res["yv.y"]
    # e' = gamma_lambda yv e exactly (lambda' = (R/k) y + u): log|e| falls at gamma_lambda |yv(t)|.
    rate = -np.polyfit(res.t, np.log(np.abs(e)), 1)[0]
    predicted = gl * np.mean(np.abs(yv))
    assert rate == pytest.approx(predicted, rel=0.01), (rate, predicted)  # the issue asks 5 %
    # pointwise: e(t) = e(0) exp(gamma_lambda int yv), the integral by the trapezoid rule (error ~dt^2)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (yv[1:] + yv[:-1]) * dt)])
    np.testing.assert_allclose(e, e[0] * np.exp(gl * integral), rtol=1e-4)


def test_prop4_kkl_momentum_error_decays_at_gamma_p_over_m():
    gp = 30.0
    d = Diagram()
    _state_feedback(d, q_ref=-1e-3)
    d.add("kkl", KKLMomentumObserver(P, gp, z0=0.05))
    d.connect("ball.lam", "kkl.lam_hat")
    d.connect("yv.y", "kkl.yv_hat")
    res = simulate(d, 0.02, EPS / 20, method="rk4")
    e = res["kkl.p_hat"] - res["ball.p"]
    # with exact lam and yv, z - (p - gamma_p yv) obeys e' = -(gamma_p / m) e (proof of Prop. 4)
    np.testing.assert_allclose(e, e[0] * np.exp(-gp / P.m * res.t), rtol=1e-6, atol=1e-12)


def test_luenberger_momentum_error_follows_the_corrected_error_system():
    c1, c2 = 2 * 30.0 / P.m, 30.0**2 / P.m
    d = Diagram()
    _state_feedback(d, q_ref=-1e-3)
    d.add("lu", LuenbergerMomentumObserver(P, c1, c2, z0=(-P.c + 2e-4, 0.01)))
    d.connect("ball.lam", "lu.lam_hat")
    d.connect("yv.y", "lu.yv_hat")
    res = simulate(d, 0.03, EPS / 20, method="rk4", record=["lu.p_hat", "ball.p"])
    # Remark after Prop. 4 with x2_hat - z1: e1' = e2/m - c1 e1, e2' = -c2 e1 (e = z - (x2, x3)).
    A = np.array([[-c1, 1 / P.m], [-c2, 0.0]])
    e0 = np.array([2e-4, 0.01])
    e2 = np.array([(expm(A * t) @ e0)[1] for t in res.t])
    np.testing.assert_allclose(res["lu.p_hat"] - res["ball.p"], e2, rtol=1e-6, atol=1e-10)
    # the corrected error system is Hurwitz (a double pole at -gamma_p / m); the printed one is not
    assert np.all(np.linalg.eigvals(A).real < 0)


def test_projection_keeps_the_virtual_output_below_l():
    assert project_below(-0.004, -5e-4) == -0.004
    assert project_below(0.003, -5e-4) == -5e-4
    vo = VirtualOutput(EPS, -5e-4)
    assert _out(vo, 0.0, [EPS * -0.004])[0] == pytest.approx(-0.004, rel=1e-14)
    assert _out(vo, 0.0, [EPS * 0.002])[0] == -5e-4
    af = AlgebraicFlux(-5e-4)
    assert _out(af, 0.0, [-5e-4, -0.005])[0] == pytest.approx(0.1, rel=1e-14)
    assert _out(af, 0.0, [-5e-4, 0.0])[0] == pytest.approx(1.0, rel=1e-14)  # divides by l, never by 0
    with pytest.raises(ValueError, match="VirtualOutput: parameter l must be < 0, got 0.0"):
        VirtualOutput(EPS, 0.0)
    with pytest.raises(ValueError, match="AlgebraicFlux: parameter l must be < 0, got 0.001"):
        AlgebraicFlux(1e-3)


# -- controllers ------------------------------------------------------------------------------


def test_ida_pbc_law_and_its_closed_loop_poles():
    c = IDAPBC(P, KP, ALPHA)
    lam, q, p, i, R, q_ref = 0.11, -0.0007, 2e-4, 0.09, 2.4, -0.001
    u = _out(c, 0.0, [lam, q, p, i, R, q_ref])[0]
    lam_star = math.sqrt(2 * P.k * P.m * P.g)
    by_hand = -(1 / P.k) * R * (-P.k * i) - KP * ((lam - lam_star) / ALPHA + (q - q_ref)) - (ALPHA / P.m + KP) * p
    assert u == pytest.approx(by_hand, rel=1e-14)

    # Closed loop with true states: Jacobian of plant + law by finite differences against the
    # analytic characteristic polynomial s^3 + (Kp/alpha) s^2 + (alpha/m + Kp) k' s + Kp k'/m, k' = lam*/k.
    ball = LevitatedBall(P)
    x = np.array([lam_star, -P.c, 0.0])

    def f(x):
        y = ball.evaluate(0.0, x)[0]
        uu = _out(c, 0.0, [y[0], y[1], y[2], y[3], P.R, 0.0])
        return ball.evaluate(0.0, x, uu)[1]

    J = np.column_stack([(f(x + h) - f(x - h)) / 2e-9 for h in np.eye(3) * 1e-9])
    kk = lam_star / P.k
    poles = np.sort_complex(np.roots([1, KP / ALPHA, (ALPHA / P.m + KP) * kk, KP * kk / P.m]))
    got = np.sort_complex(control.poles(control.ss(J, np.zeros((3, 1)), np.eye(3), np.zeros((3, 1)))))
    # finite differences of a linear-in-lambda, quadratic-in-x field: relative 1e-5 covers rounding at h
    np.testing.assert_allclose(got, poles, rtol=1e-5)
    assert np.all(poles.real < 0)


def test_backstepping_holds_the_steady_state_current_at_the_reference():
    c = BacksteppingIntegral(P, Ki=1.0, gamma1=340.0, gamma2=3.0)
    for q in (-1e-3, 0.0):
        u = _out(c, 0.0, [q, 0.0, q], x=[0.0])[0]
        # U = 2 m g / k, (c - q) sqrt(U) = (c - q) lam* / k = i*(q): the voltage that holds i*
        assert u == pytest.approx(P.R * P.current_eq(q), rel=1e-13)
    # integral action and the momentum term push the right way (u lower when too close to the magnet)
    assert _out(c, 0.0, [0.0, 0.0, -1e-3], x=[0.0])[0] < _out(c, 0.0, [-1e-3, 0.0, -1e-3], x=[0.0])[0]
    assert _out(c, 0.0, [0.0, 0.0, 0.0], x=[0.1])[0] == pytest.approx(P.R * P.current_eq(0.0) - 0.1, rel=1e-13)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: GradientEstimator(0.0), "GradientEstimator: parameter gamma must be > 0, got 0.0"),
        (lambda: GradientEstimator(1.0, start=-1.0), "GradientEstimator: parameter start must be >= 0"),
        (lambda: FluxObserver(P, -1.0), "FluxObserver: parameter gamma_lambda must be > 0, got -1.0"),
        (lambda: KKLMomentumObserver(P, 0.0), "KKLMomentumObserver: parameter gamma_p must be > 0"),
        (lambda: LuenbergerMomentumObserver(P, 1.0, -2.0), "LuenbergerMomentumObserver: parameter c2 must be > 0"),
        (lambda: IDAPBC(P, -1.0, ALPHA), "IDAPBC: parameter Kp must be > 0, got -1.0"),
        (lambda: IDAPBC(P, KP, 0.0), "IDAPBC: parameter alpha must be > 0, got 0.0"),
        (lambda: BacksteppingIntegral(P, 1.0, 0.0, 3.0), "BacksteppingIntegral: parameter gamma1 must be > 0"),
        (lambda: ProbingSignal(1.0, 0.0), "ProbingSignal: parameter eps must be > 0, got 0.0"),
        (lambda: ProbingSignal(-1.0, EPS), "ProbingSignal: parameter amplitude must be >= 0"),
        (lambda: IDAPBC("sim", KP, ALPHA), "IDAPBC: params must be a BallParams"),
    ],
)
def test_bad_block_parameters_are_named(make, message):
    with pytest.raises((ValueError, TypeError), match=message.replace("(", r"\(").replace(")", r"\)")):
        make()
