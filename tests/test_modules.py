"""The MOORE PPO RLModule, built through RLlib's RLModuleSpec: shapes, experts, heads, errors."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from rllib_moore.envs import get_task_set
from rllib_moore.modules import FastMooreNetwork, FastPaths, MooreNetwork, MoorePPOTorchRLModule, NetworkConfig, build_network, network_config
from rllib_moore.modules.moore import SINGLE_EXPERT
from rllib_moore.modules.experts import ConvExperts, MLPExperts
from rllib_moore.modules.fast.conv import forward_native_conv
from rllib_moore.modules.fast.heads import forward_grouped
from rllib_moore.modules.heads import MultiHead, SingleHead

METHODS = ("moore", "moe", "single_expert")
HEADS = ("multi", "single")
NUM_ACTIONS = 7
B = 12
K = 3



@pytest.fixture(scope="module")
def vector_space() -> gym.spaces.Dict:
    """A MetaWorld-like space: 39-dim vector observations, 3 tasks."""
    return gym.spaces.Dict(
        {"obs": gym.spaces.Box(-np.inf, np.inf, (39,), np.float32), "task_id": gym.spaces.Discrete(3)}
    )


def build(space, inference_only=False, **model_config) -> MoorePPOTorchRLModule:
    torch.manual_seed(0)
    return RLModuleSpec(
        module_class=MoorePPOTorchRLModule,
        observation_space=space,
        action_space=gym.spaces.Discrete(NUM_ACTIONS),
        model_config=model_config,
        inference_only=inference_only,
    ).build()


def image_batch(n=B, task_ids=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randint(0, 11, (n, 3, 7, 7), generator=g).float()  # MiniGrid codes are small ints
    tid = torch.arange(n) % 3 if task_ids is None else torch.as_tensor(task_ids)
    return {Columns.OBS: {"obs": x, "task_id": tid}}


def vector_batch(n=B, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {Columns.OBS: {"obs": torch.randn(n, 39, generator=g), "task_id": torch.arange(n) % 3}}


def test_obs_space_from_env(minigrid_space):
    assert Columns.OBS == "obs"
    assert isinstance(minigrid_space, gym.spaces.Dict)
    assert minigrid_space["obs"].shape == (3, 7, 7) and minigrid_space["obs"].dtype == np.float32
    assert minigrid_space["task_id"] == gym.spaces.Discrete(3)


@pytest.mark.parametrize("heads", HEADS)
@pytest.mark.parametrize("method", METHODS)
def test_forward_shapes_minigrid(minigrid_space, method, heads):
    module = build(minigrid_space, method=method, heads=heads, num_experts=K)
    assert isinstance(module, MoorePPOTorchRLModule)
    assert isinstance(module.actor.experts, ConvExperts)
    batch = image_batch()
    out = module.forward_train(batch)
    logits = out[Columns.ACTION_DIST_INPUTS]
    assert logits.shape == (B, NUM_ACTIONS)
    assert torch.isfinite(logits).all()
    values = module.compute_values(batch)
    assert values.shape == (B,)
    assert torch.isfinite(values).all()
    # Exploration / inference passes give the same logits as the train pass (no dropout etc.).
    with torch.no_grad():
        torch.testing.assert_close(module.forward_inference(batch)[Columns.ACTION_DIST_INPUTS], logits.detach())
        torch.testing.assert_close(module.forward_exploration(batch)[Columns.ACTION_DIST_INPUTS], logits.detach())
    # The output depends on the task id (every method conditions on the task).
    other = image_batch()
    other[Columns.OBS]["task_id"] = (other[Columns.OBS]["task_id"] + 1) % 3
    assert not torch.allclose(module.forward_train(other)[Columns.ACTION_DIST_INPUTS], logits)


@pytest.mark.parametrize("heads", HEADS)
@pytest.mark.parametrize("method", METHODS)
def test_forward_shapes_vector(vector_space, method, heads):
    module = build(vector_space, method=method, heads=heads, num_experts=K)
    assert isinstance(module.actor.experts, MLPExperts)
    assert isinstance(module.critic.experts, MLPExperts)
    batch = vector_batch()
    assert module.forward_train(batch)[Columns.ACTION_DIST_INPUTS].shape == (B, NUM_ACTIONS)
    assert module.compute_values(batch).shape == (B,)
    k = 1 if method == "single_expert" else K
    assert module.actor.expert_representations(batch["obs"]["obs"]).shape == (B, k, 400)


@pytest.mark.parametrize("method", METHODS)
def test_experts_and_task_encoder(minigrid_space, method):
    module = build(minigrid_space, method=method, num_experts=K)
    x = image_batch()["obs"]["obs"]
    for net in (module.actor, module.critic):
        if method == "single_expert":
            assert net.task_encoder is None
            assert net.experts.num_experts == 1
            assert net.expert_representations(x).shape == (B, 1, 1024)
        else:
            assert isinstance(net.task_encoder, torch.nn.Linear)
            assert net.task_encoder.weight.shape == (K, 3)
            assert net.experts.num_experts == K
            assert net.expert_representations(x).shape == (B, K, 1024)
    # Actor and critic do not share experts.
    assert module.actor.experts is not module.critic.experts
    assert {id(p) for p in module.actor.parameters()}.isdisjoint(id(p) for p in module.critic.parameters())


def test_mtppo_ignores_num_experts(minigrid_space):
    module = build(minigrid_space, method="single_expert", num_experts=5)
    assert module.actor.experts.num_experts == 1 and module.actor.task_encoder is None


def _gram_error(v):
    k = v.shape[1]
    return (v @ v.transpose(1, 2) - torch.eye(k)).abs().max().item()


@pytest.mark.parametrize("k", [2, 4])
def test_moore_representations_orthonormal(minigrid_space, vector_space, k):
    module = build(minigrid_space, method="moore", num_experts=k)
    with torch.no_grad():
        for net in (module.actor, module.critic):
            v = net.expert_representations(image_batch(32)["obs"]["obs"])
            assert v.shape == (32, k, 1024)
            assert _gram_error(v) < 1e-4
    module = build(vector_space, method="moore", num_experts=k)
    with torch.no_grad():
        v = module.actor.expert_representations(vector_batch(32)["obs"]["obs"])
    assert v.shape == (32, k, 400)
    assert _gram_error(v) < 1e-4


def test_moe_representations_not_orthonormal(minigrid_space, vector_space):
    for space, batch in ((minigrid_space, image_batch(32)), (vector_space, vector_batch(32))):
        module = build(space, method="moe", num_experts=4)
        with torch.no_grad():
            v = module.actor.expert_representations(batch["obs"]["obs"])
            assert _gram_error(v) > 0.1
            # ... and they are the raw expert outputs.
            torch.testing.assert_close(v, module.actor.experts(batch["obs"]["obs"]))


def test_representation_is_tanh_of_task_mix(minigrid_space):
    """v_c = tanh(sum_i w_c[i] * V_s[i]), with w_c the task's column of the task encoder."""
    module = build(minigrid_space, method="moore", num_experts=K)
    net = module.actor
    batch = image_batch()
    x, tid = batch["obs"]["obs"], batch["obs"]["task_id"]
    with torch.no_grad():
        v = net.expert_representations(x)
        w = net.task_encoder(torch.nn.functional.one_hot(tid, 3).float())  # [B, k]
        expected = torch.tanh((w.unsqueeze(-1) * v).sum(1))
        torch.testing.assert_close(net.representation(x, tid), expected, atol=1e-6, rtol=1e-5)
        logits = torch.stack([reference_head(net.head, int(t), expected[i]) for i, t in enumerate(tid)])
        torch.testing.assert_close(module.forward_train(batch)[Columns.ACTION_DIST_INPUTS], logits, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("method, first_expert, image", [
    ("moore", 0, True), ("moore", 2, True), ("moe", 0, True), ("moore", 0, False),
])
def test_compiled_mixing_matches_eager(minigrid_space, vector_space, method, first_expert, image):
    """From compiled_min_rows rows on, the compiled Gram-Schmidt + mix + tanh gives the eager values
    and gradients (conv and MLP experts, the first_expert order, MOE's mix without Gram-Schmidt)."""
    from rllib_moore.modules.fast import mixing

    n = FastPaths().compiled_min_rows + 5
    space, batch = (minigrid_space, image_batch(n)) if image else (vector_space, vector_batch(n))
    x, tid = batch["obs"]["obs"], batch["obs"]["task_id"]
    out, grads = {}, {}
    for compiled in (True, False):
        net = build(space, method=method, num_experts=K, first_expert=first_expert, compiled_mixing=compiled).actor
        assert (net._compiled_mix is not None) is compiled
        v = net._mix(net.expert_outputs(x), tid)  # the fast network's mix
        v.square().sum().backward()
        out[compiled] = v.detach()
        grads[compiled] = [p.grad for p in net.experts.parameters()] + [net.task_encoder.weight.grad]
    assert mixing._compiled_mix is not None and not mixing._compile_failed  # the compiled path ran
    torch.testing.assert_close(out[True], out[False], atol=1e-6, rtol=1e-5)
    for compiled_grad, eager_grad in zip(grads[True], grads[False]):
        torch.testing.assert_close(compiled_grad, eager_grad, atol=1e-5, rtol=1e-4)


def reference_head(head: MultiHead, task: int, v: torch.Tensor) -> torch.Tensor:
    """Task `task`'s output function written out from the stacked weights: [.., d] -> [.., out]."""
    for i, (w, b) in enumerate(zip(head.weights, head.biases)):
        v = (torch.tanh(v) if i else v) @ w[task] + b[task, 0]
    return v


def _head_grads(heads: MultiHead) -> list[bool]:
    """For each head: does any of its parameters (its slice of the stacked ones) have a nonzero gradient?"""
    return [any(p.grad is not None and p.grad[t].abs().sum() > 0 for p in heads.parameters())
            for t in range(heads.num_tasks)]


@pytest.mark.parametrize("method", ["moore", "moe", "single_expert"])
@pytest.mark.parametrize("task", [0, 1])
def test_multi_head_gradient_only_from_own_task(minigrid_space, method, task):
    module = build(minigrid_space, method=method, heads="multi", num_experts=K)
    tid = torch.tensor([0, 1, 1, 0, 1, 0, 0, 1])  # tasks 0 and 1 only
    batch = image_batch(len(tid), task_ids=tid)
    mask = tid == task

    logits = module.forward_train(batch)[Columns.ACTION_DIST_INPUTS]
    logits[mask].sum().backward()
    expected = [i == task for i in range(3)]
    assert _head_grads(module.actor.head) == expected
    for p in module.actor.head.parameters():  # task 2 has no sample: its head never used
        assert p.grad is None or (p.grad[2] == 0).all()
    # The shared experts do get gradient.
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.actor.experts.parameters())

    module.zero_grad(set_to_none=True)
    values = module.compute_values(batch)
    values[mask].sum().backward()
    assert _head_grads(module.critic.head) == expected
    assert all(p.grad is None for p in module.actor.parameters())


@pytest.mark.parametrize("path", ["forward_grouped", "forward"])  # the fast path on the CPU / the plain form
@pytest.mark.parametrize("hidden", [8, None])
def test_multi_head_routes_samples_in_order(path, hidden):
    torch.manual_seed(0)
    head = MultiHead(num_tasks=4, in_dim=6, out_dim=3, hidden=hidden)
    forward = head.forward if path == "forward" else functools.partial(forward_grouped, head)
    v = torch.randn(20, 6)
    tid = torch.tensor([3, 0, 2, 2, 1, 0, 3, 3, 1, 0, 2, 0, 0, 1, 3, 2, 2, 0, 1, 3])
    out = forward(v, tid)
    expected = torch.stack([reference_head(head, int(t), v[i]) for i, t in enumerate(tid)])
    torch.testing.assert_close(out, expected)
    # A batch of only one task, and a batch with a missing task.
    only = torch.full((5,), 2)
    torch.testing.assert_close(forward(v[:5], only), reference_head(head, 2, v[:5]))
    tid = torch.tensor([1, 3, 1, 3])
    torch.testing.assert_close(forward(v[:4], tid), torch.stack([reference_head(head, int(t), v[i]) for i, t in enumerate(tid)]))


def test_multi_head_init_is_that_of_separate_heads():
    """The stacked weights start as T separately built PyTorch MLPs would (same seed, same order)."""
    from rllib_moore.modules.layers import tanh_mlp

    torch.manual_seed(3)
    head = MultiHead(num_tasks=3, in_dim=6, out_dim=2, hidden=8)
    torch.manual_seed(3)
    separate = [tanh_mlp(6, 8, 2) for _ in range(3)]
    for t, mlp in enumerate(separate):
        for depth, linear in enumerate([mlp[0], mlp[2]]):
            torch.testing.assert_close(head.weights[depth][t], linear.weight.T, rtol=0, atol=0)
            torch.testing.assert_close(head.biases[depth][t, 0], linear.bias, rtol=0, atol=0)


def test_multi_head_forms_give_the_same_gradients():
    torch.manual_seed(0)
    head = MultiHead(num_tasks=3, in_dim=6, out_dim=2, hidden=8)
    v = torch.randn(12, 6)
    tid = torch.tensor([2, 0, 2, 2, 0, 0, 2, 0, 2, 0, 0, 2])  # task 1 has no sample
    grads = {}
    for path in ("forward_grouped", "forward"):
        head.zero_grad(set_to_none=True)
        x = v.clone().requires_grad_()
        forward = head.forward if path == "forward" else functools.partial(forward_grouped, head)
        (forward(x, tid) ** 2).sum().backward()
        grads[path] = [x.grad] + [p.grad if p.grad is not None else torch.zeros_like(p) for p in head.parameters()]
    for grouped, batched in zip(grads["forward_grouped"], grads["forward"]):
        torch.testing.assert_close(grouped, batched)
    assert not any(p.grad[1].any() for p in head.parameters())  # the unused head: zero gradient


def test_conv_experts_agree_across_convolution_backends():
    """A few rows run PyTorch's own convolution, many rows oneDNN's: the same values and gradients."""
    from rllib_moore.modules.fast.network import ConvPaths

    few_rows = FastPaths().native_conv_max_rows
    torch.manual_seed(0)
    experts = ConvExperts(2, (3, 7, 7))
    obs = torch.randint(0, 6, (few_rows + 8, 3, 7, 7)).float()
    few = obs[:few_rows]
    ConvPaths(FastPaths())(experts, few).square().sum().backward()  # the fast path: PyTorch's kernel
    few_grads = [p.grad.clone() for p in experts.parameters()]
    experts.zero_grad()
    many = experts(obs)  # [20, 2, 1024], the plain forward; only its first rows reach the loss
    many[:few_rows].square().sum().backward()
    torch.testing.assert_close(forward_native_conv(experts, few), many[:few_rows], rtol=1e-5, atol=1e-5)
    for few_grad, p in zip(few_grads, experts.parameters()):
        torch.testing.assert_close(few_grad, p.grad, rtol=1e-4, atol=1e-4)
    assert torch.backends.mkldnn.enabled  # the backend switch does not leak out


@pytest.fixture(scope="module")
def minigrid_batch() -> tuple[torch.Tensor, torch.Tensor]:
    """400 observations of random MT3 rollouts (resets included) and their task ids: [400, 3, 7, 7], [400]."""
    task_set = get_task_set("minigrid/MT3")
    rng = np.random.default_rng(0)
    views, tasks = [], []
    for task in range(task_set.num_tasks):
        env = task_set.make(task)
        obs, _ = env.reset(seed=task)
        for _ in range(400 // task_set.num_tasks + 1):
            views.append(obs["obs"])
            tasks.append(obs["task_id"])
            obs, _, terminated, truncated, _ = env.step(int(rng.integers(NUM_ACTIONS)))
            if terminated or truncated:
                obs, _ = env.reset()
        env.close()
    return torch.from_numpy(np.stack(views[:400])), torch.tensor(tasks[:400])


def test_conv_experts_on_distinct_windows_equal_the_dense_convolution(minigrid_batch):
    """Many MiniGrid rows run the CNN once per distinct 4x4 window: the dense values and gradients."""
    from rllib_moore.modules.fast.conv import distinct_windows
    from rllib_moore.modules.fast.network import ConvPaths

    fast = FastPaths()
    minigrid_views = minigrid_batch[0]
    assert len(minigrid_views) >= fast.distinct_windows_min_rows
    windows, index = distinct_windows(minigrid_views, fast.distinct_windows_max_fraction)  # the views repeat their windows
    assert windows.shape[1:] == (3, 4, 4) and index.shape == (400 * 16,) and len(windows) < 400 * 16 / 5
    torch.manual_seed(0)
    experts = ConvExperts(2, (3, 7, 7))
    weights = torch.randn(400, 2, 1024)
    outputs, grads = {}, {}
    for name, forward in (("windows", lambda x: ConvPaths(fast)(experts, x)), ("dense", experts)):
        experts.zero_grad()
        outputs[name] = forward(minigrid_views)
        (outputs[name] * weights).sum().backward()
        grads[name] = [p.grad.clone() for p in experts.parameters()]
    torch.testing.assert_close(outputs["windows"], outputs["dense"], rtol=1e-6, atol=1e-6)
    for windows_grad, dense_grad in zip(grads["windows"], grads["dense"]):  # sums over 6400 windows, in another order
        torch.testing.assert_close(windows_grad, dense_grad, rtol=1e-4, atol=1e-5 * float(dense_grad.abs().max()))


def test_distinct_rows_is_exact_or_none():
    """distinct[index] rebuilds the rows; a hash collision, a NaN or too many distinct rows give None."""
    from rllib_moore.modules.fast.distinct import distinct_rows
    from rllib_moore.modules.fast.conv import distinct_windows

    torch.manual_seed(0)
    rows = torch.randint(0, 3, (500, 4)).float()  # at most 81 distinct rows
    distinct, index = distinct_rows(rows)
    assert torch.equal(distinct[index], rows) and len(distinct) == len(torch.unique(rows, dim=0))
    assert distinct_rows(rows, multipliers=torch.zeros(4, dtype=torch.int64)) is None  # every row one key
    with_nan = rows.clone()
    with_nan[7, 2] = float("nan")
    assert distinct_rows(with_nan) is None
    assert distinct_rows(torch.rand(500, 4), max_fraction=0.2) is None
    assert distinct_windows(torch.zeros(4, 3, 7, 7, dtype=torch.float64), 1.0) is None  # float32 only


def test_distinct_inputs_off(minigrid_space):
    """model_config.distinct_inputs: false reaches the actor and the critic, their networks and CNNs."""
    for flag in (True, False):
        module = build(minigrid_space, distinct_inputs=flag)
        for net in (module.actor, module.critic):
            assert net.fast.distinct_rows is flag and net.fast.distinct_windows is flag


@pytest.mark.parametrize("method", METHODS)
def test_network_on_distinct_rows_equals_every_row(minigrid_batch, method):
    """Repeated (view, task) rows are computed once: the values and gradients of computing every row."""
    from rllib_moore.modules.fast.distinct import distinct_inputs

    fast = FastPaths()
    views, tasks = minigrid_batch
    assert len(views) >= fast.distinct_rows_min_rows
    distinct_views, distinct_tasks, index = distinct_inputs(views, tasks, fast.distinct_rows_max_fraction)
    assert len(distinct_views) < len(views) and torch.equal(distinct_tasks[index], tasks)
    torch.manual_seed(0)
    net = build_network(ConvExperts(2, (3, 7, 7)), 3, NUM_ACTIONS, NetworkConfig(method=method, num_experts=2))
    weights = torch.randn(len(views), NUM_ACTIONS)
    outputs, grads = {}, {}
    for name, forward in (("distinct", net), ("every", net._forward_rows)):
        net.zero_grad()
        outputs[name] = forward(views, tasks)
        (outputs[name] * weights).sum().backward()
        grads[name] = [p.grad.clone() for p in net.parameters()]
    torch.testing.assert_close(outputs["distinct"], outputs["every"], rtol=1e-5, atol=1e-6)
    for distinct_grad, every_grad in zip(grads["distinct"], grads["every"]):
        torch.testing.assert_close(distinct_grad, every_grad, rtol=1e-4, atol=1e-5 * float(every_grad.abs().max()))


def test_network_sorts_rows_by_task_without_changing_values_or_gradients():
    """The fast network sorts an unsorted batch by task for its heads; each row still gets its own result."""
    torch.manual_seed(0)
    net = build_network(MLPExperts(2, 5, hidden=(16,)), 3, 2, NetworkConfig(method="moore", num_experts=2, head_hidden=8))
    x = torch.randn(10, 5)
    tid = torch.tensor([2, 0, 1, 2, 0, 0, 1, 2, 2, 0])
    out = net(x, tid)
    weights = torch.randn_like(out)
    (out * weights).sum().backward()
    batch_grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    rows = torch.cat([net(x[i : i + 1], tid[i : i + 1]) for i in range(len(x))])  # one row at a time
    (rows * weights).sum().backward()
    torch.testing.assert_close(out, rows)
    for batch_grad, p in zip(batch_grads, net.parameters()):
        torch.testing.assert_close(batch_grad, p.grad)


def _plain_and_fast(make_experts, method: str, heads: str, fast: FastPaths, num_tasks: int = 3, out_dim: int = NUM_ACTIONS):
    """A MooreNetwork and a FastMooreNetwork with the same initial weights."""
    cfg = network_config({"method": method, "num_experts": 3, "heads": heads, "first_expert": 1 if method == "moore" else 0})
    torch.manual_seed(0)
    plain = MooreNetwork(make_experts(cfg.num_experts), num_tasks, out_dim, cfg)
    torch.manual_seed(0)
    return plain, FastMooreNetwork(make_experts(cfg.num_experts), num_tasks, out_dim, cfg, fast)


def _values_and_grads(net, x, task_id):
    net.zero_grad(set_to_none=True)
    out = net(x, task_id)
    (out * torch.randn(out.shape, generator=torch.Generator().manual_seed(1))).sum().backward()
    return out.detach(), [p.grad for p in net.parameters()]


@pytest.mark.parametrize("heads", HEADS)
@pytest.mark.parametrize("method", ["moore", "moe", SINGLE_EXPERT.name])
def test_fast_network_without_fast_paths_is_the_plain_network_bit_for_bit(minigrid_batch, method, heads):
    """The seam adds nothing of its own: with every path off, the plain forward's bits (values and
    gradients), on a batch where every path would apply; and the same parameters (state_dict keys)."""
    plain, fast = _plain_and_fast(lambda k: ConvExperts(k, (3, 7, 7)), method, heads, FastPaths.none())
    assert list(plain.state_dict()) == list(fast.state_dict())
    views, tasks = minigrid_batch
    for rows in (3, 400):
        (plain_out, plain_grads), (fast_out, fast_grads) = (_values_and_grads(n, views[:rows], tasks[:rows]) for n in (plain, fast))
        assert torch.equal(plain_out, fast_out)
        assert all(torch.equal(a, b) for a, b in zip(plain_grads, fast_grads))


@pytest.mark.parametrize("heads", HEADS)
@pytest.mark.parametrize("method", ["moore", "moe", SINGLE_EXPERT.name])
def test_fast_network_is_the_plain_network(minigrid_batch, method, heads):
    """Every CPU fast path at once (distinct rows and windows, the task sort, grouped heads, the
    compiled mix; PyTorch's convolution for few rows): the plain forward's values and gradients."""
    plain, fast = _plain_and_fast(lambda k: ConvExperts(k, (3, 7, 7)), method, heads, FastPaths())
    fast.load_state_dict(plain.state_dict())  # a plain network's checkpoint loads into the fast one
    views, tasks = minigrid_batch
    for rows in (3, 400):
        (plain_out, plain_grads), (fast_out, fast_grads) = (_values_and_grads(n, views[:rows], tasks[:rows]) for n in (plain, fast))
        torch.testing.assert_close(fast_out, plain_out, rtol=1e-5, atol=1e-5)
        for fast_grad, plain_grad in zip(fast_grads, plain_grads):
            torch.testing.assert_close(fast_grad, plain_grad, rtol=1e-4, atol=1e-5 * float(plain_grad.abs().max()))


def test_fast_network_with_mlp_experts_is_the_plain_network():
    """MLP experts (MTSAC's): the compiled mix and grouped heads, the plain values and gradients."""
    plain, fast = _plain_and_fast(lambda k: MLPExperts(k, 12, hidden=(32, 32)), "moore", "multi", FastPaths(), num_tasks=5, out_dim=4)
    x = torch.randn(300, 12, generator=torch.Generator().manual_seed(0))
    task_id = torch.randint(0, 5, (300,), generator=torch.Generator().manual_seed(0))
    (plain_out, plain_grads), (fast_out, fast_grads) = (_values_and_grads(n, x, task_id) for n in (plain, fast))
    torch.testing.assert_close(fast_out, plain_out, rtol=1e-5, atol=1e-5)
    for fast_grad, plain_grad in zip(fast_grads, plain_grads):
        torch.testing.assert_close(fast_grad, plain_grad, rtol=1e-4, atol=1e-5 * float(plain_grad.abs().max()))


def test_network_config_switches_choose_the_fast_paths(minigrid_space):
    """model_config's switches reach FastPaths, chosen once when the module is built."""
    module = build(minigrid_space, compiled_mixing=False, numpy_inference=False, distinct_inputs=False)
    for net in (module.actor, module.critic):
        assert isinstance(net, FastMooreNetwork) and net._compiled_mix is None and not net._distinct_rows
        assert net.fast == FastPaths(distinct_rows=False, distinct_windows=False, compiled_mixing=False, numpy_inference=False)
    assert module.numpy_actor(3) is None
    assert build(minigrid_space).actor.fast == FastPaths()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_fast_network_on_an_accelerator_is_the_plain_network_bit_for_bit(minigrid_batch):
    plain, fast = _plain_and_fast(lambda k: ConvExperts(k, (3, 7, 7)), "moore", "multi", FastPaths())
    plain, fast = plain.cuda(), fast.cuda()
    views, tasks = (t.cuda() for t in minigrid_batch)
    (plain_out, plain_grads), (fast_out, fast_grads) = (_values_and_grads(n, views, tasks) for n in (plain, fast))
    assert torch.equal(plain_out, fast_out)
    assert all(torch.equal(a, b) for a, b in zip(plain_grads, fast_grads))


def test_single_head_shared_and_task_conditioned(minigrid_space):
    module = build(minigrid_space, method="moore", heads="single", num_experts=K)
    assert isinstance(module.actor.head, SingleHead) and isinstance(module.critic.head, SingleHead)
    batch = image_batch()
    logits = module.forward_train(batch)[Columns.ACTION_DIST_INPUTS]
    tid = batch["obs"]["task_id"]
    logits[tid == 0].sum().backward()
    # The one shared head gets gradient from task-0 samples.
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in module.actor.head.parameters())
    # Its input is [v_c, one_hot(c)]: the first layer has d + n_tasks inputs.
    first = module.actor.head.head[0]
    assert first.in_features == 1024 + 3


def test_head_hidden_none_gives_linear_heads(minigrid_space):
    module = build(minigrid_space, method="moore", heads="multi", head_hidden=None, num_experts=K)
    assert [tuple(w.shape) for w in module.actor.head.weights] == [(3, 1024, NUM_ACTIONS)]  # one layer per task
    assert module.forward_train(image_batch())[Columns.ACTION_DIST_INPUTS].shape == (B, NUM_ACTIONS)


def test_xavier_task_encoder_init(minigrid_space):
    module = build(minigrid_space, method="moore", num_experts=K, task_encoder_init="xavier")
    w = module.actor.task_encoder.weight
    bound = (6.0 / (w.shape[0] + w.shape[1])) ** 0.5
    assert w.abs().max() <= bound


@pytest.mark.parametrize("method", METHODS)
def test_inference_only_has_no_critic(minigrid_space, method):
    module = build(minigrid_space, inference_only=True, method=method, num_experts=K)
    assert module.inference_only
    assert not hasattr(module, "critic")
    assert not any(name.startswith("critic") for name, _ in module.named_parameters())
    batch = image_batch()
    with torch.no_grad():
        assert module.forward_inference(batch)[Columns.ACTION_DIST_INPUTS].shape == (B, NUM_ACTIONS)
    # Its actor weights load into / from a full module.
    full = build(minigrid_space, method=method, num_experts=K)
    module.set_state(full.get_state())  # the extra critic keys are ignored (strict=False)
    with torch.no_grad():
        torch.testing.assert_close(
            module.forward_inference(batch)[Columns.ACTION_DIST_INPUTS],
            full.forward_inference(batch)[Columns.ACTION_DIST_INPUTS],
        )


def test_inference_only_state_has_no_critic(minigrid_space):
    from ray.rllib.core.rl_module.apis import InferenceOnlyAPI

    full = build(minigrid_space, method="moore", num_experts=K)
    state = full.get_state(inference_only=True)
    assert any(key.startswith("actor.") for key in state)
    assert not any(key.startswith("critic") for key in state)
    assert isinstance(full, InferenceOnlyAPI)


def test_bad_method_suggests(minigrid_space):
    with pytest.raises(ValueError, match="did you mean 'moore'"):
        build(minigrid_space, method="moorr")


@pytest.mark.parametrize("bad", [0, -1, 2.5, "2"])
def test_bad_num_experts(minigrid_space, bad):
    with pytest.raises(ValueError, match="num_experts"):
        build(minigrid_space, method="moore", num_experts=bad)


def test_bad_heads(minigrid_space):
    with pytest.raises(ValueError, match="heads"):
        build(minigrid_space, method="moore", heads="double")


def test_bad_task_encoder_init(minigrid_space):
    with pytest.raises(ValueError, match="task_encoder_init"):
        build(minigrid_space, task_encoder_init="orthogonal")


@pytest.mark.parametrize("flag", ["compiled_mixing", "numpy_inference", "distinct_inputs"])
def test_bad_flag(minigrid_space, flag):
    with pytest.raises(ValueError, match=f"{flag}: 'yes' is invalid; use true or false"):
        build(minigrid_space, **{flag: "yes"})


def test_obs_space_without_task_id():
    with pytest.raises(ValueError, match="task id"):
        build(gym.spaces.Box(0, 255, (3, 7, 7), np.float32))


def test_moore_more_experts_than_dimensions_network():
    class TinyExperts(torch.nn.Module):
        out_dim = 2
        num_experts = 3

        def forward(self, x):
            return x.view(x.shape[0], 3, 2)

    with pytest.raises(ValueError, match="Gram-Schmidt"):
        MooreNetwork(TinyExperts(), 2, 4, NetworkConfig(method="moore", num_experts=3))
    # MOE has no orthogonality constraint: the same sizes are fine.
    net = MooreNetwork(TinyExperts(), 2, 4, NetworkConfig(method="moe", num_experts=3))
    assert net(torch.randn(5, 6), torch.tensor([0, 1, 0, 1, 1])).shape == (5, 4)
    # k = d is allowed for MOORE.
    TinyExperts.num_experts = 2
    MooreNetwork(TinyExperts(), 2, 4, NetworkConfig(method="moore", num_experts=2))


def test_moore_more_experts_than_dimensions_module():
    """Through RLModuleSpec. A MetaWorld-like Box((39,)) with num_experts=401 (> 400) builds 401
    MLPs (~130M parameters, seconds) before failing; a small image gives the same check cheaply:
    ConvExperts on a [3, 4, 4] view has a 64-dim representation."""
    space = gym.spaces.Dict(
        {"obs": gym.spaces.Box(0, 255, (3, 4, 4), np.float32), "task_id": gym.spaces.Discrete(2)}
    )
    with pytest.raises(ValueError, match="Gram-Schmidt"):
        build(space, method="moore", num_experts=65)
    assert build(space, method="moore", num_experts=64).actor.experts.num_experts == 64  # k = d is fine
    module = build(space, method="moore", num_experts=8)
    batch = {Columns.OBS: {"obs": torch.rand(5, 3, 4, 4) * 10, "task_id": torch.tensor([0, 1, 1, 0, 1])}}
    v = module.actor.expert_representations(batch["obs"]["obs"])
    assert v.shape == (5, 8, 64)
    assert _gram_error(v) < 1e-4
    assert module.forward_train(batch)[Columns.ACTION_DIST_INPUTS].shape == (5, NUM_ACTIONS)
    # MOE has no such limit.
    assert build(space, method="moe", num_experts=65).actor.experts.num_experts == 65


def test_multi_head_rejects_task_id_out_of_range():
    torch.manual_seed(0)
    head = MultiHead(num_tasks=3, in_dim=4, out_dim=2, hidden=None)
    with pytest.raises((ValueError, IndexError, RuntimeError)):
        head(torch.randn(3, 4), torch.tensor([0, 3, 3]))  # task 3 does not exist


def test_multi_head_empty_batch():
    head = MultiHead(num_tasks=3, in_dim=4, out_dim=2, hidden=None)
    assert head(torch.randn(0, 4), torch.zeros(0, dtype=torch.long)).shape == (0, 2)


def test_categorical_sampling_is_rllibs_torch_categorical():
    """Same RNG state, same actions as TorchCategorical.sample, and its log-probabilities."""
    from ray.rllib.core.distribution.torch.torch_distribution import TorchCategorical
    from rllib_moore.modules.action_sampling import categorical

    logits = torch.randn(2000, 7, generator=torch.Generator().manual_seed(0)) * 3
    torch.manual_seed(1)
    expected = TorchCategorical.from_logits(logits).sample()
    torch.manual_seed(1)
    actions, logp = categorical(logits)
    assert torch.equal(actions, expected)
    torch.testing.assert_close(logp, TorchCategorical.from_logits(logits).logp(actions))
