"""Playback of a recorded, sampled signal as a source block.

A study that compares estimators "on the same measurements" records the
measured signals of one closed-loop run and replays them into each estimator
alone. ``Playback`` is that source: its table (sample times and values) is a
parameter array, so one compiled replay diagram serves every recording of the
same length (``params={"play.values": ...}``), and the kernel is plain numba
code.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

from .base import Block, Param, param_index
from .timing import reached
from .validate import Check, real_array

__all__ = ["Playback"]


@register_jitable
def _locate(t, ts, n):
    """The last index ``j`` with ``t_j <= t`` (``blocks.timing.reached``), -1 before the first sample.

    Engine times and recorded times land on each other only up to rounding, and a
    held replay must pick the sample recorded at the same step, not the one before.
    """
    if not reached(t, ts[0]):
        return -1
    lo, hi = 0, n - 1  # invariant: t_lo is reached and the answer is in [lo, hi]
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if reached(t, ts[mid]):
            lo = mid
        else:
            hi = mid - 1
    return lo


#: ``p = (interpolate, t, values row-major)``: ``values`` starts after the ``n`` times.
_PLAYBACK = param_index("Playback", "interpolate", ("t", None))


@register_jitable
def unpack_table(p, width):
    """The sample times and the values (row-major, ``width`` per sample) of a Playback's ``p`` (views)."""
    n = (p.size - _PLAYBACK.t) // (1 + width)
    return p[_PLAYBACK.t : _PLAYBACK.t + n], p[_PLAYBACK.t + n :]


def _sample_times(who: str, name: str, t) -> np.ndarray:
    tt = real_array(who, name, t)
    if tt.ndim != 1 or tt.size < 1:
        raise ValueError(f"{who}: {name} must be a 1-D array of at least one sample time, got shape {tt.shape}")
    if not np.all(np.isfinite(tt)):
        raise ValueError(f"{who}: {name} must be finite")
    if tt.size > 1 and not np.all(np.diff(tt) > 0.0):
        j = int(np.flatnonzero(np.diff(tt) <= 0.0)[0])
        raise ValueError(
            f"{who}: {name} must be strictly increasing; "
            f"{name}[{j}] = {float(tt[j])!r} >= {name}[{j + 1}] = {float(tt[j + 1])!r}"
        )
    return tt


_TIMES = Check("finite, strictly increasing sample times", _sample_times)


def _check_table(t, values) -> tuple[np.ndarray, np.ndarray]:
    who = "Playback"
    tt = _TIMES(who, "t", t)
    v = real_array(who, "values", values)
    if v.ndim == 1:
        v = v.reshape(-1, 1)
    if v.ndim != 2 or v.shape[0] != tt.size:
        raise ValueError(
            f"{who}: values must have shape (len(t),) or (len(t), width) = ({tt.size}, ...), got {np.shape(values)}"
        )
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{who}: values must be finite")
    return tt, v


class Playback(Block):
    """A recorded sampled signal ``values[j]`` at times ``t[j]``, held or interpolated.

    Output ``y`` of width ``values.shape[1]`` (1 for a 1-D ``values``).
    Before ``t[0]`` the output is ``values[0]``, after ``t[-1]`` it is
    ``values[-1]``.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times [s], strictly increasing.
    values : array_like, shape (n,) or (n, width)
        The samples.
    hold : bool
        True: zero-order hold, ``y(t) = values[j]`` for ``t[j] <= t < t[j+1]``;
        the block is then sampled once per integration step (like
        :class:`blocks.Step`), so a replay at the recording's own step shows
        each sample exactly over its step. False: linear interpolation between
        samples, evaluated at every integration stage.

    Notes
    -----
    The table is the parameter vector ``p = (interpolate, t, values
    row-major)``; the width is the output's size and
    ``n = (p.size - 1) / (1 + width)`` (:func:`unpack_table`). Parameters ``t`` and ``values`` can
    therefore be overridden per run with arrays of the same size (a new
    recording of the same length) without recompiling.

    A held replay at the recording's step gives a discrete block sampling it
    the very inputs it had in the recorded run. Continuous blocks see, between
    samples, the held or interpolated signal instead of the original one: the
    replay of a signal that varies within a step is then approximate.

    Examples
    --------
    >>> from systems import simulate
    >>> pb = Playback([0.0, 1.0, 2.0], [10.0, 20.0, 40.0], hold=False)
    >>> res = simulate(pb, 2.0, 0.5, engine="interpreted")
    >>> res["block.y"].tolist()
    [10.0, 15.0, 20.0, 30.0, 40.0]
    """

    param_index = _PLAYBACK

    def __init__(self, t, values, hold: bool = True) -> None:
        tt, v = _check_table(t, values)
        self.hold = bool(hold)
        super().__init__(
            outputs={"y": v.shape[1]},
            params={
                "interpolate": Param(0.0 if self.hold else 1.0, structural="the interpolation, which hold= sets"),
                "t": Param(tt, _TIMES, unit="s"),
                "values": v,
            },
            state="discrete" if self.hold else "none",
        )

    @property
    def n_samples(self) -> int:
        """The number of samples in the table."""
        return self.param_shapes["t"][0]

    @staticmethod
    def output(t, x, u, p, y):
        m = y.size
        ts, vals = unpack_table(p, m)
        n = ts.size
        j = _locate(t, ts, n)
        if j < 0 or j >= n - 1 or p[_PLAYBACK.interpolate] == 0.0:
            j = max(j, 0)
            for c in range(m):
                y[c] = vals[j * m + c]
            return
        w = (t - ts[j]) / (ts[j + 1] - ts[j])
        w = min(max(w, 0.0), 1.0)  # t within the tolerance of reached() before t_j counts as t_j
        for c in range(m):
            y[c] = vals[j * m + c] + w * (vals[(j + 1) * m + c] - vals[j * m + c])

    def __repr__(self) -> str:
        kind = "held" if self.hold else "interpolated"
        return f"<Playback {self.n_samples} samples, {kind}, width {self.output_width}>"
