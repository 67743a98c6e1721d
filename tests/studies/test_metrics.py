"""The studies' metrics (``studies/metrics.py``) on signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from studies import metrics as M


def test_hold_phases_and_steady_windows():
    assert M.hold_phases(9.0, 1.0, 4.0) == [(1.0, 3.0), (3.0, 5.0), (5.0, 7.0), (7.0, 9.0)]
    assert M.steady_windows(5.0, 1.0, 4.0, 1.0) == [(2.0, 3.0), (4.0, 5.0)]
    assert M.steady_windows(1.5, 1.0, 4.0, 1.0) == []  # no complete phase after the first


def test_a_window_is_half_open_up_to_rounding():
    dt = 0.1
    t = np.arange(31) * dt  # 3 * 0.1 = 0.30000000000000004: inside [0.3, ...) up to its rounding
    m = M.window_mask(t, [(0.3, 0.5)])
    assert np.flatnonzero(m).tolist() == [3, 4]
    assert M.after(t, 0.3)[3] and not M.after(t, 0.3)[2]


def test_statistics_over_no_sample_are_nan():
    e = np.arange(4.0)
    none = np.zeros(4, bool)
    assert all(math.isnan(v) for v in M.error_stats(e, none).values())
    assert math.isnan(M.rms(e, none))
    assert M.error_stats(np.array([1.0, -3.0]), np.ones(2, bool)) == {"rms": math.sqrt(5.0), "bias": -1.0, "max": 3.0}
    assert all(math.isnan(v) for v in M.steady_state(np.arange(3.0), e[:3], [(5.0, 6.0)]))


def test_convergence_time_settles_after_the_last_excursion():
    t = np.linspace(0.0, 1.0, 11)
    err = np.where(t < 0.35, -1.0, 0.0)
    err[7] = -0.1  # a 10 % excursion at t = 0.7
    assert M.entry_time(t, err, 0.05) == pytest.approx(0.4)
    assert M.convergence_time(t, err, 0.05) == pytest.approx(0.8)
    assert M.convergence_time(t, np.zeros_like(t), 0.05) == 0.0  # inside from the start: t[0]


def test_not_reached_is_nan_for_every_convergence_helper():
    t = np.arange(0.0, 1.0, 1e-3)
    assert math.isnan(M.convergence_time(t, np.ones_like(t), 0.1))  # never inside
    late = np.where(t < 0.999, 0.0, 1.0)
    assert math.isnan(M.convergence_time(t, late, 0.1))  # outside at the end
    assert math.isnan(M.entry_time(t, np.ones_like(t), 0.1))
    assert math.isnan(M.convergence_time(t[:0], t[:0], 0.1))  # no sample
    # a non-finite error is outside the band: a filter that failed has not converged
    failed = np.where(t < 0.5, 0.0, np.nan)
    assert math.isnan(M.convergence_time(t, failed, 0.1))
    assert math.isnan(M.convergence_time(t, failed, 0.1, window=0.01))


def test_convergence_of_the_trailing_mean_up_to_an_end():
    t = np.arange(0.0, 1.0, 1e-3)
    e = np.where(t < 0.3, 1.0, 0.0)
    # the 10 ms trailing mean drops to <= 0.1 once 9 of its 10 samples are past 0.3 s
    assert M.convergence_time(t, e, 0.1, window=0.01, until=1.0) == pytest.approx(0.309, abs=1.5e-3)
    e[900] = 50.0  # a late excursion resets it ...
    assert M.convergence_time(t, e, 0.1, window=0.01, until=1.0) == pytest.approx(0.910, abs=1.5e-3)
    # ... unless it comes after the end the band must hold to
    assert M.convergence_time(t, e, 0.1, window=0.01, until=0.8) == pytest.approx(0.309, abs=1.5e-3)
    # a ripple around zero is inside on average, not sample by sample
    ripple = 0.5 * np.sign(np.sin(2 * np.pi * 100 * t))
    assert math.isnan(M.convergence_time(t, ripple, 0.1))
    assert M.convergence_time(t, ripple, 0.1, window=0.01) < 0.05


def test_moving_average_and_rms_over_whole_periods():
    t = np.arange(0.0, 1.0, 1e-3)
    x = 2.0 + np.sin(2 * np.pi * 50 * t)  # 20 samples per period
    np.testing.assert_allclose(M.moving_average(t, x, 0.02)[19:], 2.0, atol=1e-12)
    assert M.moving_average(t, x, 0.02)[0] == x[0]  # the mean so far
    s = np.sin(2 * np.pi * 50 * t)
    np.testing.assert_allclose(M.moving_rms(t, s, 0.02)[19:], 1 / math.sqrt(2), rtol=1e-12)
    assert M.sine_amplitude(3.0 * s) == pytest.approx(3.0, rel=1e-12)


def test_tones_and_spectra():
    t = np.arange(0.0, 2.0, 1e-3)
    x = 0.3 * np.cos(2 * np.pi * 5 * t + 0.4) + 0.1 * np.sin(2 * np.pi * 120 * t)
    assert M.lock_in(t, x, 5.0) == pytest.approx(0.3 * np.exp(0.4j), abs=1e-4)
    assert M.peak_frequency(t, x, 0.0) == pytest.approx(5.0, abs=0.5)
    assert math.isnan(M.peak_frequency(t, x, 1.999))  # fewer than 8 samples
    a5, a120 = M.amplitudes(t, x, [5.0, 120.0], 0.0, 2.0)
    assert a5 == pytest.approx(0.3, rel=1e-9) and a120 == pytest.approx(0.1, rel=1e-9)
    f, a = M.amplitude_spectrum(t, x, np.ones_like(t, bool))
    assert f[np.argmax(a)] == pytest.approx(5.0, abs=0.5) and a.max() == pytest.approx(0.3, rel=0.02)
    db, deg = M.error_db_deg(1.1 * np.exp(0.1j), 1.0)
    assert db == pytest.approx(20 * math.log10(1.1)) and deg == pytest.approx(math.degrees(0.1))


def test_loss_names_the_first_of_the_fall_and_the_magnet():
    t = np.arange(5.0)
    kept = {"t": t, "q": np.zeros(5), "_stop_t": math.nan, "_stop_msg": ""}
    assert M.loss(kept, -1.0) == (None, "kept")
    magnet = dict(kept, _stop_t=3.0, _stop_msg="LevitatedBall: the ball reached the magnet")
    assert M.loss(magnet, -1.0) == (3.0, "reached the magnet")
    fell_first = dict(magnet, q=np.array([0.0, 0.0, -2.0, 0.0, 0.0]))
    assert M.loss(fell_first, -1.0) == (2.0, "fell below -1000 mm")


def test_means_over_seeds_keep_or_leave_out_nan_as_documented():
    assert math.isnan(M.seed_mean([1.0, math.nan]))  # a time not reached in one seed: not reached
    assert M.defined_mean([1.0, math.nan, 3.0]) == 2.0  # a number a lost run does not have
    assert M.defined_max([1.0, math.nan, 3.0]) == 3.0
    assert math.isnan(M.defined_mean([math.nan]))


def test_mean_ci_is_the_student_t_interval():
    v = [1.0, 2.0, 4.0, 7.0]
    e = M.mean_ci(v)
    half = stats.t.ppf(0.975, 3) * np.std(v, ddof=1) / 2.0  # sqrt(4) = 2
    assert (e.value, e.n, e.level) == (3.5, 4, 0.95)
    assert e.low == pytest.approx(3.5 - half, rel=1e-12) and e.high == pytest.approx(3.5 + half, rel=1e-12)
    assert M.mean_ci(v, 0.99).high > e.high  # wider at a higher level
    one = M.mean_ci([2.0])
    assert one.value == 2.0 and math.isnan(one.low) and math.isnan(one.high)  # no spread from one seed
    assert math.isnan(M.mean_ci([1.0, math.nan]).value)
    assert format(e, ".2f") == f"3.50 [{e.low:.2f}, {e.high:.2f}]"
    assert e.as_dict() == {"value": 3.5, "low": e.low, "high": e.high, "level": 0.95, "n": 4}


def test_mean_ci_covers_the_mean_at_its_level():
    # 2000 samples of 4 seeds from a normal law: the 95 % interval holds the true mean in 95 % of them,
    # binomial standard deviation sqrt(0.95 * 0.05 / 2000) = 0.5 %: 93.5-96.5 % is 3 sigma
    rng = np.random.default_rng(1)
    hits = [e.low <= 1.0 <= e.high for e in (M.mean_ci(rng.normal(1.0, 0.3, 4)) for _ in range(2000))]
    assert 0.935 < np.mean(hits) < 0.965


def test_ratio_ci_is_seeded_and_brackets_the_ratio():
    rng = np.random.default_rng(3)
    a = rng.normal(2.0, 0.2, 8)
    b = a / 2.0 + rng.normal(0.0, 0.02, 8)  # B follows A, seed by seed
    e = M.ratio_ci(a, b)
    assert e.value == pytest.approx(np.mean(a) / np.mean(b), rel=1e-15)
    assert e.low < e.value < e.high
    assert M.ratio_ci(a, b) == e and M.ratio_ci(a, b, seed=1) != e  # its own seed decides
    # pairing removes what the seeds share: b follows a here, so the paired interval is the narrower
    unpaired = M.ratio_ci(a, b, paired=False)
    assert e.high - e.low < unpaired.high - unpaired.low
    # equal samples give a ratio of exactly 1 in every resample
    same = M.ratio_ci(a, a)
    assert same.value == same.low == same.high == 1.0
    assert math.isnan(M.ratio_ci([2.0], [1.0]).low)
    with pytest.raises(ValueError, match=r"paired samples need as many values in a \(2\) as in b \(3\)"):
        M.ratio_ci([1.0, 2.0], [1.0, 2.0, 3.0])
