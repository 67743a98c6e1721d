"""The counter-based generator gives the same bits in Python, under numba, and as SplitMix64 in uint64."""

from __future__ import annotations

import numpy as np
from numba import njit

from blocks.rng import standard_normal, uniform01

GOLDEN, M1, M2 = (np.uint64(v) for v in (0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB))


def _splitmix_uint64(seed: float, k: float) -> float:
    """The reference: the SplitMix64 finalizer in numpy's wrapping uint64 (the Python path until issue 7)."""

    def mix(z):
        z = (z ^ (z >> np.uint64(30))) * M1
        z = (z ^ (z >> np.uint64(27))) * M2
        return z ^ (z >> np.uint64(31))

    with np.errstate(over="ignore"):
        z = mix(np.uint64(seed)) + np.uint64(k + 1.0) * GOLDEN
        return float(mix(z) >> np.uint64(11)) / 2.0**53


@njit
def _jit_samples(seeds, ks, out_u, out_n):
    for i in range(seeds.size):
        out_u[i] = uniform01(seeds[i], ks[i])
        out_n[i] = standard_normal(seeds[i], ks[i])


def test_python_numba_and_uint64_reference_agree_bit_for_bit():
    rng = np.random.default_rng(17)
    # seeds over the whole valid range [0, 2**53), counters up to runs of 10**12 samples, edges included
    seeds = np.concatenate([[0.0, 1.0, 2.0**53 - 1], np.floor(rng.uniform(0, 2.0**53, 300))])
    ks = np.concatenate([[0.0, 1.0, 1e12], np.floor(rng.uniform(0, 1e12, 300))])
    out_u, out_n = np.zeros(seeds.size), np.zeros(seeds.size)
    _jit_samples(seeds, ks, out_u, out_n)
    py_u = np.array([uniform01(s, k) for s, k in zip(seeds, ks)])
    ref = np.array([_splitmix_uint64(s, k) for s, k in zip(seeds, ks)])
    assert np.array_equal(py_u, ref)
    assert np.array_equal(py_u, out_u)
    assert np.array_equal(np.array([standard_normal(s, k) for s, k in zip(seeds, ks)]), out_n)
    assert np.all((py_u >= 0.0) & (py_u < 1.0))


def test_uniform_stream_moments():
    # 2e5 samples: mean 1/2 and variance 1/12 within 5 standard errors
    n = 200_000
    u = np.array([uniform01(3.0, float(k)) for k in range(n)])
    assert abs(u.mean() - 0.5) < 5 * np.sqrt(1 / 12 / n)
    assert abs(u.var() - 1 / 12) < 5 * np.sqrt(1 / 180 / n)
