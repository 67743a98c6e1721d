"""The block library: source and static-map values, filter responses, parameter checks, noise."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from blocks import (
    LTI,
    WZOH,
    Constant,
    CurrentSensor,
    Delay,
    DiscreteLTI,
    Function,
    Gain,
    GaussianNoise,
    HighPass,
    Integrator,
    LowPass,
    Playback,
    Product,
    Pulse,
    Sine,
    Step,
    Sum,
    UniformNoise,
    ZeroOrderHold,
)
from blocks.maglev import SIMULATION_PARAMS, KalmanObserver, LevitatedBall, LuenbergerMomentumObserver
from systems import Diagram
from systems import simulate as _simulate


def simulate(*args, **kwargs):
    """The interpreted engine under test: engine="auto" would choose by the state of the compile cache."""
    return _simulate(*args, engine="interpreted", **kwargs)


def _run(blocks: dict, wires=(), t_final=0.1, dt=1e-3, method="euler", **kw):
    d = Diagram()
    for name, b in blocks.items():
        d.add(name, b)
    for src, *dst in wires:
        d.connect(src, *dst)
    return simulate(d, t_final, dt, method=method, **kw)


# -- sources -------------------------------------------------------------------------


def test_constant_scalar_and_vector():
    r = _run({"a": Constant(2.5), "b": Constant([1.0, -3.0, 0.25])})
    assert np.all(r["a.y"] == 2.5)
    assert r["b.y"].shape == (101, 3) and np.all(r["b.y"] == [1.0, -3.0, 0.25])


@pytest.mark.parametrize("time, dt", [(0.25, 1e-3), (0.33, 0.03), (0.9, 0.3), (0.0, 0.01)])
def test_step_switches_at_its_time(time, dt):
    # 11 * 0.03 = 0.32999999999999996 < 0.33 and 3 * 0.3 = 0.8999999999999999 < 0.9: the switch
    # still happens at that grid time, i.e. k >= round(time / dt) in integers.
    n = 40
    r = _run({"s": Step(time, before=-1.0, after=3.0)}, t_final=n * dt, dt=dt)
    k = np.arange(n + 1)
    assert np.array_equal(r["s.y"], np.where(k >= round(time / dt), 3.0, -1.0))


@pytest.mark.parametrize("dt", [1e-3, 3e-3, 0.03])
def test_pulse_high_for_duty_period_then_low_and_low_before_delay(dt):
    # at dt = 0.03: period 10 steps, high 3 steps, delay 11 steps (11 * 0.03 < 0.33 by rounding);
    # the expected values come from integer arithmetic on the step index
    low, high, period, duty, delay = -1.0, 2.0, 0.3, 0.3, 0.33
    r = _run({"p": Pulse(low, high, period, duty, delay)}, t_final=1.5, dt=dt)
    k = np.arange(len(r))
    P, H, D = round(period / dt), round(duty * period / dt), round(delay / dt)
    expected = np.where((k >= D) & ((k - D) % P < H), high, low)
    assert np.array_equal(r["p.y"], expected)


@pytest.mark.parametrize("duty, value", [(0.0, -1.0), (1.0, 2.0)])
def test_pulse_duty_extremes(duty, value):
    r = _run({"p": Pulse(-1.0, 2.0, 0.02, duty, delay=0.01)})
    assert np.all(r["p.y"][:10] == -1.0)
    assert np.all(r["p.y"][10:] == value)


def test_sine_values():
    A, f, ph, off = 1.7, 3.0, 0.4, -0.5
    r = _run({"s": Sine(A, f, ph, off)})
    # the definition offset + A sin(2 pi f t + phase), same operations up to association
    np.testing.assert_allclose(r["s.y"], off + A * np.sin(2 * np.pi * f * r.t + ph), rtol=0, atol=1e-14)
    assert np.all(_run({"z": Sine(2.0, 0.0, math.pi / 2)})["z.y"] == 2.0)


# -- static maps -------------------------------------------------------------------------


def _sources():
    return {"a": Sine(1.0, 2.0, 0.3), "b": Sine(0.5, 5.0, 1.0, 0.2), "c": Constant(-1.5)}


def test_gain_scalar_and_vector():
    r = _run(
        {**_sources(), "v": Constant([1.0, -2.0]), "g": Gain(-2.5), "gv": Gain(4.0, size=2)},
        [("a.y", "g.u"), ("v.y", "gv.u")],
    )
    assert np.array_equal(r["g.y"], -2.5 * r["a.y"])
    assert np.all(r["gv.y"] == [4.0, -8.0])


def test_sum_signs():
    r = _run(
        {**_sources(), "s": Sum("+-"), "s3": Sum("-+-")},
        [("a.y", "s.u1", "s3.u1"), ("b.y", "s.u2", "s3.u2"), ("c.y", "s3.u3")],
    )
    np.testing.assert_allclose(r["s.y"], r["a.y"] - r["b.y"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(r["s3.y"], -r["a.y"] + r["b.y"] + 1.5, rtol=0, atol=1e-15)


def test_vector_sum_is_elementwise():
    r = _run(
        {"u": Constant([1.0, 2.0, 3.0]), "v": Constant([0.5, -4.0, 10.0]), "s": Sum("+-", size=3)},
        [("u.y", "s.u1"), ("v.y", "s.u2")],
    )
    assert np.all(r["s.y"] == [0.5, 6.0, -7.0])


def test_product():
    r = _run({**_sources(), "p": Product(3)}, [("a.y", "p.u1"), ("b.y", "p.u2"), ("c.y", "p.u3")])
    np.testing.assert_allclose(r["p.y"], -1.5 * r["a.y"] * r["b.y"], rtol=1e-15, atol=1e-16)


def test_function_with_params_and_time():
    def fn(t, u, p, y):
        y[0] = p[0] * u[0] * u[1] + t
        y[1] = u[0] - p[1]

    f = Function(fn, inputs=2, outputs=2, params={"k": 3.0, "off": 0.5})
    assert [q.name for q in f.inputs] == ["u1", "u2"] and [q.name for q in f.outputs] == ["y1", "y2"]
    r = _run({**_sources(), "f": f}, [("a.y", "f.u1"), ("b.y", "f.u2")])
    np.testing.assert_allclose(r["f.y1"], 3.0 * r["a.y"] * r["b.y"] + r.t, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(r["f.y2"], r["a.y"] - 0.5, rtol=0, atol=1e-15)


# -- continuous filters ---------------------------------------------------------------------


def test_lowpass_step_response():
    a, dt = 5.0, 1e-3
    r = _run({"s": Step(0.0), "f": LowPass(a)}, [("s.y", "f.u")], t_final=2.0, dt=dt, method="rk4")
    # RK4 on x' = a (1 - x): per-step error ~ (a dt)^5 / 120 = 2.6e-14, over 2000 steps <= 5e-11
    np.testing.assert_allclose(r["f.y"], 1.0 - np.exp(-a * r.t), rtol=0, atol=1e-10)


def test_highpass_step_response():
    # HighPass is a s / (s + a) (its docstring): the unit-step response is a e^{-a t}
    a, dt = 5.0, 1e-3
    r = _run({"s": Step(0.0), "f": HighPass(a)}, [("s.y", "f.u")], t_final=2.0, dt=dt, method="rk4")
    np.testing.assert_allclose(r["f.y"], a * np.exp(-a * r.t), rtol=0, atol=a * 1e-10)


def test_lowpass_initial_state():
    r = _run({"s": Constant(0.0), "f": LowPass(4.0, x0=2.0)}, [("s.y", "f.u")], t_final=1.0, dt=1e-3, method="rk4")
    np.testing.assert_allclose(r["f.y"], 2.0 * np.exp(-4.0 * r.t), rtol=0, atol=1e-10)


def test_lti_from_a_transfer_function():
    # 10 / (s + 10): step response 1 - e^{-10 t}; given as a python-control TransferFunction
    f = LTI(control.tf([10.0], [1.0, 10.0]))
    assert f.n_states == 1 and not f.has_feedthrough()
    r = _run({"s": Step(0.0), "f": f}, [("s.y", "f.u")], t_final=1.0, dt=1e-3, method="rk4")
    np.testing.assert_allclose(r["f.y"], 1.0 - np.exp(-10.0 * r.t), rtol=0, atol=1e-10)


# -- parameter validation ---------------------------------------------------------------------------

_A = np.array([[0.0, 1.0], [-2.0, -3.0]])
_B = np.array([[0.0], [1.0]])
_C = np.array([[1.0, 0.0]])
_D = np.array([[0.0]])

BAD = [
    (lambda: LowPass(0.0), ValueError, r"LowPass: parameter a must be > 0, got 0\.0"),
    (lambda: LowPass(-2.0), ValueError, r"LowPass: parameter a must be > 0"),
    (lambda: LowPass(math.nan), ValueError, r"LowPass: parameter a must be finite"),
    (lambda: LowPass("fast"), TypeError, r"LowPass: parameter a must be a real number"),
    (lambda: LowPass(1.0, x0=math.inf), ValueError, r"LowPass: parameter x0 must be finite"),
    (lambda: HighPass(0.0), ValueError, r"HighPass: parameter a must be > 0"),
    (lambda: Pulse(0, 1, 0.1, duty=1.5), ValueError, r"Pulse: parameter duty must be in \[0\.0, 1\.0\], got 1\.5"),
    (lambda: Pulse(0, 1, 0.1, duty=-0.1), ValueError, r"Pulse: parameter duty must be in"),
    (lambda: Pulse(0, 1, 0.0), ValueError, r"Pulse: parameter period must be > 0"),
    (lambda: Pulse(0, 1, 0.1, delay=-1.0), ValueError, r"Pulse: parameter delay must be >= 0"),
    (lambda: Pulse(math.nan, 1, 0.1), ValueError, r"Pulse: parameter low must be finite"),
    (lambda: Sine(1.0, -1.0), ValueError, r"Sine: parameter frequency must be >= 0"),
    (lambda: Sine(math.inf, 1.0), ValueError, r"Sine: parameter amplitude must be finite"),
    (lambda: Step(math.nan), ValueError, r"Step: parameter time must be finite"),
    (lambda: Constant([1.0, math.nan]), ValueError, r"Constant: parameter value must be finite"),
    (lambda: Gain(math.inf), ValueError, r"Gain: parameter k must be finite"),
    (lambda: Gain(1.0, size=0), ValueError, r"Gain: parameter size must be a positive integer, got 0"),
    (lambda: Gain(1.0, size=1.5), ValueError, r"Gain: parameter size must be a positive integer"),
    (lambda: Sum(""), ValueError, r"Sum: signs must be a non-empty string of '\+' and '-', got ''"),
    (lambda: Sum("+*"), ValueError, r"Sum: signs must be .* got '\+\*'"),
    (lambda: Sum("++", size=0), ValueError, r"Sum: parameter size must be a positive integer"),
    (lambda: Product(0), ValueError, r"Product: parameter n must be a positive integer"),
    (lambda: Function(3.0), TypeError, r"Function: fn must be callable"),
    (lambda: Integrator([0.0, math.nan]), ValueError, r"Integrator: parameter x0 must be finite"),
    (lambda: LTI((_A, _B, _C, np.zeros((2, 1)))), ValueError, r"LTI: inconsistent shapes .*D\(2, 1\)"),
    (lambda: LTI((_A, np.zeros((3, 1)), _C, _D)), ValueError, r"LTI: inconsistent shapes A\(2, 2\) B\(3, 1\)"),
    (lambda: LTI((_A * math.nan, _B, _C, _D)), ValueError, r"LTI: parameter A must be finite"),
    (lambda: LTI((_A, _B, _C, _D), x0=[1.0]), ValueError, r"LTI: x0 has 1 entries, the system has 2 states"),
    (lambda: LTI(control.ss(_A, _B, _C, _D, 0.1)), ValueError, r"LTI: sys must be continuous.*dt = 0\.1.*DiscreteLTI"),
    (lambda: LTI("s + 1"), TypeError, r"LTI: expected a control\.StateSpace"),
    (lambda: LTI(([[]], np.zeros((0, 1)), np.zeros((1, 0)), [[1.0]])), ValueError, r"LTI: sys has no state"),
    (lambda: DiscreteLTI((_A, _B, _C, _D), -1e-3), ValueError, r"DiscreteLTI: parameter sample_period must be > 0"),
    (
        lambda: DiscreteLTI((_A, _B, _C, _D), math.inf),
        ValueError,
        r"DiscreteLTI: parameter sample_period must be finite",
    ),
    (
        lambda: DiscreteLTI(control.ss(_A * 0.1, _B, _C, _D, 0.1), 0.2),
        ValueError,
        r"DiscreteLTI: sys\.dt = 0\.1 differs from sample_period = 0\.2",
    ),
    (lambda: ZeroOrderHold(-0.01), ValueError, r"ZeroOrderHold: parameter sample_period must be > 0"),
    (lambda: ZeroOrderHold(0.0), ValueError, r"ZeroOrderHold: parameter sample_period must be > 0"),
    (lambda: ZeroOrderHold(0.01, size=0), ValueError, r"ZeroOrderHold: parameter size must be a positive integer"),
    (lambda: Delay(0.0), ValueError, r"Delay: parameter d must be > 0"),
    (lambda: Delay(math.inf), ValueError, r"Delay: parameter d must be finite"),
    (lambda: Delay(0.1, initial=math.nan), ValueError, r"Delay: parameter initial must be finite"),
    (lambda: WZOH(-0.02), ValueError, r"WZOH: parameter w must be > 0"),
    (
        lambda: UniformNoise(1.0, 0.0),
        ValueError,
        r"UniformNoise: parameters low = 1\.0, high = 0\.0 must satisfy low <= high",
    ),
    (lambda: UniformNoise(0.0, math.inf), ValueError, r"UniformNoise: parameter high must be finite"),
    (
        lambda: UniformNoise(0, 1, sample_period=-1.0),
        ValueError,
        r"UniformNoise: parameter sample_period must be > 0",
    ),
    (
        lambda: UniformNoise(0, 1, sample_period=math.nan),
        ValueError,
        r"UniformNoise: parameter sample_period must be finite",
    ),
    (
        lambda: UniformNoise(0, 1, seed=-1),
        ValueError,
        r"UniformNoise: parameter seed must be an integer in \[0, 2\*\*53\)",
    ),
    (lambda: UniformNoise(0, 1, seed=1.5), ValueError, r"UniformNoise: parameter seed must be an integer"),
    (lambda: UniformNoise(0, 1, seed=2**53), ValueError, r"UniformNoise: parameter seed must be an integer"),
    (lambda: UniformNoise(0, 1, seed=True), ValueError, r"UniformNoise: parameter seed must be an integer"),
    (lambda: GaussianNoise(-1.0), ValueError, r"GaussianNoise: parameter std must be >= 0"),
    (lambda: GaussianNoise(1.0, mean=math.nan), ValueError, r"GaussianNoise: parameter mean must be finite"),
    (
        lambda: GaussianNoise(1.0, sample_period=0.0),
        ValueError,
        r"GaussianNoise: parameter sample_period must be > 0",
    ),
]

# Construction errors that used to come from int(), numpy or python-control without the block's name (issue 12).
UNNAMED_BEFORE = [
    (lambda: LTI(control.tf([1, 0, 0], [1, 1])), ValueError, r"LTI: sys has no state-space realization \(.*non-proper"),
    (
        lambda: DiscreteLTI(control.tf([1, 0, 0], [1, 1]), 0.1),
        ValueError,
        r"DiscreteLTI: sys has no state-space realization .*needs a proper transfer function",
    ),
    (lambda: LTI(([[1.0]], "b", [[1.0]], [[0.0]])), TypeError, r"LTI: parameter B must be a real number"),
    (lambda: GaussianNoise(1.0, seed="abc"), TypeError, r"GaussianNoise: parameter seed must be an integer in"),
    (lambda: GaussianNoise(1.0, seed=None), TypeError, r"GaussianNoise: parameter seed must be an integer in"),
    (lambda: UniformNoise(0, 1, seed=[1]), TypeError, r"UniformNoise: parameter seed must be an integer in"),
    (lambda: CurrentSensor(seed="1"), TypeError, r"CurrentSensor: parameter seed must be an integer in"),
    (lambda: Sum(3), ValueError, r"Sum: signs must be a non-empty string of '\+' and '-', got 3"),
    (lambda: Gain(1, size="2"), TypeError, r"Gain: parameter size must be a positive integer, got '2'"),
    (lambda: Product("2"), TypeError, r"Product: parameter n must be a positive integer, got '2'"),
    (lambda: Integrator(x0=[]), ValueError, r"Integrator: x0 must have at least one entry"),
    (lambda: Constant([]), ValueError, r"Constant: value must have at least one entry"),
    (lambda: LowPass(1.0, x0=[1.0, 2.0]), ValueError, r"LowPass: x0 takes 1 value \(the filter's state\), got 2"),
    (lambda: HighPass(1.0, x0=[]), ValueError, r"HighPass: x0 takes 1 value"),
    (lambda: LowPass("2"), TypeError, r"LowPass: parameter a must be a real number, got '2'"),
    (lambda: Constant(["1", 2]), TypeError, r"Constant: parameter value must be a real number or an array"),
    (
        lambda: GaussianNoise(1.0, sample_period="x"),
        TypeError,
        r"GaussianNoise: parameter sample_period must be a real",
    ),
    (lambda: Function(lambda t, u, p, y: None, inputs=-1), ValueError, r"Function: inputs must be a number .* >= 0"),
    (lambda: Function(lambda t, u, p, y: None, outputs=0), ValueError, r"Function: outputs must be a number .* >= 1"),
    (lambda: Playback("ab", [1.0, 2.0]), TypeError, r"Playback: parameter t must be a real number"),
    (lambda: LevitatedBall(SIMULATION_PARAMS, x0="abc"), TypeError, r"LevitatedBall: parameter x0 must be a real"),
    (lambda: LuenbergerMomentumObserver(SIMULATION_PARAMS, 1.0, 1.0, z0=5.0), ValueError, r"z0 = \(z1, z2\) takes 2"),
    (
        lambda: KalmanObserver(SIMULATION_PARAMS, sample_period=1e-3, sigma_points=5),
        ValueError,
        r"KalmanObserver: sigma_points = \(alpha, beta, kappa\) takes 3 finite values",
    ),
]


@pytest.mark.parametrize("make, exc, pattern", UNNAMED_BEFORE, ids=[p for _, _, p in UNNAMED_BEFORE])
def test_construction_errors_name_the_block_and_what_is_valid(make, exc, pattern):
    with pytest.raises(exc, match=pattern):
        make()


@pytest.mark.parametrize("make, exc, pattern", BAD, ids=[p for _, _, p in BAD])
def test_bad_parameter_names_block_and_parameter(make, exc, pattern):
    with pytest.raises(exc, match=pattern):
        make()


def test_with_params_checks_names_shapes_and_values():
    g = Gain(2.0)
    assert g.with_params(k=3.0).param("k") == 3.0 and g.param("k") == 2.0  # a copy
    with pytest.raises(KeyError, match=r"Gain: no parameter 'kk'; parameters are \['k'\]"):
        g.with_params(kk=1.0)
    with pytest.raises(ValueError, match=r"Gain: parameter k has 1 entries, got 2"):
        g.with_params(k=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"Gain: parameter k must be finite"):
        g.with_params(k=math.nan)


def test_discrete_lti_accepts_a_matching_discrete_sys():
    sysd = control.ss(_A * 0.1, _B, _C, _D, 0.01)
    blk = DiscreteLTI(sysd, 0.01)
    np.testing.assert_array_equal(blk.param("A"), _A * 0.1)
    assert blk.sample_period == 0.01


# -- noise ----------------------------------------------------------------------------------


def _noise(block, t_final=0.1, dt=1e-3, extra=None, first=True):
    blocks = dict(extra or {})
    blocks = {"n": block, **blocks} if first else {**blocks, "n": block}
    return _run(blocks, t_final=t_final, dt=dt)["n.y"]


def test_same_seed_same_noise_different_seed_differs():
    a = _noise(GaussianNoise(1.0, seed=11), t_final=1.0)
    b = _noise(GaussianNoise(1.0, seed=11), t_final=1.0)
    c = _noise(GaussianNoise(1.0, seed=12), t_final=1.0)
    assert np.array_equal(a, b)
    assert not np.any(a == c)
    # independent streams: |corr| within 5 / sqrt(N) of 0 (N = 1001)
    assert abs(np.corrcoef(a, c)[0, 1]) < 5 / math.sqrt(a.size)


def test_noise_does_not_depend_on_insertion_order_or_other_blocks():
    alone = _noise(UniformNoise(-1.0, 1.0, sample_period=0.005, seed=9))
    others = {
        "m": UniformNoise(-1.0, 1.0, sample_period=0.005, seed=10),
        "g": GaussianNoise(2.0, seed=9),
        "s": Sine(1.0, 3.0),
    }
    assert np.array_equal(alone, _noise(UniformNoise(-1.0, 1.0, sample_period=0.005, seed=9), extra=others))
    assert np.array_equal(
        alone, _noise(UniformNoise(-1.0, 1.0, sample_period=0.005, seed=9), extra=others, first=False)
    )


def test_noise_samples_do_not_depend_on_dt():
    # sample k of the stream is drawn at the k-th hit, whatever the integration step
    fast = _noise(GaussianNoise(1.0, sample_period=0.01, seed=21), t_final=0.5, dt=1e-3)
    slow = _noise(GaussianNoise(1.0, seed=21), t_final=0.5, dt=0.01)
    assert np.array_equal(fast[::10], slow)


def test_uniform_noise_range_and_moments():
    low, high, size = -0.5, 1.5, 4
    y = _noise(UniformNoise(low, high, seed=123, size=size), t_final=5000.0, dt=1.0)
    assert y.shape == (5001, size)
    s = y.ravel()
    N = s.size
    assert s.min() >= low and s.max() < high
    assert s.min() < low + 0.01 and s.max() > high - 0.01  # N = 2e4 draws reach both ends
    w = high - low
    # mean: sigma = w / sqrt(12); 5 standard errors (two-sided p ~ 6e-7 for a fair generator)
    assert abs(s.mean() - (low + high) / 2) < 5 * (w / math.sqrt(12)) / math.sqrt(N)
    # variance: Var(s^2) = (mu4 - sigma^4) / N with mu4 = w^4 / 80, sigma^4 = w^4 / 144 -> w^4 / 180
    assert abs(s.var() - w**2 / 12) < 5 * w**2 / math.sqrt(180 * N)
    # the entries of the vector port are different streams
    assert abs(np.corrcoef(y[:, 0], y[:, 1])[0, 1]) < 5 / math.sqrt(y.shape[0])


def test_gaussian_noise_moments():
    std, mean = 0.3, 2.0
    s = _noise(GaussianNoise(std, seed=77, mean=mean, size=4), t_final=5000.0, dt=1.0).ravel()
    N = s.size
    # standard errors: std / sqrt(N) for the mean, ~ std / sqrt(2 N) for the sample std; 5 of each
    assert abs(s.mean() - mean) < 5 * std / math.sqrt(N)
    assert abs(s.std() - std) < 5 * std / math.sqrt(2 * N)
    # the fraction within one std is 0.6827 (binomial standard error sqrt(p (1 - p) / N))
    p = np.mean(np.abs(s - mean) < std)
    assert abs(p - 0.682689) < 5 * math.sqrt(0.682689 * 0.317311 / N)


def test_zero_std_gaussian_is_its_mean():
    assert np.all(_noise(GaussianNoise(0.0, mean=-1.25)) == -1.25)


def test_noise_is_held_between_sample_hits():
    y = _noise(GaussianNoise(1.0, sample_period=0.01, seed=1), t_final=0.2, dt=1e-3)
    blocks = y[:-1].reshape(20, 10)
    assert np.array_equal(blocks, np.repeat(blocks[:, :1], 10, axis=1))
    assert np.all(np.diff(blocks[:, 0]) != 0)  # a new sample at every hit
    assert y[-1] != blocks[-1, 0]  # t = 0.2 is a hit too
