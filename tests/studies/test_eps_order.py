"""The ``eps-order`` study: claim 1's order in eps, on a short version, and its parts.

The short version: 1/eps = 300, 1000, 3000 Hz, 3 s runs, errors over [2, 3] s, the fixed and the
scaled gains, noise-free and with two noise seeds (18 runs, a few seconds compiled). The bounds come
from the analysis in the study's docstring; the measured values are quoted beside each.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from studies import eps_order, run_study
from studies.settings import SettingError
from systems.maglev.loops import paper_loop
from systems.maglev.observer import SIMULATION_TUNING

T = SIMULATION_TUNING
SHORT = {
    "inv_eps": [300, 1000, 3000],
    "t_final": 3.0,
    "window_start": 2.0,
    "schemes": ["fixed", "scaled"],
    "pulse": False,
    "seeds": [1, 2],
    "noise_schemes": ["fixed", "scaled"],
    "tail": 3,
}


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    out = tmp_path_factory.mktemp("eps_order")
    run_study("eps-order", out, SHORT)
    return out, json.loads((out / "summary.json").read_text())["headline"]


def _order(h, group, metric, part="all"):
    return h["orders"][group][metric][part]["value"]


def _floors(h, scheme):
    return [r for r in h["floors"] if r["scheme"] == scheme]


# -- the short study (slow: 18 runs) ---------------------------------------------------------------
@pytest.mark.slow
def test_fixed_gamma_leaves_the_tracking_lag_floor(short):
    _, h = short
    # the lag copy does not depend on eps at all (its gradient and the motion are the same): measured 0.005
    assert abs(_order(h, "sine/fixed", "max_lag")) < 0.03
    for r in _floors(h, "fixed"):
        # sup|yv'| / (gamma <S^2>), the first-order lag; the max also picks the ripple of gamma S^2, of
        # relative size gamma <S^2> eps / (4 pi) <= 1.3 % here (measured 0.5 %, 0.4 %, 0.7 %)
        assert r["lag max [m]"] == pytest.approx(r["predicted [m]"], rel=0.03)
        assert r["delay max [m]"] == pytest.approx(r["predicted d sup|yv'| [m]"], rel=0.03)  # measured <= 1 %
    smallest = _floors(h, "fixed")[-1]
    # the total is the floor plus the delay (d gamma <S^2> = 0.16 of it at 1/3000) and the regressand
    # (1.5 %): within [0.8, 1.25] of the floor, measured 1.17; the fixed-gain order is far below 1
    assert 0.8 < smallest["total max [m]"] / smallest["predicted [m]"] < 1.25
    assert _order(h, "sine/fixed", "max_yv") < 0.6  # measured 0.45
    for k in ("max_lam", "max_R"):  # driven by yv_tilde with eps-free gains: the same floor (0.44, 0.38)
        assert _order(h, "sine/fixed", k) < 0.6


@pytest.mark.slow
def test_gamma_scaled_as_one_over_eps_removes_the_floor(short):
    _, h = short
    assert _order(h, "sine/scaled", "max_lag") == pytest.approx(1.0, abs=0.03)  # measured 0.997
    for r in _floors(h, "scaled"):
        assert r["lag max [m]"] == pytest.approx(r["predicted [m]"], rel=0.03)  # measured <= 1.3 %
    # lag and delay are O(eps), the regressand O(eps) to O(eps^2): the sum O(eps) (measured 1.07, rms 1.02)
    assert 0.9 < _order(h, "sine/scaled", "max_yv") < 1.3
    assert 0.9 < _order(h, "sine/scaled", "rms_yv") < 1.3
    for k in ("max_lam", "max_R", "max_p"):  # with gamma_R, gamma_lambda, gamma_p fixed (1.06, 1.00, 0.99)
        assert 0.85 < _order(h, "sine/scaled", k) < 1.2
    fixed, scaled = _floors(h, "fixed")[-1], _floors(h, "scaled")[-1]
    # at 1/3000: floor / 10 + delay + regressand against the fixed floor, 0.33 at most (measured 0.24)
    assert scaled["total max [m]"] < 0.35 * fixed["total max [m]"]


@pytest.mark.slow
def test_the_sources_have_their_orders(short):
    _, h = short
    for scheme in ("fixed", "scaled"):
        g = f"sine/{scheme}"
        assert _order(h, g, "max_delay") == pytest.approx(1.0, abs=0.03)  # d sup|yv'|: measured 0.999, 0.996
        assert _order(h, g, "max_lemma1") == pytest.approx(2.0, abs=0.05)  # Lemma 1: measured 2.005
    # at fixed gamma the regressand's effect on yv_hat is O(eps^2) (gamma eps^2 ripple): measured 1.89
    assert _order(h, "sine/fixed", "max_regressand") > 1.7


@pytest.mark.slow
def test_noise_held_whole_periods_is_not_reduced_by_eps(short):
    _, h = short
    # each noise step leaves a 2d transient in Y as large as the noise; the gradient turns it into an
    # error ~ gamma A0 k |step| / (8 pi^2): free of eps at fixed gamma, ~ 1/eps with gamma ~ 1/eps. The
    # same noise samples at every eps (held 0.1 s, counter-based stream) make each seed's slope sharp.
    fixed = h["noisy_orders"]["fixed"]["max_yv"]["all"]["value"]
    scaled = h["noisy_orders"]["scaled"]["max_yv"]["all"]["value"]
    assert abs(fixed) < 0.1  # measured 0.004
    assert scaled == pytest.approx(-1.0, abs=0.1)  # measured -0.97


@pytest.mark.slow
def test_the_report_gives_the_verdict_and_its_figures(short):
    out, h = short
    text = (out / "report.md").read_text()
    assert "**holds** as O(eps)" in text and "**does not hold** as O(eps): the lag floor" in text
    assert any("scaled" in line and "holds" in line for line in h["verdict"])
    for name in ("sources", "estimates"):
        assert (out / f"{name}.png").exists()


# -- parts (fast) ----------------------------------------------------------------------------------
def test_log_slope_is_exact_on_a_power_law_and_refuses_non_positive_values():
    eps = np.array([1e-2, 3e-3, 1e-3, 3e-4])
    e = eps_order.log_slope(eps, 2.0 * eps**1.5)
    assert e.value == pytest.approx(1.5, abs=1e-12) and e.high - e.low < 1e-9
    rng = np.random.default_rng(0)
    noisy = eps_order.log_slope(eps, 2.0 * eps**1.5 * np.exp(0.1 * rng.standard_normal(eps.size)))
    assert noisy.low < 1.5 < noisy.high
    assert math.isnan(eps_order.log_slope(eps, [1.0, 0.0, 1.0, 1.0]).value)


def test_the_schemes_are_the_papers_at_its_eps():
    for scheme in eps_order.SCHEMES:
        assert eps_order.tuning_for(T.eps, scheme, T.n) == T
    scaled, every = eps_order.tuning_for(T.eps / 10, "scaled", 10), eps_order.tuning_for(T.eps / 10, "scaled-all", 10)
    assert scaled.gamma == pytest.approx(10 * T.gamma, rel=1e-12) and scaled.gamma_R == T.gamma_R
    assert every.gamma_R == pytest.approx(10 * T.gamma_R) and every.gamma_lambda == pytest.approx(10 * T.gamma_lambda)
    assert every.gamma_p == T.gamma_p  # the KKL gain is never scaled


@pytest.mark.parametrize(
    "change, message",
    [
        ({"noise_hold": 0.105}, "noise_hold"),  # 31.5 periods at 300 Hz: not blind to the demodulation
        ({"tail": 5, "inv_eps": [300, 1000, 3000]}, "tail"),
        ({"window_start": 5.0}, "window_start"),
        ({"inv_eps": [300, 1000]}, "inv_eps"),
        ({"t_final": 5.00001}, "t_final"),
        ({"schemes": []}, "schemes"),
    ],
)
def test_settings_that_cannot_run_are_refused(change, message):
    with pytest.raises(SettingError, match=message):
        eps_order.SETTINGS.resolve(change, study="eps-order")


def test_the_exact_regressands_are_built_from_the_true_position():
    # Y_late = S(t - d) eps yv(t - d) and Y_now = S(t) eps yv(t), yv = q - c, to rounding
    loop = paper_loop(tuning=T)
    eps_order.add_exact_regressands(loop, T)
    dt = T.eps / 20
    res = loop.run(0.2, dt, record=["q", "x_S.S", "Y_now.y", "Y_late.y"], engine="interpreted")
    theta = T.eps * (res["q"] - loop.params.c)
    n = round(T.d / dt)
    np.testing.assert_allclose(res["Y_now.y"], res["x_S.S"] * theta, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(res["Y_late.y"][n:], res["x_S.S"][n:] * theta[:-n], rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(res["Y_late.y"][:n], res["x_S.S"][:n] * theta[0], rtol=1e-12)  # the rest history
