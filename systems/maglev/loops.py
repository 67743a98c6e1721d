"""The paper's closed loops: IDA-PBC with true states or with the observer, and the rig's loop.

Every loop exposes the plant's true signals beside the estimates, so a study
computes errors from one result:

==========  =========================================================
``q``       true position [m] (``ball.q``), ``lam``, ``p``, ``i`` likewise
``R``       true resistance (a constant block)
``i_meas``  the current the observer and the controller see
``u``       applied voltage ``u_C + s`` [V]; ``u_C`` the controller's part
``q_ref``   the reference
``q_hat``   observer outputs: ``q_hat``, ``yv_hat``, ``lam_hat``,
            ``p_hat``, ``R_hat``
==========  =========================================================

Inner signals stay addressable as ``"obs.theta2.theta"``, ``"ball.lam"``, ...

Any estimator with the observer's ports (inputs ``u``, ``i``; outputs
``yv_hat``, ``q_hat``, ``lam_hat``, ``p_hat``, ``R_hat``), such as
:class:`systems.sliding_window.SlidingWindowObserver` or
:class:`blocks.KalmanObserver`, takes the built-in observer's place
(``paper_loop(estimator=...)``) or runs beside it on the same measurements
(``loop.add_observer("obs2", ...)``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from blocks import Block, Constant, CurrentSensor, ProbingSignal, Pulse, Sum, TimeSwitch
from blocks.maglev import (
    BACKSTEPPING_GAINS,
    EXPERIMENT_PARAMS,
    IDA_PBC_GAINS,
    IDAPBC,
    SIMULATION_PARAMS,
    BacksteppingIntegral,
    BallParams,
    LevitatedBall,
)
from blocks.maglev.plant import check_params
from blocks.validate import nonnegative

from ..diagram import Diagram
from ..result import Result
from ..simulate import simulate
from .observer import EXPERIMENT_TUNING, SIMULATION_TUNING, AdaptiveObserver, ObserverTuning
from .tuning import ProbingTuning, check_tuning

__all__ = [
    "ClosedLoop",
    "paper_loop",
    "experiment_loop",
    "pulse_reference",
    "IDA_PBC_GAINS",
    "BACKSTEPPING_GAINS",
    "REFERENCE_LOW",
    "REFERENCE_HIGH",
    "REFERENCE_PERIOD",
    "REFERENCE_DELAY",
    "ESTIMATOR_INPUTS",
    "ESTIMATOR_OUTPUTS",
    "check_estimator",
    "check_probing_dt",
    "switched",
    "override_gains",
]

#: The ports an estimator needs to stand in for the adaptive observer.
ESTIMATOR_INPUTS = ("u", "i")
ESTIMATOR_OUTPUTS = ("yv_hat", "q_hat", "lam_hat", "p_hat", "R_hat")

# The paper's reference is "a pulse train" without levels: this project's choice
# (docs/paper.md): rest at the initial position 0, steps of 1 mm away from the
# magnet, 2 s per level so that the IDA-PBC loop (slowest pole -4 /s) settles.
REFERENCE_LOW = 0.0
REFERENCE_HIGH = -1e-3
REFERENCE_PERIOD = 4.0
REFERENCE_DELAY = 1.0


def pulse_reference(
    low: float = REFERENCE_LOW,
    high: float = REFERENCE_HIGH,
    period: float = REFERENCE_PERIOD,
    delay: float = REFERENCE_DELAY,
) -> Pulse:
    """The default reference: ``low`` until ``delay``, then ``high`` and ``low`` for ``period / 2`` each.

    Examples
    --------
    >>> ref = pulse_reference()
    >>> ref.param("high"), ref.param("period")
    (-0.001, 4.0)
    """
    return Pulse(low=low, high=high, period=period, duty=0.5, delay=delay)


def check_estimator(who: str, estimator) -> Diagram | Block:
    """``estimator`` if it is a block or diagram with the observer's ports, else a clear error.

    It needs the inputs :data:`ESTIMATOR_INPUTS` (scalar ``u``, ``i``) and
    the outputs :data:`ESTIMATOR_OUTPUTS` (scalars); other outputs (a
    Kalman filter's ``std``) are allowed.

    Examples
    --------
    >>> from blocks.maglev import SIMULATION_PARAMS
    >>> from systems.maglev.sliding_window import SlidingWindowObserver
    >>> check_estimator("demo", SlidingWindowObserver(SIMULATION_PARAMS)).kind
    'SlidingWindowObserver'
    """
    if not isinstance(estimator, (Block, Diagram)):
        raise TypeError(f"{who}: estimator must be a Block or Diagram, got {type(estimator).__name__}")
    ins = {p.name: p.size for p in estimator.inputs}
    outs = {p.name: p.size for p in estimator.outputs}
    missing = [f"input {n}" for n in ESTIMATOR_INPUTS if ins.get(n) != 1]
    missing += [f"output {n}" for n in ESTIMATOR_OUTPUTS if outs.get(n) != 1]
    extra = sorted(set(ins) - set(ESTIMATOR_INPUTS))
    if missing or extra:
        why = ", ".join(missing + [f"unexpected input {n}" for n in extra])
        raise ValueError(
            f"{who}: estimator {estimator.kind} lacks the observer's ports ({why}); it needs scalar inputs "
            f"{', '.join(ESTIMATOR_INPUTS)} and scalar outputs {', '.join(ESTIMATOR_OUTPUTS)}"
        )
    return estimator


def check_probing_dt(tuning: ProbingTuning, dt: float) -> None:
    """Raise ``ValueError`` unless ``dt`` gives at least 20 steps per probing period ``tuning.eps``.

    The check of a loop whose estimator brings no ``check_dt`` of its own:
    only the probing signal must be resolved (the engine itself checks that
    delays and sample periods are whole numbers of steps).

    Examples
    --------
    >>> check_probing_dt(SIMULATION_TUNING, SIMULATION_TUNING.eps / 30)
    """
    tuning.check_probing(dt, "probing", "the loop")


def switched(loop: Diagram, name: str, before: str, after: str, time: float | None) -> str:
    """The signal to read: ``after``, or ``before`` until ``time`` through a switch ``sw_<name>``.

    A :class:`blocks.TimeSwitch` per signal: a controller fed the true states
    first (a warm-up, while the observer converges) and the estimates after.

    Examples
    --------
    >>> from blocks import Constant
    >>> d = Diagram(); _ = d.add("a", Constant(1.0)); _ = d.add("b", Constant(2.0))
    >>> switched(d, "x", "a.y", "b.y", 0.5), switched(d, "z", "a.y", "b.y", None)
    ('sw_x.y', 'b.y')
    """
    if time is None:
        return after
    loop.add(f"sw_{name}", TimeSwitch(time))
    loop.connect(before, f"sw_{name}.u1")
    loop.connect(after, f"sw_{name}.u2")
    return f"sw_{name}.y"


def _dt_check(estimator, tuning: ProbingTuning) -> Callable[[float], None]:
    """The estimator's own ``check_dt`` (or its tuning's), else the probing check."""
    own = getattr(estimator, "check_dt", None)
    if callable(own):
        return own
    sub = getattr(estimator, "tuning", None)
    if callable(getattr(sub, "check_dt", None)):
        return sub.check_dt
    return lambda dt: check_probing_dt(tuning, dt)


def _check_reference(ref) -> Block:
    """``ref`` if it is a block with one scalar output and no input or one scalar input, else a ``TypeError``."""
    scalar = isinstance(ref, Block) and [p.size for p in ref.outputs] == [1]
    if not scalar or [p.size for p in ref.inputs] not in ([], [1]):
        raise TypeError(
            "reference must be a block with one scalar output and no input (a source, e.g. Pulse) or one "
            f"scalar input (e.g. Gain(1.0), exposed as the loop's input 'r' for the bridge), got {ref!r}"
        )
    return ref


class ClosedLoop(Diagram):
    """A diagram that knows its observer tuning, so a run first checks ``dt``.

    Each estimator of the loop contributes a check of ``dt``: its own
    ``check_dt`` or its ``tuning.check_dt`` if it has one (the built-in
    :class:`AdaptiveObserver`: its ``ObserverTuning``), else
    :func:`check_probing_dt`.

    Attributes
    ----------
    params : BallParams
    tuning : ProbingTuning
        The probing (``A0``, ``eps``) and, for the built-in observer, its gains
        (an :class:`ObserverTuning`; a :class:`SensorlessTuning` in the sensorless loop).
    mode : str
    observers : list of str
        Names of the estimators fed ``u`` and ``i_meas`` (``"obs"`` first).
    """

    def __init__(self, params: BallParams, tuning: ProbingTuning, mode: str) -> None:
        super().__init__()
        self.params, self.tuning, self.mode = params, tuning, mode
        self.observers: list[str] = []
        self._dt_checks: list[Callable[[float], None]] = []
        #: The signal at the plant's terminals (``"u.y"``, or the actuator's output when there is one).
        self.applied = "u.y"

    def check_dt(self, dt: float) -> None:
        """Run every estimator's check of ``dt`` (the tuning's when none was registered)."""
        for check in self._dt_checks or [self.tuning.check_dt]:
            check(dt)

    def add_observer(self, name: str, estimator: Diagram | Block, voltage: str | None = None) -> Diagram | Block:
        """Add ``estimator`` as block ``name``, fed the loop's voltage and ``sensor.i_meas``.

        Several estimators added this way see exactly the same measurements in
        one run; their outputs are addressed ``"<name>.q_hat"`` etc. They only
        watch: the controller keeps its wiring. ``voltage`` is the signal fed
        to their ``u``: the applied voltage (:attr:`applied`, by default).

        Examples
        --------
        >>> from systems.maglev.sliding_window import SlidingWindowObserver
        >>> loop = paper_loop()
        >>> _ = loop.add_observer("obs2", SlidingWindowObserver(loop.params))
        >>> loop.observers
        ['obs', 'obs2']
        """
        check_estimator(f"add_observer({name!r})", estimator)
        self.add(name, estimator)
        self.connect(self.applied if voltage is None else voltage, f"{name}.u")
        self.connect("sensor.i_meas", f"{name}.i")
        self.observers.append(name)
        self._dt_checks.append(_dt_check(estimator, self.tuning))
        return estimator

    def assemble(
        self,
        *,
        x0=None,
        noise: float = 0.0,
        seed: int = 0,
        quantum: float = 0.0,
        noise_period: float | None = None,
        reference: Block | None = None,
        estimator: Diagram | Block | None = None,
        actuator: Block | Diagram | None = None,
        voltage: str | None = None,
    ) -> None:
        """Add what every closed loop has around its controller, and expose the loop's signals.

        The plant ``ball`` (from ``x0``), the probing ``probe``, the current
        sensor ``sensor`` (``noise``, ``seed``, ``quantum``, ``noise_period``:
        :class:`blocks.CurrentSensor`), the reference ``ref`` (:func:`pulse_reference`
        by default; a block with one scalar input makes it the loop's input
        ``r``), the true resistance ``R``, the voltage sum ``u = u_C + s``
        (the caller feeds ``u.u1``), an ``actuator`` ``act`` between ``u.y`` and
        the plant if given, and the estimator ``obs`` (``AdaptiveObserver`` of
        the loop's tuning unless ``estimator``) fed ``voltage`` (the applied
        voltage by default). The caller adds its controller ``ctrl`` before
        (its output ``u`` is exposed as ``u_C``) and wires it after.
        """
        P, T = self.params, self.tuning
        self.add("ball", LevitatedBall(P, x0))
        self.add("probe", ProbingSignal(T.A0, T.eps))
        self.add("sensor", CurrentSensor(noise, seed, quantum, noise_period))
        ref = _check_reference(pulse_reference() if reference is None else reference)
        self.add("ref", ref)
        if ref.inputs:  # the reference as an input of the loop: q / r in frequency
            self.expose_input("r", f"ref.{ref.inputs[0].name}")
        self.add("R", Constant(P.R))
        self.add("u", Sum("++"))
        self.connect("ball.i", "sensor.i")
        self.connect("probe.s", "u.u2")
        if actuator is None:
            self.connect("u.y", "ball.u")
        else:
            self.add("act", actuator)
            self.connect("u.y", "act.u")
            self.connect("act.y", "ball.u")
            self.applied = "act.y"
        self.add_observer("obs", AdaptiveObserver(P, T) if estimator is None else estimator, voltage)
        for name in ("q", "lam", "p", "i"):
            self.expose_output(name, f"ball.{name}")
        self.expose_output("R", "R.y")
        self.expose_output("i_meas", "sensor.i_meas")
        self.expose_output("u", self.applied)
        self.expose_output("u_C", "ctrl.u")
        self.expose_output("q_ref", f"ref.{ref.outputs[0].name}")
        for name in ("q_hat", "yv_hat", "lam_hat", "p_hat", "R_hat"):
            self.expose_output(name, f"obs.{name}")

    def run(self, t_final: float, dt: float, **kwargs) -> Result:
        """``simulate(self, t_final, dt, **kwargs)`` after :meth:`check_dt`."""
        self.check_dt(dt)
        return simulate(self, t_final, dt, **kwargs)


def _momentum(who: str, tuning: ObserverTuning, observer: str | None) -> ObserverTuning:
    """``tuning`` with the momentum observer ``observer`` ("kkl" or "luenberger"), if given."""
    if observer is None:
        return tuning
    if observer not in ("kkl", "luenberger"):
        raise ValueError(f"{who}: observer must be 'kkl' or 'luenberger', got {observer!r}")
    return tuning.with_(momentum=observer)


def override_gains(who: str, defaults: Mapping[str, float], gains: Mapping[str, float] | None) -> dict[str, float]:
    """``defaults`` updated with ``gains``, refusing names it does not know (an error naming ``who``).

    Examples
    --------
    >>> override_gains("demo", IDA_PBC_GAINS, {"Kp": 100.0})
    {'Kp': 100.0, 'alpha': 33.4}
    """
    g = dict(defaults)
    if gains:
        unknown = set(gains) - set(g)
        if unknown:
            raise ValueError(f"{who}: unknown gains {sorted(unknown)}; valid: {sorted(g)}")
        g.update(gains)
    return g


def paper_loop(
    mode: str = "state-feedback",
    *,
    params: BallParams = SIMULATION_PARAMS,
    tuning: ObserverTuning = SIMULATION_TUNING,
    noise: float = 0.0,
    seed: int = 0,
    quantum: float = 0.0,
    noise_period: float | None = None,
    reference: Block | None = None,
    observer: str | None = None,
    gains: Mapping[str, float] | None = None,
    x0=None,
    estimator: Diagram | Block | None = None,
) -> ClosedLoop:
    """The IDA-PBC loop of Section VI-A/B with the observer running.

    ``u = u_C + s``. In ``"state-feedback"`` mode the controller sees the true
    ``(lambda, q, p, i, R)`` and the observer only watches (Section VI-A); in
    ``"sensorless"`` mode it sees ``(lam_hat, q_hat, p_hat, i_meas, R_hat)``
    (eq. 36, Section VI-B).

    Parameters
    ----------
    mode : {"state-feedback", "sensorless"}
    params : BallParams
    tuning : ObserverTuning
    noise : float
        Half-width of the uniform current noise [A] (the paper: 0.003).
    seed, quantum, noise_period
        Passed to :class:`blocks.CurrentSensor`.
    reference : Block, optional
        A source with one scalar output; :func:`pulse_reference` by default.
        A block with one scalar input instead (``Gain(1.0)``) makes the
        reference the loop's input ``r``.
    observer : {"kkl", "luenberger"}, optional
        Overrides ``tuning.momentum``.
    gains : mapping, optional
        ``Kp``, ``alpha``; :data:`IDA_PBC_GAINS` by default.
    x0 : (lambda0, q0, p0), optional
        Initial plant state; ``(sqrt(2kmg), 0, 0)`` by default.
    estimator : Block or Diagram, optional
        Used as ``obs`` in place of ``AdaptiveObserver(params, tuning)``:
        inputs ``u``, ``i``, outputs ``yv_hat``, ``q_hat``, ``lam_hat``,
        ``p_hat``, ``R_hat`` (:func:`check_estimator`). ``tuning`` then only
        sets the probing (``A0``, ``eps``), and ``observer`` must be None.

    Returns
    -------
    ClosedLoop
        Run it with ``loop.run(t_final, dt)`` (checks ``dt`` against the tuning,
        or the estimator's own check).

    Examples
    --------
    >>> loop = paper_loop("sensorless", noise=0.003)
    >>> loop.tuning.check_dt(1 / 6000)
    >>> from systems.maglev.sliding_window import SlidingWindowObserver
    >>> loop = paper_loop(estimator=SlidingWindowObserver(SIMULATION_PARAMS))
    >>> loop.check_dt(SIMULATION_TUNING.eps / 25)  # d = 10 eps need not be whole steps here
    """
    if mode not in ("state-feedback", "sensorless"):
        raise ValueError(f"paper_loop: mode must be 'state-feedback' or 'sensorless', got {mode!r}")
    P = check_params("paper_loop", params)
    T = check_tuning("paper_loop", tuning, ObserverTuning)
    T = _momentum("paper_loop", T, observer)  # an invalid name is the first error
    if observer is not None and estimator is not None:
        raise ValueError("paper_loop: observer= selects the built-in observer's momentum; not with estimator=")
    if estimator is not None:
        check_estimator("paper_loop", estimator)
    nonnegative("paper_loop", "noise", noise)
    g = override_gains("paper_loop", IDA_PBC_GAINS, gains)
    loop = ClosedLoop(P, T, mode)
    loop.add("ctrl", IDAPBC(P, g["Kp"], g["alpha"]))
    loop.assemble(
        x0=x0,
        noise=noise,
        seed=seed,
        quantum=quantum,
        noise_period=noise_period,
        reference=reference,
        estimator=estimator,
    )
    loop.connect("ctrl.u", "u.u1")
    loop.connect(loop.exposed_outputs["q_ref"], "ctrl.q_ref")
    if mode == "state-feedback":
        for name in ("lam", "q", "p", "i"):
            loop.connect(f"ball.{name}", f"ctrl.{name}")
        loop.connect("R.y", "ctrl.R")
    else:
        loop.connect("obs.lam_hat", "ctrl.lam")
        loop.connect("obs.q_hat", "ctrl.q")
        loop.connect("obs.p_hat", "ctrl.p")
        loop.connect("sensor.i_meas", "ctrl.i")
        loop.connect("obs.R_hat", "ctrl.R")
    return loop


def experiment_loop(
    *,
    params: BallParams = EXPERIMENT_PARAMS,
    tuning: ObserverTuning = EXPERIMENT_TUNING,
    noise: float = 0.0,
    seed: int = 0,
    quantum: float = 0.0,
    noise_period: float | None = None,
    reference: Block | None = None,
    observer: str | None = None,
    gains: Mapping[str, float] | None = None,
    x0=None,
) -> ClosedLoop:
    """The rig's loop of Section VI-C: backstepping + integral on the measured position.

    The controller sees the position and momentum of the plant (the rig
    measures the position; how it obtained the momentum is not stated, so the
    true one is used) and the observer runs alongside, fed ``u`` and
    ``i_meas``. Parameters as in :func:`paper_loop`; ``gains`` are ``Ki``,
    ``gamma1``, ``gamma2`` (:data:`BACKSTEPPING_GAINS` by default).

    Examples
    --------
    >>> loop = experiment_loop()
    >>> loop.tuning.eps
    0.03
    """
    P = check_params("experiment_loop", params)
    T = check_tuning("experiment_loop", tuning, ObserverTuning)
    T = _momentum("experiment_loop", T, observer)
    nonnegative("experiment_loop", "noise", noise)
    g = override_gains("experiment_loop", BACKSTEPPING_GAINS, gains)
    loop = ClosedLoop(P, T, "experiment")
    loop.add("ctrl", BacksteppingIntegral(P, g["Ki"], g["gamma1"], g["gamma2"]))
    loop.assemble(x0=x0, noise=noise, seed=seed, quantum=quantum, noise_period=noise_period, reference=reference)
    loop.connect("ctrl.u", "u.u1")
    loop.connect(loop.exposed_outputs["q_ref"], "ctrl.q_ref")
    loop.connect("ball.q", "ctrl.q")
    loop.connect("ball.p", "ctrl.p")
    return loop
