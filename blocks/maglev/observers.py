"""The state observers of Props. 1-4: virtual output, flux and momentum.

The projection
--------------
The estimate of the virtual output ``y_v = q - c`` is divided by (``x1 = y / y_v``,
eqs. 24 and 30), so the paper keeps it in ``y_v_hat <= l < 0`` (eq. 21) by a
projection on the second line of eq. 18, ``y_v_hat = theta2_hat / eps``. Here
the projection is the static saturation :func:`project_below`,
``y_v_hat = min(theta2_hat / eps, l)``, applied by :class:`VirtualOutput` and
again, idempotently, by every block that divides by ``y_v_hat``
(:class:`AlgebraicFlux`, the Prop. 5 block), so no division can meet a
non-negative denominator whatever is wired in. The gradient state itself is
left free: its law (eq. 18) is linear and exponentially stable on its own, so
clipping only its output cannot wind it up.
"""

from __future__ import annotations

from numba.extending import register_jitable

from ..base import Block, Param, param_index
from ..validate import finite, negative, positive, real_array
from .plant import BallParams, check_params

__all__ = [
    "project_below",
    "VirtualOutput",
    "AlgebraicFlux",
    "FluxObserver",
    "KKLMomentumObserver",
    "LuenbergerMomentumObserver",
]

_VIRTUAL = param_index("VirtualOutput", "eps", "l")
_ALGEBRAIC = param_index("AlgebraicFlux", "l")
_FLUX = param_index("FluxObserver", "k", "gamma_lambda")
_KKL = param_index("KKLMomentumObserver", "m", "g", "k", "gamma_p", "force")
_LUENBERGER = param_index("LuenbergerMomentumObserver", "m", "g", "k", "c1", "c2")


@register_jitable
def project_below(v: float, l: float) -> float:
    """``min(v, l)``: the projection onto ``v <= l`` (``l < 0`` keeps ``v`` away from 0).

    Numba-callable, so kernels share this one definition.

    Examples
    --------
    >>> project_below(-0.004, -0.0005), project_below(0.002, -0.0005)
    (-0.004, -0.0005)
    """
    return v if v < l else l


class VirtualOutput(Block):
    """``y_v_hat = min(theta2_hat / eps, l)``: eq. 18's output with the projection of eq. 21.

    Parameters
    ----------
    eps : float
        Probing period [s], > 0.
    l : float
        Upper bound of the virtual output [m], < 0.

    Examples
    --------
    >>> VirtualOutput(eps=1 / 300, l=-5e-4).param("l")
    -0.0005
    """

    param_index = _VIRTUAL

    def __init__(self, eps: float, l: float) -> None:
        super().__init__(
            inputs={"theta2": 1},
            outputs={"yv_hat": 1},
            units={"theta2": "m s", "yv_hat": "m"},
            params={"eps": Param(eps, positive, unit="s"), "l": Param(l, negative, unit="m")},
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = project_below(u[0] / p[_VIRTUAL.eps], p[_VIRTUAL.l])


class AlgebraicFlux(Block):
    """The algebraic flux estimate ``x1 = y / y_v_hat`` (eq. 30), through the projection.

    Feeds the resistance filters of Prop. 2 (``v2`` and ``Y_R``, eq. 24).

    Parameters
    ----------
    l : float
        Upper bound applied to ``yv_hat`` before dividing, < 0.

    Examples
    --------
    >>> [p.name for p in AlgebraicFlux(l=-5e-4).inputs]
    ['y', 'yv_hat']
    """

    param_index = _ALGEBRAIC

    def __init__(self, l: float) -> None:
        super().__init__(
            inputs={"y": 1, "yv_hat": 1},
            outputs={"lam_alg": 1},
            units={"y": "A", "yv_hat": "m", "lam_alg": "Wb"},
            params={"l": Param(l, negative, unit="m")},
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = u[0] / project_below(u[1], p[_ALGEBRAIC.l])


class FluxObserver(Block):
    """The flux observer of Prop. 3 (eq. 31).

    ``lam_hat' = (R_hat / k) y + u - gamma_lambda (y - yv_hat lam_hat)``. Since
    ``lambda' = (R / k) y + u`` exactly, with the true ``yv`` and ``R`` the
    error obeys ``e' = gamma_lambda yv e``: it decays at ``gamma_lambda |yv|``.

    Parameters
    ----------
    params : BallParams
        Only ``k`` is used.
    gamma_lambda : float
        > 0.
    lam0 : float
        Initial estimate [Wb].

    Examples
    --------
    >>> from blocks.maglev.plant import SIMULATION_PARAMS
    >>> [p.name for p in FluxObserver(SIMULATION_PARAMS, 8000.0).inputs]
    ['u', 'y', 'yv_hat', 'R_hat']
    """

    param_index = _FLUX

    def __init__(self, params: BallParams, gamma_lambda: float, lam0: float = 0.0) -> None:
        params = check_params("FluxObserver", params)
        super().__init__(
            inputs={"u": 1, "y": 1, "yv_hat": 1, "R_hat": 1},
            outputs={"lam_hat": 1},
            units={"u": "V", "y": "A", "yv_hat": "m", "R_hat": "Ohm", "lam_hat": "Wb"},
            params={**params.declared("k"), "gamma_lambda": Param(gamma_lambda, positive)},
            state="continuous",
            x0=[finite("FluxObserver", "lam0", lam0)],
            feedthrough=False,
            state_names=["lam_hat"],
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]

    @staticmethod
    def derivative(t, x, u, p, dx):
        # u = (u, y, yv_hat, R_hat)
        dx[0] = (u[3] / p[_FLUX.k]) * u[1] + u[0] - p[_FLUX.gamma_lambda] * (u[1] - u[2] * x[0])


class KKLMomentumObserver(Block):
    """The KKL momentum observer of Prop. 4 (eq. 33).

    ``z' = -(gamma_p / m) z + lam_hat^2 / (2k) + force - (gamma_p^2 / m) yv_hat - m g``,
    ``p_hat = z + gamma_p yv_hat``. With exact ``lam_hat`` and ``yv_hat``,
    ``z - (p - gamma_p yv)`` decays at ``gamma_p / m``.

    ``force`` (0 in the paper) adds a known mean force: fed a flux estimate
    without its probing ripple, ``lam_a``, the mean magnetic force is
    ``lam_a^2 / (2k) + eps^2 <S^2> / (2k)`` (the ripple ``eps S`` squared
    averages to ``eps^2 <S^2>``), so ``force = eps^2 <S^2> / (2k)``.

    Parameters
    ----------
    params : BallParams
        ``m``, ``g`` and ``k`` are used.
    gamma_p : float
        > 0.
    z0 : float
        Initial ``z``; ``p_hat(0) = z0 + gamma_p yv_hat(0)``.
    force : float
        A known extra mean force [N] (default 0).

    Examples
    --------
    >>> from blocks.maglev.plant import SIMULATION_PARAMS
    >>> KKLMomentumObserver(SIMULATION_PARAMS, gamma_p=30.0).n_states
    1
    """

    param_index = _KKL

    def __init__(self, params: BallParams, gamma_p: float, z0: float = 0.0, force: float = 0.0) -> None:
        params = check_params("KKLMomentumObserver", params)
        super().__init__(
            inputs={"lam_hat": 1, "yv_hat": 1},
            outputs={"p_hat": 1},
            units={"lam_hat": "Wb", "yv_hat": "m", "p_hat": "kg m/s"},
            params={
                **params.declared("m", "g", "k"),
                "gamma_p": Param(gamma_p, positive),
                "force": Param(force, finite, unit="N"),
            },
            state="continuous",
            x0=[finite("KKLMomentumObserver", "z0", z0)],
            feedthrough=[[False, True]],
            state_names=["z"],
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0] + p[_KKL.gamma_p] * u[1]

    @staticmethod
    def derivative(t, x, u, p, dx):
        m, g, k, gp = p[_KKL.m], p[_KKL.g], p[_KKL.k], p[_KKL.gamma_p]
        dx[0] = -(gp / m) * x[0] + (u[0] * u[0] / (2.0 * k) + p[_KKL.force]) - (gp * gp / m) * u[1] - m * g


class LuenbergerMomentumObserver(Block):
    """The Luenberger momentum observer of the Remark after Prop. 4, typo fixed.

    ``z1' = z2 / m + c1 (yv_hat - z1)``,
    ``z2' = lam_hat^2 / (2k) - m g + c2 (yv_hat - z1)``, ``p_hat = z2``.
    (The paper prints ``c2 (x2_hat - z2)`` in the second line; the innovation
    is ``x2_hat - z1``, the only measured-minus-estimated quantity, and only
    with it is the error system ``e1' = e2 / m - c1 e1``, ``e2' = -c2 e1``
    Hurwitz, with characteristic polynomial ``s^2 + c1 s + c2 / m``.)
    ``z1`` estimates ``x2 = q - c``.

    Parameters
    ----------
    params : BallParams
        ``m``, ``g`` and ``k`` are used.
    c1, c2 : float
        Gains, > 0.
    z0 : (z1, z2)
        Initial state.

    Examples
    --------
    >>> from blocks.maglev.plant import SIMULATION_PARAMS
    >>> LuenbergerMomentumObserver(SIMULATION_PARAMS, c1=700.0, c2=1e4).n_states
    2
    """

    param_index = _LUENBERGER

    def __init__(self, params: BallParams, c1: float, c2: float, z0=(0.0, 0.0)) -> None:
        params = check_params("LuenbergerMomentumObserver", params)
        z0 = real_array("LuenbergerMomentumObserver", "z0", z0).ravel()
        if z0.size != 2:
            raise ValueError(f"LuenbergerMomentumObserver: z0 = (z1, z2) takes 2 values, got {z0.size}")
        super().__init__(
            inputs={"lam_hat": 1, "yv_hat": 1},
            outputs={"p_hat": 1},
            units={"lam_hat": "Wb", "yv_hat": "m", "p_hat": "kg m/s"},
            params={**params.declared("m", "g", "k"), "c1": Param(c1, positive), "c2": Param(c2, positive)},
            state="continuous",
            x0=[finite("LuenbergerMomentumObserver", f"z0[{j}]", v) for j, v in enumerate(z0)],
            feedthrough=False,
            state_names=["z1", "z2"],
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[1]

    @staticmethod
    def derivative(t, x, u, p, dx):
        m, g, k = p[_LUENBERGER.m], p[_LUENBERGER.g], p[_LUENBERGER.k]
        c1, c2 = p[_LUENBERGER.c1], p[_LUENBERGER.c2]
        e = u[1] - x[0]
        dx[0] = x[1] / m + c1 * e
        dx[1] = u[0] * u[0] / (2.0 * k) - m * g + c2 * e
