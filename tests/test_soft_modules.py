"""Soft-Modules (modules/soft_modules.py): shapes in both RLModules, routing, per-task gradients, count, a train step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from rllib_moore.algorithms import MTPPOConfig
from rllib_moore.modules.methods import NetworkSpec, build_method, check_model_config
from rllib_moore.modules.ppo_module import MoorePPOTorchRLModule
from rllib_moore.modules.sac_module import MooreSACTorchRLModule
from rllib_moore.modules.soft_modules import SoftModulesNetwork

B, MT10, OBS_DIM, ACT_DIM, NUM_ACTIONS = 6, 10, 39, 4, 7



def mt10_module(**model_config) -> MooreSACTorchRLModule:
    obs = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32), "task_id": gym.spaces.Discrete(MT10)})
    return RLModuleSpec(module_class=MooreSACTorchRLModule, observation_space=obs,
                        action_space=gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32),
                        model_config={"method": "soft_modules", **model_config}).build()


def numel(net: torch.nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def linears(dims: tuple[int, ...]) -> int:
    return sum(i * o + o for i, o in zip(dims, dims[1:]))


def test_ppo_on_minigrid_and_sac_on_mt10_give_their_shapes(minigrid_space):
    torch.manual_seed(0)
    ppo = RLModuleSpec(module_class=MoorePPOTorchRLModule, observation_space=minigrid_space,
                       action_space=gym.spaces.Discrete(NUM_ACTIONS), model_config={"method": "soft_modules"}).build()
    assert isinstance(ppo.actor, SoftModulesNetwork) and isinstance(ppo.critic, SoftModulesNetwork)
    images = {"obs": torch.randint(0, 6, (B, 3, 7, 7)).float(), "task_id": torch.arange(B) % 3}
    assert ppo.forward_train({Columns.OBS: images})[Columns.ACTION_DIST_INPUTS].shape == (B, NUM_ACTIONS)
    assert ppo.compute_values({Columns.OBS: images}).shape == (B,)
    sac = mt10_module(num_layers=3, num_modules=3, module_hidden=32, heads="single")
    obs, task = torch.randn(B, OBS_DIM), torch.arange(B) % MT10
    assert sac.actor_outputs(obs, task).shape == (B, 2 * ACT_DIM)
    q = sac.compute_q_values({Columns.OBS: obs, Columns.ACTIONS: torch.rand(B, ACT_DIM) * 2 - 1, "task_id": task})
    assert q.shape == (B,) and torch.isfinite(q).all()


def test_the_authors_mt10_actor_has_their_parameter_count():
    # The authors' MT10 network: f(s) 39-400-400, h(c) 10 -> 400, routing 400-256-256, p^1 256 -> 2x2,
    # q from (4 -> 256) -> 2, modules 2 x (400 -> 256) and 2 x (256 -> 256), one output layer 256 -> 8.
    reference = (linears((OBS_DIM, 400, 400)) + linears((MT10, 400)) + linears((400, 256, 256)) + linears((256, 4))
                 + linears((4, 256)) + linears((256, 2)) + 2 * linears((400, 256)) + 2 * linears((256, 256)) + linears((256, 8)))
    assert reference == 691_022  # McLean et al. 2025: 691k
    actor = mt10_module(heads="single", head_hidden=None).actor
    assert numel(actor) == reference + MT10 * 8  # our single head also reads the one-hot task id


def test_routing_probabilities_are_distributions_over_the_source_modules():
    torch.manual_seed(0)
    cfg = check_model_config({"method": "soft_modules", "num_layers": 4, "num_modules": 3, "module_hidden": 16,
                              "routing_hidden": [32], "embedding_hidden": [24]})
    net = build_method(NetworkSpec((OBS_DIM,), MT10, 8), cfg)
    x, task = torch.randn(B, OBS_DIM), torch.arange(B)
    probs, last = net.routing(net.state_embedding(x), task)
    assert [p.shape for p in probs] == [(B, 3, 3)] * 3 and last.shape == (B, 3)
    for p in (*probs, last):
        assert (p >= 0).all() and torch.allclose(p.sum(-1), torch.ones(p.shape[:-1]))
    other, _ = net.routing(net.state_embedding(x), (task + 1) % MT10)
    assert not torch.allclose(probs[0], other[0])  # the routing depends on the task


@pytest.mark.parametrize("heads", ["multi", "single"])
def test_a_tasks_loss_reaches_only_its_own_task_parameters_and_the_shared_ones(heads):
    torch.manual_seed(0)
    cfg = check_model_config({"method": "soft_modules", "heads": heads, "num_layers": 3, "module_hidden": 16,
                              "routing_hidden": [32, 32], "embedding_hidden": [24, 24]})
    net = build_method(NetworkSpec((OBS_DIM,), MT10, 8), cfg)
    net(torch.randn(B, OBS_DIM), torch.full((B,), 3)).square().sum().backward()
    embedding = net.routing.task_embedding.weight.grad  # [D, T]: column t is task t's embedding
    assert embedding[:, 3].abs().sum() > 0 and not embedding[:, [c for c in range(MT10) if c != 3]].any()
    if heads == "multi":
        for w in (*net.head.weights, *net.head.biases):  # [T, ...] per layer
            assert w.grad[3].abs().sum() > 0 and not w.grad[torch.arange(MT10) != 3].any()
    shared = [p for name, p in net.named_parameters() if not name.startswith(("head.", "routing.task_embedding.weight"))]
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in shared)


@pytest.mark.usefixtures("ray_local")
def test_one_mtppo_iteration_trains_soft_modules():
    algo = (MTPPOConfig().environment("minigrid/MT3").rl_module(model_config={"method": "soft_modules"})
            .multitask(steps_per_task=16, minibatch_size_per_task=8, eval_episodes_per_task=1)
            .training(num_epochs=1).debugging(seed=0).build_algo())
    try:
        module = algo.learner_group._learner.module["default_policy"]
        before = [p.detach().clone() for p in module.actor.parameters()]
        result = algo.train()
        learner = result["learners"]["default_policy"]
        assert result["num_env_steps_sampled_lifetime"] == 3 * 16 and np.isfinite(learner["policy_loss"])
        assert any(not torch.equal(a, b) for a, b in zip(before, module.actor.parameters()))
    finally:
        algo.stop()
