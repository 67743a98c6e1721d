"""Sample-hit semantics of discrete blocks, the same in both engines."""

import numpy as np
import pytest

from blocks import Constant, CurrentSensor, UniformNoise
from blocks.rng import uniform01
from systems import Diagram, simulate

ENGINES = ["interpreted", "compiled"]


def _sensor_diagram(period):
    d = Diagram()
    d.add("i", Constant(0.0))
    d.add("sensor", CurrentSensor(noise=1.0, seed=7, sample_period=period))
    d.add("held", UniformNoise(-1.0, 1.0, sample_period=period, seed=7))
    d.connect("i.y", "sensor.i")
    return d


@pytest.mark.parametrize("engine", ENGINES)
def test_unheld_sensor_noise_changes_at_sample_hits(engine):
    dt, n = 1e-3, 10
    res = simulate(_sensor_diagram(n * dt), 0.05, dt, engine=engine, record=["sensor.i_meas", "held.y"])
    meas = res["sensor.i_meas"]
    changes = np.flatnonzero(np.diff(meas)) + 1
    # a draw per sample period: the value changes exactly at steps 10, 20, ... (x[k] holds over a whole period)
    np.testing.assert_array_equal(changes, np.arange(n, meas.size, n))
    # and draw j is sample j of the seed's stream, as for a held noise source with the same seed and period
    held = res["held.y"]
    np.testing.assert_array_equal(np.flatnonzero(np.diff(held)) + 1, changes)
    first = -1.0 + 2.0 * uniform01(7.0, 0.0)
    assert abs(held[0] - first) < 1e-15


@pytest.mark.parametrize("engine", ENGINES)
def test_unheld_sensor_every_step(engine):
    res = simulate(_sensor_diagram(None), 0.01, 1e-3, engine=engine, record=["sensor.i_meas"])
    meas = res["sensor.i_meas"]
    assert np.all(np.diff(meas) != 0.0)  # a fresh draw at every step
