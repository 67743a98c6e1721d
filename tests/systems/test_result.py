"""Result: names, aliases, shapes, decimation and the npz round trip."""

from __future__ import annotations

import numpy as np
import pytest

from blocks import Constant, Gain, Integrator, LowPass, Sine, UniformNoise
from systems import Diagram, Result
from systems import simulate as _simulate


def simulate(*args, **kwargs):
    """The interpreted engine under test: engine="auto" would choose by the state of the compile cache."""
    return _simulate(*args, engine="interpreted", **kwargs)


def _diagram():
    """src -> sub(lp -> k) -> out; a vector integrator on the side."""
    inner = Diagram()
    inner.add("lp", LowPass(8.0))
    inner.add("k", Gain(3.0))
    inner.connect("lp.y", "k.u")
    inner.expose_input("u", "lp.u")
    inner.expose_output("y", "k.y")
    d = Diagram()
    d.add("src", Sine(1.0, 2.0))
    d.add("sub", inner)
    d.add("out", Gain(-1.0))
    d.add("c", Constant([1.0, -2.0, 0.5]))
    d.add("vec", Integrator([0.0, 1.0, 2.0]))
    d.add("n", UniformNoise(0.0, 1.0, seed=4, size=2))
    d.connect("src.y", "sub.u")
    d.connect("sub.y", "out.u")
    d.connect("c.y", "vec.u")
    d.expose_output("final", "out.y")
    return d


@pytest.fixture(scope="module")
def res():
    return simulate(_diagram(), 0.5, 1e-2)


def test_signals_are_the_leaf_outputs(res):
    assert sorted(res.signals) == sorted(["src.y", "sub.lp.y", "sub.k.y", "out.y", "c.y", "vec.y", "n.y"])
    assert len(res) == 51 and res.t.shape == (51,)
    np.testing.assert_allclose(res.t, np.arange(51) * 1e-2, rtol=0, atol=1e-15)


def test_vector_ports_have_shape_n_by_size(res):
    assert res["src.y"].shape == (51,)
    assert res["vec.y"].shape == (51, 3)
    assert res["n.y"].shape == (51, 2)
    # x = x0 + c t for the integrator of a constant (exact up to rounding)
    np.testing.assert_allclose(res["vec.y"], [0.0, 1.0, 2.0] + np.outer(res.t, [1.0, -2.0, 0.5]), atol=1e-13)


def test_aliases_of_exposed_ports_and_inputs(res):
    # exposed outputs (nested and top level) and inputs resolve to the leaf output driving them
    assert np.array_equal(res["sub.y"], res["sub.k.y"])
    assert np.array_equal(res["final"], res["out.y"])
    assert np.array_equal(res["sub.u"], res["src.y"])
    assert np.array_equal(res["sub.lp.u"], res["src.y"])
    assert np.array_equal(res["out.u"], res["sub.k.y"])
    assert np.array_equal(res["sub.k.u"], res["sub.lp.y"])
    assert "sub.y" in res and "final" in res and "nope" not in res
    assert "sub.y" not in res.signals  # aliases are not listed as recorded signals
    np.testing.assert_allclose(res["out.y"], -3.0 * res["sub.lp.y"], rtol=1e-15)


def test_recording_a_subset_by_alias(res):
    r = simulate(_diagram(), 0.5, 1e-2, record=["final", "sub.u", "vec.y", "out.y"])
    assert r.signals == ["final", "sub.u", "vec.y"]  # the names recorded (before: "out.y", "src.y", "vec.y")
    assert np.array_equal(r["final"], res["out.y"])
    assert np.array_equal(r["sub.u"], res["src.y"])
    # every other address of a recorded signal is an alias of it: its leaf output, exposed ports, inputs
    for alias, name in [("out.y", "final"), ("src.y", "sub.u"), ("sub.lp.u", "sub.u"), ("out.u", None)]:
        if name is None:
            assert alias not in r  # out.u is sub.k.y, not recorded
        else:
            assert alias in r and r[alias] is r[name], alias
    with pytest.raises(KeyError, match=r"signal 'sub\.k\.y' was not recorded"):
        r["sub.k.y"]
    one = simulate(_diagram(), 0.5, 1e-2, record="vec.y")
    assert one.signals == ["vec.y"]


def test_unknown_signal_suggests_close_names(res):
    with pytest.raises(KeyError, match=r"signal 'sub\.lp\.yy' was not recorded \(did you mean 'sub\.lp\.y'"):
        res["sub.lp.yy"]
    with pytest.raises(KeyError, match=r"did you mean 'final'"):
        res["finale"]


@pytest.mark.parametrize("every, t_final", [(5, 0.5), (7, 0.5), (100, 0.5)])
def test_record_every_decimates_the_full_record(res, every, t_final):
    r = simulate(_diagram(), t_final, 1e-2, record_every=every)
    n = 50 // every + 1  # samples at k = 0, every, 2 every, ... <= 50
    assert len(r) == n
    np.testing.assert_allclose(r.t, res.t[::every], rtol=0, atol=1e-15)
    for name in res.signals:
        assert np.array_equal(r[name], res[name][::every]), name


def test_save_load_round_trip(res, tmp_path):
    path = tmp_path / "run.npz"
    res.save(path)
    back = Result.load(path)
    assert back.signals == res.signals
    assert np.array_equal(back.t, res.t)
    for name in res.signals + ["sub.y", "final", "sub.u"]:
        a, b = res[name], back[name]
        assert a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b), name
    assert back.info == res.info and back.info["dt"] == 1e-2 and back.info["method"] == "rk4"
    with pytest.raises(KeyError, match=r"did you mean 'sub\.lp\.y'"):
        back["sub.lp.yy"]


def test_result_drops_aliases_to_missing_signals():
    r = Result(np.arange(3.0), {"a.y": np.ones(3)}, {"b.u": "a.y", "c.u": "missing.y", "a.y": "a.y"})
    assert "b.u" in r and "c.u" not in r
    assert np.array_equal(r["b.u"], np.ones(3)) and r.signals == ["a.y"]
    assert len(r) == 3 and "3 samples" in repr(r)


def test_save_load_round_trip_without_the_npz_suffix(res, tmp_path):
    # save(path) then load(path) with the same path: numpy appends ".npz" when saving only
    path = tmp_path / "run"
    res.save(path)
    back = Result.load(path)
    assert np.array_equal(back["sub.y"], res["sub.y"])
