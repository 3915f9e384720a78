"""Shared fixtures."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest
import ray

from rllib_moore.envs import get_task_set, register_envs


@pytest.fixture(scope="module")
def ray_local():
    """A small local Ray instance with the task sets registered, for one test module."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, ignore_reinit_error=True)
    register_envs()
    yield
    ray.shutdown()


@pytest.fixture(scope="session")
def minigrid_space() -> gym.spaces.Dict:
    """The observation space of MiniGrid MT3's tasks: {"obs": [3, 7, 7], "task_id": Discrete(3)}."""
    env = get_task_set("minigrid/MT3").make(0)
    space = env.observation_space
    env.close()
    return space


@pytest.fixture(scope="session")
def transfer_sweep(tmp_path_factory) -> Path:
    """The results directory of tuned_examples/sweeps/minigrid_transfer_mt3_mt5.yaml cut to seeds
    0 and 1, MOORE alone, one tiny iteration (base, transfer and scratch experiments)."""
    from console import rllib

    work = tmp_path_factory.mktemp("transfer")
    tiny = {"steps_per_task": 32, "minibatch_size_per_task": 16, "num_epochs": 1, "eval_episodes_per_task": 1,
            "evaluation_num_env_runners": 0, "evaluation_parallel_to_training": False, "learner_num_threads": 1,
            "model_config": {"method": "moore"}}
    sweep = Path(__file__).resolve().parents[1] / "tuned_examples/sweeps/minigrid_transfer_mt3_mt5.yaml"
    out = rllib("train", "file", str(sweep), "--num-seeds", "2", "--stop", '{"training_iteration": 1}',
                "--config", json.dumps(tiny), "--local-mode", "--max-concurrent-trials", "1",
                "--storage-path", str(work / "results"), "--ray-num-cpus", "2", cwd=work)
    assert out.returncode == 0, out.stderr[-3000:]
    return work / "results"
