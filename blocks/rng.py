"""Counter-based random numbers for noise blocks.

Noise kernels must give the same samples in the interpreted engine, in
numba-compiled loops and in parallel batch runs, without a generator object
shared between them. numpy's ``Generator`` cannot be called per sample from
numba kernels and a pregenerated table would grow with the run length, so the
k-th sample of a stream is computed directly from ``(seed, k)`` with the
SplitMix64 finalizer (Steele, Lea & Flood, OOPSLA 2014), which passes BigCrush.
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import overload

_GOLDEN_INT, _M1_INT, _M2_INT = 0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB
_GOLDEN, _M1, _M2 = np.uint64(_GOLDEN_INT), np.uint64(_M1_INT), np.uint64(_M2_INT)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TWO53 = 1.0 / 9007199254740992.0


_MASK = (1 << 64) - 1


def _mix(z: int) -> int:
    z = ((z ^ (z >> 30)) * _M1_INT) & _MASK
    z = ((z ^ (z >> 27)) * _M2_INT) & _MASK
    return z ^ (z >> 31)


def sample_bits(seed: int, k: int) -> int:
    """The 53 random bits of sample ``k`` of stream ``seed``: ``mix(mix(seed) + (k + 1) golden) >> 11``.

    ``uniform01`` is these bits times ``2**-53``; batch runs derive their
    noise blocks' seeds with it too (``systems.run_seed``).

    Examples
    --------
    >>> sample_bits(7, 3) * 2.0**-53 == uniform01(7.0, 3.0)
    True
    """
    return _mix((_mix(seed & _MASK) + (k + 1) * _GOLDEN_INT) & _MASK) >> 11


def uniform01(seed: float, k: float) -> float:
    """The ``k``-th sample in [0, 1) of stream ``seed`` (both whole numbers as floats).

    In Python the uint64 arithmetic is done on Python ints masked to 64 bits:
    the same values as numpy's wrapping ``uint64`` (and as the numba overload
    below), at a quarter of the cost of numpy scalars under ``np.errstate``,
    which the interpreted engine pays once per noise sample and stage.

    Examples
    --------
    >>> u = uniform01(7.0, 3.0)
    >>> 0.0 <= u < 1.0, u == uniform01(7.0, 3.0), u != uniform01(7.0, 4.0)
    (True, True, True)
    """
    return sample_bits(int(seed), int(k)) * _TWO53


@overload(uniform01, jit_options={"inline": "always"})
def _uniform01_jit(seed, k):
    def impl(seed, k):
        z = np.uint64(seed)
        z = (z ^ (z >> _S30)) * _M1
        z = (z ^ (z >> _S27)) * _M2
        z = z ^ (z >> _S31)
        z = z + np.uint64(k + 1.0) * _GOLDEN
        z = (z ^ (z >> _S30)) * _M1
        z = (z ^ (z >> _S27)) * _M2
        z = z ^ (z >> _S31)
        return float(z >> _S11) * _TWO53

    return impl


def standard_normal(seed: float, k: float) -> float:
    """The ``k``-th standard normal sample of stream ``seed`` (Box-Muller)."""
    u1 = 1.0 - uniform01(seed, 2.0 * k)
    u2 = uniform01(seed, 2.0 * k + 1.0)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@overload(standard_normal, jit_options={"inline": "always"})
def _standard_normal_jit(seed, k):
    def impl(seed, k):
        u1 = 1.0 - uniform01(seed, 2.0 * k)
        u2 = uniform01(seed, 2.0 * k + 1.0)
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)

    return impl
