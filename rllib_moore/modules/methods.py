"""The registry of `model_config.method`: every Method (modules/method.py) by name, the one list of methods.

A method is one file that exports its Method (its builder, what transfer freezes, its own settings
and their rules, ...) plus its line in METHODS below; a plugin or a test adds one at run time with
register_method. Every other place (the PPO and SAC RLModules, transfer, the spec's checks, `rllib
list`, the reports) asks the registry: `method(name)` for the descriptor, `network_config` for a
user's model_config checked and turned into the NetworkConfig the builders read, `build_method`
for a network. docs/methods.md adds a method as a worked example.
"""

from __future__ import annotations

import logging
from dataclasses import fields, replace

from torch import nn

from rllib_moore.modules.care import CARE
from rllib_moore.modules.config import MODEL_CONFIG_RULES, NetworkConfig, NetworkSpec
from rllib_moore.modules.film import FILM
from rllib_moore.modules.method import Method
from rllib_moore.modules.moore import MOE, MOORE, SINGLE_EXPERT
from rllib_moore.modules.paco import PACO
from rllib_moore.modules.soft_modules import SOFT_MODULES
from rllib_moore.rules import Rule, SettingError, check_settings, choice, unknown_name_message

logger = logging.getLogger(__name__)

METHODS: dict[str, Method] = {m.name: m for m in (MOORE, MOE, SINGLE_EXPERT, CARE, FILM, SOFT_MODULES, PACO)}
LIST_KEYS = ("expert_hidden", "head_hidden", "routing_hidden", "embedding_hidden", "encoder_hidden", "trunk_hidden")  # YAML lists -> tuples


def register_method(method: Method) -> None:
    """Adds a method (a plugin's or a test's); `model_config.method: method.name` then builds it."""
    if method.name in METHODS or method.name in aliases():
        raise SettingError(f"method '{method.name}' is already registered; pick another name")
    unknown = {*method.rules, *method.defaults} - {f.name for f in fields(NetworkConfig)}
    if unknown:
        raise SettingError(f"method '{method.name}': settings {sorted(unknown)} are not NetworkConfig fields; "
                           f"add them to modules/config.py's NetworkConfig")
    METHODS[method.name] = method


def method(name: str) -> Method:
    """The registered Method of a model_config.method value (an earlier name included)."""
    name = current_name(name)
    if name not in METHODS:
        raise SettingError(f"model_config.method: {unknown_name_message('method', name, list(METHODS))}")
    return METHODS[name]


def default_settings(name: str) -> dict:
    """{setting: default} of a model_config with method `name` (NetworkConfig's, then the method's
    own, e.g. CARE's k); NetworkConfig's alone for a name not registered (an old run's)."""
    own = METHODS[current_name(name)].defaults if current_name(name) in METHODS else {}
    return {**{f.name: getattr(NetworkConfig, f.name) for f in fields(NetworkConfig)}, **own}


def registered_methods() -> tuple[str, ...]:
    """Every method `model_config.method` accepts (at check time: a plugin's register_method counts)."""
    return tuple(METHODS)


def aliases() -> dict[str, str]:
    """{earlier name: current name} of every registered method."""
    return {alias: m.name for m in METHODS.values() for alias in m.aliases}


def current_name(name: str) -> str:
    """The method's current name ('mtppo' and 'mtsac' -> 'single_expert'), silently: for reading old
    runs' configs (network_config warns where a user's config is checked)."""
    return aliases().get(name, name)


def method_rule() -> Rule:
    """model_config.method: a registered method; the deprecated aliases are read, not offered."""
    names = registered_methods()
    return Rule(choice(*names).expect, choice(*names, *aliases()).test, names)


def model_config_rules() -> dict[str, Rule]:
    """The rule of every model_config key: the method, the settings every method reads, each method's own."""
    own = {key: rule for m in METHODS.values() for key, rule in m.rules.items()}
    return {"method": method_rule(), **MODEL_CONFIG_RULES, **own}


def check_model_config(model_config: dict, place: str = "model_config") -> NetworkConfig:
    """The user's model_config checked: unknown keys (with a "did you mean"), types, ranges."""
    rules = model_config_rules()
    if not isinstance(model_config, dict):
        raise SettingError(f"{place}: {model_config!r} is invalid; use a mapping of network settings ({', '.join(rules)})")
    check_settings(model_config, rules, place)
    return network_config(model_config)


def network_config(model_config: dict | None) -> NetworkConfig:
    """The network settings of an RLModule's model_config, checked; keys the algorithm itself adds
    (RLlib's `twin_q`, `vf_share_layers`, MTSAC's `initial_alpha`) are left to it. A one-expert
    method's num_experts is 1, whatever the config says; a setting the config leaves out takes its
    method's own default (Method.defaults) where it has one."""
    known = {f.name for f in fields(NetworkConfig)}
    given = {k: v for k, v in dict(model_config or {}).items() if k in known}
    check_settings(given, model_config_rules(), "model_config")
    given.update({k: tuple(given[k]) for k in LIST_KEYS if isinstance(given.get(k), list)})
    cfg = NetworkConfig(**{**method(given.get("method", NetworkConfig.method)).defaults, **given})
    if cfg.method in aliases():
        logger.warning("model_config.method '%s' is deprecated; use '%s' (the same network)", cfg.method, current_name(cfg.method))
    m = method(cfg.method)
    cfg = replace(cfg, method=m.name, num_experts=1 if m.one_expert else cfg.num_experts)
    if not 0 <= cfg.first_expert < cfg.num_experts:
        raise SettingError(f"model_config.first_expert: {cfg.first_expert!r} is invalid; use an expert index 0..{cfg.num_experts - 1}")
    return cfg


def build_method(spec: NetworkSpec, cfg: NetworkConfig) -> nn.Module:
    """The network of cfg.method for spec: forward(x, task_id) -> [B, spec.out_dim]."""
    return METHODS[cfg.method].build(spec, cfg)


assert set(model_config_rules()) == {f.name for f in fields(NetworkConfig)}, "every network setting has its rule"
