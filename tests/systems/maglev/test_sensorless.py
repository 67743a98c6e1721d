"""The flux-based sensorless loop (issue 6): it holds the ball, state feedback tracks, errors, engines.

One diagram structure per mode: the sensorless loop (a 3 s compiled run, and a short run on both
engines), the state-feedback loop (1 s, interpreted). Noise, seeds, references and initial estimates
are parameters, so they do not recompile.
"""

from __future__ import annotations

import numpy as np
import pytest

from blocks.maglev import SIMULATION_PARAMS
from systems import SimulationError
from systems.maglev.loops import REFERENCE_HIGH, pulse_reference
from systems.maglev.observer import SIMULATION_TUNING, AdaptiveObserver
from systems.maglev.sensorless import SENSORLESS_TUNING, SensorlessObserver, SensorlessTuning
from systems.maglev.sensorless_loop import sensorless_loop

pytestmark = pytest.mark.slow  # whole sensorless loops, compiled and run for seconds

P = SIMULATION_PARAMS
T = SENSORLESS_TUNING
DT = 1e-4  # eps / 100
NOISE = 0.003  # the paper's uniform current noise half-width [A]


@pytest.fixture(scope="module")
def hold_run():
    # the default pulse: 0 until 1 s, then -1 mm (until 3 s); fresh 3 mA noise every step
    loop = sensorless_loop(noise=NOISE, seed=1, noise_period=DT)
    return loop.run(3.0, DT, record=["q", "q_ref", "q_hat", "R_hat", "lam", "lam_hat"], engine="compiled")


def test_sensorless_loop_holds_the_ball_and_tracks(hold_run):
    res = hold_run
    t, q, ref = res.t, res["q"], res["q_ref"]
    assert t[-1] == pytest.approx(3.0)  # the run went through: the ball never reached the magnet
    # held well away from the magnet (q < c = 5 mm) and from falling: within [-3, +2] mm
    assert q.max() < P.c - 3e-3 and q.min() > -3e-3
    hold = (t >= 2.0) & (t < 3.0 - 1e-9)  # the second half of the -1 mm level (it ends at 3 s)
    assert np.all(ref[hold] == REFERENCE_HIGH)
    # The design study measured about 0.1 mm tracking RMS; its main term is the position-estimate
    # error the remaining flux error leaves (next test), which the final gain L1 = 1 /s removes slowly.
    assert np.sqrt(np.mean((q[hold] - ref[hold]) ** 2)) < 0.2e-3
    # the integral acts on q_hat: on average it sits on the reference (30 um: the sensor noise's mean over
    # the hold is ~1 um, the rest the integrator's lag behind the slowly drifting flux-error bias)
    assert abs(np.mean(res["q_hat"][hold] - ref[hold])) < 3e-5


def test_sensorless_position_error_is_what_the_flux_error_predicts(hold_run):
    res = hold_run
    hold = (res.t >= 2.0) & (res.t < 3.0 - 1e-9)
    q, qh, lam, lam_hat = (res[k][hold] for k in ("q", "q_hat", "lam", "lam_hat"))
    # x2f = y / lam_hat + eps S db / lam_a with y = lam x2 + noise: q_hat - q = x2 (lam - lam_hat) / lam_hat
    # plus the correction (zero mean over whole periods) and the current noise k n / lam_hat (uniform,
    # half-width 1.9e-4 m, fresh every step: its mean over 1e4 steps has std 1.1e-6 m). 5 um absolute.
    predicted = (q - P.c) * (lam - lam_hat) / lam_hat
    assert abs(np.mean(qh - q) - np.mean(predicted)) < 5e-6
    assert abs(np.mean(predicted)) > 1e-5  # a real, visible flux error, not 0 = 0


def test_sensorless_loop_resistance_estimate_moves_to_the_true_value(hold_run):
    R_hat = hold_run["R_hat"]
    assert R_hat[0] == T.R0 == 2.0
    # from 0.52 Ohm off to within a tenth of that (measured: 0.02-0.034 Ohm off in the hold, noise and
    # the slowly decaying flux error; the final gain rho1 = 39 keeps the noise out, slowly)
    assert abs(R_hat[-1] - P.R) < 0.1 * abs(T.R0 - P.R)
    hold = (hold_run.t >= 2.0) & (hold_run.t < 3.0 - 1e-9)
    assert np.max(np.abs(R_hat[hold] - P.R)) < 0.1 * abs(T.R0 - P.R)


def test_state_feedback_mode_tracks_the_reference():
    # -1 mm from 0.2 s on; the averaged closed loop has its poles at -60 (triple) and -40 /s, so 0.5 s
    # after the step its transient is e^-20 of the step. What is left is the ball's own ripple at the
    # probing frequency, eps A0 db / (2 pi lam*) = 3.8 um (FluxPosition's derivation) times the loop's
    # |H| ~ 0.98 at that frequency; the integral removes the mean force of the probing.
    loop = sensorless_loop("state-feedback", reference=pulse_reference(delay=0.2, period=2.0))
    res = loop.run(1.0, DT, record=["q", "q_ref"], engine="interpreted")
    t, e = res.t, res["q"] - res["q_ref"]
    ripple = T.eps * T.A0 * T.db(P.g) / (2 * np.pi * P.flux_eq)
    late = t >= 0.7
    assert np.all(res["q_ref"][late] == REFERENCE_HIGH)
    assert np.max(np.abs(e[late])) < 1.2 * ripple  # measured 3.79 um
    assert abs(np.mean(e[late])) < 0.01 * ripple  # no steady error: integral action
    wiring = dict((dst, src) for src, dst in loop.connections)
    assert wiring["ctrl.lam"] == "ball.lam" and wiring["ctrl.q"] == "ball.q" and wiring["ctrl.R"] == "R.y"


def test_sensorless_loop_wiring():
    loop = sensorless_loop(noise=NOISE)
    wiring = dict((dst, src) for src, dst in loop.connections)
    assert wiring["ctrl.lam"] == "obs.lam_a" and wiring["ctrl.q"] == "obs.q_hat" and wiring["ctrl.p"] == "obs.p_f"
    assert wiring["ctrl.R"] == "obs.R_hat" and wiring["ctrl.i"] == "sensor.i_meas"
    assert wiring["obs.u"] == "u.y" and wiring["obs.i"] == "sensor.i_meas"
    assert isinstance(loop.blocks["obs"], SensorlessObserver)
    # without the p_f filter the controller reads the KKL output; with a warm-up it reads switches
    assert dict((d, s) for s, d in sensorless_loop(filter_p=False).connections)["ctrl.p"] == "obs.p_hat"
    warm = dict((d, s) for s, d in sensorless_loop(warmup=1.0).connections)
    assert warm["ctrl.lam"] == "sw_lam.y" and warm["sw_lam.u1"] == "ball.lam" and warm["sw_lam.u2"] == "obs.lam_a"
    assert sensorless_loop(integral=False).blocks["ctrl"].param("ki") == 0.0


def test_sensorless_loop_rejects_bad_input_by_name():
    with pytest.raises(ValueError, match="sensorless_loop: mode must be 'sensorless' or 'state-feedback', got 'open'"):
        sensorless_loop("open")
    with pytest.raises(
        ValueError, match=r"sensorless_loop: voltage must be one of \('applied', 'commanded', 'u_C'\), got 'measured'"
    ):
        sensorless_loop(voltage="measured")
    with pytest.raises(ValueError, match="sensorless_loop: warmup .* mode must be 'sensorless'"):
        sensorless_loop("state-feedback", warmup=1.0)
    with pytest.raises(ValueError, match="sensorless_loop: parameter warmup must be >= 0"):
        sensorless_loop(warmup=-1.0)
    with pytest.raises(ValueError, match="sensorless_loop: parameter noise must be >= 0"):
        sensorless_loop(noise=-NOISE)
    with pytest.raises(ValueError, match=r"sensorless_loop: unknown gains \['kp'\]"):
        sensorless_loop(gains={"kp": 1.0})
    with pytest.raises(TypeError, match="sensorless_loop: tuning must be a SensorlessTuning"):
        sensorless_loop(tuning=SIMULATION_TUNING)
    # an estimator with the observer's ports but not the outputs this controller reads
    paper_obs = AdaptiveObserver(P, SIMULATION_TUNING)
    with pytest.raises(
        ValueError, match=r"sensorless_loop: the estimator AdaptiveObserver lacks outputs \['lam_a', 'p_f'\]"
    ):
        sensorless_loop(estimator=paper_obs)
    # ... which is fine when the controller reads the true states
    assert sensorless_loop("state-feedback", estimator=AdaptiveObserver(P, SIMULATION_TUNING)).blocks["obs"].kind


def test_check_dt_refuses_a_step_that_does_not_divide_d():
    # d = eps = 0.01 s: dt = eps / 20.5 gives 20.5 steps per d (and 41 per 2d)
    bad = T.eps / 20.5
    with pytest.raises(ValueError, match=r"SensorlessTuning: d = 0.01 s is 20.5 steps of dt = .*whole number of steps"):
        T.check_dt(bad)
    # with n = 2, d = 41 steps and 2d = 82: the same dt is fine
    T.with_(n=2).check_dt(bad)
    with pytest.raises(ValueError, match="at least 20"):
        T.check_dt(1e-3)  # 10 steps per probing period
    T.check_dt(DT)
    T.check_dt(T.eps / 20)
    loop = sensorless_loop()
    with pytest.raises(ValueError, match="d = 0.01 s is 20.5 steps"):
        loop.run(0.1, bad)  # a loop run checks before simulating
    with pytest.raises(ValueError, match="d = 0.01 s is 20.5 steps"):
        SensorlessObserver(P).check_dt(bad)


def test_compiled_equals_interpreted_on_the_sensorless_loop():
    loop = sensorless_loop(noise=NOISE, seed=4, noise_period=DT)
    a = loop.run(0.05, DT, engine="interpreted")
    b = loop.run(0.05, DT, engine="compiled")
    assert a.info["engine"] == "interpreted" and b.info["engine"] == "compiled"
    assert a.signals == b.signals and len(a.signals) > 25
    np.testing.assert_array_equal(a.t, b.t)
    # systems.compiler replays the interpreted step loop operation by operation (numba without fastmath):
    # bitwise equal, every signal, noise included (measured; 1e-12 relative would be the fallback claim)
    for name in a.signals:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_demod_ablation_builds_and_runs():
    tuning = T.with_(position="demod")
    assert isinstance(tuning, SensorlessTuning) and tuning.position == "demod"
    obs = SensorlessObserver(P, tuning)
    wiring = dict((dst, src) for src, dst in obs.connections)
    # the controller's position and the momentum observer come from Prop. 1's demodulation of y ...
    assert wiring["momentum.yv_hat"] == "yv.yv_hat" and wiring["q_hat.u"] == "yv.yv_hat"
    assert wiring["theta2.Y"] == "Y.y" and wiring["theta2.phi"] == "probe_d.S"
    # ... while the flux error still comes from x2f
    assert wiring["x_delay.u"] == "pos.x2f" and wiring["lt.x2f"] == "pos.x2f"
    loop = sensorless_loop(tuning=tuning)
    # Measured, the ablation's cost: the demodulated position, a window 2d behind and jittering, reaches
    # the controller both directly (k2) and through the KKL's feedthrough gamma_p yv_hat (k3 gamma_p =
    # 3.4e4 V/m); within tens of ms of the estimator's start (2d = 0.02 s) u_C swings by tens of volts
    # and the ball reaches the magnet (at t = 0.049 s). x2f has no such lag (the default loop holds).
    with pytest.raises(SimulationError, match="reached the magnet") as err:
        loop.run(0.3, DT, record=["q", "q_hat", "yv_hat"], engine="interpreted")
    part = err.value.result
    assert T.t_start < err.value.t < 0.2
    assert np.all(np.isfinite(part["q_hat"])) and np.all(part["q_hat"] == part["yv_hat"] + P.c)
