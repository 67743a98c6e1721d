"""Python-only discrete blocks inside compiled runs: the loop returns to Python at their sample hits.

The compiled run must be the interpreted one bit for bit (``docs/compiler.md``,
"Python-only blocks"): a generic diagram with custom Python-only blocks (with
and without feedthrough, with a guard, beside compiled discrete blocks of
other periods and a delay), and the filterpy EKF loop.
"""

from __future__ import annotations

import importlib
import math
import warnings

import numpy as np
import pytest

from blocks import Block, Constant, Delay, Gain, LowPass, Sine, Sum, ZeroOrderHold
from systems import Diagram, SimulationError, compiler
from systems.simulate import EngineFallbackWarning, simulate

DT = 1e-3
simulate_mod = importlib.import_module("systems.simulate")  # the package re-exports the function under that name


class PyFilter(Block):
    """A Python-only discrete first-order filter on Python floats (``math.fsum``), with an optional guard.

    Output ``y = x[0] + d * u`` (feedthrough when ``d`` is given), ``x`` the
    filter state and a count of updates; the guard fires once ``|x[0]|``
    exceeds ``limit``.
    """

    python_only = True

    def __init__(self, period: float, d: float | None = None, limit: float | None = None) -> None:
        super().__init__(
            inputs={"u": 1},
            outputs={"y": 1, "n": 1},
            state="discrete",
            x0=[0.25, 0.0],
            sample_period=period,
            feedthrough=d is not None,
            guard_messages={1: "filter state out of range"},
        )
        self.d, self.limit = (d or 0.0), limit
        self.log = []  # Python state: the times of its updates
        if limit is None:
            self.guard = None

    def output(self, t, x, u, p, y):
        y[0] = math.fsum([x[0], self.d * float(u[0])])
        y[1] = x[1]

    def update(self, t, x, u, p, xn):
        self.log.append(t)
        xn[0] = math.fsum([0.7 * x[0], 0.3 * float(u[0]), 0.01 * math.sin(t)])
        xn[1] = x[1] + 1.0

    def guard(self, t, x, u, p):
        return 1.0 if abs(x[0]) > self.limit else 0.0


def _diagram(fed: bool = True, limit: float | None = None, gain: float = -0.5) -> Diagram:
    """A loop: sine + feedback -> low-pass -> Python filter -> gain -> feedback; a ZOH and a delay beside."""
    d = Diagram()
    d.add("src", Sine(1.0, 3.0))
    d.add("sum", Sum("++"))
    d.add("lp", LowPass(40.0))
    d.add("py", PyFilter(5 * DT, d=0.2 if fed else None, limit=limit))
    d.add("k", Gain(gain))
    d.add("zoh", ZeroOrderHold(3 * DT))
    d.add("del", Delay(4 * DT))
    d.add("py2", PyFilter(2 * DT))
    d.add("c", Constant(0.5))
    d.add("out", Sum("+++"))
    d.connect("src.y", "sum.u1")
    d.connect("k.y", "sum.u2")
    d.connect("sum.y", "lp.u")
    d.connect("lp.y", "py.u")
    d.connect("py.y", "k.u")
    d.connect("py.y", "zoh.u")
    d.connect("zoh.y", "del.u")
    d.connect("del.y", "py2.u")
    d.connect("py2.y", "out.u1")
    d.connect("c.y", "out.u2")
    d.connect("py.n", "out.u3")
    return d


def _both(d: Diagram, t_final: float, method: str = "rk4", **kw):
    a = simulate(d, t_final, DT, method=method, engine="interpreted", **kw)
    b = simulate(d, t_final, DT, method=method, engine="compiled", **kw)
    return a, b


def _equal(a, b) -> None:
    assert a.signals == b.signals and len(a) == len(b)
    np.testing.assert_array_equal(a.t, b.t)
    for name in a.signals:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.parametrize("fed", [True, False])
@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_python_discrete_blocks_compiled_are_bitwise_interpreted(cache_dir, fed, method):
    d = _diagram(fed)
    a, b = _both(d, 0.2, method)
    assert a.info["engine"] == "interpreted" and b.info["engine"] == "compiled"
    _equal(a, b)
    assert b["py.n"][-1] == 40  # updates at t = 0, 5 dt, ..., 195 dt: held one sample late
    assert np.ptp(b["py.y"]) > 0.05  # the loop moves


def test_record_every_and_progress_spans_are_bitwise(cache_dir):
    d = _diagram()
    a, b = _both(d, 0.3, record=["py.y", "out.y", "lp.y"], record_every=3)
    _equal(a, b)
    c = simulate(d, 0.3, DT, engine="compiled", record=["py.y", "out.y", "lp.y"], record_every=3, progress=True)
    _equal(a, c)


def test_the_python_kernels_run_once_per_hit(cache_dir):
    d = _diagram()
    simulate(d, 0.05, DT, engine="compiled")
    logs = [blk.log for blk in _python_blocks(d)]
    assert [len(log) for log in logs] == [10, 25]  # steps 0 .. 49 with hits every 5 and 2 (none at the last)
    np.testing.assert_allclose(logs[0], np.arange(10) * 5 * DT, rtol=0, atol=1e-15)


def _python_blocks(d: Diagram) -> list:
    from systems.schedule import Schedule

    return [leaf.block for leaf in Schedule.build(d).leaves if getattr(leaf.block, "python_only", False)]


@pytest.mark.slow  # two cold compiles
def test_a_python_guard_stops_both_engines_alike(cache_dir):
    d = _diagram(limit=0.3, gain=3.0)  # positive feedback: the filter state grows until its guard fires
    errs = []
    for engine in ("interpreted", "compiled"):
        with pytest.raises(SimulationError) as info:
            simulate(d, 2.0, DT, engine=engine)
        errs.append(info.value)
    a, b = errs
    assert "filter state out of range" in str(a)
    assert str(a) == str(b) and (a.t, a.block) == (b.t, b.block) == (a.t, "py")
    _equal(a.result, b.result)


def test_advance_is_bitwise(cache_dir):
    from systems.interpreted import advance
    from systems.runtime import EngineState, Plan
    from systems.schedule import Schedule

    sched = Schedule.build(_diagram())
    plan = Plan(sched, DT, "rk4", [], 1)
    P = sched.initial_params()
    s0 = EngineState.initial(plan)
    a = advance(plan, P, s0, 37)
    cd = compiler.compile_diagram(sched)
    b = cd.advance(plan, P, s0, 37)
    assert a.k == b.k == 37
    for f in ("xc", "xd", "sig", "xn"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


class PyUnheld(PyFilter):
    """Python-only and discrete, but its output is recomputed at every stage: not run between hits."""

    def __init__(self) -> None:
        Block.__init__(
            self,
            inputs={"u": 1},
            outputs={"y": 1, "n": 1},
            state="discrete",
            x0=[0.0, 0.0],
            sample_period=DT,
            feedthrough=False,
            hold_output=False,
        )
        self.d, self.limit, self.log, self.guard = 0.0, None, [], None


def test_continuous_or_unheld_python_blocks_still_fall_back(cache_dir, monkeypatch):
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("py", PyUnheld())
    d.connect("c.y", "py.u")
    with pytest.raises(compiler.NotCompilableError, match=r"'py' \(PyUnheld\).*not discrete with held outputs"):
        compiler.compile_diagram(d)
    assert compiler.status(d) == "python"
    monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "warm", 0.0)
    with pytest.warns(EngineFallbackWarning, match=r"'py' \(PyUnheld\)"):
        res = simulate(d, 0.01, DT)
    assert res.info["engine"] == "interpreted"


def test_auto_compiles_a_diagram_whose_python_blocks_are_discrete(cache_dir, monkeypatch):
    d = _diagram()
    assert compiler.status(d) in ("hot", "warm", "cold")
    for state in ("hot", "warm", "cold"):
        monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, state, 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", EngineFallbackWarning)
        res = simulate(d, 0.02, DT)
    assert res.info["engine"] == "compiled"


@pytest.mark.slow  # a cold compile of the paper's sensorless loop: about 6 s
def test_the_ekf_loop_compiled_is_bitwise_interpreted(cache_dir):
    from systems.maglev.kalman_loop import kalman_loop  # only here: the generic tests above import no maglev code

    loop = kalman_loop("ekf", noise=0.003, seed=3, noise_period=1e-4)
    kw = dict(record_every=5)
    a = loop.run(0.03, 1e-4, engine="interpreted", **kw)
    b = loop.run(0.03, 1e-4, engine="compiled", **kw)
    assert b.info["engine"] == "compiled"
    _equal(a, b)
    assert np.ptp(b["obs.kf.q_hat"]) > 0  # the filter moved


def test_auto_weighs_the_compile_and_the_python_hits(monkeypatch):
    from systems.schedule import Schedule

    sched = Schedule.build(_diagram())
    n = 1000 * 4  # 1000 rk4 steps
    interp, comp = simulate_mod.estimated_times(sched, n, "cold", python_hits=200)
    leaves = len(sched.leaves)
    assert interp == pytest.approx(n * leaves * simulate_mod.INTERPRETED_CALL_COST, rel=1e-12)
    expected = simulate_mod.AUTO_THRESHOLDS["cold"] + n * leaves * simulate_mod.COMPILED_CALL_COST
    assert comp == pytest.approx(expected + 200 * simulate_mod.PYTHON_HIT_COST, rel=1e-12)
    # a loaded loop: only the runs differ, and the hits tip a run whose Python blocks sample at every step
    monkeypatch.setitem(simulate_mod.AUTO_THRESHOLDS, "hot", 0.0)
    interp, comp = simulate_mod.estimated_times(sched, n, "hot", python_hits=0)
    assert comp < interp
    many = round(interp / simulate_mod.PYTHON_HIT_COST) + 1
    interp, comp = simulate_mod.estimated_times(sched, n, "hot", python_hits=many)
    assert comp > interp
    assert simulate_mod.estimated_times(sched, n, "python")[1] >= simulate_mod.AUTO_THRESHOLDS["warm"]


def test_a_batch_in_threads_runs_each_python_block_run_as_simulate(cache_dir):
    from systems.batch import simulate_batch

    d = _diagram(fed=False)
    gains = [-0.5, -0.2, 0.1]
    runs = simulate_batch(d, 0.05, DT, params={"k.k": gains}, threads=2, record=["py.y", "out.y"])
    for g, res in zip(gains, runs):
        ref = simulate(d, 0.05, DT, params={"k.k": g}, engine="interpreted", record=["py.y", "out.y"])
        assert res.info["engine"] == "compiled"
        np.testing.assert_array_equal(res["py.y"], ref["py.y"])
        np.testing.assert_array_equal(res["out.y"], ref["out.y"])


def test_the_cache_key_reads_each_kernel_source_as_inspect_does():
    import inspect

    import blocks

    kernels = [_diagram, PyFilter.output, PyUnheld.__init__, lambda t: t]  # a function, methods, a lambda
    for name in blocks.__all__:
        cls = getattr(blocks, name)
        if isinstance(cls, type) and issubclass(cls, Block):
            kernels += [f for k in ("output", "derivative", "update", "guard") if callable(f := vars(cls).get(k))]
            kernels += [
                f.__func__ for k in ("output", "derivative", "update") if hasattr(f := vars(cls).get(k), "__func__")
            ]
    assert len(kernels) > 40
    for fn in kernels:
        fn = getattr(fn, "__wrapped__", fn)
        assert compiler.source_text(fn.__code__) == inspect.getsource(fn), fn.__qualname__


class PyBreaks(PyFilter):
    """A PyFilter whose update turns its state into NaN from t = 20 ms on."""

    def update(self, t, x, u, p, xn):
        super().update(t, x, u, p, xn)
        if t >= 0.02:
            xn[0] = math.nan


@pytest.mark.slow  # two cold compiles
def test_a_nan_from_a_python_block_stops_both_engines_alike(cache_dir):
    d = _diagram()
    d.blocks["py"] = PyBreaks(5 * DT, d=0.2)  # the same ports: the diagram's wiring holds
    errs = []
    for engine in ("interpreted", "compiled"):
        with pytest.raises(SimulationError) as info:
            simulate(d, 0.1, DT, engine=engine)
        errs.append(info.value)
    a, b = errs
    assert str(a) == str(b) and (a.t, a.block, a.port) == (b.t, b.block, b.port)
    assert a.t == pytest.approx(0.021, abs=1e-12)  # the state after the update at 20 ms, seen at the next step
    _equal(a.result, b.result)
