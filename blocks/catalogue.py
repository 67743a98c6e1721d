"""The block catalogue: a small instance of every library block, and what each declares, as a table.

``EXAMPLES`` builds one instance of every block class in ``blocks.__all__``
(``blocks.maglev.catalogue`` the paper's); the contract test compiles and
checks each, and the documentation's catalogue page is :func:`markdown` of
them: ports and sizes, parameters with units and valid ranges and their place
in ``p``, states, feedthrough, sample behaviour and where a kernel is not
smooth, all read from the blocks themselves.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from . import (
    LTI,
    PID,
    WZOH,
    Block,
    Clock,
    Constant,
    CurrentSensor,
    DeadZone,
    Delay,
    Demux,
    DiscreteLTI,
    DiscreteObserver,
    DiscretePID,
    DiscreteTransferFunction,
    Function,
    Gain,
    GaussianNoise,
    GradientEstimator,
    HighPass,
    Integrator,
    Lookup1D,
    LowPass,
    Mux,
    Playback,
    ProbingSignal,
    Product,
    Pulse,
    Quantizer,
    Ramp,
    RateLimiter,
    Relay,
    Saturation,
    ScheduledGain,
    Selector,
    Sine,
    Step,
    Sum,
    Switch,
    TimeSwitch,
    TransferFunction,
    UniformNoise,
    ZeroOrderHold,
    param_index,
)

__all__ = ["EXAMPLES", "describe", "example_function", "markdown"]

_FN = param_index("fn", "k", "c")


def example_function(t, u, p, y):
    """The ``Function`` of the catalogue: ``y = (k u0 u1 + sin t, exp(-u0^2) - c)``."""
    y[0] = p[_FN.k] * u[0] * u[1] + math.sin(t)
    y[1] = math.exp(-u[0] * u[0]) - p[_FN.c]


_A = np.array([[0.0, 1.0], [-4.0, -0.5]])
_B = np.array([[1.0, 0.0], [0.5, 2.0]])
_C = np.array([[1.0, -1.0], [0.3, 0.0], [0.0, 2.0]])
_D = np.array([[0.0, 0.1], [0.2, 0.0], [0.0, 0.0]])

#: A small instance of every generic block class, with vector ports where the class has them.
EXAMPLES: dict[str, Callable[[], Block]] = {
    "Constant": lambda: Constant([1.5, -2.0]),
    "Step": lambda: Step(0.2, before=-1.0, after=2.0),
    "Pulse": lambda: Pulse(-1.0, 2.0, period=0.1, duty=0.3, delay=0.05),
    "Sine": lambda: Sine(1.3, 2.0, 0.4, 0.1),
    "Clock": lambda: Clock(),
    "Ramp": lambda: Ramp(2.0, start=0.05, initial=-1.0),
    "ProbingSignal": lambda: ProbingSignal(amplitude=1.0, eps=1 / 300, delay=0.01),
    "Gain": lambda: Gain(2.5, size=2),
    "Sum": lambda: Sum("+-+", size=2),
    "Product": lambda: Product(3),
    "Function": lambda: Function(
        example_function, inputs=2, outputs={"y": 2}, params={"k": 1.7, "c": 0.25}, param_index=_FN
    ),
    "ScheduledGain": lambda: ScheduledGain(20.0, 1.0, tau=0.5, size=2),
    "TimeSwitch": lambda: TimeSwitch(0.2, size=2),
    "Saturation": lambda: Saturation(-0.5, 0.25, size=3),
    "DeadZone": lambda: DeadZone(-0.5, 0.25, size=3),
    "Quantizer": lambda: Quantizer(0.3, offset=0.1, size=3),
    "Switch": lambda: Switch(0.1, criterion=">", size=2),
    "Relay": lambda: Relay(0.2, -0.2, y_on=2.0, y_off=-1.0, size=3),
    "RateLimiter": lambda: RateLimiter(3.0, 5.0, sample_period=0.1, y0=[0.2, -0.1, 0.0], size=3),
    "Lookup1D": lambda: Lookup1D([-0.5, 0.0, 0.5], [1.0, -1.0, 2.0], extrapolate=True, size=3),
    "Mux": lambda: Mux([1, 2]),
    "Demux": lambda: Demux([2, 1]),
    "Selector": lambda: Selector([2, 0, 2], size=3),
    "Integrator": lambda: Integrator([0.1, -0.2]),
    "LTI": lambda: LTI((_A, _B, _C, _D), x0=[0.3, -0.4]),
    "TransferFunction": lambda: TransferFunction([1.0, 0.5, 2.0], [1.0, 3.0, 2.0], x0=[0.1, -0.3]),
    "LowPass": lambda: LowPass(5.0, x0=0.2),
    "HighPass": lambda: HighPass(5.0, x0=0.2),
    "PID": lambda: PID(2.0, 1.5, 0.1, N=50.0, limits=(-0.5, 0.5), kb=2.0, integral0=0.2),
    "DiscreteLTI": lambda: DiscreteLTI((_A * 0.1, _B, _C, _D), 0.01, x0=[0.3, -0.4]),
    "DiscreteObserver": lambda: DiscreteObserver(
        (np.eye(2) + 0.01 * _A, 0.01 * _B, _C, _D), [[0.2, 0.0, 0.0], [0.1, 0.0, 0.05]], 0.01, form="current"
    ),
    "DiscreteTransferFunction": lambda: DiscreteTransferFunction([0.5, 0.2], [1.0, -0.9, 0.2], 0.01),
    "DiscretePID": lambda: DiscretePID(
        2.0, 1.5, 0.1, sample_period=0.01, method="tustin", N=50.0, limits=(-0.5, 0.5), kb=2.0
    ),
    "ZeroOrderHold": lambda: ZeroOrderHold(0.01, size=2),
    "Playback": lambda: Playback([0.0, 0.1, 0.2], [[0.0, 1.0], [0.5, -1.0], [1.0, 2.0]], hold=False),
    "Delay": lambda: Delay(0.01, initial=0.5, size=2),
    "WZOH": lambda: WZOH(0.02, size=2),
    "UniformNoise": lambda: UniformNoise(-1.0, 2.0, seed=12345, size=3),
    "GaussianNoise": lambda: GaussianNoise(0.5, seed=99, mean=1.0, size=3),
    "CurrentSensor": lambda: CurrentSensor(noise=0.003, seed=1, quantum=1e-3),
    "GradientEstimator": lambda: GradientEstimator(gamma=500.0, theta0=1.0, start=0.1),
}


def _ports(ports, units) -> str:
    return (
        ", ".join(f"`{p.name}`[{p.size}]" + (f" [{units[p.name]}]" if p.name in units else "") for p in ports) or "none"
    )


def _layout(blk: Block) -> str:
    return "; ".join(
        f"`{name}` p[{s.start}:{s.stop}]" if s.stop - s.start > 1 else f"`{name}` p[{s.start}]"
        for name, s in blk.param_slices.items()
    )


def _params(blk: Block) -> str:
    rows = []
    for name in blk.param_names:
        check, unit = blk.param_checks.get(name), blk.param_units.get(name)
        valid = getattr(check, "valid", "finite")
        rows.append(f"`{name}`" + (f" [{unit}]" if unit else "") + f": {valid}")
    return "; ".join(rows) or "none"


def _feedthrough(blk: Block) -> str:
    if not blk.feedthrough.size:
        return "none"
    if blk.feedthrough.all():
        return "every output from every input"
    if not blk.feedthrough.any():
        return "none"
    pairs = [
        f"{o.name} <- {i.name}"
        for r, o in enumerate(blk.outputs)
        for c, i in enumerate(blk.inputs)
        if blk.feedthrough[r, c]
    ]
    return ", ".join(pairs)


def _timing(blk: Block) -> str:
    if blk.state_kind != "discrete":
        return "continuous time"
    when = "every step" if blk.sample_period is None else f"every {blk.sample_period:g} s (in this example)"
    return f"discrete, updated {when}; output " + ("held between hits" if blk.hold_output else "at every stage")


def describe(blk: Block) -> dict[str, str]:
    """What ``blk`` declares, as the catalogue's table cells.

    Examples
    --------
    >>> row = describe(EXAMPLES["LowPass"]())
    >>> row["inputs"], row["parameters"], row["states"]
    ('`u`[1]', '`a` [1/s]: > 0', '`x` (continuous)')
    """
    states = ", ".join(f"`{s}`" for s in blk.state_names)
    return {
        "block": blk.kind,
        "summary": (type(blk).__doc__ or "").strip().splitlines()[0] if type(blk).__doc__ else "",
        "inputs": _ports(blk.inputs, blk.port_units),
        "outputs": _ports(blk.outputs, blk.port_units),
        "parameters": _params(blk),
        "layout of p": _layout(blk) or "empty",
        "states": f"{states} ({blk.state_kind})" if states else "none",
        "feedthrough": _feedthrough(blk),
        "timing": _timing(blk),
        "not smooth": blk.nonsmooth or "smooth",
    }


def markdown(examples: Mapping[str, Callable[[], Block]], title: str) -> str:
    """The catalogue of ``examples`` as a Markdown section: a heading and a definition list per block."""
    lines = [f"## {title}", ""]
    for name, make in examples.items():
        row = describe(make())
        lines += [f"### `{name}`", "", row.pop("summary"), ""]
        row.pop("block")
        lines += [f"- **{key}**: {value}" for key, value in row.items()]
        lines.append("")
    return "\n".join(lines)
