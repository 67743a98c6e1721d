"""The flat model of the bridge: leaf models wired by the diagram's feeds.

It evaluates the whole diagram at one instant (outputs in feedthrough order,
then derivatives), assembles the exact linearization from the leaf Jacobians
(``u = G y + H w``, ``y = C x + D u``), and finds equilibria. It is the
bridge's own arithmetic; ``systems.bridge`` turns the same leaf models into
python-control systems and ``control.interconnect``.
"""

from __future__ import annotations

import functools
import re
import warnings

import numpy as np
import scipy.linalg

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
        index = {name: i for i, (name, _) in enumerate(flat.leaves)}
        self.index = index
        blocks = dict(flat.leaves)
        self.src = -np.ones(nu, dtype=np.intp)  # input -> signal feeding it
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
                    for k in range(harmonics):
                        dst = self.u_off[i] + m.in_coord[(pt.name, s, k)]
                        self.src[dst] = self.y_off[j] + self.models[j].out_coord[(feed[1], s, k)]
        if unconnected:
            names = flat.input_names(unconnected)
            raise DiagramError(
                f"{len(names)} unconnected input(s): {', '.join(names)}; connect each to an output "
                "(a Constant for a fixed value) or expose it as an input of the diagram"
            )
        self.in_names, in_cols = [], []
        for name, targets in flat.top_inputs.items():
            size = blocks[targets[0][0]].input_port(targets[0][1]).size if targets else 1
            for s in range(size):
                self.in_names.append(name if size == 1 else f"{name}[{s}]")
                rows = []
                for leaf, port in targets:
                    i = index[leaf]
                    rows.append(self.u_off[i] + self.models[i].in_coord[(port, s, 0)])
                in_cols.append(rows)
        self.H = np.zeros((nu, len(self.in_names)))
        for c, rows in enumerate(in_cols):
            self.H[rows, c] = 1.0
        self.out_names, self.out_rows = [], []
        for name, (leaf, port) in flat.top_outputs.items():
            names, rows = self.signal_rows(f"{leaf}.{port}", name)
            self.out_names += names
            self.out_rows += rows
        self.order = self._order(blocks)
        self.state_names = [f"{m.path}.{s}" for m in self.models for s in m.state_names]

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

    def _order(self, blocks) -> list[int]:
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

    def assemble(self, jacs, out_rows=None) -> tuple[np.ndarray, ...]:
        """The closed interconnection of the leaf Jacobians: ``(A, B, C, D)`` from exposed inputs to ``out_rows``."""
        from scipy.linalg import block_diag

        A = block_diag(*[j[0] for j in jacs]) if jacs else np.zeros((0, 0))
        B = _bdiag([j[1] for j in jacs], self.n_x, self.n_u)
        C = _bdiag([j[2] for j in jacs], self.n_y, self.n_x)
        D = _bdiag([j[3] for j in jacs], self.n_y, self.n_u)
        G = np.zeros((self.n_u, self.n_y))
        fed = np.flatnonzero(self.src >= 0)
        G[fed, self.src[fed]] = 1.0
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

    # -- equilibria ----------------------------------------------------------------------------
    def conserved(self, jacs) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """Per leaf, the linear combinations of its own states that nothing can change.

        Left null vectors ``c`` of ``[A_leaf, B_leaf]``: ``c' x_leaf`` has zero
        derivative whatever the inputs (the moving integral of a WZOH against
        its Pade line, an estimator held before its start time). An
        equilibrium reached from the initial state keeps their initial values.
        Returns ``(leaf index, N, Q)``: orthonormal bases of the conserved
        combinations and of their complement.
        """
        out = []
        for i, (A, B, _, _) in enumerate(jacs):
            if not A.size:
                continue
            M = np.hstack([A, B])
            scale = np.abs(M).max()
            if scale == 0.0:
                out.append((i, np.eye(A.shape[0]), np.zeros((A.shape[0], 0))))
                continue
            U_, s, _ = np.linalg.svd(M / scale)
            s_full = np.zeros(A.shape[0])
            s_full[: s.size] = s
            null = s_full < 1e-9
            if null.any():
                out.append((i, U_[:, null], U_[:, ~null]))
        return out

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
            out[self.x_off[i] : self.x_off[i] + m.nk] = sizes(t, x[: m.nk], m._uk(x, u))[: m.nk]
        return out

    @functools.cached_property
    def _state_groups(self) -> np.ndarray:
        stems = [re.sub(r"_(re|im)\d+(?=\[|$)", "", name) for name in self.state_names]
        return np.unique(stems, return_inverse=True)[1]

    def equilibrium(
        self, t: float, X_init: np.ndarray, w: np.ndarray, guess: np.ndarray | None = None, max_iter: int = 60
    ) -> np.ndarray:
        """The equilibrium reached from ``X_init``: ``dX = 0`` with the conserved combinations kept.

        Damped Newton on the exact assembled Jacobian, rows and columns
        equilibrated (the states span 1e-6 to 1e2), started from ``guess``
        (``X_init`` by default); the conserved combinations take their values
        at ``X_init``.
        """
        X = np.array(X_init, dtype=float)
        sig, U, dX = self.evaluate(t, X, w)
        cons = self.conserved(self.leaf_jacobians(t, X, U))
        if guess is not None:
            X = np.array(guess, dtype=float)
            sig, U, dX = self.evaluate(t, X, w)
        # dX = 0 has one redundant row per conserved combination c (c' dX_leaf = 0 identically): the row
        # where c weighs most becomes the conservation law c' (X - X_init) = 0, the others stay as they are
        pivots = []  # (row, leaf indices, c)
        for i, N, _ in cons:
            idx = np.arange(self.x_off[i], self.x_off[i] + self.models[i].n_states)
            taken: set[int] = set()
            for c in N.T:
                order = [int(k) for k in np.argsort(-np.abs(c)) if int(k) not in taken]
                taken.add(order[0])
                pivots.append((idx[order[0]], idx, c))
        conserved_rows = {row for row, _, _ in pivots}

        def residual(X, dX):
            r = dX.copy()
            for row, idx, c in pivots:
                r[row] = c @ (X[idx] - X_init[idx])
            return r

        def jac(X, U):
            J = self.assemble(self.leaf_jacobians(t, X, U), out_rows=[])[0]
            for row, idx, c in pivots:
                J[row] = 0.0
                J[row, idx] = c
            return J

        relative = self.relative_residual
        singular = [0, 0]  # Newton matrices scipy found ill-conditioned, and all of them

        def newton(X, U, r, sub, iterations):
            """Damped Newton on the states ``sub`` (their rows and columns), the others held."""
            current, J = False, None
            for _ in range(iterations):
                J, current = jac(X, U), True
                rel = relative(t, J, X, U, r)[sub]
                if not rel.size or rel.max() < 1e-13:
                    break
                Jsub = J[np.ix_(sub, sub)]
                cs = np.abs(Jsub).max(axis=0)
                cs[cs == 0] = 1.0
                rs = np.abs(Jsub / cs).max(axis=1)
                rs[rs == 0] = 1.0
                Js = Jsub / cs / rs[:, None]
                lu = _lu_or_none(Js, singular)
                step = scipy.linalg.lu_solve(lu, r[sub] / rs) if lu is not None else None  # scaled: moves step / cs
                if step is not None and np.all(np.isfinite(step)):
                    solve = functools.partial(scipy.linalg.lu_solve, lu)
                else:  # other free directions (an integrator nothing pins): least squares
                    solve = functools.partial(np.dot, np.linalg.pinv(Js, rcond=1e-13))
                    step = solve(r[sub] / rs)
                size = np.linalg.norm(step)
                # a trust region: no state that starts away from zero moves by more than half its initial
                # size in one step (far from the solution 1 / yv_hat and the projection make long steps wild)
                ref = np.abs(X_init[sub])
                move = np.abs(step / cs)
                limited = (ref > 0) & (move > 0.5 * ref)
                lam = min(1.0, float(np.min(0.5 * ref[limited] / move[limited]))) if limited.any() else 1.0
                lam = max(lam, 1e-3)
                accepted = False
                # damped Newton with the natural monotonicity test (Deuflhard): affine invariant,
                # so the rows' units do not matter
                while lam >= 1e-6:
                    Xn = X.copy()
                    Xn[sub] -= lam * step / cs
                    _, U_n, dX_n = self.evaluate(t, Xn, w)
                    rn = residual(Xn, dX_n)
                    if np.all(np.isfinite(rn)) and np.linalg.norm(solve(rn[sub] / rs)) <= (1.0 - lam / 4.0) * size:
                        accepted = True
                        break
                    # near the solution the natural test weighs rounding that J^-1 amplifies (an increment of
                    # 1e-13 that solves to 1e-16 can fail it): there the relative residual itself decides
                    if (
                        rel.max() < 1e-6
                        and np.all(np.isfinite(rn))
                        and relative(t, J, Xn, U_n, rn)[sub].max() < 0.25 * rel.max()
                    ):
                        accepted = True
                        break
                    lam /= 2.0
                if not accepted:
                    break
                X, U, r, current = Xn, U_n, rn, False
            return X, U, r, (J if current else None)

        r = residual(X, dX)
        X, U, r, J = newton(X, U, r, np.arange(self.n_x), max_iter)
        worst_rows = relative(t, J if J is not None else jac(X, U), X, U, r)
        worst = worst_rows.max() if worst_rows.size else 0.0
        if not worst <= 1e-8:
            k = int(np.argmax(worst_rows))
            what = self.state_names[k] + (" (a conserved combination)" if k in conserved_rows else "")
            hint = ""
            if singular[0]:
                hint = (
                    f"; the Newton matrix was singular or ill-conditioned at {singular[0]} of {singular[1]} steps "
                    "(an equilibrium that is not isolated, or none: an integrator of a nonzero input?)"
                )
            err = LinearizationError(
                f"no equilibrium found near the initial state: relative residual {worst:.3g} in {what}{hint}; "
                "pass the operating point x= explicitly"
            )
            err.x = X  # the best point found, for a caller who judges the residual acceptable
            raise err
        return X


def _lu_or_none(M: np.ndarray, singular: list[int]):
    """``scipy.linalg.lu_factor(M)``, or None where it fails; ill-conditioned or failed ones are counted.

    scipy's ``LinAlgWarning`` would reach the user once per Newton step; the
    count goes into the error instead, where it explains a failure.
    """
    singular[1] += 1
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", scipy.linalg.LinAlgWarning)
        try:
            lu = scipy.linalg.lu_factor(M)
        except (np.linalg.LinAlgError, ValueError):
            lu = None
    if lu is None or any(issubclass(w.category, scipy.linalg.LinAlgWarning) for w in caught):
        singular[0] += 1
    return lu


def _bdiag(mats, n_rows, n_cols):
    out = np.zeros((n_rows, n_cols))
    r = c = 0
    for M in mats:
        out[r : r + M.shape[0], c : c + M.shape[1]] = M
        r, c = r + M.shape[0], c + M.shape[1]
    return out
