"""Scale-out: several env runners stay task-balanced, several learners stay in sync and split the
task-balanced batch, and a real two-node Ray cluster runs `rllib train file --ray-address`."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from ray.rllib.core import DEFAULT_MODULE_ID

from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from ray.rllib.utils.numpy import convert_to_numpy

from console import cli_env
from rllib_moore.algorithms import MTPPOConfig, MTSACConfig
from rllib_moore.algorithms.mtppo import standardize_per_task

pytestmark = pytest.mark.usefixtures("ray_local")
SAC_SMALL = {"learning_starts_per_task": 10, "actor_warmup_per_task": 10, "steps_per_iteration": 20, "batch_size_per_task": 8,
             "eval_episodes_per_task": 1, "replay_capacity_per_task": 500, "seed": 0, "evaluation_interval": None}


def sac_config(**overrides) -> MTSACConfig:
    cfg = MTSACConfig().environment("metaworld/MT10-rand").rl_module(model_config={"method": "moore", "num_experts": 2})
    return cfg.update_from_dict({**SAC_SMALL, **overrides})


def learner_weights(algo) -> list[dict[str, torch.Tensor]]:
    results = algo.learner_group.foreach_learner(
        lambda learner: {k: v.detach().cpu().clone() for k, v in learner.module[DEFAULT_MODULE_ID].unwrapped().state_dict().items()})
    return [r.get() for r in results]


def assert_learners_identical(algo) -> None:
    first, *others = learner_weights(algo)
    for other in others:
        assert all(torch.equal(first[k], other[k]) for k in first)


def test_two_env_runners_keep_tasks_balanced():
    algo = sac_config(num_env_runners=2, learner_num_threads=1).build_algo()
    try:
        algo.train()
        sizes = algo.replay.size
        assert len(set(sizes.tolist())) == 1 and sizes[0] >= 20  # every task the same count
        assert algo.config.num_envs_per_env_runner == 10
    finally:
        algo.stop()


def test_sub_env_seeds_differ_across_env_runners():
    """4 runners x 6 sub-envs on MT3: RLlib's seed + runner + sub-env would give runner 1's sub-env 3
    and runner 4's sub-env 0 (both LavaGapS7) the same seed, hence the same episodes."""
    cfg = ppo_config(num_env_runners=4, num_envs_per_env_runner=6, num_cpus_per_env_runner=0.25)
    algo = cfg.build_algo()
    try:
        seeds = algo.env_runner_group.foreach_env_runner(
            lambda runner: (runner.sample(num_timesteps=6),
                            [env.unwrapped.np_random_seed for env in runner.env.unwrapped.envs])[1],
            local_env_runner=False)
    finally:
        algo.stop()
    flat = [seed for runner in seeds for seed in runner]
    assert len(flat) == 24 and len(set(flat)) == 24
    assert seeds[0] == [1 * 6 + i for i in range(6)]  # runner 1: config.seed 0 + 1 * 6 + i


def test_mtsac_two_learners_split_the_batch_and_stay_in_sync():
    algo = sac_config(num_learners=2, num_cpus_per_learner=1, learner_num_threads=1).build_algo()
    try:
        result = algo.train()  # 20 vector steps: 10 of warm-up, then 10 updates
        learner = result["learners"][DEFAULT_MODULE_ID]
        assert all(np.isfinite(learner[k]) for k in ("critic_loss", "actor_loss", "alpha_loss"))
        # 10 updates of 80 rows (8 per task), 40 on each learner.
        assert learner["num_module_steps_trained_lifetime"] == 10 * 80
        assert_learners_identical(algo)
        log_alpha = learner_weights(algo)[0]["log_alpha"]
        assert log_alpha.shape == (10,) and not torch.allclose(log_alpha, torch.zeros(10))
    finally:
        algo.stop()
    with pytest.raises(ValueError, match="cannot be split"):
        sac_config(num_learners=3).validate()


def ppo_config(**overrides) -> MTPPOConfig:
    cfg = (MTPPOConfig().environment("minigrid/MT3").rl_module(model_config={"method": "moore", "num_experts": 2})
           .multitask(steps_per_task=32, minibatch_size_per_task=32).debugging(seed=0))
    return cfg.update_from_dict({"evaluation_interval": None, "num_cpus_per_learner": 1, "learner_num_threads": 1,
                                 **overrides})


@pytest.mark.parametrize("pcgrad", [False, True], ids=["mtppo", "pcgrad"])
def test_mtppo_two_learners_update_as_one(pcgrad):
    """The same train batch, one minibatch: two learners (half each) make the one learner's update."""
    one = ppo_config(pcgrad=pcgrad).build_algo()
    try:
        learner = one.learner_group._learner
        episodes = one.env_runner.sample(num_timesteps=3 * 32)
        rows = learner._learner_connector(rl_module=learner.module, batch={}, episodes=episodes, shared_data={},
                                          metrics=learner.metrics)[DEFAULT_MODULE_ID]
        rows = SampleBatch(convert_to_numpy(rows))  # GAE and per-task advantages done, bootstrap rows masked
        n = len(rows) // 2 * 2
        batch = MultiAgentBatch({DEFAULT_MODULE_ID: rows[:n]}, env_steps=n)
        before = learner_weights(one)[0]
        one.learner_group.update(batch=batch, num_epochs=1, minibatch_size=n, shuffle_batch_per_epoch=False)
        after_one = learner_weights(one)[0]
    finally:
        one.stop()
    two = ppo_config(pcgrad=pcgrad, num_learners=2).build_algo()
    try:
        assert all(torch.equal(before[k], v) for k, v in learner_weights(two)[0].items())
        two.learner_group.update(batch=batch, num_epochs=1, minibatch_size=n // 2, shuffle_batch_per_epoch=False)
        assert_learners_identical(two)
        after_two = learner_weights(two)[0]
        for name in ("actor", "critic"):  # both trained (Adam's first step moves by lr = 1e-3)
            assert any((after_one[k] - before[k]).abs().max() > 5e-4 for k in before if k.startswith(name))
        for k in before:
            torch.testing.assert_close(after_two[k], after_one[k], atol=1e-5, rtol=0)
        # A whole iteration from episodes (sampled in the driver, sharded by RLlib) keeps them in sync.
        result = two.train()
        assert np.isfinite(result["learners"][DEFAULT_MODULE_ID]["policy_loss"])
        assert_learners_identical(two)
    finally:
        two.stop()


def _standardise_on_half(rank: int, init: str, adv, task, mask, out) -> None:
    torch.distributed.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
    half = slice(rank * len(adv) // 2, (rank + 1) * len(adv) // 2)
    out[half] = standardize_per_task(adv[half], task[half], mask[half], num_tasks=4)
    torch.distributed.destroy_process_group()


def test_per_task_advantage_statistics_span_every_learner(tmp_path):
    """Two real gloo processes with half the rows each get the one-process standardisation."""
    gen = torch.Generator().manual_seed(0)
    task = torch.randint(0, 3, (200,), generator=gen)
    adv = torch.randn(200, generator=gen) * (1 + 5 * task) + task
    task[:100] = torch.where(task[:100] == 2, 0, task[:100])  # task 2 only in the second half
    mask = torch.rand(200, generator=gen) > 0.1
    out = torch.zeros(200).share_memory_()
    torch.multiprocessing.spawn(_standardise_on_half, args=(f"file://{tmp_path}/pg", adv, task, mask, out), nprocs=2)
    torch.testing.assert_close(out, standardize_per_task(adv, task, mask, num_tasks=4))
    assert not torch.allclose(out[:100], standardize_per_task(adv[:100], task[:100], mask[:100], num_tasks=4))


def test_mtppo_learner_count_that_cannot_split_the_batch_is_a_clear_error():
    cfg = MTPPOConfig().environment("minigrid/MT3").learners(num_learners=5)
    with pytest.raises(ValueError, match="minibatch of 768 rows cannot be split into equal shares"):
        cfg.validate()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def two_node_cluster(tmp_path):
    """`ray start --head` plus a second node on this machine, one CPU each; stopped afterwards."""
    ray_cli = shutil.which("ray") or str(Path(sys.executable).with_name("ray"))
    current = Path("/tmp/ray/ray_current_cluster")  # `ray start` leaves its address here
    existed = current.exists()
    port = free_port()
    address = f"127.0.0.1:{port}"
    env = {k: v for k, v in cli_env().items() if k != "RAY_ADDRESS"}
    common = ["--num-cpus", "1", "--num-gpus", "0", "--block", "--disable-usage-stats"]
    nodes = [subprocess.Popen([ray_cli, "start", "--head", "--port", str(port), "--include-dashboard", "false", *common],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        wait_for_nodes(ray_cli, address, 1, env)
        nodes.append(subprocess.Popen([ray_cli, "start", "--address", address, *common], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        wait_for_nodes(ray_cli, address, 2, env)
        yield address
    finally:
        for node in nodes:  # the node's processes share its process group (SIGTERM takes ~30 s)
            os.killpg(node.pid, signal.SIGKILL)
        for node in nodes:
            node.wait(timeout=60)
        if not existed:  # so that later ray.init() calls do not try to join the stopped cluster
            current.unlink(missing_ok=True)


def wait_for_nodes(ray_cli: str, address: str, count: int, env: dict, timeout: float = 90) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        out = subprocess.run([ray_cli, "status", "--address", address], capture_output=True, text=True, env=env)
        if out.returncode == 0 and out.stdout.count("node_") >= count:
            return
        time.sleep(1)
    raise TimeoutError(f"the Ray cluster at {address} did not reach {count} nodes")


def test_train_on_an_existing_two_node_cluster(two_node_cluster, tmp_path):
    """The trial on one node, its evaluation env runner on the other (1 CPU each)."""
    from console import MT3, rllib

    small = {"steps_per_task": 64, "minibatch_size_per_task": 32, "num_epochs": 1, "eval_episodes_per_task": 1}
    res = rllib("train", "file", str(MT3), "--ray-address", two_node_cluster, "--stop", '{"training_iteration": 1}',
                "--config", json.dumps(small), "--storage-path", str(tmp_path / "results"), cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    result = json.loads(next((tmp_path / "results").glob("minigrid-mt3-moore/*/result.json")).read_text().splitlines()[-1])
    assert result["training_iteration"] == 1 and result["num_env_steps_sampled_lifetime"] == 64 * 3
    assert result["evaluation"]["env_runners"]["num_episodes"] == 3
