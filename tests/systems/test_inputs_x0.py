"""Runs from given initial states (``x0=``) and with exposed inputs fed from data (``inputs=``)."""

from __future__ import annotations

import control
import numpy as np
import pytest

from blocks import LTI, DiscreteLTI, Gain, Integrator, LowPass, Sum
from systems import Diagram, DiagramError, simulate, simulate_batch
from systems.schedule import Schedule
from systems.simulate import feed_inputs

pytestmark = pytest.mark.usefixtures("cache_dir")  # tests/systems/conftest.py: a fresh disk cache

ENGINES = ["interpreted", "compiled"]
# the compiled runs are slow (a compile each): the fast suite checks the interpreted engine and the bitwise test
BOTH = ["interpreted", pytest.param("compiled", marks=pytest.mark.slow)]


def _equal(a, b):
    assert a.signals == b.signals
    for name in a.signals:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def loop(x_int=0.0, x_vec=(0.0, 0.0), x_disc=(0.0,)) -> Diagram:
    """A continuous loop (a scalar and a vector integrator) and a discrete filter, each with a state."""
    d = Diagram()
    d.add("k", Gain(-2.0))
    d.add("i", Integrator(x_int))
    d.add("v", Integrator(list(x_vec)))
    d.add("c", Gain(-1.0, size=2))
    d.add("z", DiscreteLTI(control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01), 0.01, x0=list(x_disc)))
    d.connect("i.y", "k.u")
    d.connect("k.y", "i.u", "z.u")
    d.connect("v.y", "c.u")
    d.connect("c.y", "v.u")
    return d


# -- x0 ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("engine", BOTH)
def test_x0_equals_blocks_built_with_that_state(engine):
    given = simulate(loop(), 0.3, 1e-3, engine=engine, x0={"i.x": 1.5, "v": [1.0, -0.5], "z.x": 2.0})
    built = simulate(loop(1.5, (1.0, -0.5), (2.0,)), 0.3, 1e-3, engine=engine)
    _equal(given, built)
    assert given["i.y"][0] == 1.5 and given["v.y"][0].tolist() == [1.0, -0.5]
    # one state of a vector by its name
    one = simulate(loop(), 0.1, 1e-3, engine=engine, x0={"v.x1": 3.0})
    assert one["v.y"][0].tolist() == [0.0, 3.0]


def test_x0_both_engines_bitwise_equal():
    x0 = {"i": 0.7, "v.x0": -1.0, "z": [0.25]}
    _equal(
        simulate(loop(), 0.3, 1e-3, engine="interpreted", x0=x0), simulate(loop(), 0.3, 1e-3, engine="compiled", x0=x0)
    )


def test_x0_leaves_the_diagram_unchanged():
    d = loop()
    simulate(d, 0.01, 1e-3, engine="interpreted", x0={"i.x": 5.0})
    assert simulate(d, 0.01, 1e-3, engine="interpreted")["i.y"][0] == 0.0


@pytest.mark.parametrize(
    "x0, error, pattern",
    [
        ({"q.x": 1.0}, DiagramError, r"x0: unknown block 'q' in 'q.x'"),
        ({"k.x": 1.0}, DiagramError, r"x0: block 'k' \(Gain\) has no state"),
        ({"v.x2": 1.0}, DiagramError, r"has no state 'x2' \(its states: 'x0', 'x1'\)"),
        ({"v": [1.0]}, ValueError, r"x0\['v'\] takes 2 finite value\(s\), got \[1.0\]"),
        ({"i.x": np.nan}, ValueError, r"x0\['i.x'\] takes 1 finite value\(s\)"),
        ({"i.x": "1"}, ValueError, r"x0\['i.x'\] takes 1 finite"),
        ([("i.x", 1.0)], TypeError, r"x0 must be a mapping"),
    ],
)
def test_bad_x0_is_named(x0, error, pattern):
    with pytest.raises(error, match=pattern):
        simulate(loop(), 0.01, 1e-3, engine="interpreted", x0=x0)


def test_a_state_given_as_a_parameter_names_x0():
    with pytest.raises(DiagramError, match=r"no parameter 'x0'.*initial states are not parameters: .*x0=\{'i.x': "):
        simulate(loop(), 0.01, 1e-3, engine="interpreted", params={"i.x0": 5.0})
    with pytest.raises(DiagramError, match=r"no parameter 'x1'.*x0=\{'v.x1': value\}"):
        simulate(loop(), 0.01, 1e-3, engine="interpreted", params={"v.x1": 5.0})


def test_a_parameter_given_as_a_state_names_params():
    with pytest.raises(DiagramError, match=r"has no state 'a'.*'a' is a parameter: pass it in params="):
        d = Diagram()
        d.add("f", LowPass(3.0))
        d.add("s", Gain(1.0))
        d.connect("f.y", "s.u")
        d.connect("s.y", "f.u")
        simulate(d, 0.01, 1e-3, engine="interpreted", x0={"f.a": 1.0})


@pytest.mark.parametrize("engine", BOTH)
def test_batch_over_initial_states_equals_single_runs(engine):
    starts = [0.5, 1.0, -2.0]
    batch = simulate_batch(loop(), 0.2, 1e-3, x0={"i.x": starts, "v": [[1, 0], [0, 1], [1, 1]]}, engine=engine)
    for r, (res, s) in enumerate(zip(batch, starts)):
        assert res.info["run"] == r
        single = simulate(loop(), 0.2, 1e-3, x0={"i.x": s, "v": [[1, 0], [0, 1], [1, 1]][r]}, engine="interpreted")
        _equal(res, single)
    # i' = -2 i: RK4 at 2 dt = 2e-3 is exact to ~1e-12 relative
    np.testing.assert_allclose(batch[2]["i.y"], -2.0 * np.exp(-2.0 * batch[2].t), rtol=1e-10)
    stacked = simulate_batch(loop(), 0.2, 1e-3, x0=[{"i.x": s} for s in starts], stack=True, engine=engine)
    assert stacked["i.y"].shape == (3, 201) and stacked["i.y"][:, 0].tolist() == starts


def test_batch_x0_with_params_one_each_per_run():
    batch = simulate_batch(
        loop(), 0.05, 1e-3, x0={"i.x": [1.0, 2.0]}, params={"k.k": [-1.0, -3.0]}, engine="interpreted"
    )
    assert [r["i.y"][0] for r in batch] == [1.0, 2.0] and batch[1]["k.y"][0] == -6.0
    with pytest.raises(ValueError, match=r"2 parameter sets, 3 x0 sets: give one of each per run"):
        simulate_batch(loop(), 0.05, 1e-3, x0={"i.x": [1.0, 2.0, 3.0]}, params={"k.k": [-1.0, -3.0]})
    with pytest.raises(DiagramError, match=r"run 1: x0: block 'k' \(Gain\) has no state"):
        simulate_batch(loop(), 0.05, 1e-3, x0=[{"i.x": 1.0}, {"k.x": 2.0}])
    with pytest.raises(TypeError, match=r"x0: 'i.x' must list one value per run, got 1.0"):
        simulate_batch(loop(), 0.05, 1e-3, x0={"i.x": 1.0})


# -- inputs from data --------------------------------------------------------------------------


def integrator_with_input() -> Diagram:
    d = Diagram()
    d.add("i", Integrator())
    d.add("g", Gain(3.0))
    d.connect("i.y", "g.u")
    d.expose_input("r", "i.u")
    d.expose_output("y", "g.y")
    return d


@pytest.mark.parametrize("engine", BOTH)
def test_interpolated_data_is_integrated_exactly(engine):
    # a piecewise-linear input with its corners on the step grid: RK4 integrates each piece exactly
    t = np.array([0.0, 0.25, 0.5, 1.0])
    u = np.array([1.0, -1.0, 2.0, 0.0])
    res = simulate(integrator_with_input(), 1.0, 0.05, inputs={"r": (t, u)}, engine=engine)
    exact = np.concatenate([[0.0], np.cumsum(np.diff(t) * (u[1:] + u[:-1]) / 2)])  # trapezoids are exact
    np.testing.assert_allclose(res["i.y"][[0, 5, 10, 20]], exact, rtol=0, atol=1e-14)
    np.testing.assert_allclose(res["r"], np.interp(res.t, t, u), rtol=0, atol=1e-15)


@pytest.mark.parametrize("engine", BOTH)
def test_held_data_is_held_over_each_step(engine):
    t = np.arange(11) * 0.1
    u = np.arange(11.0) ** 2
    res = simulate(integrator_with_input(), 1.0, 0.1, inputs={"r": (t, u)}, interpolate=False, engine=engine)
    np.testing.assert_array_equal(res["r"], u)
    np.testing.assert_allclose(res["i.y"], 0.1 * np.concatenate([[0.0], np.cumsum(u[:-1])]), rtol=1e-14)


def test_inputs_give_bitwise_equal_engines_and_the_recorded_names():
    f = lambda t: np.sin(7.0 * t)  # noqa: E731
    runs = [
        simulate(integrator_with_input(), 0.5, 1e-3, inputs={"r": f}, record=["y", "r", "i.y"], engine=e)
        for e in ENGINES
    ]
    _equal(*runs)
    assert runs[0].signals == ["y", "r", "i.y"]


@pytest.mark.parametrize("engine", BOTH)
def test_a_callable_is_read_at_every_stage(engine):
    # the integral of cos by RK4 is Simpson's rule on each step: error <= T h^4 / 2880 = 3.5e-12
    res = simulate(integrator_with_input(), 1.0, 1e-2, inputs={"r": np.cos}, engine=engine)
    np.testing.assert_allclose(res["i.y"], np.sin(res.t), rtol=0, atol=1e-11)
    # a function of a scalar only gives the same run, called at each time
    scalar = simulate(integrator_with_input(), 1.0, 1e-2, inputs={"r": lambda t: float(np.cos(t))}, engine=engine)
    np.testing.assert_allclose(scalar["i.y"], res["i.y"], rtol=0, atol=1e-15)


def test_data_inputs_match_python_control_forced_response():
    # forced_response integrates an LTI exactly for an input linear between its samples
    sys = control.ss([[0.0, 1.0], [-4.0, -0.4]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    T = np.linspace(0.0, 2.0, 21)
    U = np.random.default_rng(1).normal(size=T.size)
    ref = control.forced_response(sys, T, U)
    d = Diagram()
    d.add("p", LTI(sys))
    d.expose_input("u", "p.u")
    res = simulate(d, 2.0, 1e-3, inputs={"u": (T, U)}, record=["p.y"], engine="compiled")
    # RK4's error at dt = 1e-3 on each linear piece, ~1e-12 here; 1e-10 is loose
    np.testing.assert_allclose(res["p.y"][::100], ref.outputs, rtol=0, atol=1e-10)


def test_a_vector_input_and_a_bare_block():
    sys = control.ss(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)))
    t = np.array([0.0, 1.0])
    res = simulate(LTI(sys), 1.0, 0.01, inputs={"u": (t, [[1.0, 0.0], [1.0, 2.0]])}, engine="interpreted")
    assert res["u"].shape == (101, 2) and res["u"][-1].tolist() == [1.0, 2.0]
    np.testing.assert_allclose(res["block.y"][:, 0], 1.0 - np.exp(-res.t), atol=1e-9)
    with pytest.raises(ValueError, match=r"values of shape \(2, 3\) for 3 samples.*\(3, 2\); transpose it"):
        simulate(LTI(sys), 1.0, 0.01, inputs={"u": ([0.0, 0.5, 1.0], np.zeros((2, 3)))}, engine="interpreted")
    with pytest.raises(ValueError, match=r"inputs\['u'\]: f\(0\) gave 1 value\(s\); the input has size 2"):
        simulate(LTI(sys), 1.0, 0.01, inputs={"u": lambda t: 1.0}, engine="interpreted")


def test_inputs_left_out_stay_exposed_and_others_are_named():
    d = Diagram()
    d.add("s", Sum("++"))
    d.expose_input("a", "s.u1")
    d.expose_input("b", "s.u2")
    with pytest.raises(DiagramError, match=r"unconnected input\(s\): b \(exposed input 'b'"):
        simulate(d, 0.1, 0.01, inputs={"a": np.cos}, engine="interpreted")
    res = simulate(d, 0.1, 0.01, inputs={"a": np.cos, "b": ([0.0, 1.0], [1.0, 1.0])}, interpolate={"b": False})
    np.testing.assert_allclose(res["s.y"], np.cos(res.t) + 1.0, rtol=1e-15)
    w = feed_inputs(d, {"a": np.cos}, 0.1, 0.01)
    assert list(w.exposed_inputs) == ["b"] and list(w.exposed_outputs) == ["a"]
    assert list(d.exposed_inputs) == ["a", "b"]  # the diagram itself is unchanged


@pytest.mark.parametrize(
    "inputs, kwargs, error, pattern",
    [
        ({"x": np.cos}, {}, DiagramError, r"inputs: the diagram exposes no input 'x'; valid names: 'r'"),
        ({"rr": np.cos}, {}, DiagramError, r"exposes no input 'rr' \(did you mean 'r'\?\)"),
        (
            {"r": ([0.1, 1.0], [1.0, 2.0])},
            {},
            ValueError,
            r"covers \[0.1, 1\] s, which does not cover the run \[0, 1\]",
        ),
        ({"r": ([0.0, 0.5], [1.0, 2.0])}, {}, ValueError, r"covers \[0, 0.5\] s, which does not cover"),
        ({"r": ([0.0, 1.0], [1.0, np.inf])}, {}, ValueError, r"inputs\['r'\]: non-finite value \[inf\] at t = 1 s"),
        ({"r": lambda t: np.nan if t > 0.5 else 0.0}, {}, ValueError, r"inputs\['r'\]: non-finite value \[nan\] at t"),
        ({"r": ([1.0, 0.0], [1.0, 2.0])}, {}, ValueError, r"inputs\['r'\]: the times must be finite and strictly"),
        ({"r": ([0.0, 1.0], [1.0, 2.0, 3.0])}, {}, ValueError, r"values of shape \(3,\) for 2 samples"),
        ({"r": 1.0}, {}, TypeError, r"inputs\['r'\] must be \(t, values\) or a callable f\(t\), got float"),
        (
            {"r": np.cos},
            {"interpolate": {"q": True}},
            ValueError,
            r"interpolate names \['q'\], which are not in inputs",
        ),
        ({"r": np.cos}, {"interpolate": "linear"}, TypeError, r"interpolate must be True, False or a mapping"),
    ],
)
def test_bad_inputs_are_named(inputs, kwargs, error, pattern):
    with pytest.raises(error, match=pattern):
        simulate(integrator_with_input(), 1.0, 0.1, inputs=inputs, engine="interpreted", **kwargs)


def test_a_diagram_with_a_block_named_inputs_gets_another_name():
    d = integrator_with_input()
    d.add("inputs", Gain(1.0))
    d.connect("g.y", "inputs.u")
    w = feed_inputs(d, {"r": np.cos}, 0.1, 0.01)
    assert "inputs_1" in w.blocks and Schedule.build(w).signal("r")[0] == "inputs_1.r.y"


def test_batch_with_inputs_shares_them():
    batch = simulate_batch(integrator_with_input(), 0.5, 0.01, inputs={"r": np.cos}, x0={"i.x": [0.0, 1.0]})
    np.testing.assert_allclose(batch[1]["i.y"] - batch[0]["i.y"], 1.0, rtol=0, atol=1e-14)


def test_a_batch_sweeps_an_input_through_its_playback_samples():
    t = np.array([0.0, 0.5])
    runs = [np.array([1.0, 1.0]), np.array([0.0, 2.0])]
    batch = simulate_batch(integrator_with_input(), 0.5, 0.05, inputs={"r": (t, runs[0])},
                           params={"inputs.r.values": runs}, engine="compiled")  # fmt: skip
    for res, u in zip(batch, runs):
        single = simulate(integrator_with_input(), 0.5, 0.05, inputs={"r": (t, u)}, engine="interpreted")
        _equal(res, single)
    np.testing.assert_allclose(batch[1]["i.y"][-1], 0.5, rtol=1e-14)  # the integral of 4 t over [0, 0.5]
