"""First-harmonic averaging of diagrams with a probing signal (generalized averaging, dynamic phasors).

Every signal and state is written ``v(t) = v0(t) + Re(v1(t) e^{j w t})``,
``w = 2 pi / T`` with ``T`` the period of the time-periodic blocks, ``v0``
real and ``v1`` complex and slowly varying (Sanders, Noworolski, Liu and
Verghese, IEEE Trans. Power Electron. 1991). Each leaf block gets the dynamics
of its two harmonics, computed from its own kernels by quadrature over one
period (``theta = 2 pi k / M``)::

    x0' = < f(t, x0 + Re(x1 e^{j theta}), u0 + Re(u1 e^{j theta})) >
    x1' = 2 < f(...) e^{-j theta} > - j w x1          (outputs likewise, no -j w term)

where time-periodic blocks (``Block.time_periodic``) are evaluated at
``t = theta / w`` and the others at the slow time ``t``. A delayed input of
``d`` seconds is ``Pade(d)`` on ``v0`` and ``e^{-j w d} Pade(d)`` on the
envelope ``v1``: the carrier's phase is exact and only the slow envelope is
approximated (``Pade(d)`` on the carrier itself would be evaluated at
``w d = 2 pi n``, far out of its range). The result is an ordinary real,
time-invariant system in ``(x0, Re x1, Im x1)``; its equilibrium is the
periodic orbit and its linearization the averaged model. No block class is
special-cased; a block may return an analytic surrogate from ``averaged()``,
which then replaces its kernels. The derivation for the paper's estimator is
in ``docs/linearization.md``.

``harmonics=H`` keeps harmonics ``1 .. H`` the same way
(``x_h' = 2 < f e^{-j h theta} > - j h w x_h``, delays ``e^{-j h w d} Pade(d)``),
for loops whose slow modes the first harmonic alone gets wrong.
"""

from __future__ import annotations

import math

import numpy as np

from blocks import Block

from ..errors import DiagramError
from .kernel import Kernel
from .leaf import DelayChannel, LeafModel, delay_channels, port_feedthrough, port_offsets

__all__ = [
    "QUADRATURE_POINTS",
    "check_harmonics",
    "common_period",
    "harmonic_leaf",
    "harmonic_name",
    "quadrature_points",
    "surrogate",
]

#: Samples per period of the quadrature. Exact for the first two Fourier
#: coefficients of polynomial kernels of degree < M - 1 in the harmonics.
QUADRATURE_POINTS = 16


def harmonic_name(name: str, k: int) -> str:
    """The name of harmonic coordinate ``k`` of signal ``name``: 0 the mean, ``2h - 1`` / ``2h`` Re / Im of harmonic ``h``.

    Examples
    --------
    >>> harmonic_name("q", 0), harmonic_name("q", 1), harmonic_name("u[2]", 2), harmonic_name("q", 3)
    ('q', 'q_re1', 'u_im1[2]', 'q_re2')
    """
    stem, br, idx = name.partition("[")
    suffix = "" if k == 0 else f"_{'im' if k % 2 == 0 else 're'}{(k + 1) // 2}"
    return f"{stem}{suffix}{br}{idx}"


def _coordinate_label(k: int) -> str:
    if k == 0:
        return "mean"
    h = (k + 1) // 2
    return f"{'Im' if k % 2 == 0 else 'Re'} harmonic {h}"


def check_harmonics(harmonics) -> int:
    """``harmonics`` as an int, or a ValueError saying what is valid."""
    if isinstance(harmonics, bool) or int(harmonics) != harmonics or harmonics < 1:
        raise ValueError(
            f"harmonics must be an integer >= 1 (the harmonics an averaged model keeps), got {harmonics!r}"
        )
    return int(harmonics)


def quadrature_points(harmonics: int) -> int:
    """Samples per period for a model of ``harmonics`` harmonics: ``QUADRATURE_POINTS`` per harmonic."""
    return QUADRATURE_POINTS * harmonics


def surrogate(path: str, block: Block) -> Block:
    """``block.averaged()`` if it returns a block (checked against ``block``'s structure), else ``block``."""
    sub = block.averaged()
    if sub is None:
        return block
    if not isinstance(sub, Block):
        raise DiagramError(f"block {path!r} ({block.kind}): averaged() must return a Block or None, got {sub!r}")
    same = (
        [(p.name, p.size) for p in sub.inputs] == [(p.name, p.size) for p in block.inputs]
        and [(p.name, p.size) for p in sub.outputs] == [(p.name, p.size) for p in block.outputs]
        and sub.n_states == block.n_states
        and sub.state_kind == block.state_kind
    )
    if not same:
        raise DiagramError(
            f"block {path!r} ({block.kind}): its averaged surrogate {sub!r} must have the same ports and state "
            f"size as {block!r}"
        )
    return sub


def common_period(kernels: dict[str, Kernel]) -> float | None:
    """The one period of the time-periodic kernels, None if there are none; an error if they disagree."""
    periods = {}
    for path, k in kernels.items():
        if not k.time_periodic:
            continue
        if k.period is None or not (k.period > 0 and math.isfinite(k.period)):
            raise DiagramError(
                f"block {path!r} ({k.block.kind}) is time_periodic but states no period (Block.period = "
                f"{k.period!r}); override `period` to return its period in seconds"
            )
        periods[path] = float(k.period)
    if not periods:
        return None
    T = next(iter(periods.values()))
    odd = {p: v for p, v in periods.items() if abs(v - T) > 1e-9 * T}
    if odd:
        listing = ", ".join(f"{p}: {v:g} s" for p, v in periods.items())
        raise DiagramError(f"time-periodic blocks with different periods ({listing}); averaging needs one period")
    return T


def _coordinates(V: np.ndarray, width: int, K: int) -> list[np.ndarray]:
    """``V`` cut into its ``K`` blocks of ``width``: the mean, then Re and Im of each harmonic."""
    return [V[k * width : (k + 1) * width] for k in range(K)]


class _HarmonicKernel:
    """``(Y, dX) = kernel(t, X, U)`` in harmonic coordinates, by quadrature of a block's kernel over one period.

    ``X = (x0, x1r, x1i, ..., xHr, xHi)`` blockwise, ``U`` likewise; harmonic
    ``h`` obeys ``xh' = 2 < f e^{-j h theta} > - j h w xh``.
    """

    def __init__(self, kernel: Kernel, omega: float, M: int, H: int = 1) -> None:
        self.kernel, self.omega, self.M, self.H = kernel, omega, M, H
        self.theta = 2.0 * np.pi * np.arange(M) / M
        self.cos = [np.cos(h * self.theta)[:, None] for h in range(1, H + 1)]
        self.sin = [np.sin(h * self.theta)[:, None] for h in range(1, H + 1)]
        # analysis rows: Re and Im of 2 < v e^{-j h theta} >
        self.ana = [(c[:, 0] * (2.0 / M), s[:, 0] * (-2.0 / M)) for c, s in zip(self.cos, self.sin)]

    def _samples(self, t, X, U, parts):
        """The kernel's outputs and derivatives along one period, and the state's coordinates."""
        k, M, H = self.kernel, self.M, self.H
        x, u = _coordinates(X, k.n_states, 2 * H + 1), _coordinates(U, k.width, 2 * H + 1)
        xs, us = x[0], u[0]  # (M, n), (M, W): the state and the inputs along one period
        for h in range(H):
            xs = xs + self.cos[h] * x[2 * h + 1] - self.sin[h] * x[2 * h + 2]
            us = us + self.cos[h] * u[2 * h + 1] - self.sin[h] * u[2 * h + 2]
        ys, fs = np.zeros((M, k.n_out)), np.zeros((M, k.n_states))
        T = 2.0 * np.pi / self.omega
        t0 = T * math.floor(t / T) if k.time_periodic else t
        for i in range(M):
            ti = t0 + self.theta[i] / self.omega if k.time_periodic else t
            if parts != "derivative":
                k.output(ti, xs[i], us[i], k.p, ys[i])
            if k.n_states and parts != "output":
                k.derivative(ti, xs[i], us[i], k.p, fs[i])
        return ys, fs, x

    def __call__(self, t, X, U, parts="both"):
        ys, fs, x = self._samples(t, X, U, parts)
        Y, F = [ys.mean(axis=0)], [fs.mean(axis=0)]
        for h, (c, s) in enumerate(self.ana):
            w, xr, xi = (h + 1) * self.omega, x[2 * h + 1], x[2 * h + 2]
            Y += [c @ ys, s @ ys]
            F += [c @ fs + w * xi, s @ fs - w * xr]
        return np.concatenate(Y), np.concatenate(F)

    def magnitudes(self, t, X, U) -> np.ndarray:
        """The sizes of the terms each coordinate of ``(dX, Y)`` sums, ``|samples|`` through ``|weights|``.

        The quadrature's sums cancel: a first harmonic of a constant is zero
        only up to ``eps`` times these, not times its own value, and the
        Jacobian's rounding test needs that scale.
        """
        ys, fs, x = self._samples(t, X, U, "both")
        ys, fs = np.abs(ys), np.abs(fs)
        Y, F = [ys.mean(axis=0)], [fs.mean(axis=0)]
        for h, (c, s) in enumerate(self.ana):
            w, xr, xi = (h + 1) * self.omega, np.abs(x[2 * h + 1]), np.abs(x[2 * h + 2])
            Y += [np.abs(c) @ ys, np.abs(s) @ ys]
            F += [np.abs(c) @ fs + w * xi, np.abs(s) @ fs + w * xr]
        return np.concatenate(F + Y)


def _delay_line(chans: list[DelayChannel], n_p: int, omega: float, H: int) -> tuple[np.ndarray, ...]:
    """``(Az, Bz, Cz, Dz, z_init)`` of the delay lines in harmonic coordinates, over ``n_p`` ports.

    The mean goes through ``Pade(d)``, the envelope of harmonic ``h`` through
    ``e^{-j h w d} Pade(d)``: the same Pade states per coordinate, their
    outputs' Re and Im mixed by the carrier's phase.
    """
    K = 2 * H + 1
    nd = len(chans)
    nz = sum(c.A.shape[0] for c in chans)
    Az = np.zeros((K * nz, K * nz))
    Bz = np.zeros((K * nz, K * n_p))
    Cz = np.zeros((K * nd, K * nz))
    Dz = np.zeros((K * nd, K * n_p))
    z_init = np.zeros(K * nz)
    o = 0
    for c, ch in enumerate(chans):
        q = ch.A.shape[0]
        zs = [slice(k * nz + o, k * nz + o + q) for k in range(K)]
        for k in range(K):
            Az[zs[k], zs[k]] = ch.A
            Bz[zs[k], k * n_p + ch.src] = ch.B[:, 0]
        z_init[zs[0]] = -np.linalg.solve(ch.A, ch.B[:, 0]) * ch.initial
        Cz[c, zs[0]] = ch.C[0]
        Dz[c, ch.src] = ch.D[0, 0]
        for h in range(1, H + 1):
            re, im = 2 * h - 1, 2 * h
            rot_c, rot_s = math.cos(h * omega * ch.delay), math.sin(h * omega * ch.delay)
            Cz[re * nd + c, zs[re]], Cz[re * nd + c, zs[im]] = rot_c * ch.C[0], rot_s * ch.C[0]
            Dz[re * nd + c, re * n_p + ch.src] = rot_c * ch.D[0, 0]
            Dz[re * nd + c, im * n_p + ch.src] = rot_s * ch.D[0, 0]
            Cz[im * nd + c, zs[im]], Cz[im * nd + c, zs[re]] = rot_c * ch.C[0], -rot_s * ch.C[0]
            Dz[im * nd + c, im * n_p + ch.src] = rot_c * ch.D[0, 0]
            Dz[im * nd + c, re * n_p + ch.src] = -rot_s * ch.D[0, 0]
        o += q
    return Az, Bz, Cz, Dz, z_init


def _feedthrough(block: Block, kernel: Kernel, chans: list[DelayChannel], n_p: int, K: int) -> np.ndarray:
    """The effective feedthrough over all coordinates: the declared one, and ports read through a Pade D term."""
    ft1 = port_feedthrough(block)
    if chans:
        reads = kernel.reads(n_p + np.arange(len(chans)))
        through = np.zeros(n_p, dtype=bool)
        through[[ch.src for ch in chans if ch.D[0, 0] != 0.0]] = True
        ft1[np.ix_(reads, through)] = True
    return np.tile(ft1, (K, K))  # harmonics mix through any nonlinearity


def _coordinate_names(ports, K: int) -> tuple[list[str], dict[tuple[str, int, int], int]]:
    """The scalar signal names of ``ports`` in every coordinate, and the index of ``(port, scalar, coordinate)``."""
    names, coord = [], {}
    for k in range(K):
        for pt in ports:
            for i in range(pt.size):
                coord[(pt.name, i, k)] = len(names)
                names.append(harmonic_name(pt.name if pt.size == 1 else f"{pt.name}[{i}]", k))
    return names, coord


def _kernel_input_labels(in_names: list[str], chans: list[DelayChannel], n_p: int, K: int) -> list[str]:
    """What each kernel-input entry is, for messages, in the kernel-u layout (mean ports, mean delayed, re ...)."""
    nd = len(chans)
    delay_labels = [f"{ch.label} ({_coordinate_label(k)})" for k in range(K) for ch in chans]
    labels = []
    for k in range(K):
        labels += [f"input {harmonic_name(n, k)}" for n in in_names[:n_p]]
        labels += delay_labels[k * nd : (k + 1) * nd]
    return labels


def harmonic_leaf(
    path: str, block: Block, kernel: Kernel, pade_order: int, omega: float, M: int, harmonics: int = 1
) -> LeafModel:
    """The averaged model of one leaf: coordinates (mean, Re and Im of each harmonic) of every port, state and delay line.

    With ``K = 2 harmonics + 1`` coordinates per scalar: model inputs
    ``U = (u0, u1r, u1i, u2r, ...)`` over the ports, kernel input likewise
    over ports then delayed copies, state ``(x0, x1r, x1i, ..., z0, z1r, ...)``
    with ``z`` the Pade states of the delayed copies (mean, then the
    envelopes' real and imaginary parts).
    """
    H = check_harmonics(harmonics)
    K = 2 * H + 1
    _, n_p = port_offsets(block)
    chans = delay_channels(block, pade_order)
    nd, W, n, n_out = len(chans), kernel.width, kernel.n_states, kernel.n_out
    Az, Bz, Cz, Dz, z_init = _delay_line(chans, n_p, omega, H)
    in_names, in_coord = _coordinate_names(block.inputs, K)
    out_names, out_coord = _coordinate_names(block.outputs, K)
    ks = list(kernel.state_names)
    zn = [s for ch in chans for s in ch.state_names(pade_order)]
    states = [harmonic_name(s, k) for k in range(K) for s in ks] + [harmonic_name(s, k) for k in range(K) for s in zn]
    return LeafModel(
        path=path,
        kind=block.kind,
        kernel=_HarmonicKernel(kernel, omega, M, H),
        nk=K * n,
        uk_width=K * W,
        port_pos=np.concatenate([k * W + np.arange(n_p) for k in range(K)]),
        delay_pos=np.concatenate([k * W + n_p + np.arange(nd) for k in range(K)]),
        Az=Az,
        Bz=Bz,
        Cz=Cz,
        Dz=Dz,
        in_names=in_names,
        out_names=out_names,
        state_names=states,
        x_init=np.concatenate([kernel.x0, np.zeros((K - 1) * n), z_init]),
        linear=kernel.linear and not kernel.time_periodic,
        feedthrough=_feedthrough(block, kernel, chans, n_p, K),
        in_coord=in_coord,
        out_coord=out_coord,
        input_labels=_kernel_input_labels(in_names, chans, n_p, K),
        state_labels=[f"state {harmonic_name(s, k)}" for k in range(K) for s in ks],
        col_groups=np.concatenate([np.tile(np.arange(n), K), n + np.tile(np.arange(W), K)]),
        row_groups=np.concatenate([np.tile(np.arange(n), K), n + np.tile(np.arange(n_out), K)]),
    )
