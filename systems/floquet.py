"""Floquet multipliers: the exact stability of a periodic orbit of the discretized diagram.

A loop driven by a periodic signal (the probing, of period ``eps``) settles on
a periodic orbit. Its stability is that of the monodromy: the Jacobian of the
map that advances the whole discretized diagram (continuous and discrete
states, held outputs, every delay line's past) over one period. Averaged
models approximate it; this computes it, from the engine itself.

The map has as many states as the delay lines hold samples (thousands), so
the monodromy is never formed: its leading eigenvalues come from ARPACK
(``scipy.sparse.linalg.eigs``) on Jacobian-vector products, each a central
difference of two runs of one period from the orbit. The multipliers ``mu``
are those of the numerical method at step ``dt`` (the engine's own
discretization), which tend to the continuous system's as ``dt -> 0``; the
exponents ``log(mu) / period`` compare with an averaged model's poles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from blocks import Block

from .diagram import Diagram
from .methods import whole_steps
from .runtime import EngineState, Plan, parameters
from .schedule import Schedule

__all__ = ["DENSE", "NEUTRAL", "Floquet", "floquet"]

#: A multiplier this close to the unit circle is neutral (a conserved combination): a mode slower than
#: 1e-6 / period [1/s] cannot be told from one.
NEUTRAL = 1e-6
#: Orbit maps up to this many states are formed whole (a column per product); larger ones go to ARPACK.
DENSE = 200
#: ARPACK's Krylov basis at least: multipliers cluster near 1 (slow modes, conserved combinations)
NCV = 60


@dataclass
class Floquet:
    """The leading Floquet multipliers of a periodic orbit.

    Attributes
    ----------
    multipliers : ndarray of complex
        The ``n`` of largest modulus, largest first; the orbit is stable when
        all are inside the unit circle but the neutral ones (a multiplier at 1
        is a conserved combination, such as a moving integral's, or a phase).
    exponents : ndarray of complex
        ``log(mu) / period`` [1/s], the continuous-time rates.
    dominant : list of str
        For each multiplier, the coordinate of largest participation in its
        eigenvector, each coordinate measured against the largest size it
        took on the way to the orbit.
    period : float
    closure : float
        ``|| Phi(z) - z || / || z ||`` of the orbit point (0 for an exact orbit).
    state : EngineState
        The orbit point, at the start of a period.
    """

    multipliers: np.ndarray
    exponents: np.ndarray
    dominant: list[str]
    period: float
    closure: float
    state: EngineState = field(repr=False)

    @property
    def neutral(self) -> np.ndarray:
        """Which multipliers sit on the unit circle within ``NEUTRAL``: conserved combinations, phases.

        A moving integral (a WZOH's) keeps its value whatever the loop does, a
        counter advances by one a period: their multipliers are 1 up to the
        products' rounding, neither stable nor unstable.
        """
        return np.abs(np.abs(self.multipliers) - 1.0) < NEUTRAL

    @property
    def stable(self) -> bool:
        """Every multiplier but the neutral ones strictly inside the unit circle."""
        return bool(np.all(np.abs(self.multipliers[~self.neutral]) < 1.0))

    @property
    def largest(self) -> float:
        """The largest modulus of a multiplier that is not neutral (``nan`` if all are)."""
        moving = np.abs(self.multipliers[~self.neutral])
        return float(moving.max()) if moving.size else float("nan")


class _Layout:
    """The orbit map's coordinates: which engine arrays carry over a step, flattened into one vector."""

    def __init__(self, plan: Plan) -> None:
        sched = plan.sched
        self.plan = plan
        held, shown = [], []
        for leaf in sched.leaves:
            T = plan.period_steps.get(leaf.name, 0)
            if leaf.state_kind == "discrete" and T > 1 and leaf.block.hold_output:
                held.append(np.arange(leaf.y.start, leaf.y.stop))  # recomputed only at its hits
            if leaf.state_kind == "discrete" and not leaf.block.hold_output:
                shown.append(np.arange(leaf.x.start, leaf.x.stop))  # x[k+1] shown from the next hit
        cat = lambda parts: np.concatenate(parts).astype(int) if parts else np.zeros(0, int)  # noqa: E731
        self.held, self.shown = cat(held), cat(shown)
        self.names = self._names(sched)
        self.groups = self._groups(sched)

    def _names(self, sched: Schedule) -> list[str]:
        xc = [None] * sched.n_cont
        xd = [None] * sched.n_disc
        for leaf in sched.leaves:
            target = xc if leaf.state_kind == "continuous" else xd
            for j, s in enumerate(range(leaf.x.start, leaf.x.stop)):
                target[s] = f"{leaf.name}.{leaf.block.state_names[j]}"
        sig = {}
        for leaf in sched.leaves:
            for port, sl in leaf.out_index.items():
                for s in range(sl.start, sl.stop):
                    sig[s] = f"{leaf.name}.{port}"
        names = xc + xd + [f"{sig[i]} (held)" for i in self.held] + [f"{xd[i]} (next)" for i in self.shown]
        S = self.plan.method.stages
        for line, N in zip(sched.delays, self.plan.delay_steps):
            names += [
                f"{line.leaf}.{line.port} delayed, step -{a + 1}" for a in range(N) for _ in range(S * line.src.size)
            ]
        return names

    def vector(self, st: EngineState) -> np.ndarray:
        return np.concatenate([st.xc, st.xd, st.sig[self.held], st.xn[self.shown], *(a.ravel() for a in st.past)])

    def state(self, z: np.ndarray, like: EngineState) -> EngineState:
        out = like.copy()
        nc, nd = out.xc.size, out.xd.size
        o = 0
        out.xc[:] = z[o : o + nc]
        o += nc
        out.xd[:] = z[o : o + nd]
        o += nd
        out.sig[self.held] = z[o : o + self.held.size]
        o += self.held.size
        out.xn[self.shown] = z[o : o + self.shown.size]
        o += self.shown.size
        for a in out.past:
            a.ravel()[:] = z[o : o + a.size]
            o += a.size
        return out

    def scales(self, z: np.ndarray, reach: np.ndarray) -> np.ndarray:
        """Each coordinate's perturbation scale: the largest size it took on the way to the orbit (``reach``).

        A coordinate's size at the orbit says nothing of its scale when it
        is zero there (a position at its reference, 1e-18 m): perturbed by a
        millionth of that, no output resolves it, and the products' rounding
        over its size swamps the monodromy. The transient shows each
        coordinate's scale; one that never moved takes its group's.
        """
        s = np.maximum(np.abs(z), reach)
        group = self.group_sizes(s)
        return np.where(s > 0, s, group)

    def group_sizes(self, z: np.ndarray) -> np.ndarray:
        """Each coordinate's group's largest size (1 for a group that is all zero)."""
        out = np.ones(z.size)
        for idx in self.groups:
            top = np.abs(z[idx]).max() if idx.size else 0.0
            out[idx] = top if top > 0 else 1.0
        return out

    def _groups(self, sched: Schedule) -> list[np.ndarray]:
        nc, nd = sched.n_cont, sched.n_disc
        held_pos = {int(r): j for j, r in enumerate(self.held)}
        shown_pos = {int(r): j for j, r in enumerate(self.shown)}
        o_held, o_shown = nc + nd, nc + nd + self.held.size
        groups = []
        for leaf in sched.leaves:
            xs = np.arange(leaf.x.start, leaf.x.stop)
            if leaf.state_kind == "continuous":
                groups.append(xs)
            elif leaf.state_kind == "discrete":
                groups.append(nc + xs)
                groups.append(np.array([o_shown + shown_pos[int(i)] for i in xs if int(i) in shown_pos], dtype=int))
            ys = [o_held + held_pos[int(i)] for i in range(leaf.y.start, leaf.y.stop) if int(i) in held_pos]
            groups.append(np.array(ys, dtype=int))
        o = o_shown + self.shown.size
        S = self.plan.method.stages
        for line, N in zip(sched.delays, self.plan.delay_steps):
            n = N * S * line.src.size
            groups.append(np.arange(o, o + n))
            o += n
        return [g for g in groups if g.size]


def _advancer(sched: Schedule, plan: Plan, P: np.ndarray, engine: str):
    """``advance(state, n)`` of the chosen engine."""
    if engine not in ("auto", "compiled", "interpreted"):
        raise ValueError(f"engine must be 'auto', 'compiled' or 'interpreted', got {engine!r}")
    if engine != "interpreted":
        from .compiler import NotCompilableError, compile_diagram

        try:
            cd = compile_diagram(sched)
            return lambda st, n: cd.advance(plan, P, st, n)
        except NotCompilableError:
            if engine == "compiled":
                raise
    from . import interpreted

    return lambda st, n: interpreted.advance(plan, P, st, n)


def floquet(
    diagram: Diagram | Block,
    period: float,
    dt: float,
    *,
    settle: float,
    n: int = 6,
    method: str = "rk4",
    params=None,
    engine: str = "auto",
    step: float = 1e-6,
) -> Floquet:
    """The leading Floquet multipliers of the periodic orbit ``diagram`` settles on.

    Parameters
    ----------
    diagram : Diagram or Block
    period : float
        The orbit's period [s] (the probing period); a whole number of steps,
        and a multiple of every sample period.
    dt : float
        The integration step [s], as in ``simulate``.
    settle : float
        Seconds simulated from the initial state to reach the orbit; a whole
        number of periods, at least the longest delay.
    n : int
        Multipliers wanted (those of largest modulus).
    method, params, engine
        As in ``simulate`` (``"auto"``: compiled when it can be).
    step : float
        The relative size of the perturbations of the central differences.

    Examples
    --------
    >>> import control
    >>> from blocks import LTI, Constant
    >>> d = Diagram()
    >>> _ = d.add("c", Constant(1.0)); _ = d.add("p", LTI(control.tf([1.0], [1.0, 2.0])))
    >>> d.connect("c.y", "p.u")
    >>> f = floquet(d, period=0.5, dt=0.01, settle=5.0, n=1, engine="interpreted")
    >>> round(float(f.exponents[0].real), 6)  # the pole -2: e^{-2 * 0.5} per period, rounded by RK4
    -2.0
    """
    sched = Schedule.build(diagram)
    sched.check_connected()
    plan = Plan(sched, dt, method, [], 1)
    M = whole_steps(period, dt, "floquet: period")
    K = whole_steps(settle, dt, "floquet: settle")
    for name, T in plan.period_steps.items():
        if M % T:
            raise ValueError(f"floquet: the period {period:g} s is not a multiple of block {name!r}'s sample period")
    if K % M or K < max(plan.delay_steps, default=0):
        raise ValueError(
            f"floquet: settle = {settle:g} s must be a whole number of periods ({period:g} s) and at least the "
            f"longest delay ({max(plan.delay_steps, default=0) * dt:g} s)"
        )
    P = parameters(sched, params)
    advance = _advancer(sched, plan, P, engine)
    lay = _Layout(plan)
    orbit, reach = _settle(advance, lay, EngineState.initial(plan), K)
    z0 = lay.vector(orbit)
    z1 = lay.vector(advance(orbit, M))
    scale = lay.scales(z0, reach)
    return _spectrum(advance, lay, orbit, z0, z1, scale, M, period, n, step)


def _settle(advance, lay: _Layout, start: EngineState, K: int, samples: int = 200) -> tuple[EngineState, np.ndarray]:
    """The state ``K`` steps on, and the largest size each coordinate took at ``samples`` instants on the way."""
    state, reach = start, np.abs(lay.vector(start))
    bounds = np.unique(np.linspace(0, K, samples + 1).round().astype(int))
    for a, b in zip(bounds[:-1], bounds[1:]):
        state = advance(state, int(b - a))
        reach = np.maximum(reach, np.abs(lay.vector(state)))
    return state, reach


def _spectrum(advance, lay: _Layout, orbit, z0, z1, scale, M, period, n, step) -> Floquet:
    """The ``n`` leading eigenvalues of the monodromy, from central-difference products in scaled coordinates."""
    from scipy.sparse.linalg import LinearOperator, eigs

    def matvec(w):
        w = np.real(np.asarray(w, dtype=complex)).ravel()
        dz = step * scale * w
        plus = lay.vector(advance(lay.state(z0 + dz, orbit), M))
        minus = lay.vector(advance(lay.state(z0 - dz, orbit), M))
        return (plus - minus) / (2.0 * step) / scale

    dim = z0.size
    if dim <= DENSE:  # small: the whole monodromy, column by column
        vals, vecs = np.linalg.eig(np.column_stack([matvec(e) for e in np.eye(dim)]))
    else:
        op = LinearOperator((dim, dim), matvec=matvec, dtype=float)
        k = min(n, dim - 2)
        start = np.random.default_rng(0).standard_normal(dim)  # the same Krylov space on every run
        vals, vecs = eigs(op, k=k, which="LM", tol=1e-12, v0=start, ncv=min(dim - 1, max(4 * k + 1, NCV)))
    order = np.argsort(-np.abs(vals))[:n]
    vals, vecs = vals[order], vecs[:, order]
    # participation: the largest component in the scaled coordinates, each against the size of its transient
    dominant = [lay.names[int(np.argmax(np.abs(v)))] for v in vecs.T]
    closure = float(np.linalg.norm(z1 - z0) / max(np.linalg.norm(z0), 1e-300))
    return Floquet(vals, np.log(vals.astype(complex)) / period, dominant, period, closure, orbit)
