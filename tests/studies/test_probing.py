"""The ``probing`` study: its gain rules, fixed power and error split on known signals, its verdict rule,
and a short run checked against the linear noise prediction.

The short run: the simulation column's observer under state feedback, the eps sweep at 1/eps = 100,
300 (nominal) and 500 Hz, the paper's gains, noise-free and two seeds of 3 mA noise sampled at 10 kHz,
3 s each (9 runs, one compile).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from blocks.maglev import SIMULATION_PARAMS
from studies import run_study
from studies.metrics import Estimate
from studies.probing import SETTINGS, cases, claim_verdict, points, split_error, tuning_at
from studies.settings import SettingError
from systems.maglev.observer import EXPERIMENT_TUNING, SIMULATION_TUNING
from systems.maglev.sensorless import SENSORLESS_TUNING


def _settings(**changes):
    return SETTINGS.resolve(changes, study="probing")


# -- the rules -----------------------------------------------------------------------------------
@pytest.mark.parametrize("column, T0", [("simulation", SIMULATION_TUNING), ("experiment", EXPERIMENT_TUNING)])
def test_scaled_rule_keeps_the_averaging_ratio_and_fixed_keeps_the_gains(column, T0):
    ratio0 = T0.gamma * T0.mean_S2 * T0.eps  # 0.164 (simulation), 0.308 (rig)
    for eps, A0 in ((T0.eps / 5, T0.A0), (T0.eps * 2, 3 * T0.A0), (T0.eps, 0.5 * T0.A0)):
        t = tuning_at(column, "observer", eps, A0, "scaled")
        # <S^2> = A0^2 / (8 pi^2) from the definition of S, not from the tuning's property
        assert t.gamma * A0**2 / (8 * math.pi**2) * eps == pytest.approx(ratio0, rel=1e-12)
        f = tuning_at(column, "observer", eps, A0, "fixed")
        assert (f.gamma, f.gamma_R, f.gamma_lambda, f.gamma_p, f.a) == (
            T0.gamma, T0.gamma_R, T0.gamma_lambda, T0.gamma_p, T0.a
        )  # fmt: skip
        assert (t.gamma_R, t.gamma_lambda, t.gamma_p) == (T0.gamma_R, T0.gamma_lambda, T0.gamma_p)
    # at fixed A0 the scaled rule is the eps-order study's gamma ~ 1/eps
    assert tuning_at(column, "observer", T0.eps / 10, T0.A0, "scaled").gamma == pytest.approx(10 * T0.gamma)


def test_scheme_rules_keep_the_rate_or_the_rate_times_eps():
    S0 = SENSORLESS_TUNING
    for eps in (0.02, 0.005, 0.002):
        assert tuning_at("simulation", "scheme", eps, 5.0, "fixed").rate == S0.rate
        assert tuning_at("simulation", "scheme", eps, 5.0, "scaled").rate * eps == pytest.approx(S0.rate * S0.eps)


def test_fixed_power_keeps_the_current_ripple_amplitude():
    s = _settings()
    P = SIMULATION_PARAMS
    for column, loop in (("simulation", "observer"), ("experiment", "observer"), ("simulation", "scheme")):
        power = [p for p in points(s, column, loop) if p["sweep"] == "power"]
        assert len(power) >= 5
        # the current ripple eps A0 (c - q) / (2 pi k) at q = 0: the same at every eps
        ripple = [p["eps"] * p["A0"] * P.c / (2 * math.pi * P.k) for p in power]
        assert np.ptp(ripple) < 1e-12 * max(ripple)
        assert len({p["eps"] for p in power}) == len(power)


def test_cases_run_noise_free_and_per_seed():
    s = _settings(columns=["simulation"], loops=["observer"], sweeps=["A0"], rules=["fixed"], seeds=[1, 2])
    todo = cases(s)
    assert len(todo) == 4 * 3  # four amplitudes, quiet + two seeds (no low-noise runs on the A0 sweep)
    assert {(c["level"], c["seed"]) for c in todo} == {("quiet", 0), ("noisy", 1), ("noisy", 2)}
    assert sorted({c["A0"] for c in todo}) == [0.5, 1.0, 2.0, 4.0]


def test_settings_refuse_an_eps_that_is_not_whole_steps_or_too_short():
    with pytest.raises(SettingError, match="sim_eps"):
        _settings(sim_eps=[1 / 310])  # 96.77 steps of 1/30000 s
    with pytest.raises(SettingError, match="at least 20"):
        _settings(sim_eps=[1 / 3000])  # 10 steps


# -- the error split ----------------------------------------------------------------------------------
def test_split_error_separates_offset_ripple_and_slow_wander():
    t = np.arange(0.0, 2.0, 1e-4)
    eps = 0.01
    e = (
        2e-4
        + 1e-4 * np.sin(2 * np.pi * 0.5 * t)
        + 3e-4 * np.sin(2 * np.pi * t / eps)
        + 1e-4 * np.sin(4 * np.pi * t / eps)
    )
    m = t >= 1.0
    out = split_error(t, e, eps, m)
    # a one-period average removes the probing harmonics exactly and passes the 0.5 Hz wander (gain
    # sinc(pi 0.5 eps) = 1 - 4e-5): bias 2e-4 + the wander's mean over [1, 2) s (-2/pi 1e-4)
    assert out["bias"] == pytest.approx(2e-4 - 2e-4 / math.pi, rel=1e-3)
    assert out["jitter"] == pytest.approx(math.sqrt((3e-4**2 + 1e-4**2) / 2), rel=1e-3)
    slow = 2e-4 + 1e-4 * np.sin(2 * np.pi * 0.5 * (t - eps / 2))  # the causal average lags eps / 2
    assert out["slow"] == pytest.approx(float(np.sqrt(np.mean(slow[m] ** 2))), rel=1e-3)
    assert out["total"] ** 2 == pytest.approx(out["slow"] ** 2 + out["jitter"] ** 2, rel=1e-3)


def test_claim_verdict_needs_disjoint_intervals():
    E = lambda v, w: Estimate(v, v - w, v + w, 0.95, 3)  # noqa: E731
    rows = [{"eps": 0.01, "noisy": {"slow": E(2.0, 0.1), "jitter": E(1.0, 0.1)}}]
    rows.append({"eps": 0.002, "noisy": {"slow": E(1.0, 0.1), "jitter": E(3.0, 0.1)}})
    assert claim_verdict(rows, "noisy")["verdict"] == "holds"
    rows[1]["noisy"]["jitter"] = E(3.0, 2.5)  # overlaps
    v = claim_verdict(rows, "noisy")
    assert (v["verdict"], v["more_accurate"], v["more_jittery"]) == ("holds in part", True, False)
    rows[1]["noisy"]["slow"] = E(3.0, 0.1)
    assert claim_verdict(rows, "noisy")["verdict"] == "does not hold"


# -- a short run -------------------------------------------------------------------------------------
SHORT = {
    "columns": ["simulation"],
    "loops": ["observer"],
    "sweeps": ["eps"],
    "rules": ["fixed"],
    "sim_eps": [1 / 100, 1 / 500],
    "seeds": [1, 2],
    "t_final": 3.0,
    "low_noise": 0.0,
}


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    out = tmp_path_factory.mktemp("probing")
    run_study("probing", out, SHORT, jobs=0, progress=False)
    return out, json.loads((out / "summary.json").read_text())["headline"]


@pytest.mark.slow
def test_short_run_writes_its_files(short):
    out, h = short
    assert (out / "report.md").read_text().startswith("# Study `probing`")
    assert (out / "observer_simulation.png").stat().st_size > 10_000
    assert set(h["verdicts"]) == {"simulation/eps/fixed/quiet", "simulation/eps/fixed/noisy"}


@pytest.mark.slow
def test_noise_free_estimate_is_more_accurate_at_higher_frequency(short):
    _, h = short
    rows = h["tables"]["simulation/observer/eps/fixed"]
    assert [round(1 / r["eps"]) for r in rows] == [100, 300, 500]
    slow = [r["quiet"]["slow"] for r in rows]
    # the Lemma 1 remainder and the lag of the 15.6 Hz mode through Z_2d fall with eps: measured
    # 0.199, 0.0245, 0.0126 mm; the bound asks for a factor 4 over the sweep and a monotone fall
    assert slow[0] > slow[1] > slow[2] and slow[0] > 4 * slow[2]
    assert h["verdicts"]["simulation/eps/fixed/quiet"]["more_accurate"]


@pytest.mark.slow
def test_noisy_error_follows_the_linear_noise_prediction(short):
    _, h = short
    T, k = SIMULATION_TUNING, SIMULATION_PARAMS.k
    sigma2, hold = 0.003**2 / 3, 1e-4  # uniform +-3 mA, sampled every 1e-4 s
    for r in h["tables"]["simulation/observer/eps/fixed"]:
        eps = r["eps"]
        x = math.pi * hold / eps
        # demodulated noise: rms(q_hat - q) = (k / eps) sqrt(gamma sigma^2 T / 2) |sinc(pi T / eps)|
        # (the paper-observer study's analysis): 0.49, 1.46, 2.43 mm; measured 0.55, 1.38, 2.34 mm.
        # 2 seeds x 1 s at a correlation time 1 / (gamma <S^2>) = 20 ms: a sampling spread near 10 %
        predicted = (k / eps) * math.sqrt(T.gamma * sigma2 * hold / 2) * abs(math.sin(x) / x)
        assert r["noisy"]["total"]["value"] == pytest.approx(predicted, rel=0.3)
    # so at the paper's gains the noise makes the higher frequency less accurate and more jittery
    v = h["verdicts"]["simulation/eps/fixed/noisy"]
    assert v["jitter"][1] > v["jitter"][0] and v["slow"][1] > v["slow"][0]


def test_low_noise_runs_on_the_observer_eps_sweeps_only():
    s = _settings(columns=["simulation"], rules=["fixed"], seeds=[1])
    low = [c for c in cases(s) if c["level"] == "low"]
    assert {(c["loop"], c["sweep"]) for c in low} == {("observer", "eps"), ("observer", "power")}
    assert {c["noise"] for c in low} == {s["low_noise"]}


@pytest.mark.slow
def test_noise_free_bias_is_the_ball_ripple_read_through_the_controller(short):
    _, h = short
    P = SIMULATION_PARAMS
    lam = math.sqrt(2 * P.k * P.m * P.g)
    # the window [2, 3) s holds q* = -1 mm: |x2| = 6 mm. The IDA-PBC feeds the ripple's momentum back,
    # u~ = -(alpha/m + Kp) p~, so the flux gains -(alpha + Kp m) x2~ in phase with S: y's S-coefficient
    # is x2 - db (1 + (alpha + Kp m) |x2| / lambda*) = x2 - 3.93 db, db = g eps^2 / (2 pi^2)
    factor = 1 + (33.4 + 200.7 * P.m) * 6e-3 / lam
    for r in h["tables"]["simulation/observer/eps/fixed"]:
        predicted = -factor * P.g * r["eps"] ** 2 / (2 * math.pi**2)
        # plus the gradient's lag behind the ball still settling from the step at 1 s: the slowest pole
        # -4 1/s leaves 1 mm e^-4 = 18 um moving at 73 um/s at 2 s, a lag 73 um/s / (gamma <S^2>) = 1.5 um
        # at every eps. Measured -0.1953, -0.0202, -0.00669 mm against -0.1955, -0.0217, -0.00782 mm
        assert r["quiet"]["bias"] == pytest.approx(predicted, rel=0.05, abs=2e-6)
