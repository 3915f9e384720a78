"""Reliability (issue #6): a run killed with SIGKILL resumes where its checkpoints left it (MTPPO
and MTSAC), an env runner whose env crashes is restarted while training goes on (MTPPO and
MTSAC), and with restart_failed_sub_environments the runner recreates its envs instead."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import ray
import ray.tune
import torch

import crashing_env  # tests/crashing_env.py: registers MiniGrid-CrashOnce-v0
from console import cli_env, session_states
from test_resume import _assert_same_weights, _last_checkpoint_weights, _snapshot
from rllib_moore.algorithms.env_runner import RECREATED_ENVS_SEED_STRIDE
from rllib_moore.algorithms import MTPPOConfig

TESTS = Path(__file__).resolve().parent
RLLIB = shutil.which("rllib") or str(Path(sys.executable).with_name("rllib"))

# ---------------------------------------------------------------------------------------
# Killed and resumed.

# The MT3 tuned example (tuned_examples/minigrid_mt3_moore.yaml), small: 300 env steps an
# iteration, two trials of the same seed one after the other (the first, uninterrupted, is the
# reference of the second, killed and resumed).
SMALL_MT3 = """\
reliability-kill:
  run: MTPPO
  env: minigrid/MT3
  stop:
    training_iteration: 6
  config:
    seed: {grid_search: [0, 0]}
    model_config:
      method: moore
      num_experts: 2
      heads: multi
    steps_per_task: 100
    minibatch_size_per_task: 64
    num_epochs: 1
    eval_episodes_per_task: 1
    evaluation_num_env_runners: 0
    evaluation_parallel_to_training: false
    restart_failed_env_runners: true
"""
STEPS_PER_ITERATION = 100 * 3  # SMALL_MT3's env steps an iteration
PROGRESS = re.compile(r"_(\d{5}) \| it (\d+) \| (\d+) steps")


def _train_args(yaml_file: Path, storage: Path) -> list[str]:
    return [RLLIB, "train", "file", str(yaml_file), "--local-mode", "--checkpoint-freq", "1",
            "--max-concurrent-trials", "1", "--stop", '{"training_iteration": 6}',
            "--storage-path", str(storage), "--ray-num-cpus", "2"]


def _session_pids(sid: int) -> list[int]:
    """Live processes of session `sid` (the CLI, and the Ray processes it started)."""
    return [pid for pid, state in session_states(sid).items() if state != "Z"]


def _wait_for_snapshot(proc, exp_dir: Path, deadline: float) -> dict:
    """Waits until Tune's experiment state has trial 00000 finished and >= 2 checkpoints of
    trial 00001 (then --resume has something to continue from)."""
    state_mtime, snap = None, {}
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the run ended before it could be killed; make it longer"
        files = list(exp_dir.glob("experiment_state-*.json"))
        mtime = max((f.stat().st_mtime for f in files), default=None)
        if mtime is not None and mtime != state_mtime:
            try:
                snap = _snapshot(exp_dir)
                state_mtime = mtime
            except Exception:  # a state file being written: read it again
                pass
            if snap.get("00000", ("", 0))[0] == "TERMINATED" and snap.get("00001", ("", 0))[1] >= 2:
                return snap
        time.sleep(0.3)
    raise AssertionError(f"no experiment state with 2 checkpoints of trial 00001 in time: {snap}")


def test_killed_run_resumes_from_its_last_checkpoint(tmp_path):
    """MTPPO, two trials of one seed one after the other, SIGKILL in the second: it resumes from its
    last recorded checkpoint and ends with the first's weights, bit for bit. (MTSAC killed and
    resumed, its replay back: test_resume.py's kill during a checkpoint write.)"""
    steps_per_iter = STEPS_PER_ITERATION
    yaml_file = tmp_path / "small.yaml"
    yaml_file.write_text(SMALL_MT3)
    storage = tmp_path / "results"
    exp_dir = storage / "reliability-kill"
    env = {**cli_env(),
           # Tune snapshots its experiment state (what --resume reads) at most every 10 s by
           # default; 2 s lets a short trial be killed after a snapshot that knows its checkpoints.
           "TUNE_GLOBAL_CHECKPOINT_S": "2"}
    first_out = tmp_path / "first.out"
    with open(first_out, "w") as out:
        proc = subprocess.Popen(_train_args(yaml_file, storage), cwd=tmp_path, env=env,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        _wait_for_snapshot(proc, exp_dir, deadline=time.monotonic() + 240)
        checkpoints_at_kill = sorted(exp_dir.glob("*_00001_*/checkpoint_*"))
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        for _ in range(50):  # the whole Ray instance goes with it
            if not _session_pids(proc.pid):
                break
            time.sleep(0.2)
        assert not _session_pids(proc.pid), "processes of the killed run are still alive"
    finally:
        for pid in _session_pids(proc.pid):
            os.kill(pid, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    assert len(checkpoints_at_kill) >= 2

    snap = _snapshot(exp_dir)  # the experiment state the kill left behind
    assert snap["00000"] == ("TERMINATED", 6)
    resume_from = snap["00001"][1]
    assert resume_from >= 2
    finished_result = next(exp_dir.glob("*_00000_*/result.json"))
    finished_lines = finished_result.read_text().splitlines()
    assert len(finished_lines) == 6

    out = subprocess.run(_train_args(yaml_file, storage) + ["--resume"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]

    # The finished trial did not run again.
    assert finished_result.read_text().splitlines() == finished_lines
    progress = [(trial, int(it), int(steps)) for trial, it, steps in PROGRESS.findall(out.stdout)]
    # Under load the kill can land after trial 00001's last iteration but before Tune recorded it
    # finished: its last recorded checkpoint is then iteration 6, and the resume has nothing to run.
    assert (progress or resume_from == 6) and all(trial == "00001" for trial, _, _ in progress), out.stdout[-3000:]
    # The killed trial continued from its last recorded checkpoint, counters included.
    assert [it for _, it, _ in progress] == list(range(resume_from + 1, 7))
    assert [steps for _, _, steps in progress] == [it * steps_per_iter for _, it, _ in progress]
    result = json.loads(next(exp_dir.glob("*_00001_*/result.json")).read_text().splitlines()[-1])
    assert result["training_iteration"] == 6
    assert result["num_env_steps_sampled_lifetime"] == 6 * steps_per_iter
    assert result["iterations_since_restore"] == (6 - resume_from if resume_from < 6 else 6)
    assert _snapshot(exp_dir) == {"00000": ("TERMINATED", 6), "00001": ("TERMINATED", 6)}
    straight, resumed = (_last_checkpoint_weights(next(exp_dir.glob(f"*_{n}_*"))) for n in ("00000", "00001"))
    _assert_same_weights(straight, resumed)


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
