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
import contextlib
import dis
import enum
import errno
import functools
import hashlib
import inspect
import io
import linecache
import marshal
import os
import pickle
import stat
import sys
import types
import uuid
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba.core.caching import CompileResultCacheImpl, FunctionCache, IndexDataCacheFile, _CacheLocator

from blocks import Block
from blocks.base import no_update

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
    "PythonLeaves",
    "UntrustedCacheError",
    "cache_dir",
    "cache_problems",
    "cache_read_only",
    "compile_diagram",
    "python_only_blocks",
    "source_text",
    "status",
    "step_signature",
]

CACHE_ENV = "LEVITAS_CACHE_DIR"
#: Set to 1 on a cluster's workers: load from the cache, never write to it (docs/compiler.md, "A read-only cache")
READONLY_ENV = "LEVITAS_CACHE_READONLY"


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


def cache_read_only() -> bool:
    """Whether ``$LEVITAS_CACHE_READONLY`` asks to load from the cache and never write to it.

    ``1`` (or ``true``, ``yes``): read-only; ``0`` (``false``, ``no``) or unset: not.

    Examples
    --------
    >>> import os
    >>> saved = os.environ.get(READONLY_ENV)
    >>> os.environ[READONLY_ENV] = "1"
    >>> cache_read_only()
    True
    >>> os.environ[READONLY_ENV] = "0"
    >>> cache_read_only()
    False
    >>> _ = os.environ.pop(READONLY_ENV) if saved is None else os.environ.update({READONLY_ENV: saved})
    """
    value = os.environ.get(READONLY_ENV, "").strip().lower()
    if value in ("", "0", "false", "no"):
        return False
    if value in ("1", "true", "yes"):
        return True
    raise ValueError(f"${READONLY_ENV}={os.environ[READONLY_ENV]!r}: use 1 (load, never write the cache) or 0")


class UntrustedCacheError(Exception):
    """The compiled-loop cache folder, or an entry of it, may be written by someone other than this user.

    numba's index and object files are pickles, so whoever can write them runs
    code as this user at the next load (docs/compiler.md, "The trust model").

    Attributes
    ----------
    folder : pathlib.Path
        The folder refused.
    path : pathlib.Path
        The entry at fault: the folder itself, or a file in it.
    """

    def __init__(self, message: str, folder: Path, path: Path) -> None:
        super().__init__(message)
        self.folder, self.path = folder, path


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


def source_text(code: types.CodeType) -> str:
    """A function's source block, as ``inspect.getsource`` gives it, without its scan of ``sys.modules``.

    ``inspect.getsource`` first maps every loaded module to its file (a
    ``realpath`` each, 0.2 s of a warm start); the block is read here from
    ``linecache``, checked against the file as ``inspect`` does. Raises
    ``OSError`` when there is no source (``inspect``'s fallback decides).

    Examples
    --------
    >>> source_text(source_text.__code__) == inspect.getsource(source_text)
    True
    """
    linecache.checkcache(code.co_filename)
    lines = linecache.getlines(code.co_filename)
    n = code.co_firstlineno - 1
    if not lines or not 0 <= n < len(lines):
        return inspect.getsource(code)
    return "".join(inspect.getblock(lines[n:]))


@functools.cache
def _code_digest(code: types.CodeType) -> bytes:
    """The source of a function's code, or its marshalled bytecode when it has no source file."""
    try:
        text = source_text(code).encode()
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
#: (fault, cache directory) already warned about: one warning per kind of fault, directory and process
_warned_dirs: set[tuple[str, str]] = set()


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


def _warn_once(fault: str, folder: Path, message: str) -> None:
    """A ``CacheWarning``, once per kind of ``fault``, cache ``folder`` and process."""
    if (fault, str(folder)) not in _warned_dirs:
        _warned_dirs.add((fault, str(folder)))
        _warn_cache(message)


# -- trust: whoever can write the cache runs code as this user ----------------
#
# numba's index and object files are pickles, and its object code runs. So every folder and file
# of the cache is opened first and checked by its descriptor (owned by this user, writable by
# nobody else), then read from that descriptor: a file swapped after the check is not the one read.
_OPEN = os.O_RDONLY | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NONBLOCK", 0)  # a planted FIFO cannot hang
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


def _user_uid() -> int | None:
    """The owner every cache entry must have: this process's effective user (None: no POSIX owners, Windows)."""
    return os.geteuid() if hasattr(os, "geteuid") else None


def _check_private(st: os.stat_result, path: Path, folder: Path) -> None:
    """Raise UntrustedCacheError unless ``path`` (``folder`` or an entry of it; ``st``: its stat) is this user's alone."""
    uid = _user_uid()
    if uid is None:
        return
    if stat.S_ISLNK(st.st_mode):
        why, fix = "is a symbolic link, which the cache never makes", f"remove {path}"
    elif st.st_uid != uid:
        why, fix = f"is owned by uid {st.st_uid}, not by this user (uid {uid})", f"chown -R {uid} {folder}"
    elif st.st_mode & 0o022:
        who = " and ".join(w for w, bit in (("group", 0o020), ("others", 0o002)) if st.st_mode & bit)
        why, fix = f"is writable by {who} (mode {stat.S_IMODE(st.st_mode):03o})", f"chmod -R go-w {folder}"
    elif not (stat.S_ISDIR(st.st_mode) or stat.S_ISREG(st.st_mode)):
        why, fix = "is neither a file nor a folder", f"remove {path}"
    else:
        return
    entry = "" if path == folder else f": its entry {path.name}"
    raise UntrustedCacheError(
        f"the compiled-loop cache folder {folder}{entry} {why}; whoever can write there runs code as this user "
        f"when a loop is loaded, so it is not used. Fix: {fix}, or set ${CACHE_ENV} to a folder of your own",
        folder,
        path,
    )


@contextlib.contextmanager
def _private_folder(folder: Path):
    """A descriptor of ``folder``, checked to be this user's alone; its entries are opened relative to it."""
    fd = os.open(folder, _OPEN | getattr(os, "O_DIRECTORY", 0))
    try:
        _check_private(os.fstat(fd), folder, folder)
        yield fd
    finally:
        os.close(fd)


def _read_private(folder: Path, name: str) -> bytes | None:
    """The bytes of entry ``name`` of ``folder``, read from the descriptor that was checked; None if either is absent."""
    if _user_uid() is None:  # nothing to check
        try:
            return (folder / name).read_bytes()
        except FileNotFoundError:
            return None
    try:
        with _private_folder(folder) as dfd:
            try:
                fd = os.open(name, _OPEN | _NOFOLLOW, dir_fd=dfd)
            except OSError as err:
                if err.errno == errno.ELOOP:  # a symbolic link: refused by name
                    _check_private(os.stat(name, dir_fd=dfd, follow_symlinks=False), folder / name, folder)
                raise
            with open(fd, "rb") as fh:
                _check_private(os.fstat(fd), folder / name, folder)
                return fh.read()
    except FileNotFoundError:
        return None


def _make_private(folder: Path) -> None:
    """Create ``folder`` unless it exists (with any missing parents), readable and writable by this user alone (0700)."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.mkdir(folder, 0o700)
    except FileExistsError:
        return
    os.chmod(folder, 0o700)  # whatever the umask


def _private_tmp(path: Path) -> tuple[Path, io.BufferedWriter]:
    """A new file beside ``path``, readable and writable by this user alone (0600), open for writing."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | getattr(os, "O_CLOEXEC", 0), 0o600)
    return tmp, open(fd, "wb")


def cache_problems(folder: Path | str | None = None) -> list[str]:
    """Why cache ``folder`` (``cache_dir()`` if None) may not be trusted: one message per entry at fault, [] if none.

    Checks the folder and every entry under it, and numba's folder of it under
    ``$NUMBA_CACHE_DIR`` if set, without following symbolic links.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     cache_problems(d)
    []
    """
    top = cache_dir() if folder is None else Path(folder).expanduser()
    numba_folder = _numba_folder(top / "levitas_.py")
    roots = [top] if numba_folder.is_relative_to(top) else [top, numba_folder]
    found = []
    for root in roots:
        try:
            _check_private(os.stat(root), root, root)
        except UntrustedCacheError as err:
            found.append(str(err))
        except FileNotFoundError:
            continue
        for where, dirs, files in os.walk(root):
            for name in dirs + files:
                path = Path(where) / name
                try:
                    st = os.lstat(path)
                    _check_private(st, path, path if stat.S_ISDIR(st.st_mode) else Path(where))  # as loads word it
                except UntrustedCacheError as err:
                    found.append(str(err))
                except FileNotFoundError:  # gone meanwhile: a writer's temporary file
                    pass
    return found


# -- numba's cache of a generated step, told where it is -----------------------
def _numba_folder(path: Path) -> Path:
    """Where numba keeps the index and object files of module ``path``: ``$NUMBA_CACHE_DIR/...``, or beside it."""
    from numba.core import config

    if config.CACHE_DIR:
        return Path(config.CACHE_DIR) / _CacheLocator.get_suitable_cache_subpath(str(path))
    return path.parent / "__pycache__"


class _StepLocator(_CacheLocator):
    """Where numba's cache of a generated step lives and what its index is stamped with: told, not searched.

    numba's own locators look for a writable folder (writing a probe file even to read) and read
    the module's file again for the stamp; this one knows the folder and the text that was checked.
    """

    def __init__(self, py_func, path: Path, text: str) -> None:
        self._py_file, self._lineno = str(path), py_func.__code__.co_firstlineno
        self.home, self.folder = path.parent, _numba_folder(path)
        self._stamp = hashlib.sha256(text.encode()).digest()  # numba's own stamp: the hash of the module's bytes

    def ensure_cache_path(self) -> None:
        _make_private(self.folder)

    def get_cache_path(self) -> str:
        return str(self.folder)

    def get_source_stamp(self) -> bytes:
        return self._stamp

    def get_disambiguator(self) -> str:
        return str(self._lineno)


class _StepImpl(CompileResultCacheImpl):
    """numba's (de)serialization of a compiled step, with the locator given rather than picked from a list."""

    def __init__(self, py_func, locator: _StepLocator) -> None:
        self._lineno, self._locator = py_func.__code__.co_firstlineno, locator
        name = f"{Path(locator._py_file).stem}.{py_func.__qualname__}"  # numba's: module, then qualified name
        self._filename_base = self.get_filename_base(name, getattr(sys, "abiflags", ""))


class _StepFiles(IndexDataCacheFile):
    """numba's index and object files, read from checked descriptors (``_read_private``), written private (0600)."""

    def __init__(self, locator: _StepLocator, filename_base: str) -> None:
        super().__init__(locator.get_cache_path(), filename_base, locator.get_source_stamp())
        self.folder = locator.folder

    def _load_index(self) -> dict:
        raw = _read_private(self.folder, self._index_name)
        if raw is None:
            return {}
        stream = io.BytesIO(raw)
        if pickle.load(stream) != self._version:  # another numba's: the rest may not unpickle
            return {}
        stamp, overloads = pickle.loads(stream.read())
        return overloads if stamp == self._source_stamp else {}

    def _load_data(self, name: str):
        raw = _read_private(self.folder, name)
        if raw is None:  # numba's load: an entry removed while the index still names it
            raise FileNotFoundError(errno.ENOENT, "no such cache entry", str(self.folder / name))
        return pickle.loads(raw)

    @contextlib.contextmanager
    def _open_for_write(self, filepath: str):
        tmp, fh = _private_tmp(Path(filepath))
        try:
            with fh:
                yield fh
            os.replace(tmp, filepath)
        finally:
            tmp.unlink(missing_ok=True)


class _StepCache(FunctionCache):
    """numba's disk cache of a generated step (``Dispatcher.enable_caching``), through the classes above.

    Read-only (``$LEVITAS_CACHE_READONLY``), it loads and never writes: a step it holds no code
    of is compiled in memory, with one warning.
    """

    def __init__(self, py_func, path: Path, text: str, read_only: bool) -> None:
        locator = _StepLocator(py_func, path, text)
        self._name, self._py_func, self.read_only, self.home = repr(py_func), py_func, read_only, locator.home
        self._impl = _StepImpl(py_func, locator)
        self._cache_path = locator.get_cache_path()
        self._cache_file = _StepFiles(locator, self._impl.filename_base)
        self.enable()

    def save_overload(self, sig, data) -> None:
        if self.read_only:
            _warn_once(
                "read-only",
                self.home,
                f"the read-only compiled-loop cache {self.home} (${READONLY_ENV}=1) holds no compiled code of this "
                "loop for this machine; compiled it in memory, not written there (fill the cache with "
                "`python -m systems.cache warm` on a machine of this kind)",
            )
            return
        try:
            super().save_overload(sig, data)
        except OSError as err:  # the loop is compiled and runs; the next process compiles it again
            _warn_once("unwritable", self.home, f"the compiled loop could not be written to {self._cache_path} ({err})")

    def flush(self) -> None:
        if not self.read_only:
            super().flush()


def _write_once(path: Path, text: str) -> None:
    """Write ``path`` unless it already holds ``text``; never rewrite a good one (another process may read it).

    The folder and the file are checked (``_read_private``) before the file is
    read. A file holding anything else (truncated, or garbage) is discarded,
    with a warning, and rewritten; a new file is this user's alone (0600).
    """
    data = text.encode()
    old = _read_private(path.parent, path.name)
    if old == data:
        return
    if old is not None:
        _warn_cache(f"compiled-loop cache entry {path} could not be read (not the generated module); rebuilt")
    tmp, fh = _private_tmp(path)
    try:
        with fh:
            fh.write(data)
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
    """The generated module, its step cached in ``cache_dir()``; None if the folder is unusable, or read-only without it.

    What runs is the generated text, which the file was checked to hold, never the file; numba's
    files are read from checked descriptors (``_StepCache``). Raises ``UntrustedCacheError`` if the
    folder or one of its entries may be written by someone else.
    """
    folder, path, read_only = cache_dir(), _module_path(key), cache_read_only()
    try:
        if not read_only:
            _make_private(folder)
            _write_once(path, src.text)
        elif _read_private(folder, path.name) != src.text.encode():
            _warn_once(
                "read-only",
                folder,
                f"the read-only compiled-loop cache {folder} (${READONLY_ENV}=1) holds no entry for this loop; "
                "compiling it in memory (fill the cache with `python -m systems.cache warm`)",
            )
            return None
        mod = _exec_module(f"levitas_gen_{key[:32]}", codegen.uncached(src.text), str(path))
        mod.step._cache = _StepCache(mod.step.py_func, path, src.text, read_only)
    except OSError as err:
        _warn_once(
            "unusable",
            folder,
            f"the compiled-loop cache directory {folder} (${CACHE_ENV}) cannot be used ({err}); compiling in "
            f"memory, without a disk cache: set {CACHE_ENV} to a writable directory",
        )
        return None
    return mod


def _module_in_memory(src: codegen.Source, key: str) -> types.ModuleType:
    return _exec_module(f"levitas_mem_{key[:32]}", codegen.uncached(src.text), f"<levitas step loop {key[:12]}>")


_UNTRUSTED = ("raise", "memory")


def _check_untrusted(untrusted: str) -> None:
    if untrusted not in _UNTRUSTED:
        raise ValueError(f"untrusted={untrusted!r}: use 'raise' (refuse the cache) or 'memory' (compile in memory)")


def _warn_untrusted(err: UntrustedCacheError) -> None:
    _warn_once("untrusted", err.folder, f"{err}; compiling in memory")


def _load(
    src: codegen.Source, key: str, graphs: Sequence[dict], sched: Schedule, untrusted: str = "raise"
) -> types.ModuleType:
    mod = _modules.get(key)
    if mod is not None:
        return mod
    try:
        mod = _module_on_disk(src, key)
    except UntrustedCacheError as err:
        if untrusted != "memory":
            raise
        _warn_untrusted(err)
        mod = None
    mod = mod or _module_in_memory(src, key)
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
    except UntrustedCacheError:  # not to be read at all, let alone discarded
        raise
    except Exception as err:  # truncated, garbage: pickle raises anything
        return files._index_path, err
    for name in index.values():
        try:
            files._load_data(name)
        except UntrustedCacheError:
            raise
        except Exception as err:
            return files._data_path(name), err
    try:
        cache.load_overload(step_signature(), disp.targetctx)
    except UntrustedCacheError:
        raise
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
    arrays = BaseTuple.from_types((v, v, v, v, v, v, v, m, v, m, v, v), codegen.RunArrays)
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
            pyout=np.zeros(self.src.python_width),
            pyflag=np.zeros(2 * len(self.src.python)),
        )
        return data, arrays

    def ensure_compiled(self, untrusted: str = "raise") -> CompiledDiagram:
        """Compile (or load from the disk cache) the step loop now rather than at the first run.

        A cache entry numba cannot read (a corrupt index or object file) is
        discarded, with a ``CacheWarning`` naming it, and the loop rebuilt. An
        entry others may write raises ``UntrustedCacheError``, or with
        ``untrusted="memory"`` is left unread, with one warning, and the loop
        compiled in memory.
        """
        _check_untrusted(untrusted)
        if self.step.signatures:
            return self
        try:
            self._compile_from_cache()
        except UntrustedCacheError as err:
            if untrusted != "memory":
                raise
            _warn_untrusted(err)
            self._compile_in_memory()
        return self

    def _compile_from_cache(self) -> None:
        try:
            self.step.compile(step_signature())
            return
        except UntrustedCacheError:
            raise
        except Exception as exc:  # a TypingError, LoweringError, ... from some kernel; or an unreadable cache
            bad = _unreadable_cache(self.step)
            if bad is None:
                raise _kernel_error(self.module, self.src, self.sched, exc) from exc
        path, err = bad
        why = f"compiled-loop cache entry {path} could not be read ({type(err).__name__}: {err})"
        cannot = f"the cache is read-only, ${READONLY_ENV}=1" if cache_read_only() else None
        if cannot is None:
            try:
                os.remove(path)
            except OSError as refused:
                cannot = refused
        if cannot is not None:  # cannot discard it: compile this loop in memory instead
            _warn_cache(f"{why}, nor removed ({cannot}); compiling this loop in memory")
            self._compile_in_memory()
            return
        _warn_cache(f"{why}; rebuilt")
        self._compile()

    def _compile_in_memory(self) -> None:
        self.module = _module_in_memory(self.src, self.key)
        _bind_kernels(self.module, self.src, self.graphs, self.sched)
        _modules[self.key] = self.module
        self._compile()

    def _compile(self) -> None:
        try:
            self.step.compile(step_signature())
        except Exception as exc:
            raise _kernel_error(self.module, self.src, self.sched, exc) from exc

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
        return drive(plan, data.P, n_steps, self.stepper(plan, data, arrays), arrays, arrays.rec, "compiled", progress)

    def stepper(self, plan: Plan, data: codegen.RunData, arrays: codegen.RunArrays):
        """``steps(k0, k1, n_rec)`` of ``runtime.drive`` over the step loop, the Python-only leaves run between its segments.

        Call it once the arrays hold the run's start (``pyout`` then takes the
        held outputs from ``sig``).
        """
        # the compiled function of the one signature, called without the dispatcher's type
        # resolution of the two tuples (0.6 against 3-11 us a call: a Python-only block costs two a hit)
        step, key = self.step.overloads[self.step.signatures[0]].entry_point, self.key

        def compiled(k0: int, k1: int, n_rec: int) -> tuple:
            out = step(k0, k1, n_rec, data, arrays)
            if out[0] == codegen.SHAPE:  # step_arguments sizes them from the same schedule
                raise RuntimeError(f"compiled step loop {key[:12]}: an array of the wrong size")
            return out

        if not self.src.python:
            return compiled
        return PythonLeaves(self.sched, self.src, plan, data, arrays, compiled).steps

    def advance(self, plan: Plan, P: np.ndarray, state: EngineState, n: int) -> EngineState:
        """The engine state ``n`` steps after ``state`` (``interpreted.advance``, compiled: the same bits)."""
        self.ensure_compiled()
        rec = np.zeros((n // plan.record_every + 2, plan.record_index.size))
        data, arrays = self.step_arguments(plan, P, state.k + n + 1, rec)
        arrays.xc[:], arrays.xd[:], arrays.sig[:], arrays.xn[:] = state.xc, state.xd, state.sig, state.xn
        for off, N, past in zip(data.delay_offset, data.delay_steps, state.past):
            ring = arrays.delay_buf[off : off + past.size].reshape(past.shape)
            ring[EngineState.slots(state.k, int(N))] = past
        status, k, _n_rec, leaf, code = self.stepper(plan, data, arrays)(state.k, state.k + n, 0)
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


def _held_discrete(leaf) -> bool:
    """A discrete leaf with held outputs: a Python-only one runs in Python at its sample hits."""
    return leaf.state_kind == "discrete" and leaf.block.hold_output


class PythonLeaf(NamedTuple):
    """One Python-only leaf of a compiled run: its block, period in steps, index ``j`` and its views of the arrays."""

    block: Block
    period: int
    j: int
    x: np.ndarray
    u: np.ndarray
    p: np.ndarray
    y: np.ndarray  #: its slice of ``pyout``
    u0: np.ndarray  #: its inputs at the start of the step (``ub0``)
    xn: np.ndarray


class PythonLeaves:
    """The Python-only leaves of a compiled run: their kernels, called at their sample hits between segments.

    The step loop returns ``codegen.PYHIT`` at stage 0 of a leaf's hit, its
    inputs gathered: the leaf's output kernel writes into ``pyout`` at the
    stage time, from the arrays as the interpreted engine has them there,
    and the step runs again from the start of that step (the same values; it
    copies ``pyout`` into the signals at the leaf's place). After the step it
    returns ``codegen.PYSTEP``: each leaf that had a hit updates from
    ``x[k]`` and ``u(t_k)`` (``ub0``), its state takes ``x[k+1]``, and its
    guard, a function of its state, is evaluated for the steps up to its
    next hit. So the run's arithmetic and its order are the interpreted
    engine's, and each hit costs two returns to Python.
    """

    def __init__(self, sched: Schedule, src: codegen.Source, plan: Plan, data, arrays, compiled) -> None:
        self.compiled, self.dt, self.c0, self.flag = compiled, plan.dt, float(plan.method.c[0]), arrays.pyflag
        index = {leaf.name: i for i, leaf in enumerate(sched.leaves)}
        self.leaves: list[PythonLeaf] = []
        self.by_index: dict[int, PythonLeaf] = {}  # the leaf's index in the schedule, as PYHIT names it
        for j, (name, (lo, hi)) in enumerate(zip(src.python, src.python_out)):
            leaf = sched.leaf(name)
            arrays.pyout[lo:hi] = arrays.sig[leaf.y]  # the held outputs so far
            x, u = arrays.xd[leaf.x], arrays.ub[leaf.u]
            one = PythonLeaf(leaf.block, plan.period_steps[name], j, x, u, data.P[leaf.p], arrays.pyout[lo:hi],
                             arrays.ub0[leaf.u], arrays.xn[leaf.x])  # fmt: skip
            self.leaves.append(one)
            self.by_index[index[name]] = one
        self.guards_set = False

    def _guards(self, t: float) -> None:
        for one in self.leaves:
            if one.block.guard is not None:
                self.flag[2 * one.j + 1] = one.block.guard(t, one.x, one.u, one.p)

    def steps(self, k0: int, k1: int, n_rec: int) -> tuple:
        """Steps ``k0 .. k1 - 1``, as ``runtime.drive`` runs them: the status of the first stop, or ``OK``.

        numpy's warnings are off while the Python kernels run, as in the interpreted engine: a
        non-finite value is the run's error (``runtime.drive``), not a warning.
        """
        with np.errstate(all="ignore"):
            return self._steps(k0, k1, n_rec)

    def _steps(self, k0: int, k1: int, n_rec: int) -> tuple:
        if not self.guards_set:
            self._guards(k0 * self.dt)
            self.guards_set = True
        k, dt, flag = k0, self.dt, self.flag
        while True:
            out = self.compiled(k, k1, n_rec)
            status, k, n_rec = out[0], out[1], out[2]
            if status == codegen.PYHIT:
                one = self.by_index[out[3]]
                one.block.output(k * dt + self.c0 * dt, one.x, one.u, one.p, one.y)
                flag[2 * one.j] = 1.0
            elif status == codegen.PYSTEP:
                kh = k - 1
                for one in self.leaves:
                    if kh % one.period == 0:
                        flag[2 * one.j] = 0.0
                        if one.block.update is not no_update:  # as codegen: no u(t_k) is kept for it
                            one.block.update(kh * dt, one.x, one.u0, one.p, one.xn)
                            one.x[:] = one.xn
                        if one.block.guard is not None:
                            flag[2 * one.j + 1] = one.block.guard(k * dt, one.x, one.u, one.p)
                if k >= k1:
                    return OK, k1, n_rec, -1, 0.0
            else:
                return out


def _prepare(diagram) -> tuple[Schedule, codegen.Source, str, list[dict]]:
    """The schedule, the generated module, its cache key and the kernels' call graphs (``_graph``)."""
    sched = diagram if isinstance(diagram, Schedule) else Schedule.build(diagram)
    bad = [n for n in python_only_blocks(sched) if not _held_discrete(sched.leaf(n))]
    if bad:
        kinds = sorted({sched.leaf(n).block.kind for n in bad})
        raise NotCompilableError(
            f"block(s) {', '.join(map(repr, bad))} ({', '.join(kinds)}) are Python-only (python_only = True) "
            "and not discrete with held outputs, so the compiled loop cannot run them between its sample hits; "
            "use engine='interpreted'",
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


def compile_diagram(diagram: Diagram | Block | Schedule, *, untrusted: str = "raise") -> CompiledDiagram:
    """Compile ``diagram`` into one numba step loop, or fetch it from the caches.

    The generated module is keyed by the diagram's structure and its kernels'
    source: an in-process table avoids any work for a structure seen before,
    and numba's disk cache makes a new process start warm.

    Parameters
    ----------
    diagram : Diagram, Block or Schedule
    untrusted : {"raise", "memory"}
        What to do when the cache folder, or an entry of it, may be written by
        someone else (docs/compiler.md, "The trust model"): raise
        ``UntrustedCacheError``, or leave it unread and compile in memory, with
        one ``CacheWarning`` per folder and process.

    Raises
    ------
    NotCompilableError
        A Python-only block, or a kernel numba rejects; the error names the blocks.
    UntrustedCacheError
        The cache may be written by others (``untrusted="raise"``); the error names the folder and the fix.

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
    _check_untrusted(untrusted)
    sched, src, key, graphs = _prepare(diagram)
    mod = _load(src, key, graphs, sched, untrusted)
    return CompiledDiagram(sched, src, key, mod, graphs).ensure_compiled(untrusted)


def status(diagram: Diagram | Block | Schedule) -> str:
    """How ready a compiled loop is: ``"hot"`` (in this process), ``"warm"`` (on disk), ``"cold"`` or ``"python"``.

    ``"python"`` means a block that cannot be compiled (Python-only, or a kernel
    reading a global the cache cannot fingerprint); ``simulate(engine="auto")``
    uses this to weigh compile time against run time. A cache folder that
    cannot be read, or that others may write, makes a loop ``"cold"``.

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
    path = _module_path(key)
    try:
        with _private_folder(path.parent):
            return "warm" if path.exists() else "cold"
    except (OSError, UntrustedCacheError):  # an unreadable or untrusted cache: the loop would be compiled in memory
        return "cold"
