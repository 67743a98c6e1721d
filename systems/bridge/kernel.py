"""A block's kernels as the bridge calls them, with a continuous equivalent for discrete blocks.

The bridge never copies an equation: a :class:`Kernel` holds the block's own
``output`` and ``derivative`` functions and its parameters. Discrete blocks
get the continuous stand-in they declare (``Block.continuous_equivalent``);
``docs/linearization.md`` has the table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from blocks import Block

from ..errors import DiagramError

__all__ = ["Kernel", "continuous_kernel", "discrete_kernel"]


@dataclass
class Kernel:
    """A block's numeric kernels as the bridge calls them: ``(y, dx) = evaluate(t, x, u)``."""

    block: Block
    output: Callable
    derivative: Callable
    p: np.ndarray
    x0: np.ndarray
    state_names: tuple[str, ...]
    n_out: int
    width: int  # kernel u: ports then delayed copies
    linear: bool
    time_periodic: bool
    period: float | None

    @property
    def n_states(self) -> int:
        return self.x0.size

    def evaluate(self, t: float, x: np.ndarray, u: np.ndarray, parts: str = "both") -> tuple[np.ndarray, np.ndarray]:
        """``(y, dx)``; ``parts="output"`` or ``"derivative"`` computes only that one (the other stays 0)."""
        y = np.zeros(self.n_out)
        dx = np.zeros(self.x0.size)
        if parts != "derivative":
            self.output(t, x, u, self.p, y)
        if dx.size and parts != "output":
            self.derivative(t, x, u, self.p, dx)
        return y, dx

    def reads(self, columns: np.ndarray) -> np.ndarray:
        """Which outputs read the kernel inputs ``columns``: ``(n_out,)`` bool.

        The delayed copies are probed so: an output that reads one feeds its
        port through once a Pade line with a direct term produces the copy.
        Probed at a random point; a kernel that cannot run there is assumed to
        read them.
        """
        if not columns.size:
            return np.zeros(self.n_out, dtype=bool)
        rng = np.random.default_rng(12345)
        x = self.x0.copy()
        u = 0.5 + rng.standard_normal(self.width)
        try:
            y0, _ = self.evaluate(0.0, x, u, "output")
            u2 = u.copy()
            u2[columns] += 1.0 + rng.random(columns.size)
            y1, _ = self.evaluate(0.0, x, u2, "output")
            return ~(y0 == y1)
        except Exception:  # a kernel that cannot run at a random point: assume it reads them
            return np.ones(self.n_out, dtype=bool)


def continuous_kernel(path: str, block: Block, P: np.ndarray) -> Kernel:
    """The kernel the bridge uses for ``block`` (parameters ``P``), a continuous equivalent if it is discrete.

    * continuous or stateless blocks: their own kernels;
    * stateless discrete blocks (``Step``, ``Pulse``, ``ZeroOrderHold``): their
      output kernel evaluated at every instant (the hold is dropped);
    * noise sources: their mean (``UniformNoise``: ``(low + high) / 2``,
      ``GaussianNoise``: ``mean``); ``CurrentSensor``: ``i_meas = i`` (no
      noise, no quantization);
    * ``DiscreteLTI``: the continuous system whose zero-order-hold
      discretization it is (matrix logarithm);
    * any other discrete block with a state: refused.
    """
    kind = block.kind
    P = np.array(P, dtype=float)
    base = dict(
        block=block,
        output=block.output,
        derivative=block.derivative,
        p=P,
        x0=block.x0.copy(),
        state_names=block.state_names,
        n_out=block.output_width,
        width=block.input_width,
        linear=block.linear,
        time_periodic=bool(block.time_periodic),
        period=block.period,
    )
    if block.state_kind != "discrete":
        return Kernel(**base)
    base.update(x0=np.zeros(0), state_names=())
    if block.n_states == 0:
        return Kernel(**base)
    try:
        eq = block.continuous_equivalent(P)
    except ValueError as err:
        raise DiagramError(
            f"block {path!r} ({kind}) has no continuous equivalent: {err}; "
            "replace it by an LTI block to linearize the diagram"
        ) from None
    if eq is None:
        raise DiagramError(
            f"block {path!r} ({kind}) is discrete with a state and has no continuous equivalent in the "
            "python-control bridge (python-control cannot mix time bases); a discrete block declares one "
            "with Block.continuous_equivalent (ZeroOrderHold, Step, Pulse, UniformNoise, GaussianNoise, "
            "CurrentSensor and DiscreteLTI do)"
        )
    sub, q = eq
    base.update(
        output=sub.output,
        derivative=sub.derivative,
        p=np.array(q, dtype=float),
        x0=sub.x0.copy(),
        state_names=sub.state_names,
        linear=sub.linear,
    )
    return Kernel(**base)


def discrete_kernel(block: Block, P: np.ndarray, residual: bool = False) -> Kernel:
    """A held discrete block as the sampled-data model takes it: its output, and its update in the derivative slot.

    The slot then holds ``x[k+1]`` (``residual=False``, for the Jacobians of
    the sampled model) or ``x[k+1] - x[k]``, whose zeros are the block's fixed
    points (``residual=True``, for the equilibrium search).
    """
    update = block.update

    def step(t, x, u, p, xn):
        update(t, x, u, p, xn)
        if residual:
            xn -= x

    return Kernel(
        block=block,
        output=block.output,
        derivative=step,
        p=np.array(P, dtype=float),
        x0=block.x0.copy(),
        state_names=block.state_names,
        n_out=block.output_width,
        width=block.input_width,
        linear=block.linear,
        time_periodic=bool(block.time_periodic),
        period=block.period,
    )
