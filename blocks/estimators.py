"""Gradient estimators for scalar linear regressions ``Y = phi theta``."""

from __future__ import annotations

from .base import Block, Param, param_index
from .timing import reached
from .validate import finite, nonnegative, positive

__all__ = ["GradientEstimator"]

_GRADIENT = param_index("GradientEstimator", "gamma", "start")


class GradientEstimator(Block):
    """The gradient law ``theta' = gamma phi (Y - phi theta)`` (eqs. 18 and 23).

    With a constant ``theta`` the error ``theta_hat - theta`` obeys
    ``e' = -gamma phi^2 e``: it decays exponentially when ``phi`` is
    persistently exciting, at the mean rate ``gamma <phi^2>``. The paper uses
    it for the virtual output (Prop. 1: ``Y = H_d[y] - Z_2d[y]``,
    ``phi = S(t - d)``) and for the resistance (Prop. 2: ``Y = Y_R``,
    ``phi = phi_R``).

    Parameters
    ----------
    gamma : float
        Adaptation gain, > 0.
    theta0 : float
        Initial estimate.
    start : float
        Time [s] before which the estimate is held at ``theta0`` (>= 0). The
        regressand of Prop. 1 is only defined once the delay lines are full
        (``t >= 2d``); adapting on their start-up transient throws the
        estimate far off (docs/paper.md). The switch is on the stage time, so
        the step that ends at ``start`` adapts in its last Runge-Kutta stage.

    Examples
    --------
    >>> est = GradientEstimator(gamma=500.0, theta0=1.0)
    >>> [p.name for p in est.inputs], [p.name for p in est.outputs]
    (['Y', 'phi'], ['theta'])
    """

    param_index = _GRADIENT

    def __init__(self, gamma: float, theta0: float = 0.0, start: float = 0.0) -> None:
        super().__init__(
            inputs={"Y": 1, "phi": 1},
            outputs={"theta": 1},
            params={"gamma": Param(gamma, positive), "start": Param(start, nonnegative, unit="s")},
            state="continuous",
            x0=[finite("GradientEstimator", "theta0", theta0)],
            feedthrough=False,
            state_names=["theta"],
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]

    @staticmethod
    def derivative(t, x, u, p, dx):
        # off strictly before `start`; a stage time equal to it up to rounding counts as on
        dx[0] = p[_GRADIENT.gamma] * u[1] * (u[0] - u[1] * x[0]) if reached(t, p[_GRADIENT.start]) else 0.0
