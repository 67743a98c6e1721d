"""DiscreteObserver: its estimation error follows the error dynamics the gain places, exactly."""

from __future__ import annotations

import control
import numpy as np
import pytest

from blocks import DiscreteLTI, DiscreteObserver, Sine
from systems import Diagram, simulate

T = 0.01
# a lightly damped oscillator, sampled exactly (zoh), one input, one output (the position)
PLANT = control.c2d(control.ss([[0.0, 1.0], [-25.0, -0.4]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]]), T, "zoh")
A, B, C, D = (np.asarray(M) for M in (PLANT.A, PLANT.B, PLANT.C, PLANT.D))
X0 = np.array([0.02, -0.1])  # the plant's start; the observers start at zero


def _loop(obs: DiscreteObserver, engine: str):
    d = Diagram()
    d.add("u", Sine(amplitude=1.0, frequency=1.3))
    d.add("plant", DiscreteLTI(PLANT, T, x0=X0))
    d.add("plant_x", DiscreteLTI((A, B, np.eye(2), np.zeros((2, 1))), T, x0=X0))  # the same plant's state
    d.add("obs", obs)
    d.connect("u.y", "plant.u")
    d.connect("u.y", "plant_x.u")
    d.connect("u.y", "obs.u")
    d.connect("plant.y", "obs.y")
    res = simulate(d, t_final=0.5, dt=T, record=["obs.x_hat", "plant_x.y"], engine=engine)
    return res["obs.x_hat"] - res["plant_x.y"]


@pytest.mark.parametrize("engine", ["interpreted", "compiled"])
def test_predictor_error_is_the_placed_error_dynamics(engine):
    L = control.place(A.T, C.T, [0.5, 0.6]).T
    err = _loop(DiscreteObserver(PLANT, L, T), engine)
    F = A - L @ C
    expected = np.array([np.linalg.matrix_power(F, k) @ (-X0) for k in range(err.shape[0])])
    np.testing.assert_allclose(err, expected, rtol=0, atol=1e-12)
    assert np.sort(np.linalg.eigvals(F).real) == pytest.approx([0.5, 0.6], abs=1e-9)


@pytest.mark.parametrize("engine", ["interpreted", "compiled"])
def test_current_estimate_error_follows_a_minus_l_c_a(engine):
    # current form: e[k|k] = (I - L C) e[k|k-1], e[k+1|k] = A e[k|k]: so e[k|k] = (A - L C A)^k e[0|0]
    M = control.place(A.T, (C @ A).T, [0.3, 0.4]).T
    err = _loop(DiscreteObserver(PLANT, M, T, form="current"), engine)
    e00 = (np.eye(2) - M @ C) @ (-X0)
    F = A - M @ C @ A
    expected = np.array([np.linalg.matrix_power(F, k) @ e00 for k in range(err.shape[0])])
    np.testing.assert_allclose(err, expected, rtol=0, atol=1e-12)


def test_bad_input_names_the_parameter_and_what_is_valid():
    with pytest.raises(ValueError, match=r"L has shape \(1, 2\); .* so L is \(2, 1\)"):
        DiscreteObserver(PLANT, [[1.0, 2.0]], T)
    with pytest.raises(ValueError, match="form must be 'predictor' or 'current', got 'kalman'"):
        DiscreteObserver(PLANT, [[0.1], [0.1]], T, form="kalman")
    with pytest.raises(ValueError, match=r"sys.dt = 0.01 must equal sample_period = 0.02"):
        DiscreteObserver(PLANT, [[0.1], [0.1]], 0.02)
    with pytest.raises(ValueError, match=r"sys.dt = 0 must equal sample_period"):
        DiscreteObserver(control.ss(A, B, C, D), [[0.1], [0.1]], T)


def test_bridge_samples_plant_and_observer_to_the_separation_poles():
    from systems.bridge import to_control

    L = control.place(A.T, C.T, [0.5, 0.6]).T
    d = Diagram()
    d.add("plant", DiscreteLTI(PLANT, T))
    d.add("obs", DiscreteObserver(PLANT, L, T))
    d.connect("plant.y", "obs.y")
    d.expose_input("u", "plant.u", "obs.u")
    d.expose_output("x_hat", "obs.x_hat")
    sys = to_control(d)
    assert sys.dt == T
    poles = np.sort_complex(sys.poles())
    expected = np.sort_complex(np.concatenate([np.linalg.eigvals(A), [0.5, 0.6]]))
    np.testing.assert_allclose(poles, expected, atol=1e-9)
