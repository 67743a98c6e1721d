"""The levitated ball with its resistance as an input: a heating coil, checked against scipy.

``LevitatedBall(params, R_input=True)`` takes ``R`` from its second input; fed
:func:`systems.maglev.kalman_loop.heating_resistance` it is a coil whose resistance rises by
``rise`` with the time constant ``tau`` (the drift of study ``robustness``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from blocks import Constant
from blocks.maglev import SIMULATION_PARAMS, LevitatedBall
from systems import Diagram, simulate
from systems.maglev.kalman_loop import heating_resistance

P = SIMULATION_PARAMS
U0 = P.R * P.current_eq(0.0)  # the voltage that holds the ball at rest at q = 0 with R constant


def _ball(R_source=None) -> Diagram:
    d = Diagram()
    d.add("ball", LevitatedBall(P, R_input=R_source is not None))
    d.add("u", Constant(U0))
    d.connect("u.y", "ball.u")
    if R_source is not None:
        d.add("R", R_source)
        d.connect(f"R.{R_source.outputs[0].name}", "ball.R")
    return d


def test_the_default_ball_has_one_input_and_no_drift():
    assert [p.name for p in LevitatedBall(P).inputs] == ["u"]
    res = simulate(_ball(), 0.02, 1e-4, engine="interpreted", record=["ball.q", "ball.lam"])
    # at rest at the equilibrium: nothing moves (to round-off)
    assert np.max(np.abs(res["ball.q"])) < 1e-12
    assert np.max(np.abs(res["ball.lam"] - P.flux_eq)) < 1e-12


def test_a_constant_R_input_is_the_default_ball_bitwise():
    rec = ["ball.q", "ball.lam", "ball.p", "ball.i"]
    d0, d1 = _ball(), _ball(Constant(P.R))
    d0.blocks["u"] = d1.blocks["u"] = Constant(1.1 * U0)  # the ball rises: every state moves
    a = simulate(d0, 0.02, 1e-4, engine="interpreted", record=rec)
    b = simulate(d1, 0.02, 1e-4, engine="interpreted", record=rec)
    assert np.max(np.abs(a["ball.q"])) > 1e-6
    for name in rec:
        np.testing.assert_array_equal(a[name], b[name])


@pytest.mark.parametrize(("rise", "tau"), [(0.3, 0.02), (0.6, 0.05)])
def test_a_heating_coil_matches_scipy(rise: float, tau: float):
    """``x1' = (R(t) / k) x1 x2 + u``, ``R(t) = R (1 + rise (1 - exp(-t / tau)))``, integrated by scipy."""
    t_final, dt = 0.06, 1e-5
    res = simulate(
        _ball(heating_resistance(P.R, rise, tau)),
        t_final,
        dt,
        engine="interpreted",
        record=["ball.lam", "ball.q", "ball.p", "R.y"],
    )
    t = res.t
    R_t = P.R * (1.0 + rise * (1.0 - np.exp(-t / tau)))
    np.testing.assert_allclose(res["R.y"], R_t, rtol=1e-12)

    def rhs(t, x):
        R = P.R * (1.0 + rise * (1.0 - math.exp(-t / tau)))
        return [(R / P.k) * x[0] * x[1] + U0, x[2] / P.m, x[0] ** 2 / (2 * P.k) - P.m * P.g]

    ref = solve_ivp(rhs, (0.0, float(t[-1])), [P.flux_eq, -P.c, 0.0], t_eval=t, rtol=1e-11, atol=1e-14, method="DOP853")
    # the coil heats, the current drops, the flux too: the ball falls (millimetres within 60 ms)
    assert ref.y[1, -1] + P.c < -1e-4
    np.testing.assert_allclose(res["ball.lam"], ref.y[0], rtol=1e-8)
    np.testing.assert_allclose(res["ball.q"], ref.y[1] + P.c, atol=1e-10)
    np.testing.assert_allclose(res["ball.p"], ref.y[2], atol=1e-10)
    # the early flux loss, to first order in t: -(R(t) - R) i0 integrated
    i0 = P.current_eq(0.0)
    early = t <= 0.1 * tau
    loss = -P.R * rise * i0 * (t - tau * (1.0 - np.exp(-t / tau)))
    np.testing.assert_allclose(res["ball.lam"][early] - P.flux_eq, loss[early], rtol=0.05, atol=1e-12)
