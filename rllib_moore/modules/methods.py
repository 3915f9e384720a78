"""The methods of `model_config.method`: each name's builder of one network (an actor or a critic).

A builder takes the network's NetworkSpec (its input, the number of tasks, its output size) and the
model_config's NetworkConfig, and returns an nn.Module with `forward(x [B, *input_shape], task_id [B])
-> [B, out_dim]`. The PPO and SAC RLModules build every network through `build_method`, so a new
method is one module file with its builder plus its line in METHOD_BUILDERS; `model_config.method`
accepts every name here. A network may also offer `numpy_forward(rows)` (modules/fast_paths.py) for
the env runners; the analysis reads MooreNetwork's `experts`, and `transfer_from` each method's shared
part (modules/transfer.py's TRANSFERRED: a new method adds its line there to be transferable).
"""

from __future__ import annotations

from typing import Callable

from torch import nn

from rllib_moore.modules.care import build_care
from rllib_moore.modules.config import MODEL_CONFIG_RULES, NetworkConfig, NetworkSpec, method_rule
from rllib_moore.modules.experts import build_experts
from rllib_moore.modules.fast_paths import build_network
from rllib_moore.modules.film import build_film
from rllib_moore.modules.paco import build_paco
from rllib_moore.modules.soft_modules import build_soft_modules
from rllib_moore.rules import Rule, SettingError, check_settings


MethodBuilder = Callable[[NetworkSpec, NetworkConfig], nn.Module]


def build_moore(spec: NetworkSpec, cfg: NetworkConfig) -> nn.Module:
    """MOORE, MOE and the single expert (modules/network.py) with the CPU fast paths: the paper's
    experts of the input (the one-hot task id appended to a vector input for task_id_in_input)."""
    shape = spec.input_shape
    if cfg.task_id_in_input and len(shape) == 1:
        shape = (shape[0] + spec.num_tasks,)
    return build_network(build_experts(shape, cfg.k, cfg.expert_hidden), spec.num_tasks, spec.out_dim, cfg)


METHOD_BUILDERS: dict[str, MethodBuilder] = {
    "moore": build_moore,
    "moe": build_moore,
    "single_expert": build_moore,
    "care": build_care,
    "film": build_film,
    "soft_modules": build_soft_modules,
    "paco": build_paco,
}


def register_method(name: str, builder: MethodBuilder) -> None:
    """Adds a method under `name` (a plugin's or a test's); `model_config.method: name` then builds it."""
    if name in METHOD_BUILDERS:
        raise SettingError(f"method '{name}' is already registered; pick another name")
    METHOD_BUILDERS[name] = builder


def build_method(spec: NetworkSpec, cfg: NetworkConfig) -> nn.Module:
    """The network of cfg.method for spec: forward(x, task_id) -> [B, spec.out_dim]."""
    return METHOD_BUILDERS[cfg.method](spec, cfg)


def registered_methods() -> tuple[str, ...]:
    """Every method `model_config.method` accepts: the names of METHOD_BUILDERS (at check time: a
    plugin's register_method counts)."""
    return tuple(METHOD_BUILDERS)


def model_config_rules() -> dict[str, Rule]:
    """MODEL_CONFIG_RULES with the method rule of every registered method (built-in or registered later)."""
    return {**MODEL_CONFIG_RULES, "method": method_rule(registered_methods())}


def check_model_config(model_config: dict, place: str = "model_config") -> NetworkConfig:
    """The user's model_config checked: unknown keys (with a "did you mean"), types, ranges."""
    if not isinstance(model_config, dict):
        raise SettingError(f"{place}: {model_config!r} is invalid; use a mapping of network settings ({', '.join(MODEL_CONFIG_RULES)})")
    check_settings(model_config, model_config_rules(), place)
    return NetworkConfig.from_model_config(model_config, registered_methods())
