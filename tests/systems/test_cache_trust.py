"""The disk cache of compiled loops is a trust boundary (issue 21).

numba's index and object files are pickles: whoever can write the cache runs code as the user at
the next load. So the cache is made private (0700 folders, 0600 files), refused when someone else
owns it or may write it, read from the descriptors that were checked, and on a cluster filled once
(``python -m systems.cache warm``) and then only read (``LEVITAS_CACHE_READONLY=1``).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import stat
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from blocks import Constant, Gain, LowPass
from systems import Diagram, cache, compiler
from systems.simulate import simulate

pytestmark = pytest.mark.slow  # each test compiles a loop cold into a cache of its own

ROOT = Path(__file__).resolve().parents[2]
OTHER_UID = 4242  # a user that is not this process's


def _diagram() -> Diagram:
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("g", Gain(2.0))
    d.add("lp", LowPass(3.0))
    d.connect("c.y", "g.u")
    d.connect("g.y", "lp.u")
    return d


def _chain() -> Diagram:
    """Another structure."""
    d = _diagram()
    d.add("lp2", LowPass(5.0))
    d.connect("lp.y", "lp2.u")
    return d


@pytest.fixture
def fresh_process(monkeypatch):
    """No loop loaded in this process, no warning given, no read-only setting: what a new process sees."""
    monkeypatch.setattr(compiler, "_modules", {})
    monkeypatch.setattr(compiler, "_warned_dirs", set())
    monkeypatch.delenv(compiler.READONLY_ENV, raising=False)


@pytest.fixture(scope="module")
def populated(tmp_path_factory):
    """A cache folder holding the compiled loop of ``_diagram()`` (compiled once for the module)."""
    path = tmp_path_factory.mktemp("trusted") / "cache"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(compiler.CACHE_ENV, str(path))
        mp.delenv(compiler.READONLY_ENV, raising=False)
        mp.setattr(compiler, "_modules", {})
        cd = compiler.compile_diagram(_diagram())
    assert cd.path.parent == path
    return path


@pytest.fixture
def cache_copy(populated, tmp_path, monkeypatch, fresh_process) -> Path:
    """A private copy of the populated cache (modes kept), as ``LEVITAS_CACHE_DIR``."""
    path = tmp_path / "cache"
    shutil.copytree(populated, path)
    monkeypatch.setenv(compiler.CACHE_ENV, str(path))
    return path


def _entry(folder: Path, pattern: str) -> Path:
    if pattern == ".":
        return folder
    (found,) = folder.glob(pattern)
    return found


def _check_runs_right(cd) -> None:
    ref = simulate(_diagram(), 1.0, 0.01, engine="interpreted")
    np.testing.assert_array_equal(cd.simulate(1.0, 0.01)["lp.y"], ref["lp.y"])


def _tree(folder: Path) -> dict:
    """Every entry under ``folder`` (and the folder) with its mode, size, modification time and bytes."""
    if not folder.exists():
        return {}
    out = {}
    for path in [folder, *sorted(folder.rglob("*"))]:
        st = path.lstat()
        data = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None
        out[str(path.relative_to(folder))] = (stat.S_IMODE(st.st_mode), st.st_size, st.st_mtime_ns, data)
    return out


def _cache_warnings(record) -> list[str]:
    return [str(w.message) for w in record if issubclass(w.category, compiler.CacheWarning)]


# -- private when made ---------------------------------------------------------
def test_a_new_cache_folder_and_its_entries_are_this_users_alone(tmp_path, monkeypatch, fresh_process):
    folder = tmp_path / "new" / "cache"
    monkeypatch.setenv(compiler.CACHE_ENV, str(folder))
    old = os.umask(0o002)  # a umask that lets the group write: before, the folder was made 0775
    try:
        cd = compiler.compile_diagram(_diagram())
    finally:
        os.umask(old)
    assert cd.path.parent == folder
    modes = {str(p.relative_to(folder)): stat.S_IMODE(p.stat().st_mode) for p in folder.rglob("*")}
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700 and modes.pop("__pycache__") == 0o700
    assert sorted(Path(p).suffix for p in modes) == [".nbc", ".nbi", ".py"]
    assert set(modes.values()) == {0o600}
    assert compiler.cache_problems(folder) == []


# -- refused when others can write it -------------------------------------------
WRITABLE = [
    (".", 0o020, "group"),
    (".", 0o002, "others"),
    ("__pycache__", 0o020, "group"),
    ("levitas_*.py", 0o022, "group and others"),
    ("__pycache__/*.nbi", 0o020, "group"),
    ("__pycache__/*.nbc", 0o002, "others"),
]


@pytest.mark.parametrize(("pattern", "bits", "who"), WRITABLE)
def test_a_cache_others_can_write_is_refused_by_name(cache_copy, pattern, bits, who):
    entry = _entry(cache_copy, pattern)
    entry.chmod(stat.S_IMODE(entry.stat().st_mode) | bits)
    folder = entry if entry.is_dir() else entry.parent
    # before: loaded whatever the permissions
    with pytest.raises(compiler.UntrustedCacheError, match=rf"writable by {who}") as info:
        compiler.compile_diagram(_diagram())
    err = info.value
    assert err.folder == folder and err.path == entry
    assert str(folder) in str(err) and f"chmod -R go-w {folder}" in str(err)
    if entry != folder:
        assert f"its entry {entry.name}" in str(err)
    assert str(err) in compiler.cache_problems(cache_copy)  # python -m systems.cache check says the same


def test_a_cache_owned_by_another_user_is_refused(cache_copy, monkeypatch):
    me = os.stat(cache_copy).st_uid
    monkeypatch.setattr(compiler, "_user_uid", lambda: OTHER_UID)  # as if this process ran as another user
    with pytest.raises(compiler.UntrustedCacheError) as info:
        compiler.compile_diagram(_diagram())
    text = str(info.value)
    assert info.value.folder == cache_copy
    assert f"{cache_copy} is owned by uid {me}, not by this user (uid {OTHER_UID})" in text
    assert f"chown -R {OTHER_UID} {cache_copy}" in text and compiler.CACHE_ENV in text
    assert compiler.status(_diagram()) == "cold"  # engine="auto" weighs it as a compile in memory


@pytest.mark.parametrize("pattern", [".", "__pycache__/*.nbc"])
def test_an_untrusted_cache_is_left_unread_with_one_warning_when_asked(cache_copy, pattern):
    entry = _entry(cache_copy, pattern)
    entry.chmod(stat.S_IMODE(entry.stat().st_mode) | 0o020)
    before = _tree(cache_copy)
    with pytest.warns(compiler.CacheWarning, match=r"writable by group.*chmod -R go-w.*compiling in memory") as rec:
        cd = compiler.compile_diagram(_diagram(), untrusted="memory")
    assert len(_cache_warnings(rec)) == 1
    assert cd.path is None and sum(cd.step.stats.cache_hits.values()) == 0
    _check_runs_right(cd)
    if entry == cache_copy:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # said once: another structure compiles in memory silently
            compiler.compile_diagram(_chain(), untrusted="memory")
        assert _tree(cache_copy) == before  # nothing written into it either
    else:  # the folder is trusted, this one file is not: left as it is, neither read nor rewritten
        name = str(entry.relative_to(cache_copy))
        assert _tree(cache_copy)[name] == before[name]
    with pytest.raises(ValueError, match="untrusted='trust'.*'raise'.*'memory'"):
        compiler.compile_diagram(_diagram(), untrusted="trust")


# -- the file checked is the file loaded ----------------------------------------
class _Payload:
    """A pickle that leaves a mark when it is loaded: what a hostile object file would run."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return exec, (f"open({str(self.marker)!r}, 'w').close()",)


def _as_another_user(path: Path) -> None:
    try:
        os.chown(path, OTHER_UID, OTHER_UID)  # the tests run as root
    except PermissionError:
        path.chmod(0o666)


@pytest.mark.parametrize("pattern", ["__pycache__/*.nbi", "__pycache__/*.nbc"])
def test_a_numba_file_replaced_after_its_check_is_not_the_one_loaded(cache_copy, tmp_path, monkeypatch, pattern):
    target = _entry(cache_copy, pattern)
    marker, hostile = tmp_path / "ran", tmp_path / "hostile"
    hostile.write_bytes(pickle.dumps(_Payload(marker)))
    _as_another_user(hostile)
    check, swapped = compiler._check_private, []

    def check_then_swap(st, path, folder):
        check(st, path, folder)
        if path == target and not swapped:  # an attacker wins the race right after the check
            os.replace(hostile, target)
            swapped.append(path)

    monkeypatch.setattr(compiler, "_check_private", check_then_swap)
    cd = compiler.compile_diagram(_diagram())
    assert swapped and not marker.exists()
    assert sum(cd.step.stats.cache_hits.values()) == 1  # the bytes checked were loaded
    _check_runs_right(cd)
    monkeypatch.setattr(compiler, "_check_private", check)
    monkeypatch.setattr(compiler, "_modules", {})  # the next process finds the replaced file, and refuses it
    with pytest.raises(compiler.UntrustedCacheError, match=rf"its entry {target.name} is (owned by|writable)"):
        compiler.compile_diagram(_diagram())
    assert not marker.exists()


# -- read-only --------------------------------------------------------------------
@pytest.mark.parametrize("state", ["no folder", "empty folder", "no compiled code"])
def test_a_read_only_cache_without_the_loop_compiles_in_memory_and_writes_nothing(
    populated, tmp_path, monkeypatch, fresh_process, state
):
    folder = tmp_path / "cache"
    if state == "empty folder":
        folder.mkdir(mode=0o700)
    elif state == "no compiled code":
        shutil.copytree(populated, folder)
        for f in (folder / "__pycache__").iterdir():
            f.unlink()
    monkeypatch.setenv(compiler.CACHE_ENV, str(folder))
    monkeypatch.setenv(compiler.READONLY_ENV, "1")
    before = _tree(folder)
    with pytest.warns(compiler.CacheWarning, match=rf"read-only compiled-loop cache {folder}.*in memory") as rec:
        cd = compiler.compile_diagram(_diagram())
    assert len(_cache_warnings(rec)) == 1 and sum(cd.step.stats.cache_hits.values()) == 0
    _check_runs_right(cd)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said once
        compiler.compile_diagram(_chain())
    assert _tree(folder) == before  # before: the folder, the module and numba's files were written


def test_the_read_only_setting_is_checked_then_loads_without_writing(cache_copy, monkeypatch):
    monkeypatch.setenv(compiler.READONLY_ENV, "maybe")  # before: ignored, as any value
    with pytest.raises(ValueError, match=r"\$LEVITAS_CACHE_READONLY='maybe': use 1 .* or 0"):
        compiler.compile_diagram(_diagram())
    monkeypatch.setenv(compiler.READONLY_ENV, "1")
    before = _tree(cache_copy)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cd = compiler.compile_diagram(_diagram())
    assert cd.path.parent == cache_copy and sum(cd.step.stats.cache_hits.values()) == 1
    _check_runs_right(cd)
    assert _tree(cache_copy) == before


def test_warm_and_check_report_what_is_wrong(tmp_path, monkeypatch, capsys, fresh_process):
    assert cache.main(["warm", "no-colon"]) == 1
    assert "builder 'no-colon': write it MODULE:NAME" in capsys.readouterr().err
    assert cache.main(["warm", "blocks:LowPass", "a=1.0", "b=2"]) == 1
    assert "unexpected keyword argument 'b'" in capsys.readouterr().err
    monkeypatch.setenv(compiler.READONLY_ENV, "1")
    assert cache.main(["warm", "blocks:LowPass", "a=1.0", "--cache-dir", str(tmp_path / "c")]) == 1
    assert "warm writes the cache" in capsys.readouterr().err and not (tmp_path / "c").exists()
    shared = tmp_path / "shared"
    shared.mkdir(mode=0o770)
    shared.chmod(0o770)
    assert cache.main(["check", "--cache-dir", str(shared)]) == 1
    assert f"{shared} is writable by group (mode 770)" in capsys.readouterr().err
    shared.chmod(0o700)
    assert cache.main(["check", "--cache-dir", str(shared)]) == 0


_BUILDER = """
from blocks import Constant, Gain, LowPass
from systems import Diagram


def loop(k=2.0, stages=1):
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("g", Gain(k))
    d.connect("c.y", "g.u")
    src = "g.y"
    for j in range(stages):
        d.add(f"lp{j}", LowPass(3.0 + j))
        d.connect(src, f"lp{j}.u")
        src = f"lp{j}.y"
    return d
"""

_WORKER = """
import json, warnings
import numpy as np
from systems import compiler, simulate
from my_loops import loop

with warnings.catch_warnings(record=True) as rec:
    warnings.simplefilter("always")
    cd = compiler.compile_diagram(loop(k=3.0))
    res = cd.simulate(0.5, 0.01, params={"lp0.a": 2.0})
    ref = simulate(loop(k=3.0), 0.5, 0.01, params={"lp0.a": 2.0}, engine="interpreted")
    other = compiler.compile_diagram(loop(stages=2))
    other.simulate(0.5, 0.01)
    compiler.compile_diagram(loop(stages=3))
print(json.dumps({
    "hits": sum(cd.step.stats.cache_hits.values()),
    "path": str(cd.path),
    "equal": bool(np.array_equal(res["lp0.y"], ref["lp0.y"])),
    "other": None if other.path is None else str(other.path),
    "warnings": [str(w.message) for w in rec if issubclass(w.category, compiler.CacheWarning)],
}))
"""


@pytest.mark.slow  # two processes, each importing the engine and compiling
def test_a_warm_read_only_cache_serves_another_process(tmp_path):
    folder = tmp_path / "shared"
    env = {k: v for k, v in os.environ.items() if k != compiler.READONLY_ENV}
    env[compiler.CACHE_ENV] = str(folder)
    (tmp_path / "my_loops.py").write_text(_BUILDER)  # a user's builder, importable by both processes
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), str(ROOT), env.get("PYTHONPATH", "")])
    warm = [sys.executable, "-m", "systems.cache", "warm", "my_loops:loop", "k=2.0"]
    out = subprocess.run(warm, env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "compiled and written" in out.stdout and f"{compiler.READONLY_ENV}=1" in out.stdout
    before = _tree(folder)
    env[compiler.READONLY_ENV] = "1"
    out = subprocess.run(
        [sys.executable, "-c", _WORKER], env=env, cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    seen = json.loads(out.stdout.splitlines()[-1])
    assert seen["hits"] == 1 and Path(seen["path"]).parent == folder and seen["equal"]
    assert seen["other"] is None  # not in the cache: compiled in memory ...
    (said,) = seen["warnings"]  # ... and said once, for two such loops
    assert f"read-only compiled-loop cache {folder}" in said and "in memory" in said
    assert _tree(folder) == before  # the worker wrote nothing


def test_auto_compiles_in_memory_with_one_warning_where_the_cache_is_untrusted(cache_copy):
    from systems import simulate

    cache_copy.chmod(stat.S_IMODE(cache_copy.stat().st_mode) | 0o020)
    d = _diagram()
    with pytest.warns(compiler.CacheWarning, match="compiling in memory") as rec:
        res = simulate(d, 400.0, 1e-3, record=["lp.y"], record_every=1000, engine="auto")  # worth a cold compile
    assert res.info["engine"] == "compiled" and len(_cache_warnings(rec)) == 1
    with pytest.raises(compiler.UntrustedCacheError):
        simulate(_chain(), 1.0, 1e-3, engine="compiled")  # asked for by name: refused, not bypassed
