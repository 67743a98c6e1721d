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


class Within:
    """``low <= v <= high`` (``high_open``: ``v < high``), a predicate that pickles, unlike a lambda.

    A diagram sent to another process (a sweep's worker) carries its blocks' checks, so that an
    override there is checked as it is here.

    Examples
    --------
    >>> Within(0, 10, high_open=True)(10)
    False
    """

    def __init__(self, low: float = -math.inf, high: float = math.inf, *, high_open: bool = False) -> None:
        self.low, self.high, self.high_open = low, high, high_open

    def __call__(self, v) -> bool:
        return self.low <= v and (v < self.high if self.high_open else v <= self.high)

    def __repr__(self) -> str:
        return f"Within({self.low!r}, {self.high!r}, high_open={self.high_open!r})"


class Above:
    """``v > low``: the strict lower bound :class:`Within` does not state.

    Examples
    --------
    >>> Above(0.0)(0.0)
    False
    """

    def __init__(self, low: float) -> None:
        self.low = low

    def __call__(self, v) -> bool:
        return v > self.low


class Below:
    """``v < high``.

    Examples
    --------
    >>> Below(0.0)(-1.0)
    True
    """

    def __init__(self, high: float) -> None:
        self.high = high

    def __call__(self, v) -> bool:
        return v < self.high


class OneOf:
    """Every entry of an array is one of ``values``.

    Examples
    --------
    >>> OneOf((0.0, 1.0))(np.array([1.0, 0.0]))
    True
    """

    def __init__(self, values: tuple[float, ...]) -> None:
        self.values = np.asarray(values, dtype=float)

    def __call__(self, arr) -> bool:
        return bool(np.all(np.isin(arr, self.values)))


class WholeNumber:
    """The conversion of :func:`integer`: an ``int`` from an integral number (not a bool), else an error."""

    def __init__(self, valid: str) -> None:
        self.valid = valid

    def __call__(self, who: str, name: str, value) -> int:
        if isinstance(value, np.ndarray) and value.shape == ():
            value = value.item()
        if not isinstance(value, numbers.Real):
            raise TypeError(f"{who}: parameter {name} must be {self.valid}, got {value!r}")
        whole = isinstance(value, numbers.Integral) or (math.isfinite(value) and int(value) == value)
        if isinstance(value, bool) or not whole:
            raise ValueError(f"{who}: parameter {name} must be {self.valid}, got {value!r}")
        return int(value)


def integer(valid: str, accepts: Callable[[int], bool]) -> Check:
    """The check of an integer (an integral float passes, a bool does not) for which ``accepts`` holds.

    A non-number is a ``TypeError``, a bool, a fraction or a rejected integer a ``ValueError``.
    ``accepts`` should pickle (a :class:`Within`, not a lambda) for a block sent to another process.

    Examples
    --------
    >>> integer("an integer in [0, 10)", Within(0, 10, high_open=True))("Block", "n", 3.0)
    3
    """
    return Check(valid, WholeNumber(valid), accepts)


#: Any finite real number.
finite = Check("finite", _real)
#: A scalar or an array, every entry finite; returns the array.
finite_array = Check("finite", _real_array)
positive = Check("> 0", _real, Above(0.0))
nonnegative = Check(">= 0", _real, Within(0.0))
negative = Check("< 0", _real, Below(0.0))
positive_int = integer("a positive integer", Within(1))
#: A noise stream's seed: a whole number the kernels hold exactly as a float.
seed = integer("an integer in [0, 2**53)", Within(0, 2**53, high_open=True))


def in_range(low: float, high: float) -> Check:
    """The check of a real number in ``[low, high]``.

    Examples
    --------
    >>> in_range(0.0, 1.0).valid
    'in [0.0, 1.0]'
    """
    return Check(f"in [{low}, {high}]", _real, Within(low, high))


def each_of(values: tuple[float, ...], valid: str) -> Check:
    """The check of an array whose every entry is one of ``values`` (``valid`` says so in words)."""
    return Check(valid, _real_array, OneOf(values))


def instance(who: str, name: str, value, cls: type, example: str):
    """``value`` if it is a ``cls``, else a ``TypeError`` naming ``who``, ``name`` and a valid ``example``."""
    if isinstance(value, cls):
        return value
    article = "an" if cls.__name__[0] in "AEIOU" else "a"
    raise TypeError(f"{who}: {name} must be {article} {cls.__name__} (e.g. {example}), got {type(value).__name__}")
