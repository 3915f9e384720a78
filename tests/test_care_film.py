"""CARE and FiLM (modules/care.py, modules/film.py) in MTPPO on MiniGrid and MTSAC on Meta-World."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from rllib_moore.algorithms import MTPPOConfig, MTSACConfig
from rllib_moore.envs import get_task_set
from rllib_moore.modules.care import CareNetwork
from rllib_moore.modules.film import FilmNetwork
from rllib_moore.modules.heads import MultiHead
from rllib_moore.modules.methods import NetworkSpec, build_method, check_model_config
from rllib_moore.modules.sac_module import MooreSACTorchRLModule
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


def mt10_sac(**model_config) -> MooreSACTorchRLModule:
    """MTSAC's module on MT10's spaces (39-d states, 10 tasks, 4-d actions), built without an env."""
    obs = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (39,), np.float32), "task_id": gym.spaces.Discrete(10)})
    return RLModuleSpec(module_class=MooreSACTorchRLModule, observation_space=obs,
                        action_space=gym.spaces.Box(-1.0, 1.0, (4,), np.float32), model_config=model_config).build()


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
    t = 1
    net(x, task)[task == t].pow(2).sum().backward()
    for name, p in task_specific(net).items():
        touched = p.grad.flatten(1).abs().sum(1) > 0  # [T]
        assert touched.tolist() == [i == t for i in range(len(touched))], name
    specific = {id(p) for p in task_specific(net).values()}
    shared = [(n, p) for n, p in net.named_parameters() if id(p) not in specific]
    assert shared and all(p.grad is not None and p.grad.abs().sum() > 0 for _, p in shared), [n for n, _ in shared]


# The methods' equations written out in plain tensor ops on the module's own weights: what each
# network must compute, independent of how care.py and film.py compute it.


def linears(seq: torch.nn.Module) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(W [out, in], b [out]) of each Linear of a layer stack, in order."""
    layers = [seq] if isinstance(seq, torch.nn.Linear) else [m for m in seq if isinstance(m, torch.nn.Linear)]
    return [(layer.weight, layer.bias) for layer in layers]


def mlp(x: torch.Tensor, layers, act=torch.relu) -> torch.Tensor:
    """x W_1^T + b_1, then act and the next layer, ...: a linear last layer."""
    for i, (w, b) in enumerate(layers):
        x = (act(x) if i else x) @ w.T + b
    return x


def trunk(x: torch.Tensor, seq: torch.nn.Module) -> torch.Tensor:
    """relu(x W^T + b) for every layer of the trunk."""
    for w, b in linears(seq):
        x = torch.relu(x @ w.T + b)
    return x


def head(v: torch.Tensor, task: torch.Tensor, net: torch.nn.Module) -> torch.Tensor:
    """Multi-head: each row through its task's layers (tanh between); single head: the one MLP on [v, one-hot task]."""
    if isinstance(net, MultiHead):
        return torch.stack([mlp(row, [(w[t].T, b[t, 0]) for w, b in zip(net.weights, net.biases)], torch.tanh)
                            for row, t in zip(v, task.tolist())])
    one_hot = torch.eye(net.num_tasks)[task]
    return mlp(torch.cat([v, one_hot], dim=-1), linears(net.head), torch.tanh)


def encoder(x: torch.Tensor, experts, i: int) -> torch.Tensor:
    """Encoder i's output [B, d]: its MLP (ReLU between) on vectors, its CNN (its slice of each grouped convolution) on images."""
    if x.dim() == 2:
        return mlp(x, [(w[i].T, b[i, 0]) for w, b in zip(experts.weights, experts.biases)])
    h = x
    for j, conv in enumerate(m for m in experts.net if isinstance(m, torch.nn.Conv2d)):
        c = conv.out_channels // experts.num_experts  # expert i's output channels: i c .. (i + 1) c - 1
        h = torch.nn.functional.conv2d(torch.relu(h) if j else h, conv.weight[i * c:(i + 1) * c], conv.bias[i * c:(i + 1) * c])
    return h.flatten(1)


def care_by_hand(net: CareNetwork, x: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
    """z_c = g(relu(E c)), alpha_c = softmax(a(z_c)), v = sum_i alpha_c,i h_i(s), out = f_c(trunk([v, z_c]))."""
    z = mlp(torch.relu(net.context.embedding.weight[task]), linears(net.context_mlp))  # [B, e]
    scores = mlp(z, linears(net.attention))  # [B, k]
    alpha = scores.exp() / scores.exp().sum(-1, keepdim=True)
    h = torch.stack([encoder(x, net.experts, i) for i in range(len(alpha[0]))], dim=1)  # [B, k, d]
    v = (alpha[:, :, None] * h).sum(1)  # [B, d]: no tanh after the mix
    return head(trunk(torch.cat([v, z], dim=-1), net.trunk), task, net.head)


def film_by_hand(net: FilmNetwork, x: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
    """z_c = relu(E c); (gamma_0, beta_0, gamma_1, ...) = G(z_c), one scalar each per layer;
    h_l = gamma_l relu(layer_l(h_{l-1})) + beta_l, the last layer linear; out = f_c(trunk([h_L, z_c]))."""
    z = torch.relu(net.context.embedding.weight[task])  # [B, e]
    film = mlp(z, linears(net.generator))  # [B, 2 L]
    gamma, beta = film[:, 0::2], film[:, 1::2]  # [B, L] each
    layers = [m for m in net.encoder if isinstance(m, (torch.nn.Linear, torch.nn.Conv2d))]
    h = x
    for l, layer in enumerate(layers):
        h = h @ layer.weight.T + layer.bias if x.dim() == 2 else torch.nn.functional.conv2d(h, layer.weight, layer.bias)
        if l < len(layers) - 1:
            h = torch.relu(h)  # FiLM after the activation
        scale = (-1, *[1] * (h.dim() - 1))
        h = gamma[:, l].view(scale) * h + beta[:, l].view(scale)
    return head(trunk(torch.cat([h.flatten(1), z], dim=-1), net.trunk), task, net.head)


BY_HAND = {"care": care_by_hand, "film": film_by_hand}


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", ["mt10 actor, multi-head", "mt10 critic, single head", "mt3 actor, multi-head"])
def test_the_network_computes_the_methods_equations(method, case, envs):
    torch.manual_seed(0)
    if case.startswith("mt3"):
        net, (x, task) = ppo_module(envs, method=method, num_experts=2).actor, minigrid_batch().values()
    else:
        module = mt10_sac(method=method, heads="multi" if "multi" in case else "single")
        net = module.actor if "actor" in case else module.critic
        x, task = torch.randn(B, 39 if "actor" in case else 43), torch.arange(B) % 10
    with torch.no_grad():
        torch.testing.assert_close(net(x, task), BY_HAND[method](net, x, task), atol=1e-5, rtol=1e-5)


def test_care_attention_weights_are_a_softmax_over_its_six_encoders():
    net = mt10_sac(method="care").actor  # the reference's MT10 k = 6 by default
    alpha = net.attention_weights(net.task_context(torch.arange(10)))  # [T, k]
    assert alpha.shape == (10, 6) and (alpha > 0).all()
    torch.testing.assert_close(alpha.sum(-1), torch.ones(10))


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
    """Weights and biases of Linear (Dense) layers of these widths."""
    return sum(d_in * d_out + d_out for d_in, d_out in zip(dims, dims[1:]))


# The JAX reference's CARE and FiLM (rainx0r/metaworld-algorithms: metaworld_algorithms/nn/care.py and
# film.py, sized by config/nn.py's CAREConfig and FiLMConfig). It has no CARE or FiLM example script, so
# its MT10 settings are those configs' defaults: encoder_width 50, encoder_depth 2, embedding_dim 50, the
# torso's width 400 and depth 3, CARE's num_experts 6 (the config's comment: 6 for MT10, 10 for MT50). Its
# networks read [state (39), one-hot task (10)] and split the one-hot off; a critic reads [action (4),
# state, one-hot]. The actor's output layer has 2 x 4 units (mean, log std), a critic's 1.
E, ENCODER, TORSO = 50, (50, 50), (400, 400, 400)


def reference_care(in_dim: int, out_dim: int, k: int = 6) -> int:
    return (10 * E  # task_idx_embedding: Embed(10 tasks, 50)
            + mlp_params((E, *ENCODER, E))  # task_embedding_mlp: the context MLP
            + mlp_params((E, *ENCODER, k))  # task_embedding_attn_mlp: the attention scores
            + k * mlp_params((in_dim, *ENCODER, E))  # moe_mlp: the k encoders (vmapped)
            + mlp_params((E + E, *TORSO, out_dim)))  # torso on [encoder_out, task_embedding], its output layer


def reference_film(in_dim: int, out_dim: int) -> int:
    return (10 * E  # task_idx_embedding
            + mlp_params((E, *ENCODER, 2 * (2 + 1)))  # the generator: a scalar (gamma, beta) per encoder layer
            + mlp_params((in_dim, *ENCODER, E))  # the FiLM-modulated encoder
            + mlp_params((E + E, *TORSO, out_dim)))  # torso on [encoder_out, task_embedding]


REFERENCE = {"care": reference_care, "film": reference_film}
ACTOR, CRITIC = (39, 8), (39 + 4, 1)  # MT10's (input, output) sizes without the one-hot


def test_the_reference_counts():
    """The reference's MT10 actor and twin critics (the issue's 0.42M CARE actor at k = 6)."""
    assert (reference_care(*ACTOR), 2 * reference_care(*CRITIC)) == (420_564, 837_914)
    assert (reference_film(*ACTOR), 2 * reference_film(*CRITIC)) == (377_414, 749_614)


def numel(net: torch.nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


@pytest.mark.parametrize("method", METHODS)
def test_mt10_single_head_counts_are_the_references_plus_the_one_hot_into_the_head(method):
    """heads: single is the reference's one output layer; ours also reads the one-hot task id (10 x outputs more)."""
    module = mt10_sac(method=method, heads="single")  # the defaults: the reference's widths, CARE's k = 6
    assert numel(module.actor) == REFERENCE[method](*ACTOR) + 10 * 8
    assert numel(module.critic) + numel(module.critic_twin) == 2 * (REFERENCE[method](*CRITIC) + 10 * 1)


@pytest.mark.parametrize("method", METHODS)
def test_mt10_multi_head_counts_are_the_references_with_one_output_layer_per_task(method):
    module = mt10_sac(method=method, heads="multi")
    assert numel(module.actor) == REFERENCE[method](*ACTOR) + 9 * mlp_params((400, 8))
    assert numel(module.critic) + numel(module.critic_twin) == 2 * (REFERENCE[method](*CRITIC) + 9 * mlp_params((400, 1)))


def test_care_num_experts_sets_the_number_of_encoders():
    """The sweeps' k = 4 (an explicit num_experts wins over CARE's default 6)."""
    assert numel(mt10_sac(method="care", num_experts=4, heads="single").actor) == reference_care(*ACTOR, k=4) + 10 * 8
