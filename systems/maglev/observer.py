"""The adaptive observer of Props. 1-4 as a diagram of blocks, and its tuning.

::

    i --[-k]--> y --+--[H_d]----(+)--> Y --[gradient, gamma]--> theta2 --[/eps, <= l]--> yv_hat
                    +--[Z_2d]---(-)         phi = S(t - d)
                    +--[/ yv_hat]--> lam_alg --[a/(s+a)]--> v2 ---+
                    +--[1/k]--[a/(s+a)]--> phiR                    +--> Y_R --[gradient, gamma_R]--> R_hat
    u -----------------------------[a/(s+a)]--> v1 ----------------+
    (u, y, yv_hat, R_hat) --[flux observer, Prop. 3]--> lam_hat
    (lam_hat, yv_hat) --[KKL, Prop. 4 | Luenberger, Remark]--> p_hat,    q_hat = c + yv_hat

Inputs are what a rig measures: the applied voltage ``u`` (probing included)
and the current ``i``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from blocks import WZOH, Constant, Delay, Function, Gain, GradientEstimator, LowPass, ProbingSignal, Sum, param_index
from blocks.maglev import (
    AlgebraicFlux,
    BallParams,
    FluxObserver,
    KKLMomentumObserver,
    LuenbergerMomentumObserver,
    VirtualOutput,
)
from blocks.maglev.plant import check_params
from blocks.validate import finite, positive

from ..diagram import Diagram
from .tuning import MIN_STEPS_PER_PERIOD, ProbingTuning, check_tuning

__all__ = [
    "ObserverTuning",
    "SIMULATION_TUNING",
    "EXPERIMENT_TUNING",
    "AdaptiveObserver",
    "MIN_STEPS_PER_PERIOD",
    "HISTORIES",
    "initial_estimates",
    "add_regressand",
    "add_lemma1",
    "add_virtual_output",
    "position_estimate",
]


#: What the delay lines of ``Y`` hold before ``t = 0`` (:attr:`ObserverTuning.history`).
HISTORIES = ("zero", "rest")


@dataclass(frozen=True)
class ObserverTuning(ProbingTuning):
    """Gains, probing and initial estimates of the adaptive observer.

    Parameters
    ----------
    A0 : float
        Probing amplitude [V], > 0.
    eps : float
        Probing period [s], > 0.
    n : int
        Delay in probing periods, ``d = n eps`` (Lemma 1), a positive integer.
    a : float
        Pole of the resistance filters ``a / (s + a)`` (eq. 24), > 0.
    gamma, gamma_R, gamma_lambda, gamma_p : float
        Gains of eqs. 18, 23, 31 and 33, > 0.
    l : float
        Bound of the projection ``yv_hat <= l < 0`` (eq. 21) [m].
    q0 : float
        Initial position estimate [m]: ``theta2_hat(0) = eps (q0 - c)``
        (projected). The default 0 is the start position of Section VI.
    R0 : float
        Initial resistance estimate [Ohm].
    lam0 : float, optional
        Initial flux estimate [Wb]; by default the levitation flux
        ``sqrt(2 k m g)``, known from ``m``, ``g``, ``k``.
    p0 : float
        Initial momentum estimate [kg m/s] (0: at rest).
    start : float, optional
        Time [s] the virtual-output adaptation starts; by default ``2d``, when
        the delay lines of ``Y`` are full.
    history : {"zero", "rest"}
        What the delay lines of ``Y = H_d[y] - Z_2d[y]`` hold before ``t = 0``
        (their ``initial``): zeros, or ``"rest"``, the constant history
        ``y0 = lam0 min(q0 - c, l)``, the output of a plant resting at the
        initial estimates. With ``"rest"`` ``Y`` is as small from ``t = 0`` as
        once the lines are full, but until ``d`` it lacks the probing's
        ``S(t - d) theta2`` (a constant history has none) and so reads
        ``theta2 = 0``: adapting from ``t = 0`` still throws ``theta2_hat`` off,
        while ``start = d`` is then as good as the default ``2d``
        (docs/paper.md, "Start of the adaptation"). ``start`` keeps its
        default ``2d`` either way.
    momentum : {"kkl", "luenberger"}
        The momentum observer: Prop. 4 or the Remark after it.
    c1, c2 : float, optional
        Luenberger gains; by default the double pole ``-gamma_p / m`` of the
        KKL error, ``c1 = 2 gamma_p / m``, ``c2 = gamma_p^2 / m`` (needs ``m``,
        so resolved by :meth:`luenberger_gains`).

    Examples
    --------
    >>> SIMULATION_TUNING.d
    0.03333333333333333
    >>> SIMULATION_TUNING.suggest_dt(1e-3)
    0.0001666666666666667
    """

    A0: float
    eps: float
    n: int
    a: float
    gamma: float
    gamma_R: float
    gamma_lambda: float
    gamma_p: float
    l: float = -5e-4
    q0: float = 0.0
    R0: float = 1.0
    lam0: float | None = None
    p0: float = 0.0
    start: float | None = None
    momentum: str = "kkl"
    c1: float | None = field(default=None)
    c2: float | None = field(default=None)
    history: str = "zero"

    FIELDS: ClassVar = {
        **ProbingTuning.FIELDS,
        "a": (positive, "1/s"),
        "gamma": (positive, None),
        "gamma_R": (positive, None),
        "gamma_lambda": (positive, None),
        "gamma_p": (positive, "kg/s"),
        "R0": (finite, "Ohm"),
        "c1": (positive, "1/s"),
        "c2": (positive, None),
    }
    example: ClassVar = "SIMULATION_TUNING"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.momentum not in ("kkl", "luenberger"):
            raise ValueError(f"ObserverTuning: momentum must be 'kkl' or 'luenberger', got {self.momentum!r}")
        if self.history not in HISTORIES:
            raise ValueError(f"ObserverTuning: history must be 'zero' or 'rest', got {self.history!r}")

    def luenberger_gains(self, m: float) -> tuple[float, float]:
        """``(c1, c2)``, the given ones or the KKL-matched defaults for mass ``m``."""
        c1 = self.c1 if self.c1 is not None else 2.0 * self.gamma_p / m
        c2 = self.c2 if self.c2 is not None else self.gamma_p**2 / m
        return c1, c2


#: Section VI-A (simulations). Initial estimates are this project's choice (docs/paper.md).
SIMULATION_TUNING = ObserverTuning(
    A0=1.0, eps=1 / 300, n=10, a=500.0, gamma=3.89e3, gamma_R=500.0, gamma_lambda=8000.0, gamma_p=30.0
)
#: Section VI-C (the rig).
EXPERIMENT_TUNING = ObserverTuning(
    A0=1.5, eps=0.03, n=10, a=10.0, gamma=360.0, gamma_R=50.0, gamma_lambda=8e3, gamma_p=20.0
)


_RESISTANCE = param_index("resistance_output", "a")
_POSITION = param_index("position", "c")


def _resistance_output(t, u, p, y):
    # Y_R = -v1 + a lam_alg - a v2 (eq. 24), u = (v1, lam_alg, v2)
    y[0] = -u[0] + p[_RESISTANCE.a] * (u[1] - u[2])


def _position(t, u, p, y):
    # q_hat = c + yv_hat (eq. 32)
    y[0] = p[_POSITION.c] + u[0]


def position_estimate(params: BallParams) -> Function:
    """The block ``q_hat = c + yv_hat`` (eq. 32): input ``u`` (``yv_hat``), output ``y``, parameter ``c`` [m].

    Examples
    --------
    >>> from blocks.maglev import SIMULATION_PARAMS
    >>> position_estimate(SIMULATION_PARAMS).evaluate(0.0, u=[-0.002])[0].tolist()
    [0.003]
    """
    return Function(_position, params=params.declared("c"), param_index=_POSITION)


def initial_estimates(params: BallParams, tuning: ProbingTuning) -> dict[str, float]:
    """The observer's initial state, shared by the composed and the Prop. 5 observer.

    ``theta2 = eps yv0`` with ``yv0 = min(q0 - c, l)``; the filters start at
    rest at the initial estimates (``v1 = R0 i0``, ``v2 = lam0``,
    ``phiR = -i0``, ``i0 = -lam0 yv0 / k``), so that the resistance regression
    ``Y_R = phiR R_hat`` holds at ``t = 0`` instead of kicking ``R_hat`` with
    the filters' own start-up; ``z = p0 - gamma_p yv0`` so that
    ``p_hat(0) = p0``. ``y = lam0 yv0 = -k i0`` is the output of a plant at
    rest there, the constant history of ``ObserverTuning(history="rest")``.

    Examples
    --------
    >>> from blocks.maglev import SIMULATION_PARAMS
    >>> x = initial_estimates(SIMULATION_PARAMS, SIMULATION_TUNING)
    >>> round(x["theta2"] / SIMULATION_TUNING.eps, 6)
    -0.005
    """
    P, T = params, tuning
    yv0 = T.initial_position(P)
    lam0 = T.initial_flux(P)
    i0 = -lam0 * yv0 / P.k
    return {
        "theta2": T.eps * yv0,
        "yv": yv0,
        "v1": T.R0 * i0,
        "v2": lam0,
        "phiR": -i0,
        "R": T.R0,
        "lam": lam0,
        "z": T.p0 - T.gamma_p * yv0,
        "p": T.p0,
        "y": lam0 * yv0,
    }


def add_regressand(diagram: Diagram, params: BallParams, tuning: ObserverTuning) -> None:
    """Add ``y = -k i`` and Lemma 1's ``Y = H_d[y] - Z_2d[y]`` to ``diagram``.

    Blocks ``y`` (Gain), ``delay`` (Delay), ``wzoh`` (WZOH) and ``Y`` (Sum);
    the caller feeds ``y.u`` with the current and reads ``y.y``, ``Y.y``.
    With ``tuning.history == "rest"`` the delay lines start from the constant
    history ``y0`` (:func:`initial_estimates`): both operators map a constant
    to itself, so that ``Y`` is Lemma 1's pair, started from zero, applied to
    ``y - y0``, which blocks ``y_rest`` (Constant ``y0``) and ``y_dev`` (Sum)
    feed it. A tuning without ``history`` (``SensorlessTuning``) starts from
    zero.

    Examples
    --------
    >>> from blocks.maglev import SIMULATION_PARAMS
    >>> d = Diagram()
    >>> add_regressand(d, SIMULATION_PARAMS, SIMULATION_TUNING.with_(history="rest"))
    >>> sorted(d.blocks)
    ['Y', 'delay', 'wzoh', 'y', 'y_dev', 'y_rest']
    """
    diagram.add("y", Gain(-params.k))
    source = "y.y"
    if getattr(tuning, "history", "zero") == "rest":
        diagram.add("y_rest", Constant(initial_estimates(params, tuning)["y"]))
        diagram.add("y_dev", Sum("+-"))
        diagram.connect("y.y", "y_dev.u1")
        diagram.connect("y_rest.y", "y_dev.u2")
        source = "y_dev.y"
    add_lemma1(diagram, tuning.d, source, ("delay", "wzoh", "Y"))


def add_lemma1(diagram: Diagram, d: float, source: str, names: tuple[str, str, str]) -> None:
    """Add Lemma 1's ``H_d[v] - Z_2d[v]`` of the signal ``source`` to ``diagram``.

    Blocks ``names = (delay, wzoh, difference)``: a ``Delay(d)``, a
    ``WZOH(2 d)`` and a ``Sum("+-")``, added in that order; the difference's
    output ``names[2] + ".y"`` is the result.
    """
    delay, wzoh, diff = names
    diagram.add(delay, Delay(d))
    diagram.add(wzoh, WZOH(2.0 * d))
    diagram.add(diff, Sum("+-"))
    diagram.connect(source, f"{delay}.u", f"{wzoh}.u")
    diagram.connect(f"{delay}.y", f"{diff}.u1")
    diagram.connect(f"{wzoh}.y", f"{diff}.u2")


def add_virtual_output(diagram: Diagram, tuning: ObserverTuning, theta0: float, phi: str) -> None:
    """Add Prop. 1's gradient estimator ``theta2`` of ``Y.y`` on the regressor ``phi`` and ``yv = theta2 / eps``.

    Blocks ``theta2`` (GradientEstimator, from ``theta0``) and ``yv``
    (VirtualOutput, output ``yv.yv_hat``); ``Y`` must be in ``diagram``
    (:func:`add_regressand`).
    """
    T = tuning
    diagram.add("theta2", GradientEstimator(T.gamma, theta0, start=T.t_start))
    diagram.add("yv", VirtualOutput(T.eps, T.l))
    diagram.connect("Y.y", "theta2.Y")
    diagram.connect(phi, "theta2.phi")
    diagram.connect("theta2.theta", "yv.theta2")


class AdaptiveObserver(Diagram):
    """The adaptive observer of Props. 1-4, composed of blocks.

    Inputs ``u`` (applied voltage, probing included) and ``i`` (measured
    current); outputs ``yv_hat``, ``q_hat``, ``lam_hat``, ``p_hat``, ``R_hat``.
    Inside (addresses relative to this diagram): ``y.y`` (``-k i``),
    ``Y.y`` (Lemma 1's regressand), ``probe.S`` (``S(t - d)``),
    ``theta2.theta``, ``lam_alg.lam_alg`` (eq. 30), ``v1.y``, ``v2.y``,
    ``phiR.y``, ``YR.y``; the momentum block is ``momentum``.

    Parameters
    ----------
    params : BallParams
        The observer uses ``m``, ``g``, ``c``, ``k``; never ``R``.
    tuning : ObserverTuning

    Examples
    --------
    >>> from blocks.maglev import SIMULATION_PARAMS
    >>> obs = AdaptiveObserver(SIMULATION_PARAMS, SIMULATION_TUNING)
    >>> [p.name for p in obs.outputs]
    ['yv_hat', 'q_hat', 'lam_hat', 'p_hat', 'R_hat']
    """

    def __init__(self, params: BallParams, tuning: ObserverTuning = SIMULATION_TUNING) -> None:
        super().__init__()
        P = check_params("AdaptiveObserver", params)
        T = check_tuning("AdaptiveObserver", tuning, ObserverTuning)
        self.params, self.tuning = P, T
        x0 = initial_estimates(P, T)
        add_regressand(self, P, T)
        self.add("probe", ProbingSignal(T.A0, T.eps, delay=T.d))
        add_virtual_output(self, T, x0["theta2"], "probe.S")
        self.add("lam_alg", AlgebraicFlux(T.l))
        self.add("v1", LowPass(T.a, x0=x0["v1"]))
        self.add("v2", LowPass(T.a, x0=x0["v2"]))
        self.add("y_k", Gain(1.0 / P.k))
        self.add("phiR", LowPass(T.a, x0=x0["phiR"]))
        YR = Function(
            _resistance_output, inputs={"v1": 1, "lam_alg": 1, "v2": 1}, params=T.declared("a"), param_index=_RESISTANCE
        )
        self.add("YR", YR)
        self.add("R", GradientEstimator(T.gamma_R, x0["R"]))
        self.add("flux", FluxObserver(P, T.gamma_lambda, x0["lam"]))
        if T.momentum == "kkl":
            self.add("momentum", KKLMomentumObserver(P, T.gamma_p, z0=x0["z"]))
        else:
            c1, c2 = T.luenberger_gains(P.m)
            self.add("momentum", LuenbergerMomentumObserver(P, c1, c2, z0=(x0["yv"], x0["p"])))
        self.add("q_hat", position_estimate(P))

        self.expose_input("u", "v1.u", "flux.u")
        self.expose_input("i", "y.u")
        self.connect("y.y", "lam_alg.y", "y_k.u", "flux.y")
        self.connect("yv.yv_hat", "lam_alg.yv_hat", "flux.yv_hat", "momentum.yv_hat", "q_hat.u")
        self.connect("lam_alg.lam_alg", "v2.u", "YR.lam_alg")
        self.connect("v1.y", "YR.v1")
        self.connect("v2.y", "YR.v2")
        self.connect("y_k.y", "phiR.u")
        self.connect("YR.y", "R.Y")
        self.connect("phiR.y", "R.phi")
        self.connect("R.theta", "flux.R_hat")
        self.connect("flux.lam_hat", "momentum.lam_hat")
        self.expose_output("yv_hat", "yv.yv_hat")
        self.expose_output("q_hat", "q_hat.y")
        self.expose_output("lam_hat", "flux.lam_hat")
        self.expose_output("p_hat", "momentum.p_hat")
        self.expose_output("R_hat", "R.theta")
