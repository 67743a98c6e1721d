"""The levitated-ball plant: equilibrium, Jacobian, output identity, guard, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from blocks import Constant, Sine, Sum
from blocks.maglev import EXPERIMENT_PARAMS, SIMULATION_PARAMS, BallParams, LevitatedBall
from systems import Diagram, SimulationError, simulate

P = SIMULATION_PARAMS


def _f(ball: LevitatedBall, x, u) -> np.ndarray:
    return ball.evaluate(0.0, x, [u])[1]


def _outputs(ball: LevitatedBall, x) -> np.ndarray:
    return ball.evaluate(0.0, x)[0]


def test_table_one_presets():
    # Table I, both columns; k is printed in uH m.
    assert (P.m, P.g, P.R, P.c, P.k) == (0.0844, 9.81, 2.52, 0.005, 6404.2e-6)
    E = EXPERIMENT_PARAMS
    assert (E.m, E.g, E.R, E.c, E.k) == (0.0844, 9.81, 10.615, 0.0079, 49950e-6)


def test_levitation_flux_gives_zero_acceleration_at_any_position():
    ball = LevitatedBall(P)
    lam = math.sqrt(2 * P.k * P.m * P.g)
    for q in (-0.003, 0.0, 0.004):
        i = P.current_eq(q)
        # u = R i holds the flux: with x2 = q - c, (R/k) x1 x2 = -R i.
        dx = _f(ball, [lam, q - P.c, 0.0], P.R * i)
        # Force balance lam^2/2k = m g is exact up to rounding of m g ~ 0.83 N.
        assert abs(dx[2]) < 1e-14
        assert abs(dx[0]) < 1e-15 and dx[1] == 0.0


def test_finite_difference_jacobian_matches_analytic():
    ball = LevitatedBall(P)
    lam, x2, u = P.flux_eq, -P.c, P.R * P.current_eq(0.0)
    x = np.array([lam, x2, 0.0])
    J_fd = np.zeros((3, 3))
    for j in range(3):
        h = 1e-6 * max(1.0, abs(x[j])) if j != 1 else 1e-8
        e = np.zeros(3)
        e[j] = h
        J_fd[:, j] = (_f(ball, x + e, u) - _f(ball, x - e, u)) / (2 * h)
    R, k, m = P.R, P.k, P.m
    J = np.array([[R * x2 / k, R * lam / k, 0.0], [0.0, 0.0, 1.0 / m], [lam / k, 0.0, 0.0]])
    # Central differences on a quadratic vector field are exact up to rounding:
    # relative 1e-8 leaves room for the cancellation at step h.
    np.testing.assert_allclose(J_fd, J, rtol=1e-8, atol=1e-10)
    B = _f(ball, x, u + 1.0) - _f(ball, x, u)
    np.testing.assert_allclose(B, [1.0, 0.0, 0.0], atol=1e-14)


def test_output_identity_y_equals_x1_x2_equals_minus_k_i_along_a_trajectory():
    d = Diagram()
    d.add("ball", LevitatedBall(P))
    d.add("hold", Constant(P.R * P.current_eq(0.0)))
    d.add("wiggle", Sine(amplitude=0.05, frequency=20.0))
    d.add("u", Sum("++"))
    d.connect("hold.y", "u.u1")
    d.connect("wiggle.y", "u.u2")
    d.connect("u.y", "ball.u")
    res = simulate(d, 0.2, 1e-4, method="rk4")
    lam, q, i, y = res["ball.lam"], res["ball.q"], res["ball.i"], res["ball.y"]
    assert np.ptp(q) > 1e-5  # the ball does move: the identity is not checked at one point
    # Identities of eq. 1 and eq. 3, to rounding of products of order 5e-4.
    np.testing.assert_allclose(y, lam * (q - P.c), rtol=1e-12, atol=0)
    np.testing.assert_allclose(y, -P.k * i, rtol=1e-12, atol=0)
    np.testing.assert_allclose(lam, P.k * i / (P.c - q), rtol=1e-12)


def test_guard_stops_the_run_when_the_ball_reaches_the_magnet():
    u = 1.0  # V, well above the 0.2 V that holds the ball: it is pulled up
    d = Diagram()
    d.add("ball", LevitatedBall(P))
    d.add("v", Constant(u))
    d.connect("v.y", "ball.u")
    dt = 1e-4
    with pytest.raises(SimulationError) as err:
        simulate(d, 1.0, dt, method="rk4")
    msg = str(err.value)
    assert "ball" in msg and "reached the magnet" in msg and "q >= c" in msg and "t = " in msg
    assert err.value.block == "ball"

    # Independent event time from scipy: the guard fires at the first step at or after it.
    def f(t, x):
        return [(P.R / P.k) * x[0] * x[1] + u, x[2] / P.m, x[0] ** 2 / (2 * P.k) - P.m * P.g]

    def hit(t, x):
        return x[1]

    hit.terminal = True
    sol = solve_ivp(f, (0, 1), [P.flux_eq, -P.c, 0.0], events=hit, rtol=1e-10, atol=1e-12)
    t_hit = sol.t_events[0][0]
    assert t_hit - 1e-9 <= err.value.t <= t_hit + dt + 1e-9
    partial = err.value.result
    assert partial["ball.q"][-1] < P.c  # the partial result stops before the magnet


@pytest.mark.parametrize("name", ["m", "g", "R", "c", "k"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_ball_params_reject_non_positive_values(name, value):
    kw = P.as_dict()
    kw[name] = value
    with pytest.raises(ValueError, match=rf"BallParams: parameter {name} must be > 0, got {value}"):
        BallParams(**kw)


def test_initial_position_at_or_beyond_the_magnet_is_rejected():
    for q0 in (P.c, P.c + 1e-3):
        with pytest.raises(ValueError, match=r"LevitatedBall: initial position q0 = .* must be < c = 0.005 m"):
            LevitatedBall(P, x0=(P.flux_eq, q0, 0.0))
    with pytest.raises(ValueError, match=r"x0 = \(lambda0, q0, p0\) takes 3 values, got 2"):
        LevitatedBall(P, x0=(0.1, 0.0))
    with pytest.raises(TypeError, match="LevitatedBall: params must be a BallParams"):
        LevitatedBall({"m": 1.0})


def test_default_initial_state_is_the_papers():
    ball = LevitatedBall(P)
    # Section VI: (sqrt(2kmg), q = 0, p = 0), held as (lambda, q - c, p).
    np.testing.assert_allclose(ball.x0, [math.sqrt(2 * P.k * P.m * P.g), -P.c, 0.0], rtol=1e-15)
    y = _outputs(ball, ball.x0)
    np.testing.assert_allclose(y[:3], [P.flux_eq, 0.0, 0.0], atol=1e-18)
