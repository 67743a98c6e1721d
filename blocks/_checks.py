"""Parameter validation shared by the block constructors.

Each check names the block and the parameter at fault and says what is valid.
"""

from __future__ import annotations

import numpy as np


def finite_array(block: str, name: str, value) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{block}: parameter {name} must be finite, got {value!r}")
    return arr


def finite(block: str, name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{block}: parameter {name} must be a real number, got {value!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{block}: parameter {name} must be finite, got {value!r}")
    return v


def positive(block: str, name: str, value) -> float:
    v = finite(block, name, value)
    if v <= 0:
        raise ValueError(f"{block}: parameter {name} must be > 0, got {value!r}")
    return v


def nonnegative(block: str, name: str, value) -> float:
    v = finite(block, name, value)
    if v < 0:
        raise ValueError(f"{block}: parameter {name} must be >= 0, got {value!r}")
    return v


def negative(block: str, name: str, value) -> float:
    v = finite(block, name, value)
    if v >= 0:
        raise ValueError(f"{block}: parameter {name} must be < 0, got {value!r}")
    return v


def in_range(block: str, name: str, value, low: float, high: float) -> float:
    v = finite(block, name, value)
    if not low <= v <= high:
        raise ValueError(f"{block}: parameter {name} must be in [{low}, {high}], got {value!r}")
    return v


def positive_int(block: str, name: str, value) -> int:
    if isinstance(value, bool) or int(np.floor(value)) != value or value < 1:
        raise ValueError(f"{block}: parameter {name} must be a positive integer, got {value!r}")
    return int(value)


def seed(block: str, value) -> int:
    if isinstance(value, bool) or int(value) != value or not 0 <= value < 2**53:
        raise ValueError(f"{block}: seed must be an integer in [0, 2**53), got {value!r}")
    return int(value)


def check_fields(obj, who: str, rules: dict, optional: dict | None = None) -> None:
    """Check and normalize the fields of a frozen dataclass in place.

    ``rules`` maps a checker ``check(who, name, value)`` (``positive``,
    ``finite``, ...) to the field names it applies to; in ``optional`` a field
    that is None stays None.
    """
    for may_be_none, table in ((False, rules), (True, optional or {})):
        for check, names in table.items():
            for name in names:
                value = getattr(obj, name)
                if not (may_be_none and value is None):
                    object.__setattr__(obj, name, check(who, name, value))


def instance(who: str, name: str, value, cls: type, example: str):
    """``value`` if it is a ``cls``, else a ``TypeError`` naming ``who``, ``name`` and a valid ``example``."""
    if isinstance(value, cls):
        return value
    article = "an" if cls.__name__[0] in "AEIOU" else "a"
    raise TypeError(f"{who}: {name} must be {article} {cls.__name__} (e.g. {example}), got {type(value).__name__}")
