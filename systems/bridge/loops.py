"""Loops opened at a signal: the loop transfer and its margins, continuous, averaged or sampled.

``loop_transfer(diagram, at="ctrl.u")`` breaks the loop where the signal
``ctrl.u`` is produced: its consumers are fed by a new input instead, and the
transfer ``G`` from that input back to ``ctrl.u`` is the loop's. With the
negative-feedback convention the loop transfer is ``L = -G``: the closed loop
is ``1 / (1 + L)``, and a loop closed through a gain ``k`` on ``L`` is stable
as long as ``k`` stays between the gain margins. ``margins`` reads the gain
(down and up), phase and delay margins from ``L``'s frequency response, and
counts the open-loop unstable poles that the Nyquist criterion needs.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from blocks import Block

from ..diagram import Diagram
from ..schedule import Schedule
from .linearization import operating_state, sampled_model, sampling
from .model import as_diagram, build_models
from .named import state_space

__all__ = ["Margins", "delay_margin", "loop_transfer", "margins"]


def loop_transfer(
    diagram: Diagram | Block,
    at: str,
    *,
    t: float = 0.0,
    x=None,
    u=None,
    averaged: bool = False,
    harmonics: int = 1,
    pade_order: int = 5,
    params: Mapping | None = None,
    guess=None,
    sampled: bool | None = None,
    cut_harmonics: bool = False,
):
    """The loop transfer ``L = -G`` of ``diagram`` opened at signal ``at``, as a named ``control.StateSpace``.

    The point is the closed loop's (as :func:`~systems.bridge.linearize` takes
    ``t``, ``x``, ``u``, ``guess``), and the model is the one ``linearize``
    would build: sampled where discrete blocks hold their outputs
    (``sampled``), averaged if asked. Its input is ``"<at>_in"`` (the
    consumers' side of the cut) and its output ``at`` (the producer's side,
    dots as underscores).

    In an averaged model the cut opens the signal's mean (its slow part);
    its harmonics stay connected, so that ``1 / (1 + L)`` is the averaged
    closed loop and the margins are those of a gain or delay on the slow part
    of the signal. ``cut_harmonics=True`` opens them too, as breaking the wire
    does (the rig's measurement of the loop, or a diagram built open): ``L`` is
    then the mean-to-mean path without the harmonic feedback through the cut,
    and ``1 / (1 + L)`` is not the closed loop.

    Examples
    --------
    >>> import control
    >>> from blocks import LTI, Gain, Sum
    >>> d = Diagram()
    >>> _ = d.add("e", Sum("+-")); _ = d.add("k", Gain(4.0)); _ = d.add("p", LTI(control.tf([1], [1, 1])))
    >>> d.connect("e.y", "k.u"); d.connect("k.y", "p.u"); d.connect("p.y", "e.u2")
    >>> d.expose_input("r", "e.u1")
    >>> L = loop_transfer(d, at="k.y")
    >>> round(float(np.real(L(0.0))), 12)  # 4 / (s + 1) at s = 0
    4.0
    """
    d = as_diagram(diagram)
    canon, _ = Schedule.build(d).signal(at)
    label = at.replace(".", "_")
    rates = sampling(d, sampled, averaged)
    if rates is not None:
        sys, ins, outs = sampled_model(d, rates, t, x, u, pade_order, params, None, guess, cut=(canon, f"{label}_in"))
        A, B, C, D, dt = sys.A, sys.B, sys.C, sys.D, sys.dt
        states = sys.states
    else:
        m = build_models(d, pade_order, averaged, params, harmonics)
        X, w = operating_state(m, float(t), x, u, guess)
        _, U, _ = m.flat.evaluate(float(t), X, w)
        cut = m.flat.cut(canon, f"{label}_in", harmonics=cut_harmonics)
        A, B, C, D = cut.assemble(m.flat.leaf_jacobians(float(t), X, U), out_rows=cut.out_rows)
        ins, outs, dt, states = cut.in_names, cut.out_names, 0, list(m.flat.state_names)
    n = len(outs)
    injected = list(range(len(ins) - n, len(ins)))
    return state_space(
        A, B[:, injected], -C, -D[:, injected], states=states, inputs=[f"{label}_in"] if n == 1 else ins[-n:],
        outputs=[label] if n == 1 else outs, dt=dt,
    )  # fmt: skip


@dataclass(frozen=True)
class Margins:
    """Stability margins of a loop transfer ``L``.

    Attributes
    ----------
    gain_down, gain_up : float
        The factors on ``L`` at which the closed loop loses stability, below
        and above 1 (``nan`` / ``inf`` where there is none): an open-loop
        unstable plant is lost with too low a gain too.
    phase : float
        The phase margin [deg] at the gain crossover of least phase margin.
    crossover : float
        That crossover [rad/s].
    delay : float
        The delay margin [s]: the least, over the gain crossovers, of each one's phase margin
        over its frequency (a sampled loop loses stability at the first whole number of samples
        at or above it); ``nan`` for a closed loop that is unstable already.
    distance : float
        The least distance of ``L(jw)`` to -1 over the grid (the modulus margin).
    unstable_poles : int
        Open-loop poles outside the stability region (Re > 0, or ``|z| > 1``):
        the Nyquist criterion asks ``L`` to encircle -1 that many times
        counterclockwise.
    closed_loop_stable : bool
        Whether ``1 / (1 + L)`` is stable (from the closed loop's poles).
    """

    gain_down: float
    gain_up: float
    phase: float
    crossover: float
    delay: float
    distance: float
    unstable_poles: int
    closed_loop_stable: bool

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _grid(L, band: float | None) -> np.ndarray:
    """Frequencies for ``L``'s response: decades around its poles and zeros, below ``band`` and Nyquist."""
    dt = L.dt if L.isdtime(strict=True) else 0
    top = math.pi / dt if dt else None
    ev = np.abs(np.linalg.eigvals(L.A)) if L.nstates else np.zeros(0)
    if dt:
        ev = np.abs(np.log(np.maximum(ev, 1e-300))) / dt  # the poles' continuous-time equivalents
    ev = ev[(ev > 1e-9) & np.isfinite(ev)]
    lo = 1e-3 * (ev.min() if ev.size else 1.0)
    hi = 1e3 * (ev.max() if ev.size else 1.0)
    if band is not None:
        hi = min(hi, band)
    if top is not None:
        hi = min(hi, top * (1 - 1e-9))
    return np.logspace(math.log10(lo), math.log10(hi), 4000)


def _end_crossings(L) -> list[float]:
    """Gain margins at the ends of the frequency axis, which no grid reaches a sign change at.

    Where ``L`` is real and negative at ``w = 0`` (``s = 0``, ``z = 1``: an open-loop unstable plant
    under proportional control), at ``w = inf`` (``D``) or at the Nyquist frequency (``z = -1``), the
    phase sits at -180 deg there, and ``1 / |L|`` is a factor at which the closed loop loses stability.
    """
    if L.ninputs != 1 or L.noutputs != 1:
        return []
    discrete = L.isdtime(strict=True)
    ends = []
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a pole at an end (an integrator) is not a crossing there
        if discrete:
            ends += [complex(np.squeeze(L(1.0))), complex(np.squeeze(L(-1.0)))]
        else:
            ends.append(complex(np.squeeze(L(0.0))) if not np.any(np.isclose(np.linalg.eigvals(L.A), 0.0)) else np.nan)
            ends.append(complex(np.squeeze(L.D)))
    return [1.0 / abs(v) for v in ends if np.isfinite(v) and v.real < 0.0 and abs(v.imag) <= 1e-9 * abs(v)]


def delay_margin(pms: Sequence[float], wgcs: Sequence[float]) -> float:
    """The least delay [s] that brings some gain crossover to -180 deg: min over crossovers of phase margin / frequency.

    Not the delay at the crossover of least phase margin: a later crossover with more phase margin
    may be reached by a shorter delay, its phase turning faster (``-w tau``). ``pms`` [deg] and
    ``wgcs`` [rad/s] as ``control.stability_margins(..., returnall=True)`` gives them.

    Examples
    --------
    >>> round(delay_margin(np.array([90.0, 93.7]), np.array([0.5, 23.3])), 4)  # not pi / 2 / 0.5
    0.0702
    """
    taus = [math.radians(pm % 360.0) / w for pm, w in zip(pms, wgcs) if w > 0 and math.isfinite(pm)]
    return float(min(taus)) if taus else math.nan


def margins(diagram: Diagram | Block, at: str, *, band: float | None = None, **kwargs) -> Margins:
    """The :class:`Margins` of ``diagram``'s loop opened at ``at``, in one line.

    ``kwargs`` as in :func:`loop_transfer`; ``closed_loop_stable`` is the
    stability of the closed loop itself whatever the cut. The margins are read from the
    frequency response (a transfer polynomial of tens of states is numerically
    meaningless) on a grid around the loop's poles, below ``band`` [rad/s]
    (an averaged model holds below half the probing frequency: pass it) and
    below the Nyquist frequency of a sampled model; where ``L`` is real and
    negative at ``w = 0``, at ``w = inf`` or at the Nyquist frequency, the
    gain margin there is counted too.

    Examples
    --------
    >>> import control
    >>> from blocks import LTI, Gain, Sum
    >>> d = Diagram()
    >>> _ = d.add("e", Sum("+-")); _ = d.add("k", Gain(10.0)); _ = d.add("p", LTI(control.tf([1], [1, 2, 1])))
    >>> d.connect("e.y", "k.u"); d.connect("k.y", "p.u"); d.connect("p.y", "e.u2")
    >>> d.expose_input("r", "e.u1")
    >>> m = margins(d, at="k.y")
    >>> m.gain_up, m.closed_loop_stable
    (inf, True)
    """
    import control

    L = loop_transfer(diagram, at, **kwargs)
    resp = control.frd(L, _grid(L, band))
    gms, pms, _, _, wgcs, _ = control.stability_margins(resp, returnall=True)
    gms, pms, wgcs = np.concatenate([np.atleast_1d(gms), _end_crossings(L)]), np.atleast_1d(pms), np.atleast_1d(wgcs)
    down, up = [g for g in gms if g < 1.0], [g for g in gms if g > 1.0]
    j = int(np.argmin(np.abs(pms))) if pms.size else None
    pm, wgc = (float(pms[j]), float(wgcs[j])) if j is not None else (math.nan, math.nan)
    discrete = L.isdtime(strict=True)
    ol = np.linalg.eigvals(L.A) if L.nstates else np.zeros(0)
    closed = loop_transfer(diagram, at, **{**kwargs, "cut_harmonics": False}) if kwargs.get("cut_harmonics") else L
    cl = np.linalg.eigvals(control.feedback(closed, 1).A) if closed.nstates else np.zeros(0)
    outside = (lambda p: np.abs(p) > 1 + 1e-9) if discrete else (lambda p: p.real > 1e-9)
    stable = bool(not np.any(outside(cl)))
    return Margins(
        gain_down=float(max(down)) if down else math.nan,
        gain_up=float(min(up)) if up else math.inf,
        phase=pm,
        crossover=wgc,
        delay=delay_margin(pms, wgcs) if stable else math.nan,
        distance=float(np.min(np.abs(1.0 + resp.frdata.ravel()))),
        unstable_poles=int(np.sum(outside(ol))),
        closed_loop_stable=stable,
    )
