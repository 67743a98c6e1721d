"""What the bridge raises and warns: a point it cannot linearize, linearizations that mean little, approximations."""

from __future__ import annotations

__all__ = ["ApproximationWarning", "LinearizationError", "OperatingPointWarning", "TimePeriodicWarning"]


class LinearizationError(ValueError):
    """A diagram cannot be linearized where asked: a kink, no equilibrium, a bad operating point."""


class TimePeriodicWarning(UserWarning):
    """A plain linearization froze a block that carries the probing signal explicitly in time."""


class OperatingPointWarning(UserWarning):
    """``linearize`` at its default point, the initial state, which is not an equilibrium."""


class ApproximationWarning(UserWarning):
    """A model holds an approximation the user did not ask for by name (a Pade delay, a hold as a half-period delay)."""
