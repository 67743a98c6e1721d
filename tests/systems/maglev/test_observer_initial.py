"""What the delay lines of Lemma 1's regressand hold before t = 0 (``ObserverTuning.history``).

With zeros (the default) ``Y = H_d[y] - Z_2d[y]`` is ``-(t / 2d) y`` then ``y (1 - t / 2d)`` until
the lines are full at ``2d``, a hundred times the ``S theta2`` it should carry, so ``theta2_hat`` is
held until ``2d``. With ``history="rest"`` both lines start from the output ``y0`` of a plant at rest
at the initial estimates: ``Y`` is then small from ``t = 0``, but for ``t < d`` it lacks the
probing's ``S(t - d) theta2``, which a constant history cannot have, so it reads ``theta2 = 0``.
These tests measure what that means for the start of the adaptation (docs/paper.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from blocks import Constant
from blocks.maglev import SIMULATION_PARAMS
from systems.diagram import Diagram
from systems.maglev.loops import paper_loop
from systems.maglev.observer import SIMULATION_TUNING, ObserverTuning, add_regressand, initial_estimates
from systems.maglev.prop5 import MonolithicObserver
from systems.simulate import simulate

P = SIMULATION_PARAMS
T = SIMULATION_TUNING
DT = T.eps / 20
RECORD = ["q", "q_hat", "yv_hat", "obs.Y.y", "obs.theta2.theta"]


def _loop_run(history: str, start: float | None, t_final: float = 0.2):
    """The state-feedback loop of Section VI (noise-free), its observer with ``history`` and ``start``."""
    return paper_loop(tuning=T.with_(history=history, start=start)).run(t_final, DT, record=RECORD)


def test_history_must_be_zero_or_rest():
    with pytest.raises(ValueError, match="ObserverTuning: history must be 'zero' or 'rest', got 'constant'"):
        ObserverTuning(**{**T.__dict__, "history": "constant"})
    assert T.history == "zero"  # the default keeps every earlier run unchanged


def test_rest_value_is_the_output_of_the_plant_at_rest_at_the_initial_estimates():
    # q0 = 0 and lam0 = sqrt(2 k m g): y0 = lam0 (q0 - c) = -k i0, the plant's own start in Section VI
    assert initial_estimates(P, T)["y"] == pytest.approx(-P.flux_eq * P.c, rel=1e-15)


@pytest.mark.parametrize("history", ["zero", "rest"])
def test_regressand_of_a_constant_output(history):
    # y = y0 constant from t = 0: with zeros before, Y = -(t/2d) y0 until d, then y0 (1 - t/2d) until 2d;
    # with the rest history y0 before, both operators return y0 and Y = 0 exactly (Lemma 1's pair is linear).
    y0 = initial_estimates(P, T)["y"]
    d = Diagram()
    d.add("i", Constant(-y0 / P.k))
    add_regressand(d, P, T.with_(history=history))
    d.connect("i.y", "y.u")
    res = simulate(d, 3 * T.d, DT, record=["Y.y"])
    t, Y = res.t, res["Y.y"]
    if history == "rest":
        np.testing.assert_allclose(Y, 0.0, atol=1e-18)  # |y0| = 5.2e-4: rounding only
    else:
        w = 2 * T.d
        expected = np.where(t < T.d, -(t / w) * y0, np.where(t < w, y0 * (1 - t / w), 0.0))
        ok = np.abs(t - T.d) > DT / 2  # the delay line switches at d itself
        # the WZOH's moving integral of a constant is exact in RK4: the rest is rounding
        np.testing.assert_allclose(Y[ok], expected[ok], atol=1e-15)


def test_rest_history_changes_nothing_once_the_delay_lines_are_full():
    zero, rest = _loop_run("zero", None), _loop_run("rest", None)
    full = zero.t >= 2 * T.d - 1e-12
    # Y over the lines' contents only: identical to rounding (measured 3e-18 against |Y| ~ 6e-6)
    np.testing.assert_allclose(rest["obs.Y.y"][full], zero["obs.Y.y"][full], rtol=0, atol=1e-15)
    np.testing.assert_allclose(rest["obs.theta2.theta"], zero["obs.theta2.theta"], rtol=0, atol=1e-15)
    # before 2d the rest history keeps Y at the size of its later values; zeros make it 40 times larger
    early = ~full
    later = np.max(np.abs(zero["obs.Y.y"][full]))
    assert np.max(np.abs(rest["obs.Y.y"][early])) < 1.2 * later
    assert np.max(np.abs(zero["obs.Y.y"][early])) > 30 * later


def test_adapting_from_t0_is_not_safe_with_the_rest_history():
    # For t < d, Y = -(1/2d) int_0^t (y - y0) ~ 0: the regression says theta2 = 0, so theta2_hat decays at
    # gamma S^2(t - d); over d (whole periods) by exp(-gamma <S^2> d) = 0.194: yv_hat(d) = -0.968 mm
    # against the true -5 mm (measured -0.963 mm; the 0.5 % is the small Y left).
    res = _loop_run("rest", 0.0)
    k = round(T.d / DT)
    predicted = T.initial_position(P) * np.exp(-T.gamma * T.mean_S2 * T.d)
    assert res["yv_hat"][k] == pytest.approx(predicted, rel=0.02)
    err = np.max(np.abs(res["q_hat"] - res["q"]))
    assert err > 3e-3  # measured 4.2 mm, against 0.39 mm with the hold (next test)


@pytest.mark.parametrize("history, start, worst", [("zero", None, 0.5e-3), ("rest", "d", 0.5e-3), ("zero", "d", None)])
def test_with_the_rest_history_the_hold_can_end_at_d(history, start, worst):
    # The lines hold the true y(t - d) from t = d on, and Z_2d mixes y0 with y's own average: the
    # regressand is right from d. Measured max |q_hat - q| over the first 0.2 s: 0.389 mm holding until
    # 2d (the default), 0.387 mm with the rest history from d, 25 mm with zeros from d (Y still wrong).
    res = _loop_run(history, None if start is None else T.d)
    err = np.max(np.abs(res["q_hat"] - res["q"]))
    if worst is None:
        assert err > 1e-2
    else:
        assert err < worst


def test_the_prop5_front_end_honours_the_history():
    obs = MonolithicObserver(P, T.with_(history="rest"))
    assert {"y_rest", "y_dev"} <= set(obs.blocks)
    assert float(obs.blocks["y_rest"].param("value")[0]) == pytest.approx(initial_estimates(P, T)["y"], rel=1e-15)
