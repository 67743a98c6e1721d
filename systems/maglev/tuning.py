"""What the three probing-based tunings share (adaptive, sensorless, sliding-window observer).

Each tuning is a frozen dataclass on :class:`ProbingTuning`: the probing ``A0``,
``eps``, the delay or window ``d = n eps``, when the adaptation starts, the
projection bound ``l`` and the initial guesses. The base declares once, per
field, the check of its valid values and its unit (:attr:`ProbingTuning.FIELDS`):
a tuning is validated by them, and the blocks built from it declare their
parameters with them (:meth:`ProbingTuning.declared`), so that a per-run
override is held to the checks of the tuning. :func:`check_tuning` is the one
type check of a tuning argument.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar, TypeVar

from blocks import Param
from blocks.maglev import BallParams, project_below
from blocks.validate import Check, finite, instance, negative, nonnegative, positive, positive_int

__all__ = ["MIN_STEPS_PER_PERIOD", "ProbingTuning", "check_tuning", "probing_mean_square"]

#: Fewest integration steps per probing period the observers accept.
MIN_STEPS_PER_PERIOD = 20
_TOL = 1e-6

TuningT = TypeVar("TuningT", bound="ProbingTuning")


def probing_mean_square(A0: float) -> float:
    """``<S^2> = A0^2 / (8 pi^2)``: the mean square of ``S = -(A0 / 2 pi) cos(2 pi t / eps)``, ``(eps S)' = A0 sin(2 pi t / eps)``.

    Examples
    --------
    >>> round(probing_mean_square(1.0), 6)
    0.012665
    """
    return A0**2 / (8.0 * math.pi**2)


class ProbingTuning:
    """The fields every probing-based tuning has and what follows from them.

    A subclass is a frozen dataclass with at least the fields ``A0``, ``eps``,
    ``n``, ``l``, ``q0``, ``lam0``, ``p0`` and ``start``, and extends
    :attr:`FIELDS` with its own. A field whose default is None may stay None
    (a default resolved later, such as ``lam0``); any other value passes the
    field's check.
    """

    #: Per numeric field: its check and unit. ``dataclasses.replace`` and construction apply them.
    FIELDS: ClassVar[dict[str, tuple[Check, str | None]]] = {
        "A0": (positive, "V"),
        "eps": (positive, "s"),
        "n": (positive_int, None),
        "l": (negative, "m"),
        "q0": (finite, "m"),
        "lam0": (finite, "Wb"),
        "p0": (finite, "kg m/s"),
        "start": (nonnegative, "s"),
    }
    #: The name of a valid instance, for error messages (``"SIMULATION_TUNING"``).
    example: ClassVar[str] = ""

    def __post_init__(self) -> None:
        who = type(self).__name__
        optional = {f.name for f in dataclasses.fields(self) if f.default is None}
        for name, (check, _) in self.FIELDS.items():
            value = getattr(self, name)
            if not (value is None and name in optional):
                object.__setattr__(self, name, check(who, name, value))

    def declared(self, *names: str) -> dict[str, Param]:
        """Block parameters of the fields ``names``, each with its check and unit (:attr:`FIELDS`).

        Examples
        --------
        >>> from systems.maglev.observer import SIMULATION_TUNING
        >>> SIMULATION_TUNING.declared("l")["l"].unit
        'm'
        """
        return {n: Param(getattr(self, n), self.FIELDS[n][0], unit=self.FIELDS[n][1]) for n in names}

    @property
    def d(self) -> float:
        """The delay ``d = n eps`` [s]."""
        return self.n * self.eps

    @property
    def t_start(self) -> float:
        """When the adaptation starts [s]: ``start``, or ``2d``."""
        return 2.0 * self.d if self.start is None else self.start

    @property
    def mean_S2(self) -> float:
        """``<S^2> = A0^2 / (8 pi^2)``, the mean of the squared regressor over a period."""
        return probing_mean_square(self.A0)

    def initial_position(self, params: BallParams) -> float:
        """The initial virtual output ``min(q0 - c, l)`` [m]: ``q0``, projected."""
        return project_below(self.q0 - params.c, self.l)

    def initial_flux(self, params: BallParams) -> float:
        """The initial flux estimate [Wb]: ``lam0``, or the levitation flux ``sqrt(2 k m g)``."""
        return params.flux_eq if self.lam0 is None else self.lam0

    def with_(self: TuningT, **changes) -> TuningT:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def suggest_dt(self, dt: float) -> float:
        """The largest ``eps / N``, ``N >= 20`` a whole number, not above ``dt``."""
        N = max(MIN_STEPS_PER_PERIOD, math.ceil(self.eps / dt - _TOL))
        return self.eps / N

    def _dt_hint(self, dt: float) -> str:
        good = self.suggest_dt(dt)
        return f"; use dt = {good:.10g} s (eps / {round(self.eps / good)})"

    def check_probing(self, dt: float, who: str | None = None, what: str = "the observer") -> None:
        """Raise ``ValueError`` unless ``dt`` gives at least 20 steps per probing period ``eps``."""
        who = type(self).__name__ if who is None else who
        per = self.eps / dt
        if per < MIN_STEPS_PER_PERIOD - _TOL:
            raise ValueError(
                f"{who}: dt = {dt:g} s gives {per:.4g} steps per probing period eps = {self.eps:g} s; "
                f"{what} needs at least {MIN_STEPS_PER_PERIOD}{self._dt_hint(dt)}"
            )

    def check_dt(self, dt: float) -> None:
        """Raise ``ValueError`` unless ``dt`` resolves the probing and the delays.

        Requires at least 20 steps per probing period ``eps`` and ``d``, ``2d``
        whole numbers of steps; the message suggests a valid ``dt`` (a whole
        fraction of ``eps``).
        """
        who = type(self).__name__
        dt = positive(f"{who}.check_dt", "dt", dt)
        self.check_probing(dt)
        hint = self._dt_hint(dt)
        for name, value in (("d", self.d), ("2d", 2.0 * self.d)):
            r = value / dt
            if abs(r - round(r)) > _TOL * max(1.0, r):
                raise ValueError(
                    f"{who}: {name} = {value:g} s is {r:.6g} steps of dt = {dt:g} s; "
                    f"it must be a whole number of steps{hint}"
                )


def check_tuning(who: str, tuning, kind: type[TuningT]) -> TuningT:
    """``tuning`` if it is a ``kind`` (a :class:`ProbingTuning`), else a ``TypeError`` naming ``who`` and an example.

    Examples
    --------
    >>> from systems.maglev.observer import SIMULATION_TUNING, ObserverTuning
    >>> check_tuning("demo", SIMULATION_TUNING, ObserverTuning).n
    10
    >>> check_tuning("demo", "fast", ObserverTuning)
    Traceback (most recent call last):
    ...
    TypeError: demo: tuning must be an ObserverTuning (e.g. SIMULATION_TUNING), got str
    """
    return instance(who, "tuning", tuning, kind, kind.example)
