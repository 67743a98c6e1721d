"""The sensorless loop at a sample rate: :class:`blocks.maglev.DigitalSensorless` behind a zero-order hold.

::

    ball.i --[sensor: noise]--[adc: 12 bit over (low, high)]--> ctrl.i   (sampled every Ts)
    ctrl.u_C --[gain]--[delay]--(+)--> ball.u                          (held: a zero-order hold)
    ctrl.s ---------------------^

The observer and the controller are one discrete block (docs/digital.md); the current is read
through an ADC (a :class:`blocks.Saturation` to its range and a :class:`blocks.Quantizer` of
``(high - low) / 2^bits``); the command is applied one sample after the current it is computed
from. ``gain`` and ``delay`` sit on ``u_C`` only (the probing passes): they are the perturbations
whose limits the bridge's margins at ``ctrl.u_C`` predict, for the bracketing simulations.

Signals: ``q``, ``lam``, ``p``, ``i``, ``R``, ``i_meas``, ``u``, ``u_C``, ``q_ref``, ``q_hat``,
``lam_a``, ``R_hat``, ``p_f``, ``lt``.
"""

from __future__ import annotations

from collections.abc import Mapping

from blocks import Block, Constant, CurrentSensor, Delay, Gain, Quantizer, Saturation, Sum, TimeSwitch
from blocks.maglev import SIMULATION_PARAMS, BallParams, LevitatedBall
from blocks.maglev.digital import DigitalSensorless
from blocks.maglev.plant import check_params
from blocks.validate import Within, integer, nonnegative, positive

from ..diagram import Diagram
from ..result import Result
from ..simulate import simulate
from .loops import pulse_reference
from .sensorless import SENSORLESS_TUNING, SensorlessTuning
from .sensorless_loop import integral_gains
from .tuning import check_tuning

__all__ = [
    "DigitalLoop",
    "digital_loop",
    "digital_controller",
    "ADC_RANGE",
    "ADC_BITS",
    "VOLTAGES",
    "samples_per_delay",
]

#: The current ADC's range [A] and resolution: 0..3 A, 12 bits (LSB 0.73 mA; docs/digital.md says why).
ADC_RANGE = (0.0, 3.0)
ADC_BITS = 12
#: The check of ``adc_bits``.
_BITS = integer("a whole number in [1, 24]", Within(1, 24))
#: What the flux observer integrates (:func:`digital_loop`).
VOLTAGES = ("command", "measured")


def samples_per_delay(sample_period: float, tuning: SensorlessTuning = SENSORLESS_TUNING) -> int:
    """``N = d / Ts``, which must be a whole number >= 1 (an error naming the valid rates otherwise).

    Examples
    --------
    >>> samples_per_delay(1e-3), samples_per_delay(5e-5)
    (10, 200)
    """
    Ts = positive("samples_per_delay", "sample_period", sample_period)
    r = tuning.d / Ts
    if abs(r - round(r)) > 1e-9 * max(1.0, r) or round(r) < 1:
        raise ValueError(
            f"digital_loop: the sample period {Ts:g} s must divide d = {tuning.d:g} s (Lemma 1's delay and "
            f"window are whole samples), e.g. {tuning.d / max(1, round(r)):g} s"
        )
    return round(r)


def digital_controller(
    sample_period: float,
    model: BallParams = SIMULATION_PARAMS,
    tuning: SensorlessTuning = SENSORLESS_TUNING,
    gains: Mapping[str, float] | None = None,
    probing: bool = True,
    measured: bool = False,
) -> DigitalSensorless:
    """The discrete observer and controller of ``tuning`` on ``model``, sampled every ``sample_period``.

    The continuous scheme's parameters (``SensorlessObserver``, ``integral_gains``) carried over;
    ``probing=False`` sets ``A0 = 0`` (the linear analysis of the fast loop, docs/digital.md);
    ``measured`` integrates a voltage sample instead of the command (:class:`DigitalSensorless`).

    Examples
    --------
    >>> b = digital_controller(1e-3)
    >>> b.param("N"), round(b.param("ki"))
    (10.0, 45349)
    """
    M = check_params("digital_controller", model)
    T = check_tuning("digital_controller", tuning, SensorlessTuning)
    g = integral_gains(M) if gains is None else dict(gains)
    yv0 = T.initial_position(M)
    lam0 = T.initial_flux(M)
    i0 = -lam0 * yv0 / M.k
    return DigitalSensorless(
        M,
        sample_period,
        samples_per_delay(sample_period, T),
        T.A0 if probing else 0.0,
        T.eps,
        T.gamma,
        T.L_initial,
        T.L1,
        T.tau,
        T.rho0,
        T.rho1,
        T.gamma_p,
        T.force(M.k) if probing else 0.0,
        T.a_pf,
        T.l,
        T.db(M.g),
        T.t_start,
        (g["k1"], g["k2"], g["k3"], g["ki"]),
        lam0,
        T.R0,
        yv0,
        T.p0,
        T.R0 * i0,
        measured,
    )


class DigitalLoop(Diagram):
    """A diagram with :meth:`run`, which checks that ``dt`` divides the sample period first."""

    sample_period: float = 0.0

    def check_dt(self, dt: float) -> None:
        """``dt`` must divide the sample period (an error naming the nearest valid step)."""
        r = self.sample_period / positive("DigitalLoop.check_dt", "dt", dt)
        if abs(r - round(r)) > 1e-9 * max(1.0, r) or round(r) < 1:
            raise ValueError(
                f"DigitalLoop: dt = {dt:g} s must divide the sample period {self.sample_period:g} s, "
                f"e.g. dt = {self.sample_period / max(1, round(r)):g} s"
            )

    def run(self, t_final: float, dt: float, **kwargs) -> Result:
        """``simulate(self, t_final, dt, **kwargs)`` after :meth:`check_dt`."""
        self.check_dt(dt)
        return simulate(self, t_final, dt, **kwargs)


def _adc(loop: Diagram, signal: str, low: float, high: float, bits: int) -> str:
    """The ADC on ``signal``: saturated to ``[low, high]``, quantized in ``2**bits`` steps; its output's name."""
    loop.add("adc_range", Saturation(low, high))
    loop.add("adc", Quantizer((high - low) / 2**bits, offset=low))
    loop.connect(signal, "adc_range.u")
    loop.connect("adc_range.y", "adc.u")
    return "adc.y"


def _actuator(loop: Diagram, ctrl: DigitalSensorless, gain: float, delay: float, at: float | None) -> None:
    """``ctrl.u_C`` to ``u.u1`` through the gain and the delay, from time ``at`` on if given."""
    initial = float(ctrl.x0[6])  # the controller's held u_C before its first hit
    if at is not None:  # u_C -> [direct | delayed] -> [direct | gain] -> u, switched in time
        never = 1e300
        loop.add("delay", Delay(delay if delay > 0.0 else ctrl.sample_period, initial=initial))
        loop.add("switch_delay", TimeSwitch(at if delay > 0.0 else never))
        loop.add("switch_gain", TimeSwitch(at if gain != 1.0 else never))
        loop.connect("ctrl.u_C", "delay.u", "switch_delay.u1")
        loop.connect("delay.y", "switch_delay.u2")
        loop.connect("switch_delay.y", "gain.u", "switch_gain.u1")
        loop.connect("gain.y", "switch_gain.u2")
        loop.connect("switch_gain.y", "u.u1")
    elif delay > 0.0:
        loop.connect("ctrl.u_C", "gain.u")
        loop.add("delay", Delay(delay, initial=initial))
        loop.connect("gain.y", "delay.u")
        loop.connect("delay.y", "u.u1")
    else:
        loop.connect("ctrl.u_C", "gain.u")
        loop.connect("gain.y", "u.u1")


def digital_loop(
    sample_period: float,
    *,
    params: BallParams = SIMULATION_PARAMS,
    model: BallParams | None = None,
    tuning: SensorlessTuning = SENSORLESS_TUNING,
    noise: float = 0.0,
    seed: int = 0,
    noise_period: float | None = None,
    adc: bool = True,
    adc_range: tuple[float, float] = ADC_RANGE,
    adc_bits: int = ADC_BITS,
    reference: Block | None = None,
    gain: float = 1.0,
    delay: float = 0.0,
    perturb_at: float | None = None,
    probing: bool = True,
    voltage: str = "command",
    x0=None,
) -> DigitalLoop:
    """The sensorless loop with the observer and controller sampled every ``sample_period`` (module docstring).

    Parameters
    ----------
    sample_period : float
        ``Ts`` [s]; it must divide ``d``.
    params : BallParams
        The plant.
    model : BallParams, optional
        What the observer and the controller assume (``params`` by default).
    tuning : SensorlessTuning
    noise, seed, noise_period
        The analog current noise (:class:`blocks.CurrentSensor`, no quantization of its own).
    adc : bool
        Read the current through the ADC (False: exact samples, as the bridge needs).
    adc_range : (low, high)
        The ADC's range [A]; the current saturates there.
    adc_bits : int
        Its resolution.
    reference : Block, optional
        :func:`systems.maglev.loops.pulse_reference` by default.
    gain : float
        A gain on ``u_C`` between the controller and the plant (1: none).
    delay : float
        A delay [s] on ``u_C`` there (0: none); a whole number of the run's steps.
    perturb_at : float, optional
        Apply ``gain`` and ``delay`` from this time on only (a :class:`blocks.TimeSwitch` from the
        direct path to the delayed one, another to the gain). The structure is the same for every
        ``gain``, ``delay`` and ``perturb_at``: one compiled loop serves them all.
    probing : bool
        False: ``A0 = 0`` (the loop the bridge linearizes).
    voltage : {"command", "measured"}
        What the flux observer integrates: its own command (a current ADC only), or a sample of the
        coil voltage (a second ADC, exact here): with it, ``gain`` and ``delay`` reach the observer too.
    x0 : (lambda0, q0, p0), optional
        The plant's start (at rest at ``q = 0`` with the levitation flux by default).

    Examples
    --------
    >>> loop = digital_loop(1e-3, noise=0.003, seed=1, noise_period=1e-4)
    >>> loop.check_dt(1e-4)
    >>> loop.blocks["adc"].param("step") == 3.0 / 4096
    True
    """
    who = "digital_loop"
    P = check_params(who, params)
    M = P if model is None else check_params(who, model)
    nonnegative(who, "noise", noise)
    nonnegative(who, "delay", delay)
    low, high = (float(v) for v in adc_range)
    if not low < high:
        raise ValueError(f"{who}: adc_range must be (low, high) with low < high, got {adc_range!r}")
    bits = _BITS(who, "adc_bits", adc_bits)
    if voltage not in VOLTAGES:
        raise ValueError(f"{who}: voltage must be one of {VOLTAGES}, got {voltage!r}")
    ctrl = digital_controller(sample_period, M, tuning, probing=probing, measured=voltage == "measured")
    loop = DigitalLoop()
    loop.sample_period = ctrl.sample_period
    loop.add("ball", LevitatedBall(P, x0))
    loop.add("sensor", CurrentSensor(noise, seed, 0.0, noise_period))
    loop.connect("ball.i", "sensor.i")
    current = _adc(loop, "sensor.i_meas", low, high, bits) if adc else "sensor.i_meas"
    loop.add("ctrl", ctrl)
    loop.add("ref", Constant(0.0) if reference is None and not probing else reference or pulse_reference())
    loop.add("R", Constant(P.R))
    loop.add("gain", Gain(gain))
    loop.add("u", Sum("++"))
    loop.connect(current, "ctrl.i")
    loop.connect(f"ref.{loop.blocks['ref'].outputs[0].name}", "ctrl.q_ref")
    at = None if perturb_at is None else nonnegative(who, "perturb_at", perturb_at)
    _actuator(loop, ctrl, gain, delay, at)
    loop.connect("ctrl.s", "u.u2")
    loop.connect("u.y", "ball.u", "ctrl.v")
    for name in ("q", "lam", "p", "i"):
        loop.expose_output(name, f"ball.{name}")
    loop.expose_output("R", "R.y")
    loop.expose_output("i_meas", current)
    loop.expose_output("u", "u.y")
    loop.expose_output("q_ref", f"ref.{loop.blocks['ref'].outputs[0].name}")
    for name in ("u_C", "q_hat", "lam_a", "R_hat", "p_f", "lt"):
        loop.expose_output(name, f"ctrl.{name}")
    return loop
