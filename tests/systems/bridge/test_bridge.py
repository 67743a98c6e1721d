"""The python-control bridge: export, linearization, Pade delays, discrete equivalents, bad input."""

from __future__ import annotations

import math
import warnings

import control
import numpy as np
import pytest

from blocks import (
    LTI,
    WZOH,
    Block,
    Constant,
    Delay,
    DiscreteLTI,
    Function,
    Gain,
    LowPass,
    Sine,
    Sum,
    UniformNoise,
    ZeroOrderHold,
)
from blocks.maglev import IDAPBC, SIMULATION_PARAMS, LevitatedBall, VirtualOutput
from systems import Diagram, DiagramError, simulate
from systems.bridge import (
    ApproximationWarning,
    LinearizationError,
    TimePeriodicWarning,
    initial_state,
    linearize,
    operating_point,
    to_control,
)
from systems.maglev import paper_loop

P = SIMULATION_PARAMS
KP, ALPHA = 200.7, 33.4


def lti_diagram() -> Diagram:
    """r -> (r - y) -> ctrl -> lead -> plant -> y, with ctrl = 4 + 10/(s+10) nested (parallel)."""
    ctrl = Diagram()
    ctrl.add("k", Gain(4.0))
    ctrl.add("lp", LowPass(10.0))
    ctrl.add("sum", Sum("++"))
    ctrl.connect("k.y", "sum.u1")
    ctrl.connect("lp.y", "sum.u2")
    ctrl.expose_input("e", "k.u", "lp.u")
    ctrl.expose_output("u", "sum.y")
    d = Diagram()
    d.add("err", Sum("+-"))
    d.add("ctrl", ctrl)
    d.add("lead", LTI(control.tf([1.0, 5.0], [1.0, 20.0])))
    d.add("plant", LTI(control.tf([2.0], [1.0, 3.0, 2.0])))
    d.connect("err.y", "ctrl.e")
    d.connect("ctrl.u", "lead.u")
    d.connect("lead.y", "plant.u")
    d.connect("plant.y", "err.u2")
    d.expose_input("r", "err.u1")
    d.expose_output("y", "plant.y")
    return d


def test_all_lti_diagram_matches_python_controls_own_interconnect():
    sys = to_control(lti_diagram())
    assert isinstance(sys, control.StateSpace)  # all blocks linear: a LinearICSystem
    assert [s.name for s in sys.syslist] == ["err", "ctrl", "lead", "plant"]
    assert sys.input_labels == ["r"] and sys.output_labels == ["y"]
    assert sys.state_labels[0] == "ctrl.lp.x"
    # the same systems, wired by python-control itself
    k = control.ss([], [], [], [[4.0]], inputs="e", outputs="yk", name="k")
    lp = control.ss(control.tf([10.0], [1.0, 10.0]), inputs="e", outputs="ylp", name="lp")
    csum = control.summing_junction(["yk", "ylp"], "uc", name="csum")
    err = control.summing_junction(["r", "-y"], "e", name="err")
    lead = control.ss(control.tf([1.0, 5.0], [1.0, 20.0]), inputs="uc", outputs="ul", name="lead")
    plant = control.ss(control.tf([2.0], [1.0, 3.0, 2.0]), inputs="ul", outputs="y", name="plant")
    ref = control.interconnect([err, k, lp, csum, lead, plant], inputs="r", outputs="y")
    # same poles: both are eigenvalues of 4x4 matrices of O(10) entries, rounding ~1e-13
    np.testing.assert_allclose(np.sort_complex(sys.poles()), np.sort_complex(ref.poles()), rtol=1e-10)
    s = 1j * np.logspace(-2, 3, 25)
    H, Href = sys(s, squeeze=False)[0, 0], ref(s, squeeze=False)[0, 0]
    np.testing.assert_allclose(H, Href, rtol=1e-10)
    # and the transfer function coefficients of the closed loop, normalized
    num, den = control.tfdata(control.ss2tf(sys))
    rnum, rden = control.tfdata(control.ss2tf(ref))
    a, b = np.poly1d(num[0][0]).c / den[0][0][0], np.poly1d(rnum[0][0]).c / rden[0][0][0]
    np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-12 * np.abs(b).max())  # the s^3 term is a rounding zero
    # linearize gives the same system, assembled by the bridge instead of python-control
    lin = linearize(lti_diagram())
    np.testing.assert_allclose(lin(s, squeeze=False)[0, 0], Href, rtol=1e-10)
    assert lin.state_labels == sys.state_labels


def test_linearized_plant_equals_analytic_jacobian():
    lam, x2, p, u = 0.12, -0.004, 0.001, 0.3
    c = P.c
    d = Diagram()
    d.add("ball", LevitatedBall(P, x0=(lam, x2 + c, p)))
    d.expose_input("u", "ball.u")
    for name in ("lam", "q", "p", "i", "y"):
        d.expose_output(name, f"ball.{name}")
    lin = linearize(d, x="initial", u=[u])  # the Jacobian at a moving point, by intent
    R, k, m = P.R, P.k, P.m
    A = [[R / k * x2, R / k * lam, 0.0], [0.0, 0.0, 1.0 / m], [lam / k, 0.0, 0.0]]
    C = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [-x2 / k, -lam / k, 0], [x2, lam, 0]]
    # the kernels are polynomials of degree <= 2: central differences are exact up to rounding
    np.testing.assert_allclose(lin.A, A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(lin.B, [[1.0], [0.0], [0.0]], atol=1e-12)
    np.testing.assert_allclose(lin.C, C, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(lin.D, 0.0, atol=1e-12)
    assert lin.state_labels == ["ball.lambda", "ball.q_minus_c", "ball.p"]
    assert lin.input_labels == ["u"] and lin.output_labels == ["lam", "q", "p", "i", "y"]


def _hand_polynomial():
    # lambda' = -Kp (lambda - lambda*) / alpha - Kp x2 - (alpha/m + Kp) p (R i cancels the resistive drop),
    # x2' = p / m, p' ~ (lambda* / k) d lambda:
    # det(sI - A) = s^3 + (Kp/alpha) s^2 + (lambda*/k)(alpha/m + Kp) s + (lambda*/k) Kp / m
    ls, k, m = P.flux_eq, P.k, P.m
    return np.array([1.0, KP / ALPHA, ls / k * (ALPHA / m + KP), ls / k * KP / m])


def test_state_feedback_loop_characteristic_polynomial():
    loop = paper_loop("state-feedback")
    with pytest.warns(TimePeriodicWarning, match="probe"):
        lin = linearize(loop, t=1.0, x="initial")
    idx = [lin.state_labels.index(f"ball.{s}") for s in ("lambda", "q_minus_c", "p")]
    others = [i for i in range(lin.nstates) if i not in idx]
    A = lin.A
    # the observer only watches: the plant rows do not read its states
    assert np.max(np.abs(A[np.ix_(idx, others)])) == 0.0
    coeffs = np.poly(A[np.ix_(idx, idx)])
    # linear after the cancellation: central differences are exact but for rounding, eps |u| / h with
    # h = 6e-6 |lambda| (~1e-10 of the slope), then the roots of a 3x3 matrix
    np.testing.assert_allclose(coeffs, _hand_polynomial(), rtol=1e-9)
    poles = np.sort_complex(np.roots(_hand_polynomial()))
    # docs/paper.md quotes -4.0 and -1.0 +- 97.9j
    np.testing.assert_allclose(poles, [-3.99031, -1.00933 - 97.8859j, -1.00933 + 97.8859j], rtol=1e-5)


def test_linearize_agrees_with_control_linearize_of_the_export():
    loop = paper_loop("state-feedback")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TimePeriodicWarning)
        lin = linearize(loop, t=1.0, x="initial")
    sys = to_control(loop)
    assert sys.state_labels == lin.state_labels
    assert [s.name for s in sys.syslist] == list(loop.blocks)
    ref = control.linearize(sys, initial_state(loop), [], t=1.0, eps=1e-9)
    # python-control's forward differences: a step of 1e-9 on theta2 ~ -1.7e-5 is 6e-5 of it,
    # and the algebraic flux y / (theta2 / eps) bends on that scale; rows compared to their largest entry
    scale = np.abs(lin.A).max(axis=1, keepdims=True)
    scale[scale == 0] = 1.0
    assert np.max(np.abs(lin.A - ref.A) / scale) < 2e-4
    np.testing.assert_allclose(ref.C, lin.C, atol=1e-6 * np.abs(lin.C).max())


def smooth_loop() -> Diagram:
    d = Diagram()
    d.add("ball", LevitatedBall(P, x0=(1.05 * P.flux_eq, -0.5e-3, 0.0)))
    d.add("ctrl", IDAPBC(P, KP, ALPHA))
    d.add("R", Constant(P.R))
    d.add("ref", Sine(0.5e-3, 2.0, offset=-0.5e-3))
    for name in ("lam", "q", "p", "i"):
        d.connect(f"ball.{name}", f"ctrl.{name}")
    d.connect("R.y", "ctrl.R")
    d.connect("ref.y", "ctrl.q_ref")
    d.connect("ctrl.u", "ball.u")
    d.expose_output("q", "ball.q")
    d.expose_output("u", "ctrl.u")
    return d


def test_input_output_response_of_the_export_matches_simulate():
    d = smooth_loop()
    res = simulate(d, 1.0, 1e-4, engine="interpreted")
    sys = to_control(d)
    out = control.input_output_response(
        sys,
        res.t,
        0,
        X0=initial_state(d),
        solve_ivp_method="DOP853",
        solve_ivp_kwargs={"rtol": 1e-11, "atol": 1e-14},
    )
    # RK4 at dt = 1e-4 against DOP853 at rtol 1e-11 on poles <= 100 rad/s: (100 dt)^4 ~ 1e-8
    # of the excursions; measured 2.5e-13 m on 5e-4 m and 1.3e-9 V on 0.96 V
    assert np.max(np.abs(out.outputs[0] - res["q"])) < 1e-8 * np.ptp(res["q"])
    assert np.max(np.abs(out.outputs[1] - res["u"])) < 1e-7 * np.ptp(res["u"])


def _pade_remainder(order: int, x: np.ndarray) -> np.ndarray:
    # leading term of exp(-x) - R_nn(x): (n!)^2 / ((2n)! (2n+1)!) x^(2n+1)
    n = order
    return math.factorial(n) ** 2 / (math.factorial(2 * n) * math.factorial(2 * n + 1)) * x ** (2 * n + 1)


@pytest.mark.parametrize("order", [3, 5])
def test_pade_delay_and_wzoh_against_exact_frequency_response(order):
    d, w = 1.0 / 30.0, 1.0 / 15.0
    delay = to_control(Delay(d), pade_order=order)
    wzoh = to_control(WZOH(w), pade_order=order)
    x = np.linspace(0.05, 4.0, 40)  # omega times the delay or window: the stated bandwidth
    err_d = np.abs(delay(1j * x / d, squeeze=False)[0, 0] - np.exp(-1j * x))
    s = 1j * x / w
    err_w = np.abs(wzoh(s, squeeze=False)[0, 0] - (1.0 - np.exp(-s * w)) / (s * w))
    # the Pade remainder bounds both (divided by x for the WZOH), with 10 % slack and a rounding floor;
    # measured for order 5 at x = 4: 2.8e-4 and 7.1e-5
    bound = 1.1 * _pade_remainder(order, x) + 1e-12
    assert np.all(err_d <= bound)
    assert np.all(err_w <= bound / x)
    # WZOH has the integrator of its moving sum: an uncontrollable pole at 0, the rest from the Pade line
    assert np.min(np.abs(wzoh.poles())) < 1e-9


def test_delay_starts_at_its_initial_value():
    dl = Delay(0.1, initial=2.0)
    sys = to_control(dl)
    x0 = initial_state(dl)
    out = control.input_output_response(sys, np.linspace(0, 0.05, 6), 2.0, X0=x0)
    np.testing.assert_allclose(out.outputs, 2.0, rtol=1e-9)  # at rest: Pade DC gain 1


def test_inner_signals_and_python_control_names():
    loop = paper_loop("state-feedback")
    sys = to_control(loop)
    obs = next(s for s in sys.syslist if s.name == "obs")
    assert "yv_hat" in obs.output_labels
    assert "theta2.theta" in obs.state_labels
    assert "obs.delay.u_pade0" in sys.state_labels
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TimePeriodicWarning)
        lin = linearize(loop, t=1.0, x="initial", outputs=["obs.theta2.theta", "q"])
    assert lin.output_labels == ["obs_theta2_theta", "q"]  # python-control refuses dots in signal names
    i = lin.state_labels.index("obs.theta2.theta")
    np.testing.assert_array_equal(lin.C[0], np.eye(lin.nstates)[i])


def test_discrete_blocks_get_continuous_equivalents():
    T = 0.01
    G = control.tf([3.0], [1.0, 2.0])
    d = Diagram()
    d.add("noise", UniformNoise(1.0, 3.0, sample_period=T))
    d.add("zoh", ZeroOrderHold(T))
    d.add("dlti", DiscreteLTI(G, T))
    d.add("sum", Sum("++"))
    d.connect("noise.y", "sum.u1")
    d.connect("zoh.y", "dlti.u")
    d.expose_input("r", "zoh.u", "sum.u2")
    d.expose_output("y", "dlti.y")
    d.expose_output("s", "sum.y")
    with pytest.warns(ApproximationWarning, match=r"holds of 'zoh' \(ZeroOrderHold, T = 0.01 s\), 'dlti'"):
        lin = linearize(d, sampled=False, pade_order=2)
    # DiscreteLTI -> the continuous system it samples (matrix log), ZOH -> identity, each behind e^{-s T / 2}
    slow = [p for p in lin.poles() if abs(p) < 100]
    np.testing.assert_allclose(slow, [-2.0], rtol=1e-9)
    np.testing.assert_allclose(lin(0.0, squeeze=False)[0, 0], 1.5, rtol=1e-9)
    sampled = linearize(d)  # by default the exact discrete-time model: the hold, then G sampled
    assert sampled.dt == T
    np.testing.assert_allclose(sampled.poles(), [math.exp(-2.0 * T)], rtol=1e-12)
    np.testing.assert_allclose(sampled(1.0, squeeze=False)[0, 0], 1.5, rtol=1e-9)
    op = operating_point(d, u=[0.25])
    assert op["noise.y"] == pytest.approx(2.0, abs=1e-15)  # the noise's mean
    assert op["s"] == pytest.approx(2.25, abs=1e-15)


class _Counter(Block):
    def __init__(self):
        super().__init__(inputs={"u": 1}, outputs={"y": 1}, state="discrete", x0=[0.0], sample_period=0.1)

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[0]

    @staticmethod
    def update(t, x, u, p, xn):
        xn[0] = x[0] + u[0]


def _abs(t, u, p, y):
    y[0] = abs(u[0])


def test_bad_input_gets_clear_errors():
    d = Diagram()
    d.add("g", Gain(2.0))
    d.add("f", LowPass(1.0))
    d.connect("g.y", "f.u")
    d.expose_output("y", "f.y")
    with pytest.raises(DiagramError, match=r"unconnected input.*g\.u"):
        linearize(d)
    with pytest.raises(DiagramError, match=r"unconnected input.*g\.u"):
        to_control(d)
    kink = Diagram()
    kink.add("c", Constant(0.0))
    kink.add("abs", Function(_abs))
    kink.add("f", LowPass(1.0))
    kink.connect("c.y", "abs.u")
    kink.connect("abs.y", "f.u")
    with pytest.raises(LinearizationError, match=r"'abs' \(Function\) is not differentiable in input u = 0"):
        linearize(kink)
    # the projection of eq. 21 at its bound: theta2 / eps = l
    vo = VirtualOutput(eps=1 / 300, l=-5e-4)
    proj = Diagram()
    proj.add("theta", Constant(-5e-4 / 300))
    proj.add("yv", vo)
    proj.connect("theta.y", "yv.theta2")
    proj.expose_output("yv", "yv.yv_hat")
    with pytest.raises(LinearizationError, match=r"'yv' \(VirtualOutput\) is not differentiable in input theta2"):
        linearize(proj)
    proj2 = Diagram()
    proj2.add("theta", Constant(-4e-3 / 300))  # inside the domain: fine, slope 1 / eps
    proj2.add("yv", VirtualOutput(eps=1 / 300, l=-5e-4))
    proj2.connect("theta.y", "yv.theta2")
    proj2.expose_output("yv", "yv.yv_hat")
    assert linearize(proj2).nstates == 0
    disc = Diagram()
    disc.add("k", _Counter())
    disc.expose_input("u", "k.u")
    disc.expose_output("y", "k.y")
    with pytest.raises(DiagramError, match=r"'k' \(_Counter\) is discrete with a state"):
        with pytest.warns(ApproximationWarning):
            to_control(disc, sampled=False)  # a continuous model needs its continuous equivalent
    counter = to_control(disc)  # sampled, it needs none: x[k+1] = x[k] + u[k]
    assert counter.dt == 0.1 and counter.A[0, 0] == pytest.approx(1.0) and counter.B[0, 0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="pade_order must be an integer >= 1"):
        to_control(Delay(0.1), pade_order=0)
    with pytest.raises(ValueError, match=r"x has 2 entries; the model has 1 \(block\.x\)"):
        linearize(LowPass(1.0), x=[0.0, 1.0])
    with pytest.raises(ValueError, match="unknown name 'f.z'.*block.x"):
        linearize(LowPass(1.0), x={"f.z": 1.0})


def test_linearization_doc_example_runs():
    import re
    from pathlib import Path

    doc = Path(__file__).resolve().parents[3] / "docs" / "linearization.md"
    blocks = re.findall(r"```python\n(.*?)```", doc.read_text(), flags=re.S)
    ns: dict = {}
    exec(compile("\n".join(blocks), str(doc), "exec"), ns)  # noqa: S102
    # a double integrator-like plant 4 / (s (s + 2)) with a 50 ms delay in the loop: stable, and the
    # bridge's assembly equals python-control's interconnect
    assert np.all(ns["sys_ct"].poles().real < 0)
    s = 1j * np.array([0.1, 1.0, 10.0])
    np.testing.assert_allclose(ns["lin"](s, squeeze=False), ns["sys_ct"](s, squeeze=False), rtol=1e-10)


def test_linearization_doc_names_the_modules_that_hold_the_code():
    # docs/linearization.md, "Where the code is": each module it lists exists and holds the names it
    # gives, and every module of the package is listed, so a move shows up here
    import importlib
    import re
    from pathlib import Path

    import systems.bridge

    doc = (Path(__file__).resolve().parents[3] / "docs" / "linearization.md").read_text()
    section = doc.split("## Where the code is", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `(\w+)\.py` \| (.*?): ", section, flags=re.M)
    package = Path(systems.bridge.__file__).parent
    assert {m for m, _ in rows} == {p.stem for p in package.glob("*.py")} - {"__init__"}
    for module, names in rows:
        mod = importlib.import_module(f"systems.bridge.{module}")
        for name in re.findall(r"`(\w+)`", names):
            assert hasattr(mod, name), f"docs/linearization.md: systems.bridge.{module} has no {name}"
    assert set(systems.bridge.__all__) <= {n for _, names in rows for n in re.findall(r"`(\w+)`", names)}


# -- no silent wrong answers --------------------------------------------------------------------------


def _floor(t, u, p, y):
    y[0] = math.floor(u[0])


def _gear_force(t, u, p, y):
    # python-control's cruise-control vehicle: the torque curve depends on int(gear)
    y[0] = 50.0 * u[0] - 3.0 * int(u[1]) * u[0]


def _through(block: Block, n_in: int = 1) -> Diagram:
    d = Diagram()
    d.add("f", block)
    names = [p.name for p in block.inputs]
    if n_in == 1:
        d.expose_input("u", f"f.{names[0]}")
    else:
        for n in names:
            d.expose_input(n, f"f.{n}")
    d.expose_output("y", "f.y")
    return d


def test_linearizing_across_a_jump_is_refused_by_name():
    # the difference quotient of floor at 4 is 1 / (2 h) = 20833, a number with no meaning
    with pytest.raises(LinearizationError, match=r"'f' \(Function\) jumps at input u = 4: its output y changes by 1"):
        linearize(_through(Function(_floor)), u=[4.0])
    assert linearize(_through(Function(_floor)), u=[4.5]).D[0, 0] == 0.0  # between the jumps: flat
    gear = Function(_gear_force, inputs={"v": 1, "gear": 1})
    with pytest.raises(LinearizationError, match=r"jumps at input gear = 4"):
        linearize(_through(gear, 2), u=[20.0, 4.0])
    lin = linearize(_through(gear, 2), u=[20.0, 4.5])  # within a gear: 50 - 3 * 4, and 0 in the gear
    np.testing.assert_allclose(lin.D, [[38.0, 0.0]], atol=1e-6)


def _offset_gain(t, u, p, y):
    # terms of 20 around a slope of 3401: the controller's u = R i - k1 (lam - lam*) - k2 q ... at q = 0
    y[0] = 20.0 + 3401.0 * u[0] - 17.0 * u[1]


def test_a_variable_at_zero_up_to_rounding_gets_a_resolving_step():
    # a relative step of a position of 1e-18 m is 6e-24 m: f moves by 2e-20 against its rounding of
    # 4e-15, and the slope was rounding noise (1e5 off, and different on every CPU's BLAS)
    f = _through(Function(_offset_gain, inputs={"q": 1, "lam": 1}), 2)
    for q in (1e-18, -3e-16, 2e-12):
        D = linearize(f, u=[q, 0.1]).D
        np.testing.assert_allclose(D, [[3401.0, -17.0]], rtol=1e-7)


def test_operating_point_time_and_values_must_be_finite():
    d = _through(LowPass(2.0))
    for bad in (float("nan"), float("inf"), "1"):
        with pytest.raises((TypeError, ValueError), match=r"t \(the time of the operating point, s\) must be"):
            linearize(d, t=bad)
        with pytest.raises((TypeError, ValueError), match=r"t \(the time of the operating point, s\) must be"):
            operating_point(d, t=bad)
    with pytest.raises(ValueError, match=r"x\['f.x'\] must be finite"):
        linearize(d, x={"f.x": float("nan")})
    with pytest.raises(TypeError, match=r"u\['u'\] must be a real number"):
        linearize(d, u={"u": "a"})


def test_default_point_that_is_not_an_equilibrium_is_said():
    from systems.bridge import OperatingPointWarning

    moving = _through(LowPass(2.0, x0=1.0))  # x' = 2 (u - x) = -2 at u = 0
    with pytest.warns(OperatingPointWarning, match=r"not an equilibrium: the derivative of f.x is -2"):
        linearize(moving)
    with warnings.catch_warnings():
        warnings.simplefilter("error", OperatingPointWarning)
        linearize(moving, x="initial")  # asked for: no warning
        linearize(moving, u=[1.0])  # at rest there
        assert linearize(moving, x="equilibrium").A[0, 0] == pytest.approx(-2.0)


def test_equilibrium_search_folds_scipy_warnings_into_its_error():
    from scipy.linalg import LinAlgWarning

    from blocks import Integrator

    d = Diagram()
    d.add("one", Constant(1.0))
    d.add("int", Integrator())
    d.connect("one.y", "int.u")
    d.expose_output("y", "int.y")
    with warnings.catch_warnings():
        warnings.simplefilter("error", LinAlgWarning)  # scipy's raw warnings no longer reach the user
        with pytest.raises(
            LinearizationError, match=r"no equilibrium.*singular or ill-conditioned at \d+ of \d+ steps"
        ):
            operating_point(d, x="equilibrium")


def test_to_control_follows_an_entry_of_a_vector_port():
    # "p.y[1]" wired to a gain: the export connects that one python-control signal, as linearize does
    A, B = np.array([[-1.0, 0.0], [0.0, -3.0]]), np.array([[1.0], [2.0]])
    d = Diagram()
    d.add("p", LTI((A, B, np.eye(2), np.zeros((2, 1)))))
    d.add("g", Gain(5.0))
    d.connect("p.y[1]", "g.u")
    d.expose_input("u", "p.u")
    d.expose_output("y", "g.y")
    s = np.array([0.5j, 2.0j])
    want = 5.0 * 2.0 / (s + 3.0)
    np.testing.assert_allclose(to_control(d)(s, squeeze=True), want, rtol=1e-12)
    np.testing.assert_allclose(linearize(d, x="initial")(s, squeeze=True), want, rtol=1e-12)
