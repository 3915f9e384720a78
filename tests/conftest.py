"""Shared fixtures."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import NamedTuple

import gymnasium as gym
import pytest
import ray

from rllib_moore.envs import get_task_set, register_envs


# The suite runs on two pytest-xdist workers (`-n 2 --dist loadgroup`, README's test command). Each
# test module is one group, on one worker, so that its module fixtures run once; the modules that
# share a session fixture (transfer_sweep) are one group for the same reason. Groups are handed out
# in the order of the items: the slowest first (their times in a serial run, --durations), so that
# no long group starts last while the other worker sits idle.
SHARED_SESSION_FIXTURES = ("transfer_sweep",)
SLOWEST_GROUPS_FIRST = ("transfer_sweep", "test_resume", "test_mtsac", "test_scaling", "test_cli",
                        "test_python_api", "test_reliability", "test_metaworld_fidelity")


def pytest_collection_modifyitems(config, items) -> None:
    """Marks every test with its xdist group (its module, or the session fixture it shares) and
    puts the slowest groups first."""
    group_of_module = {item.module.__name__: item.module.__name__ for item in items}
    for item in items:
        for fixture in SHARED_SESSION_FIXTURES:
            if fixture in item.fixturenames:
                group_of_module[item.module.__name__] = fixture
    rank = {group: i for i, group in enumerate(SLOWEST_GROUPS_FIRST)}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(group_of_module[item.module.__name__]))
    items.sort(key=lambda item: rank.get(group_of_module[item.module.__name__], len(rank)))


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


class TransferSweep(NamedTuple):
    """A transfer sweep's results, stopped by Ctrl-C between two transfer trials and resumed."""

    results: Path  # the --storage-path
    interrupted: int  # the exit status of the run that was stopped
    transfer_trials_at_stop: int  # the transfer trials finished (checkpointed) when it stopped
    scratch_existed_at_stop: bool
    resumed: subprocess.CompletedProcess  # the --resume run


@pytest.fixture(scope="session")
def transfer_sweep(tmp_path_factory) -> TransferSweep:
    """tuned_examples/sweeps/minigrid_transfer_mt3_mt5.yaml cut to seeds 0-2, MOORE alone, one tiny
    iteration (base, transfer and scratch experiments), as a user runs a long sweep: Ctrl-C once the
    first transfer trial has its checkpoint (its later trials not made yet, scratch not reached),
    then the printed command's --resume."""
    from console import RLLIB, cli_env, rllib, signal_session

    work = tmp_path_factory.mktemp("transfer")
    tiny = {"steps_per_task": 32, "minibatch_size_per_task": 16, "num_epochs": 1, "eval_episodes_per_task": 1,
            "evaluation_num_env_runners": 0, "evaluation_parallel_to_training": False, "learner_num_threads": 1,
            "model_config": {"method": "moore"}}
    sweep = Path(__file__).resolve().parents[1] / "tuned_examples/sweeps/minigrid_transfer_mt3_mt5.yaml"
    args = ["train", "file", str(sweep), "--num-seeds", "3", "--stop", '{"training_iteration": 1}',
            "--config", json.dumps(tiny), "--local-mode", "--max-concurrent-trials", "1",
            "--storage-path", str(work / "results"), "--ray-num-cpus", "2"]
    transfer = work / "results" / "mt5-transfer"
    proc = subprocess.Popen([RLLIB, *args], cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=cli_env(), start_new_session=True)
    try:
        deadline = time.monotonic() + 400
        while not list(transfer.glob("*/checkpoint_*")) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the terminal signals the whole group
        proc.wait(timeout=120)
    finally:
        signal_session(proc.pid, signal.SIGKILL)
    at_stop = (proc.returncode, len(list(transfer.glob("*/checkpoint_*"))), (work / "results" / "mt5-scratch").exists())
    return TransferSweep(work / "results", *at_stop, resumed=rllib(*args, "--resume", cwd=work))
