"""The ``experiment`` study and the rig: sensor values and rules checked against their definitions,
the metrics on signals with known answers, and a short run of the study (interpreted, nothing compiled).

The numbers of the full study are in its report (docs/rig.md).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from blocks.maglev import EXPERIMENT_PARAMS, SIMULATION_PARAMS
from studies import run_study
from studies.experiment import SPLIT_WINDOW, rig_metrics, split
from studies.experiment_sensorless import VARIANTS, build
from systems.maglev.rig import RIG_SENSORS, rig_loop, rig_poles, rig_sensorless_tuning, ripple_amplitude
from systems.maglev.sensorless import SENSORLESS_TUNING
from systems.maglev.sensorless_loop import averaged_plant, integral_gains

P = EXPERIMENT_PARAMS


def test_rig_sensor_quanta_are_twelve_bits_of_their_ranges():
    assert RIG_SENSORS.i_quantum * 2**12 == pytest.approx(5.0)  # +-2.5 A
    assert RIG_SENSORS.q_quantum * 2**12 == pytest.approx(0.01)  # 10 mm
    assert RIG_SENSORS.a_v * RIG_SENSORS.period == pytest.approx(2.0)  # the lag T / 2 of a backward difference


def test_the_equilibrium_current_of_the_rig_balances_gravity():
    T = rig_sensorless_tuning()
    # force k i^2 / (2 (c - q)^2) = m g at q = 0
    assert P.k * T.i_star**2 / (2 * P.c**2) == pytest.approx(P.m * P.g, rel=1e-12)
    assert T.R0 / P.R == pytest.approx(SENSORLESS_TUNING.R0 / SIMULATION_PARAMS.R)


def test_time_scaling_keeps_every_rate_times_eps():
    ref, T = SENSORLESS_TUNING, rig_sensorless_tuning(eps=0.03)
    for name in ("rate", "L0", "L1", "a_pf"):
        assert getattr(T, name) * T.eps == pytest.approx(getattr(ref, name) * ref.eps)
    assert T.tau / T.eps == pytest.approx(ref.tau / ref.eps)
    assert T.gamma_p * T.eps == pytest.approx(ref.gamma_p * ref.eps)
    # the placed poles: the closed averaged plant's eigenvalues are the scaled set
    A, B = averaged_plant(P)
    g = integral_gains(P, rig_poles(0.03))
    K = np.array([[g["k1"], g["k2"], g["k3"], g["ki"]]])
    ev = np.sort(np.linalg.eigvals(A - B @ K).real)
    np.testing.assert_allclose(ev, np.sort(rig_poles(0.03)), atol=0.05)  # a triple root: rounding ~ cube root


def test_ripple_rule_keeps_the_flux_ripple_fraction():
    ref = SENSORLESS_TUNING
    frac_ref = ref.eps * ref.A0 / (2 * math.pi) / SIMULATION_PARAMS.flux_eq
    A0 = ripple_amplitude(P, 0.03)
    assert 0.03 * A0 / (2 * math.pi) / P.flux_eq == pytest.approx(frac_ref)


def test_rig_loop_and_every_variant_build():
    loop = rig_loop()
    assert loop.observers == ["obs", "sw"]
    assert "q_meas" in loop.exposed_outputs and "p_meas" in loop.exposed_outputs
    for v in VARIANTS.values():
        build(**v)


def _rig_data(t, q, q_hat, lam=None, lam_hat=None, p=None, p_hat=None, R_hat=None):
    z = np.zeros_like(t)
    lam = np.full_like(t, P.flux_eq) if lam is None else lam
    return {
        "t": t,
        "q": q,
        "q_ref": z,
        "q_meas": q,
        "q_hat": q_hat,
        "sw.q_hat": q,
        "lam": lam,
        "lam_hat": lam if lam_hat is None else lam_hat,
        "p": z if p is None else p,
        "p_hat": z if p_hat is None else p_hat,
        "R_hat": np.full_like(t, P.R) if R_hat is None else R_hat,
        "i": z,
        "i_meas": z,
        "_stop_t": math.nan,
        "_stop_msg": "",
    }


def test_rig_metrics_of_known_errors():
    t = np.linspace(0.0, 10.0, 10001)
    q = 1e-3 * np.sin(2 * np.pi * t)
    bias = 2e-4
    d = _rig_data(t, q, q + bias, lam_hat=np.full_like(t, 1.01 * P.flux_eq), R_hat=np.full_like(t, 10.0))
    m = rig_metrics(d, {"lost_below": -P.c, "eval_from": 5.0})
    assert m["held"]
    assert m["q_err_mean"] == pytest.approx(0.2) and m["q_err_rms"] == pytest.approx(0.2)  # [mm]
    assert m["lam_err_rms"] == pytest.approx(1.0)  # [% lam*]
    assert m["lam_hat_mean"] == pytest.approx(1.01)
    assert m["R_err"] == pytest.approx(10.0 - P.R)
    assert m["track_rms"] == pytest.approx(1.0 / math.sqrt(2), rel=1e-3)


def test_split_separates_a_slow_error_from_a_fast_ripple():
    t = np.arange(0.0, 6.0, 0.002)
    slow = 1e-4 * np.sin(2 * np.pi * 0.1 * t)  # far below 1 / SPLIT_WINDOW: passes the moving average
    fast = 3e-5 * np.sin(2 * np.pi * t / 0.03)  # whole periods in the window: removed by it
    m = t > 1.0
    acc, jit = split(t[m], slow[m] + fast[m], np.zeros(m.sum()))
    assert acc == pytest.approx(np.sqrt(np.mean(slow[m] ** 2)), rel=0.05)
    assert jit == pytest.approx(3e-5 / math.sqrt(2), rel=0.05)
    assert SPLIT_WINDOW / 0.03 == pytest.approx(round(SPLIT_WINDOW / 0.03))


@pytest.fixture(scope="module")
def short_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment")
    settings = {
        "t_final": 0.6,
        "eval_from": 0.4,
        "seeds": 2,
        "eps_list": [0.03],
        "engine": "interpreted",
        "steps_per_period": 30,
        "record_every": 2,
        "ref_period": 0.4,
        "ref_delay": 0.2,
        "sensorless": False,
    }
    run_study("experiment", out, settings, jobs=1, progress=False)
    return out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_short_study_writes_its_files_and_sane_numbers(short_study):
    out, summary = short_study
    for name in ("report.md", "estimates.png", "input_output.png", "frequency.png"):
        assert (out / name).exists(), name
    rig = summary["headline"]["rig"]
    assert rig["held"] == "2/2"
    # the sensor's position error: uniform +-2.5 um and a 2.44 um quantum, RMS a few um, not mm
    assert 1e-4 < rig["q_meas - q RMS [mm] (sensor)"] < 1e-2
    assert abs(rig["mean lam / lam*"] - 1.0) < 0.05  # the true flux holds the ball
    assert "## 2. Probing frequency" in (out / "report.md").read_text()


def test_floquet_row_leaves_out_the_conserved_multipliers():
    from studies.experiment_sensorless import NEUTRAL_HERE, floquet_row

    mu = np.array([1.0 + 0.5 * NEUTRAL_HERE, 0.99, 0.5 + 0.5j, 0.5 - 0.5j])
    r = {
        "multipliers": mu,
        "exponents": np.log(mu.astype(complex)) / 0.03,
        "dominant": np.array(["obs.x_wzoh", "flux", "ball.p", "ball.p"]),
        "closure": np.array(0.0),
    }
    row = floquet_row({"A0": 1.5, "scaled": True, "frozen": None}, r)
    assert row["largest |mu|"] == pytest.approx(0.99)  # 1 + 5e-6 is a conserved combination, not a mode
    assert row["verdict"] == "stable" and row["dominant coordinate"] == "flux"
    assert row["its exponent [1/s]"] == f"{math.log(0.99) / 0.03:.4g}"
    r["multipliers"] = np.array([1.2, 0.99])
    r["exponents"], r["dominant"] = np.log(r["multipliers"]) / 0.03, np.array(["ball.p", "flux"])
    assert floquet_row({"A0": 1.5, "scaled": True, "frozen": 1.0}, r)["verdict"] == "**unstable**"
    failed = floquet_row({"A0": 1.5, "scaled": False, "frozen": None}, {"failed": np.array("x"), "t_fail": 0.2})
    assert failed["verdict"].startswith("diverged") and math.isnan(failed["largest |mu|"])


def test_sensorless_row_counts_losses_and_says_how():
    from studies.experiment_sensorless import row

    held = {"held": True, "t_loss": None, "how": "kept", "track": 0.3, "q_err": 0.4, "R_end": 10.6, "uC": 0.6}
    lost = {"held": False, "t_loss": 0.2, "how": "reached the magnet"}
    r = row("x", [held, dict(held, track=0.5), lost], noisy=True)
    assert r["held"] == "2/3 (lost at 0.2 s)" and r["first loss: how"] == "reached the magnet"
    assert row("x", [lost, dict(lost, t_loss=0.05)], noisy=True)["held"] == "0/2 (lost at 0.05-0.2 s)"
    assert r["q - q_ref RMS, 2nd half [mm]"] == pytest.approx(0.4)  # over the runs that held
