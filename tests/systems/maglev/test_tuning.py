"""What the three tunings share (systems/maglev/tuning.py): the fields' checks, the probing timing, one type check."""

from __future__ import annotations

import math
import re

import pytest

from blocks.maglev import SIMULATION_PARAMS as P
from systems.maglev import (
    SENSORLESS_TUNING,
    SIMULATION_TUNING,
    SLIDING_WINDOW_TUNING,
    AdaptiveObserver,
    MonolithicObserver,
    ObserverTuning,
    Prop5Observer,
    SensorlessObserver,
    SensorlessTuning,
    SlidingWindowObserver,
    SlidingWindowTuning,
    paper_loop,
    sensorless_loop,
)
from systems.maglev.tuning import ProbingTuning, check_tuning, probing_mean_square

TUNINGS = [SIMULATION_TUNING, SENSORLESS_TUNING, SLIDING_WINDOW_TUNING]


@pytest.mark.parametrize("tuning", TUNINGS, ids=lambda t: type(t).__name__)
def test_every_tuning_checks_the_shared_fields_alike(tuning):
    who = type(tuning).__name__
    assert isinstance(tuning, ProbingTuning)
    for name, bad, valid in [("A0", 0.0, "> 0"), ("eps", -1.0, "> 0"), ("n", 2.5, "a positive integer")]:
        with pytest.raises(ValueError, match=rf"{who}: parameter {name} must be {valid}"):
            tuning.with_(**{name: bad})
    with pytest.raises(ValueError, match=rf"{who}: parameter l must be < 0, got 0\.001"):
        tuning.with_(l=1e-3)
    with pytest.raises(ValueError, match=rf"{who}: parameter start must be >= 0"):
        tuning.with_(start=-0.1)
    assert tuning.with_(n=3.0).n == 3 and type(tuning.with_(n=3.0).n) is int  # normalized by the check
    assert tuning.with_(start=None).start is None  # a default resolved later may stay None


@pytest.mark.parametrize("tuning", TUNINGS, ids=lambda t: type(t).__name__)
def test_every_tuning_derives_the_same_timing(tuning):
    assert tuning.d == tuning.n * tuning.eps
    assert tuning.t_start == (2.0 * tuning.d if tuning.start is None else tuning.start)
    assert tuning.mean_S2 == probing_mean_square(tuning.A0) == tuning.A0**2 / (8.0 * math.pi**2)
    dt = tuning.suggest_dt(1e-3)
    tuning.check_dt(dt)
    assert tuning.initial_position(P) == min(tuning.q0 - P.c, tuning.l)
    assert tuning.initial_flux(P) == P.flux_eq


def test_the_sliding_window_is_the_delay_of_the_others():
    T = SLIDING_WINDOW_TUNING
    assert T.window == T.d == 5 / 300 and T.t_start == 2 * T.window
    with pytest.raises(ValueError, match=r"SlidingWindowTuning: dt = 0.001 s gives 3.333 steps per probing period"):
        T.check_dt(1e-3)


OBSERVER = ("an ObserverTuning (e.g. SIMULATION_TUNING)", SENSORLESS_TUNING)
SENSORLESS = ("a SensorlessTuning (e.g. SENSORLESS_TUNING)", SIMULATION_TUNING)
SLIDING = ("a SlidingWindowTuning (e.g. SLIDING_WINDOW_TUNING)", SIMULATION_TUNING)
CALLERS = {
    "AdaptiveObserver": (AdaptiveObserver, OBSERVER),
    "Prop5Observer": (Prop5Observer, OBSERVER),
    "MonolithicObserver": (MonolithicObserver, OBSERVER),
    "SensorlessObserver": (SensorlessObserver, SENSORLESS),
    "SlidingWindowObserver": (SlidingWindowObserver, SLIDING),
    "paper_loop": (lambda P, T: paper_loop(params=P, tuning=T), OBSERVER),
    "sensorless_loop": (lambda P, T: sensorless_loop(params=P, tuning=T), SENSORLESS),
}


@pytest.mark.parametrize("who", CALLERS)
def test_one_checker_names_the_caller_the_kind_and_an_example(who):
    make, (wanted, wrong) = CALLERS[who]
    got = type(wrong).__name__
    with pytest.raises(TypeError, match=rf"^{who}: tuning must be {re.escape(wanted)}, got {got}$"):
        make(P, wrong)


def test_check_tuning_returns_the_tuning():
    for tuning, kind in [(SIMULATION_TUNING, ObserverTuning), (SENSORLESS_TUNING, SensorlessTuning)]:
        assert check_tuning("demo", tuning, kind) is tuning
    assert check_tuning("demo", SLIDING_WINDOW_TUNING, SlidingWindowTuning) is SLIDING_WINDOW_TUNING


def test_declared_parameters_carry_the_fields_check_and_unit():
    p = SIMULATION_TUNING.declared("a", "l")
    assert (p["a"].value, p["a"].check.valid, p["a"].unit) == (500.0, "> 0", "1/s")
    assert (p["l"].value, p["l"].check.valid, p["l"].unit) == (-5e-4, "< 0", "m")
