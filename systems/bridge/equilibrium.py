"""The equilibrium reached from the initial state: ``dX = 0`` with the conserved combinations kept.

Some linear combinations of a leaf's states cannot change whatever its inputs
(the moving integral of a WZOH against its Pade line, an estimator held before
its start time); an equilibrium reached from the initial state keeps their
initial values, and without them it is not unique. The search is damped
Newton on the exact assembled Jacobian, rows and columns equilibrated (the
states span 1e-6 to 1e2), with Deuflhard's natural monotonicity test and a
trust region. ``docs/linearization.md``, "Equilibria".
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .errors import LinearizationError
from .flat import FlatModel

__all__ = ["Conservation", "conserved_combinations", "find_equilibrium"]


def conserved_combinations(jacs) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Per leaf, the linear combinations of its own states that nothing can change.

    Left null vectors ``c`` of ``[A_leaf, B_leaf]`` (``jacs``: the leaf
    Jacobians ``(A, B, C, D)``): ``c' x_leaf`` has zero derivative whatever
    the inputs. Returns ``(leaf index, N, Q)``: orthonormal bases of the
    conserved combinations and of their complement.

    Examples
    --------
    >>> A, B = np.array([[0.0, 0.0], [0.0, -1.0]]), np.array([[0.0], [1.0]])
    >>> [(i, N.ravel().tolist()) for i, N, _ in conserved_combinations([(A, B, None, None)])]
    [(0, [1.0, 0.0])]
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


@dataclass
class Conservation:
    """The conservation laws ``c' (X - X_init) = 0`` that replace the redundant rows of ``dX = 0``.

    ``dX = 0`` has one redundant row per conserved combination ``c``
    (``c' dX_leaf = 0`` identically): the row where ``c`` weighs most becomes
    its conservation law, the others stay as they are. ``pivots`` holds
    ``(row, the leaf's state indices, c)``.
    """

    X_init: np.ndarray
    pivots: list[tuple[int, np.ndarray, np.ndarray]]

    @classmethod
    def of(cls, fm: FlatModel, jacs, X_init: np.ndarray) -> Conservation:
        """The laws of the conserved combinations of ``fm``'s leaves (Jacobians ``jacs``) at ``X_init``."""
        pivots = []
        for i, N, _ in conserved_combinations(jacs):
            idx = np.arange(fm.x_off[i], fm.x_off[i] + fm.models[i].n_states)
            taken: set[int] = set()
            for c in N.T:
                order = [int(k) for k in np.argsort(-np.abs(c)) if int(k) not in taken]
                taken.add(order[0])
                pivots.append((idx[order[0]], idx, c))
        return cls(X_init, pivots)

    @property
    def rows(self) -> set[int]:
        """The rows of ``dX = 0`` replaced by a conservation law."""
        return {row for row, _, _ in self.pivots}

    def residual(self, X: np.ndarray, dX: np.ndarray) -> np.ndarray:
        """``dX`` with each pivot row replaced by its law's residual ``c' (X - X_init)``."""
        r = dX.copy()
        for row, idx, c in self.pivots:
            r[row] = c @ (X[idx] - self.X_init[idx])
        return r

    def jacobian(self, J: np.ndarray) -> np.ndarray:
        """The Jacobian ``J`` of ``dX`` made that of :meth:`residual` (in place)."""
        for row, idx, c in self.pivots:
            J[row] = 0.0
            J[row, idx] = c
        return J


def _equilibrated(J: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Js, cs, rs)``: ``J`` with its columns, then its rows, scaled to a largest entry of 1."""
    cs = np.abs(J).max(axis=0)
    cs[cs == 0] = 1.0
    rs = np.abs(J / cs).max(axis=1)
    rs[rs == 0] = 1.0
    return J / cs / rs[:, None], cs, rs


class _Newton:
    """Damped Newton on ``laws.residual(X, dX(X)) = 0`` for a flat model at time ``t``, inputs ``w``."""

    def __init__(self, fm: FlatModel, t: float, w: np.ndarray, laws: Conservation) -> None:
        self.fm, self.t, self.w, self.laws = fm, t, w, laws
        self.singular = self.factored = 0  # Newton matrices scipy found ill-conditioned, and all of them

    def jacobian(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        return self.laws.jacobian(self.fm.assemble(self.fm.leaf_jacobians(self.t, X, U), out_rows=[])[0])

    def relative(self, J: np.ndarray, X: np.ndarray, U: np.ndarray, r: np.ndarray) -> np.ndarray:
        return self.fm.relative_residual(self.t, J, X, U, r)

    def _factor(self, M: np.ndarray):
        """``scipy.linalg.lu_factor(M)``, or None where it fails; ill-conditioned or failed ones are counted.

        scipy's ``LinAlgWarning`` would reach the user once per Newton step; the
        count goes into the error instead, where it explains a failure.
        """
        self.factored += 1
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", scipy.linalg.LinAlgWarning)
            try:
                lu = scipy.linalg.lu_factor(M)
            except (np.linalg.LinAlgError, ValueError):
                lu = None
        if lu is None or any(issubclass(w.category, scipy.linalg.LinAlgWarning) for w in caught):
            self.singular += 1
        return lu

    def direction(self, Js: np.ndarray, rhs: np.ndarray):
        """``(step, solve)``: the scaled Newton step ``Js^-1 rhs`` and the solver that gave it.

        Where ``Js`` is singular (an integrator nothing pins leaves free
        directions), least squares.
        """
        lu = self._factor(Js)
        step = scipy.linalg.lu_solve(lu, rhs) if lu is not None else None
        if step is not None and np.all(np.isfinite(step)):
            return step, functools.partial(scipy.linalg.lu_solve, lu)
        solve = functools.partial(np.dot, np.linalg.pinv(Js, rcond=1e-13))
        return solve(rhs), solve

    def trust(self, move: np.ndarray) -> float:
        """The damping at which no state that starts away from zero moves by more than half its initial size.

        Far from the solution ``1 / yv_hat`` and the projection make long steps wild.
        """
        ref = np.abs(self.laws.X_init)
        limited = (ref > 0) & (move > 0.5 * ref)
        lam = min(1.0, float(np.min(0.5 * ref[limited] / move[limited]))) if limited.any() else 1.0
        return max(lam, 1e-3)

    def damped(self, X, J, rel_max, step, solve, cs, rs, lam):
        """The first of ``X - lam step / cs``, ``lam`` halved down to 1e-6, that passes; None if none does.

        The natural monotonicity test (Deuflhard: affine invariant, so the
        rows' units do not matter) asks ``|Js^-1 r_new| <= (1 - lam / 4) |step|``.
        Near the solution it weighs rounding that ``J^-1`` amplifies (an
        increment of 1e-13 that solves to 1e-16 can fail it): there the
        relative residual itself decides.
        """
        size = np.linalg.norm(step)
        while lam >= 1e-6:
            Xn = X - lam * step / cs
            _, U_n, dX_n = self.fm.evaluate(self.t, Xn, self.w)
            rn = self.laws.residual(Xn, dX_n)
            finite = np.all(np.isfinite(rn))
            if finite and np.linalg.norm(solve(rn / rs)) <= (1.0 - lam / 4.0) * size:
                return Xn, U_n, rn
            if rel_max < 1e-6 and finite and self.relative(J, Xn, U_n, rn).max() < 0.25 * rel_max:
                return Xn, U_n, rn
            lam /= 2.0
        return None

    def solve(self, X, U, r, iterations: int):
        """``(X, U, r, J)`` after at most ``iterations`` steps; ``J`` the Jacobian at ``X`` if it was computed there."""
        current, J = False, None
        for _ in range(iterations):
            J, current = self.jacobian(X, U), True
            rel = self.relative(J, X, U, r)
            if not rel.size or rel.max() < 1e-13:
                break
            Js, cs, rs = _equilibrated(J)
            step, solve = self.direction(Js, r / rs)  # scaled: moves the states by step / cs
            lam = self.trust(np.abs(step / cs))
            accepted = self.damped(X, J, rel.max(), step, solve, cs, rs, lam)
            if accepted is None:
                break
            (X, U, r), current = accepted, False
        return X, U, r, (J if current else None)


def find_equilibrium(
    fm: FlatModel, t: float, X_init: np.ndarray, w: np.ndarray, guess: np.ndarray | None = None, max_iter: int = 60
) -> np.ndarray:
    """The equilibrium of ``fm`` reached from ``X_init`` at time ``t``, inputs ``w``, conserved combinations kept.

    Started from ``guess`` (``X_init`` by default); the conserved combinations
    take their values at ``X_init``. Raises ``LinearizationError`` naming the
    state with the worst relative residual when none is found (its ``x``
    attribute: the best point found).

    Examples
    --------
    >>> from blocks import Constant, LowPass
    >>> from systems import Diagram
    >>> from systems.bridge.model import build_models
    >>> d = Diagram()
    >>> _ = d.add("c", Constant(3.0)); _ = d.add("f", LowPass(5.0))
    >>> d.connect("c.y", "f.u")
    >>> fm = build_models(d, pade_order=5, averaged=False, params=None).flat
    >>> find_equilibrium(fm, 0.0, fm.x_init, np.zeros(0)).round(12).tolist()
    [3.0]
    """
    X = np.array(X_init, dtype=float)
    _, U, dX = fm.evaluate(t, X, w)
    laws = Conservation.of(fm, fm.leaf_jacobians(t, X, U), X_init)
    if guess is not None:
        X = np.array(guess, dtype=float)
        _, U, dX = fm.evaluate(t, X, w)
    newton = _Newton(fm, t, w, laws)
    X, U, r, J = newton.solve(X, U, laws.residual(X, dX), max_iter)
    worst_rows = newton.relative(J if J is not None else newton.jacobian(X, U), X, U, r)
    worst = worst_rows.max() if worst_rows.size else 0.0
    if not worst <= 1e-8:
        k = int(np.argmax(worst_rows))
        what = fm.state_names[k] + (" (a conserved combination)" if k in laws.rows else "")
        hint = ""
        if newton.singular:
            hint = (
                f"; the Newton matrix was singular or ill-conditioned at {newton.singular} of {newton.factored} "
                "steps (an equilibrium that is not isolated, or none: an integrator of a nonzero input?)"
            )
        err = LinearizationError(
            f"no equilibrium found near the initial state: relative residual {worst:.3g} in {what}{hint}; "
            "pass the operating point x= explicitly"
        )
        err.x = X  # the best point found, for a caller who judges the residual acceptable
        raise err
    return X
