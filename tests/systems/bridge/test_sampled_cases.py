"""Sampled-data models and margins, the cases issue 13 asked for beyond test_sampled.py.

A discrete block that runs at every step keeps the continuous model; a nonlinear plant linearized
at its equilibrium, sampled, against the simulation of the nonlinear loop; the delay margin
against python-control; loops around an open-loop unstable plant (continuous and sampled) against
python-control and hand calculations (Routh, Jury). The references are built outside the bridge.
"""

from __future__ import annotations

import math
import warnings

import control
import numpy as np
import pytest

from blocks import LTI, Constant, CurrentSensor, DiscreteLTI, Function, Gain, Sum, ZeroOrderHold
from systems import Diagram, simulate
from systems.bridge import linearize, margins, to_control

TS = 0.01
MOTOR = control.tf([1.0], [0.01, 0.1, 0.0])
MOTOR_PI = control.tf([2.0, -1.9], [1.0, -1.0], TS)
UNSTABLE = control.tf([1.0], [1.0, -1.0])  # 1 / (s - 1)


def _margins_of(L, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # python-control's notes on its numerical methods
        return control.stability_margins(L, **kw)


def _loop(ctrl, plant, *, sensor: bool = False) -> Diagram:
    """r -> (r - y) -> ctrl -> plant -> [CurrentSensor] -> y; ``ctrl`` a block."""
    d = Diagram()
    d.add("err", Sum("+-"))
    d.add("ctrl", ctrl)
    d.add("plant", LTI(plant))
    d.connect("err.y", "ctrl.u")
    d.connect("ctrl.y", "plant.u")
    if sensor:
        d.add("sens", CurrentSensor(noise=0.0))  # sample_period=None: a discrete block that runs at every step
        d.connect("plant.y", "sens.i")
        d.connect("sens.i_meas", "err.u2")
    else:
        d.connect("plant.y", "err.u2")
    d.expose_input("r", "err.u1")
    d.expose_output("y", "plant.y")
    return d


# --- 1. a discrete block with sample_period=None keeps the continuous model ---------------------


def test_a_discrete_block_that_runs_every_step_keeps_the_continuous_model():
    plant = control.tf([2.0], [1.0, 1.0, 3.0])
    with_sensor = to_control(_loop(Gain(5.0), plant, sensor=True))
    without = to_control(_loop(Gain(5.0), plant))
    assert with_sensor.dt == 0 and without.dt == 0
    assert linearize(_loop(Gain(5.0), plant, sensor=True), x="initial").dt == 0
    ref = control.feedback(5.0 * plant, 1)  # s^2 + s + 13: -0.5 +- j sqrt(12.75)
    for sys in (with_sensor, without):
        np.testing.assert_allclose(np.sort_complex(sys.poles()), np.sort_complex(ref.poles()), atol=1e-9)
    # the same frequency response, r -> y
    s = 1j * np.array([0.1, 1.0, 3.5, 10.0])
    np.testing.assert_allclose(with_sensor(s, squeeze=True), ref(s, squeeze=True), rtol=1e-12)


def test_a_discrete_block_that_runs_every_step_leaves_a_sampled_loop_at_its_period():
    # inside the motor loop with the discrete PI: the sampled model keeps dt = Ts and the poles of the loop
    # without the sensor, which are those of C * c2d(P, Ts, "zoh") closed
    with_sensor = linearize(_loop(DiscreteLTI(MOTOR_PI, TS), MOTOR, sensor=True), x="initial")
    assert with_sensor.dt == TS
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = control.feedback(MOTOR_PI * control.c2d(MOTOR, TS, "zoh"), 1).poles()
    np.testing.assert_allclose(np.sort_complex(with_sensor.poles()), np.sort_complex(ref), atol=1e-9)


# --- 2. a nonlinear plant linearized at its equilibrium, sampled, against its simulation --------

G = 9.81
KP, KD = 30.0, 8.0  # a PD on the sampled angle, C(z) = Kp + Kd (z - 1) / (Ts z) = (830 z - 800) / z
_z = control.tf([1.0, 0.0], [1.0], TS)
PD = control.minreal(KP + KD * (_z - 1) / (TS * _z), verbose=False)


def _pendulum(t, u, p, y):
    # an inverted pendulum's acceleration: theta'' = (g / l) sin(theta) + torque
    y[0] = G * math.sin(u[0]) + u[1]


def _integrator() -> LTI:
    return LTI((np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1))))


def _pendulum_loop() -> Diagram:
    """The inverted pendulum with the PD on r - theta, held by the controller over each period."""
    d = Diagram()
    d.add("acc", Function(_pendulum, inputs={"theta": 1, "tau": 1}))
    d.add("w", _integrator())  # omega' = acc
    d.add("th", _integrator())  # theta' = omega
    d.add("err", Sum("+-"))
    d.add("pd", DiscreteLTI(PD, TS))
    d.connect("th.y", "acc.theta", "err.u2")
    d.connect("err.y", "pd.u")
    d.connect("acc.y", "w.u")
    d.connect("w.y", "th.u")
    d.connect("pd.y", "acc.tau")
    d.expose_input("r", "err.u1")
    d.expose_output("theta", "th.y")
    return d


def _nonlinear_step(amp: float, n: int) -> np.ndarray:
    top = Diagram()
    top.add("r", Constant(amp))
    top.add("m", _pendulum_loop())
    top.connect("r.y", "m.r")
    return simulate(top, (n - 1) * TS, TS / 20, record=["m.theta"], record_every=20)["m.theta"]


def test_nonlinear_plant_step_response_at_the_hits_equals_the_sampled_model():
    model = linearize(_pendulum_loop(), x="equilibrium")
    assert model.dt == TS
    # the model against the hand discretization: theta'' = g theta + tau sampled with c2d, closed by the PD
    ref = control.feedback(PD * control.c2d(control.tf([1.0], [1.0, 0.0, -G]), TS, "zoh"), 1)
    assert np.abs(ref.poles()).max() < 0.96  # a stable loop (the pendulum loop of test_sampled.py is not)
    n = 60
    T = np.arange(n) * TS
    errors = {}
    for amp in (1e-4, 1e-3):
        lin = control.forced_response(model, T=T, U=amp * np.ones(n)).outputs
        np.testing.assert_allclose(lin, control.forced_response(ref, T=T, U=amp * np.ones(n)).outputs, atol=1e-10 * amp)
        sim = _nonlinear_step(amp, n)
        top = np.abs(lin).max()
        # the neglected term g (theta - sin theta) <= g theta^3 / 6 is a torque the loop's stiffness Kp - g
        # answers with a relative error ~ g / (Kp - g) theta^2 / 6 = 0.49 theta^2 / 6 (measured 0.23 over these
        # 0.6 s): bounded by theta^2 / 6 = 3.9e-9 at the small step (theta <= 1.5e-4 rad). RK4 at Ts / 20 on
        # the held torque: (|lambda| h)^5 / 120 ~ 1e-15 a step, far below.
        assert np.abs(sim - lin).max() <= top**2 / 6 * top
        errors[amp] = np.abs(sim - lin).max()
    # and what remains is the cubic term: ten times the step, a thousand times the error (measured 1000.01)
    assert errors[1e-3] / errors[1e-4] == pytest.approx(1000.0, rel=1e-2)


# --- 3. the delay margin, and loops around an open-loop unstable plant --------------------------


def test_delay_margin_is_the_phase_margin_over_the_crossover_of_the_sampled_loop():
    m = margins(_loop(DiscreteLTI(MOTOR_PI, TS), MOTOR), at="ctrl.y")
    gm, pm, sm, wpc, wgc, wms = _margins_of(MOTOR_PI * control.c2d(MOTOR, TS, "zoh"))
    # python-control's crossover of the discrete loop is in rad/s (12.87): the delay margin 16.9 ms
    assert m.crossover == pytest.approx(wgc, rel=1e-6)
    assert m.delay == pytest.approx(math.radians(pm) / wgc, rel=1e-6)  # measured 4e-11 apart
    assert m.delay == pytest.approx(0.016903, abs=1e-6)


def _pi(kp: float, ki: float) -> LTI:
    return LTI(control.tf([kp, ki], [1.0, 0.0]))


@pytest.mark.parametrize(("kp", "ki"), [(3.0, 2.0), (0.5, 2.0)])
def test_continuous_pi_around_an_unstable_plant_against_routh_and_python_control(kp, ki):
    # L = (kp s + ki) / (s (s - 1)); closed loop s^2 + (kp - 1) s + ki: stable iff kp > 1 (Routh). The phase
    # crosses -180 deg at w^2 = ki / kp where L = -kp: a gain k on L keeps the loop stable iff k kp > 1
    m = margins(_loop(_pi(kp, ki), UNSTABLE), at="ctrl.y")
    L = control.tf([kp, ki], [1.0, 0.0]) * UNSTABLE
    poles = np.roots([1.0, kp - 1.0, ki])
    assert m.unstable_poles == 1
    assert m.closed_loop_stable == bool(np.all(poles.real < 0)) == (kp > 1)
    gms, pms, _, wpcs, wgcs, _ = _margins_of(L, returnall=True)
    if kp > 1:
        assert m.gain_down == pytest.approx(1.0 / kp, rel=1e-6) and m.gain_up == math.inf
    else:
        assert m.gain_up == pytest.approx(1.0 / kp, rel=1e-6) and math.isnan(m.gain_down)
    assert [g for g in gms] == pytest.approx([1.0 / kp], rel=1e-6)
    # the gain crossover: |L| = 1 at w^4 + (1 - kp^2) w^2 - ki^2 = 0
    w2 = (kp**2 - 1.0 + math.sqrt((kp**2 - 1.0) ** 2 + 4.0 * ki**2)) / 2.0
    wc = math.sqrt(w2)
    phase = math.degrees(math.atan2(kp * wc, ki) - math.pi / 2 + math.atan(wc))  # 180 + arg L(j wc)
    assert m.crossover == pytest.approx(wc, rel=1e-6) and m.phase == pytest.approx(phase, rel=1e-6)
    assert m.phase == pytest.approx(float(pms[0]), rel=1e-6)
    if kp > 1:
        assert m.delay == pytest.approx(math.radians(phase) / wc, rel=1e-6)
    else:  # unstable already: no delay margin
        assert math.isnan(m.delay)


def test_sampled_pi_around_an_unstable_plant_against_jury():
    # C(z) = kp + ki Ts / (z - 1), P(z) = c2d(1 / (s - 1)) = (a - 1) / (z - a), a = e^Ts. The characteristic
    # polynomial with a gain k on L: z^2 + c1 z + c0, c0 = a + k (a - 1) (ki Ts - kp). Jury: |c0| < 1 and
    # 1 +- c1 + c0 > 0; the one lower bound is c0 < 1, k > 1 / (kp - ki Ts)
    kp, ki = 3.0, 2.0
    C = control.tf([kp, -kp + ki * TS], [1.0, -1.0], TS)
    m = margins(_loop(DiscreteLTI(C, TS), UNSTABLE), at="ctrl.y")
    L = C * control.c2d(UNSTABLE, TS, "zoh")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        closed = control.feedback(L, 1).poles()
    assert m.unstable_poles == 1  # the plant's pole e^Ts; the integrator's at z = 1 is on the circle
    assert m.closed_loop_stable and np.abs(closed).max() < 1
    assert m.gain_down == pytest.approx(1.0 / (kp - ki * TS), rel=1e-6)  # 0.33557; measured 2e-12 apart
    gms, pms, _, wpcs, wgcs, _ = _margins_of(L, returnall=True)
    assert m.gain_down == pytest.approx(max(g for g in gms if 1e-6 < g < 1), rel=1e-6)  # not its 8e-12 at w = 0
    assert m.phase == pytest.approx(float(pms[0]), rel=1e-6)
    assert m.delay == pytest.approx(math.radians(float(pms[0])) / float(wgcs[0]), rel=1e-6)


def _p_behind_a_hold(k: float) -> Diagram:
    d = Diagram()
    d.add("err", Sum("+-"))
    d.add("adc", ZeroOrderHold(TS))
    d.add("ctrl", Gain(k))
    d.add("plant", LTI(UNSTABLE))
    d.connect("err.y", "adc.u")
    d.connect("adc.y", "ctrl.u")
    d.connect("ctrl.y", "plant.u")
    d.connect("plant.y", "err.u2")
    d.expose_input("r", "err.u1")
    return d


def _worst_pole(L) -> float:
    """The closed loop's largest pole modulus (sampled) or real part (continuous)."""
    p = control.feedback(L, 1).poles()
    return float(np.abs(p).max() if L.isdtime(strict=True) else p.real.max())


def _edge_case(case: str):
    """The loop, its reference L and the hand margins (down, up) of the cases whose crossings sit at w = 0 or pi / T.

    A proportional k on 1 / (s - 1): stable iff k > 1, the phase at -180 deg only at w = 0 (L(0) = -k), so the
    gain may drop to 1 / k. Behind a hold, P(z) = (a - 1) / (z - a), a = e^Ts, the closed-loop pole
    a - k (a - 1) is inside the circle iff 1 < k < (1 + a) / (a - 1): the upper margin at z = -1, the Nyquist
    frequency. The sampled PI of the test above: Jury's 1 - c1 + c0 > 0 gives its upper margin
    (1 + a) / ((a - 1) (kp - ki Ts / 2)) = 66.9, also at z = -1.
    """
    a, k = math.exp(TS), 3.0
    if case == "P, continuous":
        return _loop(Gain(k), UNSTABLE), k * UNSTABLE, (1 / k, math.inf)
    P = control.c2d(UNSTABLE, TS, "zoh")
    if case == "P, sampled":
        return _p_behind_a_hold(k), k * P, (1 / k, (1 + a) / (k * (a - 1)))
    kp, ki = 3.0, 2.0
    C = control.tf([kp, -kp + ki * TS], [1.0, -1.0], TS)
    return _loop(DiscreteLTI(C, TS), UNSTABLE), C * P, (1 / (kp - ki * TS), (1 + a) / ((a - 1) * (kp - ki * TS / 2)))


@pytest.mark.parametrize("case", ["P, continuous", "P, sampled", "PI, sampled"])
def test_gain_margins_at_zero_and_nyquist_frequency(case):
    d, L, (down, up) = _edge_case(case)
    m = margins(d, at="ctrl.y")
    assert m.unstable_poles == 1 and m.closed_loop_stable  # these hold
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        limit = 1.0 if L.isdtime(strict=True) else 0.0
        # the hand bounds are the boundaries: stable just inside, unstable just outside
        assert _worst_pole(1.01 * down * L) < limit < _worst_pole(0.99 * down * L)
        if math.isfinite(up):
            assert _worst_pole(0.99 * up * L) < limit < _worst_pole(1.01 * up * L)
    assert m.gain_down == pytest.approx(down, rel=1e-6)
    assert m.gain_up == pytest.approx(up, rel=1e-6)


def test_delay_margin_is_the_least_over_every_gain_crossover():
    # L = 0.5 / s + 6 s / (s^2 + 0.4 s + 400) crosses |L| = 1 three times: at 0.496 rad/s with 90 deg, at
    # 17.3 rad/s with -94 deg and at 23.3 rad/s with 93.7 deg. The least delay turning one of them to
    # -180 deg is the last one's, 0.0702 s, not the 3.17 s of the crossover of least phase margin;
    # a 12th-order Pade delay of 0.97 and 1.03 times it brackets the loss of stability
    s = control.tf("s")
    L = 0.5 / s + 6 * s / (s**2 + 0.4 * s + 400)
    m = margins(_loop(Gain(1.0), L), at="ctrl.y")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, pms, _, _, wgcs, _ = control.stability_margins(L, returnall=True)
        assert m.delay == pytest.approx(min(math.radians(p % 360) / w for p, w in zip(pms, wgcs)), rel=1e-6)
        assert m.delay == pytest.approx(0.0702, abs=1e-4)
        for factor, stable in ((0.97, True), (1.03, False)):
            D = control.tf(*control.pade(factor * m.delay, 12))
            assert (control.feedback(L * D, 1).poles().real.max() < 0) == stable
