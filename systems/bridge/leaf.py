"""Leaf models of the python-control bridge: a block's kernels with its delay lines as Pade systems.

A :class:`LeafModel` is what the bridge knows of one leaf block: a *kernel*
(the block's own ``output`` and ``derivative``, called with ``u`` = ports then
delayed copies) and a *delay line*, the LTI system that produces the delayed
copies from the ports (a Pade approximant per :class:`blocks.DelayedInput`).
Its state is the kernel's state followed by the Pade states. The same class
carries the plain model (this module) and the first-harmonic averaged model
(``systems.bridge.averaging``): only the kernel, the delay line and the coordinates
differ.

The kernels themselves, continuous equivalents of discrete blocks included, are
``systems.bridge.kernel``; their central differences ``systems.bridge.jacobian``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from blocks import Block

from .jacobian import central_jacobian
from .kernel import Kernel

__all__ = [
    "DelayChannel",
    "LeafModel",
    "check_pade_order",
    "delay_channels",
    "pade_ss",
    "plain_leaf",
    "port_feedthrough",
    "port_offsets",
    "scalar_names",
]


def scalar_names(port: str, size: int) -> list[str]:
    """python-control signal names of a port: ``u`` for a scalar, ``u[0] .. u[n-1]`` for a vector."""
    return [port] if size == 1 else [f"{port}[{i}]" for i in range(size)]


def check_pade_order(order) -> int:
    """``order`` as an int >= 1, else a ``ValueError`` saying so."""
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise ValueError(f"pade_order must be an integer >= 1, got {order!r}")
    return int(order)


@functools.lru_cache(maxsize=32)
def _unit_pade(order: int) -> tuple[np.ndarray, ...]:
    """A balanced realization of the ``[order/order]`` Pade approximant of ``exp(-s)``."""
    import control
    from scipy.linalg import matrix_balance

    num, den = control.pade(1.0, order)
    ss = control.ss(control.tf(num, den))
    A, B, C, D = (np.asarray(M, dtype=float) for M in (ss.A, ss.B, ss.C, ss.D))
    # the companion form spans 30240:1 at order 5; a diagonal similarity evens it out
    _, (scale, _) = matrix_balance(A, permute=False, separate=True)
    A = A * scale[None, :] / scale[:, None]
    return A, B / scale[:, None], C * scale[None, :], D


def pade_ss(delay: float, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C, D)`` of the Pade approximant of ``exp(-s delay)`` (``control.pade``, numerator degree = order).

    Realized for a unit delay, balanced, then time-scaled: ``A / delay``, ``B / delay``.

    Examples
    --------
    >>> A, B, C, D = pade_ss(0.1, 3)
    >>> A.shape, float(D[0, 0])
    ((3, 3), -1.0)
    """
    A, B, C, D = _unit_pade(check_pade_order(order))
    return A / delay, B / delay, C.copy(), D.copy()


# -- leaf models --------------------------------------------------------------------------------


@dataclass
class LeafModel:
    """One leaf: kernel plus delay line, in the model's coordinates.

    ``kernel(t, xk, uk) -> (y, dxk)``; ``uk`` is assembled from the model
    inputs (at ``port_pos``) and the delay-line outputs (at ``delay_pos``).
    The delay line is ``z' = Az z + Bz u``, ``ud = Cz z + Dz u`` on the model
    inputs ``u``. The model state is ``(xk, z)``.
    """

    path: str
    kind: str
    kernel: Callable[..., tuple[np.ndarray, np.ndarray]]  # (t, xk, uk, parts="both") -> (y, dxk)
    nk: int
    uk_width: int
    port_pos: np.ndarray
    delay_pos: np.ndarray
    Az: np.ndarray
    Bz: np.ndarray
    Cz: np.ndarray
    Dz: np.ndarray
    in_names: list[str]
    out_names: list[str]
    state_names: list[str]
    x_init: np.ndarray
    linear: bool
    feedthrough: np.ndarray  # (n_out, n_in) bool, effective (Pade D included)
    in_coord: dict[tuple[str, int, int], int] = field(default_factory=dict)  # (port, scalar, harmonic) -> input
    out_coord: dict[tuple[str, int, int], int] = field(default_factory=dict)
    input_labels: list[str] = field(default_factory=list)  # for messages: what each kernel-u entry is
    state_labels: list[str] = field(default_factory=list)
    #: rows of (dxk, y) that are coordinates of one signal (its harmonics): they share a rounding scale
    row_groups: np.ndarray | None = None
    #: entries of (xk, uk) that are coordinates of one signal: they share a step size
    col_groups: np.ndarray | None = None

    @property
    def n_states(self) -> int:
        return self.nk + self.Az.shape[0]

    @property
    def n_in(self) -> int:
        return len(self.in_names)

    @property
    def n_out(self) -> int:
        return len(self.out_names)

    def kernel_input(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The kernel's input at model state ``x``, inputs ``u``: the ports, then the delay lines' outputs."""
        uk = np.zeros(self.uk_width)
        uk[self.port_pos] = u
        if self.delay_pos.size:
            uk[self.delay_pos] = self.Cz @ x[self.nk :] + self.Dz @ u
        return uk

    def output(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The leaf's outputs at ``(t, x, u)``."""
        return self.kernel(t, x[: self.nk], self.kernel_input(x, u), "output")[0]

    def derivative(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The derivative of the leaf's state ``(xk, z)`` at ``(t, x, u)``."""
        dxk = self.kernel(t, x[: self.nk], self.kernel_input(x, u), "derivative")[1]
        if not self.Az.size:
            return dxk
        return np.concatenate([dxk, self.Az @ x[self.nk :] + self.Bz @ u])

    def jacobian(self, t: float, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(A, B, C, D)`` at ``(t, x, u)``: central differences of the kernel, the delay line exactly.

        Raises ``LinearizationError`` where the one-sided slopes of the kernel
        disagree (a kink: ``abs``, ``min``, a switch).
        """
        nk, nz = self.nk, self.Az.shape[0]
        xk = x[:nk]
        uk = self.kernel_input(x, u)
        v = np.concatenate([xk, uk])

        def f(w):
            y, dx = self.kernel(t, w[:nk], w[nk:])
            return np.concatenate([dx, y])

        sizes = getattr(self.kernel, "magnitudes", None)  # a quadrature's sums cancel: their terms are larger
        floor = None if sizes is None else sizes(t, xk, uk)
        J = central_jacobian(f, v, self._kink_message, self.row_groups, self.col_groups, terms=floor)
        Jx, Ju = J[:, :nk], J[:, nk:]
        Jp, Jd = Ju[:, self.port_pos], Ju[:, self.delay_pos]
        n_in = self.n_in
        A = np.zeros((nk + nz, nk + nz))
        B = np.zeros((nk + nz, n_in))
        A[:nk, :nk] = Jx[:nk]
        A[:nk, nk:] = Jd[:nk] @ self.Cz
        A[nk:, nk:] = self.Az
        B[:nk] = Jp[:nk] + Jd[:nk] @ self.Dz
        B[nk:] = self.Bz
        C = np.hstack([Jx[nk:], Jd[nk:] @ self.Cz])
        D = Jp[nk:] + Jd[nk:] @ self.Dz
        return A, B, C, D

    def _kink_message(self, row: int, col: int, value: float, left: float, right: float, jump: bool, h: float) -> str:
        nk = self.nk
        what = self.state_labels[col] if col < nk else self.input_labels[col - nk]
        rows = [f"derivative of {s}" for s in self.state_labels] + [f"output {o}" for o in self.out_names]
        # the block's own account of where it is not smooth (Block.nonsmooth): the block is behind the plain
        # kernel (a bound Kernel.evaluate) or the averaged one (its .kernel)
        source = getattr(self.kernel, "__self__", self.kernel)
        block = getattr(getattr(source, "kernel", source), "block", None)
        declared = getattr(block, "nonsmooth", None)
        if jump:
            size = max(abs(left), abs(right)) * h
            why = (
                f": {self.kind} {declared}"
                if declared
                else " (a discontinuity, e.g. floor, int, a relay or a quantizer)"
            )
            return (
                f"block {self.path!r} ({self.kind}) jumps at {what} = {value:.6g}: its {rows[row]} changes by "
                f"{size:.6g} within +-{h:.3g} of it{why}, so it has no Jacobian there; linearize at another "
                "operating point or replace the block by a smooth model"
            )
        why = f": {self.kind} {declared}" if declared else " (a kink, e.g. a projection, abs or switch)"
        return (
            f"block {self.path!r} ({self.kind}) is not differentiable in {what} = {value:.6g}: "
            f"the one-sided slopes of its {rows[row]} are {left:.6g} and {right:.6g}{why}; "
            "linearize at another operating point"
        )


@dataclass
class DelayChannel:
    """One delayed scalar copy: port entry ``src`` (index in the port vector) through Pade ``(A, B, C, D)``."""

    src: int
    delay: float
    initial: float
    name: str  # state-name stem, e.g. "u_pade" or "u_pade[1]" pattern source
    label: str  # for messages
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    def state_names(self, order: int) -> list[str]:
        stem, _, idx = self.name.partition("[")
        idx = f"[{idx}" if idx else ""
        return [f"{stem}_pade{k}{idx}" for k in range(order)]


def port_offsets(block: Block) -> tuple[dict[str, int], int]:
    """Offset of each input port in the port vector, and its length."""
    offsets, o = {}, 0
    for pt in block.inputs:
        offsets[pt.name] = o
        o += pt.size
    return offsets, o


def delay_channels(block: Block, pade_order: int) -> list[DelayChannel]:
    """The delayed scalar copies of ``block`` in kernel order, each with its Pade realization."""
    offsets, _ = port_offsets(block)
    per_port: dict[str, int] = {}
    for dl in block.delays:
        per_port[dl.port] = per_port.get(dl.port, 0) + 1
    seen: dict[str, int] = {}
    out = []
    for dl in block.delays:
        size = block.input_port(dl.port).size
        j = seen.get(dl.port, 0)
        seen[dl.port] = j + 1
        stem = dl.port if per_port[dl.port] == 1 else f"{dl.port}_d{j}"
        A, B, C, D = pade_ss(dl.delay, pade_order)
        for i in range(size):
            idx = "" if size == 1 else f"[{i}]"
            out.append(
                DelayChannel(
                    offsets[dl.port] + i,
                    dl.delay,
                    dl.initial,
                    stem + idx,
                    f"input {dl.port}{idx} delayed {dl.delay:g} s",
                    A,
                    B,
                    C,
                    D,
                )
            )
    return out


def port_feedthrough(block: Block) -> np.ndarray:
    """The declared feedthrough expanded to scalars: ``(output_width, port width)`` bool."""
    offsets, n_ports = port_offsets(block)
    ft = np.zeros((block.output_width, n_ports), dtype=bool)
    o = 0
    for oi, op in enumerate(block.outputs):
        for pi, ip in enumerate(block.inputs):
            ft[o : o + op.size, offsets[ip.name] : offsets[ip.name] + ip.size] = block.feedthrough[oi, pi]
        o += op.size
    return ft


def plain_leaf(path: str, block: Block, kernel: Kernel, pade_order: int) -> LeafModel:
    """The leaf model of ``block`` in plain coordinates, its delayed inputs as Pade systems."""
    from scipy.linalg import block_diag

    _, n_ports = port_offsets(block)
    chans = delay_channels(block, pade_order)
    nd = len(chans)
    if chans:
        sel = np.zeros((nd, n_ports))
        sel[np.arange(nd), [c.src for c in chans]] = 1.0
        Az = block_diag(*[c.A for c in chans])
        Bz = block_diag(*[c.B for c in chans]) @ sel
        Cz = block_diag(*[c.C for c in chans])
        Dz = block_diag(*[c.D for c in chans]) @ sel
    else:
        Az, Bz, Cz, Dz = np.zeros((0, 0)), np.zeros((0, n_ports)), np.zeros((0, 0)), np.zeros((0, n_ports))
    # at rest at `initial`: z = -A^-1 B initial, so each delayed copy starts at its `initial`
    z0 = [-np.linalg.solve(c.A, c.B[:, 0]) * c.initial for c in chans]
    port_pos = np.arange(n_ports)
    delay_pos = n_ports + np.arange(nd)
    ft = port_feedthrough(block)
    if nd:
        reads = kernel.reads(delay_pos)
        through = np.abs(Dz).sum(axis=0) > 0  # ports whose Pade has a direct term
        ft[np.ix_(reads, through)] = True
    out_names, out_coord = [], {}
    for op in block.outputs:
        for i, nm in enumerate(scalar_names(op.name, op.size)):
            out_coord[(op.name, i, 0)] = len(out_names)
            out_names.append(nm)
    in_names, in_coord = [], {}
    for ip in block.inputs:
        for i, nm in enumerate(scalar_names(ip.name, ip.size)):
            in_coord[(ip.name, i, 0)] = len(in_names)
            in_names.append(nm)
    return LeafModel(
        path=path,
        kind=block.kind,
        kernel=kernel.evaluate,
        nk=kernel.n_states,
        uk_width=kernel.width,
        port_pos=port_pos,
        delay_pos=delay_pos,
        Az=Az,
        Bz=Bz,
        Cz=Cz,
        Dz=Dz,
        in_names=in_names,
        out_names=out_names,
        state_names=list(kernel.state_names) + [n for c in chans for n in c.state_names(pade_order)],
        x_init=np.concatenate([kernel.x0, *z0]) if z0 else kernel.x0.copy(),
        linear=kernel.linear,
        feedthrough=ft,
        in_coord=in_coord,
        out_coord=out_coord,
        input_labels=[f"input {n}" for n in in_names] + [c.label for c in chans],
        state_labels=[f"state {s}" for s in kernel.state_names],
    )
