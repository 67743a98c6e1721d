"""Result to pandas, CSV and xarray, its entries ``"c.y[1]"``, and its scope ``Result.plot``."""

from __future__ import annotations

import csv
import sys

import numpy as np
import pytest

from blocks import Block, Constant, Gain, Integrator, Sine
from systems import Diagram, Result, simulate, simulate_batch


class Cart(Block):
    """x'' = f: position and speed, with their units declared."""

    output_units = {"q": "m", "v": "m/s"}

    def __init__(self):
        super().__init__(
            inputs={"f": 1}, outputs={"q": 1, "v": 1}, state="continuous", x0=[0.0, 0.0], feedthrough=False
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]
        y[1] = x[1]

    @staticmethod
    def derivative(t, x, u, p, dx):
        dx[0] = x[1]
        dx[1] = u[0]


def diagram() -> Diagram:
    d = Diagram()
    d.add("f", Sine(1.0, 2.0))
    d.add("cart", Cart())
    d.add("c", Constant([1.0, -2.0, 0.5]))
    d.add("i", Integrator([0.0, 1.0, 2.0]))
    d.add("k", Gain(2.0))
    d.connect("f.y", "cart.f")
    d.connect("c.y", "i.u")
    d.connect("cart.q", "k.u")
    return d


@pytest.fixture(scope="module")
def res():
    return simulate(diagram(), 0.5, 0.01, engine="interpreted", record=["cart.q", "i.y", "k.y", "f.y"])


def test_record_names_are_the_ones_recorded(res):
    assert res.signals == ["cart.q", "i.y", "k.y", "f.y"]
    r = simulate(diagram(), 0.1, 0.01, engine="interpreted", record=["cart.f", "i.y[2]", "k.u"])
    # cart.f is f.y, k.u is cart.q: each recorded under the name given
    assert r.signals == ["cart.f", "i.y[2]", "k.u"]
    assert np.array_equal(r["f.y"], r["cart.f"]) and np.array_equal(r["cart.q"], r["k.u"])


def test_entries_of_a_recorded_vector(res):
    assert np.array_equal(res["i.y[1]"], res["i.y"][:, 1])
    assert "i.y[2]" in res and "i.y[3]" not in res and "k.y[1]" not in res
    assert np.array_equal(res["k.y[0]"], res["k.y"])  # the one entry of a scalar, as in a diagram
    with pytest.raises(KeyError, match=r"signal 'i.y\[3\]' was not recorded"):
        res["i.y[3]"]


def test_to_pandas_columns_index_and_attrs(res):
    df = res.to_pandas()
    assert df.columns.tolist() == ["cart.q", "i.y[0]", "i.y[1]", "i.y[2]", "k.y", "f.y"]
    assert df.index.name == "t" and np.array_equal(df.index.to_numpy(), res.t)
    np.testing.assert_array_equal(df["i.y[2]"].to_numpy(), res["i.y"][:, 2])
    np.testing.assert_array_equal(df["cart.q"].to_numpy(), res["cart.q"])
    assert df.attrs["dt"] == 0.01 and df.attrs["engine"] == "interpreted" and df.attrs["units"] == {"cart.q": "m"}
    assert res.to_pandas(["k.y"]).columns.tolist() == ["k.y"]


def test_a_stacked_batch_is_indexed_by_run_and_time():
    batch = simulate_batch(diagram(), 0.1, 0.01, params={"k.k": [1.0, 3.0]}, stack=True, engine="interpreted")
    df = batch.to_pandas(["k.y", "i.y"])
    assert df.index.names == ["run", "t"] and len(df) == 2 * 11
    np.testing.assert_array_equal(df.loc[1]["k.y"].to_numpy(), batch["k.y"][1])
    np.testing.assert_array_equal(df.loc[0]["i.y[1]"].to_numpy(), batch["i.y"][0, :, 1])
    assert np.array_equal(batch["i.y[1]"], batch["i.y"][:, :, 1])  # an entry of a stacked vector
    ds = batch.to_xarray(["k.y", "i.y"])
    assert ds["i.y"].dims == ("run", "t", "i.y_entry") and ds["k.y"].shape == (2, 11)


def test_to_csv_reads_back_exactly(res, tmp_path):
    path = tmp_path / "run.csv"
    res.to_csv(path)
    with open(path) as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", "cart.q", "i.y[0]", "i.y[1]", "i.y[2]", "k.y", "f.y"]
    table = np.array(rows[1:], dtype=float)
    np.testing.assert_array_equal(table[:, 0], res.t)
    np.testing.assert_array_equal(table[:, 1:], res.to_pandas().to_numpy())
    import pandas as pd

    back = pd.read_csv(path, index_col="t")
    np.testing.assert_array_equal(back.to_numpy(), res.to_pandas().to_numpy())


def test_to_xarray(res):
    ds = res.to_xarray()
    assert ds["i.y"].dims == ("t", "i.y_entry") and ds["cart.q"].dims == ("t",)
    np.testing.assert_array_equal(ds["t"].to_numpy(), res.t)
    np.testing.assert_array_equal(ds["i.y"].to_numpy(), res["i.y"])
    assert ds.attrs["method"] == "rk4"


def test_without_pandas_the_error_names_the_extra(res, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas then raises ImportError
    with pytest.raises(ImportError, match=r'Result.to_pandas needs pandas.*pip install "levitas\[tables\]"'):
        res.to_pandas()


def test_plot_one_axis_per_signal_time_in_seconds_units(res):
    fig = res.plot(["cart.q", "i.y", "k.y"])
    assert len(fig.axes) == 3
    assert [ax.get_ylabel() for ax in fig.axes] == ["cart.q [m]", "i.y", "k.y"]
    assert fig.axes[-1].get_xlabel() == "t [s]"
    lines = fig.axes[1].get_lines()
    assert [ln.get_label() for ln in lines] == ["i.y[0]", "i.y[1]", "i.y[2]"]
    np.testing.assert_array_equal(lines[2].get_ydata(), res["i.y"][:, 2])
    np.testing.assert_array_equal(lines[2].get_xdata(), res.t)


def test_plot_groups_and_legends_off_the_data(res, tmp_path):
    fig = res.plot(groups={"cart": ["cart.q", "k.y"], "integrals": ["i.y[0]", "i.y[2]"]}, units={"k.y": "N"})
    assert [ax.get_title(loc="left") for ax in fig.axes] == ["cart", "integrals"]
    assert fig.axes[0].get_ylabel() == "m, N" and fig.axes[1].get_ylabel() == ""  # the legends name the signals
    fig.savefig(tmp_path / "scope.png")
    fig.draw_without_rendering()  # lays the figure out
    for ax in fig.axes:
        legend = ax.get_legend()
        assert legend is not None
        # the legend is right of the axes: it covers no data
        assert legend.get_window_extent().x0 >= ax.get_window_extent().x1
    assert (tmp_path / "scope.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_errors_name_the_signal(res):
    with pytest.raises(KeyError, match=r"signal 'cart.z' was not recorded \(did you mean 'cart.q'"):
        res.plot(["cart.z"])
    with pytest.raises(ValueError, match="signals .* or groups"):
        res.plot(["k.y"], groups=[["k.y"]])
    with pytest.raises(ValueError, match="nothing to draw"):
        res.plot(groups=[[]])


def test_a_result_saved_and_loaded_keeps_units(res, tmp_path):
    res.save(tmp_path / "r.npz")
    assert Result.load(tmp_path / "r.npz").info["units"] == {"cart.q": "m"}
