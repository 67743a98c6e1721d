"""What the studies measure on their runs: windows, statistics, convergence, averages, spectra, intervals.

Every study reads its numbers through these functions, so that a window, an RMS or a convergence
time means the same thing in every report.

Conventions
-----------
* A window is a half-open interval ``[a, b)`` of seconds; a sample belongs to it when
  ``a - 1e-9 <= t < b - 1e-9`` (the slack absorbs the rounding of ``t = n dt``).
* A statistic over no sample is NaN, never an error and never 0.
* **Not reached is NaN.** A convergence time that does not happen within the run is ``math.nan``
  (a float, so that it goes through arrays and means: the mean over seeds of a time one seed
  never reached is NaN, as it should be); test it with ``math.isnan``.
* Over seeds, :func:`seed_mean` keeps a NaN (a time not reached), :func:`defined_mean` and
  :func:`defined_max` leave out the seeds where a number is not defined (a lost run has no
  steady-state error); :func:`mean_ci` and :func:`ratio_ci` give a mean over seeds and a ratio
  "A is x times B" with their 95 % confidence intervals (Student t, and a seeded paired bootstrap),
  which reports write with :func:`with_interval` and :func:`ratio_text`.

Examples
--------
>>> t = np.arange(0.0, 4.0, 0.5)
>>> e = np.array([3.0, 1.0, 0.2, -0.2, 0.1, -0.1, 0.1, -0.1])
>>> error_stats(e, window_mask(t, [(2.0, 4.0)]))["rms"]
0.1
>>> convergence_time(t, e, 0.25)
1.0
>>> math.isnan(convergence_time(t, e, 0.05))
True
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

#: The slack of a window's ends [s] (module docstring).
WINDOW_SLACK = 1e-9
#: The confidence level of the intervals.
LEVEL = 0.95

Window = tuple[float, float]


# -- windows -------------------------------------------------------------------------------------
def hold_phases(t_final: float, delay: float, period: float) -> list[Window]:
    """The complete hold phases of a pulse reference after the first: ``[delay + j half, delay + (j+1) half)``.

    Examples
    --------
    >>> hold_phases(9.0, 1.0, 4.0)
    [(1.0, 3.0), (3.0, 5.0), (5.0, 7.0), (7.0, 9.0)]
    """
    half = period / 2.0
    out, j = [], 0
    while delay + (j + 1) * half <= t_final + 1e-9:
        out.append((delay + j * half, delay + (j + 1) * half))
        j += 1
    return out


def steady_windows(t_final: float, delay: float, period: float, width: float) -> list[Window]:
    """The last ``width`` seconds of each hold phase after the first (:func:`hold_phases`).

    Examples
    --------
    >>> steady_windows(5.0, 1.0, 4.0, 1.0)
    [(2.0, 3.0), (4.0, 5.0)]
    """
    return [(max(a, b - width), b) for a, b in hold_phases(t_final, delay, period)]


def window_mask(t: np.ndarray, windows: Sequence[Window]) -> np.ndarray:
    """``True`` where ``t`` lies in one of the half-open ``windows``.

    Examples
    --------
    >>> window_mask(np.arange(5.0), [(1.0, 3.0)]).tolist()
    [False, True, True, False, False]
    """
    m = np.zeros(t.shape, bool)
    for a, b in windows:
        m |= (t >= a - WINDOW_SLACK) & (t < b - WINDOW_SLACK)
    return m


def after(t: np.ndarray, t0: float) -> np.ndarray:
    """``True`` from ``t0`` on (the window ``[t0, inf)``)."""
    return t >= t0 - WINDOW_SLACK


# -- statistics ----------------------------------------------------------------------------------
def rms(x: np.ndarray, mask: np.ndarray | None = None) -> float:
    """The root mean square of ``x`` (over ``mask``); NaN over no sample.

    Examples
    --------
    >>> rms(np.array([3.0, -4.0]))
    3.5355339059327378
    """
    x = x if mask is None else x[mask]
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def error_stats(err: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """``rms``, ``bias`` (mean) and ``max`` (largest absolute value) of ``err`` over ``mask``; NaN over no sample."""
    e = err[mask]
    if e.size == 0:
        return {"rms": math.nan, "bias": math.nan, "max": math.nan}
    return {"rms": float(np.sqrt(np.mean(e**2))), "bias": float(np.mean(e)), "max": float(np.max(np.abs(e)))}


def steady_state(t: np.ndarray, err: np.ndarray, windows: Sequence[Window]) -> tuple[float, float]:
    """``(mean, std)`` of ``err`` in steady state: the mean of the window means, the RMS of the window stds.

    Windows without a sample are left out; NaN for both when none has one.

    Examples
    --------
    >>> t = np.arange(0.0, 4.0, 1.0)
    >>> steady_state(t, np.array([1.0, 3.0, 5.0, 5.0]), [(0.0, 2.0), (2.0, 4.0)])
    (3.5, 0.7071067811865476)
    """
    means, stds = [], []
    for w in windows:
        m = window_mask(t, [w])
        if m.any():
            means.append(np.mean(err[m]))
            stds.append(np.std(err[m]))
    if not means:
        return math.nan, math.nan
    return float(np.mean(means)), float(np.sqrt(np.mean(np.square(stds))))


def sine_amplitude(x: np.ndarray) -> float:
    """The amplitude of a sinusoid from its RMS over whole periods, ``sqrt(2) rms(x)``.

    Unlike the largest sample it does not miss the crest between samples.

    Examples
    --------
    >>> round(sine_amplitude(0.5 * np.sin(2 * np.pi * np.arange(40) / 20)), 12)
    0.5
    """
    return math.sqrt(2.0 * np.mean(x**2))


# -- convergence ---------------------------------------------------------------------------------
def convergence_time(
    t: np.ndarray, err: np.ndarray, band: float, *, window: float | None = None, until: float | None = None
) -> float:
    """The first time after which ``|err| <= band`` holds to the end; **NaN when not reached**.

    Parameters
    ----------
    t, err : ndarray
        Times [s] and the error (estimate minus truth).
    band : float
        The tolerance, in the unit of ``err`` (``tol |true|`` for a relative one).
    window : float, optional
        Compare the trailing mean of ``err`` over this many seconds (:func:`moving_average`) instead
        of ``err`` itself: a ripple inside the band on average does not count as leaving it.
    until : float, optional
        The end the band must hold to: the samples before ``until`` only (the end of the run by default).

    Returns
    -------
    float
        ``t[0]`` when inside from the start; NaN when outside at the end (or never inside, or no
        sample). A non-finite error is outside the band.

    Examples
    --------
    >>> t = np.arange(5.0)
    >>> convergence_time(t, np.array([1.0, 0.0, 1.0, 0.0, 0.0]), 0.05)
    3.0
    >>> t = np.arange(0, 1, 0.01)
    >>> round(convergence_time(t, np.exp(-5 * t), 0.1, window=0.01, until=1.0), 6)
    0.47
    """
    if until is not None:
        keep = t < until - WINDOW_SLACK
        t, err = t[keep], err[keep]
    e = np.asarray(err, dtype=float)
    if window is not None and t.size > 1:
        e = moving_average(t, e, window)
    outside = np.flatnonzero(~(np.abs(e) <= band))
    if not t.size or (outside.size and outside[-1] == t.size - 1):
        return math.nan
    return float(t[0]) if not outside.size else float(t[outside[-1] + 1])


def entry_time(t: np.ndarray, err: np.ndarray, band: float) -> float:
    """The first time ``|err| <= band``; NaN when it never is.

    Examples
    --------
    >>> entry_time(np.arange(4.0), np.array([1.0, 0.0, 1.0, 1.0]), 0.05)
    1.0
    """
    inside = np.abs(err) <= band
    return float(t[np.argmax(inside)]) if inside.any() else math.nan


# -- averages ------------------------------------------------------------------------------------
def _samples(t: np.ndarray, width: float) -> int:
    """Samples in ``width`` seconds of the uniform grid ``t`` (at least 1)."""
    return max(1, int(round(width / (t[1] - t[0]))))


def moving_average(t: np.ndarray, x: np.ndarray, width: float) -> np.ndarray:
    """Causal moving average of ``x`` over ``width`` seconds (at the start: the mean so far).

    Over one probing period (``width = eps``) it removes the ripple at the probing frequency (and most
    of its sidebands) and shows the slow part of a signal, at the cost of a ``width / 2`` lag.

    Examples
    --------
    >>> eps = 1 / 300
    >>> t = np.arange(0.0, 0.1, eps / 20)
    >>> float(np.max(np.abs(moving_average(t, np.sin(2 * np.pi * t / eps), eps)[20:]))) < 1e-12
    True
    """
    L = _samples(t, width)
    c = np.cumsum(np.concatenate([[0.0], x]))
    out = np.empty_like(x, dtype=float)
    n = np.arange(1, x.size + 1)
    lo = np.maximum(n - L, 0)
    out[:] = (c[n] - c[lo]) / (n - lo)
    return out


def moving_rms(t: np.ndarray, x: np.ndarray, width: float) -> np.ndarray:
    """Causal moving RMS of ``x`` over ``width`` seconds (at the start: the RMS so far).

    Examples
    --------
    >>> t = np.arange(0.0, 1.0, 0.25)
    >>> moving_rms(t, np.array([3.0, 4.0, 0.0, 0.0]), 0.5).tolist()
    [3.0, 3.5355339059327378, 2.8284271247461903, 0.0]
    """
    n = _samples(t, width)
    c = np.concatenate([[0.0], np.cumsum(np.asarray(x, dtype=float) ** 2)])
    j = np.arange(1, x.size + 1)
    lo = np.maximum(j - n, 0)
    return np.sqrt(np.maximum((c[j] - c[lo]) / (j - lo), 0.0))


# -- spectra and tones ---------------------------------------------------------------------------
def amplitude_spectrum(t: np.ndarray, x: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum ``(f [Hz], amplitude)`` of ``x`` over ``mask`` (Hann window, amplitude-corrected)."""
    v = x[mask] - np.mean(x[mask])
    w = np.hanning(v.size)
    fs = 1.0 / (t[1] - t[0])
    spec = np.abs(np.fft.rfft(v * w)) * 2.0 / np.sum(w)
    return np.fft.rfftfreq(v.size, 1.0 / fs), spec


def peak_frequency(t: np.ndarray, x: np.ndarray, t0: float) -> float:
    """The frequency [Hz] of the largest spectral peak of ``x`` over ``t >= t0`` (mean removed, Hann window).

    NaN with fewer than 8 samples.

    Examples
    --------
    >>> t = np.arange(0, 2, 1e-3)
    >>> peak_frequency(t, np.sin(2 * np.pi * 40 * t), 0.0)
    40.0
    """
    e = np.asarray(x[after(t, t0)], dtype=float)
    if e.size < 8:
        return math.nan
    e = (e - e.mean()) * np.hanning(e.size)
    f = np.fft.rfftfreq(e.size, t[1] - t[0])
    F = np.abs(np.fft.rfft(e))
    F[0] = 0.0
    return float(f[int(np.argmax(F))])


def amplitudes(t: np.ndarray, x: np.ndarray, freqs: Sequence[float], t0: float, t1: float) -> list[float]:
    """Amplitudes of the sinusoids at ``freqs`` [Hz] in ``x`` over ``[t0, t1)``, by least squares with a quadratic trend.

    Examples
    --------
    >>> t = np.arange(0, 1, 1e-4)
    >>> [round(a, 6) for a in amplitudes(t, 2 * np.sin(2 * np.pi * 15 * t) + np.cos(2 * np.pi * 300 * t), [15, 300], 0, 1)]
    [2.0, 1.0]
    """
    m = window_mask(t, [(t0, t1)])
    tt, xx = t[m] - t0, np.asarray(x[m], dtype=float)
    cols = [np.ones_like(tt), tt, tt**2]
    for f in freqs:
        cols += [np.sin(2 * math.pi * f * tt), np.cos(2 * math.pi * f * tt)]
    coef = np.linalg.lstsq(np.column_stack(cols), xx, rcond=None)[0]
    return [float(math.hypot(coef[3 + 2 * j], coef[4 + 2 * j])) for j in range(len(freqs))]


def lock_in(t: np.ndarray, x: np.ndarray, f: float) -> complex:
    """The complex amplitude of ``x`` at ``f`` Hz (``x ~ Re(X e^{j 2 pi f t})``), Hann-weighted.

    Examples
    --------
    >>> t = np.arange(0, 2, 1e-3)
    >>> X = lock_in(t, 0.3 * np.cos(2 * np.pi * 5 * t + 0.4), 5.0)
    >>> round(abs(X), 4), round(float(np.angle(X)), 4)
    (0.3, 0.4)
    """
    w = np.hanning(t.size)
    return complex(2.0 * np.sum(w * x * np.exp(-2j * math.pi * f * t)) / np.sum(w))


def error_db_deg(sim: complex, model: complex) -> tuple[float, float]:
    """The error of ``model`` against ``sim`` as (magnitude [dB], phase [deg]) of ``sim / model``.

    Examples
    --------
    >>> [round(v, 6) for v in error_db_deg(10j, 1.0)]
    [20.0, 90.0]
    """
    r = sim / model
    return 20.0 * math.log10(abs(r)), math.degrees(math.atan2(r.imag, r.real))


# -- events --------------------------------------------------------------------------------------
def loss(data: dict, lost_below: float) -> tuple[float | None, str]:
    """``(time, how)`` a run lost the ball, or ``(None, "kept")``.

    Lost: the ball reached the magnet (the plant's guard stopped the run: ``data["_stop_t"]`` is
    not NaN, ``data["_stop_msg"]`` says why) or ``data["q"]`` fell below ``lost_below``, whichever
    came first.

    Examples
    --------
    >>> t = np.arange(4.0)
    >>> loss({"t": t, "q": -t, "_stop_t": math.nan, "_stop_msg": ""}, -1.5)
    (2.0, 'fell below -1500 mm')
    """
    t, q = data["t"], data["q"]
    fell = np.nonzero(q < lost_below)[0]
    t_fell = float(t[fell[0]]) if fell.size else math.inf
    t_stop = data["_stop_t"] if not math.isnan(data["_stop_t"]) else math.inf
    if t_fell == math.inf and t_stop == math.inf:
        return None, "kept"
    if t_fell <= t_stop:
        return t_fell, f"fell below {1e3 * lost_below:g} mm"
    msg = data["_stop_msg"]
    return t_stop, "reached the magnet" if "magnet" in msg else msg or "stopped"


# -- over seeds ----------------------------------------------------------------------------------
def seed_mean(values: Sequence[float]) -> float:
    """The mean over seeds; a NaN in any seed (a time not reached) makes it NaN.

    Examples
    --------
    >>> seed_mean([1.0, 2.0]), seed_mean([1.0, math.nan])
    (1.5, nan)
    """
    return float(np.mean(np.asarray(values, dtype=float)))


def _defined(values: Sequence[float], reduce: Callable) -> float:
    v = [x for x in values if not math.isnan(x)]
    return float(reduce(v)) if v else math.nan


def defined_mean(values: Sequence[float]) -> float:
    """The mean over the seeds where the value is defined (not NaN); NaN when it is in none.

    Examples
    --------
    >>> defined_mean([1.0, math.nan, 2.0])
    1.5
    """
    return _defined(values, np.mean)


def defined_max(values: Sequence[float]) -> float:
    """The largest value over the seeds where it is defined (not NaN); NaN when it is in none."""
    return _defined(values, np.max)


@dataclass(frozen=True)
class Estimate:
    """A statistic over ``n`` samples and its confidence interval ``[low, high]`` at ``level``.

    ``format(e, ".3g")`` writes ``value [low, high]``; :meth:`as_dict` is the form of a summary.
    """

    value: float
    low: float
    high: float
    level: float
    n: int

    def __format__(self, spec: str) -> str:
        return f"{format(self.value, spec)} [{format(self.low, spec)}, {format(self.high, spec)}]"

    def as_dict(self) -> dict:
        return asdict(self)


def mean_ci(values: Sequence[float], level: float = LEVEL) -> Estimate:
    """The mean over seeds and its Student-t confidence interval (right for a few seeds).

    ``mean +- t_{n-1} s / sqrt(n)`` with the sample standard deviation ``s``; the interval is NaN
    for one seed (no spread to estimate) and everything is NaN when a seed is.

    Examples
    --------
    >>> e = mean_ci([1.0, 2.0, 3.0])
    >>> e.value, round(e.low, 4), round(e.high, 4), e.n
    (2.0, -0.4841, 4.4841, 3)
    >>> f"{mean_ci([1.0, 2.0, 3.0]):.3g}"
    '2 [-0.484, 4.48]'
    """
    from scipy import stats

    v = np.asarray(values, dtype=float)
    n = v.size
    mean = float(np.mean(v)) if n else math.nan
    if n < 2 or not math.isfinite(mean):
        return Estimate(mean, math.nan, math.nan, level, n)
    half = float(stats.t.ppf(0.5 + level / 2.0, n - 1) * np.std(v, ddof=1) / math.sqrt(n))
    return Estimate(mean, mean - half, mean + half, level, n)


def ratio_ci(
    a: Sequence[float],
    b: Sequence[float],
    level: float = LEVEL,
    *,
    paired: bool = True,
    resamples: int = 10000,
    seed: int = 0,
) -> Estimate:
    """``mean(a) / mean(b)`` over seeds ("A is x times B") with a seeded percentile-bootstrap interval.

    Parameters
    ----------
    a, b : sequence of float
        One value per seed.
    level : float
    paired : bool
        ``a[j]`` and ``b[j]`` come from the same seed (the same measurements): resample the seeds,
        keeping the pairs. Otherwise ``a`` and ``b`` are resampled apart.
    resamples : int
    seed : int
        The bootstrap's own seed: the interval is reproducible.

    Returns
    -------
    Estimate
        The interval is NaN with fewer than two seeds in either, everything NaN when a value is.

    Examples
    --------
    >>> e = ratio_ci([2.0, 2.2, 1.8, 2.1], [1.0, 1.1, 0.9, 1.0])
    >>> round(e.value, 4), e.low <= e.value <= e.high
    (2.025, True)
    >>> ratio_ci([2.0, 2.2], [1.0, 1.1]) == ratio_ci([2.0, 2.2], [1.0, 1.1])  # seeded
    True
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if paired and a.size != b.size:
        raise ValueError(f"ratio_ci: paired samples need as many values in a ({a.size}) as in b ({b.size})")
    value = float(np.mean(a) / np.mean(b)) if a.size and b.size else math.nan
    n = min(a.size, b.size)
    if n < 2 or not math.isfinite(value):
        return Estimate(value, math.nan, math.nan, level, n)
    rng = np.random.default_rng(seed)
    ia = rng.integers(0, a.size, size=(resamples, a.size))
    ib = ia if paired else rng.integers(0, b.size, size=(resamples, b.size))
    ratios = a[ia].mean(axis=1) / b[ib].mean(axis=1)
    low, high = np.quantile(ratios, [0.5 - level / 2.0, 0.5 + level / 2.0])
    return Estimate(value, float(low), float(high), level, n)


def defined_mean_ci(values: Sequence[float], level: float = LEVEL) -> Estimate:
    """:func:`mean_ci` over the seeds where the value is defined (the mean is :func:`defined_mean`'s).

    Examples
    --------
    >>> e = defined_mean_ci([1.0, math.nan, 3.0])
    >>> e.value, e.n
    (2.0, 2)
    """
    return mean_ci([x for x in values if not math.isnan(x)], level)


def with_interval(value: float, low: float, high: float, spec: str = ".4g") -> str:
    """``value [low, high]`` (the bounds to 3 digits); the value alone when there is no interval.

    Examples
    --------
    >>> with_interval(2.0, 1.5, 2.5), with_interval(2.0, math.nan, math.nan)
    ('2 [1.5, 2.5]', '2')
    """
    if math.isnan(low) or math.isnan(high):
        return format(value, spec)
    return f"{format(value, spec)} [{low:.3g}, {high:.3g}]"


def interval_cells(rows: list[dict], spec: str = ".4g") -> list[dict]:
    """Table rows with each value that has an interval under ``row["ci"]`` (``Estimate.as_dict()`` by column)
    written ``value [low, high]`` (:func:`with_interval`), and the ``ci`` column dropped.

    Examples
    --------
    >>> row = {"case": "a", "x": 2.0, "ci": {"x": mean_ci([1.0, 3.0]).as_dict()}}
    >>> interval_cells([row])
    [{'case': 'a', 'x': '2 [-10.7, 14.7]'}]
    """
    out = []
    for row in rows:
        ci = row.get("ci", {})
        cells = {k: v for k, v in row.items() if k != "ci"}
        for col, e in ci.items():
            cells[col] = with_interval(cells[col], e["low"], e["high"], spec)
        out.append(cells)
    return out


def ratio_text(e: Estimate, spec: str = ".3g") -> str:
    """A ratio "A is x times B" (:func:`ratio_ci`) as a report writes it: the value, its interval, the runs
    (the report states the level and the method once).

    Examples
    --------
    >>> ratio_text(Estimate(2.0, 1.8, 2.2, 0.95, 3))
    '2 [1.8, 2.2] (3 runs)'
    >>> ratio_text(ratio_ci([2.0], [1.0]))
    '2 (1 run: no interval)'
    """
    if math.isnan(e.low) or math.isnan(e.high):
        return f"{format(e.value, spec)} ({e.n} run{'s' if e.n != 1 else ''}: no interval)"
    return f"{format(e, spec)} ({e.n} runs)"
