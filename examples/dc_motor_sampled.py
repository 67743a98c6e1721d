"""A DC motor under a discrete PI at 10 ms: the sampled-data loop's margins in one line, and its step.

The motor ``1 / (0.01 s^2 + 0.1 s)`` behind a zero-order hold, the PI
``C(z) = (2 z - 1.9) / (z - 1)``: the bridge's exact discrete-time model gives the
margins of ``C * c2d(P, Ts, "zoh")`` (gain 4.94, phase 12.5 deg, a delay margin of
17 ms): behind a 15 ms transport delay the loop still holds (gain margin 1.11), behind
20 ms it is lost, as the margins say.
"""

from __future__ import annotations

import sys
from pathlib import Path

import control

from blocks import LTI, Constant, Delay, DiscreteLTI, Sum
from systems import Diagram, margins, simulate

TS = 0.01


def motor(delay: float | None = None) -> Diagram:
    d = Diagram()
    d.add("err", Sum("+-"))
    d.add("ctrl", DiscreteLTI(control.tf([2.0, -1.9], [1.0, -1.0], TS), TS))
    d.add("plant", LTI(control.tf([1.0], [0.01, 0.1, 0.0])))
    d.connect("err.y", "ctrl.u")
    if delay is None:
        d.connect("ctrl.y", "plant.u")
    else:
        d.add("lag", Delay(delay))
        d.connect("ctrl.y", "lag.u")
        d.connect("lag.y", "plant.u")
    d.connect("plant.y", "err.u2")
    d.expose_input("r", "err.u1")
    d.expose_output("y", "plant.y")
    return d


def main(out: Path) -> dict[str, float]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = margins(motor(), at="ctrl.y")
    held, lost = (margins(motor(delay), at="ctrl.y") for delay in (0.015, 0.02))
    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for delay, label in ((None, "no delay"), (0.015, "15 ms delay"), (0.02, "20 ms delay")):
        top = Diagram()
        top.add("r", Constant(1.0))
        top.add("m", motor(delay))
        top.connect("r.y", "m.r")
        res = simulate(top, 1.5, TS / 20, record=["m.y"])
        ax.plot(res.t, res["m.y"], label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("motor angle [rad]")
    ax.set_ylim(-0.5, 3.0)
    ax.legend(loc="upper left")
    ax.set_title(f"gain margin {m.gain_up:.2f}, phase margin {m.phase:.1f} deg (no delay)")
    fig.savefig(out / "dc_motor_sampled.png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return {
        "gain_margin": m.gain_up,
        "phase_margin": m.phase,
        "delay_margin": m.delay,
        "stable_15ms": float(held.closed_loop_stable),
        "stable_20ms": float(lost.closed_loop_stable),
    }


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else ".")))
