"""First-harmonic averaging: the virtual-output estimator, the plant's ripple, harmonic leaves, surrogates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from blocks import WZOH, Block, Delay, Function, Gain, GradientEstimator, LowPass, ProbingSignal, Product, Sine, Sum
from blocks.maglev import SIMULATION_PARAMS
from systems import Diagram, DiagramError, simulate
from systems.bridge import linearize, operating_point, to_control
from systems.bridge.averaging import QUADRATURE_POINTS, harmonic_leaf, quadrature_points
from systems.bridge.kernel import continuous_kernel
from systems.maglev import paper_loop

EPS, A0, N, GAMMA = 1 / 300, 1.0, 10, 3.89e3  # Table I
D = N * EPS
W = 2 * math.pi / EPS
MEAN_S2 = A0**2 / (8 * math.pi**2)
LAM = SIMULATION_PARAMS.flux_eq


def _flux(t, u, p, y):
    # x1 = x1_avg + eps S(t) (eq. 11): the plant's flux ripple under probing, in closed form
    y[0] = p[0] + p[1] * u[0]


def estimator_chain() -> Diagram:
    """yv -> y = (lam + eps S) yv -> Y = H_d[y] - Z_2d[y] -> theta2' = gamma S(t-d) (Y - S(t-d) theta2) -> yv_hat."""
    g = Diagram()
    g.add("probe", ProbingSignal(A0, EPS))
    g.add("lam", Function(_flux, params={"lam": LAM, "eps": EPS}))
    g.add("y", Product(2))
    g.add("delay", Delay(D))
    g.add("wzoh", WZOH(2 * D))
    g.add("Y", Sum("+-"))
    g.add("phi", ProbingSignal(A0, EPS, delay=D))
    g.add("est", GradientEstimator(GAMMA))
    g.add("yv_hat", Gain(1 / EPS))
    g.connect("probe.S", "lam.u")
    g.connect("lam.y", "y.u1")
    g.connect("y.y", "delay.u", "wzoh.u")
    g.connect("delay.y", "Y.u1")
    g.connect("wzoh.y", "Y.u2")
    g.connect("Y.y", "est.Y")
    g.connect("phi.S", "est.phi")
    g.connect("est.theta", "yv_hat.u")
    g.expose_input("yv", "y.u2")
    g.expose_output("yv_hat", "yv_hat.y")
    return g


def _ideal(s):
    a = GAMMA * MEAN_S2
    return np.exp(-s * D) * a / (s + a)


def test_averaged_estimator_is_the_delayed_first_order_filter():
    lin = linearize(estimator_chain(), averaged=True, u=[-5e-3])
    f = np.array([0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0])
    s = 2j * math.pi * f
    H = lin(s, squeeze=False)[0, 0]
    # e^{-sd} gamma <S^2> / (s + gamma <S^2>) up to 20 Hz (omega d = 4.2): the Pade(5) remainder there is
    # 5e-4 and the averaging error O(s / omega); measured 9.3e-4 at 20 Hz, 4.6e-4 at 10 Hz
    np.testing.assert_allclose(H, _ideal(s), rtol=2e-3)
    slow = [p for p in lin.poles() if abs(p.imag) < W / 2]
    # the estimator's pole gamma <S^2> = 49.27 /s is there, exactly: it is a mean-channel pole
    assert min(abs(p + GAMMA * MEAN_S2) for p in slow) < 1e-6 * GAMMA * MEAN_S2


def test_averaged_estimator_against_the_simulated_time_varying_chain():
    freqs = [1.0, 4.0, 10.0]
    top = Diagram()
    top.add("chain", estimator_chain())
    for j, f in enumerate(freqs):
        top.add(f"s{j}", Sine(1e-3, f, offset=-5e-3 if j == 0 else 0.0))
    top.add("yv", Sum("+++"))
    for j in range(3):
        top.connect(f"s{j}.y", f"yv.u{j + 1}")
    top.connect("yv.y", "chain.yv")
    res = simulate(top, 1.4, EPS / 20, record=["chain.yv_hat"], engine="interpreted")
    # lock-in over [0.4, 1.4) s: whole periods of every tone and of the probing; the transient
    # (rate 49 /s, from the empty delay lines) is e^-20 by 0.4 s. The chain is linear in yv, so the
    # tones do not mix (an LTV system moves a tone only by multiples of the probing frequency).
    keep = (res.t >= 0.4 - 1e-9) & (res.t < 1.4 - 1e-9)
    t, yh = res.t[keep], res["chain.yv_hat"][keep]
    lin = linearize(estimator_chain(), averaged=True, u=[-5e-3])
    for f in freqs:
        H_sim = 2 * np.mean(yh * np.exp(-2j * math.pi * f * t)) / (-1j * 1e-3)  # sin = Re(-j e^{j w t})
        H_avg = complex(lin(2j * math.pi * f, squeeze=False)[0, 0])
        # first-order averaging leaves O(eps) relative errors; measured 3e-5, 1.2e-4, 2.0e-4
        assert abs(H_sim / H_avg - 1) < 1e-3, f


def test_averaged_equilibrium_of_the_chain():
    op = operating_point(estimator_chain(), averaged=True, u=[-5e-3])
    # the carrier of S has the analytic amplitude: S = -(A0 / 2 pi) cos(w t)
    assert op.ripple["probe.S"] == pytest.approx(-A0 / (2 * math.pi), abs=1e-15)
    assert op["probe.S"] == pytest.approx(0.0, abs=1e-15)
    # theta2 = <phi Y> / <phi^2> = eps yv exactly (d and 2d whole periods: Y's mean is 0, its
    # carrier eps S yv); rounding only
    assert op["est.theta"] == pytest.approx(EPS * -5e-3, rel=1e-9)
    # the WZOH's moving integral kept its conserved value: Z_2d of a constant is that constant
    assert op["wzoh.y"] == pytest.approx(op["y.y"], rel=1e-9)
    assert abs(op.ripple["wzoh.y"]) < 1e-9 * abs(op.ripple["y.y"])  # the notch at the carrier


@pytest.fixture(scope="module")
def loop_point():
    loop = paper_loop("state-feedback")
    return loop, operating_point(loop, t=1.0, averaged=True)


def test_averaged_plant_ripple_on_the_state_feedback_loop(loop_point):
    loop, op = loop_point
    P = SIMULATION_PARAMS
    lam1 = op.ripple["ball.lam"]
    # the mean force balances gravity with the ripple's power: (lam0^2 + |lam1|^2 / 2) / 2k = m g
    lam0 = op["ball.lam"]
    assert (lam0**2 + abs(lam1) ** 2 / 2) / (2 * P.k) == pytest.approx(P.m * P.g, rel=1e-10)
    # the carrier of lambda is the closed loop (linear after IDA-PBC's cancellation) at j w driven by
    # s1 = -j A0; the flux's first harmonic of lambda^2 is 2 lam0 lam1 exactly
    Kp, alpha, m, k = 200.7, 33.4, P.m, P.k
    A = np.array([[-Kp / alpha, -Kp, -(alpha / m + Kp)], [0, 0, 1 / m], [lam0 / k, 0, 0]])
    x1 = np.linalg.solve(1j * W * np.eye(3) - A, [-1j * A0, 0, 0])
    assert lam1 == pytest.approx(x1[0], rel=1e-8)
    assert op.ripple["ball.q"] == pytest.approx(x1[1], rel=1e-6)
    assert abs(lam1 + A0 / W) < 0.01 * A0 / W  # ~ eps S: x1 = x1_avg + eps S (eq. 11)


def test_python_control_export_of_the_averaged_loop_is_at_equilibrium(loop_point):
    loop, op = loop_point
    sys = to_control(loop, averaged=True)
    assert sys.state_labels == op.state_names
    assert "ball.lambda_re1" in sys.state_labels
    dx = sys.dynamics(1.0, op.x, [])
    # python-control evaluates the same kernels through its interconnect: the periodic orbit is its
    # equilibrium (measured 6.7e-13; moving theta2 by 1e-6 of itself gives 2.5e-3)
    assert np.max(np.abs(dx)) < 1e-9


def test_harmonic_leaf_is_exact_on_a_product():
    blk = Product(2)
    leaf = harmonic_leaf("prod", blk, continuous_kernel("prod", blk, blk.p), 5, W, QUADRATURE_POINTS)
    a0, a1, b0, b1 = 0.3, 0.2 - 0.5j, -1.1, 0.7 + 0.4j
    U = np.array([a0, b0, a1.real, b1.real, a1.imag, b1.imag])
    y0, y1r, y1i = leaf.output(0.0, np.zeros(0), U)
    # (a0 + Re(a1 e)) (b0 + Re(b1 e)) = a0 b0 + Re(a1 conj b1) / 2 + Re((a0 b1 + b0 a1) e) + 2nd harmonic
    assert y0 == pytest.approx(a0 * b0 + (a1 * np.conj(b1)).real / 2, abs=1e-15)
    assert y1r + 1j * y1i == pytest.approx(a0 * b1 + b0 * a1, abs=1e-15)


def _envelope_gain(leaf, s):
    """Complex gain from the input's first harmonic to the output's (u1r drives, y1 = y1r + j y1i)."""
    A, B, C, D = leaf.jacobian(0.0, np.zeros(leaf.n_states), np.zeros(leaf.n_in))
    G = C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D
    return G[1, 1] + 1j * G[2, 1]


def _pade_remainder(order: int, x: float) -> float:
    n = order
    return math.factorial(n) ** 2 / (math.factorial(2 * n) * math.factorial(2 * n + 1)) * x ** (2 * n + 1)


def test_harmonic_delay_keeps_the_carrier_phase_exact():
    d = 0.37 * EPS + 2 * EPS  # not a whole number of periods: the carrier turns by w d
    dl = Delay(d)
    leaf = harmonic_leaf("dl", dl, continuous_kernel("dl", dl, dl.p), 5, W, QUADRATURE_POINTS)
    for Om in (0.0, 50.0, 300.0):
        s = 1j * Om
        # the envelope of u(t - d) is e^{-j w d} u1(t - d): exact phase, Pade(5) on the slow part only
        err = abs(_envelope_gain(leaf, s) - np.exp(-(s + 1j * W) * d))
        assert err <= 1.1 * _pade_remainder(5, Om * d) + 1e-12, Om


def test_harmonic_leaves_of_lowpass_and_wzoh():
    lp = LowPass(500.0)
    leaf = harmonic_leaf("lp", lp, continuous_kernel("lp", lp, lp.p), 5, W, QUADRATURE_POINTS)
    for Om in (0.0, 30.0, 200.0):
        # an LTI block's carrier sees it at s + j w: a / (s + j w + a), exactly
        assert _envelope_gain(leaf, 1j * Om) == pytest.approx(500 / (1j * (Om + W) + 500), rel=1e-9)
    wz = WZOH(2 * D)
    order = 5
    leaf = harmonic_leaf("wz", wz, continuous_kernel("wz", wz, wz.p), order, W, QUADRATURE_POINTS)
    w = 2 * D
    # the notch: w a whole number of periods (s = 1e-6 j: the mean channel's integrator sits at 0);
    # |1 - e^{-s w}| / (w_probe w) = 1e-6 / 1885
    assert abs(_envelope_gain(leaf, 1e-6j)) < 1e-9
    for Om in (5.0, 20.0, 60.0):
        s = 1j * Om
        exact = (1 - np.exp(-(s + 1j * W) * w)) / ((s + 1j * W) * w)
        x = Om * w
        # only the envelope is Pade-approximated: error <= Pade remainder / |(s + j w) w|
        rem = _pade_remainder(order, x)
        assert abs(_envelope_gain(leaf, s) - exact) <= 1.1 * rem / abs((s + 1j * W) * w) + 1e-12


class _Modulator(Block):
    """y = 2 u sin^2(w t): mean gain 1; its surrogate says 0.5 so that the test can tell them apart."""

    time_periodic = True

    def __init__(self, eps: float, surrogate: Block | None = None):
        super().__init__(inputs={"u": 1}, outputs={"y": 1}, params={"eps": eps})
        self._surrogate = surrogate

    @property
    def period(self):
        return self.param("eps")

    def averaged(self):
        return self._surrogate

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = 2.0 * u[0] * math.sin(2 * math.pi * t / p[0]) ** 2


def _modulated(block: Block) -> Diagram:
    d = Diagram()
    d.add("mod", block)
    d.add("f", LowPass(10.0))
    d.connect("mod.y", "f.u")
    d.expose_input("u", "mod.u")
    d.expose_output("y", "f.y")
    return d


def test_surrogates_replace_the_generic_average():
    generic = linearize(_modulated(_Modulator(EPS)), averaged=True)
    assert generic(0.0, squeeze=False)[0, 0] == pytest.approx(1.0, rel=1e-12)  # <2 sin^2> = 1
    surrogate = linearize(_modulated(_Modulator(EPS, Gain(0.5))), averaged=True)
    assert surrogate(0.0, squeeze=False)[0, 0] == pytest.approx(0.5, rel=1e-12)
    with pytest.raises(DiagramError, match="same ports and state size"):
        linearize(_modulated(_Modulator(EPS, LowPass(1.0))), averaged=True)


def test_averaging_refuses_ambiguous_periods():
    d = _modulated(_Modulator(EPS))
    d.add("other", ProbingSignal(1.0, 2 * EPS))
    d.add("g", Gain(1.0))
    d.connect("other.s", "g.u")
    with pytest.raises(DiagramError, match="different periods"):
        linearize(d, averaged=True)

    class NoPeriod(_Modulator):
        @property
        def period(self):
            return None

    with pytest.raises(DiagramError, match=r"'mod' \(NoPeriod\) is time_periodic but states no period"):
        linearize(_modulated(NoPeriod(EPS)), averaged=True)


def test_averaged_without_periodic_blocks_is_the_plain_linearization():
    d = _modulated(Gain(3.0))
    a, b = linearize(d, averaged=True), linearize(d)
    np.testing.assert_array_equal(a.A, b.A)
    assert a.state_labels == b.state_labels == ["f.x"]


# -- more harmonics ------------------------------------------------------------------------------


def _leaf2(name, blk):
    return harmonic_leaf(name, blk, continuous_kernel(name, blk, blk.p), 5, W, quadrature_points(2), harmonics=2)


def test_two_harmonic_leaf_is_exact_on_a_product():
    leaf = _leaf2("prod", Product(2))
    a = [0.3, 0.2 - 0.5j, -0.4 + 0.1j]  # mean, first, second harmonic of input 1
    b = [-1.1, 0.7 + 0.4j, 0.25 - 0.6j]
    # coordinates: means, then (Re, Im) of harmonic 1, then of harmonic 2, each over the two ports
    U = np.array([a[0], b[0], a[1].real, b[1].real, a[1].imag, b[1].imag, a[2].real, b[2].real, a[2].imag, b[2].imag])
    y0, y1r, y1i, y2r, y2i = leaf.output(0.0, np.zeros(0), U)
    # Re(x e^{j h t}) Re(z e^{j k t}) = Re(x z e^{j (h + k) t}) / 2 + Re(x conj(z) e^{j (h - k) t}) / 2
    mean = a[0] * b[0] + ((a[1] * np.conj(b[1])).real + (a[2] * np.conj(b[2])).real) / 2
    first = a[0] * b[1] + b[0] * a[1] + (np.conj(a[1]) * b[2] + a[2] * np.conj(b[1])) / 2
    second = a[0] * b[2] + b[0] * a[2] + a[1] * b[1] / 2
    assert y0 == pytest.approx(mean, abs=1e-15)
    assert y1r + 1j * y1i == pytest.approx(first, abs=1e-15)
    assert y2r + 1j * y2i == pytest.approx(second, abs=1e-15)


def _harmonic_gain(leaf, s, h):
    """Complex gain from harmonic ``h``'s input envelope (its Re drives) to the output's harmonic ``h``."""
    A, B, C, D = leaf.jacobian(0.0, np.zeros(leaf.n_states), np.zeros(leaf.n_in))
    G = C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D
    re, im = 2 * h - 1, 2 * h
    return G[re, re] + 1j * G[im, re]


def test_second_harmonic_of_lowpass_and_delay():
    lp = _leaf2("lp", LowPass(500.0))
    d = 0.37 * EPS + 2 * EPS
    dl = _leaf2("dl", Delay(d))
    for Om in (0.0, 30.0, 200.0):
        s = 1j * Om
        for h in (1, 2):
            # an LTI block's harmonic h sees it at s + j h w; a delay turns harmonic h's carrier by h w d
            assert _harmonic_gain(lp, s, h) == pytest.approx(500 / (s + 1j * h * W + 500), rel=1e-9)
            err = abs(_harmonic_gain(dl, s, h) - np.exp(-(s + 1j * h * W) * d))
            assert err <= 1.1 * _pade_remainder(5, Om * d) + 1e-12, (Om, h)


def test_one_harmonic_is_the_default_and_harmonics_are_checked():
    lp = LowPass(5.0)
    d = Diagram()
    d.add("p", ProbingSignal(A0, EPS))
    d.add("f", lp)
    d.connect("p.s", "f.u")
    one = to_control(d, averaged=True)
    assert one.nstates == 3 * to_control(d).nstates
    assert to_control(d, averaged=True, harmonics=3).nstates == 7 * to_control(d).nstates
    assert "f.x_re3" in to_control(d, averaged=True, harmonics=3).state_labels
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="harmonics must be an integer >= 1"):
            linearize(d, averaged=True, harmonics=bad)
