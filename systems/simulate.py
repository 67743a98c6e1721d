"""The interpreted fixed-step, multi-rate scheduler.

One step from ``t_k`` to ``t_k + dt`` (see ``docs/architecture.md``):

1. For each Runge-Kutta stage ``s`` at ``t_k + c_s dt``: form the stage state,
   load the delayed inputs of stage ``s`` from the ring buffers, evaluate the
   outputs in feedthrough order (a held discrete block only at a sample hit,
   at stage 0), gather every block's inputs, store the delay-line inputs of
   this stage and evaluate the derivatives.
2. At stage 0 only: check guards and finiteness, record, and keep the inputs
   ``u(t_k)`` for the discrete updates.
3. Combine the stage derivatives into the new continuous state, and advance
   the discrete states that had a hit at ``t_k`` from ``x[k]`` and ``u(t_k)``.
   Held outputs were computed from the state before the update, so
   ``y[k] = C x[k] + D u(t_k)`` as in ``scipy.signal.dlsim``.

``_run`` is the reference semantics. ``simulate(..., engine="compiled")`` runs
the same steps in one numba loop generated from the schedule
(``systems.compiler``, ``docs/compiler.md``); ``engine="auto"`` picks by run length.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from blocks.base import no_derivative, no_output

from .diagram import Diagram
from .errors import DiagramError, SimulationError
from .methods import method as get_method
from .methods import seconds, step_count, step_size, whole_steps
from .result import Result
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


def _describe(leaf) -> str:
    return f"block {leaf.name!r} ({leaf.block.kind})"


class Plan:
    """A schedule bound to a step ``dt`` and a method: integer step counts, recording.

    With ``t_final``, ``n_steps`` is the run's step count. Every sample period,
    delay and ``t_final`` must be a whole number of steps; the error for one
    that is not suggests a ``dt`` valid for all of them.
    """

    def __init__(
        self, sched: Schedule, dt: float, method: str, record, record_every: int, t_final: float | None = None
    ) -> None:
        self.sched = sched
        self.dt = dt = step_size(dt)
        self.method = get_method(method)
        whole = isinstance(record_every, (int, np.integer)) or (
            isinstance(record_every, (float, np.floating)) and float(record_every).is_integer()
        )
        if not whole or isinstance(record_every, (bool, np.bool_)) or record_every < 1:
            raise ValueError(
                f"record_every must be an integer >= 1 (record every that many steps), got {record_every!r}"
            )
        self.record_every = int(record_every)
        periods = {leaf.name: leaf.block.sample_period for leaf in sched.leaves if leaf.state_kind == "discrete"}
        grid = [T for T in periods.values() if T is not None] + [line.delay for line in sched.delays]
        self.n_steps = None
        if t_final is not None:
            self.n_steps = step_count(t_final, dt, grid)
            grid.append(float(t_final))
        self.period_steps = {
            name: 1 if T is None else whole_steps(T, dt, f"{_describe(sched.leaf(name))}: sample_period", grid)
            for name, T in periods.items()
        }
        self.delay_steps = [
            whole_steps(line.delay, dt, f"block {line.leaf!r}: delay of input {line.port!r}", grid)
            for line in sched.delays
        ]
        self._plan_record(sched, record)

    def _plan_record(self, sched: Schedule, record) -> None:
        """The names recorded (as the user gave them), their slices of the signals, and every alias of them."""
        if record is None:
            self.record_names = [f"{lf.name}.{p.name}" for lf in sched.leaves for p in lf.block.outputs]
            self.aliases = {a: f"{ln}.{p}" for a, (ln, p) in sched.flat.aliases.items()}
            canon = self.record_names
        else:
            names = [record] if isinstance(record, str) else list(record) if isinstance(record, Iterable) else None
            if names is None or not all(isinstance(a, str) for a in names):
                raise TypeError(f"record must be a signal name or a list of signal names, got {record!r}")
            named = {}  # canonical leaf output -> the first name given for it
            for addr in names:
                named.setdefault(sched.signal(addr)[0], addr)
            self.record_names, canon = list(named.values()), list(named)
            self.aliases = {}
            for a, (ln, p) in sched.flat.aliases.items():  # every address of a recorded signal, both ways
                name = named.get(f"{ln}.{p}")
                if name is not None and a != name:
                    self.aliases[a] = name
        self.record_slices = [sched.signal(n)[1] for n in canon]
        self.record_index = np.concatenate(
            [np.arange(s.start, s.stop) for s in self.record_slices] or [np.zeros(0, int)]
        )

    def record_rows(self, n_steps: int) -> int:
        """Samples recorded by a run of ``n_steps``: at ``k = 0, record_every, ...``."""
        return n_steps // self.record_every + 1


def _params(sched: Schedule, params: Mapping | None) -> np.ndarray:
    """The parameter vector with ``params`` (``{"block.param": value}``) applied.

    Each override passes the checks of its block's construction: its size,
    the parameter's declared check, its structure, and after all overrides
    the block's relations between parameters. Errors name the block's path.
    """
    P = sched.initial_params()
    touched = {}
    for addr, value in (params or {}).items():
        s = sched.param_index(addr)
        head, _, name = addr.rpartition(".")
        leaf = sched.leaf(head)
        try:
            v = np.full(0, np.nan) if isinstance(value, (str, bytes)) else np.asarray(value, dtype=float).ravel()
        except (TypeError, ValueError):
            v = np.full(0, np.nan)
        if v.size != s.stop - s.start or not np.all(np.isfinite(v)):
            valid = leaf.block.param_checks[name].valid
            valid = "" if valid == "finite" else f" ({valid})"
            raise ValueError(f"parameter {addr!r} takes {s.stop - s.start} finite value(s){valid}, got {value!r}")
        if not np.array_equal(v, P[s]):
            _check_not_structural(sched, addr)
        P[s] = leaf.block.check_param(name, v, _describe(leaf))
        touched[head] = leaf
    for leaf in touched.values():
        leaf.block.check_relations(P[leaf.p], _describe(leaf))
    return P


def _check_not_structural(sched: Schedule, addr: str) -> None:
    """Refuse a new value of parameter ``addr`` that the schedule, built from the block, cannot honour.

    The block says which parameters are structure (``Block.structural_change``):
    a state-space size, a nonzero ``D`` on a block declared without direct
    feedthrough (the execution order would be wrong), a delay length (the ring
    buffers are sized from the block's ``delays``).
    """
    head, _, name = addr.rpartition(".")
    blk = sched.leaf(head).block
    what = blk.structural_change(name)
    if what is not None:
        raise DiagramError(
            f"parameter {addr!r} of block {head!r} ({blk.kind}) sets {what}; build the block with the new value instead"
        )


def n_steps_for(t_final: float, dt: float) -> int:
    """The number of steps of a run, ``t_final / dt``, which must be whole up to rounding (``methods.step_count``).

    Examples
    --------
    >>> n_steps_for(0.3, 0.1)
    3
    >>> n_steps_for(1.0, 0.35)
    Traceback (most recent call last):
    ...
    ValueError: t_final = 1 s is 2.85714 steps of dt = 0.35 s; it must be a whole number of steps: use 0.7 or 1.05 s, ...
    """
    return step_count(t_final, dt)


def _first_nonfinite(sched: Schedule, sig, xc, xd, ub=None) -> tuple[str, str, str] | None:
    """The block to blame for a non-finite value: ``(leaf, port or None, description)``.

    With the inputs ``ub`` known, the first block whose output is non-finite
    while its inputs and state are finite is where the value arose (an
    integrator fed by it only inherits it); failing that, the first
    non-finite output or state in execution order.
    """
    if ub is not None:
        for leaf in sched.leaves:
            x = xc if leaf.state_kind == "continuous" else xd
            if not (np.all(np.isfinite(ub[leaf.u])) and np.all(np.isfinite(x[leaf.x]))):
                continue
            for port, s in leaf.out_index.items():
                if not np.all(np.isfinite(sig[s])):
                    return leaf.name, port, f"non-finite output {leaf.name}.{port} of {_describe(leaf)}"
    for leaf in sched.leaves:
        for port, s in leaf.out_index.items():
            if not np.all(np.isfinite(sig[s])):
                return leaf.name, port, f"non-finite output {leaf.name}.{port} of {_describe(leaf)}"
        x = xc if leaf.state_kind == "continuous" else xd
        if not np.all(np.isfinite(x[leaf.x])):
            bad = int(np.flatnonzero(~np.isfinite(x[leaf.x]))[0])
            return leaf.name, None, f"non-finite state {leaf.block.state_names[bad]!r} of {_describe(leaf)}"
    return None


#: numpy's names of floating-point events (``np.seterrcall``), as a divergence error says them
_FP_EVENTS = {
    "overflow": "a floating-point overflow",
    "divide by zero": "a division by zero",
    "invalid value": "an invalid operation (nan)",
}


def _how_it_arose(plan: Plan, P: np.ndarray, name: str, t: float, xc, xd, ub) -> str:
    """What made leaf ``name``'s value non-finite, as ``": ..."``; ``""`` when it only inherited one.

    A non-finite state overflowed (inf) or met an invalid operation (nan). A
    non-finite output from finite inputs and state is evaluated again, in
    Python, to hear numpy name the event; the same in both engines, which
    stopped at the same values.
    """
    leaf = plan.sched.leaf(name)
    x = (xc if leaf.state_kind == "continuous" else xd)[leaf.x]
    if not np.all(np.isfinite(x)):
        i = int(np.flatnonzero(~np.isfinite(x))[0])
        state = leaf.block.state_names[i]
        how = f"overflowed to {x[i]}" if np.isinf(x[i]) else "became nan (an invalid operation)"
        return f": the state {state!r} of {_describe(leaf)} {how}"
    u = ub[leaf.u]
    if not np.all(np.isfinite(u)) or leaf.block.output is no_output:
        return ""
    events = []
    with np.errstate(
        over="call", divide="call", invalid="call", under="ignore", call=lambda kind, _: events.append(kind)
    ):
        try:
            leaf.block.output(t, x.copy(), u.copy(), P[leaf.p].copy(), np.zeros(leaf.y.stop - leaf.y.start))
        except ArithmeticError as err:  # math.exp and the like raise where numpy gives inf
            events.append(f"{type(err).__name__}: {err}")
        except Exception:  # the kernel cannot run on its own here: no more to say
            return ""
    if not events:
        return ""
    return f": {_FP_EVENTS.get(events[0], events[0])} in {_describe(leaf)}"


def divergence_error(plan: Plan, P: np.ndarray, k: int, sig, xc, xd, ub, partial: Result) -> SimulationError:
    """The SimulationError of a run found non-finite at step ``k`` (the same for both engines)."""
    t = k * plan.dt
    name, port, what = _first_nonfinite(plan.sched, sig, xc, xd, ub)
    how = _how_it_arose(plan, P, name, t, xc, xd, ub)
    return SimulationError(
        f"{what} at t = {t:.6g} s (step {k}); the run diverged{how}", t=t, block=name, port=port, result=partial
    )


def guard_error(plan: Plan, leaf_index: int, code: float, k: int, partial: Result) -> SimulationError:
    """The SimulationError of a block's guard returning ``code`` at step ``k`` (the same for both engines)."""
    leaf = plan.sched.leaves[leaf_index]
    t = k * plan.dt
    msg = leaf.block.guard_messages.get(int(code), f"guard code {code}")
    return SimulationError(
        f"{_describe(leaf)} stopped the run at t = {t:.6g} s (step {k}): {msg}", t=t, block=leaf.name, result=partial
    )


# -- the record: allocated once, checked first, viewed by the Result ------------------------


def available_memory() -> int | None:
    """Bytes this process can still allocate: the system's available memory, within its cgroup's limit.

    None when neither is known (Linux's ``/proc`` and cgroup files are read);
    then no record is refused for its size before numpy tries.

    Examples
    --------
    >>> m = available_memory(); m is None or m >= 0
    True
    """
    found = []
    try:
        with open("/proc/meminfo") as fh:
            found += [int(ln.split()[1]) * 1024 for ln in fh if ln.startswith("MemAvailable:")]
    except (OSError, ValueError, IndexError):
        pass
    for limit, usage in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),  # cgroup v2
        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes"),  # v1
    ):
        try:
            with open(limit) as a, open(usage) as b:
                cap, used = a.read().strip(), int(b.read())
        except (OSError, ValueError):
            continue
        if cap.isdigit():
            found.append(max(0, int(cap) - used))
    return min(found) if found else None


def _size(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if n < 1024:
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} TiB"


def record_buffer(plan: Plan, n_steps: int, runs: int | None = None) -> np.ndarray:
    """The zeroed record of a run, ``(samples, values)``, or of ``runs`` runs, ``(runs, samples, values)``.

    The engines write each sample into it once, and the Results view it (no
    copy). Its size is checked first against ``available_memory()``: a record
    that cannot fit fails at once, with its size and the fix, not after the run.

    Examples
    --------
    >>> from blocks import Gain
    >>> record_buffer(Plan(Schedule.build(Gain(1.0)), 0.1, "rk4", None, 1, t_final=1.0), 10).shape
    (11, 1)
    """
    rows, cols, r = plan.record_rows(n_steps), plan.record_index.size, runs or 1
    need = 8 * r * rows * (cols + 1)  # the samples, and each run's time grid
    avail = available_memory()
    if avail is None or need <= avail:
        try:
            return np.zeros((rows, cols) if runs is None else (runs, rows, cols))
        except MemoryError:
            pass
    per = 8 * r * (cols + 1)  # bytes per recorded sample
    fit = (avail or 0) // per - 1  # samples after the first that would fit
    every = f"; record_every >= {-(-n_steps // fit)} would fit" if fit >= 1 and cols else ""
    have = "could not be allocated" if avail is None or need <= avail else f"is more than the {_size(avail)} available"
    raise MemoryError(
        f"the record of {'this run' if runs is None else f'these {runs} runs'} needs {_size(need)} "
        f"({rows} samples x {cols} recorded values{'' if runs is None else f' x {runs} runs'} x 8 bytes), which "
        f"{have}: record fewer signals (record=[...]) or one sample every N steps (record_every=N{every})"
    )


def make_result(plan: Plan, rec: np.ndarray, n: int, info: dict) -> Result:
    """The Result of the first ``n`` samples of record ``rec``: each signal is a view of it, not a copy.

    ``rec`` is one run's record, or a batch's with a leading run axis (``record_buffer``).
    """
    t = np.arange(n) * plan.record_every * plan.dt
    data, col = {}, 0
    for name, s in zip(plan.record_names, plan.record_slices):
        w = s.stop - s.start
        data[name] = rec[..., :n, col] if w == 1 else rec[..., :n, col : col + w]  # (runs,) samples, (width)
        col += w
    return Result(t, data, plan.aliases, info)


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
    seconds("t_final", t_final)  # the arguments' types, before any work on the diagram
    step_size(dt)
    sched = Schedule.build(diagram)
    sched.check_connected()
    plan = Plan(sched, dt, method, record, record_every, t_final=t_final)
    P = _params(sched, params)
    rec = record_buffer(plan, plan.n_steps)  # before compiling or running: a record too large fails now
    compiled = choose_engine(sched, plan.n_steps * plan.method.stages, engine)
    if compiled is not None:
        return compiled.run(plan, P, plan.n_steps, progress, rec)
    return _run(plan, P, plan.n_steps, progress, rec)


def check_engine(engine, valid: Sequence[str] = ENGINES) -> None:
    """Raise a ValueError naming the valid engines unless ``engine`` is one of them.

    Examples
    --------
    >>> check_engine("auto")
    """
    if not isinstance(engine, str) or engine not in valid:
        raise ValueError(f"unknown engine {engine!r}; valid engines: {', '.join(valid)}")


def choose_engine(sched: Schedule, n_stage_evals: int, engine: str = "auto"):
    """The compiled diagram to run ``sched`` with, or None for the interpreted engine.

    ``n_stage_evals`` is steps times stages (times runs for a batch), the
    work the interpreted engine would repeat per leaf.

    Examples
    --------
    >>> from blocks import Gain
    >>> choose_engine(Schedule.build(Gain(1.0)), 10) is None
    True
    """
    from . import compiler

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


def _index(idx: np.ndarray, scalar: bool = True):
    """``idx`` as the cheapest equivalent numpy index: an int (if ``scalar``), a slice, or the array itself."""
    idx = np.asarray(idx, dtype=np.intp)
    if scalar and idx.size == 1:
        return int(idx[0])
    if idx.size and np.all(np.diff(idx) == 1):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def _gather(dst: np.ndarray, src: np.ndarray):
    """``(dst, src)`` indices for ``ub[dst] = sig[src]``, as slices or ints when they are runs."""
    if dst.size == 0:
        return None, None
    d, s = _index(dst), _index(src)
    if isinstance(d, np.ndarray) or isinstance(s, np.ndarray):
        return np.asarray(dst, np.intp), np.asarray(src, np.intp)
    return d, s


def _run(plan: Plan, P: np.ndarray, n_steps: int, progress: bool, rec: np.ndarray | None = None) -> Result:
    """The reference semantics of a run; ``systems.codegen`` replays it statement by statement.

    The loops are specialised at set-up (slices for contiguous copies, per
    stage call lists, no zero Butcher coefficients, no calls of empty kernels,
    and after stage 0 no calls of blocks whose outputs no block reads,
    ``Schedule.read_signals``, whose input copies join the late gather there)
    but do the same floating-point operations in the
    same order as the plain formulation in the module docstring.

    ``rec`` is the record to write (``record_buffer``), allocated here if None.
    numpy's floating-point warnings are not printed: a divergence error says
    what happened, and a run that stays finite warns once at its end.
    """
    events = _FloatingPointEvents()
    with np.errstate(over="call", divide="call", invalid="call", call=events):
        res = _steps(plan, P, n_steps, progress, rec)
    events.report()
    return res


class _FloatingPointEvents:
    """numpy's floating-point events in an interpreted run (``np.seterrcall``): counted, the first located."""

    def __init__(self) -> None:
        self.count, self.first = 0, None

    def __call__(self, kind: str, flag: int) -> None:
        self.count += 1
        if self.first is None:
            frame = run = sys._getframe(1)  # the kernel (or helper) where it happened
            while run is not None and run.f_code is not _steps.__code__:
                run = run.f_back
            t = run.f_locals.get("t") if run is not None else None
            self.first = kind, f"{frame.f_code.co_qualname} ({frame.f_globals.get('__name__')})", t

    def report(self) -> None:
        if self.first is not None:
            kind, where, t = self.first
            when = "" if t is None else f" at t = {t:.6g} s"
            warnings.warn(
                f"numpy reported {self.count} floating-point event(s) in the run, the first {kind} in {where}"
                f"{when}; the run stayed finite",
                RuntimeWarning,
                stacklevel=4,
            )


def _steps(plan: Plan, P: np.ndarray, n_steps: int, progress: bool, rec: np.ndarray | None) -> Result:
    """``_run``'s loop."""
    sched, m, dt = plan.sched, plan.method, plan.dt
    S = m.stages
    NS, NC = sched.n_signals, sched.n_cont
    # sig, xc and xd are views of one buffer: the finite check is then one sum (its order does
    # not matter: a sum is finite unless a term is not or it overflows, which the exact search clears)
    checked = np.zeros(NS + NC + sched.n_disc)
    sig, xc, xd = checked[:NS], checked[NS : NS + NC], checked[NS + NC :]
    xc[:], xd[:] = sched.initial_states()
    ub = np.zeros(sched.n_inputs)
    xs = xc.copy()
    xn = xd.copy()
    ub0 = ub.copy()  # inputs at t_k, for the discrete updates at the end of the step
    kst = np.zeros((S, sched.n_cont))
    empty = np.zeros(0)

    read = sched.read_signals()
    first_calls, later_calls, upd_calls, guards = [], [], [], []
    gathered_late = []  # (dst, src) of fed blocks skipped after stage 0: copied with the late gather there
    # unheld discrete outputs read their state at every stage, so x[k+1] computed at the end of a
    # hit step shows only from the next hit on: x[k] holds over the whole sample period
    commits = []
    der_calls = [[] for _ in range(S)]
    for leaf in sched.leaves:
        blk = leaf.block
        cont = leaf.state_kind == "continuous"
        xv = xs[leaf.x] if cont else (xd[leaf.x] if leaf.state_kind == "discrete" else empty)
        uv, pv, yv = ub[leaf.u], P[leaf.p], sig[leaf.y]
        T = plan.period_steps.get(leaf.name, 0)
        fed = leaf.gather_dst.size and blk.has_feedthrough()
        gd, gs = _gather(leaf.gather_dst, leaf.gather_src) if fed else (None, None)
        held = T if blk.hold_output else 0
        out = None if blk.output is no_output else blk.output
        # a held discrete output runs at stage 0 of its hits only
        if out is not None or gd is not None:
            first_calls.append((out, xv, uv, pv, yv, gd, gs, held))
        # after stage 0 only outputs some block reads are needed (the check and the record are done)
        if not any(j in read for j in range(leaf.y.start, leaf.y.stop)):
            out = None
        if not held and out is not None:
            later_calls.append((out, xv, uv, pv, yv, gd, gs))
        elif not held and gd is not None:
            # nothing reads the block's own inputs before the derivatives, and each signal is written
            # once per stage: the same values as gathering before its (skipped) output
            gathered_late.append((leaf.gather_dst, leaf.gather_src))
        if cont and blk.derivative is not no_derivative:
            for s in range(S):
                der_calls[s].append((blk.derivative, xv, uv, pv, kst[s][leaf.x]))
        elif T:
            xnv = xn[leaf.x]
            upd_calls.append((blk.update, xv, ub0[leaf.u], pv, xnv, T, blk.hold_output))
            if not blk.hold_output:
                commits.append((xv, xnv, T))
        if blk.guard is not None:
            guards.append((blk.guard, xv, uv, pv, sched.leaves.index(leaf)))
    late = [sched.late_gather()]  # what fed blocks already gathered is not copied twice
    late_gathers = []  # at stage 0, then at the later stages
    for pairs in (late, late + gathered_late):
        dst = np.concatenate([d for d, _ in pairs])
        src = np.concatenate([s for _, s in pairs])
        order = np.argsort(dst, kind="stable")  # destinations are distinct: any order writes the same
        late_gathers.append(_gather(dst[order], src[order]))
    lines = []
    for line, N in zip(sched.delays, plan.delay_steps):
        src, dst = _index(line.src, False), _index(line.dst, False)
        lines.append((src, dst, N, np.zeros((N, S, line.src.size)), line.initial))
    # xs = xc + sum_j (dt a_sj) k_j over the nonzero a_sj, in j order, as the plain loop does
    combos = [[(dt * m.a[s, j], kst[j]) for j in range(s) if m.a[s, j] != 0.0] for s in range(S)]
    weights = [(dt * m.b[s], kst[s]) for s in range(S)]
    has_cont = NC > 0
    tmp = np.zeros(NC)
    mul, add = np.multiply, np.add

    re = plan.record_every
    if rec is None:
        rec = record_buffer(plan, n_steps)
    ridx = plan.record_index
    record_all = np.array_equal(ridx, np.arange(sched.n_signals))
    n_rec = 0
    info = {"dt": dt, "method": m.name, "engine": "interpreted", "steps": n_steps}
    c = m.c
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_steps, unit="step", mininterval=0.5)
    tick = max(1, n_steps // 200)
    isfinite = np.isfinite
    take = np.take

    for k in range(n_steps + 1):
        t = k * dt
        last = k == n_steps
        if k:
            for xv, xnv, T in commits:
                if k % T == 0:
                    xv[:] = xnv
        for s in range(1 if last else S):
            ts = t + c[s] * dt
            if has_cont:
                # the same roundings as xs = xc; xs += coef * kj, without the temporaries
                base = xc
                for coef, kj in combos[s]:
                    mul(kj, coef, out=tmp)
                    add(base, tmp, out=xs)
                    base = xs
                if base is xc:
                    xs[:] = xc
            for _src, dst, N, buf, init in lines:
                ub[dst] = buf[k % N, s] if k >= N else init
            if s == 0:
                for fn, xv, uv, pv, yv, gd, gs, T in first_calls:
                    if T and k % T:
                        continue
                    if gd is not None:
                        ub[gd] = sig[gs]
                    if fn is not None:
                        fn(ts, xv, uv, pv, yv)
            else:
                for fn, xv, uv, pv, yv, gd, gs in later_calls:
                    if gd is not None:
                        ub[gd] = sig[gs]
                    fn(ts, xv, uv, pv, yv)
            gdst, gsrc = late_gathers[s > 0]
            if gdst is not None:
                ub[gdst] = sig[gsrc]
            if s == 0:
                for g, xv, uv, pv, i in guards:
                    code = g(t, xv, uv, pv)
                    if code:
                        raise guard_error(plan, i, code, k, make_result(plan, rec, n_rec, info))
                if not isfinite(checked.sum()) and not isfinite(checked).all():
                    raise divergence_error(plan, P, k, sig, xc, xd, ub, make_result(plan, rec, n_rec, info))
                if k % re == 0:
                    if record_all:
                        rec[n_rec] = sig
                    else:
                        take(sig, ridx, out=rec[n_rec])
                    n_rec += 1
                if last:
                    break
                if upd_calls:
                    ub0[:] = ub
            for src, _dst, N, buf, _init in lines:
                buf[k % N, s] = ub[src]
            for fn, xv, uv, pv, dx in der_calls[s]:
                fn(ts, xv, uv, pv, dx)
        if not last:
            for coef, ks in weights:
                mul(ks, coef, out=tmp)
                add(xc, tmp, out=xc)
            for fn, xv, uv, pv, xnv, T, now in upd_calls:
                if k % T == 0:
                    fn(t, xv, uv, pv, xnv)
                    if now:
                        xv[:] = xnv
        if bar is not None and k % tick == 0:
            bar.update(min(tick, n_steps - bar.n))
    if bar is not None:
        bar.close()
    return make_result(plan, rec, n_rec, info)


__all__ = [
    "simulate",
    "choose_engine",
    "available_memory",
    "n_steps_for",
    "record_buffer",
    "DiagramError",
    "EngineFallbackWarning",
    "SimulationError",
]
