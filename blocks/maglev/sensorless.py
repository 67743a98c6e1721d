"""Blocks of the flux-based sensorless scheme (docs/sensorless.md): position from flux and current,
the flux error from the probing ripple left in that position, and the adaptive flux observer.

With a flux estimate ``lam_hat`` the position follows from the current
without demodulation, ``x2 = y / lambda`` (``y = -k i``). A flux error
``lam_hat - lambda`` leaves a ripple at the probing frequency in ``y / lam_hat``
whose amplitude is proportional to that error; Lemma 1's operators and a
gradient estimator measure it (``systems.sensorless``), and
:class:`FluxErrorGain` scales it back to a flux error, which drives
:class:`AdaptiveFlux`.
"""

from __future__ import annotations

import math

from ..base import Block, Param, param_index
from ..validate import finite, negative, positive
from .observers import project_below
from .plant import BallParams, check_params

__all__ = ["FluxPosition", "FluxErrorGain", "AdaptiveFlux", "ripple_correction"]

_POSITION = param_index("FluxPosition", "eps", "db", "l")
_ERROR_GAIN = param_index("FluxErrorGain", "eps", "l")
_ADAPTIVE = param_index("AdaptiveFlux", "k")


def ripple_correction(g: float, eps: float) -> float:
    """``db = g eps^2 / (2 pi^2)`` [m Wb / Wb]: the ball's own ripple is ``-eps S db / lam_a``.

    At the levitation flux (``lam_a^2 = 2 k m g``) the probing force ripple
    ``lam_a eps S / k`` integrated twice over ``m`` gives the position ripple
    ``-lam_a eps^3 S / (4 pi^2 k m) = -eps S db / lam_a`` (``S``'s second
    integral is ``-(eps / 2 pi)^2 S``).

    Examples
    --------
    >>> round(ripple_correction(9.81, 0.01), 10)
    4.9698e-05
    """
    return positive("ripple_correction", "g", g) * positive("ripple_correction", "eps", eps) ** 2 / (2.0 * math.pi**2)


class FluxPosition(Block):
    """Position from current and flux: ``x2f = min(y / lam_hat + eps S db / lam_a, l)``.

    ``lam_a = lam_hat - eps S`` is the flux estimate without its probing ripple
    (``u`` carries ``s = eps S'``, so ``lam_hat`` carries ``eps S``); ``db``
    (:func:`ripple_correction`) removes the ball's own ripple at the probing
    frequency, so ``x2f`` is the averaged ``q - c`` when ``lam_hat = lambda``.
    The projection keeps ``x2f <= l < 0`` (the ball below the magnet), as
    eq. 21 keeps ``yv_hat``.

    Parameters
    ----------
    eps : float
        Probing period [s], > 0.
    db : float
        Ripple correction (``ripple_correction(g, eps)``; 0 leaves the ripple in).
    l : float
        Upper bound of ``x2f`` [m], < 0.

    Examples
    --------
    >>> [p.name for p in FluxPosition(0.01, 5e-5, -5e-4).outputs]
    ['x2f', 'lam_a']
    """

    param_index = _POSITION

    def __init__(self, eps: float, db: float, l: float) -> None:
        super().__init__(
            inputs={"y": 1, "lam_hat": 1, "S": 1},
            outputs={"x2f": 1, "lam_a": 1},
            params={"eps": Param(eps, positive, unit="s"), "db": Param(db, finite), "l": Param(l, negative, unit="m")},
        )

    @staticmethod
    def output(t, x, u, p, y):
        eps, db, l = p[_POSITION.eps], p[_POSITION.db], p[_POSITION.l]
        lam_a = u[1] - eps * u[2]
        y[0] = project_below(u[0] / u[1] + eps * u[2] * db / lam_a, l)
        y[1] = lam_a


class FluxErrorGain(Block):
    """``lt = (lam_hat / x2f) e / eps``: the ripple estimate ``e`` scaled to a flux error.

    The ripple of ``x2f`` at the probing frequency is
    ``eps S x2 (lam_hat - lambda) / lam_hat^2`` to first order, so the gradient
    estimate ``e`` of ``E = lam_a (H_d - Z_2d)[x2f]`` against ``S(t - d)``
    converges to ``eps x2 (lam_hat - lambda) / lam_hat`` and ``lt`` to the flux
    error ``lam_hat - lambda`` (delayed by ``d``). ``x2f`` passes the
    projection ``<= l`` again, so no division meets zero.

    Parameters
    ----------
    eps : float
        Probing period [s], > 0.
    l : float
        Upper bound of ``x2f`` [m], < 0.

    Examples
    --------
    >>> [p.name for p in FluxErrorGain(0.01, -5e-4).inputs]
    ['e', 'lam_hat', 'x2f']
    """

    param_index = _ERROR_GAIN

    def __init__(self, eps: float, l: float) -> None:
        super().__init__(
            inputs={"e": 1, "lam_hat": 1, "x2f": 1},
            outputs={"lt": 1},
            params={"eps": Param(eps, positive, unit="s"), "l": Param(l, negative, unit="m")},
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = (u[1] / project_below(u[2], p[_ERROR_GAIN.l])) * u[0] / p[_ERROR_GAIN.eps]


class AdaptiveFlux(Block):
    """Flux observer with resistance adaptation driven by a flux error ``lt``.

    ``lam_hat' = R_hat y / k + u - L lt`` and ``R_hat' = -(y / k) rho lt``, the
    gains entering as the products ``L lt`` and ``rho lt`` (ports ``Llt``,
    ``rlt``, so a :class:`blocks.ScheduledGain` sets them). With ``lt`` the flux
    error ``e = lam_hat - lambda`` and ``lambda' = R y / k + u``, the errors obey
    ``e' = (R_hat - R) y / k - L e``, ``(R_hat - R)' = -rho (y / k) e``, and
    ``V = e^2 / 2 + (R_hat - R)^2 / (2 rho)`` decays as ``-L e^2`` (constant
    gains). Linearized at the current ``i``, the characteristic polynomial is
    ``s^2 + L s + rho i^2``: ``rho = L^2 / (4 i^2)`` is the critically damped
    double pole ``-L / 2``.

    Parameters
    ----------
    params : BallParams
        Only ``k`` is used (``R`` is estimated).
    lam0, R0 : float
        Initial flux [Wb] and resistance [Ohm] estimates.

    Examples
    --------
    >>> from blocks.maglev.plant import SIMULATION_PARAMS
    >>> AdaptiveFlux(SIMULATION_PARAMS, lam0=0.1, R0=2.0).state_names
    ('lam_hat', 'R_hat')
    """

    param_index = _ADAPTIVE

    def __init__(self, params: BallParams, lam0: float, R0: float) -> None:
        params = check_params("AdaptiveFlux", params)
        super().__init__(
            inputs={"u": 1, "y": 1, "Llt": 1, "rlt": 1},
            outputs={"lam_hat": 1, "R_hat": 1},
            units={"u": "V", "y": "A", "lam_hat": "Wb", "R_hat": "Ohm"},
            params=params.declared("k"),
            state="continuous",
            x0=[finite("AdaptiveFlux", "lam0", lam0), finite("AdaptiveFlux", "R0", R0)],
            feedthrough=False,
            state_names=["lam_hat", "R_hat"],
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]
        y[1] = x[1]

    @staticmethod
    def derivative(t, x, u, p, dx):
        # u = (u, y, L lt, rho lt)
        yk = u[1] / p[_ADAPTIVE.k]
        dx[0] = x[1] * yk + u[0] - u[2]
        dx[1] = -yk * u[3]
