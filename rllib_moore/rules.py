"""The type and range of a setting, and the one-line message that names the problem and the fix.

Every layer declares the rules of its own settings next to their defaults (envs: `env_config`,
modules: `model_config`, algorithms: the AlgorithmConfig fields); `check_settings` applies them.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping


class SettingError(ValueError):
    """A setting breaks its rule; the message is one line: the key, its place, the problem, the fix."""


@dataclass(frozen=True)
class Rule:
    """What a setting's value must be: `expect` reads as 'use <expect>'."""

    expect: str
    test: Callable[[Any], bool]
    options: tuple = ()  # the valid values, where there are few: a "did you mean" is offered

    def __or__(self, other: "Rule") -> "Rule":
        return Rule(f"{self.expect} or {other.expect}", lambda v: self.test(v) or other.test(v), self.options + other.options)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and not math.isnan(v)


def integer(lo: int | None = None, hi: int | None = None) -> Rule:
    """An int in [lo, hi]."""
    expect = "an integer" + (f" >= {lo}" if lo is not None and hi is None else "")
    if hi is not None:
        expect = f"an integer in [{lo}, {hi}]"
    return Rule(expect, lambda v: _is_int(v) and (lo is None or v >= lo) and (hi is None or v <= hi))


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False) -> Rule:
    """A finite int or float in the interval, each end open or closed."""
    if lo is not None and hi is not None:
        expect = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    elif lo is not None:
        expect = f"a number {'>' if lo_open else '>='} {lo:g}"
    else:
        expect = "a number"

    def test(v: Any) -> bool:
        if not _is_number(v):
            return False
        above = lo is None or (v > lo if lo_open else v >= lo)
        below = hi is None or (v < hi if hi_open else v <= hi)
        return above and below

    return Rule(expect, test)


def choice(*options: Any) -> Rule:
    """One of the given values."""
    return Rule("one of " + ", ".join(repr(o) for o in options),
                lambda v: any(v == o and type(v) is type(o) for o in options), tuple(options))


BOOL = Rule("true or false", lambda v: isinstance(v, bool))
NONE = Rule("null", lambda v: v is None)
STRING = Rule("a string", lambda v: isinstance(v, str))
MAPPING = Rule("a mapping", lambda v: isinstance(v, Mapping))
POSITIVE = number(0, lo_open=True)
NON_NEGATIVE = number(0)


def schedule(value_rule: Rule) -> Rule:
    """RLlib's piecewise schedule: a list of [timestep, value] pairs, timesteps from 0 up."""

    def test(v: Any) -> bool:
        if not isinstance(v, (list, tuple)) or not v:
            return False
        pairs_ok = all(isinstance(p, (list, tuple)) and len(p) == 2 and _is_int(p[0]) and value_rule.test(p[1]) for p in v)
        return pairs_ok and v[0][0] == 0 and all(a[0] < b[0] for a, b in zip(v, v[1:]))

    return Rule(f"a schedule [[0, value], [timestep, value], ...] of {value_rule.expect} values", test)


def list_of(item: Rule, *, non_empty: bool = True) -> Rule:
    """A (non-empty) list whose every item follows `item`."""
    expect = f"a {'non-empty ' if non_empty else ''}list of {item.expect.removeprefix('a ').removeprefix('an ')}s"
    return Rule(expect, lambda v: isinstance(v, (list, tuple)) and (bool(v) or not non_empty) and all(item.test(x) for x in v))


def rule_from_default(default: Any) -> Rule | None:
    """The type a setting's default value implies (None where the default says nothing)."""
    if isinstance(default, bool):
        return BOOL
    if _is_int(default):
        return integer()
    if isinstance(default, float):
        return number()
    if isinstance(default, str):
        return STRING
    return None


def unknown_name_message(kind: str, value: Any, valid: list) -> str:
    """"unknown env 'x'; did you mean 'y'? (valid: ...)" (one line)."""
    close = difflib.get_close_matches(str(value), [str(v) for v in valid], n=1, cutoff=0.6)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    shown = ", ".join(map(str, valid[:12])) + (", ..." if len(valid) > 12 else "")
    return f"unknown {kind} '{value}'{hint} (valid: {shown})"


def check_settings(values: Mapping[str, Any], rules: Mapping[str, Rule], place: str, *, strict: bool = True) -> None:
    """SettingError for the first key without a rule (strict) or value that breaks its rule."""
    for key, value in values.items():
        if key not in rules:
            if strict:
                raise SettingError(f"{place}.{key}: {unknown_name_message('key', key, sorted(rules))}".replace(
                    f"unknown key '{key}'", "unknown key"))
            continue
        check_value(f"{place}.{key}", value, rules[key])


def check_value(where: str, value: Any, rule: Rule) -> None:
    """SettingError if `value` breaks `rule`; `where` names the setting, e.g. 'config.lr'."""
    if not rule.test(value):
        close = difflib.get_close_matches(str(value), [str(o) for o in rule.options], n=1, cutoff=0.6)
        hint = f"did you mean '{close[0]}'? " if close and isinstance(value, str) else ""
        raise SettingError(f"{where}: {value!r} is invalid; {hint}use {rule.expect}")
