"""The levitated ball (eq. 1 of Yi, Ortega, Siguerdidjane & Zhang, CDC 2018) and its parameters.

The model is::

    lambda' = -R i + u      q' = p / m      p' = lambda^2 / (2 k) - m g
    lambda  = k i / (c - q),    q < c

integrated in the paper's coordinates ``x = (lambda, q - c, p)``, where
``x1' = (R / k) x1 x2 + u`` and the measured current is ``i = -x1 x2 / k``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..base import Block, Param, param_index
from ..validate import finite, positive, real_array

__all__ = ["BallParams", "SIMULATION_PARAMS", "EXPERIMENT_PARAMS", "LevitatedBall"]


@dataclass(frozen=True)
class BallParams:
    """Physical constants of the levitated ball (Table I), all > 0.

    Parameters
    ----------
    m : float
        Ball mass [kg].
    g : float
        Gravitational acceleration [m/s^2].
    R : float
        Coil resistance [Ohm].
    c : float
        Magnet position [m]; the ball lives in ``q < c``.
    k : float
        Inductance constant [H m].

    Examples
    --------
    >>> p = BallParams(m=0.0844, g=9.81, R=2.52, c=0.005, k=6404.2e-6)
    >>> round(p.flux_eq, 4)
    0.103
    """

    m: float
    g: float
    R: float
    c: float
    k: float

    def __post_init__(self) -> None:
        for name in ("m", "g", "R", "c", "k"):
            object.__setattr__(self, name, positive("BallParams", name, getattr(self, name)))

    @property
    def flux_eq(self) -> float:
        """The flux ``sqrt(2 k m g)`` [Wb] whose force balances gravity (any position)."""
        return math.sqrt(2.0 * self.k * self.m * self.g)

    def current_eq(self, q: float) -> float:
        """The current [A] that holds the ball at rest at position ``q`` [m]."""
        return self.flux_eq * (self.c - q) / self.k

    def as_dict(self) -> dict[str, float]:
        """The five constants by name, in the order the kernels use them."""
        return {"m": self.m, "g": self.g, "R": self.R, "c": self.c, "k": self.k}

    def declared(self, *names: str) -> dict[str, Param]:
        """Block parameters of the constants ``names`` (all five by default), each checked > 0 with its unit.

        Examples
        --------
        >>> SIMULATION_PARAMS.declared("m")["m"].unit
        'kg'
        """
        return {n: Param(getattr(self, n), positive, unit=BALL_UNITS[n]) for n in names or BALL_UNITS}


#: The units of the constants of :class:`BallParams`.
BALL_UNITS = {"m": "kg", "g": "m/s^2", "R": "Ohm", "c": "m", "k": "H m"}
#: Table I, first column (simulations); k = 6404.2 uH m.
SIMULATION_PARAMS = BallParams(m=0.0844, g=9.81, R=2.52, c=0.005, k=6404.2e-6)
#: Table I, second column (the CentraleSupelec rig); k = 49950 uH m.
EXPERIMENT_PARAMS = BallParams(m=0.0844, g=9.81, R=10.615, c=0.0079, k=49950e-6)


_BALL = param_index("LevitatedBall", *BALL_UNITS)


def check_params(who: str, params) -> BallParams:
    """``params`` as a :class:`BallParams`, else a clear ``TypeError``.

    Any object with the attributes ``m, g, R, c, k`` is accepted (and validated),
    so that a module imported twice under two names still interoperates.
    """
    if isinstance(params, BallParams):
        return params
    if all(hasattr(params, name) for name in ("m", "g", "R", "c", "k")):
        return BallParams(params.m, params.g, params.R, params.c, params.k)
    raise TypeError(f"{who}: params must be a BallParams (e.g. SIMULATION_PARAMS), got {type(params).__name__}")


class LevitatedBall(Block):
    """The levitated ball driven by the coil voltage.

    Input ``u`` [V]; outputs ``lam`` [Wb], ``q`` [m], ``p`` [kg m/s], ``i`` [A]
    and ``y = lambda (q - c) = -k i`` [Wb m]. The state is the paper's
    ``(lambda, q - c, p)``. The run stops with a ``SimulationError`` when the
    ball reaches the magnet (``q >= c``), where the model no longer holds.

    Parameters
    ----------
    params : BallParams
    x0 : (lambda0, q0, p0), optional
        Initial flux, position and momentum in physical coordinates;
        ``(sqrt(2 k m g), 0, 0)`` by default, as in Section VI. ``q0 < c``.
    R_input : bool
        Take the resistance from the input ``R`` instead of the parameter.

    Notes
    -----
    The parameters ``m, g, R, c, k`` are overridable per run
    (``params={"ball.R": 3.0}``). The state holds ``q - c``: overriding ``c``
    keeps the initial *distance* to the magnet, not the initial ``q``.

    With ``R_input=True`` the coil's resistance is a signal: the block has a
    second input ``R`` [Ohm] that replaces the parameter ``R`` in the flux
    equation (a coil that heats: :func:`systems.maglev.kalman_loop.coil_heating`);
    the parameter then only records the nominal value.

    Examples
    --------
    >>> ball = LevitatedBall(SIMULATION_PARAMS)
    >>> ball.state_names
    ('lambda', 'q_minus_c', 'p')
    >>> [p.name for p in LevitatedBall(SIMULATION_PARAMS, R_input=True).inputs]
    ['u', 'R']
    """

    param_index = _BALL

    def __init__(self, params: BallParams, x0=None, R_input: bool = False) -> None:
        params = check_params("LevitatedBall", params)
        if not isinstance(R_input, bool):
            raise TypeError(f"LevitatedBall: R_input must be True or False, got {R_input!r}")
        if x0 is None:
            x0 = (params.flux_eq, 0.0, 0.0)
        x0 = real_array("LevitatedBall", "x0", x0).ravel()
        if x0.size != 3:
            raise ValueError(f"LevitatedBall: x0 = (lambda0, q0, p0) takes 3 values, got {x0.size}")
        lam0, q0, p0 = (finite("LevitatedBall", f"x0[{j}]", v) for j, v in enumerate(x0))
        if q0 >= params.c:
            raise ValueError(
                f"LevitatedBall: initial position q0 = {q0:g} m must be < c = {params.c:g} m "
                "(the ball starts below the magnet)"
            )
        super().__init__(
            inputs={"u": 1, "R": 1} if R_input else {"u": 1},
            outputs={"lam": 1, "q": 1, "p": 1, "i": 1, "y": 1},
            params=params.declared(),
            state="continuous",
            x0=[lam0, q0 - params.c, p0],
            feedthrough=False,
            state_names=["lambda", "q_minus_c", "p"],
            guard_messages={1: "the ball reached the magnet (q >= c); the model holds for q < c only"},
        )
        self.ball = params

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]
        y[1] = x[1] + p[_BALL.c]
        y[2] = x[2]
        y[3] = -x[0] * x[1] / p[_BALL.k]
        y[4] = x[0] * x[1]

    @staticmethod
    def derivative(t, x, u, p, dx):
        m, g, k = p[_BALL.m], p[_BALL.g], p[_BALL.k]
        R = u[1] if u.size > 1 else p[_BALL.R]  # the input R when the block has one
        dx[0] = (R / k) * x[0] * x[1] + u[0]
        dx[1] = x[2] / m
        dx[2] = x[0] * x[0] / (2.0 * k) - m * g

    @staticmethod
    def guard(t, x, u, p):
        return 1.0 if x[1] >= 0.0 else 0.0
