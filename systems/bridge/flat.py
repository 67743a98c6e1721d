"""The flat model of the bridge: leaf models wired by the diagram's feeds.

It evaluates the whole diagram at one instant (outputs in feedthrough order,
then derivatives) and assembles the exact linearization from the leaf
Jacobians (``u = G y + H w``, ``y = C x + D u``); its equilibria are
``systems.bridge.equilibrium``'s. It is the bridge's own arithmetic;
``systems.bridge.export`` turns the same leaf models into python-control
systems and ``control.interconnect``.
"""

from __future__ import annotations

import copy
import functools
import re

import numpy as np

from ..diagram import Diagram
from ..errors import DiagramError
from ..schedule import flatten, topological_order
from .errors import LinearizationError
from .jacobian import group_max
from .leaf import LeafModel


class FlatModel:
    """Leaf models in ``flatten`` order with the index maps of their signals.

    Parameters
    ----------
    diagram : Diagram
    models : dict leaf path -> LeafModel
    harmonics : int
        Coordinates per scalar signal: 1 (plain) or 2 H + 1 (mean, then Re and Im of harmonics 1 .. H).
        Exposed inputs and outputs are the mean coordinate.
    """

    def __init__(self, diagram: Diagram, models: dict[str, LeafModel], harmonics: int = 1, flat=None) -> None:
        flat = flatten(diagram) if flat is None else flat  # a Schedule's ``flat`` is the same
        self.flat = flat
        self.models = [models[name] for name, _ in flat.leaves]
        self.harmonics = harmonics
        self.x_off, self.y_off, self.u_off = [], [], []
        nx = ny = nu = 0
        for m in self.models:
            self.x_off.append(nx)
            self.y_off.append(ny)
            self.u_off.append(nu)
            nx, ny, nu = nx + m.n_states, ny + m.n_out, nu + m.n_in
        self.n_x, self.n_y, self.n_u = nx, ny, nu
        self.index = {name: i for i, (name, _) in enumerate(flat.leaves)}
        self.src = self._feeds()
        self.in_names, self.H = self._exposed_inputs()
        self.out_names, self.out_rows = [], []
        for name, (leaf, port) in flat.top_outputs.items():
            names, rows = self.signal_rows(f"{leaf}.{port}", name)
            self.out_names += names
            self.out_rows += rows
        self.order = self._order()
        self.state_names = [f"{m.path}.{s}" for m in self.models for s in m.state_names]

    def _feeds(self) -> np.ndarray:
        """The signal feeding each leaf input (-1: an exposed input), every coordinate; unconnected ones refused."""
        flat, index = self.flat, self.index
        src = -np.ones(self.n_u, dtype=np.intp)
        exposed_targets = {t for targets in flat.top_inputs.values() for t in targets}
        unconnected = []
        for name, blk in flat.leaves:
            i = index[name]
            m = self.models[i]
            for pt in blk.inputs:
                feed = flat.feeds.get((name, pt.name))
                if feed is None:
                    if (name, pt.name) not in exposed_targets:
                        unconnected.append((name, pt.name))
                    continue
                j = index[feed[0]]
                for s in range(pt.size):
                    for k in range(self.harmonics):
                        dst = self.u_off[i] + m.in_coord[(pt.name, s, k)]
                        src[dst] = self.y_off[j] + self.models[j].out_coord[(feed[1], s, k)]
        if unconnected:
            names = flat.input_names(unconnected)
            raise DiagramError(
                f"{len(names)} unconnected input(s): {', '.join(names)}; connect each to an output "
                "(a Constant for a fixed value) or expose it as an input of the diagram"
            )
        return src

    def _exposed_inputs(self) -> tuple[list[str], np.ndarray]:
        """The exposed inputs' scalar names and ``H``, which routes them to the leaf inputs (mean coordinate)."""
        blocks = dict(self.flat.leaves)
        in_names, in_cols = [], []
        for name, targets in self.flat.top_inputs.items():
            size = blocks[targets[0][0]].input_port(targets[0][1]).size if targets else 1
            for s in range(size):
                in_names.append(name if size == 1 else f"{name}[{s}]")
                rows = []
                for leaf, port in targets:
                    i = self.index[leaf]
                    rows.append(self.u_off[i] + self.models[i].in_coord[(port, s, 0)])
                in_cols.append(rows)
        H = np.zeros((self.n_u, len(in_names)))
        for c, rows in enumerate(in_cols):
            H[rows, c] = 1.0
        return in_names, H

    def cut(self, leaf_port: str, label: str, harmonics: bool = True) -> FlatModel:
        """A copy with the loop opened at signal ``"leaf.port"``: its consumers fed by a new exposed input ``label``.

        The signal's mean coordinate stops feeding, and with ``harmonics`` (an
        averaged model) its harmonics too, as when the wire is broken; without,
        they stay connected, so that closing the cut again gives the averaged
        closed loop. The new input drives the consumers' mean coordinate, and
        the copy outputs the signal itself (its mean), so the transfer from the
        one to the other is the loop's.
        """
        names, rows = self.signal_rows(leaf_port, label)
        leaf, _, port = leaf_port.rpartition(".")
        i = self.index[leaf]
        coord = self.models[i].out_coord
        kept = range(self.harmonics) if harmonics else range(1)
        own = [self.y_off[i] + coord[(port, s, k)] for s in range(len(names)) for k in kept]
        new = copy.copy(self)
        new.src = self.src.copy()
        cols = np.zeros((self.n_u, len(names)))
        for j, r in enumerate(rows):
            cols[self.src == r, j] = 1.0
        new.src[np.isin(self.src, own)] = -1
        new.H = np.hstack([self.H, cols])
        new.in_names = [*self.in_names, *names]
        new.out_names, new.out_rows = list(names), list(rows)
        return new

    @property
    def x_init(self) -> np.ndarray:
        """The state a simulation starts from: each leaf's ``x_init``, in order."""
        return np.concatenate([m.x_init for m in self.models]) if self.models else np.zeros(0)

    # -- structure -------------------------------------------------------------------------
    def signal_rows(self, leaf_port: str, label: str) -> tuple[list[str], list[int]]:
        """Names and signal indices (mean coordinate) of leaf output ``"leaf.port"``, labelled ``label``."""
        leaf, _, port = leaf_port.rpartition(".")
        i = self.index[leaf]
        blk = self.flat.leaves[i][1]
        size = blk.output_port(port).size
        names = [label if size == 1 else f"{label}[{s}]" for s in range(size)]
        rows = [self.y_off[i] + self.models[i].out_coord[(port, s, 0)] for s in range(size)]
        return names, rows

    def _order(self) -> list[int]:
        """Leaves in an order where every effective feedthrough input is computed first."""
        n = len(self.models)
        owner = np.repeat(np.arange(n), [m.n_out for m in self.models]) if self.n_y else np.zeros(0, int)
        deps: list[set[int]] = [set() for _ in range(n)]
        for i, m in enumerate(self.models):
            through = m.feedthrough.any(axis=0)
            for c in np.flatnonzero(through):
                s = self.src[self.u_off[i] + c]
                if s >= 0:
                    deps[i].add(int(owner[s]))
        order = topological_order(deps)
        if len(order) < n:
            stuck = [f"{self.models[i].path} ({self.models[i].kind})" for i in range(n) if i not in order]
            raise DiagramError(
                "algebraic loop in the python-control model through " + ", ".join(stuck) + ": a Pade "
                "approximant feeds its input through (D != 0), so a loop closed only through Delay blocks "
                "becomes algebraic; add dynamics to the loop"
            )
        return order

    # -- evaluation --------------------------------------------------------------------------
    def _xs(self, X, i):
        return X[self.x_off[i] : self.x_off[i] + self.models[i].n_states]

    def _gather(self, i, sig, w):
        m = self.models[i]
        s = slice(self.u_off[i], self.u_off[i] + m.n_in)
        src = self.src[s]
        u = self.H[s] @ w if self.H.size else np.zeros(m.n_in)
        fed = src >= 0
        u[fed] = sig[src[fed]]
        return u

    def evaluate(self, t: float, X: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(signals, inputs, dX)`` at ``(t, X)`` with exposed inputs ``w``."""
        sig = np.zeros(self.n_y)
        for i in self.order:
            m = self.models[i]
            u = self._gather(i, sig, w)
            sig[self.y_off[i] : self.y_off[i] + m.n_out] = m.output(t, self._xs(X, i), u)
        U = np.zeros(self.n_u)
        dX = np.zeros(self.n_x)
        for i, m in enumerate(self.models):
            u = self._gather(i, sig, w)
            U[self.u_off[i] : self.u_off[i] + m.n_in] = u
            dX[self.x_off[i] : self.x_off[i] + m.n_states] = m.derivative(t, self._xs(X, i), u)
        return sig, U, dX

    def leaf_jacobians(self, t: float, X: np.ndarray, U: np.ndarray) -> list[tuple[np.ndarray, ...]]:
        return [
            m.jacobian(t, self._xs(X, i), U[self.u_off[i] : self.u_off[i] + m.n_in]) for i, m in enumerate(self.models)
        ]

    def stacked(self, jacs) -> tuple[np.ndarray, ...]:
        """The leaf Jacobians side by side, ``(A, B, C, D)`` block diagonal, and the feeds ``G`` (``u = G y + H w``)."""
        from scipy.linalg import block_diag

        A = block_diag(*[j[0] for j in jacs]) if jacs else np.zeros((0, 0))
        B = _bdiag([j[1] for j in jacs], self.n_x, self.n_u)
        C = _bdiag([j[2] for j in jacs], self.n_y, self.n_x)
        D = _bdiag([j[3] for j in jacs], self.n_y, self.n_u)
        G = np.zeros((self.n_u, self.n_y))
        fed = np.flatnonzero(self.src >= 0)
        G[fed, self.src[fed]] = 1.0
        return A, B, C, D, G

    def assemble(self, jacs, out_rows=None) -> tuple[np.ndarray, ...]:
        """The closed interconnection of the leaf Jacobians: ``(A, B, C, D)`` from exposed inputs to ``out_rows``."""
        A, B, C, D, G = self.stacked(jacs)
        M = np.eye(self.n_y) - D @ G
        try:
            Minv_C = np.linalg.solve(M, C)
            Minv_DH = np.linalg.solve(M, D @ self.H)
        except np.linalg.LinAlgError:
            raise LinearizationError(
                "the linearized interconnection has an algebraic loop (I - D G singular)"
            ) from None
        rows = self.out_rows if out_rows is None else out_rows
        E = np.zeros((len(rows), self.n_y))
        E[np.arange(len(rows)), rows] = 1.0
        Acl = A + B @ G @ Minv_C
        Bcl = B @ (G @ Minv_DH + self.H)
        Ccl = E @ Minv_C
        Dcl = E @ Minv_DH
        return Acl, Bcl, Ccl, Dcl

    # -- residuals ------------------------------------------------------------------------------
    def relative_residual(self, t: float, J: np.ndarray, X: np.ndarray, U: np.ndarray, r: np.ndarray) -> np.ndarray:
        """``|r|`` row by row against the size of the terms that cancel in it.

        That is ``|J| |X|``, or where a quadrature sums the derivative (a
        harmonic model) the size of its samples, if larger: the rounding of
        those sums is the floor no Newton step gets below. The harmonic
        coordinates of one state (``x``, ``x_re1``, ``x_im1``) are sums of the
        same samples: each row is judged against the largest terms of its
        group, as the rounding of each is.
        """
        scale = np.maximum(np.abs(J) @ np.abs(X), self.term_sizes(t, X, U))
        scale = group_max(scale, self._state_groups) + 1e-12 * (scale.max() if scale.size else 0.0) + 1e-300
        return np.abs(r) / scale

    def term_sizes(self, t: float, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Per state, the size of the samples a quadrature sums into its derivative (0 where none does)."""
        out = np.zeros(self.n_x)
        for i, m in enumerate(self.models):
            sizes = getattr(m.kernel, "magnitudes", None)
            if sizes is None or not m.nk:
                continue
            x, u = self._xs(X, i), U[self.u_off[i] : self.u_off[i] + m.n_in]
            out[self.x_off[i] : self.x_off[i] + m.nk] = sizes(t, x[: m.nk], m.kernel_input(x, u))[: m.nk]
        return out

    @functools.cached_property
    def _state_groups(self) -> np.ndarray:
        stems = [re.sub(r"_(re|im)\d+(?=\[|$)", "", name) for name in self.state_names]
        return np.unique(stems, return_inverse=True)[1]


def _bdiag(mats, n_rows, n_cols):
    out = np.zeros((n_rows, n_cols))
    r = c = 0
    for M in mats:
        out[r : r + M.shape[0], c : c + M.shape[1]] = M
        r, c = r + M.shape[0], c + M.shape[1]
    return out
