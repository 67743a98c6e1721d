"""The recording the ``replay`` study ships: a simulated rig log with a rig's artefacts, regenerated bitwise.

``python -m studies.recording OUT`` writes it (``.npz``, or ``.csv`` by the extension); the copy in
``studies/data/recording.npz`` (:data:`SHIPPED`) is what it writes with the defaults.

What it is
----------
* The paper's loop in state feedback (IDA-PBC on the true states, Section VI-A, the probing
  ``A0 = 1``, ``eps = 1/300``), the plant started on its averaged equilibrium, the reference 0, then
  -1 mm from 0.5 s to 1 s, then 0 again; :data:`DURATION` seconds, RK4 at ``dt = T / TICKS`` with the
  nominal sample period ``T = eps / 20`` (6 kHz).
* A sampling clock that jitters: sample ``k`` is taken at ``(TICKS k + j_k) dt``, ``j_k`` a normal
  draw of standard deviation :data:`JITTER_TICKS` ticks rounded to a whole tick and clipped to
  ``+-MAX_JITTER_TICKS`` (so every sample lands on a step of the simulation: no interpolation), and
  the recorded ``t`` is that instant (a time-stamped log).
* :data:`DROPS` dropped samples (distinct rows, away from the ends): gaps in ``t``.
* The current: the plant's plus uniform noise of half-width :data:`NOISE` (the paper's +-3 mA), one
  draw per sample, through a 12-bit ADC of range +-:data:`I_RANGE` (LSB ``2^-13`` A). The voltage:
  the loop's ``u`` (probing included) through a 12-bit ADC of range +-:data:`U_RANGE` (LSB ``2^-9`` V).
  ``q``: the plant's position, unquantized (a reference sensor, the ground truth of the errors).

Every draw comes from ``numpy.random.default_rng(seed)`` in a fixed order, and the file is written
with fixed zip time stamps (:func:`write_npz`): the same seed gives the same bytes.
"""

from __future__ import annotations

import argparse
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from blocks.maglev import SIMULATION_PARAMS
from systems.maglev.loops import paper_loop, pulse_reference
from systems.maglev.observer import SIMULATION_TUNING

from .paper import averaged_start_flux

__all__ = [
    "SHIPPED",
    "SEED",
    "DURATION",
    "PERIOD",
    "TICKS",
    "NOISE",
    "I_RANGE",
    "U_RANGE",
    "BITS",
    "DROPS",
    "JITTER_TICKS",
    "MAX_JITTER_TICKS",
    "simulate_truth",
    "quantize",
    "add_artefacts",
    "make_recording",
    "write_npz",
    "write_csv",
    "save_recording",
    "main",
]

#: The recording shipped with the study (found relative to this module: no package data needed).
SHIPPED = Path(__file__).resolve().parent / "data" / "recording.npz"
SEED = 17
DURATION = 1.5
#: The nominal sample period [s]: 20 samples per probing period.
PERIOD = SIMULATION_TUNING.eps / 20
#: Simulation steps per nominal sample period (the jitter's tick is ``PERIOD / TICKS``).
TICKS = 10
NOISE = 0.003
I_RANGE = 0.25
U_RANGE = 4.0
BITS = 12
DROPS = 5
JITTER_TICKS = 0.8
MAX_JITTER_TICKS = 2
#: The reference: 0, then ``REF_HIGH`` over [REF_DELAY, REF_DELAY + REF_PERIOD / 2), then 0.
REF_HIGH, REF_DELAY, REF_PERIOD = -1e-3, 0.5, 1.0


def simulate_truth(duration: float = DURATION, ticks: int = TICKS, engine: str = "compiled") -> dict:
    """The loop's ``t``, ``u``, ``i``, ``q``, ``lam``, ``p`` at every step of ``dt = PERIOD / ticks``.

    Parameters
    ----------
    duration : float
        Simulated time [s].
    ticks : int
        Steps per nominal sample period.
    engine : str
        The simulation engine (the engines agree bitwise).

    Returns
    -------
    dict
        Arrays on the simulation's grid.
    """
    P, T = SIMULATION_PARAMS, SIMULATION_TUNING
    ref = pulse_reference(low=0.0, high=REF_HIGH, period=REF_PERIOD, delay=REF_DELAY)
    loop = paper_loop("state-feedback", params=P, tuning=T, reference=ref, x0=(averaged_start_flux(P, T), 0.0, 0.0))
    names = ["u", "i", "q", "lam", "p"]
    res = loop.run(duration, PERIOD / ticks, engine=engine, record=names)
    return {"t": res.t, **{n: np.asarray(res[n], dtype=float) for n in names}}


def quantize(x: np.ndarray, full_scale: float, bits: int = BITS) -> np.ndarray:
    """A mid-tread ``bits``-bit ADC of range ``[-full_scale, full_scale)``: ``lsb * clip(round(x / lsb))``.

    Parameters
    ----------
    x : ndarray
        The analog values.
    full_scale : float
        Half the range.
    bits : int
        Resolution; ``lsb = 2 full_scale / 2**bits``.

    Returns
    -------
    ndarray
        The quantized values (saturated at the ends of the range).

    Examples
    --------
    >>> quantize(np.array([0.1, -0.3, 9.0]), 0.25).tolist()  # LSB 2^-13 A
    [0.0999755859375, -0.25, 0.2498779296875]
    """
    lsb = 2.0 * full_scale / 2**bits
    codes = np.clip(np.round(np.asarray(x, dtype=float) / lsb), -(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
    return codes * lsb


def add_artefacts(
    truth: dict,
    seed: int = SEED,
    ticks: int = TICKS,
    drops: int = DROPS,
    noise: float = NOISE,
    jitter: bool = True,
    quantized: bool = True,
) -> dict:
    """Sample ``truth`` (on the grid of :func:`simulate_truth`) as the rig's logger would.

    Parameters
    ----------
    truth : dict
        ``t``, ``u``, ``i``, ``q`` on a grid of ``ticks`` steps per nominal period.
    seed : int
        The seed of every draw (jitter, then the dropped rows, then the noise).
    ticks : int
        Grid steps per nominal sample period.
    drops : int
        Samples dropped (distinct rows, at least 50 rows from either end; fewer than :data:`DROPS`: the
        first ones of the default's draw).
    noise : float
        Half-width of the uniform current noise [A].
    jitter : bool
        Jitter the clock (False: every sample on its nominal time; the jitter is drawn anyway, so that
        the other draws stay those of the default).
    quantized : bool
        Pass ``u`` and ``i`` through the ADCs.

    Returns
    -------
    dict
        ``t``, ``u``, ``i``, ``q`` (float64) and ``meta`` (a JSON string: what was done, the
        dropped rows' nominal indices, the jitter in ticks).
    """
    rng = np.random.default_rng(seed)
    n_grid = truth["t"].size
    n = (n_grid - 1) // ticks  # nominal samples 0..n-1 (the last one's jitter stays on the grid)
    ticks_off = np.clip(np.round(rng.normal(0.0, JITTER_TICKS, n)), -MAX_JITTER_TICKS, MAX_JITTER_TICKS).astype(int)
    ticks_off[0] = max(ticks_off[0], 0)  # nothing is sampled before t = 0
    if not jitter:
        ticks_off[:] = 0
    # as many rows drawn as the default drops, whatever ``drops``: the noise draws follow the same state
    dropped = np.sort(rng.choice(np.arange(50, n - 50), size=max(drops, DROPS), replace=False)[:drops])
    keep = np.setdiff1d(np.arange(n), dropped)
    idx = ticks * keep + ticks_off[keep]
    i = truth["i"][idx] + rng.uniform(-noise, noise, idx.size)
    meta = {
        "what": "studies.recording: the paper's loop in state feedback, sampled with a rig's artefacts",
        "seed": int(seed),
        "nominal_period_s": float(truth["t"][ticks] - truth["t"][0]),
        "jitter_tick_s": float(truth["t"][1] - truth["t"][0]),
        "jitter_ticks_std": JITTER_TICKS if jitter else 0.0,
        "jitter_ticks_max": MAX_JITTER_TICKS if jitter else 0,
        "dropped_nominal_samples": [int(k) for k in dropped],
        "current_noise_A": noise,
        "current_adc": {"bits": BITS, "range_A": I_RANGE} if quantized else None,
        "voltage_adc": {"bits": BITS, "range_V": U_RANGE} if quantized else None,
        "plant": {
            "m": SIMULATION_PARAMS.m,
            "g": SIMULATION_PARAMS.g,
            "R": SIMULATION_PARAMS.R,
            "c": SIMULATION_PARAMS.c,
            "k": SIMULATION_PARAMS.k,
        },  # fmt: skip
        "probing": {"A0": SIMULATION_TUNING.A0, "eps": SIMULATION_TUNING.eps},
    }
    return {
        "t": np.asarray(truth["t"][idx], dtype=float),
        "u": quantize(truth["u"][idx], U_RANGE) if quantized else np.asarray(truth["u"][idx], dtype=float),
        "i": quantize(i, I_RANGE) if quantized else i,
        "q": np.asarray(truth["q"][idx], dtype=float),
        "meta": json.dumps(meta, sort_keys=True),
    }


def make_recording(seed: int = SEED, duration: float = DURATION, **artefacts) -> dict:
    """:func:`add_artefacts` of :func:`simulate_truth`: the shipped recording for the defaults.

    Parameters
    ----------
    seed : int
        The artefacts' seed.
    duration : float
        Simulated time [s].
    **artefacts
        ``drops``, ``noise``, ``jitter``, ``quantized`` of :func:`add_artefacts` (the ablations of
        docs/replay.md).

    Returns
    -------
    dict
        The columns and ``meta``.
    """
    return add_artefacts(simulate_truth(duration), seed, **artefacts)


def write_npz(path: str | Path, arrays: dict) -> None:
    """An uncompressed-header, deflated ``.npz`` with fixed time stamps: the same arrays give the same bytes.

    ``numpy.savez_compressed`` stamps each member with the current time; this writer does not.

    Parameters
    ----------
    path : str or Path
        The file written.
    arrays : dict
        Name -> array (strings become unicode arrays, which ``np.load(allow_pickle=False)`` reads).
    """
    with zipfile.ZipFile(path, "w") as zf:
        for name, value in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue(), compresslevel=9)


def write_csv(path: str | Path, rec: dict) -> None:
    """``t,u,i,q`` with a header, 17 significant digits (round-trips float64), ``meta`` as a ``#`` comment.

    Parameters
    ----------
    path : str or Path
        The file written.
    rec : dict
        The columns and ``meta`` of :func:`add_artefacts`.
    """
    cols = [c for c in ("t", "u", "i", "q") if c in rec]
    lines = [f"# {rec['meta']}"] if "meta" in rec else []
    lines.append(",".join(cols))
    data = np.column_stack([rec[c] for c in cols])
    lines += [",".join(repr(float(v)) for v in row) for row in data]
    Path(path).write_text("\n".join(lines) + "\n")


def save_recording(path: str | Path, rec: dict) -> Path:
    """Write ``rec`` as ``.npz`` (:func:`write_npz`) or ``.csv`` (:func:`write_csv`), by the extension.

    Parameters
    ----------
    path : str or Path
        Ends in ``.npz`` or ``.csv``.
    rec : dict
        The columns and ``meta``.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    if path.suffix == ".npz":
        write_npz(path, rec)
    elif path.suffix == ".csv":
        write_csv(path, rec)
    else:
        raise ValueError(f"save_recording: {path}: the extension must be .npz or .csv, got {path.suffix!r}")
    return path


def main(argv: list[str] | None = None) -> None:
    """``python -m studies.recording OUT [--seed N] [--duration S] [--noise A] [--drops N] [--no-jitter] [--no-adc]``.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(prog="python -m studies.recording", description=__doc__.split("\n")[0])
    ap.add_argument("out", help="the file written (.npz or .csv)")
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--duration", type=float, default=DURATION)
    ap.add_argument("--noise", type=float, default=NOISE, help="half-width of the uniform current noise [A]")
    ap.add_argument("--drops", type=int, default=DROPS, help="dropped samples")
    ap.add_argument("--no-jitter", action="store_true", help="every sample on its nominal time")
    ap.add_argument("--no-adc", action="store_true", help="u and i not quantized")
    args = ap.parse_args(argv)
    rec = make_recording(
        args.seed,
        args.duration,
        drops=args.drops,
        noise=args.noise,
        jitter=not args.no_jitter,
        quantized=not args.no_adc,
    )
    path = save_recording(args.out, rec)
    print(f"{path}: {path.stat().st_size} bytes")


if __name__ == "__main__":
    main()
