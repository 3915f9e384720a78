"""Every setting is checked once, before anything runs: the YAML spec, the overrides and the Python API."""

from __future__ import annotations

import copy
import logging
from pathlib import Path

import pytest
import yaml

from rllib_moore.algorithms import MTPPOConfig, MTSACConfig
from rllib_moore.errors import UsageError
from rllib_moore.rules import SettingError
from rllib_moore.spec import Overrides, expand_grid, load_experiments, select_experiments

from console import rllib, rllib_main

ROOT = Path(__file__).resolve().parents[1]
MT3 = yaml.safe_load((ROOT / "tuned_examples" / "minigrid_mt3_moore.yaml").read_text())
MT10 = yaml.safe_load((ROOT / "tuned_examples" / "mt10_moore.yaml").read_text())


def edited(base: dict, edit) -> dict:
    """A copy of a tuned example's experiments with `edit` applied to its one experiment's spec."""
    experiments = copy.deepcopy(base)
    edit(next(iter(experiments.values())))
    return experiments


def set_config(**changes):
    return lambda spec: spec["config"].update(changes)


def set_model(**changes):
    return lambda spec: spec["config"]["model_config"].update(changes)


# (tuned example, edit, the message's words). The first seven trained silently or failed deep
# inside a trial before the spec checked them.
BAD_SPECS = {
    "model_config typo": (MT3, set_model(num_expert=4), "config.model_config.num_expert: unknown key; did you mean 'num_experts'?"),
    "env_config typo": (MT3, set_config(env_config={"taskz": ["MiniGrid-Empty-5x5-v0"]}),
                        "config.env_config.taskz: unknown key; did you mean 'tasks'?"),
    "empty task list": (MT3, set_config(env_config={"tasks": []}), "env_config.tasks: [] is invalid; use a non-empty list"),
    "empty grid": (MT3, set_config(seed={"grid_search": []}), "config.seed: grid_search must be the only key and hold a non-empty list"),
    "negative lr": (MT3, set_config(lr=-1.0), "config.lr: -1.0 is invalid; use a number > 0"),
    "zero minibatch": (MT3, set_config(minibatch_size_per_task=0), "config.minibatch_size_per_task: 0 is invalid; use an integer >= 1"),
    "gamma as text": (MT3, set_config(gamma="high"), "config.gamma: 'high' is invalid; use a number in (0, 1]"),
    "config typo": (MT3, set_config(stesp_per_task=10), "config.stesp_per_task: unknown key; did you mean 'steps_per_task'?"),
    "float epochs": (MT3, set_config(num_epochs=2.5), "config.num_epochs: 2.5 is invalid; use an integer >= 1"),
    "bool as text": (MT3, set_config(pcgrad="yes"), "config.pcgrad: 'yes' is invalid; use true or false"),
    "an RLlib field's type": (MT3, set_config(explore="no"), "config.explore: 'no' is invalid; use true or false"),
    "derived batch size": (MT3, set_config(train_batch_size_per_learner=500),
                           "config.train_batch_size_per_learner: is derived from the multi-task settings and would be replaced; set steps_per_task"),
    "method typo": (MT3, set_model(method="moorr"), "config.model_config.method: 'moorr' is invalid; did you mean 'moore'?"),
    "method in a grid": (MT3, set_model(method={"grid_search": ["moore", "mooe"]}), "config.model_config.method: 'mooe' is invalid"),
    "grid of a non-list": (MT3, set_model(num_experts={"grid_search": 3}), "config.model_config.num_experts: grid_search must"),
    "too many experts": (MT3, set_model(num_experts=1025), "larger than the representation size 1024"),
    "first expert outside": (MT3, set_model(first_expert=2), "model_config.first_expert: 2 is invalid; use an expert index 0..1"),
    "head width": (MT3, set_model(head_hidden=0), "config.model_config.head_hidden: 0 is invalid; use an integer >= 1 or null"),
    "unknown task id": (MT3, set_config(env_config={"tasks": ["MiniGrid-Nope-v0"]}), "env_config.tasks: unknown task 'MiniGrid-Nope-v0'"),
    "unknown task set": (MT3, lambda spec: spec.update(env="minigrid/MT4"), "env: unknown task set 'minigrid/MT4'; did you mean"),
    "unknown run": (MT3, lambda spec: spec.update(run="MTPP0"), "unknown run 'MTPP0'; did you mean 'MTPPO'?"),
    "no run": (MT3, lambda spec: spec.pop("run"), "has no 'run'"),
    "top-level typo": (MT3, lambda spec: spec.update(stopp={}), "stopp: unknown key; did you mean 'stop'?"),
    "stop typo": (MT3, lambda spec: spec.update(stop={"training_iterations": 2}),
                  "stop.training_iterations: unknown result key; did you mean 'training_iteration'?"),
    "stop as text": (MT3, lambda spec: spec.update(stop={"training_iteration": "ten"}), "stop.training_iteration: 'ten' is invalid; use a number"),
    "num_samples": (MT3, lambda spec: spec.update(num_samples=0), "num_samples: 0 is invalid; use an integer >= 1"),
    "checkpoint_config": (MT3, lambda spec: spec.update(checkpoint_config={"every": 3}), "checkpoint_config {'every': 3} is invalid"),
    "sac typo": (MT10, set_config(batch_size_per_tsk=64), "config.batch_size_per_tsk: unknown key; did you mean 'batch_size_per_task'?"),
    "sac tau": (MT10, set_config(tau=2.0), "config.tau: 2.0 is invalid; use a number in (0, 1]"),
    "sac protocol": (MT10, set_config(eval_protocol="papr"), "config.eval_protocol: 'papr' is invalid; did you mean 'paper'?"),
    "benchmark seed": (MT10, set_config(env_config={"benchmark_seed": "zero"}), "config.env_config.benchmark_seed: 'zero' is invalid; use an integer >= 0"),
    "unbalanced envs": (MT10, set_config(num_envs_per_env_runner=15), "cannot give 10 tasks equal samples; use a multiple of 10"),
}


@pytest.mark.parametrize("case", sorted(BAD_SPECS))
def test_bad_spec_is_one_line_naming_the_key_and_the_fix(tmp_path, case):
    base, edit, message = BAD_SPECS[case]
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(edited(base, edit)))
    with pytest.raises(UsageError) as error:
        load_experiments(path)
    text = str(error.value)
    assert "\n" not in text and text.startswith("experiment '")
    assert message in text


@pytest.mark.parametrize("override, message", [
    (Overrides(config={"model_config": {"num_expert": 4}}), "config.model_config.num_expert: unknown key"),
    (Overrides(config={"gamma": 1.5}), "config.gamma: 1.5 is invalid"),
    (Overrides(stop={"training_iteration": None}), "stop.training_iteration: None is invalid"),
    (Overrides(num_seeds=0), "--num-seeds 0 is invalid"),
])
def test_overrides_are_checked_after_they_apply(tmp_path, override, message):
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(MT3))
    with pytest.raises(UsageError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_experiments(path, override)


def test_every_grid_variant_is_expanded():
    config = {"seed": {"grid_search": [0, 1]}, "model_config": {"method": {"grid_search": ["moore", "moe"]}, "num_experts": 2}}
    variants = expand_grid(config)
    assert len(variants) == 4 and {(v["seed"], v["model_config"]["method"]) for v in variants} == {
        (s, m) for s in (0, 1) for m in ("moore", "moe")}


TRANSFER_FILE = ROOT / "tuned_examples" / "sweeps" / "minigrid_transfer_mt5_mt7.yaml"


def test_experiments_selects_in_the_files_order_and_a_left_out_source_must_have_run(tmp_path):
    experiments = load_experiments(TRANSFER_FILE)
    assert list(select_experiments(experiments, None, tmp_path)) == ["mt5-comparison", "mt7-transfer", "mt7-scratch"]
    assert list(select_experiments(experiments, ["mt7-scratch", "mt5-comparison"], tmp_path)) == ["mt5-comparison", "mt7-scratch"]
    assert list(select_experiments(experiments, ["mt5-comparison", "mt7-transfer"], tmp_path)) == ["mt5-comparison", "mt7-transfer"]
    with pytest.raises(UsageError, match="'mt7-transfer' transfers from 'mt5-comparison', which is left out and not in"):
        select_experiments(experiments, ["mt7-transfer"], tmp_path)
    (tmp_path / "mt5-comparison").mkdir()  # the base runs of an earlier `--experiments mt5-comparison`
    assert list(select_experiments(experiments, ["mt7-transfer"], tmp_path)) == ["mt7-transfer"]
    with pytest.raises(UsageError, match="unknown experiment 'mt7-scrach'; did you mean 'mt7-scratch'"):
        select_experiments(experiments, ["mt7-scrach"], tmp_path)
    with pytest.raises(UsageError, match="--experiments names no experiment"):
        select_experiments(experiments, [], tmp_path)


# The seven inputs of the spec issue, through the command line: exit 2, one line, nothing written.
CLI_CASES = ["model_config typo", "env_config typo", "empty task list", "empty grid", "negative lr", "zero minibatch", "gamma as text"]


def test_bad_specs_exit_2_through_the_command_line_and_write_nothing(tmp_path):
    for i, case in enumerate(CLI_CASES):
        base, edit, message = BAD_SPECS[case]
        (tmp_path / "exp.yaml").write_text(yaml.safe_dump(edited(base, edit)))
        args = ("train", "file", "exp.yaml", "--storage-path", str(tmp_path / "results"))
        # The first through the `rllib` command itself, the others through its main() (console.py).
        out = rllib(*args, cwd=tmp_path, timeout=120) if i == 0 else rllib_main(*args, cwd=tmp_path)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2, (case, out.stderr[-2000:])
        assert len(lines) == 1 and lines[0].startswith("rllib: error: experiment ") and message in lines[0], (case, out.stderr)
        assert not (tmp_path / "results").exists()


# -- the Python API -------------------------------------------------------------------------

API_CASES = {
    "model_config typo": (lambda: MTPPOConfig().environment("minigrid/MT3").rl_module(model_config={"num_expert": 4}),
                          "model_config.num_expert: unknown key; did you mean 'num_experts'?"),
    "gamma as text": (lambda: MTPPOConfig().environment("minigrid/MT3").training(gamma="high"), "config.gamma: 'high' is invalid"),
    "negative lr": (lambda: MTPPOConfig().environment("minigrid/MT3").training(lr=-1.0), "config.lr: -1.0 is invalid"),
    "zero minibatch": (lambda: MTPPOConfig().environment("minigrid/MT3").multitask(minibatch_size_per_task=0),
                       "config.minibatch_size_per_task: 0 is invalid"),
    "env_config typo": (lambda: MTPPOConfig().environment("minigrid/MT3", env_config={"taskz": []}), "env_config.taskz: unknown key"),
    "too many experts": (lambda: MTSACConfig().environment("metaworld/MT10-rand").rl_module(model_config={"num_experts": 401}),
                         "num_experts: 401 is larger than the representation size 400"),
    "sac alpha lr": (lambda: MTSACConfig().environment("metaworld/MT10-rand").training(alpha_lr=0.0), "config.alpha_lr: 0.0 is invalid"),
}


@pytest.mark.parametrize("case", sorted(API_CASES))
def test_python_api_raises_value_error_at_validate(case):
    make, message = API_CASES[case]
    config = make()  # the builder methods take anything, as RLlib's do
    with pytest.raises(ValueError) as error:
        config.validate()
    assert isinstance(error.value, SettingError) and message in str(error.value)


def test_update_from_dict_rejects_an_unknown_key():
    with pytest.raises(SettingError, match="config.lrr: unknown key; did you mean 'lr'?"):
        MTPPOConfig().update_from_dict({"lrr": 1e-3})


@pytest.mark.parametrize("config", [MTPPOConfig().environment("minigrid/MT3"), MTSACConfig().environment("metaworld/MT10-rand")],
                         ids=["MTPPO", "MTSAC"])
def test_a_validated_config_round_trips_through_its_dict(config):
    """What Tune does with param_space=config.to_dict(): every key of a validated config passes."""
    config.validate()
    restored = type(config)().update_from_dict(config.to_dict())
    restored.validate()
    assert restored.steps_per_task if isinstance(config, MTPPOConfig) else restored.steps_per_iteration


def test_the_old_method_names_still_train_the_one_expert_network(caplog):
    config = MTPPOConfig().environment("minigrid/MT3").rl_module(model_config={"method": "mtppo"})
    with caplog.at_level(logging.WARNING, logger="rllib_moore.modules.methods"):
        config.validate()
        from rllib_moore.modules.methods import network_config

        assert network_config({"method": "mtsac"}).method == "single_expert"
    assert "'mtsac' is deprecated; use 'single_expert'" in caplog.text
