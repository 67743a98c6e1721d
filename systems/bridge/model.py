"""What the bridge builds of a diagram, once for export and linearization: leaf models and the flat model.

Each leaf gets its :class:`~systems.bridge.kernel.Kernel` (with the run's
parameters, a continuous equivalent when discrete, its averaged surrogate when
averaging) and then its leaf model, plain or harmonic; the flat model wires
them by the diagram's feeds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from blocks import Block

from ..diagram import Diagram
from ..errors import DiagramError
from ..runtime import parameters
from ..schedule import Schedule
from .averaging import check_harmonics, common_period, harmonic_leaf, quadrature_points, surrogate
from .flat import FlatModel
from .kernel import Kernel, continuous_kernel, discrete_kernel
from .leaf import LeafModel, check_pade_order, plain_leaf

__all__ = ["Models", "as_diagram", "build_models"]


def as_diagram(diagram: Diagram | Block) -> Diagram:
    """``diagram`` itself, or a block alone in a diagram that exposes all its ports."""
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
class Models:
    """A diagram's models: its schedule, the leaf models by path, and their flat interconnection.

    ``omega`` is the probing angular frequency of an averaged model (None for a
    plain one); ``periodic`` names the blocks that carry a periodic function of
    time explicitly.
    """

    diagram: Diagram
    sched: Schedule
    flat: FlatModel
    leaves: dict[str, LeafModel]
    averaged: bool
    omega: float | None
    periodic: list[str] = field(default_factory=list)
    discrete: frozenset[str] = frozenset()  # leaves kept discrete: a sampled-data model's


def _kernels(
    sched: Schedule, P: np.ndarray, averaged: bool, discrete: frozenset[str], residual: bool
) -> dict[str, Kernel]:
    """Each leaf's kernel with the run's parameters ``P``; averaged, its surrogate's if it declares one.

    The leaves in ``discrete`` keep their own discrete update (``discrete_kernel``) instead of a continuous
    equivalent: the sampled-data model's.
    """
    kernels = {}
    for leaf in sched.leaves:
        blk = leaf.block
        if leaf.name in discrete:
            kernels[leaf.name] = discrete_kernel(blk, P[leaf.p], residual)
            continue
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
    return kernels


def build_models(
    diagram: Diagram | Block,
    pade_order: int,
    averaged: bool,
    params: Mapping[str, object] | None,
    harmonics: int = 1,
    *,
    discrete: frozenset[str] = frozenset(),
    residual: bool = False,
    half_holds: Mapping[str, float] | None = None,
) -> Models:
    """The plain or (``averaged``) harmonic models of ``diagram``, its delays as Pade lines of ``pade_order``.

    Examples
    --------
    >>> from blocks import LowPass
    >>> m = build_models(LowPass(2.0), pade_order=5, averaged=False, params=None)
    >>> m.flat.state_names, m.omega
    (['block.x'], None)
    """
    d = as_diagram(diagram)
    order = check_pade_order(pade_order)
    H = check_harmonics(harmonics)
    sched = Schedule.build(d)
    kernels = _kernels(sched, parameters(sched, params), averaged, frozenset(discrete), residual)
    periodic = [name for name, k in kernels.items() if k.time_periodic]
    T = common_period(kernels) if averaged else None
    omega = None if T is None else 2.0 * np.pi / T
    models = {}
    for leaf in sched.leaves:
        k = kernels[leaf.name]  # k.block: the surrogate's structure (its delays) when there is one
        if half_holds and leaf.name in half_holds:
            k = delayed_inputs(k, half_holds[leaf.name] / 2.0)
        if omega is None:
            models[leaf.name] = plain_leaf(leaf.name, k.block, k, order)
        else:
            models[leaf.name] = harmonic_leaf(leaf.name, k.block, k, order, omega, quadrature_points(H), H)
    flat = FlatModel(d, models, harmonics=1 if omega is None else 2 * H + 1, flat=sched.flat)
    return Models(d, sched, flat, models, omega is not None, omega, periodic, frozenset(discrete))


@dataclass
class _Ports:
    """A block's ports as a :func:`delayed_inputs` kernel sees them: the same, every input also delayed."""

    block: Block
    delays: tuple

    def __getattr__(self, name):
        return getattr(self.block, name)


def delayed_inputs(kernel: Kernel, delay: float) -> Kernel:
    """``kernel`` reading each input port ``delay`` seconds late: a hold's half-period lag, ``e^{-s T / 2}``.

    The bridge turns the delayed copies into Pade lines like any other; the
    kernel's own input is then the delayed one (its ports still name the
    undelayed signal the diagram feeds).
    """
    from blocks import DelayedInput

    blk = kernel.block
    n = kernel.width
    ports = _Ports(blk, tuple(DelayedInput(p.name, delay, 0.0) for p in blk.inputs))
    out, der = kernel.output, kernel.derivative

    def output(t, x, u, p, y):
        out(t, x, u[n:], p, y)

    def derivative(t, x, u, p, dx):
        der(t, x, u[n:], p, dx)

    return dataclasses.replace(kernel, block=ports, output=output, derivative=derivative, width=2 * n)
