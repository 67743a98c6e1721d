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
