"""Study ``robustness`` on tiny settings: its files, its cases, and numbers with physical tolerances."""

from __future__ import annotations

import json
import math

import pytest

from studies.metrics import LEVEL, Estimate
from studies.registry import run_study
from studies.robustness import SETTINGS, breaking_points, cases, points, summarize, why_broken
from studies.settings import SettingError

TINY = {
    "seeds": 2,
    "noise_grid": [0.0, 0.003],
    "hold_grid": ["step"],
    "R0_grid": [1.0],
    "heating_grid": [0.0],
    "k_grid": [1.0, 1.1],
    "m_grid": [1.0],
    "A0_grid": [1.0],
    "eps_grid": [1.0],
    "horizon": 1.5,
    "window": [1.0, 1.5],
    "ref": [0.5, 4.0],
    "kf_horizon": 0.2,
    "kf_window": [0.1, 0.2],
    "t_final": 2.5,
    "ukf_points": [],
}


def _e(value: float, n: int = 20) -> Estimate:
    return Estimate(value, value, value, LEVEL, n)


def test_every_point_has_every_seed_and_noise_free_seeds_share_one_run():
    s = SETTINGS.resolve({})
    todo = cases(s)
    pts = points(s)
    assert set(pts) == {"noise", "hold", "R0", "heating", "k", "m", "A0", "eps"}
    per: dict = {}
    for _, label, group, case in todo:
        per.setdefault((label, group), []).append(case)
    for (label, group), cs in per.items():
        assert len(cs) == s["seeds"] == 20, (label, group)
    # no noise: the 20 seeds are one run (one key), computed once by the sweep
    keys = {json.dumps(c.key, sort_keys=True, default=str) for c in per[("noise=0.0", "observers")]}
    assert len(keys) == 1
    # by default both filters run everywhere; ukf_points cuts the UKF to the points named
    everywhere = {lab for lab, g in per if g == "observers"}
    assert {lab for lab, g in per if g == "ukf"} == {lab for lab, g in per if g == "ekf"} == everywhere
    cut = {
        lab for _, lab, g, _ in cases(SETTINGS.resolve({"ukf_points": ["base", "noise=0.01", "R0=0.5"]})) if g == "ukf"
    }
    assert cut == {"noise=0.0002", "noise=0.01", "R0=0.5"}


def test_a_kalman_period_off_the_step_grid_is_refused():
    with pytest.raises(SettingError, match="kf_period"):
        SETTINGS.resolve({"kf_period": 0.25})
    with pytest.raises(SettingError, match="ukf_points"):
        SETTINGS.resolve({"ukf_points": ["nosie=0.01"]})
    with pytest.raises(SettingError, match="kf_horizon"):
        SETTINGS.resolve({"kf_window": [0.25, 0.6]})
    with pytest.raises(SettingError, match="noise_grid"):
        SETTINGS.resolve({"noise_grid": [-0.001]})


def _runs(q: float, n_ok: int = 20, n: int = 20, spread: float = 0.0) -> list[dict]:
    """Runs of the adaptive observer: ``q`` [mm] (``spread`` apart from seed to seed), ``n_ok`` of ``n`` worked."""
    return [
        {"adaptive.ok": j < n_ok, "adaptive.q_rms": q + spread * (j - n / 2), "adaptive.lam_rms": 1.0,
         "adaptive.R_err": 0.0}
        for j in range(n)
    ]  # fmt: skip


def test_breaking_point_is_the_first_broken_value_on_each_side():
    s = SETTINGS.resolve({"k_grid": [0.9, 0.95, 1.0, 1.05, 1.1]})
    summary = {}
    for v in s["k_grid"]:
        summary[(f"k={v}", "adaptive")] = summarize(_runs(0.1 + abs(v - 1.0) * 6), "adaptive", s)  # 0.4, 0.7 mm
    summary[("k=0.9", "adaptive")] = summarize(_runs(0.7, n_ok=10), "adaptive", s)
    e = summary[("k=0.9", "adaptive")]
    assert e["ok"].value == 0.5 and e["over"] == 20 and e["q"].n == 10
    rows = [r for r in breaking_points(s, summary) if r["axis"] == "k"]
    assert len(rows) == 1
    row = rows[0]
    assert row["broken at"] == "0.9, 1.1"  # 0.4 mm is below the 0.5 mm threshold
    assert row["first break below"].startswith("0.9: 10/20 failed; q error 0.7")
    assert row["first break above"] == "1.1: q error 0.7 [0.7, 0.7]"
    # one seed in twenty far off: the mean breaks, and the reason says it is one seed
    runs = _runs(0.1)
    runs[3]["adaptive.q_rms"] = 100.0
    why = why_broken(summarize(runs, "adaptive", s), "adaptive", s)
    assert why.endswith("1/20 seeds over; its interval spans the threshold")
    lost = {"ok": _e(0.0), "over": 20, "track": Estimate(math.nan, math.nan, math.nan, LEVEL, 0)}
    assert why_broken(lost, "scheme", s) == "20/20 lost"


@pytest.mark.slow
def test_tiny_study_files_and_physics(tmp_path):
    out = run_study("robustness", tmp_path / "r", TINY, jobs=1, progress=False)
    for name in ("summary.json", "report.md", "errors.png", "flux.png", "held.png"):
        assert (out / name).is_file(), name
    head = json.loads((out / "summary.json").read_text())["headline"]
    pts = head["points"]
    # the EKF, knowing the model, estimates the position far better than the signal-injection observers
    for label in ("noise=0.0", "noise=0.003"):
        assert pts[f"{label} | ekf"]["q"]["value"] < 0.2 * pts[f"{label} | adaptive"]["q"]["value"]
    # the current noise adds to each observer's error
    for name in ("adaptive", "sliding", "ekf"):
        assert pts[f"noise=0.003 | {name}"]["q"]["value"] > pts[f"noise=0.0 | {name}"]["q"]["value"]
    # without noise, the seeds give one run: a zero-width interval
    q = pts["noise=0.0 | adaptive"]["q"]
    assert q["low"] == pytest.approx(q["value"]) and q["n"] == 2
    # a 10 % error in k scales y = -k i in the observer's model, hence its virtual output: a bias of about
    # 10 % of |q - c| (here 5 to 6 mm): 0.3 to 0.8 mm
    assert 0.3 < pts["k=1.1 | adaptive"]["q"]["value"] < 0.9
    # claim 2: with the paper's noise drawn every step the sliding window's position error is the larger
    c2 = {r["point"]: r for r in head["claim2"]}
    assert c2["noise=0.003"]["sliding / adaptive, q"]["value"] > 1.1
    # the scheme holds every seed at the paper's noise
    assert pts["noise=0.003 | scheme"]["ok"]["value"] == 1.0
    assert "## Breaking points" in (out / "report.md").read_text()
