"""Reliability (issue #6): an env runner whose env crashes is restarted while training goes on
(MTPPO and MTSAC), and with restart_failed_sub_environments the runner recreates its envs instead.
(A run killed with SIGKILL or stopped with Ctrl-C and resumed: test_resume.py.)"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import ray
import ray.tune
import torch

import crashing_env  # tests/crashing_env.py: registers MiniGrid-CrashOnce-v0
from rllib_moore.algorithms.env_runner import RECREATED_ENVS_SEED_STRIDE
from rllib_moore.algorithms import MTPPOConfig

TESTS = Path(__file__).resolve().parent

# ---------------------------------------------------------------------------------------
# A crashing env runner.


@pytest.fixture
def ray_with_crashing_env(tmp_path):
    """Ray whose workers import tests/crashing_env.py and crash once (marker in tmp_path)."""
    marker = tmp_path / "crashed"
    if ray.is_initialized():
        ray.shutdown()
    pythonpath = os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH")) if p)
    ray.init(address="local", num_cpus=2, include_dashboard=False,
             runtime_env={"env_vars": {"PYTHONPATH": pythonpath, crashing_env.MARKER_VAR: str(marker)}})
    ray.tune.register_env(crashing_env.ENV_NAME, crashing_env.make_env)
    yield marker
    ray.shutdown()


def _runner_pids(algo) -> list[int]:
    return algo.env_runner_group.foreach_env_runner(lambda runner: os.getpid(), local_env_runner=False)


STEPS_PER_TASK, N_TASKS = 64, 2  # the MTPPO crash tests: a batch of 128 env steps an iteration


def crash_once_mtppo_config() -> MTPPOConfig:
    """MTPPO on [CrashOnce, DoorKey-5x5] with one remote env runner, whose sub-env 0 raises at its
    step 100, i.e. in iteration 2."""
    return (
        MTPPOConfig()
        .environment(crashing_env.ENV_NAME, env_config={"tasks": [crashing_env.CRASH_ID, "MiniGrid-DoorKey-5x5-v0"]})
        .rl_module(model_config={"method": "moore", "num_experts": 2})
        .multitask(steps_per_task=STEPS_PER_TASK, minibatch_size_per_task=32, eval_episodes_per_task=1)
        .training(num_epochs=1)
        .env_runners(num_env_runners=1)
        .debugging(seed=0)
    )


def test_crashed_env_runner_is_restarted_and_training_goes_on(ray_with_crashing_env):
    marker = ray_with_crashing_env
    n_tasks, batch = N_TASKS, STEPS_PER_TASK * N_TASKS
    config = (
        crash_once_mtppo_config()
        .fault_tolerance(restart_failed_env_runners=True, delay_between_env_runner_restarts_s=0.0)
        # An iteration samples until it has a full batch, so the iteration during which the
        # runner restarts waits for it instead of training on nothing.
        .reporting(min_sample_timesteps_per_iteration=batch)
    )
    algo = config.build_algo()
    try:
        first_pid = _runner_pids(algo)
        results = [algo.train() for _ in range(3)]
        runner_pid = _runner_pids(algo)
        learner_state = algo.learner_group._learner.module["default_policy"].state_dict()
        runner_state = algo.env_runner_group.foreach_env_runner(
            lambda runner: {k: v.detach().clone() for k, v in runner.module.state_dict().items()},
            local_env_runner=False,
        )
    finally:
        algo.stop()

    # The crash was raised, once, in the first env runner, and that runner was replaced.
    assert marker.read_text().split() == [str(first_pid[0])]
    assert len(runner_pid) == 1 and runner_pid != first_pid
    ft = [r["fault_tolerance"] for r in results]
    assert [f["num_remote_worker_restarts"] for f in ft] == [0, 1, 1]
    assert [f["num_healthy_workers"] for f in ft] == [1, 1, 1]
    assert all(f["num_env_runners_dropped_lifetime"] == 0 for f in ft)
    # Every iteration trained on a full batch; the counters went on from where they were.
    assert [r["training_iteration"] for r in results] == [1, 2, 3]
    assert [r["env_runners"]["num_env_steps_sampled"] for r in results] == [batch] * 3
    assert [r["num_env_steps_sampled_lifetime"] for r in results] == [batch, 2 * batch, 3 * batch]
    trained = [r["learners"]["__all_modules__"]["num_env_steps_trained_lifetime"] for r in results]
    assert trained[0] > 0 and trained[0] < trained[1] < trained[2]
    for r in results:
        learner = r["learners"]["default_policy"]
        assert all(np.isfinite(learner[k]) for k in ("policy_loss", "vf_loss", "entropy"))
        assert r["evaluation"]["env_runners"]["num_episodes"] == n_tasks
    # The restarted runner samples with the learner's current weights.
    for key, value in runner_state[0].items():
        assert torch.equal(value, learner_state[key]), key


def _train_through_a_crash(config, iterations: int) -> tuple[list[int], list[dict], list[int]]:
    """(env runner pids before, the iterations' results, env runner pids after) of a fresh algorithm."""
    algo = config.build_algo()
    try:
        first_pid = _runner_pids(algo)
        results = [algo.train() for _ in range(iterations)]
        return first_pid, results, _runner_pids(algo)
    finally:
        algo.stop()


def test_failed_sub_env_is_recreated_in_its_env_runner(ray_with_crashing_env):
    marker = ray_with_crashing_env
    batch = STEPS_PER_TASK * N_TASKS
    config = crash_once_mtppo_config().fault_tolerance(
        restart_failed_env_runners=True, restart_failed_sub_environments=True)
    algo = config.build_algo()
    try:
        first_pid = _runner_pids(algo)
        results = [algo.train() for _ in range(3)]
        runner_pid = _runner_pids(algo)
        seeds = algo.env_runner_group.foreach_env_runner(
            lambda runner: [env.unwrapped.np_random_seed for env in runner.env.unwrapped.envs], local_env_runner=False)
    finally:
        algo.stop()

    # The env crashed once, in that runner, which recreated its envs and was not itself restarted.
    assert marker.read_text().split() == [str(first_pid[0])]
    # The recreated envs were seeded: runner 1's first sub-env seed (0 + 1 * N_TASKS), one stride
    # further, + the sub-env index.
    assert seeds == [[N_TASKS + RECREATED_ENVS_SEED_STRIDE + i for i in range(N_TASKS)]]
    assert runner_pid == first_pid
    assert [r["fault_tolerance"]["num_remote_worker_restarts"] for r in results] == [0, 0, 0]
    assert [r["env_runners"].get("num_env_step_failures", 0) for r in results] == [0, 1, 1]
    # The iteration of the crash still sampled a full, balanced batch and trained on it.
    assert [r["env_runners"]["num_env_steps_sampled"] for r in results] == [batch] * 3
    for r in results:
        assert np.isfinite(r["learners"]["default_policy"]["policy_loss"])


def test_mtsac_keeps_training_through_an_env_runner_restart(ray_with_crashing_env):
    marker = ray_with_crashing_env
    from rllib_moore.algorithms import MTSACConfig

    steps_per_iteration, n_tasks = 40, 2  # vector steps; sub-env 0 raises at its step 100, in iteration 3
    config = (
        MTSACConfig()
        .environment(crashing_env.ENV_NAME, env_config={"tasks": [crashing_env.CONTINUOUS_CRASH_ID, "Pendulum-v1"]})
        .rl_module(model_config={"method": "moore", "num_experts": 2})
        .env_runners(num_env_runners=1)
        .fault_tolerance(restart_failed_env_runners=True, delay_between_env_runner_restarts_s=0.0)
        .update_from_dict({"steps_per_iteration": steps_per_iteration, "learning_starts_per_task": 10,
                           "batch_size_per_task": 8, "replay_capacity_per_task": 1000,
                           "evaluation_interval": None, "seed": 0})
    )
    first_pid, results, runner_pid = _train_through_a_crash(config, iterations=4)

    assert marker.read_text().split() == [str(first_pid[0])]
    assert runner_pid != first_pid
    assert [r["fault_tolerance"]["num_remote_worker_restarts"] for r in results] == [0, 0, 1, 1]
    # Every iteration sampled its full share; the replay got it, task-balanced.
    batch = steps_per_iteration * n_tasks
    assert all(r["env_runners"]["num_env_steps_sampled"] >= batch for r in results)
    per_task = [r["replay_transitions_per_task"] for r in results]
    assert per_task == sorted(per_task) and per_task[-1] >= 4 * steps_per_iteration
    for r in results:
        assert np.isfinite(r["learners"]["default_policy"]["critic_loss"])
