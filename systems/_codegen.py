"""Source generation for compiled diagrams: one numba step loop per diagram structure.

The generated module mirrors ``systems.simulate._run`` statement by statement,
with every slice of the flat arrays written as a literal, so the only things a
run passes in are data: parameters, states, step counts, periods, delay lengths
and the recording plan. Kernels are module globals ``K0, K1, ...`` that the
compiler fills with numba dispatchers before the first call; numba resolves
them at compile time and LLVM inlines their code into the loop. What makes the
loop fast (no reference counts, ``noalias`` arrays, constant-offset views, no
unread outputs after stage 0, no integer division per step) is described in
``docs/compiler.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from blocks.base import _no_derivative, _no_output, _no_update

from .schedule import Schedule

#: Bump when the generated code changes meaning; part of every cache key.
GENERATOR_VERSION = 6

#: Options of the generated step loop (see docs/compiler.md, "What makes the loop fast"):
#: ``_nrt=False``, the loop allocates nothing (every array is an argument) and needs no reference counts on the views it hands the kernels;
#: ``error_model='numpy'``, a division by zero gives inf or nan as numpy does in the
#: interpreted engine, and the finite check stops the run, instead of raising
#: ZeroDivisionError; ``NoAliasCompiler``, the arrays are separate allocations.
STEP_OPTIONS = "cache=True, nogil=True, _nrt=False, error_model='numpy', pipeline_class=NoAliasCompiler"


def _noalias_compiler():
    from numba.core.compiler import Compiler

    class NoAliasCompiler(Compiler):
        """numba's pipeline with ``flags.noalias``: every pointer argument of the step is ``noalias``.

        True of the step loop: each of its arrays is a separate allocation
        (``CompiledDiagram._single_args``) and the kernels only see views of
        them. LLVM then keeps parameters and signals in registers across the
        inlined kernels instead of reloading them after every store.
        """

        def __init__(self, typingctx, targetctx, library, args, return_type, flags, locals):
            flags = flags.copy()
            flags.noalias = True
            super().__init__(typingctx, targetctx, library, args, return_type, flags, locals)

    return NoAliasCompiler


NoAliasCompiler = _noalias_compiler()


def _intrinsics():
    from numba.core import cgutils, types
    from numba.core.imputils import impl_ret_borrowed
    from numba.extending import intrinsic

    f64 = types.Array(types.float64, 1, "C")

    def make(context, builder, data, n):
        intp = context.get_value_type(types.intp)
        out = context.make_array(f64)(context, builder)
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
        ok = arr == f64 and all(isinstance(v, types.IntegerLiteral) for v in (start, stop))
        if not ok or not 0 <= start.literal_value <= stop.literal_value:
            return None
        lo, hi = start.literal_value, stop.literal_value

        def codegen(context, builder, sig, args):
            a = context.make_array(arr)(context, builder, args[0])
            data = builder.gep(a.data, [context.get_constant(types.intp, lo)])
            return impl_ret_borrowed(context, builder, f64, make(context, builder, data, hi - lo)._getvalue())

        return f64(arr, start, stop), codegen

    @intrinsic(prefer_literal=True)
    def scratch(typingctx, size):
        """A float64 array of literal ``size`` on the step's stack, for outputs nobody reads.

        A kernel writing into it leaves the entries nothing reads afterwards
        as dead stores, so LLVM drops their computation (the cosine of a
        probing block whose only consumer takes the sine).
        """
        if not isinstance(size, types.IntegerLiteral) or size.literal_value < 1:
            return None
        n = size.literal_value

        def codegen(context, builder, sig, args):
            data = cgutils.alloca_once(builder, context.get_data_type(types.float64), size=n)
            return make(context, builder, data, n)._getvalue()

        return f64(size), codegen

    f64_2d = types.Array(types.float64, 2, "C")

    @intrinsic(prefer_literal=True)
    def row(typingctx, arr, i, width, start, stop):
        """``arr[i, start:stop]`` of a C-contiguous ``arr`` of literal ``width`` columns (checked by the step)."""
        lits = (width, start, stop)
        ok = arr == f64_2d and isinstance(i, types.Integer) and all(isinstance(v, types.IntegerLiteral) for v in lits)
        if not ok or not 0 <= start.literal_value <= stop.literal_value <= width.literal_value:
            return None
        w, lo, hi = width.literal_value, start.literal_value, stop.literal_value

        def codegen(context, builder, sig, args):
            a = context.make_array(arr)(context, builder, args[0])
            intp = context.get_value_type(types.intp)
            i = context.cast(builder, args[1], sig.args[1], types.intp)
            offset = builder.add(builder.mul(i, intp(w)), intp(lo))
            data = builder.gep(a.data, [offset])
            return impl_ret_borrowed(context, builder, f64, make(context, builder, data, hi - lo)._getvalue())

        return f64(arr, i, width, start, stop), codegen

    return view, scratch, row


view, scratch, row = _intrinsics()


# Status codes returned by the step loop (Python builds the error from them).
OK, GUARD, DIVERGED, SHAPE = 0, 1, 2, 3


@dataclass
class Source:
    """Generated module text and the kernels its globals ``K0, K1, ...`` stand for."""

    text: str
    kernels: list = field(default_factory=list)  # functions, index j is global K{j}
    users: dict[int, list[str]] = field(default_factory=dict)  # kernel index -> leaf names using it
    guards: set[int] = field(default_factory=set)  # kernel indices that are guards (4 arguments)
    periods: list[str] = field(default_factory=list)  # leaf names, index i is per[i]
    pruned: dict[str, list[int]] = field(default_factory=dict)  # leaf -> output entries skipped at stages > 0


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


def _copy(dst: str, src: str, pairs, pad: str) -> list[str]:
    """Scalar assignments for short runs, a loop for long ones (both are plain copies)."""
    lines = []
    for d, s, n in _runs(*pairs) if pairs else []:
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


def _sl(s: slice) -> str:
    return f"{s.start}:{s.stop}"


def generate(sched: Schedule) -> Source:
    """The step-loop module for ``sched`` (structure only: no parameter value appears in it)."""
    src = Source("")
    kernel_index: dict[object, int] = {}

    def kernel(fn, leaf_name: str) -> str:
        if fn not in kernel_index:
            kernel_index[fn] = len(src.kernels)
            src.kernels.append(fn)
        j = kernel_index[fn]
        src.users.setdefault(j, []).append(leaf_name)
        return f"K{j}"

    NC, ND, NU, NS = sched.n_cont, sched.n_disc, sched.n_inputs, sched.n_signals
    # Every kernel argument is a view made once before the loop, with a literal
    # offset and length (``view``): LLVM addresses a port as base + constant.
    views: dict[str, str] = {}
    scratches: dict[str, int] = {}  # stack arrays for outputs read in part, by name
    read = sched.read_signals()

    def view(expr: str) -> str:
        if expr not in views:
            views[expr] = f"v{len(views)}"
        return views[expr]

    # stage 0 and the later stages are generated apart: each body holds only its own calls,
    # so no branch on the stage is left in the loop and LLVM schedules each straight through
    first_lines: list[str] = []
    later_lines: list[str] = []
    der_lines: list[str] = []
    upd_lines: list[str] = []
    commit_lines: list[str] = []
    guard_lines: list[str] = []
    U = "    " * 2  # the discrete updates, once per step; the stage bodies are indented where placed
    for i, leaf in enumerate(sched.leaves):
        blk = leaf.block
        cont = leaf.kind == "continuous"
        if cont:
            xv = view(f"xs[{_sl(leaf.x)}]")
        elif leaf.kind == "discrete":
            xv = view(f"xd[{_sl(leaf.x)}]")
        else:
            xv = view("xs[0:0]")
        uv, pv, yv = view(f"ub[{_sl(leaf.u)}]"), view(f"P[{_sl(leaf.p)}]"), view(f"sig[{_sl(leaf.y)}]")
        fed = leaf.gather_dst.size and blk.has_feedthrough()
        per = None
        if leaf.kind == "discrete":
            per = len(src.periods)
            src.periods.append(leaf.name)
        held = per is not None and blk.hold_output
        gather = _copy("ub", "sig", (leaf.gather_dst, leaf.gather_src), "") if fed else []
        first, later = list(gather), [] if held else list(gather)
        if blk.output is not _no_output:
            call = f"{kernel(blk.output, leaf.name)}(ts, {xv}, {uv}, {pv}, {{}})"
            first.append(call.format(yv))
            y0, ny = leaf.y.start, leaf.y.stop - leaf.y.start
            used = [j for j in range(ny) if y0 + j in read]
            if not held and len(used) == ny:
                later.append(call.format(yv))
            elif not held:
                # after stage 0 only what blocks read is needed: nothing, or the read entries
                # through a stack scratch whose other entries LLVM then never computes
                if used:
                    sv = f"w{len(scratches)}"
                    scratches[sv] = ny
                    later += [f"{sv}[{j}] = sig[{y0 + j}]" for j in range(ny)]  # as if it were sig
                    later += [call.format(sv)]
                    later += [f"sig[{y0 + j}] = {sv}[{j}]" for j in used]
                src.pruned[leaf.name] = [j for j in range(ny) if j not in used]
        for lines, body in ((first_lines, first), (later_lines, later)):
            if body:
                lines.append(f"# {leaf.name} ({blk.kind})")
                lines += [f"if h{per}:", *_indent(body, 1)] if held else body
        if cont and blk.derivative is not _no_derivative:
            der_lines.append(
                f"{kernel(blk.derivative, leaf.name)}(ts, {xv}, {uv}, {pv}, row(kst, s, {NC}, {_sl(leaf.x).replace(':', ', ')}))"
            )
        if per is not None and blk.update is not _no_update:
            # the interpreted engine copies every entry of xn[leaf.x] back, written or not
            upd_lines.append(f"{U}if h{per}:")
            upd_lines.append(
                f"{U}    {kernel(blk.update, leaf.name)}(t, {xv}, {view(f'ub0[{_sl(leaf.u)}]')}, {pv}, {view(f'xn[{_sl(leaf.x)}]')})"
            )
            xr = range(leaf.x.start, leaf.x.stop)
            if blk.hold_output:
                upd_lines += _copy("xd", "xn", (xr, xr), U + "    ")
            elif xr:
                # unheld outputs read the state at every stage: x[k+1] shows from the next hit on
                commit_lines.append(f"        if h{per} and k > 0:")
                commit_lines += _copy("xd", "xn", (xr, xr), "            ")
        if blk.guard is not None:
            g = kernel(blk.guard, leaf.name)
            src.guards.add(int(g[1:]))
            guard_lines.append(f"code = {g}(t, {xv}, {uv}, {pv})")
            guard_lines.append("if code != 0:")
            guard_lines.append(f"    return {GUARD}, k, n_rec, {i}, float(code)")

    gdst, gsrc = (a.tolist() for a in sched.late_gather())
    load_lines, store_lines = [], []
    for j, line in enumerate(sched.delays):
        n = line.src.size
        d0, s0 = int(line.dst[0]), int(line.src[0])
        load_lines += [
            f"if k >= dN[{j}]:",
            f"    o = doff[{j}] + (r{j} * S + s) * {n}",
        ]
        load_lines += [f"    for i in range({n}):", f"        ub[{d0} + i] = dbuf[o + i]"]
        load_lines += ["else:", f"    for i in range({n}):", f"        ub[{d0} + i] = dinit[{j}]"]
        store_lines += [f"o = doff[{j}] + (r{j} * S + s) * {n}"]
        store_lines += [f"for i in range({n}):", f"    dbuf[o + i] = ub[{s0} + i]"]

    # u(t_k) for the discrete updates: only the inputs of blocks that have one
    kept = sorted(
        {
            j
            for leaf in sched.leaves
            if leaf.kind == "discrete" and leaf.block.update is not _no_update
            for j in range(leaf.u.start, leaf.u.stop)
        }
    )
    L = [
        f'"""Generated by systems.compiler (generator version {GENERATOR_VERSION}); do not edit."""',
        "",
        "import math",
        "",
        "import numpy as np",
        "from numba import njit",
        "",
        "from systems._codegen import NoAliasCompiler, row, scratch, view",
        "",
    ]
    L += [f"K{j} = None" for j in range(len(src.kernels))]
    L += [
        "",
        "",
        f"@njit({STEP_OPTIONS})",
        "def step(k0, k1, n_steps, dt, a, b, c, P, xc, xd, sig, ub, xs, xn, ub0, kst,",
        "         per, dN, doff, dinit, dbuf, ridx, re, rec, n_rec):",
        "    S = b.size",
    ]
    # The sizes are structure: checking them lets LLVM fold every view's length to a
    # constant, so the kernels' loops over their ports unroll completely.
    sizes = {"P": sched.n_params, "xc": NC, "xd": ND, "sig": NS, "ub": NU, "xs": NC, "xn": ND, "ub0": NU}
    L += ["    if " + " or ".join(f"{n}.size != {v}" for n, v in sizes.items()) + f" or kst.shape != (S, {NC}):"]
    L += [f"        return {SHAPE}, k0, n_rec, -1, 0.0"]
    for e, v in views.items():
        name, _, bounds = e[:-1].partition("[")
        lo, _, hi = bounds.partition(":")
        L.append(f"    {v} = view({name}, {lo}, {hi})")
    L += [f"    {v} = scratch({n})" for v, n in scratches.items()]
    # integer divisions are slow: k modulo each period, delay length and record_every are
    # counters, wrapped at the end of every step (one division each per call, none per step)
    counters = [(f"c{i}", f"per[{i}]") for i in range(len(src.periods))]
    counters += [(f"r{j}", f"dN[{j}]") for j in range(len(sched.delays))] + [("cr", "re")]
    L += [f"    {name} = k0 % {mod}" for name, mod in counters]
    L += [
        "    for k in range(k0, k1):",
        "        t = k * dt",
        "        last = k == n_steps",
    ]
    L += [f"        h{i} = c{i} == 0" for i in range(len(src.periods))]
    L += commit_lines
    check = [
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
        "if cr == 0:",
        "    for i in range(ridx.size):",
        "        rec[n_rec, i] = sig[ridx[i]]",
        "    n_rec += 1",
    ]
    late_gather = _copy("ub", "sig", (gdst, gsrc), "")
    # stage 0: the stage state is x_k; then the checks, the record and u(t_k), all at t_k
    stage0 = ["s = 0", "ts = t + c[0] * dt", f"for i in range({NC}):", "    xs[i] = xc[i]"]
    stage0 += load_lines + first_lines + late_gather + guard_lines + check + ["if last:", "    break"]
    stage0 += _copy("ub0", "ub", (kept, kept), "") + store_lines + der_lines
    # stages 1 .. S-1; derivatives straight into row s of kst, as the interpreted engine's kst[s][leaf.x]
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
    later += load_lines + later_lines + late_gather + store_lines + der_lines
    L += _indent(stage0, 2) + ["        for s in range(1, S):"] + _indent(later, 3)
    L += [
        "        for s in range(S):",
        "            f = dt * b[s]",
        f"            for i in range({NC}):",
        "                xc[i] += f * kst[s, i]",
    ]
    L += upd_lines
    for name, mod in counters:
        L += [f"        {name} += 1", f"        if {name} == {mod}:", f"            {name} = 0"]
    L += [
        f"    return {OK}, k1, n_rec, -1, 0.0",
        "",
    ]
    src.text = "\n".join(L)
    return src
