"""CARE and FiLM (modules/care.py, modules/film.py) in MTPPO on MiniGrid and MTSAC on Meta-World."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from rllib_moore.algorithms import MTPPOConfig, MTSACConfig
from rllib_moore.envs import get_task_set
from rllib_moore.modules.care import CareNetwork
from rllib_moore.modules.film import FilmNetwork
from rllib_moore.modules.methods import NetworkSpec, build_method, check_model_config
from rllib_moore.rules import SettingError

METHODS = ("care", "film")
B, MT3, MT10 = 12, "minigrid/MT3", "metaworld/MT10-rand"


@pytest.fixture(scope="module")
def envs() -> dict:
    """The first task of MT3 and MT10, for their spaces."""
    made = {name: get_task_set(name).make(0) for name in (MT3, MT10)}
    yield made
    for env in made.values():
        env.close()


def ppo_module(envs, **model_config):
    cfg = MTPPOConfig().environment(MT3).rl_module(model_config=model_config)
    return cfg.get_rl_module_spec(env=envs[MT3]).build()


def sac_module(envs, **model_config):
    cfg = MTSACConfig().environment(MT10).rl_module(model_config=model_config)
    return cfg.get_rl_module_spec(env=envs[MT10]).build()


def minigrid_batch(n: int = B) -> dict:
    return {"obs": torch.randint(0, 6, (n, 3, 7, 7)).float(), "task_id": torch.arange(n) % 3}


@pytest.mark.parametrize("method", METHODS)
def test_outputs_of_both_algorithms_have_the_right_shape(method, envs):
    torch.manual_seed(0)
    ppo = ppo_module(envs, method=method, num_experts=2)
    assert isinstance(ppo.actor, CareNetwork if method == "care" else FilmNetwork)
    obs = minigrid_batch()
    assert ppo.forward_train({Columns.OBS: obs})[Columns.ACTION_DIST_INPUTS].shape == (B, 7)
    assert ppo.compute_values({Columns.OBS: obs}).shape == (B,)
    sac = sac_module(envs, method=method, num_experts=4)
    state, task = torch.randn(B, 39), torch.arange(B) % 10
    assert sac.actor_outputs(state, task).shape == (B, 8)
    q = sac.compute_q_values({Columns.OBS: state, Columns.ACTIONS: torch.rand(B, 4) * 2 - 1, "task_id": task})
    assert q.shape == (B,)


def task_specific(net) -> dict[str, torch.Tensor]:
    """The per-task parameters of a CARE / FiLM network: row t of each is task t's."""
    return {"context": net.context.embedding.weight, **{f"head.{i}": w for i, w in enumerate(net.head.weights)},
            **{f"head_bias.{i}": b for i, b in enumerate(net.head.biases)}}


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("algorithm", ["ppo", "sac"])
def test_one_tasks_loss_reaches_only_its_own_task_parameters_and_the_shared_ones(method, algorithm, envs):
    torch.manual_seed(0)
    if algorithm == "ppo":
        net, (x, task) = ppo_module(envs, method=method, num_experts=2).actor, minigrid_batch().values()
    else:
        net, x, task = sac_module(envs, method=method, num_experts=4).actor, torch.randn(B, 39), torch.arange(B) % 10
    if method == "film":  # FiLM's generators start at zero, which blocks the gradient to the embedding
        with torch.no_grad():
            for g in net.generators:
                g.linear.weight.normal_(0.0, 0.1)
    t = 1
    net(x, task)[task == t].pow(2).sum().backward()
    for name, p in task_specific(net).items():
        touched = p.grad.flatten(1).abs().sum(1) > 0  # [T]
        assert touched.tolist() == [i == t for i in range(len(touched))], name
    specific = {id(p) for p in task_specific(net).values()}
    shared = [(n, p) for n, p in net.named_parameters() if id(p) not in specific]
    assert shared and all(p.grad is not None and p.grad.abs().sum() > 0 for _, p in shared), [n for n, _ in shared]


def test_care_attention_weights_are_a_softmax_over_the_encoders(envs):
    torch.manual_seed(0)
    net = sac_module(envs, method="care", num_experts=4).actor
    alpha = net.attention_weights(net.context(torch.arange(10)))  # [T, k]
    assert alpha.shape == (10, 4) and (alpha > 0).all()
    torch.testing.assert_close(alpha.sum(-1), torch.ones(10))
    # the mixed representation is the alpha-weighted sum of the encoders: one-hot weights pick one
    x, task = torch.randn(3, 39), torch.tensor([0, 1, 2])
    with torch.no_grad():
        net.attention.weight.zero_()
        net.attention.bias.copy_(torch.tensor([0.0, 0.0, 50.0, 0.0]))
        u = net.experts(x)  # [3, k, d]
        v = torch.cat([torch.tanh(u[:, 2]), net.context(task)], dim=-1)
        torch.testing.assert_close(net(x, task), net.head(v, task), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("shape", [(39,), (3, 7, 7)])
def test_film_with_gamma_one_and_beta_zero_is_the_unmodulated_single_expert(shape):
    torch.manual_seed(0)
    spec = NetworkSpec(shape, 3, 5)
    film = build_method(spec, check_model_config({"method": "film"}))
    single = build_method(spec, check_model_config({"method": "single_expert"}))
    with torch.no_grad():
        if len(shape) == 3:
            single.experts.net.load_state_dict(film.trunk.state_dict())
        else:
            linears = [layer for layer in film.trunk if isinstance(layer, torch.nn.Linear)]
            for w, b, layer in zip(single.experts.weights, single.experts.biases, linears, strict=True):
                w[0].copy_(layer.weight.T)
                b[0, 0].copy_(layer.bias)
        single.head.load_state_dict(film.head.state_dict())
    x = torch.randn(B, *shape) if len(shape) == 1 else minigrid_batch()["obs"]
    task = torch.arange(B) % 3
    torch.testing.assert_close(film(x, task), single(x, task), atol=1e-5, rtol=1e-5)
    with torch.no_grad():  # a task's modulation changes its outputs
        film.generators[0].linear.bias[0] = 3.0
    assert not torch.allclose(film(x, task), single(x, task), atol=1e-3)


@pytest.mark.parametrize("suffix", [".npy", ".json"])
def test_task_embeddings_from_a_file_are_frozen(suffix, tmp_path, envs):
    rows = np.random.default_rng(0).normal(size=(3, 6)).astype(np.float32)
    file = tmp_path / f"tasks{suffix}"
    np.save(file, rows) if suffix == ".npy" else file.write_text(json.dumps(rows.tolist()))
    torch.manual_seed(0)
    module = ppo_module(envs, method="care", num_experts=2, task_embeddings_file=str(file), task_embedding_dim=4)
    context = module.actor.context
    torch.testing.assert_close(context.fixed, torch.from_numpy(rows))
    assert all(p is not context.fixed for p in module.parameters())
    obs = minigrid_batch()
    module.forward_train({Columns.OBS: obs})[Columns.ACTION_DIST_INPUTS].sum().backward()
    assert context.fixed.grad is None and context.projection.weight.grad.abs().sum() > 0
    assert context(obs["task_id"]).shape == (B, 4)
    with pytest.raises(SettingError, match=r"has shape \[3, 6\]; give one embedding per task, shape \[10, e\]"):
        sac_module(envs, method="film", task_embeddings_file=str(file))


def test_task_id_in_input_is_refused_for_care_and_film():
    with pytest.raises(SettingError, match="task_id_in_input: true is not used by method 'care'"):
        build_method(NetworkSpec((39,), 3, 5), check_model_config({"method": "care", "task_id_in_input": True}))


@pytest.mark.usefixtures("ray_local")
@pytest.mark.parametrize("method", METHODS)
def test_one_mtppo_iteration_trains(method):
    cfg = (MTPPOConfig().environment(MT3).rl_module(model_config={"method": method, "num_experts": 2})
           .multitask(steps_per_task=16, minibatch_size_per_task=16, eval_episodes_per_task=1)
           .training(num_epochs=1).debugging(seed=0))
    algo = cfg.build_algo()
    try:
        before = [p.detach().clone() for p in algo.get_module().actor.parameters()]
        result = algo.train()
        learner = result["learners"]["default_policy"]
        assert all(np.isfinite(learner[key]) for key in ("policy_loss", "vf_loss", "entropy"))
        after = list(algo.get_module().actor.parameters())
        assert any(not torch.equal(a, b) for a, b in zip(before, after))
    finally:
        algo.stop()


def mlp_params(dims: tuple[int, ...]) -> int:
    """Weights and biases of Linear layers of these widths."""
    return sum(d_in * d_out + d_out for d_in, d_out in zip(dims, dims[1:]))


def test_parameter_counts_on_mt10_follow_the_layer_sizes(envs):
    e, trunk = 50, mlp_params((39, 400, 400, 400))  # MTSAC's actor: linear heads 400 (+ e for CARE) -> 8
    care = sac_module(envs, method="care", num_experts=4).actor
    assert sum(p.numel() for p in care.parameters()) == 4 * trunk + 10 * e + mlp_params((e, 4)) + 10 * mlp_params((400 + e, 8))
    film = sac_module(envs, method="film", num_experts=4).actor  # num_experts is not used
    generators = sum(mlp_params((e, 2 * 400)) for _ in range(3))
    assert sum(p.numel() for p in film.parameters()) == trunk + 10 * e + generators + 10 * mlp_params((400, 8))
