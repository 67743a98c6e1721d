"""Result: names, aliases, shapes, decimation and the npz round trip."""

from __future__ import annotations

import re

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


def test_info_keeps_arrays_numpy_scalars_and_containers_through_save_and_load(tmp_path):
    info = {
        "gains": np.array([[1.5, -2.0], [0.25, 3.0]]),
        "mask": np.array([True, False]),
        "names": np.array(["a", "bc"]),
        "k": np.float64(2.5),
        "n": np.int32(7),
        "flag": np.bool_(True),
        "zero_d": np.array(4.0),
        "pair": (1, "two"),
        "errors": {3: "run 3 diverged", 5: "run 5 diverged"},  # int keys: strings after a JSON round trip
        "nested": {"w": [np.arange(3), {"x": None}], "nan": float("nan")},
        "plain": [1, 2.5, "s", True, None],
    }
    r = Result(np.arange(3.0), {"a.y": np.ones(3)}, info=info)
    path = tmp_path / "info.npz"
    r.save(path)
    back = Result.load(path).info
    assert set(back) == set(info)
    for key in ("gains", "mask", "names", "zero_d"):  # before: their str(), e.g. "[[ 1.5 -2. ] ..."
        a, b = info[key], back[key]
        assert type(b) is np.ndarray and b.dtype == a.dtype and b.shape == a.shape and np.array_equal(a, b), key
    for key in ("k", "n", "flag"):
        assert type(back[key]) is type(info[key]) and back[key] == info[key], key
    assert back["pair"] == (1, "two") and back["errors"] == info["errors"] and back["plain"] == info["plain"]
    w = back["nested"]["w"]
    assert np.array_equal(w[0], np.arange(3)) and w[1] == {"x": None} and np.isnan(back["nested"]["nan"])


@pytest.mark.parametrize(
    "info, where",
    [
        ({"obj": object()}, r"info\['obj'\] is a object"),
        ({"a": [1, {2, 3}]}, r"info\['a'\]\[1\] is a set"),
        ({"arr": np.array([None, 1], dtype=object)}, r"info\['arr'\] is an array of Python objects"),
        ({"f": len}, r"info\['f'\] is a builtin_function_or_method"),
    ],
)
def test_info_that_cannot_round_trip_is_refused_by_key_before_writing(tmp_path, info, where):
    path = tmp_path / "bad.npz"
    r = Result(np.arange(3.0), {"a.y": np.ones(3)}, info=info)
    with pytest.raises(TypeError, match=rf"Result\.save: {where}"):  # before: saved as its str(), silently
        r.save(path)
    assert not path.exists()


def _damaged(tmp_path, res, kind):
    good = tmp_path / "good.npz"
    res.save(good)
    data = good.read_bytes()
    path = tmp_path / f"{kind}.npz"
    if kind == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "flipped":
        raw = bytearray(data)
        raw[len(raw) // 3] ^= 0xFF  # inside a compressed entry: the zip's CRC catches it
        path.write_bytes(bytes(raw))
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("time,value\n0,1\n")
    elif kind == "npy":
        with open(path, "wb") as f:
            np.save(f, np.arange(4.0))
    elif kind == "foreign":
        with open(path, "wb") as f:
            np.savez(f, x=np.arange(3.0), y=np.ones(2))
    elif kind == "bad meta":
        with open(path, "wb") as f:
            np.savez(f, t=np.arange(3.0), _meta=np.array("not json"))
    elif kind == "missing signal":
        with open(path, "wb") as f:
            np.savez(f, t=np.arange(3.0), _meta=np.array('{"signals": ["a.y"], "aliases": {}, "info": {}}'))
    return path


@pytest.mark.parametrize(
    "kind, what",
    [
        ("truncated", r"is not an npz file written by Result\.save \(BadZipFile"),
        ("flipped", r"is damaged \((BadZipFile|error)"),
        ("empty", r"is not an npz file written by Result\.save \(EOFError"),
        ("text", r"is not an npz file written by Result\.save"),
        ("npy", r"holds a single \.npy array"),
        ("foreign", r"is not a Result written by Result\.save: it has no '_meta' entry \(its entries: x, y\)"),
        ("bad meta", r"its '_meta' entry is not the metadata Result\.save writes"),
        ("missing signal", r"entries 'sig:a\.y' listed in its metadata are missing"),
    ],
)
def test_load_of_a_file_that_is_not_a_result_names_it_and_what_is_wrong(res, tmp_path, kind, what):
    path = _damaged(tmp_path, res, kind)
    # before: BadZipFile, EOFError, numpy's allow_pickle hint, KeyError '_meta', ...
    with pytest.raises(ValueError, match=rf"^Result\.load: {re.escape(str(path))} .*{what}"):
        Result.load(path)


def test_load_of_a_missing_file():
    with pytest.raises(FileNotFoundError, match=r"Result\.load: no file '/nonexistent/run\.npz'"):
        Result.load("/nonexistent/run.npz")
