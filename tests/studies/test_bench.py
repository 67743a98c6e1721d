"""The benchmark's bound of the interpreted engine counts the calls the engine makes and leaves the blocks as they were."""

from __future__ import annotations

import numpy as np
import pytest

from blocks import LowPass, Sine
from studies.bench import interpreted_bound
from systems import Diagram, simulate


def _diagram() -> Diagram:
    d = Diagram()
    d.add("s", Sine(1.0, 5.0))
    d.add("lp", LowPass(20.0))
    d.connect("s.y", "lp.u")
    return d


def test_bound_counts_the_calls_of_the_step_semantics_and_restores_the_kernels():
    d = _diagram()
    before = simulate(d, 0.01, 1e-3, engine="interpreted")
    steps = 5
    res = interpreted_bound(d, steps, 1e-3, 1)
    # per rk4 step: the sine at 4 stages (the filter reads it), the filter's output at stage 0 only
    # (nobody reads it), its derivative at 4 stages; the final instant k = n runs stage 0 outputs only
    assert res["calls_per_step"] == pytest.approx((steps * (4 + 1 + 4) + 2) / (steps + 1), rel=1e-12)
    assert res["floor_us_per_step"] > 0 and res["noop_us_per_step"] > 0
    for name in ("s", "lp"):
        blk = d.blocks[name]
        assert not {"output", "derivative", "update", "guard"} & set(vars(blk))
    after = simulate(d, 0.01, 1e-3, engine="interpreted")
    assert np.array_equal(before["lp.y"], after["lp.y"])
