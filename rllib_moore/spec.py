"""The experiment spec of `rllib train file`: the YAML schema, grids, overrides and every check.

The schema of RLlib's old tuned examples:

    <experiment name>:
      run: MTPPO                 # an algorithm of `rllib list`
      env: minigrid/MT3          # a task set of `rllib list`
      stop: {training_iteration: 100}  # Tune's stop criteria: result keys and the values that end a trial
      config: {...}              # AlgorithmConfig fields; grid_search allowed anywhere
      checkpoint_config: {...}   # tune.CheckpointConfig fields (RLlib's old names accepted)
      num_samples: 1             # Tune's repeats of every grid point

`load_experiments` reads a file, applies the command line's overrides, and checks every
experiment once: each grid variant is built into its AlgorithmConfig and validated (the same
checks as the Python API's `validate()`, algorithms/checks.py), before anything is written.
The CLI and the benchmarks both read experiments through it.
"""

from __future__ import annotations

import copy
import difflib
import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from rllib_moore.errors import UsageError
from rllib_moore.rules import SettingError, integer, unknown_name_message

EXPERIMENT_KEYS = ("run", "env", "stop", "config", "checkpoint_config", "num_samples")
# tune.CheckpointConfig's fields, and RLlib's old names of two of them.
CHECKPOINT_KEYS = ("checkpoint_frequency", "checkpoint_at_end", "num_to_keep")
OLD_CHECKPOINT_KEYS = {"checkpoint_freq": "checkpoint_frequency", "keep_checkpoints_num": "num_to_keep"}
# Stop criteria: these result keys, or any nested one written with '/' (e.g. evaluation/env_runners/...).
STOP_KEYS = ("training_iteration", "num_env_steps_sampled_lifetime", "num_env_steps_trained_lifetime",
             "time_total_s", "timesteps_total")


@dataclass(frozen=True)
class Overrides:
    """What the command line changes in every experiment of a file."""

    config: dict | None = None  # keys merged into every config (nested model_config / env_config merged)
    stop: dict | None = None  # replaces every experiment's stop
    num_seeds: int | None = None  # seed: grid_search over 0..N-1


def load_experiments(path: str | os.PathLike, overrides: Overrides = Overrides()) -> dict[str, dict]:
    """The experiments of a YAML file with the overrides applied, every one checked."""
    experiments = apply_overrides(read_experiment_file(path), overrides)
    names = list(experiments)
    for i, (name, spec) in enumerate(experiments.items()):
        check_experiment(name, spec, earlier=names[:i])
    return experiments


def select_experiments(experiments: dict[str, dict], names: list[str] | None, storage: Path) -> dict[str, dict]:
    """The experiments named (--experiments; all where names is None), in the file's order. A
    transfer source left out must have run in storage already (UsageError otherwise)."""
    if names is None:
        return experiments
    if not names:
        raise UsageError(f"--experiments names no experiment; name experiments of the file, separated by commas ({', '.join(experiments)})")
    for name in names:
        if name not in experiments:
            raise UsageError(f"--experiments: {unknown_name_message('experiment', name, list(experiments))}; "
                             f"name experiments of the file, separated by commas")
    chosen = {name: spec for name, spec in experiments.items() if name in names}
    for name, spec in chosen.items():
        for source in transfer_sources(spec):
            if source not in chosen and not (storage / source).is_dir():
                raise UsageError(
                    f"--experiments: '{name}' transfers from '{source}', which is left out and not in {storage}; "
                    f"add {source} to --experiments, or pass the --storage-path where it ran")
    return chosen


def transfer_sources(spec: dict) -> set[str]:
    """The experiments whose checkpoints an experiment's trials transfer from (transfer_from: {experiment: NAME})."""
    sources = set()
    for variant in expand_grid(spec.get("config") or {}):
        ref = _transfer_reference(variant)
        if isinstance(ref, dict):
            sources.add(ref["experiment"])
    return sources


def read_experiment_file(path: str | os.PathLike) -> dict[str, dict]:
    """The file's {name: spec} mapping, unchecked (UsageError if it is not one)."""
    file = Path(path)
    if not file.is_file():
        raise UsageError(f"experiment file '{path}' does not exist; give the path of a YAML file such as tuned_examples/minigrid_mt3_moore.yaml")
    data = file.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise UsageError(f"'{path}' is not UTF-8 text (byte 0x{data[e.start]:02x} at line {line}); save it as UTF-8 "
                         f"(e.g. iconv -f latin1 -t utf-8 OLD > NEW)") from None
    try:
        experiments = yaml.load(text, Loader=_UniqueKeyLoader)
    except DuplicateKeyError as e:
        raise UsageError(f"'{path}' {e}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise UsageError(f"'{path}' is not valid YAML{where}: {getattr(e, 'problem', e)}; fix the YAML syntax there")
    if not isinstance(experiments, dict) or not experiments:
        raise UsageError(f"'{path}' must map experiment names to {{run, env, stop, config}}; see docs/yaml.md")
    return experiments


class DuplicateKeyError(yaml.YAMLError):
    """A mapping of the file names one key twice (PyYAML would silently keep the last)."""


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.safe_load's loader, but a key given twice in one mapping is a DuplicateKeyError."""

    def construct_document(self, node):
        self._root = node
        return super().construct_document(node)

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *defaults`: its keys may be given again
                    continue
                key, line = self.construct_object(key_node, deep=True), key_node.start_mark.line + 1
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: SafeConstructor's own error
                    continue
                seen[key] = line
                if first is not None:
                    lines = f"lines {first} and {line}" if first != line else f"line {line}"
                    if node is self._root:
                        raise DuplicateKeyError(f"names experiment '{key}' twice ({lines}: only the last would run); "
                                                f"give each experiment its own name")
                    raise DuplicateKeyError(f"gives {_place(self._root, node) or 'a mapping'} the key '{key}' twice "
                                            f"({lines}: only the last would count); keep one of them")
        return super().construct_mapping(node, deep=deep)


def _place(root: yaml.Node, target: yaml.Node, where: str = "") -> str | None:
    """The dotted place of the mapping node `target` under `root`, e.g. 'exp.config.model_config'."""
    if root is target:
        return where
    children = []
    if isinstance(root, yaml.MappingNode):
        children = [(child, f"{where}.{key.value}" if where else str(key.value)) for key, child in root.value]
    elif isinstance(root, yaml.SequenceNode):
        children = [(child, f"{where}[{i}]") for i, child in enumerate(root.value)]
    for child, place in children:
        found = _place(child, target, place)
        if found is not None:
            return found
    return None


def apply_overrides(experiments: dict[str, dict], overrides: Overrides) -> dict[str, dict]:
    """A copy of the experiments with the command line's config, seeds and stop criteria."""
    if overrides.num_seeds is not None and overrides.num_seeds < 1:
        raise UsageError(f"--num-seeds {overrides.num_seeds} is invalid; use --num-seeds 1 or more")
    config = dict(overrides.config or {})
    if overrides.num_seeds is not None:
        config["seed"] = {"grid_search": list(range(overrides.num_seeds))}
    result = {}
    for name, spec in experiments.items():
        spec = copy.deepcopy(spec)
        if isinstance(spec, dict):
            if config:
                spec["config"] = merge_config(spec.get("config") or {}, config)
            if overrides.stop is not None:
                spec["stop"] = overrides.stop
        result[name] = spec
    return result


def merge_config(config: dict, override: dict) -> dict:
    """config with override's keys set; nested mappings (model_config, env_config) are merged."""
    merged = dict(config)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict) and "grid_search" not in value:
            merged[key] = merge_config(merged[key], value)
        else:
            merged[key] = value
    return merged


def parse_json_object(option: str, text: str, example: str) -> dict:
    """The JSON object given to a command-line option, or a UsageError."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = None
    if not isinstance(value, dict):
        raise UsageError(f"{option} {text!r} is not a JSON object; use e.g. {option} '{example}'")
    return value


# ---------------------------------------------------------------------------------------
# Checks


def check_experiment(name: str, spec: Any, earlier: list[str] = ()) -> None:
    """UsageError (one line, with the fix) for anything in one experiment that cannot run as written."""
    try:
        _check_experiment(spec, earlier)
    except (SettingError, ValueError, TypeError, AttributeError) as e:
        raise UsageError(f"experiment '{name}': {str(e).strip().splitlines()[0]}") from None


def _check_experiment(spec: Any, earlier: list[str]) -> None:
    from rllib_moore.algorithms import ALGORITHMS  # here, not at the top: a bad file or option fails before torch loads

    if not isinstance(spec, dict):
        raise SettingError("must be a mapping with run, env, stop and config keys; see docs/yaml.md")
    for key in spec:
        if key not in EXPERIMENT_KEYS:
            raise SettingError(unknown_name_message("key", key, list(EXPERIMENT_KEYS)).replace(f"unknown key '{key}'", f"{key}: unknown key"))
    if "run" not in spec:
        raise SettingError(f"has no 'run'; add 'run: MTPPO' (algorithms: {', '.join(ALGORITHMS)})")
    if spec["run"] not in ALGORITHMS:
        raise SettingError(unknown_name_message("run", spec["run"], list(ALGORITHMS)))
    config = spec.get("config") or {}
    if not isinstance(config, dict):
        raise SettingError("config: must be a mapping of AlgorithmConfig fields")
    env = spec.get("env", config.get("env"))
    if env is None:
        raise SettingError("has no 'env'; add e.g. 'env: minigrid/MT3' (see `rllib list`)")
    _check_stop(spec.get("stop", {}))
    _check_checkpoint_config(spec.get("checkpoint_config") or {})
    if "num_samples" in spec and not integer(1).test(spec["num_samples"]):
        raise SettingError(f"num_samples: {spec['num_samples']!r} is invalid; use an integer >= 1")
    for variant in expand_grid(config):
        _check_transfer_reference(variant, earlier)
        build_config(spec["run"], env, variant)


def _check_stop(stop: Any) -> None:
    if not isinstance(stop, dict):
        raise SettingError("stop: must be a mapping such as {training_iteration: 100}")
    for key, value in stop.items():
        if key not in STOP_KEYS and "/" not in str(key):
            close = difflib.get_close_matches(str(key), STOP_KEYS, n=1, cutoff=0.6)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise SettingError(f"stop.{key}: unknown result key; {hint}use {', '.join(STOP_KEYS)} or a nested key such as "
                               f"evaluation/env_runners/episode_return_mean")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            raise SettingError(f"stop.{key}: {value!r} is invalid; use a number")


def _check_checkpoint_config(checkpoint_config: Any) -> None:
    known = (*CHECKPOINT_KEYS, *OLD_CHECKPOINT_KEYS)
    if not isinstance(checkpoint_config, dict) or set(checkpoint_config) - set(known):
        raise SettingError(f"checkpoint_config {checkpoint_config} is invalid; use a mapping of {', '.join(sorted(known))}")


def _transfer_reference(variant: dict) -> Any:
    """The variant's model_config.transfer_from (None where it has none)."""
    model_config = variant.get("model_config")
    return model_config.get("transfer_from") if isinstance(model_config, dict) else None


def _check_transfer_reference(variant: dict, earlier: list[str]) -> None:
    """`transfer_from: {experiment: NAME}` must name an experiment that runs earlier in the file."""
    ref = _transfer_reference(variant)
    if isinstance(ref, dict) and (set(ref) != {"experiment"} or ref["experiment"] not in earlier):
        raise SettingError(
            f"config.model_config.transfer_from: {ref} must be {{experiment: NAME}} with NAME an experiment "
            f"earlier in the file ({', '.join(earlier) or 'none'}), or a checkpoint path")


def expand_grid(config: Any, where: str = "config") -> list:
    """Every combination of the grid_search values in a (nested) config; SettingError for an empty grid."""
    if isinstance(config, dict):
        if "grid_search" in config:
            options = config["grid_search"]
            if set(config) != {"grid_search"} or not isinstance(options, list) or not options:
                raise SettingError(f"{where}: grid_search must be the only key and hold a non-empty list, "
                                   f"e.g. {{grid_search: [0, 1, 2]}}")
            return [v for option in options for v in expand_grid(option, where)]
        variants: list[dict] = [{}]
        for key, value in config.items():
            variants = [{**v, key: option} for v in variants for option in expand_grid(value, f"{where}.{key}")]
        return variants
    if isinstance(config, list):
        variants = [[]]
        for i, value in enumerate(config):
            variants = [v + [option] for v in variants for option in expand_grid(value, f"{where}[{i}]")]
        return variants
    return [config]


def num_trials(spec: dict) -> int:
    """How many trials Tune makes of an experiment: its grid's variants times num_samples."""
    return len(expand_grid(spec.get("config") or {})) * spec.get("num_samples", 1)


def without_transfer_references(variant: dict) -> dict:
    """The variant without a `transfer_from: {experiment: NAME}`: the base run's checkpoint does not
    exist before it runs, so each trial resolves it (param_space)."""
    if isinstance(_transfer_reference(variant), dict):
        model_config = variant["model_config"]
        return {**variant, "model_config": {k: v for k, v in model_config.items() if k != "transfer_from"}}
    return variant


def build_config(run: str, env: str, variant: dict):
    """The validated AlgorithmConfig of one grid variant (SettingError where it cannot train)."""
    from rllib_moore.algorithms import ALGORITHMS
    from rllib_moore.algorithms.checks import check_not_derived

    config = ALGORITHMS[run].get_default_config()
    variant = {**variant, "env": env}
    check_not_derived(config, variant, "config")
    variant = without_transfer_references(variant)
    config.update_from_dict(variant)
    config.environment(env, env_config=variant.get("env_config") or {})
    logging.disable(logging.WARNING)  # RLlib's validate() warns about its API stack
    try:
        config.validate()
    finally:
        logging.disable(logging.NOTSET)
    if isinstance(_transfer_reference(variant), str):
        from rllib_moore.envs.multitask import task_set_of

        config.get_rl_module_spec(env=task_set_of(config).make(0)).build()  # loads and checks the experts
    return config


# ---------------------------------------------------------------------------------------
# From an experiment to Tune


def param_space(spec: dict, storage: Path, *, local_mode: bool = False, num_gpus: int | None = None) -> dict:
    """The Tune param_space of one experiment: its config, env, the run options, transfer references."""
    return resolve_transfer_references(config_with_run_options(spec, local_mode=local_mode, num_gpus=num_gpus), storage)


def config_with_run_options(spec: dict, *, local_mode: bool = False, num_gpus: int | None = None) -> dict:
    """The file's config with its env and the run's options (local mode: no actors; a GPU per learner)."""
    config = dict(spec.get("config") or {})
    config["env"] = spec.get("env", config.get("env"))
    if local_mode:
        config.update(num_env_runners=0, evaluation_num_env_runners=0, evaluation_parallel_to_training=False)
    if num_gpus and "num_gpus_per_learner" not in config:
        config["num_gpus_per_learner"] = 1
    return config


def resolve_transfer_references(config: Any, storage: Path) -> Any:
    """Turns every `transfer_from: {experiment: NAME}` into a Tune sample_from that finds, for each
    trial, the checkpoint of NAME's trial with the same seed and network."""
    from ray import tune

    from rllib_moore.transfer import find_base_checkpoint

    if isinstance(config, dict):
        if set(config) == {"experiment"}:
            base_dir = str(storage / config["experiment"])
            return tune.sample_from(lambda spec: find_base_checkpoint(base_dir, spec.config))
        return {k: resolve_transfer_references(v, storage) for k, v in config.items()}
    if isinstance(config, list):
        return [resolve_transfer_references(v, storage) for v in config]
    return config


def checkpoint_config_kwargs(spec: dict) -> dict:
    """The experiment's checkpoint_config as tune.CheckpointConfig keyword arguments."""
    return {OLD_CHECKPOINT_KEYS.get(k, k): v for k, v in (spec.get("checkpoint_config") or {}).items()}


def check_trials_fit(name: str, spec: dict, *, num_cpus: int, num_gpus: int | None, local_mode: bool) -> None:
    """UsageError if a trial needs more CPUs (or GPUs) than a local Ray instance will have: Tune would
    otherwise leave it pending forever. GPUs are checked only where num_gpus is given."""
    from rllib_moore.algorithms import ALGORITHMS

    available = {"CPU": num_cpus}
    if num_gpus is not None:
        available["GPU"] = num_gpus
    option = {"CPU": "--ray-num-cpus", "GPU": "--ray-num-gpus"}
    logging.disable(logging.WARNING)  # RLlib's validate() warns about its API stack
    try:
        variants = expand_grid(config_with_run_options(spec, local_mode=local_mode, num_gpus=num_gpus))
        needs = [ALGORITHMS[spec["run"]].default_resource_request(without_transfer_references(v)).required_resources
                 for v in variants]
    finally:
        logging.disable(logging.NOTSET)
    for need in needs:
        for kind, have in available.items():
            if need.get(kind, 0) > have:
                raise UsageError(
                    f"experiment '{name}': a trial needs {need[kind]:g} {kind}s (main process, env runners, "
                    f"learners) but the local Ray instance has {have:g}; pass {option[kind]} "
                    f"{math.ceil(need[kind])}, or lower num_env_runners, evaluation_num_env_runners or num_learners"
                )
