"""Every setting of an MTPPO / MTSAC config, checked once, before anything is built.

`check_config_dict` checks what a user wrote (a YAML file's `config:`, `--config`, a Tune
param_space, `update_from_dict`): unknown keys with a "did you mean", the type each key's
default implies, the ranges below. `check_config` runs at `validate()`, on the config object
however it was set (the builder methods included): the ranges, `model_config`, `env_config`,
and the number of experts against the representation size.
"""

from __future__ import annotations

import difflib
import functools
from typing import Any, Mapping

from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.algorithms.sac import SACConfig
from ray._common.deprecation import DEPRECATED_VALUE  # RLlib's own unset marker; no public module exports it

from rllib_moore.algorithms.paco_maskout import RESET_METHODS
from rllib_moore.envs.multitask import check_env_config, env_config_rules, task_set_of
from rllib_moore.modules.experts import representation_size
from rllib_moore.modules.methods import METHODS, check_model_config
from rllib_moore.modules.network import check_num_experts
from rllib_moore.modules.precision import PRECISION_CHOICES
from rllib_moore.rules import (
    BOOL, MAPPING, NON_NEGATIVE, NONE, POSITIVE, STRING, Rule, SettingError, check_value, choice, integer, number,
    check_settings, rule_from_default, schedule,
)

# Settings of both algorithms (RLlib's and this package's) whose range matters.
COMMON_RULES: dict[str, Rule] = {
    "env": STRING | NONE,
    "env_config": MAPPING,
    "seed": integer(0) | NONE,
    "gamma": number(0, 1, lo_open=True),
    "num_env_runners": integer(0),
    "num_envs_per_env_runner": integer(1),
    "evaluation_num_env_runners": integer(0),
    "num_learners": integer(0),
    "num_cpus_for_main_process": NON_NEGATIVE,
    "num_cpus_per_env_runner": NON_NEGATIVE,
    "num_gpus_per_env_runner": NON_NEGATIVE,
    "num_cpus_per_learner": NON_NEGATIVE | choice("auto"),
    "num_gpus_per_learner": NON_NEGATIVE,
    "rollout_fragment_length": integer(1) | choice("auto"),
    "evaluation_interval": integer(0) | NONE,
    "evaluation_duration": integer(1) | choice("auto"),
    "evaluation_parallel_to_training": BOOL,
    "restart_failed_env_runners": BOOL,
    "restart_failed_sub_environments": BOOL,
    "delay_between_env_runner_restarts_s": NON_NEGATIVE,
    "grad_clip": POSITIVE | NONE,
    "eval_episodes_per_task": integer(1),
    "eval_envs_per_task": integer(1) | NONE,
    "learner_num_threads": integer(1) | NONE,
    "learner_precision": choice(*PRECISION_CHOICES),
    "max_consecutive_nonfinite_updates": integer(0),
    "reset_envs_each_iteration": BOOL,
}

MTPPO_RULES: dict[str, Rule] = {
    **COMMON_RULES,
    "lr": POSITIVE | schedule(POSITIVE),
    "critic_lr": POSITIVE,
    "lambda_": number(0, 1),
    "clip_param": POSITIVE,
    "entropy_coeff": NON_NEGATIVE | schedule(NON_NEGATIVE),
    "vf_loss_coeff": NON_NEGATIVE,
    "vf_clip_param": POSITIVE,
    "kl_coeff": NON_NEGATIVE,
    "use_kl_loss": BOOL,
    "num_epochs": integer(1),
    "shuffle_batch_per_epoch": BOOL,
    "steps_per_task": integer(1),
    "minibatch_size_per_task": integer(1),
    "critic_num_epochs": integer(0),
    "critic_full_batch": BOOL,
    "pcgrad": BOOL,
    "cosine_loss_coeff": NON_NEGATIVE,
}

MTSAC_RULES: dict[str, Rule] = {
    **COMMON_RULES,
    "actor_lr": POSITIVE,
    "critic_lr": POSITIVE,
    "alpha_lr": POSITIVE,
    "tau": number(0, 1, lo_open=True),
    "initial_alpha": POSITIVE,
    "target_entropy": choice("auto") | number(),
    "batch_size_per_task": integer(1),
    "replay_capacity_per_task": integer(1),
    "learning_starts_per_task": integer(1),
    "actor_warmup_per_task": integer(1),
    "steps_per_iteration": integer(1),
    "eval_protocol": choice("paper", "metaworld"),
    "store_replay_in_checkpoints": BOOL,
    "paco_task_loss_threshold": POSITIVE,
    "paco_reset_method": choice(*RESET_METHODS),
}

# Settings that validate() derives from the multi-task ones: written by hand they would be
# silently replaced, so a user dict may not set them.
DERIVED_BY_PPO = {
    "train_batch_size_per_learner": "steps_per_task (vector steps per iteration; the batch is steps_per_task x n_tasks)",
    "train_batch_size": "steps_per_task (vector steps per iteration; the batch is steps_per_task x n_tasks)",
    "minibatch_size": "minibatch_size_per_task",
    "min_sample_timesteps_per_iteration": "steps_per_task",
    "rollout_fragment_length": "steps_per_task (each env runner samples its share of the batch)",
}
DERIVED_BY_SAC = {
    "train_batch_size_per_learner": "batch_size_per_task",
    "train_batch_size": "batch_size_per_task",
    "min_sample_timesteps_per_iteration": "steps_per_iteration",
    "num_steps_sampled_before_learning_starts": "learning_starts_per_task",
}


def rules_of(config: AlgorithmConfig) -> tuple[dict[str, Rule], dict[str, str]]:
    """(the rules, the derived settings) of an MTPPO or MTSAC config."""
    if isinstance(config, PPOConfig):
        return MTPPO_RULES, DERIVED_BY_PPO
    if isinstance(config, SACConfig):
        return MTSAC_RULES, DERIVED_BY_SAC
    raise TypeError(f"{type(config).__name__} has no rllib-moore rules; use MTPPOConfig or MTSACConfig")


def check_config_dict(config: AlgorithmConfig, values: Mapping[str, Any], place: str = "config") -> None:
    """SettingError for an unknown key or a bad value among what a user wrote for `config`."""
    rules, _ = rules_of(config)
    for key, value in values.items():
        if key == "model_config":
            if not (isinstance(value, dict) and isinstance(value.get("transfer_from"), dict)):  # {experiment: NAME}: the spec's
                check_model_config(value, f"{place}.model_config")
            continue
        if key == "env_config" and isinstance(value, dict) and isinstance(values.get("env", config.env), str):
            check_settings(value, env_config_rules(values.get("env", config.env)), f"{place}.env_config")
            continue
        if key.startswith("_") or key == "__trial_info__":
            continue  # a Tune param_space from config.to_dict(): RLlib's private state
        # AlgorithmConfig's private key translation (no public one): 'lambda' -> 'lambda_'.
        attr = config._translate_special_keys(key, warn_deprecated=False)
        if not hasattr(config, attr):
            public = sorted(k for k in vars(config) if not k.startswith("_")) + ["model_config"]
            close = difflib.get_close_matches(key, public, n=1, cutoff=0.6)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise SettingError(f"{place}.{key}: unknown key; {hint}use a field of {type(config).__name__} "
                               f"(docs/yaml.md and docs/algorithms.md list them)")
        default = getattr(_defaults(type(config)), attr, None)
        rule = rules.get(attr) or (rule_from_default(default) if default != DEPRECATED_VALUE else None)
        if rule is not None:
            check_value(f"{place}.{key}", value, rule)


def check_not_derived(config: AlgorithmConfig, values: Mapping[str, Any], place: str = "config") -> None:
    """SettingError for a setting written by hand that validate() derives (and would replace)."""
    _, derived = rules_of(config)
    for key in values:
        if key in derived:
            raise SettingError(f"{place}.{key}: is derived from the multi-task settings and would be replaced; "
                               f"set {derived[key]} instead")


@functools.lru_cache(maxsize=None)
def _defaults(config_cls: type) -> AlgorithmConfig:
    """A config of the class with every default, for the types the defaults imply."""
    return config_cls()


def check_config(config: AlgorithmConfig) -> None:
    """SettingError for anything in a config object that cannot train as written (at validate())."""
    rules, _ = rules_of(config)
    for key, rule in rules.items():
        check_value(f"config.{key}", getattr(config, key), rule)
    # The user's model_config: the public config.model_config adds the algorithm's auto-included keys.
    network = check_model_config(dict(config._model_config or {}))
    if getattr(config, "cosine_loss_coeff", 0) and not METHODS[network.method].expert_outputs:
        with_experts = ", ".join(m.name for m in METHODS.values() if m.expert_outputs)
        raise SettingError(f"config.cosine_loss_coeff: {config.cosine_loss_coeff} needs the experts' outputs, which method "
                           f"'{network.method}' does not have; use method {with_experts}, or cosine_loss_coeff 0")
    if config.env is None:
        return
    check_env_config(config.env, config.env_config or {})
    obs_shape = task_set_of(config).observation_shape()
    check_num_experts(network.method, network.num_experts, representation_size(obs_shape, network))


__all__ = ["MTPPO_RULES", "MTSAC_RULES", "SettingError", "check_config", "check_config_dict", "check_not_derived"]
