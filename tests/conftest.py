"""Shared fixtures."""

from __future__ import annotations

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
