"""The YAML reference (docs/yaml-reference.md), generated from the checks' own rules.

Every key the spec checks: the experiment's keys (spec.py's schema), `config` of each algorithm
(algorithms/checks.py's rules), `config.model_config` (the method registry's rules) and
`config.env_config` (envs/multitask.py's rules); for each, what its rule expects (type and range),
its default (the config class's) and one line of meaning, read where the default is set: the
comment on (or just above) the line of our code that sets it, or, for RLlib's own settings,
RLlib's docstring of the setter that takes it. One source: `python -m rllib_moore.reference >
docs/yaml-reference.md` remakes the page, and a test fails when the page is stale.
"""

from __future__ import annotations

import ast
import inspect
import io
import json
import math
import re
import textwrap
import tokenize
from dataclasses import fields
from typing import Any, Callable

from rllib_moore.rules import Rule

MEANING_WIDTH = 160  # a meaning longer than this is cut at a word, with "..."


def line_comments(fn: Callable | type) -> dict[int, str]:
    """{line number in fn's source: its comment text} of every comment in a function or class."""
    source = textwrap.dedent(inspect.getsource(fn))
    return {tok.start[0]: tok.string.lstrip("#").strip()
            for tok in tokenize.generate_tokens(io.StringIO(source).readline) if tok.type == tokenize.COMMENT}


def assigned_meanings(fn: Callable | type, above: bool = True) -> dict[str, str]:
    """{name: meaning} of each `x.name = ...` (a function) or `name: T = ...` (a class) in fn: the
    comment on its line, else (with `above`) the block of comment lines just above it."""
    source = textwrap.dedent(inspect.getsource(fn))
    comments = line_comments(fn)
    lines = source.splitlines()
    found: dict[str, str] = {}
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Attribute):
            name = node.targets[0].attr
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            name = node.target.id
        else:
            continue
        line = node.lineno
        if line in comments and not lines[line - 1].lstrip().startswith("#"):
            found[name] = comments[line]
            continue
        block = []
        while above and line - 1 in comments and lines[line - 2].lstrip().startswith("#"):
            line -= 1
            block.insert(0, comments[line])
        if block:
            found[name] = " ".join(block)
    return found


def rllib_meanings(config_cls: type) -> dict[str, str]:
    """{setting: the first sentence of its Args entry} in the docstrings of RLlib's config setters."""
    found: dict[str, str] = {}
    for cls in reversed(config_cls.__mro__):
        if not cls.__module__.startswith("ray."):
            continue
        for name, fn in vars(cls).items():
            raw = fn.__doc__ if callable(fn) else None
            doc = inspect.cleandoc(raw.replace("\t", "\\t")) if raw else None  # a tab: an unescaped backslash-t
            if not doc or "Args:" not in doc:
                continue
            args = doc.split("Args:", 1)[1].split("Returns:", 1)[0]
            for m in re.finditer(r"^    (\w+): (.*?)(?=^    \w+: |\Z)", args, re.S | re.M):
                found[m.group(1)] = " ".join(m.group(2).split())
    return found


def one_line(text: str) -> str:
    """The first sentence of text (up to a '. ' before a capital), on one line, cut at MEANING_WIDTH."""
    text = " ".join(text.split())
    m = re.match(r"(.+?)\.(\s+[A-Z]|$)", text)
    text = m.group(1) if m else text
    if len(text) > MEANING_WIDTH:
        text = text[:MEANING_WIDTH].rsplit(" ", 1)[0] + " ..."
    return text.replace("|", "\\|")


def show_default(value: Any) -> str:
    """A default as YAML shows it."""
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    if isinstance(value, tuple):
        value = list(value)
    return json.dumps(value) if value is None or isinstance(value, (bool, list, dict, str)) else str(value)


ABSENT = object()  # a key without a default: absent unless given


def table(rows: list[tuple[str, Rule, Any, str]]) -> list[str]:
    """A Markdown table of (key, rule, default, meaning) rows, sorted by key."""
    out = ["| key | value | default | meaning |", "|---|---|---|---|"]
    for key, rule, default, meaning in sorted(rows, key=lambda r: r[0]):
        shown = "absent" if default is ABSENT else f"`{show_default(default)}`"
        out.append(f"| `{key}` | {rule.expect.replace('|', '/')} | {shown} | {one_line(meaning)} |")
    return out


def meaning_of(key: str, *sources: dict[str, str]) -> str:
    """The key's meaning from the first source that has it; ValueError where none does."""
    for source in sources:
        if source.get(key):
            return source[key]
    raise ValueError(f"setting '{key}' has no meaning to show; add a comment where its default is set")


def experiment_rows() -> list[str]:
    """The experiment's own keys, from spec.py's schema lines (`key: example  # meaning`)."""
    from rllib_moore import spec

    out = ["| key | meaning |", "|---|---|"]
    for m in re.finditer(r"^\s+(\w+): \S.*?#\s*(.*)$", spec.__doc__ or "", re.M):
        if m.group(1) in spec.EXPERIMENT_KEYS:
            out.append(f"| `{m.group(1)}` | {one_line(m.group(2))} |")
    return out


def algorithm_rows(name: str) -> list[str]:
    """`config` of one algorithm: every key its rules check."""
    from rllib_moore.algorithms import ALGORITHMS
    from rllib_moore.algorithms import common
    from rllib_moore.algorithms.checks import rules_of

    config_cls = type(ALGORITHMS[name].get_default_config())
    config = config_cls()
    rules, _ = rules_of(config)
    sources = (common.set_multitask_defaults, config_cls.__init__)
    # Our comment on the line that sets a default, then RLlib's docstring of its own settings, then
    # set_multitask_defaults' comment block above the line (in the configs' __init__ a block above
    # heads a group of settings).
    trailing = {k: v for fn in sources for k, v in assigned_meanings(fn, above=False).items()}
    block = assigned_meanings(common.set_multitask_defaults)
    rllib = rllib_meanings(config_cls)
    skipped = {"env", "env_config"}  # the experiment's env and the env_config table
    return table([(key, rule, getattr(config, key), meaning_of(key, trailing, rllib, block))
                  for key, rule in rules.items() if key not in skipped])


def model_config_rows() -> list[str]:
    """`config.model_config`: every network setting, with the methods that read it alone."""
    from rllib_moore.modules.config import NetworkConfig
    from rllib_moore.modules.methods import METHODS, model_config_rules

    meanings = assigned_meanings(NetworkConfig)
    own = {key: m.name for m in METHODS.values() for key in m.rules}
    rows = []
    for f in fields(NetworkConfig):
        meaning = meaning_of(f.name, meanings)
        users = sorted({m.name for m in METHODS.values() if f.name in m.rules})
        if f.name in own:
            meaning = f"({', '.join(users)}) {meaning}"
        rows.append((f.name, model_config_rules()[f.name], f.default, meaning))
    return table(rows)


def env_config_rows(env: str) -> list[str]:
    """`config.env_config` of a task set family (its keys have no defaults: absent keys are not set)."""
    from rllib_moore.envs import multitask

    meanings = line_comments(multitask.env_config_rules)
    source = textwrap.dedent(inspect.getsource(multitask.env_config_rules)).splitlines()
    by_key: dict[str, str] = {}
    for number, text in meanings.items():
        m = re.search(r"rules\[(\w+)\]|\"(\w+)\":", source[number - 1])
        if m:
            key = m.group(2) or getattr(multitask, m.group(1))
            by_key[key] = text
    return table([(key, rule, ABSENT, meaning_of(key, by_key)) for key, rule in multitask.env_config_rules(env).items()])


def yaml_reference() -> str:
    """docs/yaml-reference.md's text."""
    from rllib_moore.algorithms import ALGORITHMS

    lines = [
        "# YAML reference",
        "",
        "Generated from the checks' own rules by `python -m rllib_moore.reference > docs/yaml-reference.md`",
        "(rllib_moore/reference.py; `tests/test_reference.py` fails when this page is stale). Every key",
        "`rllib train file` accepts, what its value must be, its default and what it means; a value that",
        "breaks its rule is refused before anything runs, with one line naming the key and the fix.",
        "The file's layout and examples: [the YAML file](yaml.md).",
        "",
        "## An experiment",
        "",
        *experiment_rows(),
    ]
    for name in ALGORITHMS:
        lines += ["", f"## `config` of `run: {name}`", "", *algorithm_rows(name)]
    lines += ["", "## `config.model_config` (both algorithms)", "",
              "A setting that names methods in parentheses is read by those methods alone.", "", *model_config_rows()]
    lines += ["", "## `config.env_config`", "", "MiniGrid task sets:", "", *env_config_rows("minigrid/MT3"),
              "", "Meta-World task sets:", "", *env_config_rows("metaworld/MT10-rand")]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(yaml_reference(), end="")
