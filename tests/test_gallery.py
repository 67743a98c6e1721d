"""The gallery (examples/) runs as written, writes its figures, and measures what its text says."""

from __future__ import annotations

import math
import runpy
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

#: What each example must measure (its docstring says so).
EXPECTED = {
    # cruise control: the library's speed within 2e-2 dt^2 of python-control's (tests/blocks/test_toolbox.py)
    "cruise_control": lambda n: n["largest_speed_difference"] < 2e-6,
    # C * c2d(P, Ts, "zoh"): gain margin 4.9385, phase margin 12.463 deg; 15 ms held, 20 ms lost
    "dc_motor_sampled": lambda n: (
        abs(n["gain_margin"] - 4.9385) < 1e-4
        and abs(n["phase_margin"] - 12.463) < 1e-3
        and n["stable_15ms"] == 1.0
        and n["stable_20ms"] == 0.0
    ),
    # bitwise engines; the limit cycle's phase multiplier 1 (the period is 6663 steps of 1e-3 s, the
    # true one 6.6633 s: 1e-4 off), the other e^{-1.06 T}
    "van_der_pol": lambda n: (
        n["engines_equal"] == 1.0
        and abs(n["trivial_multiplier"] - 1.0) < 1e-3
        and abs(math.log(n["contracting_multiplier"]) / 6.663 + 1.06) < 0.02
    ),
    # the filter sees the angle with 0.02 rad of noise and estimates it better, and the rate it never sees
    "pendulum_kalman": lambda n: n["angle_error_rms"] < 0.015 and n["rate_error_rms"] < 0.06,
    # the paper's observer, noise-free: R_hat within 2 % of 2.52 Ohm at 4 s
    "paper_observer": lambda n: abs(n["R_hat_end"] - 2.52) < 0.05 and n["q_error_rms_mm"] < 0.5,
}


def test_every_example_has_its_check():
    assert {p.stem for p in EXAMPLES.glob("*.py")} == set(EXPECTED)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_example_runs_and_writes_its_figure(name, tmp_path):
    numbers = runpy.run_path(str(EXAMPLES / f"{name}.py"))["main"](tmp_path)
    figure = tmp_path / f"{name}.png"
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert EXPECTED[name](numbers), numbers
