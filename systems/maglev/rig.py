"""The rig of Section VI-C in simulation: its sensors, its loop, and the flux scheme retuned for its column.

The paper's rig measures the position and the coil current; the paper gives
no figure for either sensor. :data:`RIG_SENSORS` is this project's choice
(docs/rig.md says why each value):

- current: uniform noise of +-3 mA (the only noise figure of the paper,
  Section VI-A) and a 12-bit ADC over +-2.5 A (quantum 1.22 mA);
- position: a 12-bit ADC over 10 mm (quantum 2.44 um) and uniform noise of
  +-2.5 um, about one quantum (a sensor whose noise the ADC's resolution
  was chosen for);
- both drawn at the 1 kHz rate of the ADC (the noise held for 1 ms);
- the momentum the backstepping law needs: the measured position through
  ``m a_v s / (s + a_v)``, ``a_v = 2 / T = 2000`` 1/s, the lag ``T / 2`` of
  a backward difference at the ADC period ``T = 1 ms``.

:func:`rig_loop` is :func:`systems.maglev.loops.experiment_loop` on those
measurements, with the sliding-window observer of the 2018 design beside the
adaptive one (the paper's ``q_hat^*``).

:func:`rig_sensorless_tuning` carries the flux scheme of docs/sensorless.md
to the experiment column by the rules it was derived with: ``i_star`` the
equilibrium current (``rho = L^2 / (4 i_star^2)``), the ripple correction and
the probing's force from ``eps`` (computed by :class:`SensorlessTuning`), the
controller gains placed on the model's averaged plant
(:func:`systems.maglev.sensorless_loop.integral_gains`); with ``scaled=True``
every rate fixed against the probing (the estimator's ``gamma <S^2>``, the
KKL pole ``gamma_p / m``, the ``p_f`` pole, the controller's poles) is also
scaled by ``eps_ref / eps``, so that the design keeps its place against
the probing frequency.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from blocks import Block, CurrentSensor, TransferFunction
from blocks.maglev import BACKSTEPPING_GAINS, EXPERIMENT_PARAMS, SIMULATION_PARAMS, BacksteppingIntegral, BallParams
from blocks.maglev.plant import check_params
from blocks.validate import nonnegative, positive

from .loops import ClosedLoop, override_gains
from .observer import EXPERIMENT_TUNING, ObserverTuning
from .sensorless import SENSORLESS_TUNING, SensorlessTuning
from .sensorless_loop import POLES
from .sliding_window import SlidingWindowObserver, SlidingWindowTuning
from .tuning import check_tuning

__all__ = [
    "RigSensors",
    "RIG_SENSORS",
    "POSITION_SEED_OFFSET",
    "rig_loop",
    "rig_sensorless_tuning",
    "rig_poles",
    "ripple_amplitude",
]

#: The position sensor's noise stream is ``seed + POSITION_SEED_OFFSET`` (independent of the current's).
POSITION_SEED_OFFSET = 1_000_003


@dataclass(frozen=True)
class RigSensors:
    """The rig's measurements: noise half-widths, ADC quanta and rate, the velocity filter.

    Parameters
    ----------
    i_noise : float
        Half-width of the uniform current noise [A], >= 0.
    i_quantum : float
        Current ADC quantum [A], >= 0 (0: none).
    q_noise : float
        Half-width of the uniform position noise [m], >= 0.
    q_quantum : float
        Position ADC quantum [m], >= 0.
    period : float
        Seconds each noise sample is held (the ADC period), > 0.
    a_v : float
        Pole of the filtered derivative that gives the momentum from the
        measured position [1/s], > 0.

    Examples
    --------
    >>> round(RIG_SENSORS.i_quantum * 1e3, 3), round(RIG_SENSORS.q_quantum * 1e6, 3), RIG_SENSORS.a_v
    (1.221, 2.441, 2000.0)
    """

    i_noise: float = 0.003
    i_quantum: float = 5.0 / 4096
    q_noise: float = 2.5e-6
    q_quantum: float = 0.01 / 4096
    period: float = 1e-3
    a_v: float = 2000.0

    def __post_init__(self) -> None:
        for name in ("i_noise", "i_quantum", "q_noise", "q_quantum"):
            nonnegative("RigSensors", name, getattr(self, name))
        positive("RigSensors", "period", self.period)
        positive("RigSensors", "a_v", self.a_v)

    def quiet(self) -> RigSensors:
        """The same rig with ideal sensors (no noise, no quantization): for noise-free references."""
        return RigSensors(0.0, 0.0, 0.0, 0.0, self.period, self.a_v)


#: This project's rig sensors (module docstring; docs/rig.md).
RIG_SENSORS = RigSensors()


def rig_loop(
    *,
    sensors: RigSensors = RIG_SENSORS,
    seed: int = 0,
    params: BallParams = EXPERIMENT_PARAMS,
    tuning: ObserverTuning = EXPERIMENT_TUNING,
    reference: Block | None = None,
    gains: Mapping[str, float] | None = None,
    sliding_window: bool = True,
    x0=None,
) -> ClosedLoop:
    """The rig's loop: backstepping + integral on the measured position, the observers alongside.

    The controller reads ``q_meas`` (the position sensor) and ``p_meas``
    (its filtered derivative times ``m``); the adaptive observer ``obs``
    (and, with ``sliding_window``, the 2018 design ``sw`` at the same probing)
    reads the applied voltage and ``i_meas``. Signals as in
    :func:`systems.maglev.loops.experiment_loop`, plus ``q_meas``, ``p_meas``
    and ``sw.q_hat``.

    Parameters
    ----------
    sensors : RigSensors
    seed : int
        The current noise's stream; the position's is ``seed + POSITION_SEED_OFFSET``.
    params : BallParams
    tuning : ObserverTuning
        The paper's rig tuning by default.
    reference : Block, optional
        :func:`systems.maglev.loops.pulse_reference` by default.
    gains : mapping, optional
        ``Ki``, ``gamma1``, ``gamma2`` (:data:`blocks.maglev.BACKSTEPPING_GAINS` by default).
    sliding_window : bool
        Run the sliding-window observer beside (``n = 5``, the rig's ``A0``, ``eps``, ``gamma_p``).
    x0 : (lambda0, q0, p0), optional

    Returns
    -------
    ClosedLoop

    Examples
    --------
    >>> loop = rig_loop()
    >>> loop.observers, loop.tuning.eps
    (['obs', 'sw'], 0.03)
    """
    P = check_params("rig_loop", params)
    T = check_tuning("rig_loop", tuning, ObserverTuning)
    if not isinstance(sensors, RigSensors):
        raise TypeError(f"rig_loop: sensors must be a RigSensors (e.g. RIG_SENSORS), got {type(sensors).__name__}")
    g = override_gains("rig_loop", BACKSTEPPING_GAINS, gains)
    S = sensors
    loop = ClosedLoop(P, T, "rig")
    loop.add("ctrl", BacksteppingIntegral(P, g["Ki"], g["gamma1"], g["gamma2"]))
    loop.assemble(x0=x0, noise=S.i_noise, seed=seed, quantum=S.i_quantum, noise_period=S.period, reference=reference)
    loop.add("q_sensor", CurrentSensor(S.q_noise, seed + POSITION_SEED_OFFSET, S.q_quantum, S.period))
    loop.add("velocity", TransferFunction([P.m * S.a_v, 0.0], [1.0, S.a_v]))
    loop.connect("ball.q", "q_sensor.i")
    loop.connect("q_sensor.i_meas", "velocity.u", "ctrl.q")
    loop.connect("velocity.y", "ctrl.p")
    loop.connect("ctrl.u", "u.u1")
    loop.connect(loop.exposed_outputs["q_ref"], "ctrl.q_ref")
    loop.expose_output("q_meas", "q_sensor.i_meas")
    loop.expose_output("p_meas", "velocity.y")
    if sliding_window:
        sw = SlidingWindowTuning(A0=T.A0, eps=T.eps, gamma_p=T.gamma_p)
        loop.add_observer("sw", SlidingWindowObserver(P, sw))
    return loop


def rig_poles(eps: float, eps_ref: float = SENSORLESS_TUNING.eps, scaled: bool = True) -> tuple[float, ...]:
    """The averaged state-feedback poles of the scheme at probing period ``eps``: :data:`POLES`, times
    ``eps_ref / eps`` when ``scaled``.

    Examples
    --------
    >>> [round(p, 3) for p in rig_poles(0.03)]
    [-20.0, -20.0, -20.0, -13.333]
    """
    positive("rig_poles", "eps", eps)
    f = eps_ref / eps if scaled else 1.0
    return tuple(p * f for p in POLES)


def rig_sensorless_tuning(
    params: BallParams = EXPERIMENT_PARAMS,
    *,
    A0: float = EXPERIMENT_TUNING.A0,
    eps: float = EXPERIMENT_TUNING.eps,
    scaled: bool = True,
    base: SensorlessTuning = SENSORLESS_TUNING,
) -> SensorlessTuning:
    """The flux scheme's tuning carried to ``params`` at probing ``A0``, ``eps`` by its own rules.

    ``i_star`` is the plant's equilibrium current at ``q = 0``; ``R0`` is as far
    below the plant's ``R`` as ``base.R0`` is below the simulation column's
    (-21 %); ``db`` and the
    probing's force follow from ``eps`` inside :class:`SensorlessTuning`; the
    rest is ``base``'s. With ``scaled``, every rate (``rate = gamma <S^2>``,
    ``L0``, ``L1``, the KKL's ``gamma_p / m``, ``a_pf``) is scaled by
    ``base.eps / eps`` and ``tau`` by its inverse (the controller's poles
    likewise: :func:`rig_poles`): the design in units of the probing period.

    Examples
    --------
    >>> T = rig_sensorless_tuning()
    >>> round(T.i_star * 1e3, 2), round(T.rate, 2), round(T.gamma_p, 2), round(T.a_pf, 1)
    (45.49, 33.33, 10.0, 333.3)
    >>> round(T.L0, 3), round(T.L1, 4), round(T.tau, 6)
    (6.667, 0.3333, 1.5)
    >>> rig_sensorless_tuning(scaled=False).rate
    100.0
    """
    P = check_params("rig_sensorless_tuning", params)
    T = check_tuning("rig_sensorless_tuning", base, SensorlessTuning)
    f = T.eps / positive("rig_sensorless_tuning", "eps", eps) if scaled else 1.0
    return T.with_(
        A0=A0,
        eps=eps,
        i_star=P.current_eq(0.0),
        R0=T.R0 * P.R / SIMULATION_PARAMS.R,
        rate=T.rate * f,
        gamma_p=T.gamma_p * f,
        a_pf=T.a_pf * f,
        L0=T.L0 * f,
        L1=T.L1 * f,
        tau=T.tau / f,
    )


def ripple_amplitude(
    params: BallParams = EXPERIMENT_PARAMS,
    eps: float = EXPERIMENT_TUNING.eps,
    base: SensorlessTuning = SENSORLESS_TUNING,
    base_params: BallParams = SIMULATION_PARAMS,
) -> float:
    """The probing amplitude [V] whose flux ripple ``eps A0 / (2 pi)`` is the same fraction of the
    levitation flux as ``base``'s on ``base_params``: ``A0 = base.A0 (base.eps / eps) (lam* / lam*_base)``.

    The scheme reads the flux error from the ripple it leaves in ``y / lam_hat`` (docs/sensorless.md,
    section 2), whose size against the flux is this fraction; the current noise it must beat is not
    scaled with it.

    Examples
    --------
    >>> round(ripple_amplitude(), 3)
    4.655
    """
    P = check_params("ripple_amplitude", params)
    B = check_params("ripple_amplitude", base_params)
    T = check_tuning("ripple_amplitude", base, SensorlessTuning)
    return T.A0 * (T.eps / positive("ripple_amplitude", "eps", eps)) * (P.flux_eq / B.flux_eq)
