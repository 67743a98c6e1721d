"""A loop driven by the probing: Floquet against the averaged models at 1, 2 and 3 harmonics, and its averaged cut.

The loop (generic blocks, two continuous states): a plant ``1 / (s + 1)`` under a gain ``K`` on
``r - f - g v``, where ``v = s(t) x`` modulates the plant's output with the probing
``s = A0 sin(omega t)`` and ``f`` low-passes the demodulated ``s(t) v = s(t)^2 x``. It is linear
and time-periodic: its Floquet exponents are exact (up to RK4 at the step), and the averaged
models with ``h`` harmonics are the Hill truncations of the same system, whose slow poles must
tend to them as ``h`` grows. The mean path alone, ``<s^2> = A0^2 / 2``, gives the loop transfer
``K (A0^2 / 2) a / ((s + a) (s + 1))``, closed ``s^2 + 6 s + 10`` (-3 +- 1j); the modulated branch
``g v`` couples the plant's first harmonic back into the mean and moves the pair to -3 +- 1.0556j.
"""

from __future__ import annotations

import math
import warnings

import control
import numpy as np
import pytest

from blocks import LTI, Constant, Gain, LowPass, ProbingSignal, Product, Sum
from systems import Diagram
from systems.bridge import linearize, loop_transfer
from systems.floquet import floquet

EPS, A0, K, A, G = 0.25, 1.0, 2.0, 5.0, 3.0
OMEGA = 2 * math.pi / EPS


def probed_loop() -> Diagram:
    d = Diagram()
    d.add("probe", ProbingSignal(A0, EPS))
    d.add("err", Sum("+--"))
    d.add("k", Gain(K))
    d.add("g", Gain(G))
    d.add("plant", LTI(control.tf([1.0], [1.0, 1.0])))
    d.add("mod", Product())
    d.add("dem", Product())
    d.add("lp", LowPass(A))
    d.connect("err.y", "k.u")
    d.connect("k.y", "plant.u")
    d.connect("plant.y", "mod.u1")
    d.connect("probe.s", "mod.u2", "dem.u2")
    d.connect("mod.y", "dem.u1", "g.u")
    d.connect("g.y", "err.u3")
    d.connect("dem.y", "lp.u")
    d.connect("lp.y", "err.u2")
    d.expose_input("r", "err.u1")
    return d


def _slow_averaged_pole(h: int) -> complex:
    """The upper slow pole (|Im| < omega / 2) of the averaged model with ``h`` harmonics."""
    lin = linearize(probed_loop(), x="equilibrium", u=[0.0], averaged=True, harmonics=h)
    p = lin.poles()
    p = p[np.abs(p.imag) < OMEGA / 2]
    assert p.size == 2  # the mean's pair; the harmonics' images sit near +- j k omega
    return complex(p[np.argmax(p.imag)])


def _floquet_pole() -> complex:
    top = Diagram()
    top.add("r", Constant(0.0))
    top.add("m", probed_loop())
    top.connect("r.y", "m.r")
    f = floquet(top, EPS, EPS / 400, settle=4 * EPS, n=2, engine="interpreted")
    assert f.stable and f.closure < 1e-12  # the orbit is the origin
    return complex(f.exponents[np.argmax(f.exponents.imag)])


def test_floquet_exponents_against_the_averaged_models_at_one_two_and_three_harmonics():
    exact = _floquet_pole()
    # RK4 at eps / 400: the exponent moves by 6e-10 from eps / 200 to eps / 400, so it is within 4e-11
    # (fourth order: a sixteenth of that) of the continuous system's
    assert abs(exact - complex(-3.0, 1.0)) > 0.05  # the harmonic coupling is there: not the mean path's -3 + 1j
    diff = {h: abs(_slow_averaged_pole(h) - exact) for h in (1, 2, 3)}
    # measured: 1.5e-2, 1.3e-5, 1.5e-9 (the Hill truncation's error falls by ~1e3 and ~1e4 a harmonic)
    assert diff[1] < 3e-2 and diff[2] < 3e-5 and diff[3] < 5e-9
    assert diff[1] > 100 * diff[2] and diff[2] > 100 * diff[3]


def test_averaged_loop_transfer_is_the_mean_path_built_by_hand():
    # the cut at k.y: the averaged model's mean of k.y fed back by a new (mean) input. By hand, with the
    # phasors of docs/linearization.md (s1 = -j A0): w = s^2 x has the mean A0^2 x0 / 2, and g v = g s x has
    # the mean -g A0 Im(x1) / 2, which the cut input (a mean) does not excite: L = K (A0^2 / 2) a / ((s + a) (s + 1))
    s = 1j * np.array([0.0, 0.1, 1.0, 3.0, 10.0, 30.0])
    hand = K * A0**2 / 2 * A / ((s + A) * (s + 1))
    for h in (1, 2):
        L = loop_transfer(
            probed_loop(), at="k.y", x="equilibrium", u=[0.0], averaged=True, harmonics=h, cut_harmonics=True
        )
        assert L.dt == 0 and L.input_labels == ["k_y_in"] and L.output_labels == ["k_y"]
        np.testing.assert_allclose(L(s, squeeze=True), hand, rtol=1e-9)


def test_closing_the_averaged_loop_transfer_gives_the_averaged_closed_loop():
    L = loop_transfer(probed_loop(), at="k.y", x="equilibrium", u=[0.0], averaged=True, harmonics=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        closed = control.feedback(L, 1).poles()
    slow = closed[np.abs(closed.imag) < OMEGA / 2]
    np.testing.assert_allclose(slow.imag.max(), _slow_averaged_pole(3).imag, atol=1e-6)


@pytest.mark.slow
def test_paper_state_feedback_loop_slow_averaged_poles_against_its_floquet_exponents():
    # the paper's state-feedback loop at rest (study `linear`, item 2): its slow averaged poles (the plant's
    # -3.99 and -1.009 +- 97.89j, the estimators' -3.23, -40.15 and -49.27) at 1, 2 and 3 harmonics against
    # the Floquet exponents of the discretized loop (4e3 states, ARPACK) at eps / 40
    from studies.linear import T as TUNING
    from studies.linear import reference_loop
    from systems.bridge import operating_point

    sf = reference_loop("state-feedback")
    omega = 2 * math.pi / TUNING.eps
    slow = {}
    for h in (1, 2, 3):
        op = operating_point(sf, t=1.0, averaged=True, pade_order=5, u=[0.0], harmonics=h)
        avg = linearize(sf, t=1.0, x=op.x, u=[0.0], averaged=True, pade_order=5, harmonics=h)
        p = np.linalg.eigvals(avg.A)
        # the upper half of the slow band, without the WZOH's conserved mode at 0 and the Pade lines' poles
        # (-69.7 +- 107j and faster)
        slow[h] = np.sort_complex(p[(np.abs(p.imag) < omega / 2) & (p.imag >= 0) & (p.real < -1e-6) & (p.real > -60)])
        assert slow[h].size == 5
    top = Diagram()
    top.add("ref", Constant(0.0))
    top.add("loop", reference_loop("state-feedback"))
    top.connect("ref.y", "loop.q_ref")
    f = floquet(top, TUNING.eps, TUNING.eps / 40, settle=10.0, n=10)
    diff = {h: np.array([np.abs(f.exponents - p).min() for p in slow[h]]) for h in (1, 2, 3)}
    # Floquet's own error: the flux observer's exponent moves by 7e-4 from eps / 20 to eps / 40 and then
    # within 7e-5 (eps / 80, eps / 160: -40.15120, -40.15116, -40.15109); the other modes move by < 1e-4
    # measured at eps / 40: every pole but the flux observer's within 2e-5 at every h; the flux observer's
    # -40.15198 off by 7.9e-4 with one harmonic, -40.15115 off by 5e-5 with two and three (within Floquet's
    # error). The study's "within 7e-5" at eps / 20 is Floquet's step error offsetting the first harmonic's.
    flux = int(np.argmin(np.abs(slow[1] - (-40.15))))
    assert np.delete(diff[1], flux).max() < 1e-4
    assert 3e-4 < diff[1][flux] < 2e-3
    for h in (2, 3):
        assert diff[h].max() < 2e-4
    np.testing.assert_allclose(slow[3], slow[2], atol=1e-5)  # the third harmonic changes nothing the second set
