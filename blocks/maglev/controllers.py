"""The controllers of Section V and VI-C (IDA-PBC, backstepping + integral) and state feedback
with integral action (docs/sensorless.md)."""

from __future__ import annotations

import math

from ..base import Block, Param, param_index
from ..validate import finite, nonnegative, positive
from .plant import BallParams, check_params

__all__ = ["IDAPBC", "BacksteppingIntegral", "IntegralStateFeedback", "IDA_PBC_GAINS", "BACKSTEPPING_GAINS"]

#: Section VI-A: the IDA-PBC's ``Kp``, ``alpha``.
IDA_PBC_GAINS = {"Kp": 200.7, "alpha": 33.4}
#: Section VI-C: the backstepping + integral controller's ``Ki``, ``gamma1``, ``gamma2``.
BACKSTEPPING_GAINS = {"Ki": 1.0, "gamma1": 340.0, "gamma2": 3.0}

_UNITS = {"lam": "Wb", "q": "m", "p": "kg m/s", "i": "A", "R": "Ohm", "q_ref": "m", "u": "V"}
_IDAPBC = param_index("IDAPBC", "m", "g", "k", "Kp", "alpha")
_BACKSTEPPING = param_index("BacksteppingIntegral", "m", "g", "R", "c", "k", "Ki", "gamma1", "gamma2")
_FEEDBACK = param_index("IntegralStateFeedback", "lam_star", "k1", "k2", "k3", "ki")


class IDAPBC(Block):
    """The linear IDA-PBC law of eq. 36 (``uc``), with ``-(1/k) R y = R i``.

    ``u = R i - Kp ((lam - lam_star) / alpha + (q - q_ref)) - (alpha / m + Kp) p``,
    ``lam_star = sqrt(2 k m g)``. Fed the true states and resistance it is the
    state-feedback law; fed ``(lam_hat, q_hat, p_hat, i, R_hat)`` it is the
    certainty-equivalence sensorless law.

    With exact states the resistive drop cancels and the closed loop is
    linear: ``lam' = -Kp (lam - lam_star) / alpha - Kp (q - q_ref) - (alpha / m + Kp) p``.

    Parameters
    ----------
    params : BallParams
        ``m``, ``g`` and ``k`` are used (``R`` comes in through the port).
    Kp, alpha : float
        Gains, > 0 (the paper's: :data:`IDA_PBC_GAINS`).

    Examples
    --------
    >>> from blocks.maglev.plant import SIMULATION_PARAMS
    >>> [p.name for p in IDAPBC(SIMULATION_PARAMS, **IDA_PBC_GAINS).inputs]
    ['lam', 'q', 'p', 'i', 'R', 'q_ref']
    """

    param_index = _IDAPBC

    def __init__(self, params: BallParams, Kp: float, alpha: float) -> None:
        params = check_params("IDAPBC", params)
        super().__init__(
            inputs={"lam": 1, "q": 1, "p": 1, "i": 1, "R": 1, "q_ref": 1},
            outputs={"u": 1},
            units=_UNITS,
            params={**params.declared("m", "g", "k"), "Kp": Param(Kp, positive), "alpha": Param(alpha, positive)},
        )

    @staticmethod
    def output(t, x, u, p, y):
        m, g, k = p[_IDAPBC.m], p[_IDAPBC.g], p[_IDAPBC.k]
        Kp, alpha = p[_IDAPBC.Kp], p[_IDAPBC.alpha]
        lam_star = math.sqrt(2.0 * k * m * g)
        y[0] = u[4] * u[3] - Kp * ((u[0] - lam_star) / alpha + (u[1] - u[5])) - (alpha / m + Kp) * u[2]


class BacksteppingIntegral(Block):
    """The backstepping + integral controller of the rig (Section VI-C).

    ``u = R (c - q) sqrt(|U|) sign(U) - Ki int_0^t (q - q_ref)``,
    ``U = (2 / k) (m g - gamma1 p - gamma2 m (q - q_ref))`` (``p_star = 0``).
    ``(c - q) sqrt(U)`` is the current whose force is ``k U / 2``: ``u`` is the
    voltage that holds that current in steady state.

    Parameters
    ----------
    params : BallParams
        All five constants are used; ``R`` is the controller's nominal value.
    Ki, gamma1, gamma2 : float
        Gains (the paper's: :data:`BACKSTEPPING_GAINS`); ``Ki >= 0``, the others > 0.
    """

    param_index = _BACKSTEPPING

    def __init__(self, params: BallParams, Ki: float, gamma1: float, gamma2: float) -> None:
        params = check_params("BacksteppingIntegral", params)
        super().__init__(
            inputs={"q": 1, "p": 1, "q_ref": 1},
            outputs={"u": 1},
            units={"q": "m", "p": "kg m/s", "q_ref": "m", "u": "V"},
            params={
                **params.declared(),
                "Ki": Param(Ki, nonnegative),
                "gamma1": Param(gamma1, positive),
                "gamma2": Param(gamma2, positive),
            },
            state="continuous",
            x0=[0.0],
            feedthrough=True,
            state_names=["integral"],
        )

    @staticmethod
    def output(t, x, u, p, y):
        m, g, R = p[_BACKSTEPPING.m], p[_BACKSTEPPING.g], p[_BACKSTEPPING.R]
        c, k = p[_BACKSTEPPING.c], p[_BACKSTEPPING.k]
        Ki, g1, g2 = p[_BACKSTEPPING.Ki], p[_BACKSTEPPING.gamma1], p[_BACKSTEPPING.gamma2]
        U = (2.0 / k) * (m * g - g1 * u[1] - g2 * m * (u[0] - u[2]))
        root = math.sqrt(abs(U))
        y[0] = R * (c - u[0]) * (root if U >= 0.0 else -root) - Ki * x[0]

    @staticmethod
    def derivative(t, x, u, p, dx):
        dx[0] = u[0] - u[2]


class IntegralStateFeedback(Block):
    """Linear state feedback with integral action about the levitation point.

    ``u = R i - k1 (lam - lam_star) - k2 (q - q_ref) - k3 p - ki xi``,
    ``xi' = q - q_ref``, ``lam_star = sqrt(2 k m g)``. The term ``R i``
    (``-(1/k) R y``) cancels the resistive drop, so with exact states the
    averaged plant seen by the rest is ``lam' = v``, ``q' = p / m``,
    ``p' ~ (lam_star / k) (lam - lam_star)``: the gains place its poles
    (``systems.sensorless.integral_gains``). The integral removes the steady
    error a biased position estimate or force leaves.

    Parameters
    ----------
    params : BallParams
        ``m``, ``g`` and ``k`` are used (``R`` comes in through the port).
    k1, k2, k3 : float
        Flux, position and momentum gains.
    ki : float
        Integral gain, >= 0 (0: no integral action).
    xi0 : float
        Initial integral [m s].

    Examples
    --------
    >>> from blocks.maglev.plant import SIMULATION_PARAMS
    >>> c = IntegralStateFeedback(SIMULATION_PARAMS, 220.0, 3401.0, 1119.0, 45349.0)
    >>> [p.name for p in c.inputs], c.state_names
    (['lam', 'q', 'p', 'i', 'R', 'q_ref'], ('xi',))
    """

    param_index = _FEEDBACK

    def __init__(self, params: BallParams, k1: float, k2: float, k3: float, ki: float, xi0: float = 0.0) -> None:
        who = "IntegralStateFeedback"
        params = check_params(who, params)
        super().__init__(
            inputs={"lam": 1, "q": 1, "p": 1, "i": 1, "R": 1, "q_ref": 1},
            outputs={"u": 1},
            units=_UNITS,
            params={
                "lam_star": Param(params.flux_eq, positive, unit="Wb"),
                "k1": Param(k1, finite),
                "k2": Param(k2, finite),
                "k3": Param(k3, finite),
                "ki": Param(ki, nonnegative),
            },
            state="continuous",
            x0=[finite(who, "xi0", xi0)],
            state_names=["xi"],
        )

    @staticmethod
    def output(t, x, u, p, y):
        lam_star, ki = p[_FEEDBACK.lam_star], p[_FEEDBACK.ki]
        k1, k2, k3 = p[_FEEDBACK.k1], p[_FEEDBACK.k2], p[_FEEDBACK.k3]
        y[0] = u[4] * u[3] - k1 * (u[0] - lam_star) - k2 * (u[1] - u[5]) - k3 * u[2] - ki * x[0]

    @staticmethod
    def derivative(t, x, u, p, dx):
        dx[0] = u[1] - u[5]
