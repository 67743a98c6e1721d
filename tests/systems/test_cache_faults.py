"""Faults of the disk cache of compiled loops: never an abort, never a run blamed on the diagram.

An unusable ``LEVITAS_CACHE_DIR`` (not a directory, read-only) compiles in memory with one
warning naming it; a cache entry that cannot be read (garbage in the generated module, a corrupt
numba index or object file) is discarded with a warning naming the file, and rebuilt; in a
read-only cache (``LEVITAS_CACHE_READONLY=1``) it is left in place and the loop compiled in memory.
"""

from __future__ import annotations

import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from blocks import Constant, Gain, LowPass
from systems import Diagram, compiler
from systems.simulate import simulate

pytestmark = pytest.mark.slow  # each test compiles a loop cold and damages its cache


def _diagram(k: float = 2.0) -> Diagram:
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("g", Gain(k))
    d.add("lp", LowPass(3.0))
    d.connect("c.y", "g.u")
    d.connect("g.y", "lp.u")
    return d


def _chain() -> Diagram:
    """Another structure, for a second compile in the same directory."""
    d = _diagram()
    d.add("lp2", LowPass(5.0))
    d.connect("lp.y", "lp2.u")
    return d


@pytest.fixture
def fresh_process(monkeypatch):
    """No loop loaded in this process, and no directory warned about: what a new process sees."""
    monkeypatch.setattr(compiler, "_modules", {})
    monkeypatch.setattr(compiler, "_warned_dirs", set())
    monkeypatch.delenv(compiler.READONLY_ENV, raising=False)


@pytest.fixture(scope="module")
def populated(tmp_path_factory):
    """A cache directory holding the compiled loop of ``_diagram()`` (compiled once for the module)."""
    path = tmp_path_factory.mktemp("populated")
    old = os.environ.get(compiler.CACHE_ENV)
    os.environ[compiler.CACHE_ENV] = str(path)
    saved = dict(compiler._modules)
    try:
        compiler._modules.clear()
        cd = compiler.compile_diagram(_diagram())
        assert cd.path.parent == path
    finally:
        compiler._modules.clear()
        compiler._modules.update(saved)
        if old is None:
            os.environ.pop(compiler.CACHE_ENV, None)
        else:
            os.environ[compiler.CACHE_ENV] = old
    return path


@pytest.fixture
def cache_copy(populated, tmp_path, monkeypatch, fresh_process) -> Path:
    """A private copy of the populated cache, as ``LEVITAS_CACHE_DIR``."""
    path = tmp_path / "cache"
    shutil.copytree(populated, path)
    monkeypatch.setenv(compiler.CACHE_ENV, str(path))
    return path


def _check_runs_right(cd) -> None:
    ref = simulate(_diagram(), 1.0, 0.01, engine="interpreted")
    res = cd.simulate(1.0, 0.01)
    np.testing.assert_array_equal(res["lp.y"], ref["lp.y"])


def _unusable(tmp_path: Path, kind: str) -> Path:
    if kind == "not a directory":
        path = tmp_path / "a-file"
        path.write_text("not a directory\n")
        return path
    path = tmp_path / "read-only"
    path.mkdir()
    path.chmod(0o555)
    try:
        (path / "probe").write_bytes(b"")
    except PermissionError:
        return path
    (path / "probe").unlink()  # root ignores permissions: a directory of a read-only file system instead
    try:
        (Path("/sys") / "levitas-probe").write_bytes(b"")
    except OSError:
        return Path("/sys")
    pytest.skip("no read-only directory available to this user")


@pytest.mark.parametrize("kind", ["not a directory", "read-only"])
def test_an_unusable_cache_directory_compiles_in_memory_with_one_warning(tmp_path, monkeypatch, fresh_process, kind):
    where = _unusable(tmp_path, kind)
    monkeypatch.setenv(compiler.CACHE_ENV, str(where))
    with pytest.warns(compiler.CacheWarning, match=rf"{where}.*LEVITAS_CACHE_DIR.*compiling in memory") as rec:
        cd = compiler.compile_diagram(_diagram())
    assert len([w for w in rec if issubclass(w.category, compiler.CacheWarning)]) == 1
    assert cd.path is None
    _check_runs_right(cd)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once: a second structure compiles silently
        compiler.compile_diagram(_chain())
        res = simulate(_diagram(), 1.0, 0.01, engine="auto")  # auto neither aborts
    assert res.info["engine"] in ("compiled", "interpreted")


def _entry(cache: Path, pattern: str) -> Path:
    (found,) = cache.glob(pattern)
    return found


def test_garbage_in_the_generated_module_is_discarded_and_rebuilt(cache_copy):
    module = _entry(cache_copy, "levitas_*.py")
    module.write_bytes(bytes(range(256)) * 4)  # not even UTF-8: UnicodeDecodeError on every run before
    with pytest.warns(compiler.CacheWarning, match=rf"{module}.*could not be read.*rebuilt"):
        cd = compiler.compile_diagram(_diagram())
    assert cd.path == module and module.read_text() == cd.src.text
    _check_runs_right(cd)


@pytest.mark.parametrize("pattern", ["__pycache__/*.nbi", "__pycache__/*.nbc"])
@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_a_corrupt_numba_cache_file_is_discarded_and_rebuilt(cache_copy, monkeypatch, pattern, damage):
    entry = _entry(cache_copy, pattern)
    data = entry.read_bytes()
    entry.write_bytes(os.urandom(len(data)) if damage == "garbage" else data[: len(data) // 2])
    # before: NotCompilableError("numba cannot compile the step loop"), on every run
    with pytest.warns(compiler.CacheWarning, match=rf"{entry.name}.*could not be read.*rebuilt"):
        cd = compiler.compile_diagram(_diagram())
    _check_runs_right(cd)
    monkeypatch.setattr(compiler, "_modules", {})  # a new process: the rebuilt entry loads, with no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cd = compiler.compile_diagram(_diagram())
    assert sum(cd.step.stats.cache_hits.values()) == 1
    _check_runs_right(cd)


def test_a_corrupt_entry_that_cannot_be_removed_compiles_in_memory(cache_copy, monkeypatch):
    index = _entry(cache_copy, "__pycache__/*.nbi")
    index.write_bytes(b"\x00garbage")

    def refuse(path, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(compiler.os, "remove", refuse)  # as on a read-only cache
    with pytest.warns(compiler.CacheWarning, match=rf"{index.name} could not be read .*nor removed.*in memory"):
        cd = compiler.compile_diagram(_diagram())
    assert cd.path is None and compiler.status(_diagram()) == "hot"
    _check_runs_right(cd)


@pytest.mark.parametrize("pattern", ["__pycache__/*.nbi", "__pycache__/*.nbc"])
def test_a_corrupt_entry_of_a_read_only_cache_is_left_in_place(cache_copy, monkeypatch, pattern):
    entry = _entry(cache_copy, pattern)
    entry.write_bytes(b"\x00garbage")
    monkeypatch.setenv(compiler.READONLY_ENV, "1")  # other processes may be reading it: never written
    with pytest.warns(
        compiler.CacheWarning, match=rf"{entry.name} could not be read .*nor removed.*read-only.*in memory"
    ):
        cd = compiler.compile_diagram(_diagram())
    assert entry.read_bytes() == b"\x00garbage"  # before: removed
    assert cd.path is None
    _check_runs_right(cd)
