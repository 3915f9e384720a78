"""The env runners' numpy forward (modules/fast/numpy_network.py): the torch forward's values, fresh weights,
and a snapshot that drifts from the torch forward caught when it is taken."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from rllib_moore.algorithms import MTPPOConfig
from rllib_moore.envs import OBS, TASK_ID
from rllib_moore.modules import FastPaths, NetworkConfig, build_network
from rllib_moore.modules.experts import ConvExperts
from rllib_moore.modules.fast.numpy_network import NumpyNetwork
from test_modules import build, image_batch, vector_space  # noqa: F401  (fixtures; minigrid_space is conftest.py's)


def torch_and_numpy(module, rows: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The actor's output for `rows` random MiniGrid rows, by torch and by numpy."""
    batch = image_batch(rows, seed=seed)
    x, task_id = batch[Columns.OBS][OBS], batch[Columns.OBS][TASK_ID]
    with torch.no_grad():
        expected = module.actor(x, task_id).numpy()
    numpy_actor = module.numpy_actor(rows)
    assert numpy_actor is not None
    return expected, numpy_actor(x.numpy(), task_id.numpy())


@pytest.mark.parametrize("method, heads, first_expert, head_hidden", [
    ("moore", "multi", 0, 128), ("moore", "multi", 2, 128), ("moore", "single", 0, 128),
    ("moe", "multi", 0, 128), ("mtppo", "multi", 0, 128), ("mtppo", "single", 0, None),
    ("moore", "multi", 0, None),
])
@pytest.mark.parametrize("rows", [1, 3, 12, 48])
def test_numpy_forward_is_the_torch_forward(minigrid_space, method, heads, first_expert, head_hidden, rows):
    """Every method and head kind, the first_expert order, linear heads; few rows (one matrix-vector
    product per row) and more (grouped by task)."""
    module = build(minigrid_space, method=method, num_experts=3, heads=heads, first_expert=first_expert,
                   head_hidden=head_hidden)
    expected, actual = torch_and_numpy(module, rows)
    np.testing.assert_allclose(actual, expected, atol=1e-5, rtol=1e-5)


def test_numpy_forward_follows_weight_syncs(minigrid_space):
    """A weight sync (load_state_dict, as RLlib's set_state) writes the parameters in place; the
    next numpy forward computes with the new weights."""
    module = build(minigrid_space, inference_only=True, method="moore", num_experts=2)
    before, _ = torch_and_numpy(module, 3)
    other = build(minigrid_space, inference_only=True, method="moore", num_experts=2)
    with torch.no_grad():
        for p in other.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    module.load_state_dict(other.state_dict())
    expected, actual = torch_and_numpy(module, 3)
    assert np.abs(expected - before).max() > 1e-3  # the weights did change
    np.testing.assert_allclose(actual, expected, atol=1e-5, rtol=1e-5)


def test_torch_forward_serves_where_numpy_does_not(minigrid_space, vector_space):
    """Larger batches, vector observations (MLP experts), and numpy_inference: false."""
    assert build(minigrid_space).numpy_actor(FastPaths().numpy_max_rows + 1) is None
    assert build(vector_space).numpy_actor(3) is None
    assert build(minigrid_space, numpy_inference=False).numpy_actor(3) is None
    assert build(minigrid_space).actor.numpy_forward(3) is not None


@pytest.mark.parametrize("drift", ["head_bias", "conv_weight", "task_weight"])
def test_a_snapshot_that_drifts_from_the_torch_forward_is_caught(minigrid_space, drift):
    """A weight changed in the numpy copy only: the probe batch's outputs differ, a one-line error says
    by how much, the tolerance and the fix."""
    actor = build(minigrid_space, method="moore", num_experts=2).actor
    fast = actor.fast
    snapshot = NumpyNetwork(actor, fast)
    assert snapshot.check(actor, fast.numpy_probe_rows, fast.numpy_probe_tolerance) < 1e-5  # agrees as taken
    if drift == "head_bias":
        snapshot.head_biases[-1][2] += 0.01  # task 2's output bias (the probe has every task)
    elif drift == "conv_weight":
        snapshot.conv_weights[0][:, 3] += 0.05  # output channel 3 of the first convolution
    else:
        snapshot.task_weights[1, 0] += 0.01  # w_c of task 1
    with pytest.raises(RuntimeError, match=r"^the numpy actor's outputs differ from the torch forward's by \S+ on a "
                       r"probe batch \(tolerance \S+\); set model_config.numpy_inference: false") as error:
        snapshot.check(actor, fast.numpy_probe_rows, fast.numpy_probe_tolerance)
    assert "\n" not in str(error.value)


def test_every_new_snapshot_is_checked(minigrid_space):
    """numpy_forward runs the probe whenever it takes a snapshot: at the first call and after a weight sync."""
    torch.manual_seed(0)
    cfg = NetworkConfig(num_experts=2)
    never_within = replace(FastPaths(), numpy_probe_tolerance=-1.0)  # no difference passes this
    with pytest.raises(RuntimeError, match="numpy_inference: false"):
        build_network(ConvExperts(2, (3, 7, 7)), 3, 7, cfg, never_within).numpy_forward(3)
    actor = build_network(ConvExperts(2, (3, 7, 7)), 3, 7, cfg)
    snapshot = actor.numpy_forward(3)
    assert actor.numpy_forward(3) is snapshot  # no write: the same snapshot, not probed again
    with torch.no_grad():
        actor.head.biases[0].add_(1.0)  # a weight sync writes the parameters in place
    actor.fast = never_within  # the next snapshot's probe cannot pass
    with pytest.raises(RuntimeError, match="numpy_inference: false"):
        actor.numpy_forward(3)


@pytest.mark.usefixtures("ray_local")
def test_sampled_action_inputs_are_the_torch_forwards():
    """The env runner's recorded action-distribution inputs equal the torch actor on the sampled
    observations, and its log-probabilities are those of the sampled actions."""
    config = (MTPPOConfig().environment("minigrid/MT3")
              .rl_module(model_config={"method": "moore", "num_experts": 2})
              .multitask(steps_per_task=32, minibatch_size_per_task=32, eval_episodes_per_task=1)
              .debugging(seed=0))
    algo = config.build_algo()
    try:
        assert algo.env_runner.module.numpy_actor(3) is not None  # the path under test
        episodes = algo.env_runner.sample(num_timesteps=3 * 32)
        for episode in episodes:
            obs = episode.get_observations()  # one more than actions: the last one had no action yet
            x, task_id = (torch.as_tensor(obs[key][:len(episode)]) for key in (OBS, TASK_ID))
            inputs = episode.get_extra_model_outputs(Columns.ACTION_DIST_INPUTS)
            with torch.no_grad():
                expected = algo.env_runner.module.actor(x, task_id)
            np.testing.assert_allclose(inputs, expected.numpy(), atol=1e-5, rtol=1e-5)
            logp = torch.log_softmax(expected, -1)[torch.arange(len(expected)), torch.as_tensor(episode.get_actions())]
            np.testing.assert_allclose(episode.get_extra_model_outputs(Columns.ACTION_LOGP), logp.numpy(), atol=1e-5)
    finally:
        algo.stop()
