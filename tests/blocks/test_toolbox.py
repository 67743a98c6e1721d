"""The toolbox blocks (issue 14): analytic responses, both engines, the bridge, python-control's cruise control."""

from __future__ import annotations

import math
import re
import runpy
from pathlib import Path
from types import SimpleNamespace

import control
import numpy as np
import pytest
import scipy.signal

from blocks import (
    PID,
    Block,
    Clock,
    Constant,
    DeadZone,
    Demux,
    DiscretePID,
    DiscreteTransferFunction,
    Gain,
    Integrator,
    Lookup1D,
    LowPass,
    Mux,
    ProbingSignal,
    Quantizer,
    Ramp,
    RateLimiter,
    Relay,
    Saturation,
    Selector,
    Sine,
    Step,
    Sum,
    Switch,
    TransferFunction,
)
from systems import Diagram, DiagramError, LinearizationError
from systems import simulate as _simulate
from systems.bridge import ApproximationWarning, linearize, to_control


def simulate(*args, **kwargs):
    """The interpreted engine under test: engine="auto" would choose by the state of the compile cache."""
    return _simulate(*args, engine="interpreted", **kwargs)


def _run(blocks: dict, wires=(), t_final=1.0, dt=1e-3, **kw):
    d = Diagram()
    for name, blk in blocks.items():
        d.add(name, blk)
    for src, *dst in wires:
        d.connect(src, *dst)
    return simulate(d, t_final, dt, **kw)


# -- static maps with corners -----------------------------------------------------------------------------


def test_saturation_dead_zone_and_quantizer_are_their_formulas():
    # the very operations of each formula on the recorded input: equal to the last bit
    r = _run(
        {
            "s": Sine(2.0, 1.5),
            "sat": Saturation(-0.5, 1.0),
            "dz": DeadZone(-0.5, 1.0),
            "q": Quantizer(0.3, offset=0.1),
        },
        [("s.y", "sat.u", "dz.u", "q.u")],
    )
    u = r["s.y"]
    assert u.min() < -1.9 and u.max() > 1.9  # both sides of every corner visited
    np.testing.assert_array_equal(r["sat.y"], np.clip(u, -0.5, 1.0))
    np.testing.assert_array_equal(r["dz.y"], np.where(u > 1.0, u - 1.0, np.where(u < -0.5, u + 0.5, 0.0)))
    np.testing.assert_array_equal(r["q.y"], 0.1 + 0.3 * np.floor((u - 0.1) / 0.3 + 0.5))
    levels = (r["q.y"] - 0.1) / 0.3
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-12)  # on the ADC's levels ...
    assert np.all(np.abs(r["q.y"] - u) <= 0.15 + 1e-12)  # ... within half a step of the input


def test_switch_passes_u1_from_the_threshold_on():
    for criterion, at_threshold in ((">=", 1.0), (">", 2.0)):
        blocks = {"c": Ramp(1.0, initial=-0.5), "a": Constant(1.0), "b": Constant(2.0), "sw": Switch(0.0, criterion)}
        r = _run(blocks, [("a.y", "sw.u1"), ("b.y", "sw.u2"), ("c.y", "sw.control")], t_final=1.0, dt=0.25)
        # control -0.5, -0.25, 0, 0.25, 0.5: u2 below the threshold, u1 above, the criterion's choice at it
        assert r["sw.y"].tolist() == [2.0, 2.0, at_threshold, 1.0, 1.0]
    vec = {"a": Constant([1.0, 2.0]), "b": Constant([3.0, 4.0]), "c": Constant(-1.0), "sw": Switch(size=2)}
    r = _run(vec, [("a.y", "sw.u1"), ("b.y", "sw.u2"), ("c.y", "sw.control")], t_final=0.01, dt=0.01)
    assert r["sw.y"][0].tolist() == [3.0, 4.0]


# -- memories ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("sample_period", [None, 0.01])
def test_relay_switches_at_its_points_on_the_step_grid(sample_period):
    # u = 2 sin(2 pi t) reaches on = 1 at t = 1/12 (mod 1) and falls to off = -1 at 7/12: on in between
    relay = Relay(on=1.0, off=-1.0, y_on=5.0, y_off=-5.0, sample_period=sample_period)
    r = _run({"s": Sine(2.0, 1.0), "relay": relay}, [("s.y", "relay.u")], t_final=2.5)
    T = 1e-3 if sample_period is None else sample_period
    hit = np.floor(r.t / T + 1e-9) * T  # the relay decides at its last sample hit
    phase = hit - np.floor(hit)
    on = (phase >= 1 / 12) & (phase < 7 / 12)
    np.testing.assert_array_equal(r["relay.y"], np.where(on, 5.0, -5.0))
    assert np.count_nonzero(np.diff(on.astype(int)) == 1) == 3  # three switch-ons in 2.5 s, hysteresis kept


def test_relay_keeps_its_state_inside_the_band():
    for initially_on, y in ((False, 0.0), (True, 1.0)):
        r = _run({"c": Constant(0.0), "relay": Relay(0.5, -0.5, initially_on=initially_on)}, [("c.y", "relay.u")])
        assert np.all(r["relay.y"] == y)


def test_rate_limiter_ramps_at_its_rates():
    # from 0 up at 2 / s (0.02 a sample) to 1, held, then down at 4 / s (0.04 a sample) to -1 from t = 1
    T = 0.01
    rl = RateLimiter(2.0, 4.0, sample_period=T)
    r = _run({"u": Step(1.0, before=1.0, after=-1.0), "rl": rl}, [("u.y", "rl.u")], t_final=2.0, dt=T)
    k = np.arange(r.t.size)
    expected = np.where(r.t < 1.0 - 1e-9, np.minimum(0.02 * (k + 1), 1.0), np.maximum(1.0 - 0.04 * (k - 99), -1.0))
    np.testing.assert_allclose(r["rl.y"], expected, rtol=0.0, atol=1e-12)  # sums of 0.02: rounding only
    assert np.all(np.abs(np.diff(r["rl.y"])) <= 0.04 + 1e-12)
    held = _run({"u": Sine(1.0, 0.5), "rl": RateLimiter(100.0, sample_period=T)}, [("u.y", "rl.u")], dt=T)
    # a limit never reached: the input itself, up to the rounding of x + (u - x)
    np.testing.assert_allclose(held["rl.y"], held["u.y"], rtol=0.0, atol=2e-16)


# -- sources, tables, routing -----------------------------------------------------------------------------


def test_clock_and_ramp():
    r = _run({"clk": Clock(), "ramp": Ramp(2.0, start=0.5, initial=-1.0)}, t_final=1.0, dt=0.125)
    np.testing.assert_array_equal(r["clk.y"], r.t)
    np.testing.assert_array_equal(r["ramp.y"], -1.0 + 2.0 * np.maximum(r.t - 0.5, 0.0))
    # continuous in time: integrated by RK4, a ramp starting off the grid costs a kink, 1/2 slope dt^2 at most
    r = _run({"ramp": Ramp(1.0, start=0.3005), "i": Integrator()}, [("ramp.y", "i.u")], t_final=1.0, dt=1e-3)
    assert abs(r["i.y"][-1] - 0.5 * (1.0 - 0.3005) ** 2) < 0.5 * 1e-6


def test_lookup_interpolates_clamps_and_extrapolates():
    xs, ys = [0.0, 0.5, 2.0], [1.0, -1.0, 2.0]
    r = _run(
        {"c": Ramp(1.0, initial=-1.0), "hold": Lookup1D(xs, ys), "extend": Lookup1D(xs, ys, extrapolate=True)},
        [("c.y", "hold.u", "extend.u")],
        t_final=4.0,
        dt=0.01,
    )
    u = r["c.y"]
    np.testing.assert_allclose(r["hold.y"], np.interp(u, xs, ys), rtol=0.0, atol=1e-15)
    below, above = 1.0 + u * (-2.0 / 0.5), -1.0 + (u - 0.5) * (3.0 / 1.5)
    ext = np.where(u < 0.0, below, np.where(u > 2.0, above, np.interp(u, xs, ys)))
    np.testing.assert_allclose(r["extend.y"], ext, rtol=0.0, atol=1e-14)
    table = Lookup1D(xs, ys).with_params(values=[0.0, 1.0, 4.0])  # a new table of the same length, per run
    assert table.evaluate(0.0, u=[1.25])[0].tolist() == [2.5]


def test_mux_demux_and_selector_route_entries():
    blocks = {
        "a": Constant(1.0),
        "b": Constant([2.0, 3.0]),
        "mux": Mux([1, 2]),
        "sel": Selector([2, 0, 2], size=3),
        "dmx": Demux([2, 1]),
    }
    wires = [("a.y", "mux.u1"), ("b.y", "mux.u2"), ("mux.y", "sel.u"), ("sel.y", "dmx.u")]
    r = _run(blocks, wires, t_final=0.01, dt=0.01)
    assert r["mux.y"][0].tolist() == [1.0, 2.0, 3.0]
    assert r["sel.y"][0].tolist() == [3.0, 1.0, 3.0]
    assert r["dmx.y1"][0].tolist() == [3.0, 1.0] and r["dmx.y2"][0] == 3.0
    # an entry of a vector port by a Selector is the entry the address "b.y[1]" reads
    d = Diagram()
    d.add("b", Constant([2.0, 3.0]))
    d.add("pick", Selector(1, size=2))
    d.add("k", Gain(10.0))
    d.add("k2", Gain(10.0))
    d.connect("b.y", "pick.u")
    d.connect("pick.y", "k.u")
    d.connect("b.y[1]", "k2.u")
    r = simulate(d, 0.01, 0.01)
    assert r["k.y"][0] == r["k2.y"][0] == 30.0


# -- transfer functions -----------------------------------------------------------------------------------


def test_transfer_function_step_responses_are_analytic():
    # 1 / (s + 1)^2: y = 1 - (1 + t) e^-t; (s + 3) / (s + 1): y = 3 - 2 e^-t, fed through.
    # RK4 at dt = 1e-3 on time constants of 1 s: a global error ~ dt^4 / 5! ~ 1e-14, well inside 1e-11.
    r = _run(
        {
            "one": Constant(1.0),
            "g2": TransferFunction([1.0], [1.0, 2.0, 1.0]),
            "lead": TransferFunction([1, 3], [1, 1]),
        },
        [("one.y", "g2.u", "lead.u")],
        t_final=5.0,
    )
    t = r.t
    np.testing.assert_allclose(r["g2.y"], 1.0 - (1.0 + t) * np.exp(-t), rtol=0.0, atol=1e-11)
    np.testing.assert_allclose(r["lead.y"], 3.0 - 2.0 * np.exp(-t), rtol=0.0, atol=1e-11)
    assert not TransferFunction([1.0], [1.0, 1.0]).has_feedthrough()
    assert TransferFunction([1.0, 3.0], [1.0, 1.0]).has_feedthrough()
    tf = TransferFunction([0.0, 2.0, 4.0], [2.0, 2.0, 8.0])  # leading zeros dropped, den made monic
    assert tf.n_states == 2 and tf.param("A").tolist() == [[-1.0, -4.0], [1.0, 0.0]]


def test_discrete_transfer_function_is_dlsim():
    num, den, T = [0.5, 0.2, 0.1], [1.0, -0.9, 0.2], 0.01
    r = _run({"s": Sine(1.0, 3.0), "h": DiscreteTransferFunction(num, den, T)}, [("s.y", "h.u")], t_final=1.0, dt=T)
    _, y = scipy.signal.dlsim((num, den, T), r["s.y"])
    np.testing.assert_allclose(r["h.y"], y[:, 0], rtol=0.0, atol=1e-14)  # the same realization and recursion


# -- PID --------------------------------------------------------------------------------------------------


def test_pid_terms_are_analytic_on_a_ramp():
    # e = t: kp t + ki t^2 / 2 + kd N s / (s + N) t = kd (1 - e^-Nt). RK4, N dt = 0.02: error ~ 1e-12.
    pid = PID(2.0, 3.0, 0.5, N=20.0)
    r = _run({"e": Ramp(1.0), "pid": pid}, [("e.y", "pid.e")], t_final=1.0)
    t = r.t
    np.testing.assert_allclose(r["pid.y"], 2 * t + 1.5 * t**2 + 0.5 * (1 - np.exp(-20 * t)), rtol=0.0, atol=1e-9)
    assert pid.state_names == ("integral", "filter") and PID(1.0, 1.0).state_names == ("integral",)
    assert PID(1.0).state_kind == "none"


def _windup(kb: float) -> np.ndarray:
    """y of PID(1, 1, limits=(-10, 2), kb) on e = 1, then -1 from t = 5, sampled at t = 0, 1e-3, ..., 8."""
    r = _run(
        {"e": Step(5.0, before=1.0, after=-1.0), "pid": PID(1.0, 1.0, limits=(-10.0, 2.0), kb=kb)},
        [("e.y", "pid.e")],
        t_final=8.0,
    )
    return r.t, r["pid.y"]


def test_pid_back_calculation_bleeds_the_integral_while_the_output_is_held():
    # without anti-windup the integral grows to 5 while y is held at 2, and y leaves the limit at t = 7 only
    t, y = _windup(0.0)
    np.testing.assert_allclose(y, np.where(t < 5, np.minimum(1 + t, 2.0), np.minimum(9.0 - t, 2.0)), atol=1e-9)
    # kb = 2: held from t = 1, i' = 1 + 2 (2 - 1 - i) -> i_inf = 1.5; from t = 5 (v < 2 at once) i' = -1
    t, y = _windup(2.0)
    i5 = 1.5 - 0.5 * math.exp(-2.0 * 4.0)
    expected = np.where(t <= 1, 1 + t, np.where(t < 5, 2.0, -1.0 + i5 - (t - 5.0)))
    np.testing.assert_allclose(y, expected, rtol=0.0, atol=1e-9)  # RK4 on e^{-2 t}, dt = 1e-3: ~1e-13


def _alpha(method: str, T: float) -> control.TransferFunction:
    z = control.tf([1.0, 0.0], [1.0], T)
    return {"forward": T / (z - 1), "backward": T * z / (z - 1), "tustin": T / 2 * (z + 1) / (z - 1)}[method]


@pytest.mark.parametrize("method", ["forward", "backward", "tustin"])
def test_discrete_pid_is_its_transfer_function(method):
    # kp + ki a(z) + kd N / (1 + N a(z)), a(z) the method's integrator: Simulink's Discrete PID forms
    T, kp, ki, kd, N = 0.01, 2.0, 3.0, 0.1, 20.0
    pid = DiscretePID(kp, ki, kd, N=N, sample_period=T, method=method)
    r = _run({"s": Sine(1.0, 2.0, phase=0.3), "pid": pid}, [("s.y", "pid.e")], t_final=1.0, dt=T)
    a = _alpha(method, T)
    C = kp + ki * a + kd * N / (1 + N * a)
    expected = control.forced_response(C, T=r.t, U=r["s.y"]).outputs
    np.testing.assert_allclose(r["pid.y"], expected, rtol=0.0, atol=1e-10)  # two realizations: rounding apart
    sampled = linearize(_through(pid))  # the bridge's exact sampled model: the same C(z)
    w = np.array([0.3, 3.0, 30.0]) * T
    np.testing.assert_allclose(sampled(np.exp(1j * w)), C(np.exp(1j * w)), rtol=1e-8)


@pytest.mark.parametrize("method, c", [("forward", 0.0), ("backward", 1.0), ("tustin", 0.5)])
def test_discrete_pid_anti_windup_follows_its_equations(method, c):
    # the module's equations, by hand: i = s + c T ki e, v = kp e + i, y = clip(v), s += T (ki e + kb (y - v))
    T, kp, ki, kb = 0.01, 1.0, 1.0, 2.0
    pid = DiscretePID(kp, ki, sample_period=T, method=method, limits=(-10.0, 2.0), kb=kb)
    r = _run({"e": Step(5.0, before=1.0, after=-1.0), "pid": pid}, [("e.y", "pid.e")], t_final=8.0, dt=T)
    s, ys = 0.0, []
    for e in np.where(r.t < 5.0 - 1e-9, 1.0, -1.0):
        v = kp * e + (s + c * T * ki * e)
        y = min(max(v, -10.0), 2.0)
        ys.append(y)
        s = s + T * (ki * e + kb * (y - v))
    np.testing.assert_allclose(r["pid.y"], ys, rtol=1e-14, atol=1e-14)
    assert r["pid.y"].max() == 2.0 and r["pid.y"][r.t > 5.01].max() < 1.0  # held, then released at once


def test_each_block_states_its_feedthrough():
    direct = [Saturation(0, 1), DeadZone(0, 1), Quantizer(1.0), Switch(), Relay(1, 0), Lookup1D([0, 1], [0, 1])]
    direct += [RateLimiter(1.0, sample_period=0.1), Mux(), Demux(), Selector(0, 2), PID(1.0)]
    direct += [DiscretePID(0.0, 1.0, sample_period=0.1, method="backward"), TransferFunction([1, 0], [1, 1])]
    assert all(b.has_feedthrough() for b in direct)
    none = [PID(0.0, 1.0), DiscretePID(0.0, 1.0, sample_period=0.1, method="forward"), TransferFunction([1], [1, 1])]
    assert not any(b.has_feedthrough() for b in none)
    for ctrl, loop in ((PID(0.0, 1.0), False), (PID(1.0, 1.0), True)):
        d = Diagram()
        d.add("c", ctrl)
        d.add("k", Gain(-1.0))
        d.connect("c.y", "k.u")
        d.connect("k.y", "c.e")
        if loop:  # a proportional path closes an algebraic loop with the gain
            with pytest.raises(DiagramError, match="algebraic loop"):
                simulate(d, 0.01, 1e-3)
        else:
            assert simulate(d, 0.01, 1e-3)["c.y"][-1] == 0.0


BAD = [
    (lambda: Saturation(1.0, 0.0), r"Saturation: parameters lower = 1\.0, upper = 0\.0 must satisfy lower <= upper"),
    (lambda: Relay(on=-1.0, off=1.0), r"Relay: parameters off = 1\.0, on = -1\.0 must satisfy off <= on"),
    (lambda: Quantizer(0.0), r"Quantizer: parameter step must be > 0, got 0\.0"),
    (lambda: Switch(criterion="=="), r"Switch: criterion must be '>=' or '>', got '=='"),
    (lambda: RateLimiter(-1.0, sample_period=0.1), r"RateLimiter: parameter rising must be > 0, got -1\.0"),
    (lambda: RateLimiter(1.0, sample_period=0.1, y0=[1, 2], size=3), r"RateLimiter: y0 takes 1 or size = 3 values"),
    (lambda: Lookup1D([0.0, 0.0], [1.0, 2.0]), r"Lookup1D: breakpoints must be strictly increasing; breakpoints\[0\]"),
    (lambda: Lookup1D([0.0, 1.0], [1.0]), r"Lookup1D: values must have the shape of breakpoints \(2,\), got \(1,\)"),
    (lambda: Selector([3], size=3), r"Selector: parameter indices must be whole numbers in \[0, 3\), got \[3\]"),
    (lambda: Mux([1, 0]), r"Mux: parameter sizes\[1\] must be a positive integer, got 0"),
    (lambda: TransferFunction([1, 0, 0], [1, 1]), r"TransferFunction: num / den is improper \(degree 2 over 1\)"),
    (lambda: TransferFunction([1], [2]), r"TransferFunction: den must be a polynomial of degree >= 1"),
    (lambda: DiscreteTransferFunction([1], [1, 0.5], 0.0), r"DiscreteTransferFunction: parameter sample_period"),
    (lambda: PID(1.0, limits=(1.0,)), r"PID: limits must be None or a pair \(lower, upper\), got \(1\.0,\)"),
    (lambda: PID(1.0, limits=(1.0, 1.0)), r"PID: parameters limited = 1\.0, lower = 1\.0, upper = 1\.0 must satisfy"),
    (lambda: PID(1.0, integral0=1.0), r"PID: integral0 = 1\.0 needs an integral term \(ki != 0\)"),
    (lambda: DiscretePID(1.0, sample_period=0.1, method="euler"), r"DiscretePID: method must be one of"),
    (lambda: DiscretePID(1, 1, 1, N=300.0, sample_period=0.01, method="forward"), r"N sample_period < 2"),
]


@pytest.mark.parametrize("make, pattern", BAD, ids=[p[:40] for _, p in BAD])
def test_bad_arguments_name_the_block_and_what_is_valid(make, pattern):
    with pytest.raises((TypeError, ValueError), match=pattern):
        make()


def test_a_pid_keeps_the_structure_it_was_built_with():
    # a zero gain has no state, no limits no limit: an override cannot add them (it says how to)
    cases = [
        (PID(1.0), {"ki": 1.0}, "the integral term of a PID built with ki = 0"),
        (PID(1.0), {"kd": 1.0}, "the derivative term of a PID built with kd = 0"),
        (PID(1.0, 1.0), {"lower": -1.0}, "an output limit of a PID built with limits=None"),
        (PID(1.0, 1.0), {"kb": 3.0}, "the anti-windup of a PID built without limits or without an integral term"),
        (PID(0.0, 1.0), {"kp": 1.0}, "a nonzero kp, which adds direct feedthrough to a PID built without"),
        (DiscretePID(1.0, 1.0, sample_period=0.1), {"sample_period": 0.2}, "the sample period"),
    ]
    for blk, override, reason in cases:
        with pytest.raises(ValueError, match=rf"{blk.kind}: parameter {next(iter(override))} sets {re.escape(reason)}"):
            blk.with_params(**override)
    pid = PID(1.0, 1.0, 0.5, limits=(-1.0, 1.0))
    assert pid.with_params(ki=0.0, kd=0.0, lower=-2.0).param("lower") == -2.0  # within its structure: any value


# -- the bridge: slopes inside the smooth region, the block's own words at a corner ------------------------


def _through(block: Block) -> Diagram:
    d = Diagram()
    d.add("f", block)
    for port in block.inputs:
        d.expose_input(port.name, f"f.{port.name}")
    d.expose_output("y", "f.y")
    return d


# block, operating points inside (u, x, D), a corner (u, x), the block's declaration the refusal quotes
BRIDGE = [
    (Saturation(-1.0, 1.0), [([0.3], None, [[1.0]]), ([2.0], None, [[0.0]])], ([1.0], None), "has kinks"),
    (DeadZone(-0.5, 0.5), [([0.1], None, [[0.0]]), ([2.0], None, [[1.0]])], ([0.5], None), "has kinks"),
    (Quantizer(0.5), [([0.1], None, [[0.0]])], ([0.25], None), "jumps by step"),
    (
        Switch(0.5),
        [([1.0, 2.0, 1.0], None, [[1, 0, 0]]), ([1.0, 2.0, 0.0], None, [[0, 1, 0]])],
        ([1, 2, 0.5], None),
        "jumps",
    ),
    (Relay(1.0, -1.0), [([0.0], None, [[0.0]])], ([1.0], None), "jumps between y_off and y_on"),
    (Relay(1.0, -1.0, sample_period=0.1), [([0.0], [0.0], [[0.0]])], ([-1.0], [1.0]), "jumps between"),
    (Lookup1D([0.0, 1.0, 2.0], [0.0, 1.0, 3.0]), [([1.5], None, [[2.0]])], ([1.0], None), "has kinks at its"),
    (RateLimiter(2.0, sample_period=0.1), [([0.1], [0.0], [[1.0]]), ([0.5], [0.0], [[0.0]])], ([0.2], [0.0]), "kinks"),
    (PID(2.0, 1.0, limits=(-1.0, 1.0)), [([0.2], [0.0], [[2.0]]), ([0.8], [0.0], [[0.0]])], ([0.5], [0.0]), "kinks"),
]


@pytest.mark.parametrize("block, inside, corner, words", BRIDGE, ids=[b.kind for b, *_ in BRIDGE])
def test_the_bridge_linearizes_inside_and_refuses_at_a_corner_in_the_blocks_words(block, inside, corner, words):
    d = _through(block)
    for u, x, D in inside:
        # central differences: 1e-6 covers their error (the zero step of a variable at 0 resolves to ~3e-8)
        np.testing.assert_allclose(linearize(d, u=u, x=x).D, D, atol=1e-6)
    u, x = corner
    declared = re.escape(f"{block.kind} {block.nonsmooth}")
    with pytest.raises(LinearizationError, match=rf"block 'f' \({block.kind}\) .*: {declared}") as err:
        linearize(d, u=u, x=x)
    assert words in block.nonsmooth and "linearize at another operating point" in str(err.value)


def test_the_averaged_model_quotes_the_block_too():
    # a probed saturation: averaged over the probing period, its mean input at the limit is still a corner
    d = Diagram()
    d.add("p", ProbingSignal(amplitude=0.1, eps=0.01))
    d.add("sum", Sum("++"))
    d.add("sat", Saturation(-1.0, 1.0))
    d.connect("p.s", "sum.u1")
    d.connect("sum.y", "sat.u")
    d.expose_input("u", "sum.u2")
    d.expose_output("y", "sat.y")
    np.testing.assert_allclose(linearize(d, averaged=True, u=[0.0]).D, [[1.0]], atol=1e-6)
    with pytest.raises(LinearizationError, match=re.escape("(Saturation) is not differentiable in input u = 1: ")):
        linearize(d, averaged=True, u=[1.0])
    with pytest.raises(LinearizationError, match=re.escape(f": Saturation {Saturation.nonsmooth}; linearize")):
        linearize(d, averaged=True, u=[1.0])


def test_the_bridge_models_of_the_linear_blocks_are_their_transfer_functions():
    s = 1j * np.array([0.1, 1.0, 10.0])
    lead = to_control(_through(TransferFunction([1.0, 3.0], [1.0, 1.0])))
    np.testing.assert_allclose(lead(s), control.tf([1.0, 3.0], [1.0, 1.0])(s), rtol=1e-12)
    kp, ki, kd, N = 2.0, 1.0, 0.5, 10.0
    pid = linearize(_through(PID(kp, ki, kd, N=N)))
    np.testing.assert_allclose(pid(s), kp + ki / s + kd * N * s / (s + N), rtol=1e-8)
    T = 0.1
    h = to_control(_through(DiscreteTransferFunction([0.5, 0.5], [1.0, -0.2], T)))
    zs = np.exp(s * T)
    assert h.dt == T
    np.testing.assert_allclose(h(zs), control.tf([0.5, 0.5], [1.0, -0.2], T)(zs), rtol=1e-12)
    # sampled=False: the discrete PID's continuous equivalent, its PID, behind the hold's half-period delay
    with pytest.warns(ApproximationWarning, match="half-period delay"):
        approx = linearize(_through(DiscretePID(kp, ki, kd, N=N, sample_period=0.01)), sampled=False)
    pade = control.tf(*control.pade(0.005, 5))  # the bridge's Pade(5) of e^{-s T / 2}
    np.testing.assert_allclose(approx(s), (kp + ki / s + kd * N * s / (s + N)) * pade(s), rtol=1e-8)
    assert Relay(1, 0).nonsmooth and PID.nonsmooth and Block.nonsmooth is None and Gain.nonsmooth is None


# -- both engines -----------------------------------------------------------------------------------------


def _everything() -> Diagram:
    """Every toolbox block in one diagram, a PID loop around a low-pass plant included."""
    d = Diagram()
    for name, blk in {
        "s": Sine(1.5, 0.7),
        "clk": Clock(),
        "ramp": Ramp(0.8, start=0.3, initial=-0.5),
        "sat": Saturation(-1.0, 1.0),
        "dz": DeadZone(-0.3, 0.3),
        "q": Quantizer(0.25, offset=0.05),
        "sw": Switch(0.0),
        "relay": Relay(0.5, -0.5),
        "rl": RateLimiter(2.0, 3.0, sample_period=0.01),
        "lut": Lookup1D([0.0, 0.5, 1.5], [1.0, -1.0, 2.0], extrapolate=True),
        "mux": Mux([1, 1, 1]),
        "sel": Selector([2, 0], size=3),
        "dmx": Demux([1, 1]),
        "tf": TransferFunction([1.0, 2.0], [1.0, 3.0, 2.0]),
        "dtf": DiscreteTransferFunction([0.5, 0.2], [1.0, -0.9, 0.2], 0.01),
        "err": Sum("+-"),
        "pid": PID(2.0, 1.5, 0.1, N=50.0, limits=(-0.5, 0.5), kb=2.0),
        "plant": LowPass(5.0),
        "dpid": DiscretePID(2.0, 1.5, 0.1, sample_period=0.01, method="tustin", limits=(-0.5, 0.5), kb=2.0),
    }.items():
        d.add(name, blk)
    d.connect("s.y", "sat.u", "dz.u", "q.u", "relay.u", "rl.u")
    d.connect("sat.y", "sw.u1")
    d.connect("dz.y", "sw.u2")
    d.connect("ramp.y", "sw.control")
    d.connect("clk.y", "lut.u")
    d.connect("q.y", "mux.u1")
    d.connect("relay.y", "mux.u2")
    d.connect("rl.y", "mux.u3")
    d.connect("mux.y", "sel.u")
    d.connect("sel.y", "dmx.u")
    d.connect("dmx.y1", "tf.u")
    d.connect("dmx.y2", "dtf.u")
    d.connect("lut.y", "err.u1")
    d.connect("plant.y", "err.u2")
    d.connect("err.y", "pid.e")
    d.connect("pid.y", "plant.u")
    d.connect("sw.y", "dpid.e")
    return d


@pytest.mark.slow  # compiling twenty blocks takes ~10 s; each kernel's numba twin is checked in the fast suite
def test_both_engines_agree_bitwise():
    d = _everything()
    a = _simulate(d, 2.0, 1e-3, engine="interpreted")
    b = _simulate(d, 2.0, 1e-3, engine="compiled")
    assert a.signals == b.signals and len(a.signals) == 20
    for name in a.signals:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert np.ptp(a["pid.y"]) > 0.5 and np.ptp(a["relay.y"]) == 1.0  # the limits and the relay were visited


# -- python-control's cruise control, rebuilt (examples/cruise_control.py holds the model) ------------------
cruise = SimpleNamespace(**runpy.run_path(str(Path(__file__).parents[2] / "examples" / "cruise_control.py")))


def _cruise_agreement(kaw: float, t_final: float, dt: float, engine: str) -> tuple[float, float]:
    """The largest differences of speed and applied throttle from python-control's, every 10 ms."""
    t_eval = np.linspace(0.0, t_final, int(round(t_final / 0.01)) + 1)
    X0, ref = cruise.python_control_cruise(t_final, kaw, t_eval)
    ours = _simulate(
        cruise.cruise(X0[0], X0[1], kaw),
        t_final,
        dt,
        engine=engine,
        record=["v.y", "pi.y"],
        record_every=round(0.01 / dt),
    )
    np.testing.assert_allclose(ours.t, ref.time, rtol=0.0, atol=1e-9)
    v, throttle = ref.outputs[1], np.clip(ref.outputs[0], 0.0, 1.0)
    assert throttle.max() == 1.0 and v.min() < 19.0  # the hill saturates the throttle and slows the car
    return float(np.max(np.abs(ours["v.y"] - v))), float(np.max(np.abs(ours["pi.y"] - throttle)))


# What limits the agreement: our fixed-step RK4 across the instants where the throttle enters and leaves its
# limit (8.98 s and 19.43 s with kaw = 2), off the step grid. The right-hand side has a kink there and that
# step's error is O(dt^2), its constant set by where in the step the kink falls: measured over dt = 1/100 ...
# 1/3000 s, at most 1e-2 dt^2 m/s (5e-8 at dt = 1e-2, 2e-9 at 1/1500 s, 6e-11 at 1e-3). Elsewhere RK4's
# dt^4 error is below 1e-12. python-control's DOP853 at rtol 1e-13 agrees with its LSODA and Radau to
# 3e-10 m/s. The tolerance is twice the kink bound.


@pytest.mark.parametrize("kaw", [2.0, 0.0], ids=["anti-windup", "windup"])
def test_cruise_control_equals_python_controls_input_output_response(kaw):
    dv, du = _cruise_agreement(kaw, 40.0, 1e-2, "interpreted")
    assert dv < 2e-2 * 1e-2**2 and du < 2e-2 * 1e-2**2, (dv, du)


@pytest.mark.slow
@pytest.mark.parametrize("kaw", [2.0, 0.0], ids=["anti-windup", "windup"])
def test_cruise_control_at_a_fine_step_compiled(kaw):
    dv, du = _cruise_agreement(kaw, 70.0, 1e-3, "compiled")
    assert dv < 2e-2 * 1e-3**2 and du < 2e-2 * 1e-3**2, (dv, du)
    d = cruise.cruise(20.0, 1.7, kaw)
    a = _simulate(d, 70.0, 1e-2, engine="interpreted")
    b = _simulate(d, 70.0, 1e-2, engine="compiled")
    for name in a.signals:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
