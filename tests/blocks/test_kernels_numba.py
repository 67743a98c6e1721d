"""Every compilable block's kernels compile with numba and compute what the Python kernels compute.

Block classes are discovered from ``blocks.__all__``; each needs a small instance in ``EXAMPLES``.
"""

from __future__ import annotations

import math

import numba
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
    DiscreteLTI,
    Function,
    Gain,
    GaussianNoise,
    GradientEstimator,
    HighPass,
    Integrator,
    LowPass,
    ProbingSignal,
    Product,
    Pulse,
    ScheduledGain,
    Sine,
    Step,
    Sum,
    TimeSwitch,
    UniformNoise,
    ZeroOrderHold,
    param_index,
)
from blocks.maglev import (
    IDA_PBC_GAINS,
    IDAPBC,
    SIMULATION_PARAMS,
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

KERNELS = ("output", "derivative", "update", "guard")


_FN = param_index("fn", "k", "c")


def _fn(t, u, p, y):
    y[0] = p[_FN.k] * u[0] * u[1] + math.sin(t)
    y[1] = math.exp(-u[0] * u[0]) - p[_FN.c]


_A = np.array([[0.0, 1.0], [-4.0, -0.5]])
_B = np.array([[1.0, 0.0], [0.5, 2.0]])
_C = np.array([[1.0, -1.0], [0.3, 0.0], [0.0, 2.0]])
_D = np.array([[0.0, 0.1], [0.2, 0.0], [0.0, 0.0]])

# A small instance of every block class, with vector ports where the class has them.
EXAMPLES = {
    "Constant": lambda: Constant([1.5, -2.0]),
    "Step": lambda: Step(0.2, before=-1.0, after=2.0),
    "Pulse": lambda: Pulse(-1.0, 2.0, period=0.1, duty=0.3, delay=0.05),
    "Sine": lambda: Sine(1.3, 2.0, 0.4, 0.1),
    "Gain": lambda: Gain(2.5, size=2),
    "Sum": lambda: Sum("+-+", size=2),
    "Product": lambda: Product(3),
    "Function": lambda: Function(_fn, inputs=2, outputs={"y": 2}, params={"k": 1.7, "c": 0.25}, param_index=_FN),
    "Integrator": lambda: Integrator([0.1, -0.2]),
    "LTI": lambda: LTI((_A, _B, _C, _D), x0=[0.3, -0.4]),
    "LowPass": lambda: LowPass(5.0, x0=0.2),
    "HighPass": lambda: HighPass(5.0, x0=0.2),
    "DiscreteLTI": lambda: DiscreteLTI((_A * 0.1, _B, _C, _D), 0.01, x0=[0.3, -0.4]),
    "ZeroOrderHold": lambda: ZeroOrderHold(0.01, size=2),
    "Playback": lambda: blocks.Playback([0.0, 0.1, 0.2], [[0.0, 1.0], [0.5, -1.0], [1.0, 2.0]], hold=False),
    "Delay": lambda: Delay(0.01, initial=0.5, size=2),
    "WZOH": lambda: WZOH(0.02, size=2),
    "UniformNoise": lambda: UniformNoise(-1.0, 2.0, seed=12345, size=3),
    "GaussianNoise": lambda: GaussianNoise(0.5, seed=99, mean=1.0, size=3),
    "ScheduledGain": lambda: ScheduledGain(20.0, 1.0, tau=0.5, size=2),
    "TimeSwitch": lambda: TimeSwitch(0.2, size=2),
    # the toolbox (issue 14): static maps with corners, memories, routing, tables, transfer functions, PIDs
    "Clock": lambda: blocks.Clock(),
    "Ramp": lambda: blocks.Ramp(2.0, start=0.05, initial=-1.0),
    "Saturation": lambda: blocks.Saturation(-0.5, 0.25, size=3),
    "DeadZone": lambda: blocks.DeadZone(-0.5, 0.25, size=3),
    "Quantizer": lambda: blocks.Quantizer(0.3, offset=0.1, size=3),
    "Switch": lambda: blocks.Switch(0.1, criterion=">", size=2),
    "Relay": lambda: blocks.Relay(0.2, -0.2, y_on=2.0, y_off=-1.0, size=3),
    "RateLimiter": lambda: blocks.RateLimiter(3.0, 5.0, sample_period=0.1, y0=[0.2, -0.1, 0.0], size=3),
    "Lookup1D": lambda: blocks.Lookup1D([-0.5, 0.0, 0.5], [1.0, -1.0, 2.0], extrapolate=True, size=3),
    "Mux": lambda: blocks.Mux([1, 2]),
    "Demux": lambda: blocks.Demux([2, 1]),
    "Selector": lambda: blocks.Selector([2, 0, 2], size=3),
    "TransferFunction": lambda: blocks.TransferFunction([1.0, 0.5, 2.0], [1.0, 3.0, 2.0], x0=[0.1, -0.3]),
    "DiscreteTransferFunction": lambda: blocks.DiscreteTransferFunction([0.5, 0.2], [1.0, -0.9, 0.2], 0.01),
    "PID": lambda: blocks.PID(2.0, 1.5, 0.1, N=50.0, limits=(-0.5, 0.5), kb=2.0, integral0=0.2),
    "DiscretePID": lambda: blocks.DiscretePID(
        2.0, 1.5, 0.1, sample_period=0.01, method="tustin", N=50.0, limits=(-0.5, 0.5), kb=2.0
    ),
    # the levitated-ball library, with the parameter values of its docstrings
    "LevitatedBall": lambda: LevitatedBall(SIMULATION_PARAMS),
    "ProbingSignal": lambda: ProbingSignal(amplitude=1.0, eps=1 / 300, delay=0.01),
    "CurrentSensor": lambda: CurrentSensor(noise=0.003, seed=1, quantum=1e-3),
    "GradientEstimator": lambda: GradientEstimator(gamma=500.0, theta0=1.0, start=0.1),
    "VirtualOutput": lambda: VirtualOutput(eps=1 / 300, l=-5e-4),
    "AlgebraicFlux": lambda: AlgebraicFlux(l=-5e-4),
    "FluxObserver": lambda: FluxObserver(SIMULATION_PARAMS, 8000.0),
    "KKLMomentumObserver": lambda: KKLMomentumObserver(SIMULATION_PARAMS, gamma_p=30.0),
    "LuenbergerMomentumObserver": lambda: LuenbergerMomentumObserver(SIMULATION_PARAMS, c1=700.0, c2=1e4),
    "IDAPBC": lambda: IDAPBC(SIMULATION_PARAMS, **IDA_PBC_GAINS),
    "BacksteppingIntegral": lambda: BacksteppingIntegral(SIMULATION_PARAMS, Ki=1.0, gamma1=340.0, gamma2=3.0),
    "IntegralStateFeedback": lambda: IntegralStateFeedback(SIMULATION_PARAMS, 220.0, 3401.0, 1119.0, 45349.0),
    # the flux-based sensorless scheme (docs/sensorless.md)
    "FluxPosition": lambda: FluxPosition(eps=0.01, db=5e-5, l=-5e-4),
    "FluxErrorGain": lambda: FluxErrorGain(eps=0.01, l=-5e-4),
    "AdaptiveFlux": lambda: AdaptiveFlux(SIMULATION_PARAMS, lam0=0.1, R0=2.0),
}

# times that visit both sides of the Step, Pulse, TimeSwitch and GradientEstimator switches
TIMES = (0.0, 0.07, 0.37, 1.234)


def _block_classes() -> list[type]:
    found = []
    for pkg in (blocks, blocks.maglev):
        for name in pkg.__all__:
            obj = getattr(pkg, name)
            if isinstance(obj, type) and issubclass(obj, Block) and obj is not Block:
                found.append(obj)
    return found


CLASSES = _block_classes()


def test_discovery_sees_the_library():
    names = {c.__name__ for c in CLASSES}
    assert {"Constant", "LTI", "DiscreteLTI", "Delay", "WZOH", "GaussianNoise", "Function"} <= names


def _defined_kernels(blk: Block) -> list[str]:
    """The kernels a block defines, i.e. not the base class's no-op defaults."""
    out = []
    for name in KERNELS:
        fn = getattr(blk, name)
        if fn is None or fn is getattr(Block, name):
            continue
        out.append(name)
    return out


def _arrays(blk: Block, rng):
    x = rng.uniform(-1.0, 1.0, blk.n_states)
    if blk.state_names == ("k",):  # noise counters are whole numbers
        x = np.array([7.0])
    u = rng.uniform(-1.0, 1.0, blk.input_width)
    return x, u, blk.p.copy()


def _call(fn, name, t, x, u, p, blk):
    """Run one kernel on fresh copies and return what it writes (or returns, for a guard)."""
    x, u, p = x.copy(), u.copy(), p.copy()
    if name == "guard":
        return np.array([fn(t, x, u, p)])
    size = {"output": blk.output_width, "derivative": blk.n_states, "update": blk.n_states}[name]
    out = np.full(size, np.nan)
    fn(t, x, u, p, out)
    return out


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_kernels_compile_and_match_python(cls):
    if cls.python_only:
        pytest.skip(f"{cls.__name__} is python_only")
    if cls.__name__ not in EXAMPLES:
        pytest.fail(
            f"block class {cls.__name__} has no entry in EXAMPLES of tests/blocks/test_kernels_numba.py: "
            "add a small default instance so its kernels are compiled and checked"
        )
    blk = EXAMPLES[cls.__name__]()
    assert type(blk) is cls
    kernels = _defined_kernels(blk)
    assert "output" in kernels or not blk.outputs
    if blk.state_kind == "continuous":
        assert "derivative" in kernels
    if blk.state_kind == "discrete" and blk.n_states:
        assert "update" in kernels
    rng = np.random.default_rng(len(cls.__name__))
    x, u, p = _arrays(blk, rng)
    for name in kernels:
        py = getattr(blk, name)
        jit = numba.njit(py)
        for t in TIMES:
            expected = _call(py, name, t, x, u, p, blk)
            got = _call(jit, name, t, x, u, p, blk)
            # a kernel writes its whole output array
            assert np.all(np.isfinite(expected)), f"{cls.__name__}.{name} left entries unwritten: {expected}"
            # the same IEEE operations in the same order (numba does not enable fastmath); allow a
            # few ulp for libm calls (sin, exp, log, cos) that LLVM may resolve differently
            np.testing.assert_allclose(got, expected, rtol=4 * np.finfo(float).eps, atol=0.0, err_msg=f"{name} t={t}")


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_every_block_with_parameters_declares_where_its_kernels_read_them(cls):
    # the constructor holds a declared index to its parameters; a block without one reads p by bare offsets
    python_only = {"KalmanObserver": lambda: KalmanObserver(SIMULATION_PARAMS, "ekf", sample_period=1e-3)}
    blk = {**EXAMPLES, **python_only}[cls.__name__]()
    if blk.p.size:
        assert blk.param_index is not None, f"{cls.__name__} declares no param_index"
        assert blk.param_index._fields[0] == blk.param_names[0]


def test_kernels_accept_views_like_the_engine_passes():
    # the engine hands kernels slices of its flat arrays; p of LTI is unpacked by reshaping views
    blk = EXAMPLES["LTI"]()
    big_p = np.concatenate([np.full(3, 9.0), blk.p, np.full(2, 9.0)])
    p = big_p[3 : 3 + blk.p.size]
    x_big = np.array([5.0, 0.3, -0.4, 5.0])
    u_big = np.array([1.0, -0.5, 2.0, 8.0])
    y_big = np.zeros(5)
    jit = numba.njit(blk.output)
    jit(0.0, x_big[1:3], u_big[1:3], p, y_big[1:4])
    # y = C x + D u by hand
    expected = _C @ np.array([0.3, -0.4]) + _D @ np.array([-0.5, 2.0])
    np.testing.assert_allclose(y_big[1:4], expected, rtol=1e-15, atol=1e-15)
    assert y_big[0] == 0.0 and y_big[4] == 0.0  # neighbours untouched
