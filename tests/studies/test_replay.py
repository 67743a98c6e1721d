"""The replay study: the shipped recording, its generator, the checks of bad files, the timing of a held
replay, and the study on a short stretch of the recording."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from blocks.maglev import SIMULATION_PARAMS as P
from blocks.playback import Playback
from studies import recording as R
from studies import run_study
from studies.recording_file import RecordingError, load_recording, sample_timing
from studies.replay import SETTINGS, lateness
from studies.settings import SettingError
from systems import simulate
from systems.maglev.observer import SIMULATION_TUNING as TU

T = TU.eps / 20


def synthetic_truth(n_periods: int = 400) -> dict:
    """A smooth ``u``, ``i``, ``q`` on the generator's grid (``TICKS`` steps per nominal period)."""
    t = np.arange(n_periods * R.TICKS + 1) * (T / R.TICKS)
    w = 2 * math.pi / TU.eps
    return {
        "t": t,
        "u": 0.2 + np.sin(w * t),
        "i": 0.08 + 4e-4 * np.cos(w * t),
        "q": -5e-4 * np.sin(2 * math.pi * t),
    }


def test_shipped_recording_is_small_and_has_its_artefacts():
    assert R.SHIPPED.stat().st_size <= 200_000
    rec = load_recording(R.SHIPPED)
    meta = json.loads(rec.meta)
    tm = rec.timing
    assert rec.q is not None and rec.t.size == 9000 - 5
    assert tm["period"] == pytest.approx(T, rel=1e-12) and tm["per_probing_period"] == 20
    # the dropped rows, found from the times alone, are the ones the generator dropped
    n = np.round(rec.t / T).astype(int)
    assert sorted(set(range(n[-1] + 1)) - set(n.tolist())) == meta["dropped_nominal_samples"]
    assert tm["dropped"] == 5
    # jitter: whole ticks of T/10, at most 2
    ticks = (rec.t - n * T) / (T / R.TICKS)
    assert np.allclose(ticks, np.round(ticks), atol=1e-6) and np.max(np.abs(ticks)) <= 2 + 1e-6
    assert 0.5 < np.std(ticks) < 1.0
    # 12-bit ADCs: i on multiples of 2^-13 A within +-0.25 A, u of 2^-9 V within +-4 V
    assert np.array_equal(rec.i * 2**13, np.round(rec.i * 2**13)) and np.max(np.abs(rec.i)) < 0.25
    assert np.array_equal(rec.u * 2**9, np.round(rec.u * 2**9)) and np.max(np.abs(rec.u)) < 4.0
    assert -1e-3 < rec.q.min() < -5e-4 and rec.q.max() < 1e-5  # the -1 mm step of the reference


def test_artefacts_are_seeded_bounded_and_written_bitwise(tmp_path):
    truth = synthetic_truth()
    a, b = R.add_artefacts(truth, seed=3), R.add_artefacts(truth, seed=3)
    assert all(np.array_equal(a[k], b[k]) for k in "tuiq") and a["meta"] == b["meta"]
    assert not np.array_equal(a["i"], R.add_artefacts(truth, seed=4)["i"])
    idx = np.round(a["t"] / (T / R.TICKS)).astype(int)
    assert np.array_equal(truth["t"][idx], a["t"]) and np.array_equal(truth["q"][idx], a["q"])
    lsb_i = 2 * R.I_RANGE / 2**R.BITS
    assert np.max(np.abs(a["i"] - truth["i"][idx])) <= R.NOISE + lsb_i / 2 + 1e-15
    assert np.max(np.abs(a["u"] - truth["u"][idx])) <= R.U_RANGE / 2**R.BITS + 1e-15
    assert a["t"].size == 400 - R.DROPS
    p1, p2 = tmp_path / "a.npz", tmp_path / "b.npz"
    R.save_recording(p1, a)
    R.save_recording(p2, b)
    assert p1.read_bytes() == p2.read_bytes()
    with np.load(p1, allow_pickle=False) as z:
        assert all(np.array_equal(z[k], a[k]) for k in "tuiq")


def test_csv_and_npz_give_the_same_columns(tmp_path):
    a = R.add_artefacts(synthetic_truth(), seed=1)
    R.save_recording(tmp_path / "r.csv", a)
    R.save_recording(tmp_path / "r.npz", a)
    c, z = load_recording(tmp_path / "r.csv"), load_recording(tmp_path / "r.npz")
    for k in "tuiq":
        assert np.array_equal(getattr(c, k), getattr(z, k))
    assert c.timing["dropped"] == R.DROPS


def _write(tmp_path, name: str, cols: dict) -> str:
    path = tmp_path / name
    np.savez(path, **cols)
    return str(path)


BAD = {
    "missing": (lambda c: {k: v for k, v in c.items() if k != "i"}, ["missing column", "'i'", "i [A]"]),
    "non-monotonic": (
        lambda c: {**c, "t": np.r_[c["t"][:30], c["t"][29], c["t"][31:]]},
        ["'t'", "row 30", "strictly increasing"],
    ),
    "nan": (lambda c: {**c, "i": np.where(np.arange(c["i"].size) == 17, np.nan, c["i"])}, ["'i'", "row 17", "finite"]),
    "mA": (lambda c: {**c, "i": c["i"] * 1e3}, ["'i'", "row 0", "mA", "10 A"]),
    "negative i": (lambda c: {**c, "i": -c["i"]}, ["'i'", "positive", "sign"]),
    "mV": (lambda c: {**c, "u": c["u"] * 1e3}, ["'u'", "mV", "50 V"]),
    "mm": (lambda c: {**c, "q": c["q"] * 1e3}, ["'q'", "millimetres", "c = 0.005 m"]),
    "ms": (lambda c: {**c, "t": c["t"] * 1e3}, ["'t'", "in ms", "samples per probing period"]),
    "gap": (lambda c: {k: np.r_[v[:100], v[130:]] for k, v in c.items()}, ["'t'", "rows 99-100", "probing period"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_files_get_errors_naming_file_column_row(tmp_path, case):
    good = R.add_artefacts(synthetic_truth(), seed=2)
    cols = {k: good[k] for k in "tuiq"}
    make, words = BAD[case]
    path = _write(tmp_path, "bad.npz", make(cols))
    with pytest.raises(RecordingError) as err:
        load_recording(path)
    msg = str(err.value)
    assert msg.startswith(path)
    for w in words:
        assert w in msg, (w, msg)


def test_settings_name_unknown_observers_and_bad_files(tmp_path):
    with pytest.raises(SettingError, match="did you mean 'ekf'"):
        SETTINGS.resolve({"observers": ["ekff"]}, study="replay")
    with pytest.raises(SettingError, match=re.escape("'linear' is not 'hold' | 'interpolate'")):
        SETTINGS.resolve({"between": "linear"}, study="replay")
    with pytest.raises(SettingError, match="no such file"):
        SETTINGS.resolve({"file": str(tmp_path / "none.npz")}, study="replay")


def test_a_held_replay_shows_each_sample_from_the_first_step_at_or_after_its_time():
    rec = R.add_artefacts(synthetic_truth(150), seed=5, drops=2)
    t, i = rec["t"], rec["i"]
    dt = T / 4
    res = simulate(Playback(t, i, hold=True), 149 * T, dt, engine="interpreted")
    # independent of the engine: the sample held at step k is the last with t_j <= k dt (to rounding)
    j = np.searchsorted(t, res.t + 1e-12, side="right") - 1
    assert np.array_equal(res["block.y"], i[np.maximum(j, 0)])
    late = lateness(t, dt)
    assert np.all(late >= -1e-12) and np.all(late < dt)
    first = np.round((t + late) / dt).astype(int)  # the step each sample first shows at
    keep = first < res.t.size
    changed = np.r_[True, np.diff(i) != 0][keep]
    assert np.array_equal(res["block.y"][first[keep]][changed], i[keep][changed])
    assert sample_timing(t)["dropped"] == 2


@pytest.mark.slow
def test_replay_study_on_the_shipped_recording(tmp_path):
    s = {
        "t_max": 0.25,
        "rms_from": 0.1,
        "engine": "interpreted",
        "observers": ["adaptive", "ekf"],
        "ablation_observers": ["ekf"],
    }
    out = run_study("replay", tmp_path / "replay", s, jobs=0, progress=False)
    summary = json.loads((out / "summary.json").read_text())
    h = summary["headline"]
    for name in ("recording", "position", "resistance"):
        assert (out / f"{name}.png").exists()
    assert (out / "report.md").read_text().startswith("# Study `replay`")
    assert h["recording"]["dropped_samples"] == 1  # the first drop is at nominal sample 525 (0.0875 s)
    assert h["recording"]["probing_amplitude_V"] == pytest.approx(TU.A0, rel=0.01)
    # the EKF on +-3 mA noise: position errors of tens of um (its claimed std is ~1e-5 m)
    assert h["errors"]["ekf"]["rms"] < 1e-4
    # the adaptive observer with the paper's noise white at 6 kHz: errors of the order of a mm, within the gap
    assert 1e-4 < h["errors"]["adaptive"]["rms"] < P.c
    assert h["estimates"]["ekf"]["R"] == pytest.approx(P.R, rel=0.05)
    # the ablation: a fixed-period filter misplaces the jittered samples of the 1 V probing voltage by 14 us RMS,
    # 19 mV RMS of voltage error, against 0.56 mV RMS of the voltage ADC's quantization: the jitter costs it more
    abl = {v: e["ekf"]["rms"] for v, e in h["ablation"].items()}
    assert abl["jitter only"] > 3 * abl["ADCs only"] and abl["jitter only"] > 3 * abl["clean"]
    assert abl["clean"] < 1e-5 < abl["noise only"]  # noise-free and on time: well under the noise's tens of um


@pytest.mark.slow
def test_the_hold_shifts_the_position_estimate_as_its_first_harmonic_predicts():
    """A clean recording (every step of a noise-free loop at dt = T) replayed held into the adaptive
    observer: the hold delays the ripple by T/2 and scales it by sinc(T/eps), so the demodulated
    virtual output is its in-phase part, ``yv cos(omega T / 2) sinc(T / eps)``: ``q_hat`` moves up by
    ``(1 - cos sinc) |yv|`` = 8.2e-5 m against the observer run in the loop. Tolerance 15 %: the
    ripple's own quadrature part (the loop's O(eps^2) response, docs/baselines.md), rotated by the same
    phase, is not in that first-order prediction."""
    from studies.baselines import replay_diagram
    from studies.paper import averaged_start_flux
    from systems.maglev.loops import paper_loop, pulse_reference
    from systems.maglev.observer import AdaptiveObserver

    ref = pulse_reference(low=0.0, high=-1e-3, period=4.0, delay=5.0)  # at rest
    loop = paper_loop("state-feedback", reference=ref, x0=(averaged_start_flux(), 0.0, 0.0))
    res = loop.run(0.6, T, engine="interpreted", record=["q", "u", "i", "obs.q_hat"])
    d = replay_diagram(res.t, res["u"], res["i"], AdaptiveObserver(P, TU), hold=True)
    out = simulate(d, 0.6, T, engine="interpreted", record=["est.q_hat"])
    k = res.t >= 0.4
    shift = np.mean(out["est.q_hat"][k] - res["obs.q_hat"][k])
    yv = np.mean(res["q"][k]) - P.c
    predicted = (1 - math.cos(math.pi * T / TU.eps) * np.sinc(T / TU.eps)) * abs(yv)
    assert predicted == pytest.approx(8.18e-5, rel=1e-2)
    assert shift == pytest.approx(predicted, rel=0.15)


@pytest.mark.slow
def test_the_generator_rewrites_the_shipped_recording_bitwise(tmp_path):
    R.main([str(tmp_path / "rec.npz")])
    assert (tmp_path / "rec.npz").read_bytes() == R.SHIPPED.read_bytes()


def test_csv_errors_name_the_line(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("# a comment\nt,u,i\n0.0,0.1,0.08\n0.001,0.1,abc\n")
    with pytest.raises(RecordingError, match=re.escape(f"{path}: column 'i', line 4: 'abc' is not a number")):
        load_recording(path)


class _Run:
    """What ``studies.baselines.replay_kalman`` reads of a loop's result: ``t`` and the measured signals."""

    def __init__(self, t, u, i):
        self.t, self._d = t, {"u": u, "i_meas": i}

    def __getitem__(self, name):
        return self._d[name]


def test_the_kalman_replay_is_the_baselines_replay_on_a_clean_clock(tmp_path):
    """The first 525 samples of the shipped recording (before its first gap), put on the nominal clock:
    the study's EKF estimate at each sample equals, bitwise, the posterior of the baselines study's own
    replay of the same samples (another path: its own indexing of hits and posteriors)."""
    from studies.baselines import replay_kalman
    from studies.replay import replay_observer

    rec = load_recording(R.SHIPPED)
    n = 525
    t = np.arange(n) * T
    path = tmp_path / "clean.npz"
    R.write_npz(path, {"t": t, "u": rec.u[:n], "i": rec.i[:n], "q": rec.q[:n]})
    s = SETTINGS.resolve({"file": str(path)}, study="replay")
    mine = replay_observer(s, "ekf")
    b = {**s, "kf_period": T, "kf_ratio": 1, "horizon": (n - 1) * T}
    theirs, _, note = replay_kalman(b, "ekf", _Run(t, rec.u[:n], rec.i[:n]))
    assert note == ""
    # theirs[k] is the block's output at hit k, the posterior of hit k - 1 (the last posterior is never output)
    for x in ("q", "lam", "p", "R"):
        assert np.array_equal(mine[x][:-1], theirs[x][1:]), x


def test_a_csv_without_q_gives_estimates_only(tmp_path):
    rec = load_recording(R.SHIPPED)
    k = rec.t <= 0.1
    path = tmp_path / "rig.csv"
    R.write_csv(path, {"t": rec.t[k], "u": rec.u[k], "i": rec.i[k]})
    s = {"file": str(path), "observers": ["ekf"], "rms_from": 0.05}
    out = run_study("replay", tmp_path / "out", s, jobs=0, progress=False)
    h = json.loads((out / "summary.json").read_text())["headline"]
    assert h["recording"]["has_q"] is False and h["errors"] == {}
    assert h["recording"]["dropped_samples"] == 1
    # the EKF started at q0 = 0 with the ball at rest at q = 0: its estimate stays within 0.2 mm
    assert abs(h["estimates"]["ekf"]["q"]) < 2e-4
    report = (out / "report.md").read_text()
    assert "no: estimates only" in report and (out / "position.png").exists()
    assert h["ablation"] == {} and "Not run: it regenerates the shipped recording" in report
