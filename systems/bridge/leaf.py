"""Leaf models of the python-control bridge: a block's kernels with its delay lines as Pade systems.

A :class:`LeafModel` is what the bridge knows of one leaf block: a *kernel*
(the block's own ``output`` and ``derivative``, called with ``u`` = ports then
delayed copies) and a *delay line*, the LTI system that produces the delayed
copies from the ports (a Pade approximant per :class:`blocks.DelayedInput`).
Its state is the kernel's state followed by the Pade states. The same class
carries the plain model (this module) and the first-harmonic averaged model
(``systems.bridge.averaging``): only the kernel, the delay line and the coordinates
differ.

Discrete blocks get a continuous equivalent (``continuous_kernel``); see
``docs/linearization.md`` for the table.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from blocks import (
    Block,
)

from ..errors import DiagramError


class LinearizationError(ValueError):
    """A diagram cannot be linearized where asked: a kink, no equilibrium, a bad operating point."""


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


# -- kernels ------------------------------------------------------------------------------------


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

    def _uk(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        uk = np.zeros(self.uk_width)
        uk[self.port_pos] = u
        if self.delay_pos.size:
            uk[self.delay_pos] = self.Cz @ x[self.nk :] + self.Dz @ u
        return uk

    def output(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.kernel(t, x[: self.nk], self._uk(x, u), "output")[0]

    def derivative(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        dxk = self.kernel(t, x[: self.nk], self._uk(x, u), "derivative")[1]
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
        uk = self._uk(x, u)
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
        if jump:
            size = max(abs(left), abs(right)) * h
            return (
                f"block {self.path!r} ({self.kind}) jumps at {what} = {value:.6g}: its {rows[row]} changes by "
                f"{size:.6g} within +-{h:.3g} of it (a discontinuity, e.g. floor, int, a relay or a quantizer), "
                "so it has no Jacobian there; linearize at another operating point or replace the block by a "
                "smooth model"
            )
        return (
            f"block {self.path!r} ({self.kind}) is not differentiable in {what} = {value:.6g}: "
            f"the one-sided slopes of its {rows[row]} are {left:.6g} and {right:.6g} (a kink, e.g. a "
            "projection, abs or switch); linearize at another operating point"
        )


def _group_max(values: np.ndarray, groups: np.ndarray | None) -> np.ndarray:
    """Each entry (row, for 2-D ``values``) replaced by the largest of its group, elementwise."""
    if groups is None or not values.size:
        return values
    top = np.zeros((groups.max() + 1, *values.shape[1:]))
    np.maximum.at(top, groups, values)
    return top[groups]


#: cube root of the machine epsilon: balances the h^2 truncation of central differences and eps / h rounding
_REL_STEP = 6e-6
#: the step of a variable that is exactly zero, and the widest a near-zero one is given
ZERO_STEP = 1e-9
#: a central difference of outputs rounded to ``r`` carries an error of at most about this times ``r / h``
_ROUNDING_GAIN = 16.0
#: the relative accuracy a near-zero variable's step must give every entry that really depends on it
_JAC_RTOL = 1e-7
#: a kink must change an output by this fraction of its change over the variables' scales to count
_KINK_TOL = 1e-6
#: one-sided slopes are measured again with a step this many times larger to tell kinks and jumps
_PROBE = 16.0


def _slopes(f, v: np.ndarray, f0: np.ndarray, j: int, h: float) -> tuple[np.ndarray, ...]:
    """Left, right and central difference quotients of ``f`` in ``v[j]`` with step ``h``."""
    vp, vm = v.copy(), v.copy()
    vp[j] += h
    vm[j] -= h
    hp, hm = vp[j] - v[j], v[j] - vm[j]  # the steps actually taken in floating point
    fp, fm = f(vp), f(vm)
    return (f0 - fm) / hm, (fp - f0) / hp, (fp - fm) / (hp + hm)


def _resolving_step(f, v: np.ndarray, f0: np.ndarray, j: int, h: float, rounding: np.ndarray) -> float:
    """A step for ``v[j]`` at least ``h`` that resolves every output really depending on ``v[j]``.

    A variable that is zero up to rounding (a position of 1e-18 m at its
    reference) gets a relative step no output can resolve, and its column is
    rounding noise, different on every CPU. The slopes over the zero step
    show which outputs really depend on it (those well above their rounding
    there); the step is then the smallest that gives each of them a relative
    accuracy of ``_JAC_RTOL``, and never more than the zero step.
    """
    wide = np.abs(_slopes(f, v, f0, j, ZERO_STEP)[2])
    error = _ROUNDING_GAIN * rounding / ZERO_STEP
    real = wide > 100.0 * error
    if not real.any():
        return h
    need = float(np.max(_ROUNDING_GAIN * rounding[real] / (_JAC_RTOL * wide[real])))
    return min(ZERO_STEP, max(h, need))


def central_jacobian(
    f, v: np.ndarray, message, row_groups=None, col_groups=None, rtol: float = 1e-3, terms: np.ndarray | None = None
) -> np.ndarray:
    """Central-difference Jacobian of ``f`` at ``v``, refusing points where ``f`` has a kink or a jump.

    The step is ``6e-6`` times the magnitude of ``v_j`` (of the largest entry
    of its ``col_groups`` group: the harmonics of one signal), ``1e-9`` at
    zero: relative, because the signals of this project span 1e-6
    (``theta2``) to 1e2. A variable below ``1e-9 / 6e-6`` may be zero up to
    rounding: its step is widened until every output that depends on it is
    resolved (``_resolving_step``). Rounding of ``f_i`` is ``~ eps |terms|``,
    where the terms of ``f_i`` that cancel at an equilibrium are estimated by
    ``|f_i| + sum_j |J_ij v_j|``, or ``terms`` where given (the magnitudes a
    quadrature sums), shared within a ``row_groups`` group (the harmonics of
    one signal come from the same samples).

    Where the one-sided slopes differ by more than ``rtol`` of the slope, and
    by enough to change ``f_i`` over the variable's scale (``step / 6e-6``)
    by ``1e-6`` of what all the variables' scales change it by, they are measured again with a 16 times larger step: a kink
    keeps the difference (``abs``, ``min``, a switch), curvature multiplies it
    by 16 and a jump (``floor``, ``int``, a relay) divides it by 16. Kinks and
    jumps raise ``LinearizationError`` with the text of
    ``message(row, col, value, left, right, jump, step)``.
    """
    v = np.asarray(v, dtype=float)
    f0 = f(v)
    n = v.size
    J = np.zeros((f0.size, n))
    sides = np.zeros((2, f0.size, n))
    eps = np.finfo(float).eps
    size = _group_max(np.abs(v), col_groups)
    steps = np.where(size > 0.0, _REL_STEP * size, ZERO_STEP)
    for j in range(n):
        sides[0, :, j], sides[1, :, j], J[:, j] = _slopes(f, v, f0, j, steps[j])
    floor = 0.0 if terms is None else terms
    rounding = eps * _group_max(np.maximum(np.abs(f0) + np.abs(J) @ np.abs(v), floor), row_groups)
    for j in np.flatnonzero(steps < ZERO_STEP):
        h = _resolving_step(f, v, f0, j, steps[j], rounding)
        if h != steps[j]:
            steps[j] = h
            sides[0, :, j], sides[1, :, j], J[:, j] = _slopes(f, v, f0, j, h)
    jumps = np.abs(sides[1] - sides[0])
    # each variable's scale is its step / _REL_STEP (its size, or that of zero): a change of slope whose
    # effect over that scale is below _KINK_TOL of what the variables' scales move f_i by is rounding,
    # not a kink (the quadrature of a harmonic model rounds its cancelling sums that much)
    scale = steps / _REL_STEP
    moved = _group_max(np.maximum(np.abs(f0) + np.abs(J) @ scale, floor), row_groups)
    slack = rtol * np.maximum(np.abs(sides[0]), np.abs(sides[1])) + _KINK_TOL * moved[:, None] / scale[None, :]
    if row_groups is not None:
        # the harmonics of one signal are quadrature sums of the same samples: each slope carries the
        # rounding of its group's largest one (a first harmonic of a constant input is 0 only up to that)
        slack = slack + 1e3 * eps * _group_max(np.abs(J), row_groups)
    for j in np.flatnonzero(np.any(~(jumps <= slack), axis=0)):
        bad = np.flatnonzero(~(jumps[:, j] <= slack[:, j]))
        left2, right2, _ = _slopes(f, v, f0, j, _PROBE * steps[j])
        ratio = np.abs(right2 - left2)[bad] / jumps[bad, j]
        for rows, jump in (
            (bad[(ratio > 1 / 40) & (ratio < 1 / 6)], True),
            (bad[(ratio > 0.4) & (ratio < 2.5)], False),
        ):
            if rows.size:
                i = int(rows[0])
                raise LinearizationError(message(i, j, v[j], sides[0, i, j], sides[1, i, j], jump, steps[j]))
    return J


def _probe_delay_feedthrough(kernel: Kernel, delay_idx: np.ndarray) -> np.ndarray:
    """Which outputs read the delayed copies (a Pade D then makes them feed through): ``(n_out,)`` bool."""
    if not delay_idx.size:
        return np.zeros(kernel.n_out, dtype=bool)
    rng = np.random.default_rng(12345)
    x = kernel.x0.copy()
    u = 0.5 + rng.standard_normal(kernel.width)
    try:
        y0, _ = kernel.evaluate(0.0, x, u, "output")
        u2 = u.copy()
        u2[delay_idx] += 1.0 + rng.random(delay_idx.size)
        y1, _ = kernel.evaluate(0.0, x, u2, "output")
        return ~(y0 == y1)
    except Exception:  # a kernel that cannot run at a random point: assume it reads them
        return np.ones(kernel.n_out, dtype=bool)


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
        reads = _probe_delay_feedthrough(kernel, delay_pos)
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
