"""The sliding-window baseline: the open-loop filter on synthetic signals, the observer on the plant."""

import math

import numpy as np
import pytest

from blocks import Constant, Function, ProbingSignal, Sum
from blocks.maglev import IDA_PBC_GAINS, IDAPBC, SIMULATION_PARAMS, LevitatedBall
from systems import Diagram, DiagramError, simulate
from systems.maglev.observer import SIMULATION_TUNING, AdaptiveObserver
from systems.maglev.sliding_window import (
    SLIDING_WINDOW_TUNING,
    SlidingWindowObserver,
    SlidingWindowTuning,
    SlidingWindowVirtualOutput,
)

P = SIMULATION_PARAMS
A0, EPS, N_WIN = 1.0, 1.0 / 300.0, 5
W = N_WIN * EPS
OMEGA = 2.0 * math.pi / EPS
MEAN_S2 = A0**2 / (8.0 * math.pi**2)


def _synthetic(yv_fn, params, t_final=0.1, steps_per_period=20):
    """The filter fed ``y = y_avg + eps S yv(t)``; ``yv_fn(t, p)`` is numba-compilable."""

    def y_of(t, u, p, y):
        # u = S; p = (y_avg, eps, yv parameters...)
        y[0] = p[0] + p[1] * u[0] * yv_fn(t, p)

    d = Diagram()
    d.add("probe", ProbingSignal(A0, EPS))
    d.add("src", Function(y_of, params=params))
    d.add("sw", SlidingWindowVirtualOutput(A0, EPS, N_WIN))
    d.connect("probe.S", "src.u", "sw.S")
    d.connect("src.y", "sw.y")
    return simulate(d, t_final, EPS / steps_per_period, record=["sw.y_avg_hat", "sw.yv_hat"])


def _const(t, p):
    return p[2]


def _ramp(t, p):
    return p[2] + p[3] * t


def _sine(t, p):
    return p[2] + p[3] * math.sin(p[4] * t)


def test_constant_virtual_output_is_exact_once_the_windows_are_full():
    y_avg, yv = -5e-4, -5e-3
    res = _synthetic(_const, {"y_avg": y_avg, "eps": EPS, "yv": yv})
    t = res.t
    one, two = t >= W - 1e-12, t >= 2 * W - 1e-12
    # For t >= w the window spans whole probing periods. RK4 on the moving
    # integral of a feed-forward integrand is Simpson's rule, exact for the
    # trigonometric polynomials of degree < 20 met here: only round-off remains.
    np.testing.assert_allclose(res["sw.y_avg_hat"][one], y_avg, rtol=1e-12, atol=0)
    # yv_hat averages y - y_avg_hat over the window before: exact after two windows...
    np.testing.assert_allclose(res["sw.yv_hat"][two], yv, rtol=1e-10, atol=0)
    # ...and not before (while y_avg_hat is still filling), so the two-window claim is sharp
    between = one & ~two
    assert np.abs(res["sw.yv_hat"][between] - yv).max() > 0.1 * abs(yv)


@pytest.mark.parametrize("steps_per_period", [20, 40])
def test_ramp_lags_half_a_window_with_a_double_frequency_ripple(steps_per_period):
    # yv = yv0 + r t. By parts over whole periods, Z_w[t S] = w SS(t) with SS the
    # zero-mean primitive of S, and S^2 = <S^2> (1 + cos 2 omega t), so exactly:
    #   y_avg_hat = y_avg + eps r SS(t),   SS = -(A0 eps / 4 pi^2) sin(omega t)
    #   yv_hat    = yv(t - w/2) + (r eps / 4 pi) sin(2 omega t)
    y_avg, yv0, r = -5e-4, -5e-3, 0.02
    res = _synthetic(_ramp, {"y_avg": y_avg, "eps": EPS, "yv0": yv0, "r": r}, steps_per_period=steps_per_period)
    t = res.t
    one, two = t >= W - 1e-12, t >= 2 * W - 1e-12
    SS = -(A0 * EPS / (4 * math.pi**2)) * np.sin(OMEGA * t)
    yv_pred = yv0 + r * (t - W / 2) + (r * EPS / (4 * math.pi)) * np.sin(2 * OMEGA * t)
    err_avg = np.abs(res["sw.y_avg_hat"] - (y_avg + EPS * r * SS))[one].max()
    err_v = np.abs(res["sw.yv_hat"] - yv_pred)[two].max()
    # RK4's O(dt^4) residual: 3e-10 at 20 steps per period, /16 at 40. Both
    # bounds are far below the lag r w / 2 = 1.7e-4 and the ripple 5.3e-6 they resolve.
    assert err_avg < 1e-12
    assert err_v < 1e-9 * (20 / steps_per_period) ** 4
    lag_effect = np.abs(res["sw.yv_hat"] - (yv0 + r * t))[two]
    assert lag_effect.min() > 0.9 * r * W / 2


class _Phasors:
    """Real signals as sums ``sum c e^{j nu t}`` over integer combinations ``nu = a Omega + b omega``."""

    def __init__(self, Om, terms):
        self.Om, self.terms = Om, dict(terms)

    def nu(self, key):
        return key[0] * self.Om + key[1] * OMEGA

    def __add__(self, other):
        out = dict(self.terms)
        for k, c in other.terms.items():
            out[k] = out.get(k, 0) + c
        return _Phasors(self.Om, out)

    def scale(self, s):
        return _Phasors(self.Om, {k: s * c for k, c in self.terms.items()})

    def __mul__(self, other):
        out = {}
        for k1, c1 in self.terms.items():
            for k2, c2 in other.terms.items():
                k = (k1[0] + k2[0], k1[1] + k2[1])
                out[k] = out.get(k, 0) + c1 * c2
        return _Phasors(self.Om, out)

    def window(self, w):
        # Z_w[e^{j nu t}] = sinc(nu w / 2) e^{-j nu w / 2} e^{j nu t}, exactly
        out = {}
        for k, c in self.terms.items():
            x = self.nu(k) * w / 2
            out[k] = c * (1.0 if x == 0 else math.sin(x) / x) * np.exp(-1j * x)
        return _Phasors(self.Om, out)

    def __call__(self, t):
        return sum((c * np.exp(1j * self.nu(k) * t) for k, c in self.terms.items()), np.zeros_like(t)).real


def test_slow_sine_matches_the_exact_window_algebra_and_lags_half_a_window():
    y_avg, yv0, A, f = -5e-4, -5e-3, 1e-3, 5.0
    Om = 2 * math.pi * f
    res = _synthetic(_sine, {"y_avg": y_avg, "eps": EPS, "yv0": yv0, "A": A, "Om": Om}, t_final=0.3)
    t = res.t
    two = t >= 2 * W - 1e-12
    # The filter's definition evaluated exactly on sums of sinusoids: an
    # independent computation of y_avg_hat = Z_w[y], yv_hat = Z_w[(y - y_avg_hat) S] / (eps <S^2>).
    S = _Phasors(Om, {(0, 1): -A0 / (4 * math.pi), (0, -1): -A0 / (4 * math.pi)})
    yv = _Phasors(Om, {(0, 0): yv0, (1, 0): A / 2j, (-1, 0): -A / 2j})
    y = _Phasors(Om, {(0, 0): y_avg}) + (S * yv).scale(EPS)
    dev = y + y.window(W).scale(-1.0)
    yv_hat = (dev * S).window(W).scale(1.0 / (EPS * MEAN_S2))
    # Only RK4's O(dt^4) residual remains (as for the ramp: ~1e-10), against a
    # 2 omega ripple of A Omega eps / 4 pi = 8.3e-6 and a lag effect of 2.6e-4.
    np.testing.assert_allclose(res["sw.yv_hat"][two], yv_hat(t)[two], rtol=0, atol=1e-9)
    # The lag: yv_hat follows yv(t - w/2), attenuated by sinc(Omega w / 2) = 0.989.
    late = np.abs(res["sw.yv_hat"] - (yv0 + A * np.sin(Om * t)))[two].max()
    x = Om * W / 2
    delayed = np.abs(res["sw.yv_hat"] - (yv0 + A * math.sin(x) / x * np.sin(Om * (t - W / 2))))[two].max()
    assert late > 0.9 * A * Om * W / 2  # 2.6e-4: the half-window lag at the sine's top slope
    assert delayed < 1.1 * A * Om * EPS / (4 * math.pi)  # only the ripple is left


# -- the observer on the plant ---------------------------------------------------------------------------------------


def _state_feedback_loop(observer):
    """IDA-PBC with the true states (Section VI-A), q_ref = 0; the observer watches u and i.

    The plant starts on the averaged equilibrium: the flux is lambda = lambda_avg + eps S
    and S(0) = -A0 / 2 pi, so lambda(0) = sqrt(2kmg) - eps A0 / 2 pi puts the mean flux at
    sqrt(2kmg). From the paper's (sqrt(2kmg), 0, 0) the mean flux starts eps A0 / 2 pi off,
    which rings the loop's lightly damped mode (poles -1.0 +- 97.9j, 15.6 Hz) for seconds;
    a 5-period window (16.7 ms, a quarter of that mode's period) passes it into yv_hat as
    a 4e-4 m ripple (docs/baselines.md).
    """
    d = Diagram()
    d.add("ball", LevitatedBall(P, x0=(P.flux_eq - EPS * A0 / (2 * math.pi), 0.0, 0.0)))
    d.add("probe", ProbingSignal(A0, EPS))
    d.add("ctrl", IDAPBC(P, **IDA_PBC_GAINS))
    d.add("R", Constant(P.R))
    d.add("ref", Constant(0.0))
    d.add("u", Sum("++"))
    d.add("obs", observer)
    for name in ("lam", "q", "p", "i"):
        d.connect(f"ball.{name}", f"ctrl.{name}")
    d.connect("R.y", "ctrl.R")
    d.connect("ref.y", "ctrl.q_ref")
    d.connect("ctrl.u", "u.u1")
    d.connect("probe.s", "u.u2")
    d.connect("u.y", "ball.u", "obs.u")
    d.connect("ball.i", "obs.i")
    return d


def _linear_virtual_output():
    """What the demodulation sees on the linearized loop: ``-omega Im G(j omega)``.

    G is the transfer from the probing voltage to the ripple of y = lambda (q - c) of the
    closed loop linearized at (sqrt(2kmg), 0, 0). With s = A0 sin(omega t) the ripple is
    A0 |G| sin(omega t + phi), and <y S> / (eps <S^2>) = -omega |G| sin(phi). The ideal
    G = yv / (j omega) gives yv; the mechanics and the controller's feedback of the flux
    ripple add the O(eps^2) terms the averaging analysis drops.
    """
    Kp, alpha = IDA_PBC_GAINS["Kp"], IDA_PBC_GAINS["alpha"]
    lam, yv = P.flux_eq, -P.c
    A = np.array([[-Kp / alpha, -Kp, -(alpha / P.m + Kp)], [0.0, 0.0, 1.0 / P.m], [lam / P.k, 0.0, 0.0]])
    B, C = np.array([1.0, 0.0, 0.0]), np.array([yv, lam, 0.0])
    G = C @ np.linalg.solve(1j * OMEGA * np.eye(3) - A, B)
    return -OMEGA * G.imag


RECORD = ["ball.lam", "ball.q", "ball.p", "ball.i", "obs.lam_hat", "obs.q_hat", "obs.p_hat", "obs.R_hat"]
TUNING = SLIDING_WINDOW_TUNING.with_(lam0=0.8 * P.flux_eq, p0=5e-3)  # 20 % off in flux, off in momentum


@pytest.fixture(scope="module")
def runs():
    loop = _state_feedback_loop(SlidingWindowObserver(P, TUNING))
    true_R = simulate(loop, 0.6, EPS / 20, record=RECORD)
    wrong_R = simulate(loop, 0.6, EPS / 20, record=RECORD, params={"obs.pebo.R": 1.2 * P.R})
    return true_R, wrong_R


def _settled(res):
    return res.t >= 0.4


def test_observer_converges_with_the_true_resistance_to_the_predicted_second_order_bias(runs):
    res, _ = runs
    m = _settled(res)
    dq = res["obs.q_hat"] - res["ball.q"]
    dlam = res["obs.lam_hat"] - res["ball.lam"]
    dp = res["obs.p_hat"] - res["ball.p"]
    # From 0.16 Wb and 5e-3 kg m/s of initial error the estimates settle within 0.4 s.
    yv_pred = _linear_virtual_output()
    bias_q = yv_pred - (-P.c)  # -1.9e-5 m: 0.38 % of |yv|
    lam_bias = P.flux_eq * (-P.c / yv_pred - 1.0)  # lam_hat = Z_w[y] / yv_hat ~ lambda yv / yv_hat
    # KKL error: e_z' = -(gamma_p/m) e_z + (lam_hat^2 - lam^2)/2k - (gamma_p^2/m) e_yv, and
    # p_hat - p = e_z + gamma_p e_yv: the yv_hat bias cancels in steady state.
    p_bias = (P.m / TUNING.gamma_p) * (2 * P.flux_eq * lam_bias + lam_bias**2) / (2 * P.k)
    # 10 %: the linearization at q = 0 against a ball that moves by < 1e-7 m, and the
    # ripple left in the estimates (< 1e-6 m on yv_hat, times gamma_p = 30 on p_hat).
    assert abs(dq[m].mean() - bias_q) < 0.1 * abs(bias_q)
    assert abs(dlam[m].mean() - lam_bias) < 0.1 * abs(lam_bias)
    assert abs(dp[m].mean() - p_bias) < 0.1 * abs(p_bias) + 2e-6
    assert np.abs(dq[m] - bias_q).max() < 2e-6
    assert np.abs(dlam[m]).max() < 0.005 * P.flux_eq
    np.testing.assert_array_equal(res["obs.R_hat"], P.R)


def test_observer_is_biased_by_the_lag_times_the_resistance_drift_with_a_20_percent_wrong_R(runs):
    true_R, wrong_R = runs
    m = _settled(true_R)
    # R enters neither the virtual output nor the plant (state feedback): q_hat is unchanged.
    np.testing.assert_array_equal(wrong_R["obs.q_hat"], true_R["obs.q_hat"])
    np.testing.assert_array_equal(wrong_R["obs.R_hat"], 1.2 * P.R)
    # With R_hat = 1.2 R, theta = lambda - xi drifts at (R_hat - R) i; theta_hat follows it
    # through Z_w (w/2), the filter (alpha) and the gradient (1/gamma), so the flux lags by
    # -(R_hat - R) i (w/2 + alpha + 1/gamma) = -1.55e-3 Wb (1.5 %).
    i = true_R["ball.i"][m].mean()
    lag = N_WIN * EPS / 2 + TUNING.alpha + 1.0 / TUNING.gamma
    pred = -(0.2 * P.R) * i * lag
    extra = (wrong_R["obs.lam_hat"] - true_R["obs.lam_hat"])[m]
    # 3 %: the yv_hat bias (0.4 %) scales the regression, i varies by < 0.1 %.
    assert abs(extra.mean() - pred) < 0.03 * abs(pred)
    assert np.ptp(extra) < 0.05 * abs(pred)  # a constant bias, not a drift
    # and the momentum through the KKL error: (m / gamma_p) (lam_hat^2 - lam^2) / 2k
    lam = true_R["ball.lam"][m].mean()
    dlam_true = (true_R["obs.lam_hat"] - true_R["ball.lam"])[m].mean()
    dlam_wrong = dlam_true + pred
    p_pred = (
        (P.m / TUNING.gamma_p)
        * ((2 * lam * dlam_wrong + dlam_wrong**2) - (2 * lam * dlam_true + dlam_true**2))
        / (2 * P.k)
    )
    p_extra = (wrong_R["obs.p_hat"] - true_R["obs.p_hat"])[m].mean()
    assert abs(p_extra - p_pred) < 0.05 * abs(p_pred)


def test_ports_match_the_adaptive_observer():
    sw = SlidingWindowObserver(P)
    ad = AdaptiveObserver(P, SIMULATION_TUNING)
    assert [p.name for p in sw.inputs] == [p.name for p in ad.inputs] == ["u", "i"]
    assert [p.name for p in sw.outputs] == [p.name for p in ad.outputs]


def test_tuning_defaults_are_the_quoted_gains():
    T = SLIDING_WINDOW_TUNING
    assert (T.n, T.eps, T.alpha, T.gamma) == (5, 1.0 / 300.0, 0.01, 50.0)
    assert T.t_start == pytest.approx(2 * 5 / 300.0, rel=1e-12)
    assert SlidingWindowTuning(R=3.0).R == 3.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"A0": 0.0}, r"SlidingWindowVirtualOutput: parameter A0 must be > 0, got 0.0"),
        ({"eps": -1.0}, r"SlidingWindowVirtualOutput: parameter eps must be > 0"),
        ({"n": 2.5}, r"SlidingWindowVirtualOutput: parameter n must be a positive integer, got 2.5"),
        ({"n": 0}, r"parameter n must be a positive integer, got 0"),
    ],
)
def test_filter_rejects_bad_parameters(kwargs, match):
    args = {"A0": A0, "eps": EPS, "n": N_WIN, **kwargs}
    with pytest.raises(ValueError, match=match):
        SlidingWindowVirtualOutput(**args)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"alpha": 0.0}, r"SlidingWindowTuning: parameter alpha must be > 0"),
        ({"gamma": -50.0}, r"SlidingWindowTuning: parameter gamma must be > 0"),
        ({"l": 1e-3}, r"SlidingWindowTuning: parameter l must be < 0"),
        ({"R": 0.0}, r"SlidingWindowTuning: parameter R must be > 0"),
        ({"n": 1.5}, r"SlidingWindowTuning: parameter n must be a positive integer"),
    ],
)
def test_tuning_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SlidingWindowTuning(**kwargs)


def test_observer_rejects_a_wrong_tuning_type_and_a_window_off_the_grid():
    with pytest.raises(TypeError, match=r"SlidingWindowObserver: tuning must be a SlidingWindowTuning"):
        SlidingWindowObserver(P, SIMULATION_TUNING)
    d = Diagram()
    d.add("probe", ProbingSignal(A0, EPS))
    d.add("sw", SlidingWindowVirtualOutput(A0, EPS, N_WIN))
    d.connect("probe.s", "sw.y")
    d.connect("probe.S", "sw.S")
    # w = 5/300 s is 16.67 steps of 1e-3 s: the engine names the window and valid steps
    with pytest.raises(DiagramError, match=r"block 'sw.avg': delay of input 'u' = 0.0166667 s is 16.6667 steps"):
        simulate(d, 0.05, 1e-3)
