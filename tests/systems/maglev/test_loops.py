"""The paper's closed loops: state-feedback regulation, wiring, and what the other loops do."""

from __future__ import annotations

import control
import numpy as np
import pytest

from blocks import Step, Sum
from blocks.maglev import SIMULATION_PARAMS
from systems import SimulationError
from systems.maglev.loops import IDA_PBC_GAINS, REFERENCE_HIGH, experiment_loop, paper_loop, pulse_reference
from systems.maglev.observer import EXPERIMENT_TUNING, SIMULATION_TUNING

pytestmark = pytest.mark.slow  # the paper's loops, compiled and run for seconds

P = SIMULATION_PARAMS
DT = SIMULATION_TUNING.eps / 20


def _linear_closed_loop() -> control.StateSpace:
    """IDA-PBC with true states, linearized about (lambda*, q, 0); inputs (q_ref, s), output q.

    With u = R i - Kp ((lam - lam*) / alpha + q - q_ref) - (alpha / m + Kp) p + s the resistive drop
    cancels and lambda^2 / 2k is the only nonlinearity, so the model holds for any operating q.
    """
    Kp, alpha = IDA_PBC_GAINS["Kp"], IDA_PBC_GAINS["alpha"]
    kk = P.flux_eq / P.k
    A = [[-Kp / alpha, -Kp, -(alpha / P.m + Kp)], [0.0, 0.0, 1.0 / P.m], [kk, 0.0, 0.0]]
    B = [[Kp, 1.0], [0.0, 0.0], [0.0, 0.0]]
    return control.ss(A, B, [[0.0, 1.0, 0.0]], [[0.0, 0.0]])


@pytest.fixture(scope="module")
def state_feedback_run():
    loop = paper_loop("state-feedback")  # default pulse: 0 until 1 s, then -1 mm and 0 for 2 s each
    return loop.run(5.0, DT, record=["q", "q_ref", "u", "u_C", "q_hat"])


def test_state_feedback_ida_pbc_regulates_each_level_of_the_pulse(state_feedback_run):
    res = state_feedback_run
    t, q, ref = res.t, res["q"], res["q_ref"]
    assert set(np.unique(ref)) == {0.0, REFERENCE_HIGH}
    for t0, t1, level in ((2.75, 3.0, REFERENCE_HIGH), (4.75, 5.0, 0.0)):
        m = (t >= t0) & (t < t1)
        assert np.all(ref[m] == level)
        # closed-loop poles -4.0 and -1.0 +- 97.9j: 1.75 s after the step the oscillatory pair still
        # leaves e^{-1.75} of its swing, 0.75 % of the step in the linear model (and measured, both levels).
        assert np.max(np.abs(q[m] - level)) < 0.02e-3


def test_state_feedback_loop_matches_its_linearization(state_feedback_run):
    res = state_feedback_run
    probing = res["u"] - res["u_C"]
    resp = control.forced_response(_linear_closed_loop(), res.t, np.vstack([res["q_ref"], probing]))
    q_lin = np.squeeze(resp.outputs)
    # the neglected term (lam - lam*)^2 / 2k is ~1 % of the linear force in the transients (flux swings
    # of ~4e-3 Wb against lam* = 0.103 Wb); measured max deviation 1.0e-6 m, 0.1 % of the 1 mm step.
    assert np.max(np.abs(res["q"] - q_lin)) < 5e-6
    poles = control.poles(_linear_closed_loop())
    assert np.all(poles.real < 0) and np.max(poles.real) == pytest.approx(-1.0093, abs=1e-3)


def test_sensorless_loop_is_wired_to_the_estimates():
    loop = paper_loop("sensorless", noise=0.003, observer="luenberger")
    wiring = dict((dst, src) for src, dst in loop.connections)
    assert wiring["ctrl.lam"] == "obs.lam_hat" and wiring["ctrl.q"] == "obs.q_hat"
    assert wiring["ctrl.p"] == "obs.p_hat" and wiring["ctrl.R"] == "obs.R_hat"
    assert wiring["ctrl.i"] == "sensor.i_meas" and wiring["obs.i"] == "sensor.i_meas"
    assert wiring["obs.u"] == "u.y" and wiring["ball.u"] == "u.y"  # the observer sees u_C + s
    assert loop.tuning.momentum == "luenberger"
    sf = dict((dst, src) for src, dst in paper_loop("state-feedback").connections)
    assert sf["ctrl.lam"] == "ball.lam" and sf["ctrl.R"] == "R.y" and sf["ctrl.i"] == "ball.i"


def test_sensorless_loop_with_the_published_gains_leaves_the_domain():
    # Measured, not tuned away (docs/paper.md): certainty equivalence closes a loop through the probing
    # band -- u_C takes (alpha/m + Kp) gamma_p = 1.8e4 V/m of yv_hat through p_hat, and yv_hat's ripple
    # at the probing frequency then modulates y itself -- and q_hat lags q by about d = 33 ms. With the
    # default initial estimates the ball reaches the magnet at t = 0.11 s.
    loop = paper_loop("sensorless")
    with pytest.raises(SimulationError, match="reached the magnet") as err:
        loop.run(0.5, DT, record=["q", "q_hat"])
    assert err.value.t < 0.3


def test_experiment_loop_runs_with_the_rig_tuning():
    loop = experiment_loop()
    dt = EXPERIMENT_TUNING.suggest_dt(1.0)
    assert dt == pytest.approx(0.03 / 20)
    wiring = dict((dst, src) for src, dst in loop.connections)
    assert wiring["ctrl.q"] == "ball.q" and wiring["obs.i"] == "sensor.i_meas"
    res = loop.run(3.0, dt, record=["q", "q_ref", "R_hat", "q_hat"])
    q = res["q"]
    assert np.all(np.abs(q) < 2e-3)  # the ball stays levitated
    # Measured: the printed law on this voltage-driven model is slow -- the coil's time constant
    # k / (R (c - q)) = 0.6 s and the mechanical poles of s^2 + gamma1 s + gamma2 (-0.009 and -340 /s)
    # -- so q is still 0.42 mm short of the -1 mm level at the end of its 2 s hold (docs/paper.md).
    assert abs(q[-1] - REFERENCE_HIGH) > 0.3e-3


def test_loop_builders_reject_bad_input():
    with pytest.raises(ValueError, match="paper_loop: mode must be 'state-feedback' or 'sensorless', got 'open'"):
        paper_loop("open")
    with pytest.raises(ValueError, match="paper_loop: observer must be 'kkl' or 'luenberger', got 'ekf'"):
        paper_loop(observer="ekf")
    with pytest.raises(ValueError, match=r"paper_loop: unknown gains \['kp'\]; valid: \['Kp', 'alpha'\]"):
        paper_loop(gains={"kp": 1.0})
    with pytest.raises(ValueError, match="paper_loop: parameter noise must be >= 0"):
        paper_loop(noise=-0.003)
    with pytest.raises(TypeError, match="reference must be a block with one scalar output and no input"):
        paper_loop(reference=-1e-3)
    with pytest.raises(TypeError, match="or one scalar input"):
        paper_loop(reference=Sum("++"))
    with pytest.raises(ValueError, match=r"experiment_loop: unknown gains \['Kd'\]"):
        experiment_loop(gains={"Kd": 1.0})
    with pytest.raises(ValueError, match="at least 20; use dt = "):
        paper_loop().run(1.0, 1e-3)
    loop = paper_loop(reference=Step(0.5, 0.0, -5e-4))
    assert loop.exposed_outputs["q_ref"] == "ref.y"
    assert pulse_reference(period=2.0).param("period") == 2.0
