"""The python-control bridge: diagrams as python-control systems, linearized and averaged.

``to_control(diagram)`` maps every leaf block to a python-control system built
from its own kernels (``control.StateSpace`` for linear blocks, ``control.nlsys``
otherwise) and every diagram to ``control.interconnect``, with the same names:
``"ball.q"`` addresses the same signal in both worlds, and the exported
system's inputs and outputs are the diagram's exposed ports. ``linearize``
returns the exact interconnection of the blocks' Jacobians as a named
``control.StateSpace``; with ``averaged=True`` it linearizes the first-harmonic
averaged model (``systems.bridge.averaging``) about the periodic orbit. See
``docs/linearization.md``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from blocks import Block
from blocks.validate import finite

from ..diagram import Diagram, split_address
from ..errors import DiagramError
from ..schedule import Schedule
from .averaging import check_harmonics, common_period, harmonic_leaf, harmonic_name, quadrature_points, surrogate
from .flat import FlatModel
from .leaf import LinearizationError, check_pade_order, continuous_kernel, plain_leaf, scalar_names

__all__ = [
    "to_control",
    "linearize",
    "operating_point",
    "initial_state",
    "OperatingPoint",
    "LinearizationError",
    "OperatingPointWarning",
    "TimePeriodicWarning",
]


class TimePeriodicWarning(UserWarning):
    """A plain linearization froze a block that carries the probing signal explicitly in time."""


class OperatingPointWarning(UserWarning):
    """``linearize`` at its default point, the initial state, which is not an equilibrium."""


# -- building the models ---------------------------------------------------------------------------


def _as_diagram(diagram) -> Diagram:
    if isinstance(diagram, Diagram):
        return diagram
    if isinstance(diagram, Block):
        d = Diagram()
        d.add("block", diagram)
        for p in diagram.inputs:
            d.expose_input(p.name, f"block.{p.name}")
        for p in diagram.outputs:
            d.expose_output(p.name, f"block.{p.name}")
        return d
    raise TypeError(f"expected a Diagram or a Block, got {type(diagram).__name__}")


@dataclass
class _Models:
    diagram: Diagram
    sched: Schedule
    flat: FlatModel
    leaves: dict
    averaged: bool
    omega: float | None
    periodic: list[str] = field(default_factory=list)


def _models(diagram, pade_order: int, averaged: bool, params: Mapping | None, harmonics: int = 1) -> _Models:
    from ..simulate import _params

    d = _as_diagram(diagram)
    order = check_pade_order(pade_order)
    H = check_harmonics(harmonics)
    sched = Schedule.build(d)
    P = _params(sched, params)
    kernels = {}
    for leaf in sched.leaves:
        blk = leaf.block
        if averaged:
            sub = surrogate(leaf.name, blk)
            if sub is not blk and not np.array_equal(P[leaf.p], blk.p):
                raise DiagramError(
                    f"parameter overrides of block {leaf.name!r} ({blk.kind}) do not reach its averaged surrogate; "
                    "build the block with the new values instead"
                )
            k = continuous_kernel(leaf.name, sub, sub.p if sub is not blk else P[leaf.p])
            if sub is not blk:
                k.x0 = continuous_kernel(leaf.name, blk, P[leaf.p]).x0  # the diagram's state keeps its meaning
        else:
            k = continuous_kernel(leaf.name, blk, P[leaf.p])
        kernels[leaf.name] = k
    periodic = [name for name, k in kernels.items() if k.time_periodic]
    T = common_period(kernels) if averaged else None
    omega = None if T is None else 2.0 * np.pi / T
    models = {}
    for leaf in sched.leaves:
        k = kernels[leaf.name]  # k.block: the surrogate's structure (its delays) when there is one
        if omega is None:
            models[leaf.name] = plain_leaf(leaf.name, k.block, k, order)
        else:
            models[leaf.name] = harmonic_leaf(leaf.name, k.block, k, order, omega, quadrature_points(H), H)
    flat = FlatModel(d, models, harmonics=1 if omega is None else 2 * H + 1, flat=sched.flat)
    return _Models(d, sched, flat, models, omega is not None, omega, periodic)


# -- python-control systems ---------------------------------------------------------------------


def _port_signal(port: str, size: int, s: int, k: int) -> str:
    return harmonic_name(scalar_names(port, size)[s], k)


def _ss(A, B, C, D, *, states, inputs, outputs, name=None):
    """``control.ss`` with names, also without inputs.

    python-control 0.10.2 collapses a ``(1, 0)`` matrix to ``(0, 0)`` and then
    rejects a one-state or one-output system without inputs; such a system is
    built with a dummy input that is then removed.
    """
    import control

    kw = {} if name is None else {"name": name}
    if B.shape[1] or (A.shape[0] != 1 and C.shape[0] != 1):
        return control.ss(A, B, C, D, states=states, inputs=inputs, outputs=outputs, **kw)
    sys = control.ss(
        A, np.zeros((A.shape[0], 1)), C, np.zeros((C.shape[0], 1)), states=states, inputs=["_"], outputs=outputs, **kw
    )
    sys.B, sys.D = np.zeros((A.shape[0], 0)), np.zeros((C.shape[0], 0))
    sys.ninputs, sys.input_index = 0, {}
    return sys


def _leaf_system(model, name: str):
    import control

    if model.linear:
        A, B, C, D = model.jacobian(0.0, np.zeros(model.n_states), np.zeros(model.n_in))
        return _ss(A, B, C, D, inputs=model.in_names, outputs=model.out_names, states=model.state_names, name=name)

    def out(t, x, u, params):
        return model.output(t, np.asarray(x, dtype=float), np.asarray(u, dtype=float))

    if model.n_states == 0:
        return control.nlsys(None, out, inputs=model.in_names, outputs=model.out_names, name=name, dt=0)

    def upd(t, x, u, params):
        return model.derivative(t, np.asarray(x, dtype=float), np.asarray(u, dtype=float))

    return control.nlsys(
        upd, out, inputs=model.in_names, outputs=model.out_names, states=model.state_names, name=name, dt=0
    )


def _interconnect(d: Diagram, prefix: str, leaves: dict, n_harm: int, top_harm: int, name: str | None):
    import control

    subs = []
    for child, b in d.blocks.items():
        path = prefix + child
        if isinstance(b, Block):
            subs.append(_leaf_system(leaves[path], child))
        else:
            subs.append(_interconnect(b, path + ".", leaves, n_harm, n_harm, child))
    connections = []
    for src, dst in d.connections:
        sb, sp = split_address(src)
        db, dp = split_address(dst)
        size = d.blocks[sb].output_port(sp).size
        for s in range(size):
            for k in range(n_harm):
                connections.append([f"{db}.{_port_signal(dp, size, s, k)}", f"{sb}.{_port_signal(sp, size, s, k)}"])
    inplist, inputs = [], []
    for nm, targets in d.exposed_inputs.items():
        size = d.input_port(nm).size
        for s in range(size):
            for k in range(top_harm):
                group = []
                for t in targets:
                    tb, tp = split_address(t)
                    group.append(f"{tb}.{_port_signal(tp, size, s, k)}")
                inplist.append(group)
                inputs.append(_port_signal(nm, size, s, k))
    outlist, outputs = [], []
    for nm, src in d.exposed_outputs.items():
        sb, sp = split_address(src)
        size = d.output_port(nm).size
        for s in range(size):
            for k in range(top_harm):
                outlist.append(f"{sb}.{_port_signal(sp, size, s, k)}")
                outputs.append(_port_signal(nm, size, s, k))
    states = [f"{sub.name}.{lbl}" for sub in subs for lbl in sub.state_labels]
    kwargs = {} if name is None else {"name": name}
    return control.interconnect(
        subs,
        connections=connections or False,  # [] would read as one empty connection
        inplist=inplist,
        inputs=inputs,
        outlist=outlist,
        outputs=outputs,
        states=states,
        check_unused=False,
        **kwargs,
    )


def to_control(
    diagram: Diagram | Block,
    pade_order: int = 5,
    *,
    averaged: bool = False,
    harmonics: int = 1,
    params: Mapping[str, object] | None = None,
    name: str | None = None,
):
    """``diagram`` as a python-control input/output system.

    Each leaf block becomes a subsystem of the same name with the same port
    names (vector ports as ``u[0]``, ``u[1]``, ...): a ``control.StateSpace``
    for the linear library blocks (``LTI``, ``Gain``, ``Sum``, ``LowPass``,
    ``HighPass``, ``Integrator``, ``Delay``, ``WZOH``, ...), otherwise a
    ``control.nlsys`` that calls the block's own kernels. Each (nested)
    diagram becomes a ``control.interconnect`` of its children, whose inputs
    and outputs are its exposed ports, so ``"ball.q"`` and ``"obs.yv_hat"``
    are python-control signal names too. Delayed inputs are Pade
    approximants of order ``pade_order`` (``control.pade``); discrete blocks
    get the continuous equivalents of ``docs/linearization.md``. States are
    named ``"leaf.state"`` (``"obs.theta2.theta"``, ``"obs.delay.u_pade0"``);
    :func:`initial_state` gives the state a simulation starts from.

    Parameters
    ----------
    diagram : Diagram or Block
        A block alone is exported with its ports.
    pade_order : int
        Order of the Pade approximants of delays, >= 1.
    averaged : bool
        Export the first-harmonic averaged system instead (``systems.bridge.averaging``):
        each signal ``v`` is three signals ``v``, ``v_re1``, ``v_im1`` (mean and
        first harmonic); the exposed inputs and outputs are the means.
    harmonics : int
        Averaged only: the harmonics kept, >= 1; ``harmonics=2`` adds ``v_re2``,
        ``v_im2``, and so on (``docs/linearization.md``, "More harmonics").
    params : mapping, optional
        Parameter overrides ``{"block.param": value}``, as in ``simulate``.
    name : str, optional
        Name of the top-level python-control system.

    Returns
    -------
    control.InterconnectedSystem
        A ``control.LinearICSystem`` (a ``StateSpace``) when every block is linear.

    Raises
    ------
    DiagramError
        An unconnected input, a discrete block without a continuous
        equivalent, an algebraic loop created by a Pade feedthrough.

    Examples
    --------
    >>> import control
    >>> from blocks import LowPass, Gain
    >>> d = Diagram()
    >>> _ = d.add("f", LowPass(10.0)); _ = d.add("k", Gain(2.0))
    >>> d.connect("f.y", "k.u"); d.expose_input("r", "f.u"); d.expose_output("y", "k.y")
    >>> sys = to_control(d)
    >>> complex(sys(0.0)).real
    2.0
    >>> sys.state_labels
    ['f.x']
    """
    m = _models(diagram, pade_order, averaged, params, harmonics)
    return _interconnect(m.diagram, "", m.leaves, m.flat.harmonics, 1, name)


def initial_state(
    diagram: Diagram | Block,
    pade_order: int = 5,
    *,
    averaged: bool = False,
    harmonics: int = 1,
    params: Mapping | None = None,
) -> np.ndarray:
    """The state of ``to_control(diagram, pade_order, averaged=...)`` at which a simulation starts.

    Each block's ``x0``, and each Pade line at rest at its delayed input's
    ``initial`` value; in the averaged system, zero first harmonics.

    Examples
    --------
    >>> from blocks import Delay
    >>> dl = Delay(0.1, initial=2.0)
    >>> x0 = initial_state(dl, pade_order=2)
    >>> x0.size, round(float(to_control(dl, pade_order=2).output(0.0, x0, [2.0])[0]), 12)
    (2, 2.0)
    """
    m = _models(diagram, pade_order, averaged, params, harmonics)
    return m.flat.x_init


# -- operating points and linearization --------------------------------------------------------------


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
        from ..errors import suggest

        raise KeyError(f"unknown signal {addr!r}{suggest(addr, list(self.signals) + list(self.aliases))}")

    def state(self, name: str) -> float:
        """The value of state ``name`` (``"ball.lambda"``, ``"obs.theta2.theta_re1"``)."""
        if name not in self.state_names:
            from ..errors import suggest

            raise KeyError(f"unknown state {name!r}{suggest(name, self.state_names)}")
        return float(self.x[self.state_names.index(name)])


def _vector(what: str, value, names: list[str], default: np.ndarray) -> np.ndarray:
    if value is None:
        return default.copy()
    if isinstance(value, Mapping):
        out = default.copy()
        for key, v in value.items():
            if key not in names:
                from ..errors import suggest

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


def _point(m: _Models, t: float, x, u, guess=None) -> tuple[np.ndarray, np.ndarray]:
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
    return fm.equilibrium(t, X_init, w, guess=start), w


def _point_record(m: _Models, t: float, X: np.ndarray, w: np.ndarray) -> OperatingPoint:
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


def _warn_periodic(m: _Models, t: float) -> None:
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
) -> OperatingPoint:
    """The operating point :func:`linearize` uses, with every signal's value (and ripple when averaged).

    Parameters as in :func:`linearize` (``guess`` included).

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
    m = _models(diagram, pade_order, averaged, params, harmonics)
    X, w = _point(m, t, x, u, guess)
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
        it (:meth:`FlatModel.equilibrium`; conserved combinations such as a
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
    m = _models(diagram, pade_order, averaged, params, harmonics)
    _warn_periodic(m, t)
    fm = m.flat
    X, w = _point(m, t, x, u, guess)
    _, U, dX = fm.evaluate(t, X, w)
    jacs = fm.leaf_jacobians(t, X, U)
    if outputs is None:
        out_names, rows = fm.out_names, fm.out_rows
    else:
        if isinstance(outputs, str):
            outputs = [outputs]
        out_names, rows = [], []
        for addr in outputs:
            canon, _ = m.sched.signal(addr)
            names, r = fm.signal_rows(canon, addr.replace(".", "_"))  # python-control: no dots in signal names
            out_names += names
            rows += r
    A, B, C, D = fm.assemble(jacs, out_rows=rows)
    if x is None and not m.averaged:
        _warn_moving(fm, t, A, X, U, dX)
    return _ss(A, B, C, D, states=list(fm.state_names), inputs=list(fm.in_names), outputs=out_names)
