"""python-control's cruise control rebuilt from the library's blocks, against python-control's own response.

The vehicle of Astrom and Murray's Feedback Systems (section 4.1: a torque curve, ``int(gear)``), its PI
controller with anti-windup by back-calculation (examples 11.5 and 11.6; python-control's
examples/cruise-control.py), a 6 degree hill from 5 s to 6 s, the throttle limited to [0, 1]: built from
``Clock``, ``Lookup1D``, ``PID``, ``Saturation``, a ``Function`` and an ``Integrator``, and compared with
``control.input_output_response`` of python-control's own model from the same operating point.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import control
import numpy as np

from blocks import PID, Clock, Constant, Function, Integrator, Lookup1D, Saturation, Sum, param_index
from systems import Diagram, simulate

# examples/cruise-control.py of python-control (Astrom and Murray, Feedback Systems, examples 11.5 and 11.6):
# the vehicle of section 4.1 with its torque curve and int(gear), the PI controller with anti-windup on a 6
# degree hill from t = 5 s to 6 s, throttle limited to [0, 1]

VEHICLE_INDEX = param_index("vehicle", "m", "g", "Cr", "Cd", "rho", "A", "Tm", "omega_m", "beta", ("alpha", 5))
VEHICLE = {"m": 1600.0, "g": 9.8, "Cr": 0.01, "Cd": 0.32, "rho": 1.3, "A": 2.4, "Tm": 190.0, "omega_m": 420.0}
VEHICLE.update(beta=0.4, alpha=[40.0, 25.0, 16.0, 12.0, 10.0])
HILL = 6.0 / 180.0 * math.pi


def acceleration(t, u, p, y):
    v, throttle, gear, theta = u[0], u[1], u[2], u[3]
    alpha = p[VEHICLE_INDEX.alpha + int(gear) - 1]  # gear ratio / wheel radius
    omega = alpha * v
    r = omega / p[VEHICLE_INDEX.omega_m] - 1.0  # r * r, as numpy squares: Python's r ** 2 is libm's pow, numba's not
    torque = max(p[VEHICLE_INDEX.Tm] * (1.0 - p[VEHICLE_INDEX.beta] * (r * r)), 0.0)
    m, g = p[VEHICLE_INDEX.m], p[VEHICLE_INDEX.g]
    drag = 0.5 * p[VEHICLE_INDEX.rho] * p[VEHICLE_INDEX.Cd] * p[VEHICLE_INDEX.A] * abs(v) * v
    y[0] = (
        alpha * torque * throttle - m * g * math.sin(theta) - m * g * p[VEHICLE_INDEX.Cr] * math.copysign(1.0, v) - drag
    ) / m


def cruise(v0: float, z0: float, kaw: float) -> Diagram:
    """vref - v -> PI (kp 0.5, ki 0.1, back-calculation kaw against [0, 1]) -> throttle limits -> vehicle."""
    d = Diagram()
    d.add("vref", Constant(20.0))
    d.add("gear", Constant(4.0))
    d.add("clock", Clock())
    d.add("theta", Lookup1D([5.0, 6.0], [0.0, HILL]))  # held at 0 before 5 s and at HILL after 6 s
    d.add("err", Sum("+-"))
    d.add("pi", PID(0.5, 0.1, limits=(0.0, 1.0), kb=kaw, integral0=0.1 * z0))  # its integral term is ki z
    d.add("throttle", Saturation(0.0, 1.0))
    force = Function(
        acceleration,
        inputs={"v": 1, "throttle": 1, "gear": 1, "theta": 1},
        param_index=VEHICLE_INDEX,
        params=VEHICLE,
    )
    d.add("vehicle", force)
    d.add("v", Integrator(v0))
    d.connect("clock.y", "theta.u")
    d.connect("vref.y", "err.u1")
    d.connect("v.y", "err.u2", "vehicle.v")
    d.connect("err.y", "pi.e")
    d.connect("pi.y", "throttle.u")
    d.connect("throttle.y", "vehicle.throttle")
    d.connect("gear.y", "vehicle.gear")
    d.connect("theta.y", "vehicle.theta")
    d.connect("vehicle.y", "v.u")
    return d


def python_control_cruise(t_final: float, kaw: float, t_eval: np.ndarray):
    """python-control's own model (the example's functions), its operating point and its response."""

    def vehicle_update(t, x, u, params):
        p = VEHICLE
        v, throttle, gear, theta = x[0], np.clip(u[0], 0, 1), u[1], u[2]
        alpha = p["alpha"][int(gear) - 1]
        omega = alpha * v
        torque = np.clip(p["Tm"] * (1 - p["beta"] * (omega / p["omega_m"] - 1) ** 2), 0, None)
        Fd = p["m"] * p["g"] * math.sin(theta) + p["m"] * p["g"] * p["Cr"] * math.copysign(1, v)
        Fd += 1 / 2 * p["rho"] * p["Cd"] * p["A"] * abs(v) * v
        return (alpha * torque * throttle - Fd) / p["m"]

    def pi_output(t, x, u, params):
        return params.get("kp", 0.5) * (u[1] - u[0]) + params.get("ki", 0.1) * x[0]

    def pi_update(t, x, u, params):
        ki, kaw = params.get("ki", 0.1), params.get("kaw", 2)
        u_a = pi_output(t, x, u, params)
        return (u[1] - u[0]) + kaw / ki * (np.clip(u_a, 0, 1) - u_a)

    vehicle = control.nlsys(
        vehicle_update, None, name="vehicle", inputs=("u", "gear", "theta"), outputs="v", states="v"
    )
    pi = control.nlsys(
        pi_update,
        pi_output,
        name="control",
        inputs=["v", "vref"],
        outputs=["u"],
        states=["z"],
        params={"kp": 0.5, "ki": 0.1},
    )
    cruise = control.interconnect(
        (vehicle, pi),
        connections=[["vehicle.u", "control.u"], ["control.v", "vehicle.v"]],
        inplist=["control.vref", "vehicle.gear", "vehicle.theta"],
        outlist=["control.u", "vehicle.v"],
        outputs=["u", "v"],
    )
    X0 = control.find_operating_point(cruise, [20, 0], [20, 4, 0], y0=[0, 20], iu=[1, 2], iy=[1]).states
    # the inputs on a grid through the hill's corners (5 s, 6 s): python-control interpolates them linearly, exactly
    T = np.linspace(0.0, t_final, int(round(t_final / 0.5)) + 1)
    hill = np.clip((T - 5.0) * HILL, 0.0, HILL)
    U = [20 * np.ones_like(T), 4 * np.ones_like(T), hill]
    res = control.input_output_response(
        cruise,
        T,
        U,
        X0,
        params={"kaw": kaw},
        t_eval=t_eval,
        solve_ivp_method="DOP853",
        solve_ivp_kwargs={"rtol": 1e-13, "atol": 1e-13},
    )
    return X0, res


def main(out: Path) -> dict[str, float]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_final, dt = 40.0, 1e-2
    t_eval = np.linspace(0.0, t_final, int(round(t_final / 0.01)) + 1)
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(6.5, 5))
    worst = 0.0
    for kaw, label in ((2.0, "anti-windup"), (0.0, "windup")):
        X0, ref = python_control_cruise(t_final, kaw, t_eval)
        ours = simulate(cruise(X0[0], X0[1], kaw), t_final, dt, record=["v.y", "pi.y"])
        worst = max(worst, float(np.max(np.abs(ours["v.y"] - ref.outputs[1]))))
        a1.plot(ours.t, ours["v.y"], label=f"{label} (library)")
        a1.plot(ref.time, ref.outputs[1], ":", color="k", lw=1)
        a2.plot(ours.t, ours["pi.y"], label=label)
    a1.set_ylabel("speed [m/s]")
    a1.legend(loc="lower right", title="dotted: python-control")
    a2.set_ylabel("throttle")
    a2.set_xlabel("time [s]")
    a2.legend(loc="lower right")
    fig.savefig(out / "cruise_control.png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return {"largest_speed_difference": worst}


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else ".")))
