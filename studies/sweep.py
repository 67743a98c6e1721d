"""Sweeps: a study's cases mapped over an executor, each finished case kept in runs/ the moment it lands.

A study builds its cases before anything runs, as plain data. A :class:`Case` is the key naming its
finished run in runs/ (:func:`studies.common.run_key`), a module-level function and the plain keyword
arguments it is called with. A diagram travels as a :class:`Builder` (a module-level function and its
keyword arguments), never as the diagram: a diagram holds kernels and checks that pickle cannot send
by name, and built on the worker it compiles once there (``systems.compiler`` keeps the compiled loop
of each diagram shape in the process), so every later case of that shape reuses it.

:func:`run_cases` maps the cases over a :class:`Runner`, one ``concurrent.futures`` code path for

* this process (``jobs`` 0 or 1), one case at a time, for debugging;
* local processes (``jobs`` N; by default one per core), started with "spawn", so that numba and
  threads are safe (no fork of a process that holds them);
* a dask.distributed cluster (``dask`` a scheduler's address, or ``"local"`` for a ``LocalCluster``
  of single-threaded worker processes, one per core or ``jobs``), through ``Client.get_executor()``.

Cases go in chunks (a few per worker, so that the per-task overhead stays small), and this process
(the client) writes each finished case as its chunk returns (:func:`studies.common.store_run`:
atomic, a unique temporary name per writer). Hence:

* a rerun computes only the missing cases, ``fresh`` recomputes every one; a killed worker or an
  interrupted client loses no finished case (the chunks of a dead local worker are submitted again);
  a damaged file is recomputed with a warning that names it;
* two runs of one study into one folder compute no case twice: a case is claimed before it is
  submitted (``<digest>.claim``, created atomically), the other run waits for its file; the claim of
  a process that died is taken over (from another host: a claim not refreshed for
  :data:`CLAIM_TIMEOUT` seconds);
* the numbers do not depend on the executor, the number of workers or the chunking: a case is
  computed from its own arguments (its seeds among them) and nothing else.

Examples
--------
>>> import tempfile
>>> cases = [Case({"x": x}, demo_square, {"x": x}) for x in (1.0, 2.0, 2.0)]
>>> with tempfile.TemporaryDirectory() as out, Runner(jobs=0) as runner:
...     got = run_cases(cases, out, runner, progress=False)
>>> [float(d["y"]) for d in got]
[1.0, 4.0, 4.0]
"""

from __future__ import annotations

import contextlib
import importlib
import json
import math
import multiprocessing
import os
import secrets
import socket
import sys
import threading
import time
import traceback
import warnings
from collections import deque
from collections.abc import Callable, Sequence
from concurrent import futures
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .common import load_run, pack_run, run_key, store_run, unpack_run

#: Seconds after which a claim from another host, not refreshed by its owner, is taken over.
CLAIM_TIMEOUT = 600.0
#: Seconds between two refreshes of this process's claims (well under :data:`CLAIM_TIMEOUT`).
HEARTBEAT = 60.0
#: Seconds between two looks at the cases another run has claimed.
POLL = 0.25
#: Chunks per worker a sweep aims at (load balance), and the most cases in one chunk.
CHUNKS_PER_WORKER, MAX_CHUNK = 8, 32
#: How often the chunks of a local worker that died are submitted again.
RETRIES = 2


class SweepError(RuntimeError):
    """A case of a sweep failed; the message names it and carries the worker's traceback."""


# -- what travels to a worker ------------------------------------------------------------------------
def resolve(target: str) -> Any:
    """The object ``"module:qualified.name"`` names (imported here).

    Examples
    --------
    >>> resolve("studies.common:run_key").__name__
    'run_key'
    """
    module, _, qual = target.partition(":")
    if not module or not qual:
        raise ValueError(f"a builder or compute target is 'module:function', got {target!r}")
    obj = importlib.import_module(module)
    for part in qual.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise AttributeError(f"target {target!r}: {module} has no {qual!r}") from None
    return obj


def reference(fn: Callable, what: str = "function") -> str:
    """``"module:qualname"`` of the module-level function ``fn``: how it travels to a worker, by name.

    Raises
    ------
    TypeError
        ``fn`` is a lambda, a closure, a local function or one of a script (``__main__``): a worker
        cannot import it. The message names ``what``.

    Examples
    --------
    >>> reference(run_key)
    'studies.common:run_key'
    >>> reference(lambda: 0, "Case 'demo': compute")
    Traceback (most recent call last):
    ...
    TypeError: Case 'demo': compute <lambda> is a lambda or a local function: a worker cannot import it by name; define it at module level (a builder: a module-level function and its keyword arguments)
    """
    module, qual = getattr(fn, "__module__", None), getattr(fn, "__qualname__", None)
    if not (callable(fn) and isinstance(module, str) and isinstance(qual, str)):
        raise TypeError(f"{what} must be a module-level function, got {fn!r}")
    if "<" in qual:
        raise TypeError(
            f"{what} {qual} is a lambda or a local function: a worker cannot import it by name; define it at "
            "module level (a builder: a module-level function and its keyword arguments)"
        )
    if module in ("__main__", "__mp_main__"):
        raise TypeError(f"{what} {qual} is defined in a script (__main__): move it to a module the workers import")
    try:
        found = resolve(f"{module}:{qual}")
    except (ImportError, AttributeError):
        found = None
    if found is not fn:
        raise TypeError(f"{what} {module}.{qual} is not reachable by that name: define it at module level")
    return f"{module}:{qual}"


def check_plain(value: Any, what: str) -> None:
    """Raise ``TypeError`` naming ``what`` unless ``value`` is plain data that any worker rebuilds the same:
    None, numbers, strings, numpy arrays, lists, tuples and dicts (string keys) of them, and builders."""
    if value is None or isinstance(value, (bool, int, float, complex, str, np.generic, Builder)):
        return
    if isinstance(value, np.ndarray) and value.dtype.kind in "biufcU":
        return
    if isinstance(value, (list, tuple)):
        for j, v in enumerate(value):
            check_plain(v, f"{what}[{j}]")
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{what}: key {k!r} is not a string")
            check_plain(v, f"{what}[{k!r}]")
        return
    raise TypeError(
        f"{what} is a {type(value).__name__}, not plain data (numbers, strings, arrays, lists, dicts): pass what "
        "builds it, and build it in the builder, where the case runs"
    )


@dataclass(frozen=True)
class Builder:
    """What builds a diagram where it runs: the module-level function ``target`` (``"module:function"``)
    called with ``kwargs`` (plain data: numbers, strings, lists, dicts).

    Examples
    --------
    >>> from systems.maglev.loops import paper_loop
    >>> b = Builder.of(paper_loop, mode="state-feedback", noise=0.003, seed=1)
    >>> b.target
    'systems.maglev.loops:paper_loop'
    >>> type(b()).__name__
    'ClosedLoop'
    """

    target: str
    kwargs: dict = field(default_factory=dict)

    @classmethod
    def of(cls, fn: Callable, /, **kwargs) -> Builder:
        """The builder calling ``fn(**kwargs)``; ``fn`` must be a module-level function (:func:`reference`)."""
        return cls(reference(fn, "Builder: the builder"), kwargs)

    def __post_init__(self) -> None:
        check_plain(self.kwargs, f"Builder {self.target}: kwargs")

    def __call__(self) -> Any:
        return resolve(self.target)(**self.kwargs)


@dataclass(frozen=True)
class Case:
    """One finished run a study needs.

    ``key`` names it in runs/ (:func:`studies.common.run_key`, which adds the library's sources and
    the packages' versions); ``compute(**args)``, a module-level function, computes it and returns a
    dict of arrays; ``label`` names it in messages. Cases with equal keys are computed once. Cases of
    one ``group`` that follow each other go to a worker in one chunk: they share work there (one loop
    run for several estimators, kept by the compute between calls).
    """

    key: dict
    compute: Callable
    args: dict = field(default_factory=dict)
    label: str = ""
    group: str | None = None

    def __post_init__(self) -> None:
        who = f"Case {self.label or self.key}"
        reference(self.compute, f"{who}: compute")
        check_plain(self.args, f"{who}: args")


def demo_square(x: float) -> dict:
    """A case's computation in the module's example: ``{"y": x * x}``."""
    return {"y": np.array(x * x)}


def run_chunk(chunk: Sequence[tuple[Callable, dict]]) -> list[tuple]:
    """What a worker runs: each ``compute(**args)`` of ``chunk``, as ``("ok", the arrays packed as a run file)``
    (:func:`studies.common.pack_run`: the worker compresses, the client writes) or ``("error", message,
    traceback)``; one failing case does not stop the others."""
    out = []
    for compute, args in chunk:
        try:
            out.append(("ok", pack_run(compute(**args))))
        except Exception as err:  # noqa: BLE001 - sent back to the client, which names the case
            out.append(("error", f"{type(err).__name__}: {err}", traceback.format_exc()))
    return out


# -- where the cases run ----------------------------------------------------------------------------
def cpu_count() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class InlineExecutor(futures.Executor):
    """Runs each task when it is submitted, in this process: the same code path as the pools."""

    def submit(self, fn, /, *args, **kwargs) -> futures.Future:
        future: futures.Future = futures.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as err:  # noqa: BLE001 - the future carries it, as a pool's would
            future.set_exception(err)
        return future


def _exit_with_parent(parent: int) -> None:
    """A local worker ends when the process that started it is gone (even killed): no orphan workers."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


class Runner:
    """Where the cases run: this process, local processes or a dask cluster; started on first use.

    Parameters
    ----------
    jobs : int, optional
        0 or 1: this process; N: N local processes (the default: one per core); with
        ``dask="local"``, the number of workers of the ``LocalCluster``.
    dask : str, optional
        A dask scheduler's address (``tcp://host:8786``), or ``"local"``.
    """

    def __init__(self, jobs: int | None = None, dask: str | None = None) -> None:
        if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 0):
            raise ValueError(f"--jobs must be a whole number >= 0 (0 or 1: in this process), got {jobs!r}")
        if dask is not None and (not isinstance(dask, str) or not dask):
            raise ValueError(f"--dask must be a scheduler address (tcp://host:8786) or 'local', got {dask!r}")
        if dask not in (None, "local") and jobs is not None:
            raise ValueError("--jobs sets the workers of --dask local; a cluster at an address has its own workers")
        self.dask = dask
        self.jobs = cpu_count() if jobs is None else jobs
        self._executor: futures.Executor | None = None
        self._client = self._cluster = None
        self._workers, self._counted = 1, -math.inf

    @property
    def kind(self) -> str:
        """``"in-process"``, ``"processes"`` or ``"dask"``."""
        return "dask" if self.dask else ("processes" if self.jobs > 1 else "in-process")

    @property
    def workers(self) -> int:
        """How many cases run at once: the jobs, or a dask cluster's threads now (a cluster may grow)."""
        self.executor()
        if self._client is not None and time.monotonic() - self._counted > 2.0:
            self._counted = time.monotonic()
            self._workers = max(1, sum(self._client.nthreads().values()))
        return self._workers

    def executor(self) -> futures.Executor:
        """The executor, started now if not yet."""
        if self._executor is None:
            if self.kind == "dask":
                self._start_dask()
            elif self.kind == "processes":
                ctx = multiprocessing.get_context("spawn")
                self._executor = futures.ProcessPoolExecutor(
                    self.jobs, mp_context=ctx, initializer=_exit_with_parent, initargs=(os.getpid(),)
                )
                self._workers = self.jobs
            else:
                self._executor = InlineExecutor()
        return self._executor

    def _start_dask(self) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ImportError("--dask needs dask.distributed: pip install 'levitas[distributed]'") from None
        if self.dask == "local":
            self._cluster = LocalCluster(
                n_workers=self.jobs, threads_per_worker=1, processes=True, dashboard_address=None, death_timeout=60
            )
            self._client = Client(self._cluster)
        else:
            self._client = Client(self.dask)
        self._executor = self._client.get_executor(pure=False)

    def restart(self) -> None:
        """A new pool of local processes, after one of them died."""
        self.stop()
        self.executor()

    def stop(self) -> None:
        """Stop the workers' executor, running tasks and all; the next use starts a new one."""
        ex, self._executor = self._executor, None
        if isinstance(ex, futures.ProcessPoolExecutor):
            ex.shutdown(wait=False, cancel_futures=True)
            stop = getattr(ex, "terminate_workers", None)  # Python >= 3.14
            if stop is not None:
                stop()
            else:
                for proc in list((getattr(ex, "_processes", None) or {}).values()):
                    proc.terminate()
            ex.shutdown(wait=True)
        elif ex is not None:
            ex.shutdown(wait=False)

    def close(self) -> None:
        """Stop the workers (and the local cluster) this runner started."""
        self.stop()
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        where = f"dask {self.dask}" if self.dask else f"{self.jobs} job(s)"
        return f"<Runner {self.kind}: {where}>"


def chunk_size(n: int, workers: int, chunk: int | None = None) -> int:
    """Cases per task: ``chunk`` if given, else about :data:`CHUNKS_PER_WORKER` chunks per worker.

    Examples
    --------
    >>> chunk_size(256, 2), chunk_size(256, 1), chunk_size(10, 4), chunk_size(10, 4, chunk=3)
    (16, 1, 1, 3)
    """
    if chunk is not None:
        if chunk < 1:
            raise ValueError(f"--chunk must be >= 1 case per task, got {chunk}")
        return chunk
    return 1 if workers <= 1 else max(1, min(MAX_CHUNK, math.ceil(n / (CHUNKS_PER_WORKER * workers))))


# -- claims ------------------------------------------------------------------------------------------
def _process_start(pid: int) -> str | None:
    """When process ``pid`` started (Linux), to tell it from a later process given the same pid."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rpartition(")")[2].split()[19]


def _alive(pid: int, start: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        pass
    return start is None or _process_start(pid) in (None, start)


class Claims:
    """The claims of this process in one runs/ folder: ``<digest>.claim`` files, each made atomically."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        pid = os.getpid()
        self.me = {"pid": pid, "host": socket.gethostname(), "start": _process_start(pid)}
        self.me["token"] = secrets.token_hex(8)
        self.held: set[Path] = set()
        self._beat = time.monotonic()

    def take(self, path: Path) -> bool:
        """Claim ``path`` (a run's ``.claim``); take a stale claim over. True when this process holds it."""
        if self._create(path):
            return True
        with self._lock():  # one process at a time decides that a claim is stale and replaces it
            if not self.stale(path):
                return False
            path.unlink(missing_ok=True)
            return self._create(path)

    def _create(self, path: Path) -> bool:
        tmp = path.with_name(f"{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
        tmp.write_text(json.dumps({**self.me, "time": time.time()}))
        try:
            os.link(tmp, path)  # atomic, with its content, and never over another's claim
        except FileExistsError:
            return False
        except OSError:  # a file system without hard links
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                return False
            os.write(fd, tmp.read_bytes())
            os.close(fd)
        finally:
            tmp.unlink(missing_ok=True)
        self.held.add(path)
        return True

    @contextlib.contextmanager
    def _lock(self):
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock; a stale claim is then rarely taken over twice
            yield
            return
        with open(self.folder / ".claims.lock", "a") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def stale(self, path: Path) -> bool:
        """Whether the claim ``path`` is of a process that is gone (or, from another host, not refreshed)."""
        try:
            owner = json.loads(path.read_text())
            age = time.time() - path.stat().st_mtime
        except FileNotFoundError:
            return True
        except (OSError, ValueError):  # unreadable: stale once old
            return time.time() - path.stat().st_mtime > CLAIM_TIMEOUT
        if owner.get("host") != self.me["host"]:
            return age > CLAIM_TIMEOUT
        return owner.get("token") != self.me["token"] and not _alive(int(owner["pid"]), owner.get("start"))

    def release(self, path: Path) -> None:
        """Give up the claim ``path`` if this process still holds it."""
        if path in self.held:
            self.held.discard(path)
            with contextlib.suppress(OSError, ValueError):
                if json.loads(path.read_text()).get("token") == self.me["token"]:
                    path.unlink()

    def release_all(self) -> None:
        for path in list(self.held):
            self.release(path)

    def heartbeat(self) -> None:
        """Refresh this process's claims every :data:`HEARTBEAT` seconds (hosts see them as alive)."""
        if time.monotonic() - self._beat < HEARTBEAT:
            return
        self._beat = time.monotonic()
        for path in self.held:
            with contextlib.suppress(OSError):
                os.utime(path)


# -- the sweep ---------------------------------------------------------------------------------------
def run_cases(
    cases: Sequence[Case],
    folder: str | Path,
    runner: Runner,
    *,
    fresh: bool = False,
    chunk: int | None = None,
    progress: bool = True,
    written: set | None = None,
    name: str = "sweep",
) -> list[dict]:
    """The arrays of each case, in order: read from ``folder`` (a study's runs/) or computed on ``runner``.

    Parameters
    ----------
    cases : sequence of Case
    folder : path
        Where finished cases are kept, one ``<run_key>.npz`` each.
    runner : Runner
    fresh : bool
        Recompute the cases whose file was there before (not those ``written`` in this run).
    chunk : int, optional
        Cases per task (:func:`chunk_size` by default).
    progress : bool
        A tqdm bar over the cases: finished, cached, running, elsewhere (claimed by another run), ETA.
    written : set, optional
        The files written in this run (updated): with ``fresh``, those are not recomputed.
    name : str
        The bar's label.

    Raises
    ------
    SweepError
        A case failed; every case finished before is kept.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sweep = _Sweep(cases, folder, runner, fresh, written if written is not None else set())
    chunk_size(1, 1, chunk)  # checked before anything runs
    sweep.chunk = chunk
    sweep.bar = _bar(len(sweep.paths), len(sweep.paths) - len(sweep.todo), progress, name, runner)
    try:
        sweep.loop()
    finally:
        sweep.close()
    return [sweep.data[p] for p in sweep.order]


def _bar(total: int, cached: int, progress: bool, name: str, runner: Runner):
    from tqdm import tqdm

    bar = tqdm(total=total, initial=cached, desc=f"{name} ({runner.kind})", unit="case", disable=not progress)
    bar.set_postfix(cached=cached, refresh=False)
    return bar


class _Sweep:
    """The state of one :func:`run_cases`: what is finished, claimed, in flight, or waited for."""

    def __init__(self, cases: Sequence[Case], folder: Path, runner: Runner, fresh: bool, written: set) -> None:
        self.runner, self.fresh, self.written = runner, fresh, written
        self.claims = Claims(folder)
        self.order = [folder / f"{run_key(c.key)}.npz" for c in cases]
        self.paths = dict(zip(self.order, cases))  # one case per file
        self.data: dict[Path, dict] = {}
        for path in self.paths:
            if not (fresh and path not in written):
                got = load_run(path)
                if got is not None:
                    self.data[path] = got
        self.todo = deque(p for p in self.paths if p not in self.data)
        self.missing = len(self.todo)
        self.elsewhere: list[Path] = []
        self.inflight: dict[futures.Future, tuple[list[Path], int]] = {}
        self.error: str | None = None
        self.cached, self.computed, self.other = len(self.data), 0, 0

    def loop(self) -> None:
        while self.todo or self.inflight or self.elsewhere:
            if self.error is None:
                self.fill()
            if not self.inflight:
                if self.error is not None:
                    break
                time.sleep(POLL if self.elsewhere else 0.0)
            else:
                done, _ = futures.wait(list(self.inflight), timeout=POLL, return_when=futures.FIRST_COMPLETED)
                for f in done:
                    if f in self.inflight:  # not resubmitted meanwhile (restart_pool)
                        self.collect(f)
            self.look_elsewhere()
            self.claims.heartbeat()
        if self.error is not None:
            raise SweepError(self.error)

    def fill(self) -> None:
        """Claim and submit chunks while workers are free (two chunks per worker in flight; the workers counted
        anew, as a dask cluster may grow)."""
        if not self.todo:
            return
        workers = self.runner.workers
        size = chunk_size(self.missing, workers, self.chunk)
        while self.todo and len(self.inflight) < (1 if self.runner.kind == "in-process" else 2 * workers):
            chunk: list[Path] = []
            while self.todo and (len(chunk) < size or self.same_group(chunk[-1], self.todo[0])):
                path = self.todo.popleft()
                if not self.claims.take(path.with_suffix(".claim")):
                    self.elsewhere.append(path)
                elif self.fresh and path not in self.written:
                    path.unlink(missing_ok=True)  # store_run would keep the old file
                    chunk.append(path)
                elif not self.written_meanwhile(path):
                    chunk.append(path)
            if chunk:
                self.submit(chunk, 0)
            self.show()

    def same_group(self, a: Path, b: Path) -> bool:
        group = self.paths[a].group
        return group is not None and self.paths[b].group == group

    def written_meanwhile(self, path: Path) -> bool:
        """Whether another run wrote ``path`` (and gave up its claim) since this one looked: then read it."""
        got = load_run(path) if path.exists() else None
        if got is None:
            return False
        self.data[path] = got
        self.other += 1
        self.bar.update(1)
        self.claims.release(path.with_suffix(".claim"))
        return True

    def submit(self, chunk: list[Path], attempt: int) -> None:
        work = [(self.paths[p].compute, self.paths[p].args) for p in chunk]
        self.inflight[self.runner.executor().submit(run_chunk, work)] = (chunk, attempt)

    def collect(self, future: futures.Future) -> None:
        """Write the finished cases of a returned chunk; resubmit it if its local worker died."""
        chunk, attempt = self.inflight.pop(future)
        try:
            results = future.result()
        except BrokenProcessPool as err:
            if attempt >= RETRIES:
                return self.fail(chunk, f"its worker process died {attempt + 1} times ({err})")
            warnings.warn(f"a worker process died ({err}); its cases are submitted again", RuntimeWarning, stacklevel=2)
            self.restart_pool(chunk, attempt)
            return None
        except Exception as err:  # noqa: BLE001 - the task itself could not run (e.g. it does not pickle)
            return self.fail(chunk, f"{type(err).__name__}: {err}")
        for path, result in zip(chunk, results):
            if result[0] == "ok":
                store_run(path, result[1])
                self.written.add(path)
                self.data[path] = unpack_run(result[1])  # as a rerun reads it from the file
                self.computed += 1
                self.bar.update(1)
            else:
                self.fail([path], f"{result[1]}\n\nin the worker:\n{result[2]}")
            self.claims.release(path.with_suffix(".claim"))
        self.show()
        return None

    def restart_pool(self, chunk: list[Path], attempt: int) -> None:
        """After a worker died the pool is broken: every chunk in flight goes to a new pool."""
        lost = [(chunk, attempt + 1)]
        for f in list(self.inflight):
            c, a = self.inflight.pop(f)
            if f.done() and f.exception() is None:
                self.inflight[f] = (c, a)
                self.collect(f)
            else:
                lost.append((c, a + 1))
        self.runner.restart()
        for c, a in lost:
            self.submit(c, a)

    def fail(self, chunk: list[Path], message: str) -> None:
        for path in chunk:
            self.claims.release(path.with_suffix(".claim"))
        if self.error is None:
            case = self.paths[chunk[0]]
            self.error = f"case {case.label or case.key} failed: {message}"

    def look_elsewhere(self) -> None:
        """The cases another run claimed: read once written, claimed again once its claim is gone or stale."""
        waiting, self.elsewhere = self.elsewhere, []
        for path in waiting:
            got = load_run(path) if path.exists() else None
            if got is not None:
                self.data[path] = got
                self.other += 1
                self.bar.update(1)
            elif self.claims.stale(path.with_suffix(".claim")):
                self.todo.append(path)
            else:
                self.elsewhere.append(path)

    def show(self) -> None:
        running = sum(len(c) for c, _ in self.inflight.values())
        self.bar.set_postfix(cached=self.cached, running=running, elsewhere=len(self.elsewhere), refresh=False)

    def close(self) -> None:
        """Keep what has returned, give up the claims of what has not (an interrupt, an error)."""
        for f in [f for f in self.inflight if f.done()]:
            with contextlib.suppress(Exception):
                self.collect(f)
        for f in self.inflight:
            f.cancel()
        self.claims.release_all()
        self.bar.close()
        if self.inflight and self.runner.kind == "processes":
            self.runner.stop()  # the chunks still running; the next sweep starts a new pool
        self.inflight.clear()
        sys.stderr.flush()
