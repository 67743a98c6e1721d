"""``simulate``: run a diagram with the interpreted engine or the compiled step loop, whichever pays.

The two engines share their set-up, their record and their errors
(``systems.runtime``) and compute the same numbers: the interpreted engine
(``systems.interpreted``) is the reference semantics, and the compiled loop
(``systems.compiler``, ``docs/compiler.md``) replays it in one numba function
generated from the schedule. ``engine="auto"`` picks by the run's length.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from blocks import Block, Playback
from blocks.timing import reached

from . import compiler, interpreted
from .compiler import CompiledDiagram
from .diagram import Diagram
from .errors import DiagramError, SimulationError, suggest
from .methods import method as get_method
from .result import Result
from .runtime import Plan, n_steps_for, set_up, start_state
from .schedule import Schedule

ENGINES = ("auto", "compiled", "interpreted")

#: The estimated seconds to get the compiled loop ready, by its state: in this
#: process already, on disk (numba loads it in well under a second), or not
#: at all (a cold compile takes seconds). ``engine="auto"`` compiles when the
#: interpreted run is estimated to take longer than this plus the compiled run.
AUTO_THRESHOLDS = {"hot": 0.05, "warm": 1.0, "cold": 10.0}
#: Compiled cost of one leaf's share of a stage, in seconds (0.45-0.55 us per
#: rk4 step on the paper's loop of 24 leaves: about 5 ns).
COMPILED_CALL_COST = 5e-9
#: Cost of one sample hit of a Python-only block in a compiled run beyond its
#: kernels, in seconds (two returns from the loop and the repeated stage-0
#: prefix; 7-12 us in the bench). Its kernels cost the same in both engines.
PYTHON_HIT_COST = 15e-6
#: Interpreted cost of one kernel call with its share of the step overhead, in
#: seconds; the estimate is this times leaves times stages times steps
#: (measured 2.5-3 us on the paper's loop with 24 and 61 leaves).
INTERPRETED_CALL_COST = 2.5e-6


class EngineFallbackWarning(UserWarning):
    """``engine="auto"`` would have compiled the run but could not, and ran it interpreted."""


def simulate(
    diagram: Diagram,
    t_final: float,
    dt: float,
    *,
    method: str = "rk4",
    record: Sequence[str] | None = None,
    record_every: int = 1,
    progress: bool = False,
    params: Mapping[str, object] | None = None,
    x0: Mapping[str, object] | None = None,
    inputs: Mapping[str, object] | None = None,
    interpolate: bool | Mapping[str, bool] = True,
    engine: str = "auto",
) -> Result:
    """Simulate ``diagram`` from ``t = 0`` to ``t_final`` with a fixed step ``dt``.

    Parameters
    ----------
    diagram : Diagram or Block
    t_final, dt : float
        Seconds; the run takes ``t_final / dt`` steps, which must be a whole
        number up to rounding (``n_steps_for``), as must every sample period
        and delay of the diagram in steps of ``dt``.
    method : {"euler", "heun", "rk4"}
    record : str or list of str, optional
        Signal addresses to record; all leaf outputs when None. The Result
        lists them by the names given here; every other address of the same
        signal is an alias.
    record_every : int
        Record every that many steps. The record (samples x recorded values x
        8 bytes) is allocated before the run and must fit in the available
        memory; ``record`` and ``record_every`` make it smaller.
    progress : bool
        Show a tqdm progress bar.
    params : mapping, optional
        Parameter overrides ``{"block.param": value}``.
    x0 : mapping, optional
        Initial states ``{"block.state": value}`` (a state by its name,
        ``Block.state_names``) or ``{"block": [...]}`` (all its states); the
        blocks' own ``x0`` otherwise.
    inputs : mapping, optional
        Signals for the diagram's exposed inputs, ``{"r": (t, values)}`` with
        ``values`` of shape ``(len(t),)`` or ``(len(t), size)`` on a time grid
        covering ``[0, t_final]``, or ``{"r": f}`` with ``f(t)`` a scalar or
        an array of the input's size (see ``feed_inputs``). The Result records
        each as ``"r"`` too.
    interpolate : bool or mapping of str to bool
        How an input moves between its samples: True, linearly, evaluated at
        every Runge-Kutta stage (python-control's ``input_output_response``);
        False, held over each step from its value at the step's start. One
        value for every input, or one per input name.
    engine : {"auto", "compiled", "interpreted"}
        ``"compiled"`` runs one numba step loop (``systems.compiler``), with
        the same results; ``"auto"`` does so when the run is estimated to
        take longer interpreted than compiled, the compile included
        (``estimated_times``), and every block is compilable,
        and otherwise falls back to the interpreted engine, with an
        ``EngineFallbackWarning`` when it wanted to compile but could not.

    Returns
    -------
    Result
        ``result.info["engine"]`` says which engine ran.

    Raises
    ------
    DiagramError
        Ill-formed diagram, or a delay or sample period not a multiple of ``dt``.
    TypeError, ValueError
        An argument of the wrong type or value (``t_final`` not a whole number
        of steps); the message names it and what is valid.
    MemoryError
        The record does not fit in the available memory (before the run).
    SimulationError
        A non-finite value or a block guard; ``err.result`` holds the partial run.
    systems.compiler.NotCompilableError
        ``engine="compiled"`` with a Python-only block that is not discrete with
        held outputs (those run in Python at their sample hits), or a kernel numba rejects.

    Examples
    --------
    >>> from blocks import Constant, Integrator
    >>> d = Diagram()
    >>> _ = d.add("c", Constant(2.0)); _ = d.add("i", Integrator())
    >>> d.connect("c.y", "i.u")
    >>> float(simulate(d, 1.0, 0.125, engine="interpreted")["i.y"][-1])
    2.0
    """
    check_engine(engine)
    if inputs is not None:
        diagram = feed_inputs(diagram, inputs, t_final, dt, method, interpolate)
    plan, P, rec = set_up(diagram, t_final, dt, method, record, record_every, params)
    X0 = start_state(plan.sched, x0)
    hits = python_hits(plan, plan.n_steps)
    compiled = choose_engine(plan.sched, plan.n_steps * plan.method.stages, engine, python_hits=hits)
    if compiled is not None:
        return compiled.run(plan, P, plan.n_steps, progress, rec, X0)
    return interpreted.run(plan, P, plan.n_steps, progress, rec, X0)


def check_engine(engine, valid: Sequence[str] = ENGINES) -> None:
    """Raise a ValueError naming the valid engines unless ``engine`` is one of them.

    Examples
    --------
    >>> check_engine("auto")
    """
    if not isinstance(engine, str) or engine not in valid:
        raise ValueError(f"unknown engine {engine!r}; valid engines: {', '.join(valid)}")


def python_hits(plan: Plan, n_steps: int) -> int:
    """The sample hits of the Python-only discrete blocks in ``n_steps`` steps of ``plan``, hit 0 included."""
    return sum(
        n_steps // plan.period_steps[n] + 1 for n in compiler.python_only_blocks(plan.sched) if n in plan.period_steps
    )


def estimated_times(sched: Schedule, n_stage_evals: int, state: str, python_hits: int = 0) -> tuple[float, float]:
    """``(interpreted, compiled)``: the estimated seconds of a run with either engine, the compile included.

    Parameters
    ----------
    sched : Schedule
    n_stage_evals : int
        Steps times stages (times runs for a batch): the work repeated per leaf.
    state : {"hot", "warm", "cold", "python"}
        ``compiler.status``: what getting the compiled loop ready costs
        (``AUTO_THRESHOLDS``); ``"python"`` (it cannot be compiled), as
        ``"warm"``: the run for which ``"auto"`` warns that it falls back.
    python_hits : int
        Sample hits of the Python-only blocks in the run, each a return from
        the compiled loop (``PYTHON_HIT_COST``); their kernels cost the same in
        both engines and are left out.

    Examples
    --------
    >>> from blocks import Gain
    >>> interpreted, compiled = estimated_times(Schedule.build(Gain(1.0)), 4000, "cold")
    >>> round(interpreted, 6), round(compiled, 6)
    (0.01, 10.00002)
    """
    leaf_evals = n_stage_evals * len(sched.leaves)
    ready = AUTO_THRESHOLDS["warm" if state == "python" else state]
    return leaf_evals * INTERPRETED_CALL_COST, ready + leaf_evals * COMPILED_CALL_COST + python_hits * PYTHON_HIT_COST


def choose_engine(
    sched: Schedule, n_stage_evals: int, engine: str = "auto", python_hits: int = 0
) -> CompiledDiagram | None:
    """The compiled diagram to run ``sched`` with, or None for the interpreted engine.

    ``n_stage_evals`` is steps times stages (times runs for a batch), the
    work the interpreted engine would repeat per leaf; ``python_hits`` the
    sample hits of Python-only blocks in it. ``"auto"`` compiles when the
    interpreted run is estimated to take longer than the compiled one, the
    compile included (``estimated_times``).

    Examples
    --------
    >>> from blocks import Gain
    >>> choose_engine(Schedule.build(Gain(1.0)), 10) is None
    True
    """
    if engine == "interpreted":
        return None
    if engine == "compiled":
        return compiler.compile_diagram(sched)
    state = compiler.status(sched)
    interpreted, compiled = estimated_times(sched, n_stage_evals, state, python_hits)
    if interpreted <= compiled:  # for "python": warn only when a warm loop would have paid
        return None
    try:
        return compiler.compile_diagram(sched, untrusted="memory")  # for "python", only to raise why it cannot
    except compiler.NotCompilableError as err:
        warnings.warn(f"engine='auto': running interpreted, {err}", EngineFallbackWarning, stacklevel=3)
        return None


__all__ = [
    "simulate",
    "check_engine",
    "choose_engine",
    "estimated_times",
    "python_hits",
    "feed_inputs",
    "n_steps_for",
    "DiagramError",
    "EngineFallbackWarning",
    "SimulationError",
]


# -- inputs from data: the diagram fed by Playback blocks ---------------------------------------

#: The name of the sub-diagram of Playback blocks ``feed_inputs`` adds (``"inputs_1"``, ... if taken).
INPUTS_BLOCK = "inputs"


def feed_inputs(
    diagram: Diagram | Block,
    inputs: Mapping[str, object],
    t_final: float,
    dt: float,
    method: str = "rk4",
    interpolate: bool | Mapping[str, bool] = True,
) -> Diagram:
    """``diagram`` with exposed inputs fed from data: a new diagram, the same blocks, names and wiring.

    Each input ``"r"`` of ``inputs`` is played by a ``blocks.Playback`` named
    ``"inputs.r"`` (in a sub-diagram ``INPUTS_BLOCK``) feeding the input's
    targets, and exposed as output ``"r"`` (unless the diagram exposes an
    output of that name), so ``simulate`` runs the result with either engine
    and the compiler as any diagram. Inputs not in ``inputs`` stay exposed.
    A bare Block's input ports are its exposed inputs (it is named ``"block"``).

    ``(t, values)`` is played as given: held, each value from its time on;
    interpolated, linearly between the samples. A callable ``f(t)`` is
    sampled where the run reads it: at every step (held) or at every stage
    time ``t_k + c_s dt`` of ``method`` (interpolated, so exact there up to
    the rounding of time); it is called once with the array of those times
    when that gives the same values as single calls at both ends.

    Raises
    ------
    DiagramError
        An input name the diagram does not expose.
    ValueError
        A time grid not covering ``[0, t_final]`` or not increasing, values of
        the wrong shape, non-finite values; the message names the input.

    Examples
    --------
    >>> from blocks import Integrator
    >>> d = Diagram(); _ = d.add("i", Integrator()); d.expose_input("r", "i.u")
    >>> res = simulate(d, 1.0, 0.25, inputs={"r": ([0.0, 1.0], [0.0, 2.0])}, engine="interpreted")
    >>> round(float(res["i.y"][-1]), 12), res["r"].tolist()  # the integral of 2 t
    (1.0, [0.0, 0.5, 1.0, 1.5, 2.0])
    """
    d = _as_diagram(diagram)
    if not isinstance(inputs, Mapping):
        raise TypeError(f"inputs must be a mapping {{'input name': (t, values) or f(t)}}, got {type(inputs).__name__}")
    held = _held(inputs, interpolate)
    players = Diagram()
    for name, signal in inputs.items():
        if name not in d.exposed_inputs:
            exposed = list(d.exposed_inputs)
            raise DiagramError(
                f"inputs: the diagram exposes no input {name!r}"
                + (suggest(str(name), exposed) if exposed else "; it exposes none (expose_input(name, 'block.port'))")
            )
        size = d.input_port(name).size
        t, values = _input_table(name, signal, size, t_final, dt, method, held[name])
        players.add(name, Playback(t, values, hold=held[name]))
        players.expose_output(name, f"{name}.y")
    return _fed_twin(d, players)


def _as_diagram(diagram: Diagram | Block) -> Diagram:
    """A Diagram as it is; a Block as the one-block diagram ``"block"`` exposing its ports by their names."""
    if isinstance(diagram, Diagram):
        return diagram
    if not isinstance(diagram, Block):
        raise DiagramError(f"expected a Diagram or a Block, got {type(diagram).__name__}")
    d = Diagram()
    d.add("block", diagram)
    for p in diagram.inputs:
        d.expose_input(p.name, f"block.{p.name}")
    for p in diagram.outputs:
        d.expose_output(p.name, f"block.{p.name}")
    return d


def _held(inputs: Mapping, interpolate) -> dict[str, bool]:
    """Per input, whether it is held (``interpolate`` False for it)."""
    if isinstance(interpolate, (bool, np.bool_)):
        return {name: not interpolate for name in inputs}
    if not isinstance(interpolate, Mapping):
        raise TypeError(f"interpolate must be True, False or a mapping of input names to them, got {interpolate!r}")
    unknown = [n for n in interpolate if n not in inputs]
    if unknown:
        raise ValueError(f"interpolate names {unknown}, which are not in inputs ({list(inputs)})")
    for n, v in interpolate.items():
        if not isinstance(v, (bool, np.bool_)):
            raise TypeError(f"interpolate[{n!r}] must be True or False, got {v!r}")
    return {name: not interpolate.get(name, True) for name in inputs}


def _input_table(name: str, signal, size: int, t_final: float, dt: float, method: str, held: bool):
    """The Playback table ``(t, values (n, size))`` of input ``name``, checked."""
    who = f"inputs[{name!r}]"
    if callable(signal):
        t = _sample_times(t_final, dt, method, held)
        values = _sample(who, signal, t, size)
    elif isinstance(signal, (tuple, list)) and len(signal) == 2:
        t = np.asarray(signal[0], dtype=float)
        values = np.asarray(signal[1], dtype=float)
        if t.ndim != 1 or t.size < 1:
            raise ValueError(f"{who}: the times must be a 1-D array of at least one sample, got shape {t.shape}")
        if not np.all(np.isfinite(t)) or (t.size > 1 and not np.all(np.diff(t) > 0)):
            raise ValueError(f"{who}: the times must be finite and strictly increasing")
        if not (reached(0.0, t[0]) and reached(t[-1], float(t_final))):
            raise ValueError(
                f"{who}: the time grid covers [{t[0]:g}, {t[-1]:g}] s, which does not cover the run "
                f"[0, {float(t_final):g}] s; give samples from t <= 0 to t >= t_final"
            )
        values = _shaped(who, values, t.size, size)
    else:
        raise TypeError(f"{who} must be (t, values) or a callable f(t), got {type(signal).__name__}")
    bad = ~np.all(np.isfinite(values), axis=1)
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{who}: non-finite value {values[j].tolist()} at t = {t[j]:g} s (sample {j})")
    return t, values


def _shaped(who: str, values: np.ndarray, n: int, size: int) -> np.ndarray:
    """``values`` as ``(n, size)``, or a ValueError saying which shapes are valid."""
    if values.shape in ((n,), (n, 1)) and size == 1:
        return values.reshape(n, 1)
    if values.shape == (n, size):
        return values
    hint = "; transpose it (.T): one row per sample" if values.shape == (size, n) else ""
    valid = f"({n},) or ({n}, 1)" if size == 1 else f"({n}, {size})"
    raise ValueError(f"{who}: values of shape {values.shape} for {n} samples of an input of size {size}: "
                     f"expected {valid}{hint}")  # fmt: skip


def _sample_times(t_final: float, dt: float, method: str, held: bool) -> np.ndarray:
    """Where a run reads a callable input: every step ``k dt`` (held), or every stage time too."""
    n = n_steps_for(t_final, dt)
    k = np.arange(n + 1, dtype=float)
    if held:
        return k * dt
    fractions = sorted({float(c) for c in get_method(method).c if 0.0 < c < 1.0})
    grid = np.concatenate([k * dt] + [k[:-1] * dt + c * dt for c in fractions])  # as the engines add them
    return np.sort(grid)


def _sample(who: str, f: Callable, t: np.ndarray, size: int) -> np.ndarray:
    """``f`` at the times ``t``, ``(len(t), size)``: one call on the array when it agrees with single calls."""

    def one(ti: float) -> np.ndarray:
        try:
            v = np.asarray(f(ti), dtype=float)
        except Exception as err:
            raise ValueError(f"{who}: f({ti:g}) raised {type(err).__name__}: {err}") from err
        if v.size != size:
            raise ValueError(f"{who}: f({ti:g}) gave {v.size} value(s); the input has size {size}")
        return v.ravel()

    ends = np.array([one(t[0]), one(t[-1])])
    try:
        with np.errstate(all="ignore"):
            v = np.asarray(f(t), dtype=float)
        v = v.reshape(t.size, size) if v.shape in ((t.size,), (t.size, size)) else None
    except Exception:  # a function of a scalar only: called once per time below
        v = None
    if v is not None and np.allclose(v[[0, -1]], ends, rtol=1e-12, atol=0.0, equal_nan=True):
        return v
    return np.array([one(ti) for ti in t]).reshape(t.size, size)


def _fed_twin(d: Diagram, players: Diagram) -> Diagram:
    """``d``'s blocks, wiring and exposed ports, its inputs named in ``players`` fed from there."""
    w = Diagram()
    for name, blk in d.blocks.items():
        w.add(name, blk)
    for src, dst in d.connections:
        w.connect(src, dst)
    host = INPUTS_BLOCK
    n = 0
    while host in d.blocks:
        n += 1
        host = f"{INPUTS_BLOCK}_{n}"
    w.add(host, players)
    for name, targets in d.exposed_inputs.items():
        if name in players.exposed_outputs:
            w.connect(f"{host}.{name}", *targets)
        else:
            w.expose_input(name, *targets)
    for name, src in d.exposed_outputs.items():
        w.expose_output(name, src)
    for name in players.exposed_outputs:
        if name not in w.exposed_outputs:
            w.expose_output(name, f"{host}.{name}")
    return w
