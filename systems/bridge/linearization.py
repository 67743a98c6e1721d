"""Operating points and linearization: the exact interconnection of the leaf Jacobians at a chosen point.

The point is the initial state, the equilibrium reached from it
(:mod:`systems.bridge.equilibrium`), or one the caller gives; the result is a
named ``control.StateSpace`` with the states of ``to_control``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from blocks import Block
from blocks.validate import finite

from ..diagram import Diagram
from ..errors import suggest
from ..schedule import Schedule
from .equilibrium import find_equilibrium
from .errors import ApproximationWarning, OperatingPointWarning, TimePeriodicWarning
from .flat import FlatModel
from .model import Models, as_diagram, build_models
from .named import state_space
from .sampled import Rates, SampledSystem, exact_delays, held_discrete, sample_rates, sampled_system, warn_approximate

__all__ = ["OperatingPoint", "linearize", "operating_point", "operating_state", "sampling", "sampled_model"]


@dataclass
class OperatingPoint:
    """Where a diagram is linearized.

    Attributes
    ----------
    t : float
    x : ndarray
        The state of ``to_control(diagram, averaged=...)`` (names in ``state_names``).
    u : ndarray
        The exposed inputs (mean values when averaged).
    signals : dict
        Every leaf output ``"leaf.port"`` (its mean when averaged); scalars as floats.
    ripple : dict
        Averaged only: the complex first harmonic ``v1`` of every leaf output,
        ``v(t) ~ v0 + Re(v1 e^{j omega t})``.
    omega : float or None
        The probing angular frequency of the averaging [rad/s].
    """

    t: float
    x: np.ndarray
    state_names: list[str]
    u: np.ndarray
    input_names: list[str]
    signals: dict
    ripple: dict
    omega: float | None
    aliases: dict = field(default_factory=dict, repr=False)

    def __getitem__(self, addr: str):
        """The (mean) value of any signal address, exposed ports and aliases included."""
        if addr in self.signals:
            return self.signals[addr]
        if addr in self.aliases:
            return self.signals[self.aliases[addr]]
        raise KeyError(f"unknown signal {addr!r}{suggest(addr, list(self.signals) + list(self.aliases))}")

    def state(self, name: str) -> float:
        """The value of state ``name`` (``"ball.lambda"``, ``"obs.theta2.theta_re1"``)."""
        if name not in self.state_names:
            raise KeyError(f"unknown state {name!r}{suggest(name, self.state_names)}")
        return float(self.x[self.state_names.index(name)])


def _vector(what: str, value, names: list[str], default: np.ndarray) -> np.ndarray:
    """``value`` (None, an array of ``len(names)`` or a mapping name -> value over ``default``) as a finite array."""
    if value is None:
        return default.copy()
    if isinstance(value, Mapping):
        out = default.copy()
        for key, v in value.items():
            if key not in names:
                raise ValueError(f"{what}: unknown name {key!r}{suggest(key, names)}")
            out[names.index(key)] = _finite(f"{what}[{key!r}]", v)
        return out
    arr = np.asarray(value, dtype=float).ravel()
    if arr.size != len(names):
        raise ValueError(
            f"{what} has {arr.size} entries; the model has {len(names)} ({', '.join(names[:6])}"
            f"{', ...' if len(names) > 6 else ''}); pass an array of that size or a mapping name -> value"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr}")
    return arr


def _finite(what: str, value) -> float:
    """``value`` as a finite float, or an error naming ``what``."""
    return finite("the operating point", what, value)


def operating_state(m: Models, t: float, x, u, guess=None) -> tuple[np.ndarray, np.ndarray]:
    """The operating state and exposed inputs ``(X, w)`` that ``x``, ``u`` and ``guess`` ask for."""
    fm = m.flat
    X_init = fm.x_init
    w = _vector("u", u, fm.in_names, np.zeros(len(fm.in_names)))
    if isinstance(x, str):
        if x not in ("initial", "equilibrium"):
            raise ValueError(f"x must be None, 'initial', 'equilibrium', an array or a mapping, got {x!r}")
        mode = x
    elif x is None:
        mode = "equilibrium" if m.averaged else "initial"
    else:
        return _vector("x", x, fm.state_names, X_init), w
    if mode == "initial":
        if guess is not None:
            raise ValueError("guess= starts the search for an equilibrium; it needs x='equilibrium' (or averaged=True)")
        return X_init, w
    if isinstance(guess, OperatingPoint):
        guess = guess.x
    start = None if guess is None else _vector("guess", guess, fm.state_names, X_init)
    return find_equilibrium(fm, t, X_init, w, guess=start), w


def _point_record(m: Models, t: float, X: np.ndarray, w: np.ndarray) -> OperatingPoint:
    """The :class:`OperatingPoint` at ``(t, X, w)``: every leaf output's value and, averaged, its first harmonic."""
    fm = m.flat
    sig, _, _ = fm.evaluate(t, X, w)
    signals, ripple = {}, {}
    for (name, blk), off, mod in zip(fm.flat.leaves, fm.y_off, fm.models):
        for p in blk.outputs:
            idx = [off + mod.out_coord[(p.name, s, 0)] for s in range(p.size)]
            v = sig[idx]
            signals[f"{name}.{p.name}"] = float(v[0]) if p.size == 1 else v
            if m.averaged:
                re = sig[[off + mod.out_coord[(p.name, s, 1)] for s in range(p.size)]]
                im = sig[[off + mod.out_coord[(p.name, s, 2)] for s in range(p.size)]]
                c = re + 1j * im
                ripple[f"{name}.{p.name}"] = complex(c[0]) if p.size == 1 else c
    aliases = {a: f"{ln}.{pt}" for a, (ln, pt) in fm.flat.aliases.items()}
    return OperatingPoint(float(t), X, list(fm.state_names), w, list(fm.in_names), signals, ripple, m.omega, aliases)


def _warn_periodic(m: Models, t: float) -> None:
    """Warn when a plain linearization freezes blocks that carry a periodic function of time."""
    if m.periodic and not m.averaged:
        names = ", ".join(repr(p) for p in m.periodic)
        warnings.warn(
            f"linearize: block(s) {names} carry a periodic function of time explicitly; the plain Jacobian "
            f"freezes them at t = {t:g} s and means little there (a probing signal's product with another "
            "carrier is lost); pass averaged=True for the first-harmonic averaged model",
            TimePeriodicWarning,
            stacklevel=3,
        )


def _warn_moving(fm: FlatModel, t: float, A: np.ndarray, X: np.ndarray, U: np.ndarray, dX: np.ndarray) -> None:
    """Warn when the initial state, the default operating point, is not an equilibrium."""
    rel = fm.relative_residual(t, A, X, U, dX)
    if rel.size and rel.max() > 1e-8:
        k = int(np.argmax(rel))
        warnings.warn(
            f"linearize: the default operating point, the initial state, is not an equilibrium: the derivative "
            f"of {fm.state_names[k]} is {dX[k]:.6g} there (relative {rel[k]:.3g}), so the model describes the "
            "motion about a moving point; pass x='equilibrium' for the equilibrium reached from it, or the "
            "state x= you mean (this warning is then not given)",
            OperatingPointWarning,
            stacklevel=3,
        )


def _outputs(m: Models, outputs: Sequence[str] | str | None) -> tuple[list[str], list[int]]:
    """Names and signal rows of the linearization's outputs: the exposed ports, or the addresses ``outputs``."""
    fm = m.flat
    if outputs is None:
        return fm.out_names, fm.out_rows
    if isinstance(outputs, str):
        outputs = [outputs]
    out_names, rows = [], []
    for addr in outputs:
        canon, _ = m.sched.signal(addr)
        names, r = fm.signal_rows(canon, addr.replace(".", "_"))  # python-control: no dots in signal names
        out_names += names
        rows += r
    return out_names, rows


def sampling(diagram: Diagram | Block, sampled: bool | None, averaged: bool = False) -> Rates | None:
    """The rates of the sampled-data model ``diagram`` gets, or None for a continuous-time model.

    ``sampled=None``: a sampled model when some discrete block holds its output
    between hits of a sample period; ``True`` demands one; ``False`` keeps the
    continuous equivalents. Averaging and sampling do not combine.
    """
    if sampled not in (None, True, False):
        raise ValueError(f"sampled must be None, True or False, got {sampled!r}")
    rates = sample_rates(Schedule.build(as_diagram(diagram))) if sampled is not False else None
    if sampled is True and rates is None:
        raise ValueError(
            "sampled=True: no discrete block holds its output between sample hits (a DiscreteLTI, a ZeroOrderHold "
            "with a sample_period), so there is nothing to sample; leave sampled=None"
        )
    if rates is not None and averaged:
        raise ValueError(
            "averaged=True with held discrete blocks: the averaged models are continuous; pass sampled=False to "
            "average with the discrete blocks' continuous equivalents"
        )
    return rates


def half_holds(diagram: Diagram | Block, sampled: bool | None) -> dict[str, float]:
    """With ``sampled=False``, the held discrete blocks, which the continuous model lags by half a period (warned)."""
    if sampled is not False:
        return {}
    sched = Schedule.build(as_diagram(diagram))
    holds = held_discrete(sched)
    if holds:
        listing = ", ".join(f"{n!r} ({sched.leaf(n).block.kind}, T = {T:g} s)" for n, T in holds.items())
        warnings.warn(
            f"sampled=False: the holds of {listing} are modelled as their continuous equivalents behind a "
            "half-period delay e^(-s T/2) (a Pade approximant): an approximation of the sampled loop, fair well "
            "below the Nyquist frequency pi/T; leave sampled=None for the exact discrete-time model",
            ApproximationWarning,
            stacklevel=4,
        )
    return holds


def sampled_model(
    diagram: Diagram | Block, rates: Rates, t: float, x, u, pade_order: int, params, outputs, guess, cut=None
) -> tuple[SampledSystem, list[str], list[str]]:
    """The exact sampled-data linearization: the model, its input names and its output names.

    The operating point is found on the diagram with each held discrete
    block's update as the residual ``x[k+1] - x[k]`` (its fixed points);
    ``x`` refers to the flat states (the continuous model's names). ``cut``:
    ``(signal, label)`` to open the loop there (``FlatModel.cut``); the model
    then outputs that signal.
    """
    d, held = as_diagram(diagram), frozenset(rates.steps)
    point = build_models(d, pade_order, False, params, discrete=held, residual=True)
    X, w = operating_state(point, t, x, u, guess)
    if x is None:
        fp = point.flat
        _, U_p, r = fp.evaluate(t, X, w)
        _warn_moving(fp, t, fp.assemble(fp.leaf_jacobians(t, X, U_p), out_rows=[])[0], X, U_p, r)
    m = build_models(d, pade_order, False, params, discrete=held)
    fm = m.flat
    _, U, _ = fm.evaluate(t, X, w)
    if rates.hyper_steps == 1:
        delays, approximate = exact_delays(fm, m.sched, held, rates.base)
    else:
        delays, approximate = [], [leaf.name for leaf in m.sched.leaves if leaf.block.delays]
    warn_approximate(approximate, m.sched, pade_order)
    jacs = fm.leaf_jacobians(t, X, U)
    if cut is not None:
        fm = fm.cut(*cut)
        out_names, rows = fm.out_names, fm.out_rows
    else:
        out_names, rows = _outputs(m, outputs)
    return sampled_system(fm, jacs, held, rates, delays, rows), list(fm.in_names), out_names


def operating_point(
    diagram: Diagram | Block,
    t: float = 0.0,
    x=None,
    u=None,
    averaged: bool = False,
    pade_order: int = 5,
    *,
    harmonics: int = 1,
    params: Mapping | None = None,
    guess=None,
    sampled: bool | None = None,
) -> OperatingPoint:
    """The operating point :func:`linearize` uses, with every signal's value (and ripple when averaged).

    Parameters as in :func:`linearize` (``guess`` and ``sampled`` included;
    sampled, an equilibrium is a fixed point of the discrete blocks' updates).

    Examples
    --------
    >>> from blocks import Constant, LowPass
    >>> d = Diagram()
    >>> _ = d.add("c", Constant(3.0)); _ = d.add("f", LowPass(5.0))
    >>> d.connect("c.y", "f.u")
    >>> op = operating_point(d, x="equilibrium")
    >>> round(op["f.y"], 12)
    3.0
    """
    t = _finite("t (the time of the operating point, s)", t)
    rates = sampling(diagram, sampled, averaged)
    held = frozenset(rates.steps) if rates is not None else frozenset()
    holds = half_holds(diagram, sampled)
    m = build_models(diagram, pade_order, averaged, params, harmonics, discrete=held, residual=True, half_holds=holds)
    X, w = operating_state(m, t, x, u, guess)
    return _point_record(m, t, X, w)


def linearize(
    diagram: Diagram | Block,
    t: float = 0.0,
    x=None,
    u=None,
    averaged: bool = False,
    pade_order: int = 5,
    *,
    harmonics: int = 1,
    params: Mapping | None = None,
    outputs: Sequence[str] | None = None,
    guess=None,
    sampled: bool | None = None,
):
    """The linearization of ``diagram`` as a named ``control.StateSpace``.

    The leaf Jacobians (central differences of each block's kernels, exact
    matrices for the Pade lines) are interconnected exactly:
    ``u = G y + H w``, ``y = C x + D u``. The result's states are those of
    ``to_control(diagram, pade_order, averaged=averaged)``, in the same order
    and with the same names; its inputs and outputs are the diagram's exposed
    ports (or ``outputs``).

    Parameters
    ----------
    diagram : Diagram or Block
    t : float
        Time of the operating point [s]: blocks that switch in time
        (``GradientEstimator(start=...)``) are evaluated there. In an averaged
        model, time-periodic blocks are averaged over their period instead.
    x : None, "initial", "equilibrium", array or mapping
        The operating state. ``"initial"``: the state a simulation starts from
        (:func:`initial_state`); ``"equilibrium"``: the equilibrium reached from
        it (:func:`systems.bridge.equilibrium.find_equilibrium`; conserved combinations such as a
        WZOH's moving integral keep their initial values); an array of the
        model's state size, or a mapping state name -> value over the initial
        state. ``None`` means ``"initial"`` for a plain and ``"equilibrium"``
        (the periodic orbit) for an averaged model.
    u : None, array or mapping
        Exposed inputs (their means when averaged); zero by default.
    averaged : bool
        Linearize the first-harmonic averaged model (``systems.bridge.averaging``):
        states ``s``, ``s_re1``, ``s_im1`` per state; inputs and outputs the means.
        Without time-periodic blocks it is the plain linearization.
    harmonics : int
        Averaged only: the harmonics kept (1: the first-harmonic model); a loop
        whose slow modes come from products of harmonics needs 2 or more
        (``docs/linearization.md``, "More harmonics").
    pade_order : int
        Order of the Pade approximants of delays, >= 1.
    params : mapping, optional
        Parameter overrides ``{"block.param": value}``.
    guess : array, mapping or OperatingPoint, optional
        Where the search for an equilibrium starts (the initial state by
        default), e.g. the operating point of a similar loop; the conserved
        combinations still take their values from the initial state.
    outputs : sequence of str, optional
        Signal addresses to output instead of the exposed ports, at any depth
        (``"obs.theta2.theta"``, named ``"obs_theta2_theta"``: python-control
        allows no dots in signal names).

    sampled : bool, optional
        With discrete blocks that hold their outputs between the hits of a
        sample period (``None``, the default): the exact sampled-data model,
        discrete-time with ``dt`` the period (the hyperperiod of commensurate
        periods), states the flat model's plus the registers of exact delays;
        ``x`` then names the flat states (``systems.bridge.sampled``).
        ``False``: the continuous equivalents of ``docs/linearization.md``.

    Returns
    -------
    control.StateSpace

    Raises
    ------
    LinearizationError
        A kernel is not differentiable at the operating point (the message names
        the block, the variable and its value), or no equilibrium was found.
    DiagramError
        An unconnected input, a discrete block without continuous equivalent.

    Warns
    -----
    TimePeriodicWarning
        ``averaged=False`` with blocks that carry the probing explicitly in time.

    Examples
    --------
    >>> from blocks import Integrator, Gain
    >>> d = Diagram()
    >>> _ = d.add("i", Integrator()); _ = d.add("k", Gain(-3.0))
    >>> d.connect("i.y", "k.u"); d.connect("k.y", "i.u"); d.expose_output("y", "i.y")
    >>> lin = linearize(d)
    >>> float(lin.A[0, 0]), lin.state_labels
    (-3.0, ['i.x'])
    """
    t = _finite("t (the time of the operating point, s)", t)
    rates = sampling(diagram, sampled, averaged)
    if rates is not None:
        sys, ins, outs = sampled_model(diagram, rates, t, x, u, pade_order, params, outputs, guess)
        return state_space(sys.A, sys.B, sys.C, sys.D, states=sys.states, inputs=ins, outputs=outs, dt=sys.dt)
    m = build_models(diagram, pade_order, averaged, params, harmonics, half_holds=half_holds(diagram, sampled))
    _warn_periodic(m, t)
    fm = m.flat
    X, w = operating_state(m, t, x, u, guess)
    _, U, dX = fm.evaluate(t, X, w)
    jacs = fm.leaf_jacobians(t, X, U)
    out_names, rows = _outputs(m, outputs)
    A, B, C, D = fm.assemble(jacs, out_rows=rows)
    if x is None and not m.averaged:
        _warn_moving(fm, t, A, X, U, dX)
    return state_space(A, B, C, D, states=list(fm.state_names), inputs=list(fm.in_names), outputs=out_names)
