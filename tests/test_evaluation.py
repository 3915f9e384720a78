"""The paper's evaluation (PerTaskEvaluator): every episode slot runs exactly one episode, with one
env per episode or, with envs_per_task, fewer envs reused in rounds."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from rllib_moore.algorithms.evaluation import PerTaskEvaluator
from rllib_moore.envs import get_task_set
from rllib_moore.modules import MoorePPOTorchRLModule

EPISODES = 5


@pytest.fixture(scope="module")
def task_set():
    return get_task_set("minigrid/MT3")


@pytest.fixture(scope="module")
def module(task_set):
    torch.manual_seed(0)
    env = task_set.make(0)
    return RLModuleSpec(
        module_class=MoorePPOTorchRLModule, observation_space=env.observation_space,
        action_space=env.action_space, model_config={"method": "moore", "num_experts": 2},
    ).build()


class CountingEnv(gym.Wrapper):
    """Counts the episodes an env runs."""

    def __init__(self, env):
        super().__init__(env)
        self.episodes = 0

    def reset(self, **kwargs):
        self.episodes += 1
        return self.env.reset(**kwargs)


@pytest.mark.parametrize("envs_per_task, n_envs, n_rounds", [(None, 3 * EPISODES, 1), (2, 3 * 2, 3), (1, 3, EPISODES)])
def test_every_slot_runs_one_episode(task_set, module, envs_per_task, n_envs, n_rounds):
    slots = list(range(task_set.num_tasks * EPISODES))
    evaluator = PerTaskEvaluator(task_set, EPISODES, slots, seed=0, envs_per_task=envs_per_task)
    evaluator.slot_envs = [CountingEnv(env) for env in evaluator.slot_envs]  # one counter per slot (seeds: unseeded)
    envs = {id(env.env) for env in evaluator.slot_envs}
    assert len(envs) == n_envs and len(evaluator.rounds) == n_rounds
    # A round holds each env at most once, and its slots' envs are of the slots' own tasks.
    for episode_slots in evaluator.rounds:
        assert len({id(evaluator.slot_envs[k].env) for k in episode_slots}) == len(episode_slots)
    assert sorted(k for r in evaluator.rounds for k in r) == list(range(len(slots)))
    for k, env in enumerate(evaluator.slot_envs):
        assert env.env.task_id == evaluator.tasks[k]

    out = evaluator.run(module)
    assert [env.episodes for env in evaluator.slot_envs] == [1] * len(slots)
    assert out["task"].tolist() == [s // EPISODES for s in slots]
    assert np.isfinite(out["return"]).all() and out["steps"] >= len(slots)


def test_the_same_seed_gives_the_same_episodes(task_set, module):
    slots = list(range(task_set.num_tasks * EPISODES))
    runs = [PerTaskEvaluator(task_set, EPISODES, slots, seed=3, envs_per_task=2).run(module) for _ in range(2)]
    assert runs[0]["steps"] == runs[1]["steps"]
    np.testing.assert_array_equal(runs[0]["return"], runs[1]["return"])
