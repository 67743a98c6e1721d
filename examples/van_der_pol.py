"""A custom block (the Van der Pol oscillator) nested in a diagram, compiled, and its limit cycle's Floquet multipliers.

The block is written to the library's protocol (structure in the constructor,
numbers in static kernels), nested in a diagram that exposes its state, run by
the compiled engine (bit for bit the interpreted one) and analysed: the limit
cycle's non-trivial Floquet multiplier is inside the unit circle.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from blocks import Block, Param, param_index
from blocks.validate import positive
from systems import Diagram, floquet, simulate

_VDP = param_index("VanDerPol", "mu")


class VanDerPol(Block):
    """``x'' - mu (1 - x^2) x' + x = 0``; outputs the position and the velocity."""

    param_index = _VDP

    def __init__(self, mu: float = 1.0, x0=(2.0, 0.0)) -> None:
        super().__init__(
            outputs={"x": 1, "v": 1},
            params={"mu": Param(mu, positive)},
            state="continuous",
            x0=list(x0),
            state_names=["x", "v"],
            feedthrough=False,
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]
        y[1] = x[1]

    @staticmethod
    def derivative(t, x, u, p, dx):
        dx[0] = x[1]
        dx[1] = p[_VDP.mu] * (1.0 - x[0] * x[0]) * x[1] - x[0]


def oscillator() -> Diagram:
    inner = Diagram()
    inner.add("vdp", VanDerPol(1.0))
    inner.expose_output("x", "vdp.x")
    inner.expose_output("v", "vdp.v")
    d = Diagram()
    d.add("osc", inner)
    return d


def main(out: Path) -> dict[str, float]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = oscillator()
    compiled = simulate(d, 40.0, 1e-3, record=["osc.x", "osc.v"], engine="compiled")
    interpreted = simulate(d, 40.0, 1e-3, record=["osc.x", "osc.v"], engine="interpreted")
    same = bool(np.array_equal(compiled["osc.x"], interpreted["osc.x"]))
    period = 6.663  # the mu = 1 limit cycle's period [s], 1e-3 steps: 6663
    f = floquet(d, period=period, dt=1e-3, settle=10 * period, n=2)
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot(compiled["osc.x"], compiled["osc.v"])
    ax.set_xlabel("x")
    ax.set_ylabel("x'")
    ax.set_title("Van der Pol, mu = 1: the limit cycle")
    fig.savefig(out / "van_der_pol.png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    mu = np.sort(np.abs(f.multipliers))
    return {"engines_equal": float(same), "trivial_multiplier": float(mu[-1]), "contracting_multiplier": float(mu[0])}


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else ".")))
