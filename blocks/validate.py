"""Parameter validation shared by the block constructors and the parameter overrides.

A check is a :class:`Check`: called as ``check(who, name, value)`` it returns the
value normalized (a float, an int, an array) or raises an error that names the
block (``who``), the parameter, the value and what is valid; its ``valid``
attribute says what is valid in words (``"> 0"``), for error messages and for
documentation of the blocks. A block declares the check of each parameter once,
next to the parameter (``blocks.Param``), and the same check then runs at
construction and at every override (``simulate(params=...)``, batches,
``Block.with_params``).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable

import numpy as np


class Check:
    """One parameter's validation and the words for what it accepts.

    Parameters
    ----------
    valid : str
        What is valid, completing "must be ...": ``"> 0"``, ``"a positive integer"``.
    convert : callable ``convert(who, name, value)``
        The value as the kernel's type (float, int, array); raises ``TypeError``
        naming ``who`` and ``name`` for a value of the wrong type.
    accepts : callable ``accepts(converted) -> bool``, optional
        False for a value out of the valid range.

    Examples
    --------
    >>> positive("LowPass", "a", 2)
    2.0
    >>> positive.valid
    '> 0'
    >>> positive("LowPass", "a", -1)
    Traceback (most recent call last):
    ...
    ValueError: LowPass: parameter a must be > 0, got -1
    """

    def __init__(self, valid: str, convert: Callable, accepts: Callable | None = None) -> None:
        self.valid = valid
        self._convert = convert
        self._accepts = accepts

    def __call__(self, who: str, name: str, value):
        v = self._convert(who, name, value)
        if self._accepts is not None and not self._accepts(v):
            shown = value.tolist() if isinstance(value, np.ndarray) else value
            raise ValueError(f"{who}: parameter {name} must be {self.valid}, got {shown!r}")
        return v

    def __repr__(self) -> str:
        return f"Check({self.valid!r})"


def _real(who: str, name: str, value) -> float:
    try:
        if isinstance(value, (str, bytes)):  # float("2") would pass: a number is wanted, not its text
            raise TypeError
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{who}: parameter {name} must be a real number, got {value!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{who}: parameter {name} must be finite, got {value!r}")
    return v


def real_array(who: str, name: str, value) -> np.ndarray:
    """``value`` as a float array (a copy), else a ``TypeError`` naming ``who`` and ``name``; NaN passes."""
    try:
        if np.asarray(value).dtype.kind in "SU":  # numpy would parse text: a number is wanted, not its text
            raise TypeError
        return np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{who}: parameter {name} must be a real number or an array of them, got {value!r}") from None


def _real_array(who: str, name: str, value) -> np.ndarray:
    arr = real_array(who, name, value)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{who}: parameter {name} must be finite, got {value!r}")
    return arr


def integer(valid: str, accepts: Callable[[int], bool]) -> Check:
    """The check of an integer (an integral float passes, a bool does not) for which ``accepts`` holds.

    A non-number is a ``TypeError``, a bool, a fraction or a rejected integer a ``ValueError``.

    Examples
    --------
    >>> integer("an integer in [0, 10)", lambda v: 0 <= v < 10)("Block", "n", 3.0)
    3
    """

    def convert(who: str, name: str, value) -> int:
        if isinstance(value, np.ndarray) and value.shape == ():
            value = value.item()
        if not isinstance(value, numbers.Real):
            raise TypeError(f"{who}: parameter {name} must be {valid}, got {value!r}")
        whole = isinstance(value, numbers.Integral) or (math.isfinite(value) and int(value) == value)
        if isinstance(value, bool) or not whole:
            raise ValueError(f"{who}: parameter {name} must be {valid}, got {value!r}")
        return int(value)

    return Check(valid, convert, accepts)


#: Any finite real number.
finite = Check("finite", _real)
#: A scalar or an array, every entry finite; returns the array.
finite_array = Check("finite", _real_array)
positive = Check("> 0", _real, lambda v: v > 0)
nonnegative = Check(">= 0", _real, lambda v: v >= 0)
negative = Check("< 0", _real, lambda v: v < 0)
positive_int = integer("a positive integer", lambda v: v >= 1)
#: A noise stream's seed: a whole number the kernels hold exactly as a float.
seed = integer("an integer in [0, 2**53)", lambda v: 0 <= v < 2**53)


def in_range(low: float, high: float) -> Check:
    """The check of a real number in ``[low, high]``.

    Examples
    --------
    >>> in_range(0.0, 1.0).valid
    'in [0.0, 1.0]'
    """
    return Check(f"in [{low}, {high}]", _real, lambda v: low <= v <= high)


def each_of(values: tuple[float, ...], valid: str) -> Check:
    """The check of an array whose every entry is one of ``values`` (``valid`` says so in words)."""
    allowed = np.asarray(values, dtype=float)
    return Check(valid, _real_array, lambda arr: bool(np.all(np.isin(arr, allowed))))


def instance(who: str, name: str, value, cls: type, example: str):
    """``value`` if it is a ``cls``, else a ``TypeError`` naming ``who``, ``name`` and a valid ``example``."""
    if isinstance(value, cls):
        return value
    article = "an" if cls.__name__[0] in "AEIOU" else "a"
    raise TypeError(f"{who}: {name} must be {article} {cls.__name__} (e.g. {example}), got {type(value).__name__}")
