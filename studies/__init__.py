"""Reproducible studies: each writes summary.json, PNG figures and report.md to its output folder."""

from .registry import STUDIES, describe_study, run_study
from .settings import SettingError

__all__ = ["STUDIES", "SettingError", "describe_study", "run_study"]
