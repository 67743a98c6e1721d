"""The compiled engine replays the interpreted one: values, errors, partial results, caching and refusals.

Compiling costs seconds, so one rich diagram (multi-rate, delays, noise,
nesting, a guard, a divergence) is compiled once per module and every method,
parameter set and error is run through that one loop: parameters, ``dt`` and
the method are data, so none of them recompiles (which is itself asserted).
"""

from __future__ import annotations

import importlib
import math
import os
import subprocess
import sys
import textwrap
import warnings

import control
import numpy as np
import pytest

from blocks import (
    LTI,
    WZOH,
    Block,
    Constant,
    Delay,
    DiscreteLTI,
    Function,
    Gain,
    GaussianNoise,
    Integrator,
    LowPass,
    Pulse,
    Sine,
    Step,
    Sum,
    UniformNoise,
    ZeroOrderHold,
)
from systems import Diagram, SimulationError, compiler
from systems.simulate import EngineFallbackWarning, simulate

simulate_mod = importlib.import_module("systems.simulate")  # the package re-exports the function under that name


pytestmark = pytest.mark.usefixtures("cache_dir")  # tests/systems/conftest.py: a fresh disk cache


def _shape(t, u, p, y):
    y[0] = p[0] * math.tanh(u[0]) + u[1] * u[1]


class Wall(Block):
    """Passes ``u`` through; stops the run once ``u`` exceeds ``limit`` (the ball-at-magnet stop)."""

    def __init__(self, limit: float) -> None:
        super().__init__(inputs={"u": 1}, outputs={"y": 1}, params={"limit": limit}, guard_messages={1: "hit the wall"})

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = u[0]

    @staticmethod
    def guard(t, x, u, p):
        return 1.0 if u[0] > p[0] else 0.0


class SampledNoisySensor(Block):
    """An unheld discrete block: held noise added to a continuous signal at every stage."""

    def __init__(self, period: float) -> None:
        super().__init__(
            inputs={"u": 1}, outputs={"y": 1}, params={"amp": 0.01, "seed": 5.0}, state="discrete", x0=[0.0],
            sample_period=period, hold_output=False,
        )  # fmt: skip

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = u[0] + p[0] * math.sin(17.0 * x[0] + p[1])

    @staticmethod
    def update(t, x, u, p, xn):
        xn[0] = x[0] + 1.0


def rich_diagram() -> Diagram:
    """Every engine feature: two sample rates, an unheld sensor, delays, noise, nesting, a guard, an unstable loop."""
    inner = Diagram()
    inner.add("lp", LowPass(20.0))
    inner.add("f", Function(_shape, inputs=2, params={"c": 0.7}))
    inner.add("dl", Delay(0.01))
    inner.add("w", WZOH(0.02))
    inner.connect("lp.y", "f.u1")
    inner.connect("f.y", "dl.u", "w.u")
    inner.expose_input("u", "lp.u")
    inner.expose_input("v", "f.u2")
    inner.expose_output("late", "dl.y")
    inner.expose_output("avg", "w.y")

    d = Diagram()
    d.add("src", Sine(1.0, 3.0, phase=0.2))
    d.add("pulse", Pulse(0.0, 0.5, period=0.05, duty=0.3))
    d.add("gn", GaussianNoise(0.1, sample_period=0.01, seed=3))
    d.add("un", UniformNoise(-0.2, 0.2, seed=9))  # one sample per step
    d.add("sum", Sum("++-"))
    d.add("sub", inner)
    d.add("zoh", ZeroOrderHold(0.005))
    d.add("dlti", DiscreteLTI(control.tf([0.5], [1.0, -0.5], 0.01), 0.01))
    d.add("lti", LTI(control.tf([1.0, 2.0], [1.0, 3.0, 2.0])))  # two states: matmul in the interpreted kernel
    d.add("sens", SampledNoisySensor(0.002))
    d.add("wall", Wall(1e6))
    d.add("kg", Gain(-1.0))  # kg.k > 0 makes kg-ig an exponential blow-up
    d.add("ig", Integrator(0.1))
    d.add("mix", Sum("++"))
    d.connect("src.y", "sum.u1")
    d.connect("gn.y", "sum.u2")
    d.connect("pulse.y", "sum.u3")
    d.connect("sum.y", "sub.u")
    d.connect("un.y", "sub.v")
    d.connect("sub.late", "zoh.u")
    d.connect("zoh.y", "dlti.u")
    d.connect("sub.avg", "lti.u")
    d.connect("lti.y", "sens.u")
    d.connect("ig.y", "kg.u")
    d.connect("kg.y", "ig.u")
    d.connect("sens.y", "mix.u1")
    d.connect("dlti.y", "mix.u2")
    d.connect("mix.y", "wall.u")
    return d


DT = 1e-3


@pytest.fixture(scope="module")
def rich():
    d = rich_diagram()
    return d, compiler.compile_diagram(d)


def assert_same(ri, rc, matmul=("lti.y", "sens.y", "mix.y", "wall.y")):
    """Bitwise, except downstream of the two-state LTI whose interpreted kernel uses BLAS for ``@``."""
    assert ri.signals == rc.signals
    np.testing.assert_array_equal(ri.t, rc.t)
    for name in ri.signals:
        if name in matmul:
            # BLAS may fuse or reorder the 2-term dot product: a few ulps, far below 1e-12 relative
            np.testing.assert_allclose(rc[name], ri[name], rtol=1e-12, atol=1e-300, err_msg=name)
        else:
            np.testing.assert_array_equal(rc[name], ri[name], err_msg=name)


@pytest.mark.parametrize("method", ["euler", "heun", "rk4"])
def test_compiled_equals_interpreted(rich, method):
    d, cd = rich
    ri = simulate(d, 0.3, DT, method=method, engine="interpreted")
    rc = simulate(d, 0.3, DT, method=method, engine="compiled")
    assert rc.info["engine"] == "compiled" and ri.info["engine"] == "interpreted"
    assert_same(ri, rc)
    # the features are exercised: noise varies, the delay starts at its initial value, the zoh holds
    assert np.ptp(rc["gn.y"]) > 0 and np.all(rc["sub.dl.y"][:10] == 0.0) and np.ptp(rc["sub.dl.y"]) > 0
    assert np.any(rc["zoh.y"][1:] == rc["zoh.y"][:-1])


def test_record_every_aliases_and_progress(rich):
    d, cd = rich
    kw = dict(record=["sub.late", "lti.y", "ig.y"], record_every=7, params={"sub.f.c": 1.3})
    ri = simulate(d, 0.2, DT, engine="interpreted", **kw)
    rc = cd.simulate(0.2, DT, progress=True, **kw)
    assert len(rc) == 200 // 7 + 1
    assert_same(ri, rc)
    np.testing.assert_array_equal(rc["sub.late"], ri["sub.dl.y"])


def test_parameters_dt_and_method_do_not_recompile(rich):
    d, cd = rich
    cd.simulate(0.05, DT)
    sigs = list(cd.step.signatures)
    a = cd.simulate(0.05, DT, params={"sub.lp.a": 5.0}, record=["sub.lp.y"])
    b = cd.simulate(0.05, DT, params={"sub.lp.a": 50.0}, record=["sub.lp.y"])
    cd.simulate(0.04, DT / 2, method="heun")
    assert not np.array_equal(a["sub.lp.y"], b["sub.lp.y"])  # the parameter took effect
    assert cd.step.signatures == sigs and len(sigs) == 1
    # a new diagram of the same structure with other values shares the loaded module
    d2 = rich_diagram()
    d2.blocks["kg"] = Gain(-3.0)
    cd2 = compiler.compile_diagram(d2)
    assert cd2.key == cd.key and cd2.module is cd.module
    np.testing.assert_array_equal(
        cd2.simulate(0.05, DT, record=["ig.y"])["ig.y"],
        simulate(d2, 0.05, DT, record=["ig.y"], engine="interpreted")["ig.y"],
    )


def test_structure_key_tracks_kernels_not_values():
    def fn_a(t, u, p, y):
        y[0] = u[0] + p[0]

    def fn_b(t, u, p, y):
        y[0] = u[0] - p[0]

    def key(block):
        return compiler._prepare(block)[2]

    assert key(Function(fn_a, params={"c": 1.0})) == key(Function(fn_a, params={"c": 2.0}))
    assert key(Function(fn_a, params={"c": 1.0})) != key(Function(fn_b, params={"c": 1.0}))
    assert key(Gain(1.0)) == key(Gain(-4.0)) != key(Gain(1.0, size=2))


@pytest.mark.filterwarnings("error::RuntimeWarning")  # the overflow is in the error, not printed
def test_divergence_matches(rich):
    d, cd = rich
    params = {"kg.k": 3000.0}  # ig grows as e^{3000 t}: inf near t = 0.24 s
    errs = []
    for engine in ("interpreted", "compiled"):
        with pytest.raises(SimulationError) as info:
            simulate(d, 0.5, DT, params=params, engine=engine)
        errs.append(info.value)
    ei, ec = errs
    assert str(ec) == str(ei) and "diverged" in str(ec)
    assert (ec.t, ec.block, ec.port) == (ei.t, ei.block, ei.port) and 0.1 < ec.t < 0.5
    assert ec.result.info["engine"] == "compiled"
    assert len(ec.result) == len(ei.result) > 0
    assert_same(ei.result, ec.result)


def test_guard_matches(rich):
    d, cd = rich
    params = {"wall.limit": 0.12}
    errs = []
    for engine in ("interpreted", "compiled"):
        with pytest.raises(SimulationError) as info:
            simulate(d, 0.5, DT, params=params, engine=engine)
        errs.append(info.value)
    ei, ec = errs
    assert str(ec) == str(ei) and "hit the wall" in str(ec) and ec.block == "wall"
    assert ec.t == ei.t and len(ec.result) == len(ei.result)
    assert_same(ei.result, ec.result)


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize("engine", ["interpreted", "compiled"])
def test_a_progress_bar_changes_no_sample_and_no_stop(rich, engine):
    # with a bar, both engines run the steps in about 200 spans (runtime.spans), their state and the
    # count of recorded samples carried from span to span; a stop in a late span is the same stop
    d, cd = rich
    kw = dict(record=["sub.late", "ig.y", "sens.y", "dlti.y"], record_every=7, engine=engine)
    assert_same(simulate(d, 0.5, DT, **kw), simulate(d, 0.5, DT, progress=True, **kw), matmul=())
    for params in ({"kg.k": 3000.0}, {"wall.limit": 0.12}):  # a divergence, a guard
        errs = []
        for progress in (False, True):
            with pytest.raises(SimulationError) as info:
                simulate(d, 0.5, DT, params=params, progress=progress, **kw)
            errs.append(info.value)
        quiet, shown = errs
        assert str(shown) == str(quiet) and (shown.t, shown.block, shown.port) == (quiet.t, quiet.block, quiet.port)
        assert shown.t > 0.05 and len(shown.result) == len(quiet.result) > 5  # steps 64 and 252: spans 33 and 127
        assert_same(quiet.result, shown.result, matmul=())


class PyGain(Gain):
    """A block that insists on Python (as the filterpy Kalman filters do)."""

    python_only = True


def _py_diagram() -> Diagram:
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("kf", PyGain(2.0))
    d.connect("c.y", "kf.u")
    return d


def test_python_only_is_refused_by_compiled():
    d = _py_diagram()
    with pytest.raises(compiler.NotCompilableError, match=r"'kf' \(PyGain\).*Python-only") as info:
        simulate(d, 0.01, DT, engine="compiled")
    assert info.value.blocks == ["kf"]
    assert compiler.status(d) == "python"


def test_auto_falls_back_for_python_only(monkeypatch):
    d = _py_diagram()
    monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "warm", 0.0)  # any run counts as long
    with pytest.warns(EngineFallbackWarning, match=r"'kf' \(PyGain\)"):
        res = simulate(d, 0.01, DT)
    assert res.info["engine"] == "interpreted"
    np.testing.assert_array_equal(res["kf.y"], 2.0)


def _unsupported(t, u, p, y):
    y[0] = float(sys.getrefcount(u))  # a CPython call: numba cannot type it


def test_kernel_numba_rejects(monkeypatch):
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("odd", Function(_unsupported))
    d.connect("c.y", "odd.u")
    with pytest.raises(compiler.NotCompilableError, match=r"'odd' \(Function\)") as info:
        compiler.compile_diagram(d)
    assert info.value.blocks == ["odd"]
    monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "cold", 0.0)
    monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "warm", 0.0)
    with pytest.warns(EngineFallbackWarning, match="odd"):
        res = simulate(d, 0.003, DT)
    assert res.info["engine"] == "interpreted"


def test_auto_chooses_by_length(rich, monkeypatch):
    d, cd = rich  # compiled in this process: "hot"
    assert compiler.status(d) == "hot"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        short = simulate(d, 0.002, DT)
        monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "hot", 0.0)
        long = simulate(d, 0.002, DT)
    assert short.info["engine"] == "interpreted" and long.info["engine"] == "compiled"
    assert_same(short, long)


CHILD = """
import json, sys
sys.path.insert(0, {root!r})
from blocks import Constant, Gain, LowPass
from systems import Diagram, compiler

d = Diagram()
d.add("c", Constant(1.0))
d.add("g", Gain({gain}))
d.add("lp", LowPass(3.0))
d.connect("c.y", "g.u")
d.connect("g.y", "lp.u")
before = compiler.status(d)
cd = compiler.compile_diagram(d)
y = cd.simulate(1.0, 0.01)["lp.y"][-1]
stats = cd.step.stats
print(json.dumps({{"before": before, "hits": sum(stats.cache_hits.values()),
                  "misses": sum(stats.cache_misses.values()), "y": y, "file": str(cd.path)}}))
"""


@pytest.mark.slow  # compiles in two fresh processes
def test_disk_cache_is_reused_across_processes(tmp_path):
    import json

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, **{compiler.CACHE_ENV: str(tmp_path)})
    env.pop("NUMBA_CACHE_DIR", None)

    def child(gain):
        script = tmp_path / f"child_{gain}.py"
        script.write_text(textwrap.dedent(CHILD.format(root=root, gain=gain)))
        out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    first = child(2.0)
    second = child(5.0)  # another gain: same structure, so the same cached loop
    assert first["before"] == "cold" and first["misses"] == 1 and first["hits"] == 0
    assert second["before"] == "warm" and second["hits"] == 1 and second["misses"] == 0
    assert second["file"] == first["file"]
    # the gain is data: y -> gain (1 - e^{-3 t}) at t = 1 s, within RK4's error at dt = 0.01 (~1e-9)
    assert abs(second["y"] - 5.0 * (1 - math.exp(-3.0))) < 1e-8
    assert abs(first["y"] - 2.0 * (1 - math.exp(-3.0))) < 1e-8


@pytest.mark.slow  # compiles the paper's plant loop
def test_ball_at_magnet_stop_matches():
    from blocks.maglev import SIMULATION_PARAMS, LevitatedBall

    d = Diagram()
    d.add("v", Constant(3.0))  # above the holding voltage: the flux grows and pulls the ball up
    d.add("ball", LevitatedBall(SIMULATION_PARAMS))
    d.connect("v.y", "ball.u")
    errs = []
    for engine in ("interpreted", "compiled"):
        with pytest.raises(SimulationError) as info:
            simulate(d, 2.0, 1e-3, engine=engine)
        errs.append(info.value)
    ei, ec = errs
    assert str(ec) == str(ei) and "magnet" in str(ec) and ec.block == "ball"
    assert ec.t == ei.t and 0.0 < ec.t < 2.0
    assert_same(ei.result, ec.result)


class TwoOut(Block):
    """Two outputs of one kernel, ``a = sin(w t) + u`` and ``b = cos(w t) u``: the diagram reads only ``a``."""

    def __init__(self) -> None:
        super().__init__(inputs={"u": 1}, outputs={"a": 1, "b": 1}, params={"w": 7.0})

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = math.sin(p[0] * t) + u[0]
        y[1] = math.cos(p[0] * t) * u[0]


def _recip(t, u, p, y):
    y[0] = 1.0 / u[0]


def _pruned_diagram() -> Diagram:
    d = Diagram()
    d.add("two", TwoOut())
    d.add("lp", LowPass(30.0))
    d.add("lone", Sine(1.0, 4.0))  # read by nobody
    d.add("step", Step(0.05, before=1.0, after=0.0))
    d.add("recip", Function(_recip))  # read by nobody, and inf from t = 0.05 s on
    d.connect("lp.y", "two.u")
    d.connect("two.a", "lp.u")
    d.connect("step.y", "recip.u")
    return d


@pytest.mark.slow  # compiles twice
def test_unread_outputs_are_skipped_after_stage_0(monkeypatch):
    from systems import Schedule, codegen

    d = _pruned_diagram()
    d.blocks["step"] = Step(10.0, before=1.0, after=0.0)  # no division by zero in this run
    src = codegen.generate(Schedule.build(d))
    assert src.pruned == {"two": [1], "lone": [0], "recip": [0]}
    runs = {}
    for prune in (True, False):
        if not prune:  # every signal counts as read: the loop of generator version 4
            monkeypatch.setattr(Schedule, "read_signals", lambda sched: set(range(sched.n_signals)))
        cd = compiler.compile_diagram(d)
        assert bool(cd.src.pruned) == prune
        runs[prune] = [simulate(d, 0.2, DT, engine=e) for e in ("interpreted", "compiled")] + [cd]
    (pi, pc, cd_p), (ui, uc, cd_u) = runs[True], runs[False]
    assert cd_p.key != cd_u.key
    for res in (pc, ui, uc):
        assert_same(pi, res, matmul=())
    # the pruned outputs are still computed at stage 0, where they are recorded and checked
    t = pc.t
    np.testing.assert_array_equal(pc["lone.y"], np.array([math.sin(2 * math.pi * 4.0 * tk) for tk in t]))
    lp = pc["lp.y"]
    np.testing.assert_array_equal(pc["two.b"], np.array([math.cos(7.0 * tk) for tk in t]) * lp)
    assert np.ptp(pc["two.b"]) > 0


@pytest.mark.filterwarnings("error::RuntimeWarning")  # the division is in the error, not printed
def test_division_by_zero_in_an_unread_output_diverges_alike():
    d = _pruned_diagram()
    errs = []
    for engine in ("interpreted", "compiled"):
        with pytest.raises(SimulationError) as info:  # not ZeroDivisionError: numba's error model is numpy's
            simulate(d, 0.2, DT, engine=engine, record=["lp.y"])
        errs.append(info.value)
    ei, ec = errs
    assert str(ec) == str(ei) and str(ec).endswith("diverged: a division by zero in block 'recip' (Function)")
    assert (ec.block, ec.port) == (ei.block, ei.port) == ("recip", "y") and ec.t == ei.t == pytest.approx(0.05)
    assert_same(ei.result, ec.result, matmul=())


def test_step_refuses_arrays_of_the_wrong_size(rich):
    from systems import codegen
    from systems.runtime import OK, Plan

    d, cd = rich
    plan = Plan(cd.sched, DT, "rk4", None, 1)
    data, arrays = cd.step_arguments(plan, cd.sched.initial_params(), 10)
    assert cd.step(0, 11, 0, data, arrays)[0] == OK
    data, arrays = cd.step_arguments(plan, cd.sched.initial_params(), 10)
    arrays = arrays._replace(sig=np.zeros(cd.sched.n_signals + 1))  # the views would no longer cover it
    assert cd.step(0, 11, 0, data, arrays)[0] == codegen.SHAPE


def _allocating(t, u, p, y):
    z = np.zeros(2)  # a temporary array: the compiled loop has no allocator (no reference counts)
    z[0] = u[0]
    y[0] = 2.0 * z[0]


def test_allocating_kernel_is_refused_by_name():
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("tmp", Function(_allocating))
    d.connect("c.y", "tmp.u")
    with pytest.raises(compiler.NotCompilableError, match=r"'tmp' \(Function\): the kernel allocates") as info:
        compiler.compile_diagram(d)
    assert info.value.blocks == ["tmp"]
    np.testing.assert_array_equal(simulate(d, 0.003, DT, engine="interpreted")["tmp.y"], 2.0)
