"""Sampled-data models: the exact discrete-time linearization of a diagram with held discrete blocks.

A diagram whose discrete blocks hold their outputs between sample hits (a
``DiscreteLTI`` controller, a ``ZeroOrderHold``) is a sampled-data system.
At a hit ``t_k`` every signal is computed from the states and the inputs, as
the engine does at stage 0 (``y[k] = C x[k] + D u(t_k)``); the discrete blocks
update; the continuous part then flows to ``t_k + T`` with the held outputs
and the exposed inputs constant (a zero-order hold), which is integrated
exactly by a matrix exponential (``zoh``: the same numbers as
``control.c2d(..., "zoh")``). The result is the discrete-time system
``z[k+1] = Phi z[k] + Gamma w[k]``, ``y[k] = C z[k] + D w[k]`` with
``dt = T``, outputs read at the hits.

Delays are exact where the signal they delay is piecewise constant between
hits (a transport delay behind a hold: the flow is split at the fraction of
the period where the delayed value changes, the past held values kept in a
shift register), and where a delay of a whole number of periods is read by
discrete blocks only (a register of past samples). Any other delay inside the
continuous part is a Pade approximant, with a warning that names it.

Blocks with commensurate periods are lifted: the one-base-period maps (which
blocks hit depends on the step) are composed over the hyperperiod; the model
has ``dt`` the hyperperiod, its inputs held over it and its outputs read at
its start. Incommensurate periods are an error.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import scipy.linalg

from ..errors import DiagramError
from ..schedule import Schedule
from .errors import ApproximationWarning

__all__ = ["ExactDelay", "Rates", "SampledSystem", "sample_rates", "zoh"]

#: The most base periods a hyperperiod may span before the periods count as incommensurate.
MAX_LIFT = 1000


def zoh(A: np.ndarray, B: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{A t}, int_0^t e^{A s} ds B)``: the exact map of ``x' = A x + B u`` over ``t`` with ``u`` held.

    One matrix exponential of ``[[A, B], [0, 0]] t`` (Van Loan), as ``control.c2d(..., "zoh")``.

    Examples
    --------
    >>> Phi, Gamma = zoh(np.array([[-2.0]]), np.array([[2.0]]), 0.5)
    >>> round(float(Phi[0, 0]), 12), round(float(Gamma[0, 0]), 12)
    (0.367879441171, 0.632120558829)
    """
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * t)
    return E[:n, :n], E[:n, n:]


@dataclass(frozen=True)
class Rates:
    """The sample periods of a diagram's held discrete blocks: the base period and each block's in steps of it."""

    base: float
    steps: dict[str, int]

    @property
    def hyper_steps(self) -> int:
        """Base periods per hyperperiod (their least common multiple)."""
        return math.lcm(*self.steps.values())

    @property
    def period(self) -> float:
        """The sampled model's ``dt``: the hyperperiod."""
        return self.base * self.hyper_steps


def held_discrete(sched: Schedule) -> dict[str, float]:
    """The leaves that sample and hold (discrete, with a period, held output, inputs) and their periods.

    A discrete source (a noise stream, a sampled step) samples nothing: the
    linearization takes its mean or value, as in a continuous model.
    """
    return {
        leaf.name: float(leaf.block.sample_period)
        for leaf in sched.leaves
        if leaf.state_kind == "discrete"
        and leaf.block.sample_period is not None
        and leaf.block.hold_output
        and leaf.block.inputs
    }


def _fraction(T: float) -> Fraction:
    F = Fraction(T).limit_denominator(10**9)
    return F if abs(float(F) - T) <= 1e-12 * T else Fraction(T)


def sample_rates(sched: Schedule) -> Rates | None:
    """The :class:`Rates` of ``sched``'s held discrete blocks, None without any.

    Raises ``DiagramError`` naming the blocks and periods when they are
    incommensurate (no base period within ``MAX_LIFT`` of the hyperperiod).

    Examples
    --------
    >>> from blocks import ZeroOrderHold
    >>> from systems import Diagram
    >>> d = Diagram()
    >>> _ = d.add("fast", ZeroOrderHold(0.001)); _ = d.add("slow", ZeroOrderHold(0.01))
    >>> d.connect("fast.y", "slow.u"); d.expose_input("u", "fast.u")
    >>> r = sample_rates(Schedule.build(d))
    >>> r.base, r.steps, r.period
    (0.001, {'fast': 1, 'slow': 10}, 0.01)
    """
    periods = held_discrete(sched)
    if not periods:
        return None
    fracs = {name: _fraction(T) for name, T in periods.items()}
    denom = math.lcm(*(F.denominator for F in fracs.values()))
    ints = {name: F.numerator * (denom // F.denominator) for name, F in fracs.items()}
    g = math.gcd(*ints.values())
    steps = {name: n // g for name, n in ints.items()}
    if math.lcm(*steps.values()) > MAX_LIFT:
        listing = ", ".join(f"{name}: {T:g} s" for name, T in periods.items())
        raise DiagramError(
            f"the discrete blocks' sample periods are incommensurate ({listing}): no base period divides them "
            f"within {MAX_LIFT} steps of their hyperperiod, so no time-invariant sampled model exists; give them "
            "periods that are whole multiples of one base period, or linearize with sampled=False"
        )
    return Rates(float(Fraction(g, denom)), steps)


@dataclass
class ExactDelay:
    """A ``Delay`` leaf the sampled model represents exactly, with a register of its input's past values.

    ``held``: its input is a held output (piecewise constant), the delay is
    ``n + frac`` periods and its output changes ``frac`` of a period after each
    hit; otherwise it is a whole ``n`` periods read only at hits.
    """

    leaf: str
    in_rows: np.ndarray  # its input's rows in the flat input vector (what it delays, cut or not)
    out_rows: np.ndarray  # its output rows
    n: int
    frac: float
    held: bool
    initial: float

    @property
    def length(self) -> int:
        """Past values kept: ``n + 1`` when the value changes within a period, else ``n``."""
        return self.n + (1 if self.frac > 0 else 0)


def exact_delays(fm, sched: Schedule, discrete: set[str], T: float) -> tuple[list[ExactDelay], list[str]]:
    """The ``Delay`` leaves represented exactly at period ``T``, and the names of the other delayed leaves."""
    flat = sched.flat
    consumers: dict[str, set[str]] = {}
    for (leaf, _port), (src, _) in flat.feeds.items():
        consumers.setdefault(src, set()).add(leaf)
    exact, approximate = [], []
    for leaf in sched.leaves:
        blk = leaf.block
        if not blk.delays:
            continue
        if type(blk).__name__ != "Delay" or leaf.name in discrete:
            approximate.append(leaf.name)
            continue
        ratio = blk.delays[0].delay / T
        n = int(math.floor(ratio + 1e-9))
        frac = 0.0 if abs(ratio - round(ratio)) <= 1e-9 else ratio - n
        src = flat.feeds.get((leaf.name, "u"))
        held = src is not None and src[0] in discrete
        read_at_hits = consumers.get(leaf.name, set()) <= discrete and frac == 0.0 and n >= 1
        if not (held or read_at_hits):
            approximate.append(leaf.name)
            continue
        i = fm.index[leaf.name]
        in_rows = np.array([fm.u_off[i] + fm.models[i].in_coord[("u", s, 0)] for s in range(blk.input_port("u").size)])
        out_rows = np.asarray(fm.signal_rows(f"{leaf.name}.y", "y")[1])
        exact.append(ExactDelay(leaf.name, in_rows, out_rows, n, frac, held, blk.delays[0].initial))
    return exact, approximate


def warn_approximate(names: list[str], sched: Schedule, pade_order: int) -> None:
    """Say which delays the sampled model approximates, and by what."""
    if not names:
        return
    listing = ", ".join(f"{n!r} ({sched.leaf(n).block.kind}, {sched.leaf(n).block.delays[0].delay:g} s)" for n in names)
    warnings.warn(
        f"sampled model: the delays of {listing} act on continuous signals and are Pade approximants of order "
        f"{pade_order}, not exact (exact: a delay behind a hold, or a whole number of periods read only by "
        "discrete blocks)",
        ApproximationWarning,
        stacklevel=4,
    )


@dataclass
class _Index:
    """Where each part of the flat model's vectors lives: continuous, discrete and exactly delayed leaves."""

    xC: np.ndarray
    xD: dict[str, np.ndarray]
    yD: dict[str, np.ndarray]
    uD: dict[str, np.ndarray]
    uC: np.ndarray
    yE: np.ndarray  # outputs of the exactly delayed leaves
    dropped: np.ndarray  # their Pade states, which the exact model replaces by registers


def _index(fm, discrete: set[str], delays: list[ExactDelay]) -> _Index:
    exact = {d.leaf for d in delays}
    xC, xD, yD, uD, uC, yE, dropped = [], {}, {}, {}, [], [], []
    for (name, _), i, m in zip(fm.flat.leaves, range(len(fm.models)), fm.models):
        xs = np.arange(fm.x_off[i], fm.x_off[i] + m.n_states)
        ys = np.arange(fm.y_off[i], fm.y_off[i] + m.n_out)
        us = np.arange(fm.u_off[i], fm.u_off[i] + m.n_in)
        if name in discrete:
            xD[name], yD[name], uD[name] = xs, ys, us
        elif name in exact:
            dropped.append(xs)
            yE.append(ys)
        else:
            xC.append(xs)
            uC.append(us)
    cat = lambda parts: np.concatenate(parts).astype(int) if parts else np.zeros(0, int)  # noqa: E731
    return _Index(cat(xC), xD, yD, uD, cat(uC), cat(yE), cat(dropped))


@dataclass
class SampledSystem:
    """The discrete-time model ``z[k+1] = A z[k] + B w[k]``, ``y[k] = C z[k] + D w[k]``, ``dt``, named states."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    states: list[str] = field(default_factory=list)
    x0: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the state a simulation starts from


class _Affine:
    """A linear function ``M z + N w`` of the sampled state ``z`` and the held inputs ``w``."""

    def __init__(self, M: np.ndarray, N: np.ndarray) -> None:
        self.M, self.N = M, N

    def rows(self, idx) -> _Affine:
        return _Affine(self.M[idx], self.N[idx])


class _Assembly:
    """The sampled model of a flat model's leaf Jacobians, one base period at a time, lifted over the hyperperiod.

    ``jacs`` are the leaf Jacobians (for the held discrete leaves, of their
    output and their update ``x[k+1]``); ``out_rows`` the signal rows output.
    """

    def __init__(self, fm, jacs, discrete: set[str], rates: Rates, delays: list[ExactDelay], out_rows) -> None:
        self.fm, self.rates, self.delays = fm, rates, delays
        self.A, self.B, self.C, self.D, self.G = fm.stacked(jacs)
        self.H = fm.H
        self.ix = _index(fm, discrete, delays)
        self.out_rows = list(out_rows)
        multirate = rates.hyper_steps > 1
        self.slow = [name for name in self.ix.yD if multirate]  # held outputs kept as states between hits
        keep = np.setdiff1d(np.arange(fm.n_x), self.ix.dropped)
        self.n_keep = keep.size
        self.keep = keep
        sizes = [d.length * d.out_rows.size for d in delays] + [self.ix.yD[n].size for n in self.slow]
        offsets = np.concatenate([[keep.size], keep.size + np.cumsum(sizes)]).astype(int)
        self.reg = {d.leaf: np.arange(offsets[j], offsets[j + 1]) for j, d in enumerate(delays)}
        self.held = {
            n: np.arange(offsets[len(delays) + j], offsets[len(delays) + j + 1]) for j, n in enumerate(self.slow)
        }
        self.nz = int(offsets[-1])
        self.nw = self.H.shape[1]
        # z -> the flat state vector (the dropped Pade states of exactly delayed leaves read as 0)
        self.X = np.zeros((fm.n_x, self.nz))
        self.X[keep, np.arange(keep.size)] = 1.0

    # -- the signals at a hit ---------------------------------------------------------------------------
    def _known(self, hits: set[str]) -> tuple[np.ndarray, np.ndarray]:
        """Signal rows known before the instant's algebra (delayed values, outputs held since an earlier hit)."""
        rows, Z = [], []
        for d in self.delays:
            r = self.reg[d.leaf].reshape(d.length, -1)  # r[j]: the input j + 1 hits ago
            rows.append(d.out_rows)
            Z.append(np.eye(self.nz)[r[d.length - 1]])
        for name in self.slow:
            if name not in hits:
                rows.append(self.ix.yD[name])
                Z.append(np.eye(self.nz)[self.held[name]])
        if not rows:
            return np.zeros(0, int), np.zeros((0, self.nz))
        return np.concatenate(rows), np.vstack(Z)

    def instant(self, hits: set[str]) -> _Affine:
        """Every signal at a hit, ``y = M z + N w``: the engine's stage 0 (held outputs recomputed by the blocks that hit)."""
        ny = self.fm.n_y
        K, ZK = self._known(hits)
        U = np.setdiff1d(np.arange(ny), K)
        D_U = self.D[U]
        lhs = np.eye(U.size) - D_U @ self.G[:, U]
        rhs_z = self.C[U] @ self.X + D_U @ self.G[:, K] @ ZK
        rhs_w = D_U @ self.H
        sol = np.linalg.solve(lhs, np.hstack([rhs_z, rhs_w])) if U.size else np.zeros((0, self.nz + self.nw))
        M, N = np.zeros((ny, self.nz)), np.zeros((ny, self.nw))
        M[U], N[U] = sol[:, : self.nz], sol[:, self.nz :]
        M[K] = ZK
        return _Affine(M, N)

    # -- the continuous flow over one base period --------------------------------------------------------
    def _flow_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``xC' = Abar xC + Bh y_h + Bw w`` with the held rows ``h`` (discrete outputs, delayed holds) given."""
        ix = self.ix
        h = np.concatenate([*ix.yD.values(), ix.yE]).astype(int) if (ix.yD or ix.yE.size) else np.zeros(0, int)
        F = np.setdiff1d(np.arange(self.fm.n_y), h)
        xC, uC = ix.xC, ix.uC
        G_F, G_h = self.G[np.ix_(uC, F)], self.G[np.ix_(uC, h)]
        D_F = self.D[np.ix_(F, uC)]
        lhs = np.eye(F.size) - D_F @ G_F
        yF_x = np.linalg.solve(lhs, self.C[np.ix_(F, xC)])
        yF_h = np.linalg.solve(lhs, D_F @ G_h)
        yF_w = np.linalg.solve(lhs, D_F @ self.H[uC])
        B_C = self.B[np.ix_(xC, uC)]
        Abar = self.A[np.ix_(xC, xC)] + B_C @ G_F @ yF_x
        Bh = B_C @ (G_F @ yF_h + G_h)
        Bw = B_C @ (G_F @ yF_w + self.H[uC])
        return Abar, Bh, Bw, h

    def _pieces(self) -> list[tuple[float, dict[str, int]]]:
        """The flow's pieces: ``(length in periods, which past value each exact delay shows)``."""
        cuts = sorted({d.frac for d in self.delays if d.held and d.frac > 0})
        edges = [0.0, *cuts, 1.0]
        out = []
        for a, b in zip(edges[:-1], edges[1:]):
            # before its fraction a delay shows its oldest value, after it the one a period younger
            shown = {d.leaf: d.length - 1 if (d.frac == 0 or a < d.frac) else d.length - 2 for d in self.delays}
            out.append((b - a, shown))
        return out

    def _held_values(self, y: _Affine, u: _Affine, h: np.ndarray, shown: dict[str, int]) -> _Affine:
        """The held rows ``h`` over one piece: discrete outputs as computed at the hit, delays as ``shown``."""
        M, N = y.M[h].copy(), y.N[h].copy()
        pos = {int(r): j for j, r in enumerate(h)}
        for d in self.delays:
            j = shown[d.leaf]
            rows = [pos[int(r)] for r in d.out_rows]
            if j >= 0:
                r = self.reg[d.leaf].reshape(d.length, -1)[j]
                M[rows], N[rows] = np.eye(self.nz)[r], 0.0
            else:  # younger than every register entry: the input held at this hit
                M[rows], N[rows] = u.M[d.in_rows], u.N[d.in_rows]
        return _Affine(M, N)

    def flow(self, y: _Affine, u: _Affine) -> _Affine:
        """The continuous states at the end of one base period, from the signals ``y`` and inputs ``u`` at its start."""
        Abar, Bh, Bw, h = self._flow_matrices()
        xC = _Affine(self.X[self.ix.xC], np.zeros((self.ix.xC.size, self.nw)))
        for length, shown in self._pieces():
            Phi, Gam = zoh(Abar, np.hstack([Bh, Bw]), length * self.rates.base)
            yh = self._held_values(y, u, h, shown)
            Gh, Gw = Gam[:, : h.size], Gam[:, h.size :]
            xC = _Affine(Phi @ xC.M + Gh @ yh.M, Phi @ xC.N + Gh @ yh.N + Gw)
        return xC

    # -- one base period, and the lift over the hyperperiod ----------------------------------------------
    def step(self, hits: set[str]) -> tuple[_Affine, _Affine]:
        """One base period: the next sampled state ``z+ = M z + N w``, and every signal at its start."""
        ix = self.ix
        y = self.instant(hits)
        u = _Affine(self.G @ y.M, self.G @ y.N + self.H)
        M, N = np.eye(self.nz), np.zeros((self.nz, self.nw))  # what does not move keeps its value
        zpos = np.full(self.fm.n_x, -1)
        zpos[self.keep] = np.arange(self.keep.size)
        xC = self.flow(y, u)
        M[zpos[ix.xC]], N[zpos[ix.xC]] = xC.M, xC.N
        for name, xs in ix.xD.items():
            if name in hits and xs.size:
                us = ix.uD[name]
                A, B = self.A[np.ix_(xs, xs)], self.B[np.ix_(xs, us)]
                M[zpos[xs]] = A @ self.X[xs] + B @ u.M[us]
                N[zpos[xs]] = B @ u.N[us]
        for d in self.delays:
            r = self.reg[d.leaf].reshape(d.length, -1)
            M[r[1:].ravel()], N[r[1:].ravel()] = np.eye(self.nz)[r[:-1].ravel()], 0.0
            M[r[0]], N[r[0]] = u.M[d.in_rows], u.N[d.in_rows]
        for name in self.slow:
            if name in hits:
                M[self.held[name]], N[self.held[name]] = y.M[ix.yD[name]], y.N[ix.yD[name]]
        return _Affine(M, N), y

    def lifted(self) -> SampledSystem:
        """The steps of one hyperperiod composed; outputs read at its start."""
        Mt, Nt, y0 = np.eye(self.nz), np.zeros((self.nz, self.nw)), None
        for j in range(self.rates.hyper_steps):
            hits = {name for name, n in self.rates.steps.items() if j % n == 0}
            step, y = self.step(hits)
            y0 = y if y0 is None else y0
            Mt, Nt = step.M @ Mt, step.M @ Nt + step.N
        E = y0.rows(self.out_rows)
        x0 = self.initial_state(self.fm.x_init)
        return SampledSystem(Mt, Nt, E.M, E.N, self.rates.period, self.state_names(), x0)

    def state_names(self) -> list[str]:
        names = [self.fm.state_names[i] for i in self.keep]
        for d in self.delays:
            for j in range(d.length):
                for s in range(d.out_rows.size):
                    names.append(f"{d.leaf}.u[k-{j + 1}]" + (f"[{s}]" if d.out_rows.size > 1 else ""))
        for name in self.slow:
            names += [
                f"{name}.held{'' if self.ix.yD[name].size == 1 else f'[{s}]'}" for s in range(self.ix.yD[name].size)
            ]
        return names

    def initial_state(self, x_init: np.ndarray) -> np.ndarray:
        """The sampled state a simulation starts from: the flat one, registers at their delays' initial values."""
        z = np.zeros(self.nz)
        z[: self.keep.size] = x_init[self.keep]
        for d in self.delays:
            z[self.reg[d.leaf]] = d.initial
        return z


def sampled_system(fm, jacs, discrete: set[str], rates: Rates, delays: list[ExactDelay], out_rows) -> SampledSystem:
    """The exact sampled-data model of the flat model ``fm`` linearized (``jacs``), at the rates ``rates``."""
    return _Assembly(fm, jacs, discrete, rates, delays, out_rows).lifted()
