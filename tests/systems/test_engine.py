"""The interpreted engine: accuracy orders, delays, linear and discrete cross-checks, nesting, errors, divergence."""

from __future__ import annotations

import math
import re
import warnings

import control
import numpy as np
import pytest
import scipy.signal
from scipy.integrate import solve_ivp

from blocks import (
    LTI,
    WZOH,
    Block,
    Constant,
    Delay,
    DiscreteLTI,
    Function,
    Gain,
    GaussianNoise,
    Integrator,
    LowPass,
    Pulse,
    Sine,
    Step,
    Sum,
    UniformNoise,
    ZeroOrderHold,
)
from systems import Diagram, DiagramError, SimulationError
from systems import simulate as _simulate


def simulate(*args, **kwargs):
    """The interpreted engine under test: engine="auto" would choose by the state of the compile cache."""
    return _simulate(*args, engine="interpreted", **kwargs)


EPS = np.finfo(float).eps
STAGES = {"euler": 1, "heun": 2, "rk4": 4}
ORDER = {"euler": 1, "heun": 2, "rk4": 4}
F_UNIT = 1.0 / (2.0 * np.pi)  # a Sine of this frequency (Hz) is sin(t)


def fitted_order(dts, errors) -> float:
    """Slope of log(error) against log(dt), least squares."""
    return float(np.polyfit(np.log(dts), np.log(errors), 1)[0])


# -- exactness and convergence orders ------------------------------------------------


@pytest.mark.parametrize("method", ["euler", "heun", "rk4"])
def test_integrator_of_constant_is_exact(method):
    c, x0 = np.array([0.75, -1.3]), np.array([0.2, 1.0])
    d = Diagram()
    d.add("c", Constant(c))
    d.add("i", Integrator(x0))
    d.connect("c.y", "i.u")
    dt, n = 0.01, 100
    res = simulate(d, n * dt, dt, method=method)
    exact = x0 + np.outer(res.t, c)
    # A constant derivative makes every method exact; what is left is rounding: per step one
    # rounding per stage term and one for the sum, each <= eps |x|, accumulated over n steps.
    bound = n * (STAGES[method] + 1) * EPS * np.abs(exact).max()
    assert res["i.y"].shape == (n + 1, 2)
    assert np.abs(res["i.y"] - exact).max() <= bound


@pytest.mark.parametrize("method", ["euler", "heun", "rk4"])
def test_method_of_order_p_integrates_degree_p_polynomials_exactly(method):
    # A chain of p integrators fed by c has the solution c t^p / p!, a polynomial that an order-p
    # Runge-Kutta method reproduces exactly; one more integrator would not be exact.
    p, c, dt, n = ORDER[method], 1.7, 0.01, 100
    d = Diagram()
    d.add("c", Constant(c))
    src = "c.y"
    for j in range(p):
        d.add(f"i{j}", Integrator())
        d.connect(src, f"i{j}.u")
        src = f"i{j}.y"
    res = simulate(d, n * dt, dt, method=method)
    exact = c * res.t**p / math.factorial(p)
    # Rounding only: <= ~10 roundings per step of relative size eps, over 100 steps, 2e-13.
    assert np.abs(res[src] - exact).max() <= 1e-12 * np.abs(exact).max()


def _relaxation(method: str, dt: float) -> float:
    """Max error of x' = -x + sin t, x(0) = 0 on [0, 10] against (sin t - cos t + e^-t) / 2."""
    d = Diagram()
    d.add("src", Sine(1.0, F_UNIT))
    d.add("sum", Sum("+-"))
    d.add("int", Integrator(0.0))
    d.connect("src.y", "sum.u1")
    d.connect("int.y", "sum.u2")
    d.connect("sum.y", "int.u")
    res = simulate(d, 10.0, dt, method=method, record=["int.y"])
    t = res.t
    exact = 0.5 * (np.sin(t) - np.cos(t) + np.exp(-t))
    return float(np.abs(res["int.y"] - exact).max())


@pytest.mark.parametrize(
    "method, dts",
    [
        ("euler", [0.1, 0.05, 0.025, 0.0125]),
        ("heun", [0.1, 0.05, 0.025, 0.0125]),
        # rk4 errors run from 8e-6 to 2e-9 here: asymptotic, and far above rounding (~1e-14).
        ("rk4", [0.2, 0.1, 0.05, 0.025]),
    ],
)
def test_global_error_order(method, dts):
    errors = [_relaxation(method, h) for h in dts]
    # measured: 1.01, 2.02, 4.04
    assert abs(fitted_order(dts, errors) - ORDER[method]) < 0.3
    assert min(errors) > 1e3 * EPS  # still above rounding, so the slope measures truncation


# -- a delay in the loop ---------------------------------------------------------


DELAY = 1.0
T_DELAY = 3.0


def _delay_reference():
    """x' = -x(t - 1) + sin t, x = 0 for t <= 0, by the method of steps with DOP853 (rtol 1e-13)."""
    pieces, hist, x0 = [], (lambda t: 0.0), 0.0
    for j in range(int(T_DELAY / DELAY)):
        sol = solve_ivp(
            lambda t, x, h=hist: [-h(t - DELAY) + math.sin(t)],
            (j * DELAY, (j + 1) * DELAY),
            [x0],
            method="DOP853",
            rtol=1e-13,
            atol=1e-15,
            dense_output=True,
        )
        pieces.append(sol.sol)
        x0 = sol.y[0, -1]
        hist = lambda t, s=sol.sol: s(t)[0]  # noqa: E731

    def x(t):
        t = np.asarray(t, dtype=float)
        out = np.empty_like(t)
        for j, s in enumerate(pieces):
            m = (t >= j * DELAY) & (t <= (j + 1) * DELAY)
            if m.any():
                out[m] = s(t[m])[0]
        return out

    return x


def _delay_loop_error(method, dt, ref):
    d = Diagram()
    d.add("src", Sine(1.0, F_UNIT))
    d.add("lag", Delay(DELAY))
    d.add("sum", Sum("+-"))
    d.add("int", Integrator())
    d.connect("src.y", "sum.u1")
    d.connect("lag.y", "sum.u2")
    d.connect("sum.y", "int.u")
    d.connect("int.y", "lag.u")
    res = simulate(d, T_DELAY, dt, method=method, record=["int.y"])
    return float(np.abs(res["int.y"] - ref(res.t)).max())


def test_delay_reference_is_exact_on_the_first_two_intervals():
    # By hand: x = 1 - cos t on [0, 1]; x = x(1) - (t - 1) + sin(t - 1) - cos t + cos 1 on [1, 2].
    ref = _delay_reference()
    t1, t2 = np.linspace(0, 1, 51), np.linspace(1, 2, 51)
    x1 = 1 - math.cos(1.0)
    assert np.abs(ref(t1) - (1 - np.cos(t1))).max() < 1e-12
    assert np.abs(ref(t2) - (x1 - (t2 - 1) + np.sin(t2 - 1) - np.cos(t2) + math.cos(1.0))).max() < 1e-12


@pytest.mark.parametrize("method", ["heun", "rk4"])
def test_order_kept_through_a_delay(method):
    # The solution is only C^2 at t = 1 and t = 2, which lie on the grid; stage-exact delay
    # lines make the run the method-of-steps system, so the order is kept (linear interpolation
    # of the delayed signal would drop RK4 to 2). Errors: rk4 1.3e-7 .. 3e-11, reference ~1e-14.
    ref = _delay_reference()
    dts = [0.1, 0.05, 0.025, 0.0125]
    errors = [_delay_loop_error(method, h, ref) for h in dts]
    assert abs(fitted_order(dts, errors) - ORDER[method]) < 0.3  # measured 1.94, 4.00


# -- linear systems ---------------------------------------------------------------


def _fine_grid_reference(sys, u_fn, t_final, dt, x0=None, refine=10):
    """control.forced_response on a grid `refine` times finer, sampled back on the run's grid."""
    tf = np.linspace(0.0, t_final, int(round(t_final / dt)) * refine + 1)
    resp = control.forced_response(sys, tf, u_fn(tf), X0=0 if x0 is None else x0)
    y = np.atleast_2d(resp.outputs)
    return y[:, ::refine].T


def test_lti_siso_with_feedthrough_matches_lsim():
    A = np.array([[0.0, 1.0], [-25.0, -3.0]])
    B = np.array([[0.0], [25.0]])
    C = np.array([[1.0, 0.2]])
    D = np.array([[0.5]])
    f, ph = 1.5, 0.3
    d = Diagram()
    d.add("s", Sine(1.0, f, ph))
    d.add("p", LTI((A, B, C, D)))
    d.connect("s.y", "p.u")
    dt = 1e-3
    res = simulate(d, 2.0, dt, record=["p.y"])
    tf = np.linspace(0.0, 2.0, 20001)
    _, y, _ = scipy.signal.lsim((A, B, C, D), np.sin(2 * np.pi * f * tf + ph), tf)
    ref = y[::10]
    # lsim interpolates u linearly: error <= h^2/8 max|u''| = 1e-8 / 8 * (2 pi 1.5)^2 = 1.1e-7 at
    # h = 1e-4, times the system's L1 gain (~2); RK4 at dt = 1e-3 is ~1e-12. Measured 1.5e-7.
    assert np.abs(res["p.y"] - ref).max() <= 1e-6 * np.abs(ref).max()


def test_lti_mimo_with_initial_state_matches_forced_response():
    A = np.array([[-1.0, 2.0, 0.0], [-2.0, -1.0, 0.5], [0.0, 0.0, -4.0]])
    B = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, -1.0]])
    C = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    D = np.array([[0.1, 0.0], [0.0, -0.3]])
    x0 = [0.1, -0.2, 0.3]

    def mux(t, u, p, y):
        y[0] = u[0]
        y[1] = u[1]

    d = Diagram()
    d.add("s1", Sine(1.0, 1.5))
    d.add("s2", Sine(0.5, 0.7, 1.0, 0.2))
    d.add("mux", Function(mux, inputs=2, outputs={"y": 2}))
    d.add("p", LTI((A, B, C, D), x0=x0))
    d.connect("s1.y", "mux.u1")
    d.connect("s2.y", "mux.u2")
    d.connect("mux.y", "p.u")
    dt = 1e-3
    res = simulate(d, 2.0, dt, record=["p.y"])

    def u(t):
        return np.vstack([np.sin(2 * np.pi * 1.5 * t), 0.2 + 0.5 * np.sin(2 * np.pi * 0.7 * t + 1.0)])

    ref = _fine_grid_reference(control.ss(A, B, C, D), u, 2.0, dt, x0=x0)
    assert res["p.y"].shape == ref.shape == (2001, 2)
    # as above: first-order-hold interpolation error ~1e-7 of the reference, RK4 error ~1e-12
    assert np.abs(res["p.y"] - ref).max() <= 1e-6 * np.abs(ref).max()


def test_discrete_lti_inside_a_fast_run_matches_dlsim():
    Ad = np.array([[0.9, 0.1], [-0.2, 0.8]])
    Bd = np.array([[0.5], [1.0]])
    Cd = np.array([[1.0, -0.5]])
    Dd = np.array([[0.25]])
    T, dt, f, x0 = 1e-3, 1e-5, 37.0, [0.3, -0.1]
    d = Diagram()
    d.add("s", Sine(1.0, f, 0.2))
    d.add("c", DiscreteLTI((Ad, Bd, Cd, Dd), T, x0=x0))
    d.connect("s.y", "c.u")
    res = simulate(d, 0.05, dt, record=["c.y"])
    k = np.arange(51)
    _, y, _ = scipy.signal.dlsim((Ad, Bd, Cd, Dd, T), np.sin(2 * np.pi * f * k * T + 0.2), t=k * T, x0=x0)
    # the same 50 recurrences; only the sample times differ, by rounding of 100 j * 1e-5 vs j * 1e-3
    assert np.abs(res["c.y"][::100] - y[:, 0]).max() < 1e-12
    held = res["c.y"][:-1].reshape(50, 100)
    assert np.array_equal(held, np.repeat(held[:, :1], 100, axis=1))  # held between the hits


def test_discrete_lti_discretizes_a_continuous_sys_by_zoh():
    A = np.array([[0.0, 1.0], [-40.0, -4.0]])
    B = np.array([[0.0], [40.0]])
    C = np.array([[1.0, 0.0]])
    D = np.array([[0.1]])
    T, dt = 0.01, 1e-4
    blk = DiscreteLTI(control.ss(A, B, C, D), T)
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((A, B, C, D), T, method="zoh")
    for name, M in zip("ABCD", (Ad, Bd, Cd, Dd)):
        np.testing.assert_allclose(blk.param(name), M, rtol=1e-12, atol=1e-14, err_msg=name)
    # Independently: ZOH is exact for a held input, so at the hits DiscreteLTI(sys) equals the
    # continuous LTI driven by a ZeroOrderHold of the same input (RK4 at dt = T/100 on poles of
    # modulus 6.3: error ~ (6.3e-4)^5 per step, far below 1e-10).
    d = Diagram()
    d.add("s", Sine(1.0, 3.0, 0.4))
    d.add("h", ZeroOrderHold(T))
    d.add("p", LTI((A, B, C, D)))
    d.add("c", blk)
    d.connect("s.y", "h.u", "c.u")
    d.connect("h.y", "p.u")
    res = simulate(d, 0.3, dt, record=["p.y", "c.y"])
    assert np.abs(res["p.y"][::100] - res["c.y"][::100]).max() < 1e-10
    assert np.abs(res["c.y"]).max() > 0.1  # a non-trivial response


def test_zero_order_hold_holds():
    d = Diagram()
    d.add("s", Sine(1.0, 7.0, 0.3))
    d.add("h", ZeroOrderHold(0.01))
    d.connect("s.y", "h.u")
    res = simulate(d, 0.2, 1e-3, method="euler")
    k = np.arange(len(res))
    hits = (k // 10) * 10
    # the held value is the input at the last hit, computed at the same grid time
    assert np.array_equal(res["h.y"], res["s.y"][hits])
    np.testing.assert_allclose(res["h.y"], np.sin(2 * np.pi * 7.0 * hits * 1e-3 + 0.3), rtol=0, atol=1e-12)


# -- delay operators ----------------------------------------------------------------


def test_delay_shifts_exactly():
    d_, init, f, dt = 0.05, 0.3, 3.0, 1e-3
    d = Diagram()
    d.add("s", Sine(1.0, f, 0.2))
    d.add("lag", Delay(d_, initial=init))
    d.connect("s.y", "lag.u")
    res = simulate(d, 0.3, dt)
    t, y = res.t, res["lag.y"]
    before = t < d_ - dt / 2
    assert before.sum() == 50
    assert np.all(y[before] == init)
    # sin evaluated at t - d: the delay returns the sine the engine computed at t - d
    np.testing.assert_allclose(y[~before], np.sin(2 * np.pi * f * (t[~before] - d_) + 0.2), rtol=0, atol=1e-12)


def test_vector_delay_shifts_each_entry():
    def sincos(t, u, p, y):
        y[0] = math.sin(t)
        y[1] = math.cos(t)

    d = Diagram()
    d.add("sc", Function(sincos, inputs=0, outputs={"y": 2}, feedthrough=False))
    d.add("lag", Delay(0.02, initial=-2.0, size=2))
    d.connect("sc.y", "lag.u")
    res = simulate(d, 0.1, 1e-3, method="euler", record=["lag.y"])
    y, t = res["lag.y"], res.t
    assert y.shape == (101, 2)
    assert np.all(y[:20] == -2.0)
    np.testing.assert_allclose(y[20:], np.c_[np.sin(t[20:] - 0.02), np.cos(t[20:] - 0.02)], rtol=0, atol=1e-12)


def test_wzoh_of_a_constant():
    c, w = np.array([2.5, -1.0]), 0.04
    d = Diagram()
    d.add("c", Constant(c))
    d.add("z", WZOH(w, size=2))
    d.connect("c.y", "z.u")
    res = simulate(d, 0.1, 1e-3)
    exact = np.outer(np.minimum(res.t, w), c) / w  # (1/w) t c before w, c after
    # exact in exact arithmetic (piecewise constant integrand, breakpoint at a grid time);
    # rounding: 100 steps x 5 roundings x eps x |m| / w ~ 1e-13
    assert np.abs(res["z.y"] - exact).max() < 1e-12


def test_wzoh_of_a_sinusoid_over_whole_periods_vanishes():
    A, f, w, dt, t_final = 1.3, 50.0, 0.04, 1e-4, 0.2  # w holds two periods, 400 steps
    d = Diagram()
    d.add("s", Sine(A, f, 0.7))
    d.add("z", WZOH(w))
    d.connect("s.y", "z.u")
    res = simulate(d, t_final, dt, record=["z.y"])
    after = res.t >= w - dt / 2
    # For t >= w, m(t_K) telescopes into the RK4 quadrature of u over [t_K - w, t_K], which for
    # a pure input is composite Simpson, (trapezoid + 2 midpoint) / 3 with panel dt. Both sums of
    # a sinusoid over 400 equispaced points spanning 2 full periods vanish exactly (discrete
    # orthogonality, 400 does not divide 2), so only rounding remains: each of the K steps adds
    # <= 2 eps (|m|max + A dt) to m, with |m|max <= A / (pi f); divided by w.
    K = round(t_final / dt)
    bound = K * 2 * EPS * (A / (np.pi * f) + A * dt) / w
    assert bound < 1e-12
    assert np.abs(res["z.y"][after]).max() <= bound
    # and it is not trivially zero before the window is full: (1/w) int_0^t u
    assert np.abs(res["z.y"][~after]).max() > 1e-3


# -- sources that switch on a step boundary ---------------------------------------------


@pytest.mark.parametrize("method", ["euler", "heun", "rk4"])
def test_integral_of_a_step_switching_on_the_grid_is_exact(method):
    # Step(0.5) switches at a grid time. On [0.5 - dt, 0.5] the input is 0 (the step is after
    # the interval), so every method integrates the piecewise-constant input exactly: the
    # integral at t = 1 is 0.5 up to rounding. A stage at t_k + dt that already sees the
    # switched value adds b_last * dt (dt/6 for RK4, dt/2 for Heun).
    d = Diagram()
    d.add("s", Step(0.5))
    d.add("i", Integrator())
    d.connect("s.y", "i.u")
    res = simulate(d, 1.0, 0.01, method=method, record=["i.y"])
    np.testing.assert_allclose(res["i.y"], np.maximum(res.t - 0.5, 0.0), rtol=0, atol=1e-13)


def test_integral_of_a_pulse_over_its_high_phase_is_exact():
    # high for 0.1 s from t = 0: the integral at t = 0.1 is 0.1 (same argument as for the step)
    d = Diagram()
    d.add("s", Pulse(0.0, 1.0, period=0.2, duty=0.5))
    d.add("i", Integrator())
    d.connect("s.y", "i.u")
    res = simulate(d, 0.2, 0.01, record=["i.y"])
    assert abs(res["i.y"][10] - 0.1) < 1e-13


# -- a nonlinear closed loop against python-control ------------------------------------------


def test_pendulum_under_pd_control_matches_input_output_response():
    g_l, b, kp, kd, ref = 9.81, 0.3, 20.0, 4.0, 0.8

    def accel(t, u, p, y):
        y[0] = -p[0] * math.sin(u[0]) - p[1] * u[1] + u[2]

    d = Diagram()
    d.add("ref", Constant(ref))
    d.add("err", Sum("+-"))
    d.add("kp", Gain(kp))
    d.add("kd", Gain(kd))
    d.add("tau", Sum("+-"))
    d.add("acc", Function(accel, inputs={"th": 1, "om": 1, "tau": 1}, params={"g_l": g_l, "b": b}))
    d.add("om", Integrator(0.0))
    d.add("th", Integrator(0.0))
    d.connect("ref.y", "err.u1")
    d.connect("th.y", "err.u2", "acc.th")
    d.connect("err.y", "kp.u")
    d.connect("om.y", "kd.u", "acc.om")
    d.connect("kp.y", "tau.u1")
    d.connect("kd.y", "tau.u2")
    d.connect("tau.y", "acc.tau")
    d.connect("acc.y", "om.u")
    d.connect("om.y", "th.u")
    res = simulate(d, 5.0, 1e-3, record=["th.y", "om.y"])

    def rhs(t, x, u, params):
        th, om = x
        return [om, -g_l * np.sin(th) - b * om + kp * (ref - th) - kd * om]

    sys = control.nlsys(rhs, None, states=2, inputs=0, outputs=2)
    resp = control.input_output_response(
        sys, res.t, 0, X0=[0.0, 0.0], solve_ivp_method="DOP853", solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-10}
    )
    # RK4 at dt = 1e-3 on |lambda| ~ 5 and solve_ivp at rtol 1e-10: measured 3e-10 (theta) and 2e-9
    # (omega). The issue asks 1e-5; 1e-7 is used, which a second-order step (Heun: 2e-6 and 1.4e-5
    # here) would not meet.
    assert np.abs(resp.states[0] - res["th.y"]).max() < 1e-7
    assert np.abs(resp.states[1] - res["om.y"]).max() < 1e-7
    assert abs(res["th.y"][-1]) > 0.1  # the loop moved the pendulum


# -- nesting ---------------------------------------------------------------------------


def _nested_and_flat():
    """The same system twice: nested two levels deep, and flat (names differ, wiring equal)."""

    def build_leaves():
        return {
            "src": Sine(1.0, 2.0, 0.1),
            "noise": GaussianNoise(0.1, sample_period=0.01, seed=5),
            "add": Sum("++"),
            "fb": Sum("+-"),
            "lp": LowPass(20.0),
            "k": Gain(1.5),
            "lag": Delay(0.02, initial=0.1),
            "dl": DiscreteLTI(([[0.5]], [[1.0]], [[1.0]], [[0.2]]), 0.005),
        }

    b = build_leaves()
    inner = Diagram()
    inner.add("lp", b["lp"])
    inner.add("k", b["k"])
    inner.connect("lp.y", "k.u")
    inner.expose_input("u", "lp.u")
    inner.expose_output("y", "k.y")
    mid = Diagram()
    mid.add("fb", b["fb"])
    mid.add("inner", inner)
    mid.add("lag", b["lag"])
    mid.connect("fb.y", "inner.u")
    mid.connect("inner.y", "lag.u")
    mid.connect("lag.y", "fb.u2")
    mid.expose_input("u", "fb.u1")
    mid.expose_output("y", "inner.y")
    top = Diagram()
    top.add("src", b["src"])
    top.add("noise", b["noise"])
    top.add("add", b["add"])
    top.add("mid", mid)
    top.add("dl", b["dl"])
    top.connect("src.y", "add.u1")
    top.connect("noise.y", "add.u2")
    top.connect("add.y", "mid.u")
    top.connect("mid.y", "dl.u")

    f = build_leaves()
    flat = Diagram()
    # insertion order differs from the nested walk on purpose: only the wiring matters
    for name in ["dl", "k", "lp", "lag", "fb", "add", "noise", "src"]:
        flat.add(name, f[name])
    flat.connect("src.y", "add.u1")
    flat.connect("noise.y", "add.u2")
    flat.connect("add.y", "fb.u1")
    flat.connect("fb.y", "lp.u")
    flat.connect("lp.y", "k.u")
    flat.connect("k.y", "lag.u", "dl.u")
    flat.connect("lag.y", "fb.u2")
    names = {
        "src.y": "src.y",
        "noise.y": "noise.y",
        "add.y": "add.y",
        "mid.fb.y": "fb.y",
        "mid.inner.lp.y": "lp.y",
        "mid.inner.k.y": "k.y",
        "mid.lag.y": "lag.y",
        "dl.y": "dl.y",
    }
    return top, flat, names


@pytest.mark.parametrize("method", ["heun", "rk4"])
def test_nested_diagram_is_bitwise_its_flat_twin(method):
    top, flat, names = _nested_and_flat()
    rn = simulate(top, 0.2, 1e-3, method=method)
    rf = simulate(flat, 0.2, 1e-3, method=method)
    assert sorted(rn.signals) == sorted(names)
    for nested_name, flat_name in names.items():
        assert np.array_equal(rn[nested_name], rf[flat_name]), nested_name
    # exposed ports are aliases of the leaf outputs behind them
    assert np.array_equal(rn["mid.y"], rf["k.y"])
    assert np.array_equal(rn["mid.inner.y"], rf["k.y"])
    assert np.array_equal(rn["mid.u"], rf["add.y"])
    assert np.std(rf["dl.y"]) > 0.05  # the loop carries a signal


def test_nested_parameter_override():
    top, flat, names = _nested_and_flat()
    rn = simulate(top, 0.1, 1e-3, params={"mid.inner.k.k": 0.5, "mid.inner.lp.a": 5.0})
    rf = simulate(flat, 0.1, 1e-3, params={"k.k": 0.5, "lp.a": 5.0})
    base = simulate(flat, 0.1, 1e-3)
    assert np.array_equal(rn["dl.y"], rf["dl.y"])
    assert not np.allclose(rf["dl.y"], base["dl.y"])


def test_parameter_override_equals_a_rebuilt_block():
    def build(k, a):
        d = Diagram()
        d.add("s", Sine(1.0, 1.0))
        d.add("g", Gain(k))
        d.add("lp", LowPass(a))
        d.connect("s.y", "g.u")
        d.connect("g.y", "lp.u")
        return d

    a = simulate(build(2.0, 3.0), 0.5, 1e-2, params={"g.k": 3.0, "lp.a": 7.0})
    b = simulate(build(3.0, 7.0), 0.5, 1e-2)
    assert np.array_equal(a["lp.y"], b["lp.y"])


def test_parameter_override_that_adds_feedthrough_is_honoured_or_rejected():
    # LTI declares direct feedthrough from D != 0 at construction, and the execution order follows
    # it. Overriding D = 0 -> 1 per run must then either be refused or give the same run as the
    # block built with D = 1 (RK4 at dt = 0.01: both ~1e-10 from the truth, so 1e-9 apart at most).
    def build(D):
        d = Diagram()
        d.add("p", LTI(([[-1.0]], [[1.0]], [[1.0]], [[D]])))  # before its source: runs first if D = 0
        d.add("s", Sine(1.0, 1.0))
        d.add("i", Integrator())
        d.connect("s.y", "p.u")
        d.connect("p.y", "i.u")
        return d

    rebuilt = simulate(build(1.0), 1.0, 0.01)
    try:
        over = simulate(build(0.0), 1.0, 0.01, params={"p.D": [[1.0]]})
    except (ValueError, DiagramError) as err:
        assert "p.D" in str(err) or "'p'" in str(err)
        return
    assert np.abs(over["i.y"] - rebuilt["i.y"]).max() < 1e-9


# -- run-argument errors --------------------------------------------------------------------


def _small():
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("gain", Gain(2.0))
    d.connect("c.y", "gain.u")
    return d


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan, math.inf])
def test_bad_dt(dt):
    with pytest.raises(ValueError, match=r"dt must be a finite number > 0"):
        simulate(_small(), 1.0, dt)


@pytest.mark.parametrize("t_final", [5e-4, 0.0, -1.0, math.inf, math.nan])
def test_bad_t_final(t_final):
    with pytest.raises(ValueError, match=r"t_final must be finite and >= dt"):
        simulate(_small(), t_final, 1e-3)


@pytest.mark.parametrize("dt, near, step", [(0.35, "0.7 or 1.05", "0.3333333333"), (0.3, "0.9 or 1.2", "0.25")])
def test_t_final_must_be_a_whole_number_of_steps(dt, near, step):
    # before: t_final = 1 ran 3 steps of 0.35 s (to 1.05 s) or of 0.3 s (to 0.9 s), without a word
    with pytest.raises(ValueError, match=rf"t_final = 1 s is .* steps of dt = {dt} s.*use {near} s, or dt = {step} s"):
        simulate(_small(), 1.0, dt)
    assert len(simulate(_small(), 1.0, float(step))) == round(1.0 / float(step)) + 1  # the suggested dt divides it
    assert len(simulate(_small(), 3 * dt, dt)) == 4  # 3 * 0.35 / 0.35 = 3.0000000000000004: rounding only


def test_suggested_t_final_step_divides_the_sample_periods_too():
    d = _small()
    d.add("hold", ZeroOrderHold(0.01))
    d.connect("gain.y", "hold.u")
    with pytest.raises(ValueError, match=r"t_final = 0\.05 s .* or dt = (\S+) s \(which divides it and every") as info:
        simulate(d, 0.05, 0.003)
    dt = float(re.search(r"or dt = (\S+) s", str(info.value)).group(1))
    assert dt == pytest.approx(0.0025, rel=1e-9)  # the largest step <= 0.003 dividing 0.05 and 0.01
    assert len(simulate(d, 0.05, dt)) == 21


@pytest.mark.parametrize(
    "kwargs, error, pattern",
    [
        ({"t_final": "1"}, TypeError, r"t_final must be a number of seconds .*got '1' \(str\)"),
        ({"t_final": True}, TypeError, r"t_final must be a number of seconds .*got True \(bool\)"),
        ({"t_final": [1.0]}, TypeError, r"t_final must be a number of seconds"),
        ({"dt": "0.01"}, TypeError, r"dt must be a number of seconds .*got '0\.01' \(str\)"),
        ({"dt": None}, TypeError, r"dt must be a number of seconds .*got None"),
        ({"method": 4}, ValueError, r"unknown method 4; valid methods: euler, heun, rk4"),
        ({"method": ["rk4"]}, ValueError, r"unknown method \['rk4'\]; valid methods"),
        ({"engine": ["auto"]}, ValueError, r"unknown engine \['auto'\]; valid engines: auto, compiled, interpreted"),
        ({"engine": None}, ValueError, r"unknown engine None; valid engines"),
        ({"record_every": None}, ValueError, r"record_every must be an integer >= 1"),
        ({"record": 5}, TypeError, r"record must be a signal name or a list of signal names, got 5"),
        ({"record": ["gain.y", 5]}, TypeError, r"record must be a signal name or a list of signal names"),
    ],
)
def test_arguments_of_the_wrong_type_are_named(kwargs, error, pattern):
    args = {"t_final": 1.0, "dt": 1e-2, "engine": "interpreted", **kwargs}
    with pytest.raises(error, match=pattern):
        _simulate(_small(), args.pop("t_final"), args.pop("dt"), **args)


def test_numpy_numbers_are_valid_arguments():
    res = simulate(_small(), np.float64(0.5), np.float32(0.125), record_every=np.int64(2))
    assert len(res) == 3 and res.info["dt"] == 0.125


def test_unknown_method():
    with pytest.raises(ValueError, match=r"unknown method 'rk5'.*euler, heun, rk4"):
        simulate(_small(), 1.0, 1e-2, method="rk5")


@pytest.mark.parametrize("every", [0, -2, 1.5, True, "2", math.nan, math.inf, None])
def test_bad_record_every(every):
    with pytest.raises((ValueError, TypeError), match=r"record_every"):
        simulate(_small(), 1.0, 1e-2, record_every=every)


def test_unknown_recorded_signal_suggests():
    with pytest.raises(DiagramError, match=r"unknown signal 'gian\.y'.*did you mean 'gain\.y'"):
        simulate(_small(), 1.0, 1e-2, record=["gian.y"])


def test_unknown_parameter_override():
    with pytest.raises(DiagramError, match=r"block 'gain' \(Gain\) has no parameter 'kk'.*did you mean 'k'"):
        simulate(_small(), 1.0, 1e-2, params={"gain.kk": 1.0})
    with pytest.raises(DiagramError, match=r"unknown block 'gian'"):
        simulate(_small(), 1.0, 1e-2, params={"gian.k": 1.0})
    with pytest.raises(ValueError, match=r"parameter 'gain\.k' takes 1 finite"):
        simulate(_small(), 1.0, 1e-2, params={"gain.k": [1.0, 2.0]})
    with pytest.raises(ValueError, match=r"parameter 'gain\.k' takes 1 finite"):
        simulate(_small(), 1.0, 1e-2, params={"gain.k": math.nan})


def test_sample_period_not_a_multiple_of_dt_names_nearest_values():
    d = Diagram()
    d.add("s", Sine(1.0, 1.0))
    d.add("hold", ZeroOrderHold(0.0025))
    d.connect("s.y", "hold.u")
    with pytest.raises(DiagramError, match=r"'hold'.*sample_period = 0\.0025 s.*use 0\.002 or 0\.003 s"):
        simulate(d, 0.1, 1e-3)
    simulate(d, 0.1, 5e-4)  # a divisor is fine


def test_delay_not_a_multiple_of_dt_names_nearest_values():
    d = Diagram()
    d.add("s", Sine(1.0, 1.0))
    d.add("lag", Delay(0.0105))
    d.connect("s.y", "lag.u")
    with pytest.raises(DiagramError, match=r"'lag'.*delay.*0\.0105 s.*use 0\.01 or 0\.011 s"):
        simulate(d, 0.1, 1e-3)
    d2 = Diagram()
    d2.add("s", Sine(1.0, 1.0))
    d2.add("z", WZOH(0.0005))  # shorter than one step: the only valid value is one step
    d2.connect("s.y", "z.u")
    with pytest.raises(DiagramError, match=r"'z'.*use 0\.001 s"):
        simulate(d2, 0.1, 1e-3)


def test_suggested_dt_for_a_delay_satisfies_every_other_period_and_delay():
    d = Diagram()
    d.add("s", Sine(1.0, 1.0))
    d.add("lag", Delay(0.0075))
    d.add("hold", ZeroOrderHold(0.01))
    d.connect("s.y", "lag.u")
    d.connect("lag.y", "hold.u")
    # before: "dt = 0.0009375 s (which divides it)", which the 0.01 s sampler then rejected
    with pytest.raises(DiagramError, match=r"'lag'.*delay.*0\.0075 s.*use 0\.007 or 0\.008 s, or dt = (\S+) s") as info:
        simulate(d, 0.05, 1e-3)
    dt = float(re.search(r"or dt = (\S+) s", str(info.value)).group(1))
    assert dt == pytest.approx(0.0075 / 9, rel=1e-9)  # 0.0075 / 9 = 0.01 / 12 = 0.05 / 60
    res = simulate(d, 0.05, dt, record=["lag.y", "hold.y"])
    assert len(res) == 61 and np.ptp(res["hold.y"]) > 0


# -- divergence and guards -------------------------------------------------------------------


@pytest.mark.filterwarnings("error::RuntimeWarning")  # numpy's overflow warnings are folded into the error
def test_divergence_names_time_block_port_and_keeps_the_samples_before():
    lam, dt = 1000.0, 1e-3
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("plant", LTI(([[lam]], [[1.0]], [[1.0]], [[0.0]])))
    d.connect("c.y", "plant.u")
    with pytest.raises(SimulationError) as info:
        simulate(d, 2.0, dt)
    err = info.value
    k = round(err.t / dt)
    assert err.block == "plant" and err.port == "y"
    assert "plant" in str(err) and f"t = {err.t:.6g}" in str(err)
    assert str(err).endswith("the run diverged: the state 'x' of block 'plant' (LTI) overflowed to inf")
    part = err.result
    assert len(part) == k and np.array_equal(part.t, np.arange(k) * dt)
    # RK4 on x' = lam x + 1 is the recurrence x <- R x + (R - 1) / lam, R = 1 + z + ... + z^4/24
    z = lam * dt
    R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    expected = (R ** np.arange(k) - 1.0) / lam
    np.testing.assert_allclose(part["plant.y"], expected, rtol=1e-12)  # k * eps growth ~ 1e-13
    # it stopped at the overflow (stage derivatives reach 1e3 x first), not before
    assert part["plant.y"][-1] > 1e300


def _squares(t, u, p, y):
    y[0] = u[0] * u[0]


def test_an_overflow_in_a_block_is_named_by_the_error_not_printed():
    d = Diagram()
    d.add("ig", Integrator(2.0))
    d.add("sq", Function(_squares))
    d.connect("sq.y", "ig.u")
    d.connect("ig.y", "sq.u")  # x' = x^2 from 2: x = 2 / (1 - 2 t), which blows up at t = 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # before: numpy's "overflow encountered in scalar multiply", printed
        with pytest.raises(SimulationError) as info:
            simulate(d, 1.0, 1e-3)
    err = info.value
    assert (err.block, err.port) == ("sq", "y") and 0.49 < err.t < 0.51
    assert str(err).endswith("the run diverged: a floating-point overflow in block 'sq' (Function)")


def _overflow_then_zero(t, u, p, y):
    y[0] = 1.0 / (u[0] * 1e300 * 1e300)  # 1 / inf = 0: numpy reports the overflow, the value stays finite


def test_an_overflow_in_a_run_that_stays_finite_warns_once():
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("f", Function(_overflow_then_zero))
    d.connect("c.y", "f.u")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = simulate(d, 0.01, 1e-3)
    assert np.all(res["f.y"] == 0.0)
    assert len(caught) == 1 and caught[0].category is RuntimeWarning, [str(w.message) for w in caught]
    assert "11 floating-point event(s)" in str(caught[0].message)  # one per step: f.y is read by no block
    assert "the first overflow in _overflow_then_zero" in str(caught[0].message)


def _inf_after_half(t, u, p, y):
    y[0] = u[0] if t < 0.5 else math.inf


def test_function_going_infinite_names_it():
    d = Diagram()
    d.add("src", Constant(1.0))
    d.add("f", Function(_inf_after_half))
    d.add("g", Gain(2.0))
    d.connect("src.y", "f.u")
    d.connect("f.y", "g.u")
    with pytest.raises(SimulationError, match=r"non-finite output f\.y.*t = 0\.5 s") as info:
        simulate(d, 1.0, 1e-3)
    err = info.value
    assert (err.block, err.port, err.t) == ("f", "y", 0.5)
    assert len(err.result) == 500 and np.all(err.result["g.y"] == 2.0)


def test_function_going_infinite_into_an_integrator_names_the_function():
    # The Function's output is infinite from the last stage of the step ending at t = 0.5; the
    # integrator's state becomes infinite only because of it. The culprit is the Function.
    d = Diagram()
    d.add("int", Integrator())
    d.add("src", Constant(1.0))
    d.add("f", Function(_inf_after_half))
    d.connect("src.y", "f.u")
    d.connect("f.y", "int.u")
    with pytest.raises(SimulationError) as info:
        simulate(d, 1.0, 1e-3)
    err = info.value
    assert err.t == 0.5
    assert (err.block, err.port) == ("f", "y"), str(err)


class _Bounded(Block):
    """x' = 1 with a guard at x > 0.25: the guard stops the run."""

    def __init__(self):
        super().__init__(
            outputs={"y": 1}, state="continuous", x0=[0.0], feedthrough=False, guard_messages={3: "x left [0, 0.25]"}
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]

    @staticmethod
    def derivative(t, x, u, p, dx):
        dx[0] = 1.0

    @staticmethod
    def guard(t, x, u, p):
        return 3.0 if x[0] > 0.25 + 1e-9 else 0.0


def test_guard_stops_the_run_with_its_message():
    d = Diagram()
    d.add("b", _Bounded())
    with pytest.raises(SimulationError, match=r"block 'b' \(_Bounded\).*x left \[0, 0\.25\]") as info:
        simulate(d, 1.0, 0.01)
    err = info.value
    # x = t exactly (constant derivative); first grid time with x > 0.25 is 0.26
    assert err.block == "b" and abs(err.t - 0.26) < 1e-12
    assert len(err.result) == 26 and abs(err.result["b.y"][-1] - 0.25) < 1e-12


# -- uniform noise inside a run ----------------------------------------------------------------


def test_noise_as_a_disturbance_is_reproducible_across_runs():
    d = Diagram()
    d.add("n", UniformNoise(-1.0, 1.0, sample_period=0.01, seed=3))
    d.add("lp", LowPass(10.0))
    d.connect("n.y", "lp.u")
    a = simulate(d, 0.5, 1e-3)
    b = simulate(d, 0.5, 1e-3)
    assert np.array_equal(a["lp.y"], b["lp.y"]) and np.std(a["lp.y"]) > 0.01
