"""A Kalman filter (filterpy) on a pendulum: a Python-only block at its own sample period.

A damped pendulum ``theta'' = -(g/l) sin(theta) - b theta'`` swings from 0.6 rad;
its angle is measured every 10 ms with 0.02 rad of noise. A block wrapping
``filterpy.kalman.KalmanFilter`` on the pendulum linearized at rest (sampled
exactly with ``control.c2d``) estimates the angle and the rate it never sees.
A block that holds a Python object declares ``python_only = True``; the engine
calls it at its sample hits.
"""

from __future__ import annotations

import sys
from pathlib import Path

import control
import numpy as np

from blocks import Block, GaussianNoise, Sum
from systems import Diagram, simulate

G_OVER_L, DAMPING, TS = 9.81, 0.3, 0.01


class Pendulum(Block):
    """``theta'' = -(g / l) sin(theta) - b theta'``; outputs the angle and the rate."""

    def __init__(self, theta0: float = 0.6) -> None:
        super().__init__(
            outputs={"theta": 1, "omega": 1}, state="continuous", x0=[theta0, 0.0], state_names=["theta", "omega"],
            feedthrough=False,
        )  # fmt: skip

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]
        y[1] = x[1]

    @staticmethod
    def derivative(t, x, u, p, dx):
        dx[0] = x[1]
        dx[1] = -G_OVER_L * np.sin(x[0]) - DAMPING * x[1]


class LinearKalman(Block):
    """filterpy's KalmanFilter at ``sample_period``: measures ``z``, outputs the state estimate (held)."""

    python_only = True

    def __init__(self, A, C, Q, R, sample_period: float) -> None:
        from filterpy.kalman import KalmanFilter

        n = A.shape[0]
        super().__init__(
            inputs={"z": C.shape[0]}, outputs={"x_hat": n}, state="discrete", x0=np.zeros(n), sample_period=sample_period,
            feedthrough=False,
        )  # fmt: skip
        self.kf = KalmanFilter(dim_x=n, dim_z=C.shape[0])
        self.kf.F, self.kf.H, self.kf.Q, self.kf.R = A, C, Q, R
        self.kf.P *= 1.0
        kf = self.kf

        def update(t, x, u, p, xn):
            kf.x = x.reshape(-1, 1).copy()
            kf.predict()
            kf.update(u.reshape(-1, 1))
            xn[:] = kf.x.ravel()

        self.update = update

    @staticmethod
    def output(t, x, u, p, y):
        y[:] = x


def main(out: Path) -> dict[str, float]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lin = control.c2d(control.ss([[0.0, 1.0], [-G_OVER_L, -DAMPING]], [[0.0], [0.0]], [[1.0, 0.0]], [[0.0]]), TS)
    d = Diagram()
    d.add("pend", Pendulum())
    d.add("noise", GaussianNoise(0.02, seed=7, sample_period=TS))
    d.add("meas", Sum("++"))
    d.add("kf", LinearKalman(np.asarray(lin.A), np.asarray(lin.C), 1e-5 * np.eye(2), np.array([[0.02**2]]), TS))
    d.connect("pend.theta", "meas.u1")
    d.connect("noise.y", "meas.u2")
    d.connect("meas.y", "kf.z")
    res = simulate(d, 6.0, TS / 10, record=["pend.theta", "pend.omega", "meas.y", "kf.x_hat"])
    est = res["kf.x_hat"]
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(6.5, 5))
    a1.plot(res.t, res["meas.y"], ".", ms=1.5, color="0.6", label="measured")
    a1.plot(res.t, res["pend.theta"], label="theta")
    a1.plot(res.t, est[:, 0], "--", label="estimate")
    a1.set_ylabel("angle [rad]")
    a1.legend(loc="upper right")
    a2.plot(res.t, res["pend.omega"], label="rate")
    a2.plot(res.t, est[:, 1], "--", label="estimate")
    a2.set_ylabel("rate [rad/s]")
    a2.set_xlabel("time [s]")
    a2.legend(loc="upper right")
    fig.savefig(out / "pendulum_kalman.png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    late = res.t > 2.0
    return {
        "angle_error_rms": float(np.sqrt(np.mean((est[late, 0] - res["pend.theta"][late]) ** 2))),
        "rate_error_rms": float(np.sqrt(np.mean((est[late, 1] - res["pend.omega"][late]) ** 2))),
    }


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else ".")))
