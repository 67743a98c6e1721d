"""When a stage time has reached a switching instant: one rounding rule for every block.

Engine times are ``t_k = k dt`` plus stage offsets; a switching instant lands on
a step boundary only up to rounding. Counting ``t`` as at or after ``time`` from
``time - TOL (1 + |time|)`` on puts an instant on the grid on its later side,
in every block that switches (``Step``, ``TimeSwitch``, the start of a
``GradientEstimator``, ``Playback`` samples).
"""

from __future__ import annotations

from numba.extending import register_jitable

#: Relative tolerance of a switching instant.
TOL = 1e-9


@register_jitable
def reached(t: float, time: float) -> bool:
    """``t >= time`` up to the rounding of engine times (numba-callable).

    Examples
    --------
    >>> reached(3 * 0.1, 0.3), reached(0.3 - 1e-6, 0.3)
    (True, False)
    """
    return t >= time - TOL * (1.0 + abs(time))
