"""The studies command line and the bookkeeping every study shares."""

import json

import numpy as np
import pytest

from studies import STUDIES, run_study
from studies.__main__ import main
from studies.common import StudyContext, parse_settings
from studies.settings import Setting, SettingError, Settings


def test_list_names_every_study(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in STUDIES:
        assert name in out


def test_unknown_study_suggests_close_name():
    with pytest.raises(SystemExit, match="did you mean 'operators'"):
        run_study("operator", "/nonexistent")


def test_settings_parse_json_values():
    assert parse_settings(["a=1", "b=[1, 2]", "c=text"]) == {"a": 1, "b": [1, 2], "c": "text"}
    with pytest.raises(SettingError, match="key=value"):
        parse_settings(["novalue"])


def test_setting_type_is_checked():
    with pytest.raises(SettingError, match="setting 'n' = 'abc': expected int"):
        Settings(Setting("n", 3, "a count")).resolve({"n": "abc"})


def test_cached_runs_survive_an_interruption(tmp_path):
    calls = []

    def compute():
        calls.append(1)
        return {"y": np.arange(3.0)}

    ctx = StudyContext("x", tmp_path, {})
    ctx.cached({"seed": 1}, compute)
    # a new process (a new context on the same folder) finds the finished run and does not recompute it
    again = StudyContext("x", tmp_path, {}).cached({"seed": 1}, compute)
    assert calls == [1]
    np.testing.assert_array_equal(again["y"], np.arange(3.0))
    StudyContext("x", tmp_path, {}).cached({"seed": 2}, compute)
    assert calls == [1, 1]


@pytest.mark.slow
def test_operators_study_removes_probing_over_whole_periods(tmp_path):
    out = run_study("operators", tmp_path, {"t_final": 0.2, "w_over_eps": [0.5, 1.0, 2.0]})
    summary = json.loads((out / "summary.json").read_text())
    head = summary["headline"]
    # rounding level: the window integral of whole sine periods cancels to ~1e-14 of A0
    assert head["max_residual_whole_periods"] < 1e-10
    # off the notches the residual follows |sinc| (sqrt(2) RMS over whole periods is exact for a sine)
    assert head["max_residual_deviation_from_sinc"] < 1e-6
    assert summary["versions"]["numpy"] == np.__version__
    assert (out / "wzoh_notch.png").exists() and (out / "report.md").read_text().startswith("# Study `operators`")
