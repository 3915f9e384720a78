"""PaCo (modules/paco.py): theta_c = Phi w_c, shapes in both RLModules, per-task gradients, the reset, a train step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from torch.nn.utils import vector_to_parameters

from rllib_moore.algorithms import MTPPOConfig
from rllib_moore.algorithms.paco_maskout import masked_task_mean
from rllib_moore.envs import get_task_set
from rllib_moore.modules.config import check_model_config
from rllib_moore.modules.methods import NetworkSpec, build_method
from rllib_moore.modules.paco import PaCoNetwork, build_template
from rllib_moore.modules.ppo_module import MoorePPOTorchRLModule
from rllib_moore.modules.sac_module import MooreSACTorchRLModule

B, MT10, OBS_DIM, ACT_DIM, NUM_ACTIONS = 7, 10, 39, 4, 7


def small_paco(num_tasks: int = MT10, **model_config) -> PaCoNetwork:
    cfg = check_model_config({"method": "paco", "expert_hidden": [16, 16], "num_parameter_sets": 3, **model_config})
    return build_method(NetworkSpec((OBS_DIM,), num_tasks, 8), cfg)


def test_ppo_on_minigrid_and_sac_on_mt10_give_their_shapes():
    torch.manual_seed(0)
    env = get_task_set("minigrid/MT3").make(0)
    space = env.observation_space
    env.close()
    ppo = RLModuleSpec(module_class=MoorePPOTorchRLModule, observation_space=space,
                       action_space=gym.spaces.Discrete(NUM_ACTIONS), model_config={"method": "paco"}).build()
    assert isinstance(ppo.actor, PaCoNetwork) and isinstance(ppo.critic, PaCoNetwork)
    images = {"obs": torch.randint(0, 6, (B, 3, 7, 7)).float(), "task_id": torch.arange(B) % 3}
    assert ppo.forward_train({Columns.OBS: images})[Columns.ACTION_DIST_INPUTS].shape == (B, NUM_ACTIONS)
    assert ppo.compute_values({Columns.OBS: images}).shape == (B,)
    obs_space = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32), "task_id": gym.spaces.Discrete(MT10)})
    sac = RLModuleSpec(module_class=MooreSACTorchRLModule, observation_space=obs_space,
                       action_space=gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32), model_config={"method": "paco"}).build()
    obs, task = torch.randn(B, OBS_DIM), torch.tensor([3, 0, 9, 3, 1, 0, 2])
    assert sac.actor_outputs(obs, task).shape == (B, 2 * ACT_DIM)
    q = sac.compute_q_values({Columns.OBS: obs, Columns.ACTIONS: torch.rand(B, ACT_DIM) * 2 - 1, "task_id": task})
    assert q.shape == (B,) and torch.isfinite(q).all()
    # The reference MT10 actor: K = 5 copies of MLP 39-400-400-400-8, and 10 x 5 task weights (1.70M).
    mlp = OBS_DIM * 400 + 400 + 2 * (400 * 400 + 400) + 400 * 2 * ACT_DIM + 2 * ACT_DIM
    assert sum(p.numel() for p in sac.actor.parameters()) == 5 * mlp + MT10 * 5 == 1_700_090


def test_each_row_is_the_template_with_its_tasks_composed_parameters():
    torch.manual_seed(0)
    net = small_paco()
    x, task = torch.randn(B, OBS_DIM), torch.tensor([3, 0, 9, 3, 1, 0, 2])  # not grouped
    plain = build_template((OBS_DIM,), 8, check_model_config({"method": "paco", "expert_hidden": [16, 16]}))
    for row in range(B):
        theta = net.task_weights[task[row]] @ net.parameter_sets  # sum_k w_ck phi_k
        vector_to_parameters(theta.detach(), plain.parameters())
        assert torch.allclose(net(x, task)[row], plain(x[row:row + 1])[0], atol=1e-6)
    assert net.parameter_sets.shape == (3, sum(p.numel() for p in plain.parameters()))


def test_a_tasks_loss_reaches_only_its_own_weights_and_the_shared_parameter_sets():
    torch.manual_seed(0)
    net = small_paco()
    net(torch.randn(B, OBS_DIM), torch.full((B,), 4)).square().sum().backward()
    w = net.task_weights.grad  # [T, K]
    assert w[4].abs().sum() > 0 and not w[torch.arange(MT10) != 4].any()
    assert (net.parameter_sets.grad.abs().sum(dim=1) > 0).all()  # every shared vector phi_k


def test_reset_gives_a_diverged_task_the_mean_weights_of_the_others():
    torch.manual_seed(0)
    net = small_paco(num_tasks=4)
    before = net.task_weights.detach().clone()
    diverged = torch.tensor([False, True, False, True])
    net.reset_task_weights_(diverged)
    mean = before[[0, 2]].mean(dim=0)
    assert torch.equal(net.task_weights[0], before[0]) and torch.equal(net.task_weights[2], before[2])
    assert torch.allclose(net.task_weights[1], mean) and torch.allclose(net.task_weights[3], mean)
    net.reset_task_weights_(torch.ones(4, dtype=torch.bool))
    assert not torch.allclose(net.task_weights[1], mean)
    assert torch.allclose(net.task_weights.norm(dim=1), torch.ones(4)) and (net.task_weights >= 0).all()


@pytest.mark.usefixtures("ray_local")
def test_one_mtppo_iteration_trains_paco():
    algo = (MTPPOConfig().environment("minigrid/MT3").rl_module(model_config={"method": "paco", "num_parameter_sets": 2})
            .multitask(steps_per_task=16, minibatch_size_per_task=8, eval_episodes_per_task=1)
            .training(num_epochs=1).debugging(seed=0).build_algo())
    try:
        module = algo.learner_group._learner.module["default_policy"]
        before = module.actor.task_weights.detach().clone(), module.actor.parameter_sets.detach().clone()
        result = algo.train()
        assert result["num_env_steps_sampled_lifetime"] == 3 * 16
        assert np.isfinite(result["learners"]["default_policy"]["policy_loss"])
        assert not torch.equal(before[0], module.actor.task_weights) and not torch.equal(before[1], module.actor.parameter_sets)
    finally:
        algo.stop()


def test_maskout_drops_a_diverged_tasks_loss_and_names_it():
    loss = torch.tensor([1.0, 3.0, 100.0, 200.0, 2.0, 4.0], requires_grad=True)
    task = torch.tensor([0, 0, 1, 1, 2, 2])
    total, diverged = masked_task_mean(loss, task, num_tasks=4, threshold=50.0)
    assert torch.equal(diverged, torch.tensor([False, True, False, False]))  # task 3 has no samples
    assert torch.isclose(total, torch.tensor((2.0 + 0.0 + 3.0) / 3))
    total.backward()
    assert torch.equal(loss.grad, torch.tensor([1, 1, 0, 0, 1, 1]) / 6.0)  # nothing reaches the diverged task
    same, none = masked_task_mean(loss.detach(), task, num_tasks=3, threshold=1e9)
    assert torch.isclose(same, loss.detach().mean()) and not none.any()  # no divergence: the plain mean (equal counts)
