"""The blocks of the flux-based sensorless scheme (issue 6, docs/sensorless.md), each on its own equation.

FluxPosition, FluxErrorGain and AdaptiveFlux are checked against their formulas, then on signals where
the scheme's derivations are exact (a consistent synthetic ripple) or nearly so (the plant itself), so
the expected numbers come from the derivation, not from the code under test. The generic blocks
(ScheduledGain, TimeSwitch, IntegralStateFeedback) and the KKL observer's new ``force`` follow.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from blocks import (
    WZOH,
    Constant,
    Delay,
    Function,
    Gain,
    GradientEstimator,
    ProbingSignal,
    Product,
    ScheduledGain,
    Sum,
    TimeSwitch,
)
from blocks.maglev import (
    SIMULATION_PARAMS,
    AdaptiveFlux,
    FluxErrorGain,
    FluxPosition,
    IntegralStateFeedback,
    KKLMomentumObserver,
    LevitatedBall,
    ripple_correction,
)
from systems import Diagram, simulate
from systems.maglev.loops import pulse_reference
from systems.maglev.sensorless import SENSORLESS_TUNING, SensorlessObserver, SensorlessTuning
from systems.maglev.sensorless_loop import POLES, POLES_NO_INTEGRAL, averaged_plant, integral_gains, sensorless_loop

P = SIMULATION_PARAMS
T = SENSORLESS_TUNING
LAM = P.flux_eq  # sqrt(2 k m g), the levitation flux
ULP = np.finfo(float).eps


def _out(blk, t, u, x=None):
    return blk.evaluate(t, x, u)[0]


def _deriv(blk, t, u, x):
    return blk.evaluate(t, x, u)[1]


# -- FluxPosition and ripple_correction --------------------------------------------------------


def test_flux_position_kernel_is_its_formula_on_random_inputs():
    eps, db, l = 0.01, 5e-5, -5e-4
    blk = FluxPosition(eps, db, l)
    rng = np.random.default_rng(61)
    for _ in range(200):
        lam_hat = rng.uniform(0.05, 0.2)
        y = lam_hat * rng.uniform(-8e-3, -1e-3)
        S = rng.uniform(-1.0, 1.0)
        got = _out(blk, 0.0, [y, lam_hat, S])
        lam_a = lam_hat - eps * S
        x2f = min(y / lam_hat + eps * S * db / lam_a, l)
        # the same few IEEE operations: a couple of ulp at most
        np.testing.assert_allclose(got, [x2f, lam_a], rtol=8 * ULP, atol=0.0)


def test_flux_position_projects_at_l():
    blk = FluxPosition(0.01, 5e-5, -5e-4)
    # y / lam_hat above l (ball at or above the magnet, or the wrong sign) returns l exactly
    for y in (-1e-5, 0.0, 3e-4):
        x2f, lam_a = _out(blk, 0.0, [y, 0.1, 0.2])
        assert x2f == -5e-4
        assert lam_a == pytest.approx(0.1 - 0.01 * 0.2, rel=1e-15)
    # just below l it passes unprojected
    assert _out(blk, 0.0, [-6e-4 * 0.1, 0.1, 0.0])[0] == pytest.approx(-6e-4, rel=1e-14)


def test_ripple_correction_is_its_derivation():
    # The probing flux ripple eps S (u carries s = eps S') adds the force ripple lam eps S / k; twice
    # integrated over m, with int int S = -(eps / 2 pi)^2 S, the position ripple is
    # -lam eps^3 S / (4 pi^2 k m); at lam^2 = 2 k m g that is -eps S db / lam with db = g eps^2 / (2 pi^2).
    for eps in (1 / 300, 0.01, 0.03):
        from_force = LAM**2 * eps**2 / (4 * math.pi**2 * P.k * P.m)
        assert ripple_correction(P.g, eps) == pytest.approx(from_force, rel=1e-12)
        assert ripple_correction(P.g, eps) == pytest.approx(P.g * eps**2 / (2 * math.pi**2), rel=1e-15)
    assert T.db(P.g) == ripple_correction(P.g, T.eps)
    assert T.with_(ripple=False).db(P.g) == 0.0


def _open_loop_ripple_run(t_periods: int):
    """The plant under a constant voltage + probing, started on its averaged equilibrium, with two x2f.

    Exact flux (``lam_hat = ball.lam``), so ``y / lam_hat = q - c`` exactly and x2f differs from the true
    position only by the correction. Initial state chosen so the averaged motion starts at rest:
    lambda(0) = lam_b + eps S(0) with lam_b^2 + eps^2 <S^2> = 2 k m g (the mean force balances gravity),
    q(0) = -eps S(0) db / lam_b (the ball's own ripple at t = 0), p(0) = 0 (the momentum ripple is
    proportional to int S, zero at t = 0); the voltage R i of the averaged current.
    """
    A0, eps = T.A0, T.eps
    db = ripple_correction(P.g, eps)
    lam_b = math.sqrt(LAM**2 - eps**2 * A0**2 / (8 * math.pi**2))
    S0 = -A0 / (2 * math.pi)
    d = Diagram()
    d.add("ball", LevitatedBall(P, (lam_b + eps * S0, -eps * S0 * db / lam_b, 0.0)))
    d.add("probe", ProbingSignal(A0, eps))
    d.add("u0", Constant(P.R * lam_b * P.c / P.k))
    d.add("u", Sum("++"))
    d.add("y", Gain(-P.k))
    d.add("pos", FluxPosition(eps, db, T.l))
    d.add("raw", FluxPosition(eps, 0.0, T.l))
    d.connect("u0.y", "u.u1")
    d.connect("probe.s", "u.u2")
    d.connect("u.y", "ball.u")
    d.connect("ball.i", "y.u")
    d.connect("y.y", "pos.y", "raw.y")
    d.connect("ball.lam", "pos.lam_hat", "raw.lam_hat")
    d.connect("probe.S", "pos.S", "raw.S")
    dt = eps / 400
    res = simulate(d, t_periods * eps, dt, record=["pos.x2f", "raw.x2f", "ball.q"], engine="interpreted")
    return res, lam_b, db


def _ripple_fit(t, x, eps):
    """Least squares x ~ cubic trend + (a, b) at the probing frequency + the second harmonic: (a, b)."""
    w = 2 * np.pi / eps
    tt = t / t[-1]
    M = np.column_stack([np.ones_like(t), tt, tt**2, tt**3] + [f(k * w * t) for k in (1, 2) for f in (np.cos, np.sin)])
    c, *_ = np.linalg.lstsq(M, x, rcond=None)
    return c[4], c[5]


def test_flux_position_ripple_correction_removes_the_balls_own_ripple():
    n = 5
    res, lam_b, db = _open_loop_ripple_run(n)
    eps, A0 = T.eps, T.A0
    m = res.t < n * eps - 1e-9  # whole periods
    t = res.t[m]
    # without the correction x2f is q - c, whose ripple -eps S db / lam = +(eps A0 db / (2 pi lam)) cos(w t)
    expected = eps * A0 * db / (2 * math.pi * lam_b)  # 3.8 um
    a_raw, b_raw = _ripple_fit(t, res["raw.x2f"][m], eps)
    a_cor, b_cor = _ripple_fit(t, res["pos.x2f"][m], eps)
    # The neglected terms: the resistive drop shifts the flux ripple by (R c / k) / w = 0.3 % in quadrature
    # (b), the open-loop drift (unstable pole ~19 /s) is absorbed by the cubic trend, and lam differs from
    # lam* by O(eps^2); 2 % leaves room for all of them (measured: 0.3 %).
    assert a_raw == pytest.approx(expected, rel=0.02)
    assert abs(b_raw) < 0.02 * expected
    # with db the in-phase ripple is gone to the same second-order residue (measured 0.3 % of it)
    assert abs(a_cor) < 0.02 * expected
    # the quadrature part is not db's business: the same in both
    assert b_cor == pytest.approx(b_raw, rel=1e-3, abs=1e-3 * expected)
    assert abs(res["ball.q"][-1]) < 0.1e-3  # the plant stayed near its start: a short open-loop run


# -- FluxErrorGain and the error regressand ----------------------------------------------------


def test_flux_error_gain_kernel_is_its_formula():
    eps, l = 0.01, -5e-4
    blk = FluxErrorGain(eps, l)
    rng = np.random.default_rng(7)
    for _ in range(200):
        e, lam_hat, x2f = rng.uniform(-1e-5, 1e-5), rng.uniform(0.05, 0.2), rng.uniform(-8e-3, -6e-4)
        np.testing.assert_allclose(_out(blk, 0.0, [e, lam_hat, x2f]), [lam_hat / x2f * e / eps], rtol=8 * ULP)
    # x2f above l is projected again: the division never meets zero
    for x2f in (0.0, -1e-4, 2e-3):
        assert _out(blk, 0.0, [1e-6, 0.1, x2f])[0] == pytest.approx(0.1 / l * 1e-6 / eps, rel=1e-14)


def _synthetic_flux(t, u, p, y):
    # u = S; p = (eps, L, X, db, delta): lam = L + eps S, x2 = X - eps S db / L (the ball's own ripple),
    # y = lam x2, lam_hat = lam + delta (the observer integrates the same u: a constant flux error)
    w = p[0] * u[0]
    lam = p[1] + w
    y[0] = lam * (p[2] - w * p[3] / p[1])
    y[1] = lam + p[4]


def _error_pipeline(d: Diagram, n: str, delta: float) -> None:
    """Synthetic y, lam_hat -> FluxPosition -> E = lam_a (H_d - Z_2d)[x2f] -> gradient e -> lt."""
    d.add(
        n + "sig",
        Function(
            _synthetic_flux,
            inputs=1,
            outputs=2,
            params={"eps": T.eps, "L": LAM, "X": -P.c, "db": T.db(P.g), "delta": delta},
        ),
    )
    d.add(n + "pos", FluxPosition(T.eps, T.db(P.g), T.l))
    d.add(n + "x_delay", Delay(T.d))
    d.add(n + "x_wzoh", WZOH(2 * T.d))
    d.add(n + "dX", Sum("+-"))
    d.add(n + "E", Product(2))
    d.add(n + "e", GradientEstimator(T.gamma, 0.0, start=T.t_start))
    d.add(n + "lt", FluxErrorGain(T.eps, T.l))
    d.connect("probe.S", n + "sig.u", n + "pos.S")
    d.connect(n + "sig.y1", n + "pos.y")
    d.connect(n + "sig.y2", n + "pos.lam_hat", n + "lt.lam_hat")
    d.connect(n + "pos.x2f", n + "x_delay.u", n + "x_wzoh.u", n + "lt.x2f")
    d.connect(n + "x_delay.y", n + "dX.u1")
    d.connect(n + "x_wzoh.y", n + "dX.u2")
    d.connect(n + "pos.lam_a", n + "E.u1")
    d.connect(n + "dX.y", n + "E.u2")
    d.connect(n + "E.y", n + "e.Y")
    d.connect("probe_d.S", n + "e.phi")
    d.connect(n + "e.theta", n + "lt.e")


def test_error_regressand_gives_the_flux_error_on_synthetic_signals():
    # With lam_hat = lam + delta: y / lam_hat = x2 lam / (lam + delta), whose ripple in w = eps S is
    # X delta w / (L + delta)^2 (the ball's own ripple cancels against db exactly, lam_a = L + delta).
    # Z_2d averages two whole periods, so E = lam_a (c1 S(t-d) + c2 (S^2 - <S^2>)) and the gradient
    # estimator (rate gamma <S^2> = 100 /s) converges to lam_a eps c1 = eps X delta / (L + delta); the
    # period average of lt = (lam_hat / x2f) e / eps is then delta (1 + delta / L).
    deltas = (0.0, 0.01 * LAM, -0.02 * LAM)
    d = Diagram()
    d.add("probe", ProbingSignal(T.A0, T.eps))
    d.add("probe_d", ProbingSignal(T.A0, T.eps, delay=T.d))
    for j, delta in enumerate(deltas):
        _error_pipeline(d, f"c{j}", delta)
    t_end = 0.3  # the estimator starts at 2d = 0.02 s: 28 time constants later
    res = simulate(d, t_end, 1e-4, record=[f"c{j}lt.lt" for j in range(3)], engine="interpreted")
    m = res.t >= t_end - 5 * T.eps - 1e-9  # the last five whole periods
    assert m.sum() == 501
    m[-1] = False
    lt0 = res["c0lt.lt"]
    # no flux error: x2f is constant, E = 0, lt = 0 up to rounding (1e-17 Wb measured)
    assert np.max(np.abs(lt0)) < 1e-12 * LAM
    for j, delta in enumerate(deltas[1:], start=1):
        lt = res[f"c{j}lt.lt"][m].mean()
        # neglected: O(<(eps S)^2> / L^2) = 0.3 % and the correlation of e's ripple with lam_hat / x2f's
        # (measured 0.45 % together); 1 % of delta
        assert lt == pytest.approx(delta * (1 + delta / LAM), rel=0.01)
        # to first order lt is the flux error itself (the delta / L = 1-2 % term on top)
        assert lt == pytest.approx(delta, rel=0.03)


def _ripple_factor() -> complex:
    """How the state-feedback loop shapes the flux ripple at the probing frequency.

    The controller sees the true lambda, q, p (ripples included) and cancels R i, so the ripple r obeys
    r' = s - k1 r - k2 q_r - k3 p_r - ki xi_r with p_r' = (lam* / k) r, q_r' = p_r / m: r = H eps S with
    H = jw / (jw + k1 + k3 a / jw + k2 a b / (jw)^2 + ki a b / (jw)^3), a = lam* / k, b = 1 / m.
    """
    g = integral_gains(P)
    s = 2j * np.pi / T.eps
    a, b = LAM / P.k, 1 / P.m
    return s / (s + g["k1"] + g["k3"] * a / s + g["k2"] * a * b / s**2 + g["ki"] * a * b / s**3)


@pytest.fixture(scope="module")
def flux_error_run():
    """SensorlessObserver watching a state-feedback loop (true states to the controller), 5 % flux error."""
    loop = sensorless_loop("state-feedback", tuning=T.with_(lam0=1.05 * LAM))
    assert isinstance(loop.blocks["obs"], SensorlessObserver)
    # 1 s, the reference held at 0 throughout (the default pulse steps at 1 s)
    return loop.run(1.0, 1e-4, record=["lam", "lam_hat", "lt", "R_hat"], engine="interpreted")


def test_flux_error_signal_tracks_the_flux_error_on_the_plant(flux_error_run):
    res = flux_error_run
    t, err, lt = res.t, res["lam_hat"] - res["lam"], res["lt"]
    n = round(T.d / 1e-4)
    errd = np.concatenate([np.full(n, np.nan), err[:-n]])  # lam_hat - lam delayed by d
    H = _ripple_factor()  # 0.925 + 0.337j with the default gains
    # The loop's feedback on the ripple (the controller here sees the true, rippling states) changes the
    # in-phase flux ripple to Re H eps S, so (i) the gain of lt is Re H (-7.5 %) and (ii) the ball's own
    # ripple is Re H times what db removes: the remainder reads as a flux error
    # bias = (1 - Re H) db lam* / (|x2| Re H) (x2 = -c at q = 0), about -8e-5 Wb here.
    bias = -(1 - H.real) * T.db(P.g) * LAM / (P.c * H.real)
    assert -1.5e-4 < bias < -0.3e-4
    # (iii) the estimator lags (rate 100 /s) an error decaying at up to L0 / 2 = 10 /s: up to ~15 %
    # more, of opposite sign to (i). 25 % of the error plus twice the bias bounds it, once the estimator
    # converged (it starts at 2d = 0.02 s; 4 of its time constants later).
    m = t >= 0.06
    assert np.all(np.abs(lt[m] - errd[m]) <= 0.25 * np.abs(errd[m]) + 2 * abs(bias))
    # once the error is gone, lt sits at the derived bias (whole periods averaged); 50 %: the bias is
    # itself a first-order estimate of a second-order term
    late = (t >= 0.5) & (t < 1.0 - 1e-9)
    assert np.mean(lt[late] - errd[late]) == pytest.approx(bias, rel=0.5)


def test_flux_and_resistance_errors_decay_on_the_plant(flux_error_run):
    res = flux_error_run
    t, err = res.t, res["lam_hat"] - res["lam"]
    err0 = 0.05 * LAM
    assert err[0] == pytest.approx(err0, rel=1e-12)
    late = t >= 0.5
    # The error pair has its double pole at -L(t)/2 (-10 /s at first, L(0.5) = 8 /s); what stays is the
    # bias of the test above (~8e-5 Wb = 1.6 % of err0): 5 % of err0 and of the initial R error.
    assert np.max(np.abs(err[late])) < 0.05 * err0
    assert np.max(np.abs(res["R_hat"][late] - P.R)) < 0.05 * abs(T.R0 - P.R)
    # without the error feedback nothing would pull it back: the flux observer alone integrates
    # (R_hat - R) y / k, so the R error would make the flux error grow (first 20 ms, before the
    # estimator starts: it did)
    assert abs(err[round(0.02 / 1e-4)]) > err0


# -- AdaptiveFlux ------------------------------------------------------------------------------


def test_adaptive_flux_derivative_is_its_formula():
    blk = AdaptiveFlux(P, lam0=0.1, R0=2.0)
    assert blk.state_names == ("lam_hat", "R_hat") and np.array_equal(blk.x0, [0.1, 2.0])
    rng = np.random.default_rng(3)
    for _ in range(100):
        x = [rng.uniform(0.05, 0.15), rng.uniform(1.0, 4.0)]
        u = [rng.uniform(-5, 5), rng.uniform(-1e-3, 0.0), rng.uniform(-1, 1), rng.uniform(-100, 100)]
        yk = u[1] / P.k
        expected = [x[1] * yk + u[0] - u[2], -yk * u[3]]
        np.testing.assert_allclose(_deriv(blk, 0.0, u, x), expected, rtol=8 * ULP, atol=1e-15)
        np.testing.assert_array_equal(_out(blk, 0.0, u, x), x)
    assert not np.any(blk.feedthrough)  # outputs are the states: no algebraic loop through lt


L_GAIN = 20.0
I_STAR = 0.08


@pytest.fixture(scope="module")
def lyapunov_run():
    """The plant held by integral state feedback on true states (probing on), AdaptiveFlux fed u and
    y = -k i with lt the exact flux error lam_hat - lambda through constant gains L and rho."""
    rho = L_GAIN**2 / (4 * I_STAR**2)
    g = integral_gains(P)
    d = Diagram()
    d.add("ball", LevitatedBall(P))
    d.add("ctrl", IntegralStateFeedback(P, g["k1"], g["k2"], g["k3"], g["ki"]))
    d.add("R", Constant(P.R))
    d.add("ref", pulse_reference(delay=0.1, period=0.4))  # keeps i, hence y, moving
    d.add("probe", ProbingSignal(T.A0, T.eps))
    d.add("u", Sum("++"))
    d.add("y", Gain(-P.k))
    d.add("flux", AdaptiveFlux(P, lam0=1.05 * LAM, R0=2.0))
    d.add("lt", Sum("+-"))
    d.add("Llt", Gain(L_GAIN))
    d.add("rlt", Gain(rho))
    for s in ("lam", "q", "p", "i"):
        d.connect(f"ball.{s}", f"ctrl.{s}")
    d.connect("R.y", "ctrl.R")
    d.connect("ref.y", "ctrl.q_ref")
    d.connect("ctrl.u", "u.u1")
    d.connect("probe.s", "u.u2")
    d.connect("u.y", "ball.u", "flux.u")
    d.connect("ball.i", "y.u")
    d.connect("y.y", "flux.y")
    d.connect("flux.lam_hat", "lt.u1")
    d.connect("ball.lam", "lt.u2")
    d.connect("lt.y", "Llt.u", "rlt.u")
    d.connect("Llt.y", "flux.Llt")
    d.connect("rlt.y", "flux.rlt")
    dt = 1e-4
    res = simulate(d, 0.5, dt, record=["flux.lam_hat", "flux.R_hat", "ball.lam", "ball.i"], engine="interpreted")
    return res, rho, dt


def test_adaptive_flux_lyapunov_identity(lyapunov_run):
    res, rho, dt = lyapunov_run
    e = res["flux.lam_hat"] - res["ball.lam"]
    r = res["flux.R_hat"] - P.R
    V = e**2 / 2 + r**2 / (2 * rho)
    # e' = r y / k - L e, r' = -rho (y / k) e: V' = e r y / k - L e^2 - r y e / k = -L e^2 whatever y(t)
    dV = (V[2:] - V[:-2]) / (2 * dt)
    rate = -L_GAIN * e[1:-1] ** 2
    # central differences err by dt^2 V''' / 6; V moves with y's probing ripple (w = 628 /s), so
    # (w dt)^2 / 6 = 7e-4 relative at most; 1e-2 of the largest rate leaves room (measured 2e-6)
    assert np.max(np.abs(dV - rate)) < 1e-2 * np.max(np.abs(rate))
    # V never increases (beyond rk4's truncation, 1e-12 of V0) and it decays a lot in 0.5 s
    assert np.all(np.diff(V) <= 1e-12 * V[0])
    assert V[-1] < 0.01 * V[0]
    # the current really moved (the pulse reference and the probing), so y(t) was not a constant
    assert np.ptp(res["ball.i"]) > 0.005


def test_adaptive_flux_linearized_pair_is_critically_damped_at_the_design_gain():
    blk = AdaptiveFlux(P, lam0=LAM, R0=P.R)
    lam, i = LAM, I_STAR
    y, u = -P.k * i, 1.3  # any operating point: the error equations do not involve u or lam

    def f(z, L, rho):
        e, r = z
        dx = _deriv(blk, 0.0, [u, y, L * e, rho * e], [lam + e, P.R + r])
        return np.array([dx[0] - (P.R * y / P.k + u), dx[1]])  # minus lambda' = R y / k + u

    for L in (1.0, 20.0):
        rho = L**2 / (4 * i**2)
        h = 1e-6
        J = np.column_stack([(f(h * col, L, rho) - f(-h * col, L, rho)) / (2 * h) for col in np.eye(2)])
        # the pair is linear, so J is [[-L, -i], [rho i, 0]] up to rounding
        np.testing.assert_allclose(J, [[-L, -i], [rho * i, 0.0]], rtol=1e-8, atol=1e-9 * rho * i)
        # s^2 + L s + rho i^2 = (s + L / 2)^2
        np.testing.assert_allclose(np.poly(J), [1.0, L, L**2 / 4], rtol=1e-8)
        # a double root moves by the square root of the perturbation: J's differencing error (~1e-10
        # relative, rounding / h) splits it by ~1e-5; 1e-4 is far below L / 2
        np.testing.assert_allclose(np.linalg.eigvals(J), [-L / 2, -L / 2], rtol=1e-4)
        # a larger rho splits it into a complex pair, a smaller one into two real poles
        assert np.all(np.abs(np.linalg.eigvals(np.array([[-L, -i], [4 * rho * i, 0.0]])).imag) > 0)
        assert np.all(np.linalg.eigvals(np.array([[-L, -i], [rho * i / 4, 0.0]])).imag == 0)
    assert T.rho0 == pytest.approx(T.L0**2 / (4 * T.i_star**2)) and T.rho1 == pytest.approx(T.L1**2 / (4 * T.i_star**2))


# -- ScheduledGain and TimeSwitch --------------------------------------------------------------


def test_scheduled_gain_moves_from_initial_to_final():
    initial, final, tau = 20.0, 1.0, 0.5
    blk = ScheduledGain(initial, final, tau, size=3)
    u = np.array([2.0, -0.5, 0.0])
    np.testing.assert_allclose(_out(blk, 0.0, u), initial * u, rtol=1e-15)
    np.testing.assert_allclose(_out(blk, tau, u), (final + (initial - final) / math.e) * u, rtol=1e-14)
    np.testing.assert_allclose(_out(blk, 3 * tau, u), (final + (initial - final) * math.exp(-3)) * u, rtol=1e-14)
    np.testing.assert_array_equal(_out(blk, 1e3 * tau, u), final * u)  # exp(-2000) underflows to 0
    # monotone in between, and a rising schedule works too
    g = [_out(blk, t, [1.0, 0, 0])[0] for t in np.linspace(0, 5 * tau, 50)]
    assert np.all(np.diff(g) < 0)
    up = ScheduledGain(-1.0, 3.0, 0.1)
    assert _out(up, 0.0, [1.0])[0] == -1.0 and _out(up, 10.0, [1.0])[0] == 3.0


def test_time_switch_before_at_and_after():
    time = 0.7
    sw = TimeSwitch(time, size=2)
    u = [1.0, 2.0, -3.0, -4.0]  # u1 = (1, 2), u2 = (-3, -4)
    assert list(_out(sw, 0.0, u)) == [1.0, 2.0]
    assert list(_out(sw, time - 1e-6, u)) == [1.0, 2.0]  # a microsecond early is early
    assert list(_out(sw, time, u)) == [-3.0, -4.0]
    # a time that is the switching time up to rounding (k dt computed in floating point) counts as reached
    assert list(_out(sw, time - 1e-13, u)) == [-3.0, -4.0]
    assert list(_out(sw, 100.0, u)) == [-3.0, -4.0]
    assert list(_out(TimeSwitch(0.0), 0.0, [5.0, 6.0])) == [6.0]


def test_time_switch_in_a_run_switches_at_the_step_whose_time_rounds_below():
    # find a step k with k dt < round(k dt) in floating point: the switch must still happen at step k
    dt = 0.3
    k = next(k for k in range(1, 100) if k * dt < float(f"{k * dt:.12g}"))  # 3 * 0.3 = 0.8999999999999999
    time = float(f"{k * dt:.12g}")
    d = Diagram()
    d.add("a", Constant(-1.0))
    d.add("b", Constant(1.0))
    d.add("sw", TimeSwitch(time))
    d.connect("a.y", "sw.u1")
    d.connect("b.y", "sw.u2")
    y = simulate(d, (k + 3) * dt, dt, record=["sw.y"], engine="interpreted")["sw.y"]
    assert np.all(y[:k] == -1.0) and np.all(y[k:] == 1.0)


# -- IntegralStateFeedback ---------------------------------------------------------------------


def test_integral_state_feedback_output_and_integral():
    k1, k2, k3, ki = 220.0, 3401.0, 1119.0, 45349.0
    blk = IntegralStateFeedback(P, k1, k2, k3, ki, xi0=1e-6)
    assert blk.x0[0] == 1e-6 and blk.state_names == ("xi",)
    rng = np.random.default_rng(11)
    for _ in range(100):
        lam, q, p, i, R, q_ref = LAM + rng.normal(0, 0.01), rng.normal(0, 1e-3), rng.normal(0, 0.01), 0.08, 2.5, -1e-3
        xi = rng.normal(0, 1e-5)
        u = [lam, q, p, i, R, q_ref]
        expected = R * i - k1 * (lam - LAM) - k2 * (q - q_ref) - k3 * p - ki * xi
        # a sum of terms up to ~3 V cancelling to ~1e-2 V: absolute rounding of the largest terms
        np.testing.assert_allclose(_out(blk, 0.0, u, [xi]), [expected], rtol=0, atol=1e-13)
        np.testing.assert_allclose(_deriv(blk, 0.0, u, [xi]), [q - q_ref], rtol=1e-15)
    # ki = 0 is allowed (no integral action): xi then does not act
    blk0 = IntegralStateFeedback(P, k1, k2, k3, 0.0)
    assert _out(blk0, 0.0, [LAM, 0, 0, 0.08, 2.5, 0], [123.0])[0] == pytest.approx(2.5 * 0.08, rel=1e-15)


def _closed_form_gains(poles):
    # With exact states and R i cancelled: lam' = v, q' = p / m, p' = a (lam - lam*), xi' = q - q_ref
    # (a = lam* / k, b = 1 / m). Chaining xi = x4: q = x4', p = x4'' / b, lam = x4''' / (a b), so
    # v = x4'''' / (a b) and u = -k1 .. - ki xi gives s^4 + k1 s^3 + k3 a s^2 + k2 a b s + ki a b.
    a, b = LAM / P.k, 1 / P.m
    c = np.real(np.poly(poles))  # 1, c1, c2, c3, c4
    return {"k1": c[1], "k3": c[2] / a, "k2": c[3] / (a * b), "ki": c[4] / (a * b)}


def test_integral_gains_place_the_averaged_poles():
    g = integral_gains(P)
    ref = _closed_form_gains(POLES)
    for name in ("k1", "k2", "k3", "ki"):
        assert g[name] == pytest.approx(ref[name], rel=1e-9)
    # the rounded numbers, to one unit
    for name, value in (("k1", 220), ("k2", 3401), ("k3", 1119), ("ki", 45349)):
        assert abs(g[name] - value) <= 1.0
    # A - B K of averaged_plant: its characteristic polynomial is prod(s - p_i) (a triple root is
    # ill-conditioned as eigenvalues, so compare coefficients)
    A, B = averaged_plant(P)
    K = np.array([[g["k1"], g["k2"], g["k3"], g["ki"]]])
    np.testing.assert_allclose(np.poly(A - B @ K), np.poly(POLES), rtol=1e-9)
    # and control.acker on the same model returns the same K
    np.testing.assert_allclose(np.ravel(control.acker(A, B, POLES)), K.ravel(), rtol=1e-9)
    # without integral action: three poles, ki = 0
    g3 = integral_gains(P, POLES_NO_INTEGRAL, integral=False)
    A3, B3 = averaged_plant(P, integral=False)
    assert g3["ki"] == 0.0 and A3.shape == (3, 3)
    np.testing.assert_allclose(
        np.poly(A3 - B3 @ np.array([[g3["k1"], g3["k2"], g3["k3"]]])), np.poly(POLES_NO_INTEGRAL), rtol=1e-9
    )
    with pytest.raises(ValueError, match="integral_gains: 4 poles needed"):
        integral_gains(P, POLES_NO_INTEGRAL)


def test_integral_state_feedback_on_the_true_plant_has_the_placed_poles():
    # Linearize the nonlinear plant (blocks.LevitatedBall's kernels, which model R i and lambda^2 / 2k)
    # closed by the controller block, by central differences, at levitation for two reference levels.
    g = integral_gains(P)
    ball = LevitatedBall(P)
    ctrl = IntegralStateFeedback(P, g["k1"], g["k2"], g["k3"], g["ki"])

    def f(z, q_ref):
        lam, q, p, xi = z
        xb = np.array([lam, q - P.c, p])  # the block's state is (lambda, q - c, p)
        yb = _out(ball, 0.0, [0.0], xb)
        i = yb[3]
        u = _out(ctrl, 0.0, [lam, q, p, i, P.R, q_ref], [xi])
        return np.concatenate([_deriv(ball, 0.0, u, xb), _deriv(ctrl, 0.0, [lam, q, p, i, P.R, q_ref], [xi])])

    for q_ref in (0.0, -1e-3):
        z0 = np.array([LAM, q_ref, 0.0, 0.0])
        np.testing.assert_allclose(f(z0, q_ref), 0.0, atol=1e-12)  # an equilibrium
        h = np.array([1e-6, 1e-7, 1e-6, 1e-9])
        J = np.column_stack([(f(z0 + hj, q_ref) - f(z0 - hj, q_ref)) / (2 * hj[j]) for j, hj in enumerate(np.diag(h))])
        # the force is quadratic and R i cancels exactly, so central differences are exact to rounding
        np.testing.assert_allclose(np.poly(J), np.poly(POLES), rtol=1e-6)


# -- KKL momentum observer: the known mean force -------------------------------------------------


def test_kkl_force_adds_exactly_to_the_z_derivative():
    f = T.force(P.k)
    # eps^2 <S^2> / 2k: the mean of (lam_a + eps S)^2 / 2k minus lam_a^2 / 2k
    assert f == pytest.approx(T.eps**2 * T.A0**2 / (8 * math.pi**2) / (2 * P.k), rel=1e-15)
    plain = KKLMomentumObserver(P, 30.0, z0=0.1)
    forced = KKLMomentumObserver(P, 30.0, z0=0.1, force=f)
    rng = np.random.default_rng(5)
    for _ in range(50):
        x, u = [rng.normal(0, 0.1)], [LAM + rng.normal(0, 0.01), rng.uniform(-6e-3, -1e-3)]
        d0, d1 = _deriv(plain, 0.0, u, x)[0], _deriv(forced, 0.0, u, x)[0]
        # rounding of a sum of terms ~ m g = 0.83 N
        assert d1 - d0 == pytest.approx(f, abs=16 * ULP * P.m * P.g)
        np.testing.assert_array_equal(_out(plain, 0.0, u, x), _out(forced, 0.0, u, x))
    assert KKLMomentumObserver(P, 30.0).param("force") == 0.0


# -- bad input ---------------------------------------------------------------------------------


def test_constructors_reject_bad_parameters_by_name():
    cases = [
        (lambda: FluxPosition(0.0, 5e-5, -5e-4), ValueError, "FluxPosition: parameter eps must be > 0"),
        (lambda: FluxPosition(0.01, 5e-5, 0.0), ValueError, "FluxPosition: parameter l must be < 0"),
        (lambda: FluxPosition(0.01, 5e-5, 1e-3), ValueError, "FluxPosition: parameter l must be < 0"),
        (lambda: FluxPosition(0.01, math.nan, -5e-4), ValueError, "FluxPosition: parameter db must be finite"),
        (lambda: FluxErrorGain(-0.01, -5e-4), ValueError, "FluxErrorGain: parameter eps must be > 0"),
        (lambda: FluxErrorGain(0.01, 0.0), ValueError, "FluxErrorGain: parameter l must be < 0"),
        (lambda: AdaptiveFlux(P, lam0=math.inf, R0=2.0), ValueError, "AdaptiveFlux: parameter lam0 must be finite"),
        (lambda: AdaptiveFlux(P, lam0=0.1, R0="x"), TypeError, "AdaptiveFlux: parameter R0 must be a real number"),
        (lambda: AdaptiveFlux("params", 0.1, 2.0), TypeError, "AdaptiveFlux"),
        (lambda: ripple_correction(9.81, 0.0), ValueError, "ripple_correction: parameter eps must be > 0"),
        (lambda: ripple_correction(-9.81, 0.01), ValueError, "ripple_correction: parameter g must be > 0"),
        (lambda: ScheduledGain(20.0, 1.0, tau=-0.5), ValueError, "ScheduledGain: parameter tau must be > 0"),
        (lambda: ScheduledGain(20.0, 1.0, tau=0.0), ValueError, "ScheduledGain: parameter tau must be > 0"),
        (
            lambda: ScheduledGain(20.0, 1.0, 0.5, size=0),
            ValueError,
            "ScheduledGain: parameter size must be a positive integer",
        ),
        (lambda: ScheduledGain(math.nan, 1.0, 0.5), ValueError, "ScheduledGain: parameter initial must be finite"),
        (lambda: TimeSwitch(-1.0), ValueError, "TimeSwitch: parameter time must be >= 0"),
        (lambda: TimeSwitch(1.0, size=1.5), ValueError, "TimeSwitch: parameter size must be a positive integer"),
        (
            lambda: IntegralStateFeedback(P, 1, 1, 1, ki=-1.0),
            ValueError,
            "IntegralStateFeedback: parameter ki must be >= 0",
        ),
        (
            lambda: IntegralStateFeedback(P, math.nan, 1, 1, 1),
            ValueError,
            "IntegralStateFeedback: parameter k1 must be finite",
        ),
        (
            lambda: KKLMomentumObserver(P, 30.0, force=math.inf),
            ValueError,
            "KKLMomentumObserver: parameter force must be finite",
        ),
    ]
    for build, exc, message in cases:
        with pytest.raises(exc, match=message):
            build()


def test_sensorless_tuning_rejects_bad_values_by_name():
    with pytest.raises(
        ValueError, match=r"SensorlessTuning: position must be one of \('flux', 'demod'\), got 'kalman'"
    ):
        SensorlessTuning(position="kalman")
    for n in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="SensorlessTuning: parameter n must be a positive integer"):
            SensorlessTuning(n=n)
    with pytest.raises(ValueError, match="SensorlessTuning: parameter l must be < 0"):
        T.with_(l=1e-4)
    with pytest.raises(ValueError, match="SensorlessTuning: parameter tau must be > 0"):
        T.with_(tau=0.0)
    with pytest.raises(ValueError, match="SensorlessTuning: parameter lam0 must be > 0"):
        T.with_(lam0=-0.1)
    with pytest.raises(ValueError, match="SensorlessTuning: parameter start must be >= 0"):
        T.with_(start=-1.0)
    # the design values, and what follows from them
    assert (T.A0, T.eps, T.n, T.rate, T.L0, T.L1, T.tau, T.i_star, T.gamma_p, T.R0) == (
        5.0,
        0.01,
        1,
        100.0,
        20.0,
        1.0,
        0.5,
        0.08,
        30.0,
        2.0,
    )
    assert T.gamma * T.A0**2 / (8 * math.pi**2) == pytest.approx(100.0, rel=1e-14)
    assert T.d == T.eps and T.t_start == 2 * T.d
