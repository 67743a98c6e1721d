"""Source generation for compiled diagrams: one numba step loop per diagram structure.

The generated module mirrors the interpreted engine (``systems.interpreted``)
statement by statement, with every slice of the flat arrays written as a
literal, so the only things a run passes in are data (``RunData``: parameters,
step counts, periods, delay lengths, the recording plan) and the arrays the
loop writes (``RunArrays``: states, signals, buffers, the record). Kernels are
module globals ``K0, K1, ...`` that the compiler fills with numba dispatchers
before the first call; numba resolves them at compile time and LLVM inlines
their code into the loop. What makes the loop fast (no reference counts,
``noalias`` arrays, constant-offset views, no unread outputs after stage 0, no
integer division per step) is described in ``docs/compiler.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba.core import cgutils
from numba.core import types as nbtypes
from numba.core.compiler import Compiler
from numba.core.imputils import impl_ret_borrowed
from numba.extending import intrinsic

from blocks.base import no_derivative, no_output, no_update

from .runtime import DIVERGED, GUARD, OK
from .schedule import Leaf, Schedule

__all__ = [
    "GENERATOR_VERSION",
    "PYHIT",
    "PYSTEP",
    "SHAPE",
    "STEP_OPTIONS",
    "NoAliasCompiler",
    "RunArrays",
    "RunData",
    "Source",
    "generate",
    "is_python",
    "row",
    "scratch",
    "uncached",
    "view",
]

#: Bump when the generated code changes meaning; part of every cache key.
GENERATOR_VERSION = 8

#: Status of a step loop given arrays of the wrong size (beside ``runtime``'s ``OK``, ``GUARD``, ``DIVERGED``).
SHAPE = 3
#: Status at stage 0 of a sample hit of a Python-only leaf whose output is not ready in ``pyout``
#: (the step returned before that leaf's output; the caller computes it and calls the step again).
PYHIT = 4
#: Status after a step with a sample hit of a Python-only leaf (the returned step is the next one):
#: the caller runs the leaves' updates, then goes on.
PYSTEP = 5

#: Options of the generated step loop (see docs/compiler.md, "What makes the loop fast"):
#: ``_nrt=False``, the loop allocates nothing (every array is an argument) and needs no reference counts on the views it hands the kernels;
#: ``error_model='numpy'``, a division by zero gives inf or nan as numpy does in the
#: interpreted engine, and the finite check stops the run, instead of raising
#: ZeroDivisionError; ``NoAliasCompiler``, the arrays are separate allocations.
STEP_OPTIONS = "cache=True, nogil=True, _nrt=False, error_model='numpy', pipeline_class=NoAliasCompiler"


class RunData(NamedTuple):
    """What a run passes the step loop that the loop only reads (its second-to-last argument, ``data``).

    numba passes a named tuple as its fields, one argument each, so the loop
    compiles as it would with the fields as separate arguments.
    """

    n_steps: int  #: the run's steps; step ``n_steps`` only evaluates and records ``t_final``
    dt: float
    a: np.ndarray  #: the Butcher tableau, ``(stages, stages)``
    b: np.ndarray  #: ``(stages,)``
    c: np.ndarray  #: ``(stages,)``
    P: np.ndarray  #: the parameter vector (``Schedule`` layout)
    period: np.ndarray  #: int64, steps between sample hits of discrete leaf ``i`` (``Source.periods[i]``)
    delay_steps: np.ndarray  #: int64, steps of delay line ``j`` (``Schedule.delays[j]``)
    delay_offset: np.ndarray  #: int64, where line ``j``'s ring buffer starts in ``RunArrays.delay_buf``
    delay_initial: np.ndarray  #: line ``j``'s value before its delay has passed
    rec_index: np.ndarray  #: int64, the signal recorded in each column of ``RunArrays.rec``
    rec_every: int  #: record every that many steps


class RunArrays(NamedTuple):
    """The arrays the step loop writes (its last argument, ``arrays``): one set per run, carried between calls."""

    xc: np.ndarray  #: continuous states
    xd: np.ndarray  #: discrete states
    sig: np.ndarray  #: signals: every leaf's outputs
    ub: np.ndarray  #: every leaf's kernel inputs (ports, then delayed copies)
    xs: np.ndarray  #: the stage state ``x_k + dt sum_j a_sj k_j``
    xn: np.ndarray  #: the discrete states after an update
    ub0: np.ndarray  #: the inputs at ``t_k``, for the discrete updates
    kst: np.ndarray  #: the stage derivatives, ``(stages, continuous states)``
    delay_buf: np.ndarray  #: every delay line's ring buffer ``(N, stages, size)``, flat
    rec: np.ndarray  #: the record, ``(samples, recorded values)``
    pyout: np.ndarray  #: the Python-only leaves' outputs at their next hit (``Source.python_out``)
    pyflag: (
        np.ndarray
    )  #: per Python-only leaf ``j``: ``[2j]`` its output in ``pyout`` is ready, ``[2j + 1]`` its guard code


def uncached(text: str) -> str:
    """Generated module ``text`` with its step compiled without numba's disk cache.

    For a module run from memory (no file, so nowhere for numba to cache); the
    loop is the same.
    """
    line = f"@njit({STEP_OPTIONS})"
    if line not in text:
        raise ValueError("not a module generated by systems.codegen.generate")
    return text.replace(line, f"@njit({STEP_OPTIONS.replace('cache=True', 'cache=False')})")


class NoAliasCompiler(Compiler):
    """numba's pipeline with ``flags.noalias``: every pointer argument of the step is ``noalias``.

    True of the step loop: each of its arrays is a separate allocation
    (``CompiledDiagram.step_arguments``) and the kernels only see views of
    them. LLVM then keeps parameters and signals in registers across the
    inlined kernels instead of reloading them after every store.
    """

    def __init__(self, typingctx, targetctx, library, args, return_type, flags, locals):
        flags = flags.copy()
        flags.noalias = True
        super().__init__(typingctx, targetctx, library, args, return_type, flags, locals)


# -- intrinsics: views with constant offsets, stack scratch arrays ---------------------------

_F64 = nbtypes.Array(nbtypes.float64, 1, "C")
_F64_2D = nbtypes.Array(nbtypes.float64, 2, "C")


def _vector(context, builder, data, n: int):
    """A C-contiguous float64 vector of ``n`` entries at pointer ``data``, owning nothing."""
    intp = context.get_value_type(nbtypes.intp)
    out = context.make_array(_F64)(context, builder)
    context.populate_array(
        out,
        data=data,
        shape=cgutils.pack_array(builder, [intp(n)]),
        strides=cgutils.pack_array(builder, [intp(8)]),
        itemsize=intp(8),
        meminfo=None,
        parent=None,
    )
    return out


@intrinsic(prefer_literal=True)
def view(typingctx, arr, start, stop):
    """``arr[start:stop]`` for literal bounds, with a constant offset and length.

    numba's slicing clamps the bounds to the array's runtime length, so
    every view would carry its own offset and length in registers (or
    spilled to the stack). With constants LLVM addresses a port as
    ``base + offset`` and unrolls the kernels' loops over it. The step
    checks the array sizes first (status ``SHAPE``), so the bounds hold.
    """
    ok = arr == _F64 and all(isinstance(v, nbtypes.IntegerLiteral) for v in (start, stop))
    if not ok or not 0 <= start.literal_value <= stop.literal_value:
        return None
    lo, hi = start.literal_value, stop.literal_value

    def codegen(context, builder, sig, args):
        a = context.make_array(arr)(context, builder, args[0])
        data = builder.gep(a.data, [context.get_constant(nbtypes.intp, lo)])
        return impl_ret_borrowed(context, builder, _F64, _vector(context, builder, data, hi - lo)._getvalue())

    return _F64(arr, start, stop), codegen


@intrinsic(prefer_literal=True)
def scratch(typingctx, size):
    """A float64 array of literal ``size`` on the step's stack, for outputs nobody reads.

    A kernel writing into it leaves the entries nothing reads afterwards
    as dead stores, so LLVM drops their computation (the cosine of a
    probing block whose only consumer takes the sine).
    """
    if not isinstance(size, nbtypes.IntegerLiteral) or size.literal_value < 1:
        return None
    n = size.literal_value

    def codegen(context, builder, sig, args):
        data = cgutils.alloca_once(builder, context.get_data_type(nbtypes.float64), size=n)
        return _vector(context, builder, data, n)._getvalue()

    return _F64(size), codegen


@intrinsic(prefer_literal=True)
def row(typingctx, arr, i, width, start, stop):
    """``arr[i, start:stop]`` of a C-contiguous ``arr`` of literal ``width`` columns (checked by the step)."""
    lits = (width, start, stop)
    ok = arr == _F64_2D and isinstance(i, nbtypes.Integer) and all(isinstance(v, nbtypes.IntegerLiteral) for v in lits)
    if not ok or not 0 <= start.literal_value <= stop.literal_value <= width.literal_value:
        return None
    w, lo, hi = width.literal_value, start.literal_value, stop.literal_value

    def codegen(context, builder, sig, args):
        a = context.make_array(arr)(context, builder, args[0])
        intp = context.get_value_type(nbtypes.intp)
        i = context.cast(builder, args[1], sig.args[1], nbtypes.intp)
        offset = builder.add(builder.mul(i, intp(w)), intp(lo))
        data = builder.gep(a.data, [offset])
        return impl_ret_borrowed(context, builder, _F64, _vector(context, builder, data, hi - lo)._getvalue())

    return _F64(arr, i, width, start, stop), codegen


# -- the generated text ------------------------------------------------------------------------


@dataclass
class Source:
    """Generated module text and the kernels its globals ``K0, K1, ...`` stand for."""

    text: str
    kernels: list = field(default_factory=list)  # functions, index j is global K{j}
    users: dict[int, list[str]] = field(default_factory=dict)  # kernel index -> leaf names using it
    guards: set[int] = field(default_factory=set)  # kernel indices that are guards (4 arguments)
    periods: list[str] = field(default_factory=list)  # leaf names, index i is RunData.period[i]
    pruned: dict[str, list[int]] = field(default_factory=dict)  # leaf -> output entries skipped at stages > 0
    python: list[str] = field(default_factory=list)  # Python-only leaves, index j in RunArrays.pyflag
    python_out: list[tuple[int, int]] = field(default_factory=list)  # leaf j's slice of RunArrays.pyout

    @property
    def python_width(self) -> int:
        """The length of ``RunArrays.pyout``: the Python-only leaves' outputs, end to end."""
        return self.python_out[-1][1] if self.python_out else 0


def _runs(dst, src) -> list[tuple[int, int, int]]:
    """Group index pairs into contiguous ``(dst0, src0, length)`` runs."""
    runs: list[list[int]] = []
    for d, s in zip(dst, src):
        d, s = int(d), int(s)
        if runs and runs[-1][0] + runs[-1][2] == d and runs[-1][1] + runs[-1][2] == s:
            runs[-1][2] += 1
        else:
            runs.append([d, s, 1])
    return [tuple(r) for r in runs]


def _copy(dst: str, src: str, pairs, pad: str = "") -> list[str]:
    """Scalar assignments for short runs, a loop for long ones (both are plain copies)."""
    lines = []
    for d, s, n in _runs(*pairs):
        if n <= 4:
            lines += [f"{pad}{dst}[{d + i}] = {src}[{s + i}]" for i in range(n)]
        else:
            lines.append(f"{pad}for i in range({n}):")
            lines.append(f"{pad}    {dst}[{d} + i] = {src}[{s} + i]")
    return lines


def _partial_sums(arr: str, n: int) -> list[str]:
    """Add ``arr[0:n]`` into the accumulators ``a0 .. a3``, entry ``i`` into ``a{i % 4}``."""
    lines = []
    if n >= 8:
        lines += [f"for i in range(0, {n - n % 4}, 4):"]
        lines += [f"    a{j} += {arr}[i + {j}]" for j in range(4)]
        lines += [f"a{i % 4} += {arr}[{i}]" for i in range(n - n % 4, n)]
    else:
        lines += [f"a{i % 4} += {arr}[{i}]" for i in range(n)]
    return lines


def _indent(lines: list[str], levels: int) -> list[str]:
    pad = "    " * levels
    return [pad + line for line in lines]


def is_python(leaf: Leaf) -> bool:
    """Whether ``leaf``'s block is Python-only (``python_only = True``): its kernels run in Python between segments."""
    return bool(getattr(leaf.block, "python_only", False))


def _sl(s: slice) -> str:
    return f"{s.start}:{s.stop}"


class _Leaves:
    """The per-leaf pieces of a step loop, collected in execution order.

    Stage 0 and the later stages are generated apart: each body holds only
    its own calls, so no branch on the stage is left in the loop and LLVM
    schedules each straight through.
    """

    def __init__(self, sched: Schedule) -> None:
        self.sched, self.read = sched, sched.read_signals()
        self.src = Source("")
        self.kernel_index: dict[object, int] = {}
        # every kernel argument is a view made once before the loop, with a literal offset and
        # length (``view``): LLVM addresses a port as base + constant
        self.views: dict[str, str] = {}  # "ub[3:5]" -> its name, "v7"
        self.scratches: dict[str, int] = {}  # stack arrays for outputs read in part, by name
        self.stage0: list[str] = []  # outputs and the gathers before them, at stage 0
        self.later: list[str] = []  # the same at stages 1 .. S-1: only what some block reads
        self.derivatives: list[str] = []
        self.updates: list[str] = []  # the discrete updates, at the end of the step
        self.commits: list[str] = []  # unheld discrete states shown from the next hit on
        self.guards: list[str] = []
        self.python_hits: list[str] = []  # the hit flags of the Python-only leaves

    def kernel(self, fn, leaf_name: str) -> str:
        """The global ``K{j}`` that holds ``fn``'s dispatcher."""
        if fn not in self.kernel_index:
            self.kernel_index[fn] = len(self.src.kernels)
            self.src.kernels.append(fn)
        j = self.kernel_index[fn]
        self.src.users.setdefault(j, []).append(leaf_name)
        return f"K{j}"

    def view(self, expr: str) -> str:
        if expr not in self.views:
            self.views[expr] = f"v{len(self.views)}"
        return self.views[expr]

    def add(self, i: int, leaf: Leaf) -> None:
        """Leaf ``i`` of the execution order: its outputs, derivative, update and guard."""
        if leaf.state_kind == "continuous":
            xv = self.view(f"xs[{_sl(leaf.x)}]")
        elif leaf.state_kind == "discrete":
            xv = self.view(f"xd[{_sl(leaf.x)}]")
        else:
            xv = self.view("xs[0:0]")
        uv, pv, yv = self.view(f"ub[{_sl(leaf.u)}]"), self.view(f"P[{_sl(leaf.p)}]"), self.view(f"sig[{_sl(leaf.y)}]")
        hit = None  # a discrete leaf's index: its flag hit{i} and its RunData.period[i]
        if leaf.state_kind == "discrete":
            hit = len(self.src.periods)
            self.src.periods.append(leaf.name)
        if is_python(leaf):
            self._python(i, leaf, hit)
            return
        self._outputs(leaf, (xv, uv, pv, yv), hit)
        blk = leaf.block
        if leaf.state_kind == "continuous" and blk.derivative is not no_derivative:
            at = _sl(leaf.x).replace(":", ", ")
            kst = f"row(kst, s, {self.sched.n_cont}, {at})"  # straight into row s, as the interpreted kst[s][leaf.x]
            self.derivatives.append(f"{self.kernel(blk.derivative, leaf.name)}(ts, {xv}, {uv}, {pv}, {kst})")
        if hit is not None and blk.update is not no_update:
            self._update(leaf, xv, pv, hit)
        if blk.guard is not None:
            g = self.kernel(blk.guard, leaf.name)
            self.src.guards.add(int(g[1:]))
            self.guards.append(f"code = {g}(t, {xv}, {uv}, {pv})")
            self.guards.append("if code != 0:")
            self.guards.append(f"    return {GUARD}, k, n_rec, {i}, float(code)")

    def _python(self, i: int, leaf: Leaf, hit: int) -> None:
        """A Python-only leaf (discrete, held): at its hits the step returns to Python for its output and update.

        At stage 0 of a hit, after gathering its inputs, the step returns
        ``PYHIT`` unless the caller has put the output in ``pyout`` (flag
        ``pyflag[2j]``); the caller computes it from the arrays as they are and
        calls the step again from the same step, whose stage 0 recomputes the
        same values (output kernels have no side effects). A step with a hit
        ends with ``PYSTEP``, for the caller to run the update; the guard is the
        code the caller left in ``pyflag[2j + 1]``.
        """
        j = len(self.src.python)
        self.src.python.append(leaf.name)
        y0, ny = leaf.y.start, leaf.y.stop - leaf.y.start
        o = self.src.python_width
        self.src.python_out.append((o, o + ny))
        fed = leaf.gather_dst.size and leaf.block.has_feedthrough()
        body = _copy("ub", "sig", (leaf.gather_dst, leaf.gather_src)) if fed else []
        if leaf.block.output is not no_output:
            body += [f"if pyflag[{2 * j}] == 0.0:", f"    return {PYHIT}, k, n_rec, {i}, 0.0"]
            body += _copy("sig", "pyout", (range(y0, y0 + ny), range(o, o + ny)))
        self.stage0 += [
            f"# {leaf.name} ({leaf.block.kind}, Python-only)",
            f"if hit{hit}:",
            *_indent(body or ["pass"], 1),
        ]
        self.python_hits.append(f"hit{hit}")
        if leaf.block.guard is not None:
            self.guards += [f"code = pyflag[{2 * j + 1}]", "if code != 0:", f"    return {GUARD}, k, n_rec, {i}, code"]

    def _outputs(self, leaf: Leaf, views: tuple[str, str, str, str], hit: int | None) -> None:
        blk = leaf.block
        xv, uv, pv, yv = views
        fed = leaf.gather_dst.size and blk.has_feedthrough()
        held = hit is not None and blk.hold_output
        gather = _copy("ub", "sig", (leaf.gather_dst, leaf.gather_src)) if fed else []
        stage0, later = list(gather), [] if held else list(gather)
        if blk.output is not no_output:
            call = f"{self.kernel(blk.output, leaf.name)}(ts, {xv}, {uv}, {pv}, {{}})"
            stage0.append(call.format(yv))
            if not held:
                later += self._later_output(leaf, call, yv)
        for lines, body in ((self.stage0, stage0), (self.later, later)):
            if body:
                lines.append(f"# {leaf.name} ({blk.kind})")
                lines += [f"if hit{hit}:", *_indent(body, 1)] if held else body

    def _later_output(self, leaf: Leaf, call: str, yv: str) -> list[str]:
        """The output call at the later stages: in full, or only the entries some block reads, or none.

        The read entries of an output read in part go through a stack scratch
        whose other entries LLVM then never computes.
        """
        y0, ny = leaf.y.start, leaf.y.stop - leaf.y.start
        used = [j for j in range(ny) if y0 + j in self.read]
        if len(used) == ny:
            return [call.format(yv)]
        self.src.pruned[leaf.name] = [j for j in range(ny) if j not in used]
        if not used:
            return []
        sv = f"w{len(self.scratches)}"
        self.scratches[sv] = ny
        lines = [f"{sv}[{j}] = sig[{y0 + j}]" for j in range(ny)]  # as if it were sig
        return lines + [call.format(sv)] + [f"sig[{y0 + j}] = {sv}[{j}]" for j in used]

    def _update(self, leaf: Leaf, xv: str, pv: str, hit: int) -> None:
        blk = leaf.block
        upd = self.kernel(blk.update, leaf.name)
        u0, xn = self.view(f"ub0[{_sl(leaf.u)}]"), self.view(f"xn[{_sl(leaf.x)}]")
        # the interpreted engine copies every entry of xn[leaf.x] back, written or not
        self.updates += [f"if hit{hit}:", f"    {upd}(t, {xv}, {u0}, {pv}, {xn})"]
        xr = range(leaf.x.start, leaf.x.stop)
        if blk.hold_output:
            self.updates += _copy("xd", "xn", (xr, xr), "    ")
        elif xr:
            # unheld outputs read the state at every stage: x[k+1] shows from the next hit on
            self.commits += [f"if hit{hit} and k > 0:", *_copy("xd", "xn", (xr, xr), "    ")]


def _delay_lines(sched: Schedule) -> tuple[list[str], list[str]]:
    """Loading the delayed inputs of stage ``s`` (``k - N`` steps back) and storing this stage's."""
    load, store = [], []
    for j, line in enumerate(sched.delays):
        n = line.src.size
        d0, s0 = int(line.dst[0]), int(line.src[0])
        at = f"o = delay_offset[{j}] + (ring{j} * S + s) * {n}"
        load += [f"if k >= delay_steps[{j}]:", f"    {at}", f"    for i in range({n}):"]
        load += [f"        ub[{d0} + i] = delay_buf[o + i]"]
        load += ["else:", f"    for i in range({n}):", f"        ub[{d0} + i] = delay_initial[{j}]"]
        store += [at, f"for i in range({n}):", f"    delay_buf[o + i] = ub[{s0} + i]"]
    return load, store


def _check_and_record(sched: Schedule) -> list[str]:
    """The finite check of signals and states, then the record: at stage 0, at ``t_k``."""
    NS, NC, ND = sched.n_signals, sched.n_cont, sched.n_disc
    return [
        # a sum is finite unless some term is not (or it overflows, which the exact check below
        # clears): the order does not matter, and four partial sums are no dependency chain
        "a0 = a1 = a2 = a3 = 0.0",
        *_partial_sums("sig", NS),
        *_partial_sums("xc", NC),
        *_partial_sums("xd", ND),
        "if not math.isfinite((a0 + a1) + (a2 + a3)):",
        "    bad = False",
        f"    for i in range({NS}):",
        "        bad = bad or not math.isfinite(sig[i])",
        f"    for i in range({NC}):",
        "        bad = bad or not math.isfinite(xc[i])",
        f"    for i in range({ND}):",
        "        bad = bad or not math.isfinite(xd[i])",
        "    if bad:",
        f"        return {DIVERGED}, k, n_rec, -1, 0.0",
        "if rec_phase == 0:",
        "    for i in range(rec_index.size):",
        "        rec[n_rec, i] = sig[rec_index[i]]",
        "    n_rec += 1",
    ]


def _stages(sched: Schedule, leaves: _Leaves) -> tuple[list[str], list[str]]:
    """Stage 0 (the stage state is ``x_k``; the checks, the record and ``u(t_k)``) and the later stages."""
    NC = sched.n_cont
    load, store = _delay_lines(sched)
    late_gather = _copy("ub", "sig", sched.late_gather())
    # u(t_k) for the discrete updates: only the inputs of blocks that have one
    kept = sorted(
        {
            j
            for leaf in sched.leaves
            if leaf.state_kind == "discrete" and leaf.block.update is not no_update
            for j in range(leaf.u.start, leaf.u.stop)
        }
    )
    first = ["s = 0", "ts = t + c[0] * dt", f"for i in range({NC}):", "    xs[i] = xc[i]"]
    first += load + leaves.stage0 + late_gather + leaves.guards + _check_and_record(sched)
    first += ["if last:", "    break", *_copy("ub0", "ub", (kept, kept)), *store, *leaves.derivatives]
    later = [
        "ts = t + c[s] * dt",
        f"for i in range({NC}):",
        "    xs[i] = xc[i]",
        "for j in range(s):",
        "    if a[s, j] != 0.0:",
        "        f = dt * a[s, j]",
        f"        for i in range({NC}):",
        "            xs[i] += f * kst[j, i]",
    ]
    later += load + leaves.later + late_gather + store + leaves.derivatives
    return first, later


def _prologue(sched: Schedule, leaves: _Leaves, counters: list[tuple[str, str]]) -> list[str]:
    """The step's signature, the size checks, the views and the counters, before the loop over steps."""
    L = [
        f"@njit({STEP_OPTIONS})",
        "def step(k0, k1, n_rec, data, arrays):",
        '    """Steps k0 .. k1 - 1 of a run: (status, step, n_rec, leaf, guard code); see systems.codegen."""',
        f"    {', '.join(RunData._fields)} = data",
        f"    {', '.join(RunArrays._fields)} = arrays",
        "    S = b.size",
    ]
    # The sizes are structure: checking them lets LLVM fold every view's length to a
    # constant, so the kernels' loops over their ports unroll completely.
    NC, ND, NU = sched.n_cont, sched.n_disc, sched.n_inputs
    sizes = {"P": sched.n_params, "xc": NC, "xd": ND, "sig": sched.n_signals, "ub": NU, "xs": NC, "xn": ND, "ub0": NU}
    if leaves.src.python:
        sizes |= {"pyout": leaves.src.python_width, "pyflag": 2 * len(leaves.src.python)}
    L += ["    if " + " or ".join(f"{n}.size != {v}" for n, v in sizes.items()) + f" or kst.shape != (S, {NC}):"]
    L += [f"        return {SHAPE}, k0, n_rec, -1, 0.0"]
    for e, v in leaves.views.items():
        name, _, bounds = e[:-1].partition("[")
        lo, _, hi = bounds.partition(":")
        L.append(f"    {v} = view({name}, {lo}, {hi})")
    L += [f"    {v} = scratch({n})" for v, n in leaves.scratches.items()]
    # integer divisions are slow: k modulo each period, delay length and rec_every are
    # counters, wrapped at the end of every step (one division each per call, none per step)
    L += [f"    {name} = k0 % {mod}" for name, mod in counters]
    return L


def generate(sched: Schedule) -> Source:
    """The step-loop module for ``sched`` (structure only: no parameter value appears in it)."""
    leaves = _Leaves(sched)
    for i, leaf in enumerate(sched.leaves):
        leaves.add(i, leaf)
    src = leaves.src
    counters = [(f"phase{i}", f"period[{i}]") for i in range(len(src.periods))]
    counters += [(f"ring{j}", f"delay_steps[{j}]") for j in range(len(sched.delays))] + [("rec_phase", "rec_every")]
    L = [
        f'"""Generated by systems.compiler (generator version {GENERATOR_VERSION}); do not edit."""',
        "",
        "import math",
        "",
        "import numpy as np",
        "from numba import njit",
        "",
        "from systems.codegen import NoAliasCompiler, row, scratch, view",
        "",
        *(f"K{j} = None" for j in range(len(src.kernels))),
        "",
        "",
        *_prologue(sched, leaves, counters),
        "    for k in range(k0, k1):",
        "        t = k * dt",
        "        last = k == n_steps",
        *(f"        hit{i} = phase{i} == 0" for i in range(len(src.periods))),
        *_indent(leaves.commits, 2),
    ]
    first, later = _stages(sched, leaves)
    L += _indent(first, 2) + ["        for s in range(1, S):"] + _indent(later, 3)
    L += [
        "        for s in range(S):",
        "            f = dt * b[s]",
        f"            for i in range({sched.n_cont}):",
        "                xc[i] += f * kst[s, i]",
        *_indent(leaves.updates, 2),
    ]
    for name, mod in counters:
        L += [f"        {name} += 1", f"        if {name} == {mod}:", f"            {name} = 0"]
    if leaves.python_hits:  # the Python-only leaves update in Python, after the step
        L += [f"        if {' or '.join(leaves.python_hits)}:", f"            return {PYSTEP}, k + 1, n_rec, -1, 0.0"]
    L += [f"    return {OK}, k1, n_rec, -1, 0.0", ""]
    src.text = "\n".join(L)
    return src
