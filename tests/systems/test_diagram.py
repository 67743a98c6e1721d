"""Diagram construction and scheduling: every wiring error raises DiagramError naming the culprit."""

from __future__ import annotations

import numpy as np
import pytest

from blocks import Block, Constant, Delay, Gain, Integrator, LowPass, Sine, Sum
from systems import Diagram, DiagramError, Schedule
from systems import simulate as _simulate


def simulate(*args, **kwargs):
    """The interpreted engine under test: engine="auto" would choose by the state of the compile cache."""
    return _simulate(*args, engine="interpreted", **kwargs)


def _base():
    d = Diagram()
    d.add("src", Sine(1.0, 1.0))
    d.add("gain", Gain(2.0))
    d.add("mix", Sum("+-"))
    return d


def test_unknown_block_suggests_a_close_name():
    d = _base()
    with pytest.raises(DiagramError, match=r"unknown block 'gian' in 'gian\.u' \(did you mean 'gain'\?\)"):
        d.connect("src.y", "gian.u")
    with pytest.raises(DiagramError, match=r"unknown block 'scr'.*did you mean 'src'"):
        d.connect("scr.y", "gain.u")
    # no close name: the valid names are listed instead
    with pytest.raises(DiagramError, match=r"unknown block 'zzz'.*valid names: 'src', 'gain', 'mix'"):
        d.connect("src.y", "zzz.u")


def test_unknown_port_suggests_a_close_name():
    d = _base()
    with pytest.raises(
        DiagramError, match=r"unknown input port 'u3' of block 'mix' \(Sum\) \(did you mean 'u[12]' or 'u[12]'\?\)"
    ):
        d.connect("src.y", "mix.u3")
    with pytest.raises(DiagramError, match=r"unknown output port 'yy' of block 'src' \(Sine\).*did you mean 'y'"):
        d.connect("src.yy", "gain.u")


def test_port_may_be_omitted_only_when_unique():
    d = _base()
    d.connect("src", "gain")  # one output, one input
    assert d.connections == [("src.y", "gain.u")]
    with pytest.raises(DiagramError, match=r"'mix': block 'mix' \(Sum\) has inputs \['u1', 'u2'\]; name one"):
        d.connect("gain", "mix")


def test_input_fed_twice_names_both_sources():
    d = _base()
    d.connect("src.y", "gain.u")
    with pytest.raises(DiagramError, match=r"input gain\.u is fed twice: from src\.y and from mix\.y"):
        d.connect("mix.y", "gain.u")
    with pytest.raises(DiagramError, match=r"input mix\.u1 is fed twice"):
        d.connect("src.y", "mix.u1", "mix.u1")


def test_size_mismatch_names_both_ports():
    d = _base()
    d.add("vec", Constant([1.0, 2.0]))
    with pytest.raises(DiagramError, match=r"size mismatch: vec\.y has size 2, gain\.u has size 1"):
        d.connect("vec.y", "gain.u")


def test_duplicate_block_name():
    d = _base()
    with pytest.raises(DiagramError, match=r"duplicate block name 'gain': already a Gain"):
        d.add("gain", Gain(3.0))


@pytest.mark.parametrize("name", ["a.b", "1x", "", "with space", 3])
def test_block_name_must_be_an_identifier(name):
    with pytest.raises(DiagramError, match=r"must be an identifier"):
        Diagram().add(name, Gain(1.0))


def test_add_rejects_non_blocks_and_itself():
    d = Diagram()
    with pytest.raises(DiagramError, match=r"block 'x' must be a Block or a Diagram, got int"):
        d.add("x", 3)
    with pytest.raises(DiagramError, match=r"cannot contain itself as 'me'"):
        d.add("me", d)


def _nested_pair() -> tuple[Diagram, Diagram]:
    """``b`` holds ``a`` as ``"a"``."""
    a = Diagram()
    a.add("g", Gain(1.0))
    a.expose_input("u", "g.u")
    b = Diagram()
    b.add("a", a)
    b.expose_input("u", "a.u")
    return a, b


def test_indirect_self_nesting_is_refused_when_added():
    a, b = _nested_pair()
    with pytest.raises(DiagramError, match=r"^diagram nests itself: \(this diagram\) -> b -> a, which is this diagram"):
        a.add("b", b)
    assert "b" not in a.blocks
    # one diagram in two places is no cycle
    top = Diagram()
    top.add("x", b)
    top.add("y", b)
    top.add("src", Constant(2.0))
    top.connect("src.y", "x.u", "y.u")
    assert [lf.name for lf in Schedule.build(top).leaves] == ["src", "x.a.g", "y.a.g"]


def test_self_nesting_made_behind_add_is_named_when_flattening():
    # a cycle made by editing .blocks directly bypasses add: flattening names it instead of recursing forever
    a, b = _nested_pair()
    a.blocks["b"] = b
    with pytest.raises(DiagramError, match=r"^diagram nests itself: \(top\) -> a -> a\.b, and a\.b is \(top\) again"):
        simulate(b, 0.1, 1e-2)
    top = Diagram()
    top.add("x", b)
    with pytest.raises(DiagramError, match=r"^diagram nests itself: x -> x\.a -> x\.a\.b, and x\.a\.b is x again"):
        Schedule.build(top)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda d: d.expose_input(5, "g.u"), r"^exposed input name must be an identifier string .*got 5 \(int\)"),
        (lambda d: d.expose_output(5, "g.y"), r"^exposed output name must be an identifier string .*got 5 \(int\)"),
        (lambda d: d.add(5, Gain(1.0)), r"^block name must be an identifier string .*got 5 \(int\)"),
        (lambda d: d.expose_input("r", 5), r"^expose_input\('r'\) target must be a string 'block\.port'.*got 5"),
        (lambda d: d.expose_output("w", None), r"^expose_output\('w'\) source must be a string 'block\.port'.*None"),
        (lambda d: d.connect(5, "g.u"), r"^connect source must be a string 'block\.port'.*got 5 \(int\)"),
        (lambda d: d.connect("src.y", 5), r"^connect destination must be a string 'block\.port'.*got 5 \(int\)"),
        (lambda d: d.connect("src.y", ["g.u"]), r"^connect destination .*\(list\) \(pass several as separate"),
        (lambda d: d.connect("src.y", "g."), r"^connect destination 'g\.' must be 'block\.port'"),
        (lambda d: d.connect(".y", "g.u"), r"^connect source '\.y' must be 'block\.port'"),
        (lambda d: d.input_port("zz"), r"^diagram has no exposed input 'zz'"),
        (lambda d: d.output_port("zz"), r"^diagram has no exposed output 'zz'"),
    ],
)
def test_arguments_of_the_wrong_kind_are_named(call, message):
    d = Diagram()
    d.add("g", Gain(1.0))
    d.add("src", Constant(1.0))
    with pytest.raises(DiagramError, match=message):
        call(d)


def test_a_refused_wiring_call_changes_nothing():
    d = _base()
    with pytest.raises(DiagramError, match=r"unknown block 'zz'"):
        d.expose_input("r", "gain.u", "zz.u")
    assert d.exposed_inputs == {} and d.inputs == ()
    with pytest.raises(DiagramError, match=r"unknown block 'zz'"):
        d.connect("src.y", "gain.u", "zz.u")
    assert d.connections == []
    d.connect("src.y", "gain.u")  # still free


def test_schedule_lookups_name_a_bad_argument():
    d = _base()
    d.connect("src.y", "gain.u", "mix.u1", "mix.u2")
    s = Schedule.build(d)
    with pytest.raises(DiagramError, match=r"^a parameter is named 'block\.param'.*got 5 \(int\)"):
        s.param_index(5)
    with pytest.raises(DiagramError, match=r"^a parameter is named 'block\.param'.*got 'k' \(str\)"):
        s.param_index("k")
    with pytest.raises(DiagramError, match=r"^a signal name is a string .*got \['gain\.y'\] \(list\)"):
        s.signal(["gain.y"])
    with pytest.raises(DiagramError, match=r"^unknown block 5; valid names: 'src', 'gain', 'mix'"):
        s.leaf(5)


def test_input_to_input_and_output_to_output():
    d = _base()
    with pytest.raises(DiagramError, match=r"'gain\.u' is an input of 'gain' \(Gain\); connect an output to an input"):
        d.connect("gain.u", "mix.u1")
    with pytest.raises(DiagramError, match=r"'gain\.y' is an output of 'gain' \(Gain\); connect an output to an input"):
        d.connect("src.y", "gain.y")


def test_connect_needs_destinations_and_direct_children():
    d = _base()
    with pytest.raises(DiagramError, match=r"needs at least one destination"):
        d.connect("src.y")
    inner = Diagram()
    inner.add("k", Gain(1.0))
    inner.expose_input("u", "k.u")
    d.add("sub", inner)
    with pytest.raises(DiagramError, match=r"connect direct children only.*expose the inner port of 'sub'"):
        d.connect("src.y", "sub.k.u")


def test_unconnected_inputs_are_all_listed():
    d = _base()
    d.add("lp", LowPass(3.0))
    d.connect("src.y", "mix.u1")
    with pytest.raises(DiagramError, match=r"3 unconnected input\(s\): gain\.u, mix\.u2, lp\.u"):
        simulate(d, 0.1, 1e-2)


def test_unconnected_input_inside_a_nested_diagram_is_named_by_its_path():
    inner = Diagram()
    inner.add("k", Gain(1.0))
    inner.add("s", Sum("++"))
    inner.connect("k.y", "s.u1")
    inner.expose_input("u", "k.u")
    outer = Diagram()
    outer.add("src", Constant(1.0))
    outer.add("sub", inner)
    with pytest.raises(
        DiagramError,
        match=r"2 unconnected input\(s\): sub\.u \(exposed input 'u' of diagram 'sub', feeding sub\.k\.u\), sub\.s\.u2;",
    ):
        simulate(outer, 0.1, 1e-2)


def _two_level_loop() -> Diagram:
    ctrl = Diagram()
    ctrl.add("pid", Gain(1.0))
    ctrl.add("k", Gain(1.0))  # its input is left unconnected inside
    ctrl.expose_input("q_ref", "pid.u")
    ctrl.expose_output("y", "pid.y")
    loop = Diagram()
    loop.add("ctrl", ctrl)
    loop.add("ff", Gain(1.0))
    loop.expose_input("r", "ctrl.q_ref", "ff.u")
    loop.expose_output("y", "ctrl.y")
    return loop


def test_unconnected_exposed_input_is_named_as_the_user_sees_it():
    outer = Diagram()
    outer.add("loop", _two_level_loop())
    with pytest.raises(DiagramError) as info:
        simulate(outer, 0.1, 1e-2)
    # one entry per exposed input, by its outermost name, not its leaves loop.ctrl.pid.u and loop.ff.u
    assert str(info.value).startswith(
        "2 unconnected input(s): loop.r (exposed input 'r' of diagram 'loop', feeding loop.ctrl.q_ref, loop.ff.u), "
        "loop.ctrl.k.u; "
    )
    # once fed from outside, only the leaf left unconnected inside remains, by its full path
    outer.add("src", Constant(1.0))
    outer.connect("src.y", "loop.r")
    with pytest.raises(DiagramError, match=r"^1 unconnected input\(s\): loop\.ctrl\.k\.u;"):
        simulate(outer, 0.1, 1e-2)
    # the simulated diagram's own exposed inputs are fed by nothing either
    with pytest.raises(DiagramError, match=r"r \(exposed input 'r' of the top diagram, feeding ctrl\.q_ref, ff\.u\)"):
        simulate(_two_level_loop(), 0.1, 1e-2)


def test_exposed_port_errors():
    d = Diagram()
    d.add("a", Gain(1.0))
    d.add("v", Gain(1.0, size=2))
    d.add("src", Constant(0.0))
    d.connect("src.y", "a.u")
    with pytest.raises(DiagramError, match=r"input a\.u is already fed by src\.y"):
        d.expose_input("x", "a.u")
    d2 = Diagram()
    d2.add("a", Gain(1.0))
    d2.add("v", Gain(1.0, size=2))
    with pytest.raises(DiagramError, match=r"exposed input 'x': v\.u has size 2, a\.u has 1"):
        d2.expose_input("x", "a.u", "v.u")
    with pytest.raises(DiagramError, match=r"needs at least one target"):
        d2.expose_input("z")
    with pytest.raises(DiagramError, match=r"exposed input name 'a b' must be an identifier"):
        d2.expose_input("a b", "v.u")
    d2.expose_output("y", "a.y")
    with pytest.raises(DiagramError, match=r"output 'y' is already exposed as a\.y"):
        d2.expose_output("y", "v.y")
    with pytest.raises(DiagramError, match=r"unknown output port 'u' of block 'v'|'v\.u' is an input of 'v'"):
        d2.expose_output("w", "v.u")
    d3 = Diagram()
    d3.add("a", Gain(1.0))
    d3.expose_input("x", "a.u")
    d3.add("src", Constant(0.0))
    with pytest.raises(DiagramError, match=r"input a\.u is already fed by an exposed input"):
        d3.connect("src.y", "a.u")
    with pytest.raises(DiagramError, match=r"input a\.u is already exposed"):
        d3.expose_input("x2", "a.u")


def test_algebraic_loop_names_the_blocks_of_the_cycle():
    d = Diagram()
    d.add("after", Gain(1.0))  # downstream of the loop, inserted first: not part of the cycle
    d.add("src", Constant(1.0))
    d.add("mix", Sum("+-"))
    d.add("g1", Gain(0.5))
    d.add("g2", Gain(0.5))
    d.connect("src.y", "mix.u1")
    d.connect("mix.y", "g1.u", "after.u")
    d.connect("g1.y", "g2.u")
    d.connect("g2.y", "mix.u2")
    with pytest.raises(DiagramError, match=r"algebraic loop") as info:
        simulate(d, 0.1, 1e-2)
    msg = str(info.value)
    for name in ["mix (Sum)", "g1 (Gain)", "g2 (Gain)"]:
        assert name in msg
    assert "after" not in msg and "src" not in msg


def test_algebraic_loop_through_a_nested_diagram_names_leaf_paths():
    inner = Diagram()
    inner.add("k", Gain(0.5))
    inner.expose_input("u", "k.u")
    inner.expose_output("y", "k.y")
    d = Diagram()
    d.add("src", Constant(1.0))
    d.add("mix", Sum("++"))
    d.add("sub", inner)
    d.connect("src.y", "mix.u1")
    d.connect("mix.y", "sub.u")
    d.connect("sub.y", "mix.u2")
    with pytest.raises(DiagramError, match=r"algebraic loop through blocks .*sub\.k \(Gain\)") as info:
        Schedule.build(d)
    assert "mix (Sum)" in str(info.value)
    assert "feedthrough" not in str(info.value)  # library blocks declare theirs on purpose


class _Lag(Block):
    """y = x, x' = u - x: no direct feedthrough, but the constructor leaves the default (True)."""

    def __init__(self, **feedthrough):
        super().__init__(inputs={"u": 1}, outputs={"y": 1}, state="continuous", x0=[0.0], **feedthrough)

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]

    @staticmethod
    def derivative(t, x, u, p, dx):
        dx[0] = u[0] - x[0]


def _loop_through(block: Block) -> Diagram:
    d = Diagram()
    d.add("lag", block)
    d.add("k", Gain(-1.0))
    d.connect("lag.y", "k.u")
    d.connect("k.y", "lag.u")
    return d


def test_algebraic_loop_through_a_default_feedthrough_says_how_to_declare_none():
    with pytest.raises(DiagramError) as info:
        simulate(_loop_through(_Lag()), 0.1, 1e-2)
    assert str(info.value) == (
        "algebraic loop through blocks lag (_Lag) -> k (Gain) -> lag (_Lag); block 'lag' (_Lag) declares "
        "feedthrough by default (every output depends on every input at the same instant): if its outputs do not "
        "read its inputs directly, pass feedthrough=False to super().__init__, or a bool matrix of shape (1, 1) "
        "(outputs x inputs) marking the pairs that do"
    )
    res = simulate(_loop_through(_Lag(feedthrough=False)), 0.1, 1e-2)
    assert res["lag.y"][-1] == 0.0  # x' = -2 x from x = 0


def test_the_default_feedthrough_hint_follows_a_declared_flag():
    # when the block records whether its constructor passed feedthrough, that decides, library block or not
    lag = _Lag(feedthrough=True)
    lag.feedthrough_declared = True
    with pytest.raises(DiagramError, match=r"\(_Lag\)$"):
        Schedule.build(_loop_through(lag))
    gain = Gain(1.0)
    gain.feedthrough_declared = False
    with pytest.raises(DiagramError, match=r"block 'lag' \(Gain\) declares feedthrough by default"):
        Schedule.build(_loop_through(gain))


@pytest.mark.parametrize("breaker", [lambda: Integrator(), lambda: LowPass(5.0), lambda: Delay(0.01)])
def test_a_loop_through_a_state_or_a_delay_is_not_algebraic(breaker):
    d = Diagram()
    d.add("src", Constant(1.0))
    d.add("mix", Sum("+-"))
    d.add("brk", breaker())
    d.connect("src.y", "mix.u1")
    d.connect("mix.y", "brk.u")
    d.connect("brk.y", "mix.u2")
    res = simulate(d, 0.1, 1e-2)
    assert res["mix.y"][0] == 1.0  # brk starts at 0


def test_execution_order_follows_feedthrough_not_insertion():
    # a chain inserted backwards: each gain must run after the one feeding it, at every step
    d = Diagram()
    for j in (3, 2, 1):
        d.add(f"g{j}", Gain(float(j + 1)))
    d.add("s", Sine(1.0, 2.0, 0.5))
    d.connect("s.y", "g1.u")
    d.connect("g1.y", "g2.u")
    d.connect("g2.y", "g3.u")
    res = simulate(d, 0.1, 1e-2)
    np.testing.assert_allclose(res["g3.y"], 24.0 * res["s.y"], rtol=1e-15)
    order = [leaf.name for leaf in Schedule.build(d).leaves]
    assert order.index("s") < order.index("g1") < order.index("g2") < order.index("g3")


def test_schedule_layout_is_consistent():
    d = Diagram()
    d.add("c", Constant([1.0, 2.0]))
    d.add("i", Integrator([0.0, 0.0]))
    d.add("lp", LowPass(3.0))
    d.add("k", Gain(1.0))
    d.connect("c.y", "i.u")
    d.connect("k.y", "lp.u")
    d.add("src", Constant(4.0))
    d.connect("src.y", "k.u")
    s = Schedule.build(d)
    assert (s.n_signals, s.n_cont, s.n_disc) == (2 + 2 + 1 + 1 + 1, 3, 0)
    ys = sorted((lf.y.start, lf.y.stop) for lf in s.leaves)
    assert ys[0][0] == 0 and all(a[1] == b[0] for a, b in zip(ys, ys[1:])) and ys[-1][1] == s.n_signals
    xs = sorted((lf.x.start, lf.x.stop) for lf in s.leaves if lf.state_kind == "continuous")
    assert xs == [(0, 2), (2, 3)]


# -- entries of vector ports: "c.y[1]" ----------------------------------------------------------


def _entries():
    """A vector source inside a sub-diagram exposing one entry and the whole port; entries wired outside."""
    inner = Diagram()
    inner.add("c", Constant([1.0, 2.0, 3.0]))
    inner.expose_output("e", "c.y[2]")
    inner.expose_output("v", "c.y")
    d = Diagram()
    d.add("sub", inner)
    d.add("g", Gain(10.0))
    d.add("h", Gain(-1.0))
    d.add("i", Integrator([0.0, 0.0, 0.0]))
    d.connect("sub.e", "g.u")
    d.connect("sub.v[0]", "h.u")
    d.connect("sub.v", "i.u")
    d.expose_output("top", "i.y[1]")
    return d


@pytest.mark.parametrize("engine", ["interpreted", "compiled"])
def test_an_entry_of_a_vector_port_connects_exposes_and_records(engine):
    d = _entries()
    assert d.output_port("top").size == 1 and d.blocks["sub"].output_port("e").size == 1
    res = _simulate(d, 0.1, 0.05, engine=engine)
    assert res["g.y"].tolist() == [30.0] * 3 and res["h.y"].tolist() == [-1.0] * 3
    # the entries wired are internal leaves, not recorded as blocks; their addresses still read
    assert res.signals == ["sub.c.y", "i.y", "g.y", "h.y"]
    assert res["sub.e"].tolist() == [3.0] * 3 and np.array_equal(res["top"], res["i.y"][:, 1])
    rec = _simulate(d, 0.1, 0.05, engine=engine, record=["top", "sub.e", "i.y[0]", "sub.c.y[2]"])
    assert rec.signals == ["top", "sub.e", "i.y[0]"]  # sub.c.y[2] is sub.e: recorded once, under the first name
    assert np.array_equal(rec["i.y[1]"], res["i.y"][:, 1]) and np.array_equal(rec["sub.c.y[2]"], rec["sub.e"])
    np.testing.assert_allclose(rec["i.y[0]"], 1.0 * res.t, rtol=1e-15, atol=1e-17)  # x0 + c t, c = 1


def test_both_engines_agree_bitwise_with_entries():
    runs = [_simulate(_entries(), 0.2, 0.01, engine=e) for e in ("interpreted", "compiled")]
    for name in runs[0].signals:
        np.testing.assert_array_equal(runs[0][name], runs[1][name])


def test_bad_entries_are_named():
    d = _entries()
    with pytest.raises(DiagramError, match=r"'sub.v\[3\]': output sub.v has 3 entries \(0 .. 2\)"):
        d.connect("sub.v[3]", "h.u")
    with pytest.raises(
        DiagramError, match=r"connect destination 'i.u\[0\]' selects an entry of an input; an input is fed whole"
    ):
        d.connect("g.y", "i.u[0]")
    with pytest.raises(DiagramError, match=r"'sub.v\[-1\]' must select one entry of a port by a whole number"):
        d.connect("sub.v[-1]", "h.u")
    with pytest.raises(DiagramError, match=r"size mismatch: sub.v\[1\] has size 1, i.u has size 3"):
        d.connect("sub.v[1]", "i.u")
    with pytest.raises(DiagramError, match=r"'i\[1\]': an entry is selected on a named port"):
        d.expose_output("x", "i[1]")
    with pytest.raises(DiagramError, match=r"'i.y\[3\]': output i.y has 3 entries"):
        simulate(d, 0.1, 0.05, record=["i.y[3]"])
    # an address that takes whole outputs says so
    with pytest.raises(DiagramError, match=r"'i.y\[1\]' selects an entry of i.y; this takes whole outputs"):
        Schedule.build(d).signal("i.y[1]")


def test_the_bridge_linearizes_through_entries():
    import control

    from blocks import LTI
    from systems import linearize

    d = Diagram()
    d.add("p", LTI(control.ss([[0.0, 1.0], [-1.0, -1.0]], [[0.0], [1.0]], np.eye(2), [[0.0], [0.0]])))
    d.add("k", Gain(-2.0))
    d.add("e", Sum("+-"))
    d.connect("p.y[0]", "k.u")
    d.connect("k.y", "e.u2")
    d.connect("e.y", "p.u")
    d.expose_input("r", "e.u1")
    d.expose_output("v", "p.y[1]")
    sys = linearize(d)  # u = r + 2 x0 (k = -2, subtracted)
    np.testing.assert_allclose(sys.A, [[0.0, 1.0], [1.0, -1.0]], atol=1e-9)
    np.testing.assert_allclose(sys.C, [[0.0, 1.0]], atol=1e-12)
    with pytest.raises(DiagramError, match=r"'p.y\[1\]' selects an entry of p.y; this takes whole outputs"):
        linearize(d, outputs=["p.y[1]"])
