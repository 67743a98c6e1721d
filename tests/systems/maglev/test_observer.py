"""The adaptive observer: tuning checks, Prop. 5 cross-check, and Props. 2-4 on the closed loop.

The closed-loop run (state-feedback IDA-PBC, the paper's parameters, the
default pulse reference 0 / -1 mm) carries three observers side by side: one
fed the clean current, one the paper's 3 mA uniform noise drawn every
integration step, one the same noise held 0.1 s (the default sample time of
Simulink's Uniform Random Number block, which the paper names but whose
sample time it does not give). 5 s of simulated time, the longest run of
these tests: it covers one hold phase at each level.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from blocks import CurrentSensor
from blocks.maglev import SIMULATION_PARAMS, KKLMomentumObserver, LuenbergerMomentumObserver
from systems.maglev.loops import paper_loop
from systems.maglev.observer import (
    EXPERIMENT_TUNING,
    SIMULATION_TUNING,
    AdaptiveObserver,
    initial_estimates,
)
from systems.maglev.prop5 import MonolithicObserver, Prop5Observer

P = SIMULATION_PARAMS
T = SIMULATION_TUNING
DT = T.eps / 20  # 1/6000 s, the coarsest step the observer accepts
NOISE = 0.003


# -- tuning -----------------------------------------------------------------------------------


def test_presets_are_the_papers():
    s, e = SIMULATION_TUNING, EXPERIMENT_TUNING
    assert (s.A0, s.eps, s.n, s.a, s.gamma, s.gamma_R, s.gamma_lambda, s.gamma_p) == (
        1.0,
        1 / 300,
        10,
        500.0,
        3.89e3,
        500.0,
        8000.0,
        30.0,
    )
    assert (e.A0, e.eps, e.n, e.a, e.gamma, e.gamma_R, e.gamma_lambda, e.gamma_p) == (
        1.5,
        0.03,
        10,
        10.0,
        360.0,
        50.0,
        8e3,
        20.0,
    )
    assert s.d == pytest.approx(10 / 300, rel=1e-15) and s.t_start == pytest.approx(20 / 300, rel=1e-15)
    assert s.mean_S2 == pytest.approx(1 / (8 * math.pi**2), rel=1e-15)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"n": 2.5}, "ObserverTuning: parameter n must be a positive integer, got 2.5"),
        ({"n": 0}, "ObserverTuning: parameter n must be a positive integer, got 0"),
        ({"l": 0.0}, "ObserverTuning: parameter l must be < 0, got 0.0"),
        ({"l": 1e-3}, "ObserverTuning: parameter l must be < 0, got 0.001"),
        ({"gamma": 0.0}, "ObserverTuning: parameter gamma must be > 0, got 0.0"),
        ({"gamma_R": -500.0}, "ObserverTuning: parameter gamma_R must be > 0, got -500.0"),
        ({"gamma_lambda": -1.0}, "ObserverTuning: parameter gamma_lambda must be > 0"),
        ({"gamma_p": 0}, "ObserverTuning: parameter gamma_p must be > 0"),
        ({"a": -10.0}, "ObserverTuning: parameter a must be > 0"),
        ({"eps": 0.0}, "ObserverTuning: parameter eps must be > 0"),
        ({"A0": -1.0}, "ObserverTuning: parameter A0 must be > 0"),
        ({"c1": -1.0}, "ObserverTuning: parameter c1 must be > 0"),
        ({"momentum": "kalman"}, "ObserverTuning: momentum must be 'kkl' or 'luenberger', got 'kalman'"),
        ({"R0": float("nan")}, "ObserverTuning: parameter R0 must be finite"),
    ],
)
def test_bad_tuning_is_rejected_with_the_parameter_named(change, message):
    with pytest.raises(ValueError, match=message):
        T.with_(**change)


def test_check_dt_requires_20_steps_per_period_and_whole_delays():
    T.check_dt(DT)
    T.check_dt(T.eps / 37)
    with pytest.raises(
        ValueError,
        match=r"gives 3\.333 steps per probing period .* at least 20; use dt = 0\.0001666666667 s \(eps / 20\)",
    ):
        T.check_dt(1e-3)
    with pytest.raises(ValueError, match=r"gives 19\.\d+ steps per probing period"):
        T.check_dt(T.eps / 19.5)
    # 20.25 steps per period: enough of them, but d = 202.5 steps is not whole
    with pytest.raises(
        ValueError, match=r"d = 0\.0333333 s is 202\.5 steps .* whole number of steps; use dt = .* \(eps / 21\)"
    ):
        T.check_dt(T.eps / 20.25)
    with pytest.raises(ValueError, match="ObserverTuning.check_dt: parameter dt must be > 0"):
        T.check_dt(0.0)
    for dt in (1e-3, T.eps / 20.25, 2e-4):
        T.check_dt(T.suggest_dt(dt))  # the suggestion is always valid
        assert T.suggest_dt(dt) <= dt


def test_initial_estimates_are_consistent_with_the_regressions():
    x = initial_estimates(P, T)
    yv0 = 0.0 - P.c  # q0 = 0 by default
    assert x["theta2"] == pytest.approx(T.eps * yv0, rel=1e-15)
    assert x["lam"] == pytest.approx(P.flux_eq, rel=1e-15)
    i0 = -x["lam"] * yv0 / P.k
    # filters at rest: Y_R = -v1 + a (lam_alg - v2) = phiR R0 at t = 0, with lam_alg = y0 / yv0 = lam0
    assert -x["v1"] + T.a * (x["lam"] - x["v2"]) == pytest.approx(x["phiR"] * x["R"], rel=1e-14)
    assert x["phiR"] == pytest.approx(-i0, rel=1e-15)
    assert x["z"] + T.gamma_p * yv0 == pytest.approx(T.p0, abs=1e-15)
    # an initial guess beyond the bound l is projected
    assert initial_estimates(P, T.with_(q0=P.c))["yv"] == T.l


def test_observer_structure_and_momentum_switch():
    obs = AdaptiveObserver(P, T)
    assert [p.name for p in obs.inputs] == ["u", "i"]
    assert [p.name for p in obs.outputs] == ["yv_hat", "q_hat", "lam_hat", "p_hat", "R_hat"]
    assert isinstance(obs.blocks["momentum"], KKLMomentumObserver)
    lu = AdaptiveObserver(P, T.with_(momentum="luenberger"))
    assert isinstance(lu.blocks["momentum"], LuenbergerMomentumObserver)
    c1, c2 = T.luenberger_gains(P.m)
    # default Luenberger gains: the double pole -gamma_p / m of the KKL error
    np.testing.assert_allclose(np.roots([1, c1, c2 / P.m]), [-T.gamma_p / P.m] * 2, rtol=1e-6)
    with pytest.raises(TypeError, match="AdaptiveObserver: tuning must be an ObserverTuning"):
        AdaptiveObserver(P, {"eps": 1 / 300})
    with pytest.raises(ValueError, match="Prop5Observer: Prop. 5 uses the KKL momentum observer"):
        Prop5Observer(P, T.with_(momentum="luenberger"))


# -- Prop. 5 cross-check ----------------------------------------------------------------------


def test_prop5_kernels_compile_with_numba():
    blk = Prop5Observer(P, T)
    rng = np.random.default_rng(5)
    x = blk.x0 + rng.uniform(-1e-3, 1e-3, 7) * np.abs(blk.x0)
    u = np.array([0.3, -5e-4, 2e-6])
    for name, size in (("output", blk.output_width), ("derivative", blk.n_states)):
        py, jit = getattr(blk, name), numba.njit(getattr(blk, name))
        for t in (0.01, 0.5):  # before and after the adaptation starts
            a, b = np.zeros(size), np.zeros(size)
            py(t, x, u, blk.p, a)
            jit(t, x, u, blk.p, b)
            np.testing.assert_allclose(b, a, rtol=4 * np.finfo(float).eps, atol=0)  # same IEEE operations


def test_composed_observer_and_prop5_block_agree():
    # Both observers watch the same noisy loop; the projection is active at the start (q0 = 4.7 mm puts
    # yv0 = -0.3 mm above l = -0.5 mm), and the adaptation switch is crossed.
    tune = T.with_(q0=0.0047)
    loop = paper_loop("state-feedback", tuning=tune, noise=NOISE, seed=7)
    loop.add("mono", MonolithicObserver(P, tune))
    loop.connect("u.y", "mono.u")
    loop.connect("sensor.i_meas", "mono.i")
    names = ("yv_hat", "q_hat", "lam_hat", "p_hat", "R_hat")
    res = loop.run(0.4, DT, record=[f"obs.{n}" for n in names] + [f"mono.{n}" for n in names])
    for n in names:
        a, b = res[f"obs.{n}"], res[f"mono.{n}"]
        assert np.ptp(a) > 0  # the estimate moves, so agreement is not trivial
        # the same ODE in another order of operations: rounding only (measured ~1e-16)
        assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(a)), n
    assert np.any(res["obs.yv_hat"] == T.l)  # the projection was active


# -- Props. 2-4 on the closed loop ------------------------------------------------------------

HOLDS = {"-1 mm": (2.0, 3.0), "0 mm": (4.0, 5.0)}  # the last second of each hold phase


@pytest.fixture(scope="module")
def watched_loop():
    loop = paper_loop("state-feedback", noise=0.0)  # observer "obs" sees the clean current
    loop.add("s_step", CurrentSensor(NOISE, seed=1))
    loop.add("o_step", AdaptiveObserver(P, T))
    loop.add("s_held", CurrentSensor(NOISE, seed=2, sample_period=0.1))
    loop.add("o_held", AdaptiveObserver(P, T))
    loop.connect("ball.i", "s_step.i", "s_held.i")
    loop.connect("s_step.i_meas", "o_step.i")
    loop.connect("s_held.i_meas", "o_held.i")
    loop.connect("u.y", "o_step.u", "o_held.u")
    est = ("q_hat", "lam_hat", "p_hat", "R_hat")
    rec = ["q", "lam", "p", "q_ref"] + [f"{o}.{n}" for o in ("obs", "o_step", "o_held") for n in est]
    return loop.run(5.0, DT, record=rec, record_every=6)


def _errors(res, obs: str, window):
    m = (res.t >= window[0]) & (res.t < window[1])
    return {
        "q": (res[f"{obs}.q_hat"] - res["q"])[m],
        "lam": (res[f"{obs}.lam_hat"] - res["lam"])[m] / P.flux_eq,
        "p": (res[f"{obs}.p_hat"] - res["p"])[m],
        "p_true": res["p"][m],
        "R": res[f"{obs}.R_hat"][m],
    }


def _rms(v):
    return float(np.sqrt(np.mean(v**2)))


@pytest.mark.slow  # a 10 s fixture: the observer watching the paper loop for whole pulses
@pytest.mark.parametrize("level", HOLDS)
def test_noise_free_observer_converges_in_the_hold_phases(watched_loop, level):
    e = _errors(watched_loop, "obs", HOLDS[level])
    # Prop. 2: R_hat within a few percent (measured: mean within 0.3 %, excursions within 5.3 %).
    assert abs(e["R"].mean() / P.R - 1) < 0.01
    assert np.max(np.abs(e["R"] / P.R - 1)) < 0.08
    # Prop. 1 / eq. 32: q_hat (measured: bias -0.02 mm, rms 0.18-0.20 mm, max 0.57 mm). The error is
    # not O(eps^2)-small: the lightly damped 15.6 Hz mode of the IDA-PBC loop (poles -1.0 +- 97.9j) is
    # slow only against the probing, not against the 2d = 67 ms window of Y; it leaks into Y and shows as
    # 300 +- 15.6 Hz ripple on q_hat.
    assert abs(e["q"].mean()) < 0.05e-3
    assert _rms(e["q"]) < 0.3e-3 and np.max(np.abs(e["q"])) < 0.8e-3
    # Prop. 3: lam_hat (measured: rms 0.37-0.42 %, max 0.72 % of lambda*).
    assert _rms(e["lam"]) < 0.006 and np.max(np.abs(e["lam"])) < 0.01
    # Prop. 4: p_hat = z + gamma_p yv_hat carries gamma_p times the q_hat ripple (z filters at
    # gamma_p / m = 355 /s, the ripple is at 300 Hz): rms p error = gamma_p rms q error within 15 %
    # (measured 2-3 %), i.e. about 100 times the rms momentum itself in a hold phase.
    assert _rms(e["p"]) == pytest.approx(T.gamma_p * _rms(e["q"]), rel=0.15)
    assert _rms(e["p"]) > 10 * _rms(e["p_true"])


@pytest.mark.slow  # a 10 s fixture: the observer watching the paper loop for whole pulses
def test_noise_drawn_every_step_swamps_the_virtual_output(watched_loop):
    # The paper's 3 mA drawn at every step of dt = 1/6000 s. Linearized estimator error
    # e' = -gamma S^2 e + gamma S n, n white of variance sigma^2 = (k 3 mA)^2 / 3 per step: its stationary
    # variance is gamma sigma^2 dt / 2, whatever A0, so the q_hat error rms is sqrt(gamma sigma^2 dt / 2) / eps.
    sigma2 = (P.k * NOISE) ** 2 / 3
    predicted = math.sqrt(T.gamma * sigma2 * DT / 2) / T.eps  # 1.9 mm
    errs = np.concatenate([_errors(watched_loop, "o_step", w)["q"] for w in HOLDS.values()])
    # ~100 correlation times (1 / (gamma <S^2>) = 20 ms) in 2 s: statistical spread ~7 %; the projection
    # clips the largest excursions; measured 1.80 mm, 5 % under the prediction.
    assert _rms(errs) == pytest.approx(predicted, rel=0.25)
    # With it, Prop. 2 does not deliver: R_hat swings by many ohms (measured std 2-5 Ohm).
    R = np.concatenate([_errors(watched_loop, "o_step", w)["R"] for w in HOLDS.values()])
    assert R.std() > 0.5 * P.R


@pytest.mark.slow  # a 10 s fixture: the observer watching the paper loop for whole pulses
@pytest.mark.parametrize("level", HOLDS)
def test_noise_held_as_simulinks_default_leaves_the_estimates_usable(watched_loop, level):
    # 3 mA held 0.1 s is nearly constant over the 2d window: Y removes it except at the jumps.
    e = _errors(watched_loop, "o_held", HOLDS[level])
    assert abs(e["R"].mean() / P.R - 1) < 0.03  # measured 0.4-0.9 %
    assert _rms(e["q"]) < 0.6e-3  # measured 0.29-0.38 mm
    assert _rms(e["lam"]) < 0.03  # measured 1.4-1.8 %
