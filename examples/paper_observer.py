"""The paper's adaptive observer in twenty lines: the levitated ball under state feedback, estimated sensorless.

The loop of Section VI-A (IDA-PBC on the true states, the probing on the
voltage) with the adaptive observer watching, noise-free; its position
estimate against the ball's position and its resistance estimate, as in the
paper's Figs. 2-3 (``python -m studies run paper-observer`` adds the noise).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from systems.maglev import paper_loop


def main(out: Path) -> dict[str, float]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loop = paper_loop("state-feedback")
    res = loop.run(4.0, loop.tuning.eps / 20, record=["q", "q_hat", "R_hat"], record_every=4)
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(6.5, 5))
    a1.plot(res.t, 1e3 * res["q"], label="q")
    a1.plot(res.t, 1e3 * res["q_hat"], label="q_hat", alpha=0.8)
    a1.set_ylabel("position [mm]")
    a1.legend(loc="best")
    a2.plot(res.t, res["R_hat"])
    a2.set_ylabel("R_hat [Ohm]")
    a2.set_xlabel("time [s]")
    fig.savefig(out / "paper_observer.png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    late = res.t > 2.0
    err = 1e3 * np.sqrt(np.mean((res["q_hat"] - res["q"])[late] ** 2))
    return {"q_error_rms_mm": float(err), "R_hat_end": float(res["R_hat"][-1])}


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else ".")))
