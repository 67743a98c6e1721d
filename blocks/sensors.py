"""Measurement of the coil current: additive uniform noise and quantization."""

from __future__ import annotations

import math

from .base import Block, Param, param_index
from .functions import Gain
from .rng import uniform01
from .validate import nonnegative
from .validate import seed as check_seed

__all__ = ["CurrentSensor"]

_SENSOR = param_index("CurrentSensor", "noise", "seed", "quantum")


class CurrentSensor(Block):
    """``i_meas = Q(i + n)``, ``n`` uniform in ``[-noise, noise]``, ``Q`` a rounding to ``quantum``.

    One noise sample is drawn per integration step, or per ``sample_period``
    when given, and held in between (Simulink's "Uniform Random Number" block
    with a sample time, as in Section VI-A); the current itself passes through
    at every stage. Samples are the counter-based stream ``seed`` of
    ``blocks.rng``, identical in every engine.

    Parameters
    ----------
    noise : float
        Half-width of the uniform noise [A], >= 0 (the paper: 0.003).
    seed : int
    quantum : float
        Quantization step [A], 0 for none.
    sample_period : float, optional
        Seconds between noise draws; every integration step when None.

    Notes
    -----
    The effect of white noise on the estimators depends on its sample period:
    held samples of period ``T`` have a spectral density ``noise^2 T / 3``.

    Examples
    --------
    >>> CurrentSensor(noise=0.003, seed=1).param("noise")
    0.003
    """

    param_index = _SENSOR

    def __init__(self, noise: float = 0.0, seed: int = 0, quantum: float = 0.0, sample_period=None) -> None:
        super().__init__(
            inputs={"i": 1},
            outputs={"i_meas": 1},
            params={
                "noise": Param(noise, nonnegative, unit="A"),
                "seed": Param(seed, check_seed),
                "quantum": Param(quantum, nonnegative, unit="A"),
            },
            state="discrete",
            x0=[0.0],
            sample_period=sample_period,
            feedthrough=True,
            state_names=["k"],
            hold_output=False,
        )

    @staticmethod
    def output(t, x, u, p, y):
        v = u[0] + p[_SENSOR.noise] * (2.0 * uniform01(p[_SENSOR.seed], x[0]) - 1.0)
        quantum = p[_SENSOR.quantum]
        if quantum > 0.0:
            v = quantum * math.floor(v / quantum + 0.5)
        y[0] = v

    def continuous_equivalent(self, p):
        """``i_meas = i``: the zero-mean noise and the quantization dropped."""
        gain = Gain(1.0)
        return gain, gain.p.copy()

    @staticmethod
    def update(t, x, u, p, xn):
        xn[0] = x[0] + 1.0
