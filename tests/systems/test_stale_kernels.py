"""A compiled loop never serves values of globals that have changed since it was compiled.

numba compiles the globals a kernel reads (module attributes, arrays, closure cells) as
constants. The cache key covers their current values, in this process and across processes,
and a changed value gets freshly compiled kernels; what cannot be fingerprinted is refused
by name, and ``engine="auto"`` then runs interpreted with a warning.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import textwrap
import types
import uuid
import warnings

import numpy as np
import pytest
from numba import njit
from numba.extending import register_jitable

from blocks import Constant, Function, Integrator
from systems import Diagram, compiler
from systems.simulate import EngineFallbackWarning, simulate

simulate_mod = importlib.import_module("systems.simulate")

# slow: each test compiles several loops cold, in fresh caches
pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("cache_dir")]  # tests/systems/conftest.py: a fresh disk cache

GAIN = np.array([2.0])
SCALE = np.array([10.0])


def _reads_array(t, u, p, y):
    y[0] = GAIN[0] * u[0]


@register_jitable
def _scaled(v):
    return SCALE[0] * v


def _calls_helper(t, u, p, y):
    y[0] = _scaled(u[0])


def _also_calls_helper(t, u, p, y):
    y[0] = _scaled(u[0]) + 1.0


@register_jitable
def _gained(v):
    return GAIN[0] * v


def _calls_both(t, u, p, y):
    y[0] = _scaled(u[0]) + _gained(u[0])


LUT = np.array([1.5])


@njit
def _lut(v):
    return LUT[0] * v


def _calls_a_dispatcher(t, u, p, y):
    y[0] = _lut(u[0])


def _integrated(fn) -> Diagram:
    """1 -> fn -> integrator: the integrator's value at T is T times fn(1), exact up to rounding."""
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("f", Function(fn))
    d.add("i", Integrator())
    d.connect("c.y", "f.u")
    d.connect("f.y", "i.u")
    return d


def _final(d: Diagram, engine: str) -> float:
    return float(simulate(d, 1.0, 0.01, engine=engine, record=["i.y"])["i.y"][-1])


def _both(d: Diagram) -> tuple[float, float]:
    """Compiled and interpreted results; the engines do the same operations, so they are bitwise equal."""
    c, i = _final(d, "compiled"), _final(d, "interpreted")
    assert c == i
    return c, i


@pytest.fixture
def restore():
    saved = GAIN.copy(), SCALE.copy(), LUT.copy()
    yield
    GAIN[:], SCALE[:], LUT[:] = saved


def test_a_mutated_global_array_is_seen_by_the_compiled_engine(restore):
    d = _integrated(_reads_array)
    key = compiler._prepare(d)[2]
    assert _both(d)[0] == pytest.approx(2.0, abs=1e-12)  # 100 steps of RK4 on a constant: rounding only
    assert compiler._prepare(d)[2] == key  # the same values: the same key
    GAIN[0] = 3.0
    assert compiler._prepare(d)[2] != key  # the value is part of the key
    assert _both(d)[0] == pytest.approx(3.0, abs=1e-12)  # was 2.0: numba's frozen copy of GAIN
    GAIN[0] = 2.0  # back: the first loop's values again
    assert compiler._prepare(d)[2] == key and _both(d)[0] == pytest.approx(2.0, abs=1e-12)


def test_a_helper_called_by_global_name_is_compiled_anew(restore):
    d = _integrated(_calls_helper)
    assert _both(d)[0] == pytest.approx(10.0, abs=1e-12)
    SCALE[0] = -4.0  # read inside the register_jitable helper, whose compiled copy numba keeps
    assert _both(d)[0] == pytest.approx(-4.0, abs=1e-12)


def test_a_helper_compiled_for_one_kernel_is_not_reused_stale_by_another(restore):
    assert _both(_integrated(_calls_helper))[0] == pytest.approx(10.0, abs=1e-12)  # _scaled compiled, SCALE = 10
    SCALE[0] = -4.0
    # a kernel never compiled before still reaches numba's compiled _scaled, frozen with 10
    assert _both(_integrated(_also_calls_helper))[0] == pytest.approx(-3.0, abs=1e-12)
    # _gained is compiled for the first time within a fresh copy of a kernel: its values are recorded too
    assert _both(_integrated(_calls_both))[0] == pytest.approx(-2.0, abs=1e-12)
    GAIN[0] = 3.0
    assert _both(_integrated(_calls_both))[0] == pytest.approx(-1.0, abs=1e-12)


def test_a_changed_global_below_a_numba_dispatcher_is_refused(restore, monkeypatch):
    d = _integrated(_calls_a_dispatcher)
    assert _both(d)[0] == pytest.approx(1.5, abs=1e-12)
    LUT[0] = 2.5  # _lut keeps 1.5, for the interpreted engine's Python calls as well: no copy can agree
    with pytest.raises(compiler.NotCompilableError, match=r"'f' \(Function\) calls .*_lut, compiled earlier"):
        compiler.compile_diagram(d)
    monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "cold", 0.0)
    monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "warm", 0.0)
    with pytest.warns(EngineFallbackWarning, match=r"_lut"):
        assert simulate(d, 1.0, 0.01, record=["i.y"]).info["engine"] == "interpreted"


def _factory(k: float):
    gain = np.array([k])

    def f(t, u, p, y):
        y[0] = gain[0] * u[0]

    return f, gain


def test_a_mutated_closure_cell_is_seen(restore):
    fn, gain = _factory(5.0)
    d = _integrated(fn)
    assert _both(d)[0] == pytest.approx(5.0, abs=1e-12)
    gain[0] = 7.0
    assert _both(d)[0] == pytest.approx(7.0, abs=1e-12)


CFG = types.SimpleNamespace(k=2.0)


def _reads_an_object(t, u, p, y):
    y[0] = CFG.k * u[0]


def test_a_global_that_cannot_be_fingerprinted_is_refused_by_name(monkeypatch):
    d = _integrated(_reads_an_object)
    with pytest.raises(compiler.NotCompilableError, match=r"block\(s\) 'f' \(Function\) reads global 'CFG'") as info:
        compiler.compile_diagram(d)
    assert info.value.blocks == ["f"]
    assert compiler.status(d) == "python"
    monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "warm", 0.0)  # any run counts as long
    with pytest.warns(EngineFallbackWarning, match=r"'f' \(Function\) reads global 'CFG'"):
        res = simulate(d, 1.0, 0.01, record=["i.y"])
    assert res.info["engine"] == "interpreted" and res["i.y"][-1] == pytest.approx(2.0, abs=1e-12)


@pytest.fixture
def temp_modules(tmp_path, monkeypatch):
    """A package-less config module and a user module reading ``cfg.K`` and ``helpers.scale``, importable."""
    tag = uuid.uuid4().hex[:8]
    names = {"cfg": f"levitas_cfg_{tag}", "user": f"levitas_user_{tag}", "helpers": f"levitas_helpers_{tag}"}
    (tmp_path / f"{names['cfg']}.py").write_text("K = 2.0\n")
    (tmp_path / f"{names['helpers']}.py").write_text(
        textwrap.dedent("""
        import numpy as np
        from numba.extending import register_jitable

        TABLE = np.array([4.0])


        @register_jitable
        def scale(v):
            return TABLE[0] * v
        """)
    )
    (tmp_path / f"{names['user']}.py").write_text(
        textwrap.dedent(f"""
        import {names["cfg"]} as cfg
        import {names["helpers"]} as helpers


        def reads_cfg(t, u, p, y):
            y[0] = cfg.K * u[0]


        def calls_module_helper(t, u, p, y):
            y[0] = helpers.scale(u[0])
        """)
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path, names
    for n in names.values():
        sys.modules.pop(n, None)


def test_a_module_attribute_is_part_of_the_key_in_process(temp_modules):
    _, names = temp_modules
    user = importlib.import_module(names["user"])
    cfg = importlib.import_module(names["cfg"])
    d = _integrated(user.reads_cfg)
    assert _both(d)[0] == pytest.approx(2.0, abs=1e-12)
    cfg.K = 3.0
    assert _both(d)[0] == pytest.approx(3.0, abs=1e-12)


def test_a_changed_helper_reached_through_a_module_is_refused_and_auto_falls_back(temp_modules, monkeypatch):
    _, names = temp_modules
    user = importlib.import_module(names["user"])
    helpers = importlib.import_module(names["helpers"])
    d = _integrated(user.calls_module_helper)
    assert _both(d)[0] == pytest.approx(4.0, abs=1e-12)
    helpers.TABLE[0] = 6.0  # numba keeps helpers.scale compiled with 4.0, and the module cannot be swapped
    with pytest.raises(compiler.NotCompilableError, match=r"block\(s\) 'f' \(Function\) calls .*helpers\.scale"):
        compiler.compile_diagram(d)
    monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "cold", 0.0)
    monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "warm", 0.0)
    with pytest.warns(EngineFallbackWarning, match=r"'f' \(Function\)"):
        res = simulate(d, 1.0, 0.01, record=["i.y"])
    assert res.info["engine"] == "interpreted" and res["i.y"][-1] == pytest.approx(6.0, abs=1e-12)


CHILD = """
import json, sys, warnings
sys.path[:0] = [{root!r}, {mods!r}]
from blocks import Constant, Function, Integrator
from systems import Diagram, compiler, simulate
import importlib; simulate_mod = importlib.import_module("systems.simulate")
from {user} import reads_cfg

d = Diagram()
d.add("c", Constant(1.0))
d.add("f", Function(reads_cfg))
d.add("i", Integrator())
d.connect("c.y", "f.u")
d.connect("f.y", "i.u")
before = compiler.status(d)
simulate_mod.AUTO_THRESHOLDS.update(warm=0.0, cold={cold})  # auto compiles when warm (and, first, when cold)
with warnings.catch_warnings():
    warnings.simplefilter("error")
    auto = simulate(d, 100.0, 0.01, record=["i.y"])
interp = simulate(d, 100.0, 0.01, record=["i.y"], engine="interpreted")
print(json.dumps({{"before": before, "auto": float(auto["i.y"][-1]), "engine": auto.info["engine"],
                  "interpreted": float(interp["i.y"][-1])}}))
"""


def test_an_edited_module_attribute_is_not_served_from_the_disk_cache(temp_modules, tmp_path):
    mods, names = temp_modules
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, **{compiler.CACHE_ENV: str(tmp_path / "cache")})
    env.pop("NUMBA_CACHE_DIR", None)

    def child(cold: float) -> dict:
        script = tmp_path / "child.py"
        script.write_text(textwrap.dedent(CHILD.format(root=root, mods=str(mods), user=names["user"], cold=cold)))
        out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout.strip().splitlines()[-1])

    first = child(cold=0.0)  # compiles with K = 2 and caches the loop on disk
    assert first["before"] == "cold" and first["engine"] == "compiled"
    # 10^4 RK4 steps of a constant: exact up to the rounding of 10^4 additions (~1e-10)
    assert first["auto"] == pytest.approx(200.0, abs=1e-6) and first["auto"] == first["interpreted"]
    (mods / f"{names['cfg']}.py").write_text("K = 3.0\n")
    second = child(cold=1e9)  # auto would load a warm loop, but must not compile a cold one
    # before: "warm", the loop of K = 2 loaded from disk, 200 where the interpreted engine gave 300
    assert second["before"] == "cold" and second["engine"] == "interpreted"
    assert second["auto"] == pytest.approx(300.0, abs=1e-6) and second["interpreted"] == second["auto"]


def test_values_read_by_library_kernels_need_no_refusal():
    """Every kernel of blocks/ reads only what the key can cover (numbers, arrays, functions, modules)."""
    import inspect
    import pkgutil

    import blocks
    from blocks import Block

    classes = set()
    for info in pkgutil.walk_packages(blocks.__path__, prefix="blocks."):
        mod = importlib.import_module(info.name)
        classes |= {c for _, c in inspect.getmembers(mod, inspect.isclass) if issubclass(c, Block)}
    kernels = [
        c.__dict__[k].__func__
        for c in classes
        for k in ("output", "derivative", "update", "guard")
        if isinstance(c.__dict__.get(k), staticmethod)
    ]
    assert len(kernels) > 40
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for fn in kernels:
            assert compiler._graph(fn)[fn].digest
