"""Sampled-data models and loop margins against independent computations: c2d, hand-derived maps, simulation.

The loops are a DC motor ``1 / (0.01 s^2 + 0.1 s)`` behind a zero-order hold with a discrete
controller at Ts = 10 ms (the PI of the issue, a PID with a pole at z = 0), with and without a
transport delay. The reference for each is built outside the bridge: ``control.c2d`` of the plant,
a delay of whole samples as ``z^-n``, a delay of a fraction of a sample by hand.
"""

from __future__ import annotations

import math
import warnings

import control
import numpy as np
import pytest
import scipy.linalg

from blocks import LTI, Constant, Delay, DiscreteLTI, Function, Gain, LowPass, Sum, ZeroOrderHold
from systems import Diagram, DiagramError, simulate
from systems.bridge import ApproximationWarning, linearize, loop_transfer, margins, to_control

TS = 0.01
PLANT = control.tf([1.0], [0.01, 0.1, 0.0])
PI = control.tf([2.0, -1.9], [1.0, -1.0], TS)
_z = control.tf([1.0, 0.0], [1.0], TS)
PID = control.minreal(2.0 + 5.0 * TS * _z / (_z - 1) + 0.05 * (_z - 1) / (TS * _z), verbose=False)


def motor(ctrl=PI, delay: float | None = None) -> Diagram:
    """r -> (r - y) -> ctrl (discrete, held) -> [delay] -> plant -> y."""
    d = Diagram()
    d.add("err", Sum("+-"))
    d.add("ctrl", DiscreteLTI(ctrl, TS))
    d.add("plant", LTI(PLANT))
    d.connect("err.y", "ctrl.u")
    if delay is None:
        d.connect("ctrl.y", "plant.u")
    else:
        d.add("lag", Delay(delay))
        d.connect("ctrl.y", "lag.u")
        d.connect("lag.y", "plant.u")
    d.connect("plant.y", "err.u2")
    d.expose_input("r", "err.u1")
    d.expose_output("y", "plant.y")
    return d


def _margins_of(L) -> tuple[float, float]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # python-control's note that it falls back to its frd method
        gm, pm, *_ = control.stability_margins(L)
    return float(gm), float(pm)


def _hand_delayed_plant(delay: float):
    """The plant behind a hold and a delay of (n + f) Ts, discretized by hand: the flow split at f Ts.

    Over a period the input is u[k - n - 1] for the first f Ts and u[k - n] after:
    x[k+1] = Phi x[k] + Gamma_late u[k - n] + Gamma_early u[k - n - 1], with
    Gamma_late = int_0^{(1-f) Ts} e^{A s} ds B and Gamma_early = e^{A (1-f) Ts} int_0^{f Ts} e^{A s} ds B.
    """
    P = control.ss(PLANT)
    A, B, C = np.asarray(P.A), np.asarray(P.B), np.asarray(P.C)
    ratio = delay / TS
    n, f = int(math.floor(ratio)), ratio - math.floor(ratio)

    def integral(t):
        M = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * t)
        return M[:2, :2], M[:2, 2:]

    Phi, _ = integral(TS)
    E1, late = integral((1 - f) * TS)
    _, early0 = integral(f * TS)
    early = E1 @ early0
    # state (x, u[k-1], ..., u[k-n-1]); input u[k]
    m = n + 1
    Ad = np.zeros((2 + m, 2 + m))
    Ad[:2, :2] = Phi
    Bd = np.zeros((2 + m, 1))
    cols = {j: 2 + j - 1 for j in range(1, m + 1)}  # u[k-j] lives at column 2 + j - 1
    for j, G in ((n, late), (n + 1, early)):
        if j == 0:
            Bd[:2] += G
        else:
            Ad[:2, cols[j] : cols[j] + 1] += G
    Bd[2, 0] = 1.0
    for j in range(1, m):
        Ad[2 + j, 2 + j - 1] = 1.0
    Cd = np.hstack([C, np.zeros((1, m))])
    return control.ss(Ad, Bd, Cd, np.zeros((1, 1)), TS)


REFERENCES = {
    "PI": (PI, None, lambda: control.c2d(PLANT, TS, "zoh")),
    "PID": (PID, None, lambda: control.c2d(PLANT, TS, "zoh")),
    "PI, 20 ms delay": (PI, 0.02, lambda: control.c2d(PLANT, TS, "zoh") * _z**-2),
    "PI, 15 ms delay": (PI, 0.015, lambda: _hand_delayed_plant(0.015)),
}


@pytest.mark.parametrize("case", list(REFERENCES))
def test_sampled_loop_margins_and_poles_equal_the_independent_discretization(case):
    ctrl, delay, plant = REFERENCES[case]
    L_ref = ctrl * plant()
    m = margins(motor(ctrl, delay), at="ctrl.y")
    gm, pm = _margins_of(L_ref)
    # the PI's 12.5 deg at 12.9 rad/s leave a delay margin of 17 ms: behind 20 or 15 ms its loop is
    # unstable, and the one gain margin is below 1 (the gain would have to drop)
    assert (m.gain_up if gm > 1 else m.gain_down) == pytest.approx(gm, rel=1e-6)
    assert m.phase == pytest.approx(pm, rel=1e-6)
    assert m.closed_loop_stable == (gm > 1) and m.unstable_poles == 0
    closed = linearize(motor(ctrl, delay), x="initial")
    assert closed.dt == TS
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's note on the reference's transfer-function coefficients
        ref_poles = control.feedback(control.ss(L_ref), 1).poles()
    ours, ref = np.sort_complex(closed.poles()), np.sort_complex(ref_poles)
    keep = np.abs(ref) > 1e-12  # a pure delay's poles at 0 against a minimal reference's
    np.testing.assert_allclose(ours[np.abs(ours) > 1e-12], ref[keep], atol=1e-9)


def test_the_issue_motor_margins_in_one_line():
    # C * c2d(P, Ts, "zoh"): gain margin 4.94, phase margin 12.5 deg; the continuous bridge gave inf and 16.5
    m = margins(motor(), at="ctrl.y")
    assert m.gain_up == pytest.approx(4.9385, abs=1e-4) and m.phase == pytest.approx(12.4632, abs=1e-4)
    assert isinstance(to_control(motor()), control.StateSpace) and to_control(motor()).dt == TS


@pytest.mark.parametrize("case", list(REFERENCES))
def test_step_response_at_the_hits_equals_the_simulation(case):
    ctrl, delay, _ = REFERENCES[case]
    N = 80
    model = linearize(motor(ctrl, delay), x="initial")
    steps = control.forced_response(model, T=np.arange(N) * TS, U=np.ones(N)).outputs
    top = Diagram()
    top.add("r", Constant(1.0))
    top.add("m", motor(ctrl, delay))
    top.connect("r.y", "m.r")
    sim = simulate(top, (N - 1) * TS, TS / 50, record=["m.y"], record_every=50)["m.y"]
    # RK4 at Ts / 50 on a held input: the plant's flow is exact to 1e-13 over these 0.8 s
    np.testing.assert_allclose(sim, steps, atol=1e-9 * np.abs(steps).max())


def _two_rate() -> Diagram:
    """A 1 ms sampler of the plant's output feeding a 10 ms PI: the base period 1 ms, the model lifted to 10 ms."""
    d = motor()
    sampler = ZeroOrderHold(TS / 10)
    d2 = Diagram()
    d2.add("err", Sum("+-"))
    d2.add("adc", sampler)
    d2.add("ctrl", DiscreteLTI(PI, TS))
    d2.add("plant", LTI(PLANT))
    d2.connect("err.y", "adc.u")
    d2.connect("adc.y", "ctrl.u")
    d2.connect("ctrl.y", "plant.u")
    d2.connect("plant.y", "err.u2")
    d2.expose_input("r", "err.u1")
    d2.expose_output("y", "plant.y")
    del d
    return d2


def test_two_rate_loop_is_lifted_over_its_hyperperiod():
    model = linearize(_two_rate(), x="initial")
    assert model.dt == pytest.approx(TS, rel=1e-12)
    N = 60
    steps = control.forced_response(model, T=np.arange(N) * TS, U=np.ones(N)).outputs
    top = Diagram()
    top.add("r", Constant(1.0))
    top.add("m", _two_rate())
    top.connect("r.y", "m.r")
    sim = simulate(top, (N - 1) * TS, TS / 100, record=["m.y"], record_every=100)["m.y"]
    np.testing.assert_allclose(sim, steps, atol=1e-9 * np.abs(steps).max())
    # the 1 ms sampler of an error the 10 ms controller reads at its own hits is transparent: the same
    # poles, and the sampler's held value a state the lifted map forgets (a pole at 0)
    poles = np.sort_complex(model.poles())
    np.testing.assert_allclose(poles[np.abs(poles) > 1e-9], np.sort_complex(linearize(motor()).poles()), atol=1e-9)


def _pendulum(t, u, p, y):
    # an inverted pendulum's acceleration: theta'' = (g / l) sin(theta) + torque
    y[0] = 9.81 * math.sin(u[0]) + u[1]


def test_nonlinear_plant_is_linearized_at_its_equilibrium_then_sampled():
    d = Diagram()
    d.add("acc", Function(_pendulum, inputs={"theta": 1, "tau": 1}))
    d.add("w", LTI((np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)))))  # omega' = acc
    d.add("th", LTI((np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)))))  # theta' = omega
    d.add("pd", DiscreteLTI(control.tf([-30.0, 25.0], [1.0, -0.2], TS), TS))
    d.add("k", Gain(1.0))
    d.connect("th.y", "acc.theta", "pd.u")
    d.connect("acc.y", "w.u")
    d.connect("w.y", "th.u")
    d.connect("pd.y", "k.u")
    d.connect("k.y", "acc.tau")
    d.expose_output("theta", "th.y")
    model = linearize(d, x="equilibrium")
    # by hand: theta'' = g theta + tau at theta = 0, sampled with c2d, under the same controller
    plant = control.c2d(control.tf([1.0], [1.0, 0.0, -9.81]), TS, "zoh")
    ref = control.feedback(plant, -control.tf([-30.0, 25.0], [1.0, -0.2], TS))
    np.testing.assert_allclose(np.sort_complex(model.poles()), np.sort_complex(ref.poles()), atol=1e-7)


def test_a_delay_on_a_continuous_signal_is_approximated_and_said():
    d = motor()
    d2 = Diagram()
    d2.add("err", Sum("+-"))
    d2.add("ctrl", DiscreteLTI(PI, TS))
    d2.add("plant", LTI(PLANT))
    d2.add("sensor", Delay(0.004))  # on the plant's continuous output, read by a continuous Sum
    d2.add("f", LowPass(1000.0))
    d2.connect("err.y", "ctrl.u")
    d2.connect("ctrl.y", "plant.u")
    d2.connect("plant.y", "sensor.u")
    d2.connect("sensor.y", "f.u")
    d2.connect("f.y", "err.u2")
    d2.expose_input("r", "err.u1")
    del d
    with pytest.warns(ApproximationWarning, match=r"'sensor' \(Delay, 0.004 s\).*Pade approximants of order 5"):
        linearize(d2, x="initial")


def test_held_signals_keep_their_continuous_model_on_request_with_a_warning():
    with pytest.warns(ApproximationWarning, match=r"half-period delay"):
        lin = linearize(motor(), x="initial", sampled=False)
    assert lin.dt == 0
    with pytest.raises(ValueError, match=r"sampled=True: no discrete block holds its output"):
        linearize(LowPass(1.0), sampled=True)


def test_incommensurate_periods_are_refused_by_name():
    d = Diagram()
    d.add("a", ZeroOrderHold(0.01))
    d.add("b", ZeroOrderHold(0.01 * math.sqrt(2)))
    d.connect("a.y", "b.u")
    d.expose_input("u", "a.u")
    d.expose_output("y", "b.y")
    with pytest.raises(DiagramError, match=r"incommensurate \(a: 0.01 s, b: 0.0141421 s\)"):
        linearize(d)


def test_loop_transfer_of_a_continuous_loop_is_minus_the_forward_path():
    d = Diagram()
    d.add("e", Sum("+-"))
    d.add("k", Gain(4.0))
    d.add("p", LTI(control.tf([2.0], [1.0, 3.0])))
    d.connect("e.y", "k.u")
    d.connect("k.y", "p.u")
    d.connect("p.y", "e.u2")
    d.expose_input("r", "e.u1")
    L = loop_transfer(d, at="k.y")
    s = 1j * np.array([0.1, 1.0, 10.0])
    np.testing.assert_allclose(L(s, squeeze=True), 8.0 / (s + 3.0), rtol=1e-12)
    m = margins(d, at="k.y")
    assert m.gain_up == math.inf and math.isnan(m.gain_down) and m.closed_loop_stable
    # phase margin of 8 / (s + 3): the crossover at sqrt(55) rad/s, phase -atan(sqrt(55) / 3)
    assert m.crossover == pytest.approx(math.sqrt(55.0), rel=1e-6)
    assert m.phase == pytest.approx(180.0 - math.degrees(math.atan(math.sqrt(55.0) / 3.0)), rel=1e-6)
