"""Signal routing: join scalar or vector ports into one (Mux), split one (Demux), pick entries (Selector).

All three are linear with direct feedthrough. A kernel's ``u`` is already the
concatenation of the input ports and ``y`` that of the output ports, so Mux and
Demux copy ``u`` to ``y``; they differ in the ports they declare.
"""

from __future__ import annotations

import functools

import numpy as np

from .base import Block, Param, param_index
from .linalg import copy_into
from .validate import Check, positive_int, real_array

__all__ = ["Mux", "Demux", "Selector"]


def _sizes(who: str, sizes) -> list[int]:
    """``sizes`` as a list of port sizes: an int ``n`` is ``n`` scalar ports."""
    if isinstance(sizes, (int, np.integer)) and not isinstance(sizes, bool):
        return [1] * positive_int(who, "sizes", sizes)
    try:
        out = [positive_int(who, f"sizes[{j}]", s) for j, s in enumerate(sizes)]
    except TypeError:
        raise TypeError(
            f"{who}: sizes must be a number of scalar ports or a sequence of sizes, got {sizes!r}"
        ) from None
    if not out:
        raise ValueError(f"{who}: sizes must name at least one port, got {sizes!r}")
    return out


class Mux(Block):
    """``y = (u1, u2, ..., un)``: ports of the given sizes joined into one vector.

    Parameters
    ----------
    sizes : int or sequence of int
        ``n`` scalar inputs ``u1 .. un``, or the size of each.

    Examples
    --------
    >>> mux = Mux([1, 2])
    >>> [(p.name, p.size) for p in mux.inputs], mux.output_width
    ([('u1', 1), ('u2', 2)], 3)
    """

    linear = True

    def __init__(self, sizes=2) -> None:
        n = _sizes("Mux", sizes)
        super().__init__(inputs={f"u{j + 1}": s for j, s in enumerate(n)}, outputs={"y": sum(n)}, feedthrough=True)

    @staticmethod
    def output(t, x, u, p, y):
        copy_into(y, u)


class Demux(Block):
    """``(y1, y2, ..., yn) = u``: one vector split into ports of the given sizes.

    Parameters
    ----------
    sizes : int or sequence of int
        ``n`` scalar outputs ``y1 .. yn``, or the size of each.

    Examples
    --------
    >>> y, _ = Demux([2, 1]).evaluate(0.0, u=[1.0, 2.0, 3.0])  # y1 = (1, 2), y2 = 3
    >>> y.tolist()
    [1.0, 2.0, 3.0]
    """

    linear = True

    def __init__(self, sizes=2) -> None:
        n = _sizes("Demux", sizes)
        super().__init__(inputs={"u": sum(n)}, outputs={f"y{j + 1}": s for j, s in enumerate(n)}, feedthrough=True)

    @staticmethod
    def output(t, x, u, p, y):
        copy_into(y, u)


_SELECTOR = param_index("Selector", ("indices", None))


def _indices(who: str, name: str, value) -> np.ndarray:
    arr = np.atleast_1d(real_array(who, name, value))
    if arr.ndim != 1 or arr.size < 1:
        raise ValueError(f"{who}: {name} must be a 1-D sequence of at least one index, got shape {arr.shape}")
    return arr


def _indices_below(size: int, arr: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(arr) & (arr == np.round(arr)) & (arr >= 0) & (arr < size)))


def _index_check(size: int) -> Check:
    """The check of entry indices of a port of ``size`` entries: whole numbers in ``[0, size)``."""
    # partial, not a closure: a block's checks pickle with it (a sweep sends diagrams to workers)
    return Check(f"whole numbers in [0, {size})", _indices, functools.partial(_indices_below, size))


class Selector(Block):
    """``y[j] = u[indices[j]]``: entries of a vector port, in any order, repeats allowed.

    Parameters
    ----------
    indices : int or sequence of int
        Entries of ``u`` (from 0).
    size : int
        Width of ``u``.

    Examples
    --------
    >>> y, _ = Selector([2, 0], size=3).evaluate(0.0, u=[10.0, 20.0, 30.0])
    >>> y.tolist()
    [30.0, 10.0]
    """

    linear = True
    param_index = _SELECTOR

    def __init__(self, indices, size: int) -> None:
        n = positive_int("Selector", "size", size)
        check = _index_check(n)
        picked = check("Selector", "indices", indices)
        super().__init__(
            inputs={"u": n}, outputs={"y": picked.size}, params={"indices": Param(picked, check)}, feedthrough=True
        )

    @staticmethod
    def output(t, x, u, p, y):
        for j in range(y.size):
            y[j] = u[int(p[_SELECTOR.indices + j])]
