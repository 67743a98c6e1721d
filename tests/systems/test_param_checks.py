"""Parameter overrides are held to the checks of the block's construction (issue 12).

Every override path builds the parameter vector through ``systems.runtime.parameters``
(``simulate``, ``simulate_batch``, ``CompiledDiagram.simulate``, the bridge,
``seed_params``) or ``Block.with_params``; both run the check each block declares
with its parameter (``blocks.Param``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import partial

import control
import numpy as np
import pytest

import blocks
import blocks.maglev
from blocks import (
    LTI,
    WZOH,
    Block,
    Constant,
    CurrentSensor,
    Delay,
    Function,
    Gain,
    GaussianNoise,
    GradientEstimator,
    HighPass,
    LowPass,
    Param,
    Playback,
    ProbingSignal,
    Pulse,
    ScheduledGain,
    Sine,
    Step,
    Sum,
    TimeSwitch,
    UniformNoise,
)
from blocks.maglev import (
    IDA_PBC_GAINS,
    IDAPBC,
    AdaptiveFlux,
    AlgebraicFlux,
    BacksteppingIntegral,
    FluxErrorGain,
    FluxObserver,
    FluxPosition,
    IntegralStateFeedback,
    KalmanObserver,
    KKLMomentumObserver,
    LevitatedBall,
    LuenbergerMomentumObserver,
    VirtualOutput,
)
from blocks.maglev.catalogue import EXAMPLES as MAGLEV_EXAMPLES
from blocks.maglev.plant import SIMULATION_PARAMS as P
from blocks.validate import positive
from systems import (
    Diagram,
    DiagramError,
    compile_diagram,
    linearize,
    seed_params,
    simulate,
    simulate_batch,
    to_control,
)

# -- the issue's cases, on every path -------------------------------------------------------------


def _filtered_noise() -> Diagram:
    d = Diagram()
    d.add("src", Sine(1.0, 5.0))
    d.add("n", GaussianNoise(0.1, seed=3))
    d.add("s", Sum("++"))
    d.add("f", LowPass(10.0))
    d.connect("src.y", "s.u1")
    d.connect("n.y", "s.u2")
    d.connect("s.y", "f.u")
    return d


ISSUE = [
    ({"f.a": -10}, r"block 'f' \(LowPass\): parameter a must be > 0, got -10"),
    ({"f.a": 0}, r"block 'f' \(LowPass\): parameter a must be > 0, got 0"),
    ({"n.std": -0.1}, r"block 'n' \(GaussianNoise\): parameter std must be >= 0, got -0\.1"),
    ({"n.seed": 3.5}, r"block 'n' \(GaussianNoise\): parameter seed must be an integer in \[0, 2\*\*53\), got 3\.5"),
    ({"n.seed": -5}, r"block 'n' \(GaussianNoise\): parameter seed must be an integer in \[0, 2\*\*53\), got -5"),
    ({"n.seed": 2**60}, r"parameter seed must be an integer in \[0, 2\*\*53\), got 1\.15"),
    ({"src.frequency": -5}, r"block 'src' \(Sine\): parameter frequency must be >= 0, got -5"),
    ({"s.signs": [1.0, 2.0]}, r"block 's' \(Sum\): parameter signs must be each -1 or \+1, got \[1\.0, 2\.0\]"),
]


@pytest.mark.parametrize(
    "params, match", ISSUE, ids=[next(iter(p)) + "=" + str(next(iter(p.values()))) for p, _ in ISSUE]
)
def test_simulate_refuses_what_the_constructor_refuses(params, match):
    with pytest.raises(ValueError, match=match):
        simulate(_filtered_noise(), 0.01, 1e-3, params=params, engine="interpreted")


def test_a_wrongly_typed_override_says_what_is_valid():
    with pytest.raises(
        ValueError, match=r"'n\.seed' takes 1 finite value\(s\) \(an integer in \[0, 2\*\*53\)\), got 'abc'"
    ):
        simulate(_filtered_noise(), 0.01, 1e-3, params={"n.seed": "abc"}, engine="interpreted")
    with pytest.raises(ValueError, match=r"'f\.a' takes 1 finite value\(s\) \(> 0\), got '2'"):
        simulate(_filtered_noise(), 0.01, 1e-3, params={"f.a": "2"}, engine="interpreted")


def test_valid_overrides_still_run_as_the_rebuilt_diagram():
    d = _filtered_noise()
    over = simulate(d, 0.05, 1e-3, params={"f.a": 20.0, "n.seed": 7.0, "n.std": 0.0}, engine="interpreted")
    rebuilt = _filtered_noise()
    rebuilt.blocks["f"] = LowPass(20.0)
    rebuilt.blocks["n"] = GaussianNoise(0.0, seed=7)
    ref = simulate(rebuilt, 0.05, 1e-3, engine="interpreted")
    np.testing.assert_array_equal(over["f.y"], ref["f.y"])


def test_batches_refuse_bad_runs_by_run_and_bad_seeds_by_index():
    d = _filtered_noise()
    with pytest.raises(ValueError, match=r"run 1: block 'src' \(Sine\): parameter frequency must be >= 0, got -5"):
        simulate_batch(d, 0.01, 1e-3, params={"src.frequency": [5, -5]}, engine="interpreted")
    with pytest.raises(ValueError, match=r"run 0: block 'f' \(LowPass\): parameter a must be > 0"):
        simulate_batch(d, 0.01, 1e-3, params=[{"f.a": -1.0}], engine="interpreted")
    # the seeds path: the block's own seed is an override like any other, the run seeds are checked too
    with pytest.raises(ValueError, match=r"run 1: block 'n' \(GaussianNoise\): parameter seed must be an integer"):
        simulate_batch(d, 0.01, 1e-3, params={"n.seed": [1, 2.5]}, seeds=[1, 2], engine="interpreted")
    with pytest.raises(TypeError, match=r"simulate_batch: parameter seeds\[1\] must be an integer in \[0, 2\*\*64\)"):
        simulate_batch(d, 0.01, 1e-3, seeds=[1, "x"], engine="interpreted")
    for bad in (-1, 2**64, 1.5):
        with pytest.raises(ValueError, match=r"seeds\[0\] must be an integer in \[0, 2\*\*64\)"):
            simulate_batch(d, 0.01, 1e-3, seeds=[bad], engine="interpreted")


def test_compiled_runs_and_the_bridge_refuse_them_too():
    d = Diagram()
    d.add("src", Sine(1.0, 5.0))
    d.add("f", LowPass(10.0))
    d.connect("src.y", "f.u")
    with pytest.raises(ValueError, match=r"block 'f' \(LowPass\): parameter a must be > 0, got -1"):
        compile_diagram(d).simulate(0.01, 1e-3, params={"f.a": -1.0})
    d.expose_output("y", "f.y")
    with pytest.raises(ValueError, match=r"block 'f' \(LowPass\): parameter a must be > 0, got -1"):
        linearize(d, params={"f.a": -1.0})
    with pytest.raises(ValueError, match=r"block 'f' \(LowPass\): parameter a must be > 0, got -1"):
        to_control(d, params={"f.a": -1.0})


def test_a_nested_block_is_named_by_its_path():
    inner = Diagram()
    inner.add("f", LowPass(10.0))
    inner.expose_input("u", "f.u")
    inner.expose_output("y", "f.y")
    outer = Diagram()
    outer.add("src", Constant(1.0))
    outer.add("filt", inner)
    outer.connect("src.y", "filt.u")
    with pytest.raises(ValueError, match=r"block 'filt\.f' \(LowPass\): parameter a must be > 0"):
        simulate(outer, 0.01, 1e-3, params={"filt.f.a": -1.0}, engine="interpreted")


# -- relations, arrays, structure -----------------------------------------------------------------


def test_relations_are_checked_after_all_overrides():
    un = UniformNoise(0.0, 1.0)
    with pytest.raises(
        ValueError, match=r"block 'block' \(UniformNoise\): parameters low = 2\.0, high = 1\.0 must satisfy low <= high"
    ):
        seed_params(un, 0, {"block.low": 2.0})
    assert seed_params(un, 0, {"block.low": 2.0, "block.high": 3.0})  # low passes high only together
    with pytest.raises(ValueError, match=r"UniformNoise: parameters low = 2\.0, high = 1\.0 must satisfy low <= high"):
        un.with_params(low=2.0)
    assert un.with_params(low=2.0, high=3.0).param("low") == 2.0


def test_array_parameters_keep_their_checks():
    s = Sum("++")
    assert s.with_params(signs=[1.0, -1.0]).signs == "+-" and s.signs == "++"
    with pytest.raises(ValueError, match=r"Sum: parameter signs must be each -1 or \+1, got \[1\.0, 0\.0\]"):
        s.with_params(signs=[1.0, 0.0])
    pb = Playback([0.0, 1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"Playback: t must be strictly increasing; t\[1\] = 2\.0 >= t\[2\] = 1\.0"):
        pb.with_params(t=[0.0, 2.0, 1.0])
    assert pb.with_params(t=[0.0, 0.5, 1.0], values=[4.0, 5.0, 6.0]).param("t").tolist() == [0.0, 0.5, 1.0]
    kf = KalmanObserver(P, "ekf", sample_period=1e-3)
    with pytest.raises(ValueError, match=r"KalmanObserver: Q must be positive definite"):
        kf.with_params(Q=np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match=r"KalmanObserver: Q must be symmetric"):
        kf.with_params(Q=np.triu(np.ones((4, 4))))
    with pytest.raises(ValueError, match=r"KalmanObserver: R_meas must be positive definite"):
        kf.with_params(R_meas=0.0)
    assert Constant([1.0, 2.0]).with_params(value=[-3.0, 4.0]).param("value").tolist() == [-3.0, 4.0]
    isf = IntegralStateFeedback(P, 220.0, 3401.0, 1119.0, 45349.0)
    with pytest.raises(ValueError, match=r"IntegralStateFeedback: parameter lam_star must be > 0"):
        isf.with_params(lam_star=-0.1)


def test_structure_cannot_be_overridden_on_any_path():
    lti0 = LTI(([[-1.0]], [[1.0]], [[1.0]], [[0.0]]))
    for name, value, what in [("n", 2.0, "a state-space dimension"), ("D", [[1.0]], "a nonzero D")]:
        with pytest.raises(DiagramError, match=rf"parameter 'block\.{name}' of block 'block' \(LTI\) sets {what}"):
            seed_params(lti0, 0, {f"block.{name}": value})
        with pytest.raises(ValueError, match=rf"LTI: parameter {name} sets {what}"):
            lti0.with_params(**{name: value})
    lti1 = LTI(([[-1.0]], [[1.0]], [[1.0]], [[0.5]]))  # built with feedthrough: D may change
    assert lti1.with_params(D=[[2.0]], A=[[-3.0]]).param("D").tolist() == [[2.0]]
    for blk, name in [(Delay(0.1), "d"), (WZOH(0.1), "w")]:
        with pytest.raises(ValueError, match=rf"{blk.kind}: parameter {name} sets a delay length"):
            blk.with_params(**{name: 0.2})
        with pytest.raises(DiagramError, match=r"sets a delay length"):
            seed_params(blk, 0, {f"block.{name}": 0.2})
    with pytest.raises(ValueError, match=r"Playback: parameter interpolate sets the interpolation, which hold= sets"):
        Playback([0.0, 1.0], [1.0, 2.0]).with_params(interpolate=1.0)
    assert Delay(0.1).with_params(d=0.1).param("d") == 0.1  # the same value is no change


def test_a_custom_block_declares_its_checks_with_param():
    def scale(t, u, p, y):
        y[0] = p[0] * u[0]

    f = Function(scale, params={"k": Param(2.0, positive, unit="V/A")})
    assert f.param_checks["k"].valid == "> 0" and f.param_units["k"] == "V/A"
    with pytest.raises(ValueError, match=r"Function: parameter k must be > 0, got -1"):
        Function(scale, params={"k": Param(-1.0, positive)})
    with pytest.raises(ValueError, match=r"block 'block' \(Function\): parameter k must be > 0, got -1"):
        seed_params(f, 0, {"block.k": -1.0})
    plain = Function(scale, params={"k": 2.0})  # a plain value: any finite number
    assert plain.param_checks["k"].valid == "finite" and plain.with_params(k=-1.0).param("k") == -1.0


# -- every scalar parameter of every library block: override <=> constructor ------------------------

PROBES = (-5.0, -0.1, 0.0, 0.5, 1.0, 1.5, 3.0, 2.0**60)


def _on_ball(build, name, v):
    return build(replace(P, **{name: v}))


def _ball(build, names: str) -> dict:
    """Factories of ``build(ball)`` with the ball constant ``name`` set to v, for each name."""
    return {n: partial(_on_ball, build, n) for n in names}


# block kind -> (parameter -> a factory building the block with that parameter's argument set to v)
SCALARS = {
    "Step": {"time": lambda v: Step(v), "before": lambda v: Step(1.0, before=v), "after": lambda v: Step(1.0, after=v)},
    "Pulse": {
        "low": lambda v: Pulse(v, 1.0, 0.1),
        "high": lambda v: Pulse(0.0, v, 0.1),
        "period": lambda v: Pulse(0.0, 1.0, v),
        "duty": lambda v: Pulse(0.0, 1.0, 0.1, duty=v),
        "delay": lambda v: Pulse(0.0, 1.0, 0.1, delay=v),
    },
    "Sine": {
        "amplitude": lambda v: Sine(v, 1.0),
        "frequency": lambda v: Sine(1.0, v),
        "phase": lambda v: Sine(1.0, 1.0, phase=v),
        "offset": lambda v: Sine(1.0, 1.0, offset=v),
    },
    "Gain": {"k": lambda v: Gain(v)},
    "ScheduledGain": {
        "initial": lambda v: ScheduledGain(v, 1.0, 0.5),
        "final": lambda v: ScheduledGain(2.0, v, 0.5),
        "tau": lambda v: ScheduledGain(2.0, 1.0, v),
    },
    "TimeSwitch": {"time": lambda v: TimeSwitch(v)},
    # the toolbox (issue 14); a bound probes against the other bound at 2.0 (below) or 0.0 (above)
    "Ramp": {
        "slope": lambda v: blocks.Ramp(v),
        "start": lambda v: blocks.Ramp(1.0, start=v),
        "initial": lambda v: blocks.Ramp(1.0, initial=v),
    },
    "Saturation": {"lower": lambda v: blocks.Saturation(v, 2.0), "upper": lambda v: blocks.Saturation(0.0, v)},
    "DeadZone": {"lower": lambda v: blocks.DeadZone(v, 2.0), "upper": lambda v: blocks.DeadZone(0.0, v)},
    "Quantizer": {"step": lambda v: blocks.Quantizer(v), "offset": lambda v: blocks.Quantizer(0.1, offset=v)},
    "Switch": {"threshold": lambda v: blocks.Switch(v)},
    "Relay": {
        "on": lambda v: blocks.Relay(v, 0.0),
        "off": lambda v: blocks.Relay(2.0, v),
        "y_on": lambda v: blocks.Relay(1.0, 0.0, y_on=v),
        "y_off": lambda v: blocks.Relay(1.0, 0.0, y_off=v),
    },
    "RateLimiter": {
        "rising": lambda v: blocks.RateLimiter(v, 1.0, sample_period=0.1),
        "falling": lambda v: blocks.RateLimiter(1.0, v, sample_period=0.1),
    },
    "PID": {
        "kp": lambda v: blocks.PID(v, 1.0, 1.0, limits=(0.0, 2.0)),
        "N": lambda v: blocks.PID(1.0, 1.0, 1.0, N=v),
        "kb": lambda v: blocks.PID(1.0, 1.0, limits=(0.0, 2.0), kb=v),
        "lower": lambda v: blocks.PID(1.0, 1.0, limits=(v, 2.0)),
        "upper": lambda v: blocks.PID(1.0, 1.0, limits=(0.0, v)),
    },
    "DiscretePID": {
        "kp": lambda v: blocks.DiscretePID(v, 1.0, 1.0, sample_period=0.1, limits=(0.0, 2.0)),
        "N": lambda v: blocks.DiscretePID(1.0, 1.0, 1.0, sample_period=0.1, N=v),
        "kb": lambda v: blocks.DiscretePID(1.0, 1.0, sample_period=0.1, limits=(0.0, 2.0), kb=v),
        "lower": lambda v: blocks.DiscretePID(1.0, 1.0, sample_period=0.1, limits=(v, 2.0)),
        "upper": lambda v: blocks.DiscretePID(1.0, 1.0, sample_period=0.1, limits=(0.0, v)),
    },
    "LowPass": {"a": lambda v: LowPass(v)},
    "HighPass": {"a": lambda v: HighPass(v)},
    "UniformNoise": {
        "low": lambda v: UniformNoise(v, 1.0),
        "high": lambda v: UniformNoise(0.0, v),
        "seed": lambda v: UniformNoise(0.0, 1.0, seed=v),
    },
    "GaussianNoise": {
        "std": lambda v: GaussianNoise(v),
        "mean": lambda v: GaussianNoise(1.0, mean=v),
        "seed": lambda v: GaussianNoise(1.0, seed=v),
    },
    "CurrentSensor": {
        "noise": lambda v: CurrentSensor(noise=v),
        "seed": lambda v: CurrentSensor(seed=v),
        "quantum": lambda v: CurrentSensor(quantum=v),
    },
    "ProbingSignal": {
        "A0": lambda v: ProbingSignal(v, 0.01),
        "eps": lambda v: ProbingSignal(1.0, v),
        "delay": lambda v: ProbingSignal(1.0, 0.01, delay=v),
    },
    "GradientEstimator": {"gamma": lambda v: GradientEstimator(v), "start": lambda v: GradientEstimator(1.0, start=v)},
    "VirtualOutput": {"eps": lambda v: VirtualOutput(v, -5e-4), "l": lambda v: VirtualOutput(0.01, v)},
    "AlgebraicFlux": {"l": lambda v: AlgebraicFlux(v)},
    "FluxObserver": {
        **_ball(lambda b: FluxObserver(b, 8000.0), "k"),
        "gamma_lambda": lambda v: FluxObserver(P, v),
    },
    "KKLMomentumObserver": {
        **_ball(lambda b: KKLMomentumObserver(b, 30.0), "mgk"),
        "gamma_p": lambda v: KKLMomentumObserver(P, v),
        "force": lambda v: KKLMomentumObserver(P, 30.0, force=v),
    },
    "LuenbergerMomentumObserver": {
        **_ball(lambda b: LuenbergerMomentumObserver(b, 700.0, 1e4), "mgk"),
        "c1": lambda v: LuenbergerMomentumObserver(P, v, 1e4),
        "c2": lambda v: LuenbergerMomentumObserver(P, 700.0, v),
    },
    "IDAPBC": {
        **_ball(lambda b: IDAPBC(b, **IDA_PBC_GAINS), "mgk"),
        "Kp": lambda v: IDAPBC(P, v, IDA_PBC_GAINS["alpha"]),
        "alpha": lambda v: IDAPBC(P, IDA_PBC_GAINS["Kp"], v),
    },
    "BacksteppingIntegral": {
        **_ball(lambda b: BacksteppingIntegral(b, 1.0, 340.0, 3.0), "mgRck"),
        "Ki": lambda v: BacksteppingIntegral(P, v, 340.0, 3.0),
        "gamma1": lambda v: BacksteppingIntegral(P, 1.0, v, 3.0),
        "gamma2": lambda v: BacksteppingIntegral(P, 1.0, 340.0, v),
    },
    "IntegralStateFeedback": {
        "k1": lambda v: IntegralStateFeedback(P, v, 1.0, 1.0, 1.0),
        "k2": lambda v: IntegralStateFeedback(P, 1.0, v, 1.0, 1.0),
        "k3": lambda v: IntegralStateFeedback(P, 1.0, 1.0, v, 1.0),
        "ki": lambda v: IntegralStateFeedback(P, 1.0, 1.0, 1.0, v),
    },
    "FluxPosition": {
        "eps": lambda v: FluxPosition(v, 5e-5, -5e-4),
        "db": lambda v: FluxPosition(0.01, v, -5e-4),
        "l": lambda v: FluxPosition(0.01, 5e-5, v),
    },
    "FluxErrorGain": {"eps": lambda v: FluxErrorGain(v, -5e-4), "l": lambda v: FluxErrorGain(0.01, v)},
    "AdaptiveFlux": _ball(lambda b: AdaptiveFlux(b, 0.1, 2.0), "k"),
    "LevitatedBall": _ball(LevitatedBall, "mgRck"),
    "KalmanObserver": {
        **_ball(lambda b: KalmanObserver(b, "ekf", 1e-3), "mgck"),
        "R_meas": lambda v: KalmanObserver(P, "ekf", 1e-3, R_meas=v),
    },
}
# what the table leaves to the tests above: array parameters, structure, a value derived from others
ELSEWHERE = {
    "Constant": {"value"},
    "Sum": {"signs"},
    "LTI": {"n", "m", "r", "A", "B", "C", "D"},
    "DiscreteLTI": {"n", "m", "r", "A", "B", "C", "D"},
    "DiscreteObserver": {"n", "m", "r", "A", "B", "C", "D"},
    "DigitalSensorless": {"*"},  # its 30 parameters: tests/blocks/maglev/test_digital.py
    "Delay": {"d"},
    "WZOH": {"w"},
    "Playback": {"interpolate", "t", "values"},
    "KalmanObserver": {"Q"},
    "IntegralStateFeedback": {"lam_star"},
    "Function": {"*"},  # the user's own parameters
    "Product": set(),
    "Integrator": set(),
    "ZeroOrderHold": set(),
    "Clock": set(),
    "Mux": set(),
    "Demux": set(),
    "Selector": {"indices"},
    "Lookup1D": {"extrapolate", "breakpoints", "values"},
    "Switch": {"strict"},
    "RateLimiter": {"sample_period"},
    "TransferFunction": {"n", "m", "r", "A", "B", "C", "D"},
    "DiscreteTransferFunction": {"n", "m", "r", "A", "B", "C", "D"},
    # a zero ki or kd, no limits: no state or limit to set (structural, tests/blocks/test_toolbox.py)
    "PID": {"ki", "kd", "limited", "has_integral", "has_derivative"},
    "DiscretePID": {"ki", "kd", "limited", "has_integral", "has_derivative", "sample_period", "method"},
}
DEFAULTS = {"UniformNoise": {"low": 0.0, "high": 1.0}}  # the other bound's value in the base block


def _base(kind: str, name: str) -> Block:
    """The block built with a valid value of the argument behind ``name``."""
    valid = DEFAULTS.get(kind, {}).get(name, -5e-4 if name == "l" else 1.0)
    return SCALARS[kind][name](valid)


def _outcome(make):
    try:
        return make(), None
    except (TypeError, ValueError) as err:
        return None, str(err)


CASES = [(kind, name, v) for kind, table in SCALARS.items() for name in table for v in PROBES]


@pytest.mark.parametrize("kind, name, v", CASES, ids=[f"{k}.{n}={v:g}" for k, n, v in CASES])
def test_an_override_is_accepted_exactly_when_the_constructor_accepts_the_value(kind, name, v):
    make = SCALARS[kind][name]
    base = _base(kind, name)
    built, ctor_error = _outcome(lambda: make(v))
    copy, copy_error = _outcome(lambda: base.with_params(**{name: v}))
    over, over_error = _outcome(lambda: seed_params(base, 0, {f"block.{name}": v}))
    assert (ctor_error is None) == (copy_error is None) == (over_error is None), (ctor_error, copy_error, over_error)
    if ctor_error is None:
        np.testing.assert_array_equal(copy.p, built.p)  # the very numbers the constructor stores
    else:
        assert copy_error.startswith(f"{kind}: ") and name in copy_error
        assert over_error.startswith(f"block 'block' ({kind}): ") and name in over_error


def _library_blocks() -> dict[str, type]:
    return {
        n: c
        for pkg in (blocks, blocks.maglev)
        for n in pkg.__all__
        if isinstance(c := getattr(pkg, n), type) and issubclass(c, Block) and c is not Block
    }


def test_the_tables_cover_every_parameter_of_every_library_block():
    """A new block, or a new parameter, must get its place in the tables above (and so a check test)."""
    samples = {kind: _base(kind, next(iter(table))) for kind, table in SCALARS.items()}
    samples.update(
        Constant=Constant(1.0),
        Sum=Sum(),
        LTI=LTI(control.tf([1.0], [1.0, 1.0])),
        DiscreteLTI=blocks.DiscreteLTI(control.tf([1.0], [1.0, 1.0]), 0.1),
        DiscreteObserver=blocks.DiscreteObserver(([[0.5]], [[1.0]], [[1.0]], [[0.0]]), [[0.2]], 0.1),
        DigitalSensorless=MAGLEV_EXAMPLES["DigitalSensorless"](),
        Delay=Delay(0.1),
        WZOH=WZOH(0.1),
        Playback=Playback([0.0, 1.0], [1.0, 2.0]),
        Function=Function(lambda t, u, p, y: None),
        Product=blocks.Product(),
        Integrator=blocks.Integrator(),
        ZeroOrderHold=blocks.ZeroOrderHold(0.1),
        Clock=blocks.Clock(),
        Mux=blocks.Mux(),
        Demux=blocks.Demux(),
        Selector=blocks.Selector([0], size=2),
        Lookup1D=blocks.Lookup1D([0.0, 1.0], [1.0, 2.0]),
        TransferFunction=blocks.TransferFunction([1.0], [1.0, 1.0]),
        DiscreteTransferFunction=blocks.DiscreteTransferFunction([1.0], [1.0, -0.5], 0.1),
    )
    assert set(samples) == set(_library_blocks())
    for kind, blk in samples.items():
        covered = set(SCALARS.get(kind, {})) | ELSEWHERE.get(kind, set())
        assert "*" in covered or set(blk.param_names) == covered, kind
        for name in blk.param_names:  # what a block catalogue reads
            assert blk.param_checks[name].valid and name in blk.param_units
    assert math.isclose(LevitatedBall(P).param("m"), P.m) and LevitatedBall(P).param_units["R"] == "Ohm"


# -- the paper's assemblies: their inner parameters are checked like their tunings' fields --------------


def _paper_systems() -> dict:
    from systems.maglev import AdaptiveObserver, MonolithicObserver, SensorlessObserver, SlidingWindowObserver

    return {
        "adaptive": AdaptiveObserver(P),
        "sensorless": SensorlessObserver(P),
        "sliding": SlidingWindowObserver(P),
        "prop5": MonolithicObserver(P),
    }


PAPER_OVERRIDES = [
    ("adaptive", "YR.a", -500.0, r"block 'YR' \(Function\): parameter a must be > 0, got -500"),
    ("adaptive", "q_hat.c", 0.0, r"block 'q_hat' \(Function\): parameter c must be > 0, got 0"),
    ("sensorless", "q_hat.c", -0.005, r"block 'q_hat' \(Function\): parameter c must be > 0"),
    ("sliding", "yv.l", 5e-4, r"block 'yv' \(Function\): parameter l must be < 0, got 0\.0005"),
    ("sliding", "ratio.l", 0.0, r"block 'ratio' \(Function\): parameter l must be < 0, got 0"),
    ("sliding", "pebo.R", -2.52, r"block 'pebo' \(Function\): parameter R must be > 0"),
    ("sliding", "pebo.k", 0.0, r"block 'pebo' \(Function\): parameter k must be > 0"),
    ("prop5", "prop5.eps", -0.01, r"block 'prop5' \(Prop5Observer\): parameter eps must be > 0"),
    ("prop5", "prop5.gamma", 0.0, r"block 'prop5' \(Prop5Observer\): parameter gamma must be > 0"),
    ("prop5", "prop5.l", 1e-3, r"block 'prop5' \(Prop5Observer\): parameter l must be < 0"),
    ("prop5", "prop5.start", -1.0, r"block 'prop5' \(Prop5Observer\): parameter start must be >= 0"),
    ("prop5", "prop5.c", -0.005, r"block 'prop5' \(Prop5Observer\): parameter c must be > 0"),
]


@pytest.mark.parametrize(
    "system, name, value, match", PAPER_OVERRIDES, ids=[f"{s}:{n}" for s, n, _, _ in PAPER_OVERRIDES]
)
def test_the_paper_systems_refuse_overrides_their_tunings_refuse(system, name, value, match):
    # before: plain values in params={...}, so any finite override passed (a negative pole, a positive bound)
    diagram = _paper_systems()[system]
    with pytest.raises(ValueError, match=match):
        seed_params(diagram, 0, {name: value})
    assert seed_params(diagram, 0, {name: _paper_value(diagram, name)}) == {}  # the constructed value passes


def _paper_value(diagram, name: str) -> float:
    block, _, param = name.rpartition(".")
    return diagram.blocks[block].param(param)


def test_the_paper_systems_declare_units():
    systems = _paper_systems()
    assert systems["adaptive"].blocks["YR"].param_units == {"a": "1/s"}
    assert systems["sliding"].blocks["pebo"].param_units == {"R": "Ohm", "k": "H m"}
    prop5 = systems["prop5"].blocks["prop5"]
    assert (prop5.param_units["eps"], prop5.param_units["d"], prop5.param_units["l"]) == ("s", "s", "m")
