"""Diagrams as python-control systems: each leaf a subsystem built from its kernels, each diagram an interconnect.

A linear leaf is a ``control.StateSpace`` (the Jacobian of its kernels, exact
for a linear kernel), any other a ``control.nlsys`` that calls its kernels;
(nested) diagrams become ``control.interconnect`` of their children with the
same signal names, so ``"ball.q"`` addresses the same signal in both worlds.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from blocks import Block

from ..diagram import Diagram, split_address, split_element
from .averaging import harmonic_name
from .leaf import LeafModel, scalar_names
from .linearization import half_holds, sampled_model, sampling
from .model import build_models
from .named import state_space

__all__ = ["initial_state", "to_control"]


def _port_signal(port: str, size: int, s: int, k: int) -> str:
    return harmonic_name(scalar_names(port, size)[s], k)


def _leaf_system(model: LeafModel, name: str):
    import control

    if model.linear:
        A, B, C, D = model.jacobian(0.0, np.zeros(model.n_states), np.zeros(model.n_in))
        return state_space(
            A, B, C, D, inputs=model.in_names, outputs=model.out_names, states=model.state_names, name=name
        )

    def out(t, x, u, params):
        return model.output(t, np.asarray(x, dtype=float), np.asarray(u, dtype=float))

    if model.n_states == 0:
        return control.nlsys(None, out, inputs=model.in_names, outputs=model.out_names, name=name, dt=0)

    def upd(t, x, u, params):
        return model.derivative(t, np.asarray(x, dtype=float), np.asarray(u, dtype=float))

    return control.nlsys(
        upd, out, inputs=model.in_names, outputs=model.out_names, states=model.state_names, name=name, dt=0
    )


def _source_signal(d: Diagram, block: str, port: str, s: int, k: int) -> str:
    """The python-control name of entry ``s`` (harmonic ``k``) of output ``port``, or of its selected entry ``y[i]``."""
    name, entry = split_element(port)
    size = d.blocks[block].output_port(name).size
    return _port_signal(name, size, s if entry is None else entry, k)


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
        size = d.blocks[db].input_port(dp).size
        for s in range(size):
            for k in range(n_harm):
                connections.append([f"{db}.{_port_signal(dp, size, s, k)}", f"{sb}.{_source_signal(d, sb, sp, s, k)}"])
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
                outlist.append(f"{sb}.{_source_signal(d, sb, sp, s, k)}")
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
    sampled: bool | None = None,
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
    sampled : bool, optional
        Where discrete blocks hold their outputs between the hits of a sample
        period (``None``, the default): the exact sampled-data linearization at
        the initial state, a discrete-time ``StateSpace`` with ``dt`` the period
        (:func:`~systems.bridge.linearize` with ``sampled=True``). ``False``: the
        continuous equivalents, each hold behind a half-period delay, warned as
        an approximation.

    Returns
    -------
    control.InterconnectedSystem or control.StateSpace
        A ``control.LinearICSystem`` (a ``StateSpace``) when every block is
        linear; discrete-time when sampled.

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
    rates = sampling(diagram, sampled, averaged)
    if rates is not None:
        sys, ins, outs = sampled_model(diagram, rates, 0.0, None, None, pade_order, params, None, None)
        return state_space(
            sys.A, sys.B, sys.C, sys.D, states=sys.states, inputs=ins, outputs=outs, dt=sys.dt, name=name
        )
    m = build_models(diagram, pade_order, averaged, params, harmonics, half_holds=half_holds(diagram, sampled))
    return _interconnect(m.diagram, "", m.leaves, m.flat.harmonics, 1, name)


def initial_state(
    diagram: Diagram | Block,
    pade_order: int = 5,
    *,
    averaged: bool = False,
    harmonics: int = 1,
    params: Mapping | None = None,
    sampled: bool | None = None,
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
    rates = sampling(diagram, sampled, averaged)
    if rates is not None:
        return sampled_model(diagram, rates, 0.0, "initial", None, pade_order, params, None, None)[0].x0
    return build_models(diagram, pade_order, averaged, params, harmonics).flat.x_init
