"""Verdicts that do not hang on digits rounding can move: the bridge's models under other CPUs' BLAS kernels.

OpenBLAS picks its kernels by CPU; ``OPENBLAS_CORETYPE`` makes it use another CPU's kernels on
this one, so rounding moves as it would on another machine. It is read when the library loads,
so each kernel runs in a fresh process. The same code once gave the averaged sensorless loop a
moving pole at +10.5 under Haswell's kernels and below -0.05 under others: the Jacobian's step
of a variable that was zero up to rounding resolved nothing (``systems.bridge.jacobian``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

KERNELS = ("Prescott", "Nehalem", "Sandybridge", "Haswell")
ROOT = Path(__file__).resolve().parents[3]

MODELS = textwrap.dedent(
    """
    import sys, warnings
    import numpy as np
    from blocks import Constant
    from systems.maglev import paper_loop
    from systems.bridge import linearize, operating_point
    from systems.maglev.sensorless import SENSORLESS_TUNING
    from systems.maglev.sensorless_loop import sensorless_loop

    warnings.simplefilter("ignore")
    out = {}
    # the study's probing (5 V) with one and two harmonics, and weaker ones whose Newton search once
    # stalled at a relative residual of 1.2e-8 under one kernel and passed under another
    for A0, h in ((5.0, 1), (5.0, 2), (1.0, 1), (2.0, 1)):
        ref, tuning = Constant(0.0), SENSORLESS_TUNING.with_(A0=A0)
        sf = sensorless_loop("state-feedback", reference=ref, tuning=tuning)
        op_sf = operating_point(sf, t=20.0, averaged=True, harmonics=h)
        ce = sensorless_loop("sensorless", reference=ref, tuning=tuning)
        op = operating_point(ce, t=20.0, averaged=True, guess=op_sf, harmonics=h)
        tag = "" if A0 == 5.0 else f"_{A0:g}V"
        out[f"sensorless_x{h}{tag}"] = op.x
        out[f"sensorless_A{h}{tag}"] = linearize(ce, t=20.0, x=op.x, averaged=True, harmonics=h).A
    loop = paper_loop("state-feedback")
    out["paper_A"] = linearize(loop, t=1.0, averaged=True).A
    out["paper_plain_A"] = linearize(loop, t=1.0, x="initial").A
    np.savez(sys.argv[1], **out)
    """
)


def under_kernels(script: str, tmp_path: Path) -> dict[str, dict[str, np.ndarray]]:
    """Run ``script`` (which saves an npz to ``sys.argv[1]``) once per BLAS kernel; its arrays by kernel."""
    results = {}
    for kernel in KERNELS:
        path = tmp_path / f"{kernel}.npz"
        env = dict(os.environ, OPENBLAS_CORETYPE=kernel, PYTHONPATH=str(ROOT))
        done = subprocess.run([sys.executable, "-c", script, str(path)], env=env, capture_output=True, text=True)
        assert done.returncode == 0, f"{kernel}: {done.stderr[-2000:]}"
        with np.load(path) as z:
            results[kernel] = {k: z[k] for k in z.files}
    return results


def _slow(A: np.ndarray) -> np.ndarray:
    ev = np.linalg.eigvals(A)
    ev = ev[(np.abs(ev.real) > 1e-6) & (np.abs(ev) < 30.0)]  # below the harmonics' images at +- j h omega
    return np.sort_complex(ev)


@pytest.mark.slow
def test_bridge_models_and_verdicts_are_the_same_under_every_kernel(tmp_path):
    runs = under_kernels(MODELS, tmp_path)
    ref = runs[KERNELS[0]]
    for kernel, got in runs.items():
        for name, A in ref.items():
            # measured across the four kernels: 7e-8 of the largest entry (the averaged loops), 0 (plain)
            scale = np.abs(A).max()
            assert np.abs(got[name] - A).max() <= 1e-6 * scale, f"{name} under {kernel}"
        for h in (1, 2):
            slow_ref, slow = _slow(ref[f"sensorless_A{h}"]), _slow(got[f"sensorless_A{h}"])
            assert slow.size == slow_ref.size == 2
            np.testing.assert_allclose(slow, slow_ref, atol=1e-5)  # measured 1e-6
            assert slow.real.max() < -0.4  # the same verdict: the design's slow pair, stable
