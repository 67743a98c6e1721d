"""Seeded noise sources.

Each source draws sample ``k`` of its own stream from ``(seed, k)`` (see
``_rng``), so adding a block does not change another block's noise and every
engine, compiled or not, sees the same samples. A sample is drawn at each
sample hit and held; ``sample_period=None`` draws one per integration step.
"""

from __future__ import annotations

import operator

import numpy as np

from .base import Block, Param, Relation, param_index
from .rng import standard_normal, uniform01
from .sources import Constant
from .validate import finite, nonnegative, positive_int
from .validate import seed as check_seed

__all__ = ["UniformNoise", "GaussianNoise"]

_UNIFORM = param_index("UniformNoise", "low", "high", "seed")
_GAUSSIAN = param_index("GaussianNoise", "std", "mean", "seed")


class UniformNoise(Block):
    """Uniform samples in ``[low, high)``, held between sample hits."""

    param_index = _UNIFORM

    def __init__(
        self, low: float, high: float, sample_period: float | None = None, seed: int = 0, size: int = 1
    ) -> None:
        size = positive_int("UniformNoise", "size", size)
        super().__init__(
            outputs={"y": size},
            params={"low": Param(low, finite), "high": Param(high, finite), "seed": Param(seed, check_seed)},
            relations=[Relation(("low", "high"), operator.le, "low <= high")],
            state="discrete",
            x0=[0.0],
            sample_period=sample_period,
            feedthrough=False,
            state_names=["k"],
        )

    @staticmethod
    def output(t, x, u, p, y):
        n = y.size
        for j in range(n):
            low = p[_UNIFORM.low]
            y[j] = low + (p[_UNIFORM.high] - low) * uniform01(p[_UNIFORM.seed], x[0] * n + j)

    def continuous_equivalent(self, p):
        """Its mean ``(low + high) / 2``, a constant."""
        mean = np.full(self.output_width, 0.5 * (p[_UNIFORM.low] + p[_UNIFORM.high]))
        return Constant(mean), mean

    @staticmethod
    def update(t, x, u, p, xn):
        xn[0] = x[0] + 1.0


class GaussianNoise(Block):
    """Normal samples of standard deviation ``std`` about ``mean``, held between hits."""

    param_index = _GAUSSIAN

    def __init__(
        self, std: float, sample_period: float | None = None, seed: int = 0, mean: float = 0.0, size: int = 1
    ) -> None:
        size = positive_int("GaussianNoise", "size", size)
        super().__init__(
            outputs={"y": size},
            params={"std": Param(std, nonnegative), "mean": Param(mean, finite), "seed": Param(seed, check_seed)},
            state="discrete",
            x0=[0.0],
            sample_period=sample_period,
            feedthrough=False,
            state_names=["k"],
        )

    @staticmethod
    def output(t, x, u, p, y):
        n = y.size
        for j in range(n):
            y[j] = p[_GAUSSIAN.mean] + p[_GAUSSIAN.std] * standard_normal(p[_GAUSSIAN.seed], x[0] * n + j)

    def continuous_equivalent(self, p):
        """Its mean, a constant."""
        mean = np.full(self.output_width, p[_GAUSSIAN.mean])
        return Constant(mean), mean

    @staticmethod
    def update(t, x, u, p, xn):
        xn[0] = x[0] + 1.0
