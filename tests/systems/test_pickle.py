"""Blocks and diagrams pickle, checks and all, so that a diagram can go to another process.

A sweep sends builders (``studies.sweep.Builder``), but a user with a dask cluster or a
``ProcessPoolExecutor`` of their own sends diagrams: the copy must run as the original does and
refuse, as the original does, an override its blocks' checks reject.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import blocks.catalogue
import blocks.maglev.catalogue
from blocks import PID, DiscretePID, LowPass
from systems import simulate
from systems.maglev.loops import paper_loop
from systems.maglev.observer import SIMULATION_TUNING
from systems.maglev.sensorless_loop import sensorless_loop

CATALOGUE = {**blocks.catalogue.EXAMPLES, **blocks.maglev.catalogue.EXAMPLES}


@pytest.mark.parametrize("name", sorted(CATALOGUE))
def test_every_catalogue_block_pickles_with_its_parameters_and_checks(name):
    blk = CATALOGUE[name]()
    copy = pickle.loads(pickle.dumps(blk))
    assert type(copy) is type(blk)
    np.testing.assert_array_equal(copy.p, blk.p)
    assert copy.param_index == blk.param_index
    assert {n: c.valid for n, c in copy.param_checks.items()} == {n: c.valid for n, c in blk.param_checks.items()}


def test_an_unpickled_block_refuses_the_overrides_the_original_refuses():
    copy = pickle.loads(pickle.dumps(LowPass(a=2.0)))
    with pytest.raises(ValueError, match=r"LowPass: parameter a must be > 0, got -1"):
        copy.with_params(a=-1.0)
    pid = pickle.loads(pickle.dumps(PID(kp=1.0, limits=(-1.0, 1.0))))
    with pytest.raises(ValueError, match="lower < upper"):
        pid.with_params(lower=2.0)
    dpid = pickle.loads(pickle.dumps(DiscretePID(kp=1.0, kd=0.1, N=10.0, sample_period=0.1, method="forward")))
    with pytest.raises(ValueError, match="N sample_period < 2"):
        dpid.with_params(N=30.0)


# each loop at a step its delays are whole numbers of: the paper's eps / 300, the scheme's 1e-4 s
@pytest.mark.parametrize(
    ("build", "dt"),
    [(paper_loop, SIMULATION_TUNING.eps / 300), (sensorless_loop, 1e-4)],
    ids=["paper_loop", "sensorless_loop"],
)
def test_an_unpickled_loop_runs_bitwise_as_the_original(build, dt):
    loop = build()
    copy = pickle.loads(pickle.dumps(loop))
    a, b = (simulate(d, t_final=200 * dt, dt=dt, engine="interpreted") for d in (loop, copy))
    assert a.signals == b.signals and len(a.signals) > 3
    for name in a.signals:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
