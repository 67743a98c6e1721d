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


@pytest.mark.slow
def test_the_sweep_section_measures_every_executor_on_warmed_workers():
    from studies.bench import SETTINGS, sweep_rows, sweep_scaling

    cfg = SETTINGS.resolve({"sweep_runs": 6, "sweep_t": 0.05, "sweep_workers": 2})
    res = sweep_scaling(cfg)
    for name in ("in_process", "processes", "dask"):
        assert res[f"sweep_{name}_cases_per_s"] > 0 and res[f"sweep_{name}_overhead_ms_per_task"] > 0
    # each worker of a pool took one warm-up case: the timed sweep compiles nothing
    assert res["sweep_processes_warmed_workers"] == res["sweep_dask_warmed_workers"] == 2
    assert res["sweep_processes_speedup"] == res["sweep_processes_cases_per_s"] / res["sweep_in_process_cases_per_s"]
    assert [row[2] for row in sweep_rows(res)].count(">= 1.8") == 1
