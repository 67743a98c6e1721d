"""What every study shares: its output folder, settings, cached runs, summary, report and figures.

A study writes ``summary.json`` (its parameters, the package versions, the
headline numbers), PNG figures with labelled axes and units, and ``report.md``.
Finished runs are kept as they complete (``ctx.cached`` for one, ``ctx.map`` for
the cases of a sweep, :mod:`studies.sweep`), so an interrupted study loses no
finished run and resumes where it stopped.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import json
import math
import os
import platform
import secrets
import sys
import time
import warnings
import zipfile
import zlib
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .settings import SettingError

if TYPE_CHECKING:  # the sweep module imports this one
    from .sweep import Builder, Case, Runner

PACKAGES = ("numpy", "scipy", "control", "numba", "filterpy", "matplotlib")
#: The packages whose versions can change the numbers of a finished run (matplotlib only draws them).
COMPUTING = ("numpy", "scipy", "control", "numba", "filterpy")
_ROOT = Path(__file__).resolve().parents[1]
#: Bump to invalidate every study's cached loop runs (:func:`loop_case`) when their computation changes.
RUN_VERSION = 1
_CODE_DIGEST: str | None = None


def code_digest() -> str:
    """A hash of the library's sources: cached runs are keyed by it, so a change of the
    engine or of a block never serves a stale finished run."""
    global _CODE_DIGEST
    if _CODE_DIGEST is None:
        h = hashlib.sha256()
        for pkg in ("blocks", "systems", "studies"):
            for path in sorted((_ROOT / pkg).rglob("*.py")):
                h.update(path.relative_to(_ROOT).as_posix().encode())
                h.update(path.read_bytes())
        _CODE_DIGEST = h.hexdigest()[:16]
    return _CODE_DIGEST


def versions() -> dict[str, str]:
    """The versions of Python and of :data:`PACKAGES` in this process."""
    return dict(_versions())


@functools.cache
def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def run_key(key: dict) -> str:
    """The digest naming the finished run ``key`` in runs/.

    It covers ``key``, the library's sources (:func:`code_digest`) and the versions of Python and of
    the :data:`COMPUTING` packages, so that no change of either serves a run computed before it.
    """
    v = versions()
    keyed = {"key": key, "code": code_digest(), "versions": {p: v[p] for p in ("python", *COMPUTING)}}
    return hashlib.sha256(json.dumps(_jsonable(keyed), sort_keys=True).encode()).hexdigest()[:16]


def pack_run(data: dict) -> bytes:
    """The arrays of ``data`` as the bytes of a compressed ``.npz`` file (what runs/ keeps).

    A sweep's worker packs its runs, so that the compression is done where the run was and the client
    only writes and reads them back (:func:`unpack_run`, lossless).
    """
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in data.items()})
    return buf.getvalue()


def unpack_run(blob: bytes) -> dict:
    """The arrays of :func:`pack_run`'s bytes."""
    with np.load(io.BytesIO(blob), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def store_run(path: Path, data: dict | bytes) -> None:
    """Write ``data`` (arrays, or :func:`pack_run`'s bytes) to ``path``, atomically; if another process wrote
    ``path`` first, keep its file.

    Each writer has a temporary file of its own (its pid and a random part) and links it into place
    only once complete, so an interrupted run leaves no half-written file and concurrent writers of one
    run never touch each other's files.
    """
    tmp = path.with_name(f"{path.stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp.npz")
    try:
        tmp.write_bytes(data if isinstance(data, bytes) else pack_run(data))
        try:
            os.link(tmp, path)  # atomic, and never replaces: the first writer's file stays
        except FileExistsError:
            pass
        except OSError:  # a file system without hard links
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_run(path: Path) -> dict | None:
    """The arrays of the finished run ``path``, or None when there is none.

    A file that cannot be read (truncated, not a run) is reported with a warning naming it, and
    removed so that the run is computed again.
    """
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as err:
        warnings.warn(
            f"cached run {path} cannot be read ({type(err).__name__}: {err}); recomputing it",
            RuntimeWarning,
            stacklevel=3,
        )
        path.unlink(missing_ok=True)
        return None


def parse_settings(raw: dict | list) -> dict:
    """``["a=1", "b=x"]`` or a dict -> values parsed as JSON where they parse."""
    items = raw.items() if isinstance(raw, dict) else (s.split("=", 1) if "=" in s else (s, None) for s in raw)
    out = {}
    for key, value in items:
        if value is None:
            raise SettingError(f"--set expects key=value, got {key!r}")
        if isinstance(value, str):
            try:
                value = json.loads(value)
            except json.JSONDecodeError:
                pass
        out[key] = value
    return out


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else str(float(x))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


class StudyContext:
    """The output folder and bookkeeping of one study run.

    Parameters
    ----------
    name, out : str, path
        The study and its folder.
    settings : dict
        The study's full settings, as :meth:`studies.settings.Settings.resolve` gives them.
    runner : studies.sweep.Runner, optional
        Where :meth:`map` computes cases; by default local processes, one per core, started on
        first use and stopped by :meth:`finish` (a runner given here is the caller's to close).
    fresh : bool
        Recompute every run, even those in runs/.
    chunk : int, optional
        Cases per task of :meth:`map` (:func:`studies.sweep.chunk_size` by default).
    progress : bool
        A progress bar over the cases of each :meth:`map`.
    """

    def __init__(
        self,
        name: str,
        out: Path,
        settings: dict,
        *,
        runner: Runner | None = None,
        fresh: bool = False,
        chunk: int | None = None,
        progress: bool = True,
    ):
        self.name = name
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "runs").mkdir(exist_ok=True)
        self.settings = dict(settings)
        self.used: dict = dict(settings)  # recorded in the summary
        self.headline: dict = {}
        self.report: list[str] = []
        self.figures: list[str] = []
        self.runner, self._own_runner = runner, runner is None
        self.fresh, self.chunk, self.progress = fresh, chunk, progress
        self.written: set[Path] = set()  # the runs computed in this study run (``fresh`` computes each once)
        self._t0 = time.perf_counter()

    def setting(self, key: str):
        """The setting ``key``: its declared default (the module's ``SETTINGS``) or the value given with ``--set``."""
        if key not in self.settings:
            raise KeyError(f"study {self.name!r} reads the setting {key!r}, which its SETTINGS do not declare")
        return self.settings[key]

    def cached(self, key: dict, compute: Callable[[], dict]) -> dict:
        """``compute()`` once per distinct ``key``: its arrays land in runs/ as soon as it finishes.

        The key also covers the library's sources and the versions of the packages that compute
        (:func:`run_key`). A file in runs/ that cannot be read is reported and computed again.
        """
        path = self.out / "runs" / f"{run_key(key)}.npz"
        if self.fresh and path not in self.written:
            path.unlink(missing_ok=True)
        data = load_run(path)
        if data is not None:
            return data
        data = compute()
        store_run(path, data)
        self.written.add(path)
        return data

    def map(self, cases: list[Case]) -> list[dict]:
        """The arrays of each :class:`studies.sweep.Case`, in order: from runs/, or computed on the
        context's runner and kept in runs/ as each finishes (:func:`studies.sweep.run_cases`)."""
        from .sweep import Runner, run_cases

        if self.runner is None:
            self.runner = Runner()
        return run_cases(
            cases,
            self.out / "runs",
            self.runner,
            fresh=self.fresh,
            chunk=self.chunk,
            progress=self.progress,
            written=self.written,
            name=self.name,
        )

    def close(self) -> None:
        """Stop the workers this context started (:meth:`finish` does)."""
        if self._own_runner and self.runner is not None:
            self.runner.close()
            self.runner = None

    def figure(self, fig, name: str, caption: str) -> None:
        path = self.out / f"{name}.png"
        fig.savefig(path, dpi=120, bbox_inches="tight")
        self.figures.append(name)
        self.report.append(f"![{caption}]({name}.png)\n\n*{caption}*\n")
        import matplotlib.pyplot as plt

        plt.close(fig)

    def write(self, text: str) -> None:
        self.report.append(text.rstrip() + "\n")

    def finish(self) -> None:
        """Write ``summary.json`` and ``report.md``; stop the workers this context started."""
        self.close()
        summary = {
            "study": self.name,
            "settings": self.used,
            "headline": self.headline,
            "versions": versions(),
            "code_digest": code_digest(),
            "command": " ".join(sys.argv),
            "wall_time_s": time.perf_counter() - self._t0,
        }
        (self.out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
        (self.out / "report.md").write_text(f"# Study `{self.name}`\n\n" + "\n".join(self.report))


def warm_up(diagram: Any, engine: str) -> None:
    """Compile ``diagram`` now unless ``engine`` is ``"interpreted"``: once per diagram shape in a process
    (the compiler keeps it), so that ``engine="auto"`` picks the same engine for a run whatever ran
    before it in the process (it weighs the compile it would pay). A diagram that cannot compile is
    left to ``engine="auto"``'s fallback (with its warning) or ``"compiled"``'s error."""
    from systems import compiler

    if engine != "interpreted":
        with contextlib.suppress(compiler.NotCompilableError):
            compiler.compile_diagram(diagram)


def simulate_loop(
    build: Callable[[], Any], t_final: float, dt: float, record: list[str], record_every: int, engine: str
) -> dict:
    """Simulate the loop ``build()`` builds; keep a partial run on failure (the compute of :func:`loop_case`).

    ``build()`` returns a diagram with ``run(t_final, dt, record=, record_every=, engine=)`` (a
    :class:`systems.maglev.loops.ClosedLoop`), compiled first (:func:`warm_up`), outside the timing.
    Returns the recorded arrays plus ``t``, and scalars ``_engine``, ``_wall_s``, ``_stop_t`` (NaN
    when the run finished), ``_stop_msg`` and ``_warnings`` (engine fallbacks, to report). A run that
    stops with a :class:`systems.SimulationError` (the ball reached the magnet) keeps what it recorded.
    """
    from systems import SimulationError
    from systems.simulate import EngineFallbackWarning

    loop = build()
    warm_up(loop, engine)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EngineFallbackWarning)
        try:
            res = loop.run(t_final, dt, record=record, record_every=record_every, engine=engine)
            stop_t, msg = math.nan, ""
        except SimulationError as err:
            if err.result is None or len(err.result) == 0:
                raise
            res, stop_t, msg = err.result, float(err.t), str(err)
    out = {"t": res.t, **{name: res[name] for name in record}}
    out["_engine"] = np.array(str(res.info.get("engine", "?")))
    out["_wall_s"] = np.array(time.perf_counter() - t0)
    out["_stop_t"] = np.array(stop_t)
    out["_stop_msg"] = np.array(msg)
    out["_warnings"] = np.array(" | ".join(str(w.message) for w in caught))
    return out


def loop_case(
    key: dict,
    build: Builder,
    t_final: float,
    dt: float,
    record: list[str],
    record_every: int,
    engine: str,
    label: str = "",
) -> Case:
    """The :class:`studies.sweep.Case` of one loop run: :func:`simulate_loop` of the
    :class:`studies.sweep.Builder` ``build``, named in runs/ by ``key`` plus the run's own settings."""
    from .sweep import Case

    full = {
        **key,
        "t_final": t_final,
        "dt": dt,
        "record": record,
        "record_every": record_every,
        "version": RUN_VERSION,
    }
    args = {"build": build, "t_final": t_final, "dt": dt, "record": record, "record_every": record_every}
    return Case(full, simulate_loop, {**args, "engine": engine}, label=label)


def loop_result(data: dict) -> dict:
    """A run of :func:`simulate_loop` as the studies read it: its scalars as ``str`` and ``float``."""
    data = dict(data)
    for name in ("_engine", "_stop_msg", "_warnings"):
        data[name] = str(np.asarray(data[name]))
    for name in ("_wall_s", "_stop_t"):
        data[name] = float(np.asarray(data[name]))
    return data


def run_loops(ctx: StudyContext, cases: list[Case]) -> list[dict]:
    """The runs of :func:`loop_case` cases (``ctx.map``), each as :func:`loop_result` gives it."""
    return [loop_result(d) for d in ctx.map(cases)]


def runs_table(runs: dict[str, dict], skip: Callable[[str], bool] = lambda name: False) -> str:
    """The engine, wall time and warnings of each run of :func:`run_loops`, a Markdown table."""
    rows = [
        {"run": name, "engine": d["_engine"], "wall [s]": d["_wall_s"], "warnings": d["_warnings"] or "-"}
        for name, d in runs.items()
        if not skip(name)
    ]
    return table(rows)


def matplotlib_pyplot():
    """``matplotlib.pyplot`` on the file backend (Agg): studies draw figures to files, never to a screen."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def table(rows: list[dict], floatfmt: str = ".4g") -> str:
    """A Markdown table from a list of dicts sharing keys."""
    if not rows:
        return ""
    keys = list(rows[0])
    fmt = lambda v: format(v, floatfmt) if isinstance(v, (float, np.floating)) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"
