"""The flux-based sensorless loop: integral state feedback on :class:`SensorlessObserver` (docs/sensorless.md).

Signals as in :mod:`systems.loops` (``q``, ``lam``, ``p``, ``i``, ``R``,
``i_meas``, ``u``, ``u_C``, ``q_ref``, ``q_hat``, ``yv_hat``, ``lam_hat``,
``p_hat``, ``R_hat``), plus the observer's ``lam_a``, ``p_f`` and ``lt``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import control
import numpy as np

from blocks import Block, Constant, Sum
from blocks.maglev import SIMULATION_PARAMS, BallParams, IntegralStateFeedback
from blocks.maglev.plant import check_params
from blocks.validate import nonnegative

from ..diagram import Diagram
from .loops import ClosedLoop, check_estimator, override_gains, switched
from .sensorless import SENSORLESS_TUNING, SensorlessObserver, SensorlessTuning
from .tuning import check_tuning

__all__ = ["POLES", "POLES_NO_INTEGRAL", "VOLTAGES", "integral_gains", "averaged_plant", "sensorless_loop"]

#: The averaged state-feedback poles of the design [1/s]: (lambda, q, p, xi).
POLES = (-60.0, -60.0, -60.0, -40.0)
#: The same design without the integrator's pole (the integral-action ablation).
POLES_NO_INTEGRAL = (-60.0, -60.0, -60.0)
#: What the observer's ``u`` is fed: the plant's terminal voltage, the voltage the controller
#: commanded (``u_C + s``, before any actuator), or the controller's part ``u_C`` alone.
VOLTAGES = ("applied", "commanded", "u_C")
_GAIN_NAMES = ("k1", "k2", "k3", "ki")


def averaged_plant(params: BallParams, integral: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the averaged plant about levitation, with the resistive drop cancelled.

    States ``(lambda - lam_star, q - q_ref, p[, xi])``, input ``v = u - R i``:
    ``lambda' = v``, ``q' = p / m``, ``p' = (lam_star / k) (lambda - lam_star)``
    (the force ``lambda^2 / 2k`` linearized; it does not depend on ``q``),
    ``xi' = q - q_ref``.
    """
    P = check_params("averaged_plant", params)
    A = np.zeros((4, 4))
    A[1, 2] = 1.0 / P.m
    A[2, 0] = P.flux_eq / P.k
    A[3, 1] = 1.0
    B = np.array([[1.0], [0.0], [0.0], [0.0]])
    n = 4 if integral else 3
    return A[:n, :n], B[:n]


def integral_gains(
    params: BallParams = SIMULATION_PARAMS, poles: Sequence[float] = POLES, integral: bool = True
) -> dict[str, float]:
    """The gains ``k1, k2, k3, ki`` placing the averaged state-feedback poles at ``poles``.

    Ackermann's formula (``control.acker``: repeated poles are allowed, which
    ``control.place`` refuses for a single input). Without ``integral``,
    ``poles`` has three entries and ``ki = 0``.

    Examples
    --------
    >>> g = integral_gains()
    >>> [round(g[k]) for k in ("k1", "k2", "k3", "ki")]
    [220, 3401, 1119, 45349]
    """
    A, B = averaged_plant(params, integral)
    poles = [float(p) for p in poles]
    if len(poles) != A.shape[0]:
        raise ValueError(
            f"integral_gains: {A.shape[0]} poles needed ({'with' if integral else 'without'} integral action), "
            f"got {len(poles)}"
        )
    K = np.atleast_2d(control.acker(A, B, poles)).ravel()
    return {"k1": K[0], "k2": K[1], "k3": K[2], "ki": K[3] if integral else 0.0}


def sensorless_loop(
    mode: str = "sensorless",
    *,
    params: BallParams = SIMULATION_PARAMS,
    tuning: SensorlessTuning = SENSORLESS_TUNING,
    model: BallParams | None = None,
    noise: float = 0.0,
    seed: int = 0,
    quantum: float = 0.0,
    noise_period: float | None = None,
    reference: Block | None = None,
    gains: Mapping[str, float] | None = None,
    poles: Sequence[float] | None = None,
    integral: bool = True,
    filter_p: bool = True,
    warmup: float | None = None,
    voltage: str = "applied",
    actuator: Block | Diagram | None = None,
    cut: bool = False,
    x0=None,
    estimator: Diagram | Block | None = None,
) -> ClosedLoop:
    """Integral state feedback with the flux-based observer, or with the true states.

    ``u = u_C + s``; in ``"sensorless"`` mode the controller
    (:class:`blocks.IntegralStateFeedback`) sees ``(lam_a, q_hat, p_f, i_meas,
    R_hat)``, in ``"state-feedback"`` mode ``(lambda, q, p, i, R)``, the
    observer watching.

    Parameters
    ----------
    mode : {"sensorless", "state-feedback"}
    params : BallParams
        The plant.
    tuning : SensorlessTuning
    model : BallParams, optional
        What the observer and the controller assume (``params`` by default):
        a different ``k`` is a model error.
    noise, seed, quantum, noise_period
        The current sensor (:class:`blocks.CurrentSensor`).
    reference : Block, optional
        :func:`systems.loops.pulse_reference` by default; a block with one
        scalar input (``Gain(1.0)``) makes the reference the loop's input ``r``.
    gains : mapping, optional
        ``k1, k2, k3, ki``; by default :func:`integral_gains` of ``model`` at
        ``poles`` (:data:`POLES`, or :data:`POLES_NO_INTEGRAL` without
        ``integral``).
    integral : bool
        Integral action (False: ``ki = 0``, gains placed for three poles).
    filter_p : bool
        The controller reads ``p_f`` (False: the KKL's ``p_hat``).
    warmup : float, optional
        Seconds of state feedback before the controller switches to the
        estimates (:class:`blocks.TimeSwitch` on each of its inputs).
    voltage : {"applied", "commanded", "u_C"}
        What the observer is fed (:data:`VOLTAGES`).
    actuator : Block or Diagram, optional
        Inputs ``u``, output ``y``, between the commanded voltage and the plant.
    cut : bool
        Open the loop at the controller output for the bridge: input
        ``u_C_in`` feeds the voltage sum, output ``u_C`` is the controller's
        (noise-free linear analysis; ``reference`` should be a constant).
    x0 : (lambda0, q0, p0), optional
    estimator : Block or Diagram, optional
        In place of ``SensorlessObserver(model, tuning)``; needs the outputs
        ``lam_a`` and ``p_f`` too unless mode is ``"state-feedback"``.

    Examples
    --------
    >>> loop = sensorless_loop(noise=0.003, seed=1)
    >>> loop.check_dt(1e-4)
    >>> round(loop.blocks["ctrl"].param("ki"))
    45349
    """
    who = "sensorless_loop"
    if mode not in ("sensorless", "state-feedback"):
        raise ValueError(f"{who}: mode must be 'sensorless' or 'state-feedback', got {mode!r}")
    if voltage not in VOLTAGES:
        raise ValueError(f"{who}: voltage must be one of {VOLTAGES}, got {voltage!r}")
    P = check_params(who, params)
    M = P if model is None else check_params(who, model)
    T = check_tuning(who, tuning, SensorlessTuning)
    nonnegative(who, "noise", noise)
    if warmup is not None:
        nonnegative(who, "warmup", warmup)
        if mode != "sensorless":
            raise ValueError(f"{who}: warmup switches from state feedback to the estimates; mode must be 'sensorless'")
    obs = SensorlessObserver(M, T) if estimator is None else check_estimator(who, estimator)
    if mode == "sensorless":
        missing = sorted({"lam_a", "p_f"} - {p.name for p in obs.outputs})
        if missing:
            raise ValueError(f"{who}: the estimator {obs.kind} lacks outputs {missing} the controller reads")
    placed = integral_gains(M, poles or (POLES if integral else POLES_NO_INTEGRAL), integral)
    g = override_gains(who, placed, gains)
    loop = ClosedLoop(P, T, mode)
    loop.add("ctrl", IntegralStateFeedback(M, g["k1"], g["k2"], g["k3"], g["ki"]))
    observed = {"applied": None, "commanded": "u.y", "u_C": "ctrl.u"}[voltage]
    if cut and voltage == "commanded":
        loop.add("u_cmd", Sum("++"))  # u_C + s as commanded, before the cut
        observed = "u_cmd.y"
    ref = Constant(0.0) if cut and reference is None else reference
    loop.assemble(
        x0=x0,
        noise=noise,
        seed=seed,
        quantum=quantum,
        noise_period=noise_period,
        reference=ref,
        estimator=obs,
        actuator=actuator,
        voltage=observed,
    )
    if cut:
        loop.expose_input("u_C_in", "u.u1")
        if voltage == "commanded":
            loop.connect("ctrl.u", "u_cmd.u1")
            loop.connect("probe.s", "u_cmd.u2")
    else:
        loop.connect("ctrl.u", "u.u1")
    loop.connect(loop.exposed_outputs["q_ref"], "ctrl.q_ref")
    true = {"lam": "ball.lam", "q": "ball.q", "p": "ball.p", "i": "ball.i", "R": "R.y"}
    if mode == "state-feedback":
        feeds = true
    else:
        est = {
            "lam": "obs.lam_a",
            "q": "obs.q_hat",
            "p": "obs.p_f" if filter_p else "obs.p_hat",
            "i": "sensor.i_meas",
            "R": "obs.R_hat",
        }
        feeds = {name: switched(loop, name, true[name], est[name], warmup) for name in est}
    for name, src in feeds.items():
        loop.connect(src, f"ctrl.{name}")
    for name in ("lam_a", "p_f", "lt"):
        if name in {p.name for p in obs.outputs}:
            loop.expose_output(name, f"obs.{name}")
    return loop
