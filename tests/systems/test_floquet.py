"""Floquet multipliers of the discretized diagram against independent computations.

An LTI system (the multipliers are the eigenvalues of e^{A T}), the Mathieu equation against the
monodromy of scipy's integrator and its stability chart, a loop closed through a delay against its
characteristic equation; the paper's sensorless loop against its averaged models is in
tests/systems/maglev/test_sensorless_linear.py.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from blocks import LTI, Block, Constant, Delay, Gain
from systems import Diagram
from systems.floquet import floquet


def test_lti_multipliers_are_the_eigenvalues_of_the_period_map():
    A = np.array([[0.0, 1.0], [-4.0, -0.4]])
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("p", LTI((A, np.array([[0.0], [1.0]]), np.eye(2), np.zeros((2, 1)))))
    d.connect("c.y", "p.u")
    T = 0.5
    f = floquet(d, period=T, dt=T / 200, settle=200 * T, n=2, engine="interpreted")
    want = np.linalg.eigvals(scipy.linalg.expm(A * T))
    # RK4 at h = T / 200 reproduces e^{A h} to h^5 |A|^5 / 120 per step: 1e-11 over the period
    np.testing.assert_allclose(np.sort_complex(f.multipliers), np.sort_complex(want), atol=1e-9)
    assert f.stable and f.closure < 1e-8  # e^{-0.2 t} over the 100 s of settling: 2e-9


class Mathieu(Block):
    """x'' + (a - 2 q cos 2t) x = 0 (period pi)."""

    def __init__(self, a: float, q: float) -> None:
        super().__init__(outputs={"x": 1}, params={"a": a, "q": q}, state="continuous", x0=[1.0, 0.0])

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]

    @staticmethod
    def derivative(t, x, u, p, dx):
        dx[0] = x[1]
        dx[1] = -(p[0] - 2.0 * p[1] * math.cos(2.0 * t)) * x[0]


def _monodromy(a: float, q: float) -> np.ndarray:
    def rhs(t, y):
        X = y.reshape(2, 2)
        A = np.array([[0.0, 1.0], [-(a - 2 * q * math.cos(2 * t)), 0.0]])
        return (A @ X).ravel()

    sol = scipy.integrate.solve_ivp(rhs, (0.0, math.pi), np.eye(2).ravel(), method="DOP853", rtol=1e-12, atol=1e-14)
    return np.linalg.eigvals(sol.y[:, -1].reshape(2, 2))


@pytest.mark.parametrize(
    ("a", "q", "stable"), [(1.0, 0.5, False), (2.5, 0.5, True), (0.2, 0.1, True), (4.0, 1.2, False)]
)
def test_mathieu_equation_against_its_monodromy_and_stability_chart(a, q, stable):
    # the chart: (1, 0.5) sits in the first tongue (b1 = 0.47 < a < a1 = 1.47), (4, 1.2) in the second
    f = floquet(Mathieu(a, q), period=math.pi, dt=math.pi / 400, settle=math.pi, n=2, engine="interpreted")
    want = _monodromy(a, q)
    np.testing.assert_allclose(np.sort_complex(f.multipliers), np.sort_complex(want), atol=1e-8)
    # a Hamiltonian system: det = 1, stable iff |trace| < 2
    assert (np.abs(f.multipliers).max() < 1 + 1e-6) == stable


def test_a_loop_closed_through_a_delay_against_its_characteristic_equation():
    # x' = -x + u,  u = -k x(t - d): the roots of s + 1 + k e^{-s d} = 0
    k, dly = 2.0, 0.5
    d = Diagram()
    d.add("p", LTI(control.tf([1.0], [1.0, 1.0]), x0=[1.0]))
    d.add("lag", Delay(dly))
    d.add("k", Gain(-k))
    d.connect("p.y", "lag.u")
    d.connect("lag.y", "k.u")
    d.connect("k.y", "p.u")
    f = floquet(d, period=dly, dt=dly / 100, settle=4 * dly, n=4, engine="interpreted")
    s = complex(f.exponents[0])  # the rightmost root; Newton on the equation from there
    for _ in range(50):
        s -= (s + 1 + k * np.exp(-s * dly)) / (1 - k * dly * np.exp(-s * dly))
    assert abs(s.real + 1 + k * math.exp(-s.real * dly) * math.cos(s.imag * dly)) < 1e-9
    # the engine's method of steps integrates the delayed system at RK4's order: 1e-7 at h = d / 100
    assert abs(f.exponents[0] - s) < 1e-6
    assert (s.real < 0) == f.stable


def test_bad_requests_are_named():
    with pytest.raises(ValueError, match=r"settle = 0.3 s must be a whole number of periods \(0.2 s\)"):
        floquet(Mathieu(1.0, 0.1), period=0.2, dt=0.01, settle=0.3)
    with pytest.raises(ValueError, match="engine must be"):
        floquet(Mathieu(1.0, 0.1), period=0.2, dt=0.01, settle=0.4, engine="fast")


def test_advance_continues_a_run_bit_for_bit_in_both_engines():
    from blocks import ZeroOrderHold
    from systems import compile_diagram, interpreted
    from systems.runtime import EngineState, Plan
    from systems.schedule import Schedule

    d = Diagram()
    d.add("m", Mathieu(1.3, 0.4))
    d.add("lag", Delay(0.05))
    d.add("zoh", ZeroOrderHold(0.03))
    d.connect("m.x", "lag.u")
    d.connect("lag.y", "zoh.u")
    sched = Schedule.build(d)
    plan = Plan(sched, 0.01, "rk4", [], 1)
    P = sched.initial_params()
    start = EngineState.initial(plan)
    whole = interpreted.advance(plan, P, start, 37)
    halves = interpreted.advance(plan, P, interpreted.advance(plan, P, start, 16), 21)
    cd = compile_diagram(d)
    compiled = cd.advance(plan, P, cd.advance(plan, P, start, 20), 17)
    held = np.arange(sched.leaf("zoh").y.start, sched.leaf("zoh").y.stop)
    for other in (halves, compiled):
        assert other.k == whole.k == 37
        np.testing.assert_array_equal(other.xc, whole.xc)
        np.testing.assert_array_equal(other.sig[held], whole.sig[held])  # what carries over; the rest is scratch
        for a, b in zip(other.past, whole.past):
            np.testing.assert_array_equal(a, b)
    res = __import__("systems").simulate(d, 0.37, 0.01, record=["m.x"], engine="interpreted")
    assert res["m.x"][-1] == whole.xc[0]  # the run's own state at step 37
