"""The discrete sensorless block: its sampled probing primitive, its maps and its one-sample delay."""

from __future__ import annotations

import math

import numpy as np
import pytest

from blocks.maglev.digital import DIGITAL_STATES, DigitalSensorless, sampled_primitive
from blocks.maglev.plant import SIMULATION_PARAMS as P
from systems.maglev.digital_loop import digital_controller, digital_loop, samples_per_delay
from systems.maglev.sensorless import SENSORLESS_TUNING as T

IDX = {name: j for j, name in enumerate(DIGITAL_STATES)}


@pytest.mark.parametrize("n", [4, 10, 100])
def test_sampled_primitive_is_the_ripple_the_held_probing_leaves(n):
    """``Ts sum_{j<k} s_j`` minus its mean over a period equals ``eps S_d[k]`` at every sample (an identity)."""
    A0, eps = 5.0, 0.01
    Ts = eps / n
    k = np.arange(4 * n)
    s = A0 * np.sin(2 * np.pi * k * Ts / eps)
    flux = Ts * np.concatenate([[0.0], np.cumsum(s)[:-1]])  # the held probing integrated up to t_k
    ripple = flux - flux[:n].mean()
    S_d = np.array([sampled_primitive(kk * Ts, A0, eps, Ts) for kk in k])
    assert np.max(np.abs(ripple - eps * S_d)) < 1e-12 * A0 * eps
    # and it tends to the continuous S = -(A0 / 2 pi) cos(2 pi t / eps) as Ts / eps -> 0
    fine = sampled_primitive(0.3 * eps, A0, eps, eps / 1e5)
    assert abs(fine + A0 / (2 * np.pi) * math.cos(2 * np.pi * 0.3)) < 1e-4 * A0


def _equilibrium_block(**kw) -> DigitalSensorless:
    return digital_controller(1e-3, P, T.with_(R0=P.R), probing=False, **kw)


def test_the_levitated_rest_is_a_fixed_point_without_probing():
    """At rest at q = 0 with the levitation flux, exact R and current i*, one update changes nothing."""
    b = _equilibrium_block()
    i_star = P.current_eq(0.0)
    x0 = b.x0.copy()
    y, xn = b.evaluate(10.0, x0, [i_star, 0.0, 0.0])
    assert y[0] == pytest.approx(P.R * i_star, rel=1e-12)  # u_C cancels the resistive drop, nothing else
    assert np.max(np.abs(xn - x0) / (1e-12 + np.abs(x0))) < 1e-9


def test_the_command_is_applied_one_sample_later_and_is_the_state_feedback_law():
    """``u_C`` at hit k + 1 is the integral state feedback of the estimates at hit k (hand-computed)."""
    b = digital_controller(1e-3, P, T)
    x = b.x0.copy()
    i, q_ref = 0.09, -2e-4
    y0, xn = b.evaluate(0.5, x, [i, q_ref, 0.0])
    assert y0[0] == x[IDX["u_C"]]  # the output is the command stored before: no feedthrough
    lam_hat, R_hat = x[IDX["lam_hat"]], x[IDX["R_hat"]]
    S = sampled_primitive(0.5, T.A0, T.eps, 1e-3)
    lam_a = lam_hat - T.eps * S
    x2f = min(-P.k * i / lam_hat + T.eps * S * T.db(P.g) / lam_a, T.l)
    g = {name: b.param(name) for name in ("k1", "k2", "k3", "ki")}
    expected = (
        R_hat * i
        - g["k1"] * (lam_a - P.flux_eq)
        - g["k2"] * (x2f + P.c - q_ref)
        - g["k3"] * x[IDX["p_f"]]
        - g["ki"] * x[IDX["xi"]]
    )
    assert xn[IDX["u_C"]] == pytest.approx(expected, rel=1e-12)
    y1, _ = b.evaluate(0.501, xn, [i, q_ref, 0.0])
    assert y1[0] == xn[IDX["u_C"]] and y1[2] == pytest.approx(P.c + x2f, rel=1e-12)


def test_filters_use_the_exact_zero_order_hold_map():
    """The KKL's z and p_f advance as the exact solutions of their linear ODEs with held inputs."""
    Ts = 2e-3  # a slow rate, where forward Euler of p_f (pole 1000 1/s) would be unstable
    b = digital_controller(Ts, P, T)
    x = b.x0.copy()
    x[IDX["z"]], x[IDX["p_f"]] = 0.2, 0.01
    i = 0.085
    _, xn = b.evaluate(1.0, x, [i, 0.0, 0.0])
    x2f, lam_a = xn[IDX["x2f"]], xn[IDX["lam_a"]]
    a = T.gamma_p / P.m
    f = lam_a**2 / (2 * P.k) + T.force(P.k) - (T.gamma_p**2 / P.m) * x2f - P.m * P.g
    z_exact = math.exp(-a * Ts) * 0.2 + (1 - math.exp(-a * Ts)) * f / a  # z' = -a z + f, f held
    assert xn[IDX["z"]] == pytest.approx(z_exact, rel=1e-12)
    p_hat = 0.2 + T.gamma_p * x2f
    pf_exact = p_hat + (0.01 - p_hat) * math.exp(-T.a_pf * Ts)
    assert xn[IDX["p_f"]] == pytest.approx(pf_exact, rel=1e-12)


def test_flux_integrates_the_voltage_it_applied_or_the_measured_one():
    """With no flux error ``lam_hat`` gains ``Ts (R_hat y / k + v)``: ``v = u_C + s`` (command) or the sample."""
    Ts, t = 1e-3, 0.0123
    for measured, v_in in ((False, 0.0), (True, 0.77)):
        b = digital_controller(Ts, P, T, measured=measured)
        x = b.x0.copy()
        x[IDX["u_C"]] = 0.3
        _, xn = b.evaluate(t, x, [0.08, 0.0, v_in])
        s = T.A0 * math.sin(2 * math.pi * t / T.eps)
        v = v_in if measured else 0.3 + s
        assert x[IDX["e"]] == 0.0  # no flux-error estimate yet: lt = 0
        expected = x[IDX["lam_hat"]] + Ts * (x[IDX["R_hat"]] * (-P.k * 0.08) / P.k + v)
        assert xn[IDX["lam_hat"]] == pytest.approx(expected, rel=1e-12)


def test_lemma1_on_the_buffer_reads_the_delayed_sample_and_notches_the_probing():
    """A constant plus a probing-rate ripple in x2f: after 2N + 1 samples E is lam_a times the ripple N back."""
    Ts = 1e-3
    b = digital_controller(Ts, P, T.with_(start=100.0))  # gradient off: e stays 0, only the buffer moves
    N = samples_per_delay(Ts)
    x = b.x0.copy()
    Ms = 2 * N + 1
    lam = x[IDX["lam_hat"]]
    for k in range(3 * Ms):
        t = k * Ts
        S = sampled_primitive(t, T.A0, T.eps, Ts)
        lam_a = lam - T.eps * S
        target = -3e-3 + 1e-5 * math.sin(2 * math.pi * t / T.eps)  # the x2f we want the block to compute
        db_term = T.eps * S * T.db(P.g) / lam_a
        i = -(target - db_term) * lam / P.k  # y / lam_hat = target - db term
        x[IDX["lam_hat"]] = lam
        _, x = b.evaluate(t, x, [i, 0.0, 0.0])
        assert x[IDX["x2f"]] == pytest.approx(target, rel=1e-9)
    buf = x[len(DIGITAL_STATES) :]
    assert x[IDX["sum"]] == pytest.approx(buf.sum(), rel=1e-12)
    # the trapezoid mean over 2N samples has no ripple left: it is the constant
    kk = 3 * Ms - 1
    w = kk % Ms
    mean = (buf.sum() - 0.5 * (buf[w] + buf[(w + 1) % Ms])) / (2 * N)
    assert mean == pytest.approx(-3e-3, abs=1e-15)
    assert buf[(kk - N) % Ms] == pytest.approx(-3e-3 + 1e-5 * math.sin(2 * math.pi * (kk - N) * Ts / T.eps), rel=1e-9)


def test_parameters_are_checked_with_their_names():
    with pytest.raises(ValueError, match="N Ts a whole number"):
        digital_controller(1e-3).with_params(Ts=1.5e-3)
    with pytest.raises(ValueError, match="must divide d"):
        samples_per_delay(3e-3)
    with pytest.raises(ValueError, match="adc_range"):
        digital_loop(1e-3, adc_range=(1.0, 0.0))
    with pytest.raises(ValueError, match="voltage"):
        digital_loop(1e-3, voltage="applied")
    with pytest.raises(ValueError, match="dt = 0.0003 s must divide"):
        digital_loop(1e-3).check_dt(3e-4)
