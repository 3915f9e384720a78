"""The baselines on the MTPPO learner: PCGrad and the cosine-similarity regulariser."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.evaluation.postprocessing import Postprocessing

from rllib_moore.algorithms import MTPPOConfig
from rllib_moore.modules.cosine import expert_cosine_similarity
from rllib_moore.algorithms.pcgrad import pcgrad_mean, project_conflicting
from rllib_moore.envs import OBS, TASK_ID
from rllib_moore.modules.config import NetworkConfig
from rllib_moore.modules.network import MooreNetwork
from rllib_moore.modules.ppo_module import build_experts

pytestmark = pytest.mark.usefixtures("ray_local")

MID = "default_policy"


def small_config(method: str = "moore", **multitask) -> MTPPOConfig:
    return (
        MTPPOConfig()
        .environment("minigrid/MT3")
        .rl_module(model_config={"method": method, "num_experts": 2})
        .multitask(steps_per_task=64, minibatch_size_per_task=32, eval_episodes_per_task=1, **multitask)
        .training(num_epochs=1)
        .debugging(seed=0)
    )


def _params(algo, net: str) -> list[torch.Tensor]:
    return [p.detach().clone() for p in getattr(algo.learner_group._learner.module[MID], net).parameters()]


def test_conflicting_gradients_are_projected_on_each_others_normal_plane():
    g1, g2 = torch.tensor([1.0, 0.0]), torch.tensor([-1.0, 1.0])  # g1.g2 = -1
    p1, p2 = project_conflicting([g1, g2], torch.Generator().manual_seed(0))
    # by hand: g1 - (g1.g2)/||g2||^2 g2 = [1, 0] + 1/2 [-1, 1]; g2 - (g2.g1)/||g1||^2 g1 = [-1, 1] + [1, 0]
    assert torch.allclose(p1, torch.tensor([0.5, 0.5]))
    assert torch.allclose(p2, torch.tensor([0.0, 1.0]))
    assert torch.dot(p1, g2) >= 0 and torch.dot(p2, g1) >= 0
    assert torch.equal(g1, torch.tensor([1.0, 0.0]))  # the inputs are not modified


def test_non_conflicting_gradients_are_unchanged():
    grads = [torch.tensor([1.0, 0.0]), torch.tensor([1.0, 1.0]), torch.tensor([0.0, 0.0])]
    for g, p in zip(grads, project_conflicting(grads, torch.Generator().manual_seed(0))):
        assert torch.equal(g, p)


def test_pcgrad_mean_projects_shared_entries_and_keeps_task_specific_ones():
    # entries 0, 1 shared; entry 2 only task 0's (its head), entry 3 only task 1's
    grads = torch.tensor([[1.0, 0.5, 3.0, 0.0], [-1.0, 1.0, 0.0, 5.0]])
    out = pcgrad_mean(grads, torch.Generator().manual_seed(0))
    # shared parts a = [1, .5], b = [-1, 1], a.b = -.5: a + .5/2 b = [.75, .75], b + .5/1.25 a = [-.6, 1.2]
    assert torch.allclose(out, torch.tensor([(0.75 - 0.6) / 2, (0.75 + 1.2) / 2, 3.0 / 2, 5.0 / 2]))


def test_pcgrad_mean_leaves_out_a_task_the_minibatch_lacks():
    """A task without rows has a zero gradient: the mean is over the present tasks, as without it."""
    grads = torch.tensor([[1.0, 0.5, 3.0, 0.0], [0.0, 0.0, 0.0, 0.0], [-1.0, 1.0, 0.0, 5.0]])
    out = pcgrad_mean(grads, torch.Generator().manual_seed(0), present=torch.tensor([True, False, True]))
    torch.testing.assert_close(out, pcgrad_mean(grads[[0, 2]], torch.Generator().manual_seed(0)))


def _fixed_minibatch(module, n_per_task: int = 20) -> dict:
    """A hand-made MiniGrid-shaped minibatch of the 3 tasks, with logp near the current policy's."""
    gen = torch.Generator().manual_seed(0)
    n = 3 * n_per_task
    batch = {
        Columns.OBS: {
            OBS: torch.randint(0, 6, (n, 3, 7, 7), generator=gen).float(),
            TASK_ID: torch.arange(3).repeat(n_per_task),
        },
        Columns.ACTIONS: torch.randint(0, 7, (n,), generator=gen),
        Columns.REWARDS: torch.zeros(n),
        Postprocessing.ADVANTAGES: torch.randn(n, generator=gen),
        Postprocessing.VALUE_TARGETS: torch.randn(n, generator=gen),
    }
    with torch.no_grad():
        logits = module.forward_train(batch)[Columns.ACTION_DIST_INPUTS]
        logp = module.get_train_action_dist_cls().from_logits(logits).logp(batch[Columns.ACTIONS])
    batch[Columns.ACTION_LOGP] = logp + 0.1 * torch.randn(n, generator=gen)
    return batch


def _rows(batch: dict, rows: torch.Tensor) -> dict:
    """The minibatch restricted to `rows`."""
    return {k: _rows(v, rows) if isinstance(v, dict) else v[rows] for k, v in batch.items()}


def _losses(learner, batch: dict) -> dict:
    """The learner's losses of one minibatch."""
    fwd_out = learner.module[MID].forward_train(batch)
    return learner.compute_losses(fwd_out={MID: fwd_out}, batch={MID: batch})


def _loss(learner, batch: dict) -> dict:
    """The losses of `batch` as a minibatch the critic trains on (critic_full_batch false)."""
    learner._critic_rows_left = {MID: len(batch[Columns.REWARDS])}
    return _losses(learner, batch)


@pytest.mark.parametrize("tasks", [(0, 1, 2), (0, 2)])  # all tasks; a minibatch without task 1's rows
def test_pcgrad_gradient_is_the_mean_of_the_projected_task_gradients(tasks):
    algo = small_config(pcgrad=True).build_algo()
    try:
        learner = algo.learner_group._learner
        module = learner.module[MID]
        batch = _fixed_minibatch(module)
        batch = _rows(batch, torch.isin(batch[Columns.OBS][TASK_ID], torch.tensor(tasks)))
        # Each task's gradient from a batch of that task's rows alone (its loss is the plain PPO loss).
        nets = {name: list(getattr(module, name).parameters()) for name in ("actor", "critic")}
        task_grads = {name: [] for name in nets}
        for t in tasks:
            loss = _loss(learner, _rows(batch, batch[Columns.OBS][TASK_ID] == t))[MID]
            for name, params in nets.items():
                grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
                task_grads[name].append(torch.cat([
                    (g if g is not None else torch.zeros_like(p)).flatten() for p, g in zip(params, grads)
                ]))
        learner._task_losses = {}

        gen = torch.Generator()
        gen.set_state(learner._pcgrad_generator.get_state())  # the learner's projection order
        got = learner.compute_gradients(_loss(learner, batch))
        for name, params in nets.items():  # actor first, then critic, as the learner draws the orders
            flat = torch.stack(task_grads[name])  # [len(tasks), P]
            expected = pcgrad_mean(flat, gen)
            learner_grad = torch.cat([got.get(p, torch.zeros_like(p)).flatten() for p in params])  # an absent task's head: none
            assert torch.allclose(learner_grad, expected, rtol=1e-4, atol=1e-7), name
            if len(tasks) == 3:  # the three tasks conflict on this minibatch: PCGrad changed the plain mean
                assert not torch.allclose(expected, flat.mean(0), rtol=1e-3, atol=1e-6), name
    finally:
        algo.stop()


def test_pcgrad_iteration_trains_actor_and_critic(tmp_path):
    algo = small_config(pcgrad=True).build_algo()
    try:
        actor, critic = _params(algo, "actor"), _params(algo, "critic")
        result = algo.train()
        learner = result["learners"][MID]
        for key in ("policy_loss", "vf_loss", "entropy"):
            assert np.isfinite(learner[key]), key
        assert result["learners"]["__all_modules__"]["num_nonfinite_updates"] == 0
        assert any(not torch.equal(a, b) for a, b in zip(actor, _params(algo, "actor")))
        assert any(not torch.equal(a, b) for a, b in zip(critic, _params(algo, "critic")))
        # PCGrad's projection order is part of the checkpoint: a restored run draws the same orders.
        rng = algo.learner_group._learner._pcgrad_generator.get_state()
        checkpoint = algo.save_to_path(str(tmp_path / "ckpt"))
        algo.learner_group._learner._pcgrad_generator.manual_seed(12345)
        algo.restore_from_path(checkpoint)
        assert torch.equal(algo.learner_group._learner._pcgrad_generator.get_state(), rng)
        assert not torch.equal(rng, torch.Generator().manual_seed(0).get_state())  # it advanced in training
    finally:
        algo.stop()


@pytest.mark.parametrize("method", ["moore", "moe"])
def test_cosine_similarity_is_zero_for_moore_and_positive_for_moe(method):
    torch.manual_seed(0)
    space = gym.spaces.Box(0.0, 10.0, (3, 7, 7), np.float32)
    net = MooreNetwork(build_experts(space, 3), 3, 7, NetworkConfig(method=method, num_experts=3))
    x = torch.randint(0, 6, (16, 3, 7, 7)).float()
    cos = expert_cosine_similarity(net.expert_representations(x))  # [16]
    assert cos.shape == (16,)
    if method == "moore":
        assert cos.abs().max() < 1e-5  # Gram-Schmidt: orthonormal
    else:
        assert (cos > 0.01).all()


def test_cosine_similarity_by_hand():
    u = torch.tensor([[[1.0, 0.0], [1.0, 1.0], [0.0, -2.0]]])  # [1, 3, 2]
    # |cos| of the pairs (0, 1), (0, 2), (1, 2): 1/sqrt(2), 0, 1/sqrt(2)
    assert expert_cosine_similarity(u).item() == pytest.approx(2 / 3 / np.sqrt(2))
    assert torch.equal(expert_cosine_similarity(u[:, :1]), torch.zeros(1))  # one expert: no pairs


def test_cosine_regulariser_trains_and_is_logged():
    algo = small_config(method="moe", cosine_loss_coeff=1.0).build_algo()
    try:
        actor = _params(algo, "actor")
        result = algo.train()
        learner = result["learners"][MID]
        assert np.isfinite(learner["policy_loss"]) and 0 < learner["cosine_loss"] <= 1  # the actor's minibatches
        assert 0 < learner["critic_cosine_loss"] <= 1  # the critic's full-batch step
        assert any(not torch.equal(a, b) for a, b in zip(actor, _params(algo, "actor")))
    finally:
        algo.stop()
