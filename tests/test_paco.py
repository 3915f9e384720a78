"""PaCo (modules/paco.py): theta_c = Phi w_c, shapes in both RLModules, per-task gradients, the reset, the maskout in MTSAC, a train step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from torch.nn.utils import vector_to_parameters

from ray.rllib.core import DEFAULT_MODULE_ID

from rllib_moore.algorithms import MTPPOConfig, MTSACConfig
from rllib_moore.algorithms.paco_maskout import MASKED_TASKS, PACO_NETWORKS, diverged_tasks
from rllib_moore.envs import TASK_ID, get_task_set
from rllib_moore.modules.methods import NetworkSpec, build_method, check_model_config
from rllib_moore.modules.paco import PaCoNetwork, build_template
from rllib_moore.modules.ppo_module import MoorePPOTorchRLModule
from rllib_moore.modules.sac_module import MooreSACTorchRLModule
from rllib_moore.rules import SettingError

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


def test_interpolate_reset_gives_a_diverged_task_a_convex_combination_of_the_others():
    net = small_paco(num_tasks=4, num_parameter_sets=4)
    with torch.no_grad():
        net.task_weights.copy_(torch.eye(4))  # task c's w is e_c: a reset row shows its mix
    diverged = torch.tensor([False, True, False, True])
    net.reset_task_weights_(diverged, "interpolate", torch.Generator().manual_seed(0))
    w = net.task_weights.detach()
    assert torch.equal(w[[0, 2]], torch.eye(4)[[0, 2]])  # the other tasks keep theirs
    for c in (1, 3):
        assert (w[c] >= 0).all() and torch.isclose(w[c].sum(), torch.tensor(1.0))  # convex ...
        assert w[c, [1, 3]].abs().sum() == 0 and (w[c, [0, 2]] > 0).all()  # ... of the other tasks' w only


def test_copy_reset_copies_one_other_tasks_weights_and_all_diverged_draws_anew():
    torch.manual_seed(0)
    net = small_paco(num_tasks=5)
    before = net.task_weights.detach().clone()
    diverged = torch.tensor([True, False, False, True, False])
    net.reset_task_weights_(diverged, "copy", torch.Generator().manual_seed(1))
    w = net.task_weights.detach().clone()
    assert torch.equal(w[~diverged], before[~diverged])
    for c in (0, 3):
        assert any(torch.equal(w[c], before[j]) for j in (1, 2, 4))
    net.reset_task_weights_(torch.ones(5, dtype=torch.bool), "copy", torch.Generator().manual_seed(2))
    assert not torch.equal(net.task_weights, w)
    assert torch.allclose(net.task_weights.norm(dim=1), torch.ones(5)) and (net.task_weights >= 0).all()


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


ROWS = 16  # per task


def paco_sac_learner(threshold: float = 3e3):
    """An MT10 PaCo-SAC learner with a small template (16-16, K = 3), seed 0."""
    cfg = (MTSACConfig().environment("metaworld/MT10-rand")
           .rl_module(model_config={"method": "paco", "expert_hidden": [16, 16], "num_parameter_sets": 3})
           .multitask(batch_size_per_task=ROWS, paco_task_loss_threshold=threshold).debugging(seed=0))
    cfg.validate()
    return cfg.build_learner(env=get_task_set("metaworld/MT10-rand").make(0))


def sac_batch_with_a_diverged_task(task: int) -> dict:
    """ROWS transitions of each MT10 task; `task`'s rewards are 1e4, so its critic loss is ~5e7."""
    rng = np.random.default_rng(0)
    n = MT10 * ROWS
    columns = {
        Columns.OBS: rng.normal(size=(n, OBS_DIM)), Columns.NEXT_OBS: rng.normal(size=(n, OBS_DIM)),
        Columns.ACTIONS: rng.uniform(-1, 1, (n, ACT_DIM)), Columns.REWARDS: rng.uniform(0, 10, n),
        Columns.TERMINATEDS: np.zeros(n),
    }
    batch = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in columns.items()}
    batch[TASK_ID] = torch.arange(MT10).repeat_interleave(ROWS)
    batch[Columns.REWARDS][batch[TASK_ID] == task] = 1e4
    return {DEFAULT_MODULE_ID: batch}


def sac_update(learner, batch: dict) -> dict[str, torch.Tensor]:
    """One full update (losses, gradients, Adam step, targets, reset); each PaCo network's
    task-weight gradient [T, K], keyed by network."""
    torch.manual_seed(0)  # the same reparameterisation noise in every learner
    fwd = learner.module.forward_train(batch)
    grads = learner.compute_gradients(learner.compute_losses(fwd_out=fwd, batch=batch))
    module = learner.module[DEFAULT_MODULE_ID].unwrapped()
    task_grads = {name: grads[learner.get_param_ref(getattr(module, name).task_weights)].clone() for name in PACO_NETWORKS}
    learner.apply_gradients(grads)
    return task_grads


@pytest.mark.usefixtures("ray_local")
def test_maskout_zeroes_a_diverged_tasks_gradient_resets_its_weights_and_leaves_the_others():
    masked, plain = paco_sac_learner(), paco_sac_learner(threshold=float("inf"))  # inf: never masks
    plain.module.set_state(masked.module.get_state())
    module = masked.module[DEFAULT_MODULE_ID].unwrapped()
    before = {name: getattr(module, name).task_weights.detach().clone() for name in PACO_NETWORKS}
    batch = sac_batch_with_a_diverged_task(3)
    grads_masked, grads_plain = sac_update(masked, batch), sac_update(plain, batch)
    assert int(masked.metrics.peek((DEFAULT_MODULE_ID, MASKED_TASKS))) == 1
    assert int(plain.metrics.peek((DEFAULT_MODULE_ID, MASKED_TASKS))) == 0
    others = torch.arange(MT10) != 3
    after_plain = plain.module[DEFAULT_MODULE_ID].unwrapped()
    for name in PACO_NETWORKS:
        g = grads_masked[name]
        assert not g[3].any(), name  # nothing of the diverged task's losses reaches its w_3 ...
        assert grads_plain[name][3].abs().sum() > 0, name  # ... which it reaches without maskout
        assert torch.allclose(g[others], grads_plain[name][others], rtol=1e-5, atol=1e-8), name  # the others: as without
        w = getattr(module, name).task_weights.detach()
        assert torch.equal(w[others], getattr(after_plain, name).task_weights.detach()[others]), name  # same step
        # w_3 after the reset (which follows the step, as in the authors' code): a combination of the others' new w.
        mix = torch.linalg.lstsq(w[others].T, w[3:4].T).solution.squeeze(1)  # [9]
        assert torch.allclose(w[others].T @ mix, w[3], atol=1e-5) and not torch.allclose(w[3], before[name][3]), name


def test_paco_maskout_settings_are_checked():
    with pytest.raises(SettingError, match="paco_reset_method: 'reinit' is invalid; use one of 'interpolate', 'copy', 'none'"):
        MTSACConfig().update_from_dict({"paco_reset_method": "reinit"})
    with pytest.raises(SettingError, match="paco_task_loss_threshold"):
        MTSACConfig().update_from_dict({"paco_task_loss_threshold": -1.0})


def test_diverged_tasks_are_those_with_rows_above_the_threshold():
    loss = torch.tensor([1.0, 3.0, 100.0, 200.0, 2.0, 4.0])
    task = torch.tensor([0, 0, 1, 1, 2, 2])
    assert torch.equal(diverged_tasks(loss, task, num_tasks=4, threshold=50.0), torch.tensor([False, True, False, False]))
    assert not diverged_tasks(loss, task, num_tasks=4, threshold=1e9).any()  # task 3 has no rows: never diverged
