"""The transfer setting: frozen experts from a base run, fresh task encoder and heads; bad sources."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from rllib_moore.algorithms import MTPPOConfig
from rllib_moore.modules.ppo_module import MoorePPOTorchRLModule
from rllib_moore.modules.transfer import MODULE_PATH, load_saved_module

pytestmark = pytest.mark.usefixtures("ray_local")


def small_config(env: str, **model) -> MTPPOConfig:
    return (
        MTPPOConfig()
        .environment(env)
        .rl_module(model_config={"method": "moore", "num_experts": 2, **model})
        .multitask(steps_per_task=32, minibatch_size_per_task=16, eval_episodes_per_task=1)
        .training(num_epochs=1)
        .evaluation(evaluation_interval=None)
        .debugging(seed=0)
    )


@pytest.fixture(scope="module")
def base_checkpoint(tmp_path_factory) -> str:
    """A MOORE run on MT3 (k = 2), one iteration, saved."""
    algo = small_config("minigrid/MT3").build_algo()
    try:
        algo.train()
        return algo.save_to_path(str(tmp_path_factory.mktemp("base") / "checkpoint"))
    finally:
        algo.stop()


def module_of(algo):
    return algo.learner_group._learner.module["default_policy"]


def experts_of(module) -> dict[str, torch.Tensor]:
    return {f"{n}.{k}": v.detach().clone() for n in ("actor", "critic")
            for k, v in getattr(module, n).experts.state_dict().items()}


def test_transfer_freezes_the_base_experts_and_trains_new_heads(base_checkpoint):
    base = experts_of(load_saved_module(base_checkpoint))
    algo = small_config("minigrid/MT5-novel", transfer_from=base_checkpoint).build_algo()
    try:
        module = module_of(algo)
        assert module.num_tasks == 2  # DoorKey-6x6, DistShift1: new heads and task encoder for them
        start = experts_of(module)
        assert all(torch.equal(start[k], base[k]) for k in base)
        assert not any(p.requires_grad for n in ("actor", "critic") for p in getattr(module, n).experts.parameters())
        heads = [p.detach().clone() for p in module.actor.head.parameters()]
        encoder = module.actor.task_encoder.weight.detach().clone()
        result = algo.train()
        assert math.isfinite(result["learners"]["default_policy"]["policy_loss"])
        after = experts_of(module)
        assert all(torch.equal(after[k], base[k]) for k in base)  # every expert weight unchanged
        assert not torch.equal(module.actor.task_encoder.weight, encoder)
        assert any(not torch.equal(p, h) for p, h in zip(module.actor.head.parameters(), heads))
        runner_module = algo.env_runner.module  # the env runner acts with the same frozen experts
        assert torch.equal(runner_module.actor.experts.state_dict()["net.0.weight"], base["actor.net.0.weight"])
    finally:
        algo.stop()


@pytest.mark.parametrize("model, message", [
    ({"num_experts": 3}, "experts do not fit"),
    ({"method": "moe"}, "trained with method moore"),
])
def test_transfer_from_a_mismatched_checkpoint_fails_clearly(base_checkpoint, model, message):
    with pytest.raises(ValueError, match=message):
        small_config("minigrid/MT5-novel", transfer_from=base_checkpoint, **model).build_algo()


def module_for(obs_shape: tuple, transfer_from: str) -> MoorePPOTorchRLModule:
    """A learner's MTPPO module for 2 tasks on observations of obs_shape, transferring from a checkpoint."""
    space = gym.spaces.Dict({"obs": gym.spaces.Box(0.0, 255.0, obs_shape, np.float32), "task_id": gym.spaces.Discrete(2)})
    return MoorePPOTorchRLModule(observation_space=space, action_space=gym.spaces.Discrete(7),
                                 model_config={"method": "moore", "num_experts": 2, "transfer_from": transfer_from})


def test_transfer_from_the_saved_rl_module_directory(base_checkpoint):
    """The RLModule directory inside the checkpoint serves as well as the checkpoint."""
    module_dir = str(Path(base_checkpoint).joinpath(*MODULE_PATH))
    base = experts_of(load_saved_module(base_checkpoint))
    module = module_for((3, 7, 7), module_dir)
    assert all(torch.equal(experts_of(module)[k], base[k]) for k in base)
    assert not any(p.requires_grad for p in module.critic.experts.parameters())


@pytest.mark.parametrize("source, obs_shape, message", [
    ("missing", (3, 7, 7), "does not exist; pass a checkpoint_NNNNNN directory"),
    ("empty", (3, 7, 7), "is not a checkpoint with an RLModule"),
    ("base", (12,), r"trained on observations of shape \(3, 7, 7\), this run's are \(12,\)"),
])
def test_transfer_from_a_bad_source_is_one_line_with_the_fix(base_checkpoint, tmp_path, source, obs_shape, message):
    (tmp_path / "empty").mkdir()
    path = base_checkpoint if source == "base" else str(tmp_path / source)
    with pytest.raises(ValueError, match=message) as error:
        module_for(obs_shape, path)
    assert "\n" not in str(error.value)


def test_a_sweep_stopped_between_its_transfer_trials_resumes_every_trial_and_the_experiment_not_reached(transfer_sweep):
    """conftest.py's transfer_sweep: Ctrl-C after the first transfer trial exits 130 (the trials Tune
    had not made yet are not finished; the scratch experiment not started), and --resume runs the
    transfer trials left, each from its own seed's base (Tune keeps no param_space across a restore:
    without the CLI giving it again, their references stay unresolved), then the scratch experiment;
    the finished base trials do not run again."""
    sweep = transfer_sweep
    assert sweep.interrupted == 130 and 1 <= sweep.transfer_trials_at_stop < 3 and not sweep.scratch_existed_at_stop, sweep
    assert sweep.resumed.returncode == 0, sweep.resumed.stdout[-2000:] + sweep.resumed.stderr[-2000:]
    for experiment in ("mt3-comparison", "mt5-transfer", "mt5-scratch"):
        trials = sorted((sweep.results / experiment).glob("*/result.json"))
        assert len(trials) == 3 and all(len(t.read_text().splitlines()) == 1 for t in trials), experiment
    transferred = sorted((sweep.results / "mt5-transfer").glob("*/params.json"))
    for params in transferred:
        config = json.loads(params.read_text())
        base_trial = Path(config["model_config"]["transfer_from"]).parent
        assert base_trial.parent == sweep.results / "mt3-comparison"
        base_config = json.loads((base_trial / "params.json").read_text())
        assert (base_config["seed"], base_config["model_config"]["method"]) == (config["seed"], "moore")


def base_and_transfer_file() -> dict:
    """A tiny experiment file: MOORE (k = 2) on MT3, seeds 0 and 1, then each seed's transfer to the
    MT5 novel tasks; one iteration each, checkpointed at the end."""
    small = {"steps_per_task": 32, "minibatch_size_per_task": 16, "num_epochs": 1, "eval_episodes_per_task": 1,
             "evaluation_num_env_runners": 0, "evaluation_parallel_to_training": False, "learner_num_threads": 1}
    model = {"method": "moore", "num_experts": 2}
    return {
        "base": {"run": "MTPPO", "env": "minigrid/MT3", "stop": {"training_iteration": 1},
                 "checkpoint_config": {"checkpoint_at_end": True},
                 "config": {**small, "seed": {"grid_search": [0, 1]}, "model_config": model}},
        "transfer": {"run": "MTPPO", "env": "minigrid/MT5-novel", "stop": {"training_iteration": 1},
                     "checkpoint_config": {"checkpoint_at_end": True},
                     "config": {**small, "seed": {"grid_search": [0, 1]},
                                "model_config": {**model, "transfer_from": {"experiment": "base"}}}},
    }


def test_a_transfer_source_that_is_not_an_earlier_experiment_or_a_checkpoint_exits_2(tmp_path):
    from console import rllib

    spec = base_and_transfer_file()
    spec["transfer"]["config"]["model_config"]["transfer_from"] = {"experiment": "later"}
    (tmp_path / "bad.yaml").write_text(json.dumps(spec))
    res = rllib("train", "file", str(tmp_path / "bad.yaml"), "--storage-path", str(tmp_path / "other"), cwd=tmp_path)
    assert res.returncode == 2 and "earlier in the file" in res.stderr and not (tmp_path / "other").exists()
    spec["transfer"]["config"]["model_config"]["transfer_from"] = str(tmp_path / "missing")
    (tmp_path / "bad.yaml").write_text(json.dumps(spec))
    res = rllib("train", "file", str(tmp_path / "bad.yaml"), "--storage-path", str(tmp_path / "other"), cwd=tmp_path)
    assert res.returncode == 2 and "does not exist" in res.stderr and not (tmp_path / "other").exists()
