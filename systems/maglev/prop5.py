"""Proposition 5: the adaptive observer as one 7-state block, signs corrected.

State ``chi = (theta2_hat, v1, v2, phiR, R_hat, x1_hat, z)``. With
``yv_hat = min(chi1 / eps, l)`` (Prop. 1 and the projection of eq. 21) and
``S = S(t - d)``, the corrected mapping is::

    chi1' =  gamma S (Y - S chi1)                           printed: -gamma ...
    chi2' = -a chi2 + a u
    chi3' = -a chi3 + a y / yv_hat                          printed: y / (eps chi1)
    chi4' = -a chi4 + (a / k) y
    chi5' =  gamma_R chi4 (-chi2 + a y / yv_hat - a chi3 - chi4 chi5)     printed: +chi2
    chi6' =  (chi5 / k) y + u - gamma_lambda (y - yv_hat chi6)            printed: -(1/k) y chi5
    chi7' = -(gamma_p / m) chi7 + chi6^2 / (2k) - (gamma_p^2 / m) yv_hat - m g
                                                            printed: +(gamma_p/m) chi7, 2/(2k)
    H     = (chi6, yv_hat, chi7 + gamma_p yv_hat)           printed: eps chi1 for yv_hat

Each line is the corresponding equation of Props. 1-4 (eqs. 18, 24, 23, 31,
33) rewritten in ``chi``; docs/paper.md derives each correction. The block
takes ``Y = H_d[y] - Z_2d[y]`` as an input, computed by the engine's Delay and
WZOH blocks exactly as in :class:`~systems.observer.AdaptiveObserver`
(:class:`MonolithicObserver` wires them), so that its state is the paper's
seven.
"""

from __future__ import annotations

import math

from blocks import Block, Param, param_index
from blocks.maglev import BallParams, project_below
from blocks.maglev.plant import check_params
from blocks.timing import reached
from blocks.validate import nonnegative, positive

from ..diagram import Diagram
from .observer import SIMULATION_TUNING, ObserverTuning, add_regressand, initial_estimates
from .tuning import check_tuning

__all__ = ["Prop5Observer", "MonolithicObserver"]

#: chi's gains and probing (from the tuning), then the ball constants of the model.
_PROP5 = param_index("Prop5Observer", *"A0 eps d a gamma gamma_R gamma_lambda gamma_p l start m g c k".split())


class Prop5Observer(Block):
    """The 7-state adaptive observer of Prop. 5, with the typos corrected.

    Inputs ``u`` (applied voltage), ``y`` (``-k i``) and ``Y`` (Lemma 1's
    regressand); outputs ``yv_hat``, ``q_hat``, ``lam_hat``, ``p_hat``,
    ``R_hat``. Momentum by the KKL observer (Prop. 4) only.

    Parameters
    ----------
    params : BallParams
        ``m``, ``g``, ``c``, ``k`` are used.
    tuning : ObserverTuning
        ``tuning.momentum`` must be ``"kkl"``.

    Examples
    --------
    >>> from blocks.maglev import SIMULATION_PARAMS
    >>> Prop5Observer(SIMULATION_PARAMS, SIMULATION_TUNING).state_names[:2]
    ('theta2_hat', 'v1')
    """

    time_periodic = True
    param_index = _PROP5

    def __init__(self, params: BallParams, tuning: ObserverTuning = SIMULATION_TUNING) -> None:
        P = check_params("Prop5Observer", params)
        T = check_tuning("Prop5Observer", tuning, ObserverTuning)
        if T.momentum != "kkl":
            raise ValueError(
                f"Prop5Observer: Prop. 5 uses the KKL momentum observer; tuning.momentum is {T.momentum!r}, "
                "use AdaptiveObserver for the Luenberger variant"
            )
        x0 = initial_estimates(P, T)
        super().__init__(
            inputs={"u": 1, "y": 1, "Y": 1},
            outputs={"yv_hat": 1, "q_hat": 1, "lam_hat": 1, "p_hat": 1, "R_hat": 1},
            params={
                **T.declared("A0", "eps"),
                "d": Param(T.d, positive, unit="s"),
                **T.declared("a", "gamma", "gamma_R", "gamma_lambda", "gamma_p", "l"),
                "start": Param(T.t_start, nonnegative, unit="s"),
                **P.declared("m", "g", "c", "k"),
            },
            state="continuous",
            x0=[x0[n] for n in ("theta2", "v1", "v2", "phiR", "R", "lam", "z")],
            feedthrough=False,
            state_names=["theta2_hat", "v1", "v2", "phiR", "R_hat", "x1_hat", "z"],
        )

    @staticmethod
    def output(t, x, u, p, y):
        eps, gp, l, c = p[_PROP5.eps], p[_PROP5.gamma_p], p[_PROP5.l], p[_PROP5.c]
        yv = project_below(x[0] / eps, l)
        y[0] = yv
        y[1] = c + yv
        y[2] = x[5]
        y[3] = x[6] + gp * yv
        y[4] = x[4]

    @staticmethod
    def derivative(t, x, u, p, dx):
        A0, eps, d, a = p[_PROP5.A0], p[_PROP5.eps], p[_PROP5.d], p[_PROP5.a]
        gamma, gR, gl, gp = p[_PROP5.gamma], p[_PROP5.gamma_R], p[_PROP5.gamma_lambda], p[_PROP5.gamma_p]
        l, start = p[_PROP5.l], p[_PROP5.start]
        m, g, k = p[_PROP5.m], p[_PROP5.g], p[_PROP5.k]
        uu, yy, YY = u[0], u[1], u[2]
        S = -(A0 / (2.0 * math.pi)) * math.cos(2.0 * math.pi * (t - d) / eps)
        yv = project_below(x[0] / eps, l)
        lam_alg = yy / project_below(yv, l)
        # the same switch as GradientEstimator's `start`
        dx[0] = gamma * S * (YY - S * x[0]) if reached(t, start) else 0.0
        dx[1] = -a * x[1] + a * uu
        dx[2] = -a * x[2] + a * lam_alg
        dx[3] = -a * x[3] + (a / k) * yy
        dx[4] = gR * x[3] * (-x[1] + a * (lam_alg - x[2]) - x[3] * x[4])
        dx[5] = (x[4] / k) * yy + uu - gl * (yy - yv * x[5])
        dx[6] = -(gp / m) * x[6] + x[5] * x[5] / (2.0 * k) - (gp * gp / m) * yv - m * g


class MonolithicObserver(Diagram):
    """:class:`Prop5Observer` behind the same front end as ``AdaptiveObserver``.

    Inputs ``u``, ``i``; outputs ``yv_hat``, ``q_hat``, ``lam_hat``, ``p_hat``,
    ``R_hat``. Blocks ``y``, ``delay``, ``wzoh``, ``Y`` compute ``Y`` and
    ``chi`` is block ``prop5``.

    Examples
    --------
    >>> from blocks.maglev import SIMULATION_PARAMS
    >>> [p.name for p in MonolithicObserver(SIMULATION_PARAMS).inputs]
    ['u', 'i']
    """

    def __init__(self, params: BallParams, tuning: ObserverTuning = SIMULATION_TUNING) -> None:
        super().__init__()
        P = check_params("MonolithicObserver", params)
        T = check_tuning("MonolithicObserver", tuning, ObserverTuning)
        self.params, self.tuning = P, T
        add_regressand(self, P, T)
        self.add("prop5", Prop5Observer(P, T))
        self.expose_input("u", "prop5.u")
        self.expose_input("i", "y.u")
        self.connect("y.y", "prop5.y")
        self.connect("Y.y", "prop5.Y")
        for name in ("yv_hat", "q_hat", "lam_hat", "p_hat", "R_hat"):
            self.expose_output(name, f"prop5.{name}")
