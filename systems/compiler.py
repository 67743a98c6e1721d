"""Compiled diagrams: one numba step loop per diagram structure, cached on disk.

``compile_diagram(diagram)`` generates (``systems.codegen``) a module holding one
jitted step loop for the diagram's schedule, writes it to the cache directory
under a name hashed from the structure and from the source of every kernel it
calls, imports it from there and lets numba cache the machine code next to it
(``cache=True``), so a second process starts warm. Parameters, initial states,
step counts, sample periods, delay lengths and the recording plan are
arguments: changing a gain, ``dt`` or the method does not recompile.

The loop replays the interpreted engine (``systems.interpreted``) exactly and
returns a status code; ``systems.runtime.drive`` then builds the same
``SimulationError`` the interpreted engine raises. See ``docs/compiler.md``.
"""

from __future__ import annotations

import builtins
import dis
import enum
import functools
import hashlib
import inspect
import marshal
import os
import sys
import types
import uuid
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from blocks import Block

from . import codegen
from .diagram import Diagram
from .errors import DiagramError, SimulationError
from .result import Result
from .runtime import (
    GUARD,
    OK,
    EngineState,
    Plan,
    Progress,
    divergence_error,
    drive,
    guard_error,
    make_result,
    record_buffer,
    run_outcome,
    set_up,
)
from .schedule import Schedule

__all__ = [
    "CacheWarning",
    "CompiledDiagram",
    "NotCompilableError",
    "cache_dir",
    "compile_diagram",
    "python_only_blocks",
    "status",
    "step_signature",
]

CACHE_ENV = "LEVITAS_CACHE_DIR"


class NotCompilableError(DiagramError):
    """A diagram holds a block numba cannot compile (``python_only``, or a kernel numba rejects).

    Attributes
    ----------
    blocks : list of str
        The offending leaf names.
    """

    def __init__(self, message: str, blocks: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.blocks = list(blocks)


def cache_dir() -> Path:
    """The directory of generated modules: ``$LEVITAS_CACHE_DIR``, else ``~/.cache/levitas``.

    Examples
    --------
    >>> isinstance(cache_dir(), Path)
    True
    """
    env = os.environ.get(CACHE_ENV)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "levitas"


def python_only_blocks(sched: Schedule) -> list[str]:
    """Names of the leaves of ``sched`` whose class sets ``python_only = True``.

    Examples
    --------
    >>> from blocks import Gain
    >>> python_only_blocks(Schedule.build(Gain(2.0)))
    []
    """
    return [leaf.name for leaf in sched.leaves if getattr(leaf.block, "python_only", False)]


# -- fingerprints: what a kernel's compiled code depends on ----------------
#
# numba compiles the globals and closure cells a kernel reads (scalars, arrays, tuples) as
# constants, and resolves the functions it calls once. So the cache key covers, for every
# Python function a kernel reaches: its source, its module's source, and the current value of
# every global, closure cell and module attribute (``cfg.K``) it reads. The values are read
# again at every key computation: a changed global gives another key, never the stale loop.
_DATA = (bool, int, float, complex, str, bytes, type(None), np.generic)


class _Unkeyable(Exception):
    """A kernel reads a global whose value cannot be fingerprinted."""

    def __init__(self, fn, label: str, value) -> None:
        super().__init__(label)
        self.fn, self.label, self.value = fn, label, value


@functools.cache
def _module_digest(name: str | None) -> bytes:
    mod = sys.modules.get(name or "")
    path = getattr(mod, "__file__", None)
    if path and os.path.exists(path):
        with open(path, "rb") as fh:
            return hashlib.sha256(fh.read()).digest()
    return b""


@functools.cache
def _code_digest(code: types.CodeType) -> bytes:
    """The source of a function's code, or its marshalled bytecode when it has no source file."""
    try:
        text = inspect.getsource(code).encode()
    except (OSError, TypeError):
        text = marshal.dumps(code)
    return hashlib.sha256(text).digest()


@functools.cache
def _reads(code: types.CodeType) -> tuple[tuple[str, str, tuple[str, ...]], ...]:
    """``(kind, name, attributes)`` of every global (``kind="global"``) and closure variable
    (``"cell"``) that ``code`` loads, with the attribute chain read from it (``cfg.K``)."""
    ins = list(dis.get_instructions(code))
    out = []
    for i, op in enumerate(ins):
        if op.opname in ("LOAD_GLOBAL", "LOAD_DEREF"):
            attrs = []
            for nxt in ins[i + 1 :]:
                if nxt.opname not in ("LOAD_ATTR", "LOAD_METHOD"):
                    break
                attrs.append(nxt.argval)
            out.append(("global" if op.opname == "LOAD_GLOBAL" else "cell", op.argval, tuple(attrs)))
    for const in code.co_consts:
        if isinstance(const, types.CodeType):  # a nested function or comprehension: same globals
            out += [r for r in _reads(const) if r[0] == "global"]
    return tuple(dict.fromkeys(out))


def _data_bytes(v) -> bytes | None:
    """The bytes of a value numba compiles as a constant (scalars, arrays, tuples of them), else None."""
    if isinstance(v, enum.Enum):
        return repr((type(v).__module__, type(v).__qualname__, v.name, _data_bytes(v.value))).encode()
    if isinstance(v, _DATA):
        return repr((type(v).__name__, v)).encode()
    if isinstance(v, np.ndarray) and not v.dtype.hasobject:
        return repr((v.dtype.str, v.shape)).encode() + np.ascontiguousarray(v).tobytes()
    if isinstance(v, tuple):
        parts = [_data_bytes(e) for e in v]
        if all(p is not None for p in parts):
            return repr(type(v).__qualname__).encode() + b"(" + b",".join(parts) + b")"
    return None


def _is_dispatcher(v) -> bool:
    return isinstance(getattr(v, "py_func", None), types.FunctionType)


def _named(v) -> bytes | None:
    """A module, a class or a library callable (``math.sin``, ``np.zeros``), by its qualified name."""
    if isinstance(v, types.ModuleType):
        return f"module {v.__name__}".encode()
    name = getattr(v, "__qualname__", None) or getattr(v, "__name__", None)
    if (isinstance(v, type) or callable(v)) and isinstance(name, str):
        return f"{type(v).__qualname__} {getattr(v, '__module__', None)}.{name}".encode()
    return None


def _resolve(fn: types.FunctionType, kind: str, name: str, attrs: tuple[str, ...]):
    """``(label, value)`` of one read of ``fn``, following attributes through modules and classes."""
    code = fn.__code__
    if kind == "global":
        if name not in fn.__globals__:
            return None  # a builtin
        v = fn.__globals__[name]
    else:
        if name not in code.co_freevars:
            return None  # a cell of fn's own, not a closure variable
        try:
            v = fn.__closure__[code.co_freevars.index(name)].cell_contents
        except ValueError:  # an empty cell
            return None
    label = name
    for a in attrs:
        if not isinstance(v, (types.ModuleType, type)) or not hasattr(v, a):
            break
        v = getattr(v, a)
        label += "." + a
    return label, v


@dataclass
class _Node:
    """One Python function of a kernel's call graph, with its fingerprint."""

    fn: types.FunctionType
    digest: bytes = b""
    callees: list = field(default_factory=list)  # (kind, name, object) reached by the name alone
    fixed: list = field(default_factory=list)  # (label, object) reached through attributes


def _graph(kernel) -> dict[types.FunctionType, _Node]:
    """Every Python function ``kernel`` reaches, each with a digest of what numba freezes into it."""
    nodes: dict[types.FunctionType, _Node] = {}

    def visit(obj) -> bytes:
        fn = getattr(obj, "py_func", obj)
        if fn in nodes:  # seen, or recursion in progress
            return nodes[fn].digest or f"recursive {fn.__module__}.{fn.__qualname__}".encode()
        node = nodes[fn] = _Node(fn)
        h = hashlib.sha256(f"fn {fn.__module__}.{fn.__qualname__}\n".encode())
        h.update(_code_digest(fn.__code__) + _module_digest(fn.__module__))
        for kind, name, attrs in _reads(fn.__code__):
            found = _resolve(fn, kind, name, attrs)
            if found is None:
                continue
            label, v = found
            data = _data_bytes(v)
            if data is None and (isinstance(v, types.FunctionType) or _is_dispatcher(v)):
                data = visit(v)
                if label == name:
                    node.callees.append((kind, name, v))
                else:
                    node.fixed.append((label, v))
            elif data is None:
                data = _named(v)
            if data is None:
                raise _Unkeyable(fn, label, v)
            h.update(f"\0{kind} {label}=".encode() + data)
        node.digest = h.digest()
        return node.digest

    visit(kernel)
    return nodes


def structure_key(src: codegen.Source, digests: Sequence[bytes]) -> str:
    """The cache key of generated module ``src``: its text, its kernels' ``digests`` and the toolchain."""
    import numba

    h = hashlib.sha256()
    h.update(f"levitas-gen {codegen.GENERATOR_VERSION} numba {numba.__version__} numpy {np.__version__} ".encode())
    h.update(f"python {sys.version_info[:3]} kernels {sorted(_KERNEL_OPTIONS.items())}\n".encode())
    h.update(_module_digest(codegen.__name__))
    h.update(src.text.encode())
    for d in digests:
        h.update(b"\0kernel\0" + d)
    return h.hexdigest()


# -- loading ---------------------------------------------------------------
_modules: dict[str, types.ModuleType] = {}
#: kernel dispatchers by function and digest: a dispatcher holds the values numba froze into it
_dispatchers: dict[tuple[object, bytes], object] = {}
#: the digest with which each function's own numba objects were first compiled in this process:
#: its dispatcher, or the implementation numba keeps for a ``register_jitable`` function
_frozen: dict[object, bytes] = {}
#: cache directories already warned about (one warning per directory and process)
_warned_dirs: set[str] = set()


class CacheWarning(UserWarning):
    """The disk cache of compiled loops could not be used as it is: an entry was rebuilt, or it is bypassed."""


#: Kernels are only called from the step loop: no Python or C entry points to build; no
#: reference counting of the views they receive (an atomic increment and decrement per
#: array argument and call, half the loop's time before generator version 5); numpy's
#: error model, as the step loop's (``codegen.STEP_OPTIONS``).
_KERNEL_OPTIONS = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True, "_nrt": False, "error_model": "numpy"}


def _jitable_options(fn) -> dict | None:
    """The jit options of a ``register_jitable`` function, None for any other (numba's registry, guarded)."""
    from numba.core.registry import cpu_target

    ctx = cpu_target.typing_context
    try:
        ctx.refresh()
        fnty = ctx.resolve_value_type(fn)
    except Exception:  # not a function numba knows
        return None
    for tmpl in getattr(fnty, "templates", ()):
        ov = getattr(tmpl, "_overload_func", None)
        cells = [c.cell_contents for c in getattr(ov, "__closure__", None) or ()]
        if getattr(ov, "__qualname__", "").startswith("register_jitable.") and any(c is fn for c in cells):
            return dict(getattr(tmpl, "_jit_options", {}))
    return None


class _Stale(Exception):
    """A function compiled earlier in this process with other values cannot be replaced by a fresh copy."""


def _fresh(kernel, nodes: dict, stale: set) -> tuple[types.FunctionType, set]:
    """A copy of ``kernel`` calling fresh copies of the functions numba compiled with older values,
    and the functions copied.

    numba keeps one compiled version per function object (for a ``register_jitable`` function, in
    its registration), with the globals it read frozen in. A function whose values changed since,
    and every function on a call path to it, is copied (same code, a new object) and compiled anew.
    A ``register_jitable`` function runs as plain Python in the interpreted engine, so its copy
    agrees with it; a numba dispatcher keeps its frozen values for Python callers too, so no copy
    could agree with the interpreted engine, and a change below one is refused (``_Stale``).
    """
    from numba import njit

    users: dict = {fn: set() for fn in nodes}
    for fn, node in nodes.items():
        for _kind, _name, obj in node.callees:
            users[getattr(obj, "py_func", obj)].add(fn)
        for _label, obj in node.fixed:
            users[getattr(obj, "py_func", obj)].add(fn)
    copied, todo = set(), list(stale)
    while todo:  # the stale functions and their callers
        fn = todo.pop()
        if fn not in copied:
            copied.add(fn)
            todo += users[fn]
    made: dict = {}

    def stand_in(obj):
        fn = getattr(obj, "py_func", obj)
        opts = None if _is_dispatcher(obj) else _jitable_options(fn)
        if opts is None:  # a numba dispatcher keeps its frozen values for Python callers too: no copy agrees
            raise _Stale(f"{fn.__module__}.{fn.__qualname__}")
        opts.pop("nopython", None)  # njit's own
        return njit(copy(fn), **opts)

    def copy(fn):
        if fn in made:
            return made[fn]
        made[fn] = None  # in progress: a recursive function cannot be copied
        node = nodes[fn]
        for label, obj in node.fixed:
            if getattr(obj, "py_func", obj) in copied:
                raise _Stale(label)  # reached through a module attribute: cannot be swapped
        glb, cells = fn.__globals__, list(fn.__closure__ or ())
        names = fn.__code__.co_freevars
        for kind, name, obj in node.callees:
            callee = getattr(obj, "py_func", obj)
            if callee not in copied:
                continue
            if made.get(callee, 0) is None:
                raise _Stale(f"{callee.__module__}.{callee.__qualname__} (recursive)")
            if kind == "global":
                glb = dict(glb) if glb is fn.__globals__ else glb
                glb[name] = stand_in(obj)
            else:
                cells[names.index(name)] = types.CellType(stand_in(obj))
        new = types.FunctionType(fn.__code__, glb, fn.__name__, fn.__defaults__, tuple(cells) or None)
        new.__qualname__, new.__kwdefaults__ = fn.__qualname__, fn.__kwdefaults__
        made[fn] = new
        return new

    return copy(kernel), copied


def _jit(kernel, nodes: dict):
    """The numba dispatcher of ``kernel`` for the values it reads now (``nodes``: its ``_graph``).

    Shared by every diagram in the process while those values stay the same.
    """
    kernel = getattr(kernel, "py_func", kernel)
    key = (kernel, nodes[kernel].digest)
    if key not in _dispatchers:
        from numba import njit

        stale = {fn for fn, node in nodes.items() if _frozen.get(fn, node.digest) != node.digest}
        fn, copied = _fresh(kernel, nodes, stale) if stale else (kernel, set())
        for f, node in nodes.items():
            if f not in copied:  # compiled now, if not before: its values are today's
                _frozen.setdefault(f, node.digest)
        _dispatchers[key] = njit(fn, **_KERNEL_OPTIONS)
    return _dispatchers[key]


def _module_path(key: str) -> Path:
    return cache_dir() / f"levitas_{key[:32]}.py"


def _warn_cache(message: str) -> None:
    warnings.warn(message, CacheWarning, stacklevel=4)


def _write_once(path: Path, text: str) -> None:
    """Write ``path`` unless it already holds ``text``; never rewrite a good one (numba keys its index on it).

    A file holding anything else (truncated, or garbage) is discarded, with a warning, and rewritten.
    """
    data = text.encode()
    try:
        old = path.read_bytes()
    except FileNotFoundError:
        old = None
    if old == data:
        return
    if old is not None:
        _warn_cache(f"compiled-loop cache entry {path} could not be read (not the generated module); rebuilt")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.write_bytes(data)
    try:
        if old is not None:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # atomic, and never clobbers a concurrent writer's file
            except FileExistsError:
                pass
    finally:
        tmp.unlink(missing_ok=True)


def _exec_module(name: str, text: str, filename: str) -> types.ModuleType:
    """Run module ``text`` (compiled here, so no stale or corrupt ``.pyc`` is ever read)."""
    mod = types.ModuleType(name)
    if os.path.exists(filename):
        mod.__file__ = filename
    sys.modules[name] = mod
    exec(builtins.compile(text, filename, "exec"), mod.__dict__)
    return mod


def _module_on_disk(src: codegen.Source, key: str) -> types.ModuleType | None:
    """The generated module from the cache directory (written if new), or None if the directory is unusable."""
    path = _module_path(key)
    try:
        _write_once(path, src.text)
        return _exec_module(f"levitas_gen_{key[:32]}", src.text, str(path))
    except (OSError, RuntimeError) as err:  # RuntimeError: numba finds no writable place for its cache
        where = str(cache_dir())
        if where not in _warned_dirs:
            _warned_dirs.add(where)
            _warn_cache(
                f"the compiled-loop cache directory {where} (${CACHE_ENV}) cannot be used ({err}); compiling in "
                f"memory, without a disk cache: set {CACHE_ENV} to a writable directory"
            )
        return None


def _module_in_memory(src: codegen.Source, key: str) -> types.ModuleType:
    return _exec_module(f"levitas_mem_{key[:32]}", codegen.uncached(src.text), f"<levitas step loop {key[:12]}>")


def _load(src: codegen.Source, key: str, graphs: Sequence[dict], sched: Schedule) -> types.ModuleType:
    mod = _modules.get(key)
    if mod is not None:
        return mod
    mod = _module_on_disk(src, key) or _module_in_memory(src, key)
    _bind_kernels(mod, src, graphs, sched)
    _modules[key] = mod
    return mod


def _bind_kernels(mod: types.ModuleType, src: codegen.Source, graphs: Sequence[dict], sched: Schedule) -> None:
    for j, fn in enumerate(src.kernels):
        try:
            disp = _jit(fn, graphs[j])
        except _Stale as err:
            names = src.users[j]
            kinds = sorted({sched.leaf(n).block.kind for n in names})
            raise NotCompilableError(
                f"the kernel of block(s) {', '.join(map(repr, names))} ({', '.join(kinds)}) calls {err}, compiled "
                "earlier in this process with other values of the globals it reads (numba freezes them as "
                "constants), and it cannot be compiled anew; pass such values as parameters, or use "
                "engine='interpreted'",
                names,
            ) from None
        setattr(mod, f"K{j}", disp)


def _unreadable_cache(disp) -> tuple[str, Exception] | None:
    """The file of ``disp``'s numba cache that cannot be read, and why; None if it reads (numba's cache, guarded)."""
    cache = getattr(disp, "_cache", None)
    files = getattr(cache, "_cache_file", None)
    if files is None:
        return None
    try:
        index = files._load_index()
    except Exception as err:  # truncated, garbage: pickle raises anything
        return files._index_path, err
    for name in index.values():
        try:
            files._load_data(name)
        except Exception as err:
            return files._data_path(name), err
    try:
        cache.load_overload(step_signature(), disp.targetctx)
    except Exception as err:  # the data unpickles but its object code does not load
        return (files._data_path(next(iter(index.values()))) if index else files._index_path), err
    return None


def _kernel_error(mod, src: codegen.Source, sched: Schedule, exc: Exception) -> NotCompilableError:
    """Find which kernel numba rejects, to name its blocks."""
    from numba import float64
    from numba import types as nbt

    arr = nbt.float64[::1]
    for j in range(len(src.kernels)):
        disp = getattr(mod, f"K{j}")
        sig = (float64, arr, arr, arr) if j in src.guards else (float64, arr, arr, arr, arr)
        try:
            disp.compile(sig)
        except Exception as err:  # numba raises many error types; any of them names the culprit
            names = src.users[j]
            kinds = sorted({sched.leaf(n).block.kind for n in names})
            lines = [ln.strip() for ln in str(err).splitlines()]
            useful = [ln for ln in lines if ln and not ln.startswith(("Failed in", "During:", "File ", "^"))]
            first = useful[0] if useful else type(err).__name__
            if _allocates(src.kernels[j], sig):
                first = (
                    "the kernel allocates arrays, and the compiled loop allocates nothing (no reference "
                    "counting, _nrt=False); write into its output or parameter views instead"
                )
            return NotCompilableError(
                f"numba cannot compile the kernels of block(s) {', '.join(map(repr, names))} ({', '.join(kinds)}): "
                f"{first}; use engine='interpreted'",
                names,
            )
    return NotCompilableError(f"numba cannot compile the step loop: {exc}")


def _allocates(fn, sig) -> bool:
    """Whether ``fn`` compiles once numba's reference-counted allocation is allowed."""
    from numba import njit

    opts = {k: v for k, v in _KERNEL_OPTIONS.items() if k != "_nrt"}
    try:
        njit(fn, **opts).compile(sig)
    except Exception:  # any failure: it fails for another reason too
        return False
    return True


def step_signature() -> tuple:
    """numba types of the generated ``step(k0, k1, n_rec, data, arrays)``; every array C-contiguous.

    Examples
    --------
    >>> len(step_signature())
    5
    """
    from numba import float64, int64
    from numba.core.types import BaseTuple

    v, m, iv = float64[::1], float64[:, ::1], int64[::1]
    data = BaseTuple.from_types((int64, float64, m, v, v, v, iv, iv, iv, v, iv, int64), codegen.RunData)
    arrays = BaseTuple.from_types((v, v, v, v, v, v, v, m, v, m), codegen.RunArrays)
    return (int64, int64, int64, data, arrays)


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _int_array(values) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(list(values), dtype=np.int64).reshape(-1))


class CompiledDiagram:
    """A diagram's schedule bound to its jitted step loop.

    Obtain one with ``compile_diagram(diagram)``; ``simulate(..., engine="compiled")``
    and ``simulate_batch`` use it. It holds no run state: every run allocates
    its own arrays, so one object serves any number of runs and parameter sets.

    Attributes
    ----------
    sched : Schedule
    key : str
        The structure hash naming the generated module in ``cache_dir()``.
    path : pathlib.Path
        The generated module.
    """

    def __init__(
        self, sched: Schedule, src: codegen.Source, key: str, module: types.ModuleType, graphs: Sequence[dict] = ()
    ) -> None:
        self.sched = sched
        self.src = src
        self.key = key
        self.module = module
        self.graphs = list(graphs)

    @property
    def path(self) -> Path | None:
        """The generated module in ``cache_dir()``, or None when it was compiled in memory."""
        f = getattr(self.module, "__file__", None)
        return Path(f) if f else None

    @property
    def step(self):
        """The numba dispatcher of the step loop."""
        return self.module.step

    # -- argument assembly -------------------------------------------------
    def step_arguments(
        self,
        plan: Plan,
        P: np.ndarray,
        n_steps: int,
        rec: np.ndarray | None = None,
        x0: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[codegen.RunData, codegen.RunArrays]:
        """The step loop's ``data`` and ``arrays`` for a run of ``plan``: every array its own allocation.

        The loop's arrays are ``noalias`` (``codegen.NoAliasCompiler``), so no
        two of them may share memory; ``rec`` (``runtime.record_buffer``) is
        allocated here if None; ``x0`` (``runtime.start_state``) is copied, the
        blocks' ``x0`` if None.
        """
        sched, m = self.sched, plan.method
        sizes = [line.src.size for line in sched.delays]
        lengths = [N * m.stages * n for N, n in zip(plan.delay_steps, sizes)]
        offsets = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)])
        data = codegen.RunData(
            n_steps=n_steps,
            dt=plan.dt,
            a=np.ascontiguousarray(m.a, dtype=float),
            b=np.ascontiguousarray(m.b, dtype=float),
            c=np.ascontiguousarray(m.c, dtype=float),
            P=np.ascontiguousarray(P, dtype=float),
            period=_int_array(plan.period_steps[name] for name in self.src.periods),
            delay_steps=_int_array(plan.delay_steps),
            delay_offset=_int_array(offsets[:-1]),
            delay_initial=np.array([line.initial for line in sched.delays], dtype=float),
            rec_index=_int_array(plan.record_index),
            rec_every=plan.record_every,
        )
        xc, xd = sched.initial_states() if x0 is None else (np.array(a, dtype=float) for a in x0)
        arrays = codegen.RunArrays(
            xc=xc,
            xd=xd,
            sig=np.zeros(sched.n_signals),
            ub=np.zeros(sched.n_inputs),
            xs=xc.copy(),
            xn=xd.copy(),
            ub0=np.zeros(sched.n_inputs),
            kst=np.zeros((m.stages, sched.n_cont)),
            delay_buf=np.zeros(int(offsets[-1])),
            rec=record_buffer(plan, n_steps) if rec is None else rec,
        )
        return data, arrays

    def ensure_compiled(self) -> CompiledDiagram:
        """Compile (or load from the disk cache) the step loop now rather than at the first run.

        A cache entry numba cannot read (a corrupt index or object file) is
        discarded, with a ``CacheWarning`` naming it, and the loop rebuilt.
        """
        if self.step.signatures:
            return self
        try:
            self.step.compile(step_signature())
            return self
        except Exception as exc:  # a TypingError, LoweringError, ... from some kernel; or an unreadable cache
            bad = _unreadable_cache(self.step)
            if bad is None:
                raise _kernel_error(self.module, self.src, self.sched, exc) from exc
        path, err = bad
        why = f"compiled-loop cache entry {path} could not be read ({type(err).__name__}: {err})"
        try:
            os.remove(path)
            _warn_cache(f"{why}; rebuilt")
        except OSError as cannot:  # cannot discard it: compile this loop in memory instead
            _warn_cache(f"{why}, nor removed ({cannot}); compiling this loop in memory")
            self.module = _module_in_memory(self.src, self.key)
            _bind_kernels(self.module, self.src, self.graphs, self.sched)
            _modules[self.key] = self.module
        try:
            self.step.compile(step_signature())
        except Exception as exc:
            raise _kernel_error(self.module, self.src, self.sched, exc) from exc
        return self

    # -- runs --------------------------------------------------------------
    def run(
        self,
        plan: Plan,
        P: np.ndarray,
        n_steps: int,
        progress: bool = False,
        rec: np.ndarray | None = None,
        x0: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Result:
        """Run ``n_steps`` of ``plan`` with parameter vector ``P``; the engine behind ``simulate``.

        ``rec`` is the record to write (``runtime.record_buffer``), allocated
        here if None; ``x0`` the states to start from (``runtime.start_state``).
        """
        if plan.sched is not self.sched and codegen.generate(plan.sched).text != self.src.text:
            raise ValueError("the plan was built for a diagram of another structure; compile that diagram")
        self.ensure_compiled()
        data, arrays = self.step_arguments(plan, P, n_steps, rec, x0)

        def steps(k0: int, k1: int, n_rec: int) -> tuple:
            out = self.step(k0, k1, n_rec, data, arrays)
            if out[0] == codegen.SHAPE:  # step_arguments sizes them from the same schedule
                raise RuntimeError(f"compiled step loop {self.key[:12]}: an array of the wrong size")
            return out

        return drive(plan, data.P, n_steps, steps, arrays, arrays.rec, "compiled", progress)

    def advance(self, plan: Plan, P: np.ndarray, state: EngineState, n: int) -> EngineState:
        """The engine state ``n`` steps after ``state`` (``interpreted.advance``, compiled: the same bits)."""
        self.ensure_compiled()
        rec = np.zeros((n // plan.record_every + 2, plan.record_index.size))
        data, arrays = self.step_arguments(plan, P, state.k + n + 1, rec)
        arrays.xc[:], arrays.xd[:], arrays.sig[:], arrays.xn[:] = state.xc, state.xd, state.sig, state.xn
        for off, N, past in zip(data.delay_offset, data.delay_steps, state.past):
            ring = arrays.delay_buf[off : off + past.size].reshape(past.shape)
            ring[EngineState.slots(state.k, int(N))] = past
        status, k, _n_rec, leaf, code = self.step(state.k, state.k + n, 0, data, arrays)
        if status == GUARD:
            raise guard_error(plan, leaf, code, k, make_result(plan, rec, 0, plan.info(n, "compiled")))
        if status != OK:
            raise divergence_error(plan, data.P, k, arrays, make_result(plan, rec, 0, plan.info(n, "compiled")))
        past = []
        for off, N, old in zip(data.delay_offset, data.delay_steps, state.past):
            ring = arrays.delay_buf[off : off + old.size].reshape(old.shape)
            past.append(ring[EngineState.slots(state.k + n, int(N))])
        return EngineState(state.k + n, arrays.xc.copy(), arrays.xd.copy(), arrays.sig.copy(), arrays.xn.copy(), past)

    def run_batch(
        self,
        plan: Plan,
        Ps: np.ndarray,
        n_steps: int,
        progress: bool = False,
        threads: int | None = None,
        rec: np.ndarray | None = None,
        x0s: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> list[Result | SimulationError]:
        """Run every row of ``Ps``, in parallel threads; a Result per run, or the SimulationError it stopped with.

        The step loop releases the GIL (``nogil=True``), so a thread pool runs
        as many runs at once as there are threads, each with its own arrays.
        Run ``r`` records into ``rec[r]`` (``runtime.record_buffer(plan, n_steps, runs)``)
        and starts from ``x0s[r]`` (``runtime.start_state``; the blocks' ``x0`` if None).
        """
        self.ensure_compiled()
        Ps = np.atleast_2d(np.asarray(Ps, dtype=float))
        R = Ps.shape[0]
        threads = max(1, min(R, threads or _cpu_count()))
        if rec is None:
            rec = record_buffer(plan, n_steps, R)

        def one(r: int) -> Result | SimulationError:
            x0 = None if x0s is None else x0s[r]
            return run_outcome(lambda: self.run(plan, Ps[r], n_steps, rec=rec[r], x0=x0), r)

        with Progress(R, progress, unit="run") as bar:
            if threads == 1:
                out = []
                for r in range(R):
                    out.append(one(r))
                    bar.advance()
                return out
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=threads) as pool:
                futures = [pool.submit(one, r) for r in range(R)]
                for f in futures:
                    f.add_done_callback(lambda _f: bar.advance())
                return [f.result() for f in futures]

    def simulate(
        self,
        t_final: float,
        dt: float,
        *,
        method: str = "rk4",
        record: Sequence[str] | None = None,
        record_every: int = 1,
        progress: bool = False,
        params: Mapping[str, object] | None = None,
        x0: Mapping[str, object] | None = None,
    ) -> Result:
        """``systems.simulate`` with this compiled loop; same arguments and result.

        Data ``inputs=`` change the diagram's structure: pass them to
        ``systems.simulate(..., engine="compiled")``, which compiles the fed diagram.

        Examples
        --------
        >>> from blocks import Constant, Integrator
        >>> d = Diagram()
        >>> _ = d.add("c", Constant(1.0)); _ = d.add("i", Integrator())
        >>> d.connect("c.y", "i.u")
        >>> float(compile_diagram(d).simulate(1.0, 0.25, record=["i.y"])["i.y"][-1])
        1.0
        """
        from .runtime import start_state

        plan, P, rec = set_up(self.sched, t_final, dt, method, record, record_every, params)
        return self.run(plan, P, plan.n_steps, progress, rec, start_state(plan.sched, x0))

    def __repr__(self) -> str:
        return f"<CompiledDiagram {self.key[:12]}: {len(self.sched.leaves)} leaves, {len(self.src.kernels)} kernels>"


def _prepare(diagram) -> tuple[Schedule, codegen.Source, str, list[dict]]:
    """The schedule, the generated module, its cache key and the kernels' call graphs (``_graph``)."""
    sched = diagram if isinstance(diagram, Schedule) else Schedule.build(diagram)
    bad = python_only_blocks(sched)
    if bad:
        kinds = sorted({sched.leaf(n).block.kind for n in bad})
        raise NotCompilableError(
            f"block(s) {', '.join(map(repr, bad))} ({', '.join(kinds)}) are Python-only (python_only = True) "
            "and cannot be compiled; use engine='interpreted'",
            bad,
        )
    src = codegen.generate(sched)
    graphs = []
    for j, fn in enumerate(src.kernels):
        try:
            graphs.append(_graph(fn))
        except _Unkeyable as err:
            names = src.users[j]
            kinds = sorted({sched.leaf(n).block.kind for n in names})
            raise NotCompilableError(
                f"the kernel of block(s) {', '.join(map(repr, names))} ({', '.join(kinds)}) reads global "
                f"{err.label!r} of {err.fn.__module__}.{err.fn.__qualname__}, a {type(err.value).__name__}: numba "
                "would freeze it into the compiled loop and the cache cannot tell when it changes; pass it as a "
                "parameter (or a number, an array or a tuple of them), or use engine='interpreted'",
                names,
            ) from None
    digests = [g[getattr(fn, "py_func", fn)].digest for fn, g in zip(src.kernels, graphs)]
    return sched, src, structure_key(src, digests), graphs


def compile_diagram(diagram: Diagram | Block | Schedule) -> CompiledDiagram:
    """Compile ``diagram`` into one numba step loop, or fetch it from the caches.

    The generated module is keyed by the diagram's structure and its kernels'
    source: an in-process table avoids any work for a structure seen before,
    and numba's disk cache makes a new process start warm.

    Raises
    ------
    NotCompilableError
        A Python-only block, or a kernel numba rejects; the error names the blocks.

    Examples
    --------
    >>> from blocks import Gain, Sine
    >>> d = Diagram()
    >>> _ = d.add("s", Sine(1.0, 5.0)); _ = d.add("g", Gain(2.0))
    >>> d.connect("s.y", "g.u")
    >>> cd = compile_diagram(d)
    >>> cd.simulate(0.1, 1e-3, params={"g.k": 3.0})["g.y"].shape
    (101,)
    """
    sched, src, key, graphs = _prepare(diagram)
    mod = _load(src, key, graphs, sched)
    return CompiledDiagram(sched, src, key, mod, graphs).ensure_compiled()


def status(diagram: Diagram | Block | Schedule) -> str:
    """How ready a compiled loop is: ``"hot"`` (in this process), ``"warm"`` (on disk), ``"cold"`` or ``"python"``.

    ``"python"`` means a block that cannot be compiled (Python-only, or a kernel
    reading a global the cache cannot fingerprint); ``simulate(engine="auto")``
    uses this to weigh compile time against run time.

    Examples
    --------
    >>> from blocks import Gain
    >>> status(Gain(1.0)) in ("hot", "warm", "cold")
    True
    """
    try:
        _, src, key, _ = _prepare(diagram)
    except NotCompilableError:
        return "python"
    mod = _modules.get(key)
    if mod is not None and mod.step.signatures:
        return "hot"
    try:
        return "warm" if _module_path(key).exists() else "cold"
    except OSError:  # an unreadable cache directory: compiling will fall back to memory
        return "cold"
