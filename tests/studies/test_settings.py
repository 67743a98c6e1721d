"""The studies' settings: declared once per study, checked strictly before anything runs, listed by the CLI."""

from __future__ import annotations

import re
import typing
from pathlib import Path

import pytest

from studies import STUDIES, SettingError, run_study
from studies.__main__ import main
from studies.common import StudyContext
from studies.registry import study_module
from studies.settings import ENGINE, Setting, Settings, describe, each, positive


def _refused(name: str, settings, tmp_path: Path, match: str) -> None:
    """``settings`` are refused with ``match`` before the study runs: it has not even made its output folder."""
    out = tmp_path / "out"
    with pytest.raises(SettingError, match=match):
        run_study(name, out, settings)
    assert not out.exists()


def test_an_unknown_setting_is_an_error_listing_the_valid_ones(tmp_path):
    valid = ", ".join(s.name for s in study_module("operators").SETTINGS)
    _refused("operators", {"bogus_key": 1}, tmp_path, rf"operators: unknown setting 'bogus_key'; valid: {valid}$")
    _refused(
        "operators", {"stpes_per_period": 1}, tmp_path, r"'stpes_per_period' \(did you mean 'steps_per_period'\?\)"
    )


def test_the_command_line_refuses_a_bad_setting_with_exit_2(tmp_path, capsys):
    assert main(["run", "operators", "--out", str(tmp_path / "out"), "--set", "bogus_key=1"]) == 2
    assert "unknown setting 'bogus_key'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("given", "match"),
    [
        (["n=1.5"], r"setting 'n' = 1.5: expected int, got float"),
        (["n=true"], r"setting 'n' = True: expected int, got bool"),
        (["A0=true"], r"setting 'A0' = True: expected float, got bool"),
        (['A0="1"'], r"setting 'A0' = '1': expected float, got str"),
        (['w_over_eps=[1, "a"]'], r"setting 'w_over_eps' = \[1, 'a'\]: \[1\]: expected float, got str"),
        (["w_over_eps=[paper]"], r"expected list of float, got str \(--set reads its values as JSON"),
        (["t_final=NaN"], r"expected a finite float, got nan"),
    ],
)
def test_types_are_strict(tmp_path, given, match):
    _refused("operators", given, tmp_path, match)


def test_a_whole_float_is_an_int_and_an_int_a_float():
    values = study_module("operators").SETTINGS.resolve({"n": 2.0, "A0": 2, "w_over_eps": [1, 2]})
    assert values["n"] == 2 and type(values["n"]) is int
    assert values["A0"] == 2.0 and type(values["A0"]) is float
    assert values["w_over_eps"] == [1.0, 2.0] and all(type(v) is float for v in values["w_over_eps"])


@pytest.mark.parametrize(
    ("variants", "match"),
    [
        (["paper", "rset"], r"\[1\]: 'rset' is not 'paper' \| 'averaged-start' \| 'rest' \(did you mean 'rest'\?\)"),
        (["papr"], r"\[0\]: 'papr' is not .*\(did you mean 'paper'\?\)"),
    ],
)
def test_a_choice_outside_its_set_is_refused(tmp_path, variants, match):
    _refused("paper-observer", {"variants": variants}, tmp_path, match)


@pytest.mark.parametrize(
    ("name", "settings", "match"),
    [
        ("operators", {"A0": 0}, r"setting 'A0' = 0.0: must be > 0"),
        ("operators", {"steps_per_period": 0}, r"setting 'steps_per_period' = 0: must be > 0"),
        (
            "operators",
            {"steps_per_period": 7},
            r"'w_over_eps' and 'steps_per_period' = 7: the WZOH windows \[0.5, 0.75, 1.25, 1.5, 2.5\] eps are not "
            r"whole numbers of steps.*e.g. steps_per_period = 8",
        ),
        ("operators", {"w_over_eps": []}, r"setting 'w_over_eps' = \[\]: must be non-empty"),
        ("operators", {"w_over_eps": [0.5, 1.5]}, r"holds no whole number of probing periods"),
        ("operators", {"t_final": 0.05}, r"setting 't_final' = 0.05 s: .* t_final must be >= 0.09 s"),
        ("operators", {"t_final": 0.20001}, r"setting 't_final': 0.20001 s is 3600.18 steps .* 0.2 or"),
        ("paper-observer", {"t_final": 2.0}, r"setting 't_final' = 2 s holds no complete phase.*must be >= 3 s"),
        ("paper-observer", {"steps_per_period": 10}, r"setting 'steps_per_period' = 10: .*needs at least 20"),
        ("paper-observer", {"steps_per_period": 20}, r"setting 'noise_periods' \(steps_per_period 20\): 0.0001 s"),
        ("paper-observer", {"variants": [], "figure_noise_period": 0.2}, r"setting 'figure_noise_period' = 0.2"),
        ("paper-observer", {"noise_periods": ["stpe"]}, r"'stpe' is not 'step' \(did you mean 'step'\?\)"),
        ("paper-observer", {"ref_period": 0}, r"setting 'ref_period' = 0.0: must be > 0"),
        ("paper-sensorless", {"engage_at": 9.0}, r"setting 'engage_at' = 9 s: .*before t_final = 9 s"),
        ("linear", {"t_sim": 2.0}, r"the lock-in window of 0 s must hold a whole period of the slowest tone"),
        ("linear", {"freqs_hz": []}, r"setting 'freqs_hz' = \[\]: must be non-empty"),
        (
            "linear",
            {"engine": "fast"},
            r"setting 'engine' = 'fast': 'fast' is not 'auto' \| 'compiled' \| 'interpreted'",
        ),
        ("baselines", {"estimators": ["ukff"]}, r"'ukff' is not .*did you mean 'ukf'"),
        (
            "baselines",
            {"bands": {"q": 1.0}},
            r"setting 'bands' = \{'q': 1.0\}: must be a dict with the keys q, lam, p, R",
        ),
        ("baselines", {"figure_seed": 5}, r"setting 'figure_seed' = 5: the figures' seed must be one of seeds"),
        ("baselines", {"kf_period": 1e-4}, r"setting 'kf_period': 0.0001 s is 0.9 steps"),
        ("sensorless", {"dt": 3e-4}, r"setting 'dt' = 0.0003: SensorlessTuning: d = 0.01 s is 33.3333 steps"),
        ("sensorless", {"linear_analysis": 1}, r"setting 'linear_analysis' = 1: expected bool, got int"),
        (
            "sensorless",
            {"resistances": [2.52, -1]},
            r"setting 'resistances' = \[2.52, -1.0\]: \[1\] = -1.0 must be > 0",
        ),
        ("bench", {"chain_dt": 3e-3}, r"setting 'chain_t' \(with chain_dt\): 10 s is 3333.33 steps"),
    ],
)
def test_each_study_checks_its_settings_before_any_run(tmp_path, name, settings, match):
    _refused(name, settings, tmp_path, rf"^{re.escape(name)}: .*{match}")


@pytest.mark.parametrize("name", list(STUDIES))
def test_each_study_declares_every_setting_it_reads(name):
    module = study_module(name)
    declared = {s.name for s in module.SETTINGS}
    module.SETTINGS.resolve({}, study=name)  # the defaults pass the study's own checks
    read = set(re.findall(r"ctx\.setting\(\"(\w+)\"\)", Path(module.__file__).read_text()))
    assert read <= declared, sorted(read - declared)
    for s in module.SETTINGS:
        assert s.meaning and describe(s.type)


@pytest.mark.parametrize("name", list(STUDIES))
def test_show_and_run_help_list_every_setting(name, capsys):
    assert main(["show", name]) == 0
    shown = capsys.readouterr().out
    with pytest.raises(SystemExit) as stop:
        main(["run", name, "--help"])
    assert stop.value.code == 0
    helped = capsys.readouterr().out
    assert "--set KEY=VALUE" in helped
    for s in study_module(name).SETTINGS:
        for text in (shown, helped):
            assert f"  {s.name} = " in text and describe(s.type) in text and s.meaning in text, s.name


def test_the_context_reads_the_validated_values(tmp_path):
    settings = Settings(
        Setting("n", 5, "seeds per case", check=positive), Setting("xs", [1.0], "x", check=each(positive))
    )
    ctx = StudyContext("demo", tmp_path, settings.resolve({"n": 3.0}, study="demo"))
    assert ctx.setting("n") == 3 and ctx.setting("xs") == [1.0]
    assert ctx.used == {"n": 3, "xs": [1.0]}  # the summary records every setting
    with pytest.raises(KeyError, match="study 'demo' reads the setting 'm', which its SETTINGS do not declare"):
        ctx.setting("m")
    # the declaration's default is not shared with (nor changed by) a study that mutates its value
    ctx.setting("xs").append(2.0)
    assert settings.resolve({})["xs"] == [1.0]


def test_a_declaration_needs_a_type_it_can_check():
    with pytest.raises(TypeError, match="setting 'mixed': cannot infer a type from the default"):
        Setting("mixed", ["step", 0.1], "noise periods")
    with pytest.raises(SettingError, match="setting 'n' = 0: must be > 0"):
        Setting("n", 0, "a count", check=positive)  # a default that breaks its own rule


def test_engine_choices_are_the_simulators():
    from systems.simulate import ENGINES

    assert typing.get_args(ENGINE) == tuple(ENGINES)
