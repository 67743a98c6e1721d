"""Recordings of the levitated ball's ``t``, ``u``, ``i`` (and ``q``): read from CSV or NPZ and checked.

:func:`load_recording` reads a file and applies every check in :data:`CHECKS`; a file that fails one
raises :class:`RecordingError` naming the file, the column, the row and what would be valid.
:func:`sample_timing` reads the clock (nominal period, dropped samples, jitter). The ``replay`` study
(:mod:`studies.replay`) runs the observers on what it returns; :mod:`studies.recording` writes them.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from blocks.maglev import SIMULATION_PARAMS
from systems.maglev.observer import SIMULATION_TUNING

from .recording import SHIPPED

__all__ = [
    "CHECKS",
    "Recording",
    "RecordingError",
    "load_recording",
    "probing_component",
    "resolve_file",
    "sample_timing",
]

P, TU = SIMULATION_PARAMS, SIMULATION_TUNING
REQUIRED, OPTIONAL = ("t", "u", "i"), ("q",)
#: Bounds a recording of this rig must respect (docs/replay.md says why).
I_MAX, U_MAX, T0_MAX = 10.0, 50.0, 60.0
#: The fewest samples per probing period the demodulating observers can be fed.
MIN_SAMPLES_PER_PERIOD = 10
#: What :func:`load_recording` checks, as the report and the docs state it.
CHECKS = (
    "columns t, u, i present (q optional), 1-D, of equal length, at least 20 rows",
    "every value finite (no NaN, no inf)",
    "t [s]: strictly increasing, t[0] in [0, 60] s (the observers' probing reference starts at t = 0)",
    f"t: the median sample period T gives at least {MIN_SAMPLES_PER_PERIOD} samples per probing period eps "
    "(a t in ms fails here), the jitter stays under T/2, no gap is longer than eps",
    f"i [A]: |i| < {I_MAX:g} A (a column in mA fails), median i > 0 (i = lambda (c - q) / k > 0 for the "
    "levitated ball; a negative one is a flipped sign)",
    f"u [V]: |u| < {U_MAX:g} V (a column in mV fails)",
    "q [m]: |q| < c, the air gap (a column in mm fails)",
)


class RecordingError(ValueError):
    """A recording that cannot be replayed; the message names the file, the column, the row and what is valid."""


@dataclass(frozen=True)
class Recording:
    """A checked recording: its columns and what :func:`sample_timing` found of its clock."""

    path: str
    t: np.ndarray
    u: np.ndarray
    i: np.ndarray
    q: np.ndarray | None
    meta: str
    timing: dict


# -- reading and checking -----------------------------------------------------
def _read_npz(path: Path) -> tuple[dict, str]:
    try:
        with np.load(path, allow_pickle=False) as z:
            cols = {k: np.asarray(z[k]) for k in z.files if k != "meta"}
            meta = str(z["meta"]) if "meta" in z.files else ""
    except (OSError, ValueError) as err:
        raise RecordingError(f"{path}: not a readable .npz file ({err})") from None
    for name, v in cols.items():
        if name in REQUIRED + OPTIONAL and (v.ndim != 1 or not np.issubdtype(v.dtype, np.number)):
            raise RecordingError(
                f"{path}: column {name!r} must be a 1-D numeric array, got {v.dtype} of shape {v.shape}"
            )
    return cols, meta


def _read_csv(path: Path) -> tuple[dict, str]:
    meta, header, rows = "", None, []
    with open(path, newline="") as f:
        for line_no, row in enumerate(csv.reader(f), start=1):
            if not row or (row[0].lstrip().startswith("#")):
                if row and not meta and header is None:
                    meta = ",".join(row).lstrip("# ").strip()
                continue
            if header is None:
                header = [c.strip() for c in row]
                continue
            if len(row) != len(header):
                raise RecordingError(f"{path}: line {line_no} has {len(row)} fields, the header {len(header)}")
            vals = []
            for name, text in zip(header, row):
                try:
                    vals.append(float(text))
                except ValueError:
                    raise RecordingError(
                        f"{path}: column {name!r}, line {line_no}: {text.strip()!r} is not a number"
                    ) from None
            rows.append(vals)
    if header is None:
        raise RecordingError(f"{path}: no header line (expected t,u,i[,q])")
    data = np.array(rows, dtype=float).reshape(-1, len(header))
    return {name: data[:, j] for j, name in enumerate(header)}, meta


def _where(path, name: str, j: int, t: np.ndarray | None) -> str:
    at = f" (t = {t[j]:.9g} s)" if t is not None and name != "t" and j < t.size else ""
    return f"{path}: column {name!r}, row {j}{at}"


def load_recording(path: str | Path, params=P, tuning=TU) -> Recording:
    """Read and check a recording (``.npz`` or ``.csv``): :data:`CHECKS`, each failure a :class:`RecordingError`.

    Parameters
    ----------
    path : str or Path
        The file. Rows are counted from 0, the first data row of a CSV being row 0.
    params : BallParams
        The plant (its air gap ``c`` bounds ``q``).
    tuning : ObserverTuning
        The probing (``eps`` bounds the sample period).

    Returns
    -------
    Recording
        The columns as float64 and the clock's :func:`sample_timing`.

    Examples
    --------
    >>> rec = load_recording(SHIPPED)
    >>> rec.timing["dropped"], rec.t.size
    (5, 8995)
    """
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    readers = {".npz": _read_npz, ".csv": _read_csv}
    if path.suffix.lower() not in readers:
        raise RecordingError(f"{path}: the recording must be a .csv or .npz file, got {path.suffix!r}")
    cols, meta = readers[path.suffix.lower()](path)
    return check_columns(path, cols, meta, params, tuning)


def check_columns(path, cols: dict, meta: str = "", params=P, tuning=TU) -> Recording:
    """The checks of :data:`CHECKS` on columns already read: the :class:`Recording` of :func:`load_recording`.

    Parameters
    ----------
    path : str or Path
        What the errors name (the file, or a label).
    cols : dict
        Column name -> 1-D array (other names are ignored).
    meta : str
        The recording's own description.
    params : BallParams
        The plant (its air gap ``c`` bounds ``q``).
    tuning : ObserverTuning
        The probing (``eps`` bounds the sample period).

    Returns
    -------
    Recording
        The columns as float64 and the clock's :func:`sample_timing`.
    """
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        raise RecordingError(
            f"{path}: missing column(s) {', '.join(map(repr, missing))}; it has {sorted(cols)}, "
            "needs t [s], u [V], i [A] and optionally q [m]"
        )
    n = cols["t"].size
    for name in REQUIRED + OPTIONAL:
        if name in cols and cols[name].size != n:
            raise RecordingError(f"{path}: column {name!r} has {cols[name].size} rows, column 't' {n}")
    if n < 20:
        raise RecordingError(f"{path}: {n} rows; a replay needs at least 20")
    c = {k: np.asarray(v, dtype=float) for k, v in cols.items() if k in REQUIRED + OPTIONAL}
    t = c["t"]
    for name, v in c.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            j = int(bad[0])
            raise RecordingError(
                f"{_where(path, name, j, t if name != 't' else None)}: {float(v[j]):.10g} ({bad.size} non-finite value(s)); "
                "every value must be finite"
            )
    d = np.diff(t)
    if np.any(d <= 0):
        j = int(np.flatnonzero(d <= 0)[0])
        raise RecordingError(
            f"{_where(path, 't', j + 1, None)}: t = {float(t[j + 1]):.10g} s after t = {float(t[j]):.10g} s at row {j}; "
            "t must be strictly increasing (seconds)"
        )
    if not 0.0 <= t[0] <= T0_MAX:
        raise RecordingError(
            f"{_where(path, 't', 0, None)}: t[0] = {float(t[0]):.10g} s; it must be in [0, {T0_MAX:g}] s: the observers "
            "generate their probing reference S(t) from t = 0, so t must be the time of the recording's probing "
            "s(t) = A0 sin(2 pi t / eps)"
        )
    check_bounds(path, c, params)
    timing = sample_timing(t, tuning.eps, path)
    return Recording(str(path), t, c["u"], c["i"], c.get("q"), meta, timing)


def check_bounds(path, c: dict, params=P) -> None:
    """The unit checks of :data:`CHECKS` on the columns ``c`` (``i``, ``u``, and ``q`` if present).

    Parameters
    ----------
    path : str or Path
        Named in the errors.
    c : dict
        The float columns.
    params : BallParams
        Its ``c`` bounds ``q``.
    """
    t = c["t"]
    big = np.flatnonzero(np.abs(c["i"]) >= I_MAX)
    if big.size:
        j = int(big[0])
        raise RecordingError(
            f"{_where(path, 'i', j, t)}: i = {float(c['i'][j]):.10g}; the current must be in A with |i| < {I_MAX:g} A "
            f"(this coil carries about {params.current_eq(0.0):.3g} A at rest): a column in mA? divide it by 1000"
        )
    if np.median(c["i"]) <= 0:
        raise RecordingError(
            f"{path}: column 'i': median {np.median(c['i']):.4g} A; the current must be positive "
            "(i = lambda (c - q) / k > 0 for the levitated ball): a flipped sign?"
        )
    big = np.flatnonzero(np.abs(c["u"]) >= U_MAX)
    if big.size:
        j = int(big[0])
        raise RecordingError(
            f"{_where(path, 'u', j, t)}: u = {float(c['u'][j]):.10g}; the voltage must be in V with |u| < {U_MAX:g} V: "
            "a column in mV? divide it by 1000"
        )
    if "q" in c:
        big = np.flatnonzero(np.abs(c["q"]) >= params.c)
        if big.size:
            j = int(big[0])
            mm = float(np.max(np.abs(c["q"])))
            hint = " (the values look like millimetres: divide by 1000)" if params.c <= mm < 1000 * params.c else ""
            raise RecordingError(
                f"{_where(path, 'q', j, t)}: q = {float(c['q'][j]):.10g}; the position must be in m with |q| < c = "
                f"{params.c:g} m, the air gap{hint}"
            )


def sample_timing(t: np.ndarray, eps: float = TU.eps, path="recording") -> dict:
    """The recording's clock: nominal period, nominal indices, dropped samples and jitter.

    Parameters
    ----------
    t : ndarray
        Strictly increasing sample times [s].
    eps : float
        The probing period [s]; the nominal period is snapped to ``eps / N``.
    path : str or Path
        Named in the errors.

    Returns
    -------
    dict
        ``period_median`` (median of the differences), ``period`` (snapped to ``eps / N``),
        ``per_probing_period`` (``N``), ``index`` (nominal index of each sample), ``offset`` [s],
        ``dropped`` (count), ``gaps`` (rows after which samples are missing, and how many),
        ``jitter`` (per sample [s]), ``jitter_std``, ``jitter_max``.

    Examples
    --------
    >>> tm = sample_timing(np.array([0.0, 1.0, 2.0, 4.0, 5.0]) * TU.eps / 20)
    >>> tm["per_probing_period"], tm["dropped"], tm["gaps"]
    (20, 1, [[2, 1]])
    """
    med = float(np.median(np.diff(t)))
    N = round(eps / med)
    if N < MIN_SAMPLES_PER_PERIOD:
        ms = " (a t in ms? it must be in s)" if eps / (med / 1000.0) >= MIN_SAMPLES_PER_PERIOD else ""
        raise RecordingError(
            f"{path}: column 't': median sample period {med:.6g} s is {eps / med:.3g} samples per probing period "
            f"eps = {eps:.6g} s; the observers need at least {MIN_SAMPLES_PER_PERIOD} "
            f"(a period <= {eps / MIN_SAMPLES_PER_PERIOD:.4g} s){ms}"
        )
    T = eps / N
    n = np.round((t - t[0]) / T).astype(np.int64)
    jit = t - t[0] - n * T
    offset = float(t[0] + np.mean(jit))
    jit = t - offset - n * T
    step = np.diff(n)
    if np.any(step < 1) or np.any(np.abs(jit) >= 0.5 * T):
        bad = np.flatnonzero(np.abs(jit) >= 0.5 * T)
        j = int(bad[0]) if bad.size else int(np.flatnonzero(step < 1)[0]) + 1
        raise RecordingError(
            f"{path}: column 't', row {j}: t = {float(t[j]):.10g} s is {jit[j]:.3g} s off the nominal clock of period "
            f"{T:.6g} s; the jitter must stay under half a period ({T / 2:.4g} s)"
        )
    long = np.flatnonzero(step * T > eps * (1 + 1e-9))
    if long.size:
        j = int(long[0])
        raise RecordingError(
            f"{path}: column 't', rows {j}-{j + 1}: a gap of {t[j + 1] - t[j]:.6g} s ({step[j] - 1} samples "
            f"missing); a replay holds a sample over at most one probing period eps = {eps:.6g} s"
        )
    gaps = [[int(j), int(step[j] - 1)] for j in np.flatnonzero(step > 1)]
    return {
        "period_median": med,
        "period": T,
        "per_probing_period": int(N),
        "index": n,
        "offset": offset,
        "dropped": int(np.sum(step - 1)),
        "gaps": gaps,
        "jitter": jit,
        "jitter_std": float(np.std(jit)),
        "jitter_max": float(np.max(np.abs(jit))),
    }


def probing_component(t: np.ndarray, u: np.ndarray, eps: float = TU.eps) -> dict:
    """The least-squares fit ``u ~ a sin(2 pi t / eps) + b cos(2 pi t / eps) + c0``: the recording's probing.

    The observers generate ``S(t)`` from the engine's time; a recording whose probing is not in phase
    with ``s(t) = A0 sin(2 pi t / eps)`` (``b`` not small against ``a``) cannot be demodulated by them.

    Parameters
    ----------
    t, u : ndarray
        The samples.
    eps : float
        The probing period [s].

    Returns
    -------
    dict
        ``amplitude`` [V] and ``phase`` [rad] (0 for the observers' phase).
    """
    w = 2.0 * math.pi * t / eps
    A = np.column_stack([np.sin(w), np.cos(w), np.ones_like(t)])
    (a, b, _), *_ = np.linalg.lstsq(A, u - np.mean(u), rcond=None)
    return {"amplitude": float(math.hypot(a, b)), "phase": float(math.atan2(b, a))}


def resolve_file(name: str) -> Path:
    """The recording a ``file`` setting names: ``"shipped"`` is :data:`studies.recording.SHIPPED`.

    Parameters
    ----------
    name : str
        ``"shipped"`` or a path.

    Returns
    -------
    Path
        The absolute path.
    """
    return SHIPPED if name == "shipped" else Path(name).expanduser().resolve()
