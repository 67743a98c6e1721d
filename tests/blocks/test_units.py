"""Port units: declared once by a block, shown in the catalogue, carried by a run to its plot."""

from __future__ import annotations

import numpy as np
import pytest

from blocks import Block, Constant
from blocks.catalogue import describe
from blocks.maglev import SIMULATION_PARAMS, FluxObserver
from systems import Diagram, simulate


class Scale(Block):
    """y = 2 u, in volts from amperes."""

    def __init__(self) -> None:
        super().__init__(inputs={"u": 1}, outputs={"y": 1}, units={"u": "A", "y": "V"})

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = 2.0 * u[0]


def test_units_name_ports_and_are_strings():
    with pytest.raises(ValueError, match=r"units name unknown port 'z'; ports are \['u', 'y'\]"):
        Block(inputs={"u": 1}, outputs={"y": 1}, units={"z": "m"})
    with pytest.raises(ValueError, match="unit of port 'y' must be a non-empty string"):
        Block(inputs={"u": 1}, outputs={"y": 1}, units={"y": 3})


def test_catalogue_shows_the_units_of_the_paper_blocks():
    row = describe(FluxObserver(SIMULATION_PARAMS, 8000.0))
    assert row["inputs"] == "`u`[1] [V], `y`[1] [A], `yv_hat`[1] [m], `R_hat`[1] [Ohm]"
    assert row["outputs"] == "`lam_hat`[1] [Wb]"


def test_a_run_carries_the_declared_units_to_the_plot_axes():
    d = Diagram()
    d.add("c", Constant(1.5))
    d.add("s", Scale())
    d.connect("c.y", "s.u")
    res = simulate(d, t_final=0.01, dt=1e-3, record=["s.y", "c.y"], engine="interpreted")
    assert res.info["units"] == {"s.y": "V"}
    np.testing.assert_array_equal(res["s.y"], 3.0)
    fig = res.plot(["s.y"])
    assert fig.axes[0].get_ylabel() == "s.y [V]"
