"""PID controllers: continuous, and discrete in forward-Euler, backward-Euler or Tustin form.

Both act on the error ``e`` (input ``e``) in parallel form::

    v = kp e + i + kd w,      y = min(max(v, lower), upper)   (y = v without limits)

``w`` is the rate of a first-order filter of ``e``, ``w = N (e - f)``,
``f' = w``, so that ``kd w`` is the filtered derivative ``kd N s / (s + N) e``.
The integral term ``i`` integrates ``ki e + kb (y - v)``: back-calculation
anti-windup, which bleeds the integral off at rate ``kb`` while the output
is held at a limit (``kb = 0``: none). The discrete forms replace each
integrator ``1 / s`` by ``T / (z - 1)`` (forward Euler), ``T z / (z - 1)``
(backward Euler) or ``T (z + 1) / (2 (z - 1))`` (Tustin), as Simulink's
Discrete PID does; the anti-windup correction enters the next sample.

A term whose gain is zero at construction has no state (no integrator for
``ki = 0``, no filter for ``kd = 0``), so a PI controller has one state and a
linearization no spurious mode; such a gain cannot be made nonzero by an
override (it is structural), nor can the limits of a PID built without.
"""

from __future__ import annotations

from numba.extending import register_jitable

from .base import Block, Param, Relation, param_index
from .validate import each_of, finite, nonnegative, positive

__all__ = ["PID", "DiscretePID", "pid_terms", "pid_advance"]

_PID = param_index("PID", "kp", "ki", "kd", "N", "kb", "lower", "upper", "limited", "has_integral", "has_derivative")
_DISCRETE = param_index("DiscretePID", *_PID._fields, "sample_period", "method")
_FLAG = each_of((0.0, 1.0), "0 or 1")
_METHODS = {"forward": 0, "backward": 1, "tustin": 2}


@register_jitable
def pid_terms(x, e, p, c):
    """``(v, y, w)``: the output before and after the limits and the filter's rate, at state ``x`` and error ``e``.

    ``c`` is the share of the present error in a discrete integrator's
    output: 0 (continuous, forward Euler), ``T`` (backward Euler), ``T / 2``
    (Tustin).
    """
    k = 0
    i = 0.0
    if p[_PID.has_integral] != 0.0:
        i = x[0] + c * p[_PID.ki] * e
        k = 1
    w = 0.0
    if p[_PID.has_derivative] != 0.0:
        N = p[_PID.N]
        w = N * (e - x[k]) / (1.0 + N * c)
    v = p[_PID.kp] * e + i + p[_PID.kd] * w
    y = min(max(v, p[_PID.lower]), p[_PID.upper]) if p[_PID.limited] != 0.0 else v
    return v, y, w


@register_jitable
def pid_advance(x, e, p, c, keep, scale, out):
    """``out = keep x + scale r``, ``r`` the state's rates: the derivative (0, 1) or the next state (1, ``T``)."""
    v, y, w = pid_terms(x, e, p, c)
    k = 0
    if p[_PID.has_integral] != 0.0:
        out[0] = keep * x[0] + scale * (p[_PID.ki] * e + p[_PID.kb] * (y - v))
        k = 1
    if p[_PID.has_derivative] != 0.0:
        out[k] = keep * x[k] + scale * w


def _declare(who: str, kp, ki, kd, N, limits, kb, feedthrough) -> tuple[dict, list[Relation], list[str]]:
    """The shared parameters, their relation and the state names of a PID (``feedthrough``: ``e`` reaches ``y``)."""
    ki, kd = finite(who, "ki", ki), finite(who, "kd", kd)
    has_i, has_d, limited = ki != 0.0, kd != 0.0, limits is not None
    lower, upper = 0.0, 0.0
    if limited:
        if not hasattr(limits, "__len__") or len(limits) != 2:
            raise TypeError(f"{who}: limits must be None or a pair (lower, upper), got {limits!r}")
        lower, upper = limits
    built = f"a {who} built with"
    through = f"a nonzero kp, which adds direct feedthrough to {built}out (execution order)"
    windup = f"the anti-windup of {built}out limits or without an integral term"
    params = {
        "kp": Param(kp, finite, structural=None if feedthrough else through),
        "ki": Param(ki, finite, unit="1/s", structural=None if has_i else f"the integral term of {built} ki = 0"),
        "kd": Param(kd, finite, unit="s", structural=None if has_d else f"the derivative term of {built} kd = 0"),
        "N": Param(N, positive, unit="1/s", structural=None if has_d else f"the derivative filter of {built} kd = 0"),
        "kb": Param(kb, nonnegative, unit="1/s", structural=None if has_i and limited else windup),
        "lower": Param(lower, finite, structural=None if limited else f"an output limit of {built} limits=None"),
        "upper": Param(upper, finite, structural=None if limited else f"an output limit of {built} limits=None"),
        "limited": Param(float(limited), _FLAG, structural="whether the output is limited, which limits= sets"),
        "has_integral": Param(float(has_i), _FLAG, structural="whether it has an integral state, which ki= sets"),
        "has_derivative": Param(float(has_d), _FLAG, structural="whether it has a filter state, which kd= sets"),
    }
    ordered = Relation(("limited", "lower", "upper"), _limits_ordered, "lower < upper")
    return params, [ordered], ["integral"] * has_i + ["filter"] * has_d


# module-level, not lambdas: a block's relations pickle with it (a sweep sends diagrams to workers)
def _limits_ordered(limited: float, lower: float, upper: float) -> bool:
    return limited == 0.0 or lower < upper


def _forward_filter_stable(has_derivative: float, n: float, period: float, method: float) -> bool:
    return has_derivative == 0.0 or method != 0.0 or n * period < 2.0


class PID(Block):
    """A continuous PID controller with a derivative filter, output limits and back-calculation anti-windup.

    See the module's docstring for the equations. State: the integral term
    ``i`` (in units of ``y``) if ``ki != 0``, the filter state ``f`` if
    ``kd != 0``. Direct feedthrough unless ``kp = kd = 0``. Units are those of
    ``y`` per unit of ``e``.

    Parameters
    ----------
    kp, ki, kd : float
        Proportional, integral [1/s] and derivative [s] gains.
    N : float
        The derivative filter's bandwidth [1/s], > 0.
    limits : (float, float), optional
        ``(lower, upper)``, ``lower < upper``; no limits when None.
    kb : float
        The back-calculation gain [1/s], >= 0 (python-control's cruise
        control example's ``kaw``; Simulink's ``Kb``).
    integral0 : float
        The integral term at ``t = 0``.

    Examples
    --------
    >>> pi = PID(2.0, 1.0, limits=(-1.0, 1.0), kb=0.5)
    >>> y, di = pi.evaluate(0.0, x=[0.25], u=[1.0])  # v = 2 + 0.25, held at 1; i' = 1 + 0.5 (1 - 2.25)
    >>> float(y[0]), float(di[0])
    (1.0, 0.375)
    """

    param_index = _PID
    nonsmooth = "has kinks where kp e + i + kd w reaches lower or upper (its output limits, when it has them)"

    def __init__(self, kp, ki=0.0, kd=0.0, *, N=100.0, limits=None, kb=1.0, integral0=0.0) -> None:
        through = finite("PID", "kp", kp) != 0.0 or finite("PID", "kd", kd) != 0.0
        params, relations, names = _declare("PID", kp, ki, kd, N, limits, kb, through)
        super().__init__(
            inputs={"e": 1},
            outputs={"y": 1},
            params=params,
            relations=relations,
            state="continuous" if names else "none",
            x0=_initial_state("PID", names, integral0),
            state_names=names,
            feedthrough=through,
        )
        self.linear = limits is None

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = pid_terms(x, u[0], p, 0.0)[1]

    @staticmethod
    def derivative(t, x, u, p, dx):
        pid_advance(x, u[0], p, 0.0, 0.0, 1.0, dx)


def _initial_state(who: str, names: list[str], integral0) -> list[float] | None:
    integral0 = finite(who, "integral0", integral0)
    if integral0 != 0.0 and "integral" not in names:
        raise ValueError(f"{who}: integral0 = {integral0!r} needs an integral term (ki != 0)")
    return [integral0 if name == "integral" else 0.0 for name in names] or None


@register_jitable
def _share(p) -> float:
    """The present error's share ``c`` in the integrators' outputs of a DiscretePID (see :func:`pid_terms`)."""
    m = p[_DISCRETE.method]
    T = p[_DISCRETE.sample_period]
    return 0.0 if m == 0.0 else (T if m == 1.0 else 0.5 * T)


class DiscretePID(Block):
    """A discrete PID controller every ``sample_period`` s: :class:`PID`'s options, integrators in one of three forms.

    The output is computed at each sample hit and held; the states are the
    integral term ``s`` before the present error's share and the filter
    state. Direct feedthrough unless ``kp = kd = 0`` and the integrator is
    forward Euler (or ``ki = 0``).

    Parameters
    ----------
    kp, ki, kd, N, limits, kb, integral0
        As for :class:`PID`.
    sample_period : float
        ``T`` [s].
    method : {"backward", "forward", "tustin"}
        The integrators' and the filter's form (module docstring); forward
        Euler needs ``N T < 2`` for a stable filter.

    Notes
    -----
    The python-control bridge uses its update itself in the sampled-data
    model (``sampled=None``); with ``sampled=False`` its continuous
    equivalent is the :class:`PID` with the same parameters, which the
    discrete forms approach as ``T`` shrinks.

    Examples
    --------
    >>> pi = DiscretePID(2.0, 1.0, sample_period=0.1, method="backward")
    >>> y, xn = pi.evaluate(0.0, x=[0.25], u=[1.0])  # y = 2 + 0.25 + 0.1; s advances by T ki e
    >>> round(float(y[0]), 12), round(float(xn[0]), 12)
    (2.35, 0.35)
    """

    param_index = _DISCRETE
    nonsmooth = PID.nonsmooth

    def __init__(
        self, kp, ki=0.0, kd=0.0, *, sample_period, method="backward", N=100.0, limits=None, kb=1.0, integral0=0.0
    ) -> None:
        who = "DiscretePID"
        if method not in _METHODS:
            raise ValueError(f"{who}: method must be one of {sorted(_METHODS)}, got {method!r}")
        T = positive(who, "sample_period", sample_period)
        through = (
            finite(who, "kp", kp) != 0.0
            or finite(who, "kd", kd) != 0.0
            or (finite(who, "ki", ki) != 0.0 and method != "forward")
        )
        params, relations, names = _declare(who, kp, ki, kd, N, limits, kb, through)
        params["sample_period"] = Param(T, positive, unit="s", structural="the sample period, which the schedule holds")
        params["method"] = Param(float(_METHODS[method]), structural="the discretization, which method= sets")
        stable = Relation(
            ("has_derivative", "N", "sample_period", "method"),
            _forward_filter_stable,
            "N sample_period < 2 for method='forward' (a stable derivative filter)",
        )
        super().__init__(
            inputs={"e": 1},
            outputs={"y": 1},
            params=params,
            relations=[*relations, stable],
            state="discrete",
            x0=_initial_state(who, names, integral0),
            sample_period=T,
            state_names=names,
            feedthrough=through,
        )
        self.method = method
        self.linear = limits is None
        self._continuous = PID(kp, ki, kd, N=N, limits=limits, kb=kb, integral0=integral0)

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = pid_terms(x, u[0], p, _share(p))[1]

    @staticmethod
    def update(t, x, u, p, xn):
        pid_advance(x, u[0], p, _share(p), 1.0, p[_DISCRETE.sample_period], xn)

    def continuous_equivalent(self, p):
        """The continuous :class:`PID` with the parameters of ``p`` (the shared ones lead ``p``)."""
        return self._continuous, p[: self._continuous.p.size].copy()
