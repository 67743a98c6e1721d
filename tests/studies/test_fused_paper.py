"""The hand-fused paper loop of the ``bench`` study integrates exactly the compiled diagram.

The fused loop keeps every kernel's operand order, the RK4 stage and update
sums in the engine's order, the same counter-based noise and the same
stage-exact delay lines, so its ``q`` and ``q_hat`` must equal the compiled
engine's bit for bit: any difference is an equation or a semantic (delay
stage, held reference, noise index, observer start) that differs, not
rounding. The runs cover the observer's start at ``2d`` and the wrap of both
ring buffers (``d``, ``2d``); the second also switches the reference twice.
"""

from __future__ import annotations

import numpy as np
import pytest

from studies.fused_paper import fused_params, run_fused
from systems import compiler
from systems.maglev.loops import paper_loop, pulse_reference


def _both(loop, t_final, dt, every):
    t, q, q_hat = run_fused(loop, t_final, dt, record_every=every)
    res = compiler.compile_diagram(loop).simulate(t_final, dt, record=["q", "q_hat"], record_every=every)
    return (t, q, q_hat), res


@pytest.mark.slow
def test_fused_equals_compiled_at_the_bench_step():
    loop = paper_loop("state-feedback", noise=0.003)
    dt = loop.tuning.eps / 300
    (t, q, q_hat), res = _both(loop, 0.2, dt, 10)
    assert t.size == res.t.size == 1801
    np.testing.assert_array_equal(t, res.t)
    np.testing.assert_array_equal(q, res["q"])
    np.testing.assert_array_equal(q_hat, res["q_hat"])
    # the observer has started and moved: the comparison is not of constants
    assert np.ptp(q_hat[t > 2 * loop.tuning.d]) > 0.0


@pytest.mark.slow
def test_fused_equals_compiled_with_reference_steps_and_another_seed():
    ref = pulse_reference(period=0.1, delay=0.05)
    loop = paper_loop("state-feedback", noise=0.003, seed=7, reference=ref)
    dt = loop.tuning.eps / 30
    (t, q, q_hat), res = _both(loop, 0.3, dt, 1)
    np.testing.assert_array_equal(q, res["q"])
    np.testing.assert_array_equal(q_hat, res["q_hat"])
    assert np.ptp(q) > 1e-4  # the ball followed the reference steps


def test_fused_params_refuses_loops_it_does_not_cover():
    with pytest.raises(ValueError, match="state-feedback"):
        fused_params(paper_loop("sensorless", noise=0.003))
    with pytest.raises(ValueError, match="KKL"):
        fused_params(paper_loop("state-feedback", observer="luenberger"))
    with pytest.raises(ValueError, match="quantization"):
        fused_params(paper_loop("state-feedback", quantum=1e-3))
