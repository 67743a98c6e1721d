"""The flux-based sensorless observer (docs/sensorless.md) as a diagram of blocks, and its tuning.

::

    i --[-k]--> y --+
    S(t) -----------+--[FluxPosition]--> x2f --+--[H_d]--(+)--[x lam_a]--> E --[gradient]--> e
                    |    lam_hat --^           +--[Z_2d]-(-)          S(t - d) --^           |
                    |                                          (e, lam_hat, x2f) --[lt]--> lt
    u ---------> [AdaptiveFlux] <-- L(t) lt, rho(t) lt <--[ScheduledGain x2]-------------------+
                  lam_hat, R_hat
    (lam_a, x2f) --[KKL, force eps^2 <S^2> / 2k]--> p_hat --[1000 / (s + 1000)]--> p_f
    q_hat = c + x2f

Same ports as :class:`systems.observer.AdaptiveObserver` (inputs ``u``, ``i``;
outputs ``yv_hat``, ``q_hat``, ``lam_hat``, ``p_hat``, ``R_hat``), plus
``lam_a`` and ``p_f`` (what the controller uses) and ``lt`` (the flux-error
signal).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from blocks import Gain, GradientEstimator, LowPass, ProbingSignal, Product, ScheduledGain
from blocks.maglev import AdaptiveFlux, BallParams, FluxErrorGain, FluxPosition, KKLMomentumObserver, ripple_correction
from blocks.maglev.plant import check_params
from blocks.validate import finite, positive

from ..diagram import Diagram
from .observer import add_lemma1, add_regressand, add_virtual_output, initial_estimates, position_estimate
from .tuning import ProbingTuning, check_tuning

__all__ = ["SensorlessTuning", "SENSORLESS_TUNING", "SensorlessObserver", "POSITIONS"]

#: Where the position comes from: flux and current (``x2f``), or demodulating ``y`` (Prop. 1).
POSITIONS = ("flux", "demod")


@dataclass(frozen=True)
class SensorlessTuning(ProbingTuning):
    """Probing, gains and initial estimates of :class:`SensorlessObserver`.

    Parameters
    ----------
    A0 : float
        Probing amplitude [V], > 0.
    eps : float
        Probing period [s], > 0.
    n : int
        Delay in probing periods, ``d = n eps``; the window is ``2d``.
    rate : float
        ``gamma <S^2>`` [1/s]: the mean convergence rate of the flux-error
        gradient estimator (``gamma = rate / <S^2>``), > 0.
    L0, L1 : float
        Flux-observer gain at ``t = 0`` and in the end, > 0.
    tau : float
        Time constant of the gain schedule [s], > 0.
    i_star : float
        Current [A] the resistance gain is scaled for:
        ``rho = L^2 / (4 i_star^2)`` puts the flux/resistance error pair at the
        double pole ``-L / 2``.
    gamma_p : float
        KKL gain (Prop. 4), > 0.
    a_pf : float
        Pole of the momentum filter ``p_f`` [1/s], > 0.
    l : float
        Projection bound of ``x2f`` [m], < 0.
    q0, R0, p0 : float
        Initial position [m] (for the KKL start), resistance [Ohm], momentum.
    lam0 : float, optional
        Initial flux estimate [Wb]; the levitation flux by default.
    start : float, optional
        When the flux-error estimator starts adapting [s]; ``2d`` by default.
    ripple : bool
        Apply the ripple correction ``db`` (False: ``db = 0``, an ablation).
    schedule : bool
        Schedule the gains (False: the final ``L1``, ``rho1`` throughout).
    position : {"flux", "demod"}
        ``"demod"`` (an ablation) takes the position the controller and the
        momentum observer see from Prop. 1's demodulation of ``y`` instead
        of ``x2f``; the flux error still comes from ``x2f``.

    Examples
    --------
    >>> T = SENSORLESS_TUNING
    >>> round(T.gamma, 3), T.d, round(T.rho0, 1), round(T.rho1, 3)
    (315.827, 0.01, 15625.0, 39.062)
    """

    A0: float = 5.0
    eps: float = 0.01
    n: int = 1
    rate: float = 100.0
    L0: float = 20.0
    L1: float = 1.0
    tau: float = 0.5
    i_star: float = 0.08
    gamma_p: float = 30.0
    a_pf: float = 1000.0
    l: float = -5e-4
    q0: float = 0.0
    R0: float = 2.0
    lam0: float | None = None
    p0: float = 0.0
    start: float | None = None
    ripple: bool = True
    schedule: bool = True
    position: str = "flux"

    FIELDS: ClassVar = {
        **ProbingTuning.FIELDS,
        "lam0": (positive, "Wb"),
        "rate": (positive, "1/s"),
        "L0": (positive, "1/s"),
        "L1": (positive, "1/s"),
        "tau": (positive, "s"),
        "i_star": (positive, "A"),
        "gamma_p": (positive, "kg/s"),
        "a_pf": (positive, "1/s"),
        "R0": (finite, "Ohm"),
    }
    example: ClassVar = "SENSORLESS_TUNING"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.position not in POSITIONS:
            raise ValueError(f"SensorlessTuning: position must be one of {POSITIONS}, got {self.position!r}")

    @property
    def gamma(self) -> float:
        """Gain of the flux-error gradient estimator, ``rate / <S^2>``."""
        return self.rate / self.mean_S2

    @property
    def L_initial(self) -> float:
        """The flux gain at ``t = 0``: ``L0``, or ``L1`` when not scheduled."""
        return self.L0 if self.schedule else self.L1

    @property
    def rho0(self) -> float:
        """Initial resistance gain ``L_initial^2 / (4 i_star^2)``."""
        return self.L_initial**2 / (4.0 * self.i_star**2)

    @property
    def rho1(self) -> float:
        """Final resistance gain ``L1^2 / (4 i_star^2)``."""
        return self.L1**2 / (4.0 * self.i_star**2)

    def db(self, g: float) -> float:
        """The ripple correction ``g eps^2 / (2 pi^2)`` (0 with ``ripple=False``)."""
        return ripple_correction(g, self.eps) if self.ripple else 0.0

    def force(self, k: float) -> float:
        """The probing's mean extra force ``eps^2 <S^2> / (2k)`` [N] for the momentum observer."""
        return self.eps**2 * self.mean_S2 / (2.0 * k)


#: The scheme of docs/sensorless.md: A0 = 5 V, eps = 1/100 s, d = eps, gains as designed there.
SENSORLESS_TUNING = SensorlessTuning()


class SensorlessObserver(Diagram):
    """Flux-based position, demodulated flux error, adaptive flux and resistance, KKL momentum.

    Inputs ``u`` (applied voltage, probing included) and ``i`` (measured
    current). Outputs ``yv_hat`` (= ``x2f``, or the demodulated virtual output
    with ``position="demod"``), ``q_hat = c + yv_hat``, ``lam_hat`` (the flux
    with its probing ripple), ``lam_a`` (without it), ``p_hat``, ``p_f``,
    ``R_hat`` and ``lt`` (the estimated flux error ``lam_hat - lambda``,
    delayed by ``d``). Inside: ``pos.x2f``, ``E.y`` (the error regressand),
    ``e.theta``, ``flux.lam_hat``, ``flux.R_hat``.

    Parameters
    ----------
    params : BallParams
        The model: ``m``, ``g``, ``c``, ``k`` are used, never ``R``.
    tuning : SensorlessTuning

    Examples
    --------
    >>> from blocks.maglev import SIMULATION_PARAMS
    >>> obs = SensorlessObserver(SIMULATION_PARAMS)
    >>> [p.name for p in obs.outputs]
    ['yv_hat', 'q_hat', 'lam_hat', 'p_hat', 'R_hat', 'lam_a', 'p_f', 'lt']
    """

    def __init__(self, params: BallParams, tuning: SensorlessTuning = SENSORLESS_TUNING) -> None:
        super().__init__()
        P = check_params("SensorlessObserver", params)
        T = check_tuning("SensorlessObserver", tuning, SensorlessTuning)
        self.params, self.tuning = P, T
        x0 = initial_estimates(P, T)  # the same start rules as the adaptive observer's
        self.add("probe", ProbingSignal(T.A0, T.eps))
        self.add("probe_d", ProbingSignal(T.A0, T.eps, delay=T.d))
        if T.position == "demod":
            add_regressand(self, P, T)  # y, delay, wzoh, Y
            add_virtual_output(self, T, x0["theta2"], "probe_d.S")
            position = "yv.yv_hat"
        else:
            self.add("y", Gain(-P.k))
            position = "pos.x2f"
        self.add("pos", FluxPosition(T.eps, T.db(P.g), T.l))
        add_lemma1(self, T.d, "pos.x2f", ("x_delay", "x_wzoh", "dX"))  # the flux error's ripple
        self.add("E", Product(2))
        self.add("e", GradientEstimator(T.gamma, 0.0, start=T.t_start))
        self.add("lt", FluxErrorGain(T.eps, T.l))
        self.add("Llt", ScheduledGain(T.L_initial, T.L1, T.tau))
        self.add("rlt", ScheduledGain(T.rho0, T.rho1, T.tau))
        self.add("flux", AdaptiveFlux(P, x0["lam"], x0["R"]))
        self.add("momentum", KKLMomentumObserver(P, T.gamma_p, z0=x0["z"], force=T.force(P.k)))
        self.add("pf", LowPass(T.a_pf, x0=T.p0))
        self.add("q_hat", position_estimate(P))

        self.expose_input("u", "flux.u")
        self.expose_input("i", "y.u")
        self.connect("y.y", "pos.y", "flux.y")
        self.connect("flux.lam_hat", "pos.lam_hat", "lt.lam_hat")
        self.connect("probe.S", "pos.S")
        self.connect("pos.x2f", "lt.x2f")
        self.connect("pos.lam_a", "E.u1", "momentum.lam_hat")
        self.connect("dX.y", "E.u2")
        self.connect("E.y", "e.Y")
        self.connect("probe_d.S", "e.phi")
        self.connect("e.theta", "lt.e")
        self.connect("lt.lt", "Llt.u", "rlt.u")
        self.connect("Llt.y", "flux.Llt")
        self.connect("rlt.y", "flux.rlt")
        self.connect(position, "momentum.yv_hat", "q_hat.u")
        self.connect("momentum.p_hat", "pf.u")
        self.expose_output("yv_hat", position)
        self.expose_output("q_hat", "q_hat.y")
        self.expose_output("lam_hat", "flux.lam_hat")
        self.expose_output("p_hat", "momentum.p_hat")
        self.expose_output("R_hat", "flux.R_hat")
        self.expose_output("lam_a", "pos.lam_a")
        self.expose_output("p_f", "pf.y")
        self.expose_output("lt", "lt.lt")

    def check_dt(self, dt: float) -> None:
        """The tuning's check: 20 steps per probing period, ``d`` and ``2d`` whole steps."""
        self.tuning.check_dt(dt)
