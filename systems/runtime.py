"""What both engines share: the run's plan and parameters, its record and Result, why it stopped.

A run is set up once (``set_up``: the arguments' types, the schedule, the
``Plan`` of step counts and recording, the parameter vector, the record),
then one engine advances it in spans of steps (``drive``): the interpreted
engine (``systems.interpreted``) or the compiled step loop
(``systems.compiler``). Each span ends with a status (``OK``, ``GUARD``,
``DIVERGED``), and ``drive`` turns a stop into the ``SimulationError`` both
engines raise, built here and only here (``guard_error``,
``divergence_error``), with the partial ``Result`` (``make_result``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from blocks import Block
from blocks.base import no_output

from .diagram import Diagram
from .errors import DiagramError, SimulationError, suggest
from .methods import method as get_method
from .methods import seconds, step_count, step_size, whole_steps
from .result import Result
from .schedule import Leaf, Schedule

__all__ = [
    "DIVERGED",
    "GUARD",
    "OK",
    "EngineState",
    "Plan",
    "Progress",
    "available_memory",
    "check_not_structural",
    "describe",
    "divergence_error",
    "drive",
    "guard_error",
    "make_result",
    "n_steps_for",
    "parameters",
    "plan_run",
    "record_buffer",
    "run_outcome",
    "set_up",
    "spans",
    "start_state",
]

#: How a span of steps ended (the compiled loop returns one of these; ``systems.codegen`` adds ``SHAPE``).
OK, GUARD, DIVERGED = 0, 1, 2


def describe(leaf: Leaf) -> str:
    """``"block 'obs.grad' (GradientEstimator)"``: a leaf as every error names it.

    Examples
    --------
    >>> from blocks import Gain
    >>> describe(Schedule.build(Gain(1.0)).leaves[0])
    "block 'block' (Gain)"
    """
    return f"block {leaf.name!r} ({leaf.block.kind})"


# -- what a run carries from step to step -----------------------------------------------------


@dataclass
class EngineState:
    """Everything a run carries from one step to the next, at the start of step ``k`` (after step ``k - 1``).

    Both engines start from one (``interpreted.advance``,
    ``CompiledDiagram.advance``) and return the next: the continuous and
    discrete states, the signals (a held output keeps its value between its
    hits), the states a discrete block without held output has computed but
    not shown yet (``xn``), and each delay line's past inputs, newest first:
    ``past[j][a]`` is line ``j``'s input at every stage of step ``k - 1 - a``.
    The ring buffers the engines keep are these rotated by ``k``.
    """

    k: int
    xc: np.ndarray
    xd: np.ndarray
    sig: np.ndarray
    xn: np.ndarray
    past: list[np.ndarray] = field(default_factory=list)

    @classmethod
    def initial(cls, plan: Plan, x0: tuple[np.ndarray, np.ndarray] | None = None) -> EngineState:
        """The state a run of ``plan`` starts from (step 0): ``x0`` (``start_state``) or the blocks' ``x0``, no past."""
        sched, S = plan.sched, plan.method.stages
        xc, xd = (a.copy() for a in x0) if x0 is not None else sched.initial_states()
        past = [np.zeros((N, S, line.src.size)) for line, N in zip(sched.delays, plan.delay_steps)]
        return cls(0, xc, xd, np.zeros(sched.n_signals), xd.copy(), past)

    def copy(self) -> EngineState:
        return EngineState(
            self.k, self.xc.copy(), self.xd.copy(), self.sig.copy(), self.xn.copy(), [a.copy() for a in self.past]
        )

    @staticmethod
    def slots(k: int, N: int) -> np.ndarray:
        """The ring-buffer slot of each past step, newest first: step ``k - 1 - a`` lives in slot ``(k - 1 - a) % N``."""
        return (k - 1 - np.arange(N)) % N


# -- the plan: step counts and recording ----------------------------------------------------


class Plan:
    """A schedule bound to a step ``dt`` and a method: integer step counts, recording.

    With ``t_final``, ``n_steps`` is the run's step count. Every sample period,
    delay and ``t_final`` must be a whole number of steps; the error for one
    that is not suggests a ``dt`` valid for all of them.

    Attributes
    ----------
    period_steps : dict of str to int
        Steps between two sample hits of each discrete leaf (1 for one without a period).
    delay_steps : list of int
        Steps of each delay line of ``sched.delays``.
    record_names, record_slices, record_index
        The recorded signals as the user named them, their slices of the
        signal vector, and every recorded entry's index in it (the record's columns).
    units : dict of str to str
        The unit of each recorded signal whose block declares one
        (``block.output_units``, a mapping of its output ports to units).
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
            name: 1 if T is None else whole_steps(T, dt, f"{describe(sched.leaf(name))}: sample_period", grid)
            for name, T in periods.items()
        }
        self.delay_steps = [
            whole_steps(line.delay, dt, f"block {line.leaf!r}: delay of input {line.port!r}", grid)
            for line in sched.delays
        ]
        self._plan_record(sched, record)

    def _plan_record(self, sched: Schedule, record) -> None:
        """The names recorded (as the user gave them), their slices of the signals, and every alias of them."""
        elements = sched.flat.elements
        if record is None:  # every block's outputs; the entries wired as PortElement leaves are in them
            outs = [(f"{lf.name}.{port}", s) for lf in sched.leaves if lf.name not in elements
                    for port, s in lf.out_index.items()]  # fmt: skip
            self.record_names, self.record_slices = [n for n, _ in outs], [s for _, s in outs]
            self.aliases = {a: ln if ln in elements else f"{ln}.{p}" for a, (ln, p) in sched.flat.aliases.items()}
        else:
            names = [record] if isinstance(record, str) else list(record) if isinstance(record, Iterable) else None
            if names is None or not all(isinstance(a, str) for a in names):
                raise TypeError(f"record must be a signal name or a list of signal names, got {record!r}")
            named = {}  # canonical signal -> the first name given for it, and its slice
            for addr in names:
                canon, s = sched.signal(addr, entries=True)
                named.setdefault(canon, (addr, s))
            self.record_names = [a for a, _ in named.values()]
            self.record_slices = [s for _, s in named.values()]
            self.aliases = _record_aliases(sched, {c: a for c, (a, _) in named.items()})
        self.record_index = np.concatenate(
            [np.arange(s.start, s.stop) for s in self.record_slices] or [np.zeros(0, int)]
        )
        unit = {}  # signal index -> the unit its block declares (``output_units``, port -> unit)
        for lf in sched.leaves:
            declared = lf.block.output_units  # non-empty strings (Block checks them)
            for port, sl in lf.out_index.items():
                if port in declared:
                    unit.update(dict.fromkeys(range(sl.start, sl.stop), declared[port]))
        self.units = {n: unit[sl.start] for n, sl in zip(self.record_names, self.record_slices) if sl.start in unit}

    def record_rows(self, n_steps: int) -> int:
        """Samples recorded by a run of ``n_steps``: at ``k = 0, record_every, ...``."""
        return n_steps // self.record_every + 1

    def info(self, n_steps: int, engine: str) -> dict:
        """The ``Result.info`` of a run of this plan by ``engine``; ``units`` when blocks declare some."""
        info = {"dt": self.dt, "method": self.method.name, "engine": engine, "steps": n_steps}
        return {**info, "units": dict(self.units)} if self.units else info


def _record_aliases(sched: Schedule, named: Mapping[str, str]) -> dict[str, str]:
    """Every other address of the recorded signals ``named`` (canonical -> the name recorded) -> that name.

    The addresses of a leaf output (its exposed ports, the inputs it feeds)
    name it; ``a[i]`` names entry ``i`` of it for each such address ``a``.
    """
    elements, out = sched.flat.elements, {}
    for a, (ln, p) in sched.flat.aliases.items():
        canon = ln if ln in elements else f"{ln}.{p}"
        if canon in named and a != named[canon]:
            out[a] = named[canon]
        for c, name in named.items():  # the entries recorded of this output
            base, _, i = c.rpartition("[")
            if base == canon and f"{a}[{i}" != name:
                out[f"{a}[{i}"] = name
    return out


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


# -- parameters -----------------------------------------------------------------------------


def parameters(sched: Schedule, params: Mapping | None) -> np.ndarray:
    """The parameter vector of ``sched`` with ``params`` (``{"block.param": value}``) applied.

    Each override passes the checks of its block's construction: its size,
    the parameter's declared check, its structure, and after all overrides
    the block's relations between parameters. Errors name the block's path.

    Examples
    --------
    >>> from blocks import Gain
    >>> parameters(Schedule.build(Gain(2.0)), {"block.k": 3.0})
    array([3.])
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
            check_not_structural(sched, addr)
        P[s] = leaf.block.check_param(name, v, describe(leaf))
        touched[head] = leaf
    for leaf in touched.values():
        leaf.block.check_relations(P[leaf.p], describe(leaf))
    return P


def check_not_structural(sched: Schedule, addr: str) -> None:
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


def start_state(sched: Schedule, x0: Mapping | None) -> tuple[np.ndarray, np.ndarray]:
    """The continuous and discrete state vectors a run starts from: the blocks' ``x0`` with ``x0`` applied.

    ``x0`` maps ``"block.state"`` (a state by its name, ``Block.state_names``)
    or ``"block"`` (the block's whole state vector) to values; ``block`` is
    the leaf's path (``"loop.plant"``). Each value must be finite and of the
    state's size.

    Examples
    --------
    >>> from blocks import Integrator
    >>> start_state(Schedule.build(Integrator([0.0, 0.0])), {"block.x1": 3.0})
    (array([0., 3.]), array([], dtype=float64))
    >>> start_state(Schedule.build(Integrator(0.0)), {"block.y": 1.0})
    Traceback (most recent call last):
    ...
    systems.errors.DiagramError: x0: block 'block' (Integrator) has no state 'y' (its states: 'x')
    """
    xc, xd = sched.initial_states()
    if x0 is None:
        return xc, xd
    if not isinstance(x0, Mapping):
        raise TypeError(f"x0 must be a mapping {{'block.state': value}}, got {type(x0).__name__}")
    for addr, value in x0.items():
        leaf, s = _state_slice(sched, addr)
        try:
            v = np.asarray(value, dtype=float).ravel() if not isinstance(value, (str, bytes)) else None
        except (TypeError, ValueError):
            v = None
        if v is None or v.size != s.stop - s.start or not np.all(np.isfinite(v)):
            raise ValueError(f"x0[{addr!r}] takes {s.stop - s.start} finite value(s), got {value!r}")
        (xc if leaf.state_kind == "continuous" else xd)[s] = v
    return xc, xd


def _state_slice(sched: Schedule, addr) -> tuple[Leaf, slice]:
    """The leaf of initial-state address ``addr`` and the slice of its state vector it names."""
    if not isinstance(addr, str) or not addr:
        raise DiagramError(f"x0: a state is named 'block.state' or 'block' (all its states), got {addr!r}")
    names = {lf.name: lf for lf in sched.leaves}
    head, _, state = addr.rpartition(".")
    if addr in names:
        leaf, state = names[addr], None
    elif head in names:
        leaf = names[head]
    else:
        with_state = [lf.name for lf in sched.leaves if lf.block.n_states]
        raise DiagramError(f"x0: unknown block {(head or addr)!r} in {addr!r}{suggest(head or addr, with_state)}")
    blk, base = leaf.block, leaf.x.start
    if not blk.n_states:
        raise DiagramError(f"x0: {describe(leaf)} has no state")
    if state is None:
        return leaf, leaf.x
    if state not in blk.state_names:
        hint = f"; {state!r} is a parameter: pass it in params=" if state in blk.param_slices else ""
        known = ", ".join(map(repr, blk.state_names))
        raise DiagramError(f"x0: {describe(leaf)} has no state {state!r} (its states: {known}){hint}")
    i = base + blk.state_names.index(state)
    return leaf, slice(i, i + 1)


# -- the set-up of a run, the same for every entry point ------------------------------------


def plan_run(
    diagram: Diagram | Block | Schedule, t_final: float, dt: float, method: str, record, record_every: int
) -> Plan:
    """The plan of a run of ``t_final`` seconds: the arguments' types first, then the schedule and its wiring.

    Shared by ``simulate``, ``CompiledDiagram.simulate`` and ``simulate_batch``.
    """
    seconds("t_final", t_final)  # the arguments' types, before any work on the diagram
    step_size(dt)
    sched = diagram if isinstance(diagram, Schedule) else Schedule.build(diagram)
    sched.check_connected()
    return Plan(sched, dt, method, record, record_every, t_final=t_final)


def set_up(
    diagram: Diagram | Block | Schedule,
    t_final: float,
    dt: float,
    method: str,
    record,
    record_every: int,
    params: Mapping | None,
) -> tuple[Plan, np.ndarray, np.ndarray]:
    """``(plan, parameter vector, record)`` of one run, everything checked before any step or compile.

    Examples
    --------
    >>> from blocks import Constant
    >>> plan, P, rec = set_up(Constant(2.0), 1.0, 0.25, "rk4", None, 1, {"block.value": 3.0})
    >>> plan.n_steps, P, rec.shape
    (4, array([3.]), (5, 1))
    """
    plan = plan_run(diagram, t_final, dt, method, record, record_every)
    P = parameters(plan.sched, params)
    return plan, P, record_buffer(plan, plan.n_steps)  # a record too large fails now, not after the run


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


# -- why a run stopped: the one place its SimulationError is built --------------------------


def guard_error(plan: Plan, leaf_index: int, code: float, k: int, partial: Result) -> SimulationError:
    """The SimulationError of leaf ``leaf_index``'s guard returning ``code`` at step ``k``."""
    leaf = plan.sched.leaves[leaf_index]
    t = k * plan.dt
    msg = leaf.block.guard_messages.get(int(code), f"guard code {code}")
    return SimulationError(
        f"{describe(leaf)} stopped the run at t = {t:.6g} s (step {k}): {msg}", t=t, block=leaf.name, result=partial
    )


def divergence_error(plan: Plan, P: np.ndarray, k: int, arrays, partial: Result) -> SimulationError:
    """The SimulationError of a run found non-finite at step ``k``.

    ``arrays`` holds the run's ``sig``, ``xc``, ``xd`` and ``ub`` as they were
    at the stop (both engines stop at the same values, so say the same).
    """
    t = k * plan.dt
    sig, xc, xd, ub = arrays.sig, arrays.xc, arrays.xd, arrays.ub
    name, port, what = _first_nonfinite(plan.sched, sig, xc, xd, ub)
    how = _how_it_arose(plan, P, name, t, xc, xd, ub)
    return SimulationError(
        f"{what} at t = {t:.6g} s (step {k}); the run diverged{how}", t=t, block=name, port=port, result=partial
    )


def _first_nonfinite(sched: Schedule, sig, xc, xd, ub) -> tuple[str, str | None, str]:
    """The block to blame for a non-finite value: ``(leaf, port or None, description)``.

    The first block whose output is non-finite while its inputs and state are
    finite is where the value arose (an integrator fed by it only inherits it);
    failing that, the first non-finite output or state in execution order.
    """
    for leaf in sched.leaves:
        x = xc if leaf.state_kind == "continuous" else xd
        if not (np.all(np.isfinite(ub[leaf.u])) and np.all(np.isfinite(x[leaf.x]))):
            continue
        for port, s in leaf.out_index.items():
            if not np.all(np.isfinite(sig[s])):
                return leaf.name, port, f"non-finite output {leaf.name}.{port} of {describe(leaf)}"
    for leaf in sched.leaves:
        for port, s in leaf.out_index.items():
            if not np.all(np.isfinite(sig[s])):
                return leaf.name, port, f"non-finite output {leaf.name}.{port} of {describe(leaf)}"
        x = xc if leaf.state_kind == "continuous" else xd
        if not np.all(np.isfinite(x[leaf.x])):
            bad = int(np.flatnonzero(~np.isfinite(x[leaf.x]))[0])
            return leaf.name, None, f"non-finite state {leaf.block.state_names[bad]!r} of {describe(leaf)}"
    raise AssertionError("a run reported non-finite values where all are finite")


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
        return f": the state {state!r} of {describe(leaf)} {how}"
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
    return f": {_FP_EVENTS.get(events[0], events[0])} in {describe(leaf)}"


# -- driving an engine: spans of steps, the progress bar, the stops -------------------------


class Progress:
    """A tqdm bar over ``total`` steps (or runs), or nothing when ``on`` is false; a context manager.

    Examples
    --------
    >>> with Progress(10, False) as bar:
    ...     bar.to(10)
    """

    def __init__(self, total: int, on: bool, unit: str = "step") -> None:
        self.bar = None
        if on:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit=unit, mininterval=0.5)

    def to(self, done: int) -> None:
        """Show ``done`` of the total as done."""
        if self.bar is not None:
            self.bar.update(min(done, self.bar.total) - self.bar.n)

    def advance(self, n: int = 1) -> None:
        """Show ``n`` more done."""
        if self.bar is not None:
            self.bar.update(n)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.close()


def spans(n_steps: int, progress: bool) -> list[tuple[int, int]]:
    """The spans ``[k0, k1)`` of the steps ``0 .. n_steps`` an engine runs between two looks at the bar.

    One span without a progress bar, about 200 with one. Step ``n_steps``
    only evaluates and records the final time.

    Examples
    --------
    >>> spans(10, False), spans(3, True)
    ([(0, 11)], [(0, 1), (1, 2), (2, 3), (3, 4)])
    """
    if not progress:
        return [(0, n_steps + 1)]
    bounds = list(range(0, n_steps + 1, max(1, n_steps // 200))) + [n_steps + 1]
    return list(zip(bounds[:-1], bounds[1:]))


#: ``steps(k0, k1, n_rec) -> (status, step, n_rec, leaf index, guard code)``: an engine's span of steps
Steps = Callable[[int, int, int], Sequence]


def drive(
    plan: Plan, P: np.ndarray, n_steps: int, steps: Steps, arrays, rec: np.ndarray, engine: str, progress: bool
) -> Result:
    """Run ``steps`` over the whole run, span by span, and return its Result; a stop raises its SimulationError.

    ``arrays`` are the engine's work arrays (``sig``, ``xc``, ``xd``, ``ub``:
    what a divergence error reads); ``rec`` is the record ``steps`` writes.
    """
    info = plan.info(n_steps, engine)
    n_rec = 0
    with Progress(n_steps, progress) as bar:
        for k0, k1 in spans(n_steps, progress):
            status, k, n_rec, leaf, code = steps(k0, k1, n_rec)
            if status == GUARD:
                raise guard_error(plan, leaf, code, k, make_result(plan, rec, n_rec, info))
            if status == DIVERGED:
                raise divergence_error(plan, P, k, arrays, make_result(plan, rec, n_rec, info))
            if status != OK:
                raise RuntimeError(f"{engine} engine: unknown status {status} at step {k}")
            bar.to(min(k1, n_steps))
    return make_result(plan, rec, n_rec, info)


def run_outcome(run: Callable[[], Result], r: int) -> Result | SimulationError:
    """Run ``r`` of a batch: its Result, or the SimulationError it stopped with; either's info says ``run = r``.

    Examples
    --------
    >>> run_outcome(lambda: Result([0.0], {}), 3).info
    {'run': 3}
    """
    try:
        res = run()
    except SimulationError as err:
        err.result.info["run"] = r
        return err
    res.info["run"] = r
    return res
