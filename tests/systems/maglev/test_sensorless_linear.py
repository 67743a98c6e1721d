"""The flux-based sensorless loop through the bridge: the averaged equilibrium, its poles, the margins' cut.

These exercise the rounding rules of the bridge that the loop needed: the harmonic coordinates of
one signal are judged together (a first harmonic of a constant input is zero only up to the
rounding of its quadrature's terms), in the kink test and in the equilibrium's residual; and a
variable that is zero up to rounding (the position at its reference) gets a step that resolves it.
"""

from __future__ import annotations

import numpy as np
import pytest

from blocks import Constant, Integrator
from systems import Diagram
from systems.bridge import LinearizationError, linearize, operating_point
from systems.maglev.sensorless import SENSORLESS_TUNING
from systems.maglev.sensorless_loop import POLES, sensorless_loop

T_LIN = 20.0  # the gain schedules are at their final values (exp(-40))


@pytest.fixture(scope="module")
def averaged():
    ref = Constant(0.0)
    sf = sensorless_loop("state-feedback", reference=ref)
    op_sf = operating_point(sf, t=T_LIN, averaged=True)
    ce = sensorless_loop("sensorless", reference=ref)
    op_ce = operating_point(ce, t=T_LIN, averaged=True, guess=op_sf)
    return sf, op_sf, ce, op_ce


def test_averaged_sensorless_loop_has_an_equilibrium_at_the_reference(averaged):
    _, _, _, op = averaged
    # the integral action puts the averaged position estimate on the reference; the true position is
    # within the ripple correction's residual (the helper test of FluxPosition bounds it by microns)
    assert abs(op["obs.q_hat"]) < 1e-9
    assert abs(op["ball.q"]) < 5e-6
    assert op["obs.R_hat"] == pytest.approx(2.52, rel=1e-6)  # the resistance estimate is unbiased
    assert abs(op["obs.lt"]) < 1e-9  # no flux error left


def test_averaged_sensorless_loop_is_stable(averaged):
    _, _, ce, op = averaged
    ev = np.linalg.eigvals(linearize(ce, t=T_LIN, x=op.x, averaged=True).A)
    # the WZOH's conserved moving integral sits at 0, its first-harmonic coordinates at +- j omega
    moving = ev[np.abs(ev.real) > 1e-6]
    assert moving.size == ev.size - 3
    # every moving pole, the images at +- j omega included; the slowest pair is the design's -L1 / 2 pair
    # (-0.46, -0.57: the same on every BLAS kernel to 1e-5, tests/systems/test_machine_independence.py)
    assert moving.real.max() < -0.3


def test_state_feedback_poles_tend_to_the_design_as_the_probing_vanishes():
    # the probing perturbs the averaged plant by O(A0^2); a triple root moves by its cube root
    loop = sensorless_loop("state-feedback", reference=Constant(0.0), tuning=SENSORLESS_TUNING.with_(A0=0.05))
    op = operating_point(loop, t=T_LIN, averaged=True)
    ev = np.linalg.eigvals(linearize(loop, t=T_LIN, x=op.x, averaged=True).A)
    ctrl = np.sort_complex(ev[(ev.real > -80) & (ev.real < -30) & (np.abs(ev.imag) < 30)])
    assert ctrl.size == 4
    # the characteristic polynomial's coefficients, relative: robust where the triple root is not
    want = np.poly(POLES)
    assert np.allclose(np.poly(ctrl).real, want, rtol=2e-2)


def test_cut_loop_feeds_the_observer_what_it_is_told():
    applied = sensorless_loop(cut=True, reference=Constant(0.0))
    commanded = sensorless_loop(cut=True, reference=Constant(0.0), voltage="commanded")
    assert [p.name for p in applied.inputs] == ["u_C_in"]
    assert applied._fed["obs.u"] == "u.y"
    assert commanded._fed["obs.u"] == "u_cmd.y"


def test_no_equilibrium_error_keeps_the_best_point():
    d = Diagram()
    d.add("one", Constant(1.0))
    d.add("int", Integrator())
    d.connect("one.y", "int.u")
    d.expose_output("y", "int.y")
    with pytest.raises(LinearizationError, match="no equilibrium") as err:
        operating_point(d, x="equilibrium")
    assert err.value.x.shape == (1,)


def _slow_ce_poles(A0: float, harmonics: int) -> np.ndarray:
    from studies.sensorless_linear import averaged_loop

    ev = np.linalg.eigvals(averaged_loop("sensorless", T_LIN, 5, harmonics, A0=A0)[1].A)
    ev = ev[(np.abs(ev.real) > 1e-6) & (np.abs(ev) < 30)]  # below the harmonics' images at +- j h omega
    return ev[np.argsort(-ev.real)]


@pytest.mark.slow
def test_slow_sensorless_modes_are_settled_by_the_first_harmonic():
    # the simulated loop at A0 = 2 V holds the ball with R_hat decaying at about -0.47 1/s
    # (studies/sensorless_linear.py fits it); more harmonics move the slow pair by < 0.01
    for A0 in (1.0, 2.0):
        one, two, three = (_slow_ce_poles(A0, h) for h in (1, 2, 3))
        assert one.size == two.size == three.size == 2
        assert np.all(np.abs(one + 0.5) < 0.1) and one.real.max() < 0
        assert np.allclose(one, two, atol=1e-2)
        assert np.allclose(two, three, atol=1e-3)


@pytest.mark.slow
def test_averaged_models_have_the_simulated_reference_response():
    import math

    from blocks import Gain, Sine
    from studies.linear import error_db_deg, lock_in
    from studies.sensorless_linear import averaged_loop
    from systems import simulate

    f, amp, t_sim = 3.0, 1e-4, 6.0
    top = Diagram()
    top.add("tone", Sine(amp, f))
    top.add("loop", sensorless_loop("sensorless", reference=Gain(1.0)))
    top.connect("tone.y", "loop.r")
    res = simulate(top, t_sim, 1e-4, record=["tone.y", "loop.q"], record_every=5)
    keep = res.t >= t_sim - 3.0  # nine periods
    Q = lock_in(res.t[keep], res["loop.q"][keep], f) / lock_in(res.t[keep], res["tone.y"][keep], f)
    errors = {}
    for h in (1, 2):
        G = averaged_loop("sensorless", T_LIN, 5, h, reference=Gain(1.0), outputs=["q"])[1]
        errors[h] = error_db_deg(Q, complex(G(2j * math.pi * f)))
    # the study's 16 s runs agree to 2e-4 dB; 6 s leave a little of the start's slow transient
    for h in (1, 2):
        assert abs(errors[h][0]) < 0.05 and abs(errors[h][1]) < 0.5


@pytest.mark.slow
def test_floquet_exponents_of_the_orbit_confirm_the_averaged_slow_modes():
    # the exact stability of the periodic orbit (the monodromy of the discretized loop, 100 steps a period)
    from systems.floquet import floquet

    loop = sensorless_loop("sensorless", reference=Constant(0.0))
    f = floquet(loop, period=SENSORLESS_TUNING.eps, dt=1e-4, settle=T_LIN, n=8)
    ex = f.exponents[np.abs(f.exponents) > 1e-3]  # not the two conserved combinations at 1
    slow = np.sort(ex[np.abs(ex) < 1.0].real)
    assert slow.size == 2 and np.all(slow < 0)
    for h, tol in ((1, 5e-3), (2, 1e-3)):
        model = np.sort(_slow_ce_poles(5.0, h).real)
        # measured: 0.0016 / 0.0031 off with one harmonic, 1e-4 with two
        np.testing.assert_allclose(slow, model, atol=tol)
