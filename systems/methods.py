"""Explicit Runge-Kutta methods (Butcher tableaux) and step-count checks."""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from .errors import DiagramError


@dataclass(frozen=True)
class Method:
    """An explicit Runge-Kutta method: its Butcher tableau ``a``, weights ``b``, nodes ``c`` and order."""

    name: str
    a: np.ndarray  # (s, s) strictly lower triangular
    b: np.ndarray  # (s,)
    c: np.ndarray  # (s,)
    order: int

    @property
    def stages(self) -> int:
        """The number of derivative evaluations per step."""
        return self.b.size


METHODS = {
    "euler": Method("euler", np.zeros((1, 1)), np.array([1.0]), np.array([0.0]), 1),
    "heun": Method("heun", np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([0.5, 0.5]), np.array([0.0, 1.0]), 2),
    "rk4": Method(
        "rk4",
        np.array([[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1.0, 0]], dtype=float),
        np.array([1, 2, 2, 1], dtype=float) / 6.0,
        np.array([0, 0.5, 0.5, 1.0]),
        4,
    ),
}


def method(name: str) -> Method:
    """The Butcher tableau named ``name``.

    Examples
    --------
    >>> method("heun").stages
    2
    """
    if not isinstance(name, str) or name not in METHODS:
        raise ValueError(f"unknown method {name!r}; valid methods: {', '.join(METHODS)}")
    return METHODS[name]


#: ``|t_final / dt - n|`` allowed, relative: rounding only, never a part of a step
_TOL = 1e-9


def seconds(name: str, value) -> float:
    """``value`` as a float, if it is a real number (not a bool, a string or an array); else a TypeError naming ``name``.

    Examples
    --------
    >>> seconds("dt", 1)
    1.0
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(
            f"{name} must be a number of seconds (an int or a float), got {value!r} ({type(value).__name__})"
        )
    return float(value)


def step_size(dt) -> float:
    """``dt`` as a float, if it is a finite number > 0; else an error naming ``dt``.

    Examples
    --------
    >>> step_size(1e-3)
    0.001
    """
    dt = seconds("dt", dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0 (the step, in seconds), got {dt!r}")
    return dt


def common_step(values, dt: float) -> float | None:
    """The largest step at most ``dt`` into which every one of ``values`` divides a whole number of times.

    None when the values share no step within a thousandth of ``dt`` (they are
    not commensurate at that scale).

    Examples
    --------
    >>> round(common_step([0.0075, 0.01], 1e-3), 12)  # 0.0075 / 9 = 0.01 / 12
    0.000833333333
    """
    fracs = [Fraction(v).limit_denominator(10**12) for v in values]
    den = math.lcm(*(f.denominator for f in fracs))
    g = Fraction(math.gcd(*(f.numerator * (den // f.denominator) for f in fracs)), den)
    if g == 0:
        return None
    step = float(g / max(1, math.ceil(g / Fraction(dt) - Fraction(1, 10**9))))
    whole = all(abs(v / step - round(v / step)) <= _TOL * max(1.0, v / step) for v in values)
    return step if whole and step >= 1e-3 * dt else None


def whole_steps(value: float, dt: float, what: str, others=(), tol: float = 1e-6) -> int:
    """``value / dt`` as an integer, or an error naming the nearest valid values.

    The error suggests the multiples of ``dt`` around ``value`` and a step
    that divides ``value`` and every one of ``others`` (the run's other
    periods, delays and final time), so that it is valid for all of them.

    Examples
    --------
    >>> whole_steps(0.02, 1e-3, "period")
    20
    """
    ratio = value / dt
    n = round(ratio)
    if n >= 1 and abs(ratio - n) <= tol * max(1.0, ratio):
        return int(n)
    lo, hi = max(1, math.floor(ratio)), max(1, math.ceil(ratio))
    near = sorted({lo * dt, hi * dt})
    others = [v for v in others if v != value]
    step = common_step([value, *others], dt) if others else None
    if step is None:
        fix = f"dt = {value / hi:.10g} s (which divides it)"
    else:
        fix = f"dt = {step:.10g} s (which divides it and every other sample period, delay and t_final of the run)"
    raise DiagramError(
        f"{what} = {value:g} s is {ratio:.6g} steps of dt = {dt:g} s; it must be a whole number of steps: "
        f"use {' or '.join(f'{v:.10g}' for v in near)} s, or {fix}"
    )


def step_count(t_final: float, dt: float, others=()) -> int:
    """The steps of a run: ``t_final / dt``, which must be whole up to rounding.

    ``others`` are the run's sample periods and delays, for the step the error
    suggests (see ``whole_steps``).

    Examples
    --------
    >>> step_count(0.3, 0.1)
    3
    >>> step_count(1.0, 0.35)
    Traceback (most recent call last):
    ...
    ValueError: t_final = 1 s is 2.85714 steps of dt = 0.35 s; it must be a whole number of steps: use 0.7 or 1.05 s, ...
    """
    dt, t_final = step_size(dt), seconds("t_final", t_final)
    if not (math.isfinite(t_final) and t_final >= dt):
        raise ValueError(f"t_final must be finite and >= dt = {dt:g}, got {t_final!r}")
    try:
        return whole_steps(t_final, dt, "t_final", others, tol=_TOL)
    except DiagramError as err:  # an argument of the run, not of the diagram
        raise ValueError(str(err)) from None
