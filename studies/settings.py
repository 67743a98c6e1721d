"""What a study can be told: its settings, declared once per study module and checked before any run.

A study module declares, at module level,

.. code-block:: python

    SETTINGS = Settings(
        Setting("n", 10, "the delay in probing periods", check=positive),
        Setting("engine", "auto", "the simulation engine", type=ENGINE),
        check=check_settings,  # what concerns several settings at once
    )

and reads them with ``ctx.setting("n")``. :meth:`Settings.resolve` turns the values a user gave
(``--set key=value``) into the study's full settings before it runs: an unknown name, a value of the
wrong type or one the study cannot run with is a :class:`SettingError` that names the setting and
what would be valid. Types are strict: no ``true`` for an int, no ``1.5`` for an int (``2.0`` is 2),
no string for a number; a float takes an int; lists are checked element by element, and a choice
(``Literal``) must be one of its values.

Examples
--------
>>> from typing import Literal
>>> S = Settings(
...     Setting("n", 5, "seeds per case", check=positive),
...     Setting("variants", ["paper"], "runs", type=list[Literal["paper", "rest"]]),
... )
>>> S.resolve({"n": 2.0})
{'n': 2, 'variants': ['paper']}
>>> S.resolve({"n": 1.5}, study="demo")
Traceback (most recent call last):
...
studies.settings.SettingError: demo: setting 'n' = 1.5: expected int, got float
>>> S.resolve({"variants": ["paper", "rset"]}, study="demo")
Traceback (most recent call last):
...
studies.settings.SettingError: demo: setting 'variants' = ['paper', 'rset']: [1]: 'rset' is not 'paper' | 'rest' (did you mean 'rest'?)
"""

from __future__ import annotations

import copy
import json
import math
import numbers
import types
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

#: The engines of ``systems.simulate`` (``ENGINES`` there; ``tests/studies/test_settings.py`` keeps them equal).
ENGINE = Literal["auto", "compiled", "interpreted"]


class SettingError(ValueError):
    """A study was given a setting it does not have, or a value it cannot run with."""


class _Mismatch(Exception):
    """A value does not have the declared type; the message says how."""


# -- rules ---------------------------------------------------------------------------------------
class Rule:
    """A condition on a setting's value: ``rule(value)`` is None when it holds, else what is wrong.

    Examples
    --------
    >>> positive(0.5) is None, positive(0)
    (True, 'must be > 0')
    >>> each(positive)([1.0, -2.0])
    '[1] = -2.0 must be > 0'
    """

    def __init__(self, text: str, holds: Callable[[Any], bool]):
        self.text = text
        self.holds = holds

    def __call__(self, value) -> str | None:
        return None if self.holds(value) else f"must be {self.text}"

    def __str__(self) -> str:
        return self.text


class each(Rule):
    """``rule`` for every element of a list (every value of a dict)."""

    def __init__(self, rule: Rule):
        super().__init__(f"each {rule}", lambda values: self(values) is None)
        self.rule = rule

    def __call__(self, values) -> str | None:
        pairs = values.items() if isinstance(values, dict) else enumerate(values)
        for j, v in pairs:
            problem = self.rule(v)
            if problem:
                return f"[{j!r}] = {v!r} {problem}"
        return None


def length(n: int) -> Rule:
    """A list of ``n`` elements."""
    return Rule(f"{n} values", lambda v: len(v) == n)


def keys(*names: str) -> Rule:
    """A dict with exactly the keys ``names``."""
    return Rule(f"a dict with the keys {', '.join(names)}", lambda d: sorted(d) == sorted(names))


def whole_steps(value: float, dt: float, what: str) -> int:
    """``value / dt`` as an integer (to 1e-6), or a :class:`SettingError` naming ``what`` and the nearest valid values.

    Examples
    --------
    >>> whole_steps(0.5, 0.125, "t_final")
    4
    >>> whole_steps(0.3, 0.125, "t_final")
    Traceback (most recent call last):
    ...
    studies.settings.SettingError: t_final: 0.3 s is 2.4 steps of dt = 0.125 s; it must be a whole number: 0.25 or 0.375 s
    """
    r = value / dt
    n = round(r)
    if n >= 1 and abs(r - n) <= 1e-6 * max(1.0, r):
        return int(n)
    near = sorted({max(1, math.floor(r)) * dt, max(1, math.ceil(r)) * dt})
    raise SettingError(
        f"{what}: {value:.10g} s is {r:.6g} steps of dt = {dt:.6g} s; it must be a whole number: "
        + " or ".join(f"{v:.10g}" for v in near)
        + " s"
    )


positive = Rule("> 0", lambda x: x > 0)
non_negative = Rule(">= 0", lambda x: x >= 0)
nonempty = Rule("non-empty", lambda x: len(x) > 0)


# -- types ---------------------------------------------------------------------------------------
def describe(tp) -> str:
    """A type as the help and the errors write it.

    Examples
    --------
    >>> describe(list[Literal["step"] | float])
    "list of ('step' | float)"
    """
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is type(None):
        return "null"
    if origin is Literal:
        return " | ".join(map(repr, args))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(describe(a) for a in args)
    if origin is list:
        inner = describe(args[0])
        return f"list of ({inner})" if "|" in inner else f"list of {inner}"
    if origin is dict:
        return f"dict of {describe(args[0])} to {describe(args[1])}"
    return tp.__name__


def _is_bool(value) -> bool:
    return isinstance(value, (bool, np.bool_))


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not _is_bool(value)


def conform(value, tp):
    """``value`` as an instance of ``tp``; raises ``_Mismatch`` when it is not one.

    ``tp``: ``bool``, ``int``, ``float``, ``str``, ``None``, a ``Literal``, a union (``X | Y``, the
    first that fits), ``list[X]`` or ``dict[K, V]``.
    """
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is bool and _is_bool(value):
        return bool(value)
    if tp is int and _is_number(value) and math.isfinite(value) and float(value).is_integer():
        return int(value)
    if tp is float and _is_number(value) and math.isfinite(value):
        return float(value)
    if tp is str and isinstance(value, str):
        return value
    if tp is type(None) and value is None:
        return None
    if origin is Literal:
        for a in args:
            if type(value) is type(a) and value == a:
                return a
        if isinstance(value, str):
            from systems.errors import suggest

            close = suggest(value, [a for a in args if isinstance(a, str)])
            raise _Mismatch(f"{value!r} is not {describe(tp)}{close if 'did you mean' in close else ''}")
    if origin in (typing.Union, types.UnionType):
        problems = []
        for a in args:
            try:
                return conform(value, a)
            except _Mismatch as m:
                problems.append(str(m))
        close = [p for p in problems if "did you mean" in p]
        raise _Mismatch(close[0] if close else f"expected {describe(tp)}, got {type(value).__name__}")
    if origin is list and isinstance(value, (list, tuple)):
        out = []
        for j, v in enumerate(value):
            try:
                out.append(conform(v, args[0]))
            except _Mismatch as m:
                raise _Mismatch(f"[{j}]: {m}") from None
        return out
    if origin is dict and isinstance(value, dict):
        out = {}
        for k, v in value.items():
            try:
                out[conform(k, args[0])] = conform(v, args[1])
            except _Mismatch as m:
                raise _Mismatch(f"[{k!r}]: {m}") from None
        return out
    if tp in (int, float) and _is_number(value) and not math.isfinite(value):
        raise _Mismatch(f"expected a finite {tp.__name__}, got {value!r}")
    raise _Mismatch(f"expected {describe(tp)}, got {type(value).__name__}")


def _takes_str(tp) -> bool:
    """Whether some string is an instance of ``tp``."""
    if tp is str:
        return True
    args = typing.get_args(tp)
    if typing.get_origin(tp) is Literal:
        return any(isinstance(a, str) for a in args)
    return typing.get_origin(tp) in (typing.Union, types.UnionType) and any(_takes_str(a) for a in args)


def infer_type(default, name: str = "?"):
    """The type of a setting from its default: ``bool``, ``int``, ``float``, ``str``, or a list or dict of one of them.

    Examples
    --------
    >>> infer_type([1, 2.5])
    list[float]
    """
    scalar = {bool: bool, int: int, float: float, str: str}
    if type(default) in scalar:
        return scalar[type(default)]
    items = default if isinstance(default, list) else list(default.values()) if isinstance(default, dict) else None
    kinds = {type(v) for v in items} if items else set()
    if kinds == {int, float}:
        kinds = {float}
    if len(kinds) != 1 or next(iter(kinds)) not in scalar:
        raise TypeError(f"setting {name!r}: cannot infer a type from the default {default!r}; declare type=")
    (kind,) = kinds
    return list[kind] if isinstance(default, list) else dict[str, kind]


# -- declarations --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Setting:
    """One setting of a study.

    Parameters
    ----------
    name : str
        The name given to ``--set`` and to ``ctx.setting``.
    default
        Its value when the user gives none (the one source of it).
    meaning : str
        What it sets, with its unit.
    type : optional
        Its type (:func:`conform`); by default inferred from ``default``.
    check : Rule or tuple of Rule, optional
        Conditions on the value (:data:`positive`, :func:`each`, ...).
    """

    name: str
    default: Any
    meaning: str
    type: Any = None
    check: Rule | tuple[Rule, ...] = ()

    def __post_init__(self) -> None:
        if self.type is None:
            object.__setattr__(self, "type", infer_type(self.default, self.name))
        if isinstance(self.check, Rule):
            object.__setattr__(self, "check", (self.check,))
        object.__setattr__(self, "default", self.conform(self.default))

    def conform(self, value):
        """``value`` of this setting, typed and checked; raises :class:`SettingError` naming the setting."""
        try:
            value = conform(value, self.type)
        except _Mismatch as m:
            json_hint = " (--set reads its values as JSON: a list is [1, 2], a string in one is quoted)"
            hint = json_hint if isinstance(value, str) and not _takes_str(self.type) else ""
            raise SettingError(f"setting {self.name!r} = {value!r}: {m}{hint}") from None
        for rule in self.check:
            problem = rule(value)
            if problem:
                raise SettingError(f"setting {self.name!r} = {value!r}: {problem}")
        return value

    def help(self) -> str:
        rules = "".join(f", {r}" for r in self.check)
        return f"  {self.name} = {json.dumps(self.default)}  ({describe(self.type)}{rules})\n      {self.meaning}"


class Settings:
    """The settings of one study, and the check of those that depend on each other.

    Parameters
    ----------
    *settings : Setting
    check : callable, optional
        ``check(values)`` on the full, typed settings; raises :class:`SettingError` naming the
        settings at fault (e.g. a window that is not a whole number of steps).
    """

    def __init__(self, *settings: Setting, check: Callable[[dict], None] | None = None):
        self.by_name: dict[str, Setting] = {}
        for s in settings:
            if s.name in self.by_name:
                raise ValueError(f"setting {s.name!r} declared twice")
            self.by_name[s.name] = s
        self.check = check

    def __iter__(self) -> Iterator[Setting]:
        return iter(self.by_name.values())

    def __contains__(self, name: str) -> bool:
        return name in self.by_name

    def defaults(self) -> dict:
        """Every setting at its default (copies: a study cannot change the declaration)."""
        return {s.name: copy.deepcopy(s.default) for s in self}

    def resolve(self, values: dict | None = None, study: str = "study") -> dict:
        """The full settings: the defaults with ``values`` applied, each typed and checked, then ``check``.

        Raises
        ------
        SettingError
            ``values`` names a setting the study does not have (the message lists the valid ones), or
            a value has the wrong type or breaks a rule.
        """
        values = dict(values or {})
        unknown = [k for k in values if k not in self.by_name]
        if unknown:
            from systems.errors import suggest

            names = list(self.by_name)
            close = [suggest(k, names) for k in unknown]
            wrong = "; ".join(
                f"unknown setting {k!r}{c if c.startswith(' (did you mean') else ''}" for k, c in zip(unknown, close)
            )
            raise SettingError(f"{study}: {wrong}; valid: {', '.join(names)}")
        out = self.defaults()
        try:
            for name, value in values.items():
                out[name] = self.by_name[name].conform(value)
            if self.check is not None:
                self.check(out)
        except SettingError as err:
            raise SettingError(f"{study}: {err}") from None
        return out

    def help(self) -> str:
        """Every setting with its default, type and meaning (``python -m studies show NAME``)."""
        return "\n".join(s.help() for s in self)
