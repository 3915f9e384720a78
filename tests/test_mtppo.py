"""Multi-task PPO: equal samples per task, per-task advantages, the critic's epochs, a real update."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import ray.tune
import torch
from ray.rllib.connectors.learner import GeneralAdvantageEstimation
from ray.rllib.core.columns import Columns
from ray.rllib.evaluation.postprocessing import Postprocessing

from rllib_moore.algorithms import MTPPO, MTPPOConfig
from rllib_moore.algorithms.mtppo import standardize_per_task
from rllib_moore.algorithms.pcgrad import pcgrad_mean
from rllib_moore.envs import TASK_ID, make_multitask_env


pytestmark = pytest.mark.usefixtures("ray_local")


def small_config(**training) -> MTPPOConfig:
    return (
        MTPPOConfig()
        .environment("minigrid/MT3")
        .rl_module(model_config={"method": "moore", "num_experts": 2})
        .multitask(steps_per_task=64, minibatch_size_per_task=32, eval_episodes_per_task=1)
        .training(num_epochs=2, **training)
        .debugging(seed=0)
    )


def test_sub_envs_are_pinned_and_samples_equal_per_task():
    algo = small_config().build_algo()
    try:
        episodes = algo.env_runner.sample(num_timesteps=3 * 64)
        counts = np.zeros(3, dtype=int)
        for episode in episodes:
            tasks = np.unique(episode.get_observations()[TASK_ID])
            assert len(tasks) == 1  # an episode never changes task
            counts[tasks[0]] += len(episode)
        assert counts.tolist() == [64, 64, 64]
        envs = algo.env_runner.env.unwrapped.envs
        assert [env.task_id for env in envs] == [0, 1, 2]
        assert [env.unwrapped.spec.id for env in envs] == [
            "MiniGrid-LavaGapS7-v0", "MiniGrid-RedBlueDoors-6x6-v0", "MiniGrid-MemoryS11-v0"]
    finally:
        algo.stop()


def test_advantages_are_standardised_per_task():
    gen = torch.Generator().manual_seed(0)
    task = torch.tensor([0] * 50 + [1] * 30 + [2] * 20)
    adv = torch.randn(100, generator=gen) * torch.tensor([1.0] * 50 + [10.0] * 30 + [0.1] * 20) + task * 5
    mask = torch.ones(100, dtype=torch.bool)
    mask[-1] = False  # an artificial bootstrap row: not part of the statistics
    out = standardize_per_task(adv, task, mask, num_tasks=4)  # task 3 has no rows
    for t in range(3):
        rows = (task == t) & mask
        assert out[rows].mean().item() == pytest.approx(0.0, abs=1e-5)
        assert out[rows].std().item() == pytest.approx(1.0, abs=1e-4)
    # The masked row is standardised with its task's statistics too.
    torch.testing.assert_close(out[-1], (adv[-1] - adv[80:99].mean()) / adv[80:99].std())
    # per task, not over the batch: the task with a large scale does not shrink the others
    assert not torch.allclose(out, (adv - adv.mean()) / adv.std())
    # A task with a single row keeps its advantage.
    one = torch.tensor([0, 0, 0, 1])
    assert standardize_per_task(adv[:4], one, None, num_tasks=2)[3] == adv[3]


def test_task_normalised_gae_is_rllibs_gae_standardised_per_task():
    """Our connector standardises raw advantages per task; RLlib's GAE then per task gives the same."""
    algo = small_config().build_algo()
    try:
        learner = algo.learner_group._learner
        ours = learner._learner_connector
        rllibs = copy.deepcopy(ours)
        rllibs.remove("TaskNormalizedGAE")
        rllibs.append(GeneralAdvantageEstimation(gamma=algo.config.gamma, lambda_=algo.config.lambda_))
        episodes = algo.env_runner.sample(num_timesteps=3 * 64)
        batches = [
            pipeline(rl_module=learner.module, batch={}, episodes=copy.deepcopy(episodes), shared_data={},
                     metrics=learner.metrics)["default_policy"]
            for pipeline in (ours, rllibs)
        ]
        ours_batch, rllib_batch = batches
        task, mask = rllib_batch[Columns.OBS][TASK_ID].long(), rllib_batch[Columns.LOSS_MASK]
        expected = standardize_per_task(rllib_batch[Postprocessing.ADVANTAGES], task, mask, num_tasks=3)
        torch.testing.assert_close(ours_batch[Postprocessing.ADVANTAGES], expected, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(ours_batch[Postprocessing.VALUE_TARGETS], rllib_batch[Postprocessing.VALUE_TARGETS])
        assert len(torch.unique(task)) == 3 and not mask.all()  # every task, and bootstrap rows
    finally:
        algo.stop()


def _params(algo, net: str) -> list[torch.Tensor]:
    module = algo.learner_group._learner.module["default_policy"]
    return [p.detach().clone() for p in getattr(module, net).parameters()]


def _adam_steps(algo, net: str) -> int:
    """How many steps the network's Adam has taken."""
    state = algo.learner_group._learner.get_optimizer("default_policy", net).state.values()
    return max(int(s["step"]) for s in state)


def test_one_iteration_updates_actor_and_critic():
    algo = small_config().build_algo()
    try:
        actor, critic = _params(algo, "actor"), _params(algo, "critic")
        result = algo.train()
        assert result["num_env_steps_sampled_lifetime"] == 3 * 64
        learner = result["learners"]["default_policy"]
        for key in ("policy_loss", "vf_loss", "entropy"):
            assert np.isfinite(learner[key])
        per_task = learner["entropy_per_task"]
        assert set(per_task) == {"LavaGapS7", "RedBlueDoors-6x6", "MemoryS11"}
        assert all(1.5 < v <= np.log(7) + 1e-5 for v in per_task.values())  # near uniform at the start
        assert result["learners"]["__all_modules__"]["num_nonfinite_updates"] == 0
        assert any(not torch.equal(a, b) for a, b in zip(actor, _params(algo, "actor")))
        assert any(not torch.equal(a, b) for a, b in zip(critic, _params(algo, "critic")))
        assert _adam_steps(algo, "critic") == 1  # one full-batch step; the actor one per minibatch
        assert _adam_steps(algo, "actor") >= 2 * 2
        ev = result["evaluation"]["env_runners"]
        assert ev["num_episodes"] == 3 and set(ev["per_task"]) == {"LavaGapS7", "RedBlueDoors-6x6", "MemoryS11"}
    finally:
        algo.stop()


def test_timers_sum_each_iteration_exactly():
    """Beside RLlib's EMA timers (a mean over iterations), MTPPO logs each timer's seconds in this
    iteration alone."""
    from ray.rllib.utils.metrics import ENV_RUNNER_SAMPLING_TIMER, LEARNER_UPDATE_TIMER, SYNCH_WORKER_WEIGHTS_TIMER

    from rllib_moore.algorithms.common import ITERATION_TOTAL

    algo = small_config().evaluation(evaluation_interval=None).build_algo()
    try:
        for _ in range(3):
            result = algo.train()
            timers = result["timers"]
            totals = {t: timers[t + ITERATION_TOTAL] for t in (ENV_RUNNER_SAMPLING_TIMER, LEARNER_UPDATE_TIMER,
                                                               SYNCH_WORKER_WEIGHTS_TIMER)}
            assert all(v > 0 for v in totals.values()), totals
            # One call of each per iteration: the sums are this iteration's, not a running total.
            assert sum(totals.values()) <= result["time_this_iter_s"], (totals, result["time_this_iter_s"])
            assert sum(totals.values()) >= 0.5 * result["time_this_iter_s"], (totals, result["time_this_iter_s"])
    finally:
        algo.stop()


@pytest.mark.parametrize("full_batch", [True, False])
def test_critic_steps_once_per_epoch_with_full_batch_else_once_per_minibatch(full_batch):
    """critic_num_epochs = num_epochs = 2: without full batch the critic steps with every actor minibatch."""
    algo = small_config().multitask(critic_full_batch=full_batch, critic_num_epochs=2).build_algo()
    try:
        algo.train()
        if full_batch:
            assert _adam_steps(algo, "critic") == 2
        else:
            assert _adam_steps(algo, "critic") == _adam_steps(algo, "actor") > 2
    finally:
        algo.stop()


def _fresh_adam_step(params: list[torch.Tensor], grads: list[torch.Tensor], lr: float) -> list[torch.Tensor]:
    """The parameters after one step of a fresh torch.optim.Adam on these gradients."""
    copies = [p.detach().clone().requires_grad_(True) for p in params]
    for c, g in zip(copies, grads):
        c.grad = g.clone()
    torch.optim.Adam(copies, lr=lr).step()
    return [c.detach() for c in copies]


@pytest.mark.parametrize("pcgrad", [False, True])
def test_full_batch_critic_is_one_adam_step_on_the_whole_batch(pcgrad):
    """critic_full_batch: one update moves the critic by one Adam step on the gradient of the MSE
    over the whole train batch (PCGrad: the projection of the per-task full-batch gradients),
    computed here by hand. The batch of 195 rows does not split into the 96-row minibatches, so a
    critic trained on the minibatches of one epoch would see some rows twice."""
    algo = small_config().multitask(pcgrad=pcgrad).build_algo()
    try:
        learner = algo.learner_group._learner
        module = learner.module["default_policy"]
        params = list(module.critic.parameters())
        episodes = algo.env_runner.sample(num_timesteps=3 * 64)
        batch = learner._learner_connector(rl_module=learner.module, batch={}, episodes=copy.deepcopy(episodes),
                                           shared_data={}, metrics=learner.metrics)["default_policy"]
        mask, task = batch[Columns.LOSS_MASK].bool(), batch[Columns.OBS][TASK_ID].long()
        assert len(mask) % algo.config.minibatch_size and not mask.all()
        sq_err = (module.compute_values(batch) - batch[Postprocessing.VALUE_TARGETS]) ** 2  # [N]
        if pcgrad:
            per_task = []  # T x [P]
            for t in range(3):
                of_task = torch.autograd.grad(sq_err[mask & (task == t)].mean(), params, retain_graph=True,
                                              allow_unused=True)
                per_task.append(torch.cat([(g if g is not None else torch.zeros_like(p)).flatten()
                                           for p, g in zip(params, of_task)]))
            gen = torch.Generator()
            gen.set_state(learner._pcgrad_generator.get_state())  # the critic's projection is the update's first
            flat = pcgrad_mean(torch.stack(per_task), gen)  # [P]
            grads = [g.view_as(p) for g, p in zip(torch.split(flat, [p.numel() for p in params]), params)]
        else:
            grads = list(torch.autograd.grad(sq_err[mask].mean(), params))
        expected = _fresh_adam_step(params, grads, algo.config.critic_lr)

        learner.update(episodes=episodes, num_epochs=2, minibatch_size=algo.config.minibatch_size,
                       shuffle_batch_per_epoch=True)
        optim = learner.get_optimizer("default_policy", "critic")
        for p, g, e in zip(params, grads, expected):
            assert int(optim.state[p]["step"]) == 1  # the minibatches left the critic alone
            # Adam's first moment after one step is (1 - beta1) x the gradient it stepped on.
            torch.testing.assert_close(optim.state[p]["exp_avg"], 0.1 * g, rtol=1e-4, atol=1e-10)
            torch.testing.assert_close(p.detach(), e, rtol=0, atol=1e-5)  # 1% of lr
        assert _adam_steps(algo, "actor") == 5  # ceil(2 x 195 / 96) minibatches
    finally:
        algo.stop()


def test_critic_trains_only_its_own_epochs():
    algo = small_config().multitask(critic_num_epochs=0).build_algo()
    try:
        actor, critic = _params(algo, "actor"), _params(algo, "critic")
        algo.train()
        assert any(not torch.equal(a, b) for a, b in zip(actor, _params(algo, "actor")))
        assert all(torch.equal(a, b) for a, b in zip(critic, _params(algo, "critic")))
    finally:
        algo.stop()


def test_batch_sizes_follow_the_task_count():
    cfg = small_config()
    cfg.validate()
    assert cfg.train_batch_size_per_learner == 3 * 64
    assert cfg.minibatch_size == 3 * 32
    assert cfg.num_envs_per_env_runner == 3


def test_same_seed_same_first_iteration():
    """Sampling in the driver, the same seed gives the same losses and returns."""
    results = []
    for _ in range(2):
        algo = small_config().build_algo()
        try:
            results.append(algo.train())
        finally:
            algo.stop()
    a, b = (r["learners"]["default_policy"] for r in results)
    for key in ("policy_loss", "vf_loss", "entropy"):
        assert a[key] == b[key], key
    assert results[0]["env_runners"].get("episode_return_mean") == results[1]["env_runners"].get("episode_return_mean")
    assert results[0]["evaluation"]["env_runners"]["per_task"] == results[1]["evaluation"]["env_runners"]["per_task"]
    other = small_config().debugging(seed=1).build_algo()
    try:
        c = other.train()["learners"]["default_policy"]
    finally:
        other.stop()
    assert c["policy_loss"] != a["policy_loss"]


def test_distinct_inputs_train_like_every_row():
    """Minibatches of 768 rows take the distinct-rows and distinct-windows paths: one iteration on
    the same samples ends at the weights of computing every row, to float rounding."""
    weights = {}
    for flag in (True, False):
        algo = (
            small_config()
            .rl_module(model_config={"method": "moore", "num_experts": 2, "distinct_inputs": flag})
            .multitask(steps_per_task=512, minibatch_size_per_task=256)
            .evaluation(evaluation_interval=None)
            .build_algo()
        )
        try:
            start = _params(algo, "actor") + _params(algo, "critic")
            algo.train()
            weights[flag] = _params(algo, "actor") + _params(algo, "critic")
        finally:
            algo.stop()
    moved = max(float((after - before).abs().max()) for before, after in zip(start, weights[False]))
    worst = max(float((a - b).abs().max()) for a, b in zip(weights[True], weights[False]))
    assert worst < 1e-2 * moved, (worst, moved)


def test_unbalanced_sub_env_count_is_an_error():
    cfg = small_config().env_runners(num_envs_per_env_runner=4)
    with pytest.raises(ValueError, match="multiple of 3"):
        cfg.validate()


class NaNRewardEnv(gym.Env):
    """A real env whose rewards turn NaN after a few steps: a fault in the data."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        reward = float("nan") if self.t > 3 else 0.0
        return self.observation_space.sample(), reward, False, self.t >= 10, {}


def nan_config(max_in_a_row: int) -> MTPPOConfig:
    tasks = ["RllibMooreTest/NaNReward-v0", "RllibMooreTest/NaNReward2-v0"]  # two ids: a task set lists each task once
    for task in tasks:
        gym.register(task, entry_point=NaNRewardEnv)
    cfg = (
        MTPPOConfig()
        .environment("nan-test", env_config={"tasks": tasks})
        .rl_module(model_config={"method": "moore", "num_experts": 2, "head_hidden": 16})
        .multitask(steps_per_task=20, minibatch_size_per_task=10, eval_episodes_per_task=1)
        .training(num_epochs=1)
        .debugging(seed=0)
    )
    cfg.max_consecutive_nonfinite_updates = max_in_a_row
    return cfg


def test_a_checkpoint_with_non_fused_adam_restores_as_fused():
    """Optimiser states written before the guard used found_inf (non-fused Adam) still train."""
    algo = small_config().build_algo()
    try:
        algo.train()
        learner = algo.learner_group._learner
        state = learner.get_state()
        for opt in state["optimizer"].values():
            for group in opt["state"]["param_groups"]:
                group.update(fused=False, foreach=None)  # what such a checkpoint holds
        learner.set_state(state)
        assert all(g["fused"] for optim in learner._optimizer_parameters for g in optim.param_groups)
        result = algo.train()  # non-fused Adam would reject the guard's found_inf here
        assert result["learners"]["__all_modules__"]["num_nonfinite_updates"] == 0
    finally:
        algo.stop()


def test_nonfinite_updates_are_skipped_and_counted():
    ray.tune.register_env("nan-test", lambda c: make_multitask_env(c, "nan-test"))
    algo = nan_config(max_in_a_row=0).build_algo()
    try:
        before = _params(algo, "actor") + _params(algo, "critic")
        result = algo.train()
        after = _params(algo, "actor") + _params(algo, "critic")
        assert all(torch.equal(a, b) for a, b in zip(before, after))  # NaN never reached the weights
        assert all(torch.isfinite(p).all() for p in after)
        learner = algo.learner_group._learner
        for name in ("actor", "critic"):  # nor the Adam state: no step counted, no moments
            for state in learner.get_optimizer("default_policy", name).state.values():
                assert int(state["step"]) == 0 and not state["exp_avg"].any(), name
        # every minibatch holds NaN rewards: every update of the iteration was skipped
        assert result["learners"]["__all_modules__"]["num_nonfinite_updates"] >= 2
    finally:
        algo.stop()


def test_too_many_nonfinite_updates_stop_the_run():
    ray.tune.register_env("nan-test", lambda c: make_multitask_env(c, "nan-test"))
    algo = nan_config(max_in_a_row=2).build_algo()
    try:
        with pytest.raises(RuntimeError, match=r"\d+ updates in a row had a non-finite loss"):
            algo.train()
    finally:
        algo.stop()


def test_checkpoint_restores_counters_weights_and_optimisers(tmp_path):
    algo = small_config().build_algo()
    try:
        algo.train()
        result = algo.train()
        path = algo.save_to_path(str(tmp_path / "ckpt"))
        learner = algo.learner_group._learner
        weights = {k: v.clone() for k, v in learner.module["default_policy"].state_dict().items()}
        optim = learner.get_optimizer("default_policy", "actor").state_dict()
    finally:
        algo.stop()
    restored = MTPPO.from_checkpoint(path)
    try:
        assert restored.iteration == 2
        assert restored.metrics.peek(("env_runners", "num_env_steps_sampled_lifetime")) == \
            result["num_env_steps_sampled_lifetime"]
        learner = restored.learner_group._learner
        for k, v in learner.module["default_policy"].state_dict().items():
            assert torch.equal(v, weights[k]), k
        restored_optim = learner.get_optimizer("default_policy", "actor").state_dict()
        for pid, state in optim["state"].items():
            assert torch.equal(restored_optim["state"][pid]["exp_avg"], state["exp_avg"])
            assert float(restored_optim["state"][pid]["step"]) == float(state["step"])
        assert restored.train()["training_iteration"] == 3
    finally:
        restored.stop()
