"""The Kalman baseline: its process model, Jacobian, covariance, convergence and errors."""

import math

import numpy as np
import pytest

from blocks import Block, Constant, CurrentSensor, ProbingSignal, Step, Sum
from blocks.maglev import IDA_PBC_GAINS, IDAPBC, SIMULATION_PARAMS, BallParams, LevitatedBall
from blocks.maglev.kalman import KalmanObserver
from systems import Diagram, DiagramError, Schedule, SimulationError, simulate

P = SIMULATION_PARAMS
A0, EPS = 1.0, 1.0 / 300.0
T = EPS / 20
SCALE = np.array([P.flux_eq, P.c, 1e-3, P.R])  # typical sizes of (lambda, q - c, p, R)
WRONG_X0 = (0.8 * P.flux_eq, -2e-3, 0.0, 1.0)  # 20 % low flux, 2 mm off, R_hat 1 Ohm for 2.52
# the true starting state of the loops below, in the filter's coordinates (lambda, q - c, p, R)


class _Ramp(Block):
    """``u0 + (u1 - u0) t / T``: the voltage the process model assumes over one period."""

    def __init__(self, u0, u1, period):
        super().__init__(outputs={"y": 1}, params={"u0": u0, "u1": u1, "T": period})

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = p[0] + (p[1] - p[0]) * t / p[2]


def _loop(observer=None, amplitude=A0, noise=0.0, reference=None):
    """IDA-PBC on the true states; the observer (if any) sees u and the (noisy) current.

    The plant starts on the averaged equilibrium, lambda(0) = sqrt(2kmg) - eps A0 / 2 pi
    (see tests/systems/test_sliding_window.py), q = 0, p = 0.
    """
    d = Diagram()
    d.add("ball", LevitatedBall(P, x0=(P.flux_eq - EPS * amplitude / (2 * math.pi), 0.0, 0.0)))
    d.add("probe", ProbingSignal(amplitude, EPS))
    d.add("ctrl", IDAPBC(P, **IDA_PBC_GAINS))
    d.add("R", Constant(P.R))
    d.add("ref", Constant(0.0) if reference is None else reference)
    d.add("u", Sum("++"))
    d.add("sensor", CurrentSensor(noise, seed=7))
    for name in ("lam", "q", "p", "i"):
        d.connect(f"ball.{name}", f"ctrl.{name}")
    d.connect("R.y", "ctrl.R")
    d.connect("ref.y", "ctrl.q_ref")
    d.connect("ctrl.u", "u.u1")
    d.connect("probe.s", "u.u2")
    d.connect("ball.i", "sensor.i")
    targets = ["ball.u"] + (["obs.u"] if observer is not None else [])
    if observer is not None:
        d.add("obs", observer)
        d.connect("sensor.i_meas", "obs.i")
    d.connect("u.y", *targets)
    return d


def _jacobian_continuous(x):
    """d f / d x of the augmented plant, written out independently of the block."""
    x1, x2, _, R = x
    return np.array(
        [
            [R * x2 / P.k, R * x1 / P.k, 0.0, x1 * x2 / P.k],
            [0.0, 0.0, 1.0 / P.m, 0.0],
            [x1 / P.k, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
        ]
    )


STATES = [
    np.array([P.flux_eq, -P.c, 0.0, P.R]),
    np.array([0.9 * P.flux_eq, -3e-3, 2e-3, 1.5]),
]


@pytest.mark.parametrize("substeps", [1, 3])
def test_process_model_is_the_plant_kernel_integrated_by_rk4(substeps):
    kf = KalmanObserver(P, "ekf", sample_period=T, substeps=substeps)
    x = STATES[1]
    u0, u1 = 0.3, -0.7
    # The engine integrating the plant (R = 1.5, the state's) fed the same voltage ramp:
    plant = BallParams(m=P.m, g=P.g, R=x[3], c=P.c, k=P.k)
    d = Diagram()
    d.add("ball", LevitatedBall(plant, x0=(x[0], x[1] + P.c, x[2])))
    d.add("u", _Ramp(u0, u1, T))
    d.connect("u.y", "ball.u")
    res = simulate(d, T, T / substeps, method="rk4", record=["ball.lam", "ball.q", "ball.p"])
    engine = np.array([res["ball.lam"][-1], res["ball.q"][-1] - P.c, res["ball.p"][-1], x[3]])
    # same stages, same arithmetic up to the order of additions: round-off only
    np.testing.assert_allclose(kf.process(x, u0, u1), engine, rtol=0, atol=1e-15 * SCALE.max())
    np.testing.assert_allclose(kf.process(x, u0, u1) / SCALE, engine / SCALE, rtol=0, atol=1e-13)


@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("x", STATES, ids=["equilibrium", "off"])
def test_ekf_jacobian_matches_central_differences_of_the_process_model(substeps, x):
    kf = KalmanObserver(P, "ekf", sample_period=T, substeps=substeps)
    u0, u1 = 0.3, -0.7
    J = kf.process_jacobian(x, u0, u1)
    J_fd = np.zeros((4, 4))
    for j in range(4):
        h = 1e-6 * SCALE[j]
        e = np.zeros(4)
        e[j] = h
        J_fd[:, j] = (kf.process(x + e, u0, u1) - kf.process(x - e, u0, u1)) / (2 * h)
    scaled = lambda M: M * SCALE[None, :] / SCALE[:, None]  # noqa: E731
    err = np.abs(scaled(J - J_fd)).max()
    # Central differences with h = 1e-6 of each scale: truncation O(h^2) ~ 1e-12, round-off
    # ~ 1e-16 / 1e-6 = 1e-10 (measured 1e-10 to 4e-10). The bound 1e-8 is over 1000 times
    # finer than the O((T A)^2 / 2) terms (5e-5 to 1e-4 here) that tell RK4's Jacobian from
    # Euler's I + T A:
    assert err < 1e-8
    euler = np.linalg.matrix_power(np.eye(4) + (T / substeps) * _jacobian_continuous(x), substeps)
    assert np.abs(scaled(J - euler)).max() > 1e-5
    np.testing.assert_array_equal(J[3], [0.0, 0.0, 0.0, 1.0])  # R' = 0


def test_measurement_jacobian_matches_the_current():
    x = STATES[1]
    H = KalmanObserver._H(x, P.k)
    np.testing.assert_allclose(KalmanObserver._hx(x, P.k), [[-x[0] * x[1] / P.k]], rtol=1e-15)
    # i = -x1 x2 / k is bilinear: the Jacobian is exact by hand, (-x2/k, -x1/k, 0, 0)
    np.testing.assert_allclose(H, [[-x[1] / P.k, -x[0] / P.k, 0.0, 0.0]], rtol=1e-15)


@pytest.fixture(scope="module")
def noisy_record():
    """1 s of the loop with the paper's current noise and a 1 mm reference step at 0.3 s."""
    res = simulate(
        _loop(noise=0.003, reference=Step(0.3, 0.0, -1e-3)),
        1.0,
        T,
        record=["u.y", "sensor.i_meas", "ball.lam", "ball.q", "ball.p"],
    )
    X = np.stack([res["ball.lam"], res["ball.q"] - P.c, res["ball.p"], np.full(res.t.size, P.R)], axis=1)
    return res["u.y"], res["sensor.i_meas"], X


def _kernel_run(kf, u, i, n):
    """Drive the block's update kernel over n hits; the states after each hit."""
    x = kf.x0
    out = np.empty((n, x.size))
    for k in range(n):
        x = out[k] = kf.evaluate(k * T, x, [u[k], i[k]])[1]
    return out


@pytest.mark.parametrize("kind, hits", [("ekf", 6000), ("ukf", 1500)])
def test_covariance_stays_symmetric_positive_definite_over_a_long_run(noisy_record, kind, hits):
    u, i, X = noisy_record
    kf = KalmanObserver(P, kind, sample_period=T, x0=WRONG_X0)
    states = _kernel_run(kf, u, i, hits)
    Ps = states[:, 4:20].reshape(-1, 4, 4)
    asym = np.abs(Ps - Ps.transpose(0, 2, 1)).max(axis=(1, 2)) / np.abs(Ps).max(axis=(1, 2))
    # filterpy's EKF update is Joseph's form and its predict F P F' + Q: symmetric up to
    # round-off, 1e-16 relative; a loss of symmetry would grow well past 1e-13.
    assert asym.max() < 1e-13
    D = np.sqrt(np.einsum("kii->ki", Ps))
    corr = Ps / (D[:, :, None] * D[:, None, :])
    assert np.linalg.eigvalsh(corr)[:, 0].min() > 0.0
    assert np.all(states[:, -1] == 0.0)  # no filterpy failure flagged
    if kind == "ekf":
        # Consistency: over the last half second the errors are of the size the filter
        # claims (RMS of error / std measured 0.5 to 1.1); overconfidence would push it past 3.
        z = (states[hits // 2 :, :4] - X[hits // 2 : hits]) / D[hits // 2 :]
        assert np.sqrt((z**2).mean(axis=0)).max() < 3.0


@pytest.mark.parametrize("kind, amplitude", [("ekf", A0), ("ekf", 0.0), ("ukf", A0)])
def test_converges_on_the_noise_free_plant_from_a_wrong_guess_with_or_without_probing(kind, amplitude):
    kf = KalmanObserver(P, kind, sample_period=T, x0=WRONG_X0, R_meas=1e-8)
    res = simulate(
        _loop(kf, amplitude=amplitude),
        0.5,
        T,
        record=["ball.lam", "ball.q", "ball.p", "obs.lam_hat", "obs.q_hat", "obs.p_hat", "obs.R_hat", "obs.std"],
    )
    # The output held from t_k is the posterior at t_{k-1}: compare with the state one sample back.
    est = np.stack([res[f"obs.{n}"] for n in ("lam_hat", "q_hat", "p_hat", "R_hat")], axis=1)[1:]
    true = np.stack([res["ball.lam"], res["ball.q"], res["ball.p"], np.full(res.t.size, P.R)], axis=1)[:-1]
    err0 = np.abs(np.array(WRONG_X0) - np.array([true[0, 0], true[0, 1], true[0, 2], P.R]))
    err = np.abs(est[-1] - true[-1])
    std = res["obs.std"][-1]
    # Measured at 0.5 s: |error| / initial error 1e-3 (q), 6e-4 (lambda), 5e-3 (R), with and
    # without probing alike; 2 % leaves room and still fails a filter that stalls.
    assert np.all(err[[0, 1, 3]] < 0.02 * err0[[0, 1, 3]])
    assert err[2] < 5e-5  # momentum: 1e-5 measured, from p_hat jumping to 6e-4 early on
    # and the filter knows its accuracy: errors within 4 claimed standard deviations
    # (measured 1.0 to 1.4 for lambda, q, p and 1.9 to 2.4 for R, whose transient is slowest)
    assert np.all(err < 4.0 * std)


def _gramian(amplitude, horizon, kf):
    """Observability Gramian of the filter's linearized model along the loop's trajectory.

    W = sum_k (H_k Phi_k)' (H_k Phi_k) / R_meas, Phi_k the product of process Jacobians,
    scaled by the states' typical sizes so its eigenvalues compare across directions.
    """
    n = round(horizon / T)
    res = simulate(_loop(amplitude=amplitude), horizon, T, record=["u.y", "ball.lam", "ball.q", "ball.p"])
    u = res["u.y"]
    X = np.stack([res["ball.lam"], res["ball.q"] - P.c, res["ball.p"], np.full(res.t.size, P.R)], axis=1)
    Phi, W = np.eye(4), np.zeros((4, 4))
    for k in range(n):
        HPhi = KalmanObserver._H(X[k], P.k) @ Phi
        W += HPhi.T @ HPhi / 3e-6
        Phi = kf.process_jacobian(X[k], u[k], u[k + 1]) @ Phi
    D = np.diag(SCALE)
    return np.linalg.eigvalsh(D @ W @ D)


def test_probing_leaves_the_filters_local_observability_unchanged():
    kf = KalmanObserver(P, "ekf", sample_period=T)
    with_probing = _gramian(A0, 0.1, kf)
    without = _gramian(0.0, 0.1, kf)
    # Without probing the linearized model is observable at rest: the force balance pins the
    # flux to sqrt(2kmg) and the current then gives q. Over 0.1 s the smallest eigenvalue
    # (mostly the momentum) is 39 (a 0.16-scale std from 0.1 s of the paper's noise), the
    # largest 8e7, and the probing ripple (0.4 mA) moves none of them by more than 0.03 %.
    assert without[0] > 1.0
    np.testing.assert_allclose(with_probing, without, rtol=0.01)


def test_same_diagram_runs_twice_identically_and_closes_a_sensorless_loop():
    kf = KalmanObserver(P, "ukf", sample_period=T, x0=WRONG_X0)
    d = _loop(kf)
    a = simulate(d, 0.01, T, record=["obs.q_hat", "obs.std"])
    b = simulate(d, 0.01, T, record=["obs.q_hat", "obs.std"])
    np.testing.assert_array_equal(a["obs.q_hat"], b["obs.q_hat"])
    np.testing.assert_array_equal(a["obs.std"], b["obs.std"])
    assert a["obs.q_hat"][0] == WRONG_X0[1]  # the prior is held until the first update
    # no output depends directly on an input: the estimates can drive the controller
    loop = Diagram()
    loop.add("ball", LevitatedBall(P))
    loop.add("ctrl", IDAPBC(P, **IDA_PBC_GAINS))
    loop.add("ref", Constant(0.0))
    loop.add("kf", KalmanObserver(P, "ekf", sample_period=T))
    for name in ("lam", "q", "p", "R"):
        loop.connect(f"kf.{name}_hat", f"ctrl.{name}")
    loop.connect("ball.i", "ctrl.i", "kf.i")
    loop.connect("ref.y", "ctrl.q_ref")
    loop.connect("ctrl.u", "ball.u", "kf.u")
    Schedule.build(loop)


def test_a_filterpy_failure_stops_the_run_with_a_message(monkeypatch):
    kf = KalmanObserver(P, "ukf", sample_period=T)

    class Broken:
        def predict(self, **kwargs):
            raise np.linalg.LinAlgError("not positive definite")

        def __getattr__(self, name):
            raise np.linalg.LinAlgError("not positive definite")

    kf._local.f = Broken()
    with pytest.raises(SimulationError, match=r"block 'obs' \(KalmanObserver\) stopped the run .*UKF failed"):
        simulate(_loop(kf), 0.01, T)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"kind": "kf"}, r"KalmanObserver: kind must be 'ekf' or 'ukf', got 'kf'"),
        ({"sample_period": None}, r"KalmanObserver: sample_period \[s\] is required"),
        ({"sample_period": -1e-3}, r"KalmanObserver: parameter sample_period must be > 0"),
        (
            {"Q": np.diag([1.0, 1.0, -1.0, 1.0])},
            r"KalmanObserver: Q must be positive definite .*smallest eigenvalue is -1",
        ),
        ({"Q": [[1.0, 2.0], [0.0, 1.0]]}, r"KalmanObserver: Q must be a 4x4 matrix .*got shape \(2, 2\)"),
        ({"Q": np.triu(np.ones((4, 4)))}, r"KalmanObserver: Q must be symmetric"),
        ({"R_meas": 0.0}, r"KalmanObserver: R_meas must be positive definite .*smallest eigenvalue is 0"),
        ({"R_meas": -3e-6}, r"KalmanObserver: R_meas must be positive definite"),
        ({"R_meas": [1.0, 2.0]}, r"KalmanObserver: R_meas must be a 1x1 matrix"),
        ({"P0": np.zeros((4, 4))}, r"KalmanObserver: P0 must be positive definite"),
        ({"P0": np.eye(3)}, r"KalmanObserver: P0 must be a 4x4 matrix"),
        ({"x0": (0.1, 0.0, 0.0)}, r"KalmanObserver: x0 = \(lambda0, q0, p0, R0\) takes 4 values, got 3"),
        ({"x0": (0.1, np.nan, 0.0, 1.0)}, r"KalmanObserver: parameter x0\[1\] must be finite"),
        ({"substeps": 0}, r"KalmanObserver: parameter substeps must be a positive integer"),
        ({"sigma_points": (0.0, 2.0, 0.0)}, r"KalmanObserver: sigma_points = \(alpha, beta, kappa\)"),
    ],
)
def test_bad_input_is_rejected_with_a_clear_message(kwargs, match):
    args = {"kind": "ekf", "sample_period": T, **kwargs}
    with pytest.raises(ValueError, match=match):
        KalmanObserver(P, **args)


def test_params_must_be_ball_params_and_the_period_a_whole_number_of_steps():
    with pytest.raises(TypeError, match=r"KalmanObserver: params must be a BallParams"):
        KalmanObserver({"m": 1.0}, "ekf", sample_period=T)
    kf = KalmanObserver(P, "ekf", sample_period=1.5 * T)
    with pytest.raises(DiagramError, match=r"block 'obs' \(KalmanObserver\): sample_period = 0.00025 s is 1.5 steps"):
        simulate(_loop(kf), 0.01, T)
