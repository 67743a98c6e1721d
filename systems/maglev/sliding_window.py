"""The sliding-window baseline: the open-loop virtual-output filter and the 2018 observer around it.

The filter is the demodulator of Combes et al. (ACC 2016) over a window of
``n`` probing periods ``w = n eps``::

    y_avg_hat = Z_w[y]                              (moving average)
    yv_hat    = Z_w[(y - y_avg_hat) S] / (eps <S^2>),   <S^2> = A0^2 / (8 pi^2)

The observer (Yi, Ortega & Zhang, Systems & Control Letters 2018) is not
spelled out in the CDC paper; the reconstruction here and its reasoning are in
``docs/baselines.md``. With ``R`` known, ``lambda' = (R / k) y + u`` is a
function of measured signals, so ``lambda = xi + theta`` with ``xi' = (R/k) y + u``
and a constant ``theta`` (a PEBO). Window-averaging ``y = lambda yv`` gives the
regression ``Z_w[y] - Z_w[xi] yv_hat = theta yv_hat``, filtered by
``1 / (alpha s + 1)`` and solved by a normalized gradient of rate ``gamma``::

    i --[-k]--> y --[sliding window]--> y_avg_hat, yv_hat --[<= l]--> yv_hat
    (u, y) --[(R/k) y + u]--> xi' ;  xi --[Z_w]--> xi_avg
    Y = y_avg_hat - xi_avg yv_hat --[1/(alpha s+1)]--> Y_f
        yv_hat                    --[1/(alpha s+1)]--> phi_f
    theta_hat' = gamma (Y_f / phi_f - theta_hat),   lam_hat = xi + theta_hat
    (lam_hat, yv_hat) --[KKL, Prop. 4]--> p_hat,    q_hat = c + yv_hat
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from blocks import (
    WZOH,
    Constant,
    Function,
    Gain,
    GradientEstimator,
    Integrator,
    LowPass,
    Param,
    ProbingSignal,
    Product,
    Sum,
    param_index,
)
from blocks.maglev import BallParams, KKLMomentumObserver, project_below
from blocks.maglev.plant import check_params
from blocks.validate import positive, positive_int

from ..diagram import Diagram
from .observer import position_estimate
from .tuning import ProbingTuning, check_tuning, probing_mean_square

__all__ = ["SlidingWindowVirtualOutput", "SlidingWindowTuning", "SLIDING_WINDOW_TUNING", "SlidingWindowObserver"]


class SlidingWindowVirtualOutput(Diagram):
    """The open-loop sliding-window virtual-output filter (Combes et al. 2016).

    Inputs ``y`` (the measured output) and ``S`` (the primitive of the probing
    signal, ``-(A0 / 2 pi) cos(2 pi t / eps)``); outputs ``y_avg_hat`` and
    ``yv_hat``::

        y_avg_hat = Z_w[y],   yv_hat = Z_w[(y - y_avg_hat) S] / (eps <S^2>),   w = n eps

    composed of the engine's ``WZOH``, ``Sum``, ``Product`` and ``Gain``
    (inner blocks ``avg``, ``dev``, ``mod``, ``win``, ``scale``).

    On ``y = y_avg + eps S yv`` with constant ``y_avg`` and ``yv``,
    ``y_avg_hat`` is exact once one window is full (``t >= w``: the window
    spans whole periods of ``S``) and ``yv_hat`` once two are (``t >= 2w``: it
    averages ``y - y_avg_hat`` over the previous window). A ramp
    ``yv = yv0 + r t`` comes out as ``yv(t - w/2) + (r eps / 4 pi) sin(4 pi t / eps)``:
    a lag of half a window and a ripple at twice the probing frequency.
    Before ``2w`` the outputs mean nothing.

    Parameters
    ----------
    A0 : float
        Probing amplitude [V], > 0.
    eps : float
        Probing period [s], > 0.
    n : int
        Window length in probing periods, a positive integer; ``n eps`` must be
        a whole number of integration steps.

    Examples
    --------
    >>> sw = SlidingWindowVirtualOutput(A0=1.0, eps=1 / 300, n=5)
    >>> [p.name for p in sw.inputs], [p.name for p in sw.outputs]
    (['y', 'S'], ['y_avg_hat', 'yv_hat'])
    """

    def __init__(self, A0: float, eps: float, n: int) -> None:
        super().__init__()
        who = "SlidingWindowVirtualOutput"
        self.A0 = positive(who, "A0", A0)
        self.eps = positive(who, "eps", eps)
        self.n = positive_int(who, "n", n)
        w = self.n * self.eps
        mean_S2 = probing_mean_square(self.A0)
        self.add("avg", WZOH(w))
        self.add("dev", Sum("+-"))
        self.add("mod", Product(2))
        self.add("win", WZOH(w))
        self.add("scale", Gain(1.0 / (self.eps * mean_S2)))
        self.expose_input("y", "avg.u", "dev.u1")
        self.expose_input("S", "mod.u2")
        self.connect("avg.y", "dev.u2")
        self.connect("dev.y", "mod.u1")
        self.connect("mod.y", "win.u")
        self.connect("win.y", "scale.u")
        self.expose_output("y_avg_hat", "avg.y")
        self.expose_output("yv_hat", "scale.y")

    @property
    def window(self) -> float:
        """The window ``w = n eps`` [s]."""
        return self.n * self.eps


@dataclass(frozen=True)
class SlidingWindowTuning(ProbingTuning):
    """Probing, gains and initial estimates of the sliding-window observer.

    The defaults are the CDC paper's quotes for the 2018 design (``n = 5``,
    ``eps = 1/300``, ``alpha = 0.01``, ``gamma = 50``) and, where it quotes
    nothing, the adaptive observer's simulation values (``A0``, ``gamma_p``,
    ``l``, initial estimates). Where ``alpha`` and ``gamma`` enter is this
    project's reconstruction (``docs/baselines.md``).

    Parameters
    ----------
    A0 : float
        Probing amplitude [V], > 0.
    eps : float
        Probing period [s], > 0.
    n : int
        Window in probing periods, ``w = n eps``.
    alpha : float
        Time constant [s] of the filter ``1 / (alpha s + 1)`` applied to both
        sides of the flux regression, > 0.
    gamma : float
        Rate [1/s] of the normalized gradient ``theta' = gamma (Y_f / phi_f - theta)``, > 0.
    gamma_p : float
        Gain of the KKL momentum observer (Prop. 4), > 0.
    l : float
        Bound of the projection ``yv_hat <= l < 0`` [m].
    R : float, optional
        The resistance the observer assumes [Ohm]; the plant's ``R`` by
        default. Overridable per run as ``"<obs>.pebo.R"``.
    q0 : float
        Initial position guess [m], used to start the filters and the KKL
        state (the window itself has no initial state).
    lam0 : float, optional
        Initial flux estimate [Wb] (``theta_hat(0)``, ``xi(0) = 0``); by
        default ``sqrt(2 k m g)``.
    p0 : float
        Initial momentum estimate [kg m/s].
    start : float, optional
        When the flux adaptation starts [s]; by default ``2 n eps``, when both
        windows are full.

    Examples
    --------
    >>> SLIDING_WINDOW_TUNING.window
    0.016666666666666666
    >>> round(SLIDING_WINDOW_TUNING.lag, 5)
    0.03833
    """

    A0: float = 1.0
    eps: float = 1.0 / 300.0
    n: int = 5
    alpha: float = 0.01
    gamma: float = 50.0
    gamma_p: float = 30.0
    l: float = -5e-4
    R: float | None = None
    q0: float = 0.0
    lam0: float | None = None
    p0: float = 0.0
    start: float | None = None

    FIELDS: ClassVar = {
        **ProbingTuning.FIELDS,
        "alpha": (positive, "s"),
        "gamma": (positive, "1/s"),
        "gamma_p": (positive, "kg/s"),
        "R": (positive, "Ohm"),
    }
    example: ClassVar = "SLIDING_WINDOW_TUNING"

    @property
    def window(self) -> float:
        """The window ``w = n eps`` [s] (the delay ``d`` of the other tunings)."""
        return self.d

    @property
    def lag(self) -> float:
        """How late ``theta_hat`` follows a drifting ``theta`` [s]: ``w / 2 + alpha + 1 / gamma``.

        The half window of ``Z_w``, the filter's ``alpha``, the gradient's
        ``1 / gamma``. A wrong ``R`` makes ``theta = lambda - xi`` drift at
        ``(R_assumed - R) i``, so the flux estimate lags it by
        ``-(R_assumed - R) i lag`` in steady state (``docs/baselines.md``).
        """
        return self.window / 2.0 + self.alpha + 1.0 / self.gamma


#: The 2018 design as the CDC paper quotes it (n = 5, eps = 1/300, alpha = 0.01, gamma = 50).
SLIDING_WINDOW_TUNING = SlidingWindowTuning()


_PROJECT = param_index("project", "l")
_PEBO = param_index("pebo_rate", "R", "k")
_NORMALIZED = param_index("normalized", "l")


def _project(t, u, p, y):
    # yv_hat <= l < 0 (eq. 21)
    y[0] = project_below(u[0], p[_PROJECT.l])


def _pebo_rate(t, u, p, y):
    # xi' = (R / k) y + u and the assumed R itself; u = (u, y)
    R = p[_PEBO.R]
    y[0] = (R / p[_PEBO.k]) * u[1] + u[0]
    y[1] = R


def _regressand(t, u, p, y):
    # Y = Z_w[y] - Z_w[xi] yv_hat = theta yv_hat; u = (y_avg_hat, xi_avg, yv_hat)
    y[0] = u[0] - u[1] * u[2]


def _normalized(t, u, p, y):
    # Y_f / phi_f; phi_f <= l < 0 already (a positive filter of a signal <= l started <= l), projected again for safety
    y[0] = u[0] / project_below(u[1], p[_NORMALIZED.l])


class SlidingWindowObserver(Diagram):
    """The sliding-window observer of Yi, Ortega & Zhang (SCL 2018), as reconstructed here.

    Same ports as :class:`systems.observer.AdaptiveObserver`: inputs ``u``
    (applied voltage, probing included) and ``i`` (measured current); outputs
    ``yv_hat``, ``q_hat``, ``lam_hat``, ``p_hat`` and ``R_hat`` (here the
    constant resistance it assumes), so the two swap in one line.

    * virtual output: :class:`SlidingWindowVirtualOutput` (``sw``) on
      ``y = -k i``, projected to ``yv_hat <= l`` (``yv``);
    * flux: the PEBO ``lam_hat = xi + theta_hat``, ``xi' = (R/k) y + u``
      (``pebo``, ``xi``), ``theta_hat`` from the window-averaged regression
      ``Z_w[y] - Z_w[xi] yv_hat = theta yv_hat`` (``xi_avg``, ``Y``),
      filtered by ``1 / (alpha s + 1)`` (``Yf``, ``phif``) and solved by the
      normalized gradient ``theta' = gamma (Y_f / phi_f - theta)``
      (``ratio``, ``theta``);
    * position ``q_hat = c + yv_hat``; momentum by the KKL observer of
      Prop. 4 (``momentum``).

    ``R`` is the block parameter ``pebo.R`` (``params={"obs.pebo.R": 3.0}``):
    with a wrong ``R`` the PEBO constant ``theta`` drifts and the flux
    estimate lags it by ``-(R_assumed - R) i tuning.lag``.

    Parameters
    ----------
    params : BallParams
        ``m``, ``g``, ``c``, ``k`` are used, and ``R`` unless ``tuning.R`` is set.
    tuning : SlidingWindowTuning

    Examples
    --------
    >>> from blocks.maglev import SIMULATION_PARAMS
    >>> obs = SlidingWindowObserver(SIMULATION_PARAMS)
    >>> [p.name for p in obs.inputs], [p.name for p in obs.outputs]
    (['u', 'i'], ['yv_hat', 'q_hat', 'lam_hat', 'p_hat', 'R_hat'])
    """

    def __init__(self, params: BallParams, tuning: SlidingWindowTuning = SLIDING_WINDOW_TUNING) -> None:
        super().__init__()
        P = check_params("SlidingWindowObserver", params)
        T = check_tuning("SlidingWindowObserver", tuning, SlidingWindowTuning)
        self.params, self.tuning = P, T
        R = P.R if T.R is None else T.R
        yv0 = T.initial_position(P)
        lam0 = T.initial_flux(P)
        a = 1.0 / T.alpha
        self.add("y", Gain(-P.k))
        self.add("probe", ProbingSignal(T.A0, T.eps))
        self.add("sw", SlidingWindowVirtualOutput(T.A0, T.eps, T.n))
        self.add("yv", Function(_project, params=T.declared("l"), param_index=_PROJECT))
        pebo_params = {"R": Param(R, positive, unit="Ohm"), **P.declared("k")}
        pebo = Function(
            _pebo_rate, inputs={"u": 1, "y": 1}, outputs={"rate": 1, "R": 1}, params=pebo_params, param_index=_PEBO
        )
        self.add("pebo", pebo)
        self.add("xi", Integrator(0.0))
        self.add("xi_avg", WZOH(T.window))
        self.add("Y", Function(_regressand, inputs={"y_avg": 1, "xi_avg": 1, "yv": 1}))
        # The filters start at rest at the initial estimates (Y_f / phi_f = lam0 at t = 0).
        self.add("Yf", LowPass(a, x0=lam0 * yv0))
        self.add("phif", LowPass(a, x0=yv0))
        self.add(
            "ratio", Function(_normalized, inputs={"Y": 1, "phi": 1}, params=T.declared("l"), param_index=_NORMALIZED)
        )
        self.add("one", Constant(1.0))
        self.add("theta", GradientEstimator(T.gamma, lam0, start=T.t_start))
        self.add("lam", Sum("++"))
        self.add("momentum", KKLMomentumObserver(P, T.gamma_p, z0=T.p0 - T.gamma_p * yv0))
        self.add("q_hat", position_estimate(P))

        self.expose_input("u", "pebo.u")
        self.expose_input("i", "y.u")
        self.connect("y.y", "sw.y", "pebo.y")
        self.connect("probe.S", "sw.S")
        self.connect("sw.yv_hat", "yv.u")
        self.connect("yv.y", "Y.yv", "phif.u", "momentum.yv_hat", "q_hat.u")
        self.connect("pebo.rate", "xi.u")
        self.connect("xi.y", "xi_avg.u", "lam.u1")
        self.connect("sw.y_avg_hat", "Y.y_avg")
        self.connect("xi_avg.y", "Y.xi_avg")
        self.connect("Y.y", "Yf.u")
        self.connect("Yf.y", "ratio.Y")
        self.connect("phif.y", "ratio.phi")
        self.connect("ratio.y", "theta.Y")
        self.connect("one.y", "theta.phi")
        self.connect("theta.theta", "lam.u2")
        self.connect("lam.y", "momentum.lam_hat")
        self.expose_output("yv_hat", "yv.y")
        self.expose_output("q_hat", "q_hat.y")
        self.expose_output("lam_hat", "lam.y")
        self.expose_output("p_hat", "momentum.p_hat")
        self.expose_output("R_hat", "pebo.R")
