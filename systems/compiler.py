"""Compiled diagrams: one numba step loop per diagram structure, cached on disk.

``compile(diagram)`` generates (``systems._codegen``) a module holding one
jitted step loop for the diagram's schedule, writes it to the cache directory
under a name hashed from the structure and from the source of every kernel it
calls, imports it from there and lets numba cache the machine code next to it
(``cache=True``), so a second process starts warm. Parameters, initial states,
step counts, sample periods, delay lengths and the recording plan are
arguments: changing a gain, ``dt`` or the method does not recompile.

The loop replays ``systems.simulate._run`` exactly and returns a status code;
Python then builds the same ``SimulationError`` the interpreted engine raises.
See ``docs/compiler.md``.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import inspect
import marshal
import os
import sys
import types
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from blocks import Block

from . import _codegen
from .diagram import Diagram
from .errors import DiagramError, SimulationError
from .result import Result
from .schedule import Schedule
from .simulate import Plan, _describe, _first_nonfinite, _params, _result, n_steps_for

__all__ = ["CompiledDiagram", "NotCompilableError", "cache_dir", "compile", "python_only_blocks"]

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
_SIMPLE = (bool, int, float, complex, str, bytes, type(None), np.generic)


@functools.cache
def _module_source(name: str | None) -> bytes:
    mod = sys.modules.get(name or "")
    path = getattr(mod, "__file__", None)
    if path and os.path.exists(path):
        with open(path, "rb") as fh:
            return fh.read()
    return b""


def _value_bytes(v) -> bytes | None:
    if isinstance(v, _SIMPLE):
        return repr((type(v).__name__, v)).encode()
    if isinstance(v, np.ndarray):
        return repr((v.dtype.str, v.shape)).encode() + np.ascontiguousarray(v).tobytes()
    if isinstance(v, tuple) and all(isinstance(e, _SIMPLE) for e in v):
        return repr(v).encode()
    return None


def _code_names(code: types.CodeType) -> set[str]:
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _code_names(const)
    return names


def _fingerprint(fn, h, seen: set[int]) -> None:
    """Feed ``h`` with everything numba freezes into ``fn``'s machine code.

    That is the source of the module defining ``fn`` (it also holds the numba
    overloads of helpers such as ``_rng.uniform01``), the values of the simple
    globals and closure cells it reads (numba compiles them as constants), and
    recursively the same for the functions it calls.
    """
    fn = getattr(fn, "py_func", fn)  # a numba dispatcher
    if id(fn) in seen or not isinstance(fn, types.FunctionType):
        return
    seen.add(id(fn))
    code = fn.__code__
    h.update(f"fn {fn.__module__}.{fn.__qualname__}\n".encode())
    try:
        h.update(inspect.getsource(fn).encode())
    except (OSError, TypeError):
        h.update(marshal.dumps(code))
    h.update(hashlib.sha256(_module_source(fn.__module__)).digest())
    refs = [(n, fn.__globals__[n]) for n in sorted(_code_names(code)) if n in fn.__globals__]
    refs += [(f"<cell {n}>", c.cell_contents) for n, c in zip(code.co_freevars, fn.__closure__ or ())]
    for name, v in refs:
        b = _value_bytes(v)
        if b is not None:
            h.update(name.encode() + b"=" + b)
        elif callable(v):
            _fingerprint(v, h, seen)


_digests: dict[object, bytes] = {}


def _digest(fn) -> bytes:
    """``_fingerprint`` of ``fn`` as a digest, memoized per function object."""
    if fn not in _digests:
        h = hashlib.sha256()
        _fingerprint(fn, h, set())
        _digests[fn] = h.digest()
    return _digests[fn]


def structure_key(src: _codegen.Source) -> str:
    """The cache key of generated module ``src``: its text, its kernels and the toolchain."""
    import numba

    h = hashlib.sha256()
    h.update(f"levitas-gen {_codegen.GENERATOR_VERSION} numba {numba.__version__} numpy {np.__version__} ".encode())
    h.update(f"python {sys.version_info[:3]} kernels {sorted(_KERNEL_OPTIONS.items())}\n".encode())
    h.update(_module_source(_codegen.__name__))
    h.update(src.text.encode())
    for fn in src.kernels:
        h.update(b"\0kernel\0" + _digest(fn))
    return h.hexdigest()


# -- loading ---------------------------------------------------------------
_modules: dict[str, types.ModuleType] = {}
_dispatchers: dict[object, object] = {}


#: Kernels are only called from the step loop: no Python or C entry points to build; no
#: reference counting of the views they receive (an atomic increment and decrement per
#: array argument and call, half the loop's time before generator version 5); numpy's
#: error model, as the step loop's (``_codegen.STEP_OPTIONS``).
_KERNEL_OPTIONS = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True, "_nrt": False, "error_model": "numpy"}


def _jit(fn):
    """One numba dispatcher per kernel function, shared by every diagram in the process."""
    if fn not in _dispatchers:
        from numba import njit

        _dispatchers[fn] = njit(fn, **_KERNEL_OPTIONS)
    return _dispatchers[fn]


def _module_path(key: str) -> Path:
    return cache_dir() / f"levitas_{key[:32]}.py"


def _write_once(path: Path, text: str) -> None:
    """Write ``path`` unless it already holds ``text``; never rewrite it (numba checks its mtime)."""
    if path.exists() and path.read_text() == text:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    try:
        if path.exists():  # a stale or truncated file: replace it
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # atomic, and never clobbers a concurrent writer's file
            except FileExistsError:
                pass
    finally:
        if tmp.exists():
            tmp.unlink()


def _load(src: _codegen.Source, key: str) -> types.ModuleType:
    mod = _modules.get(key)
    if mod is not None:
        return mod
    path = _module_path(key)
    _write_once(path, src.text)
    name = f"levitas_gen_{key[:32]}"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    for j, fn in enumerate(src.kernels):
        setattr(mod, f"K{j}", _jit(fn))
    _modules[key] = mod
    return mod


def _kernel_error(mod, src: _codegen.Source, sched: Schedule, exc: Exception) -> NotCompilableError:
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


def _STEP_SIG() -> tuple:
    """Argument types of the generated ``step`` (every array C-contiguous)."""
    from numba import float64, int64

    v, m, iv = float64[::1], float64[:, ::1], int64[::1]
    return (int64, int64, int64, float64, m, v, v, v, v, v, v, v, v, v, v, m, iv, iv, iv, v, v, iv, int64, m, int64)


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _int_array(values) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(list(values), dtype=np.int64).reshape(-1))


class CompiledDiagram:
    """A diagram's schedule bound to its jitted step loop.

    Obtain one with ``compile(diagram)``; ``simulate(..., engine="compiled")``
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

    def __init__(self, sched: Schedule, src: _codegen.Source, key: str, module: types.ModuleType) -> None:
        self.sched = sched
        self.src = src
        self.key = key
        self.module = module
        self.path = Path(module.__file__)

    @property
    def step(self):
        """The numba dispatcher of the step loop."""
        return self.module.step

    # -- argument assembly -------------------------------------------------
    def _layout(self, plan: Plan) -> dict:
        S = plan.method.stages
        sizes = [line.src.size for line in self.sched.delays]
        lengths = [N * S * n for N, n in zip(plan.delay_steps, sizes)]
        doff = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)])
        m = plan.method
        return {
            "a": np.ascontiguousarray(m.a, dtype=float),
            "b": np.ascontiguousarray(m.b, dtype=float),
            "c": np.ascontiguousarray(m.c, dtype=float),
            "per": _int_array(plan.period_steps[name] for name in self.src.periods),
            "dN": _int_array(plan.delay_steps),
            "doff": _int_array(doff[:-1]),
            "dinit": np.array([line.initial for line in self.sched.delays], dtype=float),
            "dsize": int(doff[-1]),
            "ridx": _int_array(plan.record_index),
        }

    def _single_args(self, plan: Plan, P: np.ndarray, n_steps: int) -> tuple:
        sched, L = self.sched, self._layout(plan)
        xc, xd = sched.initial_states()
        rows = n_steps // plan.record_every + 1
        return (
            n_steps,
            plan.dt,
            L["a"],
            L["b"],
            L["c"],
            np.ascontiguousarray(P, dtype=float),
            xc,
            xd,
            np.zeros(sched.n_signals),
            np.zeros(sched.n_inputs),
            xc.copy(),
            xd.copy(),
            np.zeros(sched.n_inputs),
            np.zeros((plan.method.stages, sched.n_cont)),
            L["per"],
            L["dN"],
            L["doff"],
            L["dinit"],
            np.zeros(L["dsize"]),
            L["ridx"],
            plan.record_every,
            np.zeros((rows, L["ridx"].size)),
        )

    def ensure_compiled(self) -> CompiledDiagram:
        """Compile (or load from the disk cache) the step loop now rather than at the first run."""
        if not self.step.signatures:
            try:
                self.step.compile(_STEP_SIG())
            except Exception as exc:  # a TypingError, LoweringError, ... from some kernel
                raise _kernel_error(self.module, self.src, self.sched, exc) from exc
        return self

    # -- runs --------------------------------------------------------------
    def run(self, plan: Plan, P: np.ndarray, n_steps: int, progress: bool = False) -> Result:
        """Run ``n_steps`` of ``plan`` with parameter vector ``P``; the engine behind ``simulate``."""
        if plan.sched is not self.sched and _codegen.generate(plan.sched).text != self.src.text:
            raise ValueError("the plan was built for a diagram of another structure; compile that diagram")
        self.ensure_compiled()
        args = self._single_args(plan, P, n_steps)
        (n, dt, a, b, c, P, xc, xd, sig, ub, xs, xn, ub0, kst, per, dN, doff, dinit, dbuf, ridx, re, rec) = args
        info = {"dt": plan.dt, "method": plan.method.name, "engine": "compiled", "steps": n_steps}
        bar = None
        bounds = [0, n_steps + 1]
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n_steps, unit="step", mininterval=0.5)
            chunk = max(1, n_steps // 200)
            bounds = list(range(0, n_steps + 1, chunk)) + [n_steps + 1]
        n_rec = 0
        try:
            for k0, k1 in zip(bounds[:-1], bounds[1:]):
                status, k, n_rec, which, code = self.step(
                    k0, k1, n, dt, a, b, c, P, xc, xd, sig, ub, xs, xn, ub0, kst, per, dN, doff, dinit, dbuf, ridx, re,
                    rec, n_rec,
                )  # fmt: skip
                if status == _codegen.SHAPE:  # _single_args sizes them from the same schedule
                    raise RuntimeError(f"compiled step loop {self.key[:12]}: an array of the wrong size")
                if status != _codegen.OK:
                    raise _error(plan, status, k, which, code, sig, xc, xd, ub, rec, n_rec, info)
                if bar is not None:
                    bar.update(min(k1, n_steps) - bar.n)
        finally:
            if bar is not None:
                bar.close()
        return _result(plan, rec, n_rec, info)

    def run_batch(
        self, plan: Plan, Ps: np.ndarray, n_steps: int, progress: bool = False, threads: int | None = None
    ) -> list[Result | SimulationError]:
        """Run every row of ``Ps``, in parallel threads; a Result per run, or the SimulationError it stopped with.

        The step loop releases the GIL (``nogil=True``), so a thread pool runs
        as many runs at once as there are threads, each with its own arrays.
        """
        self.ensure_compiled()
        Ps = np.atleast_2d(np.asarray(Ps, dtype=float))
        R = Ps.shape[0]
        threads = max(1, min(R, threads or _cpu_count()))

        def one(r: int) -> Result | SimulationError:
            try:
                res = self.run(plan, Ps[r], n_steps)
            except SimulationError as err:
                err.result.info["run"] = r
                return err
            res.info["run"] = r
            return res

        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=R, unit="run")
        try:
            if threads == 1:
                out = []
                for r in range(R):
                    out.append(one(r))
                    if bar is not None:
                        bar.update(1)
                return out
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=threads) as pool:
                futures = [pool.submit(one, r) for r in range(R)]
                if bar is not None:
                    for f in futures:
                        f.add_done_callback(lambda _f: bar.update(1))
                return [f.result() for f in futures]
        finally:
            if bar is not None:
                bar.close()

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
    ) -> Result:
        """``systems.simulate`` with this compiled loop; same arguments and result.

        Examples
        --------
        >>> from blocks import Constant, Integrator
        >>> d = Diagram()
        >>> _ = d.add("c", Constant(1.0)); _ = d.add("i", Integrator())
        >>> d.connect("c.y", "i.u")
        >>> float(compile(d).simulate(1.0, 0.25, record=["i.y"])["i.y"][-1])
        1.0
        """
        n_steps = n_steps_for(t_final, dt)
        self.sched.check_connected()
        plan = Plan(self.sched, dt, method, record, record_every)
        return self.run(plan, _params(self.sched, params), n_steps, progress)

    def __repr__(self) -> str:
        return f"<CompiledDiagram {self.key[:12]}: {len(self.sched.leaves)} leaves, {len(self.src.kernels)} kernels>"


def _error(plan: Plan, status, k, which, code, sig, xc, xd, ub, rec, n_rec, info) -> SimulationError:
    """The SimulationError the interpreted engine raises for the same stop."""
    sched = plan.sched
    t = k * plan.dt
    part = _result(plan, rec, n_rec, info)
    if status == _codegen.GUARD:
        leaf = sched.leaves[which]
        msg = leaf.block.guard_messages.get(int(code), f"guard code {code}")
        return SimulationError(
            f"{_describe(leaf)} stopped the run at t = {t:.6g} s (step {k}): {msg}", t=t, block=leaf.name, result=part
        )
    bad = _first_nonfinite(sched, sig, xc, xd, ub)
    return SimulationError(
        f"{bad[2]} at t = {t:.6g} s (step {k}); the run diverged", t=t, block=bad[0], port=bad[1], result=part
    )


def _prepare(diagram) -> tuple[Schedule, _codegen.Source, str]:
    sched = diagram if isinstance(diagram, Schedule) else Schedule.build(diagram)
    bad = python_only_blocks(sched)
    if bad:
        kinds = sorted({sched.leaf(n).block.kind for n in bad})
        raise NotCompilableError(
            f"block(s) {', '.join(map(repr, bad))} ({', '.join(kinds)}) are Python-only (python_only = True) "
            "and cannot be compiled; use engine='interpreted'",
            bad,
        )
    src = _codegen.generate(sched)
    return sched, src, structure_key(src)


def compile(diagram: Diagram | Block | Schedule) -> CompiledDiagram:  # noqa: A001 - the issue's name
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
    >>> cd = compile(d)
    >>> cd.simulate(0.1, 1e-3, params={"g.k": 3.0})["g.y"].shape
    (101,)
    """
    sched, src, key = _prepare(diagram)
    mod = _load(src, key)
    return CompiledDiagram(sched, src, key, mod).ensure_compiled()


def status(diagram: Diagram | Block | Schedule) -> str:
    """How ready a compiled loop is: ``"hot"`` (in this process), ``"warm"`` (on disk), ``"cold"`` or ``"python"``.

    ``"python"`` means a Python-only block; ``simulate(engine="auto")`` uses
    this to weigh compile time against run time.

    Examples
    --------
    >>> from blocks import Gain
    >>> status(Gain(1.0)) in ("hot", "warm", "cold")
    True
    """
    try:
        _, src, key = _prepare(diagram)
    except NotCompilableError:
        return "python"
    mod = _modules.get(key)
    if mod is not None and mod.step.signatures:
        return "hot"
    return "warm" if _module_path(key).exists() else "cold"
