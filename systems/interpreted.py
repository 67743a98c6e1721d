"""The interpreted engine: the reference semantics of a run, one Python kernel call at a time.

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

``run`` is the reference: the compiled step loop (``systems.codegen``) replays
it statement by statement, and both are driven by ``systems.runtime.drive``.
"""

from __future__ import annotations

import sys
import warnings

import numpy as np

from blocks.base import no_derivative, no_output

from .result import Result
from .runtime import (
    DIVERGED,
    GUARD,
    OK,
    EngineState,
    Plan,
    divergence_error,
    drive,
    guard_error,
    make_result,
    record_buffer,
)
from .schedule import Leaf, Schedule

__all__ = ["advance", "run"]


def run(
    plan: Plan,
    P: np.ndarray,
    n_steps: int,
    progress: bool = False,
    rec: np.ndarray | None = None,
    x0: tuple[np.ndarray, np.ndarray] | None = None,
) -> Result:
    """Run ``n_steps`` of ``plan`` with parameter vector ``P``, interpreted; the reference semantics.

    ``rec`` is the record to write (``runtime.record_buffer``), allocated here
    if None; ``x0`` the continuous and discrete states to start from
    (``runtime.start_state``), the blocks' ``x0`` if None. numpy's
    floating-point warnings are not printed: a divergence error says what
    happened, and a run that stays finite warns once at its end.

    Examples
    --------
    >>> from blocks import Constant
    >>> plan = Plan(Schedule.build(Constant(2.0)), 0.5, "rk4", None, 1)
    >>> run(plan, plan.sched.initial_params(), 2)["block.y"]
    array([2., 2., 2.])
    """
    if rec is None:
        rec = record_buffer(plan, n_steps)
    bound = _BoundRun(plan, P, n_steps, rec, x0)
    events = _FloatingPointEvents()
    with np.errstate(over="call", divide="call", invalid="call", call=events):
        res = drive(plan, P, n_steps, bound.steps, bound, rec, "interpreted", progress)
    events.report()
    return res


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


def _late_gathers(sched: Schedule, skipped: list) -> list:
    """The gathers after the outputs, at stage 0 and at the later stages (with the ``skipped`` blocks' inputs).

    What fed blocks already gathered before their outputs is not copied twice.
    """
    late = [sched.late_gather()]
    out = []
    for pairs in (late, late + skipped):
        dst = np.concatenate([d for d, _ in pairs])
        src = np.concatenate([s for _, s in pairs])
        order = np.argsort(dst, kind="stable")  # destinations are distinct: any order writes the same
        out.append(_gather(dst[order], src[order]))
    return out


_mul, _add = np.multiply, np.add


def advance(plan: Plan, P: np.ndarray, state: EngineState, n: int) -> EngineState:
    """The engine state ``n`` steps after ``state``, interpreted, recording nothing.

    ``state.k`` and the result's ``k`` are absolute steps: time, sample hits
    and delay lines continue where ``state`` left them. A stop raises its
    ``SimulationError`` as a run does.

    Examples
    --------
    >>> from blocks import Constant, Integrator
    >>> from systems import Diagram
    >>> d = Diagram()
    >>> _ = d.add("c", Constant(2.0)); _ = d.add("i", Integrator())
    >>> d.connect("c.y", "i.u")
    >>> plan = Plan(Schedule.build(d), 0.25, "rk4", [], 1)
    >>> later = advance(plan, plan.sched.initial_params(), EngineState.initial(plan), 4)
    >>> later.k, later.xc.tolist()
    (4, [2.0])
    """
    rec = np.zeros((n // plan.record_every + 2, plan.record_index.size))
    bound = _BoundRun(plan, P, state.k + n + 1, rec)  # no step of the span is the run's last
    bound.load(state)
    status, k, n_rec, leaf, code = bound.steps(state.k, state.k + n, 0)
    if status == GUARD:
        raise guard_error(plan, leaf, code, k, make_result(plan, rec, 0, plan.info(n, "interpreted")))
    if status == DIVERGED:
        raise divergence_error(plan, P, k, bound, make_result(plan, rec, 0, plan.info(n, "interpreted")))
    return bound.state(state.k + n)


class _BoundRun:
    """One run's work arrays, and every kernel call of a step bound once to views of them.

    The loops are specialised here (slices for contiguous copies, per-stage
    call lists, no zero Butcher coefficients, no calls of empty kernels, and
    after stage 0 no calls of blocks whose outputs no block reads,
    ``Schedule.read_signals``, whose input copies join the late gather there)
    but do the same floating-point operations in the same order as the plain
    formulation in the module docstring.

    The call lists hold tuples ``(kernel, x, u, p, out, ...)`` of a leaf's
    kernel and its argument views.
    """

    def __init__(self, plan: Plan, P: np.ndarray, n_steps: int, rec: np.ndarray, x0=None) -> None:
        sched, m = plan.sched, plan.method
        self.n_steps, self.dt, self.stages = n_steps, plan.dt, m.stages
        self.offsets = [m.c[s] * plan.dt for s in range(m.stages)]  # c_s dt: each stage's t_k + c_s dt is one addition
        self._allocate(sched, m.stages, sched.initial_states() if x0 is None else x0)
        self._bind(plan, P)
        self.lines = [
            (_index(line.src, False), _index(line.dst, False), N, np.zeros((N, m.stages, line.src.size)), line.initial)
            for line, N in zip(sched.delays, plan.delay_steps)
        ]  # (src, dst, N, ring buffer (N, stages, size), initial): the input at stage s of step k - N
        # xs = xc + sum_j (dt a_sj) k_j over the nonzero a_sj, in j order, as the plain loop does
        dt, kst = plan.dt, self.kst
        self.combos = [[(dt * m.a[s, j], kst[j]) for j in range(s) if m.a[s, j] != 0.0] for s in range(m.stages)]
        self.weights = [(dt * m.b[s], kst[s]) for s in range(m.stages)]
        self.rec, self.record_every, self.record_index = rec, plan.record_every, plan.record_index
        self.record_all = np.array_equal(plan.record_index, np.arange(sched.n_signals))

    def load(self, state: EngineState) -> None:
        """Continue from ``state``: its states, signals and the delay lines' past, in their ring slots."""
        self.xc[:], self.xd[:], self.sig[:], self.xn[:] = state.xc, state.xd, state.sig, state.xn
        for (_src, _dst, N, buf, _init), past in zip(self.lines, state.past):
            buf[EngineState.slots(state.k, N)] = past

    def state(self, k: int) -> EngineState:
        """The engine state at the start of step ``k`` (a copy)."""
        past = [buf[EngineState.slots(k, N)] for _src, _dst, N, buf, _init in self.lines]
        return EngineState(k, self.xc.copy(), self.xd.copy(), self.sig.copy(), self.xn.copy(), past)

    def _allocate(self, sched: Schedule, S: int, x0: tuple[np.ndarray, np.ndarray]) -> None:
        NS, NC = sched.n_signals, sched.n_cont
        # sig, xc and xd are views of one buffer: the finite check is then one sum (its order does
        # not matter: a sum is finite unless a term is not or it overflows, which the exact search clears)
        self.checked = np.zeros(NS + NC + sched.n_disc)
        self.sig, self.xc, self.xd = self.checked[:NS], self.checked[NS : NS + NC], self.checked[NS + NC :]
        self.xc[:], self.xd[:] = x0
        self.ub = np.zeros(sched.n_inputs)  # every leaf's kernel inputs
        self.xs = self.xc.copy()  # the stage state
        self.xn = self.xd.copy()  # the discrete states after the update
        self.ub0 = self.ub.copy()  # inputs at t_k, for the discrete updates at the end of the step
        self.kst = np.zeros((S, NC))  # the stage derivatives
        self.tmp = np.zeros(NC)
        self.has_cont = NC > 0
        self.empty = np.zeros(0)

    # -- binding the calls ---------------------------------------------------------------
    def _bind(self, plan: Plan, P: np.ndarray) -> None:
        sched = plan.sched
        read = sched.read_signals()
        self.stage0_calls, self.later_calls, self.updates, self.commits, self.guards = [], [], [], [], []
        self.der_calls = [[] for _ in range(plan.method.stages)]
        skipped = []  # (dst, src) of fed blocks skipped after stage 0: copied with the late gather there
        for i, leaf in enumerate(sched.leaves):
            period = plan.period_steps.get(leaf.name, 0)  # steps between sample hits; 0 if not discrete
            views = self._views(leaf, P)
            self._bind_outputs(leaf, views, period, read, skipped)
            self._bind_state(leaf, views, period)
            if leaf.block.guard is not None:
                self.guards.append((leaf.block.guard, *views[:3], i))
        self.late_gathers = _late_gathers(sched, skipped)

    def _views(self, leaf: Leaf, P: np.ndarray) -> tuple:
        """A leaf's kernel arguments ``(x, u, p, y)`` as views of the run's arrays."""
        if leaf.state_kind == "continuous":
            xv = self.xs[leaf.x]  # kernels see the stage state
        else:
            xv = self.xd[leaf.x] if leaf.state_kind == "discrete" else self.empty
        return xv, self.ub[leaf.u], P[leaf.p], self.sig[leaf.y]

    def _bind_outputs(self, leaf: Leaf, views: tuple, period: int, read: set, skipped: list) -> None:
        blk = leaf.block
        xv, uv, pv, yv = views
        fed = leaf.gather_dst.size and blk.has_feedthrough()
        gd, gs = _gather(leaf.gather_dst, leaf.gather_src) if fed else (None, None)
        hits = period if blk.hold_output else 0  # a held output runs at stage 0 of its hits only
        out = None if blk.output is no_output else blk.output
        if out is not None or gd is not None:
            self.stage0_calls.append((out, xv, uv, pv, yv, gd, gs, hits))
        if hits:
            return
        # after stage 0 only outputs some block reads are needed (the check and the record are done)
        if out is not None and any(j in read for j in range(leaf.y.start, leaf.y.stop)):
            self.later_calls.append((out, xv, uv, pv, yv, gd, gs))
        elif gd is not None:
            # nothing reads the block's own inputs before the derivatives, and each signal is written
            # once per stage: the same values as gathering before its (skipped) output
            skipped.append((leaf.gather_dst, leaf.gather_src))

    def _bind_state(self, leaf: Leaf, views: tuple, period: int) -> None:
        blk = leaf.block
        xv, uv, pv, _ = views
        if leaf.state_kind == "continuous" and blk.derivative is not no_derivative:
            for s, row in enumerate(self.kst):
                self.der_calls[s].append((blk.derivative, xv, uv, pv, row[leaf.x]))
        elif period:
            xnv = self.xn[leaf.x]
            self.updates.append((blk.update, xv, self.ub0[leaf.u], pv, xnv, period, blk.hold_output))
            if not blk.hold_output:
                # unheld outputs read their state at every stage, so x[k+1] computed at the end of a
                # hit step shows only from the next hit on: x[k] holds over the whole sample period
                self.commits.append((xv, xnv, period))

    # -- the steps -----------------------------------------------------------------------
    def steps(self, k0: int, k1: int, n_rec: int) -> tuple:
        """Steps ``k0 .. k1 - 1``: ``(status, step, n_rec, leaf index, guard code)`` (``runtime.drive``)."""
        dt, every, n_steps = self.dt, self.record_every, self.n_steps
        stage0, check, record, stage_end, later_stages, advance = (
            self._stage0,
            self._check,
            self._record,
            self._stage_end,
            self._later_stages,
            self._advance,
        )
        for k in range(k0, k1):
            t = k * dt
            if k:
                for xv, xnv, period in self.commits:
                    if k % period == 0:
                        xv[:] = xnv
            ts = stage0(k, t)
            stop = check(t)
            if stop is not None:
                return stop[0], k, n_rec, stop[1], stop[2]
            if k % every == 0:
                record(n_rec)
                n_rec += 1
            if k == n_steps:
                break
            if self.updates:
                self.ub0[:] = self.ub
            stage_end(k, t, 0, ts)
            later_stages(k, t)
            advance(k, t)
        return OK, k1, n_rec, -1, 0.0

    def _stage_start(self, k: int, s: int) -> None:
        """The stage state ``x_k + dt sum_j a_sj k_j`` and the delayed inputs of stage ``s``."""
        if self.has_cont:
            # the same roundings as xs = xc; xs += coef * kj, without the temporaries
            xc, xs, tmp = self.xc, self.xs, self.tmp
            base = xc
            for coef, kj in self.combos[s]:
                _mul(kj, coef, out=tmp)
                _add(base, tmp, out=xs)
                base = xs
            if base is xc:
                xs[:] = xc
        ub = self.ub
        for _src, dst, N, buf, init in self.lines:
            ub[dst] = buf[k % N, s] if k >= N else init

    def _stage0(self, k: int, t: float) -> float:
        """Stage 0 up to the checks: every output in execution order (held ones at their hits), every gather."""
        ts = t + self.offsets[0]
        self._stage_start(k, 0)
        ub, sig = self.ub, self.sig
        for fn, xv, uv, pv, yv, gd, gs, hits in self.stage0_calls:
            if hits and k % hits:
                continue
            if gd is not None:
                ub[gd] = sig[gs]
            if fn is not None:
                fn(ts, xv, uv, pv, yv)
        gdst, gsrc = self.late_gathers[0]
        if gdst is not None:
            ub[gdst] = sig[gsrc]
        return ts

    def _check(self, t: float) -> tuple | None:
        """``(GUARD, leaf index, code)`` for a guard that fired, ``(DIVERGED, -1, 0.0)`` for a non-finite value."""
        for g, xv, uv, pv, i in self.guards:
            code = g(t, xv, uv, pv)
            if code:
                return GUARD, i, code
        if not np.isfinite(self.checked.sum()) and not np.isfinite(self.checked).all():
            return DIVERGED, -1, 0.0
        return None

    def _record(self, n_rec: int) -> None:
        if self.record_all:
            self.rec[n_rec] = self.sig
        else:
            np.take(self.sig, self.record_index, out=self.rec[n_rec])

    def _stage_end(self, k: int, t: float, s: int, ts: float) -> None:
        """The delay lines store stage ``s``'s inputs; the continuous blocks evaluate their derivatives at ``ts``."""
        ub = self.ub
        for src, _dst, N, buf, _init in self.lines:
            buf[k % N, s] = ub[src]
        for fn, xv, uv, pv, dx in self.der_calls[s]:
            fn(ts, xv, uv, pv, dx)

    def _later_stages(self, k: int, t: float) -> None:
        """Stages ``1 .. S-1``: the outputs some block reads, the gathers, the delay lines, the derivatives."""
        ub, sig, calls, (gdst, gsrc) = self.ub, self.sig, self.later_calls, self.late_gathers[1]
        for s in range(1, self.stages):
            ts = t + self.offsets[s]
            self._stage_start(k, s)
            for fn, xv, uv, pv, yv, gd, gs in calls:
                if gd is not None:
                    ub[gd] = sig[gs]
                fn(ts, xv, uv, pv, yv)
            if gdst is not None:
                ub[gdst] = sig[gsrc]
            self._stage_end(k, t, s, ts)

    def _advance(self, k: int, t: float) -> None:
        """``x_{k+1} = x_k + dt sum_s b_s k_s``; the discrete blocks with a hit at ``t_k`` update."""
        xc, tmp = self.xc, self.tmp
        for coef, ks in self.weights:
            _mul(ks, coef, out=tmp)
            _add(xc, tmp, out=xc)
        for fn, xv, uv, pv, xnv, period, held in self.updates:
            if k % period == 0:
                fn(t, xv, uv, pv, xnv)
                if held:  # its output was computed before the update: x[k+1] shows from now on
                    xv[:] = xnv


#: The frames of a step that know its time ``t``
_STEP_CODES = {getattr(_BoundRun, f).__code__ for f in ("_stage0", "_check", "_stage_end", "_later_stages", "_advance")}


class _FloatingPointEvents:
    """numpy's floating-point events in an interpreted run (``np.seterrcall``): counted, the first located."""

    def __init__(self) -> None:
        self.count, self.first = 0, None

    def __call__(self, kind: str, flag: int) -> None:
        self.count += 1
        if self.first is None:
            frame = step = sys._getframe(1)  # the kernel (or helper) where it happened
            while step is not None and step.f_code not in _STEP_CODES:
                step = step.f_back
            t = step.f_locals.get("t") if step is not None else None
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
