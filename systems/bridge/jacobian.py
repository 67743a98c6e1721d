"""Central-difference Jacobians of the blocks' kernels, with steps that hold on every machine.

The steps are relative (the signals of this project span 1e-6 to 1e2), a
variable that is zero up to rounding gets the smallest step that resolves the
outputs depending on it, and points where a kernel has a kink or a jump are
refused by name. ``docs/linearization.md``, "Numerical Jacobians that hold on
every machine", gives the rules and why.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .errors import LinearizationError

__all__ = ["ZERO_STEP", "central_jacobian", "group_max"]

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


def group_max(values: np.ndarray, groups: np.ndarray | None) -> np.ndarray:
    """Each entry (row, for 2-D ``values``) replaced by the largest of its group, elementwise.

    ``groups[i]`` is the group of entry ``i``; ``None`` means every entry is its own group.

    Examples
    --------
    >>> group_max(np.array([1.0, -3.0, 2.0]), np.array([0, 1, 0])).tolist()
    [2.0, 0.0, 2.0]
    """
    if groups is None or not values.size:
        return values
    top = np.zeros((groups.max() + 1, *values.shape[1:]))
    np.maximum.at(top, groups, values)
    return top[groups]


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
    f: Callable[[np.ndarray], np.ndarray],
    v: np.ndarray,
    message: Callable[..., str],
    row_groups: np.ndarray | None = None,
    col_groups: np.ndarray | None = None,
    rtol: float = 1e-3,
    terms: np.ndarray | None = None,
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

    Examples
    --------
    >>> J = central_jacobian(lambda w: np.array([w[0] * w[1], w[1] ** 2]), np.array([2.0, 3.0]), None)
    >>> np.round(J, 6).tolist()
    [[3.0, 2.0], [0.0, 6.0]]
    """
    v = np.asarray(v, dtype=float)
    f0 = f(v)
    n = v.size
    J = np.zeros((f0.size, n))
    sides = np.zeros((2, f0.size, n))
    eps = np.finfo(float).eps
    size = group_max(np.abs(v), col_groups)
    steps = np.where(size > 0.0, _REL_STEP * size, ZERO_STEP)
    for j in range(n):
        sides[0, :, j], sides[1, :, j], J[:, j] = _slopes(f, v, f0, j, steps[j])
    floor = 0.0 if terms is None else terms
    rounding = eps * group_max(np.maximum(np.abs(f0) + np.abs(J) @ np.abs(v), floor), row_groups)
    for j in np.flatnonzero(steps < ZERO_STEP):
        h = _resolving_step(f, v, f0, j, steps[j], rounding)
        if h != steps[j]:
            steps[j] = h
            sides[0, :, j], sides[1, :, j], J[:, j] = _slopes(f, v, f0, j, h)
    _refuse_kinks(f, v, f0, J, sides, steps, floor, message, row_groups, rtol)
    return J


def _refuse_kinks(f, v, f0, J, sides, steps, floor, message, row_groups, rtol: float) -> None:
    """Raise ``LinearizationError`` where one-sided slopes differ as a kink's or a jump's do, not curvature's."""
    eps = np.finfo(float).eps
    jumps = np.abs(sides[1] - sides[0])
    # each variable's scale is its step / _REL_STEP (its size, or that of zero): a change of slope whose
    # effect over that scale is below _KINK_TOL of what the variables' scales move f_i by is rounding,
    # not a kink (the quadrature of a harmonic model rounds its cancelling sums that much)
    scale = steps / _REL_STEP
    moved = group_max(np.maximum(np.abs(f0) + np.abs(J) @ scale, floor), row_groups)
    slack = rtol * np.maximum(np.abs(sides[0]), np.abs(sides[1])) + _KINK_TOL * moved[:, None] / scale[None, :]
    if row_groups is not None:
        # the harmonics of one signal are quadrature sums of the same samples: each slope carries the
        # rounding of its group's largest one (a first harmonic of a constant input is 0 only up to that)
        slack = slack + 1e3 * eps * group_max(np.abs(J), row_groups)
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
