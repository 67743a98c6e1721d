"""Lookup tables: a function of one variable given by breakpoints and values, linearly interpolated."""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

from .base import Block, Param, param_index
from .validate import Check, each_of, positive_int, real_array

__all__ = ["Lookup1D", "interpolate", "unpack_lookup"]

#: ``p = (extrapolate, breakpoints, values)``: the values follow the ``n`` breakpoints (:func:`unpack_lookup`).
_LOOKUP = param_index("Lookup1D", "extrapolate", ("breakpoints", None))


@register_jitable
def unpack_lookup(p):
    """The breakpoints and the values of a Lookup1D's ``p`` (views)."""
    n = (p.size - _LOOKUP.breakpoints) // 2
    return p[_LOOKUP.breakpoints : _LOOKUP.breakpoints + n], p[_LOOKUP.breakpoints + n :]


@register_jitable
def interpolate(v: float, xs, ys, extrapolate: bool) -> float:
    """The piecewise-linear ``y(v)`` through ``(xs[j], ys[j])``; beyond the ends the end values, or the end segments' lines.

    Examples
    --------
    >>> xs, ys = np.array([0.0, 1.0, 3.0]), np.array([0.0, 2.0, 3.0])
    >>> [float(interpolate(v, xs, ys, e)) for v, e in ((2.0, False), (4.0, False), (4.0, True))]
    [2.5, 3.0, 3.5]
    """
    n = xs.size
    if not extrapolate:
        if v <= xs[0]:
            return ys[0]
        if v >= xs[n - 1]:
            return ys[n - 1]
    lo, hi = 0, n - 2  # the segment [xs[lo], xs[lo + 1]] that holds v, the end ones beyond the table
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if xs[mid] <= v:
            lo = mid
        else:
            hi = mid - 1
    s = (v - xs[lo]) / (xs[lo + 1] - xs[lo])
    return ys[lo] + s * (ys[lo + 1] - ys[lo])


def _breakpoints(who: str, name: str, value) -> np.ndarray:
    xs = real_array(who, name, value)
    if xs.ndim != 1 or xs.size < 2:
        raise ValueError(f"{who}: {name} must be a 1-D array of at least 2 breakpoints, got shape {xs.shape}")
    if not np.all(np.isfinite(xs)):
        raise ValueError(f"{who}: {name} must be finite, got {xs.tolist()}")
    if not np.all(np.diff(xs) > 0.0):
        j = int(np.flatnonzero(np.diff(xs) <= 0.0)[0])
        raise ValueError(
            f"{who}: {name} must be strictly increasing; {name}[{j}] = {xs[j]!r} >= {name}[{j + 1}] = {xs[j + 1]!r}"
        )
    return xs


_BREAKPOINTS = Check("finite, strictly increasing, at least 2", _breakpoints)
_EXTRAPOLATE = each_of((0.0, 1.0), "0 (hold the end values) or 1 (extend the end segments)")


class Lookup1D(Block):
    """``y = f(u)`` entry by entry, ``f`` through the points ``(breakpoints[j], values[j])``, linearly interpolated.

    Beyond the table ``f`` holds the end values (``extrapolate=False``) or
    extends the end segments. Direct feedthrough. The table is the parameter
    vector ``p = (extrapolate, breakpoints, values)`` (:func:`unpack_lookup`),
    so a run can override it with a table of the same length.

    Parameters
    ----------
    breakpoints : array_like, shape (n,)
        Strictly increasing, ``n >= 2``.
    values : array_like, shape (n,)
    extrapolate : bool
    size : int
        Width of ``u`` and ``y``.

    Examples
    --------
    >>> table = Lookup1D([0.0, 1.0, 2.0], [0.0, 10.0, 0.0])
    >>> table.evaluate(0.0, u=[0.25])[0].tolist(), table.evaluate(0.0, u=[5.0])[0].tolist()
    ([2.5], [0.0])
    """

    param_index = _LOOKUP
    nonsmooth = "has kinks at its breakpoints (linear interpolation between them)"

    def __init__(self, breakpoints, values, extrapolate: bool = False, size: int = 1) -> None:
        n = positive_int("Lookup1D", "size", size)
        xs = _BREAKPOINTS("Lookup1D", "breakpoints", breakpoints)
        ys = real_array("Lookup1D", "values", values)
        if ys.shape != xs.shape:
            raise ValueError(f"Lookup1D: values must have the shape of breakpoints {xs.shape}, got {ys.shape}")
        super().__init__(
            inputs={"u": n},
            outputs={"y": n},
            params={
                "extrapolate": Param(float(bool(extrapolate)), _EXTRAPOLATE),
                "breakpoints": Param(xs, _BREAKPOINTS),
                "values": ys,
            },
            feedthrough=True,
        )

    @staticmethod
    def output(t, x, u, p, y):
        xs, ys = unpack_lookup(p)
        extrapolate = p[_LOOKUP.extrapolate] != 0.0
        for i in range(y.size):
            y[i] = interpolate(u[i], xs, ys, extrapolate)
