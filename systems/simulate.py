"""``simulate``: run a diagram with the interpreted engine or the compiled step loop, whichever pays.

The two engines share their set-up, their record and their errors
(``systems.runtime``) and compute the same numbers: the interpreted engine
(``systems.interpreted``) is the reference semantics, and the compiled loop
(``systems.compiler``, ``docs/compiler.md``) replays it in one numba function
generated from the schedule. ``engine="auto"`` picks by the run's length.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

from . import compiler, interpreted
from .compiler import CompiledDiagram
from .diagram import Diagram
from .errors import DiagramError, SimulationError
from .result import Result
from .runtime import n_steps_for, set_up
from .schedule import Schedule

ENGINES = ("auto", "compiled", "interpreted")

#: ``engine="auto"`` compiles when the interpreted run is estimated to take
#: longer than this many seconds, by the state of the compiled loop: in this
#: process already, on disk (numba loads it in well under a second), or not
#: at all (a cold compile takes seconds).
AUTO_THRESHOLDS = {"hot": 0.05, "warm": 1.0, "cold": 10.0}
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
    engine : {"auto", "compiled", "interpreted"}
        ``"compiled"`` runs one numba step loop (``systems.compiler``), with
        the same results; ``"auto"`` does so when the run is long enough to
        pay for compiling (``AUTO_THRESHOLDS``) and every block is compilable,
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
        ``engine="compiled"`` with a Python-only block or a kernel numba rejects.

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
    plan, P, rec = set_up(diagram, t_final, dt, method, record, record_every, params)
    compiled = choose_engine(plan.sched, plan.n_steps * plan.method.stages, engine)
    if compiled is not None:
        return compiled.run(plan, P, plan.n_steps, progress, rec)
    return interpreted.run(plan, P, plan.n_steps, progress, rec)


def check_engine(engine, valid: Sequence[str] = ENGINES) -> None:
    """Raise a ValueError naming the valid engines unless ``engine`` is one of them.

    Examples
    --------
    >>> check_engine("auto")
    """
    if not isinstance(engine, str) or engine not in valid:
        raise ValueError(f"unknown engine {engine!r}; valid engines: {', '.join(valid)}")


def choose_engine(sched: Schedule, n_stage_evals: int, engine: str = "auto") -> CompiledDiagram | None:
    """The compiled diagram to run ``sched`` with, or None for the interpreted engine.

    ``n_stage_evals`` is steps times stages (times runs for a batch), the
    work the interpreted engine would repeat per leaf.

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
    estimate = n_stage_evals * len(sched.leaves) * INTERPRETED_CALL_COST
    state = compiler.status(sched)
    if state == "python" and estimate <= AUTO_THRESHOLDS["warm"]:
        return None
    if state != "python" and estimate <= AUTO_THRESHOLDS[state]:
        return None
    try:
        return compiler.compile_diagram(sched)  # for "python", only to raise why it cannot
    except compiler.NotCompilableError as err:
        warnings.warn(f"engine='auto': running interpreted, {err}", EngineFallbackWarning, stacklevel=3)
        return None


__all__ = [
    "simulate",
    "check_engine",
    "choose_engine",
    "n_steps_for",
    "DiagramError",
    "EngineFallbackWarning",
    "SimulationError",
]
